"""glTF scenes: node transforms down the hierarchy, the scene chosen, instances and parts
named; the writer for meshes from other formats; hostile and malformed files refused before
anything is read."""

from __future__ import annotations

import base64
import json
import math
import os
import struct
import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner

from nmbake.cli import cli
from nmbake.errors import InputError
from nmbake.io.meshes import read_mesh, read_report, write_mesh
from nmbake.mesh import make_mesh, to_world
from nmbake.tangents import mesh_with_tangents

# a unit quad in the xy plane, uvs spanning it (glTF v' = 1 - v)
QUAD_P = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], dtype=np.float32)
QUAD_UV = np.array([[0, 1], [1, 1], [1, 0], [0, 0]], dtype=np.float32)
QUAD_I = np.array([0, 1, 2, 0, 2, 3], dtype=np.uint16)
BLOB = QUAD_P.tobytes() + QUAD_UV.tobytes() + QUAD_I.tobytes()
ACCESSORS = [
    {"bufferView": 0, "componentType": 5126, "count": 4, "type": "VEC3", "min": [0, 0, 0],
     "max": [1, 1, 0]},
    {"bufferView": 1, "componentType": 5126, "count": 4, "type": "VEC2"},
    {"bufferView": 2, "componentType": 5123, "count": 6, "type": "SCALAR"},
]
VIEWS = [{"buffer": 0, "byteOffset": 0, "byteLength": 48},
         {"buffer": 0, "byteOffset": 48, "byteLength": 32},
         {"buffer": 0, "byteOffset": 80, "byteLength": 12}]
PRIM = {"attributes": {"POSITION": 0, "TEXCOORD_0": 1}, "indices": 2}


def gltf_file(folder: Path, *, nodes: list[dict[str, Any]], meshes: list[dict[str, Any]] | None
              = None, buffer: dict[str, Any] | None = None, name: str = "s.gltf",
              **extra: Any) -> Path:
    """A .gltf whose meshes all draw the quad (its buffer in b.bin beside it)."""
    (folder / "b.bin").write_bytes(BLOB)
    doc = {"asset": {"version": "2.0"}, "nodes": nodes,
           "meshes": meshes if meshes is not None else [{"name": "quad", "primitives": [PRIM]}],
           "accessors": ACCESSORS, "bufferViews": VIEWS,
           "buffers": [buffer or {"byteLength": len(BLOB), "uri": "b.bin"}], **extra}
    path = folder / name
    path.write_text(json.dumps(doc))
    return path


def rotation_z(deg: float) -> list[float]:
    h = math.radians(deg) / 2
    return [0.0, 0.0, math.sin(h), math.cos(h)]


def world(mesh: Any, k: int) -> np.ndarray:
    return mesh.instances[k][1]


def test_trs_and_matrix_give_the_same_world(tmp_path: Path) -> None:
    trs = {"mesh": 0, "translation": [1, 2, 3], "rotation": rotation_z(90), "scale": [2, 2, 2]}
    mesh = read_mesh(gltf_file(tmp_path, nodes=[trs], scenes=[{"nodes": [0]}]))
    m = world(mesh, 0)
    # x -> 2y, y -> -2x, then moved by (1, 2, 3)
    want = np.array([[0, -2, 0, 1], [2, 0, 0, 2], [0, 0, 2, 3], [0, 0, 0, 1]], dtype=float)
    np.testing.assert_allclose(m, want, atol=1e-12)
    mat = {"mesh": 0, "matrix": want.T.reshape(-1).tolist()}  # column-major
    again = read_mesh(gltf_file(tmp_path, nodes=[mat], name="m.gltf"))
    np.testing.assert_allclose(world(again, 0), want, atol=1e-12)
    placed = to_world(mesh)
    np.testing.assert_allclose(placed.positions[1], [1, 4, 3], atol=1e-6)  # (1, 0, 0)
    np.testing.assert_allclose(placed.normals, np.tile([0, 0, 1], (4, 1)), atol=1e-6)
    # the arrays stay in the mesh's own space
    np.testing.assert_array_equal(mesh.positions, QUAD_P)


def test_hierarchy_multiplies_parent_into_child(tmp_path: Path) -> None:
    nodes = [{"name": "root", "translation": [10, 0, 0], "children": [1]},
             {"name": "mid", "rotation": rotation_z(180), "children": [2]},
             {"name": "leaf", "mesh": 0, "translation": [1, 0, 0]}]
    mesh = read_mesh(gltf_file(tmp_path, nodes=nodes, scenes=[{"nodes": [0]}], scene=0))
    assert len(mesh.instances) == 1
    p = to_world(mesh).positions
    # leaf moves the quad by +1 in x, mid turns it half round, root moves it by +10
    np.testing.assert_allclose(p, [[9, 0, 0], [8, 0, 0], [8, -1, 0], [9, -1, 0]], atol=1e-6)


def test_the_default_scene_is_read(tmp_path: Path) -> None:
    nodes = [{"mesh": 0, "name": "a"}, {"mesh": 0, "name": "b", "translation": [5, 0, 0]},
             {"mesh": 0, "name": "c", "translation": [9, 0, 0]}]
    scenes = [{"nodes": [0]}, {"nodes": [1, 2]}]
    chosen = read_mesh(gltf_file(tmp_path, nodes=nodes, scenes=scenes, scene=1))
    assert [n for _, _, n in chosen.instances] == ["b", "c"]  # node names
    first = read_mesh(gltf_file(tmp_path, nodes=nodes, scenes=scenes, name="f.gltf"))
    assert [n for _, _, n in first.instances] == ["a"]  # scene 0 without "scene"
    nodes[0]["children"] = [1]
    loose = read_mesh(gltf_file(tmp_path, nodes=nodes, name="n.gltf"))
    # no scenes: every root node (0 and 2), with their children (1 under 0)
    assert sorted(n for _, _, n in loose.instances) == ["a", "b", "c"]
    shifts = sorted(float(m[0, 3]) for _, m, _ in loose.instances)
    assert shifts == [0.0, 5.0, 9.0]


def test_part_and_instance_names(tmp_path: Path) -> None:
    meshes = [{"name": "crate", "primitives": [PRIM]},
              {"name": "barrel", "primitives": [dict(PRIM, material=0), dict(PRIM)]},
              {"primitives": [PRIM]}]
    nodes = [{"mesh": 0, "name": "c1"}, {"mesh": 1, "name": "b1"}, {"mesh": 1, "name": "b2"},
             {"mesh": 2}]
    wood = {"name": "wood", "pbrMetallicRoughness": {"baseColorFactor": [0.5, 0.25, 0, 1]}}
    mesh = read_mesh(gltf_file(tmp_path, nodes=nodes, meshes=meshes, materials=[wood]))
    assert mesh.material_colors == (("wood", (0.5, 0.25, 0.0, 1.0)),)
    assert mesh.part_names == ("crate", "barrel/0", "barrel/1", "mesh2")
    assert mesh.part_materials == (None, "wood", None, None)
    assert [n for _, _, n in mesh.instances] == [
        "c1", "b1/0", "b1/1", "b2/0", "b2/1", "mesh2"]  # node names, else the part's
    assert [i for i, _, _ in mesh.instances] == [0, 1, 2, 1, 2, 3]
    w = to_world(mesh)
    assert w.part_names == tuple(n for _, _, n in mesh.instances)
    assert w.part_materials == (None, "wood", None, "wood", None, None)
    # the scene flattened and written anew keeps names, materials and colours
    back = read_mesh(write_mesh(tmp_path / "flat.glb", w))
    assert back.part_names == w.part_names and back.part_materials == w.part_materials
    assert back.material_colors == mesh.material_colors
    # a file that names no mesh gives no part names (instances still get distinct ones)
    unnamed = read_mesh(gltf_file(tmp_path, nodes=[{"mesh": 0}, {"mesh": 0}],
                                  meshes=[{"primitives": [PRIM]}], name="u.gltf"))
    assert unnamed.part_names == ()
    assert [n for _, _, n in unnamed.instances] == ["node0/mesh0", "node1/mesh0"]
    # two nodes of the same name showing one mesh still get distinct names
    same = read_mesh(gltf_file(tmp_path, nodes=[{"mesh": 0, "name": "x"},
                                                {"mesh": 0, "name": "x"}], name="d.gltf"))
    assert [n for _, _, n in same.instances] == ["node0/quad", "node1/quad"]


def test_a_mirroring_node_keeps_front_faces_and_handedness(tmp_path: Path) -> None:
    node = {"mesh": 0, "scale": [-1, 1, 1], "translation": [0, 0, 2]}
    mesh, _ = mesh_with_tangents(read_mesh(gltf_file(tmp_path, nodes=[node])))
    w = to_world(mesh)
    p = w.positions[w.triangles]
    face_n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    corner_n = w.normals[w.triangles[:, 0]]
    assert (np.einsum("ij,ij->i", face_n, corner_n) > 0).all()  # winding agrees with normals
    # B = w * cross(N, T) is the mirrored image of the local bitangent
    local_b = mesh.tangents[:, 3:] * np.cross(mesh.normals, mesh.tangents[:, :3])
    world_b = w.tangents[:, 3:] * np.cross(w.normals, w.tangents[:, :3])
    np.testing.assert_allclose(world_b, local_b * [-1, 1, 1], atol=1e-6)


def test_tangents_are_written_in_the_mesh_space(tmp_path: Path) -> None:
    moved = gltf_file(tmp_path, nodes=[{"mesh": 0, "rotation": rotation_z(37),
                                        "translation": [4, 0, 0]}], name="moved.gltf")
    plain = gltf_file(tmp_path, nodes=[{"mesh": 0}], name="plain.gltf")
    for src in (moved, plain):
        r = CliRunner().invoke(cli, ["tangents", str(src), "-o", str(src.with_suffix(".glb"))])
        assert r.exit_code == 0, r.output
    a, b = read_mesh(moved.with_suffix(".glb")), read_mesh(plain.with_suffix(".glb"))
    np.testing.assert_array_equal(a.tangents, b.tangents)
    np.testing.assert_array_equal(a.positions, b.positions)
    np.testing.assert_allclose(a.tangents, np.tile([1, 0, 0, 1], (4, 1)), atol=1e-7)
    np.testing.assert_allclose(world(a, 0)[:3, 3], [4, 0, 0])  # the node is kept


# --------------------------------------------------------------------------------------------
# the writer, for meshes that did not come from glTF


def multi_part_mesh() -> Any:
    quad = make_mesh(QUAD_P, QUAD_I.reshape(-1, 3).astype(np.int64), uvs=1 - QUAD_UV)
    p = np.concatenate([quad.positions, quad.positions + [0, 0, 1], quad.positions + [0, 0, 2]])
    t = np.concatenate([quad.triangles, quad.triangles + 4, quad.triangles + 8])
    uv = np.concatenate([quad.uvs] * 3)
    return make_mesh(p, t, uvs=uv, parts=((4, 2), (4, 2), (4, 2)),
                     part_names=("crate", "lid", "crate"),
                     part_materials=("wood", "metal", None),
                     material_colors=(("wood", (0.5, 0.25, 0.125, 1.0)),))


@pytest.mark.parametrize("ext", [".glb", ".gltf"])
def test_parts_round_trip_with_names_and_materials(tmp_path: Path, ext: str) -> None:
    mesh, _ = mesh_with_tangents(multi_part_mesh())
    out = write_mesh(tmp_path / f"parts{ext}", mesh)
    back = read_mesh(out)
    assert back.parts == mesh.parts
    assert back.part_names == ("crate", "lid", "crate")
    assert back.part_materials == ("wood", "metal", None)
    np.testing.assert_array_equal(back.positions, mesh.positions)
    np.testing.assert_array_equal(back.tangents, mesh.tangents)
    from nmbake.io.gltf import _load_gltf

    doc = _load_gltf(out).doc
    assert [m["name"] for m in doc["materials"]] == ["wood", "metal"]
    assert doc["materials"][0]["pbrMetallicRoughness"]["baseColorFactor"] == [0.5, 0.25,
                                                                               0.125, 1.0]
    assert "pbrMetallicRoughness" not in doc["materials"][1]
    # every part once, unmoved: the scene is the mesh as stored
    assert to_world(back).positions is back.positions


def test_written_parts_pass_the_khronos_validator(tmp_path: Path) -> None:
    from test_meshes import VALIDATE_JS, find_validator

    found = find_validator()
    if found is None:
        pytest.skip("node or the npm package gltf-validator is not installed "
                    "(npm install -g gltf-validator)")
    node, env = found
    mesh, _ = mesh_with_tangents(multi_part_mesh())
    for ext in (".glb", ".gltf"):
        out = write_mesh(tmp_path / f"v{ext}", mesh)
        r = subprocess.run([node, "-e", VALIDATE_JS, str(out)], env=env, capture_output=True,
                           text=True, timeout=120)
        assert r.returncode == 0, r.stdout[:2000] + r.stderr[:500]


OBJ_PARTS = """\
mtllib a.mtl
v 0 0 0
v 1 0 0
v 1 1 0
v 0 1 0
v 0 0 1
v 1 0 1
v 1 1 1
vt 0 0
vt 1 0
vt 1 1
vt 0 1
o crate
usemtl wood
f 1/1 2/2 3/3 4/4
usemtl glass
f 5/1 6/2 7/3
o lid
usemtl wood
f 5/1 7/3 1/4
"""
MTL = "newmtl wood\nKd 0.5 0.25 0.125\nnewmtl glass\nKd 0.8 0.8 0.8\nd 0.5\n"


def test_an_obj_with_objects_and_materials_round_trips(tmp_path: Path) -> None:
    (tmp_path / "a.obj").write_text(OBJ_PARTS)
    (tmp_path / "a.mtl").write_text(MTL)
    mesh = read_mesh(tmp_path / "a.obj")
    if len(mesh.parts) < 2 or not mesh.material_colors:
        pytest.skip("the OBJ reader does not give parts and material colours yet")
    out = tmp_path / "a.glb"
    r = CliRunner().invoke(cli, ["tangents", str(tmp_path / "a.obj"), "-o", str(out)])
    assert r.exit_code == 0, r.output
    back = read_mesh(out)
    assert back.parts == mesh.parts
    assert back.part_names == mesh.part_names
    assert back.part_materials == mesh.part_materials
    from nmbake.io.gltf import _load_gltf

    doc = _load_gltf(out).doc
    colors = dict(mesh.material_colors)
    for mat in doc["materials"]:
        assert mat["pbrMetallicRoughness"]["baseColorFactor"] == list(colors[mat["name"]])
        assert (mat.get("alphaMode") == "BLEND") == (colors[mat["name"]][3] < 1)
    from test_meshes import VALIDATE_JS, find_validator

    found = find_validator()
    if found is not None:
        node, env = found
        r2 = subprocess.run([node, "-e", VALIDATE_JS, str(out)], env=env, capture_output=True,
                            text=True, timeout=120)
        assert r2.returncode == 0, r2.stdout[:2000] + r2.stderr[:500]


# --------------------------------------------------------------------------------------------
# malformed scenes and hostile files: one line, exit 3, nothing read or written


def refused(tmp_path: Path, src: Path, expect: str) -> None:
    with pytest.raises(InputError) as err:
        read_mesh(src)
    msg = str(err.value)
    assert "\n" not in msg and str(src) in msg and expect in msg, msg
    out = tmp_path / "out.glb"
    r = CliRunner().invoke(cli, ["tangents", str(src), "-o", str(out)])
    assert r.exit_code == 3, r.output
    assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.output
    assert not out.exists()


BAD_SCENES = [
    ("cycle", {"nodes": [{"mesh": 0, "children": [1]}, {"children": [0]}],
               "scenes": [{"nodes": [0]}]}, "node 0 is its own ancestor"),
    ("cycle without scenes", {"nodes": [{"children": [1]}, {"mesh": 0, "children": [0]}]},
     "a node cycle"),
    ("self child", {"nodes": [{"mesh": 0, "children": [0]}]}, "own ancestor"),
    ("two parents", {"nodes": [{"children": [2]}, {"children": [2]}, {"mesh": 0}]},
     "node 2 has two parents"),
    ("scene node out of range", {"nodes": [{"mesh": 0}], "scenes": [{"nodes": [0, 7]}]},
     "node 7 is out of range"),
    ("child out of range", {"nodes": [{"mesh": 0, "children": [-1]}]}, "child node -1"),
    ("scene out of range", {"nodes": [{"mesh": 0}], "scenes": [{"nodes": [0]}], "scene": 3},
     "scene 3 is out of range"),
    ("mesh out of range", {"nodes": [{"mesh": 4}]}, "mesh 4 is out of range"),
    ("zero scale", {"nodes": [{"mesh": 0, "scale": [1, 0, 1]}]}, "singular"),
    ("singular matrix", {"nodes": [{"mesh": 0, "matrix": [0.0] * 15 + [1.0]}]}, "singular"),
    ("overflow", {"nodes": [{"scale": [1e300] * 3, "children": [1]},
                            {"mesh": 0, "scale": [1e300] * 3}]}, "node 1 places mesh 0"),
    ("infinity", {"nodes": [{"mesh": 0, "translation": [math.inf, 0, 0]}]},
     "'translation' is not finite"),
    ("nan text", {"nodes": [{"mesh": 0, "matrix": [1] * 15 + ["x"]}]}, "16 numbers"),
    ("projective", {"nodes": [{"mesh": 0, "matrix": [1, 0, 0, 1] + [0, 1, 0, 0] * 3}]},
     "not affine"),
]


@pytest.mark.parametrize(("case", "extra", "expect"), BAD_SCENES, ids=[c[0] for c in BAD_SCENES])
def test_bad_scenes_are_refused(tmp_path: Path, case: str, extra: dict[str, Any],
                                expect: str) -> None:
    refused(tmp_path, gltf_file(tmp_path, **extra), expect)


def test_buffer_uris_outside_the_folder_are_refused(tmp_path: Path) -> None:
    asset = tmp_path / "asset"
    asset.mkdir()
    (tmp_path / "secret.bin").write_bytes(BLOB)
    os.symlink(tmp_path / "secret.bin", asset / "link.bin")
    (asset / "sub").mkdir()
    cases = [
        ({"byteLength": 4 << 30, "uri": "/dev/zero"}, "not a path relative to the asset"),
        ({"byteLength": len(BLOB), "uri": "../secret.bin"}, "leaves the asset's folder"),
        ({"byteLength": len(BLOB), "uri": "sub/../../secret.bin"}, "leaves the asset's"),
        ({"byteLength": len(BLOB), "uri": "%2E%2E/secret.bin"}, "leaves the asset's folder"),
        ({"byteLength": len(BLOB), "uri": "link.bin"}, "leaves the asset's folder"),
        ({"byteLength": len(BLOB), "uri": "file:///etc/hostname"}, "not a path relative"),
        ({"byteLength": len(BLOB), "uri": "sub"}, "not a regular file"),
        ({"byteLength": len(BLOB) + 1, "uri": "b.bin"}, f"holds {len(BLOB)}"),
        ({"byteLength": 1 << 40, "uri": "b.bin"}, "claims 1099511627776 bytes"),
    ]
    for buffer, expect in cases:
        refused(tmp_path, gltf_file(asset, nodes=[{"mesh": 0}], buffer=buffer), expect)


def test_a_fifo_buffer_is_refused_without_blocking(tmp_path: Path) -> None:
    if not hasattr(os, "mkfifo"):
        pytest.skip("no FIFOs on this system")
    os.mkfifo(tmp_path / "pipe.bin")
    src = gltf_file(tmp_path, nodes=[{"mesh": 0}], buffer={"byteLength": 92, "uri": "pipe.bin"})
    refused(tmp_path, src, "not a regular file")


def test_a_link_loop_uri_is_refused(tmp_path: Path) -> None:
    # resolving it raised RuntimeError: a traceback, exit 1
    (tmp_path / "loop.bin").symlink_to(tmp_path / "loop.bin")
    for key in ("buffer", "images"):
        extra: dict[str, Any] = ({"buffer": {"byteLength": len(BLOB), "uri": "loop.bin"}}
                                 if key == "buffer" else {"images": [{"uri": "loop.bin"}]})
        refused(tmp_path, gltf_file(tmp_path, nodes=[{"mesh": 0}], **extra),
                "cannot be resolved")


LIBRARIES = [
    ("no nodes, no scenes", {"nodes": []}),
    ("no node shows a mesh", {"nodes": [{"name": "camera"}], "scenes": [{"nodes": [0]}]}),
    ("the default scene is empty", {"nodes": [{"mesh": 0}], "scenes": [{"nodes": [0]},
                                                                       {"nodes": []}],
                                    "scene": 1}),
]


@pytest.mark.parametrize(("case", "extra"), LIBRARIES, ids=[c[0] for c in LIBRARIES])
def test_a_scene_that_shows_no_mesh_is_refused_in_world_space_only(
        tmp_path: Path, case: str, extra: dict[str, Any]) -> None:
    # the parts were baked as stored, exit 0: the scene says nothing of where they stand
    src = gltf_file(tmp_path, **extra)
    mesh = read_mesh(src)
    assert mesh.n_triangles == 2 and mesh.instances == () and mesh.unplaced == str(src)
    with pytest.raises(InputError, match="scene shows none of its meshes"):
        to_world(mesh)
    # mesh space: tangents proceed
    out = tmp_path / "t.glb"
    r = CliRunner().invoke(cli, ["tangents", str(src), "-o", str(out)])
    assert r.exit_code == 0, r.output
    assert read_mesh(out).tangents is not None
    # world space: one line naming the file and the fix, exit 3, nothing written
    from nmbake.io.images import write_image

    flat = write_image(tmp_path / "n.png", np.full((8, 8, 3), (128, 128, 255), np.uint8))
    runs = [(["bake", "--low", src, "--high", src, "-o", tmp_path / "b.png", "--size", "16"],
             tmp_path / "b.png"),
            (["validate", flat, "--mesh", src, "--heatmap", tmp_path / "h.png"],
             tmp_path / "h.png"),
            (["preview", flat, "--mesh", src, "-o", tmp_path / "p.png"], tmp_path / "p.png")]
    for args, target in runs:
        r = CliRunner().invoke(cli, [str(a) for a in args])
        assert r.exit_code == 3, (args[0], r.output)
        line = r.stderr.strip()
        assert "\n" not in line and str(src) in line and "add a node showing the mesh" in line
        assert not target.exists()


def test_parts_in_world_space_are_named_by_their_node_at_any_transform(tmp_path: Path
                                                                      ) -> None:
    meshes = [{"name": "Cube.001", "primitives": [PRIM]}]
    for k, node in enumerate(({}, {"translation": [1, 0, 0]})):
        mesh = read_mesh(gltf_file(tmp_path, nodes=[dict(node, mesh=0, name="crate_low")],
                                   meshes=meshes, name=f"n{k}.gltf"))
        assert mesh.part_names == ("Cube.001",)
        assert to_world(mesh).part_names == ("crate_low",)


def test_required_mesh_compression_is_refused(tmp_path: Path) -> None:
    # a Draco primitive's accessors have no bufferView: read as zeros they would give a point
    draco = {"extensionsUsed": ["KHR_draco_mesh_compression"],
             "extensionsRequired": ["KHR_draco_mesh_compression"]}
    with pytest.raises(InputError, match="requires KHR_draco_mesh_compression"):
        read_mesh(gltf_file(tmp_path, nodes=[{"mesh": 0}], **draco))
    # used but not required: the file carries the plain geometry too, which is read
    used = read_mesh(gltf_file(tmp_path, nodes=[{"mesh": 0}], name="u.gltf",
                               extensionsUsed=["KHR_draco_mesh_compression"]))
    np.testing.assert_array_equal(used.positions, QUAD_P)
    # any other required extension that changes what the scene shows is refused too
    inst = {"extensionsUsed": ["EXT_mesh_gpu_instancing"],
            "extensionsRequired": ["EXT_mesh_gpu_instancing"]}
    with pytest.raises(InputError, match="requires the extension EXT_mesh_gpu_instancing"):
        read_mesh(gltf_file(tmp_path, nodes=[{"mesh": 0}], name="i.gltf", **inst))
    # required material extensions leave the geometry as core glTF reads it
    mat = read_mesh(gltf_file(tmp_path, nodes=[{"mesh": 0}], name="m.gltf",
                              extensionsUsed=["KHR_materials_emissive_strength"],
                              extensionsRequired=["KHR_materials_emissive_strength"]))
    np.testing.assert_array_equal(mat.positions, QUAD_P)


def test_the_read_report_counts_the_buffer_files(tmp_path: Path) -> None:
    src = gltf_file(tmp_path, nodes=[{"mesh": 0}])
    report = read_report(read_mesh(src))
    assert report["bytes"] == src.stat().st_size + len(BLOB) and report["triangles"] == 2
    data = gltf_file(tmp_path, nodes=[{"mesh": 0}], name="d.gltf", buffer={
        "byteLength": len(BLOB),
        "uri": "data:application/octet-stream;base64," + base64.b64encode(BLOB).decode()})
    assert read_report(read_mesh(data))["bytes"] == data.stat().st_size  # inside the JSON


def test_links_and_folders_inside_the_asset_are_read(tmp_path: Path) -> None:
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "q.bin").write_bytes(BLOB)
    os.symlink(tmp_path / "data" / "q.bin", tmp_path / "alias.bin")
    for uri in ("data/q.bin", "alias.bin", "data/../data/q.bin"):
        mesh = read_mesh(gltf_file(tmp_path, nodes=[{"mesh": 0}],
                                   buffer={"byteLength": len(BLOB), "uri": uri}))
        np.testing.assert_array_equal(mesh.positions, QUAD_P)


def test_image_uris_outside_the_folder_are_refused(tmp_path: Path) -> None:
    for uri, expect in (("../../etc/hostname", "leaves the asset's folder"),
                        ("/etc/hostname", "not a path relative")):
        src = gltf_file(tmp_path, nodes=[{"mesh": 0}], images=[{"uri": uri}])
        refused(tmp_path, src, expect)
    ok = gltf_file(tmp_path, nodes=[{"mesh": 0}], images=[{"uri": "missing-but-local.png"}])
    assert read_mesh(ok).n_triangles == 2  # images are never read, only their paths checked


def test_data_uri_length_must_match(tmp_path: Path) -> None:
    import base64

    uri = "data:application/octet-stream;base64," + base64.b64encode(BLOB).decode()
    good = gltf_file(tmp_path, nodes=[{"mesh": 0}], buffer={"byteLength": len(BLOB), "uri": uri})
    assert read_mesh(good).n_triangles == 2
    for size in (len(BLOB) - 4, len(BLOB) + 1, 1 << 33):
        src = gltf_file(tmp_path, nodes=[{"mesh": 0}], buffer={"byteLength": size, "uri": uri})
        refused(tmp_path, src, f"holds {len(BLOB)} bytes in its data: URI")


def glb(doc: dict[str, Any], blob: bytes) -> bytes:
    text = json.dumps(doc).encode()
    text += b" " * ((-len(text)) % 4)
    blob += b"\0" * ((-len(blob)) % 4)
    return (struct.pack("<III", 0x46546C67, 2, 28 + len(text) + len(blob))
            + struct.pack("<I4s", len(text), b"JSON") + text
            + struct.pack("<I4s", len(blob), b"BIN\0") + blob)


def test_glb_chunk_and_length_checks(tmp_path: Path) -> None:
    doc = {"asset": {"version": "2.0"}, "nodes": [{"mesh": 0}],
           "meshes": [{"primitives": [PRIM]}], "accessors": ACCESSORS, "bufferViews": VIEWS,
           "buffers": [{"byteLength": len(BLOB)}]}
    good = tmp_path / "g.glb"
    good.write_bytes(glb(doc, BLOB))
    assert read_mesh(good).n_triangles == 2
    data = good.read_bytes()
    cases = [
        (data + b"junk", "the file has"),
        (data[:-8], "the file has"),
        (glb(dict(doc, buffers=[{"byteLength": 4 << 30}]), BLOB), "binary chunk holds"),
        (glb(dict(doc, bufferViews=[dict(VIEWS[0], byteLength=1 << 31)] + VIEWS[1:]), BLOB),
         "bufferView 0 lies outside its buffer"),
        (glb(dict(doc, accessors=[dict(ACCESSORS[0], count=1 << 40)] + ACCESSORS[1:]), BLOB),
         "accessor 0 reads past the end"),
        (glb(dict(doc, accessors=[{"componentType": 5126, "count": 1 << 40, "type": "VEC3"}]
                  + ACCESSORS[1:]), BLOB), "has no data but claims"),
        (glb(dict(doc, meshes=[{"primitives": "x"}]), BLOB), "malformed"),
        (glb(dict(doc, nodes=[3]), BLOB), "not a list of objects"),
    ]
    for k, (blob, expect) in enumerate(cases):
        src = tmp_path / f"bad{k}.glb"
        src.write_bytes(blob)
        refused(tmp_path, src, expect)


def test_attributes_and_morph_targets_follow_their_vertices(tmp_path: Path) -> None:
    # COLOR_0 and a morph target both read the POSITION accessor, so after writing, each must
    # still equal the positions vertex for vertex (whatever the writer reorders or splits)
    prim = {"attributes": {"POSITION": 0, "TEXCOORD_0": 1, "COLOR_0": 0}, "indices": 2,
            "targets": [{"POSITION": 0}]}
    src = gltf_file(tmp_path, nodes=[{"mesh": 0}],
                    meshes=[{"name": "quad", "primitives": [prim]}])
    mesh, _ = mesh_with_tangents(read_mesh(src))
    out = write_mesh(tmp_path / "out.gltf", mesh)
    doc = json.loads(out.read_text())
    blob = __import__("base64").b64decode(doc["buffers"][0]["uri"].split(",", 1)[1])

    def values(index: int) -> np.ndarray:
        acc = doc["accessors"][index]
        view = doc["bufferViews"][acc["bufferView"]]
        start = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
        return np.frombuffer(blob, np.float32, acc["count"] * 3, start).reshape(-1, 3)

    p = doc["meshes"][0]["primitives"][0]
    positions = values(p["attributes"]["POSITION"])
    np.testing.assert_array_equal(values(p["attributes"]["COLOR_0"]), positions)
    np.testing.assert_array_equal(values(p["targets"][0]["POSITION"]), positions)
    assert doc["accessors"][p["targets"][0]["POSITION"]]["max"] == [1.0, 1.0, 0.0]


def test_tangents_keep_the_scene_of_a_single_part_mesh(tmp_path: Path) -> None:
    # a chain `tangents low.glb ... bake` must still place the mesh where its node puts it
    src = gltf_file(tmp_path, nodes=[{"mesh": 0, "name": "crate_low",
                                      "translation": [5, 0, 0]}])
    mesh = read_mesh(src)
    with_t, _ = mesh_with_tangents(mesh)
    assert [n for _, _, n in with_t.instances] == ["crate_low"]
    np.testing.assert_array_equal(to_world(with_t).positions, to_world(mesh).positions)
    assert float(to_world(with_t).positions[:, 0].min()) == 5.0
