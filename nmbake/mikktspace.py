"""MikkTSpace's orientation groups, sub-groups and frames per corner.

The default method of :mod:`nmbake.tangents` (its notes describe the steps), after the welded
vertices and the per-triangle terms are known: pair edges, group the corners around each
vertex, split sub-groups, sum each group's frame, give degenerate triangles a frame to copy.
The hot loops are in :mod:`nmbake._tangents_kernels`; the order-dependent rare paths (the
group-with-any flood, sub-groups) stay here in numpy and Python.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from nmbake._tangents_kernels import (
    _EPS_DIR,
    _FLT_MIN,
    _corner_labels,
    _corner_links,
    _corner_sums,
    _corner_terms,
    _group_frames,
    _pair_edges,
)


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


def earliest_at_vertex(wcorner: npt.NDArray[np.intp], pool: npt.NDArray[np.intp],
                       targets: npt.NDArray[np.intp], n_weld: int
                       ) -> tuple[npt.NDArray[np.intp], npt.NDArray[np.bool_]]:
    """For each corner of ``targets``, the earliest corner of ``pool`` at the same welded
    vertex (``wcorner``: each corner's, of ``n_weld``), and whether there is one.

    >>> earliest_at_vertex(np.array([0, 1, 0, 1]), np.array([2, 3]), np.array([0, 1]), 2)
    (array([2, 3]), array([ True,  True]))
    """
    nc = len(wcorner)
    first = np.full(n_weld, nc, dtype=np.intp)
    np.minimum.at(first, wcorner[pool], pool)
    src = first[wcorner[targets]]
    return src, src < nc


def mikktspace_frames(pos: Any, nrm: Any, n_unit_v: Any, corner_v: Any, wid: Any, n_weld: int,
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
        dc = np.flatnonzero(deg_c)
        src, has = earliest_at_vertex(wid[corner_v], np.flatnonzero(~deg_c), dc, n_weld)
        dc, src = dc[has], src[has]
        t[dc], w[dc], valid[dc], keys[dc] = t[src], w[src], valid[src], keys[src]
    # UV charts: non-degenerate triangles connected through paired edges (end points with the
    # same position, normal and uv; a hard edge inside a chart therefore also separates).
    # Degenerate triangles pair with nothing: each is a component of its own.
    charts = int(n_comp) - int(np.count_nonzero(degenerate_pos))
    return frames, valid, keys, charts
