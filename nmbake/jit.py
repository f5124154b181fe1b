"""Compiled loops: numba's ``njit`` with the settings every nmbake kernel shares.

Hot paths that numpy can only express as many full-array passes (welding, edge pairing,
per-sample interpolation and shading in ``bake``) are written as plain loops and compiled here.
Define kernels only in modules that need them: numba is imported by the first
:func:`kernel` (about 0.15 s, and about 0.1 s more at the first kernel call of a process, with
the BLAS probe skipped by :func:`_load_numpy_support`), which the commands that need no kernel
(``height2normal``, ``--version``) should not pay; importing this module alone costs nothing,
so :func:`preload` can start all of that in a thread.

Settings, and why:

- ``cache=True``: compiled code is kept beside the module (or in numba's user cache when
  site-packages is read-only), so only the first run after an install compiles.
- ``nogil=True``: kernels can run in threads.
- ``error_model="numpy"``: a division by zero gives inf/NaN as numpy does, instead of raising;
  the callers test for them as they would in numpy.
- no ``fastmath``: results must not depend on the compiler's reassociation (MikkTSpace
  agreement is checked to 0.01 degrees, and float32 sums near cancellation depend on order).
  Write float32 constants as ``np.float32(...)``: a bare Python float promotes to float64.
"""

from __future__ import annotations

import sys
import threading
from collections.abc import Callable
from typing import Any, TypeVar

F = TypeVar("F", bound=Callable[..., Any])


def kernel(fn: F) -> F:
    """Compile ``fn`` with nmbake's numba settings (lazily, on its first call)."""
    import numba

    _load_numpy_support()
    return numba.njit(cache=True, nogil=True, error_model="numpy")(fn)  # type: ignore[no-any-return]


def _load_numpy_support() -> None:
    """Import numba's numpy implementations without its BLAS probe.

    ``numba.np.arraymath`` checks for BLAS at import by importing ``scipy.linalg`` (0.15-0.2 s
    per process, most of numba's first-call cost here), and numba has no setting to skip it.
    No nmbake kernel calls BLAS (``np.dot`` and linear algebra), so ``scipy.linalg.cython_blas``
    is hidden during that one import and the probe fails fast. Kernels that do use BLAS still
    compile: numba imports scipy.linalg when it compiles them (tested); only the few array
    functions that pick BLAS when the probe found it use numba's plain loops instead. Nothing
    is hidden when scipy.linalg is loaded already (the probe is then free) or the module was
    imported before.
    """
    if "numba.np.arraymath" in sys.modules or "scipy.linalg" in sys.modules:
        return
    key = "scipy.linalg.cython_blas"
    sys.modules[key] = None  # type: ignore[assignment]  # makes `import key` raise ImportError
    try:
        import numba.np.arraymath  # noqa: F401
    finally:
        del sys.modules[key]


def _nothing() -> int:
    return 0


def preload() -> threading.Thread:
    """Start loading numba's compiler runtime in a thread, and return the thread.

    The first kernel call of a process spends about 0.1 s importing numba's implementations
    (0.3 s before the BLAS probe was skipped). A command that reads its input first can have
    that done meanwhile: reading files and converting arrays release the GIL. Kernel calls
    wait for it by themselves (numba's compiler lock); join the thread only to be sure it is
    over. Errors are left for the first real kernel call to report.
    """

    def load() -> None:
        try:
            kernel(_nothing)()
        except Exception:  # noqa: S110  (reported by the caller's own kernel call)
            pass

    thread = threading.Thread(target=load, name="nmbake-numba-preload")
    thread.start()
    return thread
