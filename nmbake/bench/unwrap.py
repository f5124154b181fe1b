"""``nmbake bench unwrap``: xatlas through nmbake per cluster size (time against distortion),
beside xatlas alone and gltf-transform."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from nmbake.bench.peers import gltf_transform_unwrap, markdown_unwrap_peers, xatlas_alone


def unwrap_accuracy(*, quads: int = 100, chunks: tuple[int, ...] = (2_000, 5_000, 20_000),
                    resolution: int = 1024) -> list[dict[str, Any]]:
    """xatlas through nmbake on a torus (``quads x quads/2``), one row per cluster size: time
    per million triangles against area stretch and angle distortion, and the atlas it made."""
    from nmbake.analytic import torus
    from nmbake.unwrap import UnwrapOptions, unwrap

    p, n, _, tri, _, _ = torus(quads, quads // 2)
    rows = []
    for chunk in chunks:
        opts = UnwrapOptions(resolution=resolution, chunk_triangles=chunk)
        t0 = time.perf_counter()
        res = unwrap(p, tri, n, options=opts)
        secs = time.perf_counter() - t0
        r = res.report
        rows.append({"chunk_triangles": chunk, "triangles": len(tri), "charts": r["charts"],
                     "clusters": r["chunks"],
                     "seconds_per_mtri": secs / (len(tri) / 1e6),
                     "area_stretch_mean": r["area_stretch_mean"],
                     "area_stretch_worst": r["area_stretch_worst"],
                     "angle_distortion_mean": r["angle_distortion_mean"],
                     "utilization": r["utilization"],
                     "atlas": [r["atlas_width"], r["atlas_height"]]})
    return rows


def measure_unwrap(*, quick: bool = False, progress: Callable[[str], None] | None = None
               ) -> dict[str, Any]:
    say = progress or (lambda _msg: None)
    say("unwrap distortion and speed")
    if quick:
        acc = unwrap_accuracy(quads=32, chunks=(256, 1_024), resolution=256)
    else:
        acc = unwrap_accuracy()
    say("unwrap peers: xatlas alone, gltf-transform")
    quads = 32 if quick else 100
    return {"accuracy": acc, "peers": {
        "xatlas": xatlas_alone(quads=quads, resolution=256 if quick else 1024),
        "gltf_transform": gltf_transform_unwrap(quads=quads)}}


def markdown_unwrap(res: dict[str, Any]) -> str:
    lines = ["## unwrap", "",
             "xatlas through nmbake on a torus, by cluster size (one xatlas call per cluster): "
             "area stretch and angle distortion against the 3D surface (1 = none).", "",
             "| cluster triangles | triangles | clusters | charts | s per M triangles | area "
             "stretch mean / worst | angle distortion mean | atlas | used |",
             "| ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- | ---: |"]
    for r in res["accuracy"]:
        lines.append(f"| {r['chunk_triangles']} | {r['triangles']} | {r['clusters']} | "
                     f"{r['charts']} | {r['seconds_per_mtri']:.1f} | "
                     f"{r['area_stretch_mean']:.3f} / {r['area_stretch_worst']:.3f} | "
                     f"{r['angle_distortion_mean']:.3f} | {r['atlas'][0]} x {r['atlas'][1]} | "
                     f"{r['utilization']:.2f} |")
    lines += markdown_unwrap_peers(res)
    return "\n".join(lines) + "\n"
