"""The shared output path (-o NAME.dds / NAME.ktx2 from height2normal) and the shared input path
(validate and preview read the same map from a file and from the chain)."""

from __future__ import annotations

import json
import struct

import numpy as np
import pytest
from click.testing import CliRunner
from nmfixtures import height_map

from nmbake.cli import cli
from nmbake.encoding import decode_normals
from nmbake.io.images import read_image, write_image
from nmbake.io.textures import read_texture
from nmbake.mips import angles_deg, level_sizes, mip_chain, normalise

SIZE = 64


def invoke(*args):
    return CliRunner().invoke(cli, [str(a) for a in args], catch_exceptions=False)


@pytest.fixture
def height_png(tmp_path):
    h, _ = height_map(SIZE)
    return write_image(tmp_path / "h.png", np.round(h * 65535).astype(np.uint16)[..., None])


def png_and_texture(tmp_path, height_png, texture, *extra, strength=6, engine=()):
    """One run writing a 16-bit PNG and ``texture`` from the same heights (``engine``: flags
    of the texture only); the JSON steps."""
    res = invoke("--json", "height2normal", height_png, "-o", tmp_path / "n.png", "--strength",
                 strength, *extra, "height2normal", height_png, "-o", tmp_path / texture,
                 "--strength", strength, *extra, *engine)
    assert res.exit_code == 0, res.output
    return json.loads(res.output)["steps"]


def png_normals(path):
    px, info = read_image(path)
    return decode_normals(px[..., :3], bits=info.bits)


def bc5_level0_by_texture2ddecoder(data: bytes, w: int, h: int) -> np.ndarray:
    """Level 0 of a DX10 BC5 DDS decoded by an independent decoder, as unit vectors."""
    t2d = pytest.importorskip("texture2ddecoder")
    raw = np.frombuffer(t2d.decode_bc5(data[148:148 + (w // 4) * (h // 4) * 16], w, h),
                        np.uint8).reshape(h, w, 4)
    x, y = raw[..., 2] / 255 * 2 - 1, raw[..., 1] / 255 * 2 - 1  # BGRA: red is x, green y
    z = np.sqrt(np.maximum(0, 1 - x * x - y * y))
    return np.stack([x, y, z], -1).astype(np.float32)


def test_dds_from_height2normal_is_bc5_with_the_full_chain(tmp_path, height_png):
    steps = png_and_texture(tmp_path, height_png, "n.dds")
    data = (tmp_path / "n.dds").read_bytes()
    assert data[:4] == b"DDS " and data[84:88] == b"DX10"
    h, w, mips = struct.unpack_from("<3I", data, 12)[0], struct.unpack_from("<I", data, 16)[0], \
        struct.unpack_from("<I", data, 28)[0]
    assert (w, h) == (SIZE, SIZE)
    assert struct.unpack_from("<I", data, 128)[0] == 83  # DXGI_FORMAT_BC5_UNORM
    assert mips == len(level_sizes(SIZE, SIZE)) == 7
    source = png_normals(tmp_path / "n.png")
    theirs = bc5_level0_by_texture2ddecoder(data, w, h)
    # An independent decoder agrees with nmbake's own reader (BC4 interpolation may round by
    # one code: 2/255 in x or y, under 0.5 degrees).
    assert angles_deg(theirs, read_texture(tmp_path / "n.dds")[0], unit=True).max() < 0.5
    err = angles_deg(theirs, source, unit=True)
    assert err.mean() < 2 and err.max() < 8  # BC5 on a steep 64-texel wave field
    tex = steps[1]["texture"]
    assert tex["format"] == "bc5" and tex["levels"] == 7 and tex["container"] == "dds"
    assert steps[1]["bits"] == 8 and steps[1]["output"].endswith("n.dds")
    assert tex["error_deg"]["mean"] == pytest.approx(float(err.mean()), abs=0.05)


def test_a_texture_written_directly_is_the_encoded_map(tmp_path, height_png):
    """height2normal -o n.dds stores what encode makes of the same map (16-bit PNG, whose
    rounding turns no BC5 code here)."""
    png_and_texture(tmp_path, height_png, "n.dds")
    res = invoke("encode", tmp_path / "n.png", "-o", tmp_path / "e.dds")
    assert res.exit_code == 0, res.output
    direct, encoded = read_texture(tmp_path / "n.dds"), read_texture(tmp_path / "e.dds")
    assert len(direct) == len(encoded) == 7
    for a, b in zip(direct, encoded, strict=True):
        assert angles_deg(a, b, unit=True).mean() < 0.05


def test_every_mip_level_is_the_renormalised_average_of_the_map(tmp_path, height_png):
    png_and_texture(tmp_path, height_png, "n.ktx2", strength=2)  # tilts BC5 holds to < 1 deg
    levels = read_texture(tmp_path / "n.ktx2")
    expected = mip_chain(normalise(png_normals(tmp_path / "n.png")), unit=True)
    assert [lv.shape for lv in levels] == [e.shape for e in expected]
    for lv, ex in zip(levels, expected, strict=True):
        assert angles_deg(lv, ex, unit=True).mean() < 1.0


def test_ktx2_options_one_level_and_zstd(tmp_path, height_png):
    pytest.importorskip("zstandard")
    png_and_texture(tmp_path, height_png, "n.ktx2", engine=("--mips", "none", "--zstd", 5))
    data = (tmp_path / "n.ktx2").read_bytes()
    assert data[:12] == b"\xabKTX 20\xbb\r\n\x1a\n"
    vk, _, w, h, _, _, _, count, scheme = struct.unpack_from("<9I", data, 12)
    assert (vk, w, h, count, scheme) == (141, SIZE, SIZE, 1, 2)  # BC5, one level, zstd
    level0 = read_texture(tmp_path / "n.ktx2")[0]
    assert angles_deg(level0, png_normals(tmp_path / "n.png"), unit=True).mean() < 2


def test_directx_texture_stores_flipped_green(tmp_path, height_png):
    png_and_texture(tmp_path, height_png, "n.dds", "--convention", "directx")
    stored_as_opengl = read_texture(tmp_path / "n.dds", convention="opengl")[0]
    as_directx = read_texture(tmp_path / "n.dds", convention="directx")[0]
    source = png_normals(tmp_path / "n.png")  # a directx PNG, decoded as stored
    assert angles_deg(stored_as_opengl, source, unit=True).mean() < 2
    assert np.allclose(as_directx[..., 1], -stored_as_opengl[..., 1])


def test_compat_texture_compresses_the_tools_own_map(tmp_path, height_png):
    png_and_texture(tmp_path, height_png, "n.dds", "--compat", "gimp", strength=2)
    source = png_normals(tmp_path / "n.png")  # GIMP's 8-bit map, green as the tool stores it
    level0 = read_texture(tmp_path / "n.dds", convention="opengl")[0]
    assert angles_deg(level0, normalise(source), unit=True).mean() < 2


def test_chain_after_a_texture_gets_the_map_as_decoded(tmp_path, height_png):
    res = invoke("--json", "height2normal", height_png, "-o", tmp_path / "n.dds",
                 "--strength", 6, "validate")
    assert res.exit_code == 0, res.output
    v = json.loads(res.output)["steps"][1]
    assert v["step"] == "validate" and v["passed"] and v["input"].endswith("n.dds")


@pytest.mark.parametrize("args, code, message", [
    (["-o", "{t}/n.png", "--format", "bc7"], 2, "--format applies to .dds/.ktx2"),
    (["-o", "{t}/n.png", "--mips", "none", "--zstd", "3"], 2, "--mips and --zstd apply to"),
    (["-o", "{t}/n.dds", "--zstd", "3"], 3, "--zstd applies to .ktx2"),
    (["-o", "{t}/n.dds", "--alpha", "height"], 2, "stores no alpha"),
])
def test_engine_options_are_checked_before_any_work(tmp_path, height_png, args, code, message):
    res = CliRunner().invoke(cli, ["height2normal", str(height_png),
                                   *[a.format(t=tmp_path) for a in args]])
    assert res.exit_code == code, res.output
    assert message in res.output and len(res.output.strip().splitlines()) == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["h.png"]


def test_validate_and_preview_read_the_same_map_from_a_file_and_from_the_chain(
        tmp_path, height_png):
    """Half-float EXR: the map the chain carries and the file it wrote are one map to both."""
    from nmbake.cli.output import input_map
    from nmbake.pipeline import Asset, NormalMap

    exr = tmp_path / "n.exr"
    chained = invoke("--json", "height2normal", height_png, "-o", exr, "--strength", 6,
                     "validate", "preview", "-o", tmp_path / "chain.png")
    alone = invoke("--json", "validate", exr, "preview", exr, "-o", tmp_path / "file.png")
    assert chained.exit_code == 0 and alone.exit_code == 0, (chained.output, alone.output)
    a, b = json.loads(chained.output)["steps"][1], json.loads(alone.output)["steps"][0]
    assert a["checks"] == b["checks"] and a["passed"] == b["passed"]
    assert (tmp_path / "chain.png").read_bytes() == (tmp_path / "file.png").read_bytes()
    px, _ = read_image(exr)
    nm = NormalMap(pixels=px.astype(np.float16), bits=16, path=exr)
    from_chain = input_map(Asset(normal_map=nm), None, convention=None, signed=False,
                           space=None, command="validate")
    from_file = input_map(Asset(), exr, convention=None, signed=False, space=None,
                          command="validate")
    assert (from_chain.bits, from_chain.is_float) == (from_file.bits, from_file.is_float) \
        == (16, True)
    assert np.array_equal(np.asarray(from_chain.pixels, np.float32),
                          np.asarray(from_file.pixels, np.float32))
