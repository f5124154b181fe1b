"""``nmbake bench tangents``: each method against the analytic torus and the MikkTSpace C
reference, with gltf-transform as the peer."""

from __future__ import annotations

import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from nmbake.bench import best_time
from nmbake.bench.peers import gltf_transform_tangents, markdown_gltf_transform

TAN_METHODS = ("mikktspace", "lengyel", "face")
REFERENCE_MESHES = ("cube", "cube_flat", "sphere", "mirror_grid", "degenerate_uv", "doomcone",
                    "doomcone_smooth", "crangeract", "tangeract", "obliterated",
                    "rancid_geometry")


def find_reference() -> Path | None:
    """``shared/reference/mikktspace`` beside the repository or the working folder, if any."""
    here = Path(__file__).resolve()
    for base in (here.parents[3], Path.cwd().parent, Path.cwd()):
        cand = base / "shared" / "reference" / "mikktspace"
        if cand.is_dir():
            return cand
    return None


def _angles(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    a = a.astype(np.float64)
    b = b.astype(np.float64)
    return np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=1), (a * b).sum(1)))


def tan_accuracy(*, refinements: tuple[int, ...] = (16, 32, 64, 128),
                 time_quads: int = 256) -> list[dict[str, Any]]:
    """Every method against the exact dP/du of a parametric torus as it is refined (vertices
    off the u seam), and its time per million triangles on a ``time_quads`` torus."""
    from nmbake.analytic import torus
    from nmbake.tangents import compute_tangents

    rows = []
    tp, tn, tuv, ttri, _, _ = torus(time_quads, time_quads // 2)
    for method in TAN_METHODS:
        t = best_time(lambda m=method: compute_tangents(tp, tn, tuv, ttri, method=m), 3)
        per_m = t / (len(ttri) / 1e6)
        for n in refinements:
            p, nrm, uv, tri, dpdu, interior = torus(n, n // 2)
            tang, src, _, _ = compute_tangents(p, nrm, uv, tri, method=method)
            err = _angles(tang[:, :3], dpdu[src])[interior[src]]
            rows.append({"method": method, "quads_around": n, "triangles": len(tri),
                         "rms_deg": float(np.sqrt((err**2).mean())),
                         "max_deg": float(err.max()), "seconds_per_mtri": per_m})
    return rows


def tan_reference(reference: Path | None = None) -> list[dict[str, Any]] | None:
    """Every method against the C MikkTSpace outputs, at the corners the issue compares
    (non-degenerate in 3D and UV, reference tangent unit and orthogonal to the normal)."""
    from nmbake.tangents import compute_corner_frames

    ref = reference or find_reference()
    if ref is None:
        return None
    rows = []
    for method in TAN_METHODS:
        worst, total, count, flips = 0.0, 0.0, 0, 0
        for name in REFERENCE_MESHES:
            path = ref / f"{name}.npz"
            if not path.exists():
                continue
            with np.load(path) as d:
                pos, nrm, uv = d["position"], d["normal"], d["uv"]
                rt, rw = d["tangent"].reshape(-1, 3), d["sign"].reshape(-1)
            f = len(pos)
            frames, _, _ = compute_corner_frames(pos.reshape(-1, 3), nrm.reshape(-1, 3),
                                                 uv.reshape(-1, 2),
                                                 np.arange(3 * f).reshape(f, 3), method=method)
            mine = frames.reshape(-1, 4)
            p = pos.astype(np.float64)
            t = uv.astype(np.float64)
            a3 = np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
            auv = ((t[:, 1, 0] - t[:, 0, 0]) * (t[:, 2, 1] - t[:, 0, 1])
                   - (t[:, 1, 1] - t[:, 0, 1]) * (t[:, 2, 0] - t[:, 0, 0]))
            n = nrm.reshape(-1, 3).astype(np.float64)
            nl = np.linalg.norm(n, axis=1)
            nu = n / np.where(nl > 0, nl, 1)[:, None]
            rl = np.linalg.norm(rt, axis=1)
            ok = (np.repeat((a3 > 0) & (auv != 0), 3) & (np.abs(rl - 1) < 1e-4)
                  & (np.abs((rt * nu).sum(1)) < 1e-4) & (nl > 0))
            ang = _angles(mine[ok, :3], rt[ok])
            worst = max(worst, float(ang.max(initial=0)))
            total += float(ang.sum())
            count += int(ok.sum())
            flips += int((np.sign(mine[ok, 3]) != np.sign(rw[ok])).sum())
        rows.append({"method": method, "corners": count, "mean_deg": total / max(count, 1),
                     "max_deg": worst, "sign_mismatches": flips})
    return rows


def measure_tangents(*, quick: bool = False, reference: Path | None = None,
                 progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    say = progress or (lambda _msg: None)
    say("tangents accuracy and speed")
    acc = tan_accuracy(refinements=(16, 32) if quick else (16, 32, 64, 128),
                       time_quads=64 if quick else 512)
    say("tangents against the C reference")
    ref = tan_reference(reference)
    say("tangents peer: gltf-transform")
    peer = gltf_transform_tangents(refinements=(16, 32) if quick else (16, 32, 64, 128),
                                   time_quads=64 if quick else 512, repeats=1 if quick else 3,
                                   nmbake_exe=[sys.executable, "-m", "nmbake"])
    return {"accuracy": acc, "reference": ref, "peers": {"gltf_transform": peer}}


def markdown_tangents(res: dict[str, Any]) -> str:
    lines = ["## tangents", "",
             "Against the exact dP/du of a parametric torus (vertices off the u seam), RMS / max "
             "degrees, and time per million triangles (computation alone):", ""]
    acc = res["accuracy"]
    ns = sorted({r["quads_around"] for r in acc})
    lines.append("| method | s per M triangles | " + " | ".join(f"{n} quads" for n in ns) + " |")
    lines.append("| --- | ---: | " + " | ".join("---:" for _ in ns) + " |")
    for m in dict.fromkeys(r["method"] for r in acc):
        rs = [next(r for r in acc if r["method"] == m and r["quads_around"] == n) for n in ns]
        lines.append(f"| {m} | {rs[0]['seconds_per_mtri']:.2f} | "
                     + " | ".join(f"{r['rms_deg']:.3f} / {r['max_deg']:.3f}" for r in rs) + " |")
    lines += markdown_gltf_transform(res, ns)
    ref = res.get("reference")
    lines.append("")
    if ref:
        lines += ["Against the C MikkTSpace reference (11 meshes; corners of non-degenerate "
                  "triangles where it gives a unit tangent orthogonal to the normal):", "",
                  "| method | corners | mean deg | max deg | sign mismatches |",
                  "| --- | ---: | ---: | ---: | ---: |"]
        for r in ref:
            lines.append(f"| {r['method']} | {r['corners']} | {r['mean_deg']:.4f} | "
                         f"{r['max_deg']:.4f} | {r['sign_mismatches']} |")
    else:
        lines.append("The C MikkTSpace reference (shared/reference/mikktspace) was not found.")
    return "\n".join(lines) + "\n"
