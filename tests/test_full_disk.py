"""A full disk, reproduced with a file-size limit: every writer fails in one line, exit 3.

The command runs in a child whose RLIMIT_FSIZE is a few hundred kB and which ignores SIGXFSZ,
so a write past the limit fails with EFBIG as a write to a full disk fails with ENOSPC: the
same code path (an OSError from write, close or fsync; a short write inside a C library).
"""

from __future__ import annotations

import json
import resource
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from nmbake import batch
from nmbake.analytic import uv_sphere
from nmbake.io.images import write_image
from nmbake.io.meshes import write_mesh
from nmbake.mesh import make_mesh

LIMIT = 500 * 1024
FORMATS = [(".png", "16"), (".tif", "16"), (".exr", "32"), (".tga", "8")]


def run_limited(*args: object, limit: int = LIMIT, cwd: Path | None = None
                ) -> subprocess.CompletedProcess[str]:
    """``nmbake ARGS`` with files limited to ``limit`` bytes (writes past it: EFBIG)."""

    def limit_files() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    return subprocess.run([sys.executable, "-m", "nmbake", *map(str, args)], cwd=cwd,
                          capture_output=True, text=True, timeout=300, preexec_fn=limit_files)


def assert_failed_cleanly(res: subprocess.CompletedProcess[str], output: Path,
                          before: set[str]) -> None:
    assert res.returncode == 3, (res.returncode, res.stderr)
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in res.stderr, res.stderr
    assert lines[0].startswith("nmbake: error: ") and output.name in lines[0]
    assert "free in" in lines[0]  # names the free space of the folder
    assert not output.exists()
    assert {p.name for p in output.parent.iterdir()} == before  # no temporary file left


@pytest.fixture(scope="module")
def noise_height(tmp_path_factory: pytest.TempPathFactory) -> Path:
    # 16-bit noise compresses to nothing: every format's output is well over LIMIT
    rng = np.random.default_rng(5)
    folder = tmp_path_factory.mktemp("height")
    return write_image(folder / "h.png", rng.integers(0, 65536, (512, 512, 1), np.uint16))


@pytest.fixture(scope="module")
def big_mesh(tmp_path_factory: pytest.TempPathFactory) -> Path:
    p, t, n, uv = uv_sphere(80, 160)  # 13k vertices, 25k triangles: every format > LIMIT
    folder = tmp_path_factory.mktemp("mesh")
    return write_mesh(folder / "s.glb", make_mesh(p, t, normals=n, uvs=uv))


@pytest.mark.parametrize("ext, bits", FORMATS)
def test_image_writers_under_a_size_limit(tmp_path, noise_height, ext, bits):
    out = tmp_path / f"n{ext}"
    res = run_limited("height2normal", noise_height, "-o", out, "--bits", bits,
                      "--strength", "50")
    assert_failed_cleanly(res, out, set())


@pytest.mark.parametrize("ext", [".dds", ".ktx2"])
def test_texture_writers_under_a_size_limit(tmp_path, noise_height, ext):
    out = tmp_path / f"n{ext}"  # rgba8 with mips: 1.4 MB, well over LIMIT
    res = run_limited("height2normal", noise_height, "-o", out, "--format", "rgba8",
                      "--strength", "50")
    assert_failed_cleanly(res, out, set())


@pytest.mark.parametrize("ext, bits", FORMATS)
def test_image_writers_within_the_limit_still_write(tmp_path, noise_height, ext, bits):
    # the same command with room to spare succeeds: the limit is what fails the others, not
    # an error a writer reports for a good file (libtiff's empty Exif block did)
    out = tmp_path / f"n{ext}"
    res = run_limited("height2normal", noise_height, "-o", out, "--bits", bits,
                      "--strength", "50", limit=64 * 1024 * 1024)
    assert res.returncode == 0, res.stderr
    assert out.stat().st_size > LIMIT and res.stderr == ""


@pytest.mark.parametrize("command, ext", [("tangents", ".glb"), ("tangents", ".gltf"),
                                          ("tangents", ".npz"), ("unwrap", ".obj"),
                                          ("unwrap", ".ply")])
def test_mesh_writers_under_a_size_limit(tmp_path, big_mesh, command, ext):
    out = tmp_path / f"x{ext}"
    res = run_limited(command, big_mesh, "-o", out)
    assert_failed_cleanly(res, out, set())


def _small_heights(folder: Path, count: int) -> None:
    rng = np.random.default_rng(count)
    for i in range(count):
        write_image(folder / f"t{i:02d}_h.png", rng.integers(0, 256, (4, 4, 1), np.uint8))


def test_batch_counts_a_job_whose_write_fails_as_failed(tmp_path):
    _small_heights(tmp_path, 2)
    rng = np.random.default_rng(1)
    write_image(tmp_path / "big_h.png", rng.integers(0, 65536, (64, 64, 1), np.uint16))
    res = run_limited("--json", "batch", "--jobs", "1", "--glob", "*_h.png", "--",
                      "height2normal", "{path}", "-o", "{stem}_n.png", "--strength", "50",
                      limit=4096, cwd=tmp_path)
    assert res.returncode == 3, res.stderr
    summary = json.loads(res.stdout)["steps"][0]
    status = {r["name"]: r for r in summary["results"]}
    assert status["big_h.png"]["status"] == "failed"
    assert "big_h_n.png" in status["big_h.png"]["reason"]
    assert [status[f"t{i:02d}_h.png"]["status"] for i in range(2)] == ["done", "done"]
    assert not (tmp_path / "big_h_n.png").exists()
    state = json.loads((tmp_path / batch.STATE_NAME).read_text())["outputs"]
    assert set(state) == {"t00_h_n.png", "t01_h_n.png"}  # the failed job is not recorded
    assert not [p for p in tmp_path.iterdir() if ".tmp" in p.name]


def test_batch_state_that_cannot_be_written_is_one_line(tmp_path):
    # 40 tiny outputs fit under the limit; the state file naming all 40 does not
    _small_heights(tmp_path, 40)
    res = run_limited("batch", "--jobs", "2", "--glob", "*_h.png", "--", "height2normal",
                      "{path}", "-o", "{stem}_n.png", limit=2048, cwd=tmp_path)
    assert res.returncode == 3, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in res.stderr, res.stderr
    assert batch.STATE_NAME in lines[0] and "free in" in lines[0]
    assert len(list(tmp_path.glob("*_n.png"))) == 40  # the jobs themselves were done
    assert not (tmp_path / batch.STATE_NAME).exists()  # no state rather than a broken one
    assert not [p for p in tmp_path.iterdir() if ".tmp" in p.name]
