"""Benchmark nmbake's OBJ reader against trimesh's OBJ loader, in one run.

Usage: ``python -m nmbake.bench.peer_read [MESH.obj ...] [--make 1000000 [--keep DIR]]
[--repeat 3]``

Without files, ``--make N`` writes a displaced UV sphere of about N triangles as an exporter
writes one (quads, ``v``/``vt``/``vn`` with their own indices, ``%.6f`` positions and uvs,
``%.4f`` normals, as Blender does) to a temporary folder (or ``--keep DIR``). For each file it
times, each the best of ``--repeat`` runs in this process (numba loaded and kernels compiled
by one warm-up read of a small file first): the parse alone (``nmbake.io.obj._parse``: bytes to
arrays), ``nmbake.io.meshes.read_mesh`` (the whole read: file, parse, vertex welding,
triangulation, the checked ``Mesh``), and ``trimesh.load(path, process=False)`` where trimesh is
installed. It prints wall and CPU seconds and MB/s of the file's size: on a machine shared
with other work, the CPU figures are the steadier ones.
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np


def write_sphere(path: Path, triangles: int) -> None:
    """A displaced UV sphere of about ``triangles`` (as quads, no pole fans) as OBJ."""
    cols = max(4, int(round(math.sqrt(triangles))))
    rows = max(3, triangles // (2 * cols) + 2)
    th = np.linspace(0.0, math.pi, rows + 1)[1:-1]
    ph = np.linspace(0.0, 2 * math.pi, cols + 1)
    t, p = np.meshgrid(th, ph[:-1], indexing="ij")
    r = 1 + 0.01 * np.random.default_rng(0).standard_normal(t.shape)
    pos = np.stack([r * np.sin(t) * np.cos(p), r * np.sin(t) * np.sin(p), r * np.cos(t)], -1)
    pos = pos.reshape(-1, 3)
    nrm = pos / np.linalg.norm(pos, axis=1, keepdims=True)
    uv = np.stack([np.tile(ph / (2 * math.pi), len(th)), np.repeat(1 - th / math.pi, cols + 1)],
                  -1)
    i, j = (a.ravel() for a in np.meshgrid(np.arange(len(th) - 1), np.arange(cols),
                                           indexing="ij"))
    vq = np.stack([i * cols + j, (i + 1) * cols + j, (i + 1) * cols + (j + 1) % cols,
                   i * cols + (j + 1) % cols], 1) + 1
    tq = np.stack([i * (cols + 1) + j, (i + 1) * (cols + 1) + j, (i + 1) * (cols + 1) + j + 1,
                   i * (cols + 1) + j + 1], 1) + 1
    corner = np.stack([vq, tq, vq], -1).reshape(len(vq), -1)
    with open(path, "w") as fh:
        fh.write("# displaced sphere written by nmbake.bench.peer_read\no sphere\n")
        for key, rows, fmt in (("v", pos, "{:.6f}"), ("vt", uv, "{:.6f}"), ("vn", nrm, "{:.4f}")):
            line = key + (" " + fmt) * rows.shape[1] + "\n"
            fh.write("".join(line.format(*q) for q in rows.tolist()))
        fh.write("s 1\n")
        face = "f" + " {}/{}/{}" * 4 + "\n"
        fh.write("".join(face.format(*c) for c in corner.tolist()))


def best(fn: Callable[[], Any], repeat: int) -> tuple[float, float]:
    """The least wall and CPU seconds of ``repeat`` calls."""
    wall, cpu = [], []
    for _ in range(repeat):
        w0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - w0)
        cpu.append(time.process_time() - c0)
    return min(wall), min(cpu)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("files", nargs="*", type=Path)
    ap.add_argument("--make", type=int, default=1_000_000, help="triangles of the made sphere")
    ap.add_argument("--keep", type=Path, help="folder for the made sphere (default: temporary)")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()

    from nmbake.io.meshes import read_mesh
    from nmbake.io.obj import _parse

    with tempfile.TemporaryDirectory() as tmp:
        files = list(args.files)
        if not files:
            folder = args.keep or Path(tmp)
            folder.mkdir(parents=True, exist_ok=True)
            files = [folder / f"sphere_{args.make}.obj"]
            write_sphere(files[0], args.make)
        warm = Path(tmp) / "warm.obj"
        warm.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvn 0 0 1\nf 1/1/1 2/1/1 3/1/1\n")
        read_mesh(warm)  # numba's start-up and the kernels' first load are not the parser's
        try:
            import trimesh
        except ImportError:
            trimesh = None
        for path in files:
            size = path.stat().st_size
            mesh = read_mesh(path)
            print(f"{path.name}: {size / 1e6:.1f} MB, {mesh.n_triangles} triangles")
            data = path.read_bytes()
            rows = [("nmbake parse", lambda p=path, d=data: _parse(d, str(p))),
                    ("nmbake read_mesh", lambda p=path: read_mesh(p))]
            if trimesh is not None:
                rows.append(("trimesh.load", lambda p=path: trimesh.load(p, process=False)))
            else:
                print("  trimesh is not installed: its row is left out")
            for label, fn in rows:
                wall, cpu = best(fn, args.repeat)
                print(f"  {label:17s} wall {wall:6.2f} s {size / wall / 1e6:6.0f} MB/s   "
                      f"cpu {cpu:6.2f} s {size / cpu / 1e6:6.0f} MB/s")
            del data


if __name__ == "__main__":
    main()
