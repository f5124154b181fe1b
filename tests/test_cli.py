"""The command line: chaining, reports, exit codes, and bad input handled in one line."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner
from conftest import run_nmbake

from nmbake.analytic import quantise, wave_field
from nmbake.cli import cli
from nmbake.encoding import decode_normals
from nmbake.io.images import read_image, write_image


@pytest.fixture
def height_png(tmp_path):
    h, _, _, _ = wave_field(64, seed=1)
    return write_image(tmp_path / "h.png", quantise(h, 16)[..., None])


def invoke(*args):
    return CliRunner().invoke(cli, [str(a) for a in args], catch_exceptions=False)


def test_help_lists_commands_with_examples():
    res = invoke("--help")
    assert res.exit_code == 0
    assert "height2normal" in res.output and "Examples:" in res.output
    for name in cli.commands:
        sub = invoke(name, "--help")
        assert sub.exit_code == 0, name
        assert "Example" in sub.output, name


def test_height2normal_writes_a_normal_map(tmp_path, height_png):
    out = tmp_path / "n.png"
    res = invoke("height2normal", height_png, "-o", out, "--strength", "8")
    assert res.exit_code == 0, res.output
    px, info = read_image(out)
    assert info.bits == 16 and px.shape == (64, 64, 3)  # 16-bit input: 16-bit output
    n = decode_normals(px, bits=16)
    assert (n[..., 2] > 0).all()


def test_json_report_of_a_chain(tmp_path, height_png):
    a, b = tmp_path / "a.png", tmp_path / "b.exr"
    res = invoke("--json", "height2normal", height_png, "-o", a, "--bits", "8",
                 "height2normal", height_png, "--edges", "wrap", "-o", b, "--filter", "fft")
    assert res.exit_code == 0, res.output
    report = json.loads(res.output)
    steps = report["steps"]
    assert [s["step"] for s in steps] == ["height2normal", "height2normal"]
    assert steps[0]["bits"] == 8 and steps[0]["filter"] == "central4"
    assert steps[1]["filter"] == "fft" and steps[1]["edges"] == "wrap"
    assert read_image(a)[1].bits == 8
    exr, info = read_image(b)
    assert info.is_float and info.bits == 16  # half floats for integer input
    # the two files hold the same normals, to 8-bit precision
    na = decode_normals(read_image(a)[0], bits=8)
    nb = decode_normals(exr, bits=32)
    assert np.abs(na - nb)[4:-4, 4:-4].max() < 0.02


def test_options_may_follow_or_precede_the_argument(tmp_path, height_png):
    out1, out2 = tmp_path / "1.png", tmp_path / "2.png"
    assert invoke("height2normal", "-o", out1, height_png).exit_code == 0
    assert invoke("height2normal", height_png, "-o", out2).exit_code == 0
    assert out1.read_bytes() == out2.read_bytes()


def test_no_progress_bar_when_stdout_is_not_a_terminal(tmp_path, height_png):
    # CliRunner's stdout is not a tty: one summary line, no bar (on stdout or stderr)
    res = run_nmbake("height2normal", height_png, "-o", tmp_path / "n.png")
    assert res.returncode == 0
    assert len(res.stdout.strip().splitlines()) == 1 and res.stderr == ""
    assert "%" not in res.stdout


def test_quiet_prints_nothing(tmp_path, height_png):
    res = invoke("--quiet", "height2normal", height_png, "-o", tmp_path / "n.png")
    assert res.exit_code == 0 and res.output == ""


def test_alpha_modes(tmp_path):
    rgba = np.zeros((16, 16, 4), np.uint8)
    rgba[..., :3] = np.arange(16, dtype=np.uint8)[None, :, None] * 4
    rgba[..., 3] = 77
    src = write_image(tmp_path / "h.png", rgba)
    for mode, want in (("keep", 77), ("none", None)):
        out = tmp_path / f"{mode}.png"
        assert invoke("height2normal", src, "-o", out, "--alpha", mode).exit_code == 0
        px, _ = read_image(out)
        if want is None:
            assert px.shape[2] == 3
        else:
            assert px.shape[2] == 4 and (px[..., 3] == want).all()
    out = tmp_path / "height.png"
    assert invoke("height2normal", src, "-o", out, "--alpha", "height").exit_code == 0
    px, _ = read_image(out)
    assert (px[:, :, 3] == rgba[:, :, 0]).all()  # grey RGB: luma = the grey value


def test_compat_gimp_flat(tmp_path):
    src = write_image(tmp_path / "h.png", np.full((8, 8, 3), 90, np.uint8))
    out = tmp_path / "n.png"
    assert invoke("height2normal", src, "-o", out, "--compat", "gimp").exit_code == 0
    assert (read_image(out)[0] == [127, 127, 255]).all()


def _bad(kind, tmp_path):
    """Make a bad input of ``kind``; return (args, paths that must not appear)."""
    out = tmp_path / "n.png"
    h = tmp_path / "h.png"
    if kind == "missing":
        return ["height2normal", tmp_path / "none.png", "-o", out], [out]
    if kind == "empty":
        h.write_bytes(b"")
    elif kind == "text":
        h.write_text("this is a text file, not a PNG\n")
    elif kind == "truncated":
        rng = np.random.default_rng(0)
        good = write_image(tmp_path / "g.png", rng.integers(0, 255, (64, 64, 3)).astype(np.uint8))
        h.write_bytes(good.read_bytes()[:2000])
    elif kind == "one_texel":
        write_image(h, np.zeros((1, 1, 1), np.uint8))
    elif kind == "nan":
        h = tmp_path / "h.exr"
        px = np.zeros((8, 8, 1), np.float32)
        px[3, 4] = np.nan
        write_image(h, px)
    elif kind == "inf_tif":
        h = tmp_path / "h.tif"
        px = np.zeros((8, 8, 1), np.float32)
        px[0, 0] = np.inf
        write_image(h, px)
    elif kind == "bad_ext":
        write_image(h, np.zeros((4, 4, 1), np.uint8))
        out = tmp_path / "n.webq"
    elif kind == "png_float":
        write_image(h, np.zeros((4, 4, 1), np.uint8))
        return ["height2normal", h, "-o", out, "--bits", "32"], [out]
    elif kind == "fft_clamp":
        write_image(h, np.zeros((4, 4, 1), np.uint8))
        return ["height2normal", h, "-o", out, "--filter", "fft"], [out]
    elif kind == "overwrite_input":
        write_image(h, np.zeros((4, 4, 1), np.uint8))
        return ["height2normal", h, "-o", h], []
    return ["height2normal", h, "-o", out], [out]


BAD = ["missing", "empty", "text", "truncated", "one_texel", "nan", "inf_tif", "bad_ext",
       "png_float", "overwrite_input"]


@pytest.mark.parametrize("kind", BAD)
def test_bad_input_is_one_line_exit_3_and_no_output(tmp_path, kind):
    args, forbidden = _bad(kind, tmp_path)
    before = {p: p.read_bytes() for p in tmp_path.iterdir()}
    res = run_nmbake(*args)
    assert res.returncode == 3, (res.returncode, res.stderr)
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1, res.stderr
    assert lines[0].startswith("nmbake: error: ") and "Traceback" not in res.stderr
    for p in forbidden:
        assert not p.exists()
    after = {p: p.read_bytes() for p in tmp_path.iterdir()}
    assert after == before  # nothing written, nothing of the user's changed


def test_fft_without_wrap_is_a_usage_error_with_a_fix(tmp_path):
    args, _ = _bad("fft_clamp", tmp_path)
    res = run_nmbake(*args)
    assert res.returncode == 2 and "--edges wrap" in res.stderr


def test_error_names_the_file(tmp_path):
    args, _ = _bad("nan", tmp_path)
    res = run_nmbake(*args)
    assert "h.exr" in res.stderr and "NaN" in res.stderr and "row 3, column 4" in res.stderr


def test_debug_shows_the_traceback(tmp_path):
    args, _ = _bad("text", tmp_path)
    res = run_nmbake("--debug", *args)
    assert res.returncode == 3 and "Traceback" in res.stderr


def test_unknown_option_is_exit_2():
    res = run_nmbake("height2normal", "x.png", "-o", "y.png", "--no-such-flag")
    assert res.returncode == 2


def test_exit_after_compiled_kernels_keeps_output_and_status(tmp_path):
    # Once numba is loaded the CLI exits without the interpreter's teardown: the report on a
    # pipe, the written file and the exit status must be those of an ordinary exit.
    from nmbake.analytic import uv_sphere
    from nmbake.io.meshes import write_mesh
    from nmbake.mesh import make_mesh

    p, t, n, uv = uv_sphere(6, 12)
    src = write_mesh(tmp_path / "s.obj", make_mesh(p, t, normals=n, uvs=uv))
    out = tmp_path / "s.glb"
    done = run_nmbake("--json", "tangents", src, "-o", out)
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)  # complete: flushed before the exit
    assert report["steps"][0]["triangles"] == len(t) and out.stat().st_size > 0
    failed = run_nmbake("bake", "--high", tmp_path / "missing.ply", "--low", src, "-o",
                        tmp_path / "n.png", "--size", "32")
    assert failed.returncode == 3 and not (tmp_path / "n.png").exists()
    assert len(failed.stderr.strip().splitlines()) == 1 and "missing.ply" in failed.stderr
