"""Image files through OpenImageIO: read any depth and channel count, write atomically.

Reads whatever OpenImageIO reads (PNG, TIFF, EXR, TGA, JPEG, ...) keeping 8 and 16 bit
integers as uint8 / uint16 and everything else as float32. Writes PNG (8/16 bit, through
:mod:`nmbake.io.png`, faster than libpng), TIFF (8/16/32-bit float), EXR (half/float) and TGA
(8 bit, through OpenImageIO), chosen by extension and depth. Normal maps are data: nothing is
tagged sRGB.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from nmbake.errors import InputError, OutputError
from nmbake.io.files import (
    atomic_output,
    interruptible,
    is_stdio,
    stdin_file,
    stdio_extension,
    stdout_output,
    write_failed,
)

# Level 1 (ISA-L, "up" filter; nmbake.io.png): on a 2K normal map 3-4x faster than zlib's
# level 1 through libpng, with files ~10% smaller; levels 4-9 ask for small files (zlib with
# adaptive filters). Measured in docs/engine-formats.md, "Writing PNG fast".
DEFAULT_PNG_COMPRESSION = 1

WRITERS: dict[str, tuple[int, ...]] = {
    ".png": (8, 16),
    ".tif": (8, 16, 32),
    ".tiff": (8, 16, 32),
    ".exr": (16, 32),
    ".tga": (8,),
}


@dataclasses.dataclass(frozen=True)
class ImageInfo:
    """What a file said about its pixels."""

    path: Path
    width: int
    height: int
    channels: int
    bits: int  # 8, 16 (integers), 16 (half, read as float32) or 32 (float)
    is_float: bool
    format: str


@contextlib.contextmanager
def _quiet_stderr() -> Iterator[list[str]]:
    """Capture what C libraries (libpng, libtiff) print on fd 2, so errors stay one line."""
    captured: list[str] = []
    try:
        saved = os.dup(2)
    except OSError:  # pragma: no cover - no fd 2
        yield captured
        return
    with tempfile.TemporaryFile() as sink:
        os.dup2(sink.fileno(), 2)
        try:
            yield captured
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            sink.seek(0)
            captured.append(sink.read().decode(errors="replace"))


def _first_line(text: str) -> str:
    for line in text.splitlines():
        if line.strip():
            return line.strip()
    return "unknown error"


def _error_line(get: Any) -> str:
    """OpenImageIO's error message, first line; its text may quote bytes of a damaged file
    that are not UTF-8 (the binding then raises instead of returning it)."""
    try:
        return _first_line(get())
    except UnicodeDecodeError:
        return "a damaged header"


def read_image(path: str | Path) -> tuple[npt.NDArray[Any], ImageInfo]:
    """Read an image file.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    pixels : (H, W, C) uint8, uint16 or float32
    info : ImageInfo

    Raises
    ------
    InputError
        Missing, empty, unreadable or truncated files, and images with no pixels.
    """
    import OpenImageIO as oiio

    if str(path) == "-":
        return _read_stdin()
    p = Path(path)
    if not p.exists():
        raise InputError(f"{p}: no such file; check the path")
    if p.is_dir():
        raise InputError(f"{p}: is a folder, not an image; give an image file")
    if p.stat().st_size == 0:
        raise InputError(f"{p}: file is empty; re-export the image")
    with _quiet_stderr():
        # Alpha is data too (a height or a mask): never (un)premultiply it.
        config = oiio.ImageSpec()
        config.attribute("oiio:UnassociatedAlpha", 1)
        inp = oiio.ImageInput.open(str(p), config)
        if inp is None:
            why = _error_line(oiio.geterror)
            raise InputError(f"{p}: not a readable image ({why}); re-export it as PNG, TIFF or EXR")
        try:
            spec = inp.spec()
            format_name = str(inp.format_name())
            fmt = spec.format
            base = fmt.basetype
            if base == oiio.UINT8:
                want, bits, is_float = oiio.UINT8, 8, False
            elif base == oiio.UINT16:
                want, bits, is_float = oiio.UINT16, 16, False
            else:
                want, bits, is_float = oiio.FLOAT, (16 if base == oiio.HALF else 32), True
            if spec.width <= 0 or spec.height <= 0 or spec.nchannels <= 0:
                raise InputError(f"{p}: image has zero size; give an image with pixels in it")
            pixels = inp.read_image(0, 0, 0, spec.nchannels, want)
            if pixels is None or inp.has_error:
                why = _error_line(inp.geterror) if inp.has_error else _error_line(oiio.geterror)
                raise InputError(f"{p}: image data is damaged or truncated ({why}); re-export it")
        finally:
            inp.close()
    pixels = np.asarray(pixels)
    if pixels.ndim == 2:
        pixels = pixels[:, :, None]
    if is_float and pixels.dtype != np.float32:
        pixels = pixels.astype(np.float32)
    info = ImageInfo(
        path=p,
        width=spec.width,
        height=spec.height,
        channels=spec.nchannels,
        bits=bits,
        is_float=is_float,
        format=format_name,
    )
    return pixels, info


STDIN_FORMATS = (".png", ".exr", ".tif", ".jpg")
"""Image formats standard input may hold (told from the bytes; TGA has no signature)."""


def _read_stdin() -> tuple[npt.NDArray[Any], ImageInfo]:
    with stdin_file(STDIN_FORMATS, "an image") as tmp:
        try:
            pixels, info = read_image(tmp)
        except InputError as exc:
            raise InputError(str(exc).replace(str(tmp), "-")) from None
    return pixels, dataclasses.replace(info, path=Path("-"))


def image_extension(path: str | Path) -> str:
    """The format ``path`` is written in: its extension; for standard output (``-``) PNG,
    or the ``FORMAT`` of ``FORMAT:-`` (``exr:-``)."""
    return stdio_extension(path, ".png") if is_stdio(path) else Path(path).suffix.lower()


def output_bits(path: str | Path, requested: int | None, input_bits: int) -> int:
    """The depth to write: ``requested``, else what the input holds and the format can store.

    8-bit input gives 8 bit, 16-bit or float input 16 bit (docs/conventions.md); an EXR holds half
    (16) for integer input and float (32) for float input.
    """
    ext = image_extension(path)
    if requested is not None:
        return requested
    if ext == ".exr":
        return 32 if input_bits == 32 else 16
    bits = 8 if input_bits == 8 else 16
    held = WRITERS.get(ext, (bits,))
    return bits if bits in held else max(held)


def compute_bits(path: str | Path, bits: int) -> int:
    """The depth to compute in for ``bits`` at ``path``: EXR half is computed as float and
    stored as half (:func:`as_stored`), every other depth as it is."""
    return 32 if image_extension(path) == ".exr" else bits


def as_stored(pixels: npt.NDArray[Any], path: str | Path, bits: int) -> npt.NDArray[Any]:
    """Pixels computed at :func:`compute_bits` in the dtype ``path`` stores ``bits`` as."""
    if image_extension(path) == ".exr" and bits == 16:
        return pixels.astype(np.float16)
    return pixels


def check_image_output(path: str | Path, bits: int) -> None:
    """Raise :class:`OutputError` unless ``path``'s extension can hold ``bits``."""
    p = Path(path)
    ext = image_extension(p)
    if ext not in WRITERS:
        kinds = ", ".join(sorted(WRITERS))
        raise OutputError(f"{p}: unknown image extension {ext or '(none)'!r}; use one of {kinds}")
    if bits not in WRITERS[ext]:
        held = "/".join(str(b) for b in WRITERS[ext])
        raise OutputError(
            f"{p}: {ext} holds {held}-bit data, not {bits}-bit; change --bits or the extension"
        )


def write_image(
    path: str | Path,
    pixels: npt.NDArray[Any],
    *,
    inputs: Iterable[Path | None] = (),
    compression: int | None = None,
    attributes: dict[str, Any] | None = None,
) -> Path:
    """Write ``pixels`` to ``path`` atomically, never over one of ``inputs``.

    Parameters
    ----------
    path : str or Path
        Output file; the extension chooses the format.
    pixels : (H, W, C) uint8, uint16, float16 or float32
        uint8 -> 8 bit, uint16 -> 16 bit, float16 -> half, float32 -> float.
    compression : int, optional
        PNG level 0-9 (default :data:`DEFAULT_PNG_COMPRESSION`; 0 stored, 1-3 ISA-L, 4-9
        zlib with adaptive filters: :mod:`nmbake.io.png`); elsewhere 0 means uncompressed.
    attributes : dict, optional
        Extra metadata (strings) for formats that keep it.
    """
    import OpenImageIO as oiio

    p = Path(path)
    if pixels.dtype == np.uint8:
        bits, fmt = 8, oiio.UINT8
    elif pixels.dtype == np.uint16:
        bits, fmt = 16, oiio.UINT16
    elif pixels.dtype == np.float16:
        bits, fmt = 16, oiio.HALF
    else:
        bits, fmt = 32, oiio.FLOAT
    ext = image_extension(p)
    if ext == ".exr" and pixels.dtype == np.uint16:
        raise OutputError(
            f"{p}: .exr holds half or float data; use --bits 32 or a .png/.tif output"
        )
    check_image_output(p, 16 if pixels.dtype == np.float16 else bits)
    if ext in (".png", ".tga") and pixels.dtype == np.float16:
        raise OutputError(f"{p}: {ext} cannot hold half floats; use .exr")
    level = DEFAULT_PNG_COMPRESSION if compression is None else compression
    target = stdout_output(ext) if is_stdio(p) else atomic_output(p, inputs=inputs)
    if ext == ".png":  # 8/16-bit integers: the PNG writer of nmbake.io.png, not libpng
        from nmbake.io.png import save_png

        text = {key: str(value) for key, value in (attributes or {}).items()}
        with target as tmp:
            interruptible(lambda: save_png(tmp, pixels, level=int(level), text=text))
        return p
    h, w = pixels.shape[:2]
    nch = 1 if pixels.ndim == 2 else pixels.shape[2]
    spec = oiio.ImageSpec(w, h, nch, fmt)
    # Data, not colour: no sRGB chunk, no gamma, no colour management on load.
    spec.attribute("oiio:ColorSpace", "Raw")
    spec.attribute("oiio:UnassociatedAlpha", 1)
    if ext in (".tif", ".tiff"):
        spec.attribute("compression", "zip" if compression is None or compression > 0 else "none")
        # No Exif block: a map has no camera data, and libtiff reports writing an empty one as
        # an error at close, which would hide a real one (a full disk).
        spec.attribute("tiff:write_exif", 0)
    elif ext == ".exr":
        spec.attribute("compression", "zip" if compression is None or compression > 0 else "none")
    for key, value in (attributes or {}).items():
        spec.attribute(key, str(value))
    data = np.ascontiguousarray(pixels)
    with target as tmp, _quiet_stderr():
        why = interruptible(lambda: _oiio_write(tmp, spec, data))
        if why is not None:
            raise write_failed(p, why.replace(str(tmp), str(p)))
    return p


def _oiio_write(tmp: Path, spec: Any, data: npt.NDArray[Any]) -> str | None:
    """Write ``data`` with OpenImageIO; the first error line, or None when all went well.

    The writers report a short write (a full disk) through ``geterror()`` while
    ``write_image`` and ``close`` still return True (PNG, TGA), so every call's result and
    the error text are checked.
    """
    import OpenImageIO as oiio

    out = oiio.ImageOutput.create(str(tmp))
    if out is None:
        return f"cannot create a writer: {_first_line(oiio.geterror())}"
    ok = bool(out.open(str(tmp), spec)) and bool(out.write_image(data))
    why = out.geterror()
    ok = bool(out.close()) and ok
    why = why or out.geterror()
    if ok and not why.strip():
        return None
    return _first_line(why) if why.strip() else "the image writer failed"
