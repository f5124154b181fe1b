"""Compiled per-sample loops of :mod:`nmbake.bake`: ray set-up, shading, splatting, padding.

Each sample is (low triangle, barycentrics). Per-vertex values come from one float32 ``table``
(V, C) with columns position (0:3), normal (3:6), then the ray source (6:9: averaged normal or
cage position; absent for hard projection) and the tangent (last 4: xyz, w) in tangent space.
Interpolation is ``(c0 w0 + c1 w1) + c2 w2`` in float32, the order numpy's version used, so
maps are unchanged to the last bit of the float32 arithmetic.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from nmbake.jit import kernel

AVERAGED, HARD, CAGE = 0, 1, 2
"""Ray modes of :func:`ray_inputs`."""

HIT, SINGULAR = 1, 2
"""A sample's code in the casting loops' ``out_hit`` (0: no hit): its ray hit; its ray hit
where the low mesh's tangent frame is singular, so it records nothing (a zero tangent or
normal, or a tangent along the normal: the file's frames of degenerate UVs)."""


@kernel
def _strip_extent(px: Any, py: Any, y0: Any, y1: Any, lo: Any, hi: Any) -> Any:
    """Update the x-extent (lo, hi) of a triangle (``px``, ``py`` its 3 corners) with its
    part in the strip y0 <= y <= y1: corners inside it and edges crossing its two lines."""
    for k in range(3):
        if y0 <= py[k] <= y1:
            lo, hi = min(lo, px[k]), max(hi, px[k])
        lo, hi = _crossing(px[k], py[k], px[(k + 1) % 3], py[(k + 1) % 3], y0, lo, hi)
        lo, hi = _crossing(px[k], py[k], px[(k + 1) % 3], py[(k + 1) % 3], y1, lo, hi)
    return lo, hi


@kernel
def _crossing(ax: Any, ay: Any, bx: Any, by: Any, yk: Any, lo: Any, hi: Any) -> Any:
    """Update (lo, hi) with x where the edge a-b meets the line y = yk, if it does."""
    dy = by - ay
    if dy != 0:
        t = (yk - ay) / dy
        if 0 <= t <= 1:
            x = ax + t * (bx - ax)
            lo, hi = min(lo, x), max(hi, x)
    return lo, hi


@kernel
def touched_candidates(xy: Any, tris: Any, W: Any, H: Any, skip: Any) -> Any:
    """(texel, triangle) pairs, both int64, where the triangle's area overlaps a texel square
    but not its centre, among texels not in ``skip`` (W*H,) bool.

    Per triangle and texel row: the columns whose squares overlap the triangle (its x-extent
    within the row's strip) minus those whose centres lie strictly inside it (its extent on
    the row's centre line), so the cost follows the charts' outlines. A pair may repeat.
    """
    inf = np.inf
    px = np.empty(3)
    py = np.empty(3)
    out_t = np.empty(1024, np.int64)
    out_f = np.empty(1024, np.int64)
    n = 0
    for f in range(tris.shape[0]):
        for k in range(3):
            px[k], py[k] = xy[tris[f, k], 0], xy[tris[f, k], 1]
        area = (px[1] - px[0]) * (py[2] - py[0]) - (py[1] - py[0]) * (px[2] - px[0])
        y_lo = max(np.ceil(py.min() - 0.5), 0)
        y_hi = min(np.floor(py.max() + 0.5), H - 1)
        if not abs(area) > 0 or y_hi < y_lo:
            continue
        for row in range(int(y_lo), int(y_hi) + 1):
            x_min, x_max = _strip_extent(px, py, row - 0.5, row + 0.5, inf, -inf)
            if x_min == inf:
                continue
            lo = max(np.ceil(x_min - 0.5), 0)
            hi = min(np.floor(x_max + 0.5), W - 1)
            c_min, c_max = inf, -inf
            for k in range(3):
                c_min, c_max = _crossing(px[k], py[k], px[(k + 1) % 3], py[(k + 1) % 3],
                                         float(row), c_min, c_max)
            if c_min != inf:  # centres strictly inside: floor(c_min) + 1 .. ceil(c_max) - 1
                in_lo, in_hi = np.floor(c_min) + 1, np.ceil(c_max) - 1
            else:
                in_lo, in_hi = hi + 1, hi
            for a, b in ((lo, min(hi, in_lo - 1)), (max(lo, in_hi + 1), hi)):
                for col in range(int(a), int(b) + 1):
                    t = row * W + col
                    if skip[t]:
                        continue
                    if n == out_t.shape[0]:
                        out_t = np.concatenate((out_t, np.empty_like(out_t)))
                        out_f = np.concatenate((out_f, np.empty_like(out_f)))
                    out_t[n], out_f[n] = t, f
                    n += 1
    return out_t[:n].copy(), out_f[:n].copy()


@kernel
def subsample_texels(index: Any, n: Any, width: Any) -> Any:
    """The texel (flat, of a ``width``-wide map) of each sub-sample of a raster ``n`` times as
    fine, from its flat index there: one array, not numpy's four temporaries (each 8 bytes a
    sub-sample: 0.26 GB apiece at 4096 x 4096 with 4 samples)."""
    fine_w = width * n
    out = np.empty(index.shape[0], np.int64)
    for i in range(index.shape[0]):
        r = index[i] // fine_w
        out[i] = (r // n) * width + (index[i] - r * fine_w) // n
    return out


@kernel
def _lerp(table: Any, c: Any, i0: Any, i1: Any, i2: Any, w0: Any, w1: Any, w2: Any) -> Any:
    return (table[i0, c] * w0 + table[i1, c] * w1) + table[i2, c] * w2


@kernel
def _lerp3(table: Any, c: Any, s: Any) -> Any:
    """Columns c, c+1, c+2 of ``table`` interpolated at ``s`` = (i0, i1, i2, w0, w1, w2)."""
    return (_lerp(table, c, *s), _lerp(table, c + 1, *s), _lerp(table, c + 2, *s))


@kernel
def _sample(low_tri: Any, tri: Any, bary: Any, i: Any) -> Any:
    """Sample ``i``'s three vertex indices and weights, (i0, i1, i2, w0, w1, w2)."""
    f = tri[i]
    return (low_tri[f, 0], low_tri[f, 1], low_tri[f, 2], bary[i, 0], bary[i, 1], bary[i, 2])


@kernel
def interpolate(table: Any, low_tri: Any, tri: Any, bary: Any, out: Any) -> Any:
    """Every column of ``table`` (V, C) at every sample, into ``out`` (C, N)."""
    for i in range(tri.shape[0]):
        s = _sample(low_tri, tri, bary, i)
        for c in range(table.shape[1]):
            out[c, i] = _lerp(table, c, *s)


@kernel
def _ray(table: Any, low_tri: Any, tri: Any, bary: Any, i: Any, mode: Any, front: Any,
         rear: Any, face_n: Any) -> Any:
    """Sample ``i``'s ray: origin, unit direction and search length (see :func:`ray_inputs`)."""
    tiny = np.float32(1e-30)
    s = _sample(low_tri, tri, bary, i)
    px, py, pz = _lerp3(table, 0, s)
    if mode == HARD:
        f = tri[i]
        nx, ny, nz = face_n[f, 0], face_n[f, 1], face_n[f, 2]
    else:
        sx, sy, sz = _lerp3(table, 6, s)
        if mode == CAGE:
            dx, dy, dz = px - sx, py - sy, pz - sz
            dist = np.sqrt(dx * dx + dy * dy + dz * dz)
            inv = max(dist, tiny)
            return sx, sy, sz, dx / inv, dy / inv, dz / inv, dist + rear
        length = max(np.sqrt(sx * sx + sy * sy + sz * sz), tiny)
        nx, ny, nz = sx / length, sy / length, sz / length
    return (px + front * nx, py + front * ny, pz + front * nz, -nx, -ny, -nz, front + rear)


@kernel
def ray_inputs(
    table: Any, low_tri: Any, tri: Any, bary: Any, mode: Any, front: Any, rear: Any, face_n: Any,
    org: Any, drs: Any, tmax: Any,
) -> Any:
    """Ray origins, unit directions and search lengths per sample, into ``org``/``drs`` (N, 3)
    and ``tmax`` (N,) float32.

    ``AVERAGED``/``HARD``: from ``front`` outside the surface along the averaged (column 6:9,
    normalised) or face (``face_n`` (F, 3)) normal, inwards, over ``front + rear``.
    ``CAGE``: from the cage point (column 6:9) towards the low surface point, over their
    distance plus ``rear``.
    """
    for i in range(tri.shape[0]):
        ox, oy, oz, dx, dy, dz, tm = _ray(table, low_tri, tri, bary, i, mode, front, rear,
                                          face_n)
        org[i, 0], org[i, 1], org[i, 2] = ox, oy, oz
        drs[i, 0], drs[i, 1], drs[i, 2] = dx, dy, dz
        tmax[i] = tm


@kernel
def _shade_one(table: Any, low_tri: Any, tri: Any, bary: Any, i: Any, high_n: Any,
               high_tri: Any, g: Any, b1: Any, b2: Any, tangent: Any) -> Any:
    """The high normal at barycentrics (b1, b2) of high triangle ``g``, in sample ``i``'s
    shading frame (``tangent``) or object space; and whether that frame is regular."""
    one = np.float32(1)
    tiny = np.float32(1e-30)
    h0, h1, h2 = high_tri[g, 0], high_tri[g, 1], high_tri[g, 2]
    hx, hy, hz = _lerp3(high_n, 0, (h0, h1, h2, one - b1 - b2, b1, b2))
    if not tangent:
        length = max(np.sqrt(hx * hx + hy * hy + hz * hz), tiny)
        return hx / length, hy / length, hz / length, True
    k = table.shape[1] - 4
    s = _sample(low_tri, tri, bary, i)
    nx, ny, nz = _lerp3(table, 3, s)
    tx, ty, tz = _lerp3(table, k, s)
    w = _lerp(table, k + 3, *s)
    return _to_tangent(hx, hy, hz, tx, ty, tz, w, nx, ny, nz)


@kernel
def shade(
    table: Any, low_tri: Any, tri: Any, bary: Any, high_n: Any, high_tri: Any, prim: Any, u: Any,
    v: Any, t: Any, tmax: Any, tangent: Any, out_vec: Any, out_hit: Any,
) -> Any:
    """Per sample: the high mesh's interpolated normal at the hit, in the low mesh's shading
    frame (``tangent``) or object space, into ``out_vec[:, i]``; ``out_hit`` codes whether
    the ray hit within ``tmax`` (:data:`HIT`, :data:`SINGULAR`, 0).

    Tangent space is ``normalize(M^-1 n)`` with ``M = [T B N]`` interpolated and not
    renormalised (:func:`_to_tangent`): the exact inverse of a MikkTSpace shader's
    ``normalize(x T + y B + z N)``.
    """
    for i in range(tri.shape[0]):
        out_hit[i] = 0
        if prim[i] >= 0 and t[i] <= tmax[i]:
            out_vec[0, i], out_vec[1, i], out_vec[2, i], ok = _shade_one(
                table, low_tri, tri, bary, i, high_n, high_tri, prim[i], u[i], v[i], tangent)
            out_hit[i] = HIT if ok else SINGULAR


@kernel
def _intersect(isect: Any, scene: Any, rh: Any, ri: Any, ptr: Any, ox: Any, oy: Any, oz: Any,
               dx: Any, dy: Any, dz: Any, tfar: Any) -> Any:
    """One ``rtcIntersect1`` on the RTCRayHit at ``ptr`` (``rh``/``ri``: its float and uint
    views); returns (primID or -1, u, v, t, Ng)."""
    none = np.uint32(0xFFFFFFFF)
    rh[0], rh[1], rh[2], rh[3] = ox, oy, oz, 0  # org, tnear
    rh[4], rh[5], rh[6], rh[7] = dx, dy, dz, 0  # dir, time
    rh[8] = tfar
    ri[9], ri[10], ri[11] = none, 0, 0  # mask, id, flags
    ri[17], ri[18], ri[19] = none, none, none  # primID, geomID, instID[0]
    isect(scene, ptr, 0)
    if ri[18] == none:
        return -1, rh[15], rh[16], rh[8], rh[12], rh[13], rh[14]
    return np.int64(ri[17]), rh[15], rh[16], rh[8], rh[12], rh[13], rh[14]


@kernel
def cast_shade(
    isect: Any, scene: Any, table: Any, low_tri: Any, tri: Any, bary: Any, mode: Any,
    front: Any, rear: Any, face_n: Any, high_n: Any, high_tri: Any, prim_map: Any,
    tangent: Any, backfaces: Any, eps: Any, out_vec: Any, out_hit: Any, a: Any, b: Any,
    texel: Any, acc: Any,
) -> Any:
    """Samples ``a..b`` from ray to stored normal in one loop: :func:`_ray`, Embree's
    ``rtcIntersect1`` (``isect`` on scene handle ``scene``), back faces (``Ng . dir > 0``)
    stepped through up to 4 times unless ``backfaces``, :func:`_shade_one`; the arithmetic of
    :func:`ray_inputs`, the batch loop and :func:`shade`, so maps are the same bit for bit.
    ``prim_map`` maps the scene's primitives to rows of ``high_tri`` (empty: the same).
    With ``acc`` (T, 3) non-empty, each normal is added straight into its texel's row
    (``texel``), as :func:`splat` would: only where every texel has one sample, so that
    threads never share a row; else it goes to ``out_vec[:, i - a]`` (the batch's own).
    Returns (rays cast, back faces stepped through)."""
    buf = np.zeros(48, np.float32)
    off = ((16 - buf.ctypes.data % 16) % 16) // 4  # RTCRayHit is 16-byte aligned
    rh = buf[off:off + 32]
    ri = rh.view(np.uint32)
    ptr = rh.ctypes.data
    far = np.float32(1e37)  # embreex's search length when none is given
    rays = stepped = 0
    for i in range(a, b):
        ox, oy, oz, dx, dy, dz, tm = _ray(table, low_tri, tri, bary, i, mode, front, rear,
                                          face_n)
        prim, u, v, t, gx, gy, gz = _intersect(isect, scene, rh, ri, ptr, ox, oy, oz, dx, dy,
                                               dz, tm)
        rays += 1
        for _ in range(0 if backfaces else 4):
            if not (prim >= 0 and t <= tm and gx * dx + gy * dy + gz * dz > 0):
                break
            s = t + eps
            p2, u, v, t2, gx, gy, gz = _intersect(isect, scene, rh, ri, ptr, ox + s * dx,
                                                  oy + s * dy, oz + s * dz, dx, dy, dz, far)
            t = s + t2 if p2 >= 0 else np.float32(np.inf)
            prim = p2
            rays += 1
            stepped += 1
        out_hit[i] = 0
        if prim >= 0 and t <= tm:
            g = prim_map[prim] if prim_map.shape[0] else prim
            x, y, z, ok = _shade_one(table, low_tri, tri, bary, i, high_n, high_tri, g, u, v,
                                     tangent)
            out_hit[i] = HIT if ok else SINGULAR
            if not ok:
                continue
            if acc.shape[0]:
                r = texel[i]
                acc[r, 0] += x
                acc[r, 1] += y
                acc[r, 2] += z
            else:
                out_vec[0, i - a], out_vec[1, i - a], out_vec[2, i - a] = x, y, z
    return rays, stepped


@kernel
def _to_tangent(
    hx: Any, hy: Any, hz: Any, tx: Any, ty: Any, tz: Any, w: Any, nx: Any, ny: Any, nz: Any,
) -> Any:
    """``normalize(M^-1 h)`` for ``M = [T B N]``, ``B = sign(w) cross(N, T)`` (float32), and
    whether M is regular ((0, 0, 1), False where it is singular). Rows of ``M^-1`` times its
    determinant are ``B x N``, ``N x T`` and ``T x B``."""
    one = np.float32(1)
    s = -one if w < 0 else one
    bx, by, bz = s * (ny * tz - nz * ty), s * (nz * tx - nx * tz), s * (nx * ty - ny * tx)
    r00, r01, r02 = by * nz - bz * ny, bz * nx - bx * nz, bx * ny - by * nx
    r10, r11, r12 = ny * tz - nz * ty, nz * tx - nx * tz, nx * ty - ny * tx
    r20, r21, r22 = ty * bz - tz * by, tz * bx - tx * bz, tx * by - ty * bx
    det = tx * r00 + ty * r01 + tz * r02
    if not abs(det) > np.float32(1e-20):
        return np.float32(0), np.float32(0), one, False
    # det = sign(w) |T x N|^2: dividing by |det| only rescales, the normalisation undoes it
    sd = one if det > 0 else -one
    x = (r00 * hx + r01 * hy + r02 * hz) * sd
    y = (r10 * hx + r11 * hy + r12 * hz) * sd
    z = (r20 * hx + r21 * hy + r22 * hz) * sd
    length = max(np.sqrt(x * x + y * y + z * z), np.float32(1e-30))
    return x / length, y / length, z / length, True


@kernel
def to_tangent(n: Any, t: Any, w: Any, nn: Any, out: Any) -> Any:
    """:func:`_to_tangent` per column of ``n``, ``t``, ``nn`` (3, N) and ``w`` (N,), into
    ``out`` (3, N); returns how many columns had a singular frame."""
    singular = 0
    for i in range(n.shape[1]):
        out[0, i], out[1, i], out[2, i], ok = _to_tangent(n[0, i], n[1, i], n[2, i], t[0, i],
                                                          t[1, i], t[2, i], w[i], nn[0, i],
                                                          nn[1, i], nn[2, i])
        singular += not ok
    return singular


@kernel
def back_faces(prim: Any, t: Any, tmax: Any, ng: Any, drs: Any) -> Any:
    """Samples (int64) whose ray hit a back face (``Ng . dir > 0``) within ``tmax``."""
    out = np.empty(prim.shape[0], np.int64)
    n = 0
    for i in range(prim.shape[0]):
        if prim[i] >= 0 and t[i] <= tmax[i] and (
                ng[i, 0] * drs[i, 0] + ng[i, 1] * drs[i, 1] + ng[i, 2] * drs[i, 2]) > 0:
            out[n] = i
            n += 1
    return out[:n]


@kernel
def splat(texel: Any, hit: Any, vec: Any, acc: Any) -> Any:
    """Sum the vectors ``vec`` (3, S) of the samples ``hit`` codes :data:`HIT` into their
    texels' rows of ``acc`` (T, 3)."""
    for i in range(texel.shape[0]):
        if hit[i] == HIT:
            r = texel[i]
            acc[r, 0] += vec[0, i]
            acc[r, 1] += vec[1, i]
            acc[r, 2] += vec[2, i]


@kernel
def fill_unhit(table: Any, low_tri: Any, texel: Any, tri: Any, bary: Any, unhit: Any,
               width: Any, acc: Any) -> Any:
    """Add to each texel in ``unhit`` (T,) bool the sum of its samples' interpolated low
    normals (table columns 3:6), in ``acc`` (T, 3): summed in float64 in sample order and
    rounded once, ``float32(acc + sum)``, as numpy's ``acc += bincount(texel, weights)``
    does, without its (T,) float64 arrays. A texel's samples lie in one texel row of the
    raster's row-major order, so sums are kept for one row (``width``) at a time; samples in
    another order (sorted by part under ``--match name``) are visited in a stable row order.
    """
    order = _row_order(texel, unhit, width)
    sums = np.zeros((width, 3))
    cols = np.empty(width, np.int64)
    seen = np.zeros(width, np.bool_)
    nc, row = 0, -1
    for j in range(order.shape[0] if order.shape[0] else texel.shape[0]):
        i = order[j] if order.shape[0] else j
        t = texel[i]
        if not unhit[t]:
            continue
        r = t // width
        if r != row:
            _flush_row(acc, sums, cols, seen, nc, row, width)
            nc, row = 0, r
        c = t - r * width
        if not seen[c]:
            seen[c] = True
            cols[nc] = c
            nc += 1
        x, y, z = _lerp3(table, 3, _sample(low_tri, tri, bary, i))
        sums[c, 0] += x
        sums[c, 1] += y
        sums[c, 2] += z
    _flush_row(acc, sums, cols, seen, nc, row, width)


@kernel
def _row_order(texel: Any, unhit: Any, width: Any) -> Any:
    """The samples of ``unhit`` texels in a stable order of texel rows; empty when the samples
    are in that order already."""
    last = -1
    for i in range(texel.shape[0]):
        if unhit[texel[i]]:
            r = texel[i] // width
            if r < last:
                idx = np.flatnonzero(unhit[texel])
                return idx[np.argsort(texel[idx] // width, kind="mergesort")]
            last = r
    return np.empty(0, np.int64)


@kernel
def _flush_row(acc: Any, sums: Any, cols: Any, seen: Any, nc: Any, row: Any, width: Any) -> Any:
    """Round row ``row``'s float64 sums into ``acc`` and clear them."""
    for j in range(nc):
        c = cols[j]
        t = row * width + c
        for k in range(3):
            acc[t, k] = np.float32(np.float64(acc[t, k]) + sums[c, k])
            sums[c, k] = 0
        seen[c] = False


@kernel
def normalise_or_flat(acc: Any) -> Any:
    """Normalise rows of ``acc`` (T, 3) float32 in place; zero rows become (0, 0, 1)."""
    for r in range(acc.shape[0]):
        x, y, z = acc[r, 0], acc[r, 1], acc[r, 2]
        length = np.sqrt(x * x + y * y + z * z)
        if length > 0:
            acc[r, 0], acc[r, 1], acc[r, 2] = x / length, y / length, z / length
        else:
            acc[r, 0], acc[r, 1], acc[r, 2] = 0, 0, 1


@kernel
def pad_chessboard(img: Any, covered: Any, padding: Any) -> Any:
    """Copy into each gutter texel within ``padding`` (chessboard distance) of a covered texel
    the value of a nearest covered texel, in place on ``img`` (H, W, C).

    Two raster passes over the 8-neighbourhood give the exact chessboard distance (Rosenfeld
    and Pfaltz) and carry the source texel along, so every filled texel copies a covered
    texel at exactly that distance: the nearer chart wins, charts never bleed through each
    other. Returns the number of texels filled.
    """
    H, W = covered.shape
    far = np.int32(2**30)
    dist = np.empty((H, W), np.int32)
    src = np.empty((H, W), np.int32)
    for r in range(H):
        for c in range(W):
            if covered[r, c]:
                dist[r, c] = 0
                src[r, c] = r * W + c
            else:
                dist[r, c] = far
                src[r, c] = -1
    for r in range(H):
        for c in range(W):
            d = dist[r, c]
            if d == 0:
                continue
            best, s = d, src[r, c]
            if r > 0:
                for dc in (-1, 0, 1):
                    cc = c + dc
                    if 0 <= cc < W and dist[r - 1, cc] + 1 < best:
                        best, s = dist[r - 1, cc] + 1, src[r - 1, cc]
            if c > 0 and dist[r, c - 1] + 1 < best:
                best, s = dist[r, c - 1] + 1, src[r, c - 1]
            dist[r, c], src[r, c] = best, s
    for r in range(H - 1, -1, -1):
        for c in range(W - 1, -1, -1):
            d = dist[r, c]
            if d == 0:
                continue
            best, s = d, src[r, c]
            if r < H - 1:
                for dc in (1, 0, -1):
                    cc = c + dc
                    if 0 <= cc < W and dist[r + 1, cc] + 1 < best:
                        best, s = dist[r + 1, cc] + 1, src[r + 1, cc]
            if c < W - 1 and dist[r, c + 1] + 1 < best:
                best, s = dist[r, c + 1] + 1, src[r, c + 1]
            dist[r, c], src[r, c] = best, s
    filled = 0
    for r in range(H):
        for c in range(W):
            if 0 < dist[r, c] <= padding:
                s = src[r, c]
                sr, sc = s // W, s % W
                for k in range(img.shape[2]):
                    img[r, c, k] = img[sr, sc, k]
                filled += 1
    return filled


@kernel
def mark_texels(texel: Any, hit: Any, group: Any, state: Any) -> Any:
    """Or into ``state`` (T,) uint8 per sample's texel: 1 covered, 2 a ray hit, 4 paired
    (``group`` >= 0; ``group`` empty: every sample is), 8 a hit in a regular frame."""
    grouped = group.shape[0] > 0
    for i in range(texel.shape[0]):
        f = np.uint8(1)
        if hit[i]:
            f |= np.uint8(2)
        if hit[i] == HIT:
            f |= np.uint8(8)
        if not grouped or group[i] >= 0:
            f |= np.uint8(4)
        state[texel[i]] |= f


@kernel
def texel_masks(state: Any, covered: Any, missed: Any, lonely: Any) -> Any:
    """From :func:`mark_texels`' ``state``: covered, missed (covered, paired, no hit) and
    lonely (covered, never paired) per texel, in place; returns their counts, and that of
    the texels hit only where the frame is singular (flat)."""
    nc = nm = nl = ns = 0
    for r in range(state.shape[0]):
        s = state[r]
        c = (s & 1) != 0
        lo = c and (s & 4) == 0
        mi = c and not lo and (s & 2) == 0
        covered[r], missed[r], lonely[r] = c, mi, lo
        nc += c
        nm += mi
        nl += lo
        ns += c and not lo and (s & 10) == 2
    return nc, nm, nl, ns


@kernel
def bounds(pos: Any) -> Any:
    """Minimum and maximum corner of ``pos`` (V, 3), as (2, 3) float64, in one pass."""
    out = np.empty((2, 3))
    for c in range(3):
        out[0, c], out[1, c] = np.inf, -np.inf
    for i in range(pos.shape[0]):
        for c in range(3):
            x = pos[i, c]
            if x < out[0, c]:
                out[0, c] = x
            if x > out[1, c]:
                out[1, c] = x
    return out
