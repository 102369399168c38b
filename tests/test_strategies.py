"""Every strategy behind ``nbvjax.strategies.score_views`` and through the planner (Alg. 1).

Reference: geometry. A sphere fused from one side has its far side unknown; every informative strategy
must score the view of the unseen side above the view of the side already seen, and the planner's
jitted per-candidate path must agree with the public scoring function.
"""

from __future__ import annotations

import jax
import numpy as np
import pytest
from analytic import look_at_matrix, sphere_depth

from nbvjax import DepthSensor, Volume, integrate
from nbvjax.planner import PlanConfig, planning_field, select_view
from nbvjax.raycast import surface_field
from nbvjax.scan import GAINS, ScanConfig
from nbvjax.strategies import STRATEGIES, VOLUMETRIC_STRATEGIES, is_volumetric, score_views

RADIUS = 0.05


@pytest.fixture(scope="module")
def seen_from_plus_x():
    """A sphere of 5 cm fused from +x only (3 frames about +x): its -x half was never seen."""
    sensor = DepthSensor.primesense()
    vol = Volume.create((-0.09, -0.09, -0.09), (0.09, 0.09, 0.09), 0.006)
    for dy in (-0.05, 0.0, 0.05):
        T = look_at_matrix((0.7, dy, 0.0), (0.0, 0.0, 0.0))
        depth = sphere_depth(T, (0.0, 0.0, 0.0), RADIUS, sensor.intrinsics, room_radius=3.0)
        vol = integrate(vol, depth.astype(np.float32), T, sensor)
    return vol, sensor


def _poses(*directions, distance=0.7):
    return np.stack([look_at_matrix(distance * np.asarray(d, float), (0.0, 0.0, 0.0)) for d in directions])


DEFAULT_SET = ("information", "occlusion_aware", "rear_side_entropy")  # the others compile under -m slow


def _fast_or_slow(strategies):
    return [s if s in DEFAULT_SET else pytest.param(s, marks=pytest.mark.slow) for s in strategies]


@pytest.mark.parametrize("strategy", _fast_or_slow([s for s in STRATEGIES if s not in ("random", "average_entropy")]))
def test_unseen_side_scores_above_the_seen_side(seen_from_plus_x, strategy):
    vol, sensor = seen_from_plus_x
    seen, unseen = score_views(vol, _poses((1, 0, 0), (-1, 0, 0)), sensor, strategy)
    assert unseen > seen, (strategy, seen, unseen)
    assert np.isfinite(seen) and seen >= 0.0


@pytest.mark.slow
def test_average_entropy_is_higher_on_the_unseen_side(seen_from_plus_x):
    """The mean entropy of what a view sees: never-observed (hole-filled) surface is the most uncertain."""
    vol, sensor = seen_from_plus_x
    seen, unseen = score_views(vol, _poses((1, 0, 0), (-1, 0, 0)), sensor, "average_entropy")
    assert unseen > seen


def test_random_scores_views_that_see_anything(seen_from_plus_x):
    vol, sensor = seen_from_plus_x
    T_away = look_at_matrix((0.7, 0.0, 0.0), (1.4, 0.0, 0.0))  # looking away from the sphere
    scores = score_views(vol, np.stack([T_away, _poses((0, 1, 0))[0]]), sensor, "random", key=jax.random.PRNGKey(3))
    assert scores[0] == 0.0 and 0.0 < scores[1] < 1.0


@pytest.mark.parametrize("strategy", _fast_or_slow(["information", "occlusion_aware", "unobserved_voxel"]))
def test_planner_picks_the_best_candidate_of_score_views(seen_from_plus_x, strategy):
    """Alg. 1 without a robot: every direction reachable at zero cost, so the winner is the argmax of the
    strategy's scores over the candidate poses the planner itself reports."""
    vol, sensor = seen_from_plus_x
    dirs = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, 0, 1], [0.6, -0.8, 0]], float)  # optical axes
    config = PlanConfig(n_rolls=1, ranges=(0.7,), gain=strategy, t_q=0.0, window=None)
    sel = select_view(vol, sensor, directions=dirs, config=config)
    table = sel.table
    ref = score_views(vol, np.asarray(table.T_obj_cam), sensor, strategy, stride=config.stride)
    np.testing.assert_allclose(np.asarray(table.quality), ref, rtol=2e-3, atol=1e-9)
    assert int(sel.index) == int(np.argmax(ref))
    # optical axis +x puts the camera on -x, the unseen side; -x the seen side, which never wins
    assert ref[0] > ref[1] and int(sel.index) != 1


def test_volumetric_strategies_need_the_volume(seen_from_plus_x):
    vol, sensor = seen_from_plus_x
    with pytest.raises(ValueError, match="field"):
        select_view(surface_field(vol), sensor, directions=np.eye(3), gain="occlusion_aware")
    pf = planning_field(vol, "occlusion_aware")
    assert pf.belief is not None and planning_field(vol, "information").belief is None
    assert planning_field(pf, "unobserved_voxel") is pf


def test_scan_accepts_every_strategy_and_rejects_others():
    assert set(GAINS) == set(STRATEGIES)
    for s in STRATEGIES:
        cfg = ScanConfig(gain=s)
        assert cfg.uses_t_q == (s == "information")
    assert all(is_volumetric(s) for s in VOLUMETRIC_STRATEGIES)
    with pytest.raises(ValueError, match="gain"):
        ScanConfig(gain="entropy_of_everything")


def test_bad_input_names_the_argument(seen_from_plus_x):
    vol, sensor = seen_from_plus_x
    with pytest.raises(ValueError, match="strategy"):
        score_views(vol, _poses((1, 0, 0)), sensor, "nope")
    with pytest.raises(ValueError, match="volume"):
        score_views(surface_field(vol), _poses((1, 0, 0)), sensor, "information")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="T_obj_cams"):
        score_views(vol, np.full((1, 4, 4), np.nan), sensor, "information")
    with pytest.raises(ValueError, match="stride"):
        score_views(vol, _poses((1, 0, 0)), sensor, "information", stride=0)


def test_average_entropy_is_positive_wherever_the_view_sees_the_surface(seen_from_plus_x):
    """The scan takes a view of the strategies other than eq. (9) while its score exceeds SEES_ANYTHING: a
    view of well-observed surface (sigma of a millimetre, whose Gaussian entropy is negative) must pass."""
    from nbvjax.scan import SEES_ANYTHING

    vol, sensor = seen_from_plus_x
    T_away = look_at_matrix((0.7, 0.0, 0.0), (1.4, 0.0, 0.0))
    seen, away = score_views(vol, np.stack([_poses((1, 0, 0))[0], T_away]), sensor, "average_entropy")
    assert seen > SEES_ANYTHING and away == 0.0
