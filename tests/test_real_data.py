"""Real Kinect v1 frames (7-Scenes 'heads'): our fused mesh agrees with Open3D's TSDF mesh."""

import numpy as np
import open3d as o3d
import pytest
from data_paths import SEVEN_SCENES, require_dir
from scipy.spatial import cKDTree

from nbvjax import DepthSensor, Intrinsics, Volume, extract_mesh, integrate_frames
from nbvjax.io import read_depth_png, read_pose_txt

VOXEL = 0.02
TRUNC = 0.06


def load_frames():
    root = require_dir(SEVEN_SCENES)
    K = np.loadtxt(root / "camera-intrinsics.txt")
    intr = Intrinsics.from_matrix(K, 640, 480)
    names = sorted(p.name.split(".")[0] for p in root.glob("frame-*.depth.png"))
    depths = np.stack([read_depth_png(root / f"{n}.depth.png") for n in names])
    poses = np.stack([read_pose_txt(root / f"{n}.pose.txt") for n in names])
    return intr, depths, poses


def scene_cube(intr, depths, poses, sensor):
    """A cube (as Open3D's uniform volume needs) around all valid back-projected points."""
    pts = []
    u, v = np.meshgrid(np.arange(640), np.arange(480))
    for d, T in zip(depths, poses):
        ok = (d > sensor.min_range) & (d < sensor.max_range)
        p = np.stack([(u[ok] - intr.cx) / intr.fx * d[ok], (v[ok] - intr.cy) / intr.fy * d[ok], d[ok]], 1)
        pts.append(p @ T[:3, :3].T + T[:3, 3])
    pts = np.concatenate(pts)
    lo, hi = np.percentile(pts, 0.5, axis=0) - 0.1, np.percentile(pts, 99.5, axis=0) + 0.1
    length = float(np.max(hi - lo))
    resolution = int(np.ceil(length / VOXEL))
    return lo, resolution


@pytest.mark.slow
def test_seven_scenes_matches_open3d_uniform_tsdf():
    intr, depths, poses = load_frames()
    assert len(depths) == 20
    sensor = DepthSensor.primesense(intr)
    lower, res = scene_cube(intr, depths, poses, sensor)
    vol = Volume.create(lower, lower + res * VOXEL, VOXEL, TRUNC)
    vol = integrate_frames(vol, depths, poses.astype(np.float32), sensor)
    ours = extract_mesh(vol, fill_holes=False)

    tsdf = o3d.pipelines.integration.UniformTSDFVolume(
        length=res * VOXEL,
        resolution=res,
        sdf_trunc=TRUNC,
        color_type=o3d.pipelines.integration.TSDFVolumeColorType.NoColor,
        origin=lower.reshape(3, 1),
    )
    K = o3d.camera.PinholeCameraIntrinsic(640, 480, intr.fx, intr.fy, intr.cx, intr.cy)
    colour = o3d.geometry.Image(np.zeros((480, 640, 3), np.uint8))
    for d, T in zip(depths, poses):
        rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(
            colour, o3d.geometry.Image(d), depth_scale=1.0, depth_trunc=sensor.max_range, convert_rgb_to_intensity=False
        )
        tsdf.integrate(rgbd, K, np.linalg.inv(T))
    theirs = np.asarray(tsdf.extract_triangle_mesh().vertices)
    assert len(ours.vertices) > 10000 and len(theirs) > 10000

    ours_to_theirs = cKDTree(theirs).query(ours.vertices)[0].mean()
    theirs_to_ours = cKDTree(ours.vertices).query(theirs)[0].mean()
    print(
        f"7-Scenes: {len(ours.vertices)} vs {len(theirs)} vertices; mean distance ours->o3d "
        f"{ours_to_theirs * 1000:.1f} mm, o3d->ours {theirs_to_ours * 1000:.1f} mm"
    )
    assert ours_to_theirs <= VOXEL
    assert theirs_to_ours <= VOXEL


def test_read_depth_png_marks_invalid(tmp_path):
    from PIL import Image

    raw = np.array([[0, 1000, 65535], [2500, 700, 1]], np.uint16)
    Image.fromarray(raw).save(tmp_path / "d.png")
    depth = read_depth_png(tmp_path / "d.png")
    np.testing.assert_allclose(depth, [[0, 1.0, 0], [2.5, 0.7, 0.001]])
    with pytest.raises(ValueError, match="is not a file"):
        read_depth_png(tmp_path / "missing.png")
