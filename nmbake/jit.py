"""Compiled loops: numba's ``njit`` with the settings every nmbake kernel shares.

Hot paths that numpy can only express as many full-array passes (welding, edge pairing,
per-sample interpolation and shading in ``bake``) are written as plain loops and compiled here.
Import this module only where a kernel is used: loading numba costs about 0.3 s, which the
commands that need no kernel (``height2normal``, ``--version``) should not pay.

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

from collections.abc import Callable
from typing import Any, TypeVar

import numba

F = TypeVar("F", bound=Callable[..., Any])


def kernel(fn: F) -> F:
    """Compile ``fn`` with nmbake's numba settings (lazily, on its first call)."""
    return numba.njit(cache=True, nogil=True, error_model="numpy")(fn)  # type: ignore[no-any-return]
