"""``nmbake validate``: check a normal map (and the mesh it belongs to); exit 1 when it fails."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import click

from nmbake.cli import cli, optional_mesh, say
from nmbake.pipeline import Asset, Step

# Light module (numpy only at import): imported for the defaults of the threshold options.
from nmbake.validate import ValidateOptions  # noqa: E402  isort: skip
from nmbake.validate_report import summary_lines  # noqa: E402  isort: skip

DEFAULTS = ValidateOptions()
# Limits offered as options, with their help; the defaults come from ValidateOptions. max_*
# are the strict limits (warn above, fail with --strict); fail_* fail in any mode.
THRESHOLDS = {
    "max_decode": "Median ||n|-1| above which the map warns (a wrong decode is off 0.2-0.3).",
    "fail_decode": "Median ||n|-1| above which the map fails.",
    "length_tolerance": "Allowed ||n|-1| (p99) in units of the depth's quantisation bound "
                        "(2 for dithered maps); above it: a warning.",
    "max_truncation": "Truncation score (0 rounded, 1 truncated) above which: a warning.",
    "max_negative_z": "Share of texels with z <= 0 above which: a warning.",
    "fail_negative_z": "Share of texels with z <= 0 above which the map fails.",
    "low_z": "z below which a texel counts as nearly horizontal.",
    "max_low_z": "Share of texels with z < --low-z above which: a warning.",
    "fail_low_z": "Share of texels with z < --low-z above which it fails (none: never).",
    "min_convention_confidence": "How sure the green-channel test must be to fail a map.",
    "min_mean_z": "Smallest mean z of a tangent-space map (object space averages near 0).",
    "max_empty": "Share of empty texels (alpha 0 or black) above which the map fails.",
    "max_flat": "Share of flat texels above which the map fails (none: reported only).",
    "max_overlap": "Share of covered texels in overlapping UVs above which: a warning.",
    "fail_overlap": "Share of covered texels in overlapping UVs above which it fails "
                    "(none: never; stacked UVs are legitimate).",
    "max_backfacing": "Share of texels whose shaded normal faces inwards: warning above.",
    "fail_backfacing": "Share of texels whose shaded normal faces inwards: failure above.",
    "max_seam_deg": "Seam score (degrees, 0..180) above which: a warning.",
    "fail_seam_deg": "Seam score (degrees, 0..180) above which the map fails.",
    "max_invalid_frames": "Share of vertices with invalid tangent frames: warning above.",
    "fail_invalid_frames": "Share of vertices with invalid tangent frames: failure above.",
    "max_wrong_handedness": "Share of UV triangles whose w disagrees with their UVs: warning.",
    "fail_wrong_handedness": "Share of UV triangles whose w disagrees: failure above.",
    "max_mirrored": "Share of texels on mirrored charts above which it fails (none: counted).",
    "max_mesh_disagree": "Object space: share of texels facing away from the mesh: warning.",
    "fail_mesh_disagree": "Object space: share of texels facing away from the mesh: failure.",
    "max_compression_deg": "Texture vs --against: mean angle (deg) above which: a warning.",
    "fail_compression_deg": "Texture vs --against: mean angle (deg) above which it fails.",
    "max_compression_p99_deg": "Texture vs --against: p99 angle (deg): warning above.",
    "fail_compression_p99_deg": "Texture vs --against: p99 angle (deg): failure above.",
    "max_mip_deg": "Texture: worst mip's mean angle (deg) to the renormalised average: warning.",
    "fail_mip_deg": "Texture: worst mip's mean angle (deg) to the renormalised average: fails.",
}


def _threshold_options(f: Callable[..., Any]) -> Callable[..., Any]:
    for name in reversed(list(THRESHOLDS)):
        default = getattr(DEFAULTS, name)
        shown = "none" if default is None else f"{default:g}"
        f = click.option(f"--{name.replace('_', '-')}", name, type=float, default=default,
                         help=f"{THRESHOLDS[name]} [default: {shown}]")(f)
    return f


@cli.command(
    "validate",
    short_help="Check a normal map (and its mesh's frames); exit 1 when it fails.",
    epilog="""\b
Examples:
  nmbake validate rock_n.png
  nmbake validate crate_n.png --mesh crate.glb --heatmap crate_fail.png
  nmbake --json validate n.png --convention directx
  nmbake validate fresh_export_n.png --strict
  nmbake validate world_n.png --space object --mesh crate.glb
  nmbake height2normal h.png -o n.png validate
  nmbake validate rock_n.dds --against rock_n.png
""",
)
@click.argument("normalmap", required=False, type=click.Path(path_type=Path, dir_okay=False))
@click.option("--mesh", "mesh_path", type=click.Path(path_type=Path, dir_okay=False),
              default=None, help="The mesh the map belongs to (default: the chain's mesh).")
@click.option("--convention", type=click.Choice(["opengl", "directx"]), default=None,
              help="Green channel the map must be in (default: the chain's, else opengl).")
@click.option("--signed", is_flag=True, help="Float maps: expect raw -1..1, not 0..1.")
@click.option("--space", type=click.Choice(["tangent", "object"]), default=None,
              help="The map's space (default: the chain's map's, else tangent).")
@click.option("--strict", is_flag=True,
              help="Fail on every warning (the strict limits, for fresh exports).")
@click.option("--heatmap", type=click.Path(path_type=Path, dir_okay=False), default=None,
              help="Write the per-texel failures as a picture (PNG, 8 bit).")
@click.option("--against", type=click.Path(path_type=Path, dir_okay=False), default=None,
              help="A .dds/.ktx2 input's source map: report what compression cost.")
@_threshold_options
def validate_command(normalmap: Path | None, mesh_path: Path | None, convention: str | None,
                     signed: bool, space: str | None, strict: bool, heatmap: Path | None,
                     against: Path | None, **thresholds: float | None) -> Step:
    """Check a normal map: decode, unit length, rounding, encoding, channel order, green
    convention, tangent space, blue tint, empty or flat; with a mesh also gutter, facing,
    seams, overlapping UVs, mirrored charts and frames. Object-space maps (--space object)
    get the checks that apply to them, and with a mesh its normals.

    What breaks rendering fails; what renderers absorb (lengths a few percent off, rare
    z <= 0, truncation) and overlapping UVs warn (--strict: fail). NORMALMAP defaults to the
    map the previous command wrote. Exit 0 when nothing fails, 1 when a check fails, 3 when
    an input cannot be read. A .dds/.ktx2 texture is decoded (z rebuilt) and level 0
    checked, with its mips against the renormalised averages of --against (or level 0).
    """
    # Every threshold flag defaults to its ValidateOptions value, so they replace DEFAULTS as
    # they are.
    def step(asset: Asset) -> Asset:
        return run_validate(asset, normalmap, mesh_path, convention=convention, signed=signed,
                            heatmap_path=heatmap, thresholds=thresholds, space=space,
                            strict=strict, against=against)

    return step


def run_validate(
    asset: Asset,
    map_path: Path | None,
    mesh_path: Path | None,
    *,
    convention: str | None,
    signed: bool,
    heatmap_path: Path | None,
    thresholds: dict[str, float | None],
    space: str | None = None,
    strict: bool = False,
    against: Path | None = None,
) -> Asset:
    """Read (or take the chain's map and mesh), run the checks, report."""
    from nmbake.cli.validate_texture import run_texture_validate, texture_input

    texture = texture_input(asset, map_path)
    if texture is not None:  # .dds/.ktx2: decoded, level 0 and the mips checked
        return run_texture_validate(asset, texture, mesh_path, against=against,
                                    convention=convention, space=space, strict=strict,
                                    heatmap_path=heatmap_path, thresholds=thresholds)
    if against is not None:
        from nmbake.errors import OptionError

        raise OptionError("--against applies to .dds/.ktx2 inputs; give the texture")
    from nmbake.cli.output import input_map
    from nmbake.io.images import check_image_output, write_image
    from nmbake.mesh import to_world
    from nmbake.validate import heatmap, validate_map

    t0 = time.perf_counter()
    if heatmap_path is not None:
        check_image_output(heatmap_path, 8)
    m = input_map(asset, map_path, convention=convention, signed=signed, space=space,
                  command="validate")
    pixels, bits, is_float, source = m.pixels, m.bits, m.is_float, m.source
    mesh, mesh_source, read = optional_mesh(asset, mesh_path)
    if mesh is not None:
        mesh = to_world(mesh)  # docs/conventions.md: validate works in world space
    options = dataclasses.replace(DEFAULTS, convention=m.convention, signed=m.signed,
                                  space=m.space or DEFAULTS.space, strict=strict, **thresholds)
    result = validate_map(pixels, bits=bits, is_float=is_float, options=options, mesh=mesh)
    written = None
    if heatmap_path is not None:
        inputs = [p for p in (source, mesh_source) if p is not None]
        write_image(heatmap_path, heatmap(result, pixels), inputs=inputs)
        written = heatmap_path
    body = result.to_dict()
    report = {"step": "validate", "input": source, "mesh": mesh_source, "read": read, **body,
              "heatmap": written, "seconds": round(time.perf_counter() - t0, 4)}
    name = source if source is not None else "normal map"
    kind = f"{bits}-bit {'float' if is_float else 'integer'}"
    verdict = "pass" if result.passed else (f"FAIL ({', '.join(result.failed)}); most likely "
                                            f"{result.diagnosis}")
    if result.passed and result.warned:
        verdict = f"pass, with warnings ({', '.join(result.warned)})"
    say(f"validate: {name} ({pixels.shape[1]} x {pixels.shape[0]}, {kind}, {options.space} "
        f"space, expected {body['convention_expected']}" + (", strict" if strict else "")
        + (f", mesh {mesh_source}" if mesh is not None else "") + f"): {verdict}")
    for line in summary_lines(body):
        say(line)
    if written is not None:
        say(f"  heat map: {written}")
    return asset.with_report(report)
