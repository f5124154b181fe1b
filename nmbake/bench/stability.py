"""The stability tables of ``nmbake bench``: every method on the inputs where it breaks.

Each case runs for real; a cell says ``ok`` with what was measured, ``fallback`` with the rule
that applied, ``poor`` (valid output, large error), or ``fails`` / ``refused`` with how.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from nmbake.analytic import angle_deg, normals_from_gradients, quantise, wave_field
from nmbake.heightmap import NormalOptions, height_to_normal

H2N_FILTERS = ("auto", "central", "central4", "sobel", "scharr", "prewitt", "fft")
TAN_METHODS = ("mikktspace", "lengyel", "face")


def _h2n_cell(fn: Callable[[], tuple[np.ndarray, dict[str, Any]]],
              judge: Callable[[np.ndarray, dict[str, Any]], str]) -> str:
    """Run one stability case: ``ok ...``, ``fallback ...`` or ``fails: ...`` (with why)."""
    from nmbake.errors import NmbakeError

    try:
        out, report = fn()
    except NmbakeError as exc:
        return f"refused (exit {exc.exit_code}): {str(exc).split(';')[0]}"
    except Exception as exc:  # a crash is what this table exists to show
        return f"fails: {type(exc).__name__}: {exc}"
    if not np.isfinite(out).all():
        return "fails: non-finite output"
    return judge(out, report)


_FLAT_CODE = np.array([128, 128, 255], np.uint8)


def _flat_judge(out: np.ndarray, _: dict[str, Any]) -> str:
    return "ok: exactly (128, 128, 255)" if (out == _FLAT_CODE).all() else "fails: not flat"


def _err_judge(truth: np.ndarray, limit: float, crop: int = 0) -> Callable[
        [np.ndarray, dict[str, Any]], str]:
    inner = (slice(None), slice(crop, truth.shape[1] - crop))

    def judge(out: np.ndarray, _: dict[str, Any]) -> str:
        e = angle_deg(out[inner], truth[inner])
        rms = float(np.sqrt((e**2).mean()))
        word = "ok" if rms <= limit else "poor"
        return f"{word}: RMS {rms:.2f} deg, max {float(e.max()):.2f} deg"
    return judge


def _seam_judge(tiled: np.ndarray, single: np.ndarray) -> str:
    diff = np.abs(tiled.astype(np.int64) - np.tile(single, (2, 2, 1)).astype(np.int64))
    if diff.max() == 0:
        return "ok: tiles exactly (16-bit codes)"
    return f"ok: tiles within {diff.max()} code(s) at {(diff > 0).mean():.1e} of texels"


def _valid_judge(out: np.ndarray, report: dict[str, Any]) -> str:
    lengths = np.linalg.norm(out.astype(np.float64), axis=-1)
    if np.abs(lengths - 1).max() > 1e-4 or (out[..., 2] < 0).any():
        return "fails: non-unit or back-facing normals"
    clipped = report.get("clipped_min_z", 0)
    if clipped:
        return f"fallback: --min-z clamped {clipped} texels"
    return f"ok: unit, max tilt {report['max_tilt_deg']:.1f} deg"


def _h2n_inputs() -> dict[str, Any]:
    """The height fields of the failure cases."""
    rng = np.random.default_rng(0)
    # a smooth ramp (0.3 of an 8-bit step per texel) stored at 8 bit: banding
    ramp = np.tile(np.arange(512) * (0.3 / 255), (64, 1))
    ramp_truth = normals_from_gradients(np.full(ramp.shape, 0.3 / 255 * 40),
                                        np.zeros(ramp.shape))
    h, _, _, s = wave_field(64, min_wavelength=8, seed=11)
    bump = np.exp(-((np.arange(64) - 32.0) ** 2)[:, None] / 50 - ((np.arange(64) - 32.0)
                                                                   ** 2)[None, :] / 50)
    noise = rng.random((33, 47)).astype(np.float32)
    nan = np.zeros((16, 16), np.float32)
    nan[5, 5] = np.nan
    return {"ramp": ramp, "ramp_truth": ramp_truth, "waves": h, "wave_strength": s,
            "bump": bump, "noise": noise, "nan": nan}


def _h2n_options(name: str, **kw: Any) -> NormalOptions:
    edges = kw.pop("edges", "wrap" if name == "fft" else "clamp")
    if name.startswith("scales "):
        bands = tuple((float(b), 1.0) for b in name.split()[1].split(","))
        return NormalOptions(scales=bands, edges=edges, **kw)
    return NormalOptions(filter=name, edges=edges, **kw)


def _h2n_row(name: str, x: dict[str, Any]) -> dict[str, str]:
    """One filter's row: every case run for real and judged."""
    opts, h2n = _h2n_options, height_to_normal
    h, s, bump, noise = x["waves"], x["wave_strength"], x["bump"], x["noise"]
    row: dict[str, str] = {}
    row["flat (constant) height"] = _h2n_cell(
        lambda: h2n(np.full((32, 32), 77, np.uint8), options=opts(name, bits=8)), _flat_judge)
    row["8-bit banding (smooth ramp)"] = _h2n_cell(
        lambda: h2n(quantise(x["ramp"], 8), options=opts(
            name, strength=40.0, bits=32, signed=True)),
        _err_judge(x["ramp_truth"], 1.0, crop=8))
    row["extreme strength (S = 1e5)"] = _h2n_cell(
        lambda: h2n(bump.astype(np.float32), options=opts(
            name, strength=1e5, bits=32, signed=True)), _valid_judge)
    row["extreme strength with --min-z 0.2"] = _h2n_cell(
        lambda: h2n(bump.astype(np.float32), options=opts(
            name, strength=1e5, min_z=0.2, bits=32, signed=True)), _valid_judge)
    row["1 x 1 image"] = _h2n_cell(
        lambda: h2n(np.zeros((1, 1), np.uint8), options=opts(name)), _valid_judge)
    row["odd, non-square (33 x 47)"] = _h2n_cell(
        lambda: h2n(noise, options=opts(name, bits=32, signed=True)), _valid_judge)
    row["thin (1 x 64)"] = _h2n_cell(
        lambda: h2n(noise[:1], options=opts(name, bits=32, signed=True)), _valid_judge)
    wrap = opts(name, edges="wrap", strength=s, bits=16)
    row["wrap seam (tiled 2 x 2 vs tiled output)"] = _h2n_cell(
        lambda: h2n(np.tile(quantise(h, 16), (2, 2)), options=wrap),
        lambda out, _r: _seam_judge(out, h2n(quantise(h, 16), options=wrap)[0]))
    row["NaN in float heights"] = _h2n_cell(
        lambda: h2n(x["nan"], options=opts(name)), _valid_judge)
    return row


def h2n_stability(
    filters: tuple[str, ...] = (*H2N_FILTERS, "scales 2"),
) -> dict[str, dict[str, str]]:
    """Every height2normal filter on the cases where derivative filters break.

    Each case runs for real; a cell says ``ok`` with what was measured, ``fallback`` with the
    rule that applied, or ``fails`` / ``refused`` with how.
    """
    inputs = _h2n_inputs()
    return {name: _h2n_row(name, inputs) for name in filters}


def markdown_stability(title: str, table: dict[str, dict[str, str]]) -> str:
    """A method-by-case table (methods as rows)."""
    cases = list(next(iter(table.values())))
    lines = [f"## {title}", "", "| method | " + " | ".join(cases) + " |",
             "| --- | " + " | ".join("---" for _ in cases) + " |"]
    for method, row in table.items():
        cells = [row[c].replace("|", "/") for c in cases]
        lines.append(f"| {method} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"



def tan_stability() -> dict[str, dict[str, str]]:
    """Every tangent method on the inputs where tangent frames break."""
    quad_p = [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]]
    quad_t = [[0, 1, 2], [0, 2, 3]]
    up = [[0, 0, 1]] * 4
    cases: dict[str, dict[str, Any]] = {
        "zero UV area": dict(positions=quad_p, triangles=quad_t, normals=up,
                             uvs=[[0.5, 0.5]] * 4),
        "zero-UV triangle beside a good one": dict(
            positions=quad_p, triangles=quad_t, normals=up,
            uvs=[[0, 0], [1, 0], [1, 1], [1, 1]]),
        "sliver (collinear positions)": dict(
            positions=[[0, 0, 0], [1, 0, 0], [2, 0, 0]], triangles=[[0, 1, 2]],
            normals=[[0, 0, 1]] * 3, uvs=[[0, 0], [1, 0], [0, 1]]),
        "coincident vertices": dict(
            positions=[[0, 0, 0], [0, 0, 0], [0, 1, 0]], triangles=[[0, 1, 2]],
            normals=[[0, 0, 1]] * 3, uvs=[[0, 0], [1, 0], [0, 1]]),
        "normal parallel to the tangent": dict(
            positions=[[0, 0, 0], [1, 0, 0], [0, 1, 0]], triangles=[[0, 1, 2]],
            normals=[[1, 0, 0]] * 3, uvs=[[0, 0], [1, 0], [0, 1]]),
        "mirrored UVs (both halves)": dict(
            positions=[[-1, 0, 0], [0, 0, 0], [0, 1, 0], [-1, 1, 0], [1, 0, 0], [1, 1, 0]],
            triangles=[[0, 1, 2], [0, 2, 3], [1, 4, 5], [1, 5, 2]],
            normals=[[0, 0, 1]] * 6,
            uvs=[[1, 0], [0, 0], [0, 1], [1, 1], [1, 0], [1, 1]]),
        "NaN in UVs": dict(positions=quad_p, triangles=quad_t, normals=up,
                           uvs=[[0, 0], [1, 0], [np.nan, 1], [0, 1]]),
        "Inf in positions": dict(positions=[[0, 0, 0], [1, 0, 0], [1, np.inf, 0], [0, 1, 0]],
                                 triangles=quad_t, normals=up,
                                 uvs=[[0, 0], [1, 0], [1, 1], [0, 1]]),
    }
    return {method: {case: _tan_cell(method, case, kw) for case, kw in cases.items()}
            for method in TAN_METHODS}


def _tan_cell(method: str, case: str, kw: dict[str, Any]) -> str:
    """One case of :func:`tan_stability`: refused, fails, fallback or ok, and how."""
    from nmbake.errors import NmbakeError
    from nmbake.mesh import make_mesh
    from nmbake.tangents import mesh_with_tangents

    try:
        out, rep = mesh_with_tangents(make_mesh(**kw, name=case), method=method)
    except NmbakeError as exc:
        return f"refused (exit {exc.exit_code}): {str(exc).split(';')[0]}"
    except Exception as exc:  # what this table exists to show
        return f"fails: {type(exc).__name__}: {exc}"
    t = out.tangents
    n = out.normals / np.linalg.norm(out.normals, axis=1, keepdims=True)
    valid = (np.isfinite(t).all() and np.allclose(np.linalg.norm(t[:, :3], axis=1), 1,
                                                  atol=1e-5)
             and np.abs((t[:, :3] * n).sum(1)).max() < 1e-5
             and set(np.unique(t[:, 3]).tolist()) <= {-1.0, 1.0})
    if not valid:
        return "fails: invalid frame (zero, NaN, non-unit or w not +-1)"
    if rep["fallback_frames"]:
        return (f"fallback: {rep['fallback_frames']} corner(s) "
                f"({rep.get('fallback_from_neighbours', 0)} from neighbours, "
                f"{rep.get('fallback_from_axes', 0)} from axes)")
    signs = sorted({int(x) for x in t[:, 3]})
    return f"ok: w in {signs}, {rep['seams_split']} split"

