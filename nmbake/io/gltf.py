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
from nmbake.io.gltf_files import (
    CHUNK_BIN,
    CHUNK_JSON,
    GLB_MAGIC,
    glb_chunks,
    non_negative,
    read_buffer,
    uri_file,
)
from nmbake.mesh import Mesh, make_mesh, smooth_normals

_COMPONENT = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32,
              5126: np.float32}
_WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
_MAX_ZERO_ACCESSOR = 1 << 24
# An accessor without data is zeros: a count this large is a memory bomb, not a mesh.
_COMPRESSED = ("KHR_draco_mesh_compression", "EXT_meshopt_compression",
               "KHR_meshopt_compression")
# Required, they hold the geometry in the extension: the accessors left have no data and would
# read as zeros (a mesh of one point).
_HARMLESS = ("KHR_materials_", "KHR_texture_", "EXT_texture_", "KHR_lights_", "MSFT_texture_",
             "KHR_mesh_quantization")
# Required extensions that leave the geometry as core glTF reads it (materials, textures,
# lights; quantized accessors are read as the accessor types say). The spec bids a loader
# refuse any other required extension: EXT_mesh_gpu_instancing, for one, places copies that
# the node's transform alone does not show.


class _Gltf:
    """The parsed document, its binary buffers and where each triangle primitive sits."""

    def __init__(self, doc: dict[str, Any], buffers: list[bytes | memoryview], path: Path):
        self.doc = doc
        self.buffers = buffers
        self.path = path
        self.prims: list[tuple[int, int, int]] = []  # (mesh, primitive, vertex count)
        # bytes read from disk: the .gltf/.glb and each buffer file beside it
        self.nbytes = 0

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
        count = non_negative(acc.get("count"), f"accessor {index} count", self.path)
        if "bufferView" not in acc:
            if count > _MAX_ZERO_ACCESSOR:
                raise InputError(f"{self.path}: accessor {index} has no data but claims {count} "
                                 "elements; the file is corrupt")
            out = np.zeros((count, width), dtype=dtype)
        else:
            views = self.doc["bufferViews"]
            vi = non_negative(acc["bufferView"], f"accessor {index} bufferView", self.path)
            if vi >= len(views):
                raise InputError(f"{self.path}: accessor {index} names bufferView {vi} of "
                                 f"{len(views)}; the file is corrupt")
            view = views[vi]
            buf = self.buffers[view["buffer"]]
            first = int(view.get("byteOffset", 0))
            start = first + non_negative(acc.get("byteOffset", 0),
                                         f"accessor {index} byteOffset", self.path)
            stride = non_negative(view.get("byteStride", 0), f"bufferView {vi} byteStride",
                                  self.path)
            stride = stride or dtype.itemsize * width
            need = start + stride * (count - 1) + dtype.itemsize * width if count else start
            if need > len(buf) or need > first + int(view["byteLength"]):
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
    bin_chunk: bytes | memoryview | None = None
    if p.suffix.lower() == ".glb" or data[:4] == b"glTF":
        doc, bin_chunk = glb_chunks(p, data)
    else:
        doc = json.loads(data.decode("utf-8"))
    if not isinstance(doc, dict) or "asset" not in doc:
        raise InputError(f"{p}: not a glTF document (no 'asset'); check the file")
    required = doc.get("extensionsRequired", [])
    required = [e for e in required if isinstance(e, str)] if isinstance(required, list) else []
    compressed = [e for e in required if e in _COMPRESSED]
    if compressed:
        raise InputError(f"{p}: the file requires {compressed[0]} (compressed geometry), which "
                         "nmbake does not decode; re-export without mesh compression (or "
                         "decompress it, e.g. `gltf-transform copy`)")
    unknown = [e for e in required if not e.startswith(_HARMLESS)]
    if unknown:
        raise InputError(f"{p}: the file requires the extension {unknown[0]}, which nmbake does "
                         "not read (the glTF spec bids a loader refuse it); re-export without "
                         "it (for EXT_mesh_gpu_instancing: realise the instances, e.g. "
                         "`gltf-transform uninstance`)")
    for i, img in enumerate(doc.get("images", [])):
        uri = img.get("uri")
        if uri is not None and not (isinstance(uri, str) and uri.startswith("data:")):
            uri_file(p, uri, f"image {i}")  # checked, never read here
    bufs = [read_buffer(p, i, b, bin_chunk) for i, b in enumerate(doc.get("buffers", []))]
    for i, view in enumerate(doc.get("bufferViews", [])):
        b = non_negative(view.get("buffer"), f"bufferView {i} buffer", p)
        off = non_negative(view.get("byteOffset", 0), f"bufferView {i} byteOffset", p)
        length = non_negative(view.get("byteLength"), f"bufferView {i} byteLength", p)
        if b >= len(bufs) or off + length > int(doc["buffers"][b]["byteLength"]):
            raise InputError(f"{p}: bufferView {i} lies outside its buffer; the file is "
                             "corrupt")
    g = _Gltf(doc, bufs, p)
    g.nbytes = len(data) + sum(len(b) for b, spec in zip(bufs, doc.get("buffers", []),
                                                           strict=True)
                               if isinstance(spec.get("uri"), str)
                               and not spec["uri"].startswith("data:"))
    return g


def _floats(a: npt.NDArray[Any]) -> npt.NDArray[np.floating[Any]]:
    """Accessor values ``a`` as floats: float32 and float64 as they are, integers as float64
    (:func:`~nmbake.mesh.make_mesh` checks and rounds them to float32 once)."""
    return a if a.dtype.kind == "f" else a.astype(np.float64)


def _cat(arrays: list[npt.NDArray[Any]]) -> npt.NDArray[Any]:
    """``np.concatenate``, without the copy for a single part."""
    return arrays[0] if len(arrays) == 1 else np.concatenate(arrays)


_Arrays = tuple[Any, Any, Any, Any, Any]


def _primitive(g: _Gltf, name: str, mi: int, pi: int, prim: dict[str, Any]) -> _Arrays | None:
    """(positions, triangles, normals or None, uvs, tangents) of a triangle primitive; None
    for points and lines."""
    where = f"{name}: mesh {mi} primitive {pi}"
    mode = prim.get("mode", 4)
    if mode != 4:
        if mode in (0, 1, 2, 3):
            return None
        raise InputError(f"{where} uses triangle strips or fans (mode {mode}); re-export as "
                         "plain triangles")
    attrs = prim.get("attributes", {})
    if "POSITION" not in attrs:
        raise InputError(f"{where} has no POSITION")
    # Views of the file where make_mesh copies anyway (it checks and converts them).
    pos = _floats(g.accessor(attrs["POSITION"], copy=False))
    nv = len(pos)
    if "indices" in prim:
        idx = g.accessor(prim["indices"], normalize=False, copy=False).reshape(-1)
    else:
        idx = np.arange(nv, dtype=np.int64)
    if len(idx) % 3:
        raise InputError(f"{where} has {len(idx)} indices, not a multiple of 3; the file is "
                         "corrupt")
    if idx.dtype.kind != "u":
        raise InputError(f"{where} has indices of type {idx.dtype}; glTF indices are unsigned "
                         "integers, the file is corrupt")
    if len(idx) and (idx >= nv).any():
        raise InputError(f"{where} has indices beyond its {nv} vertices; the file is corrupt")
    nrm = _floats(g.accessor(attrs["NORMAL"], copy=False)) if "NORMAL" in attrs else None
    if nrm is not None and nrm.shape != (nv, 3):
        raise InputError(f"{where} has {len(nrm)} normals for {nv} vertices; re-export the file")
    uv = None
    if "TEXCOORD_0" in attrs:
        uv = _floats(g.accessor(attrs["TEXCOORD_0"]))[:, :2]
        if uv.shape != (nv, 2):
            raise InputError(f"{where} has {len(uv)} uvs for {nv} vertices; re-export the file")
        uv[:, 1] = 1.0 - uv[:, 1].astype(np.float64)  # glTF v' = 1 - v, rounded once
    tan = None
    if "TANGENT" in attrs:
        # Stored as nmbake (and Blender) write them: T and w for v up.
        tan = _floats(g.accessor(attrs["TANGENT"], copy=False))
        if tan.shape != (nv, 4):
            raise InputError(f"{where} has TANGENT of shape {tan.shape} for {nv} vertices; "
                             "re-export the file")
    return pos, idx.reshape(-1, 3), nrm, uv, tan


def read_gltf(p: Path) -> Mesh:
    """Every triangle primitive of a glTF/GLB as one part, in its mesh's own space, named by
    its mesh; ``instances`` say where the scene's nodes place them (``unplaced`` where they
    place none)."""
    try:
        return _read_gltf(p)
    except (AttributeError, TypeError, KeyError, IndexError, ValueError, OverflowError,
            RecursionError) as exc:
        # a document of the wrong shape (a list where an object belongs, and so on)
        raise InputError(f"{p}: the glTF document is malformed ({type(exc).__name__}: "
                         f"{str(exc).splitlines()[0][:120] if str(exc) else 'corrupt'}); "
                         "re-export it or check it with the Khronos glTF validator") from None


def _read_gltf(p: Path) -> Mesh:
    from nmbake.io.gltf_scene import instance_labels, part_labels, scene_instances

    g = _load_gltf(p)
    name = str(p)
    found: list[tuple[int, int, _Arrays]] = []
    any_lines = False
    for mi, mesh in enumerate(g.doc.get("meshes", [])):
        for pi, prim in enumerate(mesh.get("primitives", [])):
            arrays = _primitive(g, name, mi, pi, prim)
            any_lines = any_lines or arrays is None
            if arrays is not None and len(arrays[1]):
                found.append((mi, pi, arrays))
    if not found:
        what = "only points or lines" if any_lines else "no faces"
        raise InputError(f"{name}: the mesh has {what}; nmbake needs triangles, "
                         "export the surface")
    generated = any(a[2] is None for _, _, a in found)
    offsets = np.cumsum([0] + [len(a[0]) for _, _, a in found])
    tris = [a[1].astype(np.int64) + o if o else a[1] for (_, _, a), o in zip(found, offsets,
                                                                          strict=False)]
    normals = [smooth_normals(a[0], a[1]) if a[2] is None else a[2] for _, _, a in found]
    uvs = [a[3] for _, _, a in found]
    tangents = [a[4] for _, _, a in found]
    g.prims.extend((mi, pi, len(a[0])) for mi, pi, a in found)
    prims = [(mi, pi) for mi, pi, _ in found]
    labels = part_labels(g.doc, prims)
    rows = scene_instances(g.doc, name, {mp: k for k, mp in enumerate(prims)})
    names = instance_labels(g.doc, rows, labels)
    mats = g.doc.get("materials", [])

    def material(mi: int, pi: int) -> str | None:
        k = g.doc["meshes"][mi]["primitives"][pi].get("material")
        if not isinstance(k, int) or not 0 <= k < len(mats):
            return None
        return str(mats[k].get("name") or f"material{k}")

    materials = tuple(material(mi, pi) for mi, pi in prims)
    colors = {}
    for k, mat in enumerate(mats):
        factor = mat.get("pbrMetallicRoughness", {}).get("baseColorFactor")
        if isinstance(factor, list) and len(factor) == 4 and \
                all(isinstance(c, int | float) for c in factor):
            colors[str(mat.get("name") or f"material{k}")] = tuple(float(c) for c in factor)
    mesh = make_mesh(
        _cat([a[0] for _, _, a in found]), _cat(tris), normals=_cat(normals),
        uvs=None if any(u is None for u in uvs) else _cat(uvs),
        tangents=None if any(t is None for t in tangents) else _cat(tangents),
        name=name, parts=tuple((len(a[0]), len(a[1])) for _, _, a in found), source=g,
        copy=len(found) == 1,  # one part's arrays view the file; several are concatenated
        read_bytes=g.nbytes,
        part_names=tuple(labels) if any(g.doc["meshes"][mi].get("name") for mi, _ in prims)
        else (),  # the file names none
        part_materials=materials if any(m is not None for m in materials) else (),
        material_colors=tuple((m, colors[m]) for m in dict.fromkeys(materials) if m in colors),
        instances=tuple((part, m, n) for (part, m, _), n in zip(rows, names, strict=True)),
        unplaced="" if rows else name)  # a library: docs/conventions.md, parts and space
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


def _new_document(mesh: Mesh, n_parts: int) -> dict[str, Any]:
    """A document for a mesh that did not come from glTF: a node and a mesh per part, named
    by the part (glTF names meshes and nodes, not primitives, and a reader gives each mesh's
    name back), and a material per distinct material name with its base colour."""
    names = list(mesh.part_materials[:n_parts])
    distinct = list(dict.fromkeys(m for m in names if m is not None))
    colors = dict(mesh.material_colors)
    materials = []
    for m in distinct:
        mat: dict[str, Any] = {"name": m}
        if m in colors:
            mat["pbrMetallicRoughness"] = {"baseColorFactor": [float(c) for c in colors[m]]}
            if colors[m][3] < 1:  # an OBJ's d < 1: glTF ignores alpha unless told to blend
                mat["alphaMode"] = "BLEND"
        materials.append(mat)
    meshes, nodes = [], []
    for i in range(n_parts):
        prim: dict[str, Any] = {"attributes": {}}
        if i < len(names) and names[i] is not None:
            prim["material"] = distinct.index(names[i])
        item: dict[str, Any] = {"primitives": [prim]}
        node: dict[str, Any] = {"mesh": i}
        if i < len(mesh.part_names) and mesh.part_names[i]:
            item["name"] = node["name"] = mesh.part_names[i]
        meshes.append(item)
        nodes.append(node)
    doc: dict[str, Any] = {"asset": {"version": "2.0", "generator": "nmbake"}, "scene": 0,
                           "scenes": [{"nodes": list(range(n_parts))}], "nodes": nodes,
                           "meshes": meshes}
    if materials:
        doc["materials"] = materials
    return doc


_PrimRef = tuple[int, int, int]  # (mesh, primitive, vertices in the source file)


def _start_document(mesh: Mesh, w: _BinWriter, n_parts: int
                    ) -> tuple[dict[str, Any], int, int, list[_PrimRef], _Gltf | None]:
    """The document to fill: a copy of the source glTF (its buffer data carried into ``w``)
    or a new one; the first new buffer view and accessor index; where each part goes."""
    src = mesh.source if isinstance(mesh.source, _Gltf) else None
    if src is None or len(src.prims) != n_parts:
        return _new_document(mesh, n_parts), 0, 0, [(i, 0, 0) for i in range(n_parts)], None
    doc = copy.deepcopy(src.doc)
    if _only_rewritten_accessors(doc, src.prims):
        _keep_image_views(doc, src, w)
    else:
        # Keep every existing buffer view: append the old buffers into the new buffer.
        offsets = [w.add_bytes(b) for b in src.buffers]
        for view in doc.get("bufferViews", []):
            view["byteOffset"] = int(view.get("byteOffset", 0)) + offsets[view["buffer"]]
            view["buffer"] = 0
    return (doc, len(doc.get("bufferViews", [])), len(doc.get("accessors", [])), src.prims,
            src)


def _modelled_attributes(w: _BinWriter, mesh: Mesh, sl: slice) -> dict[str, Any]:
    """POSITION, NORMAL (unit), TANGENT (unit xyz, w = +-1) and TEXCOORD_0 (v' = 1 - v)."""
    attrs: dict[str, Any] = {}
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
    return attrs


def _carried(w: _BinWriter, src: _Gltf, refs: dict[str, int], rows: npt.NDArray[Any],
             *, minmax: bool = False) -> dict[str, Any]:
    """The source accessors ``refs`` (name -> index) taken at ``rows``, as new accessors."""
    out: dict[str, Any] = {}
    for key, acc_i in refs.items():
        old = src.doc["accessors"][acc_i]
        vals = src.accessor(acc_i, normalize=False, copy=False)[rows]  # the take copies
        out[key] = w.add_accessor(vals.reshape(len(rows), -1), old["type"], target=34962,
                                  minmax=minmax and key == "POSITION",
                                  normalized=bool(old.get("normalized")))
    return out


def _fill_primitive(w: _BinWriter, mesh: Mesh, prim: dict[str, Any], src: _Gltf | None,
                    sl: slice, tri: npt.NDArray[np.int64], first_row: int) -> None:
    """Point ``prim`` at new accessors (as dicts, numbered later) for the part ``sl``."""
    nv = sl.stop - sl.start
    old_attrs = dict(prim.get("attributes", {}))
    attrs = _modelled_attributes(w, mesh, sl)
    if src is not None:
        # Attributes nmbake does not model follow the vertices they belong to.
        rows = (np.arange(nv) if mesh.source_vertex is None
                else mesh.source_vertex[sl] - first_row)
        attrs.update(_carried(w, src, {k: i for k, i in old_attrs.items() if k not in
                                       ("POSITION", "NORMAL", "TANGENT", "TEXCOORD_0")}, rows))
        if "targets" in prim:
            prim["targets"] = [_carried(w, src, t, rows, minmax=True) for t in prim["targets"]]
    itype = np.uint16 if nv < 65535 else np.uint32
    prim["attributes"] = attrs
    prim["indices"] = w.add_accessor(tri.reshape(-1).astype(itype), "SCALAR", target=34963)
    prim.pop("mode", None)


def _number_accessors(doc: dict[str, Any], w: _BinWriter, refs: list[_PrimRef],
                      first_view: int, first_acc: int, carried: bool) -> None:
    """Give the new accessors their views, replace the dicts in the primitives by indices and
    append both tables to ``doc``."""
    for k, acc in enumerate(w.accessors):
        acc["bufferView"] = first_view + k
    acc_index = {id(a): first_acc + i for i, a in enumerate(w.accessors)}
    for mi, pi, _ in refs:
        prim = doc["meshes"][mi]["primitives"][pi]
        prim["attributes"] = {k: acc_index[id(a)] for k, a in prim["attributes"].items()}
        prim["indices"] = acc_index[id(prim["indices"])]
        if "targets" in prim and carried:
            prim["targets"] = [{k: acc_index[id(a)] if isinstance(a, dict) else a
                                for k, a in t.items()} for t in prim["targets"]]
    doc.setdefault("accessors", []).extend(w.accessors)
    doc.setdefault("bufferViews", []).extend(w.views)


def _serialise(path: Path, doc: dict[str, Any], w: _BinWriter, *, binary: bool) -> None:
    """Write ``doc`` with its buffer: a GLB's binary chunk, or a base64 data URI."""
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
        fh.write(struct.pack("<III", GLB_MAGIC, 2, total))
        fh.write(struct.pack("<II", len(text), CHUNK_JSON))
        fh.write(text)
        fh.write(struct.pack("<II", size, CHUNK_BIN))
        w.write_to(fh)


def _write_gltf(path: Path, mesh: Mesh, *, binary: bool) -> None:
    parts = mesh.parts or ((mesh.n_vertices, mesh.n_triangles),)
    w = _BinWriter()
    doc, first_view, first_acc, refs, src = _start_document(mesh, w, len(parts))
    v0 = t0 = first_row = 0
    for (nv, nt), (mi, pi, n_orig) in zip(parts, refs, strict=True):
        tri = mesh.triangles[t0:t0 + nt]
        _fill_primitive(w, mesh, doc["meshes"][mi]["primitives"][pi], src,
                        slice(v0, v0 + nv), tri - v0 if v0 else tri, first_row)
        v0, t0, first_row = v0 + nv, t0 + nt, first_row + n_orig
    _number_accessors(doc, w, refs, first_view, first_acc, src is not None)
    _serialise(path, doc, w, binary=binary)


def write_gltf(path: Path, mesh: Mesh) -> None:
    """A ``.gltf`` with its buffer embedded as base64."""
    _write_gltf(path, mesh, binary=False)


def write_glb(path: Path, mesh: Mesh) -> None:
    """A binary ``.glb``."""
    _write_gltf(path, mesh, binary=True)
