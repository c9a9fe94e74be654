"""End to end from a file (issue 17): a printed label page, photographed in
software along a camera path through a distorting lens, made into a video;
``qnav camera --video --calibration`` plays it onto the bus and a Vision
process reports the label with the right code, distance and heading."""
from __future__ import annotations

import math
import threading

import cv2
import numpy as np
import pytest

from schemas import keys
from schemas import label as L
from schemas.messages import Sightings
from services.launch.supervisor import Supervisor, free_port, qnav_cmd, wait_port
from services.runtime.bus import ZenohBus
from services.tools.labels import write_pdf
from services.vision.calibration import Calibration, save_calibration
from sim.camera import clutter, lens_distort, motion_blur, photograph, sensor_noise
from tests.support.zenoh import Alive, wait_matched

pdfium = pytest.importorskip("pypdfium2")

W, H = 960, 540
KM = np.array([[715.0, 0, 487.5], [0, 713.0, 266.0], [0, 0, 1]])
DIST = np.array([-0.29, 0.10, 0.0006, -0.0004, -0.015])
K = L.CameraIntrinsics.from_matrix(W, H, 715.0, 713.0, 487.5, 266.0)
CODE = 13
HOLD = 8                                             # frames at each pose of the path
# the camera's path: (x, y, yaw of the optical axis); the label hangs at the origin facing -x (yaw pi)
PATH = [(-2.7, 0.55, -0.32), (-2.2, 0.35, -0.05), (-1.7, -0.30, 0.30), (-1.25, 0.10, 0.15)]
LABEL_Z = 0.30


def truth(x: float, y: float, yaw: float) -> tuple[float, float]:
    """Distance and heading (camera frame, pan 0) of the label's box centre, 0.15 m behind the sheet."""
    bx, by = 0.5 * L.BOX_SIDE_M, 0.0
    return math.hypot(bx - x, by - y), math.atan2(by - y, bx - x) - yaw


def make_video(tmp_path) -> str:
    pdf = str(tmp_path / "label.pdf")
    write_pdf([CODE], 1.0, "a4", pdf)
    doc = pdfium.PdfDocument(pdf)
    page = doc[0].render(scale=4.0 * 25.4 / 72.0, grayscale=True).to_numpy()
    doc.close()
    page = page if page.ndim == 2 else cv2.cvtColor(page, cv2.COLOR_BGR2GRAY)
    rng = np.random.default_rng(2)
    bg = clutter(H, W, rng)
    path = str(tmp_path / "walk.avi")
    vw = cv2.VideoWriter(path, cv2.VideoWriter_fourcc(*"MJPG"), 15.0, (W, H), isColor=False)
    assert vw.isOpened()
    try:
        for x, y, yaw in PATH:
            for _ in range(HOLD):
                img = photograph(page, 0.297, 0.210, (0.0, 0.0, LABEL_Z), math.pi, (x, y, L.CAMERA_HEIGHT, yaw, 0.0), K,
                                 bg)
                img = sensor_noise(motion_blur(lens_distort(img, K, DIST), 2.0), 4.0, rng)
                vw.write(img)
    finally:
        vw.release()
    return path


@pytest.mark.timeout(120)
def test_a_video_of_a_printed_label_through_qnav_camera_gives_vision_s_sightings(tmp_path):
    video = make_video(tmp_path)
    calib = str(tmp_path / "camera.yaml")
    save_calibration(Calibration(W, H, KM, DIST, name="walk"), calib)
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    sup = Supervisor()
    bus = None
    got: list[Sightings] = []
    lock = threading.Lock()
    try:
        sup.start("router", qnav_cmd("router", "--listen", ep))
        wait_port(port)
        bus = ZenohBus(connect=[ep])
        alive = Alive(bus)

        def on_sightings(k, p, a):
            with lock:
                got.append(Sightings.model_validate_json(p))

        bus.subscribe(keys.key("r1", "vision", "sightings"), on_sightings)
        sup.start("vision", qnav_cmd("service", "vision", "--connect", ep))
        alive.wait_up("vision", timeout=60)
        wait_matched(bus, keys.key("r1", "base", "frame"))
        cam = sup.start("camera", qnav_cmd("camera", "--video", video, "--rate", "8", "--calibration", calib,
                                           "--connect", ep))
        assert cam.proc.wait(timeout=60) == 0          # it ends by itself at the end of the file
        n_frames = len(PATH) * HOLD
        # Vision answers every frame it gets; wait until it has answered the last of them
        deadline = threading.Event()
        for _ in range(100):
            with lock:
                if len(got) >= n_frames:
                    break
            deadline.wait(0.1)
    finally:
        if bus is not None:
            bus.close()
        sup.stop_all()
    with lock:
        frames = list(got)
    assert len(frames) >= 0.75 * len(PATH) * HOLD, len(frames)
    seen = [s for f in frames for s in f.sightings]
    assert seen, "Vision reported nothing"
    assert {s.code for s in seen} == {CODE}
    poses_matched = set()
    for s in seen:
        d = 0.5 * (s.distance.lo[-1] + s.distance.hi[-1])       # the fuzzy number's core: the crisp estimate
        h = 0.5 * (s.heading.lo[-1] + s.heading.hi[-1])
        best = min(range(len(PATH)), key=lambda i: abs(truth(*PATH[i])[0] - d))
        td, th = truth(*PATH[best])
        assert d == pytest.approx(td, rel=0.03), (d, td)
        # the box's centre is placed from the sheet's foreshortening, which a nearly head-on view leaves
        # uncertain: Vision's heading is within a few degrees, and the truth inside its fuzzy support
        assert abs(h - th) < math.radians(4.0), (math.degrees(h), math.degrees(th))
        assert s.distance.lo[0] <= td <= s.distance.hi[0]
        assert s.heading.lo[0] <= th <= s.heading.hi[0]
        poses_matched.add(best)
    assert poses_matched == set(range(len(PATH)))
