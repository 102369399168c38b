"""Autonomous modeling of the YCB objects: coverage, accuracy and views needed, per view strategy.

For every object in ../shared/data/ycb (or --objects) and every strategy in --gains, run the whole loop
(``nbvjax.scan.run_scan``: initial grasp, Alg. 1 views, re-grasps, at most --grasps grasps) and report
coverage, F-score at 2 and 5 mm, Chamfer distance, views and grasps taken, the views after which coverage
first reached 95 %, and seconds with their split (integration, planning, IK, rendering, grasping,
evaluation). Prints a markdown table (the one in benchmarks/README.md) and, last, one JSON line.

    python benchmarks/scan.py --quick                      # one object, the information gain
    python benchmarks/scan.py --gains information random planetarium --out /tmp/ycb_runs
    python benchmarks/scan.py --gains information random planetarium --seeds 0 1 --stop-coverage 0.95 --json cmp.json
    python benchmarks/scan.py --tables-from full.json cmp.json   # the tables of earlier runs, nothing run
    python benchmarks/scan.py --primitives                 # shapes not in ../shared/data (trimesh-made)

--primitives scans objects made here with trimesh instead of the YCB meshes (``_primitives``): a torus, a
cone, thin and tall cylinders, a 5 cm cube, a large box, a ball, an L of two unmerged boxes (faces buried
between them), a flat plate lying on the table, and nbvjax's procedural objects (box, pill bottle, bottle,
mug).

With several seeds (sensor noise, the random gain, the grasp sampler) a second table gives, per object and
strategy, the views until 95 % coverage for every seed and their mean, and a third the grasp in which 95 %
was reached and how many views the first grasp took up to then, at what coverage.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "ycb"


def _box(extents, center=(0.0, 0.0, 0.0)):
    import trimesh

    return trimesh.creation.box(extents).apply_translation(center)


def _hammer():
    """A 33 cm hammer-like shape lying on the table: a 3 cm-thick handle along x and a head across it."""
    import trimesh

    return trimesh.util.concatenate([_box((0.30, 0.03, 0.03)), _box((0.03, 0.11, 0.035), (0.165, 0.0, 0.0))])


def _two_box_l():
    import trimesh

    return trimesh.util.concatenate([_box((0.12, 0.04, 0.04)), _box((0.04, 0.04, 0.10), (0.04, 0.0, 0.07))])


def _primitives() -> dict:
    """Objects of sizes and shapes the YCB set lacks, in metres, z up as they stand on the table."""
    import trimesh.creation as tc

    from nbvjax.sim.objects import PROCEDURAL, bottle

    return {
        "torus": lambda: tc.torus(major_radius=0.05, minor_radius=0.02),
        "cone": lambda: tc.cone(radius=0.04, height=0.14),
        "thin_cylinder": lambda: tc.cylinder(radius=0.018, height=0.19),
        "tall_cylinder": lambda: tc.cylinder(radius=0.04, height=0.22, sections=64),
        "cube_5cm": lambda: _box((0.05, 0.05, 0.05)),
        "large_box": lambda: _box((0.22, 0.16, 0.07)),
        "ball": lambda: tc.icosphere(subdivisions=4, radius=0.035),
        "two_box_L": _two_box_l,
        "flat_plate": lambda: _box((0.16, 0.07, 0.015)),
        # size classes the shared data lacks (issue 22): tall, long, wide, low
        "tall_bottle_30cm": lambda: bottle(radius=0.04, height=0.30),
        "hammer_33cm": _hammer,
        "wide_box_22cm": lambda: _box((0.22, 0.20, 0.05)),
        "sponge_2cm": lambda: _box((0.11, 0.08, 0.02)),
        "brick_2_5cm": lambda: _box((0.064, 0.032, 0.025)),
        **{name: make for name, make in PROCEDURAL.items()},  # nbvjax's own: box, pill_bottle, bottle, mug
    }


def _write_primitives(names: list[str] | None, root: Path) -> list[Path]:
    """Each primitive's mesh as ``root/<name>/mesh.stl`` (the row's object name is the folder's)."""
    made = _primitives()
    unknown = sorted(set(names or ()) - set(made))
    if unknown:
        raise SystemExit(f"unknown primitives {unknown}; choose from {sorted(made)}")
    paths = []
    for name in names or list(made):
        path = root / name / "mesh.stl"
        path.parent.mkdir(parents=True, exist_ok=True)
        made[name]().export(path)
        paths.append(path)
    return paths


def _object_poses(parser: argparse.ArgumentParser, items: list[str]) -> dict[str, int]:
    """``--object-pose NAME=K ...`` as {NAME: K} (a parser error for an item that is not NAME=K, K >= 0)."""
    poses = {}
    for item in items:
        name, _, k = item.partition("=")
        if not name or not k.isdigit():
            parser.error(f"--object-pose takes NAME=K with K a non-negative integer, got {item!r}")
        poses[name] = int(k)
    return poses


def realism_preset(name: str):
    """The simulator of ``--realism``: ``ideal``, ``realistic``, or ``depth-artefacts`` (the realistic rig's
    sensor effects alone: disparity steps, flying pixels and dropout, with exact poses and no slip; a
    diagnosis of what the sensor costs apart from tracking)."""
    from nbvjax.sim import Realism

    if name == "ideal":
        return Realism.ideal()
    real = Realism.realistic()
    if name == "realistic":
        return real
    return Realism(
        disparity_step_px=real.disparity_step_px,
        flying_pixel_fraction=real.flying_pixel_fraction,
        dropout_fraction=real.dropout_fraction,
    )


def run_one(mesh_path: Path, gain: str, seed: int, args) -> dict:
    from nbvjax.cli import scan_robot_spec
    from nbvjax.scan import ScanConfig, ScanError, run_scan

    robot = scan_robot_spec(args.robot)
    config = ScanConfig(
        max_grasps=args.grasps,
        max_views=args.max_views,
        gain=gain,
        seed=seed,
        stop_coverage=args.stop_coverage,
        realism=realism_preset(args.realism),
        tracking=args.tracking,
        align_grasps=args.align_grasps,
        relocate=args.relocate,
        thin_walls=args.thin_walls,
        object_pose=args.object_pose.get(mesh_path.parent.name),
    ).for_robot(robot)
    rig = f"{args.realism}{'' if args.tracking else '-notrack'}{'' if args.thin_walls else '-nothin'}"
    if args.tracking and not args.align_grasps:
        rig += "-noalign"
    if args.tracking and args.relocate:
        rig += "-reloc"
    if args.robot != "wam":
        rig = f"{args.robot}-{rig}"
    out = Path(args.out) / f"{mesh_path.parent.name}-{gain}-seed{seed}-{rig}"
    start = time.perf_counter()
    try:
        result = run_scan(str(mesh_path), config, out=out, overwrite=True, progress=False, robot=robot)
    except ScanError as error:
        return dict(
            object=mesh_path.parent.name,
            gain=gain,
            seed=seed,
            rig=rig,
            object_pose=config.object_pose,
            error=str(error),
            seconds=time.perf_counter() - start,
        )
    st, m = result.state, result.metrics
    from nbvjax.report import views_to

    return dict(
        object=mesh_path.parent.name,
        gain=gain,
        seed=seed,
        coverage=m["coverage"],
        fscore_2mm=m["fscore_2mm"],
        fscore_5mm=m["fscore_5mm"],
        chamfer_mm=m["chamfer_mm"],
        views=len(st.views),
        grasps=len(st.grasps),
        views_to_95=views_to(st.views, 0.95),
        seconds=st.seconds,
        timings=st.timings,
        stop_reason=st.stop_reason,
        entropy=[v.mean_entropy for v in st.views],
        coverage_curve=[v.coverage for v in st.views],
        view_grasps=[v.grasp for v in st.views],
        truth_visible=m.get("truth_visible"),
        rig=rig,
        object_pose=config.object_pose,
        pose_error_mm=m.get("pose_error_mm"),
        pose_error_deg=m.get("pose_error_deg"),
        pose_error_p95_mm=m.get("pose_error_p95_mm"),
        hand_error_mm=m.get("hand_error_mm"),
        relative_pose_error_mm=m.get("relative_pose_error_mm"),
        relative_pose_error_p95_mm=m.get("relative_pose_error_p95_mm"),
        frames_rejected=m.get("frames_rejected"),
        frames_unregistered=m.get("frames_unregistered"),
        frames=sum(v.frames for v in st.views),
        before_alignment=m.get("before_alignment"),
        grasp_alignment=st.grasp_alignment,
        relocations=st.relocations,
        regrasp_models=st.regrasp_models,
    )


def _opt(value, spec: str) -> str:
    return "—" if value is None else format(value, spec)


def table(rows: list[dict]) -> str:
    """One row per scan. Rig: ``ideal`` (the simulator agrees with the planner: an upper bound) or
    ``realistic`` (``nbvjax.sim.Realism.realistic()``), ``-notrack`` without tracking; pose error: the
    median camera-position error of the fused frames (mm); rejected: frames registration did not fuse."""
    head = (
        "| object | gain | rig | coverage % | F@2mm | F@5mm | Chamfer mm | views | grasps | views to 95 % "
        "| pose err mm (p95) | rejected | s | integ / plan / IK / render / grasp / eval / track s |"
    )
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for r in rows:
        rig = r.get("rig", "ideal-notrack")
        if "error" in r:
            lines.append(f"| {r['object']} | {r['gain']} | {rig} | error: {r['error']} |" + " |" * 10)
            continue
        t = r["timings"]
        keys = ("integration", "planning", "ik", "rendering", "grasping", "evaluation", "tracking")
        split = " / ".join(f"{t.get(k, 0.0):.0f}" for k in keys)
        pose = f"{_opt(r.get('pose_error_mm'), '.2f')} ({_opt(r.get('pose_error_p95_mm'), '.2f')})"
        lines.append(
            f"| {r['object']} | {r['gain']} | {rig} | {100 * r['coverage']:.2f} | {r['fscore_2mm']:.3f} | "
            f"{r['fscore_5mm']:.3f} | {r['chamfer_mm']:.2f} | {r['views']} | {r['grasps']} | "
            f"{r['views_to_95'] if r['views_to_95'] else '—'} | {pose} | {_opt(r.get('frames_rejected'), 'd')} | "
            f"{r['seconds']:.0f} | {split} |"
        )
    return "\n".join(lines)


def views_table(rows: list[dict]) -> str:
    """Views until 95 % coverage per object and strategy: each seed's (— where never reached) and the mean
    over the seeds that reached it."""
    gains = list(dict.fromkeys(r["gain"] for r in rows))
    head = "| object | " + " | ".join(gains) + " |"
    lines = [head, "|" + "---|" * (len(gains) + 1)]
    for name in dict.fromkeys(r["object"] for r in rows):
        cells = []
        for gain in gains:
            runs = sorted(
                (r for r in rows if r["object"] == name and r["gain"] == gain and "error" not in r),
                key=lambda r: r["seed"],
            )
            counts = [r["views_to_95"] for r in runs]
            mean = _mean(counts)
            each = ", ".join(str(c) if c else "—" for c in counts)
            cells.append(f"{mean:.1f} ({each})" if mean is not None else f"not reached ({each})" if runs else "")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _summary(rows: list[dict]) -> dict:
    ok = [r for r in rows if "error" not in r]
    gains = list(dict.fromkeys(r["gain"] for r in rows))
    return dict(
        runs=len(rows),
        failed=len(rows) - len(ok),
        min_coverage=min((r["coverage"] for r in ok), default=None),
        min_fscore_2mm=min((r["fscore_2mm"] for r in ok), default=None),
        mean_views_to_95={g: _mean([r["views_to_95"] for r in ok if r["gain"] == g]) for g in gains},
        seconds=sum(r["seconds"] for r in rows),
        rigs=sorted({r.get("rig", "ideal-notrack") for r in rows}),
        max_pose_error_mm=max((r["pose_error_mm"] for r in ok if r.get("pose_error_mm") is not None), default=None),
        frames_rejected=sum(r.get("frames_rejected") or 0 for r in ok),
    )


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument(
        "--objects", nargs="*", default=None, help="YCB object names (default: all in ../shared/data/ycb)"
    )
    parser.add_argument("--gains", nargs="*", default=["information"], help="view strategies (nbvjax.scan.GAINS)")
    parser.add_argument("--grasps", type=int, default=3)
    parser.add_argument("--max-views", type=int, default=30)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="/tmp/nbvjax_ycb_runs")
    parser.add_argument("--quick", action="store_true", help="one object (the cracker box), the information gain")
    parser.add_argument(
        "--stop-coverage", type=float, default=None, help="end each scan at this coverage (view-count comparisons)"
    )
    parser.add_argument("--json", default=None, help="also write the rows to this JSON file")
    parser.add_argument(
        "--realism",
        choices=("ideal", "realistic", "depth-artefacts"),
        default="ideal",
        help="the simulator (nbvjax.sim.Realism presets; default ideal: its figures are an upper bound; "
        "depth-artefacts: the realistic sensor alone, exact poses)",
    )
    parser.add_argument("--tracking", action="store_true", help="register every frame to the model (nbvjax.tracking)")
    parser.add_argument(
        "--robot",
        default="wam",
        metavar="NAME_OR_TOML",
        help="the robot, as nbvjax scan --robot (wam, panda, panda_wrist: eye-in-hand, or a spec TOML)",
    )
    parser.add_argument(
        "--no-tracking", dest="tracking", action="store_false", help="fuse at the kinematic poses (default)"
    )
    parser.add_argument(
        "--no-align-grasps",
        dest="align_grasps",
        action="store_false",
        help="with --tracking, no grasp alignment at the end (ScanConfig.align_grasps=False)",
    )
    parser.add_argument(
        "--relocate",
        action="store_true",
        help="with --tracking, look at the put-down object before a re-grasp (ScanConfig.relocate=True)",
    )
    parser.add_argument(
        "--no-thin-walls",
        dest="thin_walls",
        action="store_false",
        help="fuse with the full band behind each measurement (ScanConfig.thin_walls=False)",
    )
    parser.add_argument(
        "--object-pose",
        nargs="*",
        default=[],
        metavar="NAME=K",
        help="stand object NAME in its K-th most probable stable pose (ScanConfig.object_pose; default: as its "
        "mesh stands)",
    )
    parser.add_argument(
        "--seeds",
        nargs="*",
        type=int,
        default=None,
        help="run every object and strategy with each seed (default: --seed)",
    )
    parser.add_argument(
        "--tables-from",
        nargs="*",
        default=None,
        metavar="JSON",
        help="print the tables of rows saved with --json; run nothing",
    )
    parser.add_argument(
        "--primitives",
        action="store_true",
        help="scan the made-up shapes of _primitives() instead of the YCB meshes; --objects picks among them",
    )
    args = parser.parse_args(argv)
    args.object_pose = _object_poses(parser, args.object_pose)
    if args.tables_from:
        rows = [row for path in args.tables_from for row in json.loads(Path(path).read_text())]
        print(table(rows))
        print()
        print(views_table(rows))
        if any(r.get("view_grasps") for r in rows):
            print()
            print(first_grasp_table(rows))
        if len({r["gain"] for r in rows}) > 1:
            print()
            print(paired_table(rows))
        print(json.dumps(_summary(rows)))
        return 0
    if not args.primitives and not DATA.is_dir():
        print(f"YCB meshes not found at {DATA} (shared data absent)", file=sys.stderr)
        return 2
    os.environ.setdefault("NBVJAX_JAX_CACHE", str(Path.home() / ".cache" / "nbvjax" / "jax"))
    import jax

    from nbvjax.compile_cache import enable_compilation_cache

    enable_compilation_cache()
    gains = args.gains
    if args.primitives:
        meshes = _write_primitives(args.objects, Path(args.out) / "primitives")
    else:
        names = args.objects or sorted(p.name for p in DATA.iterdir() if (p / "nontextured.stl").is_file())
        if args.quick:
            names, gains = ["003_cracker_box"], ["information"]
        meshes = [DATA / name / "nontextured.stl" for name in names]
    seeds = args.seeds if args.seeds else [args.seed]
    rows = []
    for mesh_path in meshes:
        for gain in gains:
            for seed in seeds:
                row = run_one(mesh_path, gain, seed, args)
                # Each scan compiles a few executables of its own shapes (its ray window, its trajectories'
                # frame counts), ~3000 memory mappings; kept for the whole sweep they reach Linux's default
                # vm.max_map_count (65530) after about 20 scans and XLA fails with "Cannot allocate memory".
                # The persistent compilation cache makes the recompiles this costs cheap.
                jax.clear_caches()
                rows.append(row)
                brief = {
                    k: row.get(k)
                    for k in (
                        "object",
                        "gain",
                        "seed",
                        "coverage",
                        "fscore_2mm",
                        "views",
                        "grasps",
                        "views_to_95",
                        "seconds",
                        "error",
                    )
                }
                print(json.dumps(brief), flush=True)
                if args.json:
                    Path(args.json).write_text(json.dumps(rows, indent=1))
    print(table(rows))
    if len(seeds) > 1 or len(gains) > 1:
        print()
        print(views_table(rows))
        print()
        print(first_grasp_table(rows))
    if len(gains) > 1:
        print()
        print(paired_table(rows))
    print(json.dumps(_summary(rows)))
    return 0


def _first_grasp(row: dict, target: float = 0.95):
    """(grasp, 1-based, in which ``target`` coverage was first reached or None; views of the first grasp up
    to that view; coverage after the last of them)."""
    curve, grasps = row["coverage_curve"], row["view_grasps"]
    reached = next((k for k, c in enumerate(curve) if c is not None and c >= target), None)
    end = len(curve) if reached is None else reached + 1
    first = sum(1 for g in grasps[:end] if g == 0)
    return (None if reached is None else grasps[reached] + 1), first, curve[first - 1] if first else None


def first_grasp_table(rows: list[dict]) -> str:
    """Per object and strategy: the grasp in which 95 % coverage was reached (each seed), and the means over
    the seeds of the first grasp's views up to 95 % and of the coverage after them (the grasp's end, or
    the view that reached 95 %). Rows without ``view_grasps`` (older JSON) are left out."""
    rows = [r for r in rows if "error" not in r and r.get("view_grasps")]
    gains = list(dict.fromkeys(r["gain"] for r in rows))
    head = (
        "| object | " + " | ".join(f"{g}: grasp reaching 95 % · first-grasp views · coverage %" for g in gains) + " |"
    )
    lines = [head, "|" + "---|" * (len(gains) + 1)]
    for name in dict.fromkeys(r["object"] for r in rows):
        cells = []
        for gain in gains:
            runs = sorted((r for r in rows if r["object"] == name and r["gain"] == gain), key=lambda r: r["seed"])
            stats = [_first_grasp(r) for r in runs]
            grasps = ", ".join(str(g) if g else "—" for g, _, _ in stats)
            views, cover = _mean([v for _, v, _ in stats]), _mean([c for _, _, c in stats])
            cells.append(f"({grasps}) · {views:.1f} · {100 * cover:.1f}" if stats and cover is not None else "")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def paired_table(rows: list[dict], reference: str = "information") -> str:
    """``reference`` against every other strategy, paired by (object, seed): in how many runs it needed
    fewer, as many or more views until 95 % coverage, the mean difference (other - reference), on how many
    objects its mean over the seeds was lower, and the one-sided Wilcoxon signed-rank p-value for "the
    other strategy needs more views" (ties dropped). A pair where a strategy never reached 95 % counts for
    the one that did and is left out of the mean and the test."""
    from scipy.stats import wilcoxon

    ok = [r for r in rows if "error" not in r]
    views = {(r["gain"], r["object"], r["seed"]): r["views_to_95"] for r in ok}
    head = (
        f"| {reference} against | pairs | {reference} fewer / same / more | mean difference (views) "
        "| objects with a lower mean | Wilcoxon p (one-sided) |"
    )
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for other in dict.fromkeys(r["gain"] for r in ok):
        if other == reference:
            continue
        keys = sorted({(o, s) for g, o, s in views if g == other} & {(o, s) for g, o, s in views if g == reference})
        ref, oth = [views[(reference, *k)] for k in keys], [views[(other, *k)] for k in keys]
        fewer = sum(1 for a, b in zip(ref, oth) if a is not None and (b is None or a < b))
        more = sum(1 for a, b in zip(ref, oth) if b is not None and (a is None or b < a))
        diffs = [b - a for a, b in zip(ref, oth) if a is not None and b is not None]
        objects = list(dict.fromkeys(o for o, _ in keys))
        lower = 0
        for name in objects:
            mine = [a for (o, _), a in zip(keys, ref) if o == name]
            theirs = [b for (o, _), b in zip(keys, oth) if o == name]
            mean_mine, mean_theirs = _mean(mine), _mean(theirs)
            lower += int(mean_mine is not None and (mean_theirs is None or mean_mine < mean_theirs))
        p = wilcoxon(diffs, alternative="greater").pvalue if any(diffs) else float("nan")  # type: ignore[attr-defined]
        mean = f"{_mean(diffs):+.2f}" if diffs else "—"
        lines.append(
            f"| {other} | {len(keys)} | {fewer} / {len(keys) - fewer - more} / {more} | "
            f"{mean} | {lower} of {len(objects)} | {p:.2g} |"
        )
    return "\n".join(lines)


def _mean(values):
    values = [v for v in values if v is not None]
    return sum(values) / len(values) if values else None


if __name__ == "__main__":
    sys.exit(main())
