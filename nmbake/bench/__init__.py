"""The measurements behind ``nmbake bench``: speed against accuracy, with in-run baselines.

Every speed figure is a ratio against a baseline timed in the same process (or the same
command), so the numbers travel between machines; the absolute times are recorded beside them
with the machine they came from. Nothing here asserts: tests check the numbers for sense.

One module per task (``height2normal``, ``tangents``, ``bake``, ``unwrap``, ``encode``), each
with ``measure_<task>`` and ``markdown_<task>``; ``charts`` draws them, ``stability`` tables
where each method breaks, ``peers`` runs the other tools in process; the ``peer_*`` modules are
the longer comparisons run by hand (``python -m nmbake.bench.peer_png --help``). This module
imports none of them (they import its helpers), so it stays light for the CLI.
"""

from __future__ import annotations

import datetime
import os
import platform
import time
from collections.abc import Callable
from typing import Any

TASKS = ("height2normal", "tangents", "bake", "unwrap", "encode")
"""The tasks, each a module of nmbake.bench, in the order ``nmbake bench all`` runs them."""

STABILITY = {"height2normal": "h2n_stability", "tangents": "tan_stability"}
"""The task's stability table in nmbake.bench.stability, for the tasks that have one."""

# Per task: its module in nmbake.bench, its measure_TASK and markdown_TASK functions there,
# its figure_TASK in nmbake.bench.charts (drawn, then charts.save) and its stability table (or
# None).
TASK_TABLE: tuple[tuple[str, str, str, str, str | None], ...] = tuple(
    (task, f"measure_{task}", f"markdown_{task}", f"figure_{task}", STABILITY.get(task))
    for task in TASKS)


def best_time(fn: Callable[[], Any], repeats: int) -> float:
    """The fastest of ``repeats`` runs of ``fn`` in seconds (the least disturbed one)."""
    best = float("inf")
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def machine() -> dict[str, Any]:
    """Where the numbers came from."""
    import numpy as np
    import OpenImageIO
    import scipy

    return {
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpus": os.cpu_count(),
        # Other work on the machine slows every figure; the ratios less than the times.
        "load_average_1min": round(os.getloadavg()[0], 2),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "openimageio": OpenImageIO.__version__,
    }
