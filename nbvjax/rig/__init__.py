"""The robot the modeling loop drives: the :class:`Rig` protocol and what it exchanges (``protocol``),
recorded scans (``record``: :class:`RecordingRig`), their playback (``replay``: :class:`ReplayRig`) and
the example adapter for a real robot (``driver``: :class:`DriverRig` over a :class:`Driver`).

Implementations: ``nbvjax.sim.SimRig`` (the simulator; its ground truth reaches only the metrics),
``ReplayRig`` (a recorded scan), and ``DriverRig`` (``driver``: a real robot behind ten plain driver calls).
"""

from nbvjax.rig.driver import Driver, DriverRig
from nbvjax.rig.protocol import Frames, GraspRequest, GraspResult, Look, Rig
from nbvjax.rig.record import RecordingRig
from nbvjax.rig.replay import ReplayDiverged, ReplayRig

__all__ = [
    "Driver",
    "DriverRig",
    "Frames",
    "GraspRequest",
    "GraspResult",
    "Look",
    "RecordingRig",
    "ReplayDiverged",
    "ReplayRig",
    "Rig",
]
