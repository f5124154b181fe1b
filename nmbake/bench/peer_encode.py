"""Benchmark ``nmbake encode`` (BC5, full mips) against ``nvcompress -bc5 -normal``.

Usage: ``python -m nmbake.bench.peer_encode [--size 2048] [--repeat 5] [--json out.json] [--png]``

Two 2048² maps, both ``nmbake height2normal`` output (8-bit PNG): ``rock`` is
samples/rock_height.png upscaled 4x (OpenImageIO's default filter) at strength 60 (tilts up to
about 32 degrees), ``waves`` is nmbake.analytic's wave field (RMS slope 0.5, wavelengths from 16
texels: steep and busy, a hard case for BC5). For each map, in one run, interleaved ``--repeat``
times:

- ``nvcompress -bc5 -normal IN.png OUT.dds`` (NVIDIA Texture Tools 2, full mip chain), wall time;
- ``nmbake -q encode IN.png -o OUT.dds --no-measure`` in a fresh process, wall time;
- in this process: nmbake's core alone (the mip chain, packing and BC5 encoding of every level,
  no file reading or writing).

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


def bench_map(name: str, png: Path, folder: Path, repeat: int) -> dict[str, Any]:
    from nmbake.encoding import decode_normals
    from nmbake.io.images import read_image
    from nmbake.mips import normalise

    source = normalise(decode_normals(read_image(png)[0], bits=8))
    nv_out, nm_out = folder / f"{name}_nvtt.dds", folder / f"{name}_nmbake.dds"
    nv = ["nvcompress", "-bc5", "-normal", str(png), str(nv_out)]
    nm = [sys.executable, "-m", "nmbake", "-q", "encode", str(png), "-o", str(nm_out),
          "--no-measure"]
    times: dict[str, list[float]] = {"nvtt": [], "nmbake_cli": [], "nmbake_core": []}
    for _ in range(repeat):
        times["nvtt"].append(timed(nv))
        times["nmbake_cli"].append(timed(nm))
        times["nmbake_core"].append(core_seconds(source))
    result: dict[str, Any] = {"map": name, "size": list(source.shape[:2])}
    for key, values in times.items():
        result[f"{key}_s"] = round(statistics.median(values), 3)
        result[f"{key}_min_s"] = round(min(values), 3)
    result["nvtt"] = score(nv_out, source)
    result["nmbake"] = score(nm_out, source)
    return result


def table(results: list[dict[str, Any]]) -> str:
    rows = ["| map | encoder | time (median, min) | mean | p99 | max | worst mip (mean) |",
            "| --- | --- | ---: | ---: | ---: | ---: | ---: |"]
    for r in results:
        for who, key in (("nvcompress -bc5 -normal", "nvtt"),
                         ("nmbake encode (process)", "nmbake_cli"),
                         ("nmbake core (in process)", "nmbake_core")):
            s = r["nvtt"] if key == "nvtt" else r["nmbake"]
            rows.append(f"| {r['map']} | {who} | {r[key + '_s']:.3f} s ({r[key + '_min_s']:.3f})"
                        f" | {s['mean']:.3f}° | {s['p99']:.3f}° | {s['max']:.2f}° |"
                        f" {s['worst_mip']:.3f}° |")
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
    if png_rows:
        print("\n".join(["", *png_rows]))
    for r in results:
        print(f"{r['map']}: core/nvtt {r['nmbake_core_s'] / r['nvtt_s']:.2f}, "
              f"process/nvtt {r['nmbake_cli_s'] / r['nvtt_s']:.2f}; mips nvtt "
              f"{r['nvtt']['mip_mean_deg']}, nmbake {r['nmbake']['mip_mean_deg']}")
    if args.json is not None:
        args.json.write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
