"""nbvjax.bench: the sweep engine (process pool, resume after SIGKILL, partial lines), the report's AUC and
paired statistics against brute-force references, and ``nbvjax bench``'s handling of bad input.

The sweep tests run a fake rig, :func:`fake_rig`: deterministic rows from the run's key (a coverage curve
whose rate depends on the strategy), optionally slowed down by ``NBVJAX_FAKE_SLEEP`` seconds per run and
logging every execution to ``NBVJAX_FAKE_LOG``. Worker processes and ``nbvjax bench`` subprocesses register
it through ``NBVJAX_BENCH_RIGS=fake=test_bench_sweep:fake_rig`` with this folder on ``PYTHONPATH``.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
import zlib
from pathlib import Path

import numpy as np
import pytest
import scipy.stats

from nbvjax.bench import RIGS, RunKey, SweepSpec, load_rows, run_one, run_sweep, write_report
from nbvjax.bench.report import auc, coverage_curve, paired_stats, wilcoxon_p
from nbvjax.bench.runner import WALL_CLOCK_FIELDS, rig_from_env
from nbvjax.bench.sweep import SpecError
from nbvjax.cli import main

HERE = Path(__file__).resolve().parent
FAKE_ENV = {"NBVJAX_BENCH_RIGS": "fake=test_bench_sweep:fake_rig"}


def fake_rig(key, options):
    """A row like a real rig's, computed from the key alone (plus the wall clock)."""
    if os.environ.get("NBVJAX_FAKE_LOG"):
        with open(os.environ["NBVJAX_FAKE_LOG"], "a") as log:
            log.write(key.id + "\n")
    stop_after = os.environ.get("NBVJAX_FAKE_STOP_AFTER")
    if stop_after and len(Path(os.environ["NBVJAX_FAKE_LOG"]).read_text().split()) > int(stop_after):
        raise KeyboardInterrupt  # as if the sweep were stopped by hand during this run
    crash_once = os.environ.get("NBVJAX_FAKE_CRASH_ONCE")  # a file: the first run to create it dies
    if crash_once and key.seed == 1:
        try:
            fd = os.open(crash_once, os.O_CREAT | os.O_EXCL)
        except FileExistsError:
            pass
        else:
            os.close(fd)
            os._exit(139)  # as a segfault in native code does: the worker is gone, the pool broken
    time.sleep(float(os.environ.get("NBVJAX_FAKE_SLEEP", "0")))
    n = int(options.get("max_views", 6))
    rate = 0.1 + (zlib.crc32(key.strategy.encode()) % 7) / 10 + 0.01 * key.seed
    coverage = [1.0 - math.exp(-rate * k) for k in range(1, n + 1)]
    return dict(
        object=key.object,
        strategy=key.strategy,
        seed=key.seed,
        rig=key.rig,
        views=n,
        coverage=coverage,
        fscore_2mm=[0.9 * c for c in coverage],
        fscore_5mm=coverage,
        mean_entropy=[1.0 - c for c in coverage],
        motion_cost=[0.5 * k for k in range(n)],
        path_length=[0.3 * k for k in range(n)],
        decision_s=[time.perf_counter() % 1e-3] * n,
        directions=[[0.0, 0.0, 1.0]] * n,
        final=dict(coverage=coverage[-1], fscore_2mm=0.9 * coverage[-1], fscore_5mm=coverage[-1]),
        motion_unit="rad",
        wall_s=time.perf_counter() % 1.0,
    )


@pytest.fixture
def fake(monkeypatch):
    """The fake rig, registered here and (through the environment) in every worker and subprocess."""
    monkeypatch.setitem(RIGS, "fake", fake_rig)
    for k, v in FAKE_ENV.items():
        monkeypatch.setenv(k, v)
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(HERE), os.environ.get("PYTHONPATH", "")]))
    monkeypatch.delenv("NBVJAX_FAKE_SLEEP", raising=False)
    monkeypatch.delenv("NBVJAX_FAKE_LOG", raising=False)
    monkeypatch.delenv("NBVJAX_FAKE_STOP_AFTER", raising=False)
    monkeypatch.delenv("NBVJAX_FAKE_CRASH_ONCE", raising=False)


def _spec(out, strategies=("information", "random", "planetarium"), seeds=(0, 1), objects=("box", "mug")):
    return SweepSpec.build(objects=objects, strategies=strategies, seeds=seeds, rigs="fake", views=6, out=out)


def _timeless(rows):
    """Rows keyed by id without the wall-clock fields."""
    return {r["id"]: {k: v for k, v in r.items() if k not in WALL_CLOCK_FIELDS} for r in rows}


def test_run_key_id_round_trips():
    key = RunKey("003_cracker_box", "information", 2, "free")
    assert key.id == "free|003_cracker_box|information|2"
    assert RunKey.from_id(key.id) == key
    with pytest.raises(ValueError, match="rig\\|object"):
        RunKey.from_id("free|box")


def test_rigs_from_the_environment_load_lazily():
    rigs = rig_from_env("fake=test_bench_sweep:fake_rig, other=no_such_module:fn")
    assert sorted(rigs) == ["fake", "other"]
    with pytest.raises(ValueError, match="no_such_module"):
        rigs["other"](RunKey("box", "random", 0, "other"), {})
    with pytest.raises(ValueError, match="name=module:function"):
        rig_from_env("fake")


def test_spec_normalises_and_validates(fake, tmp_path):
    spec = SweepSpec.build(objects="box,mug", strategies=["all"], seeds=["0,1", 1], rigs="fake", out=tmp_path)
    assert spec.objects == ("box", "mug") and spec.seeds == (0, 1)
    assert "information" in spec.strategies and "unknown_area" not in spec.strategies
    assert len(spec.keys()) == 2 * len(spec.strategies) * 2
    bad = [
        (dict(strategies="nonsense"), "strategies"),
        (dict(objects="no_such_object"), "objects"),
        (dict(rigs="moon"), "rigs"),
        (dict(seeds="-1"), "seeds"),
        (dict(seeds=""), "seeds"),
        (dict(objects=[]), "objects"),
    ]
    for change, field in bad:
        args = dict(objects="box", strategies="random", seeds="0", rigs="fake", out=tmp_path) | change
        with pytest.raises(SpecError) as info:
            SweepSpec.build(**args)
        assert info.value.field == field, change


def test_spec_from_toml(fake, tmp_path):
    path = tmp_path / "sweep.toml"
    path.write_text(
        'objects = ["box"]\nstrategies = ["information", "random"]\nseeds = [0, 2]\nrigs = ["fake"]\n'
        f'out = "{tmp_path / "out"}"\nviews = 4\n[options.fake]\nextra = 1\n'
    )
    spec = SweepSpec.from_toml(path, seeds=[5])
    assert spec.seeds == (5,) and spec.strategies == ("information", "random")
    assert spec.options["fake"] == {"extra": 1, "max_views": 4}
    path.write_text("objects = [box")
    with pytest.raises(SpecError, match="cannot read") as info:
        SweepSpec.from_toml(path)
    assert info.value.field == "config"


def test_process_pool_sweep_runs_every_run(fake, tmp_path):
    spec = _spec(tmp_path / "pool")
    rows = run_sweep(spec, workers=2, backend="process", progress=False)
    assert [r["id"] for r in rows] == [k.id for k in spec.keys()] and len(rows) == 12
    assert len(load_rows(tmp_path / "pool" / "runs.jsonl")) == 12
    inline = run_sweep(_spec(tmp_path / "inline"), backend="inline", progress=False)
    assert _timeless(rows) == _timeless(inline)
    assert rows[0]["options"] == {"max_views": 6}


@pytest.mark.slow  # starts and kills worker processes (~9 s here)
def test_a_worker_that_dies_does_not_lose_the_sweep(fake, tmp_path, monkeypatch):
    """A crash in native code kills its worker and breaks the whole process pool: the runs it had not
    finished go to a new pool, and the sweep ends with every row, each run saved once."""
    monkeypatch.setenv("NBVJAX_FAKE_CRASH_ONCE", str(tmp_path / "crashed"))
    spec = _spec(tmp_path / "sweep")
    rows = run_sweep(spec, workers=2, backend="process", progress=False)
    assert (tmp_path / "crashed").exists()  # one worker did die
    ids = [r["id"] for r in load_rows(tmp_path / "sweep" / "runs.jsonl")]
    assert len(rows) == len(ids) == len(set(ids)) == 2 * 3 * 2


def test_partial_trailing_line_is_ignored_and_cut_off(fake, tmp_path):
    spec = _spec(tmp_path, strategies=("random",), seeds=(0,))
    keys = spec.keys()
    first = run_one(keys[0], spec.rig_options("fake")) | {"options": spec.rig_options("fake")}
    runs = tmp_path / "runs.jsonl"
    runs.write_text(json.dumps(first) + "\n" + json.dumps(first)[:40])
    assert [r["id"] for r in load_rows(runs)] == [keys[0].id]
    log = tmp_path / "log.txt"
    os.environ["NBVJAX_FAKE_LOG"] = str(log)  # the fixture removes it afterwards
    rows = run_sweep(spec, backend="inline", progress=False)
    assert log.read_text().split() == [keys[1].id]  # the finished run was not repeated
    assert [r["id"] for r in rows] == [k.id for k in keys]
    lines = runs.read_text().splitlines()
    assert len(lines) == 2 and all(json.loads(line)["id"] for line in lines)


def test_changed_options_rerun(fake, tmp_path):
    run_sweep(_spec(tmp_path, strategies=("random",), seeds=(0,), objects=("box",)), backend="inline", progress=False)
    spec = SweepSpec.build(objects="box", strategies="random", seeds="0", rigs="fake", views=3, out=tmp_path)
    (row,) = run_sweep(spec, backend="inline", progress=False)
    assert row["views"] == 3


def test_interrupted_sweep_resumes_without_repeating_finished_runs(fake, tmp_path, monkeypatch):
    """In process: the 6th run is interrupted (KeyboardInterrupt); the resumed sweep runs only the 7 left
    and its rows equal an uninterrupted sweep's."""
    log = tmp_path / "executions.txt"
    monkeypatch.setenv("NBVJAX_FAKE_LOG", str(log))
    monkeypatch.setenv("NBVJAX_FAKE_STOP_AFTER", "5")
    with pytest.raises(KeyboardInterrupt):
        run_sweep(_spec(tmp_path / "a"), backend="inline", progress=False)
    saved = [r["id"] for r in load_rows(tmp_path / "a" / "runs.jsonl")]
    assert len(saved) == 5
    monkeypatch.delenv("NBVJAX_FAKE_STOP_AFTER")
    rows = run_sweep(_spec(tmp_path / "a"), backend="inline", progress=False)
    executed = log.read_text().split()
    assert len(executed) == 6 + 7 and not set(saved) & set(executed[6:])
    whole = run_sweep(_spec(tmp_path / "b"), backend="inline", progress=False)
    assert _timeless(rows) == _timeless(whole)


def _bench_command(out: Path) -> list[str]:
    return [
        sys.executable,
        "-m",
        "nbvjax.cli",
        "bench",
        "--objects",
        "box,mug",
        "--strategies",
        "information,random,planetarium,average_entropy",
        "--seeds",
        "0,1,2",
        "--rig",
        "fake",
        "--views",
        "6",
        "--workers",
        "2",
        "--backend",
        "process",
        "--quiet",
        "--out",
        str(out),
    ]


@pytest.mark.slow
def test_killed_sweep_resumes_without_repeating_finished_runs(fake, tmp_path, monkeypatch):
    """``nbvjax bench`` (24 runs of 0.4 s, 2 workers) killed with SIGKILL once 6 runs are saved, then run
    again: no saved run executes again, and the rows equal an uninterrupted sweep's (about 30 s: four
    processes start and import nbvjax)."""
    out, log = tmp_path / "killed", tmp_path / "executions.txt"
    monkeypatch.setenv("NBVJAX_FAKE_LOG", str(log))
    monkeypatch.setenv("NBVJAX_FAKE_SLEEP", "0.4")
    runs = out / "runs.jsonl"
    child = subprocess.Popen(_bench_command(out), start_new_session=True, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        while len(load_rows(runs)) < 6 and child.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        os.killpg(child.pid, signal.SIGKILL)  # the sweep and its workers
    finally:
        child.wait()
    before = {r["id"] for r in load_rows(runs)}
    assert 6 <= len(before) < 24, len(before)
    executed_before = log.read_text().split()
    done = subprocess.run(_bench_command(out), capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    executed_after = log.read_text().split()[len(executed_before) :]
    assert not before & set(executed_after)  # finished runs were not repeated
    rows = load_rows(runs)
    assert len(rows) == 24 and len({r["id"] for r in rows}) == 24
    monkeypatch.setenv("NBVJAX_FAKE_SLEEP", "0")
    whole = run_sweep(
        SweepSpec.build(
            objects="box,mug",
            strategies="information,random,planetarium,average_entropy",
            seeds="0,1,2",
            rigs="fake",
            views=6,
            out=tmp_path / "whole",
        ),
        backend="inline",
        progress=False,
    )
    assert _timeless(rows) == _timeless(whole)
    assert (out / "report.md").is_file() and (out / "coverage_vs_views.png").is_file()


def _brute_auc(curve, n=20):
    padded = list(curve[:n]) + [curve[-1]] * (n - len(curve[:n]))
    trapezoid = getattr(np, "trapezoid", None) or np.trapz  # type: ignore[attr-defined]
    return trapezoid(np.asarray(padded, float), dx=1.0) / (n - 1)


def test_auc_against_a_numpy_trapezoid():
    curves = [
        [0.1 * k for k in range(1, 11)] + [1.0] * 10,
        [0.5] * 20,
        [0.2, 0.4, 0.7],  # stops after 3 views: carried forward
        [0.3, None, 0.6] + [0.9] * 30,  # an unmeasured view keeps the previous value; past 20 is cut
    ]
    for curve in curves:
        filled = []
        for c in curve:
            filled.append(filled[-1] if c is None else c)
        got = auc(coverage_curve({"coverage": curve}, 20))
        assert got == pytest.approx(_brute_auc(filled), abs=1e-12)
    assert auc(coverage_curve({"coverage": [1.0]}, 20)) == 1.0
    assert auc(coverage_curve({"coverage": []}, 20)) == 0.0


def test_paired_statistics_by_hand():
    a = {("box", 0): 0.80, ("box", 1): 0.70, ("mug", 0): 0.65, ("mug", 1): 0.90, ("cup", 0): 0.5, ("cup", 1): 0.4}
    b = {("box", 0): 0.75, ("box", 1): 0.72, ("mug", 0): 0.55, ("mug", 1): 0.60, ("cup", 0): 0.5, ("cup", 1): 0.1}
    b[("only_b", 0)] = 0.3  # not a pair
    d = [0.05, -0.02, 0.10, 0.30, 0.0, 0.30]
    stats = paired_stats(a, b)
    assert stats["pairs"] == 6 and (stats["wins"], stats["ties"], stats["losses"]) == (4, 1, 1)
    assert stats["mean_difference"] == pytest.approx(sum(d) / 6)
    assert stats["p"] == pytest.approx(scipy.stats.wilcoxon([x for x in d if x != 0]).pvalue)  # type: ignore[attr-defined]
    assert wilcoxon_p([0.0, 0.0, 0.0]) == 1.0
    assert math.isnan(wilcoxon_p([]))


def test_report_and_plots_are_written(fake, tmp_path):
    rows = run_sweep(_spec(tmp_path), backend="inline", progress=False)
    summary = write_report(rows, tmp_path, views=6)
    text = (tmp_path / "report.md").read_text()
    assert "## Rig `fake`" in text and "| information |" in text and "Wilcoxon" in text
    for name in ("coverage_vs_views.png", "coverage_vs_cost.png"):
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    fake_rig_summary = summary["fake"]
    assert len(fake_rig_summary["pairs"]) == 3
    for s, st in fake_rig_summary["strategies"].items():
        aucs = [auc(coverage_curve(r, 6)) for r in rows if r["strategy"] == s]
        assert st["auc"][0] == pytest.approx(np.mean(aucs)) and st["auc"][1] == pytest.approx(np.std(aucs, ddof=1))
    assert json.loads((tmp_path / "report.json").read_text())["fake"]["runs"] == 12


@pytest.mark.parametrize(
    "change, named",
    [
        (["--strategies", "nonsense"], "--strategies"),
        (["--objects", "no_such_object"], "--objects"),
        (["--rig", "moon"], "--rig"),
        (["--seeds", "x"], "--seeds"),
        (["--workers", "0"], "--workers"),
        (["--backend", "threads"], "--backend"),
    ],
)
def test_cli_bad_input_exits_2_naming_the_argument(fake, tmp_path, capsys, change, named):
    args = dict(
        zip(["--objects", "--strategies", "--seeds", "--rig"], ["box", "random", "0", "fake"]),
        **{"--out": str(tmp_path)},
    )
    args.update(dict(zip(change[::2], change[1::2])))
    assert main(["bench", *[x for kv in args.items() for x in kv], "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith(f"nbvjax bench: {named}"), err


def test_cli_bad_config_and_report_only(fake, tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("objects = [")
    assert main(["bench", "--config", str(bad), "--out", str(tmp_path)]) == 2
    assert capsys.readouterr().err.startswith("nbvjax bench: --config")
    bad.write_text('objects = ["box"]\nstrategies = ["nope"]\nseeds = [0]\nrigs = ["fake"]\n')
    assert main(["bench", "--config", str(bad), "--out", str(tmp_path)]) == 2
    assert f"--config {bad}: strategies" in capsys.readouterr().err
    assert main(["bench", "--config", str(tmp_path / "missing.toml"), "--out", str(tmp_path)]) == 2
    assert main(["bench", "--report-only", "--out", str(tmp_path / "empty")]) == 2
    run_sweep(_spec(tmp_path / "done"), backend="inline", progress=False)
    assert main(["bench", "--report-only", "--out", str(tmp_path / "done")]) == 0
    assert (tmp_path / "done" / "report.md").is_file()


def test_address_without_ray_is_an_error(fake, tmp_path, capsys):
    args = ["bench", "--objects", "box", "--strategies", "random", "--seeds", "0", "--rig", "fake"]
    assert main([*args, "--backend", "process", "--address", "127.0.0.1:6379", "--out", str(tmp_path)]) == 2
    assert capsys.readouterr().err.startswith("nbvjax bench: --address")


@pytest.mark.slow
def test_ray_backend_matches_inline(fake, tmp_path):
    pytest.importorskip("ray")
    rows = run_sweep(_spec(tmp_path / "ray"), workers=2, backend="ray", progress=False)
    inline = run_sweep(_spec(tmp_path / "inline"), backend="inline", progress=False)
    assert _timeless(rows) == _timeless(inline)


@pytest.mark.slow
def test_wam_and_free_rows_share_the_schema(tmp_path):
    """One short run on each real rig: the same per-view keys, lists of one length per view."""
    keys = ("coverage", "fscore_2mm", "fscore_5mm", "mean_entropy", "motion_cost", "path_length", "decision_s")
    wam = run_one(RunKey("box", "information", 0, "wam"), dict(max_views=2, max_grasps=1, grid=64))
    free = run_one(RunKey("box", "information", 0, "free"), dict(max_views=3, candidates=16, grid=32))
    for row, n in ((wam, wam["views"]), (free, 3)):
        assert row["views"] == n >= 1
        assert all(len(row[k]) == n for k in (*keys, "directions")), row
        assert row["final"]["coverage"] == pytest.approx(row["coverage"][-1])
        assert all(b >= a for a, b in zip(row["motion_cost"], row["motion_cost"][1:]))


def test_a_misspelt_wam_realism_is_an_error_not_the_ideal_rig():
    with pytest.raises(ValueError, match="options.wam: realism"):
        run_one(RunKey("box", "information", 0, "wam"), {"realism": "realstic"})
