"""Supervising worker processes: start, feed, stop and reap them; why one died.

Every job runs in a long-lived worker process (:mod:`nmbake.batch.worker`) that imported nmbake
once, so a crash (a segfault in a native library), an exception or a job past its timeout fails
that job alone; its owner restarts the worker and goes on. Workers speak JSON lines over their
standard input and output; a job's own output goes to its log.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

from nmbake.batch.manifest import Job
from nmbake.batch.state import remove_temporaries
from nmbake.processes import exit_description

GRACE_S = 5.0
"""Seconds a worker asked to stop (SIGTERM) has before it is killed (SIGKILL)."""


class Slot:
    """One worker process and the job it runs; restarted by its owner when it dies."""

    def __init__(self, log_dir: str, chain: str) -> None:
        self.log_dir = log_dir
        self.chain = chain
        self.started = time.perf_counter()
        self.startup_log = os.path.join(log_dir, f"worker-{id(self):x}-{time.time_ns()}.log")
        with open(self.startup_log, "wb") as err:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "nmbake.batch", "--worker", chain],
                stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=err,
                start_new_session=True,  # Ctrl-C reaches the supervisor only
            )
        assert self.proc.stdout is not None and self.proc.stdin is not None
        self.fd = self.proc.stdout.fileno()
        self.buf = b""
        self.ready = False
        self.ready_seconds: float | None = None
        self.job: Job | None = None
        self.job_started = 0.0
        self.deadline: float | None = None
        self.kill_at: float | None = None
        self.kill_reason = ""
        self.dead = False

    @property
    def idle(self) -> bool:
        return self.ready and self.job is None and not self.dead and self.kill_at is None

    def send(self, job: Job, threads: int | None, log: str | None) -> None:
        msg = {**job.payload(threads), "log": log}
        self.job = job
        self.job_started = time.perf_counter()
        self.deadline = None if job.timeout is None else self.job_started + job.timeout
        try:
            assert self.proc.stdin is not None
            self.proc.stdin.write((json.dumps(msg) + "\n").encode())
            self.proc.stdin.flush()
        except (BrokenPipeError, OSError):
            pass  # it died: its EOF is read next

    def read(self) -> list[dict[str, Any]]:
        """Messages that arrived; marks the slot dead at end of file."""
        try:
            chunk = os.read(self.fd, 1 << 16)
        except OSError:
            chunk = b""
        if not chunk:
            self.dead = True
            return []
        self.buf += chunk
        *lines, self.buf = self.buf.split(b"\n")
        out = []
        for line in lines:
            with contextlib.suppress(ValueError):
                out.append(json.loads(line))
        return out

    def terminate(self, reason: str, grace: float = GRACE_S) -> None:
        """Ask the worker to stop (SIGTERM), and kill it after ``grace`` seconds."""
        at = time.perf_counter() + grace
        if self.kill_at is None:
            self.kill_reason = reason
            self.kill_at = at
            self._signal_group(signal.SIGTERM)
        else:  # a second, more urgent request (a second Ctrl-C) shortens the grace
            self.kill_at = min(self.kill_at, at)

    def _signal_group(self, signum: int) -> None:
        """Signal the worker and the processes its job started (the worker's process group).

        The group id outlives the worker while any member does (the kernel does not reuse a
        pid that names a live group), so this also reaches a dead worker's leftover children.
        """
        try:
            os.killpg(self.proc.pid, signum)
        except (ProcessLookupError, PermissionError):
            if self.proc.returncode is None:
                with contextlib.suppress(ProcessLookupError):
                    self.proc.send_signal(signum)

    def enforce(self) -> None:
        if self.kill_at is not None and time.perf_counter() >= self.kill_at:
            self._signal_group(signal.SIGKILL)

    def reap(self) -> int | None:
        """Wait for the exiting worker, kill what its job left running, close its pipes."""
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.proc.wait(timeout=GRACE_S if self.kill_at is None else 0.5)
        self._signal_group(signal.SIGKILL)
        self.proc.wait()
        for f in (self.proc.stdin, self.proc.stdout):
            with contextlib.suppress(OSError):
                if f is not None:
                    f.close()
        return self.proc.returncode

    def close(self) -> None:
        """Stop an idle worker by closing its input."""
        with contextlib.suppress(OSError):
            if self.proc.stdin is not None:
                self.proc.stdin.close()

    def died(self, job: Job, log: str | None) -> dict[str, Any]:
        """The answer for ``job`` when the worker's output ended without one: reap the worker,
        remove the job's temporary files, and say why (as a worker's answer would)."""
        code = self.reap()
        remove_temporaries(job.outputs)
        seconds = round(time.perf_counter() - self.job_started, 4)
        if self.kill_reason == "interrupted":
            return {"status": "interrupted", "code": 0, "reason": "interrupted",
                    "seconds": seconds}
        return {"status": "failed", "code": 3, "seconds": seconds,
                "reason": self.kill_reason or crash_reason(code, log)}

    def startup_error(self) -> str:
        """Why the worker ended before it was ready, in one line: the last line it wrote, or
        how it exited."""
        why = exit_description(self.proc.returncode)
        with contextlib.suppress(OSError):
            text = Path(self.startup_log).read_text(errors="replace").strip().splitlines()
            if text:
                why = text[-1].strip()
        return f"a batch worker failed to start ({why})"


def log_path(logs: str, job: Job) -> str:
    """Where ``job``'s log goes in the folder ``logs``."""
    safe = re.sub(r"[^\w.-]+", "_", job.name)[-60:]
    return os.path.join(logs, f"{job.index:05d}-{safe}.log")


def _last_line(path: str | None) -> str:
    if not path:
        return ""
    with contextlib.suppress(OSError):
        with open(path, "rb") as f:
            f.seek(0, os.SEEK_END)
            f.seek(max(0, f.tell() - 4096))
            lines = [ln.strip() for ln in f.read().decode(errors="replace").splitlines()]
        lines = [ln for ln in lines if ln and not ln.startswith(("File ", "Current thread",
                                                                  "Thread "))]
        if lines:
            return lines[0] if lines[0].startswith("Fatal Python error") else lines[-1]
    return ""


def crash_reason(returncode: int | None, log: str | None) -> str:
    """Why a worker died, from its return code and the fatal error in the job's log."""
    detail = _last_line(log)
    reason = f"worker process crashed ({exit_description(returncode)})"
    return f"{reason}: {detail}" if detail else reason


class Stopper:
    """SIGINT/SIGTERM handlers that only set a flag (restored on exit); main thread only."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self.hard = False
        self._old: dict[int, Any] = {}

    def __enter__(self) -> Stopper:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum: int, frame: Any) -> None:
        if self.signum is not None:
            self.hard = True
        self.signum = signum

    def __exit__(self, *exc: object) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)
