"""Benchmark ``nmbake height2normal`` end to end against ``nvcompress -tonormal`` (issue 14).

Usage: ``python -m nmbake.bench.peer_png [--size 2048] [--repeat 7] [--input H.png]
[--json out.json]``

One run, one machine, the same 8-bit PNG height map (``nmbake.analytic.wave_field``, as
``nmbake bench``'s end-to-end row, written by nmbake's own PNG writer: "up" filter; or
``--input``, e.g. an artist's 16-bit map, whose adaptive filters read slower): interleaved
``--repeat`` times,

- ``nmbake height2normal H.png -o N.png --strength 8`` in a fresh process (process start to
  file written: start-up, read, compute, PNG write);
- ``nvcompress -tonormal -rgb -nomips H.png N.dds`` (NVIDIA Texture Tools 2, clamped edges);
- ``nvcompress -tonormal -rgb -nomips -repeat H.png N.dds`` (tiling edges, about 2.8x slower);
- ``nmbake --version`` (the CLI's start-up alone: Python, imports, click);
- ``python -c pass`` with and without ``site`` (``-S``): what the environment's ``.pth`` files
  cost every start.

Python's bytecode is cached (in a temporary ``PYTHONPYCACHEPREFIX``), as an installed nmbake
has it; the nmbake command is also timed as this shell runs it (with
``PYTHONDONTWRITEBYTECODE`` set, a checkout's modules are compiled at every start).

Then the phases, in fresh processes (median of the repeats): interpreter start, imports,
OpenImageIO's loading, read, compute, write with nmbake's PNG writer (``nmbake.io.png``), what
the process spends outside them (its median less theirs), and the same pixels written by
libpng (OpenImageIO, zlib level 1, "up" filter: the writer before) for comparison; and what
``site`` (with the environment's ``.pth`` files) costs every Python start. The load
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
import nmbake.cli.height2normal  # noqa: F401  what loading the command imports (numpy, click)
from nmbake.heightmap import NormalOptions, height_to_normal
from nmbake.io.images import read_image, write_image
t_imports = time.time()
import OpenImageIO  # noqa: F401  the reader's library, loaded by the first read
t_oiio = time.time()
pixels, _ = read_image(src)
t_read = time.time()
normals, _ = height_to_normal(pixels[..., 0], options=NormalOptions(strength=8.0))
t_compute = time.time()
write_image(out, normals, attributes={"nmbake:convention": "opengl"})
t_write = time.time()
from nmbake.bench.peer_png import write_libpng
t0 = time.time()
write_libpng(ref, normals)
t_libpng = time.time() - t0
print({"interpreter": entry - launch, "imports": t_imports - entry,
       "import_openimageio": t_oiio - t_imports, "read": t_read - t_oiio,
       "compute": t_compute - t_read, "write": t_write - t_compute, "write_libpng": t_libpng})
"""
PHASE_NAMES = {
    "interpreter": "interpreter start, with site and its .pth files (see site_pth)",
    "imports": "imports: the command's module (numpy, click, the core)",
    "import_openimageio": "OpenImageIO loaded (the reader)",
    "read": "read (libpng through OpenImageIO)",
    "compute": "compute (2 threads on 2 cores)",
    "write": "write (nmbake.io.png, atomic: temporary, fsync, rename)",
}
"""The phases that add up to a run, in order (write_libpng is the comparison, not a phase)."""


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


def timed(cmd: list[str], env: dict[str, str] | None = None) -> float:
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True, env=env)
    return time.perf_counter() - t0


def cached_bytecode(folder: Path) -> dict[str, str]:
    """The environment with Python's bytecode cached in ``folder``, as an installed package
    has it (pip compiles at install). Where ``PYTHONDONTWRITEBYTECODE`` is set and the source
    tree has no ``.pyc`` files (a checkout here), every start would compile nmbake's modules
    (about 20 ms at 2048², measured), which a user's run does not pay."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    env["PYTHONPYCACHEPREFIX"] = str(folder)
    return env


def phases(src: Path, folder: Path, env: dict[str, str]) -> dict[str, float]:
    out = subprocess.run([sys.executable, "-c", PHASES, repr(time.time()), str(src),
                          str(folder / "p.png"), str(folder / "ref.png")],
                         check=True, capture_output=True, text=True, env=env)
    return eval(out.stdout.strip().splitlines()[-1])  # noqa: S307 - our own child's dict


def stats(values: list[float]) -> dict[str, float]:
    return {"median": statistics.median(values), "min": min(values)}


def run(size: int, repeat: int, source: Path | None = None) -> dict[str, Any]:
    nv = shutil.which("nvcompress")
    if nv is None:
        sys.exit("nvcompress not found: apt-get install -y libnvtt-bin")
    exe = [sys.executable, "-m", "nmbake"]
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        src = make_height(d, size) if source is None else source.resolve()
        cmds = {
            "nmbake": [*exe, "-q", "height2normal", str(src), "-o", str(d / "n.png"),
                       "--strength", "8"],
            "nvcompress": [nv, "-tonormal", "-rgb", "-nomips", str(src), str(d / "c.dds")],
            "nvcompress_repeat": [nv, "-tonormal", "-rgb", "-nomips", "-repeat", str(src),
                                  str(d / "r.dds")],
            "startup": [*exe, "--version"],
            "python": [sys.executable, "-c", "pass"],
            "python_no_site": [sys.executable, "-S", "-c", "pass"],
        }
        cmds["nmbake_as_given"] = cmds["nmbake"]  # this shell's bytecode setting, as it is
        env = cached_bytecode(d / "pycache")
        envs = {k: None if k == "nmbake_as_given" else env for k in cmds}
        for name, cmd in cmds.items():  # warm the page cache and the bytecode cache once
            timed(cmd, envs[name])
        times: dict[str, list[float]] = {k: [] for k in cmds}
        parts: list[dict[str, float]] = []
        for _ in range(repeat):
            for name, cmd in cmds.items():
                times[name].append(timed(cmd, envs[name]))
            parts.append(phases(src, d, env))
        written = {"nmbake_png_bytes": (d / "n.png").stat().st_size,
                   "libpng_bytes": (d / "ref.png").stat().st_size}
    res: dict[str, Any] = {"size": size, "repeat": repeat, "load_before": load_before,
                           "input": "wave_field" if source is None else str(source),
                           "load_after": os.getloadavg(), "cores": os.cpu_count(), **written,
                           "dont_write_bytecode": bool(os.environ.get("PYTHONDONTWRITEBYTECODE"))}
    res["seconds"] = {k: stats(v) for k, v in times.items()}
    res["phases_median"] = {k: statistics.median(p[k] for p in parts) for k in parts[0]}
    # What the phases leave out of the process's time: click's parsing, the output checks,
    # the report, process exit and the parent's wait (the phases' child has none of these).
    res["unaccounted"] = res["seconds"]["nmbake"]["median"] - sum(
        res["phases_median"][k] for k in PHASE_NAMES)
    # site's share of the interpreter start: here mostly a sandbox's .pth file that imports
    # certifi, the environment's and not nmbake's.
    res["site_pth"] = res["seconds"]["python"]["median"] - res["seconds"]["python_no_site"][
        "median"]
    ours = res["seconds"]["nmbake"]
    for peer in ("nvcompress", "nvcompress_repeat"):
        theirs = res["seconds"][peer]
        res[f"speedup_{peer}"] = {k: theirs[k] / ours[k] for k in ("median", "min")}
    return res


def markdown(res: dict[str, Any]) -> str:
    s, p = res["seconds"], res["phases_median"]
    rows = ["| command | median | min |", "| --- | ---: | ---: |"]
    names = {"nmbake": "nmbake height2normal (process, bytecode cached)",
             "nmbake_as_given": "nmbake height2normal (process, this shell's bytecode setting"
             f"{': PYTHONDONTWRITEBYTECODE' if res['dont_write_bytecode'] else ''})",
             "nvcompress": "nvcompress -tonormal "
             "-rgb -nomips", "nvcompress_repeat": "nvcompress ... -repeat",
             "startup": "nmbake --version (start-up)", "python": "python -c pass",
             "python_no_site": "python -S -c pass (no site, no .pth files)"}
    for key, label in names.items():
        rows.append(f"| {label} | {s[key]['median']:.3f} s | {s[key]['min']:.3f} s |")
    sp, sr = res["speedup_nvcompress"], res["speedup_nvcompress_repeat"]
    rows += ["", f"Speed-up (median / min): clamped {sp['median']:.2f}x / {sp['min']:.2f}x, "
             f"-repeat {sr['median']:.2f}x / {sr['min']:.2f}x.", "",
             "| phase (fresh process, median) | seconds |", "| --- | ---: |"]
    for key, label in PHASE_NAMES.items():
        rows.append(f"| {label} | {p[key]:.3f} |")
    rows += [f"| rest of the process (click, checks, report, exit): its median less the "
             f"phases' | {res['unaccounted']:.3f} |",
             f"| (comparison) the same pixels written by libpng, zlib 1, up | "
             f"{p['write_libpng']:.3f} |", "",
             f"site and its .pth files: {res['site_pth']:.3f} s of every Python start here "
             "(python -c pass less python -S -c pass), in the interpreter phase and in both "
             "nmbake rows."]
    rows += ["", f"Input: {res.get('input', 'wave_field')}. "
             f"Files: {res['nmbake_png_bytes'] / 1e6:.2f} MB (nmbake) against "
             f"{res['libpng_bytes'] / 1e6:.2f} MB (libpng, zlib 1, up). Load average before "
             f"{res['load_before'][0]:.2f}, after {res['load_after'][0]:.2f} on "
             f"{res['cores']} cores."]
    return "\n".join(rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=2048)
    parser.add_argument("--repeat", type=int, default=7)
    parser.add_argument("--input", type=Path, default=None,
                        help="height map to convert (default: waves of --size, made here)")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    res = run(args.size, args.repeat, args.input)
    print(markdown(res))
    if args.json is not None:
        args.json.write_text(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
