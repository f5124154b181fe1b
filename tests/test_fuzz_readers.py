"""Every reader against damaged files: random bytes, a valid file followed by garbage, a valid
start followed by garbage, and truncation at every tenth. The reader either reads a mesh or
image (some damage leaves a valid file: an OBJ cut at a line end) or raises InputError, never
another exception; the CLI exits 2 or 3 with one line and no traceback, and writes nothing.
Formats that say their own length (PLY's counts, GLB's header, JSON's brackets) must notice
every cut and every appendage."""

from __future__ import annotations

import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner

from nmbake.cli import cli
from nmbake.errors import InputError
from nmbake.io.images import read_image, write_image
from nmbake.io.meshes import read_mesh, write_mesh
from nmbake.mesh import make_mesh

SEED = 20261215

QUAD_OBJ = """\
v 0 0 0
v 1 0 0
v 1 1 0
v 0 1 0
vt 0 0
vt 1 0
vt 1 1
vt 0 1
vn 0 0 1
f 1/1/1 2/2/1 3/3/1 4/4/1
"""


def quad_mesh() -> Any:
    p = [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [2, 0, 0]]
    return make_mesh(p, [[0, 1, 2], [0, 2, 3], [1, 4, 2]],
                     uvs=[[0, 0], [1, 0], [1, 1], [0, 1], [1, 0.5]])


def ascii_ply() -> bytes:
    head = ("ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\n"
            "property float z\nproperty float s\nproperty float t\nelement face 1\n"
            "property list uchar int vertex_indices\nend_header\n")
    rows = "0 0 0 0 0\n1 0 0 1 0\n1 1 0 1 1\n0 1 0 0 1\n4 0 1 2 3\n"
    return (head + rows).encode()


def valid_file(tmp_path: Path, ext: str) -> bytes:
    """A small valid file of each format nmbake reads, as bytes."""
    if ext == ".obj":
        return QUAD_OBJ.encode()
    if ext == ".ascii.ply":
        return ascii_ply()
    if ext in (".ply", ".gltf", ".glb"):
        return write_mesh(tmp_path / f"valid{ext}", quad_mesh()).read_bytes()
    rng = np.random.default_rng(1)
    # big enough that cuts land in the pixels, not only in trailing metadata
    if ext == ".exr":
        pixels: Any = rng.random((24, 24, 3)).astype(np.float32)
    else:
        pixels = rng.integers(0, 255, (24, 24, 3)).astype(np.uint8)
    return write_image(tmp_path / f"valid{ext}", pixels).read_bytes()


MESHES = (".obj", ".ply", ".ascii.ply", ".gltf", ".glb")
IMAGES = (".png", ".tif", ".exr", ".tga")
STRICT = (".ply", ".ascii.ply", ".gltf", ".glb")
"""Formats that know their length: every cut and every appendage is an error."""


def damaged(valid: bytes, rng: np.random.Generator) -> list[tuple[str, bytes]]:
    def noise(n: int) -> bytes:
        return rng.integers(0, 256, n, dtype=np.uint8).tobytes()

    cases = [(f"random {n}", noise(n)) for n in (1, 64, 4096)]
    cases += [("garbage appended", valid + noise(97)),
              ("text appended", valid + b"\nv 1 2\nf 9 9 9\n{]"),
              ("valid start, garbage after", valid[:len(valid) // 5] + noise(len(valid))),
              ("bytes flipped", bytes(b ^ 0x5A if i % 7 == 3 else b
                                      for i, b in enumerate(valid)))]
    cases += [(f"cut at {k}/10", valid[:len(valid) * k // 10]) for k in range(10)]
    return cases


def read_or_input_error(read: Callable[[Path], Any], path: Path) -> Any:
    """What ``read`` returned, or None when it raised InputError (one line naming the file);
    any other exception fails the test."""
    try:
        return read(path)
    except InputError as exc:
        assert "\n" not in str(exc) and str(path) in str(exc), str(exc)
        return None


def expect_input_error_or_value(read: Callable[[Path], Any], path: Path) -> bool:
    """True when ``read`` raised InputError, False when it read the file."""
    return read_or_input_error(read, path) is None


def reader_for(ext: str) -> Callable[[Path], Any]:
    return read_mesh if ext in MESHES else read_image


@pytest.mark.parametrize("ext", MESHES + IMAGES)
def test_reader_raises_only_input_error(tmp_path: Path, ext: str) -> None:
    rng = np.random.default_rng(SEED)
    valid = valid_file(tmp_path, ext)
    suffix = ".ply" if ext == ".ascii.ply" else ext
    read = reader_for(ext)
    src = tmp_path / f"fuzz{suffix}"
    src.write_bytes(valid)
    intact = read(src)
    for case, data in damaged(valid, rng):
        src.write_bytes(data)
        got = read_or_input_error(read, src)
        if case.startswith(("bytes flipped", "valid start")) or got is None:
            continue  # replaced bytes may be valid data: only a format's checksums could tell
        assert ext not in STRICT, f"{ext} {case}: read without an error"
        if ext in IMAGES:  # what is read of a cut or extended image is the image itself
            np.testing.assert_array_equal(got[0], intact[0], err_msg=f"{ext} {case}")


CLI_CASES = ("random 4096", "cut at 5/10", "garbage appended", "valid start, garbage after")


def cli_args(src: Path, out: Path) -> list[str]:
    if src.suffix in (".png", ".tif", ".exr", ".tga"):
        return ["height2normal", str(src), "-o", str(out.with_suffix(".png"))]
    return ["tangents", str(src), "-o", str(out.with_suffix(".glb"))]


@pytest.mark.parametrize("ext", MESHES + IMAGES)
def test_cli_exits_2_or_3_without_a_traceback(tmp_path: Path, ext: str) -> None:
    rng = np.random.default_rng(SEED + 1)
    valid = valid_file(tmp_path, ext)
    suffix = ".ply" if ext == ".ascii.ply" else ext
    read = reader_for(ext)
    runner = CliRunner()
    for case, data in damaged(valid, rng):
        if case not in CLI_CASES:
            continue
        src = tmp_path / f"in-{case.replace(' ', '_').replace('/', '-')}{suffix}"
        src.write_bytes(data)
        if not expect_input_error_or_value(read, src):
            continue  # still a valid file (an OBJ or an image may be): nothing to refuse
        out = tmp_path / "out"
        r = runner.invoke(cli, cli_args(src, out))
        assert r.exit_code in (2, 3), (ext, case, r.output, r.exception)
        assert "Traceback" not in r.output and len(r.stderr.strip().splitlines()) == 1, r.output
        assert not list(tmp_path.glob("out*")) and not list(tmp_path.glob(".out*"))


@pytest.mark.parametrize("ext", [".glb", ".png"])
def test_a_real_process_prints_no_traceback(tmp_path: Path, ext: str) -> None:
    # in a subprocess, what C libraries print on fd 2 counts too
    from conftest import run_nmbake

    valid = valid_file(tmp_path, ext)
    src = tmp_path / f"cut{ext}"
    src.write_bytes(valid[: len(valid) // 2])
    out = tmp_path / "out"
    r = run_nmbake(*cli_args(src, out))
    assert r.returncode in (2, 3), r.stderr
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert not list(tmp_path.glob("out*"))
    assert sys.executable  # the same interpreter runs the CLI


def test_gltf_documents_of_the_wrong_shape(tmp_path: Path) -> None:
    """Each value of a valid document replaced by one of the wrong type or range: the reader
    still raises only InputError (a document is text anyone can edit)."""
    import json

    doc = json.loads(valid_file(tmp_path, ".gltf"))
    paths: list[tuple[Any, ...]] = []

    def walk(node: Any, path: tuple[Any, ...]) -> None:
        paths.append(path)
        items = node.items() if isinstance(node, dict) else \
            enumerate(node) if isinstance(node, list) else ()
        for key, value in items:
            if key != "uri":
                walk(value, (*path, key))

    walk(doc, ())
    rng = np.random.default_rng(SEED + 2)
    wrong = [-1, 0, 2**40, 1.5, "x", [], {}, None, True, [0, 0], {"a": 1}, float("nan")]
    src = tmp_path / "shape.gltf"
    for path in paths[1:]:
        for value in rng.choice(np.array(wrong, dtype=object), 3, replace=False):
            mutated = json.loads(json.dumps(doc))
            node = mutated
            for key in path[:-1]:
                node = node[key]
            node[path[-1]] = value
            src.write_text(json.dumps(mutated))
            read_or_input_error(read_mesh, src)


@pytest.mark.parametrize("ext", [".ply", ".ascii.ply"])
def test_ply_headers_that_lie(tmp_path: Path, ext: str) -> None:
    """Every element count and property type of a valid header replaced: InputError or a
    mesh, whatever the header now claims."""
    valid = valid_file(tmp_path, ext)
    head, body = valid.split(b"end_header\n", 1)
    lines = head.decode().splitlines()
    counts = [0, 1, 3, 2**31, 10**15]
    types = ["char", "uchar", "short", "int", "uint", "float", "double"]
    src = tmp_path / "lie.ply"
    for i, line in enumerate(lines):
        words = line.split()
        options: list[list[str]] = []
        if words[0] == "element":
            options = [[*words[:2], str(c)] for c in counts]
        elif words[0] == "property":
            options = [["property", *[t if w in types else w for w in words[1:-1]], words[-1]]
                       for t in types]
        for new in options:
            text = "\n".join([*lines[:i], " ".join(new), *lines[i + 1:]]) + "\nend_header\n"
            src.write_bytes(text.encode() + body)
            read_or_input_error(read_mesh, src)
