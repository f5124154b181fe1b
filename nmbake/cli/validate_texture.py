"""``nmbake validate`` for GPU textures (.dds, .ktx2): read, decode, check level 0 and mips.

:mod:`nmbake.cli.validate` routes a texture input here (a file given, or the texture the
chain's last command wrote); ``--against SOURCE`` names the map it was made from.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Any

from nmbake.cli import optional_mesh, say
from nmbake.pipeline import Asset


def texture_input(asset: Asset, map_path: Path | None) -> Path | None:
    """The .dds/.ktx2 file validate should read: ``map_path`` when it names one, else the
    texture the chain wrote last (None: validate reads an image or the chain's pixels)."""
    from nmbake.io.textures import is_texture_path

    if map_path is not None:
        return map_path if is_texture_path(map_path) else None
    nm = asset.normal_map
    if nm is not None and nm.path is not None and is_texture_path(nm.path):
        return Path(nm.path) if Path(nm.path).is_file() else None
    return None


def read_against(path: Path, *, convention: str, size: tuple[int, int]) -> Any:
    """The source map's vectors (opengl axes, read in ``convention``), checked to be
    ``size`` (width, height), the texture's level 0."""
    from nmbake.cli.encode import read_normals
    from nmbake.errors import InputError

    n = read_normals(path, convention=convention,
                     not_rgb="--against needs a normal map (RGB), not {channels} channel(s); "
                             "give the map the texture was made from")
    if (n.shape[1], n.shape[0]) != size:
        raise InputError(f"{path}: is {n.shape[1]} x {n.shape[0]}, the texture {size[0]} x "
                         f"{size[1]}; --against takes the map the texture was made from")
    return n


def run_texture_validate(asset: Asset, path: Path, mesh_path: Path | None, *,
                         against: Path | None, convention: str | None, space: str | None,
                         strict: bool, heatmap_path: Path | None,
                         thresholds: dict[str, float | None]) -> Asset:
    """Read the texture (and source, mesh), run :func:`nmbake.validate_texture.
    validate_texture`, report."""
    from nmbake.encoding import encode_normals
    from nmbake.errors import InputError
    from nmbake.io.images import check_image_output, write_image
    from nmbake.io.textures import read_texture_file
    from nmbake.mesh import to_world
    from nmbake.texture import decode_texture
    from nmbake.validate import ValidateOptions, heatmap
    from nmbake.validate_texture import validate_texture

    t0 = time.perf_counter()
    if heatmap_path is not None:
        check_image_output(heatmap_path, 8)
    nm = asset.normal_map
    if convention is None and nm is not None and nm.path is not None and Path(nm.path) == path:
        convention = nm.convention
    conv = convention or "opengl"
    texture, read_s = read_texture_file(path)
    try:
        levels = decode_texture(texture, convention=conv)
    except InputError as exc:
        raise InputError(f"{path}: {exc}; give a normal map texture (bc5, bc3n, bc7, rgba8, "
                         "rg8)") from None
    source = None
    if against is not None:
        source = read_against(against, convention=conv, size=(texture.width, texture.height))
    mesh, mesh_source, read = optional_mesh(asset, mesh_path)
    options = dataclasses.replace(ValidateOptions(), convention=conv, space=space or "tangent",
                                  strict=strict, **thresholds)
    result = validate_texture(texture, levels, options=options, source=source,
                              mesh=None if mesh is None else to_world(mesh))
    written = None
    if heatmap_path is not None:
        shown = encode_normals(levels[0], bits=8, convention=conv)
        write_image(heatmap_path, heatmap(result, shown),
                    inputs=[p for p in (path, mesh_source, against) if p is not None])
        written = heatmap_path
    body = result.to_dict()
    report = {"step": "validate", "input": path, "against": against, "mesh": mesh_source,
              "read": read, "texture_read": {"seconds": round(read_s, 4),
                                             "bytes": path.stat().st_size},
              **body, "heatmap": written, "seconds": round(time.perf_counter() - t0, 4)}
    _say(report, result, path, texture, options, against, mesh_source, written)
    return asset.with_report(report)


def _say(report: dict[str, Any], result: Any, path: Path, texture: Any, options: Any,
         against: Path | None, mesh_source: Path | None, written: Path | None) -> None:
    from nmbake.validate_report import summary_lines

    verdict = "pass" if result.passed else (f"FAIL ({', '.join(result.failed)}); most likely "
                                            f"{result.diagnosis}")
    if result.passed and result.warned:
        verdict = f"pass, with warnings ({', '.join(result.warned)})"
    count = len(texture.levels)
    say(f"validate: {path} ({texture.fmt} {path.suffix.lower()[1:].upper()}, {texture.width} x "
        f"{texture.height}, {count} level{'s' if count > 1 else ''}, {options.space} space, "
        f"expected {report['convention_expected']}" + (", strict" if options.strict else "")
        + (f", against {against}" if against is not None else "")
        + (f", mesh {mesh_source}" if mesh_source is not None else "") + f"): {verdict}")
    for line in summary_lines(report):
        say(line)
    if written is not None:
        say(f"  heat map: {written}")
