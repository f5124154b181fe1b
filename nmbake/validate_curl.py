"""The green-channel test of :mod:`nmbake.validate`: the curl of a map's slope field.

A map made from a height field stores the slopes ``p = -x/z = S dh/dcol`` and
``q = y/z = S dh/drow`` (opengl); a gradient field has zero curl ``dp/drow - dq/dcol``. Read in
the wrong convention (``q`` negated) the curl is ``2 S d2h/dcol drow``, large wherever the
height varies along both axes; red and green swapped gives a Laplacian instead.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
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


Tiles = Iterator[tuple[npt.NDArray[np.float32], npt.NDArray[np.bool_]]]


def curl_tiles(n: npt.NDArray[np.float32], valid: npt.NDArray[np.bool_], *, tile: int = 128,
               budget: int = CURL_TEXELS) -> Tiles:
    """The whole map as one tile, or up to ``budget`` texels of evenly spread tiles, with
    the invalid texels' vectors zeroed; stacks of a few tiles at a time (small temporaries
    in the curl, reused, and no full-size copy of the map)."""
    H, W = valid.shape
    if H * W <= budget or H < tile + 2 or W < tile + 2:
        yield np.where(valid[..., None], n, 0)[None], valid[None]
        return
    count = max(1, budget // (tile + 2) ** 2)
    side = max(1, int(math.sqrt(count)))
    r0 = np.linspace(0, H - tile - 2, side).astype(np.intp)
    c0 = np.linspace(0, W - tile - 2, side).astype(np.intp)
    origins = [(r, c) for r in r0 for c in c0]
    for batch in strips(len(origins), (tile + 2) ** 2):
        nt = np.stack([n[r:r + tile + 2, c:c + tile + 2] for r, c in origins[batch]])
        vt = np.stack([valid[r:r + tile + 2, c:c + tile + 2] for r, c in origins[batch]])
        nt[~vt] = 0
        yield nt, vt


def curl_scores(tiles: Tiles, *, noise: float) -> dict[str, Any]:
    """How far the slope field of the ``tiles`` (:func:`curl_tiles`) is from a gradient, for
    four channel readings.

    The derivatives are Sobel-like with the smoothing crossed, so that a field made with any
    separable kernel has exactly zero curl. Scores are medians of ``|curl|`` over texels
    where any reading shows structure above ``noise``.

    Returns
    -------
    dict
        ``scores`` per reading (``opengl``, ``directx``, ``swapped_opengl``,
        ``swapped_directx``) and ``texels`` (how many texels were used).
    """
    kept: dict[str, list[npt.NDArray[np.float32]]] = {k: [] for k in READINGS}
    for nt, vt in tiles:
        curls = _tile_curls(nt, vt)
        biggest = np.maximum(curls[READINGS[0]], curls[READINGS[1]])
        for k in READINGS[2:]:
            np.maximum(biggest, curls[k], out=biggest)
        use = biggest > 3 * noise
        for k in READINGS:
            kept[k].append(curls[k][use])
    used = {k: np.concatenate(v) for k, v in kept.items()}
    count = len(used[READINGS[0]])
    out: dict[str, Any] = {"texels": count, "scores": {}}
    if count:
        out["scores"] = {k: median(v) for k, v in used.items()}
    return out


READINGS = ("opengl", "directx", "swapped_opengl", "swapped_directx")


def _tile_curls(n: npt.NDArray[np.float32], valid: npt.NDArray[np.bool_]
                ) -> dict[str, npt.NDArray[np.float32]]:
    """``|curl|`` of each reading at the eroded valid texels of a stack of tiles (a few at a
    time, so that the temporaries stay small and reused)."""
    x, y, z = n[..., 0], n[..., 1], n[..., 2]
    ok = valid & (z > 0.2)
    inv = np.where(ok, 1.0 / np.where(ok, z, 1), 0).astype(np.float32, copy=False)
    p, q = -x * inv, y * inv
    ps, qs = -y * inv, x * inv  # red and green swapped
    inner = _erode(ok)
    curls = {}
    for name, (a, b) in {"": (p, q), "swapped_": (ps, qs)}.items():
        # The curl needs only these two derivatives, and only at the inner texels.
        da_drow, db_dcol = _drow(a)[inner], _dcol(b)[inner]
        curls[name + "opengl"] = np.abs(da_drow - db_dcol)
        curls[name + "directx"] = np.abs(np.add(da_drow, db_dcol, out=da_drow), out=da_drow)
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
    curl = curl_scores(curl_tiles(n, valid), noise=noise)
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
