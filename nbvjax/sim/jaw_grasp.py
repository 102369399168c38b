"""How the simulated rig executes a parallel-jaw grasp (``nbvjax.sim.SimRig.grasp`` with a ``ParallelHand``).

On the true object resting on the table (its exact signed distance) and the table plane:

* the guarded approach (a request with ``approach`` > 0) is :func:`nbvjax.grasps.jaw_initial.place_jaws` from
  the true pose of the commanded joints: the open gripper moves along its z axis until it touches the object
  or the table, then backs off (5 mm steps, up to ``max_backoff``) until the jaws hold;
* the jaws close (:func:`close_on_truth`) on the object and the table together (fingers resting on the table
  within ``nbvjax.grasps.initial.TABLE_TOLERANCE`` slide along it), coupled, the first contact
  stopping both; while one jaw alone touches, the wrist complies along the jaws' axis (the hand moves by
  half the other jaw's gap, the object stays: :meth:`nbvjax.hands.ParallelHand.close_centred`);
* a jaw *holds* when it touches the object (within ``CONTACT_TOL``) and its push lies inside the friction
  cone there (:func:`nbvjax.hands.antipodal_check`, mu = 0.5): a jaw outside its cone would slip. The rig
  reports these as the fingers' ``touching`` (two of two: the grasp holds).

World frame (robot base, z up), metres.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from nbvjax.grasps.closing import host_field
from nbvjax.grasps.initial import TABLE_TOLERANCE, table_fields
from nbvjax.hands import ParallelHand, antipodal_check

__all__ = ["CONTACT_TOL", "close_on_truth"]

CONTACT_TOL = 0.003
"""m: a jaw this close to the true object touches it (the BarrettHand's fingers in ``finger_contacts``: 3 mm)."""


def close_on_truth(
    hand: ParallelHand, T_world_hand: np.ndarray, sdf, table_z: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Close the jaws with the grasp frame at ``T_world_hand`` (the true pose, 4 x 4) on the true object
    ``sdf`` (host callable world (N, 3) -> (N,), m) and the table top at height ``table_z`` (this module's
    docstring). Returns (the grasp frame's true pose after the wrist complied (4, 4), the jaw opening (2,) m,
    which jaws hold the object (2,) bool)."""
    T = np.asarray(T_world_hand, np.float64)
    R = T[:3, :3]
    # The table a hand clear of it within TABLE_TOLERANCE rests on: its fingers slide along it as they close.
    _, env_fn = table_fields(sdf, np.array([0.0, 0.0, 1.0]), float(table_z) - TABLE_TOLERANCE)
    R32, t32 = jnp.asarray(R, jnp.float32), jnp.asarray(T[:3, 3], jnp.float32)
    t, opening, _ = hand.close_centred(host_field(env_fn), R32, t32)
    t, opening = np.asarray(t, np.float64), np.asarray(opening, np.float64)
    obj = host_field(sdf)
    jaws = np.asarray(hand.jaws_at(hand.fraction(jnp.asarray(opening, jnp.float32))), np.float64) @ R.T + t
    gap = np.array([np.min(np.asarray(obj(jaws[i]), np.float64) - np.asarray(hand.jaw_radius[i])) for i in range(2)])
    touching = gap <= CONTACT_TOL
    R32, t32 = jnp.asarray(R, jnp.float32), jnp.asarray(t, jnp.float32)
    check = antipodal_check(hand, obj, R32, t32, jnp.asarray(opening, jnp.float32), jnp.asarray(touching))
    T_out = T.copy()
    T_out[:3, 3] = t
    return T_out, opening, touching & np.asarray(check.in_cone, bool)
