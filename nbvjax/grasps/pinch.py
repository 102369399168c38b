"""The fingertip pinch: the grasp family for objects lower than the BarrettHand's fingers are long.

Why. The ordinary grasps slide the open hand in until it touches and back off a few centimetres at most
before the fingers close. A BarrettHand finger is 12 cm from its knuckle to its tip with the distal link
bent 42 degrees in front of the proximal one; closing, its tip first swings *down*, to about 9.5 cm in front
of the palm at a proximal angle of 60 degrees, before it curls back towards the palm. On an object 1.5 to
2.5 cm high, a hand whose palm rests on (or a few cm above) its top closes its fingertips into the table,
and with a side approach the palm and knuckles hit the table first: there is no ordinary grasp at all.

What. The hand comes from straight above, spread 0 (F1 and F2 side by side, F3 opposing them), closing
across the object's footprint (its short side or its long side, F3 on either side). It is not tilted: a
tilt t about the closing direction puts F1's tip 5 cm x sin(t) above F2's (they sit 5 cm apart), more
than the few millimetres of side face that a 1.5 cm object offers between the table and its top edge (a
tip there pinches the top edge instead); about the other axis F3 and F1/F2 part by twice that. The palm
is raised above the open hand's first contact by ``rise`` in [0, ``PINCH_RISE``]; at each height the
fingers close until contact
with the object *or the table*, whichever comes first. A height is a pinch when at least two fingers
stop on the object and the closed hand stays ``TABLE_CLEARANCE`` above the table (a finger that the table
stopped rests on it and fails this), so nothing of the hand passes through the table during the sweep.
The lowest such palm wins: the fingertips (the distal links' ends) then pinch the object's side faces as
low as the sweep allows, just above the table, with the palm some 8 cm above the object.

Of the other ways to grasp a low object (a grasp at the table's edge after sliding the object there, a
regrasp after a first non-prehensile push) this one needs no other motion than the ordinary grasps'
approach, keeps the object where it lies (the scan puts it back there) and hides only the fingertips'
contact patches, so the views see nearly all of it in the first grasp.

The re-grasps also try spread pi / 2 (F1 and F2 opposing each other, F3 across them): their fingertips
then rest on other faces than the initial pinch's, so that what one grasp's fingertips hide the next one
shows; and a re-grasp's fingertips must touch the surface the camera saw (:func:`on_seen_surface`), not
the unknown volume the last grasp's own fingers left beside the object.

Used by the initial grasp (:func:`nbvjax.grasps.initial_grasp`, when no ordinary grasp is valid:
:func:`lowest_pinch`) and the re-grasp candidates (:func:`nbvjax.grasps.pinch_grasps`, chosen by the scan
for a model lower than ``LOW_OBJECT_HEIGHT``: :func:`model_height`, frames by :func:`pinch_frames`, palm
heights by :func:`pinch_standoffs`). World frame (z up) unless said; metres, radians.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np

from nbvjax._checks import require
from nbvjax.grasps.hand import HandModel, hand_tables, interp_fingers
from nbvjax.robots import BH_PROXIMAL_MAX
from nbvjax.volume import Volume

__all__ = [
    "LOW_OBJECT_HEIGHT",
    "PINCH_RISE",
    "PINCH_SPREAD",
    "PINCH_SPREADS",
    "PINCH_STEP",
    "TABLE_CLEARANCE",
    "PinchSearch",
    "footprint_axes",
    "hand_clearance",
    "lowest_per_frame",
    "lowest_pinch",
    "model_height",
    "on_seen_surface",
    "pinch_frames",
    "pinch_standoffs",
]

PINCH_RISE = 0.12  # m, the highest palm rise above the open hand's first contact that is tried
PINCH_STEP = 0.0025  # m, the palm heights' spacing for the candidates (the initial grasp refines to 1 mm)
PINCH_SPREAD = 0.0  # rad: F1 and F2 side by side, opposing F3 (the initial grasp's pinch)
PINCH_SPREADS = (0.0, math.pi / 2)  # the re-grasps' spreads; pi / 2: F1 opposing F2, F3 across them (a T)
TABLE_CLEARANCE = 0.001  # m, the closed hand's lowest point above the table (no finger rests on it)
LOW_OBJECT_HEIGHT = 0.035  # m: a model lower than this above the table is re-grasped with the pinch first
_CONTACT_TOL = 0.003  # m, a finger this close to the object touches it (as the initial grasp's check)
_COARSE, _FINE = 0.005, 0.001  # m, the initial grasp's palm-height search steps


def pinch_standoffs(rise: float = PINCH_RISE, step: float = PINCH_STEP) -> tuple[float, ...]:
    """The palm heights above the open hand's first contact (m) the candidates try: 0, step, ..., rise."""
    require(0 < step <= rise, f"step must be in (0, rise], got {step}, {rise}")
    return tuple(float(v) for v in np.round(np.arange(0.0, rise + 1e-9, step), 6))


def lowest_per_frame(order, n_standoffs: int) -> list[int]:
    """Of candidate indices ``order`` (frame-major, ``n_standoffs`` palm heights per frame, lowest first),
    only each frame's lowest palm height, in the order given."""
    lowest: dict[int, int] = {}
    for i in order:
        f = int(i) // n_standoffs
        lowest[f] = min(lowest.get(f, int(i)), int(i))
    keep = set(lowest.values())
    return [int(i) for i in order if int(i) in keep]


def footprint_axes(points: np.ndarray, up: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The long and the short horizontal axes (unit (3,), perpendicular to ``up``) of points (N, 3): the
    principal directions of the points projected on the plane normal to ``up``."""
    up = np.asarray(up, np.float64) / np.linalg.norm(up)
    p = np.asarray(points, np.float64)
    flat = (p - p.mean(axis=0)) - np.outer((p - p.mean(axis=0)) @ up, up)
    _, V = np.linalg.eigh(np.cov(flat.T) if len(p) > 1 else np.eye(3))
    long = V[:, 2] - (V[:, 2] @ up) * up
    long = long / max(float(np.linalg.norm(long)), 1e-12)
    return long, np.cross(up, long)


def pinch_frames(long: np.ndarray, short: np.ndarray, up: np.ndarray, tilts=(0.0,)):
    """Hand rotations (n, 3, 3) (columns x, y = closing direction, z = approach) of the pinch: approach
    down (-``up``) tilted by each of ``tilts`` about the closing direction, closing across the short side
    (y = +-``short``) and along the long side (y = +-``long``). Order: closing direction, sign, tilt."""
    down = -np.asarray(up, np.float64) / np.linalg.norm(up)
    out = []
    for c in (short, long):
        for sign in (1.0, -1.0):
            y = sign * np.asarray(c, np.float64)
            y = y - (y @ down) * down
            y /= np.linalg.norm(y)
            x0 = np.cross(y, down)
            for t in tilts:
                a = math.cos(t) * down + math.sin(t) * x0
                out.append(np.stack([np.cross(y, a), y, a], axis=1))
    return np.stack(out)


def model_height(volume: Volume, T_world_obj, table_z: float) -> float:
    """How high the partial model rises above the table (m): the highest centre (world z at ``T_world_obj``)
    of a seen voxel on or just inside the surface (observed, -mu < D <= 0), minus ``table_z``; every occupied
    voxel when nothing is seen yet. (The band in front of the surface, 0 < D < mu, would add up to mu: a
    marker 1.9 cm thick read 3.75 cm with it, above ``LOW_OBJECT_HEIGHT``.)"""
    T = np.asarray(T_world_obj, np.float64)
    centers = np.asarray(volume.centers(), np.float64)
    sdf = np.asarray(volume.sdf)
    surface = np.asarray(volume.observed) & (sdf <= 0) & (sdf > -volume.truncation)
    pick = surface if surface.any() else np.asarray(volume.combined_field()) <= 0
    if not pick.any():
        return 0.0
    z = centers[pick] @ T[2, :3] + T[2, 3]
    return float(z.max() - table_z)


def on_seen_surface(volume: Volume, points) -> np.ndarray:
    """Whether each point (N, 3) (the volume's frame) lies within a voxel of the seen surface (observed
    voxels with |D| below the truncation): a contact there is on the object as the camera saw it, not
    on the boundary of unknown space (e.g. the volume a previous grasp's fingers hid)."""
    from scipy.ndimage import binary_dilation

    seen = np.asarray(volume.observed) & (np.abs(np.asarray(volume.sdf)) < volume.truncation)
    seen = binary_dilation(seen, iterations=1)
    p = np.asarray(points, np.float64).reshape(-1, 3)
    idx = np.floor((p - np.asarray(volume.lower, np.float64)) / float(volume.voxel_size)).astype(int)
    inside = np.all((idx >= 0) & (idx < np.asarray(seen.shape)), axis=1)
    idx = np.clip(idx, 0, np.asarray(seen.shape) - 1)
    return inside & seen[idx[:, 0], idx[:, 1], idx[:, 2]]


@dataclass(frozen=True)
class PinchSearch:
    """What the initial grasp's palm-height search closes against (world frame, host callables).

    ``env``: points (N, 3) -> distance (N,) to the object or the table, whichever is nearer (the fingers
    stop on either); ``obj``: the object's signed distance alone; ``table``: the signed height above the
    table plane; ``model``: the hand model; ``spread``: the hand spread (rad)."""

    env: Callable[[np.ndarray], np.ndarray]
    obj: Callable[[np.ndarray], np.ndarray]
    table: Callable[[np.ndarray], np.ndarray]
    model: HandModel
    spread: float = PINCH_SPREAD


def _field(fn, p: np.ndarray) -> np.ndarray:
    """``fn`` on points (..., 3), shaped (...)."""
    return np.asarray(fn(p.reshape(-1, 3)), np.float64).reshape(p.shape[:-1])


def _close_batch(search: PinchSearch, table, R, t, n_steps: int = 48, n_bisect: int = 10):
    """Close the fingers at palm positions t (H, 3) (rotation R) against ``search.env``: the proximal angle
    scanned at n_steps + 1 angles, then bisected (as :func:`nbvjax.grasps.closing.close_until_contact`).
    Returns the angles (H, 3) and the finger points there (H, 3, Pm, 3)."""
    rad = np.asarray(search.model.moving_radius, np.float64).reshape(3, -1)
    pts = lambda ang: np.asarray(interp_fingers(table, jnp.asarray(ang, jnp.float32)), np.float64) @ R.T
    grid = np.linspace(0.0, BH_PROXIMAL_MAX, n_steps + 1)
    swept = pts(np.broadcast_to(grid[:, None], (n_steps + 1, 3)))  # (n+1, 3, Pm, 3), palm at 0
    world = swept[:, None] + t[None, :, None, None, :]  # (n+1, H, 3, Pm, 3)
    hit = np.min(_field(search.env, world) - rad, axis=-1) <= 0  # (n+1, H, 3)
    first = np.argmax(hit, axis=0)
    touched = hit.any(axis=0)
    lo, hi = grid[np.maximum(first - 1, 0)], grid[first]
    for _ in range(n_bisect):
        mid = 0.5 * (lo + hi)
        touch = np.min(_field(search.env, pts(mid) + t[:, None, None, :]) - rad, axis=-1) <= 0
        lo, hi = np.where(touch, lo, mid), np.where(touch, mid, hi)
    angles = np.where(touched, np.where(first == 0, 0.0, hi), BH_PROXIMAL_MAX)
    return angles, pts(angles) + t[:, None, None, :]


def _pinches(search: PinchSearch, table, static, R, t) -> np.ndarray:
    """Which palm positions t (H, 3) give a pinch: >= 2 fingers on the object, the closed hand clear of
    the table by TABLE_CLEARANCE (H,) bool."""
    model = search.model
    rad = np.asarray(model.moving_radius, np.float64).reshape(3, -1)
    _, fingers = _close_batch(search, table, R, t)
    on_obj = np.min(_field(search.obj, fingers) - rad, axis=-1) <= _CONTACT_TOL  # (H, 3)
    statics = static @ R.T + t[:, None, :]  # (H, Ps, 3)
    clear_f = np.min(_field(search.table, fingers) - rad, axis=(-1, -2))
    clear_s = np.min(_field(search.table, statics) - np.asarray(model.static_radius, np.float64), axis=-1)
    return (on_obj.sum(axis=1) >= 2) & (np.minimum(clear_f, clear_s) >= TABLE_CLEARANCE)


def lowest_pinch(search: PinchSearch, R: np.ndarray, centre: np.ndarray, a: np.ndarray, s_contact: float):
    """The lowest pinch along the approach ``a`` (hand rotation R, z = a) through ``centre``: the palm at
    ``centre - s a`` for s from ``s_contact`` (the open hand's first contact) up by ``PINCH_RISE``, in 5 mm
    steps, then refined to 1 mm below the first pinch found. Returns s (m), or None when no height pinches."""
    table, static = hand_tables(search.model, jnp.float32(search.spread))
    static = np.asarray(static, np.float64)
    R, centre, a = np.asarray(R, np.float64), np.asarray(centre, np.float64), np.asarray(a, np.float64)
    rises = np.arange(0.0, PINCH_RISE + 1e-9, _COARSE)
    ok = _pinches(search, table, static, R, centre - (s_contact + rises)[:, None] * a)
    if not ok.any():
        return None
    k = int(np.argmax(ok))
    if k == 0:
        return float(s_contact)
    fine = rises[k - 1] + np.arange(1, round(_COARSE / _FINE) + 1) * _FINE
    ok_fine = _pinches(search, table, static, R, centre - (s_contact + fine)[:, None] * a)
    return float(s_contact + fine[int(np.argmax(ok_fine))] if ok_fine.any() else s_contact + rises[k])


def hand_clearance(search: PinchSearch, T: np.ndarray, hand_q: np.ndarray) -> float:
    """The lowest height (m) of the hand's primitives above the table (``search.table``) with the grasp
    frame at T (4, 4) and the fingers at ``hand_q`` (4,) (spread, proximal angles)."""
    model = search.model
    table, static = hand_tables(model, jnp.float32(hand_q[0]))
    fingers = np.asarray(interp_fingers(table, jnp.asarray(hand_q[1:], jnp.float32)), np.float64)
    R, t = np.asarray(T, np.float64)[:3, :3], np.asarray(T, np.float64)[:3, 3]
    d_f = _field(search.table, fingers @ R.T + t) - np.asarray(model.moving_radius, np.float64).reshape(3, -1)
    d_s = _field(search.table, np.asarray(static, np.float64) @ R.T + t) - np.asarray(model.static_radius)
    return float(min(d_f.min(), d_s.min()))
