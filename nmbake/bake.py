"""Bake a high-poly surface into a low-poly mesh's tangent frames, by ray casting.

For every texel a UV triangle of the low mesh touches, points on the low surface (one per
sub-sample) send a ray at the high surface; the high mesh's interpolated normal at the hit is
expressed in the low mesh's shading frame exactly as a MikkTSpace shader reconstructs it
(DESIGN.md): ``n_ts = normalize(M^-1 n_high)`` with ``M = [T B N]`` interpolated and not
renormalised, so that ``normalize(n.x T + n.y B + n.z N)`` in the shader gives back
``n_high``.

Ray casting is Embree's (embreex), on one BVH built once per bake, in texel order (coherent
rays), in batches spread over worker processes forked after the BVH is built. The per-sample
loops around it (ray set-up, shading, splatting, padding, coverage) are compiled
(:mod:`nmbake._bake_kernels`).
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import numpy.typing as npt

from nmbake.errors import InputError, OptionError
from nmbake.mesh import Mesh, smooth_normals
from nmbake.raster import Raster, rasterize, texel_coordinates

PROJECTIONS = ("averaged", "hard")
SPACES = ("tangent", "object")


@dataclasses.dataclass(frozen=True)
class BakeOptions:
    """Options of :func:`bake_normals`; each default is defined here, once.

    Attributes
    ----------
    width, height : int
        Map size (2048: the common size of a hero asset's normal map).
    samples : int
        Sub-samples per texel on a square grid (1, 4, 9, 16, ...); each is one ray. 1: the
        texel centre (and, for texels a triangle touches but whose centre it misses, the
        nearest point of that triangle).
    projection : str
        ``averaged`` (rays along the low mesh's normals averaged over vertices that share a
        position, so hard edges do not tear the cage) or ``hard`` (along face normals).
    extrusion : float or None
        How far outside the low surface rays start (world units). None: 2% of the low mesh's
        bounding-box diagonal, which covers typical high-to-low distances of game assets.
    max_front, max_rear : float or None
        Search distances in front of (outside) and behind the low surface; None: the
        extrusion for both.
    backfaces : bool
        Accept hits on back faces of the high mesh (off: such hits are stepped through).
    space : str
        ``tangent`` (the low mesh's frames) or ``object``.
    padding : int
        Texels filled outward from each chart (16: enough for 4 mip levels), each gutter texel
        from its nearest covered texel, so charts never bleed into each other.
    processes : int or None
        Worker processes for ray casting (None: all cores).
    batch : int
        Rays per Embree call: large batches amortise the call, and keep texel order.
    """

    width: int = 2048
    height: int = 2048
    samples: int = 1
    projection: str = "averaged"
    extrusion: float | None = None
    max_front: float | None = None
    max_rear: float | None = None
    backfaces: bool = False
    space: str = "tangent"
    padding: int = 16
    processes: int | None = None
    batch: int = 1 << 18


@dataclasses.dataclass(frozen=True)
class BakeResult:
    """What a bake produced.

    Attributes
    ----------
    normals : (H, W, 3) float32
        Unit normals (tangent space in the opengl sense, or object space); flat (0, 0, 1)
        where nothing was hit and in the gutter beyond the padding.
    covered : (H, W) bool
        Texels a UV triangle touches.
    missed : (H, W) bool
        Covered texels none of whose rays hit the high mesh.
    report : dict
    """

    normals: npt.NDArray[np.float32]
    covered: npt.NDArray[np.bool_]
    missed: npt.NDArray[np.bool_]
    report: dict[str, Any]


def _check(o: BakeOptions) -> int:
    if o.width < 1 or o.height < 1:
        raise OptionError("--size/--width/--height must be at least 1 texel")
    n = round(math.sqrt(o.samples))
    if o.samples < 1 or n * n != o.samples:
        raise OptionError(f"--samples {o.samples}: use a square number (1, 4, 9, 16, 25)")
    if o.projection not in PROJECTIONS:
        raise OptionError(f"--projection must be one of {', '.join(PROJECTIONS)}")
    if o.space not in SPACES:
        raise OptionError(f"--space must be one of {', '.join(SPACES)}")
    for name, v in (("--extrusion", o.extrusion), ("--max-distance", o.max_front),
                    ("--max-distance", o.max_rear)):
        if v is not None and not (v >= 0 and math.isfinite(v)):
            raise OptionError(f"{name} must be a finite distance >= 0")
    if o.padding < 0:
        raise OptionError("--padding must be >= 0")
    return n


# ---------------------------------------------------------------------------------------------
# Where to sample: sub-sample centres inside triangles, plus conservative coverage.


def _touched_texels(
    uvs: npt.NDArray[np.float32],
    triangles: npt.NDArray[np.int64],
    width: int,
    height: int,
    skip: npt.NDArray[np.bool_],
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64], npt.NDArray[np.float32]]:
    """Texels a triangle's area overlaps although their sample points lie outside it.

    Per triangle and texel row, the columns whose squares overlap the triangle (its x-extent
    within the row's strip) minus those whose centres lie strictly inside it (its extent on
    the row's centre line): only a few texels at each end of each row, so the cost follows
    the charts' outlines, not their areas. Texels in ``skip`` (already sampled) are dropped;
    each remaining texel takes the point of the triangle nearest its centre, from the nearest
    triangle (ties: the lowest index), so thin charts get no holes.

    Returns flat texel index, triangle and barycentrics (N, 3), one row per texel.
    """
    from nmbake import _bake_kernels as k

    xy = texel_coordinates(uvs, width, height)  # texel centres at integers
    tex, fc = k.touched_candidates(xy, np.ascontiguousarray(triangles, np.int64), width,
                                   height, skip)
    p = xy[triangles]  # (F, 3, 2)
    if not len(tex):
        e = np.empty(0, np.int64)
        return e, e.copy(), np.empty((0, 3), np.float32)
    c = np.stack([tex % width, tex // width], axis=1).astype(np.float64)
    q, bary = _closest_point(c, p[fc])
    dist = ((q - c) ** 2).sum(axis=1)
    order = np.lexsort((fc, dist, tex))
    head = np.ones(len(order), bool)
    head[1:] = tex[order][1:] != tex[order][:-1]
    pick = order[head]
    return tex[pick], fc[pick], bary[pick].astype(np.float32)


def _closest_point(
    c: npt.NDArray[np.float64], tp: npt.NDArray[np.float64]
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Nearest point of each 2-D triangle ``tp`` (M, 3, 2) to ``c`` (M, 2), and its weights."""
    a, b, cc = tp[:, 0], tp[:, 1], tp[:, 2]
    v0, v1, v2 = b - a, cc - a, c - a
    d00 = (v0 * v0).sum(1)
    d01 = (v0 * v1).sum(1)
    d11 = (v1 * v1).sum(1)
    d20 = (v2 * v0).sum(1)
    d21 = (v2 * v1).sum(1)
    den = d00 * d11 - d01 * d01
    wb = (d11 * d20 - d01 * d21) / den
    wc = (d00 * d21 - d01 * d20) / den
    bary = np.stack([1 - wb - wc, wb, wc], axis=1)
    best = a + wb[:, None] * v0 + wc[:, None] * v1
    outside = (bary < 0).any(axis=1)
    if outside.any():
        o = np.flatnonzero(outside)
        best_d = np.full(len(o), np.inf)
        best_q = np.zeros((len(o), 2))
        best_b = np.zeros((len(o), 3))
        for i, j in ((0, 1), (1, 2), (2, 0)):
            s, e = tp[o, i], tp[o, j]
            d = e - s
            t = np.clip(((c[o] - s) * d).sum(1) / np.maximum((d * d).sum(1), 1e-300), 0, 1)
            q = s + t[:, None] * d
            dist = ((q - c[o]) ** 2).sum(1)
            better = dist < best_d
            best_d[better] = dist[better]
            best_q[better] = q[better]
            bb = np.zeros((len(o), 3))
            bb[:, i] = 1 - t
            bb[:, j] = t
            best_b[better] = bb[better]
        best[o] = best_q
        bary[o] = best_b
    return best, bary


def sample_points(
    uvs: npt.NDArray[np.float32],
    triangles: npt.NDArray[np.int64],
    width: int,
    height: int,
    *,
    samples: int = 1,
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64], npt.NDArray[np.float32], Raster]:
    """Where to cast rays: per texel, the sub-sample centres its UV triangles contain.

    Sub-samples sit on an ``n x n`` grid inside each texel (``samples = n * n``; n = 1 is the
    centre), assigned by the rasteriser's exact top-left rule. A texel that a triangle touches
    but none of whose sub-samples falls inside any triangle gets one sample at the nearest
    point of the nearest triangle (conservative coverage).

    Returns
    -------
    texel : (S,) int64
        Flat index ``row * width + col`` of the texel each sample belongs to (sub-sample
        raster order, then the conservative samples; with ``samples=1`` each texel once).
    triangle : (S,) int64
    bary : (S, 3) float32
    fine : Raster
        The sub-sample raster (its coverage shows UV overlaps).
    """
    n = round(math.sqrt(samples))
    fine = rasterize(uvs, triangles, width * n, height * n)
    texel = fine.index if n == 1 else (fine.rows // n) * width + fine.cols // n
    covered = np.zeros(width * height, bool)
    covered[texel] = True
    t_tex, t_tri, t_bary = _touched_texels(uvs, triangles, width, height, covered)
    # Not sorted by texel: the raster's row-major order keeps neighbouring rays together (the
    # few conservative samples follow), and every consumer scatters by texel index.
    return (np.concatenate([texel, t_tex]), np.concatenate([fine.triangle, t_tri]),
            np.concatenate([fine.bary, t_bary]), fine)


# ---------------------------------------------------------------------------------------------
# Ray casting.

def _build_scene(positions: npt.NDArray[np.float32], triangles: npt.NDArray[np.int64]) -> Any:
    from embreex.mesh_construction import TriangleMesh
    from embreex.rtcore_scene import EmbreeScene

    scene = EmbreeScene()
    TriangleMesh(scene, np.ascontiguousarray(positions, np.float32),
                 np.ascontiguousarray(triangles, np.int32))
    return scene


def _shared(n: int, dtype: Any) -> npt.NDArray[Any]:
    import mmap

    size = max(1, n * np.dtype(dtype).itemsize)
    return np.frombuffer(mmap.mmap(-1, size), dtype=dtype, count=n)


# ---------------------------------------------------------------------------------------------
# The bake, chunk by chunk: interpolate, cast, step through back faces, shade; each chunk in
# whichever worker takes it, writing its normals into shared memory.

_JOB: dict[str, Any] = {}


def _bake_chunk(span: tuple[int, int]) -> tuple[int, int, int, float]:
    """Bake samples ``a..b`` of the job into ``out_vec`` / ``out_hit``; returns (rays cast,
    back faces stepped through, samples done, seconds inside Embree)."""
    from nmbake import _bake_kernels as k

    a, b = span
    j = _JOB
    tri, bary = j["tri"][a:b], j["bary"][a:b]
    org = np.empty((b - a, 3), np.float32)
    drs = np.empty((b - a, 3), np.float32)
    tmax = np.empty(b - a, np.float32)
    k.ray_inputs(j["table"], j["low_tri"], tri, bary, j["mode"], j["front"], j["rear"],
                 j["face_n"], org, drs, tmax)
    t_ray = time.perf_counter()
    # Embree's tfar is the search length (it culls the BVH beyond it); embreex writes the hit
    # distances into that array, so give it a copy.
    r = j["scene"].run(org, drs, dists=tmax.copy(), output=1)
    t_ray = time.perf_counter() - t_ray
    prim, u, v, t, ng = r["primID"], r["u"], r["v"], r["tfar"], r["Ng"]
    rays, stepped = b - a, 0
    if not j["backfaces"]:
        # Step through back faces of the high mesh (a few times), unless they are wanted.
        # Embree's Ng is cross(v1 - v0, v2 - v0): outward for counter-clockwise triangles.
        for _ in range(4):
            back = k.back_faces(prim, t, tmax, ng, drs)
            if not len(back):
                break
            o2 = org[back] + (t[back] + j["eps"])[:, None] * drs[back]
            t_back = time.perf_counter()
            r2 = j["scene"].run(np.ascontiguousarray(o2, np.float32), drs[back], output=1)
            t_ray += time.perf_counter() - t_back
            prim[back], u[back], v[back], ng[back] = r2["primID"], r2["u"], r2["v"], r2["Ng"]
            t[back] = np.where(r2["primID"] >= 0, t[back] + j["eps"] + r2["tfar"],
                               np.float32(np.inf))
            stepped += len(back)
            rays += len(back)
    k.shade(j["table"], j["low_tri"], tri, bary, j["high_n"], j["high_tri"], prim, u, v, t, tmax,
            j["tangent"], j["out_vec"], j["out_hit"], a)
    return rays, stepped, b - a, t_ray


# ---------------------------------------------------------------------------------------------
# The bake.


def averaged_normals(positions: npt.NDArray[np.float32],
                     normals: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
    """Per vertex, the mean of the normals of every vertex at exactly the same position.

    Rays along these stay continuous across hard edges and UV seams (the cage is closed).
    """
    _, inv = np.unique(positions, axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    acc = np.zeros((int(inv.max()) + 1, 3), np.float64)
    np.add.at(acc, inv, normals.astype(np.float64))
    out = acc[inv]
    length = np.linalg.norm(out, axis=1, keepdims=True)
    return np.where(length > 0, out / np.maximum(length, 1e-300), normals).astype(np.float32)


def _interp32(table: npt.NDArray[np.float32], triangles: npt.NDArray[np.int64],
              tri: npt.NDArray[np.int64], bary: npt.NDArray[np.float32]
              ) -> npt.NDArray[np.float32]:
    """Per-vertex columns ``table`` (V, C) interpolated at (triangle, barycentrics) samples,
    by the same compiled rule as the bake's own samples. Returns (C, N) float32."""
    from nmbake import _bake_kernels as k

    out = np.empty((np.shape(table)[1], len(tri)), np.float32)
    k.interpolate(np.ascontiguousarray(table, np.float32),
                  np.ascontiguousarray(triangles, np.int64), np.ascontiguousarray(tri, np.int64),
                  np.ascontiguousarray(bary, np.float32), out)
    return out


def _unit(v: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    length = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.maximum(length, 1e-300)


def to_tangent_space(n: npt.NDArray[np.float32], t: npt.NDArray[np.float32],
                     w: npt.NDArray[np.float32], nn: npt.NDArray[np.float32]
                     ) -> npt.NDArray[np.float32]:
    """Normals in the frame a MikkTSpace shader builds from interpolated ``t``, ``w``, ``nn``.

    All (3, N) (``w``: (N,)), float32. ``B = sign(w) cross(nn, t)`` and ``M = [t B nn]``
    (interpolated, not renormalised); the result ``normalize(M^-1 n)`` is the exact inverse of
    the shader's ``normalize(x t + y B + z nn)``. Columns whose frame is singular get
    (0, 0, 1).

    >>> e = np.eye(3, dtype=np.float32)
    >>> r = to_tangent_space(np.array([[0.0], [0.6], [0.8]], np.float32), e[:, :1],
    ...                      np.ones(1, np.float32), e[:, 2:])
    >>> [round(float(x), 6) for x in r[:, 0]]
    [0.0, 0.6, 0.8]
    """
    from nmbake import _bake_kernels as k

    f32 = np.float32
    out = np.empty((3, n.shape[1]), f32)
    k.to_tangent(np.asarray(n, f32), np.asarray(t, f32), np.asarray(w, f32),
                 np.asarray(nn, f32), out)
    return out


def bake_normals(
    low: Mesh,
    high: Mesh,
    *,
    options: BakeOptions = BakeOptions(),  # noqa: B008 - frozen, never mutated
    cage: Mesh | None = None,
    progress: Callable[[int], None] | None = None,
) -> BakeResult:
    """Bake ``high``'s normals into ``low``'s UV layout.

    Parameters
    ----------
    low : Mesh
        With ``uvs`` and ``normals``; ``tangents`` (V, 4) for tangent space.
    high : Mesh
        Its normals (smooth ones when the file had none) are what the map records.
    options : BakeOptions
    cage : Mesh, optional
        The low mesh's topology pushed out by hand: rays run from the cage to the low surface.
    progress : callable, optional
        Called with the number of rays finished.
    """
    o = options
    _check(o)
    if low.uvs is None:
        raise InputError("the low mesh has no UVs; run `nmbake unwrap LOW tangents bake ...`")
    if low.normals is None:
        raise InputError("the low mesh has no normals")
    if o.space == "tangent" and low.tangents is None:
        raise InputError("the low mesh has no tangents; run `nmbake tangents` before `bake`")
    if cage is not None and (cage.positions.shape != low.positions.shape or
                             not np.array_equal(cage.triangles, low.triangles)):
        raise InputError("the cage must have the low mesh's topology (same vertices and "
                         "triangles); export it from the low mesh")
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    W, H = o.width, o.height
    texel, tri, bary, fine = sample_points(low.uvs, low.triangles, W, H, samples=o.samples)
    timings["raster_seconds"] = time.perf_counter() - t0

    t1 = time.perf_counter()
    diag = float(np.linalg.norm(low.positions.max(0) - low.positions.min(0)))
    extrusion = o.extrusion if o.extrusion is not None else 0.02 * diag
    front = o.max_front if o.max_front is not None else extrusion
    rear = o.max_rear if o.max_rear is not None else extrusion
    # Everything interpolated per sample comes from one table of per-vertex columns:
    # position, normal, ray source (cage position or averaged normal), tangent xyz and w.
    cols = [low.positions, low.normals]
    if cage is not None:
        cols.append(cage.positions)
    elif o.projection == "averaged":
        cols.append(averaged_normals(low.positions, low.normals))
    if o.space == "tangent" and low.tangents is not None:
        cols.append(low.tangents)
    table = np.ascontiguousarray(np.concatenate(cols, axis=1), dtype=np.float32)
    face_n = None
    if cage is None and o.projection == "hard":
        p = low.positions[low.triangles].astype(np.float64)
        face_n = _unit(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])).astype(np.float32)
    scene = _build_scene(high.positions, high.triangles)
    hn = high.normals if high.normals is not None else smooth_normals(high.positions,
                                                                       high.triangles)
    n = len(texel)
    procs = o.processes or os.cpu_count() or 1
    spans = [(i, min(i + o.batch, n)) for i in range(0, n, o.batch)]
    parallel = procs > 1 and len(spans) > 1 and hasattr(os, "fork")
    alloc = _shared if parallel else (lambda k, dt: np.empty(k, dt))
    out_vec = alloc(3 * n, np.float32).reshape(3, n)
    out_hit = alloc(n, np.bool_)
    from nmbake import _bake_kernels as k

    mode = k.CAGE if cage is not None else k.HARD if face_n is not None else k.AVERAGED
    _JOB.update(
        scene=scene, table=table, low_tri=np.ascontiguousarray(low.triangles, np.int64),
        tri=tri, bary=bary, mode=mode,
        face_n=face_n if face_n is not None else np.zeros((1, 3), np.float32),
        tangent=o.space == "tangent", front=np.float32(front),
        rear=np.float32(rear), backfaces=o.backfaces,
        eps=np.float32(1e-5 * max(diag, 1e-12)),
        high_tri=np.ascontiguousarray(high.triangles, np.int64),
        high_n=np.ascontiguousarray(hn, np.float32), out_vec=out_vec, out_hit=out_hit)
    if parallel:
        _bake_chunk((0, 1))  # compile (or load) the kernels once, before the workers fork
    timings["setup_seconds"] = time.perf_counter() - t1
    t3 = time.perf_counter()
    rays = stepped = 0
    embree_seconds = 0.0
    try:
        if parallel:
            import multiprocessing as mp

            with mp.get_context("fork").Pool(procs) as pool:
                for r, st, done, te in pool.imap_unordered(_bake_chunk, spans):
                    rays, stepped, embree_seconds = rays + r, stepped + st, embree_seconds + te
                    if progress:
                        progress(done)
        else:
            for span in spans:
                r, st, done, te = _bake_chunk(span)
                rays, stepped, embree_seconds = rays + r, stepped + st, embree_seconds + te
                if progress:
                    progress(done)
    finally:
        _JOB.clear()
    timings["trace_seconds"] = time.perf_counter() - t3  # interpolate, cast, shade

    t4 = time.perf_counter()
    covered = np.zeros(W * H, bool)
    covered[texel] = True
    hit_tex = np.zeros(W * H, bool)
    hit_tex[texel[out_hit]] = True
    missed = covered & ~hit_tex
    acc = np.zeros((W * H, 3), np.float32)
    k.splat(texel, out_hit, out_vec, acc)  # the workers are done: read their output in place
    if o.space == "object" and missed.any():
        # An object-space miss keeps the low surface's own normal (tangent space: flat).
        miss = np.flatnonzero(missed[texel])
        nrm = _interp32(table[:, 3:6], low.triangles, tri[miss], bary[miss])
        for c in range(3):
            acc[:, c] += np.bincount(texel[miss], weights=nrm[c], minlength=W * H)
    k.normalise_or_flat(acc)  # gutter and misses: flat
    img = acc.reshape(H, W, 3)
    if o.padding:
        img = _pad(img, covered.reshape(H, W), o.padding)
    timings["shade_seconds"] = time.perf_counter() - t4
    report = {
        "size": [W, H],
        "samples": o.samples,
        "projection": "cage" if cage is not None else o.projection,
        "space": o.space,
        "extrusion": extrusion,
        "max_front": front,
        "max_rear": rear,
        "padding": o.padding,
        "texels_covered": int(covered.sum()),
        "texels_conservative": int(len(texel) - fine.n_covered),
        "texels_missed": int(missed.sum()),
        "uv_overlap_subsamples": int((fine.coverage > 1).sum()),
        "rays": int(rays),
        "backface_steps": int(stepped),
        "processes": procs,
        "high_triangles": high.n_triangles,
        "low_triangles": low.n_triangles,
        **{k: round(v, 4) for k, v in timings.items()},
    }
    # Embree's own time, summed over workers: rays per second per busy core.
    report["embree_seconds"] = round(embree_seconds, 4)
    report["rays_per_second_per_core"] = rays / max(embree_seconds, 1e-9)
    return BakeResult(normals=img, covered=covered.reshape(H, W),
                      missed=missed.reshape(H, W), report=report)


def _pad(img: npt.NDArray[np.float32], covered: npt.NDArray[np.bool_],
         padding: int) -> npt.NDArray[np.float32]:
    """Fill gutter texels within ``padding`` of a chart from their nearest covered texel, in
    place.

    Chessboard distance: "padding texels" is a square reach. Each gutter texel copies a
    covered texel at the least distance, so a texel between two charts takes the nearer one.
    """
    if covered.all() or not covered.any():
        return img
    from nmbake import _bake_kernels as k

    k.pad_chessboard(img, np.ascontiguousarray(covered), padding)
    return img


# ---------------------------------------------------------------------------------------------
# Displacement: a height map on a mesh, as the displaced surface would bake.


def displacement_normals(
    gradients: tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]],
    heights: npt.NDArray[np.float32],
    low: Mesh,
    *,
    height_range: float,
    padding: int = BakeOptions.padding,
) -> BakeResult:
    """Tangent-space normals of the surface ``P + h n`` displaced along the mesh's normals.

    Parameters
    ----------
    gradients : (dh/dcol, dh/drow), each (H, W) float32
        Slopes of the 0..1 heights per texel, from any height2normal filter.
    heights : (H, W) float32
        The 0..1 heights themselves (the displacement moves points along a curved normal
        field, so the height, not only its slope, bends the surface).
    low : Mesh
        With ``uvs``, ``normals`` and ``tangents``.
    height_range : float
        World units of the full 0..1 height range.
    padding : int

    Notes
    -----
    Per texel, with ``n`` the unit interpolated normal and ``d/du``, ``d/dv`` taken on the
    triangle through its UV mapping: ``S_u = P_u + h_u n + h n_u``, ``S_v = P_v + h_v n + h n_v``
    and the displaced normal ``S_u x S_v`` (turned to ``n``'s side), expressed in the shader's
    frame exactly as :func:`bake_normals` does. The UV stretch of the mesh enters through
    ``P_u``, ``P_v``: the same height map is steeper where a texel covers less surface.
    """
    gx, gy = gradients
    H, W = gx.shape
    if low.uvs is None or low.normals is None or low.tangents is None:
        raise InputError("the mesh needs UVs, normals and tangents (run `nmbake tangents`)")
    texel, tri, bary, _ = sample_points(low.uvs, low.triangles, W, H)
    # Per triangle: d/du and d/dv of position and normal through the UV mapping.
    c = low.triangles
    uv = low.uvs.astype(np.float64)[c]
    du1, du2 = uv[:, 1, 0] - uv[:, 0, 0], uv[:, 2, 0] - uv[:, 0, 0]
    dv1, dv2 = uv[:, 1, 1] - uv[:, 0, 1], uv[:, 2, 1] - uv[:, 0, 1]
    det = du1 * dv2 - du2 * dv1
    ok = np.abs(det) > 1e-30
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)

    def d_uv(values: npt.NDArray[Any]) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        v = np.asarray(values, np.float64)[c]
        e1, e2 = v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]
        return ((e1 * dv2[:, None] - e2 * dv1[:, None]) * inv[:, None],
                (e2 * du1[:, None] - e1 * du2[:, None]) * inv[:, None])

    p_u, p_v = d_uv(low.positions)
    n_u, n_v = d_uv(low.normals)
    table = np.concatenate([low.normals, low.tangents], axis=1).astype(np.float32)
    vals = _interp32(table, low.triangles, tri, bary).astype(np.float64)  # (7, N)
    nrm = vals[0:3].T
    length = np.linalg.norm(nrm, axis=1, keepdims=True)
    nhat = nrm / np.maximum(length, 1e-30)
    # derivative of the unit normal: the tangential part of dN, over |N|
    nu, nv = n_u[tri], n_v[tri]
    nu = (nu - (nu * nhat).sum(1, keepdims=True) * nhat) / np.maximum(length, 1e-30)
    nv = (nv - (nv * nhat).sum(1, keepdims=True) * nhat) / np.maximum(length, 1e-30)
    h = heights.reshape(-1)[texel].astype(np.float64)[:, None] * height_range
    hu = gx.reshape(-1)[texel].astype(np.float64)[:, None] * (height_range * W)
    hv = -gy.reshape(-1)[texel].astype(np.float64)[:, None] * (height_range * H)
    s_u = p_u[tri] + hu * nhat + h * nu
    s_v = p_v[tri] + hv * nhat + h * nv
    nd = np.cross(s_u, s_v)
    nd *= np.where((nd * nhat).sum(1) < 0, -1.0, 1.0)[:, None]  # mirrored UVs flip the cross
    bad = ~ok[tri] | ~np.isfinite(nd).all(axis=1)
    nd[bad] = nhat[bad]
    vec = to_tangent_space(nd.T.astype(np.float32), vals[3:6].astype(np.float32),
                           vals[6].astype(np.float32), vals[0:3].astype(np.float32))
    img = np.zeros((W * H, 3), np.float32)
    img[:, 2] = 1
    img[texel] = vec.T
    covered = np.zeros(W * H, bool)
    covered[texel] = True
    out = img.reshape(H, W, 3)
    if padding:
        out = _pad(out, covered.reshape(H, W), padding)
    report = {"size": [W, H], "texels_covered": int(covered.sum()),
              "degenerate_uv_texels": int(bad.sum()), "height_range": height_range,
              "padding": padding}
    return BakeResult(normals=out, covered=covered.reshape(H, W),
                      missed=np.zeros((H, W), bool), report=report)
