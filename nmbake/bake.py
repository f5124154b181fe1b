"""Bake a high-poly surface into a low-poly mesh's tangent frames, by ray casting.

For every texel a UV triangle of the low mesh touches, points on the low surface (one per
sub-sample) send a ray at the high surface; the high mesh's interpolated normal at the hit is
expressed in the low mesh's shading frame exactly as a MikkTSpace shader reconstructs it
(docs/conventions.md): ``n_ts = normalize(M^-1 n_high)`` with ``M = [T B N]`` interpolated and
not renormalised, so that ``normalize(n.x T + n.y B + n.z N)`` in the shader gives back
``n_high``.

Both meshes are baked in world space (:func:`nmbake.mesh.to_world`: every glTF node applied);
the low mesh's tangents come in each part's own space and are carried along. The work comes
in two halves that can run side by side (:func:`prepare_low`: sampling the UV layout;
:func:`~nmbake._bake_rays.prepare_high`: the high mesh's Embree scenes and BVH), then
:func:`bake_prepared` casts on threads sharing the scenes (:mod:`nmbake._bake_rays`), in
texel order, and splats, checks and pads. The per-sample loops are compiled
(:mod:`nmbake._bake_kernels`). A bake whose rays mostly missed is an error, not a map.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any

import numpy as np
import numpy.typing as npt

from nmbake._bake_math import _unit, averaged_normals, to_tangent_space
from nmbake._bake_rays import (
    MATCHES,
    HighSurface,
    RayJob,
    Task,
    cast_all,
    pair_parts,
    part_labels,
    part_ranges,
    prepare_high,
    spans_of,
)
from nmbake._bake_report import _remedy, bake_report, missed_message
from nmbake._bake_samples import Segment, sample_points, sample_segments
from nmbake.errors import InputError, OptionError, StepError
from nmbake.mesh import Mesh, to_world

__all__ = ["BakeOptions", "BakeResult", "HighSurface", "LowSamples", "bake_normals",
           "bake_prepared", "map_buffer", "prepare_high", "prepare_low", "running_beside",
           "sample_points", "to_tangent_space"]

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
    threads : int or None
        Threads casting rays on the shared scenes (None: all cores).
    batch : int
        Rays per Embree call: large batches amortise the call, and keep texel order.
    max_missed : float
        The largest share of covered texels whose rays may all miss (0.5). Beyond it the map is
        useless and the bake fails: when most rays miss, the meshes do not overlap (a node
        transform, other units, the wrong file), which a good bake never shows; a tight cage
        misses a few percent at most, which is a warning. 1 accepts anything.
    match : str
        ``none`` (every low texel may hit any high surface) or ``name`` (each low part takes
        rays only from the high part of the same name, ``_low``/``_high`` suffixes aside).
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
    threads: int | None = None
    batch: int = 1 << 18
    max_missed: float = 0.5
    match: str = "none"

    def check(self) -> None:
        """Raise :class:`~nmbake.errors.OptionError` for options that cannot bake."""
        _check(self)


DEFAULT_BITS = 16
# The depth of a baked map when -o does not fix one: a bake's normals are float and smooth
# across a chart, so 8 bits band visibly in grazing light; 16 bits do not (and PNG holds them).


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
        Covered texels none of whose rays hit the high mesh (parts without a partner under
        ``match="name"`` cast none, and are not counted here).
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
    if o.match not in MATCHES:
        raise OptionError(f"--match must be one of {', '.join(MATCHES)}")
    for name, v in (("--extrusion", o.extrusion), ("--max-distance", o.max_front),
                    ("--max-distance", o.max_rear)):
        if v is not None and not (v >= 0 and math.isfinite(v)):
            raise OptionError(f"{name} must be a finite distance >= 0")
    if o.padding < 0:
        raise OptionError("--padding must be >= 0")
    if not 0 <= o.max_missed <= 1:
        raise OptionError("--max-missed is a fraction of the covered texels, 0 to 1")
    return n


# ---------------------------------------------------------------------------------------------
# The low half: where the rays start.


def _named(name: str | None, message: str) -> str:
    return f"{name}: {message}" if name else message


@dataclasses.dataclass(frozen=True, eq=False)
class LowSamples:
    """The low mesh's half of a bake, in world space: its samples and what rays start from.

    Attributes
    ----------
    segments : tuple of (texel, tri, bary)
        Per sample: flat texel index, low triangle and barycentrics, in two runs: the
        sub-sample raster's and the conservative samples (:func:`sample_points`, not joined).
    n_fine : int
        Samples from the sub-sample raster (the rest are conservative coverage).
    uv_overlap : int
        Sub-samples two or more UV triangles cover.
    table : (V, C) float32
        Per-vertex columns: position, normal, ray source, tangent (:mod:`nmbake._bake_kernels`).
    triangles : (F, 3) int64
    face_n : (F, 3) float32 or None
        Face normals (``hard`` projection).
    mode : int
        :data:`~nmbake._bake_kernels.AVERAGED`, ``HARD`` or ``CAGE``.
    extrusion, front, rear, diag : float
    bbox : (2, 3) float64
    part_of_tri : (F,) int64
        The part each triangle belongs to.
    part_names : tuple of str
    seconds : float
        Sampling and the table.
    """

    segments: tuple[Segment, ...]
    n_fine: int
    uv_overlap: int
    table: npt.NDArray[np.float32]
    triangles: npt.NDArray[np.int64]
    face_n: npt.NDArray[np.float32] | None
    mode: int
    extrusion: float
    front: float
    rear: float
    diag: float
    bbox: npt.NDArray[np.float64]
    part_of_tri: npt.NDArray[np.int64]
    part_names: tuple[str, ...]
    seconds: float


def _check_low(low: Mesh, o: BakeOptions, cage: Mesh | None, name: str | None) -> None:
    if low.uvs is None:
        raise InputError(_named(name, "the low mesh has no UVs; run `nmbake unwrap LOW "
                                      "tangents bake ...`"))
    if low.normals is None:
        raise InputError(_named(name, "the low mesh has no normals"))
    if o.space == "tangent" and low.tangents is None:
        raise InputError(_named(name, "the low mesh has no tangents; run `nmbake tangents` "
                                      "before `bake`"))
    if cage is not None and (cage.positions.shape != low.positions.shape or
                             not np.array_equal(cage.triangles, low.triangles)):
        raise InputError(_named(name, "the cage must have the low mesh's topology (same "
                                      "vertices and triangles); export it from the low mesh"))


def prepare_low(low: Mesh, *, options: BakeOptions = BakeOptions(),  # noqa: B008 - frozen
                cage: Mesh | None = None, name: str | None = None) -> LowSamples:
    """The low mesh's samples and ray table, in world space.

    ``low`` has ``uvs`` and ``normals`` (and ``tangents``, in each part's own space, for
    tangent space); ``cage`` has its topology. ``name`` names the low mesh in errors.

    Raises
    ------
    InputError
        Missing UVs, normals or tangents; a cage of another topology; UVs that cover no
        texel of the map (all equal, zero area, or outside 0..1).
    """
    o = options
    _check(o)
    t0 = time.perf_counter()
    low = to_world(low)
    cage = None if cage is None else to_world(cage)
    _check_low(low, o, cage, name)
    assert low.uvs is not None and low.normals is not None
    W, H = o.width, o.height
    segments, fine = sample_segments(low.uvs, low.triangles, W, H, samples=o.samples)
    if not sum(len(seg[0]) for seg in segments):
        raise InputError(_named(name, f"the low mesh's UVs cover no texel of the {W} x {H} map "
                                      "(all UVs equal, zero-area UV triangles, or all outside "
                                      "0..1); give it a UV layout: `nmbake unwrap LOW --force "
                                      "tangents bake ...`"))
    mn, mx = low.positions.min(0), low.positions.max(0)
    lo, hi = mn.astype(np.float64), mx.astype(np.float64)
    diag = float(np.linalg.norm(mx - mn))  # in the positions' own precision, as before
    extrusion = o.extrusion if o.extrusion is not None else 0.02 * diag
    from nmbake import _bake_kernels as k

    # Everything interpolated per sample comes from one table of per-vertex columns:
    # position, normal, ray source (cage position or averaged normal), tangent xyz and w.
    cols = [low.positions, low.normals]
    if cage is not None:
        cols.append(cage.positions)
    elif o.projection == "averaged":
        cols.append(averaged_normals(low.positions, low.normals))
    if o.space == "tangent" and low.tangents is not None:
        cols.append(low.tangents)
    face_n = None
    if cage is None and o.projection == "hard":
        p = low.positions[low.triangles].astype(np.float64)
        face_n = _unit(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])).astype(np.float32)
    ranges = part_ranges(low)
    return LowSamples(
        segments=tuple(segments), n_fine=fine.n_covered,
        uv_overlap=int((fine.coverage > 1).sum()),
        table=np.ascontiguousarray(np.concatenate(cols, axis=1), dtype=np.float32),
        triangles=np.ascontiguousarray(low.triangles, np.int64), face_n=face_n,
        mode=k.CAGE if cage is not None else k.HARD if face_n is not None else k.AVERAGED,
        extrusion=extrusion, front=o.max_front if o.max_front is not None else extrusion,
        rear=o.max_rear if o.max_rear is not None else extrusion, diag=diag,
        bbox=np.stack([lo, hi]),
        part_of_tri=np.repeat(np.arange(len(ranges)), [r[3] for r in ranges]),
        part_names=tuple(part_labels(low)), seconds=time.perf_counter() - t0)


# ---------------------------------------------------------------------------------------------
# The bake.


def bake_normals(
    low: Mesh,
    high: Mesh,
    *,
    options: BakeOptions = BakeOptions(),  # noqa: B008 - frozen, never mutated
    cage: Mesh | None = None,
    progress: Callable[[int], None] | None = None,
    names: tuple[str | None, str | None] = (None, None),
) -> BakeResult:
    """Bake ``high``'s normals into ``low``'s UV layout, both in world space.

    Parameters
    ----------
    low : Mesh
        With ``uvs`` and ``normals``; ``tangents`` (V, 4) for tangent space, in each part's
        own space (``instances`` place the parts).
    high : Mesh
        Its normals (smooth ones when the file had none) are what the map records.
    options : BakeOptions
    cage : Mesh, optional
        The low mesh's topology pushed out by hand: rays run from the cage to the low surface.
    progress : callable, optional
        Called with the number of rays finished.
    names : (str, str)
        The low and high meshes' names (file names) for error messages.

    Raises
    ------
    InputError
        The low mesh cannot be baked (see :func:`prepare_low`), or ``match="name"`` found no
        pair of parts.
    StepError
        More than ``max_missed`` of the covered texels missed the high surface.
    """
    _check(options)
    _check_low(low, options, None, names[0])  # the cheap refusals, before any thread starts
    # the high mesh's BVH builds in a thread while the low mesh is sampled
    with running_beside(prepare_high, high, match=options.match) as surface:
        prep = prepare_low(low, options=options, cage=cage, name=names[0])
        high_surface = surface.result()
    return bake_prepared(prep, high_surface, options=options, progress=progress, names=names)


@contextlib.contextmanager
def running_beside(work: Callable[..., Any], *args: Any, **kw: Any) -> Iterator[Future[Any]]:
    """``work(*args, cancel=EVENT, **kw)`` in a thread while the ``with`` body runs (the high
    side of a bake beside its low side). An error in the body is raised at once: the event
    is set, so ``work`` stops before its next step, and nobody waits for the thread."""
    cancel = threading.Event()
    pool = ThreadPoolExecutor(1, thread_name_prefix="nmbake-high")
    try:
        yield pool.submit(work, *args, cancel=cancel, **kw)
    except BaseException:
        cancel.set()
        raise
    finally:
        pool.shutdown(wait=False, cancel_futures=True)


def _groups(low: LowSamples, high: HighSurface, o: BakeOptions,
            names: tuple[str | None, str | None]) -> tuple[Any, dict[str, Any]]:
    """Per segment, the scene each sample's ray is cast against (None: scene 0 for all); and
    what the pairing found."""
    if o.match != "name":
        return None, {}
    scene_of, lonely_low, lonely_high = pair_parts(
        list(low.part_names), high, low_label=names[0] or "the low mesh",
        high_label=names[1] or "the high mesh")
    table = np.asarray(scene_of, np.int64)
    groups = [table[low.part_of_tri[seg[1]]] for seg in low.segments]
    info = {"pairs": sum(s >= 0 for s in scene_of), "unmatched_low_parts": lonely_low,
            "unmatched_high_parts": lonely_high}
    return groups, info


def _check_unpaired(n_lonely: int, n_covered: int, max_missed: float, pairing: dict[str, Any],
                    names: tuple[str | None, str | None]) -> None:
    """Under ``match="name"``, the texels of low parts without a partner stay flat: more than
    ``max_missed`` of the covered texels flat that way is a useless map, as misses are."""
    share = n_lonely / n_covered if n_covered else 0.0
    if share <= max_missed:
        return
    lname = names[0] or "the low mesh"
    raise StepError(
        f"{lname}: {100 * share:.0f}% of the {n_covered} covered texels belong to parts without "
        f"a partner of their name ({', '.join(pairing.get('unmatched_low_parts', []))}) and "
        f"would be flat (more than --max-missed {max_missed:g}); name the high parts after the "
        "low ones (crate_low with crate_high) or bake without --match name; no map written")


def _check_flat(n_covered: int, n_lonely: int, n_missed: int, n_singular: int,
                max_missed: float, low: LowSamples, names: tuple[str | None, str | None]
                ) -> None:
    """Covered texels come out flat for three causes: their part has no partner, every ray
    missed, or they were hit only where the low frame is singular. The checks before this
    one fail the unpaired or the missed share alone past ``max_missed``; this one holds all
    three together to it (40% unpaired and 40% of the rest missed leave 64% of the covered
    texels unbaked, which each check alone let through), naming each cause's remedy."""
    share = (n_lonely + n_missed + n_singular) / n_covered if n_covered else 0.0
    if share <= max_missed:
        return
    causes = [f"{n} {why}" for n, why in (
        (n_lonely, "in parts without a partner of their name (name the high parts after the "
                   "low ones, or bake without --match name)"),
        (n_missed, f"missed ({_remedy(low)})"),
        (n_singular, "where the low mesh's tangent frame is singular (zero tangents or "
                     "normals, or tangents along the normal, as tools write them for "
                     "degenerate UVs: recompute the tangents, `nmbake tangents LOW -o "
                     "LOW.glb`, or fix those UVs)")) if n]
    raise StepError(
        f"{names[0] or 'the low mesh'}: {100 * share:.0f}% of the {n_covered} covered texels "
        f"would take no normal from the high mesh (more than --max-missed {max_missed:g}): "
        f"{'; '.join(causes)}; no map written")


def bake_prepared(
    low: LowSamples,
    high: HighSurface,
    *,
    options: BakeOptions = BakeOptions(),  # noqa: B008 - frozen, never mutated
    progress: Callable[[int], None] | None = None,
    names: tuple[str | None, str | None] = (None, None),
    out: npt.NDArray[np.float32] | None = None,
) -> BakeResult:
    """Cast, shade, check and pad: the bake of :func:`prepare_low`'s samples against
    :func:`~nmbake._bake_rays.prepare_high`'s surface (see :func:`bake_normals`).

    ``out``, optional: zeros (H * W, 3) float32 that become the map (the result's
    ``normals`` is a view of it). A caller with a core to spare makes it beforehand
    (:func:`map_buffer`), so that the map's fresh pages are not faulted in while rays are
    cast.
    """
    o = options
    _check(o)
    W, H = o.width, o.height
    if out is not None and (out.shape != (W * H, 3) or out.dtype != np.float32):
        raise OptionError(f"out must be ({W * H}, 3) float32")
    groups, pairing = _groups(low, high, o, names)
    segs = list(low.segments)
    if groups is not None:  # each scene's samples together, in texel order within it
        for i, (seg, g) in enumerate(zip(segs, groups, strict=True)):
            order = np.argsort(g, kind="stable")
            segs[i], groups[i] = (seg[0][order], seg[1][order], seg[2][order]), g[order]
    acc = np.zeros((W * H, 3), np.float32) if out is None else out
    tasks, hits = _tasks(low, high, o, segs, groups, acc)
    t0 = time.perf_counter()
    stats = cast_all(high, tasks, threads=o.threads, progress=progress)  # and splats
    t_cast = time.perf_counter() - t0
    (covered, missed, lonely), (n_covered, n_missed, n_lonely, n_singular) = _masks(
        segs, hits, groups, W * H)
    n_paired = n_covered - n_lonely
    _check_unpaired(n_lonely, n_covered, o.max_missed, pairing, names)
    fraction = n_missed / n_paired if n_paired else 1.0
    if fraction > o.max_missed:
        raise StepError(missed_message(fraction, n_missed, n_paired, o.max_missed, low, high,
                                       names))
    _check_flat(n_covered, n_lonely, n_missed, n_singular, o.max_missed, low, names)
    t1 = time.perf_counter()
    if o.space == "object":
        _fill_unhit(acc, segs, low, missed | lonely, W)
    n_samples = sum(len(seg[0]) for seg in segs)
    del hits, tasks, segs, groups  # the per-sample arrays (match: sorted copies) go before pad
    _normalise(acc)  # gutter and misses: flat
    img = acc.reshape(H, W, 3)
    t2 = time.perf_counter()
    if o.padding:
        img = _pad(img, covered.reshape(H, W), o.padding)
    t3 = time.perf_counter()
    phases = {"rasterise": low.seconds, "bvh": high.seconds, "cast": t_cast, "shade": t2 - t1,
              "pad": t3 - t2}
    report = bake_report(o, low, high, stats, pairing, phases, covered=n_covered,
                         n=n_samples, n_missed=n_missed, n_lonely=n_lonely,
                         n_singular=n_singular, fraction=fraction)
    return BakeResult(normals=img, covered=covered.reshape(H, W),
                      missed=missed.reshape(H, W), report=report)


def _normalise(acc: npt.NDArray[np.float32], rows: int = 1 << 19) -> None:
    """:func:`~nmbake._bake_kernels.normalise_or_flat` on ``acc`` in strips on all cores
    (each row alone: the same values)."""
    import os

    from nmbake import _bake_kernels as k

    if len(acc) <= rows:
        k.normalise_or_flat(acc)
        return
    with ThreadPoolExecutor(os.cpu_count() or 1, thread_name_prefix="nmbake-norm") as pool:
        list(pool.map(lambda a: k.normalise_or_flat(acc[a:a + rows]), range(0, len(acc), rows)))


def map_buffer(width: int, height: int) -> npt.NDArray[np.float32]:
    """Zeros (H * W, 3) float32 for :func:`bake_prepared`'s ``out``, their pages touched
    (a fresh page costs a fault at its first write: ~0.5 s for a 4096 x 4096 map here)."""
    buf = np.empty((width * height, 3), np.float32)
    buf.fill(0)
    return buf


def _fill_unhit(acc: npt.NDArray[np.float32], segs: list[Segment], low: LowSamples,
                unhit: npt.NDArray[np.bool_], width: int) -> None:
    """Give the texels in ``unhit`` (none of whose rays hit: their rows of ``acc`` are zero)
    the low surface's own normal, the sum of its samples' interpolated normals (object
    space)."""
    from nmbake import _bake_kernels as k

    if not unhit.any():
        return
    for texel, tri, bary in segs:
        k.fill_unhit(low.table, low.triangles, texel, tri, bary, unhit, width, acc)


def _tasks(low: LowSamples, high: HighSurface, o: BakeOptions, segs: list[Segment],
           groups: list[npt.NDArray[np.int64]] | None, acc: npt.NDArray[np.float32]
           ) -> tuple[list[Task], list[npt.NDArray[np.uint8]]]:
    """The batches of every segment, and per segment the samples' hit codes they fill
    (:data:`~nmbake._bake_kernels.HIT`, ``SINGULAR`` or 0)."""
    tasks: list[Task] = []
    hits = []
    for i, seg in enumerate(segs):
        job = _job(low, high, o, *seg, acc)
        hits.append(np.zeros(len(seg[0]), np.uint8))
        tasks += [(job, hits[-1], span) for span in
                  spans_of(None if groups is None else groups[i], len(seg[0]), o.batch)]
    return tasks, hits


def _job(low: LowSamples, high: HighSurface, o: BakeOptions, texel: npt.NDArray[np.int64],
         tri: npt.NDArray[np.int64], bary: npt.NDArray[np.float32],
         acc: npt.NDArray[np.float32]) -> RayJob:
    """What every batch reads; the normals go straight into ``acc`` (``direct``: one sample a
    texel, Embree called directly) or through per-batch vectors that are splatted."""
    return RayJob(table=low.table, low_tri=low.triangles, texel=texel, tri=tri, bary=bary,
                  mode=low.mode,
                  face_n=low.face_n if low.face_n is not None else np.zeros((1, 3), np.float32),
                  front=low.front, rear=low.rear, eps=1e-5 * max(low.diag, 1e-12),
                  tangent=o.space == "tangent", backfaces=o.backfaces, acc=acc,
                  direct=o.samples == 1 and all(hasattr(s, "intersect") for s in high.scenes))


def _masks(segs: list[Segment], hits: list[npt.NDArray[np.uint8]],
           groups: list[npt.NDArray[np.int64]] | None, size: int
           ) -> tuple[tuple[npt.NDArray[np.bool_], npt.NDArray[np.bool_], npt.NDArray[np.bool_]],
                      tuple[int, int, int, int]]:
    """Per texel: covered; missed (covered, paired, no ray hit); lonely (covered only by parts
    without a partner, which cast nothing); and their counts, and the count of texels hit
    only where the low frame is singular. Two compiled passes (numpy's scatters and boolean
    temporaries took 0.3 s at 4096 x 4096)."""
    from nmbake import _bake_kernels as k

    state = np.zeros(size, np.uint8)
    for i, (seg, hit) in enumerate(zip(segs, hits, strict=True)):
        k.mark_texels(seg[0], hit, _NONE if groups is None else groups[i], state)
    covered, missed, lonely = (np.empty(size, np.bool_) for _ in range(3))
    nc, nm, nl, ns = k.texel_masks(state, covered, missed, lonely)
    return (covered, missed, lonely), (int(nc), int(nm), int(nl), int(ns))


_NONE = np.zeros(0, np.int64)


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
