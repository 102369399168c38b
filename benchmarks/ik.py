"""IK throughput: nbvjax.solve_ik vs pytorch-kinematics PseudoInverseIK, same targets and seeds, this CPU.

Targets: FK of random in-limit WAM configurations (bhand_grasp frame); seeds: the same S random in-limit
configurations for every target in both solvers. Success: <= 1 mm and <= 0.01 rad. Compile time is
reported separately; each library's time is the median of ``--repeats`` warm runs; the last line is JSON.
pk runs with 1 torch thread by default (--pk-threads): with
torch's default 2 OpenMP threads on this shared 2-core machine pk was 10-40x slower (oversubscription), which
made earlier ratios look far better than they are.
"""

import argparse
import json
import time

import numpy as np


def _parse_args():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="one timed run per library (default: median of 3)")
    ap.add_argument("--targets", type=int, default=1000)
    ap.add_argument("--seeds", type=int, default=8)
    ap.add_argument("--repeats", type=int, default=None)
    ap.add_argument("--max-steps", type=int, default=None, help="LM steps per attempt (default: solve_ik's)")
    ap.add_argument(
        "--pk-threads",
        type=int,
        default=1,
        help="torch threads for pk (0: torch default). On this shared 2-core machine the default (2) "
        "OpenMP threads oversubscribe and pk runs ~10-40x slower, so 1 is the fair setting",
    )
    return ap.parse_args()


def _timed(f, reps):
    """(output, median wall seconds, its CPU seconds) over ``reps`` calls of ``f``."""
    runs = []
    for _ in range(reps):
        t0, c0 = time.perf_counter(), time.process_time()
        out = f()
        runs.append((time.perf_counter() - t0, time.process_time() - c0))
    wall, cpu = sorted(runs)[len(runs) // 2]
    return out, wall, cpu


def _problem(n, n_seeds):
    """The WAM robot, its URDF path, joint limits, shared seeds and n reachable bhand_grasp targets."""
    from nbvjax import Robot, forward_kinematics
    from nbvjax.robots import wam_bhand_urdf_path

    path = wam_bhand_urdf_path()
    robot = Robot.from_urdf(path)
    rng = np.random.default_rng(0)
    lo, hi = np.asarray(robot.lower), np.asarray(robot.upper)
    q = (lo + (hi - lo) * rng.uniform(size=(n, robot.num_joints))).astype(np.float32)
    seeds = (lo + (hi - lo) * rng.uniform(size=(n_seeds, robot.num_joints))).astype(np.float32)
    T = np.asarray(forward_kinematics(robot, q))[:, robot.link_index("bhand_grasp")]
    return robot, path, lo, hi, seeds, T


def _run_nbvjax(args, robot, seeds, T, reps):
    """Time solve_ik; print its line; return (median wall s, CPU s, compile s, success rate)."""
    import jax

    from nbvjax.kinematics import solve_ik

    n = args.targets
    kw = {} if args.max_steps is None else {"max_steps": args.max_steps}
    t0 = time.perf_counter()
    res = solve_ik(robot, "bhand_grasp", T, seeds, **kw)
    jax.block_until_ready(res)
    first = time.perf_counter() - t0
    res, run, cpu = _timed(lambda: jax.block_until_ready(solve_ik(robot, "bhand_grasp", T, seeds, **kw)), reps)
    ok = float(np.mean(np.asarray(res.success)))
    print(
        f"nbvjax  : {n} targets x {args.seeds} seeds (+ rescue seeds), median of {reps}: {run:.3f} s "
        f"({n / run:.0f} solutions/s; CPU time {cpu:.3f} s), compile {first - run:.1f} s, success {ok:.4f}"
    )
    return run, cpu, first - run, ok


def _run_pk(args, robot, path, lo, hi, seeds, T, reps):
    """Time pytorch-kinematics' PseudoInverseIK on the same targets and seeds, scored by the same criterion;
    print its line; return (median wall s, CPU s, warm-up s, success rate, torch threads)."""
    import pytorch_kinematics as pk
    import torch

    n = args.targets
    if args.pk_threads > 0:
        torch.set_num_threads(args.pk_threads)
    chain = pk.build_serial_chain_from_urdf(open(path).read(), "bhand_grasp")
    arm = [robot.joint_index(j) for j in chain.get_joint_parameter_names()]
    lim = torch.tensor(np.stack([lo[arm], hi[arm]], 1), dtype=torch.float32)
    ik = pk.PseudoInverseIK(
        chain,
        max_iterations=50,
        retry_configs=torch.tensor(seeds[:, arm]),
        joint_limits=lim,
        early_stopping_any_converged=True,
    )
    Tt = pk.Transform3d(matrix=torch.tensor(T))
    # Warm-up on the same targets: pk torch.compiles its FK/Jacobian/step kernels per batch shape.
    t0 = time.perf_counter()
    ik.solve(Tt)
    pk_first = time.perf_counter() - t0
    sol, pk_run, pk_cpu = _timed(lambda: ik.solve(Tt), reps)
    # Score pk with the same criterion, from FK of its best retry.
    qs = sol.solutions.numpy()  # (n, S, 7)
    # pk's own FK of its solutions (same bhand_grasp frame; FK agreement is tested in test_kinematics_fk).
    fk = chain.forward_kinematics(torch.tensor(qs.reshape(-1, len(arm))))
    assert isinstance(fk, pk.Transform3d)  # a serial chain's end frame (end_only=True)
    Ts = fk.get_matrix().numpy().reshape(n, -1, 4, 4)
    pos = np.linalg.norm(Ts[..., :3, 3] - T[:, None, :3, 3], axis=-1)
    rot = np.arccos(np.clip((np.einsum("nsij,nij->ns", Ts[..., :3, :3], T[:, :3, :3]) - 1) / 2, -1, 1))
    inlim = np.all((qs >= lo[arm] - 1e-6) & (qs <= hi[arm] + 1e-6), axis=-1)
    pk_ok = float(np.mean(np.any((pos <= 1e-3) & (rot <= 0.01) & inlim, axis=1)))
    print(
        f"pk      : {pk_run:.3f} s ({n / pk_run:.0f} solutions/s; CPU time {pk_cpu:.3f} s), compile/warm-up "
        f"{pk_first - pk_run:.1f} s, success {pk_ok:.4f} (in limits, same criterion)"
    )
    return pk_run, pk_cpu, pk_first - pk_run, pk_ok, torch.get_num_threads()


def main():
    args = _parse_args()
    n = args.targets
    reps = args.repeats or (1 if args.quick else 3)

    t_start = time.perf_counter()
    import jax

    robot, path, lo, hi, seeds, T = _problem(n, args.seeds)
    run, cpu, compile_s, ok = _run_nbvjax(args, robot, seeds, T, reps)
    pk_run, pk_cpu, pk_compile_s, pk_ok, threads = _run_pk(args, robot, path, lo, hi, seeds, T, reps)
    out = {
        "targets": n,
        "seeds": args.seeds,
        "repeats": reps,
        "solutions_per_s": n / run,
        "success_rate": ok,
        "compile_s": compile_s,
        "pk_solutions_per_s": n / pk_run,
        "pk_success_rate": pk_ok,
        "ratio_vs_pk": pk_run / run,
        "pk_compile_s": pk_compile_s,
        "cpu_s": cpu,
        "pk_cpu_s": pk_cpu,
        "ratio_vs_pk_cpu": pk_cpu / cpu,
        "total_wall_s": time.perf_counter() - t_start,
        "device": str(jax.devices()[0]),
        "torch_threads": threads,
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
