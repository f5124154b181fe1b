"""A normal map as engines load it: mip chain, packing, block encoding, and what they cost.

:func:`encode_texture` takes unit normals and returns the stored levels and a report of the
error compression and mip-mapping caused, measured on the decoded texture as a shader sees it
(z rebuilt where the format drops it): level 0 against the source, every further level against
the renormalised average of the source (:func:`nmbake.mips.mip_chain`).
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import numpy as np
import numpy.typing as npt

from nmbake.blocks import (
    FORMATS,
    NORMAL_FORMATS,
    decode_level,
    decode_normal_levels,
    encode_normal_levels,
)
from nmbake.encoding import CONVENTIONS
from nmbake.errors import InputError, OptionError
from nmbake.io.dds import Texture
from nmbake.mips import (
    angles_deg,
    box_halve,
    length_squared,
    level_sizes,
    mip_chain,
    roughness_mips,
    scale_to_unit,
    strips,
)
from nmbake.validate_stats import percentile

MIPS = ("full", "none")

NOT_UNIT_SHARE = 0.05
"""A map where more than this share of texels is not unit length is not a normal map."""
LENGTH_TOLERANCE = 0.05
NEGATIVE_Z_SHARE = 0.01
"""Share of texels with z < 0 above which a format that rebuilds z would change the map."""


@dataclasses.dataclass(frozen=True)
class TextureOptions:
    """How to store a normal map: ``fmt`` (:data:`nmbake.blocks.NORMAL_FORMATS`), ``mips``
    (``full`` or ``none``), the green ``convention`` to store, and ``measure`` (decode and
    report the error; off saves the decoding time)."""

    fmt: str = "bc5"
    mips: str = "full"
    convention: str = "opengl"
    measure: bool = True

    def __post_init__(self) -> None:
        if self.fmt not in NORMAL_FORMATS:
            raise OptionError(f"--format {self.fmt!r}: use one of {', '.join(NORMAL_FORMATS)}")
        if self.mips not in MIPS:
            raise OptionError(f"--mips {self.mips!r}: use full or none")
        if self.convention not in CONVENTIONS:
            raise OptionError(f"--convention {self.convention!r}: use opengl or directx")


def check_normals(vectors: npt.NDArray[np.float32], *, fmt: str, bound: float) -> None:
    """Raise :class:`InputError` unless ``vectors`` (decoded, not renormalised) look like a
    tangent-space normal map that ``fmt`` can hold. ``bound`` is the depth's rounding bound."""
    checked_unit(np.asarray(vectors, dtype=np.float32), fmt=fmt, bound=bound, scale=False)


def checked_unit(vectors: npt.NDArray[Any], *, fmt: str, bound: float, scale: bool = True,
                 bits: int = 32, convention: str = "opengl") -> npt.NDArray[np.float32]:
    """:func:`check_normals` and :func:`nmbake.mips.normalise` in one pass.

    ``vectors`` (H, W, 3) float32, decoded and not renormalised, are scaled to unit length in
    place (``scale``) once the squared lengths the check needs are computed, strip by strip,
    and returned. Given ``bits`` 8 or 16, ``vectors`` are an image's integer codes (the first
    three channels are read): they are decoded as :func:`nmbake.encoding.decode_normals` does
    (green in ``convention``), strip by strip into one new array, and that is returned.
    Raises :class:`InputError` as :func:`check_normals` does.
    """
    codes = bits in (8, 16)
    out = np.empty((*vectors.shape[:2], 3), np.float32) if codes else vectors
    length2 = np.empty(out.shape[:-1], dtype=np.float32)
    low, high = (1 - LENGTH_TOLERANCE - bound) ** 2, (1 + LENGTH_TOLERANCE + bound) ** 2
    inside = below = 0
    finite = True
    rows = (strips(out.shape[0], out.size // max(1, out.shape[0]))
            if out.ndim == 3 else [slice(None)])
    for r in rows:
        v, l2 = out[r], length2[r]
        if codes:  # decode_normals' arithmetic, in float32: the same values
            np.multiply(vectors[r, :, :3], np.float32(2 / (2**bits - 1)), out=v)
            v -= np.float32(1)
            if convention == "directx":
                v[..., 1] *= -1
        length_squared(v, out=l2)
        # Squared lengths against the squared band: no square roots.
        inside += int(np.count_nonzero((l2 >= low) & (l2 <= high)))
        below += int(np.count_nonzero(v[..., 2] < 0))
        if not codes:  # a NaN or inf texel refuses the map (it would encode as garbage)
            finite = finite and _finite(v, l2)
    _raise_unless_normals(length2, inside, below, fmt=fmt, finite=finite)
    if scale:
        for r in rows:
            scale_to_unit(out[r], length2[r])
    return out


def _finite(v: npt.NDArray[np.float32], length2: npt.NDArray[np.float32]) -> bool:
    """Whether every component of ``v`` is finite; a finite squared length proves it for its
    texel, so only the texels whose squared length is not finite (or overflowed) are looked at."""
    bad = ~np.isfinite(length2)
    return not bad.any() or bool(np.isfinite(v[bad]).all())


def _raise_unless_normals(length2: npt.NDArray[np.float32], inside: int, below: int, *,
                          fmt: str, finite: bool = True) -> None:
    count = max(1, length2.size)
    off = 1 - inside / count
    if not finite:
        raise InputError("not a normal map: it holds NaN or infinite values; give a "
                         "tangent-space normal map (e.g. from nmbake height2normal)")
    if off > NOT_UNIT_SHARE:
        raise InputError(
            f"not a normal map: {off:.0%} of texels do not decode to unit vectors (median "
            f"length {float(np.nanmedian(np.sqrt(length2))):.2f}); give a tangent-space "
            "normal map (e.g. from nmbake height2normal)"
        )
    if FORMATS[fmt].z_rebuilt and below / count > NEGATIVE_Z_SHARE:
        raise InputError(
            f"{below / count:.1%} of texels have z < 0, which {fmt} cannot hold (it rebuilds "
            "z >= 0); an object-space map needs --format bc7 or rgba8"
        )


@dataclasses.dataclass(frozen=True)
class Encoded:
    """What :func:`encode_texture` made: the stored ``texture``, its ``report``, level 0 as
    a shader decodes it (``decoded``; None when not measured), and that level's 8-bit RGB
    codes (``codes``, green in the stored convention: always, one cheap decode)."""

    texture: Texture
    report: dict[str, Any]
    decoded: npt.NDArray[np.float32] | None
    codes: npt.NDArray[np.uint8]


def encode_texture(unit_normals: npt.ArrayLike, *, options: TextureOptions,
                   chain: list[npt.NDArray[np.float32]] | None = None) -> Encoded:
    """Mip chain, packing and encoding of a normal map (opengl axes), and its report.

    ``unit_normals`` are unit length already (:func:`nmbake.mips.normalise`): level 0 is
    stored as given. ``chain`` is the map's :func:`~nmbake.mips.mip_chain` when the caller
    already has it.
    """
    t0 = time.perf_counter()
    n = np.asarray(unit_normals, dtype=np.float32)
    h, w = n.shape[:2]
    if chain is None:
        chain = mip_chain(n, levels=None if options.mips == "full" else 1, unit=True)
    t1 = time.perf_counter()
    data = encode_normal_levels(chain, fmt=options.fmt, convention=options.convention)
    t2 = time.perf_counter()
    info = FORMATS[options.fmt]
    report: dict[str, Any] = {
        "format": options.fmt, "size": [w, h], "levels": len(chain),
        "convention": options.convention, "z": "rebuilt" if info.z_rebuilt else "stored",
        "bytes": sum(len(d) for d in data),
        "padded": bool(info.compressed and (w % 4 or h % 4)),
        "seconds_mips": round(t1 - t0, 4), "seconds_encode": round(t2 - t1, 4),
    }
    if report["padded"]:
        report["padded_to"] = [-(-w // 4) * 4, -(-h // 4) * 4]
    codes, decoded = decode_level(data[0], fmt=options.fmt, width=w, height=h,
                                  convention=options.convention, vectors=options.measure)
    assert codes is not None
    if decoded is not None:
        levels = [decoded]
        levels += decode_normal_levels(list(data[1:]), fmt=options.fmt,
                                       convention=options.convention,
                                       sizes=[lv.shape[:2] for lv in chain[1:]])
        report.update(compression_report(chain[0], chain, levels))
        report["seconds_measure"] = round(time.perf_counter() - t2, 4)
    return Encoded(Texture(options.fmt, w, h, tuple(data)), report, decoded, codes)


def encode_roughness(roughness: npt.ArrayLike, unit_normals: npt.ArrayLike, *, levels: int,
                     compressed: bool) -> tuple[Texture, dict[str, Any]]:
    """The ``levels`` roughness mips that go with a normal map's (Toksvig, as Godot's importer;
    :func:`nmbake.mips.roughness_mips`), stored as BC4 (``compressed``) or R8."""
    from nmbake.blocks import encode_texels
    from nmbake.encoding import to_depth

    try:
        levels = roughness_mips(roughness, unit_normals, levels=levels)
    except ValueError as exc:
        raise InputError(f"{exc}; give a roughness map of the normal map's size") from None
    fmt = "bc4" if compressed else "r8"
    data = tuple(encode_texels(to_depth(lv, 8), fmt=fmt) for lv in levels)
    h, w = levels[0].shape
    added = [round(float(np.mean(lv - plain)), 4)
             for lv, plain in zip(levels, _plain_means(levels[0], len(levels)), strict=True)]
    return Texture(fmt, w, h, data), {"format": fmt, "levels": len(levels),
                                      "mean_roughness_added": added}


def _plain_means(level0: npt.NDArray[np.float32], count: int) -> list[npt.NDArray[np.float32]]:
    out = [level0]
    for _ in range(count - 1):
        out.append(box_halve(out[-1]))
    return out


@dataclasses.dataclass(frozen=True)
class Target:
    """What one engine loads best: green ``convention``, ``container`` (.dds, .ktx2 or .png),
    the block ``fmt`` (None for an image), and the containers it can load at all."""

    name: str
    convention: str
    container: str
    fmt: str | None
    loads: tuple[str, ...]


TARGETS: dict[str, Target] = {
    t.name: t
    for t in (
        # Sources and reasoning: docs/conventions.md, "Engine targets".
        Target("gltf", "opengl", ".png", None, (".png",)),
        Target("unreal", "directx", ".dds", "bc5", (".dds", ".png")),
        Target("unity", "opengl", ".dds", "bc5", (".dds", ".png")),
        Target("godot", "opengl", ".dds", "bc5", (".dds", ".ktx2", ".png")),
    )
}


def target_rule(name: str) -> Target:
    """The :class:`Target` called ``name``; an unknown one is a usage error."""
    if name not in TARGETS:
        raise OptionError(f"--target {name!r}: use one of {', '.join(TARGETS)}")
    return TARGETS[name]


def compression_report(source: npt.ArrayLike, chain: list[npt.NDArray[np.float32]],
                       decoded: list[npt.NDArray[np.float32]]) -> dict[str, Any]:
    """Angles (degrees) between what a texture decodes to and what it should hold.

    ``error_deg``: level 0 against ``source`` (mean, p99, max); ``mip_mean_deg``: per level,
    the mean angle to the renormalised average ``chain`` (level 0 included, against the source:
    the angles of ``error_deg``, not measured twice). All are unit vectors.
    """
    a0 = angles_deg(decoded[0], source, unit=True)
    mean0 = round(float(a0.mean()), 4)
    return {
        "error_deg": {"mean": mean0,
                      "p99": round(percentile(a0.reshape(-1), 99), 4),
                      "max": round(float(a0.max()), 4)},
        "mip_mean_deg": [mean0] + [round(float(angles_deg(d, c, unit=True).mean()), 4)
                                   for d, c in zip(decoded[1:], chain[1:], strict=True)],
    }


def decode_texture(texture: Texture, *, convention: str = "opengl"
                   ) -> list[npt.NDArray[np.float32]]:
    """Unit normals (opengl axes) of every level of a stored normal map, level 0 first."""
    if not FORMATS[texture.fmt].normal:
        raise InputError(f"holds {texture.fmt}, a one-channel texture, not a normal map")
    sizes = level_sizes(texture.height, texture.width)[:len(texture.levels)]
    return decode_normal_levels(list(texture.levels), fmt=texture.fmt, sizes=sizes,
                                convention=convention)
