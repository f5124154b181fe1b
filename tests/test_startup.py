"""Start-up: what loading a command costs a process (issue 14)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
LOAD = "import os, nmbake.cli; nmbake.cli.cli.get_command(None, {name!r})"  # as the CLI does
THREADS = ("import os, sys; {imp}; "
           "print(len(os.listdir('/proc/self/task')), 'OPENBLAS_NUM_THREADS' in os.environ)")


def threads_after(imp: str) -> tuple[int, bool]:
    # as a shell would start it (Dask, imported by other tests, sets OMP_NUM_THREADS here)
    env = {k: v for k, v in os.environ.items()
           if k not in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")}
    out = subprocess.run([sys.executable, "-c", THREADS.format(imp=imp)], cwd=REPO, env=env,
                         capture_output=True, text=True, check=True, timeout=120)
    count, seen = out.stdout.split()
    return int(count), seen == "True"


@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="needs Linux's /proc")
@pytest.mark.parametrize("name", ["height2normal", "encode", "bake", "validate"])
def test_loading_a_command_starts_no_blas_threads_and_leaves_the_environment(name):
    plain, _ = threads_after("import numpy")
    if plain < 2:
        pytest.skip("this numpy starts no BLAS worker threads here (one core, or no OpenBLAS)")
    count, seen = threads_after(LOAD.format(name=name))
    assert count == 1  # the main thread only: no spinning BLAS workers
    assert not seen  # OPENBLAS_NUM_THREADS was restored (children see the environment given)


def test_a_users_blas_setting_is_kept():
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "2"}
    code = LOAD.format(name="encode") + "; print(os.environ['OPENBLAS_NUM_THREADS'])"
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=env, capture_output=True,
                         text=True, check=True, timeout=120)
    assert out.stdout.strip() == "2"


@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="needs Linux's /proc")
def test_a_batch_worker_loads_numpy_as_a_command_does():
    plain, _ = threads_after("import numpy")
    if plain < 2:
        pytest.skip("this numpy starts no BLAS worker threads here (one core, or no OpenBLAS)")
    # the worker's entry point, started without its arguments: it prints its usage and exits
    worker = "exec('try:\\n import nmbake.batch.__main__\\nexcept SystemExit:\\n pass')"
    count, seen = threads_after(worker + "; import numpy")
    assert count == 1 and not seen
