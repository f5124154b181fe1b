"""How a child process ended, in words: shared by the runners of worker processes (unwrap's
xatlas process, batch's job workers)."""

from __future__ import annotations

import signal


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
