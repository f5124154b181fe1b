"""The peers of ``nmbake bench``: other tools measured in the same run, on the same inputs.

Each function returns ``{"rows": [...]}`` when its tool runs here, or ``{"rows": [],
"absent": "<tool> (<how to install it>)"}`` when it does not, so the chart can name it in a
note. Accuracy is measured as nmbake's is (the same analytic surfaces, the same truth); time
is the tool's whole command (a process that reads and writes files), beside nmbake's whole
command on the same file.
"""

from __future__ import annotations

import functools
import importlib.util
import shutil
import subprocess
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from nmbake.analytic import angle_deg, normals_from_gradients, quantise, wave_field
from nmbake.bench import best_time

# nvcompress's fixed strength: n = normalize(Gx, Gy, 1/16) with a kernel of gain 187/104
# (docs/compat-nvtt.md); it has no strength option.
NVTT_STRENGTH = 16 * 187 / 104


Peer = Callable[..., dict[str, Any]]


def _peer(tool: str) -> Callable[[Peer], Peer]:
    """A peer that fails here (an error exit, output nmbake cannot read) is reported as not
    measured, with why, rather than stopping the whole bench."""
    def wrap(fn: Peer) -> Peer:
        @functools.wraps(fn)
        def run(**kw: Any) -> dict[str, Any]:
            from nmbake.errors import NmbakeError

            try:
                return fn(**kw)
            except (RuntimeError, OSError, ValueError, NmbakeError) as exc:
                return {"rows": [], "absent": f"{tool} (failed here: {exc})"}
        return run
    return wrap


def _run(cmd: list[str]) -> None:
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode:
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-1:] or ["no output"]
        raise RuntimeError(f"{Path(cmd[0]).name} failed (exit {proc.returncode}): {tail[0]}")


def _read_rgb8(path: Path) -> np.ndarray:
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        raise RuntimeError(f"{path}: {oiio.geterror()}")
    try:
        return np.asarray(inp.read_image(format=oiio.UINT8))[..., :3]
    finally:
        inp.close()


@_peer("nvcompress")
def nvtt_accuracy(*, size: int, wavelengths: tuple[float, ...], depths: tuple[int, ...] = (8, 16)
                  ) -> dict[str, Any]:
    """``nvcompress -tonormal -rgb -nomips -repeat`` on h2n_accuracy's surfaces.

    nvcompress has no strength: the heights are scaled about 0.5 so that its fixed strength
    gives the slopes nmbake's filters are judged at (where that needs more than the 0..1
    range, the row is skipped). Its red is +dh/dcol and its map sits one texel up and left
    (docs/compat-nvtt.md): both are undone before the angle is taken, so what is left is its
    filter and its 8-bit truncating encoding. It reads the high byte of 16-bit heights.
    """
    exe = shutil.which("nvcompress")
    if exe is None:
        return {"rows": [], "absent": "nvcompress (apt-get install libnvtt-bin)"}
    from nmbake.io.images import write_image

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        src, dds = Path(tmp) / "h.png", Path(tmp) / "n.dds"
        for lam in wavelengths:
            h, dcol, drow, s = wave_field(size, min_wavelength=lam, slope=0.5, seed=int(lam))
            if s > NVTT_STRENGTH:
                continue
            truth = normals_from_gradients(s * dcol, s * drow)
            for bits in depths:
                write_image(src, quantise(0.5 + (h - 0.5) * (s / NVTT_STRENGTH), bits)[..., None])
                _run([exe, "-tonormal", "-rgb", "-nomips", "-repeat", str(src), str(dds)])
                n = _read_rgb8(dds).astype(np.float64) / 255 * 2 - 1
                n[..., 0] *= -1
                n = np.roll(n, (1, 1), axis=(0, 1))
                err = angle_deg(n / np.linalg.norm(n, axis=-1, keepdims=True), truth)
                rows.append({"filter": "nvcompress", "wavelength": lam, "input_bits": bits,
                             "rms_deg": float(np.sqrt((err**2).mean())),
                             "p99_deg": float(np.percentile(err, 99))})
    return {"rows": rows}


def _torus_glb(path: Path, quads: int) -> int:
    from nmbake.analytic import torus
    from nmbake.io.meshes import write_mesh
    from nmbake.mesh import make_mesh

    p, n, uv, tri, _, _ = torus(quads, quads // 2)
    write_mesh(path, make_mesh(p, tri, normals=n, uvs=uv))
    return len(tri)


def _torus_tangent_error(path: Path) -> np.ndarray:
    """Angles between a torus file's tangents and the exact dP/du (from each position: the
    torus of :func:`nmbake.analytic.torus` turns about z), off the u seam."""
    from nmbake.io.meshes import read_mesh

    m = read_mesh(path)
    if m.tangents is None or m.uvs is None:
        raise RuntimeError(f"{path.name}: no tangents written")
    theta = np.arctan2(m.positions[:, 1].astype(np.float64), m.positions[:, 0])
    dpdu = np.stack([-np.sin(theta), np.cos(theta), np.zeros_like(theta)], 1)
    t = m.tangents[:, :3].astype(np.float64)
    ang = np.degrees(np.arctan2(np.linalg.norm(np.cross(t, dpdu), axis=1), (t * dpdu).sum(1)))
    u = m.uvs[:, 0]
    return ang[(u > 0) & (u < 1)]


@_peer("gltf-transform tangents")
def gltf_transform_tangents(*, refinements: tuple[int, ...], time_quads: int, repeats: int,
                            nmbake_exe: list[str]) -> dict[str, Any]:
    """``gltf-transform tangents IN.glb OUT.glb`` (MikkTSpace in WebAssembly) on the torus of
    tan_accuracy: the angle to dP/du per refinement, and its whole command against
    ``nmbake tangents`` on the same GLB (seconds per million triangles)."""
    exe = shutil.which("gltf-transform")
    if exe is None:
        return {"rows": [], "absent": "gltf-transform (npm install -g @gltf-transform/cli)"}
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        big = d / "big.glb"
        tris = _torus_glb(big, time_quads)
        theirs = best_time(lambda: _run([exe, "tangents", str(big), str(d / "g.glb")]), repeats)
        ours = best_time(lambda: _run([*nmbake_exe, "tangents", str(big), "-o", str(d / "n.glb")]),
                     repeats)
        for n in refinements:
            src, out = d / f"t{n}.glb", d / f"t{n}_out.glb"
            ntri = _torus_glb(src, n)
            _run([exe, "tangents", str(src), str(out)])
            err = _torus_tangent_error(out)
            rows.append({"method": "gltf-transform", "quads_around": n, "triangles": ntri,
                         "rms_deg": float(np.sqrt((err**2).mean())), "max_deg": float(err.max()),
                         "seconds_per_mtri": theirs / (tris / 1e6)})
    return {"rows": rows, "time_triangles": tris,
            "nmbake_command_seconds_per_mtri": ours / (tris / 1e6),
            "peer_command_seconds_per_mtri": theirs / (tris / 1e6)}


@_peer("xatlas")
def xatlas_alone(*, quads: int, resolution: int, padding: int = 8) -> dict[str, Any]:
    """xatlas called directly (in this process, one call on the whole torus, its default chart
    options): time per million triangles and the same distortion measures as nmbake's rows."""
    if importlib.util.find_spec("xatlas") is None:
        return {"rows": [], "absent": "xatlas (pip install xatlas)"}
    import xatlas

    from nmbake.analytic import torus
    from nmbake.unwrap import distortion

    p, n, _, tri, _, _ = torus(quads, quads // 2)
    t0 = time.perf_counter()
    atlas = xatlas.Atlas()
    atlas.add_mesh(p.astype(np.float32), tri.astype(np.uint32), n.astype(np.float32))
    pack = xatlas.PackOptions()
    pack.resolution = resolution
    pack.padding = (padding + 1) // 2  # xatlas pads each chart: half the gap each side
    atlas.generate(xatlas.ChartOptions(), pack)
    vmap, ind, uv = atlas.get_mesh(0)
    secs = time.perf_counter() - t0
    # judged in texels of the atlas xatlas made (its UVs are normalised per axis, and it need
    # not be square), as nmbake's own rows are
    d = distortion(p[vmap], uv * np.array([atlas.width, atlas.height]), ind)
    return {"rows": [{"method": "xatlas", "triangles": len(tri), "charts": atlas.chart_count,
                      "seconds_per_mtri": secs / (len(tri) / 1e6), **d,
                      "atlas": [atlas.width, atlas.height]}]}


@_peer("gltf-transform unwrap")
def gltf_transform_unwrap(*, quads: int) -> dict[str, Any]:
    """``gltf-transform unwrap IN.glb OUT.glb`` (xatlas in WebAssembly, its defaults) on the
    torus without UVs: the whole command's time per million triangles and the distortion of
    the UVs as written (0..1 on both axes, for a square texture)."""
    exe = shutil.which("gltf-transform")
    if exe is None:
        return {"rows": [], "absent": "gltf-transform (npm install -g @gltf-transform/cli)"}
    from nmbake.analytic import torus
    from nmbake.io.meshes import read_mesh, write_mesh
    from nmbake.mesh import make_mesh
    from nmbake.unwrap import distortion

    p, n, _, tri, _, _ = torus(quads, quads // 2)
    with tempfile.TemporaryDirectory() as tmp:
        src, out = Path(tmp) / "in.glb", Path(tmp) / "out.glb"
        write_mesh(src, make_mesh(p, tri, normals=n))
        secs = best_time(lambda: _run([exe, "unwrap", str(src), str(out)]), 1)
        m = read_mesh(out)
    if m.uvs is None:
        raise RuntimeError("gltf-transform unwrap wrote no TEXCOORD_0")
    from nmbake.tangents import count_uv_charts

    return {"rows": [{"method": "gltf-transform", "triangles": len(tri),
                      "charts": count_uv_charts(m.positions, m.uvs, m.triangles),
                      "seconds_per_mtri": secs / (len(tri) / 1e6),
                      **distortion(m.positions, m.uvs, m.triangles)}]}


def blender_note(what: str) -> str:
    """The chart note for a Blender peer (``what``: "Cycles bake", "MikkTSpace tangents"),
    which ``nmbake bench`` does not run itself: bpy is 370 MB and slow to start."""
    if importlib.util.find_spec("bpy") is None:
        return f"Blender's {what} (pip install bpy): not installed here"
    return (f"Blender's {what}: measured by python -m nmbake.bench.peer_blender_bake, "
            "not in this run")


def as_fast(ours: float, theirs: float, peer: str) -> str:
    """A ratio of speeds said so that it cannot be misread: ``"nmbake is 2.20x as fast as
    nvcompress"``, or ``"... 0.45x as fast as nvcompress (it takes 2.20x as long)"``."""
    ratio = theirs / ours
    text = f"nmbake is {ratio:.2f}x as fast as {peer}"
    return text if ratio >= 1 else f"{text} (it takes {ours / theirs:.2f}x as long)"


def markdown_nvtt(res: dict[str, Any], keys: list[tuple[float, int]]) -> str:
    """The nvcompress row (the peer), or the note that it is absent."""
    peer = res.get("peers", {}).get("nvcompress") or {}
    if peer.get("absent"):
        return f"\nPeer not measured (absent here): {peer['absent']}.\n"
    rows = {(r["wavelength"], r["input_bits"]): r for r in peer.get("rows", [])}
    cells = [f"{rows[k]['rms_deg']:.3f} / {rows[k]['p99_deg']:.3f}" if k in rows else "-"
             for k in keys]
    return ("| nvcompress -tonormal (peer) | whole command | " + " | ".join(cells) + " |\n\n"
            "nvcompress has no strength option: its heights are scaled about 0.5 to the same "
            "slopes (\"-\" where that needs more than the 0..1 range); its one-texel shift and "
            "red sign are undone; its output is 8-bit and truncated, and it reads the high byte "
            "of 16-bit heights.\n")


def markdown_gltf_transform(res: dict[str, Any], ns: list[int]) -> list[str]:
    """gltf-transform's row (the peer) and both whole commands, or the note that it is absent."""
    peer = res.get("peers", {}).get("gltf_transform") or {}
    if peer.get("absent"):
        return ["", f"Peer not measured (absent here): {peer['absent']}."]
    if not peer.get("rows"):
        return []
    rows = {r["quads_around"]: r for r in peer["rows"]}
    ours, theirs = peer["nmbake_command_seconds_per_mtri"], peer["peer_command_seconds_per_mtri"]
    return [f"| gltf-transform tangents (peer), whole command | {theirs:.2f} | " + " | ".join(
        f"{rows[n]['rms_deg']:.3f} / {rows[n]['max_deg']:.3f}" if n in rows else "-"
        for n in ns) + " |", "",
        f"Whole commands on a {peer['time_triangles']}-triangle GLB (read, compute, write): "
        f"`nmbake tangents` {ours:.2f} s per M triangles, `gltf-transform tangents` "
        f"{theirs:.2f}: {as_fast(ours, theirs, 'gltf-transform')}."]


def markdown_unwrap_peers(res: dict[str, Any]) -> list[str]:
    """The unwrap table's peer rows (xatlas alone, gltf-transform), or notes where absent."""
    lines: list[str] = []
    for key, what in (("xatlas", "xatlas alone (peer), one call"),
                      ("gltf_transform", "gltf-transform unwrap (peer), whole command")):
        peer = res.get("peers", {}).get(key) or {}
        for r in peer.get("rows", []):
            atlas = f"{r['atlas'][0]} x {r['atlas'][1]}" if "atlas" in r else "-"
            worst = r["area_stretch_worst"]
            lines.append(f"| {what} | {r['triangles']} | 1 | {r['charts']} | "
                         f"{r['seconds_per_mtri']:.1f} | {r['area_stretch_mean']:.3f} / "
                         f"{'n/a' if worst is None else f'{worst:.3f}'} | "
                         f"{r['angle_distortion_mean']:.3f} | {atlas} | - |")
        if peer.get("absent"):
            lines.append(f"\nPeer not measured (absent here): {peer['absent']}.")
    return lines
