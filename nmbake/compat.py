"""Compatibility profiles: other tools' kernels, gains, signs and rounding, reproduced.

A studio switching to nmbake can pass ``--compat gimp`` or ``--compat nvtt`` and get the maps
its old tool made. A profile fixes everything that tool fixes; options it leaves to the user
(strength, edges) stay options.

A profile computes, per texel, ``v = (x_sign * gain * S * Gx, y_sign * gain * S * Gy, z)``
with ``Gx = K * h`` and ``Gy = K^T * h`` (correlation, rows down), normalises ``v`` and
stores ``floor(n * code_scale + code_offset)`` per channel.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np

from nmbake.derivatives import Kernel


@dataclasses.dataclass(frozen=True)
class CompatProfile:
    """How another tool turns heights into texels.

    Attributes
    ----------
    name : str
    kernels : dict of str to Kernel
        The tool's filters by nmbake filter name (``"default"`` is the tool's default); the
        kernel's taps carry the tool's own gain.
    height_weights : (4,) tuple of float
        Weights of R, G, B, A giving the height of a multi-channel image.
    x_sign, y_sign : float
        Signs applied to ``S * Gx`` and ``S * Gy`` (``Gy`` is ``d/drow``, rows down).
    z : float
        The third component before normalising (1 unless the tool hard-codes another).
    code_scale, code_offset : float
        8-bit code ``floor(n * code_scale + code_offset)``.
    edges : str
        The tool's default border rule.
    convention : str
        The green-channel convention the tool's default output follows (``opengl`` when
        ``y_sign`` is +1, ``directx`` when -1); ``--convention`` flips relative to it.
    """

    name: str
    kernels: dict[str, Kernel]
    height_weights: tuple[float, float, float, float]
    x_sign: float
    y_sign: float
    z: float
    code_scale: float
    code_offset: float
    edges: str
    convention: str
    # How the tool turns an image's pixels into 0..1 float32 heights, where its own order of
    # operations matters for exact output; None: weighted channels by ``height_weights``.
    height_reader: Callable[[np.ndarray], np.ndarray] | None = None
    # The depth the tool writes, and so the only one its output is reproduced in (both write
    # 8-bit maps); ``height2normal --compat`` defaults to it.
    bits: int = 8

    def kernel(self, filter_name: str) -> Kernel:
        """The tool's kernel for ``filter_name`` (``auto`` means the tool's default)."""
        key = "default" if filter_name == "auto" else filter_name
        if key not in self.kernels:
            names = ", ".join(sorted(k for k in self.kernels if k != "default"))
            raise KeyError(
                f"--compat {self.name} has no filter {filter_name!r}; use one of {names}"
            )
        return self.kernels[key]


def _m(rows: list[list[float]]) -> np.ndarray:
    return np.asarray(rows, dtype=np.float64)


# GIMP normalmap plugin (Shawn Kirst): unnormalised kernels (Sobel gain 8, Prewitt gain 6),
# n = normalize(-S du, -S dv, 1) with dv = dh/drow (so green follows DirectX), luma height
# 0.3/0.59/0.11, clamp-to-edge unless "wrap", and truncation: (uchar)((n + 1) * 127.5).
GIMP = CompatProfile(
    name="gimp",
    kernels={
        "default": Kernel("gimp-4sample", (-0.5, 0.0, 0.5)),
        "central": Kernel("gimp-4sample", (-0.5, 0.0, 0.5)),
        "sobel": Kernel("gimp-sobel3", (-1.0, 0.0, 1.0), matrix2d=_m(
            [[-1, 0, 1], [-2, 0, 2], [-1, 0, 1]])),
        "prewitt": Kernel("gimp-prewitt3", (-1.0, 0.0, 1.0), matrix2d=_m(
            [[-1, 0, 1], [-1, 0, 1], [-1, 0, 1]])),
    },
    height_weights=(0.3, 0.59, 0.11, 0.0),
    x_sign=-1.0,
    y_sign=-1.0,
    z=1.0,
    code_scale=127.5,
    code_offset=127.5,
    edges="clamp",
    convention="directx",
)


# ---------------------------------------------------------------------------------------------
# NVIDIA Texture Tools 2.0.x: `nvcompress -tonormal -rgb -nomips IN OUT.dds` (Debian libnvtt-bin
# 2.0.8), measured bit for bit; docs/compat-nvtt.md has the measurements. Every NVTT number
# lives in this block. In nmbake's terms, with h in 0..1 (float32):
#
#   h      = sum_k (c_k * f32(1/255)) * w_k      over R, G, B, A; w = (1/3, 1/3, 1/3, 0)
#   K      = sum_b u_b * P_b / sum |.|           P_b = NVTT's "Sobel" pyramids 3, 5, 7, 9 wide
#                                                (centred in 9x9), u = (1, 1/2, 1/4, 1/8) / 1.875
#   Gx     = K (*) h   with K's centre on texel (row + 1, col + 1): NVTT 2.0 applies its 2-D
#            kernels one texel off centre (offset size // 2 - 1), so the map is shifted one
#            texel up and left; Gy the same with K^T
#   n      = normalize(+Gx, +Gy, 1/16)           no strength; red = +dh/dcol (opposite to the
#                                                textbook -dh/dcol), green = +dh/drow (opengl)
#   code   = clamp(int(255 * (0.5 * n + 0.5)), 0, 255)   truncation; flat = (127, 127, 255)
#   edges  = clamp (nvcompress default; -repeat = wrap); no mip-level renormalisation at -nomips
#
# The shift is folded into the kernel: the 9x9 K sits in the lower-right corner of an 11x11
# matrix centred as usual, whose transpose is exactly NVTT's d/drow kernel (the shift is along
# the diagonal). nvcompress also writes the height, int(255 * h), into alpha; nmbake does not.

_NVTT_BAND_WEIGHTS = (1.0, 0.5, 0.25, 0.125)  # 3x3, 5x5, 7x7, 9x9: InputOptions' default
_NVTT_SIZE = 9  # the blended kernel's window
_NVTT_OFF_CENTRE = 1  # texels by which 2.0.x misplaces the kernel (down and right)
_NVTT_Z = 1.0 / 16.0  # hard-coded in 2.0.x ("height scale")
_NVTT_HEIGHT_WEIGHTS = (1.0 / 3.0, 1.0 / 3.0, 1.0 / 3.0, 0.0)  # nvcompress -tonormal


def _nvtt_pyramid(size: int) -> np.ndarray:
    """NVTT's 'Sobel' d/dcol kernel of odd ``size``: |w| = (r + 1 - |dc|) + (r - |dr|).

    For size 3 this is the Sobel operator; 5, 7 and 9 are NVTT's larger "pyramids".
    """
    r = size // 2
    d = np.arange(-r, r + 1)
    mag = (r + 1 - np.abs(d))[None, :] + (r - np.abs(d))[:, None]
    return (np.sign(d)[None, :] * mag).astype(np.float32)


def _nvtt_blended_kernel(weights: tuple[float, float, float, float]) -> np.ndarray:
    """The 9x9 blended kernel as NVTT builds it, in float32 and in its order of operations."""
    w = np.asarray(weights, dtype=np.float32)
    w = w / np.float32(w.sum())  # setNormalFilter: weights sum to 1
    m = np.zeros((_NVTT_SIZE, _NVTT_SIZE), np.float32)
    for size, wb in zip((9, 7, 5, 3), w[::-1], strict=True):
        o = (_NVTT_SIZE - size) // 2
        m[o : o + size, o : o + size] += _nvtt_pyramid(size) * wb
    total = np.float32(0)
    for v in m.ravel():  # float32, sequential, as NVTT sums sum |w|
        total = np.float32(total + abs(v))
    return m * (np.float32(1) / total)


def _nvtt_off_centre(k: np.ndarray) -> np.ndarray:
    """Embed ``k`` so that its centre lands ``_NVTT_OFF_CENTRE`` texels down and right."""
    s = _NVTT_OFF_CENTRE
    out = np.zeros((k.shape[0] + 2 * s, k.shape[1] + 2 * s), np.float64)
    out[2 * s :, 2 * s :] = k
    return out


_NVTT_K9 = _nvtt_blended_kernel(_NVTT_BAND_WEIGHTS)



# Two steps the profile's fields give only to within float32 rounding: the order of operations
# of NVTT's height and of its 8-bit packing. Done otherwise, each moves about 1 texel in 10^5 by
# one code. The reference in tests/test_compat_nvtt.py does both NVTT's way and matches
# nvcompress bit for bit; the core packs by code_scale/code_offset, not yet by nvtt_encode.


def nvtt_heights(pixels: np.ndarray) -> np.ndarray:
    """Heights (H, W) float32 in 0..1 exactly as nvcompress 2.0 computes them from an image.

    ``pixels`` is (H, W) or (H, W, C) with C = 1 (grey), 2 (grey, alpha), 3 (RGB) or 4 (RGBA),
    uint8 or uint16. NVTT reads 8 bits per channel (of 16-bit files it keeps the high byte), a
    grey image as R = G = B, and weighs channels by ``NVTT.height_weights`` in float32:
    ``sum_k (c_k * f32(1/255)) * w_k`` with ``_NVTT_HEIGHT_WEIGHTS``.
    """
    p = np.asarray(pixels)
    if p.dtype == np.uint16:
        p = (p >> 8).astype(np.uint8)
    elif p.dtype != np.uint8:
        raise TypeError(f"nvtt_heights takes uint8 or uint16 pixels, not {p.dtype}")
    if p.ndim == 2:
        p = p[:, :, None]
    nch = p.shape[2]
    if nch == 1:
        rgba = [p[..., 0]] * 3 + [None]
    elif nch == 2:
        rgba = [p[..., 0]] * 3 + [p[..., 1]]
    elif nch in (3, 4):
        rgba = [p[..., i] for i in range(3)] + [p[..., 3] if nch == 4 else None]
    else:
        raise ValueError(f"nvtt_heights takes 1 to 4 channels, not {nch}")
    unit = np.float32(1) / np.float32(255)
    h = np.zeros(p.shape[:2], np.float32)
    for c, w in zip(rgba, _NVTT_HEIGHT_WEIGHTS, strict=True):
        # A missing alpha reads as 255 (opaque).
        v = np.full(p.shape[:2], 255, np.float32) if c is None else c.astype(np.float32)
        h += (v * unit) * np.float32(w)
    return h


def nvtt_encode(n: np.ndarray) -> np.ndarray:
    """8-bit codes of unit-vector components ``n`` (float32) as NVTT packs them.

    ``clamp(int(255 * (0.5 * n + 0.5)), 0, 255)``, each step rounded to float32 and the last
    truncated toward zero: the profile's ``floor(n * 127.5 + 127.5)`` with NVTT's rounding.
    """
    f = np.asarray(n, dtype=np.float32)
    packed = np.float32(0.5) * f + np.float32(0.5)
    return np.clip((np.float32(255) * packed).astype(np.int64), 0, 255).astype(np.uint8)


NVTT = CompatProfile(
    name="nvtt",
    kernels={
        "default": Kernel(
            "nvtt-blended-sobel",
            tuple(float(v) for v in _NVTT_K9[_NVTT_SIZE // 2]),  # centre row, for tables
            matrix2d=_nvtt_off_centre(_NVTT_K9),
        ),
    },
    height_weights=_NVTT_HEIGHT_WEIGHTS,
    x_sign=1.0,
    y_sign=1.0,
    z=_NVTT_Z,
    code_scale=127.5,
    code_offset=127.5,
    edges="clamp",
    convention="opengl",
    height_reader=nvtt_heights,
)

PROFILES: dict[str, CompatProfile] = {"gimp": GIMP, "nvtt": NVTT}
