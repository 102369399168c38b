"""The viser viewer: a headless-Chromium screenshot shows both paper colours, the timeline moves the
scene, the live next-view button plans, and bad run directories give a clear error."""

import io
import json
import shutil
from types import SimpleNamespace

import numpy as np
import pytest
from browser import CHROMIUM, mesh_in_screenshot, paper_colour_masks, screenshots
from rundir_fixture import cached_run_dir

from nbvjax.rundir import HISTORY, RunDirError, load_run
from nbvjax.surface import GREY, RED
from nbvjax.viewer import RunViewer, cli_view, show_mesh, view_run


@pytest.fixture(scope="session")
def run_dir(tmp_path_factory):
    return cached_run_dir(tmp_path_factory)


def test_paper_colours_mask_on_reference_colours():
    rgb = np.stack(
        [
            GREY,
            RED,
            (GREY * 0.7).astype(np.uint8),
            (RED * 1.1).clip(0, 255).astype(np.uint8),
            np.array([255, 255, 255], np.uint8),
            np.array([110, 135, 200], np.uint8),
        ]
    )[None]
    red, grey = paper_colour_masks(rgb)
    assert red[0].tolist() == [False, True, False, True, False, False]
    assert grey[0].tolist() == [True, False, True, False, False, False]


@pytest.mark.skipif(
    CHROMIUM is None, reason="needs Debian's `chromium` for the headless screenshot (.ci/run installs it)"
)
@pytest.mark.slow
def test_browser_screenshot_shows_confident_and_hole_filled_colours(run_dir, tmp_path):
    """The page as a browser renders it (WebGL in software): the framed mesh shows both paper colours;
    moving the timeline from the server re-renders the scene in the browser."""
    from PIL import Image

    server = view_run(run_dir)
    viewer = server.nbvjax_viewer
    W, H = 800, 600
    enough = 0.01 * W * H
    found, first, changed = None, None, 0.0
    try:
        for png in screenshots(viewer.url, W, H, timeout=120.0):
            img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))
            if first is None:
                found = mesh_in_screenshot(img)
                if found and found[0] > enough and found[1] > enough:
                    first = img
                    Image.fromarray(img).save(tmp_path / "view_2.png")
                    viewer.timeline.value = 0  # as the browser's slider would
            else:
                changed = float((np.abs(img.astype(int) - first.astype(int)).max(axis=-1) > 30).mean())
                if changed > 0.03:
                    Image.fromarray(img).save(tmp_path / "view_0.png")
                    break
    finally:
        server.stop()
    assert found is not None, "no red (hole-filled) pixels rendered: did WebGL draw the mesh?"
    n_red, n_grey, span = found
    assert n_red > enough, f"too few hole-filled (red) pixels: {n_red} (screenshots in {tmp_path})"
    assert n_grey > enough, f"too few confident (grey) pixels on the mesh: {n_grey} (screenshots in {tmp_path})"
    assert span > 0.3 * H, f"the mesh spans only {span} of {H} rows: the camera does not frame it"
    assert changed > 0.03, f"moving the timeline changed only {changed:.1%} of the rendered pixels"


def test_timeline_slider_changes_scene(run_dir):
    viewer = RunViewer(run_dir)
    try:
        run = load_run(run_dir)
        assert viewer.view_index == 2 and viewer.timeline.value == 2 and viewer.timeline.max == 2
        glb_last = viewer.mesh_handle.glb_data
        wxyz_last = np.array(viewer.object_frame.wxyz)
        n_candidates = len(viewer.candidate_handles)
        assert n_candidates == len(run.candidates(2)["quality"])
        chosen = run.candidates(2)["chosen"]
        assert tuple(viewer.candidate_handles[chosen].color) == (230, 0, 230)

        viewer.timeline.value = 0  # as the browser's slider would
        assert viewer.view_index == 0
        assert viewer.mesh_handle.glb_data != glb_last  # the mesh after view 0 (a different surface)
        assert not np.allclose(viewer.object_frame.wxyz, wxyz_last)  # the wrist turned
        assert len(viewer.candidate_handles) == 0  # view 0 had no candidates
        # the object sits where the recorded camera pose says: T_world_cam @ inv(T_obj_cam)
        v = run.view(0)
        T_expected = np.asarray(v["T_world_cam"]) @ np.linalg.inv(np.asarray(v["T_obj_cam"]))
        np.testing.assert_allclose(viewer.T_world_obj, T_expected, atol=1e-4)
        np.testing.assert_allclose(viewer.object_frame.position, T_expected[:3, 3], atol=1e-4)

        viewer.timeline.value = 1
        assert viewer.view_index == 1 and len(viewer.candidate_handles) == len(run.candidates(1)["quality"])
    finally:
        viewer.stop()


def test_next_view_button_draws_the_planners_candidates(run_dir, monkeypatch):
    """The button's wiring: the saved volume and the views' directions go to select_view; its candidates
    are drawn (the planner itself is tested in test_planner.py, and for real in the slow test below)."""
    import nbvjax.planner
    from nbvjax.volume import Volume

    run = load_run(run_dir)
    seen = {}
    D = 5

    def fake_select_view(volume, sensor, **kw):
        seen.update(kw, volume=volume)
        T = np.stack([np.asarray(run.view(2)["T_obj_cam"])] * D)
        table = SimpleNamespace(
            T_obj_cam=T,
            quality=np.linspace(0.0, 0.01, D),
            reachable=np.ones(D, bool),
            allowed=np.array([True, True, False, True, True]),
            directions=T[:, :3, 2],
        )
        return SimpleNamespace(found=True, index=4, quality=0.01, table=table)

    monkeypatch.setattr(nbvjax.planner, "select_view", fake_select_view)
    viewer = RunViewer(run_dir)
    try:
        viewer.next_view_button.value = True  # a click, as from the browser
        assert isinstance(seen["volume"], Volume) and seen["volume"].shape == run.load_volume().shape
        np.testing.assert_allclose(seen["used_directions"], run.used_directions())
        assert seen["n_directions"] == 64 and seen["stride"] == 8
        assert len(viewer.next_handles) == D
        assert tuple(viewer.next_handles[4].color) == (230, 0, 230)  # chosen
        assert viewer.next_handles[2].scale < viewer.next_handles[3].scale  # not allowed: drawn small
        assert "next view: direction 4" in viewer.info.content and not viewer.next_view_button.disabled
    finally:
        viewer.stop()


@pytest.mark.slow
def test_next_view_button_plans_on_saved_volume(run_dir):
    viewer = RunViewer(run_dir)
    try:
        sel = viewer.compute_next_view(n_directions=16)
        assert len(viewer.next_handles) == 16
        assert 0 <= int(sel.index) < 16
        used = load_run(run_dir).used_directions()  # the chosen direction keeps t_theta from the views taken
        d = np.asarray(sel.table.directions)[int(sel.index)]
        assert np.all(used @ d / np.linalg.norm(d) < np.cos(np.deg2rad(10.0)))
    finally:
        viewer.stop()


def test_reload_extends_the_timeline(run_dir, tmp_path):
    """While a scan writes the run directory, reload() picks up new views (for `nbvjax scan --view`)."""
    d = tmp_path / "growing"
    shutil.copytree(run_dir, d)
    full = (d / HISTORY).read_text()
    h = json.loads(full)
    h["views"] = h["views"][:2]
    (d / HISTORY).write_text(json.dumps(h))
    viewer = RunViewer(d)
    try:
        assert viewer.timeline.max == 1 and viewer.view_index == 1
        (d / HISTORY).write_text(full)
        viewer.reload()
        assert viewer.timeline.max == 2 and viewer.timeline.value == 2 and viewer.view_index == 2
    finally:
        viewer.stop()


def test_show_mesh_returns_server(run_dir):
    server = show_mesh(load_run(run_dir).final_mesh())
    try:
        assert server.get_port() > 0 and server.initial_camera.look_at is not None
    finally:
        server.stop()


def test_bad_run_dir_is_a_clear_error(tmp_path, run_dir, capsys):
    with pytest.raises(RunDirError, match="does not exist"):
        view_run(tmp_path / "missing")
    broken = tmp_path / "broken"
    shutil.copytree(run_dir, broken)
    (broken / HISTORY).unlink()
    with pytest.raises(RunDirError, match="history.json"):
        view_run(broken)
    assert cli_view(tmp_path / "missing") == 2
    err = capsys.readouterr().err
    assert "does not exist" in err and "Traceback" not in err


# --- an empty model, framing, the candidates' size -----------------------------------------------------------
def test_show_mesh_of_an_empty_model_says_so_and_adds_no_mesh():
    from nbvjax.surface import EMPTY_MESH_MESSAGE, empty_mesh

    server = show_mesh(empty_mesh())
    try:
        assert EMPTY_MESH_MESSAGE in server.nbvjax_notice.content
        assert server.initial_camera.look_at is not None
    finally:
        server.stop()


def test_run_viewer_with_an_empty_final_mesh_says_so(run_dir, tmp_path):
    from nbvjax.rundir import MESH, view_mesh_name
    from nbvjax.surface import EMPTY_MESH_MESSAGE, empty_mesh

    d = tmp_path / "empty"
    shutil.copytree(run_dir, d)
    empty_mesh().save_ply(d / MESH)
    n = load_run(d).num_views
    for i in range(n):
        empty_mesh().save_ply(d / view_mesh_name(i))
    viewer = RunViewer(d)
    try:
        assert viewer.mesh_handle is None
        assert EMPTY_MESH_MESSAGE in viewer.info.content
    finally:
        viewer.stop()


def test_framing_distance_fills_the_view_with_the_object():
    """A point cloud framed from a direction lands within FILL of the frame, and its widest extent on it."""
    from nbvjax.viewer import ASPECT, FILL, VIEW_FOV, framing_distance

    rng = np.random.default_rng(0)
    points = rng.normal(size=(500, 3)) * np.array([0.15, 0.02, 0.03])  # a long, thin object along x
    center = 0.5 * (points.min(0) + points.max(0))
    direction = np.array([0.0, -1.0, 0.3]) / np.linalg.norm([0.0, -1.0, 0.3])
    dist = framing_distance(points, center, direction)
    cam = center + dist * direction
    forward = -direction
    right = np.cross(forward, (0, 0, 1.0))
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    rel = points - cam
    depth = rel @ forward
    x = (rel @ right) / depth / (ASPECT * np.tan(VIEW_FOV / 2))  # -1..1 across the frame
    y = (rel @ up) / depth / np.tan(VIEW_FOV / 2)
    assert np.all(depth > 0)
    assert np.abs(x).max() <= FILL + 1e-6 and np.abs(y).max() <= FILL + 1e-6
    assert max(np.abs(x).max(), np.abs(y).max()) > 0.9 * FILL  # as close as the frame allows


def test_candidate_frusta_are_smaller_than_the_object():
    from nbvjax.viewer import FRUSTUM_SCALE, frustum_scale

    assert frustum_scale(0.05) < 0.05 and frustum_scale(0.02) < 0.02
    assert frustum_scale(1.0) == FRUSTUM_SCALE


def test_chosen_view_only_hides_the_other_candidates(run_dir):
    viewer = RunViewer(run_dir)
    try:
        handles = viewer.candidate_handles
        chosen = viewer.chosen_index
        assert len(handles) > 1 and 0 <= chosen < len(handles)
        viewer.chosen_only.value = True
        assert [h.visible for h in handles] == [k == chosen for k in range(len(handles))]
        viewer.chosen_only.value = False
        assert all(h.visible for h in handles)
    finally:
        viewer.stop()


def model_rows(img: np.ndarray, min_pixels: int = 400) -> int:
    """Rows spanned by the model in a screenshot: the connected patches of paper colours (grey or red) of
    at least ``min_pixels`` (text and thin lines in the page's panels are smaller)."""
    from scipy import ndimage

    red, grey = paper_colour_masks(img)
    labels, n = ndimage.label(ndimage.binary_closing(red | grey, iterations=2))
    if not n:
        return 0
    sizes = ndimage.sum(np.ones_like(labels), labels, range(1, n + 1))
    keep = np.isin(labels, 1 + np.flatnonzero(sizes >= min_pixels))
    rows = np.nonzero(keep.any(axis=1))[0]
    return int(rows.max() - rows.min()) if len(rows) else 0


def test_model_rows_ignores_small_patches():
    img = np.full((100, 100, 3), 255, np.uint8)
    img[20:70, 40:60] = RED
    img[75:80, 40:60] = GREY
    img[5:8, 5:9] = GREY  # text-sized
    assert model_rows(img, min_pixels=150) == 69 - 20  # the red patch alone
    assert model_rows(img, min_pixels=50) == 79 - 20  # and the grey strip below it
    assert model_rows(img, min_pixels=5) == 79 - 5  # and the text-sized patch


@pytest.mark.skipif(
    CHROMIUM is None, reason="needs Debian's `chromium` for the headless screenshot (.ci/run installs it)"
)
@pytest.mark.slow
def test_finished_scan_opens_framed_on_the_model(small_scan_result, tmp_path):
    """A real scan's run directory (``nbvjax scan --out``) in headless Chromium at 1280x800: the default view
    shows the model (its paper colours) over at least a third of the view's height, and does so within a few
    frames of the page loading (no long fade-in)."""
    from PIL import Image

    server = view_run(small_scan_result.out)
    W, H = 1280, 800
    spans, shown_after = [], None
    try:
        for k, png in enumerate(screenshots(server.nbvjax_viewer.url, W, H, timeout=180.0)):
            img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))
            spans.append(model_rows(img[:, : int(0.72 * W)]))  # left of the GUI panel
            if spans[-1] >= H / 3:
                shown_after = k
                Image.fromarray(img).save(tmp_path / "default_view.png")
                break
    finally:
        server.stop()
    assert shown_after is not None, f"the model never spanned a third of the view's height: rows {spans}"


def test_object_only_hides_a_far_stray_part_and_the_toggle_shows_it(run_dir, tmp_path):
    """A far observed blob added to the last view's mesh: hidden by default (and said so), shown when
    'Object only' is unticked."""
    import trimesh

    from nbvjax.rundir import view_mesh_name
    from nbvjax.surface import ConfidenceMesh

    copy = tmp_path / "run"
    shutil.copytree(run_dir, copy)
    mesh = load_run(copy).mesh_at(2)
    blob = trimesh.creation.icosphere(subdivisions=2, radius=0.01)
    blob.apply_translation((0.3, 0.0, 0.0))
    n = len(mesh.vertices)
    ConfidenceMesh(
        np.concatenate([mesh.vertices, np.float32(blob.vertices)]),
        np.concatenate([mesh.faces, blob.faces + n]),
        np.concatenate([mesh.normals, np.float32(blob.vertex_normals)]),
        np.concatenate([mesh.variance, np.full(len(blob.vertices), 1e-6, np.float32)]),
    ).save_ply(copy / view_mesh_name(2))
    viewer = RunViewer(copy)
    try:
        assert viewer.object_only.value and len(viewer.shown_mesh(2).vertices) == n
        assert f"stray parts 1 ({len(blob.vertices)} vertices)" in viewer.info.content
        glb = viewer.mesh_handle.glb_data
        viewer.object_only.value = False  # as the browser's checkbox would
        assert len(viewer.shown_mesh(2).vertices) == n + len(blob.vertices)
        assert viewer.mesh_handle.glb_data != glb and "stray" not in viewer.info.content
    finally:
        viewer.stop()
