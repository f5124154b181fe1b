"""``nmbake tangents``: MikkTSpace tangent frames for a mesh with UVs."""

from __future__ import annotations

import time
from pathlib import Path

import click

from nmbake.cli import cli, input_mesh, say
from nmbake.pipeline import Asset, Step

# The core's own names: nmbake.tangents imports numpy alone until a function runs its kernels.
from nmbake.tangents import DEFAULT_METHOD, METHODS  # noqa: E402  isort: skip


@cli.command(
    "tangents",
    short_help="Compute MikkTSpace tangent frames for a mesh with UVs.",
    epilog="""\b
Examples:
  nmbake tangents crate.obj -o crate.glb
  nmbake unwrap crate.obj tangents -o crate.glb
  nmbake --json tangents scene.gltf -o frames.npz --method lengyel
  cat crate.obj | nmbake tangents - -o - > crate.glb
""",
)
@click.argument("mesh", required=False, type=click.Path(path_type=Path, dir_okay=False))
@click.option("-o", "--output", type=click.Path(path_type=Path, dir_okay=False), default=None,
              help="Mesh to write: .glb or .gltf (TANGENT, NORMAL, TEXCOORD_0) or .npz "
                   "(per-vertex arrays); - for standard output (GLB; gltf:- or npz:- name "
                   "another). OBJ and PLY cannot hold tangents.")
@click.option("--method", type=click.Choice(METHODS), default=DEFAULT_METHOD, show_default=True,
              help="mikktspace (what renderers use), lengyel (per-vertex sum), face (flat).")
def tangents_command(mesh: Path | None, output: Path | None, method: str) -> Step:
    """Compute MikkTSpace tangent frames (per corner, vertices split at mirror seams).

    MESH (.obj, .ply, .gltf, .glb; - reads standard input, its format told from its bytes)
    needs UVs; without MESH the mesh of the previous command is used.
    """
    def step(asset: Asset) -> Asset:
        return run_tangents(asset, mesh, output, method=method)

    return step


def run_tangents(asset: Asset, mesh_path: Path | None, output: Path | None, *,
                 method: str) -> Asset:
    """Read (or take the chain's mesh), compute frames, write, report."""
    from nmbake.errors import InputError
    from nmbake.io.meshes import TANGENT_FORMATS, mesh_format, read_report, write_mesh
    from nmbake.jit import preload

    t0 = time.perf_counter()
    preload()  # numba's start-up runs while the mesh is read
    ext = None if output is None else mesh_format(output)
    if output is not None and ext not in TANGENT_FORMATS:
        from nmbake.errors import OutputError

        kind = (ext or "")[1:].upper() or "a file without an extension"
        raise OutputError(f"{output}: {kind} cannot hold tangents; write .glb, .gltf or .npz")
    mesh, source = input_mesh(asset, mesh_path, "tangents")
    name = source if source is not None else "mesh"
    if mesh.uvs is None:
        raise InputError(f"{name}: the mesh has no UVs, so it has no tangent frames; run "
                         f"`nmbake unwrap {name} tangents ...` to make a UV atlas first")
    t_read = time.perf_counter() - t0
    from nmbake.tangents import mesh_with_tangents

    out_mesh, report = mesh_with_tangents(mesh, method=method)
    t_write = 0.0
    if output is not None:
        t1 = time.perf_counter()
        write_mesh(output, out_mesh, inputs=[source])
        t_write = time.perf_counter() - t1
    report = {
        "step": "tangents", "input": source, "output": output, **report,
        "normals_generated": mesh.normals_generated,
        "normals_repaired": mesh.normals_repaired,
        **({"read": read_report(mesh)} if mesh_path is not None else {}),
        "read_seconds": round(t_read, 4), "write_seconds": round(t_write, 4),
        "total_seconds": round(time.perf_counter() - t0, 4),
    }
    notes = []
    if mesh.normals_generated:
        notes.append("normals were missing: smooth normals computed")
    if mesh.normals_repaired:
        notes.append(f"{mesh.normals_repaired} zero normals replaced")
    say(f"tangents: {name} -> {output if output is not None else '(not written)'} "
        f"[{method}]: {report['vertices_in']} vertices in, {report['vertices_out']} out "
        f"({report['seams_split']} split at seams), {report['triangles']} triangles, "
        f"{report['uv_charts']} UV charts, {report['mirrored_triangles']} mirrored, "
        f"{report['degenerate_triangles']} degenerate, {report['fallback_frames']} fallback "
        f"frames, {report['seconds']:.2f} s" + ("; " + "; ".join(notes) if notes else ""))
    return asset.with_report(report, mesh=out_mesh,
                             mesh_path=output if output is not None else source)
