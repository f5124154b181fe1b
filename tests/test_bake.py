"""bake: analytic truth (a bumpy sphere onto a UV sphere), invariants, coverage, CLI."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from conftest import run_nmbake

from nmbake._bake_rays import part_ranges
from nmbake.analytic import (
    angle_deg,
    bumpy_sphere,
    uv_sphere,
)
from nmbake.bake import BakeOptions, bake_normals, sample_points
from nmbake.bench.bake import BUMP_AMPLITUDE, BUMP_FREQUENCY, bake_error_vs_analytic
from nmbake.encoding import encode_normals
from nmbake.errors import InputError, OptionError, StepError
from nmbake.io.images import read_image
from nmbake.io.meshes import write_mesh
from nmbake.mesh import make_mesh
from nmbake.raster import rasterize
from nmbake.tangents import mesh_with_tangents


@pytest.fixture(scope="module")
def spheres():
    p, t, n, uv = uv_sphere(12, 24)
    low, _ = mesh_with_tangents(make_mesh(p, t, normals=n, uvs=uv))
    mirrored_uv = uv.copy()
    mirrored_uv[:, 0] = 1 - mirrored_uv[:, 0]  # every triangle mirrored in UV: w = -1
    low_m, _ = mesh_with_tangents(make_mesh(p, t, normals=n, uvs=mirrored_uv))
    hp, ht, hn = bumpy_sphere(5, amplitude=BUMP_AMPLITUDE, frequency=BUMP_FREQUENCY)
    high = make_mesh(hp, ht, normals=hn)
    return low, low_m, high


@pytest.mark.parametrize("which", ["plain", "mirrored"])
def test_bumpy_sphere_matches_the_analytic_normals(spheres, which):
    low = spheres[0] if which == "plain" else spheres[1]
    high = spheres[2]
    res = bake_normals(low, high, options=BakeOptions(width=256, height=128, padding=0))
    assert res.report["texels_missed"] == 0
    err = bake_error_vs_analytic(low, res)
    angle_deg_mean = float(np.mean(err))
    assert np.isfinite(err).all()
    assert angle_deg_mean < 0.5, angle_deg_mean
    assert float(np.percentile(err, 99)) < 1.0


def test_baking_a_mesh_onto_itself_is_flat(spheres):
    low = spheres[0]
    res = bake_normals(low, low, options=BakeOptions(width=128, height=64))
    n = res.normals[res.covered]
    assert np.abs(n - [0, 0, 1]).max() < 1e-5
    assert (encode_normals(n) == [128, 128, 255]).all()


def test_object_space_is_the_high_normal(spheres):
    low, _, high = spheres
    res = bake_normals(low, low, options=BakeOptions(width=64, height=32, space="object"))
    # baking the sphere onto itself in object space gives its (radial) normals
    r = rasterize(low.uvs, low.triangles, 64, 32)
    want = r.interpolate(low.normals, low.triangles)
    want /= np.linalg.norm(want, axis=1, keepdims=True)
    got = res.normals.reshape(-1, 3)[r.index]
    assert angle_deg(got, want).max() < 0.01


def test_every_touched_texel_gets_a_sample():
    # a sliver chart thinner than a texel: no texel centre lies inside it
    uv = np.array([[0.1, 0.52], [0.9, 0.525], [0.1, 0.53]], np.float32)
    p = np.array([[0, 0, 0], [1, 0, 0], [0, 0.03, 0]], np.float32)
    tri = np.array([[0, 1, 2]])
    assert rasterize(uv, tri, 32, 32).n_covered == 0
    tex, t, bary, _ = sample_points(uv, tri, 32, 32)
    assert len(tex) >= 25  # a run of texels along the sliver
    assert len(np.unique(tex)) == len(tex)
    assert np.allclose(bary.sum(axis=1), 1, atol=1e-6) and (bary >= -1e-6).all()
    low, _ = mesh_with_tangents(make_mesh(p, tri, uvs=uv))
    res = bake_normals(low, low, options=BakeOptions(width=32, height=32, padding=0))
    assert res.covered.sum() == len(tex)


def test_supersamples_and_tie_break_are_deterministic(spheres):
    low, _, high = spheres
    a = bake_normals(low, high, options=BakeOptions(width=64, height=32, samples=4))
    b = bake_normals(low, high, options=BakeOptions(width=64, height=32, samples=4,
                                                   threads=1))
    assert np.array_equal(a.normals, b.normals)
    # one ray per sub-sample inside a triangle (the 2 x 2 grid of a 128 x 64 raster), plus one
    # per texel touched but with no sub-sample inside
    inside = rasterize(low.uvs, low.triangles, 128, 64).n_covered
    assert a.report["rays"] == inside + a.report["texels_conservative"]
    assert a.report["texels_covered"] <= a.report["rays"] <= 4 * a.report["texels_covered"]


def test_padding_fills_outward_without_bleeding(spheres):
    low = spheres[0]
    res = bake_normals(low, low, options=BakeOptions(width=64, height=32, space="object",
                                                    padding=3))
    flat = bake_normals(low, low, options=BakeOptions(width=64, height=32, space="object",
                                                     padding=0))
    gutter = ~flat.covered
    # covered texels unchanged; gutter texels within 3 copy a covered neighbour's value
    assert np.array_equal(res.normals[flat.covered], flat.normals[flat.covered])
    if gutter.any():
        vals = {tuple(v) for v in flat.normals[flat.covered].round(6)}
        filled = res.normals[gutter & (np.abs(res.normals - [0, 0, 1]).sum(-1) > 0)]
        assert all(tuple(v) in vals for v in filled.round(6))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_padding_copies_a_nearest_covered_texel(seed):
    from scipy.ndimage import distance_transform_cdt

    from nmbake.bake import _pad

    rng = np.random.default_rng(seed)
    H, W, reach = 40, 56, 4
    covered = rng.random((H, W)) < 0.02  # scattered charts: many gutter texels between two
    covered[5:9, 30:45] = True
    ids = np.arange(H * W, dtype=np.float32).reshape(H, W)
    img = np.stack([np.where(covered, ids, -1), np.zeros_like(ids), np.ones_like(ids)], -1)
    out = _pad(img.copy(), covered, reach)
    dist = distance_transform_cdt(~covered, metric="chessboard")
    assert np.array_equal(out[covered], img[covered])
    assert (out[(dist > reach)] == img[(dist > reach)]).all()  # beyond the reach: untouched
    fill = ~covered & (dist <= reach)
    src = out[fill][:, 0].astype(np.int64)
    assert covered.reshape(-1)[src].all()  # every filled texel copies a covered texel
    rr, cc = np.nonzero(fill)
    chess = np.maximum(np.abs(rr - src // W), np.abs(cc - src % W))
    assert np.array_equal(chess, dist[fill])  # ... at the least distance: the nearer chart


def test_misses_are_flat_and_counted(spheres):
    low, _, high = spheres
    far = make_mesh(high.positions + np.float32(10), high.triangles, normals=high.normals)
    res = bake_normals(low, far, options=BakeOptions(width=32, height=16, padding=0,
                                                    max_missed=1.0))
    assert res.report["texels_missed"] == res.report["texels_covered"] > 0
    assert res.report["missed_fraction"] == 1.0
    assert (res.normals[res.covered] == [0, 0, 1]).all()


def test_a_bake_that_mostly_missed_is_an_error_naming_the_cause(spheres):
    low, _, high = spheres
    opts = BakeOptions(width=32, height=16, padding=0)
    far = make_mesh(high.positions + np.float32(10), high.triangles, normals=high.normals)
    with pytest.raises(StepError, match="do not overlap") as exc:
        bake_normals(low, far, options=opts, names=("low.glb", "high.obj"))
    msg = str(exc.value)
    assert "low.glb spans (-1, -1, -1)..(1, 1, 1)" in msg and "high.obj (9" in msg
    assert "100% of the" in msg
    cm = make_mesh(high.positions * np.float32(100), high.triangles, normals=high.normals)
    with pytest.raises(StepError, match="factor of ~100"):
        bake_normals(low, cm, options=opts)


def test_a_cage_that_misses_says_what_moves_a_cage(spheres):
    low, _, high = spheres
    inside = low.replace(positions=low.positions * np.float32(0.5))  # rays end at the low
    with pytest.raises(StepError, match="push the --cage out") as exc:  # surface: none hit
        bake_normals(low, high, cage=inside, options=BakeOptions(width=32, height=16))
    assert "--extrusion" not in str(exc.value)
    cage = low.replace(positions=low.positions * np.float32(1.02))
    res = bake_normals(low, high, cage=cage, options=BakeOptions(width=32, height=16,
                                                                 max_rear=0.0))
    assert res.report["projection"] == "cage" and res.report["texels_missed"] > 0
    assert any("push the --cage out" in w for w in res.report["warnings"])


def test_a_y_up_high_mesh_against_a_z_up_low_mesh_is_named(spheres):
    # a real case: Blender's glTF exporter writes Y up, its OBJ from a Z-up script Z up; the
    # boxes overlap, so only their exchanged extents tell the cause
    low, _, high = spheres
    squash = np.float32([1.0, 0.6, 0.3])
    flat_low, _ = mesh_with_tangents(make_mesh(low.positions * squash, low.triangles,
                                               uvs=low.uvs))
    hp = high.positions * squash
    y_up = make_mesh(np.stack([hp[:, 0], hp[:, 2], -hp[:, 1]], axis=1), high.triangles)
    with pytest.raises(StepError, match="axes exchanged"):
        bake_normals(flat_low, y_up, options=BakeOptions(width=32, height=16, padding=0))


def test_a_few_misses_are_a_warning_and_the_limit_is_an_option(spheres):
    low, _, high = spheres
    # the high sphere without its polar caps (|z| > 0.9): the pole rows of the map miss
    keep = np.abs(high.positions[high.triangles][:, :, 2]).max(axis=1) < 0.9
    capless = make_mesh(high.positions, high.triangles[keep], normals=high.normals)
    res = bake_normals(low, capless, options=BakeOptions(width=64, height=32, padding=0))
    frac = res.report["missed_fraction"]
    assert 0.05 < frac < 0.5
    assert frac == pytest.approx(res.missed.sum() / res.covered.sum(), abs=1e-6)
    assert any("missed the high mesh" in w for w in res.report["warnings"])
    whole = bake_normals(low, high, options=BakeOptions(width=64, height=32, padding=0))
    assert whole.report["missed_fraction"] == 0 and whole.report["warnings"] == []
    with pytest.raises(StepError):
        bake_normals(low, capless, options=BakeOptions(width=64, height=32, padding=0,
                                                       max_missed=frac / 2))
    with pytest.raises(OptionError):
        bake_normals(low, high, options=BakeOptions(max_missed=1.5))


@pytest.mark.parametrize("how", ["equal", "zero_area", "outside"])
def test_uvs_that_cover_no_texel_are_an_error(spheres, how):
    low, _, high = spheres
    uv = low.uvs.copy()
    if how == "equal":
        uv[:] = 0.25
    elif how == "zero_area":
        uv[:, 1] = 0.3  # every triangle on one line
    else:
        uv += np.float32(3)
    with pytest.raises(InputError, match="cover no texel") as exc:
        bake_normals(low.replace(uvs=uv), high, options=BakeOptions(width=32, height=16),
                     names=("low.obj", None))
    assert str(exc.value).startswith("low.obj: ") and "unwrap" in str(exc.value)


def test_cli_a_useless_bake_exits_3_and_writes_nothing(tmp_path, spheres):
    low, _, high = spheres
    lo = write_mesh(tmp_path / "low.obj", make_mesh(low.positions, low.triangles,
                                                    normals=low.normals, uvs=low.uvs))
    hi = write_mesh(tmp_path / "high.ply", make_mesh(high.positions + np.float32(10),
                                                     high.triangles, normals=high.normals))
    out = tmp_path / "n.png"
    res = run_nmbake("bake", "--high", hi, "--low", lo, "-o", out, "--size", "32")
    assert res.returncode == 3, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "missed" in lines[0] and "spans" in lines[0]
    assert str(lo) in lines[0] and str(hi) in lines[0]
    assert not out.exists() and not list(tmp_path.glob("*.png"))
    flat = write_mesh(tmp_path / "flat.obj", make_mesh(
        low.positions, low.triangles, normals=low.normals, uvs=np.full_like(low.uvs, 0.5)))
    res = run_nmbake("bake", "--high", hi, "--low", flat, "-o", out, "--size", "32")
    assert res.returncode == 3 and "cover no texel" in res.stderr and str(flat) in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1 and not out.exists()
    # the limit is an option: everything missing then is a (flat) map, with a warning
    res = run_nmbake("--json", "bake", "--high", hi, "--low", lo, "-o", out, "--size", "32",
                     "--max-missed", "1")
    assert res.returncode == 0 and out.exists()
    assert "warning" in res.stderr and "missed" in res.stderr
    import json

    rep = json.loads(res.stdout)["steps"][0]
    assert rep["missed_fraction"] == 1.0 and rep["warnings"]
    assert set(rep["read"]) == {"high", "low"} and rep["read"]["high"]["bytes"] > 0
    for phase in ("read_low", "read_high", "tangents", "rasterise", "bvh", "cast", "shade",
                  "pad", "write"):
        assert rep["phases"][phase] >= 0


def test_bad_options_and_inputs(spheres):
    low, _, high = spheres
    with pytest.raises(OptionError):
        bake_normals(low, high, options=BakeOptions(samples=3))
    no_uv = make_mesh(high.positions, high.triangles)
    with pytest.raises(InputError, match="UVs"):
        bake_normals(no_uv, high)


def test_cli_bake_writes_map_and_miss_mask(tmp_path, spheres):
    low, _, high = spheres
    lo = write_mesh(tmp_path / "low.obj", make_mesh(low.positions, low.triangles,
                                                    normals=low.normals, uvs=low.uvs))
    hi = write_mesh(tmp_path / "high.ply", high)
    out, mask = tmp_path / "n.png", tmp_path / "miss.png"
    res = run_nmbake("bake", "--high", hi, "--low", lo, "-o", out, "--size", "64",
                     "--miss-mask", mask)
    assert res.returncode == 0, res.stderr
    px, info = read_image(out)
    assert info.bits == 16 and px.shape == (64, 64, 3)
    assert (read_image(mask)[0] == 0).all()
    bad = run_nmbake("bake", "--high", tmp_path / "none.ply", "--low", lo, "-o",
                     tmp_path / "x.png")
    assert bad.returncode == 3 and len(bad.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "x.png").exists()


def test_cli_bake_in_a_chain(tmp_path, spheres):
    low, _, high = spheres
    lo = write_mesh(tmp_path / "low.obj", make_mesh(low.positions, low.triangles,
                                                    normals=low.normals, uvs=low.uvs))
    hi = write_mesh(tmp_path / "high.ply", high)
    out = tmp_path / "n.png"
    res = run_nmbake("--json", "tangents", lo, "bake", "--high", hi, "-o", out, "--size", "32",
                     "--bits", "8")
    assert res.returncode == 0, res.stderr
    assert read_image(out)[1].bits == 8


def test_back_faces_are_stepped_through_unless_wanted(spheres):
    low, _, high = spheres
    # a shell between the cage and the surface whose faces point inward (flipped winding)
    p, t, n = bumpy_sphere(3, amplitude=0.0)
    shell = make_mesh(np.concatenate([high.positions, p * np.float32(1.03)]),
                      np.concatenate([high.triangles, t[:, ::-1] + len(high.positions)]),
                      normals=np.concatenate([high.normals, -n]))
    opts = BakeOptions(width=64, height=32, padding=0)
    plain = bake_normals(low, high, options=opts)
    stepped = bake_normals(low, shell, options=opts)
    assert stepped.report["backface_steps"] > 0
    assert np.abs(stepped.normals - plain.normals).max() < 1e-5
    hit_shell = bake_normals(low, shell, options=BakeOptions(width=64, height=32, padding=0,
                                                            backfaces=True))
    assert hit_shell.report["backface_steps"] == 0
    assert np.abs(hit_shell.normals - plain.normals).max() > 0.01


def _wavy(u, v):
    return 0.5 + 0.5 * np.sin(2 * np.pi * 2 * u) * np.sin(2 * np.pi * v)


def _displaced(low, amplitude, k):
    """The low mesh displaced by amplitude * _wavy(uv) along its unit interpolated normals,
    each triangle split into k x k pieces (vertices welded by position)."""
    i, j = np.meshgrid(np.arange(k + 1), np.arange(k + 1), indexing="ij")
    keep = i + j <= k
    b1, b2 = i[keep] / k, j[keep] / k
    bary = np.stack([1 - b1 - b2, b1, b2], 1)
    idx = -np.ones((k + 1, k + 1), int)
    idx[keep] = np.arange(keep.sum())
    sub = []
    for a in range(k):
        for b in range(k - a):
            sub.append([idx[a, b], idx[a + 1, b], idx[a, b + 1]])
            if a + b + 1 < k:
                sub.append([idx[a + 1, b], idx[a + 1, b + 1], idx[a, b + 1]])
    sub = np.array(sub)
    corners = low.triangles
    pos = np.einsum("fkc,vk->fvc", low.positions[corners], bary)
    uvs = np.einsum("fkc,vk->fvc", low.uvs[corners], bary)
    nrm = np.einsum("fkc,vk->fvc", low.normals[corners], bary)
    nrm /= np.linalg.norm(nrm, axis=-1, keepdims=True)
    disp = (pos + amplitude * _wavy(uvs[..., 0], uvs[..., 1])[..., None] * nrm).reshape(-1, 3)
    tris = (sub[None] + len(bary) * np.arange(len(corners))[:, None, None]).reshape(-1, 3)
    _, inv = np.unique(np.round(disp, 6), axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    welded = np.zeros((inv.max() + 1, 3))
    welded[inv] = disp
    return make_mesh(welded, inv[tris])


def test_displacement_normals_match_baking_the_displaced_surface():
    from nmbake.displacement import displacement_normals
    from nmbake.heightmap import NormalOptions, height_gradients

    p, t, n, uv = uv_sphere(8, 16)
    low, _ = mesh_with_tangents(make_mesh(p, t, normals=n, uvs=uv))
    w, h, amp = 128, 64, 0.05
    u = (np.arange(w) + 0.5) / w
    v = 1 - (np.arange(h) + 0.5) / h
    heights = _wavy(u[None, :], v[:, None]).astype(np.float32)
    baked = bake_normals(low, _displaced(low, amp, 16),
                         options=BakeOptions(width=w, height=h, padding=0))
    gx, gy, h01, _ = height_gradients(heights, options=NormalOptions(filter="central4"))
    mine = displacement_normals((gx, gy), h01, low, height_range=amp, padding=0)
    flat_slopes = displacement_normals((gx * 0, gy * 0), h01, low, height_range=amp, padding=0)
    # away from the pole rings, whose UV mapping degenerates at the poles
    mid = baked.covered & mine.covered & ~baked.missed
    mid[:8] = mid[-8:] = False
    err = angle_deg(mine.normals[mid], baked.normals[mid])
    tilt = angle_deg(np.tile([0.0, 0.0, 1.0], (int(mid.sum()), 1)), baked.normals[mid])
    assert tilt.mean() > 3  # the displacement really tilts the map
    assert err.mean() < 0.25, err.mean()
    assert np.percentile(err, 90) < 0.5
    # the slope terms matter: dropping them is far off
    assert angle_deg(flat_slopes.normals[mid], baked.normals[mid]).mean() > 5 * err.mean()


def test_height2normal_with_mesh_cli(tmp_path, spheres):
    from nmbake.io.images import write_image

    low = spheres[0]
    lo = write_mesh(tmp_path / "low.obj", make_mesh(low.positions, low.triangles,
                                                    normals=low.normals, uvs=low.uvs))
    u = (np.arange(64) + 0.5) / 64
    v = 1 - (np.arange(32) + 0.5) / 32
    hm = write_image(tmp_path / "h.png", np.floor(_wavy(u[None, :], v[:, None]) * 65535 + 0.5)
                     .astype(np.uint16)[..., None])
    out = tmp_path / "n.png"
    res = run_nmbake("height2normal", hm, "--mesh", lo, "--height-range", "0.05", "-o", out)
    assert res.returncode == 0, res.stderr
    px, info = read_image(out)
    assert px.shape == (32, 64, 3) and info.bits == 16
    bad = run_nmbake("height2normal", hm, "--mesh", lo, "-o", tmp_path / "m.png")
    assert bad.returncode == 2 and "--height-range" in bad.stderr


def test_a_node_transform_bakes_as_the_moved_vertices(spheres):
    low, _, high = spheres
    shift = np.eye(4)
    shift[:3, 3] = [2.5, -1.0, 0.75]
    moved_high = make_mesh((high.positions.astype(np.float64) + shift[:3, 3]).astype(np.float32),
                           high.triangles, normals=high.normals)
    # the low mesh stored at the origin, placed by its (glTF) node: tangents in its own space
    placed = low.replace(parts=((low.n_vertices, low.n_triangles),),
                         instances=((0, shift, "low"),))
    moved_low = low.replace(positions=(low.positions.astype(np.float64) + shift[:3, 3])
                            .astype(np.float32))
    opts = BakeOptions(width=64, height=32, padding=2)
    a = bake_normals(placed, moved_high, options=opts)
    b = bake_normals(moved_low, moved_high, options=opts)
    assert a.report["texels_missed"] == 0 and a.report["texels_covered"] > 1000
    assert np.array_equal(a.covered, b.covered) and np.array_equal(a.missed, b.missed)
    assert np.abs(a.normals - b.normals).max() < 1e-5
    assert a.report["bbox_low"] == b.report["bbox_low"]
    # without the node the meshes are apart: the bake fails rather than writing a flat map
    with pytest.raises(StepError, match="do not overlap"):
        bake_normals(low, moved_high, options=opts)


def test_a_rotated_node_keeps_the_tangent_space_map(spheres):
    # rotating both meshes (the low one by its node, so its tangents turn with it) leaves a
    # tangent-space map as it was
    low, _, high = spheres
    c, s = np.cos(0.7), np.sin(0.7)
    rot = np.array([[c, 0, s, 0.5], [0, 1, 0, 0], [-s, 0, c, 2.0], [0, 0, 0, 1]])
    turned = make_mesh((high.positions.astype(np.float64) @ rot[:3, :3].T + rot[:3, 3])
                       .astype(np.float32), high.triangles,
                       normals=high.normals.astype(np.float64) @ rot[:3, :3].T)
    placed = low.replace(parts=((low.n_vertices, low.n_triangles),),
                         instances=((0, rot, "low"),))
    opts = BakeOptions(width=64, height=32, padding=0)
    a = bake_normals(placed, turned, options=opts)
    b = bake_normals(low, high, options=opts)
    assert a.report["texels_missed"] == 0 and np.array_equal(a.covered, b.covered)
    assert angle_deg(a.normals[a.covered], b.normals[b.covered]).max() < 0.05


def _quad(x0, x1, z, normal, uv0, uv1):
    """A 2-triangle quad over x0..x1, y 0..1 at height z, with one normal and a UV rectangle
    from uv0 to uv1 (u along x, v along y)."""
    p = np.array([[x0, 0, z], [x1, 0, z], [x1, 1, z], [x0, 1, z]], np.float32)
    uv = np.array([[uv0[0], uv0[1]], [uv1[0], uv0[1]], [uv1[0], uv1[1]], [uv0[0], uv1[1]]],
                  np.float32)
    return p, np.array([[0, 1, 2], [0, 2, 3]]), np.tile(np.float32(normal), (4, 1)), uv


def _parts(quads, names):
    ps, ts, ns, uvs = zip(*quads, strict=True)
    offs = np.cumsum([0] + [len(p) for p in ps])[:-1]
    return make_mesh(np.concatenate(ps), np.concatenate([t + o for t, o in zip(ts, offs,
                                                                              strict=True)]),
                     normals=np.concatenate(ns), uvs=np.concatenate(uvs),
                     parts=tuple((len(p), len(t)) for p, t in zip(ps, ts, strict=True)),
                     part_names=tuple(names))


@pytest.fixture(scope="module")
def crates():
    """Two low crates side by side (A at x 0..1, B at x 2..3, each half of the map); high A
    just above A tilts +20 degrees in x, high B tilts -20 and reaches over A too, nearer to
    A's ray origins than high A: unmatched, A's rays catch B's surface."""
    a, up = np.radians(20), [0, 0, 1]
    plus, minus = [np.sin(a), 0, np.cos(a)], [-np.sin(a), 0, np.cos(a)]
    low, _ = mesh_with_tangents(_parts(
        [_quad(0, 1, 0, up, (0.02, 0.02), (0.48, 0.98)),
         _quad(2, 3, 0, up, (0.52, 0.02), (0.98, 0.98))], ["CrateA_low", "crateB.low"]))
    high = _parts([_quad(-0.5, 1.5, 0.01, plus, (0, 0), (1, 1)),
                   _quad(-0.5, 3.5, 0.03, minus, (0, 0), (1, 1))],
                  ["crateA_high", "crateB_high"])
    return low, high, np.array(plus, np.float32), np.array(minus, np.float32)


@pytest.mark.parametrize("space", ["tangent", "object"])
def test_match_by_name_keeps_each_pair_to_its_own_surface(crates, space):
    low, high, plus, minus = crates
    opts = dict(width=64, height=32, padding=0, extrusion=0.1, space=space)
    left = (np.arange(64) < 32)[None, :]
    plain = bake_normals(low, high, options=BakeOptions(**opts))
    paired = bake_normals(low, high, options=BakeOptions(match="name", batch=50, **opts))
    # flat low quads with tangent +x: tangent space equals object space here
    for res in (plain, paired):
        assert res.report["texels_missed"] == 0
    assert np.abs(plain.normals[plain.covered & left] - minus).max() < 1e-5  # caught by B
    assert np.abs(paired.normals[paired.covered & left] - plus).max() < 1e-5  # its own
    assert np.abs(paired.normals[paired.covered & ~left] - minus).max() < 1e-5
    assert paired.report["pairs"] == 2 and paired.report["unmatched_low_parts"] == []


def test_match_by_name_lists_parts_without_partner(crates):
    low, high, plus, _ = crates
    opts = BakeOptions(width=64, height=32, padding=0, extrusion=0.1, match="name")
    lid = _parts([_quad(-0.5, 1.5, 0.01, plus, (0, 0), (1, 1)),
                  _quad(5, 6, 0.0, [0, 0, 1], (0, 0), (1, 1))], ["crateA", "lid_high"])
    res = bake_normals(low, lid, options=opts)
    assert res.report["unmatched_low_parts"] == ["crateB.low"]
    assert res.report["unmatched_high_parts"] == ["lid_high"]
    assert res.report["texels_unmatched"] > 0 and res.report["texels_missed"] == 0
    assert any("without a partner" in w for w in res.report["warnings"])
    right = res.covered & (np.arange(64) >= 32)[None, :]
    assert (res.normals[right] == [0, 0, 1]).all()  # not baked: flat
    # flat for want of a partner counts as missing: over --max-missed the map is useless
    share = res.report["texels_unmatched"] / res.report["texels_covered"]
    strict = dataclasses.replace(opts, max_missed=share / 2)
    with pytest.raises(StepError, match="without a partner") as flat:
        bake_normals(low, lid, options=strict)
    assert "crateB.low" in str(flat.value)
    other = _parts([_quad(-0.5, 3.5, 0.01, plus, (0, 0), (1, 1))], ["barrel_high"])
    with pytest.raises(InputError, match="no part") as exc:
        bake_normals(low, other, options=opts)
    assert all(n in str(exc.value) for n in ("CrateA_low", "crateB.low", "barrel_high"))


def test_threads_give_the_same_map(spheres):
    low, _, high = spheres
    one = bake_normals(low, high, options=BakeOptions(width=64, height=32, samples=4, batch=97,
                                                     threads=1))
    two = bake_normals(low, high, options=BakeOptions(width=64, height=32, samples=4, batch=97,
                                                     threads=2))
    assert two.report["threads"] == 2 and one.report["threads"] == 1
    assert np.array_equal(one.normals, two.normals) and one.report["rays"] == two.report["rays"]


def _obj_with_parts(path, mesh):
    """An OBJ with one ``o`` per part (names from the mesh), positions, uvs and normals."""
    lines = []
    for (v0, nv, t0, nt), name in zip(part_ranges(mesh), mesh.part_names, strict=True):
        lines.append(f"o {name}")
        lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in mesh.positions[v0:v0 + nv]]
        lines += [f"vt {u:.6f} {v:.6f}" for u, v in mesh.uvs[v0:v0 + nv]]
        lines += [f"vn {x:.6f} {y:.6f} {z:.6f}" for x, y, z in mesh.normals[v0:v0 + nv]]
        for tri in mesh.triangles[t0:t0 + nt] + 1:
            lines.append("f " + " ".join(f"{i}/{i}/{i}" for i in tri))
    path.write_text("\n".join(lines) + "\n")
    return path


def test_cli_match_by_name(tmp_path, crates):
    low, high, plus, minus = crates
    lo = _obj_with_parts(tmp_path / "low.obj", low.replace(tangents=None))
    hi = _obj_with_parts(tmp_path / "high.obj", high)
    out = tmp_path / "n.png"
    args = ("--high", hi, "--low", lo, "-o", out, "--size", "64", "--extrusion", "0.1",
            "--padding", "0", "--bits", "16")
    res = run_nmbake("--json", "bake", *args, "--match", "name")
    assert res.returncode == 0, res.stderr
    import json

    rep = json.loads(res.stdout)["steps"][0]
    assert rep["match"] == "name" and rep["pairs"] == 2
    from nmbake.encoding import decode_normals

    n = decode_normals(read_image(out)[0], bits=16)
    assert np.abs(n[32, 10] - plus).max() < 1e-3 and np.abs(n[32, 50] - minus).max() < 1e-3
    lid = _obj_with_parts(tmp_path / "lid.obj", _parts(
        [_quad(-0.5, 1.5, 0.01, plus, (0, 0), (1, 1))], ["crateA_high"]))
    res = run_nmbake("bake", *args[:1], lid, *args[2:], "--match", "name")
    assert res.returncode == 0, res.stderr  # crateB has no partner: said on the summary line
    assert "unmatched (flat)" in res.stdout and "crateB.low" in res.stderr
    odd = _obj_with_parts(tmp_path / "odd.obj", high.replace(part_names=("x1", "x2")))
    out2 = tmp_path / "m.png"
    res = run_nmbake("bake", "--high", odd, "--low", lo, "-o", out2, "--match", "name")
    assert res.returncode == 3 and not out2.exists()
    assert len(res.stderr.strip().splitlines()) == 1
    assert all(n in res.stderr for n in ("CrateA_low", "crateB.low", "x1", "x2"))


def test_cli_a_gltf_node_transform_is_applied(tmp_path, spheres):
    trimesh = pytest.importorskip("trimesh")
    low, _, high = spheres
    shift = np.array([2.0, -1.0, 0.5])
    scene = trimesh.Scene()
    tm = trimesh.Trimesh(low.positions, low.triangles, vertex_normals=low.normals,
                         visual=trimesh.visual.TextureVisuals(uv=low.uvs), process=False)
    node = np.eye(4)
    node[:3, 3] = shift
    scene.add_geometry(tm, node_name="low", transform=node)
    glb = tmp_path / "low.glb"
    scene.export(glb)
    moved = write_mesh(tmp_path / "moved.obj", make_mesh(
        (low.positions.astype(np.float64) + shift).astype(np.float32), low.triangles,
        normals=low.normals, uvs=low.uvs))
    hi = write_mesh(tmp_path / "high.ply", make_mesh(
        (high.positions.astype(np.float64) + shift).astype(np.float32), high.triangles,
        normals=high.normals))
    maps = []
    for lo, name in ((glb, "a.png"), (moved, "b.png")):
        res = run_nmbake("bake", "--high", hi, "--low", lo, "-o", tmp_path / name,
                         "--size", "64")
        assert res.returncode == 0, res.stderr
        maps.append(read_image(tmp_path / name)[0].astype(np.int64))
    assert np.abs(maps[0] - maps[1]).max() <= 2  # 16-bit codes: rounding apart


@pytest.mark.parametrize("kw", [{}, {"backfaces": True, "samples": 4}, {"space": "object"},
                                {"projection": "hard"}, {"match": "name"}])
def test_embree_called_directly_hits_what_embreex_hits(spheres, kw):
    from nmbake.bake import bake_prepared, prepare_high, prepare_low

    low, _, high = spheres
    p, t, n = bumpy_sphere(3, amplitude=0.0)  # an inward shell: back faces to step through
    shell = make_mesh(np.concatenate([high.positions, p * np.float32(1.03)]),
                      np.concatenate([high.triangles, t[:, ::-1] + len(high.positions)]),
                      normals=np.concatenate([high.normals, -n]))
    opts = BakeOptions(width=64, height=32, padding=0, batch=333, **kw)
    prep = prepare_low(low, options=opts)
    match = opts.match
    direct = prepare_high(shell, match=match)
    assert all(hasattr(s, "intersect") for s in direct.scenes)  # the library loads here
    a = bake_prepared(prep, direct, options=opts)
    b = bake_prepared(prep, prepare_high(shell, match=match, backend="embreex"), options=opts)
    assert a.report["rays"] == b.report["rays"] > a.report["texels_covered"]
    assert np.array_equal(a.normals, b.normals) and np.array_equal(a.missed, b.missed)


@pytest.mark.parametrize("err", [2, 4])  # RTC_ERROR_INVALID_ARGUMENT, _OUT_OF_MEMORY
def test_a_direct_scene_that_fails_falls_back_or_says_memory(spheres, monkeypatch, err):
    from nmbake import _embree
    from nmbake.bake import prepare_high

    _, _, high = spheres
    lib = _embree.library()["lib"]
    monkeypatch.setattr(lib, "rtcGetDeviceError", lambda device: err)
    if err == 4:
        with pytest.raises(InputError, match="does not fit in memory"):
            prepare_high(high)
    else:  # another error: embreex builds the scene
        assert not any(hasattr(s, "intersect") for s in prepare_high(high).scenes)


def test_a_map_buffer_given_in_advance_becomes_the_map(spheres):
    from nmbake.bake import bake_prepared, map_buffer, prepare_high, prepare_low

    low, _, high = spheres
    opts = BakeOptions(width=64, height=32, padding=3)
    prep, surface = prepare_low(low, options=opts), prepare_high(high)
    buf = map_buffer(64, 32)
    a = bake_prepared(prep, surface, options=opts, out=buf)
    b = bake_prepared(prep, surface, options=opts)
    assert np.shares_memory(a.normals, buf) and np.array_equal(a.normals, b.normals)
    with pytest.raises(OptionError):
        bake_prepared(prep, surface, options=opts, out=map_buffer(32, 32))


@pytest.mark.parametrize("bits", [8, 16, 32])
def test_the_map_encoded_in_strips_on_threads_is_the_one_encoding(bits):
    from nmbake.cli.bake import _encode

    rng = np.random.default_rng(1)
    n = rng.normal(size=(300, 70, 3)).astype(np.float32)
    n /= np.linalg.norm(n, axis=2, keepdims=True)
    n[::7, ::5] = [0, 0, 1]
    n[1::9] = [1e-9, -1e-9, 1]  # snapped to exact zeros, as the encoder does
    for convention in ("opengl", "directx"):
        want = encode_normals(n, bits=bits, convention=convention)
        got = _encode(n, bits, convention, rows=32)
        assert got.dtype == want.dtype and np.array_equal(got, want)


def test_cli_bake_writes_engine_textures_through_the_shared_output_path(tmp_path, spheres):
    # -o NAME.dds gives what `encode` makes of the same bake written as float: BC5 with a
    # full mip chain (two routes to one texture: the shared output path, and the command)
    from nmbake.io.textures import read_texture

    low, _, high = spheres
    lo = write_mesh(tmp_path / "low.obj", make_mesh(low.positions, low.triangles,
                                                    normals=low.normals, uvs=low.uvs))
    hi = write_mesh(tmp_path / "high.ply", high)
    exr, dds, ref = tmp_path / "n.exr", tmp_path / "n.dds", tmp_path / "ref.dds"
    for out in (exr, dds):
        res = run_nmbake("bake", "--high", hi, "--low", lo, "-o", out, "--size", "64",
                         "--bits", "32")
        assert res.returncode == 0, res.stderr
    assert run_nmbake("encode", exr, "-o", ref).returncode == 0
    levels, expected = read_texture(dds), read_texture(ref)
    assert [lv.shape[:2] for lv in levels] == [(64 >> k, 64 >> k) for k in range(7)]
    for got, want in zip(levels, expected, strict=True):
        np.testing.assert_allclose(got, want, atol=1e-5)
    # engine flags apply to textures only; an object-space map cannot drop z (BC5)
    bad = run_nmbake("bake", "--high", hi, "--low", lo, "-o", exr, "--format", "bc7")
    assert bad.returncode == 2 and "Traceback" not in bad.stderr
    obj = run_nmbake("bake", "--high", hi, "--low", lo, "-o", tmp_path / "o.dds",
                     "--space", "object", "--size", "32")
    assert obj.returncode == 3 and not (tmp_path / "o.dds").exists()


@pytest.mark.parametrize("order", ["rows", "shuffled"])
def test_object_space_misses_sum_the_low_normals_as_one_float64_pass(order):
    # the fill of texels no ray hit (object space): per texel, its samples' interpolated low
    # normals summed in float64 in sample order and rounded once into the float32 map (numpy's
    # acc += bincount rule), whether the samples come in texel-row order or not (--match name)
    from nmbake import _bake_kernels as k

    rng = np.random.default_rng(3)
    W, H, V, F, S = 37, 11, 50, 40, 2000
    table = rng.normal(size=(V, 6)).astype(np.float32)
    low_tri = rng.integers(0, V, size=(F, 3))
    texel = np.sort(rng.integers(0, W * H, size=S))
    if order == "shuffled":
        texel = rng.permutation(texel)
    tri = rng.integers(0, F, size=S)
    bary = rng.dirichlet([1, 1, 1], size=S).astype(np.float32)
    unhit = rng.random(W * H) < 0.5
    acc = rng.normal(size=(W * H, 3)).astype(np.float32)
    want = acc.copy()
    pick = np.flatnonzero(unhit[texel])
    i0, i1, i2 = low_tri[tri[pick]].T
    w = bary[pick]
    for c in range(3):
        col = table[:, 3 + c]
        nrm = (col[i0] * w[:, 0] + col[i1] * w[:, 1]) + col[i2] * w[:, 2]
        want[:, c] += np.bincount(texel[pick], weights=nrm, minlength=W * H)
    k.fill_unhit(table, low_tri, texel, tri, bary, unhit, W, acc)
    assert np.array_equal(acc, want)


def test_object_space_misses_take_the_low_surface_normal(spheres):
    low, _, high = spheres
    keep = np.abs(high.positions[high.triangles][:, :, 2]).max(axis=1) < 0.9
    capless = make_mesh(high.positions, high.triangles[keep], normals=high.normals)
    for samples in (1, 4):
        res = bake_normals(low, capless, options=BakeOptions(
            width=64, height=32, padding=0, space="object", samples=samples))
        assert res.report["texels_missed"] > 0
        got = res.normals[res.missed]
        # the low sphere's own normal at a missed texel is radial: |z| high near the poles
        assert np.allclose(np.linalg.norm(got, axis=1), 1, atol=1e-6)
        assert (np.abs(got[:, 2]) > 0.85).all()
        # and the warning says what those texels hold, as the map does: not flat
        miss = [w for w in res.report["warnings"] if "missed the high mesh" in w]
        assert miss and "the low surface's own normal" in miss[0] and "flat" not in miss[0]


@pytest.mark.parametrize("threads", [1, 2])
def test_sub_samples_are_splatted_per_batch_in_order(spheres, monkeypatch, threads):
    # with samples > 1 each batch's normals are summed into the map as soon as it is cast, in
    # batch order: only the batches in flight hold per-sample vectors, and each texel still
    # sums its sub-samples in one order, whatever the batch size (texels split across batches)
    import weakref

    from nmbake import _bake_rays

    low, _, high = spheres
    live, most = [], [0]
    cast = _bake_rays._cast_batch

    def counting(*args):
        out = cast(*args)
        live.append(weakref.ref(out[3]))
        most[0] = max(most[0], sum(r() is not None for r in live))
        return out

    whole = bake_normals(low, high, options=BakeOptions(width=64, height=32, samples=4,
                                                       batch=1 << 20, threads=1))
    monkeypatch.setattr(_bake_rays, "_cast_batch", counting)
    split = bake_normals(low, high, options=BakeOptions(width=64, height=32, samples=4,
                                                       batch=61, threads=threads))
    assert len(live) > 100  # many batches
    assert most[0] <= 2 * threads + 1
    assert np.array_equal(whole.normals, split.normals)
    assert whole.report["rays"] == split.report["rays"]


@pytest.mark.parametrize("backend", ["auto", "embreex"])
def test_rays_per_second_time_one_span_per_batch_on_both_paths(spheres, monkeypatch, backend):
    # each batch is timed once, from its rays' set-up to its shaded normals, on both Embree
    # paths: with a clock that ticks once per reading, every batch lasts exactly one tick
    # (embreex's back-face passes are not timed apart)
    import itertools
    import types

    from nmbake import _bake_rays
    from nmbake.bake import bake_prepared, prepare_high, prepare_low

    low, _, high = spheres
    p, t, n = bumpy_sphere(3, amplitude=0.0)  # an inward shell: back faces to step through
    shell = make_mesh(np.concatenate([high.positions, p * np.float32(1.03)]),
                      np.concatenate([high.triangles, t[:, ::-1] + len(high.positions)]),
                      normals=np.concatenate([high.normals, -n]))
    opts = BakeOptions(width=64, height=32, padding=0, batch=333, threads=1)
    prep, surface = prepare_low(low, options=opts), prepare_high(shell, backend=backend)
    batches = sum(-(-len(seg[0]) // opts.batch) for seg in prep.segments)
    ticks = itertools.count()
    monkeypatch.setattr(_bake_rays, "time", types.SimpleNamespace(
        perf_counter=lambda: float(next(ticks))))
    rep = bake_prepared(prep, surface, options=opts).report
    assert rep["backface_steps"] > 0
    assert rep["cast_thread_seconds"] == batches
    assert rep["rays_per_second_per_core"] == rep["rays"] / batches


def _blocking_high(monkeypatch, module, name):
    """Replace ``module.name`` (the high side's work) with one that holds until released;
    returns (started, release, done, state): whether it saw its cancel event set."""
    import threading

    started, release, done, state = (threading.Event(), threading.Event(), threading.Event(),
                                     {})

    def slow(*args, cancel=None, **kw):
        cancel = cancel if cancel is not None else args[-1]
        started.set()
        release.wait(60)
        state["cancelled"] = cancel.is_set()
        done.set()
        raise RuntimeError("the high side was not cancelled")

    monkeypatch.setattr(module, name, slow)
    return started, release, done, state


def test_a_low_side_error_does_not_wait_for_the_high_side(spheres, monkeypatch):
    # the high mesh's BVH (a thread) may take seconds: a low mesh that cannot bake is an error
    # at once, and the thread is told to stop; no wait, whatever the high side still does
    import importlib

    bake_module = importlib.import_module("nmbake.bake")  # nmbake.bake is also the API's bake
    low, _, high = spheres
    started, release, done, state = _blocking_high(monkeypatch, bake_module, "prepare_high")
    flat = low.replace(uvs=np.full_like(low.uvs, 0.5))
    try:
        with pytest.raises(InputError, match="cover no texel"):
            bake_normals(flat, high, options=BakeOptions(width=32, height=16))
        assert started.is_set() and not state  # raised while the high side still ran
    finally:
        release.set()
    assert done.wait(60) and state == {"cancelled": True}
    # a low mesh without UVs is refused before the high side starts
    started.clear()
    with pytest.raises(InputError, match="no UVs"):
        bake_normals(low.replace(uvs=None), high)
    assert not started.is_set()


def test_cli_a_low_side_error_does_not_wait_for_the_high_side(tmp_path, spheres, monkeypatch):
    from click.testing import CliRunner

    import nmbake.cli.bake as cli_bake
    from nmbake.cli import cli

    low, _, high = spheres
    hi = write_mesh(tmp_path / "high.ply", high)
    flat = write_mesh(tmp_path / "flat.obj", make_mesh(
        low.positions, low.triangles, normals=low.normals, uvs=np.full_like(low.uvs, 0.5)))
    out = tmp_path / "n.png"
    started, release, done, state = _blocking_high(monkeypatch, cli_bake, "_load_high")
    try:
        res = CliRunner().invoke(cli, ["bake", "--high", str(hi), "--low", str(flat), "-o",
                                       str(out), "--size", "32"])
        assert started.is_set() and not state
    finally:
        release.set()
    assert res.exit_code == 3 and "cover no texel" in res.output and "Traceback" not in res.output
    assert not out.exists() and not list(tmp_path.glob("*.png*"))
    assert done.wait(60) and state == {"cancelled": True}


@pytest.fixture(scope="module")
def sliver_low():
    """A quad chart and a sliver chart thinner than a texel (near-degenerate UVs), z = 0 up;
    the tangents as a tool wrote them that judged the sliver's UVs degenerate: zero there."""
    quad = np.array([[0, 0.2, 0], [1, 0.2, 0], [1, 1, 0], [0, 1, 0]], np.float32)
    quad_uv = np.array([[0.1, 0.05], [0.9, 0.05], [0.9, 0.45], [0.1, 0.45]], np.float32)
    sliver = np.array([[0, 0, 0], [1, 0, 0], [0, 0.03, 0]], np.float32)
    sliver_uv = np.array([[0.1, 0.52], [0.9, 0.525], [0.1, 0.53]], np.float32)
    p = np.concatenate([quad, sliver])
    tri = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6]])
    n = np.tile(np.float32([0, 0, 1]), (7, 1))
    low, _ = mesh_with_tangents(make_mesh(p, tri, normals=n, uvs=np.concatenate(
        [quad_uv, sliver_uv])))
    tangents = low.tangents.copy()
    tangents[low.triangles[2], :3] = 0
    high_n = np.float32([0.3, 0, 1]) / np.linalg.norm([0.3, 0, 1])
    high = make_mesh(np.array([[-1, -1, 0.01], [2, -1, 0.01], [2, 2, 0.01], [-1, 2, 0.01]],
                              np.float32), np.array([[0, 1, 2], [0, 2, 3]]),
                     normals=np.tile(high_n.astype(np.float32), (4, 1)))
    return low, low.replace(tangents=tangents), high


@pytest.mark.parametrize("samples", [1, 4])
def test_texels_in_singular_frames_are_flat_counted_and_warned(sliver_low, samples):
    own, zeroed, high = sliver_low
    opts = BakeOptions(width=32, height=32, padding=0, samples=samples)
    good = bake_normals(own, high, options=opts)
    bad = bake_normals(zeroed, high, options=opts)
    assert good.report["texels_singular_frame"] == 0 and good.report["warnings"] == []
    assert good.report["texels_missed"] == bad.report["texels_missed"] == 0
    n = bad.report["texels_singular_frame"]
    # the sliver's texels (the top half of the map: v > 0.5) are flat and counted, the quad's
    # keep the tilted high normal, unchanged
    flat = bad.covered & (bad.normals == [0, 0, 1]).all(axis=2)
    assert n == int(flat.sum()) == int(bad.covered[:16].sum()) >= 25
    assert (good.normals[flat][:, 0] > 0.25).all()
    assert np.array_equal(good.normals[16:], bad.normals[16:])
    assert any("singular" in w and f"{n} covered texels" in w for w in bad.report["warnings"])
    # flat for a singular frame counts towards --max-missed, as misses do
    share = n / bad.report["texels_covered"]
    with pytest.raises(StepError, match="singular") as exc:
        bake_normals(zeroed, high, options=dataclasses.replace(opts, max_missed=share / 2))
    assert "nmbake tangents" in str(exc.value)


def test_displacement_counts_texels_in_singular_frames(sliver_low):
    # height2normal --mesh goes through the same frames: texels where the file's tangents are
    # zero come out flat, and the report owns up to them, as bake's does
    from nmbake.displacement import displacement_normals

    own, zeroed, _ = sliver_low
    g = np.zeros((32, 32), np.float32)
    good = displacement_normals((g, g), g, own, height_range=0.1, padding=0)
    bad = displacement_normals((g, g), g, zeroed, height_range=0.1, padding=0)
    assert good.report["texels_singular_frame"] == 0
    assert bad.report["texels_singular_frame"] == int(bad.covered[:16].sum()) > 0
    assert np.array_equal(good.covered, bad.covered)


def test_causes_of_flat_texels_count_together_against_max_missed(crates):
    # crateB has no partner and half of crateA's rays miss its high part: each share alone
    # stays under --max-missed, together they leave most of the covered texels unbaked
    low, _, plus, _ = crates
    half = _parts([_quad(-0.5, 0.5, 0.01, plus, (0, 0), (1, 1))], ["crateA_high"])
    opts = BakeOptions(width=64, height=32, padding=0, extrusion=0.1, match="name",
                       max_missed=1.0)
    res = bake_normals(low, half, options=opts).report
    lonely = res["texels_unmatched"] / res["texels_covered"]
    flat = (res["texels_unmatched"] + res["texels_missed"]) / res["texels_covered"]
    assert res["texels_missed"] > 0 and max(lonely, res["missed_fraction"]) < flat
    limit = (max(lonely, res["missed_fraction"]) + flat) / 2
    with pytest.raises(StepError, match="no normal from the high mesh") as exc:
        bake_normals(low, half, options=dataclasses.replace(opts, max_missed=limit))
    message = str(exc.value)
    assert f"{res['texels_unmatched']} in parts without a partner" in message
    assert f"{res['texels_missed']} missed" in message and "no map written" in message
    # under the combined share the map is written, as before
    ok = bake_normals(low, half, options=dataclasses.replace(opts, max_missed=flat))
    assert ok.report["texels_missed"] == res["texels_missed"]
