"""KTX2 files, written against the Khronos KTX 2.0 specification.

Layout: the 12-byte identifier, a header (vkFormat, typeSize, size, level count,
supercompression scheme), the index (where the data format descriptor and key/value data are),
the level index (offset, length and uncompressed length of each level, level 0 first), the data
format descriptor (one basic block: colour model, block size, one sample per channel), the
key/value data (``KTXwriter``), then the levels, **smallest first in the file**, each aligned to
``lcm(block or texel size, 4)`` bytes (to 1 when supercompressed). Supercompression scheme 2 is
Zstandard, one frame per level.
"""

from __future__ import annotations

import math
import struct
from pathlib import Path

from nmbake import __version__
from nmbake.blocks import FORMATS
from nmbake.errors import InputError, OutputError
from nmbake.io.dds import Texture

IDENTIFIER = b"\xabKTX 20\xbb\r\n\x1a\n"
VK_FORMAT = {"bc5": 141, "bc7": 145, "bc3n": 137, "rgba8": 37, "rg8": 16, "bc4": 139, "r8": 9}
FORMAT_OF_VK = {code: name for name, code in VK_FORMAT.items()}
SCHEME_NONE, SCHEME_ZSTD = 0, 2

# Data format descriptor: colour models and channel ids (Khronos Data Format 1.3).
MODEL_RGBSDA, MODEL_BC3, MODEL_BC4, MODEL_BC5, MODEL_BC7 = 1, 130, 131, 132, 134
PRIMARIES_BT709, TRANSFER_LINEAR = 1, 1
CHANNEL_R, CHANNEL_G, CHANNEL_B, CHANNEL_A = 0, 1, 2, 15
# (colour model, [(bit offset, bit length, channel id)]) per format.
DESCRIPTORS: dict[str, tuple[int, list[tuple[int, int, int]]]] = {
    "bc5": (MODEL_BC5, [(0, 64, CHANNEL_R), (64, 64, CHANNEL_G)]),
    "bc3n": (MODEL_BC3, [(0, 64, CHANNEL_A), (64, 64, 0)]),
    "bc7": (MODEL_BC7, [(0, 128, 0)]),
    "bc4": (MODEL_BC4, [(0, 64, 0)]),
    "rgba8": (MODEL_RGBSDA, [(0, 8, CHANNEL_R), (8, 8, CHANNEL_G), (16, 8, CHANNEL_B),
                             (24, 8, CHANNEL_A)]),
    "rg8": (MODEL_RGBSDA, [(0, 8, CHANNEL_R), (8, 8, CHANNEL_G)]),
    "r8": (MODEL_RGBSDA, [(0, 8, CHANNEL_R)]),
}


def data_format_descriptor(fmt: str) -> bytes:
    """The DFD of ``fmt``: its total size, then one basic descriptor block."""
    info = FORMATS[fmt]
    model, samples = DESCRIPTORS[fmt]
    block = (3, 3, 0, 0) if info.compressed else (0, 0, 0, 0)
    plane = info.block if info.compressed else info.texel
    body = struct.pack("<IHH4B4B8B", 0, 2, 24 + 16 * len(samples), model, PRIMARIES_BT709,
                       TRANSFER_LINEAR, 0, *block, plane, 0, 0, 0, 0, 0, 0, 0)
    upper = 0xFFFFFFFF if info.compressed else 255
    for offset, length, channel in samples:
        body += struct.pack("<HBB4BII", offset, length - 1, channel, 0, 0, 0, 0, 0, upper)
    return struct.pack("<I", 4 + len(body)) + body


def _key_value(key: str, value: str) -> bytes:
    entry = key.encode() + b"\0" + value.encode() + b"\0"
    return struct.pack("<I", len(entry)) + entry + b"\0" * (-len(entry) % 4)


def ktx2_bytes(texture: Texture, *, zstd_level: int | None = None) -> bytes:
    """The whole KTX2 file of ``texture``; ``zstd_level`` turns on Zstandard supercompression."""
    info = FORMATS[texture.fmt]
    count = len(texture.levels)
    payloads = list(texture.levels)
    scheme = SCHEME_NONE
    if zstd_level is not None:
        try:
            import zstandard
        except ImportError:
            raise OutputError("--zstd needs the zstandard package: pip install zstandard"
                              ) from None
        scheme = SCHEME_ZSTD
        compressor = zstandard.ZstdCompressor(level=zstd_level)
        payloads = [compressor.compress(p) for p in payloads]
    dfd = data_format_descriptor(texture.fmt)
    kvd = _key_value("KTXwriter", f"nmbake {__version__}")
    dfd_offset = 80 + 24 * count
    kvd_offset = dfd_offset + len(dfd)
    cursor = kvd_offset + len(kvd)
    align = 1 if scheme else math.lcm(info.block or info.texel, 4)
    placed: list[tuple[int, int]] = [(0, 0)] * count
    data = bytearray()
    for level in reversed(range(count)):  # smallest level first in the file
        pad = -cursor % align
        data += b"\0" * pad
        cursor += pad
        placed[level] = (cursor, len(payloads[level]))
        data += payloads[level]
        cursor += len(payloads[level])
    header = IDENTIFIER + struct.pack("<9I", VK_FORMAT[texture.fmt], 1, texture.width,
                                      texture.height, 0, 0, 1, count, scheme)
    header += struct.pack("<4I2Q", dfd_offset, len(dfd), kvd_offset, len(kvd), 0, 0)
    for level, (offset, length) in enumerate(placed):
        header += struct.pack("<3Q", offset, length, len(texture.levels[level]))
    return header + dfd + kvd + bytes(data)


def parse_ktx2(data: bytes, *, name: str = "KTX2 data") -> Texture:
    """Read a KTX2 file's bytes; raises :class:`InputError` for what nmbake cannot read."""
    if len(data) < 80 or data[:12] != IDENTIFIER:
        raise InputError(f"{name}: not a KTX2 file (no KTX 20 identifier); give a .ktx2 texture")
    vk, _type, w, h, depth, layers, faces, count, scheme = struct.unpack_from("<9I", data, 12)
    fmt = FORMAT_OF_VK.get(vk)
    if fmt is None:
        known = ", ".join(sorted(VK_FORMAT))
        raise InputError(f"{name}: KTX2 in vkFormat {vk}, which nmbake does not read; re-export "
                         f"as one of {known} (e.g. nmbake encode MAP -o OUT.ktx2 --format bc5)")
    if depth > 1 or layers > 1 or faces != 1 or w == 0 or h == 0:
        raise InputError(f"{name}: KTX2 holds an array, cube or volume; nmbake reads 2D textures")
    if scheme not in (SCHEME_NONE, SCHEME_ZSTD):
        raise InputError(f"{name}: KTX2 supercompression scheme {scheme} is not read by nmbake "
                         "(only none and Zstandard); re-encode it")
    count = max(1, count)
    if len(data) < 80 + 24 * count:
        raise InputError(f"{name}: KTX2 file is truncated; re-export it")
    levels = []
    for level in range(count):
        offset, length, full = struct.unpack_from("<3Q", data, 80 + 24 * level)
        if offset + length > len(data):
            raise InputError(f"{name}: KTX2 file is truncated (level {level}); re-export it")
        payload = bytes(data[offset:offset + length])
        if scheme == SCHEME_ZSTD:
            payload = _inflate(payload, full, name)
        expected = FORMATS[fmt].level_bytes(max(1, w >> level), max(1, h >> level))
        if len(payload) != expected:
            raise InputError(f"{name}: KTX2 level {level} holds {len(payload)} bytes, not "
                             f"{expected}; re-export it")
        levels.append(payload)
    return Texture(fmt, w, h, tuple(levels))


def _inflate(payload: bytes, size: int, name: str) -> bytes:
    try:
        import zstandard
    except ImportError:
        raise InputError(f"{name}: KTX2 is Zstandard-supercompressed; install zstandard to read "
                         "it") from None
    try:
        return bytes(zstandard.ZstdDecompressor().decompress(payload, max_output_size=size))
    except zstandard.ZstdError as exc:
        raise InputError(f"{name}: damaged Zstandard data ({exc}); re-export it") from None


def read_ktx2(path: str | Path) -> Texture:
    """Read a KTX2 file (see :func:`parse_ktx2`)."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: no such file; check the path")
    return parse_ktx2(p.read_bytes(), name=str(p))
