"""``nmbake bake``: a high-poly surface into a low-poly mesh's tangent frames."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import click

from nmbake.cli import cli, input_mesh, progress, say
from nmbake.pipeline import Asset, Step

from nmbake.bake import PROJECTIONS, SPACES, BakeOptions  # noqa: E402  isort: skip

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
""",
)
@click.option("--high", "high_path", type=click.Path(path_type=Path, dir_okay=False),
              required=True, help="The detailed mesh whose normals are baked.")
@click.option("--low", "low_path", type=click.Path(path_type=Path, dir_okay=False),
              default=None, help="The mesh with UVs (default: the chain's mesh).")
@click.option("-o", "--output", type=click.Path(path_type=Path, dir_okay=False),
              required=True, help="Normal map to write (.png, .tif, .exr, .tga).")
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
              help="Output depth (default 16; 8 for .tga).")
@click.option("--convention", type=click.Choice(["opengl", "directx"]), default="opengl",
              show_default=True)
@click.option("--processes", type=click.IntRange(1, 256), default=None,
              help="Ray-casting worker processes (default: all cores).")
def bake_command(high_path: Path, low_path: Path | None, output: Path, **kw: Any) -> Step:
    """Bake a high-poly mesh's normals into the low mesh's MikkTSpace frames (or object space)."""
    front, rear = parse_distance(kw.pop("max_distance"))
    size = kw.pop("size")
    width = kw.pop("width") or size or DEFAULTS.width
    height = kw.pop("height") or size or DEFAULTS.height
    options = BakeOptions(
        width=width, height=height, samples=kw["samples"], projection=kw["projection"],
        extrusion=kw["extrusion"], max_front=front, max_rear=rear, backfaces=kw["backfaces"],
        space=kw["space"], padding=kw["padding"], processes=kw["processes"],
    )

    def step(asset: Asset) -> Asset:
        return run_bake(asset, high_path, low_path, output, options=options,
                        cage_path=kw["cage_path"], miss_mask=kw["miss_mask"],
                        bits=None if kw["bits"] is None else int(kw["bits"]),
                        convention=kw["convention"])

    return step


def run_bake(asset: Asset, high_path: Path, low_path: Path | None, output: Path, *,
             options: BakeOptions, cage_path: Path | None, miss_mask: Path | None,
             bits: int | None, convention: str) -> Asset:
    import numpy as np

    from nmbake.bake import bake_normals
    from nmbake.encoding import encode_normals
    from nmbake.errors import InputError
    from nmbake.io.images import (
        as_stored,
        check_image_output,
        compute_bits,
        output_bits,
        write_image,
    )
    from nmbake.io.meshes import read_mesh
    from nmbake.pipeline import NormalMap
    from nmbake.tangents import mesh_with_tangents

    t0 = time.perf_counter()
    out_bits = output_bits(output, bits, 16)
    check_image_output(output, out_bits)
    if miss_mask is not None:
        check_image_output(miss_mask, 8)
    low, low_name = input_mesh(asset, low_path, "bake", "--low LOW")
    low_name = low_name or "the chain's mesh"
    if low.uvs is None:
        raise InputError(f"{low_name}: the low mesh has no UVs; run `nmbake unwrap "
                         f"{low_name} tangents bake ...` first")
    tangents_note = None
    if options.space == "tangent" and low.tangents is None:
        low, trep = mesh_with_tangents(low)
        tangents_note = f"tangents computed (mikktspace, {trep['fallback_frames']} fallback)"
    high = read_mesh(high_path)
    cage = read_mesh(cage_path) if cage_path is not None else None
    try:
        with progress("bake", options.width * options.height * options.samples) as bar:
            result = bake_normals(low, high, options=options, cage=cage, progress=bar)
    except InputError as exc:
        raise InputError(f"{low_name}: {exc}") from None
    pixels = as_stored(encode_normals(result.normals, bits=compute_bits(output, out_bits),
                                      convention=convention), output, out_bits)
    inputs = [high_path, low_path, cage_path]
    write_image(output, pixels, inputs=inputs)
    if miss_mask is not None:
        write_image(miss_mask, (result.missed * np.uint8(255))[..., None], inputs=inputs)
    rep = result.report
    report = {"step": "bake", "high": high_path, "low": low_name, "output": output,
              "miss_mask": miss_mask, "bits": out_bits, "convention": convention, **rep,
              "tangents": tangents_note or "from the mesh",
              "seconds": round(time.perf_counter() - t0, 4)}
    say(f"bake: {high_path} -> {output} ({rep['size'][0]} x {rep['size'][1]}, {rep['space']}, "
        f"{rep['projection']}, {rep['samples']} sample(s)/texel): {rep['texels_covered']} "
        f"texels, {rep['texels_missed']} missed, {rep['rays']} rays "
        f"({rep['rays_per_second_per_core'] / 1e6:.1f} M/s/core), {report['seconds']:.2f} s")
    nm = NormalMap(pixels=pixels, bits=out_bits, convention=convention, path=output)
    return asset.with_report(report, normal_map=nm, mesh=low,
                             mesh_path=low_path if low_path is not None else asset.mesh_path)
