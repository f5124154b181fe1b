"""Tangent frames per face corner: MikkTSpace-compatible, and two cheaper methods.

Arrays in, arrays out: nothing here opens files, prints or knows about the command line.

The default method follows the published description of MikkTSpace (Morten Mikkelsen's
``mikktspace.c``), written again in vectorised numpy:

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
   triangles with the same UV orientation (connected components, scipy). A mirror seam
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

DEFAULT_METHOD = "mikktspace"
# MikkTSpace is the default because it is what glTF viewers, Blender and Unity compute when a
# file has no tangents: a map baked in other frames shows seams in those renderers.

_FLT_MIN = np.float32(np.finfo(np.float32).tiny)
# MikkTSpace's NotZero(x) is |x| > FLT_MIN; the same test keeps our classification of
# zero-UV-area and zero-length cases the same as the reference's.

_EPS_DIR = 1e-12
# A projected unit vector shorter than this (float64) is treated as zero: it carries no
# direction, and normalising it would amplify rounding noise into an arbitrary direction.

_FloatArray = npt.NDArray[np.floating[Any]]
_IntArray = npt.NDArray[np.integer[Any]]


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
    rows = np.ascontiguousarray(rows + np.float32(0.0))  # -0 + 0 == +0: weld signed zeros
    if len(rows) == 0:
        return np.zeros(0, dtype=np.intp), 0
    bits = rows.view(np.uint32)
    # Fast path: sort a 64-bit hash of the rows, then check that rows with equal hashes are
    # equal; on any collision between different rows, fall back to an exact sort of the rows.
    h = np.zeros(len(rows), dtype=np.uint64)
    for k in range(bits.shape[1]):
        h ^= bits[:, k].astype(np.uint64) + np.uint64(0x9E3779B97F4A7C15) + (h << np.uint64(6)) \
            + (h >> np.uint64(2))
        h *= np.uint64(0xBF58476D1CE4E5B9)
    order = np.argsort(h)
    hs = h[order]
    same = hs[1:] == hs[:-1]
    rs = bits[order]
    if np.all(np.all(rs[1:] == rs[:-1], axis=1) | ~same):
        start = np.r_[True, ~same]
        ids = np.empty(len(rows), dtype=np.intp)
        ids[order] = np.cumsum(start) - 1
        return ids, int(start.sum())
    void = rows.view(np.dtype((np.void, rows.dtype.itemsize * rows.shape[1]))).ravel()
    _, ids = np.unique(void, return_inverse=True)
    ids = ids.reshape(-1).astype(np.intp)
    return ids, int(ids.max()) + 1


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


def _unit_normals(normals: npt.NDArray[Any]) -> tuple[npt.NDArray[np.float64], int]:
    """Unit float64 copies of ``normals``; zero-length ones become +Z. Returns (n, count_zero)."""
    n, ok = _normalize64(np.asarray(normals, dtype=np.float64), eps=1e-30)
    bad = ~ok
    if bad.any():
        n[bad] = (0.0, 0.0, 1.0)
    return n, int(bad.sum())


# --------------------------------------------------------------------------------------------
# per-triangle quantities (float32, in the reference's order of operations)


def _triangle_terms(pc: list[npt.NDArray[np.float32]], tc: list[npt.NDArray[np.float32]]
                    ) -> dict[str, Any]:
    """MikkTSpace's per-triangle terms from corner positions ``pc`` (x, y, z arrays, each
    (F, 3)) and uvs ``tc`` (u, v arrays, each (F, 3)).

    Returns a dict with ``area`` (F,) twice the signed UV area, ``vos``/``vot`` (F, 3) the
    normalised, orientation-signed UV derivative directions, ``orient`` (F,) bool (A > 0),
    ``good`` (F,) bool (both magnitudes non-zero), ``zero_area_3d`` and ``degenerate`` (two
    equal positions).
    """
    f32 = np.float32
    d1 = [c[:, 1] - c[:, 0] for c in pc]
    d2 = [c[:, 2] - c[:, 0] for c in pc]
    tu, tv = tc
    t21x = tu[:, 1] - tu[:, 0]
    t21y = tv[:, 1] - tv[:, 0]
    t31x = tu[:, 2] - tu[:, 0]
    t31y = tv[:, 2] - tv[:, 0]
    area = t21x * t31y - t21y * t31x
    vos = [t31y * d1[k] - t21y * d2[k] for k in range(3)]
    vot = [(-t31x) * d1[k] + t21x * d2[k] for k in range(3)]
    orient = area > 0
    nz_area = np.abs(area) > _FLT_MIN
    sign = np.where(orient, f32(1), f32(-1))
    abs_area = np.abs(area)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        len_s = np.sqrt((vos[0] * vos[0] + vos[1] * vos[1]) + vos[2] * vos[2])
        len_t = np.sqrt((vot[0] * vot[0] + vot[1] * vot[1]) + vot[2] * vot[2])
        ok_s = nz_area & (len_s > _FLT_MIN)
        ok_t = nz_area & (len_t > _FLT_MIN)
        fs = np.where(ok_s, sign / np.where(ok_s, len_s, f32(1)), f32(1))
        ft = np.where(ok_t, sign / np.where(ok_t, len_t, f32(1)), f32(1))
        vos_a = np.stack([fs * c for c in vos], axis=1)
        vot_a = np.stack([ft * c for c in vot], axis=1)
        safe_area = np.where(nz_area, abs_area, f32(1))
        mag_s = np.where(nz_area, len_s / safe_area, f32(0))
        mag_t = np.where(nz_area, len_t / safe_area, f32(0))
    good = nz_area & (np.abs(mag_s) > _FLT_MIN) & (np.abs(mag_t) > _FLT_MIN)
    good &= np.isfinite(mag_s) & np.isfinite(mag_t)
    zero_3d = ((d1[1] * d2[2] == d1[2] * d2[1]) & (d1[2] * d2[0] == d1[0] * d2[2])
               & (d1[0] * d2[1] == d1[1] * d2[0]))
    # two equal positions (a difference of floats is zero exactly when they are equal)
    degenerate = ((d1[0] == 0) & (d1[1] == 0) & (d1[2] == 0)) \
        | ((d2[0] == 0) & (d2[1] == 0) & (d2[2] == 0)) \
        | ((pc[0][:, 2] == pc[0][:, 1]) & (pc[1][:, 2] == pc[1][:, 1])
           & (pc[2][:, 2] == pc[2][:, 1]))
    return {"area": area, "vos": vos_a, "vot": vot_a, "orient": orient, "good": good,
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


def _argsort_keys(key: npt.NDArray[np.int64], bound: int) -> tuple[
        npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """(order, key[order]) for non-negative ``key < bound``, ties in index order.

    Sorting values is several times faster than argsort in numpy, so where the key and the
    index fit in 63 bits together, they are packed into one int64 and sorted as values.
    """
    n = len(key)
    ibits = max(int(n - 1).bit_length(), 1)
    if int(bound - 1).bit_length() + ibits <= 63:
        packed = np.sort((key << np.int64(ibits)) | np.arange(n, dtype=np.int64))
        return packed & np.int64((1 << ibits) - 1), packed >> np.int64(ibits)
    order = np.argsort(key, kind="stable")
    return order, key[order]


def _pair_edges(wtri: npt.NDArray[np.intp], live: npt.NDArray[np.bool_]) -> npt.NDArray[np.intp]:
    """Pairs of directed edges (edge id = 3*f + e, from corner e to e+1) that traverse the same
    welded edge in opposite directions, among triangles where ``live``.

    Returns (P, 2) edge ids. On an edge used by more than two triangles, each edge is paired
    with the first later unpaired edge (in triangle order) that runs the other way, as the
    reference does.
    """
    f_live = np.flatnonzero(live)
    a = wtri[f_live]
    b = np.roll(a, -1, axis=1)
    eid = (3 * f_live[:, None] + np.arange(3)[None, :]).ravel()
    a = a.ravel().astype(np.int64)
    b = b.ravel().astype(np.int64)
    lo = np.minimum(a, b)
    hi = np.maximum(a, b)
    nw = int(max(hi.max(initial=0), 0)) + 1
    key = lo * nw + hi
    if len(key) == 0:
        return np.zeros((0, 2), dtype=np.intp)
    order, ks = _argsort_keys(key, nw * nw)
    start = np.flatnonzero(np.r_[True, ks[1:] != ks[:-1]])
    runlen = np.diff(np.r_[start, len(ks)])
    pairs = []
    two = start[runlen == 2]
    e0 = order[two]
    e1 = order[two + 1]
    opposite = a[e0] == b[e1]
    pairs.append(np.stack([eid[e0[opposite]], eid[e1[opposite]]], axis=1))
    # Edges shared by three or more triangles (rare: non-manifold): greedy, like the reference.
    for s, m in zip(start[runlen > 2], runlen[runlen > 2], strict=True):
        idx = np.sort(order[s:s + m])  # in triangle order, as the reference sorts them
        used = np.zeros(m, dtype=bool)
        for i in range(m):
            if used[i]:
                continue
            for j in range(i + 1, m):
                if not used[j] and a[idx[i]] == b[idx[j]] and b[idx[i]] == a[idx[j]]:
                    used[i] = used[j] = True
                    pairs.append(np.array([[eid[idx[i]], eid[idx[j]]]]))
                    break
    return np.concatenate(pairs, axis=0).astype(np.intp)


def _corner_links(pairs: npt.NDArray[np.intp]) -> npt.NDArray[np.intp]:
    """Corner pairs (L, 2) at the same welded vertex across paired edges."""
    e = pairs[:, 0]
    g = pairs[:, 1]
    # edge e runs from corner e to the next corner of its triangle (a -> b); g runs b -> a
    a_f = e
    b_f = e - e % 3 + (e + 1) % 3
    b_g = g
    a_g = g - g % 3 + (g + 1) % 3
    return np.concatenate([np.stack([a_f, a_g], 1), np.stack([b_f, b_g], 1)], axis=0)


def _components(n: int, links: npt.NDArray[np.intp]) -> npt.NDArray[np.intp]:
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    m = coo_matrix((np.ones(len(links), dtype=np.int8), (links[:, 0], links[:, 1])),
                   shape=(n, n))
    _, labels = connected_components(m, directed=False)
    return labels.astype(np.intp)


def _groups(links: npt.NDArray[np.intp], pairs: npt.NDArray[np.intp],
            tri_orient: npt.NDArray[np.int8],
            good: npt.NDArray[np.bool_], n_corners: int) -> tuple[
                npt.NDArray[np.intp], npt.NDArray[np.bool_], npt.NDArray[np.int8]]:
    """Orientation groups of corners.

    ``links`` (L, 2) are corner pairs at one welded vertex across the paired edges ``pairs``
    (P, 2), as :func:`_corner_links` makes them;
    ``tri_orient`` (F,) is 1 / 0 for orientation preserving / mirrored good triangles and -1
    for the others; ``good`` (F,) marks triangles with a usable UV derivative.

    Good corners linked to good corners of the same orientation form the groups (connected
    components). A *group with any* triangle (non-degenerate, not good) joins the first group,
    in the reference's order of creation (its first good corner), whose flood around a vertex
    reaches it, and takes that group's orientation; through it a group can reach and absorb
    more good corners. That part is order dependent, so it runs sequentially, but only over the
    groups that touch such triangles.

    Returns labels (3F,), ``in_group`` (3F,) bool (the corner belongs to a group) and the final
    ``tri_orient``.
    """
    orient = tri_orient.copy()
    corner_good = np.repeat(good, 3)
    # links come from pairs, two per pair (see _corner_links): liveness per pair
    pf0 = pairs[:, 0] // 3
    pf1 = pairs[:, 1] // 3
    plive = good[pf0] & good[pf1] & (orient[pf0] == orient[pf1])
    labels = _components(n_corners, links[np.concatenate([plive, plive])])
    in_group = corner_good.copy()
    tri_any = (orient < 0) & ~good
    ptouch = tri_any[pf0] | tri_any[pf1]
    if not ptouch.any():
        return labels, in_group, orient
    lk = links[np.concatenate([ptouch, ptouch])]
    lk = np.concatenate([lk, lk[:, ::-1]], axis=0)
    lk = lk[np.argsort(lk[:, 0], kind="stable")]
    adj: dict[int, list[int]] = {}
    for c, d in lk.tolist():
        adj.setdefault(c, []).append(d)
    nl = int(labels.max(initial=-1)) + 1
    big = np.iinfo(np.int64).max
    key = np.full(nl, big, dtype=np.int64)
    gc = np.flatnonzero(corner_good)
    np.minimum.at(key, labels[gc], gc)
    seeds: dict[int, list[int]] = {}
    for c in np.unique(lk[:, 0]).tolist():
        if corner_good[c]:
            seeds.setdefault(int(labels[c]), []).append(c)
    order = sorted(seeds, key=lambda lab: key[lab])
    root: dict[int, int] = {}
    any_group: dict[int, int] = {}
    lab_list = labels
    orient_l = orient.tolist()
    good_l = good.tolist()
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
                    l2 = int(lab_list[d])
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
    remap = np.arange(nl, dtype=np.intp)
    if root:
        remap[np.fromiter(root.keys(), dtype=np.intp)] = np.fromiter(root.values(), dtype=np.intp)
    labels = remap[labels]
    if any_group:
        ac = np.fromiter(any_group.keys(), dtype=np.intp)
        labels[ac] = np.fromiter(any_group.values(), dtype=np.intp)
        in_group[ac] = True
    orient = np.asarray(orient_l, dtype=np.int8)
    return labels, in_group, orient


def _subgroup_candidates(labels: Any, in_group: Any, corner_good: Any, proj_s: list[Any],
                         nl: int) -> npt.NDArray[np.bool_] | None:
    """Groups that may hold a pair of exactly opposite projected u directions, or None.

    A pair with float32 cosine <= -1 needs ``|sum of the unit directions|`` <= (members - 2)
    plus a little, which smooth groups are far from. (An opposite v direction with a matching u
    direction would mean a fold inside one orientation group; it is not looked for.)
    """
    g = (corner_good & in_group).astype(np.float64)
    m = np.bincount(labels, weights=g, minlength=nl)
    s2 = np.zeros(nl)
    for k in range(3):
        sk = np.bincount(labels, weights=proj_s[k] * g, minlength=nl)
        s2 += sk * sk
    cand = (np.sqrt(s2) <= m - 2 + 1e-3) & (m >= 2)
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
    pos = np.asarray(positions, dtype=np.float32).reshape(-1, 3)
    nrm = np.asarray(normals, dtype=np.float32).reshape(-1, 3)
    uv = np.asarray(uvs, dtype=np.float32).reshape(-1, 2)
    tri = np.asarray(triangles).reshape(-1, 3).astype(np.intp)
    nf = len(tri)
    nc = 3 * nf
    corner_v = tri.ravel()

    n_unit_v, zero_normals = _unit_normals(nrm)

    # corner positions and uvs as one contiguous (F, 3) array per component
    pcs = [np.ascontiguousarray(pos[:, k])[tri] for k in range(3)]
    terms = _triangle_terms(pcs, [np.ascontiguousarray(uv[:, k])[tri] for k in range(2)])
    area, vos, orient_tri = terms["area"], terms["vos"], terms["orient"]
    degenerate_pos = terms["degenerate"]
    good = terms["good"] & ~degenerate_pos
    zero_area_3d = terms["zero_area_3d"]
    zero_area_uv = ~(np.abs(area) > _FLT_MIN)
    wid, n_weld = weld_vertices(pos, nrm, uv)
    wcorner = wid[corner_v]

    charts = None
    if method == "mikktspace":
        t, w, valid, keys, charts = _mikktspace(pcs, nrm, n_unit_v, corner_v, wid, wcorner,
                                                n_weld, tri, terms, good, degenerate_pos)
    else:
        n_c = n_unit_v[corner_v]
        vos_c = np.repeat(vos.astype(np.float64), 3, axis=0)
        if method == "face":
            t, ok = _normalize64(_project(vos_c, n_c))
            w = np.where(np.repeat(orient_tri, 3), 1.0, -1.0)
            valid = ok & np.repeat(good, 3)
            keys = np.arange(nc, dtype=np.intp)
        else:
            t, w, valid = _lengyel(np.stack(pcs, axis=2), uv, tri, area, zero_area_uv,
                                   n_unit_v)
            keys = corner_v.copy()
        t, _ = _normalize64(_project(t, n_c), eps=0.0)
        t = t.astype(np.float32)
        valid &= np.isfinite(t).all(axis=1)
    n_fallback = int(nc - valid.sum())
    from_neigh = 0
    from_axes = 0
    if n_fallback:
        t, w, keys, from_neigh, from_axes = _fallback(
            t, w, keys, valid, n_unit_v, corner_v, wcorner, n_weld, vos, area, nf)
    frames = np.empty((nc, 4), dtype=np.float32)
    frames[:, :3] = t
    frames[:, 3] = w
    report = {
        "method": method,
        "triangles": nf,
        "mirrored_triangles": int(np.sum((area < 0) & ~degenerate_pos & ~zero_area_uv)),
        "degenerate_triangles": int(np.sum(zero_area_3d | zero_area_uv | degenerate_pos)),
        "fallback_frames": n_fallback,
        "fallback_from_neighbours": from_neigh,
        "fallback_from_axes": from_axes,
        "zero_normals": zero_normals,
    }
    if charts is not None:
        report["charts"] = charts
    return frames.reshape(nf, 3, 4), keys.reshape(nf, 3), report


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


def _soa_project(v: list[Any], n: list[Any]) -> list[Any]:
    d = (n[0] * v[0] + n[1] * v[1]) + n[2] * v[2]
    return [v[0] - d * n[0], v[1] - d * n[1], v[2] - d * n[2]]


def _soa_normalize(v: list[Any]) -> list[Any]:
    """Float32 ``v * (1/|v|)`` where a component is non-zero (|x| > FLT_MIN), else ``v``."""
    nz = (np.abs(v[0]) > _FLT_MIN) | (np.abs(v[1]) > _FLT_MIN) | (np.abs(v[2]) > _FLT_MIN)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        inv = np.float32(1) / np.sqrt((v[0] * v[0] + v[1] * v[1]) + v[2] * v[2])
    inv = np.where(nz, inv, np.float32(1))
    return [v[0] * inv, v[1] * inv, v[2] * inv]


def _mikktspace(pcs: list[Any], nrm: Any, n_unit_v: Any, corner_v: Any, wid: Any, wcorner: Any,
                n_weld: int, tri: Any, terms: dict[str, Any], good: Any,
                degenerate_pos: Any) -> tuple[Any, Any, Any, Any]:
    """MikkTSpace frames per corner: (t (3F, 3) float32, w (3F,), valid (3F,), keys (3F,)).

    The per-corner terms are formed in float32 in the reference's order of operations, as
    structure-of-arrays (one contiguous array per component) for speed.
    """
    nf = len(tri)
    nc = 3 * nf
    live = ~degenerate_pos
    pairs = _pair_edges(wid[tri], live)
    links = _corner_links(pairs)
    tri_orient = np.where(good, terms["orient"].astype(np.int8), np.int8(-1))
    labels, in_group, tri_orient = _groups(links, pairs, tri_orient, good, nc)
    good_c = np.repeat(good, 3)

    n = [np.ascontiguousarray(nrm[:, k])[corner_v] for k in range(3)]
    vos = terms["vos"]
    ps = _soa_normalize(_soa_project([np.repeat(vos[:, k], 3) for k in range(3)], n))
    # corner i: edges to the previous and the next corner (exactly p_prev - p_i, p_next - p_i)
    comp = pcs
    e01 = [c[:, 1] - c[:, 0] for c in comp]
    e12 = [c[:, 2] - c[:, 1] for c in comp]
    e20 = [c[:, 0] - c[:, 2] for c in comp]
    to_prev = [np.stack([-e20[k], -e01[k], -e12[k]], axis=1).ravel() for k in range(3)]
    to_next = [np.stack([e01[k], e12[k], e20[k]], axis=1).ravel() for k in range(3)]
    v1 = _soa_normalize(_soa_project(to_prev, n))
    v2 = _soa_normalize(_soa_project(to_next, n))
    cosang = np.clip((v1[0] * v2[0] + v1[1] * v2[1]) + v1[2] * v2[2], np.float32(-1),
                     np.float32(1))
    angle = np.arccos(cosang.astype(np.float64)).astype(np.float32)
    weight = np.where(good_c, angle, np.float32(0))
    nl = int(labels.max(initial=-1)) + 1
    # float32 terms as the reference forms them, summed exactly (float64), then rounded
    acc = np.stack([np.bincount(labels, weights=weight * ps[k], minlength=nl)
                    for k in range(3)], axis=1).astype(np.float32)
    gok = np.any(np.abs(acc) > _FLT_MIN, axis=1)
    gt = _normalize32(acc)
    # Project each group's tangent onto its (unit) normal: all its corners share one.
    rep = np.zeros(nl, dtype=np.intp)
    rep[labels] = corner_v
    gn = n_unit_v[rep]
    g64, ok64 = _normalize64(_project(gt.astype(np.float64), gn))
    gok &= ok64 & np.isfinite(g64).all(axis=1)
    t = g64.astype(np.float32)[labels]
    valid = in_group & gok[labels] & np.repeat(live, 3)
    keys = labels.copy()
    cand = _subgroup_candidates(labels, in_group, good_c, ps, nl)
    if cand is not None:
        ps_arr = np.stack(ps, axis=1)
        vot = terms["vot"]
        pt = np.stack(_soa_normalize(_soa_project([np.repeat(vot[:, k], 3) for k in range(3)],
                                                  n)), axis=1)
        _subgroups(labels, in_group, good_c, ps_arr, weight, pt, t, valid, keys, n_unit_v,
                   corner_v, cand)
    w = np.where(np.repeat(tri_orient, 3) == 1, 1.0, -1.0)
    # Degenerate triangles copy the frame of the earliest corner of a non-degenerate
    # triangle at the same welded vertex (the reference's rule).
    deg_c = np.repeat(degenerate_pos, 3)
    if deg_c.any():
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
    tri_lab = _components(nf, pairs // 3)
    charts = int(np.count_nonzero(np.bincount(tri_lab[live], minlength=1)))
    return t, w, valid, keys, charts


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
    pos = np.asarray(positions, dtype=np.float32).reshape(-1, 3)
    frames, keys, report = compute_corner_frames(positions, normals, uvs, triangles,
                                                 method=method)
    tri = np.asarray(triangles).reshape(-1, 3).astype(np.intp)
    nv = len(pos)
    cv = tri.ravel()
    k = keys.ravel().astype(np.int64)
    fr = frames.reshape(-1, 4)
    # A vertex keeps the frame of its first corner; corners whose frame differs (bit for bit)
    # get one new vertex per distinct frame.
    rep = np.full(nv, len(cv), dtype=np.intp)
    np.minimum.at(rep, cv, np.arange(len(cv)))
    bits = fr.view(np.uint32)
    split = k != k[rep[cv]]
    sc0 = np.flatnonzero(split)
    split[sc0] = np.any(bits[sc0] != bits[rep[cv[sc0]]], axis=1)
    new_tri = cv.copy()
    src_extra = np.zeros(0, dtype=np.intp)
    tangents = np.zeros((nv, 4), dtype=np.float32)
    tangents[:, 0] = 1.0  # unreferenced vertices: replaced below
    tangents[:, 3] = 1.0
    used = rep < len(cv)
    tangents[used] = fr[rep[used]]
    if split.any():
        sc = np.flatnonzero(split)
        rows = np.ascontiguousarray(np.column_stack([cv[sc].astype(np.uint32), bits[sc]]))
        void = rows.view(np.dtype((np.void, rows.itemsize * rows.shape[1]))).ravel()
        _, first_idx, inv = np.unique(void, return_index=True, return_inverse=True)
        new_tri[sc] = nv + inv.reshape(-1)
        src_extra = cv[sc[first_idx]]
        tangents = np.concatenate([tangents, fr[sc[first_idx]]], axis=0)
    unused = np.ones(nv, dtype=bool)
    unused[cv] = False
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
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    m = coo_matrix((np.ones(len(fa), dtype=np.int8), (fa, fb)), shape=(len(tri), len(tri)))
    n, _ = connected_components(m, directed=False)
    return int(n)
