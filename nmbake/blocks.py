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
from typing import Any

import numpy as np
import numpy.typing as npt

from nmbake.encoding import CONVENTIONS, ZERO_SNAP, encode_component
from nmbake.mips import normalise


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

    Codes are the conventions' encoding (:func:`nmbake.encoding.encode_component`), computed only
    for the components the format stores. bc5 stores (x, y, 0, 255), bc3n (1, y, 1, x).

    >>> pack_normals(np.float32([[[0, 0, 1]]]), fmt="bc3n")[0, 0].tolist()
    [255, 128, 255, 128]
    """
    if fmt not in _LAYOUT:
        raise ValueError(f"{fmt!r} is not a normal-map format; use one of {NORMAL_FORMATS}")
    if convention not in CONVENTIONS:
        raise ValueError(f"convention must be one of {CONVENTIONS}, not {convention!r}")
    n = np.asarray(unit_normals, dtype=np.float32)
    where, channels, fill = _LAYOUT[fmt]
    out = np.full((*n.shape[:2], channels), fill, dtype=np.uint8)
    if channels == 4:
        out[..., 3] = 255 if fmt != "bc3n" else 0
    for axis, channel in enumerate(where):
        if channel < 0:
            continue
        component = n[..., axis].copy()
        if axis == 1 and convention == "directx":
            np.negative(component, out=component)
        # As encode_normals: float noise around 0 is 0 (a rounding tie), then clip to -1..1.
        component[np.abs(component) < ZERO_SNAP] = 0
        np.clip(component, -1, 1, out=component)
        encode_component(component, out[..., channel], bits=8)
    return out


def _pad4(texels: npt.NDArray[np.uint8]) -> npt.NDArray[np.uint8]:
    h, w = texels.shape[:2]
    pad = ((0, -h % 4), (0, -w % 4)) + ((0, 0),) * (texels.ndim - 2)
    return np.ascontiguousarray(np.pad(texels, pad, mode="edge") if any(pad[0] + pad[1])
                                else texels)


def encode_texels(texels: npt.NDArray[np.uint8], *, fmt: str) -> bytes:
    """One level of packed 8-bit texels (:func:`pack_normals`, or (h, w) for bc4/r8) as bytes."""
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
        settings = ispc_texcomp.BC7EncSettings.from_profile(BC7_PROFILE)
        return bytes(ispc_texcomp.compress_blocks_bc7(surface, settings))
    import quicktex
    from quicktex.s3tc.bc3 import BC3Encoder
    from quicktex.s3tc.bc4 import BC4Encoder
    from quicktex.s3tc.bc5 import BC5Encoder

    raw = quicktex.RawTexture.frombytes(padded.tobytes(), pw, ph)
    encoder: Any = {"bc5": lambda: BC5Encoder(0, 1), "bc3n": lambda: BC3Encoder(5),
                    "bc4": lambda: BC4Encoder(0)}[fmt]()
    return bytes(encoder.encode(raw).tobytes())


def decode_texels(data: bytes, *, fmt: str, width: int, height: int) -> npt.NDArray[np.uint8]:
    """Bytes of one level back to 8-bit texels in RGBA order ((h, w, 4); (h, w, 2) for rg8,
    (h, w) for bc4/r8)."""
    info = FORMATS[fmt]
    if len(data) != info.level_bytes(width, height):
        raise ValueError(f"{fmt} {width} x {height} needs {info.level_bytes(width, height)} "
                         f"bytes, not {len(data)}")
    if not info.compressed:
        shape = (height, width) if info.texel == 1 else (height, width, info.texel)
        return np.frombuffer(data, dtype=np.uint8).reshape(shape).copy()
    import texture2ddecoder

    pw, ph = -(-width // 4) * 4, -(-height // 4) * 4
    decode = {"bc5": texture2ddecoder.decode_bc5, "bc3n": texture2ddecoder.decode_bc3,
              "bc7": texture2ddecoder.decode_bc7, "bc4": texture2ddecoder.decode_bc4}[fmt]
    bgra = np.frombuffer(decode(data, pw, ph), dtype=np.uint8).reshape(ph, pw, 4)
    rgba = bgra[:height, :width][..., [2, 1, 0, 3]]
    return np.ascontiguousarray(rgba[..., 0] if fmt == "bc4" else rgba)


CODE_TO_UNIT = np.arange(256, dtype=np.float32) * np.float32(2 / 255) - np.float32(1)
"""The 8-bit code -> component table of the conventions' decoding (a lookup is faster)."""


def unpack_normals(texels: npt.NDArray[np.uint8], *, fmt: str, convention: str = "opengl"
                   ) -> npt.NDArray[np.float32]:
    """Decoded texels to unit vectors, z rebuilt where ``fmt`` drops it (as a shader does).

    >>> flat = unpack_normals(pack_normals(np.float32([[[0, 0, 1]]]), fmt="bc5"), fmt="bc5")
    >>> [round(float(c), 3) for c in flat[0, 0]]
    [0.004, 0.004, 1.0]
    """
    h, w = texels.shape[:2]
    n = np.empty((h, w, 3), dtype=np.float32)
    x_channel = 3 if fmt == "bc3n" else 0
    n[..., 0] = CODE_TO_UNIT[texels[..., x_channel]]
    n[..., 1] = CODE_TO_UNIT[texels[..., 1]]
    if convention == "directx":
        n[..., 1] *= -1
    if FORMATS[fmt].z_rebuilt:
        xy2 = n[..., 0] * n[..., 0] + n[..., 1] * n[..., 1]
        n[..., 2] = np.sqrt(np.maximum(np.float32(0), 1 - xy2))
        # Where x² + y² > 1 the shader's z is 0 and (x, y) is not unit: renormalise just those.
        long = xy2 > 1
        if long.any():
            n[long, :2] /= np.sqrt(xy2[long])[:, None]
        return n
    n[..., 2] = CODE_TO_UNIT[texels[..., 2]]
    return normalise(n)


def encode_normal_levels(levels: list[npt.NDArray[np.float32]], *, fmt: str,
                         convention: str = "opengl") -> list[bytes]:
    """Every level of a chain of unit normals as ``fmt`` bytes, level 0 first."""
    return [encode_texels(pack_normals(lv, fmt=fmt, convention=convention), fmt=fmt)
            for lv in levels]


def decode_normal_levels(data: list[bytes], *, fmt: str, sizes: list[tuple[int, int]],
                         convention: str = "opengl") -> list[npt.NDArray[np.float32]]:
    """The inverse of :func:`encode_normal_levels`; ``sizes`` holds (height, width) per level."""
    return [unpack_normals(decode_texels(d, fmt=fmt, width=w, height=h), fmt=fmt,
                           convention=convention) for d, (h, w) in zip(data, sizes, strict=True)]
