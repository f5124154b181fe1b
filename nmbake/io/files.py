"""Atomic outputs and the rule that an input is never overwritten."""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path

from nmbake.errors import OutputError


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


@contextlib.contextmanager
def atomic_output(path: Path, *, inputs: Iterable[Path | None] = ()) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it onto ``path`` when the block succeeds.

    The temporary file keeps ``path``'s extension so writers that choose a format by extension
    still see it. On any exception the temporary file is removed and ``path`` is untouched.
    """
    target = Path(path)
    check_output_path(target, inputs=inputs)
    fd, tmp_name = tempfile.mkstemp(
        prefix=f".{target.stem}.", suffix=f".tmp{target.suffix}", dir=target.parent
    )
    os.close(fd)
    tmp = Path(tmp_name)
    # mkstemp makes the file 0600; give the output the permissions a plain open() would.
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)
    try:
        yield tmp
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        raise
