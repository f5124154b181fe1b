"""Reading and writing meshes: one reader or writer per format, behind one table each.

What the file says is kept: per-corner normals and uvs are never merged or reordered. Each
format lives in its own module (:mod:`nmbake.io.obj`, :mod:`nmbake.io.ply`,
:mod:`nmbake.io.gltf`); this module maps extensions to them, checks paths and translates the
readers' low-level errors into one :class:`~nmbake.errors.InputError` line. Polygons are
triangulated by :func:`nmbake.mesh.fan_triangulate`.
"""

from __future__ import annotations

import json
import struct
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from nmbake.errors import InputError, OutputError
from nmbake.io.files import atomic_output, is_stdio, stdio_extension, stdout_output
from nmbake.mesh import Mesh


def _read_obj(p: Path) -> Mesh:
    from nmbake.io.obj import read_obj

    return read_obj(p)


def _read_ply(p: Path) -> Mesh:
    from nmbake.io.ply import read_ply

    return read_ply(p)


def _read_gltf(p: Path) -> Mesh:
    from nmbake.io.gltf import read_gltf

    return read_gltf(p)


def _write_obj(p: Path, mesh: Mesh) -> None:
    from nmbake.io.obj import write_obj

    write_obj(p, mesh)


def _write_ply(p: Path, mesh: Mesh) -> None:
    from nmbake.io.ply import write_ply

    write_ply(p, mesh)


def _write_gltf(p: Path, mesh: Mesh) -> None:
    from nmbake.io.gltf import write_gltf

    write_gltf(p, mesh)


def _write_glb(p: Path, mesh: Mesh) -> None:
    from nmbake.io.gltf import write_glb

    write_glb(p, mesh)


def _write_npz(p: Path, mesh: Mesh) -> None:
    arrays = {"positions": mesh.positions, "triangles": mesh.triangles}
    for key in ("normals", "uvs", "tangents", "source_vertex"):
        val = getattr(mesh, key)
        if val is not None:
            arrays[key] = val
    with open(p, "wb") as fh:
        np.savez(fh, **arrays)


READERS: dict[str, Callable[[Path], Mesh]] = {
    ".obj": _read_obj, ".ply": _read_ply, ".gltf": _read_gltf, ".glb": _read_gltf,
}
"""Extension -> reader; each reader module is imported only when its format is read."""

WRITERS: dict[str, Callable[[Path, Mesh], None]] = {
    ".glb": _write_glb, ".gltf": _write_gltf, ".obj": _write_obj, ".ply": _write_ply,
    ".npz": _write_npz,
}
"""Extension -> writer (into the temporary file that :func:`atomic_output` renames)."""

READ_FORMATS = tuple(READERS)
WRITE_FORMATS = tuple(WRITERS)
TANGENT_FORMATS = (".glb", ".gltf", ".npz")
"""Formats that can hold tangents (OBJ and PLY cannot)."""


def read_mesh(path: str | Path) -> Mesh:
    """Read a mesh file (OBJ, PLY, glTF, GLB).

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    Mesh
        Smooth normals are computed where the file has none (``normals_generated``).

    Raises
    ------
    InputError
        Missing, unreadable or corrupt file, no faces, non-finite values, wrong lengths.
    """
    p = Path(path)
    if not p.exists():
        raise InputError(f"{p}: no such file; check the path")
    if p.is_dir():
        raise InputError(f"{p}: is a folder; give a mesh file (.obj, .ply, .gltf, .glb)")
    ext = p.suffix.lower()
    reader = READERS.get(ext)
    if reader is None:
        raise InputError(f"{p}: unknown mesh format {ext or '(none)'}; nmbake reads "
                         f"{', '.join(READ_FORMATS)}")
    t0 = time.perf_counter()
    try:
        mesh = reader(p)
    except InputError:
        raise
    except (OSError, ValueError, KeyError, IndexError, TypeError, struct.error,
            UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"{p}: cannot read the {ext[1:].upper()} file ({type(exc).__name__}: "
                         f"{str(exc).splitlines()[0] if str(exc) else 'corrupt'}); "
                         "the file is corrupt or not a mesh, re-export it") from exc
    return mesh.replace(read_seconds=time.perf_counter() - t0)


def read_report(mesh: Mesh) -> dict[str, Any]:
    """What reading ``mesh`` cost, for a command's report: seconds, bytes and MB/s (the bytes
    its reader read: a .gltf's buffer files count with it)."""
    sec = mesh.read_seconds
    return {"seconds": round(sec, 4), "bytes": mesh.read_bytes,
            "mb_per_second": round(mesh.read_bytes / sec / 1e6, 1) if sec > 0 else None,
            "triangles": mesh.n_triangles}


def mesh_format(path: str | Path) -> str:
    """The extension ``path`` is written as: its own; for standard output (``-``) GLB, or
    ``FORMAT`` of ``FORMAT:-`` (``obj:-``)."""
    return stdio_extension(path, ".glb") if is_stdio(path) else Path(path).suffix.lower()


def check_mesh_output(path: str | Path) -> str:
    """:func:`mesh_format` of ``path``, or :class:`OutputError` when no writer writes it
    (checked before any work, so a bad ``-o`` costs nothing)."""
    p, ext = Path(path), mesh_format(path)
    if ext in WRITERS:
        return ext
    if is_stdio(path):
        raise OutputError(f"{p}: unknown mesh format; write one of "
                          f"{', '.join(f[1:] + ':-' for f in WRITE_FORMATS)}")
    raise OutputError(f"{p}: unknown mesh format {ext or '(none)'}; write one of "
                      f"{', '.join(WRITE_FORMATS)}")


def write_mesh(path: str | Path, mesh: Mesh, *, inputs: list[Path | None] | tuple[Any, ...] = ()
               ) -> Path:
    """Write ``mesh`` atomically, or whole to standard output (``-``, ``FORMAT:-``); the
    format follows the extension (:func:`mesh_format`).

    ``.glb``/``.gltf``: ``POSITION``, ``NORMAL`` (unit), ``TANGENT`` (VEC4, unit xyz,
    ``w = +-1``), ``TEXCOORD_0`` (``v' = 1 - v``); a mesh read from glTF keeps its nodes,
    materials, textures and other attributes. ``.npz``: the per-vertex arrays (``positions``,
    ``normals``, ``uvs``, ``tangents``, ``triangles``, ``source_vertex``). ``.obj``/``.ply``:
    positions, normals and uvs (no tangents).

    Raises
    ------
    OutputError
        Unknown extension, or the path is one of ``inputs``.
    """
    p = Path(path)
    ext = check_mesh_output(path)
    target = stdout_output(ext) if is_stdio(path) else atomic_output(p, inputs=inputs)
    with target as tmp:
        WRITERS[ext](tmp, mesh)
    return p
