"""Recorded sequences (``nbvjax.recording``) and ``nbvjax fuse``: the layout round-trips bit for bit, bad
layouts name what is missing, 7-Scenes frames read as an independent reader reads them, and the fused run
directory loads, with a mesh through the frames' back-projected points."""

import json
import shutil

import numpy as np
import pytest
from analytic import fibonacci_directions, look_at_matrix, sphere_depth
from data_paths import SEVEN_SCENES, require_dir

from nbvjax import Intrinsics, Volume, integrate_frames
from nbvjax.cli import main
from nbvjax.fuse import MAX_VOXELS, GridTooLarge, fuse_recording, scene_volume, sequence_sensor
from nbvjax.recording import (
    INDEX,
    Recording,
    RecordingWriter,
    frame_file,
    load_sequence,
    read_7scenes,
    read_recording,
    write_recording,
)
from nbvjax.rundir import HISTORY, RunDirError, load_run
from nbvjax.volume import BRICK

SMALL = Intrinsics(40.0, 42.0, 15.5, 11.5, 32, 24)


def _rigid(rng, n):
    """n random rigid transforms (float64, QR rotations with det +1)."""
    T = np.tile(np.eye(4), (n, 1, 1))
    for k in range(n):
        Q, R = np.linalg.qr(rng.normal(size=(3, 3)))
        Q = Q * np.sign(np.diag(R))
        T[k, :3, :3] = Q if np.linalg.det(Q) > 0 else -Q
        T[k, :3, 3] = rng.normal(size=3)
    return T


def _frames(rng, n=4, intr=SMALL):
    """Depths in whole millimetres (float32 k / 1000, as a reader gives them), some pixels invalid."""
    mm = rng.integers(300, 9000, size=(n, intr.height, intr.width))
    mm[:, :3, :5] = 0
    return mm, (mm.astype(np.float32) / np.float32(1000.0)).astype(np.float32)


def test_write_read_round_trip_bit_for_bit(tmp_path):
    import imageio.v3 as iio

    rng = np.random.default_rng(0)
    mm, depths = _frames(rng)
    written = depths.copy()
    written[0, 0, 0], written[1, 0, 1], written[2, 0, 2] = np.nan, np.inf, -1.0  # other invalid forms: read as 0
    T = _rigid(rng, 4)
    names = ("j1", "j2", "finger")
    q = rng.normal(size=(4, 3))
    times = np.array([0.0, 0.033, np.nan, 0.1])
    events = np.array([0, 0, -1, 2])
    out = write_recording(
        tmp_path / "rec", written, T, SMALL, q=q, joint_names=names, times=times, events=events, depth_scale=1000.0
    )
    rec = read_recording(out)
    assert rec.layout == "recording" and rec.num_frames == 4 and rec.joint_names == names
    assert rec.depths.dtype == np.float32 and np.array_equal(rec.depths, depths)  # bit for bit, 0 where invalid
    assert rec.T_world_cams.dtype == np.float64 and np.array_equal(rec.T_world_cams, T)
    assert np.array_equal(rec.q, q) and np.array_equal(rec.times, times, equal_nan=True)
    assert np.array_equal(rec.events, events)
    assert rec.intrinsics == SMALL and rec.depth_scale == 1000.0
    raw = iio.imread(out / frame_file(1))  # a second reader: 16-bit millimetres, 0 invalid
    assert raw.dtype == np.uint16 and np.array_equal(raw, mm[1])
    doc = json.loads((out / INDEX).read_text())
    assert doc["frames"][2]["time"] is None and "event" not in doc["frames"][2]
    assert doc["intrinsics"] == dict(fx=40.0, fy=42.0, cx=15.5, cy=11.5, width=32, height=24)


def test_writer_appends_and_writes_the_index_last(tmp_path):
    rng = np.random.default_rng(1)
    _, depths = _frames(rng, 2)
    T = _rigid(rng, 2)
    writer = RecordingWriter(tmp_path / "rec", SMALL)
    writer.append(depths[0], T[0], time=1.5, event=7)
    assert (tmp_path / "rec" / frame_file(0)).is_file() and not (tmp_path / "rec" / INDEX).exists()
    writer.append(depths[1], T[1])
    writer.close()
    with pytest.raises(ValueError, match="closed"):
        writer.append(depths[0], T[0])
    rec = read_recording(tmp_path / "rec")
    assert rec.q.shape == (2, 0) and rec.times[0] == 1.5 and np.isnan(rec.times[1])
    assert rec.events.tolist() == [7, -1] and np.array_equal(rec.depths, depths)
    with pytest.raises(ValueError, match="not empty"):
        RecordingWriter(tmp_path / "rec", SMALL)
    with pytest.raises(RuntimeError), RecordingWriter(tmp_path / "failed", SMALL) as w:  # no index after an error
        w.append(depths[0], T[0])
        raise RuntimeError
    assert not (tmp_path / "failed" / INDEX).exists()


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(depth=np.full((24, 32), 70.0, np.float32)), "does not fit a 16-bit PNG"),
        (dict(depth=np.zeros((24, 31), np.float32)), "shape"),
        (dict(depth=np.zeros((24, 32), np.int32)), "float metres"),
        (dict(T_world_cam=np.diag([1.0, 1.0, -1.0, 1.0])), "T_world_cam"),
        (dict(q=[0.1]), "q must be 0"),
    ],
)
def test_writer_rejects_bad_frames(tmp_path, kwargs, message):
    frame = dict(depth=np.ones((24, 32), np.float32), T_world_cam=np.eye(4)) | kwargs
    with pytest.raises(ValueError, match=message):
        RecordingWriter(tmp_path / "rec", SMALL).append(**frame)


def _recording(tmp_path, n=2):
    rng = np.random.default_rng(2)
    return write_recording(tmp_path / "rec", _frames(rng, n)[1], _rigid(rng, n), SMALL)


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda d: d.pop("frames"), "lacks \\['frames'\\]"),
        (lambda d: d.update(format="other"), "not an nbvjax.recording index"),
        (lambda d: d.update(version=99), "unsupported version 99"),
        (lambda d: d.update(frames=[]), "non-empty list"),
        (lambda d: d["frames"][1].update(q=[0.0]), "frames\\[1\\].q must hold 0 values"),
        (lambda d: d["frames"][0].update(T_world_cam=[[1, 0], [0, 1]]), "frames\\[0\\].T_world_cam"),
        (lambda d: d["intrinsics"].pop("fx"), "'intrinsics' must hold"),
        (lambda d: d["frames"][1].update(file="depth/nothing.png"), "lacks depth files.*nothing.png"),
        (lambda d: d["intrinsics"].update(width=33), "intrinsics say 33x24"),
    ],
)
def test_bad_index_names_the_file_and_the_field(tmp_path, edit, message):
    rec = _recording(tmp_path)
    doc = json.loads((rec / INDEX).read_text())
    edit(doc)
    (rec / INDEX).write_text(json.dumps(doc))
    with pytest.raises(ValueError, match=message):
        load_sequence(rec)


def test_bad_layouts_name_the_directory_and_what_is_missing(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        load_sequence(tmp_path / "none")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match=r"'.*empty' is neither a recording \(no 'index.json'\) nor a 7-Scenes"):
        load_sequence(tmp_path / "empty")
    rec = _recording(tmp_path)
    (rec / INDEX).write_text("{not json")
    with pytest.raises(ValueError, match="index.json.*not valid JSON"):
        load_sequence(rec)
    seven = tmp_path / "seven"
    seven.mkdir()
    shutil.copy(rec / frame_file(0), seven / "frame-000000.depth.png")
    with pytest.raises(ValueError, match="no 'camera-intrinsics.txt'"):
        load_sequence(seven)
    np.savetxt(seven / "camera-intrinsics.txt", [[40.0, 0, 15.5], [0, 42.0, 11.5], [0, 0, 1]])
    with pytest.raises(ValueError, match="lacks pose files.*frame-000000.pose.txt"):
        load_sequence(seven)
    np.savetxt(seven / "frame-000000.pose.txt", np.eye(4))
    with pytest.raises(ValueError, match="640x480"):  # the images must have the size read_7scenes is told
        load_sequence(seven)
    small = read_7scenes(seven, width=32, height=24)
    assert small.layout == "7scenes" and small.num_frames == 1 and small.joint_names == ()


def test_read_7scenes_matches_an_independent_reader():
    import open3d as o3d

    root = require_dir(SEVEN_SCENES)
    rec = load_sequence(root)
    stems = sorted(p.name.split(".")[0] for p in root.glob("frame-*.depth.png"))
    assert rec.layout == "7scenes" and rec.num_frames == len(stems) == 20
    K = np.loadtxt(root / "camera-intrinsics.txt")
    assert (rec.intrinsics.fx, rec.intrinsics.fy, rec.intrinsics.cx, rec.intrinsics.cy) == (585, 585, 320, 240)
    assert (K[0, 0], K[0, 2]) == (585, 320)
    for k in (0, 7, 19):
        raw = np.asarray(o3d.io.read_image(str(root / f"{stems[k]}.depth.png")))  # libpng, not Pillow
        assert raw.dtype == np.uint16 and raw.shape == (480, 640)
        expected = np.where((raw == 0) | (raw == 65535), 0.0, raw / 1000.0).astype(np.float32)
        assert np.array_equal(rec.depths[k], expected)
        assert np.array_equal(rec.T_world_cams[k], np.loadtxt(root / f"{stems[k]}.pose.txt"))
    assert np.isnan(rec.times).all() and (rec.events == -1).all() and rec.q.shape == (20, 0)


def test_recording_checks_its_arrays():
    with pytest.raises(ValueError, match="T_world_cams"):
        depths, times, q, bad_poses, events = (
            np.zeros((2, 24, 32), np.float32),
            np.zeros(2),
            np.zeros((2, 0)),
            np.zeros((3, 4, 4)),
            np.zeros(2),
        )
        Recording(depths, times, (), q, bad_poses, events, SMALL)


def _sphere_recording(n=5):
    """n frames (SMALL intrinsics) of a 10 cm sphere at (0, 0, 0.8) from cameras about 0.7 m away."""
    center = np.array([0.0, 0.0, 0.8])
    T = np.stack([look_at_matrix(center + 0.7 * d, center) for d in fibonacci_directions(n)])
    depths = np.stack([sphere_depth(t, center, 0.1, SMALL, room_radius=1.5) for t in T]).astype(np.float32)
    return Recording(depths, np.zeros(n), (), np.zeros((n, 0)), T, np.full(n, -1), SMALL)


SPHERE_VOLUME = dict(lower=[-0.3, -0.3, 0.5], upper=[0.3, 0.3, 1.1], voxel_size=0.04)  # 15^3: the dense path


def test_padded_batches_fuse_as_one_pass():
    """fuse_recording pads the last batch with frames without valid pixels: the same volume as all frames at once."""
    rec = _sphere_recording()
    volume = Volume.create(**SPHERE_VOLUME)
    batched = fuse_recording(rec, volume=volume, batch=3)
    whole = integrate_frames(volume, rec.depths, rec.T_world_cams.astype(np.float32), sequence_sensor(rec))
    assert np.asarray(whole.observed).any()
    for a, b in ((batched.sdf, whole.sdf), (batched.weight, whole.weight), (batched.empty, whole.empty)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-6, atol=1e-7)


def _back_projected(rec, stride=16):
    """World points of every valid pixel on a ``stride`` grid (independent of nbvjax's camera code)."""
    K, out = rec.intrinsics, []
    v, u = np.mgrid[0 : K.height : stride, 0 : K.width : stride]
    for d, T in zip(rec.depths, rec.T_world_cams):
        z = d[v, u].astype(np.float64)
        ok = z > 0
        p = np.stack([(u[ok] - K.cx) / K.fx * z[ok], (v[ok] - K.cy) / K.fy * z[ok], z[ok]], axis=1)
        out.append(p @ T[:3, :3].T + T[:3, 3])
    return np.concatenate(out)


def _median_distance_to_mesh(points, mesh, n=1500, seed=0):
    import trimesh

    pick = np.random.default_rng(seed).choice(len(points), size=min(n, len(points)), replace=False)
    tm = trimesh.Trimesh(mesh.vertices.astype(np.float64), mesh.faces, process=False)
    _, distance, _ = trimesh.proximity.closest_point(tm, points[pick])
    return float(np.median(distance))


def test_7scenes_frames_written_as_a_recording_read_back_bit_for_bit(tmp_path):
    rec = read_7scenes(require_dir(SEVEN_SCENES))
    copy = read_recording(write_recording(tmp_path / "rec", rec.depths, rec.T_world_cams, rec.intrinsics))
    assert copy.layout == "recording" and copy.intrinsics == rec.intrinsics
    assert np.array_equal(copy.depths, rec.depths) and np.array_equal(copy.T_world_cams, rec.T_world_cams)


@pytest.mark.slow  # about 30 s on a busy 2-core machine, 20 of them compiling the brick-sparse fusion
def test_fuse_7scenes_writes_a_run_the_viewer_loads(tmp_path):
    from nbvjax.viewer import RunViewer

    root = require_dir(SEVEN_SCENES)
    out = tmp_path / "run"
    assert main(["fuse", str(root), "--out", str(out)]) == 0
    run = load_run(out)
    assert run.kind == "fused" and run.num_views == 0 and run.grasps == []
    assert run.summary["frames"] == 20 and run.summary["coverage"] is None
    mesh = run.final_mesh()
    voxel = run.history["volume"]["voxel_size"]
    assert voxel == pytest.approx(0.01)  # the default for a room of a few metres
    assert len(mesh.vertices) > 100_000 and run.summary["vertices"] == len(mesh.vertices)
    rec = read_7scenes(root)
    median = _median_distance_to_mesh(_back_projected(rec), mesh)
    print(f"7-Scenes at 1 cm: {len(mesh.vertices)} vertices, median point-to-mesh distance {median * 1000:.1f} mm")
    assert median <= 2 * voxel
    viewer = RunViewer(run.path)
    try:
        assert viewer.mesh_handle is not None and "fused from 20 frames" in viewer.info.content
        assert not viewer.show_robot.value
    finally:
        viewer.stop()
    # The same frames as a recording directory fuse to the same mesh, bit for bit.
    copy = write_recording(tmp_path / "rec", rec.depths, rec.T_world_cams, rec.intrinsics, times=rec.times)
    assert main(["fuse", str(copy), "--out", str(tmp_path / "again")]) == 0
    assert (tmp_path / "again" / "mesh.ply").read_bytes() == (out / "mesh.ply").read_bytes()
    # An earlier fused run may be written over (the error is then about DIR, not --out).
    assert main(["fuse", str(tmp_path / "missing"), "--out", str(out)]) == 2


def test_scene_volume_covers_the_points_in_whole_bricks():
    rec = read_7scenes(require_dir(SEVEN_SCENES))
    volume = scene_volume(rec, sequence_sensor(rec))
    assert volume.voxel_size == pytest.approx(0.01) and all(n % BRICK == 0 for n in volume.shape)
    points = _back_projected(rec)
    inside = np.all((points >= np.asarray(volume.lower)) & (points <= np.asarray(volume.upper)), axis=1)
    assert inside.mean() > 0.97
    with pytest.raises(GridTooLarge, match=r"at least (0\.\d+) m") as info:
        scene_volume(rec, sequence_sensor(rec), 0.003)
    smallest = float(info.value.args[0].rsplit("at least ", 1)[1].split()[0])
    assert np.prod(_shape_at(rec, smallest)) <= MAX_VOXELS < np.prod(_shape_at(rec, smallest - 0.001))


def _shape_at(rec, voxel):
    try:
        return scene_volume(rec, sequence_sensor(rec), voxel).shape
    except GridTooLarge:
        return (MAX_VOXELS, 2, 1)


@pytest.mark.parametrize(
    "extra, where",
    [
        (["--voxel-size", "-0.01"], "--voxel-size: must be a positive number"),
        (["--voxel-size", "0"], "--voxel-size: must be a positive number"),
        (["--voxel-size", "nan"], "--voxel-size: must be a positive number"),
    ],
)
def test_fuse_bad_voxel_size_exits_2(tmp_path, capsys, extra, where):
    assert main(["fuse", str(tmp_path), "--out", str(tmp_path / "run"), *extra]) == 2
    assert where in capsys.readouterr().err


def test_fuse_bad_input_exits_2_naming_the_argument(tmp_path, capsys):
    assert main(["fuse", str(tmp_path / "missing"), "--out", str(tmp_path / "run")]) == 2
    assert "nbvjax fuse: DIR: sequence directory" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert main(["fuse", str(tmp_path / "empty"), "--out", str(tmp_path / "run")]) == 2
    assert "DIR: " in capsys.readouterr().err
    rec = _recording(tmp_path)
    doc = json.loads((rec / INDEX).read_text())
    (rec / INDEX).write_text(json.dumps(dict(doc, frames=[])))
    assert main(["fuse", str(rec), "--out", str(tmp_path / "run")]) == 2  # no frames
    assert "DIR: " in capsys.readouterr().err and not (tmp_path / "run").exists()
    assert main(["fuse", str(rec), "--out", str(rec)]) == 2  # occupied and not a fused run
    assert "--out: " in capsys.readouterr().err
    with pytest.raises(SystemExit) as info:  # argparse: a missing --out
        main(["fuse", str(rec)])
    assert info.value.code == 2


def test_load_run_and_the_viewer_accept_a_fused_run(tmp_path):
    from nbvjax.report import write_fused_run
    from nbvjax.surface import extract_mesh
    from nbvjax.viewer import RunViewer

    rec = _sphere_recording()
    volume = fuse_recording(rec, volume=Volume.create(**SPHERE_VOLUME), batch=3)
    mesh = extract_mesh(volume)
    write_fused_run(
        tmp_path, mesh, volume, name="seq", source="/data/seq", layout="recording", frames=5, seconds=1.0, timings={}
    )
    run = load_run(tmp_path)
    assert run.kind == "fused" and run.summary["gain"] is None and run.summary["timings"]["integration"] == 0.0
    assert run.history["volume"]["voxel_size"] == 0.04 and run.summary["vertices"] == len(mesh.vertices) > 0
    assert np.isfinite(run.summary["mean_entropy"]) and run.history["frames"] == 5
    viewer = RunViewer(run.path)
    try:
        assert viewer.mesh_handle is not None and "fused from 5 frames" in viewer.info.content
        assert not viewer.show_robot.value and not viewer.robot.show_visual  # no robot took a fused sequence
    finally:
        viewer.stop()
    history = json.loads((tmp_path / HISTORY).read_text())
    (tmp_path / HISTORY).write_text(json.dumps(dict(history, kind="other")))
    with pytest.raises(RunDirError, match="'kind' must be one of"):
        load_run(tmp_path)
    (tmp_path / HISTORY).write_text(json.dumps(dict(history, grasps=[{}])))
    with pytest.raises(RunDirError, match="a fused run .* has no views or grasps"):
        load_run(tmp_path)


def test_a_recording_beside_its_robot_spec_fuses_over_that_camera_s_depth_range(tmp_path, capsys):
    """A wrist camera that measures from 0.28 m (its spec's depth_range, recorded beside the frames by
    ``nbvjax scan --record``): ``nbvjax fuse`` keeps its 0.3-0.45 m depths, which the PrimeSense's 0.5 m
    minimum would drop; a spec that does not load is a DIR error."""
    from nbvjax.fuse import recorded_spec, scene_points
    from nbvjax.rig.record import RIG_ROBOT_SPEC
    from nbvjax.robots import RobotSpec, bundled_spec_path

    rng = np.random.default_rng(3)
    mm = rng.integers(300, 450, size=(2, SMALL.height, SMALL.width))
    rec = write_recording(tmp_path / "rec", (mm / 1000.0).astype(np.float32), _rigid(rng, 2), SMALL)
    rec_read = load_sequence(rec)
    assert recorded_spec(rec) is None and sequence_sensor(rec_read).min_range == 0.5
    assert len(scene_points(rec_read, sequence_sensor(rec_read))) == 0  # all nearer than 0.5 m
    wrist = RobotSpec.load(bundled_spec_path("panda_wrist"))
    wrist.save(rec / RIG_ROBOT_SPEC)
    assert recorded_spec(rec) == wrist
    sensor = sequence_sensor(rec_read, recorded_spec(rec))
    assert sensor.min_range == wrist.sensor().min_range < 0.3 and sensor.intrinsics == SMALL
    assert len(scene_points(rec_read, sensor, stride=1)) == 2 * SMALL.height * SMALL.width
    (rec / RIG_ROBOT_SPEC).write_text('urdf = "nowhere.urdf"\n')
    assert main(["fuse", str(rec), "--out", str(tmp_path / "run")]) == 2
    assert "DIR: " in capsys.readouterr().err and not (tmp_path / "run").exists()
