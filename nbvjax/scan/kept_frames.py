"""The frames a tracked scan fused, kept as they were fused, so that the model can be fused again at better
poses once the scan is over (``nbvjax.scan.alignment``).

A :class:`KeptMove` is one move's fused frames: their depth images (metres, float32, exactly as the rig
returned them), the grasp that held the object, the object poses they were fused at (``T_obj_cams``:
OpenCV camera to object frame), and where the robot occluder was placed (its ``joints`` and
``T_obj_worlds``, the robot base in the object frame). :func:`save_moves` writes each move once to its own
``.npz`` in a run's state directory (a move is never rewritten; the depth images are the bulk of a scan's
state) and :func:`load_moves` reads them back bit for bit. Metres, radians.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from nbvjax._checks import require

__all__ = ["KEPT_FRAMES_DIR", "KeptMove", "load_moves", "save_moves"]

KEPT_FRAMES_DIR = "kept_frames"
_ARRAYS = ("frame_ids", "depths", "T_obj_cams", "joints", "T_obj_worlds")  # a move's arrays, in field order


@dataclass(frozen=True)
class KeptMove:
    """One move's fused frames (N of them): ``grasp`` (the index of the grasp holding the object),
    ``frame_ids`` (N,) int64, ``depths`` (N, H, W) float32 m, ``T_obj_cams`` (N, 4, 4) float64,
    ``joints`` (N, dof) float64 rad and ``T_obj_worlds`` (N, 4, 4) float64 (module docstring)."""

    grasp: int
    frame_ids: np.ndarray
    depths: np.ndarray
    T_obj_cams: np.ndarray
    joints: np.ndarray
    T_obj_worlds: np.ndarray

    def __post_init__(self) -> None:
        n = len(self.frame_ids)
        require(self.depths.ndim == 3 and len(self.depths) == n, f"depths must be ({n}, H, W), got {self.depths.shape}")
        for name in ("T_obj_cams", "T_obj_worlds"):
            shape = np.shape(getattr(self, name))
            require(shape == (n, 4, 4), f"{name} must be ({n}, 4, 4), got {shape}")
        require(
            np.ndim(self.joints) == 2 and len(self.joints) == n,
            f"joints must be ({n}, dof), got {np.shape(self.joints)}",
        )

    @classmethod
    def of(cls, grasp: int, frame_ids, depths, T_obj_cams, joints, T_obj_worlds) -> KeptMove:
        """A move from array-likes (copied; the dtypes of the class docstring)."""
        return cls(
            int(grasp),
            np.array(frame_ids, np.int64).reshape(-1),
            np.array(depths, np.float32),
            np.array(T_obj_cams, np.float64),
            np.array(joints, np.float64),
            np.array(T_obj_worlds, np.float64),
        )

    def moved(self, motion) -> KeptMove:
        """The same frames with every pose moved by ``motion`` (4, 4) on the left, in the object frame: the
        camera and the robot base move with the object frame's correction."""
        M = np.asarray(motion, np.float64)
        return KeptMove(
            self.grasp, self.frame_ids, self.depths, M @ self.T_obj_cams, self.joints, M @ self.T_obj_worlds
        )


def _path(state_dir: Path, index: int) -> Path:
    return state_dir / KEPT_FRAMES_DIR / f"move_{index:05d}.npz"


def _holds(path: Path, move: KeptMove) -> bool:
    """Whether the file at ``path`` is ``move`` (its grasp and frame ids: a move is written once)."""
    with np.load(path) as data:
        return int(data["grasp"]) == move.grasp and np.array_equal(data["frame_ids"], move.frame_ids)


def save_moves(moves: list[KeptMove], state_dir: str | Path) -> None:
    """Write every move of ``moves`` not yet in ``state_dir`` (``kept_frames/move_NNNNN.npz``); moves
    already written there (the same grasp and frame ids) are left alone, so each checkpoint writes only the
    moves since the last."""
    state_dir = Path(state_dir)
    (state_dir / KEPT_FRAMES_DIR).mkdir(parents=True, exist_ok=True)
    for index, move in enumerate(moves):
        path = _path(state_dir, index)
        if path.is_file() and _holds(path, move):
            continue
        tmp = path.with_suffix(".tmp.npz")
        np.savez(tmp, grasp=move.grasp, **{name: getattr(move, name) for name in _ARRAYS})
        tmp.replace(path)


def load_moves(state_dir: str | Path, count: int) -> list[KeptMove]:
    """The first ``count`` moves saved in ``state_dir`` by :func:`save_moves` (ValueError if one is missing)."""
    moves = []
    for index in range(count):
        path = _path(Path(state_dir), index)
        require(path.is_file(), f"the scan state keeps {count} moves' frames, but {str(path)!r} is missing")
        with np.load(path) as data:
            moves.append(KeptMove(int(data["grasp"]), *(data[name] for name in _ARRAYS)))
    return moves
