"""nmbake from Python: the functions ``import nmbake`` offers at the package top.

Thin wrappers over the core modules (arrays in, arrays out) and the file adapters of
:mod:`nmbake.io`, with one shape of call for all of them: options as keywords (the fields of
the command's options class, e.g. ``strength=`` of :class:`~nmbake.heightmap.NormalOptions`),
and a ``(result, report)`` pair back, where ``report`` is the dict the CLI prints with
``--json``. Errors are :mod:`nmbake.errors` exceptions whose message names the problem and the
fix. Conventions (encoding, axes, green channel, ``v`` up) are those of docs/conventions.md.
See docs/api.md for a worked script.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

if TYPE_CHECKING:
    from nmbake.io.images import ImageInfo
    from nmbake.mesh import Mesh
    from nmbake.validate import Report

__all__ = ["read_mesh", "write_mesh", "read_image", "write_image", "height_to_normal",
           "compute_tangents", "unwrap", "bake", "validate_map"]


def _options(cls: type, options: Any, fields: dict[str, Any]) -> Any:
    """``options`` (or the defaults) with ``fields`` replaced; an unknown name is an
    OptionError listing the valid ones."""
    from nmbake.errors import OptionError

    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(fields) - names)
    if unknown:
        raise OptionError(f"unknown option(s) {', '.join(unknown)} for {cls.__name__}; "
                          f"valid: {', '.join(sorted(names))}")
    return dataclasses.replace(options if options is not None else cls(), **fields)


def read_mesh(path: str | Path) -> Mesh:
    """Read a mesh file (``.obj``, ``.ply``, ``.gltf``, ``.glb``).

    Returns
    -------
    Mesh
        ``positions`` (V, 3) float32, ``triangles`` (F, 3) int64 (quads and n-gons
        triangulated), ``normals`` (V, 3) (smooth ones computed when the file has none),
        ``uvs`` (V, 2) float32 with ``v`` up or None, ``tangents`` (V, 4) or None.

    Examples
    --------
    >>> import tempfile, nmbake
    >>> quad = nmbake.make_mesh([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]],
    ...                         [[0, 1, 2], [0, 2, 3]], uvs=[[0, 0], [1, 0], [1, 1], [0, 1]])
    >>> with tempfile.TemporaryDirectory() as d:
    ...     mesh = nmbake.read_mesh(nmbake.write_mesh(Path(d) / "quad.obj", quad))
    >>> mesh.positions.shape, mesh.triangles.shape, mesh.uvs.shape, mesh.normals[0].tolist()
    ((4, 3), (2, 3), (4, 2), [0.0, 0.0, 1.0])
    """
    from nmbake.io.meshes import read_mesh as read

    return read(path)


def write_mesh(path: str | Path, mesh: Mesh) -> Path:
    """Write ``mesh`` atomically; the extension picks the format (``.glb``/``.gltf`` keep
    tangents as ``TANGENT``; ``.obj``/``.ply`` keep positions, normals and UVs).

    Examples
    --------
    >>> import tempfile, nmbake
    >>> tri = nmbake.make_mesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])
    >>> with tempfile.TemporaryDirectory() as d:
    ...     nmbake.write_mesh(Path(d) / "tri.ply", tri).stat().st_size > 0
    True
    """
    from nmbake.io.meshes import write_mesh as write

    return write(path, mesh)


def read_image(path: str | Path) -> tuple[npt.NDArray[Any], ImageInfo]:
    """Read an image: ``pixels`` (H, W, C) uint8, uint16 or float32 (row 0 the top), and its
    ``info`` (``bits``, ``is_float``, ``channels``, ``format``).

    Examples
    --------
    >>> import tempfile, nmbake
    >>> grey = np.arange(12, dtype=np.uint16).reshape(3, 4, 1) * 5000
    >>> with tempfile.TemporaryDirectory() as d:
    ...     px, info = nmbake.read_image(nmbake.write_image(Path(d) / "h.png", grey))
    >>> px.shape, info.bits, bool((px == grey).all())
    ((3, 4, 1), 16, True)
    """
    from nmbake.io.images import read_image as read

    return read(path)


def write_image(path: str | Path, pixels: npt.NDArray[Any], *,
                compression: int | None = None) -> Path:
    """Write ``pixels`` (H, W, C) atomically: uint8 is 8 bit, uint16 16 bit, float32 float
    (``.exr``, ``.tif``); ``compression`` is the PNG zlib level (0-9). Never tagged sRGB.

    Examples
    --------
    >>> import tempfile, nmbake
    >>> flat = np.full((2, 2, 3), (128, 128, 255), np.uint8)
    >>> with tempfile.TemporaryDirectory() as d:
    ...     nmbake.read_image(nmbake.write_image(Path(d) / "n.tga", flat))[0][0, 0].tolist()
    [128, 128, 255]
    """
    from nmbake.io.images import write_image as write

    return write(path, pixels, compression=compression)


def height_to_normal(height: npt.NDArray[Any], *, options: Any = None,
                     **fields: Any) -> tuple[npt.NDArray[Any], dict[str, Any]]:
    """A height map (H, W) (uint8, uint16 or float; or (H, W, 1)) to an encoded tangent-space
    normal map (H, W, 3): uint8, uint16, or float32 with ``bits=32``.

    ``fields`` are :class:`~nmbake.heightmap.NormalOptions` names: ``strength``, ``filter``,
    ``edges``, ``convention``, ``bits``, ``min_z``, ``scales``, ... (or pass ``options``).

    Examples
    --------
    A ramp rising 0.1 per column has the normal (-0.1, 0, 1) / |.|, in 8 bit:

    >>> import nmbake
    >>> ramp = np.tile(np.arange(8.0) * 0.1, (8, 1))
    >>> px, report = nmbake.height_to_normal(ramp, strength=1.0, bits=8)
    >>> px.shape, px[4, 4].tolist(), report["convention"]
    ((8, 8, 3), [115, 128, 254], 'opengl')
    """
    from nmbake.heightmap import NormalOptions
    from nmbake.heightmap import height_to_normal as h2n

    h = np.asarray(height)
    if h.ndim == 3 and h.shape[2] == 1:
        h = h[..., 0]
    return h2n(h, options=_options(NormalOptions, options, fields))


def compute_tangents(mesh: Mesh, *, method: str = "mikktspace") -> tuple[Mesh, dict[str, Any]]:
    """The mesh with MikkTSpace (or ``lengyel``, ``face``) tangents: ``tangents`` (V2, 4)
    float32 ``(Tx, Ty, Tz, w)``, vertices split where corners need different frames.

    Examples
    --------
    >>> import nmbake
    >>> quad = nmbake.make_mesh([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]],
    ...                         [[0, 1, 2], [0, 2, 3]], uvs=[[0, 0], [1, 0], [1, 1], [0, 1]])
    >>> out, report = nmbake.compute_tangents(quad)
    >>> out.tangents.shape, out.tangents[0].tolist(), report["fallback_frames"]
    ((4, 4), [1.0, 0.0, 0.0, 1.0], 0)
    """
    from nmbake.errors import InputError
    from nmbake.tangents import mesh_with_tangents

    if mesh.uvs is None:
        raise InputError("the mesh has no UVs: tangents follow the UVs; give it some with "
                         "nmbake.unwrap(mesh) first")
    return mesh_with_tangents(mesh, method=method)


def unwrap(mesh: Mesh, *, options: Any = None, **fields: Any) -> tuple[Mesh, dict[str, Any]]:
    """A UV atlas for the mesh (xatlas, in a separate process): ``uvs`` (V2, 2) in 0..1,
    vertices split at chart seams. A mesh with UVs is returned as it is unless
    ``force=True``. ``fields`` are :class:`~nmbake.unwrap.UnwrapOptions` names
    (``resolution``, ``padding``, ...).

    Examples
    --------
    >>> import nmbake
    >>> p = [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]]
    >>> tetra = nmbake.make_mesh(p, [[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    >>> out, report = nmbake.unwrap(tetra, resolution=64)
    >>> out.n_triangles, out.uvs.shape[1], bool((out.uvs >= 0).all() & (out.uvs <= 1).all())
    (4, 2, True)
    """
    from nmbake.unwrap import UnwrapOptions, unwrap_mesh

    return unwrap_mesh(mesh, _options(UnwrapOptions, options, fields))


def bake(low: Mesh, high: Mesh, *, size: int | None = None, bits: int | None = None,
         convention: str | None = None, cage: Mesh | None = None, options: Any = None,
         **fields: Any) -> tuple[npt.NDArray[Any], dict[str, Any]]:
    """Bake ``high``'s normals into ``low``'s UV layout: an encoded normal map (H, W, 3), uint16 by
    default (``bits`` 8, 16 or 32; None: :data:`nmbake.bake.DEFAULT_BITS`; green in
    ``convention``, None: :data:`nmbake.encoding.DEFAULT_CONVENTION`), and the bake's report
    (``texels_covered``, ``texels_missed``, ...). ``low`` needs UVs; MikkTSpace tangents are
    computed when it has none. Both meshes are placed as their scenes show them (glTF node
    transforms applied). ``size`` sets width and height; other ``fields`` are
    :class:`~nmbake.bake.BakeOptions` names (``samples``, ``space``, ``extrusion``, ``padding``,
    ...). For the covered and missed masks, call :func:`nmbake.bake.bake_normals`.

    Examples
    --------
    A plane tilted by 0.1 over a flat quad has the normal (-0.1, 0, 1) / |.| in its frames:

    >>> import nmbake
    >>> low = nmbake.make_mesh([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]],
    ...                        [[0, 1, 2], [0, 2, 3]], uvs=[[0, 0], [1, 0], [1, 1], [0, 1]])
    >>> high = nmbake.make_mesh([[-1, -1, -0.1], [2, -1, 0.2], [2, 2, 0.2], [-1, 2, -0.1]],
    ...                         [[0, 1, 2], [0, 2, 3]])
    >>> px, report = nmbake.bake(low, high, size=8, bits=8, extrusion=0.2)
    >>> px.shape, px[4, 4].tolist(), report["texels_missed"]
    ((8, 8, 3), [115, 128, 254], 0)
    """
    from nmbake.bake import DEFAULT_BITS, BakeOptions, bake_normals
    from nmbake.encoding import DEFAULT_CONVENTION, encode_normals
    from nmbake.mesh import to_world

    bits = DEFAULT_BITS if bits is None else bits
    convention = DEFAULT_CONVENTION if convention is None else convention
    if size is not None:
        fields = {"width": size, "height": size, **fields}
    opts = _options(BakeOptions, options, fields)
    if opts.space == "tangent" and low.tangents is None and low.uvs is not None:
        low, _ = compute_tangents(low)  # in each part's own space, before placing it
    result = bake_normals(to_world(low), to_world(high), options=opts,
                          cage=None if cage is None else to_world(cage))
    pixels = encode_normals(result.normals, bits=bits, convention=convention)
    return pixels, {**result.report, "bits": bits, "convention": convention}


def validate_map(pixels: npt.NDArray[Any], *, bits: int | None = None, mesh: Mesh | None = None,
                 options: Any = None, **fields: Any) -> Report:
    """Check an encoded normal map (H, W, C), C >= 3, and with ``mesh`` its fit to the mesh's
    UVs and frames (the mesh placed as its scene shows it, as ``nmbake validate`` does).
    ``bits`` defaults from the dtype (uint8 8, uint16 16, float 32; float16 is half).
    ``fields`` are :class:`~nmbake.validate.ValidateOptions` names. The
    :class:`~nmbake.validate.Report` has ``passed``, ``failed`` (names), ``checks`` and
    ``to_dict()``.

    Examples
    --------
    >>> import nmbake
    >>> flat = np.full((8, 8, 3), (128, 128, 255), np.uint8)
    >>> nmbake.validate_map(flat).passed
    True
    >>> nmbake.validate_map(flat[..., ::-1]).passed  # channels swapped: blue holds x
    False
    """
    from nmbake.mesh import to_world
    from nmbake.validate import ValidateOptions
    from nmbake.validate import validate_map as check

    px = np.asarray(pixels)
    is_float = np.issubdtype(px.dtype, np.floating)
    if bits is None:
        bits = {1: 8, 2: 16}.get(px.dtype.itemsize, 32)
    return check(px, bits=bits, is_float=is_float, mesh=None if mesh is None else to_world(mesh),
                 options=_options(ValidateOptions, options, fields))
