"""The volume follows the object (issue 22): ``nbvjax.volume.grow`` against a brute-force copy,
``nbvjax.scan.model.growth_step``/``follow_object`` on a box fused into a volume too short for it (it grows
until the box's top is in, and the model then reaches the box's true height), strays and the size limit;
and a scan whose first volume is cut short grows it and ends unclipped with the whole object."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest
from test_clipping import fused_box
from test_tracking import SENSOR, camera, render_box

from nbvjax.scan.model import GROWTH_FRACTION, boundary_faces, follow_object, growth_step, touches_boundary
from nbvjax.surface import extract_mesh
from nbvjax.volume import BRICK, Volume, grow, integrate_frames

BOX_TOP = 0.11  # the box of test_tracking stands from z = 0 to 0.11


def random_volume(seed: int = 0) -> Volume:
    rng = np.random.default_rng(seed)
    volume = Volume.create((-0.02, 0.01, 0.0), (0.02, 0.05, 0.03), 0.005)  # 8 x 8 x 6
    return Volume(
        lower=volume.lower,
        sdf=jnp.asarray(rng.normal(size=volume.shape), jnp.float32),
        weight=jnp.asarray(rng.uniform(size=volume.shape) * (rng.uniform(size=volume.shape) > 0.5), jnp.float32),
        empty=jnp.asarray(rng.uniform(size=volume.shape) > 0.7),
        voxel_size=volume.voxel_size,
        truncation=volume.truncation,
    )


def test_grow_keeps_every_cell_in_place_and_adds_unknown_ones():
    volume = random_volume()
    below, above = [1, 0, 3], [2, 4, 0]
    grown = grow(volume, below, above)
    nx, ny, nz = volume.shape
    assert grown.shape == (nx + 3, ny + 4, nz + 3)
    assert grown.voxel_size == volume.voxel_size and grown.truncation == volume.truncation
    # brute force: the old block sits at offset `below`, every other cell is unknown
    sdf, weight, empty = (np.asarray(a) for a in (grown.sdf, grown.weight, grown.empty))
    block = (slice(1, 1 + nx), slice(0, ny), slice(3, 3 + nz))
    np.testing.assert_array_equal(sdf[block], np.asarray(volume.sdf))
    np.testing.assert_array_equal(weight[block], np.asarray(volume.weight))
    np.testing.assert_array_equal(empty[block], np.asarray(volume.empty))
    outside = np.ones(grown.shape, bool)
    outside[block] = False
    assert not weight[outside].any() and not empty[outside].any() and not sdf[outside].any()
    # the same cells are at the same place in the object frame
    np.testing.assert_allclose(np.asarray(grown.centers())[block], np.asarray(volume.centers()), atol=1e-6)
    np.testing.assert_array_equal(grow(volume, [0, 0, 0], [0, 0, 0]).sdf, volume.sdf)


@pytest.mark.parametrize(("below", "above", "match"), [([1, 0], [0, 0, 0], "below"), ([0, 0, 0], [0, -1, 0], "above")])
def test_grow_rejects_bad_widths(below, above, match):
    with pytest.raises(ValueError, match=match):
        grow(random_volume(), below, above)
    with pytest.raises(ValueError, match="below"):
        grow(random_volume(), [0.5, 0, 0], [0, 0, 0])


def test_growth_step_moves_the_touched_faces_by_whole_bricks_within_the_limit():
    volume = Volume.create((0, 0, 0), (0.128, 0.128, 0.128), 0.004)  # 32 voxels a side
    faces = np.zeros((2, 3), bool)
    faces[1, 2] = True  # the top face
    below, above = growth_step(volume, faces, max_side=1.0)
    step = BRICK * int(np.ceil(GROWTH_FRACTION * 32 / BRICK))
    assert below.tolist() == [0, 0, 0] and above.tolist() == [0, 0, step]
    faces[0, 0] = faces[1, 0] = True  # both x faces share the room left
    below, above = growth_step(volume, faces, max_side=(32 + 8) * 0.004)
    assert below.tolist() == [0, 0, 0] and above.tolist() == [0, 0, 8]  # x: 8 voxels of room, less than 2 bricks
    below, above = growth_step(volume, faces, max_side=0.128)  # no room at all
    assert not below.any() and not above.any()
    with pytest.raises(ValueError, match="faces"):
        growth_step(volume, faces[0], 1.0)


def fuse_into(volume: Volume) -> Volume:
    """The four side views of test_clipping.fused_box fused into ``volume``."""
    poses = [camera(d) for d in ([1, 0, -0.3], [-1, 0, -0.3], [0, 1, -0.3], [0, -1, -0.3])]
    depths = jnp.asarray(np.stack([render_box(T) for T in poses]))
    return integrate_frames(volume, depths, jnp.asarray(np.stack(poses), jnp.float32), SENSOR)


def test_a_box_taller_than_its_volume_grows_it_until_the_model_reaches_the_box_top():
    mesh, volume = fused_box(0.08)
    faces = boundary_faces(mesh, volume)
    assert faces.tolist() == [[False, False, False], [False, False, True]]  # only the top face is reached
    top_clipped = float(np.max(mesh.vertices[:, 2]))
    assert top_clipped < 0.085  # today's fixed volume: the model stops at the face
    growths = 0
    while True:
        growth = follow_object(volume, mesh, max_side=0.6)
        if growth.volume is None:
            break
        assert not growth.clipped and growth.below.tolist() == [0, 0, 0] and growth.above[:2].tolist() == [0, 0]
        old = volume
        volume = growth.volume
        np.testing.assert_array_equal(np.asarray(volume.weight)[:, :, : old.shape[2]], np.asarray(old.weight))
        volume = fuse_into(volume)  # the next views see into the new cells
        mesh = extract_mesh(volume)
        growths += 1
        assert growths <= 3
    assert growths >= 1 and not touches_boundary(mesh, volume)
    observed_top = float(np.max(mesh.vertices[~mesh.hole_filled, 2]))
    assert abs(observed_top - BOX_TOP) <= float(volume.voxel_size)  # the whole box is in the model now


def test_a_stray_near_a_face_does_not_grow_the_volume_and_a_full_volume_is_clipped():
    mesh, volume = fused_box(0.16)  # the box fits
    assert follow_object(volume, mesh, 0.6).volume is None
    # a separate observed blob (a robot link, say) at the +x face is not the object
    stray = with_observed_block(volume, (0.069, -0.006, 0.044), (0.081, 0.006, 0.056))
    stray_mesh = extract_mesh(stray)
    assert boundary_faces(stray_mesh, stray)[1, 0]  # the blob reaches the +x face
    growth = follow_object(stray, stray_mesh, 0.6)
    assert growth.volume is None and not growth.clipped
    # the box again cut off at its top, with no room to grow: clipped, unchanged
    mesh, volume = fused_box(0.08)
    growth = follow_object(volume, mesh, max_side=float(volume.shape[2] * volume.voxel_size))
    assert growth.volume is None and growth.clipped


def scan_with_a_short_first_volume(grow_volume: bool):
    """A one-grasp scan of the 22 cm procedural bottle whose first volume is cut at 60 % of its height
    (as a first look that missed the top would size it): the state, its model and the bottle's true top."""
    from nbvjax.scan import ScanConfig, Scanner

    config = ScanConfig(max_grasps=1, max_views=5, evaluate_views=False, grow_volume=grow_volume)
    scanner = Scanner("bottle", config)
    state = scanner.step(scanner.new_state())  # the initial grasp sizes the (still empty) volume
    first = state.fused()
    top = float(scanner.mesh.bounds[1, 2])
    upper = np.asarray(first.upper, np.float64)
    upper[2] = 0.6 * top
    state.volume = Volume.create(first.lower, upper, first.voxel_size, first.truncation)
    state = scanner.run(state)
    return state, extract_mesh(state.fused()), top


@pytest.mark.slow
def test_a_scan_whose_first_volume_misses_the_top_grows_it_and_models_the_whole_object():
    state, mesh, top = scan_with_a_short_first_volume(grow_volume=True)
    voxel = float(state.fused().voxel_size)
    assert state.volume_growth and all(g["above"][2] > 0 for g in state.volume_growth)
    assert float(state.fused().upper[2]) > top and not state.clipped
    observed_top = float(np.max(mesh.vertices[~mesh.hole_filled, 2]))
    assert abs(observed_top - top) <= 2 * voxel
    # today's fixed volume keeps the model cut at the face, and says so
    state, mesh, top = scan_with_a_short_first_volume(grow_volume=False)
    assert not state.volume_growth and float(np.max(mesh.vertices[:, 2])) < 0.6 * top + voxel


def with_observed_block(volume: Volume, lower, upper, shell: float = 0.008) -> Volume:
    """``volume`` with an observed axis-aligned block from ``lower`` to ``upper`` (m): a core behind its surface
    and a ``shell`` (m) in front, as a robot link fused where no occluder covered it."""
    x = np.asarray(volume.centers())
    outside = np.max(np.maximum(np.asarray(lower) - x, x - np.asarray(upper)), axis=-1)  # < 0 inside the block
    core, front = outside < 0, (outside >= 0) & (outside < shell)
    sdf, weight = np.asarray(volume.sdf).copy(), np.asarray(volume.weight).copy()
    sdf[core], weight[core] = -0.001, 1e6
    sdf[front], weight[front] = 0.004, 1e6
    return Volume(
        lower=volume.lower,
        sdf=jnp.asarray(sdf),
        weight=jnp.asarray(weight),
        empty=volume.empty,
        voxel_size=volume.voxel_size,
        truncation=volume.truncation,
    )


def test_robot_surface_joined_to_the_object_through_the_hand_does_not_grow_the_volume():
    from nbvjax.geometry import Capsules, Occluder

    volume = fuse_into(Volume.create((-0.08, -0.08, -0.03), (0.16, 0.08, 0.16), 0.004))
    volume = with_observed_block(volume, (0.03, -0.006, 0.044), (0.17, 0.006, 0.056))  # box's +x side out of +x
    mesh = extract_mesh(volume)
    alone = follow_object(volume, mesh, max_side=0.6)
    assert alone.volume is not None and alone.above[0] > 0  # joined to the box, the bar grows the volume
    # a hand holding the box where the bar meets it: what lies beside the hand is left out of the split
    hand = Occluder.from_parts(
        Capsules(jnp.asarray([[0.045, 0.0, 0.04]]), jnp.asarray([[0.045, 0.0, 0.06]]), jnp.asarray([0.005])), None
    )
    held = follow_object(volume, mesh, max_side=0.6, hand=hand)
    assert held.volume is None and not held.clipped
