"""Command line: ``nbvjax scan`` (the whole autonomous loop in simulation), ``nbvjax view RUN_DIR``,
``nbvjax fuse DIR --out RUN_DIR`` (a recorded or 7-Scenes-style sequence fused into a model, ``nbvjax.fuse``) and
``nbvjax bench`` (a sweep of objects × strategies × seeds × rigs, ``nbvjax.bench``).

Exit codes: 0 success; 1 the scan could not go on (e.g. no feasible view; what was done is saved), or
some bench runs failed (the others are saved; run the same command again to retry them);
2 bad input (object path missing or not a mesh, object too large to hold, bad RUN_DIR; for fuse a missing
or unreadable sequence, a bad voxel size, a grid too large, an occupied --out; for bench an
unknown strategy or rig, a missing object, a bad TOML, ...: one line naming the argument).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
from pathlib import Path

from nbvjax.compile_cache import enable_compilation_cache

__all__ = ["CLIPPED_MESSAGE", "build_parser", "main", "scan_config"]


def _figure(value: float, spec: str, unit: str = "") -> str:
    """``value`` formatted, or "none" where it is not finite (an empty model has no Chamfer distance)."""
    return f"{value:{spec}}{unit}" if math.isfinite(value) else "none"


CLIPPED_MESSAGE = (
    "the object reaches the volume's faces and the volume could not grow further (ScanConfig.max_volume_side): "
    "its model is cut off there"
)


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
        *([("clipped", CLIPPED_MESSAGE)] if s.clipped else []),
        *_truth_rows(m),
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


def _truth_rows(m: dict) -> list[tuple[str, str]]:
    """The rows measured against the ground truth (none for a replayed or real scan: no truth there)."""
    if m.get("coverage") is None:
        return [("metrics", "none: no ground truth (a replayed or real rig)")]
    return [
        ("coverage", f"{100 * m['coverage']:.2f} %"),
        ("F-score @ 2 mm", f"{m['fscore_2mm']:.3f}"),
        ("F-score @ 5 mm", f"{m['fscore_5mm']:.3f}"),
        ("Chamfer", _figure(m["chamfer_mm"], ".2f", " mm")),
        ("mean entropy", _figure(m["mean_entropy"], ".3f", " nats")),
        (
            "truth visible",
            f"{100 * m['truth_visible']:.2f} % of its area"
            + (
                ""
                if m["truth_visible"] == 1.0
                else "; the rest no camera sees (enclosed by the mesh, or below the table when eye-in-hand), not scored"
            ),
        ),
    ]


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
        *_alignment_rows(m),
    ]


def _alignment_rows(m: dict) -> list[tuple[str, str]]:
    """What aligning the grasps changed (``summary.json``'s ``before_alignment``)."""
    b = m.get("before_alignment")
    if not b or b.get("fscore_2mm") is None:
        return []
    return [
        (
            "before grasp alignment",
            f"coverage {100 * b['coverage']:.2f} %, F@2mm {b['fscore_2mm']:.3f}, "
            f"pose error {b['pose_error_mm']:.2f} mm",
        )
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
        align_grasps=args.align_grasps,
        relocate=args.relocate,
        object_pose=args.object_pose,
    )
    return dataclasses.replace(config, t_q_final_per_area=None) if args.paper_stop else config


def scan_robot_spec(name_or_path: str):
    """The ``RobotSpec`` of ``nbvjax scan --robot``: None for ``wam`` (the bundled WAM, built as before
    specs), the bundled spec of another bundled name (``panda``), else the TOML file at that path. A bad
    spec raises ``RobotSpecError`` (a ValueError naming the key)."""
    from nbvjax.robots import BUNDLED_SPECS, RobotSpec, bundled_spec_path

    if name_or_path == "wam":
        return None
    if name_or_path in BUNDLED_SPECS:
        return RobotSpec.load(bundled_spec_path(name_or_path))
    if not name_or_path.endswith(".toml") and not Path(name_or_path).exists():
        raise ValueError(
            f"--robot must be one of {sorted(BUNDLED_SPECS)} or a robot spec TOML file, got {name_or_path!r}"
        )
    return RobotSpec.load(name_or_path)


def _scan(args) -> int:
    from nbvjax.scan import GAINS, run_scan

    if args.replay is not None:
        return _replay(args)
    if args.record is not None and args.resume:
        print("nbvjax scan: --record starts a new scan; it cannot --resume one", file=sys.stderr)
        return 2
    if args.gain not in GAINS:
        print(f"nbvjax scan: --gain must be one of {', '.join(GAINS)}, got {args.gain!r}", file=sys.stderr)
        return 2
    from nbvjax.sim.world import object_name

    obj = args.object or "box"
    name = args.name or object_name(obj)
    out = Path(args.out) if args.out else Path("nbvjax_runs") / f"{name}-{args.gain}-seed{args.seed}"
    try:
        robot = scan_robot_spec(args.robot)
        config = scan_config(args).for_robot(robot)
    except ValueError as e:
        print(f"nbvjax scan: {e}", file=sys.stderr)
        return 2
    enable_compilation_cache()
    run = lambda: run_scan(
        obj,
        config,
        out=out,
        resume=args.resume,
        overwrite=args.overwrite,
        progress=not args.quiet,
        name=args.name,
        record=args.record,
        robot=robot,
    )
    status = _run_and_report(run, out, "the scan")
    if status == 0 and args.view:
        from nbvjax.viewer import cli_view

        return cli_view(out, port=args.port)
    return status


def _run_and_report(run, out: Path, what: str) -> int:
    """Run a scan (``run()`` -> ``ScanResult``) and print its summary: exit status 0, 1 when it stopped
    (``ScanError``: what it did is saved in ``out``) or 2 for bad input (``ValueError``)."""
    from nbvjax.scan import ScanError

    try:
        result = run()
    except ScanError as e:
        print(f"nbvjax scan: {what} stopped: {e}. What was done so far is saved in {out}", file=sys.stderr)
        return 1
    except ValueError as e:
        print(f"nbvjax scan: {e}", file=sys.stderr)
        return 2
    print(_summary_table(result))
    return 0


def _replay(args) -> int:
    """``nbvjax scan --replay DIR``: play a recorded scan back with its recorded settings."""
    from nbvjax.scan.run import replay_scan

    if args.object is not None or args.record is not None or args.resume:
        print(
            "nbvjax scan: --replay plays a recorded scan back: not with --object, --record or --resume", file=sys.stderr
        )
        return 2
    out = Path(args.out) if args.out else Path(args.replay) / "replayed"
    enable_compilation_cache()
    run = lambda: replay_scan(args.replay, out=out, overwrite=args.overwrite, progress=not args.quiet)
    return _run_and_report(run, out, "the replayed scan")


def _view(args) -> int:
    from nbvjax.viewer import cli_view

    return cli_view(args.run_dir, port=args.port)


def _fuse_out_problem(out: Path) -> str | None:
    """Why ``nbvjax fuse`` must not write to ``out`` (None: it may): only a new or empty directory, or one
    holding an earlier fused run (its files are replaced), is written."""
    import json

    from nbvjax.rundir import HISTORY

    if not out.exists():
        return None
    if not out.is_dir():
        return f"{str(out)!r} is a file"
    if not any(out.iterdir()):
        return None
    try:
        fused = json.loads((out / HISTORY).read_text()).get("kind") == "fused"
    except (OSError, ValueError, AttributeError):
        fused = False
    return None if fused else f"{str(out)!r} is not empty and holds no fused run; choose another directory"


def _fuse_error(where: str, what: str) -> int:
    """Print ``nbvjax fuse`` bad-input line naming the argument; the exit status 2."""
    print(f"nbvjax fuse: {where}: {what}", file=sys.stderr)
    return 2


def _fuse(args) -> int:
    """``nbvjax fuse DIR --out RUN_DIR [--voxel-size M]``: fuse, extract the confidence mesh, write the run."""
    import time

    voxel = args.voxel_size
    if voxel is not None and not (math.isfinite(voxel) and voxel > 0):
        return _fuse_error("--voxel-size", f"must be a positive number of metres, got {voxel}")
    out = Path(args.out)
    problem = _fuse_out_problem(out)
    if problem is not None:
        return _fuse_error("--out", problem)
    from nbvjax.fuse import GridTooLarge, recorded_spec, scene_volume, sequence_sensor
    from nbvjax.recording import load_sequence

    start = time.perf_counter()
    try:
        recording = load_sequence(args.dir)
        sensor = sequence_sensor(recording, recorded_spec(args.dir))
        volume = scene_volume(recording, sensor, voxel)
    except GridTooLarge as e:
        return _fuse_error("--voxel-size", str(e))
    except ValueError as e:
        return _fuse_error("DIR", str(e))
    return _fuse_and_write(args, recording, sensor, volume, out, time.perf_counter() - start)


def _fuse_and_write(args, recording, sensor, volume, out: Path, read_s: float) -> int:
    import time

    from nbvjax.fuse import fuse_recording
    from nbvjax.report import write_fused_run
    from nbvjax.surface import extract_mesh

    enable_compilation_cache()
    shape = "x".join(map(str, volume.shape))
    print(
        f"{recording.num_frames} frames ({recording.layout}) from {args.dir}; volume {shape} of {volume.voxel_size} m"
    )
    t0 = time.perf_counter()
    volume = fuse_recording(recording, sensor=sensor, volume=volume)
    volume.weight.block_until_ready()
    t1 = time.perf_counter()
    mesh = extract_mesh(volume)
    t2 = time.perf_counter()
    source = str(Path(args.dir).resolve())
    write_fused_run(
        out,
        mesh,
        volume,
        name=Path(source).name,
        source=source,
        layout=recording.layout,
        frames=recording.num_frames,
        seconds=read_s + time.perf_counter() - t0,
        timings={"integration": t1 - t0, "other": read_s + time.perf_counter() - t1},
    )
    print(
        f"fused in {t1 - t0:.1f} s, mesh in {t2 - t1:.1f} s: {len(mesh.vertices)} vertices, {len(mesh.faces)} faces, "
        f"{mesh.hole_filled.mean() if len(mesh.vertices) else 0.0:.0%} hole-filled\nrun directory  {out}"
    )
    return 0


def _bench(args) -> int:
    """``nbvjax bench``: run (or resume) the sweep, then write its report."""
    from nbvjax.bench import SpecError, SweepError, SweepSpec, load_rows, run_sweep, write_report
    from nbvjax.bench.sweep import RUNS_FILE

    out = Path(args.out)
    if args.report_only:
        rows = load_rows(out / RUNS_FILE)
        if not rows:
            print(f"nbvjax bench: --out: no runs in {out / RUNS_FILE}", file=sys.stderr)
            return 2
        write_report(rows, out)
        print(f"{len(rows)} runs; report in {out / 'report.md'}")
        return 0
    given: dict = dict(
        objects=args.objects, strategies=args.strategies, seeds=args.seeds, rigs=args.rig, views=args.views, out=out
    )
    try:
        if args.config is not None:
            spec = SweepSpec.from_toml(args.config, **given)
        else:
            spec = SweepSpec.build(**given)
        rows = run_sweep(
            spec, workers=args.workers, address=args.address, backend=args.backend, progress=not args.quiet
        )
    except SpecError as e:
        print(f"nbvjax bench: {_bench_culprit(e.field, args, given)}: {e.message}", file=sys.stderr)
        return 2
    except SweepError as e:
        write_report(load_rows(out / RUNS_FILE), out)
        print(f"nbvjax bench: {e}. Run the same command again to retry them.", file=sys.stderr)
        return 1
    write_report(rows, out)
    print(f"{len(rows)} runs; rows in {out / RUNS_FILE}, report in {out / 'report.md'}")
    return 0


def _bench_culprit(field: str, args, given: dict) -> str:
    """The argument a bad sweep setting came from: its flag, or the TOML file (and key) it was read from."""
    if field == "config":
        return "--config"
    from_file = args.config is not None and given.get(field) is None and field not in ("workers", "address", "backend")
    return f"--config {args.config}: {field}" if from_file else _BENCH_FLAGS.get(field, field)


_BENCH_FLAGS = {
    "objects": "--objects",
    "strategies": "--strategies",
    "seeds": "--seeds",
    "rigs": "--rig",
    "views": "--views",
    "workers": "--workers",
    "address": "--address",
    "backend": "--backend",
    "out": "--out",
}
"""``nbvjax bench``: the flag of each sweep setting (error messages name the flag)."""


def _add_fuse(sub) -> None:
    fuse = sub.add_parser(
        "fuse",
        help="fuse a recorded sequence (nbvjax.recording, or 7-Scenes-style frame-*.depth.png + frame-*.pose.txt) "
        "into a volume and a confidence mesh, written as a run directory for `nbvjax view`",
    )
    fuse.add_argument("dir", metavar="DIR", help="the sequence: a recording (index.json) or a 7-Scenes-style folder")
    fuse.add_argument("--out", required=True, metavar="RUN_DIR", help="the run directory to write (new or empty)")
    fuse.add_argument(
        "--voxel-size",
        type=float,
        default=None,
        metavar="M",
        help="voxel edge in metres (default: the robust box of the frames' points in about 2^24 voxels, whole "
        "millimetres: about 0.01 for a room of a few metres)",
    )
    fuse.set_defaults(func=_fuse)


def _add_bench(sub) -> None:
    bench = sub.add_parser(
        "bench",
        help="sweep objects x strategies x seeds x rigs (resumable), then write runs.jsonl, report.md and plots",
    )
    bench.add_argument(
        "--config", default=None, metavar="FILE.toml", help="the sweep as TOML (flags given override it)"
    )
    lists = (
        ("--objects", "YCB names, 'ycb' (all of them), built-in names or mesh paths"),
        ("--strategies", "strategy names (nbvjax.strategies.STRATEGIES) or 'all'"),
        ("--seeds", "integer seeds"),
        ("--rig", "free (camera anywhere on the sphere) or wam (the in-hand loop); default free"),
    )
    for flag, text in lists:
        bench.add_argument(
            flag, action="append", default=None, metavar="A,B", help=f"{text}; repeatable or comma lists"
        )
    bench.add_argument("--views", type=int, default=None, metavar="N", help="views per run (every rig's max_views)")
    bench.add_argument("--workers", type=int, default=2, metavar="N", help="parallel runs (default 2)")
    bench.add_argument("--address", default=None, metavar="ADDR", help="join this Ray cluster (needs nbvjax[ray])")
    bench.add_argument(
        "--backend",
        default="auto",
        metavar="NAME",
        help="auto (Ray if installed, else processes), ray, process, inline",
    )
    bench.add_argument("--out", required=True, metavar="DIR", help="the sweep directory (runs.jsonl, report.md, plots)")
    bench.add_argument("--report-only", action="store_true", help="only write the report of the runs in --out")
    bench.add_argument("--quiet", action="store_true", help="no progress bar")
    bench.set_defaults(func=_bench)


def _add_tracking_flags(scan) -> None:
    """``nbvjax scan``'s tracking flags: --tracking / --no-tracking and --no-align-grasps."""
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
    scan.add_argument(
        "--no-align-grasps",
        dest="align_grasps",
        action="store_false",
        help="with tracking, keep the model as tracked: do not align each grasp's surface to the others' "
        "and fuse again at the end (nbvjax.scan.alignment)",
    )
    scan.add_argument(
        "--relocate",
        action="store_true",
        help="with tracking, look at the put-down object on the table and plan re-grasps where the look, "
        "registered to the model, finds it (nbvjax.scan.relocation; off by default)",
    )


def _add_scan(sub) -> None:
    """The ``nbvjax scan`` subcommand."""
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
        help="the view strategy (nbvjax.strategies): information (eq. 9, default), planetarium, average_entropy, "
        "random, or Isler et al.'s occlusion_aware, unobserved_voxel, rear_side_voxel, rear_side_entropy, "
        "proximity_count",
    )
    scan.add_argument(
        "--robot",
        default="wam",
        metavar="NAME_OR_TOML",
        help="the robot: wam (default; the paper's WAM + BarrettHand), panda (Franka Panda + Franka Hand, fixed "
        "camera), panda_wrist (the Panda with a camera on the hand: eye-in-hand, the object stays on the table), "
        "or a robot spec TOML file (nbvjax.robots.RobotSpec); the object stands at the spec's object_xy; an "
        "eye-in-hand camera views it from the spec's view_ranges (default nbvjax.views.EYE_IN_HAND_RANGES)",
    )
    scan.add_argument("--seed", type=int, default=0, metavar="S")
    scan.add_argument(
        "--object-pose",
        type=int,
        default=None,
        metavar="K",
        help="simulated rig: stand the object in its K-th most probable stable pose (ScanConfig.object_pose; "
        "default: as its mesh stands)",
    )
    scan.add_argument(
        "--out", default=None, metavar="DIR", help="run directory (default nbvjax_runs/<object>-<gain>-seed<S>)"
    )
    scan.add_argument(
        "--name", default=None, metavar="NAME", help="the object's name in the records and the default --out"
    )
    existing = scan.add_mutually_exclusive_group()
    existing.add_argument("--resume", action="store_true", help="continue the scan saved in --out")
    existing.add_argument("--overwrite", action="store_true", help="replace the scan saved in --out")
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
    _add_tracking_flags(scan)
    scan.add_argument(
        "--record",
        default=None,
        metavar="DIR",
        help="record what the rig saw and did into the new directory DIR (depth PNGs in mm, joints, poses, "
        "grasp outcomes: nbvjax.rig.RecordingRig), for --replay",
    )
    scan.add_argument(
        "--replay",
        default=None,
        metavar="DIR",
        help="play back the scan recorded in DIR (nbvjax.rig.ReplayRig) with its recorded settings: the same "
        "model, bit for bit, without ground truth (default --out DIR/replayed)",
    )
    scan.add_argument("--view", action="store_true", help="open the result in the browser viewer afterwards")
    scan.add_argument("--port", type=int, default=None, help="viewer port with --view (default: a free one)")
    scan.add_argument("--quiet", action="store_true", help="no progress bar")
    scan.set_defaults(func=_scan)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="nbvjax", description="Next-best-view in-hand object modeling (Krainin et al. 2011)."
    )
    sub = parser.add_subparsers(dest="command", required=True)
    _add_scan(sub)
    view = sub.add_parser("view", help="open a run directory in the browser viewer")
    view.add_argument("run_dir", metavar="RUN_DIR")
    view.add_argument("--port", type=int, default=None)
    view.set_defaults(func=_view)
    _add_fuse(sub)
    _add_bench(sub)
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
