"""PLY, ASCII and binary (either byte order): a reader and a binary writer of our own.

Binary tables are read as numpy views of the file; ASCII values are parsed in one
``np.fromstring`` call over the body, read after the header. Where every row of an element
has the same size (all triangles, all quads) the values are reshaped into columns directly;
rows of varying size (mixed polygons, extra list properties) are walked by a compiled loop
(:mod:`nmbake._mesh_kernels`). Property order is free and properties nmbake does not use
are skipped. Polygons are fan-triangulated.
A file whose header and data disagree is refused with the row or line where they part.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from nmbake.errors import InputError
from nmbake.mesh import Mesh, fan_triangulate, make_mesh

_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
    "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}
_UV_NAMES = (("s", "t"), ("u", "v"), ("texture_u", "texture_v"), ("texture_s", "texture_t"))
_FACE_LISTS = ("vertex_indices", "vertex_index")
_SHOW = 5
_HEAD_BYTES = (1 << 20) + (1 << 16)  # the header must end in the first MiB (and its line soon)


@dataclasses.dataclass
class _Prop:
    name: str
    item: np.dtype[Any]  # the value's type (a list's items)
    count: np.dtype[Any] | None = None  # a list's count type; None for a scalar


@dataclasses.dataclass
class _Element:
    name: str
    rows: int
    props: list[_Prop]
    line: int  # where the header declares it


def _header(data: bytes, name: str) -> tuple[str, list[_Element], int, int]:
    """(format, elements, first byte of the data, lines in the header)."""
    if not data.startswith(b"ply") or data[3:4] not in (b"\n", b"\r"):
        raise InputError(f"{name}: not a PLY file (it does not start with 'ply'); check the file")
    end = data.find(b"\nend_header", 0, 1 << 20)
    if end < 0:
        raise InputError(f"{name}: the PLY header has no end_header line (or is longer than "
                         "1 MB); the file is truncated or not a PLY file")
    nl = data.find(b"\n", end + 1)
    if nl < 0 or data[end + 11:nl].strip(b"\r \t"):
        raise InputError(f"{name}: the PLY header's end_header line is cut off or followed "
                         "by other text; the file is truncated or corrupt")
    try:
        lines = data[:end].decode("ascii").splitlines()
    except UnicodeDecodeError:
        raise InputError(f"{name}: the PLY header is not ASCII text; the file is corrupt") \
            from None
    fmt = ""
    elements: list[_Element] = []
    for lineno, raw in enumerate(lines[1:], 2):
        words = raw.split()
        where = f"{name}: line {lineno} of the PLY header"
        if not words or words[0] in ("comment", "obj_info"):
            continue
        if words[0] == "format":
            if len(words) != 3 or words[1] not in ("ascii", "binary_little_endian",
                                                   "binary_big_endian"):
                raise InputError(f"{where}: unknown format {' '.join(words[1:])!r}; nmbake "
                                 "reads ascii, binary_little_endian and binary_big_endian")
            fmt = words[1]
        elif words[0] == "element":
            if len(words) != 3 or not words[2].isdigit():
                raise InputError(f"{where}: {raw.strip()!r} is not 'element NAME COUNT'; "
                                 "fix the header")
            elements.append(_Element(words[1], int(words[2]), [], lineno))
        elif words[0] == "property":
            elements_prop(elements, words, where, raw)
        else:
            raise InputError(f"{where}: unknown keyword {words[0]!r}; fix the header")
    if not fmt:
        raise InputError(f"{name}: the PLY header has no format line; fix the header")
    return fmt, elements, nl + 1, len(lines) + 1


def elements_prop(elements: list[_Element], words: list[str], where: str, raw: str) -> None:
    """Add the property of header line ``words`` to the last element."""
    if not elements:
        raise InputError(f"{where}: a property before any element; fix the header")
    if len(words) == 3 and words[1] in _TYPES:
        elements[-1].props.append(_Prop(words[2], np.dtype(_TYPES[words[1]])))
    elif len(words) == 5 and words[1] == "list" and words[2] in _TYPES and words[3] in _TYPES:
        count = np.dtype(_TYPES[words[2]])
        if count.kind == "f":
            raise InputError(f"{where}: a list count of type {words[2]}; counts are integers")
        elements[-1].props.append(_Prop(words[4], np.dtype(_TYPES[words[3]]), count))
    else:
        bad = next((w for w in words[1:-1] if w not in _TYPES and w != "list"), None)
        what = f"unknown type {bad!r}" if bad else f"{raw.strip()!r} is malformed"
        raise InputError(f"{where}: {what}; PLY types are {', '.join(sorted(_TYPES))}")


Columns = dict[str, Any]
"""Property name -> values (scalars) or (counts, items) (lists), for one element; items are
(rows, k) where every row has k of them, else flat."""


def _gather(data: npt.NDArray[np.uint8], starts: npt.NDArray[np.int64],
            dt: np.dtype[Any]) -> npt.NDArray[Any]:
    """The values of type ``dt`` that start at the bytes ``starts`` of ``data``."""
    idx = starts[:, None] + np.arange(dt.itemsize)
    return data[idx].reshape(-1).view(dt)


def _binary_element(data: bytes, at: int, el: _Element, order: str, name: str,
                    keep: bool) -> tuple[Columns, int]:
    """Element ``el`` from byte ``at``: its columns (when ``keep``) and the byte after it."""
    least = sum(pr.item.itemsize if pr.count is None else pr.count.itemsize for pr in el.props)
    if not least:
        return {}, at  # no properties: nothing stored
    if el.rows * least > len(data) - at:  # before sizing anything by the header's count
        _past_end(name, el, (len(data) - at) // least)
    first: list[int] = []
    pos = at
    if el.rows:
        for pr in el.props:  # row 0's list counts decide the layout tried first
            if pr.count is None:
                pos += pr.item.itemsize
                continue
            cdt = pr.count.newbyteorder(order)
            if pos + cdt.itemsize > len(data):
                _past_end(name, el, 0)
            k = int(np.frombuffer(data, cdt, 1, pos)[0])
            first.append(k)
            pos += cdt.itemsize + max(k, 0) * pr.item.itemsize
    fields: list[tuple[Any, ...]] = []
    lists = iter(first)
    for j, pr in enumerate(el.props):
        if pr.count is None:
            fields.append((f"p{j}", pr.item.newbyteorder(order)))
        else:
            fields.append((f"n{j}", pr.count.newbyteorder(order)))
            fields.append((f"p{j}", pr.item.newbyteorder(order), (max(next(lists, 0), 0),)))
    dt = np.dtype(fields)
    if at + dt.itemsize * el.rows <= len(data) and min(first, default=0) >= 0:
        table = np.frombuffer(data, dt, el.rows, at)
        if not el.rows or all((table[f"n{j}"] == table[f"n{j}"][0]).all()
                              for j, pr in enumerate(el.props) if pr.count is not None):
            cols: Columns = {}
            for j, pr in enumerate(el.props):
                col = table[f"p{j}"]
                cols[pr.name] = col if pr.count is None else (table[f"n{j}"], col)
            return cols, at + dt.itemsize * el.rows
    if all(pr.count is None for pr in el.props):
        _past_end(name, el, (len(data) - at) // max(dt.itemsize, 1))
    return _binary_walk(data, at, el, order, name, keep)


def _binary_walk(data: bytes, at: int, el: _Element, order: str, name: str,
                 keep: bool) -> tuple[Columns, int]:
    """Rows of varying size, walked by the compiled loop."""
    from nmbake._mesh_kernels import read_int_lists, walk_binary

    kinds = np.array([[0, 0, pr.item.itemsize] if pr.count is None else
                      [1, pr.count.itemsize * (-1 if pr.count.kind == "i" else 1),
                       pr.item.itemsize] for pr in el.props], dtype=np.int64).reshape(-1, 3)
    buf = np.frombuffer(data, np.uint8)
    offsets = np.zeros((el.rows, len(el.props)), dtype=np.int64)
    lengths = np.zeros((el.rows, len(el.props)), dtype=np.int64)
    end = walk_binary(buf, at, el.rows, kinds, order == "<", offsets, lengths)
    if end < 0:
        _past_end(name, el, -end - 1)
    cols: Columns = {}
    if keep:
        for j, pr in enumerate(el.props):
            dt = pr.item.newbyteorder(order)
            if pr.count is None:
                cols[pr.name] = _gather(buf, offsets[:, j], dt)
            elif pr.name in _FACE_LISTS and dt.kind in "iu":  # other lists are never used
                n = lengths[:, j]
                items = np.empty(int(n.sum()), dtype=np.int64)
                read_int_lists(buf, offsets[:, j], n, dt.itemsize, dt.kind == "i",
                               order == "<", items)
                cols[pr.name] = (n, items)
            elif pr.name in _FACE_LISTS:
                n = lengths[:, j]
                within = np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n)
                starts = np.repeat(offsets[:, j], n) + within * dt.itemsize
                cols[pr.name] = (n, _gather(buf, starts, dt))
    return cols, int(end)


def _past_end(name: str, el: _Element, row: int) -> None:
    raise InputError(f"{name}: element '{el.name}' row {row} runs past the end of the file "
                     f"(the header, line {el.line}, says {el.rows} rows); the file is "
                     "truncated or its header's counts are wrong")


def _ascii_values(body: bytes, name: str, first_line: int) -> npt.NDArray[np.float64]:
    try:
        return np.fromstring(body, dtype=np.float64, sep=" ")
    except ValueError:
        pass
    lines = body.split(b"\n")
    for i, line in enumerate(lines):  # the error path only: find the line to name
        for word in line.split():
            try:
                float(word)
            except ValueError:
                shown = word[:20].decode(errors="replace")
                raise InputError(f"{name}: line {first_line + i}: {shown!r} is not a number; "
                                 "the file is corrupt") from None
    raise InputError(f"{name}: the PLY data is not whitespace-separated numbers; the file is "
                     "corrupt")


def _ascii_element(values: npt.NDArray[np.float64], at: int, el: _Element, name: str,
                   keep: bool) -> tuple[Columns, int]:
    """:func:`_binary_element` for ASCII values (offsets count values)."""
    n = len(values)
    if not el.props:
        return {}, at
    if el.rows * len(el.props) > n - at:  # before sizing anything by the header's count
        raise InputError(f"{name}: element '{el.name}' needs at least {el.rows * len(el.props)}"
                         f" values (the header, line {el.line}, says {el.rows} rows), the file "
                         f"has {n - at} left; the file is truncated or its header's counts "
                         "are wrong")
    width = 0
    for pr in el.props:  # row 0's size decides the layout tried first
        width += 1
        if pr.count is not None:
            k = values[at + width - 1] if at + width - 1 < n else -1.0
            width += int(k) if 0 <= k < 1e9 and k == int(k) else 0
    end = at + width * el.rows
    if end <= n:
        table = values[at:end].reshape(el.rows, width)
        cols: Columns = {}
        c = 0
        uniform = True
        for pr in el.props:
            if pr.count is None:
                cols[pr.name] = table[:, c]
                c += 1
                continue
            k = int(table[0, c]) if el.rows else 0
            uniform = uniform and bool((table[:, c] == k).all())
            cols[pr.name] = (table[:, c], table[:, c + 1:c + 1 + k])
            c += 1 + k
        if uniform:
            return cols, end
    elif all(pr.count is None for pr in el.props):
        _past_end(name, el, (n - at) // max(width, 1))
    from nmbake._mesh_kernels import walk_ascii

    is_list = np.array([pr.count is not None for pr in el.props], dtype=np.int64)
    offsets = np.zeros((el.rows, len(el.props)), dtype=np.int64)
    lengths = np.zeros((el.rows, len(el.props)), dtype=np.int64)
    stop = walk_ascii(values, at, el.rows, is_list, offsets, lengths)
    if stop < 0:
        raise InputError(f"{name}: element '{el.name}' row {-stop - 1} has a list count that "
                         "is not a whole number or runs past the end of the file (the header, "
                         f"line {el.line}, says {el.rows} rows); the file is truncated or "
                         "corrupt")
    cols = {}
    if keep:
        for j, pr in enumerate(el.props):
            if pr.count is None:
                cols[pr.name] = values[offsets[:, j]]
            else:
                k = lengths[:, j]
                within = np.arange(int(k.sum())) - np.repeat(np.cumsum(k) - k, k)
                cols[pr.name] = (k, values[np.repeat(offsets[:, j], k) + within])
    return cols, int(stop)


def _read(p: Path, name: str) -> tuple[str, list[_Element], bytes, int, int, int]:
    """(format, elements, data, where the elements start in it, lines in the header, the
    file's size). An ASCII file's data is its body alone, read after the header (slicing it
    off the whole file held a second copy while it was parsed); a binary file's is the whole
    file (its columns view it)."""
    with open(p, "rb") as fh:
        head = fh.read(_HEAD_BYTES)
        end = head.find(b"\nend_header", 0, 1 << 20)
        if end >= 0 and head.find(b"\n", end + 1) < 0:
            head += fh.read()  # the end_header line runs on: _header sees all of it
        fmt, elements, body, header_lines = _header(head, name)
        ascii_ = fmt == "ascii"
        if fh.seekable():
            fh.seek(body if ascii_ else 0)
            data = fh.read()
        else:  # a pipe: what follows the head, once
            data = (head[body:] if ascii_ else head) + fh.read()
    return fmt, elements, data, 0 if ascii_ else body, header_lines, \
        len(data) + (body if ascii_ else 0)


def _tables(fmt: str, elements: list[_Element], data: bytes, at: int, name: str,
            header_lines: int) -> dict[str, Columns]:
    """The columns of the vertex and face elements (:func:`_read`'s data from ``at``); every
    element is walked so that the header's counts are checked against the data."""
    out: dict[str, Columns] = {}
    if fmt == "ascii":
        values = _ascii_values(data, name, header_lines + 1)  # data: the body alone
        at = 0
        for el in elements:
            out[el.name], at = _ascii_element(values, at, el, name,
                                              el.name in ("vertex", "face"))
        if at != len(values):
            raise InputError(f"{name}: {len(values) - at} values after the last element "
                             "(more than the header's counts say); the header's counts are "
                             "wrong or the file has junk appended")
        return out
    order = "<" if fmt == "binary_little_endian" else ">"
    for el in elements:
        out[el.name], at = _binary_element(data, at, el, order, name,
                                           el.name in ("vertex", "face"))
    if at != len(data) and data[at:].strip(b" \t\r\n\0"):
        raise InputError(f"{name}: {len(data) - at} bytes after the last element (the header's "
                         f"counts end the data at byte {at}); the header's counts are wrong or "
                         "the file has junk appended")
    return out


def _where(mask: npt.NDArray[np.bool_]) -> str:
    idx = np.flatnonzero(mask)
    return ", ".join(str(i) for i in idx[:_SHOW]) + (", ..." if len(idx) > _SHOW else "")


def _adjacent(*columns: npt.NDArray[Any]) -> npt.NDArray[Any] | None:
    """The columns as one (rows, k) view when they lie side by side in memory, in order and
    of one native float type (x, y, z as files store them); None otherwise."""
    first = columns[0]
    dt = first.dtype
    if dt not in (np.dtype(np.float32), np.dtype(np.float64)) or first.ndim != 1:
        return None
    base = first.__array_interface__["data"][0]
    for k, c in enumerate(columns):
        if c.dtype != dt or c.strides != first.strides or \
                c.__array_interface__["data"][0] != base + k * dt.itemsize:
            return None
    return np.lib.stride_tricks.as_strided(first, shape=(len(first), len(columns)),
                                           strides=(first.strides[0], dt.itemsize),
                                           writeable=False)


def read_ply(p: Path) -> Mesh:
    """A PLY file's vertex and face elements as a mesh (one part)."""
    name = str(p)
    fmt, elements, data, at, header_lines, nbytes = _read(p, name)
    tables = _tables(fmt, elements, data, at, name, header_lines)
    del data  # binary columns view it and keep it; ASCII ones do not need it any more
    vert = tables.get("vertex")
    if vert is None:
        raise InputError(f"{name}: the PLY file has no vertex element; re-export it")

    def cols(*names: str) -> npt.NDArray[Any] | None:
        if not all(n in vert and not isinstance(vert[n], tuple) for n in names):
            return None
        block = _adjacent(*(vert[n] for n in names))
        if block is not None:
            return block  # a view: make_mesh copies (and checks) it in one pass
        # float32 stays float32 (make_mesh keeps it as it is), anything else is widened
        single = all(vert[n].dtype.kind == "f" and vert[n].dtype.itemsize == 4 for n in names)
        out = np.empty((len(vert[names[0]]), len(names)),
                       dtype=np.float32 if single else np.float64)
        for k, n in enumerate(names):
            out[:, k] = vert[n]
        return out

    pos = cols("x", "y", "z")
    if pos is None:
        raise InputError(f"{name}: the PLY vertices have no x, y, z; re-export it")
    uv = next((u for u in (cols(a, b) for a, b in _UV_NAMES) if u is not None), None)
    face = tables.get("face", {})
    key = next((k for k in _FACE_LISTS if isinstance(face.get(k), tuple)), None)
    if key is None or not len(face[key][0]):
        raise InputError(f"{name}: the mesh has no faces (only points); nmbake needs "
                         "polygons, export the surface")
    sizes, items = face[key]
    small = sizes < 3
    if small.any():
        raise InputError(f"{name}: {int(small.sum())} faces have fewer than 3 corners (faces "
                         f"{_where(small)}); remove them or re-export the file")
    if items.dtype.kind == "f":
        if not (items == np.floor(items)).all() or (np.abs(items) >= 2.0**62).any():
            raise InputError(f"{name}: face vertex indices are not whole numbers in range; "
                             "the file is corrupt")
        items = items.astype(np.int64)
    if items.ndim == 2 and items.shape[1] == 3:  # all triangles: the fan rule is the identity
        tri = items
    else:
        tri = fan_triangulate(sizes, items.reshape(-1))
    return make_mesh(pos, tri, normals=cols("nx", "ny", "nz"), uvs=uv, name=name,
                     read_bytes=nbytes)


def write_ply(path: Path, mesh: Mesh) -> None:
    """Positions (``x y z``), normals (``nx ny nz``) and uvs (``s t``) as float32 and the
    triangles as ``uchar int`` lists, binary little endian; :func:`read_ply` reads back the
    same arrays."""
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if mesh.normals is not None:
        fields += [("nx", "<f4"), ("ny", "<f4"), ("nz", "<f4")]
    if mesh.uvs is not None:
        fields += [("s", "<f4"), ("t", "<f4")]
    vert = np.empty(mesh.n_vertices, dtype=fields)
    for k, axis in enumerate("xyz"):
        vert[axis] = mesh.positions[:, k]
        if mesh.normals is not None:
            vert["n" + axis] = mesh.normals[:, k]
    if mesh.uvs is not None:
        vert["s"], vert["t"] = mesh.uvs[:, 0], mesh.uvs[:, 1]
    face = np.empty(mesh.n_triangles, dtype=[("n", "u1"), ("i", "<i4", (3,))])
    face["n"] = 3
    face["i"] = mesh.triangles
    props = "".join(f"property float {n}\n" for n, _ in fields)
    header = (f"ply\nformat binary_little_endian 1.0\ncomment written by nmbake\n"
              f"element vertex {mesh.n_vertices}\n{props}"
              f"element face {mesh.n_triangles}\nproperty list uchar int vertex_indices\n"
              "end_header\n")
    with open(path, "wb") as fh:
        fh.write(header.encode("ascii"))
        fh.write(vert.view(np.uint8).data)
        fh.write(face.view(np.uint8).data)
