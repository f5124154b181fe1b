"""UV rasterisation: exact coverage at texel centres, barycentrics, tie-breaks, overlaps."""

from __future__ import annotations

import numpy as np
import pytest
from nmfixtures import grid_atlas

from nmbake.raster import rasterize, texel_coordinates


def centre_uvs(r):
    return np.stack([(r.cols + 0.5) / r.width, 1 - (r.rows + 0.5) / r.height], axis=1)


@pytest.mark.parametrize(("n", "w", "h"), [(1, 4, 4), (7, 64, 64), (12, 96, 80), (30, 33, 57)])
def test_atlas_covers_each_centre_exactly_once(n, w, h):
    uv, tri = grid_atlas(n, seed=n)
    r = rasterize(uv, tri, w, h)
    assert r.coverage.max() == 1
    assert r.n_covered == w * h  # the atlas tiles the unit square: no centre is left out
    assert (np.diff(r.index) > 0).all()


def test_barycentrics_sum_to_one_and_reproduce_the_centre():
    uv, tri = grid_atlas(10, seed=2)
    r = rasterize(uv, tri, 128, 128)
    assert np.allclose(r.bary.sum(axis=1), 1, atol=1e-6)
    assert r.bary.min() >= -1e-6 and r.bary.max() <= 1 + 1e-6
    # interpolating the uvs themselves gives the texel centre (vertices snap to 1/256 texel)
    got = r.interpolate(uv, tri)
    assert np.abs((got - centre_uvs(r)) * 128).max() < 2 / 256


def test_winding_does_not_matter():
    uv, tri = grid_atlas(6, seed=1)
    a = rasterize(uv, tri, 50, 50)
    b = rasterize(uv, tri[:, ::-1], 50, 50)
    assert np.array_equal(a.index, b.index) and np.array_equal(a.triangle, b.triangle)
    assert np.allclose(a.interpolate(uv, tri), b.interpolate(uv, tri[:, ::-1]), atol=1e-6)


def test_coverage_equals_uv_area_within_rounding():
    rng = np.random.default_rng(5)
    W = H = 200
    for _ in range(20):
        uv = rng.uniform(0.05, 0.95, (3, 2))
        r = rasterize(uv, [[0, 1, 2]], W, H)
        xy = texel_coordinates(uv, W, H)
        e = xy[[1, 2, 0]] - xy
        area = abs(e[0, 0] * e[1, 1] - e[0, 1] * e[1, 0]) / 2
        perimeter = np.linalg.norm(e, axis=1).sum()
        assert abs(r.n_covered - area) <= perimeter / 2 + 2


def test_centres_on_a_shared_vertex_and_edges_are_claimed_once():
    # A fan of 8 triangles around the centre of texel (4, 4) of an 8 x 8 map, with spokes
    # through texel centres: every centre on a spoke or the hub belongs to exactly one side.
    hub = np.array([4.5 / 8, 1 - 4.5 / 8])
    ang = np.arange(8) * np.pi / 4
    rim = hub + 0.4 * np.stack([np.cos(ang), np.sin(ang)], axis=1)
    uv = np.vstack([hub, rim])
    tri = [[0, 1 + k, 1 + (k + 1) % 8] for k in range(8)]
    r = rasterize(uv, tri, 8, 8)
    assert r.coverage.max() == 1
    assert r.coverage[4, 4] == 1


def test_overlap_is_counted_and_the_lowest_index_wins():
    uv = [[0, 0], [1, 0], [0, 1]]
    r = rasterize(uv, [[0, 1, 2], [0, 1, 2]], 16, 16)
    assert r.coverage.max() == 2 and (r.triangle == 0).all()
    assert r.n_covered == int((r.coverage > 0).sum())


def test_depth_picks_the_nearest():
    uv = [[0, 0], [1, 0], [0, 1], [0, 0], [1, 0], [0, 1]]
    depth = [5, 5, 5, 1, 1, 1]
    r = rasterize(uv, [[0, 1, 2], [3, 4, 5]], 16, 16, depth=depth)
    assert (r.triangle == 1).all()


def test_degenerate_and_outside():
    uv = [[0.2, 0.2], [0.4, 0.4], [0.6, 0.6], [1.5, 1.5], [2, 1.5], [1.5, 2]]
    r = rasterize(uv, [[0, 1, 2], [3, 4, 5]], 32, 32)
    assert r.n_covered == 0 and r.coverage.max() == 0


def test_images_and_mask():
    uv, tri = grid_atlas(3)
    r = rasterize(uv[:], tri[:9], 20, 20)  # part of the atlas: some gutter
    img = r.triangle_image()
    assert ((img >= 0) == r.mask).all() and (r.mask == (r.coverage > 0)).all()
    assert r.image(r.triangle, fill=-1).tolist() == img.tolist()
