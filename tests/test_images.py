"""Image I/O through OpenImageIO: depths, channels, formats, atomic writes, no sRGB tag."""

from __future__ import annotations

import numpy as np
import pytest

from nmbake.errors import InputError, OutputError
from nmbake.io.images import output_bits, read_image, write_image


@pytest.mark.parametrize(
    ("ext", "dtype"),
    [
        (".png", np.uint8),
        (".png", np.uint16),
        (".tif", np.uint8),
        (".tif", np.uint16),
        (".tif", np.float32),
        (".exr", np.float16),
        (".exr", np.float32),
        (".tga", np.uint8),
    ],
)
@pytest.mark.parametrize("channels", [1, 2, 3, 4])
def test_round_trip_is_exact(tmp_path, ext, dtype, channels):
    if ext == ".tga" and channels == 2:
        pytest.skip("TGA has no grey+alpha layout")
    rng = np.random.default_rng(channels)
    if np.issubdtype(dtype, np.integer):
        px = rng.integers(0, np.iinfo(dtype).max + 1, size=(5, 7, channels)).astype(dtype)
    else:
        px = rng.random((5, 7, channels)).astype(dtype)
    path = write_image(tmp_path / f"x{ext}", px)
    back, info = read_image(path)
    assert back.shape == px.shape
    assert info.width == 7 and info.height == 5 and info.channels == channels
    if np.issubdtype(dtype, np.integer):
        assert back.dtype == dtype
        assert np.array_equal(back, px)
    else:
        assert back.dtype == np.float32
        assert np.array_equal(back, px.astype(np.float32))
    assert [p.name for p in tmp_path.iterdir()] == [f"x{ext}"]  # no temporary left


def test_png_is_not_tagged_srgb(tmp_path):
    path = write_image(tmp_path / "n.png", np.full((4, 4, 3), 128, np.uint8))
    data = path.read_bytes()
    for chunk in (b"sRGB", b"gAMA", b"iCCP"):
        assert chunk not in data


def test_png_compression_level_changes_size_not_pixels(tmp_path):
    rng = np.random.default_rng(0)
    px = (np.add.outer(np.arange(256), np.arange(256)) // 3).astype(np.uint8)
    px = np.dstack([px, px.T, (px + rng.integers(0, 2, px.shape)).astype(np.uint8)])
    fast = write_image(tmp_path / "fast.png", px)
    small = write_image(tmp_path / "small.png", px, compression=9)
    assert small.stat().st_size < fast.stat().st_size
    assert np.array_equal(read_image(fast)[0], read_image(small)[0])


def test_reads_jpeg(tmp_path):
    import OpenImageIO as oiio

    path = tmp_path / "x.jpg"
    out = oiio.ImageOutput.create(str(path))
    out.open(str(path), oiio.ImageSpec(8, 8, 3, oiio.UINT8))
    out.write_image(np.full((8, 8, 3), 200, np.uint8))
    out.close()
    px, info = read_image(path)
    assert px.dtype == np.uint8 and px.shape == (8, 8, 3) and abs(int(px[4, 4, 0]) - 200) <= 2


def test_never_overwrites_an_input(tmp_path):
    src = write_image(tmp_path / "h.png", np.zeros((4, 4, 1), np.uint8))
    before = src.read_bytes()
    with pytest.raises(OutputError, match="also an input"):
        write_image(src, np.full((4, 4, 3), 9, np.uint8), inputs=[src])
    assert src.read_bytes() == before


def test_replaces_an_existing_output_it_was_given(tmp_path):
    out = tmp_path / "n.png"
    write_image(out, np.zeros((4, 4, 3), np.uint8))
    write_image(out, np.full((4, 4, 3), 7, np.uint8))
    assert (read_image(out)[0] == 7).all()


def test_failed_write_leaves_nothing(tmp_path):
    with pytest.raises(OutputError):
        write_image(tmp_path / "n.png", np.zeros((4, 4, 3), np.float32))  # PNG has no float
    with pytest.raises(OutputError):
        write_image(tmp_path / "n.xyz", np.zeros((4, 4, 3), np.uint8))
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    ("content", "match"),
    [(b"", "empty"), (b"hello, not an image", "not a readable image")],
)
def test_bad_files(tmp_path, content, match):
    p = tmp_path / "h.png"
    p.write_bytes(content)
    with pytest.raises(InputError, match=match):
        read_image(p)


def test_truncated_png(tmp_path):
    rng = np.random.default_rng(1)
    good = write_image(tmp_path / "g.png", rng.integers(0, 255, (64, 64, 3)).astype(np.uint8))
    data = good.read_bytes()
    bad = tmp_path / "t.png"
    bad.write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError, match="damaged or truncated"):
        read_image(bad)


def test_missing_file(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        read_image(tmp_path / "nope.png")


def test_output_bits_defaults():
    assert output_bits("n.png", None, 8) == 8
    assert output_bits("n.png", None, 16) == 16
    assert output_bits("n.png", None, 32) == 16
    assert output_bits("n.exr", None, 8) == 16
    assert output_bits("n.exr", None, 32) == 32
    assert output_bits("n.tga", None, 16) == 8
    assert output_bits("n.png", 8, 16) == 8
