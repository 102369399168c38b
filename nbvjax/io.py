"""Reading from disk: depth frames (16-bit PNG depth as written by Kinect-style datasets), pose text files
and JSON documents."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from nbvjax._checks import require


def read_depth_png(path: str | Path, depth_scale: float = 1000.0, invalid: tuple[int, ...] = (0, 65535)) -> np.ndarray:
    """A 16-bit depth PNG as float32 metres (raw / ``depth_scale``), 0 where the raw value is in ``invalid``."""
    path = Path(path)
    require(path.is_file(), f"path {str(path)!r} is not a file")
    raw = np.asarray(Image.open(path))
    require(
        raw.ndim == 2 and np.issubdtype(raw.dtype, np.integer),
        f"{str(path)!r} is not a single-channel integer depth image",
    )
    depth = raw.astype(np.float32) / np.float32(depth_scale)
    depth[np.isin(raw, invalid)] = 0.0
    return depth


def read_pose_txt(path: str | Path) -> np.ndarray:
    """A whitespace-separated 4×4 pose matrix (e.g. 7-Scenes' camera-to-world ``T_world_cam``)."""
    path = Path(path)
    require(path.is_file(), f"path {str(path)!r} is not a file")
    pose = np.loadtxt(path, dtype=np.float64)
    require(pose.shape == (4, 4), f"{str(path)!r} does not hold a 4x4 matrix (got shape {pose.shape})")
    return pose


__all__ = ["read_depth_png", "read_json", "read_pose_txt"]


def read_json(path: str | Path) -> Any:
    """The JSON document in the file ``path``; ValueError naming the file when it is not valid JSON (or not
    UTF-8 text). The caller checks that the file exists, with its own message."""
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"{str(path)!r} is not valid JSON: {e}") from None
