"""DDS files with the DX10 header: the layout Direct3D, DirectXTex and OpenImageIO read.

A file is ``"DDS "``, the 124-byte ``DDS_HEADER`` (its pixel format names the ``DX10``
fourCC), the 20-byte ``DDS_HEADER_DXT10`` naming the DXGI format, then every mip level, largest
first, each ``ceil(w/4) * ceil(h/4) * block`` bytes (block formats) or ``w * h * texel``.
Block formats set ``DDSD_LINEARSIZE`` (the size of level 0), the others ``DDSD_PITCH`` (the
bytes of one row). The reader also takes the legacy ``ATI2``/``BC5U`` fourCC that older tools
(NVIDIA Texture Tools 2) write for BC5.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path

from nmbake.blocks import FORMATS
from nmbake.errors import InputError

MAGIC = b"DDS "
DXGI = {"bc5": 83, "bc7": 98, "bc3n": 77, "rgba8": 28, "rg8": 49, "bc4": 80, "r8": 61}
FORMAT_OF_DXGI = {code: name for name, code in DXGI.items()}
LEGACY_FOURCC = {b"ATI2": "bc5", b"BC5U": "bc5", b"ATI1": "bc4", b"BC4U": "bc4"}

DDSD_CAPS, DDSD_HEIGHT, DDSD_WIDTH, DDSD_PITCH = 0x1, 0x2, 0x4, 0x8
DDSD_PIXELFORMAT, DDSD_MIPMAPCOUNT, DDSD_LINEARSIZE = 0x1000, 0x20000, 0x80000
DDPF_FOURCC = 0x4
DDSCAPS_COMPLEX, DDSCAPS_TEXTURE, DDSCAPS_MIPMAP = 0x8, 0x1000, 0x400000
D3D10_RESOURCE_DIMENSION_TEXTURE2D = 3


@dataclass(frozen=True)
class Texture:
    """A texture as stored: its format name (:data:`nmbake.blocks.FORMATS`), size and levels."""

    fmt: str
    width: int
    height: int
    levels: tuple[bytes, ...]


def dds_bytes(texture: Texture) -> bytes:
    """The whole DDS file of ``texture`` (levels largest first)."""
    info = FORMATS[texture.fmt]
    w, h, count = texture.width, texture.height, len(texture.levels)
    flags = DDSD_CAPS | DDSD_HEIGHT | DDSD_WIDTH | DDSD_PIXELFORMAT
    if info.compressed:
        flags |= DDSD_LINEARSIZE
        pitch = info.level_bytes(w, h)
    else:
        flags |= DDSD_PITCH
        pitch = w * info.texel
    caps = DDSCAPS_TEXTURE
    if count > 1:
        flags |= DDSD_MIPMAPCOUNT
        caps |= DDSCAPS_COMPLEX | DDSCAPS_MIPMAP
    pixel_format = struct.pack("<II4s5I", 32, DDPF_FOURCC, b"DX10", 0, 0, 0, 0, 0)
    header = struct.pack("<7I44x", 124, flags, h, w, pitch, 0, count) + pixel_format
    header += struct.pack("<5I", caps, 0, 0, 0, 0)
    dx10 = struct.pack("<5I", DXGI[texture.fmt], D3D10_RESOURCE_DIMENSION_TEXTURE2D, 0, 1, 0)
    return MAGIC + header + dx10 + b"".join(texture.levels)


def parse_dds(data: bytes, *, name: str = "DDS data") -> Texture:
    """Read a DDS file's bytes; raises :class:`InputError` for what nmbake cannot read."""
    if len(data) < 128 or data[:4] != MAGIC:
        raise InputError(f"{name}: not a DDS file (no 'DDS ' header); give a .dds texture")
    size, _flags, h, w, _pitch, depth, count = struct.unpack_from("<7I", data, 4)
    _pf_size, pf_flags, fourcc = struct.unpack_from("<II4s", data, 76)
    caps2 = struct.unpack_from("<I", data, 112)[0]
    if size != 124 or w == 0 or h == 0:
        raise InputError(f"{name}: damaged DDS header; re-export the texture")
    offset = 128
    if pf_flags & DDPF_FOURCC and fourcc == b"DX10":
        if len(data) < 148:
            raise InputError(f"{name}: DDS file is truncated; re-export it")
        dxgi, dim, _misc, array, _misc2 = struct.unpack_from("<5I", data, 128)
        offset = 148
        fmt = FORMAT_OF_DXGI.get(dxgi)
        if dim != D3D10_RESOURCE_DIMENSION_TEXTURE2D or array > 1:
            raise InputError(f"{name}: DDS holds a texture array, cube or volume; nmbake reads "
                             "single 2D textures")
        what = f"DXGI format {dxgi}"
    else:
        fmt = LEGACY_FOURCC.get(fourcc) if pf_flags & DDPF_FOURCC else None
        what = f"fourCC {fourcc!r}" if pf_flags & DDPF_FOURCC else "an uncompressed legacy format"
    if fmt is None:
        known = ", ".join(sorted(DXGI))
        raise InputError(f"{name}: DDS in {what}, which nmbake does not read; re-export as one "
                         f"of {known} (e.g. nmbake encode MAP -o OUT.dds --format bc5)")
    if caps2 & 0x200 or depth > 1:  # DDSCAPS2_CUBEMAP, or a volume
        raise InputError(f"{name}: DDS holds a cube map or volume; nmbake reads 2D textures")
    return Texture(fmt, w, h, _split_levels(data, offset, fmt, w, h, max(1, count), name))


def _split_levels(data: bytes, offset: int, fmt: str, w: int, h: int, count: int,
                  name: str) -> tuple[bytes, ...]:
    info, levels = FORMATS[fmt], []
    for _ in range(count):
        n = info.level_bytes(w, h)
        if offset + n > len(data):
            raise InputError(f"{name}: DDS file is truncated (level {len(levels)} of {count} "
                             "incomplete); re-export it")
        levels.append(bytes(data[offset:offset + n]))
        offset += n
        w, h = max(1, w // 2), max(1, h // 2)
    return tuple(levels)


def read_dds(path: str | Path) -> Texture:
    """Read a DDS file (see :func:`parse_dds`)."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: no such file; check the path")
    return parse_dds(p.read_bytes(), name=str(p))
