"""GPU texture files (.dds, .ktx2) of normal maps: writing and reading by extension.

Commands write through :func:`nmbake.cli.output.write_map`, which encodes
(:func:`nmbake.texture.encode_texture`) and stores with :func:`write_texture_file`;
:func:`write_texture` is the same two steps for a script. ``read_texture(path)`` gives back the
unit normals of every level, as a shader decodes them.
"""

from __future__ import annotations

import time
from collections.abc import Iterable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from nmbake.errors import InputError, OutputError
from nmbake.io.files import atomic_output

if TYPE_CHECKING:  # pragma: no cover - typing only
    from nmbake.io.dds import Texture
    from nmbake.texture import TextureOptions

# The containers (and the block codecs they name formats from) load when a texture is read or
# written: every command that writes a normal map imports this module to tell .dds/.ktx2
# outputs apart, and a PNG output should not pay for them (about 10 ms, measured).

TEXTURE_EXTENSIONS = (".dds", ".ktx2")


def is_texture_path(path: str | Path) -> bool:
    """True when ``path`` names a GPU texture file nmbake writes (.dds, .ktx2).

    >>> is_texture_path("n.DDS"), is_texture_path("n.png")
    (True, False)
    """
    return Path(path).suffix.lower() in TEXTURE_EXTENSIONS


def check_texture_output(path: str | Path, *, zstd_level: int | None = None) -> None:
    """Raise :class:`OutputError` before any work when ``path`` cannot take a texture."""
    p = Path(path)
    if not is_texture_path(p):
        raise OutputError(f"{p}: a texture output ends in .dds or .ktx2, not "
                          f"{p.suffix or '(none)'!r}; change -o")
    if zstd_level is not None and p.suffix.lower() != ".ktx2":
        raise OutputError(f"{p}: --zstd applies to .ktx2 outputs only; drop it or use .ktx2")


def write_texture_file(path: str | Path, texture: Texture, *, inputs: Iterable[Path | None] = (),
                       zstd_level: int | None = None) -> Path:
    """Write ``texture`` atomically as DDS or KTX2 (by extension), never over one of ``inputs``."""
    from nmbake.io.dds import dds_bytes
    from nmbake.io.ktx2 import ktx2_bytes

    p = Path(path)
    check_texture_output(p, zstd_level=zstd_level)
    if p.suffix.lower() == ".dds":
        data = dds_bytes(texture)
    else:
        data = ktx2_bytes(texture, zstd_level=zstd_level)
    with atomic_output(p, inputs=inputs) as tmp:  # its write errors name the free space
        tmp.write_bytes(data)
    return p


def write_texture(path: str | Path, unit_normals: npt.ArrayLike, *, options: TextureOptions,
                  inputs: Iterable[Path | None] = (), zstd_level: int | None = None
                  ) -> dict[str, Any]:
    """Encode unit normals (opengl axes, (H, W, 3)) with their mip chain and write them.

    Returns the encode report (:func:`nmbake.texture.encode_texture`) plus ``output`` and
    ``seconds_write``. Nothing is written when encoding fails.
    """
    from nmbake.mips import normalise
    from nmbake.texture import encode_texture

    check_texture_output(path, zstd_level=zstd_level)
    # encode_texture stores level 0 as given and scores it as unit: a script's vectors are
    # renormalised here (a copy), as they were before it trusted its callers.
    encoded = encode_texture(normalise(unit_normals), options=options)
    report = encoded.report
    t0 = time.perf_counter()
    write_texture_file(path, encoded.texture, inputs=inputs, zstd_level=zstd_level)
    report.update(output=Path(path), container=Path(path).suffix.lower()[1:],
                  zstd=zstd_level, seconds_write=round(time.perf_counter() - t0, 4))
    return report


def read_texture_file(path: str | Path) -> tuple[Texture, float]:
    """The stored texture of a .dds or .ktx2 file, and the seconds reading took."""
    from nmbake.io.dds import parse_dds
    from nmbake.io.ktx2 import parse_ktx2

    t0 = time.perf_counter()
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: no such file; check the path")
    data = p.read_bytes()
    if data[:4] == b"DDS ":
        texture = parse_dds(data, name=str(p))
    elif data[:12].startswith(b"\xabKTX 2"):
        texture = parse_ktx2(data, name=str(p))
    else:
        raise InputError(f"{p}: neither a DDS nor a KTX2 file; give a .dds or .ktx2 texture")
    return texture, time.perf_counter() - t0


def read_texture(path: str | Path, *, convention: str = "opengl"
                 ) -> list[npt.NDArray[np.float32]]:
    """Unit normals of every level of a .dds/.ktx2 normal map, level 0 first, (h, w, 3) float32
    in opengl axes (``convention`` says how green was stored), z rebuilt where the format
    drops it. Raises :class:`InputError` for files or formats nmbake does not read."""
    from nmbake.texture import decode_texture

    texture, _ = read_texture_file(path)
    try:
        return decode_texture(texture, convention=convention)
    except InputError as exc:
        raise InputError(f"{path}: {exc}") from None
