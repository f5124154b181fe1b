"""Exceptions raised by nmbake's core and I/O.

Every message names the file (where there is one), the problem and the fix, in one line, so the
CLI can print it as it is. None of these subclass click's exceptions: the CLI translates them
once, at its boundary.
"""

from __future__ import annotations


class NmbakeError(Exception):
    """Base class; ``exit_code`` is what the CLI exits with."""

    exit_code = 3


class InputError(NmbakeError):
    """An input file or array is missing, unreadable or invalid."""


class OutputError(NmbakeError):
    """An output cannot be written (unknown format, would overwrite an input, ...)."""


class StepError(NmbakeError):
    """A step could not produce its result from valid input."""


class OptionError(NmbakeError):
    """Options that are valid one by one but not together (exit code 2, as a usage error)."""

    exit_code = 2
