"""BC5/BC7/BC3n/RGBA8/RG8 textures in DDS and KTX2: layout, independent readers, errors, CLI."""

from __future__ import annotations

import json
import os
import shutil
import struct
import subprocess
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from nmfixtures import height_map

from nmbake.blocks import FORMATS, decode_texels, pack_normals, unpack_normals
from nmbake.cli import cli
from nmbake.encoding import decode_normals, encode_normals
from nmbake.errors import InputError, OptionError
from nmbake.io.dds import Texture, dds_bytes, parse_dds, read_dds
from nmbake.io.images import write_image
from nmbake.io.ktx2 import IDENTIFIER, ktx2_bytes, parse_ktx2
from nmbake.io.textures import read_texture, write_texture
from nmbake.mips import angles_deg, level_sizes, normalise
from nmbake.texture import TextureOptions, encode_texture, target_rule

NORMAL_FORMATS = ("bc5", "bc7", "bc3n", "rgba8", "rg8")


def unit_map(size: int = 64, *, width: int | None = None, slope: float = 0.25) -> np.ndarray:
    """A smooth map: one period of tilt across the image (up to 16 degrees at slope 0.25)."""
    w = width or size
    rows, cols = np.mgrid[0:size, 0:w].astype(np.float32)
    gx = slope * np.cos(2 * np.pi * cols / w) * np.sin(np.pi * rows / size)
    gy = 0.6 * slope * np.sin(2 * np.pi * rows / size + 1.0)
    return normalise(np.stack([-gx, gy, np.ones_like(gx)], axis=-1))


def invoke(*args):
    return CliRunner().invoke(cli, [str(a) for a in args], catch_exceptions=False)


@pytest.mark.parametrize("fmt", NORMAL_FORMATS)
def test_each_format_round_trips_a_smooth_map(fmt):
    n = unit_map(32)
    enc = encode_texture(n, options=TextureOptions(fmt=fmt))
    a = angles_deg(read_back(enc.texture)[0], n, unit=True)
    if FORMATS[fmt].compressed:
        assert a.mean() < 0.6 and a.max() < 3
    else:
        # 8-bit rounding: each component within half a code, 1/255 in -1..1 units, so the
        # vector within about sqrt(3)/255 rad = 0.39 degrees (a little more with z rebuilt).
        assert a.max() < 0.42
    assert enc.report["error_deg"]["mean"] == pytest.approx(float(a.mean()), abs=1e-3)


def read_back(texture: Texture) -> list[np.ndarray]:
    from nmbake.texture import decode_texture

    return decode_texture(texture)


def test_uncompressed_layouts_hold_the_designed_codes():
    n = unit_map(8)
    rgba = pack_normals(n, fmt="rgba8")
    np.testing.assert_array_equal(rgba[..., :3], encode_normals(n, bits=8))
    assert (rgba[..., 3] == 255).all()
    bc3n = pack_normals(n, fmt="bc3n")
    np.testing.assert_array_equal(bc3n[..., 3], rgba[..., 0])  # x in alpha
    np.testing.assert_array_equal(bc3n[..., 1], rgba[..., 1])  # y in green
    assert (bc3n[..., 0] == 255).all() and (bc3n[..., 2] == 255).all()
    dx = pack_normals(n, fmt="rg8", convention="directx")
    np.testing.assert_array_equal(dx, encode_normals(n, bits=8, convention="directx")[..., :2])


def test_z_is_rebuilt_as_the_shader_does():
    n = unit_map(16)
    back = unpack_normals(pack_normals(n, fmt="rg8"), fmt="rg8")
    xy = back[..., :2]
    np.testing.assert_allclose(back[..., 2], np.sqrt(np.maximum(0, 1 - (xy**2).sum(-1))),
                               atol=1e-6)


def dds_header(data: bytes) -> dict[str, int]:
    """The DDS fields, parsed here from the published layout (not by nmbake's reader)."""
    fields = struct.unpack_from("<4s7I", data, 0)
    pf = struct.unpack_from("<II4s", data, 76)
    caps = struct.unpack_from("<I", data, 108)[0]
    dx10 = struct.unpack_from("<5I", data, 128)
    return {"magic": fields[0], "size": fields[1], "flags": fields[2], "height": fields[3],
            "width": fields[4], "pitch": fields[5], "mips": fields[7], "pf_flags": pf[1],
            "fourcc": pf[2], "caps": caps, "dxgi": dx10[0], "dim": dx10[1], "array": dx10[3]}


@pytest.mark.parametrize("fmt, dxgi", [("bc5", 83), ("bc7", 98), ("bc3n", 77), ("rgba8", 28),
                                       ("rg8", 49)])
def test_dds_header_follows_the_dx10_layout(fmt, dxgi):
    n = unit_map(24, width=40)
    texture = encode_texture(n, options=TextureOptions(fmt=fmt, measure=False)).texture
    data = dds_bytes(texture)
    hd = dds_header(data)
    assert hd["magic"] == b"DDS " and hd["size"] == 124 and hd["fourcc"] == b"DX10"
    assert (hd["width"], hd["height"], hd["dxgi"], hd["dim"], hd["array"]) == (40, 24, dxgi, 3, 1)
    assert hd["mips"] == len(level_sizes(24, 40)) == 6
    assert hd["flags"] & 0x20000 and hd["caps"] & 0x400008 == 0x400008  # mip count, mipmap
    info = FORMATS[fmt]
    if info.compressed:
        assert hd["flags"] & 0x80000 and hd["pitch"] == 10 * 6 * 16  # linear size of level 0
    else:
        assert hd["flags"] & 0x8 and hd["pitch"] == 40 * info.texel  # row pitch
    sizes = [info.level_bytes(w, h) for h, w in level_sizes(24, 40)]
    assert len(data) == 148 + sum(sizes)
    assert data[148:148 + sizes[0]] == texture.levels[0]  # largest level first
    assert parse_dds(data) == texture


def test_sizes_not_a_multiple_of_four_are_padded_and_cropped(tmp_path):
    n = unit_map(6, width=10)
    report = write_texture(tmp_path / "n.dds", n, options=TextureOptions())
    assert report["padded"] and report["padded_to"] == [12, 8]
    levels = read_texture(tmp_path / "n.dds")
    assert [lv.shape[:2] for lv in levels] == level_sizes(6, 10)
    assert angles_deg(levels[0], n, unit=True).max() < 3


def test_openimageio_reads_the_bc5_dds_as_nmbake_decodes_it(tmp_path):
    oiio = pytest.importorskip("OpenImageIO")
    n = unit_map(64, width=32)
    write_texture(tmp_path / "n.dds", n, options=TextureOptions())
    texture = read_dds(tmp_path / "n.dds")
    inp = oiio.ImageInput.open(str(tmp_path / "n.dds"))
    assert inp is not None, oiio.geterror()
    try:
        assert inp.spec().width == 32 and inp.spec().height == 64
        for level in (0, 1):
            theirs = np.asarray(inp.read_image(0, level, 0, 2, oiio.UINT8)).astype(int)
            h, w = level_sizes(64, 32)[level]
            ours = decode_texels(texture.levels[level], fmt="bc5", width=w, height=h)
            # BC4 decoders may round the interpolated values differently by one code.
            assert theirs.shape == (h, w, 2)
            assert np.abs(theirs - ours[..., :2]).max() <= 1
    finally:
        inp.close()


def test_ktx2_layout_smallest_level_last_in_the_index_order_first_in_the_file():
    n = unit_map(32, width=16)
    texture = encode_texture(n, options=TextureOptions(measure=False)).texture
    data = ktx2_bytes(texture)
    assert data[:12] == IDENTIFIER
    vk, type_size, w, h, depth, layers, faces, count, scheme = struct.unpack_from("<9I", data, 12)
    assert (vk, type_size, w, h, depth, layers, faces, scheme) == (141, 1, 16, 32, 0, 0, 1, 0)
    assert count == len(texture.levels) == 6
    index = [struct.unpack_from("<3Q", data, 80 + 24 * i) for i in range(count)]
    offsets = [off for off, _, _ in index]
    assert offsets == sorted(offsets, reverse=True)  # level 0 is last in the file
    for (off, length, full), level in zip(index, texture.levels, strict=True):
        assert off % 16 == 0 and length == full == len(level)
        assert data[off:off + length] == level
    assert parse_ktx2(data) == texture


def test_ktx2_zstd_supercompression_round_trips():
    pytest.importorskip("zstandard")
    texture = encode_texture(unit_map(32), options=TextureOptions(measure=False)).texture
    data = ktx2_bytes(texture, zstd_level=5)
    assert struct.unpack_from("<I", data, 44)[0] == 2
    assert len(data) < len(ktx2_bytes(texture))
    assert parse_ktx2(data) == texture


KTX_CHECK = """\
import { read } from 'ktx-parse';
import { readFileSync } from 'fs';
const c = read(new Uint8Array(readFileSync(process.argv[2])));
const d = c.dataFormatDescriptor[0];
console.log(JSON.stringify({vkFormat: c.vkFormat, width: c.pixelWidth, height: c.pixelHeight,
  scheme: c.supercompressionScheme, levels: c.levels.map(l => l.levelData.byteLength),
  model: d.colorModel, block: d.texelBlockDimension, bytes: d.bytesPlane[0],
  channels: d.samples.map(s => s.channelType), writer: c.keyValue['KTXwriter']}));
"""


@pytest.fixture(scope="session")
def ktx_parse() -> Path:
    """A folder where node can import glTF-Transform's ktx-parse (installed once, cached)."""
    node, npm = shutil.which("node"), shutil.which("npm")
    if node is None:
        pytest.skip("node is not installed (the independent KTX2 reader runs under node)")
    folder = Path(os.environ.get("NMBAKE_KTX_PARSE_DIR",
                                 Path.home() / ".cache" / "nmbake-tests" / "ktx-parse"))
    if not (folder / "node_modules" / "ktx-parse").is_dir():
        if npm is None:
            pytest.skip("ktx-parse is absent and npm is not installed")
        folder.mkdir(parents=True, exist_ok=True)
        try:
            done = subprocess.run([npm, "install", "--prefix", str(folder), "--no-audit",
                                   "--no-fund", "ktx-parse@2"], capture_output=True, timeout=180)
        except subprocess.TimeoutExpired:
            pytest.skip("npm install ktx-parse timed out")
        if done.returncode != 0:
            pytest.skip(f"npm install ktx-parse failed: {done.stderr[-200:]!r}")
    (folder / "check.mjs").write_text(KTX_CHECK)
    return folder


@pytest.mark.parametrize("fmt, vk, model", [("bc5", 141, 132), ("bc7", 145, 134),
                                            ("rgba8", 37, 1), ("rg8", 16, 1)])
@pytest.mark.parametrize("zstd", [None, 3])
def test_ktx_parse_reads_our_ktx2(tmp_path, ktx_parse, fmt, vk, model, zstd):
    if zstd:
        pytest.importorskip("zstandard")
    out = tmp_path / "n.ktx2"
    write_texture(out, unit_map(20, width=36), options=TextureOptions(fmt=fmt, measure=False),
                  zstd_level=zstd)
    res = subprocess.run(["node", str(ktx_parse / "check.mjs"), str(out)], capture_output=True,
                         text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    got = json.loads(res.stdout)
    assert (got["vkFormat"], got["width"], got["height"], got["model"]) == (vk, 36, 20, model)
    assert got["scheme"] == (2 if zstd else 0)
    assert len(got["levels"]) == len(level_sizes(20, 36))
    assert got["writer"].startswith("nmbake")
    if FORMATS[fmt].compressed:
        assert got["block"][:2] == [3, 3] and got["bytes"] == 16
    else:
        assert got["channels"][:2] == [0, 1] and got["bytes"] == FORMATS[fmt].texel
    if not zstd:
        assert got["levels"] == [FORMATS[fmt].level_bytes(w, h) for h, w in level_sizes(20, 36)]


def test_bc5_mips_stay_within_a_degree_of_the_renormalised_average():
    n = unit_map(128, slope=0.15)
    report = encode_texture(n, options=TextureOptions()).report
    assert len(report["mip_mean_deg"]) == 8
    assert max(report["mip_mean_deg"]) < 1.0
    assert report["error_deg"]["p99"] < 1.0


def test_reader_refuses_formats_it_does_not_read(tmp_path):
    texture = encode_texture(unit_map(8), options=TextureOptions(measure=False)).texture
    data = bytearray(dds_bytes(texture))
    struct.pack_into("<I", data, 128, 71)  # DXGI_FORMAT_BC1_UNORM
    (tmp_path / "bc1.dds").write_bytes(bytes(data))
    with pytest.raises(InputError, match="DXGI format 71"):
        read_texture(tmp_path / "bc1.dds")
    (tmp_path / "junk.ktx2").write_bytes(b"\xabKTX 20\xbb\r\n\x1a\n" + b"\0" * 10)
    with pytest.raises(InputError, match="not a KTX2 file"):
        read_texture(tmp_path / "junk.ktx2")
    truncated = dds_bytes(texture)[:-5]
    with pytest.raises(InputError, match="truncated"):
        parse_dds(truncated)


def test_options_and_targets_are_checked():
    with pytest.raises(OptionError):
        TextureOptions(fmt="bc1")
    with pytest.raises(OptionError, match="use one of gltf, unreal, unity, godot"):
        target_rule("cryengine")
    assert target_rule("unreal").convention == "directx"
    assert target_rule("gltf").fmt is None


@pytest.fixture
def normal_png(tmp_path):
    return write_image(tmp_path / "n.png", encode_normals(unit_map(64), bits=8))


def test_cli_encode_writes_a_dds_and_reports_the_cost(tmp_path, normal_png):
    out = tmp_path / "n.dds"
    res = invoke("--json", "encode", normal_png, "-o", out)
    assert res.exit_code == 0, res.output
    step = json.loads(res.output)["steps"][0]
    assert step["format"] == "bc5" and step["levels"] == 7 and step["convention"] == "opengl"
    assert step["error_deg"]["mean"] < 0.5 and len(step["mip_mean_deg"]) == 7
    assert "seconds_read" in step
    levels = read_texture(out)
    assert levels[0].shape == (64, 64, 3)


def test_cli_target_unreal_stores_directx_green(tmp_path, normal_png):
    res = invoke("encode", normal_png, "-o", tmp_path / "u.dds", "--target", "unreal")
    assert res.exit_code == 0, res.output
    opengl = read_texture(tmp_path / "u.dds", convention="directx")[0]
    stored = read_texture(tmp_path / "u.dds", convention="opengl")[0]
    source = normalise(decode_normals(encode_normals(unit_map(64), bits=8), bits=8))
    assert angles_deg(opengl, source, unit=True).mean() < 0.5
    np.testing.assert_allclose(stored[..., 1], -opengl[..., 1], atol=1e-6)


def test_cli_chain_height2normal_then_encode(tmp_path):
    h, strength = height_map(64)
    hpng = write_image(tmp_path / "h.png", (h * 65535).astype(np.uint16)[..., None])
    res = invoke("--json", "height2normal", hpng, "-o", tmp_path / "n.png", "--strength",
                 strength, "encode", "-o", tmp_path / "n.ktx2")
    assert res.exit_code == 0, res.output
    steps = json.loads(res.output)["steps"]
    assert [s["step"] for s in steps] == ["height2normal", "encode"]
    assert steps[1]["input"].endswith("n.png") and steps[1]["container"] == "ktx2"
    assert len(read_texture(tmp_path / "n.ktx2")) == 7


def test_cli_roughness_mips_rise_where_normals_spread(tmp_path, normal_png):
    rough = write_image(tmp_path / "r.png", np.full((64, 64, 1), 51, np.uint8))  # 0.2
    res = invoke("encode", normal_png, "-o", tmp_path / "n.dds", "--roughness", rough,
                 "--roughness-out", tmp_path / "r_aa.dds")
    assert res.exit_code == 0, res.output
    tex = read_dds(tmp_path / "r_aa.dds")
    assert tex.fmt == "bc4" and len(tex.levels) == 7
    means = [decode_texels(d, fmt="bc4", width=w, height=h).mean() / 255
             for d, (h, w) in zip(tex.levels, level_sizes(64, 64), strict=True)]
    assert means[0] == pytest.approx(0.2, abs=0.01)
    assert means[-1] > means[0] + 0.01  # the averaged-away bumps became roughness
    with pytest.raises(InputError, match="one-channel"):
        read_texture(tmp_path / "r_aa.dds")


def test_cli_a_failed_roughness_write_leaves_no_normal_map(tmp_path, normal_png, monkeypatch):
    # the two textures are one result: when the second cannot be written, the first goes too
    import nmbake.io.textures as textures
    from nmbake.errors import OutputError

    real = textures.write_texture_file

    def full_disk(path, *args, **kwargs):  # the normal map is written, its roughness is not
        if Path(path).name == "r_aa.dds":
            raise OutputError(f"{path}: could not be written (disk full)")
        return real(path, *args, **kwargs)

    rough = write_image(tmp_path / "r.png", np.full((64, 64, 1), 51, np.uint8))
    monkeypatch.setattr(textures, "write_texture_file", full_disk)
    res = CliRunner().invoke(cli, ["encode", str(normal_png), "-o", str(tmp_path / "n.dds"),
                                   "--roughness", str(rough), "--roughness-out",
                                   str(tmp_path / "r_aa.dds")])
    assert res.exit_code == 3 and "disk full" in res.output
    assert not (tmp_path / "n.dds").exists() and not (tmp_path / "r_aa.dds").exists()


@pytest.mark.parametrize("args, code, message", [
    (["--target", "cryengine"], 2, "--target 'cryengine'"),
    (["--target", "gltf"], 2, "gltf does not load .dds"),
    (["--zstd", "3"], 2, "--zstd applies to .ktx2"),
    (["--roughness", "r.png"], 2, "go together"),
    (["--roughness", "r.png", "--roughness-out", "r_aa.png"], 2, "writes .dds or .ktx2"),
])
def test_cli_usage_errors_write_nothing(tmp_path, normal_png, args, code, message):
    out = tmp_path / "out.dds"
    write_image(tmp_path / "r.png", np.full((64, 64, 1), 51, np.uint8))
    args = [str(tmp_path / a) if a.endswith(".png") else a for a in args]
    res = invoke("encode", normal_png, "-o", out, *args)
    assert res.exit_code == code and message in res.output
    assert len(res.output.strip().splitlines()) == 1 and not out.exists()


def test_cli_refuses_maps_that_are_not_normal_maps(tmp_path):
    grey = write_image(tmp_path / "grey.png", np.full((16, 16, 1), 128, np.uint8))
    noise = write_image(tmp_path / "noise.png",
                        np.random.default_rng(0).integers(0, 256, (16, 16, 3), dtype=np.uint8))
    (tmp_path / "bad.dds").write_bytes(b"DDS " + b"\0" * 200)
    for src, message in ((grey, "not a normal map"), (noise, "not a normal map"),
                         (tmp_path / "bad.dds", "damaged DDS header")):
        out = tmp_path / "out.dds"
        res = invoke("encode", src, "-o", out)
        assert res.exit_code == 3, res.output
        assert message in res.output and len(res.output.strip().splitlines()) == 1
        assert not out.exists()


def test_cli_roughness_of_another_size_writes_nothing(tmp_path, normal_png):
    rough = write_image(tmp_path / "r.png", np.full((32, 32, 1), 51, np.uint8))
    res = invoke("encode", normal_png, "-o", tmp_path / "n.dds", "--roughness", rough,
                 "--roughness-out", tmp_path / "r_aa.dds")
    assert res.exit_code == 3 and "normal map's size" in res.output
    assert not (tmp_path / "n.dds").exists() and not (tmp_path / "r_aa.dds").exists()


def test_cli_no_measure_still_hands_the_texture_to_validate(tmp_path, normal_png):
    res = invoke("--json", "encode", normal_png, "-o", tmp_path / "n.dds", "--no-measure",
                 "validate")
    assert res.exit_code == 0, res.output
    steps = json.loads(res.output)["steps"]
    assert steps[1]["input"].endswith("n.dds")


def test_cli_says_when_blocks_are_padded(tmp_path):
    src = write_image(tmp_path / "odd.png", encode_normals(unit_map(6, width=10), bits=8))
    res = invoke("encode", src, "-o", tmp_path / "odd.dds")
    assert res.exit_code == 0, res.output
    assert "blocks padded to 12 x 8" in res.output
    assert [lv.shape[:2] for lv in read_texture(tmp_path / "odd.dds")] == level_sizes(6, 10)


def test_p99_is_numpys_percentile():
    # The report's p99 is validate_stats' bracketed percentile: numpy's to the bit.
    from nmbake.texture import compression_report

    rng = np.random.default_rng(7)
    source = unit_map(300)
    noisy = normalise(source + rng.normal(0, 0.02, source.shape).astype(np.float32))
    report = compression_report(source, [source], [noisy])
    angles = angles_deg(noisy, source, unit=True)
    assert report["error_deg"]["p99"] == round(float(np.percentile(angles, 99)), 4)
    assert report["error_deg"]["mean"] == round(float(angles.mean()), 4)


def test_check_and_renormalise_in_one_pass_in_place():
    from nmbake.texture import check_normals, checked_unit

    v = unit_map(300) * np.float32(1.02)  # within the band: accepted, scaled in place
    out = checked_unit(v, fmt="bc5", bound=0.0)
    assert out is v
    np.testing.assert_allclose(np.linalg.norm(v, axis=-1), 1, atol=1e-6)
    with pytest.raises(InputError, match="median length 0.50"):
        checked_unit(unit_map(300) * np.float32(0.5), fmt="bc5", bound=0.0)
    flipped = unit_map(300) * np.float32([1, 1, -1])
    with pytest.raises(InputError, match="z < 0"):
        check_normals(flipped, fmt="bc5", bound=0.0)
    check_normals(flipped, fmt="bc7", bound=0.0)  # bc7 stores z


def test_float_noise_around_zero_packs_as_zero_and_clips_at_one():
    n = np.zeros((3, 4, 3), np.float32)
    n[0, :, 0] = [-1e-7, -5e-7, 1e-7, 0.0]  # noise around 0: the flat code, 128
    n[1, :, 0] = [1.5, -1.5, 1.0, -1.0]  # beyond +-1: clipped
    n[2, :, 0] = [-2e-6, 0.5, -0.5, 2e-6]  # not noise: 127 (a real negative), 191, 64, 128
    for convention in ("opengl", "directx"):
        for fmt in ("bc5", "rg8", "rgba8"):
            x = pack_normals(n, fmt=fmt, convention=convention)[..., 0]
            assert x.tolist() == [[128] * 4, [255, 0, 255, 0], [127, 191, 64, 128]]
    y = pack_normals(n[..., [1, 0, 2]], fmt="bc5", convention="directx")[..., 1]
    assert y.tolist() == [[128] * 4, [0, 255, 0, 255], [128, 64, 191, 127]]


@pytest.mark.parametrize("fmt", NORMAL_FORMATS)
def test_level0_codes_are_the_texture_as_decoded(fmt):
    # What the chain carries after a .dds/.ktx2 output, measured or not: level 0 as a shader
    # decodes it, in 8-bit codes (one decode, no re-encoding of the source).
    n = unit_map(40, width=24)
    for measure in (True, False):
        for convention in ("opengl", "directx"):
            enc = encode_texture(n, options=TextureOptions(fmt=fmt, measure=measure,
                                                           convention=convention))
            level0 = read_texture_levels(enc.texture, convention)[0]
            assert np.array_equal(enc.codes, encode_normals(level0, bits=8,
                                                            convention=convention))
            assert (enc.decoded is not None) == measure
            if measure:
                assert np.array_equal(enc.decoded, level0)


def read_texture_levels(texture, convention):
    from nmbake.texture import decode_texture

    return decode_texture(texture, convention=convention)


@pytest.mark.parametrize("profile", ["ultrafast", "veryfast"])
def test_small_levels_keep_the_mip_rule_with_fast_presets(monkeypatch, profile):
    # A busy 128² map: every mip level has at most blocks.FINE_TEXELS texels, where the
    # fast presets alone leave the 1-degree rule (BC7 ultrafast 2.0, veryfast 1.3 degrees).
    from nmbake import blocks
    from nmbake.analytic import wave_field
    from nmbake.heightmap import NormalOptions, height_to_normal

    monkeypatch.setattr(blocks, "BC7_PROFILE", profile)
    h, _, _, strength = wave_field(128, min_wavelength=8, slope=0.1, seed=3)
    codes, _ = height_to_normal(np.ascontiguousarray(h, np.float32),
                                options=NormalOptions(strength=strength, bits=8))
    n = normalise(decode_normals(codes, bits=8))
    report = encode_texture(n, options=TextureOptions(fmt="bc7")).report
    assert max(report["mip_mean_deg"][1:]) < 1.0, report["mip_mean_deg"]


@pytest.mark.parametrize("bits", [8, 16])
@pytest.mark.parametrize("convention", ["opengl", "directx"])
def test_codes_checked_and_renormalised_as_decoded(bits, convention):
    # encode decodes an integer image inside the check, strip by strip: the same vectors as
    # decode_normals then normalise, in a map taller than one strip.
    from nmbake.encoding import quantisation_bound
    from nmbake.texture import checked_unit

    n = unit_map(700, width=90)
    codes = encode_normals(n, bits=bits, convention=convention)
    expected = normalise(decode_normals(codes, bits=bits, convention=convention))
    got = checked_unit(codes, fmt="bc5", bound=quantisation_bound(bits), bits=bits,
                       convention=convention)
    assert got.dtype == np.float32 and np.array_equal(got, expected)
    with pytest.raises(InputError, match="not a normal map"):
        checked_unit(codes // 2, fmt="bc5", bound=quantisation_bound(bits), bits=bits)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_a_nan_or_infinite_texel_refuses_the_map(tmp_path, bad):
    # One such texel is under the off-unit share, but it would encode as garbage: refused.
    from nmbake.texture import check_normals, checked_unit

    n = unit_map(300)
    n[7, 9, 0] = bad
    for check in (check_normals, checked_unit):
        with pytest.raises(InputError, match="NaN or infinite"):
            check(n.copy(), fmt="bc5", bound=0.0)
    exr = write_image(tmp_path / "nan.exr", n)
    res = invoke("encode", exr, "-o", tmp_path / "nan.dds")
    assert res.exit_code == 3 and "NaN or infinite" in res.output, res.output
    assert not (tmp_path / "nan.dds").exists()


@pytest.mark.parametrize("scale", [0.5, 2.0])
def test_write_texture_renormalises_a_scripts_vectors(tmp_path, scale):
    # The script entry point takes any length: the file and its report are those of the unit map.
    n = unit_map(64)
    report = write_texture(tmp_path / "s.dds", n * np.float32(scale), options=TextureOptions())
    level0 = read_texture(tmp_path / "s.dds")[0]
    angles = angles_deg(level0, n, unit=True)
    assert report["error_deg"]["mean"] == pytest.approx(float(angles.mean()), abs=1e-3)
    assert report["error_deg"]["mean"] < 0.5
