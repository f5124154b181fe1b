"""Benchmark ``nmbake encode`` (BC5, full mips) against ``nvcompress -bc5 -normal``.

Usage: ``python -m nmbake.bench.peer_encode [--size 2048] [--repeat 5] [--many 8]
[--high H.ply --low L.obj] [--json out.json] [--png]``

Three 2048² maps (8-bit PNG). Two are ``nmbake height2normal`` output: ``rock`` is
samples/rock_height.png upscaled 4x (OpenImageIO's default filter) at strength 60 (tilts up to
about 32 degrees), ``waves`` is nmbake.analytic's wave field (RMS slope 0.5, wavelengths from 16
texels: steep and busy, a hard case for BC5). The third, ``baked``, is the issue's kind: a
``nmbake bake --size 2048 --bits 8`` of ``--high`` onto ``--low`` (default samples/crate_high.ply
onto samples/crate_low.obj; a Blender sculpt is the realistic case). For each map, in one run,
interleaved ``--repeat`` times:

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

``--many K`` (default 8; 0 skips it) times K maps (the three cycled, each to its own output),
interleaved ``--repeat`` times: one ``nmbake encode a -o a.dds encode b -o b.dds ...`` chain
(one process, ``--no-measure``) and K ``nmbake encode`` processes, against K ``nvcompress``
processes one after another; and on two cores ``nmbake batch --jobs 2`` (one job per map)
against ``xargs -P 2 nvcompress``. Every output must be byte-identical to the single-map run's
output of the same tool for that map (the same work); the command exits 1 if one is not.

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
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[2]


def make_maps(folder: Path, size: int, bake: tuple[Path, Path]) -> dict[str, Path]:
    """The source normal maps: two written by ``nmbake height2normal``, one by ``nmbake bake``
    of ``bake`` (high, low)."""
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
    baked = folder / "baked_n.png"
    subprocess.run([sys.executable, "-m", "nmbake", "-q", "bake", "--high", str(bake[0]), "--low",
                    str(bake[1]), "-o", str(baked), "--size", str(size), "--bits", "8"],
                   check=True)
    out["baked"] = baked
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


Triple = tuple[str, Path, Path]
"""(map name, source, output)."""


def cycled(maps: dict[str, Path], k: int, folder: Path, tag: str) -> list[Triple]:
    """K (map name, source, output) triples: the maps in turn, each to its own ``.dds``."""
    names = list(maps)
    picks = [names[i % len(names)] for i in range(k)]
    return [(n, maps[n], folder / f"{tag}{i:02d}_{n}.dds") for i, n in enumerate(picks)]


def encode_chain(pairs: list[tuple[Path, Path]]) -> list[str]:
    """One ``nmbake`` chain's words encoding every (source, output) pair, without measuring."""
    words: list[str] = []
    for src, out in pairs:
        words += ["encode", str(src), "-o", str(out), "--no-measure"]
    return words


def batch_manifest(pairs: list[tuple[Path, Path]]) -> dict[str, Any]:
    """An ``nmbake batch`` manifest with one job per pair (the same words as the chain's)."""
    return {"jobs": [{"name": out.stem, "chain": encode_chain([(src, out)])}
                     for src, out in pairs]}


def many_runs(maps: dict[str, Path], folder: Path, k: int
              ) -> tuple[dict[str, tuple[str, Callable[[], float]]], dict[str, list[Triple]],
                         list[float]]:
    """The many-maps runs, key -> (tool, a function that does the run and returns its time),
    each run's (map, source, output) triples, and the list the chain's in-step seconds go to."""
    py, nv = sys.executable, ["nvcompress", "-bc5", "-normal"]
    jobs = {key: cycled(maps, k, folder, key) for key in
            ("nv_serial", "nm_chain", "nm_serial", "nv_xargs", "nm_batch")}
    pairs = {key: [(src, out) for _, src, out in triples] for key, triples in jobs.items()}
    manifest = folder / "jobs.json"
    manifest.write_text(json.dumps(batch_manifest(pairs["nm_batch"])))
    feed = "\n".join(str(p) for pair in pairs["nv_xargs"] for p in pair)
    steps: list[float] = []  # the chain's steps' own seconds, each run (the rest is start-up)

    def chain() -> float:
        t0 = time.perf_counter()
        out = subprocess.run([py, "-m", "nmbake", "-q", "--json",
                              *encode_chain(pairs["nm_chain"])],
                             check=True, capture_output=True, text=True).stdout
        secs = time.perf_counter() - t0
        steps.append(sum(step["seconds"] for step in json.loads(out)["steps"]))
        return secs

    def xargs() -> float:
        t0 = time.perf_counter()
        subprocess.run(["xargs", "-d", "\n", "-P", "2", "-n", "2", *nv], input=feed, text=True,
                       check=True, capture_output=True)
        return time.perf_counter() - t0

    return {
        "nv_serial": ("nvtt", lambda: sum(timed([*nv, str(s), str(o)])
                                          for s, o in pairs["nv_serial"])),
        "nm_chain": ("nmbake", chain),
        "nm_serial": ("nmbake", lambda: sum(timed([py, "-m", "nmbake", "-q",
                                                   *encode_chain([pair])])
                                            for pair in pairs["nm_serial"])),
        "nv_xargs": ("nvtt", xargs),
        "nm_batch": ("nmbake", lambda: timed([py, "-m", "nmbake", "-q", "batch", str(manifest),
                                              "--jobs", "2", "--force"])),
    }, jobs, steps


def bench_many(maps: dict[str, Path], folder: Path, k: int, repeat: int) -> dict[str, Any]:
    """Time the many-maps runs, interleaved, and check every output against the single-map
    run's output of the same tool for that map (``{name}_nvtt.dds`` / ``{name}_nmbake.dds``)."""
    runs, jobs, steps = many_runs(maps, folder, k)
    times: dict[str, list[float]] = {key: [] for key in runs}
    order = list(runs)
    for i in range(repeat):
        for key in order if i % 2 == 0 else order[::-1]:  # alternate: no order bias
            times[key].append(runs[key][1]())
    result: dict[str, Any] = {"k": k, "maps": [n for n, _, _ in jobs["nm_chain"]]}
    for key, values in times.items():
        tool = "nvtt" if runs[key][0] == "nvtt" else "nmbake"
        same = sum((folder / f"{n}_{tool}.dds").read_bytes() == out.read_bytes()
                   for n, _, out in jobs[key])
        result[key] = {"s": round(statistics.median(values), 3), "min_s": round(min(values), 3),
                       "per_map_s": round(statistics.median(values) / k, 3), "identical": same}
    result["nm_chain"]["steps_s"] = round(statistics.median(steps), 3)
    return result


MANY_ROWS = (("nv_serial", "{k} x `nvcompress -bc5 -normal`, one after another", "nv_serial"),
             ("nm_chain", "`nmbake -q encode a -o a.dds --no-measure encode b ...`: {k} maps, "
              "one process", "nv_serial"),
             ("nm_serial", "{k} x `nmbake -q encode --no-measure`, one after another",
              "nv_serial"),
             ("nv_xargs", "`xargs -P 2`: {k} x `nvcompress -bc5 -normal`, 2 at a time",
              "nv_xargs"),
             ("nm_batch", "`nmbake -q batch --jobs 2 --force`: {k} jobs, 2 workers", "nv_xargs"))
"""(key, label, the nvcompress run it is compared with)."""


def many_table(many: dict[str, Any]) -> str:
    k = many["k"]
    rows = [f"| {k} maps ({', '.join(many['maps'])}) | total (median, min) | per map "
            "| against nvcompress | outputs identical to the single-map run |",
            "| --- | ---: | ---: | ---: | ---: |"]
    for key, label, peer in MANY_ROWS:
        r = many[key]
        rows.append(f"| {label.format(k=k)} | {r['s']:.3f} s ({r['min_s']:.3f}) | "
                    f"{r['per_map_s']:.3f} s | {r['s'] / many[peer]['s']:.2f}x | "
                    f"{r['identical']}/{k} |")
    c = many["nm_chain"]
    rows += ["", f"The chain's {k} steps took {c['steps_s']:.3f} s in all ({c['steps_s'] / k:.3f} s"
             f" a map; their --json report); start-up, imports and exit {c['s'] - c['steps_s']:.3f}"
             " s once."]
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
    parser.add_argument("--many", type=int, default=8, help="maps in the many-maps rows (0: none)")
    parser.add_argument("--high", type=Path, default=REPO / "samples" / "crate_high.ply",
                        help="high mesh of the baked map")
    parser.add_argument("--low", type=Path, default=REPO / "samples" / "crate_low.obj",
                        help="low mesh of the baked map")
    parser.add_argument("--png", action="store_true", help="also time the fast PNG writer")
    args = parser.parse_args()
    if shutil.which("nvcompress") is None:
        sys.exit("nvcompress is not installed (apt-get install libnvtt-bin)")
    print(f"load average {os.getloadavg()[0]:.2f} at the start; baked map: {args.high} onto "
          f"{args.low}; PYTHONDONTWRITEBYTECODE={os.environ.get('PYTHONDONTWRITEBYTECODE', '')!r}")
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        maps = make_maps(folder, args.size, (args.high, args.low))
        results = [bench_map(name, png, folder, args.repeat) for name, png in maps.items()]
        many = bench_many(maps, folder, args.many, args.repeat) if args.many > 0 else None
        png_rows = png_bench(maps["rock"], folder, args.repeat) if args.png else []
    print(table(results))
    print()
    print(phase_table(results))
    if many is not None:
        print()
        print(many_table(many))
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
        args.json.write_text(json.dumps({"maps": results, "many": many}, indent=2))
    if many is not None and any(many[key]["identical"] != many["k"] for key, _, _ in MANY_ROWS):
        sys.exit("some many-maps outputs differ from the single-map run's (see the last column)")


if __name__ == "__main__":
    main()
