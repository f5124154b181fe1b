"""The ``seams`` check of :mod:`nmbake.validate`: shaded normals across smooth UV seams.

A map baked for the mesh's frames shades continuously across a UV seam; a map that disagrees
with the frames (flipped green, flipped ``w``, another tool's tangents) turns there. Each
side's shaded normal is carried on to the seam line from two texels inside its chart; the
score is the mean angle, in degrees, between the two sides' normals there, over sample points
along every smooth, uncreased seam: 0..180 (0 for a field that turns continuously across the
seam, however fast).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from nmbake.tangents import weld_vertices
from nmbake.validate_options import MapData, ValidateOptions
from nmbake.validate_report import FAIL_SEAM, Check, _r, grade, info

CREASE_DEG = 30.0
"""Seams whose two faces meet at more than this angle are skipped: a bake turns there by the
high surface's bevel, within the width of the samples, whatever the frames."""


def seam_edges(mesh: Any) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64],
                                   dict[str, int]]:
    """Edges where two triangles meet in 3D but not in UV, smooth and not creased.

    Returns
    -------
    pairs : (S, 4) int64
        ``(face_a, corner_a, face_b, corner_b)``: the edge runs from corner ``c`` to corner
        ``c + 1`` of face ``a``, and the other way round in face ``b``.
    ends_b : (S, 2) int64
        Face b's vertices at face a's edge start and end (same positions).
    skipped : dict
        ``hard``: seam edges whose normals differ (shading breaks there anyway);
        ``creased``: smooth seam edges whose faces meet at more than :data:`CREASE_DEG`.
    """
    tri = mesh.triangles
    pid, n_positions = weld_vertices(mesh.positions)
    a = tri.reshape(-1)
    bnext = np.roll(tri, -1, axis=1).reshape(-1)
    pa, pb = pid[a], pid[bnext]
    lo, hi = np.minimum(pa, pb), np.maximum(pa, pb)
    key = lo.astype(np.int64) * n_positions + hi
    order = np.argsort(key, kind="stable")
    ks = key[order]
    same = np.flatnonzero((ks[1:] == ks[:-1]) & (pa[order][1:] != pb[order][1:]))
    # Keep only edges with exactly two sides (manifold), opposite directions.
    single = np.ones(len(same), bool)
    if len(same) > 1:
        single[1:] &= ks[same[1:]] != ks[same[:-1]]
        single[:-1] &= ks[same[:-1]] != ks[same[1:]]
    same = same[single]
    ea, eb = order[same], order[same + 1]
    opposite = (pa[ea] == pb[eb]) & (pb[ea] == pa[eb])
    ea, eb = ea[opposite], eb[opposite]
    by_corner = np.argsort(ea)  # in corner order, whatever numbering the weld gave
    ea, eb = ea[by_corner], eb[by_corner]
    va0, va1 = a[ea], bnext[ea]
    vb0, vb1 = bnext[eb], a[eb]  # face b's vertices at a's start and end
    uv = mesh.uvs
    seam = (np.abs(uv[va0] - uv[vb0]).max(axis=1) > 0) | (np.abs(uv[va1] - uv[vb1]).max(axis=1)
                                                          > 0)
    nrm = mesh.normals
    smooth = (np.abs(nrm[va0] - nrm[vb0]).max(axis=1) <= 1e-4) & (
        np.abs(nrm[va1] - nrm[vb1]).max(axis=1) <= 1e-4)
    pos = mesh.positions.astype(np.float64)[tri]
    fn = np.cross(pos[:, 1] - pos[:, 0], pos[:, 2] - pos[:, 0])
    fn /= np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-300)
    cos = np.einsum("ij,ij->i", fn[ea // 3], fn[eb // 3])
    creased = cos < np.cos(np.radians(CREASE_DEG))
    keep = seam & smooth & ~creased
    pairs = np.stack([ea[keep] // 3, ea[keep] % 3, eb[keep] // 3, eb[keep] % 3], axis=1)
    skipped = {"hard": int((seam & ~smooth).sum()), "creased": int((seam & smooth
                                                                     & creased).sum())}
    return pairs, np.stack([vb0[keep], vb1[keep]], axis=1), skipped


def _points(k: npt.NDArray[np.int64]) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.float64]]:
    """Edge index and parameter (0..1, cell centres) of ``k[e]`` samples along each edge."""
    e = np.repeat(np.arange(len(k)), k)
    t = (np.arange(int(k.sum())) - np.repeat(np.cumsum(k) - k, k) + 0.5) / np.repeat(k, k)
    return e, t


def _sampler(mesh: Any, raster: Any, e: npt.NDArray[np.int64], t: npt.NDArray[np.float64]
             ) -> Any:
    """``sample(face, v0, v1, inset)``: the covered-texel slot just inside ``face`` from each
    point of edge ``v0 -> v1`` (-1 outside the covered texels), and how far that texel's
    centre is from the edge's line, in texels."""
    W, H = raster.width, raster.height
    tri, uv = mesh.triangles, mesh.uvs.astype(np.float64)
    scale = np.array([W, H], np.float64)
    slot = np.full(W * H, -1, np.int64)
    slot[raster.index] = np.arange(raster.n_covered)

    def sample(f: npt.NDArray[np.int64], v0: npt.NDArray[np.int64], v1: npt.NDArray[np.int64],
               inset: float) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.float64]]:
        p = uv[v0[e]] + (uv[v1[e]] - uv[v0[e]]) * t[:, None]
        d = (uv[tri[f[e]]].mean(axis=1) - p) * scale  # towards the face's centroid
        dl = np.linalg.norm(d, axis=1, keepdims=True)
        p = p + d / np.maximum(dl, 1e-12) * np.minimum(dl, inset) / scale
        col = np.floor(p[:, 0] * W).astype(np.int64)
        row = np.floor((1 - p[:, 1]) * H).astype(np.int64)
        inside = (col >= 0) & (col < W) & (row >= 0) & (row < H)
        s = np.full(len(p), -1, np.int64)
        s[inside] = slot[row[inside] * W + col[inside]]
        # How far the texel's centre is from the edge's line, in texels.
        centre = np.stack([(col + 0.5) / W, 1 - (row + 0.5) / H], axis=1)
        a, b = uv[v0[e]] * scale, uv[v1[e]] * scale
        ab = b - a
        cross = ab[:, 0] * (centre * scale - a)[:, 1] - ab[:, 1] * (centre * scale - a)[:, 0]
        return s, np.abs(cross) / np.maximum(np.linalg.norm(ab, axis=1), 1e-12)

    return sample


def _angle(shaded: npt.NDArray[np.float32], i: npt.NDArray[np.int64],
           j: npt.NDArray[np.int64]) -> npt.NDArray[np.float64]:
    c = np.clip(np.einsum("ij,ij->i", shaded[i], shaded[j]).astype(np.float64), -1, 1)
    return np.degrees(np.arccos(c))


def _extrapolate(n1: npt.NDArray[np.float32], n2: npt.NDArray[np.float32],
                 d1: npt.NDArray[np.float64], d2: npt.NDArray[np.float64]
                 ) -> npt.NDArray[np.float64]:
    """Each side's normal carried on to the seam line (distance 0) along the line through its
    samples at distances ``d1 < d2``: a field that turns fast but continuously (a bevel at
    the seam) agrees there, a frame mismatch does not."""
    k = np.clip(d1 / np.maximum(d2 - d1, 1e-9), 0, 2)
    k[(d2 - d1) < 0.5] = 0  # the two samples are (nearly) the same distance in: no slope
    n = n1 + (n1 - n2) * k[:, None]
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)


def check_seams(m: MapData, g: Any, shaded: npt.NDArray[np.float32],
                o: ValidateOptions) -> Check:
    """Compare shaded normals just inside both sides of every smooth UV seam.

    The score: each side's normals ``seam_inset`` and three times that inside its chart,
    carried on to the seam line (:func:`_extrapolate`), then the angle between the sides.
    Reported with it: *across*, the angle between the two inner texels, and *own*, each side's
    turn between its two texels (the same distance in texels as across).
    """
    mesh, raster = g.mesh, g.raster
    pairs, ends_b, skip = seam_edges(mesh)
    skipped = "".join(f"; {v} {k} seam edges skipped" for k, v in skip.items() if v)
    if len(pairs) == 0:
        return info("seams", None, "no smooth, uncreased UV seams" + skipped, **skip)
    tri, uv = mesh.triangles, mesh.uvs.astype(np.float64)
    fa, ca, fb = pairs[:, 0], pairs[:, 1], pairs[:, 2]
    va0, va1 = tri[fa, ca], tri[fa, (ca + 1) % 3]
    vb0, vb1 = ends_b[:, 0], ends_b[:, 1]
    scale = np.array([raster.width, raster.height], np.float64)
    # Samples per edge: about one per texel along the longer of its two UV images, 2..64.
    longer = np.maximum(np.linalg.norm((uv[va1] - uv[va0]) * scale, axis=1),
                        np.linalg.norm((uv[vb1] - uv[vb0]) * scale, axis=1))
    e, t = _points(np.clip(np.ceil(longer), 2, 64).astype(np.int64))
    sample = _sampler(mesh, raster, e, t)
    inset = o.seam_inset
    (sa, da), (sb, db) = sample(fa, va0, va1, inset), sample(fb, vb0, vb1, inset)
    (sa2, da2), (sb2, db2) = sample(fa, va0, va1, 3 * inset), sample(fb, vb0, vb1, 3 * inset)
    use = (sa >= 0) & (sb >= 0) & (sa2 >= 0) & (sb2 >= 0)
    use[use] &= g.ok[sa[use]] & g.ok[sb[use]] & g.ok[sa2[use]] & g.ok[sb2[use]]
    if not use.any():
        return info("seams", None, "seam samples fell outside the covered texels",
                    edges=len(pairs))
    sa, sb, sa2, sb2 = sa[use], sb[use], sa2[use], sb2[use]
    across = _angle(shaded, sa, sb)
    own = (_angle(shaded, sa, sa2) + _angle(shaded, sb, sb2)) / 2
    ea = _extrapolate(shaded[sa], shaded[sa2], da[use], da2[use])
    eb = _extrapolate(shaded[sb], shaded[sb2], db[use], db2[use])
    excess = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", ea, eb), -1, 1)))
    off = excess > o.max_seam_deg
    flat_fail = m.failures.reshape(-1)
    flat_fail[raster.index[sa[off]]] |= FAIL_SEAM
    flat_fail[raster.index[sb[off]]] |= FAIL_SEAM
    return grade("seams", float(excess.mean()), warn=o.max_seam_deg, fail=o.fail_seam_deg,
                 strict=o.strict, nd=3,
                 message="mean angle (degrees, 0..180) between the two sides' shaded normals "
                         "carried to smooth UV seams" + skipped,
                 edges=len(pairs), samples=int(len(across)), across_mean=_r(across.mean(), 3),
                 own_mean=_r(own.mean(), 3), p95=_r(np.percentile(excess, 95), 3),
                 max=_r(excess.max(), 3), share_over=_r(float(off.mean())),
                 skipped=skip)
