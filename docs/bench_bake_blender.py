"""Bake the issue's case with nmbake and with Blender's Cycles, and compare (a check, not a test).

Usage::

    python docs/bench_bake_blender.py [--size 2048] [--blender-python PATH] [--out DIR]
                                      [--repeat 3]

The case: a 2048 x 2048 map of a ~330k-triangle bumpy sphere (``nmbake.analytic``) onto a
~1k-triangle UV sphere, tangent space, 1 sample per texel, the same extrusion (cage) for both.
It times ``nmbake bake`` end to end (a fresh process: start-up, reading both meshes, the bake,
writing a 16-bit PNG) and Blender's ``bpy.ops.object.bake(type="NORMAL")`` call alone (in a
Python that has the ``bpy`` module from PyPI, e.g. a venv made with ``pip install bpy``), then
compares the two maps on texels both cover: the angle between the decoded tangent-space
normals, and each one against the analytic normal. Each time is the best of ``--repeat`` runs,
the two tools taking turns so that a change in the machine's load affects both.

Blender is a peer for checking, never a dependency: without ``--blender-python`` (or when it
cannot import bpy) only nmbake runs.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

BLENDER_SCRIPT = r"""
import json, sys, time
import bpy
low, high, out, size, extrusion = sys.argv[-5:]
size, extrusion = int(size), float(extrusion)
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.wm.obj_import(filepath=low, forward_axis="Y", up_axis="Z")
low_obj = bpy.context.selected_objects[0]
bpy.ops.wm.ply_import(filepath=high, forward_axis="Y", up_axis="Z")
high_obj = bpy.context.selected_objects[0]
for ob in (low_obj, high_obj):
    for poly in ob.data.polygons:
        poly.use_smooth = True
scene = bpy.context.scene
scene.render.engine = "CYCLES"
scene.cycles.device = "CPU"
scene.cycles.samples = 1
img = bpy.data.images.new("bake", size, size, float_buffer=True, is_data=True)
mat = bpy.data.materials.new("bake")
mat.use_nodes = True
node = mat.node_tree.nodes.new("ShaderNodeTexImage")
node.image = img
mat.node_tree.nodes.active = node
low_obj.data.materials.clear()
low_obj.data.materials.append(mat)
bpy.ops.object.select_all(action="DESELECT")
high_obj.select_set(True)
low_obj.select_set(True)
bpy.context.view_layer.objects.active = low_obj
t0 = time.perf_counter()
bpy.ops.object.bake(type="NORMAL", use_selected_to_active=True, cage_extrusion=extrusion,
                    max_ray_distance=2 * extrusion, normal_space="TANGENT", margin=16,
                    use_clear=True)
seconds = time.perf_counter() - t0
img.filepath_raw = out
img.file_format = "OPEN_EXR"
img.save()
print("NMBAKE_RESULT " + json.dumps({"seconds": seconds, "threads": scene.render.threads}))
"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=2048)
    ap.add_argument("--blender-python", default=None, help="a Python with the bpy module")
    ap.add_argument("--out", type=Path, default=None, help="keep the maps in this folder")
    ap.add_argument("--repeat", type=int, default=3, help="runs of each tool (best)")
    args = ap.parse_args()

    from nmbake.bench import (
        BUMP_AMPLITUDE,
        BUMP_FREQUENCY,
        bake_error_vs_analytic,
        bake_spheres,
    )
    from nmbake.encoding import decode_normals
    from nmbake.io.images import read_image
    from nmbake.io.meshes import write_mesh
    from nmbake.mesh import make_mesh
    from nmbake.raster import rasterize

    low, high = bake_spheres(rings=16, subdivisions=7)
    work = args.out or Path(tempfile.mkdtemp(prefix="nmbake-bake-"))
    work.mkdir(parents=True, exist_ok=True)
    low_file = write_mesh(work / "low.obj", make_mesh(low.positions, low.triangles,
                                                      normals=low.normals, uvs=low.uvs))
    high_file = write_mesh(work / "high.ply", high)
    diag = float(np.linalg.norm(low.positions.max(0) - low.positions.min(0)))
    extrusion = 0.02 * diag  # nmbake's default
    ours = work / "nmbake.png"

    def run_ours() -> float:
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "nmbake", "bake", "--high", str(high_file),
                        "--low", str(low_file), "-o", str(ours), "--size", str(args.size),
                        "--bits", "16"], check=True, capture_output=True)
        return time.perf_counter() - t0

    run_ours()  # the first run after an install compiles nmbake's kernels: not timed
    theirs = work / "blender.exr"
    script = work / "blender_bake.py"
    script.write_text(BLENDER_SCRIPT)

    def run_blender() -> dict[str, float] | str:
        done = subprocess.run([str(args.blender_python), str(script), str(low_file),
                               str(high_file), str(theirs), str(args.size), str(extrusion)],
                              capture_output=True, text=True)
        line = next((x for x in done.stdout.splitlines() if x.startswith("NMBAKE_RESULT ")),
                    None)
        return (done.stderr or done.stdout)[-2000:] if line is None else json.loads(
            line.split(" ", 1)[1])

    ours_times, blender_runs = [], []
    for _ in range(max(args.repeat, 1)):
        ours_times.append(run_ours())
        if args.blender_python:
            blender_runs.append(run_blender())
    t_ours = min(ours_times)
    result: dict[str, object] = {
        "size": args.size, "low_triangles": low.n_triangles,
        "high_triangles": high.n_triangles, "extrusion": extrusion,
        "nmbake_end_to_end_seconds": round(t_ours, 3),
        "nmbake_end_to_end_runs": [round(t, 3) for t in ours_times],
        "bump": {"amplitude": BUMP_AMPLITUDE, "frequency": BUMP_FREQUENCY},
    }
    ours_px, _ = read_image(ours)
    n_ours = decode_normals(ours_px, bits=16)

    class _Res:  # what bake_error_vs_analytic reads from a bake result
        def __init__(self, normals: np.ndarray) -> None:
            self.normals = normals
            self.report = {"size": [args.size, args.size], "max_front": extrusion,
                           "max_rear": extrusion}

    cover = rasterize(low.uvs, low.triangles, args.size, args.size)
    err_ours = bake_error_vs_analytic(low, _Res(n_ours))
    result["nmbake_vs_analytic_mean_deg"] = float(np.nanmean(err_ours))

    if args.blender_python:
        failed = [r for r in blender_runs if isinstance(r, str)]
        if failed:
            result["blender_error"] = failed[0]
        else:
            seconds = min(float(r["seconds"]) for r in blender_runs)  # type: ignore[index]
            result["blender_bake_seconds"] = round(seconds, 3)
            result["blender_bake_runs"] = [round(float(r["seconds"]), 3)  # type: ignore[index]
                                           for r in blender_runs]
            result["speedup_vs_blender"] = round(seconds / t_ours, 2)
            px, _ = read_image(theirs)
            n_theirs = decode_normals(px[..., :3], bits=32)
            flat = n_theirs.reshape(-1, 3)[cover.index]
            mine = n_ours.reshape(-1, 3)[cover.index]
            a = mine / np.linalg.norm(mine, axis=1, keepdims=True)
            b = flat / np.maximum(np.linalg.norm(flat, axis=1, keepdims=True), 1e-12)
            ang = np.degrees(np.arccos(np.clip((a * b).sum(1), -1, 1)))
            result["nmbake_vs_blender_mean_deg"] = float(ang.mean())
            result["nmbake_vs_blender_p99_deg"] = float(np.percentile(ang, 99))
            result["blender_vs_analytic_mean_deg"] = float(np.nanmean(
                bake_error_vs_analytic(low, _Res(n_theirs))))
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
