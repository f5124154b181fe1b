"""What a batch needs from the parser of a job's words, passed in by its caller.

The batch does not know the command line: :func:`nmbake.batch.plan` and
:func:`nmbake.batch.run_batch` take a :class:`Chain` (the CLI passes
:class:`nmbake.cli.batch.ClickChain`). A worker process rebuilds the same chain from
:func:`chain_ref`, so a chain's class must be importable and take no arguments.
"""

from __future__ import annotations

import importlib
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, Protocol, cast

from nmbake.errors import NmbakeError

if TYPE_CHECKING:  # pragma: no cover - typing only
    from nmbake.pipeline import Asset


class Chain(Protocol):
    """Reads and runs the words of a chain (``height2normal h.png -o n.png validate``)."""

    def paths(self, words: Sequence[str], cwd: str) -> tuple[list[str], list[str]]:
        """(outside inputs, outputs) of the chain, absolute; :class:`OptionError` if bad."""
        ...

    def run(self, words: Sequence[str], *, threads: int | None) -> Asset:
        """Run the chain in the current folder, ``threads`` for commands that take a count
        and were given none; raises :class:`NmbakeError` (its ``exit_code``) when it fails."""
        ...

    def warm(self) -> None:
        """Import what the steps import lazily: a worker does it once, before its jobs."""
        ...


class ChainExit(NmbakeError):
    """A chain whose parser exited with a code of its own (a usage error it found), not a
    step's failure (that is :class:`nmbake.pipeline.ChainError`)."""

    def __init__(self, message: str, exit_code: int) -> None:
        super().__init__(message)
        self.exit_code = exit_code


def chain_ref(chain: Chain) -> str:
    """``module:Class`` of ``chain``, for a worker process to rebuild it."""
    cls = type(chain)
    return f"{cls.__module__}:{cls.__qualname__}"


def load_chain(ref: str) -> Chain:
    """The chain :func:`chain_ref` named."""
    module, _, name = ref.partition(":")
    obj: Any = importlib.import_module(module)
    for part in name.split("."):
        obj = getattr(obj, part)
    return cast(Chain, obj())
