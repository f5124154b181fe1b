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
    # The CLI exits without the interpreter's teardown: the report on a pipe, the written file
    # and the exit status must be those of an ordinary exit (with numba loaded and without).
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
    h = tmp_path / "h.png"
    write_image(h, np.full((8, 8, 1), 128, np.uint8))
    done = run_nmbake("--json", "height2normal", h, "-o", tmp_path / "n.png")
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["steps"][0]["size"] == [8, 8]


def test_help_and_the_tangents_options_do_not_start_numba():
    """The tangents options come from the core (nmbake.tangents), which imports its compiled
    kernels, and with them numba (0.15 s or more), only when a function runs them."""
    import subprocess
    import sys

    import nmbake.cli.tangents as cli_tangents
    import nmbake.tangents as core

    assert cli_tangents.METHODS is core.METHODS
    code = ("import sys\nfrom nmbake.cli import cli\n"
            "cli([sys.argv[1], '--help'], prog_name='nmbake', standalone_mode=False)\n"
            "sys.stderr.write(str('numba' in sys.modules))")
    for command in ("tangents", "bake"):
        res = subprocess.run([sys.executable, "-c", code, command], capture_output=True,
                             text=True, timeout=120)
        assert res.stderr.endswith("False"), (command, res.stderr)
        assert "--method" in res.stdout or "--high" in res.stdout, res.stdout


# --- standard input and output -------------------------------------------------------------


def run_bytes(*args, stdin: bytes = b""):
    """The real command line with binary standard input and output."""
    import subprocess
    import sys

    return subprocess.run([sys.executable, "-m", "nmbake", *map(str, args)], input=stdin,
                          capture_output=True, timeout=300)


def test_height2normal_reads_stdin_and_writes_stdout(tmp_path, height_png):
    piped = run_bytes("height2normal", "-", "-o", "-", "--strength", "4",
                      stdin=height_png.read_bytes())
    assert piped.returncode == 0, piped.stderr
    out = tmp_path / "n.png"
    assert invoke("height2normal", height_png, "-o", out, "--strength", "4").exit_code == 0
    assert piped.stdout == out.read_bytes()  # the same file, and nothing else on stdout
    assert b"height2normal: - -> -" in piped.stderr  # the summary moved to stderr


def test_stdout_format_by_name(tmp_path, height_png):
    piped = run_bytes("height2normal", height_png, "-o", "exr:-")
    assert piped.returncode == 0, piped.stderr
    assert piped.stdout[:4] == b"\x76\x2f\x31\x01"  # OpenEXR's magic number
    back = tmp_path / "back.exr"
    back.write_bytes(piped.stdout)
    assert read_image(back)[1].is_float


def test_tangents_reads_stdin_and_writes_glb_to_stdout(tmp_path):
    from nmbake.analytic import uv_sphere
    from nmbake.io.meshes import write_mesh
    from nmbake.mesh import make_mesh

    p, t, n, uv = uv_sphere(6, 12)
    # named stdin.obj: a mesh read from standard input is named "stdin" in the glTF
    src = write_mesh(tmp_path / "stdin.obj", make_mesh(p, t, normals=n, uvs=uv))
    piped = run_bytes("tangents", "-", "-o", "-", stdin=src.read_bytes())
    assert piped.returncode == 0, piped.stderr
    out = tmp_path / "x.glb"
    assert invoke("tangents", src, "-o", out).exit_code == 0
    assert piped.stdout == out.read_bytes()
    as_gltf = run_bytes("tangents", out, "-o", "gltf:-")
    doc = json.loads(as_gltf.stdout)
    assert "TANGENT" in doc["meshes"][0]["primitives"][0]["attributes"]


@pytest.mark.parametrize("args, stdin, code, words", [
    (["height2normal", "-", "-o", "x.png"], b"hello, not an image\n", 3, "standard input"),
    (["height2normal", "-", "-o", "x.png"], b"", 3, "empty"),
    (["tangents", "-", "-o", "x.glb"], b"\x00\x01 binary junk", 3, "standard input"),
    (["--json", "height2normal", "IN", "-o", "-"], b"", 2, "--json"),
    (["tangents", "IN", "-o", "ply:-"], b"", 3, "cannot hold tangents"),
])
def test_stdio_errors_are_one_line(tmp_path, height_png, args, stdin, code, words):
    args = [str(height_png) if a == "IN" else a for a in args]
    res = run_bytes(*args, stdin=stdin)
    assert res.returncode == code, res.stderr
    err = res.stderr.decode()
    assert len(err.strip().splitlines()) == 1 and words in err and "Traceback" not in err
    assert res.stdout == b""


def test_sniff_format_tells_formats_from_their_bytes():
    from nmbake.io.files import is_stdio, sniff_format, stdio_extension

    assert sniff_format(b"\x89PNG\r\n\x1a\n....") == ".png"
    assert sniff_format(b"II*\x00...") == sniff_format(b"MM\x00*...") == ".tif"
    assert sniff_format(b"glTF\x02\x00\x00\x00") == ".glb"
    assert sniff_format(b'  {"asset": {"version": "2.0"}}') == ".gltf"
    assert sniff_format(b"ply\nformat ascii 1.0\n") == ".ply"
    assert sniff_format(b"# made by hand\nv 0 0 0\nv 1 0 0\nf 1 2 3\n") == ".obj"
    assert sniff_format(b"hello") is None
    assert is_stdio("-") and is_stdio("exr:-") and not is_stdio("a-") and not is_stdio("x.png")
    assert stdio_extension("-", ".png") == ".png" and stdio_extension("EXR:-", ".png") == ".exr"


# --- unwrap and tangents reports -----------------------------------------------------------


def _two_triangles(tmp_path, collapsed: bool):
    from nmbake.io.meshes import write_mesh
    from nmbake.mesh import make_mesh

    pos = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [2, 0, 0], [3, 0, 0], [2, 1, 0]], float)
    uv = np.array([[0, 0], [0.4, 0], [0, 0.4], [0.5, 0.5], [0.9, 0.5], [0.5, 0.9]], float)
    if collapsed:
        uv[3:] = [0.7, 0.7]  # the second triangle's UVs are one point: zero UV area
    nrm = np.tile([0.0, 0.0, 1.0], (6, 1))
    return write_mesh(tmp_path / "two.obj",
                      make_mesh(pos, np.array([[0, 1, 2], [3, 4, 5]]), normals=nrm, uvs=uv))


def test_unwrap_reports_zero_area_uv_triangles_not_none(tmp_path):
    src = _two_triangles(tmp_path, collapsed=True)
    res = invoke("unwrap", src)
    assert res.exit_code == 0, res.output
    assert "None" not in res.stdout and "n/a worst" in res.stdout
    assert "(1 zero-area UV triangle)" in res.stdout
    assert "warning" in res.stderr and "1 of 2 triangles have zero UV area" in res.stderr
    report = json.loads(invoke("--json", "unwrap", src).stdout)["steps"][0]
    assert report["zero_uv_area_triangles"] == 1 and report["area_stretch_worst"] is None
    good = json.loads(invoke("--json", "unwrap", _two_triangles(tmp_path, collapsed=False)
                             ).stdout)["steps"][0]
    # two congruent right triangles with UVs of one scale: no distortion at all
    assert good["zero_uv_area_triangles"] == 0
    assert good["area_stretch_worst"] == pytest.approx(1.0)
    assert good["angle_distortion_worst"] == pytest.approx(1.0)


@pytest.mark.parametrize("command", ["unwrap", "tangents"])
def test_mesh_commands_report_the_read(tmp_path, command):
    src = _two_triangles(tmp_path, collapsed=False)
    step = json.loads(invoke("--json", command, src).stdout)["steps"][0]
    assert step["read"]["bytes"] == src.stat().st_size and step["read"]["triangles"] == 2
    assert step["read"]["seconds"] >= 0
    # a mesh from the chain was not read by this step: no read report
    chained = json.loads(invoke("--json", "unwrap", src, command).stdout)["steps"][1]
    assert "read" not in chained


def test_unwrap_writes_stdout_in_the_named_format(tmp_path):
    src = _two_triangles(tmp_path, collapsed=False)
    piped = run_bytes("unwrap", src, "-o", "obj:-")
    assert piped.returncode == 0, piped.stderr
    out = tmp_path / "u.obj"
    assert invoke("unwrap", src, "-o", out).exit_code == 0
    assert piped.stdout == out.read_bytes()
    bad = run_bytes("unwrap", src, "-o", "foo:-")
    assert bad.returncode == 3 and bad.stdout == b"" and b"foo:-" in bad.stderr


def test_height2normal_mesh_whose_uvs_cover_no_texel_fails_and_writes_nothing(tmp_path,
                                                                               height_png):
    from nmbake.io.meshes import write_mesh
    from nmbake.mesh import make_mesh

    pos = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32)
    far = np.array([[5.1, 5.1], [5.9, 5.1], [5.1, 5.9]], np.float32)  # all outside 0..1
    mesh = write_mesh(tmp_path / "far.obj", make_mesh(pos, np.array([[0, 1, 2]]), uvs=far))
    out = tmp_path / "n.png"
    res = run_nmbake("height2normal", height_png, "--mesh", mesh, "--height-range", "0.1",
                     "-o", out)
    assert res.returncode == 3, res.stderr
    assert "cover no texel" in res.stderr and not out.exists()


@pytest.mark.parametrize("args, closed, stream", [
    (["height2normal", "-", "-o", "n.png"], "<&-", "standard input"),
    (["height2normal", "h.png", "-o", "-"], ">&-", "standard output"),
])
def test_a_closed_standard_stream_is_one_line_exit_3(tmp_path, height_png, args, closed,
                                                      stream):
    import shlex
    import subprocess
    import sys

    line = shlex.join([sys.executable, "-m", "nmbake", *args]) + f" {closed}"
    res = subprocess.run(["sh", "-c", line], cwd=height_png.parent, capture_output=True,
                         text=True, timeout=120)
    assert res.returncode == 3, res.stderr
    assert res.stderr.strip().splitlines() == [res.stderr.strip()]
    assert f"{stream} is closed" in res.stderr and "Traceback" not in res.stderr
    assert not (tmp_path / "n.png").exists()


def test_standard_input_from_a_terminal_is_refused_at_once(tmp_path):
    # - with standard input on a terminal waited for a file nobody types (gzip -d refuses too)
    import os
    import subprocess
    import sys

    pytest.importorskip("pty")
    primary, secondary = os.openpty()
    try:
        done = subprocess.run([sys.executable, "-m", "nmbake", "tangents", "-", "-o",
                               str(tmp_path / "x.glb")], stdin=secondary,
                              capture_output=True, timeout=120)
    finally:
        os.close(primary)
        os.close(secondary)
    lines = done.stderr.decode().strip().splitlines()
    assert done.returncode == 3 and len(lines) == 1 and "terminal" in lines[0], lines
    assert not any(tmp_path.iterdir())


def test_binary_output_to_a_terminal_is_refused_before_any_work(tmp_path):
    # -o - with standard output on a terminal: one line, exit 2, nothing read or written
    import os
    import subprocess
    import sys

    pytest.importorskip("pty")
    primary, secondary = os.openpty()
    h = tmp_path / "h.png"
    write_image(h, np.full((8, 8, 1), 128, np.uint8))
    try:
        done = subprocess.run([sys.executable, "-m", "nmbake", "height2normal", str(h), "-o",
                               "-"], stdout=secondary, stderr=subprocess.PIPE, timeout=120)
        os.set_blocking(primary, False)
        try:
            shown = os.read(primary, 4096)
        except BlockingIOError:
            shown = b""
    finally:
        os.close(primary)
        os.close(secondary)
    assert done.returncode == 2 and shown == b""
    lines = done.stderr.decode().strip().splitlines()
    assert len(lines) == 1 and "terminal" in lines[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["h.png"]
