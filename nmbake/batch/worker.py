"""The worker process: runs jobs one after another, each job's output going to its log.

A worker (``python -m nmbake.batch --worker CHAIN``) imports nmbake once, so a job starts in
milliseconds; it reads one JSON line per job on its standard input and answers one JSON line
on its standard output. SIGTERM unwinds the running job (atomic outputs remove their temporary
files) and ends the worker; SIGINT is ignored (the supervisor decides).
"""

from __future__ import annotations

import json
import os
import signal
import sys
import time
from collections.abc import Sequence
from typing import Any

from nmbake.batch.chain import Chain, load_chain
from nmbake.errors import NmbakeError


class _Stop(BaseException):
    """Raised in a worker by SIGTERM: unwinds the job so atomic outputs remove their temp files."""


def run_words(words: Sequence[str], *, cwd: str, chain: Chain,
              threads: int | None = None) -> dict[str, Any]:
    """Run one chain in this process and describe how it went (never raises for a bad job).

    The result has ``status`` (``done``, ``validation_failed`` or ``failed``), ``code`` (the exit
    code the chain would have on its own), ``reason`` (one line, for failures) and ``reports``.
    """
    from nmbake.pipeline import jsonable

    t0 = time.perf_counter()
    result: dict[str, Any] = {"status": "failed", "code": 3, "reason": "", "reports": []}
    try:
        os.chdir(cwd)
        asset = chain.run(words, threads=threads)
        result["reports"] = jsonable(list(asset.reports))
        if asset.failed_validation:
            failed = [r for r in asset.reports if r.get("passed") is False]
            why = failed[0].get("diagnosis") or failed[0].get("failed") or "a check failed"
            result.update(status="validation_failed", code=1,
                          reason=f"{failed[0].get('step', 'validate')}: " + " ".join(
                              str(why if isinstance(why, str) else why).split()))
        else:
            result.update(status="done", code=0)
    except NmbakeError as exc:
        result.update(code=exc.exit_code, reason=" ".join(str(exc).split()))
    except MemoryError:
        result.update(reason="out of memory; try fewer --jobs or a smaller input")
    except Exception as exc:  # noqa: BLE001 - a bug in a step must fail the job, not the worker
        import traceback

        traceback.print_exc()  # into the job's log
        result.update(reason=f"internal error: {type(exc).__name__}: "
                             + " ".join(str(exc).split()))
    result["seconds"] = round(time.perf_counter() - t0, 4)
    return result


def _run_logged(msg: dict[str, Any], chain: Chain, devnull: int) -> dict[str, Any]:
    """Run the job of ``msg`` with this process's stdout and stderr going to its log."""
    log = msg.get("log")
    fd = os.open(log, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644) if log else devnull
    os.dup2(fd, 1)
    os.dup2(fd, 2)
    try:
        result = run_words(msg["words"], cwd=msg["cwd"], chain=chain, threads=msg.get("threads"))
        sys.stdout.flush()
        sys.stderr.flush()
    finally:
        os.dup2(devnull, 1)
        os.dup2(devnull, 2)
        if fd != devnull:
            os.close(fd)
    return result


def main(ref: str) -> None:
    """Run the jobs read from stdin, one JSON line each, with the chain ``ref`` names."""
    import faulthandler

    proto = os.fdopen(os.dup(1), "w", buffering=1, encoding="utf-8")
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the supervisor decides; it sends SIGTERM

    def stop(signum: int, frame: Any) -> None:
        raise _Stop

    signal.signal(signal.SIGTERM, stop)
    faulthandler.enable()
    try:
        chain = load_chain(ref)
        chain.warm()  # jobs then start in milliseconds
        proto.write(json.dumps({"ready": True, "pid": os.getpid()}) + "\n")
        for line in sys.stdin:
            msg = json.loads(line)
            result = _run_logged(msg, chain, devnull)
            proto.write(json.dumps({"id": msg["id"], **result}) + "\n")
    except (_Stop, KeyboardInterrupt, BrokenPipeError):
        os._exit(143)
