"""``nmbake bench encode``: encode time against error for every engine format and encoder setting.

One normal map is made in the run (samples/rock_height.png through height2normal, resized to
the size asked; nmbake.analytic's wave field where the sample is absent), stored as 8-bit
codes, and decoded back: that is the source every encoder sees and every error is measured
against. Each format/setting encodes it with a full mip chain in this process (best of a few
runs); the texture's own report (nmbake.texture) gives level 0's mean and p99 angle, z rebuilt
as a shader does, and each mip level's mean angle to the renormalised average. The peer,
``nvcompress -bc5 -normal``, encodes the same map from a PNG as a whole command; its DDS is read
back with nmbake's reader and scored the same way.
"""

from __future__ import annotations

import contextlib
import shutil
import subprocess
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from nmbake.bench.peers import as_fast

BC7_PROFILES = ("ultrafast", "veryfast", "fast", "basic")
"""ispc-texcomp's BC7 presets measured ("slow" takes minutes at 2048² for little gain)."""
ROCK_STRENGTH = 60.0  # tilts up to about 32 degrees on the rock sample


def settings() -> list[tuple[str, str]]:
    """(format, setting) for every normal-map format and the encoder settings the core offers:
    BC7's presets (:data:`nmbake.blocks.BC7_PROFILE`); one fixed setting for the others."""
    from nmbake.blocks import BC3_LEVEL, BC7_PROFILE, NORMAL_FORMATS

    rows = []
    for fmt in NORMAL_FORMATS:
        if fmt == "bc7":
            rows += [(fmt, p + (" (default)" if p == BC7_PROFILE else "")) for p in BC7_PROFILES]
        else:  # the level named from the core's constant: the label follows a change of it
            rows.append((fmt, {"bc5": "quicktex rgbcx", "bc3n": f"quicktex level {BC3_LEVEL}"}
                         .get(fmt, "uncompressed")))
    return rows


@contextlib.contextmanager
def bc7_profile(name: str) -> Iterator[None]:
    """The core's BC7 preset set to ``name`` for the duration (the one knob it offers)."""
    from nmbake import blocks

    old = blocks.BC7_PROFILE
    blocks.BC7_PROFILE = name
    try:
        yield
    finally:
        blocks.BC7_PROFILE = old


def source_map(size: int) -> tuple[npt.NDArray[np.float32], str]:
    """The benchmark's unit normals (size², opengl axes, decoded from 8-bit codes) and what
    they are."""
    from nmbake.analytic import wave_field
    from nmbake.encoding import decode_normals
    from nmbake.heightmap import NormalOptions, height_to_normal
    from nmbake.mips import normalise

    rock = Path(__file__).resolve().parents[2] / "samples" / "rock_height.png"
    if rock.is_file():
        import OpenImageIO as oiio

        src = oiio.ImageBuf(str(rock))
        roi = oiio.ROI(0, size, 0, size, 0, 1, 0, src.spec().nchannels)
        h = oiio.ImageBufAlgo.resize(src, roi=roi).get_pixels(oiio.FLOAT)[..., 0]
        strength, what = ROCK_STRENGTH, f"samples/rock_height.png resized to {size}²"
    else:
        h, _, _, strength = wave_field(size, min_wavelength=16, slope=0.5, seed=7)
        what = f"nmbake.analytic wave field, {size}²"
    codes, _ = height_to_normal(np.ascontiguousarray(h, np.float32),
                                options=NormalOptions(strength=strength, bits=8))
    what += f", height2normal --strength {strength:g}, 8-bit codes"
    return normalise(decode_normals(codes, bits=8)), what


def encode_row(source: npt.NDArray[np.float32], fmt: str, setting: str, repeats: int
               ) -> dict[str, Any]:
    """Best-of-``repeats`` time of mips + encoding in process, and the texture's error report."""
    from nmbake.bench import best_time
    from nmbake.texture import TextureOptions, encode_texture

    profile = setting.split()[0] if fmt == "bc7" else None
    with bc7_profile(profile) if profile else contextlib.nullcontext():
        fast = TextureOptions(fmt=fmt, measure=False)
        secs = best_time(lambda: encode_texture(source, options=fast), repeats)
        rep = encode_texture(source, options=TextureOptions(fmt=fmt)).report
    return _row(fmt, setting, secs, rep["levels"], rep, bytes=rep["bytes"])


def _row(fmt: str, setting: str, secs: float, levels: int, rep: dict[str, Any],
         **extra: Any) -> dict[str, Any]:
    """One table row from a texture's error report (:func:`nmbake.texture.compression_report`);
    ``extra`` fields follow ``levels``."""
    return {"format": fmt, "setting": setting, "seconds": secs, "levels": levels, **extra,
            "mean_deg": rep["error_deg"]["mean"], "p99_deg": rep["error_deg"]["p99"],
            "worst_mip_deg": max(rep["mip_mean_deg"][1:], default=0.0)}


def _scored(source: npt.NDArray[np.float32], dds: Path) -> tuple[int, dict[str, Any]]:
    """The levels of a DDS another command wrote, read with nmbake's reader, and their error
    report against ``source`` and its renormalised chain."""
    from nmbake.io.textures import read_texture
    from nmbake.mips import mip_chain
    from nmbake.texture import compression_report

    levels = read_texture(dds)
    chain = mip_chain(source, levels=len(levels), unit=True)
    return len(levels), compression_report(source, chain, levels)


def nvcompress_row(source: npt.NDArray[np.float32], repeats: int) -> dict[str, Any]:
    """``nvcompress -bc5 -normal`` on the source as an 8-bit PNG (whole command, full mips),
    scored on its DDS as read by nmbake; ``absent`` (and no row) where it cannot run."""
    from nmbake.bench import best_time
    from nmbake.encoding import encode_normals
    from nmbake.io.images import write_image

    nv = shutil.which("nvcompress")
    if nv is None:
        return {"absent": "nvcompress (apt-get install libnvtt-bin)"}
    with tempfile.TemporaryDirectory() as tmp:
        png = write_image(Path(tmp) / "n.png", encode_normals(source, bits=8))
        dds = Path(tmp) / "n.dds"
        cmd = [nv, "-bc5", "-normal", str(png), str(dds)]
        try:
            secs = best_time(lambda: subprocess.run(cmd, check=True, capture_output=True),
                             repeats)
            count, rep = _scored(source, dds)
        except (subprocess.CalledProcessError, OSError) as exc:
            return {"absent": f"nvcompress (failed here: {exc})"}
    return _row("bc5", "nvcompress -bc5 -normal", secs, count, rep)


def process_rows(source: npt.NDArray[np.float32], repeats: int) -> list[dict[str, Any]]:
    """``nmbake encode n.png -o n.dds`` (BC5, full mips) as a whole command, the way
    nvcompress is timed: a fresh process, the same 8-bit PNG; default and ``--no-measure``."""
    import sys

    from nmbake.bench import best_time
    from nmbake.encoding import encode_normals
    from nmbake.io.images import write_image

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        png = write_image(Path(tmp) / "n.png", encode_normals(source, bits=8))
        dds = Path(tmp) / "n.dds"
        base = [sys.executable, "-m", "nmbake", "-q", "encode", str(png), "-o", str(dds)]
        for label, extra in (("nmbake encode (whole command)", []),
                             ("nmbake encode --no-measure (whole command)", ["--no-measure"])):
            cmd = [*base, *extra]
            secs = best_time(lambda c=cmd: subprocess.run(c, check=True, capture_output=True),
                             repeats)
            rows.append(_row("bc5", label, secs, *_scored(source, dds)))
    return rows


def measure_encode(*, quick: bool = False, size: int | None = None,
               progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Every format/setting and the peer on one map (2048²; 256² with ``quick``)."""
    say = progress or (lambda _msg: None)
    side = size or (256 if quick else 2048)
    repeats = 1 if quick else 3
    source, what = source_map(side)
    rows = []
    for fmt, setting in settings():
        say(f"encode {fmt} {setting}")
        rows.append(encode_row(source, fmt, setting, repeats))
    say("encode peer: nvcompress")
    peer = nvcompress_row(source, repeats)
    say("encode: nmbake encode as a whole command")
    process = process_rows(source, repeats)
    return {"size": side, "map": what, "repeats": repeats, "rows": rows, "process": process,
            "peers": {"nvcompress": peer}}


def markdown_encode(res: dict[str, Any]) -> str:
    """The encode results as a Markdown table, with the ratio to nvcompress's time."""
    peer = res["peers"]["nvcompress"]
    lines = ["## encode", "",
             f"One map: {res['map']}; full mip chains. Time: mips and encoding of every level "
             f"in this process, best of {res['repeats']}. Error: level 0 against the source "
             "(decoded as a shader does, z rebuilt where the format drops it), mean and p99; "
             "worst mip: the largest mean angle of a level to the renormalised average of the "
             "source.", "",
             "| format | setting | seconds | mean deg | p99 deg | worst mip deg | "
             "against nvcompress's time |",
             "| --- | --- | ---: | ---: | ---: | ---: | --- |"]
    for r in [*res["rows"], *([peer] if peer.get("seconds") else [])]:
        vs = ("(the peer)" if r is peer else as_fast(r["seconds"], peer["seconds"], "nvcompress")
              if peer.get("seconds") else "-")
        lines.append(f"| {r['format']} | {r['setting']} | {r['seconds']:.4f} | "
                     f"{r['mean_deg']:.4f} | {r['p99_deg']:.4f} | {r['worst_mip_deg']:.4f} | "
                     f"{vs} |")
    if peer.get("absent"):
        lines += ["", f"Peer not measured (absent here): {peer['absent']}."]
    else:
        lines += ["", "nvcompress is timed as a whole command (start-up, PNG read, DDS write "
                  "included); its DDS is read back with nmbake's reader and scored the same way."]
    if res.get("process"):
        lines += ["", "The whole job, as nvcompress is timed (a fresh process, the same 8-bit "
                  f"PNG in, the DDS out; best of {res['repeats']}):", "",
                  "| command | seconds | mean deg | p99 deg | worst mip deg | against "
                  "nvcompress's time |", "| --- | ---: | ---: | ---: | ---: | --- |"]
        for r in res["process"]:
            vs = as_fast(r["seconds"], peer["seconds"], "nvcompress") if peer.get(
                "seconds") else "-"
            lines.append(f"| {r['setting']} | {r['seconds']:.4f} | {r['mean_deg']:.4f} | "
                         f"{r['p99_deg']:.4f} | {r['worst_mip_deg']:.4f} | {vs} |")
    return "\n".join(lines) + "\n"
