"""OBJ: a parser of our own (a vertex is one distinct ``v/vt/vn`` triple, numbered in order
of first use) and a plain writer."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from nmbake.errors import InputError
from nmbake.mesh import Mesh, fan_triangulate, make_mesh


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


def read_obj(p: Path) -> Mesh:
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


def write_obj(path: Path, mesh: Mesh) -> None:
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
