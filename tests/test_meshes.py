"""Mesh files: what the file says is kept; glTF written back validly; bad input in one line."""

from __future__ import annotations

import json
import os
import shutil
import struct
import subprocess
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from nmbake.cli import cli
from nmbake.errors import InputError
from nmbake.io.meshes import read_mesh, write_mesh
from nmbake.mesh import fan_triangulate, make_mesh, smooth_normals
from nmbake.tangents import mesh_with_tangents

REFERENCE = Path(__file__).resolve().parents[2] / "shared" / "reference" / "mikktspace"

QUAD_OBJ = """\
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
vt 0.5 0
vt 0.5 1
vn 0 0 1
f 1/1/1 2/2/1 3/3/1 4/4/1
f 2/5/1 5/2/1 6/3/1 3/6/1
"""


def write(tmp_path: Path, name: str, text: str | bytes) -> Path:
    p = tmp_path / name
    if isinstance(text, bytes):
        p.write_bytes(text)
    else:
        p.write_text(text)
    return p


# --------------------------------------------------------------------------------------------
# reading keeps what the file says


def test_obj_corners_match_the_reference_triangulation() -> None:
    if not REFERENCE.is_dir():
        pytest.skip(f"MikkTSpace reference data absent ({REFERENCE}): it lives in ../shared")
    for name in ("cube", "rancid_geometry", "mirror_grid", "doomcone"):
        mesh = read_mesh(REFERENCE / f"{name}.obj")
        with np.load(REFERENCE / f"{name}.npz") as d:
            np.testing.assert_array_equal(mesh.positions[mesh.triangles], d["position"])
            # zero-length normals of the file are repaired (smooth); all others are kept
            given = np.linalg.norm(d["normal"], axis=2) > 0
            np.testing.assert_array_equal(mesh.normals[mesh.triangles][given], d["normal"][given])
            np.testing.assert_array_equal(mesh.uvs[mesh.triangles], d["uv"])


def test_obj_quads_are_fans_and_uv_seams_stay_separate(tmp_path: Path) -> None:
    mesh = read_mesh(write(tmp_path, "q.obj", QUAD_OBJ))
    assert mesh.n_triangles == 4
    # vertex 2 (1,0,0) is used with uv 2 and uv 5: two vertices, not merged
    assert mesh.n_vertices == 8
    at = np.flatnonzero((mesh.positions == [1, 0, 0]).all(1))
    assert len(at) == 2 and not np.array_equal(mesh.uvs[at[0]], mesh.uvs[at[1]])
    # fan (0, i, i+1) in file order
    p = mesh.positions[mesh.triangles]
    np.testing.assert_array_equal(p[0], [[0, 0, 0], [1, 0, 0], [1, 1, 0]])
    np.testing.assert_array_equal(p[1], [[0, 0, 0], [1, 1, 0], [0, 1, 0]])
    assert not mesh.normals_generated


def test_obj_negative_indices_and_tabs_read_the_same(tmp_path: Path) -> None:
    plain = read_mesh(write(tmp_path, "q.obj", QUAD_OBJ))
    text = QUAD_OBJ.replace("f 1/1/1 2/2/1 3/3/1 4/4/1", "f\t-6/-6/-1 -5/-5/-1 -4/-4/-1 -3/-3/-1")
    odd = read_mesh(write(tmp_path, "neg.obj", "  # indented comment\n" + text))
    np.testing.assert_array_equal(odd.positions[odd.triangles], plain.positions[plain.triangles])
    np.testing.assert_array_equal(odd.uvs[odd.triangles], plain.uvs[plain.triangles])


def test_fan_triangulation_rule() -> None:
    assert fan_triangulate([5], [9, 8, 7, 6, 5]).tolist() == [[9, 8, 7], [9, 7, 6], [9, 6, 5]]


def test_missing_normals_are_smooth_and_reported(tmp_path: Path) -> None:
    text = "\n".join(line for line in QUAD_OBJ.splitlines() if line[:2] in ("v ", "vt"))
    text += "\nf 1/1 2/2 3/3 4/4\nf 2/5 5/2 6/3 3/6\n"
    mesh = read_mesh(write(tmp_path, "n.obj", text))
    assert mesh.normals_generated
    np.testing.assert_allclose(mesh.normals, np.tile([0, 0, 1], (mesh.n_vertices, 1)))


def test_smooth_normals_weights_area_and_angle() -> None:
    # a unit cube corner: three faces meet at 90 degrees with equal areas -> the diagonal
    p = [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]]
    tri = [[0, 2, 1], [0, 1, 3], [0, 3, 2]]
    n = smooth_normals(p, tri)[0]
    np.testing.assert_allclose(n, -np.ones(3) / np.sqrt(3), atol=1e-6)


def smooth_normals_numpy(positions: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """The numpy implementation the compiled one replaced, kept as the reference."""
    p = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    tri = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    c = p[tri]
    face = np.cross(c[:, 1] - c[:, 0], c[:, 2] - c[:, 0])  # length = 2 * area
    e1 = np.roll(c, -1, axis=1) - c
    e2 = np.roll(c, 1, axis=1) - c
    l1 = np.linalg.norm(e1, axis=2)
    l2 = np.linalg.norm(e2, axis=2)
    with np.errstate(divide="ignore", invalid="ignore"):
        cosang = np.einsum("fck,fck->fc", e1, e2) / (l1 * l2)
    angle = np.arccos(np.clip(np.nan_to_num(cosang, nan=1.0), -1.0, 1.0))
    w = (angle[:, :, None] * face[:, None, :]).reshape(-1, 3)
    v = tri.ravel()
    acc = np.stack([np.bincount(v, weights=w[:, k], minlength=len(p)) for k in range(3)], 1)
    length = np.linalg.norm(acc, axis=1)
    ok = length > 0
    out = np.zeros_like(acc)
    out[:, 2] = 1.0
    out[ok] = acc[ok] / length[ok, None]
    return out.astype(np.float32)


@pytest.mark.parametrize("seed", range(4))
def test_compiled_smooth_normals_match_the_numpy_version(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(3, 400))
    pos = rng.normal(size=(n, 3)).astype(np.float32 if seed % 2 else np.float64)
    tri = rng.integers(0, n, size=(int(rng.integers(1, 800)), 3))
    tri[: len(tri) // 10, 1] = tri[: len(tri) // 10, 0]  # degenerate faces: no weight
    pos[-1] = pos[0]  # a zero-length edge wherever vertices 0 and n-1 meet
    got = smooth_normals(pos, tri)
    assert got.dtype == np.float32 and got.shape == (n, 3)
    np.testing.assert_allclose(got, smooth_normals_numpy(pos, tri), rtol=0,
                               atol=float(np.finfo(np.float32).eps))
    unused = np.setdiff1d(np.arange(n), tri)
    assert (got[unused] == [0, 0, 1]).all()


def test_ply_keeps_normals_and_uvs(tmp_path: Path) -> None:
    mesh = read_mesh(write(tmp_path, "q.obj", QUAD_OBJ))
    out = tmp_path / "q.ply"
    write_mesh(out, mesh)
    back = read_mesh(out)
    np.testing.assert_array_equal(back.positions, mesh.positions)
    np.testing.assert_array_equal(back.triangles, mesh.triangles)
    np.testing.assert_allclose(back.uvs, mesh.uvs)
    assert back.normals is not None and not back.normals_generated


# --------------------------------------------------------------------------------------------
# glTF


def gltf_json(path: Path) -> dict:
    data = path.read_bytes()
    n = struct.unpack_from("<I", data, 12)[0]
    return json.loads(data[20:20 + n])


def test_glb_round_trip_flips_v_only_at_the_boundary(tmp_path: Path) -> None:
    mesh, _ = mesh_with_tangents(read_mesh(write(tmp_path, "q.obj", QUAD_OBJ)))
    out = tmp_path / "q.glb"
    write_mesh(out, mesh)
    back = read_mesh(out)
    np.testing.assert_array_equal(back.positions, mesh.positions)
    np.testing.assert_allclose(back.uvs, mesh.uvs, atol=1e-7)
    np.testing.assert_array_equal(back.triangles, mesh.triangles)
    from nmbake.io.gltf import _load_gltf

    g = _load_gltf(out)
    attrs = g.doc["meshes"][0]["primitives"][0]["attributes"]
    raw_uv = g.accessor(attrs["TEXCOORD_0"])
    np.testing.assert_allclose(raw_uv[:, 1], 1 - mesh.uvs[:, 1], atol=1e-7)
    np.testing.assert_allclose(g.accessor(attrs["TANGENT"]), mesh.tangents)
    np.testing.assert_allclose(mesh.tangents, np.tile([1, 0, 0, 1], (mesh.n_vertices, 1)),
                               atol=1e-7)


def tiny_png() -> bytes:
    """A valid 1 x 1 RGB PNG (flat normal), for the texture the test glTF refers to."""
    import zlib

    def chunk(kind: bytes, data: bytes) -> bytes:
        return (struct.pack(">I", len(data)) + kind + data
                + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF))

    header = struct.pack(">IIBBBBB", 1, 1, 8, 2, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header)
            + chunk(b"IDAT", zlib.compress(b"\x00\x80\x80\xff")) + chunk(b"IEND", b""))


def two_primitive_gltf(tmp_path: Path) -> Path:
    """A .gltf with two primitives, a material, a texture reference and a COLOR_0."""
    p = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], dtype=np.float32)
    uv = np.array([[0, 1], [1, 1], [1, 0], [0, 0]], dtype=np.float32)  # glTF v' = 1 - v
    col = np.array([[255, 0, 0, 255], [0, 255, 0, 255], [0, 0, 255, 255], [9, 9, 9, 255]],
                   dtype=np.uint8)
    idx = np.array([0, 1, 2, 0, 2, 3], dtype=np.uint16)
    blob = p.tobytes() + uv.tobytes() + col.tobytes() + idx.tobytes()
    views = [{"buffer": 0, "byteOffset": 0, "byteLength": 48},
             {"buffer": 0, "byteOffset": 48, "byteLength": 32},
             {"buffer": 0, "byteOffset": 80, "byteLength": 16},
             {"buffer": 0, "byteOffset": 96, "byteLength": 12}]
    accessors = [
        {"bufferView": 0, "componentType": 5126, "count": 4, "type": "VEC3",
         "min": [0, 0, 0], "max": [1, 1, 0]},
        {"bufferView": 1, "componentType": 5126, "count": 4, "type": "VEC2"},
        {"bufferView": 2, "componentType": 5121, "count": 4, "type": "VEC4", "normalized": True},
        {"bufferView": 3, "componentType": 5123, "count": 6, "type": "SCALAR"},
    ]
    prim = {"attributes": {"POSITION": 0, "TEXCOORD_0": 1, "COLOR_0": 2}, "indices": 3,
            "material": 0}
    doc = {"asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0, 1]}],
           "nodes": [{"mesh": 0, "name": "a"}, {"mesh": 0, "name": "b",
                                                 "translation": [3, 0, 0]}],
           "meshes": [{"primitives": [prim, dict(prim)]}],
           "materials": [{"name": "m", "normalTexture": {"index": 0}}],
           "textures": [{"source": 0}], "images": [{"uri": "n.png"}],
           "accessors": accessors, "bufferViews": views,
           "buffers": [{"byteLength": len(blob), "uri": "b.bin"}]}
    (tmp_path / "b.bin").write_bytes(blob)
    (tmp_path / "n.png").write_bytes(tiny_png())
    path = tmp_path / "two.gltf"
    path.write_text(json.dumps(doc))
    return path


def test_multi_primitive_gltf_keeps_scene_and_other_attributes(tmp_path: Path) -> None:
    src = two_primitive_gltf(tmp_path)
    mesh = read_mesh(src)
    assert mesh.parts == ((4, 2), (4, 2)) and mesh.normals_generated
    out_mesh, rep = mesh_with_tangents(mesh)
    assert rep["parts"] == 2
    out = tmp_path / "out.glb"
    write_mesh(out, out_mesh, inputs=[src])
    doc = gltf_json(out)
    before = json.loads(src.read_text())
    for key in ("nodes", "materials", "textures", "images", "scenes"):
        assert doc[key] == before[key]
    from nmbake.io.gltf import _load_gltf

    g = _load_gltf(out)
    for prim in doc["meshes"][0]["primitives"]:
        assert prim["material"] == 0
        assert set(prim["attributes"]) == {"POSITION", "NORMAL", "TANGENT", "TEXCOORD_0",
                                           "COLOR_0"}
        colors = g.accessor(prim["attributes"]["COLOR_0"], normalize=False)
        np.testing.assert_array_equal(colors[:, 0], [255, 0, 0, 9])
        tang = g.accessor(prim["attributes"]["TANGENT"])
        np.testing.assert_allclose(tang, np.tile([1, 0, 0, 1], (4, 1)), atol=1e-7)


def glb_with_embedded_image(path: Path, extra: dict | None = None) -> Path:
    """A GLB quad whose normal texture is a PNG in a buffer view of the binary chunk."""
    p = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], dtype=np.float32)
    uv = np.array([[0, 1], [1, 1], [1, 0], [0, 0]], dtype=np.float32)
    idx = np.array([0, 1, 2, 0, 2, 3], dtype=np.uint16)
    blob, views = b"", []
    for data in (tiny_png(), p.tobytes(), uv.tobytes(), idx.tobytes()):
        views.append({"buffer": 0, "byteOffset": len(blob), "byteLength": len(data)})
        blob += data + b"\0" * ((-len(data)) % 4)
    doc = {"asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0]}],
           "nodes": [{"mesh": 0}],
           "meshes": [{"primitives": [{"attributes": {"POSITION": 0, "TEXCOORD_0": 1},
                                       "indices": 2, "material": 0}]}],
           "materials": [{"normalTexture": {"index": 0}}], "textures": [{"source": 0}],
           "images": [{"bufferView": 0, "mimeType": "image/png"}],
           "accessors": [{"bufferView": 1, "componentType": 5126, "count": 4, "type": "VEC3",
                          "min": [0, 0, 0], "max": [1, 1, 0]},
                         {"bufferView": 2, "componentType": 5126, "count": 4, "type": "VEC2"},
                         {"bufferView": 3, "componentType": 5123, "count": 6, "type": "SCALAR"}],
           "bufferViews": views, "buffers": [{"byteLength": len(blob)}], **(extra or {})}
    text = json.dumps(doc).encode()
    text += b" " * ((-len(text)) % 4)
    path.write_bytes(struct.pack("<III", 0x46546C67, 2, 28 + len(text) + len(blob))
                     + struct.pack("<I4s", len(text), b"JSON") + text
                     + struct.pack("<I4s", len(blob), b"BIN\0") + blob)
    return path


def test_glb_output_drops_replaced_data_and_keeps_embedded_images(tmp_path: Path) -> None:
    from nmbake.io.gltf import _load_gltf

    src = glb_with_embedded_image(tmp_path / "in.glb")
    out_mesh, _ = mesh_with_tangents(read_mesh(src))
    out = tmp_path / "out.glb"
    write_mesh(out, out_mesh)
    g = _load_gltf(out)
    prim = g.doc["meshes"][0]["primitives"][0]
    # only the rewritten primitive's accessors are left, and the image's bytes are intact
    assert len(g.doc["accessors"]) == len(prim["attributes"]) + 1
    view = g.doc["bufferViews"][g.doc["images"][0]["bufferView"]]
    start = view.get("byteOffset", 0)
    assert bytes(g.buffers[0][start:start + view["byteLength"]]) == tiny_png()
    back = read_mesh(out)
    np.testing.assert_array_equal(back.positions, out_mesh.positions)
    np.testing.assert_array_equal(back.tangents, out_mesh.tangents)
    # an animation may use any accessor: then all of the file's accessors stay
    anim = {"animations": [{"channels": [], "samplers": [{"input": 2, "output": 2}]}]}
    src2 = glb_with_embedded_image(tmp_path / "anim.glb", anim)
    write_mesh(out, mesh_with_tangents(read_mesh(src2))[0])
    doc = _load_gltf(out).doc
    assert doc["animations"] == anim["animations"] and doc["accessors"][:3] == \
        _load_gltf(src2).doc["accessors"][:3]


def find_validator() -> tuple[str, dict[str, str]] | None:
    node = shutil.which("node")
    if node is None:
        return None
    env = dict(os.environ)
    roots = [p for p in env.get("NODE_PATH", "").split(os.pathsep) if p]
    npm = shutil.which("npm")
    if npm:
        try:
            roots.append(subprocess.run([npm, "root", "-g"], capture_output=True, text=True,
                                        timeout=30).stdout.strip())
        except (OSError, subprocess.TimeoutExpired):
            pass
    env["NODE_PATH"] = os.pathsep.join(roots)
    probe = subprocess.run([node, "-e", "require('gltf-validator')"], env=env,
                           capture_output=True)
    return (node, env) if probe.returncode == 0 else None


VALIDATE_JS = """
const fs = require('fs');
const path = require('path');
const v = require('gltf-validator');
const file = process.argv[1];
const load = (uri) => new Promise((ok, fail) => {
  try { ok(new Uint8Array(fs.readFileSync(path.join(path.dirname(file), uri)))); }
  catch (e) { fail(String(e)); }
});
v.validateBytes(new Uint8Array(fs.readFileSync(file)), {uri: file, externalResourceFunction: load})
  .then(r => { console.log(JSON.stringify(r.issues)); process.exit(r.issues.numErrors ? 1 : 0); })
  .catch(e => { console.error(String(e)); process.exit(2); });
"""


def test_gltf_output_passes_the_khronos_validator(tmp_path: Path) -> None:
    found = find_validator()
    if found is None:
        pytest.skip("node or the npm package gltf-validator is not installed "
                    "(npm install gltf-validator; set NODE_PATH to its node_modules)")
    node, env = found
    meshes = [read_mesh(write(tmp_path, "q.obj", QUAD_OBJ))]
    if REFERENCE.is_dir():
        meshes += [read_mesh(REFERENCE / f"{n}.obj") for n in ("rancid_geometry", "obliterated")]
    meshes.append(read_mesh(two_primitive_gltf(tmp_path)))
    for i, mesh in enumerate(meshes):
        out_mesh, _ = mesh_with_tangents(mesh)
        for ext in (".glb", ".gltf"):
            out = tmp_path / f"m{i}{ext}"
            write_mesh(out, out_mesh)
            r = subprocess.run([node, "-e", VALIDATE_JS, str(out)], env=env,
                               capture_output=True, text=True, timeout=120)
            assert r.returncode == 0, r.stdout[:2000] + r.stderr[:500]


def test_npz_output(tmp_path: Path) -> None:
    runner = CliRunner()
    src = write(tmp_path, "q.obj", QUAD_OBJ)
    out = tmp_path / "f.npz"
    r = runner.invoke(cli, ["tangents", str(src), "-o", str(out)])
    assert r.exit_code == 0, r.output
    with np.load(out) as d:
        assert d["tangents"].shape == (8, 4) and d["triangles"].shape == (4, 3)
        np.testing.assert_allclose(d["tangents"], np.tile([1, 0, 0, 1], (8, 1)), atol=1e-7)


def test_cli_json_report(tmp_path: Path) -> None:
    src = write(tmp_path, "q.obj", QUAD_OBJ)
    r = CliRunner().invoke(cli, ["--json", "tangents", str(src), "-o", str(tmp_path / "q.glb")])
    assert r.exit_code == 0, r.output
    rep = json.loads(r.stdout)["steps"][0]
    assert rep["step"] == "tangents"
    for key in ("vertices_in", "vertices_out", "triangles", "uv_charts", "mirrored_triangles",
                "degenerate_triangles", "fallback_frames", "seams_split", "seconds"):
        assert key in rep
    assert rep["triangles"] == 4 and rep["uv_charts"] == 2 and rep["fallback_frames"] == 0


# --------------------------------------------------------------------------------------------
# bad input: exit 3, one line, no traceback, nothing written


NAN_OBJ = "v 0 0 0\nv nan 0 0\nv 0 1 0\nv inf 1 1\nvt 0 0\nf 1/1 2/1 3/1\nf 1/1 3/1 4/1\n"


def bad_inputs(tmp_path: Path) -> list[tuple[Path, str]]:
    glb_bad_normals = tmp_path / "badn.glb"
    mesh = read_mesh(write(tmp_path, "q.obj", QUAD_OBJ))
    write_mesh(glb_bad_normals, mesh)
    data = bytearray(glb_bad_normals.read_bytes())
    n = struct.unpack_from("<I", data, 12)[0]
    doc = json.loads(data[20:20 + n])
    acc = doc["meshes"][0]["primitives"][0]["attributes"]["NORMAL"]
    doc["accessors"][acc]["count"] -= 1
    text = json.dumps(doc).encode()
    text += b" " * ((-len(text)) % 4)
    rest = data[20 + n:]
    glb_bad_normals.write_bytes(struct.pack("<III", 0x46546C67, 2, 20 + len(text) + len(rest))
                                + struct.pack("<II", len(text), 0x4E4F534A) + text + rest)
    return [
        (tmp_path / "missing.obj", "no such file"),
        (write(tmp_path, "corrupt.glb", b"glTF\x02\x00\x00\x00garbage-garbage"), "glb"),
        (write(tmp_path, "corrupt.obj", b"\xff\xfe\x00binary\x00junk"), "cannot read"),
        (write(tmp_path, "noface.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\n"), "no faces"),
        (write(tmp_path, "lines.obj", "v 0 0 0\nv 1 0 0\nl 1 2\n"), "only points or lines"),
        (write(tmp_path, "nan.obj", NAN_OBJ), "2 positions are NaN or infinite (vertices"),
        (glb_bad_normals, "normals for"),
        (write(tmp_path, "nouv.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n"), "nmbake unwrap"),
        (write(tmp_path, "range.obj", "v 0 0 0\nv 1 0 0\nf 1 2 3\n"), "does not exist"),
    ]


def test_bad_input_exits_3_with_one_line(tmp_path: Path) -> None:
    runner = CliRunner()
    for src, expect in bad_inputs(tmp_path):
        out = tmp_path / "out.glb"
        r = runner.invoke(cli, ["tangents", str(src), "-o", str(out)])
        assert r.exit_code == 3, (src, r.output)
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1, (src, r.stderr)
        assert expect.lower() in lines[0].lower(), (src, lines[0])
        assert "Traceback" not in r.output
        assert not out.exists()
        assert not list(tmp_path.glob(".out.*"))  # no temporary left behind


def test_obj_output_is_refused(tmp_path: Path) -> None:
    src = write(tmp_path, "q.obj", QUAD_OBJ)
    r = CliRunner().invoke(cli, ["tangents", str(src), "-o", str(tmp_path / "x.obj")])
    assert r.exit_code == 3
    assert "OBJ cannot hold tangents" in r.stderr
    assert not (tmp_path / "x.obj").exists()


def test_output_never_overwrites_the_input(tmp_path: Path) -> None:
    src = tmp_path / "q.glb"
    write_mesh(src, read_mesh(write(tmp_path, "q.obj", QUAD_OBJ)))
    before = src.read_bytes()
    r = CliRunner().invoke(cli, ["tangents", str(src), "-o", str(src)])
    assert r.exit_code == 3 and src.read_bytes() == before


def test_make_mesh_checks() -> None:
    with pytest.raises(InputError, match="outside"):
        make_mesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 3]])
    with pytest.raises(InputError, match="2 uvs for 3 vertices"):
        make_mesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]], uvs=[[0, 0], [1, 0]])
    with pytest.raises(InputError, match="no faces"):
        make_mesh([[0, 0, 0]], np.zeros((0, 3), dtype=int))


def test_gltf_tangents_round_trip(tmp_path: Path) -> None:
    from nmbake.analytic import uv_sphere
    from nmbake.tangents import mesh_with_tangents

    p, t, n, uv = uv_sphere(6, 12)
    mesh, _ = mesh_with_tangents(make_mesh(p, t, normals=n, uvs=uv))
    out = write_mesh(tmp_path / "s.glb", mesh)
    back = read_mesh(out)
    assert back.tangents is not None
    np.testing.assert_allclose(back.tangents, mesh.tangents, atol=1e-6)
    np.testing.assert_allclose(back.uvs, mesh.uvs, atol=1e-6)


# --------------------------------------------------------------------------------------------
# standard output and the format check, in write_mesh for every command


@pytest.mark.parametrize("name, ext", [("-", ".glb"), ("obj:-", ".obj"), ("PLY:-", ".ply"),
                                       ("gltf:-", ".gltf"), ("npz:-", ".npz")])
def test_write_mesh_to_standard_output_writes_the_files_bytes(tmp_path, capsysbinary, name,
                                                              ext) -> None:
    mesh = read_mesh(write(tmp_path, "q.obj", QUAD_OBJ))
    write_mesh(name, mesh)
    assert capsysbinary.readouterr().out == write_mesh(tmp_path / f"m{ext}", mesh).read_bytes()
    assert sorted(p.name for p in tmp_path.iterdir()) == [f"m{ext}", "q.obj"]


@pytest.mark.parametrize("name", ["xyz:-", "m.xyz", "m"])
def test_write_mesh_refuses_an_unknown_format_and_writes_nothing(tmp_path, capsysbinary,
                                                                  name) -> None:
    from nmbake.errors import OutputError
    from nmbake.io.meshes import WRITE_FORMATS

    mesh = read_mesh(write(tmp_path, "q.obj", QUAD_OBJ))
    with pytest.raises(OutputError, match="unknown mesh format") as info:
        write_mesh(name if name.endswith("-") else tmp_path / name, mesh)
    assert all(f[1:] in str(info.value) for f in WRITE_FORMATS)  # it lists what can be written
    assert capsysbinary.readouterr().out == b""
    assert [p.name for p in tmp_path.iterdir()] == ["q.obj"]


@pytest.mark.parametrize("text", [QUAD_OBJ, "o a\n" + QUAD_OBJ.replace("f 2/", "o b\nf 2/")])
def test_join_parts_undoes_split_parts(tmp_path: Path, text: str) -> None:
    """One path for one part and several: the arrays come back as they were and every other
    field (parts, names, the read figures) is the whole mesh's, not the first part's."""
    from nmbake.mesh import join_parts, split_parts

    src = tmp_path / "m.obj"
    src.write_text(text)
    mesh = read_mesh(src).replace(read_bytes=123, read_seconds=0.5)
    back = join_parts(split_parts(mesh), like=mesh)
    for attr in ("positions", "triangles", "normals", "uvs"):
        assert np.array_equal(getattr(back, attr), getattr(mesh, attr))
    assert back.parts == mesh.parts and back.part_names == mesh.part_names
    assert (back.read_bytes, back.read_seconds) == (123, 0.5)
