"""Matplotlib helpers shared by the notebooks and the run report.

* :func:`plot_mesh`: a ``ConfidenceMesh`` on a 3D axis, faces in the paper's colours (grey confident,
  red hole-filled), the axis limits a cube around it (object frame, metres).
* :func:`plot_view_curve`: a per-view quantity (mean entropy, coverage, ...) against the view number,
  with a dashed line where each new grasp starts (the paper's Fig. 5).

matplotlib is imported when a function runs, so ``import nbvjax.plot`` costs nothing.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from nbvjax.surface import EMPTY_MESH_MESSAGE, ConfidenceMesh


def plot_mesh(ax: Any, mesh: ConfidenceMesh, alpha: float = 1.0) -> None:
    """Draw ``mesh`` on the 3D axis ``ax`` (``projection="3d"``), faces coloured by the mean confidence colour
    of their vertices; the limits are the cube around the mesh with equal aspect. An empty mesh draws
    nothing and says so on the axis."""
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    if not isinstance(mesh, ConfidenceMesh):
        raise ValueError(f"mesh must be a ConfidenceMesh, got {type(mesh).__name__}")
    if mesh.is_empty:
        ax.text2D(0.5, 0.5, EMPTY_MESH_MESSAGE.split(":")[0], transform=ax.transAxes, ha="center")
        return
    colors = mesh.colors()[mesh.faces].mean(axis=1) / 255.0
    faces = Poly3DCollection(mesh.vertices[mesh.faces], facecolors=colors, edgecolors="none", alpha=alpha)
    ax.add_collection3d(faces)
    lo, hi = mesh.vertices.min(axis=0), mesh.vertices.max(axis=0)
    c, r = 0.5 * (lo + hi), 0.5 * float(np.max(hi - lo))
    ax.set(xlim=(c[0] - r, c[0] + r), ylim=(c[1] - r, c[1] + r), zlim=(c[2] - r, c[2] + r))
    ax.set(xlabel="x (m)", ylabel="y (m)", zlabel="z (m)")
    ax.set_box_aspect((1, 1, 1))


def plot_view_curve(
    ax: Any, values: Sequence[float | None], grasps: Sequence[int], label: str, color: str = "tab:blue"
) -> None:
    """Plot ``values`` (one per view; None = not measured) against view numbers 1..N on ``ax``, with a
    dashed vertical line before each view whose grasp index (``grasps``, one per view) differs from the
    previous view's."""
    if len(values) != len(grasps):
        raise ValueError(f"values and grasps must have one entry per view, got {len(values)} and {len(grasps)}")
    x = np.arange(1, len(values) + 1)
    y = np.array([np.nan if v is None else v for v in values], np.float64)
    ax.plot(x, y, "o-", color=color)
    for k in range(1, len(grasps)):
        if grasps[k] != grasps[k - 1]:
            ax.axvline(k + 0.5, color="grey", ls="--", lw=0.8)
    ax.set_xlabel("view")
    ax.set_ylabel(label)
    ax.grid(alpha=0.3)


__all__ = ["plot_mesh", "plot_view_curve"]
