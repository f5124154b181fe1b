"""Checks that catch broken tangent-space normal maps, alone and against their mesh.

:func:`validate_map` never raises for a bad map: it returns a :class:`Report`, a list of
:class:`Check` (name, measured value, threshold, passed) and a per-texel failure mask for a
heat map. Every threshold has its default in :class:`ValidateOptions`; ``docs/validate.md``
explains each check and why its default is what it is.

Texels are decoded by DESIGN.md's rule in the *expected* convention (``opengl`` unless told
otherwise), so a correct map decodes to unit vectors with ``z > 0`` in opengl axes.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import numpy.typing as npt

from nmbake.encoding import CONVENTIONS, decode_normals, quantisation_bound

# Bits of the per-texel failure mask (:attr:`Report.failures`).
FAIL_Z = 1  # z <= 0 or below low_z
FAIL_LENGTH = 2  # |n| off 1 by more than the bound
FAIL_FACING = 4  # shaded normal faces into the surface
FAIL_SEAM = 8  # disagrees with the other side of a UV seam
FAIL_OVERLAP = 16  # covered by more than one UV triangle
FAIL_EMPTY = 32  # empty (alpha 0 or black) where a value is needed
FAIL_FRAME = 64  # on a triangle whose tangent frame is invalid or has the wrong handedness
FAIL_BITS = {
    "z": FAIL_Z, "length": FAIL_LENGTH, "facing": FAIL_FACING, "seam": FAIL_SEAM,
    "overlap": FAIL_OVERLAP, "empty": FAIL_EMPTY, "frame": FAIL_FRAME,
}


DIAGNOSIS_ORDER = (
    "format", "texels", "mesh_uvs", "empty", "channel_order", "tangent_space", "float_encoding",
    "green_convention", "rounding", "unit_length", "negative_z", "low_z", "flat", "frames",
    "handedness", "uv_overlap", "seams", "facing", "mirrored",
)
"""Failed checks from the most specific cause to the most general symptom."""


@dataclasses.dataclass(frozen=True)
class ValidateOptions:
    """Thresholds of every check, each default defined here once (docs/validate.md).

    Attributes
    ----------
    convention : str or None
        The convention the map should be in: ``opengl`` or ``directx``. None: ``opengl``
        (DESIGN.md's default).
    signed : bool
        Float maps: expect raw -1..1 instead of the 0..1 encoding.
    max_negative_z : float
        Largest share of texels with ``z <= 0`` (a tangent-space map has none).
    low_z, max_low_z : float
        Texels with ``z < low_z`` (tilted more than about 87 degrees) may be at most this share.
    length_tolerance : float
        The 99th percentile of ``| |n| - 1 |`` may be at most this many times the quantisation
        bound of the map's depth (1: exactly what rounding allows; about 2 for dithered maps).
    max_truncation : float
        Largest truncation score (0 for rounding, about 1 for truncating encoders).
    min_convention_confidence : float
        The green-channel test must be at least this sure before it fails a map.
    min_mean_z : float
        Smallest mean ``z``: object- and world-space maps point every way (mean near 0).
    max_empty : float
        Largest share of empty texels (alpha 0 or pure black; of the covered texels with a
        mesh).
    max_flat : float or None
        Largest share of flat texels; None (default) reports it without judging, since a flat
        map is a valid map.
    max_overlap : float
        Largest share of covered texels that more than one UV triangle covers.
    max_backfacing : float
        Largest share of covered texels whose shaded normal faces into the surface.
    max_seam_deg : float
        Largest mean angle between the shaded normals on the two sides of UV seams, beyond
        the map's own variation over the same distance.
    seam_inset : float
        How far inside each side of a seam (in texels) the seam is sampled.
    max_invalid_frames : float
        Largest share of vertices with invalid frames (non-unit or non-orthogonal T, bad w).
    max_wrong_handedness : float
        Largest share of triangles whose ``w`` disagrees with the winding of their UVs.
    max_mirrored : float or None
        Largest share of covered texels on mirrored charts; None (default) only counts them.
    """

    convention: str | None = None
    signed: bool = False
    max_negative_z: float = 0.0
    low_z: float = 0.05
    max_low_z: float = 0.01
    length_tolerance: float = 1.0
    max_truncation: float = 0.5
    min_convention_confidence: float = 0.8
    min_mean_z: float = 0.5
    max_empty: float = 0.5
    max_flat: float | None = None
    max_overlap: float = 0.0
    max_backfacing: float = 0.0
    max_seam_deg: float = 5.0
    seam_inset: float = 0.75
    max_invalid_frames: float = 0.0
    max_wrong_handedness: float = 0.0
    max_mirrored: float | None = None


@dataclasses.dataclass
class Check:
    """One check: what was measured, against what, and whether it passed.

    ``judged`` False marks a count that is reported but never fails (gutter, mirrored texels,
    checks that do not apply); ``passed`` is then True.
    """

    name: str
    value: Any
    threshold: Any
    passed: bool
    judged: bool = True
    message: str = ""
    detail: dict[str, Any] = dataclasses.field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "value": self.value, "threshold": self.threshold,
                "passed": self.passed, "judged": self.judged, "message": self.message,
                **({"detail": self.detail} if self.detail else {})}


@dataclasses.dataclass
class Report:
    """The result of :func:`validate_map`.

    Attributes
    ----------
    checks : list of Check
    failures : (H, W) uint8
        Per-texel failure bits (``FAIL_*``); 0 where a texel passed every per-texel check.
    covered : (H, W) bool or None
        With a mesh: texels inside a UV triangle (the rest is gutter).
    """

    checks: list[Check]
    failures: npt.NDArray[np.uint8]
    covered: npt.NDArray[np.bool_] | None = None
    info: dict[str, Any] = dataclasses.field(default_factory=dict)

    @property
    def passed(self) -> bool:
        return all(c.passed for c in self.checks)

    @property
    def diagnosis(self) -> str | None:
        """The most specific failure, as one line (None when the map passed).

        A swapped or object-space map fails several checks; the cause is the most specific
        of them, in the order of :data:`DIAGNOSIS_ORDER`.
        """
        failed = {c.name: c for c in self.checks if not c.passed}
        for name in DIAGNOSIS_ORDER:
            if name in failed:
                return f"{name}: {failed[name].message}"
        return None

    @property
    def failed(self) -> list[str]:
        """Names of the failed checks, in order."""
        return [c.name for c in self.checks if not c.passed]

    def check(self, name: str) -> Check:
        for c in self.checks:
            if c.name == name:
                return c
        raise KeyError(name)

    def to_dict(self) -> dict[str, Any]:
        return {"passed": self.passed, "failed": self.failed, "diagnosis": self.diagnosis,
                **self.info,
                "checks": [c.to_dict() for c in self.checks]}


def _r(x: float, nd: int = 6) -> float:
    return float(round(float(x), nd))


def _share(mask: npt.NDArray[np.bool_], total: int) -> float:
    return _r(int(np.count_nonzero(mask)) / total) if total else 0.0


def _le(name: str, value: float, threshold: float, message: str, **detail: Any) -> Check:
    return Check(name, _r(value), threshold, bool(value <= threshold), True, message, detail)


def length_bound(bits: int, is_float: bool = False) -> float:
    """The largest ``| |n| - 1 |`` that storing a unit vector at this depth can cause.

    8 and 16 bit: :func:`~nmbake.encoding.quantisation_bound`. Half floats (16-bit float):
    sqrt(3) times the spacing of halfs in 0.5..1 (2**-11) in -1..1 units. Float: a few ulps.

    >>> round(length_bound(8), 4), round(length_bound(16, is_float=True), 5)
    (0.0068, 0.00085)
    """
    if is_float and bits == 16:
        return float(math.sqrt(3.0) * 2.0**-11)
    if is_float or bits >= 32:
        return 4e-6
    return quantisation_bound(bits)


def _sobel(f: npt.NDArray[np.float32]) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]:
    """d/dcol and d/drow (unit gain, smoothed across), on the interior (..., H-2, W-2)."""
    dc = f[..., :, 2:] - f[..., :, :-2]
    dr = f[..., 2:, :] - f[..., :-2, :]
    dcol = (dc[..., :-2, :] + 2 * dc[..., 1:-1, :] + dc[..., 2:, :]) * np.float32(1 / 8)
    drow = (dr[..., :-2] + 2 * dr[..., 1:-1] + dr[..., 2:]) * np.float32(1 / 8)
    return dcol, drow


def _erode(mask: npt.NDArray[np.bool_]) -> npt.NDArray[np.bool_]:
    """Interior (..., H-2, W-2) texels whose 3 x 3 neighbourhood is all True."""
    m = mask[..., :-2, :-2] & mask[..., :-2, 1:-1] & mask[..., :-2, 2:]
    m &= mask[..., 1:-1, :-2] & mask[..., 1:-1, 1:-1] & mask[..., 1:-1, 2:]
    m &= mask[..., 2:, :-2] & mask[..., 2:, 1:-1] & mask[..., 2:, 2:]
    return m


CURL_TEXELS = 1 << 20
"""Maps larger than this are sampled for the curl test in 128 x 128 tiles spread evenly."""


def _curl_tiles(n: npt.NDArray[np.float32], valid: npt.NDArray[np.bool_], *, tile: int = 128,
                budget: int = CURL_TEXELS) -> tuple[npt.NDArray[np.float32],
                                                    npt.NDArray[np.bool_]]:
    """The whole map as one tile, or up to ``budget`` texels of evenly spread tiles."""
    H, W = valid.shape
    if H * W <= budget or H < tile + 2 or W < tile + 2:
        return n[None], valid[None]
    count = max(1, budget // (tile + 2) ** 2)
    side = max(1, int(math.sqrt(count)))
    r0 = np.linspace(0, H - tile - 2, side).astype(np.intp)
    c0 = np.linspace(0, W - tile - 2, side).astype(np.intp)
    nt = np.stack([n[r:r + tile + 2, c:c + tile + 2] for r in r0 for c in c0])
    vt = np.stack([valid[r:r + tile + 2, c:c + tile + 2] for r in r0 for c in c0])
    return nt, vt


def curl_scores(n: npt.NDArray[np.float32], valid: npt.NDArray[np.bool_], *,
                noise: float) -> dict[str, Any]:
    """How far the slope field of ``n`` is from a gradient, for four channel readings.

    A map made from a height field stores the slopes ``p = -x/z = S dh/dcol`` and
    ``q = y/z = S dh/drow`` (opengl); a gradient field has zero curl ``dp/drow - dq/dcol``.
    Read in the wrong convention (``q`` negated) the curl is ``2 S d2h/dcol drow``, which is
    large wherever the height varies along both axes. Red and green swapped gives a Laplacian
    instead. The derivatives are Sobel-like with the smoothing crossed, so that a field made
    with any separable kernel has exactly zero curl. Scores are medians of ``|curl|`` over
    texels where any reading shows structure above ``noise``.

    Returns
    -------
    dict
        ``scores`` per reading (``opengl``, ``directx``, ``swapped_opengl``,
        ``swapped_directx``) and ``texels`` (how many texels were used).
    """
    x, y, z = n[..., 0], n[..., 1], n[..., 2]
    ok = valid & (z > 0.2)
    inv = np.where(ok, 1.0 / np.where(ok, z, 1), 0).astype(np.float32)
    p, q = -x * inv, y * inv
    ps, qs = -y * inv, x * inv  # red and green swapped
    inner = _erode(ok)
    out: dict[str, Any] = {"texels": 0, "scores": {}}
    if inner.size == 0 or not inner.any():
        return out
    curls = {}
    for name, (a, b) in {"": (p, q), "swapped_": (ps, qs)}.items():
        _, da_drow = _sobel(a)
        db_dcol, _ = _sobel(b)
        curls[name + "opengl"] = np.abs(da_drow - db_dcol)[inner]
        curls[name + "directx"] = np.abs(da_drow + db_dcol)[inner]
    biggest = np.maximum.reduce(list(curls.values()))
    use = biggest > 3 * noise
    count = int(use.sum())
    out["texels"] = count
    if count:
        out["scores"] = {k: float(np.median(v[use])) for k, v in curls.items()}
    return out


def _decode(pixels: npt.NDArray[Any], bits: int, is_float: bool, convention: str,
            signed: bool) -> npt.NDArray[np.float32]:
    if is_float:
        return decode_normals(pixels, bits=32, convention=convention, signed=signed)
    return decode_normals(pixels, bits=bits, convention=convention)


def validate_map(
    pixels: npt.NDArray[Any],
    *,
    bits: int,
    is_float: bool | None = None,
    options: ValidateOptions = ValidateOptions(),  # noqa: B008 - frozen, never mutated
    mesh: Any = None,
) -> Report:
    """Run every check on an encoded normal map (and, with ``mesh``, against its frames).

    Parameters
    ----------
    pixels : (H, W, C) uint8, uint16 or float
        The stored texels; C >= 3 (alpha, when present, marks empty texels with 0).
    bits : int
        8, 16 or 32; 16 with ``is_float`` means half floats.
    is_float : bool, optional
        Default: True for float arrays.
    options : ValidateOptions
    mesh : nmbake.mesh.Mesh, optional
        The mesh the map belongs to (UVs needed; tangents computed with MikkTSpace when
        absent, as glTF prescribes for renderers).

    Returns
    -------
    Report

    Examples
    --------
    >>> flat = np.full((8, 8, 3), (128, 128, 255), np.uint8)
    >>> validate_map(flat, bits=8).passed
    True
    >>> validate_map(flat[..., ::-1], bits=8).failed
    ['low_z', 'channel_order', 'tangent_space']
    """
    o = options
    px = np.asarray(pixels)
    if px.ndim == 2:
        px = px[:, :, None]
    if is_float is None:
        is_float = bool(np.issubdtype(px.dtype, np.floating))
    H, W, C = px.shape
    failures = np.zeros((H, W), np.uint8)
    convention = o.convention or "opengl"
    checks: list[Check] = []
    info: dict[str, Any] = {"size": [W, H], "bits": bits, "float": is_float,
                            "convention_expected": convention}
    if convention not in CONVENTIONS:
        raise ValueError(f"convention must be one of {CONVENTIONS}, not {convention!r}")
    if C < 3:
        checks.append(Check("format", C, 3, False, True,
                            f"{C} channel(s): a normal map needs RGB"))
        return Report(checks, failures, None, info)
    finite = np.isfinite(px[..., :3]).all(axis=2) if is_float else np.ones((H, W), bool)
    nonfinite = int((~finite).sum())
    checks.append(Check("format", C, 3, nonfinite == 0, True,
                        "RGB" + ("A" if C > 3 else "") +
                        (f", {nonfinite} texels NaN or infinite" if nonfinite else ""),
                        {"nonfinite": nonfinite}))
    rgb = np.where(finite[..., None], px[..., :3], 0) if nonfinite else px[..., :3]
    n = _decode(rgb, bits, is_float, convention, o.signed)

    empty = (px[..., 3] == 0) if C > 3 else np.zeros((H, W), bool)
    empty |= (rgb == 0).all(axis=2)
    empty |= ~finite

    # With a mesh, the map only matters inside its UV triangles.
    raster = None
    if mesh is not None and getattr(mesh, "uvs", None) is not None:
        from nmbake.raster import rasterize

        raster = rasterize(mesh.uvs, mesh.triangles, W, H)
        region = raster.mask
    else:
        region = np.ones((H, W), bool)
    n_region = int(region.sum())
    valid = region & ~empty
    nv = int(valid.sum())

    checks.append(_le("empty", _share(empty & region, n_region), o.max_empty,
                      "share of texels that are empty (alpha 0 or black)"))
    if _share(empty & region, n_region) > o.max_empty:
        failures[empty & region] |= FAIL_EMPTY
    if nv == 0:
        checks.append(Check("texels", 0, 1, False, True, "no texel holds a value"))
        return Report(checks, failures, None if raster is None else raster.mask, info)

    v = n[valid]
    length = np.sqrt(np.einsum("ij,ij->i", v, v))
    maxcode = 1.0 / (2**bits - 1) if not is_float else 5e-4
    flat = (np.abs(v[:, 0]) <= 2.5 * maxcode) & (np.abs(v[:, 1]) <= 2.5 * maxcode) & (
        v[:, 2] > 0)
    flat_share = _share(flat, nv)
    if o.max_flat is None:
        checks.append(Check("flat", flat_share, None, True, False,
                            "share of flat texels (reported only)"))
    else:
        checks.append(_le("flat", flat_share, o.max_flat, "share of flat texels"))

    # Blue tint: z <= 0 never happens in a tangent-space map; z near 0 rarely.
    zneg = v[:, 2] <= 0
    zlow = v[:, 2] < o.low_z
    checks.append(_le("negative_z", _share(zneg, nv), o.max_negative_z,
                      "share of texels with z <= 0 (blue at or below mid-grey)"))
    checks.append(_le("low_z", _share(zlow, nv), o.max_low_z,
                      f"share of texels with z < {o.low_z}"))
    bad = np.zeros(nv, np.uint8)
    bad[zlow] |= FAIL_Z

    # Unit length against the quantisation bound of the depth.
    bound = length_bound(bits, is_float)
    dev = np.abs(length - 1.0)
    limit = o.length_tolerance * bound * 1.001 + 1e-7
    p99 = float(np.percentile(dev, 99))
    checks.append(Check(
        "unit_length", _r(p99, 7), _r(limit, 7), bool(p99 <= limit), True,
        "99th percentile of ||n| - 1| against the quantisation bound",
        {"mean": _r(dev.mean(), 7), "p99": _r(p99, 7), "max": _r(dev.max(), 7),
         "bound": _r(bound, 7), "share_over": _share(dev > limit, nv),
         "mean_length": _r(length.mean())}))
    bad[dev > limit] |= FAIL_LENGTH

    # Truncation: floor(x * M) biases every component down by half a step on average, so
    # |n| shrinks by about (x + y + z) / M; rounding leaves no bias. Measured on texels that
    # are plausibly quantised unit vectors; flat texels at 127 (not 128) are the other sign.
    if not is_float:
        m = 2**bits - 1
        near = dev <= 3 * bound
        half = m // 2
        codes = rgb[valid][:, :2]
        lo_flat = int(((codes[:, 0] == half) & (codes[:, 1] == half)).sum())
        hi_flat = int(((codes[:, 0] == half + 1) & (codes[:, 1] == half + 1)).sum())
        detail: dict[str, Any] = {"flat_at_half_minus": lo_flat, "flat_at_half_plus": hi_flat}
        if near.sum() >= 64:
            s = v[near].sum(axis=1)
            score = float(-(length[near] - 1.0).mean() * m / max(float(s.mean()), 1e-3))
        else:
            score = 0.0
        flat_trunc = lo_flat >= max(16, 0.01 * nv) and lo_flat > 4 * hi_flat
        if flat_trunc:
            score = max(score, 1.0)
        detail["texels"] = int(near.sum())
        checks.append(Check("rounding", _r(score, 4), o.max_truncation,
                            bool(score <= o.max_truncation), True,
                            "truncation score (0 = rounded, 1 = truncated)"
                            + (f"; {lo_flat} flat texels at {half} instead of {half + 1}"
                               if flat_trunc else ""), detail))
    else:
        checks.append(Check("rounding", None, o.max_truncation, True, False,
                            "float map: no rounding"))

    # Signed or 0..1 float storage: try both readings, keep the one with unit vectors.
    if is_float:
        raw = rgb[valid].astype(np.float32)
        neg_share = _share((raw < -1e-4).any(axis=1), nv)
        other = raw * 2 - 1 if o.signed else (raw + 1) / 2
        other_len = np.sqrt(np.einsum("ij,ij->i", other, other))
        fit_declared = float(np.median(dev))
        fit_other = float(np.median(np.abs(other_len - 1.0)))
        wrong = (neg_share > 0.001 and not o.signed) or (
            fit_other < 0.01 and fit_declared > 10 * max(fit_other, bound))
        expected = "-1..1" if o.signed else "0..1"
        found_enc = ("0..1" if o.signed else "-1..1") if wrong else expected
        checks.append(Check(
            "float_encoding", found_enc, expected, not wrong, True,
            f"float encoding found {found_enc}, expected {expected}"
            + (" (negative values in a 0..1 map)" if neg_share > 0.001 and not o.signed
               else ""),
            {"negative_share": neg_share, "median_dev_declared": _r(fit_declared),
             "median_dev_other": _r(fit_other)}))
    else:
        checks.append(Check("float_encoding", None, None, True, False, "integer map"))

    # Channel order: z dominates a tangent-space map; if another channel does, they moved.
    means = [float(v[:, k].mean()) for k in range(3)]
    top = int(np.argmax(means))
    order_msg = "blue holds z"
    swapped = top != 2 and means[top] > 0.5 and means[2] < 0.5
    if swapped:
        order_msg = f"z is in {'RGB'[top]}: channels swapped (e.g. BGR read as RGB)"

    # Green convention (and red/green swaps) from the curl of the slope field.
    nfull = np.where(valid[..., None], n, 0)
    noise = 2.0 / (2**bits - 1) if not is_float else 2e-4
    curl = curl_scores(*_curl_tiles(nfull, valid), noise=noise)
    scores = curl["scores"]
    found, confidence = "undetermined", 0.0
    rg_swapped = False
    min_texels = max(64, int(0.001 * min(nv, CURL_TEXELS)))
    if curl["texels"] >= min_texels and scores:
        gl, dx = scores["opengl"], scores["directx"]
        sgl, sdx = scores["swapped_opengl"], scores["swapped_directx"]
        best, worst = min(gl, dx), max(gl, dx)
        confidence = 1.0 - best / worst if worst > 0 else 0.0
        if min(sgl, sdx) < 0.25 * best and not swapped:
            rg_swapped = True
            best, worst = min(sgl, sdx), max(sgl, sdx)
            confidence = 1.0 - best / worst if worst > 0 else 0.0
            relative = "opengl" if sgl <= sdx else "directx"
        else:
            relative = "opengl" if gl <= dx else "directx"
        if confidence >= o.min_convention_confidence:
            # Scores are of the map decoded in the expected convention: "opengl" = as expected.
            found = convention if relative == "opengl" else (
                "directx" if convention == "opengl" else "opengl")
    if rg_swapped:
        order_msg = "red and green swapped (the slopes integrate only with x and y exchanged)"
    order = "xyz"
    if swapped:
        order = "".join({top: "z", 2: "xyz"[top]}.get(k, "xyz"[k]) for k in range(3))
    elif rg_swapped:
        order = "yxz"
    checks.append(Check("channel_order", order, "xyz", not (swapped or rg_swapped), True,
                        order_msg + " (what R, G, B hold)",
                        {"mean_rgb_decoded": [_r(x, 4) for x in means]}))
    # The curl test presumes a tangent-space map of a surface; on anything else it is noise.
    applies = float(v[:, 2].mean()) >= o.min_mean_z and not swapped
    if not applies:
        found, confidence = "undetermined", 0.0
    conv_ok = found in ("undetermined", convention)
    checks.append(Check(
        "green_convention", found, convention, conv_ok, applies,
        f"found {found} (confidence {confidence:.2f}, needs "
        f"{o.min_convention_confidence}), expected {convention}",
        {"confidence": _r(confidence, 4), "texels": curl["texels"],
         "curl": {k: _r(s, 7) for k, s in scores.items()}}))
    info["convention_found"] = found
    info["convention_confidence"] = _r(confidence, 4)

    # Object/world space: those maps point every way; tangent space points out (z ~ 1).
    mean_z = float(v[:, 2].mean())
    blue_top = _share((v[:, 2] >= v[:, 0]) & (v[:, 2] >= v[:, 1]), nv)
    checks.append(Check(
        "tangent_space", _r(mean_z, 4), o.min_mean_z, bool(mean_z >= o.min_mean_z), True,
        "mean z (an object- or world-space map averages near 0)",
        {"mean_xyz": [_r(x, 4) for x in means], "std_xyz": [_r(v[:, k].std(), 4)
                                                           for k in range(3)],
         "blue_dominant_share": blue_top}))

    flat_fail = failures.reshape(-1)
    vidx = np.flatnonzero(valid)
    flat_fail[vidx] |= bad

    if mesh is not None:
        checks += _mesh_checks(mesh, n, valid, raster, failures, o)
    return Report(checks, failures, None if raster is None else raster.mask, info)


def _mesh_checks(mesh: Any, n: npt.NDArray[np.float32], valid: npt.NDArray[np.bool_],
                 raster: Any, failures: npt.NDArray[np.uint8],
                 o: ValidateOptions) -> list[Check]:
    """Checks of the map against the mesh's UVs and tangent frames."""
    from nmbake.raster import interpolate_frames, shade

    checks: list[Check] = []
    H, W = valid.shape
    if mesh.uvs is None or raster is None:
        checks.append(Check("mesh_uvs", 0, None, False, True,
                            "the mesh has no UVs, so the map cannot belong to it"))
        return checks
    tri = mesh.triangles
    computed = False
    if mesh.normals is None:
        from nmbake.mesh import smooth_normals

        mesh = mesh.replace(normals=smooth_normals(mesh.positions, tri))
    if mesh.tangents is None:
        from nmbake.tangents import mesh_with_tangents

        mesh, _ = mesh_with_tangents(mesh)
        tri = mesh.triangles
        computed = True
        raster = _reraster(mesh, W, H)
    flat_fail = failures.reshape(-1)
    cov = raster.coverage
    covered = raster.n_covered
    total = W * H
    checks.append(Check("gutter", _share(cov == 0, total), None, True, False,
                        "share of texels outside every UV triangle (not judged)",
                        {"covered_texels": covered}))

    overlap = cov > 1
    ov_share = _share(overlap, max(covered, 1))
    checks.append(_le("uv_overlap", ov_share, o.max_overlap,
                      "share of covered texels inside more than one UV triangle",
                      texels=int(overlap.sum())))
    failures[overlap] |= FAIL_OVERLAP

    # Frames: unit T orthogonal to N, w = +-1, and w agreeing with the UV winding.
    tan = mesh.tangents.astype(np.float64)
    nrm = mesh.normals.astype(np.float64)
    t3, w = tan[:, :3], tan[:, 3]
    nlen = np.linalg.norm(nrm, axis=1)
    tlen = np.linalg.norm(t3, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        ortho = np.abs(np.einsum("ij,ij->i", t3, nrm)) / (tlen * nlen)
    invalid = ~(np.isfinite(tan).all(axis=1) & (np.abs(tlen - 1) <= 1e-2) & (ortho <= 1e-2)
                & (np.abs(np.abs(w) - 1) <= 1e-3))
    inv_share = _share(invalid, len(tan))
    checks.append(_le("frames", inv_share, o.max_invalid_frames,
                      "share of vertices with an invalid tangent frame"
                      + (" (tangents computed: the mesh had none)" if computed else ""),
                      invalid=int(invalid.sum()), computed=computed))
    uv = mesh.uvs.astype(np.float64)[tri]
    uv_area = (uv[:, 1, 0] - uv[:, 0, 0]) * (uv[:, 2, 1] - uv[:, 0, 1]) - (
        uv[:, 1, 1] - uv[:, 0, 1]) * (uv[:, 2, 0] - uv[:, 0, 0])
    wt = np.sign(w[tri])
    live = uv_area != 0
    wrong = live & ((wt != np.sign(uv_area)[:, None]).any(axis=1))
    wrong_share = _share(wrong, int(live.sum()))
    checks.append(_le("handedness", wrong_share, o.max_wrong_handedness,
                      "share of triangles whose w disagrees with their UV winding",
                      triangles=int(wrong.sum())))
    frame_bad_tri = wrong | invalid[tri].any(axis=1)
    on_bad = frame_bad_tri[raster.triangle]
    flat_fail[raster.index[on_bad]] |= FAIL_FRAME

    mirrored = (w[tri] < 0).any(axis=1)[raster.triangle]
    mir_share = _share(mirrored, max(covered, 1))
    if o.max_mirrored is None:
        checks.append(Check("mirrored", mir_share, None, True, False,
                            "share of covered texels on mirrored charts (w < 0; not judged)"))
    else:
        checks.append(_le("mirrored", mir_share, o.max_mirrored,
                          "share of covered texels on mirrored charts (w < 0)"))

    # Facing: the shaded normal from the interpolated frame points out of the surface.
    t, b, nn = interpolate_frames(raster, tri, mesh.normals, mesh.tangents)
    nmap = n.reshape(-1, 3)[raster.index]
    ok = valid.reshape(-1)[raster.index]
    shaded = shade(nmap, t, b, nn)
    facing = np.einsum("ij,ij->i", shaded, nn)
    back = ok & ~(facing > 0)
    checks.append(_le("facing", _share(back, max(int(ok.sum()), 1)), o.max_backfacing,
                      "share of covered texels whose shaded normal faces into the surface",
                      texels=int(back.sum())))
    flat_fail[raster.index[back]] |= FAIL_FACING

    checks.append(_seam_check(mesh, raster, shaded, ok, failures, o))
    return checks


def _reraster(mesh: Any, W: int, H: int) -> Any:
    from nmbake.raster import rasterize

    return rasterize(mesh.uvs, mesh.triangles, W, H)


def seam_edges(mesh: Any) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64], int]:
    """Edges where two triangles meet in 3D but not in UV, with the same normals.

    Returns
    -------
    pairs : (S, 4) int64
        ``(face_a, corner_a, face_b, corner_b)``: the edge runs from corner ``c`` to corner
        ``c + 1`` of face ``a``, and the other way round in face ``b``.
    ends_b : (S, 2) int64
        Face b's vertices at face a's edge start and end (same positions).
    hard : int
        Seam edges skipped because the normals differ (hard edges, where shading breaks
        anyway).
    """
    tri = mesh.triangles
    _, pid = np.unique(mesh.positions, axis=0, return_inverse=True)
    pid = pid.reshape(-1)
    a = tri.reshape(-1)
    bnext = np.roll(tri, -1, axis=1).reshape(-1)
    pa, pb = pid[a], pid[bnext]
    lo, hi = np.minimum(pa, pb), np.maximum(pa, pb)
    key = lo.astype(np.int64) * (int(pid.max()) + 1) + hi
    order = np.argsort(key, kind="stable")
    ks = key[order]
    same = np.flatnonzero((ks[1:] == ks[:-1]) & (pa[order][1:] != pb[order][1:]))
    # Keep only edges with exactly two sides (manifold), opposite directions.
    single = np.ones(len(same), bool)
    if len(same) > 1:
        single[1:] &= ks[same[1:]] != ks[same[:-1]]
        single[:-1] &= ks[same[:-1]] != ks[same[1:]]
    same = same[single]
    ea, eb = order[same], order[same + 1]
    opposite = (pa[ea] == pb[eb]) & (pb[ea] == pa[eb])
    ea, eb = ea[opposite], eb[opposite]
    va0, va1 = a[ea], bnext[ea]
    vb0, vb1 = bnext[eb], a[eb]  # face b's vertices at a's start and end
    uv = mesh.uvs
    seam = (np.abs(uv[va0] - uv[vb0]).max(axis=1) > 0) | (np.abs(uv[va1] - uv[vb1]).max(axis=1)
                                                          > 0)
    nrm = mesh.normals
    smooth = (np.abs(nrm[va0] - nrm[vb0]).max(axis=1) <= 1e-4) & (
        np.abs(nrm[va1] - nrm[vb1]).max(axis=1) <= 1e-4)
    hard = int((seam & ~smooth).sum())
    keep = seam & smooth
    pairs = np.stack([ea[keep] // 3, ea[keep] % 3, eb[keep] // 3, eb[keep] % 3], axis=1)
    return pairs, np.stack([vb0[keep], vb1[keep]], axis=1), hard


def _seam_check(mesh: Any, raster: Any, shaded: npt.NDArray[np.float32],
                ok: npt.NDArray[np.bool_], failures: npt.NDArray[np.uint8],
                o: ValidateOptions) -> Check:
    """Compare shaded normals just inside both sides of every smooth UV seam."""
    W, H = raster.width, raster.height
    pairs, ends_b, hard = seam_edges(mesh)
    if len(pairs) == 0:
        return Check("seams", None, o.max_seam_deg, True, False,
                     "no smooth UV seams" + (f" ({hard} hard-edge seams skipped)" if hard
                                             else ""), {"hard_edges": hard})
    tri = mesh.triangles
    uv = mesh.uvs.astype(np.float64)
    fa, ca, fb = pairs[:, 0], pairs[:, 1], pairs[:, 2]
    va0 = tri[fa, ca]
    va1 = tri[fa, (ca + 1) % 3]
    vb0, vb1 = ends_b[:, 0], ends_b[:, 1]
    scale = np.array([W, H], np.float64)
    # Samples per edge: about one per texel along the longer of its two UV images, 2..64.
    len_a = np.linalg.norm((uv[va1] - uv[va0]) * scale, axis=1)
    len_b = np.linalg.norm((uv[vb1] - uv[vb0]) * scale, axis=1)
    k = np.clip(np.ceil(np.maximum(len_a, len_b)), 2, 64).astype(np.int64)
    e = np.repeat(np.arange(len(pairs)), k)
    t = (np.arange(int(k.sum())) - np.repeat(np.cumsum(k) - k, k) + 0.5) / np.repeat(k, k)

    slot = np.full(W * H, -1, np.int64)
    slot[raster.index] = np.arange(raster.n_covered)

    def sample(f: npt.NDArray[np.int64], v0: npt.NDArray[np.int64], v1: npt.NDArray[np.int64],
               inset: float) -> npt.NDArray[np.int64]:
        p = uv[v0[e]] + (uv[v1[e]] - uv[v0[e]]) * t[:, None]
        centroid = uv[tri[f[e]]].mean(axis=1)
        d = (centroid - p) * scale
        dl = np.linalg.norm(d, axis=1, keepdims=True)
        p = p + d / np.maximum(dl, 1e-12) * np.minimum(dl, inset) / scale
        col = np.floor(p[:, 0] * W).astype(np.int64)
        row = np.floor((1 - p[:, 1]) * H).astype(np.int64)
        inside = (col >= 0) & (col < W) & (row >= 0) & (row < H)
        s = np.full(len(p), -1, np.int64)
        s[inside] = slot[row[inside] * W + col[inside]]
        return s

    def angle(i: npt.NDArray[np.int64], j: npt.NDArray[np.int64]) -> npt.NDArray[np.float64]:
        c = np.clip(np.einsum("ij,ij->i", shaded[i], shaded[j]).astype(np.float64), -1, 1)
        return np.degrees(np.arccos(c))

    # Across the seam: just inside each side. The map's own variation over the same distance
    # (one side, from just inside to further in) is the baseline a correct map shows anyway.
    inset = o.seam_inset
    sa, sb = sample(fa, va0, va1, inset), sample(fb, vb0, vb1, inset)
    sa2, sb2 = sample(fa, va0, va1, 3 * inset), sample(fb, vb0, vb1, 3 * inset)
    use = (sa >= 0) & (sb >= 0) & (sa2 >= 0) & (sb2 >= 0)
    use[use] &= ok[sa[use]] & ok[sb[use]] & ok[sa2[use]] & ok[sb2[use]]
    if not use.any():
        return Check("seams", None, o.max_seam_deg, True, False,
                     "seam samples fell outside the covered texels", {"edges": len(pairs)})
    sa, sb, sa2, sb2 = sa[use], sb[use], sa2[use], sb2[use]
    pos = mesh.positions.astype(np.float64)

    def where(i: npt.NDArray[np.int64]) -> npt.NDArray[np.float64]:
        corners = pos[tri[raster.triangle[i]]]
        return np.einsum("ij,ijk->ik", raster.bary[i].astype(np.float64), corners)

    pa, pb, pa2, pb2 = where(sa), where(sb), where(sa2), where(sb2)
    across = angle(sa, sb)
    d_across = np.linalg.norm(pa - pb, axis=1)
    # The map's own rate of turning (degrees per unit length) just inside each side, applied
    # to the distance across: what a correct map shows between these two texels anyway.
    rate_a = angle(sa, sa2) / np.maximum(np.linalg.norm(pa - pa2, axis=1), 1e-12)
    rate_b = angle(sb, sb2) / np.maximum(np.linalg.norm(pb - pb2, axis=1), 1e-12)
    within = (rate_a + rate_b) / 2 * d_across
    excess = across - within
    value = float(excess.mean())
    off = excess > o.max_seam_deg
    flat_fail = failures.reshape(-1)
    flat_fail[raster.index[sa[off]]] |= FAIL_SEAM
    flat_fail[raster.index[sb[off]]] |= FAIL_SEAM
    return _le("seams", value, o.max_seam_deg,
               "mean angle (degrees) between shaded normals across smooth UV seams, beyond "
               "the map's own variation over the same distance",
               edges=len(pairs), samples=int(len(across)), across_mean=_r(across.mean(), 3),
               expected_mean=_r(within.mean(), 3), p95=_r(np.percentile(excess, 95), 3),
               max=_r(excess.max(), 3), hard_edges_skipped=hard)


HEAT_COLOURS = (
    (FAIL_EMPTY, (40, 80, 255)),
    (FAIL_OVERLAP, (0, 230, 230)),
    (FAIL_FRAME, (160, 0, 255)),
    (FAIL_LENGTH, (255, 150, 0)),
    (FAIL_SEAM, (255, 255, 0)),
    (FAIL_FACING, (255, 0, 255)),
    (FAIL_Z, (255, 0, 0)),
)
"""Heat-map colour of each failure bit; later entries are drawn over earlier ones."""


def heatmap(report: Report, pixels: npt.NDArray[Any] | None = None) -> npt.NDArray[np.uint8]:
    """An RGB picture of the per-texel failures.

    Passing texels show the map itself, darkened to a third (or mid-grey without it); the
    gutter is black; failing texels take the colour of :data:`HEAT_COLOURS`.
    """
    f = report.failures
    H, W = f.shape
    if pixels is not None and pixels.ndim == 3 and pixels.shape[2] >= 3:
        p = np.asarray(pixels)[..., :3]
        if np.issubdtype(p.dtype, np.integer):
            base = p.astype(np.float32) / np.iinfo(p.dtype).max
        else:
            base = np.clip(np.nan_to_num(p.astype(np.float32)), 0, 1)
        out = (base * 85).astype(np.uint8)
    else:
        out = np.full((H, W, 3), 85, np.uint8)
    if report.covered is not None:
        out[~report.covered] = 0
    for bit, colour in HEAT_COLOURS:
        out[(f & bit) != 0] = colour
    return out
