"""The free-camera rig: next-best-view on a sphere of camera poses, the setting of learned NBV benchmarks.

No arm, no hand, no inverse kinematics: the object stands still and the camera may take any of a fixed
set of poses on a sphere around it (SCVP and PC-NBV use 32 or 33 such views; ``candidates`` sets how
many). Each view the camera renders the object, the frame is fused into the probabilistic volume, the
confidence mesh is extracted and scored against the truth, and the next view is the candidate a strategy
(``nbvjax.strategies.score_views``) scores highest among those not yet used and at least ``t_theta`` from
every used one (the paper's angular filter, Alg. 1 line 5). A run takes a fixed number of views (no
completion threshold): the benchmark compares curves over views.

Frames and units. The object frame is the world frame: the mesh as given (metres, z up; YCB meshes stand
on z = 0 and are not centred). ``centre`` is the mesh's bounding-box centre. A candidate *direction* d is
a viewing direction as in ``nbvjax.views`` and the in-hand scan: the camera's optical axis (camera +z, a
unit vector in the object frame, pointing from the camera towards the centre); the camera sits at
``centre - distance * d``, so -d is the direction from the centre to the camera. The candidates are the
scan's own view lattice (``nbvjax.views.fibonacci_directions``). The camera's roll is 0 under
``nbvjax.camera.look_at``'s rule: image up (camera -y) as close to world +z as possible, world +x instead
for a direction (anti)parallel to z. Camera frame OpenCV (x right, y down, z forward). Angles in radians,
lengths in metres, times in seconds.

Motion cost: the great-circle angle between successive directions (rad), cumulative; the path length is
the arc the camera travels on its sphere, ``distance`` x that angle (m).

The scene is the object and the simulator's room (``nbvjax.sim.Room``, walls a metre or more away and
no table): pixels beside the object see the room, so the space in front of them is carved as it would be
by a real sensor in a room (a scene without background leaves the volume's unseen space unknown).
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import jax
import numpy as np
import trimesh

from nbvjax.bench.objects import ycb_dir, ycb_mesh
from nbvjax.metrics import evaluate
from nbvjax.scan.model import initial_volume
from nbvjax.sensor import DepthSensor
from nbvjax.sim import Body, Realism, apply_depth_artifacts, bounding_radius, make_scene, object_body, render
from nbvjax.sim.objects import PROCEDURAL, load_mesh, validate_mesh
from nbvjax.sim.world import object_name
from nbvjax.strategies import STRATEGIES
from nbvjax.surface import extract_mesh
from nbvjax.views import candidate_poses, fibonacci_lattice
from nbvjax.volume import Volume, integrate

__all__ = [
    "DEFAULT_FIRST_DIRECTION",
    "METRIC_KEYS",
    "FreeCameraConfig",
    "FreeCameraResult",
    "allowed_candidates",
    "candidate_directions",
    "free_camera_poses",
    "great_circle_angles",
    "resolve_object",
    "run_free_camera",
]

DEFAULT_FIRST_DIRECTION = (-1.0, 0.0, -0.3)
"""The first view's viewing direction before normalising: the camera on the object's +x side, about 17
degrees above its centre, looking down at it; the first view is the candidate closest to it."""

METRIC_KEYS = ("coverage", "fscore_2mm", "fscore_5mm", "mean_entropy")
"""The figures of ``nbvjax.metrics.evaluate`` recorded after every view."""


def _fail(name: str, message: str) -> ValueError:
    return ValueError(f"{name}: {message}")


def _is_int(value) -> bool:
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


def _check_int(value, name: str, low: int) -> None:
    if not _is_int(value) or value < low:
        raise _fail(name, f"must be an int >= {low}, got {value!r}")


def _check_real(value, name: str, low: float, high: float = math.inf, *, open_low: bool = False) -> None:
    ok = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))
    if not ok or not math.isfinite(float(value)) or not (low < value if open_low else low <= value) or value > high:
        bound = f"{'>' if open_low else '>='} {low}" + ("" if high == math.inf else f" and <= {high}")
        raise _fail(name, f"must be a finite number {bound}, got {value!r}")


@dataclass(frozen=True)
class FreeCameraConfig:
    """The free-camera run's options (frozen; every field validated, ValueError naming it).

    Attributes:
        candidates: number of Fibonacci-sphere viewing directions (``nbvjax.views.fibonacci_lattice``,
            whole sphere); the same set every view, the used ones excluded. 32 or 33: the fixed sets of SCVP
            and PC-NBV.
        distance: centre-to-camera distance (m); the object's near side must stay beyond the sensor's
            minimum range (0.5 m for the PrimeSense; checked per object).
        max_views: views per run (at most ``candidates``); fewer only if every candidate gets excluded.
        grid: voxels per side of the cubic volume, whose side is 1.25 x the object's largest extent plus
            2 ``margin`` (``nbvjax.scan.model.initial_volume``, as the in-hand scan).
        margin: m, added on each side of the cube.
        stride: pixel stride of the strategies' ray casting.
        noise: render with the sensor's PrimeSense noise (seeded by the run's seed and the view).
        sensor_artifacts: also apply ``Realism.realistic()``'s depth artefacts (flying pixels, disparity
            quantisation, dropout).
        first_direction: (3,) the first view is the candidate viewing direction (optical axis) closest to
            it (normalised; default ``DEFAULT_FIRST_DIRECTION``).
        t_theta: rad; candidates within this angle of a used direction are excluded (the paper's 10 deg).
        n_eval_samples: surface samples of ``nbvjax.metrics.evaluate`` per view (its seed fixed at 0: every
            run and view is scored on the same truth samples, so strategies compare paired). The scan uses
            20000; 5000 keeps the evaluation to about 0.35 s a view (coverage's sampling sigma <= 0.007).
    """

    candidates: int = 64
    distance: float = 0.7
    max_views: int = 20
    grid: int = 64
    margin: float = 0.02
    stride: int = 8
    noise: bool = True
    sensor_artifacts: bool = False
    first_direction: tuple[float, float, float] = DEFAULT_FIRST_DIRECTION
    t_theta: float = math.radians(10.0)
    n_eval_samples: int = 5000

    def __post_init__(self):
        _check_int(self.candidates, "candidates", 1)
        _check_real(self.distance, "distance", 0.0, open_low=True)
        _check_int(self.max_views, "max_views", 1)
        if self.max_views > self.candidates:
            raise _fail("max_views", f"cannot exceed candidates ({self.candidates}), got {self.max_views}")
        _check_int(self.grid, "grid", 8)
        _check_real(self.margin, "margin", 0.0)
        _check_int(self.stride, "stride", 1)
        for name in ("noise", "sensor_artifacts"):
            if not isinstance(getattr(self, name), bool):
                raise _fail(name, f"must be a bool, got {getattr(self, name)!r}")
        d = np.asarray(self.first_direction, dtype=object)
        if d.shape != (3,) or not all(isinstance(x, (int, float, np.integer, np.floating)) for x in d):
            raise _fail("first_direction", f"must be three numbers, got {self.first_direction!r}")
        d = d.astype(np.float64)
        if not np.all(np.isfinite(d)) or np.linalg.norm(d) < 1e-9:
            raise _fail("first_direction", f"must be finite and non-zero, got {self.first_direction!r}")
        object.__setattr__(self, "first_direction", tuple(float(x) for x in d))
        _check_real(self.t_theta, "t_theta", 0.0, math.pi)
        _check_int(self.n_eval_samples, "n_eval_samples", 100)

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> FreeCameraConfig:
        """The config of :meth:`FreeCameraResult.to_json`'s ``config`` (unknown keys: ValueError)."""
        unknown = set(d) - {f.name for f in fields(cls)}
        if unknown:
            raise _fail("config", f"unknown fields {sorted(unknown)}")
        values = dict(d)
        if "first_direction" in values:
            values["first_direction"] = tuple(values["first_direction"])
        return cls(**values)


@dataclass(frozen=True)
class FreeCameraResult:
    """One free-camera run: per view (index 0 = the first view) the model's figures after fusing it, the
    cumulative motion, the time the strategy took to choose it and its viewing direction (the optical
    axis, object frame; the camera at centre - distance x direction).

    ``motion_cost`` (rad) and ``path_length`` (m) are cumulative, 0 for the first view; ``decision_s``
    is 0 for the first view (it is fixed by ``first_direction``); ``wall_s`` is the whole run's wall time
    (JIT compilation included on a process's first run). ``to_json`` gives the sweep's JSON line."""

    object: str
    strategy: str
    seed: int
    rig: str
    views: int
    coverage: tuple[float, ...]
    fscore_2mm: tuple[float, ...]
    fscore_5mm: tuple[float, ...]
    mean_entropy: tuple[float, ...]
    motion_cost: tuple[float, ...]
    path_length: tuple[float, ...]
    decision_s: tuple[float, ...]
    directions: tuple[tuple[float, float, float], ...]
    wall_s: float
    config: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        """Plain JSON types: exactly the dataclass's fields, tuples as lists."""
        out: dict[str, Any] = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "directions":
                value = [list(d) for d in value]
            elif f.name == "config":
                value = {k: list(v) if isinstance(v, tuple) else v for k, v in value.items()}
            elif isinstance(value, tuple):
                value = list(value)
            out[f.name] = value
        return out

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> FreeCameraResult:
        """The result of :meth:`to_json` (a sweep's JSON line read back)."""
        values = {f.name: d[f.name] for f in fields(cls)}
        for key in (*METRIC_KEYS, "motion_cost", "path_length", "decision_s"):
            values[key] = tuple(float(x) for x in values[key])
        values["directions"] = tuple(tuple(float(x) for x in v) for v in values["directions"])
        values["config"] = asdict(FreeCameraConfig.from_json(values["config"]))
        return cls(**values)


# --- objects ------------------------------------------------------------------------------------------
def resolve_object(obj) -> tuple[str, trimesh.Trimesh]:
    """``(name, mesh)`` of a Trimesh (name ``"mesh"``), a procedural name (``nbvjax.sim.PROCEDURAL``), a
    YCB name (``nbvjax.bench.objects.ycb_mesh``) or a mesh file path (named as the scan names it,
    ``nbvjax.sim.world.object_name``: ``.../003_cracker_box/nontextured.stl`` is ``003_cracker_box``).
    ValueError naming ``obj`` otherwise."""
    if isinstance(obj, trimesh.Trimesh):
        return "mesh", validate_mesh(obj, "obj")
    if not isinstance(obj, (str, Path)) or not str(obj):
        raise _fail("obj", f"must be a trimesh.Trimesh, a procedural or YCB name or a mesh path, got {obj!r}")
    text = str(obj)
    if text in PROCEDURAL:
        return text, PROCEDURAL[text]()
    path = Path(text)
    ycb = ycb_mesh(text)
    if not path.is_file() and ycb is not None:
        path = ycb
    if not path.is_file():
        raise _fail(
            "obj",
            f"{text!r} is neither a procedural object ({sorted(PROCEDURAL)}), a YCB object in "
            f"{ycb_dir().resolve()} nor a mesh file",
        )
    try:
        return object_name(path), load_mesh(path, "obj")
    except ValueError as error:
        raise _fail("obj", str(error)) from error


# --- the candidate sphere -------------------------------------------------------------------------------
def candidate_directions(n: int) -> np.ndarray:
    """(n, 3) float64 unit viewing directions (optical axes): ``fibonacci_lattice(n)``, the float64 values
    of the scan's ``fibonacci_directions(n)``."""
    return fibonacci_lattice(n)


def free_camera_poses(directions, distance: float, centre) -> np.ndarray:
    """Camera poses T_obj_cam (N, 4, 4) float32 with optical axes ``directions`` (N, 3), at
    ``centre - distance * d`` (object frame, m) looking at ``centre``, roll 0
    (``nbvjax.views.candidate_poses``)."""
    d = np.asarray(directions, np.float64).reshape(-1, 3)
    poses = candidate_poses(d, np.zeros(1), np.asarray([distance]), np.asarray(centre, np.float64))
    return np.asarray(poses.as_matrix(), np.float32).reshape(-1, 4, 4)


def great_circle_angles(directions) -> np.ndarray:
    """(N - 1,) angles (rad) between successive directions (N, 3) (any length > 0)."""
    d = np.asarray(directions, np.float64).reshape(-1, 3)
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    a, b = d[:-1], d[1:]
    return np.arctan2(np.linalg.norm(np.cross(a, b), axis=1), np.sum(a * b, axis=1))


def allowed_candidates(directions, used, t_theta: float) -> np.ndarray:
    """(V,) bool: the candidates (V, 3) not in ``used`` (indices) and more than ``t_theta`` (rad; within
    1e-7 in cosine, as ``nbvjax.views.angular_filter``) from every used direction. NumPy: the number of
    used views changes every view, which would recompile a jitted filter."""
    d = np.asarray(directions, np.float64).reshape(-1, 3)
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    used = np.asarray(used, np.int64).reshape(-1)
    ok = np.all(np.clip(d @ d[used].T, -1.0, 1.0) <= math.cos(t_theta) + 1e-7, axis=1)
    ok[used] = False
    return ok


def _choose(scores, allowed: np.ndarray) -> int:
    """The allowed candidate of highest score (NaN counts as -inf; ties: the lowest index)."""
    s = np.asarray(scores, np.float64).reshape(-1)
    s = np.where(np.isnan(s), -np.inf, s)
    idx = np.flatnonzero(allowed)
    return int(idx[np.argmax(s[idx])])


def _score_views():
    from nbvjax.strategies import score_views  # imported on first use (no import cycle with nbvjax.scan)

    return score_views


# --- a run --------------------------------------------------------------------------------------------
@dataclass
class _Run:
    """What a run carries from view to view (host side)."""

    mesh: trimesh.Trimesh
    body: Body  # the object's render body, its ray-casting structure built once
    sensor: DepthSensor
    config: FreeCameraConfig
    seed: int
    directions: np.ndarray  # (V, 3) optical axes
    poses: np.ndarray  # (V, 4, 4) T_obj_cam
    volume: Volume
    window: tuple[int, int]  # the static ray window of the volume's bounding sphere seen from ``distance``
    used: list[int] = field(default_factory=list)
    figures: dict[str, list[float]] = field(default_factory=lambda: {k: [] for k in METRIC_KEYS})
    decision_s: list[float] = field(default_factory=list)

    def render(self, k: int) -> np.ndarray:
        """The depth image (H, W) float32 m of candidate ``k``, its noise seeded by (seed, view index)."""
        rng = np.random.default_rng([self.seed, len(self.used)])
        scene = make_scene(self.body, self.poses[k].astype(np.float64), T_world_obj=np.eye(4), table=None)
        depth = np.asarray(render(scene, self.sensor, noise=self.config.noise, rng=rng).depth, np.float32)
        if self.config.sensor_artifacts:
            depth = apply_depth_artifacts(depth, self.sensor, Realism.realistic(), rng)
        return depth

    def take(self, k: int) -> None:
        """Render candidate ``k``, fuse it (thin walls, as the scan) and record the model's figures."""
        depth = self.render(k)
        self.volume = jax.block_until_ready(integrate(self.volume, depth, self.poses[k], self.sensor, thin_walls=True))
        self.used.append(k)
        model = extract_mesh(self.volume)
        m = evaluate(self.mesh, model, self.volume.voxel_size, n_samples=self.config.n_eval_samples, seed=0)
        for key in METRIC_KEYS:
            self.figures[key].append(float(m[key]))

    def next_view(self, strategy: str) -> int | None:
        """The strategy's choice among the allowed candidates (None when none is left); timed."""
        start = time.perf_counter()
        allowed = allowed_candidates(self.directions, self.used, self.config.t_theta)
        if not allowed.any():
            return None
        key = jax.random.fold_in(jax.random.PRNGKey(self.seed), len(self.used))
        scores = _score_views()(
            self.volume, self.poses, self.sensor, strategy, stride=self.config.stride, key=key, window=self.window
        )
        k = _choose(np.asarray(scores), allowed)
        self.decision_s.append(time.perf_counter() - start)
        return k


def _check_run_inputs(strategy, seed, config) -> None:
    if not isinstance(config, FreeCameraConfig):
        raise _fail("config", f"must be a FreeCameraConfig, got {type(config).__name__}")
    if not _is_int(seed) or seed < 0:
        raise _fail("seed", f"must be a non-negative int, got {seed!r}")
    if not isinstance(strategy, str) or strategy not in STRATEGIES:
        raise _fail("strategy", f"must be one of {list(STRATEGIES)}, got {strategy!r}")


def _start(mesh: trimesh.Trimesh, seed: int, config: FreeCameraConfig, sensor: DepthSensor) -> _Run:
    """The candidate sphere and the empty volume of a run (``distance`` checked against the object)."""
    centre = 0.5 * np.asarray(mesh.bounds, np.float64).sum(axis=0)
    near = config.distance - bounding_radius(mesh)
    if near < sensor.min_range:
        raise _fail(
            "distance",
            f"{config.distance} m puts the object's near side {near:.3f} m from the camera, inside the "
            f"sensor's minimum range {sensor.min_range} m",
        )
    directions = candidate_directions(config.candidates)
    volume, window = initial_volume(
        np.asarray(mesh.vertices, np.float64),
        grid=config.grid,
        voxel_size=None,
        margin=config.margin,
        min_range=config.distance,  # every candidate sees the centre from exactly this distance
        sensor=sensor,
        stride=config.stride,
    )
    poses = free_camera_poses(directions, config.distance, centre)
    return _Run(mesh, object_body(mesh), sensor, config, int(seed), directions, poses, volume, (window[0], window[1]))


def run_free_camera(
    obj, strategy: str, seed: int = 0, config: FreeCameraConfig = FreeCameraConfig()
) -> FreeCameraResult:
    """Model ``obj`` (Trimesh, procedural or YCB name, mesh path: :func:`resolve_object`) with the free
    camera and ``strategy`` (one of ``nbvjax.strategies.STRATEGIES``) for ``config.max_views`` views.

    The first view is the candidate closest to ``config.first_direction``; each next one the allowed
    candidate of highest ``score_views`` (all candidates scored, the used and the excluded masked; the
    random strategy's key is ``fold_in(PRNGKey(seed), view index)``). ``seed`` also seeds the sensor
    noise (``default_rng([seed, view index])``). Returns a :class:`FreeCameraResult`; ValueError naming
    ``obj``, ``strategy``, ``seed``, ``config`` or ``distance`` for bad input.
    """
    _check_run_inputs(strategy, seed, config)
    name, mesh = resolve_object(obj)
    start = time.perf_counter()
    run = _start(mesh, seed, config, DepthSensor.primesense())
    first = np.asarray(config.first_direction) / np.linalg.norm(config.first_direction)
    k: int | None = int(np.argmax(run.directions @ first))
    run.decision_s.append(0.0)
    while k is not None:
        run.take(k)
        if len(run.used) >= config.max_views:
            break
        k = run.next_view(strategy)
    chosen = run.directions[run.used]
    motion = np.concatenate([[0.0], np.cumsum(great_circle_angles(chosen))])
    return FreeCameraResult(
        object=name,
        strategy=strategy,
        seed=int(seed),
        rig="free",
        views=len(run.used),
        **{key: tuple(run.figures[key]) for key in METRIC_KEYS},
        motion_cost=tuple(float(x) for x in motion),
        path_length=tuple(float(x) for x in config.distance * motion),
        decision_s=tuple(run.decision_s),
        directions=tuple((float(x), float(y), float(z)) for x, y, z in chosen),
        wall_s=time.perf_counter() - start,
        config=asdict(config),
    )
