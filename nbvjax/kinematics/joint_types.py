"""Joint type codes of ``Robot.link_type`` and the URDF joint types each one stands for.

Shared by the URDF parser (which maps URDF ``type`` attributes to codes) and by the kinematics that
branch on them (``fk``, ``chain``). A continuous joint is a revolute joint without limits.
"""

from __future__ import annotations

FIXED, REVOLUTE, PRISMATIC = 0, 1, 2
URDF_JOINT_TYPES = {"fixed": FIXED, "revolute": REVOLUTE, "continuous": REVOLUTE, "prismatic": PRISMATIC}

__all__ = ["FIXED", "PRISMATIC", "REVOLUTE", "URDF_JOINT_TYPES"]
