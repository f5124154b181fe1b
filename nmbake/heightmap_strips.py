"""The fused strip encoder behind :func:`nmbake.heightmap.height_to_normal`.

One pass per strip of rows (docs/design.md's height2normal hot path): the heights of the strip are
converted to float32 once into a padded block (the border from the edge rule), the gradients are
differences of shifted views, and the normalisation, the code scale and the 8/16-bit store are
folded so that each output channel costs one multiply and one add that casts as it stores.
Every temporary is a per-thread buffer reused from strip to strip; strips run on a thread pool,
since numpy releases the GIL inside its loops. The tilt figures of the report are measured on
the stored codes here too (:func:`written_tilt` for maps stored in another type).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np
import numpy.typing as npt

from nmbake.derivatives import Kernel
from nmbake.encoding import decode_normals


def _edge_index(idx: npt.NDArray[np.intp], n: int, edges: str) -> npt.NDArray[np.intp]:
    if edges == "wrap":
        return idx % n
    if edges == "mirror" and n > 1:
        period = 2 * n - 2
        m = idx % period
        return np.where(m >= n, period - m, m)
    return np.clip(idx, 0, n - 1)


@dataclasses.dataclass(frozen=True)
class StripPlan:
    """Everything a strip worker needs, resolved once."""

    kernels: tuple[tuple[Kernel, float], ...]  # (kernel, weight * its own gain folding)
    radius: int
    a: float  # S * unit-conversion: multiplies raw gradients
    x_sign: float
    y_sign: float
    z: float
    scale: float  # code = n * scale + offset
    offset: float
    min_z: float
    edges: str
    dither: bool
    seed: int


@functools.lru_cache(maxsize=64)
def _fold(kernel: Kernel) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32], float]:
    """Split a separable kernel into relative taps and one overall factor.

    Returns the derivative taps d_k / d_1 for k = 1..Rd, the smoothing taps s_i / s_0 for
    i = 1..Rs and the factor d_1 * s_0, so that a strip needs no multiply for the first taps.
    """
    d = np.asarray(kernel.derivative, dtype=np.float64)
    s = np.asarray(kernel.smoothing, dtype=np.float64)
    rd, rs = len(d) // 2, len(s) // 2
    d_pos = d[rd + 1 :]
    s_pos = s[rs + 1 :]
    d1, s0 = d_pos[0], s[rs]
    return (d_pos / d1).astype(np.float32), (s_pos / s0).astype(np.float32), float(d1 * s0)


class _Scratch:
    """Per-thread float32 buffers, reused from strip to strip (no allocation per strip)."""

    def __init__(self) -> None:
        self.bufs: dict[str, npt.NDArray[Any]] = {}

    def get(self, name: str, rows: int, cols: int, dtype: type = np.float32) -> npt.NDArray[Any]:
        buf = self.bufs.get(name)
        if buf is None or buf.shape[0] < rows or buf.shape[1] != cols:
            buf = np.empty((rows, cols), dtype)
            self.bufs[name] = buf
        return buf[:rows]


def _separable_gradients(
    block: npt.NDArray[np.float32],
    kernel: Kernel,
    radius: int,
    n: int,
    width: int,
    scratch: _Scratch,
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32], float]:
    dr, sr, factor = _fold(kernel)
    rd, rs = len(dr), len(sr)
    R = radius
    tmp = scratch.get("tmp", n + 2 * rs, width + 2 * rs)
    # gx before smoothing, over the rows the smoothing reads.
    rows = slice(R - rs, R + n + rs)
    gx = scratch.get("gx0" if rs else "gx", n + 2 * rs, width)
    np.subtract(block[rows, R + 1 : R + 1 + width], block[rows, R - 1 : R - 1 + width], out=gx)
    tx = tmp[:, :width]
    for k in range(2, rd + 1):
        np.subtract(block[rows, R + k : R + k + width], block[rows, R - k : R - k + width], out=tx)
        tx *= dr[k - 1]
        gx += tx
    cols = slice(R - rs, R + width + rs)
    gy = scratch.get("gy0" if rs else "gy", n, width + 2 * rs)
    np.subtract(block[R + 1 : R + 1 + n, cols], block[R - 1 : R - 1 + n, cols], out=gy)
    ty = tmp[:n]
    for k in range(2, rd + 1):
        np.subtract(block[R + k : R + k + n, cols], block[R - k : R - k + n, cols], out=ty)
        ty *= dr[k - 1]
        gy += ty
    if not rs:
        return gx, gy, factor
    gxs = scratch.get("gx", n, width)
    gys = scratch.get("gy", n, width)
    tx, ty = tmp[:n, :width], tmp[:n, :width]
    np.copyto(gxs, gx[rs : rs + n])
    np.copyto(gys, gy[:, rs : rs + width])
    for i in range(1, rs + 1):
        np.add(gx[rs + i : rs + i + n], gx[rs - i : rs - i + n], out=tx)
        tx *= sr[i - 1]
        gxs += tx
        np.add(gy[:, rs + i : rs + i + width], gy[:, rs - i : rs - i + width], out=ty)
        ty *= sr[i - 1]
        gys += ty
    return gxs, gys, factor


def _matrix_gradients(
    block: npt.NDArray[np.float32],
    kernel: Kernel,
    radius: int,
    n: int,
    width: int,
    scratch: _Scratch,
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32], float]:
    m = kernel.matrix().astype(np.float32)
    k = m.shape[0] // 2
    gx = scratch.get("gx", n, width)
    gy = scratch.get("gy", n, width)
    gx.fill(0)
    gy.fill(0)
    R = radius
    for i in range(m.shape[0]):
        for j in range(m.shape[1]):
            window = block[R - k + i : R - k + i + n, R - k + j : R - k + j + width]
            if m[i, j]:
                gx += m[i, j] * window
            if m[j, i]:
                gy += m[j, i] * window
    return gx, gy, 1.0


def _tilt(codes: npt.NDArray[Any], *, signed: bool = False) -> npt.NDArray[np.float32]:
    """Angle (radians) of stored texels from +z, decoded as a reader decodes them
    (:func:`~nmbake.encoding.decode_normals`; ``signed``: floats stored -1..1, not 0..1)."""
    bits = 8 * codes.dtype.itemsize if np.issubdtype(codes.dtype, np.integer) else 32
    c = decode_normals(codes, bits=bits, signed=signed)
    return np.arctan2(np.hypot(c[..., 0], c[..., 1]), c[..., 2])


def _max_tilt(codes: npt.NDArray[Any]) -> float:
    """The largest tilt (radians) of stored integer texels (N, C), 0 for none.

    The tilt grows with ``(x^2 + y^2) / z^2`` while ``z > 0``, so one texel's arctangent is
    taken, not N; texels with ``z <= 0`` (90 degrees and more) are measured directly. Integer
    codes are measured exactly: ``M x = 2 c - M`` is an integer (``M`` the largest code), so
    the ratio is a quotient of integers below 2^34, rounded once in float64 (the exact order
    for 8 bit; for 16 bit, to float64's resolution of the angle).
    """
    if len(codes) == 0:
        return 0.0
    # Integer outputs only: a float map's largest tilt is the exact one (see _steep).
    top = float(np.iinfo(codes.dtype).max)
    c = codes[:, :3].astype(np.float64) * 2.0 - top  # M x, M y, M z: integers
    r2 = c[:, 0] * c[:, 0] + c[:, 1] * c[:, 1]
    z = c[:, 2]
    down = z <= 0
    if down.any():
        return float(np.arctan2(np.sqrt(r2[down]), z[down]).max())
    i = int(np.argmax(r2 / (z * z)))
    return math.atan2(math.sqrt(float(r2[i])), float(z[i]))


def _steepest_codes(out: npt.NDArray[np.uint8], scratch: _Scratch) -> npt.NDArray[np.uint8]:
    """A steepest texel (1, C) of an 8-bit tile as written, found in place (no gather of the
    tile): ``(M x)^2 + (M y)^2`` and ``(M z)^2`` are integers below 2^24, exact in float32,
    and their quotient in float64 keeps their exact order (distinct quotients of such integers
    differ by more than float64's rounding), so its largest is a steepest texel. Texels with
    ``z <= 0`` are all handed to :func:`_max_tilt`, which measures them directly."""
    n, w = out.shape[:2]
    rows = out.reshape(-1, out.shape[2])  # the caller's tile is C-contiguous
    if int(out[..., 2].min()) <= 127:  # some z <= 0: measured directly, not by the ratio
        return rows[np.flatnonzero(out[..., 2] <= 127)]
    sq = scratch.get("codes", n * w, 3)  # one contiguous pass per step, not three strided
    np.multiply(rows[:, :3], np.float32(2), out=sq)
    sq -= np.float32(255)
    sq *= sq
    r2 = scratch.get("r2", n * w, 1)[:, 0]
    np.add(sq[:, 0], sq[:, 1], out=r2)
    ratio = scratch.get("ratio", n * w, 1, np.float64)[:, 0]
    np.divide(r2, sq[:, 2], out=ratio, dtype=np.float64)
    i = int(np.argmax(ratio))
    return rows[i:i + 1]


MANY_STEEP = 1 / 8
"""Above this share of a tile's texels as candidates for its steepest (a near-flat map, whose
tilts are within rounding of each other), an 8-bit tile is measured in place
(:func:`_steepest_codes`): cheaper than gathering most of it."""


def written_tilt(pixels: npt.NDArray[Any], *, signed: bool = False) -> dict[str, float]:
    """``max_tilt_deg`` and ``mean_tilt_deg`` of a stored map (for a map stored in another
    type than computed, e.g. half floats); the mean from every 4th row and column, as the
    report's.

    >>> t = written_tilt(np.array([[[128, 128, 255], [255, 128, 128]]], np.uint8))
    >>> round(t["max_tilt_deg"], 2)  # x = 1, y = z = 1/255: just short of 90 degrees
    89.78
    """
    t = _tilt(np.asarray(pixels), signed=signed)
    return {"max_tilt_deg": math.degrees(float(t.max(initial=0.0))),
            "mean_tilt_deg": math.degrees(float(t[::4, ::4].mean()))}


class _Worker:
    """Computes and encodes one strip of rows; thread-safe, allocation per strip is small."""

    def __init__(
        self,
        src: npt.NDArray[Any],
        out: npt.NDArray[Any],
        plan: StripPlan,
        grads: tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]] | None,
    ) -> None:
        self.src, self.out, self.plan, self.grads = src, out, plan, grads
        self.height, self.width = src.shape
        self.local = threading.local()
        self.lock = threading.Lock()
        self.stats = {"max_tilt": 0.0, "tilt_sum": 0.0, "tilt_count": 0, "clipped": 0}
        self.columns: dict[tuple[int, int], Any] = {}

    def _scratch(self) -> _Scratch:
        scratch = getattr(self.local, "scratch", None)
        if scratch is None:
            scratch = self.local.scratch = _Scratch()
        return scratch

    def _block(self, r0: int, r1: int, c0: int, c1: int) -> npt.NDArray[np.float32]:
        """The tile's heights as float32, with ``radius`` texels of border from the edge rule."""
        R, H, W = self.plan.radius, self.height, self.width
        block = self._scratch().get("block", r1 - r0 + 2 * R, c1 - c0 + 2 * R)
        a, b = r0 - R, r1 + R
        rows: slice | npt.NDArray[np.intp] = (
            slice(a, b) if a >= 0 and b <= H else _edge_index(np.arange(a, b), H, self.plan.edges)
        )
        ca, cb = c0 - R, c1 + R
        if ca >= 0 and cb <= W:
            block[...] = self.src[rows, ca:cb]
        else:
            inner, lo, hi, where, cols = self._border_columns(ca, cb)
            block[:, lo:hi] = self.src[rows, inner]
            if where.size:
                block[:, where] = self.src[rows][:, cols]
        return block

    def _border_columns(self, ca: int, cb: int) -> tuple[slice, int, int, npt.NDArray[np.intp],
                                                         npt.NDArray[np.intp]]:
        """For block columns ``ca .. cb - 1`` (some outside the image): the image's columns
        inside, where they go in the block, and the block's border columns with the image
        columns the edge rule takes for them (the same for every strip: worked out once)."""
        known = self.columns.get((ca, cb))
        if known is None:  # two threads may both work it out: the same values
            known = self.columns[(ca, cb)] = self._columns(ca, cb)
        return known

    def _columns(self, ca: int, cb: int) -> tuple[slice, int, int, npt.NDArray[np.intp],
                                                  npt.NDArray[np.intp]]:
        W = self.width
        inner = slice(max(ca, 0), min(cb, W))
        lo, hi = inner.start - ca, inner.stop - ca
        outside = np.r_[np.arange(ca, inner.start), np.arange(inner.stop, cb)]
        where = np.r_[np.arange(0, lo), np.arange(hi, cb - ca)]
        return inner, lo, hi, where, _edge_index(outside, W, self.plan.edges)

    def gradients(
        self, r0: int, r1: int, c0: int, c1: int
    ) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32], float]:
        """Gradients of a tile up to a factor, returned third (folded into the strength, which
        saves a multiply per texel for single kernels)."""
        n, W = r1 - r0, c1 - c0
        if self.grads is not None:
            gx = self._scratch().get("gx", n, W)
            gy = self._scratch().get("gy", n, W)
            np.copyto(gx, self.grads[0][r0:r1, c0:c1])
            np.copyto(gy, self.grads[1][r0:r1, c0:c1])
            return gx, gy, 1.0
        block = self._block(r0, r1, c0, c1)
        scratch = self._scratch()
        if len(self.plan.kernels) == 1:
            kernel, weight = self.plan.kernels[0]
            fn = _separable_gradients if kernel.separable else _matrix_gradients
            gx, gy, factor = fn(block, kernel, self.plan.radius, n, W, scratch)
            return gx, gy, weight * factor
        gx_total = np.zeros((n, W), np.float32)
        gy_total = np.zeros((n, W), np.float32)
        for kernel, weight in self.plan.kernels:
            fn = _separable_gradients if kernel.separable else _matrix_gradients
            gx, gy, factor = fn(block, kernel, self.plan.radius, n, W, scratch)
            f = np.float32(weight * factor)
            gx_total += f * gx
            gy_total += f * gy
        return gx_total, gy_total, 1.0

    def __call__(self, tile: tuple[int, int, int, int]) -> int:
        r0, r1, c0, c1 = tile
        p = self.plan
        gx, gy, factor = self.gradients(r0, r1, c0, c1)
        a = p.a * factor
        if a == 0:  # zero strength: every texel is flat
            gx.fill(0)
            gy.fill(0)
            a = 1.0
        # v = (sx a gx, sy a gy, z) is parallel to (sx sign(a) gx, sy sign(a) gy, z0) with
        # z0 = z / |a|, so the strength costs no pass; and q = scale / |that| folds the code
        # scale in, so each channel is one multiply and one add before the store.
        z0 = np.float32(p.z / abs(a))
        n, W = gx.shape
        q = self._scratch().get("q", n, W)
        t = self._scratch().get("t", n, W)
        np.multiply(gx, gx, out=q)
        np.multiply(gy, gy, out=t)
        q += t
        q += z0 * z0
        np.sqrt(q, out=q)
        np.divide(np.float32(p.scale), q, out=q)
        if p.min_z > 0:
            clipped = self._clamp_min_z(gx, gy, q, z0)
        out = self.out[r0:r1, c0:c1]
        noise = self._noise(r0, c0, gx.shape)
        sa = 1.0 if a > 0 else -1.0
        # Which texels may hold the written map's steepest tilt, before q is overwritten.
        steep, steep_tilt = self._steep(q, z0)
        gx *= q
        self._encode(gx, out[..., 0], p.x_sign * sa, noise)
        gy *= q
        self._encode(gy, out[..., 1], p.y_sign * sa, noise)
        np.multiply(q, z0, out=t)
        self._encode(t, out[..., 2], 1.0, noise)
        stats = self._stats(out, steep, steep_tilt)
        with self.lock:
            self.stats["max_tilt"] = max(self.stats["max_tilt"], stats["max_tilt"])
            self.stats["tilt_sum"] += stats["tilt_sum"]
            self.stats["tilt_count"] += stats["tilt_count"]
            self.stats["clipped"] += clipped if p.min_z > 0 else 0
        return (r1 - r0) * (c1 - c0)

    def _steep(self, q: npt.NDArray[np.float32], z0: np.float32
               ) -> tuple[npt.NDArray[np.bool_] | None, float]:
        """Texels whose written tilt may be the tile's largest, from the exact (pre-rounding)
        tilt: rounding (and dither) turns a vector by at most ``eps``, so only texels within
        ``2 eps`` of the steepest can end up steepest. Float outputs: None and the tilt."""
        k = float(z0) / self.plan.scale  # n.z = k * q
        top = math.acos(max(-1.0, min(1.0, float(q.min()) * k)))
        if self.out.dtype.kind == "f":
            return None, top
        eps = (2 if self.plan.dither else 1) * math.sqrt(3.0) / np.iinfo(self.out.dtype).max
        return q <= np.float32(math.cos(max(0.0, top - 2 * eps)) / k), top

    def _stats(self, out: npt.NDArray[Any], steep: npt.NDArray[np.bool_] | None,
               top: float) -> dict[str, Any]:
        """Tilt figures of the tile as written (decoded by the conventions' rule)."""
        # Mean tilt from every 4th row and column: a 1-in-16 sample gives the mean to well
        # under 0.1 degree on real maps.
        sample = _tilt(out[::4, ::4], signed=self.plan.offset == 0)  # (floats: 0 for -1..1)
        if steep is None:
            max_tilt = top
        else:
            # A flat index into the rows is much cheaper than a boolean gather of (N, C).
            rows = out.reshape(-1, out.shape[2]) if out.flags.c_contiguous else None
            if (rows is not None and out.dtype == np.uint8
                    and np.count_nonzero(steep) > MANY_STEEP * len(rows)):
                max_tilt = _max_tilt(_steepest_codes(out, self._scratch()))
            elif rows is not None:
                max_tilt = _max_tilt(rows[np.flatnonzero(steep)])
            else:
                max_tilt = _max_tilt(out[steep])
        return {"max_tilt": max_tilt, "tilt_sum": float(sample.sum()),
                "tilt_count": sample.size}

    def _clamp_min_z(
        self,
        gx: npt.NDArray[np.float32],
        gy: npt.NDArray[np.float32],
        q: npt.NDArray[np.float32],
        z0: np.float32,
    ) -> int:
        """Shorten the slope of texels steeper than ``min_z`` so that ``n.z == min_z``."""
        mz = self.plan.min_z
        scale = self.plan.scale
        mask = q * (float(z0) / scale) < mz
        count = int(mask.sum())
        if count:
            # Keep the direction of (gx, gy); |g| = z0 sqrt(1 - mz^2) / mz gives n.z = mz.
            g = np.sqrt(gx[mask] ** 2 + gy[mask] ** 2)
            target = float(z0) * math.sqrt(1.0 - mz**2) / mz
            ratio = (target / np.maximum(g, np.float32(1e-30))).astype(np.float32)
            gx[mask] *= ratio
            gy[mask] *= ratio
            q[mask] = np.float32(scale * mz / float(z0))
        return count

    def _noise(
        self, r0: int, c0: int, shape: tuple[int, ...]
    ) -> npt.NDArray[np.float32] | None:
        if not self.plan.dither:
            return None
        return dither_noise(r0, c0, shape, width=self.width, seed=self.plan.seed)

    def _encode(
        self,
        n: npt.NDArray[np.float32],
        out: npt.NDArray[Any],
        sign: float,
        noise: npt.NDArray[np.float32] | None,
    ) -> None:
        """Store ``sign * n * scale + offset`` (``n`` already carries the scale)."""
        p = self.plan
        if noise is None and out.dtype == np.uint16 and p.offset == int(p.offset):
            # floor(v + 32768) = floor(v) + 32768, and float32 is symmetric about 0 but not
            # about 32768 (its spacing halves below it): rounding first makes -v the exact
            # mirror code of v (directx green = 65535 - opengl green) at one pass more.
            if sign > 0:
                np.floor(n, out=n)
                np.add(n, np.float32(p.offset), out=out, casting="unsafe")
            else:
                np.ceil(n, out=n)
                np.subtract(np.float32(p.offset), n, out=out, casting="unsafe")
            return
        if noise is None:
            # The ufunc casts as it stores (truncation, i.e. floor here): one pass, not two.
            offset = np.float32(p.offset)
            if sign > 0:
                np.add(n, offset, out=out, casting="unsafe")
            else:
                np.subtract(offset, n, out=out, casting="unsafe")
            return
        offset = np.float32(p.offset - 0.5)
        if sign > 0:
            n += offset
        else:
            np.subtract(offset, n, out=n)
        n += noise
        np.clip(n, 0, np.iinfo(out.dtype).max, out=n)
        out[...] = n


def dither_noise(
    r0: int, c0: int, shape: tuple[int, ...], *, width: int, seed: int
) -> npt.NDArray[np.float32]:
    """Uniform [0, 1) noise that depends only on the texel and the seed.

    An integer hash of ``row * width + col`` (xor-shift-multiply rounds), so tiles, strips
    and threads never change the result.
    """
    rows = np.arange(r0, r0 + shape[0], dtype=np.uint32)[:, None]
    cols = np.arange(c0, c0 + shape[1], dtype=np.uint32)[None, :]
    x = rows * np.uint32(width) + cols + np.uint32((seed * 0x9E3779B9) & 0xFFFFFFFF)
    x ^= x >> np.uint32(16)
    x *= np.uint32(0x7FEB352D)
    x ^= x >> np.uint32(15)
    x *= np.uint32(0x846CA68B)
    x ^= x >> np.uint32(16)
    return (x >> np.uint32(8)).astype(np.float32) * np.float32(2.0**-24)


def spectral_gradients(
    h: npt.NDArray[np.float32], threads: int
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]:
    """Exact derivatives of the periodic band-limited interpolant of ``h`` (wrap edges)."""
    import scipy.fft as sfft

    H, W = h.shape
    # Derivatives ignore an offset; removing one makes a constant map exactly zero in the
    # spectrum (a flat map stays exactly flat) and keeps float32 precision for the rest.
    spec = sfft.rfft2(h - h.flat[0], workers=threads)
    kx = (2 * np.pi * np.fft.rfftfreq(W)).astype(np.float32)
    ky = (2 * np.pi * np.fft.fftfreq(H)).astype(np.float32)
    # The Nyquist frequency has no sign, so its derivative is undefined: drop it.
    if W % 2 == 0:
        kx[-1] = 0
    if H % 2 == 0:
        ky[H // 2] = 0
    gx = sfft.irfft2(spec * (1j * kx)[None, :], s=(H, W), workers=threads).astype(np.float32)
    spec *= (1j * ky)[:, None]
    gy = sfft.irfft2(spec, s=(H, W), workers=threads).astype(np.float32)
    return gx, gy


def run_strips(
    height: npt.NDArray[Any],
    out: npt.NDArray[Any],
    plan: StripPlan,
    *,
    threads: int,
    strip_rows: int,
    tile_cols: int,
    spectral: bool = False,
    progress: Callable[[int], None] | None = None,
) -> dict[str, Any]:
    """Compute and store every tile of ``height`` into ``out``; the tilt statistics.

    ``spectral``: the gradients come from :func:`spectral_gradients` (computed whole first),
    not from the plan's kernels. Tiles are ``strip_rows`` rows by ``tile_cols`` columns (0: the
    full width).
    """
    H, W = height.shape
    grads = None
    if spectral:
        hf = height.astype(np.float32) if height.dtype != np.float32 else height
        grads = spectral_gradients(hf, threads)
    worker = _Worker(height, out, plan, grads)
    step = max(1, strip_rows)
    cstep = tile_cols if tile_cols > 0 else W
    strips = [
        (r, min(r + step, H), c, min(c + cstep, W))
        for r in range(0, H, step)
        for c in range(0, W, cstep)
    ]
    if threads <= 1 or len(strips) == 1:
        for tile in strips:
            done = worker(tile)
            if progress:
                progress(done)
    else:
        with ThreadPoolExecutor(max_workers=threads) as pool:
            for done in pool.map(worker, strips):
                if progress:
                    progress(done)
    return worker.stats
