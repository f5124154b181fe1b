"""Compiled loops of the OBJ reader (:mod:`nmbake.io.obj`): a byte parser and the vertex welder.

The file is a ``uint8`` array. :func:`scan` classifies each line by its keyword and counts
what :func:`parse` will write, so that every array is allocated once at its final size;
:func:`parse` then reads the numbers and face corners in the same line walk. :func:`weld`
numbers one vertex per distinct ``(v, vt, vn, smoothing group)`` of a part, in order of first
use, and fans the polygons into triangles.

Lines end at ``\\n``, ``\\r\\n`` or a lone ``\\r``; spaces, tabs, ``\\v`` and ``\\f`` separate
words; ``#`` starts a comment (also after the values of a ``v``/``vt``/``vn``/``f`` line).

Floats give the float32 of Python's ``float()`` of the token, that is the float64 nearest the
decimal value, then rounded to float32. Up to 18 significant digits and a power of ten within
±22 (all of ``%.6f``, ``%.9g`` and most exporters' output) is one exact float64 operation
(Clinger's fast path). Otherwise the float64 estimate is within a few units in the last place,
and the float32 rounding of the estimate is the right one unless the estimate lies within 64
float64 units of a point halfway between two float32 values; those tokens, tokens outside
float32's normal range, and ``nan``/``inf`` are handed back for Python's ``float()``
(about one in four million random values).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from nmbake.jit import kernel

# Line kinds of scan/parse.
BLANK, V, VT, VN, F, O, G, S, USEMTL, MTLLIB, LP, OTHER = range(12)
# Event rows of parse: (kind, text start, text end, faces so far, line).
EVENT_KINDS = (O, G, USEMTL, MTLLIB)

# Error codes in ``info[ERR:]`` = (code, line, token start, token end, extra).
E_STATEMENT, E_CONTINUATION, E_NUMBER, E_FEW_VALUES, E_FEW_CORNERS, E_CORNER, E_ZERO, \
    E_RANGE, E_SMOOTH, E_INTERNAL = range(1, 11)
# Indices into scan's result: counts of v, vt, vn, faces, corners, events, s lines, l/p lines.
NV, NVT, NVN, NF, NC, NEV, NS, NLP = range(8)
ERR = 8
INFO = ERR + 5

POW10 = np.array([float(10**k) for k in range(309)], dtype=np.float64)
# float(10**k) is the float64 nearest 10^k (exact for k <= 22)

_MANT_DIGITS = 18  # significant digits kept: 10^18 < 2^63
_GUARD = 64  # float64 units around a float32 rounding midpoint sent to Python


@kernel
def _ws(c: Any) -> Any:
    return c == 32 or c == 9 or c == 11 or c == 12


@kernel
def _eol(c: Any) -> Any:
    return c == 10 or c == 13


@kernel
def _word(c: Any) -> Any:
    return (97 <= c <= 122) or (65 <= c <= 90) or (48 <= c <= 57) or c == 95


@kernel
def _skip_ws(b: Any, i: Any, n: Any) -> Any:
    while i < n and _ws(b[i]):
        i += 1
    return i


@kernel
def _line_end(b: Any, i: Any, n: Any) -> Any:
    while i < n and not _eol(b[i]):
        i += 1
    return i


@kernel
def _next_line(b: Any, i: Any, n: Any) -> Any:
    """The start of the next line, from ``i`` at the end of this one."""
    if i < n and b[i] == 13:
        i += 1
        if i < n and b[i] == 10:
            i += 1
    elif i < n:
        i += 1
    return i


@kernel
def _keyword(b: Any, s: Any, e: Any) -> Any:
    """The kind of the line whose keyword is ``b[s:e]``."""
    k = e - s
    c0 = b[s] if k > 0 else 0
    if k == 1:
        if c0 == 118:
            return V
        if c0 == 102:
            return F
        if c0 == 111:
            return O
        if c0 == 103:
            return G
        if c0 == 115:
            return S
        if c0 == 108 or c0 == 112:
            return LP
    elif k == 2 and c0 == 118:
        if b[s + 1] == 116:
            return VT
        if b[s + 1] == 110:
            return VN
    elif k == 6:
        if (c0 == 117 and b[s + 1] == 115 and b[s + 2] == 101 and b[s + 3] == 109
                and b[s + 4] == 116 and b[s + 5] == 108):
            return USEMTL
        if (c0 == 109 and b[s + 1] == 116 and b[s + 2] == 108 and b[s + 3] == 108
                and b[s + 4] == 105 and b[s + 5] == 98):
            return MTLLIB
    return OTHER


@kernel
def _continued(b: Any, s: Any, e: Any) -> Any:
    """Whether the line ``b[s:e]`` ends in a backslash (a continuation)."""
    j = e - 1
    while j >= s and _ws(b[j]):
        j -= 1
    return j >= s and b[j] == 92


@kernel
def _head(b: Any, i: Any, n: Any) -> Any:
    """Start of the keyword, its end and its kind (BLANK for blank and comment lines, -1 for
    a line that starts with neither a word nor ``#``)."""
    i = _skip_ws(b, i, n)
    s = i
    while i < n and _word(b[i]):
        i += 1
    if i == s:
        if i >= n or _eol(b[i]) or b[i] == 35:
            return s, i, BLANK
        return s, i, -1
    if i < n and not (_ws(b[i]) or _eol(b[i])):
        return s, i, -1
    return s, i, _keyword(b, s, i)


@kernel
def scan(b: Any) -> Any:
    """Counts per line kind (``info[:ERR]``) and the first statement error (``info[ERR:]``)."""
    n = b.shape[0]
    info = np.zeros(INFO, np.int64)
    i = 0
    line = 1
    while i < n:
        s, i, kind = _head(b, i, n)
        e = _line_end(b, i, n)
        if kind == -1:
            info[ERR:ERR + 4] = (E_STATEMENT, line, s, e)
            return info
        if kind != BLANK and _continued(b, s, e):
            info[ERR:ERR + 4] = (E_CONTINUATION, line, s, e)
            return info
        if kind == V:
            info[NV] += 1
        elif kind == VT:
            info[NVT] += 1
        elif kind == VN:
            info[NVN] += 1
        elif kind == F:
            info[NF] += 1
            j = i
            while j < e:  # count the words before a comment
                j = _skip_ws(b, j, e)
                if j >= e or b[j] == 35:
                    break
                info[NC] += 1
                while j < e and not _ws(b[j]):
                    j += 1
        elif kind == O or kind == G or kind == USEMTL or kind == MTLLIB:
            info[NEV] += 1
        elif kind == S:
            info[NS] += 1
        elif kind == LP:
            info[NLP] += 1
        i = _next_line(b, e, n)
        line += 1
    return info


@kernel
def _stop(b: Any, i: Any, n: Any) -> Any:
    """Whether position ``i`` ends a token (end of data, white space, end of line, ``#``)."""
    return i >= n or _ws(b[i]) or _eol(b[i]) or b[i] == 35


@kernel
def _float(b: Any, i: Any, n: Any, p10: Any, bits: Any) -> Any:
    """The float at ``b[i:]``: (value, end, status): status 0 done, 1 for Python, 2 no number."""
    s = i
    neg = False
    if i < n and (b[i] == 45 or b[i] == 43):
        neg = b[i] == 45
        i += 1
    m = 0
    nd = 0
    ex = 0
    seen = False
    exact = True
    while i < n and 48 <= b[i] <= 57:
        seen = True
        d = b[i] - 48
        if nd < _MANT_DIGITS:
            if m > 0 or d > 0:
                m = m * 10 + d
                nd += 1
        else:
            ex += 1
            exact = exact and d == 0
        i += 1
    if i < n and b[i] == 46:
        i += 1
        while i < n and 48 <= b[i] <= 57:
            seen = True
            d = b[i] - 48
            if nd < _MANT_DIGITS:
                if m > 0 or d > 0:
                    m = m * 10 + d
                    nd += 1
                ex -= 1
            else:
                exact = exact and d == 0
            i += 1
    if not seen:  # nan, inf, infinity: Python decides
        while i < n and ((97 <= b[i] <= 122) or (65 <= b[i] <= 90)):
            i += 1
        return 0.0, i, 1 if i > s and _stop(b, i, n) and i - s <= 9 else 2
    if i < n and (b[i] == 101 or b[i] == 69):
        i += 1
        eneg = False
        if i < n and (b[i] == 45 or b[i] == 43):
            eneg = b[i] == 45
            i += 1
        if i >= n or not (48 <= b[i] <= 57):
            return 0.0, i, 2
        e = 0
        while i < n and 48 <= b[i] <= 57:
            if e < 100000:
                e = e * 10 + (b[i] - 48)
            i += 1
        ex += -e if eneg else e
    if not _stop(b, i, n):
        return 0.0, i, 2
    if m == 0:
        return -0.0 if neg else 0.0, i, 0
    fm = float(m)
    if exact and m <= 9007199254740992 and -22 <= ex <= 22:  # one exact operation
        v = fm * p10[ex] if ex >= 0 else fm / p10[-ex]
        return -v if neg else v, i, 0
    if ex + nd > 40 or ex + nd < -40:
        return 0.0, i, 1
    v = fm * p10[ex] if ex >= 0 else fm / p10[-ex]
    if not (1.1754943508222875e-38 <= v < 3.4028234663852886e38):
        return 0.0, i, 1
    bits[0] = v
    low = bits.view(np.int64)[0] & ((1 << 29) - 1)
    if abs(low - (1 << 28)) <= _GUARD:
        return 0.0, i, 1
    return -v if neg else v, i, 0


@kernel
def _int(b: Any, i: Any, n: Any) -> Any:
    """A signed integer at ``b[i:]``: (value, end, ok)."""
    neg = False
    if i < n and (b[i] == 45 or b[i] == 43):
        neg = b[i] == 45
        i += 1
    s = i
    v = 0
    while i < n and 48 <= b[i] <= 57:
        if v < 1 << 40:
            v = v * 10 + (b[i] - 48)
        i += 1
    return -v if neg else v, i, i > s


@kernel
def _index(raw: Any, so_far: Any, total: Any) -> Any:
    """0-based index of a 1-based or negative OBJ reference; -2 for 0, -3 out of range."""
    if raw == 0:
        return -2
    k = raw - 1 if raw > 0 else so_far + raw
    return k if 0 <= k < total else -3


@kernel
def _values(b: Any, i: Any, e: Any, out: Any, row: Any, want: Any, least: Any, slow: Any,
            kind: Any, line: Any, info: Any, p10: Any, bits: Any) -> Any:
    """Read up to ``want`` floats of ``b[i:e]`` into ``out[row]`` (at least ``least``); tokens
    for Python go to ``slow``. Returns False after writing an error into ``info``."""
    k = 0
    while k < want:
        i = _skip_ws(b, i, e)
        if i >= e or b[i] == 35:
            break
        v, j, status = _float(b, i, e, p10, bits)
        if status == 2:
            info[ERR:ERR + 5] = (E_NUMBER, line, i, _stop_at(b, j, e), kind)
            return False
        if status == 1:
            ns = info[INFO]
            if ns < slow.shape[0]:
                slow[ns, 0] = kind
                slow[ns, 1] = row * want + k
                slow[ns, 2] = i
                slow[ns, 3] = j
                slow[ns, 4] = line
            info[INFO] = ns + 1
        out[row, k] = v
        k += 1
        i = j
    if k < least:
        info[ERR:ERR + 5] = (E_FEW_VALUES, line, i, e, kind * 16 + k)
        return False
    return True


@kernel
def _stop_at(b: Any, i: Any, e: Any) -> Any:
    while i < e and not _ws(b[i]):
        i += 1
    return i


@kernel
def _face(b: Any, i: Any, e: Any, corners: Any, c0: Any, counts: Any, info: Any,
          line: Any) -> Any:
    """Read the corners of a face line into ``corners[c0:]``; the count, or -1 after an
    error in ``info``. ``counts`` = elements so far (v, vt, vn), then their totals."""
    k = 0
    while True:
        i = _skip_ws(b, i, e)
        if i >= e or b[i] == 35:
            break
        s = i
        if c0 + k >= corners.shape[0]:
            info[ERR:ERR + 4] = (E_INTERNAL, line, s, e)
            return -1
        for slot in range(3):
            corners[c0 + k, slot] = -1
        slot = 0
        while True:
            raw, j, ok = _int(b, i, e)
            if not ok:
                if slot == 1 and j < e and b[j] == 47:  # v//vn: no texture coordinate
                    slot = 2
                    i = j + 1
                    continue
                info[ERR:ERR + 4] = (E_CORNER, line, s, _stop_at(b, s, e))
                return -1
            idx = _index(raw, counts[slot], counts[3 + slot])
            if idx < 0:
                code = E_ZERO if idx == -2 else E_RANGE
                info[ERR:ERR + 5] = (code, line, s, _stop_at(b, s, e), slot)
                return -1
            corners[c0 + k, slot] = idx
            i = j
            if slot < 2 and i < e and b[i] == 47:
                slot += 1
                i += 1
                continue
            break
        if not _stop(b, i, e):
            info[ERR:ERR + 4] = (E_CORNER, line, s, _stop_at(b, s, e))
            return -1
        k += 1
    if k < 3:
        info[ERR:ERR + 5] = (E_FEW_CORNERS, line, i, e, k)
        return -1
    return k


@kernel
def _smooth(b: Any, i: Any, e: Any) -> Any:
    """The group of an ``s`` line: its number, 0 for ``off``, -1 when it is neither."""
    i = _skip_ws(b, i, e)
    if (e - i >= 3 and b[i] == 111 and b[i + 1] == 102 and b[i + 2] == 102
            and _stop(b, i + 3, e)):
        return 0
    v, j, ok = _int(b, i, e)
    if not ok or v < 0 or v >= 1 << 40 or not _stop(b, j, e):
        return -1
    return v


@kernel
def parse(b: Any, total: Any, pos: Any, tex: Any, nrm: Any, fsize: Any, corners: Any,
          events: Any, smooth: Any, slow: Any, p10: Any) -> Any:
    """Fill the arrays sized from :func:`scan`'s ``total``; returns ``info``: element counts,
    the first error (``info[ERR:INFO]``) and, at ``info[INFO]``, how many tokens were left for
    Python (their kind, flat index, start, end and line in ``slow``, as many as fit)."""
    n = b.shape[0]
    info = np.zeros(INFO + 1, np.int64)
    bits = np.zeros(1, np.float64)
    counts = np.zeros(6, np.int64)
    counts[3] = total[NV]
    counts[4] = total[NVT]
    counts[5] = total[NVN]
    nf = 0
    nc = 0
    nev = 0
    ns = 0
    i = 0
    line = 1
    while i < n:
        s, i, kind = _head(b, i, n)
        e = _line_end(b, i, n)
        if kind == V:
            if not _values(b, i, e, pos, counts[0], 3, 3, slow, 0, line, info, p10, bits):
                break
            counts[0] += 1
        elif kind == VT:
            tex[counts[1], 1] = 0.0  # a missing v is 0, as the format says
            if not _values(b, i, e, tex, counts[1], 2, 1, slow, 1, line, info, p10, bits):
                break
            counts[1] += 1
        elif kind == VN:
            if not _values(b, i, e, nrm, counts[2], 3, 3, slow, 2, line, info, p10, bits):
                break
            counts[2] += 1
        elif kind == F:
            k = _face(b, i, e, corners, nc, counts, info, line)
            if k < 0:
                break
            fsize[nf] = k
            nf += 1
            nc += k
        elif kind == S:
            g = _smooth(b, i, e)
            if g < 0:
                info[ERR:ERR + 4] = (E_SMOOTH, line, s, e)
                break
            smooth[ns, 0] = nf
            smooth[ns, 1] = g
            ns += 1
        elif kind == O or kind == G or kind == USEMTL or kind == MTLLIB:
            t = _skip_ws(b, i, e)
            events[nev, 0] = kind
            events[nev, 1] = t
            events[nev, 2] = e
            events[nev, 3] = nf
            events[nev, 4] = line
            nev += 1
        i = _next_line(b, e, n)
        line += 1
    info[NV] = counts[0]
    info[NVT] = counts[1]
    info[NVN] = counts[2]
    info[NF] = nf
    info[NC] = nc
    return info


@kernel
def _hash(v: Any, t: Any, m: Any, g: Any, mask: Any) -> Any:
    h = (v * 0x9E3779B1 + t * 0x85EBCA77 + m * 0xC2B2AE3D + g * 0x27D4EB2F) & 0x7FFFFFFFFFFFFFFF
    h ^= h >> 29
    h = (h * 0x165667B1) & 0x7FFFFFFFFFFFFFFF
    return (h ^ (h >> 32)) & mask


@kernel
def _rehash(table: Any, tv: Any, tt: Any, tn: Any, tg: Any, count: Any, grouped: Any) -> Any:
    size = table.shape[0] * 2
    new = np.zeros(size, np.int32)
    mask = size - 1
    for vid in range(count):
        if grouped and tg[vid] == 0:
            continue  # flat corners are never looked up
        h = _hash(tv[vid], tt[vid], tn[vid], tg[vid], mask)
        while new[h] != 0:
            h = (h + 1) & mask
        new[h] = vid + 1
    return new


@kernel
def weld(corners: Any, fsize: Any, segments: Any, group: Any, ntri: Any, nparts: Any,
         table_size: Any) -> Any:
    """Vertices and triangles of faces grouped into parts.

    ``segments`` (S, 3): (first face, face count, part), in output order (by part, then file
    order). ``group`` (F,) int64: the face's smoothing group where corners that differ only in
    it must not share a vertex (0: flat, every corner its own vertex), or empty.
    Returns the vertex table's rows of ``corners`` columns (v, vt, vn), its size, the (ntri, 3)
    fan triangles and the (vertices, triangles) of each part.
    """
    nc = corners.shape[0]
    nf = fsize.shape[0]
    grouped = group.shape[0] > 0
    start = np.empty(nf, np.int64)
    acc = 0
    for f in range(nf):
        start[f] = acc
        acc += fsize[f]
    tv = np.empty(nc, np.int32)
    tt = np.empty(nc, np.int32)
    tn = np.empty(nc, np.int32)
    tg = np.empty(nc, np.int64)
    table = np.zeros(table_size, np.int32)
    tri = np.empty((ntri, 3), np.int64)
    counts = np.zeros((nparts, 2), np.int64)
    ids = np.empty(max(3, fsize.max()) if nf else 3, np.int64)
    nvert = 0
    nkeys = 0
    nt = 0
    base = 0
    part = -1
    for si in range(segments.shape[0]):
        if segments[si, 2] != part:
            if part >= 0:
                counts[part, 0] = nvert - base
            part = segments[si, 2]
            base = nvert
        for f in range(segments[si, 0], segments[si, 0] + segments[si, 1]):
            g = group[f] if grouped else 0
            k = fsize[f]
            for c in range(k):
                a = start[f] + c
                v, t, m = corners[a, 0], corners[a, 1], corners[a, 2]
                vid = -1
                if g != 0 or not grouped:
                    if 2 * nkeys >= table.shape[0]:
                        table = _rehash(table, tv, tt, tn, tg, nvert, grouped)
                    mask = table.shape[0] - 1
                    h = _hash(v, t, m, g, mask)
                    while table[h] != 0:
                        cand = table[h] - 1
                        if (cand >= base and tv[cand] == v and tt[cand] == t and tn[cand] == m
                                and tg[cand] == g):
                            vid = cand
                            break
                        h = (h + 1) & mask
                    if vid < 0:
                        table[h] = nvert + 1
                        nkeys += 1
                if vid < 0:
                    vid = nvert
                    tv[vid] = v
                    tt[vid] = t
                    tn[vid] = m
                    tg[vid] = g
                    nvert += 1
                ids[c] = vid
            for c in range(1, k - 1):
                tri[nt, 0] = ids[0]
                tri[nt, 1] = ids[c]
                tri[nt, 2] = ids[c + 1]
                nt += 1
            counts[part, 1] += k - 2
    if part >= 0:
        counts[part, 0] = nvert - base
    return tv, tt, tn, nvert, tri, counts


@kernel
def face_line(b: Any, k: Any) -> Any:
    """The line number of face ``k`` (0-based, in file order); 0 when there are fewer."""
    n = b.shape[0]
    i = 0
    line = 1
    seen = 0
    while i < n:
        _, i, kind = _head(b, i, n)
        e = _line_end(b, i, n)
        if kind == F:
            if seen == k:
                return line
            seen += 1
        i = _next_line(b, e, n)
        line += 1
    return 0
