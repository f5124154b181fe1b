"""The local runner: ``n`` worker processes on this machine, fed jobs as they free up."""

from __future__ import annotations

import select
import time
from collections import deque
from collections.abc import Callable, Sequence

from nmbake.batch.manifest import Job
from nmbake.batch.state import State
from nmbake.batch.summary import Outcome, outcome_from
from nmbake.batch.supervisor import GRACE_S, Slot, Stopper, log_path
from nmbake.errors import NmbakeError


class LocalRunner:
    """Supervises ``n`` workers over ``todo``; each outcome goes to ``finish`` as it comes."""

    def __init__(self, todo: Sequence[Job], n: int, threads: int, logs: str, chain: str,
                 finish: Callable[[Outcome], None]) -> None:
        self.pending = deque(todo)
        self.threads, self.logs, self.chain, self.finish = threads, logs, chain, finish
        self.slots = [Slot(logs, chain) for _ in range(n)]
        self.startup: list[float] = []
        self.stopping = False

    def run(self, stopper: Stopper, state: State) -> float | None:
        """Run every job (or until ``stopper`` is set); returns the slowest worker start-up."""
        last_flush = time.perf_counter()
        try:
            while True:
                self._obey(stopper)
                self._dispatch()
                live = [s for s in self.slots if not s.dead]
                if not live:
                    break
                if not self.pending and all(s.job is None for s in live) and not self.stopping:
                    for s in live:
                        s.close()
                    self.stopping = True
                self._enforce_deadlines(live)
                self._read(live)
                if time.perf_counter() - last_flush > 1.0:
                    state.flush()
                    last_flush = time.perf_counter()
        finally:
            for s in self.slots:
                if not s.dead:
                    s.terminate("stopped", grace=0.0)
                    s.reap()
        return max(self.startup) if self.startup else None

    def _obey(self, stopper: Stopper) -> None:
        """On a signal, start no new job and stop the running ones (at once on a second)."""
        if stopper.signum is not None and not self.stopping:
            self.stopping = True
            self.pending.clear()
            for s in self.slots:
                if s.job is not None:
                    s.terminate("interrupted", grace=0.0 if stopper.hard else GRACE_S)
                else:
                    s.close()
        if self.stopping and stopper.hard:
            for s in self.slots:
                s.terminate("interrupted", grace=0.0)

    def _dispatch(self) -> None:
        for s in self.slots:
            if s.idle and self.pending:
                job = self.pending.popleft()
                s.send(job, self.threads, log_path(self.logs, job))

    @staticmethod
    def _enforce_deadlines(live: list[Slot]) -> None:
        now = time.perf_counter()
        for s in live:
            if s.job is not None and s.deadline is not None and now >= s.deadline:
                s.terminate(f"timed out after {s.job.timeout:g} s")
            s.enforce()

    def _read(self, live: list[Slot]) -> None:
        """Wait briefly for the workers' messages and act on them."""
        try:
            ready, _, _ = select.select([s.fd for s in live], [], [], 0.1)
        except InterruptedError:  # pragma: no cover - PEP 475 retries select
            ready = []
        for s in live:
            if s.fd not in ready:
                continue
            for msg in s.read():
                if msg.get("ready"):
                    s.ready = True
                    s.ready_seconds = time.perf_counter() - s.started
                    self.startup.append(s.ready_seconds)
                elif s.job is not None and msg.get("id") == s.job.index:
                    # A result that beat its timeout or the interruption still counts.
                    job, s.job = s.job, None
                    self.finish(outcome_from(job, msg, log_path(self.logs, job)))
            if s.dead:
                self._bury(s)

    def _bury(self, s: Slot) -> None:
        """A worker's output ended: account for its job, clean up, start a replacement."""
        job = s.job
        if job is not None:
            log = log_path(self.logs, job)
            self.finish(outcome_from(job, s.died(job, log), log))
            s.job = None
        else:
            s.reap()
            if not s.ready and not self.stopping:
                raise NmbakeError(f"{s.startup_error()}; check that `python -m nmbake.batch "
                                  "--worker` runs")
        if self.pending and not self.stopping:
            self.slots[self.slots.index(s)] = Slot(self.logs, self.chain)
