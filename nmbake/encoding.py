"""Unit vectors <-> stored texels, as docs/conventions.md fixes them.

Integer maps: ``c = floor((n * 0.5 + 0.5) * (2**bits - 1) + 0.5)``, decoded as
``n = c / (2**bits - 1) * 2 - 1``; the flat normal (0, 0, 1) is (128, 128, 255) at 8 bit and
(32768, 32768, 65535) at 16 bit. Float maps hold the same 0..1 encoding, or raw -1..1 when
``signed``. Conventions: ``opengl`` stores +bitangent (image up) in green, ``directx`` stores
its negation.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

CONVENTIONS = ("opengl", "directx")
DEFAULT_CONVENTION = "opengl"
"""Green up, the conventions' default: glTF, Blender, Unity and Godot read it (Unreal: directx)."""
ZERO_SNAP = 2.0**-20
BITS = (8, 16, 32)


def dtype_for_bits(bits: int) -> np.dtype[Any]:
    """The storage dtype of a map of ``bits`` bits per channel (32 means float32)."""
    if bits == 8:
        return np.dtype(np.uint8)
    if bits == 16:
        return np.dtype(np.uint16)
    if bits == 32:
        return np.dtype(np.float32)
    raise ValueError(f"bits must be 8, 16 or 32, not {bits}")


def quantisation_bound(bits: int) -> float:
    """Largest change of ``|n|`` that rounding a unit vector to ``bits`` can cause.

    Each component moves by at most half a code step, ``1 / (2**bits - 1)`` in -1..1 units, so
    ``|n|`` moves by at most ``sqrt(3)`` times that (about 0.0068 at 8 bit).
    """
    if bits >= 32:
        return 1e-6
    return float(np.sqrt(3.0) / (2**bits - 1))


def encode_component(
    n: npt.NDArray[np.float32],
    out: npt.NDArray[Any],
    *,
    bits: int,
    signed: bool = False,
) -> None:
    """Encode components of unit vectors into ``out`` (any strided view), in place.

    Parameters
    ----------
    n : (...) float32
        Components in -1..1. Overwritten (used as scratch space).
    out : (...) uint8, uint16 or float32
        Destination, same shape as ``n``.
    bits : int
        8, 16 or 32.
    signed : bool
        Float only: store raw -1..1 instead of 0..1.
    """
    if bits == 32:
        if signed:
            out[...] = n
        else:
            np.multiply(n, 0.5, out=n)
            np.add(n, 0.5, out=n)
            out[...] = n
        return
    half = np.float32((2**bits - 1) * 0.5)
    np.multiply(n, half, out=n)
    # (n*0.5 + 0.5)*M + 0.5 = n*M/2 + (M+1)/2. The cast truncates, which is floor here: for
    # |n| <= 1 the value lies in [0.5, M + 0.5], so no clip is needed either.
    np.add(n, half + np.float32(0.5), out=n)
    out[...] = n


def encode_normals(
    normals: npt.ArrayLike,
    *,
    bits: int = 8,
    convention: str = "opengl",
    signed: bool = False,
) -> npt.NDArray[Any]:
    """Encode unit tangent-space normals (opengl axes) as texels.

    Parameters
    ----------
    normals : (..., 3) float
        Unit vectors, x = tangent, y = bitangent (image up), z = normal.
    bits : int
        8, 16 or 32 (float).
    convention : {"opengl", "directx"}
        ``directx`` stores the negated y.
    signed : bool
        Float only: raw -1..1.

    Returns
    -------
    (..., 3) uint8, uint16 or float32

    Examples
    --------
    >>> encode_normals([0.0, 0.0, 1.0]).tolist()
    [128, 128, 255]
    >>> encode_normals([0.0, 0.0, 1.0], bits=16).tolist()
    [32768, 32768, 65535]
    """
    n = np.array(normals, dtype=np.float32, copy=True)
    # Components within float noise of 0 are 0: 0 is a rounding tie (128 at 8 bit), and a
    # computed -1e-9 must not turn a flat texel into 127. 2^-20 is far below a 16-bit step.
    n[np.abs(n) < ZERO_SNAP] = 0
    np.clip(n, -1, 1, out=n)
    if convention == "directx":
        n[..., 1] *= -1
    elif convention != "opengl":
        raise ValueError(f"convention must be one of {CONVENTIONS}, not {convention!r}")
    out = np.empty(n.shape, dtype=dtype_for_bits(bits))
    encode_component(n, out, bits=bits, signed=signed)
    return out


def decode_normals(
    texels: npt.ArrayLike,
    *,
    bits: int,
    convention: str = "opengl",
    signed: bool = False,
) -> npt.NDArray[np.float32]:
    """Decode texels (first three channels) to vectors in opengl axes (not renormalised).

    Examples
    --------
    >>> [round(float(x), 4) for x in decode_normals([128, 128, 255], bits=8)]
    [0.0039, 0.0039, 1.0]
    """
    c = np.asarray(texels)[..., :3]
    if bits == 32:
        n = c.astype(np.float32, copy=True)
        if not signed:
            n = n * np.float32(2) - np.float32(1)
    else:
        n = c.astype(np.float32) * np.float32(2 / (2**bits - 1)) - np.float32(1)
    if convention == "directx":
        n[..., 1] *= -1
    elif convention != "opengl":
        raise ValueError(f"convention must be one of {CONVENTIONS}, not {convention!r}")
    return n


def to_depth(values: npt.NDArray[Any], bits: int) -> npt.NDArray[Any]:
    """Rescale a 0..1 channel (integers by their range, floats as they are) to ``bits``.

    >>> to_depth(np.array([0, 128, 255], np.uint8), 16).tolist()
    [0, 32896, 65535]
    """
    v = np.asarray(values)
    if np.issubdtype(v.dtype, np.integer):
        unit = v.astype(np.float32) / np.float32(np.iinfo(v.dtype).max)
    else:
        unit = v.astype(np.float32)
    if bits == 32:
        return unit
    m = 2**bits - 1
    return np.floor(np.clip(unit, 0, 1) * np.float32(m) + np.float32(0.5)).astype(
        dtype_for_bits(bits)
    )


def first_nonfinite(pixels: npt.NDArray[Any]) -> tuple[int, tuple[int, int] | None]:
    """How many texels have a NaN or infinite channel, and the first (row, col) of them.

    ``pixels`` is (H, W) or (H, W, C) (every channel counts: pass the ones that matter);
    integer types hold only finite values.

    >>> p = np.zeros((2, 3, 3), np.float32); p[1, 2, 0] = np.nan
    >>> first_nonfinite(p)
    (1, (1, 2))
    """
    p = np.asarray(pixels)
    if not np.issubdtype(p.dtype, np.floating):
        return 0, None
    bad = ~np.isfinite(p).all(axis=-1) if p.ndim == 3 else ~np.isfinite(p)
    count = int(bad.sum())
    if not count:
        return 0, None
    # argmax stops at the first True; argwhere would list every bad texel (a whole map's).
    r, c = np.unravel_index(int(np.argmax(bad)), bad.shape)
    return count, (int(r), int(c))
