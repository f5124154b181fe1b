"""Benchmark of ``nmbake batch``: throughput by worker count, per-job overhead, Dask.

Makes N height maps (default 200 of 1024 x 1024, 8 bit) once in a temporary folder, then runs
``height2normal {path} -o {dir}/{stem}_n.png`` over all of them:

- with ``--jobs 1`` and ``--jobs 2`` (each job gets cores / jobs threads, the default), and with
  ``--jobs 1 --threads-per-job 1`` (a strictly serial baseline);
- per-job overhead: the batch's wall time per job with one worker, minus the time the same job
  takes when run directly in a warm process (no worker, no pipe, no skip check); and the wall
  time per job of a batch of tiny (8 x 8) maps, where nearly all of it is overhead;
- the same batch through a 2-worker ``dask.distributed.LocalCluster`` on loopback (when dask is
  installed).

Each batch is run with ``--force`` so every job runs. Usage::

    python -m nmbake.bench.batch_throughput [--count 200] [--size 1024] [--repeat 1]
        [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from nmbake import batch
from nmbake.cli.batch import ClickChain
from nmbake.io.images import write_image

WORDS = ["height2normal", "{path}", "-o", "{dir}/{stem}_n.png"]


def make_maps(folder: Path, count: int, size: int, seed: int = 0) -> None:
    """Smooth-ish random terrain: a few octaves of upsampled noise, 8 bit."""
    rng = np.random.default_rng(seed)
    octaves = sorted({min(n, size) for n in (32, 128, size)})
    for i in range(count):
        h = np.zeros((size, size), np.float32)
        for octave in octaves:
            noise = rng.random((octave, octave), dtype=np.float32)
            reps = size // octave
            h += np.kron(noise, np.ones((reps, reps), np.float32)) * (octaves[0] / octave)
        h = (h - h.min()) / max(1e-6, float(h.max() - h.min()))
        write_image(folder / f"m{i:04d}_h.png", (h * 255 + 0.5).astype(np.uint8)[..., None])


def run_batch_cli(folder: Path, *extra: str) -> dict:
    """One ``nmbake --json batch --force`` over the folder; its summary."""
    cmd = [sys.executable, "-m", "nmbake", "--json", "batch", "--force", *extra,
           "--glob", "*_h.png", "--", *WORDS]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=folder, capture_output=True, text=True, timeout=3600)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"batch failed ({proc.returncode}): {proc.stderr[-2000:]}")
    summary = json.loads(proc.stdout)["steps"][0]
    job_seconds = [r["seconds"] for r in summary["results"]]
    return {"wall_s": round(wall, 3), "batch_s": summary["seconds"], "jobs": summary["jobs"],
            "done": summary["done"], "workers": summary["workers"],
            "worker_start_s": summary.get("worker_start_seconds"),
            "job_s_mean": round(float(np.mean(job_seconds)), 4),
            "jobs_per_s": round(summary["jobs"] / summary["seconds"], 3)}


CONTROL = "import time\nt = time.perf_counter()\ns = 0\nfor i in range(8_000_000):\n    s += i\n" \
          "print(time.perf_counter() - t)"


def machine_ceiling() -> float:
    """Throughput of 2 processes over 1 on a plain CPU loop: what the machine gives right now.

    On a quiet 2-core machine this is near 2; other people's runs on a shared machine lower it,
    and the batch's own speed-up cannot beat it.
    """
    one = float(subprocess.run([sys.executable, "-c", CONTROL], capture_output=True,
                               text=True, check=True).stdout)
    procs = [subprocess.Popen([sys.executable, "-c", CONTROL], stdout=subprocess.PIPE,
                              text=True) for _ in range(2)]
    two = max(float(p.communicate()[0]) for p in procs)
    return 2 * one / two


def direct_job_seconds(folder: Path, sample: int, threads: int) -> float:
    """Mean time of a job run in this (warm) process, without a batch around it."""
    paths = sorted(folder.glob("*_h.png"))[:sample]
    batch.run_words(batch.expand_template(WORDS, paths[0].name), cwd=str(folder),
                    chain=ClickChain(), threads=threads)  # warm up imports and caches
    t0 = time.perf_counter()
    for p in paths:
        result = batch.run_words(batch.expand_template(WORDS, p.name), cwd=str(folder),
                                 chain=ClickChain(), threads=threads)
        assert result["status"] == "done", result
    return (time.perf_counter() - t0) / len(paths)


def _local_cases(results: dict, best: Callable[..., dict]) -> None:
    """``--jobs`` 1 (one thread, all threads) and 2, and the machine's own 2-over-1 ceiling."""
    cases = {
        "jobs1_serial": ("--jobs", "1", "--threads-per-job", "1"),
        "jobs1": ("--jobs", "1"),
        "jobs2": ("--jobs", "2"),
    }
    ceilings = [machine_ceiling()]
    for name, extra in cases.items():
        results[name] = best(*extra)
        print(f"{name:14} {results[name]}", flush=True)
    ceilings.append(machine_ceiling())
    results["machine_ceiling_2_over_1"] = [round(c, 3) for c in ceilings]
    print(f"machine ceiling (2 plain CPU loops / 1), before and after: "
          f"{results['machine_ceiling_2_over_1']}", flush=True)
    results["speedup_jobs2_vs_jobs1"] = round(
        results["jobs1"]["batch_s"] / results["jobs2"]["batch_s"], 3)
    results["speedup_jobs2_vs_serial"] = round(
        results["jobs1_serial"]["batch_s"] / results["jobs2"]["batch_s"], 3)


def _overheads(results: dict, best: Callable[..., dict], big: Path, tiny: Path,
               count: int) -> None:
    """What batch adds per job: against the job run directly, and on tiny maps."""
    direct = direct_job_seconds(big, min(20, count), threads=1)
    per_job = results["jobs1_serial"]["batch_s"] / count
    results["direct_job_s"] = round(direct, 4)
    results["overhead_per_job_s"] = round(per_job - direct, 4)
    results["tiny_jobs1"] = best("--jobs", "1", "--threads-per-job", "1", folder=tiny)
    results["tiny_per_job_s"] = round(results["tiny_jobs1"]["batch_s"] / count, 4)
    print(f"direct job {direct:.4f} s; batch per job {per_job:.4f} s; overhead "
          f"{results['overhead_per_job_s']:.4f} s; tiny-map batch per job "
          f"{results['tiny_per_job_s']:.4f} s", flush=True)


def _dask_case(results: dict, best: Callable[..., dict], big: Path) -> None:
    """Two Dask workers of one thread each, on this machine, against ``--jobs 2``."""
    try:
        from distributed import LocalCluster
    except ImportError:
        print("dask is not installed: skipping the LocalCluster case")
        return
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      host="127.0.0.1", dashboard_address=None) as cluster:
        addr = cluster.scheduler_address
        run_batch_cli(big, "--scheduler", addr)  # warm: workers start their children
        results["dask2"] = best("--scheduler", addr)
    results["dask2_vs_jobs2"] = round(
        results["jobs2"]["batch_s"] / results["dask2"]["batch_s"], 3)
    print(f"{'dask2':14} {results['dask2']}", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--count", type=int, default=200)
    ap.add_argument("--size", type=int, default=1024)
    ap.add_argument("--repeat", type=int, default=1, help="Runs of each case (best kept).")
    ap.add_argument("--json", dest="json_out", default=None)
    args = ap.parse_args()
    cores = batch.default_jobs()
    root = Path(tempfile.mkdtemp(prefix="nmbake-bench-batch-"))
    results: dict = {"count": args.count, "size": args.size, "cores": cores,
                     "cpu": os.uname().machine}
    try:
        big, tiny = root / "big", root / "tiny"
        big.mkdir()
        tiny.mkdir()
        t0 = time.perf_counter()
        make_maps(big, args.count, args.size)
        make_maps(tiny, args.count, 8)
        results["generate_s"] = round(time.perf_counter() - t0, 2)
        print(f"{args.count} maps of {args.size}^2 made in {results['generate_s']} s "
              f"({cores} cores)", flush=True)

        def best(*extra: str, folder: Path = big) -> dict:
            runs = [run_batch_cli(folder, *extra) for _ in range(args.repeat)]
            return min(runs, key=lambda r: r["batch_s"])

        _local_cases(results, best)
        _overheads(results, best, big, tiny, args.count)
        _dask_case(results, best, big)
        print(f"speedup --jobs 2 / --jobs 1: {results['speedup_jobs2_vs_jobs1']}x "
              f"(vs serial: {results['speedup_jobs2_vs_serial']}x)")
        if args.json_out:
            Path(args.json_out).write_text(json.dumps(results, indent=2) + "\n")
    finally:
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
