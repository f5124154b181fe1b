"""Mip chains of normal maps in vector space, and the roughness they should carry (Toksvig).

Each level is the renormalised mean of the unit vectors of the level above (the conventions), never
the mean of encoded channels. Level sizes follow the GPU rule that DDS and KTX2 require,
``max(1, size // 2)``: a 2x2 box, and where a size is odd the last row or column is taken once
more, into the last texel (its footprint is three texels wide there), so no texel is dropped.

Averaging unit vectors shortens them, and the shortening measures how much the surface varies
under the texel. :func:`roughness_mips` folds it into roughness as Godot's importer does
(``Image::generate_mipmap_roughness``, after Frostbite's and The Order: 1886's notes): the mean
of the source unit normals over the texel's footprint has length ``r``; a von Mises-Fisher lobe
of that mean length has ``kappa = (3r - r^3) / (1 - r^2)`` and variance ``0.25 / kappa``, and
``roughness' = sqrt(roughness^2 + min(3 * variance, 0.4^2))`` (docs/engine-formats.md).

>>> levels = mip_chain(np.tile(np.float32([0, 0, 1]), (5, 3, 1)))
>>> [lv.shape[:2] for lv in levels]
[(5, 3), (2, 1), (1, 1)]
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

Array = npt.NDArray[np.float32]

VARIANCE_LIMIT = np.float32(0.4 * 0.4)
"""Godot's cap on the variance added to roughness squared (``threshold`` 0.4, squared)."""


def level_sizes(height: int, width: int) -> list[tuple[int, int]]:
    """(height, width) of every level from the full size down to 1x1, halving by the GPU rule.

    >>> level_sizes(4, 8)
    [(4, 8), (2, 4), (1, 2), (1, 1)]
    """
    sizes = [(height, width)]
    while sizes[-1] != (1, 1):
        h, w = sizes[-1]
        sizes.append((max(1, h // 2), max(1, w // 2)))
    return sizes


def _halve_axis(a: Array, axis: int) -> Array:
    """Sum of pairs along ``axis`` (0 or 1); an odd last element joins the last pair."""
    n = a.shape[axis]
    if n == 1:
        return a
    half = n // 2
    if axis == 0:
        total = a[0 : 2 * half : 2] + a[1 : 2 * half : 2]
        if n % 2:
            total[-1] += a[-1]
    else:
        total = a[:, 0 : 2 * half : 2] + a[:, 1 : 2 * half : 2]
        if n % 2:
            total[:, -1] += a[:, -1]
    return total


def _counts(n: int) -> npt.NDArray[np.float32]:
    """Texels of the level above under each texel along one axis: 2, and 3 at an odd end."""
    if n == 1:
        return np.ones(1, dtype=np.float32)
    count = np.full(n // 2, 2, dtype=np.float32)
    if n % 2:
        count[-1] = 3
    return count


def box_halve(a: npt.ArrayLike) -> Array:
    """One level down: the mean over each texel's 2x2 footprint (3 wide at an odd edge).

    Works on (H, W) and (H, W, C) arrays; computed in cache-sized strips of rows.

    >>> box_halve(np.float32([[0, 2, 4]])).tolist()
    [[2.0]]
    """
    arr = np.asarray(a, dtype=np.float32)
    h, w = arr.shape[:2]
    out = np.empty((max(1, h // 2), max(1, w // 2), *arr.shape[2:]), dtype=np.float32)
    rows_in = 2 if h > 1 else 1
    for rows in strips(out.shape[0], arr[0].size * rows_in):
        stop = rows.stop * rows_in + (1 if rows.stop == out.shape[0] and h > 1 and h % 2 else 0)
        out[rows] = _halve_axis(_halve_axis(arr[rows.start * rows_in:stop], 0), 1)
    counts_h, counts_w = _counts(h), _counts(w)
    if (counts_h == counts_h[0]).all() and (counts_w == counts_w[0]).all():
        out *= np.float32(1 / counts_h[0]) * np.float32(1 / counts_w[0])
        return out
    weight = np.outer(1 / counts_h, 1 / counts_w).astype(np.float32)
    out *= weight[..., None] if out.ndim == 3 else weight
    return out


def length_squared(v: npt.ArrayLike, *, out: Array | None = None) -> Array:
    """``x² + y² + z²`` of vectors along the last axis (three strided products: faster than
    ``einsum`` or ``norm`` on a (..., 3) array), into ``out`` when given."""
    a = np.asarray(v, dtype=np.float32)
    x, y, z = a[..., 0], a[..., 1], a[..., 2]
    out = np.multiply(x, x, out=out)
    tmp = y * y
    out += tmp
    np.multiply(z, z, out=tmp)
    out += tmp
    return out


def normalise(v: npt.ArrayLike, *, inplace: bool = False) -> Array:
    """Unit vectors along the last axis; a zero vector (normals that cancel) becomes +z.

    ``inplace`` scales ``v`` itself (a float32 array the caller owns) instead of a copy.
    """
    if inplace and isinstance(v, np.ndarray) and v.dtype == np.float32 and v.ndim >= 2:
        out = v
    else:
        out = np.array(v, dtype=np.float32, copy=True, ndmin=2)
    for rows in strips(out.shape[0], out.size // max(1, out.shape[0])):
        scale_to_unit(out[rows], length_squared(out[rows]))
    return out if out.shape == np.shape(v) else out.reshape(np.shape(v))


STRIP_VALUES = 1 << 18
"""Values per strip of the row-wise loops: a strip and its temporaries stay in the cache (a
2048-wide map in strips of 42 rows: 2-4x faster than whole-array passes here)."""


def strips(height: int, row_values: int) -> list[slice]:
    """Row slices covering ``height`` rows of ``row_values`` values each, in cache-sized strips.

    >>> strips(5, 1 << 17)
    [slice(0, 2, None), slice(2, 4, None), slice(4, 5, None)]
    """
    step = max(1, STRIP_VALUES // max(1, row_values))
    return [slice(i, min(i + step, height)) for i in range(0, height, step)]


def scale_to_unit(v: Array, length2: Array) -> None:
    """Scale the vectors ``v`` (..., 3) to unit length in place, given their squared lengths
    (overwritten); zero vectors become +z."""
    zero = length2 <= 0
    any_zero = bool(zero.any())
    if any_zero:
        length2[zero] = 1
    np.sqrt(length2, out=length2)
    np.divide(np.float32(1), length2, out=length2)
    v *= length2[..., None]
    if any_zero:
        v[zero] = (0.0, 0.0, 1.0)


def mip_chain(unit_normals: npt.ArrayLike, *, levels: int | None = None,
              unit: bool = False) -> list[Array]:
    """The renormalised mip chain of a normal map, level 0 (the input, renormalised) first.

    Parameters
    ----------
    unit_normals : (H, W, 3) float
        Unit vectors (tangent space, any convention: the chain does not look at signs).
    levels : int, optional
        How many levels (1 = the input only); default: all, down to 1x1.
    unit : bool
        The input already is unit length: level 0 is the input itself (not copied).

    Returns
    -------
    list of (h, w, 3) float32, sizes as :func:`level_sizes`.
    """
    n = np.asarray(unit_normals, dtype=np.float32)
    if n.ndim != 3 or n.shape[2] != 3:
        raise ValueError(f"unit_normals must be (H, W, 3), not {n.shape}")
    count = len(level_sizes(*n.shape[:2])) if levels is None else levels
    chain = [n if unit else normalise(n)]
    for _ in range(count - 1):
        chain.append(normalise(box_halve(chain[-1]), inplace=True))
    return chain


def mean_lengths(unit_normals: npt.ArrayLike, *, levels: int | None = None) -> list[Array]:
    """``|n̄|`` per level: the length of the mean of the level-0 unit vectors under each texel.

    Means of means, one 2x2 step at a time, are the footprint means (exactly for even sizes).
    Level 0 is all ones.
    """
    n = normalise(unit_normals)
    count = len(level_sizes(*n.shape[:2])) if levels is None else levels
    means, out = n, [np.ones(n.shape[:2], dtype=np.float32)]
    for _ in range(count - 1):
        means = box_halve(means)
        out.append(np.sqrt(length_squared(means)))
    return out


def vmf_variance(r: npt.ArrayLike) -> Array:
    """Variance of a von Mises-Fisher lobe whose mean vector has length ``r`` (0 where r >= 1).

    >>> float(vmf_variance(np.float32(1.0)))
    0.0
    """
    length = np.clip(np.asarray(r, dtype=np.float32), 0.0, 1.0)
    r2 = length * length
    short = length < 1
    kappa = np.divide(3 * length - length * r2, 1 - r2, out=np.ones_like(length), where=short)
    # r -> 0 (normals that cancel) makes kappa -> 0, the variance unbounded: the cap applies.
    variance = np.float32(0.25) / np.maximum(kappa, np.float32(1e-6))
    return np.where(short, variance, np.float32(0)).astype(np.float32)


def roughness_mips(roughness: npt.ArrayLike, unit_normals: npt.ArrayLike, *,
                   levels: int | None = None) -> list[Array]:
    """Roughness mips with the variance the normal map's averaging lost added back.

    Parameters
    ----------
    roughness : (H, W) float
        Perceptual roughness, 0..1, the same size as ``unit_normals``.
    unit_normals : (H, W, 3) float
        The normal map (level 0): its footprint means give the variance.
    levels : int, optional
        How many levels (as :func:`mip_chain`); default: all, down to 1x1.

    Returns
    -------
    list of (h, w) float32: level 0 as given; each further level the box mean of the one above,
    raised to ``sqrt(r^2 + min(3 * variance, 0.4^2))``, clipped to 0..1.
    """
    r0 = np.clip(np.asarray(roughness, dtype=np.float32), 0.0, 1.0)
    shape = np.shape(unit_normals)
    if r0.shape != shape[:2]:
        raise ValueError(
            f"roughness is {r0.shape[1]} x {r0.shape[0]} but the normal map is "
            f"{shape[1]} x {shape[0]}"
        )
    lengths = mean_lengths(unit_normals, levels=levels)
    out, plain = [r0], r0
    for length in lengths[1:]:
        plain = box_halve(plain)
        added = np.minimum(3 * vmf_variance(length), VARIANCE_LIMIT)
        out.append(np.sqrt(np.clip(plain * plain + added, 0.0, 1.0)).astype(np.float32))
    return out


def angles_deg(a: npt.ArrayLike, b: npt.ArrayLike, *, unit: bool = False) -> Array:
    """Angle in degrees between the vectors of ``a`` and ``b``; ``unit`` says both already
    are unit vectors (saves renormalising them).

    For unit vectors the angle is ``2 asin(|a - b| / 2)``: accurate for small angles (where
    ``arccos`` of a float32 dot product is off by up to 0.03 degrees) and a third of the work
    of ``atan2(|a x b|, a . b)``, which takes over where the angle passes 120 degrees (asin's
    slope grows there). Computed in cache-sized strips.

    >>> float(angles_deg(np.float32([1, 0, 0]), np.float32([0, 2, 0])))
    90.0
    """
    if not unit:
        a, b = normalise(a), normalise(b)
    a, b = np.broadcast_arrays(np.asarray(a, np.float32), np.asarray(b, np.float32))
    if a.ndim == 1:
        return _half_angles(a[None], b[None]).reshape(())
    out = np.empty(a.shape[:-1], dtype=np.float32)
    for rows in strips(a.shape[0], a.size // max(1, a.shape[0])):
        out[rows] = _half_angles(a[rows], b[rows])
    return out


_WIDE = np.float32(np.sin(np.radians(60.0)))
"""``|a - b| / 2`` above this (angles over 120 degrees) goes to the atan2 form."""


def _half_angles(a: Array, b: Array) -> Array:
    half = length_squared(a - b)
    np.sqrt(half, out=half)
    half *= np.float32(0.5)
    wide = half > _WIDE
    np.minimum(half, np.float32(1), out=half)
    np.arcsin(half, out=half)
    half *= np.float32(360 / np.pi)
    if wide.any():
        half[wide] = _atan2_angles(a[wide], b[wide])
    return half


def _atan2_angles(a: Array, b: Array) -> Array:
    ax, ay, az = a[..., 0], a[..., 1], a[..., 2]
    bx, by, bz = b[..., 0], b[..., 1], b[..., 2]
    cx, cy, cz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
    sin = np.sqrt(cx * cx + cy * cy + cz * cz)
    cos = ax * bx + ay * by + az * bz
    return np.degrees(np.arctan2(sin, cos)).astype(np.float32)
