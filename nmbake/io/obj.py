"""OBJ: a compiled byte parser of our own and a plain writer.

Reading (the loops are in :mod:`nmbake._obj_kernels` and :mod:`nmbake._obj_weld`):

- ``v``, ``vt``, ``vn`` and ``f`` with corners ``v``, ``v/vt``, ``v//vn`` or ``v/vt/vn``,
  1-based or negative (counted back from the elements read so far). Polygons are fanned by
  :func:`nmbake.mesh.fan_triangulate`'s rule. ``l``/``p`` and other statements are skipped;
  a ``\\`` line continuation is refused.
- Parts: a part is the faces with one (name, material); the name is the current ``g`` name,
  else the ``o`` name (a new ``o`` clears the group), else the file's stem, and the material
  the current ``usemtl``. A part that recurs later in the file is joined to its first run
  (face order kept). Each part has its own vertices: one per distinct ``v/vt/vn`` triple of
  the part, in order of first use.
- ``mtllib``: each ``.mtl`` beside the OBJ gives ``Kd`` (and ``d``, else ``1 - Tr``, as alpha)
  of the materials the parts use. A path that leaves the OBJ's folder (absolute, ``..``, a
  link out) or names something other than a regular file is refused before it is read, by
  the rules glTF's files follow (:mod:`nmbake.io.local_files`); a missing ``.mtl`` leaves
  the materials without colour.
- ``s`` (only where the file has no normals; given normals are kept as they are): corners in
  different smoothing groups do not share a vertex, so their smooth normals stay apart;
  ``s off``/``s 0`` faces get their own vertices, so their normals are the face's. Faces
  before the first ``s`` line form one group of their own; a file without ``s`` is smooth.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from nmbake.errors import InputError
from nmbake.io.local_files import local_file, read_local
from nmbake.mesh import Mesh, make_mesh

_MTL_MAX_BYTES = 64 << 20  # a material library is text of a few kB; refuse absurd ones
_WHAT = ("vertex", "texture coordinate", "normal")


def read_obj(p: Path) -> Mesh:
    """The mesh of the OBJ file ``p`` (see the module docstring); InputError for a bad file."""
    from nmbake import _obj_kernels as K
    from nmbake import _obj_weld as W

    name = str(p)
    data = p.read_bytes()
    nbytes = len(data)
    pos, tex, nrm, fsize, corners, events, smooth, info = _parse(data, name)
    nf = len(fsize)
    if nf == 0:
        what = "only points or lines" if info[K.NLP] else "no faces"
        raise InputError(f"{name}: the mesh has {what}; nmbake needs polygons, "
                         "export the surface")
    has_uv, has_n = _attributes(data, name, fsize, corners)
    segments, names, mats, mtls = _segments(data, events, nf, p.stem)
    del data  # the file's bytes are not needed from here on (a third of the peak memory)
    colors = _colors(p, mtls, [m for m in mats if m is not None])
    group = _groups(smooth, nf) if not has_n and len(smooth) else np.zeros(0, np.int32)
    ntri = int(fsize.sum()) - 2 * nf
    tv, tt, tn, nvert, tri, counts = W.weld(corners, fsize, segments, group, ntri, len(names),
                                            len(pos), 0)
    if nvert < 0:  # a position with very many uvs/normals: the hash table bounds the work
        size = 1 << (2 * max(16, len(pos), len(tex), len(nrm)) - 1).bit_length()
        tv, tt, tn, nvert, tri, counts = W.weld(corners, fsize, segments, group, ntri,
                                                len(names), len(pos), size)
    del corners, fsize
    positions = pos[tv[:nvert]]
    normals = nrm[tn[:nvert]] if has_n else None
    uvs = tex[tt[:nvert]] if has_uv else None
    del pos, nrm, tex, tv, tt, tn
    return make_mesh(
        positions, tri, name=name, normals=normals, uvs=uvs, copy=False,  # fresh arrays
        parts=() if len(names) == 1 else tuple((int(a), int(b)) for a, b in counts),
        part_names=tuple(names),
        part_materials=tuple(mats) if any(m is not None for m in mats) else (),
        material_colors=colors, read_bytes=nbytes)


def _parse(data: bytes, name: str) -> tuple[Any, ...]:
    """The file's records: positions, uvs, normals (float32), face sizes and corners (v, vt,
    vn; 0-based, -1 where absent), o/g/usemtl/mtllib events, s events and the counts."""
    from nmbake import _obj_kernels as K

    b = np.frombuffer(data, dtype=np.uint8)
    info, pos, tex, nrm, fsize, corners, events, smooth, slow = K.parse(b, K.POW10)
    if info[K.ERR]:
        raise InputError(_message(name, data, info[K.ERR:K.INFO]))
    _python_floats(data, name, slow, (pos, tex, nrm))
    for col, count in enumerate((len(pos), len(tex), len(nrm))):
        if len(corners) and corners[:, col].max() >= count:  # 1-based past the end
            first = int(np.argmax(corners[:, col] >= count))
            face = int(np.searchsorted(np.cumsum(fsize), first, side="right"))
            raise InputError(f"{name}: line {K.face_line(b, face)}: a face corner refers to "
                             f"{_WHAT[col]} {int(corners[first, col]) + 1}, which does not "
                             f"exist (there are {count}); the file is corrupt or truncated, "
                             "re-export it")
    return pos, tex, nrm, fsize, corners, events, smooth, info


def _python_floats(data: bytes, name: str, slow: npt.NDArray[np.int64],
                   out: tuple[npt.NDArray[np.float32], ...]) -> None:
    """Tokens the compiled parser left to Python's float() (nan, inf, values near a float32
    rounding midpoint or outside float32's normal range)."""
    for kind, flat, s, e, line in slow.tolist():
        tok = data[s:e].decode("ascii", errors="replace")
        try:
            val = float(tok)
        except ValueError:
            raise InputError(f"{name}: line {line}: {_WHAT[kind]} value {tok!r} is not a "
                             "number; fix the file") from None
        with np.errstate(over="ignore"):
            v32 = np.float32(val)
        if np.isinf(v32) and np.isfinite(val):
            raise InputError(f"{name}: line {line}: {_WHAT[kind]} value {tok} does not fit in "
                             "float32; rescale the mesh")
        out[kind].reshape(-1)[flat] = v32


def _message(name: str, data: bytes, err: npt.NDArray[np.int64]) -> str:
    """One line for a parser error (code, line, token start, token end, extra)."""
    from nmbake import _obj_kernels as K

    code, line, s, e, extra = (int(x) for x in err)
    tok = data[s:min(e, s + 40)].decode("utf-8", errors="replace").strip()
    at = f"{name}: line {line}:"
    if code == K.E_STATEMENT:
        return (f"{at} cannot read the OBJ file: {tok!r} is not an OBJ statement; the file is "
                "corrupt or not an OBJ, re-export it")
    if code == K.E_CONTINUATION:
        return (f"{at} the line ends in a backslash (a line continuation), which nmbake does not "
                "read; join the lines or re-export the file")
    if code == K.E_NUMBER:
        return f"{at} {_WHAT[extra]} value {tok!r} is not a number; fix the file"
    if code == K.E_FEW_VALUES:
        need = (3, 1, 3)[extra // 16]
        return (f"{at} a {_WHAT[extra // 16]} has {extra % 16} values, needs {need}; fix the "
                "file (is it truncated?)")
    if code == K.E_FEW_CORNERS:
        return f"{at} a face needs at least 3 corners, this one has {extra}; fix the file"
    if code == K.E_CORNER:
        return (f"{at} bad face corner {tok!r} (corners are v, v/vt, v//vn or v/vt/vn); "
                "fix the file")
    if code == K.E_ZERO:
        return f"{at} face corner {tok!r} uses index 0 (OBJ counts from 1); fix the file"
    if code == K.E_RANGE:
        return (f"{at} face corner {tok!r} refers to a {_WHAT[extra]} that does not exist; "
                "the file is corrupt or truncated, re-export it")
    if code == K.E_SMOOTH:
        return f"{at} bad smoothing group {tok!r} (s takes a number or off); fix the file"
    return f"{at} cannot read the OBJ file (parser state {code}); re-export it"


def _attributes(data: bytes, name: str, fsize: npt.NDArray[np.int64],
                corners: npt.NDArray[np.int32]) -> tuple[bool, bool]:
    """Whether the corners have uvs and normals: all or none of them, else an error naming
    the first face that differs."""
    from nmbake import _obj_kernels as K

    out = []
    for col, what, fix in ((1, "texture coordinate", "give every face UVs, or none and run "
                            "`nmbake unwrap`"), (2, "normal", "give every face normals, or none")):
        has = corners[:, col] >= 0
        n_has = int(np.count_nonzero(has))
        if 0 < n_has < len(has):
            odd = int(np.argmax(has != has[0]))
            face = int(np.searchsorted(np.cumsum(fsize), odd, side="right"))
            line = K.face_line(np.frombuffer(data, np.uint8), face)
            raise InputError(f"{name}: line {line}: {len(has) - n_has} of {len(has)} face "
                             f"corners have no {what}; {fix}")
        out.append(n_has > 0)
    return out[0], out[1]


def _segments(data: bytes, events: npt.NDArray[np.int64], nf: int, stem: str
              ) -> tuple[npt.NDArray[np.int64], list[str], list[str | None],
                         list[tuple[str, int]]]:
    """Runs of faces with one (name, material) as (first face, count, part) rows, grouped by
    part in order of first appearance; the parts' names and materials; the mtllib
    references with their line numbers."""
    from nmbake import _obj_kernels as K

    obj = grp = mat = None
    keys: dict[tuple[str, str | None], int] = {}
    runs: list[tuple[int, int, int]] = []
    mtls: list[tuple[str, int]] = []
    start = 0
    for kind, s, e, at, line in [*events.tolist(), (-1, 0, 0, nf, 0)]:
        if at > start:
            key = (grp or obj or stem, mat)
            runs.append((keys.setdefault(key, len(keys)), start, at - start))
            start = at
        text = data[s:e].decode("utf-8", errors="replace").strip()
        if kind == K.L_O:
            obj, grp = text or None, None
        elif kind == K.L_G:
            grp = text or None
        elif kind == K.L_USEMTL:
            mat = text or None
        elif kind == K.L_MTLLIB and text:
            mtls.append((text, line))
    runs.sort()  # by part, then file order
    segments = np.array([(s, n, k) for k, s, n in runs], dtype=np.int64).reshape(-1, 3)
    return segments, [k[0] for k in keys], [k[1] for k in keys], mtls


def _groups(smooth: npt.NDArray[np.int64], nf: int) -> npt.NDArray[np.int32]:
    """Each face's smoothing group as :func:`~nmbake._obj_kernels.weld` takes it: -1 flat
    (``s 0``/``s off``), else a number per group, the faces before the first ``s`` line
    forming a group of their own."""
    values = np.concatenate([[-1], smooth[:, 1]])  # -1: before the first s line
    _, dense = np.unique(values, return_inverse=True)
    dense = np.where(values == 0, -1, dense.reshape(-1)).astype(np.int32)
    bounds = np.concatenate([[0], smooth[:, 0], [nf]])
    return np.repeat(dense, np.diff(bounds))


def _mtl_path(obj: Path, ref: str, line: int) -> Path | None:
    """The material library ``ref`` of ``obj`` (checked by
    :func:`nmbake.io.local_files.local_file`); None when it does not exist (a link to
    nothing too)."""
    target = local_file(obj, ref, _mtl_at(obj, line), path=ref.replace("\\", "/"),
                        owner="OBJ")
    return target if target.exists() else None


def _mtl_at(obj: Path, line: int) -> str:
    return f"{obj}: line {line}: mtllib"


def _colors(p: Path, mtls: list[tuple[str, int]], used: list[str]
            ) -> tuple[tuple[str, tuple[float, float, float, float]], ...]:
    """(name, rgba) of the used materials that a library gives a ``Kd``, in order of use."""
    paths = []
    for ref, line in mtls:  # every path is checked before any library is read
        words = [ref] if os.path.lexists(p.parent / ref) else ref.split()
        paths += [(_mtl_path(p, w, line), line) for w in words]
    table: dict[str, tuple[float, float, float, float]] = {}
    for path, line in paths:
        if path is None:
            continue
        try:
            text = read_local(path, _mtl_at(p, line), limit=_MTL_MAX_BYTES)
        except FileNotFoundError:  # gone since the check: as if it were missing
            continue
        for key, rgba in _read_mtl(path, text).items():
            table.setdefault(key, rgba)
    return tuple((m, table[m]) for m in dict.fromkeys(used) if m in table)


def _read_mtl(path: Path, text: bytes) -> dict[str, tuple[float, float, float, float]]:
    """``Kd`` and alpha (``d``, else ``1 - Tr``) of each material with a ``Kd``; colours are
    clamped to 0..1 (a base colour)."""
    out: dict[str, tuple[float, float, float, float]] = {}
    cur: str | None = None
    kd: dict[str, list[float]] = {}
    alpha: dict[str, float] = {}
    for lineno, raw in enumerate(text.decode("utf-8", "replace").splitlines(), 1):
        words = raw.split()
        if not words or words[0].startswith("#"):
            continue
        head, vals = words[0], [w for w in words[1:] if not w.startswith("-")]
        if head == "newmtl":
            cur = raw.strip()[6:].strip() or None
            continue
        if cur is None or head not in ("Kd", "d", "Tr") or vals[:1] in (["spectral"], ["xyz"]):
            continue
        try:
            nums = [float(v) for v in vals[:3 if head == "Kd" else 1]]
        except ValueError:
            raise InputError(f"{path}: line {lineno}: {head} needs numbers, got {raw.strip()!r};"
                             " fix the material library") from None
        if not nums or not np.isfinite(nums).all():
            raise InputError(f"{path}: line {lineno}: bad {head} value {raw.strip()!r}; "
                             "fix the material library")
        if head == "Kd":
            kd[cur] = (nums * 3)[:3] if len(nums) == 1 else (nums + nums[-1:] * 2)[:3]
        elif head == "d" or cur not in alpha:
            alpha[cur] = nums[0] if head == "d" else 1.0 - nums[0]
    for key, rgb in kd.items():
        r, g, b, a = (min(1.0, max(0.0, x)) for x in (*rgb, alpha.get(key, 1.0)))
        out[key] = (r, g, b, a)
    return out


def write_obj(path: Path, mesh: Mesh) -> None:
    """Positions, uvs and normals, and an ``o`` (and ``usemtl``) line before each part."""
    lines = ["# written by nmbake"]
    lines += [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in mesh.positions.tolist()]
    if mesh.uvs is not None:
        lines += [f"vt {u:.9g} {v:.9g}" for u, v in mesh.uvs.tolist()]
    if mesh.normals is not None:
        lines += [f"vn {x:.9g} {y:.9g} {z:.9g}" for x, y, z in mesh.normals.tolist()]
    t = (mesh.triangles + 1).tolist()
    if mesh.uvs is not None and mesh.normals is not None:
        faces = [f"f {a}/{a}/{a} {b}/{b}/{b} {c}/{c}/{c}" for a, b, c in t]
    elif mesh.uvs is not None:
        faces = [f"f {a}/{a} {b}/{b} {c}/{c}" for a, b, c in t]
    elif mesh.normals is not None:
        faces = [f"f {a}//{a} {b}//{b} {c}//{c}" for a, b, c in t]
    else:
        faces = [f"f {a} {b} {c}" for a, b, c in t]
    counts = [nt for _, nt in mesh.parts] or [mesh.n_triangles]
    t0 = 0
    for i, nt in enumerate(counts):
        # names on one line each (a glTF name may hold a line break)
        if i < len(mesh.part_names) and mesh.part_names[i].split():
            lines.append("o " + " ".join(mesh.part_names[i].split()))
        material = mesh.part_materials[i] if i < len(mesh.part_materials) else None
        if material and material.split():
            lines.append("usemtl " + " ".join(material.split()))
        lines += faces[t0:t0 + nt]
        t0 += nt
    path.write_text("\n".join(lines) + "\n")
