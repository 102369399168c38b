"""Browser viewer (viser) for confidence meshes and recorded scans.

* :func:`show_mesh`: one ``ConfidenceMesh`` in the browser, coloured as in the paper (grey confident,
  red hole-filled, shades between); returns the ``viser.ViserServer`` (for notebooks).
* :func:`view_run` / :class:`RunViewer`: a run directory written by ``nbvjax scan --out`` shown in the
  robot's world (root) frame: the robot from its URDF at each view's joints, the object's mesh in the
  hand at ``T_world_obj = FK(q)[bhand_grasp] @ T_hand_obj``, the candidate views of that step as camera
  frustums coloured by quality (viridis; the chosen one magenta and larger, unreachable ones small and
  grey), a timeline slider over the views, and a button that computes the next view live from the saved
  volume. The browser camera opens framing the object.

Poses ``T_a_b`` map points in frame b to frame a; metres. Nothing in the library imports this module.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from nbvjax.rundir import RunDirError
from nbvjax.viewer.framing import (
    ASPECT,
    FILL,
    FRUSTUM_PER_RADIUS,
    FRUSTUM_SCALE,
    VIEW_FOV,
    framing_distance,
    framing_points,
    frustum_scale,
)
from nbvjax.viewer.run_viewer import RunViewer
from nbvjax.viewer.scene import (
    AMBIENT_LIGHT,
    CHOSEN_COLOR,
    HAND_LINK,
    ROBOT_COLOR,
    UNREACHABLE_COLOR,
    free_port,
    show_mesh,
)


def view_run(
    run_dir: str | Path, *, port: int | None = None, host: str = "127.0.0.1", block: bool = False, verbose: bool = False
):
    """Open ``run_dir`` (as written by ``nbvjax scan --out``) in the browser; returns the ``viser.ViserServer``.

    ``port`` None picks a free one. ``block`` serves until interrupted (Ctrl-C), then stops the server.
    Raises :class:`nbvjax.rundir.RunDirError` (a ValueError) naming the missing or bad file when the
    directory is missing or incomplete. The :class:`RunViewer` is ``server.nbvjax_viewer``.
    """
    viewer = RunViewer(run_dir, port=port, host=host, verbose=verbose)
    server = viewer.server
    setattr(server, "nbvjax_viewer", viewer)  # noqa: B010 (ViserServer declares no such attribute)
    if block:
        print(f"nbvjax viewer: {viewer.url} (Ctrl-C to stop)", flush=True)
        try:
            while True:
                time.sleep(1.0)
        except KeyboardInterrupt:
            pass
        finally:
            server.stop()
    return server


def cli_view(run_dir: str | Path, port: int | None = None, host: str = "127.0.0.1") -> int:
    """``nbvjax view RUN_DIR [--port PORT]``: serve until Ctrl-C; a bad RUN_DIR prints one line, exit code 2."""
    try:
        view_run(run_dir, port=port, host=host, block=True)
    except RunDirError as e:
        print(f"nbvjax view: {e}", file=sys.stderr)
        return 2
    return 0


__all__ = [
    "AMBIENT_LIGHT",
    "ASPECT",
    "CHOSEN_COLOR",
    "FILL",
    "FRUSTUM_PER_RADIUS",
    "FRUSTUM_SCALE",
    "HAND_LINK",
    "ROBOT_COLOR",
    "UNREACHABLE_COLOR",
    "VIEW_FOV",
    "RunViewer",
    "cli_view",
    "framing_distance",
    "framing_points",
    "free_port",
    "frustum_scale",
    "show_mesh",
    "view_run",
]
