"""The checks of :mod:`nmbake.validate` that need the mesh the map belongs to.

Each check takes the decoded map (:class:`~nmbake.validate.MapData`, rasterised into the
mesh's UV triangles), a :class:`MeshData` and the options, and returns one row. The mesh is
taken as given, in world space (the CLI applies :func:`nmbake.mesh.to_world`).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from typing import Any

import numpy as np
import numpy.typing as npt

from nmbake.validate_options import MapData, ValidateOptions
from nmbake.validate_report import (
    FAIL_FACING,
    FAIL_FRAME,
    FAIL_OVERLAP,
    Check,
    _r,
    _share,
    grade,
    info,
    verdict,
)
from nmbake.validate_stats import median, percentile


@dataclasses.dataclass
class MeshData:
    """The mesh with normals (and, for tangent space, frames), and its raster in the map."""

    mesh: Any
    raster: Any
    computed: bool  # tangents computed here (the mesh had none)
    ok: npt.NDArray[np.bool_]  # covered texels (raster order) that hold a value
    shaded: npt.NDArray[np.float32] | None = None

    @property
    def covered(self) -> int:
        return int(self.raster.n_covered)

    @functools.cached_property
    def frames(self) -> tuple[npt.NDArray[np.float32], ...]:
        from nmbake.raster import interpolate_frames

        return interpolate_frames(self.raster, self.mesh.triangles, self.mesh.normals,
                                  self.mesh.tangents)


MeshCheck = Callable[[MapData, MeshData, ValidateOptions], Check]


def check_gutter(m: MapData, g: MeshData, o: ValidateOptions) -> Check:
    total = m.failures.size
    return info("gutter", _share(g.raster.coverage == 0, total),
                "share of texels outside every UV triangle (not judged)",
                covered_texels=g.covered)


def check_uv_overlap(m: MapData, g: MeshData, o: ValidateOptions) -> Check:
    """Overlapping or stacked UVs: legitimate layouts (mirrored halves, instances), so a
    warning that names them; ``fail_overlap`` or ``strict`` make it fail."""
    overlap = g.raster.coverage > 1
    m.failures[overlap] |= FAIL_OVERLAP
    return grade("uv_overlap", _share(overlap, max(g.covered, 1)), warn=o.max_overlap,
                 fail=o.fail_overlap, strict=o.strict,
                 message="share of covered texels inside more than one UV triangle "
                         "(stacked or overlapping UVs share texels)",
                 texels=int(overlap.sum()))


def _invalid_frames(mesh: Any) -> npt.NDArray[np.bool_]:
    tan = mesh.tangents.astype(np.float64)
    nrm = mesh.normals.astype(np.float64)
    t3, w = tan[:, :3], tan[:, 3]
    nlen = np.linalg.norm(nrm, axis=1)
    tlen = np.linalg.norm(t3, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        ortho = np.abs(np.einsum("ij,ij->i", t3, nrm)) / (tlen * nlen)
    return ~(np.isfinite(tan).all(axis=1) & (np.abs(tlen - 1) <= 1e-2) & (ortho <= 1e-2)
             & (np.abs(np.abs(w) - 1) <= 1e-3))


def check_frames(m: MapData, g: MeshData, o: ValidateOptions) -> Check:
    """Unit T orthogonal to N and w = +-1 at every vertex."""
    invalid = _invalid_frames(g.mesh)
    bad_tri = invalid[g.mesh.triangles].any(axis=1)
    m.failures.reshape(-1)[g.raster.index[bad_tri[g.raster.triangle]]] |= FAIL_FRAME
    return grade("frames", _share(invalid, len(invalid)), warn=o.max_invalid_frames,
                 fail=o.fail_invalid_frames, strict=o.strict,
                 message="share of vertices with an invalid tangent frame"
                 + (" (tangents computed: the mesh had none)" if g.computed else ""),
                 invalid=int(invalid.sum()), computed=g.computed)


def _uv_winding(mesh: Any) -> npt.NDArray[np.float64]:
    uv = mesh.uvs.astype(np.float64)[mesh.triangles]
    return (uv[:, 1, 0] - uv[:, 0, 0]) * (uv[:, 2, 1] - uv[:, 0, 1]) - (
        uv[:, 1, 1] - uv[:, 0, 1]) * (uv[:, 2, 0] - uv[:, 0, 0])


def check_handedness(m: MapData, g: MeshData, o: ValidateOptions) -> Check:
    """MikkTSpace sets w from the UV winding alone: a flipped w mirrors the bitangent."""
    area = _uv_winding(g.mesh)
    wt = np.sign(g.mesh.tangents[:, 3][g.mesh.triangles])
    live = area != 0
    wrong = live & ((wt != np.sign(area)[:, None]).any(axis=1))
    m.failures.reshape(-1)[g.raster.index[wrong[g.raster.triangle]]] |= FAIL_FRAME
    return grade("handedness", _share(wrong, int(live.sum())), warn=o.max_wrong_handedness,
                 fail=o.fail_wrong_handedness, strict=o.strict,
                 message="share of UV triangles whose w disagrees with their UV winding",
                 triangles=int(wrong.sum()))


def check_mirrored(m: MapData, g: MeshData, o: ValidateOptions) -> Check:
    mirrored = (g.mesh.tangents[:, 3][g.mesh.triangles] < 0).any(axis=1)[g.raster.triangle]
    share = _share(mirrored, max(g.covered, 1))
    if o.max_mirrored is None:
        return info("mirrored", share,
                    "share of covered texels on mirrored charts (w < 0; not judged)")
    return grade("mirrored", share, warn=None, fail=o.max_mirrored, strict=False,
                 message="share of covered texels on mirrored charts (w < 0)")


def _shaded(m: MapData, g: MeshData) -> npt.NDArray[np.float32]:
    """The shaded normals at the covered texels (the conventions' frame), computed once."""
    if g.shaded is None:
        from nmbake.raster import shade

        t, b, nn = g.frames
        g.shaded = shade(m.n.reshape(-1, 3)[g.raster.index], t, b, nn)
    return g.shaded


def check_facing(m: MapData, g: MeshData, o: ValidateOptions) -> Check:
    """The shaded normal points out of the surface: one facing in is black under any light."""
    facing = np.einsum("ij,ij->i", _shaded(m, g), g.frames[2])
    back = g.ok & ~(facing > 0)
    m.failures.reshape(-1)[g.raster.index[back]] |= FAIL_FACING
    return grade("facing", _share(back, max(int(g.ok.sum()), 1)), warn=o.max_backfacing,
                 fail=o.fail_backfacing, strict=o.strict,
                 message="share of covered texels whose shaded normal faces into the surface",
                 texels=int(back.sum()))


def check_mesh_normals(m: MapData, g: MeshData, o: ValidateOptions) -> Check:
    """Object space: each texel's normal against the mesh's own normal there."""
    nn = g.raster.interpolate(g.mesh.normals, g.mesh.triangles)
    nn /= np.maximum(np.linalg.norm(nn, axis=1, keepdims=True), np.float32(1e-12))
    nmap = m.n.reshape(-1, 3)[g.raster.index]
    nmap = nmap / np.maximum(np.linalg.norm(nmap, axis=1, keepdims=True), np.float32(1e-12))
    cos = np.clip(np.einsum("ij,ij->i", nmap, nn), -1, 1)
    away = g.ok & ~(cos > 0)
    m.failures.reshape(-1)[g.raster.index[away]] |= FAIL_FACING
    angle = np.degrees(np.arccos(cos[g.ok])) if g.ok.any() else np.zeros(1)
    return grade("mesh_normals", _share(away, max(int(g.ok.sum()), 1)),
                 warn=o.max_mesh_disagree, fail=o.fail_mesh_disagree, strict=o.strict,
                 message="share of covered texels more than 90 degrees from the mesh's normal "
                         "(a tangent-space map, or the wrong mesh)",
                 median_deg=_r(median(angle), 3), p95_deg=_r(percentile(angle, 95), 3))


MESH_CHECKS: dict[str, tuple[MeshCheck, ...]] = {
    "tangent": (check_gutter, check_uv_overlap, check_frames, check_handedness,
                check_mirrored, check_facing),
    "object": (check_gutter, check_uv_overlap, check_mesh_normals),
}
"""The checks against a mesh, per space, in report order (tangent space adds ``seams``)."""


def mesh_checks(m: MapData, mesh: Any, o: ValidateOptions) -> list[Check]:
    """Every check of ``o.space`` against ``mesh`` (rows in report order)."""
    if mesh.uvs is None or m.raster is None:
        return [verdict("mesh_uvs", 0, None, False,
                        "the mesh has no UVs, so the map cannot belong to it")]
    g = _mesh_data(m, mesh, tangent=o.space == "tangent")
    rows = [run(m, g, o) for run in MESH_CHECKS[o.space]]
    if o.space == "tangent":
        from nmbake.validate_seams import check_seams

        rows.append(check_seams(m, g, _shaded(m, g), o))
    return rows


def _mesh_data(m: MapData, mesh: Any, *, tangent: bool) -> MeshData:
    if mesh.normals is None:
        from nmbake.mesh import smooth_normals

        mesh = mesh.replace(normals=smooth_normals(mesh.positions, mesh.triangles))
    raster, computed = m.raster, False
    if tangent and mesh.tangents is None:
        from nmbake.raster import rasterize
        from nmbake.tangents import mesh_with_tangents

        before = mesh.uvs[mesh.triangles]
        mesh, _ = mesh_with_tangents(mesh)
        computed = True
        # The raster depends only on each corner's UV, in triangle order: the split vertices
        # usually keep both, and then the map's raster is this mesh's too.
        if not np.array_equal(mesh.uvs[mesh.triangles], before):
            H, W = m.failures.shape
            raster = rasterize(mesh.uvs, mesh.triangles, W, H)
    return MeshData(mesh, raster, computed, m.valid.reshape(-1)[raster.index])
