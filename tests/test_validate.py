"""validate: maps of known truth pass, deliberately broken copies fail with the right check."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from conftest import REPO, run_nmbake
from nmfixtures import (
    bake_for_mesh,
    height_map,
    sphere_bakes,
    two_chart_mesh,
    wave_normal_map,
)

from nmbake.analytic import quantise
from nmbake.cli import cli
from nmbake.encoding import decode_normals, encode_normals
from nmbake.io.images import read_image, write_image
from nmbake.io.meshes import write_mesh
from nmbake.pipeline import jsonable
from nmbake.validate import (
    FAIL_FACING,
    FAIL_FRAME,
    FAIL_SEAM,
    FAIL_Z,
    MAP_CHECKS,
    STATUSES,
    ValidateOptions,
    heatmap,
    validate_map,
)


def unit(n):
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


@pytest.fixture(scope="module")
def gl8():
    return wave_normal_map(128)


@pytest.fixture(scope="module")
def truth(gl8):
    return unit(decode_normals(gl8, bits=8).astype(np.float64))


def check(px, bits=8, **kw):
    return validate_map(px, bits=bits, options=ValidateOptions(**kw))


# --- correct maps pass ------------------------------------------------------------------------

@pytest.mark.parametrize("bits", [8, 16])
@pytest.mark.parametrize("convention", ["opengl", "directx"])
def test_height_field_maps_pass_and_the_convention_is_found(bits, convention):
    px = wave_normal_map(128, convention=convention, bits=bits)
    rep = check(px, bits=bits, convention=convention)
    assert rep.passed, rep.failed
    g = rep.check("green_convention")
    assert g.value == convention and g.detail["confidence"] > 0.9


@pytest.mark.parametrize("bits", [8, 16])
def test_flat_maps_pass(bits):
    px = encode_normals(np.tile([0.0, 0.0, 1.0], (32, 48, 1)), bits=bits)
    rep = check(px, bits=bits)
    assert rep.passed, rep.failed
    assert rep.check("flat").value == 1.0 and not rep.check("flat").judged
    assert rep.check("green_convention").value == "undetermined"
    assert not check(px, bits=bits, max_flat=0.99).passed  # "mostly flat" when asked


@pytest.mark.parametrize("signed", [False, True])
def test_float_maps_pass(truth, signed):
    px = encode_normals(truth, bits=32, signed=signed)
    assert check(px, bits=32, signed=signed).passed


def test_every_check_is_a_row_with_value_limit_and_status(gl8):
    rep = check(gl8)
    d = rep.to_dict()
    json.dumps(jsonable(d))
    assert d["passed"] and d["failed"] == [] and d["warned"] == []
    names = [c["name"] for c in d["checks"]]
    for name in ("decode", "negative_z", "low_z", "unit_length", "rounding", "channel_order",
                 "float_encoding", "green_convention", "tangent_space", "empty", "flat"):
        assert name in names
    for c in d["checks"]:
        assert {"name", "value", "limit", "status", "message"} <= set(c)
        assert c["status"] in STATUSES
    u = rep.check("unit_length").detail
    assert u["mean"] <= u["p99"] <= u["max"] <= u["bound"]


def test_the_map_checks_are_a_list_of_named_functions():
    for space, checks in MAP_CHECKS.items():
        rep = check(wave_normal_map(32), space=space)
        names = [c.name for c in rep.checks]
        assert names[0] == "format" and names[1:] == [f.__name__[len("check_"):] for f in checks]


# --- broken copies fail with the right check --------------------------------------------------

def green_flipped(gl8, truth):
    return gl8.copy(), {}, "green_convention"  # an opengl map is a directx map green-flipped


def scaled(gl8, truth):
    return encode_normals(truth * 0.8), {}, "decode"


def srgb_decoded(gl8, truth):
    # the codes run through the sRGB-to-linear curve, as a colour texture's decode does
    c = gl8 / 255.0
    lin = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    return np.floor(lin * 255 + 0.5).astype(np.uint8), {}, "decode"


def z_patches(gl8, truth):
    n = truth.copy()
    n[10:40, 20:60, 2] *= -1
    n[80:100, 90:120, 2] *= -1
    return encode_normals(n), {}, "negative_z"


def bgr(gl8, truth):
    return gl8[..., ::-1].copy(), {}, "channel_order"


def rg(gl8, truth):
    return gl8[..., [1, 0, 2]].copy(), {}, "channel_order"


def truncated(gl8, truth):
    return np.floor((truth * 0.5 + 0.5) * 255).astype(np.uint8), {}, "rounding"


def truncated_flat(gl8, truth):
    return np.full((64, 64, 3), (127, 127, 255), np.uint8), {}, "rounding"


def sphere_object_space(gl8, truth):
    rows, cols = np.mgrid[0:128, 0:256] + 0.5
    theta, phi = rows / 128 * np.pi, cols / 256 * 2 * np.pi
    n = np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], -1)
    return encode_normals(n), {}, "tangent_space"


def cube_object_space(gl8, truth):
    # six charts, one per face of a cube, each holding its face's object-space normal
    faces = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]])
    cols = np.arange(192) // 32
    n = np.broadcast_to(faces[cols][None], (32, 192, 3)).astype(np.float64)
    return encode_normals(n), {}, "tangent_space"


def signed_as_unsigned(gl8, truth):
    return encode_normals(truth, bits=32, signed=True), {"bits": 32}, "float_encoding"


def unsigned_as_signed(gl8, truth):
    return encode_normals(truth, bits=32), {"bits": 32, "signed": True}, "float_encoding"


def mostly_empty(gl8, truth):
    px = gl8.copy()
    px[:, 20:] = 0
    return px, {}, "empty"


BROKEN = [green_flipped, scaled, srgb_decoded, z_patches, bgr, rg, sphere_object_space,
          cube_object_space, signed_as_unsigned, unsigned_as_signed, mostly_empty]
TOLERATED = [truncated, truncated_flat]  # renderers absorb these: a warning, strict fails


@pytest.mark.parametrize("make", BROKEN, ids=lambda f: f.__name__)
def test_broken_map_fails_with_the_right_check(gl8, truth, make):
    px, kw, expected = make(gl8, truth)
    bits = kw.pop("bits", 8)
    convention = "directx" if make is green_flipped else None
    rep = check(px, bits=bits, convention=convention, **kw)
    assert not rep.passed
    assert expected in rep.failed, (expected, rep.failed)
    assert rep.diagnosis.startswith(expected + ":"), rep.diagnosis


@pytest.mark.parametrize("make", BROKEN, ids=lambda f: f.__name__)
def test_broken_map_fails_in_strict_mode_too(gl8, truth, make):
    px, kw, expected = make(gl8, truth)
    bits = kw.pop("bits", 8)
    convention = "directx" if make is green_flipped else None
    assert expected in check(px, bits=bits, convention=convention, strict=True, **kw).failed


@pytest.mark.parametrize("make", TOLERATED, ids=lambda f: f.__name__)
def test_truncation_warns_and_fails_only_when_strict(gl8, truth, make):
    px, _, expected = make(gl8, truth)
    rep = check(px)
    assert rep.passed and expected in rep.warned, (rep.failed, rep.warned)
    strict = check(px, strict=True)
    assert expected in strict.failed and strict.diagnosis.startswith(expected + ":")


def test_srgb_decoded_map_is_named_as_such(gl8, truth):
    rep = check(srgb_decoded(gl8, truth)[0])
    assert "sRGB" in rep.check("decode").message
    assert rep.check("decode").value > 0.1  # median |n| off by more than the fail limit
    assert "sRGB" not in check(scaled(gl8, truth)[0]).check("decode").message


def test_rare_negative_z_warns_large_areas_fail(truth):
    n = truth.copy()
    n[0:8, 0:8, 2] = -0.1  # 64 of 16384 texels: 0.4%
    rep = check(encode_normals(n))
    assert rep.check("negative_z").status == "warn" and rep.passed
    assert "negative_z" in check(encode_normals(n), strict=True).failed
    n[0:40, 0:40, 2] = -0.1  # 10%
    assert check(encode_normals(n)).check("negative_z").status == "fail"


def test_green_flipped_names_the_convention_found(gl8):
    rep = check(gl8, convention="directx")
    assert rep.check("green_convention").value == "opengl"
    assert rep.info["convention_found"] == "opengl"


def test_report_info_states_the_green_convention_row(gl8):
    # The summary fields repeat the row, including "undetermined" where the test does not
    # apply (BGR: z is not in blue).
    for rep in (check(gl8), check(gl8, convention="directx"), check(gl8[..., ::-1])):
        row = rep.check("green_convention")
        assert rep.info["convention_found"] == row.value
        assert rep.info["convention_confidence"] == row.detail["confidence"]
    assert check(gl8[..., ::-1]).info["convention_found"] == "undetermined"


def test_heatmap_marks_the_failing_texels(truth):
    n = truth.copy()
    n[10:40, 20:60, 2] *= -1
    rep = check(encode_normals(n))
    assert (rep.failures[10:40, 20:60] & FAIL_Z).all()
    assert not (rep.failures[50:, :] & FAIL_Z).any()
    img = heatmap(rep, encode_normals(n))
    assert img.shape == (128, 128, 3) and img.dtype == np.uint8
    assert img[20, 30].tolist() == [255, 0, 0]


def test_dithered_map_warns_and_needs_a_wider_length_tolerance_when_strict():
    h, strength = height_map(128)
    from nmbake.heightmap import NormalOptions, height_to_normal

    px, _ = height_to_normal(h, options=NormalOptions(strength=strength, dither=True, bits=8,
                                                      edges="wrap"))
    rep = check(px)
    assert rep.passed and rep.warned == ["unit_length"]  # shaders renormalise
    assert check(px, strict=True).failed == ["unit_length"]  # the old, strict limit
    assert check(px, strict=True, length_tolerance=2.0).passed


def test_bad_maps_never_raise():
    assert check(np.zeros((8, 8, 1), np.uint8)).failed == ["format"]
    f = np.full((8, 8, 3), 0.5, np.float32)
    f[..., 2] = 1.0
    f[3, 5] = np.nan
    f[6, 1] = np.inf
    rep = check(f, bits=32)
    assert "format" in rep.failed
    assert "2 texel(s)" in rep.check("format").message and "row 3, column 5" in rep.check(
        "format").message
    assert "empty" in check(np.zeros((8, 8, 3), np.uint8)).failed
    rgba = np.zeros((8, 8, 4), np.uint8)
    assert "empty" in check(rgba).failed


# --- against a mesh ---------------------------------------------------------------------------

@pytest.fixture(scope="module")
def mesh():
    return two_chart_mesh()


@pytest.fixture(scope="module")
def baked(mesh):
    return bake_for_mesh(mesh, 128)


def mesh_check(px, mesh, **kw):
    return validate_map(px, bits=8, mesh=mesh, options=ValidateOptions(**kw))


def test_map_baked_for_the_frames_passes(baked, mesh):
    rep = mesh_check(baked, mesh)
    assert rep.passed, rep.failed
    assert 0.05 < rep.check("gutter").value < 0.5 and not rep.check("gutter").judged
    seams = rep.check("seams")
    assert seams.detail["edges"] == 16 and seams.value < 5
    assert rep.check("facing").value == 0
    assert rep.covered is not None and rep.covered.sum() == rep.check("gutter").detail[
        "covered_texels"]


def test_flipped_w_fails_handedness_and_seams(baked, mesh):
    flipped = mesh.replace(tangents=mesh.tangents * np.array([1, 1, 1, -1], np.float32))
    rep = mesh_check(baked, flipped)
    assert "handedness" in rep.failed and "seams" in rep.failed
    assert rep.check("seams").value > 20
    assert rep.diagnosis.startswith("handedness")
    assert (rep.failures & FAIL_SEAM).any() and (rep.failures & FAIL_FRAME).any()
    img = heatmap(rep, baked)
    assert (img == (255, 255, 0)).all(axis=2).any()  # seam texels in yellow
    assert (img[~rep.covered] == 0).all()  # the gutter is black


def test_green_flipped_map_fails_the_seam_check(baked, mesh):
    n = decode_normals(baked, bits=8)
    n[..., 1] *= -1
    px = encode_normals(n)
    px[(baked == 0).all(axis=2)] = 0
    assert mesh_check(px, mesh).failed == ["seams"]


def test_inward_normals_fail_the_facing_check(baked, mesh):
    n = decode_normals(baked, bits=8)
    n[30:60, 10:50, 2] *= -1
    px = encode_normals(unit(n))
    px[(baked == 0).all(axis=2)] = 0
    rep = mesh_check(px, mesh)
    assert "facing" in rep.failed
    assert (rep.failures[30:60, 10:50] & FAIL_FACING).any()


def test_mirrored_chart_is_counted_not_judged():
    m = two_chart_mesh(mirror=True)
    rep = mesh_check(bake_for_mesh(m, 128), m)
    assert rep.passed, rep.failed
    assert 0.4 < rep.check("mirrored").value < 0.6
    assert "mirrored" in mesh_check(bake_for_mesh(m, 128), m, max_mirrored=0.1).failed


def test_missing_frames_are_computed(baked, mesh):
    rep = mesh_check(baked, mesh.replace(tangents=None))
    assert rep.passed and rep.check("frames").detail["computed"]


def test_invalid_frames_fail(baked, mesh):
    tan = mesh.tangents.copy()
    tan[:5, :3] = mesh.normals[:5]  # T along N
    assert "frames" in mesh_check(baked, mesh.replace(tangents=tan)).failed


def test_overlapping_uvs_warn_and_fail_when_strict(baked, mesh):
    # stacked UVs are a legitimate layout: reported as a warning, failed when asked
    tri = np.vstack([mesh.triangles, mesh.triangles[:20]])
    stacked = mesh.replace(triangles=tri)
    rep = mesh_check(baked, stacked)
    assert rep.passed and "uv_overlap" in rep.warned and rep.check("uv_overlap").value > 0
    assert "uv_overlap" in mesh_check(baked, stacked, strict=True).failed
    assert "uv_overlap" in mesh_check(baked, stacked, fail_overlap=0.0).failed
    assert mesh_check(baked, stacked, max_overlap=0.5, strict=True).check(
        "uv_overlap").status == "pass"


def test_mesh_without_uvs_fails(baked, mesh):
    assert "mesh_uvs" in mesh_check(baked, mesh.replace(uvs=None)).failed


def test_reference_sphere(shared_dir):
    from nmbake.io.meshes import read_mesh
    from nmbake.tangents import mesh_with_tangents

    path = shared_dir / "reference" / "mikktspace" / "sphere.obj"
    if not path.exists():
        pytest.skip(f"{path} is absent")
    m, _ = mesh_with_tangents(read_mesh(path))
    rep = mesh_check(bake_for_mesh(m, 256), m)
    assert rep.passed, rep.failed
    flipped = m.replace(tangents=m.tangents * np.array([1, 1, 1, -1], np.float32))
    assert "handedness" in mesh_check(bake_for_mesh(m, 256), flipped).failed


# --- command line -----------------------------------------------------------------------------

def invoke(*args):
    return CliRunner().invoke(cli, [str(a) for a in args], catch_exceptions=False)


def test_cli_exit_codes_and_json(tmp_path, gl8):
    good = write_image(tmp_path / "good.png", gl8)
    res = invoke("validate", good)
    assert res.exit_code == 0, res.output
    assert "pass" in res.output and "green_convention" in res.output
    res = invoke("--json", "validate", good, "--convention", "directx")
    assert res.exit_code == 1
    step = json.loads(res.output)["steps"][0]
    assert step["step"] == "validate" and step["failed"] == ["green_convention"]
    assert step["checks"][0]["name"] == "format"


def test_cli_heatmap_and_thresholds(tmp_path, truth):
    n = truth.copy()
    n[0:20, 0:20, 2] *= -1
    bad = write_image(tmp_path / "bad.png", encode_normals(n))
    hm = tmp_path / "hm.png"
    res = invoke("validate", bad, "--heatmap", hm)
    assert res.exit_code == 1 and "FAIL" in res.output
    img, _ = read_image(hm)
    assert img[5, 5, :3].tolist() == [255, 0, 0]
    res = invoke("validate", bad, "--max-negative-z", "0.1", "--max-low-z", "0.1")
    assert res.exit_code == 0, res.output


def test_cli_with_mesh(tmp_path, baked, mesh):
    mp = write_image(tmp_path / "baked.png", baked)
    mfile = tmp_path / "m.glb"
    write_mesh(mfile, mesh)
    res = invoke("validate", mp, "--mesh", mfile)
    assert res.exit_code == 0, res.output
    assert "seams" in res.output and "gutter" in res.output


def test_cli_chain_validates_the_map_just_written(tmp_path):
    h, _ = height_map(64)
    hp = write_image(tmp_path / "h.png", quantise(h, 16)[..., None])
    res = invoke("--json", "height2normal", hp, "-o", tmp_path / "n.png", "--strength", "20",
                 "validate")
    assert res.exit_code == 0, res.output
    steps = json.loads(res.output)["steps"]
    assert steps[1]["step"] == "validate" and steps[1]["passed"]
    assert steps[1]["input"] == str(tmp_path / "n.png")
    res = invoke("height2normal", hp, "-o", tmp_path / "d.png", "--strength", "20",
                 "--convention", "directx", "validate")
    assert res.exit_code == 0, res.output  # the chain knows the map is directx


def test_cli_chain_uses_the_chain_mesh_and_its_frames(tmp_path, baked, mesh):
    mp = write_image(tmp_path / "baked.png", baked)
    obj = tmp_path / "m.obj"
    write_mesh(obj, mesh)
    res = invoke("--json", "tangents", obj, "validate", mp)
    assert res.exit_code == 0, res.output
    step = json.loads(res.output)["steps"][1]
    assert step["mesh"] == str(obj)
    names = {c["name"]: c for c in step["checks"]}
    assert names["seams"]["status"] == "pass" and not names["frames"]["detail"]["computed"]


def test_cli_half_float_exr_passes(tmp_path):
    h, _ = height_map(64)
    hp = write_image(tmp_path / "h.png", quantise(h, 16)[..., None])
    res = invoke("height2normal", hp, "-o", tmp_path / "n.exr", "--strength", "20",
                 "validate", tmp_path / "n.exr")
    assert res.exit_code == 0, res.output
    assert "16-bit float" in res.output


def test_cli_unreadable_input_is_exit_3(tmp_path):
    junk = tmp_path / "junk.png"
    junk.write_bytes(b"not a png")
    res = run_nmbake("validate", junk)
    assert res.returncode == 3 and res.stderr.count("\n") == 1 and "junk.png" in res.stderr
    res = run_nmbake("validate", tmp_path / "missing.png")
    assert res.returncode == 3
    res = run_nmbake("validate")
    assert res.returncode == 3 and "no normal map" in res.stderr


# --- real maps shipped with public samples, and good bakes ------------------------------------

BEVY_MIRROR = Path("/work/.mirror/bevyengine+bevy/repo")
# Maps engines ship, with the convention the curl test (and, checked by hand, a least-squares
# integration of their slopes) finds them in: bevy's two clearcoat textures hold DirectX green.
REAL_MAPS = {
    "assets/models/FlightHelmet/FlightHelmet_Materials_GlassPlasticMat_Normal.png": "opengl",
    "assets/models/FlightHelmet/FlightHelmet_Materials_LeatherPartsMat_Normal.png": "opengl",
    "assets/models/FlightHelmet/FlightHelmet_Materials_LensesMat_Normal.png": "opengl",
    "assets/models/FlightHelmet/FlightHelmet_Materials_MetalPartsMat_Normal.png": "opengl",
    "assets/models/FlightHelmet/FlightHelmet_Materials_RubberWoodMat_Normal.png": "opengl",
    "assets/textures/parallax_example/cube_normal.png": "opengl",
    "assets/textures/water_normals.png": "opengl",
    "assets/textures/BlueNoise-Normal.png": "directx",
    "assets/textures/ScratchedGold-Normal.png": "directx",
}


def real_map(path: str, tmp_path: Path) -> Path:
    """The map from $NMBAKE_TEST_MAPS (by file name) or the bevy mirror; skip where absent."""
    folder = os.environ.get("NMBAKE_TEST_MAPS")
    if folder and (Path(folder) / Path(path).name).is_file():
        return Path(folder) / Path(path).name
    if not BEVY_MIRROR.is_dir():
        pytest.skip(f"{Path(path).name}: set NMBAKE_TEST_MAPS to a folder holding it, or fetch "
                    "bevyengine/bevy (absent here)")
    out = tmp_path / Path(path).name
    with out.open("wb") as f:
        res = subprocess.run(["git", "--git-dir", str(BEVY_MIRROR), "show", f"HEAD:{path}"],
                             stdout=f, stderr=subprocess.DEVNULL)
    if res.returncode != 0:
        pytest.skip(f"{path} is not in {BEVY_MIRROR}")
    return out


@pytest.mark.parametrize("path", REAL_MAPS, ids=lambda p: Path(p).stem)
def test_shipped_maps_pass(path, tmp_path):
    px, info = read_image(real_map(path, tmp_path))
    conv = REAL_MAPS[path]
    rep = validate_map(px, bits=info.bits, options=ValidateOptions(convention=conv))
    assert rep.passed, (rep.failed, rep.diagnosis)
    for name in ("decode", "channel_order", "tangent_space", "negative_z"):
        assert rep.check(name).status == "pass", name
    if conv == "directx":  # read as glTF says, they fail exactly on the convention
        assert check(px, bits=info.bits).failed == ["green_convention"]


def test_shipped_maps_fail_the_strict_limits(tmp_path):
    # resized maps: |n| strays up to 10% (p99) from 1, which shaders renormalise; strict fails
    path = "assets/models/FlightHelmet/FlightHelmet_Materials_LeatherPartsMat_Normal.png"
    px, info = read_image(real_map(path, tmp_path))
    rep = check(px, bits=info.bits)
    assert rep.passed and "unit_length" in rep.warned
    assert "unit_length" in check(px, bits=info.bits, strict=True).failed


@pytest.mark.parametrize("space", ["tangent", "object"])
def test_good_bakes_pass_in_their_space_and_fail_in_the_other(space):
    low, maps = sphere_bakes(amplitude=0.03, bits=8)
    rep = mesh_check(maps[space], low, space=space)
    assert rep.passed and rep.warned == [], (rep.failed, rep.warned)
    other = "object" if space == "tangent" else "tangent"
    wrong = mesh_check(maps[space], low, space=other)
    assert not wrong.passed
    expected = "mesh_normals" if other == "object" else "tangent_space"
    assert wrong.diagnosis.startswith(expected + ":"), wrong.diagnosis


def test_object_space_checks():
    low, maps = sphere_bakes(amplitude=0.03, bits=8)
    rep = check(maps["object"], space="object")
    names = [c.name for c in rep.checks]
    assert rep.passed and "tangent_space" not in names and "green_convention" not in names
    assert "object_space" in names and "decode" in names and "unit_length" in names
    mesh_rep = mesh_check(maps["object"], low, space="object")
    assert mesh_rep.check("mesh_normals").detail["median_deg"] < 10  # bumps of a few degrees
    # a tangent-space map handed over as object space looks like one: a warning
    assert "object_space" in check(wave_normal_map(64), space="object").warned


def test_seam_score_is_bounded_on_a_real_bake(shared_dir, tmp_path):
    # The bundled crate: the old score read -1.8e7 here (a rate divided by a 3D distance
    # near 0); the score is now a mean of clipped angles, 0..180.
    low, high = REPO / "samples" / "crate_low.obj", REPO / "samples" / "crate_high.ply"
    if not low.is_file() or not high.is_file():
        pytest.skip("samples/crate_low.obj or crate_high.ply is absent")
    from nmbake.bake import BakeOptions, bake_normals
    from nmbake.io.meshes import read_mesh
    from nmbake.tangents import mesh_with_tangents

    lo, _ = mesh_with_tangents(read_mesh(low))
    hi = read_mesh(high)
    for size in (64, 256):
        res = bake_normals(lo, hi, options=BakeOptions(width=size, height=size))
        rep = mesh_check(encode_normals(res.normals, bits=8), lo)
        seams = rep.check("seams")
        assert 0 <= seams.value <= 180 and 0 <= seams.detail["max"] <= 180, seams
        assert rep.passed, (size, rep.failed, rep.diagnosis)
    # At 256 the crate's rim is several texels wide, so the seams show no excess turn; at 64
    # it turns within the samples' spacing, which can only warn.
    assert seams.status == "pass", seams


def test_seam_score_range_on_the_two_chart_patch(baked, mesh):
    good = mesh_check(baked, mesh).check("seams")
    flipped = mesh_check(baked, mesh.replace(
        tangents=mesh.tangents * np.array([1, 1, 1, -1], np.float32))).check("seams")
    assert 0 <= good.value < 5 < 20 < flipped.value <= 180
    assert good.detail["max"] <= 180 and flipped.status == "fail"


def test_cli_space_from_the_chain_and_from_the_option(tmp_path):
    from nmbake.cli.validate import run_validate
    from nmbake.pipeline import Asset, NormalMap

    low, maps = sphere_bakes(amplitude=0.03, bits=8)
    asset = Asset(mesh=low, normal_map=NormalMap(pixels=maps["object"], bits=8,
                                                 space="object"))
    out = run_validate(asset, None, None, convention=None, signed=False, heatmap_path=None,
                       thresholds={})
    rep = out.reports[-1]
    assert rep["passed"] and rep["space"] == "object", rep["diagnosis"]
    as_tangent = run_validate(asset.replace(normal_map=NormalMap(pixels=maps["object"],
                                                                 bits=8)),
                              None, None, convention=None, signed=False, heatmap_path=None,
                              thresholds={})
    assert not as_tangent.reports[-1]["passed"]
    mp = write_image(tmp_path / "object_n.png", maps["object"])
    assert invoke("validate", mp).exit_code == 1
    res = invoke("validate", mp, "--space", "object")
    assert res.exit_code == 0 and "object space" in res.output, res.output


def test_cli_reads_the_mesh_in_world_space_and_reports_the_read(tmp_path, baked, mesh):
    mp = write_image(tmp_path / "baked.png", baked)
    glb = tmp_path / "m.glb"
    write_mesh(glb, mesh)
    res = invoke("--json", "validate", mp, "--mesh", glb)
    assert res.exit_code == 0, res.output
    step = json.loads(res.output)["steps"][0]
    assert step["read"]["bytes"] == glb.stat().st_size and step["read"]["seconds"] >= 0


def test_cli_strict_and_warnings(tmp_path, gl8, truth):
    px = truncated(gl8, truth)[0]
    mp = write_image(tmp_path / "trunc.png", px)
    res = invoke("validate", mp)
    assert res.exit_code == 0 and "with warnings (unit_length, rounding)" in res.output
    assert "WARN" in res.output
    res = invoke("validate", mp, "--strict")
    assert res.exit_code == 1 and "rounding" in res.output


def test_cli_chain_bake_object_space_then_validate(tmp_path):
    # the chain's map carries its space: an object-space bake gets the object-space checks
    from nmbake.analytic import bumpy_sphere
    from nmbake.mesh import make_mesh

    low, _ = sphere_bakes(amplitude=0.03, bits=8)
    hp, ht, hn = bumpy_sphere(4, amplitude=0.03)
    write_mesh(tmp_path / "low.obj", low)
    write_mesh(tmp_path / "high.ply", make_mesh(hp, ht, normals=hn))
    res = invoke("--json", "bake", "--high", tmp_path / "high.ply", "--low",
                 tmp_path / "low.obj", "-o", tmp_path / "n.png", "--size", "64", "--bits", "8",
                 "--space", "object", "validate")
    assert res.exit_code == 0, res.output
    step = json.loads(res.output)["steps"][-1]
    assert step["space"] == "object" and step["passed"], step["diagnosis"]
    assert "mesh_normals" in [c["name"] for c in step["checks"]]


def test_every_limit_of_validate_options_is_a_command_line_option():
    import dataclasses

    from nmbake.cli.validate import THRESHOLDS, validate_command

    limits = {f.name for f in dataclasses.fields(ValidateOptions)
              if f.name.startswith(("max_", "fail_", "min_")) or f.name in (
                  "length_tolerance", "low_z")}
    assert limits <= set(THRESHOLDS), limits - set(THRESHOLDS)
    flags = {o for p in validate_command.params for o in getattr(p, "opts", [])}
    assert {f"--{name.replace('_', '-')}" for name in THRESHOLDS} <= flags


def test_texture_limits_change_the_verdict(tmp_path):
    from click.testing import CliRunner

    from nmbake.cli import cli
    from nmbake.io.images import write_image

    src = write_image(tmp_path / "n.png", wave_normal_map(64))
    out = tmp_path / "n.dds"
    run = CliRunner().invoke
    assert run(cli, ["encode", str(src), "-o", str(out)]).exit_code == 0
    assert run(cli, ["validate", str(out), "--against", str(src)]).exit_code == 0
    tight = ["--max-compression-deg", "0", "--fail-compression-deg", "0.001",
             "--max-mip-deg", "0", "--fail-mip-deg", "0.001"]  # BC5 is lossy: above these
    res = run(cli, ["validate", str(out), "--against", str(src), *tight])
    assert res.exit_code == 1 and "compression" in res.output and "mips" in res.output


@pytest.mark.parametrize("layout", ["contiguous", "bgr view", "transposed"])
def test_map_data_rows_are_the_boolean_selection_whatever_the_layout(layout):
    # v and codes are taken by flat index where rows and columns merge, else by the mask:
    # either way exactly px[valid], in the same order, and mark() hits those texels.
    from nmbake.validate import _map_data, check_format

    px = np.random.default_rng(4).integers(1, 255, (24, 40, 3)).astype(np.uint8)
    px[:, :5] = 0
    px[7, 9] = 0
    px = {"contiguous": px, "bgr view": px[..., ::-1],
          "transposed": px.transpose(1, 0, 2)}[layout]
    o = ValidateOptions()
    m = _map_data(px, check_format(px, False)[1], bits=8, is_float=False,
                  convention="opengl", o=o, mesh=None)
    assert not m.all_valid and m.count == int(m.valid.sum())
    assert np.array_equal(m.codes, px[m.valid])
    assert np.array_equal(m.v, decode_normals(px, bits=8)[m.valid])
    bad = m.v[:, 2] < 0.5
    m.mark(bad, FAIL_Z)
    expect = np.zeros(px.shape[:2], bool)
    expect[m.valid] = bad
    assert np.array_equal(m.failures == FAIL_Z, expect)


def test_srgb_undone_lengths_in_strips_are_the_whole_array_figures():
    # Several strips' worth of vectors: strip by strip, every value is the whole-array one.
    from nmbake.validate import _linear_to_srgb, _srgb_undone_dev

    v = np.random.default_rng(6).uniform(-1, 1, (300_001, 3)).astype(np.float32)
    back = _linear_to_srgb((v * 0.5 + 0.5).astype(np.float64)) * 2 - 1
    whole = np.abs(np.sqrt(np.einsum("ij,ij->i", back, back)) - 1)
    assert np.array_equal(_srgb_undone_dev(v), whole)


@pytest.mark.parametrize("share", [0.0, 0.001, 0.5, 1.0])
def test_first_nonfinite_is_the_first_bad_texel_in_row_order(share):
    from nmbake.encoding import first_nonfinite

    rng = np.random.default_rng(8)
    px = rng.random((37, 53, 3), dtype=np.float32)
    px[rng.random(px.shape) < share] = np.nan
    px[rng.random(px.shape) < share / 4] = -np.inf
    bad = ~np.isfinite(px).all(axis=2)
    rows = np.argwhere(bad)
    want = (int(bad.sum()), tuple(int(k) for k in rows[0]) if len(rows) else None)
    assert first_nonfinite(px) == want
    assert first_nonfinite(px[..., 0])[1] == (tuple(int(k) for k in np.argwhere(
        ~np.isfinite(px[..., 0]))[0]) if not np.isfinite(px[..., 0]).all() else None)


def test_cli_validates_against_the_mesh_where_its_scene_places_it(tmp_path):
    # An object-space map holds the normals as the scene shows them: a patch its node turns
    # upside down (180 degrees about x) takes the turned normals, and the patch's own ones
    # point away from it there.
    from nmbake.cli.validate import run_validate
    from nmbake.pipeline import Asset
    from nmbake.raster import rasterize

    mesh = two_chart_mesh()
    flip = np.diag([1.0, -1.0, -1.0, 1.0])
    placed = mesh.replace(parts=((len(mesh.positions), len(mesh.triangles)),),
                          instances=((0, flip, "flipped"),))
    r = rasterize(mesh.uvs, mesh.triangles, 64, 64)
    own = np.zeros((64 * 64, 3), np.float32)
    own[:, 2] = 1
    own[r.index] = r.interpolate(mesh.normals, mesh.triangles)
    own /= np.linalg.norm(own, axis=1, keepdims=True)
    rows = {}
    for name, n in {"own": own, "world": own * np.float32([1, -1, -1])}.items():
        mp = write_image(tmp_path / f"{name}.png", encode_normals(n.reshape(64, 64, 3)))
        out = run_validate(Asset(mesh=placed), mp, None, convention=None, signed=False,
                           heatmap_path=None, thresholds={}, space="object")
        rows[name] = {c["name"]: c for c in out.reports[-1]["checks"]}["mesh_normals"]
    assert rows["world"]["status"] == "pass" and rows["world"]["value"] == 0
    assert rows["own"]["status"] == "fail" and rows["own"]["value"] > 0.9
