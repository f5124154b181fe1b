"""Make the bundled samples (run: python samples/make_samples.py); the files are deterministic,
so running it again rewrites them bit for bit.

``rock_height.png``: 512 x 512, 16-bit grey, tileable: a sum of periodic Gaussian bumps and
plane waves with known parameters, so its normals are known analytically too.

``crate_low.obj``: a low-poly rounded box (300 triangles, two segments per rounded edge) with
one UV chart per side (square charts in a 3 x 2 grid, ``v`` up) and smooth normals.

``crate_high.ply``: the same rounded box, finely sampled (40 x 40 quads per side, binary PLY,
no normals: readers compute smooth ones) and carved like a crate: a raised rim, a diagonal
brace and grooves between planks. It lies within 0.05 of the low box, well inside the bake's
default search distance (2% of the diagonal, 0.07), so every covered texel hits it.

``pebble.obj``: a lumpy icosphere (320 triangles) with no UVs, for ``nmbake unwrap``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

RADIUS = 0.2  # of the rounded edges; the box spans -1..1 on each axis
DETAIL = 0.04  # height of the rim and brace above the panels
# Each side: (outward axis, sign, s axis, t axis) with s x t = outward normal (UVs wind CCW).
SIDES = ((2, 1, 0, 1), (0, 1, 1, 2), (1, 1, 2, 0), (2, -1, 1, 0), (0, -1, 2, 1), (1, -1, 0, 2))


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


def rounded_box(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points ``q`` on the cube surface (max |q_i| = 1) mapped onto the rounded box, and its
    exact unit normals there: the inner box pushed out by ``RADIUS`` along the offset."""
    inner = np.clip(q, -(1 - RADIUS), 1 - RADIUS)
    off = q - inner
    n = off / np.linalg.norm(off, axis=1, keepdims=True)
    return inner + RADIUS * n, n


def side_grid(coords: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every side's grid over ``coords`` (a rising 1-D grid over -1..1): cube-surface points
    (6 (K+1)^2, 3), in-side coordinates (s, t) and quads (6 K^2, 4) into those points."""
    k = len(coords)
    s, t = np.meshgrid(coords, coords, indexing="xy")
    pts, st, quads = [], [], []
    for i, (axis, sign, sa, ta) in enumerate(SIDES):
        q = np.zeros((k * k, 3))
        q[:, axis] = sign
        q[:, sa] = s.ravel()
        q[:, ta] = t.ravel()
        pts.append(q)
        st.append(np.stack([s.ravel(), t.ravel()], 1))
        r, c = np.mgrid[0:k - 1, 0:k - 1]
        a = i * k * k + r * k + c
        quads.append(np.stack([a, a + 1, a + k + 1, a + k], -1).reshape(-1, 4))
    return np.concatenate(pts), np.concatenate(st), np.concatenate(quads)


def weld(q: np.ndarray, quads: np.ndarray, steps: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Merge points the sides share (on cube edges), keyed by their exact grid position."""
    keys = np.round((q + 1) * steps / 2).astype(np.int64)
    _, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    return first, inverse.reshape(-1)[quads], inverse.reshape(-1)


def crate_height(q: np.ndarray, st: np.ndarray) -> np.ndarray:
    """Carving in 0..1: rim and brace up, plank grooves down. The rim covers the rounded edges,
    so the sides agree wherever they meet."""
    def step(a: float, b: float, x: np.ndarray) -> np.ndarray:
        u = np.clip((x - a) / (b - a), 0, 1)
        return u * u * (3 - 2 * u)

    m = np.sort(np.abs(q), axis=1)[:, 1]  # the larger in-side coordinate
    rim = step(0.62, 0.72, m)
    brace = 1 - step(0.08, 0.14, np.abs(st[:, 0] - st[:, 1]) / np.sqrt(2))
    groove = sum(np.clip(1 - np.abs(st[:, 1] - t0) / 0.06, 0, 1) for t0 in (-0.31, 0.0, 0.31))
    up = np.maximum(rim, brace)
    return up - 0.5 * groove * (1 - up)


def crate_high(steps: int = 40) -> tuple[np.ndarray, np.ndarray]:
    """Positions (V, 3) float32 and quads (Q, 4) of the carved high box."""
    q, st, quads = side_grid(np.linspace(-1, 1, steps + 1))
    first, quads, _ = weld(q, quads, steps)
    h = crate_height(q, st)[first]
    p, n = rounded_box(q[first])
    return (p + DETAIL * h[:, None] * n).astype(np.float32), quads


def crate_low() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Positions, normals (V, 3), UVs (C, 2), and per-corner (position, uv) indices of the
    low box's quads (Q, 4, 2)."""
    a = 1 - RADIUS
    mid = a + RADIUS * np.tan(np.pi / 8)  # two equal-angle segments per rounded edge
    coords = np.array([-1, -mid, -a, a, mid, 1])
    q, st, quads = side_grid(coords)
    first, pos_quads, _ = weld(q, quads, 2 * 10**6)
    p, n = rounded_box(q[first])
    # square charts, 3 columns x 2 rows of cells a third of the map wide, a margin around each
    cell, margin = 1 / 3, 0.02
    side = np.repeat(np.arange(6), len(coords) ** 2)
    u0 = (side % 3) * cell + margin
    v0 = 1 - (side // 3 + 1) * cell + margin
    uv = np.stack([u0, v0], 1) + (st + 1) / 2 * (cell - 2 * margin)
    return p, n, uv, pos_quads, quads


def icosphere(subdivisions: int) -> tuple[np.ndarray, np.ndarray]:
    """Unit icosphere: vertices (V, 3) and triangles (F, 3), CCW from outside."""
    g = (1 + 5**0.5) / 2
    v = [(-1, g, 0), (1, g, 0), (-1, -g, 0), (1, -g, 0), (0, -1, g), (0, 1, g), (0, -1, -g),
         (0, 1, -g), (g, 0, -1), (g, 0, 1), (-g, 0, -1), (-g, 0, 1)]
    f = [(0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11), (1, 5, 9), (5, 11, 4),
         (11, 10, 2), (10, 7, 6), (7, 1, 8), (3, 9, 4), (3, 4, 2), (3, 2, 6), (3, 6, 8),
         (3, 8, 9), (4, 9, 5), (2, 4, 11), (6, 2, 10), (8, 6, 7), (9, 8, 1)]
    verts = [np.array(x, float) / np.linalg.norm(x) for x in v]
    cache: dict[tuple[int, int], int] = {}  # edge -> midpoint (a split edge never recurs)

    def mid(i: int, j: int) -> int:
        key = (min(i, j), max(i, j))
        if key not in cache:
            m = verts[i] + verts[j]
            verts.append(m / np.linalg.norm(m))
            cache[key] = len(verts) - 1
        return cache[key]

    for _ in range(subdivisions):
        f = [t for a, b, c in f for t in ((a, mid(a, b), mid(c, a)), (b, mid(b, c), mid(a, b)),
                                         (c, mid(c, a), mid(b, c)),
                                         (mid(a, b), mid(b, c), mid(c, a)))]
    return np.array(verts), np.array(f, np.int64)


def pebble() -> tuple[np.ndarray, np.ndarray]:
    """A flattened, lumpy icosphere: positions (V, 3) and triangles (F, 3)."""
    v, f = icosphere(2)
    lump = 1 + 0.08 * np.sin(3 * v[:, 0] + 1) * np.cos(2 * v[:, 1]) + 0.05 * np.sin(5 * v[:, 2])
    return v * lump[:, None] * np.array([1.0, 0.6, 0.8]), f


def write_obj(path: Path, pos: np.ndarray, faces: np.ndarray, *, uv: np.ndarray | None = None,
              normals: np.ndarray | None = None, name: str) -> None:
    """A plain OBJ: ``faces`` (F, K) index positions (and normals, the same index), or (F, K, 2)
    with a UV index per corner."""
    lines = [f"# {name}: made by samples/make_samples.py", f"o {name}"]
    lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in pos]
    lines += [f"vt {u:.6f} {v:.6f}" for u, v in (uv if uv is not None else [])]
    lines += [f"vn {x:.6f} {y:.6f} {z:.6f}" for x, y, z in (normals if normals is not None
                                                            else [])]
    for face in faces + 1:
        if uv is not None:
            lines.append("f " + " ".join(f"{p}/{t}/{p}" for p, t in face))
        elif normals is not None:
            lines.append("f " + " ".join(f"{p}//{p}" for p in face))
        else:
            lines.append("f " + " ".join(str(p) for p in face))
    path.write_text("\n".join(lines) + "\n")


def write_ply(path: Path, pos: np.ndarray, quads: np.ndarray) -> None:
    """Binary little-endian PLY: float32 positions, quads with ushort indices (the index range
    fits, and it halves the file)."""
    assert len(pos) < 2**16
    head = ("ply\nformat binary_little_endian 1.0\ncomment made by samples/make_samples.py\n"
            f"element vertex {len(pos)}\nproperty float x\nproperty float y\nproperty float z\n"
            f"element face {len(quads)}\nproperty list uchar ushort vertex_indices\n"
            "end_header\n")
    faces = np.zeros(len(quads), np.dtype([("n", "u1"), ("i", "<u2", (4,))]))
    faces["n"] = 4
    faces["i"] = quads
    path.write_bytes(head.encode("ascii") + pos.astype("<f4").tobytes() + faces.tobytes())


def write_rock(path: Path) -> None:
    import OpenImageIO as oiio

    pixels = np.floor(rock_height() * 65535 + 0.5).astype(np.uint16)
    out = oiio.ImageOutput.create(str(path))
    spec = oiio.ImageSpec(pixels.shape[1], pixels.shape[0], 1, oiio.UINT16)
    spec.attribute("oiio:ColorSpace", "Raw")
    spec.attribute("png:compressionLevel", 9)
    out.open(str(path), spec)
    out.write_image(pixels)
    out.close()


def main() -> None:
    here = Path(__file__).resolve().parent
    write_rock(here / "rock_height.png")
    p, n, uv, pos_quads, uv_quads = crate_low()
    write_obj(here / "crate_low.obj", p, np.stack([pos_quads, uv_quads], -1), uv=uv,
              normals=n, name="crate_low")
    hp, hq = crate_high()
    write_ply(here / "crate_high.ply", hp, hq)
    write_obj(here / "pebble.obj", *pebble(), name="pebble")
    for f in ("rock_height.png", "crate_low.obj", "crate_high.ply", "pebble.obj"):
        print(here / f)


if __name__ == "__main__":
    main()
