"""The grasp planner's results: a grasp of the object (object frame) and the initial grasp (world frame)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nbvjax.grasps.inputs import rigid64

__all__ = ["Grasp", "InitialGrasp"]


@dataclass(frozen=True)
class Grasp:
    """A grasp of an object (NumPy, float64): a BarrettHand's, or a parallel-jaw hand's
    (``nbvjax.grasps.jaw_candidates``).

    Attributes:
        T_obj_hand: (4, 4) pose of the grasp frame (``bhand_grasp``; a parallel hand's ``grasp_link``) in the
            object frame.
        hand_q: the hand's finger openings at contact: for the BarrettHand (4,) values of
            ``HAND_FINGER_JOINTS`` (spread, F1, F2, F3 proximal), rad; for a parallel hand (2,) jaw values, m.
        score: the BarrettHand's Ferrari-Canny epsilon quality (higher is better; > 0 means force closure);
            a parallel hand's antipodal score in (0, 1] (``nbvjax.grasps.jaw_candidates``).
        contacts: (k, 3) finger contact points in the object frame (k = fingers in contact).
        q_arm: full configuration (``robot.joint_names`` order) reaching the grasp from the table pose,
            with the hand joints set to ``hand_q``; None when not (yet) solved.
        mode: the grasp family, as a ``nbvjax.rig.GraspRequest`` names it: "pinch" for the fingertip
            pinch (``nbvjax.grasps.pinch_grasps``), which a rig executes with a guarded approach that rises
            to the lowest pinch; "regrasp" for the others, closed where planned.
    """

    T_obj_hand: np.ndarray
    hand_q: np.ndarray
    score: float
    contacts: np.ndarray
    q_arm: np.ndarray | None = None
    mode: str = "regrasp"


@dataclass(frozen=True)
class InitialGrasp:
    """The initial grasp of :func:`~nbvjax.grasps.initial_grasp`, in the WORLD frame (robot base, metres, float64).

    Attributes:
        T_world_hand: (4, 4) grasp-frame pose in the world (``bhand_grasp``, or a parallel hand's grasp link).
        hand_q: the finger openings at contact: the BarrettHand's (4,) spread and proximal angles (rad),
            ``HAND_FINGER_JOINTS`` order; a parallel hand's (2,) jaw values (m).
        points: (n, 3) the object's points (world) the grasp was planned on.
        centroid: (3,) centre of the points' principal-axes bounding box (world), the grasp target.
        principal_axis: (3,) unit principal axis of the points (world).
        approach: (3,) unit approach direction (world; the hand's z axis).
        mode: ``"top"`` (principal axis near-horizontal, approach from above) or ``"side"``.
        table_z: height (m) of the table plane at the centroid (fitted or given).
        contacts: (k, 3) finger contact points (world), k = fingers in contact.
        q_arm: full configuration from IK with the hand joints at ``hand_q``, or None when IK failed.
        valid: IK succeeded, at least two fingers touch (a parallel hand: both jaws, inside their friction
            cones) and no hand primitive is below the table.
    """

    T_world_hand: np.ndarray
    hand_q: np.ndarray
    points: np.ndarray
    centroid: np.ndarray
    principal_axis: np.ndarray
    approach: np.ndarray
    mode: str
    table_z: float
    contacts: np.ndarray
    q_arm: np.ndarray | None
    valid: bool

    def as_grasp(self, T_world_obj, score: float = 0.0) -> Grasp:
        """This grasp as a :class:`Grasp` relative to an object at ``T_world_obj`` (4, 4)."""
        T = rigid64(T_world_obj, "T_world_obj")
        T_obj_world = np.linalg.inv(T)
        c = self.contacts @ T_obj_world[:3, :3].T + T_obj_world[:3, 3] if len(self.contacts) else np.zeros((0, 3))
        return Grasp(T_obj_world @ self.T_world_hand, self.hand_q.copy(), float(score), c, self.q_arm)
