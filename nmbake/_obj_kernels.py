"""Compiled loops of the OBJ reader (:mod:`nmbake.io.obj`): the byte parser.

The file is a ``uint8`` array. :func:`parse` classifies each line by its keyword and reads
its numbers and face corners in one walk; runs of lines of one kind (``v``, ``vt``, ``vn``,
``f``), which are most of a file, are read in a loop of their own that parses the numbers
and corners inline (a function call per line cost half the time). :mod:`nmbake._obj_weld`
then numbers the vertices.

Lines end at ``\\n``, ``\\r\\n`` or a lone ``\\r``; spaces and tabs separate words; ``#``
starts a comment (also after the values of a ``v``/``vt``/``vn``/``f`` line).

Floats give the float32 of Python's ``float()`` of the token, that is the float64 nearest the
decimal value, then rounded to float32. A mantissa of at most 2^53 (15 digits, and most of 16)
and a power of ten within ±22 (all of ``%.6f``, ``%.9g`` and most exporters' output) is one
exact float64 operation (Clinger's fast path). Otherwise the float64 estimate is within a few
units in the last place, and its float32 rounding is the right one unless it lies within 64
float64 units of a point halfway between two float32 values; those tokens (one in four million
random values), tokens outside float32's normal range, and ``nan``/``inf`` are handed back for
Python's ``float()``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from nmbake.jit import kernel

# Line kinds.
L_BLANK, L_V, L_VT, L_VN, L_F, L_O, L_G, L_S, L_USEMTL, L_MTLLIB, L_LP, L_OTHER = range(12)

# Error codes in ``info[ERR:]`` = (code, line, token start, token end, extra).
E_STATEMENT, E_CONTINUATION, E_NUMBER, E_FEW_VALUES, E_FEW_CORNERS, E_CORNER, E_ZERO, \
    E_RANGE, E_SMOOTH = range(1, 10)
# Indices into parse's info: the count of l/p lines, the first error (5 values), the count of
# tokens for Python (the other counts are the lengths of the arrays parse returns).
NLP = 0
ERR = 1
INFO = ERR + 5

POW10 = np.array([float(10**k) for k in range(309)], dtype=np.float64)
# float(10**k) is the float64 nearest 10^k (exact for k <= 22)

_MANT_DIGITS = 18  # significant digits kept: 10^18 < 2^63
_GUARD = 64  # float64 units around a float32 rounding midpoint sent to Python


@kernel
def _ws(c: Any) -> Any:
    return c == 32 or c == 9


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
            return L_V
        if c0 == 102:
            return L_F
        if c0 == 111:
            return L_O
        if c0 == 103:
            return L_G
        if c0 == 115:
            return L_S
        if c0 == 108 or c0 == 112:
            return L_LP
    elif k == 2 and c0 == 118:
        if b[s + 1] == 116:
            return L_VT
        if b[s + 1] == 110:
            return L_VN
    elif k == 6:
        if (c0 == 117 and b[s + 1] == 115 and b[s + 2] == 101 and b[s + 3] == 109
                and b[s + 4] == 116 and b[s + 5] == 108):
            return L_USEMTL
        if (c0 == 109 and b[s + 1] == 116 and b[s + 2] == 108 and b[s + 3] == 108
                and b[s + 4] == 105 and b[s + 5] == 98):
            return L_MTLLIB
    return L_OTHER


@kernel
def _continued(b: Any, s: Any, e: Any) -> Any:
    """Whether the line ``b[s:e]`` ends in a backslash (a continuation)."""
    j = e - 1
    while j >= s and _ws(b[j]):
        j -= 1
    return j >= s and b[j] == 92


@kernel
def _head(b: Any, i: Any, n: Any) -> Any:
    """Start of the keyword, its end and its kind (L_BLANK for blank and comment lines, -1 for
    a line that starts with neither a word nor ``#``)."""
    i = _skip_ws(b, i, n)
    s = i
    while i < n and _word(b[i]):
        i += 1
    if i == s:
        if i >= n or _eol(b[i]) or b[i] == 35:
            return s, i, L_BLANK
        return s, i, -1
    if i < n and not (_ws(b[i]) or _eol(b[i])):
        return s, i, -1
    return s, i, _keyword(b, s, i)


@kernel
def _plain(b: Any, i: Any, n: Any, kind: Any) -> Any:
    """The length of the plain start (``v ``, ``vt ``, ``vn ``, ``f ``) of a line of ``kind``
    at ``b[i]``; 0 where the line starts otherwise (the general loop reads it)."""
    if kind == L_V or kind == L_F:
        c = 118 if kind == L_V else 102
        return 2 if i + 1 < n and b[i] == c and b[i + 1] == 32 else 0
    if kind == L_VT or kind == L_VN:
        c = 116 if kind == L_VT else 110
        return 3 if i + 2 < n and b[i] == 118 and b[i + 1] == c and b[i + 2] == 32 else 0
    return 0


@kernel
def _stop(b: Any, i: Any, n: Any) -> Any:
    """Whether position ``i`` ends a token (end of data, white space, end of line, ``#``)."""
    return i >= n or _ws(b[i]) or _eol(b[i]) or b[i] == 35


@kernel
def _float(b: Any, i: Any, n: Any, p10: Any, bits: Any) -> Any:
    """The float at ``b[i:]``: (value, end, status): status 0 done, 1 for Python, 2 no number.

    For what :func:`_values` does not read inline (exponents, long mantissas, nan and inf):
    the first 18 significant digits are kept, later ones only counted (their value is below
    the estimate's error)."""
    s = i
    neg = False
    if i < n and (b[i] == 45 or b[i] == 43):
        neg = b[i] == 45
        i += 1
    m = nd = ex = 0
    seen = False
    exact = True
    while i < n and 48 <= b[i] <= 57:
        seen = True
        if nd < _MANT_DIGITS:
            if m > 0 or b[i] > 48:
                m = m * 10 + (b[i] - 48)
                nd += 1
        else:
            ex += 1
            exact = exact and b[i] == 48
        i += 1
    if i < n and b[i] == 46:
        i += 1
        while i < n and 48 <= b[i] <= 57:
            seen = True
            if nd < _MANT_DIGITS:
                if m > 0 or b[i] > 48:
                    m = m * 10 + (b[i] - 48)
                    nd += 1
                ex -= 1
            else:
                exact = exact and b[i] == 48
            i += 1
    if not seen:  # nan, inf, infinity: Python decides
        while i < n and ((97 <= b[i] <= 122) or (65 <= b[i] <= 90)):
            i += 1
        return 0.0, i, 1 if i > s and _stop(b, i, n) and i - s <= 9 else 2
    if i < n and (b[i] == 101 or b[i] == 69):
        i, ex, ok = _exponent(b, i + 1, n, ex)
        if not ok:
            return 0.0, i, 2
    if not _stop(b, i, n):
        return 0.0, i, 2
    if m == 0:
        return -0.0 if neg else 0.0, i, 0
    if exact and m <= 9007199254740992 and -22 <= ex <= 22:  # one exact operation
        v = float(m) * p10[ex] if ex >= 0 else float(m) / p10[-ex]
        return -v if neg else v, i, 0
    v, status = _estimate(m, ex, p10, bits)
    return -v if neg else v, i, status


@kernel
def _exponent(b: Any, i: Any, n: Any, ex: Any) -> Any:
    """The exponent digits after ``e``: (end, ex plus the exponent, ok)."""
    eneg = False
    if i < n and (b[i] == 45 or b[i] == 43):
        eneg = b[i] == 45
        i += 1
    if i >= n or not (48 <= b[i] <= 57):
        return i, ex, False
    e = 0
    while i < n and 48 <= b[i] <= 57:
        if e < 100000:
            e = e * 10 + (b[i] - 48)
        i += 1
    return i, ex - e if eneg else ex + e, True


@kernel
def _estimate(m: Any, ex: Any, p10: Any, bits: Any) -> Any:
    """m * 10^ex (m > 0) within a few float64 units, and 0, or 1 where its float32 rounding
    may differ from that of the nearest float64 (Python's answer)."""
    ndig = 1
    t = m
    while t >= 10:
        t //= 10
        ndig += 1
    if ex + ndig > 40 or ex + ndig < -40:
        return 0.0, 1
    v = float(m) * p10[ex] if ex >= 0 else float(m) / p10[-ex]
    if not (1.1754943508222875e-38 <= v < 3.4028234663852886e38):
        return 0.0, 1
    bits[0] = v
    low = bits.view(np.int64)[0] & ((1 << 29) - 1)
    if abs(low - (1 << 28)) <= _GUARD:
        return 0.0, 1
    return v, 0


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
def _keep(slow: Any, info: Any, kind: Any, flat: Any, s: Any, e: Any, line: Any) -> None:
    """Note a token for Python's float() (as many as ``slow`` holds; all are counted)."""
    ns = info[INFO]
    if ns < slow.shape[0]:
        slow[ns, 0] = kind
        slow[ns, 1] = flat
        slow[ns, 2] = s
        slow[ns, 3] = e
        slow[ns, 4] = line
    info[INFO] = ns + 1


@kernel
def _stop_at(b: Any, i: Any, e: Any) -> Any:
    while i < e and not (_ws(b[i]) or _eol(b[i])):
        i += 1
    return i


@kernel
def _float_run(b: Any, s: Any, i: Any, n: Any, slot: Any, out: Any, counts: Any, slow: Any,
               line: Any, info: Any, p10: Any, bits: Any) -> Any:
    """Read the ``v``/``vt``/``vn`` line (``slot`` 0/1/2) whose keyword spans ``b[s:i]``, and
    the plain lines of its kind after it, into ``out``: (line start, keyword end, line number,
    status) as :func:`_face_run` returns them. Tokens for Python go to ``slow``.

    Plain decimals (``-12.345678``: no exponent, at most 18 digits) are read here, inline, and
    the line loop is here too: that is most of the speed. Anything else goes to
    :func:`_float`."""
    kind = L_V if slot == 0 else L_VT if slot == 1 else L_VN
    want = out.shape[1]
    least = 1 if slot == 1 else 3
    while True:
        row = counts[slot]
        if row >= out.shape[0] or info[INFO] + 3 > slow.shape[0]:
            return s, i, line, 2
        if slot == 1:
            out[row, 1] = 0.0  # a missing v is 0, as the format says
        t = i
        k = 0
        err = False
        while k < want:
            while t < n and (b[t] == 32 or b[t] == 9):
                t += 1
            if t >= n or b[t] == 35 or b[t] == 10 or b[t] == 13:
                break
            q = t
            neg = b[t] == 45
            if neg or b[t] == 43:
                t += 1
            m = 0
            d0 = t
            while t < n and 48 <= b[t] <= 57:
                m = m * 10 + (b[t] - 48)
                t += 1
            nd = t - d0
            ex = 0
            if t < n and b[t] == 46:
                t += 1
                f0 = t
                while t < n and 48 <= b[t] <= 57:
                    m = m * 10 + (b[t] - 48)
                    t += 1
                ex = f0 - t
                nd += t - f0
            status = 0
            if (0 < nd <= _MANT_DIGITS and m <= 9007199254740992 and ex >= -22
                    and (t >= n or b[t] == 32 or b[t] == 10 or b[t] == 9 or b[t] == 13)):
                v = float(m) / p10[-ex]  # exact operands: the nearest float64
                if neg:
                    v = -v
            else:
                v, t, status = _float(b, q, n, p10, bits)
            if status == 2:
                info[ERR:ERR + 5] = (E_NUMBER, line, q, _stop_at(b, t, n), slot)
                err = True
                break
            if status == 1:
                _keep(slow, info, slot, row * want + k, q, t, line)
            out[row, k] = v
            k += 1
        if not err and k < least:
            info[ERR:ERR + 5] = (E_FEW_VALUES, line, t, t, slot * 16 + k)
            err = True
        e = _line_end(b, t, n)  # from where the numbers end: a second pass over nothing
        if _continued(b, s, e):
            info[ERR:ERR + 5] = (E_CONTINUATION, line, s, e, 0)
            return s, i, line, 1
        if err:
            return s, i, line, 1
        counts[slot] = row + 1
        i = _next_line(b, e, n)
        line += 1
        p = _plain(b, i, n, kind)
        if p == 0:
            return i, i, line, 0
        s = i
        i += p


@kernel
def _face_run(b: Any, s: Any, i: Any, n: Any, fsize: Any, corners: Any, counts: Any,
              info: Any, line: Any) -> Any:
    """Read the face line whose keyword spans ``b[s:i]``, and the plain ``f`` lines after it:
    (line start, keyword end, line number, status): status 0 when the next line is of another
    kind (start and end both at its start), 1 after an error in ``info``, 2 when an array is
    full (the line at ``s`` is not read yet). ``counts``: v, vt, vn read, their limits, faces
    and corners read."""
    while True:
        if counts[6] >= fsize.shape[0]:
            return s, i, line, 2
        c0 = counts[7]
        t = tok = i
        k = bad = slot = 0
        while True:
            while t < n and (b[t] == 32 or b[t] == 9):
                t += 1
            if t >= n or b[t] == 35 or b[t] == 10 or b[t] == 13:
                break
            tok = t
            if c0 + k >= corners.shape[0]:
                return s, i, line, 2
            slot = 0
            while slot < 3:
                neg = t < n and b[t] == 45
                if neg:
                    t += 1
                d0 = t
                raw = 0
                while t < n and 48 <= b[t] <= 57:
                    raw = raw * 10 + (b[t] - 48)
                    t += 1
                if t == d0 or t - d0 > 12:
                    if t == d0 and slot == 1 and not neg and t < n and b[t] == 47:  # v//vn
                        corners[c0 + k, 1] = -1
                        slot = 2
                        t += 1
                        continue
                    bad = E_CORNER
                    break
                if raw == 0:
                    bad = E_ZERO
                    break
                idx = counts[slot] - raw if neg else raw - 1
                if idx < 0 or idx >= counts[3 + slot]:
                    bad = E_RANGE
                    break
                corners[c0 + k, slot] = idx
                slot += 1
                if slot < 3 and t < n and b[t] == 47:
                    t += 1
                    continue
                break
            if bad == 0 and not _stop(b, t, n):
                bad = E_CORNER
            if bad:
                break
            while slot < 3:
                corners[c0 + k, slot] = -1
                slot += 1
            k += 1
        e = _line_end(b, t, n)
        if _continued(b, s, e):
            info[ERR:ERR + 5] = (E_CONTINUATION, line, s, e, 0)
            return s, i, line, 1
        if bad == 0 and k < 3:
            info[ERR:ERR + 5] = (E_FEW_CORNERS, line, t, e, k)
            return s, i, line, 1
        if bad:
            info[ERR:ERR + 5] = (bad, line, tok, _stop_at(b, tok, n), slot)
            return s, i, line, 1
        fsize[counts[6]] = k
        counts[6] += 1
        counts[7] += k
        i = _next_line(b, e, n)
        line += 1
        p = _plain(b, i, n, L_F)
        if p == 0:
            return i, i, line, 0
        s = i
        i += p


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
def _grow(a: Any, rows: Any) -> Any:
    """``a`` (2-D) with room for at least ``rows`` rows, by doubling; filled rows kept."""
    if rows <= a.shape[0]:
        return a
    new = np.empty((max(rows, 2 * a.shape[0]), a.shape[1]), a.dtype)
    new[:a.shape[0]] = a
    return new


@kernel
def parse(b: Any, p10: Any) -> Any:
    """Every record of the file ``b``: (info, positions, uvs, normals, face sizes, corners,
    events, smoothing changes, tokens for Python).

    ``info``: l/p lines (``info[NLP]``), the first error (``info[ERR:INFO]``). Corners are (v,
    vt, vn), 0-based, -1 where absent; 1-based indices are not checked against the counts
    here (a face may name a vertex given later). Events: (kind, text start, text end, faces
    before, line) of o/g/usemtl/mtllib; smoothing: (faces before, group, 0 for off); tokens for
    Python: (kind, flat index, start, end, line). The arrays grow by doubling from an estimate
    of the file size; memory that is never written is never touched."""
    n = b.shape[0]
    info = np.zeros(INFO + 1, np.int64)
    bits = np.zeros(1, np.float64)
    est = n // 64 + 16
    pos = np.empty((est, 3), np.float32)
    tex = np.empty((est, 2), np.float32)
    nrm = np.empty((est, 3), np.float32)
    fsize = np.empty((est, 1), np.int64)
    corners = np.empty((n // 16 + 16, 3), np.int32)
    events = np.empty((16, 5), np.int64)
    smooth = np.empty((16, 2), np.int64)
    slow = np.empty((64, 5), np.int64)
    counts = np.zeros(8, np.int64)
    counts[3:6] = 2**31 - 1
    nev = 0
    ns = 0
    i = 0
    line = 1
    while i < n:
        s, i, kind = _head(b, i, n)
        if kind == L_F:
            status = 2
            while status == 2:
                s, i, line, status = _face_run(b, s, i, n, fsize[:, 0], corners, counts, info,
                                               line)
                if status == 2:  # grow what is full, then go on at the same line
                    fsize = _grow(fsize, counts[6] + 1)
                    corners = _grow(corners, counts[7] + (_line_end(b, i, n) - i) // 2 + 1)
            if status == 1:
                break
            continue
        if kind == L_V or kind == L_VT or kind == L_VN:
            slot = 0 if kind == L_V else 1 if kind == L_VT else 2
            status = 2
            while status == 2:
                out = pos if slot == 0 else tex if slot == 1 else nrm
                s, i, line, status = _float_run(b, s, i, n, slot, out, counts, slow, line, info,
                                                p10, bits)
                if status == 2:
                    slow = _grow(slow, info[INFO] + 3)
                    if slot == 0:
                        pos = _grow(pos, counts[0] + 1)
                    elif slot == 1:
                        tex = _grow(tex, counts[1] + 1)
                    else:
                        nrm = _grow(nrm, counts[2] + 1)
            if status == 1:
                break
            continue
        e = _line_end(b, i, n)
        if kind == -1:
            info[ERR:ERR + 4] = (E_STATEMENT, line, s, e)
            break
        if kind != L_BLANK and _continued(b, s, e):
            info[ERR:ERR + 4] = (E_CONTINUATION, line, s, e)
            break
        if kind == L_S:
            g = _smooth(b, i, e)
            if g < 0:
                info[ERR:ERR + 4] = (E_SMOOTH, line, s, e)
                break
            smooth = _grow(smooth, ns + 1)
            smooth[ns, 0] = counts[6]
            smooth[ns, 1] = g
            ns += 1
        elif kind == L_O or kind == L_G or kind == L_USEMTL or kind == L_MTLLIB:
            events = _grow(events, nev + 1)
            events[nev, 0] = kind
            events[nev, 1] = _skip_ws(b, i, e)
            events[nev, 2] = e
            events[nev, 3] = counts[6]
            events[nev, 4] = line
            nev += 1
        elif kind == L_LP:
            info[NLP] += 1
        i = _next_line(b, e, n)
        line += 1
    return (info, pos[:counts[0]], tex[:counts[1]], nrm[:counts[2]], fsize[:counts[6], 0],
            corners[:counts[7]], events[:nev], smooth[:ns], slow[:info[INFO]])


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
        if kind == L_F:
            if seen == k:
                return line
            seen += 1
        i = _next_line(b, e, n)
        line += 1
    return 0
