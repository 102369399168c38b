"""``Robot``: the kinematic tree of a URDF as arrays (joint origins, axes, mimic maps, limits, primitives).

Links are stored in a topological order (every parent before its children, root first), which is the
order of ``link_names`` and of the poses ``forward_kinematics`` returns. Link i (i > 0) is the child of
exactly one joint; that joint's fixed origin ``T_parent_joint`` and motion (rotation about, or translation
along, ``joint_axis`` expressed in the joint frame) give ``T_parent_link = origin @ motion(value)``, with
``value = multiplier * q[q_index] + offset`` (``multiplier = 1``, ``offset = 0`` for an actuated joint; a
mimic joint points at its source). Fixed joints have ``q_index = -1``. Units: metres, radians, seconds.
"""

from __future__ import annotations

import equinox as eqx
import numpy as np
from jax.typing import DTypeLike
from jaxtyping import Array, Float

from nbvjax.kinematics.joint_types import FIXED, PRISMATIC, REVOLUTE
from nbvjax.kinematics.urdf import parse_urdf


class Robot(eqx.Module):
    """Kinematic tree of a robot; arrays are pytree leaves, names and topology are static."""

    joint_origin: Float[Array, "links 4 4"]  # T_parent_jointframe per link; identity for the root
    joint_axis: Float[Array, "links 3"]  # unit axis in the joint frame; zeros for fixed joints
    joint_multiplier: Float[Array, " links"]
    joint_offset: Float[Array, " links"]  # rad or m
    lower: Float[Array, " dof"]  # rad or m; -inf for continuous joints
    upper: Float[Array, " dof"]
    velocity_limit: Float[Array, " dof"]  # rad/s or m/s; inf where the URDF gives none
    capsule_start: Float[Array, "caps 3"]  # in the frame of link capsule_link[k]
    capsule_end: Float[Array, "caps 3"]
    capsule_radius: Float[Array, " caps"]
    box_pose: Float[Array, "boxes 4 4"]  # T_link_box of box k, in link box_link[k]
    box_half_extents: Float[Array, "boxes 3"]

    name: str = eqx.field(static=True)
    link_names: tuple[str, ...] = eqx.field(static=True)
    joint_names: tuple[str, ...] = eqx.field(static=True)  # actuated joints, in q order
    link_parent: tuple[int, ...] = eqx.field(static=True)  # -1 for the root
    link_joint: tuple[str, ...] = eqx.field(static=True)  # name of the joint whose child is the link
    link_type: tuple[int, ...] = eqx.field(static=True)  # FIXED, REVOLUTE or PRISMATIC
    link_q_index: tuple[int, ...] = eqx.field(static=True)  # actuated joint driving the link; -1 if fixed
    capsule_link: tuple[int, ...] = eqx.field(static=True)
    box_link: tuple[int, ...] = eqx.field(static=True)

    @property
    def num_links(self) -> int:
        return len(self.link_names)

    @property
    def num_joints(self) -> int:
        """Number of actuated joints (the length of q)."""
        return len(self.joint_names)

    @property
    def root_link(self) -> str:
        return self.link_names[0]

    def link_index(self, name: str) -> int:
        """Index of link ``name`` in ``link_names``; ValueError naming the known links otherwise."""
        if not isinstance(name, str) or name not in self.link_names:
            raise ValueError(f"unknown link name {name!r}; robot {self.name!r} has links {list(self.link_names)}")
        return self.link_names.index(name)

    def joint_index(self, name: str) -> int:
        """Index of actuated joint ``name`` in ``joint_names`` (and in q)."""
        if not isinstance(name, str) or name not in self.joint_names:
            raise ValueError(f"unknown actuated joint name {name!r}; robot {self.name!r} has {list(self.joint_names)}")
        return self.joint_names.index(name)

    def chain(self, link: str) -> tuple[int, ...]:
        """Link indices from the root to ``link`` (both included)."""
        i = self.link_index(link)
        path = []
        while i >= 0:
            path.append(i)
            i = self.link_parent[i]
        return tuple(reversed(path))

    def chain_joints(self, link: str) -> tuple[str, ...]:
        """Actuated joints (incl. sources of mimic joints) that move ``link``, in q order."""
        used = {self.link_q_index[i] for i in self.chain(link) if self.link_q_index[i] >= 0}
        return tuple(self.joint_names[k] for k in sorted(used))

    def depth_levels(self) -> tuple[tuple[int, ...], ...]:
        """Non-root links grouped by depth in the tree (level d: all links d joints below the root)."""
        depth = [0] * self.num_links
        for i in range(1, self.num_links):
            depth[i] = depth[self.link_parent[i]] + 1
        levels = [[] for _ in range(max(depth, default=0))]
        for i in range(1, self.num_links):
            levels[depth[i] - 1].append(i)
        return tuple(tuple(level) for level in levels)

    @classmethod
    def from_urdf(cls, path, dtype: DTypeLike = np.float32, *, collision_meshes: bool = True) -> Robot:
        """Load a URDF file (or an already loaded ``yourdfpy.URDF``) into a ``Robot``.

        Supports revolute, continuous, prismatic, fixed and mimic joints; visual meshes are never opened.
        Collision cylinders, spheres and boxes are kept as primitives (cylinder -> capsule of the same
        overall length, sphere -> zero-length capsule); collision meshes become the tighter of a bounding
        capsule and box (``nbvjax.kinematics.mesh_fit``; files found relative to the URDF, ``package://``
        and ``file://`` too), or are left out with ``collision_meshes=False`` (the kinematics alone). Raises
        ValueError for a missing or malformed file, a collision mesh that cannot be found or read (naming
        the link and the file), or an unsupported joint type (floating, planar).
        """
        return cls(**parse_urdf(path, dtype, collision_meshes))

    def __repr__(self) -> str:
        return (
            f"Robot({self.name!r}, links={self.num_links}, actuated={self.num_joints}, "
            f"capsules={len(self.capsule_link)}, boxes={len(self.box_link)})"
        )


__all__ = ["FIXED", "PRISMATIC", "REVOLUTE", "Robot"]
