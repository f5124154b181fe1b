"""The bake's report, and why a bake whose rays mostly missed failed (from the two meshes'
world-space bounding boxes)."""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt


def bake_report(o: Any, low: Any, high: Any, stats: dict[str, Any],
                pairing: dict[str, Any], phases: dict[str, float], *, covered: int, n: int,
                n_missed: int, n_lonely: int, n_singular: int, fraction: float
                ) -> dict[str, Any]:
    """The report of a bake with options ``o`` of ``low`` (:class:`~nmbake.bake.LowSamples`)
    onto ``high`` (:class:`~nmbake._bake_rays.HighSurface`), with its warning lines."""
    warnings = []
    # what an unbaked texel holds: object space fills it with the low surface's own normal
    unbaked = "flat" if o.space == "tangent" else "the low surface's own normal"
    if n_missed:
        warnings.append(f"{100 * fraction:.2g}% of the covered texels ({n_missed}) missed the "
                        f"high mesh and are {unbaked} in the map; see them with --miss-mask, "
                        f"and {_remedy(low)}")
    if n_singular:
        warnings.append(f"{n_singular} covered texels ({100 * n_singular / max(covered, 1):.2g}%) "
                        "were hit only where the low mesh's tangent frame is singular (zero "
                        "tangents or normals, or tangents along the normal, as tools write "
                        "them for degenerate UVs) and are flat in the map; recompute the "
                        "tangents (`nmbake tangents`) or fix those UVs")
    if pairing.get("unmatched_low_parts") or pairing.get("unmatched_high_parts"):
        warnings.append("--match name: parts without a partner: low "
                        f"{', '.join(pairing['unmatched_low_parts']) or '(none)'}; high "
                        f"{', '.join(pairing['unmatched_high_parts']) or '(none)'} (low parts "
                        f"without one are not baked: {unbaked})")
    busy = stats["cast_thread_seconds"]
    return {
        "size": [o.width, o.height], "samples": o.samples,
        "projection": "cage" if _is_cage(low) else o.projection, "space": o.space,
        "extrusion": low.extrusion, "max_front": low.front, "max_rear": low.rear,
        "padding": o.padding, "match": o.match, **pairing,
        "texels_covered": covered, "texels_conservative": int(n - low.n_fine),
        "texels_missed": n_missed, "texels_unmatched": n_lonely,
        "texels_singular_frame": n_singular,
        "missed_fraction": round(fraction, 6), "max_missed": o.max_missed,
        "uv_overlap_subsamples": low.uv_overlap, "rays": int(stats["rays"]),
        "backface_steps": int(stats["backface_steps"]), "threads": stats["threads"],
        "high_triangles": high.n_triangles, "low_triangles": int(len(low.triangles)),
        "bbox_low": low.bbox.tolist(), "bbox_high": high.bbox.tolist(),
        "phases": {k: round(v, 4) for k, v in phases.items()},
        # the names of earlier reports (nmbake bench reads them)
        "raster_seconds": round(phases["rasterise"], 4),
        "setup_seconds": round(phases["bvh"], 4), "trace_seconds": round(phases["cast"], 4),
        "shade_seconds": round(phases["shade"] + phases["pad"], 4),
        # the batches' time summed over threads, each batch one span from its rays' set-up to
        # its shaded normals on both Embree paths: rays per second per busy core
        "cast_thread_seconds": round(busy, 4),
        "rays_per_second_per_core": stats["rays"] / max(busy, 1e-9),
        "warnings": warnings,
    }


def _is_cage(low: Any) -> bool:
    from nmbake._bake_kernels import CAGE  # not at import: the module brings numba in

    return bool(low.mode == CAGE)


def _remedy(low: Any) -> str:
    """What reaches the high surface: a cage's rays start at the cage (no --extrusion) and
    search --max-distance's REAR past the low surface."""
    if _is_cage(low):
        return "push the --cage out past the high surface, or raise --max-distance's REAR"
    return "raise --extrusion or --max-distance, or give a --cage"


def _box(b: npt.NDArray[np.float64]) -> str:
    return "({:.4g}, {:.4g}, {:.4g})..({:.4g}, {:.4g}, {:.4g})".format(*b.reshape(-1))


def _axes_swapped(a: Any, b: Any, tol: float = 0.1) -> bool:
    """Whether boxes ``a`` and ``b`` have the same extents in some other order of the axes and
    not in this one (a Y-up file against a Z-up one)."""
    sa, sb = (np.asarray(x[1], np.float64) - np.asarray(x[0], np.float64) for x in (a, b))
    scale = max(float(sa.max()), float(sb.max()), 1e-30)
    same_sorted = float(np.abs(np.sort(sa) - np.sort(sb)).max()) <= tol * scale
    return same_sorted and float(np.abs(sa - sb).max()) > tol * scale


def missed_message(fraction: float, n_missed: int, n_covered: int, max_missed: float,
                   low: Any, high: Any, names: tuple[str | None, str | None]) -> str:
    """Why most rays missed, from the two world-space bounding boxes."""
    lname, hname = names[0] or "the low mesh", names[1] or "the high mesh"
    d_low = float(np.linalg.norm(low.bbox[1] - low.bbox[0]))
    d_high = float(np.linalg.norm(high.bbox[1] - high.bbox[0]))
    ratio = d_high / max(d_low, 1e-30)
    reach = max(low.front, low.rear)
    apart = (low.bbox[0] - reach > high.bbox[1]).any() or (high.bbox[0] > low.bbox[1] + reach
                                                           ).any()
    if not 2 / 3 < ratio < 3 / 2:
        cause = (f"their sizes differ by a factor of ~{ratio:.3g} (bounding-box diagonals "
                 f"{d_high:.4g} and {d_low:.4g}): the units differ (100: m and cm; 2.54: inches "
                 "and cm); scale one when exporting")
    elif _axes_swapped(low.bbox, high.bbox):
        cause = ("their extents match only with the axes exchanged: one was exported Y up and "
                 "the other Z up (Blender's OBJ and glTF exporters turn Z up into Y up by "
                 "default); export both with the same up axis")
    elif apart:
        cause = ("they do not overlap: a node transform or the export moved one of them "
                 "(nmbake bakes in world space, every glTF node applied), the axes differ "
                 "(Y up against Z up), or it is the wrong file")
    elif _is_cage(low):
        cause = (f"the high surface lies outside the cage or further than {low.rear:.4g} "
                 f"inside the low surface: {_remedy(low)}")
    else:
        cause = (f"the surfaces lie further apart than the search distance ({low.front:.4g} "
                 f"out, {low.rear:.4g} in): {_remedy(low)}")
    return (f"{100 * fraction:.0f}% of the {n_covered} covered texels missed {hname} (more "
            f"than --max-missed {max_missed:g}); {lname} spans {_box(low.bbox)}, {hname} "
            f"{_box(high.bbox)}: {cause}; no map written")
