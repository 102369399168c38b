"""The run directory that ``nbvjax scan --out RUN_DIR`` writes and ``nbvjax view RUN_DIR`` reads.

Layout (file names are the constants below; the writer should use them too)::

    RUN_DIR/summary.json          the run's figures: object, gain, seed, coverage, F-scores, views, ...
    RUN_DIR/history.json          every grasp and view: poses, joints, candidates (format HISTORY_VERSION)
    RUN_DIR/mesh.ply              the final ConfidenceMesh (binary PLY with per-vertex 'variance')
    RUN_DIR/object_mesh.ply       its object part alone (``nbvjax.components``; optional: older runs lack it)
    RUN_DIR/meshes/view_XXX.ply   the mesh after view XXX (for replay)
    RUN_DIR/state/volume.npz      ``Volume.save`` of the last volume (optional: the live next-view button)
    RUN_DIR/entropy.png, coverage.png   plots (optional)

A run is of one of ``RUN_KINDS`` (``history.json``'s ``kind``; absent: ``"scan"``): ``"scan"`` (``nbvjax scan``)
or ``"fused"`` (``nbvjax fuse``: a recorded sequence fused into one model, no views or grasps; its ``object`` is the
sequence's name, its ``source`` the sequence's directory; the figures that need a ground truth or a planner are null).

Poses are 4x4 ``T_a_b`` (``p_a = T_a_b @ p_b``) in metres: ``T_hand_obj`` is the object in the
``bhand_grasp`` frame, ``T_obj_cam`` a camera in the object frame, ``T_world_*`` in the robot's root frame.
``summary.json`` may also hold ``STRAY_KEYS`` (``stray_components``, ``stray_vertices``, ``hole_filled_islands``:
what ``object_mesh.ply`` leaves out of ``mesh.ply``; counts, or null where no mesh was split); runs written before
them lack them and still load.
``load_run`` checks the directory and raises :class:`RunDirError` naming the missing or bad file.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypedDict

import numpy as np

from nbvjax.io import read_json

__all__ = [
    "COVERAGE_PLOT",
    "ENTROPY_PLOT",
    "HISTORY",
    "HISTORY_VERSION",
    "MESH",
    "MESHES_DIR",
    "OBJECT_MESH",
    "RUN_KINDS",
    "STATE_DIR",
    "STRAY_KEYS",
    "SUMMARY",
    "SUMMARY_KEYS",
    "TIMING_KEYS",
    "VOLUME",
    "Candidates",
    "Run",
    "RunDirError",
    "load_run",
    "view_mesh_name",
]

SUMMARY = "summary.json"
HISTORY = "history.json"
MESH = "mesh.ply"
OBJECT_MESH = "object_mesh.ply"
MESHES_DIR = "meshes"
STATE_DIR = "state"
VOLUME = f"{STATE_DIR}/volume.npz"
ENTROPY_PLOT = "entropy.png"
COVERAGE_PLOT = "coverage.png"
HISTORY_VERSION = 1
RUN_KINDS = ("scan", "fused")

SUMMARY_KEYS = (
    "object",
    "gain",
    "seed",
    "coverage",
    "fscore_2mm",
    "fscore_5mm",
    "chamfer_mm",
    "mean_entropy",
    "views",
    "grasps",
    "seconds",
    "timings",
    "complete",
    "stop_reason",
)
STRAY_KEYS = ("stray_components", "stray_vertices", "hole_filled_islands")
"""Optional counts in ``summary.json`` (module docstring): checked, when present, to be integers >= 0 or null."""
TIMING_KEYS = ("integration", "planning", "ik", "rendering", "grasping", "evaluation", "tracking", "other")
"""The scan's time split: keys of ``summary.json``'s ``timings`` and of each view's ``timings`` (seconds,
cumulative). Not checked on reading: run directories written before "grasping", "evaluation" and "tracking" were
split off hold the first four and "other"."""
_GRASP_KEYS = ("index", "T_hand_obj", "T_obj_hand", "hand_q", "T_world_obj_rest", "first_view", "candidates")
_VIEW_KEYS = ("index", "grasp", "T_obj_cam", "T_world_cam", "q", "quality", "mesh", "candidates")
_CANDIDATE_KEYS = ("T_obj_cam", "quality", "reachable", "chosen")


def view_mesh_name(index: int) -> str:
    """Relative path of the mesh after view ``index``: ``meshes/view_003.ply``."""
    return f"{MESHES_DIR}/view_{int(index):03d}.ply"


class RunDirError(ValueError):
    """A run directory that is missing, incomplete or malformed; the message names the file."""


class Candidates(TypedDict):
    """The candidate views of one view (:meth:`Run.candidates`)."""

    T_obj_cam: np.ndarray  # (D, 4, 4)
    quality: np.ndarray  # (D,), nan where the history holds null
    reachable: np.ndarray  # (D,) bool
    chosen: int  # -1: none


@dataclass
class Run:
    """A loaded run directory: ``summary`` and ``history`` as read from JSON, meshes loaded on demand."""

    path: Path
    summary: dict[str, Any]
    history: dict[str, Any]
    _meshes: dict[str, Any] = field(default_factory=dict, repr=False)

    # --- history ------------------------------------------------------------------------------------
    @property
    def views(self) -> list[dict[str, Any]]:
        return self.history["views"]

    @property
    def grasps(self) -> list[dict[str, Any]]:
        return self.history["grasps"]

    @property
    def kind(self) -> str:
        """One of ``RUN_KINDS``: ``"scan"`` or ``"fused"`` (module docstring)."""
        return self.history.get("kind", "scan")

    @property
    def num_views(self) -> int:
        return len(self.views)

    @property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(self.history["joint_names"])

    @property
    def urdf_path(self) -> Path | None:
        """The URDF recorded in the history, or None for the bundled WAM rig."""
        urdf = self.history.get("urdf")
        return None if urdf is None else Path(urdf)

    def view(self, index: int) -> dict[str, Any]:
        if not 0 <= index < self.num_views:
            raise IndexError(f"view {index} out of range: the run has {self.num_views} views")
        return self.views[index]

    def grasp_of_view(self, index: int) -> dict[str, Any]:
        return self.grasps[self.view(index)["grasp"]]

    def T_hand_obj(self, index: int) -> np.ndarray:
        """(4, 4) object pose in the ``bhand_grasp`` frame during view ``index``."""
        return np.asarray(self.grasp_of_view(index)["T_hand_obj"], np.float64)

    def q(self, index: int) -> np.ndarray:
        """(dof,) joints (``joint_names`` order) at view ``index``."""
        return np.asarray(self.view(index)["q"], np.float64)

    def used_directions(self, upto: int | None = None) -> np.ndarray:
        """(M, 3) optical axes (camera +z, object frame) of views ``0..upto`` (all by default)."""
        views = self.views if upto is None else self.views[: upto + 1]
        if not views:
            return np.zeros((0, 3))
        return np.stack([np.asarray(v["T_obj_cam"], np.float64)[:3, 2] for v in views])

    def candidates(self, index: int) -> Candidates:
        """Candidates of view ``index``: T_obj_cam (D, 4, 4), quality (D,), reachable (D,), chosen (-1: none)."""
        c = self.view(index)["candidates"]
        T = np.asarray(c["T_obj_cam"], np.float64).reshape(-1, 4, 4)
        quality = np.asarray([np.nan if v is None else v for v in c["quality"]], np.float64).reshape(-1)
        reachable = np.asarray(c["reachable"], bool).reshape(-1)
        chosen = c.get("chosen")
        return {
            "T_obj_cam": T,
            "quality": quality,
            "reachable": reachable,
            "chosen": -1 if chosen is None else int(chosen),
        }

    # --- files --------------------------------------------------------------------------------------
    def mesh_path(self, index: int) -> Path:
        return self.path / self.view(index)["mesh"]

    @property
    def final_mesh_path(self) -> Path:
        return self.path / MESH

    @property
    def object_mesh_path(self) -> Path:
        return self.path / OBJECT_MESH

    @property
    def has_object_mesh(self) -> bool:
        """Whether the run holds ``object_mesh.ply`` (runs written before it do not)."""
        return self.object_mesh_path.is_file()

    @property
    def volume_path(self) -> Path:
        return self.path / VOLUME

    @property
    def has_volume(self) -> bool:
        return self.volume_path.is_file()

    def mesh_at(self, index: int):
        """The ``ConfidenceMesh`` after view ``index`` (loaded once, then cached)."""
        return self._load_mesh(self.mesh_path(index))

    def final_mesh(self):
        """The final ``ConfidenceMesh`` (``mesh.ply``)."""
        return self._load_mesh(self.final_mesh_path)

    def object_mesh(self):
        """The final mesh's object part (``object_mesh.ply``; RunDirError where the run has none)."""
        return self._load_mesh(self.object_mesh_path)

    def load_volume(self):
        """The saved ``Volume`` (``state/volume.npz``)."""
        from nbvjax.volume import Volume

        if not self.has_volume:
            raise RunDirError(
                f"run directory {str(self.path)!r} has no saved volume {VOLUME!r} (needed for the next view)"
            )
        try:
            return Volume.load(self.volume_path)
        except Exception as e:  # a truncated or foreign .npz
            raise RunDirError(f"cannot read {str(self.volume_path)!r}: {e}") from None

    def _load_mesh(self, path: Path):
        from nbvjax.surface import ConfidenceMesh

        key = str(path)
        if key not in self._meshes:
            if not path.is_file():
                raise RunDirError(
                    f"run directory {str(self.path)!r} is incomplete: mesh file {_rel(path, self.path)!r} is missing"
                )
            try:
                self._meshes[key] = ConfidenceMesh.load_ply(path)
            except Exception as e:
                raise RunDirError(f"cannot read mesh {str(path)!r}: {e}") from None
        return self._meshes[key]


def load_run(run_dir: str | Path) -> Run:
    """Read and check ``run_dir`` (as written by ``nbvjax scan --out``); meshes are loaded lazily.

    Raises :class:`RunDirError` when the directory, ``summary.json``, ``history.json``, ``mesh.ply`` or a
    view's mesh is missing, or when the JSON is malformed or lacks required fields.
    """
    path = Path(run_dir)
    if not path.exists():
        raise RunDirError(f"run directory {str(path)!r} does not exist (write one with `nbvjax scan --out {path}`)")
    if not path.is_dir():
        raise RunDirError(f"{str(path)!r} is not a directory; expected a run directory written by `nbvjax scan --out`")
    summary = _read_json(path, SUMMARY)
    history = _read_json(path, HISTORY)
    _check_summary(summary, path / SUMMARY)
    _check_history(history, path / HISTORY)
    if not (path / MESH).is_file():
        raise RunDirError(f"run directory {str(path)!r} is incomplete: {MESH!r} is missing")
    for v in history["views"]:
        if not (path / v["mesh"]).is_file():
            raise RunDirError(
                f"run directory {str(path)!r} is incomplete: mesh file {v['mesh']!r} of view {v['index']} is missing"
            )
    return Run(path=path, summary=summary, history=history)


# --- validation -------------------------------------------------------------------------------------
def _rel(p: Path, root: Path) -> str:
    try:
        return str(p.relative_to(root))
    except ValueError:
        return str(p)


def _read_json(root: Path, name: str) -> dict:
    p = root / name
    if not p.is_file():
        raise RunDirError(f"run directory {str(root)!r} is incomplete: {name!r} is missing")
    try:
        data = read_json(p)
    except ValueError as e:
        raise RunDirError(str(e)) from None
    if not isinstance(data, dict):
        raise RunDirError(f"{str(p)!r} must hold a JSON object, got {type(data).__name__}")
    return data


def _fail(file: Path, what: str):
    raise RunDirError(f"{str(file)!r}: {what}")


def _require_keys(d, keys, file: Path, where: str) -> None:
    if not isinstance(d, dict):
        _fail(file, f"{where} must be an object, got {type(d).__name__}")
    missing = [k for k in keys if k not in d]
    if missing:
        _fail(file, f"{where} lacks {missing}")


def _matrix(x, file: Path, where: str, shape=(4, 4)) -> np.ndarray:
    try:
        a = np.asarray(x, np.float64)
    except (TypeError, ValueError):
        _fail(file, f"{where} must be a numeric array of shape {shape}")
    if a.shape != shape or not np.all(np.isfinite(a)):
        _fail(file, f"{where} must be a finite array of shape {shape}, got shape {a.shape}")
    return a


def _check_summary(s: dict, file: Path) -> None:
    _require_keys(s, SUMMARY_KEYS, file, "the summary")
    if not isinstance(s["timings"], dict):
        _fail(file, "'timings' must be an object of seconds")
    for k in STRAY_KEYS:
        v = s.get(k)
        if v is not None and (isinstance(v, bool) or not isinstance(v, int) or v < 0):
            _fail(file, f"{k!r} must be a count (an integer >= 0) or null, got {v!r}")


def _check_history(h: dict, file: Path) -> None:
    _require_keys(h, ("version", "joint_names", "volume", "grasps", "views"), file, "the history")
    if h["version"] != HISTORY_VERSION:
        _fail(file, f"unsupported history version {h['version']!r} (this nbvjax reads version {HISTORY_VERSION})")
    if h.get("kind", "scan") not in RUN_KINDS:
        _fail(file, f"'kind' must be one of {list(RUN_KINDS)}, got {h['kind']!r}")
    names = h["joint_names"]
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        _fail(file, "'joint_names' must be a list of strings")
    if h.get("urdf") is not None and not isinstance(h["urdf"], str):
        _fail(file, "'urdf' must be a path string or null")
    _require_keys(h["volume"], ("lower", "upper", "voxel_size"), file, "'volume'")
    _matrix(h["volume"]["lower"], file, "volume.lower", (3,))
    _matrix(h["volume"]["upper"], file, "volume.upper", (3,))
    for kind in ("grasps", "views"):
        if not isinstance(h[kind], list):
            _fail(file, f"{kind!r} must be a list")
    if h.get("kind") == "fused" and (h["views"] or h["grasps"]):
        _fail(file, "a fused run ('kind': 'fused') has no views or grasps")
    for g, grasp in enumerate(h["grasps"]):
        where = f"grasps[{g}]"
        _require_keys(grasp, _GRASP_KEYS, file, where)
        for k in ("T_hand_obj", "T_obj_hand", "T_world_obj_rest"):
            _matrix(grasp[k], file, f"{where}.{k}")
    for i, view in enumerate(h["views"]):
        where = f"views[{i}]"
        _require_keys(view, _VIEW_KEYS, file, where)
        if not isinstance(view["grasp"], int) or not 0 <= view["grasp"] < len(h["grasps"]):
            _fail(
                file,
                f"{where}.grasp = {view['grasp']!r} is not a grasp index (the history has {len(h['grasps'])} grasps)",
            )
        for k in ("T_obj_cam", "T_world_cam"):
            _matrix(view[k], file, f"{where}.{k}")
        _matrix(view["q"], file, f"{where}.q", (len(names),))
        if not isinstance(view["mesh"], str):
            _fail(file, f"{where}.mesh must be a relative path string")
        c = view["candidates"]
        _require_keys(c, _CANDIDATE_KEYS, file, f"{where}.candidates")
        n = len(c["quality"]) if isinstance(c["quality"], list) else -1
        if (
            n < 0
            or not isinstance(c["T_obj_cam"], list)
            or len(c["T_obj_cam"]) != n
            or not isinstance(c["reachable"], list)
            or len(c["reachable"]) != n
        ):
            _fail(file, f"{where}.candidates: T_obj_cam, quality and reachable must be lists of one length")
        if n:
            _matrix(c["T_obj_cam"], file, f"{where}.candidates.T_obj_cam", (n, 4, 4))
            q = np.asarray([math.nan if v is None else v for v in c["quality"]], np.float64)
            if q.shape != (n,):
                _fail(file, f"{where}.candidates.quality must be {n} numbers")
        chosen = c["chosen"]
        if chosen is not None and (not isinstance(chosen, int) or not -1 <= chosen < max(n, 0)):
            _fail(file, f"{where}.candidates.chosen = {chosen!r} is not a candidate index (of {n})")
