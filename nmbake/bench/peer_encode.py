"""Benchmark ``nmbake encode`` (BC5, full mips) against ``nvcompress -bc5 -normal``.

Usage: ``python -m nmbake.bench.peer_encode [--size 2048] [--repeat 5] [--json out.json] [--png]``

Two 2048² maps, both ``nmbake height2normal`` output (8-bit PNG): ``rock`` is
samples/rock_height.png upscaled 4x (OpenImageIO's default filter) at strength 60 (tilts up to
about 32 degrees), ``waves`` is nmbake.analytic's wave field (RMS slope 0.5, wavelengths from 16
texels: steep and busy, a hard case for BC5). For each map, in one run, interleaved ``--repeat``
times:

- ``nvcompress -bc5 -normal IN.png OUT.dds`` (NVIDIA Texture Tools 2, full mip chain), wall time;
- ``nmbake -q --json encode IN.png -o OUT.dds --no-measure`` in a fresh process, wall time, and
  the same with the default measurement (decode and score every level);
- the floor any Python tool pays, each in a fresh process: ``python -c pass`` (interpreter and
  site), the imports ``encode`` needs, and those imports plus the PNG read (OpenImageIO);
- in this process: nmbake's core alone (the mip chain, packing and BC5 encoding of every level,
  no file reading or writing).

The phases of the command come from its own ``--json`` report (read, mips, encoding, the
measurement, the write); what the report does not cover (start-up, imports, the chain's
set-up, exit) is the process time less those.

Both outputs are then read back by nmbake's DDS reader (NVTT writes the legacy ``ATI2`` fourCC)
and scored the same way: level 0 against the source (the decoded PNG, renormalised), and every
further level against the renormalised average of the source (``nmbake.mips.mip_chain``), z
rebuilt as a shader does. Times are the median of the runs (min in brackets).

``--png`` also times writing the rock map as 8- and 16-bit PNG with nmbake's OpenImageIO writer
against the fast writer (``nmbake.io.png``), and checks that libpng reads it back bit for bit.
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

import numpy as np

REPO = Path(__file__).resolve().parents[2]


def make_maps(folder: Path, size: int) -> dict[str, Path]:
    """The two source normal maps, written by ``nmbake height2normal``."""
    import OpenImageIO as oiio

    from nmbake.analytic import wave_field
    from nmbake.io.images import write_image

    rock_h = folder / "rock_h.png"
    src = oiio.ImageBuf(str(REPO / "samples" / "rock_height.png"))
    roi = oiio.ROI(0, size, 0, size, 0, 1, 0, src.spec().nchannels)
    oiio.ImageBufAlgo.resize(src, roi=roi).write(str(rock_h))
    h, _, _, strength = wave_field(size, min_wavelength=16, slope=0.5, seed=7)
    waves_h = write_image(folder / "waves_h.png",
                          np.round(h * 65535).astype(np.uint16)[..., None])
    maps = {"rock": (rock_h, 60.0), "waves": (waves_h, strength)}
    out = {}
    for name, (height, s) in maps.items():
        target = folder / f"{name}_n.png"
        subprocess.run([sys.executable, "-m", "nmbake", "-q", "height2normal", str(height), "-o",
                        str(target), "--bits", "8", "--strength", f"{s:g}"], check=True)
        out[name] = target
    return out


def timed(cmd: list[str]) -> float:
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True)
    return time.perf_counter() - t0


def core_seconds(source: np.ndarray) -> float:
    from nmbake.blocks import encode_normal_levels
    from nmbake.mips import mip_chain

    t0 = time.perf_counter()
    encode_normal_levels(mip_chain(source, unit=True), fmt="bc5")
    return time.perf_counter() - t0


def score(path: Path, source: np.ndarray) -> dict[str, Any]:
    """Angles of a BC5 DDS against the source and the renormalised averages of the source."""
    from nmbake.io.textures import read_texture
    from nmbake.mips import angles_deg, mip_chain

    levels = read_texture(path)
    chain = mip_chain(source, levels=len(levels), unit=True)
    a0 = angles_deg(levels[0], source, unit=True)
    mips = [float(angles_deg(lv, ref, unit=True).mean())
            for lv, ref in zip(levels, chain, strict=True)]
    return {"levels": len(levels), "mean": float(a0.mean()),
            "p99": float(np.percentile(a0, 99)), "max": float(a0.max()),
            "mip_mean_deg": [round(m, 3) for m in mips], "worst_mip": max(mips[1:])}


FLOOR_IMPORTS = ("import numpy, click, OpenImageIO, quicktex, texture2ddecoder, nmbake.cli, "
                 "nmbake.cli.encode, nmbake.cli.output, nmbake.texture, nmbake.io.textures")
"""What ``nmbake encode`` imports to read a PNG and write a BC5 DDS."""
PHASES = ("seconds_read", "seconds_mips", "seconds_encode", "seconds_measure", "seconds_write")


def timed_json(cmd: list[str]) -> tuple[float, dict[str, Any]]:
    """Wall time of a ``--json`` command and its first step's report."""
    t0 = time.perf_counter()
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    return time.perf_counter() - t0, json.loads(out)["steps"][0]


def floor_commands(png: Path) -> dict[str, list[str]]:
    py = sys.executable
    return {"start": [py, "-c", "pass"], "imports": [py, "-c", FLOOR_IMPORTS],
            "read": [py, "-c", FLOOR_IMPORTS + "; from nmbake.io.images import read_image; "
                     f"read_image({str(png)!r})"]}


def bench_map(name: str, png: Path, folder: Path, repeat: int) -> dict[str, Any]:
    from nmbake.encoding import decode_normals
    from nmbake.io.images import read_image
    from nmbake.mips import normalise

    source = normalise(decode_normals(read_image(png)[0], bits=8))
    nv_out, nm_out = folder / f"{name}_nvtt.dds", folder / f"{name}_nmbake.dds"
    nv = ["nvcompress", "-bc5", "-normal", str(png), str(nv_out)]
    nm = [sys.executable, "-m", "nmbake", "-q", "--json", "encode", str(png), "-o", str(nm_out)]
    floors = floor_commands(png)
    times: dict[str, list[float]] = {k: [] for k in ("nvtt", "nmbake_cli", "nmbake_measured",
                                                     "nmbake_core", *floors)}
    phases: dict[str, list[dict[str, Any]]] = {"nmbake_cli": [], "nmbake_measured": []}
    runs = [("nmbake_cli", [*nm, "--no-measure"]), ("nmbake_measured", nm)]
    for i in range(repeat):
        times["nvtt"].append(timed(nv))
        for key, cmd in runs if i % 2 == 0 else runs[::-1]:  # alternate: no order bias
            secs, report = timed_json(cmd)
            times[key].append(secs)
            phases[key].append(report)
        times["nmbake_core"].append(core_seconds(source))
        for key, cmd in floors.items():
            times[key].append(timed(cmd))
    result: dict[str, Any] = {"map": name, "size": list(source.shape[:2])}
    for key, values in times.items():
        result[f"{key}_s"] = round(statistics.median(values), 3)
        result[f"{key}_min_s"] = round(min(values), 3)
    for key, reports in phases.items():
        result[f"{key}_phases"] = {p: round(statistics.median(r.get(p, 0.0) for r in reports), 4)
                                   for p in PHASES}
    result["nvtt"] = score(nv_out, source)
    result["nmbake"] = score(nm_out, source)
    return result


def table(results: list[dict[str, Any]]) -> str:
    rows = ["| map | encoder | time (median, min) | mean | p99 | max | worst mip (mean) |",
            "| --- | --- | ---: | ---: | ---: | ---: | ---: |"]
    for r in results:
        for who, key in (("nvcompress -bc5 -normal", "nvtt"),
                         ("nmbake encode --no-measure (process)", "nmbake_cli"),
                         ("nmbake encode, measured (process)", "nmbake_measured"),
                         ("nmbake core (in process)", "nmbake_core")):
            s = r["nvtt"] if key == "nvtt" else r["nmbake"]
            rows.append(f"| {r['map']} | {who} | {r[key + '_s']:.3f} s ({r[key + '_min_s']:.3f})"
                        f" | {s['mean']:.3f}° | {s['p99']:.3f}° | {s['max']:.2f}° |"
                        f" {s['worst_mip']:.3f}° |")
    return "\n".join(rows)


def phase_table(results: list[dict[str, Any]]) -> str:
    """Where the command's time goes (medians), and the floor a fresh Python process pays."""
    rows = ["| map | run | process | start-up + imports + chain, exit | read | mips | encode "
            "| measure | write | against nvcompress |",
            "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for r in results:
        for label, key in (("--no-measure", "nmbake_cli"), ("measured", "nmbake_measured")):
            ph, total = r[f"{key}_phases"], r[f"{key}_s"]
            rest = total - sum(ph.values())
            rows.append(f"| {r['map']} | {label} | {total:.3f} s | {rest:.3f} s | "
                        + " | ".join(f"{ph[p]:.3f} s" for p in PHASES)
                        + f" | {total / r['nvtt_s']:.2f}x |")
        start, imports, read = r["start_s"], r["imports_s"], r["read_s"]
        rows.append(f"| {r['map']} | floor: `python -c pass` {start:.3f} s, + imports "
                    f"{imports:.3f} s, + PNG read {read:.3f} s | {read:.3f} s | | | | | | | "
                    f"{read / r['nvtt_s']:.2f}x |")
    return "\n".join(rows)


def png_bench(png: Path, folder: Path, repeat: int) -> list[str]:
    """Time writing one map with libpng (OpenImageIO, zlib level 1, "up" filter) against
    ``nmbake.io.images.write_image`` (nmbake.io.png, ISA-L level 1), 8 and 16 bit."""
    from nmbake.bench.peer_png import write_libpng
    from nmbake.io.images import read_image, write_image

    px8 = read_image(png)[0][..., :3]
    px16 = (px8.astype(np.uint16) * 257)[:, ::-1] ^ np.uint16(0x00FF)  # 16-bit, all bits used
    rows = ["| pixels | libpng (OpenImageIO) | fast writer | speed-up | size libpng | size fast |",
            "| --- | ---: | ---: | ---: | ---: | ---: |"]
    for label, px in (("8-bit RGB", px8), ("16-bit RGB", np.ascontiguousarray(px16))):
        slow, fast = [], []
        for _ in range(repeat):
            t0 = time.perf_counter()
            write_libpng(folder / "slow.png", px)
            t1 = time.perf_counter()
            write_image(folder / "fast.png", px)
            fast.append(time.perf_counter() - t1)
            slow.append(t1 - t0)
        assert np.array_equal(read_image(folder / "fast.png")[0], px)  # libpng reads it back
        a, b = statistics.median(slow), statistics.median(fast)
        rows.append(f"| {label} {px.shape[1]}² | {a:.3f} s | {b:.3f} s | {a / b:.1f}x | "
                    f"{(folder / 'slow.png').stat().st_size / 1e6:.2f} MB | "
                    f"{(folder / 'fast.png').stat().st_size / 1e6:.2f} MB |")
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=2048)
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--png", action="store_true", help="also time the fast PNG writer")
    args = parser.parse_args()
    if shutil.which("nvcompress") is None:
        sys.exit("nvcompress is not installed (apt-get install libnvtt-bin)")
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        maps = make_maps(folder, args.size)
        results = [bench_map(name, png, folder, args.repeat) for name, png in maps.items()]
        png_rows = png_bench(maps["rock"], folder, args.repeat) if args.png else []
    print(table(results))
    print()
    print(phase_table(results))
    if png_rows:
        print("\n".join(["", *png_rows]))
    for r in results:
        print(f"{r['map']}: core/nvtt {r['nmbake_core_s'] / r['nvtt_s']:.2f}, process/nvtt "
              f"{r['nmbake_cli_s'] / r['nvtt_s']:.2f} (--no-measure), "
              f"{r['nmbake_measured_s'] / r['nvtt_s']:.2f} (measured), floor/nvtt "
              f"{r['read_s'] / r['nvtt_s']:.2f}; mips nvtt {r['nvtt']['mip_mean_deg']}, "
              f"nmbake {r['nmbake']['mip_mean_deg']}")
    print(f"load average {os.getloadavg()[0]:.2f} at the end, {os.cpu_count()} cores")
    if args.json is not None:
        args.json.write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
