"""The Dask runner: jobs as tasks on a Dask distributed cluster, each in a worker process.

On each Dask worker thread, :func:`run_job_isolated` keeps one batch worker process (as the
local runner does), so a crash or a timeout fails the job, not the Dask worker. Interrupting
sets a Dask ``Event`` that the running tasks watch.
"""

from __future__ import annotations

import contextlib
import os
import select
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

from nmbake.batch.manifest import Job
from nmbake.batch.state import State
from nmbake.batch.summary import Outcome, outcome_from
from nmbake.batch.supervisor import GRACE_S, Slot, Stopper, log_path
from nmbake.errors import InputError, OptionError

_local = threading.local()


def run_job_isolated(payload: dict[str, Any], stop_event: str | None = None,
                     log_dir: str | None = None, *, chain: str) -> dict[str, Any]:
    """Run one job in this thread's worker process (started on first use) and wait for it.

    This is what a Dask task runs on a cluster worker: the job itself still runs in a child
    process, so a crash or a timeout fails the job, not the Dask worker. When ``stop_event``
    names a :class:`distributed.Event` and it is set, the job is stopped (as by SIGTERM).
    ``chain`` is the :func:`~nmbake.batch.chain.chain_ref` the worker process runs jobs with.
    """
    logs = log_dir or getattr(_local, "logs", None)
    if logs is None or not os.path.isdir(logs):
        logs = _local.logs = tempfile.mkdtemp(prefix="nmbake-worker-")
    if log_dir:
        os.makedirs(log_dir, exist_ok=True)
    slot = _thread_slot(logs, chain)
    if isinstance(slot, dict):
        return slot
    event = None
    if stop_event:
        from distributed import Event

        event = Event(stop_event)
        if event.is_set():
            return {"status": "not_started", "code": 0, "reason": "interrupted"}
    threads = payload.get("threads") or 1
    job = Job(index=payload["id"], name=str(payload.get("name", payload["id"])),
              words=tuple(payload["words"]), cwd=payload["cwd"],
              outputs=tuple(payload.get("outputs", ())), timeout=payload.get("timeout"))
    log = log_path(logs, job)
    slot.send(job, threads, log)
    try:
        return _wait(slot, job, event, log)
    finally:
        if not log_dir:
            with contextlib.suppress(OSError):
                os.unlink(log)


def _thread_slot(logs: str, chain: str) -> Slot | dict[str, Any]:
    """This thread's worker, started and ready; or the failed result when it cannot start."""
    slot: Slot | None = getattr(_local, "slot", None)
    if slot is not None and slot.chain != chain and not slot.dead:
        slot.terminate("replaced", grace=0.0)
        slot.reap()
        slot = None
    if slot is None or slot.dead or slot.proc.poll() is not None:
        slot = _local.slot = Slot(logs, chain)
    while not slot.ready:
        ready, _, _ = select.select([slot.fd], [], [], 1.0)
        if not ready and time.perf_counter() - slot.started > 120:
            slot.terminate("did not start", grace=0.0)
        if ready:
            for msg in slot.read():
                slot.ready = slot.ready or bool(msg.get("ready"))
            if slot.dead:
                slot.reap()
                _local.slot = None
                return {"status": "failed", "code": 3, "reason": slot.startup_error()}
    return slot


def _wait(slot: Slot, job: Job, event: Any, log: str) -> dict[str, Any]:
    """The worker's answer for ``job``, or why it has none (crash, timeout, interruption)."""
    last_check = time.perf_counter()
    while True:
        now = time.perf_counter()
        if slot.deadline is not None and now >= slot.deadline:
            slot.terminate(f"timed out after {job.timeout:g} s")
        if event is not None and slot.kill_at is None and now - last_check > 0.5:
            last_check = now
            if event.is_set():
                slot.terminate("interrupted")
        slot.enforce()
        ready, _, _ = select.select([slot.fd], [], [], 0.1)
        if not ready:
            continue
        for msg in slot.read():
            if msg.get("id") == job.index:
                slot.job = None
                if slot.kill_at is not None:  # finished as it was being stopped
                    slot.reap()
                    _local.slot = None
                return {k: v for k, v in msg.items() if k != "id"}
        if slot.dead:
            _local.slot = None
            return slot.died(job, log)


def run_dask(todo: Sequence[Job], address: str, *, chain: str, threads: int | None, logs: str,
             keep_logs: bool, finish: Callable[[Outcome], None], stopper: Stopper,
             state: State) -> int:
    """Submit ``todo`` to the Dask scheduler at ``address``; returns the cluster's worker count."""
    try:
        from distributed import Client
    except ImportError:
        raise OptionError("--scheduler needs Dask: pip install 'nmbake[dask]'") from None
    import uuid

    try:
        client = Client(address, timeout="10s")
    except (OSError, TimeoutError) as exc:
        raise InputError(f"--scheduler {address}: cannot connect ({exc}); is "
                         "`dask scheduler` running there?") from None
    tag = uuid.uuid4().hex[:12]
    stop_name = f"nmbake-batch-stop-{tag}"
    try:
        n = len(client.nthreads())
        if n == 0:
            sys.stderr.write(f"nmbake: batch: {address} has no workers yet; the jobs wait "
                             "until one joins (dask worker " + address + ")\n")
        futures = {client.submit(run_job_isolated, job.payload(threads), stop_name,
                                 logs if keep_logs else None, chain=chain,
                                 key=f"nmbake-job-{job.index}-{tag}", pure=False, retries=0): job
                   for job in todo}
        _collect(client, futures, stop_name, finish, stopper, state)
        return n
    finally:
        with contextlib.suppress(Exception):
            client.close(timeout=5)


def _collect(client: Any, futures: dict[Any, Job], stop_name: str,
             finish: Callable[[Outcome], None], stopper: Stopper, state: State) -> None:
    """Hand each finished task's outcome to ``finish``; on a signal, stop the running ones."""
    from distributed import Event, as_completed

    remaining = set(futures)
    finished = as_completed(list(futures))
    last_flush = time.perf_counter()
    stopping_since: float | None = None
    while remaining:
        if stopper.signum is not None and stopping_since is None:
            # Tasks not started return at once; running ones stop their job and clean up.
            stopping_since = time.perf_counter()
            Event(stop_name, client=client).set()
        if stopping_since is not None and (
                stopper.hard or time.perf_counter() - stopping_since > 2 * GRACE_S + 5):
            break
        done = finished.next_batch(block=False)
        if not done:
            time.sleep(0.1)
        for fut in done:
            remaining.discard(fut)
            job = futures[fut]
            if fut.status == "cancelled":
                continue
            msg = _task_result(fut)
            if msg.get("status") in ("interrupted", "not_started"):
                finish(Outcome(job, msg["status"], reason="interrupted"))
            else:
                finish(outcome_from(job, msg, None))
        if time.perf_counter() - last_flush > 1.0:
            state.flush()
            last_flush = time.perf_counter()
    for fut in remaining:
        fut.cancel()


def _task_result(fut: Any) -> dict[str, Any]:
    """What a finished (or failed) task returned, as a worker's answer."""
    if fut.status == "finished":
        result: dict[str, Any] = fut.result()
        return result
    exc = fut.exception()
    return {"status": "failed", "code": 3,
            "reason": f"dask: {type(exc).__name__}: {' '.join(str(exc).split())}"}
