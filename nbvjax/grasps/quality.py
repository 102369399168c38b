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

__all__ = [
    "bound_directions",
    "contact_wrenches",
    "epsilon_and_facets",
    "epsilon_from_wrenches",
    "epsilon_quality",
    "epsilon_upper_bounds",
]


def _tangents(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit tangents per unit normal ``n`` (..., 3), right-handed with n."""
    ref = np.where(np.abs(n[..., :1]) < 0.9, np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]))
    t1 = np.cross(n, ref)
    t1 /= np.linalg.norm(t1, axis=-1, keepdims=True)
    return t1, np.cross(n, t1)


def contact_wrenches(
    points, normals, center, torque_scale: float, mu: float = 0.5, n_edges: int = 8, torsion: float = 0.005
) -> np.ndarray:
    """Wrench primitives ``(..., k * (n_edges + 2 [if torsion > 0]), 6)`` of k soft-finger contacts.

    ``points`` (..., k, 3) m and outward unit ``normals`` (..., k, 3) (leading axes: a batch of contact
    sets); the applied force is along -normal. Rows, contact by contact: the friction-pyramid edges
    f = -n + mu (cos a t1 + sin a t2) with torque (p - center) x f, then (if ``torsion`` > 0) the pure normal
    push with +- ``torsion`` of torsional moment about n.
    """
    p = np.asarray(points, np.float64)
    n = np.asarray(normals, np.float64)
    if p.ndim < 2:
        p, n = p.reshape(-1, 3), n.reshape(-1, 3)
    require(
        p.shape == n.shape and p.shape[-1] == 3,
        f"points and normals must have the same shape (..., k, 3), got {p.shape} and {n.shape}",
    )
    require(torque_scale > 0, f"torque_scale must be positive, got {torque_scale}")
    if p.shape[-2] == 0:
        return np.zeros(p.shape[:-2] + (0, 6))
    n = n / np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)
    t1, t2 = _tangents(n)
    a = 2 * np.pi * np.arange(n_edges) / n_edges
    cos_a, sin_a = np.cos(a)[:, None], np.sin(a)[:, None]
    f = -n[..., None, :] + mu * (cos_a * t1[..., None, :] + sin_a * t2[..., None, :])  # (..., k, n_edges, 3)
    r = (p - np.asarray(center, np.float64))[..., None, :]
    tau = np.cross(r, f) / torque_scale
    w = [np.concatenate([f, tau], axis=-1)]  # (..., k, n_edges, 6)
    if torsion > 0:
        fn = -n[..., None, :]
        base = np.cross(r, fn) / torque_scale
        spin = (torsion / torque_scale) * n[..., None, :]
        w.append(
            np.concatenate([np.repeat(fn, 2, axis=-2), np.concatenate([base + spin, base - spin], axis=-2)], axis=-1)
        )
    out = np.concatenate(w, axis=-2)
    return out.reshape(out.shape[:-3] + (-1, 6))


def epsilon_upper_bounds(wrenches, use, directions) -> np.ndarray:
    """(N,) upper bounds of the epsilon quality of N wrench sets at once: for any unit direction u the
    hull's support max_i w_i . u is at least the inscribed ball's radius, so the minimum over
    ``directions`` (m, 6) unit vectors bounds epsilon from above (and a bound <= 0 means no force
    closure). ``wrenches`` (N, P, 6); ``use`` (N, P) bool: the rows that belong to each set."""
    w = np.asarray(wrenches, np.float64)
    support = np.where(np.asarray(use, bool)[..., None], w @ np.asarray(directions, np.float64).T, -np.inf)
    return support.max(axis=1).min(axis=1)


def bound_directions(n: int = 256, seed: int = 0) -> np.ndarray:
    """(n + 12, 6) unit directions for :func:`epsilon_upper_bounds`: the 12 axis directions and ``n``
    fixed pseudo-random ones (the same for every call)."""
    rng = np.random.default_rng(seed)
    u = rng.normal(size=(n, 6))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    return np.concatenate([np.eye(6), -np.eye(6), u])


def epsilon_from_wrenches(wrenches) -> float:
    """Distance from the origin to the boundary of the convex hull of ``wrenches`` (m, 6); 0 when the
    origin is not strictly inside or the hull is degenerate (fewer than 7 points or flat)."""
    return epsilon_and_facets(wrenches, 0)[0]


def epsilon_and_facets(wrenches, n_facets: int) -> tuple[float, np.ndarray]:
    """:func:`epsilon_from_wrenches` and the unit normals (k, 6), k <= ``n_facets``, of the hull's facets
    nearest the origin (none for a degenerate hull): each is a direction in which the support of a similar
    wrench set bounds its epsilon closely (``epsilon_upper_bounds``)."""
    w = np.asarray(wrenches, np.float64)
    require(w.ndim == 2 and w.shape[1] == 6, f"wrenches must have shape (m, 6), got {w.shape}")
    none = np.zeros((0, 6))
    if w.shape[0] < 7 or not np.all(np.isfinite(w)):
        return 0.0, none
    try:
        hull = ConvexHull(w)
    except (QhullError, ValueError):
        return 0.0, none
    # Facets: normal . x + offset <= 0 inside (unit normals); the origin's distance to a facet is -offset.
    d = -hull.equations[:, -1]
    eps = float(np.min(d))
    nearest = hull.equations[np.argsort(d, kind="stable")[:n_facets], :6]
    return (eps if eps > 1e-12 else 0.0), nearest


def epsilon_quality(
    points, normals, center, torque_scale: float, mu: float = 0.5, n_edges: int = 8, torsion: float = 0.005
) -> float:
    """Ferrari-Canny epsilon of soft-finger contacts (see the module docstring); 0 without force closure."""
    return epsilon_from_wrenches(contact_wrenches(points, normals, center, torque_scale, mu, n_edges, torsion))
