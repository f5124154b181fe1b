"""The one path a command's normal map takes out (and in): settle, check, encode, write, report.

A command that writes a normal map settles its output with :func:`map_target` before any work
(extension, depth, engine options: a bad ``-o`` leaves nothing behind), computes, and hands the
pixels (or unit normals) to :func:`write_map`, which stores them as an image (PNG, TIFF, EXR,
TGA: :func:`nmbake.io.images.write_image`) or as the texture an engine loads (``.dds``,
``.ktx2``: BC5 with a renormalised mip chain by default, :mod:`nmbake.texture`) and returns the
:class:`~nmbake.pipeline.NormalMap` the chain carries and the report fields every writer shares.
A command that reads one takes it with :func:`input_map`, from a file or from the chain.

Light at import (click only): the commands import it for :func:`engine_options`.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import click

from nmbake.blocks import NORMAL_FORMATS as FORMATS  # light: format tables, no encoder

ENGINE_FLAGS = ("fmt", "mips", "zstd")
"""The parameters :func:`engine_options` adds, which apply to .dds/.ktx2 outputs only."""


def engine_options(f: Callable[..., Any]) -> Callable[..., Any]:
    """``--format``, ``--mips`` and ``--zstd`` for a command whose ``-o`` may be .dds/.ktx2.

    Their defaults are :class:`nmbake.texture.TextureOptions`' (BC5, full mips), defined there.
    """
    f = click.option("--zstd", type=click.IntRange(1, 22), default=None, metavar="LEVEL",
                     help="KTX2 output: Zstandard supercompression at this level (1-22).")(f)
    f = click.option("--mips", type=click.Choice(["full", "none"]), default=None,
                     help="DDS/KTX2 output: mip chain, each level the renormalised mean of the "
                          "unit vectors above (default: full).")(f)
    return click.option("--format", "fmt", type=click.Choice(FORMATS), default=None,
                        help="DDS/KTX2 output: bc5 (default: x, y; z rebuilt), bc7, bc3n, "
                             "rgba8, rg8.")(f)


@dataclasses.dataclass(frozen=True)
class MapTarget:
    """Where and how a normal map is written, settled (and checked) before any work.

    ``bits`` is the depth as stored (8 for textures: the codes the chain gets back);
    ``compute_bits`` the depth of the pixels given to :func:`write_map` (EXR half is computed
    in float; a texture in float unless a depth is asked for). ``texture`` holds the
    :class:`~nmbake.texture.TextureOptions` of a .dds/.ktx2 output (None: an image).
    """

    path: Path
    bits: int
    compute_bits: int
    texture: Any = None
    zstd: int | None = None

    def signed(self, requested: bool) -> bool:
        """Whether the computed pixels hold raw -1..1: as ``requested`` for images; textures
        computed in float always (no 0..1 encoding to undo before block compression)."""
        return requested or (self.texture is not None and self.compute_bits == 32)


def map_target(path: Path, *, bits: int | None, source_bits: int,
               engine: dict[str, Any] | None = None) -> MapTarget:
    """Settle and check the output ``path`` before any work.

    ``bits`` is the depth asked for (None: what the input of ``source_bits`` holds and the
    format stores, :func:`nmbake.io.images.output_bits`); ``engine`` the values of
    :data:`ENGINE_FLAGS` (None where not given).
    """
    from nmbake.errors import OptionError
    from nmbake.io.textures import check_texture_output, is_texture_path

    given = {k: v for k, v in (engine or {}).items() if v is not None}
    if is_texture_path(path):
        from nmbake.texture import TextureOptions

        zstd = given.pop("zstd", None)
        check_texture_output(path, zstd_level=zstd)
        options = dataclasses.replace(TextureOptions(), **given)
        compute = bits if bits is not None else 32
        return MapTarget(path, bits=8, compute_bits=compute, texture=options, zstd=zstd)
    if given:
        flags = " and ".join(f"--{'format' if k == 'fmt' else k}" for k in given)
        verb = "applies" if len(given) == 1 else "apply"
        it = "it" if len(given) == 1 else "them"
        raise OptionError(f"{path}: {flags} {verb} to .dds/.ktx2 outputs only; drop {it} or "
                          "write -o NAME.dds")
    from nmbake.io.images import check_image_output, compute_bits, output_bits

    out_bits = output_bits(path, bits, source_bits)
    check_image_output(path, out_bits)
    return MapTarget(path, bits=out_bits, compute_bits=compute_bits(path, out_bits))


def write_map(target: MapTarget, *, pixels: Any = None, normals: Any = None, convention: str,
              signed: bool = False, space: str = "tangent", inputs: Iterable[Path | None] = (),
              compression: int | None = None, attributes: dict[str, Any] | None = None,
              unit: bool = False) -> tuple[Any, dict[str, Any]]:
    """Store a normal map at ``target``: encoded ``pixels`` (at ``target.compute_bits``, green
    in ``convention``, raw -1..1 when ``signed``) or unit ``normals`` (opengl axes; ``unit``:
    already checked as a normal map and renormalised, :func:`nmbake.texture.checked_unit`).

    Returns the :class:`~nmbake.pipeline.NormalMap` as written (a texture: its level 0 as a
    shader decodes it, in 8-bit codes) and the report fields every writer shares: ``output``,
    ``bits``, ``convention`` and, for textures, ``texture`` (format, levels, error, mips).
    """
    from nmbake.pipeline import NormalMap

    inputs = list(inputs)
    if target.texture is not None:
        return _write_texture(target, pixels=pixels, normals=normals, convention=convention,
                              signed=signed, space=space, inputs=inputs, unit=unit)
    from nmbake.io.images import as_stored, write_image

    if pixels is None:
        from nmbake.encoding import encode_normals

        pixels = encode_normals(normals, bits=target.compute_bits, convention=convention)
    px = as_stored(pixels, target.path, target.bits)
    write_image(target.path, px, inputs=inputs, compression=compression, attributes=attributes)
    nm = NormalMap(pixels=px, bits=target.bits, convention=convention, signed=signed,
                   path=target.path, space=space)
    return nm, {"output": target.path, "bits": target.bits, "convention": convention}


def _write_texture(target: MapTarget, *, pixels: Any, normals: Any, convention: str,
                   signed: bool, space: str, inputs: list[Path | None], unit: bool
                   ) -> tuple[Any, dict[str, Any]]:
    """The .dds/.ktx2 branch of :func:`write_map`: check, mips, encode, write, measure."""
    import numpy as np

    from nmbake.encoding import decode_normals, quantisation_bound
    from nmbake.errors import InputError
    from nmbake.io.textures import write_texture_file
    from nmbake.pipeline import NormalMap
    from nmbake.texture import checked_unit, encode_texture

    options = dataclasses.replace(target.texture, convention=convention)
    if not unit:
        if normals is None:  # decoded here: a fresh array, renormalised in place
            n = decode_normals(pixels[..., :3], bits=target.compute_bits,
                               convention=convention, signed=signed)
        else:  # the caller's: a copy
            n = np.array(normals, dtype=np.float32, copy=True)
        try:
            normals = checked_unit(n, fmt=options.fmt, bound=quantisation_bound(8))
        except InputError as exc:
            raise InputError(f"{target.path}: {exc}") from None
    encoded = encode_texture(normals, options=options)
    t0 = time.perf_counter()
    write_texture_file(target.path, encoded.texture, inputs=inputs, zstd_level=target.zstd)
    write_s = time.perf_counter() - t0
    nm = NormalMap(pixels=encoded.codes, bits=8, convention=convention, path=target.path,
                   space=space)
    texture = {**encoded.report, "container": target.path.suffix.lower()[1:],
               "zstd": target.zstd, "seconds_write": round(write_s, 4)}
    return nm, {"output": target.path, "bits": 8, "convention": convention, "texture": texture}


@dataclasses.dataclass(frozen=True)
class InputMap:
    """A normal map a command reads, with what the file or the chain says about it.

    ``bits`` is the depth (16 for half floats), ``source`` the file (None: made in the chain
    and not written); ``convention`` and ``space`` are None where neither the flags nor the
    chain say (the command's own default applies).
    """

    pixels: Any
    bits: int
    is_float: bool
    source: Path | None
    convention: str | None
    signed: bool
    space: str | None


def input_map(asset: Any, path: Path | None, *, convention: str | None, signed: bool,
              space: str | None, command: str) -> InputMap:
    """The normal map a command works on: read from ``path``, else the chain's.

    The flags (``convention``, ``signed``, ``space``) win; for the chain's map, what it was
    written with fills in the rest. With neither, the error is :func:`nmbake.cli.no_input`'s.
    """
    import numpy as np

    from nmbake.cli import no_input
    from nmbake.io.images import read_image

    if path is not None:
        pixels, info = read_image(path)
        return InputMap(pixels, info.bits, info.is_float, path, convention, signed, space)
    nm = asset.normal_map
    if nm is None:
        raise no_input(command, "map")
    pixels = nm.pixels
    bits = 16 if pixels.dtype == np.float16 else nm.bits
    return InputMap(pixels, bits, bool(np.issubdtype(pixels.dtype, np.floating)), nm.path,
                    convention or nm.convention, signed or nm.signed, space or nm.space)
