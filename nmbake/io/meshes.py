"""Reading and writing meshes: OBJ, PLY, glTF and GLB, and ``.npz`` frames.

What the file says is kept: per-corner normals and uvs are never merged or reordered. OBJ is
read by a small parser of our own (a vertex is one distinct ``v/vt/vn`` triple, numbered in
order of first use), PLY through trimesh's PLY reader (its raw vertex table), glTF by a reader
of our own so that a multi-primitive file's nodes, materials and textures can be written back
untouched. Polygons are triangulated by :func:`nmbake.mesh.fan_triangulate`.

glTF stores ``v' = 1 - v``; that conversion happens here and nowhere else.
"""

from __future__ import annotations

import base64
import copy
import json
import struct
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from nmbake.errors import InputError, OutputError
from nmbake.io.files import atomic_output
from nmbake.mesh import Mesh, fan_triangulate, make_mesh, smooth_normals

READ_FORMATS = (".obj", ".ply", ".gltf", ".glb")
WRITE_FORMATS = (".glb", ".gltf", ".obj", ".ply", ".npz")
TANGENT_FORMATS = (".glb", ".gltf", ".npz")
"""Formats that can hold tangents (OBJ and PLY cannot)."""

_COMPONENT = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32,
              5126: np.float32}
_WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
_GLB_MAGIC = 0x46546C67
_CHUNK_JSON = 0x4E4F534A
_CHUNK_BIN = 0x004E4942


def read_mesh(path: str | Path) -> Mesh:
    """Read a mesh file (OBJ, PLY, glTF, GLB).

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    Mesh
        Smooth normals are computed where the file has none (``normals_generated``).

    Raises
    ------
    InputError
        Missing, unreadable or corrupt file, no faces, non-finite values, wrong lengths.
    """
    p = Path(path)
    if not p.exists():
        raise InputError(f"{p}: no such file; check the path")
    if p.is_dir():
        raise InputError(f"{p}: is a folder; give a mesh file (.obj, .ply, .gltf, .glb)")
    ext = p.suffix.lower()
    if ext not in READ_FORMATS:
        raise InputError(f"{p}: unknown mesh format {ext or '(none)'}; nmbake reads "
                         f"{', '.join(READ_FORMATS)}")
    try:
        if ext == ".obj":
            return _read_obj(p)
        if ext == ".ply":
            return _read_ply(p)
        return _read_gltf(p)
    except InputError:
        raise
    except (OSError, ValueError, KeyError, IndexError, TypeError, struct.error,
            UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"{p}: cannot read the {ext[1:].upper()} file ({type(exc).__name__}: "
                         f"{str(exc).splitlines()[0] if str(exc) else 'corrupt'}); "
                         "the file is corrupt or not a mesh, re-export it") from exc


# --------------------------------------------------------------------------------------------
# OBJ


def _obj_fast(text: str) -> tuple[Any, ...] | None:
    """Vectorised OBJ records for plain files (one format for all face corners, no negative
    indices, no tabs or indented lines); None where the general parser is needed."""
    if "\t" in text or "\r" in text or "\n " in text or text.startswith(" "):
        return None
    lines = text.splitlines()
    v = [line[2:] for line in lines if line[:2] == "v "]
    vt = [line[3:] for line in lines if line[:3] == "vt "]
    vn = [line[3:] for line in lines if line[:3] == "vn "]
    f = [line[2:] for line in lines if line[:2] == "f "]
    if not f:
        return None
    sizes = np.fromiter((len(x.split()) for x in f), dtype=np.int64, count=len(f))
    if (sizes < 3).any():
        return None
    ntok = int(sizes.sum())
    joined = " ".join(f)
    first = f[0].split()[0]
    k = first.count("/")
    if k > 2 or joined.count("/") != k * ntok:
        return None
    if k == 2:
        double = joined.count("//")
        if double not in (0, ntok):
            return None
        if double:
            joined = joined.replace("//", "/0/")
    try:
        vals = np.fromstring(joined.replace("/", " "), dtype=np.int64, sep=" ")
    except ValueError:
        return None
    if len(vals) != ntok * (k + 1) or (vals < 0).any():
        return None
    vals = vals.reshape(ntok, k + 1) - 1  # absent (0) becomes -1
    corners = np.full((ntok, 3), -1, dtype=np.int64)
    corners[:, :k + 1] = vals
    return v, vt, vn, sizes, corners


def _read_obj(p: Path) -> Mesh:
    name = str(p)
    text = p.read_bytes().decode("utf-8")
    fast = _obj_fast(text)
    if fast is not None:
        v, vt, vn, sizes, c = fast
        return _obj_mesh(name, v, vt, vn, sizes, c)
    v: list[str] = []
    vt: list[str] = []
    vn: list[str] = []
    sizes: list[int] = []
    corners: list[tuple[int, int, int]] = []
    n_other = 0
    for lineno, raw in enumerate(text.splitlines(), 1):
        line = raw.strip()
        if not line or line[0] == "#":
            continue
        head, _, rest = line.replace("\t", " ").partition(" ")
        rest = rest.strip()
        if head == "v":
            v.append(rest)
        elif head == "vt":
            vt.append(rest)
        elif head == "vn":
            vn.append(rest)
        elif head == "f":
            toks = rest.split()
            if len(toks) < 3:
                raise InputError(f"{name}: line {lineno}: a face needs at least 3 corners; "
                                 "fix the file")
            for tok in toks:
                parts = tok.split("/")
                try:
                    iv = int(parts[0])
                    it = int(parts[1]) if len(parts) > 1 and parts[1] else 0
                    inn = int(parts[2]) if len(parts) > 2 and parts[2] else 0
                except ValueError as exc:
                    raise InputError(f"{name}: line {lineno}: bad face corner {tok!r}; "
                                     "fix the file") from exc
                # negative indices count back from the elements read so far
                iv = iv - 1 if iv > 0 else len(v) + iv if iv < 0 else -(2**62)
                it = it - 1 if it > 0 else len(vt) + it if it < 0 else -1
                inn = inn - 1 if inn > 0 else len(vn) + inn if inn < 0 else -1
                corners.append((iv, it, inn))
            sizes.append(len(toks))
        elif head in ("l", "p"):
            n_other += 1
    if not sizes:
        what = "only points or lines" if n_other else "no faces"
        raise InputError(f"{name}: the mesh has {what}; nmbake needs polygons, "
                         "export the surface")

    return _obj_mesh(name, v, vt, vn, sizes, np.asarray(corners, dtype=np.int64))


def _obj_mesh(name: str, v: list[str], vt: list[str], vn: list[str], sizes: Any,
              c: npt.NDArray[np.int64]) -> Mesh:
    """The mesh from OBJ records: element rows as text and face corners (v, vt, vn) 0-based,
    -1 where absent."""

    def floats(rows: list[str], width: int, what: str) -> npt.NDArray[np.float64]:
        if not rows:
            return np.zeros((0, width), dtype=np.float64)
        try:
            flat = np.fromstring(" ".join(rows), dtype=np.float64, sep=" ")
            if len(flat) == width * len(rows):
                return flat.reshape(-1, width)
        except ValueError:
            pass
        out = np.zeros((len(rows), width), dtype=np.float64)
        for i, r in enumerate(rows):
            vals = r.split()
            if len(vals) < width:
                raise InputError(f"{name}: {what} {i + 1} has {len(vals)} values, needs "
                                 f"{width}; fix the file")
            try:
                out[i] = [float(x) for x in vals[:width]]
            except ValueError as exc:
                raise InputError(f"{name}: {what} {i + 1} is not a number ({r!r}); "
                                 "fix the file") from exc
        return out

    pos = floats(v, 3, "vertex")
    uvt = floats(vt, 2, "texture coordinate")
    nrm = floats(vn, 3, "normal")
    for col, count, what in ((0, len(v), "vertex"), (1, len(vt), "texture coordinate"),
                             (2, len(vn), "normal")):
        idx = c[:, col]
        used = idx != -1 if col else np.ones(len(idx), dtype=bool)
        bad = used & ((idx < 0) | (idx >= count))
        if bad.any():
            raise InputError(f"{name}: {int(bad.sum())} face corners refer to a {what} that "
                             f"does not exist (there are {count}); the file is corrupt")
    has_uv = c[:, 1] >= 0
    has_n = c[:, 2] >= 0
    if has_uv.any() and not has_uv.all():
        raise InputError(f"{name}: {int((~has_uv).sum())} of {len(c)} face corners have no "
                         "texture coordinate; give every face UVs, or none and run "
                         "`nmbake unwrap`")
    if has_n.any() and not has_n.all():
        raise InputError(f"{name}: {int((~has_n).sum())} of {len(c)} face corners have no "
                         "normal; give every face normals, or none")
    # One vertex per distinct (v, vt, vn) triple, numbered in order of first use.
    dims = [len(v) + 1, len(vt) + 1, len(vn) + 1]
    if dims[0] * dims[1] * dims[2] < 2**62:  # one int64 key per (v, vt, vn) triple
        key = (c[:, 0] * dims[1] + (c[:, 1] + 1)) * dims[2] + (c[:, 2] + 1)
        _, first, inv = np.unique(key, return_index=True, return_inverse=True)
    else:
        _, first, inv = np.unique(c, axis=0, return_index=True, return_inverse=True)
    inv = inv.reshape(-1)
    order = np.argsort(first, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    vid = rank[inv]
    table = c[first[order]]
    tri = fan_triangulate(sizes, vid)
    return make_mesh(pos[table[:, 0]], tri,
                     normals=nrm[table[:, 2]] if has_n.all() else None,
                     uvs=uvt[table[:, 1]] if has_uv.all() else None, name=name)


def _write_obj(path: Path, mesh: Mesh) -> None:
    lines = ["# written by nmbake"]
    lines += [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in mesh.positions.tolist()]
    if mesh.uvs is not None:
        lines += [f"vt {u:.9g} {v:.9g}" for u, v in mesh.uvs.tolist()]
    if mesh.normals is not None:
        lines += [f"vn {x:.9g} {y:.9g} {z:.9g}" for x, y, z in mesh.normals.tolist()]
    t = (mesh.triangles + 1).tolist()
    if mesh.uvs is not None and mesh.normals is not None:
        lines += [f"f {a}/{a}/{a} {b}/{b}/{b} {c}/{c}/{c}" for a, b, c in t]
    elif mesh.uvs is not None:
        lines += [f"f {a}/{a} {b}/{b} {c}/{c}" for a, b, c in t]
    elif mesh.normals is not None:
        lines += [f"f {a}//{a} {b}//{b} {c}//{c}" for a, b, c in t]
    else:
        lines += [f"f {a} {b} {c}" for a, b, c in t]
    path.write_text("\n".join(lines) + "\n")


# --------------------------------------------------------------------------------------------
# PLY


_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
    "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}


def _read_ply_binary(data: bytes) -> dict[str, Any] | None:
    """The vertex and face tables of a binary PLY whose faces all have the same corner count,
    read straight into numpy (no trimesh import: half a second saved on every run); None for
    any other layout, which the general reader handles."""
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        return None
    header = data[:end].decode("ascii", errors="replace").splitlines()
    body = data.index(b"\n", end) + 1
    fmt = next((ln.split() for ln in header if ln.startswith("format")), [])
    if len(fmt) < 2 or fmt[1] not in ("binary_little_endian", "binary_big_endian"):
        return None
    order = "<" if fmt[1] == "binary_little_endian" else ">"
    elements: list[tuple[str, int, list[tuple[str, ...]]]] = []
    for ln in header:
        parts = ln.split()
        if parts and parts[0] == "element":
            elements.append((parts[1], int(parts[2]), []))
        elif parts and parts[0] == "property" and elements:
            elements[-1][2].append(tuple(parts[1:]))
    out: dict[str, Any] = {}
    offset = body
    for el_name, count, props in elements:
        if all(pr[0] != "list" for pr in props):
            try:
                dt = np.dtype([(pr[1], order + _PLY_TYPES[pr[0]]) for pr in props])
            except KeyError:
                return None
            out[el_name] = np.frombuffer(data, dtype=dt, count=count, offset=offset)
            offset += dt.itemsize * count
        elif el_name == "face" and len(props) == 1 and count > 0:
            _, ctype, itype, prop = props[0]
            if ctype not in _PLY_TYPES or itype not in _PLY_TYPES:
                return None
            cdt, idt = np.dtype(order + _PLY_TYPES[ctype]), np.dtype(order + _PLY_TYPES[itype])
            k = int(np.frombuffer(data, dtype=cdt, count=1, offset=offset)[0])
            dt = np.dtype([("n", cdt), ("i", idt, (k,))])
            if offset + dt.itemsize * count > len(data):
                return None
            table = np.frombuffer(data, dtype=dt, count=count, offset=offset)
            if (table["n"] != k).any():
                return None  # mixed polygon sizes: the general reader
            out["face"] = table["i"].astype(np.int64)
            offset += dt.itemsize * count
        else:
            return None
    return out


def _read_ply(p: Path) -> Mesh:
    name = str(p)
    data = p.read_bytes()
    fast = _read_ply_binary(data)
    if fast is not None and "vertex" in fast and "face" in fast:
        v = fast["vertex"]
        fields = v.dtype.names or ()

        def col(*names: str) -> npt.NDArray[np.float64] | None:
            if all(n in fields for n in names):
                return np.stack([v[n].astype(np.float64) for n in names], 1)
            return None

        pos = col("x", "y", "z")
        if pos is None:
            raise InputError(f"{name}: the PLY vertices have no x, y, z; re-export it")
        uv = col("s", "t")
        if uv is None:
            uv = col("u", "v")
        if uv is None:
            uv = col("texture_u", "texture_v")
        faces = fast["face"]
        if faces.shape[1] < 3:
            raise InputError(f"{name}: faces have fewer than 3 corners; fix the file")
        tri = fan_triangulate(np.full(len(faces), faces.shape[1]), faces.reshape(-1))
        return make_mesh(pos, tri, normals=col("nx", "ny", "nz"), uvs=uv, name=name)

    import io

    from trimesh.exchange.ply import load_ply

    loaded = load_ply(io.BytesIO(data))
    raw = loaded.get("metadata", {}).get("_ply_raw", {})
    if "vertex" not in raw:
        raise InputError(f"{name}: the PLY file has no vertex element; re-export it")
    vdata = raw["vertex"]["data"]
    fields = vdata.dtype.names or ()

    def cols(*names: str) -> npt.NDArray[np.float64] | None:
        if all(n in fields for n in names):
            return np.stack([np.asarray(vdata[n], dtype=np.float64).ravel() for n in names], 1)
        return None

    pos = cols("x", "y", "z")
    if pos is None:
        raise InputError(f"{name}: the PLY vertices have no x, y, z; re-export it")
    nrm = cols("nx", "ny", "nz")
    uv = cols("s", "t")
    if uv is None:
        uv = cols("u", "v")
    if uv is None:
        uv = cols("texture_u", "texture_v")
    face = raw.get("face")
    if face is None or len(face["data"]) == 0:
        raise InputError(f"{name}: the mesh has no faces (only points or lines); nmbake needs "
                         "polygons, export the surface")
    fdata = face["data"]
    key = next((k for k in ("vertex_indices", "vertex_index") if k in (fdata.dtype.names or ())),
               None)
    if key is None:
        raise InputError(f"{name}: the PLY faces have no vertex_indices; re-export it")
    lists = fdata[key]
    if lists.dtype.names:  # fixed-size lists: (count, indices)
        idx = np.asarray(lists[lists.dtype.names[1]])
        sizes = np.full(len(idx), idx.shape[1])
        flat = idx.reshape(-1)
    else:
        items = [np.asarray(x).ravel() for x in lists]
        sizes = np.array([len(x) for x in items])
        flat = np.concatenate(items) if items else np.zeros(0, dtype=np.int64)
    if (sizes < 3).any():
        raise InputError(f"{name}: {int((sizes < 3).sum())} faces have fewer than 3 corners; "
                         "fix the file")
    tri = fan_triangulate(sizes, flat)
    return make_mesh(pos, tri, normals=nrm, uvs=uv, name=name)


# --------------------------------------------------------------------------------------------
# glTF / GLB


class _Gltf:
    """The parsed document, its binary buffers and where each triangle primitive sits."""

    def __init__(self, doc: dict[str, Any], buffers: list[bytes | memoryview], path: Path):
        self.doc = doc
        self.buffers = buffers
        self.path = path
        self.prims: list[tuple[int, int, int]] = []  # (mesh, primitive, vertex count)

    def accessor(self, index: int, *, normalize: bool = True, copy: bool = True
                 ) -> npt.NDArray[Any]:
        """Accessor ``index`` as a (count, width) array; ``copy=False`` may return a read-only
        view of the buffer (for a caller that converts it anyway)."""
        acc = self.doc["accessors"][index]
        if "sparse" in acc:
            raise InputError(f"{self.path}: accessor {index} is sparse, which nmbake does not "
                             "read; re-export without sparse accessors")
        dtype = np.dtype(_COMPONENT[acc["componentType"]]).newbyteorder("<")
        width = _WIDTH[acc["type"]]
        count = int(acc["count"])
        if "bufferView" not in acc:
            out = np.zeros((count, width), dtype=dtype)
        else:
            view = self.doc["bufferViews"][acc["bufferView"]]
            buf = self.buffers[view["buffer"]]
            start = int(view.get("byteOffset", 0)) + int(acc.get("byteOffset", 0))
            stride = int(view.get("byteStride", 0)) or dtype.itemsize * width
            need = start + stride * (count - 1) + dtype.itemsize * width if count else start
            if need > len(buf) or need > int(view.get("byteOffset", 0)) + view["byteLength"]:
                raise InputError(f"{self.path}: accessor {index} reads past the end of its "
                                 "buffer; the file is truncated or corrupt")
            out = np.ndarray((count, width), dtype=dtype, buffer=buf, offset=start,
                             strides=(stride, dtype.itemsize))
            if copy:
                out = out.copy()
        if normalize and acc.get("normalized") and dtype.kind in "iu":
            info = np.iinfo(dtype)
            out = np.maximum(out.astype(np.float64) / info.max, -1.0)
        return out


def _load_gltf(p: Path) -> _Gltf:
    data = p.read_bytes()
    buffers: list[bytes | memoryview] = []
    if p.suffix.lower() == ".glb" or data[:4] == b"glTF":
        if len(data) < 20:
            raise InputError(f"{p}: too short for a GLB file; the file is truncated")
        magic, version, length = struct.unpack_from("<III", data, 0)
        if magic != _GLB_MAGIC:
            raise InputError(f"{p}: not a GLB file (bad magic); check the file")
        if version != 2:
            raise InputError(f"{p}: glTF version {version}; nmbake reads glTF 2.0")
        off = 12
        doc = None
        bin_chunk: bytes | memoryview = b""
        view = memoryview(data)  # chunks without copying them
        while off + 8 <= min(length, len(data)):
            clen, ctype = struct.unpack_from("<II", data, off)
            chunk = view[off + 8:off + 8 + clen]
            if len(chunk) < clen:
                raise InputError(f"{p}: GLB chunk runs past the end; the file is truncated")
            if ctype == _CHUNK_JSON:
                doc = json.loads(bytes(chunk).decode("utf-8"))
            elif ctype == _CHUNK_BIN:
                bin_chunk = chunk
            off += 8 + clen
        if doc is None:
            raise InputError(f"{p}: GLB file without a JSON chunk; the file is corrupt")
    else:
        doc = json.loads(data.decode("utf-8"))
        bin_chunk = b""
    if not isinstance(doc, dict) or "asset" not in doc:
        raise InputError(f"{p}: not a glTF document (no 'asset'); check the file")
    for i, b in enumerate(doc.get("buffers", [])):
        uri = b.get("uri")
        if uri is None:
            buffers.append(bin_chunk)
        elif uri.startswith("data:"):
            buffers.append(base64.b64decode(uri.split(",", 1)[1]))
        else:
            from urllib.parse import unquote

            bp = p.parent / unquote(uri)
            if not bp.exists():
                raise InputError(f"{p}: buffer {i} file {bp} is missing; keep the .bin beside "
                                 "the .gltf")
            buffers.append(bp.read_bytes())
    return _Gltf(doc, buffers, p)


def _floats(a: npt.NDArray[Any]) -> npt.NDArray[np.floating[Any]]:
    """Accessor values ``a`` as floats: float32 and float64 as they are, integers as float64
    (:func:`~nmbake.mesh.make_mesh` checks and rounds them to float32 once)."""
    return a if a.dtype.kind == "f" else a.astype(np.float64)


def _cat(arrays: list[npt.NDArray[Any]]) -> npt.NDArray[Any]:
    """``np.concatenate``, without the copy for a single part."""
    return arrays[0] if len(arrays) == 1 else np.concatenate(arrays)


def _read_gltf(p: Path) -> Mesh:
    g = _load_gltf(p)
    name = str(p)
    positions, normals, uvs, tris, parts = [], [], [], [], []
    tangents: list[npt.NDArray[np.float64] | None] = []
    generated = False
    any_lines = False
    for mi, mesh in enumerate(g.doc.get("meshes", [])):
        for pi, prim in enumerate(mesh.get("primitives", [])):
            mode = prim.get("mode", 4)
            if mode != 4:
                if mode in (0, 1, 2, 3):
                    any_lines = True
                    continue
                raise InputError(f"{name}: mesh {mi} primitive {pi} uses triangle strips or "
                                 f"fans (mode {mode}); re-export as plain triangles")
            attrs = prim.get("attributes", {})
            if "POSITION" not in attrs:
                raise InputError(f"{name}: mesh {mi} primitive {pi} has no POSITION")
            # Views of the file where make_mesh copies anyway (it checks and converts them).
            pos = _floats(g.accessor(attrs["POSITION"], copy=False))
            nv = len(pos)
            if "indices" in prim:
                idx = g.accessor(prim["indices"], normalize=False, copy=False).reshape(-1)
            else:
                idx = np.arange(nv, dtype=np.int64)
            if len(idx) % 3:
                raise InputError(f"{name}: mesh {mi} primitive {pi} has {len(idx)} indices, "
                                 "not a multiple of 3; the file is corrupt")
            if len(idx) == 0:
                continue
            if (idx >= nv).any():
                raise InputError(f"{name}: mesh {mi} primitive {pi} has indices beyond its "
                                 f"{nv} vertices; the file is corrupt")
            tri = idx.reshape(-1, 3)
            nrm = _floats(g.accessor(attrs["NORMAL"], copy=False)) if "NORMAL" in attrs else None
            if nrm is not None and len(nrm) != nv:
                raise InputError(f"{name}: mesh {mi} primitive {pi} has {len(nrm)} normals for "
                                 f"{nv} vertices; re-export the file")
            if nrm is None:
                generated = True
                nrm = smooth_normals(pos, tri).astype(np.float64)
            uv = None
            if "TEXCOORD_0" in attrs:
                uv = _floats(g.accessor(attrs["TEXCOORD_0"]))[:, :2]
                if len(uv) != nv:
                    raise InputError(f"{name}: mesh {mi} primitive {pi} has {len(uv)} uvs for "
                                     f"{nv} vertices; re-export the file")
                uv[:, 1] = 1.0 - uv[:, 1].astype(np.float64)  # glTF v' = 1 - v, rounded once
            tan = None
            if "TANGENT" in attrs:
                # Stored as nmbake (and Blender) write them: T and w for v up.
                tan = _floats(g.accessor(attrs["TANGENT"], copy=False))
                if tan.shape != (nv, 4):
                    raise InputError(f"{name}: mesh {mi} primitive {pi} has TANGENT of shape "
                                     f"{tan.shape} for {nv} vertices; re-export the file")
            positions.append(pos)
            normals.append(nrm)
            uvs.append(uv)
            tangents.append(tan)
            offset = sum(n for n, _ in parts)
            tris.append(tri.astype(np.int64) + offset if offset else tri)
            parts.append((nv, len(tri)))
            g.prims.append((mi, pi, nv))
    if not parts:
        what = "only points or lines" if any_lines else "no faces"
        raise InputError(f"{name}: the mesh has {what}; nmbake needs triangles, "
                         "export the surface")
    all_uv = None if any(u is None for u in uvs) else _cat(uvs)
    all_tan = None if any(t is None for t in tangents) else _cat(tangents)
    mesh = make_mesh(_cat(positions), _cat(tris), normals=_cat(normals), uvs=all_uv,
                     tangents=all_tan, name=name, parts=tuple(parts), source=g)
    return mesh.replace(normals_generated=generated)


class _BinWriter:
    """The binary buffer being assembled: chunks are kept as given (bytes, or views of the
    arrays) and written out once, not joined into one copy first."""

    def __init__(self) -> None:
        self.chunks: list[bytes | memoryview] = []
        self.size = 0
        self.views: list[dict[str, Any]] = []
        self.accessors: list[dict[str, Any]] = []

    def add_bytes(self, data: bytes | memoryview) -> int:
        pad = (-self.size) % 8
        if pad:
            self.chunks.append(b"\0" * pad)
            self.size += pad
        off = self.size
        self.chunks.append(data)
        self.size += len(data)
        return off

    def add_accessor(self, arr: npt.NDArray[Any], type_: str, *, target: int | None,
                     normalized: bool = False, minmax: bool = False) -> dict[str, Any]:
        arr = np.ascontiguousarray(arr)
        inv = {np.dtype(v): k for k, v in _COMPONENT.items()}
        ctype = inv[arr.dtype]
        # a little-endian contiguous array is used in place (its bytes are written at the end)
        stored = np.ascontiguousarray(arr, dtype=arr.dtype.newbyteorder("<"))
        off = self.add_bytes(memoryview(stored.reshape(-1)).cast("B"))
        view: dict[str, Any] = {"buffer": 0, "byteOffset": off, "byteLength": arr.nbytes}
        if target is not None:
            view["target"] = target
        acc: dict[str, Any] = {"bufferView": None, "componentType": ctype,
                               "count": int(len(arr)), "type": type_}
        if normalized:
            acc["normalized"] = True
        if minmax and len(arr):
            a2 = arr.reshape(len(arr), -1)
            acc["min"] = [float(x) for x in a2.min(axis=0)]
            acc["max"] = [float(x) for x in a2.max(axis=0)]
            if arr.dtype.kind in "iu":
                acc["min"] = [int(x) for x in acc["min"]]
                acc["max"] = [int(x) for x in acc["max"]]
        self.views.append(view)
        self.accessors.append(acc)
        return acc

    @property
    def padded_size(self) -> int:
        """Bytes in the buffer, padded to a multiple of 4 as glTF requires."""
        return self.size + (-self.size) % 4

    def data(self) -> bytes:
        blob = b"".join(self.chunks)
        return blob + b"\0" * (self.padded_size - len(blob))

    def write_to(self, fh: Any) -> None:
        for chunk in self.chunks:
            fh.write(chunk)
        fh.write(b"\0" * (self.padded_size - self.size))


def _unit_rows(a: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
    """Rows of ``a`` (N, k) scaled to unit length in float64 (zero rows kept), as float32."""
    x = a.astype(np.float64)
    n = np.sqrt(np.add.reduce(x * x, axis=1, keepdims=True))  # what np.linalg.norm computes
    np.divide(x, n, out=x, where=n > 0)
    return x.astype(np.float32)


def _only_rewritten_accessors(doc: dict[str, Any], prims: list[tuple[int, int, int]]) -> bool:
    """Whether every accessor of ``doc`` can only be used by the primitives ``prims`` (mesh,
    primitive, vertices), all of which the writer rewrites with new accessors.

    In core glTF 2.0 accessors are used by mesh primitives, skins and animations; an extension
    may use them too, so a file with extensions, skins or animations, or with primitives that
    are not rewritten (points, lines), keeps all of its accessors.
    """
    if doc.get("extensionsUsed") or doc.get("extensionsRequired") or doc.get("skins") \
            or doc.get("animations"):
        return False
    rewritten = {(mi, pi) for mi, pi, _ in prims}
    return all((mi, pi) in rewritten for mi, mesh in enumerate(doc.get("meshes", []))
               for pi, _ in enumerate(mesh.get("primitives", [])))


def _keep_image_views(doc: dict[str, Any], src: _Gltf, w: _BinWriter) -> None:
    """Drop ``doc``'s accessors and the buffer views only they used; copy the views that
    images use into ``w`` (the only other users of buffer views in core glTF 2.0)."""
    old = doc.get("bufferViews", [])
    used = sorted({img["bufferView"] for img in doc.get("images", []) if "bufferView" in img})
    views = []
    for i in used:
        view = dict(old[i])
        start = int(view.get("byteOffset", 0))
        view["byteOffset"] = w.add_bytes(
            memoryview(src.buffers[view["buffer"]])[start:start + int(view["byteLength"])])
        view["buffer"] = 0
        views.append(view)
    renumber = {v: i for i, v in enumerate(used)}
    for img in doc.get("images", []):
        if "bufferView" in img:
            img["bufferView"] = renumber[img["bufferView"]]
    doc["bufferViews"] = views
    doc["accessors"] = []


def _write_gltf(path: Path, mesh: Mesh, *, binary: bool) -> None:
    src = mesh.source if isinstance(mesh.source, _Gltf) else None
    parts = mesh.parts or ((mesh.n_vertices, mesh.n_triangles),)
    w = _BinWriter()
    if src is not None and len(src.prims) == len(parts):
        doc = copy.deepcopy(src.doc)
        if _only_rewritten_accessors(doc, src.prims):
            _keep_image_views(doc, src, w)
        else:
            # Keep every existing buffer view: append the old buffers into the new buffer.
            offsets = [w.add_bytes(b) for b in src.buffers]
            for view in doc.get("bufferViews", []):
                view["byteOffset"] = int(view.get("byteOffset", 0)) + offsets[view["buffer"]]
                view["buffer"] = 0
        first_view = len(doc.get("bufferViews", []))
        first_acc = len(doc.get("accessors", []))
        prim_refs = src.prims
    else:
        doc = {"asset": {"version": "2.0", "generator": "nmbake"}, "scene": 0,
               "scenes": [{"nodes": [0]}], "nodes": [{"mesh": 0}],
               "meshes": [{"primitives": [{"attributes": {}} for _ in parts]}]}
        first_view = first_acc = 0
        prim_refs = [(0, i, 0) for i in range(len(parts))]
        src = None
    v0 = t0 = 0
    orig_off = 0
    for (nv, nt), (mi, pi, n_orig) in zip(parts, prim_refs, strict=True):
        sl = slice(v0, v0 + nv)
        prim = doc["meshes"][mi]["primitives"][pi]
        old_attrs = dict(prim.get("attributes", {}))
        attrs: dict[str, Any] = {}
        start_acc = len(w.accessors)
        attrs["POSITION"] = w.add_accessor(np.asarray(mesh.positions[sl], dtype=np.float32),
                                           "VEC3", target=34962, minmax=True)
        if mesh.normals is not None:
            attrs["NORMAL"] = w.add_accessor(_unit_rows(mesh.normals[sl]), "VEC3", target=34962)
        if mesh.tangents is not None:
            tan = np.array(mesh.tangents[sl], dtype=np.float32)
            tan[:, :3] = _unit_rows(tan[:, :3])
            tan[:, 3] = np.where(tan[:, 3] < 0, -1.0, 1.0)
            attrs["TANGENT"] = w.add_accessor(tan, "VEC4", target=34962)
        if mesh.uvs is not None:
            uv = np.array(mesh.uvs[sl], dtype=np.float32)
            uv[:, 1] = 1.0 - uv[:, 1].astype(np.float64)  # glTF v' = 1 - v, rounded once
            attrs["TEXCOORD_0"] = w.add_accessor(uv, "VEC2", target=34962)
        if src is not None:
            # Attributes nmbake does not model follow the vertices they belong to.
            rows = (np.arange(nv) if mesh.source_vertex is None
                    else mesh.source_vertex[sl] - orig_off)
            for key, acc_i in old_attrs.items():
                if key in ("POSITION", "NORMAL", "TANGENT", "TEXCOORD_0"):
                    continue
                old = src.doc["accessors"][acc_i]
                vals = src.accessor(acc_i, normalize=False)[rows]
                attrs[key] = w.add_accessor(vals.reshape(nv, -1), old["type"], target=34962,
                                            normalized=bool(old.get("normalized")))
            if "targets" in prim:
                new_targets = []
                for target in prim["targets"]:
                    nt_: dict[str, Any] = {}
                    for key, acc_i in target.items():
                        old = src.doc["accessors"][acc_i]
                        vals = src.accessor(acc_i, normalize=False)[rows]
                        nt_[key] = w.add_accessor(vals.reshape(nv, -1), old["type"],
                                                  target=34962, minmax=key == "POSITION",
                                                  normalized=bool(old.get("normalized")))
                    new_targets.append(nt_)
                prim["targets"] = new_targets
        tri = mesh.triangles[t0:t0 + nt]
        if v0:
            tri = tri - v0
        itype = np.uint16 if nv < 65535 else np.uint32
        ind = w.add_accessor(tri.reshape(-1).astype(itype), "SCALAR", target=34963)
        prim["attributes"] = attrs
        prim["indices"] = ind
        prim.pop("mode", None)
        for k, acc in enumerate(w.accessors[start_acc:], start=start_acc):
            acc["bufferView"] = first_view + k
        v0 += nv
        t0 += nt
        orig_off += n_orig
    # Replace accessor dicts in primitives by their indices.
    acc_index = {id(a): first_acc + i for i, a in enumerate(w.accessors)}
    for mi, pi, _ in prim_refs:
        prim = doc["meshes"][mi]["primitives"][pi]
        prim["attributes"] = {k: acc_index[id(a)] for k, a in prim["attributes"].items()}
        prim["indices"] = acc_index[id(prim["indices"])]
        if "targets" in prim and src is not None:
            prim["targets"] = [{k: acc_index[id(a)] if isinstance(a, dict) else a
                                for k, a in t.items()} for t in prim["targets"]]
    doc.setdefault("accessors", []).extend(w.accessors)
    doc.setdefault("bufferViews", []).extend(w.views)
    size = w.padded_size
    if binary:
        doc["buffers"] = [{"byteLength": size}]
    else:
        doc["buffers"] = [{"byteLength": size, "uri": "data:application/octet-stream;"
                           "base64," + base64.b64encode(w.data()).decode("ascii")}]
    text = json.dumps(doc, separators=(",", ":")).encode("utf-8")
    if not binary:
        path.write_bytes(text)
        return
    text += b" " * ((-len(text)) % 4)
    total = 12 + 8 + len(text) + 8 + size
    with open(path, "wb") as fh:
        fh.write(struct.pack("<III", _GLB_MAGIC, 2, total))
        fh.write(struct.pack("<II", len(text), _CHUNK_JSON))
        fh.write(text)
        fh.write(struct.pack("<II", size, _CHUNK_BIN))
        w.write_to(fh)


# --------------------------------------------------------------------------------------------
# writing


def write_mesh(path: str | Path, mesh: Mesh, *, inputs: list[Path | None] | tuple[Any, ...] = ()
               ) -> Path:
    """Write ``mesh`` atomically; the format follows the extension.

    ``.glb``/``.gltf``: ``POSITION``, ``NORMAL`` (unit), ``TANGENT`` (VEC4, unit xyz,
    ``w = +-1``), ``TEXCOORD_0`` (``v' = 1 - v``); a mesh read from glTF keeps its nodes,
    materials, textures and other attributes. ``.npz``: the per-vertex arrays (``positions``,
    ``normals``, ``uvs``, ``tangents``, ``triangles``, ``source_vertex``). ``.obj``/``.ply``:
    positions, normals and uvs (no tangents).

    Raises
    ------
    OutputError
        Unknown extension, or the path is one of ``inputs``.
    """
    p = Path(path)
    ext = p.suffix.lower()
    if ext not in WRITE_FORMATS:
        raise OutputError(f"{p}: unknown mesh format {ext or '(none)'}; write one of "
                          f"{', '.join(WRITE_FORMATS)}")
    with atomic_output(p, inputs=inputs) as tmp:
        if ext in (".glb", ".gltf"):
            _write_gltf(tmp, mesh, binary=ext == ".glb")
        elif ext == ".npz":
            arrays = {"positions": mesh.positions, "triangles": mesh.triangles}
            for key in ("normals", "uvs", "tangents", "source_vertex"):
                val = getattr(mesh, key)
                if val is not None:
                    arrays[key] = val
            with open(tmp, "wb") as fh:
                np.savez(fh, **arrays)
        elif ext == ".obj":
            _write_obj(tmp, mesh)
        else:
            import trimesh

            tm = trimesh.Trimesh(mesh.positions, mesh.triangles, vertex_normals=mesh.normals,
                                 process=False)
            if mesh.uvs is not None:
                tm.visual = trimesh.visual.TextureVisuals(uv=mesh.uvs)
            tmp.write_bytes(tm.export(file_type="ply", include_attributes=True))
    return p
