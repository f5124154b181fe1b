"""Faults for the tests of ``nmbake batch``, put into its worker processes (tests only).

tests/test_batch.py puts this folder first on ``PYTHONPATH``, so every Python process the test
starts imports this module; only a batch worker (``python -m nmbake.batch --worker ...``) is
changed. ``NMBAKE_BATCH_TEST`` holds comma-separated items the worker obeys: ``abort=TEXT``
calls :func:`os.abort` in a job whose words contain TEXT (a crash, as a segfault would be),
``sleep=S`` sleeps S seconds before each job (a hang, for ``--timeout``), and ``slow_write=S``
holds each output for S seconds between its temporary file and the rename (so that a test can
interrupt a batch midway through a write).
"""

from __future__ import annotations

import contextlib
import os
import sys
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

TEST_ENV = "NMBAKE_BATCH_TEST"


def _hooks() -> dict[str, str]:
    hooks = {}
    for item in os.environ.get(TEST_ENV, "").split(","):
        key, sep, value = item.partition("=")
        if sep:
            hooks[key.strip()] = value.strip()
    return hooks


def _slow_writes(seconds: float) -> None:
    """Hold every atomic output between its temporary file and the rename."""
    import nmbake.io.files as files  # before any writer imports atomic_output from it

    original = files.atomic_output

    @contextlib.contextmanager
    def slow(path: Path, **kw: Any) -> Iterator[Path]:
        with original(path, **kw) as tmp:
            yield tmp
            time.sleep(seconds)

    files.atomic_output = slow  # type: ignore[assignment]


def _faulty_jobs(hooks: dict[str, str]) -> None:
    """Sleep before, or abort in, the jobs the hooks name (inside the job's log redirection)."""
    import nmbake.batch.worker as worker

    original = worker.run_words

    def run_words(words: Sequence[str], **kw: Any) -> dict[str, Any]:
        if "sleep" in hooks:
            time.sleep(float(hooks["sleep"]))
        if "abort" in hooks and any(hooks["abort"] in w for w in words):
            os.abort()
        return original(words, **kw)

    worker.run_words = run_words  # type: ignore[assignment]


def _install() -> None:
    argv = sys.orig_argv
    if "nmbake.batch" not in argv or "--worker" not in argv:
        return
    hooks = _hooks()
    if "slow_write" in hooks:
        _slow_writes(float(hooks["slow_write"]))
    if "sleep" in hooks or "abort" in hooks:
        _faulty_jobs(hooks)


_install()
