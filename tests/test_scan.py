"""The autonomous loop end to end at small settings: determinism, save + resume, entropy falling view after
view, the run directory, and bad input (missing / non-mesh / too large objects, no feasible view)."""

import dataclasses
import json

import numpy as np
import pytest
import trimesh

from nbvjax.cli import build_parser, main, scan_config
from nbvjax.report import write_run
from nbvjax.rundir import load_run
from nbvjax.scan import ScanConfig, ScanError, Scanner, load_state, run_scan

SMALL = ScanConfig(
    max_grasps=2,
    max_views=4,
    max_views_per_grasp=2,
    voxel_size=0.004,
    n_directions=24,
    n_rolls=2,
    ranges=(0.7, 0.8),
    rate_hz=1.0,
    n_grasp_approaches=12,
    n_grasp_rolls=2,
    top_grasps=3,
    n_eval_samples=3000,
)
OBJECT = "pill_bottle"


def _without_timings(history: dict) -> dict:
    views = [{k: v for k, v in view.items() if k != "timings"} for view in history["views"]]
    return dict(history, views=views)


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    out = tmp_path_factory.mktemp("scan") / "run"
    return run_scan(OBJECT, SMALL, out=out)


def test_scan_runs_the_whole_loop_and_writes_the_run_directory(uninterrupted):
    res = uninterrupted
    st = res.state
    assert st.done and st.stop_reason
    assert 1 <= len(st.grasps) <= SMALL.max_grasps and 1 <= len(st.views) <= SMALL.max_views
    run = load_run(res.out)  # the viewer's reader accepts it
    assert run.num_views == len(st.views)
    summary = json.loads((res.out / "summary.json").read_text())
    for key in ("coverage", "fscore_2mm", "fscore_5mm", "chamfer_mm", "views", "grasps", "seconds"):
        assert key in summary
    assert summary["views"] == len(st.views) and summary["grasps"] == len(st.grasps)
    assert 0.0 < summary["coverage"] <= 1.0 and summary["chamfer_mm"] > 0
    assert (
        (res.out / "mesh.ply").is_file()
        and (res.out / "entropy.png").is_file()
        and (res.out / "coverage.png").is_file()
    )
    # Every view's camera pose is where the arm's joints put the camera relative to the held object.
    scanner = Scanner(OBJECT, SMALL)
    for view in st.views:
        grasp = st.grasps[view["grasp"]]
        rig_state = scanner.rig.state(np.asarray(view["q"]))
        T_world_obj = rig_state.T_world_hand @ np.asarray(grasp["T_hand_obj"])
        np.testing.assert_allclose(
            np.linalg.inv(T_world_obj) @ rig_state.T_world_cam, np.asarray(view["T_obj_cam"]), atol=5e-3
        )


def test_mean_entropy_falls_view_after_view(uninterrupted):
    entropy = np.array([v["mean_entropy"] for v in uninterrupted.state.views])
    assert entropy[-1] < entropy[0] - 0.3
    assert np.all(np.diff(entropy) < 0.05), entropy


def test_same_seed_same_history_and_resume_matches_uninterrupted(uninterrupted, tmp_path):
    # Interrupt after the initial grasp and one view, save, and resume in a fresh scanner.
    scanner = Scanner(OBJECT, SMALL)
    state = scanner.new_state()
    for _ in range(2):
        scanner.step(state)
    out = tmp_path / "resumed"
    write_run(out, state, scanner.robot.joint_names, mesh=scanner.last_mesh)
    reloaded = load_state(out / "state")
    assert reloaded.rng_state == state.rng_state and reloaded.q == state.q
    np.testing.assert_array_equal(np.asarray(reloaded.volume.sdf), np.asarray(state.volume.sdf))
    resumed = run_scan(OBJECT, SMALL, out=out, resume=True)
    a = json.loads((uninterrupted.out / "history.json").read_text())
    b = json.loads((out / "history.json").read_text())
    assert _without_timings(a) == _without_timings(b)
    for name in ("sdf", "weight", "empty"):
        np.testing.assert_array_equal(
            np.asarray(getattr(resumed.state.volume, name)), np.asarray(getattr(uninterrupted.state.volume, name))
        )
    assert resumed.metrics == uninterrupted.metrics


def test_another_seed_gives_another_history(uninterrupted):
    other = Scanner(OBJECT, ScanConfig(**{**SMALL.__dict__, "seed": 1, "max_views": 1}))
    state = other.new_state()
    for _ in range(2):
        other.step(state)
    assert (
        state.views[0]["T_obj_cam"] != uninterrupted.state.views[0]["T_obj_cam"]
        or state.views[0]["quality"] != uninterrupted.state.views[0]["quality"]
    )


def test_no_feasible_view_stops_with_a_clear_error_and_saves(tmp_path):
    far = ScanConfig(**{**SMALL.__dict__, "ranges": (3.0,)})  # no camera pose 3 m from the object is reachable
    out = tmp_path / "far"
    with pytest.raises(ScanError, match="no feasible view"):
        run_scan(OBJECT, far, out=out)
    saved = load_state(out / "state")
    assert saved.done and "no feasible view" in saved.stop_reason and len(saved.grasps) == 1
    assert (out / "history.json").is_file() and (out / "summary.json").is_file()


def test_cli_bad_objects_exit_non_zero_with_a_message(tmp_path, capsys):
    missing = tmp_path / "missing.stl"
    assert main(["scan", "--object", str(missing), "--out", str(tmp_path / "a"), "--quiet"]) == 2
    assert "not a readable file" in capsys.readouterr().err
    garbage = tmp_path / "garbage.stl"
    garbage.write_text("this is not a mesh")
    assert main(["scan", "--object", str(garbage), "--out", str(tmp_path / "b"), "--quiet"]) == 2
    assert "garbage.stl" in capsys.readouterr().err
    big = tmp_path / "big.stl"
    trimesh.creation.box(extents=(0.8, 0.6, 0.5)).export(big)
    assert main(["scan", "--object", str(big), "--out", str(tmp_path / "c"), "--quiet"]) == 2
    assert "too large" in capsys.readouterr().err
    assert main(["scan", "--gain", "nonsense", "--quiet"]) == 2
    assert "--gain" in capsys.readouterr().err


def test_views_follow_the_paper_threshold_and_the_last_grasp_the_completion_threshold(uninterrupted):
    st = uninterrupted.state
    assert st.grasps[-1]["final"] or len(st.grasps) < SMALL.max_grasps
    for k, view in enumerate(st.views):
        grasp = st.grasps[view["grasp"]]
        area = st.views[k - 1]["model_area"] if k else None
        final = grasp["final"] and k >= grasp.get("taken_again_at_view", grasp["first_view"])
        expected = SMALL.t_q if not final or area is None else min(SMALL.t_q, SMALL.t_q_final_per_area * area)
        assert view["t_q"] == pytest.approx(expected, rel=1e-12)
        if k > 0:  # the first view (nothing seen yet) is the cheapest; every later one reached its threshold
            assert view["quality"] >= view["t_q"]
    for grasp in st.grasps[1:]:
        assert grasp["quality"] >= grasp["threshold"]
        assert grasp["final"] == (grasp["index"] + 1 >= SMALL.max_grasps or grasp["quality"] < SMALL.t_q)


def test_completion_threshold_scales_with_the_model_and_none_is_the_paper():
    paper = Scanner(OBJECT, ScanConfig(t_q_final_per_area=None))
    scaled = Scanner(OBJECT, ScanConfig(t_q_final_per_area=0.05))
    state = paper.new_state()
    assert paper.completion_threshold(state) == scaled.completion_threshold(state) == ScanConfig().t_q
    state.views.append(dict(model_area=0.02))
    assert paper.completion_threshold(state) == ScanConfig().t_q
    assert scaled.completion_threshold(state) == pytest.approx(0.001)
    state.views.append(dict(model_area=0.5))  # a large object: never above t_q
    assert scaled.completion_threshold(state) == ScanConfig().t_q
    with pytest.raises(ValueError, match="t_q_final_per_area"):
        ScanConfig(t_q_final_per_area=-1.0)


def test_cli_paper_stop_turns_the_completion_threshold_off():
    assert scan_config(build_parser().parse_args(["scan"])).t_q_final_per_area == ScanConfig().t_q_final_per_area
    assert scan_config(build_parser().parse_args(["scan", "--paper-stop"])).t_q_final_per_area is None


def test_a_regrasp_without_any_view_above_the_threshold_ends_that_grasp_not_the_scan(monkeypatch, tmp_path):
    """select_grasp scores each grasp with the first grasp's camera joints; from the real lifted pose a chosen
    re-grasp may have no view above its threshold. That grasp ends without views and the loop goes on."""
    import equinox as eqx
    import jax.numpy as jnp

    import nbvjax.scan as scan_module

    real = scan_module.select_view
    first_hand = []

    def no_view_after_a_regrasp(*args, **kwargs):
        sel = real(*args, **kwargs)
        T_obj_hand = np.asarray(args[4])
        first_hand.append(T_obj_hand) if not first_hand else None
        if not np.allclose(T_obj_hand, first_hand[0]):
            sel = eqx.tree_at(lambda s: s.found, sel, jnp.asarray(False))
        return sel

    monkeypatch.setattr(scan_module, "select_view", no_view_after_a_regrasp)
    config = dataclasses.replace(SMALL, max_views=6)
    result = run_scan(OBJECT, config, out=tmp_path / "run")
    st = result.state
    assert st.done and len(st.grasps) >= 2, st.stop_reason
    assert all(g.get("no_view") for g in st.grasps[1:])
    assert all(v["grasp"] == 0 for v in st.views)
    assert "grasp limit" in st.stop_reason or "no candidate grasp" in st.stop_reason or "no legal" in st.stop_reason


def test_with_no_re_grasp_the_grasp_just_put_down_is_imaged_down_to_the_completion_threshold(monkeypatch, tmp_path):
    import nbvjax.grasps

    monkeypatch.setattr(nbvjax.grasps, "candidate_grasps", lambda *args, **kwargs: [])
    # A high t_q ends the grasp's first round early; t_c (a small object's area x 0.05) lies far below it.
    config = dataclasses.replace(SMALL, max_views=6, max_views_per_grasp=6, max_grasps=3, t_q=0.03)
    st = run_scan(OBJECT, config, out=tmp_path / "run").state
    assert len(st.grasps) == 1
    grasp = st.grasps[0]
    again = grasp["taken_again_at_view"]
    assert 1 <= again < len(st.views) and grasp["final"]
    assert all(v["t_q"] == config.t_q for v in st.views[:again])
    assert all(v["t_q"] < config.t_q and v["quality"] >= v["t_q"] for v in st.views[again:])
    assert st.stop_reason in ("no legal re-grasp on the partial model", "view limit (6) reached")


def test_plan_view_is_what_the_next_view_chooses_from():
    """Scanner.plan_view on a mid-scan state gives the candidate table the next step records and chooses
    from; fuse_motion fuses the same frames the step fuses, without moving state.q."""
    import copy

    scanner = Scanner(OBJECT, SMALL)
    state = scanner.new_state()
    while len(state.views) < 1:
        scanner.step(state)
    sel = scanner.plan_view(state)
    trial = copy.deepcopy(state)
    q_to = np.asarray(sel.table.q[int(sel.index)], np.float64)
    frames, seconds = scanner.fuse_motion(trial, q_to)
    assert frames >= 2 and seconds > 0 and trial.q == state.q
    assert float(np.asarray(trial.volume.weight).sum()) > float(np.asarray(state.volume.weight).sum())
    scanner.step(state)
    assert len(state.views) == 2 and state.views[-1]["grasp"] == 0
    recorded = state.views[-1]["candidates"]
    np.testing.assert_allclose(np.asarray(sel.table.quality), recorded["quality"], rtol=1e-6, atol=1e-9)
    assert recorded["chosen"] == int(sel.index)
    np.testing.assert_allclose(state.q, q_to)
    # the step moved and fused exactly as fuse_motion did on the copy (same noise stream)
    for name in ("sdf", "weight", "empty"):
        np.testing.assert_array_equal(np.asarray(getattr(trial.volume, name)), np.asarray(getattr(state.volume, name)))
