"""nmbake: a command-line normal-map baker, and its core from Python.

At the package top (see :mod:`nmbake.api` and docs/api.md): :func:`read_mesh`,
:func:`write_mesh`, :func:`read_image`, :func:`write_image`, :func:`height_to_normal`,
:func:`compute_tangents`, :func:`unwrap`, :func:`bake`, :func:`validate_map`, and
:func:`make_mesh` / :class:`Mesh` to build meshes from arrays. They are imported on first use,
so ``import nmbake`` (and ``nmbake --version``) loads nothing else.

The core modules (``encoding``, ``derivatives``, ``heightmap``, ``mesh``, ``tangents``, ...) take
arrays and keyword options and return arrays; only ``nmbake.io`` touches files and only
``nmbake.cli`` talks to the terminal.
"""

from __future__ import annotations

import sys
import types
from typing import Any

__version__ = "0.1.0"

_API = {
    "read_mesh": "nmbake.api", "write_mesh": "nmbake.api", "read_image": "nmbake.api",
    "write_image": "nmbake.api", "height_to_normal": "nmbake.api",
    "compute_tangents": "nmbake.api", "unwrap": "nmbake.api", "bake": "nmbake.api",
    "validate_map": "nmbake.api", "make_mesh": "nmbake.mesh", "Mesh": "nmbake.mesh",
}
__all__ = ["__version__", *_API]


def __getattr__(name: str) -> Any:
    module = _API.get(name)
    if module is None:
        raise AttributeError(f"module 'nmbake' has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_API})


class _Package(types.ModuleType):
    """``nmbake.bake`` and ``nmbake.unwrap`` name both a submodule and a function of the API.
    Importing a submodule sets it as an attribute of its package; here the function keeps the
    name (the submodule stays importable: ``from nmbake.bake import bake_normals``)."""

    def __setattr__(self, name: str, value: Any) -> None:
        if name in _API and isinstance(value, types.ModuleType):
            return
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Package
