"""Probabilistic Curless–Levoy volume of the object (paper Sec. III-B and Sec. IV).

Frame: the object frame; voxel (i, j, k) has its centre at ``lower + (i + 0.5, j + 0.5, k + 0.5) *
voxel_size`` (metres). Per voxel the volume stores

* ``sdf``: the weighted mean D = sum(w_i d_i) / sum(w_i) of signed distances d_i (metres, positive in
  front of the surface, i.e. towards the sensor) measured along each pixel's line of sight and kept
  only within the band -b <= d <= mu behind and in front of the measurement (a deviation from
  Curless-Levoy's symmetric |d| <= mu: a thin wall seen from both sides would otherwise be averaged to
  one sign across its whole thickness). b is the measurement's sigma clipped to [2 voxels, mu], or with
  ``thin_walls=True`` 1.5 times the sensor's axial sigma at that depth at normal incidence, at least a
  voxel (``nbvjax._fusion.behind_band``: walls a few millimetres thick, such as a bowl's, keep their
  place; the plain TSDF mesh then loses some cells behind grazing views);
* ``weight``: W = sum(w_i) with w_i = 1 / sigma_i^2 (1/m^2), the accumulated precision;
* ``empty``: carved, i.e. seen to lie more than mu in front of some measurement (or inside the hand).

A voxel is *observed* where W > 0, *empty* where it was carved and never observed, and *unknown* where
it was neither. Measurements within ``t_hand`` of the hand only carve, and voxels inside the hand are
marked empty (Sec. IV, Fig. 3(c)).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import cast

import equinox as eqx
import jax
import jax.numpy as jnp
import jaxlie
import numpy as np
from jax.typing import ArrayLike
from jaxtyping import Array, Bool, Float, Int8

from nbvjax import _fusion
from nbvjax._checks import as_float_array, as_vector3, check_rigid, is_traced, require
from nbvjax.camera import pixel_rays
from nbvjax.geometry import Occluder
from nbvjax.sensor import DepthSensor, depth_variance

UNKNOWN, EMPTY, OBSERVED = 0, 1, 2
BRICK = _fusion.BRICK
"""A grid whose every side is a multiple of BRICK (and at least BRICK) fuses brick-sparse: work in proportion to
the bricks near the measured surface, not to the whole grid."""
_FORMAT = "nbvjax.Volume/1"


class Volume(eqx.Module):
    """Weighted signed-distance volume with carved/empty flags, in the object frame (metres)."""

    lower: Float[Array, 3]
    sdf: Float[Array, "nx ny nz"]
    weight: Float[Array, "nx ny nz"]
    empty: Bool[Array, "nx ny nz"]
    voxel_size: float = eqx.field(static=True)
    truncation: float = eqx.field(static=True)

    @classmethod
    def create(
        cls,
        lower: Float[ArrayLike, 3] | Sequence[float],
        upper: Float[ArrayLike, 3] | Sequence[float],
        voxel_size: float,
        truncation: float | None = None,
    ) -> Volume:
        """An all-unknown volume covering the box ``lower``–``upper`` (object frame, metres).

        ``truncation`` (mu, metres) defaults to 4 voxels. The grid has ceil((upper - lower) / voxel_size)
        voxels per axis.
        """
        lower = as_vector3(lower, "lower")
        upper = as_vector3(upper, "upper")
        require(np.all(upper > lower), f"upper must exceed lower on every axis, got lower={lower}, upper={upper}")
        require(np.isfinite(voxel_size) and voxel_size > 0, f"voxel_size must be positive, got {voxel_size}")
        truncation = 4.0 * voxel_size if truncation is None else truncation
        require(
            np.isfinite(truncation) and truncation >= voxel_size,
            f"truncation must be at least one voxel ({voxel_size}), got {truncation}",
        )
        shape = tuple(int(math.ceil(s / voxel_size - 1e-6)) for s in upper - lower)
        require(np.prod(shape) <= 2**31 - 1, f"grid {shape} is too large")
        return cls(
            lower=jnp.asarray(lower, jnp.float32),
            sdf=jnp.zeros(shape, jnp.float32),
            weight=jnp.zeros(shape, jnp.float32),
            empty=jnp.zeros(shape, bool),
            voxel_size=float(voxel_size),
            truncation=float(truncation),
        )

    # --- derived quantities -----------------------------------------------------------------------
    @property
    def shape(self) -> tuple[int, int, int]:
        return cast(tuple[int, int, int], tuple(self.sdf.shape))

    @property
    def upper(self) -> Float[Array, 3]:
        return self.lower + jnp.asarray(self.shape, jnp.float32) * self.voxel_size

    @property
    def observed(self) -> Bool[Array, "nx ny nz"]:
        return self.weight > 0

    @property
    def unknown(self) -> Bool[Array, "nx ny nz"]:
        return ~self.observed & ~self.empty

    def state(self) -> Int8[Array, "nx ny nz"]:
        """UNKNOWN (0), EMPTY (1) or OBSERVED (2) per voxel; observation wins over carving."""
        return jnp.where(self.observed, OBSERVED, jnp.where(self.empty, EMPTY, UNKNOWN)).astype(jnp.int8)

    def centers(self) -> Float[Array, "nx ny nz 3"]:
        """Voxel centres in the object frame (m)."""
        return _voxel_centers(self.lower, self.shape, self.voxel_size)

    def combined_field(self) -> Float[Array, "nx ny nz"]:
        """The field whose zero level set is the surface: D/mu where observed, +1 empty, -1 unknown."""
        return jnp.where(self.observed, self.sdf / self.truncation, jnp.where(self.empty, 1.0, -1.0))

    # --- persistence ------------------------------------------------------------------------------
    def save(self, path: str | Path, *, compress: bool = True) -> None:
        """Write the volume to a .npz file (zlib-compressed unless ``compress`` is False: about 20 times the
        size at 128^3, written in a few milliseconds instead of a fifth of a second); ``Volume.load``
        restores either bit for bit."""
        (np.savez_compressed if compress else np.savez)(
            path,
            format=np.array(_FORMAT),
            lower=np.asarray(self.lower),
            sdf=np.asarray(self.sdf),
            weight=np.asarray(self.weight),
            empty=np.asarray(self.empty),
            voxel_size=np.float64(self.voxel_size),
            truncation=np.float64(self.truncation),
        )

    @classmethod
    def load(cls, path: str | Path) -> Volume:
        path = Path(path)
        require(path.is_file(), f"path {str(path)!r} is not a file")
        with np.load(path, allow_pickle=False) as data:
            require("format" in data and str(data["format"]) == _FORMAT, f"{str(path)!r} is not an nbvjax volume file")
            return cls(
                lower=jnp.asarray(data["lower"]),
                sdf=jnp.asarray(data["sdf"]),
                weight=jnp.asarray(data["weight"]),
                empty=jnp.asarray(data["empty"]),
                voxel_size=float(data["voxel_size"]),
                truncation=float(data["truncation"]),
            )


def _voxel_centers(lower, shape, voxel_size):
    axes = [jnp.arange(n, dtype=jnp.float32) for n in shape]
    grid = jnp.stack(jnp.meshgrid(*axes, indexing="ij"), axis=-1)
    return lower + (grid + 0.5) * voxel_size


# --- public operations ------------------------------------------------------------------------------
def integrate(
    volume: Volume,
    depth: Float[ArrayLike, "h w"],
    T_obj_cam: Float[ArrayLike, "4 4"] | jaxlie.SE3,
    sensor: DepthSensor,
    occluder: Occluder | None = None,
    t_hand: float = 0.01,
    mark_occluder_empty: bool = True,
    thin_walls: bool = False,
) -> Volume:
    """Fuse one depth frame into ``volume`` (pure; returns a new volume).

    Args:
        volume: the current volume (object frame).
        depth: (H, W) z-depth image in metres matching ``sensor.intrinsics``; 0, negative, NaN, inf and
            out-of-range pixels are invalid and ignored.
        T_obj_cam: camera-to-object rigid transform, a (4, 4) array or ``jaxlie.SE3``.
        sensor: the depth sensor (gives per-pixel variances, range limits).
        occluder: the hand (and arm) in the object frame at this frame's configuration, or None.
        t_hand: measurements whose 3D point lies within this distance (m) of the occluder only carve.
        mark_occluder_empty: also mark voxels inside the occluder empty (Fig. 3(c)); False gives
            Fig. 3(b).
        thin_walls: the narrow band behind each measurement (module docstring), for objects with walls
            thinner than a few voxels; the in-hand scan uses it.
    """
    return _integrate_checked(
        volume, depth, T_obj_cam, sensor, occluder, t_hand, mark_occluder_empty, thin_walls, batched=False
    )


def grow(volume: Volume, below: Sequence[int] | np.ndarray, above: Sequence[int] | np.ndarray) -> Volume:
    """The volume extended by ``below[a]`` voxels before its first cell and ``above[a]`` after its last along
    each axis a (non-negative integers): the same voxel size and truncation, every existing cell kept bit
    for bit at the same place in the object frame, the new cells unknown (weight 0, not carved). Host-side
    (the new shape is a new compiled shape for every jitted consumer)."""
    pads = []
    for name, values in (("below", below), ("above", above)):
        v = np.asarray(values)
        require(
            v.shape == (3,) and np.issubdtype(v.dtype, np.integer) and bool(np.all(v >= 0)),
            f"{name} must be 3 non-negative integers (voxels per axis), got {values!r}",
        )
        pads.append(v.astype(np.int64))
    widths = tuple((int(b), int(a)) for b, a in zip(*pads))
    lower = np.asarray(volume.lower, np.float64) - pads[0] * float(volume.voxel_size)
    shape = tuple(n + b + a for n, (b, a) in zip(volume.shape, widths))
    require(int(np.prod(shape)) <= 2**31 - 1, f"grid {shape} is too large")
    return Volume(
        lower=jnp.asarray(lower, jnp.float32),
        sdf=jnp.pad(volume.sdf, widths),
        weight=jnp.pad(volume.weight, widths),
        empty=jnp.pad(volume.empty, widths),
        voxel_size=volume.voxel_size,
        truncation=volume.truncation,
    )


def integrate_frames(
    volume: Volume,
    depths: Float[ArrayLike, "n h w"],
    T_obj_cams: Float[ArrayLike, "n 4 4"] | jaxlie.SE3,
    sensor: DepthSensor,
    occluders: Occluder | None = None,
    t_hand: float = 0.01,
    mark_occluder_empty: bool = True,
    thin_walls: bool = False,
    carve_only: Bool[ArrayLike, "n h w"] | None = None,
) -> Volume:
    """Fuse N frames with one ``lax.scan``; ``occluders`` has a leading axis of N (one per frame);
    ``carve_only`` (N, H, W) marks pixels whose measurements only carve, as an occluder's own do (e.g. the
    table's, ``nbvjax.scan.table_band``), or None; the other arguments as ``integrate``'s."""
    return _integrate_checked(
        volume,
        depths,
        T_obj_cams,
        sensor,
        occluders,
        t_hand,
        mark_occluder_empty,
        thin_walls,
        batched=True,
        carve_only=carve_only,
    )


def carve(
    volume: Volume, depth: Float[ArrayLike, "h w"], T_obj_cam: Float[ArrayLike, "4 4"] | jaxlie.SE3, sensor: DepthSensor
) -> Volume:
    """Mark voxels in front of the measurements empty without adding signed distances (all pixels
    treated as hand measurements)."""
    _check_frame_inputs(volume, sensor, depth, T_obj_cam, None, 0.0, batched=False)
    T = check_rigid(T_obj_cam, "T_obj_cam")
    return _carve_jit(volume, jnp.asarray(depth, jnp.float32), T, sensor)


def mark_empty(volume: Volume, occluder: Occluder) -> Volume:
    """Mark every voxel whose centre lies inside ``occluder`` (object frame) empty and forget its data."""
    require(isinstance(volume, Volume), f"volume must be a Volume, got {type(volume).__name__}")
    require(isinstance(occluder, Occluder), f"occluder must be an Occluder, got {type(occluder).__name__}")
    return _mark_empty_jit(volume, occluder)


def _integrate_checked(
    volume, depth, T, sensor, occluder, t_hand, mark_occluder_empty, thin_walls, batched: bool, carve_only=None
) -> Volume:
    """``integrate`` (one frame) or, ``batched``, ``integrate_frames`` (a stack of frames, poses and occluders,
    and optionally per-pixel ``carve_only`` masks): the inputs checked, then fused by the jitted kernel."""
    _check_frame_inputs(volume, sensor, depth, T, occluder, t_hand, batched=batched)
    T = check_rigid(T, "T_obj_cams", batch_ndim=1) if batched else check_rigid(T, "T_obj_cam")
    depth = jnp.asarray(depth, jnp.float32)
    if not batched:
        return _integrate_jit(volume, depth, T, sensor, occluder, jnp.float32(t_hand), mark_occluder_empty, thin_walls)
    if carve_only is None:
        carve_only = jnp.zeros(depth.shape, bool)
    else:
        mask = np.asarray(carve_only)
        require(
            mask.dtype == np.bool_ and mask.shape == depth.shape,
            f"carve_only must be a boolean array of the depths' shape {tuple(depth.shape)}, "
            f"got {mask.dtype} {mask.shape}",
        )
        carve_only = jnp.asarray(mask)
    return _integrate_frames_jit(
        volume, depth, T, sensor, occluder, jnp.float32(t_hand), mark_occluder_empty, bool(thin_walls), carve_only
    )


# --- validation -------------------------------------------------------------------------------------
def _check_frame_inputs(volume, sensor, depth, T, occluder, t_hand, batched: bool) -> None:
    require(isinstance(volume, Volume), f"volume must be a Volume, got {type(volume).__name__}")
    require(isinstance(sensor, DepthSensor), f"sensor must be a DepthSensor, got {type(sensor).__name__}")
    h, w = sensor.intrinsics.height, sensor.intrinsics.width
    name = "depths" if batched else "depth"
    as_float_array(depth, name, (-1, h, w) if batched else (h, w))
    if occluder is not None:
        require(isinstance(occluder, Occluder), f"occluder must be an Occluder or None, got {type(occluder).__name__}")
        if batched:
            n = depth.shape[0]
            lead = {leaf.shape[0] if leaf.ndim else None for leaf in jax.tree_util.tree_leaves(occluder)}
            require(
                lead == {n}, f"occluders must have a leading axis of {n} (one per frame), got {sorted(map(str, lead))}"
            )
    if batched and not isinstance(T, jaxlie.SE3):
        shape = getattr(T, "shape", np.shape(T))
        require(
            len(shape) >= 1 and shape[0] == depth.shape[0],
            f"T_obj_cams must have one pose per frame ({depth.shape[0]}), got shape {tuple(shape)}",
        )
    if not is_traced(t_hand):
        require(np.isfinite(t_hand) and t_hand >= 0, f"t_hand must be a non-negative distance, got {t_hand}")


# --- jitted kernels ---------------------------------------------------------------------------------
def pixel_data(sensor: DepthSensor, depth, T_obj_cam: jaxlie.SE3, occluder: Occluder | None, t_hand, carve_only=None):
    """Per pixel of a float32 depth image (jit-side, unchecked): the cleaned depth (0 where invalid), validity,
    measurement variance (m^2, inf where invalid) and whether the pixel only carves: its measured point lies
    within ``t_hand`` (m) of ``occluder`` (object frame; never without one), or ``carve_only`` (h, w; None:
    no such pixels) marks it."""
    valid = sensor.valid_mask(depth)
    depth = jnp.where(valid, depth, 0.0)
    variance = depth_variance(sensor, depth)
    if occluder is None:
        near_hand = jnp.zeros_like(valid)
    else:
        rays = pixel_rays(sensor.intrinsics)
        R, t = T_obj_cam.rotation().as_matrix(), T_obj_cam.translation()
        points_cam = [depth * rays[..., c] for c in range(3)]
        points_obj = jnp.stack([sum(R[r, c] * points_cam[c] for c in range(3)) + t[r] for r in range(3)], axis=-1)
        near_hand = valid & (occluder.signed_distance(points_obj) < t_hand)
    if carve_only is not None:
        near_hand = near_hand | (valid & carve_only)
    return depth, valid, variance, near_hand


def _fuse(
    volume: Volume, sensor: DepthSensor, T_obj_cam: jaxlie.SE3, depth, valid, variance, carve_only, thin_walls=False
) -> Volume:
    """Project every voxel into the image and apply the Curless–Levoy update and carving."""
    head_on = sensor.axial_sigma(jnp.where(valid, depth, sensor.min_range)) if thin_walls else None
    behind = _fusion.behind_band(variance, volume.voxel_size, volume.truncation, thin_walls, head_on)
    tables = _fusion.FrameTables.from_pixels(depth, valid, variance, carve_only, behind)
    if _fusion.brick_sparse_supported(volume.shape):
        sdf, weight, empty = _fusion.fuse_bricks(volume, sensor.intrinsics, T_obj_cam, tables)
    else:
        sdf, weight, empty = _fusion.fuse_dense(volume, sensor.intrinsics, T_obj_cam, tables)
    return eqx.tree_at(lambda v: (v.sdf, v.weight, v.empty), volume, (sdf, weight, empty))


def _mark_empty_kernel(volume: Volume, occluder: Occluder) -> Volume:
    sdf, weight, empty = _fusion.mark_inside(volume, occluder)
    return eqx.tree_at(lambda v: (v.sdf, v.weight, v.empty), volume, (sdf, weight, empty))


def _integrate_one(
    volume, depth, T_obj_cam, sensor, occluder, t_hand, mark_occluder_empty, thin_walls, carve_only=None
):
    depth, valid, variance, near_hand = pixel_data(sensor, depth, T_obj_cam, occluder, t_hand, carve_only)
    volume = _fuse(volume, sensor, T_obj_cam, depth, valid, variance, near_hand, thin_walls)
    if occluder is not None and mark_occluder_empty:
        volume = _mark_empty_kernel(volume, occluder)
    return volume


@eqx.filter_jit
def _integrate_jit(volume, depth, T_obj_cam, sensor, occluder, t_hand, mark_occluder_empty, thin_walls):
    return _integrate_one(volume, depth, T_obj_cam, sensor, occluder, t_hand, mark_occluder_empty, thin_walls)


@eqx.filter_jit
def _integrate_frames_jit(
    volume, depths, T_obj_cams, sensor, occluders, t_hand, mark_occluder_empty, thin_walls, carve_only
):
    def step(vol, frame):
        depth, T, occ, mask = frame
        return _integrate_one(vol, depth, T, sensor, occ, t_hand, mark_occluder_empty, thin_walls, mask), None

    volume, _ = jax.lax.scan(step, volume, (depths, T_obj_cams, occluders, carve_only))
    return volume


@eqx.filter_jit
def _carve_jit(volume, depth, T_obj_cam, sensor):
    depth, valid, variance, _ = pixel_data(sensor, depth, T_obj_cam, None, 0.0)
    return _fuse(volume, sensor, T_obj_cam, depth, valid, variance, valid)


@eqx.filter_jit
def _mark_empty_jit(volume, occluder):
    return _mark_empty_kernel(volume, occluder)


__all__ = [
    "BRICK",
    "EMPTY",
    "OBSERVED",
    "UNKNOWN",
    "Volume",
    "carve",
    "grow",
    "integrate",
    "integrate_frames",
    "mark_empty",
    "pixel_data",
]
