"""How a child process ended, in words: shared by the runners of worker processes (unwrap's
xatlas process, batch's job workers)."""

from __future__ import annotations

import os
import signal
import sys


def signal_name(signum: int) -> str:
    """The name of signal ``signum``, or ``signal N`` for a number that names none.

    >>> signal_name(6), signal_name(99)
    ('SIGABRT', 'signal 99')
    """
    try:
        return signal.Signals(signum).name
    except ValueError:
        return f"signal {signum}"


def exit_description(returncode: int | None) -> str:
    """How a process with this return code ended (``subprocess``'s convention: -N = signal N).

    >>> exit_description(-11), exit_description(3), exit_description(None)
    ('killed by SIGSEGV', 'exited with code 3', 'still running')
    """
    if returncode is None:
        return "still running"
    if returncode < 0:
        return f"killed by {signal_name(-returncode)}"
    return f"exited with code {returncode}"


def import_numpy_without_blas_threads() -> None:
    """Import numpy with OpenBLAS on one thread, unless numpy is loaded or the user chose.

    OpenBLAS starts a worker per core when numpy loads, and the idle worker spins for about
    50 ms of a core: on 2 cores that was 30-40 ms of a 2048² ``height2normal``'s wall time
    (measured), and no command does BLAS work worth a second thread (small 3x3 transforms).
    Called as a command's module loads (``--version`` loads no numpy). The variable is read
    once, as the library loads, so it is restored at once: the processes a command starts
    (batch workers, which call this themselves) see the environment as given.
    """
    if "numpy" in sys.modules or {"OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS"} & set(os.environ):
        return  # loaded, or the user chose (OpenBLAS reads OMP_NUM_THREADS too)
    os.environ["OPENBLAS_NUM_THREADS"] = "1"
    try:
        import numpy  # noqa: F401
    finally:
        del os.environ["OPENBLAS_NUM_THREADS"]
