"""The OBJ reader: parts, materials, smoothing groups, number parsing, hostile and broken files."""

from __future__ import annotations

import os
import struct
from pathlib import Path

import numpy as np
import pytest
from conftest import run_nmbake

from nmbake.errors import InputError
from nmbake.io.meshes import read_mesh, write_mesh
from nmbake.mesh import Mesh, split_parts

QUAD = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nvn 0 0 1\n"


def write(tmp_path: Path, name: str, text: str | bytes) -> Path:
    p = tmp_path / name
    if isinstance(text, bytes):
        p.write_bytes(text)
    else:
        p.write_text(text)
    return p


def corners(mesh: Mesh) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
    """Per-triangle corner positions, uvs and normals: what the file says, free of numbering."""
    t = mesh.triangles
    return (mesh.positions[t], None if mesh.uvs is None else mesh.uvs[t], mesh.normals[t])


# --------------------------------------------------------------------------------------------
# parts and materials

PARTS_OBJ = """\
mtllib m.mtl
v 0 0 0
v 1 0 0
v 1 1 0
v 0 1 0
v 2 0 0
v 2 1 0
vt 0 0
vt 1 0
vt 1 1
vt 0 1
vn 0 0 1
o crate
usemtl red
f 1/1/1 2/2/1 3/3/1 4/4/1
usemtl blue
f 2/1/1 5/2/1 6/3/1
f 2/1/1 6/3/1 3/4/1
o barrel
g lid
usemtl red
f 1/1/1 2/2/1 3/3/1
o crate
usemtl red
f 1/1/1 3/3/1 4/4/1
"""

MTL = """\
# two materials and one without a colour
newmtl red
Kd 1.0 0.0 0.0
d 0.5
newmtl blue
Kd 0 0 1
Tr 0.25
newmtl plain
Ns 10
"""


def test_parts_follow_o_g_and_usemtl(tmp_path: Path) -> None:
    write(tmp_path, "m.mtl", MTL)
    mesh = read_mesh(write(tmp_path, "scene.obj", PARTS_OBJ))
    # (crate, red) recurs at the end: joined to its first run, file order kept inside
    assert mesh.part_names == ("crate", "crate", "lid")
    assert mesh.part_materials == ("red", "blue", "red")
    assert [nt for _, nt in mesh.parts] == [3, 2, 1]
    assert dict(mesh.material_colors) == {"red": (1.0, 0.0, 0.0, 0.5),
                                          "blue": (0.0, 0.0, 1.0, 0.75)}
    v0 = 0
    t0 = 0
    for nv, nt in mesh.parts:  # each part's triangles use only its own vertex rows
        tri = mesh.triangles[t0:t0 + nt]
        assert tri.min() >= v0 and tri.max() < v0 + nv
        assert len(np.unique(tri)) == nv  # and every row it has
        v0 += nv
        t0 += nt
    assert (v0, t0) == (mesh.n_vertices, mesh.n_triangles)
    crate = split_parts(mesh)[0]
    p = crate.positions[crate.triangles]
    np.testing.assert_array_equal(p[:, 0], [[0, 0, 0]] * 3)  # the quad's fan, then the last face
    np.testing.assert_array_equal(p[:, 2], [[1, 1, 0], [0, 1, 0], [0, 1, 0]])


def test_one_part_keeps_the_file_numbering(tmp_path: Path) -> None:
    text = QUAD + "f 1/1/1 2/2/1 3/3/1 4/4/1\nf 3/3/1 4/4/1 1/1/1\n"
    mesh = read_mesh(write(tmp_path, "quad.obj", text))
    assert mesh.parts == () and mesh.part_names == ("quad",) and mesh.part_materials == ()
    # one vertex per distinct v/vt/vn, numbered in order of first use; fans (0, i, i+1)
    assert mesh.triangles.tolist() == [[0, 1, 2], [0, 2, 3], [2, 3, 0]]


def test_missing_mtl_keeps_material_names(tmp_path: Path) -> None:
    mesh = read_mesh(write(tmp_path, "scene.obj", PARTS_OBJ))  # m.mtl absent
    assert mesh.part_materials == ("red", "blue", "red") and mesh.material_colors == ()


def test_several_libraries_and_a_dangling_link(tmp_path: Path) -> None:
    write(tmp_path, "a.mtl", "newmtl red\nKd 0.5 0 0\n")
    write(tmp_path, "b.mtl", "newmtl red\nKd 0 1 0\nnewmtl blue\nKd 0 0 1\n")
    (tmp_path / "gone.mtl").symlink_to(tmp_path / "nowhere.mtl")
    text = PARTS_OBJ.replace("mtllib m.mtl", "mtllib gone.mtl a.mtl b.mtl")
    mesh = read_mesh(write(tmp_path, "scene.obj", text))
    # the first library that defines a material gives its colour
    assert dict(mesh.material_colors) == {"red": (0.5, 0.0, 0.0, 1.0),
                                          "blue": (0.0, 0.0, 1.0, 1.0)}


def test_parts_survive_writing_obj(tmp_path: Path) -> None:
    write(tmp_path, "m.mtl", MTL)
    mesh = read_mesh(write(tmp_path, "scene.obj", PARTS_OBJ))
    out = tmp_path / "again.obj"
    write_mesh(out, mesh)
    back = read_mesh(out)
    assert back.part_names == mesh.part_names and back.part_materials == mesh.part_materials
    assert back.parts == mesh.parts
    for a, b in zip(corners(back), corners(mesh), strict=True):
        np.testing.assert_allclose(a, b, atol=1e-7)


@pytest.mark.parametrize("ref", ["/etc/hostname", "../m.mtl", "sub/../../m.mtl",
                                 "C:\\materials\\m.mtl", "link.mtl", "folder.mtl", "fifo.mtl",
                                 "loop.mtl"])
def test_hostile_mtllib_is_refused(tmp_path: Path, ref: str) -> None:
    (tmp_path / "m.mtl").write_text(MTL)
    inner = tmp_path / "asset"
    inner.mkdir()
    (inner / "link.mtl").symlink_to(tmp_path / "m.mtl")
    (inner / "folder.mtl").mkdir()
    os.mkfifo(inner / "fifo.mtl")  # reading it would block: refused from its type alone
    (inner / "loop.mtl").symlink_to(inner / "loop.mtl")
    src = write(inner, "a.obj", f"mtllib {ref}\n" + QUAD + "usemtl red\nf 1 2 3\n")
    with pytest.raises(InputError, match="mtllib") as err:
        read_mesh(src)
    assert str(src) in str(err.value) and "\n" not in str(err.value)


def test_mtllib_paths_follow_the_gltf_rules(tmp_path: Path) -> None:
    # one rule for files an asset names: where the path resolves, not how it is spelt
    (tmp_path / "sub").mkdir()
    write(tmp_path / "sub", "s.mtl", "newmtl red\nKd 0.5 0 0\n")
    for ref in ("sub/s.mtl", "sub\\s.mtl", "sub/../sub/s.mtl"):
        src = write(tmp_path, "a.obj", f"mtllib {ref}\n" + QUAD + "usemtl red\nf 1 2 3\n")
        assert read_mesh(src).material_colors == (("red", (0.5, 0.0, 0.0, 1.0)),), ref


def test_a_huge_material_library_is_refused_unread(tmp_path: Path) -> None:
    big = tmp_path / "big.mtl"
    with open(big, "wb") as fh:
        fh.truncate((64 << 20) + 1)  # sparse: nothing is written, and nothing may be read
    src = write(tmp_path, "a.obj", "mtllib big.mtl\n" + QUAD + "usemtl red\nf 1 2 3\n")
    with pytest.raises(InputError, match="mtllib names .*big.mtl, which is 67108865 bytes"):
        read_mesh(src)


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no FIFOs on this system")
def test_a_fifo_swapped_in_after_the_check_does_not_block(tmp_path: Path) -> None:
    from nmbake.io.local_files import read_local

    os.mkfifo(tmp_path / "m.mtl")  # no writer: a blocking open would wait for ever
    with pytest.raises(InputError, match="not a regular file"):
        read_local(tmp_path / "m.mtl", "a.obj: line 1: mtllib")


# --------------------------------------------------------------------------------------------
# smoothing groups (the file has no normals)

CUBE_V = "".join(f"v {x} {y} {z}\n" for x in (0, 1) for y in (0, 1) for z in (0, 1))
CUBE_F = ["1 2 4 3", "5 7 8 6", "1 5 6 2", "3 4 8 7", "1 3 7 5", "2 6 8 4"]


def face_normals(mesh: Mesh) -> np.ndarray:
    p = mesh.positions[mesh.triangles]
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def test_s_off_gives_face_normals(tmp_path: Path) -> None:
    text = CUBE_V + "s off\n" + "".join(f"f {f}\n" for f in CUBE_F)
    mesh = read_mesh(write(tmp_path, "cube.obj", text))
    assert mesh.normals_generated and mesh.n_vertices == 24
    fn = face_normals(mesh)
    for k in range(3):
        np.testing.assert_allclose(mesh.normals[mesh.triangles[:, k]], fn, atol=1e-6)
    assert np.allclose(np.abs(fn).max(axis=1), 1)  # axis-aligned: the cube's faces


def test_smooth_cube_shares_normals(tmp_path: Path) -> None:
    text = CUBE_V + "s 1\n" + "".join(f"f {f}\n" for f in CUBE_F)
    mesh = read_mesh(write(tmp_path, "cube.obj", text))
    assert mesh.n_vertices == 8
    centred = mesh.positions - 0.5
    np.testing.assert_allclose(mesh.normals, centred / np.linalg.norm(centred, axis=1,
                                                                      keepdims=True), atol=1e-6)


def test_groups_meet_without_sharing_normals(tmp_path: Path) -> None:
    # two unit squares folded at 90 degrees along the edge x = 1: v2 and v3 are shared
    fold = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 1 0 -1\nv 1 1 -1\n"
    apart = read_mesh(write(tmp_path, "apart.obj", fold + "s 1\nf 1 2 3 4\ns 2\nf 2 5 6 3\n"))
    assert apart.n_vertices == 8  # the edge's two positions split, one vertex per group
    fn = face_normals(apart)
    for k in range(3):
        np.testing.assert_allclose(apart.normals[apart.triangles[:, k]], fn, atol=1e-6)
    together = read_mesh(write(tmp_path, "same.obj", fold + "s 3\nf 1 2 3 4\ns 3\nf 2 5 6 3\n"))
    assert together.n_vertices == 6
    edge = np.flatnonzero(together.positions[:, 0] == 1)
    edge = edge[together.positions[edge, 2] == 0]
    np.testing.assert_allclose(together.normals[edge], [[np.sqrt(0.5), 0, np.sqrt(0.5)]] * 2,
                               atol=1e-6)


def test_given_normals_win_over_smoothing_groups(tmp_path: Path) -> None:
    text = QUAD + "s off\nf 1/1/1 2/2/1 3/3/1 4/4/1\n"
    mesh = read_mesh(write(tmp_path, "q.obj", text.replace("vn 0 0 1", "vn 0 0.6 0.8")))
    assert not mesh.normals_generated
    np.testing.assert_allclose(mesh.normals, [[0, 0.6, 0.8]] * 4, atol=1e-7)


# --------------------------------------------------------------------------------------------
# syntax: indices, polygons, line endings


def test_negative_indices_quads_and_ngons(tmp_path: Path) -> None:
    hexagon = "".join(f"v {np.cos(a):.6f} {np.sin(a):.6f} 0\n"
                      for a in np.linspace(0, 2 * np.pi, 7)[:-1])
    plain = read_mesh(write(tmp_path, "p.obj", hexagon + "f 1 2 3 4 5 6\n"))
    neg = read_mesh(write(tmp_path, "n.obj", hexagon + "f -6 -5 -4 -3 -2 -1\n"))
    assert plain.triangles.tolist() == [[0, 1, 2], [0, 2, 3], [0, 3, 4], [0, 4, 5]]
    np.testing.assert_array_equal(neg.positions[neg.triangles], plain.positions[plain.triangles])
    # negative indices count back from what is read so far, not from the end of the file
    late = read_mesh(write(tmp_path, "l.obj", hexagon + "f -6 -5 -4\nv 9 9 9\nf -1 -2 -3\n"))
    assert late.positions[late.triangles[1, 0]].tolist() == [9, 9, 9]


@pytest.mark.parametrize("style", ["crlf", "cr", "tabs", "indent", "comments", "no_eol"])
def test_line_styles_read_the_same(tmp_path: Path, style: str) -> None:
    text = QUAD + "f 1/1/1 2/2/1 3/3/1 4/4/1\nf 1/1/1 3/3/1 4/4/1\n"
    plain = read_mesh(write(tmp_path, "plain.obj", text))
    odd = {"crlf": text.replace("\n", "\r\n"), "cr": text.replace("\n", "\r"),
           "tabs": text.replace(" ", "\t"), "indent": text.replace("\n", "\n  \t "),
           "comments": "# head\n\n" + text.replace("\n", "  # note\n#\n"),
           "no_eol": text.rstrip("\n")}[style]
    mesh = read_mesh(write(tmp_path, "odd.obj", odd.encode()))
    for a, b in zip(corners(mesh), corners(plain), strict=True):
        np.testing.assert_array_equal(a, b)


def test_forms_of_corner(tmp_path: Path) -> None:
    v = "v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nvn 0 0 1\n"
    uv = read_mesh(write(tmp_path, "uv.obj", v + "f 1/1 2/2 3/3\n"))
    vn = read_mesh(write(tmp_path, "vn.obj", v + "f 1//1 2//1 3//1\n"))
    assert uv.uvs is not None and uv.normals_generated
    assert vn.uvs is None and not vn.normals_generated
    np.testing.assert_array_equal(uv.uvs[uv.triangles[0]], [[0, 0], [1, 0], [0, 1]])


def test_extra_values_are_ignored_and_a_missing_v_is_zero(tmp_path: Path) -> None:
    # vertex colours after x y z, a w after u v, a vt with u alone, statements nmbake skips
    text = ("v 0 0 0 1 0 0\nv 1 0 0 0 1 0\nv 0 1 0 0 0 1\nvt 0.25\nvt 1 0 0.5\nvt 0 1 0\n"
            "vp 0.5 0.5\ncstype bezier\nl 1 2\nf 1/1 2/2 3/3\n")
    mesh = read_mesh(write(tmp_path, "x.obj", text))
    np.testing.assert_array_equal(mesh.positions, [[0, 0, 0], [1, 0, 0], [0, 1, 0]])
    np.testing.assert_array_equal(mesh.uvs, [[0.25, 0], [1, 0], [0, 1]])


# --------------------------------------------------------------------------------------------
# floats: the float32 of Python's float()


def float_tokens(rng: np.random.Generator) -> list[str]:
    x = rng.standard_normal(3000) * 10.0 ** rng.integers(-8, 9, 3000)
    toks = []
    for fmt in ("%.6f", "%.9g", "%.17g", "%.18e", "%e", "%.3E", "%.25f", "%g"):
        toks += [fmt % v for v in x[:600]]
    toks += [repr(float(v)) for v in x]
    # halfway between two float32 values (ties to even), and a hair either side
    f32 = rng.standard_normal(600).astype(np.float32)
    mid = (f32.astype(np.float64) + np.nextafter(f32, np.float32(np.inf)).astype(np.float64)) / 2
    toks += [repr(float(m)) for m in mid]
    toks += ["%.20g" % (m * (1 + s * 2.0**-50)) for m in mid for s in (-1, 1)]
    toks += ["0", "-0", "+1", "-.5", "5.", "0.0000000000000000000000123", "1e-40", "3.4e38",
             "12345678901234567890123", "1E5", "1e+05", "-2.5e-3", "007.5", "1.5e-320"]
    return toks


def test_floats_match_python(tmp_path: Path) -> None:
    toks = float_tokens(np.random.default_rng(7))
    toks += ["0"] * (-len(toks) % 3)
    rows = [toks[i:i + 3] for i in range(0, len(toks), 3)]
    n = len(rows)
    text = "".join(f"v {a} {b} {c}\n" for a, b, c in rows)
    text += "".join(f"vt {a} {b}\nvn {a} {b} {c}\n" for a, b, c in rows)
    text += "".join(f"f {i}/{i}/{i} {i + 1}/{i + 1}/{i + 1} {i + 2}/{i + 2}/{i + 2}\n"
                    for i in range(1, n, 3) if i + 2 <= n)
    mesh = read_mesh(write(tmp_path, "floats.obj", text))
    used = n - n % 3
    want = np.array([[float(t) for t in r] for r in rows[:used]]).astype(np.float32)
    assert mesh.n_vertices == used  # vertex i is row i (first use order)
    np.testing.assert_array_equal(mesh.positions.view(np.uint32), want.view(np.uint32))
    np.testing.assert_array_equal(mesh.uvs.view(np.uint32), want[:, :2].view(np.uint32))


# --------------------------------------------------------------------------------------------
# bad input: one InputError line, with the line number


@pytest.mark.parametrize(("text", "expect"), [
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 4\n", "line 4:.*vertex 4, which does not exist"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nf 1/1 2/2 3/1\n", "line 5:.*texture coordinate 2"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nvn 0 0 1\nf 1//1 2//1 3//3\n", "line 5:.*normal 3"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 -4\n", "line 4:.*does not exist"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 0\n", "line 4:.*index 0"),
    ("v 0 0 0\nv 1 0 0\nf 1 2\n", "line 3: a face needs at least 3 corners"),
    ("v 0 0 0\nv 1 zero 0\nv 0 1 0\nf 1 2 3\n", "line 2: vertex value 'zero' is not a number"),
    ("v 0 0 0\nv 1 0\n", "line 2: a vertex has 2 values, needs 3"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1/ 2/ 3/\n", "line 4: bad face corner '1/'"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 \\\n 3\n", "line 4:.*continuation"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\ns maybe\nf 1 2 3\n", "line 4: bad smoothing group"),
    ("v 0 0 0\n\x00\x01\x02\xff\nf 1 1 1\n", "line 2: cannot read the OBJ file"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nf 1/1 2/1 3\n", "line 5:.*have no texture"),
    ("v 1e39 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", "line 1:.*does not fit in float32"),
])
def test_bad_files_name_the_line(tmp_path: Path, text: str, expect: str) -> None:
    src = write(tmp_path, "bad.obj", text.encode("latin-1"))
    with pytest.raises(InputError, match=expect) as err:
        read_mesh(src)
    assert str(err.value).startswith(str(src)) and "\n" not in str(err.value)


def test_a_position_with_many_uvs_reads_the_same_by_either_welder(tmp_path: Path) -> None:
    # a fan of 200 triangles whose centre has a uv per triangle: the per-position list gives
    # way to the hash table, with the same numbering
    k = 200
    ring = "".join(f"v {np.cos(a):.6f} {np.sin(a):.6f} 0\n"
                   for a in np.linspace(0, 2 * np.pi, k + 1)[:-1])
    uvs = "".join(f"vt {i / k:.6f} 0\n" for i in range(k)) + "vt 0.5 1\n"
    faces = "".join(f"f {k + 1}/{i + 1} {i + 1}/{k + 1} {(i + 1) % k + 1}/{k + 1}\n"
                    for i in range(k))
    mesh = read_mesh(write(tmp_path, "fan.obj", ring + "v 0 0 0\n" + uvs + faces))
    assert mesh.n_vertices == k + k  # the centre k times (one per uv), the ring once each
    assert mesh.triangles[:3].tolist() == [[0, 1, 2], [3, 2, 4], [5, 4, 6]]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_both_welders_number_random_corners_alike(seed: int) -> None:
    """_obj_weld's two look-ups (per-position lists, hash table) give the same vertices,
    triangles and part counts on random polygons with uvs, normals, smoothing groups (flat
    ones too) and parts that share positions: the table is the fallback for any file."""
    from nmbake import _obj_weld as W

    rng = np.random.default_rng(seed)
    nf, npos = 600, 60
    fsize = rng.integers(3, 7, nf).astype(np.int64)
    # few uvs and normals per position, so that corners share vertices (-1: absent)
    corners = np.stack([rng.integers(0, npos, fsize.sum()), rng.integers(-1, 2, fsize.sum()),
                        rng.integers(-1, 1, fsize.sum())], axis=1).astype(np.int32)
    group = rng.choice(np.array([-1, 0, 1], np.int32), nf, p=[0.1, 0.45, 0.45])
    # part 1 takes faces 0-199 and 400-599, part 0 the rest: (first face, count, part), by part
    segments = np.array([(200, 200, 0), (0, 200, 1), (400, 200, 1)], dtype=np.int64)
    ntri = int(fsize.sum()) - 2 * nf
    lists = W.weld(corners, fsize, segments, group, ntri, 2, npos, 0)
    table = W.weld(corners, fsize, segments, group, ntri, 2, npos, 1 << 10)
    assert 0 < lists[3] == table[3] < len(corners) * 3 // 4  # corners shared; lists held
    n = lists[3]
    for a, b in zip(lists[:3], table[:3], strict=True):
        np.testing.assert_array_equal(a[:n], b[:n])
    np.testing.assert_array_equal(lists[4], table[4])
    np.testing.assert_array_equal(lists[5], table[5])
    assert lists[5].sum(axis=0).tolist() == [n, ntri]


# --------------------------------------------------------------------------------------------
# fuzz: never anything but InputError (or a mesh)

VALID = ("mtllib m.mtl\no thing\nusemtl red\n" + QUAD + "s 1\nf 1/1/1 2/2/1 3/3/1 4/4/1\n"
         "g top\nf -4/-4/-1 -3/-3/-1 -2/-2/-1\n")


def fuzz_cases() -> list[bytes]:
    rng = np.random.default_rng(13)
    data = VALID.encode()
    cases = [rng.integers(0, 256, int(n), dtype=np.uint8).tobytes()
             for n in rng.integers(1, 400, 40)]
    cases += [data[:len(data) * k // 10] for k in range(10)]
    cases += [data[:60] + rng.integers(0, 256, 200, dtype=np.uint8).tobytes() for _ in range(20)]
    cases += [bytes(rng.choice(np.frombuffer(b"v f/0123456789 -.e\n#", np.uint8), 300))
              for _ in range(40)]
    return cases


def test_fuzz_raises_only_input_error(tmp_path: Path) -> None:
    src = tmp_path / "fuzz.obj"
    for case in fuzz_cases():
        src.write_bytes(case)
        try:
            read_mesh(src)
        except InputError as exc:
            assert "\n" not in str(exc) and str(src) in str(exc), (case, exc)


def test_cli_refuses_a_broken_obj_in_one_line(tmp_path: Path) -> None:
    src = write(tmp_path, "bad.obj", VALID.encode()[:150] + b"\x00" + struct.pack("<d", 1.5))
    out = tmp_path / "x.glb"
    r = run_nmbake("tangents", src, "-o", out)
    assert r.returncode == 3, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "bad.obj" in lines[0], r.stderr
    assert "Traceback" not in r.stderr + r.stdout
    assert not out.exists() and not list(tmp_path.glob(".x.*"))
