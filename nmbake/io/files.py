"""Atomic outputs, checked through to the disk, and the rule that an input is never overwritten.

Every output is written to a temporary file beside it, flushed to the disk, and only then
renamed over the name the user gave; any failure on the way (a full disk, a quota, a file-size
limit, a read-only folder) removes the temporary file and becomes one
:class:`~nmbake.errors.OutputError` line that names the file and the free space left.
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import sys
import tempfile
import threading
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import TypeVar

from nmbake.errors import InputError, OutputError

T = TypeVar("T")


def check_output_path(path: Path, *, inputs: Iterable[Path | None] = (),
                      what: str = "the output") -> None:
    """Raise :class:`OutputError` if ``path`` is a folder, its folder does not exist, or
    writing it would replace one of ``inputs`` (``what`` names it in a message).

    An existing file that is not an input is replaced: the user named it as the output.
    """
    target = Path(path)
    if target.is_dir():
        raise OutputError(f"{target}: is a folder; give a file name for {what}")
    if not target.parent.is_dir():
        raise OutputError(f"{target}: folder {target.parent} does not exist; create it first")
    for item in inputs:
        if item is None:
            continue
        src = Path(item)
        same = src.resolve() == target.resolve()
        if not same and src.exists() and target.exists():
            same = os.path.samefile(src, target)
        if same:
            raise OutputError(
                f"{target}: is also an input; nmbake never overwrites its inputs, "
                "choose another output name"
            )


def _size(n: int) -> str:
    for unit in ("bytes", "kB", "MB", "GB"):
        if n < 1000 or unit == "GB":
            return f"{n} {unit}" if unit == "bytes" else f"{n:.1f} {unit}"
        n /= 1000  # type: ignore[assignment]
    return f"{n} bytes"  # pragma: no cover - the loop always returns


def free_space(folder: Path) -> str:
    """``"12.3 MB free in FOLDER"`` (or that it is unknown), for an error message."""
    try:
        free = shutil.disk_usage(folder).free
    except OSError:
        return f"free space in {folder} unknown"
    return f"{_size(free)} free in {folder}"


def write_failed(target: Path, why: str | OSError, *, folder: Path | None = None) -> OutputError:
    """The one-line error for an output that could not be written completely (``folder``:
    where it was being written, when not beside ``target``)."""
    if isinstance(why, OSError):
        text = os.strerror(why.errno) if why.errno else str(why)
    else:
        text = why
    text = " ".join(text.split()) or "the writer failed"
    folder = Path(target).parent if folder is None else folder
    return OutputError(f"{target}: could not be written ({text}; {free_space(folder)}); "
                       "free some space or choose another folder")


def sync_file(path: Path) -> None:
    """Flush ``path``'s data to the disk, so a full disk or a quota shows here, not later.

    Network and quota file systems may report a failed write only at close or fsync.
    """
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def interruptible(work: Callable[[], T]) -> T:
    """Run ``work`` in a worker thread while the main thread waits for it.

    A long C call in a write (zlib at level 9 in :mod:`nmbake.io.png`, OpenImageIO's TIFF and
    EXR writers: seconds on a large map) holds the main thread, and Python runs signal handlers
    only in the main thread between bytecodes, so Ctrl-C would wait for the write. zlib, ISA-L
    and OpenImageIO release the GIL while they work, so here the main thread takes the signal
    at once; the handler's exception unwinds :func:`atomic_output`, which removes the temporary
    file's folder (so the abandoned worker cannot make the file again, even if it had not
    opened it yet), while the daemon worker is abandoned.
    """
    if threading.current_thread() is not threading.main_thread():
        return work()
    box: dict[str, object] = {}

    def run() -> None:
        try:
            box["value"] = work()
        except BaseException as exc:  # noqa: BLE001 - re-raised in the caller's thread
            box["error"] = exc

    worker = threading.Thread(target=run, name="nmbake-write", daemon=True)
    worker.start()
    worker.join()  # interrupted by a signal handler that raises
    if "error" in box:
        raise box["error"]  # type: ignore[misc]
    return box["value"]  # type: ignore[return-value]


def discard_folder(folder: Path) -> None:
    """Remove a temporary folder and what is in it.

    A writer thread that :func:`interruptible` abandoned may open its file by name while the
    folder is being removed: once the folder is gone it cannot (no such directory), and a file
    it made in between fails the folder's removal, which is then tried again.
    """
    for _ in range(4):
        shutil.rmtree(folder, ignore_errors=True)
        if not os.path.lexists(folder):
            return


def _temporary(target: Path) -> Path:
    """A new empty file for ``target``, alone in a new folder beside it, both named
    ``.STEM.XXXXXXXX.tmpSUFFIX`` (the file keeps the extension writers choose a format by)."""
    try:
        folder = Path(tempfile.mkdtemp(prefix=f".{target.stem}.", suffix=f".tmp{target.suffix}",
                                       dir=target.parent))
    except OSError as exc:
        raise write_failed(target, exc) from None
    tmp = folder / folder.name
    try:
        # Made 0666 for the kernel to apply the umask, as to a plain open(): reading the umask
        # (to fix up mkstemp's 0600) means setting it, for every thread at once.
        os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
    except OSError as exc:
        discard_folder(folder)
        raise write_failed(target, exc) from None
    return tmp


@contextlib.contextmanager
def atomic_output(path: Path, *, inputs: Iterable[Path | None] = ()) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it onto ``path`` when the block succeeds.

    The temporary file (see :func:`_temporary`) is flushed to the disk before the rename. On
    any exception its folder is removed and ``path`` is untouched; an :class:`OSError` (no
    space, file too large, quota, permissions) becomes one :class:`OutputError` naming
    ``path`` and the free space.
    """
    target = Path(path)
    check_output_path(target, inputs=inputs)
    tmp = _temporary(target)
    try:
        yield tmp
        sync_file(tmp)
        os.replace(tmp, target)
        with contextlib.suppress(OSError):  # empty now; the output is in place whatever
            tmp.parent.rmdir()
    except OSError as exc:
        discard_folder(tmp.parent)
        raise write_failed(target, exc) from exc
    except BaseException:
        discard_folder(tmp.parent)
        raise


# --------------------------------------------------------------------------------------------
# Standard input and output: ``-`` (or ``FORMAT:-`` to name the format of an output)
# --------------------------------------------------------------------------------------------

def is_stdio(path: object) -> bool:
    """True for ``-`` and ``FORMAT:-`` (``png:-``, ``glb:-``): standard input or output."""
    text = str(path)
    return text == "-" or re.fullmatch(r"[A-Za-z0-9]{2,5}:-", text) is not None


def stdio_extension(path: object, default: str) -> str:
    """The extension standard output is written as: ``FORMAT`` of ``FORMAT:-``, else
    ``default``."""
    text = str(path)
    return f".{text[:-2].lower()}" if text.endswith(":-") and len(text) > 2 else default


def sniff_format(head: bytes) -> str | None:
    """The extension of a file from its first bytes (None: not a format nmbake can tell)."""
    magic = {b"\x89PNG\r\n\x1a\n": ".png", b"\x76\x2f\x31\x01": ".exr", b"II*\x00": ".tif",
             b"MM\x00*": ".tif", b"\xff\xd8\xff": ".jpg", b"glTF": ".glb", b"ply": ".ply"}
    for prefix, ext in magic.items():
        if head.startswith(prefix):
            return ext
    text = head.lstrip()
    if text.startswith(b"{"):
        return ".gltf"
    if re.search(rb"^(v|vt|vn|f|o|g|mtllib|usemtl)[ \t]", head, re.MULTILINE):
        return ".obj"
    return None


@contextlib.contextmanager
def stdin_file(formats: Iterable[str], what: str) -> Iterator[Path]:
    """Standard input spooled into a temporary file named by its format (one of ``formats``,
    told from its bytes), removed after the block; readers then read it as any file.
    ``what`` names the kind for a message (``"an image"``)."""
    if sys.stdin is None:  # started with it closed (<&-)
        raise InputError(f"-: standard input is closed; pipe {what} into it")
    if sys.stdin.isatty():  # nobody types a binary file: the command would wait for nothing
        raise InputError(f"-: standard input is a terminal; pipe {what} into it "
                         "(... | nmbake ... -) or give a file")
    folder = Path(tempfile.mkdtemp(prefix="nmbake-stdin-"))
    try:
        spool = folder / "stdin"
        with open(spool, "wb") as fh:
            shutil.copyfileobj(sys.stdin.buffer, fh)
        with open(spool, "rb") as fh:
            head = fh.read(4096)
        if not head:
            raise InputError(f"-: standard input is empty; pipe {what} into it")
        ext = sniff_format(head)
        allowed = tuple(formats)
        if ext not in allowed:
            raise InputError(f"-: standard input is not {what} nmbake can tell from its bytes "
                             f"({', '.join(allowed)}); give a file instead")
        path = spool.rename(folder / f"stdin{ext}")
        yield path
    finally:
        discard_folder(folder)


@contextlib.contextmanager
def stdout_output(ext: str) -> Iterator[Path]:
    """Yield a temporary ``.ext`` path; when the block succeeds, copy the file to standard
    output (the whole file or nothing: a failed writer leaves standard output untouched)."""
    if sys.stdout is None:  # started with it closed (>&-)
        raise OutputError("-: standard output is closed; write the output to a file")
    folder = Path(tempfile.mkdtemp(prefix="nmbake-stdout-"))
    try:
        tmp = folder / f"out{ext}"
        yield tmp
        sys.stdout.flush()
        try:
            with open(tmp, "rb") as fh:
                shutil.copyfileobj(fh, sys.stdout.buffer)
            sys.stdout.buffer.flush()
        except OSError as exc:
            raise OutputError(f"-: standard output could not be written "
                              f"({os.strerror(exc.errno) if exc.errno else exc})") from None
    except OSError as exc:
        raise write_failed(Path("-"), exc, folder=folder.parent) from exc
    finally:
        discard_folder(folder)
