"""How well does a view's predicted quality foretell the coverage it really adds? (one scan state)

Scan one YCB object with its first grasp until ``--views`` views are taken (information gain, the
scan's defaults), then, for every candidate view Alg. 1 would consider next (allowed by t_theta and
reachable), take it in simulation from a copy of that state and measure the coverage it adds: with
the frame at the candidate alone ("end") and with every frame fused along the move there ("move", as
the scan does). Next to that, each candidate's predicted value under

* ``information``: eq. (9) as the planner scores it, and ``hole part``, the share of it from rays that
  hit hole-filled (never observed) surface;
* ``planetarium``: the visible hole-filled area (m^2).

Prints Pearson and Spearman correlations between them, the candidate each strategy would choose (best
score = quality - alpha_cost x cost) with the coverage it adds, the best candidate in hindsight, and
where the still uncovered truth surface lies relative to the hand. Truth surface is "uncovered" when
it is more than 2 voxels from observed model surface (``nbvjax.metrics.covered_samples``). Ends with
one JSON line (the summary; ``--json`` also writes every candidate's row).

    python benchmarks/view_oracle.py --object 003_cracker_box --seed 1 --views 4
    python benchmarks/view_oracle.py --quick     # 2 views, the 8 best candidates by eq. (9) (3–4 minutes)
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
from pathlib import Path

import numpy as np

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "ycb"


def _hole_part(terms, key=None):
    """Eq. (9) restricted to rays whose hit is hole-filled surface."""
    import jax.numpy as jnp

    return jnp.sum(jnp.where(terms.hole_filled, terms.pixel_gain(), 0.0), axis=-1)


def _covered(scanner, state, n_samples: int):
    """Truth samples (n, 3, object frame) and which of them observed model surface covers (the samples
    and rule of the scan's coverage)."""
    from nbvjax.metrics import covered_samples
    from nbvjax.surface import extract_mesh

    return covered_samples(
        scanner.mesh, extract_mesh(state.volume), float(state.volume.voxel_size), n_samples=n_samples
    )


def _hand_in_object_frame(scanner, state, q):
    """The planner's hand and wrist occluder at joints ``q``, in the object frame of the current grasp."""
    import jax.numpy as jnp
    import jaxlie

    from nbvjax.geometry import transform_occluder
    from nbvjax.geometry.manipulator import manipulator_occluder
    from nbvjax.kinematics import link_poses

    q = jnp.asarray(q, jnp.float32)
    T_root_hand = np.asarray(link_poses(scanner.robot, q, ("bhand_grasp",))[0], np.float64)
    T_obj_root = np.linalg.inv(np.asarray(state.T_hand_obj)) @ np.linalg.inv(T_root_hand)
    return transform_occluder(
        jaxlie.SE3.from_matrix(jnp.asarray(T_obj_root, jnp.float32)), manipulator_occluder(scanner.robot, q)
    )


def _hand_distance(scanner, state, points):
    """Signed distance (m) of object-frame points to the hand and wrist at the state's joints."""
    import jax.numpy as jnp

    occluder = _hand_in_object_frame(scanner, state, state.q)
    return np.asarray(occluder.signed_distance(jnp.asarray(points, jnp.float32)), np.float64)


def _model_rays_to(scanner, state, table, i, points) -> dict:
    """What the planner's model predicted, from candidate ``i``, along the rays to object-frame ``points``:
    per exclusion reason the number of points, how many rays hit hole-filled surface, and the median of
    (model hit depth - point depth) in mm over the rays that hit anything."""
    import jax.numpy as jnp

    from nbvjax.gain import NO_HIT, REASONS, gain_image
    from nbvjax.raycast import surface_field
    from nbvjax.surface import is_hole_filled

    stride = scanner.config.stride
    T = np.asarray(table.T_obj_cam[i], np.float64)
    image = gain_image(
        surface_field(state.volume),
        jnp.asarray(T, jnp.float32),
        scanner.sensor,
        _hand_in_object_frame(scanner, state, table.q[i]),
        stride=stride,
    )
    intr = scanner.sensor.intrinsics
    p = (np.asarray(points, np.float64) - T[:3, 3]) @ T[:3, :3]  # camera frame
    rows, cols = np.asarray(image.reason).shape
    r = np.clip(np.floor((intr.fy * p[:, 1] / p[:, 2] + intr.cy + 0.5) / stride).astype(int), 0, rows - 1)
    c = np.clip(np.floor((intr.fx * p[:, 0] / p[:, 2] + intr.cx + 0.5) / stride).astype(int), 0, cols - 1)
    reason = np.asarray(image.reason)[r, c]
    hit = reason != NO_HIT
    depth_gap = (np.asarray(image.depth)[r, c] - p[:, 2])[hit]
    return dict(
        points=len(p),
        by_reason={name: int(np.sum(reason == k)) for k, name in enumerate(REASONS)},
        hole_filled=int(np.sum(is_hole_filled(np.asarray(image.variance)[r, c]))),
        median_depth_gap_mm=float(1e3 * np.median(depth_gap)) if depth_gap.size else None,
    )


def _ranks(x):
    return np.argsort(np.argsort(x)).astype(np.float64)


def _correlations(columns: dict) -> dict:
    names = list(columns)
    X = np.array([columns[n] for n in names])
    pearson = np.corrcoef(X)
    spearman = np.corrcoef(np.array([_ranks(x) for x in X]))
    return {"names": names, "pearson": pearson.round(3).tolist(), "spearman": spearman.round(3).tolist()}


def _matrix_text(title: str, names: list, M: list) -> str:
    width = max(len(n) for n in names)
    lines = [title, " " * (width + 2) + "  ".join(f"{n:>{width}}" for n in names)]
    lines += [f"{n:>{width}}  " + "  ".join(f"{v:>{width}.2f}" for v in row) for n, row in zip(names, M)]
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--object", default="003_cracker_box", help="YCB object name (../shared/data/ycb) or mesh path")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--views", type=int, default=4, help="views of the first grasp taken before the candidates are compared"
    )
    parser.add_argument(
        "--candidates",
        type=int,
        default=None,
        help="take only this many candidates, the best by eq. (9) score, plus planetarium's choice (default: all)",
    )
    parser.add_argument("--quick", action="store_true", help="--views 2 --candidates 8")
    parser.add_argument("--json", default=None, help="also write every candidate's row to this JSON file")
    args = parser.parse_args(argv)
    if args.quick:
        args.views, args.candidates = 2, 8
    if args.views < 1:
        parser.error(f"--views must be >= 1, got {args.views}")
    if args.candidates is not None and args.candidates < 2:
        parser.error(f"--candidates must be >= 2 (correlations need two), got {args.candidates}")
    path = Path(args.object)
    if not path.is_file():
        path = DATA / args.object / "nontextured.stl"
    if not path.is_file():
        print(f"object {args.object!r}: neither a mesh file nor a YCB object in {DATA}", file=sys.stderr)
        return 2

    from nbvjax.scan import ScanConfig, Scanner

    config = ScanConfig(max_grasps=1, seed=args.seed)
    scanner = Scanner(str(path), config)
    state = scanner.new_state()
    while len(state.views) < args.views and not state.done:
        scanner.step(state)
    if len(state.views) < args.views or state.phase != "views":
        print(
            f"the first grasp ended after {len(state.views)} views "
            f"({state.stop_reason or state.phase}); nothing to compare",
            file=sys.stderr,
        )
        return 1

    points, covered_before = _covered(scanner, state, config.n_eval_samples)
    uncovered = ~covered_before
    base = float(covered_before.mean())
    selections = {
        name: scanner.plan_view(state, gain=gain)
        for name, gain in (("information", "information"), ("hole part", _hole_part), ("planetarium", "planetarium"))
    }
    table = selections["information"].table
    eligible = np.flatnonzero(np.asarray(table.allowed) & np.asarray(table.reachable))
    cost = np.asarray(table.motion_cost, np.float64)
    alpha = config.alpha_cost
    if args.candidates is not None and len(eligible) > args.candidates:
        score = np.asarray(table.quality, np.float64)[eligible] - alpha * cost[eligible]
        best = eligible[np.argsort(-score)[: args.candidates]]
        planetarium_choice = eligible[np.argmax(np.asarray(selections["planetarium"].table.quality)[eligible])]
        eligible = np.unique(np.append(best, planetarium_choice))
    rows, covered_by_end = [], {}
    for i in eligible:
        q_to = np.asarray(table.q[i], np.float64)
        end, move = copy.deepcopy(state), copy.deepcopy(state)
        scanner.fuse_motion(end, q_to, q_from=q_to)
        scanner.fuse_motion(move, q_to)
        covered_by_end[int(i)] = _covered(scanner, end, config.n_eval_samples)[1]
        row = dict(
            index=int(i),
            cost_s=float(cost[i]),
            added_end=float(covered_by_end[int(i)].mean()) - base,
            added_move=float(_covered(scanner, move, config.n_eval_samples)[1].mean()) - base,
        )
        row.update({name: float(np.asarray(sel.table.quality)[i]) for name, sel in selections.items()})
        rows.append(row)
        print(json.dumps(row), flush=True)

    columns = {
        n: np.array([r[n] for r in rows])
        for n in ("information", "hole part", "planetarium", "added_end", "added_move")
    }
    corr = _correlations(columns)
    hand = _hand_distance(scanner, state, points[uncovered])
    near, beside = (
        (float(np.mean(hand < 0.01)), float(np.mean((hand >= 0.01) & (hand < 0.03)))) if hand.size else (0.0, 0.0)
    )
    print()
    print(
        f"{path.parent.name if path.name == 'nontextured.stl' else path.name}, seed {args.seed}: "
        f"coverage {100 * base:.2f} % after "
        f"{len(state.views)} views; {len(rows)} candidates"
    )
    print(
        f"uncovered truth surface: {100 * uncovered.mean():.2f} % of the area; of it {100 * near:.0f} % within 1 cm "
        f"of the hand, {100 * beside:.0f} % within 1-3 cm"
    )
    print(_matrix_text("Pearson", corr["names"], corr["pearson"]))
    print(_matrix_text("Spearman", corr["names"], corr["spearman"]))
    by = {r["index"]: r for r in rows}
    choices = {}
    for name in ("information", "planetarium"):
        q = columns[name]
        score = q - alpha * np.array([r["cost_s"] for r in rows]) if name == "information" else q
        k = rows[int(np.argmax(score))]["index"]
        choices[name] = k
        r = by[k]
        share = f", hole part {r['hole part'] / r['information']:.0%} of its eq. (9)" if r["information"] > 0 else ""
        print(
            f"{name} would take candidate {k}: adds {100 * r['added_move']:.2f} % "
            f"(end frame alone {100 * r['added_end']:.2f} %){share}"
        )
    best = max(rows, key=lambda r: r["added_move"])
    print(
        f"best in hindsight: candidate {best['index']}: adds {100 * best['added_move']:.2f} % "
        f"(end frame {100 * best['added_end']:.2f} %), "
        f"eq. (9) {best['information']:.4f}, "
        f"rank {int(np.sum(columns['information'] > best['information'])) + 1} of {len(rows)} by eq. (9)"
    )
    # The surface the best view revealed: where the model put it, and why eq. (9) did (not) count it.
    model_rays = _model_rays_to(scanner, state, table, best["index"], points[uncovered & covered_by_end[best["index"]]])
    print(
        f"its end frame covers {model_rays['points']} truth samples that were uncovered; "
        f"along their rays the model predicted: "
        f"{model_rays['by_reason']}, {model_rays['hole_filled']} on hole-filled surface, the model's hit a median "
        f"{abs(model_rays['median_depth_gap_mm']):.1f} mm "
        f"{'nearer than' if model_rays['median_depth_gap_mm'] < 0 else 'beyond'} "
        f"the truth"
        if model_rays["median_depth_gap_mm"] is not None
        else f"its end frame covers {model_rays['points']} truth samples that were uncovered"
    )
    summary = dict(
        object=str(path),
        seed=args.seed,
        views=len(state.views),
        coverage=base,
        candidates=len(rows),
        correlations=corr,
        choices={name: dict(index=k, added_move=by[k]["added_move"]) for name, k in choices.items()},
        best=dict(index=best["index"], added_move=best["added_move"]),
        uncovered=float(uncovered.mean()),
        uncovered_within_1cm_of_hand=near,
        best_view_model_rays=model_rays,
    )
    if args.json:
        Path(args.json).write_text(json.dumps(dict(summary, rows=rows)))
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
