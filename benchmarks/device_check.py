"""GPU against CPU: the same nbvjax computations on both devices must agree within stated tolerances.

Checks (each computed once on the CPU and once on the accelerator, from the same inputs):

* ``gains``: eq. (9) view quality (``nbvjax.gain.view_gains``, all five criteria) of a batch of Fibonacci views
  at 80x60 rays, on the volume and hand of ``benchmarks/gain.py`` (``build_scene``);
* ``tsdf``: fusion of a few frames (``nbvjax.integrate_frames``) of the sphere in a room of ``benchmarks/tsdf.py``
  (``sphere_in_room_frames``) into a 128^3 grid of 2 mm voxels;
* ``ik``: batched IK (``nbvjax.kinematics.solve_ik``) of the WAM's reachable targets of ``benchmarks/ik.py``
  (``_problem``);
* ``scan``: a short simulated scan (``nbvjax.scan.run_scan``: the pill bottle, one grasp, two views): coverage,
  F-score at 2 mm, views and grasps.

Sizes: 256 views, 8 frames, 512 IK targets (8 seeds each) and a two-view scan; ``--small`` (implied by
``--dry-run``) 64 views, 4 frames, 64 targets and a one-view scan.

The inputs are placed with ``jax.device_put`` and computed under ``jax.default_device``; for the scan, whose
planner shards its candidates over ``jax.devices()`` (the default backend's devices), the CPU reference runs in
a child process with ``JAX_PLATFORMS=cpu``. ``--dry-run`` takes the CPU as the "device" too, so that the whole
comparison runs on a machine without a GPU (every difference is then 0).

Tolerances (``CHECKS``). Bit equality is not expected: XLA on a GPU reduces float32 sums in another order (tree
reductions over thread blocks), contracts multiply-adds into FMAs and uses its own transcendental functions, so
results differ by a few float32 ulps, and a decision taken on a rounded value (the nearest pixel of a voxel's
projection, a ray's hit or incidence test, an IK attempt's stopping test) can come out the other way for the odd
element. So each figure is either a bulk one with a tight tolerance (medians, 99.9th percentiles) or the fraction
of elements whose discrete outcome differs, with a small allowance; a figure whose tolerance is ``None`` is
printed for information and not judged (a raw maximum that one flipped element sets). As a proxy for such
rounding differences, the CPU against itself with the translations of the camera poses and IK targets scaled by
1 + 4 x 2^-24 gave figures 40 to 10,000 times inside these tolerances (benchmarks/README.md, "GPU:
benchmarks/device.sh").

    python benchmarks/device_check.py             # CPU against the first GPU (jax.devices('gpu'))
    python benchmarks/device_check.py --dry-run   # CPU against the CPU: no GPU needed

Prints one line per figure (value, tolerance, PASS/FAIL) and, last, one JSON line; exits 1 if any figure fails.
``benchmarks/device.sh`` runs it before the benchmarks.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

HERE = Path(__file__).resolve().parent

# ---------------------------------------------------------------------------------------------------------
# Comparison (pure NumPy: no device needed)


@dataclass(frozen=True)
class Spec:
    """One figure of a check: the ``q`` quantile (1: the largest) of a difference between the two sides' ``key``.

    kinds: ``abs`` (|a - b|), ``rel`` (|a - b| / max(|a|, floor x max |a|), ``a`` the CPU's), ``row_abs`` (each
    row's largest |a - b|: a quantile over rows), ``mismatch`` (the fraction of elements that differ; boolean or
    integer arrays; ``q`` unused). ``mask``: a boolean key; only elements true on both sides count (not for
    ``mismatch``). ``tolerance``: the figure passes when <= it; None: printed, not judged.
    """

    name: str
    key: str
    kind: str
    tolerance: float | None
    q: float = 1.0
    floor: float = 1e-3
    mask: str | None = None


@dataclass(frozen=True)
class Figure:
    """One figure's value against its tolerance."""

    check: str
    name: str
    value: float
    tolerance: float | None

    @property
    def passed(self) -> bool:
        """Within tolerance (a NaN or infinite value fails; an unjudged figure passes)."""
        if self.tolerance is None:
            return True
        return bool(np.isfinite(self.value) and self.value <= self.tolerance)

    def line(self) -> str:
        verdict = "info" if self.tolerance is None else ("PASS" if self.passed else "FAIL")
        tol = "not judged" if self.tolerance is None else f"tolerance {self.tolerance:.3g}"
        return f"{self.check:6s} {self.name:28s} {self.value:12.4g}  ({tol})  {verdict}"

    def to_json(self) -> dict:
        return {"value": self.value, "tolerance": self.tolerance, "passed": self.passed}


def difference(spec: Spec, reference: Mapping[str, Any], device: Mapping[str, Any]) -> float:
    """The figure ``spec`` of two results (inf when the shapes differ; NaN when nothing is compared)."""
    a, b = np.asarray(reference[spec.key]), np.asarray(device[spec.key])
    if a.shape != b.shape:
        return float("inf")
    if spec.kind == "mismatch":
        return float(np.mean(a != b)) if a.size else 0.0
    if spec.kind not in ("abs", "rel", "row_abs"):
        raise ValueError(f"unknown kind {spec.kind!r}")
    a, b = a.astype(np.float64), b.astype(np.float64)
    err = np.abs(a - b)
    if spec.kind == "row_abs":
        a, err = np.max(np.abs(a.reshape(len(a), -1)), axis=1), np.max(err.reshape(len(err), -1), axis=1)
    keep = np.ones(a.shape, bool)
    if spec.mask is not None:
        keep = np.asarray(reference[spec.mask], bool) & np.asarray(device[spec.mask], bool)
    if not keep.any():
        return float("nan")
    err, a = err[keep], np.abs(a[keep])
    if spec.kind == "rel":
        err = err / np.maximum(a, spec.floor * max(float(a.max()), 1e-30))
    return float(np.quantile(err, spec.q))


def compare(check: str, reference: Mapping[str, Any], device: Mapping[str, Any]) -> list[Figure]:
    """Every figure of ``check`` (a key of ``CHECKS``) for the CPU's and the device's results."""
    return [Figure(check, s.name, difference(s, reference, device), s.tolerance) for s in CHECKS[check]]


# Why each tolerance is what it is: see the module docstring (float32 reductions in another order on a GPU, FMA
# contraction, and rounded decisions flipping for the odd element).
CHECKS: dict[str, tuple[Spec, ...]] = {
    # Per view, a sum over ~100-250 hitting rays: summation order moves it by ~1e-6 relative (measured between
    # 1 and 2 XLA threads here, benchmarks/README.md); a view where one ray's hit or criterion flips moves by
    # about one ray's share, so the largest per-view difference is allowed 2 %.
    "gains": (
        Spec("gain_median_rel", "gain", "rel", 1e-4, q=0.5),
        Spec("gain_max_rel", "gain", "rel", 2e-2),
        Spec("gain_max_abs", "gain", "abs", None),
    ),
    # The update is elementwise per voxel; only a voxel whose projection lies within rounding of a pixel
    # boundary, or whose distance lies within rounding of a carving/band threshold, may take another
    # measurement: at most 0.1 % of the voxels may change state, and 99.9 % of the observed voxels' signed
    # distances must agree within 1e-5 m (1/200 voxel) and weights within 1e-4 relative.
    "tsdf": (
        Spec("observed_mismatch", "observed", "mismatch", 1e-3),
        Spec("empty_mismatch", "empty", "mismatch", 1e-3),
        Spec("sdf_p999_abs_m", "sdf", "abs", 1e-5, q=0.999, mask="observed"),
        Spec("weight_p999_rel", "weight", "rel", 1e-4, q=0.999, mask="observed"),
        Spec("sdf_max_abs_m", "sdf", "abs", None, mask="observed"),
    ),
    # Levenberg-Marquardt is iterative: a rounding difference can end an attempt a step earlier or later, or,
    # rarely, let another seed win; 2 % of the targets may change success, and the median target solved on both
    # sides must have the same joints within 1e-3 rad.
    "ik": (
        Spec("success_mismatch", "success", "mismatch", 0.02),
        Spec("q_median_abs_rad", "q", "row_abs", 1e-3, q=0.5, mask="success"),
        Spec("q_max_abs_rad", "q", "row_abs", None, mask="success"),
    ),
    # The scan chains every stage, so small differences may pick another (equally good) view; the issue's
    # tolerance: coverage and F-score within +-0.005, and the same number of views and grasps.
    "scan": (
        Spec("coverage_abs", "coverage", "abs", 0.005),
        Spec("fscore_2mm_abs", "fscore_2mm", "abs", 0.005),
        Spec("views_diff", "views", "abs", 0.0),
        Spec("grasps_diff", "grasps", "abs", 0.0),
    ),
}

# ---------------------------------------------------------------------------------------------------------
# The computations (each returns NumPy arrays keyed as CHECKS reads them)


def _put(tree, device):
    """``tree`` with its array leaves on ``device`` (Python scalars, static fields of modules, stay as they are)."""
    import jax

    return jax.tree_util.tree_map(
        lambda x: jax.device_put(x, device) if isinstance(x, (np.ndarray, jax.Array)) else x, tree
    )


def _on(result, device):
    """``result`` as NumPy, after checking that every array of it was computed on ``device``."""
    import jax

    for leaf in jax.tree_util.tree_leaves(result):
        if isinstance(leaf, jax.Array) and leaf.devices() != {device}:
            raise RuntimeError(f"a result lies on {leaf.devices()}, not on {device}")
    return jax.tree_util.tree_map(np.asarray, result)


class Problems:
    """The inputs of every check, built once on the host (NumPy, or nbvjax modules holding arrays)."""

    def __init__(self, small: bool):
        self.small = small

    def gains(self):
        import jax
        from gain import build_scene

        from nbvjax import DepthSensor, look_at
        from nbvjax.gain import window_shape
        from nbvjax.raycast import surface_field
        from nbvjax.views import fibonacci_directions

        sensor = DepthSensor.primesense()
        with jax.default_device(jax.devices("cpu")[0]):
            vol, occ, _ = build_scene(sensor)
            sf = surface_field(vol, brick=4)
            poses = np.asarray(
                look_at(fibonacci_directions(64 if self.small else 256), 0.0, 0.7, sf.center).as_matrix()
            )
            window = window_shape(sf, poses, sensor.intrinsics, 8)  # the same static window on both sides
        return jax.device_get((vol, occ, poses)), sensor, window

    def tsdf(self):
        import jax
        from tsdf import sphere_in_room_frames

        from nbvjax import DepthSensor, Intrinsics, Volume

        intr = Intrinsics.primesense()
        depths, poses = sphere_in_room_frames(intr, 4 if self.small else 8)
        volume = Volume.create([-0.128] * 3, [0.128] * 3, 0.002, 0.008)
        return jax.device_get(volume), depths, poses.astype(np.float32), DepthSensor.primesense(intr)

    def ik(self):
        from ik import _problem

        robot, _, _, _, seeds, T = _problem(64 if self.small else 512, 8)
        return robot, seeds, T.astype(np.float32)


def gains_on(device, problem) -> dict:
    import jax

    from nbvjax.gain import view_gains
    from nbvjax.raycast import surface_field

    (vol, occ, poses), sensor, window = problem
    with jax.default_device(device):
        vol, occ, poses, sensor = _put((vol, occ, poses, sensor), device)
        g = view_gains(surface_field(vol, brick=4), poses, sensor, occ, stride=8, window=window)
        return {"gain": _on(g, device)}


def tsdf_on(device, problem) -> dict:
    import jax

    from nbvjax import integrate_frames

    volume, depths, poses, sensor = problem
    with jax.default_device(device):
        volume, depths, poses, sensor = _put((volume, depths, poses, sensor), device)
        v = _on(integrate_frames(volume, depths, poses, sensor), device)
    return {"sdf": v.sdf, "weight": v.weight, "empty": v.empty, "observed": v.weight > 0}


def ik_on(device, problem) -> dict:
    import jax

    from nbvjax.kinematics import solve_ik

    robot, seeds, T = problem
    with jax.default_device(device):
        robot, seeds, T = _put((robot, seeds, T), device)
        res = _on(solve_ik(robot, "bhand_grasp", T, seeds), device)
    return {"q": res.q, "success": res.success}


SCAN_OBJECT = "pill_bottle"


def scan_config(small: bool):
    """tests/scan_fixture.py's small settings, with one grasp and two views (one when ``small``)."""
    from nbvjax.scan import ScanConfig

    return ScanConfig(
        max_grasps=1,
        max_views=1 if small else 2,
        max_views_per_grasp=2,
        voxel_size=0.004,
        n_directions=24,
        n_rolls=2,
        ranges=(0.7, 0.8),
        rate_hz=1.0,
        n_grasp_approaches=12,
        n_grasp_rolls=2,
        top_grasps=3,
        n_eval_samples=3000,
    )


def scan_here(small: bool) -> dict:
    """The short scan's figures, on this process's default device."""
    from nbvjax.scan import run_scan

    result = run_scan(SCAN_OBJECT, scan_config(small))
    return {
        "coverage": float(result.metrics["coverage"]),
        "fscore_2mm": float(result.metrics["fscore_2mm"]),
        "views": len(result.state.views),
        "grasps": len(result.state.grasps),
    }


def scan_on(device, small: bool) -> dict:
    import jax

    with jax.default_device(device):
        return scan_here(small)


def scan_cpu_reference(small: bool) -> dict:
    """The short scan in a child process that sees only the CPU (``JAX_PLATFORMS=cpu``)."""
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    proc = subprocess.run(
        [sys.executable, str(Path(__file__).resolve()), "--scan-reference"] + (["--small"] if small else []),
        env=env,
        capture_output=True,
        text=True,
        check=False,
    )
    if proc.returncode != 0:
        raise RuntimeError(f"the CPU reference scan failed:\n{proc.stdout[-2000:]}\n{proc.stderr[-4000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def run_check(name: str, device, problems: Problems) -> tuple[list[Figure], float]:
    """(figures, seconds) of one check: the CPU reference, then the device."""
    import jax

    start = time.perf_counter()
    cpu = jax.devices("cpu")[0]
    if name == "scan":
        reference = scan_cpu_reference(problems.small)
        result = scan_on(device, problems.small)
    else:
        on: dict[str, Callable[[Any, Any], dict]] = {"gains": gains_on, "tsdf": tsdf_on, "ik": ik_on}
        problem = getattr(problems, name)()
        reference = on[name](cpu, problem)
        result = on[name](device, problem)
    return compare(name, reference, result), time.perf_counter() - start


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--dry-run", action="store_true", help="the CPU stands in for the GPU (no GPU needed)")
    ap.add_argument("--checks", nargs="*", default=list(CHECKS), choices=list(CHECKS), help="default: all")
    ap.add_argument("--small", action="store_true", help="smaller batches (the dry run's default)")
    ap.add_argument("--scan-reference", action="store_true", help="(internal) print this process's scan as JSON")
    args = ap.parse_args(argv)
    sys.path.insert(0, str(HERE))  # the benchmark scripts whose scenes the checks reuse
    from nbvjax.compile_cache import enable_compilation_cache

    enable_compilation_cache()
    import jax

    if args.scan_reference:
        print(json.dumps(scan_here(args.small)))
        return 0
    if args.dry_run:
        device = jax.devices("cpu")[0]
    else:
        try:
            device = jax.devices("gpu")[0]
        except RuntimeError as error:
            print(f"no GPU visible to JAX ({error}); --dry-run compares the CPU with itself", file=sys.stderr)
            return 2
    print(f"device_check: CPU against {device} ({device.device_kind}), jax {jax.__version__}", flush=True)
    problems = Problems(small=args.small or args.dry_run)
    out: dict[str, Any] = {
        "benchmark": "device_check",
        "device": str(device),
        "device_kind": device.device_kind,
        "dry_run": bool(args.dry_run),
        "small": problems.small,
        "checks": {},
    }
    for name in args.checks:
        figures, seconds = run_check(name, device, problems)
        for f in figures:
            print(f.line(), flush=True)
        out["checks"][name] = {
            "passed": all(f.passed for f in figures),
            "seconds": round(seconds, 1),
            "figures": {f.name: f.to_json() for f in figures},
        }
    passed = all(c["passed"] for c in out["checks"].values())
    out["passed"] = passed
    print(("all checks PASS" if passed else "some check FAILED") + f" ({', '.join(args.checks)})")
    print(json.dumps(out))
    return 0 if passed else 1


if __name__ == "__main__":
    sys.exit(main())
