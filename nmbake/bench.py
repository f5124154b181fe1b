"""The measurements behind ``nmbake bench``: speed against accuracy, with in-run baselines.

Every speed figure is a ratio against a baseline timed in the same process (or the same
command), so the numbers travel between machines; the absolute times are recorded beside them
with the machine they came from. Nothing here asserts: tests check the numbers for sense.
"""

from __future__ import annotations

import datetime
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
import tracemalloc
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from nmbake.analytic import angle_deg, normals_from_gradients, quantise, wave_field
from nmbake.bench_peers import (
    as_fast,
    blender_note,
    gltf_transform_tangents,
    gltf_transform_unwrap,
    markdown_gltf_transform,
    markdown_nvtt,
    markdown_unwrap_peers,
    nvtt_accuracy,
    xatlas_alone,
)
from nmbake.heightmap import NormalOptions, height_to_normal

H2N_FILTERS = ("auto", "central", "central4", "sobel", "scharr", "prewitt", "fft")


def best_time(fn: Callable[[], Any], repeats: int) -> float:
    """The fastest of ``repeats`` runs of ``fn`` in seconds (the least disturbed one)."""
    best = float("inf")
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def machine() -> dict[str, Any]:
    """Where the numbers came from."""
    import OpenImageIO
    import scipy

    return {
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpus": os.cpu_count(),
        # Other work on the machine slows every figure; the ratios less than the times.
        "load_average_1min": round(os.getloadavg()[0], 2),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "openimageio": OpenImageIO.__version__,
    }


def h2n_speed(*, size: int = 8192, repeats: int = 3, filters: tuple[str, ...] = (
        "auto", "central", "central4", "sobel")) -> dict[str, Any]:
    """16-bit heights to 8-bit normals in memory, against copying the input and filling the
    output (the memory traffic any implementation must pay), and peak extra memory."""
    rng = np.random.default_rng(0)
    h = rng.integers(0, 65536, size=(size, size), dtype=np.uint16)

    def baseline() -> None:
        h.copy()
        np.empty((size, size, 3), np.uint8).fill(0)

    base = best_time(baseline, repeats)
    rows = []
    for name in filters:
        opts = NormalOptions(filter=name, bits=8)
        t = best_time(lambda o=opts: height_to_normal(h, options=o), repeats)
        tracemalloc.start()
        _, report = height_to_normal(h, options=opts)
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        rows.append({
            "filter": name,
            "chosen": report["filter"],
            "seconds": t,
            "ratio_to_baseline": t / base,
            "mpx_per_s": size * size / t / 1e6,
            "peak_mib": peak / 2**20,
        })
    return {
        "size": size,
        "input_mib": h.nbytes / 2**20,
        "output_mib": size * size * 3 / 2**20,
        "baseline_seconds": base,
        "filters": rows,
    }


def h2n_accuracy(
    *,
    size: int = 256,
    wavelengths: tuple[float, ...] = (4, 8, 16, 32),
    depths: tuple[int, ...] = (8, 16),
    filters: tuple[str, ...] = H2N_FILTERS,
    time_size: int = 1024,
) -> list[dict[str, Any]]:
    """RMS and p99 angular error of every filter against the analytic normal.

    Periodic band-limited surfaces (plane waves, every wavelength >= ``wavelength`` texels,
    RMS slope 0.5) stored at each depth, with ``wrap`` edges so borders add no error; the
    time per megapixel is measured on a ``time_size`` square at 16 bit.
    """
    rows = []
    rng = np.random.default_rng(1)
    big = rng.integers(0, 65536, size=(time_size, time_size), dtype=np.uint16)
    ms_per_mpx = {}
    for name in filters:
        opts = NormalOptions(filter=name, edges="wrap", bits=8)
        t = best_time(lambda o=opts: height_to_normal(big, options=o), 3)
        ms_per_mpx[name] = t * 1e3 / (time_size * time_size / 1e6)
    for lam in wavelengths:
        h, dcol, drow, s = wave_field(size, min_wavelength=lam, slope=0.5, seed=int(lam))
        truth = normals_from_gradients(s * dcol, s * drow)
        for bits in depths:
            stored = quantise(h, bits)
            for name in filters:
                n, rep = height_to_normal(stored, options=NormalOptions(
                    filter=name, edges="wrap", strength=s, bits=32, signed=True))
                err = angle_deg(n, truth)
                rows.append({
                    "filter": name,
                    "chosen": rep["filter"],
                    "wavelength": lam,
                    "input_bits": bits,
                    "rms_deg": float(np.sqrt((err**2).mean())),
                    "p99_deg": float(np.percentile(err, 99)),
                    "ms_per_mpx": ms_per_mpx[name],
                })
    return rows


def h2n_end_to_end(*, size: int = 2048, repeats: int = 3) -> dict[str, Any]:
    """The whole command on an 8-bit PNG, against ``nvcompress -tonormal`` on the same file,
    and the CLI's own start-up (``nmbake --version``: Python, imports, click)."""
    from nmbake.io.images import write_image

    exe = [sys.executable, "-m", "nmbake"]
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        h, _, _, _ = wave_field(size, min_wavelength=16, waves=12, seed=3)
        src = write_image(d / "h.png", quantise(h, 8)[..., None])
        startup = best_time(
            lambda: subprocess.run([*exe, "--version"], check=True, capture_output=True), 5)
        ours = best_time(lambda: subprocess.run(
            [*exe, "height2normal", str(src), "-o", str(d / "n.png"), "--strength", "8"],
            check=True, capture_output=True), repeats)
        result: dict[str, Any] = {"size": size, "startup_seconds": startup,
                                  "nmbake_seconds": ours}
        nv = shutil.which("nvcompress")
        if nv:
            theirs = best_time(lambda: subprocess.run(
                [nv, "-tonormal", "-rgb", "-nomips", str(src), str(d / "n.dds")],
                check=True, capture_output=True), repeats)
            result["nvcompress_seconds"] = theirs
            result["speedup_vs_nvcompress"] = theirs / ours
        else:
            result["nvcompress_seconds"] = None
            result["note"] = "nvcompress not found (apt-get install libnvtt-bin)"
    return result


def run_height2normal(*, quick: bool = False, size: int | None = None,
                      progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """All height2normal measurements; ``quick`` shrinks them to seconds for CI."""
    say = progress or (lambda _msg: None)
    speed_size = size or (1024 if quick else 8192)
    say(f"height2normal speed at {speed_size} x {speed_size}")
    speed = h2n_speed(size=speed_size, repeats=2 if quick else 3)
    say("height2normal accuracy")
    acc = h2n_accuracy(size=128 if quick else 256,
                       wavelengths=(8, 16) if quick else (4, 8, 16, 32),
                       time_size=256 if quick else 1024)
    say("height2normal end to end")
    e2e = h2n_end_to_end(size=512 if quick else 2048, repeats=1 if quick else 3)
    say("height2normal peer: nvcompress")
    nvtt = nvtt_accuracy(size=128 if quick else 256,
                         wavelengths=(8, 16) if quick else (4, 8, 16, 32))
    return {"speed": speed, "accuracy": acc, "end_to_end": e2e, "peers": {"nvcompress": nvtt}}


def markdown_height2normal(res: dict[str, Any]) -> str:
    """The height2normal results as Markdown tables."""
    sp = res["speed"]
    lines = [
        "## height2normal",
        "",
        f"Speed: {sp['size']} x {sp['size']} 16-bit heights to 8-bit normals in memory. "
        f"Baseline (copy the input, fill a uint8 output): {sp['baseline_seconds']:.3f} s.",
        "",
        "| filter | chosen | seconds | x baseline | Mpx/s | peak MiB (input "
        f"{sp['input_mib']:.0f}, output {sp['output_mib']:.0f}) |",
        "| --- | --- | ---: | ---: | ---: | ---: |",
    ]
    for r in sp["filters"]:
        lines.append(f"| {r['filter']} | {r['chosen']} | {r['seconds']:.3f} | "
                     f"{r['ratio_to_baseline']:.2f} | {r['mpx_per_s']:.0f} | "
                     f"{r['peak_mib']:.0f} |")
    e = res["end_to_end"]
    lines += ["", f"End to end, {e['size']} x {e['size']} 8-bit PNG: nmbake "
              f"{e['nmbake_seconds']:.3f} s (start-up {e['startup_seconds']:.3f} s)"]
    if e.get("nvcompress_seconds"):
        lines[-1] += (f", nvcompress -tonormal {e['nvcompress_seconds']:.3f} s: "
                      f"{as_fast(e['nmbake_seconds'], e['nvcompress_seconds'], 'nvcompress')}.")
    else:
        lines[-1] += f"; {e.get('note', '')}."
    lines += ["", "Accuracy: RMS / p99 angular error (degrees) against the analytic normal of "
              "periodic band-limited surfaces (every wavelength >= lambda texels, RMS slope "
              "0.5), wrap edges, float output.", ""]
    acc = res["accuracy"]
    keys = sorted({(r["wavelength"], r["input_bits"]) for r in acc})
    head = "| filter | ms/Mpx | " + " | ".join(f"lambda {w:g}, {b}-bit" for w, b in keys) + " |"
    lines += [head, "| --- | ---: | " + " | ".join("---:" for _ in keys) + " |"]
    for name in dict.fromkeys(r["filter"] for r in acc):
        cells = []
        for k in keys:
            r = next(x for x in acc if x["filter"] == name and
                     (x["wavelength"], x["input_bits"]) == k)
            label = f"{r['rms_deg']:.3f} / {r['p99_deg']:.3f}"
            if name == "auto":
                label += f" ({r['chosen']})"
            cells.append(label)
        ms = next(x["ms_per_mpx"] for x in acc if x["filter"] == name)
        lines.append(f"| {name} | {ms:.1f} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n" + markdown_nvtt(res, keys)


# ---------------------------------------------------------------------------------------------
# tangents

TAN_METHODS = ("mikktspace", "lengyel", "face")
REFERENCE_MESHES = ("cube", "cube_flat", "sphere", "mirror_grid", "degenerate_uv", "doomcone",
                    "doomcone_smooth", "crangeract", "tangeract", "obliterated",
                    "rancid_geometry")


def find_reference() -> Path | None:
    """``shared/reference/mikktspace`` beside the repository or the working folder, if any."""
    here = Path(__file__).resolve()
    for base in (here.parents[2], Path.cwd().parent, Path.cwd()):
        cand = base / "shared" / "reference" / "mikktspace"
        if cand.is_dir():
            return cand
    return None


def _angles(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    a = a.astype(np.float64)
    b = b.astype(np.float64)
    return np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=1), (a * b).sum(1)))


def tan_accuracy(*, refinements: tuple[int, ...] = (16, 32, 64, 128),
                 time_quads: int = 256) -> list[dict[str, Any]]:
    """Every method against the exact dP/du of a parametric torus as it is refined (vertices
    off the u seam), and its time per million triangles on a ``time_quads`` torus."""
    from nmbake.analytic import torus
    from nmbake.tangents import compute_tangents

    rows = []
    tp, tn, tuv, ttri, _, _ = torus(time_quads, time_quads // 2)
    for method in TAN_METHODS:
        t = best_time(lambda m=method: compute_tangents(tp, tn, tuv, ttri, method=m), 3)
        per_m = t / (len(ttri) / 1e6)
        for n in refinements:
            p, nrm, uv, tri, dpdu, interior = torus(n, n // 2)
            tang, src, _, _ = compute_tangents(p, nrm, uv, tri, method=method)
            err = _angles(tang[:, :3], dpdu[src])[interior[src]]
            rows.append({"method": method, "quads_around": n, "triangles": len(tri),
                         "rms_deg": float(np.sqrt((err**2).mean())),
                         "max_deg": float(err.max()), "seconds_per_mtri": per_m})
    return rows


def tan_reference(reference: Path | None = None) -> list[dict[str, Any]] | None:
    """Every method against the C MikkTSpace outputs, at the corners the issue compares
    (non-degenerate in 3D and UV, reference tangent unit and orthogonal to the normal)."""
    from nmbake.tangents import compute_corner_frames

    ref = reference or find_reference()
    if ref is None:
        return None
    rows = []
    for method in TAN_METHODS:
        worst, total, count, flips = 0.0, 0.0, 0, 0
        for name in REFERENCE_MESHES:
            path = ref / f"{name}.npz"
            if not path.exists():
                continue
            with np.load(path) as d:
                pos, nrm, uv = d["position"], d["normal"], d["uv"]
                rt, rw = d["tangent"].reshape(-1, 3), d["sign"].reshape(-1)
            f = len(pos)
            frames, _, _ = compute_corner_frames(pos.reshape(-1, 3), nrm.reshape(-1, 3),
                                                 uv.reshape(-1, 2),
                                                 np.arange(3 * f).reshape(f, 3), method=method)
            mine = frames.reshape(-1, 4)
            p = pos.astype(np.float64)
            t = uv.astype(np.float64)
            a3 = np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
            auv = ((t[:, 1, 0] - t[:, 0, 0]) * (t[:, 2, 1] - t[:, 0, 1])
                   - (t[:, 1, 1] - t[:, 0, 1]) * (t[:, 2, 0] - t[:, 0, 0]))
            n = nrm.reshape(-1, 3).astype(np.float64)
            nl = np.linalg.norm(n, axis=1)
            nu = n / np.where(nl > 0, nl, 1)[:, None]
            rl = np.linalg.norm(rt, axis=1)
            ok = (np.repeat((a3 > 0) & (auv != 0), 3) & (np.abs(rl - 1) < 1e-4)
                  & (np.abs((rt * nu).sum(1)) < 1e-4) & (nl > 0))
            ang = _angles(mine[ok, :3], rt[ok])
            worst = max(worst, float(ang.max(initial=0)))
            total += float(ang.sum())
            count += int(ok.sum())
            flips += int((np.sign(mine[ok, 3]) != np.sign(rw[ok])).sum())
        rows.append({"method": method, "corners": count, "mean_deg": total / max(count, 1),
                     "max_deg": worst, "sign_mismatches": flips})
    return rows


def run_tangents(*, quick: bool = False, reference: Path | None = None,
                 progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    say = progress or (lambda _msg: None)
    say("tangents accuracy and speed")
    acc = tan_accuracy(refinements=(16, 32) if quick else (16, 32, 64, 128),
                       time_quads=64 if quick else 512)
    say("tangents against the C reference")
    ref = tan_reference(reference)
    say("tangents peer: gltf-transform")
    peer = gltf_transform_tangents(refinements=(16, 32) if quick else (16, 32, 64, 128),
                                   time_quads=64 if quick else 512, repeats=1 if quick else 3,
                                   nmbake_exe=[sys.executable, "-m", "nmbake"])
    return {"accuracy": acc, "reference": ref, "peers": {"gltf_transform": peer}}


def markdown_tangents(res: dict[str, Any]) -> str:
    lines = ["## tangents", "",
             "Against the exact dP/du of a parametric torus (vertices off the u seam), RMS / max "
             "degrees, and time per million triangles (computation alone):", ""]
    acc = res["accuracy"]
    ns = sorted({r["quads_around"] for r in acc})
    lines.append("| method | s per M triangles | " + " | ".join(f"{n} quads" for n in ns) + " |")
    lines.append("| --- | ---: | " + " | ".join("---:" for _ in ns) + " |")
    for m in dict.fromkeys(r["method"] for r in acc):
        rs = [next(r for r in acc if r["method"] == m and r["quads_around"] == n) for n in ns]
        lines.append(f"| {m} | {rs[0]['seconds_per_mtri']:.2f} | "
                     + " | ".join(f"{r['rms_deg']:.3f} / {r['max_deg']:.3f}" for r in rs) + " |")
    lines += markdown_gltf_transform(res, ns)
    ref = res.get("reference")
    lines.append("")
    if ref:
        lines += ["Against the C MikkTSpace reference (11 meshes; corners of non-degenerate "
                  "triangles where it gives a unit tangent orthogonal to the normal):", "",
                  "| method | corners | mean deg | max deg | sign mismatches |",
                  "| --- | ---: | ---: | ---: | ---: |"]
        for r in ref:
            lines.append(f"| {r['method']} | {r['corners']} | {r['mean_deg']:.4f} | "
                         f"{r['max_deg']:.4f} | {r['sign_mismatches']} |")
    else:
        lines.append("The C MikkTSpace reference (shared/reference/mikktspace) was not found.")
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------------------------
# bake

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
    from nmbake.bake import (
        BakeOptions,
        _build_scene,
        averaged_normals,
        bake_normals,
        sample_points,
    )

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
    scene = _build_scene(high.positions, high.triangles)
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


def run_bake(*, quick: bool = False, progress: Callable[[str], None] | None = None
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


# ---------------------------------------------------------------------------------------------
# unwrap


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


def run_unwrap(*, quick: bool = False, progress: Callable[[str], None] | None = None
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
