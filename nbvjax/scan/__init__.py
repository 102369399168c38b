"""The autonomous modeling loop (paper Sec. III-V), run on the simulated rig.

One module per idea: ``config`` (:class:`ScanConfig`, the strategies ``GAINS`` and their thresholds),
``state`` (:class:`ScanState`, :class:`ScanError`), ``records`` (the typed history: :class:`ViewRecord`,
:class:`GraspRecord` and their candidates), ``world`` (the simulator and the ground truth), ``planning``
(the planning calls), ``model`` (the volume and fusion), ``loop`` (:class:`Scanner`, the steps; its
docstring describes the loop and its completion threshold), ``persist`` (:func:`save_state`,
:func:`load_state`), ``run`` (:func:`run_scan`, :class:`ScanResult`, :func:`write_checkpoint`) and
``clock`` (``TIMING_KEYS``, the time split).

The state advances in *steps* (the initial grasp, one view, one re-grasp). After every step the whole
state (volume bit for bit, the history, joints, the sensor-noise generator's state) can be written to a
run directory and read back, so that a resumed scan continues exactly as an uninterrupted one.
Frames: world = robot base (z up, metres); the volume and every view pose live in the object frame (the
mesh's frame in the simulator, reported by the simulated tracker); radians, seconds.
"""

from nbvjax.scan.clock import TIMING_KEYS, Clock
from nbvjax.scan.config import GAIN_OF_STRATEGY, GAINS, SEES_ANYTHING, ScanConfig
from nbvjax.scan.loop import Scanner
from nbvjax.scan.model import FRAME_BATCH
from nbvjax.scan.persist import STATE_VERSION, load_state, save_state
from nbvjax.scan.planning import ScanPlanner
from nbvjax.scan.records import GraspCandidate, GraspRecord, ViewCandidates, ViewRecord
from nbvjax.scan.run import ScanResult, run_scan, write_checkpoint
from nbvjax.scan.state import ScanError, ScanState
from nbvjax.sim.world import SimRig, SimWorld

__all__ = [
    "FRAME_BATCH",
    "GAINS",
    "GAIN_OF_STRATEGY",
    "SEES_ANYTHING",
    "STATE_VERSION",
    "TIMING_KEYS",
    "Clock",
    "GraspCandidate",
    "GraspRecord",
    "ScanConfig",
    "ScanError",
    "ScanPlanner",
    "ScanResult",
    "ScanState",
    "Scanner",
    "SimRig",
    "SimWorld",
    "ViewCandidates",
    "ViewRecord",
    "load_state",
    "run_scan",
    "save_state",
    "write_checkpoint",
]
