"""What a chain of commands carries from step to step.

A chain is a list of :data:`Step` callables; each takes the :class:`Asset` the previous step
returned and returns a new one (assets are immutable, so any step can be tested alone, without
click). A step given no explicit input takes what the asset already holds.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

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
    """

    mesh: Mesh | None = None
    mesh_path: Path | None = None
    normal_map: NormalMap | None = None
    reports: tuple[dict[str, Any], ...] = ()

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


def run_chain(steps: list[Step], asset: Asset | None = None) -> Asset:
    """Run ``steps`` in order, each on the asset the one before returned.

    >>> def tag(a):
    ...     return a.with_report({"step": "tag"})
    >>> [r["step"] for r in run_chain([tag, tag]).reports]
    ['tag', 'tag']
    """
    asset = Asset() if asset is None else asset
    for step in steps:
        asset = step(asset)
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
