"""The viewer of one run directory (``nbvjax scan --out``): the robot at each view's joints, the model
in the hand, the candidate views as frustums, a timeline over the views and the next view computed live.
World (robot root) frame; poses ``T_a_b`` map frame b to frame a; metres."""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np

from nbvjax.components import ModelComponents, split_components
from nbvjax.rundir import Run, RunDirError, load_run
from nbvjax.surface import EMPTY_MESH_MESSAGE
from nbvjax.viewer.framing import bounds, camera_ready, frame_camera, framing_points, frustum_scale, view_direction
from nbvjax.viewer.scene import CHOSEN_COLOR, HAND_LINK, ROBOT_COLOR, UNREACHABLE_COLOR, make_server, mesh_trimesh, wxyz


class RunViewer:
    """The viewer of one run directory; ``server`` is the ``viser.ViserServer``.

    GUI: ``timeline`` (int slider over view indices), ``follow`` (keep the camera on the object when the
    timeline moves), ``object_only`` (on by default: the mesh's object part, ``nbvjax.components``; off: the
    whole mesh, stray parts and hole-filled islands too), ``show_robot``, ``show_candidates``,
    ``next_view_button``; ``info`` (markdown).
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
        self._object_radius = bounds(framing_points(final))[1]
        if last >= 0:
            self.run.mesh_at(last)
        self._urdf = self._load_urdf()
        self._robot_names = tuple(self._urdf.actuated_joint_names) if self._urdf is not None else ()
        self.server = make_server(server, port=port, host=host, verbose=verbose)
        self.url = f"http://{host}:{self.server.get_port()}"
        self.mesh_handle = None
        self.candidate_handles: list = []
        self.next_handles: list = []
        self.next_selection = None
        self.view_index = -1
        # Index of the chosen frustum among the drawn candidates (and among the live next-view ones); -1: none.
        self.chosen_index = self.next_chosen_index = -1
        self._object_parts: dict[int, ModelComponents] = {}  # view index (-1: the final mesh) -> ModelComponents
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
        self.object_only = g.add_checkbox(
            "Object only", initial_value=True, hint="off: the whole mesh, with what is not the object"
        )
        fused = self.run.kind == "fused"  # a fused sequence (nbvjax fuse): no robot took it, none is shown
        self.show_robot = g.add_checkbox("Show robot", initial_value=not fused)
        self.robot.show_visual = not fused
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

        @self.object_only.on_update
        def _(_event) -> None:
            self.set_view(self.view_index)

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

    def shown_mesh(self, index: int):
        """The mesh after view ``index`` (the final one in a run without views), its object part alone while
        ``object_only`` is on (split at the run's voxel size, once per view)."""
        n = self.run.num_views
        mesh = self.run.mesh_at(index) if n else self.run.final_mesh()
        if not self.object_only.value:
            return mesh
        key = index if n else -1
        if key not in self._object_parts:
            self._object_parts[key] = split_components(mesh, float(self.run.history["volume"]["voxel_size"]))
        return self._object_parts[key].object_mesh

    def set_view(self, index: int, frame: bool = False) -> None:
        """Show the scene after view ``index``: robot joints, object pose, mesh, candidates."""
        with self._lock:
            n = self.run.num_views
            index = int(np.clip(index, 0, max(n - 1, 0)))
            mesh = self.shown_mesh(index)
            self.robot.update_cfg(self._robot_cfg(index))
            T_old, had_view = self._T_world_obj, self.view_index >= 0
            T = self._object_pose(index)
            self._T_world_obj = T
            self.object_frame.wxyz = wxyz(T)
            self.object_frame.position = T[:3, 3]
            if mesh.is_empty:
                if self.mesh_handle is not None:
                    self.mesh_handle.remove()
                self.mesh_handle = None
            else:
                self.mesh_handle = self.server.scene.add_mesh_trimesh("/object/mesh", mesh_trimesh(mesh))
            self._draw_candidates(index)
            self.view_index = index
            self.info.content = (
                self._info_text(index)
                + (f"  \n**Empty model** — {EMPTY_MESH_MESSAGE}." if mesh.is_empty else "")
                + self._left_out_text(index)
            )
            if frame:
                self.frame_object()
            elif self.follow.value and had_view:
                self._follow(T_old, T)

    def _left_out_text(self, index: int) -> str:
        parts = self._object_parts.get(index if self.run.num_views else -1) if self.object_only.value else None
        if parts is None or not (parts.stray or parts.hole_filled):
            return ""
        return (
            f"  \nNot shown, not the object: stray parts {len(parts.stray)} ({parts.stray_vertices} vertices), "
            f"hole-filled islands {len(parts.hole_filled)}; untick *Object only* to see them."
        )

    def _info_text(self, index: int) -> str:
        if self.run.kind == "fused":
            return f"fused from {self.run.history.get('frames')} frames of `{self.run.history.get('source')}`"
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
            for handles, chosen in (
                (self.candidate_handles, self.chosen_index),
                (self.next_handles, self.next_chosen_index),
            ):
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
                    wxyz=wxyz(T),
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
        self.chosen_index = int(c["chosen"])
        T_obj_cam, quality, reachable = (np.asarray(c[key]) for key in ("T_obj_cam", "quality", "reachable"))
        if len(quality):
            self.candidate_handles = self._frustums(
                "/object/candidates", T_obj_cam, quality, reachable, self.chosen_index
            )

    # --- camera -------------------------------------------------------------------------------------------
    def frame_object(self) -> None:
        """Point every browser camera (and the initial camera) at the current mesh."""
        mesh = self.shown_mesh(self.view_index)
        T = self._T_world_obj
        points = framing_points(mesh) @ T[:3, :3].T + T[:3, 3]
        points = points if len(points) else T[None, :3, 3]
        center_w, _ = bounds(points)
        hand = (
            np.asarray(self._urdf.get_transform(self.hand_link), np.float64)[:3, 3]
            if self.hand_link in self._urdf.link_map
            else None
        )
        self._camera = frame_camera(
            self.server, points, view_direction(mesh, T, None if hand is None else hand - center_w)
        )

    def _follow(self, T_old: np.ndarray, T_new: np.ndarray) -> None:
        delta = T_new[:3, 3] - T_old[:3, 3]
        if not np.any(delta):
            return
        for client in self.server.get_clients().values():
            if camera_ready(client):  # viser moves look_at with the position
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
                self.next_chosen_index = int(sel.index)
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
            self._object_parts.clear()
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


__all__ = ["RunViewer"]
