"""nmbake.bench.check_outputs: what it hashes must not vary from run to run, and its runs must
cover the mesh commands too (a refactor of tangents, unwrap or bake is checked by it)."""

from __future__ import annotations

from pathlib import Path

from nmbake.bench import check_outputs


def test_strip_drops_every_timing_and_keeps_the_figures() -> None:
    report = {"steps": [{"step": "bake", "read_seconds": 0.1, "total_seconds": 0.2,
                         "seconds": 0.3, "phases": {"cast": 0.01},
                         "rays_per_second_per_core": 5e5, "mb_per_second": 9.0,
                         "texels_missed": 0, "output": "/run/x/out/b.png"}]}
    stripped = check_outputs.strip(report, ("/run/x/out",))
    assert stripped == {"steps": [{"step": "bake", "texels_missed": 0,
                                   "output": "<dir0>/b.png"}]}


def test_the_runs_cover_the_mesh_commands_with_distinct_names_and_outputs(tmp_path: Path) -> None:
    runs = check_outputs.commands({k: tmp_path / k for k in
                                   ("g16", "rgba8", "ga8", "f32", "rock")}, tmp_path)
    names = [name for name, _ in runs]
    assert len(names) == len(set(names))
    first_words = {args[0] for _, args in runs}
    assert {"tangents", "unwrap", "bake"} <= first_words
    outputs = [a for _, args in runs for i, a in enumerate(args)
               if i and args[i - 1] == "-o"]
    assert len(outputs) == len(set(outputs))
    assert all(Path(o).parent == tmp_path for o in outputs)
