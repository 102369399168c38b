"""Fusing rendered frames of the YCB objects (30 views around each) gives a mesh within 2 mm (Chamfer)."""

import time
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest
import trimesh
from analytic import fibonacci_directions, look_at_matrix
from scipy.spatial import KDTree

from nbvjax.sensor import DepthSensor
from nbvjax.sim import Room, load_mesh, make_scene, object_body, render
from nbvjax.sim.tracker import track
from nbvjax.surface import extract_mesh
from nbvjax.volume import Volume, integrate_frames

DATA = Path(__file__).parents[1] / ".." / "shared" / "data"
YCB = DATA / "ycb"
OBJECTS = sorted(p.name for p in YCB.iterdir()) if YCB.is_dir() else []
needs_data = pytest.mark.skipif(not YCB.is_dir(), reason=f"YCB meshes not found at {YCB} (shared data absent)")


def chamfer_mean(a: trimesh.Trimesh, b: trimesh.Trimesh, n: int = 30000, seed: int = 0) -> float:
    """Symmetric mean surface distance (m): the average of both directions' mean nearest distances."""
    pa = trimesh.sample.sample_surface(a, n, seed=seed)[0]
    pb = trimesh.sample.sample_surface(b, n, seed=seed + 1)[0]
    return 0.5 * (KDTree(pb).query(pa)[0].mean() + KDTree(pa).query(pb)[0].mean())


def fuse_views(
    mesh: trimesh.Trimesh,
    n_views: int = 30,
    distance: float = 0.7,
    voxel: float = 0.002,
    seed: int = 0,
    thin_walls: bool = False,
):
    """Render ``n_views`` noisy frames around the object (room background, no table) and fuse them."""
    sensor = DepthSensor.primesense()
    body = object_body(mesh)
    lo, hi = mesh.bounds
    centre = 0.5 * (lo + hi)
    room = Room(center=tuple(centre), half_extents=(2.0, 2.0, 2.0))
    rng = np.random.default_rng(seed)
    depths, poses = [], []
    for direction in fibonacci_directions(n_views):
        T_obj_cam = look_at_matrix(centre - distance * direction, centre)
        scene = make_scene(body, T_obj_cam, T_world_obj=np.eye(4), table=None, room=room)
        depths.append(render(scene, sensor, rng=rng).depth)
        poses.append(track(scene).T_obj_cam)
    margin = 0.02
    volume = Volume.create(lo - margin, hi + margin, voxel)
    volume = integrate_frames(
        volume, jnp.asarray(np.stack(depths)), jnp.asarray(np.stack(poses)), sensor, thin_walls=thin_walls
    )
    return extract_mesh(volume).to_trimesh()


def _check(name, thin_walls=False):
    truth = load_mesh(YCB / name / "nontextured.stl")
    start = time.perf_counter()
    model = fuse_views(truth, thin_walls=thin_walls)
    error = chamfer_mean(model, truth)
    print(f"{name} (thin_walls={thin_walls}): Chamfer mean {error * 1000:.3f} mm ({time.perf_counter() - start:.1f} s)")
    assert error <= 0.002, f"{name}: Chamfer mean {error * 1000:.2f} mm > 2 mm"
    return error


@pytest.mark.slow
@needs_data
@pytest.mark.parametrize("name", ["061_foam_brick"])
def test_fused_ycb_model_within_2mm(name):
    _check(name)


# The bowl's wall is ~0.9 mm thick: under Curless-Levoy's symmetric +-mu band the outside and inside views'
# behind-the-surface updates overlap with opposite signs and the wall vanishes (3.3 mm); the volume update
# keeps the band behind a measurement to its sigma (at least 2 voxels), which gives ~1.3 mm, and with
# thin_walls (the scan's setting: 1.5 head-on sigmas, at least a voxel) less. (With -m slow: about 12 s here.)
@pytest.mark.slow
@needs_data
@pytest.mark.parametrize("name", ["024_bowl"])
def test_thin_walled_bowl_within_2mm(name):
    wide = _check(name)
    thin = _check(name, thin_walls=True)
    assert thin < wide


@needs_data
@pytest.mark.slow
@pytest.mark.parametrize("name", OBJECTS or ["none"])
def test_fused_ycb_model_within_2mm_all(name):
    _check(name)
