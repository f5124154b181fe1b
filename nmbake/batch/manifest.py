"""Jobs: read from a manifest or a glob, then checked and planned before any job runs.

A *job* is one chain in the words of the command line (``height2normal h.png -o n.png
validate``), run in a folder (``cwd``). :func:`plan` parses every job with the caller's
:class:`~nmbake.batch.chain.Chain` before any job starts, so an unknown command, a bad option
or a missing input is reported once, up front; the chain also names each job's inputs and
outputs.
"""

from __future__ import annotations

import dataclasses
import glob as globmod
import hashlib
import json
import os
import re
import shlex
import tomllib
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from nmbake import __version__
from nmbake.batch.chain import Chain
from nmbake.errors import InputError, OptionError

PLACEHOLDERS = ("path", "dir", "stem", "name")
_JOB_KEYS = frozenset({"chain", "name", "cwd", "inputs", "outputs", "timeout"})
_PLACEHOLDER = re.compile(r"\{([A-Za-z_]\w*)\}")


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
    data = _read_manifest(p)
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


def _read_manifest(p: Path) -> Any:
    """The parsed TOML or JSON of manifest ``p``."""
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
            return tomllib.loads(text)
        if suffix == ".json":
            return json.loads(text)
        raise OptionError(f"{p}: a manifest is a .toml or .json file")
    except (tomllib.TOMLDecodeError, json.JSONDecodeError) as exc:
        raise OptionError(f"{p}: not valid {suffix[1:].upper()} ({exc})") from None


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


def _strings(value: Any, what: str) -> list[str]:
    if isinstance(value, str):
        return [value]
    if isinstance(value, list) and all(isinstance(v, str) for v in value):
        return list(value)
    raise OptionError(f"{what} must be a string or a list of strings")


def _add_paths(paths: list[str], extra: Any, what: str, cwd: str) -> None:
    """Append the manifest's extra ``inputs`` or ``outputs`` not already in ``paths``."""
    for item in _strings(extra, what):
        path = os.path.normpath(os.path.join(cwd, item))
        if path not in paths:
            paths.append(path)


def _read_job(item: dict[str, Any], chain: Chain) -> tuple[
        list[str], str, list[str], list[str], float | None]:
    """(words, cwd, inputs, outputs, timeout) of one raw job; :class:`OptionError` if bad."""
    unknown = set(item) - _JOB_KEYS - {"_glob"}
    if unknown:
        raise OptionError(f"unknown key {sorted(unknown)[0]!r}; a job has "
                          + ", ".join(sorted(_JOB_KEYS)))
    words_in = item.get("chain")
    if words_in is None:
        raise OptionError("no chain; give the words of a chain, e.g. "
                          "chain = \"height2normal h.png -o n.png\"")
    words = shlex.split(words_in) if isinstance(words_in, str) else _strings(words_in, "chain")
    if "--help" in words or "-h" in words:
        raise OptionError("--help in a job's words; run `nmbake COMMAND --help` alone")
    cwd = str(item.get("cwd") or os.getcwd())
    inputs, outputs = chain.paths(words, cwd)
    _add_paths(inputs, item.get("inputs", []), "inputs", cwd)
    _add_paths(outputs, item.get("outputs", []), "outputs", cwd)
    timeout = item.get("timeout")
    if timeout is not None and (not isinstance(timeout, int | float) or timeout <= 0):
        raise OptionError(f"timeout {timeout!r} is not a positive number of seconds")
    return words, cwd, inputs, outputs, timeout


def plan(raw_jobs: Iterable[dict[str, Any]], *, chain: Chain, source: str = "batch"
         ) -> list[Job]:
    """Check every job and turn it into a :class:`Job`; raise one error naming all problems.

    Usage problems (unknown command or option, bad value, two jobs writing one file) raise
    :class:`OptionError` (exit 2); missing inputs alone raise :class:`InputError` (exit 3).
    """
    jobs: list[Job] = []
    usage: list[str] = []
    missing: list[str] = []
    owner: dict[str, str] = {}
    for i, item in enumerate(raw_jobs):
        label = f"job {i + 1}" + (f" ({item['name']})" if item.get("name") else "")
        try:
            words, cwd, inputs, outputs, timeout = _read_job(item, chain)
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
    _refuse(source, usage, missing)
    if not jobs:
        raise OptionError(f"{source}: no jobs; add [[jobs]] with a chain each")
    return jobs


def _refuse(source: str, usage: list[str], missing: list[str]) -> None:
    """Raise one error naming the first problems, if there are any."""
    problems = usage + missing
    if problems:
        shown = "; ".join(problems[:3])
        more = f" (and {len(problems) - 3} more)" if len(problems) > 3 else ""
        message = f"{source}: {len(problems)} problem{'s' * (len(problems) > 1)} before any " \
                  f"job ran: {shown}{more}"
        raise (OptionError if usage else InputError)(message)
