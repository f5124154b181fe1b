"""Checks that catch broken normal maps, alone and against their mesh.

:func:`validate_map` never raises for a bad map: it returns a :class:`Report`, a list of
:class:`Check` rows (name, value, limit, status, message) and a per-texel failure mask for a
heat map. Each check is a small function in :data:`MAP_CHECKS` (or, against a mesh, in
:mod:`nmbake.validate_mesh`) taking the decoded map (:class:`MapData`) and the options.

Three kinds of status: ``fail`` for what breaks rendering (a wrong decode, swapped channels,
the wrong green convention, object space where tangent space is expected, large areas with
``z <= 0``), ``warn`` for what renderers absorb (lengths a few percent off, rare ``z <= 0``,
truncation) and for properties of the mesh's layout (overlapping or stacked UVs), ``info``
for figures reported without a verdict. ``strict`` turns every warning into a failure, for
checking fresh exports. Every limit has its default in :class:`ValidateOptions`;
``docs/validate.md`` explains each check, its range and its limits.

Texels are decoded by the conventions' rule in the *expected* convention (``opengl`` unless told
otherwise), so a correct tangent-space map decodes to unit vectors with ``z > 0``.
"""

from __future__ import annotations

import sys
from typing import Any

import numpy as np
import numpy.typing as npt

from nmbake.encoding import CONVENTIONS, DEFAULT_CONVENTION, decode_normals, first_nonfinite
from nmbake.validate_options import (  # noqa: F401 - re-exported: the module's public names
    SPACES,
    MapCheck,
    MapData,
    ValidateOptions,
    length_bound,
)
from nmbake.validate_report import (  # noqa: F401 - re-exported: the module's public names
    DIAGNOSIS_ORDER,
    FAIL_BITS,
    FAIL_EMPTY,
    FAIL_FACING,
    FAIL_FRAME,
    FAIL_LENGTH,
    FAIL_OVERLAP,
    FAIL_SEAM,
    FAIL_Z,
    HEAT_COLOURS,
    STATUSES,
    Check,
    Report,
    _r,
    _share,
    grade,
    heatmap,
    info,
    verdict,
)
from nmbake.validate_stats import median, std


def check_empty(m: MapData, o: ValidateOptions) -> Check:
    total = int(m.region.sum())
    share = _share(m.empty & m.region, total)
    c = grade("empty", share, warn=None, fail=o.max_empty, strict=False,
              message="share of texels that are empty (alpha 0 or black)")
    if c.status == "fail":
        m.failures[m.empty & m.region] |= FAIL_EMPTY
    return c


def _linear_to_srgb(c: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    c = np.clip(c, 0, 1)
    return np.where(c <= 0.0031308, c * 12.92, 1.055 * c ** (1 / 2.4) - 0.055)


def _srgb_undone_dev(v: npt.NDArray[np.float32]) -> npt.NDArray[np.float64]:
    """``| |n| - 1 |`` of the vectors once the sRGB curve is undone on their codes, in float64
    as the curve needs, strip by strip: whole, a 2048² map made about 470 MB of temporaries."""
    from nmbake.mips import strips

    out = np.empty(len(v), np.float64)
    for rows in strips(len(v), 3):
        back = _linear_to_srgb((v[rows] * 0.5 + 0.5).astype(np.float64)) * 2 - 1
        sq = np.einsum("ij,ij->i", back, back)
        out[rows] = np.abs(np.sqrt(sq, out=sq) - 1, out=sq)
    return out


def check_decode(m: MapData, o: ValidateOptions) -> Check:
    """Median ``| |n| - 1 |``: near 0 for any map written by a normal-map tool."""
    med = m.median_dev
    msg = "median ||n| - 1| (a wrong decode is off by 0.2-0.3)"
    srgb = None
    if med > o.max_decode and not (m.is_float and o.signed):
        # An sRGB-decoded map (stored codes run through the sRGB curve) comes back to unit
        # vectors when the curve is undone.
        srgb = median(_srgb_undone_dev(m.v))
        if srgb <= o.max_decode:
            msg = ("the codes went through the sRGB curve (a colour texture's decode): "
                   "re-export the map as linear data, never tagged sRGB")
    return grade("decode", med, warn=o.max_decode, fail=o.fail_decode, strict=o.strict,
                 message=msg, median_after_undoing_srgb=None if srgb is None else _r(srgb))


def check_unit_length(m: MapData, o: ValidateOptions) -> Check:
    bound = length_bound(m.bits, m.is_float)
    limit = o.length_tolerance * bound * 1.001 + 1e-7
    p99 = m.p99_dev
    over = m.dev > limit
    m.mark(over, FAIL_LENGTH)
    return grade("unit_length", p99, warn=_r(limit, 7), fail=None, strict=o.strict, nd=7,
                 message="99th percentile of ||n| - 1| against the quantisation bound "
                         "(shaders renormalise)",
                 mean=_r(m.dev.mean(), 7), p99=_r(p99, 7), max=_r(m.dev.max(), 7),
                 bound=_r(bound, 7), share_over=_share(over, m.count),
                 mean_length=_r(m.length.mean()))


def _flat_counts(codes: npt.NDArray[Any], half: int) -> tuple[int, int]:
    """How many texels hold ``half`` in red and green, and how many ``half + 1``."""
    k = codes.dtype.itemsize
    if k <= 2 and codes.dtype.byteorder != ">" and sys.byteorder == "little":
        try:  # red and green side by side read as one integer (red + green << bits), in place
            pairs = codes[:, :2].view(f"<u{2 * k}")[:, 0]
        except ValueError:  # channels not adjacent: the plain compares below
            pairs = None
        if pairs is not None:
            bits = 8 * k
            return (int(np.count_nonzero(pairs == half + (half << bits))),
                    int(np.count_nonzero(pairs == half + 1 + ((half + 1) << bits))))
    r, g = codes[:, 0], codes[:, 1]
    return int(((r == half) & (g == half)).sum()), int(((r == half + 1) & (g == half + 1)).sum())


def check_rounding(m: MapData, o: ValidateOptions) -> Check:
    """Truncation: ``floor(x * M)`` biases every component down by half a step on average.

    So ``|n|`` shrinks by about ``(x + y + z) / M``; rounding leaves no bias. Measured on
    texels that are plausibly quantised unit vectors; flat texels at 127 (not 128) are the
    other sign of it.
    """
    if m.is_float:
        return info("rounding", None, "float map: no rounding")
    bound = length_bound(m.bits)
    mx = 2**m.bits - 1
    near = m.dev <= 3 * bound
    half = mx // 2
    lo_flat, hi_flat = _flat_counts(m.codes, half)
    score = 0.0
    n_near = int(near.sum())
    if n_near >= 64:
        # Every texel is near on a sound map: index (copy) only when some are not.
        v = m.v
        s, length = v[:, 0] + v[:, 1] + v[:, 2], m.length  # = v.sum(axis=1), in 3 passes
        if n_near < m.count:
            s, length = s[near], length[near]
        score = float(-(length - 1.0).mean() * mx / max(float(s.mean()), 1e-3))
    flat_trunc = lo_flat >= max(16, 0.01 * m.count) and lo_flat > 4 * hi_flat
    if flat_trunc:
        score = max(score, 1.0)
    return grade("rounding", score, warn=o.max_truncation, fail=None, strict=o.strict, nd=4,
                 message="truncation score (0 = rounded, 1 = truncated)"
                 + (f"; {lo_flat} flat texels at {half} instead of {half + 1}"
                    if flat_trunc else ""),
                 flat_at_half_minus=lo_flat, flat_at_half_plus=hi_flat,
                 texels=n_near)


def _other_reading(raw: npt.NDArray[Any], *, signed: bool) -> tuple[int, npt.NDArray[np.float32]]:
    """How many texels have a negative channel, and ``| |n| - 1 |`` of the other float
    reading (0..1 if ``signed``, else -1..1), in cache-sized strips (no full-size copies)."""
    from nmbake.mips import strips

    out = np.empty(len(raw), np.float32)
    negative = 0
    for rows in strips(len(raw), 3):
        r = raw[rows].astype(np.float32, copy=False)
        neg = r < -1e-4
        negative += int(np.count_nonzero(neg[:, 0] | neg[:, 1] | neg[:, 2]))
        other = r * 2 - 1 if signed else (r + 1) / 2
        sq = np.einsum("ij,ij->i", other, other)
        d = np.sqrt(sq, out=sq) - 1.0
        out[rows] = np.abs(d, out=d)
    return negative, out


def check_float_encoding(m: MapData, o: ValidateOptions) -> Check:
    """Signed or 0..1 float storage: try both readings, keep the one with unit vectors."""
    if not m.is_float:
        return info("float_encoding", None, "integer map")
    negative, other_dev = _other_reading(m.codes, signed=o.signed)
    neg_share = _r(negative / m.count) if m.count else 0.0
    fit_declared = m.median_dev
    fit_other = median(other_dev)
    bound = length_bound(m.bits, True)
    wrong = (neg_share > 0.001 and not o.signed) or (
        fit_other < 0.01 and fit_declared > 10 * max(fit_other, bound))
    expected = "-1..1" if o.signed else "0..1"
    found = ("0..1" if o.signed else "-1..1") if wrong else expected
    return verdict("float_encoding", found, expected, not wrong,
                   f"float encoding found {found}, expected {expected}"
                   + (" (negative values in a 0..1 map)" if neg_share > 0.001 and not o.signed
                      else ""),
                   negative_share=neg_share, median_dev_declared=_r(fit_declared),
                   median_dev_other=_r(fit_other))


def check_negative_z(m: MapData, o: ValidateOptions) -> Check:
    zneg = m.v[:, 2] <= 0
    return grade("negative_z", _share(zneg, m.count), warn=o.max_negative_z,
                 fail=o.fail_negative_z, strict=o.strict,
                 message="share of texels with z <= 0 (blue at or below mid-grey)",
                 texels=int(zneg.sum()))


def check_low_z(m: MapData, o: ValidateOptions) -> Check:
    zlow = m.v[:, 2] < o.low_z
    m.mark(zlow, FAIL_Z)
    return grade("low_z", _share(zlow, m.count), warn=o.max_low_z, fail=o.fail_low_z,
                 strict=o.strict, message=f"share of texels with z < {o.low_z}")


def check_flat(m: MapData, o: ValidateOptions) -> Check:
    step = 1.0 / (2**m.bits - 1) if not m.is_float else 5e-4
    v, near = m.v, 2.5 * step
    flat_x = np.abs(v[:, 0]) <= near
    if np.count_nonzero(flat_x) * 8 < m.count:  # few: y and z tested on those texels only
        rows = np.flatnonzero(flat_x)
        flat_x = (np.abs(v[rows, 1]) <= near) & (v[rows, 2] > 0)
    else:
        flat_x &= (np.abs(v[:, 1]) <= near) & (v[:, 2] > 0)
    share = _share(flat_x, m.count)
    if o.max_flat is None:
        return info("flat", share, "share of flat texels (reported only)")
    return grade("flat", share, warn=None, fail=o.max_flat, strict=False,
                 message="share of flat texels")


def _z_channel(m: MapData) -> int | None:
    """The channel that holds z when it is not blue (BGR and the like), else None."""
    means = m.means
    top = int(np.argmax(means))
    return top if top != 2 and means[top] > 0.5 and means[2] < 0.5 else None


def check_channel_order(m: MapData, o: ValidateOptions) -> Check:
    """z dominates a tangent-space map; if another channel does, the channels moved."""
    top = _z_channel(m)
    msg, order = "blue holds z", "xyz"
    if top is not None:
        msg = f"z is in {'RGB'[top]}: channels swapped (e.g. BGR read as RGB)"
        order = "".join({top: "z", 2: "xyz"[top]}.get(k, "xyz"[k]) for k in range(3))
    elif _convention(m, o)["rg_swapped"]:
        msg = "red and green swapped (the slopes integrate only with x and y exchanged)"
        order = "yxz"
    return verdict("channel_order", order, "xyz", order == "xyz", msg + " (what R, G, B hold)",
                   mean_rgb_decoded=[_r(x, 4) for x in m.means])


def _convention(m: MapData, o: ValidateOptions) -> dict[str, Any]:
    """The green convention found by the curl test (cached on the map)."""
    if m.convention_found is None:
        from nmbake.validate_curl import find_convention

        m.convention_found = find_convention(
            m.n, m.valid, bits=m.bits, is_float=m.is_float, expected=m.convention,
            min_confidence=o.min_convention_confidence, swapped=_z_channel(m) is not None)
    return m.convention_found


def check_green_convention(m: MapData, o: ValidateOptions) -> Check:
    c = _convention(m, o)
    applies = m.means[2] >= o.min_mean_z and _z_channel(m) is None
    found, conf = (c["found"], c["confidence"]) if applies else ("undetermined", 0.0)
    msg = (f"found {found} (confidence {conf:.2f}, needs {o.min_convention_confidence}), "
           f"expected {m.convention}")
    detail = {"confidence": _r(conf, 4), "texels": c["texels"],
              "curl": {k: _r(s, 7) for k, s in c["scores"].items()}}
    if not applies:
        return info("green_convention", found, msg + " (not a tangent-space map)", **detail)
    return verdict("green_convention", found, m.convention,
                   found in ("undetermined", m.convention), msg, **detail)


def check_tangent_space(m: MapData, o: ValidateOptions) -> Check:
    """Object and world-space maps point every way; tangent space points out (z near 1)."""
    v = m.v
    mean_z = m.means[2]
    blue_top = _share((v[:, 2] >= v[:, 0]) & (v[:, 2] >= v[:, 1]), m.count)
    scratch = np.empty(m.count, np.float32)
    return Check("tangent_space", _r(mean_z, 4), {"min": o.min_mean_z},
                 "pass" if mean_z >= o.min_mean_z else "fail",
                 "mean z (an object- or world-space map averages near 0; "
                 "give --space object for one)",
                 {"mean_xyz": [_r(x, 4) for x in m.means],
                  "std_xyz": [_r(std(v[:, k], m.means[k], scratch), 4) for k in range(3)],
                  "blue_dominant_share": blue_top})


def check_object_space(m: MapData, o: ValidateOptions) -> Check:
    """An object-space map that looks like a tangent-space one: a warning only (a wall
    facing +z is legitimately blue; against a mesh, ``mesh_normals`` decides)."""
    v = m.v
    blue_top = _share((v[:, 2] >= np.abs(v[:, 0])) & (v[:, 2] >= np.abs(v[:, 1])), m.count)
    looks_tangent = m.means[2] >= 0.7 and blue_top >= 0.95
    status = ("fail" if o.strict else "warn") if looks_tangent else "pass"
    return Check("object_space", blue_top, {"warn": 0.95}, status,
                 "share of texels whose largest component is +z"
                 + ("; this looks like a tangent-space map" if looks_tangent else ""),
                 {"mean_xyz": [_r(x, 4) for x in m.means]})


MAP_CHECKS: dict[str, tuple[MapCheck, ...]] = {
    "tangent": (check_empty, check_decode, check_unit_length, check_rounding,
                check_float_encoding, check_negative_z, check_low_z, check_flat,
                check_channel_order, check_green_convention, check_tangent_space),
    "object": (check_empty, check_decode, check_unit_length, check_rounding,
               check_float_encoding, check_object_space),
}
"""The map-only checks of each space, in report order."""


def check_format(px: npt.NDArray[Any], is_float: bool) -> tuple[Check, npt.NDArray[np.bool_]]:
    """Channels, and NaN/Inf texels (counted, the first named); returns the finite mask."""
    H, W, C = px.shape
    if C < 3:
        return verdict("format", C, 3, False, f"{C} channel(s): a normal map needs RGB"), \
            np.zeros((H, W), bool)
    bad, first = 0, None
    # One float64 sum is finite exactly when every value is (but for an overflow, which
    # the full count then settles): the count and its full-size masks only when it is not.
    if is_float and not np.isfinite(px[..., :3].sum(dtype=np.float64)):
        bad, first = first_nonfinite(px[..., :3])
    msg = "RGB" + ("A" if C > 3 else "")
    detail: dict[str, Any] = {"nonfinite": bad}
    if first is None:
        return verdict("format", C, 3, True, msg, **detail), np.ones((H, W), bool)
    r, c = first
    msg += (f", {bad} texel(s) NaN or infinite, the first at row {r}, column {c}; "
            "replace them in the source")
    detail["first_nonfinite"] = [r, c]
    finite = np.isfinite(px[..., :3]).all(axis=2)
    return verdict("format", C, 3, False, msg, **detail), finite


def _map_data(px: npt.NDArray[Any], finite: npt.NDArray[np.bool_], *, bits: int,
              is_float: bool, convention: str, o: ValidateOptions, mesh: Any) -> MapData:
    H, W, C = px.shape
    rgb = np.where(finite[..., None], px[..., :3], 0) if not finite.all() else px[..., :3]
    if is_float and o.signed and convention == "opengl" and rgb.dtype == np.float32:
        n = rgb  # the decode would be a copy of the same values (the checks never write n)
    elif is_float:
        n = decode_normals(rgb, bits=32, convention=convention, signed=o.signed)
    else:
        n = decode_normals(rgb, bits=bits, convention=convention)
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    # = (rgb == 0).all(axis=2) (-0.0 counts as 0, NaN does not), in plane-wise passes.
    empty = b == 0  # rare in a normal map: red and green looked at only when it happens
    if empty.any():
        empty &= (r == 0) & (g == 0)
    if C > 3:
        empty |= px[..., 3] == 0
    if not finite.all():
        empty |= ~finite
    raster = None
    region = np.ones((H, W), bool)
    if mesh is not None and getattr(mesh, "uvs", None) is not None:
        from nmbake.raster import rasterize

        # With a mesh, the map only matters inside its UV triangles.
        raster = rasterize(mesh.uvs, mesh.triangles, W, H)
        region = raster.mask
    return MapData(rgb=rgb, n=n, bits=bits, is_float=is_float, convention=convention,
                   empty=empty, region=region, valid=region & ~empty,
                   failures=np.zeros((H, W), np.uint8), raster=raster)


def validate_map(
    pixels: npt.NDArray[Any],
    *,
    bits: int,
    is_float: bool | None = None,
    options: ValidateOptions = ValidateOptions(),  # noqa: B008 - frozen, never mutated
    mesh: Any = None,
) -> Report:
    """Run every check of the map's space on an encoded normal map (and against ``mesh``).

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
        The mesh the map belongs to, in world space (UVs needed; tangents computed with
        MikkTSpace when absent, as glTF prescribes for renderers).

    Returns
    -------
    Report

    Examples
    --------
    >>> flat = np.full((8, 8, 3), (128, 128, 255), np.uint8)
    >>> validate_map(flat, bits=8).passed
    True
    >>> validate_map(flat[..., ::-1], bits=8).failed  # BGR: z in red
    ['channel_order', 'tangent_space']
    """
    o = options
    if o.space not in SPACES:
        raise ValueError(f"space must be one of {SPACES}, not {o.space!r}")
    convention = o.convention or DEFAULT_CONVENTION
    if convention not in CONVENTIONS:
        raise ValueError(f"convention must be one of {CONVENTIONS}, not {o.convention!r}")
    px = np.asarray(pixels)
    if px.ndim == 2:
        px = px[:, :, None]
    if is_float is None:
        is_float = bool(np.issubdtype(px.dtype, np.floating))
    H, W, _ = px.shape
    info_: dict[str, Any] = {"size": [W, H], "bits": bits, "float": is_float,
                             "space": o.space, "strict": o.strict,
                             "convention_expected": convention}
    fmt, finite = check_format(px, is_float)
    if fmt.value < 3:
        return Report([fmt], np.zeros((H, W), np.uint8), None, info_)
    m = _map_data(px, finite, bits=bits, is_float=is_float, convention=convention, o=o,
                  mesh=mesh)
    covered = None if m.raster is None else m.raster.mask
    checks = [fmt]
    if m.count == 0:
        checks += [check_empty(m, o), verdict("texels", 0, 1, False, "no texel holds a value")]
        return Report(checks, m.failures, covered, info_)
    checks += [run(m, o) for run in MAP_CHECKS[o.space]]
    if o.space == "tangent":  # the row already holds both, "undetermined" where it does not apply
        green = next(c for c in checks if c.name == "green_convention")
        info_["convention_found"] = green.value
        info_["convention_confidence"] = green.detail["confidence"]
    if mesh is not None:
        from nmbake.validate_mesh import mesh_checks

        checks += mesh_checks(m, mesh, o)
    return Report(checks, m.failures, covered, info_)
