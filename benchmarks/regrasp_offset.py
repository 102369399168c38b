"""How far the object in the hand is from where the scan believes it, after every grasp and view (a
diagnostic for issue 18: it reads the simulator's truth, which the loop never does).

    python benchmarks/regrasp_offset.py [--object PATH_OR_NAME] [--grasps 3] [--views-per-grasp 2]

Runs a realistic, tracked scan step by step and prints, after each grasp and each view, the motion E
between the believed and the true object-in-hand pose (both in the true mesh's frame; the model's frame
mapped by its first fused frame's known error): how far E moves the object's centre (mm) and its angle.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from nbvjax.scan import ScanConfig, Scanner, ScanState
from nbvjax.sim import Realism
from nbvjax.sim.truth import rotation_angle_deg

DEFAULT_OBJECT = str(
    Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "ycb" / "003_cracker_box" / "nontextured.stl"
)


def hand_offset(scanner: Scanner, state: ScanState) -> tuple[float, float] | None:
    """(mm at the object's centre, degrees) between the believed and the true object in the hand, or None
    before the first fused frame or while the object is not held."""
    truth, rig = scanner.truth, scanner.rig
    first = state.first_fused_frame()
    T_true = getattr(rig, "T_hand_obj", None)
    if truth is None or first is None or T_true is None or state.T_hand_obj is None:
        return None
    believed = state.hand_from_object() @ np.linalg.inv(truth.model_to_mesh(first))  # T_hand_mesh, believed
    E = np.linalg.inv(T_true) @ believed
    centre = np.asarray(truth.mesh.bounds, np.float64).mean(axis=0)
    return float(np.linalg.norm(E[:3, :3] @ centre + E[:3, 3] - centre) * 1000), float(rotation_angle_deg(E[:3, :3]))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--object", default=DEFAULT_OBJECT)
    parser.add_argument("--grasps", type=int, default=3)
    parser.add_argument("--views-per-grasp", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    config = ScanConfig(
        realism=Realism.realistic(),
        tracking=True,
        max_grasps=args.grasps,
        max_views_per_grasp=args.views_per_grasp,
        max_views=args.grasps * args.views_per_grasp,
        seed=args.seed,
    )
    scanner = Scanner(args.object, config)
    state = scanner.new_state()
    rows = []
    while not state.done:
        grasps, views = len(state.grasps), len(state.views)
        scanner.step(state)
        event = "grasp" if len(state.grasps) != grasps else "view" if len(state.views) != views else None
        offset = hand_offset(scanner, state) if event else None
        if offset is not None:
            row = dict(event=event, grasp=len(state.grasps) - 1, view=len(state.views), mm=offset[0], deg=offset[1])
            rows.append(row)
            print(
                f"after {event:5s} (grasp {row['grasp']}, {row['view']} views): {offset[0]:.1f} mm, {offset[1]:.2f} deg"
            )
    print(json.dumps(dict(object=scanner.object_name, stop_reason=state.stop_reason, rows=rows)))


if __name__ == "__main__":
    main()
