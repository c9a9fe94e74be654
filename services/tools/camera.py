"""``qnav camera``: a real camera (or a video, or a folder of images) on the bus.

A camera driver as a real robot has one: it publishes grayscale frames on
the base's frame key (``qnav/<robot>/base/frame``, a
:class:`~schemas.messages.CameraFrameHeader` with the pixels as payload) and
the camera head's state (``base/camera_state``), so that Vision and every
tool see it exactly as they see the simulator.

* ``--device N``: OpenCV ``VideoCapture(N)``; a grabber thread keeps only the
  newest frame, so a slower ``--rate`` never serves stale buffered frames.
* ``--video FILE``: every frame of the file in turn, at ``--rate`` (default
  the file's own frame rate), then the driver ends.
* ``--images DIR``: the folder's images (png, jpg, bmp, tif, pgm, ppm) in
  name order, at ``--rate`` (default 10 Hz), then the driver ends.

With ``--calibration FILE`` (OpenCV or ROS ``camera_info`` YAML, see
:mod:`services.vision.calibration`) every frame is undistorted before it is
published and the header carries the rectified camera's fx, fy, cx, cy, so
Vision's distances come from the real camera's geometry; without one the
intrinsics follow from ``--hfov`` (the simulated camera's 45 degrees by
default, square pixels, the principal point at the centre) and distances are
only as good as that.  Frames that carry intrinsics put Vision in its real
camera mode (``robust: auto``).  The camera is on a fixed mount:
``--pan`` and ``--tilt`` (degrees, tilt up positive) say how it points
relative to the robot's body; head commands are not obeyed.
"""
from __future__ import annotations

import logging
import math
import os
import threading
import time

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from schemas import label as L
from schemas.messages import MAX_FRAME_PIXELS, CameraFrameHeader, CameraState
from services.runtime.bus import BusOptions
from services.runtime.errors import QnavError
from services.runtime.host import Host
from services.runtime.node import Node
from services.runtime.service import Context, Service
from services.vision.calibration import CalibrationError, Rectifier, load_calibration

log = logging.getLogger("qnav.camera")

IMAGE_EXTS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm")


def _gray(frame: np.ndarray) -> np.ndarray:
    if frame.ndim == 3:
        code = cv2.COLOR_BGRA2GRAY if frame.shape[2] == 4 else cv2.COLOR_BGR2GRAY
        frame = cv2.cvtColor(frame, code)
    if frame.dtype != np.uint8:
        frame = cv2.convertScaleAbs(frame, alpha=255.0 / max(1.0, float(np.iinfo(frame.dtype).max)))
    return np.ascontiguousarray(frame)


class Source:
    """Where frames come from; :meth:`read` gives the next grayscale frame, or None at the end."""

    rate_hz: float = 10.0
    live = False

    def read(self) -> np.ndarray | None:
        raise NotImplementedError

    def close(self) -> None:
        pass


class VideoSource(Source):
    def __init__(self, path: str) -> None:
        if not os.path.isfile(path):
            raise QnavError(f"--video {path}: no such file")
        self.cap = cv2.VideoCapture(path)
        if not self.cap.isOpened():
            self.cap.release()
            raise QnavError(f"--video {path}: OpenCV cannot open it as a video")
        fps = float(self.cap.get(cv2.CAP_PROP_FPS) or 0.0)
        self.rate_hz = fps if math.isfinite(fps) and 0.1 <= fps <= 1000.0 else 10.0

    def read(self) -> np.ndarray | None:
        ok, frame = self.cap.read()
        return _gray(frame) if ok else None

    def close(self) -> None:
        self.cap.release()


class ImagesSource(Source):
    def __init__(self, folder: str) -> None:
        if not os.path.isdir(folder):
            raise QnavError(f"--images {folder}: no such folder")
        self.paths = sorted(os.path.join(folder, f) for f in os.listdir(folder) if f.lower().endswith(IMAGE_EXTS))
        if not self.paths:
            raise QnavError(f"--images {folder}: no image files ({', '.join(IMAGE_EXTS)})")
        self.i = 0

    def read(self) -> np.ndarray | None:
        while self.i < len(self.paths):
            path = self.paths[self.i]
            self.i += 1
            img = cv2.imread(path, cv2.IMREAD_GRAYSCALE)
            if img is not None:
                return img
            log.warning("%s: not an image OpenCV can read; skipped", path)
        return None


class DeviceSource(Source):
    """A live camera; a thread grabs continuously and keeps the newest frame."""

    live = True

    def __init__(self, index: int, width: int | None = None, height: int | None = None) -> None:
        self.cap = cv2.VideoCapture(index)
        if not self.cap.isOpened():
            self.cap.release()
            raise QnavError(f"--device {index}: no camera there (OpenCV VideoCapture({index}) failed)")
        if width and height:
            self.cap.set(cv2.CAP_PROP_FRAME_WIDTH, width)
            self.cap.set(cv2.CAP_PROP_FRAME_HEIGHT, height)
        self._lock = threading.Lock()
        self._frame: np.ndarray | None = None
        self._fresh = threading.Event()
        self._stop = threading.Event()
        self._failed = False
        self._thread = threading.Thread(target=self._grab, name="camera-grab", daemon=True)
        self._thread.start()

    def _grab(self) -> None:
        misses = 0
        while not self._stop.is_set():
            ok, frame = self.cap.read()
            if not ok:
                misses += 1
                if misses > 50:
                    self._failed = True
                    self._fresh.set()
                    return
                time.sleep(0.02)
                continue
            misses = 0
            with self._lock:
                self._frame = frame
            self._fresh.set()

    def read(self) -> np.ndarray | None:
        if not self._fresh.wait(5.0) or self._failed:
            return None
        with self._lock:
            frame, self._frame = self._frame, None
            self._fresh.clear()
        return None if frame is None else _gray(frame)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.cap.release()


class CameraParams(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_assignment=True)
    pan_deg: float = Field(default=0.0, ge=-180, le=180, description="the fixed mount's pan, left positive")
    tilt_deg: float = Field(default=0.0, ge=-90, le=90, description="the fixed mount's tilt, up positive")
    hfov_deg: float = Field(default=L.CAMERA_HFOV_DEG, gt=1, lt=179,
                            description="horizontal field of view when there is no calibration")


class CameraDriver(Service):
    """Publishes the frames of a :class:`Source` at the service's period."""

    name = "base"
    outputs = ("frame", "camera_state")
    Params = CameraParams

    def __init__(self, source: Source, calibration=None, rate_hz: float | None = None, params=None,
                 on_end=None) -> None:
        super().__init__(params)
        self.source = source
        self.cal = calibration
        self.period = 1.0 / (rate_hz or source.rate_hz)
        self.on_end = on_end
        self.frames = 0
        self.ended = False
        self.error: str | None = None
        self._rect: Rectifier | None = None
        self._K: L.CameraIntrinsics | None = None

    def _intrinsics(self, w: int, h: int) -> L.CameraIntrinsics:
        if self._K is not None and (self._K.width, self._K.height) == (w, h):
            return self._K
        if self.cal is None:
            self._K = L.CameraIntrinsics(w, h, self.p.hfov_deg)
        else:
            try:
                self._rect = Rectifier(self.cal, w, h)
            except CalibrationError as e:
                raise QnavError(f"calibration: {e}") from None
            self._K = self._rect.intrinsics()
        return self._K

    def on_tick(self, ctx: Context) -> None:
        if self.ended:
            return
        img = self.source.read()
        if img is None:
            self.ended = True
            if self.on_end is not None:
                self.on_end()
            return
        h, w = img.shape
        if w * h > MAX_FRAME_PIXELS or max(w, h) > 4096:
            return self._fail(f"the camera gives {w}x{h} frames; at most {MAX_FRAME_PIXELS} pixels travel "
                              "(ask a device for a smaller size with --size)")
        try:
            K = self._intrinsics(w, h)
        except QnavError as e:
            return self._fail(str(e))
        if self._rect is not None:
            img = self._rect.rectify(img)
        pan, tilt = math.radians(self.p.pan_deg), math.radians(self.p.tilt_deg)
        # always the intrinsics: they tell Vision the frames are a real camera's (its robust mode)
        ctx.publish("frame", CameraFrameHeader, payload=np.ascontiguousarray(img).tobytes(), width=w, height=h,
                    pan=pan, tilt=tilt, hfov=math.radians(K.hfov_deg), fx=K.fx, fy=K.fy, cx=K.cx, cy=K.cy)
        ctx.publish("camera_state", CameraState, pan=pan, tilt=tilt)
        self.frames += 1

    def _fail(self, why: str) -> None:
        """End the driver with an error the command line reports."""
        self.error, self.ended = why, True
        log.error("%s", why)
        if self.on_end is not None:
            self.on_end()

    def stop(self, ctx: Context) -> None:
        self.source.close()

    def status_extra(self) -> dict[str, int]:
        return {"frames": self.frames}


def open_source(device: int | None = None, video: str | None = None, images: str | None = None,
                size: tuple[int, int] | None = None) -> Source:
    given = [x is not None for x in (device, video, images)]
    if sum(given) != 1:
        raise QnavError("give exactly one of --device N, --video FILE, --images DIR")
    if device is not None:
        return DeviceSource(device, *(size or (None, None)))
    if video is not None:
        return VideoSource(video)
    return ImagesSource(images)


def run_camera(bus_opts: BusOptions, source: Source, *, calibration: str | None = None, rate_hz: float | None = None,
               robot: str = "r1", pan_deg: float = 0.0, tilt_deg: float = 0.0,
               hfov_deg: float = L.CAMERA_HFOV_DEG) -> int:
    """Publish the source's frames until it ends or the process is stopped; the frames published."""
    try:
        cal = load_calibration(calibration) if calibration else None
    except CalibrationError as e:
        source.close()
        raise QnavError(str(e)) from None
    if rate_hz is not None and not (math.isfinite(rate_hz) and 0.0 < rate_hz <= 200.0):
        source.close()
        raise QnavError(f"--rate {rate_hz:g}: frames per second above 0 and at most 200")
    try:
        params = CameraParams(pan_deg=pan_deg, tilt_deg=tilt_deg, hfov_deg=hfov_deg)
    except ValueError as e:
        source.close()
        raise QnavError(f"qnav camera: {e.errors()[0]['loc'][0]}: {e.errors()[0]['msg']}") from None
    drv = CameraDriver(source, cal, rate_hz, params)
    bus = bus_opts.open("qnav camera")
    node = Node(drv, bus, robot=robot, clock="realtime")
    host = Host(bus, [node])
    drv.on_end = host.request_stop
    host.run()
    if drv.error:
        raise QnavError(f"qnav camera: {drv.error}")
    return drv.frames


def cmd_camera(a) -> int:
    import sys

    size = None
    if a.size:
        w, _, h = a.size.lower().partition("x")
        try:
            size = (int(w), int(h))
        except ValueError:
            raise QnavError(f"--size {a.size!r}: WIDTHxHEIGHT, e.g. 640x480") from None
    src = open_source(a.device, a.video, a.images, size)
    n = run_camera(a.bus, src, calibration=a.calibration, rate_hz=a.rate, robot=a.robot, pan_deg=a.pan,
                   tilt_deg=a.tilt, hfov_deg=a.hfov)
    print(f"qnav camera: published {n} frames", file=sys.stderr, flush=True)
    return 0
