"""Every shell example in README.md runs as written, on a copy of the bundled samples.

Each ```sh block runs in a fresh folder holding a copy of ``samples/`` (so the README's
relative paths work and nothing is written into the repository), its lines in order (a line
may use what an earlier line of its block wrote). ``pip install ... &&`` is dropped from a
line (the package is installed already) and the test-suite line is skipped. Every line must
exit 0 and leave each file it names as an output, non-empty.
"""

from __future__ import annotations

import re
import shlex
import shutil
import subprocess
from pathlib import Path

import pytest
from click.testing import CliRunner

from nmbake.cli import cli

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
OUTPUT_FLAGS = {"-o", "--output", "--heatmap", "--miss-mask"}
SHELL_SYNTAX = re.compile(r"[|<>;&$`*?]")


def sh_blocks(text: str) -> list[list[str]]:
    """The command lines of each ```sh block (continuations joined, blank lines dropped)."""
    blocks = []
    for body in re.findall(r"^```sh\n(.*?)^```", text, flags=re.S | re.M):
        lines = body.replace("\\\n", " ").splitlines()
        blocks.append([ln.strip() for ln in lines if ln.strip()])
    return blocks


def runnable(line: str) -> str | None:
    """The line as the test runs it: None for the test-suite line, ``pip install`` dropped."""
    if re.search(r"\bpytest\b", line):
        return None
    line = re.sub(r"^pip install \S+\s*(&&\s*)?", "", line)
    return line or None


def outputs(tokens: list[str]) -> list[str]:
    """The files a command line names as outputs (``-o -``, standard output, excepted)."""
    return [tokens[i + 1] for i, t in enumerate(tokens[:-1])
            if t in OUTPUT_FLAGS and tokens[i + 1] != "-"]


BLOCKS = sh_blocks(README.read_text())


def test_readme_has_examples_against_the_samples():
    lines = [ln for block in BLOCKS for ln in block]
    assert len(BLOCKS) >= 3 and len(lines) >= 8
    # a newcomer can run them: every input the README names is one that ships
    for line in filter(None, map(runnable, lines)):
        for token in shlex.split(line, comments=True):
            if token.startswith("samples/"):
                assert (ROOT / token).is_file(), f"README names {token}, which does not ship"


@pytest.mark.parametrize("block", BLOCKS, ids=[b[0][:50] for b in BLOCKS])
def test_readme_block_runs(block, tmp_path, monkeypatch):
    shutil.copytree(ROOT / "samples", tmp_path / "samples")
    monkeypatch.chdir(tmp_path)
    for line in filter(None, map(runnable, block)):
        tokens = shlex.split(line, comments=True)
        assert tokens[0] == "nmbake", f"an sh example that is not an nmbake command: {line}"
        if SHELL_SYNTAX.search(line.split("#")[0]):
            proc = subprocess.run(line, shell=True, capture_output=True, text=True)
            code, text = proc.returncode, proc.stdout + proc.stderr
        else:  # the same argv in this process: no start-up per line
            res = CliRunner().invoke(cli, tokens[1:], catch_exceptions=False)
            code, text = res.exit_code, res.output
        assert code == 0, f"{line}\nexit {code}\n{text}"
        for name in outputs(tokens):
            out = tmp_path / name
            assert out.is_file() and out.stat().st_size > 0, f"{line}: {name} not written"


def test_quick_start_runs_through_the_installed_script(tmp_path):
    """The README's first command, through the ``nmbake`` script a newcomer types."""
    first = runnable(BLOCKS[0][0])
    assert first is not None and first.startswith("nmbake height2normal samples/")
    exe = shutil.which("nmbake")
    if exe is None:
        pytest.skip("the nmbake script is not on PATH (package not installed)")
    shutil.copytree(ROOT / "samples", tmp_path / "samples")
    tokens = shlex.split(first, comments=True)
    proc = subprocess.run([exe, *tokens[1:]], cwd=tmp_path, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    for name in outputs(tokens):
        assert (tmp_path / name).stat().st_size > 0
