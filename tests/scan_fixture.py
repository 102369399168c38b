"""The short end-to-end scan the default test suite runs once: the built-in pill bottle at small settings
(2 grasps, 4 views), written to a run directory, its rig recorded beside it (``recording``, which
``tests/test_rig_replay.py`` plays back). ``tests/test_viewer.py`` screenshots its run directory.
(nbvjax.scan is imported when the scan runs, not when the test session starts.)"""

from __future__ import annotations

OBJECT = "pill_bottle"
SMALL_SETTINGS = dict(
    max_grasps=2,
    max_views=4,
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
_DONE: dict = {}


def small_scan(tmp_path_factory):
    """The ``ScanResult`` of ``run_scan(OBJECT, ScanConfig(**SMALL_SETTINGS), out=..., record=...)``, run once
    per session: the run directory is ``result.out``, the recording ``result.out.parent / "recording"``."""
    from nbvjax.scan import ScanConfig, run_scan

    if "result" not in _DONE:
        root = tmp_path_factory.mktemp("scan")
        _DONE["result"] = run_scan(OBJECT, ScanConfig(**SMALL_SETTINGS), out=root / "run", record=root / "recording")
    return _DONE["result"]
