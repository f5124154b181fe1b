"""Benchmark ``nmbake height2normal`` end to end against ``nvcompress -tonormal`` (issue 14).

Usage: ``python -m nmbake.bench.peer_png [--size 2048] [--repeat 7] [--json out.json]``

One run, one machine, the same 8-bit PNG height map (``nmbake.analytic.wave_field``, as
``nmbake bench``'s end-to-end row): interleaved ``--repeat`` times,

- ``nmbake height2normal H.png -o N.png --strength 8`` in a fresh process (process start to
  file written: start-up, read, compute, PNG write);
- ``nvcompress -tonormal -rgb -nomips H.png N.dds`` (NVIDIA Texture Tools 2, clamped edges);
- ``nvcompress -tonormal -rgb -nomips -repeat H.png N.dds`` (tiling edges, about 2.8x slower);
- ``nmbake --version`` (the CLI's start-up alone: Python, imports, click).

Then the phases, in fresh processes (median of the repeats): interpreter start, imports, read,
compute, write with nmbake's PNG writer (``nmbake.io.png``), and the same pixels written by
libpng (OpenImageIO, zlib level 1, "up" filter: the writer before) for comparison. The load
average (``os.getloadavg``) is sampled before and after: on a shared machine the ratios of
the same run mean more than the seconds.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

PHASES = r"""
import sys, time
entry = time.time()
launch, src, out, ref = float(sys.argv[1]), sys.argv[2], sys.argv[3], sys.argv[4]
import nmbake.cli.height2normal  # noqa: F401  what the command imports
from nmbake.heightmap import NormalOptions, height_to_normal
from nmbake.io.images import read_image, write_image
t_imports = time.time()
pixels, _ = read_image(src)
t_read = time.time()
normals, _ = height_to_normal(pixels[..., 0], options=NormalOptions(strength=8.0, bits=8))
t_compute = time.time()
write_image(out, normals, attributes={"nmbake:convention": "opengl"})
t_write = time.time()
from nmbake.bench.peer_png import write_libpng
t0 = time.time()
write_libpng(ref, normals)
t_libpng = time.time() - t0
print({"interpreter": entry - launch, "imports": t_imports - entry, "read": t_read - t_imports,
       "compute": t_compute - t_read, "write": t_write - t_compute, "write_libpng": t_libpng})
"""


def write_libpng(path: str | Path, pixels: Any) -> None:
    """Write 8/16-bit ``pixels`` with libpng (OpenImageIO): zlib level 1, the "up" filter on
    every row (the writer nmbake used before :mod:`nmbake.io.png`), for comparisons."""
    import numpy as np
    import OpenImageIO as oiio

    px = pixels if pixels.ndim == 3 else pixels[:, :, None]
    fmt = oiio.UINT8 if px.dtype == np.uint8 else oiio.UINT16
    spec = oiio.ImageSpec(px.shape[1], px.shape[0], px.shape[2], fmt)
    spec.attribute("png:compressionLevel", 1)
    spec.attribute("png:filter", 32)  # PNG_FILTER_UP
    out = oiio.ImageOutput.create(str(path))
    ok = out is not None and out.open(str(path), spec) and out.write_image(
        np.ascontiguousarray(px))
    if out is not None:
        ok = out.close() and ok
    if not ok:
        raise OSError(f"{path}: libpng could not write it")


def make_height(folder: Path, size: int) -> Path:
    """The 8-bit PNG height map of ``nmbake bench``'s end-to-end row."""
    from nmbake.analytic import quantise, wave_field
    from nmbake.io.images import write_image

    h, _, _, _ = wave_field(size, min_wavelength=16, waves=12, seed=3)
    return write_image(folder / "h.png", quantise(h, 8)[..., None])


def timed(cmd: list[str]) -> float:
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True)
    return time.perf_counter() - t0


def phases(src: Path, folder: Path) -> dict[str, float]:
    out = subprocess.run([sys.executable, "-c", PHASES, repr(time.time()), str(src),
                          str(folder / "p.png"), str(folder / "ref.png")],
                         check=True, capture_output=True, text=True)
    return eval(out.stdout.strip().splitlines()[-1])  # noqa: S307 - our own child's dict


def stats(values: list[float]) -> dict[str, float]:
    return {"median": statistics.median(values), "min": min(values)}


def run(size: int, repeat: int) -> dict[str, Any]:
    nv = shutil.which("nvcompress")
    if nv is None:
        sys.exit("nvcompress not found: apt-get install -y libnvtt-bin")
    exe = [sys.executable, "-m", "nmbake"]
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        src = make_height(d, size)
        cmds = {
            "nmbake": [*exe, "-q", "height2normal", str(src), "-o", str(d / "n.png"),
                       "--strength", "8"],
            "nvcompress": [nv, "-tonormal", "-rgb", "-nomips", str(src), str(d / "c.dds")],
            "nvcompress_repeat": [nv, "-tonormal", "-rgb", "-nomips", "-repeat", str(src),
                                  str(d / "r.dds")],
            "startup": [*exe, "--version"],
        }
        for cmd in cmds.values():  # warm the page cache and numba's cache once
            timed(cmd)
        times: dict[str, list[float]] = {k: [] for k in cmds}
        parts: list[dict[str, float]] = []
        for _ in range(repeat):
            for name, cmd in cmds.items():
                times[name].append(timed(cmd))
            parts.append(phases(src, d))
        written = {"nmbake_png_bytes": (d / "n.png").stat().st_size,
                   "libpng_bytes": (d / "ref.png").stat().st_size}
    res: dict[str, Any] = {"size": size, "repeat": repeat, "load_before": load_before,
                           "load_after": os.getloadavg(), "cores": os.cpu_count(), **written}
    res["seconds"] = {k: stats(v) for k, v in times.items()}
    res["phases_median"] = {k: statistics.median(p[k] for p in parts) for k in parts[0]}
    ours = res["seconds"]["nmbake"]
    for peer in ("nvcompress", "nvcompress_repeat"):
        theirs = res["seconds"][peer]
        res[f"speedup_{peer}"] = {k: theirs[k] / ours[k] for k in ("median", "min")}
    return res


def markdown(res: dict[str, Any]) -> str:
    s, p = res["seconds"], res["phases_median"]
    rows = ["| command | median | min |", "| --- | ---: | ---: |"]
    names = {"nmbake": "nmbake height2normal (process)", "nvcompress": "nvcompress -tonormal "
             "-rgb -nomips", "nvcompress_repeat": "nvcompress ... -repeat",
             "startup": "nmbake --version (start-up)"}
    for key, label in names.items():
        rows.append(f"| {label} | {s[key]['median']:.3f} s | {s[key]['min']:.3f} s |")
    sp, sr = res["speedup_nvcompress"], res["speedup_nvcompress_repeat"]
    rows += ["", f"Speed-up (median / min): clamped {sp['median']:.2f}x / {sp['min']:.2f}x, "
             f"-repeat {sr['median']:.2f}x / {sr['min']:.2f}x.", "",
             "| phase (fresh process, median) | seconds |", "| --- | ---: |"]
    for key in ("interpreter", "imports", "read", "compute", "write", "write_libpng"):
        rows.append(f"| {key} | {p[key]:.3f} |")
    rows += ["", f"Files: {res['nmbake_png_bytes'] / 1e6:.2f} MB (nmbake) against "
             f"{res['libpng_bytes'] / 1e6:.2f} MB (libpng, zlib 1, up). Load average before "
             f"{res['load_before'][0]:.2f}, after {res['load_after'][0]:.2f} on "
             f"{res['cores']} cores."]
    return "\n".join(rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=2048)
    parser.add_argument("--repeat", type=int, default=7)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    res = run(args.size, args.repeat)
    print(markdown(res))
    if args.json is not None:
        args.json.write_text(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
