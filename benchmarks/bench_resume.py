"""A sweep killed halfway and started again: no finished run repeats, and the rows equal an uninterrupted sweep's.

Runs ``nbvjax bench`` twice as a subprocess on the same sweep (by default the ten YCB objects x four
strategies x one seed on the free-camera rig, 40 runs, 2 workers, few views so that it takes minutes):

1. uninterrupted, into ``OUT/whole``;
2. into ``OUT/killed``: SIGKILL to the whole process group once half the runs are in ``runs.jsonl``, then the
   same command again until it finishes.

Every line of ``killed/runs.jsonl`` is checked to be a distinct run (nothing ran twice) and the rows, without
the wall-clock fields (``nbvjax.bench.runner.WALL_CLOCK_FIELDS``), to equal those of ``whole``. Ends with one
JSON line. Not a test (it takes minutes): ``python benchmarks/bench_resume.py --out /tmp/resume``.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from nbvjax.bench.runner import WALL_CLOCK_FIELDS
from nbvjax.bench.sweep import load_rows


def bench_command(args, out: Path) -> list[str]:
    return [
        sys.executable,
        "-m",
        "nbvjax.cli",
        "bench",
        "--objects",
        args.objects,
        "--strategies",
        args.strategies,
        "--seeds",
        args.seeds,
        "--rig",
        "free",
        "--views",
        str(args.views),
        "--workers",
        str(args.workers),
        "--backend",
        args.backend,
        "--quiet",
        "--out",
        str(out),
    ]


def count_runs(path: Path) -> int:
    return len(load_rows(path)) if path.is_file() else 0


def run_killed(args, out: Path) -> dict:
    """Start the sweep, SIGKILL it once half its runs are saved, start it again to the end."""
    runs = out / "runs.jsonl"
    proc = subprocess.Popen(bench_command(args, out), start_new_session=True)
    total = args.expected_runs
    while proc.poll() is None and count_runs(runs) < total // 2:
        time.sleep(0.5)
    killed_at = count_runs(runs)
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    start = time.perf_counter()
    rc = subprocess.call(bench_command(args, out))
    return {"killed_after_runs": killed_at, "resumed_rc": rc, "resumed_s": round(time.perf_counter() - start, 1)}


def comparable(rows: list[dict]) -> dict[str, dict]:
    return {r["id"]: {k: v for k, v in r.items() if k not in WALL_CLOCK_FIELDS} for r in rows}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", required=True)
    parser.add_argument(
        "--objects",
        default="003_cracker_box,004_sugar_box,005_tomato_soup_can,008_pudding_box,010_potted_meat_can,"
        "011_banana,013_apple,024_bowl,040_large_marker,061_foam_brick",
    )
    parser.add_argument("--strategies", default="information,random,occlusion_aware,rear_side_entropy")
    parser.add_argument("--seeds", default="0")
    parser.add_argument("--views", type=int, default=4)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--backend", default="process")
    args = parser.parse_args()
    args.expected_runs = len(args.objects.split(",")) * len(args.strategies.split(",")) * len(args.seeds.split(","))
    out = Path(args.out)
    for sub in ("whole", "killed"):
        if (out / sub).exists():
            print(f"bench_resume: {out / sub} exists; choose an empty --out", file=sys.stderr)
            return 2
    start = time.perf_counter()
    rc_whole = subprocess.call(bench_command(args, out / "whole"))
    whole_s = time.perf_counter() - start
    killed = run_killed(args, out / "killed")
    lines = [json.loads(line) for line in (out / "killed" / "runs.jsonl").read_text().splitlines() if line.strip()]
    ids = [row["id"] for row in lines]
    a, b = comparable(load_rows(out / "whole" / "runs.jsonl")), comparable(load_rows(out / "killed" / "runs.jsonl"))
    result = {
        "benchmark": "bench_resume",
        "runs": args.expected_runs,
        "workers": args.workers,
        "whole_rc": rc_whole,
        "whole_s": round(whole_s, 1),
        **killed,
        "lines_in_killed_runs_jsonl": len(lines),
        "repeated_runs": len(ids) - len(set(ids)),
        "rows_equal": a == b and len(a) == args.expected_runs,
    }
    print(json.dumps(result))
    return 0 if result["rows_equal"] and result["repeated_runs"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
