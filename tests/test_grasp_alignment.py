"""Each grasp's fused surface aligned to the others' (``nbvjax.scan.alignment``) and the frames a tracked
scan keeps for it (``nbvjax.scan.kept_frames``). Reference: frames rendered at known poses; the second
grasp's frames are fused at poses off by a known rigid motion, which the alignment must undo."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest
from analytic import fibonacci_directions
from test_tracking import CENTRE, GRID, SENSOR, VOXEL, camera, perturbed, pose_error, render_box

from nbvjax.kinematics import Robot
from nbvjax.robots import wam_bhand_urdf_path, wam_default_configuration
from nbvjax.scan import ScanConfig, ScanState, load_state, save_state
from nbvjax.scan.alignment import align_grasps, merged
from nbvjax.scan.kept_frames import KEPT_FRAMES_DIR, KeptMove, load_moves, save_moves
from nbvjax.scan.model import FUSION_LINKS
from nbvjax.volume import Volume, integrate_frames


@pytest.fixture(scope="module")
def robot():
    return Robot.from_urdf(wam_bhand_urdf_path())


def far_robot(robot, n):
    """Joints and T_obj_worlds that put the robot 20 m from the object (its occluders out of every frame)."""
    q = np.tile(np.asarray(wam_default_configuration(robot), np.float64), (n, 1))
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, 0, 3] = 20.0
    return q, T


def grid() -> Volume:
    lower = CENTRE - GRID * VOXEL / 2
    return Volume.create(lower, lower + GRID * VOXEL, VOXEL)


@pytest.fixture(scope="module")
def two_grasps(robot):
    """Twelve frames of the box, alternate ones held by grasp 0 and grasp 1; grasp 1 fused at poses off by
    ``wrong`` (the object frame moved 4 mm and 2 degrees)."""
    poses = np.stack([camera(d) for d in fibonacci_directions(12)])
    depths = np.stack([render_box(T) for T in poses])
    wrong = perturbed(np.eye(4), 0.004, 2.0, seed=3)
    moves = []
    for g in (0, 1):
        idx = np.arange(g, 12, 2)
        q, T_obj_worlds = far_robot(robot, len(idx))
        M = np.eye(4) if g == 0 else wrong
        moves.append(KeptMove.of(g, idx, depths[idx], M @ poses[idx], q, M @ T_obj_worlds))
    return moves, wrong


def test_a_grasp_fused_off_by_a_known_motion_is_put_back(robot, two_grasps):
    moves, wrong = two_grasps
    result = align_grasps(grid(), moves, SENSOR, robot, FUSION_LINKS, None, thin_walls=True)
    np.testing.assert_array_equal(result.motions[0], np.eye(4))
    translation, rotation = pose_error(result.motions[1] @ wrong, np.eye(4))
    assert translation < 3e-4 and rotation < 0.1, (translation, rotation, result.to_json())
    assert result.volume is not None and result.registration_volume is not None
    last = result.rounds[-1][1]
    assert last is not None and last.converged
    # the moves come back at the corrected poses: grasp 1's within the same error of the truth
    for m in result.moves[1:]:
        for T_fixed, T_true in zip(m.T_obj_cams, np.linalg.inv(wrong) @ moves[1].T_obj_cams, strict=True):
            assert pose_error(T_fixed, T_true)[0] < 3e-4


def test_one_grasp_moves_nothing_and_keeps_the_scans_volumes(robot, two_grasps):
    moves, _ = two_grasps
    result = align_grasps(grid(), moves[:1], SENSOR, robot, FUSION_LINKS, None, thin_walls=True)
    np.testing.assert_array_equal(result.motions, np.eye(4)[None])
    assert result.volume is None and result.registration_volume is None


def test_merged_volumes_are_the_frames_fused_into_one(two_grasps):
    moves, _ = two_grasps
    first, second = moves[0], moves[1]

    def fused(*ms):
        depths = np.concatenate([m.depths for m in ms])
        poses = np.concatenate([m.T_obj_cams for m in ms])
        return integrate_frames(grid(), jnp.asarray(depths), jnp.asarray(poses, jnp.float32), SENSOR)

    both, one = fused(first, second), merged([fused(first), fused(second)])
    seen = np.asarray(both.weight) > 0
    np.testing.assert_allclose(np.asarray(one.weight), np.asarray(both.weight), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(np.asarray(one.sdf)[seen], np.asarray(both.sdf)[seen], atol=2e-6)


def test_kept_moves_reload_bit_for_bit_and_are_written_once(tmp_path, two_grasps):
    moves, _ = two_grasps
    save_moves(moves, tmp_path)
    files = sorted((tmp_path / KEPT_FRAMES_DIR).iterdir())
    assert [f.name for f in files] == ["move_00000.npz", "move_00001.npz"]
    stamps = [f.stat().st_mtime_ns for f in files]
    save_moves(moves, tmp_path)  # nothing new: nothing rewritten
    assert [f.stat().st_mtime_ns for f in files] == stamps
    for a, b in zip(load_moves(tmp_path, 2), moves, strict=True):
        assert a.grasp == b.grasp
        for name in ("frame_ids", "depths", "T_obj_cams", "joints", "T_obj_worlds"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
            assert getattr(a, name).dtype == getattr(b, name).dtype
    with pytest.raises(ValueError, match="move_00002.npz"):
        load_moves(tmp_path, 3)


def test_a_tracked_state_keeps_its_moves_through_save_and_load(tmp_path, two_grasps):
    moves, _ = two_grasps
    state = ScanState(config=ScanConfig(tracking=True), object_name="box", kept_moves=list(moves))
    save_state(state, tmp_path)
    loaded = load_state(tmp_path)
    assert len(loaded.kept_moves) == 2 and loaded.grasp_alignment is None
    np.testing.assert_array_equal(loaded.kept_moves[1].depths, moves[1].depths)


def test_a_move_with_mismatched_arrays_is_refused():
    with pytest.raises(ValueError, match="T_obj_cams"):
        KeptMove.of(0, [1, 2], np.zeros((2, 4, 4)), np.zeros((3, 4, 4)), np.zeros((2, 7)), np.zeros((2, 4, 4)))
