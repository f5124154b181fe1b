"""``nmbake height2normal``: a height map in, a tangent-space normal map out."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Any

import click

from nmbake.cli import cli, progress, say
from nmbake.cli.output import ENGINE_FLAGS, engine_options, map_target, write_map
from nmbake.pipeline import Asset, Step

# Imported for their defaults and choices only (light modules: no numpy work at import).
from nmbake.heightmap import CHANNELS, EDGES, NormalOptions  # isort: skip
from nmbake.derivatives import FILTERS  # isort: skip

DEFAULTS = NormalOptions()
ALPHA = ("keep", "height", "none")


def parse_scales(text: str | None) -> tuple[tuple[float, float], ...]:
    """``"1:1,2:0.5,4"`` -> ((1, 1), (2, 0.5), (4, 1)): sigma in texels, weight (default 1)."""
    if not text:
        return ()
    bands = []
    for item in text.split(","):
        sigma, _, weight = item.strip().partition(":")
        try:
            bands.append((float(sigma), float(weight) if weight else 1.0))
        except ValueError:
            raise click.BadParameter(
                f"{item!r} is not SIGMA[:WEIGHT]; e.g. --scales 1:1,2:0.5,4:0.25",
                param_hint="--scales",
            ) from None
    return tuple(bands)


@cli.command(
    "height2normal",
    short_help="Turn a height map into a tangent-space normal map.",
    epilog="""\b
Examples:
  nmbake height2normal rock_h.png -o rock_n.png
  nmbake height2normal terrain.exr -o n.png --height-range 2 --texture-size 64 --edges wrap
  nmbake height2normal h.png -o n.png --compat nvtt
""",
)
@click.argument("height", type=click.Path(path_type=Path, dir_okay=False))
@click.option("-o", "--output", type=click.Path(path_type=Path, dir_okay=False), required=True,
              help="Normal map to write (.png, .tif, .exr, .tga; .dds, .ktx2: BC5 + mips).")
@click.option("--channel", type=click.Choice(CHANNELS), default="auto", show_default=True,
              help="Height source: auto = the single channel, or luma of RGB.")
@click.option("--invert", is_flag=True, help="Dark is high.")
@click.option("--filter", "filter", type=click.Choice(FILTERS), default=DEFAULTS.filter,
              show_default=True, help="Derivative kernel (all unit gain); auto picks by depth.")
@click.option("--compat", type=click.Choice(["gimp", "nvtt"]), default=None,
              help="Reproduce GIMP's normalmap plugin or NVIDIA Texture Tools exactly.")
@click.option("--scales", default=None, metavar="SIGMA[:W],...",
              help="Multi-scale detail: derivative-of-Gaussian bands, e.g. 1:1,2:0.5,4:0.25.")
@click.option("--strength", type=float, default=DEFAULTS.strength, show_default=True,
              help="Slope per unit height per texel (S).")
@click.option("--height-range", type=float, default=None,
              help="Height of the full 0..1 range in world units (with --texture-size).")
@click.option("--texture-size", type=float, default=None,
              help="Width of the texture in world units (with --height-range).")
@click.option("--edges", type=click.Choice(EDGES), default=None,
              help="Border rule: clamp (default), wrap (tileable), mirror.")
@click.option("--convention", type=click.Choice(["opengl", "directx"]), default=None,
              help="Green channel: opengl (default; glTF, Blender, Unity) or directx (Unreal).")
@click.option("--flip-x", is_flag=True, help="Negate red.")
@click.option("--min-z", type=float, default=DEFAULTS.min_z, show_default=True,
              help="Clamp tilt so that n.z >= this.")
@click.option("--bits", type=click.Choice(["8", "16", "32"]), default=None,
              help="Output depth (default: 8 for 8-bit input, else 16; EXR: half/float).")
@click.option("--signed", is_flag=True, help="Float output: raw -1..1 instead of 0..1.")
@click.option("--dither", is_flag=True, help="Dither integer output (trades banding for noise).")
@click.option("--alpha", type=click.Choice(ALPHA), default="keep", show_default=True,
              help="Alpha: keep the input's, store the height, or none.")
@click.option("--compression", type=click.IntRange(0, 9), default=None,
              help="PNG zlib level (default 1: fast; 9: smallest). 0 also turns off TIFF/EXR zip.")
@click.option("--threads", type=click.IntRange(1, 256), default=None, help="Worker threads.")
@click.option("--mesh", "mesh_path", type=click.Path(path_type=Path, dir_okay=False),
              default=None,
              help="Displace this mesh (UVs) by the heights along its normals and write the "
                   "normals of that surface in its frames (needs --height-range).")
@engine_options
def height2normal_command(height: Path, output: Path, **kw: Any) -> Step:
    """Turn a height map into a tangent-space normal map (n = (-S dh/dx, S dh/dy, 1)).

    With -o NAME.dds or NAME.ktx2 the map is stored as engines load it: BC5 (x, y; z rebuilt)
    with a full mip chain of renormalised averages unless --format or --mips say otherwise.
    """
    bits = None if kw["bits"] is None else int(kw["bits"])
    engine = {k: kw.pop(k) for k in ENGINE_FLAGS}
    options = dataclasses.replace(DEFAULTS, scales=parse_scales(kw.pop("scales")),
                                  **{k: kw[k] for k in NORMAL_FLAGS})
    mesh_path = kw["mesh_path"]

    def step(asset: Asset) -> Asset:
        if mesh_path is not None:
            return run_displacement(asset, height, output, mesh_path, options=options,
                                    bits=bits, channel=kw["channel"],
                                    compression=kw["compression"], engine=engine)
        return run_height2normal(
            asset, height, output, options=options, bits=bits, channel=kw["channel"],
            alpha=kw["alpha"], compression=kw["compression"], engine=engine,
        )

    return step


NORMAL_FLAGS = ("filter", "strength", "height_range", "texture_size", "edges", "convention",
                "flip_x", "invert", "min_z", "signed", "dither", "compat", "threads")
"""The flags that are :class:`~nmbake.heightmap.NormalOptions` fields of the same name."""


def open_height(height_path: Path, output: Path, bits: int | None,
                engine: dict[str, Any] | None = None) -> tuple[Any, Any, int, Any]:
    """Read the height map and settle the output (:func:`~nmbake.cli.output.map_target`),
    checking it before any work (a bad -o leaves nothing behind). Returns pixels, info, the
    source depth and the target."""
    from nmbake.io.images import read_image

    pixels, info = read_image(height_path)
    source_bits = 32 if info.is_float else info.bits
    target = map_target(output, bits=bits, source_bits=source_bits, engine=engine)
    return pixels, info, source_bits, target


def run_height2normal(
    asset: Asset,
    height_path: Path,
    output: Path,
    *,
    options: NormalOptions,
    bits: int | None,
    channel: str,
    alpha: str,
    compression: int | None,
    engine: dict[str, Any] | None = None,
) -> Asset:
    """Read, convert, write; errors from the core are prefixed with the file they concern."""
    import numpy as np

    from nmbake.encoding import dtype_for_bits, to_depth
    from nmbake.errors import InputError, OptionError
    from nmbake.heightmap import fixed_bits, height_to_normal, image_heights, written_tilt

    t0 = time.perf_counter()
    requested = bits if bits is not None else fixed_bits(options)
    pixels, _, source_bits, target = open_height(height_path, output, requested, engine)
    if target.texture is not None and alpha == "height":
        raise OptionError(f"{output}: a {target.texture.fmt} texture stores no alpha; drop "
                          "--alpha height or write an image (.png, .tif, .exr, .tga)")
    opts = dataclasses.replace(options, bits=target.compute_bits,
                               signed=target.signed(options.signed))
    opts.check()
    try:
        h, source_bits = image_heights(pixels, options=opts, channel=channel,
                                       source_bits=source_bits)
        keep_alpha = (alpha == "keep" and pixels.shape[2] in (2, 4) and channel != "a"
                      and target.texture is None)
        nch = 4 if alpha == "height" or keep_alpha else 3
        out = np.empty((*h.shape, nch), dtype=dtype_for_bits(opts.bits))
        with progress("height2normal", h.size) as bar:
            _, report = height_to_normal(
                h, options=opts, out=out, progress=bar, input_bits=source_bits
            )
    except InputError as exc:
        raise InputError(f"{height_path}: {exc}") from None
    if nch == 4:
        out[..., 3] = to_depth(pixels[..., -1] if keep_alpha else h, opts.bits)
    nm, written = write_map(target, pixels=out, convention=report["convention"],
                            signed=opts.signed, inputs=[height_path], compression=compression,
                            attributes={"nmbake:convention": report["convention"]})
    if nm.pixels.dtype != out.dtype:  # stored narrower (half floats, textures): re-measure
        report.update(written_tilt(nm.pixels, signed=nm.signed))
    warnings = flat_warning(report, options)
    report = {"step": "height2normal", "input": height_path, "output": output,
              **report, **written, "alpha": alpha if nch == 4 else "none",
              "warnings": warnings, "seconds": round(time.perf_counter() - t0, 4)}
    for line in warnings:
        click.echo(f"nmbake: warning: {output}: {line}", err=True)
    say(f"height2normal: {height_path} -> {output} ({report['size'][0]} x {report['size'][1]}, "
        f"filter {report['filter']}, {_stored(report)}, {report['convention']}, "
        f"max tilt {report['max_tilt_deg']:.1f} deg, {report['seconds']:.2f} s)")
    return asset.with_report(report, normal_map=nm)


def _stored(report: dict[str, Any]) -> str:
    """How the map was stored, for the summary line: its depth, or its texture format."""
    tex = report.get("texture")
    if tex is None:
        return f"{report['bits']} bit"
    levels = f"{tex['levels']} level{'s' if tex['levels'] > 1 else ''}"
    error = (f", error mean {tex['error_deg']['mean']:.3f} / p99 {tex['error_deg']['p99']:.3f}"
             " deg" if "error_deg" in tex else "")
    return f"{tex['format']} {tex['container']}, {levels}{error}"


FLAT_TILT_DEG = 5.0
"""A map whose steepest texel tilts less than this looks flat under any light."""


def flat_warning(report: dict[str, Any], options: NormalOptions) -> list[str]:
    """The warning line for a visually flat output, naming the flag to raise (or none)."""
    tilt = float(report["max_tilt_deg"])
    if tilt >= FLAT_TILT_DEG:
        return []
    if tilt == 0:
        return ["the heights do not vary, so the map is flat (0 deg tilt) at any strength"]
    if report.get("strength_from") == "physical":
        flag = (f"raise --height-range (now {options.height_range:g}) or lower "
                f"--texture-size (now {options.texture_size:g})")
    else:
        flag = f"raise --strength (now {report['strength']:g})"
    return [f"the map is visually flat (max tilt {tilt:.1f} deg, under {FLAT_TILT_DEG:g}); "
            f"{flag} for visible relief"]


def run_displacement(
    asset: Asset,
    height_path: Path,
    output: Path,
    mesh_path: Path,
    *,
    options: NormalOptions,
    bits: int | None,
    channel: str,
    compression: int | None,
    engine: dict[str, Any] | None = None,
) -> Asset:
    """Heights displacing a mesh: the normals its displaced surface would bake to."""

    from nmbake.displacement import displacement_normals
    from nmbake.errors import InputError, OptionError
    from nmbake.heightmap import height_gradients, image_heights, resolved_convention
    from nmbake.io.meshes import read_mesh
    from nmbake.tangents import mesh_with_tangents

    t0 = time.perf_counter()
    if options.height_range is None or options.texture_size is not None:
        raise OptionError("with --mesh, give --height-range H (world units of the full height "
                          "range) and no --texture-size: the mesh gives the texel size")
    if options.compat:
        raise OptionError("--compat does not combine with --mesh")
    pixels, _, source_bits, target = open_height(height_path, output, bits, engine)
    mesh = read_mesh(mesh_path)
    if mesh.uvs is None:
        raise InputError(f"{mesh_path}: the mesh has no UVs; run `nmbake unwrap {mesh_path}` "
                         "first")
    if mesh.tangents is None:
        mesh, _ = mesh_with_tangents(mesh)
    h_range = float(options.height_range)
    opts = dataclasses.replace(options, height_range=None, texture_size=None)
    try:
        h, source_bits = image_heights(pixels, options=opts, channel=channel,
                                       source_bits=source_bits)
        gx, gy, h01, rep = height_gradients(h, options=opts, input_bits=source_bits)
    except InputError as exc:
        raise InputError(f"{height_path}: {exc}") from None
    result = displacement_normals((gx, gy), h01, mesh, height_range=h_range)
    if not result.covered.any():  # as bake refuses: a flat map of no texel is no output
        size = f"{result.report['size'][0]} x {result.report['size'][1]}"
        raise InputError(f"{mesh_path}: the mesh's UVs cover no texel of the {size} map (all "
                         "UVs equal, zero-area UV triangles, or all outside 0..1); give it a "
                         f"UV layout: `nmbake unwrap {mesh_path} --force -o NEW.obj`")
    convention = resolved_convention(options)
    nm, written = write_map(target, normals=result.normals, convention=convention,
                            inputs=[height_path, mesh_path], compression=compression)
    if result.report["texels_singular_frame"]:
        click.echo(f"nmbake: warning: {mesh_path}: {result.report['texels_singular_frame']} "
                   "covered texels lie where the mesh's tangent frame is singular (zero "
                   "tangents or normals, or tangents along the normal) and are flat in the "
                   "map; recompute the tangents (`nmbake tangents`) or fix those UVs", err=True)
    report = {"step": "height2normal", "mode": "displacement", "input": height_path,
              "mesh": mesh_path, "output": output, "filter": rep["filter"],
              "edges": rep["edges"], "convention": convention, "bits": written["bits"],
              **written, **result.report, "seconds": round(time.perf_counter() - t0, 4)}
    say(f"height2normal: {height_path} on {mesh_path} -> {output} (displacement "
        f"{h_range:g} units, filter {rep['filter']}, {result.report['texels_covered']} "
        f"texels, {report['seconds']:.2f} s)")
    return asset.with_report(report, normal_map=nm, mesh=mesh, mesh_path=mesh_path)
