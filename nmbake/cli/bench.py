"""``nmbake bench``: speed against accuracy for every method, written into a folder."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from nmbake.cli import cli, progress, say
from nmbake.pipeline import Asset, Step

# task: (runner and markdown in nmbake.bench, or nmbake.bench_encode for encode; chart in
# nmbake.bench_charts; stability table in nmbake.bench_stability)
TASK_TABLE = (
    ("height2normal", "run_height2normal", "markdown_height2normal", "chart_height2normal",
     "h2n_stability"),
    ("tangents", "run_tangents", "markdown_tangents", "chart_tangents", "tan_stability"),
    ("bake", "run_bake", "markdown_bake", "chart_bake", None),
    ("unwrap", "run_unwrap", "markdown_unwrap", "chart_unwrap", None),
    ("encode", "run_encode", "markdown_encode", "chart_encode", None),
)
TASKS = (*(t[0] for t in TASK_TABLE), "all")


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
        import json

        from nmbake import bench, bench_charts, bench_encode, bench_stability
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
            for name, run, markdown, chart, stable in chosen:
                kw = {"size": size} if name == "height2normal" else {}
                where = bench_encode if name == "encode" else bench
                res = getattr(where, run)(quick=quick, progress=note, **kw)
                results[name] = res
                md.append(getattr(where, markdown)(res))
                made = getattr(bench_charts, chart)(res, outdir / f"speed_accuracy_{name}.png")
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
