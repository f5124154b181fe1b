"""glTF and GLB: a reader of our own, so that a multi-primitive file's nodes, materials and
textures can be written back untouched.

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

from nmbake.errors import InputError
from nmbake.mesh import Mesh, make_mesh, smooth_normals

_COMPONENT = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32,
              5126: np.float32}
_WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
_GLB_MAGIC = 0x46546C67
_CHUNK_JSON = 0x4E4F534A
_CHUNK_BIN = 0x004E4942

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


def read_gltf(p: Path) -> Mesh:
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


def write_gltf(path: Path, mesh: Mesh) -> None:
    """A ``.gltf`` with its buffer embedded as base64."""
    _write_gltf(path, mesh, binary=False)


def write_glb(path: Path, mesh: Mesh) -> None:
    """A binary ``.glb``."""
    _write_gltf(path, mesh, binary=True)
