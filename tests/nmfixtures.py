"""Test assets of known truth for validate, preview and raster: maps and a two-chart mesh."""

from __future__ import annotations

import functools

import numpy as np

from nmbake.analytic import wave_field
from nmbake.encoding import encode_normals
from nmbake.heightmap import NormalOptions, height_to_normal
from nmbake.mesh import make_mesh
from nmbake.raster import interpolate_frames, rasterize
from nmbake.tangents import mesh_with_tangents


def height_map(size: int = 128, seed: int = 3):
    h, _, _, strength = wave_field(size, seed=seed)
    return h.astype(np.float32), strength


def wave_normal_map(size: int = 128, *, convention: str = "opengl", bits: int = 8,
                    seed: int = 3) -> np.ndarray:
    """A correct tangent-space map of an analytic height field (through height2normal)."""
    h, strength = height_map(size, seed)
    px, _ = height_to_normal(h, options=NormalOptions(strength=strength, convention=convention,
                                                      bits=bits, edges="wrap"))
    return px


def grid_atlas(n: int, jitter: float = 0.2, seed: int = 0):
    """A UV atlas tiling [0,1]^2 with 2 n^2 triangles, interior vertices jittered."""
    rng = np.random.default_rng(seed)
    g = np.linspace(0, 1, n + 1)
    u, v = np.meshgrid(g, g)
    uv = np.stack([u.ravel(), v.ravel()], 1)
    inner = (uv > 0).all(1) & (uv < 1).all(1)
    uv[inner] += rng.uniform(-jitter, jitter, (int(inner.sum()), 2)) / n
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
    c, d = idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    tris = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    return uv, tris


def two_chart_mesh(n: int = 16, *, mirror: bool = False):
    """A curved patch z = 0.15 sin(pi x) sin(pi y), cut at x = 0.5 into two UV charts.

    The left half maps straight into u 0.02..0.48; the right half is turned 90 degrees into
    u 0.52..0.98 (or, with ``mirror``, reflected instead, so its frames have w = -1). Normals
    are the analytic smooth ones, equal on both sides of the seam; tangents are MikkTSpace.
    """
    xs = np.linspace(0, 1, n + 1)
    half = n // 2
    positions, normals, uvs, index = [], [], [], {}

    def vertex(i: int, j: int, side: int) -> int:
        key = (i, j, side)
        if key not in index:
            x, y = xs[i], xs[j]
            z = 0.15 * np.sin(np.pi * x) * np.sin(np.pi * y)
            dzdx = 0.15 * np.pi * np.cos(np.pi * x) * np.sin(np.pi * y)
            dzdy = 0.15 * np.pi * np.sin(np.pi * x) * np.cos(np.pi * y)
            nrm = np.array([-dzdx, -dzdy, 1.0])
            positions.append([x, y, z])
            normals.append(nrm / np.linalg.norm(nrm))
            if side == 0:
                uvs.append([0.02 + 0.92 * x, 0.02 + 0.96 * y])
            elif mirror:
                uvs.append([0.52 + 0.46 * y, 0.02 + 1.92 * (x - 0.5)])
            else:
                uvs.append([0.52 + 0.46 * y, 0.98 - 1.92 * (x - 0.5)])
            index[key] = len(positions) - 1
        return index[key]

    tris = []
    for i in range(n):
        side = 0 if i < half else 1
        for j in range(n):
            a, b = vertex(i, j, side), vertex(i + 1, j, side)
            c, d = vertex(i + 1, j + 1, side), vertex(i, j + 1, side)
            tris += [[a, b, c], [a, c, d]]
    mesh = make_mesh(np.array(positions), np.array(tris), normals=np.array(normals),
                     uvs=np.array(uvs))
    out, _ = mesh_with_tangents(mesh)
    return out


def world_normal_field(p: np.ndarray, n: np.ndarray) -> np.ndarray:
    """A smooth 3-D field of bumped normals around the unit normals ``n`` at points ``p``."""
    nh = n / np.linalg.norm(n, axis=1, keepdims=True)
    d = np.stack([0.35 * np.sin(2 * np.pi * 2 * p[:, 0] + 0.3),
                  0.35 * np.cos(2 * np.pi * 1.5 * p[:, 1]),
                  np.zeros(len(p))], axis=1)
    d -= np.einsum("ij,ij->i", d, nh)[:, None] * nh
    t = nh + d
    return t / np.linalg.norm(t, axis=1, keepdims=True)


def bake_for_mesh(mesh, size: int = 128, *, bits: int = 8, fill=(0, 0, 0),
                  pad: bool = False) -> np.ndarray:
    """The tangent-space map whose shaded normals are :func:`world_normal_field` exactly.

    Per covered texel solve ``[T B N] n = target`` with the interpolated frame (DESIGN.md), so
    a renderer using those frames reproduces the target; the gutter is ``fill``, or with
    ``pad`` the nearest covered texel (the padding a baker adds for texture filtering).
    """
    r = rasterize(mesh.uvs, mesh.triangles, size, size)
    t, b, nn = interpolate_frames(r, mesh.triangles, mesh.normals, mesh.tangents)
    p = r.interpolate(mesh.positions, mesh.triangles).astype(np.float64)
    target = world_normal_field(p, nn.astype(np.float64))
    m = np.stack([t, b, nn], axis=2).astype(np.float64)  # columns T, B, N
    n = np.linalg.solve(m, target[:, :, None])[:, :, 0]
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    out = np.empty((size * size, 3), dtype=np.uint8 if bits == 8 else np.uint16)
    out[:] = fill
    out[r.index] = encode_normals(n, bits=bits)
    out = out.reshape(size, size, 3)
    if pad:
        from scipy.ndimage import distance_transform_edt

        _, (rows, cols) = distance_transform_edt(~r.mask, return_indices=True)
        out = out[rows, cols]
    return out


@functools.cache
def sphere_bakes(*, amplitude: float, bits: int):
    """A latitude-longitude sphere (MikkTSpace frames) and a bumpy sphere of ``amplitude``
    baked onto it in both spaces at 128 x 128, ``bits`` deep: ``(low, {space: map})``, made
    once per (amplitude, bits) for the whole run (the maps are read-only)."""
    from nmbake.analytic import bumpy_sphere, uv_sphere
    from nmbake.bake import BakeOptions, bake_normals

    p, t, n, uv = uv_sphere(16, 32)
    low, _ = mesh_with_tangents(make_mesh(p, t, normals=n, uvs=uv))
    hp, ht, hn = bumpy_sphere(4, amplitude=amplitude)
    high = make_mesh(hp, ht, normals=hn)
    maps = {s: encode_normals(bake_normals(low, high, options=BakeOptions(
        width=128, height=128, space=s)).normals, bits=bits) for s in ("tangent", "object")}
    for m in maps.values():
        m.flags.writeable = False
    return low, maps
