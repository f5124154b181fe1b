"""jit: kernels compile with the shared settings; the BLAS probe skip leaves scipy whole."""

from __future__ import annotations

import subprocess
import sys

import numpy as np

from nmbake.jit import kernel


@kernel
def _ratio(a, b):  # type: ignore[no-untyped-def]
    out = np.empty_like(a)
    for i in range(a.shape[0]):
        out[i] = a[i] / b[i]
    return out


def test_numpy_error_model_gives_inf_not_an_exception():
    r = _ratio(np.array([1.0, 0.0, 2.0], np.float32), np.array([0.0, 0.0, 4.0], np.float32))
    assert np.isinf(r[0]) and np.isnan(r[1]) and r[2] == np.float32(0.5)
    assert r.dtype == np.float32


def test_scipy_linalg_and_dot_work_after_the_first_kernel(tmp_path):
    # A fresh interpreter: the probe is skipped only where scipy.linalg is not loaded yet.
    code = """
import sys
import numpy as np
from nmbake.jit import kernel

@kernel
def total(a):
    s = 0.0
    for x in a:
        s += x
    return s

@kernel
def dot(a, b):
    return np.dot(a, b)

assert total(np.arange(4.0)) == 6.0
assert "scipy.linalg" not in sys.modules  # the BLAS probe did not load it
assert dot(np.arange(3.0), np.arange(3.0)) == 5.0  # np.dot still compiles (and loads BLAS)
import scipy.linalg
assert np.allclose(scipy.linalg.inv(np.eye(2) * 2), np.eye(2) / 2)
print("ok")
"""
    script = tmp_path / "probe.py"  # a file: cached kernels need one
    script.write_text(code)
    done = subprocess.run([sys.executable, str(script)], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip() == "ok"
