"""``nmbake unwrap``: a UV atlas (xatlas, out of process) for a mesh that has none."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Any

import click

from nmbake.cli import cli, input_mesh, say
from nmbake.pipeline import Asset, Step

# The options' defaults live in the core's dataclass (a light import: numpy only).
from nmbake.unwrap import UnwrapOptions  # noqa: E402  isort: skip

DEFAULTS = UnwrapOptions()


@cli.command(
    "unwrap",
    short_help="Make a UV atlas (xatlas) for a mesh without UVs.",
    epilog="""\b
Examples:
  nmbake unwrap scan.ply -o scan.glb --resolution 4096
  nmbake unwrap scan.ply tangents -o scan.glb
  nmbake --json unwrap cad.obj -o cad_uv.obj --padding 16 --max-cost 4
""",
)
@click.argument("mesh", required=False, type=click.Path(path_type=Path, dir_okay=False))
@click.option("-o", "--output", type=click.Path(path_type=Path, dir_okay=False), default=None,
              help="Mesh to write (.glb, .gltf, .obj, .ply, .npz; - for standard output as "
                   "GLB, obj:- etc. for another); in a chain it may be left out and the mesh "
                   "passes on.")
@click.option("--resolution", type=click.IntRange(min=0), default=DEFAULTS.resolution,
              show_default=True, help="Atlas width and height in texels, exactly (0: sized by "
                                      "--texels-per-unit).")
@click.option("--padding", type=click.IntRange(min=0), default=DEFAULTS.padding,
              show_default=True, help="Texels between charts (8 lasts 3 mip levels).")
@click.option("--texels-per-unit", type=click.FloatRange(min=0), default=DEFAULTS.texels_per_unit,
              show_default=True, help="Texels per surface unit; 0: the largest that fits.")
@click.option("--max-cost", type=click.FloatRange(min=0), default=DEFAULTS.max_cost,
              show_default=True, help="Chart growth limit: higher, fewer and larger charts.")
@click.option("--normal-deviation-weight", type=click.FloatRange(min=0),
              default=DEFAULTS.normal_deviation_weight, show_default=True,
              help="Cost of normals deviating within a chart.")
@click.option("--normal-seam-weight", type=click.FloatRange(min=0),
              default=DEFAULTS.normal_seam_weight, show_default=True,
              help="Cost of charts crossing hard edges (>1000: always cut there).")
@click.option("--straightness-weight", type=click.FloatRange(min=0),
              default=DEFAULTS.straightness_weight, show_default=True,
              help="Cost of ragged chart boundaries.")
@click.option("--roundness-weight", type=click.FloatRange(min=0),
              default=DEFAULTS.roundness_weight, show_default=True,
              help="Cost of long thin charts.")
@click.option("--max-chart-area", type=click.FloatRange(min=0), default=DEFAULTS.max_chart_area,
              show_default=True, help="Largest chart area in surface units (0: no limit).")
@click.option("--max-boundary-length", type=click.FloatRange(min=0),
              default=DEFAULTS.max_boundary_length, show_default=True,
              help="Longest chart border in surface units (0: no limit).")
@click.option("--max-iterations", type=click.IntRange(min=1), default=DEFAULTS.max_iterations,
              show_default=True, help="Chart-growing iterations (more: less distortion, slower).")
@click.option("--chunk-triangles", type=click.IntRange(min=0), default=DEFAULTS.chunk_triangles,
              show_default=True, help="Chart bigger parts as spatial clusters of this size "
                                      "(0: never split).")
@click.option("--max-flat-angle", type=click.FloatRange(min=0), default=DEFAULTS.max_flat_angle,
              show_default=True, help="Cut clusters where a near-flat region (which xatlas "
                                      "charts as one piece) bends more (degrees; 0: never).")
@click.option("--timeout", type=click.FloatRange(min=0, min_open=True), default=DEFAULTS.timeout,
              show_default=True, help="Seconds xatlas may run before it is stopped (exit 3).")
@click.option("--force", is_flag=True, help="Replace UVs the mesh already has.")
def unwrap_command(mesh: Path | None, output: Path | None, **flags: object) -> Step:
    """Make one UV atlas for MESH with xatlas, exactly --resolution texels square.

    MESH (.obj, .ply, .gltf, .glb) is cleaned first (non-finite values, duplicate vertices,
    zero-area faces; all reported). UVs it already has are kept exactly unless --force.
    Without MESH the mesh of the previous command is used.
    """
    options = dataclasses.replace(DEFAULTS, **flags)  # type: ignore[arg-type]

    def step(asset: Asset) -> Asset:
        return run_unwrap(asset, mesh, output, options)

    return step


def run_unwrap(asset: Asset, mesh_path: Path | None, output: Path | None,
               options: UnwrapOptions) -> Asset:
    """Read (or take the chain's mesh), unwrap, write, report."""
    from nmbake.io.meshes import check_mesh_output, read_report, write_mesh
    from nmbake.unwrap import unwrap_mesh

    t0 = time.perf_counter()
    options.check()
    if output is not None:
        check_mesh_output(output)
    mesh, source = input_mesh(asset, mesh_path, "unwrap")
    name = str(source) if source is not None else "mesh"
    t_read = time.perf_counter() - t0
    out_mesh, report = unwrap_mesh(mesh, options, name=name)
    t_write = 0.0
    if output is not None:
        t1 = time.perf_counter()
        write_mesh(output, out_mesh, inputs=[source])
        t_write = time.perf_counter() - t1
    report = {"step": "unwrap", "input": source, "output": output, **report,
              "normals_generated": mesh.normals_generated,
              **({"read": read_report(mesh)} if mesh_path is not None else {}),
              "read_seconds": round(t_read, 4), "write_seconds": round(t_write, 4),
              "total_seconds": round(time.perf_counter() - t0, 4)}
    say(summary(report, name, output))
    zero = report.get("zero_uv_area_triangles") or 0
    if zero:
        click.echo(f"nmbake: warning: unwrap: {name}: {zero} of {report['triangles_out']} "
                   "triangles have zero UV area (no texel maps to them, their stretch is "
                   "infinite: reported as n/a)", err=True)
    return asset.with_report(report, mesh=out_mesh,
                             mesh_path=output if output is not None else source)


def _worst(value: float | None) -> str:
    """A worst-case figure: the number, or n/a when zero-area UV triangles make it infinite."""
    return "n/a" if value is None else f"{value}"


def summary(report: dict[str, Any], name: str, output: Path | None) -> str:
    """The one-line human summary of an unwrap report."""
    where = output if output is not None else "(not written)"
    zero = int(report.get("zero_uv_area_triangles") or 0)
    stretch = (f"area stretch {report['area_stretch_mean']} mean / "
               f"{_worst(report['area_stretch_worst'])} worst, angle "
               f"{report['angle_distortion_mean']} / {_worst(report['angle_distortion_worst'])}")
    if zero:
        stretch += f" ({zero} zero-area UV triangle{'s' if zero != 1 else ''})"
    if report["kept_existing_uvs"]:
        return (f"unwrap: {name} -> {where}: the mesh has UVs ({report['charts']} charts, "
                f"{stretch}), kept them exactly; --force replaces them")
    removed = {k: v for k, v in report["removed"].items() if v}
    return (f"unwrap: {name} -> {where}: {report['charts']} charts in "
            f"{report['atlas_width']}x{report['atlas_height']} ({report['padding']} texels "
            f"padding), {100 * report['utilization']:.1f}% used, {stretch}, "
            f"{report['triangles_out']} triangles"
            + (", removed " + ", ".join(f"{v} {k.replace('_', ' ')}"
                                        for k, v in removed.items()) if removed else "")
            + f", {report['seconds']:.2f} s")
