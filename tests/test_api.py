"""The Python API at the package top: lazy, complete, and docs/api.md's script runs."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

import nmbake
from nmbake.cli import cli
from nmbake.errors import InputError, OptionError

ROOT = Path(__file__).resolve().parents[1]
API = ("read_mesh", "write_mesh", "read_image", "write_image", "height_to_normal",
       "compute_tangents", "unwrap", "bake", "validate_map")


def test_import_nmbake_loads_nothing_heavy():
    code = ("import sys, nmbake; heavy = {'numpy', 'click', 'OpenImageIO', 'numba', 'trimesh'};"
            "print(sorted(m for m in sys.modules if m in heavy or m.startswith('nmbake.')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


@pytest.mark.parametrize("name", API)
def test_every_api_function_is_at_the_top_and_documented(name):
    fn = getattr(nmbake, name)
    assert callable(fn) and name in nmbake.__all__ and name in dir(nmbake)
    doc = fn.__doc__ or ""
    assert ">>> " in doc, f"{name} has no example"


def test_bake_and_unwrap_stay_functions_after_their_modules_are_imported():
    import nmbake.bake  # noqa: F401 - the submodule of the same name
    import nmbake.unwrap  # noqa: F401
    from nmbake.bake import bake_normals

    assert callable(nmbake.bake) and not isinstance(nmbake.bake, type(sys))
    assert callable(nmbake.unwrap) and not isinstance(nmbake.unwrap, type(sys))
    assert sys.modules["nmbake.bake"].bake_normals is bake_normals


def test_unknown_attribute_and_option_are_errors():
    with pytest.raises(AttributeError):
        nmbake.no_such_function  # noqa: B018
    with pytest.raises(OptionError, match="strenght"):
        nmbake.height_to_normal(np.zeros((4, 4)), strenght=2.0)


def test_tangents_without_uvs_is_an_input_error():
    tri = nmbake.make_mesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])
    with pytest.raises(InputError, match="unwrap"):
        nmbake.compute_tangents(tri)


def test_height_to_normal_of_a_slope_is_the_analytic_normal():
    # h = a * col + b * row (rows downwards): n ∝ (-a, +b, 1) in the opengl convention
    a, b = 0.3, -0.2
    rows, cols = np.mgrid[0:16, 0:16]
    px, _ = nmbake.height_to_normal(a * cols + b * rows, bits=32, signed=True)
    want = np.array([-a, b, 1.0]) / np.linalg.norm([-a, b, 1.0])
    assert np.allclose(px[2:-2, 2:-2], want, atol=1e-6)


def test_validate_map_places_the_mesh_as_the_command_does():
    # A quad turned over by its glTF node: world normal -z, as the object-space map says.
    quad = nmbake.make_mesh([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], [[0, 1, 2], [0, 2, 3]],
                            uvs=[[0, 0], [1, 0], [1, 1], [0, 1]])
    turned = quad.replace(instances=((0, np.diag([1.0, -1.0, -1.0, 1.0]), "quad"),))
    world = np.full((16, 16, 3), (128, 128, 0), np.uint8)
    rep = nmbake.validate_map(world, mesh=turned, space="object")
    assert rep.passed and rep.check("mesh_normals").detail["median_deg"] < 1, rep.failed


@pytest.fixture
def samples_dir(tmp_path, monkeypatch):
    shutil.copytree(ROOT / "samples", tmp_path / "samples")
    monkeypatch.chdir(tmp_path)
    return tmp_path


def test_api_bake_matches_the_command(samples_dir):
    low = nmbake.read_mesh("samples/crate_low.obj")
    high = nmbake.read_mesh("samples/crate_high.ply")
    pixels, report = nmbake.bake(low, high, size=64)
    res = CliRunner().invoke(cli, [
        "bake", "--high", "samples/crate_high.ply", "--low", "samples/crate_low.obj",
        "-o", "n.png", "--size", "64"], catch_exceptions=False)
    assert res.exit_code == 0, res.output
    stored, info = nmbake.read_image("n.png")
    assert info.bits == 16 and pixels.dtype == np.uint16
    assert np.array_equal(stored[..., :3], pixels)
    assert report["texels_missed"] == 0 < report["texels_covered"]


def test_docs_api_worked_script_runs(samples_dir):
    text = (ROOT / "docs" / "api.md").read_text()
    scripts = re.findall(r"^```python\n(.*?)^```", text, flags=re.S | re.M)
    assert len(scripts) == 1
    proc = subprocess.run([sys.executable, "-c", scripts[0]], cwd=samples_dir,
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert "crate map: pass" in proc.stdout
    for name in ("crate_normal.png", "crate.glb", "rock_normal.png"):
        assert (samples_dir / name).stat().st_size > 0
    mesh = nmbake.read_mesh(samples_dir / "crate.glb")
    assert mesh.tangents is not None and mesh.tangents.shape == (mesh.n_vertices, 4)
    normals, info = nmbake.read_image(samples_dir / "crate_normal.png")
    assert normals.shape[:2] == (256, 256) and info.bits == 16


def test_api_names_stay_functions_after_their_submodules_are_imported() -> None:
    # nmbake.bake and nmbake.unwrap name both an API function and a submodule: importing the
    # submodule (as the CLI and the API itself do) must not replace the function on the package
    import importlib

    import nmbake

    for name in ("bake", "unwrap"):
        module = importlib.import_module(f"nmbake.{name}")
        assert callable(getattr(nmbake, name)) and not isinstance(getattr(nmbake, name),
                                                                  type(module))
    from nmbake.bake import BakeOptions  # the submodules stay importable by name
    from nmbake.unwrap import UnwrapOptions

    assert BakeOptions().width > 0 and UnwrapOptions().padding >= 0
