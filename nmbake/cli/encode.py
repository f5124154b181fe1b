"""``nmbake encode``: a normal map in, the texture an engine loads out (BC5 DDS/KTX2 + mips)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import click

from nmbake.blocks import FORMATS as TEXEL_FORMATS  # light: format tables, no encoder
from nmbake.blocks import NORMAL_FORMATS as FORMATS
from nmbake.cli import cli, say
from nmbake.pipeline import Asset, Step

CONVENTIONS = ("opengl", "directx")


@cli.command(
    "encode",
    short_help="Store a normal map as engines load it (BC5 DDS/KTX2, renormalised mips).",
    epilog="""\b
Examples:
  nmbake encode rock_n.png -o rock_n.dds
  nmbake encode rock_n.png -o rock_n.ktx2 --zstd 10
  nmbake encode rock_n.png -o rock_n.dds --target unreal
  nmbake encode n.png -o n.dds --roughness r.png --roughness-out r_aa.dds
  nmbake height2normal h.png -o n.png encode -o n.dds
""",
)
@click.argument("map_path", metavar="[MAP]", required=False,
                type=click.Path(path_type=Path, dir_okay=False))
@click.option("-o", "--output", type=click.Path(path_type=Path, dir_okay=False), required=True,
              help="Texture to write: .dds or .ktx2 (.png: an 8-bit image, e.g. for glTF).")
@click.option("--format", "fmt", type=click.Choice(FORMATS), default=None,
              help="bc5 (default: x, y; z rebuilt), bc7, bc3n (DXT5nm), rgba8, rg8.")
@click.option("--mips", type=click.Choice(["full", "none"]), default="full", show_default=True,
              help="Mip chain: each level the renormalised mean of the unit vectors above.")
@click.option("--target", default=None, metavar="ENGINE",
              help="gltf, unreal, unity or godot: that engine's green, container and format.")
@click.option("--convention", type=click.Choice(CONVENTIONS), default=None,
              help="Green to store (default: the target's, else the input's).")
@click.option("--input-convention", type=click.Choice(CONVENTIONS), default=None,
              help="Green of the input map (default: what the chain says, else opengl).")
@click.option("--roughness", "roughness_path", type=click.Path(path_type=Path, dir_okay=False),
              default=None, help="Roughness map (same size) to give matching mips.")
@click.option("--roughness-out", type=click.Path(path_type=Path, dir_okay=False), default=None,
              help="Where the roughness mips go (.dds/.ktx2), raised by the variance the "
                   "normal mips lost (Toksvig).")
@click.option("--zstd", type=click.IntRange(1, 22), default=None, metavar="LEVEL",
              help="KTX2 only: Zstandard supercompression at this level (1-22).")
@click.option("--no-measure", is_flag=True,
              help="Skip decoding the result to report its error (faster).")
def encode_command(map_path: Path | None, output: Path, **kw: Any) -> Step:
    """Encode a normal map as a block-compressed texture with a full mip chain.

    Reports the angular error the encoding cost (level 0 against the source) and how far each
    mip level is from the renormalised average of the source.
    """

    def step(asset: Asset) -> Asset:
        return run_encode(asset, map_path, output, **kw)

    return step


def _settle(output: Path, kw: dict[str, Any]) -> tuple[str, str | None, Any]:
    """Output kind ("texture" or "image"), format, and the target rule, checked before work."""
    from nmbake.errors import OptionError
    from nmbake.texture import target_rule

    ext = output.suffix.lower()
    target = target_rule(kw["target"]) if kw["target"] is not None else None
    if target is not None and ext not in target.loads:
        raise OptionError(f"{output}: {target.name} does not load {ext or 'that'} files; use "
                          f"-o NAME{target.container} (it loads {', '.join(target.loads)})")
    if ext in (".dds", ".ktx2"):
        fmt = kw["fmt"] or (target.fmt if target is not None and target.fmt else "bc5")
        return "texture", fmt, target
    if ext == ".png":
        if kw["fmt"] or kw["zstd"] or kw["roughness_out"]:
            raise OptionError("--format, --zstd and --roughness-out apply to .dds/.ktx2 outputs")
        return "image", None, target
    raise OptionError(f"{output}: encode writes .dds, .ktx2 or .png, not "
                      f"{ext or '(no extension)'}; change -o")


def read_normals(path: Path, *, convention: str, not_rgb: str) -> Any:
    """Vectors (opengl axes, not renormalised) of a normal map file, read in ``convention``:
    level 0 of a .dds/.ktx2 as a shader decodes it, else the image at its depth (a float image
    signed when it holds negatives). ``not_rgb`` (``{channels}`` filled in) is the error for
    an image of fewer than three channels."""
    import numpy as np

    from nmbake.encoding import decode_normals
    from nmbake.errors import InputError
    from nmbake.io.images import read_image
    from nmbake.io.textures import is_texture_path, read_texture

    if is_texture_path(path):
        return read_texture(path, convention=convention)[0]
    pixels, info = read_image(path)
    if pixels.shape[2] < 3:
        raise InputError(f"{path}: " + not_rgb.format(channels=pixels.shape[2]))
    signed = bool(info.is_float and np.nanmin(pixels[..., :3]) < 0)
    return decode_normals(pixels, bits=32 if info.is_float else info.bits, convention=convention,
                          signed=signed)


NOT_RGB = ("not a normal map ({channels} channel(s), a normal map has x, y, z in red, green, "
           "blue); give an RGB normal map")


def _source_normals(asset: Asset, map_path: Path | None, convention: str | None
                    ) -> tuple[Any, int, str, Path | None, float]:
    """The input as read: an integer image's codes and their depth, or vectors (opengl axes,
    not renormalised; depth 32) of a texture, a float image or a float chain map; then its
    convention, its path and the seconds reading took. Codes are decoded by
    :func:`nmbake.texture.checked_unit`, strip by strip, with the check."""
    import numpy as np

    from nmbake.encoding import decode_normals
    from nmbake.errors import InputError
    from nmbake.io.images import read_image
    from nmbake.io.textures import is_texture_path

    t0 = time.perf_counter()
    if map_path is not None:
        conv = convention or "opengl"
        if is_texture_path(map_path):
            n = read_normals(map_path, convention=conv, not_rgb=NOT_RGB)
            return n, 32, conv, map_path, time.perf_counter() - t0
        pixels, info = read_image(map_path)
        path, bits, signed = map_path, 32 if info.is_float else info.bits, None
    else:
        nm = asset.normal_map
        if nm is None:
            from nmbake.cli import no_input

            raise no_input("encode", "map")
        pixels, path, bits, signed = nm.pixels, nm.path, nm.bits, nm.signed
        conv = convention or nm.convention
    if pixels.shape[2] < 3:
        raise InputError(f"{path}: " + NOT_RGB.format(channels=pixels.shape[2]))
    if np.issubdtype(pixels.dtype, np.integer) and bits in (8, 16) and not signed:
        return pixels, bits, conv, path, time.perf_counter() - t0
    if signed is None:  # a float file: signed when it holds negatives
        signed = bool(np.nanmin(pixels[..., :3]) < 0)
    n = decode_normals(pixels, bits=bits, convention=conv, signed=signed)
    return n, 32, conv, path, time.perf_counter() - t0


def run_encode(asset: Asset, map_path: Path | None, output: Path, **kw: Any) -> Asset:
    """Read the map (or take the chain's), check it, encode it, write the output(s).

    The map goes out through :func:`nmbake.cli.output.write_map`, as every command's does."""
    from nmbake.cli.output import map_target, write_map
    from nmbake.encoding import quantisation_bound
    from nmbake.errors import InputError, OptionError
    from nmbake.io.files import check_output_path
    from nmbake.io.textures import is_texture_path
    from nmbake.mips import level_sizes
    from nmbake.texture import checked_unit

    t0 = time.perf_counter()
    kind, fmt, target = _settle(output, kw)
    if (kw["roughness_path"] is None) != (kw["roughness_out"] is None):
        raise OptionError("--roughness and --roughness-out go together; give both or neither")
    if kw["zstd"] is not None and output.suffix.lower() != ".ktx2":
        raise OptionError(f"{output}: --zstd applies to .ktx2 outputs only")
    if kw["roughness_out"] is not None:
        if kw["mips"] == "none":
            raise OptionError("--roughness-out needs mips; drop --mips none")
        if not is_texture_path(kw["roughness_out"]):
            raise OptionError(f"{kw['roughness_out']}: --roughness-out writes .dds or .ktx2")
    engine = None
    if kind == "texture":
        engine = {"fmt": fmt, "mips": kw["mips"], "zstd": kw["zstd"],
                  "measure": not kw["no_measure"]}
    dest = map_target(output, bits=8, source_bits=8, engine=engine)
    n, bits, in_conv, src, read_s = _source_normals(asset, map_path, kw["input_convention"])
    inputs = [src, kw["roughness_path"]]
    check_output_path(output, inputs=inputs)
    if kw["roughness_out"] is not None:
        check_output_path(kw["roughness_out"], inputs=[*inputs, output])
    conv = kw["convention"] or (target.convention if target is not None else in_conv)
    try:  # codes decoded here, or vectors that are this step's own: renormalised once, in place
        unit = checked_unit(n, fmt=fmt or "rgba8", bound=quantisation_bound(8), bits=bits,
                            convention=in_conv)
    except InputError as exc:
        raise InputError(f"{src or 'the chain normal map'}: {exc}") from None
    if kind == "image":
        nm, _ = write_map(dest, normals=unit, convention=conv, inputs=inputs,
                          attributes={"nmbake:convention": conv})
        return _image_report(asset, nm, unit, output, conv, src, target, t0)
    rough = None
    if kw["roughness_path"] is not None:
        levels = len(level_sizes(*n.shape[:2]))  # --roughness-out refused --mips none above
        rough = _roughness(kw["roughness_path"], unit, levels, dest.texture.fmt)
    nm, written = write_map(dest, normals=unit, convention=conv, inputs=inputs, unit=True)
    report = {"step": "encode", "input": src, "output": output,
              "target": target.name if target is not None else None, **written["texture"],
              "seconds_read": round(read_s, 4)}
    if rough is not None:
        from nmbake.io.textures import write_texture_file

        rough_out = kw["roughness_out"]
        try:
            write_texture_file(rough_out, rough[0], inputs=[*inputs, output], zstd_level=dest.zstd
                               if rough_out.suffix.lower() == ".ktx2" else None)
        except BaseException:  # one command, one result: no normal map without its roughness
            output.unlink(missing_ok=True)
            raise
        report["roughness"] = {"output": rough_out, **rough[1]}
    report["seconds"] = round(time.perf_counter() - t0, 4)
    say(_summary(report))
    return asset.with_report(report, normal_map=nm)


def _roughness(path: Path, n: Any, levels: int, fmt: str) -> tuple[Any, dict[str, Any]]:
    from nmbake.encoding import to_depth
    from nmbake.errors import InputError
    from nmbake.io.images import read_image
    from nmbake.texture import encode_roughness

    pixels, _ = read_image(path)
    unit = to_depth(pixels[..., 0], 32)
    try:
        return encode_roughness(unit, n, levels=levels,
                                compressed=TEXEL_FORMATS[fmt].compressed)
    except InputError as exc:
        raise InputError(f"{path}: {exc}") from None


def _summary(r: dict[str, Any]) -> str:
    w, h = r["size"]
    parts = [f"{r['format']}", f"{r['levels']} level{'s' if r['levels'] > 1 else ''}",
             f"{w} x {h}", r["convention"]]
    if r.get("padded"):
        pw, ph = r["padded_to"]
        parts.append(f"blocks padded to {pw} x {ph} by repeating the last row/column")
    if "error_deg" in r:
        e = r["error_deg"]
        parts.append(f"error mean {e['mean']:.3f} / p99 {e['p99']:.3f} deg")
        if len(r["mip_mean_deg"]) > 1:
            parts.append(f"mips within {max(r['mip_mean_deg'][1:]):.3f} deg (mean) of the "
                         "renormalised average")
    if "roughness" in r:
        parts.append(f"roughness -> {r['roughness']['output']}")
    src = r["input"] if r["input"] is not None else "(chain)"
    return f"encode: {src} -> {r['output']} ({', '.join(parts)}, {r['seconds']:.2f} s)"


def _image_report(asset: Asset, nm: Any, n: Any, output: Path, conv: str, src: Path | None,
                  target: Any, t0: float) -> Asset:
    """The report of a PNG (8 bit, RGB) for engines that take images and compress at import
    (glTF core)."""
    report = {"step": "encode", "input": src, "output": output,
              "target": target.name if target is not None else None,
              "format": "png", "convention": conv, "size": [n.shape[1], n.shape[0]],
              "seconds": round(time.perf_counter() - t0, 4)}
    engine = f", for {target.name}" if target is not None else ""
    say(f"encode: {src or '(chain)'} -> {output} (PNG, 8 bit, {conv}{engine}; "
        f"{report['seconds']:.2f} s)")
    return asset.with_report(report, normal_map=nm)
