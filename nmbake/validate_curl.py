"""The green-channel test of :mod:`nmbake.validate`: the curl of a map's slope field.

A map made from a height field stores the slopes ``p = -x/z = S dh/dcol`` and
``q = y/z = S dh/drow`` (opengl); a gradient field has zero curl ``dp/drow - dq/dcol``. Read in
the wrong convention (``q`` negated) the curl is ``2 S d2h/dcol drow``, large wherever the
height varies along both axes; red and green swapped gives a Laplacian instead.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import numpy.typing as npt

from nmbake.mips import strips
from nmbake.validate_stats import median

CURL_TEXELS = 1 << 20
"""Maps larger than this are sampled for the curl test in 128 x 128 tiles spread evenly."""


def _dcol(f: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
    """d/dcol (unit gain, smoothed across the rows), on the interior (..., H-2, W-2)."""
    dc = f[..., :, 2:] - f[..., :, :-2]
    return (dc[..., :-2, :] + 2 * dc[..., 1:-1, :] + dc[..., 2:, :]) * np.float32(1 / 8)


def _drow(f: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
    """d/drow (unit gain, smoothed across the columns), on the interior (..., H-2, W-2)."""
    dr = f[..., 2:, :] - f[..., :-2, :]
    return (dr[..., :-2] + 2 * dr[..., 1:-1] + dr[..., 2:]) * np.float32(1 / 8)


def _erode(mask: npt.NDArray[np.bool_]) -> npt.NDArray[np.bool_]:
    """Interior (..., H-2, W-2) texels whose 3 x 3 neighbourhood is all True."""
    m = mask[..., :-2, :-2] & mask[..., :-2, 1:-1] & mask[..., :-2, 2:]
    m &= mask[..., 1:-1, :-2] & mask[..., 1:-1, 1:-1] & mask[..., 1:-1, 2:]
    m &= mask[..., 2:, :-2] & mask[..., 2:, 1:-1] & mask[..., 2:, 2:]
    return m


def curl_tiles(n: npt.NDArray[np.float32], valid: npt.NDArray[np.bool_], *, tile: int = 128,
               budget: int = CURL_TEXELS) -> tuple[npt.NDArray[np.float32],
                                                   npt.NDArray[np.bool_]]:
    """The whole map as one tile, or up to ``budget`` texels of evenly spread tiles, with
    the invalid texels' vectors zeroed (only in the tiles: no full-size copy of the map)."""
    H, W = valid.shape
    if H * W <= budget or H < tile + 2 or W < tile + 2:
        return np.where(valid[..., None], n, 0)[None], valid[None]
    count = max(1, budget // (tile + 2) ** 2)
    side = max(1, int(math.sqrt(count)))
    r0 = np.linspace(0, H - tile - 2, side).astype(np.intp)
    c0 = np.linspace(0, W - tile - 2, side).astype(np.intp)
    nt = np.stack([n[r:r + tile + 2, c:c + tile + 2] for r in r0 for c in c0])
    vt = np.stack([valid[r:r + tile + 2, c:c + tile + 2] for r in r0 for c in c0])
    nt[~vt] = 0
    return nt, vt


def curl_scores(n: npt.NDArray[np.float32], valid: npt.NDArray[np.bool_], *,
                noise: float) -> dict[str, Any]:
    """How far the slope field of ``n`` is from a gradient, for four channel readings.

    The derivatives are Sobel-like with the smoothing crossed, so that a field made with any
    separable kernel has exactly zero curl. Scores are medians of ``|curl|`` over texels
    where any reading shows structure above ``noise``.

    Returns
    -------
    dict
        ``scores`` per reading (``opengl``, ``directx``, ``swapped_opengl``,
        ``swapped_directx``) and ``texels`` (how many texels were used).
    """
    parts = [_tile_curls(n[t], valid[t]) for t in strips(len(n), valid[0].size)]
    curls = {k: np.concatenate([c[k] for c in parts]) for k in READINGS}
    out: dict[str, Any] = {"texels": 0, "scores": {}}
    if not len(curls["opengl"]):
        return out
    biggest = np.maximum.reduce(list(curls.values()))
    use = biggest > 3 * noise
    count = int(use.sum())
    out["texels"] = count
    if count:
        out["scores"] = {k: median(v if count == len(v) else v[use]) for k, v in curls.items()}
    return out


READINGS = ("opengl", "directx", "swapped_opengl", "swapped_directx")


def _tile_curls(n: npt.NDArray[np.float32], valid: npt.NDArray[np.bool_]
                ) -> dict[str, npt.NDArray[np.float32]]:
    """``|curl|`` of each reading at the eroded valid texels of a stack of tiles (a few at a
    time, so that the temporaries stay small and reused)."""
    x, y, z = n[..., 0], n[..., 1], n[..., 2]
    ok = valid & (z > 0.2)
    inv = np.where(ok, 1.0 / np.where(ok, z, 1), 0).astype(np.float32)
    p, q = -x * inv, y * inv
    ps, qs = -y * inv, x * inv  # red and green swapped
    inner = _erode(ok)
    curls = {}
    for name, (a, b) in {"": (p, q), "swapped_": (ps, qs)}.items():
        da_drow, db_dcol = _drow(a), _dcol(b)  # the curl needs only these two
        curls[name + "opengl"] = np.abs(da_drow - db_dcol)[inner]
        curls[name + "directx"] = np.abs(da_drow + db_dcol)[inner]
    return curls


def find_convention(n: npt.NDArray[np.float32], valid: npt.NDArray[np.bool_], *, bits: int,
                    is_float: bool, expected: str, min_confidence: float,
                    swapped: bool) -> dict[str, Any]:
    """The convention the map is in, from the better of its readings.

    ``n`` is decoded in the ``expected`` convention, so the reading called ``opengl`` is "as
    expected". Confidence is ``1 - best / worst``; below ``min_confidence`` the answer is
    ``undetermined``. ``swapped`` (z not in blue) rules out the red/green swap reading.

    Returns
    -------
    dict
        ``found``, ``confidence``, ``rg_swapped``, ``texels`` and ``scores``.
    """
    noise = 2.0 / (2**bits - 1) if not is_float else 2e-4
    curl = curl_scores(*curl_tiles(n, valid), noise=noise)
    scores = curl["scores"]
    out: dict[str, Any] = {"found": "undetermined", "confidence": 0.0, "rg_swapped": False,
                           "texels": curl["texels"], "scores": scores}
    min_texels = max(64, int(0.001 * min(int(valid.sum()), CURL_TEXELS)))
    if curl["texels"] < min_texels or not scores:
        return out
    pair = (scores["opengl"], scores["directx"])
    if min(scores["swapped_opengl"], scores["swapped_directx"]) < 0.25 * min(pair) and \
            not swapped:
        out["rg_swapped"] = True
        pair = (scores["swapped_opengl"], scores["swapped_directx"])
    best, worst = min(pair), max(pair)
    confidence = 1.0 - best / worst if worst > 0 else 0.0
    out["confidence"] = confidence
    if confidence >= min_confidence:
        as_expected = pair[0] <= pair[1]
        out["found"] = expected if as_expected else (
            "directx" if expected == "opengl" else "opengl")
    return out
