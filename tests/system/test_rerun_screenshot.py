"""qnav rerun's blueprint as a user sees it (issue 15): a recording made by
the bridge is served by ``rerun --serve-web`` and opened in headless
Chromium (software rendering), driven over the DevTools protocol; the test
waits until a screenshot shows the camera with Vision's detection boxes in
the top-left view, the egocentric map's fuzzy regions and blocked edge in
the bottom-left one and the believed path in the top-right one, each in
its own colour.  Skipped where Chromium is not installed (Debian:
``apt-get install chromium``)."""
from __future__ import annotations

import base64
import json
import os
import shutil
import signal
import subprocess
import sys
import time
import urllib.parse
import urllib.request

import pytest

from services.launch.supervisor import free_port, wait_port
from tests.support.paths import ROOT

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")

# made in a process of its own, with rerun's analytics off as qnav rerun has them
MAKE_RRD = """
import sys
from services.tools.rerun_bridge import Bridge, blueprint
import rerun as rr
from schemas import keys
from schemas.messages import LandmarkSighting, MapSnapshot, Odometry, Sightings
from tests.support.samples import frame, fuzzy

cores = {1: (2.0, 0.0), 2: (2.0, 0.6), 3: (3.0, -0.5)}
bp = blueprint()
rr.init("qnav", default_blueprint=bp)
rr.save(sys.argv[1], default_blueprint=bp)
b = Bridge(rr)
for i in range(40):
    k, p, a = frame("r1", i, w=64, h=48)
    b.handle(k, p, a)
    for svc, topic in (("vision", "sightings"), ("map_manager", "locations")):
        s = Sightings(stamp=i * 0.1, sender=svc, seq=i, pan=0.0 if svc == "vision" else None, sightings=tuple(
            LandmarkSighting(code=c, distance=fuzzy(d, 0.3), heading=fuzzy(h, 0.15),
                             source="vision" if svc == "vision" else "map") for c, (d, h) in cores.items()))
        b.handle(keys.key("r1", svc, topic), s.model_dump_json().encode(), None)
    snap = MapSnapshot(stamp=i * 0.1, sender="map_manager", seq=i, regions=((1, 2, 3),), blocked=((1, 2),),
                       located=(1, 2, 3))
    b.handle(keys.key("r1", "map_manager", "snapshot"), snap.model_dump_json().encode(), None)
    odo = Odometry(stamp=i * 0.1, sender="base", seq=i, dx=fuzzy(0.05, 0.01), dy=fuzzy(0.0, 0.01),
                   dyaw=fuzzy(0.04, 0.01), dt=0.1)
    b.handle(keys.key("r1", "base", "odom"), odo.model_dump_json().encode(), None)
rr.disconnect()
"""

# (view, colour): the views' places in the blueprint's layout, as fractions of the page (x0, y0, x1, y1)
CAMERA = (0.0, 0.05, 0.4, 0.5)
MAP = (0.0, 0.5, 0.4, 0.97)
PATH = (0.8, 0.05, 1.0, 0.5)
EXPECT = {"Vision's detection boxes": (CAMERA, (80, 200, 255)),
          "the map's fuzzy regions": (MAP, (120, 255, 120)),
          "a blocked edge": (MAP, (255, 60, 60)),
          "the believed path": (PATH, (60, 140, 255))}


def _found(png: bytes) -> dict[str, int]:
    """Pixels of each expected colour (within 16 a channel) inside its view."""
    import cv2
    import numpy as np

    img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)[:, :, ::-1].astype(int)  # RGB
    h, w = img.shape[:2]
    out = {}
    for what, ((x0, y0, x1, y1), rgb) in EXPECT.items():
        view = img[int(y0 * h):int(y1 * h), int(x0 * w):int(x1 * w)]
        out[what] = int((np.abs(view - np.array(rgb)).max(axis=2) <= 16).sum())
    return out


class DevTools:
    """The least of the Chrome DevTools protocol: one page, calls answered in order."""

    def __init__(self, ws) -> None:
        self.ws, self.n = ws, 0

    def call(self, method: str, **params):
        self.n += 1
        self.ws.send(json.dumps({"id": self.n, "method": method, "params": params}))
        while True:
            m = json.loads(self.ws.recv(timeout=120))
            if m.get("id") == self.n:
                if "error" in m:
                    raise RuntimeError(f"{method}: {m['error']}")
                return m["result"]


@pytest.mark.skipif(CHROMIUM is None, reason="Chromium is not installed (apt-get install chromium)")
@pytest.mark.timeout(400)
def test_the_blueprint_shows_camera_map_and_path_in_the_web_viewer(tmp_path):
    from websockets.sync.client import connect

    from services.tools.rerun_bridge import analytics_off_env

    env = {**os.environ, **analytics_off_env(str(tmp_path / "cfg"))}
    env.pop("FORCE_RERUN_ANALYTICS", None)
    rrd = str(tmp_path / "view.rrd")
    subprocess.run([sys.executable, "-c", MAKE_RRD, rrd], cwd=ROOT, env=env, check=True, timeout=120)
    web, grpc, devtools = free_port(), free_port(), free_port()
    rerun = shutil.which("rerun", path=os.path.dirname(sys.executable)) or "rerun"
    procs = []
    try:
        procs.append(subprocess.Popen([rerun, "--serve-web", rrd, "--bind", "127.0.0.1", "--web-viewer-port",
                                       str(web), "--port", str(grpc)], env=env, stdout=subprocess.DEVNULL,
                                      stderr=subprocess.DEVNULL, start_new_session=True))
        wait_port(web, timeout=60)
        wait_port(grpc, timeout=60)
        procs.append(subprocess.Popen([CHROMIUM, "--headless=new", "--no-sandbox", "--use-angle=swiftshader",
                                       "--enable-unsafe-swiftshader", "--window-size=1600,1000",
                                       f"--remote-debugging-port={devtools}",
                                       f"--user-data-dir={tmp_path / 'chromium'}", "about:blank"],
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True))
        wait_port(devtools, timeout=60)
        pages = json.load(urllib.request.urlopen(f"http://127.0.0.1:{devtools}/json/list", timeout=30))
        page = next(p for p in pages if p["type"] == "page")
        source = urllib.parse.quote(f"rerun+http://127.0.0.1:{grpc}/proxy", safe="")
        with connect(page["webSocketDebuggerUrl"], max_size=None, open_timeout=30) as ws:
            dt = DevTools(ws)
            dt.call("Page.navigate", url=f"http://127.0.0.1:{web}/?url={source}")
            found: dict[str, int] = {}
            png = b""
            end = time.monotonic() + 300  # the viewer's wasm under software rendering: tens of seconds
            while time.monotonic() < end:
                try:
                    png = base64.b64decode(dt.call("Page.captureScreenshot", format="png")["data"])
                except RuntimeError:  # not yet attached while the page loads
                    time.sleep(0.5)
                    continue
                found = _found(png)
                if min(found.values()) >= 30:
                    break
            (tmp_path / "viewer.png").write_bytes(png)
        assert min(found.values()) >= 30, f"pixels of each colour in its view: {found} (see {tmp_path}/viewer.png)"
    finally:
        for p in reversed(procs):
            try:
                os.killpg(p.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            p.wait()
