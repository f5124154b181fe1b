"""``nmbake bench``: speed against accuracy for every method, written into a folder."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from nmbake.bench import TASK_TABLE
from nmbake.bench import TASKS as BENCH_TASKS
from nmbake.cli import cli, progress, say
from nmbake.pipeline import Asset, Step

# the task table and the modules are in nmbake.bench (it imports nothing heavy)
TASKS = (*BENCH_TASKS, "all")


@cli.command(
    "bench",
    short_help="Measure speed against accuracy for every method.",
    epilog="""\b
Examples:
  nmbake bench height2normal -o bench-out
  nmbake bench all -o docs/bench --quick
""",
)
@click.argument("task", type=click.Choice(TASKS), default="all", required=False)
@click.option("-o", "--output", "outdir", type=click.Path(path_type=Path, file_okay=False),
              required=True, help="Folder for results.json, results.md and the charts.")
@click.option("--size", type=click.IntRange(64, 16384), default=None,
              help="Side of the speed test image (default 8192; 1024 with --quick).")
@click.option("--quick", is_flag=True, help="Small sizes: under a minute, for CI.")
def bench_command(task: str, outdir: Path, size: int | None, quick: bool) -> Step:
    """Measure speed against accuracy for every method; write tables and charts to a folder."""

    def step(asset: Asset) -> Asset:
        import importlib
        import json

        from nmbake import bench
        from nmbake.bench import charts as bench_charts
        from nmbake.bench import stability as bench_stability
        from nmbake.pipeline import jsonable

        bench_charts.pyplot()  # charts are what this is for: no matplotlib, no run
        outdir.mkdir(parents=True, exist_ok=True)
        results: dict[str, Any] = {"machine": bench.machine(), "quick": quick}
        run_line = f"nmbake bench {task} -o {outdir}" + (" --quick" if quick else "")
        md = ["# nmbake bench", "", f"Made by `{run_line}` ("
              + ("quick: small sizes, for CI" if quick else "full sizes") + ").", "",
              f"Machine: {results['machine']}", ""]
        charts = []
        stability: list[str] = []
        chosen = [t for t in TASK_TABLE if task in (t[0], "all")]
        # One bar over the phases (a task's measurements, then its stability table); the
        # phase names go to stdout only when no bar is shown.
        with progress("bench", sum(2 if t[4] else 1 for t in chosen)) as bar:
            note = (lambda _m: None) if bar else say
            for name, measure, markdown, figure, stable in chosen:
                kw = {"size": size} if name == "height2normal" else {}
                where = importlib.import_module(f"nmbake.bench.{name}")
                res = getattr(where, measure)(quick=quick, progress=note, **kw)
                results[name] = res
                md.append(getattr(where, markdown)(res))
                made = bench_charts.save(getattr(bench_charts, figure)(res),
                                         outdir / f"speed_accuracy_{name}.png")
                charts.append(made)
                md.append(f"![{name}: speed against accuracy]({made.name})\n")
                if bar:
                    bar(1)
                if stable:
                    note(f"{name} stability")
                    stability.append(bench_stability.markdown_stability(
                        f"{name} (method by failure case)", getattr(bench_stability, stable)()))
                    if bar:
                        bar(1)
        write_text(outdir / "results.json", json.dumps(jsonable(results), indent=2) + "\n")
        write_text(outdir / "results.md", "\n".join(md))
        write_text(outdir / "stability.md",
            "# nmbake stability\n\nEach cell ran: ok (with what was measured), fallback (and "
            "which), poor (valid output, large error), refused (a clean error, and its exit "
            "code) or fails (and how).\n\n" + "\n".join(stability))
        say(f"bench: wrote {outdir / 'results.md'}" + "".join(f", {c}" for c in charts))
        return asset.with_report({"step": "bench", "task": task, "output": outdir,
                                  "charts": charts, "results": results})

    return step


def write_text(path: Path, text: str) -> None:
    """Write a table atomically (a full disk is one OutputError, no partial file)."""
    from nmbake.io.files import atomic_output

    with atomic_output(path) as tmp:
        tmp.write_text(text)
