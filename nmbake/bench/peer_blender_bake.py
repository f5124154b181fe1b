"""Bake with nmbake and with Blender, and compare time and maps (a check, not a test).

Usage::

    python -m nmbake.bench.peer_blender_bake [sculpt] --blender-python PY [--level 4] [--size 1024]
        [--repeat 3] [--out DIR] [--markdown FILE] [--formats obj,ply] [--one-thread]
    python -m nmbake.bench.peer_blender_bake spheres [--blender-python PY] [--size 2048]
        [--repeat 3] [--high-format ply|obj]

``sculpt`` (the whole job, issue 12): Blender makes the high mesh as sculpts are made
(Suzanne subdivided LEVEL times and displaced: ``../shared/tools/blender_make_sculpt.py``;
4: 252k, 5: 1.0M, 6: 4.0M triangles) and a game-style low mesh (Suzanne subdivided once,
3.9k triangles, Smart UV Project charts), both as OBJ (Z up). Then, taking turns, each
tool's whole job in a fresh process, timed from its start to its exit:
``nmbake bake --high HIGH --low LOW -o OUT.png --size SIZE --extrusion E --bits 8 --json``
and Blender's scripted job (``../shared/tools/blender_bake_whole_job.py``: import both OBJs,
Cycles bake selected-to-active with cage extrusion E and max ray distance 2E, margin 16,
save an 8-bit PNG). E is nmbake's default (2% of the low mesh's bounding-box diagonal).
Reported: best and all wall times, each tool's phases (nmbake's from its ``--json`` report,
Blender's from its script), peak memory of each process, the load average, and the angle
between the two maps on texels both cover (chart interiors, away from each chart's border
texels). ``--formats obj,ply`` also times nmbake on the binary PLY of the same high mesh
(Blender's job imports OBJ); ``--one-thread`` also times nmbake with ``--threads 1``.

``spheres`` (issue 6's case): a 2048 x 2048 map of a ~330k-triangle bumpy sphere
(:mod:`nmbake.analytic`) onto a ~1k-triangle UV sphere; ``nmbake bake`` end to end against
Blender's ``bpy.ops.object.bake`` call alone (only nmbake without ``--blender-python``).

PY is a Python with PyPI's ``bpy`` (``python -m venv v && v/bin/pip install bpy==5.0.1``).
Blender is a peer for checking, never a dependency of nmbake.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

TOOLS = Path(__file__).resolve().parents[3] / "shared" / "tools"

LOW_SCRIPT = r"""
import sys, bpy
out = sys.argv[-1]
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.mesh.primitive_monkey_add(size=2.0)
ob = bpy.context.active_object
sub = ob.modifiers.new('sub', 'SUBSURF'); sub.levels = 1; sub.render_levels = 1
bpy.ops.object.modifier_apply(modifier='sub')
bpy.ops.object.shade_smooth()
bpy.ops.object.modifier_add(type='TRIANGULATE')
bpy.ops.object.modifier_apply(modifier=ob.modifiers[0].name)
bpy.ops.object.mode_set(mode='EDIT'); bpy.ops.mesh.select_all(action='SELECT')
bpy.ops.uv.smart_project(island_margin=0.01)
bpy.ops.object.mode_set(mode='OBJECT')
bpy.ops.wm.obj_export(filepath=out, export_selected_objects=True, export_uv=True,
                      export_materials=False, forward_axis="Y", up_axis="Z")
"""


def timed(cmd: list[str]) -> tuple[float, str, str]:
    """Run ``cmd``; its wall seconds (start to exit), stdout and stderr."""
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode:
        raise RuntimeError(f"{cmd[0]} failed ({proc.returncode}): "
                           f"{(proc.stderr or proc.stdout)[-1500:]}")
    return wall, proc.stdout, proc.stderr


def peak_of(cmd: list[str]) -> tuple[float, float, str, str]:
    """``timed``, and the peak RSS (MB) of this child alone (GNU time's %M; 0 without it)."""
    gnu = Path("/usr/bin/time")
    if not gnu.exists():
        wall, out, err = timed(cmd)
        return wall, 0.0, out, err
    with tempfile.NamedTemporaryFile("r", suffix=".txt") as fh:
        wall, out, err = timed([str(gnu), "-f", "%M", "-o", fh.name, *cmd])
        return wall, int(fh.read().split()[-1]) / 1024, out, err


def make_inputs(py: str, level: int, work: Path) -> tuple[Path, Path, Path]:
    """The sculpt (OBJ and PLY) and the low mesh, made by Blender once per level."""
    stem = work / f"sculpt{level}"
    if not stem.with_suffix(".obj").exists():
        subprocess.run([py, str(TOOLS / "blender_make_sculpt.py"), str(level), str(stem)],
                       check=True, capture_output=True)
    low = work / "low.obj"
    if not low.exists():
        script = work / "make_low.py"
        script.write_text(LOW_SCRIPT)
        subprocess.run([py, str(script), str(low)], check=True, capture_output=True)
    return low, stem.with_suffix(".obj"), stem.with_suffix(".ply")


def map_agreement(ours: Path, theirs: Path, low: Path, size: int) -> dict[str, float]:
    """Angles between the two maps on chart interiors (texels whose 8 neighbours are also
    covered: the border texels are where the two bakers' coverage rules differ)."""
    from scipy.ndimage import binary_erosion

    from nmbake.encoding import decode_normals
    from nmbake.io.images import read_image
    from nmbake.io.meshes import read_mesh
    from nmbake.raster import rasterize

    mesh = read_mesh(low)
    inside = np.zeros(size * size, bool)
    inside[rasterize(mesh.uvs, mesh.triangles, size, size).index] = True
    inside = binary_erosion(inside.reshape(size, size), np.ones((3, 3), bool))
    a = decode_normals(read_image(ours)[0][..., :3], bits=8)[inside]
    b = decode_normals(read_image(theirs)[0][..., :3], bits=8)[inside]
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b /= np.maximum(np.linalg.norm(b, axis=1, keepdims=True), 1e-12)
    ang = np.degrees(np.arccos(np.clip((a * b).sum(1), -1, 1)))
    return {"texels": int(inside.sum()), "mean_deg": round(float(ang.mean()), 4),
            "median_deg": round(float(np.median(ang)), 4),
            "p99_deg": round(float(np.percentile(ang, 99)), 4),
            "over_5_deg_percent": round(float((ang > 5).mean() * 100), 3)}


def sculpt(args: argparse.Namespace) -> dict[str, Any]:
    from nmbake.io.meshes import read_mesh

    work = args.out or Path(tempfile.mkdtemp(prefix="nmbake-sculpt-"))
    work.mkdir(parents=True, exist_ok=True)
    low, high_obj, high_ply = make_inputs(args.blender_python, args.level, work)
    lm = read_mesh(low)
    extrusion = round(0.02 * float(np.linalg.norm(lm.positions.max(0) - lm.positions.min(0))),
                      5)
    highs = {"obj": high_obj, "ply": high_ply}
    formats = [f for f in args.formats.split(",") if f in highs]
    ours, theirs = work / "nmbake.png", work / "blender.png"

    def nmbake(high: Path, *extra: str) -> dict[str, Any]:
        wall, peak, out, _ = peak_of([sys.executable, "-m", "nmbake", "--json", "bake",
                                      "--high", str(high), "--low", str(low), "-o", str(ours),
                                      "--size", str(args.size), "--bits", "8",
                                      "--extrusion", str(extrusion), *extra])
        rep = json.loads(out)["steps"][0]
        return {"wall": wall, "peak_mb": peak, "phases": rep["phases"],
                "inside": rep["seconds"], "read_mb_per_second": rep["read"]["high"][
                    "mb_per_second"], "threads": rep["threads"], "rays": rep["rays"],
                "missed_fraction": rep["missed_fraction"]}

    def blender() -> dict[str, Any]:
        wall, peak, out, _ = peak_of([args.blender_python, str(TOOLS /
                                                               "blender_bake_whole_job.py"),
                                      str(low), str(high_obj), str(theirs), str(args.size),
                                      str(extrusion)])
        line = next(x for x in out.splitlines() if x.startswith("BLENDER "))
        words = line.split()[1:]
        return {"wall": wall, "peak_mb": peak,
                "phases": {words[i]: float(words[i + 1]) for i in range(0, len(words), 2)}}

    nmbake(high_obj)  # the first run after an install compiles nmbake's kernels: not timed
    runs: dict[str, list[dict[str, Any]]] = {f"nmbake_{f}": [] for f in formats}
    if args.one_thread:
        runs[f"nmbake_{formats[0]}_1_thread"] = []
    runs["blender_obj"] = []
    load = [os.getloadavg()[0]]
    for _ in range(max(args.repeat, 1)):
        for f in formats:
            runs[f"nmbake_{f}"].append(nmbake(highs[f]))
        if args.one_thread:
            runs[f"nmbake_{formats[0]}_1_thread"].append(nmbake(highs[formats[0]], "--threads",
                                                                "1"))
        runs["blender_obj"].append(blender())
        load.append(os.getloadavg()[0])
    nmbake(high_obj)  # the map compared is the OBJ bake's
    best = {k: min(v, key=lambda r: r["wall"]) for k, v in runs.items()}
    out: dict[str, Any] = {
        "case": f"sculpt level {args.level}", "size": args.size, "extrusion": extrusion,
        "high_triangles": read_mesh(high_ply).n_triangles, "low_triangles": lm.n_triangles,
        "high_obj_mb": round(high_obj.stat().st_size / 1e6, 1),
        "high_ply_mb": round(high_ply.stat().st_size / 1e6, 1),
        "load_average_1min": [round(x, 2) for x in load], "cpus": os.cpu_count(),
        "best": best, "walls": {k: [round(r["wall"], 3) for r in v] for k, v in runs.items()},
        "speedup": {k: round(best["blender_obj"]["wall"] / best[k]["wall"], 2)
                    for k in best if k.startswith("nmbake")},
        "agreement": map_agreement(ours, theirs, low, args.size),
    }
    return out


def markdown(res: dict[str, Any]) -> str:
    best = res["best"]
    lines = [f"### {res['case']}: {res['high_triangles']:,} triangles "
             f"(OBJ {res['high_obj_mb']} MB, PLY {res['high_ply_mb']} MB) onto "
             f"{res['low_triangles']:,}, {res['size']}²", "",
             f"Load average (1 min) before and after each round: {res['load_average_1min']} on "
             f"{res['cpus']} cores. Extrusion {res['extrusion']}.", "",
             "| whole job | best wall s | all runs | peak MB | speed-up vs Blender |",
             "| --- | ---: | --- | ---: | ---: |"]
    for k, r in best.items():
        lines.append(f"| {k.replace('_', ' ')} | {r['wall']:.2f} | "
                     f"{', '.join(f'{w:.2f}' for w in res['walls'][k])} | {r['peak_mb']:.0f} | "
                     f"{res['speedup'].get(k, 1.0):.2f}x |")
    lines += ["", "Phases of the best runs (seconds; nmbake's high-mesh read and BVH run in a "
                  "thread beside the low mesh's read, tangents and rasterising):", ""]
    for k, r in best.items():
        lines.append(f"- {k.replace('_', ' ')}: " + ", ".join(
            f"{p} {v:.3f}" for p, v in r["phases"].items()))
    ag = res["agreement"]
    lines += ["", f"Maps (8-bit) on {ag['texels']:,} chart-interior texels: mean "
                  f"{ag['mean_deg']}°, median {ag['median_deg']}°, p99 {ag['p99_deg']}°, "
                  f"{ag['over_5_deg_percent']}% over 5°.", ""]
    return "\n".join(lines)


def spheres(args: argparse.Namespace) -> dict[str, Any]:
    from nmbake.bench.bake import bake_spheres
    from nmbake.io.meshes import write_mesh
    from nmbake.mesh import make_mesh

    low, high = bake_spheres(rings=16, subdivisions=7)
    work = args.out or Path(tempfile.mkdtemp(prefix="nmbake-bake-"))
    work.mkdir(parents=True, exist_ok=True)
    low_file = write_mesh(work / "low.obj", make_mesh(low.positions, low.triangles,
                                                      normals=low.normals, uvs=low.uvs))
    high_file = write_mesh(work / f"high.{args.high_format}", high)
    extrusion = 0.02 * float(np.linalg.norm(low.positions.max(0) - low.positions.min(0)))
    ours, theirs = work / "nmbake.png", work / "blender.exr"
    script = work / "blender_bake.py"
    script.write_text(SPHERES_SCRIPT)
    cmd = [sys.executable, "-m", "nmbake", "bake", "--high", str(high_file), "--low",
           str(low_file), "-o", str(ours), "--size", str(args.size), "--bits", "16"]
    timed(cmd)  # compiles nmbake's kernels after an install: not timed
    ours_t, blender_t = [], []
    for _ in range(max(args.repeat, 1)):
        ours_t.append(timed(cmd)[0])
        if args.blender_python:  # without Blender only nmbake runs
            _, out, _ = timed([args.blender_python, str(script), str(low_file), str(high_file),
                               str(theirs), str(args.size), str(extrusion)])
            line = next(x for x in out.splitlines() if x.startswith("NMBAKE_RESULT "))
            blender_t.append(json.loads(line.split(" ", 1)[1])["seconds"])
    res = {"case": "spheres", "size": args.size, "high_triangles": high.n_triangles,
           "high_format": args.high_format,
           "nmbake_end_to_end_runs": [round(t, 3) for t in ours_t],
           "blender_bake_call_runs": [round(t, 3) for t in blender_t],
           "load_average_1min": round(os.getloadavg()[0], 2)}
    if blender_t:
        res["speedup_vs_bake_call"] = round(min(blender_t) / min(ours_t), 2)
    return res


SPHERES_SCRIPT = r"""
import json, sys, time
import bpy
low, high, out, size, extrusion = sys.argv[-5:]
size, extrusion = int(size), float(extrusion)
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.wm.obj_import(filepath=low, forward_axis="Y", up_axis="Z")
low_obj = bpy.context.selected_objects[0]
(bpy.ops.wm.obj_import if high.endswith(".obj") else bpy.ops.wm.ply_import)(
    filepath=high, forward_axis="Y", up_axis="Z")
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
print("NMBAKE_RESULT " + json.dumps({"seconds": seconds}))
"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("case", nargs="?", default="sculpt", choices=["sculpt", "spheres"])
    ap.add_argument("--blender-python", default=None, help="a Python with the bpy module")
    ap.add_argument("--level", type=int, default=4, help="sculpt subdivisions (4: 252k tris)")
    ap.add_argument("--size", type=int, default=None, help="map size (1024 / 2048)")
    ap.add_argument("--repeat", type=int, default=3, help="runs of each tool (best)")
    ap.add_argument("--formats", default="obj", help="high-mesh formats for nmbake: obj,ply")
    ap.add_argument("--high-format", default="ply", choices=["ply", "obj"],
                    help="spheres: the high mesh's file format")
    ap.add_argument("--one-thread", action="store_true",
                    help="also time nmbake casting on one thread (the first format)")
    ap.add_argument("--out", type=Path, default=None, help="keep the files in this folder")
    ap.add_argument("--markdown", type=Path, default=None, help="append a section here")
    args = ap.parse_args()
    if args.case == "sculpt" and not (TOOLS.is_dir() and args.blender_python):
        sys.exit(f"the sculpt case needs --blender-python and {TOOLS} (Blender's scripts)")
    args.size = args.size or (1024 if args.case == "sculpt" else 2048)
    res = sculpt(args) if args.case == "sculpt" else spheres(args)
    print(json.dumps(res, indent=2))
    if args.markdown and args.case == "sculpt":
        with open(args.markdown, "a") as fh:
            fh.write(markdown(res) + "\n")


if __name__ == "__main__":
    main()
