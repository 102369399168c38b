"""Command line: ``nbvjax scan`` (the whole autonomous loop in simulation) and ``nbvjax view RUN_DIR``.

Exit codes: 0 success; 1 the scan could not go on (e.g. no feasible view; what was done is saved);
2 bad input (object path missing or not a mesh, object too large to hold, bad RUN_DIR).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import sys
from pathlib import Path

__all__ = ["build_parser", "main", "scan_config"]


def _enable_compilation_cache() -> None:
    """Persist XLA compilations across runs (``NBVJAX_JAX_CACHE``, default ~/.cache/nbvjax/jax; set it
    to an empty string to disable)."""
    path = os.environ.get("NBVJAX_JAX_CACHE", str(Path.home() / ".cache" / "nbvjax" / "jax"))
    if not path:
        return
    import jax

    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


def _figure(value: float, spec: str, unit: str = "") -> str:
    """``value`` formatted, or "none" where it is not finite (an empty model has no Chamfer distance)."""
    return f"{value:{spec}}{unit}" if math.isfinite(value) else "none"


def _summary_table(result) -> str:
    from nbvjax.surface import EMPTY_MESH_MESSAGE

    s, m = result.state, result.metrics
    t = s.timings
    empty = [("model", EMPTY_MESH_MESSAGE)] if result.mesh.is_empty else []
    rows = [
        ("object", s.object_name),
        ("gain", s.config.gain),
        ("seed", s.config.seed),
        ("grasps", len(s.grasps)),
        ("views", len(s.views)),
        ("stopped", s.stop_reason),
        *empty,
        ("coverage", f"{100 * m['coverage']:.2f} %"),
        ("F-score @ 2 mm", f"{m['fscore_2mm']:.3f}"),
        ("F-score @ 5 mm", f"{m['fscore_5mm']:.3f}"),
        ("Chamfer", _figure(m["chamfer_mm"], ".2f", " mm")),
        ("mean entropy", _figure(m["mean_entropy"], ".3f", " nats")),
        (
            "truth visible",
            f"{100 * m['truth_visible']:.2f} % of its area"
            + ("" if m["truth_visible"] == 1.0 else "; the rest is enclosed by the mesh, not scored"),
        ),
        ("realism", "ideal" if s.config.realism.is_ideal else "realistic"),
        ("tracking", "on" if s.config.tracking else "off"),
        *_tracking_rows(m),
        ("seconds", f"{s.seconds:.1f}"),
    ] + [(f"  {k}", f"{v:.1f} s") for k, v in t.items()]
    width = max(len(k) for k, _ in rows)
    lines = [f"{k:<{width}}  {v}" for k, v in rows]
    if result.out is not None:
        lines.append(f"{'run directory':<{width}}  {result.out}")
    return "\n".join(lines)


def _tracking_rows(m: dict) -> list[tuple[str, str]]:
    """The pose-error rows of the summary (absent before the final evaluation)."""
    if m.get("pose_error_mm") is None:
        return []
    return [
        (
            "pose error",
            f"{m['pose_error_mm']:.2f} mm, {m['pose_error_deg']:.3f} deg (median; p95 {m['pose_error_p95_mm']:.2f} mm)",
        ),
        ("hand occluder error", _figure(m["hand_error_mm"], ".2f", " mm (median)")),
        ("frames rejected", str(m.get("frames_rejected", 0))),
    ]


REALISMS = ("ideal", "realistic")
"""``nbvjax scan --realism``: the presets of ``nbvjax.sim.Realism``."""


def scan_config(args):
    """The ``ScanConfig`` of parsed ``nbvjax scan`` arguments (ValueError for bad values)."""
    from nbvjax.scan import ScanConfig
    from nbvjax.sim.realism import Realism

    if args.realism not in REALISMS:
        raise ValueError(f"--realism must be one of {', '.join(REALISMS)}, got {args.realism!r}")
    config = ScanConfig(
        max_grasps=args.grasps,
        max_views=args.max_views,
        gain=args.gain,
        seed=args.seed,
        evaluate_views=not args.no_eval_views,
        realism=Realism.ideal() if args.realism == "ideal" else Realism.realistic(),
        tracking=args.tracking,
    )
    return dataclasses.replace(config, t_q_final_per_area=None) if args.paper_stop else config


def _scan(args) -> int:
    from nbvjax.scan import GAINS, ScanError, run_scan

    if args.gain not in GAINS:
        print(f"nbvjax scan: --gain must be one of {', '.join(GAINS)}, got {args.gain!r}", file=sys.stderr)
        return 2
    obj = args.object or "box"
    out = Path(args.out) if args.out else Path("nbvjax_runs") / f"{Path(obj).stem}-{args.gain}-seed{args.seed}"
    try:
        config = scan_config(args)
    except ValueError as e:
        print(f"nbvjax scan: {e}", file=sys.stderr)
        return 2
    _enable_compilation_cache()
    try:
        result = run_scan(obj, config, out=out, resume=args.resume, progress=not args.quiet)
    except ScanError as e:
        print(f"nbvjax scan: the scan stopped: {e}. What was done so far is saved in {out}", file=sys.stderr)
        return 1
    except ValueError as e:
        print(f"nbvjax scan: {e}", file=sys.stderr)
        return 2
    print(_summary_table(result))
    if args.view:
        from nbvjax.viewer import cli_view

        return cli_view(out, port=args.port)
    return 0


def _view(args) -> int:
    from nbvjax.viewer import cli_view

    return cli_view(args.run_dir, port=args.port)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="nbvjax", description="Next-best-view in-hand object modeling (Krainin et al. 2011)."
    )
    sub = parser.add_subparsers(dest="command", required=True)
    scan = sub.add_parser("scan", help="run the autonomous modeling loop in simulation")
    scan.add_argument(
        "--object",
        default=None,
        metavar="PATH_OR_NAME",
        help="mesh file or built-in object (box, pill_bottle, bottle, mug); default: box",
    )
    scan.add_argument(
        "--grasps", type=int, default=3, metavar="N", help="grasps in all, the first included (default 3)"
    )
    scan.add_argument("--max-views", type=int, default=30, metavar="N", help="views in all (default 30)")
    scan.add_argument(
        "--gain",
        default="information",
        metavar="NAME",
        help="information (eq. 9), unknown_area, average_entropy, random or planetarium",
    )
    scan.add_argument("--seed", type=int, default=0, metavar="S")
    scan.add_argument(
        "--out", default=None, metavar="DIR", help="run directory (default nbvjax_runs/<object>-<gain>-seed<S>)"
    )
    scan.add_argument("--resume", action="store_true", help="continue the scan saved in --out")
    scan.add_argument(
        "--paper-stop",
        action="store_true",
        help="the paper's termination only: t_q for every grasp, no completion threshold scaled by the object",
    )
    scan.add_argument(
        "--no-eval-views", action="store_true", help="measure coverage only at the end, not after every view"
    )
    scan.add_argument(
        "--realism",
        default="ideal",
        metavar="NAME",
        help="the simulator: ideal (agrees with the planner by construction: an upper bound; default) or "
        "realistic (kinematic error, in-hand slip, sensor artefacts)",
    )
    tracking = scan.add_mutually_exclusive_group()
    tracking.add_argument(
        "--tracking",
        dest="tracking",
        action="store_true",
        default=False,
        help="register every frame to the model (nbvjax.tracking) instead of trusting its kinematic pose",
    )
    tracking.add_argument(
        "--no-tracking",
        dest="tracking",
        action="store_false",
        help="fuse every frame at its kinematic pose (the default for now)",
    )
    scan.add_argument("--view", action="store_true", help="open the result in the browser viewer afterwards")
    scan.add_argument("--port", type=int, default=None, help="viewer port with --view (default: a free one)")
    scan.add_argument("--quiet", action="store_true", help="no progress bar")
    scan.set_defaults(func=_scan)
    view = sub.add_parser("view", help="open a run directory in the browser viewer")
    view.add_argument("run_dir", metavar="RUN_DIR")
    view.add_argument("--port", type=int, default=None)
    view.set_defaults(func=_view)
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
