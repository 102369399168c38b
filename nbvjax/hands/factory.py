"""``hand_for``: the :class:`~nbvjax.hands.base.Hand` a robot spec or a hand name asks for.

``"barrett"`` is the BH8-280 of the bundled WAM (:class:`~nbvjax.hands.barrett.BarrettHand`, frame
``bhand_grasp``); ``"parallel"`` a two-jaw gripper (:class:`~nbvjax.hands.parallel.ParallelHand`): from a
``RobotSpec`` its ``grasp_link``, ``finger_joints`` and ``hand_links``, from the name alone the bundled
Panda's (``panda_grasp``, ``PANDA_FINGER_JOINTS``, ``PANDA_HAND_LINKS``). Metres, radians.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from nbvjax.grasps.hand import HAND_FRAME
from nbvjax.hands.barrett import BarrettHand
from nbvjax.hands.base import Hand
from nbvjax.hands.parallel import ParallelHand
from nbvjax.kinematics import Robot
from nbvjax.robots import (
    HAND_FINGER_JOINTS,
    PANDA_FINGER_JOINTS,
    PANDA_HAND_LINKS,
    panda_urdf_path,
    wam_bhand_urdf_path,
)
from nbvjax.robots.spec import HANDS, RobotSpec, RobotSpecError

__all__ = ["PANDA_GRASP_LINK", "hand_for"]

if TYPE_CHECKING:  # both implement the protocol (checked by pyright, nothing at run time)
    _HANDS: tuple[type[Hand], ...] = (BarrettHand, ParallelHand)

PANDA_GRASP_LINK = "panda_grasp"
"""The bundled Panda's grasp frame (``robots/panda.toml`` ``grasp_link``)."""


def _barrett_from_spec(spec: RobotSpec, robot: Robot | None) -> BarrettHand:
    if spec.grasp_link != HAND_FRAME:
        raise RobotSpecError(spec.source, "grasp_link", f"is {spec.grasp_link!r}; the BarrettHand's is {HAND_FRAME!r}")
    missing = [j for j in HAND_FINGER_JOINTS if j not in spec.finger_joints]
    if missing:
        raise RobotSpecError(spec.source, "finger_joints", f"lacks the BarrettHand joints {missing}")
    try:
        return BarrettHand.create(spec.load_robot() if robot is None else robot)
    except ValueError as e:
        raise RobotSpecError(spec.source, "urdf", f"not the BarrettHand model: {e}") from e


def hand_for(spec_or_name: RobotSpec | str, robot: Robot | None = None) -> BarrettHand | ParallelHand:
    """The hand of a ``RobotSpec`` (its ``hand`` key) or of a hand name, ``"barrett"`` or ``"parallel"``.

    ``robot``: the URDF's ``Robot``; default the spec's URDF (``spec.load_robot()``), or for a name the
    bundled robot's (WAM + BarrettHand, Panda + Franka Hand). Raises ValueError naming ``spec_or_name`` for
    anything else, and (a ``RobotSpecError`` for a spec) naming the key for a hand that cannot close.
    """
    if isinstance(spec_or_name, RobotSpec):
        if spec_or_name.hand == "barrett":
            return _barrett_from_spec(spec_or_name, robot)
        return ParallelHand.from_spec(spec_or_name, robot)
    if spec_or_name == "barrett":
        return BarrettHand.create(Robot.from_urdf(wam_bhand_urdf_path()) if robot is None else robot)
    if spec_or_name == "parallel":
        robot = Robot.from_urdf(panda_urdf_path()) if robot is None else robot
        return ParallelHand.from_robot(robot, PANDA_GRASP_LINK, PANDA_FINGER_JOINTS, PANDA_HAND_LINKS)
    raise ValueError(f"spec_or_name must be a RobotSpec or one of {list(HANDS)}, got {spec_or_name!r}")
