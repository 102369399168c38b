"""A model cut off by the volume's faces is reported (issue 22): ``nbvjax.scan.model.touches_boundary`` on
synthetic meshes with known distances to the faces and on a box fused into a volume too short for it;
``ScanState.complete`` and ``summary.json``'s ``clipped`` follow it."""

from __future__ import annotations

from types import SimpleNamespace

import jax.numpy as jnp
import numpy as np
import pytest
from test_tracking import SENSOR, camera, render_box

from nbvjax.report import summary_document
from nbvjax.scan import ScanConfig
from nbvjax.scan.model import CLIP_MARGIN_VOXELS, touches_boundary
from nbvjax.scan.state import ScanState
from nbvjax.surface import HOLE_SIGMA, ConfidenceMesh, extract_mesh
from nbvjax.volume import Volume, integrate_frames

VOXEL = 0.005
VOLUME = Volume.create((0.0, 0.0, 0.0), (0.1, 0.1, 0.1), VOXEL)  # 20 voxels a side


def mesh_at(points, hole_filled):
    """A mesh of one triangle per point (a tiny one at the point), hole-filled or observed."""
    points = np.asarray(points, np.float64)
    vertices = np.concatenate([points, points + [1e-5, 0, 0], points + [0, 1e-5, 0]])
    n = len(points)
    faces = np.stack([np.arange(n), np.arange(n) + n, np.arange(n) + 2 * n], axis=1)
    variance = np.where(np.tile(np.asarray(hole_filled, bool), 3), HOLE_SIGMA**2, 1e-6)
    return ConfidenceMesh(vertices, faces, np.tile([0.0, 0.0, 1.0], (3 * n, 1)), variance)


def test_observed_surface_near_a_face_touches_and_hole_filled_surface_does_not():
    inside = [[0.05, 0.05, 0.05], [0.03, 0.07, 0.04]]
    assert not touches_boundary(mesh_at(inside, [False, False]), VOLUME)
    gap = (CLIP_MARGIN_VOXELS - 0.5) * VOXEL  # inside the margin of the top face z = 0.1
    near_top = inside + [[0.05, 0.05, 0.1 - gap]]
    assert touches_boundary(mesh_at(near_top, [False, False, False]), VOLUME)
    assert not touches_boundary(mesh_at(near_top, [False, False, True]), VOLUME)
    outside_margin = inside + [[0.05, 0.1 - (CLIP_MARGIN_VOXELS + 0.5) * VOXEL, 0.05]]
    assert not touches_boundary(mesh_at(outside_margin, [False, False, False]), VOLUME)
    assert touches_boundary(mesh_at(outside_margin, [False, False, False]), VOLUME, margin_voxels=3.0)
    assert not touches_boundary(mesh_at(inside, [True, True]), VOLUME)
    with pytest.raises(ValueError, match="margin_voxels"):
        touches_boundary(mesh_at(inside, [False, False]), VOLUME, margin_voxels=-1.0)


def fused_box(top: float):
    """The 8 x 6 x 11 cm box of test_tracking (z 0 .. 0.11) fused from four side views into a volume whose
    top face is at z = ``top``; its mesh and the volume."""
    lower = np.array([-0.08, -0.08, -0.03])
    volume = Volume.create(lower, [0.08, 0.08, top], 0.004)
    poses = [camera(d) for d in ([1, 0, -0.3], [-1, 0, -0.3], [0, 1, -0.3], [0, -1, -0.3])]
    depths = jnp.asarray(np.stack([render_box(T) for T in poses]))
    volume = integrate_frames(volume, depths, jnp.asarray(np.stack(poses), jnp.float32), SENSOR)
    return extract_mesh(volume), volume


@pytest.mark.slow  # fuses two boxes at 640x480 (~11 s here)
def test_a_box_taller_than_its_volume_is_cut_off_and_one_that_fits_is_not():
    mesh, volume = fused_box(0.08)  # the box reaches z = 0.11: its sides are seen up to the top face
    assert touches_boundary(mesh, volume)
    mesh, volume = fused_box(0.16)
    assert not touches_boundary(mesh, volume)


def test_a_clipped_scan_is_not_complete_and_its_summary_says_so():
    view = SimpleNamespace(coverage=None, frames_rejected=0, frames_unregistered=0)  # what the summary reads
    state = ScanState(config=ScanConfig(), object_name="x", views=[view], phase="done")
    assert state.complete and summary_document(state, None, 0.0)["clipped"] is False
    state.clipped = True
    doc = summary_document(state, None, 0.0)
    assert not state.complete and doc["complete"] is False and doc["clipped"] is True
