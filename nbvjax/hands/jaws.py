"""A parallel gripper read from a URDF: its two jaws, their joints and stroke, sampled in the grasp frame.

Each jaw is the link moved by one prismatic finger joint (an actuated joint or a mimic of one) and its
descendants on fixed joints; its geometry is their URDF collision capsules and boxes. A jaw's *opening* is
its finger joint's value (m): ``value = multiplier * q[source] + offset`` (the URDF mimic). The open end of
the joints' range is the one where the two jaws are further apart. Everything here runs once, on the host
(NumPy, float64), and raises :class:`HandError` (a ValueError naming the spec key and the link or joint)
for a hand that cannot close: not two prismatic finger joints, a joint with zero stroke, jaws that do not
approach each other, or a jaw without collision geometry.

Frames: the grasp frame ``grasp_link`` (its z the approach direction); metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np

from nbvjax.hands.sampling import has_geometry, link_samples
from nbvjax.kinematics import Robot, link_poses
from nbvjax.kinematics.joint_types import FIXED, PRISMATIC

__all__ = ["HandError", "JawGeometry", "jaw_geometry"]


class HandError(ValueError):
    """A hand that cannot be built or cannot close; ``key`` names the RobotSpec key at fault
    (``grasp_link``, ``finger_joints`` or ``hand_links``)."""

    def __init__(self, key: str, message: str):
        self.key = key
        self.detail = message
        super().__init__(f"{key}: {message}")


@dataclass(frozen=True)
class JawGeometry:
    """The two jaws (index 0 and 1, in ``finger_joints`` order) of a parallel gripper, grasp frame, float64.

    ``joints`` (2,) the finger joint per jaw; ``links`` (2,) tuple of the links moving with each jaw;
    ``sources`` (2,) the actuated joint driving each (the same one for a mimic pair); ``multiplier``,
    ``offset`` (2,) the mimic map; ``source_open``, ``source_closed`` (2,) the source joints' values open
    and closed; ``open``, ``closed`` (2,) the jaw joint values there; ``points_open`` (2, Pm, 3) and
    ``radius`` (2, Pm) the jaws' samples open; ``travel`` (2, 3) each jaw's displacement from open to closed;
    ``static_links``, ``static_points`` (Ps, 3), ``static_radius`` (Ps,) the part that does not move.
    """

    joints: tuple[str, str]
    links: tuple[tuple[str, ...], tuple[str, ...]]
    sources: tuple[str, str]
    multiplier: np.ndarray
    offset: np.ndarray
    source_open: np.ndarray
    source_closed: np.ndarray
    open: np.ndarray
    closed: np.ndarray
    points_open: np.ndarray
    radius: np.ndarray
    travel: np.ndarray
    static_links: tuple[str, ...]
    static_points: np.ndarray
    static_radius: np.ndarray


def _joint_link(robot: Robot, name: str) -> int:
    for i in range(1, robot.num_links):
        if robot.link_joint[i] == name:
            return i
    raise HandError("finger_joints", f"joint {name!r} is not in the URDF {robot.name!r}")


def _fixed_subtree(robot: Robot, root: int) -> tuple[str, ...]:
    """``root`` and its descendants on fixed joints (links come parents first)."""
    keep = {root}
    for i in range(root + 1, robot.num_links):
        if robot.link_parent[i] in keep and robot.link_type[i] == FIXED:
            keep.add(i)
    return tuple(robot.link_names[i] for i in sorted(keep))


def _jaw_joints(robot: Robot, finger_joints) -> list[int]:
    """The links of the two prismatic finger joints; HandError otherwise."""
    if isinstance(finger_joints, str) or not finger_joints:
        raise HandError("finger_joints", f"a parallel hand needs its two finger joints, got {finger_joints!r}")
    jaws = []
    for name in tuple(finger_joints):
        li = _joint_link(robot, name)
        if robot.link_type[li] == FIXED:
            raise HandError("finger_joints", f"joint {name!r} is fixed: a finger joint must move")
        if robot.link_type[li] != PRISMATIC:
            raise HandError("finger_joints", f"joint {name!r} is revolute: a parallel hand's jaws slide (prismatic)")
        jaws.append(li)
    if len(jaws) != 2:
        raise HandError("finger_joints", f"a parallel hand has two jaws (two prismatic joints), got {len(jaws)}")
    return jaws


def _jaw_q(robot: Robot, sources: list[int], values: np.ndarray) -> np.ndarray:
    q = np.zeros(robot.num_joints, np.float64)
    lo, hi = np.asarray(robot.lower, np.float64), np.asarray(robot.upper, np.float64)
    q = np.clip(q, np.where(np.isfinite(lo), lo, -1e9), np.where(np.isfinite(hi), hi, 1e9))
    q[sources] = values
    return q


def _posed_samples(robot, q, links, grasp_link, samples_per_capsule, box_spacing):
    """Samples (P, 3) in the grasp frame and radii (P,) of ``links`` at q."""
    T = np.asarray(link_poses(robot, jnp.asarray(q, jnp.float32), links, relative_to=grasp_link), np.float64)
    pts, rad = [np.zeros((0, 3))], [np.zeros(0)]
    for Tl, link in zip(T, links):
        p, r = link_samples(robot, link, samples_per_capsule, box_spacing)
        pts.append(p @ Tl[:3, :3].T + Tl[:3, 3])
        rad.append(r)
    return np.concatenate(pts), np.concatenate(rad)


def _pad(parts: list[np.ndarray]) -> np.ndarray:
    """Stack per-jaw arrays (P_f, ...) to (2, max P_f, ...), repeating each jaw's last row."""
    n = max(len(p) for p in parts)
    return np.stack([np.concatenate([p, np.repeat(p[-1:], n - len(p), axis=0)]) for p in parts])


def _stroke(robot: Robot, name: str, k: int) -> tuple[float, float]:
    lo, hi = float(robot.lower[k]), float(robot.upper[k])
    if not (np.isfinite(lo) and np.isfinite(hi)) or hi - lo <= 0:
        raise HandError(
            "finger_joints",
            f"joint {name!r} (driven by {robot.joint_names[k]!r}) has zero stroke: limits [{lo}, {hi}] m "
            "(a finger needs finite limits, lower < upper)",
        )
    return lo, hi


def jaw_geometry(
    robot: Robot,
    grasp_link: str,
    finger_joints,
    hand_links=None,
    samples_per_capsule: int = 8,
    box_spacing: float = 0.004,
) -> JawGeometry:
    """The jaws of ``robot``'s parallel gripper (see the module docstring). ``hand_links``: every link of the
    hand (the static part is those that are not a jaw's); None: the jaws' parent links. Capsules are
    sampled at ``samples_per_capsule`` points, box surfaces every ``box_spacing`` m."""
    if grasp_link not in robot.link_names:
        raise HandError("grasp_link", f"link {grasp_link!r} is not in the URDF {robot.name!r}")
    jaws = _jaw_joints(robot, finger_joints)
    names = tuple(robot.link_joint[li] for li in jaws)
    sources = [robot.link_q_index[li] for li in jaws]
    ranges = [_stroke(robot, n, k) for n, k in zip(names, sources)]
    links = tuple(_fixed_subtree(robot, li) for li in jaws)
    for name, ls in zip(names, links):
        if not any(has_geometry(robot, link) for link in ls):
            raise HandError("finger_joints", f"finger link {ls[0]!r} (moved by {name!r}) has no collision geometry")
    lo, hi = np.array([r[0] for r in ranges]), np.array([r[1] for r in ranges])
    origins = lambda q: np.asarray(
        link_poses(robot, jnp.asarray(q, jnp.float32), [ls[0] for ls in links], relative_to=grasp_link), np.float64
    )[:, :3, 3]
    gap_lo, gap_hi = (np.linalg.norm(np.subtract(*origins(_jaw_q(robot, sources, v)))) for v in (lo, hi))
    if abs(gap_hi - gap_lo) < 1e-9:
        raise HandError("finger_joints", f"the jaws of {list(names)} do not approach each other over their range")
    s_open, s_closed = (hi, lo) if gap_hi > gap_lo else (lo, hi)
    q_open, q_closed = _jaw_q(robot, sources, s_open), _jaw_q(robot, sources, s_closed)
    travel = origins(q_closed) - origins(q_open)
    jaw_pts = [_posed_samples(robot, q_open, ls, grasp_link, samples_per_capsule, box_spacing) for ls in links]
    moving = {link for ls in links for link in ls}
    parents = tuple(dict.fromkeys(robot.link_names[robot.link_parent[li]] for li in jaws))
    static_links = tuple(l for l in (parents if hand_links is None else hand_links) if l not in moving)
    for link in static_links:
        if link not in robot.link_names:
            raise HandError("hand_links", f"link {link!r} is not in the URDF {robot.name!r}")
    static_links = tuple(l for l in static_links if has_geometry(robot, l))
    s_pts, s_rad = _posed_samples(robot, q_open, static_links, grasp_link, samples_per_capsule, box_spacing)
    mult = np.array([float(robot.joint_multiplier[li]) for li in jaws])
    offs = np.array([float(robot.joint_offset[li]) for li in jaws])
    return JawGeometry(
        joints=(names[0], names[1]),
        links=(links[0], links[1]),
        sources=(robot.joint_names[sources[0]], robot.joint_names[sources[1]]),
        multiplier=mult,
        offset=offs,
        source_open=s_open,
        source_closed=s_closed,
        open=mult * s_open + offs,
        closed=mult * s_closed + offs,
        points_open=_pad([p for p, _ in jaw_pts]),
        radius=_pad([r for _, r in jaw_pts]),
        travel=travel,
        static_links=static_links,
        static_points=s_pts,
        static_radius=s_rad,
    )
