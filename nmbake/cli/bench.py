"""``nmbake bench``: speed against accuracy for every method, written into a folder."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from nmbake.cli import cli, say
from nmbake.pipeline import Asset, Step

TASKS = ("height2normal", "tangents", "bake", "all")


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

        from nmbake import bench
        from nmbake.pipeline import jsonable

        outdir.mkdir(parents=True, exist_ok=True)
        results: dict[str, Any] = {"machine": bench.machine(), "quick": quick}
        md = ["# nmbake bench", "", f"Machine: {results['machine']}", ""]
        charts = []
        stability: list[str] = []
        if task in ("height2normal", "all"):
            res = bench.run_height2normal(quick=quick, size=size, progress=say)
            results["height2normal"] = res
            md.append(bench.markdown_height2normal(res))
            chart = bench.chart_height2normal(res, outdir / "speed_accuracy_height2normal.png")
            if chart:
                charts.append(chart)
            say("height2normal stability")
            stability.append(bench.markdown_stability(
                "height2normal (filter by failure case)", bench.h2n_stability()))
        if task in ("tangents", "all"):
            res = bench.run_tangents(quick=quick, progress=say)
            results["tangents"] = res
            md.append(bench.markdown_tangents(res))
            chart = bench.chart_tangents(res, outdir / "speed_accuracy_tangents.png")
            if chart:
                charts.append(chart)
            say("tangents stability")
            stability.append(bench.markdown_stability(
                "tangents (method by failure case)", bench.tan_stability()))
        if task in ("bake", "all"):
            res = bench.run_bake(quick=quick, progress=say)
            results["bake"] = res
            md.append(bench.markdown_bake(res))
            chart = bench.chart_bake(res, outdir / "speed_accuracy_bake.png")
            if chart:
                charts.append(chart)
        (outdir / "results.json").write_text(json.dumps(jsonable(results), indent=2) + "\n")
        (outdir / "results.md").write_text("\n".join(md))
        (outdir / "stability.md").write_text(
            "# nmbake stability\n\nEach cell ran: ok (with what was measured), fallback (and "
            "which), poor (valid output, large error), refused (a clean error, and its exit "
            "code) or fails (and how).\n\n" + "\n".join(stability))
        say(f"bench: wrote {outdir / 'results.md'}" + "".join(f", {c}" for c in charts))
        return asset.with_report({"step": "bench", "task": task, "output": outdir,
                                  "charts": charts, "results": results})

    return step
