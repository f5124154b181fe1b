"""PLY: ASCII and binary of either byte order, any property order and list types, extra
properties and elements skipped, mixed polygons fanned; the writer read back exactly; a
header that disagrees with the data refused in one line."""

from __future__ import annotations

import os
import struct
import threading
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner

from nmbake.cli import cli
from nmbake.errors import InputError
from nmbake.io.meshes import read_mesh, write_mesh
from nmbake.mesh import fan_triangulate, make_mesh

_STRUCT = {"char": "b", "uchar": "B", "short": "h", "ushort": "H", "int": "i", "uint": "I",
           "float": "f", "double": "d", "int8": "b", "uint8": "B", "int32": "i",
           "uint32": "I", "float32": "f"}

# (name, type) for a scalar, (name, "list", count type, item type) for a list
Prop = tuple[str, ...]


def ply_bytes(fmt: str, elements: list[tuple[str, list[Prop], list[list[Any]]]],
              *, count: dict[str, int] | None = None) -> bytes:
    """A PLY file written independently of nmbake (struct, or text); ``count`` overrides the
    row counts the header declares."""
    head = [f"ply\nformat {fmt} 1.0\ncomment test\n"]
    body = b""
    order = "<" if fmt == "binary_little_endian" else ">"
    for name, props, rows in elements:
        head.append(f"element {name} {(count or {}).get(name, len(rows))}\n")
        head += [f"property {' '.join(p[1:])} {p[0]}\n" for p in props]
        for row in rows:
            words: list[str] = []
            for p, val in zip(props, row, strict=True):
                if p[1] == "list":
                    if fmt == "ascii":
                        words += [str(len(val))] + [str(v) for v in val]
                    else:
                        body += struct.pack(order + _STRUCT[p[2]], len(val))
                        body += struct.pack(order + _STRUCT[p[3]] * len(val), *val)
                elif fmt == "ascii":
                    words.append(repr(val))
                else:
                    body += struct.pack(order + _STRUCT[p[1]], val)
            if fmt == "ascii":
                body += (" ".join(words) + "\n").encode()
    return "".join(head).encode() + b"end_header\n" + body


# a unit square and a triangle beside it, written with shuffled and extra properties
POS = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0], [2.0, 0.5, 0.0]]
UV = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0], [0.5, 0.5]]
FACES = [[0, 1, 2, 3], [1, 4, 2]]


def square_elements(uv_names: tuple[str, str] = ("s", "t"), count: str = "uchar",
                    index: str = "int") -> list[tuple[str, list[Prop], list[list[Any]]]]:
    vprops: list[Prop] = [("red", "uchar"), ("z", "float"), (uv_names[1], "float"),
                          ("x", "double"), ("quality", "float"), ("y", "float"),
                          (uv_names[0], "float")]
    vrows = [[7, p[2], uv[1], p[0], 0.5, p[1], uv[0]] for p, uv in zip(POS, UV, strict=True)]
    fprops: list[Prop] = [("flags", "int"), ("vertex_indices", "list", count, index),
                          ("texcoord", "list", "uchar", "float")]
    frows = [[1, f, [0.25] * (2 * len(f))] for f in FACES]
    edges: list[Prop] = [("vertex1", "int"), ("vertex2", "int")]
    return [("vertex", vprops, vrows), ("edge", edges, [[0, 1]]), ("face", fprops, frows)]


FORMATS = ("ascii", "binary_little_endian", "binary_big_endian")


def write(tmp_path: Path, name: str, data: bytes) -> Path:
    p = tmp_path / name
    p.write_bytes(data)
    return p


def test_ascii_ply_reads(tmp_path: Path) -> None:
    # this used to crash with a traceback
    mesh = read_mesh(write(tmp_path, "a.ply", ply_bytes("ascii", square_elements())))
    np.testing.assert_array_equal(mesh.positions, POS)
    np.testing.assert_array_equal(mesh.uvs, UV)
    # the quad fans from its first corner, in file order; then the triangle
    assert mesh.triangles.tolist() == [[0, 1, 2], [0, 2, 3], [1, 4, 2]]
    assert mesh.normals_generated
    np.testing.assert_allclose(mesh.normals, np.tile([0, 0, 1], (5, 1)), atol=1e-6)


@pytest.mark.parametrize("fmt", FORMATS)
@pytest.mark.parametrize(("count", "index"), [("uchar", "int"), ("int", "uint"),
                                              ("ushort", "int32"), ("uint8", "uchar")])
def test_every_format_and_list_type_reads_the_same(tmp_path: Path, fmt: str, count: str,
                                                   index: str) -> None:
    mesh = read_mesh(write(tmp_path, "m.ply", ply_bytes(fmt, square_elements(count=count,
                                                                              index=index))))
    np.testing.assert_array_equal(mesh.positions, POS)
    np.testing.assert_array_equal(mesh.uvs, UV)
    np.testing.assert_array_equal(mesh.triangles, fan_triangulate([4, 3], sum(FACES, [])))


@pytest.mark.parametrize("names", [("s", "t"), ("u", "v"), ("texture_u", "texture_v")])
def test_uv_names(tmp_path: Path, names: tuple[str, str]) -> None:
    for fmt in ("ascii", "binary_little_endian"):
        mesh = read_mesh(write(tmp_path, "m.ply", ply_bytes(fmt, square_elements(names))))
        np.testing.assert_array_equal(mesh.uvs, UV)


def test_normals_are_kept(tmp_path: Path) -> None:
    n = np.array([[0, 0, 1], [0, 1, 0], [1, 0, 0]], dtype=np.float32)
    props: list[Prop] = [("nz", "float"), ("x", "float"), ("y", "float"), ("z", "float"),
                         ("nx", "float"), ("ny", "float")]
    rows = [[float(n[i, 2]), float(i == 1), float(i == 2), 0.0, float(n[i, 0]), float(n[i, 1])]
            for i in range(3)]
    for fmt in FORMATS:
        faces = [("face", [("vertex_indices", "list", "uchar", "int")], [[[0, 1, 2]]])]
        mesh = read_mesh(write(tmp_path, "n.ply", ply_bytes(fmt, [("vertex", props, rows),
                                                                 *faces])))
        np.testing.assert_array_equal(mesh.normals, n)
        assert not mesh.normals_generated and mesh.uvs is None


def random_polygons(rng: np.random.Generator, n_vert: int, n_poly: int, *,
                    sizes: tuple[int, ...]) -> tuple[np.ndarray, list[list[int]]]:
    pos = rng.normal(size=(n_vert, 3)).astype(np.float32)
    polys = [rng.choice(n_vert, size=int(rng.choice(sizes)), replace=False).tolist()
             for _ in range(n_poly)]
    return pos, polys


@pytest.mark.parametrize("sizes", [(3,), (4,), (3, 4, 5, 7)])
def test_binary_and_ascii_agree_on_random_polygons(tmp_path: Path, sizes: tuple[int, ...]
                                                   ) -> None:
    rng = np.random.default_rng(len(sizes))
    pos, polys = random_polygons(rng, 60, 80, sizes=sizes)
    vprops: list[Prop] = [("x", "float"), ("y", "float"), ("z", "float")]
    want = fan_triangulate([len(p) for p in polys], sum(polys, []))
    for fmt in FORMATS:
        els = [("vertex", vprops, pos.tolist()),
               ("face", [("vertex_indices", "list", "uchar", "uint")], [[p] for p in polys])]
        mesh = read_mesh(write(tmp_path, "r.ply", ply_bytes(fmt, els)))
        np.testing.assert_array_equal(mesh.positions, pos)
        np.testing.assert_array_equal(mesh.triangles, want)


@pytest.mark.parametrize("with_uv", [True, False])
def test_writer_is_read_back_exactly(tmp_path: Path, with_uv: bool) -> None:
    rng = np.random.default_rng(3)
    pos = rng.normal(size=(300, 3)).astype(np.float32)
    tri = rng.integers(0, 300, size=(500, 3))
    nrm = rng.normal(size=(300, 3)).astype(np.float32)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    uv = rng.random((300, 2)).astype(np.float32) if with_uv else None
    mesh = make_mesh(pos, tri, normals=nrm, uvs=uv)
    back = read_mesh(write_mesh(tmp_path / "w.ply", mesh))
    np.testing.assert_array_equal(back.positions, mesh.positions)
    np.testing.assert_array_equal(back.normals, mesh.normals)
    np.testing.assert_array_equal(back.triangles, mesh.triangles)
    assert (back.uvs is None) == (uv is None)
    if uv is not None:
        np.testing.assert_array_equal(back.uvs, mesh.uvs)
    # the header is what a PLY reader expects: binary little endian, float32, uchar/int lists
    head = (tmp_path / "w.ply").read_bytes().split(b"end_header\n")[0].decode()
    assert "format binary_little_endian 1.0" in head
    assert "property list uchar int vertex_indices" in head


def test_cli_reads_ascii_ply(tmp_path: Path) -> None:
    src = write(tmp_path, "a.ply", ply_bytes("ascii", square_elements()))
    r = CliRunner().invoke(cli, ["tangents", str(src), "-o", str(tmp_path / "a.glb")])
    assert r.exit_code == 0, r.output
    assert read_mesh(tmp_path / "a.glb").n_triangles == 3


# --------------------------------------------------------------------------------------------
# bad input: one line naming the file and where


def bad_files() -> list[tuple[str, bytes, str]]:
    els = square_elements()
    good_bin = ply_bytes("binary_little_endian", els)
    tri = [("vertex", [("x", "float"), ("y", "float"), ("z", "float")], POS),
           ("face", [("vertex_indices", "list", "uchar", "int")], [[[0, 1]], [[0, 1, 2]]])]
    out = [
        ("two corners", ply_bytes("ascii", tri), "1 faces have fewer than 3 corners (faces 0)"),
        ("two corners binary", ply_bytes("binary_big_endian", tri), "fewer than 3 corners"),
        ("counts too big", ply_bytes("ascii", els, count={"face": 3}), "element 'face' row 2"),
        ("counts too big binary", ply_bytes("binary_little_endian", els, count={"vertex": 9}),
         "runs past the end"),
        ("counts too small", ply_bytes("ascii", els, count={"face": 1}), "after the last"),
        ("counts too small binary", ply_bytes("binary_little_endian", els, count={"face": 1}),
         "bytes after the last element"),
        ("truncated", good_bin[:-7], "element 'face' row 1 runs past the end"),
        ("unknown type", ply_bytes("ascii", els).replace(b"property float z",
                                                         b"property float128 z"),
         "line 6 of the PLY header: unknown type 'float128'"),
        ("bad format", ply_bytes("ascii", els).replace(b"ascii", b"binary_middle_endian"),
         "unknown format"),
        ("not a number", ply_bytes("ascii", els).replace(b"\n7 ", b"\n7 zz", 1), "line "),
        ("no end_header", ply_bytes("ascii", els).replace(b"end_header", b"end"),
         "no end_header"),
        ("no faces", ply_bytes("ascii", els[:1]), "no faces"),
        ("zero faces binary", ply_bytes("binary_little_endian", els, count={"face": 0}),
         "bytes after the last element"),
        ("a trillion faces", ply_bytes("binary_big_endian", els, count={"face": 10**12}),
         "says 1000000000000 rows"),
        ("a trillion faces ascii", ply_bytes("ascii", els, count={"face": 10**12}),
         "says 1000000000000 rows"),
    ]
    return out


@pytest.mark.parametrize(("case", "data", "expect"), bad_files())
def test_bad_ply_is_one_line(tmp_path: Path, case: str, data: bytes, expect: str) -> None:
    src = write(tmp_path, "bad.ply", data)
    with pytest.raises(InputError) as err:
        read_mesh(src)
    msg = str(err.value)
    assert "\n" not in msg and str(src) in msg and expect in msg, (case, msg)
    r = CliRunner().invoke(cli, ["tangents", str(src), "-o", str(tmp_path / "o.glb")])
    assert r.exit_code == 3 and "Traceback" not in r.output, (case, r.output)
    assert not (tmp_path / "o.glb").exists()


def test_not_a_number_names_its_line(tmp_path: Path) -> None:
    data = ply_bytes("ascii", square_elements()).replace(b"\n7 ", b"\n7 zz", 1)
    with pytest.raises(InputError, match=r"line 20: 'zz0.0' is not a number"):
        read_mesh(write(tmp_path, "x.ply", data))


@pytest.mark.parametrize("fmt", FORMATS)
def test_a_pipe_reads_as_the_file_does(tmp_path: Path, fmt: str) -> None:
    # a FIFO cannot seek back past the header it read first: the body is taken as it comes
    if not hasattr(os, "mkfifo"):
        pytest.skip("no FIFOs on this system")
    data = ply_bytes(fmt, square_elements())
    want = read_mesh(write(tmp_path, "a.ply", data))
    os.mkfifo(tmp_path / "p.ply")

    def feed() -> None:
        with open(tmp_path / "p.ply", "wb") as fh:
            fh.write(data)

    writer = threading.Thread(target=feed)
    writer.start()
    try:
        got = read_mesh(tmp_path / "p.ply")
    finally:
        writer.join(timeout=10)
    assert got.read_bytes == want.read_bytes == len(data)
    for attr in ("positions", "triangles", "normals", "uvs"):
        np.testing.assert_array_equal(getattr(got, attr), getattr(want, attr))


def test_an_end_header_line_longer_than_the_first_read(tmp_path: Path) -> None:
    # the header ends in the first MiB, its line (trailing blanks) runs on past it
    data = ply_bytes("ascii", square_elements())
    long = data.replace(b"end_header\n", b"end_header" + b" " * (2 << 20) + b"\n")
    mesh = read_mesh(write(tmp_path, "long.ply", long))
    want = read_mesh(write(tmp_path, "a.ply", data))
    np.testing.assert_array_equal(mesh.positions, want.positions)
    assert mesh.read_bytes == len(long)
