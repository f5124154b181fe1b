"""Atomic outputs, checked through to the disk, and the rule that an input is never overwritten.

Every output is written to a temporary file beside it, flushed to the disk, and only then
renamed over the name the user gave; any failure on the way (a full disk, a quota, a file-size
limit, a read-only folder) removes the temporary file and becomes one
:class:`~nmbake.errors.OutputError` line that names the file and the free space left.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
import threading
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import TypeVar

from nmbake.errors import OutputError

T = TypeVar("T")


def check_output_path(path: Path, *, inputs: Iterable[Path | None] = ()) -> None:
    """Raise :class:`OutputError` if writing ``path`` would replace one of ``inputs``.

    An existing file that is not an input is replaced: the user named it as the output.
    """
    target = Path(path)
    if target.is_dir():
        raise OutputError(f"{target}: is a folder; give a file name for the output")
    if not target.parent.exists():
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


def write_failed(target: Path, why: str | OSError) -> OutputError:
    """The one-line error for an output that could not be written completely."""
    if isinstance(why, OSError):
        text = os.strerror(why.errno) if why.errno else str(why)
    else:
        text = why
    text = " ".join(text.split()) or "the writer failed"
    folder = Path(target).parent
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

    A C library that writes a large file (libpng at zlib level 9: tens of seconds) holds the
    main thread, and Python runs signal handlers only in the main thread between bytecodes, so
    Ctrl-C would wait for the write. OpenImageIO releases the GIL while it writes, so here the
    main thread takes the signal at once; the handler's exception unwinds :func:`atomic_output`
    (which removes the temporary file) while the daemon worker is abandoned.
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


def _remove(tmp: Path) -> None:
    with contextlib.suppress(OSError):
        tmp.unlink()


@contextlib.contextmanager
def atomic_output(path: Path, *, inputs: Iterable[Path | None] = ()) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it onto ``path`` when the block succeeds.

    The temporary file keeps ``path``'s extension so writers that choose a format by extension
    still see it. The file is flushed to the disk before the rename. On any exception the
    temporary file is removed and ``path`` is untouched; an :class:`OSError` (no space, file
    too large, quota, permissions) becomes one :class:`OutputError` naming ``path`` and the
    free space.
    """
    target = Path(path)
    check_output_path(target, inputs=inputs)
    try:
        fd, tmp_name = tempfile.mkstemp(
            prefix=f".{target.stem}.", suffix=f".tmp{target.suffix}", dir=target.parent
        )
    except OSError as exc:
        raise write_failed(target, exc) from None
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        # mkstemp makes the file 0600; give the output the permissions a plain open() would.
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        yield tmp
        sync_file(tmp)
        os.replace(tmp, target)
    except OSError as exc:
        _remove(tmp)
        raise write_failed(target, exc) from exc
    except BaseException:
        _remove(tmp)
        raise
