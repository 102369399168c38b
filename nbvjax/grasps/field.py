"""The partial model's metric distance field, the surface the candidate grasps close against (object frame)."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from nbvjax.raycast import surface_field
from nbvjax.volume import Volume

__all__ = ["metric_distance", "metric_field"]


def metric_distance(volume: Volume) -> np.ndarray:
    """Signed distance (m, positive outside, float32) to the partial model's surface at every voxel centre.

    The model is what the confidence mesh encloses: voxels whose combined field is <= 0 (observed inside
    or unknown). Observed voxels near the surface keep their fused distance D (sub-voxel accurate);
    elsewhere the Euclidean distance transform of that occupancy gives the distance, so hole-filled
    surfaces (a jump from +1 to -1 in the combined field) get metric distances too rather than a
    field whose slope is mu per voxel."""
    from scipy.ndimage import distance_transform_edt

    occ = np.asarray(volume.combined_field()) <= 0
    vox = float(volume.voxel_size)
    if occ.all() or not occ.any():
        return np.where(occ, -vox, vox).astype(np.float32)
    outside = np.asarray(distance_transform_edt(~occ)) * vox  # free voxels: distance to the nearest occupied centre
    inside = np.asarray(distance_transform_edt(occ)) * vox
    edt = np.where(occ, 0.5 * vox - inside, outside - 0.5 * vox)
    D = np.asarray(volume.sdf)
    fused = np.asarray(volume.observed) & (np.abs(D) < volume.truncation)
    return np.where(fused, D, edt).astype(np.float32)


def metric_field(volume: Volume):
    """``surface_field(volume)`` whose sampled field times the truncation is :func:`metric_distance` (m;
    1 m outside the grid)."""
    sf = surface_field(volume)
    # Outside the grid is free space: a far distance (sampling clamps to the padded layer).
    scaled = jnp.pad(
        jnp.asarray(metric_distance(volume) / volume.truncation), 1, constant_values=1.0 / volume.truncation
    )
    return eqx.tree_at(lambda s: s.field, sf, scaled)
