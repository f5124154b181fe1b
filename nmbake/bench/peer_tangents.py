"""Benchmark ``nmbake tangents`` on a UV sphere GLB against ``gltf-transform tangents``.

Usage: ``python -m nmbake.bench.peer_tangents [--triangles 1000000] [--gltf-transform PATH]``

Builds a UV sphere (seam column duplicated, pole fans, so no degenerate triangles) with about
the requested number of triangles, writes it as GLB with nmbake's writer, then times, in one
run: the computation alone (``nmbake.tangents.compute_tangents``), ``nmbake tangents in.glb -o
out.glb`` end to end (a fresh process), and ``gltf-transform tangents in.glb out.glb`` where
that tool is installed (npm ``@gltf-transform/cli``; skipped otherwise). Peak memory is the
maximum resident set size of the first nmbake child process (``resource.getrusage``).
Each figure is the best of ``--repeat`` runs.
"""

from __future__ import annotations

import argparse
import math
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def uv_sphere(triangles: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Positions, normals, uvs (v up) and triangles of a unit UV sphere with ~``triangles``."""
    cols = max(3, int(round(math.sqrt(triangles))))
    rows = max(3, triangles // (2 * cols) + 1)  # latitude bands
    theta = np.linspace(0.0, math.pi, rows + 1)[1:-1]  # ring latitudes (no poles)
    phi = np.linspace(0.0, 2 * math.pi, cols + 1)
    th, ph = np.meshgrid(theta, phi, indexing="ij")  # (rows-1, cols+1)
    ring = np.stack([np.sin(th) * np.cos(ph), np.cos(th), -np.sin(th) * np.sin(ph)], -1)
    uv_ring = np.stack([ph / (2 * math.pi), 1 - th / math.pi], -1)
    pc = (np.arange(cols) + 0.5) / cols
    top = np.zeros((cols, 3))
    top[:, 1] = 1
    bot = -top
    pos = np.concatenate([ring.reshape(-1, 3), top, bot])
    uv = np.concatenate([uv_ring.reshape(-1, 2), np.stack([pc, np.ones(cols)], 1),
                         np.stack([pc, np.zeros(cols)], 1)])
    w = cols + 1
    i, j = np.meshgrid(np.arange(rows - 2), np.arange(cols), indexing="ij")
    a = i * w + j
    b = a + 1
    c = a + w
    d = c + 1
    quads = np.concatenate([np.stack([a, c, b], -1).reshape(-1, 3),
                            np.stack([b, c, d], -1).reshape(-1, 3)])
    nring = (rows - 1) * w
    jj = np.arange(cols)
    top_t = np.stack([nring + jj, jj, jj + 1], 1)
    last = (rows - 2) * w
    bot_t = np.stack([nring + cols + jj, last + jj + 1, last + jj], 1)
    tri = np.concatenate([top_t, quads, bot_t]).astype(np.int64)
    return pos.astype(np.float32), pos.astype(np.float32), uv.astype(np.float32), tri


def timed(cmd: list[str]) -> tuple[float, float, str]:
    """Wall seconds, peak RSS of the child in MB, and its output tail."""
    t0 = time.perf_counter()
    before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    proc = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    if proc.returncode:
        raise SystemExit(f"{' '.join(cmd)} failed: {proc.stderr.strip()}")
    return wall, max(peak, before) / 1024, (proc.stdout + proc.stderr)[-300:]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--triangles", type=int, default=1_000_000)
    ap.add_argument("--gltf-transform", default=shutil.which("gltf-transform"))
    ap.add_argument("--repeat", type=int, default=3, help="runs of each measurement (best)")
    args = ap.parse_args()

    from nmbake.io.meshes import write_mesh
    from nmbake.mesh import make_mesh
    from nmbake.tangents import compute_tangents

    pos, nrm, uv, tri = uv_sphere(args.triangles)
    print(f"UV sphere: {len(pos)} vertices, {len(tri)} triangles")
    times = []
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        _, _, _, rep = compute_tangents(pos, nrm, uv, tri)
        times.append(time.perf_counter() - t0)
    per_m = min(times) / (len(tri) / 1e6)
    print(f"computation alone (best of {args.repeat}): {min(times):.3f} s "
          f"= {per_m:.3f} s per 1M triangles (target <= 1.3); fallbacks {rep['fallback_frames']}")
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp) / "sphere.glb"
        write_mesh(src, make_mesh(pos, tri, normals=nrm, uvs=uv))
        exe = [sys.executable, "-m", "nmbake.cli"] if not shutil.which("nmbake") else ["nmbake"]
        runs = [timed([*exe, "tangents", str(src), "-o", str(Path(tmp) / "n.glb")])
                for _ in range(args.repeat)]
        wall = min(r[0] for r in runs)
        peak = runs[0][1]  # the first child: nmbake alone
        print(f"nmbake tangents end to end (best of {args.repeat}): {wall:.3f} s, "
              f"peak RSS {peak:.0f} MB (target < 2048)")
        if args.gltf_transform:
            env_note = os.path.basename(args.gltf_transform)
            gw = min(timed([args.gltf_transform, "tangents", str(src),
                            str(Path(tmp) / "g.glb")])[0] for _ in range(args.repeat))
            print(f"{env_note} tangents (best of {args.repeat}): {gw:.3f} s")
            print(f"speed-up end to end: {gw / wall:.2f}x (target >= 5)")
        else:
            print("gltf-transform not found: comparison skipped")


if __name__ == "__main__":
    main()
