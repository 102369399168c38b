"""Robot kinematics: ``Robot`` arrays from a URDF, forward kinematics, Jacobians, batched IK, trajectory time.

Frames: every pose is ``T_root_link`` (root = the URDF's root link) unless stated; metres, radians, seconds.
"""

from nbvjax.kinematics.fk import forward_kinematics, jacobian, link_poses
from nbvjax.kinematics.hand import finger_poses, set_joints
from nbvjax.kinematics.ik import IKResult, solve_ik
from nbvjax.kinematics.robot import Robot
from nbvjax.kinematics.trajectory import trajectory_time

__all__ = [
    "IKResult",
    "Robot",
    "finger_poses",
    "forward_kinematics",
    "jacobian",
    "link_poses",
    "set_joints",
    "solve_ik",
    "trajectory_time",
]
