"""``nmbake bench bake``: the bake against the analytic bumpy sphere per projection, and the
bake call's time by phase beside Embree alone on the same rays."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np

from nmbake.analytic import angle_deg
from nmbake.bench.peers import blender_note

BUMP_AMPLITUDE, BUMP_FREQUENCY = 0.05, 3.0  # the analytic high surface of the bake checks


def bake_error_vs_analytic(low: Any, result: Any, *, projection: str = "averaged",
                           bits: int = 16) -> np.ndarray:
    """Per texel: the angle between the shader's normal from the stored map and the analytic
    normal where that texel's centre ray meets the analytic bumpy sphere.

    The truth is computed independently of the bake's own ray hits: bisection on the implicit
    surface along the same ray, and its closed-form normal; the shader normal uses the
    rasteriser's frame interpolation (the validator's and a renderer's rule).
    """
    from nmbake.analytic import bumpy_sphere_normal, intersect_bumpy_sphere
    from nmbake.bake import averaged_normals, sample_points
    from nmbake.encoding import decode_normals, encode_normals
    from nmbake.raster import Raster, interpolate_frames, shade

    w, h = result.report["size"]
    stored = decode_normals(encode_normals(result.normals, bits=bits), bits=bits)
    tex, tri, bary, fine = sample_points(low.uvs, low.triangles, w, h)
    sub = Raster(width=w, height=h, index=tex, triangle=tri, bary=bary, coverage=fine.coverage)
    pos = sub.interpolate(low.positions, low.triangles).astype(np.float64)
    if projection == "averaged":
        out = sub.interpolate(averaged_normals(low.positions, low.normals),
                              low.triangles).astype(np.float64)
    else:
        p = low.positions[low.triangles].astype(np.float64)
        out = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])[tri]
    out /= np.linalg.norm(out, axis=1, keepdims=True)
    front, rear = result.report["max_front"], result.report["max_rear"]
    origins, dirs = pos + front * out, -out
    t = intersect_bumpy_sphere(origins, dirs, radius=1.0, amplitude=BUMP_AMPLITUDE,
                               frequency=BUMP_FREQUENCY, t_max=np.full(len(pos), front + rear))
    truth = bumpy_sphere_normal(origins + t[:, None] * dirs, radius=1.0,
                                amplitude=BUMP_AMPLITUDE, frequency=BUMP_FREQUENCY)
    frames = interpolate_frames(sub, low.triangles, low.normals, low.tangents)
    shaded = shade(stored.reshape(-1, 3)[tex].astype(np.float32), *frames)
    return angle_deg(shaded, truth)


def bake_spheres(*, rings: int = 16, subdivisions: int = 6) -> tuple[Any, Any]:
    """The bake case: a UV sphere (low, MikkTSpace frames) and the analytic bumpy sphere."""
    from nmbake.analytic import bumpy_sphere, uv_sphere
    from nmbake.mesh import make_mesh
    from nmbake.tangents import mesh_with_tangents

    p, t, n, uv = uv_sphere(rings, 2 * rings)
    low, _ = mesh_with_tangents(make_mesh(p, t, normals=n, uvs=uv))
    hp, ht, hn = bumpy_sphere(subdivisions, amplitude=BUMP_AMPLITUDE, frequency=BUMP_FREQUENCY)
    return low, make_mesh(hp, ht, normals=hn)


def bake_accuracy(*, size: int = 512, subdivisions: int = 6) -> list[dict[str, Any]]:
    """Samples per texel and projection modes against the analytic surface, and time per
    megatexel of the bake call."""
    from nmbake.bake import BakeOptions, bake_normals

    low, high = bake_spheres(subdivisions=subdivisions)
    bake_normals(low, high, options=BakeOptions(width=16, height=8))  # loads the compiled loops
    rows = []
    for projection in ("averaged", "hard"):
        for samples in (1, 4, 9):
            opts = BakeOptions(width=size, height=size // 2, samples=samples,
                               projection=projection, padding=0)
            t0 = time.perf_counter()
            res = bake_normals(low, high, options=opts)
            secs = time.perf_counter() - t0
            err = bake_error_vs_analytic(low, res, projection=projection)
            err = err[np.isfinite(err)]
            rows.append({"projection": projection, "samples": samples,
                         "mean_deg": float(err.mean()), "p99_deg": float(np.percentile(err, 99)),
                         "missed": res.report["texels_missed"],
                         "ms_per_mtexel": secs * 1e3 / (size * size / 2 / 1e6),
                         "rays_per_second_per_core": res.report["rays_per_second_per_core"]})
    return rows


def bake_speed(*, size: int = 2048, subdivisions: int = 7, rings: int = 16) -> dict[str, Any]:
    """The issue's case: a 2048 x 2048 map of a ~330k-triangle high mesh onto a ~1k-triangle
    UV sphere, bake call only, with its phases; beside it, Embree alone on the same rays in
    one thread (the bake's batches, no workers, no shading): Embree's own throughput.
    """
    from nmbake import _bake_kernels as kern
    from nmbake._bake_rays import build_scene
    from nmbake.bake import BakeOptions, averaged_normals, bake_normals, sample_points

    low, high = bake_spheres(rings=rings, subdivisions=subdivisions)
    t0 = time.perf_counter()
    res = bake_normals(low, high, options=BakeOptions(width=size, height=size))
    secs = time.perf_counter() - t0
    rep = res.report
    _, tri, bary, _ = sample_points(low.uvs, low.triangles, size, size)
    table = np.ascontiguousarray(np.concatenate(
        [low.positions, low.normals, averaged_normals(low.positions, low.normals)], axis=1),
        np.float32)
    org = np.empty((len(tri), 3), np.float32)
    drs = np.empty_like(org)
    tmax = np.empty(len(tri), np.float32)
    kern.ray_inputs(table, low.triangles.astype(np.int64), tri, bary, kern.AVERAGED,
                 np.float32(rep["max_front"]), np.float32(rep["max_rear"]),
                 np.zeros((1, 3), np.float32), org, drs, tmax)
    scene = build_scene(high.positions, high.triangles)
    scene.run(org[:1], drs[:1], output=1)  # Embree builds its BVH on the first call
    step = BakeOptions.batch  # the bake's batches, so both measure the same calls
    passes = []
    for _ in range(2):  # the second pass reuses the memory of the first: Embree, not faults
        t1 = time.perf_counter()
        for i in range(0, len(org), step):
            scene.run(org[i:i + step], drs[i:i + step], output=1)
        passes.append(time.perf_counter() - t1)
    alone = len(org) / min(passes)
    return {"size": size, "low_triangles": low.n_triangles, "high_triangles": high.n_triangles,
            "seconds": secs, **{k: rep[k] for k in rep if k.endswith("_seconds")},
            "rays": rep["rays"], "rays_per_second_per_core": rep["rays_per_second_per_core"],
            "embree_alone_rays_per_second": alone}


def measure_bake(*, quick: bool = False, progress: Callable[[str], None] | None = None
             ) -> dict[str, Any]:
    say = progress or (lambda _msg: None)
    say("bake accuracy")
    acc = bake_accuracy(size=128 if quick else 512, subdivisions=5 if quick else 6)
    say("bake speed")
    speed = bake_speed(size=256 if quick else 2048, subdivisions=5 if quick else 7)
    return {"accuracy": acc, "speed": speed}


def markdown_bake(res: dict[str, Any]) -> str:
    sp = res["speed"]
    lines = ["## bake", "",
             f"Speed: {sp['size']} x {sp['size']} map, {sp['high_triangles']} high triangles "
             f"onto {sp['low_triangles']} low triangles: {sp['seconds']:.2f} s for the bake call "
             f"(raster {sp['raster_seconds']:.2f}, setup and BVH {sp['setup_seconds']:.2f}, "
             f"trace {sp['trace_seconds']:.2f}, shade and pad {sp['shade_seconds']:.2f}); "
             f"{sp['rays']} rays, {sp['rays_per_second_per_core'] / 1e6:.2f} M rays/s per core "
             "of casting thread time during the bake (cast, back-face steps and shading in one "
             "compiled loop over Embree's query); Embree alone on the same rays in one thread: "
             f"{sp['embree_alone_rays_per_second'] / 1e6:.2f} M rays/s.", "",
             "Accuracy against the analytic bumpy sphere (16-bit map, per texel, the shader's "
             "normal against the closed-form normal where the texel's centre ray meets the "
             "surface):", "",
             "| projection | samples | mean deg | p99 deg | missed | ms per Mtexel |",
             "| --- | ---: | ---: | ---: | ---: | ---: |"]
    for r in res["accuracy"]:
        lines.append(f"| {r['projection']} | {r['samples']} | {r['mean_deg']:.4f} | "
                     f"{r['p99_deg']:.4f} | {r['missed']} | {r['ms_per_mtexel']:.0f} |")
    lines += ["", f"Peer: {blender_note('Cycles bake')}."]
    return "\n".join(lines) + "\n"
