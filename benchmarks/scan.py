"""Autonomous modeling of the YCB objects: coverage, accuracy and views needed, per view strategy.

For every object in ../shared/data/ycb (or --objects) and every strategy in --gains, run the whole loop
(``nbvjax.scan.run_scan``: initial grasp, Alg. 1 views, re-grasps, at most --grasps grasps) and report
coverage, F-score at 2 and 5 mm, Chamfer distance, views and grasps taken, the views after which coverage
first reached 95 %, and seconds with their split (integration, planning, IK, rendering, grasping,
evaluation). Prints a markdown table (the one in benchmarks/README.md) and, last, one JSON line.

    python benchmarks/scan.py --quick                      # one object, the information gain
    python benchmarks/scan.py --gains information random planetarium --out /tmp/ycb_runs
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "ycb"


def run_one(mesh_path: Path, gain: str, args) -> dict:
    from nbvjax.scan import ScanConfig, ScanError, run_scan

    config = ScanConfig(max_grasps=args.grasps, max_views=args.max_views, gain=gain, seed=args.seed, stop_coverage=args.stop_coverage)
    out = Path(args.out) / f"{mesh_path.parent.name}-{gain}"
    start = time.perf_counter()
    try:
        result = run_scan(str(mesh_path), config, out=out, progress=False)
    except ScanError as error:
        return dict(object=mesh_path.parent.name, gain=gain, error=str(error), seconds=time.perf_counter() - start)
    st, m = result.state, result.metrics
    from nbvjax.report import views_to

    return dict(object=mesh_path.parent.name, gain=gain, coverage=m["coverage"], fscore_2mm=m["fscore_2mm"],
                fscore_5mm=m["fscore_5mm"], chamfer_mm=m["chamfer_mm"], views=len(st.views), grasps=len(st.grasps),
                views_to_95=views_to(st.views, 0.95), seconds=st.seconds, timings=st.timings, stop_reason=st.stop_reason,
                entropy=[v["mean_entropy"] for v in st.views], coverage_curve=[v["coverage"] for v in st.views])  # fmt: skip


def table(rows: list[dict]) -> str:
    head = "| object | gain | coverage % | F@2mm | F@5mm | Chamfer mm | views | grasps | views to 95 % | s | integ / plan / IK / render / grasp / eval s |"
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['object']} | {r['gain']} | error: {r['error']} |" + " |" * 9)
            continue
        t = r["timings"]
        split = " / ".join(f"{t.get(k, 0.0):.0f}" for k in ("integration", "planning", "ik", "rendering", "grasping", "evaluation"))
        lines.append(f"| {r['object']} | {r['gain']} | {100 * r['coverage']:.2f} | {r['fscore_2mm']:.3f} | {r['fscore_5mm']:.3f} | "
                     f"{r['chamfer_mm']:.2f} | {r['views']} | {r['grasps']} | {r['views_to_95'] if r['views_to_95'] else '—'} | "
                     f"{r['seconds']:.0f} | {split} |")  # fmt: skip
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--objects", nargs="*", default=None, help="YCB object names (default: all in ../shared/data/ycb)")
    parser.add_argument("--gains", nargs="*", default=["information"], help="view strategies (nbvjax.scan.GAINS)")
    parser.add_argument("--grasps", type=int, default=3)
    parser.add_argument("--max-views", type=int, default=30)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="/tmp/nbvjax_ycb_runs")
    parser.add_argument("--quick", action="store_true", help="one object (the cracker box), the information gain")
    parser.add_argument("--stop-coverage", type=float, default=None, help="end each scan at this coverage (view-count comparisons)")
    parser.add_argument("--json", default=None, help="also write the rows to this JSON file")
    args = parser.parse_args(argv)
    if not DATA.is_dir():
        print(f"YCB meshes not found at {DATA} (shared data absent)", file=sys.stderr)
        return 2
    os.environ.setdefault("NBVJAX_JAX_CACHE", str(Path.home() / ".cache" / "nbvjax" / "jax"))
    from nbvjax.cli import _enable_compilation_cache

    _enable_compilation_cache()
    names = args.objects or sorted(p.name for p in DATA.iterdir() if (p / "nontextured.stl").is_file())
    gains = args.gains
    if args.quick:
        names, gains = ["003_cracker_box"], ["information"]
    rows = []
    for name in names:
        for gain in gains:
            row = run_one(DATA / name / "nontextured.stl", gain, args)
            rows.append(row)
            brief = {k: row.get(k) for k in ("object", "gain", "coverage", "fscore_2mm", "views", "grasps", "views_to_95", "seconds", "error")}
            print(json.dumps(brief), flush=True)
            if args.json:
                Path(args.json).write_text(json.dumps(rows, indent=1))
    print(table(rows))
    ok = [r for r in rows if "error" not in r]
    summary = dict(runs=len(rows), failed=len(rows) - len(ok),
                   min_coverage=min((r["coverage"] for r in ok), default=None),
                   min_fscore_2mm=min((r["fscore_2mm"] for r in ok), default=None),
                   mean_views_to_95={g: _mean([r["views_to_95"] for r in ok if r["gain"] == g]) for g in gains},
                   seconds=sum(r["seconds"] for r in rows))  # fmt: skip
    print(json.dumps(summary))
    return 0


def _mean(values):
    values = [v for v in values if v is not None]
    return sum(values) / len(values) if values else None


if __name__ == "__main__":
    sys.exit(main())
