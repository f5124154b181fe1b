"""The xatlas call, in a process of its own (started by :mod:`nmbake.unwrap`).

xatlas can crash (segfault) or run for hours; running it here keeps the parent alive to report
one clear error. Protocol: the parent starts ``python -m nmbake._xatlas_worker`` (which imports
numpy and xatlas while the parent cleans the mesh), then writes one line to its stdin: the job
folder. The folder holds ``job.json`` (options, chunk sizes) and ``positions.npy``,
``normals.npy``, ``triangles.npy`` (the chunks one after another, triangles indexed per chunk).
The worker writes ``out_*.npy`` and ``result.json`` there and exits 0; a problem it can name
goes to ``error.txt`` with exit status 3.

Only numpy and xatlas are imported: this module must stay cheap to start.
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import xatlas

FAULT_ENV = "NMBAKE_TEST_XATLAS_FAULT"
"""Test hook: ``abort`` makes the worker abort (as a segfault would), ``sleep`` makes it hang."""


class Misfit(Exception):
    """The charts cannot be packed into one atlas of the requested size."""


def _chart_options(o: dict[str, Any]) -> Any:
    co = xatlas.ChartOptions()
    for key in ("max_chart_area", "max_boundary_length", "normal_deviation_weight",
                "roundness_weight", "straightness_weight", "normal_seam_weight", "max_cost"):
        setattr(co, key, float(o[key]))
    co.max_iterations = int(o["max_iterations"])
    co.fix_winding = False
    return co


def _pack_options(o: dict[str, Any], resolution: int, texels_per_unit: float) -> Any:
    po = xatlas.PackOptions()
    # xatlas pads each chart on its own, so two charts end up 2 x padding apart; nmbake's
    # padding is the gap between charts (measured: xatlas padding 4 leaves 8 empty texels).
    po.padding = (int(o["padding"]) + 1) // 2
    po.resolution = int(resolution)
    po.texels_per_unit = float(texels_per_unit)
    po.bilinear = bool(o["bilinear"])
    po.bruteForce = False  # far too slow on real meshes (minutes at 20k triangles)
    po.blockAlign = False
    return po


def _collect(atlas: Any, n_meshes: int) -> tuple[Any, Any, Any, Any]:
    """Concatenate xatlas's output meshes: (mesh id, vertex in mesh, uv, triangles)."""
    mesh_id, vert, uvs, tris = [], [], [], []
    base = 0
    for i in range(n_meshes):
        vm, ind, uv = atlas.get_mesh(i)
        mesh_id.append(np.full(len(vm), i, dtype=np.int32))
        vert.append(vm.astype(np.int64))
        uvs.append(uv)
        tris.append(ind.reshape(-1, 3).astype(np.int64) + base)
        base += len(vm)
    return (np.concatenate(mesh_id), np.concatenate(vert), np.concatenate(uvs),
            np.concatenate(tris))


def _chart_ids(atlas: Any, n_meshes: int) -> list[Any]:
    """Each output vertex's chart, per mesh, numbered over all meshes (xatlas numbers charts
    per mesh); -1 for vertices of faces xatlas ignored (degenerate to its tolerance)."""
    charts, base = [], 0
    for i in range(n_meshes):
        raw = atlas.get_mesh_vertex_assignment(i)[1].astype(np.int64)
        cid = np.where((raw >= 0) & (raw < 2**31), raw + base, -1)
        charts.append(cid)
        base = int(cid.max()) + 1 if (cid >= 0).any() else base
    return charts


def _fit(job: dict[str, Any], first: Any, meshes: tuple[Any, ...], info: dict[str, Any]
         ) -> tuple[tuple[Any, ...], dict[str, Any]]:
    """Repack the charts of ``first`` until they fill one ``resolution``² atlas.

    xatlas sizes an atlas from texels per unit, not the other way round, so the charts found
    once are packed again (as a UV mesh: packing only, no charting) at other texels per unit
    until the largest scale that still fits one atlas is bracketed within ``fit_tolerance``.
    """
    o = job["options"]
    res = int(o["resolution"])
    mesh_id, vert, uv, tri = meshes
    packer = _Packer(_unmirrored_charts(job, first, uv, tri, info), tri, o)
    xpad = (int(o["padding"]) + 1) // 2
    # Measured (tori, spheres; 512..4096 texels): the largest scale that fits is 0.90..1.02
    # times this guess, so the search starts just below it.
    t = (0.97 * float(first.texels_per_unit) * res / max(first.width, first.height)
         / np.sqrt(first.atlas_count))
    budget = int(o["fit_tries"])
    coarse = False
    k = next((k for k in (4, 2) if res // k >= 1024 and res % k == 0 and xpad % k == 0), 1)
    if k > 1:
        # Bracket on an atlas k times smaller (1/k² of the packing work), then pack once or
        # twice at full size (the small atlas fits 0..5 % less, and packing is not monotonic
        # in the scale, so aiming above costs more packs than it gains; measured).
        lo, _ = packer.bracket(t / k, res // k, xpad // k, budget, first_fit=False)
        t = k * lo if lo is not None else t
        budget = max(2, budget - len(packer.tries))
        coarse = lo is not None
    lo, atlas = packer.bracket(t, res, xpad, budget, first_fit=coarse)
    best = None
    if atlas is not None:
        vm2, ind2, uv2 = atlas.get_mesh(0)
        best = (mesh_id[vm2], vert[vm2], uv2 * np.float32(atlas.width / res),
                ind2.reshape(-1, 3).astype(np.int64))
        info.update(width=res, height=res, texels_per_unit=lo, atlas_count=1,
                    utilization=float(atlas.get_utilization(0)) * atlas.width
                    * atlas.height / res**2)
    info["fit_tries"] = packer.tries
    if best is None:
        raise Misfit(f"{int(first.chart_count)} charts with {o['padding']} texels of padding do "
                     f"not fit one {res}x{res} atlas (tried {len(packer.tries)} scales); "
                     "raise --resolution, lower --padding or make fewer charts (--max-cost)")
    return best, info


def _unmirrored_charts(job: dict[str, Any], first: Any, uv: Any, tri: Any,
                       info: dict[str, Any]) -> Any:
    """The charts of the first pack in surface units (float32), every one in the surface's
    winding; counts the charts it mirrored back in ``info``."""
    tpu0 = float(first.texels_per_unit)
    # Charts in surface units (xatlas scaled them by tpu0 and normalised by the atlas size).
    chart_uv = uv.astype(np.float64) * [first.width, first.height] / tpu0
    # xatlas mirrors some charts (about half, at random); mirror those back so every chart
    # keeps the surface's winding (tangent w = +1 throughout, as artists expect).
    chart = np.concatenate(job["_charts"])
    t = chart_uv[tri]
    signed = ((t[:, 1, 0] - t[:, 0, 0]) * (t[:, 2, 1] - t[:, 0, 1])
              - (t[:, 1, 1] - t[:, 0, 1]) * (t[:, 2, 0] - t[:, 0, 0]))
    has = chart[tri[:, 0]] >= 0
    per_chart = np.bincount(chart[tri[has, 0]], weights=signed[has],
                            minlength=int(chart.max()) + 1)
    flip = (chart >= 0) & (per_chart[np.maximum(chart, 0)] < 0)
    chart_uv[flip, 0] *= -1
    info["mirrored_charts_fixed"] = int((per_chart < 0).sum())
    return chart_uv.astype(np.float32)


class _Packer:
    """Packs fixed charts (a UV mesh) into atlases at chosen scales; keeps a row per try."""

    def __init__(self, chart_uv: Any, tri: Any, o: dict[str, Any]) -> None:
        self.chart_uv, self.tri, self.o = chart_uv, tri, o
        self.tol = float(o["fit_tolerance"])
        self.tries: list[dict[str, Any]] = []

    def pack(self, t: float, size: int, pad: int) -> tuple[bool, Any]:
        """Pack at ``t`` texels per unit into ``size``²: (fits one atlas, the atlas)."""
        t_try = time.perf_counter()
        atlas = xatlas.Atlas()
        atlas.add_uv_mesh(self.chart_uv, self.tri.astype(np.uint32))
        po = _pack_options(self.o, size, t)
        po.padding = pad
        # Rotations only: xatlas's "rotate_charts" also transposes charts, which mirrors them.
        po.rotate_charts = False
        atlas.generate(_chart_options(self.o), po)
        fits = atlas.atlas_count == 1
        self.tries.append({"size": size, "texels_per_unit": round(t, 4), "fits": fits,
                           "seconds": round(time.perf_counter() - t_try, 4)})
        return fits, atlas

    def bracket(self, t: float, size: int, pad: int, budget: int, first_fit: bool
                ) -> tuple[float | None, Any]:
        """Largest fitting scale within the tolerance (or the first that fits), and its atlas."""
        tol = self.tol
        lo = hi = None  # texels per unit known to fit / known not to fit
        best = None
        fails = 0
        for _ in range(budget):
            fits, atlas = self.pack(t, size, pad)
            if fits:
                lo, best = t, atlas
                if first_fit:
                    break
            else:
                hi = t
                fails += 1
            if lo is not None and hi is not None and hi / lo < 1 + tol:
                break
            if hi is None:
                t *= 1 + 1.5 * tol
            elif lo is None:
                # Just below first; then fast, so that charts that can never fit (too many
                # for the padding) are found out in a few packs.
                t *= 1 - tol if fails == 1 or first_fit else 0.6
            else:
                t = float(np.sqrt(lo * hi))
        return lo, best


def run(folder: Path) -> dict[str, Any]:
    """Chart and pack the job in ``folder``; write the outputs there; return the info."""
    job = json.loads((folder / "job.json").read_text())
    o = job["options"]
    pos = np.load(folder / "positions.npy")
    nrm = np.load(folder / "normals.npy")
    tri = np.load(folder / "triangles.npy")
    fault = os.environ.get(FAULT_ENV, "")
    if fault == "abort":
        os.abort()
    if fault == "sleep":
        time.sleep(3600)
    start = time.perf_counter()
    atlas = xatlas.Atlas()
    v0 = f0 = 0
    for nv, nf in job["chunks"]:
        atlas.add_mesh(pos[v0:v0 + nv], tri[f0:f0 + nf], nrm[v0:v0 + nv])
        v0 += nv
        f0 += nf
    res = int(o["resolution"])
    tpu = float(o["texels_per_unit"])
    # With a scale to search, the first pack only has to place the charts somewhere: at
    # xatlas's default size (about 1024 square) it costs a sixteenth of a 4096 pack.
    search = tpu == 0 and res > 0
    first_res = 0 if search and res > 1024 else res
    atlas.generate(_chart_options(o), _pack_options(o, first_res, tpu))
    meshes = _collect(atlas, len(job["chunks"]))
    job["_charts"] = _chart_ids(atlas, len(job["chunks"]))
    info: dict[str, Any] = {"charts": int(atlas.chart_count), "mirrored_charts_fixed": 0,
                            "xatlas_width": int(atlas.width),
                            "xatlas_height": int(atlas.height),
                            "xatlas_atlas_count": int(atlas.atlas_count),
                            "xatlas_texels_per_unit": float(atlas.texels_per_unit),
                            "chart_seconds": time.perf_counter() - start}
    fits = atlas.atlas_count == 1 and (res == 0 or max(atlas.width, atlas.height) <= res)
    if search and fits and max(atlas.width, atlas.height) * (1 + float(o["fit_tolerance"])) < res:
        fits = False  # it fits, but leaves more than the tolerance of the atlas unused
    if tpu > 0 and not fits:
        raise Misfit(f"at {tpu:g} texels per unit the charts need {atlas.atlas_count} atlases of "
                     f"{atlas.width}x{atlas.height}; lower --texels-per-unit, raise --resolution "
                     "or leave --texels-per-unit out to have it chosen")
    if fits:
        mesh_id, vert, uv, tris = meshes
        width, height = (res, res) if res else (int(atlas.width), int(atlas.height))
        uv = uv * np.array([atlas.width / width, atlas.height / height], dtype=np.float32)
        meshes = (mesh_id, vert, uv, tris)
        info.update(width=width, height=height, texels_per_unit=float(atlas.texels_per_unit),
                    atlas_count=1, utilization=float(atlas.get_utilization(0)) * atlas.width
                    * atlas.height / (width * height), fit_tries=[])
    else:
        meshes, info = _fit(job, atlas, meshes, info)
    for name, arr in zip(("mesh", "vertex", "uv", "triangles"), meshes, strict=True):
        np.save(folder / f"out_{name}.npy", np.ascontiguousarray(arr))
    info["xatlas_seconds"] = time.perf_counter() - start
    (folder / "result.json").write_text(json.dumps(info))
    return info


def _die_with_parent() -> None:
    """On Linux, have the kernel kill this process when the parent dies (even by SIGKILL)."""
    if not sys.platform.startswith("linux"):
        return
    import ctypes
    import signal

    parent = os.getppid()
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGKILL, 0, 0, 0)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return
    if os.getppid() != parent:  # the parent died before the call
        os._exit(1)


def main() -> int:
    """Wait for the job folder on stdin, run it, exit 0 (or 3 with ``error.txt``)."""
    _die_with_parent()
    line = sys.stdin.readline().strip()
    if not line:
        return 2
    folder = Path(line)
    try:
        run(folder)
    except Misfit as exc:
        (folder / "error.txt").write_text(str(exc))
        return 3
    return 0


if __name__ == "__main__":
    sys.exit(main())
