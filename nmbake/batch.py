"""Many chains at once: jobs from a manifest or a glob, run in supervised worker processes.

A *job* is one chain in the words of the command line (``height2normal h.png -o n.png
validate``), run in a folder (``cwd``). :func:`plan` parses every job with the command line's own
parser before any job starts, so an unknown command, a bad option or a missing input is reported
once, up front. It also finds each job's inputs and outputs from the parsed options (path
arguments are inputs, ``-o``/``--heatmap``/``--miss-mask`` are outputs, and a path an earlier step
of the same chain writes is not an outside input).

Incremental runs: after a job succeeds, the batch records a hash of its words beside each output,
in one small state file per output folder (:data:`STATE_NAME`). A job is skipped when all its
outputs exist, are at least as new as all its inputs, and carry the same hash.

Isolation: every job runs in a long-lived worker process (``python -m nmbake.batch --worker``)
that imported nmbake once, so a crash (a segfault in a native library), an exception or a job
past its timeout fails that job alone; the supervisor restarts the worker and goes on. Workers
speak JSON lines over their standard input and output; a job's own output goes to its log.

Interruption: SIGINT or SIGTERM to the batch stops the workers (SIGTERM, then SIGKILL after a
grace period), removes the temporary files of the jobs that were running (outputs are written
to a temporary file and renamed, so none is ever half written) and records what finished, so
running the batch again does the rest.

Test hooks: the environment variable ``NMBAKE_BATCH_TEST`` (for nmbake's own tests only; never
set it in production) holds comma-separated items a worker obeys before or during a job:
``abort=TEXT`` calls :func:`os.abort` in a job whose words contain TEXT, ``sleep=S`` sleeps S
seconds before each job, and ``slow_write=S`` sleeps S seconds after an image is written to its
temporary file and before it is renamed.
"""

from __future__ import annotations

import contextlib
import dataclasses
import glob as globmod
import hashlib
import json
import os
import re
import select
import shlex
import signal
import subprocess
import sys
import tempfile
import threading
import time
import tomllib
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any

from nmbake import __version__
from nmbake.errors import InputError, NmbakeError, OptionError

STATE_NAME = ".nmbake-batch.json"
"""The state file a batch keeps in every folder it writes outputs to."""

OUTPUT_PARAMS = frozenset({"output", "outdir", "heatmap", "miss_mask"})
"""Names of the commands' path parameters that are outputs; every other path is an input."""

THREAD_PARAMS = ("threads", "processes")
"""Parameters a batch sets to each job's share of the cores when a job does not give them."""

TEST_ENV = "NMBAKE_BATCH_TEST"
GRACE_S = 5.0
PLACEHOLDERS = ("path", "dir", "stem", "name")
_JOB_KEYS = frozenset({"chain", "name", "cwd", "inputs", "outputs", "timeout"})


# --------------------------------------------------------------------------------------------
# Jobs and the plan
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Job:
    """One chain to run.

    Attributes
    ----------
    index : int
        Position in the batch (0-based).
    name : str
        What the summary calls it (the manifest's ``name``, else its first input).
    words : tuple of str
        The chain, as on the command line after ``nmbake``.
    cwd : str
        Absolute folder the words' relative paths are relative to.
    inputs, outputs : tuple of str
        Absolute paths of the job's outside inputs and of its outputs.
    timeout : float or None
        Seconds the job may run.
    key : str
        Hash of the words and nmbake's version; a change reruns the job.
    """

    index: int
    name: str
    words: tuple[str, ...]
    cwd: str
    inputs: tuple[str, ...] = ()
    outputs: tuple[str, ...] = ()
    timeout: float | None = None
    key: str = ""

    def payload(self, threads: int | None) -> dict[str, Any]:
        """The message a worker runs this job from."""
        return {"id": self.index, "name": self.name, "words": list(self.words), "cwd": self.cwd,
                "threads": threads, "timeout": self.timeout, "outputs": list(self.outputs)}


def job_key(words: Sequence[str]) -> str:
    """The hash recorded beside a job's outputs.

    >>> job_key(["height2normal", "a.png", "-o", "b.png"]) == job_key(
    ...     ["height2normal", "a.png", "-o", "b.png"])
    True
    >>> job_key(["a"]) == job_key(["b"])
    False
    """
    text = json.dumps({"nmbake": __version__, "words": list(words)}, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:32]


def load_manifest(path: Path) -> list[dict[str, Any]]:
    """The raw jobs of a TOML or JSON manifest; relative ``cwd`` is relative to its folder.

    A manifest is a table with a list ``jobs`` (TOML: ``[[jobs]]``), each with ``chain`` (a string
    split like a shell line, or a list of words) and optionally ``name``, ``cwd``, ``inputs``,
    ``outputs`` (extra paths, added to those found in the chain) and ``timeout`` (seconds). A top
    level ``timeout`` applies to every job that gives none. A JSON manifest may also be a bare list
    of jobs.
    """
    p = Path(path)
    if p.is_dir():
        raise InputError(f"{p}: is a folder, not a manifest; give a JOBS.toml or JOBS.json file")
    if not p.is_file():
        raise InputError(f"{p}: no such manifest; check the path")
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{p}: cannot read the manifest ({exc})") from None
    suffix = p.suffix.lower()
    try:
        if suffix == ".toml":
            data: Any = tomllib.loads(text)
        elif suffix == ".json":
            data = json.loads(text)
        else:
            raise OptionError(f"{p}: a manifest is a .toml or .json file")
    except (tomllib.TOMLDecodeError, json.JSONDecodeError) as exc:
        raise OptionError(f"{p}: not valid {suffix[1:].upper()} ({exc})") from None
    if isinstance(data, list):
        data = {"jobs": data}
    if not isinstance(data, dict) or not isinstance(data.get("jobs"), list):
        raise OptionError(f"{p}: no list of jobs; write [[jobs]] tables (TOML) or "
                          '{"jobs": [...]} (JSON), each with a chain')
    unknown = set(data) - {"jobs", "timeout"}
    if unknown:
        raise OptionError(f"{p}: unknown key {sorted(unknown)[0]!r} at the top level; "
                          "expected jobs and timeout")
    base = p.resolve().parent
    raw = []
    for i, item in enumerate(data["jobs"]):
        if isinstance(item, str | list):
            item = {"chain": item}
        if not isinstance(item, dict):
            raise OptionError(f"{p}: job {i + 1} is not a table with a chain")
        item = dict(item)
        item["cwd"] = str(base / item["cwd"]) if "cwd" in item else str(base)
        if "timeout" not in item and "timeout" in data:
            item["timeout"] = data["timeout"]
        raw.append(item)
    return raw


_PLACEHOLDER = re.compile(r"\{([A-Za-z_]\w*)\}")


def expand_template(words: Sequence[str], path: str) -> list[str]:
    """Fill ``{path}``, ``{dir}``, ``{stem}`` and ``{name}`` of ``words`` for one matched file.

    >>> expand_template(["height2normal", "{path}", "-o", "{dir}/{stem}_n.png"], "t/rock_h.png")
    ['height2normal', 't/rock_h.png', '-o', 't/rock_h_n.png']
    >>> expand_template(["x", "{name}"], "rock.png")
    ['x', 'rock.png']
    """
    p = Path(path)
    values = {"path": path, "dir": str(p.parent), "stem": p.stem, "name": p.name}

    def fill(m: re.Match[str]) -> str:
        if m.group(1) not in values:
            raise OptionError(f"unknown placeholder {m.group(0)} in the batch words; use "
                              + ", ".join("{" + k + "}" for k in PLACEHOLDERS))
        return values[m.group(1)]

    return [_PLACEHOLDER.sub(fill, w) for w in words]


def jobs_from_glob(pattern: str, words: Sequence[str], cwd: Path | None = None,
                   timeout: float | None = None) -> list[dict[str, Any]]:
    """One raw job per file matching ``pattern`` (``**`` spans folders), sorted by path."""
    if not words:
        raise OptionError("--glob needs the words of a chain after --, e.g. "
                          "--glob 'tex/**/*_h.png' -- height2normal {path} -o {dir}/{stem}_n.png")
    base = Path.cwd() if cwd is None else Path(cwd)
    matches = sorted(m for m in globmod.glob(pattern, root_dir=base, recursive=True)
                     if (base / m).is_file())
    if not matches:
        raise InputError(f"--glob {pattern!r}: no file matches in {base}; check the pattern")
    return [{"chain": expand_template(words, m), "name": m, "cwd": str(base.resolve()),
             "timeout": timeout, "_glob": m} for m in matches]


def _chain_contexts(words: Sequence[str]) -> list[Any]:
    """Parse ``words`` with the command line's own parser: one click context per command."""
    import click

    from nmbake.cli import Settings, cli

    ctx = click.Context(cli, info_name="nmbake", obj=Settings(quiet=True))
    args = list(words)
    if not args:
        raise click.UsageError("the chain is empty; give at least one command")
    if args[0].startswith("-"):
        raise click.UsageError(f"{args[0]}: a job's words start with a command; global "
                               "options (--json, --quiet) belong to the batch")
    contexts = []
    while args:
        name, cmd, args = cli.resolve_command(ctx, args)
        if cmd is None:  # pragma: no cover - resolve_command raises for unknown names
            raise click.UsageError(f"no such command {name!r}")
        if name == "batch":
            raise click.UsageError("a job cannot run batch")
        sub = cmd.make_context(name, args, parent=ctx, allow_extra_args=True,
                               allow_interspersed_args=False)
        contexts.append(sub)
        args, sub.args = sub.args, []
    return [ctx, *contexts]


def chain_paths(words: Sequence[str], cwd: str) -> tuple[list[str], list[str]]:
    """(outside inputs, outputs) of a chain, as absolute paths; raises click's usage errors."""
    import click

    _, *subs = _chain_contexts(words)
    inputs: list[str] = []
    outputs: list[str] = []
    for sub in subs:
        for p in sub.command.params:
            value = sub.params.get(p.name) if p.name else None
            if value is None or not isinstance(p.type, click.Path):
                continue
            path = os.path.normpath(os.path.join(cwd, os.fspath(value)))
            if p.name in OUTPUT_PARAMS:
                if path not in outputs:
                    outputs.append(path)
            elif path not in outputs and path not in inputs:
                inputs.append(path)
    return inputs, outputs


def _strings(value: Any, what: str) -> list[str]:
    if isinstance(value, str):
        return [value]
    if isinstance(value, list) and all(isinstance(v, str) for v in value):
        return list(value)
    raise OptionError(f"{what} must be a string or a list of strings")


def plan(raw_jobs: Iterable[dict[str, Any]], *, source: str = "batch") -> list[Job]:
    """Check every job and turn it into a :class:`Job`; raise one error naming all problems.

    Usage problems (unknown command or option, bad value, two jobs writing one file) raise
    :class:`OptionError` (exit 2); missing inputs alone raise :class:`InputError` (exit 3).
    """
    import click

    jobs: list[Job] = []
    usage: list[str] = []
    missing: list[str] = []
    owner: dict[str, str] = {}
    for i, item in enumerate(raw_jobs):
        label = f"job {i + 1}" + (f" ({item['name']})" if item.get("name") else "")
        try:
            unknown = set(item) - _JOB_KEYS - {"_glob"}
            if unknown:
                raise OptionError(f"unknown key {sorted(unknown)[0]!r}; a job has "
                                  + ", ".join(sorted(_JOB_KEYS)))
            chain = item.get("chain")
            if chain is None:
                raise OptionError("no chain; give the words of a chain, e.g. "
                                  "chain = \"height2normal h.png -o n.png\"")
            words = shlex.split(chain) if isinstance(chain, str) else _strings(chain, "chain")
            if "--help" in words or "-h" in words:
                raise OptionError("--help in a job's words; run `nmbake COMMAND --help` alone")
            cwd = str(item.get("cwd") or os.getcwd())
            try:
                inputs, outputs = chain_paths(words, cwd)
            except click.ClickException as exc:
                raise OptionError(_click_message(exc)) from None
            for extra in _strings(item.get("inputs", []), "inputs"):
                path = os.path.normpath(os.path.join(cwd, extra))
                if path not in inputs:
                    inputs.append(path)
            for extra in _strings(item.get("outputs", []), "outputs"):
                path = os.path.normpath(os.path.join(cwd, extra))
                if path not in outputs:
                    outputs.append(path)
            timeout = item.get("timeout")
            if timeout is not None and (not isinstance(timeout, int | float) or timeout <= 0):
                raise OptionError(f"timeout {timeout!r} is not a positive number of seconds")
        except OptionError as exc:
            usage.append(f"{label}: {exc}")
            continue
        for path in inputs:
            if not os.path.exists(path):
                missing.append(f"{label}: input {path} does not exist")
        for path in outputs:
            if path in owner:
                usage.append(f"{label}: writes {path}, as {owner[path]} does; "
                             "give each job its own outputs")
            owner.setdefault(path, label)
            if path in inputs:
                usage.append(f"{label}: {path} is both an input and an output")
        name = str(item.get("name") or (os.path.relpath(inputs[0], cwd) if inputs else label))
        jobs.append(Job(index=i, name=name, words=tuple(words), cwd=cwd, inputs=tuple(inputs),
                        outputs=tuple(outputs), timeout=None if timeout is None else
                        float(timeout), key=job_key(words)))
    problems = usage + missing
    if problems:
        shown = "; ".join(problems[:3])
        more = f" (and {len(problems) - 3} more)" if len(problems) > 3 else ""
        message = f"{source}: {len(problems)} problem{'s' * (len(problems) > 1)} before any " \
                  f"job ran: {shown}{more}"
        raise (OptionError if usage else InputError)(message)
    if not jobs:
        raise OptionError(f"{source}: no jobs; add [[jobs]] with a chain each")
    return jobs


def _click_message(exc: Exception) -> str:
    fmt = getattr(exc, "format_message", None)
    text = fmt() if callable(fmt) else str(exc)
    return " ".join(str(text).split())


# --------------------------------------------------------------------------------------------
# Incremental state
# --------------------------------------------------------------------------------------------


class State:
    """The hashes recorded beside outputs, one :data:`STATE_NAME` file per output folder.

    Only the supervisor (the process that runs the batch) reads and writes these files; each
    write replaces the file atomically.
    """

    def __init__(self) -> None:
        self._folders: dict[str, dict[str, Any]] = {}
        self._dirty: set[str] = set()
        self.error: str | None = None  # the first state file that could not be written

    def _folder(self, folder: str) -> dict[str, Any]:
        if folder not in self._folders:
            data: dict[str, Any] = {}
            with contextlib.suppress(OSError, ValueError):
                loaded = json.loads(Path(folder, STATE_NAME).read_text(encoding="utf-8"))
                if isinstance(loaded, dict) and isinstance(loaded.get("outputs"), dict):
                    data = loaded["outputs"]
            self._folders[folder] = data
        return self._folders[folder]

    def key(self, output: str) -> str | None:
        folder, name = os.path.split(output)
        entry = self._folder(folder).get(name)
        return entry.get("key") if isinstance(entry, dict) else None

    def is_current(self, job: Job) -> bool:
        """True when ``job`` may be skipped (see the module's notes)."""
        if not job.outputs:
            return False
        try:
            newest_input = max((os.stat(p).st_mtime_ns for p in job.inputs), default=0)
            oldest_output = min(os.stat(p).st_mtime_ns for p in job.outputs)
        except OSError:
            return False
        if oldest_output < newest_input:
            return False
        return all(self.key(p) == job.key for p in job.outputs)

    def forget(self, job: Job) -> None:
        for output in job.outputs:
            folder, name = os.path.split(output)
            if self._folder(folder).pop(name, None) is not None:
                self._dirty.add(folder)

    def record(self, job: Job) -> None:
        for output in job.outputs:
            folder, name = os.path.split(output)
            self._folder(folder)[name] = {"key": job.key, "chain": shlex.join(job.words)}
            self._dirty.add(folder)

    def flush(self) -> None:
        """Write every changed folder's state file; a folder that cannot be written keeps its
        old file (so its jobs run again next time) and the first failure is kept in
        :attr:`error` for the summary, one line."""
        from nmbake.io.files import atomic_output

        for folder in sorted(self._dirty):
            if not os.path.isdir(folder):
                self._dirty.discard(folder)
                continue
            text = json.dumps({"nmbake": __version__, "outputs": self._folders[folder]},
                              indent=1, sort_keys=True)
            try:
                with atomic_output(Path(folder, STATE_NAME)) as tmp:
                    tmp.write_text(text, encoding="utf-8")
            except NmbakeError as exc:
                self.error = self.error or f"batch state: {exc}"
                continue
            self._dirty.discard(folder)


def remove_temporaries(outputs: Iterable[str]) -> int:
    """Delete the temporary files a killed job may have left beside its outputs.

    They are named as :func:`nmbake.io.files.atomic_output` names them:
    ``.STEM.XXXXXXXX.tmpSUFFIX`` in the output's folder.
    """
    removed = 0
    for output in outputs:
        p = Path(output)
        if not p.parent.is_dir():
            continue
        pattern = f".{globmod.escape(p.stem)}.*.tmp{globmod.escape(p.suffix)}"
        for tmp in p.parent.glob(pattern):
            with contextlib.suppress(OSError):
                tmp.unlink()
                removed += 1
    return removed


# --------------------------------------------------------------------------------------------
# The worker process
# --------------------------------------------------------------------------------------------


class _Stop(BaseException):
    """Raised in a worker by SIGTERM: unwinds the job so atomic outputs remove their temp files."""


def _test_hooks() -> dict[str, str]:
    hooks = {}
    for item in os.environ.get(TEST_ENV, "").split(","):
        key, sep, value = item.partition("=")
        if sep:
            hooks[key.strip()] = value.strip()
    return hooks


def _install_slow_write(seconds: float) -> None:
    """Test hook: hold each image write between its temporary file and the rename."""
    import nmbake.io.images as images

    original = images.atomic_output

    @contextlib.contextmanager
    def slow(path: Path, **kw: Any) -> Iterator[Path]:
        with original(path, **kw) as tmp:
            yield tmp
            time.sleep(seconds)

    images.atomic_output = slow  # type: ignore[assignment]


def run_words(words: Sequence[str], *, cwd: str, threads: int | None = None) -> dict[str, Any]:
    """Run one chain in this process and describe how it went (never raises for a bad job).

    The result has ``status`` (``done``, ``validation_failed`` or ``failed``), ``code`` (the exit
    code the chain would have on its own), ``reason`` (one line, for failures) and ``reports``.
    """
    import click

    from nmbake.pipeline import jsonable, run_chain

    t0 = time.perf_counter()
    result: dict[str, Any] = {"status": "failed", "code": 3, "reason": "", "reports": []}
    try:
        os.chdir(cwd)
        root, *subs = _chain_contexts(words)
        with root:
            steps = []
            for sub in subs:
                for name in THREAD_PARAMS:
                    if threads and name in sub.params and sub.params[name] is None:
                        sub.params[name] = threads
                with sub:
                    steps.append(sub.command.invoke(sub))
            asset = run_chain(steps)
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
    except click.exceptions.Exit as exc:
        code = int(exc.exit_code or 0)
        result.update(status="done" if code == 0 else "failed", code=code,
                      reason="" if code == 0 else f"exited with code {code}")
    except click.ClickException as exc:
        result.update(code=exc.exit_code, reason=_click_message(exc))
    except MemoryError:
        result.update(reason="out of memory; try fewer --jobs or a smaller input")
    except Exception as exc:  # noqa: BLE001 - a bug in a step must fail the job, not the worker
        import traceback

        traceback.print_exc()  # into the job's log
        result.update(reason=f"internal error: {type(exc).__name__}: "
                             + " ".join(str(exc).split()))
    result["seconds"] = round(time.perf_counter() - t0, 4)
    return result


def _worker_main() -> None:
    """``python -m nmbake.batch --worker``: run the jobs read from stdin, one JSON line each."""
    import faulthandler

    proto = os.fdopen(os.dup(1), "w", buffering=1, encoding="utf-8")
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the supervisor decides; it sends SIGTERM

    def stop(signum: int, frame: Any) -> None:
        raise _Stop

    signal.signal(signal.SIGTERM, stop)
    faulthandler.enable()
    hooks = _test_hooks()
    try:
        # Import once what the commands' steps import lazily: jobs then start in milliseconds.
        import nmbake.cli

        nmbake.cli.load_commands()
        for name in ("numpy", "nmbake.io.images", "nmbake.heightmap", "nmbake.encoding",
                     "nmbake.compat", "nmbake.validate"):
            with contextlib.suppress(ImportError):
                __import__(name)
        if "slow_write" in hooks:
            _install_slow_write(float(hooks["slow_write"]))
        proto.write(json.dumps({"ready": True, "pid": os.getpid()}) + "\n")
        for line in sys.stdin:
            msg = json.loads(line)
            log = msg.get("log")
            fd = os.open(log, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644) if log else devnull
            os.dup2(fd, 1)
            os.dup2(fd, 2)
            try:
                if "sleep" in hooks:
                    time.sleep(float(hooks["sleep"]))
                if "abort" in hooks and any(hooks["abort"] in w for w in msg["words"]):
                    os.abort()
                result = run_words(msg["words"], cwd=msg["cwd"], threads=msg.get("threads"))
                sys.stdout.flush()
                sys.stderr.flush()
            finally:
                os.dup2(devnull, 1)
                os.dup2(devnull, 2)
                if fd != devnull:
                    os.close(fd)
            proto.write(json.dumps({"id": msg["id"], **result}) + "\n")
    except (_Stop, KeyboardInterrupt, BrokenPipeError):
        os._exit(143)


# --------------------------------------------------------------------------------------------
# Supervising workers
# --------------------------------------------------------------------------------------------


def _signal_name(returncode: int | None) -> str:
    if returncode is None:
        return "still running"
    if returncode < 0:
        try:
            return f"killed by {signal.Signals(-returncode).name}"
        except ValueError:
            return f"killed by signal {-returncode}"
    return f"exited with code {returncode}"


class Slot:
    """One worker process and the job it runs; restarted by its owner when it dies."""

    def __init__(self, log_dir: str) -> None:
        self.log_dir = log_dir
        self.started = time.perf_counter()
        self.startup_log = os.path.join(log_dir, f"worker-{id(self):x}-{time.time_ns()}.log")
        with open(self.startup_log, "wb") as err:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "nmbake.batch", "--worker"],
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

    def startup_error(self) -> str:
        with contextlib.suppress(OSError):
            text = Path(self.startup_log).read_text(errors="replace").strip().splitlines()
            if text:
                return text[-1].strip()
        return _signal_name(self.proc.returncode)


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


def _crash_reason(returncode: int | None, log: str | None) -> str:
    detail = _last_line(log)
    reason = f"worker process crashed ({_signal_name(returncode)})"
    return f"{reason}: {detail}" if detail else reason


# --------------------------------------------------------------------------------------------
# The batch
# --------------------------------------------------------------------------------------------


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
            d["signal"] = signal.Signals(self.interrupted_by).name
        d["passed"] = self.exit_code == 0
        if details:
            d["results"] = [o.as_dict() for o in self.outcomes]
        return d


class _Stopper:
    """SIGINT/SIGTERM handlers that only set a flag (restored on exit); main thread only."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self.hard = False
        self._old: dict[int, Any] = {}

    def __enter__(self) -> _Stopper:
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


def default_jobs() -> int:
    """All the cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


Callback = Callable[[Outcome, int, int], None]


def run_batch(jobs: Sequence[Job], *, workers: int | None = None, force: bool = False,
              threads: int | None = None, log_dir: str | None = None,
              scheduler: str | None = None, on_outcome: Callback | None = None) -> Summary:
    """Run ``jobs`` (from :func:`plan`): skip the current ones, run the rest, summarise.

    ``workers`` defaults to all cores; ``threads`` (each job's share of the cores, given to
    commands with a ``--threads``/``--processes`` option) to cores // workers, and to 1 on a
    Dask cluster (where each worker thread runs a job). ``on_outcome`` is
    called with each outcome and the counts finished and total, as they come.
    """
    t0 = time.perf_counter()
    state = State()
    outcomes: dict[int, Outcome] = {}
    todo: list[Job] = []
    total = len(jobs)
    for job in jobs:
        if not force and state.is_current(job):
            outcomes[job.index] = Outcome(job, "skipped", reason="outputs up to date")
            if on_outcome:
                on_outcome(outcomes[job.index], len(outcomes), total)
        else:
            todo.append(job)
    for job in todo:  # a batch makes its output folders
        for out in job.outputs:
            os.makedirs(os.path.dirname(out), exist_ok=True)
    keep_logs = log_dir is not None
    logs = log_dir or tempfile.mkdtemp(prefix="nmbake-batch-")
    os.makedirs(logs, exist_ok=True)
    summary = Summary([], 0.0, scheduler=scheduler)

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

    try:
        with _Stopper() as stopper:
            if todo and scheduler:
                n = _run_dask(todo, scheduler, threads, logs, keep_logs, finish, stopper, state)
            elif todo:
                n = min(workers or default_jobs(), len(todo))
                share = threads or max(1, default_jobs() // n)
                summary.worker_start_seconds = _run_local(
                    todo, n, share, logs, keep_logs, finish, stopper, state)
            else:
                n = 0
            summary.workers = n
            summary.interrupted_by = stopper.signum
    finally:
        state.flush()
        summary.state_error = state.error
        if not keep_logs:
            import shutil

            shutil.rmtree(logs, ignore_errors=True)
    for job in jobs:
        outcomes.setdefault(job.index, Outcome(job, "not_started"))
    summary.outcomes = [outcomes[j.index] for j in jobs]
    summary.seconds = time.perf_counter() - t0
    return summary


def _log_path(logs: str, job: Job) -> str:
    safe = re.sub(r"[^\w.-]+", "_", job.name)[-60:]
    return os.path.join(logs, f"{job.index:05d}-{safe}.log")


def _outcome(job: Job, msg: dict[str, Any], log: str | None) -> Outcome:
    return Outcome(job, msg.get("status", "failed"), reason=msg.get("reason", ""),
                   code=int(msg.get("code", 3)), seconds=float(msg.get("seconds", 0.0)),
                   reports=msg.get("reports") or [], log=log)


def _run_local(todo: Sequence[Job], n: int, threads: int, logs: str, keep_logs: bool,
               finish: Callable[[Outcome], None], stopper: _Stopper, state: State) -> float | None:
    """Supervise ``n`` workers over ``todo``; returns the slowest worker start-up, seconds."""
    pending = deque(todo)
    slots = [Slot(logs) for _ in range(n)]
    startup: list[float] = []
    last_flush = time.perf_counter()
    stopping = False
    try:
        while True:
            if stopper.signum is not None and not stopping:
                stopping = True
                pending.clear()
                for s in slots:
                    if s.job is not None:
                        s.terminate("interrupted", grace=0.0 if stopper.hard else GRACE_S)
                    else:
                        s.close()
            if stopping and stopper.hard:
                for s in slots:
                    s.terminate("interrupted", grace=0.0)
            for s in slots:
                if s.idle and pending:
                    job = pending.popleft()
                    s.send(job, threads, _log_path(logs, job))
            live = [s for s in slots if not s.dead]
            if not live:
                break
            if not pending and all(s.job is None for s in live) and not stopping:
                for s in live:
                    s.close()
                stopping = True
            now = time.perf_counter()
            for s in live:
                if s.job is not None and s.deadline is not None and now >= s.deadline:
                    s.terminate(f"timed out after {s.job.timeout:g} s")
                s.enforce()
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
                        startup.append(s.ready_seconds)
                    elif s.job is not None and msg.get("id") == s.job.index:
                        # A result that beat its timeout or the interruption still counts.
                        job, s.job = s.job, None
                        finish(_outcome(job, msg, _log_path(logs, job)))
                if s.dead:
                    _bury(s, slots, pending, logs, finish, stopping)
            if time.perf_counter() - last_flush > 1.0:
                state.flush()
                last_flush = time.perf_counter()
    finally:
        for s in slots:
            if not s.dead:
                s.terminate("stopped", grace=0.0)
                s.reap()
    return max(startup) if startup else None


def _bury(s: Slot, slots: list[Slot], pending: deque[Job], logs: str,
          finish: Callable[[Outcome], None], stopping: bool) -> None:
    """A worker's output ended: account for its job, clean up, start a replacement if needed."""
    code = s.reap()
    job = s.job
    if job is not None:
        remove_temporaries(job.outputs)
        log = _log_path(logs, job)
        if s.kill_reason == "interrupted":
            finish(Outcome(job, "interrupted", reason="interrupted", code=0,
                           seconds=round(time.perf_counter() - s.job_started, 4), log=log))
        else:
            reason = s.kill_reason or _crash_reason(code, log)
            finish(Outcome(job, "failed", reason=reason, code=3,
                           seconds=round(time.perf_counter() - s.job_started, 4), log=log))
        s.job = None
    elif not s.ready and not stopping:
        raise NmbakeError(f"a batch worker failed to start ({s.startup_error()}); "
                          "check that `python -m nmbake.batch --worker` runs")
    if pending and not stopping:
        slots[slots.index(s)] = Slot(logs)


# --------------------------------------------------------------------------------------------
# Dask
# --------------------------------------------------------------------------------------------

_local = threading.local()


def run_job_isolated(payload: dict[str, Any], stop_event: str | None = None,
                     log_dir: str | None = None) -> dict[str, Any]:
    """Run one job in this thread's worker process (started on first use) and wait for it.

    This is what a Dask task runs on a cluster worker: the job itself still runs in a child
    process, so a crash or a timeout fails the job, not the Dask worker. When ``stop_event``
    names a :class:`distributed.Event` and it is set, the job is stopped (as by SIGTERM).
    """
    logs = log_dir or getattr(_local, "logs", None)
    if logs is None or not os.path.isdir(logs):
        logs = _local.logs = tempfile.mkdtemp(prefix="nmbake-worker-")
    if log_dir:
        os.makedirs(log_dir, exist_ok=True)
    slot: Slot | None = getattr(_local, "slot", None)
    if slot is None or slot.dead or slot.proc.poll() is not None:
        slot = _local.slot = Slot(logs)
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
                return {"status": "failed", "code": 3, "reason":
                        f"a batch worker failed to start ({slot.startup_error()})"}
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
    log = _log_path(logs, job)
    slot.send(job, threads, log)
    last_check = time.perf_counter()
    try:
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
                code = slot.reap()
                _local.slot = None
                remove_temporaries(job.outputs)
                if slot.kill_reason == "interrupted":
                    return {"status": "interrupted", "code": 0, "reason": "interrupted"}
                return {"status": "failed", "code": 3,
                        "reason": slot.kill_reason or _crash_reason(code, log)}
    finally:
        if not log_dir:
            with contextlib.suppress(OSError):
                os.unlink(log)


def _run_dask(todo: Sequence[Job], address: str, threads: int | None, logs: str,
              keep_logs: bool, finish: Callable[[Outcome], None], stopper: _Stopper,
              state: State) -> int:
    """Submit ``todo`` to the Dask scheduler at ``address``; returns the cluster's worker count."""
    try:
        from distributed import Client, Event, as_completed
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
        futures = {}
        for job in todo:
            fut = client.submit(run_job_isolated, job.payload(threads), stop_name,
                                logs if keep_logs else None,
                                key=f"nmbake-job-{job.index}-{tag}", pure=False, retries=0)
            futures[fut] = job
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
                if fut.status == "finished":
                    msg = fut.result()
                elif fut.status == "cancelled":
                    continue
                else:
                    exc = fut.exception()
                    msg = {"status": "failed", "code": 3,
                           "reason": f"dask: {type(exc).__name__}: {' '.join(str(exc).split())}"}
                if msg.get("status") in ("interrupted", "not_started"):
                    finish(Outcome(job, msg["status"], reason="interrupted"))
                else:
                    finish(_outcome(job, msg, None))
            if time.perf_counter() - last_flush > 1.0:
                state.flush()
                last_flush = time.perf_counter()
        for fut in remaining:
            fut.cancel()
        return n
    finally:
        with contextlib.suppress(Exception):
            client.close(timeout=5)


if __name__ == "__main__":
    if sys.argv[1:] == ["--worker"]:
        _worker_main()
    else:
        sys.exit("usage: python -m nmbake.batch --worker  (started by `nmbake batch`)")
