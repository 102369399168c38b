"""The viser viewer: a headless-Chromium screenshot shows both paper colours, the timeline moves the
scene, the live next-view button plans, and bad run directories give a clear error."""

import base64
import io
import json
import re
import shutil
import subprocess
import tempfile
import time
import urllib.request
from types import SimpleNamespace

import numpy as np
import pytest
from rundir_fixture import cached_run_dir

from nbvjax.rundir import HISTORY, RunDirError, load_run
from nbvjax.surface import GREY, RED
from nbvjax.viewer import RunViewer, cli_view, show_mesh, view_run

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.fixture(scope="session")
def run_dir(tmp_path_factory):
    return cached_run_dir(tmp_path_factory)


# --- headless Chromium over the DevTools protocol -----------------------------------------------------
def _screenshots(url: str, width: int, height: int, timeout: float):
    """Yield PNG screenshots of ``url`` (one a second) from headless Chromium with software WebGL."""
    import websockets.sync.client

    profile = tempfile.mkdtemp(prefix="nbvjax-chromium-")
    proc = subprocess.Popen(
        [
            CHROMIUM,
            "--headless=new",
            "--no-sandbox",
            "--disable-gpu",
            "--use-angle=swiftshader",
            "--enable-unsafe-swiftshader",
            "--no-first-run",
            "--disable-extensions",
            f"--user-data-dir={profile}",
            f"--window-size={width},{height}",
            "--remote-debugging-port=0",
            "about:blank",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.time() + timeout
        ws_url = None
        while ws_url is None and time.time() < deadline:
            line = proc.stderr.readline()
            if not line and proc.poll() is not None:
                raise RuntimeError(f"chromium exited with {proc.returncode}")
            m = re.search(r"DevTools listening on (ws://\S+)", line)
            ws_url = m.group(1) if m else None
        assert ws_url, "chromium did not open its DevTools port"
        port = re.search(r"127\.0\.0\.1:(\d+)/", ws_url).group(1)
        pages = [t for t in json.load(urllib.request.urlopen(f"http://127.0.0.1:{port}/json")) if t["type"] == "page"]
        with websockets.sync.client.connect(pages[0]["webSocketDebuggerUrl"], max_size=None) as ws:
            ids = iter(range(1, 1 << 30))

            def call(method, **params):
                i = next(ids)
                ws.send(json.dumps({"id": i, "method": method, "params": params}))
                while True:
                    msg = json.loads(ws.recv(timeout=max(1.0, deadline - time.time())))
                    if msg.get("id") == i:
                        return msg.get("result", {})

            call("Emulation.setDeviceMetricsOverride", width=width, height=height, deviceScaleFactor=1, mobile=False)
            call("Page.navigate", url=url)
            while time.time() < deadline:
                time.sleep(1.0)
                yield base64.b64decode(call("Page.captureScreenshot", format="png")["data"])
    finally:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
        shutil.rmtree(profile, ignore_errors=True)


def _paper_colour_masks(rgb: np.ndarray):
    """Pixels of shaded RED (hole-filled) and shaded neutral GREY (confident) in an (H, W, 3) image.

    Lighting scales a colour, so RED stays red-dominant and GREY stays neutral (r = g = b) at 90-240; the
    white background, the blue-tinted robot and grid, and the blue frustums match neither.
    """
    a = rgb.astype(int)
    r, g, b = a[..., 0], a[..., 1], a[..., 2]
    red = (r > 120) & (r - g > 60) & (r - b > 60) & (np.abs(g - b) < 40)
    spread = a.max(axis=-1) - a.min(axis=-1)
    mean = a.mean(axis=-1)
    grey = (spread < 14) & (mean > 90) & (mean < 240)
    return red, grey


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
    red, grey = _paper_colour_masks(rgb)
    assert red[0].tolist() == [False, True, False, True, False, False]
    assert grey[0].tolist() == [True, False, True, False, False, False]


def _mesh_in_screenshot(img: np.ndarray):
    """(red pixels of the largest red patch, grey pixels about it, rows the two span) or None."""
    from scipy import ndimage

    red, grey = _paper_colour_masks(img)
    labels, n = ndimage.label(red)
    if not n:
        return None
    largest = 1 + int(np.argmax(ndimage.sum(red, labels, range(1, n + 1))))
    patch = labels == largest
    ys, xs = np.nonzero(patch)
    pad_y, pad_x = (ys.max() - ys.min()) // 2 + 20, (xs.max() - xs.min()) // 2 + 20
    box = np.zeros_like(red)
    box[max(0, ys.min() - pad_y) : ys.max() + pad_y, max(0, xs.min() - pad_x) : xs.max() + pad_x] = True
    rows = np.nonzero((patch | (grey & box)).any(axis=1))[0]
    return int(patch.sum()), int((grey & box).sum()), int(rows.max() - rows.min())


@pytest.mark.skipif(
    CHROMIUM is None, reason="needs Debian's `chromium` for the headless screenshot (.ci/run installs it)"
)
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
        for png in _screenshots(viewer.url, W, H, timeout=120.0):
            img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))
            if first is None:
                found = _mesh_in_screenshot(img)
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
