"""One run of a sweep: :class:`RunKey` names it, :func:`run_one` executes it on its rig and returns its row.

A *row* is one JSON object per run, the same schema on every rig:

- ``id`` (``RunKey.id``), ``object``, ``strategy``, ``seed``, ``rig``, ``views`` (views taken);
- per view (lists of length ``views``, in view order): ``coverage`` (0..1, None where not measured),
  ``fscore_2mm``, ``fscore_5mm`` (None where only the final model is scored), ``mean_entropy`` (nats),
  ``motion_cost`` (cumulative, in the rig's unit: radians of camera rotation on the free rig, seconds of
  arm motion on the WAM), ``path_length`` (cumulative metres the camera moved), ``decision_s`` (seconds
  choosing that view), ``directions`` (the optical axis, object frame);
- ``final``: ``coverage``, ``fscore_2mm``, ``fscore_5mm`` (and ``chamfer_mm`` where known) of the last model;
- ``wall_s`` (seconds for the whole run), ``config`` (the rig's settings), and rig-specific extras
  (WAM: ``grasps``, ``view_grasps``, ``stop_reason``, ``motion_unit``); ``error`` where the run could not go
  on (a :class:`nbvjax.scan.ScanError`), with whatever is known.

Rigs live in :data:`RIGS` (name -> ``fn(key, options) -> row``): ``free`` (``nbvjax.bench.free_camera``)
and ``wam`` (the in-hand loop, ``nbvjax.scan.run_scan``). More can be registered in code
(``RIGS["mine"] = fn``, in-process backends only) or, for every process of a sweep (worker processes and a
``nbvjax bench`` started as a subprocess), through the environment:
``NBVJAX_BENCH_RIGS="name=module:function[,name2=module2:function2]"`` (the tests register a fast fake rig
this way). The wall-clock fields (:data:`WALL_CLOCK_FIELDS`) are the only ones that differ between two
executions of the same run.
"""

from __future__ import annotations

import dataclasses
import functools
import importlib
import itertools
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from nbvjax.bench.objects import object_spec
from nbvjax.compile_cache import enable_compilation_cache

__all__ = [
    "RIGS",
    "RIGS_ENV",
    "WALL_CLOCK_FIELDS",
    "RunKey",
    "rig_from_env",
    "rig_options",
    "run_one",
    "run_wam",
    "worker_env",
]

RIGS_ENV = "NBVJAX_BENCH_RIGS"
"""Environment variable registering extra rigs: ``name=module:function`` entries separated by commas."""
WALL_CLOCK_FIELDS = ("wall_s", "decision_s")
"""Row fields that measure time and so differ between two executions of the same run."""


@dataclass(frozen=True)
class RunKey:
    """One run of a sweep: an object (YCB name, procedural name or mesh path, as the sweep names it),
    a strategy, a seed and a rig. ``id`` is its stable string form (the key of ``runs.jsonl``)."""

    object: str
    strategy: str
    seed: int
    rig: str

    @property
    def id(self) -> str:
        """``rig|object|strategy|seed``: the same for the same run in every process and session."""
        return f"{self.rig}|{self.object}|{self.strategy}|{int(self.seed)}"

    @classmethod
    def from_id(cls, run_id: str) -> RunKey:
        """Inverse of :attr:`id` (ValueError for a malformed id)."""
        parts = run_id.split("|")
        if len(parts) != 4:
            raise ValueError(f"a run id is rig|object|strategy|seed, got {run_id!r}")
        rig, obj, strategy, seed = parts
        return cls(obj, strategy, int(seed), rig)


def _load_callable(spec: str) -> Callable:
    """The function ``module:function`` names (ValueError when it cannot be imported)."""
    module, _, name = spec.partition(":")
    if not module or not name:
        raise ValueError(f"{RIGS_ENV}: expected name=module:function, got {spec!r}")
    try:
        return getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError) as e:
        raise ValueError(f"{RIGS_ENV}: cannot load {spec!r}: {e}") from e


def rig_from_env(env: str | None = None) -> dict[str, Callable]:
    """The rigs ``NBVJAX_BENCH_RIGS`` (or ``env``) registers, each loaded when first called."""
    text = os.environ.get(RIGS_ENV, "") if env is None else env
    rigs: dict[str, Callable] = {}
    for entry in filter(None, (e.strip() for e in text.split(","))):
        name, sep, target = entry.partition("=")
        if not sep:
            raise ValueError(f"{RIGS_ENV}: expected name=module:function, got {entry!r}")

        rigs[name.strip()] = functools.partial(_call_target, target.strip())
    return rigs


def _call_target(target: str, key: RunKey, options: dict[str, Any]) -> dict[str, Any]:
    """Call the rig function ``target`` (``module:function``), importing it on the way."""
    return _load_callable(target)(key, options)


def worker_env(workers: int, cpus: int | None = None) -> dict[str, str]:
    """Environment for one of ``workers`` processes sharing ``cpus`` cores (default: all of this machine's):
    BLAS/OpenMP pools of ``cpus // workers`` threads and, when that is one, XLA's CPU client without its
    Eigen thread pool, so that two workers on two cores do not each spin up a pool per core. Variables the
    caller already set are kept (only the missing ones are returned)."""
    cpus = (os.cpu_count() or 1) if cpus is None else cpus
    threads = max(1, cpus // max(1, workers))
    env = {k: str(threads) for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")}
    if threads == 1:
        env["XLA_FLAGS"] = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
    return {k: v for k, v in env.items() if k not in os.environ}


def rig_options(options: dict[str, Any], config_type: type, rig: str) -> dict[str, Any]:
    """A rig's options as fields of its settings dataclass ``config_type`` (``views`` = ``max_views``);
    ValueError naming ``options.<rig>`` for a field the dataclass does not have."""
    opts = dict(options)
    if "views" in opts:
        opts["max_views"] = opts.pop("views")
    unknown = sorted(set(opts) - {f.name for f in dataclasses.fields(config_type)})
    if unknown:
        raise ValueError(f"options.{rig}: unknown {config_type.__name__} fields {unknown}")
    return opts


def _wam_config(key: RunKey, options: dict[str, Any]):
    """The ``ScanConfig`` of a WAM run: ``options`` are ScanConfig fields (``views`` = ``max_views``,
    ``realism`` "ideal" or "realistic"); per-view evaluation is on."""
    from nbvjax.scan import ScanConfig
    from nbvjax.sim.realism import Realism

    opts = rig_options(options, ScanConfig, "wam")
    if isinstance(opts.get("realism"), str):
        presets = {"ideal": Realism.ideal, "realistic": Realism.realistic}
        if opts["realism"] not in presets:
            raise ValueError(f"options.wam: realism must be one of {sorted(presets)}, got {opts['realism']!r}")
        opts["realism"] = presets[opts["realism"]]()
    for name in ("ranges", "object_xy"):
        if name in opts:
            opts[name] = tuple(opts[name])
    opts.setdefault("evaluate_views", True)
    return ScanConfig(gain=key.strategy, seed=int(key.seed), **opts)


def _wam_views(views) -> dict[str, Any]:
    """The per-view lists of a WAM row from the scan's ``ViewRecord`` history."""
    import numpy as np

    positions = [np.asarray(v.T_obj_cam)[:3, 3] for v in views]
    steps = [0.0] + [float(np.linalg.norm(b - a)) for a, b in itertools.pairwise(positions)]
    decided, before = [], 0.0
    for v in views:
        spent = v.timings.get("planning", 0.0) + v.timings.get("ik", 0.0)
        decided.append(spent - before)
        before = spent
    return dict(
        views=len(views),
        coverage=[v.coverage for v in views],
        fscore_2mm=[None] * len(views),
        fscore_5mm=[None] * len(views),
        mean_entropy=[None if not math.isfinite(v.mean_entropy) else v.mean_entropy for v in views],
        motion_cost=list(itertools.accumulate(float(v.trajectory_time) for v in views)),
        path_length=list(itertools.accumulate(steps)),
        decision_s=decided,
        directions=[np.asarray(v.direction).tolist() for v in views],
        view_grasps=[v.grasp for v in views],
    )


def run_wam(key: RunKey, options: dict[str, Any]) -> dict[str, Any]:
    """A WAM in-hand run (``nbvjax.scan.run_scan``, coverage evaluated after every view) as a row.

    ``motion_cost`` is the cumulative ``ViewRecord.trajectory_time`` (seconds the arm moved to reach each
    view, ``motion_unit`` "s"), not the planner's cost term; ``path_length`` sums the straight-line
    distances between successive camera positions in the object frame (m); ``decision_s`` is each view's
    planning + IK seconds. F-scores are measured on the final model only (``final``; the per-view lists hold
    None). A :class:`ScanError` gives a row with ``error`` (the run counts as done; it is deterministic)."""
    import jax

    from nbvjax.scan import ScanError, run_scan

    config = _wam_config(key, options)
    enable_compilation_cache()
    start = time.perf_counter()
    row: dict[str, Any] = dict(object=key.object, strategy=key.strategy, seed=int(key.seed), rig="wam")
    try:
        result = run_scan(object_spec(key.object), config, progress=False)
    except ScanError as e:
        row.update(views=0, error=str(e), final={}, wall_s=time.perf_counter() - start, config=config.to_json())
        return row
    finally:
        jax.clear_caches()  # each scan compiles its own shapes; kept, they exhaust the memory mappings
    st, m = result.state, result.metrics
    row.update(_wam_views(st.views))
    row.update(
        final={k: m.get(k) for k in ("coverage", "fscore_2mm", "fscore_5mm", "chamfer_mm")},
        grasps=len(st.grasps),
        stop_reason=st.stop_reason,
        motion_unit="s",
        wall_s=time.perf_counter() - start,
        config=config.to_json(),
    )
    for k in ("coverage", "fscore_2mm", "fscore_5mm"):
        if row[k] and row[k][-1] is None:
            row[k][-1] = m.get(k)  # the last view's model is the final one
    return row


def run_free(key: RunKey, options: dict[str, Any]) -> dict[str, Any]:
    """A free-camera run (``nbvjax.bench.free_camera.run_free_camera``): ``options`` are
    ``FreeCameraConfig`` fields (``views`` = ``max_views``); the row adds ``final`` (the last view's)
    and ``motion_unit`` "rad"."""
    from nbvjax.bench.free_camera import FreeCameraConfig, run_free_camera

    opts = rig_options(options, FreeCameraConfig, "free")
    settings: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v for k, v in opts.items()}
    config = FreeCameraConfig(**settings)
    enable_compilation_cache()
    result = run_free_camera(object_spec(key.object), key.strategy, seed=int(key.seed), config=config)
    row = dict(result.to_json())
    row.update(object=key.object, strategy=key.strategy, seed=int(key.seed), rig="free")
    row.setdefault("motion_unit", "rad")
    row.setdefault("final", {k: (row.get(k) or [None])[-1] for k in ("coverage", "fscore_2mm", "fscore_5mm")})
    return row


RIGS: dict[str, Callable[[RunKey, dict[str, Any]], dict[str, Any]]] = {"free": run_free, "wam": run_wam}
"""Rig name -> ``fn(key, options) -> row``; ``NBVJAX_BENCH_RIGS`` adds more at import (module docstring)."""
RIGS.update(rig_from_env())


def run_one(key: RunKey, options: dict[str, Any]) -> dict[str, Any]:
    """Execute one run on ``RIGS[key.rig]`` with that rig's ``options``; the row gets ``id`` and the key's
    fields (and ``wall_s`` if the rig gave none). KeyError for an unknown rig."""
    if key.rig not in RIGS:
        raise KeyError(f"unknown rig {key.rig!r}; registered: {sorted(RIGS)}")
    start = time.perf_counter()
    row = dict(RIGS[key.rig](key, dict(options)))
    row.update(id=key.id, object=key.object, strategy=key.strategy, seed=int(key.seed), rig=key.rig)
    row.setdefault("wall_s", time.perf_counter() - start)
    return row
