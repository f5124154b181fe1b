"""``nmbake batch``: many chains from a manifest or a glob, on all cores or a Dask cluster."""

from __future__ import annotations

import contextlib
import json
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

from nmbake import __version__
from nmbake.cli import Settings, cli, load_commands, settings
from nmbake.errors import OptionError
from nmbake.pipeline import Asset, Step

if TYPE_CHECKING:  # pragma: no cover - typing only
    from nmbake.batch import Job, Outcome, Summary

TEMPLATE_KEY = "nmbake.batch.words"

def output_params(command: click.Command) -> frozenset[str]:
    """The names of ``command``'s path parameters that are outputs (the ``writes`` of its
    :data:`~nmbake.cli.CHAIN_IO` entry; ``bench``'s ``outdir``); every other path is an input."""
    from nmbake.cli import CHAIN_IO

    io = CHAIN_IO.get(command.name or "")
    return frozenset(io.writes) if io is not None else frozenset({"outdir"})

THREAD_PARAMS = ("threads", "processes")
"""Parameters a batch sets to each job's share of the cores when a job does not give them."""


class ClickChain:
    """A batch job's words, read and run by this command line's own parser.

    This is the :class:`nmbake.batch.Chain` that ``nmbake batch`` passes to the batch; its
    workers rebuild it by name (``nmbake.cli.batch:ClickChain``).
    """

    def paths(self, words: Sequence[str], cwd: str) -> tuple[list[str], list[str]]:
        """(outside inputs, outputs) of a chain, as absolute paths.

        Path arguments are inputs, the paths a command writes (:func:`output_params`: ``-o``,
        ``--heatmap``, ``--miss-mask``, ``--roughness-out``) are outputs, and a path an earlier
        step of the same chain writes is not an outside input. ``-`` (``FORMAT:-`` for an
        output) is refused: :class:`OptionError`.
        """
        from nmbake.io.files import is_stdio

        try:
            _, *subs = chain_contexts(words)
        except click.ClickException as exc:
            raise OptionError(_click_message(exc)) from None
        inputs: list[str] = []
        outputs: list[str] = []
        for sub in subs:
            writes = output_params(sub.command)
            for p in sub.command.params:
                value = sub.params.get(p.name) if p.name else None
                if value is None or not isinstance(p.type, click.Path):
                    continue
                if str(value) == "-" or (p.name in writes and is_stdio(value)):
                    # A worker's standard output is the job's log and its input the job
                    # messages: -o - was "done" with the map in the log, - read the messages.
                    raise OptionError(f"{sub.info_name}: {value}: a batch job cannot use "
                                      "standard input or output; give it file names")
                path = os.path.normpath(os.path.join(cwd, os.fspath(value)))
                if p.name in writes:
                    if path not in outputs:
                        outputs.append(path)
                elif path not in outputs and path not in inputs:
                    inputs.append(path)
        return inputs, outputs

    def run(self, words: Sequence[str], *, threads: int | None) -> Asset:
        """Parse, build and run the chain's steps; click's exits become batch errors."""
        from nmbake.batch import ChainExit
        from nmbake.pipeline import run_chain

        try:
            root, *subs = chain_contexts(words)
            with root:
                steps = []
                for sub in subs:
                    for name in THREAD_PARAMS:
                        if threads and name in sub.params and sub.params[name] is None:
                            sub.params[name] = threads
                    with sub:
                        steps.append(sub.command.invoke(sub))
                return run_chain(steps)
        except click.exceptions.Exit as exc:
            code = int(exc.exit_code or 0)
            if code == 0:
                return Asset()
            raise ChainExit(f"exited with code {code}", code) from None
        except click.ClickException as exc:
            raise ChainExit(_click_message(exc), exc.exit_code) from None

    def warm(self) -> None:
        """Import what the commands' steps import lazily: jobs then start in milliseconds."""
        load_commands()
        for name in ("numpy", "nmbake.io.images", "nmbake.heightmap", "nmbake.encoding",
                     "nmbake.compat", "nmbake.validate"):
            with contextlib.suppress(ImportError):
                __import__(name)


def chain_contexts(words: Sequence[str]) -> list[click.Context]:
    """Parse ``words`` with the command line's own parser: one click context per command."""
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


def _click_message(exc: Exception) -> str:
    fmt = getattr(exc, "format_message", None)
    text = fmt() if callable(fmt) else str(exc)
    return " ".join(str(text).split())


class BatchCommand(click.Command):
    """``batch`` takes every word after it: its own options, then ``--`` and a chain's words.

    The words after ``--`` name commands, which must not end ``batch`` the way they end a
    chained command, so this command never shares the line with another.
    """

    def parse_args(self, ctx: click.Context, args: list[str]) -> list[str]:
        if "--" in args:
            cut = args.index("--")
            args, words = args[:cut], args[cut + 1:]
        else:
            words = []
        ctx.meta[TEMPLATE_KEY] = words
        ctx.allow_interspersed_args = True
        super().parse_args(ctx, args)
        if ctx.args:
            raise click.UsageError(
                f"unexpected {ctx.args[0]!r}; batch runs alone: put a chain's words after --",
                ctx=ctx)
        return []


class _Bar:
    """One line on stderr: done/skipped/failed of total and the time, redrawn as jobs finish."""

    def __init__(self, total: int, enabled: bool) -> None:
        self.total, self.enabled = total, enabled
        self.t0 = time.perf_counter()
        self.counts = {"done": 0, "skipped": 0, "failed": 0}

    def clear(self) -> None:
        if self.enabled:
            sys.stderr.write("\r\x1b[K")

    def draw(self, finished: int) -> None:
        if not self.enabled:
            return
        width = 30
        filled = width * finished // max(1, self.total)
        c = self.counts
        sys.stderr.write(
            f"\rbatch [{'#' * filled}{'-' * (width - filled)}] {finished}/{self.total}  "
            f"{c['done']} done, {c['skipped']} skipped, {c['failed']} failed  "
            f"{time.perf_counter() - self.t0:.0f} s\x1b[K")
        sys.stderr.flush()


@cli.command(
    "batch",
    cls=BatchCommand,
    short_help="Run many chains (a manifest or a glob) on all cores or a Dask cluster.",
    epilog="""\b
Examples:
  nmbake batch jobs.toml --jobs 4
  nmbake batch --glob 'tex/**/*_h.png' -- height2normal {path} -o {dir}/{stem}_n.png validate
  nmbake --json batch jobs.json --scheduler tcp://farm-head:8786
\b
jobs.toml:
  [[jobs]]
  chain = "height2normal rock_h.png -o rock_n.png validate"
See docs/batch.md.
""",
)
@click.argument("manifest", required=False, type=click.Path(path_type=Path, dir_okay=False))
@click.option("--glob", "pattern", default=None, metavar="PATTERN",
              help="One job per matching file (** spans folders); the chain's words follow --, "
                   "with {path}, {dir}, {stem}, {name}.")
@click.option("--jobs", "-j", "workers", type=click.IntRange(1, 1024), default=None,
              help="Worker processes (default: all cores).")
@click.option("--force", is_flag=True, help="Run every job, even those whose outputs are current.")
@click.option("--timeout", type=click.FloatRange(0, min_open=True), default=None, metavar="S",
              help="Seconds a job may run before it is stopped and counted failed.")
@click.option("--threads-per-job", "threads", type=click.IntRange(1, 256), default=None,
              help="Threads for commands with --threads/--processes (default: cores / jobs).")
@click.option("--log-dir", type=click.Path(path_type=Path, file_okay=False), default=None,
              help="Keep each job's log (its output, warnings, tracebacks) in this folder.")
@click.option("--scheduler", default=None, metavar="tcp://HOST:PORT",
              help="Run the jobs on this Dask distributed scheduler (pip install 'nmbake[dask]').")
@click.option("--dry-run", is_flag=True, help="List the jobs and whether each would run; run none.")
def batch_command(manifest: Path | None, pattern: str | None, **kw: Any) -> Step:
    """Run many chains, each in its own worker process, skipping those already done.

    A job is a chain in the words of the command line. A job whose outputs are newer than its
    inputs and whose words are unchanged is skipped. A failed job never stops the others; the
    exit code is 3 when any failed, 1 when only validations failed, 130/143 when interrupted.
    """
    words = click.get_current_context().meta.get(TEMPLATE_KEY, [])

    def step(asset: Asset) -> Asset:
        if asset.reports:
            raise OptionError("batch runs alone: give the other commands as a job's words")
        return run_batch_command(manifest, pattern, words, **kw)

    return step


def run_batch_command(manifest: Path | None, pattern: str | None, words: list[str], *,
                      workers: int | None, force: bool, timeout: float | None,
                      threads: int | None, log_dir: Path | None, scheduler: str | None,
                      dry_run: bool) -> Asset:
    """Plan, run and report; exits with the batch's code (never returns normally)."""
    from nmbake import batch

    chain = ClickChain()
    jobs = _plan(manifest, pattern, words, timeout, chain)
    s = settings()
    ctx = click.get_current_context()
    if dry_run:
        _dry_run(jobs, force, s)
        ctx.exit(0)

    human = not (s.json or s.quiet)
    bar = _Bar(len(jobs), enabled=human and sys.stderr.isatty())

    def on_outcome(outcome: Outcome, finished: int, total: int) -> None:
        key = {"validation_failed": "failed"}.get(outcome.status, outcome.status)
        if key in bar.counts:
            bar.counts[key] += 1
        if human and outcome.status != "skipped":
            bar.clear()
            line = f"{outcome.status:>17}  [{finished}/{total}] {outcome.job.name}"
            if outcome.status in ("done", "validation_failed", "failed"):
                line += f" ({outcome.seconds:.2f} s)"
            if outcome.reason and outcome.status != "done":
                line += f": {outcome.reason}"
            click.echo(line)
        bar.draw(finished)

    summary = batch.run_batch(
        jobs, chain=chain, workers=workers, force=force, threads=threads,
        log_dir=None if log_dir is None else str(log_dir.resolve()),
        scheduler=scheduler, on_outcome=on_outcome)
    bar.clear()
    _report(summary, s, scheduler)
    ctx.exit(summary.exit_code)
    raise AssertionError("unreachable")  # pragma: no cover


def _plan(manifest: Path | None, pattern: str | None, words: list[str],
          timeout: float | None, chain: ClickChain) -> list[Job]:
    """The checked jobs of the manifest or of the glob and its words."""
    from nmbake import batch

    if (manifest is None) == (pattern is None):
        raise OptionError("give a manifest (JOBS.toml or JOBS.json) or --glob PATTERN -- WORDS")
    if manifest is not None and words:
        raise OptionError("words after -- go with --glob; a manifest holds its own chains")
    if manifest is not None:
        raw = batch.load_manifest(manifest)
        if timeout is not None:
            for item in raw:
                item.setdefault("timeout", timeout)
        source = str(manifest)
    else:
        assert pattern is not None
        raw = batch.jobs_from_glob(pattern, words, timeout=timeout)
        source = f"--glob {pattern}"
    jobs = batch.plan(raw, chain=chain, source=source)
    if pattern is not None:
        # A glob that also matches what its jobs write (on a rerun) must not bake the outputs.
        produced = {out for job in jobs for out in job.outputs}
        jobs = [j for j in jobs if not set(j.inputs) & produced]
    return jobs


def _dry_run(jobs: list[Job], force: bool, s: Settings) -> None:
    """List the jobs and whether each would run."""
    from nmbake import batch

    state = batch.State()
    rows = [{"name": j.name, "chain": j.words, "inputs": j.inputs, "outputs": j.outputs,
             "would": "run" if force or not state.is_current(j) else "skip"} for j in jobs]
    if s.json:
        click.echo(json.dumps({"version": __version__, "steps": [
            {"step": "batch", "dry_run": True, "jobs": rows}]}, indent=2))
    elif not s.quiet:
        for r in rows:
            click.echo(f"{r['would']:4}  {r['name']}: nmbake {' '.join(r['chain'])}")


def _report(summary: Summary, s: Settings, scheduler: str | None) -> None:
    """The summary: JSON, or a line and the failures, or (quiet) the failures on stderr."""
    if s.json:
        click.echo(json.dumps({"version": __version__, "steps": [summary.as_dict()]}, indent=2))
    elif not s.quiet:
        d = summary.as_dict(details=False)
        where = f" on {scheduler}" if scheduler else ""
        text = (f"batch: {d['jobs']} jobs{where}: {d['done']} done, {d['skipped']} skipped, "
                f"{d['failed'] + d['validation_failed']} failed")
        if d["validation_failed"]:
            text += f" ({d['validation_failed']} in validation)"
        if summary.interrupted_by is not None:
            text += f", interrupted by {d['signal']} ({d['interrupted']} stopped, " \
                    f"{d['not_started']} not started; run it again to finish)"
        click.echo(f"{text} in {summary.seconds:.1f} s")
        for o in summary.outcomes:
            if o.status in ("failed", "validation_failed"):
                click.echo(f"  failed: {_named(o)}")
    if s.quiet and summary.exit_code == 3:
        for o in summary.outcomes:
            if o.status == "failed":
                click.echo(f"nmbake: batch: {_named(o)}", err=True)
    if summary.state_error:
        click.echo(f"nmbake: error: {summary.state_error}", err=True)


def _named(outcome: Outcome) -> str:
    """``name: reason``, without the name twice when the reason starts with it."""
    name, reason = outcome.job.name, outcome.reason
    return reason if reason.startswith(name) else f"{name}: {reason}"
