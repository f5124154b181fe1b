"""Checks of a GPU texture (a .dds or .ktx2 normal map) as an engine loads it.

:func:`validate_texture` decodes the stored levels (:mod:`nmbake.blocks`), runs the map checks
of :func:`nmbake.validate.validate_map` on level 0, and adds what compression and mip-mapping
did, measured on the texture as a shader decodes it (z rebuilt where the format drops it):

- ``compression`` / ``compression_p99`` (with a source map): the mean and 99th percentile of
  the angle between level 0 and the source;
- ``mips``: every further level's mean angle to the renormalised average (the conventions' mip rule,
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

from nmbake.blocks import FORMATS, decode_texels, stored_xy
from nmbake.io.dds import Texture
from nmbake.mips import angles_deg, box_halve, mip_chain, normalise, strips
from nmbake.validate import ValidateOptions, validate_map
from nmbake.validate_report import Check, Report, _r, grade, info
from nmbake.validate_stats import percentile


def level0_pixels(texture: Texture) -> tuple[npt.NDArray[Any], int, bool]:
    """Level 0 as :func:`~nmbake.validate.validate_map` takes it: pixels, bits, is_float.

    Formats that store z give their 8-bit RGB codes; the others signed float vectors (green
    as stored) with ``z = sqrt(max(0, 1 - x² - y²))``.
    """
    if not FORMATS[texture.fmt].normal:
        raise ValueError(f"{texture.fmt} is a one-channel format, not a normal map")
    size = {"width": texture.width, "height": texture.height}
    if not FORMATS[texture.fmt].z_rebuilt:
        codes = decode_texels(texture.levels[0], fmt=texture.fmt, **size)
        return np.ascontiguousarray(codes[..., :3]), 8, False
    return stored_xy(texture.levels[0], fmt=texture.fmt, **size), 32, True


def _error_stats(a: npt.NDArray[np.float32]) -> dict[str, float]:
    # validate_stats' percentile: numpy's figure, without partitioning all of a full map's angles.
    return {"mean": _r(a.mean(), 4), "p99": _r(percentile(a.reshape(-1), 99), 4),
            "max": _r(a.max(), 4)}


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


RULE_FORMATS = ("bc5", "rg8")
"""Formats whose decoded x and y are unbiased 8-bit values, so the fit of
:func:`channel_average_fit` tells the two mip rules apart; bc3n's 6-bit green is biased
(a renormalised bc3n chain fits 0.6-1.6, measured), and formats that store z make both rules
the same direction once a shader renormalises."""
RULE_MAX_ERROR = 0.2
"""The fit decides only when its standard error is below this (0 and 1 are 5 errors apart)."""
RULE_MIN_GAP_DEG = 0.25
"""...and when the two rules differ by at least this mean angle on some level. On a smooth
2K map they differ by 0.003-0.02 degrees (rock, measured): the rule costs nothing visible
there, and a bias of the encoder, not the rule, would decide the fit."""


def channel_chain(reference: npt.NDArray[np.float32], levels: int, *,
                  xy1: npt.NDArray[np.float32] | None = None) -> list[npt.NDArray[np.float32]]:
    """The mips of the wrong rule: x and y box-averaged level by level, z rebuilt, as a tool
    that averages a two-channel texture's codes makes them. ``xy1``: level 1's box-averaged
    x and y when the caller has them (they are the renormalised chain's, before renormalising)."""
    xy, out = reference[..., :2], [reference]
    for i in range(levels - 1):
        xy = xy1 if i == 0 and xy1 is not None else box_halve(xy)
        level = np.empty((*xy.shape[:2], 3), np.float32)
        level[..., :2] = xy
        level[..., 2] = np.sqrt(np.maximum(np.float32(0), 1 - xy[..., 0] ** 2 - xy[..., 1] ** 2))
        out.append(normalise(level, inplace=True))
    return out


def channel_average_fit(levels: list[npt.NDArray[np.float32]],
                        right: list[npt.NDArray[np.float32]],
                        wrong: list[npt.NDArray[np.float32]]) -> tuple[float | None, float]:
    """Where the chain sits between the two rules, and the standard error of that.

    The least-squares coefficient ``t`` of the levels' deviation from the renormalised
    averages (``right``) on the difference of the rules (``wrong - right``), over levels 1..:
    0 for a renormalised chain, 1 for channel averages; compression noise, unbiased, averages
    out. The error is the deviation's RMS over ``sqrt(sum |wrong - right|²)``.
    """
    num = den = resid = 0.0
    count = 0
    for d, r, w in zip(levels[1:], right[1:], wrong[1:], strict=True):
        count += d.size
        # In strips: float64 sums without full-size float64 copies of the levels.
        for rows in strips(d.shape[0], d[0].size):
            diff = (w[rows] - r[rows]).astype(np.float64).ravel()
            dev = (d[rows] - r[rows]).astype(np.float64).ravel()
            num += float(np.dot(dev, diff))
            den += float(np.dot(diff, diff))
            resid += float(np.dot(dev, dev))
    if den <= 0 or count == 0:
        return None, float("inf")
    return num / den, float(np.sqrt(resid / count / den))


def _rule_chains(reference: npt.NDArray[np.float32], levels: int, *, rule_test: bool
                 ) -> tuple[list[npt.NDArray[np.float32]], list[npt.NDArray[np.float32]] | None]:
    """The renormalised chain of ``reference`` (unit vectors, :func:`~nmbake.mips.mip_chain`)
    and, with ``rule_test``, the channel-average one; level 1's 2x2 means are computed once
    for both (the largest halving of the two chains)."""
    means = box_halve(reference)
    xy1 = means[..., :2].copy() if rule_test else None
    chain = [reference, *mip_chain(normalise(means, inplace=True), levels=levels - 1,
                                   unit=True)]
    wrong = channel_chain(reference, levels, xy1=xy1) if rule_test else None
    return chain, wrong


def check_mips(levels: list[npt.NDArray[np.float32]], reference: npt.NDArray[np.float32],
               o: ValidateOptions, *, of: str, rule_test: bool) -> Check:
    """Each level's mean angle to the renormalised average of ``reference`` (level 0 size).

    With ``rule_test`` (:data:`RULE_FORMATS`) it also asks which rule the chain follows:
    averaging the encoded x and y (then rebuilding z) makes mips flatter than the renormalised
    averages; a chain that fits that rule fails (the conventions' mip rule), whatever its angles.
    """
    if len(levels) < 2:
        return info("mips", None, "one level: no mip chain to check")
    chain, wrong = _rule_chains(reference, len(levels), rule_test=rule_test)
    # Level 0 against itself (no source) is 0 exactly: no full-size pass for it.
    means = [0.0 if d is c else float(angles_deg(d, c, unit=True).mean())
             for d, c in zip(levels, chain, strict=True)]
    worst = 1 + int(np.argmax(means[1:]))
    fit, error, gap = None, float("inf"), 0.0
    if wrong is not None:
        fit, error = channel_average_fit(levels, chain, wrong)
        gap = max(float(angles_deg(r, w, unit=True).mean())
                  for r, w in zip(chain[1:], wrong[1:], strict=True))
    decided = fit is not None and error < RULE_MAX_ERROR and gap >= RULE_MIN_GAP_DEG
    msg = (f"worst mip level's mean angle (degrees) to the renormalised average of {of} "
           f"(level {worst} of {len(levels) - 1})")
    c = grade("mips", means[worst], warn=o.max_mip_deg, fail=o.fail_mip_deg,
              strict=o.strict, nd=4, message=msg, against=of, worst_level=worst,
              mean_deg=[_r(m, 4) for m in means],
              channel_average_fit=None if fit is None else _r(fit, 3),
              fit_error=None if not np.isfinite(error) else _r(error, 3),
              rule_gap_deg=_r(gap, 4),
              rule="channel average" if decided and fit > 0.5 else
                   "renormalised" if decided else "undetermined")
    if c.detail["rule"] == "channel average":
        c.status = "fail"
        c.message = (f"the mips are averages of the encoded channels, not renormalised "
                     f"averages (fit {fit:.2f}: 0 renormalised, 1 channel average); "
                     "re-encode: nmbake encode MAP -o OUT.dds; " + msg)
    return c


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
    mips = check_mips(levels, reference, options, of=of,
                      rule_test=texture.fmt in RULE_FORMATS)
    extra.append(mips)
    report.checks.extend(extra)
    report.info["texture"] = {"format": texture.fmt, "levels": len(texture.levels),
                              "level0": "8-bit codes" if not is_float else
                              "x, y as stored, z rebuilt (float)"}
    if mips.detail:
        report.info["mip_mean_deg"] = mips.detail["mean_deg"]
    return report
