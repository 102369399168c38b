"""The autonomous modeling loop (paper Sec. III-V), driving any ``nbvjax.rig.Rig`` (the simulator by default).

One module per idea: ``config`` (:class:`ScanConfig`, the strategies ``GAINS`` and their thresholds),
``state`` (:class:`ScanState`, :class:`ScanError`), ``records`` (the typed history: :class:`ViewRecord`,
:class:`GraspRecord` and their candidates), ``looks`` (the first looks and the perceived object frame),
``planning`` (the planning calls), ``model`` (the volume and fusion), ``table_band`` (which of the table
band's measurements are the object's), ``tracked`` (fusion at tracked poses),
``loop`` (:class:`Scanner`, the steps; its docstring describes the loop and its completion threshold),
``grasp_steps`` (the initial grasp, put-down and re-grasp steps, executed by the rig), ``persist``
(:func:`save_state`, :func:`load_state`), ``run`` (:func:`run_scan`, :func:`replay_scan`, :class:`ScanResult`,
:func:`write_checkpoint`) and ``clock`` (``TIMING_KEYS``, the time split). The simulator and its ground
truth are ``nbvjax.sim.SimRig`` and ``SimRig.truth`` (re-exported here as ``SimRig``; ``SimWorld`` is its
former name).

The state advances in *steps* (the initial grasp, one view, one re-grasp). After every step the whole
state (volume bit for bit, the history, joints, the rig's own checkpoint) can be written to a run
directory and read back, so that a resumed scan continues exactly as an uninterrupted one. Frames: world =
robot base (z up, metres); the volume and every view pose live in the object frame the scan perceived
from its first looks; radians, seconds.
"""

from nbvjax.scan.clock import TIMING_KEYS, Clock
from nbvjax.scan.config import GAIN_OF_STRATEGY, GAINS, SEES_ANYTHING, ScanConfig
from nbvjax.scan.loop import Scanner
from nbvjax.scan.model import FRAME_BATCH
from nbvjax.scan.persist import STATE_VERSION, load_state, save_state
from nbvjax.scan.planning import ScanPlanner
from nbvjax.scan.records import GraspCandidate, GraspRecord, ViewCandidates, ViewRecord
from nbvjax.scan.run import ScanResult, replay_scan, run_scan, write_checkpoint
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
    "replay_scan",
    "run_scan",
    "save_state",
    "write_checkpoint",
]
