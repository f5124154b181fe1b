"""What :func:`nmbake.unwrap.unwrap` does before xatlas sees a mesh: clean it (degenerate and
duplicate faces out, vertices welded per part) and cut it into chunks that xatlas charts
separately (spatially, never across a flat region or a part). Arrays in, arrays out.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import numpy.typing as npt

from nmbake.mesh import smooth_normals


@dataclasses.dataclass(frozen=True)
class Cleaned:
    """The mesh xatlas gets, and how it maps to the input.

    Attributes
    ----------
    vertex : (V2,) int64
        For each kept vertex, the input vertex it copies.
    triangles : (F2, 3) int64
        Into the kept vertices.
    face : (F2,) int64
        For each kept face, the input face it is.
    normals : (V2, 3) float32
    removed : dict
        Counts of what was removed or repaired.
    """

    vertex: npt.NDArray[np.int64]
    triangles: npt.NDArray[np.int64]
    face: npt.NDArray[np.int64]
    normals: npt.NDArray[np.float32]
    removed: dict[str, int]


def _part_labels(n: int, parts: tuple[tuple[int, int], ...], what: int) -> npt.NDArray[np.int64]:
    """Part index of each vertex (``what=0``) or face (``what=1``)."""
    if not parts:
        return np.zeros(n, dtype=np.int64)
    sizes = [p[what] for p in parts]
    return np.repeat(np.arange(len(parts), dtype=np.int64), sizes)


def clean(positions: npt.ArrayLike, triangles: npt.ArrayLike,
          normals: npt.ArrayLike | None = None, *,
          parts: tuple[tuple[int, int], ...] = ()) -> Cleaned:
    """Remove what xatlas must not see; keep every valid face.

    Parameters
    ----------
    positions : (V, 3) float
    triangles : (F, 3) int
    normals : (V, 3) float, optional
        Smooth normals are computed where absent or non-finite.
    parts : tuple of (vertices, faces)
        Vertices of different parts are never merged.

    Examples
    --------
    >>> c = clean([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 0, 0]], [[0, 1, 2], [0, 3, 1]])
    >>> c.triangles.tolist(), c.removed["duplicate_vertices"], c.removed["zero_area_faces"]
    ([[0, 1, 2]], 1, 1)
    """
    pos = np.asarray(positions, dtype=np.float32).reshape(-1, 3)
    tri = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    nv = len(pos)
    finite_v = np.isfinite(pos).all(axis=1)
    bad_face = ~finite_v[tri].all(axis=1)
    tri_ok = tri[~bad_face]
    used = np.zeros(nv, dtype=bool)
    used[tri_ok.ravel()] = True
    used_idx = np.flatnonzero(used)
    replaced = 0
    nrm = None
    if normals is not None:
        nrm = np.asarray(normals, dtype=np.float32).reshape(-1, 3).copy()
        bad_n = ~np.isfinite(nrm).all(axis=1)
        replaced = int(bad_n[used_idx].sum())
        if bad_n.any():
            nrm[bad_n] = smooth_normals(np.where(finite_v[:, None], pos, 0), tri_ok)[bad_n]
    # Merge vertices equal in part, position and normal (bitwise, with -0 == +0); without
    # normals, equal in part and position (smooth normals are computed after the merge).
    cols = [_part_labels(nv, parts, 0)[:, None].astype(np.float64), pos.astype(np.float64) + 0.0]
    if nrm is not None:
        cols.append(nrm.astype(np.float64) + 0.0)
    keys = np.ascontiguousarray(np.concatenate(cols, axis=1)[used_idx])
    rows = keys.view(np.dtype((np.void, keys.itemsize * keys.shape[1])))
    _, first, inverse = np.unique(rows.ravel(), return_index=True, return_inverse=True)
    # Representatives in order of first use, so the input's vertex order survives.
    order = np.argsort(first, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    new_of_old = np.full(nv, -1, dtype=np.int64)
    new_of_old[used_idx] = rank[inverse.ravel()]
    vertex = used_idx[first[order]]
    t2 = new_of_old[tri_ok]
    # Zero area: repeated corners, or a cross product below float32 resolution.
    p64 = pos[vertex].astype(np.float64)
    c = p64[t2]
    cross = np.cross(c[:, 1] - c[:, 0], c[:, 2] - c[:, 0])
    area2 = np.einsum("ij,ij->i", cross, cross)
    scale = float(np.abs(p64).max()) if len(p64) else 0.0
    tiny = (scale * 2.0**-23) ** 4
    repeated = (t2[:, 0] == t2[:, 1]) | (t2[:, 1] == t2[:, 2]) | (t2[:, 0] == t2[:, 2])
    zero = repeated | (area2 <= tiny)
    keep_face = np.flatnonzero(~bad_face)[~zero]
    t3 = t2[~zero]
    # Vertices no kept face uses any more are left out.
    live = np.zeros(len(vertex), dtype=bool)
    live[t3.ravel()] = True
    remap = np.cumsum(live) - 1
    removed = {
        "non_finite_vertices": int((~finite_v).sum()),
        "non_finite_faces": int(bad_face.sum()),
        "non_finite_normals": replaced,
        "duplicate_vertices": int(len(used_idx) - len(vertex)),
        "zero_area_faces": int(zero.sum()),
        "unused_vertices": int(nv - used.sum() + (~live).sum()),
    }
    out_tri = remap[t3]
    kept = vertex[live]
    out_nrm = (smooth_normals(pos[kept], out_tri) if nrm is None else nrm[kept])
    return Cleaned(vertex=kept, triangles=out_tri, face=keep_face, normals=out_nrm,
                   removed=removed)


FLAT_EDGE_COS = 1.0 - 1e-4
"""Faces meeting at a smaller angle than this (0.81 degrees) end up in one xatlas chart however
far the surface turns: on an icosphere of 1.4-degree edges xatlas makes 4 charts of a
hemisphere, at 0.7 degrees one (measured; an 82k-triangle sphere cut in thirds came back as 3
charts with area stretch 11 on average, 274664 at worst)."""


def flat_pairs(positions: npt.ArrayLike, triangles: npt.ArrayLike
               ) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.float64]]:
    """Pairs of faces that share an edge and are nearly coplanar, and the unit face normals.

    Examples
    --------
    >>> pairs, _ = flat_pairs([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], [[0, 1, 2], [1, 3, 2]])
    >>> pairs.tolist()
    [[0, 1]]
    """
    p = np.asarray(positions, dtype=np.float64)
    tri = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    c = p[tri]
    n = np.cross(c[:, 1] - c[:, 0], c[:, 2] - c[:, 0])
    length = np.linalg.norm(n, axis=1)
    n = n / np.where(length > 0, length, 1.0)[:, None]
    e = np.stack([tri, np.roll(tri, -1, axis=1)], axis=2).reshape(-1, 2)
    key = np.minimum(e[:, 0], e[:, 1]) * (len(p) + 1) + np.maximum(e[:, 0], e[:, 1])
    order = np.argsort(key, kind="stable")
    k = key[order]
    face = order // 3
    same = np.flatnonzero(k[1:] == k[:-1])
    # Manifold edges only: exactly two faces.
    alone = np.ones(len(same), dtype=bool)
    alone &= ~np.isin(same - 1, same)
    alone &= ~np.isin(same + 1, same)
    same = same[alone]
    pairs = np.stack([face[same], face[same + 1]], axis=1)
    flat = np.einsum("ij,ij->i", n[pairs[:, 0]], n[pairs[:, 1]]) > FLAT_EDGE_COS
    return pairs[flat], n


def _widest_flat_region(faces: npt.NDArray[np.int64], pairs: npt.NDArray[np.int64],
                        normals: npt.NDArray[np.float64]) -> float:
    """Largest angle (degrees) between a face and its flat region's mean normal."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    if not len(pairs):
        return 0.0
    local = np.full(int(faces.max()) + 1, -1, dtype=np.int64)
    local[faces] = np.arange(len(faces))
    a, b = local[pairs[:, 0]], local[pairs[:, 1]]
    g = coo_matrix((np.ones(len(a), dtype=np.int8), (a, b)), shape=(len(faces), len(faces)))
    _, label = connected_components(g, directed=False)
    nrm = normals[faces]
    mean = np.stack([np.bincount(label, weights=nrm[:, k]) for k in range(3)], axis=1)
    mean /= np.maximum(np.linalg.norm(mean, axis=1), 1e-300)[:, None]
    cos = np.einsum("ij,ij->i", nrm, mean[label])
    return float(np.degrees(np.arccos(np.clip(cos.min(), -1.0, 1.0))))


def spatial_chunks(centroids: npt.NDArray[np.floating[Any]], limit: int, *,
                   pairs: npt.NDArray[np.int64] | None = None,
                   normals: npt.NDArray[np.float64] | None = None,
                   max_flat_angle: float = 0.0, min_faces: int = 256,
                   ) -> list[npt.NDArray[np.int64]]:
    """Split faces into clusters of at most ``limit`` by median cuts along the longest axis.

    With ``pairs`` (from :func:`flat_pairs`) and ``normals``, a cluster is also cut while one
    of its nearly-flat regions turns by more than ``max_flat_angle`` degrees (and it has more
    than ``min_faces`` faces): xatlas would make that region one chart, however curved.

    Examples
    --------
    >>> c = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0.]])
    >>> [x.tolist() for x in spatial_chunks(c, 2)]
    [[0, 1], [2, 3]]
    """
    out: list[npt.NDArray[np.int64]] = []
    check = pairs is not None and normals is not None and max_flat_angle > 0
    mark = np.zeros(len(centroids), dtype=bool)
    stack = [(np.arange(len(centroids), dtype=np.int64),
              pairs if check else np.zeros((0, 2), dtype=np.int64))]
    while stack:
        faces, sub = stack.pop()
        big = limit > 0 and len(faces) > limit
        curved = (not big and check and len(faces) > min_faces and len(sub)
                  and _widest_flat_region(faces, sub, normals) > max_flat_angle)  # type: ignore[arg-type]
        if not (big or curved):
            out.append(np.sort(faces))
            continue
        c = centroids[faces]
        axis = int(np.argmax(c.max(axis=0) - c.min(axis=0)))
        order = np.argsort(c[:, axis], kind="stable")
        pieces = math.ceil(len(faces) / limit) if big else 2
        cut = len(faces) * (pieces // 2) // pieces
        for half in (faces[order[cut:]], faces[order[:cut]]):
            if check and len(sub):
                mark[half] = True
                keep = mark[sub[:, 0]] & mark[sub[:, 1]]
                mark[half] = False
                stack.append((half, sub[keep]))
            else:
                stack.append((half, sub))
    return out


# ----------------------------------------------------------------------------------------------
# The worker process
