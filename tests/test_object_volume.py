"""The object's part of a volume (``nbvjax.components.object_volume``). Reference: analytic signed distances of
a box and a ball fused into one observed field; the ball's voxels (its solid and the band in front of it, known
exactly from the ball's own distance) are what must be emptied, and nothing else may change."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from nbvjax.components import object_volume
from nbvjax.volume import Volume

VOXEL, MU = 0.005, 0.015
SHAPE = (40, 24, 24)
LOWER = np.array([-0.10, -0.06, -0.06])
BOX_CENTRE, BOX_HALF = np.array([-0.04, 0.0, 0.0]), np.array([0.03, 0.03, 0.03])
TABLE_Z = -0.04  # below the box and the ball; everything under it is never seen (unknown)


def centres() -> np.ndarray:
    idx = np.stack(np.meshgrid(*[np.arange(n) for n in SHAPE], indexing="ij"), -1)
    return LOWER + (idx + 0.5) * VOXEL


def box_sdf(p: np.ndarray) -> np.ndarray:
    q = np.abs(p - BOX_CENTRE) - BOX_HALF
    return np.linalg.norm(np.maximum(q, 0), axis=-1) + np.minimum(q.max(-1), 0)


def ball_sdf(p: np.ndarray, centre, radius: float) -> np.ndarray:
    return np.linalg.norm(p - np.asarray(centre), axis=-1) - radius


def scene(ball_centre=(0.06, 0.0, -0.015), radius=0.015, unknown_floor=True, pocket=True) -> tuple[Volume, np.ndarray]:
    """The fused volume (observed everywhere above the floor) and the ball's exact distance per voxel."""
    p = centres()
    ball = ball_sdf(p, ball_centre, radius)
    sdf = np.clip(np.minimum(box_sdf(p), ball), -MU, MU).astype(np.float32)
    weight = np.ones(SHAPE, np.float32)
    if unknown_floor:
        weight[p[..., 2] < TABLE_Z] = 0.0  # under the table: never seen, not carved
    if pocket:
        weight[-3:, -3:, -3:] = 0.0  # an unknown pocket in a far corner, touching nothing seen
    volume = Volume(
        lower=jnp.asarray(LOWER, jnp.float32),
        sdf=jnp.asarray(sdf),
        weight=jnp.asarray(weight),
        empty=jnp.zeros(SHAPE, bool),
        voxel_size=VOXEL,
        truncation=MU,
    )
    return volume, ball


def test_a_ball_apart_from_the_box_is_emptied_with_its_band():
    volume, ball = scene()
    found = object_volume(volume, np.eye(4), TABLE_Z)
    z = centres()[..., 2]
    seen = np.asarray(volume.weight) > 0
    # the ball's solid, and the observed band in front of it (nearer the ball than the box: 5.5 cm apart, so
    # the bands of the two, mu = 1.5 cm deep, never meet)
    expected = seen & (z >= TABLE_Z) & (ball < MU) & (ball < box_sdf(centres()))
    assert expected.sum() > 100
    cleaned = found.volume
    emptied = (np.asarray(cleaned.weight) == 0) & np.asarray(cleaned.empty)
    np.testing.assert_array_equal(emptied, expected)
    assert found.stray_voxels == int(expected.sum()) and found.stray_groups == 1
    keep = ~expected  # everything else is as it was, bit for bit (the unknown pocket and floor included)
    for name in ("sdf", "weight", "empty"):
        np.testing.assert_array_equal(np.asarray(getattr(cleaned, name))[keep], np.asarray(getattr(volume, name))[keep])
    assert not np.asarray(cleaned.empty)[-3:, -3:, -3:].any()  # nothing says the pocket is empty


def test_without_the_table_the_unseen_floor_joins_everything():
    volume, _ = scene()
    found = object_volume(volume)  # the floor is solid (unknown) and touches both: one group
    assert (found.stray_voxels, found.stray_groups) == (0, 0)
    assert found.volume is volume


def test_the_object_is_the_group_seen_most():
    volume, ball = scene(ball_centre=(0.058, 0.0, 0.0), radius=0.04)  # a ball larger than the 6 cm box
    found = object_volume(volume, np.eye(4), TABLE_Z)
    emptied = np.asarray(found.volume.empty)
    box_solid = box_sdf(centres()) <= 0
    assert emptied[box_solid].all() and not emptied[(ball <= 0) & (centres()[..., 2] >= TABLE_Z)].any()


def test_a_ball_one_voxel_from_the_box_is_the_object():
    # the ball's surface 7.5 mm from the box's face: solid voxels two apart, joined by the one-voxel dilation
    volume, _ = scene(ball_centre=(0.0125, 0.0, -0.015))
    assert object_volume(volume, np.eye(4), TABLE_Z).stray_groups == 0
    assert object_volume(volume, np.eye(4), TABLE_Z, gap_voxels=0).stray_groups == 1


def test_nothing_seen_comes_back_as_it_is():
    volume, _ = scene()
    blank = Volume(volume.lower, volume.sdf, jnp.zeros(SHAPE, jnp.float32), volume.empty, VOXEL, MU)
    found = object_volume(blank, np.eye(4), TABLE_Z)
    assert found.volume is blank and (found.stray_voxels, found.stray_groups) == (0, 0)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        (dict(gap_voxels=-1), "gap_voxels"),
        (dict(gap_voxels=1.5), "gap_voxels"),
        (dict(T_world_obj=np.eye(4)), "table_z"),
        (dict(T_world_obj=np.eye(3), table_z=0.0), "T_world_obj"),
        (dict(T_world_obj=np.full((4, 4), np.nan), table_z=0.0), "T_world_obj"),
    ],
)
def test_bad_input_names_the_argument(kwargs, name):
    volume, _ = scene()
    with pytest.raises(ValueError, match=name):
        object_volume(volume, **kwargs)
