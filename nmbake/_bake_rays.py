"""The bake's ray casting: the high surface as Embree scenes, parts paired by name, and the
samples cast on threads that share those scenes.

The high mesh is held once, as the bake needs it: float32 positions (Embree's padded copy)
and int32 triangles (shared with Embree) and float32 normals for shading; the mesh read from
the file is dropped before the BVH is built. Each batch is cast and shaded in one compiled
``nogil`` loop that calls Embree directly (:mod:`nmbake._embree`), so threads cast batches
of one scene side by side: the BVH is built once and nothing is forked. Without that library,
embreex casts (its ``run`` releases the GIL too) and the compiled loops shade around it.
"""

from __future__ import annotations

import collections
import dataclasses
import os
import re
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np
import numpy.typing as npt

from nmbake.errors import InputError
from nmbake.mesh import Mesh, part_name, smooth_normals, to_world

MATCHES = ("none", "name")

_SIDE = re.compile(r"[\s._-]+(low|high)$", re.IGNORECASE)
# The suffixes bakers pair parts by (Substance's "by mesh name", Marmoset's groups):
# "crate_low" / "crate_high", also with ".", "-" or a space before the side.


def match_key(name: str) -> str:
    """The name two parts are paired by: lower case, without a ``_low``/``_high`` suffix.

    >>> match_key("Crate_Low"), match_key("crate.high"), match_key("crate-low"), match_key("lid")
    ('crate', 'crate', 'crate', 'lid')
    """
    return _SIDE.sub("", name.strip()).lower()


def part_ranges(mesh: Mesh) -> list[tuple[int, int, int, int]]:
    """``(first vertex, vertices, first triangle, triangles)`` of each part (one for a mesh
    without ``parts``)."""
    if not mesh.parts:
        return [(0, mesh.n_vertices, 0, mesh.n_triangles)]
    out, v0, t0 = [], 0, 0
    for nv, nt in mesh.parts:
        out.append((v0, nv, t0, nt))
        v0, t0 = v0 + nv, t0 + nt
    return out


def part_labels(mesh: Mesh) -> list[str]:
    """The name of every part of ``mesh`` (``part<i>`` where the file names none)."""
    return [part_name(mesh, i) for i in range(len(part_ranges(mesh)))]


@dataclasses.dataclass(frozen=True, eq=False)
class HighSurface:
    """The high mesh as the bake uses it.

    Attributes
    ----------
    scenes : tuple
        Embree scenes, BVH built: one for the whole mesh, or one per match key.
    prim_maps : tuple of (P,) int64 or None
        Per scene, the row of ``triangles`` of each of its primitives (None: the same row).
    keys : tuple of str
        Per scene, its match key (``""`` without matching).
    triangles : (F, 3) int32
    normals : (V, 3) float32
        The file's normals, or smooth ones where it had none.
    bbox : (2, 3) float64
        World-space minimum and maximum corner.
    part_names : tuple of str
    seconds : float
        Building the scenes: Embree's upload and BVH.
    """

    scenes: tuple[Any, ...]
    prim_maps: tuple[npt.NDArray[np.int64] | None, ...]
    keys: tuple[str, ...]
    triangles: npt.NDArray[np.int32]
    normals: npt.NDArray[np.float32]
    bbox: npt.NDArray[np.float64]
    part_names: tuple[str, ...]
    seconds: float

    @property
    def n_triangles(self) -> int:
        """Triangles of the high mesh."""
        return int(len(self.triangles))


def build_scene(positions: npt.NDArray[np.float32], triangles: npt.NDArray[Any]) -> Any:
    """An embreex scene of one triangle mesh, its BVH built (Embree builds it at the first
    query; one ray here makes that happen now, in the caller's thread)."""
    from embreex.mesh_construction import TriangleMesh
    from embreex.rtcore_scene import EmbreeScene

    scene = EmbreeScene()
    TriangleMesh(scene, np.ascontiguousarray(positions, np.float32),
                 np.ascontiguousarray(triangles, np.int32))
    one = np.zeros((1, 3), np.float32)
    scene.run(one, one + np.float32(1), output=1)
    return scene


def _scene(positions: npt.NDArray[np.float32], triangles: npt.NDArray[np.int32],
           backend: str) -> Any:
    """Embree called directly over these arrays (:mod:`nmbake._embree`), else embreex (also
    where the direct scene fails for another reason than memory)."""
    from nmbake import _embree

    if backend != "embreex" and _embree.library() is not None:
        try:
            return _embree.Scene(positions, triangles)
        except MemoryError as exc:
            raise InputError(f"the high mesh ({len(triangles)} triangles) does not fit in "
                             f"memory ({exc}); decimate it or bake it in parts") from None
        except RuntimeError:
            pass
    return build_scene(positions, triangles)


class Cancelled(Exception):
    """Raised by :func:`prepare_high` in its thread once the bake no longer wants it."""


def _stop_if(cancel: threading.Event | None) -> None:
    if cancel is not None and cancel.is_set():
        raise Cancelled


def prepare_high(high: Mesh, *, match: str = "none", backend: str = "auto",
                 cancel: threading.Event | None = None) -> HighSurface:
    """The high mesh in world space as Embree scenes: one, or one per match key.

    ``backend``: ``auto`` (Embree directly where its library loads, else embreex) or
    ``embreex``; both give the same hits. ``cancel``: once set (the low side failed), the
    work stops before its next step (the BVH build among them) with :class:`Cancelled`.
    """
    t0 = time.perf_counter()
    high = to_world(high)
    _stop_if(cancel)
    if high.n_vertices >= 2**31 or high.n_triangles >= 2**31:
        raise InputError("the high mesh has more than 2**31 vertices or triangles; split it")
    tri = np.ascontiguousarray(high.triangles, np.int32)
    nrm = np.ascontiguousarray(high.normals if high.normals is not None else
                               smooth_normals(high.positions, high.triangles), np.float32)
    names = tuple(part_labels(high))
    ranges = part_ranges(high)
    pos = high.positions
    from nmbake import _bake_kernels as k

    bbox = k.bounds(pos)  # one pass (numpy's two axis-0 reductions: 0.08 s at 2M vertices)
    # Only what the bake needs stays: the mesh (its int64 triangles, uvs, ...) goes before the
    # BVH is built, where the caller holds no other reference to it.
    del high
    _stop_if(cancel)
    if match == "none":
        scenes: list[Any] = [_scene(pos, tri, backend)]
        maps: list[npt.NDArray[np.int64] | None] = [None]
        keys = [""]
    else:
        scenes, maps, keys = [], [], []
        for key in dict.fromkeys(match_key(n) for n in names):
            _stop_if(cancel)
            pick = [r for r, n in zip(ranges, names, strict=True) if match_key(n) == key]
            sub_pos = np.concatenate([pos[v0:v0 + nv] for v0, nv, _, _ in pick])
            offs = np.cumsum([0] + [nv for _, nv, _, _ in pick])[:-1]
            sub = np.concatenate([tri[t0_:t0_ + nt] - (v0 - o)
                                  for (v0, _, t0_, nt), o in zip(pick, offs, strict=True)])
            scenes.append(_scene(sub_pos, np.ascontiguousarray(sub, np.int32), backend))
            maps.append(np.concatenate([np.arange(t0_, t0_ + nt) for _, _, t0_, nt in pick]))
            keys.append(key)
    del pos  # Embree holds its own (padded) copy
    return HighSurface(scenes=tuple(scenes), prim_maps=tuple(maps), keys=tuple(keys),
                       triangles=tri, normals=nrm, bbox=bbox, part_names=names,
                       seconds=time.perf_counter() - t0)


def pair_parts(low_names: list[str], high: HighSurface, *, low_label: str, high_label: str
               ) -> tuple[list[int], list[str], list[str]]:
    """Per low part, the index of its high scene (-1: no partner); and the low and high parts
    without a partner. No pair at all is an error naming the parts of each side."""
    index = {k: i for i, k in enumerate(high.keys)}
    scene_of = [index.get(match_key(n), -1) for n in low_names]
    lonely_low = [n for n, s in zip(low_names, scene_of, strict=True) if s < 0]
    used = {match_key(n) for n in low_names}
    lonely_high = [n for n in high.part_names if match_key(n) not in used]
    if all(s < 0 for s in scene_of):
        raise InputError(
            f"--match name: no part of {low_label} has a partner in {high_label} (low parts: "
            f"{', '.join(low_names)}; high parts: {', '.join(high.part_names)}); name them "
            "alike (crate_low / crate_high, or equal names), or bake without --match")
    return scene_of, lonely_low, lonely_high


# ---------------------------------------------------------------------------------------------
# Casting: interpolate, cast, step through back faces, shade; a batch per task.

_NO_MAP = np.zeros(0, np.int64)


@dataclasses.dataclass(frozen=True, eq=False)
class RayJob:
    """What every batch reads: the samples and the low mesh's per-vertex table (see
    :mod:`nmbake._bake_kernels`), and the ray rules."""

    table: npt.NDArray[np.float32]
    low_tri: npt.NDArray[np.int64]
    texel: npt.NDArray[np.int64]
    tri: npt.NDArray[np.int64]
    bary: npt.NDArray[np.float32]
    mode: int
    face_n: npt.NDArray[np.float32]
    front: float
    rear: float
    eps: float
    tangent: bool
    backfaces: bool
    acc: npt.NDArray[np.float32]
    """(T, 3): the map's sums, into which each normal is added."""
    direct: bool
    """Whether the casting loop adds each normal into ``acc`` itself (one sample a texel,
    Embree called directly: threads never share a texel); else :func:`cast_all` splats the
    batch's vectors."""


def _cast_batch(job: RayJob, high: HighSurface, span: tuple[int, int, int],
                out_hit: npt.NDArray[np.uint8]
                ) -> tuple[int, int, float, npt.NDArray[np.float32] | None]:
    """Bake samples ``a..b`` against scene ``g``: hits into ``out_hit``, normals into the map
    (``job.direct``) or into the batch's own vectors (3, b - a), returned for
    :func:`cast_all` to splat. Returns (rays cast, back faces stepped through, seconds from
    the rays' set-up to the shaded normals, vectors or None): one span on both paths."""
    from nmbake import _bake_kernels as k

    a, b, g = span
    scene = high.scenes[g]
    pm = high.prim_maps[g]
    vec = None if job.direct else np.empty((3, b - a), np.float32)
    if hasattr(scene, "intersect"):  # Embree directly: the whole batch in one compiled loop
        t0 = time.perf_counter()
        rays, stepped = k.cast_shade(
            scene.intersect, scene.handle, job.table, job.low_tri, job.tri, job.bary, job.mode,
            np.float32(job.front), np.float32(job.rear), job.face_n, high.normals,
            high.triangles, _NO_MAP if pm is None else pm, job.tangent, job.backfaces,
            np.float32(job.eps), _NO_VEC if vec is None else vec, out_hit, a, b, job.texel,
            job.acc if job.direct else _NO_ACC)
        return rays, stepped, time.perf_counter() - t0, vec
    assert vec is not None  # embreex: never direct
    t0 = time.perf_counter()
    tri, bary = job.tri[a:b], job.bary[a:b]
    org = np.empty((b - a, 3), np.float32)
    drs = np.empty((b - a, 3), np.float32)
    tmax = np.empty(b - a, np.float32)
    k.ray_inputs(job.table, job.low_tri, tri, bary, job.mode, np.float32(job.front),
                 np.float32(job.rear), job.face_n, org, drs, tmax)
    prim, u, v, t, rays, stepped = _embreex_cast(scene, org, drs, tmax, job)
    if pm is not None:  # the scene's own primitive numbers -> rows of the high mesh
        prim = np.where(prim >= 0, pm[np.maximum(prim, 0)], -1)
    k.shade(job.table, job.low_tri, tri, bary, high.normals, high.triangles, prim, u, v, t,
            tmax, job.tangent, vec, out_hit[a:b])
    return rays, stepped, time.perf_counter() - t0, vec


def _embreex_cast(scene: Any, org: npt.NDArray[np.float32], drs: npt.NDArray[np.float32],
                  tmax: npt.NDArray[np.float32], job: RayJob) -> tuple[Any, ...]:
    """embreex's hits of a batch, back faces stepped through (a few times) unless wanted:
    (prim, u, v, t, rays cast, steps)."""
    from nmbake import _bake_kernels as k

    # Embree's tfar is the search length (it culls the BVH beyond it); embreex writes the hit
    # distances into that array, so give it a copy.
    r = scene.run(org, drs, dists=tmax.copy(), output=1)
    prim, u, v, t, ng = r["primID"], r["u"], r["v"], r["tfar"], r["Ng"]
    rays, stepped, eps = len(org), 0, np.float32(job.eps)
    if not job.backfaces:
        # Embree's Ng is cross(v1 - v0, v2 - v0): outward for counter-clockwise triangles.
        for _ in range(4):
            back = k.back_faces(prim, t, tmax, ng, drs)
            if not len(back):
                break
            o2 = org[back] + (t[back] + eps)[:, None] * drs[back]
            r2 = scene.run(np.ascontiguousarray(o2, np.float32), drs[back], output=1)
            prim[back], u[back], v[back], ng[back] = r2["primID"], r2["u"], r2["v"], r2["Ng"]
            t[back] = np.where(r2["primID"] >= 0, t[back] + eps + r2["tfar"],
                               np.float32(np.inf))
            stepped += len(back)
            rays += len(back)
    return prim, u, v, t, rays, stepped


_NO_VEC = np.zeros((3, 0), np.float32)
_NO_ACC = np.zeros((0, 3), np.float32)

Task = tuple[RayJob, npt.NDArray[np.uint8], tuple[int, int, int]]
"""A batch: its samples' job, their hits (the whole run's array), and the span
``(a, b, scene)``."""


def cast_all(high: HighSurface, tasks: list[Task], *, threads: int | None,
             progress: Callable[[int], None] | None = None) -> dict[str, Any]:
    """Cast every batch on ``threads`` threads (None: all cores) sharing the scenes; returns
    rays, back-face steps, threads and the cast loops' seconds summed over threads.

    Batches whose normals do not go straight into the map are splatted here, in the calling
    thread and in task order (so each texel sums its samples in the order of one splat over
    all of them), as soon as they are cast: only the batches in flight hold their vectors
    (at most ``2 * threads`` are submitted ahead of the next one to splat)."""
    n = max(1, min(threads or os.cpu_count() or 1, len(tasks) or 1))
    totals = [0, 0, 0.0]

    def finish(task: Task, result: tuple[int, int, float, Any]) -> None:
        from nmbake import _bake_kernels as k

        job, hit, (a, b, _) = task
        rays, stepped, seconds, vec = result
        if vec is not None:
            k.splat(job.texel[a:b], hit[a:b], vec, job.acc)
        totals[0] += rays
        totals[1] += stepped
        totals[2] += seconds
        if progress:
            progress(b - a)

    if n == 1:
        for task in tasks:
            finish(task, _cast_batch(task[0], high, task[2], task[1]))
    else:
        _cast_threads(high, tasks, n, finish)
    return {"rays": totals[0], "backface_steps": totals[1], "threads": n,
            "cast_thread_seconds": totals[2]}


def _cast_threads(high: HighSurface, tasks: list[Task], n: int,
                  finish: Callable[[Task, Any], None]) -> None:
    """:func:`_cast_batch` of every task on ``n`` threads, ``finish`` called on each result in
    task order, with at most ``2 n`` tasks submitted ahead of it."""
    pool = ThreadPoolExecutor(n, thread_name_prefix="nmbake-cast")
    todo = iter(tasks)
    pending: collections.deque[tuple[Task, Any]] = collections.deque()

    def submit() -> None:
        task = next(todo, None)
        if task is not None:
            pending.append((task, pool.submit(_cast_batch, task[0], high, task[2], task[1])))

    try:
        for _ in range(2 * n):
            submit()
        while pending:
            task, future = pending.popleft()
            result = future.result()
            submit()
            finish(task, result)
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def spans_of(groups: npt.NDArray[np.int64] | None, n: int, batch: int
             ) -> list[tuple[int, int, int]]:
    """Batches ``(a, b, scene)`` of at most ``batch`` samples: samples ``0..n`` against scene
    0 (``groups`` None), or runs of equal ``groups`` (sorted; -1: not cast)."""
    if groups is None:
        return [(i, min(i + batch, n), 0) for i in range(0, n, batch)]
    out = []
    edges = np.flatnonzero(np.diff(groups)) + 1
    for a, b in zip(np.r_[0, edges], np.r_[edges, n], strict=True):
        g = int(groups[a]) if b > a else -1
        if g >= 0:
            out += [(int(i), int(min(i + batch, b)), g) for i in range(a, b, batch)]
    return out
