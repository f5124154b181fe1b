"""Tangent frames per face corner: MikkTSpace-compatible, and two cheaper methods.

Arrays in, arrays out: nothing here opens files, prints or knows about the command line.

The default method follows the published description of MikkTSpace (Morten Mikkelsen's
``mikktspace.c``), written again as numba kernels and numpy:

1. *Weld* the vertex table by exact equality of (position, normal, uv) (``-0 == +0``); corners
   refer to welded vertices through the index buffer, so only V rows are compared, not 3F.
2. Per triangle, in float32 as the reference does: the signed UV area ``A``, the UV derivative
   directions ``vOs`` (along +u) and ``vOt`` (along +v), normalised and multiplied by
   ``sign(A)``, and their magnitudes. A triangle whose magnitudes are zero is *group with any*:
   it contributes nothing and takes the orientation of a group that reaches it. Triangles with
   two equal positions are *degenerate*: they are left out and copy a frame at the end.
3. *Neighbours*: two triangles are paired across an edge when they traverse its welded
   end points in opposite directions.
4. *Groups*: the corners around one welded vertex that are connected through paired edges of
   triangles with the same UV orientation (union-find over corner links). A mirror seam
   separates groups, so mirrored halves keep their own frames.
5. *Sub-groups*: with the reference's default 180 degree threshold, members of a group whose
   projected u directions are exactly opposite (float32 cosine <= -1) get separate frames.
6. Each group's tangent is the sum over its member corners of ``angle * proj_n(vOs)``, where
   ``angle`` is the corner angle in the plane of the normal and ``proj_n`` projects onto the
   plane orthogonal to the corner normal and normalises; the terms are formed in float32 in
   the reference's order of operations (near-cancelling sums at tiny triangles depend on it)
   and summed exactly. The sum is normalised and projected onto the unit normal. The sign
   ``w`` is +1 for orientation-preserving groups (``A > 0``), else -1.

Where this gives no valid frame (a zero sum at slivers, a normal parallel to ``vOs``,
corners of degenerate triangles with nothing to copy, isolated zero-UV triangles) a documented
fallback is used instead (see :func:`compute_corner_frames`) and counted, so the result is
always a unit tangent orthogonal to the normal with ``w = +-1``.

Steps 3 to 6 are in :mod:`nmbake.mikktspace`. The hot loops (welding, edge pairing, groups,
the per-corner terms and their sums) are in :mod:`nmbake._tangents_kernels`, compiled with numba
(:mod:`nmbake.jit`); the rare paths (the group-with-any flood, sub-groups, fallbacks) stay in
numpy and Python. Both are imported inside the functions that run them: defining the kernels
imports numba, which the command line's start-up (``METHODS`` for ``--help``) must not pay.

Not reproduced from the reference: its sequential float32 summation order, its edge-sorting
bug, and sub-group splits caused by opposite v directions alone. ``docs/tangents.md`` has the
measured agreement.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

if TYPE_CHECKING:  # pragma: no cover - typing only
    from nmbake.mesh import Mesh

METHODS = ("mikktspace", "lengyel", "face")
"""The tangent methods, the first being the default."""

DEFAULT_METHOD = METHODS[0]
# MikkTSpace is the default because it is what glTF viewers, Blender and Unity compute when a
# file has no tangents: a map baked in other frames shows seams in those renderers.


# --------------------------------------------------------------------------------------------
# small helpers


def weld_vertices(*columns: npt.ArrayLike) -> tuple[npt.NDArray[np.intp], int]:
    """Ids of rows that are exactly equal across ``columns`` (float32 compare, ``-0 == +0``).

    Parameters
    ----------
    *columns : (V, k) array_like
        Per-vertex attributes; compared after conversion to float32.

    Returns
    -------
    ids : (V,) intp
        Equal rows get equal ids, in 0..count-1.
    count : int
        Number of distinct rows.

    Examples
    --------
    >>> ids, n = weld_vertices([[0.0, 1.0], [-0.0, 1.0], [0.0, 2.0]])
    >>> bool(ids[0] == ids[1] != ids[2]), n
    (True, 2)
    """
    from nmbake._tangents_kernels import _weld_bits

    rows = np.concatenate([np.asarray(c, dtype=np.float32).reshape(len(c), -1)
                           for c in columns], axis=1)
    if len(rows) == 0:
        return np.zeros(0, dtype=np.intp), 0
    rows += np.float32(0.0)  # -0 + 0 == +0: weld signed zeros
    ids, count = _weld_bits(rows.view(np.uint32))
    return ids, int(count)


def _fallback_axis(n: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """A unit vector orthogonal to each unit ``n`` (N, 3): the world axis least aligned with
    ``n``, projected onto its plane (for ``n = +Z`` this is +X, the identity-UV tangent)."""
    from nmbake.mikktspace import _normalize64, _project

    out = np.zeros_like(n)
    if len(n) == 0:
        return out
    k = np.argmin(np.abs(n) + np.array([0.0, 1e-9, 2e-9]), axis=1)  # prefer x, then y, on ties
    out[np.arange(len(n)), k] = 1.0
    out, _ = _normalize64(_project(out, n), eps=0.0)
    return out


def _unit_normals(normals: npt.NDArray[np.float32]) -> tuple[npt.NDArray[np.float64], int]:
    """Unit float64 copies (N, 3) of float32 ``normals`` (N, 3); zero-length ones become +Z.
    Returns (n, count_zero)."""
    from nmbake._tangents_kernels import _unit_normals_kernel

    n, zero = _unit_normals_kernel(np.ascontiguousarray(normals, dtype=np.float32))
    return n, int(zero)


# --------------------------------------------------------------------------------------------
# per-triangle quantities (float32, in the reference's order of operations)


def _triangle_terms(pos: npt.NDArray[np.float32], uv: npt.NDArray[np.float32],
                    tri: npt.NDArray[np.intp]) -> dict[str, Any]:
    """MikkTSpace's per-triangle terms from positions ``pos`` (V, 3) float32, uvs ``uv``
    (V, 2) float32 and triangles ``tri`` (F, 3) intp (all C-contiguous).

    Returns a dict with ``area`` (F,) twice the signed UV area, ``vos``/``vot`` (F, 3) the
    normalised, orientation-signed UV derivative directions, ``orient`` (F,) bool (A > 0),
    ``good`` (F,) bool (both magnitudes non-zero), ``zero_area_3d`` and ``degenerate`` (two
    equal positions).
    """
    from nmbake._tangents_kernels import _triangle_kernel

    area, vos, vot, orient, good, zero_3d, degenerate = _triangle_kernel(pos, uv, tri)
    return {"area": area, "vos": vos, "vot": vot, "orient": orient, "good": good,
            "zero_area_3d": zero_3d, "degenerate": degenerate}


# --------------------------------------------------------------------------------------------
# the methods


def compute_corner_frames(
    positions: npt.ArrayLike,
    normals: npt.ArrayLike,
    uvs: npt.ArrayLike,
    triangles: npt.ArrayLike,
    *,
    method: str = DEFAULT_METHOD,
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.intp], dict[str, Any]]:
    """Tangent frames at every face corner.

    Parameters
    ----------
    positions : (V, 3) float
    normals : (V, 3) float
        Need not be unit length (a unit copy is used); zero-length ones are treated as +Z.
    uvs : (V, 2) float
        v up (OBJ / Blender convention).
    triangles : (F, 3) int
        Vertex indices, counter-clockwise seen from the front.
    method : {"mikktspace", "lengyel", "face"}
        ``mikktspace``: per-corner MikkTSpace frames. ``lengyel``: per-vertex sum of the
        unnormalised UV derivatives of the faces around each vertex (no orientation split).
        ``face``: each triangle's own UV derivative direction at its corners (flat).

    Returns
    -------
    frames : (F, 3, 4) float32
        Per corner ``(Tx, Ty, Tz, w)``: unit ``T`` orthogonal to the unit corner normal, and
        ``w = +-1`` (bitangent ``B = w * cross(N, T)``).
    keys : (F, 3) intp
        Corners with equal keys at one vertex share a frame (exactly equal values); used to
        split vertices only where needed.
    report : dict
        Counts: ``triangles``, ``mirrored_triangles``, ``degenerate_triangles`` (zero area in
        3D or in UV), ``fallback_frames`` (corners whose frame came from the fallback),
        ``fallback_from_neighbours``, ``fallback_from_axes``, ``zero_normals``; for
        ``mikktspace`` also ``charts`` (non-degenerate triangles connected through edges whose
        end points have equal position, normal and uv).

    Notes
    -----
    Fallback, for corners where the method gives no valid frame: first the frame of the
    earliest corner with a valid frame at the same welded vertex (same position, normal and
    uv); else the mean of the valid frames at the other corners of the same triangle, projected
    onto this corner's plane, with their sign; else the triangle's own +u direction projected
    onto the plane, sign from its UV orientation; else the world axis least aligned with the
    normal, projected onto the plane, with ``w = +1``.

    Examples
    --------
    A quad in the xy plane with identity UVs has tangent +x and w = +1 everywhere:

    >>> p = [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]]
    >>> n = [[0, 0, 1]] * 4
    >>> uv = [[0, 0], [1, 0], [1, 1], [0, 1]]
    >>> frames, _, rep = compute_corner_frames(p, n, uv, [[0, 1, 2], [0, 2, 3]])
    >>> frames.reshape(-1, 4).round(6).tolist()[0], rep["fallback_frames"]
    ([1.0, 0.0, 0.0, 1.0], 0)
    """
    if method not in METHODS:
        raise ValueError(f"unknown tangent method {method!r}; choose one of {', '.join(METHODS)}")
    from nmbake._tangents_kernels import _FLT_MIN
    from nmbake.mikktspace import mikktspace_frames

    pos, nrm, uv, tri = _kernel_arrays(positions, normals, uvs, triangles)
    nf = len(tri)
    corner_v = tri.ravel()
    n_unit_v, zero_normals = _unit_normals(nrm)
    terms = _triangle_terms(pos, uv, tri)
    degenerate_pos = terms["degenerate"]
    good = terms["good"] & ~degenerate_pos
    zero_area_uv = ~(np.abs(terms["area"]) > _FLT_MIN)
    wid, n_weld = weld_vertices(pos, nrm, uv)
    charts = None
    if method == "mikktspace":
        frames, valid, keys, charts = mikktspace_frames(pos, nrm, n_unit_v, corner_v, wid,
                                                        n_weld, tri, terms, good,
                                                        degenerate_pos)
    else:
        frames, valid, keys = _simple_frames(method, pos, uv, tri, terms, good, zero_area_uv,
                                             n_unit_v)
    n_fallback = int(3 * nf - valid.sum())
    from_neigh = 0
    from_axes = 0
    if n_fallback:
        from_neigh, from_axes = _fallback(
            frames, keys, valid, n_unit_v, corner_v, wid[corner_v], n_weld, terms["vos"],
            terms["area"], nf)
    report = {
        "method": method,
        "triangles": nf,
        "mirrored_triangles": int(np.sum((terms["area"] < 0) & ~degenerate_pos & ~zero_area_uv)),
        "degenerate_triangles": int(np.sum(terms["zero_area_3d"] | zero_area_uv
                                           | degenerate_pos)),
        "fallback_frames": n_fallback,
        "fallback_from_neighbours": from_neigh,
        "fallback_from_axes": from_axes,
        "zero_normals": zero_normals,
    }
    if charts is not None:
        report["charts"] = charts
    return frames.reshape(nf, 3, 4), keys.reshape(nf, 3), report


def _kernel_arrays(positions: npt.ArrayLike, normals: npt.ArrayLike, uvs: npt.ArrayLike,
                   triangles: npt.ArrayLike) -> tuple[
                       npt.NDArray[np.float32], npt.NDArray[np.float32],
                       npt.NDArray[np.float32], npt.NDArray[np.intp]]:
    """The inputs as C-contiguous float32 / intp: the layout and types the kernels take."""
    pos = np.ascontiguousarray(np.asarray(positions, dtype=np.float32).reshape(-1, 3))
    nrm = np.ascontiguousarray(np.asarray(normals, dtype=np.float32).reshape(-1, 3))
    uv = np.ascontiguousarray(np.asarray(uvs, dtype=np.float32).reshape(-1, 2))
    tri = np.ascontiguousarray(np.asarray(triangles).reshape(-1, 3).astype(np.intp, copy=False))
    return pos, nrm, uv, tri


def _simple_frames(method: str, pos: Any, uv: Any, tri: Any, terms: dict[str, Any], good: Any,
                   zero_area_uv: Any, n_unit_v: Any) -> tuple[Any, Any, Any]:
    """``face`` or ``lengyel`` frames per corner: (frames (3F, 4) float32, valid, keys)."""
    from nmbake.mikktspace import _normalize64, _project

    corner_v = tri.ravel()
    n_c = n_unit_v[corner_v]
    if method == "face":
        vos_c = np.repeat(terms["vos"].astype(np.float64), 3, axis=0)
        t, ok = _normalize64(_project(vos_c, n_c))
        w = np.where(np.repeat(terms["orient"], 3), 1.0, -1.0)
        valid = ok & np.repeat(good, 3)
        keys = np.arange(3 * len(tri), dtype=np.intp)
    else:
        t, w, valid = _lengyel(pos[tri], uv, tri, terms["area"], zero_area_uv, n_unit_v)
        keys = corner_v.copy()
    t, _ = _normalize64(_project(t, n_c), eps=0.0)
    t = t.astype(np.float32)
    valid &= np.isfinite(t).all(axis=1)
    return _frames(t, w), valid, keys


def _lengyel(p_c32: Any, uv: Any, tri: Any, area: Any, zero_area_uv: Any,
             n_unit_v: Any) -> tuple[Any, Any, Any]:
    """Per-vertex Lengyel frames at every corner: (t (3F, 3), w (3F,), valid (3F,))."""
    from nmbake.mikktspace import _normalize64, _project

    p64 = p_c32.astype(np.float64)
    corner_v = tri.ravel()
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        r = 1.0 / area.astype(np.float64)
        d1 = p64[:, 1] - p64[:, 0]
        d2 = p64[:, 2] - p64[:, 0]
        t_uv = uv[tri].astype(np.float64)
        s1 = t_uv[:, 1, 0] - t_uv[:, 0, 0]
        t1 = t_uv[:, 1, 1] - t_uv[:, 0, 1]
        s2 = t_uv[:, 2, 0] - t_uv[:, 0, 0]
        t2 = t_uv[:, 2, 1] - t_uv[:, 0, 1]
        sdir = (t2[:, None] * d1 - t1[:, None] * d2) * r[:, None]
        tdir = (s1[:, None] * d2 - s2[:, None] * d1) * r[:, None]
    fin = np.isfinite(sdir).all(1) & np.isfinite(tdir).all(1) & ~zero_area_uv
    sdir[~fin] = 0.0
    tdir[~fin] = 0.0
    nv = len(n_unit_v)
    tan1 = np.stack([np.bincount(corner_v, weights=np.repeat(sdir[:, k], 3), minlength=nv)
                     for k in range(3)], axis=1)
    tan2 = np.stack([np.bincount(corner_v, weights=np.repeat(tdir[:, k], 3), minlength=nv)
                     for k in range(3)], axis=1)
    tv, okv = _normalize64(_project(tan1, n_unit_v))
    wv = np.where(np.einsum("ij,ij->i", np.cross(n_unit_v, tan1), tan2) < 0, -1.0, 1.0)
    return tv[corner_v], wv[corner_v], okv[corner_v]


def _frames(t: Any, w: Any) -> npt.NDArray[np.float32]:
    """Frames (C, 4) float32 from tangents ``t`` (C, 3) and signs ``w`` (C,)."""
    frames = np.empty((len(t), 4), dtype=np.float32)
    frames[:, :3] = t
    frames[:, 3] = w
    return frames


def _fallback(frames: Any, keys: Any, valid: Any, n_unit_v: Any, corner_v: Any,
              wcorner: Any, n_weld: int, vos: Any, area: Any, nf: int) -> tuple[int, int]:
    """Replace, in ``frames`` (C, 4) and ``keys`` (C,), the frames of corners where ``valid``
    is False (see compute_corner_frames); the counts from neighbours and from axes.

    In place: both are the caller's own arrays, and a copy of each cost more than the rest
    (15 of 33 ms on a 252k-triangle unwrapped sculpt with 90 fallback corners).
    """
    from nmbake._tangents_kernels import _FLT_MIN
    from nmbake.mikktspace import _normalize64, _project, earliest_at_vertex

    t, w = frames[:, :3], frames[:, 3]  # views
    bad = np.flatnonzero(~valid)
    base_key = int(keys.max(initial=0)) + 1  # base_key + corner: keys no valid corner uses
    # 1. the earliest valid corner at the same welded vertex
    src, has = earliest_at_vertex(wcorner, np.flatnonzero(valid), bad, n_weld)
    b1, s1 = bad[has], src[has]
    t[b1], w[b1], keys[b1] = t[s1], w[s1], keys[s1]
    # 2. the other corners of the same triangle
    rest = bad[~has]
    n_neigh = len(b1)
    if len(rest):
        n_r = n_unit_v[corner_v[rest]]
        tri_i = rest // 3
        vt = valid.reshape(nf, 3)[tri_i]  # (R, 3)
        tt = t.reshape(nf, 3, 3)[tri_i].astype(np.float64) * vt[..., None]
        acc, ok = _normalize64(_project(tt.sum(axis=1), n_r))
        ww = (w.reshape(nf, 3)[tri_i] * vt).sum(axis=1)
        ok &= vt.any(axis=1)
        b2 = rest[ok]
        t[b2] = acc[ok]
        w[b2] = np.where(ww[ok] < 0, -1.0, 1.0)
        keys[b2] = base_key + b2
        n_neigh += len(b2)
        rest = rest[~ok]
    # 3. the triangle's own +u direction; 4. the world axis least aligned with the normal
    n_axes = len(rest)
    if len(rest):
        n_r = n_unit_v[corner_v[rest]]
        tu, ok = _normalize64(_project(vos[rest // 3].astype(np.float64), n_r), eps=1e-6)
        ok &= np.abs(area[rest // 3]) > _FLT_MIN
        ax = _fallback_axis(n_r)
        t[rest] = np.where(ok[:, None], tu, ax)
        w[rest] = np.where(ok & (area[rest // 3] < 0), -1.0, 1.0)
        keys[rest] = base_key + rest
    return n_neigh, n_axes


def compute_tangents(
    positions: npt.ArrayLike,
    normals: npt.ArrayLike,
    uvs: npt.ArrayLike,
    triangles: npt.ArrayLike,
    *,
    method: str = DEFAULT_METHOD,
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.intp], npt.NDArray[np.intp], dict[str, Any]]:
    """Per-vertex tangents, splitting vertices only where their corners need different frames.

    Parameters
    ----------
    positions, normals, uvs, triangles
        As in :func:`compute_corner_frames`.
    method : {"mikktspace", "lengyel", "face"}

    Returns
    -------
    tangents : (V2, 4) float32
        Per output vertex ``(Tx, Ty, Tz, w)``.
    source : (V2,) intp
        The input vertex each output vertex copies (``source[:V] == arange(V)``; split copies
        follow).
    triangles : (F, 3) intp
        The triangles, indexing output vertices.
    report : dict
        :func:`compute_corner_frames`'s report plus ``vertices_in``, ``vertices_out`` and
        ``seams_split`` (vertices added).

    Examples
    --------
    >>> p = [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]]
    >>> tang, src, tri, rep = compute_tangents(p, [[0, 0, 1]] * 4,
    ...                                        [[0, 0], [1, 0], [1, 1], [0, 1]],
    ...                                        [[0, 1, 2], [0, 2, 3]])
    >>> tang.tolist()[2], rep["seams_split"]
    ([1.0, 0.0, 0.0, 1.0], 0)
    """
    from nmbake._tangents_kernels import _first_corners

    frames, keys, report = compute_corner_frames(positions, normals, uvs, triangles,
                                                 method=method)
    nv = len(np.asarray(positions).reshape(-1, 3))
    cv = np.ascontiguousarray(np.asarray(triangles).reshape(-1).astype(np.intp, copy=False))
    fr = frames.reshape(-1, 4)
    bits = fr.view(np.uint32)
    # A vertex keeps the frame of its first corner; corners whose frame differs (bit for bit)
    # get one new vertex per distinct frame.
    first, split = _first_corners(cv, np.ascontiguousarray(keys.reshape(-1), dtype=np.int64),
                                  bits, nv)
    new_tri = cv.copy()
    src_extra = np.zeros(0, dtype=np.intp)
    tangents = np.zeros((nv, 4), dtype=np.float32)
    tangents[:, 0] = 1.0  # unreferenced vertices: replaced below
    tangents[:, 3] = 1.0
    unused = first == len(cv)
    used = ~unused
    tangents[used] = fr[first[used]]
    if split.any():
        sc = np.flatnonzero(split)
        rows = np.ascontiguousarray(np.column_stack([cv[sc].astype(np.uint32), bits[sc]]))
        void = rows.view(np.dtype((np.void, rows.itemsize * rows.shape[1]))).ravel()
        _, first_idx, inv = np.unique(void, return_index=True, return_inverse=True)
        new_tri[sc] = nv + inv.reshape(-1)
        src_extra = cv[sc[first_idx]]
        tangents = np.concatenate([tangents, fr[sc[first_idx]]], axis=0)
    if unused.any():
        n_u, _ = _unit_normals(np.asarray(normals, dtype=np.float32).reshape(-1, 3)[unused])
        tangents[np.flatnonzero(unused), :3] = _fallback_axis(n_u)
    source = np.concatenate([np.arange(nv, dtype=np.intp), src_extra])
    report = {**report, "vertices_in": nv, "vertices_out": len(source),
              "seams_split": len(src_extra)}
    return tangents, source, new_tri.reshape(-1, 3), report


def mesh_with_tangents(mesh: Mesh, *, method: str = DEFAULT_METHOD) -> tuple[Mesh, dict[str, Any]]:
    """The mesh with per-vertex tangents, split where corners of one vertex need other frames.

    Each part of the mesh (a glTF primitive) is computed on its own, as a renderer would.

    Parameters
    ----------
    mesh : Mesh
        Must have ``uvs``; normals are computed (smooth) by :class:`~nmbake.mesh.Mesh` when the
        file has none.
    method : {"mikktspace", "lengyel", "face"}

    Returns
    -------
    mesh : Mesh
        With ``tangents`` (V2, 4) float32 and vertices split; ``source_vertex`` maps each
        vertex to the input file's vertex.
    report : dict
        Counts (see :func:`compute_tangents`), ``uv_charts`` and ``seconds``.
    """
    from nmbake.mesh import split_parts

    if mesh.uvs is None:
        raise ValueError("mesh has no UVs")
    if mesh.normals is None:
        raise ValueError("mesh has no normals")
    start = time.perf_counter()
    results = []
    for part in split_parts(mesh):
        tang, src, tri, rep = compute_tangents(part.positions, part.normals, part.uvs,
                                               part.triangles, method=method)
        rep["uv_charts"] = rep.pop("charts", None)
        if rep["uv_charts"] is None:
            rep["uv_charts"] = count_uv_charts(part.positions, part.uvs, part.triangles)
        results.append((part, tang, src, tri, rep))
    from nmbake.mesh import join_parts

    parts = [p.take_vertices(src, tri, tangents=tang) for p, tang, src, tri, _ in results]
    out = join_parts(parts, like=mesh)
    summed: dict[str, Any] = {}
    for *_, rep in results:
        for key, value in rep.items():
            if isinstance(value, int | np.integer):
                summed[key] = summed.get(key, 0) + int(value)
    summed = {"method": method, **summed, "parts": len(results),
              "seconds": round(time.perf_counter() - start, 4)}
    return out, summed


def count_uv_charts(positions: npt.ArrayLike, uvs: npt.ArrayLike,
                    triangles: npt.ArrayLike) -> int:
    """Number of UV charts: triangles connected through edges whose end points have the same
    position and uv on both sides.

    Examples
    --------
    >>> count_uv_charts([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]],
    ...                 [[0, 0], [1, 0], [0, 1], [1, 1]], [[0, 1, 2], [1, 3, 2]])
    1
    """
    from nmbake._tangents_kernels import _components

    tri = np.asarray(triangles).reshape(-1, 3).astype(np.intp)
    if len(tri) == 0:
        return 0
    wid, _ = weld_vertices(positions, uvs)
    wt = wid[tri]
    a = wt.ravel().astype(np.int64)
    b = np.roll(wt, -1, axis=1).ravel().astype(np.int64)
    nw = int(wid.max()) + 1
    key = np.minimum(a, b) * nw + np.maximum(a, b)
    order = np.argsort(key, kind="stable")
    ks = key[order]
    same = np.flatnonzero(ks[1:] == ks[:-1])
    fa = order[same] // 3
    fb = order[same + 1] // 3
    _, n = _components(len(tri), np.stack([fa, fb], axis=1).astype(np.int64))
    return int(n)
