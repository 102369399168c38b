"""``render``: one depth frame of a scene, its bands of rows rendered concurrently."""

from __future__ import annotations

import functools

import numpy as np

from nbvjax._checks import require
from nbvjax.sensor import DepthSensor
from nbvjax.sim.render.frame import Frame
from nbvjax.sim.render.heap import keep_heap
from nbvjax.sim.render.noise import as_rng, band_noise, band_seeds
from nbvjax.sim.render.scene_parts import scene_parts
from nbvjax.sim.render.sensor_effects import BandGeometry, SensorConstants, render_band
from nbvjax.sim.render.threads import BAND_ROWS, band_count, band_order, check_threads, run_bands
from nbvjax.sim.render.windows import part_windows
from nbvjax.sim.scene import Scene

__all__ = ["pixel_grid", "render"]


def render(
    scene: Scene,
    sensor: DepthSensor | None = None,
    *,
    noise: bool = True,
    rng=None,
    axial: bool = True,
    lateral: bool = True,
    threads: int | None = None,
) -> Frame:
    """Render one depth frame of ``scene`` from ``scene.T_world_cam``.

    Args:
        scene: the scene (``scene.make_scene``).
        sensor: the depth sensor (default ``DepthSensor.primesense()``).
        noise: add sensor noise; ``axial`` and ``lateral`` switch its two parts.
        rng: numpy Generator or int seed for the noise (None: fresh entropy). The frame depends only on
            the seed (or the Generator's state), not on ``threads``; a Generator is advanced by one draw.
        threads: bands of rows rendered concurrently (NumPy and Embree release the GIL); None:
            ``default_threads()``; 1: all in the calling thread.
    """
    require(isinstance(scene, Scene), f"scene must be a Scene, got {type(scene).__name__}")
    sensor = DepthSensor.primesense() if sensor is None else sensor
    require(isinstance(sensor, DepthSensor), f"sensor must be a DepthSensor, got {type(sensor).__name__}")
    threads = check_threads(threads)
    keep_heap()
    seeds = None
    if noise and (axial or lateral):
        seeds = band_seeds(as_rng(rng), band_count(sensor.intrinsics.height))
    with np.errstate(all="ignore"):  # misses and degenerate rays carry inf/NaN until they are masked
        return _render(scene, sensor, seeds, axial and noise, lateral and noise, threads)


@functools.lru_cache(maxsize=16)
def _grid_cached(width, height, fx, fy, cx, cy):
    u = np.arange(width, dtype=np.float64)
    v = np.arange(height, dtype=np.float64)
    x, y = ((u - cx) / fx).astype(np.float32), ((v - cy) / fy).astype(np.float32)
    x.flags.writeable = y.flags.writeable = False  # shared between frames
    return x, y


def pixel_grid(intr):
    """Normalised image coordinates (x of each column (W,), y of each row (H,), float32) of the pixel
    centres: the camera ray through pixel (row, col) is (x[col], y[row], 1). Cached per intrinsics."""
    return _grid_cached(
        int(intr.width), int(intr.height), float(intr.fx), float(intr.fy), float(intr.cx), float(intr.cy)
    )


def _band_geometry(scene, consts, lateral):
    """The scene's parts (ready to cast) and their windows in the camera and projector images."""
    intr = consts.intr
    margin = consts.margin if lateral else 1
    parts = scene_parts(scene)
    for part in parts:
        part.prepare()
    return BandGeometry(
        parts,
        part_windows(parts, intr, margin),
        part_windows(parts, intr, 1, shift=np.array([consts.baseline, 0.0, 0.0])),
        np.array([0] + [p.label for p in parts], np.int8),
        margin,
    )


def _render(scene, sensor, seeds, axial, lateral, threads):
    consts = SensorConstants(sensor)
    h, w = consts.intr.height, consts.intr.width
    geometry = _band_geometry(scene, consts, lateral)
    frame = Frame(
        np.zeros((h, w), np.float32),
        np.zeros((h, w), np.int8),
        np.zeros((h, w), np.int8),
        np.empty((h, w), np.float32),
        scene.T_world_cam.copy(),
    )
    X0, Y0 = pixel_grid(consts.intr)

    def band(i):
        b0 = i * BAND_ROWS
        rows = slice(b0, min(h, b0 + BAND_ROWS))
        jitter = gauss = None
        if seeds is not None:
            jitter, gauss = band_noise(seeds[i], rows.stop - b0, w, lateral, axial)
        out = frame.depth[rows], frame.labels[rows], frame.status[rows], frame.incidence[rows]
        with np.errstate(all="ignore"):  # per thread: misses and degenerate rays carry inf/NaN until masked
            render_band(geometry, consts, X0, Y0[rows], b0, jitter, gauss, out)

    order = band_order(geometry.camera_windows, geometry.parts, h, w) if threads > 1 else range(band_count(h))
    run_bands(band, order, threads)
    return frame
