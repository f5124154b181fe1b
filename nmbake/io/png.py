"""A fast PNG writer for normal maps: the "up" filter in numpy, deflate by ISA-L.

libpng's deflate (zlib) dominates writing a 2K map at level 1; ISA-L's (``isal``, the Intel
Storage Acceleration Library's igzip) is about 3x faster at its level 1 and makes smaller files
on normal maps (measured in docs/engine-formats.md, "Writing PNG fast"). The file is a
standard PNG: signature, ``IHDR``, optional ``tEXt`` chunks, one ``IDAT`` holding a zlib stream
of the filtered rows, ``IEND``; no ``sRGB``/``gAMA`` chunk (normal maps are data). Without
``isal`` installed, the standard library's zlib is used (the same bytes a reader sees).
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Iterable
from pathlib import Path

import numpy as np
import numpy.typing as npt

from nmbake.errors import OutputError
from nmbake.io.files import atomic_output

SIGNATURE = b"\x89PNG\r\n\x1a\n"
COLOUR_TYPE = {1: 0, 2: 4, 3: 2, 4: 6}  # channels -> grey, grey+alpha, RGB, RGBA
FILTER_UP = 2


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(
        ">I", zlib.crc32(data, zlib.crc32(kind)) & 0xFFFFFFFF)


def filtered_rows(pixels: npt.NDArray[np.uint8] | npt.NDArray[np.uint16]
                  ) -> npt.NDArray[np.uint8]:
    """The image's scanlines, each prefixed by filter type 2 (up): byte minus the byte above.

    16-bit samples are big-endian, as PNG stores them; the filter works on bytes either way.
    """
    h = pixels.shape[0]
    data = pixels.astype(">u2", copy=False) if pixels.dtype == np.uint16 else pixels
    rows = np.ascontiguousarray(data).view(np.uint8).reshape(h, -1)
    out = np.empty((h, rows.shape[1] + 1), dtype=np.uint8)
    out[:, 0] = FILTER_UP
    out[0, 1:] = rows[0]  # the row above the first is zeros
    np.subtract(rows[1:], rows[:-1], out=out[1:, 1:])  # wraps modulo 256, as PNG's filter does
    return out


def deflate(data: bytes | memoryview, level: int) -> bytes:
    """A zlib stream of ``data``: ISA-L at its levels 0-3 when installed, else zlib."""
    try:
        from isal import isal_zlib
    except ImportError:
        return zlib.compress(data, level)
    return bytes(isal_zlib.compress(data, min(level, 3)))


def encode_png(pixels: npt.NDArray[np.uint8] | npt.NDArray[np.uint16], *, level: int = 1,
               text: dict[str, str] | None = None) -> bytes:
    """The bytes of a PNG holding ``pixels`` ((H, W) or (H, W, C), C = 1-4, uint8 or uint16).

    >>> png = encode_png(np.zeros((2, 3, 3), np.uint8))
    >>> png[:8] == SIGNATURE, png[12:16], struct.unpack(">II", png[16:24])
    (True, b'IHDR', (3, 2))
    """
    px = pixels if pixels.ndim == 3 else pixels[:, :, None]
    h, w, c = px.shape
    if px.dtype not in (np.uint8, np.uint16) or c not in COLOUR_TYPE:
        raise ValueError(f"PNG holds 1-4 channels of uint8/uint16, not {c} of {px.dtype}")
    depth = 8 if px.dtype == np.uint8 else 16
    header = struct.pack(">IIBBBBB", w, h, depth, COLOUR_TYPE[c], 0, 0, 0)
    parts = [SIGNATURE, _chunk(b"IHDR", header)]
    for key, value in (text or {}).items():
        parts.append(_chunk(b"tEXt", key.encode("latin-1")[:79] + b"\0" +
                            str(value).encode("latin-1", "replace")))
    parts.append(_chunk(b"IDAT", deflate(memoryview(filtered_rows(px)).cast("B"), level)))
    parts.append(_chunk(b"IEND", b""))
    return b"".join(parts)


def write_png(path: str | Path, pixels: npt.NDArray[np.uint8] | npt.NDArray[np.uint16], *,
              inputs: Iterable[Path | None] = (), level: int = 1,
              text: dict[str, str] | None = None) -> Path:
    """Write ``pixels`` as a PNG atomically, never over one of ``inputs``."""
    p = Path(path)
    data = encode_png(pixels, level=level, text=text)
    with atomic_output(p, inputs=inputs) as tmp:
        try:
            tmp.write_bytes(data)
        except OSError as exc:
            raise OutputError(f"{p}: write failed ({exc.strerror}); check free space and "
                              "permissions") from None
    return p
