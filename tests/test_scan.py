"""The autonomous loop end to end at small settings: determinism, save + resume, entropy falling view after
view, the run directory, and bad input (missing / non-mesh / too large objects, no feasible view)."""

import dataclasses
import json
import re

import numpy as np
import pytest
import trimesh
from scan_fixture import OBJECT, SMALL_SETTINGS

from nbvjax.cli import CLIPPED_MESSAGE, _summary_table, build_parser, main, scan_config
from nbvjax.rundir import load_run
from nbvjax.scan import (
    GraspRecord,
    ScanConfig,
    ScanError,
    Scanner,
    ViewCandidates,
    ViewRecord,
    load_state,
    run_scan,
    write_checkpoint,
)

SMALL = dataclasses.replace(ScanConfig(), **SMALL_SETTINGS)  # the settings of the session's short scan


def _view_with_area(area: float) -> ViewRecord:
    """A view record whose only meaningful figure is the model area (m^2)."""
    none = ViewCandidates(np.zeros((0, 4, 4)), np.zeros(0), np.zeros(0, bool), None)
    eye = np.eye(4)
    return ViewRecord(
        index=0,
        grasp=0,
        direction=np.array([0.0, 0.0, 1.0]),
        T_obj_cam=eye,
        T_world_cam=eye,
        q=np.zeros(3),
        quality=0.0,
        t_q=0.0,
        cost=0.0,
        score=0.0,
        trajectory_time=0.0,
        frames=0,
        candidates=none,
        mean_entropy=0.0,
        hole_fraction=0.0,
        model_area=area,
        coverage=None,
        timings={},
    )


def _rows(table: str) -> dict[str, str]:
    """The CLI's summary table as {name: value} (columns at least two spaces apart)."""
    pairs = (re.fullmatch(r"(.+?)\s{2,}(.*)", line.strip()) for line in table.splitlines())
    return {m.group(1): m.group(2) for m in pairs if m is not None}


def _without_timings(history: dict) -> dict:
    views = [{k: v for k, v in view.items() if k != "timings"} for view in history["views"]]
    return dict(history, views=views)


@pytest.fixture
def uninterrupted(small_scan_result):
    """The session's short scan (``scan_fixture``): ``run_scan(OBJECT, SMALL, out=..., record=...)``, uninterrupted."""
    return small_scan_result


def test_scan_runs_the_whole_loop_and_writes_the_run_directory(uninterrupted):
    res = uninterrupted
    st = res.state
    assert st.done and st.stop_reason
    assert 1 <= len(st.grasps) <= SMALL.max_grasps and 1 <= len(st.views) <= SMALL.max_views
    run = load_run(res.out)  # the viewer's reader accepts it
    assert run.num_views == len(st.views)
    summary = json.loads((res.out / "summary.json").read_text())
    assert "model" not in _rows(_summary_table(res))  # the CLI's row of an empty model
    for key in ("coverage", "fscore_2mm", "fscore_5mm", "chamfer_mm", "views", "grasps", "seconds"):
        assert key in summary
    assert summary["views"] == len(st.views) and summary["grasps"] == len(st.grasps)
    assert 0.0 < summary["coverage"] <= 1.0 and summary["chamfer_mm"] > 0
    # mesh.ply is the whole model; object_mesh.ply its object part, the rest counted (nbvjax.components)
    whole, alone = len(run.final_mesh().vertices), len(run.object_mesh().vertices)
    assert isinstance(summary["stray_components"], int) and isinstance(summary["hole_filled_islands"], int)
    assert 0 < alone and alone + summary["stray_vertices"] <= whole
    assert (
        (res.out / "mesh.ply").is_file()
        and (res.out / "entropy.png").is_file()
        and (res.out / "coverage.png").is_file()
    )
    # Every view's camera pose is where the arm's joints put the camera relative to the held object.
    scanner = Scanner(OBJECT, SMALL)
    for view in st.views:
        grasp = st.grasps[view.grasp]
        rig_state = scanner.rig.bodies.state(view.q)
        T_world_obj = rig_state.T_world_hand @ grasp.T_hand_obj
        np.testing.assert_allclose(np.linalg.inv(T_world_obj) @ rig_state.T_world_cam, view.T_obj_cam, atol=5e-3)


def test_mean_entropy_falls_view_after_view(uninterrupted):
    entropy = np.array([v.mean_entropy for v in uninterrupted.state.views])
    assert entropy[-1] < entropy[0] - 0.3
    assert np.all(np.diff(entropy) < 0.05), entropy


@pytest.mark.slow
def test_same_seed_same_history_and_resume_matches_uninterrupted(tmp_path):
    # The session's short scan is recorded, and a recording hands the loop whole-millimetre depths: the
    # scan to match is the same one unrecorded (the recording rig cannot resume a scan).
    uninterrupted = run_scan(OBJECT, SMALL, out=tmp_path / "uninterrupted")
    # Interrupt after the initial grasp and one view, save, and resume in a fresh scanner.
    scanner = Scanner(OBJECT, SMALL)
    state = scanner.new_state()
    for _ in range(2):
        scanner.step(state)
    out = tmp_path / "resumed"
    write_checkpoint(out, state, scanner.robot.joint_names, mesh=scanner.last_mesh)
    reloaded = load_state(out / "state")
    assert reloaded.sim_state == state.sim_state and reloaded.q == state.q
    assert reloaded.views == state.views and reloaded.grasps == state.grasps
    np.testing.assert_array_equal(np.asarray(reloaded.fused().sdf), np.asarray(state.fused().sdf))
    resumed = run_scan(OBJECT, SMALL, out=out, resume=True)
    a = json.loads((uninterrupted.out / "history.json").read_text())
    b = json.loads((out / "history.json").read_text())
    assert _without_timings(a) == _without_timings(b)
    for name in ("sdf", "weight", "empty"):
        np.testing.assert_array_equal(
            np.asarray(getattr(resumed.state.volume, name)), np.asarray(getattr(uninterrupted.state.volume, name))
        )
    assert resumed.metrics == uninterrupted.metrics


@pytest.mark.slow
def test_another_seed_gives_another_history(uninterrupted):
    other = Scanner(OBJECT, ScanConfig(**{**SMALL.__dict__, "seed": 1, "max_views": 1}))
    state = other.new_state()
    for _ in range(2):
        other.step(state)
    assert (
        not np.array_equal(state.views[0].T_obj_cam, uninterrupted.state.views[0].T_obj_cam)
        or state.views[0].quality != uninterrupted.state.views[0].quality
    )


@pytest.mark.slow
def test_no_feasible_view_stops_with_a_clear_error_and_saves(tmp_path):
    far = ScanConfig(**{**SMALL.__dict__, "ranges": (3.0,)})  # no camera pose 3 m from the object is reachable
    out = tmp_path / "far"
    with pytest.raises(ScanError, match="no feasible view"):
        run_scan(OBJECT, far, out=out)
    saved = load_state(out / "state")
    assert saved.done and "no feasible view" in saved.stop_reason and len(saved.grasps) == 1
    assert (out / "history.json").is_file() and (out / "summary.json").is_file()
    assert json.loads((out / "summary.json").read_text())["complete"] is False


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
    assert st.grasps[-1].final or len(st.grasps) < SMALL.max_grasps
    assert SMALL.t_q_final_per_area is not None
    for k, view in enumerate(st.views):
        grasp = st.grasps[view.grasp]
        area = st.views[k - 1].model_area if k else None
        again = grasp.first_view if grasp.taken_again_at_view is None else grasp.taken_again_at_view
        final = grasp.final and k >= again
        expected = SMALL.t_q if not final or area is None else min(SMALL.t_q, SMALL.t_q_final_per_area * area)
        assert view.t_q == pytest.approx(expected, rel=1e-12)
        if k > 0:  # the first view (nothing seen yet) is the cheapest; every later one reached its threshold
            assert view.quality >= view.t_q
    for grasp in st.grasps[1:]:
        assert grasp.quality is not None and grasp.threshold is not None
        assert grasp.quality >= grasp.threshold
        assert grasp.final == (grasp.index + 1 >= SMALL.max_grasps or grasp.quality < SMALL.t_q)


def test_completion_threshold_scales_with_the_model_and_none_is_the_paper():
    paper = Scanner(OBJECT, ScanConfig(t_q_final_per_area=None))
    scaled = Scanner(OBJECT, ScanConfig(t_q_final_per_area=0.05))
    state = paper.new_state()
    assert paper.completion_threshold(state) == scaled.completion_threshold(state) == ScanConfig().t_q
    state.views.append(_view_with_area(0.02))
    assert paper.completion_threshold(state) == ScanConfig().t_q
    assert scaled.completion_threshold(state) == pytest.approx(0.001)
    state.views.append(_view_with_area(0.5))  # a large object: never above t_q
    assert scaled.completion_threshold(state) == ScanConfig().t_q
    with pytest.raises(ValueError, match="t_q_final_per_area"):
        ScanConfig(t_q_final_per_area=-1.0)


def test_cli_paper_stop_turns_the_completion_threshold_off():
    assert scan_config(build_parser().parse_args(["scan"])).t_q_final_per_area == ScanConfig().t_q_final_per_area
    assert scan_config(build_parser().parse_args(["scan", "--paper-stop"])).t_q_final_per_area is None


@pytest.mark.slow
def test_a_regrasp_without_any_view_above_the_threshold_ends_that_grasp_not_the_scan(monkeypatch, tmp_path):
    """select_grasp scores each grasp with the first grasp's camera joints; from the real lifted pose a chosen
    re-grasp may have no view above its threshold. That grasp ends without views and the loop goes on."""
    import equinox as eqx
    import jax.numpy as jnp

    import nbvjax.scan.planning as planning

    real = planning.select_view
    first_hand = []

    def no_view_after_a_regrasp(*args, **kwargs):
        sel = real(*args, **kwargs)
        T_obj_hand = np.asarray(args[4])
        first_hand.append(T_obj_hand) if not first_hand else None
        if not np.allclose(T_obj_hand, first_hand[0]):
            sel = eqx.tree_at(lambda s: s.found, sel, jnp.asarray(False))
        return sel

    monkeypatch.setattr(planning, "select_view", no_view_after_a_regrasp)
    config = dataclasses.replace(SMALL, max_views=6)
    result = run_scan(OBJECT, config, out=tmp_path / "run")
    st = result.state
    assert st.done and len(st.grasps) >= 2, st.stop_reason
    assert all(g.no_view for g in st.grasps[1:])
    assert all(v.grasp == 0 for v in st.views)
    assert "grasp limit" in st.stop_reason or "no candidate grasp" in st.stop_reason or "no legal" in st.stop_reason


@pytest.mark.slow
def test_with_no_re_grasp_the_grasp_just_put_down_is_imaged_down_to_the_completion_threshold(monkeypatch, tmp_path):
    import nbvjax.scan.planning as planning

    monkeypatch.setattr(planning, "candidate_grasps", lambda *args, **kwargs: [])
    # A high t_q ends the grasp's first round early; t_c (a small object's area x 0.05) lies far below it.
    config = dataclasses.replace(SMALL, max_views=6, max_views_per_grasp=6, max_grasps=3, t_q=0.03)
    st = run_scan(OBJECT, config, out=tmp_path / "run").state
    assert len(st.grasps) == 1
    grasp = st.grasps[0]
    again = grasp.taken_again_at_view
    assert again is not None and 1 <= again < len(st.views) and grasp.final
    assert all(v.t_q == config.t_q for v in st.views[:again])
    assert all(v.t_q < config.t_q and v.quality >= v.t_q for v in st.views[again:])
    assert st.stop_reason in ("no legal re-grasp on the partial model", "view limit (6) reached")


@pytest.mark.slow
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
    assert float(np.asarray(trial.fused().weight).sum()) > float(np.asarray(state.fused().weight).sum())
    scanner.step(state)
    assert len(state.views) == 2 and state.views[-1].grasp == 0
    recorded = state.views[-1].candidates
    np.testing.assert_allclose(np.asarray(sel.table.quality), recorded.quality, rtol=1e-6, atol=1e-9)
    assert recorded.chosen == int(sel.index)
    np.testing.assert_allclose(state.joints(), q_to)
    # the step moved and fused exactly as fuse_motion did on the copy (same noise stream)
    for name in ("sdf", "weight", "empty"):
        np.testing.assert_array_equal(np.asarray(getattr(trial.volume, name)), np.asarray(getattr(state.volume, name)))


def test_history_records_round_trip_their_json(uninterrupted):
    """The typed records write exactly the history.json entries and read them back."""
    st = uninterrupted.state
    history = json.loads((uninterrupted.out / "history.json").read_text())
    for record, kind, entries in ((ViewRecord, "views", st.views), (GraspRecord, "grasps", st.grasps)):
        for entry, doc in zip(entries, history[kind], strict=True):
            assert isinstance(entry, record)
            assert record.from_json(entry.to_json()) == entry
            assert list(entry.to_json()) == [k for k in doc if k != "mesh"]  # the keys, in their order
    view = st.views[0]
    assert view.T_obj_cam.shape == (4, 4) and view.T_obj_cam.dtype == np.float64
    with pytest.raises(ValueError):
        view.q[0] = 1.0  # read-only
    with pytest.raises(dataclasses.FrozenInstanceError):
        view.quality = 1.0  # type: ignore[misc]
    assert st.grasps[0].chosen is None and "chosen" not in st.grasps[0].to_json()


def test_an_empty_final_model_is_written_and_the_cli_says_so(tmp_path):
    from nbvjax.metrics import EmptyMeshWarning, evaluate
    from nbvjax.report import write_run
    from nbvjax.scan import ScanResult
    from nbvjax.surface import EMPTY_MESH_MESSAGE, ConfidenceMesh, extract_mesh
    from nbvjax.volume import Volume

    empty = extract_mesh(Volume.create((0.0, 0.0, 0.0), (0.04, 0.04, 0.04), 0.004))  # nothing observed
    assert empty.is_empty
    scanner = Scanner(OBJECT, SMALL)
    state = scanner.new_state()
    with pytest.warns(EmptyMeshWarning):
        metrics = evaluate(scanner.mesh, empty, 0.004, n_samples=500)
    out = tmp_path / "empty"
    write_run(out, state, scanner.robot.joint_names, mesh=empty, metrics=metrics, plots=True)
    assert ConfidenceMesh.load_ply(out / "mesh.ply").is_empty
    summary = json.loads((out / "summary.json").read_text())
    assert summary["coverage"] == 0.0 and summary["chamfer_mm"] is None and summary["mean_entropy"] is None
    rows = _rows(_summary_table(ScanResult(state, empty, metrics, out)))
    assert rows["model"] == EMPTY_MESH_MESSAGE
    assert rows["Chamfer"] == "none" and rows["mean entropy"] == "none" and rows["coverage"] == "0.00 %"
    assert "clipped" not in rows
    state.clipped = True  # a model cut off by the volume's faces (tests/test_clipping.py) is said so
    assert _rows(_summary_table(ScanResult(state, empty, metrics, out)))["clipped"] == CLIPPED_MESSAGE


def test_the_report_sits_below_the_loop_and_the_time_split_has_one_definition():
    """report and rundir import nothing of nbvjax.scan at run time (the loop imports them); one TIMING_KEYS."""
    import ast
    import inspect

    import nbvjax.report
    import nbvjax.rundir
    import nbvjax.scan

    for module in (nbvjax.report, nbvjax.rundir):
        tree = ast.parse(inspect.getsource(module))
        typing_only = {
            id(node)
            for block in ast.walk(tree)
            if isinstance(block, ast.If) and ast.unparse(block.test) == "TYPE_CHECKING"
            for node in ast.walk(block)
        }
        imported = [
            node.module if isinstance(node, ast.ImportFrom) else alias.name
            for node in ast.walk(tree)
            if isinstance(node, (ast.Import, ast.ImportFrom)) and id(node) not in typing_only
            for alias in node.names
        ]
        assert not [m for m in imported if m and m.startswith("nbvjax.scan")], module.__name__
    assert nbvjax.scan.TIMING_KEYS is nbvjax.rundir.TIMING_KEYS
    assert tuple(Scanner(OBJECT, SMALL).new_state().timings) == nbvjax.rundir.TIMING_KEYS
