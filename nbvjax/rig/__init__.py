"""The robot the modeling loop drives: the :class:`Rig` protocol and what it exchanges (``protocol``),
recorded scans (``record``: :class:`RecordingRig`) and their playback (``replay``: :class:`ReplayRig`).

Implementations: ``nbvjax.sim.SimRig`` (the simulator; its ground truth reaches only the metrics),
``ReplayRig`` (a recorded scan), and a real robot's own small class of driver calls.
"""

from nbvjax.rig.protocol import Frames, GraspRequest, GraspResult, Look, Rig
from nbvjax.rig.record import RecordingRig
from nbvjax.rig.replay import ReplayDiverged, ReplayRig

__all__ = ["Frames", "GraspRequest", "GraspResult", "Look", "RecordingRig", "ReplayDiverged", "ReplayRig", "Rig"]
