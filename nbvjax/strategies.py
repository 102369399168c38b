"""Every view-selection strategy behind one interface: :func:`score_views`.

A strategy scores candidate camera poses (object frame, OpenCV camera) on the current model; the best score
is the next view. Two families share the interface:

* **surface strategies** (``nbvjax.gain``) cast one ray per strided pixel into the hole-filled surface of
  the volume (``nbvjax.raycast.SurfaceField``) with the paper's five exclusion criteria:

  - ``information``: eq. (9) of Krainin et al. 2011, the expected reduction of the surface's entropy,
    sum over counted rays of 0.5 ln(1 + sigma_t^2 / sigma_z^2) x area (nats m^2);
  - ``planetarium`` (alias ``unknown_area``): the visible never-observed (hole-filled) surface area, m^2
    (Connolly 1985);
  - ``average_entropy``: the mean Gaussian entropy of the surface the view sees, above that of a surface
    known to 1 um: ln(sigma_t / 1 um) (so that it is positive wherever the view sees anything)
    (Kriegel et al. style, as listed by Isler et al. 2016);
  - ``random``: a uniform score for every view that sees anything (the baseline);

* **volumetric strategies** (``nbvjax.gain_volumetric``, Isler et al., ICRA 2016) march each ray through
  the voxels' occupancy belief (unknown, empty, observed with its variance) and sum per-voxel terms with
  the visibility P_v(x) = prod over earlier voxels (1 - P_o):

  - ``occlusion_aware``: sum P_v(x) h(x), h the occupancy entropy;
  - ``unobserved_voxel``: the same over unknown voxels only;
  - ``rear_side_voxel``: rays that end on an occupied voxel right behind an unknown one;
  - ``rear_side_entropy``: P_v h summed over the unknown run in front of such rear-side end points;
  - ``proximity_count``: unknown voxels weighted by their closeness to occupied ones.

Only ``information`` is on the scale of the paper's threshold t_q; the others only rank views.
"""

from __future__ import annotations

import jax
import jaxlie
import numpy as np

from nbvjax._checks import check_rigid, require
from nbvjax.gain import view_gains
from nbvjax.gain_volumetric import VOLUMETRIC_GAINS, occupancy_belief, volumetric_gains
from nbvjax.geometry import Occluder
from nbvjax.raycast import surface_field
from nbvjax.sensor import DepthSensor
from nbvjax.volume import Volume

__all__ = [
    "GAIN_OF_STRATEGY",
    "STRATEGIES",
    "STRATEGY_ALIASES",
    "SURFACE_STRATEGIES",
    "VOLUMETRIC_STRATEGIES",
    "is_volumetric",
    "score_views",
    "surface_gain_name",
]

SURFACE_STRATEGIES: tuple[str, ...] = ("information", "planetarium", "unknown_area", "average_entropy", "random")
"""Strategies that score the hole-filled surface (``nbvjax.gain``); ``planetarium`` = ``unknown_area``."""
VOLUMETRIC_STRATEGIES: tuple[str, ...] = tuple(VOLUMETRIC_GAINS)
"""Isler et al. (2016)'s volumetric formulations (``nbvjax.gain_volumetric``)."""
STRATEGIES: tuple[str, ...] = SURFACE_STRATEGIES + VOLUMETRIC_STRATEGIES
"""Every strategy :func:`score_views` (and the scan, the planner and ``nbvjax bench``) accepts."""
GAIN_OF_STRATEGY: dict[str, str] = {"planetarium": "unknown_area"}
"""Strategies whose surface gain has another name in ``nbvjax.gain.GAIN_FUNCTIONS``."""
STRATEGY_ALIASES: tuple[str, ...] = tuple(GAIN_OF_STRATEGY.values())
"""Names in ``STRATEGIES`` that only repeat another strategy (``unknown_area`` is ``planetarium``)."""


def check_strategy(strategy, name: str = "strategy") -> str:
    """``strategy`` if it is one of ``STRATEGIES``, else a ValueError naming ``name`` and the choices."""
    require(
        isinstance(strategy, str) and strategy in STRATEGIES,
        f"{name} must be one of {', '.join(STRATEGIES)}, got {strategy!r}",
    )
    return strategy


def is_volumetric(strategy: str) -> bool:
    """Whether ``strategy`` marches the voxels' occupancy belief (else it scores the surface)."""
    return check_strategy(strategy) in VOLUMETRIC_STRATEGIES


def surface_gain_name(strategy: str) -> str:
    """The name in ``nbvjax.gain.GAIN_FUNCTIONS`` of a surface strategy (``planetarium`` -> ``unknown_area``)."""
    require(check_strategy(strategy) in SURFACE_STRATEGIES, f"strategy {strategy!r} is not a surface strategy")
    return GAIN_OF_STRATEGY.get(strategy, strategy)


def score_views(
    volume: Volume,
    T_obj_cams,
    sensor: DepthSensor,
    strategy: str,
    *,
    stride: int = 8,
    occluder: Occluder | None = None,
    key=None,
    window: tuple[int, int] | str | None = "auto",
) -> np.ndarray:
    """One score per candidate camera pose (higher is better) of ``strategy`` on ``volume``.

    ``T_obj_cams``: (V, 4, 4), (4, 4) or a batched ``jaxlie.SE3``, camera poses in the volume's (object)
    frame, OpenCV camera. ``occluder``: the hand/arm in the object frame (one for all views, or one per view
    with a leading axis V), or None. ``key``: the PRNG key of the ``random`` strategy. ``stride``: one ray
    per stride x stride pixel block. ``window`` (surface strategies): the static ray window of
    ``nbvjax.gain.view_gains`` ("auto" fits the surface, and recompiles whenever its size changes; a fixed
    (rows, cols) compiles once). Returns a (V,) float array (units: the strategy's, module docstring).
    """
    require(isinstance(volume, Volume), f"volume must be an nbvjax.Volume, got {type(volume).__name__}")
    require(isinstance(sensor, DepthSensor), f"sensor must be a DepthSensor, got {type(sensor).__name__}")
    check_strategy(strategy)
    require(isinstance(stride, (int, np.integer)) and stride >= 1, f"stride must be an integer >= 1, got {stride!r}")
    T = check_rigid(T_obj_cams, "T_obj_cams")
    T = jaxlie.SE3(T.wxyz_xyz.reshape(-1, 7))
    if strategy in VOLUMETRIC_STRATEGIES:
        gains = volumetric_gains(occupancy_belief(volume), T, sensor, strategy, stride=int(stride), occluder=occluder)
    else:
        key = jax.random.PRNGKey(0) if key is None else key
        gains = view_gains(
            surface_field(volume),
            T,
            sensor,
            occluder,
            stride=int(stride),
            gain=surface_gain_name(strategy),
            key=key,
            window=window,
        )
    return np.asarray(gains, np.float64).reshape(-1)
