"""Texel formats engines load, behind one adapter to the block encoders and decoders.

Normal maps are stored as 8-bit codes (the conventions' encoding) and packed per format:

========  ================================  ===================================
format    channels                          z
========  ================================  ===================================
``bc5``   x in red, y in green (two BC4)    rebuilt: ``sqrt(max(0, 1 - x² - y²))``
``bc3n``  DXT5nm: (1, y, 1, x), x in alpha  rebuilt
``bc7``   x, y, z in red, green, blue       stored
``rgba8`` x, y, z, 255                      stored
``rg8``   x, y                              rebuilt
``bc4``   one channel (roughness)           -
``r8``    one channel (roughness)           -
========  ================================  ===================================

Encoders (measured in docs/engine-formats.md): quicktex for BC5, BC3 and BC4 (rgbcx, the most
accurate BC4 here), ispc-texcomp for BC7. Decoders: texture2ddecoder. Block formats cover
``ceil(w/4) x ceil(h/4)`` blocks; a size that is not a multiple of 4 is padded by repeating
the last row and column, which the decoder crops again.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import numpy as np
import numpy.typing as npt

from nmbake.encoding import CONVENTIONS, ZERO_SNAP, encode_normals
from nmbake.mips import normalise, strips


@dataclasses.dataclass(frozen=True)
class TexelFormat:
    """How one format lays out texels: ``block`` bytes per 4x4 block, or ``texel`` bytes."""

    name: str
    block: int = 0
    texel: int = 0
    z_rebuilt: bool = True
    normal: bool = True

    @property
    def compressed(self) -> bool:
        return self.block > 0

    def level_bytes(self, width: int, height: int) -> int:
        """Bytes of one level of ``width`` x ``height`` texels."""
        if self.compressed:
            return ((width + 3) // 4) * ((height + 3) // 4) * self.block
        return width * height * self.texel


FORMATS: dict[str, TexelFormat] = {
    f.name: f
    for f in (
        TexelFormat("bc5", block=16),
        TexelFormat("bc3n", block=16),
        TexelFormat("bc7", block=16, z_rebuilt=False),
        TexelFormat("rgba8", texel=4, z_rebuilt=False),
        TexelFormat("rg8", texel=2),
        TexelFormat("bc4", block=8, normal=False),
        TexelFormat("r8", texel=1, normal=False),
    )
}
BC7_PROFILE = "veryfast"
"""ispc-texcomp's BC7 preset: "basic" is 5x slower for 0.02 degrees (docs/engine-formats.md)."""
BC3_LEVEL = 5
"""quicktex's BC3 (bc3n) preset level: 10 takes 6x as long for 0.09 degrees at level 0."""
FINE_TEXELS = 64 * 64
"""Levels of at most this many texels are encoded with the best setting that pays
(:data:`FINE_SETTINGS`): they cost next to nothing, and the middle of a mip chain (16² to 64²
on a 2K map) is where the fast presets leave the conventions' 1-degree mip rule (BC7
veryfast: 1.37 degrees, bc3n level 5: 1.02, measured; docs/engine-formats.md)."""
FINE_SETTINGS = {"bc7": "basic", "bc3n": 10}
"""BC7's "basic" and BC3's level 10 (both 0.98 degrees there; "slow" and level 18 gain no more)."""
NORMAL_FORMATS = tuple(name for name, f in FORMATS.items() if f.normal)


# Where each format stores x, y, z (-1: not stored), and the constant of its other channels.
_LAYOUT: dict[str, tuple[tuple[int, int, int], int, int]] = {
    # fmt: ((channel of x, of y, of z), channels, fill)
    "bc5": ((0, 1, -1), 4, 0),
    "bc3n": ((3, 1, -1), 4, 255),
    "bc7": ((0, 1, 2), 4, 255),
    "rgba8": ((0, 1, 2), 4, 255),
    "rg8": ((0, 1, -1), 2, 0),
}


def pack_normals(unit_normals: npt.ArrayLike, *, fmt: str, convention: str = "opengl"
                 ) -> npt.NDArray[np.uint8]:
    """8-bit texels of ``fmt``'s layout: (h, w, 4), or (h, w, 2) for rg8.

    Codes are the conventions' encoding (:func:`nmbake.encoding.encode_component`: float noise
    within ``ZERO_SNAP`` of 0 is 0, then clipped to -1..1), computed only for the components
    the format stores. bc5 stores (x, y, 0, 255), bc3n (1, y, 1, x).

    >>> pack_normals(np.float32([[[0, 0, 1]]]), fmt="bc3n")[0, 0].tolist()
    [255, 128, 255, 128]
    """
    if fmt not in _LAYOUT:
        raise ValueError(f"{fmt!r} is not a normal-map format; use one of {NORMAL_FORMATS}")
    if convention not in CONVENTIONS:
        raise ValueError(f"convention must be one of {CONVENTIONS}, not {convention!r}")
    n = np.asarray(unit_normals, dtype=np.float32)
    where, channels, fill = _LAYOUT[fmt]
    out = np.empty((*n.shape[:2], channels), dtype=np.uint8)
    stored = [c for c in where if c >= 0]
    for channel in range(channels):
        if channel not in stored:  # alpha opaque; bc3n's alpha holds x, so is never filled
            out[..., channel] = 255 if channel == 3 else fill
    rows = strips(n.shape[0], n[0].size) if n.size else []
    t = np.empty((rows[0].stop if rows else 0, n.shape[1]), dtype=np.float32)
    codes = np.empty(t.shape, dtype=np.uint8)
    for r in rows:  # strip by strip: the scratch stays in the cache
        size = r.stop - r.start
        for axis, channel in enumerate(where):
            if channel >= 0:
                _codes(n[r, ..., axis], out[r, ..., channel], t[:size], codes[:size],
                       flip=axis == 1 and convention == "directx")
    return out


_HALF = np.float32(127.5)


def _codes(component: npt.NDArray[np.float32], out: npt.NDArray[np.uint8],
           t: npt.NDArray[np.float32], codes: npt.NDArray[np.uint8], *, flip: bool) -> None:
    """8-bit codes of one component (any strided view) into ``out``, as
    :func:`nmbake.encoding.encode_component` after the snap and clip; ``t``, ``codes``:
    scratch.

    ``c * 127.5 + 128`` clipped to 0.5..255.5 equals clipping ``c`` to -1..1 first (both
    steps are monotone and exact at the ends); the snap of ``|c| < ZERO_SNAP`` to 0 only
    changes texels that truncate to 127 (a tiny negative), so only those are looked at.
    """
    np.multiply(component, -_HALF if flip else _HALF, out=t)  # the flip is exact
    t += np.float32(128)
    np.maximum(t, np.float32(0.5), out=t)
    np.minimum(t, np.float32(255.5), out=t)
    codes[...] = t
    low = np.flatnonzero(codes == 127)
    if low.size:
        where = np.unravel_index(low, codes.shape)
        codes[tuple(w[np.abs(component[where]) < ZERO_SNAP] for w in where)] = 128
    out[...] = codes


def _pad4(texels: npt.NDArray[np.uint8]) -> npt.NDArray[np.uint8]:
    h, w = texels.shape[:2]
    pad = ((0, -h % 4), (0, -w % 4)) + ((0, 0),) * (texels.ndim - 2)
    return np.ascontiguousarray(np.pad(texels, pad, mode="edge") if any(pad[0] + pad[1])
                                else texels)


def encode_texels(texels: npt.NDArray[np.uint8], *, fmt: str, fine: bool = False) -> bytes:
    """One level of packed 8-bit texels (:func:`pack_normals`, or (h, w) for bc4/r8) as bytes;
    ``fine`` takes the format's :data:`FINE_SETTINGS` (for small levels)."""
    info = FORMATS[fmt]
    if not info.compressed:
        return np.ascontiguousarray(texels).tobytes()
    if fmt == "bc4":
        texels = np.repeat(texels.reshape(*texels.shape[:2], 1), 4, axis=2)
    padded = _pad4(texels)
    ph, pw = padded.shape[:2]
    if fmt == "bc7":
        import ispc_texcomp

        surface = ispc_texcomp.RGBASurface(padded.tobytes(), pw, ph, pw * 4)
        profile = FINE_SETTINGS["bc7"] if fine else BC7_PROFILE
        settings = ispc_texcomp.BC7EncSettings.from_profile(profile)
        return bytes(ispc_texcomp.compress_blocks_bc7(surface, settings))
    import quicktex
    from quicktex.s3tc.bc3 import BC3Encoder
    from quicktex.s3tc.bc4 import BC4Encoder
    from quicktex.s3tc.bc5 import BC5Encoder

    raw = quicktex.RawTexture.frombytes(memoryview(padded).cast("B"), pw, ph)
    level = FINE_SETTINGS["bc3n"] if fine else BC3_LEVEL
    encoder: Any = {"bc5": lambda: BC5Encoder(0, 1), "bc3n": lambda: BC3Encoder(level),
                    "bc4": lambda: BC4Encoder(0)}[fmt]()
    return bytes(encoder.encode(raw).tobytes())


def decode_texels(data: bytes, *, fmt: str, width: int, height: int) -> npt.NDArray[np.uint8]:
    """Bytes of one level back to 8-bit texels in RGBA order ((h, w, 4); (h, w, 2) for rg8,
    (h, w) for bc4/r8)."""
    raw = _decoded(data, fmt=fmt, width=width, height=height)
    if not FORMATS[fmt].compressed:
        return raw.copy()
    if fmt == "bc4":
        return np.ascontiguousarray(raw[..., 2])
    rgba = np.empty((height, width, 4), dtype=np.uint8)
    for channel, source in enumerate((2, 1, 0, 3)):  # channel copies: 3x a fancy index
        rgba[..., channel] = raw[..., source]
    return rgba


def _decoded(data: bytes, *, fmt: str, width: int, height: int) -> npt.NDArray[np.uint8]:
    """The decoder's texels, not copied: BGRA (h, w, 4) for block formats (texture2ddecoder's
    order), the stored layout for the others."""
    info = FORMATS[fmt]
    if len(data) != info.level_bytes(width, height):
        raise ValueError(f"{fmt} {width} x {height} needs {info.level_bytes(width, height)} "
                         f"bytes, not {len(data)}")
    if not info.compressed:
        shape = (height, width) if info.texel == 1 else (height, width, info.texel)
        return np.frombuffer(data, dtype=np.uint8).reshape(shape)
    import texture2ddecoder

    pw, ph = -(-width // 4) * 4, -(-height // 4) * 4
    decode = {"bc5": texture2ddecoder.decode_bc5, "bc3n": texture2ddecoder.decode_bc3,
              "bc7": texture2ddecoder.decode_bc7, "bc4": texture2ddecoder.decode_bc4}[fmt]
    bgra = np.frombuffer(decode(data, pw, ph), dtype=np.uint8).reshape(ph, pw, 4)
    return bgra[:height, :width]


def stored_xy(data: bytes, *, fmt: str, width: int, height: int) -> npt.NDArray[np.float32]:
    """A z-rebuilt format's level as stored: signed x and y, ``z = sqrt(max(0, 1 - x² - y²))``
    and not renormalised where ``x² + y² > 1`` (what a map check should see), by table."""
    return _lookup(_stored_table(), *_decoded_xy(data, fmt=fmt, width=width, height=height))


def _decoded_xy(data: bytes, *, fmt: str, width: int, height: int
                ) -> tuple[npt.NDArray[np.uint8], npt.NDArray[np.uint8]]:
    """The x and y codes of a z-rebuilt format's level, views of :func:`_decoded`'s texels
    (rg8 as stored; the block formats in the decoder's BGRA order)."""
    raw = _decoded(data, fmt=fmt, width=width, height=height)
    if fmt == "rg8":
        return raw[..., 0], raw[..., 1]
    return raw[..., 3 if fmt == "bc3n" else 2], raw[..., 1]


@functools.cache
def _stored_table() -> npt.NDArray[np.float32]:
    x, y = np.repeat(CODE_TO_UNIT, 256), np.tile(CODE_TO_UNIT, 256)
    table = np.stack([x, y, np.sqrt(np.maximum(np.float32(0), 1 - x ** 2 - y ** 2))], axis=-1)
    table.setflags(write=False)
    return table


def decode_level(data: bytes, *, fmt: str, width: int, height: int, convention: str = "opengl",
                 vectors: bool = True, codes: bool = True
                 ) -> tuple[npt.NDArray[np.uint8] | None, npt.NDArray[np.float32] | None]:
    """One level as a shader decodes it: its 8-bit RGB codes (green in ``convention``,
    :func:`shown_codes`) and its unit vectors (:func:`unpack_normals`), each when asked."""
    if FORMATS[fmt].z_rebuilt:  # straight from the decoder's x and y: no RGBA copy
        x, y = _decoded_xy(data, fmt=fmt, width=width, height=height)
        return (_lookup(_pair_codes(convention), x, y) if codes else None,
                _lookup(_pair_table(convention), x, y) if vectors else None)
    texels = decode_texels(data, fmt=fmt, width=width, height=height)
    n = unpack_normals(texels, fmt=fmt, convention=convention)
    return (encode_normals(n, bits=8, convention=convention) if codes else None,
            n if vectors else None)


CODE_TO_UNIT = np.arange(256, dtype=np.float32) * np.float32(2 / 255) - np.float32(1)
"""The 8-bit code -> component table of the conventions' decoding (a lookup is faster)."""


def unpack_normals(texels: npt.NDArray[np.uint8], *, fmt: str, convention: str = "opengl"
                   ) -> npt.NDArray[np.float32]:
    """Decoded texels to unit vectors, z rebuilt where ``fmt`` drops it (as a shader does).

    Where z is rebuilt, a texel's vector depends on its x and y codes only: it is looked up in
    a table of all 65536 pairs (:func:`_rebuild_z` of each, made once), one pass.

    >>> flat = unpack_normals(pack_normals(np.float32([[[0, 0, 1]]]), fmt="bc5"), fmt="bc5")
    >>> [round(float(c), 3) for c in flat[0, 0]]
    [0.004, 0.004, 1.0]
    """
    if FORMATS[fmt].z_rebuilt:
        return _lookup(_pair_table(convention), texels[..., 3 if fmt == "bc3n" else 0],
                       texels[..., 1])
    h, w = texels.shape[:2]
    n = np.empty((h, w, 3), dtype=np.float32)
    for axis in range(3):
        n[..., axis] = CODE_TO_UNIT[texels[..., axis]]
    if convention == "directx":
        n[..., 1] *= -1
    return normalise(n, inplace=True)


def _lookup(table: npt.NDArray[Any], x: npt.NDArray[np.uint8], y: npt.NDArray[np.uint8]
            ) -> npt.NDArray[Any]:
    """``table[256 * x + y]`` for every texel, strip by strip (one small index buffer)."""
    h, w = x.shape[:2]
    out = np.empty((h, w, table.shape[1]), dtype=table.dtype)
    rows = strips(h, w * table.shape[1])
    index = np.empty((rows[0].stop if rows else 0, w), dtype=np.intp)
    for r in rows:
        i = index[: r.stop - r.start]
        np.left_shift(x[r], 8, out=i, dtype=np.intp)
        np.bitwise_or(i, y[r], out=i)
        np.take(table, i, axis=0, out=out[r])
    return out


def _rebuild_z(x: npt.NDArray[np.float32], y: npt.NDArray[np.float32]
               ) -> npt.NDArray[np.float32]:
    """The shader's vector of stored x, y: z = sqrt(max(0, 1 - x² - y²)); where x² + y² > 1
    the shader's z is 0 and (x, y) is not unit: those are renormalised."""
    n = np.stack([x, y, np.zeros_like(x)], axis=-1)
    xy2 = x * x + y * y
    n[..., 2] = np.sqrt(np.maximum(np.float32(0), 1 - xy2))
    long = xy2 > 1
    n[long, :2] /= np.sqrt(xy2[long])[:, None]
    return n


@functools.cache
def _pair_table(convention: str) -> npt.NDArray[np.float32]:
    """The vector of every (x, y) code pair, row ``256 * x + y`` (0.8 MB, made once)."""
    x = np.repeat(CODE_TO_UNIT, 256)
    y = np.tile(CODE_TO_UNIT, 256)
    if convention == "directx":
        y = -y
    table = _rebuild_z(x, y)
    table.setflags(write=False)
    return table


@functools.cache
def _pair_codes(convention: str) -> npt.NDArray[np.uint8]:
    table = encode_normals(_pair_table(convention), bits=8, convention=convention)
    table.setflags(write=False)
    return table


def shown_codes(texels: npt.NDArray[np.uint8], *, fmt: str, convention: str = "opengl"
                ) -> npt.NDArray[np.uint8]:
    """8-bit RGB codes (green in ``convention``) of decoded texels as a shader sees them:
    ``encode_normals(unpack_normals(texels))``, by table where z is rebuilt."""
    if FORMATS[fmt].z_rebuilt:
        return _lookup(_pair_codes(convention), texels[..., 3 if fmt == "bc3n" else 0],
                       texels[..., 1])
    return encode_normals(unpack_normals(texels, fmt=fmt, convention=convention), bits=8,
                          convention=convention)


def encode_normal_levels(levels: list[npt.NDArray[np.float32]], *, fmt: str,
                         convention: str = "opengl") -> list[bytes]:
    """Every level of a chain of unit normals as ``fmt`` bytes, level 0 first (levels of at
    most :data:`FINE_TEXELS` texels with the format's :data:`FINE_SETTINGS`)."""
    return [encode_texels(pack_normals(lv, fmt=fmt, convention=convention), fmt=fmt,
                          fine=lv.shape[0] * lv.shape[1] <= FINE_TEXELS) for lv in levels]


def decode_normal_levels(data: list[bytes], *, fmt: str, sizes: list[tuple[int, int]],
                         convention: str = "opengl") -> list[npt.NDArray[np.float32]]:
    """The inverse of :func:`encode_normal_levels`; ``sizes`` holds (height, width) per level."""
    out = []
    for d, (h, w) in zip(data, sizes, strict=True):
        n = decode_level(d, fmt=fmt, width=w, height=h, convention=convention, codes=False)[1]
        assert n is not None
        out.append(n)
    return out
