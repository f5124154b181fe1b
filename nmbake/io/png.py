"""The PNG writer of :func:`nmbake.io.images.write_image`: row filters in numpy, ISA-L deflate.

libpng's deflate (zlib) dominates writing a 2K map at level 1; ISA-L's (``isal``, the Intel
Storage Acceleration Library's igzip) is 3-4x faster at its level 1 and makes smaller files on
normal maps (measured in docs/engine-formats.md, "Writing PNG fast"). The file is a standard
PNG: signature, ``IHDR``, optional ``tEXt`` chunks, ``IDAT`` chunks holding one zlib stream of
the filtered rows, ``IEND``; no ``sRGB``/``gAMA`` chunk (normal maps are data).

Compression levels (``--compression``), chosen from those measurements:

- 0: stored (zlib level 0), "up" filter: no compression at all;
- 1-3: ISA-L at that level, "up" filter for every row (the fast tier; 1 is the default);
- 4-9: zlib at that level with libpng's adaptive filter choice per row (the smallest of None,
  Sub, Up, Average, Paeth by the sum of absolute signed bytes): small files, slower.

Without ``isal`` installed, levels 1-3 use the standard library's zlib (the same pixels a
reader sees, a slower write).

The rows are filtered a strip at a time into a small buffer that is reused, deflated at once
and written as ``IDAT`` chunks as the stream comes: no full-size filtered copy and no joined
stream, since fresh memory costs more than the work on it here (the first touch of 12 MB:
about 30 ms in a new process on this VM, 3 ms when reused). Large images are deflated in
pieces on threads, as pigz does (see :func:`_write_stream`).
"""

from __future__ import annotations

import os
import struct
import zlib
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
import numpy.typing as npt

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


class _Strips:
    """Filtered scanlines of an image, a strip of rows at a time, in buffers reused from strip
    to strip (one :class:`_Strips` per thread).

    Each scanline is the filter type byte and the row's bytes filtered by it: type 2 (up,
    byte minus the byte above) for every row, or libpng's adaptive choice per row.
    """

    def __init__(self, pixels: Pixels, *, adaptive: bool) -> None:
        px = pixels if pixels.ndim == 3 else pixels[:, :, None]
        self.px = px
        self.wide = px.dtype == np.uint16  # PNG stores 16-bit samples big-endian
        self.bpp = px.shape[2] * px.dtype.itemsize
        self.width = px.shape[1] * self.bpp
        # 8-bit rows in one block are PNG's bytes already: read in place, never copied.
        self.flat = (px.reshape(px.shape[0], -1)
                     if not self.wide and px.flags.c_contiguous else None)
        self.adaptive = adaptive
        self.step = max(1, STRIP_BYTES // (self.width + 1))
        self._src: npt.NDArray[Any] | None = None
        self._out: npt.NDArray[np.uint8] | None = None

    def _bytes(self, a: int, b: int) -> npt.NDArray[np.uint8]:
        """Rows a-1 .. b-1 as PNG bytes (row a-1 zeros at the top of the image)."""
        if self.flat is not None and a > 0:
            return self.flat[a - 1:b]
        n = b - a + 1
        if self._src is None or self._src.shape[0] < n:
            self._src = np.empty((self.step + 1, *self.px.shape[1:]),
                                 ">u2" if self.wide else np.uint8)
        src = self._src[:n]
        if a > 0:
            src[0] = self.px[a - 1]
        else:
            src[0] = 0
        src[1:] = self.px[a:b]  # 16 bit: swapped to big-endian as it is copied
        return src.view(np.uint8).reshape(n, self.width)

    def strip(self, a: int, b: int) -> npt.NDArray[np.uint8]:
        """Scanlines a .. b-1, filtered (valid until the next call)."""
        src = self._bytes(a, b)
        if self._out is None:
            self._out = np.empty((self.step, self.width + 1), np.uint8)
        out = self._out[:b - a]
        if self.adaptive:
            _adaptive(src[1:], src[0], self.bpp, out)
        else:
            out[:, 0] = FILTER_UP
            np.subtract(src[1:], src[:-1], out=out[:, 1:])  # wraps modulo 256 as PNG's does
        return out

    def __call__(self, start: int, stop: int) -> Iterator[npt.NDArray[np.uint8]]:
        """The strips of scanlines ``start`` .. ``stop - 1``, in order."""
        for a in range(start, stop, self.step):
            yield self.strip(a, min(a + self.step, stop))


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


def _adaptive(rows: npt.NDArray[np.uint8], above: npt.NDArray[np.uint8], bpp: int,
              out: npt.NDArray[np.uint8]) -> None:
    """libpng's heuristic filter per row into ``out``: the one whose bytes, read as signed,
    have the smallest sum of absolute values (smaller files at high zlib levels)."""
    options = _candidates(rows, above, bpp)
    scores = np.stack([np.abs(f.view(np.int8).astype(np.int16)).sum(axis=1) for f in options])
    best = np.argmin(scores, axis=0)
    out[:, 0] = best
    for kind, filtered in enumerate(options):
        pick = best == kind
        out[pick, 1:] = filtered[pick]


def filtered_scanlines(pixels: Pixels, *, adaptive: bool = False) -> npt.NDArray[np.uint8]:
    """All scanlines as the writer filters them, in one (H, row bytes + 1) array: for tests
    and tools (the writer itself never holds them all)."""
    strips = _Strips(pixels, adaptive=adaptive)
    return np.concatenate([s.copy() for s in strips(0, pixels.shape[0])])


STRIP_BYTES = 1 << 18
"""Scanlines are filtered and deflated about this many bytes at a time: small enough to stay
in the core's cache between the filter and the deflate, large enough that Python's per-strip
work is noise; adaptive filtering's int16 temporaries are a few times this."""
PARALLEL_MIN_BYTES = 1 << 21
"""Rows of at least this many bytes per thread are deflated in parallel pieces (2K 8-bit RGB:
12 MB, 32 ms in one piece, 20 ms in two on this 2-core machine, measured)."""
MAX_PIECES = 4
IDAT_BYTES = 1 << 18
"""The compressed stream is written in IDAT chunks of about this size (libpng: 8 kB)."""


def _piece_bounds(height: int, row_bytes: int) -> list[tuple[int, int]]:
    """Row ranges of the pieces deflated on their own threads (one piece for small images)."""
    total = height * (row_bytes + 1)
    count = min(MAX_PIECES, os.cpu_count() or 1, max(1, total // PARALLEL_MIN_BYTES), height)
    edges = [round(i * height / count) for i in range(count + 1)]
    return list(zip(edges[:-1], edges[1:], strict=True))


class _Idat:
    """Writes a byte stream to ``fh`` as IDAT chunks of about :data:`IDAT_BYTES` (the parts of
    a chunk go out as they are: never joined into one copy)."""

    def __init__(self, fh: BinaryIO, crc32: Callable[[Any, int], int]) -> None:
        self.fh, self.crc32 = fh, crc32
        self.parts: list[bytes] = []
        self.size = 0

    def write(self, data: bytes) -> None:
        if data:
            self.parts.append(data)
            self.size += len(data)
            if self.size >= IDAT_BYTES:
                self.flush()

    def flush(self) -> None:
        if not self.size:
            return
        crc = self.crc32(b"IDAT", 0)
        self.fh.write(struct.pack(">I", self.size) + b"IDAT")
        for part in self.parts:
            crc = self.crc32(part, crc)
            self.fh.write(part)
        self.fh.write(struct.pack(">I", crc & 0xFFFFFFFF))
        self.parts, self.size = [], 0


def _zlib_header(level: int) -> bytes:
    """CMF (deflate, 32 kB window) and FLG with the level hint (RFC 1950) and check bits."""
    hint = 0 if level <= 1 else 1 if level <= 5 else 2 if level == 6 else 3
    cmf, flg = 0x78, hint << 6
    return bytes((cmf, flg + 31 - (cmf * 256 + flg) % 31))


def _adler32_combine(first: int, second: int, second_len: int) -> int:
    """The Adler-32 of two byte runs one after the other, from the two runs' Adler-32s (the
    sums RFC 1950 defines: A = 1 + the bytes, B = the sum of each prefix's A, mod 65521)."""
    base = 65521
    a1, b1, a2, b2 = first & 0xFFFF, first >> 16, second & 0xFFFF, second >> 16
    a = (a1 + a2 - 1) % base
    b = (b1 + b2 + second_len * (a1 - 1)) % base
    return (b << 16) | a


def _codec(level: int) -> Any:
    """The module that deflates at ``level``: ISA-L's zlib at 1-3 when installed, else zlib."""
    if 1 <= level <= FAST_MAX_LEVEL:
        try:
            from isal import isal_zlib
        except ImportError:  # pragma: no cover - isal is a dependency
            return zlib
        return isal_zlib
    return zlib


def _deflate_rows(strips: _Strips, start: int, stop: int, *, level: int, last: bool,
                  sink: Callable[[bytes], None]) -> tuple[int, int]:
    """Filter and deflate scanlines ``start`` .. ``stop - 1`` as one raw deflate stream into
    ``sink``, ended by a sync flush (a byte-aligned empty stored block) unless ``last``, when
    it is finished. Returns the Adler-32 of the filtered bytes and their count."""
    codec = _codec(level)
    c = codec.compressobj(level, codec.DEFLATED, -15)
    adler, count = 1, 0
    for strip in strips(start, stop):
        data = memoryview(strip).cast("B")
        adler = codec.adler32(data, adler)
        count += len(data)
        sink(c.compress(data))
    sink(c.flush(codec.Z_FINISH if last else codec.Z_SYNC_FLUSH))
    return adler, count


def _write_stream(fh: BinaryIO, pixels: Pixels, level: int) -> None:
    """The IDAT chunks: one zlib stream of the filtered scanlines, deflated in pieces of rows
    on threads when the image is large (the compressors release the GIL): each piece a raw
    deflate stream closed by a sync flush, the last one finished, behind one zlib header and
    followed by the Adler-32 of the whole, combined from the pieces'. The first piece is
    written as it comes; the others are held (in small parts) until it is done."""
    import threading

    adaptive = level > FAST_MAX_LEVEL
    channels = pixels.shape[2] if pixels.ndim == 3 else 1
    bounds = _piece_bounds(pixels.shape[0], pixels.shape[1] * channels * pixels.dtype.itemsize)
    out = _Idat(fh, _codec(level).crc32)
    out.write(_zlib_header(level))
    held: list[list[bytes]] = [[] for _ in bounds]
    sums: list[tuple[int, int] | BaseException | None] = [None] * len(bounds)

    def piece(i: int) -> None:
        try:
            sums[i] = _deflate_rows(_Strips(pixels, adaptive=adaptive), *bounds[i],
                                    level=level, last=i == len(bounds) - 1,
                                    sink=out.write if i == 0 else held[i].append)
        except BaseException as exc:  # noqa: BLE001 - re-raised in the writing thread
            sums[i] = exc

    # Daemon threads: a signal that abandons the write (see save_png) never waits for them.
    workers = [threading.Thread(target=piece, args=(i,), daemon=True, name="nmbake-deflate")
               for i in range(1, len(bounds))]
    for w in workers:
        w.start()
    piece(0)
    for w in workers:
        w.join()
    adler = 1
    for i, result in enumerate(sums):
        if isinstance(result, BaseException) or result is None:
            raise result if result is not None else RuntimeError("a deflate piece did not run")
        for part in held[i]:
            out.write(part)
        adler = result[0] if i == 0 else _adler32_combine(adler, *result)
    out.write(struct.pack(">I", adler))
    out.flush()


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


def save_png(path: Path, pixels: Pixels, *, level: int = 1,
             text: dict[str, str] | None = None) -> None:
    """Encode ``pixels`` ((H, W) or (H, W, C), C = 1-4, uint8 or uint16) and write the file
    at ``path``, as it is (no temporary file, no signal handling: commands, tests and tools
    write through :func:`nmbake.io.images.write_image`, which adds both). A short write or a
    failed close raises :class:`OSError`.

    >>> import tempfile
    >>> with tempfile.TemporaryDirectory() as d:
    ...     save_png(Path(d) / "x.png", np.zeros((2, 3, 3), np.uint8))
    ...     png = (Path(d) / "x.png").read_bytes()
    >>> png[:8] == SIGNATURE, png[12:16], struct.unpack(">II", png[16:24])
    (True, b'IHDR', (3, 2))
    """
    if not 0 <= level <= 9:
        raise ValueError(f"PNG compression level is 0-9, not {level}")
    head = _header(pixels, text)
    # Opened before the slow part: if a signal stops the run meanwhile, the caller removes
    # the name and this thread, abandoned, writes to an unlinked file, never a new one.
    with open(path, "wb") as fh:  # close() flushes and reports a full disk as OSError
        fh.write(head)
        _write_stream(fh, pixels, level)
        fh.write(_chunk(b"IEND", b""))
