"""validate on .dds/.ktx2 textures: level 0's map checks, compression against a source, and
which mip rule the chain follows."""

from __future__ import annotations

import json
import struct

import numpy as np
import pytest
from click.testing import CliRunner
from conftest import run_nmbake
from nmfixtures import height_map, wave_normal_map

from nmbake.analytic import wave_field
from nmbake.blocks import encode_texels, pack_normals
from nmbake.cli import cli
from nmbake.encoding import decode_normals, encode_normals
from nmbake.heightmap import NormalOptions, height_to_normal
from nmbake.io.dds import Texture, dds_bytes
from nmbake.io.images import write_image
from nmbake.io.textures import write_texture_file
from nmbake.mips import box_halve, mip_chain, normalise
from nmbake.texture import TextureOptions, decode_texture, encode_texture
from nmbake.validate import ValidateOptions
from nmbake.validate_texture import (
    channel_average_fit,
    channel_chain,
    level0_pixels,
    validate_texture,
)


def invoke(*args):
    return CliRunner().invoke(cli, [str(a) for a in args], catch_exceptions=False)


def validate_json(*args):
    res = invoke("--json", "validate", *args)
    steps = json.loads(res.stdout)["steps"]
    return res.exit_code, steps[-1]


def checks(step):
    return {c["name"]: c for c in step["checks"]}


def bumpy_map(size: int = 64, seed: int = 1) -> np.ndarray:
    """Unit normals of waves down to 8 texels, RMS slope 0.5: the rules of averaging differ."""
    h, _, _, s = wave_field(size, min_wavelength=8, slope=0.5, seed=seed, waves=8)
    px, _ = height_to_normal(h.astype(np.float32),
                             options=NormalOptions(strength=s, bits=8, edges="wrap"))
    return normalise(decode_normals(px, bits=8))


@pytest.fixture
def source(tmp_path):
    return write_image(tmp_path / "n.png", wave_normal_map(128))


@pytest.mark.parametrize("ext, extra", [(".dds", []), (".ktx2", []), (".ktx2", ["--zstd", "5"])])
def test_bc5_from_encode_validates_clean(tmp_path, source, ext, extra):
    out = tmp_path / f"n{ext}"
    assert invoke("encode", source, "-o", out, *extra).exit_code == 0
    code, step = validate_json(out, "--against", source)
    assert code == 0 and step["passed"] and step["warned"] == [], step["diagnosis"]
    c = checks(step)
    assert c["green_convention"]["value"] == "opengl"  # the curl test sees the waves
    assert c["mips"]["detail"]["rule"] == "renormalised"
    assert c["mips"]["detail"]["against"] == "the source"
    assert len(c["mips"]["detail"]["mean_deg"]) == 8  # 128² down to 1x1
    assert step["texture"] == {"format": "bc5", "levels": 8,
                               "level0": "x, y as stored, z rebuilt (float)"}
    # compression is small but real: BC5 is lossy, and the figure is level 0's
    assert 0 < step["error_deg"]["mean"] <= step["error_deg"]["p99"] <= step["error_deg"]["max"]
    assert step["texture_read"]["bytes"] == out.stat().st_size


def averaged_channel_mips(n: np.ndarray, fmt: str) -> Texture:
    """What a tool that averages a two-channel texture's codes writes: every level the box
    mean of the stored 8-bit codes of the level above, rounded."""
    codes = pack_normals(n, fmt=fmt).astype(np.float32)
    levels = [codes]
    while levels[-1].shape[:2] != (1, 1):
        levels.append(box_halve(levels[-1]))
    data = tuple(encode_texels(np.floor(lv + 0.5).astype(np.uint8), fmt=fmt) for lv in levels)
    return Texture(fmt, n.shape[1], n.shape[0], data)


@pytest.mark.parametrize("fmt", ["bc5", "rg8"])
def test_mips_of_averaged_channels_fail_the_mip_check(tmp_path, fmt):
    n = bumpy_map()
    bad = write_texture_file(tmp_path / "bad.dds", averaged_channel_mips(n, fmt))
    good = encode_texture(n, options=TextureOptions(fmt=fmt)).texture
    good_path = write_texture_file(tmp_path / "good.dds", good)
    for path, rule in ((good_path, "renormalised"), (bad, "channel average")):
        code, step = validate_json(path)
        c = checks(step)["mips"]
        assert c["detail"]["rule"] == rule, c
        assert (code, c["status"]) == ((0, "pass") if rule == "renormalised" else (1, "fail"))
    assert step["diagnosis"].startswith("mips: the mips are averages of the encoded channels")
    # the rest of the map is fine: only the chain is wrong
    assert step["failed"] == ["mips"]


def test_rule_fit_is_zero_for_renormalised_and_one_for_channel_averages():
    ref = bumpy_map(32)
    right = mip_chain(ref, unit=True)
    wrong = channel_chain(ref, len(right))
    assert channel_average_fit(right, right, wrong)[0] == pytest.approx(0.0, abs=1e-9)
    assert channel_average_fit(wrong, right, wrong)[0] == pytest.approx(1.0, abs=1e-9)
    # level 1 from the same texels: the same mean (x, y), which renormalising lengthens, so
    # the channel average is flatter everywhere (and strictly where the normals differ)
    r, w = right[1], wrong[1]
    assert (np.hypot(w[..., 0], w[..., 1]) <= np.hypot(r[..., 0], r[..., 1]) + 1e-6).all()
    assert (w[..., 2] > r[..., 2] + 1e-4).mean() > 0.5


def test_against_a_different_map_fails_compression(tmp_path, source):
    out = tmp_path / "n.dds"
    assert invoke("encode", source, "-o", out).exit_code == 0
    other = write_image(tmp_path / "other.png", wave_normal_map(128, seed=4))
    code, step = validate_json(out, "--against", other)
    assert code == 1 and step["diagnosis"].startswith("compression:")
    c = checks(step)
    assert c["compression"]["status"] == "fail" and c["compression"]["value"] > 5
    # a different source says nothing about the chain: the mips are judged on level 0
    assert c["mips"]["detail"]["against"] == "level 0" and c["mips"]["status"] == "pass"


def test_source_in_the_other_green_convention_is_matched(tmp_path, source):
    out = tmp_path / "n.dds"
    assert invoke("encode", source, "-o", out, "--convention", "directx").exit_code == 0
    code, step = validate_json(out, "--convention", "directx", "--against", source)
    assert code == 0 and step["source_green_flipped"] is True, step["diagnosis"]
    assert step["error_deg"]["mean"] < 2
    # read as opengl, the texture itself is in the wrong convention: green_convention says so
    code, step = validate_json(out, "--against", source)
    assert code == 1 and "green_convention" in step["failed"]


def test_one_level_texture_has_no_mip_check(tmp_path, source):
    out = tmp_path / "n.ktx2"
    assert invoke("encode", source, "-o", out, "--mips", "none").exit_code == 0
    code, step = validate_json(out)
    assert code == 0 and checks(step)["mips"]["status"] == "info"


def test_chain_validates_the_texture_the_step_before_wrote(tmp_path):
    h = write_image(tmp_path / "h.png", np.round(height_map(64)[0] * 65535).astype(np.uint16))
    out, heat = tmp_path / "n.dds", tmp_path / "heat.png"
    res = invoke("--json", "height2normal", h, "-o", out, "validate", "--heatmap", heat)
    assert res.exit_code == 0, res.output
    step = json.loads(res.stdout)["steps"][-1]
    assert step["input"] == str(out) and step["texture"]["format"] == "bc5"
    assert checks(step)["mips"]["detail"]["against"] == "level 0"
    assert heat.is_file()


def test_rebuilt_z_clamp_shows_as_a_length_fault():
    # rg8 codes (255, 255): x = y = 1, so z rebuilds to 0 and |n| = sqrt(2)
    codes = np.full((8, 8, 2), (128, 128), np.uint8)
    codes[0, 0] = (255, 255)
    tex = Texture("rg8", 8, 8, (codes.tobytes(),))
    px, bits, is_float = level0_pixels(tex)
    assert (bits, is_float) == (32, True)
    assert px[0, 0].tolist() == [1.0, 1.0, 0.0]
    rep = validate_texture(tex, decode_texture(tex))
    assert rep.check("unit_length").detail["max"] == pytest.approx(np.sqrt(2) - 1, abs=1e-6)
    assert rep.check("low_z").value == pytest.approx(1 / 64)


def test_stored_z_formats_are_checked_as_their_codes():
    n = bumpy_map(16)
    tex = encode_texture(n, options=TextureOptions(fmt="rgba8", mips="none")).texture
    px, bits, is_float = level0_pixels(tex)
    assert (bits, is_float) == (8, False)
    np.testing.assert_array_equal(px, encode_normals(n, bits=8))
    assert validate_texture(tex, decode_texture(tex), options=ValidateOptions()).passed


def legacy_dds(fourcc: bytes, w: int = 8, h: int = 8, payload: int = 32) -> bytes:
    header = struct.pack("<7I44x", 124, 0x1007, h, w, payload, 0, 1)
    header += struct.pack("<II4s5I", 32, 0x4, fourcc, 0, 0, 0, 0, 0)
    header += struct.pack("<5I", 0x1000, 0, 0, 0, 0)
    return b"DDS " + header + bytes(payload)


def test_bc1_dds_is_one_line_exit_3(tmp_path):
    bc1 = tmp_path / "colour.dds"
    bc1.write_bytes(legacy_dds(b"DXT1"))
    res = run_nmbake("validate", bc1)
    lines = res.stderr.strip().splitlines()
    assert res.returncode == 3 and len(lines) == 1 and "Traceback" not in res.stderr
    assert str(bc1) in lines[0] and "DXT1" in lines[0] and "bc5" in lines[0]
    assert res.stdout == ""


def test_unknown_dxgi_and_one_channel_textures_exit_3(tmp_path):
    dxgi71 = dds_bytes(Texture("bc5", 8, 8, (bytes(64),)))
    dxgi71 = dxgi71[:128] + struct.pack("<I", 71) + dxgi71[132:]  # BC1_UNORM
    (tmp_path / "bc1.dds").write_bytes(dxgi71)
    rough = write_texture_file(tmp_path / "rough.dds", Texture("bc4", 8, 8, (bytes(32),)))
    for path, words in ((tmp_path / "bc1.dds", "DXGI format 71"), (rough, "one-channel")):
        res = invoke("validate", path)
        assert res.exit_code == 3 and words in res.output and str(path) in res.output


def test_against_usage_and_size_errors(tmp_path, source):
    res = invoke("validate", source, "--against", source)
    assert res.exit_code == 2 and "--against applies to .dds/.ktx2" in res.output
    out = tmp_path / "n.dds"
    assert invoke("encode", source, "-o", out).exit_code == 0
    small = write_image(tmp_path / "small.png", wave_normal_map(64))
    res = invoke("validate", out, "--against", small)
    assert res.exit_code == 3 and "64 x 64" in res.output and "128 x 128" in res.output


def test_compression_p99_is_numpys_percentile():
    # validate_stats' bracketed percentile stands in for np.percentile: the same figure.
    from nmbake.mips import angles_deg, normalise
    from nmbake.validate_texture import _error_stats

    rng = np.random.default_rng(3)
    a = normalise(rng.normal(0, 1, (300, 300, 3)).astype(np.float32))
    b = normalise(a + rng.normal(0, 0.05, a.shape).astype(np.float32))
    angles = angles_deg(a, b, unit=True)
    assert _error_stats(angles)["p99"] == round(float(np.percentile(angles, 99)), 4)
