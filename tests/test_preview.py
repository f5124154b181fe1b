"""preview: dot3 lighting, turntable sheets, and the mesh shaded through its frames."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner
from conftest import run_nmbake
from nmfixtures import bake_for_mesh, sphere_bakes, two_chart_mesh, wave_normal_map

from nmbake.cli import cli
from nmbake.encoding import decode_normals, encode_normals
from nmbake.heightmap import NormalOptions, height_to_normal
from nmbake.io.images import read_image, write_image
from nmbake.io.meshes import write_mesh
from nmbake.preview import (
    DEFAULT_ALBEDO,
    contact_sheet,
    dot3,
    render_mesh,
    render_mesh_lights,
    turntable,
    turntable_lights,
)


def dome(size=64, convention="opengl"):
    rows, cols = np.mgrid[0:size, 0:size] + 0.5
    h = np.exp(-((rows - size / 2) ** 2 + (cols - size / 2) ** 2) / (2 * (size / 6) ** 2))
    px, _ = height_to_normal(h.astype(np.float32),
                             options=NormalOptions(strength=size / 4, convention=convention,
                                                 bits=8))
    return px


def test_dot3_is_albedo_times_the_cosine():
    n = np.zeros((2, 2, 3), np.float32)
    n[..., 2] = 1
    assert np.allclose(dot3(n, light=(0, 0, 1), albedo=1.0), 1)
    assert np.allclose(dot3(n, light=(0, 0, -1), albedo=1.0), 0)
    assert np.allclose(dot3(n, light=(1, 0, 1), albedo=0.5), 0.5 / np.sqrt(2), atol=1e-6)
    assert np.allclose(dot3(n), DEFAULT_ALBEDO / np.sqrt(3), atol=1e-6)  # (-1, 1, 1)
    colour = np.zeros((2, 2, 3), np.float32)
    colour[..., 0] = 1
    assert np.allclose(dot3(n, light=(0, 0, 1), albedo=colour)[..., 1:], 0)


def test_default_light_comes_from_the_upper_left():
    lit = dot3(decode_normals(dome(), bits=8)).mean(axis=2)
    upper_left, lower_right = lit[16:28, 16:28].mean(), lit[36:48, 36:48].mean()
    assert upper_left > lower_right + 0.2


def test_directx_map_lit_as_directx_looks_the_same():
    gl = decode_normals(dome(), bits=8)
    dx = decode_normals(dome(convention="directx"), bits=8, convention="directx")
    assert np.abs(dot3(gl) - dot3(dx)).max() < 0.02


def test_turntable_sheet():
    n = decode_normals(wave_normal_map(32), bits=8)
    lights = turntable_lights(4)
    assert len(lights) == 4 and np.allclose(np.linalg.norm(lights, axis=1), 1)
    sheet = turntable(n, 4)
    assert sheet.shape == (2 * 32 + 2, 2 * 32 + 2, 3)
    assert not np.allclose(sheet[:32, :32], sheet[:32, 34:])
    assert contact_sheet([sheet[:5, :5]] * 3).shape == (12, 12, 3)  # 2 x 2, one empty
    assert contact_sheet([sheet[:5, :5]] * 3, columns=3).shape == (5, 19, 3)


def seam_jump(img, mask_cols):
    """Mean brightness step across the seam line of the rendered patch."""
    g = img.mean(axis=2)
    return float(np.abs(np.diff(g, axis=1))[:, mask_cols].mean())


@pytest.fixture(scope="module")
def mesh_and_map():
    m = two_chart_mesh()
    return m, bake_for_mesh(m, 128, pad=True)


def test_mesh_render_shows_a_seam_only_when_the_frames_disagree(mesh_and_map):
    m, px = mesh_and_map
    n = decode_normals(px, bits=8)
    kw = dict(size=160, up="z", azimuth_deg=0, elevation_deg=90)  # straight down on the patch
    good = render_mesh(m, n, **kw)
    bad = render_mesh(m.replace(tangents=m.tangents * np.array([1, 1, 1, -1], np.float32)),
                      n, **kw)
    assert good.shape == (160, 160, 3)
    covered = (good != good[0, 0]).any(axis=2)
    assert 0.5 < covered.mean() < 0.95  # the patch fills most of the picture
    # The seam at x = 0.5 is the picture's middle column; compare the step across it with
    # the steps nearby.
    mid = slice(78, 81)
    away = slice(60, 70)
    g = good.mean(axis=2)[40:120]
    b = bad.mean(axis=2)[40:120]
    step_good = np.abs(np.diff(g, axis=1))[:, mid].max(axis=1).mean()
    step_near = np.abs(np.diff(g, axis=1))[:, away].max(axis=1).mean()
    step_bad = np.abs(np.diff(b, axis=1))[:, mid].max(axis=1).mean()
    assert step_good < 3 * step_near + 0.01
    assert step_bad > 3 * step_good


def test_mesh_render_without_tangents_computes_them(mesh_and_map):
    m, px = mesh_and_map
    n = decode_normals(px, bits=8)
    a = render_mesh(m, n, size=64, up="z")
    b = render_mesh(m.replace(tangents=None), n, size=64, up="z")
    assert np.abs(a - b).max() < 1e-4


def invoke(*args):
    return CliRunner().invoke(cli, [str(a) for a in args], catch_exceptions=False)


def test_cli_preview(tmp_path):
    src = write_image(tmp_path / "n.png", dome())
    out = tmp_path / "lit.png"
    res = invoke("preview", src, "-o", out)
    assert res.exit_code == 0, res.output
    img, info = read_image(out)
    assert img.shape == (64, 64, 3) and info.bits == 8
    sheet = tmp_path / "sheet.png"
    res = invoke("preview", src, "-o", sheet, "--turntable", "3", "--light", "1,0,1")
    assert res.exit_code == 0, res.output
    assert read_image(sheet)[0].shape == (130, 130, 3)
    albedo = write_image(tmp_path / "a.png", np.full((8, 8, 3), (255, 0, 0), np.uint8))
    res = invoke("preview", src, "-o", out, "--albedo", albedo, "--light", "0,0,1")
    assert res.exit_code == 0, res.output
    img, _ = read_image(out)
    assert (img[..., 1:] == 0).all() and img[..., 0].max() == 255


def map_and_mesh_files(folder, mesh_and_map):
    """The fixture's map and mesh written as baked.png and m.glb in ``folder``."""
    m, px = mesh_and_map
    mfile = folder / "m.glb"
    write_mesh(mfile, m)
    return write_image(folder / "baked.png", px), mfile


def test_cli_preview_with_mesh_and_chain(tmp_path, mesh_and_map):
    mp, mfile = map_and_mesh_files(tmp_path, mesh_and_map)
    out = tmp_path / "mesh.png"
    res = invoke("preview", mp, "-o", out, "--mesh", mfile, "--size", "96", "--up", "z")
    assert res.exit_code == 0, res.output
    assert read_image(out)[0].shape == (96, 96, 3)
    h = write_image(tmp_path / "h.png", (np.arange(64 * 64) % 64).reshape(64, 64, 1)
                    .astype(np.uint8))
    res = invoke("height2normal", h, "-o", tmp_path / "n.png", "preview", "-o",
                 tmp_path / "p.png")
    assert res.exit_code == 0, res.output
    assert (tmp_path / "p.png").exists()


def test_cli_preview_errors(tmp_path):
    src = write_image(tmp_path / "n.png", encode_normals(np.tile([0.0, 0, 1], (4, 4, 1))))
    res = run_nmbake("preview", src, "-o", tmp_path / "o.png", "--light", "1,2")
    assert res.returncode == 2 and "--light" in res.stderr
    res = run_nmbake("preview", src, "-o", tmp_path / "o.png", "--light", "0,0,0")
    assert res.returncode == 2
    res = run_nmbake("preview", tmp_path / "missing.png", "-o", tmp_path / "o.png")
    assert res.returncode == 3 and "missing.png" in res.stderr
    res = run_nmbake("preview", src, "-o", tmp_path / "o.xyz")
    assert res.returncode == 3


def test_cli_preview_of_the_chains_mesh(tmp_path, mesh_and_map):
    mp, mfile = map_and_mesh_files(tmp_path, mesh_and_map)
    by_file = tmp_path / "file.png"
    by_chain = tmp_path / "chain.png"
    res = invoke("preview", mp, "-o", by_file, "--mesh", mfile, "--size", "64", "--up", "z")
    assert res.exit_code == 0, res.output
    res = invoke("tangents", mfile, "-o", tmp_path / "t.glb", "preview", mp, "-o", by_chain,
                 "--chain-mesh", "--size", "64", "--up", "z")
    assert res.exit_code == 0, res.output
    # the same mesh and frames (tangents recomputes what the file holds): the same picture
    a, b = read_image(by_file)[0].astype(int), read_image(by_chain)[0].astype(int)
    assert a.shape == b.shape == (64, 64, 3) and np.abs(a - b).max() <= 1
    assert (a > 0).any()
    res = invoke("preview", mp, "-o", tmp_path / "x.png", "--chain-mesh")
    assert res.exit_code == 3 and "no mesh" in res.output and not (tmp_path / "x.png").exists()
    res = invoke("preview", mp, "-o", tmp_path / "x.png", "--chain-mesh", "--mesh", mfile)
    assert res.exit_code == 2


def test_cli_preview_of_nan_texels_is_exit_3_naming_the_count_and_the_first(tmp_path):
    px = np.full((16, 16, 3), 0.5, np.float32)
    px[..., 2] = 1.0
    px[4, 7] = np.nan
    px[9, 2, 1] = np.inf
    mp = write_image(tmp_path / "nan.exr", px)
    res = run_nmbake("preview", mp, "-o", tmp_path / "lit.png")
    assert res.returncode == 3, res.stderr
    assert res.stderr.count("\n") == 1 and "Traceback" not in res.stderr
    assert "nan.exr" in res.stderr and "2 texel(s)" in res.stderr
    assert "row 4, column 7" in res.stderr
    assert not (tmp_path / "lit.png").exists()


def test_object_space_map_on_its_mesh_looks_like_the_tangent_space_bake():
    # The same high surface baked both ways: shaded through the frames or taken as it is,
    # the pictures agree; read as tangent space, the object-space map does not.
    low, maps = sphere_bakes(amplitude=0.05, bits=16)
    ts = render_mesh(low, decode_normals(maps["tangent"], bits=16), size=96)
    obj = render_mesh(low, decode_normals(maps["object"], bits=16), size=96, space="object")
    wrong = render_mesh(low, decode_normals(maps["object"], bits=16), size=96)
    lit = ts > 0.12
    assert lit.mean() > 0.2
    assert np.abs(ts - obj)[lit].mean() < 0.01
    assert np.abs(ts - wrong)[lit].mean() > 5 * np.abs(ts - obj)[lit].mean()


def test_cli_preview_takes_the_space_from_the_chain_or_the_option(tmp_path):
    from nmbake.cli.preview import run_preview
    from nmbake.pipeline import Asset, NormalMap

    low, maps = sphere_bakes(amplitude=0.05, bits=16)
    asset = Asset(mesh=low, normal_map=NormalMap(pixels=maps["object"], bits=16,
                                                 space="object"))
    out = run_preview(asset, None, tmp_path / "a.png", albedo_path=None, light=None,
                      turntable=None, mesh_path=None, size=64, view=(30, 25), up="y",
                      convention=None, signed=False, chain_mesh=True)
    assert out.reports[-1]["space"] == "object"
    mp = write_image(tmp_path / "obj_n.png", maps["object"])
    glb = tmp_path / "sphere.glb"
    write_mesh(glb, low)
    res = CliRunner().invoke(cli, ["--json", "preview", str(mp), "-o", str(tmp_path / "b.png"),
                                   "--mesh", str(glb), "--space", "object", "--size", "64"])
    assert res.exit_code == 0, res.output
    step = json.loads(res.output)["steps"][0]
    assert step["space"] == "object" and step["read"]["bytes"] == glb.stat().st_size
    a, _ = read_image(tmp_path / "a.png")
    b, _ = read_image(tmp_path / "b.png")
    assert np.abs(a.astype(int) - b.astype(int)).mean() < 2  # chain and file agree


@pytest.mark.parametrize("space", ["tangent", "object"])
def test_mesh_lights_share_the_geometry_and_match_one_light_renders(mesh_and_map, space):
    # Rasterised and shaded once, lit per light: each picture is that light's own render,
    # and the lights differ (nothing of one light's lighting leaks into the next).
    m, px = mesh_and_map
    n = decode_normals(px, bits=8)
    lights = turntable_lights(4)
    kw = dict(size=80, albedo=0.6, up="z", azimuth_deg=20, space=space)
    pictures = render_mesh_lights(m, n, lights, **kw)
    assert len(pictures) == len(lights)
    for lt, pic in zip(lights, pictures, strict=True):
        assert np.array_equal(pic, render_mesh(m, n, light=lt, **kw))
    assert not np.array_equal(pictures[0], pictures[2])
