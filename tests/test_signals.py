"""Ctrl-C and SIGTERM: exit 130 / 143 at once, even inside a long PNG write, nothing left.

The PNG writer (nmbake.io.png: adaptive filters and zlib at level 9) takes seconds on a
4096 x 4096 16-bit noise map; Python runs signal handlers only in the main thread, so the write
runs in a worker thread
(:func:`nmbake.io.files.interruptible`) and the main thread stops as soon as the signal comes.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from nmbake.io.images import write_image


@pytest.fixture(scope="module")
def big_height(tmp_path_factory: pytest.TempPathFactory) -> Path:
    rng = np.random.default_rng(3)
    folder = tmp_path_factory.mktemp("big")
    return write_image(folder / "big_h.png", rng.integers(0, 65536, (4096, 4096, 1), np.uint16))


def _stop_while_writing(folder: Path, height: Path, signum: int) -> tuple[int, float, str]:
    out = folder / "n.png"
    with subprocess.Popen(
        [sys.executable, "-m", "nmbake", "height2normal", str(height), "-o", str(out),
         "--compression", "9"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    ) as proc:
        assert proc.stderr is not None
        try:
            deadline = time.monotonic() + 120
            while not list(folder.glob(".n.*.tmp.png")):  # the writer has started
                assert proc.poll() is None, proc.stderr.read()
                assert time.monotonic() < deadline
                time.sleep(0.01)
            time.sleep(0.2)  # well inside the compression (seconds at level 9)
            assert proc.poll() is None
            sent = time.monotonic()
            proc.send_signal(signum)
            code = proc.wait(timeout=60)
            elapsed = time.monotonic() - sent
            stderr = proc.stderr.read()
        finally:
            if proc.poll() is None:
                proc.kill()
    return code, elapsed, stderr


@pytest.mark.parametrize("signum, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_signal_during_a_long_png_write(tmp_path, big_height, signum, code):
    got, elapsed, stderr = _stop_while_writing(tmp_path, big_height, signum)
    assert got == code, stderr
    # the write alone takes several seconds; an exit after it would be well over this
    assert elapsed < 2.0, elapsed
    assert "Traceback" not in stderr and "Aborted" not in stderr
    assert len(stderr.strip().splitlines()) == 1 and signal.Signals(signum).name in stderr
    assert list(tmp_path.iterdir()) == []  # no output, no temporary file


def test_ignored_sigint_stays_ignored(tmp_path):
    # A job started with SIGINT ignored (nohup, `cmd &` in a script) must not start taking it.
    from nmbake.cli import _stop, install_signal_handlers

    old = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        install_signal_handlers()
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
        assert signal.getsignal(signal.SIGTERM) is _stop
    finally:
        for s, h in old.items():
            signal.signal(s, h)
