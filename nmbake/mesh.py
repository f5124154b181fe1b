"""The mesh nmbake works on: flat per-vertex arrays and a triangle index buffer.

A vertex here is what a renderer calls one: a position together with its normal and uv. Two
vertices that share a position but differ in normal or uv are separate rows and stay separate;
nothing is merged. Polygons with more than three corners are triangulated once, by one rule
(:func:`fan_triangulate`): a face with corners ``c0 .. c(k-1)`` becomes the triangles
``(c0, ci, c(i+1))`` for ``i = 1 .. k-2``, in the file's order. That triangulation is what is
written out with the tangents (and it is the one the MikkTSpace reference data used).

No file access here: :mod:`nmbake.io.meshes` reads and writes files.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import numpy.typing as npt

from nmbake.errors import InputError

_SHOW = 5
# How many offending indices an error message lists: enough to find them, short enough for
# one line.


@dataclasses.dataclass(frozen=True, eq=False)
class Mesh:
    """A triangle mesh as flat arrays.

    Attributes
    ----------
    positions : (V, 3) float32
    triangles : (F, 3) int64
        Counter-clockwise vertex indices.
    normals : (V, 3) float32 or None
    uvs : (V, 2) float32 or None
        ``v`` points up (OBJ and Blender convention); glTF's ``1 - v`` is converted at the
        glTF boundary only.
    tangents : (V, 4) float32 or None
        ``(Tx, Ty, Tz, w)``, unit ``T``, ``w = +-1``.
    source_vertex : (V,) int64 or None
        For each vertex, the row of the file's vertex table it copies (vertices split at seams
        repeat a row); lets a writer carry over attributes nmbake does not model.
    parts : tuple of (int, int)
        ``(vertices, triangles)`` per part (one per glTF primitive) in order; empty for a
        single part.
    normals_generated : bool
        True when the file had no normals and smooth ones were computed.
    part_names : tuple of str
        One name per part (OBJ ``o``/``g`` names, glTF ``mesh/primitive`` names); empty when
        the file names none. A single-part mesh may have one name.
    part_materials : tuple of str or None
        The material name of each part (OBJ ``usemtl``, glTF material name); empty when none.
    material_colors : tuple of (str, (r, g, b, a))
        Base colour per material name, where the file gives one (an OBJ ``.mtl``'s ``Kd`` and
        ``d``, a glTF material's ``baseColorFactor``); other material data stays in
        ``source``.
    instances : tuple of (int, (4, 4) float64, str)
        Where the scene places each part: ``(part, world matrix, name)``, one row per glTF
        node that shows it (a part may be shown several times, or not at all). Empty means
        every part once, as stored (OBJ, PLY). The arrays stay in each part's own space (where
        tangents are computed and written); :func:`to_world` applies the matrices.
    unplaced : str
        The file's name where its scene shows none of its parts (a glTF whose scene has no
        node that references a mesh, as a library of meshes has); empty otherwise. The parts
        stay as stored, for what works in their own space (tangents, unwrap), and
        :func:`to_world` refuses the mesh: where the parts stand is unknown.
    normals_repaired : int
        How many zero-length normals of the file were replaced by smooth normals (a normal
        must have a direction: glTF requires unit normals).
    read_seconds : float
        How long reading the file took (0 for a mesh not read from a file).
    read_bytes : int
        The bytes its reader read from disk (a .gltf with its buffer files).
    source : object
        Opaque handle of the file it came from (the glTF document), used by the writer to keep
        nodes, materials and textures.
    """

    positions: npt.NDArray[np.float32]
    triangles: npt.NDArray[np.int64]
    normals: npt.NDArray[np.float32] | None = None
    uvs: npt.NDArray[np.float32] | None = None
    tangents: npt.NDArray[np.float32] | None = None
    source_vertex: npt.NDArray[np.int64] | None = None
    parts: tuple[tuple[int, int], ...] = ()
    normals_generated: bool = False
    normals_repaired: int = 0
    part_names: tuple[str, ...] = ()
    part_materials: tuple[str | None, ...] = ()
    material_colors: tuple[tuple[str, tuple[float, float, float, float]], ...] = ()
    instances: tuple[tuple[int, npt.NDArray[np.float64], str], ...] = ()
    unplaced: str = ""
    read_seconds: float = 0.0
    read_bytes: int = 0
    source: Any = dataclasses.field(default=None, repr=False)

    @property
    def n_vertices(self) -> int:
        """Number of vertices V."""
        return int(len(self.positions))

    @property
    def n_triangles(self) -> int:
        """Number of triangles F."""
        return int(len(self.triangles))

    def replace(self, **changes: Any) -> Mesh:
        """A copy with ``changes`` applied (not re-checked)."""
        return dataclasses.replace(self, **changes)

    def take_vertices(self, index: npt.ArrayLike, triangles: npt.ArrayLike, *,
                      tangents: npt.ArrayLike | None = None) -> Mesh:
        """A mesh whose vertex ``i`` copies vertex ``index[i]`` of this one.

        Parameters
        ----------
        index : (V2,) int
        triangles : (F2, 3) int
            Indices into the new vertex table.
        tangents : (V2, 4) float, optional

        Examples
        --------
        >>> m = make_mesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])
        >>> m.take_vertices([0, 1, 2, 2], [[0, 1, 3]]).n_vertices
        4
        """
        idx = np.asarray(index, dtype=np.int64)
        src = idx if self.source_vertex is None else self.source_vertex[idx]
        # every vertex once, in order (nothing split): the arrays are shared, not copied
        same = len(idx) == self.n_vertices and bool((idx == np.arange(len(idx))).all())

        def take(a: npt.NDArray[Any] | None) -> npt.NDArray[Any] | None:
            return None if a is None else a if same else a[idx]

        return dataclasses.replace(
            self,
            positions=take(self.positions),
            triangles=np.asarray(triangles, dtype=np.int64).reshape(-1, 3),
            normals=take(self.normals),
            uvs=take(self.uvs),
            tangents=(None if tangents is None
                      else np.asarray(tangents, dtype=np.float32).reshape(-1, 4)),
            source_vertex=src,
            parts=(),
        )


def _where(mask: npt.NDArray[np.bool_]) -> str:
    idx = np.flatnonzero(mask)
    shown = ", ".join(str(i) for i in idx[:_SHOW])
    return shown + (", ..." if len(idx) > _SHOW else "")


def _as_float(name: str, what: str, value: npt.ArrayLike | None, width: int, count: int | None,
              copy: bool = True) -> npt.NDArray[np.float32] | None:
    if value is None:
        return None
    arr = np.asarray(value)
    if arr.dtype != np.float32:  # float32 is checked as it is: widening it changes nothing
        arr = np.asarray(arr, dtype=np.float64)
    if arr.size == 0 and count == 0:
        return np.zeros((0, width), dtype=np.float32)
    if arr.ndim != 2 or arr.shape[1] != width:
        raise InputError(f"{name}: {what} must have {width} components per vertex, got shape "
                         f"{arr.shape}; fix or re-export the file")
    if count is not None and len(arr) != count:
        raise InputError(f"{name}: {len(arr)} {what} for {count} vertices; each vertex needs "
                         f"one, re-export the file with matching {what}")
    # one pass over all values first: the per-row test is ~10x slower, so only for the report
    if not np.isfinite(arr).all():
        bad = ~np.isfinite(arr).all(axis=1)
        raise InputError(f"{name}: {int(bad.sum())} {what} are NaN or infinite (vertices "
                         f"{_where(bad)}); fix them in the source file")
    if arr.dtype == np.float32:
        return arr.copy() if copy else arr
    with np.errstate(over="ignore"):
        out = arr.astype(np.float32)
    if not np.isfinite(out).all():
        bad = ~np.isfinite(out).all(axis=1)
        raise InputError(f"{name}: {int(bad.sum())} {what} overflow float32 (vertices "
                         f"{_where(bad)}); rescale the mesh")
    return out


def make_mesh(
    positions: npt.ArrayLike,
    triangles: npt.ArrayLike,
    *,
    normals: npt.ArrayLike | None = None,
    uvs: npt.ArrayLike | None = None,
    tangents: npt.ArrayLike | None = None,
    name: str = "mesh",
    compute_normals: bool = True,
    copy: bool = True,
    **extra: Any,
) -> Mesh:
    """A checked :class:`Mesh` from arrays.

    Parameters
    ----------
    positions : (V, 3) float
    triangles : (F, 3) int
    normals : (V, 3) float, optional
        When absent and ``compute_normals``, smooth area- and angle-weighted normals are
        computed and ``normals_generated`` is set.
    uvs : (V, 2) float, optional
    tangents : (V, 4) float, optional
    name : str
        Names the input in error messages (the file name).
    compute_normals : bool
    copy : bool
        False where the caller hands over arrays it made for this mesh (a reader's fresh
        float32 and int64 tables): they are kept, not copied (0.15-0.25 s of a 4M-triangle
        read). True (the default) for anything the caller may still change or that views a
        file's buffer.
    **extra
        Other :class:`Mesh` fields (``source``, ``parts``, ``source_vertex``).

    Raises
    ------
    InputError
        No vertices or faces, non-finite values (with count and where), wrong lengths or
        indices out of range.

    Examples
    --------
    >>> m = make_mesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])
    >>> m.normals.tolist(), m.normals_generated
    ([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [0.0, 0.0, 1.0]], True)
    """
    pos = np.asarray(positions)
    if pos.dtype != np.float32:
        pos = np.asarray(pos, dtype=np.float64)
    if pos.size == 0:
        raise InputError(f"{name}: the mesh has no vertices; export a mesh with faces")
    pos32 = _as_float(name, "positions", pos.reshape(len(pos), -1) if pos.ndim == 2 else pos,
                      3, None, copy)
    assert pos32 is not None
    nv = len(pos32)
    tri = np.asarray(triangles)
    if tri.size == 0:
        raise InputError(f"{name}: the mesh has no faces (only points or lines); nmbake needs "
                         "triangles or polygons, export the surface")
    if tri.ndim != 2 or tri.shape[1] != 3 or not np.issubdtype(tri.dtype, np.integer):
        raise InputError(f"{name}: triangles must be (F, 3) integers, got shape {tri.shape}")
    tri = tri.astype(np.int64, copy=copy)
    if tri.min() < 0 or tri.max() >= nv:
        out = (tri < 0) | (tri >= nv)
        rows = out.any(axis=1)
        raise InputError(f"{name}: {int(rows.sum())} faces use vertex indices outside 0..{nv - 1}"
                         f" (faces {_where(rows)}); the file is corrupt, re-export it")
    nrm = _as_float(name, "normals", normals, 3, nv, copy)
    uv = _as_float(name, "uvs", uvs, 2, nv, copy)
    tan = _as_float(name, "tangents", tangents, 4, nv, copy)
    generated = False
    repaired = 0
    if nrm is None and compute_normals:
        nrm = smooth_normals(pos32, tri)
        generated = True
    elif nrm is not None:
        zero = ~(np.einsum("ij,ij->i", nrm, nrm) > 0)
        if zero.any():
            nrm = nrm.copy()
            nrm[zero] = smooth_normals(pos32, tri)[zero]
            repaired = int(zero.sum())
    return Mesh(positions=pos32, triangles=tri, normals=nrm, uvs=uv, tangents=tan,
                normals_generated=generated, normals_repaired=repaired, **extra)


def smooth_normals(positions: npt.ArrayLike, triangles: npt.ArrayLike) -> npt.NDArray[np.float32]:
    """Smooth vertex normals, each face weighted by its area times the corner angle.

    Parameters
    ----------
    positions : (V, 3) float
    triangles : (F, 3) int

    Returns
    -------
    normals : (V, 3) float32
        Unit; +Z for vertices no face with non-zero area touches.

    Examples
    --------
    >>> smooth_normals([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])[0].tolist()
    [0.0, 0.0, 1.0]
    """
    from nmbake._mesh_kernels import accumulate_normals, unit_or_z

    p = np.asarray(positions)
    if p.dtype not in (np.float32, np.float64):
        p = p.astype(np.float64)
    p = np.ascontiguousarray(p.reshape(-1, 3))
    tri = np.ascontiguousarray(np.asarray(triangles, dtype=np.int64).reshape(-1, 3))
    if len(tri) and (tri.min() < 0 or tri.max() >= len(p)):
        raise InputError(f"smooth normals: triangle indices outside 0..{len(p) - 1}")
    # A compiled loop with the numpy version's float64 formulas and summation order (same
    # result bit for bit), ~10x faster: it made per-corner temporaries, 1.5 s per Mtri.
    acc = np.zeros((len(p), 3))
    accumulate_normals(p, tri, acc)
    out = np.empty((len(p), 3), dtype=np.float32)
    unit_or_z(acc, out)
    return out


def fan_triangulate(sizes: npt.ArrayLike, corners: npt.ArrayLike) -> npt.NDArray[np.int64]:
    """Triangulate polygons by fans: corners ``c0..c(k-1)`` give ``(c0, ci, ci+1)``.

    Parameters
    ----------
    sizes : (P,) int
        Corners per polygon (>= 3).
    corners : (sum(sizes),) int
        The polygons' corner values (vertex indices), polygon after polygon.

    Returns
    -------
    triangles : (sum(sizes - 2), 3) int64
        In polygon order, and within a polygon in order of ``i``.

    Examples
    --------
    >>> fan_triangulate([4, 3], [0, 1, 2, 3, 4, 5, 6]).tolist()
    [[0, 1, 2], [0, 2, 3], [4, 5, 6]]
    """
    from nmbake._mesh_kernels import fan_triangles

    k = np.ascontiguousarray(np.asarray(sizes).reshape(-1), dtype=np.int64)
    c = np.ascontiguousarray(np.asarray(corners).reshape(-1), dtype=np.int64)
    if (k < 3).any() or int(k.sum()) > len(c):
        raise ValueError("fan_triangulate: polygons need at least 3 corners each, and the "
                         "corners must hold sum(sizes) values")
    out = np.empty((int((k - 2).sum()), 3), dtype=np.int64)
    fan_triangles(k, c, out)  # one compiled pass (numpy needed five index arrays)
    return out


def split_parts(mesh: Mesh) -> list[Mesh]:
    """The mesh's parts (glTF primitives, OBJ objects) as separate meshes, each indexed from 0
    and carrying its own name and material (``part_names`` and ``part_materials`` of length
    one, or empty)."""
    if len(mesh.parts) <= 1:
        return [mesh.replace(parts=(), instances=())]
    out = []
    v0 = t0 = 0
    for i, (nv, nt) in enumerate(mesh.parts):
        tri = mesh.triangles[t0:t0 + nt] - v0
        sl = slice(v0, v0 + nv)
        out.append(mesh.replace(
            positions=mesh.positions[sl], triangles=tri,
            normals=None if mesh.normals is None else mesh.normals[sl],
            uvs=None if mesh.uvs is None else mesh.uvs[sl],
            tangents=None if mesh.tangents is None else mesh.tangents[sl],
            source_vertex=(np.arange(v0, v0 + nv, dtype=np.int64) if mesh.source_vertex is None
                           else mesh.source_vertex[sl]),
            parts=(), instances=(),
            part_names=mesh.part_names[i:i + 1], part_materials=mesh.part_materials[i:i + 1]))
        v0 += nv
        t0 += nt
    return out


def part_name(mesh: Mesh, index: int) -> str:
    """The name of part ``index``: the file's, else ``part<index>``."""
    if index < len(mesh.part_names) and mesh.part_names[index]:
        return mesh.part_names[index]
    return f"part{index}"


def _transform(part: Mesh, matrix: npt.NDArray[np.float64]) -> Mesh:
    """``part`` with ``matrix`` applied: positions affinely, normals by the inverse transpose,
    tangents by the linear part (``w`` flipped and the winding reversed where the matrix
    mirrors, so front faces and handedness stay what the scene shows)."""
    m = np.asarray(matrix, dtype=np.float64)
    lin = m[:3, :3]
    pos = (part.positions.astype(np.float64) @ lin.T + m[:3, 3]).astype(np.float32)
    mirror = np.linalg.det(lin) < 0

    def unit(a: npt.NDArray[np.float64]) -> npt.NDArray[np.float32]:
        n = np.linalg.norm(a, axis=1, keepdims=True)
        return np.divide(a, n, out=np.zeros_like(a), where=n > 0).astype(np.float32)

    nrm = None if part.normals is None else unit(
        part.normals.astype(np.float64) @ np.linalg.inv(lin))
    tan = None
    if part.tangents is not None:
        tan = np.empty_like(part.tangents)
        tan[:, :3] = unit(part.tangents[:, :3].astype(np.float64) @ lin.T)
        tan[:, 3] = -part.tangents[:, 3] if mirror else part.tangents[:, 3]
    tri = part.triangles[:, ::-1].copy() if mirror else part.triangles
    return part.replace(positions=pos, normals=nrm, tangents=tan, triangles=tri)


def to_world(mesh: Mesh) -> Mesh:
    """The mesh as its scene shows it: every instance's part placed by its world matrix.

    A mesh without ``instances`` (OBJ, PLY, a glTF whose nodes are all identity) is returned
    as it is. Otherwise the result has one part per instance, named by the instance. A mesh
    whose scene shows none of its parts (``unplaced``) is refused: baking or checking the
    parts as stored would put them where the file does not.

    Examples
    --------
    >>> m = make_mesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])
    >>> shift = np.eye(4); shift[0, 3] = 5.0
    >>> w = to_world(m.replace(parts=((3, 1),), instances=((0, shift, "a"), (0, np.eye(4), "b"))))
    >>> w.positions[:, 0].tolist(), w.part_names
    ([5.0, 6.0, 5.0, 0.0, 1.0, 0.0], ('a', 'b'))
    """
    if mesh.unplaced:
        raise InputError(f"{mesh.unplaced}: the file's scene shows none of its meshes (no node "
                         "of the scene references one, as in a library file), so where they "
                         "stand is unknown; add a node showing the mesh to the scene, or "
                         "export the scene with its objects (tangents and unwrap work on the "
                         "meshes as stored)")
    if not mesh.instances:
        return mesh
    pieces = split_parts(mesh)
    if all(np.array_equal(m, np.eye(4)) for _, m, _ in mesh.instances) and \
            [i for i, _, _ in mesh.instances] == list(range(len(pieces))):
        # named by the instance as below: an identity node must not change what
        # ``--match name`` pairs on (node ``crate_low`` showing mesh ``Cube.001``)
        return mesh.replace(instances=(), part_names=tuple(n for _, _, n in mesh.instances))
    placed = [_transform(pieces[i], m) for i, m, _ in mesh.instances]
    joined = join_parts(placed, like=mesh.replace(parts=((0, 0),)))
    return joined.replace(
        instances=(), part_names=tuple(n for _, _, n in mesh.instances),
        part_materials=(tuple(mesh.part_materials[i] if i < len(mesh.part_materials) else None
                              for i, _, _ in mesh.instances) if mesh.part_materials else ()),
        source=None, source_vertex=None)


def join_parts(parts: list[Mesh], *, like: Mesh) -> Mesh:
    """Concatenate ``parts`` into one mesh with ``parts`` set; other fields from ``like``
    (a part from :func:`split_parts` has no scene: names, materials, instances are the
    whole mesh's). One part keeps its arrays as they are, and ``parts`` empty if ``like``'s
    is."""
    offs = np.cumsum([0] + [p.n_vertices for p in parts])[:-1]

    def cat(vals: list[Any]) -> Any:
        if any(v is None for v in vals):
            return None
        return vals[0] if len(vals) == 1 else np.concatenate(vals)

    def column(attr: str) -> Any:
        return cat([getattr(p, attr) for p in parts])

    sizes = tuple((p.n_vertices, p.n_triangles) for p in parts)
    return like.replace(
        positions=column("positions"),
        triangles=cat([p.triangles + o if o else p.triangles
                       for p, o in zip(parts, offs, strict=True)]),
        normals=column("normals"), uvs=column("uvs"), tangents=column("tangents"),
        source_vertex=column("source_vertex"),
        parts=sizes if len(parts) > 1 or like.parts else ())
