"""A glTF document's scene: node transforms down the hierarchy, and names for what it shows.

The scene read is the document's ``scene`` (else scene 0; with no scenes, every root node).
Each node that shows a mesh gives one instance per triangle primitive of that mesh: the part,
its world matrix (the product of the local matrices from the root), and a name; a scene that
shows no mesh gives none (the reader marks the mesh ``unplaced``). Nodes must
form trees (glTF 2.0, 3.5.2): a cycle, a node reached twice, an index out of range or a
matrix that is not finite or (where a mesh is shown) singular is refused with its node.
"""

from __future__ import annotations

from collections import Counter
from typing import Any

import numpy as np
import numpy.typing as npt

from nmbake.errors import InputError

Matrix = npt.NDArray[np.float64]


def _numbers(node: dict[str, Any], key: str, size: int, default: list[float], where: str
             ) -> npt.NDArray[np.float64]:
    value = node.get(key, default)
    if not isinstance(value, list) or len(value) != size or \
            not all(isinstance(v, int | float) and not isinstance(v, bool) for v in value):
        raise InputError(f"{where}: '{key}' must be {size} numbers; fix the file")
    arr = np.array(value, dtype=np.float64)
    if not np.isfinite(arr).all():
        raise InputError(f"{where}: '{key}' is not finite; fix the node's transform")
    return arr


def local_matrix(node: dict[str, Any], where: str) -> Matrix:
    """The node's matrix: ``matrix`` (column-major) or ``T * R * S``."""
    if "matrix" in node:
        m = _numbers(node, "matrix", 16, [], where).reshape(4, 4).T
        if not np.array_equal(m[3], [0, 0, 0, 1]):
            raise InputError(f"{where}: the matrix is not affine (last row {m[3].tolist()}); "
                             "glTF node matrices are TRS, fix the node")
        return m
    t = _numbers(node, "translation", 3, [0.0, 0.0, 0.0], where)
    x, y, z, w = _numbers(node, "rotation", 4, [0.0, 0.0, 0.0, 1.0], where)
    s = _numbers(node, "scale", 3, [1.0, 1.0, 1.0], where)
    norm = np.sqrt(x * x + y * y + z * z + w * w)
    if not norm > 0:
        raise InputError(f"{where}: the rotation quaternion is zero; fix the node's rotation")
    x, y, z, w = x / norm, y / norm, z / norm, w / norm  # glTF requires unit quaternions
    r = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                  [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                  [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    m = np.eye(4)
    m[:3, :3] = r * s
    m[:3, 3] = t
    return m


def _index(value: Any, size: int, what: str, where: str) -> int:
    if not isinstance(value, int) or isinstance(value, bool) or not 0 <= value < size:
        raise InputError(f"{where}: {what} {value!r} is out of range (the file has {size}); "
                         "the file is corrupt")
    return value


def _roots(doc: dict[str, Any], name: str, n_nodes: int) -> list[int]:
    scenes = doc.get("scenes")
    if scenes:
        if not isinstance(scenes, list):
            raise InputError(f"{name}: 'scenes' is not a list; the file is corrupt")
        s = _index(doc.get("scene", 0), len(scenes), "scene", name)
        nodes = scenes[s].get("nodes", []) if isinstance(scenes[s], dict) else None
        if not isinstance(nodes, list):
            raise InputError(f"{name}: scene {s} has no node list; the file is corrupt")
        return [_index(i, n_nodes, "node", f"{name}: scene {s}") for i in nodes]
    children = {c for node in doc.get("nodes", []) if isinstance(node, dict)
                for c in node.get("children", []) if isinstance(c, int)}
    return [i for i in range(n_nodes) if i not in children]


def _check_trees(nodes: list[Any], name: str) -> None:
    """Refuse child indices out of range, a node with two parents and node cycles, among
    all of the document's nodes (a cycle makes its nodes no scene's roots)."""
    if not all(isinstance(n, dict) for n in nodes):
        raise InputError(f"{name}: 'nodes' is not a list of objects; the file is corrupt")
    parent = [-1] * len(nodes)
    for ni, node in enumerate(nodes):
        kids = node.get("children", [])
        if not isinstance(kids, list):
            raise InputError(f"{name}: node {ni}: 'children' is not a list; the file is corrupt")
        for c in kids:
            ci = _index(c, len(nodes), "child node", f"{name}: node {ni}")
            if parent[ci] != -1:
                raise InputError(f"{name}: node {ci} has two parents (nodes {parent[ci]} and "
                                 f"{ni}); glTF nodes form trees, re-export the file")
            parent[ci] = ni
    done = [False] * len(nodes)
    for start in range(len(nodes)):
        path: list[int] = []
        on_path: set[int] = set()
        ni = start
        while ni != -1 and not done[ni]:
            if ni in on_path:
                raise InputError(f"{name}: node {ni} is its own ancestor (a node cycle); the "
                                 "file is corrupt, re-export it")
            on_path.add(ni)
            path.append(ni)
            ni = parent[ni]
        for k in path:
            done[k] = True


def world_matrices(doc: dict[str, Any], name: str) -> list[tuple[int, Matrix]]:
    """``(node, world matrix)`` for every node of the scene, parents before children."""
    nodes = doc.get("nodes", [])
    if not isinstance(nodes, list):
        raise InputError(f"{name}: 'nodes' is not a list; the file is corrupt")
    _check_trees(nodes, name)
    state = [0] * len(nodes)  # 0 not seen, 1 on the path from the root, 2 done
    out: list[tuple[int, Matrix]] = []
    for root in _roots(doc, name, len(nodes)):
        stack: list[tuple[int, Matrix | None]] = [(root, np.eye(4))]
        while stack:
            ni, parent = stack.pop()
            if parent is None:  # leaving ni: its subtree is done
                state[ni] = 2
                continue
            where = f"{name}: node {ni}"
            if state[ni]:  # trees are checked: only a scene can list a node twice
                raise InputError(f"{where} is listed twice in the scene (or with its "
                                 "parent); glTF scenes list root nodes once, fix the file")
            state[ni] = 1
            with np.errstate(over="ignore", invalid="ignore"):  # checked where it is used
                world = parent @ local_matrix(nodes[ni], where)
            out.append((ni, world))
            stack.append((ni, None))
            for ci in reversed(nodes[ni].get("children", [])):
                stack.append((ci, world))
    return out


def scene_instances(doc: dict[str, Any], name: str, part_of: dict[tuple[int, int], int]
                    ) -> list[tuple[int, Matrix, int]]:
    """``(part, world matrix, node)`` for each primitive read (``part_of`` maps (mesh,
    primitive) to its part) that a node of the scene shows."""
    n_meshes = len(doc.get("meshes", []))
    rows: list[tuple[int, Matrix, int]] = []
    for ni, world in world_matrices(doc, name):
        node = doc["nodes"][ni]
        if "mesh" not in node:
            continue
        mi = _index(node["mesh"], n_meshes, "mesh", f"{name}: node {ni}")
        # a skinned mesh is placed by its joints, never by its node (glTF 2.0, 3.7.3.3)
        m = np.eye(4) if "skin" in node else world
        lin = m[:3, :3]
        with np.errstate(over="ignore", invalid="ignore"):
            ok = bool(np.isfinite(m).all()) and \
                abs(float(np.linalg.det(lin))) > 1e-12 * float(np.abs(lin).max()) ** 3
        if not ok:
            raise InputError(f"{name}: node {ni} places mesh {mi} with a singular or non-finite "
                             "matrix (a zero scale?); fix or remove the node")
        for pi in range(len(doc["meshes"][mi].get("primitives", []))):
            if (mi, pi) in part_of:
                rows.append((part_of[(mi, pi)], m, ni))
    return rows


def part_labels(doc: dict[str, Any], prims: list[tuple[int, int]]) -> list[str]:
    """A name per part: the mesh's name (else ``mesh<i>``), with ``/<primitive>`` added
    when the mesh has several primitives."""
    meshes = doc.get("meshes", [])
    out = []
    for mi, pi in prims:
        label = meshes[mi].get("name") or f"mesh{mi}"
        out.append(f"{label}/{pi}" if len(meshes[mi].get("primitives", [])) > 1 else label)
    return [str(x) for x in out]


def instance_labels(doc: dict[str, Any], rows: list[tuple[int, Matrix, int]],
                    parts: list[str]) -> list[str]:
    """A name per instance: the node's name (the object name a user sees in the DCC's
    outliner, which `bake --match name` pairs on: Blender names the node ``crate_low`` and the
    mesh ``Cube.001``), with ``/<primitive>`` added when its mesh has several primitives; an
    unnamed node takes the part's name. Names that still repeat become ``<node>/<part>``, then
    ``node<i>/<part>``."""
    nodes = doc.get("nodes", [])
    meshes = doc.get("meshes", [])

    def node_label(ni: int) -> str:
        return str(nodes[ni].get("name") or f"node{ni}")

    def first_name(part: int, ni: int) -> str:
        node_name = nodes[ni].get("name")
        if not node_name:
            return parts[part]
        prims = meshes[nodes[ni]["mesh"]].get("primitives", [])
        if len(prims) <= 1:
            return str(node_name)
        return f"{node_name}/{parts[part].rsplit('/', 1)[-1]}"

    names = [first_name(part, ni) for part, _, ni in rows]
    for level in (1, 2):
        dup = Counter(names)
        for k, (part, _, ni) in enumerate(rows):
            if dup[names[k]] > 1:
                names[k] = (f"{node_label(ni)}/{parts[part]}" if level == 1
                            else f"node{ni}/{parts[part]}")
    return names
