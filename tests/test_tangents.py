"""Tangent frames: agreement with the C MikkTSpace reference, invariants, analytic truths."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from nmbake.analytic import torus
from nmbake.mesh import make_mesh
from nmbake.tangents import (
    METHODS,
    compute_corner_frames,
    compute_tangents,
    count_uv_charts,
    mesh_with_tangents,
)

REFERENCE = Path(__file__).resolve().parents[2] / "shared" / "reference" / "mikktspace"
REF_MESHES = ["cube", "cube_flat", "sphere", "mirror_grid", "degenerate_uv", "doomcone",
              "doomcone_smooth", "crangeract", "tangeract", "obliterated", "rancid_geometry"]
MAX_DEG = 0.01  # the bound on the angle to the reference


def reference(name: str) -> dict[str, np.ndarray]:
    path = REFERENCE / f"{name}.npz"
    if not path.exists():
        pytest.skip(f"MikkTSpace reference data absent ({path}): it lives in ../shared")
    with np.load(path) as d:
        return {k: d[k] for k in d.files}


def angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    a = a.astype(np.float64)
    b = b.astype(np.float64)
    return np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=1), (a * b).sum(1)))


def assert_valid_frames(tangents: np.ndarray, normals: np.ndarray) -> None:
    """Unit T, orthogonal to the unit normal within 1e-5, w exactly +-1, all finite."""
    t = tangents[:, :3].astype(np.float64)
    n = normals.astype(np.float64)
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    assert np.isfinite(tangents).all()
    np.testing.assert_allclose(np.linalg.norm(t, axis=1), 1.0, atol=1e-5)
    assert np.abs((t * n).sum(1)).max() < 1e-5
    assert set(np.unique(tangents[:, 3]).tolist()) <= {-1.0, 1.0}


# --------------------------------------------------------------------------------------------
# the C reference


@pytest.mark.parametrize("name", REF_MESHES)
def test_agrees_with_c_reference(name: str) -> None:
    d = reference(name)
    f = len(d["position"])
    frames, _, _ = compute_corner_frames(d["position"].reshape(-1, 3), d["normal"].reshape(-1, 3),
                                         d["uv"].reshape(-1, 2), np.arange(3 * f).reshape(f, 3))
    mine = frames.reshape(-1, 4)
    ref_t = d["tangent"].reshape(-1, 3).astype(np.float64)
    ref_w = d["sign"].reshape(-1)
    p = d["position"].astype(np.float64)
    t = d["uv"].astype(np.float64)
    area3 = np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
    area_uv = ((t[:, 1, 0] - t[:, 0, 0]) * (t[:, 2, 1] - t[:, 0, 1])
               - (t[:, 1, 1] - t[:, 0, 1]) * (t[:, 2, 0] - t[:, 0, 0]))
    n = d["normal"].reshape(-1, 3).astype(np.float64)
    n_len = np.linalg.norm(n, axis=1)
    nu = n / np.where(n_len > 0, n_len, 1)[:, None]
    ref_len = np.linalg.norm(ref_t, axis=1)
    # corners of non-degenerate triangles where the reference has a unit, orthogonal tangent
    compared = (np.repeat((area3 > 0) & (area_uv != 0), 3) & (np.abs(ref_len - 1) < 1e-4)
                & (np.abs((ref_t * nu).sum(1)) < 1e-4) & (n_len > 0))
    assert compared.sum() > 0.3 * len(compared) or name in ("cube", "obliterated")
    ang = angle_deg(mine[compared, :3], ref_t[compared])
    assert ang.max() <= MAX_DEG, f"{name}: max {ang.max():.4f} deg at {ang.argmax()}"
    assert (np.sign(mine[compared, 3]) == np.sign(ref_w[compared])).all()
    # and wherever the reference has no answer, ours is still a valid frame
    assert_valid_frames(mine, np.where(n_len[:, None] > 0, n, [0.0, 0.0, 1.0]))


@pytest.mark.parametrize("name", REF_MESHES)
def test_reference_meshes_give_valid_frames_through_the_reader(name: str) -> None:
    from nmbake.io.meshes import read_mesh

    path = REFERENCE / f"{name}.obj"
    if not path.exists():
        pytest.skip(f"MikkTSpace reference data absent ({path}): it lives in ../shared")
    mesh = read_mesh(path)
    for method in METHODS:
        out, report = mesh_with_tangents(mesh, method=method)
        assert out.tangents is not None and out.normals is not None
        assert_valid_frames(out.tangents, out.normals)
        assert report["vertices_out"] == out.n_vertices >= mesh.n_vertices
        assert out.n_triangles == mesh.n_triangles
        # split copies carry the attributes of the vertex they copy
        np.testing.assert_array_equal(out.positions, mesh.positions[out.source_vertex])
        np.testing.assert_array_equal(out.uvs, mesh.uvs[out.source_vertex])


# --------------------------------------------------------------------------------------------
# analytic cases


def test_planar_quad_identity_uvs() -> None:
    p = [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]]
    n = [[0, 0, 1]] * 4
    uv = [[0, 0], [1, 0], [1, 1], [0, 1]]
    for method in METHODS:
        tang, _, _, rep = compute_tangents(p, n, uv, [[0, 1, 2], [0, 2, 3]], method=method)
        np.testing.assert_allclose(tang, [[1, 0, 0, 1]] * 4, atol=1e-7)
        assert rep["fallback_frames"] == 0 and rep["seams_split"] == 0


def mirrored_strip() -> tuple[np.ndarray, ...]:
    """A 4 x 1 grid in the xy plane with u = |x|: mirrored about x = 0, seam vertices shared."""
    xs = np.arange(-2, 3, dtype=np.float64)
    p = np.array([[x, y, 0.0] for y in (0.0, 1.0) for x in xs])
    uv = np.stack([np.abs(p[:, 0]) / 2, p[:, 1]], 1)
    n = np.tile([0.0, 0.0, 1.0], (len(p), 1))
    tri = []
    for i in range(4):
        a, b, c, d = i, i + 1, i + 6, i + 5
        tri += [[a, b, c], [a, c, d]]
    return p, n, uv, np.array(tri)


def test_sign_flips_across_a_mirror_seam() -> None:
    p, n, uv, tri = mirrored_strip()
    tang, src, new_tri, rep = compute_tangents(p, n, uv, tri)
    assert rep["mirrored_triangles"] == 4
    # the two seam vertices (x = 0) are split: one copy per side
    assert rep["seams_split"] == 2 and len(tang) == len(p) + 2
    corner_x = p[src[new_tri], 0].mean(axis=1)  # triangle centre x
    for f in range(len(tri)):
        t = tang[new_tri[f]]
        if corner_x[f] > 0:  # u grows with x: T = +x, w = +1
            np.testing.assert_allclose(t, [[1, 0, 0, 1]] * 3, atol=1e-6)
        else:  # u grows with -x and v with y: T = -x, w = -1
            np.testing.assert_allclose(t, [[-1, 0, 0, -1]] * 3, atol=1e-6)


def test_lengyel_does_not_split_and_cancels_at_the_seam() -> None:
    p, n, uv, tri = mirrored_strip()
    tang, _, _, rep = compute_tangents(p, n, uv, tri, method="lengyel")
    assert rep["seams_split"] == 0
    assert_valid_frames(tang, n)


def test_torus_converges_to_analytic_dpdu() -> None:
    errors = []
    for n in (16, 32, 64, 128):
        p, nrm, uv, tri, dpdu, interior = torus(n, n // 2)
        tang, src, _, rep = compute_tangents(p, nrm, uv, tri)
        assert_valid_frames(tang, nrm[src])
        assert (tang[:, 3] == 1).all() and rep["fallback_frames"] == 0
        err = angle_deg(tang[:, :3], dpdu[src])
        inner = interior[src]
        errors.append(err[inner].max())
        # at the u seam a vertex sees one side only: off by at most half its widest segment
        # (1.3 / n of a turn, see torus())
        assert err[~inner].max() <= 0.65 * 360.0 / n + 1e-3
    # inside, the error shrinks at least linearly with the edge length
    ratios = np.array(errors[:-1]) / np.array(errors[1:])
    assert (ratios > 1.8).all(), errors
    assert errors[-1] < 0.5


def test_reordering_triangles_changes_nothing() -> None:
    p, nrm, uv, tri, _, _ = torus(24, 12)
    frames, _, _ = compute_corner_frames(p, nrm, uv, tri)
    perm = np.random.default_rng(1).permutation(len(tri))
    frames2, _, _ = compute_corner_frames(p, nrm, uv, tri[perm])
    np.testing.assert_allclose(frames2, frames[perm], atol=1e-6)
    # and rotating the corners of each triangle
    frames3, _, _ = compute_corner_frames(p, nrm, uv, np.roll(tri, 1, axis=1))
    np.testing.assert_allclose(frames3, np.roll(frames, 1, axis=1), atol=1e-6)


def test_reordering_reference_mesh() -> None:
    d = reference("tangeract")
    f = len(d["position"])
    perm = np.random.default_rng(2).permutation(f)
    args = (d["position"].reshape(-1, 3), d["normal"].reshape(-1, 3), d["uv"].reshape(-1, 2))
    frames, _, _ = compute_corner_frames(*args, np.arange(3 * f).reshape(f, 3))
    frames2, _, _ = compute_corner_frames(*args, np.arange(3 * f).reshape(f, 3)[perm])
    np.testing.assert_allclose(frames2, frames[perm], atol=2e-6)


def test_degenerate_cases_fall_back_to_valid_frames() -> None:
    p = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0],  # sliver: collinear positions
                  [0, 0, 1], [1, 0, 1], [0, 1, 1],  # zero uv area
                  [0, 0, 2], [0, 0, 2], [1, 0, 2],  # two equal positions
                  [0, 0, 3], [1, 0, 3], [0, 1, 3]], dtype=np.float64)  # normal parallel to T
    n = np.tile([0.0, 0.0, 1.0], (12, 1))
    n[9:] = [1.0, 0.0, 0.0]
    uv = np.array([[0, 0], [1, 0], [0, 1],
                   [0.5, 0.5], [0.5, 0.5], [0.5, 0.5],
                   [0, 0], [1, 0], [0, 1],
                   [0, 0], [1, 0], [0, 1]], dtype=np.float64)
    tri = np.arange(12).reshape(4, 3)
    for method in METHODS:
        tang, src, _, rep = compute_tangents(p, n, uv, tri, method=method)
        assert_valid_frames(tang, n[src])
        assert rep["fallback_frames"] > 0
        assert rep["degenerate_triangles"] >= 3


def test_uv_chart_count() -> None:
    p, nrm, uv, tri, _, _ = torus(8, 4)
    assert count_uv_charts(p, uv, tri) == 1
    two = np.concatenate([tri, tri + len(p)])
    assert count_uv_charts(np.concatenate([p, p + 10]), np.concatenate([uv, uv]), two) == 2


def test_mesh_with_tangents_parts_are_separate() -> None:
    p, nrm, uv, tri, _, _ = torus(8, 4)
    one = make_mesh(p, tri, normals=nrm, uvs=uv)
    two = make_mesh(np.concatenate([p, p]), np.concatenate([tri, tri + len(p)]),
                    normals=np.concatenate([nrm, nrm]), uvs=np.concatenate([uv, uv]),
                    parts=((len(p), len(tri)), (len(p), len(tri))))
    a, _ = mesh_with_tangents(one)
    b, rep = mesh_with_tangents(two)
    assert rep["parts"] == 2 and b.parts == ((a.n_vertices, a.n_triangles),) * 2
    np.testing.assert_array_equal(b.tangents, np.concatenate([a.tangents, a.tangents]))


# --------------------------------------------------------------------------------------------
# random meshes


@st.composite
def random_mesh(draw: st.DrawFn) -> tuple[np.ndarray, ...]:
    nv = draw(st.integers(3, 12))
    nf = draw(st.integers(1, 16))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    grid = draw(st.booleans())  # coarse values make exact coincidences and zero areas likely
    p = rng.integers(-2, 3, (nv, 3)).astype(np.float64) if grid else rng.normal(size=(nv, 3))
    uv = rng.integers(0, 3, (nv, 2)) / 2.0 if grid else rng.random((nv, 2))
    n = rng.normal(size=(nv, 3))
    n[np.linalg.norm(n, axis=1) < 1e-3] = [0.0, 0.0, 1.0]
    tri = rng.integers(0, nv, (nf, 3))
    return p, n, uv, tri


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(random_mesh(), st.sampled_from(METHODS))
def test_random_meshes_always_give_valid_frames(mesh: tuple[np.ndarray, ...], method: str) -> None:
    p, n, uv, tri = mesh
    tang, src, new_tri, rep = compute_tangents(p, n, uv, tri, method=method)
    assert_valid_frames(tang, n[src])
    assert new_tri.shape == tri.shape
    np.testing.assert_array_equal(src[new_tri], tri)  # split copies stand for the same vertex
    assert rep["vertices_out"] == len(tang) == len(p) + rep["seams_split"]
