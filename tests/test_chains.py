"""Chains checked before they run, and what a failed chain reports."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from conftest import run_nmbake

from nmbake.analytic import uv_sphere
from nmbake.cli import COMMAND_MODULES, cli
from nmbake.errors import InputError, OptionError
from nmbake.io.images import write_image
from nmbake.io.meshes import write_mesh
from nmbake.mesh import make_mesh
from nmbake.pipeline import Asset, ChainError, ChainStep, check_chain, run_chain


def invoke(*args: object):
    return CliRunner().invoke(cli, [str(a) for a in args], catch_exceptions=False)


@pytest.fixture
def files(tmp_path: Path) -> dict[str, Path]:
    rng = np.random.default_rng(2)
    h = write_image(tmp_path / "h.png", rng.integers(0, 256, (16, 16, 1), np.uint8))
    p, t, n, uv = uv_sphere(4, 8)
    mesh = write_mesh(tmp_path / "m.obj", make_mesh(p, t, normals=n, uvs=uv))
    (tmp_path / "folder").mkdir()
    return {"h": h, "mesh": mesh, "dir": tmp_path / "folder", "root": tmp_path}


def names(folder: Path) -> set[str]:
    return {p.name for p in folder.iterdir()}


def one_error_line(res) -> str:
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1, res.stderr
    assert lines[0].startswith("nmbake: error: ") and "Usage:" not in res.stderr
    return lines[0]


@pytest.mark.parametrize("chain, step, missing", [
    (["height2normal", "{h}", "-o", "{root}/n.png", "tangents", "-o", "{root}/x.glb"],
     "tangents", "mesh"),
    (["height2normal", "{h}", "-o", "{root}/n.png", "unwrap", "-o", "{root}/u.obj"],
     "unwrap", "mesh"),
    (["validate"], "validate", "normal map"),
    (["tangents", "{mesh}", "-o", "{root}/x.glb", "validate"], "validate", "normal map"),
    (["height2normal", "{h}", "-o", "{root}/n.png", "preview", "-o", "{root}/p.png",
      "--chain-mesh"], "preview", "mesh"),
    (["height2normal", "{h}", "-o", "{root}/n.png", "bake", "--high", "{mesh}", "-o",
      "{root}/b.png"], "bake", "mesh"),
])
def test_a_chain_that_cannot_run_is_refused_before_any_step(files, chain, step, missing):
    before = names(files["root"])
    res = invoke("--json", *[w.format(**files) for w in chain])
    assert res.exit_code == 3
    line = one_error_line(res)
    assert f"{step}: no {missing}" in line
    assert names(files["root"]) == before  # nothing was written, not even the first step's
    report = json.loads(res.stdout)
    assert report["steps"] == [] and report["written"] == []
    assert report["error"]["step"] == step and report["error"]["exit_code"] == 3
    assert report["error"]["index"] == [w for w in chain if w in COMMAND_MODULES].index(step)


def test_what_an_earlier_step_makes_satisfies_a_later_one(files):
    root = files["root"]
    res = invoke("height2normal", files["h"], "-o", root / "n.png", "validate")
    assert res.exit_code in (0, 1), res.output  # validate ran on the chain's map
    res = invoke("--json", "tangents", files["mesh"], "tangents", "-o", root / "x.glb")
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout)["written"] == [str(root / "x.glb")]
    # a file that an earlier step writes may be read by a later one
    res = invoke("height2normal", files["h"], "-o", root / "m.png", "validate", root / "m.png")
    assert res.exit_code in (0, 1), res.output


def test_a_missing_input_later_in_the_chain_runs_nothing(files):
    root = files["root"]
    before = names(root)
    res = invoke("height2normal", files["h"], "-o", root / "n.png", "height2normal",
                 root / "absent.png", "-o", root / "m.png")
    assert res.exit_code == 3 and "absent.png: no such file" in one_error_line(res)
    assert names(root) == before


@pytest.mark.parametrize("args", [
    ["height2normal", "{dir}", "-o", "{root}/n.png"],
    ["height2normal", "{h}", "-o", "{dir}"],
    ["tangents", "{dir}", "-o", "{root}/x.glb"],
    ["tangents", "{mesh}", "-o", "{dir}"],
    ["validate", "{dir}"],
    ["bake", "--high", "{dir}", "--low", "{mesh}", "-o", "{root}/b.png"],
    ["height2normal", "{h}", "-o", "{root}/n.png", "preview", "-o", "{dir}"],
    ["batch", "{dir}"],
])
def test_a_folder_where_a_file_belongs_is_one_line_exit_3(files, args):
    words = [w.format(**files) for w in args]
    before = names(files["root"])
    res = run_nmbake(*words)  # the real command line: exit code and all of stderr
    assert res.returncode == 3, res.stderr
    line = one_error_line(res)
    assert "folder" in line and str(files["dir"]) in line
    assert names(files["root"]) == before


def test_output_in_a_missing_folder_runs_nothing(files):
    root = files["root"]
    res = invoke("height2normal", files["h"], "-o", root / "n.png", "height2normal",
                 files["h"], "-o", root / "nope" / "m.png")
    assert res.exit_code == 3 and "does not exist" in one_error_line(res)
    assert not (root / "n.png").exists()


def test_json_when_a_step_fails_reports_what_ran(files):
    root = files["root"]
    bad = root / "bad.png"
    bad.write_text("not an image\n")
    res = invoke("--json", "height2normal", files["h"], "-o", root / "a.png", "--bits", "16",
                 "height2normal", bad, "-o", root / "b.png")
    assert res.exit_code == 3
    line = one_error_line(res)
    report = json.loads(res.stdout)
    assert [s["step"] for s in report["steps"]] == ["height2normal"]
    assert report["steps"][0]["output"] == str(root / "a.png") and report["steps"][0]["bits"] == 16
    assert report["written"] == [str(root / "a.png")] and (root / "a.png").is_file()
    err = report["error"]
    assert err == {"step": "height2normal", "index": 1, "exit_code": 3,
                   "message": line.removeprefix("nmbake: error: ")}
    assert "bad.png" in err["message"] and not (root / "b.png").exists()


def test_json_error_keeps_a_usage_errors_code(files):
    res = invoke("--json", "height2normal", files["h"], "-o", files["root"] / "n.png",
                 "--filter", "fft")  # fft needs --edges wrap: an OptionError, exit 2
    assert res.exit_code == 2
    assert json.loads(res.stdout)["error"]["exit_code"] == 2


def test_run_chain_names_the_failing_step():
    def ok(a: Asset) -> Asset:
        return a.with_report({"step": "ok"})

    def boom(a: Asset) -> Asset:
        raise OptionError("bad options")

    with pytest.raises(ChainError) as info:
        run_chain([ok, ChainStep(run=boom, name="boom")])
    err = info.value
    assert (err.step, err.index, err.exit_code) == ("boom", 1, 2)
    assert isinstance(err.cause, OptionError) and str(err) == "bad options"
    assert [r["step"] for r in err.asset.reports] == ["ok"]


def test_check_chain_uses_what_the_start_asset_holds():
    step = ChainStep(run=lambda a: a, name="needy", needs=frozenset({"map"}))
    with pytest.raises(ChainError) as info:
        check_chain([step])
    assert isinstance(info.value.cause, InputError) and "needy: no normal map" in str(info.value)
    from nmbake.pipeline import NormalMap

    start = Asset(normal_map=NormalMap(pixels=np.zeros((1, 1, 3), np.uint8), bits=8))
    check_chain([step], start)  # does not raise
    maker = ChainStep(run=lambda a: a, name="maker", makes=frozenset({"map"}))
    check_chain([maker, step])
    with pytest.raises(ChainError):
        check_chain([step, maker])  # made too late


def test_encode_makes_the_map_a_later_validate_checks(files: dict[str, Path]) -> None:
    # encode declares that it makes a map: validate after it checks the texture it wrote
    root = files["root"]
    res = invoke("--json", "height2normal", files["h"], "-o", root / "n.png", "--strength", "4",
                 "encode", "-o", root / "n.dds", "validate")
    assert res.exit_code in (0, 1), res.output
    steps = json.loads(res.output)["steps"]
    assert [s["step"] for s in steps] == ["height2normal", "encode", "validate"]
    assert Path(steps[2]["input"]).name == "n.dds" and steps[2]["texture"]["format"] == "bc5"


def test_chain_io_names_each_commands_own_parameters_and_every_file_it_takes():
    """CHAIN_IO repeats parameter names the commands define: a renamed or added file parameter
    would silently drop out of the chain's check, so the two are compared here."""
    import click

    from nmbake.cli import CHAIN_IO

    ctx = click.Context(cli)
    for name, io in CHAIN_IO.items():
        cmd = cli.get_command(ctx, name)
        assert cmd is not None, name
        params = {p.name for p in cmd.params}
        named = ({arg for _, arg in io.needs if arg} | {arg for _, arg in io.only_if}
                 | set(io.reads) | set(io.writes))
        assert named <= params, (name, named - params)
        files = {p.name for p in cmd.params if isinstance(p.type, click.Path)}
        assert files == set(io.reads) | set(io.writes), name


def test_a_chain_never_writes_over_a_file_one_of_its_steps_reads(files):
    h, root = files["h"], files["root"]
    before = h.read_bytes()
    # validate's heat map over height2normal's input: refused before any step runs
    res = run_nmbake("height2normal", h, "-o", root / "n.png", "validate", "--heatmap", h)
    assert res.returncode == 3, res.stderr
    assert "is also an input" in res.stderr and h.read_bytes() == before
    assert not (root / "n.png").exists()
    # a file an earlier step writes may be written again by a later one that does not read it
    step = ChainStep(run=lambda a: a, name="x", writes=(root / "n.png",))
    check_chain([ChainStep(run=lambda a: a, name="w", writes=(root / "n.png",)), step])


def _run_alone(command: str):
    """The step of ``command`` run on an empty asset, without the chain's check."""
    from nmbake.cli.preview import _mesh
    from nmbake.cli.tangents import run_tangents
    from nmbake.cli.unwrap import DEFAULTS, run_unwrap
    from nmbake.tangents import DEFAULT_METHOD

    return {"tangents": lambda: run_tangents(Asset(), None, None, method=DEFAULT_METHOD),
            "unwrap": lambda: run_unwrap(Asset(), None, None, DEFAULTS),
            "preview": lambda: _mesh(Asset(), None, True)}[command]()


@pytest.mark.parametrize("command, params", [
    ("tangents", {"mesh": None, "output": None}),
    ("unwrap", {"mesh": None, "output": None}),
    ("preview", {"normalmap": "{h}", "chain_mesh": True, "output": "{root}/p.png"}),
])
def test_a_step_run_alone_words_its_missing_input_as_the_chains_check(files, command, params):
    """One wording, from CHAIN_IO's hints: the step's own error is the check's, less the note
    that nothing ran."""
    from nmbake.cli import CHAIN_IO

    params = {k: v.format(**files) if isinstance(v, str) else v for k, v in params.items()}
    with pytest.raises(ChainError) as checked:
        check_chain([CHAIN_IO[command].step(lambda a: a, command, params)])
    with pytest.raises(InputError) as alone:
        _run_alone(command)
    assert str(checked.value) == f"{alone.value} (nothing was run)"
    assert dict(CHAIN_IO[command].hints)["mesh"] in str(alone.value)  # it says how to give one
