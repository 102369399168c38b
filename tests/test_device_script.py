"""benchmarks/device.sh (GPU against CPU, then the benchmarks on the GPU): its comparison function on small
inputs, and the whole script's dry run (the CPU standing in for the GPU), which is slow."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
import device_check  # noqa: E402  # pyright: ignore[reportMissingImports]  (benchmarks/, on sys.path above)


def _verdicts(check, reference, device):
    return {f.name: f.passed for f in device_check.compare(check, reference, device)}


def _gains(n=50):
    return {"gain": np.linspace(1e-3, 2e-3, n)}


def test_identical_results_pass_with_zero_differences():
    for check, ref in (
        ("gains", _gains()),
        ("scan", {"coverage": 0.9, "fscore_2mm": 0.8, "views": 3, "grasps": 1}),
    ):
        figures = device_check.compare(check, ref, dict(ref))
        assert all(f.passed for f in figures)
        assert all(f.value == 0.0 for f in figures)


def test_gain_difference_over_tolerance_fails():
    ref = _gains()
    dev = {"gain": ref["gain"].copy()}
    dev["gain"][7] *= 1.05  # one view 5 % off: the median is still fine, the largest difference is not
    verdicts = _verdicts("gains", ref, dev)
    assert verdicts == {"gain_median_rel": True, "gain_max_rel": False, "gain_max_abs": True}
    figures = {f.name: f for f in device_check.compare("gains", ref, dev)}
    assert figures["gain_max_rel"].value == pytest.approx(0.05)
    assert "FAIL" in figures["gain_max_rel"].line() and "info" in figures["gain_max_abs"].line()
    dev["gain"][:] *= 1 + 1e-3  # every view off by 0.1 %: the median fails too
    assert not _verdicts("gains", ref, dev)["gain_median_rel"]


def test_nan_and_shape_mismatch_fail():
    ref = _gains()
    nan = {"gain": ref["gain"].copy()}
    nan["gain"][3] = np.nan
    assert not _verdicts("gains", ref, nan)["gain_max_rel"]
    short = {"gain": ref["gain"][:-1]}
    assert not any(_verdicts("gains", ref, short)[k] for k in ("gain_median_rel", "gain_max_rel"))


def _volume(shape=(20, 20, 20)):
    rng = np.random.default_rng(0)
    weight = rng.uniform(0, 1, shape) * (rng.uniform(size=shape) > 0.3)
    return {
        "sdf": rng.uniform(-0.008, 0.008, shape),
        "weight": weight,
        "empty": rng.uniform(size=shape) > 0.5,
        "observed": weight > 0,
    }


def test_tsdf_state_flips_within_allowance_pass_and_beyond_fail():
    ref = _volume()
    dev = {k: v.copy() for k, v in ref.items()}
    dev["empty"].flat[:5] ^= True  # 5 of 8000 voxels: 6e-4 <= 1e-3
    dev["sdf"].flat[np.flatnonzero(ref["observed"])[0]] += 0.004  # one voxel: the 99.9th percentile ignores it
    verdicts = _verdicts("tsdf", ref, dev)
    assert all(verdicts.values()), verdicts
    dev["empty"].flat[:20] ^= True  # 20 of 8000: 2.5e-3
    dev["sdf"][ref["observed"]] += 2e-5  # every observed voxel 2e-5 m off
    verdicts = _verdicts("tsdf", ref, dev)
    assert not verdicts["empty_mismatch"] and not verdicts["sdf_p999_abs_m"]
    assert verdicts["observed_mismatch"] and verdicts["sdf_max_abs_m"]
    scaled = dict(ref, weight=ref["weight"] * 1.01)  # every weight 1 % off (relative to the CPU's own)
    assert not _verdicts("tsdf", ref, scaled)["weight_p999_rel"]


def test_unknown_kind_is_an_error():
    with pytest.raises(ValueError, match="unknown kind"):
        device_check.difference(device_check.Spec("x", "gain", "median", 1.0), _gains(), _gains())


def test_ik_success_and_joint_figures():
    rng = np.random.default_rng(1)
    ref = {"q": rng.uniform(-1, 1, (100, 7)), "success": np.ones(100, bool)}
    dev = {"q": ref["q"] + 1e-5, "success": ref["success"].copy()}
    dev["success"][:2] = False  # 2 % of the targets: at the allowance
    assert all(_verdicts("ik", ref, dev).values())
    dev["success"][:3] = False
    assert not _verdicts("ik", ref, dev)["success_mismatch"]
    dev = {"q": ref["q"] + 1e-2, "success": ref["success"]}
    assert not _verdicts("ik", ref, dev)["q_median_abs_rad"]
    none = {"q": ref["q"], "success": np.zeros(100, bool)}  # nothing solved on both sides: nothing to compare
    assert not _verdicts("ik", none, none)["q_median_abs_rad"]


def test_scan_tolerances():
    ref = {"coverage": 0.95, "fscore_2mm": 0.90, "views": 4, "grasps": 2}
    assert all(_verdicts("scan", ref, dict(ref, coverage=0.954, fscore_2mm=0.896)).values())
    assert not _verdicts("scan", ref, dict(ref, coverage=0.956))["coverage_abs"]
    assert not _verdicts("scan", ref, dict(ref, fscore_2mm=0.894))["fscore_2mm_abs"]
    assert not _verdicts("scan", ref, dict(ref, views=5))["views_diff"]
    assert not _verdicts("scan", ref, dict(ref, grasps=1))["grasps_diff"]


def _json_lines(text: str) -> list[dict]:
    rows = []
    for line in text.splitlines():
        if line.startswith("{"):
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError:
                continue
    return rows


@pytest.mark.slow
@pytest.mark.timeout(1200)
def test_device_script_dry_run(tmp_path):
    """The whole script with the CPU as the device: every check passes and every benchmark prints its JSON."""
    proc = subprocess.run(
        ["bash", "benchmarks/device.sh", "--dry-run"],
        cwd=ROOT,
        env={**os.environ, "PYTHON": sys.executable, "NBVJAX_DEVICE_OUT": str(tmp_path)},
        capture_output=True,
        text=True,
        timeout=1150,
        check=False,
    )
    print(proc.stdout)  # shown with pytest -rP: the figures of the dry run
    assert proc.returncode == 0, f"{proc.stdout[-6000:]}\n{proc.stderr[-6000:]}"
    rows = _json_lines(proc.stdout)
    check = next(r for r in rows if r.get("benchmark") == "device_check")
    assert check["passed"] and check["dry_run"] and set(check["checks"]) == set(device_check.CHECKS)
    for keys in (("ms_per_frame",), ("views_per_s_80x60",), ("solutions_per_s",), ("runs", "min_coverage")):
        assert any(all(k in r for k in keys) for r in rows), f"no JSON line with {keys}:\n{proc.stdout[-4000:]}"
