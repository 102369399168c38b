"""The viser server of the viewer: its lights and scene defaults, poses as viser quaternions, and
:func:`show_mesh` (one ``ConfidenceMesh`` in the browser). Poses ``T_a_b`` map frame b to frame a; metres."""

from __future__ import annotations

import socket

import numpy as np

from nbvjax.surface import EMPTY_MESH_MESSAGE, ConfidenceMesh
from nbvjax.viewer.framing import (
    frame_camera,
    framing_points,
    view_direction,
)

HAND_LINK = "bhand_grasp"
ROBOT_COLOR = (0.42, 0.52, 0.78)  # tinted steel blue: never confused with the mesh's confident grey
CHOSEN_COLOR = (230, 0, 230)
UNREACHABLE_COLOR = (150, 150, 175)
AMBIENT_LIGHT = 0.6  # uniform fill light in place of an environment map (see ``_server``)


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port that is free on ``host`` right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def make_server(server=None, *, port: int | None = None, host: str = "127.0.0.1", verbose: bool = False):
    import viser

    if server is not None:
        return server
    server = viser.ViserServer(host=host, port=free_port(host) if port is None else int(port), verbose=verbose)
    server.scene.set_up_direction("+z")
    # No environment map: viser fades its canvas in from 5 % opacity while the map's PMREM is built, which
    # takes tens of seconds in software WebGL; an ambient light and the default lights (no shadows: they
    # are not surface) light the scene from the first frame and keep the paper's colours readable.
    server.scene.configure_environment_map(None)
    server.scene.configure_default_lights(enabled=True, cast_shadow=False)
    server.scene.add_light_ambient("/lights/ambient", intensity=AMBIENT_LIGHT)
    return server


def wxyz(T: np.ndarray) -> np.ndarray:
    import viser.transforms as vtf

    return vtf.SO3.from_matrix(np.asarray(T, np.float64)[:3, :3]).wxyz


def mesh_trimesh(mesh: ConfidenceMesh):
    return mesh.to_trimesh()


def show_mesh(
    mesh: ConfidenceMesh,
    server=None,
    *,
    name: str = "/mesh",
    port: int | None = None,
    host: str = "127.0.0.1",
    T_world_obj=None,
    frame: bool = True,
):
    """Show ``mesh`` (object frame) in the browser, coloured by confidence; returns the ``viser.ViserServer``.

    A new server on a free ``port`` of ``host`` is started unless ``server`` is given. ``T_world_obj``
    (4x4) places the mesh; ``frame`` points the browser camera at it. An empty mesh (no vertices) adds
    nothing to the scene and says so in the GUI panel (``nbvjax.surface.EMPTY_MESH_MESSAGE``; the markdown
    handle is ``server.nbvjax_notice``).
    """
    if not isinstance(mesh, ConfidenceMesh):
        raise ValueError(f"mesh must be a ConfidenceMesh, got {type(mesh).__name__}")
    server = make_server(server, port=port, host=host)
    T = np.eye(4) if T_world_obj is None else np.asarray(T_world_obj, np.float64)
    if mesh.is_empty:
        notice = server.gui.add_markdown(f"**Empty model** — {EMPTY_MESH_MESSAGE}.")
        setattr(server, "nbvjax_notice", notice)  # noqa: B010 (ViserServer declares no such attribute)
    else:
        server.scene.add_mesh_trimesh(name, mesh_trimesh(mesh), wxyz=wxyz(T), position=T[:3, 3])
    if frame:
        points = framing_points(mesh) @ T[:3, :3].T + T[:3, 3]
        frame_camera(server, points if len(points) else T[None, :3, 3], view_direction(mesh, T))
    return server


__all__ = [
    "AMBIENT_LIGHT",
    "CHOSEN_COLOR",
    "HAND_LINK",
    "ROBOT_COLOR",
    "UNREACHABLE_COLOR",
    "free_port",
    "make_server",
    "mesh_trimesh",
    "show_mesh",
    "wxyz",
]
