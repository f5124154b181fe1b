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
    return {"speed": speed, "accuracy": acc, "end_to_end": e2e}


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
                      f"{e['speedup_vs_nvcompress']:.1f} x faster.")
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
    return "\n".join(lines) + "\n"


def chart_height2normal(res: dict[str, Any], path: Path) -> Path | None:
    """Time per megapixel against RMS error, one point per filter and input depth."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    acc = [r for r in res["accuracy"] if r["filter"] != "auto"]
    lam = 8 if any(r["wavelength"] == 8 for r in acc) else acc[0]["wavelength"]
    fig, ax = plt.subplots(figsize=(7, 4.5), dpi=110)
    for bits, marker in ((8, "o"), (16, "s")):
        pts = [r for r in acc if r["wavelength"] == lam and r["input_bits"] == bits]
        ax.scatter([r["ms_per_mpx"] for r in pts], [max(r["rms_deg"], 1e-4) for r in pts],
                   marker=marker, label=f"{bits}-bit heights")
        for r in pts:
            ax.annotate(r["filter"], (r["ms_per_mpx"], max(r["rms_deg"], 1e-4)),
                        textcoords="offset points", xytext=(4, 3), fontsize=8)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("time per megapixel (ms, 16-bit in, 8-bit out)")
    ax.set_ylabel(f"RMS normal error (degrees), wavelengths >= {lam:g} texels")
    ax.set_title("height2normal: speed against accuracy")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def _h2n_cell(fn: Callable[[], tuple[np.ndarray, dict[str, Any]]],
              judge: Callable[[np.ndarray, dict[str, Any]], str]) -> str:
    """Run one stability case: ``ok ...``, ``fallback ...`` or ``fails: ...`` (with why)."""
    from nmbake.errors import NmbakeError

    try:
        out, report = fn()
    except NmbakeError as exc:
        return f"refused (exit {exc.exit_code}): {str(exc).split(';')[0]}"
    except Exception as exc:  # a crash is what this table exists to show
        return f"fails: {type(exc).__name__}: {exc}"
    if not np.isfinite(out).all():
        return "fails: non-finite output"
    return judge(out, report)


def h2n_stability(
    filters: tuple[str, ...] = (*H2N_FILTERS, "scales 2"),
) -> dict[str, dict[str, str]]:
    """Every height2normal filter on the cases where derivative filters break.

    Each case runs for real; a cell says ``ok`` with what was measured, ``fallback`` with the
    rule that applied, or ``fails`` / ``refused`` with how.
    """
    rng = np.random.default_rng(0)
    flat_code = np.array([128, 128, 255], np.uint8)

    def flat_judge(out: np.ndarray, _: dict[str, Any]) -> str:
        return "ok: exactly (128, 128, 255)" if (out == flat_code).all() else "fails: not flat"

    def err_judge(truth: np.ndarray, limit: float, crop: int = 0) -> Callable[
            [np.ndarray, dict[str, Any]], str]:
        inner = (slice(None), slice(crop, truth.shape[1] - crop))

        def judge(out: np.ndarray, _: dict[str, Any]) -> str:
            e = angle_deg(out[inner], truth[inner])
            rms = float(np.sqrt((e**2).mean()))
            word = "ok" if rms <= limit else "poor"
            return f"{word}: RMS {rms:.2f} deg, max {float(e.max()):.2f} deg"
        return judge

    def seam_judge(tiled: np.ndarray, single: np.ndarray) -> str:
        diff = np.abs(tiled.astype(np.int64) - np.tile(single, (2, 2, 1)).astype(np.int64))
        if diff.max() == 0:
            return "ok: tiles exactly (16-bit codes)"
        return f"ok: tiles within {diff.max()} code(s) at {(diff > 0).mean():.1e} of texels"

    def valid_judge(out: np.ndarray, report: dict[str, Any]) -> str:
        lengths = np.linalg.norm(out.astype(np.float64), axis=-1)
        if np.abs(lengths - 1).max() > 1e-4 or (out[..., 2] < 0).any():
            return "fails: non-unit or back-facing normals"
        clipped = report.get("clipped_min_z", 0)
        if clipped:
            return f"fallback: --min-z clamped {clipped} texels"
        return f"ok: unit, max tilt {report['max_tilt_deg']:.1f} deg"

    # a smooth ramp (0.3 of an 8-bit step per texel) stored at 8 bit: banding
    ramp = np.tile(np.arange(512) * (0.3 / 255), (64, 1))
    ramp_truth = normals_from_gradients(np.full(ramp.shape, 0.3 / 255 * 40),
                                        np.zeros(ramp.shape))
    h, _, _, s = wave_field(64, min_wavelength=8, seed=11)
    bump = np.exp(-((np.arange(64) - 32.0) ** 2)[:, None] / 50 - ((np.arange(64) - 32.0)
                                                                   ** 2)[None, :] / 50)
    noise = rng.random((33, 47)).astype(np.float32)
    nan = np.zeros((16, 16), np.float32)
    nan[5, 5] = np.nan

    def opts(name: str, **kw: Any) -> NormalOptions:
        edges = kw.pop("edges", "wrap" if name == "fft" else "clamp")
        if name.startswith("scales "):
            bands = tuple((float(b), 1.0) for b in name.split()[1].split(","))
            return NormalOptions(scales=bands, edges=edges, **kw)
        return NormalOptions(filter=name, edges=edges, **kw)

    table: dict[str, dict[str, str]] = {}
    for name in filters:
        row: dict[str, str] = {}
        row["flat (constant) height"] = _h2n_cell(
            lambda n=name: height_to_normal(np.full((32, 32), 77, np.uint8),
                                            options=opts(n, bits=8)), flat_judge)
        row["8-bit banding (smooth ramp)"] = _h2n_cell(
            lambda n=name: height_to_normal(quantise(ramp, 8), options=opts(
                n, strength=40.0, bits=32, signed=True)),
            err_judge(ramp_truth, 1.0, crop=8))
        row["extreme strength (S = 1e5)"] = _h2n_cell(
            lambda n=name: height_to_normal(bump.astype(np.float32), options=opts(
                n, strength=1e5, bits=32, signed=True)), valid_judge)
        row["extreme strength with --min-z 0.2"] = _h2n_cell(
            lambda n=name: height_to_normal(bump.astype(np.float32), options=opts(
                n, strength=1e5, min_z=0.2, bits=32, signed=True)), valid_judge)
        row["1 x 1 image"] = _h2n_cell(
            lambda n=name: height_to_normal(np.zeros((1, 1), np.uint8), options=opts(n)),
            valid_judge)
        row["odd, non-square (33 x 47)"] = _h2n_cell(
            lambda n=name: height_to_normal(noise, options=opts(n, bits=32, signed=True)),
            valid_judge)
        row["thin (1 x 64)"] = _h2n_cell(
            lambda n=name: height_to_normal(noise[:1], options=opts(n, bits=32, signed=True)),
            valid_judge)
        row["wrap seam (tiled 2 x 2 vs tiled output)"] = _h2n_cell(
            lambda n=name: height_to_normal(np.tile(quantise(h, 16), (2, 2)), options=opts(
                n, edges="wrap", strength=s, bits=16)),
            lambda out, _r, n=name: seam_judge(out, height_to_normal(quantise(h, 16), options=opts(
                n, edges="wrap", strength=s, bits=16))[0]))
        row["NaN in float heights"] = _h2n_cell(
            lambda n=name: height_to_normal(nan, options=opts(n)), valid_judge)
        table[name] = row
    return table


def markdown_stability(title: str, table: dict[str, dict[str, str]]) -> str:
    """A method-by-case table (methods as rows)."""
    cases = list(next(iter(table.values())))
    lines = [f"## {title}", "", "| method | " + " | ".join(cases) + " |",
             "| --- | " + " | ".join("---" for _ in cases) + " |"]
    for method, row in table.items():
        cells = [row[c].replace("|", "/") for c in cases]
        lines.append(f"| {method} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
