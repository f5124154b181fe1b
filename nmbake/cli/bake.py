"""``nmbake bake``: a high-poly surface into a low-poly mesh's tangent frames."""

from __future__ import annotations

import dataclasses
import threading
import time
from pathlib import Path
from typing import Any

import click

from nmbake.cli import cli, input_mesh, progress, say
from nmbake.cli.output import ENGINE_FLAGS, engine_options
from nmbake.pipeline import Asset, Step

from nmbake.bake import (  # noqa: E402  isort: skip
    DEFAULT_BITS, MATCHES, PROJECTIONS, SPACES, BakeOptions,
)
from nmbake.encoding import CONVENTIONS, DEFAULT_CONVENTION  # noqa: E402  isort: skip

DEFAULTS = BakeOptions()


def parse_distance(text: str | None) -> tuple[float | None, float | None]:
    """``"0.1"`` -> (0.1, 0.1); ``"0.1,0.05"`` -> (front, rear)."""
    if not text:
        return None, None
    parts = text.split(",")
    try:
        vals = [float(x) for x in parts]
    except ValueError:
        raise click.BadParameter(f"{text!r} is not FRONT[,REAR]",
                                 param_hint="--max-distance") from None
    if len(vals) == 1:
        return vals[0], vals[0]
    if len(vals) == 2:
        return vals[0], vals[1]
    raise click.BadParameter(f"{text!r} is not FRONT[,REAR]", param_hint="--max-distance")


@cli.command(
    "bake",
    short_help="Bake a high-poly mesh's normals into a low-poly mesh's frames.",
    epilog="""\b
Examples:
  nmbake bake --high statue_high.obj --low statue_low.glb -o statue_n.png --size 2048
  nmbake unwrap low.obj tangents bake --high high.obj -o n.png validate
  nmbake bake --high h.ply --low l.obj -o n.png --samples 4 --cage l_cage.obj --bits 16
  nmbake bake --high props_high.glb --low props_low.glb -o props_n.png --match name
""",
)
@click.option("--high", "high_path", type=click.Path(path_type=Path, dir_okay=False),
              required=True, help="The detailed mesh whose normals are baked.")
@click.option("--low", "low_path", type=click.Path(path_type=Path, dir_okay=False),
              default=None, help="The mesh with UVs (default: the chain's mesh).")
@click.option("-o", "--output", type=click.Path(path_type=Path, dir_okay=False),
              required=True, help="Normal map to write (.png, .tif, .exr, .tga, or .dds/.ktx2 "
                                  "for engines: BC5 with mips by default).")
@click.option("--size", type=click.IntRange(1, 32768), default=None,
              help=f"Square map size (default {DEFAULTS.width}).")
@click.option("--width", type=click.IntRange(1, 32768), default=None)
@click.option("--height", type=click.IntRange(1, 32768), default=None)
@click.option("--samples", type=int, default=DEFAULTS.samples, show_default=True,
              help="Rays per texel on a square grid (1, 4, 9, 16...).")
@click.option("--projection", type=click.Choice(PROJECTIONS), default=DEFAULTS.projection,
              show_default=True, help="averaged: along smoothed normals; hard: face normals.")
@click.option("--extrusion", type=float, default=None,
              help="How far outside the low surface rays start (default: 2% of its size).")
@click.option("--cage", "cage_path", type=click.Path(path_type=Path, dir_okay=False),
              default=None, help="A cage mesh with the low mesh's topology.")
@click.option("--max-distance", default=None, metavar="FRONT[,REAR]",
              help="Search distance outside and inside the low surface.")
@click.option("--backfaces", is_flag=True, help="Accept hits on back faces of the high mesh.")
@click.option("--space", type=click.Choice(SPACES), default=DEFAULTS.space, show_default=True)
@click.option("--padding", type=click.IntRange(0, 4096), default=DEFAULTS.padding,
              show_default=True, help="Texels filled outward from each chart.")
@click.option("--miss-mask", type=click.Path(path_type=Path, dir_okay=False), default=None,
              help="Also write the texels whose rays hit nothing (white) as an 8-bit PNG.")
@click.option("--bits", type=click.Choice(["8", "16", "32"]), default=None,
              help=f"Output depth (default {DEFAULT_BITS}; 8 for .tga).")
@click.option("--convention", type=click.Choice(CONVENTIONS), default=DEFAULT_CONVENTION,
              show_default=True)
@click.option("--threads", "--processes", "threads", type=click.IntRange(1, 256), default=None,
              help="Threads casting rays (default: all cores; --processes is the old name).")
@click.option("--max-missed", type=click.FloatRange(0, 1), default=DEFAULTS.max_missed,
              show_default=True, metavar="FRACTION",
              help="Fail when more than this share of covered texels miss the high mesh.")
@click.option("--match", type=click.Choice(MATCHES), default=DEFAULTS.match, show_default=True,
              help="name: each low part takes rays only from the high part of its name "
                   "(crate_low / crate_high, or equal names).")
@engine_options
def bake_command(high_path: Path, low_path: Path | None, output: Path, **kw: Any) -> Step:
    """Bake a high-poly mesh's normals into the low mesh's MikkTSpace frames (or object space).

    Both meshes are baked in world space (every glTF node transform applied).
    """
    front, rear = parse_distance(kw.pop("max_distance"))
    size = kw.pop("size")
    width = kw.pop("width") or size or DEFAULTS.width
    height = kw.pop("height") or size or DEFAULTS.height
    engine = {k: kw.pop(k) for k in ENGINE_FLAGS}
    flags = ("samples", "projection", "extrusion", "backfaces", "space", "padding", "threads",
             "max_missed", "match")
    options = dataclasses.replace(DEFAULTS, width=width, height=height, max_front=front,
                                  max_rear=rear, **{k: kw[k] for k in flags})

    def step(asset: Asset) -> Asset:
        return run_bake(asset, high_path, low_path, output, options=options,
                        cage_path=kw["cage_path"], miss_mask=kw["miss_mask"],
                        bits=None if kw["bits"] is None else int(kw["bits"]),
                        convention=kw["convention"], engine=engine)

    return step


def _load_high(path: Path, match: str, cancel: threading.Event) -> tuple[Any, dict[str, Any]]:
    """Read the high mesh and build its scenes (in a thread beside the low mesh's work); the
    mesh itself is dropped, only what the bake needs is kept. Once ``cancel`` is set (the low
    side failed) it stops before its next step."""
    from nmbake.bake import prepare_high
    from nmbake.io.meshes import read_mesh, read_report

    box = [read_mesh(path)]
    report = read_report(box[0])
    if cancel.is_set():
        from nmbake._bake_rays import Cancelled

        raise Cancelled
    # prepare_high holds the only reference
    return prepare_high(box.pop(), match=match, cancel=cancel), report


def _low_with_tangents(low: Any, space: str) -> tuple[Any, str | None, float]:
    """The low mesh with tangents (computed in each part's own space when it has none)."""
    from nmbake.tangents import mesh_with_tangents

    if space != "tangent" or low.tangents is not None:
        return low, None, 0.0
    t0 = time.perf_counter()
    out, trep = mesh_with_tangents(low)
    note = f"tangents computed (mikktspace, {trep['fallback_frames']} fallback)"
    return out, note, time.perf_counter() - t0


def _inputs(asset: Asset, high_path: Path, low_path: Path | None, cage_path: Path | None,
            options: BakeOptions) -> tuple[Any, ...]:
    """Both halves of the bake's input: the high mesh read and its BVH built in a thread
    while the low mesh is read, gets its tangents and is sampled (the readers and the
    compiled loops release the GIL). Returns the low mesh (its own space, with tangents),
    its name, the tangents note and seconds, the cage, the low samples and the map's buffer
    (or None), the high surface, its read report and how long the main thread waited."""
    from nmbake.bake import map_buffer, prepare_low, running_beside
    from nmbake.errors import InputError
    from nmbake.io.meshes import read_mesh

    # A low-side error surfaces at once: the high thread is told to stop at its next step
    # (read, BVH) and not waited for; the command's exit (os._exit) ends it.
    with running_beside(_load_high, high_path, options.match) as high_job:
        low, low_name = input_mesh(asset, low_path, "bake")
        low_name = str(low_name or "the chain's mesh")
        if low.uvs is None:
            raise InputError(f"{low_name}: the low mesh has no UVs; run `nmbake unwrap "
                             f"{low_name} tangents bake ...` first")
        low, note, t_tangents = _low_with_tangents(low, options.space)
        cage = read_mesh(cage_path) if cage_path is not None else None
        prep = prepare_low(low, options=options, cage=cage, name=low_name)
        # the map's memory, touched while the high thread still works (a core to spare)
        buf = map_buffer(options.width, options.height) if not high_job.done() else None
        t_wait = time.perf_counter()
        surface, high_read = high_job.result()
        t_wait = time.perf_counter() - t_wait
    return low, low_name, note, t_tangents, cage, (prep, buf), surface, high_read, t_wait


def run_bake(asset: Asset, high_path: Path, low_path: Path | None, output: Path, *,
             options: BakeOptions, cage_path: Path | None, miss_mask: Path | None,
             bits: int | None, convention: str, engine: dict[str, Any] | None = None) -> Asset:
    from nmbake.bake import bake_prepared
    from nmbake.cli.output import map_target
    from nmbake.io.images import check_image_output
    from nmbake.io.meshes import read_report

    t0 = time.perf_counter()
    options.check()
    target = map_target(output, bits=bits, source_bits=DEFAULT_BITS, engine=engine)
    if miss_mask is not None:
        check_image_output(miss_mask, 8)
    low, low_name, tangents_note, t_tangents, cage, prep, surface, high_read, t_wait = \
        _inputs(asset, high_path, low_path, cage_path, options)
    names = (low_name, str(high_path))
    # the bar counts samples cast (covered sub-samples and conservative ones), not W * H * S
    with progress("bake", sum(len(seg[0]) for seg in prep[0].segments)) as bar:
        result = bake_prepared(prep[0], surface, options=options, progress=bar, names=names,
                               out=prep[1])
    del surface, prep
    t_write = time.perf_counter()
    nm, written = _write_maps(result, target, miss_mask, convention, options.space,
                              [high_path, low_path, cage_path])
    rep = result.report
    phases = {"read_low": low.read_seconds, "read_high": high_read["seconds"],
              "tangents": t_tangents, **rep["phases"], "write": time.perf_counter() - t_write,
              "waiting_for_high": t_wait}
    read = {"high": high_read, "low": read_report(low)}
    if cage is not None:
        read["cage"] = read_report(cage)
    report = {"step": "bake", "high": high_path, "low": low_name, **written,
              "miss_mask": miss_mask, **rep,
              "tangents": tangents_note or "from the mesh", "read": read,
              "phases": {k: round(max(v, 0.0), 4) for k, v in phases.items()},
              "seconds": round(time.perf_counter() - t0, 4)}
    for line in rep["warnings"]:
        click.echo(f"nmbake: warning: {low_name}: {line}", err=True)
    unbaked = "flat" if rep["space"] == "tangent" else "low normal"  # as object space fills
    unmatched = (f", {rep['texels_unmatched']} unmatched ({unbaked})" if rep["texels_unmatched"]
                 else "")
    if rep["texels_singular_frame"]:
        unmatched += f", {rep['texels_singular_frame']} in singular frames (flat)"
    say(f"bake: {high_path} -> {output} ({rep['size'][0]} x {rep['size'][1]}, {rep['space']}, "
        f"{rep['projection']}, {rep['samples']} sample(s)/texel): {rep['texels_covered']} "
        f"texels, {rep['texels_missed']} missed{unmatched}, {rep['rays']} rays "
        f"({rep['rays_per_second_per_core'] / 1e6:.1f} M/s/core), {report['seconds']:.2f} s")
    return asset.with_report(report, normal_map=nm, mesh=low,
                             mesh_path=low_path if low_path is not None else asset.mesh_path)


def _write_maps(result: Any, target: Any, miss_mask: Path | None, convention: str,
                space: str, inputs: list[Path | None]) -> tuple[Any, dict[str, Any]]:
    """Write the map through the shared output path (and the miss mask); returns the chain's
    NormalMap and the report fields of the map written."""
    import numpy as np

    from nmbake.cli.output import write_map
    from nmbake.io.images import write_image

    if target.texture is None:  # encoded here in strips: the same codes, on all cores
        out = write_map(target, pixels=_encode(result.normals, target.compute_bits, convention),
                        convention=convention, space=space, inputs=inputs)
    else:
        out = write_map(target, normals=result.normals, convention=convention, space=space,
                        inputs=inputs)
    if miss_mask is not None:
        write_image(miss_mask, (result.missed * np.uint8(255))[..., None], inputs=inputs)
    return out


def _encode(normals: Any, bits: int, convention: str, rows: int = 256) -> Any:
    """:func:`~nmbake.encoding.encode_normals` in strips of ``rows`` on all cores (each texel
    is encoded alone, so the strips give the same codes; numpy releases the GIL, and a strip's
    temporaries stay in cache: 0.33-0.68 s -> 0.07-0.09 s for 4096 x 4096, measured)."""
    import os
    from concurrent.futures import ThreadPoolExecutor

    import numpy as np

    from nmbake.encoding import encode_normals

    if normals.shape[0] <= rows:
        return encode_normals(normals, bits=bits, convention=convention)
    first = encode_normals(normals[:rows], bits=bits, convention=convention)
    out = np.empty(normals.shape, first.dtype)
    out[:rows] = first

    def strip(a: int) -> None:
        out[a:a + rows] = encode_normals(normals[a:a + rows], bits=bits, convention=convention)

    with ThreadPoolExecutor(os.cpu_count() or 1, thread_name_prefix="nmbake-encode") as pool:
        list(pool.map(strip, range(rows, normals.shape[0], rows)))
    return out
