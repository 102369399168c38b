"""Depth rendering of a ``Scene`` by exact ray casting (Embree), with the PrimeSense measurement model.

Per pixel (OpenCV camera frame, z-depth in metres):

1. A camera ray through the pixel centre is cast against every body (object, hand, arm, table, room);
   the nearest hit is kept. Bodies with ``Primitives`` (robot links, table, room) are intersected in
   closed form (``capsule``: ray-capsule quadratics with the discriminant from a cross product; ``box``:
   slabs; from inside a box, 1/t is the maximum of three functions linear in the ray), each part only
   over the pixel windows its bounds project to (``windows``; a long capsule over one window per piece
   of its segment). Mesh bodies (the object, ``mesh``) are cast with Embree over their window and the
   hit is re-intersected with its triangle's plane in float64 (Embree works in float32). Per-pixel
   arrays are float32 (``numerics``): depth (the output type) keeps ~1e-7 relative precision, incidence
   angles come from |n + r^|, which stays accurate at small angles, and the projector tests form
   closest-point offsets explicitly (~0.1 um).
2. Dropouts (``sensor_effects``): no hit; incidence angle theta (ray vs surface normal) above
   ``sensor.max_incidence``; the hit point not lit by the projector (it sits ``sensor.baseline`` m along
   camera +x): a ray from the projector centre to the point is blocked (``casts``), or meets the surface
   beyond ``max_incidence``; the measured z outside ``[min_range, max_range]``.
3. Noise (``noise=True``, seedable with a numpy Generator or int seed; ``noise``):
   * lateral: each pixel's ray is jittered by a 2D Gaussian offset e * sigma_L(theta) pixels
     (``sensor.lateral_sigma_px``) with e ~ N(0, I) clipped to 4 sigma. The jittered ray with
     sigma_L(0) is cast; its hit triangle's plane is then re-intersected by the ray jittered with
     sigma_L(theta) at that hit's theta (exact on planar patches; sigma_L(theta) - sigma_L(0) < 0.2 px
     up to 75 deg, so elsewhere a sub-0.2-px planar extrapolation). The depth is stored at the
     original pixel, which is what displaces the point laterally.
   * axial: z += sigma_z(z, theta) * N(0, 1) (``sensor.axial_sigma``) with theta the true incidence.

Labels (``bodies.NONE/OBJECT/HAND/ARM/TABLE/ROOM``) name what the camera ray hit first, whether or
not a depth came back; ``status`` (``frame``) says why a pixel has no depth.

Every per-pixel stage runs over bands of ``BAND_ROWS`` image rows, which a small thread pool renders
concurrently (``threads``; ``render(threads=...)``, default ``default_threads()``; NumPy and Embree
release the GIL). Each band draws its noise from its own SFC64 stream, spawned from one draw of the
caller's seed or Generator, so a frame depends on the seed only, not on the thread count. On glibc the
first ``render`` asks malloc to keep freed memory in its heaps (``heap.keep_heap``), which saves the
page faults of re-touching the per-band temporaries every frame.

Modules: ``renderer`` (``render``), ``frame`` (``Frame``, status codes), ``part`` (the interface of
what is intersected) with ``capsule``, ``box`` and ``mesh``, ``scene_parts`` (a scene as parts),
``windows``, ``casts``, ``sensor_effects``, ``noise``, ``numerics``, ``threads``, ``heap``.
"""

from nbvjax.sim.render.casts import SHADOW_MARGIN
from nbvjax.sim.render.frame import (
    GRAZING,
    MISS,
    OUT_OF_RANGE,
    PROJECTOR_GRAZING,
    SHADOW,
    STATUS_NAMES,
    VALID,
    Frame,
)
from nbvjax.sim.render.heap import HEAP_TOP_PAD
from nbvjax.sim.render.noise import as_rng
from nbvjax.sim.render.renderer import render
from nbvjax.sim.render.threads import BAND_ROWS, MAX_DEFAULT_THREADS, default_threads

__all__ = [
    "BAND_ROWS",
    "GRAZING",
    "HEAP_TOP_PAD",
    "MAX_DEFAULT_THREADS",
    "MISS",
    "OUT_OF_RANGE",
    "PROJECTOR_GRAZING",
    "SHADOW",
    "SHADOW_MARGIN",
    "STATUS_NAMES",
    "VALID",
    "Frame",
    "as_rng",
    "default_threads",
    "render",
]
