"""Hashes of what the commands write, to show a refactor changed nothing.

Runs a fixed set of commands (several filters, depths, formats, compatibility profiles and edge
rules on ``samples/rock_height.png`` and on generated heights; ``validate --json``; ``preview``;
chains; ``tangents``, ``unwrap`` and ``bake`` on the sample meshes) into a folder, then
prints one ``sha256  name`` line per output file and per JSON report.
Reports are hashed with every timing key (``seconds*``, ``*_seconds``, :data:`TIMINGS`) and
every path (the folder differs from run to run) removed; EXR and TIFF files by their pixels and
metadata less the date and time of writing (``DateTime``, ``capDate``), which differ from run to
run. With ``--pixels`` every image (PNG and TGA too) is hashed so, which compares two runs
across a change of an image writer's compressor (same pixels and metadata, other bytes);
``--hash-only FOLDER`` hashes a folder an earlier run wrote, without running anything.

    python -m nmbake.bench.check_outputs /tmp/before > /tmp/before.sha256
    # ... change the code ...
    python -m nmbake.bench.check_outputs /tmp/after > /tmp/after.sha256
    diff /tmp/before.sha256 /tmp/after.sha256

The commands run in this process (click's test runner), so the run takes seconds, not minutes.
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
from click.testing import CliRunner

from nmbake.analytic import quantise, wave_field
from nmbake.cli import cli
from nmbake.io.images import write_image

REPO = Path(__file__).resolve().parents[2]
ROCK = REPO / "samples" / "rock_height.png"
CRATE = REPO / "samples" / "crate_low.obj"
CRATE_HIGH = REPO / "samples" / "crate_high.ply"
PEBBLE = REPO / "samples" / "pebble.obj"
# Report keys that measure time, besides seconds* and *_seconds (bake's phases are seconds).
TIMINGS = {"mb_per_second", "rays_per_second_per_core", "phases"}
DATES = {"DateTime", "capDate"}  # metadata that holds the time of writing


def make_inputs(folder: Path) -> dict[str, Path]:
    """Generated heights: 16-bit grey, 8-bit RGBA, 8-bit grey+alpha, float (EXR)."""
    h, _, _, _ = wave_field(72, seed=3)
    h = h[:, :60] if h.shape[1] > 60 else h  # non-square
    g16 = write_image(folder / "g16.png", quantise(h, 16)[..., None])
    rgb = quantise(h, 8)
    alpha = (np.arange(h.size).reshape(h.shape) % 251).astype(np.uint8)
    rgba = write_image(folder / "rgba8.png", np.dstack([rgb, rgb // 2 + 40, rgb, alpha]))
    ga = write_image(folder / "ga8.png", np.dstack([rgb, alpha]))
    f32 = write_image(folder / "f32.exr", h.astype(np.float32)[..., None] * 0.7 + 0.1)
    return {"g16": g16, "rgba8": rgba, "ga8": ga, "f32": f32, "rock": ROCK}


def commands(i: dict[str, Path], o: Path) -> list[tuple[str, list[Any]]]:
    """(report name, arguments) of every run; outputs go under ``o``."""
    rock, g16 = i["rock"], i["g16"]
    runs: list[tuple[str, list[Any]]] = []
    for f in ("auto", "central", "central4", "sobel", "scharr", "prewitt"):
        runs.append((f"rock_{f}", ["height2normal", rock, "-o", o / f"rock_{f}.png",
                                   "--filter", f, "--strength", "4"]))
    runs += [
        ("rock_8", ["height2normal", rock, "-o", o / "rock_8.png", "--bits", "8"]),
        ("rock_fft", ["height2normal", rock, "-o", o / "rock_fft.png", "--filter", "fft",
                      "--edges", "wrap", "--strength", "3"]),
        ("rock_exr", ["height2normal", rock, "-o", o / "rock.exr"]),
        ("rock_exr32s", ["height2normal", rock, "-o", o / "rock32s.exr", "--bits", "32",
                         "--signed"]),
        ("rock_tif32", ["height2normal", rock, "-o", o / "rock32.tif", "--bits", "32"]),
        ("rock_tga", ["height2normal", rock, "-o", o / "rock.tga", "--dither"]),
        ("rock_dx", ["height2normal", rock, "-o", o / "rock_dx.png", "--convention",
                     "directx", "--flip-x", "--invert", "--min-z", "0.6", "--strength", "20"]),
        ("rock_phys", ["height2normal", rock, "-o", o / "rock_phys.png", "--height-range",
                       "0.05", "--texture-size", "2", "--edges", "mirror"]),
        ("rock_scales", ["height2normal", rock, "-o", o / "rock_scales.png", "--scales",
                         "1:1,2:0.5,4:0.25", "--strength", "6", "--threads", "1"]),
        ("rock_gimp", ["height2normal", rock, "-o", o / "rock_gimp.png", "--compat", "gimp"]),
        ("rock_gimp_sobel", ["height2normal", rock, "-o", o / "rock_gimp_sobel.png",
                             "--compat", "gimp", "--filter", "sobel", "--convention", "opengl"]),
        ("rock_nvtt", ["height2normal", rock, "-o", o / "rock_nvtt.png", "--compat", "nvtt"]),
        ("rock_nvtt_wrap", ["height2normal", rock, "-o", o / "rock_nvtt_wrap.png", "--compat",
                            "nvtt", "--edges", "wrap", "--strength", "2"]),
        ("rock_flat", ["height2normal", rock, "-o", o / "rock_flat.png", "--strength", "0.01"]),
        ("g16_16", ["height2normal", g16, "-o", o / "g16.png", "--strength", "8"]),
        ("g16_8d", ["height2normal", g16, "-o", o / "g16_8d.png", "--bits", "8", "--dither"]),
        ("rgba_keep", ["height2normal", i["rgba8"], "-o", o / "rgba_keep.png"]),
        ("rgba_height", ["height2normal", i["rgba8"], "-o", o / "rgba_h.png", "--alpha",
                         "height", "--channel", "g"]),
        ("rgba_nvtt", ["height2normal", i["rgba8"], "-o", o / "rgba_nvtt.png", "--compat",
                       "nvtt"]),
        ("ga_keep", ["height2normal", i["ga8"], "-o", o / "ga_keep.png", "--strength", "5"]),
        ("f32_auto", ["height2normal", i["f32"], "-o", o / "f32.png", "--edges", "wrap"]),
        ("f32_exr", ["height2normal", i["f32"], "-o", o / "f32.exr", "--strength", "7"]),
        ("disp", ["height2normal", g16, "-o", o / "disp.png", "--mesh", CRATE,
                  "--height-range", "0.02"]),
        ("chain_validate", ["height2normal", rock, "-o", o / "c1.png", "--strength", "5",
                            "validate", "preview", "-o", o / "c1_lit.png"]),
        ("chain_exr", ["height2normal", g16, "-o", o / "c2.exr", "--strength", "5",
                       "validate", "preview", "-o", o / "c2_lit.png", "--turntable", "3"]),
        ("chain_signed", ["height2normal", rock, "-o", o / "c3.exr", "--bits", "32",
                          "--signed", "validate", "--strict", "preview", "-o",
                          o / "c3_lit.png"]),
        ("chain_dx", ["height2normal", rock, "-o", o / "c4.png", "--convention", "directx",
                      "validate", "--heatmap", o / "c4_heat.png", "preview", "-o",
                      o / "c4_lit.png", "--light", "1,0.5,1"]),
        ("validate_file", ["validate", o / "rock_auto.png", "--max-flat", "0.5"]),
        ("validate_exr", ["validate", o / "rock.exr", "--convention", "directx"]),
        ("validate_mesh", ["validate", o / "disp.png", "--mesh", CRATE, "--heatmap",
                           o / "disp_heat.png"]),
        ("preview_file", ["preview", o / "rock_8.png", "-o", o / "p_rock.png"]),
        ("preview_exr", ["preview", o / "rock32s.exr", "--signed", "-o", o / "p_exr.png"]),
        ("preview_mesh", ["preview", o / "disp.png", "--mesh", CRATE, "--size", "96",
                          "-o", o / "p_mesh.png"]),
        ("preview_albedo", ["preview", o / "g16.png", "--albedo", i["rgba8"], "-o",
                            o / "p_albedo.png", "--turntable", "2"]),
    ]
    return runs + mesh_commands(o)


def mesh_commands(o: Path) -> list[tuple[str, list[Any]]]:
    """(report name, arguments) of the mesh commands: every tangent method and mesh format,
    unwrap with and without existing UVs and chained into tangents, bake in both spaces."""
    return [
        ("tan_mikk", ["tangents", CRATE, "-o", o / "t_mikk.glb"]),
        ("tan_lengyel", ["tangents", CRATE, "-o", o / "t_lengyel.npz", "--method", "lengyel"]),
        ("tan_face", ["tangents", CRATE, "-o", o / "t_face.gltf", "--method", "face"]),
        ("unwrap_pebble", ["unwrap", PEBBLE, "-o", o / "u_pebble.glb", "--resolution", "512"]),
        ("unwrap_force", ["unwrap", CRATE, "--force", "-o", o / "u_crate.npz",
                          "--resolution", "1024"]),
        ("unwrap_tan", ["unwrap", PEBBLE, "--resolution", "512", "tangents", "-o",
                        o / "ut_pebble.glb"]),
        # One thread: the figures of a bake do not depend on it, the run's cost on 2 cores does.
        ("bake_tangent", ["bake", "--high", CRATE_HIGH, "--low", CRATE, "-o", o / "b_crate.png",
                          "--size", "128", "--threads", "1"]),
        ("bake_object", ["bake", "--high", CRATE_HIGH, "--low", CRATE, "-o", o / "b_obj.exr",
                         "--size", "96", "--space", "object", "--bits", "32", "--threads", "1"]),
    ]


def strip(value: Any, folders: tuple[str, ...]) -> Any:
    """A report without timings, and with the run's folders replaced by fixed names."""
    if isinstance(value, dict):
        return {k: strip(v, folders) for k, v in value.items()
                if k not in TIMINGS and not k.startswith("seconds")
                and not k.endswith("_seconds")}
    if isinstance(value, list):
        return [strip(v, folders) for v in value]
    if isinstance(value, str):
        for n, f in enumerate(folders):
            value = value.replace(f, f"<dir{n}>")
    return value


def sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def file_hash(path: Path, *, pixels: bool = False) -> str:
    """The bytes' hash; for EXR and TIFF (every image with ``pixels``), of the pixels and the
    metadata less :data:`DATES`."""
    images = (".exr", ".tif", ".tiff") + ((".png", ".tga") if pixels else ())
    if path.suffix.lower() not in images:
        return sha(path.read_bytes())
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(str(path))
    spec = inp.spec()
    pixels = inp.read_image(spec.format)
    inp.close()
    attrs = sorted((a.name, str(a.value)) for a in spec.extra_attribs if a.name not in DATES)
    head = json.dumps([spec.width, spec.height, spec.nchannels, str(spec.format), attrs])
    return sha(head.encode() + np.ascontiguousarray(pixels).tobytes())


def hash_files(out: Path, *, pixels: bool) -> None:
    """Print the hash of every file in ``out``: reports (already stripped) and outputs."""
    for path in sorted(out.iterdir()):
        kind = "report" if path.name.endswith(".report.json") else "file"
        print(f"{file_hash(path, pixels=pixels)}  {kind}:{path.name}")


def main(folder: Path, *, pixels: bool = False) -> int:
    inputs_dir, out = folder / "in", folder / "out"
    inputs_dir.mkdir(parents=True, exist_ok=True)
    out.mkdir(parents=True, exist_ok=True)
    inputs = make_inputs(inputs_dir)
    folders = (str(out), str(inputs_dir), str(REPO))
    runner = CliRunner()
    failed = 0
    for name, args in commands(inputs, out):
        res = runner.invoke(cli, ["--json", *map(str, args)])
        if res.exception is not None and not isinstance(res.exception, SystemExit):
            print(f"# {name}: {type(res.exception).__name__}: {res.exception}", file=sys.stderr)
            failed += 1
            continue
        try:
            report = json.loads(res.stdout)
        except ValueError:
            print(f"# {name}: exit {res.exit_code}, no JSON: {res.output[-300:]}",
                  file=sys.stderr)
            failed += 1
            continue
        text = json.dumps({"exit": res.exit_code, **strip(report, folders)}, sort_keys=True)
        (out / f"{name}.report.json").write_text(text)
    hash_files(out, pixels=pixels)
    return 1 if failed else 0


if __name__ == "__main__":
    args = sys.argv[1:]
    pixels = "--pixels" in args
    if "--hash-only" in args:
        hash_files(Path(args[args.index("--hash-only") + 1]) / "out", pixels=True)
        sys.exit(0)
    rest = [a for a in args if not a.startswith("--")]
    sys.exit(main(Path(rest[0] if rest else "check_outputs"), pixels=pixels))
