"""``nmbake bench height2normal``: every filter's speed, memory and error on analytic waves,
end to end against nvcompress (``peers.nvtt_accuracy`` is the peer's error)."""

from __future__ import annotations

import shutil
import subprocess
import sys
import tempfile
import tracemalloc
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from nmbake.analytic import angle_deg, normals_from_gradients, quantise, wave_field
from nmbake.bench import best_time
from nmbake.bench.peers import as_fast, markdown_nvtt, nvtt_accuracy
from nmbake.heightmap import NormalOptions, height_to_normal

H2N_FILTERS = ("auto", "central", "central4", "sobel", "scharr", "prewitt", "fft")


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
    from nmbake.bench.peer_png import make_height  # the same map as the issue 14 benchmark

    exe = [sys.executable, "-m", "nmbake"]
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        src = make_height(d, size)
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


def measure_height2normal(*, quick: bool = False, size: int | None = None,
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
