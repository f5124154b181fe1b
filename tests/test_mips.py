"""Mip chains of normal maps in vector space, and Toksvig roughness: analytic truths."""

from __future__ import annotations

import math

import numpy as np
import pytest

from nmbake.mips import (
    VARIANCE_LIMIT,
    angles_deg,
    box_halve,
    level_sizes,
    mean_lengths,
    mip_chain,
    normalise,
    roughness_mips,
    vmf_variance,
)


def random_unit(h: int, w: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    v = rng.normal(size=(h, w, 3)).astype(np.float32)
    v[..., 2] = np.abs(v[..., 2]) + 0.5
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


@pytest.mark.parametrize("h, w", [(1, 1), (4, 4), (5, 3), (1, 9), (64, 16), (37, 51)])
def test_level_sizes_halve_down_to_one_by_one(h, w):
    sizes = level_sizes(h, w)
    assert sizes[0] == (h, w) and sizes[-1] == (1, 1)
    assert len(sizes) == int(math.floor(math.log2(max(h, w)))) + 1
    for (h0, w0), (h1, w1) in zip(sizes, sizes[1:], strict=False):
        assert (h1, w1) == (max(1, h0 // 2), max(1, w0 // 2))
    chain = mip_chain(random_unit(h, w))
    assert [lv.shape[:2] for lv in chain] == sizes


def test_each_level_is_the_renormalised_mean_of_the_four_above():
    n = random_unit(8, 8, seed=1)
    chain = mip_chain(n)
    for above, level in zip(chain, chain[1:], strict=False):
        for r in range(level.shape[0]):
            for c in range(level.shape[1]):
                m = above[2 * r:2 * r + 2, 2 * c:2 * c + 2].reshape(-1, 3).mean(axis=0)
                np.testing.assert_allclose(level[r, c], m / np.linalg.norm(m), atol=1e-6)
        np.testing.assert_allclose(np.linalg.norm(level, axis=-1), 1, atol=1e-6)


def test_odd_sizes_take_the_last_row_and_column_into_the_last_texel():
    n = random_unit(5, 3, seed=2)
    level1 = mip_chain(n, levels=2)[1]
    assert level1.shape == (2, 1, 3)
    top = n[0:2, 0:3].reshape(-1, 3).mean(axis=0)  # 3 columns: the odd one joins the pair
    bottom = n[2:5, 0:3].reshape(-1, 3).mean(axis=0)  # 3 rows at the odd end
    np.testing.assert_allclose(level1[0, 0], top / np.linalg.norm(top), atol=1e-6)
    np.testing.assert_allclose(level1[1, 0], bottom / np.linalg.norm(bottom), atol=1e-6)


def test_averaging_is_in_vector_space_not_of_encoded_channels():
    # Two normals tilted 60 degrees either way along x: the mean of the vectors is +z exactly;
    # a texel of steep and flat normals leans by the vector mean, not the channel mean.
    t = math.radians(60)
    n = np.float32([[[math.sin(t), 0, math.cos(t)], [-math.sin(t), 0, math.cos(t)]]])
    np.testing.assert_allclose(mip_chain(n)[1][0, 0], [0, 0, 1], atol=1e-6)
    np.testing.assert_allclose(mean_lengths(n)[1][0, 0], math.cos(t), atol=1e-6)


def test_constant_map_is_constant_at_every_level():
    v = np.float32([0.3, -0.2, 0.0])
    v[2] = math.sqrt(1 - 0.13)
    for level in mip_chain(np.tile(v, (12, 20, 1))):
        np.testing.assert_allclose(level, np.broadcast_to(v, level.shape), atol=1e-6)


def test_cancelling_normals_become_plus_z():
    n = np.float32([[[1, 0, 0], [-1, 0, 0]]])
    np.testing.assert_allclose(mip_chain(n)[1][0, 0], [0, 0, 1])
    np.testing.assert_allclose(normalise(np.zeros(3, np.float32)), [0, 0, 1])


def test_box_halve_means_with_odd_edges():
    a = np.arange(15, dtype=np.float32).reshape(3, 5)
    out = box_halve(a)
    assert out.shape == (1, 2)
    np.testing.assert_allclose(out, [[a[:, 0:2].mean(), a[:, 2:5].mean()]], rtol=1e-6)


def test_flat_normals_leave_roughness_as_its_box_mean():
    rng = np.random.default_rng(4)
    rough = rng.uniform(0.1, 0.9, size=(16, 8)).astype(np.float32)
    flat = np.tile(np.float32([0, 0, 1]), (16, 8, 1))
    levels = roughness_mips(rough, flat)
    np.testing.assert_array_equal(levels[0], rough)
    np.testing.assert_allclose(levels[1], box_halve(rough), atol=1e-6)
    np.testing.assert_allclose(levels[-1][0, 0], rough.mean(), atol=1e-5)


def test_spread_normals_add_the_vmf_variance_of_their_mean_length():
    # A 2x2 of normals 20 degrees off +z in four directions: |mean| = cos(20 deg), and the
    # added variance is 3 * 0.25 / kappa with kappa = (3r - r^3) / (1 - r^2) (Godot's rule).
    t = math.radians(20)
    s, c = math.sin(t), math.cos(t)
    n = np.float32([[[s, 0, c], [0, s, c]], [[-s, 0, c], [0, -s, c]]])
    rough = np.full((2, 2), 0.3, np.float32)
    r1 = roughness_mips(rough, n)[1][0, 0]
    kappa = (3 * c - c**3) / (1 - c**2)
    expected = math.sqrt(0.3**2 + min(3 * 0.25 / kappa, 0.16))
    assert r1 == pytest.approx(expected, abs=1e-5)
    assert r1 > 0.3


def test_added_variance_is_capped_and_roughness_stays_in_range():
    n = np.float32([[[1, 0, 0], [-1, 0, 0]]])  # the mean has length 0
    r = roughness_mips(np.float32([[0.0, 0.0]]), n)
    assert r[1][0, 0] == pytest.approx(math.sqrt(float(VARIANCE_LIMIT)), abs=1e-6)
    r = roughness_mips(np.float32([[1.0, 1.0]]), n)
    assert r[1][0, 0] == pytest.approx(1.0)


def test_vmf_variance_falls_as_the_mean_lengthens():
    lengths = np.linspace(0.1, 0.999, 50, dtype=np.float32)
    v = vmf_variance(lengths)
    assert (np.diff(v) < 0).all() and vmf_variance(np.float32(1)) == 0


def test_roughness_of_another_size_is_refused():
    with pytest.raises(ValueError, match="normal map is 4 x 4"):
        roughness_mips(np.zeros((2, 2), np.float32), random_unit(4, 4))


def test_angles_are_exact_from_tiny_to_opposite():
    # Unit vectors a known angle apart, in a map taller than one strip (the loop's seams).
    angles = np.float64([0.0, 1e-3, 0.05, 1.0, 45.0, 90.0, 119.0, 121.0, 150.0, 179.9, 180.0])
    theta = np.radians(np.tile(angles, (700, 40, 1)))
    tilt = np.radians(np.linspace(0, 80, 40))[None, :, None]
    a = np.stack([np.sin(tilt) * np.ones_like(theta), np.zeros_like(theta),
                  np.cos(tilt) * np.ones_like(theta)], axis=-1)
    # b: a rotated by theta in the plane of a and +y (y is orthogonal to every a).
    b = np.cos(theta)[..., None] * a + np.sin(theta)[..., None] * np.float64([0, 1, 0])
    got = angles_deg(a.astype(np.float32), b.astype(np.float32), unit=True)
    assert got.shape == theta.shape
    # float32 inputs: 1e-7 of a radian at small angles, a little more near 180 degrees.
    np.testing.assert_allclose(got, np.broadcast_to(angles, got.shape), atol=2e-4)


def test_angles_broadcast_and_renormalise():
    n = random_unit(5, 7, seed=4)
    up = np.float32([0, 0, 3])
    expected = np.degrees(np.arccos(np.clip(n[..., 2], -1, 1)))
    np.testing.assert_allclose(angles_deg(n, up), expected, atol=1e-3)
    assert float(angles_deg(np.float32([1, 0, 0]), np.float32([0, 2, 0]))) == 90.0


def test_normalise_in_place_scales_the_given_array():
    v = random_unit(600, 50, seed=5) * np.float32(3)
    v[0, 0] = 0
    out = normalise(v, inplace=True)
    assert out is v
    np.testing.assert_allclose(np.linalg.norm(v[1:], axis=-1), 1, atol=1e-6)
    assert v[0, 0].tolist() == [0.0, 0.0, 1.0]
    copy = random_unit(4, 4, seed=6) * np.float32(2)
    before = copy.copy()
    normalise(copy)
    assert np.array_equal(copy, before)  # without inplace the input stays as it was


@pytest.mark.parametrize("h, w", [(601, 300), (1201, 99), (2, 3000), (3, 1)])
def test_box_halve_in_strips_is_the_footprint_mean(h, w):
    a = np.random.default_rng(h).normal(size=(h, w, 3)).astype(np.float32)
    got = box_halve(a)
    hh, ww = max(1, h // 2), max(1, w // 2)
    assert got.shape == (hh, ww, 3)
    rows = [range(2 * r, 2 * r + 2) if r < hh - 1 or h % 2 == 0 else range(2 * r, h)
            for r in range(hh)] if h > 1 else [range(1)]
    cols = [range(2 * c, 2 * c + 2) if c < ww - 1 or w % 2 == 0 else range(2 * c, w)
            for c in range(ww)] if w > 1 else [range(1)]
    for r in (0, hh // 2, hh - 1):
        for c in (0, ww // 2, ww - 1):
            block = a[np.ix_(list(rows[r]), list(cols[c]))].reshape(-1, 3)
            np.testing.assert_allclose(got[r, c], block.mean(axis=0), atol=1e-5)
