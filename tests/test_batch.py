"""``nmbake batch``: skip logic, failure isolation, interruption, manifest errors, Dask."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import run_nmbake

from nmbake import batch
from nmbake.cli.batch import ClickChain
from nmbake.errors import InputError, OptionError
from nmbake.io.images import read_image, write_image

GLOB_WORDS = ["--", "height2normal", "{path}", "-o", "{dir}/{stem}_n.png"]
CHAIN = ClickChain()
HOOKS = Path(__file__).resolve().parent / "batch_hooks"  # its sitecustomize.py reads TEST_ENV
TEST_ENV = "NMBAKE_BATCH_TEST"


def make_heights(folder: Path, names: list[str], size: int = 64) -> list[Path]:
    rng = np.random.default_rng(len(names))
    paths = []
    for name in names:
        p = folder / name
        p.parent.mkdir(parents=True, exist_ok=True)
        write_image(p, (rng.random((size, size, 1)) * 255).astype(np.uint8))
        paths.append(p)
    return paths


def summary_of(proc: subprocess.CompletedProcess[str]) -> dict:
    return json.loads(proc.stdout)["steps"][0]


def statuses(summary: dict) -> dict[str, str]:
    return {r["name"]: r["status"] for r in summary["results"]}


def temporaries(folder: Path) -> list[Path]:
    return [p for p in folder.rglob(".*") if ".tmp" in p.name]


def hooks_path() -> str:
    """PYTHONPATH with the hooks first: the batch workers started under it obey TEST_ENV."""
    return os.pathsep.join([str(HOOKS), *filter(None, [os.environ.get("PYTHONPATH")])])


def batch_env(**hooks: str) -> dict[str, str]:
    env = dict(os.environ)
    env.pop(TEST_ENV, None)
    if hooks:
        env[TEST_ENV] = ",".join(f"{k}={v}" for k, v in hooks.items())
        env["PYTHONPATH"] = hooks_path()
    return env


def test_glob_skip_touch_force(tmp_path: Path) -> None:
    make_heights(tmp_path, ["a/one_h.png", "a/two_h.png", "b/three_h.png"])
    args = ["--json", "batch", "--jobs", "2", "--glob", "**/*_h.png", *GLOB_WORDS]
    first = run_nmbake(*args, cwd=tmp_path)
    assert first.returncode == 0, first.stderr
    s = summary_of(first)
    assert (s["jobs"], s["done"], s["skipped"], s["failed"]) == (3, 3, 0, 0)
    assert (tmp_path / "a" / "one_h_n.png").is_file()
    assert (tmp_path / "a" / batch.STATE_NAME).is_file()

    again = summary_of(run_nmbake(*args, cwd=tmp_path))
    assert (again["done"], again["skipped"]) == (0, 3)  # the outputs are not matched as inputs

    # Touch one input: only its job reruns.
    os.utime(tmp_path / "a" / "two_h.png")  # now: after its output was written
    touched = summary_of(run_nmbake(*args, cwd=tmp_path))
    assert statuses(touched) == {"a/one_h.png": "skipped", "a/two_h.png": "done",
                                 "b/three_h.png": "skipped"}

    # A deleted output reruns its job; --force reruns all.
    (tmp_path / "b" / "three_h_n.png").unlink()
    assert statuses(summary_of(run_nmbake(*args, cwd=tmp_path)))["b/three_h.png"] == "done"
    forced = summary_of(run_nmbake(*args[:2], "--force", *args[2:], cwd=tmp_path))
    assert forced["done"] == 3


def test_manifest_parameters_change_reruns(tmp_path: Path) -> None:
    make_heights(tmp_path, ["h1.png", "h2.png"])
    manifest = tmp_path / "jobs.toml"

    def write(strength: float) -> None:
        manifest.write_text(
            "[[jobs]]\n"
            f'chain = "height2normal h1.png -o n1.png --strength {strength}"\n'
            "[[jobs]]\n"
            'name = "second"\n'
            'chain = ["height2normal", "h2.png", "-o", "out/n2.png", "validate"]\n')

    write(1.0)
    # Run from another folder: paths are relative to the manifest.
    first = run_nmbake("--json", "batch", manifest, "--jobs", "1", cwd=tmp_path.parent)
    assert first.returncode == 0, first.stderr
    assert summary_of(first)["done"] == 2
    assert (tmp_path / "out" / "n2.png").is_file()  # the batch made the output folder
    write(2.0)
    second = summary_of(run_nmbake("--json", "batch", manifest, cwd=tmp_path))
    assert statuses(second) == {"h1.png": "done", "second": "skipped"}


def test_failure_isolation(tmp_path: Path) -> None:
    make_heights(tmp_path, ["g1_h.png", "g2_h.png", "crashme_h.png", "g3_h.png", "g4_h.png"])
    (tmp_path / "corrupt_h.png").write_bytes(b"\x89PNG\r\n\x1a\nnot really a png")
    proc = subprocess.run(
        [sys.executable, "-m", "nmbake", "--json", "batch", "--jobs", "2", "--log-dir", "logs",
         "--glob", "*_h.png", *GLOB_WORDS], cwd=tmp_path, capture_output=True, text=True,
        timeout=120, env=batch_env(abort="crashme"))
    assert proc.returncode == 3, proc.stderr
    s = summary_of(proc)
    assert (s["done"], s["failed"]) == (4, 2)
    for name in ("g1", "g2", "g3", "g4"):
        read_image(tmp_path / f"{name}_h_n.png")  # every good job finished, whole
    reasons = {r["name"]: r.get("reason", "") for r in s["results"]}
    assert "SIGABRT" in reasons["crashme_h.png"]
    assert "not a readable image" in reasons["corrupt_h.png"]
    assert not (tmp_path / "crashme_h_n.png").exists()
    assert not temporaries(tmp_path)
    (crash_log,) = (tmp_path / "logs").glob("*crashme*.log")
    assert "Fatal Python error: Aborted" in crash_log.read_text()


def test_timeout_fails_the_job_only(tmp_path: Path) -> None:
    make_heights(tmp_path, ["t_h.png"])
    proc = subprocess.run(
        [sys.executable, "-m", "nmbake", "batch", "--timeout", "0.5", "--glob", "*_h.png",
         *GLOB_WORDS], cwd=tmp_path, capture_output=True, text=True, timeout=120,
        env=batch_env(sleep="20"))
    assert proc.returncode == 3
    assert "timed out after 0.5 s" in proc.stdout
    assert "1 failed" in proc.stdout


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_interrupt_leaves_no_partial_files_and_rerun_finishes(tmp_path: Path,
                                                              signum: int) -> None:
    names = [f"i{k}_h.png" for k in range(6)]
    make_heights(tmp_path, names)
    cmd = [sys.executable, "-m", "nmbake", "--json", "batch", "--jobs", "2", "--glob", "*_h.png",
           *GLOB_WORDS]
    proc = subprocess.Popen(cmd, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=batch_env(slow_write="1.5"))
    try:
        deadline = time.monotonic() + 30
        while not temporaries(tmp_path):  # a job is midway through writing its output
            assert time.monotonic() < deadline and proc.poll() is None, "no job started"
            time.sleep(0.02)
        proc.send_signal(signum)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 128 + signum, err
    s = json.loads(out)["steps"][0]
    assert s["interrupted"] >= 1 and s["done"] < 6
    assert not temporaries(tmp_path)
    written = sorted(tmp_path.glob("*_n.png"))
    for p in written:
        read_image(p)  # whatever exists is whole
    rerun = run_nmbake("--json", "batch", "--jobs", "2", "--glob", "*_h.png", *GLOB_WORDS,
                       cwd=tmp_path)
    assert rerun.returncode == 0, rerun.stderr
    r = summary_of(rerun)
    assert r["done"] + r["skipped"] == 6 and r["skipped"] == s["done"]
    assert len(list(tmp_path.glob("*_n.png"))) == 6


def test_manifest_errors_before_any_job(tmp_path: Path) -> None:
    make_heights(tmp_path, ["ok.png"])
    manifest = tmp_path / "jobs.toml"
    manifest.write_text(
        '[[jobs]]\nchain = "height2normal ok.png -o ok_n.png"\n'
        '[[jobs]]\nchain = "heigth2normal ok.png -o typo_n.png"\n'
        '[[jobs]]\nchain = "height2normal missing.png -o m_n.png"\n')
    proc = run_nmbake("batch", manifest, cwd=tmp_path)
    assert proc.returncode == 2
    err = proc.stderr.strip()
    assert len(err.splitlines()) == 1 and "before any job ran" in err
    assert "job 2" in err and "heigth2normal" in err and "missing.png" in err
    assert not (tmp_path / "ok_n.png").exists()  # nothing ran

    manifest.write_text('[[jobs]]\nchain = "height2normal missing.png -o m_n.png"\n')
    only_missing = run_nmbake("batch", manifest, cwd=tmp_path)
    assert only_missing.returncode == 3
    assert "input" in only_missing.stderr and "missing.png" in only_missing.stderr


def test_plan_rules(tmp_path: Path) -> None:
    make_heights(tmp_path, ["a.png"])
    cwd = str(tmp_path)
    (job,) = batch.plan([{"chain": "height2normal a.png -o n.png validate n.png --heatmap x.png",
                          "cwd": cwd}], chain=CHAIN)
    assert job.inputs == (str(tmp_path / "a.png"),)  # n.png is made by the chain itself
    assert job.outputs == (str(tmp_path / "n.png"), str(tmp_path / "x.png"))
    with pytest.raises(OptionError, match="as job 1 does"):
        batch.plan([{"chain": "height2normal a.png -o n.png", "cwd": cwd}] * 2, chain=CHAIN)
    with pytest.raises(OptionError, match="no chain"):
        batch.plan([{"cwd": cwd}], chain=CHAIN)
    with pytest.raises(OptionError, match="unknown key"):
        batch.plan([{"chain": "height2normal a.png -o n.png", "cwd": cwd, "chian": 1}],
                   chain=CHAIN)
    with pytest.raises(OptionError, match="--strength"):
        batch.plan([{"chain": "height2normal a.png -o n.png --strength lots", "cwd": cwd}],
                   chain=CHAIN)
    with pytest.raises(OptionError, match="unknown placeholder"):
        batch.expand_template(["{path}", "{base}"], "x.png")
    with pytest.raises(InputError, match="no file matches"):
        batch.jobs_from_glob("*.exr", ["height2normal", "{path}"], cwd=tmp_path)
    bad = tmp_path / "bad.json"
    bad.write_text('{"jobs": [')
    with pytest.raises(OptionError, match="not valid JSON"):
        batch.load_manifest(bad)
    bad.write_text('[{"chain": "validate a.png"}]')
    assert batch.load_manifest(bad)[0]["cwd"] == str(tmp_path)


def test_every_file_a_command_writes_is_an_output_not_an_input(tmp_path: Path) -> None:
    # --roughness-out was taken for an input: the plan refused the chain ("does not exist")
    cwd = str(tmp_path)
    inputs, outputs = CHAIN.paths(["encode", "n.png", "-o", "n.dds", "--roughness", "r.png",
                                   "--roughness-out", "r.dds"], cwd)
    assert inputs == [str(tmp_path / "n.png"), str(tmp_path / "r.png")]
    assert outputs == [str(tmp_path / "n.dds"), str(tmp_path / "r.dds")]


@pytest.mark.parametrize("words", [
    "height2normal a.png -o -", "height2normal a.png -o png:-", "height2normal - -o n.png",
    "height2normal a.png -o n.png validate --heatmap -"])
def test_a_job_cannot_use_standard_streams(tmp_path: Path, words: str) -> None:
    # A worker's stdout is the job's log: `-o -` was reported done (exit 0) with the map in
    # the log and a state entry for an output named "-"; its stdin holds the job messages.
    make_heights(tmp_path, ["a.png"])
    with pytest.raises(OptionError, match="cannot use standard input or output"):
        batch.plan([{"chain": words, "cwd": str(tmp_path)}], chain=CHAIN)


def test_remove_temporaries_leaves_another_outputs_temporary(tmp_path: Path) -> None:
    from nmbake.batch.state import remove_temporaries
    from nmbake.io.files import atomic_output

    with atomic_output(tmp_path / "n.png") as mine, atomic_output(tmp_path / "n.v2.png") as other:
        assert remove_temporaries([str(tmp_path / "n.png")]) == 1
        assert not mine.exists() and other.exists()  # n.v2.png's job is still writing
        mine.parent.mkdir()  # for atomic_output's rename
        mine.touch()


def test_exit_codes() -> None:
    job = batch.Job(0, "j", ("validate",), "/")
    s = batch.Summary([batch.Outcome(job, "done"), batch.Outcome(job, "skipped")], 1.0)
    assert s.exit_code == 0
    s.outcomes.append(batch.Outcome(job, "validation_failed"))
    assert s.exit_code == 1
    s.outcomes.append(batch.Outcome(job, "failed"))
    assert s.exit_code == 3
    s.interrupted_by = int(signal.SIGTERM)
    assert s.exit_code == 143


def test_cli_usage(tmp_path: Path) -> None:
    help_ = run_nmbake("batch", "--help")
    assert help_.returncode == 0 and "--glob" in help_.stdout and "Examples" in help_.stdout
    assert run_nmbake("batch", cwd=tmp_path).returncode == 2
    make_heights(tmp_path, ["d_h.png"])
    dry = run_nmbake("batch", "--dry-run", "--glob", "*_h.png", *GLOB_WORDS, cwd=tmp_path)
    assert dry.returncode == 0 and dry.stdout.startswith("run ")
    assert not (tmp_path / "d_h_n.png").exists()


def test_in_process_api(tmp_path: Path) -> None:
    make_heights(tmp_path, ["p_h.png", "q_h.png"])
    jobs = batch.plan(batch.jobs_from_glob("*_h.png", GLOB_WORDS[1:], cwd=tmp_path),
                      chain=CHAIN)
    seen = []
    s = batch.run_batch(jobs, chain=CHAIN, workers=1, log_dir=str(tmp_path / "logs"),
                        on_outcome=lambda o, k, n: seen.append((o.status, k, n)))
    assert s.exit_code == 0 and s.count("done") == 2
    assert seen == [("done", 1, 2), ("done", 2, 2)]
    assert len(list((tmp_path / "logs").glob("*.log"))) >= 2
    assert batch.run_batch(jobs, chain=CHAIN).count("skipped") == 2


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
@pytest.mark.filterwarnings("ignore::ResourceWarning")
def test_dask_local_cluster(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    distributed = pytest.importorskip("distributed")
    make_heights(tmp_path, ["d1_h.png", "d2_h.png", "crashme_h.png", "d3_h.png"])
    monkeypatch.setenv(TEST_ENV, "abort=crashme")  # the cluster's workers inherit it
    monkeypatch.setenv("PYTHONPATH", hooks_path())
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address=None) as cluster:
        args = ["--json", "batch", "--scheduler", cluster.scheduler_address, "--glob",
                "*_h.png", *GLOB_WORDS]
        env = batch_env()
        first = subprocess.run([sys.executable, "-m", "nmbake", *args], cwd=tmp_path,
                               capture_output=True, text=True, timeout=120, env=env)
        assert first.returncode == 3, first.stderr
        s = summary_of(first)
        assert (s["done"], s["failed"], s["workers"]) == (3, 1, 2)
        crash = next(r for r in s["results"] if r["name"] == "crashme_h.png")
        assert "SIGABRT" in crash["reason"]
        again = subprocess.run([sys.executable, "-m", "nmbake", *args], cwd=tmp_path,
                               capture_output=True, text=True, timeout=120, env=env)
        st = statuses(summary_of(again))
        assert [st[f"d{k}_h.png"] for k in (1, 2, 3)] == ["skipped"] * 3
        assert st["crashme_h.png"] == "failed"
    assert not temporaries(tmp_path)


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
@pytest.mark.filterwarnings("ignore::ResourceWarning")
def test_dask_interrupt(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    distributed = pytest.importorskip("distributed")
    make_heights(tmp_path, [f"s{k}_h.png" for k in range(4)])
    monkeypatch.setenv(TEST_ENV, "slow_write=1.5")
    monkeypatch.setenv("PYTHONPATH", hooks_path())
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address=None) as cluster:
        cmd = [sys.executable, "-m", "nmbake", "--json", "batch", "--scheduler",
               cluster.scheduler_address, "--glob", "*_h.png", *GLOB_WORDS]
        proc = subprocess.Popen(cmd, cwd=tmp_path, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True, env=batch_env())
        try:
            deadline = time.monotonic() + 30
            while not temporaries(tmp_path):
                assert time.monotonic() < deadline and proc.poll() is None, "no job started"
                time.sleep(0.02)
            proc.send_signal(signal.SIGTERM)
            out, err = proc.communicate(timeout=60)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
        assert proc.returncode == 143, err
        s = json.loads(out)["steps"][0]
        assert s["done"] < 4 and s["interrupted"] + s["not_started"] >= 1
        assert not temporaries(tmp_path)
    rerun = run_nmbake("--json", "batch", "--glob", "*_h.png", *GLOB_WORDS, cwd=tmp_path)
    assert rerun.returncode == 0 and summary_of(rerun)["done"] == 4 - s["done"]


def test_validation_failure_exits_1_and_is_not_recorded(tmp_path: Path) -> None:
    make_heights(tmp_path, ["v_h.png"])
    noise = (np.random.default_rng(1).random((64, 64, 3)) * 255).astype(np.uint8)
    write_image(tmp_path / "noise.png", noise)  # not a tangent-space normal map
    manifest = tmp_path / "jobs.json"
    manifest.write_text(json.dumps({"jobs": [
        {"chain": "height2normal v_h.png -o v_n.png validate"},
        {"name": "noise", "chain": "validate noise.png --heatmap noise_fail.png"}]}))
    first = run_nmbake("--json", "batch", manifest, cwd=tmp_path)
    assert first.returncode == 1, first.stderr
    st = statuses(summary_of(first))
    assert st == {"v_h.png": "done", "noise": "validation_failed"}
    again = statuses(summary_of(run_nmbake("--json", "batch", manifest, cwd=tmp_path)))
    assert again == {"v_h.png": "skipped", "noise": "validation_failed"}
