"""The PNG writer of :func:`nmbake.io.images.write_image`: row filters in numpy, ISA-L deflate.

libpng's deflate (zlib) dominates writing a 2K map at level 1; ISA-L's (``isal``, the Intel
Storage Acceleration Library's igzip) is 3-4x faster at its level 1 and makes smaller files on
normal maps (measured in docs/engine-formats.md, "Writing PNG fast"). The file is a standard
PNG: signature, ``IHDR``, optional ``tEXt`` chunks, one ``IDAT`` holding a zlib stream of the
filtered rows, ``IEND``; no ``sRGB``/``gAMA`` chunk (normal maps are data).

Compression levels (``--compression``), chosen from those measurements:

- 0: stored (zlib level 0), "up" filter: no compression at all;
- 1-3: ISA-L at that level, "up" filter for every row (the fast tier; 1 is the default);
- 4-9: zlib at that level with libpng's adaptive filter choice per row (the smallest of None,
  Sub, Up, Average, Paeth by the sum of absolute signed bytes): small files, slower.

Without ``isal`` installed, levels 1-3 use the standard library's zlib (the same pixels a
reader sees, a slower write).
"""

from __future__ import annotations

import os
import struct
import zlib
from collections.abc import Iterable
from pathlib import Path

import numpy as np
import numpy.typing as npt

from nmbake.io.files import atomic_output, interruptible

SIGNATURE = b"\x89PNG\r\n\x1a\n"
COLOUR_TYPE = {1: 0, 2: 4, 3: 2, 4: 6}  # channels -> grey, grey+alpha, RGB, RGBA
FILTER_NONE, FILTER_SUB, FILTER_UP, FILTER_AVERAGE, FILTER_PAETH = range(5)
FAST_MAX_LEVEL = 3
"""Levels up to this use ISA-L and the "up" filter; above it, zlib and adaptive filters."""

Pixels = npt.NDArray[np.uint8] | npt.NDArray[np.uint16]


def _chunk(kind: bytes, data: bytes | memoryview) -> bytes:
    """A chunk's length, type, data and CRC (the data copied once: use for small chunks)."""
    return struct.pack(">I", len(data)) + kind + bytes(data) + _crc(kind, data)


def _crc(kind: bytes, data: bytes | memoryview) -> bytes:
    return struct.pack(">I", zlib.crc32(data, zlib.crc32(kind)) & 0xFFFFFFFF)


def _rows(pixels: Pixels) -> tuple[npt.NDArray[np.uint8], int]:
    """The image as rows of bytes (16-bit samples big-endian, as PNG stores them) and the
    bytes per pixel (the distance the Sub, Average and Paeth filters look left)."""
    px = pixels if pixels.ndim == 3 else pixels[:, :, None]
    h, _, c = px.shape
    data = px.astype(">u2", copy=False) if px.dtype == np.uint16 else px
    return np.ascontiguousarray(data).view(np.uint8).reshape(h, -1), c * px.dtype.itemsize


def filtered_rows(pixels: Pixels) -> npt.NDArray[np.uint8]:
    """The image's scanlines, each prefixed by filter type 2 (up): byte minus the byte above."""
    rows, _ = _rows(pixels)
    out = np.empty((rows.shape[0], rows.shape[1] + 1), dtype=np.uint8)
    out[:, 0] = FILTER_UP
    out[0, 1:] = rows[0]  # the row above the first is zeros
    np.subtract(rows[1:], rows[:-1], out=out[1:, 1:])  # wraps modulo 256, as PNG's filter does
    return out


def _candidates(rows: npt.NDArray[np.uint8], above: npt.NDArray[np.uint8], bpp: int
                ) -> list[npt.NDArray[np.uint8]]:
    """Rows filtered by each of the five PNG filters (index = filter type); ``above`` is the
    row before the first (zeros at the top of the image)."""
    x = rows.astype(np.int16)
    up = np.empty_like(x)
    up[0] = above
    up[1:] = x[:-1]
    left = np.zeros_like(x)
    left[:, bpp:] = x[:, :-bpp]
    upleft = np.zeros_like(x)
    upleft[:, bpp:] = up[:, :-bpp]
    # Paeth predicts the neighbour closest to left + up - upleft (ties: left, then up).
    pa, pb = np.abs(up - upleft), np.abs(left - upleft)
    pc = np.abs(left + up - 2 * upleft)
    paeth = np.where((pa <= pb) & (pa <= pc), left, np.where(pb <= pc, up, upleft))
    preds = (left, up, (left + up) >> 1, paeth)
    return [rows, *((x - p).astype(np.uint8) for p in preds)]


ADAPTIVE_STRIP_BYTES = 1 << 20
"""Rows are filtered a strip of about this many bytes at a time (int16 temporaries stay small:
a 4K 16-bit RGB image would need gigabytes at once)."""


def adaptive_rows(pixels: Pixels) -> npt.NDArray[np.uint8]:
    """Scanlines with libpng's heuristic filter per row: the one whose bytes, read as signed,
    have the smallest sum of absolute values (smaller files at high zlib levels)."""
    rows, bpp = _rows(pixels)
    h, n = rows.shape
    out = np.empty((h, n + 1), dtype=np.uint8)
    step = max(1, ADAPTIVE_STRIP_BYTES // n)
    for i in range(0, h, step):
        block = rows[i:i + step]
        above = rows[i - 1] if i else np.zeros(n, np.uint8)
        options = _candidates(block, above, bpp)
        scores = np.stack([np.abs(f.view(np.int8).astype(np.int16)).sum(axis=1)
                           for f in options])
        best = np.argmin(scores, axis=0)
        dest = out[i:i + step]
        dest[:, 0] = best
        for kind, filtered in enumerate(options):
            pick = best == kind
            dest[pick, 1:] = filtered[pick]
    return out


PARALLEL_MIN_BYTES = 1 << 21
"""Rows of at least this many bytes per thread are deflated in parallel pieces (2K 8-bit RGB:
12 MB, 32 ms in one piece, 20 ms in two on this 2-core machine, measured)."""
MAX_PIECES = 4


def _pieces(data: memoryview) -> list[memoryview]:
    count = min(MAX_PIECES, os.cpu_count() or 1, max(1, len(data) // PARALLEL_MIN_BYTES))
    step = -(-len(data) // count)
    return [data[i:i + step] for i in range(0, len(data), step)]


def _isal_parallel(data: memoryview, level: int) -> bytes:
    """One zlib stream deflated in pieces on threads (ISA-L releases the GIL), as pigz does:
    each piece a raw deflate stream ended by a sync flush (a byte-aligned empty stored block),
    the last one finished; then the zlib header and the Adler-32 of the whole."""
    from concurrent.futures import ThreadPoolExecutor

    from isal import isal_zlib

    pieces = _pieces(data)

    def piece(i: int) -> bytes:
        c = isal_zlib.compressobj(level, isal_zlib.DEFLATED, -15)
        last = i == len(pieces) - 1
        return c.compress(pieces[i]) + c.flush(isal_zlib.Z_FINISH if last else
                                               isal_zlib.Z_SYNC_FLUSH)

    if len(pieces) == 1:
        return bytes(isal_zlib.compress(data, level))
    with ThreadPoolExecutor(len(pieces), thread_name_prefix="nmbake-deflate") as pool:
        body = list(pool.map(piece, range(len(pieces))))
    # 0x78 0x01: deflate, 32 KB window, "fastest" (the check bits make it divisible by 31)
    return b"\x78\x01" + b"".join(body) + struct.pack(">I", isal_zlib.adler32(data))


def deflate(data: bytes | memoryview, level: int) -> bytes:
    """A zlib stream of ``data``: ISA-L at levels 1-3 when installed (in parallel pieces for
    large images), else zlib at ``level``."""
    if 1 <= level <= FAST_MAX_LEVEL:
        try:
            import isal  # noqa: F401
        except ImportError:  # pragma: no cover - isal is a dependency
            pass
        else:
            return _isal_parallel(memoryview(data).cast("B"), level)
    return zlib.compress(data, level)


def _header(pixels: Pixels, text: dict[str, str] | None) -> bytes:
    px = pixels if pixels.ndim == 3 else pixels[:, :, None]
    h, w, c = px.shape
    if px.dtype not in (np.uint8, np.uint16) or c not in COLOUR_TYPE:
        raise ValueError(f"PNG holds 1-4 channels of uint8/uint16, not {c} of {px.dtype}")
    if h == 0 or w == 0:
        raise ValueError("a PNG has at least one pixel")
    depth = 8 if px.dtype == np.uint8 else 16
    parts = [SIGNATURE, _chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, depth, COLOUR_TYPE[c],
                                                    0, 0, 0))]
    for key, value in (text or {}).items():
        parts.append(_chunk(b"tEXt", key.encode("latin-1", "replace")[:79] + b"\0" +
                            str(value).encode("latin-1", "replace")))
    return b"".join(parts)


def _idat(pixels: Pixels, level: int) -> bytes:
    if not 0 <= level <= 9:
        raise ValueError(f"PNG compression level is 0-9, not {level}")
    rows = adaptive_rows(pixels) if level > FAST_MAX_LEVEL else filtered_rows(pixels)
    return deflate(memoryview(rows).cast("B"), level)


def encode_png(pixels: Pixels, *, level: int = 1, text: dict[str, str] | None = None) -> bytes:
    """The bytes of a PNG holding ``pixels`` ((H, W) or (H, W, C), C = 1-4, uint8 or uint16).

    >>> png = encode_png(np.zeros((2, 3, 3), np.uint8))
    >>> png[:8] == SIGNATURE, png[12:16], struct.unpack(">II", png[16:24])
    (True, b'IHDR', (3, 2))
    """
    head = _header(pixels, text)
    idat = _idat(pixels, level)
    return head + _chunk(b"IDAT", idat) + _chunk(b"IEND", b"")


def save_png(path: Path, pixels: Pixels, *, level: int = 1,
             text: dict[str, str] | None = None) -> None:
    """Encode ``pixels`` and write the file at ``path`` (no temporary file: see
    :func:`write_png`). A short write or a failed close raises :class:`OSError`."""
    head = _header(pixels, text)
    # Opened before the slow part: if a signal stops the run meanwhile, the caller removes
    # the name and this thread, abandoned, writes to an unlinked file, never a new one.
    with open(path, "wb") as fh:  # close() flushes and reports a full disk as OSError
        idat = _idat(pixels, level)
        fh.write(head)
        fh.write(struct.pack(">I", len(idat)) + b"IDAT")
        fh.write(idat)  # the compressed stream is written as it is, never copied
        fh.write(_crc(b"IDAT", idat))
        fh.write(_chunk(b"IEND", b""))


def write_png(path: str | Path, pixels: Pixels, *, inputs: Iterable[Path | None] = (),
              level: int = 1, text: dict[str, str] | None = None) -> Path:
    """Write ``pixels`` as a PNG atomically, never over one of ``inputs``; a failed write
    (a full disk) is one :class:`~nmbake.errors.OutputError` naming the free space."""
    p = Path(path)
    with atomic_output(p, inputs=inputs) as tmp:
        interruptible(lambda: save_png(tmp, pixels, level=level, text=text))
    return p
