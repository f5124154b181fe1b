"""height_to_normal against analytic truths: flat, ramps, periodic waves, conventions."""

from __future__ import annotations

import numpy as np
import pytest

from nmbake.analytic import angle_deg, normals_from_gradients, quantise, wave_field
from nmbake.derivatives import KERNELS, gaussian_derivative
from nmbake.encoding import decode_normals, quantisation_bound
from nmbake.errors import InputError, OptionError
from nmbake.heightmap import NormalOptions, height_to_normal, select_height

KERNEL_FILTERS = ["central", "central4", "sobel", "scharr", "prewitt"]
ALL_FILTERS = [*KERNEL_FILTERS, "fft", "auto"]


def run(h, **kw):
    return height_to_normal(h, options=NormalOptions(**kw))


def raw(h, **kw):
    """Float output, raw -1..1 vectors."""
    px, _ = run(h, bits=32, signed=True, **kw)
    return px


@pytest.mark.parametrize("filter_", ALL_FILTERS)
@pytest.mark.parametrize("dtype", [np.uint8, np.uint16, np.float32])
def test_flat_height_is_exactly_the_flat_code(filter_, dtype):
    h = np.full((9, 13), 100, dtype=dtype)
    edges = "wrap" if filter_ == "fft" else "clamp"
    px8, _ = run(h, filter=filter_, bits=8, edges=edges, strength=37.0)
    px16, _ = run(h, filter=filter_, bits=16, edges=edges)
    assert (px8 == np.array([128, 128, 255], np.uint8)).all()
    assert (px16 == np.array([32768, 32768, 65535], np.uint16)).all()


@pytest.mark.parametrize("filter_", KERNEL_FILTERS)
@pytest.mark.parametrize("edges", ["clamp", "mirror"])
def test_every_kernel_has_unit_gain_on_a_ramp(filter_, edges):
    # h = c * col (and c * row): the interior gradient is exactly c for every filter.
    c = 0.01
    cols = np.arange(32, dtype=np.float64)
    hx = np.tile(c * cols, (20, 1)).astype(np.float32)
    n = raw(hx, filter=filter_, edges=edges)
    want = np.array([-c, 0.0, 1.0]) / np.sqrt(1 + c * c)
    inner = n[3:-3, 3:-3]
    assert np.allclose(inner, want, atol=2e-6)
    hy = np.ascontiguousarray(hx[:, :20].T)  # increases downward: dh/drow = c
    n = raw(hy, filter=filter_, edges=edges)
    want = np.array([0.0, c, 1.0]) / np.sqrt(1 + c * c)
    assert np.allclose(n[3:-3, 3:-3], want, atol=2e-6)


def test_kernel_table_gains_are_one():
    for name, k in KERNELS.items():
        if name != "fft":
            assert k.gain() == pytest.approx(1.0, abs=1e-12), name
    for sigma in (0.5, 1.0, 3.0):
        assert gaussian_derivative(sigma).gain() == pytest.approx(1.0, abs=1e-12)


@pytest.mark.parametrize(
    ("filter_", "limit"), [("central4", 0.15), ("fft", 0.02)]
)
def test_accuracy_on_periodic_waves_at_16_bit(filter_, limit):
    # Wavelengths of 8 texels and up, RMS slope 0.5, stored at 16 bit: the bounds.
    h, dcol, drow, strength = wave_field(256, min_wavelength=8, slope=0.5, seed=3)
    truth = normals_from_gradients(strength * dcol, strength * drow)
    n = raw(quantise(h, 16), filter=filter_, edges="wrap", strength=strength)
    rms = np.sqrt((angle_deg(n, truth) ** 2).mean())
    assert rms <= limit, f"{filter_}: RMS {rms:.4f} deg"


def test_filters_rank_as_their_order_says():
    # On smooth float input the 4th-order and spectral derivatives beat the 2-tap one.
    h, dcol, drow, s = wave_field(128, min_wavelength=8, slope=0.5, seed=5)
    truth = normals_from_gradients(s * dcol, s * drow)
    err = {
        f: np.sqrt((angle_deg(raw(h.astype(np.float32), filter=f, edges="wrap", strength=s),
                              truth) ** 2).mean())
        for f in ("central", "central4", "fft")
    }
    assert err["fft"] < err["central4"] < err["central"]


def dome(size=64, dtype=np.uint16):
    r, c = np.mgrid[0:size, 0:size].astype(np.float64)
    m = size / 2 - 0.5
    h = np.exp(-((r - m) ** 2 + (c - m) ** 2) / (2 * (size / 6) ** 2))
    return quantise(h, 16 if dtype == np.uint16 else 8)


def test_opengl_green_is_bright_on_the_upward_facing_half():
    px, _ = run(dome(), bits=8, strength=20.0)
    g = px[..., 1].astype(int)
    size = g.shape[0]
    top, bottom = g[: size // 2 - 2], g[size // 2 + 2 :]
    assert top.mean() > 140 and bottom.mean() < 116
    r = px[..., 0].astype(int)
    assert r[:, size // 2 + 2 :].mean() > 140  # right flank faces +x: red bright


@pytest.mark.parametrize("bits", [8, 16])
def test_directx_differs_from_opengl_only_in_green(bits):
    gl, _ = run(dome(), bits=bits, strength=20.0, convention="opengl")
    dx, _ = run(dome(), bits=bits, strength=20.0, convention="directx")
    m = 2**bits - 1
    assert (gl[..., 0] == dx[..., 0]).all() and (gl[..., 2] == dx[..., 2]).all()
    g_gl, g_dx = gl[..., 1].astype(int), dx[..., 1].astype(int)
    # c -> max - c, except exact ties (n.y * max/2 an integer, e.g. n.y == 0), which round
    # up in both conventions.
    tie = (g_gl == (m + 1) // 2) & (g_dx == (m + 1) // 2)
    assert ((g_dx == m - g_gl) | tie).all()
    assert (g_dx == m - g_gl).mean() > 0.9


@pytest.mark.parametrize("bits", [8, 16])
def test_decoded_normals_are_unit_within_quantisation_bound(bits):
    h, _, _, s = wave_field(128, min_wavelength=4, slope=1.0, seed=1)
    px, _ = run(quantise(h, 16), bits=bits, strength=s)
    n = decode_normals(px, bits=bits)
    err = np.abs(np.linalg.norm(n, axis=-1) - 1)
    assert err.max() <= quantisation_bound(bits)


def test_rounding_not_truncation():
    # a normal whose x code lies just above a half step must round up, never truncate.
    px, _ = run(np.zeros((4, 4), np.uint8), bits=8)
    assert px[0, 0].tolist() == [128, 128, 255]


@pytest.mark.parametrize("filter_", KERNEL_FILTERS)
def test_wrap_output_tiles_exactly(filter_):
    h, _, _, s = wave_field(64, min_wavelength=6, seed=2)
    h16 = quantise(h, 16)
    one, _ = run(h16, filter=filter_, edges="wrap", strength=s, bits=16)
    four, _ = run(np.tile(h16, (2, 2)), filter=filter_, edges="wrap", strength=s, bits=16)
    assert (four == np.tile(one, (2, 2, 1))).all()


def test_wrap_output_tiles_for_fft_within_one_code():
    h, _, _, s = wave_field(64, min_wavelength=6, seed=2)
    h16 = quantise(h, 16)
    one, _ = run(h16, filter="fft", edges="wrap", strength=s, bits=8)
    four, _ = run(np.tile(h16, (2, 2)), filter="fft", edges="wrap", strength=s, bits=8)
    diff = np.abs(four.astype(int) - np.tile(one, (2, 2, 1)).astype(int))
    # same normals; float rounding of two FFT sizes may move a value across a code boundary
    assert diff.max() <= 1 and (diff > 0).mean() < 1e-3


def test_mirror_edges_give_zero_slope_across_the_border():
    h = np.tile(np.linspace(0, 1, 16, dtype=np.float32), (8, 1))
    n = raw(h, filter="central", edges="mirror", strength=5.0)
    assert np.allclose(n[:, 0], [0, 0, 1], atol=1e-7) and np.allclose(n[:, -1], [0, 0, 1])


def test_physical_units_give_the_same_slopes_at_any_resolution():
    # The same surface, 64 and 256 texels across the same 10 world units, 0.5 units of height.
    def sample(size):
        x = (np.arange(size) + 0.5) / size
        h = 0.5 + 0.5 * np.sin(2 * np.pi * x)[None, :] * np.cos(2 * np.pi * x)[:, None]
        return h.astype(np.float32)

    lo = raw(sample(64), filter="fft", edges="wrap", height_range=0.5, texture_size=10.0)
    hi = raw(sample(256), filter="fft", edges="wrap", height_range=0.5, texture_size=10.0)
    # texel i of the 64 map has its centre where texels 4i+1.5 of the 256 map do: compare the
    # analytic normal instead, at each map's own texel centres.
    for n, size in ((lo, 64), (hi, 256)):
        x = (np.arange(size) + 0.5) / size
        # world slope: dh/dx_world = 0.5 * 0.5 * 2 pi cos(.)sin(.) / 10 (x in 0..1 over 10 units)
        k = 0.5 * 0.5 * 2 * np.pi / 10.0
        dcol = k * np.cos(2 * np.pi * x)[None, :] * np.cos(2 * np.pi * x)[:, None]
        drow = -k * np.sin(2 * np.pi * x)[None, :] * np.sin(2 * np.pi * x)[:, None]
        truth = normals_from_gradients(dcol, drow)
        assert angle_deg(n, truth).max() < 1e-3


def test_min_z_clamps_tilt_and_counts_it():
    h, _, _, s = wave_field(64, min_wavelength=6, slope=2.0, seed=4)
    px, rep = run(h.astype(np.float32), strength=s, min_z=0.8, bits=32, signed=True)
    assert rep["clipped_min_z"] > 0
    assert px[..., 2].min() >= 0.8 - 1e-6
    np.testing.assert_allclose(np.linalg.norm(px, axis=-1), 1, atol=1e-5)
    free, rep0 = run(h.astype(np.float32), strength=s, bits=32, signed=True)
    assert rep0["clipped_min_z"] == 0
    keep = free[..., 2] >= 0.8
    assert np.array_equal(free[keep], px[keep])


def test_invert_and_flip_x_negate_components():
    h, _, _, s = wave_field(32, seed=6)
    h = h.astype(np.float32)
    base = raw(h, strength=s)
    inv = raw(1 - h, strength=s)
    np.testing.assert_allclose(raw(h, strength=s, invert=True), inv, atol=1e-6)
    np.testing.assert_allclose(inv[..., :2], -base[..., :2], atol=1e-6)
    fx = raw(h, strength=s, flip_x=True)
    np.testing.assert_allclose(fx[..., 0], -base[..., 0], atol=1e-7)
    np.testing.assert_array_equal(fx[..., 1:], base[..., 1:])


def test_strength_zero_is_flat_and_negative_strength_inverts():
    h, _, _, s = wave_field(32, seed=6)
    h = h.astype(np.float32)
    assert (run(h, strength=0.0, bits=8)[0] == [128, 128, 255]).all()
    np.testing.assert_allclose(raw(h, strength=-s), raw(h, strength=s, invert=True), atol=1e-6)


def test_result_does_not_depend_on_threads_or_strips():
    h, _, _, s = wave_field(96, seed=8)
    h16 = quantise(h, 16)
    ref, _ = run(h16, strength=s, threads=1, strip_rows=96)
    for threads, rows, cols in ((2, 7, 0), (2, 32, 0), (1, 5, 13), (2, 16, 40)):
        got, _ = run(h16, strength=s, threads=threads, strip_rows=rows, tile_cols=cols)
        assert np.array_equal(got, ref), (threads, rows, cols)


def test_dither_is_deterministic_and_within_one_code():
    h, _, _, s = wave_field(64, seed=9)
    h16 = quantise(h, 16)
    plain, _ = run(h16, strength=s, bits=8)
    d1, _ = run(h16, strength=s, bits=8, dither=True, threads=1)
    d2, _ = run(h16, strength=s, bits=8, dither=True, threads=2, strip_rows=5)
    assert np.array_equal(d1, d2)
    assert np.abs(d1.astype(int) - plain.astype(int)).max() <= 1
    assert (d1 != plain).any()


def test_dither_removes_the_rounding_bias_on_average():
    # A constant tilt whose x code falls at .3 of a step: rounding is always 0.3 steps off,
    # the dithered mean lands on it.
    t = 0.1
    h = np.tile(np.arange(256, dtype=np.float32) * t, (256, 1))
    n_true = -t / np.sqrt(1 + t * t)
    plain, _ = run(h, filter="central", bits=8, strength=1.0)
    dith, _ = run(h, filter="central", bits=8, strength=1.0, dither=True)
    code_true = (n_true * 0.5 + 0.5) * 255
    err_plain = abs(plain[2:-2, 2:-2, 0].mean() - code_true)
    err_dith = abs(dith[2:-2, 2:-2, 0].mean() - code_true)
    assert err_dith < 0.02 < err_plain


def test_scales_band_has_unit_gain_and_weights_keep_strength():
    c = 0.02
    h = np.tile(c * np.arange(80, dtype=np.float32), (80, 1))
    n = raw(h, scales=((1.0, 1.0), (2.0, 0.5), (4.0, 0.25)))
    want = np.array([-c, 0, 1]) / np.sqrt(1 + c * c)
    assert np.allclose(n[20:-20, 20:-20], want, atol=2e-6)


def test_scales_smooth_fine_detail():
    rng = np.random.default_rng(0)
    noise = rng.random((64, 64)).astype(np.float32)
    fine = raw(noise, strength=1.0, filter="central")
    coarse = raw(noise, strength=1.0, scales=((4.0, 1.0),))
    assert coarse[..., 2].mean() > fine[..., 2].mean()  # less tilt from noise


def test_auto_picks_by_input_depth_and_edges():
    z8 = np.zeros((8, 8), np.uint8)
    z16 = np.zeros((8, 8), np.uint16)
    assert run(z8)[1]["filter"] == "sobel"
    assert run(z16)[1]["filter"] == "central4"
    assert run(z16, edges="wrap", bits=16)[1]["filter"] == "fft"
    assert run(z16, edges="wrap", bits=8)[1]["filter"] == "central4"


def test_report_records_decisions():
    h, _, _, s = wave_field(64, seed=1)
    _, rep = run(quantise(h, 16), strength=s, bits=8)
    for key in ("filter", "strength", "convention", "bits", "edges", "max_tilt_deg",
                "mean_tilt_deg", "clipped_min_z"):
        assert key in rep
    assert 0 < rep["mean_tilt_deg"] < rep["max_tilt_deg"] < 90


def test_compat_gimp_truncates_and_keeps_its_gains_and_signs():
    flat, rep = run(np.zeros((6, 6), np.uint8), compat="gimp")
    assert (flat == [127, 127, 255]).all()  # (uchar)((n + 1) * 127.5)
    assert rep["convention"] == "directx"
    # GIMP's Sobel has gain 8: at strength S it equals the 4-sample kernel at 8 S on a ramp.
    ramp = np.tile(np.arange(40, dtype=np.uint8), (40, 1))
    sob, _ = run(ramp, compat="gimp", filter="sobel", strength=0.25)
    cen, _ = run(ramp, compat="gimp", filter="central", strength=2.0)
    assert np.array_equal(sob[2:-2, 2:-2], cen[2:-2, 2:-2])
    # GIMP's green is dark on the upward-facing half of a dome.
    px, _ = run(dome(dtype=np.uint8), compat="gimp", strength=20.0)
    assert px[:30, :, 1].mean() < 110


def test_select_height_channels():
    rgba = np.zeros((4, 4, 4), np.uint8)
    rgba[..., 0], rgba[..., 1], rgba[..., 2], rgba[..., 3] = 10, 20, 30, 40
    assert (select_height(rgba, channel="g") == 20).all()
    assert (select_height(rgba, channel="a") == 40).all()
    luma = select_height(rgba, channel="luma")
    assert luma.dtype == np.float32
    assert np.allclose(luma, (0.2126 * 10 + 0.7152 * 20 + 0.0722 * 30) / 255, atol=1e-6)
    grey_alpha = np.zeros((4, 4, 2), np.uint16)
    grey_alpha[..., 0] = 7
    assert (select_height(grey_alpha) == 7).all()
    with pytest.raises(InputError):
        select_height(np.zeros((4, 4), np.uint8), channel="b")


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_heights_are_rejected(bad):
    h = np.zeros((5, 5), np.float32)
    h[2, 3] = bad
    with pytest.raises(InputError, match="row 2, column 3"):
        run(h)


@pytest.mark.parametrize("shape", [(0, 5), (5, 0), (1, 1)])
def test_degenerate_sizes_are_rejected(shape):
    with pytest.raises(InputError):
        run(np.zeros(shape, np.uint8))


def test_thin_and_odd_images_work():
    for shape in ((1, 9), (9, 1), (3, 7), (17, 2)):
        h = np.arange(np.prod(shape), dtype=np.float32).reshape(shape) * 0.01
        px, _ = run(h, bits=8)
        assert px.shape == (*shape, 3)
        assert (px[..., 2] > 128).all()


def test_option_errors():
    z = np.zeros((8, 8), np.uint16)
    with pytest.raises(OptionError, match="wrap"):
        run(z, filter="fft")
    with pytest.raises(OptionError):
        run(z, height_range=1.0)
    with pytest.raises(OptionError):
        run(z, signed=True, bits=8)
    with pytest.raises(OptionError):
        run(z, min_z=1.5)


def _tilts(px, bits, signed=False):
    """Tilt (degrees) of every texel as written, decoded by DESIGN.md's rule."""
    n = decode_normals(px, bits=bits, signed=signed).astype(np.float64)
    return np.degrees(np.arctan2(np.hypot(n[..., 0], n[..., 1]), n[..., 2]))


TILT_CASES = {"steep": dict(strength=2.0), "flat": dict(strength=0.05),
              "min_z": dict(strength=40.0, min_z=0.3), "dither": dict(strength=3.0, dither=True)}


@pytest.mark.parametrize(("bits", "name"), [(b, n) for b in (8, 16, 32) for n in TILT_CASES
                                            if not (b == 32 and n == "dither")])
def test_report_tilts_describe_the_map_as_written(bits, name):
    # The report's max tilt is the steepest written texel, after --min-z and rounding
    case = TILT_CASES[name]
    h, _, _, s = wave_field(128, seed=2)
    px, rep = run(quantise(h, 16), bits=bits, **{**case, "strength": case["strength"] * s})
    t = _tilts(px, bits)
    assert rep["max_tilt_deg"] == pytest.approx(t.max(), abs=1e-3)
    assert rep["mean_tilt_deg"] == pytest.approx(t[::4, ::4].mean(), abs=1e-3)


def _exact_max_tilt(px, bits):
    """The steepest written texel's tilt (degrees) from the integer codes: ``M n = 2 c - M``
    (M the largest code) is an integer, and the tilt is scale-free, so no decoding rounds."""
    m = 2**bits - 1
    c = px[..., :3].reshape(-1, 3).astype(np.int64) * 2 - m
    r2, z = c[:, 0] ** 2 + c[:, 1] ** 2, c[:, 2]
    return float(np.degrees(np.arctan2(np.sqrt(r2.astype(np.float64)), z).max()))


@pytest.mark.parametrize("bits", [8, 16])
@pytest.mark.parametrize("strength", [0.002, 0.05, 1.0, 400.0])  # near-flat .. past 90 deg
@pytest.mark.parametrize("many", [0.0, 2.0])  # every tile measured in place / by its candidates
def test_max_tilt_is_the_steepest_written_texel_exactly(monkeypatch, bits, strength, many):
    import nmbake.heightmap_strips as strips

    monkeypatch.setattr(strips, "MANY_STEEP", many)
    h, _, _, s = wave_field(96, seed=4)
    px, rep = run(quantise(h, 8), bits=bits, strength=strength * s, strip_rows=16)
    assert rep["max_tilt_deg"] == pytest.approx(_exact_max_tilt(px, bits), abs=1e-9)


def test_min_z_report_gives_the_clamped_tilt_not_the_unclamped_one():
    # --min-z 0.3 clamps every tilt to acos(0.3) = 72.54 degrees (the old report said 90)
    h, _, _, s = wave_field(64, seed=1)
    px, rep = run(quantise(h, 16), strength=400 * s, min_z=0.3, bits=16)
    assert rep["clipped_min_z"] > 0
    assert rep["max_tilt_deg"] == pytest.approx(np.degrees(np.arccos(0.3)), abs=0.01)
    assert decode_normals(px, bits=16)[..., 2].min() >= 0.3 - 1e-4


def test_cli_warns_when_the_output_is_visually_flat(tmp_path):
    from conftest import run_nmbake

    from nmbake.io.images import write_image

    h, _, _, s = wave_field(64, seed=1)
    hp = write_image(tmp_path / "h.png", quantise(h, 16)[..., None])
    res = run_nmbake("height2normal", hp, "-o", tmp_path / "flat.png", "--strength", "0.01")
    assert res.returncode == 0, res.stderr
    line = [x for x in res.stderr.splitlines() if "warning" in x]
    assert len(line) == 1 and "visually flat" in line[0] and "--strength" in line[0]
    res = run_nmbake("height2normal", hp, "-o", tmp_path / "flat2.png", "--height-range",
                     "0.0001", "--texture-size", "1")
    assert "--height-range" in res.stderr and "--texture-size" in res.stderr
    res = run_nmbake("height2normal", hp, "-o", tmp_path / "bumpy.png", "--strength",
                     str(2 * s))
    assert res.returncode == 0 and "warning" not in res.stderr, res.stderr
