"""`nmbake bench` at --quick size: the files appear and the numbers make sense (not speed)."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from click.testing import CliRunner

from nmbake.cli import cli


@pytest.fixture(scope="module")
def quick_bench(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench")
    res = CliRunner().invoke(cli, ["bench", "all", "-o", str(out), "--quick"],
                             catch_exceptions=False)
    assert res.exit_code == 0, res.output
    return out, json.loads((out / "results.json").read_text())


def test_bench_writes_tables_and_chart(quick_bench):
    out, results = quick_bench
    assert (out / "results.md").read_text().startswith("# nmbake bench")
    for task in ("height2normal", "tangents", "bake", "unwrap", "encode"):
        assert (out / f"speed_accuracy_{task}.png").stat().st_size > 1000
    assert results["machine"]["cpus"] >= 1 and results["quick"] is True


def test_bench_accuracy_makes_sense(quick_bench):
    _, results = quick_bench
    acc = results["height2normal"]["accuracy"]

    def rms(name, lam, bits):
        return next(r["rms_deg"] for r in acc
                    if r["filter"] == name and r["wavelength"] == lam and r["input_bits"] == bits)

    for lam in {r["wavelength"] for r in acc}:
        # on periodic 16-bit input the spectral and 4th-order derivatives beat the 2-tap one
        # (between those two, 16-bit input noise decides)
        assert rms("fft", lam, 16) < rms("central", lam, 16)
        assert rms("central4", lam, 16) < rms("central", lam, 16)
        # 8-bit banding costs every filter accuracy
        for name in ("central", "central4", "fft"):
            assert rms(name, lam, 8) > rms(name, lam, 16)
    for r in acc:
        assert 0 <= r["rms_deg"] <= r["p99_deg"] + 1e-12 or r["rms_deg"] < 1e-9


def test_bench_speed_rows_are_ratios_to_an_in_run_baseline(quick_bench):
    _, results = quick_bench
    speed = results["height2normal"]["speed"]
    assert speed["baseline_seconds"] > 0
    for row in speed["filters"]:
        assert row["ratio_to_baseline"] == pytest.approx(row["seconds"] / speed["baseline_seconds"])
        assert row["peak_mib"] > 0
    e2e = results["height2normal"]["end_to_end"]
    assert 0 < e2e["startup_seconds"] < e2e["nmbake_seconds"]


def test_stability_table_is_made_by_running_each_case(quick_bench):
    from nmbake.bench.stability import h2n_stability

    out, _ = quick_bench
    text = (out / "stability.md").read_text()
    assert "| fft |" in text and "8-bit banding" in text
    table = h2n_stability(("central", "fft", "scales 2"))
    for method, row in table.items():
        assert row["flat (constant) height"].startswith("ok: exactly"), method
        assert row["NaN in float heights"].startswith("refused (exit 3)"), method
        assert row["1 x 1 image"].startswith("refused (exit 3)"), method
        assert row["extreme strength with --min-z 0.2"].startswith("fallback"), method
    # the spectral filter on a non-periodic ramp rings; Gaussian smoothing removes banding
    assert table["fft"]["8-bit banding (smooth ramp)"].startswith("poor")
    assert table["scales 2"]["8-bit banding (smooth ramp)"].startswith("ok")
    assert table["central"]["wrap seam (tiled 2 x 2 vs tiled output)"] == (
        "ok: tiles exactly (16-bit codes)")


def test_tangent_numbers_make_sense(quick_bench):
    _, results = quick_bench
    acc = results["tangents"]["accuracy"]
    by = {(r["method"], r["quads_around"]): r for r in acc}
    ns = sorted({r["quads_around"] for r in acc})
    for m in ("mikktspace", "lengyel", "face"):
        # refining the torus brings every method closer to the analytic dP/du
        assert by[(m, ns[-1])]["rms_deg"] < by[(m, ns[0])]["rms_deg"]
    # flat per-face frames are the coarsest
    assert by[("face", ns[-1])]["rms_deg"] > by[("mikktspace", ns[-1])]["rms_deg"]
    ref = results["tangents"]["reference"]
    if ref is None:
        pytest.skip("the MikkTSpace reference (../shared) is absent")
    r = {x["method"]: x for x in ref}
    assert r["mikktspace"]["max_deg"] <= 0.01 and r["mikktspace"]["sign_mismatches"] == 0
    assert r["mikktspace"]["mean_deg"] < r["lengyel"]["mean_deg"]


def test_bake_numbers_make_sense(quick_bench):
    _, results = quick_bench
    for r in results["bake"]["accuracy"]:
        assert r["missed"] == 0
        assert r["mean_deg"] < 0.5  # the bound at 16 bit
    assert results["bake"]["speed"]["rays"] >= 256 * 256 * 0.5


def test_tangent_stability_never_gives_an_invalid_frame():
    from nmbake.bench.stability import tan_stability

    for method, row in tan_stability().items():
        for case, cell in row.items():
            assert not cell.startswith("fails"), (method, case, cell)
        assert row["NaN in UVs"].startswith("refused (exit 3)")


def test_unwrap_numbers_make_sense(quick_bench):
    out, results = quick_bench
    assert (out / "speed_accuracy_unwrap.png").stat().st_size > 1000
    for r in results["unwrap"]["accuracy"]:
        assert r["atlas"] == [256, 256]  # the resolution asked for, exactly
        assert r["area_stretch_worst"] >= r["area_stretch_mean"] >= 1.0
        assert r["angle_distortion_mean"] >= 1.0
        assert 0 < r["utilization"] <= 1
    rows = {r["chunk_triangles"]: r for r in results["unwrap"]["accuracy"]}
    assert rows[256]["clusters"] > rows[1024]["clusters"] == 1


def test_encode_numbers_make_sense(quick_bench):
    from nmbake.blocks import NORMAL_FORMATS

    out, results = quick_bench
    enc = results["encode"]
    rows = enc["rows"]
    assert {r["format"] for r in rows} == set(NORMAL_FORMATS)
    levels = int(np.log2(enc["size"])) + 1  # a full chain of a square power-of-two map
    for r in rows:
        assert r["levels"] == levels and r["seconds"] > 0
        assert 0 <= r["mean_deg"] <= r["p99_deg"]
    by = {(r["format"], r["setting"].split()[0]): r for r in rows}
    # 8-bit rgba8 stores the source's own codes: nothing a block format loses
    for (fmt, _), r in by.items():
        if fmt in ("bc5", "bc3n", "bc7"):
            assert by[("rgba8", "uncompressed")]["mean_deg"] < r["mean_deg"], fmt
    # BC7's slowest preset searches more modes than its fastest
    assert by[("bc7", "basic")]["mean_deg"] <= by[("bc7", "ultrafast")]["mean_deg"]
    peer = enc["peers"]["nvcompress"]
    md = (out / "results.md").read_text()
    if peer.get("absent"):
        assert peer["absent"] in md
    else:
        assert peer["levels"] == levels and "as fast as nvcompress" in md


def drawn_texts(fig):
    """Every text the renderer draws (tick labels, axis labels, titles, annotations, legend
    entries, notes) with its extent in pixels: recorded as each is drawn, so texts that are
    set but not shown (ticks outside the view, empty labels) do not count."""
    from unittest import mock

    from matplotlib.text import Text

    seen = []
    original = Text.draw

    def record(self, renderer):
        original(self, renderer)
        if self.get_visible() and self.get_text().strip():
            seen.append((self.get_text(), Text.get_window_extent(self, renderer)))

    with mock.patch.object(Text, "draw", record):
        fig.canvas.draw()
    return seen


@pytest.mark.parametrize("task", ["height2normal", "tangents", "bake", "unwrap", "encode"])
def test_chart_text_stays_inside_and_never_overlaps(quick_bench, task):
    pytest.importorskip("matplotlib")
    import matplotlib.pyplot as plt

    from nmbake.bench import charts as bench_charts

    _, results = quick_bench
    fig = getattr(bench_charts, f"figure_{task}")(results[task])
    try:
        texts = drawn_texts(fig)
        frame = fig.bbox
        assert len(texts) >= 8  # ticks, labels, title, legend at least
        for text, box in texts:
            assert (box.x0 >= frame.x0 - 0.5 and box.y0 >= frame.y0 - 0.5
                    and box.x1 <= frame.x1 + 0.5 and box.y1 <= frame.y1 + 0.5), (
                f"{text!r} leaves the figure: {box} not in {frame}")
        for i, (ta, a) in enumerate(texts):
            for tb, b in texts[i + 1:]:
                w = min(a.x1, b.x1) - max(a.x0, b.x0)
                h = min(a.y1, b.y1) - max(a.y0, b.y0)
                assert w <= 0.5 or h <= 0.5, f"{ta!r} overlaps {tb!r}"
    finally:
        plt.close(fig)


def test_peers_are_on_the_charts_or_named_as_absent(quick_bench):
    out, results = quick_bench
    md = (out / "results.md").read_text()
    peers = (("height2normal", "nvcompress"), ("tangents", "gltf_transform"), ("unwrap", "xatlas"),
             ("unwrap", "gltf_transform"))
    for task, name in peers:
        peer = results[task]["peers"][name]
        assert peer.get("absent") or peer["rows"], (task, name)
        if peer.get("absent"):
            assert peer["absent"] in md
    assert "Blender" in md  # Cycles is named: on the chart or as absent
    assert "x faster" not in md  # a ratio of speeds is said as "N x as fast as"


def test_speed_ratio_wording():
    from nmbake.bench.peers import as_fast

    assert as_fast(1.0, 2.2, "x") == "nmbake is 2.20x as fast as x"
    assert as_fast(2.2, 1.0, "x") == "nmbake is 0.45x as fast as x (it takes 2.20x as long)"


def test_peer_numbers_make_sense(quick_bench):
    _, results = quick_bench
    gt = results["tangents"]["peers"]["gltf_transform"]
    if gt.get("rows"):
        # gltf-transform runs MikkTSpace too: the same frames, so the same error
        mikk = {r["quads_around"]: r["rms_deg"] for r in results["tangents"]["accuracy"]
                if r["method"] == "mikktspace"}
        for r in gt["rows"]:
            assert r["rms_deg"] == pytest.approx(mikk[r["quads_around"]], abs=0.01)
    nv = results["height2normal"]["peers"]["nvcompress"]
    if nv.get("rows"):
        # NVTT's 9 x 9 blend smooths: longer waves lose less of their slope
        by = {(r["wavelength"], r["input_bits"]): r["rms_deg"] for r in nv["rows"]}
        lams = sorted({lam for lam, _ in by})
        assert by[(lams[-1], 8)] < by[(lams[0], 8)]
    for key in ("xatlas", "gltf_transform"):
        for r in results["unwrap"]["peers"][key].get("rows", []):
            assert r["charts"] >= 1 and r["area_stretch_mean"] >= 1.0


def test_bench_without_matplotlib_fails_at_once(tmp_path, monkeypatch):
    import builtins

    real_import = builtins.__import__

    def no_matplotlib(name, *args, **kwargs):
        if name == "matplotlib" or name.startswith("matplotlib."):
            raise ImportError("No module named 'matplotlib'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_matplotlib)
    out = tmp_path / "bench"
    res = CliRunner().invoke(cli, ["bench", "unwrap", "-o", str(out), "--quick"])
    assert res.exit_code == 3
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and "matplotlib" in lines[0], res.output
    assert not out.exists()  # nothing measured, nothing written


def test_a_peer_that_fails_is_named_not_fatal(monkeypatch):
    from nmbake.bench import peers as bench_peers

    false = shutil.which("false")
    if false is None:
        pytest.skip("no `false` command")
    monkeypatch.setattr(bench_peers.shutil, "which", lambda _name: false)
    res = bench_peers.gltf_transform_unwrap(quads=8)
    assert res["rows"] == [] and "failed here" in res["absent"]
    res = bench_peers.nvtt_accuracy(size=16, wavelengths=(8,))
    assert res["rows"] == [] and res["absent"].startswith("nvcompress (failed here")


def test_peer_encode_many_maps_chain_writes_every_map_as_alone(tmp_path):
    """The many-maps rows' chain and batch jobs: every map once per turn, each to its own file,
    parsed by the command line's own parser, and the chain's files byte for byte what each map
    encoded alone gives (the benchmark compares like with like)."""
    from nmbake.bench.peer_encode import batch_manifest, cycled, encode_chain
    from nmbake.cli.batch import ClickChain
    from nmbake.encoding import encode_normals
    from nmbake.io.images import write_image
    from nmbake.mips import normalise

    rows, cols = np.mgrid[0:16, 0:16].astype(np.float32)
    maps = {}
    for i, name in enumerate(("a", "b")):
        gx = 0.2 * np.cos(2 * np.pi * (cols + 4 * i) / 16)
        gy = 0.1 * (i + 1) * np.sin(2 * np.pi * rows / 16)
        n = normalise(np.stack([-gx, gy, np.ones_like(gx)], axis=-1))
        maps[name] = write_image(tmp_path / f"{name}.png", encode_normals(n, bits=8))
    triples = cycled(maps, 5, tmp_path, "many")
    assert [t[0] for t in triples] == ["a", "b", "a", "b", "a"]
    assert all(src == maps[name] for name, src, _ in triples)
    assert len({out for _, _, out in triples}) == 5
    pairs = [(src, out) for _, src, out in triples]
    words = encode_chain(pairs)
    inputs, outputs = ClickChain().paths(words, str(tmp_path))
    assert inputs == [str(maps["a"]), str(maps["b"])]
    assert outputs == [str(out) for _, out in pairs]
    jobs = batch_manifest(pairs)["jobs"]
    assert [ClickChain().paths(job["chain"], str(tmp_path)) for job in jobs] == \
        [([str(src)], [str(out)]) for src, out in pairs]
    res = CliRunner().invoke(cli, ["-q", *words], catch_exceptions=False)
    assert res.exit_code == 0, res.output
    for name, png in maps.items():
        alone = tmp_path / f"{name}_alone.dds"
        res = CliRunner().invoke(cli, ["-q", *encode_chain([(png, alone)])],
                                 catch_exceptions=False)
        assert res.exit_code == 0, res.output
        assert all(out.read_bytes() == alone.read_bytes() for n, _, out in triples if n == name)
    # the two maps' textures differ, so byte equality tells them apart
    assert (tmp_path / "a_alone.dds").read_bytes() != (tmp_path / "b_alone.dds").read_bytes()
