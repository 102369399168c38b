"""Approach and finger closing against a distance field: the two search cores and :func:`close_fingers`.

Both cores are pure jnp with static loop counts, usable eagerly with any callable (``python_loop``) or
under jit (``jax_loop``). A primitive sample point touches when ``field(point) - radius <= 0`` (signed
distances in metres, positive outside the object). Closure: a scan of the proximal angle from 0 (open) to
the joint limit, then bisection between the last free and the first touching angle, for all fingers (and,
vmapped, all candidates) at once.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from nbvjax._checks import require
from nbvjax.grasps.hand import hand_model, hand_tables, interp_fingers, transform_points
from nbvjax.grasps.inputs import check_sdf, rigid64
from nbvjax.kinematics import Robot
from nbvjax.kinematics.fk import check_q
from nbvjax.robots import BH_PROXIMAL_MAX, BH_SPREAD_MAX, HAND_FINGER_JOINTS

__all__ = ["approach_until_contact", "close_fingers", "close_until_contact", "host_field", "jax_loop", "python_loop"]


def python_loop(n, body, init):
    """``body(i, carry)`` for i in range(n), eagerly (callables that are not traceable)."""
    for i in range(n):
        init = body(i, init)
    return init


def jax_loop(n, body, init):
    """``body(i, carry)`` for i in range(n) as a ``lax.fori_loop`` (under jit)."""
    return jax.lax.fori_loop(0, n, body, init)


def approach_until_contact(field_fn, pts_hand, radius, R, c, a, s_max, n_steps: int, n_bisect: int, loop=python_loop):
    """Slide the hand (points ``pts_hand`` (P, 3) in the grasp frame, rotation R, grasp z = a) along the
    line ``c - s a`` from s = s_max towards s = 0 until it first touches (field - radius <= 0).

    Returns (s, ok): the largest-s free position just before contact (within s_max / n_steps / 2**n_bisect)
    and whether a contact was found after a free start.
    """
    pts = transform_points(R, c, pts_hand)  # grasp frame at s = 0
    s_grid = s_max * (1.0 - jnp.arange(n_steps + 1, dtype=jnp.float32) / n_steps)
    d = jnp.min(field_fn(pts[None] - s_grid[:, None, None] * a) - radius, axis=-1)  # (n+1,)
    hit = d <= 0
    first = jnp.argmax(hit)
    ok = jnp.any(hit) & (first > 0)
    lo = s_grid[jnp.maximum(first - 1, 0)]  # free
    hi = s_grid[first]  # touching

    def bisect(_, lh):
        lo, hi = lh
        mid = 0.5 * (lo + hi)
        touch = jnp.min(field_fn(pts - mid * a) - radius) <= 0
        return jnp.where(touch, lo, mid), jnp.where(touch, mid, hi)

    lo, _ = loop(n_bisect, bisect, (lo, hi))
    return lo, ok


def close_until_contact(
    field_fn, finger_pts_fn, radius, max_angle: float, n_steps: int, n_bisect: int, loop=python_loop
):
    """Close F fingers (F = ``radius.shape[0]``: three for the BarrettHand) from 0 until each first touches;
    ``finger_pts_fn(angles (..., F))`` gives their points (..., F, Pm, 3) in the field's frame, ``radius``
    (F, Pm). Returns (angles (F,), touched (F,)): the first touching angle found by scan + bisection, or
    ``max_angle`` for a finger that touches nothing. (``nbvjax.hands.ParallelHand`` closes its coupled
    jaws with F = 1 and a closing fraction for the angle.)"""
    grid = jnp.linspace(0.0, max_angle, n_steps + 1, dtype=jnp.float32)
    n_fingers = jnp.shape(radius)[0]
    d = jnp.min(
        field_fn(finger_pts_fn(jnp.broadcast_to(grid[:, None], (n_steps + 1, n_fingers)))) - radius, axis=-1
    )  # (n+1, F)
    hit = d <= 0
    first = jnp.argmax(hit, axis=0)
    touched = jnp.any(hit, axis=0)
    lo, hi = grid[jnp.maximum(first - 1, 0)], grid[first]

    def bisect(_, lh):
        lo, hi = lh
        mid = 0.5 * (lo + hi)
        touch = jnp.min(field_fn(finger_pts_fn(mid)) - radius, axis=-1) <= 0
        return jnp.where(touch, lo, mid), jnp.where(touch, mid, hi)

    _, hi = loop(n_bisect, bisect, (lo, hi))
    angles = jnp.where(touched, jnp.where(first == 0, 0.0, hi), max_angle)
    return angles, touched


def host_field(sdf):
    """Wrap a NumPy/JAX callable ``sdf((N, 3)) -> (N,)`` to map (..., 3) jnp arrays (eager use only)."""

    def f(p):
        p = np.asarray(p, np.float64)
        out = np.asarray(sdf(p.reshape(-1, 3)), np.float64).reshape(p.shape[:-1])
        return jnp.asarray(out, jnp.float32)

    return f


def _check_closing(robot: Robot, q, spread, steps, bisections, max_angle) -> float:
    """The checked spread (rad): ``spread``, or the value in ``q`` when None."""
    if spread is None:
        spread = float(q[robot.joint_index(HAND_FINGER_JOINTS[0])])
    require(
        np.isfinite(spread) and 0.0 <= spread <= BH_SPREAD_MAX + 1e-6, f"spread must be in [0, pi] rad, got {spread}"
    )
    require(
        isinstance(steps, int) and steps >= 1 and isinstance(bisections, int) and bisections >= 0,
        f"steps must be a positive int and bisections a non-negative int, got {steps!r}, {bisections!r}",
    )
    require(
        0 < max_angle <= BH_PROXIMAL_MAX + 1e-6, f"max_angle must be in (0, {BH_PROXIMAL_MAX:.4f}] rad, got {max_angle}"
    )
    return spread


def close_fingers(
    robot: Robot,
    q,
    T_frame_hand,
    sdf,
    *,
    spread: float | None = None,
    steps: int = 48,
    bisections: int = 12,
    max_angle: float = BH_PROXIMAL_MAX,
    samples_per_link: int = 8,
    table_z: float | None = None,
) -> np.ndarray:
    """Close the BarrettHand's fingers until they touch the surface ``sdf`` (zero level set).

    Args:
        robot: the WAM + BarrettHand robot (``nbvjax.robots``).
        q: (dof,) configuration; only its hand spread is used (when ``spread`` is None): finger poses are
            taken relative to ``bhand_grasp``.
        T_frame_hand: (4, 4) pose of ``bhand_grasp`` in the frame of ``sdf``.
        sdf: callable, points (N, 3) in that frame (m, float64 NumPy) -> signed distance (N,), positive
            outside. NumPy or JAX functions both work (it is called eagerly).
        spread: hand spread (rad, 0..pi); default the value in ``q``.
        steps, bisections: the proximal angle is scanned at ``steps + 1`` angles from 0 to ``max_angle``,
            then bisected ``bisections`` times between the last free and the first touching angle.
        table_z: the height (m, z of the frame of ``sdf``) of a table top the fingers stop on as on the
            surface (a finger that reaches it first rests there); None: ``sdf`` alone.

    Returns (4,) float64 ``HAND_FINGER_JOINTS`` values: spread and each finger's proximal angle at first
    contact (its links at ``sdf - radius <= 0`` within the bisection resolution); 0 for a finger already
    touching when open, ``max_angle`` for one that touches nothing. All fingers are searched at once.
    """
    q = np.asarray(check_q(robot, q), np.float64)
    require(q.ndim == 1, f"q must have shape ({robot.num_joints},), got {q.shape}")
    T = rigid64(T_frame_hand, "T_frame_hand")
    check_sdf(sdf)
    spread = _check_closing(robot, q, spread, steps, bisections, max_angle)
    if table_z is not None:
        require(np.isfinite(table_z), f"table_z must be a finite height (m) or None, got {table_z!r}")
        surface, top = sdf, float(table_z)
        sdf = lambda p: np.minimum(np.asarray(surface(p), np.float64), np.asarray(p, np.float64)[..., 2] - top)
    model = hand_model(robot, samples_per_link)
    R, t = jnp.asarray(T[:3, :3], jnp.float32), jnp.asarray(T[:3, 3], jnp.float32)
    radius = model.moving_radius.reshape(3, -1)
    table, _ = hand_tables(model, jnp.float32(spread))
    pts_fn = lambda ang: transform_points(R, t, interp_fingers(table, ang))
    angles, _ = close_until_contact(host_field(sdf), pts_fn, radius, float(max_angle), steps, bisections)
    return np.concatenate([[spread], np.asarray(angles, np.float64)])
