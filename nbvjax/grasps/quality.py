"""Grasp quality: the Ferrari-Canny epsilon (L1) measure from contact points and normals.

Each contact is a soft finger: Coulomb friction (coefficient ``mu``) approximated by a pyramid of
``n_edges`` unit-normal-force edges, plus torsional friction about the normal of up to
``torsion * f_n`` (``torsion`` in metres, ~ mu x the contact patch radius). A wrench is (force,
torque / torque_scale) with the torque about ``center``, so forces are in units of the total normal
force and torques in units of that force times ``torque_scale`` (m, e.g. the object's radius). The
epsilon quality is the radius of the largest origin-centred ball inside the convex hull of all contacts'
wrench primitives (Ferrari & Canny 1992, the L1 or "sum of normal forces <= 1" variant); 0 when the
origin is not strictly inside the hull (no force closure) or the hull is flat in wrench space.

Frames: points, normals and center in one common frame (the object frame in
:func:`nbvjax.grasps.candidate_grasps`), metres.
Normals point OUT of the object (the field gradient); the fingers push along minus the normal.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import ConvexHull, QhullError

from nbvjax._checks import require

__all__ = ["contact_wrenches", "epsilon_from_wrenches", "epsilon_quality"]


def _tangents(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit tangents per unit normal ``n`` (k, 3), right-handed with n."""
    ref = np.where(np.abs(n[:, :1]) < 0.9, np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0]]))
    t1 = np.cross(n, ref)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    return t1, np.cross(n, t1)


def contact_wrenches(
    points, normals, center, torque_scale: float, mu: float = 0.5, n_edges: int = 8, torsion: float = 0.005
) -> np.ndarray:
    """Wrench primitives ``(k * (n_edges + 2 [if torsion > 0]), 6)`` of k soft-finger contacts.

    ``points`` (k, 3) m and outward unit ``normals`` (k, 3); the applied force is along -normal. Rows:
    the friction-pyramid edges f = -n + mu (cos a t1 + sin a t2) with torque (p - center) x f, then (if
    ``torsion`` > 0) the pure normal push with +- ``torsion`` of torsional moment about n.
    """
    p = np.asarray(points, np.float64).reshape(-1, 3)
    n = np.asarray(normals, np.float64).reshape(-1, 3)
    require(p.shape == n.shape, f"points and normals must have the same shape (k, 3), got {p.shape} and {n.shape}")
    require(torque_scale > 0, f"torque_scale must be positive, got {torque_scale}")
    if p.shape[0] == 0:
        return np.zeros((0, 6))
    n = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    t1, t2 = _tangents(n)
    a = 2 * np.pi * np.arange(n_edges) / n_edges
    f = -n[:, None, :] + mu * (np.cos(a)[None, :, None] * t1[:, None, :] + np.sin(a)[None, :, None] * t2[:, None, :])
    r = (p - np.asarray(center, np.float64))[:, None, :]
    tau = np.cross(r, f) / torque_scale
    w = [np.concatenate([f, tau], axis=-1)]  # (k, n_edges, 6)
    if torsion > 0:
        fn = -n[:, None, :]
        base = np.cross(r, fn) / torque_scale
        spin = (torsion / torque_scale) * n[:, None, :]
        w.append(
            np.concatenate([np.repeat(fn, 2, axis=1), np.concatenate([base + spin, base - spin], axis=1)], axis=-1)
        )
    return np.concatenate(w, axis=1).reshape(-1, 6)


def epsilon_from_wrenches(wrenches) -> float:
    """Distance from the origin to the boundary of the convex hull of ``wrenches`` (m, 6); 0 when the
    origin is not strictly inside or the hull is degenerate (fewer than 7 points or flat)."""
    w = np.asarray(wrenches, np.float64)
    require(w.ndim == 2 and w.shape[1] == 6, f"wrenches must have shape (m, 6), got {w.shape}")
    if w.shape[0] < 7 or not np.all(np.isfinite(w)):
        return 0.0
    try:
        hull = ConvexHull(w)
    except (QhullError, ValueError):
        return 0.0
    # Facets: normal . x + offset <= 0 inside (unit normals); the origin's distance to a facet is -offset.
    d = -hull.equations[:, -1]
    eps = float(np.min(d))
    return eps if eps > 1e-12 else 0.0


def epsilon_quality(
    points, normals, center, torque_scale: float, mu: float = 0.5, n_edges: int = 8, torsion: float = 0.005
) -> float:
    """Ferrari-Canny epsilon of soft-finger contacts (see the module docstring); 0 without force closure."""
    return epsilon_from_wrenches(contact_wrenches(points, normals, center, torque_scale, mu, n_edges, torsion))
