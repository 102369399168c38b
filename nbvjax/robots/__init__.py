"""Robot descriptions: ``RobotSpec`` (a robot as data, read from TOML) and the bundled robots.

- ``spec``: ``RobotSpec.load(path)`` / ``RobotSpec.from_dict``, ``RobotSpecError`` (a ValueError naming the
  key and the file), ``to_dict`` / ``to_toml`` / ``save`` for the round trip.
- ``wam``: the Barrett WAM + BarrettHand + pan-tilt camera rig (``robots/wam_bhand.urdf``, ``wam_bhand.toml``).
- ``panda``: the Franka Emika Panda + Franka Hand with a fixed camera (``robots/panda.urdf``, ``panda.toml``).
- ``bundled``: where those files are (``bundled_spec_path("wam" | "panda")``); ``urdf_writer``: the URDF
  text helpers both generators use.

Every public name of the former single module ``nbvjax/robots.py`` (now ``wam``) is re-exported here, so
``from nbvjax.robots import X`` keeps working.
"""

from nbvjax.robots import bundled, panda, spec, wam
from nbvjax.robots.bundled import *  # noqa: F403 (each submodule's __all__ is its public surface)
from nbvjax.robots.panda import *  # noqa: F403
from nbvjax.robots.spec import *  # noqa: F403
from nbvjax.robots.wam import *  # noqa: F403

__all__ = []
__all__ += bundled.__all__
__all__ += panda.__all__
__all__ += spec.__all__
__all__ += wam.__all__
