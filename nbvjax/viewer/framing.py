"""Where the browser camera starts: the observed surface framed from a direction that shows both the
confident and the hole-filled side, away from the hand. World (robot root) frame, metres."""

from __future__ import annotations

import numpy as np

from nbvjax.surface import ConfidenceMesh

FILL = 0.7  # fraction of the field of view (vertical, or horizontal if that binds) the object spans at start
ASPECT = 1.6  # width / height assumed for framing (the browser's aspect is not known before it connects)
VIEW_FOV = np.deg2rad(50.0)  # vertical field of view of the browser camera
FRUSTUM_SCALE = 0.06  # m: the largest candidate frustum drawn
FRUSTUM_PER_RADIUS = 0.3  # a candidate frustum is at most this fraction of the object's bounding radius


def framing_distance(points: np.ndarray, center: np.ndarray, direction: np.ndarray, aspect: float = ASPECT) -> float:
    """Distance (m) from ``center`` along the unit ``direction`` at which a z-up perspective camera looking
    back at ``center`` sees ``points`` (N, 3; world frame, m) fill FILL of its vertical field of view, or
    of its horizontal one (``aspect`` = width / height) if that binds first."""
    forward = -np.asarray(direction, np.float64)
    right = np.cross(forward, (0.0, 0.0, 1.0))
    if np.linalg.norm(right) < 1e-6:  # looking straight up or down: any horizontal axis will do
        right = np.array([1.0, 0.0, 0.0])
    right = right / np.linalg.norm(right)
    up = np.cross(right, forward)
    rel = np.asarray(points, np.float64).reshape(-1, 3) - center
    tan_v = FILL * np.tan(VIEW_FOV / 2.0)  # |y| / depth of a point FILL of the way to the frame's edge
    tan_h = FILL * aspect * np.tan(VIEW_FOV / 2.0)
    if len(rel) == 0:
        return 0.05 / tan_v
    # Each point's depth from the camera shrinks by its offset towards it; keep every one inside the frame.
    towards = rel @ -forward
    need = np.maximum(np.abs(rel @ up) / tan_v, np.abs(rel @ right) / tan_h) + towards
    return float(max(need.max(), 1e-3))


def frame_camera(server, points: np.ndarray, direction: np.ndarray, clients=None) -> tuple[np.ndarray, np.ndarray]:
    """Point the initial camera (and ``clients``' cameras) from ``direction`` at the centre of ``points``
    (N, 3; world, m) so that they fill FILL of the view (``framing_distance``). Returns (position, look_at)."""
    d = np.asarray(direction, np.float64)
    d = d / max(np.linalg.norm(d), 1e-12)
    center, _ = bounds(np.asarray(points, np.float64).reshape(-1, 3))
    dist = framing_distance(points, center, d)
    position = np.asarray(center, np.float64) + dist * d
    up = (0.0, 0.0, 1.0)
    cam = server.initial_camera
    cam.fov = float(VIEW_FOV)
    cam.near = float(max(1e-3, 0.05 * dist))
    cam.up = up
    cam.look_at = tuple(center)
    cam.position = tuple(position)
    for client in clients if clients is not None else server.get_clients().values():
        if not camera_ready(client):
            continue  # its camera opens at the initial camera
        with client.atomic():
            client.camera.fov = float(VIEW_FOV)
            client.camera.up_direction = up
            client.camera.position = tuple(position)  # moves look_at along; so set look_at after it
            client.camera.look_at = tuple(center)
    return position, np.asarray(center, np.float64)


def camera_ready(client) -> bool:
    """Whether ``client`` has reported its camera yet (viser's camera getters need that)."""
    try:
        _ = client.camera.position
    except AssertionError:
        return False
    return True


def frustum_scale(radius: float) -> float:
    """Size (m) of a candidate frustum for an object of bounding ``radius`` (m): small enough that the
    candidates around the object never hide it, at most ``FRUSTUM_SCALE``."""
    return float(min(FRUSTUM_SCALE, FRUSTUM_PER_RADIUS * max(radius, 1e-3)))


def bounds(vertices: np.ndarray) -> tuple[np.ndarray, float]:
    """Centre of the bounding box and radius of the sphere about it that holds every vertex."""
    if len(vertices) == 0:
        return np.zeros(3), 0.05
    center = 0.5 * (vertices.min(axis=0) + vertices.max(axis=0))
    return center, float(np.linalg.norm(vertices - center, axis=1).max())


def framing_points(mesh: ConfidenceMesh) -> np.ndarray:
    """The vertices (object frame, m) the browser camera frames: the observed ones. Hole-filled surface
    closes unseen space up to the volume's faces, so it can reach far beyond the object (the whole volume
    box, for an object held in a large volume); it is framed only when nothing has been observed."""
    observed = ~mesh.hole_filled
    return np.asarray(mesh.vertices[observed] if observed.sum() >= 3 else mesh.vertices, np.float64)


def view_direction(mesh: ConfidenceMesh, T_world_obj: np.ndarray, avoid_world: np.ndarray | None = None) -> np.ndarray:
    """A world direction from the object centre to put the browser camera on.

    It looks across the axis from the confident to the hole-filled part of the surface (so both show,
    side by side), away from ``avoid_world`` (e.g. the hand, relative to the object centre) and a little
    from above.
    """
    R = np.asarray(T_world_obj, np.float64)[:3, :3]
    up = np.array([0.0, 0.0, 1.0])
    base = 0.4 * up
    if avoid_world is not None and np.linalg.norm(avoid_world) > 1e-9:
        base = base - np.asarray(avoid_world, np.float64) / np.linalg.norm(avoid_world)
    if np.linalg.norm(base) < 1e-6:
        base = np.array([1.0, -1.0, 0.4])
    axis = np.zeros(3)
    if not mesh.is_empty:
        conf = mesh.confidence()
        good, bad = conf > 0.5, conf <= 0.5
        if good.any() and bad.any():
            axis = R @ (mesh.vertices[good].mean(axis=0) - mesh.vertices[bad].mean(axis=0))
    if np.linalg.norm(axis) > 1e-9:
        a = axis / np.linalg.norm(axis)
        d = base - (base @ a) * a
        if np.linalg.norm(d) < 0.2 * np.linalg.norm(base):  # base along the axis: any perpendicular will do
            d = np.cross(a, up if abs(a @ up) < 0.9 else np.array([1.0, 0.0, 0.0]))
    else:
        d = base
    return d / np.linalg.norm(d)


__all__ = [
    "ASPECT",
    "FILL",
    "FRUSTUM_PER_RADIUS",
    "FRUSTUM_SCALE",
    "VIEW_FOV",
    "bounds",
    "camera_ready",
    "frame_camera",
    "framing_distance",
    "framing_points",
    "frustum_scale",
    "view_direction",
]
