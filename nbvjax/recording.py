"""The plain on-disk layout of a recorded scan, and 7-Scenes-style sequences read into the same form.

A recording directory (``RecordingWriter`` / ``write_recording`` write it, ``read_recording`` reads it)::

    DIR/index.json                 format and version, sensor intrinsics, depth scale, joint names, frames
    DIR/depth/frame-000000.png     16-bit single-channel PNG, raw = round(depth_m * depth_scale), 0 = invalid

``index.json``::

    {"format": "nbvjax.recording", "version": 1,
     "intrinsics": {"fx": .., "fy": .., "cx": .., "cy": .., "width": 640, "height": 480},   (pixels)
     "depth_scale": 1000.0,                       raw PNG units per metre (1000: millimetres)
     "joint_names": ["j1", ...],                  the order of every frame's "q" (may be empty)
     "frames": [{"file": "depth/frame-000000.png", "time": 0.0,        seconds (null: not recorded)
                 "q": [..],                                            joint positions, rad (m for prismatic)
                 "T_world_cam": [[..4..], [..], [..], [..]],           4x4 row-major, metres, OpenCV camera
                 "event": 3}, ...]}                                    optional: the move / event index

``T_world_cam`` is the kinematic camera pose the robot believed when it took the frame (``p_world =
T_world_cam @ p_cam``); the world frame is the robot's root. Depths are z-depths in metres, float32, 0
where invalid (the convention of ``nbvjax.io.read_depth_png`` and the simulator's frames); a depth that
is a whole number of millimetres reads back bit for bit. ``index.json`` is written last and atomically, so
a directory holding one holds every frame it lists.

A 7-Scenes-style sequence (``read_7scenes``): ``frame-XXXXXX.depth.png`` (16-bit, millimetres, 0 and
65535 invalid), ``frame-XXXXXX.pose.txt`` (4x4 T_world_cam, metres) and ``camera-intrinsics.txt`` (3x3
K); no joints, no timestamps. ``load_sequence`` reads either layout.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image

from nbvjax._checks import check_rigid, require
from nbvjax.camera import Intrinsics
from nbvjax.io import read_depth_png, read_json, read_pose_txt

__all__ = [
    "DEPTH_DIR",
    "FORMAT",
    "INDEX",
    "MAX_RAW",
    "SEVEN_SCENES_INTRINSICS",
    "VERSION",
    "Recording",
    "RecordingWriter",
    "frame_file",
    "load_sequence",
    "read_7scenes",
    "read_recording",
    "write_recording",
]

FORMAT = "nbvjax.recording"
VERSION = 1
INDEX = "index.json"
DEPTH_DIR = "depth"
MAX_RAW = 65534
"""The largest raw depth written: 65535 is read as invalid (``nbvjax.io.read_depth_png``), 0 is invalid."""
SEVEN_SCENES_INTRINSICS = "camera-intrinsics.txt"
_SEVEN_SCENES_DEPTH = "frame-*.depth.png"


def frame_file(index: int) -> str:
    """The depth PNG of frame ``index``, relative to the recording directory: ``depth/frame-000003.png``."""
    return f"{DEPTH_DIR}/frame-{int(index):06d}.png"


@dataclass(frozen=True, eq=False)
class Recording:
    """A depth sequence with the camera pose of every frame (arrays, NumPy).

    depths (N, H, W) float32 z-depth in metres, 0 where invalid; times (N,) float64 s (NaN: not
    recorded); joint_names (J,) and q (N, J) float64 rad (J = 0 without joints); T_world_cams (N, 4, 4)
    float64, the kinematic camera poses (``p_world = T @ p_cam``, OpenCV camera frame); events (N,) int64
    move/event index (-1: none); intrinsics of the depth images; depth_scale raw units per metre of the
    files read; layout ``"recording"`` or ``"7scenes"``; source the directory read (or None).
    """

    depths: np.ndarray
    times: np.ndarray
    joint_names: tuple[str, ...]
    q: np.ndarray
    T_world_cams: np.ndarray
    events: np.ndarray
    intrinsics: Intrinsics
    depth_scale: float = 1000.0
    layout: str = "recording"
    source: Path | None = None

    def __post_init__(self) -> None:
        n = len(self.depths)
        h, w = self.intrinsics.height, self.intrinsics.width
        require(self.depths.shape == (n, h, w), f"depths must have shape (N, {h}, {w}), got {self.depths.shape}")
        require(self.times.shape == (n,), f"times must have shape ({n},), got {self.times.shape}")
        require(
            self.q.shape == (n, len(self.joint_names)),
            f"q must have shape ({n}, {len(self.joint_names)}) (frames x joint_names), got {self.q.shape}",
        )
        require(
            self.T_world_cams.shape == (n, 4, 4), f"T_world_cams must be ({n}, 4, 4), got {self.T_world_cams.shape}"
        )
        require(self.events.shape == (n,), f"events must have shape ({n},), got {self.events.shape}")

    @property
    def num_frames(self) -> int:
        return len(self.depths)


# --- writing ---------------------------------------------------------------------------------------------
def _intrinsics_json(intrinsics: Intrinsics) -> dict:
    require(isinstance(intrinsics, Intrinsics), f"intrinsics must be an Intrinsics, got {type(intrinsics).__name__}")
    return dict(
        fx=float(intrinsics.fx),
        fy=float(intrinsics.fy),
        cx=float(intrinsics.cx),
        cy=float(intrinsics.cy),
        width=int(intrinsics.width),
        height=int(intrinsics.height),
    )


def _raw_depth(depth, intrinsics: Intrinsics, depth_scale: float, where: str) -> np.ndarray:
    """uint16 PNG values of a float depth image (0 for invalid: 0, negative, NaN, inf)."""
    depth = np.asarray(depth)
    h, w = intrinsics.height, intrinsics.width
    require(depth.shape == (h, w), f"{where}: depth must have shape ({h}, {w}), got {depth.shape}")
    require(np.issubdtype(depth.dtype, np.floating), f"{where}: depth must be float metres, got dtype {depth.dtype}")
    valid = np.isfinite(depth) & (depth > 0)
    raw = np.rint(np.where(valid, depth, 0.0).astype(np.float64) * depth_scale)
    far = float(raw.max(initial=0.0))
    require(
        far <= MAX_RAW,
        f"{where}: a depth of {far / depth_scale:.3f} m does not fit a 16-bit PNG at depth_scale {depth_scale} "
        f"(at most {MAX_RAW / depth_scale:.3f} m)",
    )
    return raw.astype(np.uint16)


class RecordingWriter:
    """Writes a recording directory frame by frame: ``append`` writes each depth PNG at once,
    ``close`` (or leaving a ``with`` block without an exception) writes ``index.json`` atomically.

    ``out`` must not hold a recording already (nor anything else but an empty ``depth/``).
    """

    def __init__(
        self,
        out: str | Path,
        intrinsics: Intrinsics,
        joint_names: Sequence[str] = (),
        depth_scale: float = 1000.0,
    ) -> None:
        self.out = Path(out)
        require(
            not self.out.exists() or (self.out.is_dir() and not any(p.name != DEPTH_DIR for p in self.out.iterdir())),
            f"recording directory {str(self.out)!r} is not empty; choose a new directory",
        )
        require(math.isfinite(depth_scale) and depth_scale > 0, f"depth_scale must be positive, got {depth_scale}")
        names = tuple(joint_names)
        require(all(isinstance(n, str) for n in names), "joint_names must be strings")
        self.intrinsics = intrinsics
        self.joint_names = names
        self.depth_scale = float(depth_scale)
        self._intrinsics = _intrinsics_json(intrinsics)
        self._frames: list[dict] = []
        self.closed = False
        (self.out / DEPTH_DIR).mkdir(parents=True, exist_ok=True)

    @property
    def num_frames(self) -> int:
        return len(self._frames)

    def append(self, depth, T_world_cam, q=(), time: float | None = None, event: int | None = None) -> None:
        """Add one frame: depth (H, W) float metres (0/NaN/inf/negative invalid), T_world_cam (4, 4) the
        kinematic camera pose, q (J,) the joints in ``joint_names`` order, time in s, event index."""
        require(not self.closed, f"the recording {str(self.out)!r} is closed")
        k = self.num_frames
        where = f"frame {k}"
        T = np.asarray(T_world_cam, np.float64)
        check_rigid(T, f"{where}: T_world_cam")
        q = np.asarray(q, np.float64).reshape(-1)
        require(
            q.shape == (len(self.joint_names),) and np.all(np.isfinite(q)),
            f"{where}: q must be {len(self.joint_names)} finite joint values (joint_names order), got shape {q.shape}",
        )
        require(time is None or math.isfinite(time), f"{where}: time must be finite seconds or None, got {time}")
        require(event is None or isinstance(event, (int, np.integer)), f"{where}: event must be an int or None")
        raw = _raw_depth(depth, self.intrinsics, self.depth_scale, where)
        Image.fromarray(raw).save(self.out / frame_file(k), format="PNG")
        frame = dict(
            file=frame_file(k),
            time=None if time is None else float(time),
            q=q.tolist(),
            T_world_cam=T.tolist(),
        )
        if event is not None:
            frame["event"] = int(event)
        self._frames.append(frame)

    def close(self) -> Path:
        """Write ``index.json`` (atomically: a temporary file renamed); returns the directory."""
        if not self.closed:
            self.flush()
            self.closed = True
        return self.out

    def flush(self) -> None:
        """Write ``index.json`` with the frames so far (atomically), and go on appending: a recording cut
        short keeps every frame it listed."""
        require(not self.closed, f"the recording {str(self.out)!r} is closed")
        tmp = self.out / (INDEX + ".tmp")
        doc = dict(
            format=FORMAT,
            version=VERSION,
            intrinsics=self._intrinsics,
            depth_scale=self.depth_scale,
            joint_names=list(self.joint_names),
            frames=self._frames,
        )
        tmp.write_text(json.dumps(doc, indent=1))
        os.replace(tmp, self.out / INDEX)

    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()


def write_recording(
    out: str | Path,
    depths,
    T_world_cams,
    intrinsics: Intrinsics,
    *,
    q=None,
    joint_names: Sequence[str] = (),
    times=None,
    events=None,
    depth_scale: float = 1000.0,
) -> Path:
    """Write a whole recording (module docstring): depths (N, H, W) metres, T_world_cams (N, 4, 4), q (N, J)
    in ``joint_names`` order (default none), times (N,) s and events (N,) ints (default none; NaN times and
    negative events are written as not recorded). Returns the directory."""
    depths = np.asarray(depths)
    n = len(depths)
    T_world_cams = np.asarray(T_world_cams, np.float64)
    require(T_world_cams.shape == (n, 4, 4), f"T_world_cams must have shape ({n}, 4, 4), got {T_world_cams.shape}")
    q = np.zeros((n, len(joint_names))) if q is None else np.asarray(q, np.float64)
    require(q.shape == (n, len(joint_names)), f"q must have shape ({n}, {len(joint_names)}), got {q.shape}")
    for name, a in (("times", times), ("events", events)):
        if a is not None:
            require(np.shape(a) == (n,), f"{name} must have shape ({n},), got {np.shape(a)}")
    with RecordingWriter(out, intrinsics, joint_names, depth_scale) as writer:
        for k in range(n):
            t = None if times is None or not np.isfinite(times[k]) else float(times[k])
            e = None if events is None or events[k] < 0 else int(events[k])
            writer.append(depths[k], T_world_cams[k], q[k], time=t, event=e)
    return Path(out)


# --- reading ---------------------------------------------------------------------------------------------
def _index_error(path: Path, what: str) -> ValueError:
    return ValueError(f"{str(path)!r}: {what}")


def _read_index(root: Path) -> dict:
    path = root / INDEX
    require(path.is_file(), f"recording directory {str(root)!r} has no {INDEX!r}")
    doc = read_json(path)
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise _index_error(path, f"not an {FORMAT} index (no 'format': {FORMAT!r})")
    if doc.get("version") != VERSION:
        raise _index_error(path, f"unsupported version {doc.get('version')!r} (this nbvjax reads {VERSION})")
    missing = [k for k in ("intrinsics", "depth_scale", "joint_names", "frames") if k not in doc]
    if missing:
        raise _index_error(path, f"lacks {missing}")
    return doc


def _intrinsics_from_json(d, path: Path) -> Intrinsics:
    keys = ("fx", "fy", "cx", "cy", "width", "height")
    if not isinstance(d, dict) or any(k not in d for k in keys):
        raise _index_error(path, f"'intrinsics' must hold {list(keys)}")
    try:
        return Intrinsics(float(d["fx"]), float(d["fy"]), float(d["cx"]), float(d["cy"]), d["width"], d["height"])
    except (TypeError, ValueError) as e:
        raise _index_error(path, f"bad 'intrinsics': {e}") from None


def _frame_arrays(frames: list, n_joints: int, path: Path):
    """(files, times, q, T_world_cams, events) of the index's frames, checked."""
    files, times, qs, poses, events = [], [], [], [], []
    for k, f in enumerate(frames):
        where = f"frames[{k}]"
        if not isinstance(f, dict) or any(key not in f for key in ("file", "q", "T_world_cam")):
            raise _index_error(path, f"{where} must hold 'file', 'q' and 'T_world_cam'")
        try:
            T = np.asarray(f["T_world_cam"], np.float64)
            q = np.asarray(f["q"], np.float64).reshape(-1)
            t = math.nan if f.get("time") is None else float(f["time"])
        except (TypeError, ValueError):
            raise _index_error(path, f"{where}: 'T_world_cam', 'q' and 'time' must be numbers") from None
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise _index_error(path, f"{where}.T_world_cam must be a finite 4x4 matrix, got shape {T.shape}")
        if q.shape != (n_joints,):
            raise _index_error(path, f"{where}.q must hold {n_joints} values (one per joint name), got {q.shape}")
        files.append(str(f["file"]))
        times.append(t)
        qs.append(q)
        poses.append(T)
        events.append(int(f.get("event", -1)) if f.get("event") is not None else -1)
    return (
        files,
        np.asarray(times, np.float64),
        np.asarray(qs, np.float64).reshape(len(frames), n_joints),
        np.asarray(poses, np.float64).reshape(-1, 4, 4),
        np.asarray(events, np.int64),
    )


def _read_depths(paths: Sequence[Path], intrinsics: Intrinsics, depth_scale: float) -> np.ndarray:
    out = np.zeros((len(paths), intrinsics.height, intrinsics.width), np.float32)
    for k, p in enumerate(paths):
        depth = read_depth_png(p, depth_scale)
        require(
            depth.shape == out.shape[1:],
            f"{str(p)!r} is {depth.shape[1]}x{depth.shape[0]} pixels, the intrinsics say "
            f"{intrinsics.width}x{intrinsics.height}",
        )
        out[k] = depth
    return out


def read_recording(directory: str | Path) -> Recording:
    """Read a recording directory (module docstring); ValueError naming the file for a missing or bad one."""
    root = Path(directory)
    require(root.is_dir(), f"recording directory {str(root)!r} does not exist")
    doc = _read_index(root)
    path = root / INDEX
    intrinsics = _intrinsics_from_json(doc["intrinsics"], path)
    names = doc["joint_names"]
    if not isinstance(names, list) or not all(isinstance(s, str) for s in names):
        raise _index_error(path, "'joint_names' must be a list of strings")
    scale = doc["depth_scale"]
    if not isinstance(scale, (int, float)) or not math.isfinite(scale) or scale <= 0:
        raise _index_error(path, f"'depth_scale' must be a positive number, got {scale!r}")
    if not isinstance(doc["frames"], list) or not doc["frames"]:
        raise _index_error(path, "'frames' must be a non-empty list")
    files, times, q, poses, events = _frame_arrays(doc["frames"], len(names), path)
    missing = [f for f in files if not (root / f).is_file()]
    require(not missing, f"recording directory {str(root)!r} lacks depth files listed in {INDEX}: {missing[:3]}")
    depths = _read_depths([root / f for f in files], intrinsics, float(scale))
    return Recording(depths, times, tuple(names), q, poses, events, intrinsics, float(scale), "recording", root)


def _seven_scenes_frames(root: Path) -> list[str]:
    """The frame stems (``frame-000000``) of a 7-Scenes-style directory, sorted."""
    return sorted(p.name[: -len(".depth.png")] for p in root.glob(_SEVEN_SCENES_DEPTH))


def read_7scenes(directory: str | Path, width: int = 640, height: int = 480) -> Recording:
    """A 7-Scenes-style sequence (module docstring) as a :class:`Recording` without joints or timestamps
    (times NaN, events -1); frames in file-name order. ``width``/``height``: the depth images' size (the
    intrinsics file holds only K; checked against every image)."""
    root = Path(directory)
    require(root.is_dir(), f"sequence directory {str(root)!r} does not exist")
    stems = _seven_scenes_frames(root)
    require(stems, f"sequence directory {str(root)!r} has no {_SEVEN_SCENES_DEPTH} files")
    k_path = root / SEVEN_SCENES_INTRINSICS
    require(k_path.is_file(), f"sequence directory {str(root)!r} has no {SEVEN_SCENES_INTRINSICS!r} (3x3 K)")
    try:
        K = np.loadtxt(k_path, dtype=np.float64)
    except ValueError as e:
        raise ValueError(f"{str(k_path)!r} is not a 3x3 matrix of numbers: {e}") from None
    require(K.shape == (3, 3), f"{str(k_path)!r} must hold a 3x3 camera matrix K, got shape {K.shape}")
    intrinsics = Intrinsics.from_matrix(K, width, height)
    missing = [f"{s}.pose.txt" for s in stems if not (root / f"{s}.pose.txt").is_file()]
    require(not missing, f"sequence directory {str(root)!r} lacks pose files: {missing[:3]}")
    poses = np.stack([read_pose_txt(root / f"{s}.pose.txt") for s in stems])
    depths = _read_depths([root / f"{s}.depth.png" for s in stems], intrinsics, 1000.0)
    n = len(stems)
    return Recording(
        depths, np.full(n, np.nan), (), np.zeros((n, 0)), poses, np.full(n, -1, np.int64), intrinsics, 1000.0,
        "7scenes", root,
    )  # fmt: skip


def load_sequence(directory: str | Path) -> Recording:
    """Read ``directory`` as a recording (it holds ``index.json``) or a 7-Scenes-style sequence (it holds
    ``frame-*.depth.png``); ValueError naming the directory and what is missing otherwise."""
    root = Path(directory)
    require(root.exists(), f"sequence directory {str(root)!r} does not exist")
    require(root.is_dir(), f"{str(root)!r} is not a directory")
    if (root / INDEX).is_file():
        return read_recording(root)
    if _seven_scenes_frames(root):
        return read_7scenes(root)
    raise ValueError(
        f"{str(root)!r} is neither a recording (no {INDEX!r}) nor a 7-Scenes-style sequence "
        f"(no {_SEVEN_SCENES_DEPTH} files)"
    )
