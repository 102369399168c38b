"""One call, a whole scan: :func:`run_scan` scans an object in simulation from start to finish and writes
its run directory (``nbvjax.rundir`` layout) after every step, so that an interrupted scan keeps what it
did and resumes where it stopped (:func:`write_checkpoint`)."""

from __future__ import annotations

import shutil
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from nbvjax._checks import require
from nbvjax.components import ModelComponents, split_components
from nbvjax.report import write_run
from nbvjax.rundir import STATE_DIR, SUMMARY
from nbvjax.scan.clock import Clock
from nbvjax.scan.config import ScanConfig
from nbvjax.scan.loop import Scanner
from nbvjax.scan.model import touches_boundary
from nbvjax.scan.persist import load_state, save_state
from nbvjax.scan.state import ScanError, ScanState
from nbvjax.sim.world import object_name
from nbvjax.surface import ConfidenceMesh, extract_mesh

__all__ = [
    "ALIGNMENT_FIGURES",
    "ROBOT_SPEC",
    "RunDirectoryExists",
    "ScanResult",
    "prepare_run_directory",
    "run_scan",
    "write_checkpoint",
    "write_robot_spec",
]


class RunDirectoryExists(ValueError):
    """The run directory already holds something and neither resume nor overwrite was asked for."""


ROBOT_SPEC = "robot.toml"
"""The run directory's copy of the robot's spec (``nbvjax.robots.RobotSpec``) the scan ran on."""


def _is_run_directory(out: Path) -> bool:
    return (out / STATE_DIR).is_dir() or (out / SUMMARY).is_file() or (out / ROBOT_SPEC).is_file()


def prepare_run_directory(out: Path, *, resume: bool, overwrite: bool) -> None:
    """Check ``out`` before a scan writes there: a new or empty directory is used as it is; an existing run
    (``state/`` or ``summary.json``) is continued with ``resume``, or deleted first with ``overwrite``;
    anything else raises :class:`RunDirectoryExists` saying which flag would do what. A non-empty
    directory that is not a run is never deleted."""
    require(not (resume and overwrite), "resume and overwrite exclude each other: pass one of them")
    if resume or not out.exists():
        return
    if not out.is_dir():
        raise RunDirectoryExists(f"the run directory {str(out)!r} is a file")
    if not any(out.iterdir()):
        return
    if not _is_run_directory(out):
        raise RunDirectoryExists(
            f"the run directory {str(out)!r} is not empty and holds no scan; choose another directory"
        )
    if not overwrite:
        raise RunDirectoryExists(
            f"the run directory {str(out)!r} already holds a scan: resume it (resume=True, --resume), "
            "replace it (overwrite=True, --overwrite) or choose another directory"
        )
    shutil.rmtree(out)


@dataclass
class ScanResult:
    """A finished scan: its state (history inside), the final mesh, metrics against the ground truth
    (``nbvjax.metrics.evaluate``: coverage, chamfer_mm, fscore_2mm, ...) and the run directory (or None)."""

    state: ScanState
    mesh: ConfidenceMesh
    metrics: dict
    out: Path | None


def write_checkpoint(
    out_dir: str | Path,
    state: ScanState,
    joint_names: Sequence[str],
    *,
    mesh: ConfidenceMesh | None = None,
    metrics: dict | None = None,
    plots: bool = False,
    parts: ModelComponents | None = None,
    compress: bool = True,
) -> None:
    """Write the run directory ``out_dir`` of ``state``: the scan state (``state/``, to resume from; its
    volumes zlib-compressed unless ``compress`` is False, as after each step but the last) and what
    ``nbvjax.report.write_run`` writes (history, summary, the newest mesh, with ``plots`` the curves and the
    mesh's object part: ``parts`` where the caller has split it already)."""
    out = Path(out_dir)
    save_state(state, out / STATE_DIR, compress=compress)
    write_run(out, state, joint_names, mesh=mesh, metrics=metrics, seconds=state.seconds, plots=plots, parts=parts)


def _resumed_state(obj, config: ScanConfig, out: Path | None) -> tuple[ScanState, object]:
    """The state saved in ``out`` (same settings and object required) and the object to scan."""
    if out is None:
        raise ValueError("resume needs the run directory (out)")
    state = load_state(out / STATE_DIR)
    require(state.config == config, f"the scan saved in {str(out)!r} used other settings: {state.config}")
    require(
        state.object_spec is None
        or obj is None
        or str(obj) == state.object_spec
        or object_name(obj) == state.object_name,
        f"the scan saved in {str(out)!r} is of {state.object_spec!r}, not {obj!r}",
    )
    return state, state.object_spec if obj is None else obj


class _Progress:
    """A tqdm bar over views (or nothing)."""

    def __init__(self, on: bool, config: ScanConfig, state: ScanState, name: str):
        self.bar = None
        if on:
            from tqdm.auto import tqdm

            self.bar = tqdm(total=config.max_views, initial=len(state.views), unit="view", desc=f"scan {name}")

    def update(self, state: ScanState) -> None:
        if self.bar is None:
            return
        self.bar.n = len(state.views)
        last = state.views[-1] if state.views else None
        quality = last.quality if last is not None else 0.0
        self.bar.set_postfix(
            grasp=len(state.grasps), q=f"{quality:.3f}", coverage=None if last is None else last.coverage
        )
        self.bar.refresh()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def run_scan(
    obj: Any = "box",
    config: ScanConfig = ScanConfig(),
    *,
    out=None,
    resume: bool = False,
    overwrite: bool = False,
    progress: bool = False,
    scanner: Scanner | None = None,
    name: str | None = None,
    record=None,
    robot=None,
) -> ScanResult:
    """Scan ``obj`` (procedural name, mesh path or Trimesh) in simulation from start to finish.

    ``robot``: the robot's ``nbvjax.robots.RobotSpec`` (None: the bundled WAM, as before specs); with
    ``out``, the spec is written there as ``ROBOT_SPEC`` (``robot.toml``, its URDF path relative to the run
    directory; for None the bundled WAM's spec), so the run directory records the robot it used.

    ``record``: a new directory where the rig's side of the scan is recorded as it runs
    (``nbvjax.rig.RecordingRig``: depth PNGs in millimetres, joints, poses, grasp outcomes), for
    :func:`replay_scan` to play back; not with ``resume`` or ``scanner``.

    With ``out`` the run directory (``nbvjax.rundir`` layout) is written after every step, so an
    interrupted scan keeps what it did; ``resume=True`` continues the scan saved there (same settings
    required) and gives the same result as an uninterrupted one. A run directory that already holds a
    scan is never written over unless ``overwrite=True`` (:func:`prepare_run_directory`). ``progress``
    shows a tqdm bar over views. ``name``: the object's name in the records (default
    ``nbvjax.sim.world.object_name(obj)``).
    Raises ValueError for a bad object (missing, not a mesh, too large to hold), :class:`RunDirectoryExists`
    (a ValueError) for an occupied run directory, and :class:`ScanError` when the scan cannot go on (after
    saving).
    """
    out = None if out is None else Path(out)
    if out is not None:
        prepare_run_directory(out, resume=resume, overwrite=overwrite)
    saved = _resumed_state(obj, config, out) if resume else None
    if saved is not None:
        obj = saved[1]
    if record is not None:
        require(not resume and scanner is None, "record starts a new scan: not with resume or scanner")
        scanner = recording_scanner(obj, config, record, name=name, robot=robot)
    scanner = Scanner(obj, config, name=name, robot=robot) if scanner is None else scanner
    if out is not None and scanner.truth is not None:
        write_robot_spec(out, robot)
    state = scanner.new_state() if saved is None else saved[0]
    names = scanner.robot.joint_names
    bar = _Progress(progress, config, state, scanner.object_name)

    def on_step(st: ScanState) -> None:
        bar.update(st)
        if out is not None:
            write_checkpoint(out, st, names, mesh=scanner.last_mesh, compress=False)
            scanner.last_mesh = None

    try:
        state = scanner.run(state, on_step=on_step)
    except ScanError:
        if out is not None:
            write_checkpoint(out, state, names, mesh=scanner.last_mesh, plots=True)
        raise
    finally:
        bar.close()
    start = time.perf_counter()
    tracked = replace(state)  # the model as tracked (the alignment replaces fields, never mutates them)
    aligning = bool(state.kept_moves) and state.grasp_alignment is None
    scanner.align_grasps(state)
    with Clock(state.timings)("evaluation"):
        volume = state.fused()
        mesh = extract_mesh(volume)
        parts = split_components(mesh, float(volume.voxel_size))
        state.clipped = state.clipped or touches_boundary(parts.object_mesh, volume)
        metrics: dict = {} if scanner.truth is None else _truth_metrics(scanner, state, mesh)
        if aligning and scanner.truth is not None:  # what the alignment changed, for the record
            before = metrics
            if tracked.volume is not state.volume:
                before = _truth_metrics(scanner, tracked, extract_mesh(tracked.fused()))
            metrics["before_alignment"] = {k: before.get(k) for k in ALIGNMENT_FIGURES}
        metrics["frames_rejected"] = sum(v.frames_rejected for v in state.views)
        metrics["frames_unregistered"] = sum(v.frames_unregistered for v in state.views)
    state.seconds += time.perf_counter() - start
    if out is not None:
        write_checkpoint(out, state, names, mesh=mesh, metrics=metrics, plots=True, parts=parts)
    return ScanResult(state, mesh, metrics, out)


ALIGNMENT_FIGURES = ("coverage", "fscore_2mm", "fscore_5mm", "chamfer_mm", "pose_error_mm", "pose_error_p95_mm")
"""The figures ``summary.json`` keeps of a tracked scan before its grasps were aligned (``before_alignment``)."""


def _truth_metrics(scanner: Scanner, state: ScanState, mesh: ConfidenceMesh) -> dict:
    """A simulated scan's metrics against the ground truth (the truth reaches the metrics, never the loop):
    the model ``mesh``, the fused frames' pose errors and those of their consecutive motions."""
    truth, first, frames = scanner.truth, state.first_fused_frame(), state.fused_frames()
    assert truth is not None
    metrics = truth.evaluate(mesh, float(state.fused().voxel_size), state.config.n_eval_samples, first)
    metrics.update(truth.pose_errors(*frames, first, state.fused_hand_poses()).summary())
    relative = truth.relative_pose_errors(*frames, first)
    metrics.update({f"relative_{k}": v for k, v in relative.summary().items() if not k.startswith("hand")})
    return metrics


def write_robot_spec(out, robot=None) -> Path:
    """Write ``robot`` (a ``RobotSpec``; None: the bundled WAM's) to ``out / ROBOT_SPEC``, its URDF path
    relative to ``out``; returns the file's path."""
    from nbvjax.robots import RobotSpec, bundled_spec_path

    spec = RobotSpec.load(bundled_spec_path("wam")) if robot is None else robot
    path = Path(out) / ROBOT_SPEC
    path.parent.mkdir(parents=True, exist_ok=True)
    source = "the bundled WAM" if robot is None else str(spec.source or "a RobotSpec")
    return spec.save(path, header=f"The robot this scan ran on ({source}); nbvjax.robots.RobotSpec.load reads it.")


def recording_scanner(obj, config: ScanConfig, record, *, name: str | None = None, robot=None) -> Scanner:
    """A simulated scan of ``obj`` on ``robot`` (a ``RobotSpec``; None: the bundled WAM) whose rig is
    recorded into the new directory ``record`` (with the config, the object's name and the robot's spec, so
    that :func:`replay_scan` can run the same scan)."""
    from nbvjax.rig import RecordingRig
    from nbvjax.scan.loop import simulated_rig

    label = object_name(obj) if name is None else name
    scan = dict(config=config.to_json(), object_name=label)
    rig = RecordingRig(simulated_rig(obj, config, robot=robot), record, scan=scan)
    return Scanner(rig=rig, config=config, name=label)


def replay_scan(recording, *, out=None, overwrite: bool = False, progress: bool = False) -> ScanResult:
    """Play back the scan recorded in ``recording`` (``run_scan(..., record=...)``, ``nbvjax scan
    --record``) through ``nbvjax.rig.ReplayRig``, with the recorded config: the same model, bit for bit.
    There is no ground truth in a recording: the result's metrics are empty. Raises ValueError for a
    missing or malformed recording, ``ReplayDiverged`` (a ValueError) when the scan asks for something
    that was not recorded."""
    from nbvjax.rig import ReplayRig

    rig = ReplayRig(recording)
    require(rig.scan is not None and "config" in rig.scan, f"{str(recording)!r} does not record its scan's config")
    assert rig.scan is not None
    config = ScanConfig.from_json(rig.scan["config"])
    scanner = Scanner.on_rig(rig, config, name=str(rig.scan.get("object_name", "object")))
    return run_scan(None, config, out=out, overwrite=overwrite, progress=progress, scanner=scanner)
