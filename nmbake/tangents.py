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

The hot loops (welding, edge pairing, groups, the per-corner terms and their sums) are in
:mod:`nmbake._tangents_kernels`, compiled with numba (:mod:`nmbake.jit`); the rare paths (the
group-with-any flood, sub-groups, fallbacks) stay in numpy and Python.

Not reproduced from the reference: its sequential float32 summation order, its edge-sorting
bug, and sub-group splits caused by opposite v directions alone. ``docs/tangents.md`` has the
measured agreement.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from nmbake._tangents_kernels import (
    _EPS_DIR,
    _FLT_MIN,
    _components,
    _corner_labels,
    _corner_links,
    _corner_sums,
    _corner_terms,
    _first_corners,
    _group_frames,
    _pair_edges,
    _triangle_kernel,
    _unit_normals_kernel,
    _weld_bits,
)

if TYPE_CHECKING:  # pragma: no cover - typing only
    from nmbake.mesh import Mesh

METHODS = ("mikktspace", "lengyel", "face")
"""The tangent methods, the first being the default."""

DEFAULT_METHOD = "mikktspace"
# MikkTSpace is the default because it is what glTF viewers, Blender and Unity compute when a
# file has no tangents: a map baked in other frames shows seams in those renderers.




# --------------------------------------------------------------------------------------------
# small helpers


def _normalize64(v: npt.NDArray[np.float64], eps: float = _EPS_DIR) -> tuple[
        npt.NDArray[np.float64], npt.NDArray[np.bool_]]:
    """Normalise rows of ``v`` (N, 3) where their length exceeds ``eps``; return (v, ok)."""
    length = np.sqrt(np.einsum("ij,ij->i", v, v))
    ok = length > eps
    out = np.where(ok[:, None], v / np.where(ok, length, 1.0)[:, None], v)
    return out, ok


def _project(v: npt.NDArray[np.float64], n: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """``v - (n . v) n`` for rows of ``v`` and unit ``n`` (N, 3)."""
    return v - np.einsum("ij,ij->i", v, n)[:, None] * n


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
    area, vos, vot, orient, good, zero_3d, degenerate = _triangle_kernel(pos, uv, tri)
    return {"area": area, "vos": vos, "vot": vot, "orient": orient, "good": good,
            "zero_area_3d": zero_3d, "degenerate": degenerate}


def _dot32(a: npt.NDArray[np.float32], b: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
    """Row dot products in float32, summed as the reference does: (x*x' + y*y') + z*z'."""
    return (a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1]) + a[:, 2] * b[:, 2]


def _normalize32(v: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
    """``v * (1 / |v|)`` in float32 where any component is non-zero (|x| > FLT_MIN), else v."""
    nz = np.any(np.abs(v) > _FLT_MIN, axis=1)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        inv = np.float32(1) / np.sqrt(_dot32(v, v))
        return np.where(nz[:, None], v * inv[:, None], v)



def _groups(pairs: npt.NDArray[np.int64], tri_orient: npt.NDArray[np.int8],
            good: npt.NDArray[np.bool_], n_corners: int) -> tuple[
                npt.NDArray[np.int64], npt.NDArray[np.bool_], npt.NDArray[np.int8]]:
    """Orientation groups of corners.

    ``pairs`` (P, 2) int64 are the paired edges (:func:`_pair_edges`); ``tri_orient`` (F,)
    int8 is 1 / 0 for orientation preserving / mirrored good triangles and -1 for the others;
    ``good`` (F,) bool marks triangles with a usable UV derivative.

    Good corners linked (:func:`_pair_links`) to good corners of the same orientation form the
    groups (connected components). A *group with any* triangle (non-degenerate, not good)
    joins the first group, in the reference's order of creation (its first good corner), whose
    flood around a vertex reaches it, and takes that group's orientation; through it a group
    can reach and absorb more good corners. That part is order dependent, so it runs
    sequentially, but only over the groups that touch such triangles.

    Returns labels (3F,) int64, ``in_group`` (3F,) bool (the corner belongs to a group) and the
    final ``tri_orient``.
    """
    labels, touch = _corner_labels(pairs, tri_orient, n_corners)
    corner_good = np.repeat(good, 3)
    if not touch:
        return labels, corner_good, tri_orient
    lk = _links_to_any(pairs, tri_orient, good)
    adj: dict[int, list[int]] = {}
    for c, d in lk.tolist():
        adj.setdefault(c, []).append(d)
    nl = int(labels.max(initial=-1)) + 1
    seeds, order = _flood_seeds(labels, corner_good, lk, nl)
    orient_l = tri_orient.tolist()
    root, any_group = _flood(order, seeds, adj, labels, orient_l, good.tolist())
    remap = np.arange(nl, dtype=np.intp)
    if root:
        remap[np.fromiter(root.keys(), dtype=np.intp)] = np.fromiter(root.values(), dtype=np.intp)
    labels = remap[labels]
    in_group = corner_good.copy()
    if any_group:
        ac = np.fromiter(any_group.keys(), dtype=np.intp)
        labels[ac] = np.fromiter(any_group.values(), dtype=np.intp)
        in_group[ac] = True
    return labels, in_group, np.asarray(orient_l, dtype=np.int8)


def _links_to_any(pairs: npt.NDArray[np.int64], tri_orient: npt.NDArray[np.int8],
                  good: npt.NDArray[np.bool_]) -> npt.NDArray[np.int64]:
    """Corner links (both directions, sorted by their first corner) across the paired edges
    that have a *group with any* triangle on one side."""
    links = _corner_links(pairs)
    tri_any = (tri_orient < 0) & ~good
    ptouch = tri_any[pairs[:, 0] // 3] | tri_any[pairs[:, 1] // 3]
    lk = links[np.concatenate([ptouch, ptouch])]
    lk = np.concatenate([lk, lk[:, ::-1]], axis=0)
    return lk[np.argsort(lk[:, 0], kind="stable")]


def _flood_seeds(labels: npt.NDArray[np.int64], corner_good: npt.NDArray[np.bool_],
                 lk: npt.NDArray[np.int64], nl: int) -> tuple[dict[int, list[int]], list[int]]:
    """The good corners of each group that links reach (the flood's seeds), and the groups in
    the reference's order of creation (by their first good corner)."""
    key = np.full(nl, np.iinfo(np.int64).max, dtype=np.int64)
    gc = np.flatnonzero(corner_good)
    np.minimum.at(key, labels[gc], gc)
    seeds: dict[int, list[int]] = {}
    for c in np.unique(lk[:, 0]).tolist():
        if corner_good[c]:
            seeds.setdefault(int(labels[c]), []).append(c)
    return seeds, sorted(seeds, key=lambda lab: key[lab])


def _flood(order: list[int], seeds: dict[int, list[int]], adj: dict[int, list[int]],
           labels: npt.NDArray[np.int64], orient_l: list[int], good_l: list[bool]
           ) -> tuple[dict[int, int], dict[int, int]]:
    """Grow each group, in ``order``, through the *group with any* corners it reaches.

    Returns (group merged -> the group that absorbed it, any-corner -> its group); a reached
    any-triangle takes the group's orientation in ``orient_l`` (in place).
    """
    root: dict[int, int] = {}
    any_group: dict[int, int] = {}
    for lab in order:
        if lab in root:
            continue
        root[lab] = lab
        g_or = orient_l[seeds[lab][0] // 3]
        stack = list(seeds[lab])
        while stack:
            c = stack.pop()
            for d in adj.get(c, ()):
                t = d // 3
                if good_l[t]:
                    l2 = int(labels[d])
                    if l2 in root or orient_l[t] != g_or:
                        continue
                    root[l2] = lab
                    stack.extend(seeds.get(l2, ()))
                else:
                    if d in any_group:
                        continue
                    if orient_l[t] < 0:
                        orient_l[t] = g_or
                    if orient_l[t] != g_or:
                        continue
                    any_group[d] = lab
                    stack.append(d)
    return root, any_group


def _subgroup_candidates(members: npt.NDArray[np.float64], s: npt.NDArray[np.float64]
                         ) -> npt.NDArray[np.bool_] | None:
    """Groups that may hold a pair of exactly opposite projected u directions, or None.

    ``members`` (G,) counts each group's corners of good triangles and ``s`` (G, 3) sums their
    projected unit u directions (:func:`_corner_sums`). A pair with float32 cosine <= -1 needs
    ``|s|`` <= (members - 2) plus a little, which smooth groups are far from. (An opposite v
    direction with a matching u direction would mean a fold inside one orientation group; it
    is not looked for.)
    """
    s2 = np.zeros(len(members))
    for k in range(3):
        s2 += s[:, k] * s[:, k]
    cand = (np.sqrt(s2) <= members - 2 + 1e-3) & (members >= 2)
    return cand if cand.any() else None


def _subgroups(labels: Any, in_group: Any, corner_good: Any, proj_s: Any, weight: Any,
               proj_t: Any, t: Any, valid: Any, keys: Any, n_unit_v: Any, corner_v: Any,
               cand: Any) -> None:
    """MikkTSpace's sub-groups for the candidate groups, in place on ``t``, ``valid``, ``keys``.

    With the reference's default 180 degree threshold, two members of a group share a frame
    unless their projected u or v directions have a float32 cosine <= -1; a member's frame
    sums the members compatible with it.
    """
    cand_lab = np.flatnonzero(cand)
    corners = np.flatnonzero(in_group & cand[labels])
    corners = corners[np.argsort(labels[corners], kind="stable")]
    bounds = np.searchsorted(labels[corners], cand_lab)
    ends = np.searchsorted(labels[corners], cand_lab, side="right")
    next_key = int(keys.max(initial=0)) + 1
    for b, e in zip(bounds.tolist(), ends.tolist(), strict=True):
        mem = corners[b:e]
        gd = corner_good[mem]
        ps, pt = proj_s[mem], proj_t[mem]
        cos_s = (ps[:, None, 0] * ps[None, :, 0] + ps[:, None, 1] * ps[None, :, 1]) \
            + ps[:, None, 2] * ps[None, :, 2]
        cos_t = (pt[:, None, 0] * pt[None, :, 0] + pt[:, None, 1] * pt[None, :, 1]) \
            + pt[:, None, 2] * pt[None, :, 2]
        anyw = ~gd[:, None] | ~gd[None, :]
        compat = anyw | ((cos_s > -1) & (cos_t > -1))
        if compat.all():
            continue
        rows, inv = np.unique(compat, axis=0, return_inverse=True)
        contrib = (weight[mem, None] * ps).astype(np.float64) * gd[:, None]
        acc = (rows.astype(np.float64) @ contrib).astype(np.float32)
        ok = np.any(np.abs(acc) > _FLT_MIN, axis=1)
        inv = inv.reshape(-1)
        tt, ok2 = _normalize64(_project(_normalize32(acc)[inv].astype(np.float64),
                                        n_unit_v[corner_v[mem]]))
        t[mem] = tt.astype(np.float32)
        valid[mem] = ok[inv] & ok2
        keys[mem] = next_key + inv
        next_key += len(rows)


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
        frames, valid, keys, charts = _mikktspace(pos, nrm, n_unit_v, corner_v, wid, n_weld,
                                                  tri, terms, good, degenerate_pos)
    else:
        frames, valid, keys = _simple_frames(method, pos, uv, tri, terms, good, zero_area_uv,
                                             n_unit_v)
    n_fallback = int(3 * nf - valid.sum())
    from_neigh = 0
    from_axes = 0
    if n_fallback:
        t, w, keys, from_neigh, from_axes = _fallback(
            frames[:, :3], frames[:, 3], keys, valid, n_unit_v, corner_v, wid[corner_v],
            n_weld, terms["vos"], terms["area"], nf)
        frames = _frames(t, w)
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


def _mikktspace(pos: Any, nrm: Any, n_unit_v: Any, corner_v: Any, wid: Any, n_weld: int,
                tri: Any, terms: dict[str, Any], good: Any, degenerate_pos: Any
                ) -> tuple[Any, Any, Any, int]:
    """MikkTSpace frames per corner: (frames (3F, 4) float32, valid (3F,), keys (3F,), charts).

    ``wid`` (V,) int64 is the welded vertex of each vertex; the per-corner terms are formed in
    float32 in the reference's order of operations (:func:`_corner_term`).
    """
    nf = len(tri)
    nc = 3 * nf
    live = ~degenerate_pos
    pairs, n_comp = _pair_edges(wid, tri, live)
    tri_orient = np.where(good, terms["orient"].astype(np.int8), np.int8(-1))
    labels, in_group, tri_orient = _groups(pairs, tri_orient, good, nc)
    del pairs  # freed before the next big arrays: peak memory is time on a fresh process
    nl = int(labels.max(initial=-1)) + 1
    vos = terms["vos"]
    acc, members, s, rep = _corner_sums(pos, nrm, tri, vos, good, labels, nl)
    cand = _subgroup_candidates(members, s)
    del members, s
    frames, valid = _group_frames(acc, rep, n_unit_v, labels, in_group, live, tri_orient)
    del acc
    t, w = frames[:, :3], frames[:, 3]  # views: the steps below change frames in place
    keys = labels
    if cand is not None:
        ps, weight, pt = _corner_terms(pos, nrm, tri, vos, terms["vot"], good)
        keys = labels.copy()
        _subgroups(labels, in_group, np.repeat(good, 3), ps, weight, pt, t, valid, keys,
                   n_unit_v, corner_v, cand)
    # Degenerate triangles copy the frame of the earliest corner of a non-degenerate
    # triangle at the same welded vertex (the reference's rule).
    deg_c = np.repeat(degenerate_pos, 3)
    if deg_c.any():
        wcorner = wid[corner_v]
        first = np.full(n_weld, nc, dtype=np.intp)
        live_c = np.flatnonzero(~deg_c)
        np.minimum.at(first, wcorner[live_c], live_c)
        dc = np.flatnonzero(deg_c)
        src = first[wcorner[dc]]
        has = src < nc
        dc, src = dc[has], src[has]
        t[dc], w[dc], valid[dc], keys[dc] = t[src], w[src], valid[src], keys[src]
    # UV charts: non-degenerate triangles connected through paired edges (end points with the
    # same position, normal and uv; a hard edge inside a chart therefore also separates).
    # Degenerate triangles pair with nothing: each is a component of its own.
    charts = int(n_comp) - int(np.count_nonzero(degenerate_pos))
    return frames, valid, keys, charts


def _frames(t: Any, w: Any) -> npt.NDArray[np.float32]:
    """Frames (C, 4) float32 from tangents ``t`` (C, 3) and signs ``w`` (C,)."""
    frames = np.empty((len(t), 4), dtype=np.float32)
    frames[:, :3] = t
    frames[:, 3] = w
    return frames


def _fallback(t: Any, w: Any, keys: Any, valid: Any, n_unit_v: Any, corner_v: Any,
              wcorner: Any, n_weld: int, vos: Any, area: Any, nf: int,
              ) -> tuple[Any, Any, Any, int, int]:
    """Replace the frames of corners where ``valid`` is False (see compute_corner_frames)."""
    nc = len(t)
    t = t.copy()
    w = w.copy()
    keys = keys.copy()
    bad = np.flatnonzero(~valid)
    unique_key = int(keys.max(initial=0)) + 1 + np.arange(nc)  # keys no valid corner uses
    # 1. the earliest valid corner at the same welded vertex
    first = np.full(n_weld, nc, dtype=np.intp)
    vc = np.flatnonzero(valid)
    np.minimum.at(first, wcorner[vc], vc)
    src = first[wcorner[bad]]
    has = src < nc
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
        keys[b2] = unique_key[b2]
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
        keys[rest] = unique_key[rest]
    return t, w, keys, n_neigh, n_axes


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
