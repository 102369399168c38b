"""Which pixels of a frame are the table: its measurements only carve, except where the object stands.

A depth camera cannot tell the table top from the lowest few millimetres of an object standing on it: the
axial noise (1.2 mm and up, ``nbvjax.sensor.DepthSensor``) puts table measurements up to 4 sigma, about
``TABLE_CARVE_HEIGHT``, above the top. Fused as surface they would make the table part of the model; so a
measurement below ``TABLE_CARVE_HEIGHT`` above the table top only carves. Applied to every pixel, that rule
also takes the object's own bottom band (the foot of a box's walls, the underside of a lying marker, a bowl's
inner floor a few millimetres up) out of the model, and no camera can ever fill it in.

What the camera cannot separate by height it can separate by place: where the object stands, the table is
hidden under it. So for an object standing on the table each frame finds the object's footprint
(:func:`footprint`): the table-plane projection of its own measurements above the band and inside the
volume, closed, without pieces too small to be an object (the table's noise above the band), with its holes
filled (a bowl's floor lies inside its rim) and grown by
``FOOTPRINT_MARGIN`` (lateral noise and a base that flares a little). Band measurements inside the footprint
are fused as surface (the table under the margin with them: the volume below the table top is then marked
empty, which removes its far side, so a table measured as surface leaves no face there); only those outside
it carve. A held object is above the table: there every band measurement carves (``footprint_grid`` None).
Nothing here reads ground truth: the table top is the robot's, the points are the frame's own.
"""

from __future__ import annotations

from typing import NamedTuple, cast

import numpy as np
from scipy import ndimage

from nbvjax.camera import pixel_rays
from nbvjax.sensor import DepthSensor

__all__ = [
    "FOOTPRINT_CLOSING",
    "FOOTPRINT_MARGIN",
    "FOOTPRINT_MIN_AREA",
    "TABLE_CARVE_HEIGHT",
    "FootprintGrid",
    "footprint",
    "table_pixels",
]

TABLE_CARVE_HEIGHT = 0.005  # m: measurements up to this far above the top may be the table (3-4 sigma at 0.6 m)
FOOTPRINT_MARGIN = 0.003  # m: the footprint grown by this much (lateral noise, a slightly flared base)
FOOTPRINT_CLOSING = 2  # cells: gaps of up to this many cells in the seen outline are closed before filling
FOOTPRINT_MIN_AREA = 25e-6
"""m^2: a piece of the closed outline smaller than this (5 x 5 mm) is not an object's. The table's own noise
puts a few returns above the band at grazing incidence (36 pixels of one frame on the large marker's table),
each a piece of one or two cells; grown into footprints, they had the table fused as surface some 10 cm from
the object."""


class FootprintGrid(NamedTuple):
    """The table-plane grid a footprint is drawn on: the volume's x-y voxel columns (object frame, whose z
    is up for an object standing on the table). ``lower`` (3,) m and ``upper`` (3,) m: the volume's box;
    ``cell``: its voxel size (m)."""

    lower: np.ndarray
    upper: np.ndarray
    cell: float

    @classmethod
    def of_volume(cls, volume) -> FootprintGrid:
        lower = np.asarray(volume.lower, np.float64)
        cell = float(volume.voxel_size)
        return cls(lower, lower + np.asarray(volume.shape, np.float64) * cell, cell)

    @property
    def shape(self) -> tuple[int, int]:
        return tuple(int(round(n)) for n in (self.upper[:2] - self.lower[:2]) / self.cell)  # type: ignore[return-value]

    def cells(self, points_obj: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Column indices (i, j) of ``points_obj`` (..., 3; object frame, m) and whether each lies inside
        the volume's box."""
        index = np.floor((points_obj[..., :2] - self.lower[:2]) / self.cell).astype(np.int64)
        inside = np.all((points_obj >= self.lower) & (points_obj < self.upper), axis=-1)
        return index, inside


def footprint(occupied: np.ndarray, cell: float) -> np.ndarray:
    """The footprint (bool grid) of the columns ``occupied`` (bool grid) by the object's measurements above
    the band: closed over gaps of ``FOOTPRINT_CLOSING`` cells, without the pieces smaller than
    ``FOOTPRINT_MIN_AREA`` (8-connected), holes filled, grown by ``FOOTPRINT_MARGIN`` (Euclidean, between
    cell centres; at least one cell of ``cell`` m)."""
    if not occupied.any():
        return occupied
    square = np.ones((3, 3), bool)
    pad = FOOTPRINT_CLOSING + 1  # closing near the border must not be cut by it
    closed = ndimage.binary_closing(np.pad(occupied, pad), square, iterations=FOOTPRINT_CLOSING)[pad:-pad, pad:-pad]
    labels, n = cast(tuple[np.ndarray, int], ndimage.label(closed | occupied, structure=square))
    sizes = np.bincount(labels.ravel(), minlength=n + 1)
    large = sizes >= FOOTPRINT_MIN_AREA / cell**2 - 1e-6  # cells (less float rounding)
    large[0] = False
    filled = np.asarray(ndimage.binary_fill_holes(large[labels]), bool)
    return np.asarray(ndimage.distance_transform_edt(~filled), np.float64) * cell <= max(FOOTPRINT_MARGIN, cell)


def table_pixels(
    depths: np.ndarray,
    T_obj_cams: np.ndarray,
    T_obj_worlds: np.ndarray,
    sensor: DepthSensor,
    table_z: float,
    footprint_grid: FootprintGrid | None,
) -> np.ndarray:
    """Per pixel (N, H, W) bool of N frames (``depths`` (N, H, W) m; ``T_obj_cams``, ``T_obj_worlds``
    (N, 4, 4): the camera and the world in the object frame): the pixels whose measurements are the table's
    and only carve. A measurement below ``TABLE_CARVE_HEIGHT`` above the table top (world z = ``table_z``,
    m) is the table's unless it falls inside the frame's :func:`footprint` on ``footprint_grid`` (the object
    stands on the table; None: held above it, no footprint), where only those more than
    ``TABLE_CARVE_HEIGHT`` below the top are."""
    depths = np.asarray(depths, np.float64)
    rays = np.asarray(pixel_rays(sensor.intrinsics), np.float64)
    T_world_cams = np.linalg.inv(np.asarray(T_obj_worlds, np.float64)) @ np.asarray(T_obj_cams, np.float64)
    out = np.zeros(depths.shape, bool)
    for k, depth in enumerate(depths):
        measured = np.isfinite(depth) & (depth > 0)
        points_cam = rays * np.where(measured, depth, 0.0)[..., None]
        R, t = T_world_cams[k, :3, :3], T_world_cams[k, :3, 3]
        height = points_cam @ R[2] + t[2] - float(table_z)
        band = measured & (height < TABLE_CARVE_HEIGHT)
        if footprint_grid is None or not band.any():
            out[k] = band
            continue
        R, t = np.asarray(T_obj_cams[k], np.float64)[:3, :3], np.asarray(T_obj_cams[k], np.float64)[:3, 3]
        index, inside = footprint_grid.cells(points_cam @ R.T + t)
        inside &= measured
        occupied = np.zeros(footprint_grid.shape, bool)
        above = inside & (height >= TABLE_CARVE_HEIGHT)
        occupied[index[above, 0], index[above, 1]] = True
        under_object = np.zeros_like(band)
        under_object[inside] = footprint(occupied, footprint_grid.cell)[index[inside, 0], index[inside, 1]]
        out[k] = band & ~(under_object & (height >= -TABLE_CARVE_HEIGHT))
    return out
