"""Headless Chromium over the DevTools protocol, for screenshots of the viewer's page in tests."""

from __future__ import annotations

import base64
import json
import re
import shutil
import subprocess
import tempfile
import time
import urllib.request

import numpy as np

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


def screenshots(url: str, width: int, height: int, timeout: float):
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


def paper_colour_masks(rgb: np.ndarray):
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


def mesh_in_screenshot(img: np.ndarray):
    """(red pixels of the largest red patch, grey pixels about it, rows the two span) or None."""
    from scipy import ndimage

    red, grey = paper_colour_masks(img)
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
