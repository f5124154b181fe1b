"""``nmbake preview``: a lit picture of a normal map (or of its mesh shaded with it)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import click

from nmbake.cli import cli, say
from nmbake.pipeline import Asset, Step


def parse_floats(text: str | None, count: int, option: str) -> tuple[float, ...] | None:
    """``"x,y,z"`` -> floats, or a usage error naming the option."""
    if text is None:
        return None
    parts = text.split(",")
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        values = ()
    if len(values) != count or not all(abs(v) < float("inf") for v in values):
        example = {3: "-1,1,1", 2: "30,25"}[count]
        raise click.BadParameter(f"{text!r} is not {count} numbers; e.g. {option} {example}",
                                 param_hint=option)
    return values


@cli.command(
    "preview",
    short_help="Render a normal map lit by a light (dot3), or its mesh shaded with it.",
    epilog="""\b
Examples:
  nmbake preview rock_n.png -o rock_lit.png
  nmbake preview rock_n.png -o sheet.png --turntable 8 --albedo rock_albedo.png
  nmbake preview crate_n.png -o crate.png --mesh crate.glb --light 1,1,0.5
  nmbake height2normal h.png -o n.png preview -o lit.png
  nmbake unwrap low.obj tangents bake --high high.ply -o n.png preview -o lit.png --chain-mesh
""",
)
@click.argument("normalmap", required=False, type=click.Path(path_type=Path, dir_okay=False))
@click.option("-o", "--output", type=click.Path(path_type=Path, dir_okay=False), required=True,
              help="Picture to write (.png, .tif, .tga; 8 bit).")
@click.option("--albedo", type=click.Path(path_type=Path, dir_okay=False), default=None,
              help="Diffuse colour image (default: 0.75 grey).")
@click.option("--light", default=None, metavar="X,Y,Z",
              help="Towards the light: tangent space (x right, y up, z out), or view space "
                   "with --mesh. Default -1,1,1 (upper left).")
@click.option("--turntable", type=click.IntRange(1, 64), default=None, metavar="N",
              help="N lights circling at 45 degrees, laid out as a contact sheet.")
@click.option("--mesh", "mesh_path", type=click.Path(path_type=Path, dir_okay=False),
              default=None, help="Render this mesh shaded with the map (orthographic).")
@click.option("--chain-mesh", is_flag=True,
              help="Render the mesh the chain carries (from unwrap, tangents or bake).")
@click.option("--size", type=click.IntRange(16, 8192), default=512, show_default=True,
              help="Picture size in pixels with --mesh.")
@click.option("--view", default="30,25", show_default=True, metavar="AZ,EL",
              help="Camera azimuth and elevation in degrees with --mesh.")
@click.option("--up", type=click.Choice(["y", "z"]), default="y", show_default=True,
              help="The mesh's up axis (glTF and most OBJ: y).")
@click.option("--convention", type=click.Choice(["opengl", "directx"]), default=None,
              help="Green channel of the map (default: the chain's, else opengl).")
@click.option("--signed", is_flag=True, help="Float maps hold raw -1..1, not 0..1.")
@click.option("--space", type=click.Choice(["tangent", "object"]), default=None,
              help="The map's space (default: the chain's map's, else tangent). Object-space "
                   "maps are lit directly: on a mesh in its axes, flat with the light in them.")
def preview_command(normalmap: Path | None, output: Path, albedo: Path | None,
                    light: str | None, turntable: int | None, mesh_path: Path | None,
                    chain_mesh: bool, size: int, view: str, up: str, convention: str | None,
                    signed: bool, space: str | None) -> Step:
    """The classic dot3 shader: decode each texel, dot it with the light, times the albedo.

    NORMALMAP defaults to the map the previous command wrote. With --mesh (or --chain-mesh),
    the mesh is drawn with the map applied through its tangent frames, so a map that disagrees
    with them shows seams.
    """
    if chain_mesh and mesh_path is not None:
        raise click.BadParameter("give --mesh FILE or --chain-mesh, not both",
                                 param_hint="--chain-mesh")
    lt = parse_floats(light, 3, "--light")
    if lt is not None and not any(lt):
        raise click.BadParameter("the light has no direction; e.g. --light -1,1,1",
                                 param_hint="--light")
    az_el = parse_floats(view, 2, "--view")
    assert az_el is not None

    def step(asset: Asset) -> Asset:
        return run_preview(asset, normalmap, output, albedo_path=albedo, light=lt,
                           turntable=turntable, mesh_path=mesh_path, chain_mesh=chain_mesh,
                           size=size, view=az_el, up=up, convention=convention, signed=signed,
                           space=space)

    return step


def run_preview(asset: Asset, map_path: Path | None, output: Path, *, albedo_path: Path | None,
                light: tuple[float, ...] | None, turntable: int | None,
                mesh_path: Path | None, size: int, view: tuple[float, ...], up: str,
                convention: str | None, signed: bool, chain_mesh: bool = False,
                space: str | None = None) -> Asset:
    """Read, light, write."""
    from nmbake import preview as pv
    from nmbake.cli.output import input_map
    from nmbake.io.images import check_image_output, read_image, write_image
    from nmbake.mesh import to_world

    t0 = time.perf_counter()
    check_image_output(output, 8)
    m = input_map(asset, map_path, convention=convention, signed=signed, space=space,
                  command="preview")
    n, conv, space = _unit_normals(m)
    albedo = None
    if albedo_path is not None:
        apx, _ = read_image(albedo_path)
        albedo = pv.albedo_to_unit(apx)
        if mesh_path is None and not chain_mesh and albedo.shape[:2] != n.shape[:2]:
            albedo = pv.resample_nearest(albedo, n.shape[0], n.shape[1])
    lights = ([light or pv.DEFAULT_LIGHT] if turntable is None
              else pv.turntable_lights(turntable))
    mesh, mesh_name, read = _mesh(asset, mesh_path, chain_mesh)
    inputs = [p for p in (m.source, albedo_path, mesh_path,
                          asset.mesh_path if chain_mesh else None) if p is not None]
    if mesh is not None:
        mesh = to_world(mesh)  # docs/design.md: preview works in world space
        frames = pv.render_mesh_lights(mesh, n, lights, size=size, albedo=albedo,
                                       azimuth_deg=view[0], elevation_deg=view[1], up=up,
                                       space=space)
    else:
        frames = [pv.dot3(n, light=lt, albedo=albedo) for lt in lights]
    picture = frames[0] if len(frames) == 1 else pv.contact_sheet(frames)
    write_image(output, pv.to_8bit(picture), inputs=inputs)
    report = {"step": "preview", "input": m.source, "output": output, "mesh": mesh_name,
              "read": read, "albedo": albedo_path, "convention": conv, "space": space,
              "light_space": ("view" if mesh is not None else
                              "object" if space == "object" else "tangent"),
              "lights": [[round(float(c), 4) for c in lt] for lt in lights],
              "size": [int(picture.shape[1]), int(picture.shape[0])],
              "seconds": round(time.perf_counter() - t0, 4)}
    say(_summary(report, with_mesh=mesh is not None))
    return asset.with_report(report)


def _unit_normals(m: Any) -> tuple[Any, str, str]:
    """The decoded vectors of an :class:`~nmbake.cli.output.InputMap`, its convention and
    space (the defaults filled in); a map preview cannot light is refused."""
    from nmbake.encoding import DEFAULT_CONVENTION, decode_normals, first_nonfinite
    from nmbake.errors import InputError

    pixels = m.pixels
    name = m.source if m.source is not None else "the chain's normal map"
    if pixels.shape[2] < 3:
        raise InputError(f"{name}: {pixels.shape[2]} channel(s); a normal map needs RGB")
    count, first = first_nonfinite(pixels[..., :3])
    if first is not None:
        raise InputError(f"{name}: {count} texel(s) NaN or infinite, the first at row "
                         f"{first[0]}, column {first[1]}; replace them in the source (e.g. "
                         "with the flat normal)")
    conv = m.convention or DEFAULT_CONVENTION
    n = decode_normals(pixels[..., :3], bits=32 if m.is_float else m.bits, convention=conv,
                       signed=m.signed)
    return n, conv, m.space or "tangent"


def _mesh(asset: Asset, mesh_path: Path | None, chain_mesh: bool
          ) -> tuple[Any, Any, dict[str, Any] | None]:
    """The mesh to render the map on (None: the flat map), its name and its read report."""
    from nmbake.cli import no_input, optional_mesh
    from nmbake.errors import InputError

    mesh, name, read = optional_mesh(asset, mesh_path, from_chain=chain_mesh)
    if chain_mesh and mesh is None:
        raise no_input("preview", "mesh")
    if mesh is not None and name is None:
        name = "the chain's mesh"
    if mesh is not None and mesh.uvs is None:
        raise InputError(f"{name}: the mesh has no UVs, so the map cannot be put on "
                         f"it; run `nmbake unwrap {name} tangents ...` first")
    return mesh, name, read


def _summary(report: dict[str, Any], *, with_mesh: bool) -> str:
    w, h = report["size"]
    count = len(report["lights"])
    source = report["input"] if report["input"] is not None else "normal map"
    return (f"preview: {source} -> {report['output']} ({w} x {h}, {count} light"
            f"{'s' if count > 1 else ''}" + (f", mesh {report['mesh']}" if with_mesh else "")
            + (", object space" + ("" if with_mesh else ", light in object axes")
               if report["space"] == "object" else "")
            + f", {report['seconds']:.2f} s)")
