"""Small per-vertex and per-sample arithmetic of the bake: averaged normals (the rays' cage),
interpolation by the compiled rule, and the shader's tangent frame."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from nmbake.tangents import weld_vertices


def averaged_normals(positions: npt.NDArray[np.float32],
                     normals: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
    """Per vertex, the mean of the normals of every vertex at exactly the same position.

    Rays along these stay continuous across hard edges and UV seams (the cage is closed).
    """
    inv, count = weld_vertices(positions)
    acc = np.zeros((count, 3), np.float64)
    np.add.at(acc, inv, normals.astype(np.float64))
    out = acc[inv]
    length = np.linalg.norm(out, axis=1, keepdims=True)
    return np.where(length > 0, out / np.maximum(length, 1e-300), normals).astype(np.float32)


def _interp32(table: npt.NDArray[np.float32], triangles: npt.NDArray[np.int64],
              tri: npt.NDArray[np.int64], bary: npt.NDArray[np.float32]
              ) -> npt.NDArray[np.float32]:
    """Per-vertex columns ``table`` (V, C) interpolated at (triangle, barycentrics) samples,
    by the same compiled rule as the bake's own samples. Returns (C, N) float32."""
    from nmbake import _bake_kernels as k

    out = np.empty((np.shape(table)[1], len(tri)), np.float32)
    k.interpolate(np.ascontiguousarray(table, np.float32),
                  np.ascontiguousarray(triangles, np.int64), np.ascontiguousarray(tri, np.int64),
                  np.ascontiguousarray(bary, np.float32), out)
    return out


def _unit(v: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    length = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.maximum(length, 1e-300)


def to_tangent_space(n: npt.NDArray[np.float32], t: npt.NDArray[np.float32],
                     w: npt.NDArray[np.float32], nn: npt.NDArray[np.float32]
                     ) -> tuple[npt.NDArray[np.float32], int]:
    """Normals in the frame a MikkTSpace shader builds from interpolated ``t``, ``w``, ``nn``.

    All (3, N) (``w``: (N,)), float32. ``B = sign(w) cross(nn, t)`` and ``M = [t B nn]``
    (interpolated, not renormalised); the result ``normalize(M^-1 n)`` is the exact inverse of
    the shader's ``normalize(x t + y B + z nn)``. Columns whose frame is singular get
    (0, 0, 1); the second value counts them (flat texels a report must own up to).

    >>> e = np.eye(3, dtype=np.float32)
    >>> r, singular = to_tangent_space(np.array([[0.0], [0.6], [0.8]], np.float32), e[:, :1],
    ...                                np.ones(1, np.float32), e[:, 2:])
    >>> [round(float(x), 6) for x in r[:, 0]], singular
    ([0.0, 0.6, 0.8], 0)
    """
    from nmbake import _bake_kernels as k

    f32 = np.float32
    out = np.empty((3, n.shape[1]), f32)
    singular = k.to_tangent(np.asarray(n, f32), np.asarray(t, f32), np.asarray(w, f32),
                            np.asarray(nn, f32), out)
    return out, int(singular)
