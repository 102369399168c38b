"""How the simulated object stands on the table: as its mesh does, or in one of its stable poses
(``ScanConfig.object_pose``). References: a box's most probable stable pose lies on its largest face
(trimesh's probabilities are the solid angles of the hull faces seen from the centre of mass), so its
smallest extent is its height; the pose's footprint box is centred where the object was put."""

import numpy as np
import pytest

from nbvjax.scan import ScanConfig
from nbvjax.scan.loop import simulated_rig
from nbvjax.sim.objects import box
from nbvjax.sim.scene import Table, resting_pose, stable_pose_rotation

EXTENTS = (0.06, 0.03, 0.1)  # m: the largest face is x by z, so lying on it the box is 3 cm high


def _posed(mesh, T):
    return np.asarray(mesh.vertices) @ T[:3, :3].T + T[:3, 3]


def test_a_box_in_its_most_probable_stable_pose_lies_on_its_largest_face():
    mesh, table = box(EXTENTS), Table(top_z=0.02)
    xy, yaw = (0.55, 0.1), 0.4
    T = resting_pose(mesh, table, xy=xy, yaw=yaw, stand=stable_pose_rotation(mesh, 0))
    np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-12)
    up_in_mesh = T[:3, :3].T @ np.array([0.0, 0.0, 1.0])
    np.testing.assert_allclose(np.abs(up_in_mesh), [0.0, 1.0, 0.0], atol=1e-6)  # the thin axis points up
    v = _posed(mesh, T)
    assert v[:, 2].min() == pytest.approx(table.top_z, abs=1e-12)
    assert v[:, 2].max() - v[:, 2].min() == pytest.approx(EXTENTS[1], abs=1e-9)
    np.testing.assert_allclose(0.5 * (v.min(axis=0) + v.max(axis=0))[:2], xy, atol=1e-12)
    # as the mesh stands (no stable pose): its origin above xy, its z up, turned by yaw
    T0 = resting_pose(mesh, table, xy=xy, yaw=yaw)
    np.testing.assert_allclose(T0[:3, 2], [0.0, 0.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(T0[:2, 3], xy)


def test_the_scan_config_stands_the_simulated_object():
    rig = simulated_rig(box(EXTENTS), ScanConfig(object_pose=0))
    v = _posed(rig.mesh, rig.T_world_obj_rest)
    assert v[:, 2].max() - v[:, 2].min() == pytest.approx(EXTENTS[1], abs=1e-9)
    default = simulated_rig(box(EXTENTS), ScanConfig())
    v = _posed(default.mesh, default.T_world_obj_rest)
    assert v[:, 2].max() - v[:, 2].min() == pytest.approx(EXTENTS[2], abs=1e-9)


def test_bad_object_poses_name_the_setting():
    with pytest.raises(ValueError, match="object_pose"):
        ScanConfig(object_pose=-1)
    with pytest.raises(ValueError, match="object_pose"):
        ScanConfig(object_pose=True)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="object_pose 99 is not a stable pose"):
        stable_pose_rotation(box(EXTENTS), 99)
    assert ScanConfig.from_json({**ScanConfig().to_json(), "object_pose": 2}).object_pose == 2
    legacy = ScanConfig().to_json()
    del legacy["object_pose"]
    assert ScanConfig.from_json(legacy).object_pose is None  # settings saved before object_pose existed
