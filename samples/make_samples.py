"""Make the bundled sample height maps (run: python samples/make_samples.py).

``rock_height.png``: 512 x 512, 16-bit grey, tileable: a sum of periodic Gaussian bumps and
plane waves with known parameters, so its normals are known analytically too.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def rock_height(size: int = 512, seed: int = 7) -> np.ndarray:
    """A tileable height field in 0..1, float64."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:size, 0:size].astype(np.float64) / size
    h = np.zeros((size, size))
    for _ in range(40):
        cx, cy = rng.random(2)
        r = rng.uniform(0.02, 0.08)
        # periodic distance, so the map tiles
        dx = (x - cx + 0.5) % 1.0 - 0.5
        dy = (y - cy + 0.5) % 1.0 - 0.5
        h += rng.uniform(0.3, 1.0) * np.exp(-(dx**2 + dy**2) / (2 * r**2))
    for kx, ky, amp in ((3, 1, 0.15), (-2, 5, 0.1), (7, -4, 0.05)):
        h += amp * np.sin(2 * np.pi * (kx * x + ky * y))
    h -= h.min()
    return h / h.max()


def main() -> None:
    import OpenImageIO as oiio

    here = Path(__file__).resolve().parent
    path = here / "rock_height.png"
    pixels = np.floor(rock_height() * 65535 + 0.5).astype(np.uint16)
    out = oiio.ImageOutput.create(str(path))
    spec = oiio.ImageSpec(pixels.shape[1], pixels.shape[0], 1, oiio.UINT16)
    spec.attribute("oiio:ColorSpace", "Raw")
    spec.attribute("png:compressionLevel", 9)
    out.open(str(path), spec)
    out.write_image(pixels)
    out.close()
    print(path)


if __name__ == "__main__":
    main()
