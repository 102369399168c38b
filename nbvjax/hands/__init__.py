"""Hands behind one interface, for the grasp planner, the occluder and the simulator (issue 19).

* :class:`Hand` (:mod:`~nbvjax.hands.base`): the protocol — the grasp frame (``grasp_link``, z = approach),
  the finger joints with their open/closed openings, the collision geometry sampled at points
  (:class:`HandPoints`, grasp frame) at an opening, ``close`` against a signed distance field (scan +
  bisection, jit-able, vmappable), ``set_opening`` (the robot configuration) and ``occluder`` (capsules and
  boxes at a configuration, root frame, for the fusion's hand carving). :func:`approach` slides an open
  hand in until contact.
* :class:`BarrettHand` (:mod:`~nbvjax.hands.barrett`): the BH8-280, a wrapper of :mod:`nbvjax.grasps.hand`
  and :mod:`nbvjax.grasps.closing` with their numbers unchanged.
* :class:`ParallelHand` (:mod:`~nbvjax.hands.parallel`, the URDF read in :mod:`~nbvjax.hands.jaws`): two
  coupled prismatic jaws (the Franka Hand), the first contact stops both; :func:`antipodal_check`
  (:mod:`~nbvjax.hands.antipodal`): both jaws touch inside their friction cones.
* :func:`hand_for` (:mod:`~nbvjax.hands.factory`): the hand of a ``RobotSpec`` or of ``"barrett"`` /
  ``"parallel"``; a hand that cannot close raises :class:`HandError` (a ValueError naming the key).

Metres, radians; signed distances positive outside the object.
"""

from nbvjax.hands.antipodal import MU, AntipodalCheck, antipodal_check, friction_cone_cos
from nbvjax.hands.barrett import BarrettHand
from nbvjax.hands.base import FieldFn, Hand, HandPoints, approach
from nbvjax.hands.factory import PANDA_GRASP_LINK, hand_for
from nbvjax.hands.jaws import HandError, JawGeometry, jaw_geometry
from nbvjax.hands.parallel import CONTACT_TOL, ParallelHand

__all__ = [
    "CONTACT_TOL",
    "MU",
    "PANDA_GRASP_LINK",
    "AntipodalCheck",
    "BarrettHand",
    "FieldFn",
    "Hand",
    "HandError",
    "HandPoints",
    "JawGeometry",
    "ParallelHand",
    "antipodal_check",
    "approach",
    "friction_cone_cos",
    "hand_for",
    "jaw_geometry",
]
