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

import socket
import sys
import threading
import time
from pathlib import Path

import numpy as np

from nbvjax.rundir import Run, RunDirError, load_run
from nbvjax.surface import EMPTY_MESH_MESSAGE, ConfidenceMesh

HAND_LINK = "bhand_grasp"
ROBOT_COLOR = (0.42, 0.52, 0.78)  # tinted steel blue: never confused with the mesh's confident grey
CHOSEN_COLOR = (230, 0, 230)
UNREACHABLE_COLOR = (150, 150, 175)
FRUSTUM_SCALE = 0.06  # m: the largest candidate frustum drawn
FRUSTUM_PER_RADIUS = 0.3  # a candidate frustum is at most this fraction of the object's bounding radius
VIEW_FOV = np.deg2rad(50.0)  # vertical field of view of the browser camera
AMBIENT_LIGHT = 0.6  # uniform fill light in place of an environment map (see ``_server``)
FILL = 0.7  # fraction of the field of view (vertical, or horizontal if that binds) the object spans at start
ASPECT = 1.6  # width / height assumed for framing (the browser's aspect is not known before it connects)


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port that is free on ``host`` right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def _server(server=None, *, port: int | None = None, host: str = "127.0.0.1", verbose: bool = False):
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


def _wxyz(T: np.ndarray) -> np.ndarray:
    import viser.transforms as vtf

    return vtf.SO3.from_matrix(np.asarray(T, np.float64)[:3, :3]).wxyz


def _mesh_trimesh(mesh: ConfidenceMesh):
    return mesh.to_trimesh()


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


def _frame_camera(server, points: np.ndarray, direction: np.ndarray, clients=None) -> tuple[np.ndarray, np.ndarray]:
    """Point the initial camera (and ``clients``' cameras) from ``direction`` at the centre of ``points``
    (N, 3; world, m) so that they fill FILL of the view (``framing_distance``). Returns (position, look_at)."""
    d = np.asarray(direction, np.float64)
    d = d / max(np.linalg.norm(d), 1e-12)
    center, _ = _bounds(np.asarray(points, np.float64).reshape(-1, 3))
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
        if not _camera_ready(client):
            continue  # its camera opens at the initial camera
        with client.atomic():
            client.camera.fov = float(VIEW_FOV)
            client.camera.up_direction = up
            client.camera.position = tuple(position)  # moves look_at along; so set look_at after it
            client.camera.look_at = tuple(center)
    return position, np.asarray(center, np.float64)


def _camera_ready(client) -> bool:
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


def _bounds(vertices: np.ndarray) -> tuple[np.ndarray, float]:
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


def _view_direction(mesh: ConfidenceMesh, T_world_obj: np.ndarray, avoid_world: np.ndarray | None = None) -> np.ndarray:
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
    server = _server(server, port=port, host=host)
    T = np.eye(4) if T_world_obj is None else np.asarray(T_world_obj, np.float64)
    if mesh.is_empty:
        notice = server.gui.add_markdown(f"**Empty model** — {EMPTY_MESH_MESSAGE}.")
        setattr(server, "nbvjax_notice", notice)  # noqa: B010 (ViserServer declares no such attribute)
    else:
        server.scene.add_mesh_trimesh(name, _mesh_trimesh(mesh), wxyz=_wxyz(T), position=T[:3, 3])
    if frame:
        points = framing_points(mesh) @ T[:3, :3].T + T[:3, 3]
        _frame_camera(server, points if len(points) else T[None, :3, 3], _view_direction(mesh, T))
    return server


class RunViewer:
    """The viewer of one run directory; ``server`` is the ``viser.ViserServer``.

    GUI: ``timeline`` (int slider over view indices), ``follow`` (keep the camera on the object when the
    timeline moves), ``show_robot``, ``show_candidates``, ``next_view_button``; ``info`` (markdown).
    Scene nodes: ``/robot`` (URDF), ``/object`` (frame at T_world_obj) with ``/object/mesh`` and the
    frustums ``/object/candidates/*`` and ``/object/next/*``.
    """

    def __init__(
        self,
        run: Run | str | Path,
        *,
        port: int | None = None,
        host: str = "127.0.0.1",
        server=None,
        verbose: bool = False,
        hand_link: str = HAND_LINK,
    ) -> None:
        self.run = run if isinstance(run, Run) else load_run(run)
        self.hand_link = hand_link
        self._lock = threading.RLock()
        # Read the meshes the first screen needs before starting anything (a bad file raises RunDirError here).
        last = self.run.num_views - 1
        final = self.run.final_mesh()
        self._object_radius = _bounds(framing_points(final))[1]
        if last >= 0:
            self.run.mesh_at(last)
        self._urdf = self._load_urdf()
        self._robot_names = tuple(self._urdf.actuated_joint_names) if self._urdf is not None else ()
        self.server = _server(server, port=port, host=host, verbose=verbose)
        self.url = f"http://{host}:{self.server.get_port()}"
        self.mesh_handle = None
        self.candidate_handles: list = []
        self.next_handles: list = []
        self.next_selection = None
        self.view_index = -1
        self._chosen = self._next_chosen = -1  # index of the chosen frustum among the drawn ones
        self._T_world_obj = np.eye(4)
        self._camera = None
        self._build_scene()
        self._build_gui()
        self.set_view(max(last, 0), frame=True)

    # --- setup ------------------------------------------------------------------------------------------
    def _load_urdf(self):
        import yourdfpy

        from nbvjax.robots import wam_bhand_urdf_path

        path = self.run.urdf_path
        if path is not None and not path.is_absolute():
            path = (self.run.path / path) if (self.run.path / path).is_file() else path
        path = wam_bhand_urdf_path() if path is None else path
        if not path.is_file():
            raise RunDirError(f"the URDF {str(path)!r} named in {str(self.run.path / 'history.json')!r} does not exist")
        try:
            return yourdfpy.URDF.load(
                str(path),
                build_scene_graph=True,
                load_meshes=True,
                filename_handler=lambda fname: yourdfpy.filename_handler_magic(fname, dir=str(path.parent)),
            )
        except Exception as e:
            raise RunDirError(f"cannot read the URDF {str(path)!r}: {e}") from None

    def _build_scene(self) -> None:
        from viser.extras import ViserUrdf

        s = self.server.scene
        s.add_grid(
            "/grid",
            width=2.0,
            height=2.0,
            cell_size=0.1,
            section_size=0.5,
            cell_color=(190, 205, 235),
            section_color=(120, 150, 210),
        )
        self.robot = ViserUrdf(self.server, self._urdf, root_node_name="/robot", mesh_color_override=ROBOT_COLOR)
        self.object_frame = s.add_frame("/object", show_axes=False)

    def _build_gui(self) -> None:
        g = self.server.gui
        n = self.run.num_views
        s = self.run.summary
        g.add_markdown(
            f"**nbvjax run** `{self.run.path.name}` — {s.get('object')} ({s.get('gain')}), "
            f"{s.get('views')} views, {s.get('grasps')} grasps, coverage {float(s.get('coverage') or 0):.2f}"
        )
        self.timeline = g.add_slider(
            "View", min=0, max=max(n - 1, 0), step=1, initial_value=max(n - 1, 0), disabled=n <= 1
        )
        self.follow = g.add_checkbox("Follow object", initial_value=True)
        self.show_robot = g.add_checkbox("Show robot", initial_value=True)
        self.show_candidates = g.add_checkbox("Show candidates", initial_value=True)
        self.chosen_only = g.add_checkbox(
            "Chosen view only", initial_value=False, hint="hide the candidate views that were not taken"
        )
        self.next_view_button = g.add_button(
            "Compute next view",
            disabled=not self.run.has_volume,
            hint=None if self.run.has_volume else "the run has no state/volume.npz",
        )
        frame_button = g.add_button("Frame object")
        self.info = g.add_markdown("")
        g.add_markdown(
            "Mesh: grey = confident, red = hole-filled. Frustums: quality (viridis, dark = low), "
            "magenta = chosen, small grey = unreachable."
        )

        @self.timeline.on_update
        def _(_event) -> None:
            self.set_view(int(self.timeline.value))

        @self.show_robot.on_update
        def _(_event) -> None:
            self.robot.show_visual = bool(self.show_robot.value)

        @self.show_candidates.on_update
        def _(_event) -> None:
            self._update_candidate_visibility()

        @self.chosen_only.on_update
        def _(_event) -> None:
            self._update_candidate_visibility()

        @self.next_view_button.on_click
        def _(_event) -> None:
            self.compute_next_view()

        @frame_button.on_click
        def _(_event) -> None:
            self.frame_object()

    # --- state ------------------------------------------------------------------------------------------
    @property
    def T_world_obj(self) -> np.ndarray:
        return self._T_world_obj.copy()

    def _robot_cfg(self, index: int) -> np.ndarray:
        q = self.run.q(index) if self.run.num_views else np.zeros(len(self.run.joint_names))
        values = dict(zip(self.run.joint_names, q))
        return np.array([values.get(name, 0.0) for name in self._robot_names], np.float64)

    def _object_pose(self, index: int) -> np.ndarray:
        if self.run.num_views == 0:
            grasps = self.run.grasps
            return np.asarray(grasps[0]["T_world_obj_rest"], np.float64) if grasps else np.eye(4)
        if self.hand_link in self._urdf.link_map:
            return np.asarray(self._urdf.get_transform(self.hand_link), np.float64) @ self.run.T_hand_obj(index)
        v = self.run.view(index)  # a robot without the hand link: the recorded camera pose fixes the object
        return np.asarray(v["T_world_cam"], np.float64) @ np.linalg.inv(np.asarray(v["T_obj_cam"], np.float64))

    def set_view(self, index: int, frame: bool = False) -> None:
        """Show the scene after view ``index``: robot joints, object pose, mesh, candidates."""
        with self._lock:
            n = self.run.num_views
            index = int(np.clip(index, 0, max(n - 1, 0)))
            mesh = self.run.mesh_at(index) if n else self.run.final_mesh()
            self.robot.update_cfg(self._robot_cfg(index))
            T_old, had_view = self._T_world_obj, self.view_index >= 0
            T = self._object_pose(index)
            self._T_world_obj = T
            self.object_frame.wxyz = _wxyz(T)
            self.object_frame.position = T[:3, 3]
            if mesh.is_empty:
                if self.mesh_handle is not None:
                    self.mesh_handle.remove()
                self.mesh_handle = None
            else:
                self.mesh_handle = self.server.scene.add_mesh_trimesh("/object/mesh", _mesh_trimesh(mesh))
            self._draw_candidates(index)
            self.view_index = index
            self.info.content = self._info_text(index) + (
                f"  \n**Empty model** — {EMPTY_MESH_MESSAGE}." if mesh.is_empty else ""
            )
            if frame:
                self.frame_object()
            elif self.follow.value and had_view:
                self._follow(T_old, T)

    def _info_text(self, index: int) -> str:
        if self.run.num_views == 0:
            return "no views recorded"
        v = self.run.view(index)
        parts = [f"view **{index}** of {self.run.num_views - 1}, grasp {v['grasp']}"]
        for key, fmt in (
            ("quality", "{:.4f}"),
            ("score", "{:.4f}"),
            ("mean_entropy", "{:.3f}"),
            ("coverage", "{:.3f}"),
        ):
            if v.get(key) is not None:
                parts.append(f"{key} {fmt.format(float(v[key]))}")
        return ", ".join(parts)

    def _candidate_visible(self, chosen: bool) -> bool:
        return bool(self.show_candidates.value) and (chosen or not bool(self.chosen_only.value))

    def _update_candidate_visibility(self) -> None:
        """Apply the "Show candidates" and "Chosen view only" controls to every drawn frustum."""
        with self._lock:
            for handles, chosen in ((self.candidate_handles, self._chosen), (self.next_handles, self._next_chosen)):
                for k, h in enumerate(handles):
                    h.visible = self._candidate_visible(k == chosen)

    def _clear(self, handles: list) -> None:
        for h in handles:
            h.remove()
        handles.clear()

    def _frustums(
        self, prefix: str, T_obj_cam: np.ndarray, quality: np.ndarray, reachable: np.ndarray, chosen: int
    ) -> list:
        import matplotlib

        from nbvjax.sensor import DepthSensor

        K = DepthSensor.primesense().intrinsics
        fov = 2.0 * np.arctan(0.5 * K.height / K.fy)
        aspect = K.width / K.height
        q = np.nan_to_num(np.asarray(quality, np.float64), nan=0.0)
        ok = np.asarray(reachable, bool)
        top = float(q[ok].max()) if ok.any() and q[ok].max() > 0 else 1.0
        cmap = matplotlib.colormaps["viridis"]
        base = frustum_scale(self._object_radius)
        handles = []
        for k, T in enumerate(np.asarray(T_obj_cam, np.float64)):
            if k == chosen:
                color, scale, thick, variant = CHOSEN_COLOR, 1.6 * base, 0.004, "filled"
            elif not ok[k]:
                color, scale, thick, variant = UNREACHABLE_COLOR, 0.5 * base, 0.001, "wireframe"
            else:
                rgb = cmap(float(np.clip(q[k] / top, 0.0, 1.0)))[:3]
                color, scale, thick, variant = (
                    (int(round(255 * rgb[0])), int(round(255 * rgb[1])), int(round(255 * rgb[2]))),
                    base,
                    0.002,
                    "wireframe",
                )
            handles.append(
                self.server.scene.add_camera_frustum(
                    f"{prefix}/c{k:03d}",
                    fov=float(fov),
                    aspect=float(aspect),
                    scale=scale,
                    thickness=thick,
                    color=color,
                    wxyz=_wxyz(T),
                    position=T[:3, 3],
                    variant=variant,
                    visible=self._candidate_visible(k == chosen),
                )
            )
        return handles

    def _draw_candidates(self, index: int) -> None:
        self._clear(self.candidate_handles)
        if self.run.num_views == 0:
            return
        c = self.run.candidates(index)
        self._chosen = int(c["chosen"])
        if len(c["quality"]):
            self.candidate_handles = self._frustums(
                "/object/candidates", c["T_obj_cam"], c["quality"], c["reachable"], c["chosen"]
            )

    # --- camera -------------------------------------------------------------------------------------------
    def frame_object(self) -> None:
        """Point every browser camera (and the initial camera) at the current mesh."""
        mesh = self.run.mesh_at(self.view_index) if self.run.num_views else self.run.final_mesh()
        T = self._T_world_obj
        points = framing_points(mesh) @ T[:3, :3].T + T[:3, 3]
        points = points if len(points) else T[None, :3, 3]
        center_w, _ = _bounds(points)
        hand = (
            np.asarray(self._urdf.get_transform(self.hand_link), np.float64)[:3, 3]
            if self.hand_link in self._urdf.link_map
            else None
        )
        self._camera = _frame_camera(
            self.server, points, _view_direction(mesh, T, None if hand is None else hand - center_w)
        )

    def _follow(self, T_old: np.ndarray, T_new: np.ndarray) -> None:
        delta = T_new[:3, 3] - T_old[:3, 3]
        if not np.any(delta):
            return
        for client in self.server.get_clients().values():
            if _camera_ready(client):  # viser moves look_at with the position
                client.camera.position = tuple(np.asarray(client.camera.position) + delta)
        cam = self.server.initial_camera
        cam.look_at = tuple(np.asarray(cam.look_at) + delta)
        cam.position = tuple(np.asarray(cam.position) + delta)
        if self._camera is not None:
            self._camera = (self._camera[0] + delta, self._camera[1] + delta)

    # --- live planning ---------------------------------------------------------------------------------------
    def compute_next_view(self, n_directions: int = 64, stride: int = 8):
        """Run Alg. 1 (view quality only, no IK) on ``state/volume.npz`` and draw its candidates under
        ``/object/next``; returns the ``ViewSelection``."""
        from nbvjax.planner import select_view
        from nbvjax.sensor import DepthSensor

        self.next_view_button.disabled = True
        try:
            self.info.content = self._info_text(self.view_index) + "  \ncomputing the next view ..."
            volume = self.run.load_volume()
            sel = select_view(
                volume,
                DepthSensor.primesense(),
                n_directions=n_directions,
                stride=stride,
                used_directions=self.run.used_directions(),
            )
            table = sel.table
            with self._lock:
                self._clear(self.next_handles)
                self._next_chosen = int(sel.index)
                self.next_handles = self._frustums(
                    "/object/next",
                    np.asarray(table.T_obj_cam),
                    np.asarray(table.quality),
                    np.asarray(table.reachable & table.allowed),
                    int(sel.index),
                )
                self.next_selection = sel
                verdict = "found" if bool(sel.found) else "none above t_q (complete)"
                self.info.content = (
                    self._info_text(self.view_index) + f"  \nnext view: direction {int(sel.index)}, "
                    f"quality {float(sel.quality):.4f} ({verdict})"
                )
            return sel
        except RunDirError as e:
            self.info.content = f"next view: {e}"
            raise
        finally:
            self.next_view_button.disabled = not self.run.has_volume

    def reload(self, jump_to_last: bool = True) -> None:
        """Re-read the run directory (e.g. while a scan writes it) and extend the timeline."""
        with self._lock:
            self.run = load_run(self.run.path)
            n = self.run.num_views
            self.timeline.max = max(n - 1, 0)
            self.timeline.disabled = n <= 1
            self.next_view_button.disabled = not self.run.has_volume
            if jump_to_last and n:
                if self.timeline.value != n - 1:
                    self.timeline.value = n - 1  # calls set_view
                else:
                    self.set_view(n - 1)

    def stop(self) -> None:
        self.server.stop()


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
