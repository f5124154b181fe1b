"""Benchmark of ``nmbake unwrap``: wrapper overhead against xatlas called directly, and times
per mesh size. Run::

    python -m nmbake.bench.peer_unwrap overhead            # 20k triangles, a few repeats
    python -m nmbake.bench.peer_unwrap sizes 20000 80000   # one run per size
    python -m nmbake.bench.peer_unwrap sizes 300000 1000000 --repeat 1
    python -m nmbake.bench.peer_unwrap sizes 8 --shape icosphere
        # (the 1.31M sphere xatlas crashes on)

Meshes are "scans": a torus grid with bumps at three scales and per-vertex noise, so xatlas
makes many charts as it does on real scans (a clean sphere charts in a few pieces and says
little). Results are printed as JSON lines.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import time

import numpy as np

from nmbake.unwrap import UnwrapOptions, unwrap


def scan_torus(triangles: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A bumpy, noisy torus of about ``triangles`` triangles (2 n m for an n x m grid)."""
    n = max(8, int(round(math.sqrt(triangles / 2 * 2.5))))
    m = max(4, int(round(triangles / 2 / n)))
    rng = np.random.default_rng(seed)
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    b = np.linspace(0, 2 * np.pi, m, endpoint=False)
    aa, bb = np.meshgrid(a, b, indexing="ij")
    r = 0.7 + 0.05 * np.sin(3 * aa) * np.cos(5 * bb) + 0.02 * np.sin(17 * aa + 11 * bb)
    r = r + 0.002 * rng.standard_normal(r.shape)
    big = 2.0
    pos = np.stack([(big + r * np.cos(bb)) * np.cos(aa), (big + r * np.cos(bb)) * np.sin(aa),
                    r * np.sin(bb)], axis=-1).reshape(-1, 3).astype(np.float32)
    i, j = np.meshgrid(np.arange(n), np.arange(m), indexing="ij")
    v00 = i * m + j
    v10 = ((i + 1) % n) * m + j
    v01 = i * m + (j + 1) % m
    v11 = ((i + 1) % n) * m + (j + 1) % m
    tri = np.concatenate([np.stack([v00, v10, v11], -1).reshape(-1, 3),
                          np.stack([v00, v11, v01], -1).reshape(-1, 3)])
    return pos, tri.astype(np.int64)


def xatlas_direct(pos, tri, nrm, opts: UnwrapOptions, texels_per_unit: float) -> dict:
    """One in-process xatlas call with the options the wrapper passes on."""
    import xatlas

    t0 = time.perf_counter()
    atlas = xatlas.Atlas()
    atlas.add_mesh(pos, tri.astype(np.uint32), nrm)
    co = xatlas.ChartOptions()
    for key in ("max_chart_area", "max_boundary_length", "normal_deviation_weight",
                "roundness_weight", "straightness_weight", "normal_seam_weight", "max_cost"):
        setattr(co, key, float(getattr(opts, key)))
    co.max_iterations = opts.max_iterations
    po = xatlas.PackOptions()
    po.padding = (opts.padding + 1) // 2
    po.resolution = opts.resolution
    po.texels_per_unit = texels_per_unit
    po.bilinear = opts.bilinear
    atlas.generate(co, po)
    vm, ind, uv = atlas.get_mesh(0)
    return {"seconds": time.perf_counter() - t0, "width": atlas.width, "height": atlas.height,
            "atlases": atlas.atlas_count, "charts": atlas.chart_count}


def overhead(args: argparse.Namespace) -> None:
    from nmbake.mesh import smooth_normals

    pos, tri = scan_torus(args.triangles)
    nrm = smooth_normals(pos, tri)
    opts = UnwrapOptions(resolution=args.resolution, chunk_triangles=0)
    rows = []
    for _ in range(args.repeat):
        full = unwrap(pos, tri, nrm, options=opts)
        tpu = full.report["texels_per_unit"]
        # Same options as the wrapper's final pack: a fixed scale, so neither searches.
        fixed = unwrap(pos, tri, nrm, options=dataclasses.replace(opts, texels_per_unit=tpu))
        direct_fixed = xatlas_direct(pos, tri, nrm, opts, tpu)
        direct_free = xatlas_direct(pos, tri, nrm, opts, 0.0)
        rows.append((full.report, fixed.report, direct_fixed, direct_free))
    # Best of the repeats, each measurement on its own (the machine is shared).
    best = [min(rows, key=lambda r, k=k: r[k]["seconds"])[k] for k in range(4)]
    full, fixed, dfix, dfree = best
    print(json.dumps({
        "bench": "overhead", "triangles": len(tri), "resolution": args.resolution,
        "repeat": args.repeat,
        "xatlas_direct_fixed_tpu_s": round(dfix["seconds"], 3),
        "wrapper_fixed_tpu_s": fixed["seconds"],
        "overhead_fixed_tpu": round(fixed["seconds"] / dfix["seconds"] - 1, 4),
        "xatlas_direct_estimated_tpu_s": round(dfree["seconds"], 3),
        "xatlas_direct_estimated_size": [dfree["width"], dfree["height"]],
        "wrapper_exact_s": full["seconds"],
        "wrapper_exact_repacks": full["fit_repacks"],
        "overhead_exact": round(full["seconds"] / dfree["seconds"] - 1, 4),
        "wrapper_size": [full["atlas_width"], full["atlas_height"]],
        # Within one run (immune to the machine's load changing between runs): everything the
        # wrapper does besides its first xatlas generate() (the call a direct user makes).
        "in_run_first_generate_s": full["chart_seconds"],
        "in_run_extra_s": round(full["seconds"] - full["chart_seconds"], 3),
        "in_run_overhead_exact": round((full["seconds"] - full["chart_seconds"])
                                       / full["chart_seconds"], 4),
        "in_run_overhead_fixed_tpu": round((fixed["seconds"] - fixed["chart_seconds"])
                                           / fixed["chart_seconds"], 4),
        "repack_s": round(sum(t["seconds"] for t in full["fit_tries"]), 3),
        "breakdown_fixed": {k: fixed[k] for k in ("clean_seconds", "worker_seconds",
                                                  "xatlas_seconds", "map_seconds")},
    }), flush=True)


def sizes(args: argparse.Namespace) -> None:
    for n in args.sizes:
        if args.shape == "icosphere":
            import trimesh

            ico = trimesh.creation.icosphere(subdivisions=n)
            pos, tri = ico.vertices.astype(np.float32), ico.faces.astype(np.int64)
        else:
            pos, tri = scan_torus(n)
        opts = UnwrapOptions(resolution=args.resolution,
                             chunk_triangles=args.chunk_triangles)
        best = None
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            res = unwrap(pos, tri, options=opts)
            wall = time.perf_counter() - t0
            if best is None or wall < best[0]:
                best = (wall, res.report)
        wall, r = best
        print(json.dumps({
            "bench": "size", "shape": args.shape, "triangles": len(tri),
            "chunk_triangles": args.chunk_triangles,
            "seconds": round(wall, 2), "xatlas_seconds": r["xatlas_seconds"],
            "chunks": r["chunks"], "charts": r["charts"],
            "size": [r["atlas_width"], r["atlas_height"]], "utilization": r["utilization"],
            "repacks": r["fit_repacks"], "area_stretch": [r["area_stretch_mean"],
                                                          r["area_stretch_worst"]],
            "angle_distortion": [r["angle_distortion_mean"], r["angle_distortion_worst"]],
        }), flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="what", required=True)
    o = sub.add_parser("overhead")
    o.add_argument("--triangles", type=int, default=20000)
    o.add_argument("--resolution", type=int, default=1024)
    o.add_argument("--repeat", type=int, default=3)
    s = sub.add_parser("sizes")
    s.add_argument("sizes", type=int, nargs="+")
    s.add_argument("--resolution", type=int, default=4096)
    s.add_argument("--chunk-triangles", type=int, default=UnwrapOptions().chunk_triangles)
    s.add_argument("--repeat", type=int, default=1)
    s.add_argument("--shape", choices=("scan", "icosphere"), default="scan",
                   help="icosphere: SIZES are subdivision levels (8: 1.31M triangles)")
    args = ap.parse_args()
    overhead(args) if args.what == "overhead" else sizes(args)


if __name__ == "__main__":
    main()
