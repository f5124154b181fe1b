"""What a chain of commands carries from step to step.

A chain is a list of :data:`Step` callables; each takes the :class:`Asset` the previous step
returned and returns a new one (assets are immutable, so any step can be tested alone, without
click). A step given no explicit input takes what the asset already holds.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from nmbake.errors import InputError, NmbakeError, OptionError, OutputError, StepError

if TYPE_CHECKING:  # pragma: no cover - typing only
    from nmbake.mesh import Mesh


@dataclasses.dataclass(frozen=True)
class NormalMap:
    """A tangent-space normal map as it was (or will be) stored.

    Attributes
    ----------
    pixels : (H, W, C) uint8, uint16 or float32
        Encoded texels, C = 3 or 4 (alpha last).
    bits : int
        8, 16 or 32 (float).
    convention : str
        ``"opengl"`` or ``"directx"``: the green-channel convention the map was written in.
    signed : bool
        True for float maps that hold raw -1..1 vectors instead of the 0..1 encoding.
    path : Path or None
        Where it was read from or written to.
    space : str
        ``"tangent"`` or ``"object"``: the space the normals are in (a bake with
        ``--space object`` makes object-space maps; checks and previews follow it).
    """

    pixels: npt.NDArray[Any]
    bits: int
    convention: str = "opengl"
    signed: bool = False
    path: Path | None = None
    space: str = "tangent"


@dataclasses.dataclass(frozen=True)
class Asset:
    """The explicit state passed along a chain.

    Attributes
    ----------
    mesh : Mesh or None
        The current mesh (with UVs and tangents once those steps ran).
    mesh_path : Path or None
        The file the mesh came from or was last written to.
    normal_map : NormalMap or None
        The most recent normal map produced or read.
    reports : tuple of dict
        One report per step that ran, in order; each has at least ``"step"``.
    written : tuple of Path
        The files the steps that ran wrote (as :attr:`ChainStep.writes` names them).
    """

    mesh: Mesh | None = None
    mesh_path: Path | None = None
    normal_map: NormalMap | None = None
    reports: tuple[dict[str, Any], ...] = ()
    written: tuple[Path, ...] = ()

    def replace(self, **changes: Any) -> Asset:
        """A copy with ``changes`` applied."""
        return dataclasses.replace(self, **changes)

    def with_report(self, report: dict[str, Any], **changes: Any) -> Asset:
        """A copy with ``report`` appended to :attr:`reports` and ``changes`` applied."""
        return dataclasses.replace(self, reports=(*self.reports, report), **changes)

    @property
    def failed_validation(self) -> bool:
        """True when any step reported ``"passed": False`` (exit code 1)."""
        return any(r.get("passed") is False for r in self.reports)


Step = Callable[[Asset], Asset]
"""A command's work: takes the chain's state, returns the next state."""

KINDS = {"mesh": "mesh", "map": "normal map"}
"""What a step can need from the chain or give to it, and how a message names it."""


@dataclasses.dataclass(frozen=True)
class ChainStep:
    """A :data:`Step` that says what it needs, what it makes and which files it touches.

    :func:`run_chain` checks a chain of these as a whole before the first step runs, so a
    chain that cannot finish writes nothing. ``needs`` and ``makes`` hold :data:`KINDS`;
    ``hints`` says per needed kind how to give it on the command line; ``stdin`` and ``stdout``
    say that it reads standard input or writes standard output (``-``).
    """

    run: Step
    name: str
    needs: frozenset[str] = frozenset()
    makes: frozenset[str] = frozenset()
    reads: tuple[Path, ...] = ()
    writes: tuple[Path, ...] = ()
    hints: tuple[tuple[str, str], ...] = ()
    stdin: bool = False
    stdout: bool = False

    def __call__(self, asset: Asset) -> Asset:
        return self.run(asset)


class ChainError(NmbakeError):
    """A chain stopped at one step: which, why (``cause``), and what ran before it.

    ``asset`` holds the reports of the steps that ran and the files they wrote. The exit
    code and the message are the cause's.
    """

    def __init__(self, cause: NmbakeError, *, step: str, index: int, asset: Asset) -> None:
        super().__init__(str(cause))
        self.cause, self.step, self.index, self.asset = cause, step, index, asset
        self.exit_code = cause.exit_code

    def to_dict(self) -> dict[str, Any]:
        """The ``error`` object of a JSON report."""
        return {"step": self.step, "index": self.index, "message": str(self),
                "exit_code": self.exit_code}


def missing_input(name: str, kind: str, hint: str | None) -> str:
    """The message for step ``name`` that has no ``kind`` (:data:`KINDS`) to work on; ``hint``
    says how to give one on the command line.

    >>> missing_input("validate", "map", None)
    'validate: no normal map to work on; put a command that makes one before it'
    """
    give = f"give one ({hint}) or " if hint else ""
    return (f"{name}: no {KINDS.get(kind, kind)} to work on; {give}put a command that makes "
            "one before it")


def step_name(step: Step) -> str:
    """A step's command name (``"step"`` for a plain callable without one)."""
    return str(getattr(step, "name", None) or getattr(step, "__name__", "step"))


def _refusal(step: Step, index: int, error: NmbakeError) -> ChainError:
    return ChainError(error, step=step_name(step), index=index, asset=Asset())


def check_chain(steps: list[Step], asset: Asset | None = None) -> None:
    """Raise :class:`ChainError` if some step of ``steps`` cannot run; run nothing.

    A step needs a kind that no step before it makes (and ``asset`` does not hold), reads a
    file that neither exists nor is written by a step before it, names a folder where a file
    belongs, writes into a folder that does not exist, or writes a file that it or a step
    before it reads (:func:`~nmbake.io.files.check_output_path`: inputs are never replaced).
    """
    from nmbake.io.files import check_output_path

    start = asset or Asset()
    have = {k for k, v in (("mesh", start.mesh), ("map", start.normal_map)) if v is not None}
    for flag, stream in (("stdin", "standard input"), ("stdout", "standard output")):
        users = [i for i, st in enumerate(steps) if getattr(st, flag, False)]
        if len(users) > 1:
            raise _refusal(steps[users[1]], users[1], OptionError(
                f"{step_name(steps[users[1]])}: only one step can use {stream} (-); "
                "give the others files"))
    made: set[str] = set()  # the files earlier steps write
    read: list[Path] = []  # the files this step and those before it read
    for i, step in enumerate(steps):
        name = step_name(step)
        for path in getattr(step, "reads", ()):
            read.append(Path(path))
            if Path(path).is_dir():
                raise _refusal(step, i, InputError(
                    f"{path}: is a folder, not a file; give the file {name} should read"))
            if not Path(path).exists() and os.path.abspath(path) not in made:
                raise _refusal(step, i, InputError(f"{path}: no such file; check the path"))
        for path in getattr(step, "writes", ()):
            try:
                check_output_path(Path(path), inputs=read, what=f"{name}'s output")
            except OutputError as exc:
                raise _refusal(step, i, exc) from None
        made |= {os.path.abspath(p) for p in getattr(step, "writes", ())}
        hints = dict(getattr(step, "hints", ()))
        for kind in sorted(getattr(step, "needs", ())):
            if kind not in have:
                raise _refusal(step, i, InputError(
                    missing_input(name, kind, hints.get(kind)) + " (nothing was run)"))
        have |= set(getattr(step, "makes", ()))


def run_chain(steps: list[Step], asset: Asset | None = None) -> Asset:
    """Check ``steps`` (:func:`check_chain`), then run them in order, each on the asset the one
    before returned; a step's error comes back as a :class:`ChainError` saying which step.

    >>> def tag(a):
    ...     return a.with_report({"step": "tag"})
    >>> [r["step"] for r in run_chain([tag, tag]).reports]
    ['tag', 'tag']
    """
    check_chain(steps, asset)
    asset = Asset() if asset is None else asset
    for i, step in enumerate(steps):
        try:
            after = step(asset)
        except ChainError:
            raise
        except NmbakeError as exc:
            raise ChainError(exc, step=step_name(step), index=i, asset=asset) from exc
        except MemoryError:
            raise ChainError(StepError("out of memory; try a smaller input"),
                             step=step_name(step), index=i, asset=asset) from None
        made = tuple(Path(p) for p in getattr(step, "writes", ()) if Path(p).is_file())
        asset = after.replace(written=(*after.written, *made)) if made else after
    return asset


def jsonable(value: Any) -> Any:
    """Turn report values (paths, numpy scalars and small arrays) into JSON types."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [jsonable(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    return value
