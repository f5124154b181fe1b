"""The fast PNG writer: standard files that libpng (through OpenImageIO) and Pillow read back
bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

from nmbake.io.images import read_image, write_image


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
    out = write_image(tmp_path / "n.png", px, attributes={"nmbake:convention": "opengl"})
    back, info = read_image(out)
    assert info.bits == (8 if dtype == np.uint8 else 16) and info.channels == channels
    np.testing.assert_array_equal(back, px)


@pytest.mark.parametrize("level", [0, 1, 3, 9])
def test_pillow_reads_it_back_bit_for_bit(tmp_path, level):
    image = pytest.importorskip("PIL.Image")
    px = pixels((20, 30, 3), np.uint8)
    out = write_image(tmp_path / "n.png", px, compression=level)
    with image.open(out) as im:
        np.testing.assert_array_equal(np.asarray(im), px)


def test_text_chunks_and_no_colour_chunks(tmp_path):
    out = write_image(tmp_path / "n.png", np.zeros((4, 4, 3), np.uint8),
                      attributes={"nmbake:convention": "directx"})
    data = out.read_bytes()
    assert b"tEXtnmbake:convention\0directx" in data
    assert b"sRGB" not in data and b"gAMA" not in data


def test_inputs_are_never_overwritten(tmp_path):
    from nmbake.errors import OutputError

    src = tmp_path / "h.png"
    src.write_bytes(b"x")
    with pytest.raises(OutputError, match="also an input"):
        write_image(src, np.zeros((2, 2, 3), np.uint8), inputs=[src])
    assert src.read_bytes() == b"x"


# ---- write_image's PNG path (nmbake.io.png behind it) ---------------------------------------

def chunk_types(data: bytes) -> list[bytes]:
    import struct

    out, i = [], 8
    while i < len(data):
        (n,) = struct.unpack(">I", data[i:i + 4])
        out.append(data[i + 4:i + 8])
        i += 12 + n
    return out


@pytest.mark.parametrize("level", range(10))
@pytest.mark.parametrize("dtype", [np.uint8, np.uint16])
def test_write_image_every_level_reads_back_bit_for_bit(tmp_path, level, dtype):
    px = pixels((19, 41, 3), dtype, seed=level)
    out = write_image(tmp_path / "n.png", px, compression=level)
    back, info = read_image(out)  # libpng, through OpenImageIO
    assert info.format == "png" and info.bits == np.iinfo(dtype).bits
    np.testing.assert_array_equal(back, px)


@pytest.mark.parametrize("channels", [1, 2, 4])
def test_write_image_grey_and_alpha_are_not_premultiplied(tmp_path, channels):
    px = pixels((9, 7, channels), np.uint16, seed=channels)
    px[..., -1] = 0 if channels > 1 else px[..., -1]  # alpha 0: colour must survive as it is
    back, info = read_image(write_image(tmp_path / "n.png", px, compression=6))
    assert info.channels == channels
    np.testing.assert_array_equal(back, px)


def test_write_image_keeps_attributes_and_tags_no_colour_space(tmp_path):
    import OpenImageIO as oiio

    out = write_image(tmp_path / "n.png", np.zeros((3, 3, 3), np.uint8),
                      attributes={"nmbake:convention": "directx"})
    data = out.read_bytes()
    assert chunk_types(data) == [b"IHDR", b"tEXt", b"IDAT", b"IEND"]  # no sRGB, gAMA, iCCP
    inp = oiio.ImageInput.open(str(out))
    try:
        assert inp.spec().getattribute("nmbake:convention") == "directx"
    finally:
        inp.close()


def test_levels_trade_size_for_time_as_documented(tmp_path):
    rng = np.random.default_rng(2)
    # a smooth field with mild noise: what filters and deflate levels are for
    ramp = np.add.outer(np.arange(96), np.arange(128)).astype(np.float64)
    px = np.stack([ramp, ramp * 0.5, ramp * 0.25], axis=2)
    px = (px + rng.integers(0, 3, px.shape)).astype(np.uint8)
    size = {lv: write_image(tmp_path / f"{lv}.png", px, compression=lv).stat().st_size
            for lv in (0, 1, 9)}
    assert size[0] > px.size  # stored: every byte plus the filter bytes
    assert size[9] < size[1] < size[0]


def test_adaptive_filters_pick_each_filter_and_decode_to_the_pixels():
    from nmbake.io.png import filtered_scanlines

    # rows made for each filter: constant (none/up), a ramp along the row (sub), noise
    # repeated from the row above (up), a 2D plane (average/paeth)
    h, w = 8, 64
    rng = np.random.default_rng(4)
    px = np.zeros((h, w), np.uint8)
    px[1] = np.arange(w) * 3
    px[2] = px[1]
    px[3] = rng.integers(0, 256, w)
    px[4] = px[3]
    px[5:] = (np.add.outer(np.arange(5, h) * 7, np.arange(w) * 5) % 256)
    rows = filtered_scanlines(px, adaptive=True)
    assert rows.shape == (h, w + 1) and set(rows[:, 0]) <= {0, 1, 2, 3, 4}
    assert rows[2, 0] == 2 and rows[4, 0] == 2  # a row equal to the one above: up (all zeros)
    assert not rows[2, 1:].any() and not rows[4, 1:].any()
    assert rows[1, 0] == 1  # a ramp along the row: sub (a constant)
    # undo the filters as a decoder does (PNG spec, section 9) and get the pixels back
    back = np.zeros((h, w), np.int64)
    for r in range(h):
        up = back[r - 1] if r else np.zeros(w, np.int64)
        for c in range(w):
            a = back[r, c - 1] if c else 0
            b = up[c]
            cc = up[c - 1] if c else 0
            p = a + b - cc
            pa, pb, pc = abs(p - a), abs(p - b), abs(p - cc)
            paeth = a if pa <= pb and pa <= pc else (b if pb <= pc else cc)
            pred = [0, a, b, (a + b) // 2, paeth][rows[r, 0]]
            back[r, c] = (int(rows[r, c + 1]) + pred) % 256
    np.testing.assert_array_equal(back, px)


def test_write_image_png_to_a_full_disk_is_one_output_error(tmp_path, monkeypatch):
    import builtins

    from nmbake.errors import OutputError

    real_open = builtins.open

    class Full:
        def __init__(self, fh):
            self.fh = fh

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.fh.close()

        def write(self, data):
            raise OSError(28, "No space left on device")

    def fake_open(path, mode="r", *args, **kw):
        fh = real_open(path, mode, *args, **kw)
        return Full(fh) if "w" in mode and str(path).endswith(".tmp.png") else fh

    monkeypatch.setattr(builtins, "open", fake_open)
    with pytest.raises(OutputError, match="No space left on device.*free in"):
        write_image(tmp_path / "n.png", np.zeros((4, 4, 3), np.uint8))
    assert list(tmp_path.iterdir()) == []  # neither the output nor a temporary file


def unfilter(rows: np.ndarray, bpp: int) -> np.ndarray:
    """Scanlines undone as a decoder does (PNG spec, section 9), for filters 0 and 2 (the
    adaptive ones are undone by the test above)."""
    back = np.zeros((rows.shape[0], rows.shape[1] - 1), np.uint8)
    for r, line in enumerate(rows):
        assert line[0] in (0, 2)
        back[r] = line[1:] + (back[r - 1] if r and line[0] == 2 else 0)  # modulo 256
    return back


def idat_stream(data: bytes) -> tuple[bytes, int]:
    """The concatenated IDAT data and the number of IDAT chunks (every chunk's CRC checked)."""
    import struct
    import zlib

    parts, i = [], 8
    while i < len(data):
        (n,) = struct.unpack(">I", data[i:i + 4])
        kind, body = data[i + 4:i + 8], data[i + 8:i + 8 + n]
        assert struct.unpack(">I", data[i + 8 + n:i + 12 + n])[0] == zlib.crc32(kind + body)
        if kind == b"IDAT":
            parts.append(body)
        i += 12 + n
    return b"".join(parts), len(parts)


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16])
@pytest.mark.parametrize("level", [1, 6])
def test_deflate_in_parallel_pieces_is_one_valid_stream(tmp_path, monkeypatch, dtype, level):
    import zlib

    import nmbake.io.png as png

    monkeypatch.setattr(png, "PARALLEL_MIN_BYTES", 1000)
    monkeypatch.setattr(png, "STRIP_BYTES", 700)  # several strips a piece
    monkeypatch.setattr(png, "IDAT_BYTES", 500)  # several chunks
    monkeypatch.setattr(png.os, "cpu_count", lambda: 4)
    px = pixels((64, 50, 3), dtype, seed=9)
    assert len(png._piece_bounds(64, 50 * 3 * px.itemsize)) == 4
    out = write_image(tmp_path / "n.png", px, compression=level)
    stream, chunks = idat_stream(out.read_bytes())
    assert chunks > 4
    rows = np.frombuffer(zlib.decompress(stream), np.uint8)  # checks the Adler-32 of the whole
    assert rows.size == 64 * (50 * 3 * px.itemsize + 1)
    if level == 1:  # the up filter on every row: undo it and get the pixels' bytes back
        undone = unfilter(rows.reshape(64, -1), 3 * px.itemsize)
        assert undone.tobytes() == px.astype(px.dtype.newbyteorder(">")).tobytes()
    np.testing.assert_array_equal(read_image(out)[0], px)
    image = pytest.importorskip("PIL.Image")
    if dtype == np.uint8:
        with image.open(out) as im:
            np.testing.assert_array_equal(np.asarray(im), px)


def test_adler32_of_pieces_combines_to_the_whole():
    import zlib

    from nmbake.io.png import _adler32_combine

    rng = np.random.default_rng(5)
    data = rng.integers(0, 256, 300_000, dtype=np.uint8).tobytes()  # > 65521: the sums wrap
    for cut in (0, 1, 65521, 70_000, len(data)):
        a, b = data[:cut], data[cut:]
        assert _adler32_combine(zlib.adler32(a), zlib.adler32(b), len(b)) == zlib.adler32(data)


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16])
def test_strided_pixels_are_written_as_they_read(tmp_path, dtype):
    px = pixels((33, 21, 4), dtype, seed=3)
    view = px[::-1, :, :3]  # neither C-contiguous nor 3 channels of one block
    back, _ = read_image(write_image(tmp_path / "n.png", view, compression=1))
    np.testing.assert_array_equal(back, view)


def test_the_writer_holds_no_full_size_copy(tmp_path):
    import tracemalloc

    px = pixels((1024, 1024, 3), np.uint8, seed=1)  # 3 MB: one piece
    tracemalloc.start()  # numpy reports its buffers to tracemalloc
    try:
        tracemalloc.reset_peak()
        write_image(tmp_path / "n.png", px)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    # strips, the compressor's state and one IDAT chunk's parts (1.4 MB here), never a copy of
    # the whole image (the filtered rows, 3 MB) or of the whole stream (2.2 MB)
    assert peak < px.nbytes / 2
