"""nmbake unwrap: atlas validity (rasterised), exact size and padding, mesh kept, failures."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
import trimesh
from conftest import run_nmbake
from scipy import ndimage

from nmbake.io.meshes import read_mesh, write_mesh
from nmbake.mesh import make_mesh
from nmbake.unwrap import UnwrapOptions, clean, distortion, unwrap, unwrap_mesh

FAULT_ENV = "NMBAKE_TEST_XATLAS_FAULT"


# --- meshes ------------------------------------------------------------------------------------

def sphere(sub: int = 3) -> trimesh.Trimesh:
    return trimesh.creation.icosphere(subdivisions=sub)


def hard_box(offset: tuple[float, float, float] = (0, 0, 0), size: float = 1.0
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A cube with flat faces: 24 vertices, per-corner normals (4 per face)."""
    pos, tri, nrm = [], [], []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            n = np.zeros(3)
            n[axis] = sign
            u = np.zeros(3)
            u[(axis + 1) % 3] = 1
            v = np.cross(n, u)
            c = n * 0.5
            base = len(pos)
            for du, dv in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                pos.append((c + 0.5 * du * u + 0.5 * dv * v) * size + offset)
                nrm.append(n)
            tri += [[base, base + 1, base + 2], [base, base + 2, base + 3]]
    return (np.array(pos, dtype=np.float32), np.array(tri, dtype=np.int64),
            np.array(nrm, dtype=np.float32))


def scene() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A sphere and three flat-shaded boxes of different sizes: many charts, hard edges."""
    s = sphere(2)
    parts = [(s.vertices.astype(np.float32), s.faces.astype(np.int64),
              s.vertex_normals.astype(np.float32))]
    for i, size in enumerate((0.5, 1.0, 0.3)):
        parts.append(hard_box((3.0 + 2 * i, 0, 0), size))
    pos, tri, nrm, base = [], [], [], 0
    for p, t, n in parts:
        pos.append(p)
        tri.append(t + base)
        nrm.append(n)
        base += len(p)
    return np.concatenate(pos), np.concatenate(tri), np.concatenate(nrm)


# --- checks by rasterising ---------------------------------------------------------------------

def coverage_counts(uvs: np.ndarray, tri: np.ndarray, n: int) -> np.ndarray:
    """How many triangles contain each of n x n sample points (strictly inside)."""
    counts = np.zeros((n, n), dtype=np.int32)
    t = uvs[tri].astype(np.float64) * n
    for a, b, c in t:
        lo = np.floor(np.minimum(np.minimum(a, b), c)).astype(int).clip(0, n - 1)
        hi = np.ceil(np.maximum(np.maximum(a, b), c)).astype(int).clip(0, n)
        xs, ys = np.meshgrid(np.arange(lo[0], hi[0]) + 0.5, np.arange(lo[1], hi[1]) + 0.5)
        area = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
        if area == 0:
            continue
        s = np.sign(area)
        eps = 1e-9 * abs(area)
        inside = np.ones(xs.shape, dtype=bool)
        for p, q in ((a, b), (b, c), (c, a)):
            e = s * ((q[0] - p[0]) * (ys - p[1]) - (q[1] - p[1]) * (xs - p[0]))
            inside &= e > eps
        counts[ys[inside].astype(int), xs[inside].astype(int)] += 1
    return counts


def chart_labels(n_vertices: int, tri: np.ndarray) -> np.ndarray:
    """Chart id per face: faces linked by shared output vertices."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    a = np.concatenate([tri[:, 0], tri[:, 1]])
    b = np.concatenate([tri[:, 1], tri[:, 2]])
    g = coo_matrix((np.ones(len(a)), (a, b)), shape=(n_vertices, n_vertices))
    return connected_components(g, directed=False)[1][tri[:, 0]]


def footprint(uvs: np.ndarray, tri: np.ndarray, res: int) -> np.ndarray:
    """Texel -> chart id (-1 empty) by conservative rasterisation: every texel a triangle touches.

    A texel that two charts touch is -2.
    """
    labels = chart_labels(len(uvs), tri)
    image = np.full((res, res), -1, dtype=np.int64)
    t = uvs[tri].astype(np.float64) * res
    for f, (a, b, c) in enumerate(t):
        lo = np.floor(np.minimum(np.minimum(a, b), c)).astype(int).clip(0, res - 1)
        hi = np.floor(np.maximum(np.maximum(a, b), c)).astype(int).clip(0, res - 1)
        xs, ys = np.meshgrid(np.arange(lo[0], hi[0] + 1), np.arange(lo[1], hi[1] + 1))
        touch = np.ones(xs.shape, dtype=bool)
        area = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
        s = 1.0 if area >= 0 else -1.0
        for p, q in ((a, b), (b, c), (c, a)):
            # Separating axis: the edge's outward normal; the square's most inward corner.
            nx, ny = s * (q[1] - p[1]), -s * (q[0] - p[0])
            cx = np.where(nx > 0, xs, xs + 1)
            cy = np.where(ny > 0, ys, ys + 1)
            touch &= nx * (cx - p[0]) + ny * (cy - p[1]) <= 1e-9
        cur = image[ys[touch], xs[touch]]
        new = np.where((cur == -1) | (cur == labels[f]), labels[f], -2)
        image[ys[touch], xs[touch]] = new
    return image


def min_gap(image: np.ndarray, padding: int) -> bool:
    """True when no two charts' texels are closer than padding + 1 (Chebyshev)."""
    size = 2 * padding + 1
    big = int(image.max()) + 1  # (a huge cval is passed through float and overflows)
    hi = ndimage.maximum_filter(image, size=size, mode="constant", cval=-1)
    lo = ndimage.minimum_filter(np.where(image < 0, big, image), size=size, mode="constant",
                                cval=big)
    occ = image >= 0
    return bool((image != -2).all() and (hi[occ] == image[occ]).all()
                and (lo[occ] == image[occ]).all())


# --- the atlas ---------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def scene_atlas():
    pos, tri, nrm = scene()
    opts = UnwrapOptions(resolution=256, padding=3)
    return pos, tri, nrm, opts, unwrap(pos, tri, nrm, options=opts)


def test_uvs_in_unit_square_and_resolution_exact(scene_atlas):
    *_, opts, res = scene_atlas
    assert res.uvs.dtype == np.float32
    assert (res.uvs >= 0).all() and (res.uvs <= 1).all()
    r = res.report
    assert (r["atlas_width"], r["atlas_height"]) == (256, 256)
    assert r["padding"] == 3
    # One atlas, and it is filled: the search found a scale close to the largest that fits.
    assert r["utilization"] > 0.3
    assert r["charts"] >= 4 * 6 and r["charts"] == len(np.unique(chart_labels(
        len(res.uvs), res.triangles)))


def test_no_two_triangles_overlap(scene_atlas):
    *_, res = scene_atlas
    counts = coverage_counts(res.uvs, res.triangles, 1024)
    assert counts.max() == 1
    assert counts.sum() > 0.2 * counts.size


def test_padding_between_charts(scene_atlas):
    *_, opts, res = scene_atlas
    image = footprint(res.uvs, res.triangles, opts.resolution)
    assert min_gap(image, opts.padding)
    assert not min_gap(image, opts.padding + 3)  # the check can fail: charts are packed close


def test_every_input_face_present_with_its_corners(scene_atlas):
    pos, tri, nrm, _, res = scene_atlas
    assert np.array_equal(res.face, np.arange(len(tri)))
    assert np.array_equal(res.vertex[res.triangles], tri)  # same corners, same order


def test_per_corner_normals_unchanged(scene_atlas):
    pos, tri, nrm, _, res = scene_atlas
    out_nrm = nrm[res.vertex]
    assert np.array_equal(out_nrm[res.triangles], nrm[tri])
    assert np.array_equal(pos[res.vertex][res.triangles], pos[tri])


def test_vertex_order_follows_the_input():
    s = sphere(2)
    res = unwrap(s.vertices, s.faces, options=UnwrapOptions(resolution=128, padding=2))
    assert (np.diff(res.vertex) >= 0).all()
    assert np.array_equal(np.unique(res.vertex), np.arange(len(s.vertices)))


def test_charts_keep_the_surface_winding(scene_atlas):
    *_, res = scene_atlas
    assert res.report["mirrored_faces"] == 0


@pytest.mark.parametrize("resolution", [64, 100, 512])
def test_resolution_is_exact_where_xatlas_alone_misses(resolution):
    import xatlas

    s = sphere(3)
    atlas = xatlas.Atlas()
    atlas.add_mesh(s.vertices.astype(np.float32), s.faces.astype(np.uint32))
    po = xatlas.PackOptions()
    po.resolution, po.padding = resolution, 1  # (a gap of 2 texels)
    atlas.generate(xatlas.ChartOptions(), po)
    assert (atlas.width, atlas.height) != (resolution, resolution)
    res = unwrap(s.vertices, s.faces, options=UnwrapOptions(resolution=resolution, padding=2))
    r = res.report
    assert (r["atlas_width"], r["atlas_height"]) == (resolution, resolution)
    image = footprint(res.uvs, res.triangles, resolution)
    assert min_gap(image, 2)
    assert (image >= 0).mean() > 0.3


def test_chunks_are_packed_into_one_atlas():
    s = sphere(3)
    opts = UnwrapOptions(resolution=256, padding=2, chunk_triangles=300)
    res = unwrap(s.vertices, s.faces, options=opts)
    assert res.report["chunks"] == 5
    assert res.report["charts"] >= 5
    assert np.array_equal(res.vertex[res.triangles], s.faces)
    assert coverage_counts(res.uvs, res.triangles, 512).max() == 1
    assert min_gap(footprint(res.uvs, res.triangles, 256), 2)


def test_parts_stay_separate_in_one_atlas():
    pa, ta, na = hard_box()
    pb, tb, nb = hard_box((2, 0, 0))
    pos = np.concatenate([pa, pb])
    tri = np.concatenate([ta, tb + len(pa)])
    nrm = np.concatenate([na, nb])
    res = unwrap(pos, tri, nrm, parts=((24, 12), (24, 12)),
                 options=UnwrapOptions(resolution=64, padding=2))
    (va, fa), (vb, fb) = res.parts
    assert (fa, fb) == (12, 12) and va + vb == len(res.vertex)
    assert (res.vertex[:va] < 24).all() and (res.vertex[va:] >= 24).all()
    assert (res.triangles[:12] < va).all() and (res.triangles[12:] >= va).all()
    assert coverage_counts(res.uvs, res.triangles, 256).max() == 1


@pytest.mark.parametrize("scale, offset", [(1e-6, 0.0), (1e6, 0.0), (1.0, 1e3)])
def test_any_scale_and_place(scale, offset):
    # xatlas alone ignores every face of the 1e-6 sphere (absolute tolerances): it gets the
    # mesh in a unit box, and texels per unit are converted back.
    s = sphere(2)
    pos = (s.vertices * scale + offset).astype(np.float32)
    res = unwrap(pos, s.faces, options=UnwrapOptions(resolution=128, padding=2))
    r = res.report
    assert r["triangles_out"] == 320 and r["area_stretch_mean"] < 1.2
    assert coverage_counts(res.uvs, res.triangles, 256).max() == 1
    fixed = unwrap(pos, s.faces, options=UnwrapOptions(resolution=0, padding=2,
                                                       texels_per_unit=20 / scale))
    assert fixed.report["texels_per_unit"] == pytest.approx(20 / scale)
    assert 16 < fixed.report["atlas_width"] < 128  # a 2-unit sphere at 20 texels per unit


def test_texels_per_unit_given():
    s = sphere(2)
    res = unwrap(s.vertices, s.faces, options=UnwrapOptions(resolution=0, texels_per_unit=20,
                                                            padding=2))
    r = res.report
    assert r["texels_per_unit"] == 20 and r["atlas_width"] > 16 and r["atlas_height"] > 16
    assert (res.uvs >= 0).all() and (res.uvs <= 1).all()


# --- cleaning ----------------------------------------------------------------------------------

def test_clean_removes_only_what_is_invalid():
    s = sphere(2)
    pos = np.concatenate([s.vertices, s.vertices[:5], [[np.nan, 0, 0]]]).astype(np.float32)
    nv = len(s.vertices)
    extra = [
        [nv, nv + 1, nv + 2],   # duplicates of vertices 0, 1, 2: a valid face (a copy of none)
        [0, 0, 1],              # repeated corner
        [0, 1, nv + 1],         # vertex nv+1 is vertex 1: repeated after the merge
        [3, 4, nv + 5],         # touches NaN
    ]
    tri = np.concatenate([s.faces, extra])
    c = clean(pos, tri)
    assert c.removed["duplicate_vertices"] == 3  # nv+0, nv+1, nv+2 used; nv+3, nv+4 unused
    assert c.removed["zero_area_faces"] == 2
    assert c.removed["non_finite_faces"] == 1 and c.removed["non_finite_vertices"] == 1
    assert np.array_equal(c.face, np.r_[np.arange(len(s.faces)), len(s.faces)])
    assert np.allclose(pos[c.vertex][c.triangles], pos[tri[c.face]])


def test_clean_keeps_tiny_but_valid_faces():
    pos = np.array([[0, 0, 0], [1e-3, 0, 0], [0, 1e-3, 0], [100, 0, 0]], dtype=np.float32)
    c = clean(pos, [[0, 1, 2], [0, 3, 1]])
    assert len(c.face) == 1 and c.removed["zero_area_faces"] == 1  # the collinear one only
    c = clean(pos[:3] * 1e-20, [[0, 1, 2]])
    assert len(c.face) == 1  # a small mesh is not degenerate because it is small


def test_split_normals_are_not_merged():
    pos, tri, nrm = hard_box()
    c = clean(pos, tri, nrm)
    assert len(c.vertex) == 24 and c.removed["duplicate_vertices"] == 0
    c = clean(pos, tri)  # without normals the box's corners are duplicates
    assert len(c.vertex) == 8 and c.removed["duplicate_vertices"] == 16


def test_distortion_of_a_stretched_map():
    d = distortion([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]],
                   [[0, 0], [0.5, 0], [0, 1], [0.5, 1]], [[0, 1, 2], [1, 3, 2]])
    assert d["angle_distortion_worst"] == pytest.approx(2.0)
    assert d["area_stretch_mean"] == pytest.approx(1.0)


# --- the command line --------------------------------------------------------------------------

@pytest.fixture
def ply(tmp_path):
    path = tmp_path / "ico.ply"
    sphere(2).export(path)
    return path


def test_cli_writes_and_reports(tmp_path, ply):
    out = tmp_path / "ico.glb"
    res = run_nmbake("--json", "unwrap", ply, "-o", out, "--resolution", "128", "--padding", "2")
    assert res.returncode == 0, res.stderr
    step = json.loads(res.stdout)["steps"][0]
    assert step["atlas_width"] == 128 and step["charts"] >= 1
    for key in ("utilization", "area_stretch_mean", "area_stretch_worst",
                "angle_distortion_mean", "angle_distortion_worst", "removed", "seconds"):
        assert key in step
    mesh = read_mesh(out)
    assert mesh.uvs is not None and mesh.n_triangles == 320
    assert (mesh.uvs >= 0).all() and (mesh.uvs <= 1).all()
    assert coverage_counts(mesh.uvs, mesh.triangles, 256).max() == 1


def test_cli_chain_passes_the_mesh_on(tmp_path, ply):
    out = tmp_path / "t.glb"
    res = run_nmbake("--json", "unwrap", ply, "--resolution", "128", "tangents", "-o", out)
    assert res.returncode == 0, res.stderr
    unwrap_step, tangents_step = json.loads(res.stdout)["steps"]
    assert unwrap_step["output"] is None and tangents_step["uv_charts"] == unwrap_step["charts"]
    assert read_mesh(out).uvs is not None


def test_existing_uvs_are_kept_without_force(tmp_path):
    s = sphere(1)
    uv = (s.vertices[:, :2] * 0.5 + 0.5).astype(np.float32)
    src = tmp_path / "uv.obj"
    write_mesh(src, make_mesh(s.vertices, s.faces, uvs=uv))
    mesh = read_mesh(src)
    same, report = unwrap_mesh(mesh, UnwrapOptions())
    assert same is mesh and report["kept_existing_uvs"]
    out = tmp_path / "out.obj"
    res = run_nmbake("unwrap", src, "-o", out)
    assert res.returncode == 0, res.stderr
    assert "kept" in res.stdout
    assert np.array_equal(read_mesh(out).uvs, mesh.uvs)
    forced = tmp_path / "forced.obj"
    res = run_nmbake("--json", "unwrap", src, "-o", forced, "--force", "--resolution", "64",
                     "--padding", "1")
    assert res.returncode == 0, res.stderr
    assert json.loads(res.stdout)["steps"][0]["replaced_uvs"] is True
    new = read_mesh(forced)
    assert new.n_triangles == mesh.n_triangles and not np.array_equal(new.uvs, mesh.uvs[
        :len(new.uvs)])


def _fails_cleanly(res, out, tmp_path):
    assert res.returncode == 3, (res.stdout, res.stderr)
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("nmbake: error: "), res.stderr
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ico.ply"]  # no partial output


def test_crash_of_xatlas_is_one_error(tmp_path, ply, monkeypatch):
    monkeypatch.setenv(FAULT_ENV, "abort")
    out = tmp_path / "out.glb"
    res = run_nmbake("unwrap", ply, "-o", out)
    _fails_cleanly(res, out, tmp_path)
    assert "crashed (SIGABRT)" in res.stderr


def test_timeout_is_one_error(tmp_path, ply, monkeypatch):
    monkeypatch.setenv(FAULT_ENV, "sleep")
    out = tmp_path / "out.glb"
    res = run_nmbake("unwrap", ply, "-o", out, "--timeout", "1")
    _fails_cleanly(res, out, tmp_path)
    assert "timeout" in res.stderr


def test_charts_that_cannot_fit_are_one_error(tmp_path):
    boxes = trimesh.util.concatenate([trimesh.creation.box().apply_translation((3 * i, 0, 0))
                                      for i in range(40)])
    src = tmp_path / "ico.ply"  # the name _fails_cleanly expects
    boxes.export(src)
    out = tmp_path / "out.obj"
    res = run_nmbake("unwrap", src, "-o", out, "--resolution", "32", "--padding", "6")
    _fails_cleanly(res, out, tmp_path)
    assert "do not fit" in res.stderr


@pytest.fixture(scope="module")
def dense_sphere(tmp_path_factory):
    """A clean 82k-triangle icosphere: neighbouring faces 0.7 degrees apart."""
    path = tmp_path_factory.mktemp("dense") / "ico6.ply"
    sphere(6).export(path)
    return path


def test_a_real_xatlas_crash_is_one_error(dense_sphere, tmp_path):
    # In one piece, xatlas 0.0.11 segfaults on this sphere (3 of 3 runs here).
    out = tmp_path / "out.glb"
    res = run_nmbake("unwrap", dense_sphere, "-o", out, "--chunk-triangles", "0")
    if res.returncode == 0:
        pytest.skip("this xatlas build does not crash on the 82k icosphere")
    assert res.returncode == 3 and "crashed (SIGSEGV)" in res.stderr, res.stderr
    assert len(res.stderr.strip().splitlines()) == 1 and not out.exists()
    assert list(tmp_path.iterdir()) == []


def test_dense_smooth_mesh_is_cut_into_charts(dense_sphere):
    # xatlas merges faces under 0.81 degrees apart into one chart however far they turn; the
    # clusters are cut until no such region bends more than 45 degrees.
    mesh = read_mesh(dense_sphere)
    res = unwrap(mesh.positions, mesh.triangles, mesh.normals,
                 options=UnwrapOptions(resolution=512, padding=2))
    r = res.report
    assert r["chunks"] >= 8 and r["charts"] >= r["chunks"]
    assert r["area_stretch_mean"] < 1.3 and r["area_stretch_worst"] < 4
    assert r["angle_distortion_mean"] < 1.3
    assert np.array_equal(res.vertex[res.triangles], mesh.triangles)


def test_bad_options_are_usage_errors(ply, tmp_path):
    res = run_nmbake("unwrap", ply, "-o", tmp_path / "o.glb", "--resolution", "0")
    assert res.returncode == 2 and "texels-per-unit" in res.stderr


def test_worker_is_not_left_running(ply, tmp_path, monkeypatch):
    import tempfile

    monkeypatch.setenv(FAULT_ENV, "sleep")
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    s = sphere(1)
    with pytest.raises(Exception, match="timeout"):
        unwrap(s.vertices, s.faces, options=UnwrapOptions(timeout=0.5))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ico.ply"]  # job folder removed
    # The killed worker is gone (the code waits for it after the kill, so no zombie either).
    proc = Path("/proc")
    if not proc.is_dir():
        pytest.skip("needs /proc")
    workers = []
    for stat in proc.glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
            cmd = (stat.parent / "cmdline").read_bytes()
        except OSError:
            continue
        if int(fields[1]) == os.getpid() and b"nmbake._xatlas_worker" in cmd:
            workers.append(stat.parent.name)
    assert workers == []
