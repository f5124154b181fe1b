"""Displacement: a height map on a mesh, as the displaced surface would bake.

``height2normal --mesh`` uses it: instead of casting rays at a displaced copy of the mesh, the
displaced surface's normal is computed per texel from the height, its slopes and the mesh's
UV mapping, and expressed in the shader's frame as :func:`nmbake.bake.bake_normals` does.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from nmbake._bake_math import _interp32, to_tangent_space
from nmbake._bake_samples import sample_points
from nmbake.bake import BakeOptions, BakeResult, _pad
from nmbake.errors import InputError
from nmbake.mesh import Mesh


def _uv_derivatives(low: Mesh) -> tuple[npt.NDArray[np.bool_], tuple[Any, Any], tuple[Any, Any]]:
    """Per triangle: whether its UV mapping is invertible, and d/du, d/dv of the positions and
    of the normals through it."""
    c = low.triangles
    uv = low.uvs.astype(np.float64)[c]  # type: ignore[union-attr]
    du1, du2 = uv[:, 1, 0] - uv[:, 0, 0], uv[:, 2, 0] - uv[:, 0, 0]
    dv1, dv2 = uv[:, 1, 1] - uv[:, 0, 1], uv[:, 2, 1] - uv[:, 0, 1]
    det = du1 * dv2 - du2 * dv1
    ok = np.abs(det) > 1e-30
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)

    def d_uv(values: npt.NDArray[Any]) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        v = np.asarray(values, np.float64)[c]
        e1, e2 = v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]
        return ((e1 * dv2[:, None] - e2 * dv1[:, None]) * inv[:, None],
                (e2 * du1[:, None] - e1 * du2[:, None]) * inv[:, None])

    return ok, d_uv(low.positions), d_uv(low.normals)


def displacement_normals(
    gradients: tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]],
    heights: npt.NDArray[np.float32],
    low: Mesh,
    *,
    height_range: float,
    padding: int = BakeOptions.padding,
) -> BakeResult:
    """Tangent-space normals of the surface ``P + h n`` displaced along the mesh's normals.

    Parameters
    ----------
    gradients : (dh/dcol, dh/drow), each (H, W) float32
        Slopes of the 0..1 heights per texel, from any height2normal filter.
    heights : (H, W) float32
        The 0..1 heights themselves (the displacement moves points along a curved normal
        field, so the height, not only its slope, bends the surface).
    low : Mesh
        With ``uvs``, ``normals`` and ``tangents``.
    height_range : float
        World units of the full 0..1 height range.
    padding : int

    Notes
    -----
    Per texel, with ``n`` the unit interpolated normal and ``d/du``, ``d/dv`` taken on the
    triangle through its UV mapping: ``S_u = P_u + h_u n + h n_u``, ``S_v = P_v + h_v n + h n_v``
    and the displaced normal ``S_u x S_v`` (turned to ``n``'s side), expressed in the shader's
    frame exactly as :func:`bake_normals` does. The UV stretch of the mesh enters through
    ``P_u``, ``P_v``: the same height map is steeper where a texel covers less surface.
    """
    gx, gy = gradients
    H, W = gx.shape
    if low.uvs is None or low.normals is None or low.tangents is None:
        raise InputError("the mesh needs UVs, normals and tangents (run `nmbake tangents`)")
    texel, tri, bary, _ = sample_points(low.uvs, low.triangles, W, H)
    ok, (p_u, p_v), (n_u, n_v) = _uv_derivatives(low)
    table = np.concatenate([low.normals, low.tangents], axis=1).astype(np.float32)
    vals = _interp32(table, low.triangles, tri, bary).astype(np.float64)  # (7, N)
    nrm = vals[0:3].T
    length = np.linalg.norm(nrm, axis=1, keepdims=True)
    nhat = nrm / np.maximum(length, 1e-30)
    # derivative of the unit normal: the tangential part of dN, over |N|
    nu, nv = n_u[tri], n_v[tri]
    nu = (nu - (nu * nhat).sum(1, keepdims=True) * nhat) / np.maximum(length, 1e-30)
    nv = (nv - (nv * nhat).sum(1, keepdims=True) * nhat) / np.maximum(length, 1e-30)
    h = heights.reshape(-1)[texel].astype(np.float64)[:, None] * height_range
    hu = gx.reshape(-1)[texel].astype(np.float64)[:, None] * (height_range * W)
    hv = -gy.reshape(-1)[texel].astype(np.float64)[:, None] * (height_range * H)
    s_u = p_u[tri] + hu * nhat + h * nu
    s_v = p_v[tri] + hv * nhat + h * nv
    nd = np.cross(s_u, s_v)
    nd *= np.where((nd * nhat).sum(1) < 0, -1.0, 1.0)[:, None]  # mirrored UVs flip the cross
    bad = ~ok[tri] | ~np.isfinite(nd).all(axis=1)
    nd[bad] = nhat[bad]
    vec, singular = to_tangent_space(nd.T.astype(np.float32), vals[3:6].astype(np.float32),
                                     vals[6].astype(np.float32),
                                     vals[0:3].astype(np.float32))
    img = np.zeros((W * H, 3), np.float32)
    img[:, 2] = 1
    img[texel] = vec.T
    covered = np.zeros(W * H, bool)
    covered[texel] = True
    out = img.reshape(H, W, 3)
    if padding:
        out = _pad(out, covered.reshape(H, W), padding)
    report = {"size": [W, H], "texels_covered": int(covered.sum()),
              "degenerate_uv_texels": int(bad.sum()), "texels_singular_frame": singular,
              "height_range": height_range,
              "padding": padding}
    return BakeResult(normals=out, covered=covered.reshape(H, W),
                      missed=np.zeros((H, W), bool), report=report)
