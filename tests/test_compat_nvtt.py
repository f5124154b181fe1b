"""``--compat nvtt``: NVIDIA Texture Tools 2.0.x, ``nvcompress -tonormal -rgb -nomips``.

Two kinds of tests. The first group checks properties of the profile that follow from NVTT's
definition (kernel tables, gain, transpose, signs, rounding, the off-centre kernel) without
nvcompress. The second runs nvcompress on generated height maps (skipped when it is not
installed) and compares its DDS output with an independent numpy reference, which must match
bit for bit, and with nmbake's ``height_to_normal(..., compat="nvtt")``.
"""

from __future__ import annotations

import shutil
import struct
import subprocess
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest

from nmbake.compat import NVTT, PROFILES, nvtt_encode, nvtt_heights
from nmbake.heightmap import NormalOptions, height_to_normal

NVCOMPRESS = shutil.which("nvcompress")
needs_nvcompress = pytest.mark.skipif(
    NVCOMPRESS is None,
    reason="nvcompress not found (Debian/Ubuntu: apt-get install libnvtt-bin); "
    "the comparison against NVIDIA Texture Tools is skipped",
)

f32 = np.float32

# NVTT's d/dcol "Sobel" tables (Kernel2::initSobel), written out here independently of
# nmbake.compat, which builds them from a formula.
SOBEL3 = [[-1, 0, 1], [-2, 0, 2], [-1, 0, 1]]
SOBEL5 = [
    [-1, -2, 0, 2, 1],
    [-2, -3, 0, 3, 2],
    [-3, -4, 0, 4, 3],
    [-2, -3, 0, 3, 2],
    [-1, -2, 0, 2, 1],
]
SOBEL7 = [
    [-1, -2, -3, 0, 3, 2, 1],
    [-2, -3, -4, 0, 4, 3, 2],
    [-3, -4, -5, 0, 5, 4, 3],
    [-4, -5, -6, 0, 6, 5, 4],
    [-3, -4, -5, 0, 5, 4, 3],
    [-2, -3, -4, 0, 4, 3, 2],
    [-1, -2, -3, 0, 3, 2, 1],
]
SOBEL9 = [
    [-1, -2, -3, -4, 0, 4, 3, 2, 1],
    [-2, -3, -4, -5, 0, 5, 4, 3, 2],
    [-3, -4, -5, -6, 0, 6, 5, 4, 3],
    [-4, -5, -6, -7, 0, 7, 6, 5, 4],
    [-5, -6, -7, -8, 0, 8, 7, 6, 5],
    [-4, -5, -6, -7, 0, 7, 6, 5, 4],
    [-3, -4, -5, -6, 0, 6, 5, 4, 3],
    [-2, -3, -4, -5, 0, 5, 4, 3, 2],
    [-1, -2, -3, -4, 0, 4, 3, 2, 1],
]
BANDS = (SOBEL3, SOBEL5, SOBEL7, SOBEL9)
# nvtt::InputOptions' default normal filter: small, medium, big, large.
BAND_WEIGHTS = (1.0, 0.5, 0.25, 0.125)


def expected_kernel9() -> np.ndarray:
    """The blended 9x9 d/dcol kernel, built from the tables above in float32."""
    w = np.asarray(BAND_WEIGHTS, f32)
    w = w / f32(w.sum())
    m = np.asarray(SOBEL9, f32) * w[3]
    m[1:8, 1:8] += np.asarray(SOBEL7, f32) * w[2]
    m[2:7, 2:7] += np.asarray(SOBEL5, f32) * w[1]
    m[3:6, 3:6] += np.asarray(SOBEL3, f32) * w[0]
    total = f32(0)
    for v in m.ravel():
        total = f32(total + abs(v))
    return m * (f32(1) / total)


def nvtt_options(**kw: object) -> NormalOptions:
    base: dict[str, object] = {"compat": "nvtt", "bits": 8, "threads": 1}
    base.update(kw)
    return NormalOptions(**base)  # type: ignore[arg-type]


def dome(size: int = 33, sigma: float = 6.0) -> np.ndarray:
    yy, xx = np.mgrid[0:size, 0:size]
    c = size // 2
    h = 255 * np.exp(-((xx - c) ** 2 + (yy - c) ** 2) / (2 * sigma**2))
    return np.round(h).astype(np.uint8)


# --- (a) properties of the profile ----------------------------------------------------------


def test_profile_registered() -> None:
    assert PROFILES["nvtt"] is NVTT
    assert NVTT.kernel("auto") is NVTT.kernel("default")
    with pytest.raises(KeyError, match="nvtt"):
        NVTT.kernel("scharr")


def test_kernel_is_nvtt_blended_sobel_one_texel_off_centre() -> None:
    k = NVTT.kernel("auto")
    m = k.matrix()
    assert not k.separable
    assert m.shape == (11, 11)
    # NVTT 2.0 centres a 9-wide kernel at offset 3 instead of 4: in a centred 11x11 matrix the
    # 9x9 taps sit in the lower-right corner and the first two rows and columns are empty.
    assert not m[:2].any() and not m[:, :2].any()
    np.testing.assert_allclose(m[2:, 2:], expected_kernel9(), rtol=1e-6, atol=0)
    # Normalised by the sum of |w| (Kernel2::normalize).
    assert abs(np.abs(m).sum() - 1.0) < 1e-6


def test_kernel_gain_is_nvtt_normalisation() -> None:
    # Every band has the same sign pattern, so sum |blend| = sum_b u_b A_b and the gain is
    # sum_b u_b G_b / sum_b u_b A_b, with G_b the ramp response and A_b the sum of |w|.
    gains, sums = [], []
    for band in BANDS:
        b = np.asarray(band)
        offsets = np.arange(b.shape[1]) - b.shape[1] // 2
        gains.append(int((b * offsets[None, :]).sum()))
        sums.append(int(np.abs(b).sum()))
    assert gains == [8, 64, 248, 680] and sums == [8, 46, 138, 308]
    u = [Fraction(w) for w in BAND_WEIGHTS]
    gain = sum(a * g for a, g in zip(u, gains, strict=True)) / sum(
        a * s for a, s in zip(u, sums, strict=True)
    )
    assert gain == Fraction(187, 104)
    # The off-centre embedding moves every tap one column right; the rows sum to zero, so the
    # ramp response is unchanged.
    assert abs(NVTT.kernel("auto").gain() - float(gain)) < 1e-6
    assert NVTT.z == 1 / 16
    assert (NVTT.x_sign, NVTT.y_sign, NVTT.convention) == (1.0, 1.0, "opengl")
    assert NVTT.height_weights == (1 / 3, 1 / 3, 1 / 3, 0.0)
    assert NVTT.edges == "clamp"


def test_drow_is_the_transpose() -> None:
    # NVTT's d/drow kernel is the transpose of its d/dcol kernel, and the one-texel shift is
    # along the diagonal, so nmbake's transposed matrix is exactly NVTT's d/drow kernel: a
    # transposed height map gives red and green swapped and transposed, bit for bit.
    m = NVTT.kernel("auto").matrix()
    assert not m.T[:2].any() and not m.T[:, :2].any()
    np.testing.assert_array_equal(m.T[2:, 2:], m[2:, 2:].T)
    rng = np.random.default_rng(7)
    h = rng.random((23, 17), dtype=np.float32)
    a, _ = height_to_normal(h, options=nvtt_options())
    b, _ = height_to_normal(np.ascontiguousarray(h.T), options=nvtt_options())
    np.testing.assert_array_equal(b[..., 0], a[..., 1].T)
    np.testing.assert_array_equal(b[..., 1], a[..., 0].T)


def test_flat_is_127_127_255() -> None:
    # Truncation: int(255 * 0.5) = 127 (nmbake's own encoding rounds to 128).
    px, report = height_to_normal(np.full((8, 8), 90, np.uint8), options=nvtt_options())
    assert (px.reshape(-1, 3) == [127, 127, 255]).all()
    assert report["compat"] == "nvtt" and report["edges"] == "clamp"


def test_dome_signs() -> None:
    # Red = +dh/dcol: bright where the height rises to the right (the dome's left flank),
    # opposite to the textbook -dh/dcol. Green = +dh/drow: bright on the top flank (opengl).
    h = dome()
    px, _ = height_to_normal(h, options=nvtt_options())
    c = h.shape[0] // 2
    red = px[..., 0].astype(int)
    green = px[..., 1].astype(int)
    assert red[c - 1, c - 8] > 160 and red[c - 1, c + 6] < 94
    assert green[c - 8, c - 1] > 160 and green[c + 6, c - 1] < 94
    # directx flips green only.
    dx, _ = height_to_normal(h, options=nvtt_options(convention="directx"))
    assert dx[c - 8, c - 1, 1] < 94
    np.testing.assert_array_equal(dx[..., 0], px[..., 0])


def test_off_centre_by_one_texel() -> None:
    # An impulse at (r, c): the antisymmetric kernel's zero column/row lands on c - 1 / r - 1.
    h = np.zeros((21, 23), np.float32)
    r, c = 10, 11
    h[r, c] = 1.0
    px, _ = height_to_normal(h, options=nvtt_options())
    red, green = px[..., 0].astype(int), px[..., 1].astype(int)
    assert red[r - 1, c - 1] == 127 and green[r - 1, c - 1] == 127
    assert red[r - 1, c - 2] > 127 > red[r - 1, c]
    assert green[r - 2, c - 1] > 127 > green[r, c - 1]
    # The 9x9 support, shifted: nothing beyond 4 texels of (r - 1, c - 1).
    tilted = (red != 127) | (green != 127)
    rows, cols = np.nonzero(tilted)
    assert rows.min() == r - 5 and rows.max() == r + 3
    assert cols.min() == c - 5 and cols.max() == c + 3


def test_slope_response() -> None:
    # A ramp h = s * col (0..1 per texel): n = normalize(gain * s, 0, 1/16) away from the
    # borders, packed by NVTT's rule.
    s = 0.01
    h = (s * np.arange(40, dtype=np.float32))[None, :].repeat(12, 0)
    px, _ = height_to_normal(h, options=nvtt_options())
    g = 187 / 104 * s
    nx, nz = g / np.hypot(g, 1 / 16), (1 / 16) / np.hypot(g, 1 / 16)
    inner = px[5:7, 5:-6]
    assert np.abs(inner[..., 0].astype(int) - int(255 * (0.5 * nx + 0.5))).max() <= 1
    assert np.abs(inner[..., 2].astype(int) - int(255 * (0.5 * nz + 0.5))).max() <= 1
    assert (inner[..., 1] == 127).all()


def test_nvtt_heights() -> None:
    rng = np.random.default_rng(3)
    grey = rng.integers(0, 256, (6, 7), dtype=np.uint8)
    h = nvtt_heights(grey)
    assert h.dtype == np.float32 and h.shape == grey.shape
    np.testing.assert_allclose(h, grey / 255.0, rtol=0, atol=1e-6)
    rgb = rng.integers(0, 256, (6, 7, 3), dtype=np.uint8)
    np.testing.assert_allclose(nvtt_heights(rgb), rgb.mean(axis=2) / 255.0, atol=1e-6)
    # Alpha has weight 0; a grey+alpha image is its grey.
    rgba = np.dstack([rgb, rng.integers(0, 256, (6, 7), dtype=np.uint8)])
    np.testing.assert_array_equal(nvtt_heights(rgba), nvtt_heights(rgb))
    ga = np.dstack([grey, 255 - grey])
    np.testing.assert_array_equal(nvtt_heights(ga), nvtt_heights(grey))
    # 16-bit input: NVTT keeps the high byte.
    wide = rng.integers(0, 65536, (6, 7), dtype=np.uint16)
    np.testing.assert_array_equal(nvtt_heights(wide), nvtt_heights((wide >> 8).astype(np.uint8)))
    with pytest.raises(TypeError):
        nvtt_heights(grey.astype(np.float32))


def test_nvtt_encode() -> None:
    n = np.array([-1.0, -0.5, 0.0, 0.5, 1.0, -2.0, 2.0], np.float32)
    assert nvtt_encode(n).tolist() == [0, 63, 127, 191, 255, 0, 255]
    # Truncation, not rounding: 127.9 is code 127 (nmbake's own encoding would give 128).
    n = np.array([2 * 127.9 / 255 - 1, 2 * 254.9 / 255 - 1], np.float32)
    assert nvtt_encode(n).tolist() == [127, 254]


# --- (b) against nvcompress -----------------------------------------------------------------


def write_png(path: Path, pixels: np.ndarray) -> None:
    import OpenImageIO as oiio

    a = np.ascontiguousarray(pixels)
    if a.ndim == 2:
        a = a[:, :, None]  # OIIO's Python binding wants (H, W, C)
    fmt = oiio.UINT16 if a.dtype == np.uint16 else oiio.UINT8
    spec = oiio.ImageSpec(a.shape[1], a.shape[0], a.shape[2], fmt)
    spec.attribute("oiio:UnassociatedAlpha", 1)  # store RGBA as given, not un-premultiplied
    out = oiio.ImageOutput.create(str(path))
    assert out is not None
    assert out.open(str(path), spec)
    assert out.write_image(a)
    out.close()


def read_dds(path: Path) -> tuple[np.ndarray, np.ndarray | None]:
    """Uncompressed DDS: 128-byte header, then pixels laid out by the header's bit masks."""
    data = path.read_bytes()
    assert data[:4] == b"DDS "
    head = struct.unpack("<31I", data[4:128])
    flags, height, width, pitch = head[1], head[2], head[3], head[4]
    pf_flags, bits, masks = head[19], head[21], head[22:26]
    assert pf_flags & 0x40, "not an uncompressed RGB DDS"
    bpp = bits // 8
    row = pitch if (flags & 0x8) and pitch else width * bpp
    raw = np.frombuffer(data[128 : 128 + row * height], np.uint8).reshape(height, row)
    px = raw[:, : width * bpp].reshape(height, width, bpp).astype(np.uint64)
    word = np.zeros((height, width), np.uint64)
    for i in range(bpp):
        word |= px[..., i] << np.uint64(8 * i)

    def channel(mask: int) -> np.ndarray | None:
        if not mask:
            return None
        shift = (mask & -mask).bit_length() - 1
        return ((word >> np.uint64(shift)) & np.uint64(mask >> shift)).astype(np.uint8)

    r, g, b, a = (channel(m) for m in masks)
    assert r is not None and g is not None and b is not None
    return np.dstack([r, g, b]), a


def run_nvcompress(
    tmp: Path, pixels: np.ndarray, *, repeat: bool = False
) -> tuple[np.ndarray, np.ndarray | None]:
    src, dst = tmp / "in.png", tmp / "out.dds"
    write_png(src, pixels)
    cmd = [str(NVCOMPRESS), "-tonormal", "-rgb", "-nomips"]
    if repeat:
        cmd.append("-repeat")
    done = subprocess.run([*cmd, str(src), str(dst)], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stdout + done.stderr
    return read_dds(dst)


def reference(
    pixels: np.ndarray, *, repeat: bool = False
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """nvcompress 2.0's normal map, re-implemented tap by tap in float32.

    Returns the 8-bit codes (H, W, 3), the float32 unit normals before packing and, as NVTT
    writes it into alpha, int(255 * h).
    """
    p = np.asarray(pixels)
    if p.dtype == np.uint16:
        p = (p >> 8).astype(np.uint8)
    if p.ndim == 2:
        p = p[:, :, None]
    chans = [p[..., 0]] * 3 if p.shape[2] <= 2 else [p[..., i] for i in range(3)]
    scale = f32(1) / f32(255)
    third = f32(1.0 / 3.0)
    h = (chans[0].astype(f32) * scale) * third
    for c in chans[1:]:
        h = h + (c.astype(f32) * scale) * third  # alpha has weight 0
    H, W = h.shape
    k = expected_kernel9()
    offset = k.shape[0] // 2 - 1  # NVTT 2.0's kernel offset

    def index(i: np.ndarray, n: int) -> np.ndarray:
        return np.mod(i, n) if repeat else np.clip(i, 0, n - 1)

    du = np.zeros((H, W), f32)
    dv = np.zeros((H, W), f32)
    ys, xs = np.arange(H), np.arange(W)
    for i in range(k.shape[0]):  # rows outer, columns inner, as NVTT sums
        rows = index(ys + i - offset, H)
        for e in range(k.shape[1]):
            sample = h[np.ix_(rows, index(xs + e - offset, W))]
            du = du + k[i, e] * sample
            dv = dv + k[e, i] * sample
    z = f32(1.0 / 16.0)
    inv = f32(1) / np.sqrt(du * du + dv * dv + z * z)
    n = np.stack([du * inv, dv * inv, z * inv], axis=-1)
    codes = np.clip((f32(255) * (f32(0.5) * n + f32(0.5))).astype(np.int64), 0, 255)
    alpha = np.clip((f32(255) * h).astype(np.int64), 0, 255)
    return codes.astype(np.uint8), n, alpha.astype(np.uint8)


# In this map NVTT's packed values come within 2e-5 of a code boundary at a few texels, where
# nmbake's and NVTT's float32 packing round to different sides (seed chosen for that).
NOISE_96X128 = np.random.default_rng(0).integers(0, 256, (96, 128), dtype=np.uint8)


def _cases() -> dict[str, tuple[np.ndarray, bool]]:
    rng = np.random.default_rng(2026)
    yy, xx = np.mgrid[0:37, 0:53]
    impulse = np.zeros((21, 23), np.uint8)
    impulse[10, 11] = 255
    return {
        "impulse": (impulse, False),
        "ramp-x": (np.clip(xx * 4, 0, 255).astype(np.uint8), False),
        "ramp-y": (np.clip(yy * 6, 0, 255).astype(np.uint8), False),
        "dome": (dome(41, 7.0), False),
        "gentle": (np.round(128 + 3 * np.sin(xx / 5) * np.cos(yy / 7)).astype(np.uint8), False),
        "noise": (rng.integers(0, 256, (37, 53), dtype=np.uint8), False),
        "noise-repeat": (rng.integers(0, 256, (29, 18), dtype=np.uint8), True),
        "tiny": (rng.integers(0, 256, (3, 5), dtype=np.uint8), False),
        "row": (rng.integers(0, 256, (1, 9), dtype=np.uint8), True),
        "rgb": (rng.integers(0, 256, (19, 29, 3), dtype=np.uint8), False),
        "rgba": (rng.integers(0, 256, (17, 13, 4), dtype=np.uint8), False),
        "grey16": (rng.integers(0, 65536, (23, 31), dtype=np.uint16), False),
        # Large enough to hold texels where the two packing orders differ (see below).
        "noise-96x128": (NOISE_96X128, False),
    }


CASES = _cases()


@needs_nvcompress
@pytest.mark.parametrize("name", sorted(CASES))
def test_reference_is_nvcompress_bit_for_bit(name: str, tmp_path: Path) -> None:
    pixels, repeat = CASES[name]
    rgb, alpha = run_nvcompress(tmp_path, pixels, repeat=repeat)
    codes, _, ref_alpha = reference(pixels, repeat=repeat)
    np.testing.assert_array_equal(codes, rgb)
    # nvcompress stores the height in alpha: the height source matches too.
    assert alpha is not None
    np.testing.assert_array_equal(ref_alpha, alpha)


def check_differences(px: np.ndarray, rgb: np.ndarray, pixels: np.ndarray, repeat: bool) -> int:
    """Assert that nmbake's codes differ from nvcompress's by at most one, and only where
    NVTT's value 255 * (0.5 n + 0.5) lies within float rounding of a code boundary; return
    the number of texels that differ."""
    diff = px.astype(int) - rgb.astype(int)
    assert np.abs(diff).max() <= 1
    off = np.nonzero(diff)
    if off[0].size:
        _, n, _ = reference(pixels, repeat=repeat)
        packed = 255 * (0.5 * n[off].astype(np.float64) + 0.5)
        assert np.abs(packed - np.round(packed)).max() < 1e-4, "a difference off a boundary"
    return int((diff != 0).any(axis=-1).sum())


@needs_nvcompress
def test_nmbake_matches_nvcompress(tmp_path: Path) -> None:
    """nmbake's --compat nvtt against nvcompress, over all cases.

    Through ``nvtt_heights`` the heights, kernel, signs, z and edges are NVTT's exactly; the
    core packs ``floor(n * 127.5 + 127.5)`` where NVTT packs ``int(255 * (0.5 * n + 0.5))``,
    the same number up to float32 rounding. So a texel may differ by one code, and only where
    NVTT's value lies within float rounding of a code boundary (measured: about 1 texel in
    10^5; allowed here: 1 in 10^3).
    """
    differing = total = 0
    for i, (pixels, repeat) in enumerate(CASES.values()):
        case = tmp_path / str(i)
        case.mkdir()
        rgb, _ = run_nvcompress(case, pixels, repeat=repeat)
        edges = "wrap" if repeat else "clamp"
        px, report = height_to_normal(nvtt_heights(pixels), options=nvtt_options(edges=edges))
        assert report["compat"] == "nvtt"
        differing += check_differences(px, rgb, pixels, repeat)
        total += px.shape[0] * px.shape[1]
    assert differing <= total // 1000


@needs_nvcompress
def test_nmbake_uint8_grey_matches_nvcompress(tmp_path: Path) -> None:
    # Grey 8-bit heights straight into the core (no nvtt_heights): the core scales by 1/255
    # after filtering rather than before, one more float32 rounding; still within one code.
    h = NOISE_96X128
    rgb, _ = run_nvcompress(tmp_path, h)
    px, _ = height_to_normal(h, options=nvtt_options())
    assert check_differences(px, rgb, h, False) <= h.size // 1000


def read_png(path: Path) -> np.ndarray:
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(str(path))
    assert inp is not None
    px = inp.read_image("uint8")
    inp.close()
    return np.asarray(px)


@needs_nvcompress
@pytest.mark.parametrize("layout", ["grey", "rgb"])
def test_cli_matches_nvcompress(layout: str, tmp_path: Path) -> None:
    # The user's path: nmbake height2normal IN.png -o OUT.png --compat nvtt.
    from conftest import run_nmbake

    rng = np.random.default_rng(9)
    shape = (40, 56) if layout == "grey" else (40, 56, 3)
    pixels = rng.integers(0, 256, shape, dtype=np.uint8)
    rgb, _ = run_nvcompress(tmp_path, pixels)
    out = tmp_path / "nmbake.png"
    done = run_nmbake(
        "height2normal", tmp_path / "in.png", "-o", out, "--compat", "nvtt", "--alpha", "none"
    )
    assert done.returncode == 0, done.stderr
    px = read_png(out)
    assert px.shape == (*shape[:2], 3)
    assert check_differences(px, rgb, pixels, False) <= pixels.shape[0] * pixels.shape[1] // 1000


@needs_nvcompress
def test_cli_16bit_matches_nvcompress(tmp_path: Path) -> None:
    from conftest import run_nmbake

    pixels = np.random.default_rng(10).integers(0, 65536, (24, 32), dtype=np.uint16)
    rgb, _ = run_nvcompress(tmp_path, pixels)
    out = tmp_path / "nmbake.png"
    args = ["height2normal", str(tmp_path / "in.png"), "-o", str(out), "--compat", "nvtt"]
    done = run_nmbake(*args, "--bits", "8", "--alpha", "none")
    assert done.returncode == 0, done.stderr
    check_differences(read_png(out), rgb, pixels, False)
