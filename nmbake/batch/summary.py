"""What happened: one :class:`Outcome` per job, and the batch's :class:`Summary`."""

from __future__ import annotations

import dataclasses
import shlex
from typing import Any

from nmbake.batch.manifest import Job
from nmbake.processes import signal_name


@dataclasses.dataclass
class Outcome:
    """What happened to one job."""

    job: Job
    status: str  # done, skipped, validation_failed, failed, interrupted, not_started
    reason: str = ""
    code: int = 0
    seconds: float = 0.0
    reports: list[Any] = dataclasses.field(default_factory=list)
    log: str | None = None

    def as_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"name": self.job.name, "status": self.status,
                             "chain": shlex.join(self.job.words),
                             "outputs": list(self.job.outputs), "seconds": self.seconds}
        if self.reason:
            d["reason"] = self.reason
        if self.code:
            d["code"] = self.code
        if self.log:
            d["log"] = self.log
        if self.reports:
            d["reports"] = self.reports
        return d


def outcome_from(job: Job, msg: dict[str, Any], log: str | None) -> Outcome:
    """The outcome a worker's answer ``msg`` describes."""
    return Outcome(job, msg.get("status", "failed"), reason=msg.get("reason", ""),
                   code=int(msg.get("code", 3)), seconds=float(msg.get("seconds", 0.0)),
                   reports=msg.get("reports") or [], log=log)


@dataclasses.dataclass
class Summary:
    """The batch's result: counts, failures, time; :attr:`exit_code` by the CLI's rules."""

    outcomes: list[Outcome]
    seconds: float
    workers: int = 0
    interrupted_by: int | None = None
    worker_start_seconds: float | None = None
    scheduler: str | None = None
    state_error: str | None = None  # a state file that could not be written (one line)

    def count(self, status: str) -> int:
        return sum(o.status == status for o in self.outcomes)

    @property
    def exit_code(self) -> int:
        if self.interrupted_by is not None:
            return 128 + self.interrupted_by
        if self.count("failed") or self.state_error:
            return 3
        if self.count("validation_failed"):
            return 1
        return 0

    def as_dict(self, *, details: bool = True) -> dict[str, Any]:
        d: dict[str, Any] = {
            "step": "batch", "jobs": len(self.outcomes), "done": self.count("done"),
            "skipped": self.count("skipped"), "failed": self.count("failed"),
            "validation_failed": self.count("validation_failed"),
            "interrupted": self.count("interrupted"), "not_started": self.count("not_started"),
            "seconds": round(self.seconds, 3), "workers": self.workers,
            "exit_code": self.exit_code,
        }
        if self.scheduler:
            d["scheduler"] = self.scheduler
        if self.state_error:
            d["state_error"] = self.state_error
        if self.worker_start_seconds is not None:
            d["worker_start_seconds"] = round(self.worker_start_seconds, 3)
        if self.interrupted_by is not None:
            d["signal"] = signal_name(self.interrupted_by)
        d["passed"] = self.exit_code == 0
        if details:
            d["results"] = [o.as_dict() for o in self.outcomes]
        return d
