"""UV atlases for meshes without UVs: cleaning, xatlas out of process, an exact-size atlas.

The steps, all on arrays:

1. **Clean** (:func:`clean`): faces that touch a non-finite position are dropped, non-finite
   normals are replaced by smooth ones, vertices equal in part, position and normal are merged,
   and faces left with zero area (repeated corners, or an area below float32 resolution) are
   dropped. Every count goes into the report; no other face is ever removed.
2. **Split** (:func:`spatial_chunks`): a part with more than ``chunk_triangles`` faces is cut
   into spatial clusters (median splits of face centroids along the longest axis) so that no
   single xatlas chart computation is slow or big enough to crash it; a cluster is also cut
   while a region of nearly coplanar neighbours in it bends more than ``max_flat_angle``
   (xatlas makes such a region one chart, see :data:`FLAT_EDGE_COS`). Each cluster is an
   xatlas mesh of its own; xatlas charts them in parallel and packs all their charts into one
   atlas.
3. **Chart and pack** in a separate process (:mod:`nmbake._xatlas_worker`), with a timeout: a
   crash, a timeout or charts that cannot fit become one :class:`~nmbake.errors.StepError`.
   xatlas picks texels per unit for an atlas only roughly the size asked for (4880 x 4744 for
   4096); the worker re-packs the charts (packing only, no charting) at other scales until the
   largest one that fits one ``resolution`` x ``resolution`` atlas is found, so the resolution
   and the padding are exactly what was asked.
4. **Map back** through xatlas's vertex mapping: each output vertex copies one input vertex
   (position, normal, everything) and gets a uv; output vertices are ordered by the input vertex
   they copy (so the input order survives where xatlas did not split a vertex at a seam), faces
   keep their input order.

UVs follow nmbake's convention (``v`` up): xatlas's atlas texel ``(x, y)`` is
``u = x / W``, ``v = y / H``; texel boundaries fall on multiples of ``1 / resolution``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from nmbake.errors import OptionError, StepError
from nmbake.mesh import Mesh
from nmbake.processes import signal_name
from nmbake.unwrap_clean import (  # noqa: F401  clean, flat_pairs, spatial_chunks: public here too
    Cleaned,
    _part_labels,
    clean,
    flat_pairs,
    spatial_chunks,
)


@dataclasses.dataclass(frozen=True)
class UnwrapOptions:
    """Options of :func:`unwrap`; the CLI takes its defaults from here.

    Chart weights have xatlas's meaning and defaults (``xatlas.h``, ``ChartOptions``).
    """

    resolution: int = 1024
    # Atlas width and height in texels, exactly. 1024 is what xatlas aims at when given none;
    # 0 lets --texels-per-unit alone decide the (then non-square) size.
    padding: int = 8
    # Empty texels between any two charts (at least; odd values round up to even, since
    # xatlas pads each chart by half). 8 keeps charts apart through 3 mip levels (8, 4, 2, 1)
    # and leaves 4 texels of dilation room per chart; xatlas's default (0) lets charts touch.
    texels_per_unit: float = 0.0
    # 0: searched, the largest scale at which the charts fill one resolution² atlas.
    max_cost: float = 2.0
    # Charts stop growing when a face would cost more than this: higher = fewer, larger and
    # more distorted charts (xatlas default 2).
    normal_deviation_weight: float = 2.0
    # Cost of a face whose normal deviates from its chart's (xatlas default 2).
    roundness_weight: float = 0.01
    # Cost of long thin charts (xatlas default 0.01).
    straightness_weight: float = 6.0
    # Cost of ragged chart boundaries (xatlas default 6).
    normal_seam_weight: float = 4.0
    # Cost of crossing an edge whose two sides have different normals; above 1000 hard edges
    # always become chart boundaries (xatlas default 4).
    max_chart_area: float = 0.0
    # Largest chart area in surface units; 0 = no limit (xatlas default).
    max_boundary_length: float = 0.0
    # Longest chart boundary in surface units; 0 = no limit (xatlas default).
    max_iterations: int = 1
    # Chart-growing iterations; more can lower distortion, at a cost (xatlas default 1).
    bilinear: bool = True
    # Leave a texel around charts for bilinear filtering (xatlas default), on top of padding.
    chunk_triangles: int = 20_000
    # Parts with more faces are split into spatial clusters charted separately: xatlas's time
    # grows faster than linearly (a 300k-triangle scan: 85 s in 40k clusters, 48 s in 20k
    # ones) and it crashed on clean 82k- and 1.3M-triangle icospheres in one piece.
    # 0 = one xatlas call, never split.
    max_flat_angle: float = 45.0
    # Cut a cluster while a region of nearly coplanar neighbours (under 0.81 degrees, which
    # xatlas charts as one piece however far it turns) bends by more than this many degrees:
    # dense smooth meshes (subdivided CAD, sculpts) otherwise come back as a few huge, badly
    # stretched charts (an 82k icosphere in 3 clusters: area stretch 11.6 mean, 274664 worst;
    # cut at 45 degrees: 24 charts, 1.12 mean, 2.25 worst). 0 = never; needs chunk_triangles.
    timeout: float = 1800.0
    # Seconds the xatlas process may run before it is stopped: generous (30 minutes), since a
    # million triangles take about a minute here split and hours unsplit.
    fit_tolerance: float = 0.02
    # The scale search stops when the largest fitting and smallest failing texels per unit
    # are this close (relative): atlas fill is within about 2 % of the best xatlas packs.
    fit_tries: int = 10
    # At most this many re-packs in the scale search (usually 2 to 4 are needed).
    force: bool = False
    # Replace UVs the mesh already has (otherwise they are kept exactly).

    def check(self) -> None:
        """Raise :class:`OptionError` for options that do not make sense together."""
        if self.resolution < 0 or self.padding < 0 or self.texels_per_unit < 0:
            raise OptionError("unwrap: --resolution, --padding and --texels-per-unit must not "
                              "be negative")
        if self.resolution == 0 and self.texels_per_unit == 0:
            raise OptionError("unwrap: --resolution 0 needs --texels-per-unit to size the "
                              "atlas; give one of them")
        if self.resolution and self.padding * 2 >= self.resolution:
            raise OptionError(f"unwrap: --padding {self.padding} leaves no room in a "
                              f"{self.resolution} atlas; lower --padding")
        if self.timeout <= 0:
            raise OptionError("unwrap: --timeout must be positive (seconds)")
        if self.chunk_triangles < 0:
            raise OptionError("unwrap: --chunk-triangles must be 0 (never split) or positive")


def _start_worker(stderr_path: Path) -> subprocess.Popen[bytes]:
    with open(stderr_path, "wb") as err:
        return subprocess.Popen(
            [sys.executable, "-m", "nmbake._xatlas_worker"],
            stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=err,
            # Same process group as nmbake: a batch runner that stops a job's group stops
            # xatlas too (and the worker dies with its parent on Linux anyway).
            cwd=str(Path(__file__).resolve().parent.parent))


def _run_worker(proc: subprocess.Popen[bytes], folder: Path, timeout: float, deadline: float,
                name: str, n_faces: int) -> tuple[dict[str, Any], list[Any]]:
    try:
        assert proc.stdin is not None
        proc.stdin.write(f"{folder}\n".encode())
        proc.stdin.close()
    except BrokenPipeError:
        pass
    try:
        rc = proc.wait(timeout=max(0.0, deadline - time.monotonic()))
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        raise StepError(f"{name}: xatlas ran past the {timeout:g} s timeout on {n_faces} "
                        "triangles and was stopped, nothing written; raise --timeout, or lower "
                        "--chunk-triangles to chart smaller pieces") from None
    if rc == 3 and (folder / "error.txt").exists():
        raise StepError(f"{name}: {(folder / 'error.txt').read_text().strip()}")
    if rc != 0:
        why = (f"crashed ({signal_name(-rc)})" if rc < 0 else f"failed (exit status {rc})")
        lines = [ln for ln in (folder / "stderr.txt").read_text(errors="replace").splitlines()
                 if ln.strip()]
        detail = f": {lines[-1].strip()[:200]}" if lines and rc > 0 else ""
        raise StepError(f"{name}: xatlas {why} on {n_faces} triangles{detail}, nothing written; "
                        "lower --chunk-triangles, or repair the mesh (non-manifold or "
                        "degenerate regions)")
    info = json.loads((folder / "result.json").read_text())
    out = [np.load(folder / f"out_{k}.npy") for k in ("mesh", "vertex", "uv", "triangles")]
    return info, out


def distortion(positions: npt.ArrayLike, uvs: npt.ArrayLike, triangles: npt.ArrayLike
               ) -> dict[str, float | None]:
    """Area stretch and angle distortion of the uv map against the 3D surface.

    Per face, ``J`` maps the triangle (in its own plane) to uv; ``s1 >= s2`` are its singular
    values. Area stretch is ``s1 * s2`` divided by the whole atlas's uv-to-surface area ratio
    and folded to ``>= 1`` (``max(a, 1/a)``); angle distortion is ``s1 / s2`` (1 = conformal).
    Means are weighted by surface area; worst is the maximum (None when infinite: a face with
    zero uv area; ``zero_uv_area_triangles`` counts those).

    Examples
    --------
    >>> d = distortion([[0, 0, 0], [2, 0, 0], [0, 2, 0]], [[0, 0], [1, 0], [0, 1]], [[0, 1, 2]])
    >>> d["area_stretch_mean"], d["angle_distortion_worst"]
    (1.0, 1.0)
    """
    p = np.asarray(positions, dtype=np.float64)
    t = np.asarray(uvs, dtype=np.float64)
    tri = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    c, u = p[tri], t[tri]
    e1, e2 = c[:, 1] - c[:, 0], c[:, 2] - c[:, 0]
    l1 = np.linalg.norm(e1, axis=1)
    nrm = np.cross(e1, e2)
    area3 = 0.5 * np.linalg.norm(nrm, axis=1)
    ok = (area3 > 0) & (l1 > 0)
    e1, e2, l1, nrm, area3, u = e1[ok], e2[ok], l1[ok], nrm[ok], area3[ok], u[ok]
    x = e1 / l1[:, None]
    y = np.cross(nrm / np.linalg.norm(nrm, axis=1)[:, None], x)
    # Triangle in its plane: (0, 0), (l1, 0), (a, b).
    a = np.einsum("ij,ij->i", e2, x)
    b = np.einsum("ij,ij->i", e2, y)
    du1, du2 = u[:, 1] - u[:, 0], u[:, 2] - u[:, 0]
    # J = [du1 du2] @ inv([[l1, a], [0, b]]) column by column.
    j0 = du1 / l1[:, None]
    j1 = (du2 - a[:, None] * j0) / b[:, None]
    # Singular values of the 2x2 [[j0x, j1x], [j0y, j1y]].
    p_, q_, r_, s_ = j0[:, 0], j1[:, 0], j0[:, 1], j1[:, 1]
    e = (p_ + s_) / 2
    f = (p_ - s_) / 2
    g = (r_ + q_) / 2
    h = (r_ - q_) / 2
    qn, rn = np.hypot(e, h), np.hypot(f, g)
    s1, s2 = qn + rn, np.abs(qn - rn)
    det = np.abs(p_ * s_ - q_ * r_)
    total3, total_uv = float(area3.sum()), float((det * area3).sum())
    if not len(area3) or total_uv <= 0:
        return {"area_stretch_mean": None, "area_stretch_worst": None,
                "angle_distortion_mean": None, "angle_distortion_worst": None,
                "zero_uv_area_triangles": len(area3)}
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = det / (total_uv / total3)
        stretch = np.where(ratio > 0, np.maximum(ratio, 1 / ratio), np.inf)
        angle = np.where(s2 > 0, s1 / s2, np.inf)
    w = area3 / total3

    def mean(v: npt.NDArray[np.float64]) -> float | None:
        fin = np.isfinite(v)
        return round(float((v[fin] * w[fin]).sum() / w[fin].sum()), 4) if fin.any() else None

    def worst(v: npt.NDArray[np.float64]) -> float | None:
        m = float(v.max())
        return round(m, 4) if math.isfinite(m) else None

    return {"area_stretch_mean": mean(stretch), "area_stretch_worst": worst(stretch),
            "angle_distortion_mean": mean(angle), "angle_distortion_worst": worst(angle),
            "zero_uv_area_triangles": int(np.count_nonzero(np.isinf(stretch) | np.isinf(angle)))}


@dataclasses.dataclass(frozen=True)
class Unwrapped:
    """What :func:`unwrap` returns.

    Attributes
    ----------
    vertex : (V2,) int64
        For each output vertex, the input vertex it copies.
    triangles : (F2, 3) int64
        Into the output vertices; face ``i`` is input face ``face[i]``.
    face : (F2,) int64
        Increasing.
    uvs : (V2, 2) float32
        In [0, 1], ``v`` up.
    parts : tuple of (int, int)
        Output ``(vertices, faces)`` per input part (empty when the input had none).
    report : dict
    """

    vertex: npt.NDArray[np.int64]
    triangles: npt.NDArray[np.int64]
    face: npt.NDArray[np.int64]
    uvs: npt.NDArray[np.float32]
    parts: tuple[tuple[int, int], ...]
    report: dict[str, Any]


def unwrap(positions: npt.ArrayLike, triangles: npt.ArrayLike,
           normals: npt.ArrayLike | None = None, *,
           parts: tuple[tuple[int, int], ...] = (),
           options: UnwrapOptions = UnwrapOptions(), name: str = "mesh") -> Unwrapped:
    """Clean, chart and pack a mesh into one UV atlas (xatlas, in a separate process).

    Parameters
    ----------
    positions : (V, 3) float
    triangles : (F, 3) int
    normals : (V, 3) float, optional
        Used by xatlas for normal seams; smooth normals when absent.
    parts : tuple of (vertices, faces)
        Parts (glTF primitives) stay separate in the output but share the atlas.
    options : UnwrapOptions
    name : str
        Names the input in error messages.

    Raises
    ------
    StepError
        xatlas crashed, ran past ``options.timeout``, or the charts do not fit; or nothing is
        left after cleaning.
    OptionError
        Options that contradict each other.
    """
    options.check()
    start = time.perf_counter()
    tmp = Path(tempfile.mkdtemp(prefix="nmbake-unwrap-"))
    proc = None
    try:
        # Start the worker first: it imports numpy and xatlas while this process cleans.
        proc = _start_worker(tmp / "stderr.txt")
        deadline = time.monotonic() + options.timeout
        pos = np.asarray(positions, dtype=np.float32).reshape(-1, 3)
        tri_in = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
        cl = clean(pos, tri_in, normals, parts=parts)
        t_clean = time.perf_counter() - start
        if not len(cl.triangles):
            raise StepError(f"{name}: no face with a non-zero area is left after cleaning "
                            f"({cl.removed}); nothing to unwrap, check the file")
        vpos = pos[cl.vertex]
        xpos, extent = _xatlas_scale(vpos)
        face_part = _part_labels(len(tri_in), parts, 1)[cl.face]
        chunks = _chunk_faces(vpos, cl.triangles, face_part, len(parts), options)
        cvert = _write_job(tmp, cl, xpos, chunks, options, extent)
        t_prep = time.perf_counter() - start
        info, worker_out = _run_worker(proc, tmp, options.timeout, deadline, name,
                                       len(cl.triangles))
        t_worker = time.perf_counter() - start - t_prep
    finally:
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.wait()
        shutil.rmtree(tmp, ignore_errors=True)
    t1 = time.perf_counter()
    out = _map_back(worker_out, cl, cvert, chunks, face_part, parts, name)
    report: dict[str, Any] = {
        "triangles_in": int(len(tri_in)), "triangles_out": int(len(out.triangles)),
        "vertices_in": int(len(pos)), "vertices_out": int(len(out.vertex)),
        "removed": cl.removed, "chunks": len(chunks),
        **_atlas_report(info, out, options, extent),
        **distortion(pos[out.vertex], out.uvs, out.triangles),
        "clean_seconds": round(t_clean, 4),
        "prepare_seconds": round(t_prep, 4),
        "xatlas_seconds": round(float(info["xatlas_seconds"]), 4),
        "worker_seconds": round(t_worker, 4),
    }
    report["seconds"] = round(time.perf_counter() - start, 4)
    report["map_seconds"] = round(time.perf_counter() - t1, 4)
    return dataclasses.replace(out, report=report)


def _xatlas_scale(vpos: npt.NDArray[np.float32]) -> tuple[npt.NDArray[np.float32], float]:
    """The positions xatlas is given, and the power-of-two scale they were divided by.

    xatlas works in float32 with absolute tolerances: a mesh far from the origin or very small
    or large loses faces to them (a 1e-6-sized sphere: every face ignored). Such a mesh is
    moved to the origin and scaled by a power of two; scales are converted back. Others go as
    they are: xatlas's charts change with scale and place (a 20k scan in a unit box: area
    stretch 1.28 mean, as given: 1.06), so it sees what a direct caller would.
    """
    lo, hi = vpos.min(axis=0).astype(np.float64), vpos.max(axis=0).astype(np.float64)
    size = float((hi - lo).max()) or 1.0
    middle = (lo + hi) / 2
    far = float(np.abs(middle).max()) > 100 * size
    extent = 1.0 if 1e-2 <= size <= 1e4 else float(2.0 ** np.round(np.log2(size)))
    if not far and extent == 1.0:
        return vpos, extent
    return ((vpos.astype(np.float64) - (middle if far else 0.0)) / extent).astype(
        np.float32), extent


def _chunk_faces(vpos: npt.NDArray[np.float32], tri: npt.NDArray[np.int64],
                 face_part: npt.NDArray[np.int64], n_parts: int, options: UnwrapOptions
                 ) -> list[npt.NDArray[np.int64]]:
    """The cleaned faces in the chunks xatlas charts separately (never across parts)."""
    centroids = vpos[tri].astype(np.float64).mean(axis=1)
    split = options.chunk_triangles > 0
    pairs, fnormals = (flat_pairs(vpos, tri) if split and options.max_flat_angle
                       else (None, None))
    chunks: list[npt.NDArray[np.int64]] = []
    for part in range(max(1, n_parts)):
        in_part = np.flatnonzero(face_part == part)
        if not len(in_part):
            continue
        sub = None
        if pairs is not None:
            local = np.full(len(face_part), -1, dtype=np.int64)
            local[in_part] = np.arange(len(in_part))
            sub = local[pairs]
            sub = sub[(sub >= 0).all(axis=1)]
        chunks += [in_part[c] for c in spatial_chunks(
            centroids[in_part], options.chunk_triangles, pairs=sub,
            normals=None if fnormals is None else fnormals[in_part],
            max_flat_angle=options.max_flat_angle)]
    return chunks


def _write_job(tmp: Path, cl: Cleaned, xpos: npt.NDArray[np.float32],
               chunks: list[npt.NDArray[np.int64]], options: UnwrapOptions, extent: float
               ) -> list[npt.NDArray[np.int64]]:
    """Write the worker's inputs into ``tmp``; return each chunk's cleaned vertices."""
    cpos, cnrm, ctri, cvert, sizes = [], [], [], [], []
    for faces in chunks:
        used, local = np.unique(cl.triangles[faces].ravel(), return_inverse=True)
        cvert.append(used)
        cpos.append(xpos[used])
        cnrm.append(cl.normals[used])
        ctri.append(local.reshape(-1, 3).astype(np.uint32))
        sizes.append((len(used), len(faces)))
    np.save(tmp / "positions.npy", np.concatenate(cpos))
    np.save(tmp / "normals.npy", np.concatenate(cnrm))
    np.save(tmp / "triangles.npy", np.concatenate(ctri))
    unit = dataclasses.replace(options, texels_per_unit=options.texels_per_unit * extent,
                               max_chart_area=options.max_chart_area / extent**2,
                               max_boundary_length=options.max_boundary_length / extent)
    job = {"chunks": sizes, "options": dataclasses.asdict(unit)}
    (tmp / "job.json").write_text(json.dumps(job))
    return cvert


def _map_back(worker_out: tuple[npt.NDArray[Any], ...], cl: Cleaned,
              cvert: list[npt.NDArray[np.int64]], chunks: list[npt.NDArray[np.int64]],
              face_part: npt.NDArray[np.int64], parts: tuple[tuple[int, int], ...], name: str
              ) -> Unwrapped:
    """xatlas's output as input vertices and faces, parts contiguous, faces in input order
    (``report`` left empty)."""
    o_mesh, o_vert, o_uv, o_tri = worker_out
    # Output vertex -> cleaned vertex -> input vertex; faces back in input order.
    offsets = np.cumsum([0] + [len(v) for v in cvert])[:-1]
    cleaned_vertex = np.concatenate(cvert)[offsets[o_mesh] + o_vert]
    face_cleaned = np.concatenate(chunks)
    if len(o_tri) != len(face_cleaned):
        raise StepError(f"{name}: xatlas returned {len(o_tri)} faces for {len(face_cleaned)}; "
                        "nothing written, report this mesh")
    vpart = np.zeros(len(o_uv), dtype=np.int64)
    vpart[o_tri.ravel()] = np.repeat(face_part[face_cleaned], 3)
    vorder = np.lexsort((cleaned_vertex, vpart))
    new_index = np.empty_like(vorder)
    new_index[vorder] = np.arange(len(vorder))
    forder = np.argsort(face_cleaned, kind="stable")
    out_parts: tuple[tuple[int, int], ...] = ()
    if parts:
        vcount = np.bincount(vpart, minlength=len(parts))
        fcount = np.bincount(face_part, minlength=len(parts))
        out_parts = tuple((int(a), int(b)) for a, b in zip(vcount, fcount, strict=True))
    return Unwrapped(vertex=cl.vertex[cleaned_vertex[vorder]],
                     triangles=new_index[o_tri[forder]],
                     face=cl.face[face_cleaned[forder]],
                     uvs=np.clip(o_uv[vorder].astype(np.float32), 0.0, 1.0),
                     parts=out_parts, report={})


def _atlas_report(info: dict[str, Any], out: Unwrapped, options: UnwrapOptions, extent: float
                  ) -> dict[str, Any]:
    """The atlas figures of the report: charts, size, coverage, xatlas's own figures."""
    t = out.uvs[out.triangles].astype(np.float64)
    signed = ((t[:, 1, 0] - t[:, 0, 0]) * (t[:, 2, 1] - t[:, 0, 1])
              - (t[:, 1, 1] - t[:, 0, 1]) * (t[:, 2, 0] - t[:, 0, 0]))
    uv_area = 0.5 * float(np.abs(signed).sum())
    return {
        "charts": int(info["charts"]),
        "atlas_width": int(info["width"]), "atlas_height": int(info["height"]),
        "padding": options.padding,
        "texels_per_unit": float(f"{float(info['texels_per_unit']) / extent:.6g}"),
        # Share of the atlas that charts cover (xatlas's own figure counts padding as used).
        "utilization": round(uv_area, 4),
        "xatlas_utilization": round(float(info["utilization"]), 4),
        "fit_repacks": len(info["fit_tries"]),
        "fit_tries": info["fit_tries"],
        "chart_seconds": round(float(info["chart_seconds"]), 4),
        "mirrored_charts_fixed": int(info["mirrored_charts_fixed"]),
        "mirrored_faces": int((signed < 0).sum()),
        "xatlas_first_size": [info["xatlas_width"], info["xatlas_height"]],
    }


def unwrap_mesh(mesh: Mesh, options: UnwrapOptions = UnwrapOptions(), *, name: str = "mesh"
                ) -> tuple[Mesh, dict[str, Any]]:
    """The mesh with a new UV atlas, or unchanged (and said so) when it has UVs already.

    Positions, normals and every other per-vertex value are copied through xatlas's vertex
    mapping; tangents are dropped (they belong to the old UVs).

    Returns
    -------
    mesh : Mesh
    report : dict
        ``kept_existing_uvs`` and, after an unwrap, the counts of :func:`unwrap`.
    """
    if mesh.uvs is not None and not options.force:
        from nmbake.tangents import count_uv_charts

        return mesh, {"kept_existing_uvs": True, "triangles_in": mesh.n_triangles,
                      "triangles_out": mesh.n_triangles,
                      "charts": count_uv_charts(mesh.positions, mesh.uvs, mesh.triangles),
                      **distortion(mesh.positions, mesh.uvs, mesh.triangles)}
    res = unwrap(mesh.positions, mesh.triangles, mesh.normals, parts=mesh.parts,
                 options=options, name=name)
    out = mesh.take_vertices(res.vertex, res.triangles).replace(
        uvs=res.uvs, tangents=None, parts=res.parts if mesh.parts else ())
    return out, {"kept_existing_uvs": False, "replaced_uvs": mesh.uvs is not None,
                 **res.report}
