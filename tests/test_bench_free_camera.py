"""The free-camera rig (nbvjax.bench.free_camera) against independent references.

The fast tests drive the real renderer, fusion, mesh extraction and metrics with a stand-in strategy (a
NumPy count of unknown voxels on the camera's side of the object), so that they test the rig and not the
strategies' compile time; the real strategies (``nbvjax.strategies.score_views``) run in the slow tests.
"""

import itertools
import json
import math
from dataclasses import replace

import jax
import numpy as np
import pytest
import trimesh
from data_paths import YCB

import nbvjax.bench.free_camera as fc
from nbvjax.bench.free_camera import (
    FreeCameraConfig,
    FreeCameraResult,
    allowed_candidates,
    candidate_directions,
    free_camera_poses,
    great_circle_angles,
    resolve_object,
    run_free_camera,
)
from nbvjax.ray_window import sphere_window
from nbvjax.sensor import DepthSensor
from nbvjax.sim import make_object
from nbvjax.volume import Volume

SMALL = FreeCameraConfig(candidates=16, max_views=5, grid=32, n_eval_samples=2000)
JSON_FIELDS = {
    "object",
    "strategy",
    "seed",
    "rig",
    "views",
    "coverage",
    "fscore_2mm",
    "fscore_5mm",
    "mean_entropy",
    "motion_cost",
    "path_length",
    "decision_s",
    "directions",
    "wall_s",
    "config",
}
PER_VIEW = ("coverage", "fscore_2mm", "fscore_5mm", "mean_entropy", "motion_cost", "path_length", "decision_s")


class UnknownSideScorer:
    """Stand-in ``score_views``: per pose, the unknown voxels on the camera's side of the volume's centre
    (a plain NumPy NBV heuristic); records each call's arguments."""

    def __init__(self):
        self.calls = []

    def __call__(self, volume, T_obj_cams, sensor, strategy, *, stride=8, occluder=None, key=None, window="auto"):
        assert isinstance(volume, Volume)
        self.calls.append(dict(strategy=strategy, stride=stride, key=np.asarray(key), poses=np.asarray(T_obj_cams)))
        centres = np.asarray(volume.centers()).reshape(-1, 3)
        unknown = np.asarray(volume.unknown).reshape(-1)
        mid = 0.5 * (np.asarray(volume.lower) + np.asarray(volume.upper))
        cams = np.asarray(T_obj_cams)[:, :3, 3] - mid
        scores = ((centres[unknown] - mid) @ cams.T > 0).sum(axis=0).astype(np.float64)
        self.calls[-1]["scores"] = scores
        return scores


@pytest.fixture
def stand_in(monkeypatch):
    scorer = UnknownSideScorer()
    monkeypatch.setattr(fc, "_score_views", lambda: scorer)
    return scorer


@pytest.fixture(scope="module")
def box_run():
    """One run on the procedural box with the stand-in strategy, and the scorer's record of it."""
    scorer = UnknownSideScorer()
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(fc, "_score_views", lambda: scorer)
        result = run_free_camera("box", "information", seed=3, config=SMALL)
    return result, scorer


def _angle(a, b) -> float:
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.arccos(np.clip(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)), -1.0, 1.0)))


# --- geometry -----------------------------------------------------------------------------------------
def test_candidate_poses_look_at_the_centre_from_the_distance():
    d = candidate_directions(40)
    centre = np.array([0.01, -0.02, 0.07])
    T = free_camera_poses(d, 0.8, centre).astype(np.float64)
    assert T.shape == (40, 4, 4)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(T[:, :3, 3], centre - 0.8 * d, atol=2e-6)  # camera at centre - distance * d
    np.testing.assert_allclose(T[:, :3, 2], d, atol=2e-6)  # optical axis = the viewing direction
    R = T[:, :3, :3]
    np.testing.assert_allclose(R.transpose(0, 2, 1) @ R, np.broadcast_to(np.eye(3), R.shape), atol=1e-5)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-5)
    # roll 0: image rows horizontal (camera x has no z), image up (camera -y) towards world +z
    np.testing.assert_allclose(R[:, 2, 0], 0.0, atol=2e-6)
    assert np.all(-R[:, 2, 1] >= -1e-6)
    # the centre projects onto the principal point: it lies on the optical axis at depth 0.8
    p_cam = np.einsum("nji,nj->ni", R, centre - T[:, :3, 3])
    np.testing.assert_allclose(p_cam, np.tile([0.0, 0.0, 0.8], (40, 1)), atol=5e-6)


def test_great_circle_angles_match_arccos():
    rng = np.random.default_rng(0)
    d = rng.normal(size=(12, 3)) * rng.uniform(0.5, 2.0, size=(12, 1))
    ref = [_angle(d[i], d[i + 1]) for i in range(11)]
    np.testing.assert_allclose(great_circle_angles(d), ref, atol=1e-9)
    np.testing.assert_allclose(great_circle_angles([[1, 0, 0], [1, 0, 0], [-1, 0, 0]]), [0.0, math.pi], atol=1e-12)


@pytest.mark.parametrize("t_theta_deg", [0.0, 10.0, 40.0])
def test_allowed_candidates_exclude_used_and_their_neighbours(t_theta_deg):
    d = candidate_directions(64)
    used = [0, 17, 40]
    ok = allowed_candidates(d, used, math.radians(t_theta_deg))
    for i in range(64):
        closest = min(math.degrees(_angle(d[i], d[u])) for u in used)
        assert ok[i] == (i not in used and closest > t_theta_deg - 1e-4), (i, closest)


# --- a run (stand-in strategy) ----------------------------------------------------------------------------
def test_run_fields_motion_and_json(box_run):
    result, scorer = box_run
    assert isinstance(result, FreeCameraResult)
    assert (result.object, result.strategy, result.seed, result.rig, result.views) == (
        "box",
        "information",
        3,
        "free",
        5,
    )
    for key in PER_VIEW:
        assert len(getattr(result, key)) == 5, key
    chosen = np.asarray(result.directions)
    assert chosen.shape == (5, 3)
    steps = [_angle(chosen[i], chosen[i + 1]) for i in range(4)]
    np.testing.assert_allclose(result.motion_cost, np.concatenate([[0.0], np.cumsum(steps)]), atol=1e-9)
    np.testing.assert_allclose(result.path_length, SMALL.distance * np.asarray(result.motion_cost), atol=1e-12)
    assert result.decision_s[0] == 0.0 and all(t > 0 for t in result.decision_s[1:])
    row = json.loads(json.dumps(result.to_json()))
    assert set(row) == JSON_FIELDS
    assert FreeCameraConfig.from_json(row["config"]) == SMALL
    assert FreeCameraResult.from_json(row) == result
    # the strategy was asked for every candidate each time, with the run's stride and a key per view
    assert len(scorer.calls) == 4
    candidates = candidate_directions(SMALL.candidates)
    for i, call in enumerate(scorer.calls, start=1):
        np.testing.assert_allclose(call["poses"][:, :3, 2], candidates, atol=2e-6)
        assert call["stride"] == SMALL.stride and call["strategy"] == "information"
        np.testing.assert_array_equal(call["key"], np.asarray(jax.random.fold_in(jax.random.PRNGKey(3), i)))


def test_run_chooses_allowed_argmax_and_never_revisits(box_run):
    result, scorer = box_run
    candidates = candidate_directions(SMALL.candidates)
    chosen = np.asarray(result.directions)
    index = [int(np.argmin(np.linalg.norm(candidates - c, axis=1))) for c in chosen]
    np.testing.assert_allclose(candidates[index], chosen, atol=1e-12)  # every view is a candidate
    first = np.asarray(SMALL.first_direction) / np.linalg.norm(SMALL.first_direction)
    assert index[0] == int(np.argmin([_angle(c, first) for c in candidates]))
    for i, j in itertools.combinations(range(5), 2):
        assert _angle(chosen[i], chosen[j]) > SMALL.t_theta  # distinct and t_theta apart
    for view, call in enumerate(scorer.calls, start=1):  # each next view: the best-scored allowed candidate
        used = index[:view]
        allowed = [
            k
            for k in range(SMALL.candidates)
            if min(_angle(candidates[k], candidates[u]) for u in used) > SMALL.t_theta
        ]
        best = max(allowed, key=lambda k: (call["scores"][k], -k))  # ties: the lowest index
        assert index[view] == best


def test_coverage_rises_to_a_high_value(box_run):
    result, _ = box_run
    cov = np.asarray(result.coverage)
    assert np.all(np.diff(cov) >= -0.02), cov  # non-decreasing within the sampling noise
    assert cov[0] < 0.8 and cov[-1] >= 0.9, cov
    assert result.fscore_5mm[-1] >= 0.8
    assert all(np.isfinite(result.mean_entropy))


def test_same_seed_same_result_other_seed_other_noise(box_run, stand_in):
    result, _ = box_run
    again = run_free_camera("box", "information", seed=3, config=SMALL)
    timing = {"wall_s", "decision_s"}
    a, b = result.to_json(), again.to_json()
    assert {k: v for k, v in a.items() if k not in timing} == {k: v for k, v in b.items() if k not in timing}
    other = run_free_camera("box", "information", seed=4, config=SMALL)
    assert other.mean_entropy != result.mean_entropy  # the seed seeds the sensor noise


def test_a_static_window_is_passed_to_score_views(monkeypatch):
    windows = []
    scorer = UnknownSideScorer()

    def with_window(volume, T_obj_cams, sensor, strategy, *, stride=8, occluder=None, key=None, window="auto"):
        windows.append(window)
        return scorer(volume, T_obj_cams, sensor, strategy, stride=stride, key=key)

    monkeypatch.setattr(fc, "_score_views", lambda: with_window)
    run_free_camera("box", "information", seed=0, config=replace(SMALL, max_views=3))
    mesh = make_object("box")
    side = 1.25 * float(np.max(mesh.extents)) + 2 * SMALL.margin
    radius = 0.5 * math.sqrt(3) * 0.8 * side  # the scan's window sphere (nbvjax.scan.model.initial_volume)
    expected = sphere_window(radius, SMALL.distance, DepthSensor.primesense().intrinsics, SMALL.stride)
    assert windows == [tuple(expected)] * 2


@pytest.mark.slow  # a free-camera run to its end (~8 s here)
def test_wide_t_theta_stops_when_no_candidate_is_left(stand_in):
    config = FreeCameraConfig(candidates=8, max_views=8, grid=32, n_eval_samples=500, t_theta=math.radians(100))
    result = run_free_camera(make_object("pill_bottle"), "random", seed=0, config=config)
    chosen = np.asarray(result.directions)
    assert result.object == "mesh" and 1 <= result.views < 8 and len(result.coverage) == result.views
    for i, j in itertools.combinations(range(result.views), 2):
        assert _angle(chosen[i], chosen[j]) > math.radians(100)


# --- objects and bad input --------------------------------------------------------------------------------
def test_resolve_object_names(tmp_path):
    assert resolve_object("box")[0] == "box"
    mesh = trimesh.creation.icosphere(radius=0.05)
    assert resolve_object(mesh)[0] == "mesh"
    path = tmp_path / "my_sphere.stl"
    mesh.export(path)
    name, loaded = resolve_object(str(path))
    assert name == "my_sphere" and len(loaded.faces) == len(mesh.faces)


def test_resolve_ycb_name():
    if not (YCB / "003_cracker_box" / "nontextured.stl").is_file():
        pytest.skip(f"shared YCB data not found at {YCB}")
    name, mesh = resolve_object("003_cracker_box")
    assert name == "003_cracker_box" and len(mesh.faces) == 16384


@pytest.mark.parametrize(
    "field, value",
    [
        ("candidates", 0),
        ("candidates", 4.0),
        ("distance", -0.7),
        ("distance", float("nan")),
        ("max_views", 0),
        ("max_views", 65),
        ("grid", 4),
        ("margin", -0.01),
        ("stride", 0),
        ("noise", 1),
        ("sensor_artifacts", "yes"),
        ("first_direction", (0.0, 0.0, 0.0)),
        ("first_direction", (1.0, 0.0)),
        ("t_theta", 4.0),
        ("n_eval_samples", 10),
    ],
)
def test_bad_config_names_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        FreeCameraConfig(**{field: value})


@pytest.mark.parametrize(
    "kwargs, name",
    [
        (dict(obj="no_such_object"), "obj"),
        (dict(obj=42), "obj"),
        (dict(strategy="telepathy"), "strategy"),
        (dict(seed=-1), "seed"),
        (dict(seed=1.5), "seed"),
        (dict(config={"grid": 32}), "config"),
        (dict(config=FreeCameraConfig(distance=0.55)), "distance"),
    ],
)
def test_bad_run_input_names_the_argument(kwargs, name):
    args = dict(obj="box", strategy="information", seed=0, config=SMALL) | kwargs
    with pytest.raises(ValueError, match=name):
        run_free_camera(args.pop("obj"), **args)


# --- the real strategies (slow: each compiles its ray casting) ----------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("strategy", ["information", "planetarium", "random", "occlusion_aware", "rear_side_entropy"])
def test_real_strategies_model_the_box(strategy):
    result = run_free_camera("box", strategy, seed=0, config=SMALL)
    assert result.views == 5 and result.strategy == strategy
    assert result.coverage[-1] >= 0.85, result.coverage
    chosen = np.asarray(result.directions)
    assert len({tuple(np.round(c, 9)) for c in chosen}) == 5


@pytest.mark.slow
def test_random_strategy_is_seeded():
    a = run_free_camera("box", "random", seed=1, config=SMALL)
    b = run_free_camera("box", "random", seed=1, config=SMALL)
    c = run_free_camera("box", "random", seed=2, config=SMALL)
    assert a.directions == b.directions and a.coverage == b.coverage
    assert a.directions != c.directions
