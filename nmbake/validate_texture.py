"""Checks of a GPU texture (a .dds or .ktx2 normal map) as an engine loads it.

:func:`validate_texture` decodes the stored levels (:mod:`nmbake.blocks`), runs the map checks
of :func:`nmbake.validate.validate_map` on level 0, and adds what compression and mip-mapping
did, measured on the texture as a shader decodes it (z rebuilt where the format drops it):

- ``compression`` / ``compression_p99`` (with a source map): the mean and 99th percentile of
  the angle between level 0 and the source;
- ``mips``: every further level's mean angle to the renormalised average (DESIGN.md's mip rule,
  :func:`nmbake.mips.mip_chain`) of the source, or of level 0 without one.

Level 0 goes to the map checks as what the file stores: the 8-bit codes of the formats that
store z (rgba8, bc7); for those that rebuild it (bc5, bc3n, rg8) the stored x and y with z
rebuilt, as signed floats, so a texel with ``x² + y² > 1`` (which a shader clamps) shows as a
unit-length fault.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import numpy.typing as npt

from nmbake.blocks import FORMATS, decode_texels
from nmbake.io.dds import Texture
from nmbake.mips import angles_deg, mip_chain, normalise
from nmbake.validate import ValidateOptions, validate_map
from nmbake.validate_report import Check, Report, _r, grade, info

_UNIT = np.arange(256, dtype=np.float32) * np.float32(2 / 255) - np.float32(1)
"""DESIGN.md's 8-bit decode as a table (code -> component)."""


def level0_pixels(texture: Texture) -> tuple[npt.NDArray[Any], int, bool]:
    """Level 0 as :func:`~nmbake.validate.validate_map` takes it: pixels, bits, is_float.

    Formats that store z give their 8-bit RGB codes; the others signed float vectors (green
    as stored) with ``z = sqrt(max(0, 1 - x² - y²))``.
    """
    if not FORMATS[texture.fmt].normal:
        raise ValueError(f"{texture.fmt} is a one-channel format, not a normal map")
    codes = decode_texels(texture.levels[0], fmt=texture.fmt, width=texture.width,
                          height=texture.height)
    if not FORMATS[texture.fmt].z_rebuilt:
        return np.ascontiguousarray(codes[..., :3]), 8, False
    v = np.empty((*codes.shape[:2], 3), dtype=np.float32)
    v[..., 0] = _UNIT[codes[..., 3 if texture.fmt == "bc3n" else 0]]
    v[..., 1] = _UNIT[codes[..., 1]]
    v[..., 2] = np.sqrt(np.maximum(np.float32(0), 1 - v[..., 0] ** 2 - v[..., 1] ** 2))
    return v, 32, True


def _error_stats(a: npt.NDArray[np.float32]) -> dict[str, float]:
    return {"mean": _r(a.mean(), 4), "p99": _r(np.percentile(a, 99), 4), "max": _r(a.max(), 4)}


def _against_source(level0: npt.NDArray[np.float32], source: npt.NDArray[np.float32],
                    o: ValidateOptions) -> tuple[list[Check], npt.NDArray[np.float32], bool]:
    """The compression checks; the source as compared (its green flipped when the texture
    holds the other convention: a convention change is not compression damage, and
    ``green_convention`` judges the texture's own) and whether it was flipped."""
    angle = angles_deg(level0, source, unit=True)
    flipped = source * np.float32([1, -1, 1])
    angle_f = angles_deg(level0, flipped, unit=True)
    flip = bool(angle_f.mean() < angle.mean() and angle.mean() > o.max_compression_deg)
    if flip:
        angle, source = angle_f, flipped
    stats = _error_stats(angle)
    note = ("; the source holds the other green convention (compared with its green flipped)"
            if flip else "")
    checks = [
        grade("compression", stats["mean"], warn=o.max_compression_deg,
              fail=o.fail_compression_deg, strict=o.strict, nd=4,
              message="mean angle (degrees) between level 0 as decoded and the source" + note,
              **stats, source_green_flipped=flip),
        grade("compression_p99", stats["p99"], warn=o.max_compression_p99_deg,
              fail=o.fail_compression_p99_deg, strict=o.strict, nd=4,
              message="99th percentile of that angle"),
    ]
    return checks, source, flip


def _tilt_deg(v: npt.NDArray[np.float32]) -> float:
    return float(np.degrees(np.arccos(np.clip(v[..., 2], -1, 1))).mean())


def check_mips(levels: list[npt.NDArray[np.float32]], reference: npt.NDArray[np.float32],
               o: ValidateOptions, *, of: str) -> Check:
    """Each level's mean angle to the renormalised average of ``reference`` (level 0 size).

    ``tilt_bias_deg`` per level: the reference's mean tilt minus the level's. Averaging the
    encoded x and y and rebuilding z makes mips less tilted than the renormalised average of
    the vectors (positive bias); compression error alone has no such sign.
    """
    if len(levels) < 2:
        return info("mips", None, "one level: no mip chain to check")
    chain = mip_chain(reference, levels=len(levels), unit=True)
    means = [float(angles_deg(d, c, unit=True).mean()) for d, c in zip(levels, chain,
                                                                        strict=True)]
    bias = [_tilt_deg(c) - _tilt_deg(d) for d, c in zip(levels, chain, strict=True)]
    worst = 1 + int(np.argmax(means[1:]))
    msg = (f"worst mip level's mean angle (degrees) to the renormalised average of {of} "
           f"(level {worst} of {len(levels) - 1})")
    if means[worst] > o.max_mip_deg and bias[worst] > 0.5 * means[worst]:
        msg += ("; the mips are flatter than the renormalised averages: the encoded channels "
                "were averaged, not the unit vectors (re-encode: nmbake encode MAP -o OUT.dds)")
    return grade("mips", means[worst], warn=o.max_mip_deg, fail=o.fail_mip_deg,
                 strict=o.strict, nd=4, message=msg, against=of, worst_level=worst,
                 mean_deg=[_r(m, 4) for m in means], tilt_bias_deg=[_r(b, 4) for b in bias])


def validate_texture(texture: Texture, levels: list[npt.NDArray[np.float32]], *,
                     options: ValidateOptions = ValidateOptions(),  # noqa: B008 - frozen
                     source: npt.NDArray[np.float32] | None = None, mesh: Any = None) -> Report:
    """The map checks of level 0 and the texture's own checks (never raises for a bad map).

    Parameters
    ----------
    texture : Texture
        The stored texture (a normal-map format of :data:`nmbake.blocks.NORMAL_FORMATS`).
    levels : list of (h, w, 3) float32
        Its levels decoded as a shader does, in opengl axes read with the expected convention
        (:func:`nmbake.texture.decode_texture`).
    source : (H, W, 3) float, optional
        The map it was made from, decoded (opengl axes, same convention), level 0's size.
    mesh : nmbake.mesh.Mesh, optional
        As for :func:`~nmbake.validate.validate_map`, checked against level 0.
    """
    pixels, bits, is_float = level0_pixels(texture)
    o = dataclasses.replace(options, signed=is_float)
    report = validate_map(pixels, bits=bits, is_float=is_float, options=o, mesh=mesh)
    extra: list[Check] = []
    reference, of = levels[0], "level 0"
    if source is not None:
        src = normalise(source)
        if src.shape != levels[0].shape:
            raise ValueError(f"source is {src.shape[:2]}, level 0 {levels[0].shape[:2]}")
        checks, src, flipped = _against_source(levels[0], src, options)
        extra += checks
        report.info["error_deg"] = {k: checks[0].detail[k] for k in ("mean", "p99", "max")}
        report.info["source_green_flipped"] = flipped
        if checks[0].status != "fail":  # a different map says nothing about the mips
            reference, of = src, "the source" + (" (green flipped)" if flipped else "")
    mips = check_mips(levels, reference, options, of=of)
    extra.append(mips)
    report.checks.extend(extra)
    report.info["texture"] = {"format": texture.fmt, "levels": len(texture.levels),
                              "level0": "8-bit codes" if not is_float else
                              "x, y as stored, z rebuilt (float)"}
    if mips.detail:
        report.info["mip_mean_deg"] = mips.detail["mean_deg"]
    return report
