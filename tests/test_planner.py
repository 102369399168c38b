"""select_view (Alg. 1): the unscanned side wins; sharding over 2 host devices gives the same choice."""

import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from analytic import look_at_matrix, sphere_depth

from nbvjax import DepthSensor, Volume, integrate
from nbvjax.planner import DEFAULT_CONFIG, PlanConfig, select_grasp, select_view
from nbvjax.raycast import surface_field
from nbvjax.views import fibonacci_directions

SENSOR = DepthSensor.primesense()


def one_side_sphere():
    """A sphere scanned by 5 views within 46 deg of viewing direction +z (camera on the -z side)."""
    vol = Volume.create([-0.1] * 3, [0.1] * 3, 0.004)
    sp = 0.8
    scan = [np.array([0, 0, 1.0])] + [
        np.array([np.sin(sp) * np.cos(a), np.sin(sp) * np.sin(a), np.cos(sp)])
        for a in np.linspace(0, 2 * np.pi, 5)[:-1]
    ]
    for d in scan:
        T = look_at_matrix(-0.7 * d, np.zeros(3))
        vol = integrate(
            vol, sphere_depth(T, np.zeros(3), 0.05, SENSOR.intrinsics, room_radius=2.0).astype(np.float32), T, SENSOR
        )
    return vol


@pytest.mark.slow
def test_best_view_looks_at_the_unscanned_side():
    sf = surface_field(one_side_sphere(), brick=4)
    res = select_view(sf, SENSOR, directions=fibonacci_directions(128), n_rolls=1, ranges=(0.7,))
    assert bool(res.found)
    d = np.asarray(res.table.directions[res.index])
    assert np.degrees(np.arccos(-d[2])) < 30  # within 30 deg of the opposite of the scan direction
    # The t_theta filter removes the used direction itself.
    # The same options as a PlanConfig (keyword overrides and config= are interchangeable).
    config = PlanConfig(n_rolls=1, ranges=(0.7,))
    used = select_view(sf, SENSOR, directions=fibonacci_directions(128), config=config, used_directions=d[None])
    assert int(used.index) != int(res.index) and not bool(used.table.allowed[res.index])


def test_bad_inputs():
    sf = surface_field(Volume.create([-0.1] * 3, [0.1] * 3, 0.02))
    with pytest.raises(ValueError, match="empty"):
        select_view(sf, SENSOR, directions=np.zeros((0, 3)))
    with pytest.raises(ValueError, match="finite"):
        select_view(sf, SENSOR, directions=np.array([[np.nan, 0, 1.0]]))


def test_plan_config_defaults_validation_and_overrides():
    # Sequences and numpy integers are normalised to tuples and ints (hashable, as the annotations say).
    cfg = PlanConfig(ranges=[0.7, 0.8], window=[16, 20], stride=np.int64(4))  # pyright: ignore[reportArgumentType]
    assert cfg.ranges == (0.7, 0.8) and cfg.window == (16, 20) and type(cfg.stride) is int
    assert hash(cfg) == hash(PlanConfig(ranges=(0.7, 0.8), window=(16, 20), stride=4))
    assert DEFAULT_CONFIG == PlanConfig() and DEFAULT_CONFIG.n_directions == 256 and DEFAULT_CONFIG.t_q == 0.005
    assert cfg.replace(t_q=0.0).t_q == 0.0 and cfg.t_q == 0.005
    bad = {
        "n_rolls": 0,
        "stride": 2.0,
        "ranges": (),
        "t_q": -1.0,
        "alpha_cost": float("nan"),
        "t_theta": 4.0,
        "gain": "nope",
        "window": (0, 4),
        "hand_link": "",
        "ik_steps": 0,
    }
    for name, value in bad.items():
        with pytest.raises(ValueError, match=name):
            PlanConfig(**{name: value})
    for fn in (select_view, select_grasp):  # an unknown option is refused before any work, naming the options
        with pytest.raises(TypeError, match="strid.*the options are n_directions"):
            fn(None, None, None, None, None, strid=4)  # pyright: ignore[reportArgumentType]


@pytest.mark.slow
def test_sharding_over_two_host_devices_gives_the_same_choice():
    code = textwrap.dedent(
        """
        import sys; sys.path.insert(0, "tests")
        import jax, numpy as np
        from test_planner import one_side_sphere, SENSOR
        from nbvjax.planner import select_view
        from nbvjax.raycast import surface_field
        from nbvjax.views import fibonacci_directions
        assert len(jax.devices()) == 2
        sf = surface_field(one_side_sphere(), brick=4)
        kw = dict(directions=fibonacci_directions(30), n_rolls=1, ranges=(0.7,))
        a = select_view(sf, SENSOR, devices=jax.devices(), **kw)
        b = select_view(sf, SENSOR, devices=jax.devices()[:1], **kw)
        assert int(a.index) == int(b.index), (a.index, b.index)
        np.testing.assert_allclose(np.asarray(a.table.quality), np.asarray(b.table.quality), rtol=1e-5, atol=1e-9)
        print("OK")
        """
    )
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2", JAX_PLATFORMS="cpu")
    out = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        env=env,
        cwd=os.path.dirname(os.path.dirname(__file__)),
        timeout=900,
    )
    assert out.returncode == 0 and "OK" in out.stdout, out.stderr[-3000:]


@pytest.mark.slow
def test_select_view_with_the_wam_is_consistent_with_its_kinematics():
    """Alg. 1 on the bundled WAM: the chosen joints put the hand where the chosen camera pose needs it
    (checked with forward kinematics), and the cost is the trajectory time from the current joints."""
    import jax.numpy as jnp

    from nbvjax.kinematics import Robot, link_poses, trajectory_time
    from nbvjax.robots import SCAN_OBJECT_OFFSET, wam_bhand_urdf_path, wam_default_configuration

    robot = Robot.from_urdf(wam_bhand_urdf_path())
    q0 = wam_default_configuration(robot)
    T_obj_hand = np.eye(4)
    T_obj_hand[2, 3] = -SCAN_OBJECT_OFFSET  # the object centre sits SCAN_OBJECT_OFFSET along grasp z
    sf = surface_field(one_side_sphere(), brick=4)
    res = select_view(
        sf, SENSOR, robot, q0, T_obj_hand, directions=fibonacci_directions(24), n_rolls=4, ranges=(0.7, 0.8)
    )
    table = res.table
    assert bool(np.any(np.asarray(table.reachable)))
    assert bool(res.found) and int(res.index) >= 0
    q = jnp.asarray(res.q)
    poses = link_poses(robot, q, ("camera_optical_frame", "bhand_grasp"))
    T_root_cam, T_root_hand = (np.asarray(p) for p in poses)
    expected = T_root_cam @ np.linalg.inv(np.asarray(res.T_obj_cam)) @ T_obj_hand
    np.testing.assert_allclose(T_root_hand[:3, 3], expected[:3, 3], atol=2e-3)
    np.testing.assert_allclose(T_root_hand[:3, :3], expected[:3, :3], atol=2e-2)
    assert float(res.cost) == pytest.approx(float(trajectory_time(robot, q0, q)), rel=1e-3, abs=1e-3)
    assert float(res.score) == pytest.approx(float(res.quality) - 0.0005 * float(res.cost), rel=1e-5, abs=1e-9)
