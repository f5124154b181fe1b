"""atomic_output and interruptible: the output's permissions, and nothing left by a writer
thread that a signal abandoned."""

from __future__ import annotations

import os
import signal
import stat
import threading
from pathlib import Path

import pytest

from nmbake.io import files
from nmbake.io.files import atomic_output, interruptible


class Stop(BaseException):
    """What the test's signal handler raises in the main thread (as the CLI's Stopped)."""


def test_output_mode_is_a_plain_opens_and_the_umask_is_never_set(tmp_path, monkeypatch):
    set_umask = os.umask
    old = set_umask(0o027)
    try:
        # Setting the umask to read it changes it for every thread of the process at once.
        monkeypatch.setattr(files.os, "umask", lambda mask: pytest.fail("umask was set"))
        with atomic_output(tmp_path / "n.png") as tmp:
            tmp.write_bytes(b"x")
    finally:
        set_umask(old)
    assert stat.S_IMODE((tmp_path / "n.png").stat().st_mode) == 0o640  # 0666 less 027
    assert [p.name for p in tmp_path.iterdir()] == ["n.png"]


@pytest.mark.skipif(threading.current_thread() is not threading.main_thread(),
                    reason="interruptible hands the work to a thread from the main thread only")
def test_a_writer_abandoned_before_its_open_leaves_no_temporary(tmp_path):
    """The signal lands after the write started but before the writer opened its file: the
    writer opens it only after atomic_output has removed the temporary."""
    removed = threading.Event()
    finished = threading.Event()
    late: dict[str, BaseException | None] = {"error": None}

    def writer(tmp: Path) -> None:
        try:
            signal.pthread_kill(threading.main_thread().ident or 0, signal.SIGUSR1)
            removed.wait(10)
            try:
                with open(tmp, "wb") as fh:  # the writer's own open, by name
                    fh.write(b"late")
            except OSError as exc:
                late["error"] = exc
        finally:
            finished.set()

    def handler(signum: int, frame: object) -> None:
        raise Stop

    old = signal.signal(signal.SIGUSR1, handler)
    try:
        with pytest.raises(Stop), atomic_output(tmp_path / "n.png") as tmp:
            interruptible(lambda: writer(tmp))
    finally:
        signal.signal(signal.SIGUSR1, old)
        removed.set()
    assert finished.wait(10)
    assert isinstance(late["error"], FileNotFoundError)  # its folder is gone: no new file
    assert list(tmp_path.iterdir()) == []
