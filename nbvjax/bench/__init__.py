"""The next-best-view benchmark: sweeps of objects × strategies × seeds × rigs, their rows and report.

``sweep`` (:class:`SweepSpec`, :func:`run_sweep`: Ray or a process pool, resumable ``runs.jsonl``),
``runner`` (:class:`RunKey`, :func:`run_one`, the rig registry :data:`RIGS`: ``free`` and ``wam``; the row
schema is in its docstring), ``report`` (:func:`write_report`: AUC, paired statistics, ``report.md``,
plots) and ``free_camera`` (the free-camera rig: :class:`FreeCameraConfig`, :func:`run_free_camera`,
loaded on first use). ``nbvjax bench`` is the command line.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from nbvjax.bench.report import write_report
from nbvjax.bench.runner import RIGS, RunKey, run_one
from nbvjax.bench.sweep import SpecError, SweepError, SweepSpec, load_rows, run_sweep

if TYPE_CHECKING:
    from nbvjax.bench.free_camera import FreeCameraConfig, FreeCameraResult, run_free_camera

__all__ = [
    "RIGS",
    "FreeCameraConfig",
    "FreeCameraResult",
    "RunKey",
    "SpecError",
    "SweepError",
    "SweepSpec",
    "load_rows",
    "run_free_camera",
    "run_one",
    "run_sweep",
    "write_report",
]

_LAZY = ("FreeCameraConfig", "FreeCameraResult", "run_free_camera")


def __getattr__(name: str) -> Any:
    """``FreeCameraConfig``, ``FreeCameraResult`` and ``run_free_camera`` from ``nbvjax.bench.free_camera``,
    imported on first access."""
    if name in _LAZY:
        from nbvjax.bench import free_camera

        return getattr(free_camera, name)
    raise AttributeError(f"module 'nbvjax.bench' has no attribute {name!r}")
