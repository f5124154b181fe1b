"""The fast PNG writer: standard files that libpng (through OpenImageIO) and Pillow read back
bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

from nmbake.io.images import read_image
from nmbake.io.png import encode_png, write_png


def pixels(shape, dtype, seed=0):
    rng = np.random.default_rng(seed)
    top = np.iinfo(dtype).max
    # Smooth ramps plus noise, so both the filter's wrap-around and real compression happen.
    base = np.linspace(0, top, shape[1], dtype=np.float64)[None, :, None]
    noise = rng.integers(0, top // 8, size=shape)
    return ((base + noise) % (top + 1)).astype(dtype)


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16])
@pytest.mark.parametrize("channels", [1, 2, 3, 4])
def test_openimageio_reads_it_back_bit_for_bit(tmp_path, dtype, channels):
    px = pixels((37, 53, channels), dtype, seed=channels)
    out = write_png(tmp_path / "n.png", px, text={"nmbake:convention": "opengl"})
    back, info = read_image(out)
    assert info.bits == (8 if dtype == np.uint8 else 16) and info.channels == channels
    np.testing.assert_array_equal(back, px)


@pytest.mark.parametrize("level", [0, 1, 3, 9])
def test_pillow_reads_it_back_bit_for_bit(tmp_path, level):
    image = pytest.importorskip("PIL.Image")
    px = pixels((20, 30, 3), np.uint8)
    out = write_png(tmp_path / "n.png", px, level=level)
    with image.open(out) as im:
        np.testing.assert_array_equal(np.asarray(im), px)


def test_text_chunks_and_no_colour_chunks():
    data = encode_png(np.zeros((4, 4, 3), np.uint8), text={"nmbake:convention": "directx"})
    assert b"tEXtnmbake:convention\0directx" in data
    assert b"sRGB" not in data and b"gAMA" not in data


def test_inputs_are_never_overwritten(tmp_path):
    from nmbake.errors import OutputError

    src = tmp_path / "h.png"
    src.write_bytes(b"x")
    with pytest.raises(OutputError, match="also an input"):
        write_png(src, np.zeros((2, 2, 3), np.uint8), inputs=[src])
    assert src.read_bytes() == b"x"
