"""Grasps for the BarrettHand: the initial grasp (paper Sec. V) and candidate regrasps (Sec. IV).

* :func:`initial_grasp` (:mod:`~nbvjax.grasps.initial`, perception in :mod:`~nbvjax.grasps.perception`):
  back-project one depth image, fit and remove the table plane, keep the largest cluster above it, PCA;
  approach perpendicular to the principal axis, slide in until contact, close the fingers, IK.
* :func:`candidate_grasps` (:mod:`~nbvjax.grasps.candidates`, evaluated in
  :mod:`~nbvjax.grasps.evaluation`): on a :class:`~nbvjax.volume.Volume` (object frame), approaches on a
  Fibonacci lattice, rolls and spreads; slide in, back off, close against the volume's metric distance
  field (:mod:`~nbvjax.grasps.field`), reject illegal grasps, rank by the Ferrari-Canny epsilon
  (:mod:`~nbvjax.grasps.quality`), keep the best ``top_k`` the arm reaches (:mod:`~nbvjax.grasps.arm`).
* :func:`pinch_grasps` (:mod:`~nbvjax.grasps.pinch`): the fingertip pinch, the family for objects lower
  than the fingers are long (the initial grasp falls back on it when no ordinary grasp is valid; the scan
  re-grasps a model lower than ``LOW_OBJECT_HEIGHT`` (:func:`model_height`) with it first).
* :func:`close_fingers` (:mod:`~nbvjax.grasps.closing`): the finger closure alone, against any
  signed-distance callable; the hand model it closes: :mod:`~nbvjax.grasps.hand`.

Frames: ``bhand_grasp`` (``HAND_FRAME``) is the palm surface centre, z = approach (out of the palm),
fingers F1/F2 on its -y side, F3 on +y (nbvjax.robots); world = the robot base frame (z up). Metres,
radians; signed distances positive outside the object.
"""

from nbvjax.grasps.arm import IK_BATCH, IK_SEEDS, solve_arm
from nbvjax.grasps.candidates import TABLE_Z, CandidateOptions, candidate_grasps, pinch_grasps
from nbvjax.grasps.closing import close_fingers
from nbvjax.grasps.evaluation import CandidateBatch
from nbvjax.grasps.field import metric_distance, metric_field
from nbvjax.grasps.hand import HAND_FRAME, N_TABLE
from nbvjax.grasps.initial import initial_grasp, initial_grasps
from nbvjax.grasps.pinch import LOW_OBJECT_HEIGHT, model_height
from nbvjax.grasps.quality import epsilon_quality
from nbvjax.grasps.results import Grasp, InitialGrasp

__all__ = [
    "HAND_FRAME",
    "IK_BATCH",
    "IK_SEEDS",
    "LOW_OBJECT_HEIGHT",
    "N_TABLE",
    "TABLE_Z",
    "CandidateBatch",
    "CandidateOptions",
    "Grasp",
    "InitialGrasp",
    "candidate_grasps",
    "close_fingers",
    "epsilon_quality",
    "initial_grasp",
    "initial_grasps",
    "metric_distance",
    "metric_field",
    "model_height",
    "pinch_grasps",
    "solve_arm",
]
