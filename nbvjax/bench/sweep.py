"""A sweep: every object × strategy × seed × rig, one run each, executed on Ray or a process pool, resumable.

:class:`SweepSpec` says what to run (from a TOML file, :meth:`SweepSpec.from_toml`, or the command line);
:func:`run_sweep` runs what is not finished yet and appends one JSON line per finished run to
``<out>/runs.jsonl`` (each line written whole with one ``write`` and fsynced, so a killed sweep leaves at
most a partial last line, which :func:`load_rows` ignores and a resumed sweep cuts off). On start the runs
whose rows are already in ``runs.jsonl`` (same id, same rig options) are skipped, so a sweep killed and
resumed ends with the same rows as an uninterrupted one (up to ``runner.WALL_CLOCK_FIELDS``).

Objects are mesh paths, procedural names (``box``, ``pill_bottle``, ``bottle``, ``mug``) or YCB names
(``003_cracker_box``: ``<ycb dir>/<name>/nontextured.stl``, the ycb dir being ``NBVJAX_YCB_DIR`` or
``../shared/data/ycb`` beside the repository); ``ycb`` stands for every YCB object there. Strategies are
``nbvjax.strategies.STRATEGIES``; ``all`` stands for all of them (the alias ``unknown_area`` of
``planetarium`` left out).

Execution (``backend``): ``ray`` (one remote task per run; ``address`` joins an existing cluster, else a
local Ray with ``workers`` CPUs is started and shut down), ``process`` (a ``ProcessPoolExecutor`` of
``workers`` spawned processes), ``inline`` (in this process, for tests and debugging) or ``auto`` (Ray if it
is importable, else processes). Each worker gets ``runner.worker_env(workers)``: ``cpus // workers`` BLAS /
OpenMP threads and, at one thread each, XLA's CPU client without its Eigen pool (on a 2-core machine with 2
workers, one core each). A run that raises is reported (stderr) and left unfinished, so the next
``run_sweep`` retries it; :class:`SweepError` lists them at the end.
"""

from __future__ import annotations

import contextlib
import json
import os
import sys
import tomllib
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from nbvjax.bench.objects import ycb_dir, ycb_mesh, ycb_names
from nbvjax.bench.runner import RIGS, RunKey, run_one, worker_env
from nbvjax.report import json_safe
from nbvjax.strategies import STRATEGIES, STRATEGY_ALIASES

__all__ = [
    "BACKENDS",
    "RUNS_FILE",
    "SpecError",
    "SweepError",
    "SweepSpec",
    "all_strategies",
    "load_rows",
    "run_sweep",
    "split_list",
    "ycb_dir",
    "ycb_mesh",
    "ycb_names",
]

RUNS_FILE = "runs.jsonl"
BACKENDS = ("auto", "ray", "process", "inline")


class SpecError(ValueError):
    """A bad sweep specification; ``field`` names the setting (``objects``, ``strategies``, ...)."""

    def __init__(self, field: str, message: str):
        super().__init__(f"{field}: {message}")
        self.field = field
        self.message = message


class SweepError(RuntimeError):
    """Some runs raised; ``failures`` maps their ids to the error text. The others' rows are saved."""

    def __init__(self, failures: dict[str, str]):
        super().__init__(f"{len(failures)} run(s) failed: " + "; ".join(f"{k}: {v}" for k, v in failures.items()))
        self.failures = failures


def all_strategies() -> tuple[str, ...]:
    """Every strategy name (``nbvjax.strategies.STRATEGIES``)."""
    return tuple(STRATEGIES)


def split_list(values: Iterable[Any] | str | None) -> list[str]:
    """Flatten repeated and comma-separated values: ``["a,b", "c"]`` -> ``["a", "b", "c"]``."""
    if values is None:
        return []
    if isinstance(values, str):
        values = [values]
    return [part.strip() for v in values for part in str(v).split(",") if part.strip()]


def _unique(values: Iterable) -> tuple:
    return tuple(dict.fromkeys(values))


def _check_object(name: str) -> None:
    from nbvjax.sim.objects import PROCEDURAL

    if Path(name).is_file() or name in PROCEDURAL or ycb_mesh(name) is not None:
        return
    where = f"YCB objects in {ycb_dir()}: {', '.join(ycb_names()) or 'none found'}"
    raise SpecError(
        "objects", f"{name!r} is not a mesh file, a built-in object ({', '.join(sorted(PROCEDURAL))}) or {where}"
    )


def _expand_objects(objects: Iterable[str]) -> tuple[str, ...]:
    out: list[str] = []
    for name in objects:
        if name == "ycb":
            found = ycb_names()
            if not found:
                raise SpecError("objects", f"'ycb' names the YCB objects, but none are in {ycb_dir()}")
            out.extend(found)
        else:
            out.append(name)
    return _unique(out)


def _expand_strategies(strategies: Iterable[str]) -> tuple[str, ...]:
    known = all_strategies()
    out: list[str] = []
    for name in strategies:
        if name == "all":
            out.extend(s for s in known if s not in STRATEGY_ALIASES)
        elif name in known:
            out.append(name)
        else:
            raise SpecError("strategies", f"unknown strategy {name!r}; choose from {', '.join(known)} or all")
    return _unique(out)


def _check_seeds(seeds: Iterable[Any]) -> tuple[int, ...]:
    out = []
    for s in seeds:
        try:
            value = int(s)
        except (TypeError, ValueError):
            raise SpecError("seeds", f"seeds are integers, got {s!r}") from None
        if isinstance(s, bool) or isinstance(s, float) or value < 0:
            raise SpecError("seeds", f"seeds are non-negative integers, got {s!r}")
        out.append(value)
    return _unique(out)


@dataclass(frozen=True)
class SweepSpec:
    """What a sweep runs: the product ``objects`` × ``strategies`` × ``seeds`` × ``rigs``.

    ``options`` maps a rig name to its settings (``free``: ``FreeCameraConfig`` fields; ``wam``:
    ``ScanConfig`` fields; ``views`` is ``max_views`` on both), ``out`` the sweep directory. The lists are
    normalised on construction (``ycb`` and ``all`` expanded, duplicates dropped) and validated:
    :class:`SpecError` (a ValueError naming the setting) for an empty list, a missing object, an unknown
    strategy or rig, a negative seed or options of a rig not registered."""

    objects: tuple[str, ...]
    strategies: tuple[str, ...]
    seeds: tuple[int, ...]
    rigs: tuple[str, ...] = ("free",)
    options: dict[str, dict[str, Any]] = field(default_factory=dict)
    out: Path = Path("bench")

    def __post_init__(self) -> None:
        for name in ("objects", "strategies", "seeds", "rigs"):
            value = getattr(self, name)
            if isinstance(value, (str, int)) or not list(value):
                raise SpecError(name, f"a non-empty list is needed, got {value!r}")
        set_ = lambda name, value: object.__setattr__(self, name, value)
        set_("objects", _expand_objects(str(o) for o in self.objects))
        for name in self.objects:
            _check_object(name)
        set_("strategies", _expand_strategies(str(s) for s in self.strategies))
        set_("seeds", _check_seeds(self.seeds))
        set_("rigs", _unique(str(r) for r in self.rigs))
        for rig in set(self.rigs) | set(self.options):
            if rig not in RIGS:
                where = "rigs" if rig in self.rigs else "options"
                raise SpecError(where, f"unknown rig {rig!r}; choose from {', '.join(sorted(RIGS))}")
        for rig, opts in self.options.items():
            if not isinstance(opts, dict):
                raise SpecError("options", f"options.{rig} must be a table of settings, got {opts!r}")
        set_("options", {rig: dict(self.options.get(rig, {})) for rig in sorted(set(self.rigs) | set(self.options))})
        set_("out", Path(self.out))

    def keys(self) -> list[RunKey]:
        """Every run, in the order objects, strategies, seeds, rigs (the last varying fastest)."""
        return [
            RunKey(o, s, seed, rig)
            for o in self.objects
            for s in self.strategies
            for seed in self.seeds
            for rig in self.rigs
        ]

    def rig_options(self, rig: str) -> dict[str, Any]:
        """The settings of ``rig`` (empty when none were given)."""
        return dict(self.options.get(rig, {}))

    def to_json(self) -> dict[str, Any]:
        """The spec as a JSON object (what ``<out>/sweep.json`` holds)."""
        return dict(
            objects=list(self.objects),
            strategies=list(self.strategies),
            seeds=list(self.seeds),
            rigs=list(self.rigs),
            options=self.options,
            out=str(self.out),
        )

    @classmethod
    def from_toml(cls, path: str | Path, **overrides: Any) -> SweepSpec:
        """A spec from a TOML file with keys ``objects``, ``strategies``, ``seeds``, ``rigs`` (lists),
        ``out`` (a path, relative to the working directory), ``views`` (every rig's ``max_views``) and
        ``[options.<rig>]`` tables. ``overrides`` (not None) replace the file's keys. SpecError (field
        ``config``) for a missing or unparsable file or an unknown key."""
        try:
            data = tomllib.loads(Path(path).read_text())
        except (OSError, tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
            raise SpecError("config", f"cannot read {str(path)!r}: {e}") from None
        unknown = sorted(set(data) - {"objects", "strategies", "seeds", "rigs", "out", "views", "options"})
        if unknown:
            raise SpecError("config", f"{str(path)!r}: unknown keys {unknown}")
        data.update({k: v for k, v in overrides.items() if v is not None})
        return cls.build(**data)

    @classmethod
    def build(
        cls,
        *,
        objects: Iterable[Any] | str | None = None,
        strategies: Iterable[Any] | str | None = None,
        seeds: Iterable[Any] | str | None = None,
        rigs: Iterable[Any] | str | None = None,
        views: int | None = None,
        options: dict[str, dict[str, Any]] | None = None,
        out: str | Path | None = None,
    ) -> SweepSpec:
        """A spec from loose values (the command line's: comma lists allowed); ``views`` sets every rig's
        ``max_views``; ``rigs`` defaults to ``free``."""
        if out is None:
            raise SpecError("out", "the sweep directory is needed")
        rig_list = split_list(rigs) or ["free"]
        opts = {rig: dict(o) for rig, o in (options or {}).items()}
        if views is not None:
            if isinstance(views, bool) or not isinstance(views, int) or views < 1:
                raise SpecError("views", f"a positive integer is needed, got {views!r}")
            for rig in rig_list:
                opts.setdefault(rig, {})["max_views"] = views
        return cls(
            objects=tuple(split_list(objects)),
            strategies=tuple(split_list(strategies)),
            seeds=_check_seeds(split_list(seeds)),
            rigs=tuple(rig_list),
            options=opts,
            out=Path(out),
        )


def load_rows(path: str | Path) -> list[dict[str, Any]]:
    """The rows of a ``runs.jsonl`` (empty if it does not exist). A trailing line without its newline (a
    write cut short) is ignored, and so, with a warning, is any line that is not a JSON object."""
    path = Path(path)
    if not path.is_file():
        return []
    data = path.read_bytes()
    complete = data[: data.rfind(b"\n") + 1]
    rows = []
    for number, line in enumerate(complete.splitlines(), 1):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except ValueError:
            row = None
        if not isinstance(row, dict) or "id" not in row:
            print(f"nbvjax bench: {path}:{number}: not a run row, ignored", file=sys.stderr)
            continue
        rows.append(row)
    return rows


class _RunsFile:
    """``runs.jsonl`` opened for appending whole lines, each fsynced; a partial last line is cut off."""

    def __init__(self, path: Path):
        path.parent.mkdir(parents=True, exist_ok=True)
        self.fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_APPEND, 0o644)
        data = path.read_bytes()
        if data and not data.endswith(b"\n"):
            os.ftruncate(self.fd, data.rfind(b"\n") + 1)

    def append(self, row: dict[str, Any]) -> None:
        line = (json.dumps(json_safe(row), allow_nan=False) + "\n").encode()
        written = os.write(self.fd, line)  # one write: O_APPEND puts the whole line at the end
        while written < len(line):  # only if the disk is full or the like
            written += os.write(self.fd, line[written:])
        os.fsync(self.fd)

    def close(self) -> None:
        os.close(self.fd)


def _same_options(row: dict[str, Any], options: dict[str, Any]) -> bool:
    return json.dumps(row.get("options", {}), sort_keys=True) == json.dumps(json_safe(options), sort_keys=True)


@contextlib.contextmanager
def _environment(env: dict[str, str]) -> Iterator[None]:
    """``os.environ`` with ``env`` added while the block runs (spawned workers inherit it)."""
    saved = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _choose_backend(backend: str, address: str | None) -> str:
    if backend not in BACKENDS:
        raise SpecError("backend", f"one of {', '.join(BACKENDS)}, got {backend!r}")
    try:
        import ray  # noqa: F401  # pyright: ignore[reportMissingImports]

        has_ray = True
    except ImportError:
        has_ray = False
    if address is not None and (backend not in ("auto", "ray") or not has_ray):
        why = "Ray is not installed (pip install 'nbvjax[ray]')" if not has_ray else f"backend is {backend!r}"
        raise SpecError("address", f"joining a Ray cluster needs Ray, but {why}")
    if backend == "ray" and not has_ray:
        raise SpecError("backend", "ray: Ray is not installed (pip install 'nbvjax[ray]')")
    if backend == "auto":
        return "ray" if has_ray else "process"
    return backend


def _run_inline(jobs, on_row, on_error, workers, address) -> None:
    for key, options in jobs:
        try:
            row = run_one(key, options)
        except Exception as e:
            on_error(key, e)
        else:
            on_row(row)


POOL_RESTARTS = 3
"""A process pool whose worker dies (a crash in native code breaks the whole pool) is started again this
many times for the runs it had not finished; after that they are reported as failed (and retried by the
next ``nbvjax bench`` of the same sweep)."""


def _run_pool(jobs, on_row, on_error, workers: int, last: bool) -> list:
    """Run ``jobs`` on one spawn pool; the jobs lost to a broken pool are returned (unless ``last``)."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from concurrent.futures.process import BrokenProcessPool

    lost = []
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"))
    try:
        futures = {pool.submit(run_one, key, options): (key, options) for key, options in jobs}
        for future in as_completed(futures):
            try:
                row = future.result()
            except BrokenProcessPool as e:
                if last:
                    on_error(futures[future][0], e)
                else:
                    lost.append(futures[future])
            except Exception as e:
                on_error(futures[future][0], e)
            else:
                on_row(row)
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
    return lost


def _run_processes(jobs, on_row, on_error, workers, address) -> None:
    pending = list(jobs)
    with _environment(worker_env(workers)):
        for attempt in range(POOL_RESTARTS + 1):
            pending = _run_pool(pending, on_row, on_error, workers, last=attempt == POOL_RESTARTS)
            if not pending:
                return
            print(f"nbvjax bench: a worker died; {len(pending)} run(s) go to a new pool", file=sys.stderr)


def _run_ray(jobs, on_row, on_error, workers, address) -> None:
    import ray  # pyright: ignore[reportMissingImports]

    started = not ray.is_initialized()
    if started and address is not None:
        ray.init(address=address)
    elif started:
        env = worker_env(workers)
        env.update({k: os.environ[k] for k in ("NBVJAX_BENCH_RIGS", "PYTHONPATH", "NBVJAX_YCB_DIR") if k in os.environ})
        ray.init(num_cpus=workers, include_dashboard=False, runtime_env={"env_vars": env})
    try:
        task = ray.remote(num_cpus=1)(run_one)
        refs = {task.remote(key, options): key for key, options in jobs}
        pending = list(refs)
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            try:
                row = ray.get(done[0])
            except Exception as e:
                on_error(refs[done[0]], e)
            else:
                on_row(row)
    finally:
        if started:
            ray.shutdown()


_EXECUTORS = {"inline": _run_inline, "process": _run_processes, "ray": _run_ray}


def run_sweep(
    spec: SweepSpec, *, workers: int = 2, address: str | None = None, backend: str = "auto", progress: bool = True
) -> list[dict[str, Any]]:
    """Run every run of ``spec`` not yet in ``<out>/runs.jsonl`` and return the rows of all of them, in
    ``spec.keys()`` order (module docstring: backends, resuming, worker threads). Each row gets
    ``options`` (its rig's settings: a row counts as finished only for the same settings). Raises
    :class:`SpecError` for a bad backend or address and :class:`SweepError` after the sweep if runs failed."""
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise SpecError("workers", f"a positive integer is needed, got {workers!r}")
    execute = _EXECUTORS[_choose_backend(backend, address)]
    out = Path(spec.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "sweep.json").write_text(json.dumps(spec.to_json(), indent=1) + "\n")
    keys = spec.keys()
    wanted = {k.id: k for k in keys}
    finished = {}
    for row in load_rows(out / RUNS_FILE):
        if row["id"] in wanted and _same_options(row, spec.rig_options(wanted[row["id"]].rig)):
            finished.setdefault(row["id"], row)
    todo = [(k, spec.rig_options(k.rig)) for k in keys if k.id not in finished]
    failures: dict[str, str] = {}
    runs = _RunsFile(out / RUNS_FILE)
    bar = _progress(progress, len(keys), len(finished))

    def on_row(row: dict[str, Any]) -> None:
        row = dict(row, options=json_safe(spec.rig_options(row["rig"])))
        runs.append(row)
        finished[row["id"]] = json_safe(row)
        if bar is not None:
            bar.update(1)

    def on_error(key: RunKey, error: BaseException) -> None:
        failures[key.id] = f"{type(error).__name__}: {error}"
        print(f"nbvjax bench: run {key.id} failed: {failures[key.id]}", file=sys.stderr)

    try:
        if todo:
            execute(todo, on_row, on_error, workers, address)
    finally:
        runs.close()
        if bar is not None:
            bar.close()
    if failures:
        raise SweepError(failures)
    return [finished[k.id] for k in keys]


def _progress(on: bool, total: int, initial: int):
    if not on:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=total, initial=initial, unit="run", desc="bench")
