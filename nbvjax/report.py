"""Writing a scan's run directory (the layout of :mod:`nbvjax.rundir`): summary, history, meshes, plots.

``summary.json`` holds the final figures (coverage, F-scores, Chamfer in mm, views, grasps, seconds and
the time split); ``history.json`` every grasp and view (poses 4x4 ``T_a_b`` in metres, joints in
radians, qualities, costs in seconds, mean per-vertex entropy in nats, coverage 0..1); ``mesh.ply`` the
final confidence mesh, all of it; ``object_mesh.ply`` its object part alone (``nbvjax.components``: what lies
farther than a few voxels from the object, and islands of hole-filled surface alone, are left out and counted in
the summary's ``stray_components``, ``stray_vertices`` and ``hole_filled_islands``); ``meshes/view_XXX.ply`` the
mesh after each view; ``entropy.png`` and
``coverage.png`` the curves of the paper's Fig. 5. The scan state (``state/``, for resuming) is the scan's
own to write (``nbvjax.scan.save_state``; ``nbvjax.scan.write_checkpoint`` writes both): this module sits
below the loop and never imports it.

A fused run (``nbvjax fuse``; ``write_fused_run``) has the same files without views, grasps or plots: its history
says ``kind: "fused"`` and where the frames came from, its summary holds null for what needs a ground truth or a
planner (coverage, F-scores, Chamfer, gain, seed, complete) and the mean entropy of its mesh.

An empty final mesh (no vertices: nothing observed) is written as a valid empty PLY; its figures are
those ``nbvjax.metrics.evaluate`` gives it (coverage 0, Chamfer and entropy null in JSON).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from nbvjax.components import ModelComponents, split_components
from nbvjax.metrics import mean_entropy
from nbvjax.plot import plot_view_curve
from nbvjax.rundir import (
    COVERAGE_PLOT,
    ENTROPY_PLOT,
    HISTORY,
    HISTORY_VERSION,
    MESH,
    MESHES_DIR,
    OBJECT_MESH,
    STRAY_KEYS,
    SUMMARY,
    TIMING_KEYS,
    view_mesh_name,
)
from nbvjax.surface import ConfidenceMesh
from nbvjax.volume import Volume

if TYPE_CHECKING:  # annotations only: the loop imports this module, not the other way round
    from nbvjax.scan.records import ViewRecord
    from nbvjax.scan.state import ScanState

__all__ = [
    "history_document",
    "json_safe",
    "plot_curves",
    "summary_document",
    "views_to",
    "volume_document",
    "write_fused_run",
    "write_run",
]


def json_safe(x):
    """NaN/inf -> None (JSON has no such numbers), recursively."""
    if isinstance(x, float):
        return x if np.isfinite(x) else None
    if isinstance(x, dict):
        return {k: json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_safe(v) for v in x]
    return x


def _write_json(path: Path, doc: dict) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(json_safe(doc), indent=1))
    tmp.replace(path)


def volume_document(volume: Volume) -> dict:
    """The history's ``volume`` entry: ``lower``, ``upper`` (m) and ``voxel_size``."""
    return dict(
        lower=np.asarray(volume.lower, np.float64).tolist(),
        upper=np.asarray(volume.upper, np.float64).tolist(),
        voxel_size=float(volume.voxel_size),
    )


def history_document(state: ScanState, joint_names: Sequence[str]) -> dict:
    """The ``history.json`` document of a scan state."""
    vol = state.volume
    views = [dict(v.to_json(), mesh=view_mesh_name(v.index)) for v in state.views]
    volume = None if vol is None else volume_document(vol)
    return dict(
        version=HISTORY_VERSION,
        object=state.object_name,
        joint_names=list(joint_names),
        urdf=None,
        volume=volume,
        volume_growth=list(state.volume_growth),
        grasps=[g.to_json() for g in state.grasps],
        views=views,
        stop_reason=state.stop_reason,
    )


def summary_document(state: ScanState, metrics: dict | None, seconds: float, components: dict | None = None) -> dict:
    """The ``summary.json`` document: final metrics (None before the final evaluation); ``components`` the
    mesh's stray figures (``ModelComponents.summary()``: ``STRAY_KEYS``; None where no mesh was split)."""
    metrics = metrics or {}
    components = components or {}
    return dict(
        object=state.object_name,
        gain=state.config.gain,
        seed=state.config.seed,
        coverage=metrics.get("coverage"),
        fscore_2mm=metrics.get("fscore_2mm"),
        fscore_5mm=metrics.get("fscore_5mm"),
        chamfer_mm=metrics.get("chamfer_mm"),
        mean_entropy=metrics.get("mean_entropy"),
        precision_2mm=metrics.get("precision_2mm"),
        recall_2mm=metrics.get("recall_2mm"),
        truth_visible=metrics.get("truth_visible"),
        realism="ideal" if state.config.realism.is_ideal else "realistic",
        tracking=state.config.tracking,
        pose_error_mm=metrics.get("pose_error_mm"),
        pose_error_deg=metrics.get("pose_error_deg"),
        pose_error_p95_mm=metrics.get("pose_error_p95_mm"),
        hand_error_mm=metrics.get("hand_error_mm"),
        before_alignment=metrics.get("before_alignment"),
        grasp_alignment=state.grasp_alignment,
        relocations=state.relocations,
        regrasp_models=state.regrasp_models,
        frames_rejected=metrics.get("frames_rejected", sum(v.frames_rejected for v in state.views)),
        frames_unregistered=metrics.get("frames_unregistered", sum(v.frames_unregistered for v in state.views)),
        views=len(state.views),
        grasps=len(state.grasps),
        grasps_not_held=state.grasps_not_held,
        seconds=float(seconds),
        timings={k: float(v) for k, v in state.timings.items()},
        complete=state.complete,
        clipped=state.clipped,
        volume_growths=len(state.volume_growth),
        stop_reason=state.stop_reason,
        views_to_95=views_to(state.views, 0.95),
        **{k: components.get(k) for k in STRAY_KEYS},
    )


def views_to(views: Sequence[ViewRecord], target: float) -> int | None:
    """Number of views after which coverage first reached ``target`` (None if never / not evaluated)."""
    for k, v in enumerate(views):
        if v.coverage is not None and v.coverage >= target:
            return k + 1
    return None


def plot_curves(views: Sequence[ViewRecord], out_dir: Path) -> None:
    """``entropy.png`` and ``coverage.png``: mean per-vertex entropy and coverage against views (Fig. 5)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not views:
        return
    grasps = [v.grasp for v in views]
    for values, name, label, colour in (
        ([v.mean_entropy for v in views], ENTROPY_PLOT, "mean per-vertex entropy (nats)", "tab:red"),
        ([v.coverage for v in views], COVERAGE_PLOT, "coverage", "tab:blue"),
    ):
        fig, ax = plt.subplots(figsize=(5, 3.2), dpi=110)
        plot_view_curve(ax, values, grasps, label, colour)
        fig.tight_layout()
        fig.savefig(out_dir / name)
        plt.close(fig)


def write_run(
    out_dir: str | Path,
    state: ScanState,
    joint_names: Sequence[str],
    *,
    mesh: ConfidenceMesh | None = None,
    metrics: dict | None = None,
    seconds: float = 0.0,
    plots: bool = False,
    split: bool | None = None,
    parts: ModelComponents | None = None,
) -> None:
    """Write (or update) ``out_dir`` from ``state``: the history, the summary, the newest view's mesh
    (``mesh``, also as ``mesh.ply``; an empty mesh too), with ``split`` (default: ``plots``, the final write)
    its object part (``object_mesh.ply``, split at the state's voxel size: seconds for a realistic scan's
    hundreds of strays, so not at every view's checkpoint) and, with ``plots``, the curves. Not the scan
    state (module docstring). Without a ``mesh`` the summary keeps the stray figures it held (those of the
    ``mesh.ply`` already there); a new mesh that is not split removes a stale ``object_mesh.ply``. ``parts``:
    the split of ``mesh`` the caller has made already (written as it is, not split again)."""
    out = Path(out_dir)
    (out / MESHES_DIR).mkdir(parents=True, exist_ok=True)
    components = _previous_components(out)
    if mesh is not None:
        if state.views:
            mesh.save_ply(out / view_mesh_name(state.views[-1].index))
        mesh.save_ply(out / MESH)
        if plots if split is None else split:
            voxel = None if state.volume is None else float(state.volume.voxel_size)
            components = _write_object_mesh(out, mesh, voxel, parts)
        else:
            (out / OBJECT_MESH).unlink(missing_ok=True)
            components = None
    _write_json(out / HISTORY, history_document(state, joint_names))
    _write_json(out / SUMMARY, summary_document(state, metrics, seconds, components))
    if plots:
        plot_curves(state.views, out)


def _write_object_mesh(
    out: Path, mesh: ConfidenceMesh, voxel_size: float | None, parts: ModelComponents | None = None
) -> dict | None:
    """Write ``object_mesh.ply`` (the object part of ``mesh``: ``parts``, or split here) and return the stray
    figures; without a voxel size (no volume yet) only an empty mesh can be split (at any voxel), so otherwise
    nothing is written."""
    if parts is None and voxel_size is None and not mesh.is_empty:
        (out / OBJECT_MESH).unlink(missing_ok=True)
        return None
    if parts is None:
        parts = split_components(mesh, 1.0 if voxel_size is None else voxel_size)
    parts.object_mesh.save_ply(out / OBJECT_MESH)
    return parts.summary()


def _previous_components(out: Path) -> dict | None:
    """The stray figures of the summary already in ``out`` (None if there is none or it cannot be read)."""
    try:
        old = json.loads((out / SUMMARY).read_text())
    except (OSError, ValueError):
        return None
    return {k: old.get(k) for k in STRAY_KEYS} if isinstance(old, dict) else None


def write_fused_run(
    out_dir: str | Path,
    mesh: ConfidenceMesh,
    volume: Volume,
    *,
    name: str,
    source: str,
    layout: str,
    frames: int,
    seconds: float,
    timings: dict[str, float],
) -> None:
    """Write the run directory of a fused sequence (module docstring): ``mesh.ply``, ``history.json`` and
    ``summary.json``. ``volume``: the fused volume (its box and voxel size are recorded); ``source`` the
    sequence's directory, ``layout`` its kind (``nbvjax.recording.Recording.layout``), ``frames`` how many
    were fused; ``timings`` seconds by ``TIMING_KEYS`` (the others are written as 0)."""
    out = Path(out_dir)
    (out / MESHES_DIR).mkdir(parents=True, exist_ok=True)
    mesh.save_ply(out / MESH)
    stop = f"fused {frames} frames of {source}"
    history = dict(
        version=HISTORY_VERSION,
        kind="fused",
        object=name,
        source=source,
        layout=layout,
        frames=int(frames),
        joint_names=[],
        urdf=None,
        volume=volume_document(volume),
        grasps=[],
        views=[],
        stop_reason=stop,
    )
    _write_json(out / HISTORY, history)
    no_figure = ("coverage", "fscore_2mm", "fscore_5mm", "chamfer_mm", "precision_2mm", "recall_2mm", "truth_visible")
    summary = dict(
        kind="fused",
        object=name,
        source=source,
        gain=None,
        seed=None,
        **dict.fromkeys(no_figure),
        mean_entropy=mean_entropy(mesh),
        vertices=len(mesh.vertices),
        faces=len(mesh.faces),
        frames=int(frames),
        voxel_size=float(volume.voxel_size),
        views=0,
        grasps=0,
        seconds=float(seconds),
        timings={k: float(timings.get(k, 0.0)) for k in TIMING_KEYS},
        complete=None,
        stop_reason=stop,
    )
    _write_json(out / SUMMARY, summary)
