"""The example adapter for a real robot (issue 19): ``nbvjax.rig.DriverRig`` over a fake driver that
keeps a clock, moves its joints along straight lines and records the calls it gets. Checked against
forward kinematics computed here and the driver's own log."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from nbvjax.kinematics import Robot, link_poses
from nbvjax.rig import GraspRequest, Rig
from nbvjax.rig.driver import DriverRig
from nbvjax.robots import wam_bhand_urdf_path, wam_default_configuration
from nbvjax.sensor import DepthSensor


class FakeDriver:
    """A robot that moves its joints linearly over ``duration`` s of its own clock; depth: a wall at 0.7 m."""

    def __init__(self, q0, duration: float = 1.0, shape=(480, 640)):
        self.q, self.t, self.duration, self.shape = np.asarray(q0, np.float64), 0.0, duration, shape
        self.move_from = self.move_to = self.q
        self.move_start = 0.0
        self.calls: list[tuple] = []

    def joints(self):
        s = min(1.0, (self.t - self.move_start) / self.duration)
        return self.move_from + s * (self.move_to - self.move_from)

    def depth(self):
        return np.full(self.shape, 0.7, np.float32)

    def time(self):
        return self.t

    def wait(self, seconds):
        self.t += float(seconds)

    def point_camera(self, target):
        self.calls.append(("point_camera", tuple(np.round(target, 6))))

    def start_move(self, q_to):
        self.move_from, self.move_to, self.move_start = self.joints(), np.asarray(q_to, np.float64), self.t
        self.calls.append(("start_move",))

    def moving(self):
        return self.t - self.move_start < self.duration

    def guarded_move(self, direction, distance):
        self.calls.append(("guarded_move", tuple(np.round(direction, 6)), round(distance, 6)))
        return distance / 2

    def close_hand(self, spread):
        self.calls.append(("close_hand", spread))
        return np.array([spread, 1.2, 1.3, 1.4]), np.array([True, True, False])

    def open_hand(self):
        self.calls.append(("open_hand",))


@pytest.fixture(scope="module")
def wam():
    return Robot.from_urdf(wam_bhand_urdf_path())


def _rig(wam, **kw):
    q0 = np.asarray(wam_default_configuration(wam), np.float64)
    driver = FakeDriver(q0, **kw)
    return DriverRig(driver, wam, DepthSensor.primesense(), table_z=0.0, q_home=q0), driver, q0


def _fk(wam, q, link):
    return np.asarray(link_poses(wam, jnp.asarray(q, jnp.float32), (link,))[0], np.float64)


def test_frames_along_a_move_come_at_the_rate_with_the_readings_kinematic_poses(wam):
    rig, _, q0 = _rig(wam)
    assert isinstance(rig, Rig)
    q1 = q0.copy()
    q1[:7] += 0.1
    frames = rig.observe(q0, q1, rate_hz=4.0)
    np.testing.assert_allclose(frames.times, [0.0, 0.25, 0.5, 0.75, 1.0])  # the last once it stopped
    np.testing.assert_allclose(frames.q[-1], q1)
    np.testing.assert_allclose(frames.q[2], 0.5 * (q0 + q1))
    for k in (0, 2, 4):
        np.testing.assert_allclose(frames.T_world_cams[k], _fk(wam, frames.q[k], "camera_optical_frame"), atol=1e-6)
        np.testing.assert_allclose(frames.T_world_hands[k], _fk(wam, frames.q[k], "bhand_grasp"), atol=1e-6)
    assert frames.depths.shape == (5, 480, 640) and frames.depths.dtype == np.float32


def test_a_guarded_grasp_backs_off_then_moves_in_along_the_hand_axis(wam):
    rig, driver, q0 = _rig(wam)
    q_arm = q0.copy()
    q_arm[1] += 0.2
    result = rig.grasp(GraspRequest(q_arm, spread=0.5, approach=0.05, overtravel=0.03, mode="side"))
    a = _fk(wam, q_arm, "bhand_grasp")[:3, 2]
    guarded = [c for c in driver.calls if c[0] == "guarded_move"]
    assert [g[2] for g in guarded] == [0.05, 0.08]
    np.testing.assert_allclose(guarded[0][1], -a, atol=1e-5)
    np.testing.assert_allclose(guarded[1][1], a, atol=1e-5)
    assert driver.calls[0] == ("open_hand",) and driver.calls[-1] == ("close_hand", 0.5)
    assert result.holds and result.touching.tolist() == [True, True, False]
    np.testing.assert_allclose(result.q_arm, q_arm)
    np.testing.assert_allclose(result.T_world_hand, _fk(wam, q_arm, "bhand_grasp"), atol=1e-6)


def test_a_look_aims_the_camera_and_bad_drivers_are_clear_errors(wam):
    rig, driver, _ = _rig(wam)
    look = rig.look_at([0.6, 0.15, 0.1])
    assert driver.calls[-1] == ("point_camera", (0.6, 0.15, 0.1)) and look.depth.shape == (480, 640)
    with pytest.raises(ValueError, match="driver must implement"):
        DriverRig(object(), wam, DepthSensor.primesense(), table_z=0.0, q_home=np.zeros(wam.num_joints))
    small, _, _ = _rig(wam, shape=(10, 10))
    with pytest.raises(ValueError, match="the driver's depth is"):
        small.look_at([0.6, 0.15, 0.1])
    with pytest.raises(ValueError, match="cannot resume"):
        rig.restore({"cursor": 3})
