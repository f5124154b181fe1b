"""PLY: binary tables read as numpy views, other layouts through trimesh's reader; writing
through trimesh."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from nmbake.errors import InputError
from nmbake.mesh import Mesh, fan_triangulate, make_mesh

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


def read_ply(p: Path) -> Mesh:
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


def write_ply(path: Path, mesh: Mesh) -> None:
    """Positions, normals and uvs as a binary PLY (through trimesh)."""
    import trimesh

    tm = trimesh.Trimesh(mesh.positions, mesh.triangles, vertex_normals=mesh.normals,
                         process=False)
    if mesh.uvs is not None:
        tm.visual = trimesh.visual.TextureVisuals(uv=mesh.uvs)
    path.write_bytes(tm.export(file_type="ply", include_attributes=True))
