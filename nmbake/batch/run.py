"""The batch: skip the current jobs, run the rest (locally or on Dask), record, summarise.

Interruption: SIGINT or SIGTERM to the batch stops the workers (SIGTERM, then SIGKILL after a
grace period), removes the temporary files of the jobs that were running (outputs are written
to a temporary file and renamed, so none is ever half written) and records what finished, so
running the batch again does the rest.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from collections.abc import Callable, Sequence

from nmbake.batch.chain import Chain, chain_ref
from nmbake.batch.dask_runner import run_dask
from nmbake.batch.local import LocalRunner
from nmbake.batch.manifest import Job
from nmbake.batch.state import State
from nmbake.batch.summary import Outcome, Summary
from nmbake.batch.supervisor import Stopper

Callback = Callable[[Outcome, int, int], None]


def default_jobs() -> int:
    """All the cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def run_batch(jobs: Sequence[Job], *, chain: Chain, workers: int | None = None,
              force: bool = False, threads: int | None = None, log_dir: str | None = None,
              scheduler: str | None = None, on_outcome: Callback | None = None) -> Summary:
    """Run ``jobs`` (from :func:`~nmbake.batch.plan`): skip the current ones, run the rest.

    ``chain`` runs each job's words (in worker processes rebuilt from its class).
    ``workers`` defaults to all cores; ``threads`` (each job's share of the cores, given to
    commands with a ``--threads``/``--processes`` option) to cores // workers, and to 1 on a
    Dask cluster (where each worker thread runs a job). ``on_outcome`` is
    called with each outcome and the counts finished and total, as they come.
    """
    t0 = time.perf_counter()
    state = State()
    outcomes: dict[int, Outcome] = {}
    total = len(jobs)

    keep_logs = log_dir is not None

    def finish(outcome: Outcome) -> None:
        outcomes[outcome.job.index] = outcome
        if outcome.status == "done":
            state.record(outcome.job)
        elif outcome.status in ("failed", "validation_failed"):
            state.forget(outcome.job)
        if not keep_logs:
            outcome.log = None
        if on_outcome:
            on_outcome(outcome, len(outcomes), total)

    todo = []
    for job in jobs:
        if not force and state.is_current(job):
            finish(Outcome(job, "skipped", reason="outputs up to date"))
        else:
            todo.append(job)
    for job in todo:  # a batch makes its output folders
        for out in job.outputs:
            os.makedirs(os.path.dirname(out), exist_ok=True)
    logs = log_dir or tempfile.mkdtemp(prefix="nmbake-batch-")
    os.makedirs(logs, exist_ok=True)
    summary = Summary([], 0.0, scheduler=scheduler)
    try:
        with Stopper() as stopper:
            _run_todo(todo, summary, chain_ref(chain), workers, threads, logs, keep_logs,
                      finish, stopper, state)
            summary.interrupted_by = stopper.signum
    finally:
        state.flush()
        summary.state_error = state.error
        if not keep_logs:
            shutil.rmtree(logs, ignore_errors=True)
    for job in jobs:
        outcomes.setdefault(job.index, Outcome(job, "not_started"))
    summary.outcomes = [outcomes[j.index] for j in jobs]
    summary.seconds = time.perf_counter() - t0
    return summary


def _run_todo(todo: Sequence[Job], summary: Summary, chain: str, workers: int | None,
              threads: int | None, logs: str, keep_logs: bool,
              finish: Callable[[Outcome], None], stopper: Stopper, state: State) -> None:
    """Run ``todo`` on the scheduler the summary names, else on local workers."""
    if todo and summary.scheduler:
        n = run_dask(todo, summary.scheduler, chain=chain, threads=threads, logs=logs,
                     keep_logs=keep_logs, finish=finish, stopper=stopper, state=state)
    elif todo:
        n = min(workers or default_jobs(), len(todo))
        share = threads or max(1, default_jobs() // n)
        runner = LocalRunner(todo, n, share, logs, chain, finish)
        summary.worker_start_seconds = runner.run(stopper, state)
    else:
        n = 0
    summary.workers = n
