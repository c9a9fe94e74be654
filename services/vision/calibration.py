"""A real camera's calibration: reading and writing the file, undistorting frames.

Two file formats, told apart by their content:

* **OpenCV** (``cv::FileStorage`` YAML, as OpenCV's calibration sample and
  ``qnav calibrate`` write it): ``image_width``, ``image_height``,
  ``camera_matrix`` and ``distortion_coefficients`` as ``!!opencv-matrix``;
  an optional ``distortion_model`` (``plumb_bob`` when absent).
* **ROS** ``camera_info`` YAML (``camera_calibration_parsers``, what
  ``camera_calibration`` writes): ``image_width``, ``image_height``,
  ``camera_name``, ``camera_matrix``, ``distortion_model``,
  ``distortion_coefficients``, ``rectification_matrix`` and
  ``projection_matrix``, each matrix as ``rows``/``cols``/``data``.

Distortion models: ``plumb_bob`` (k1 k2 p1 p2 k3), ``rational_polynomial``
(8 coefficients and more: what ``cv2.undistort`` takes) and ``equidistant``
(the fisheye model, k1..k4, ``cv2.fisheye``).

:class:`Rectifier` undistorts frames once its maps are built: the rectified
image's camera matrix is the ROS file's projection matrix when it has one,
else OpenCV's optimal new camera matrix with ``alpha`` 0 (only valid pixels).
Frames of another size than the calibration's (same aspect ratio) scale the
camera matrix.  Vision's distances then use :meth:`Rectifier.intrinsics`.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass, field

import cv2
import numpy as np
import yaml

from schemas import label as L
from services.runtime.files import FileProblem, load_yaml, read_text

MODELS = ("plumb_bob", "rational_polynomial", "equidistant")


class CalibrationError(ValueError):
    """A calibration file that cannot be used, with the reason."""


@dataclass(frozen=True)
class Calibration:
    """A camera's intrinsic calibration (pixels) and distortion."""

    width: int
    height: int
    K: np.ndarray                                   # 3 x 3 camera matrix
    D: np.ndarray                                   # distortion coefficients
    model: str = "plumb_bob"
    name: str = "camera"
    P: np.ndarray | None = field(default=None)      # ROS projection matrix's 3 x 3 part (rectified camera)
    rms_px: float | None = None                     # reprojection error of the calibration, if known

    def __post_init__(self) -> None:
        K = np.asarray(self.K, np.float64).reshape(3, 3)
        D = np.asarray(self.D, np.float64).ravel()
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "D", D)
        if self.P is not None:
            object.__setattr__(self, "P", np.asarray(self.P, np.float64).reshape(3, 3))
        if not (0 < self.width <= 16384 and 0 < self.height <= 16384):
            raise CalibrationError(f"image size {self.width}x{self.height} is not a camera's")
        if self.model not in MODELS:
            raise CalibrationError(f"distortion model {self.model!r} is not one of {', '.join(MODELS)}")
        if not np.isfinite(K).all() or not np.isfinite(D).all():
            raise CalibrationError("the camera matrix and distortion must be finite numbers")
        if not (K[0, 0] > 0 and K[1, 1] > 0) or abs(K[2, 2] - 1.0) > 1e-9 or K[1, 0] or K[2, 0] or K[2, 1]:
            raise CalibrationError(f"camera matrix {K.tolist()} is not [[fx, s, cx], [0, fy, cy], [0, 0, 1]] "
                                   "with fx, fy > 0")
        if self.model == "equidistant" and len(D) != 4:
            raise CalibrationError(f"the equidistant (fisheye) model has 4 coefficients, not {len(D)}")
        if self.model != "equidistant" and len(D) not in (0, 4, 5, 8, 12, 14):
            raise CalibrationError(f"{len(D)} distortion coefficients: OpenCV takes 4, 5, 8, 12 or 14")

    @property
    def hfov_deg(self) -> float:
        return math.degrees(2.0 * math.atan(self.width / 2.0 / self.K[0, 0]))

    def intrinsics(self) -> L.CameraIntrinsics:
        """The unrectified camera's pinhole part (what a frame of it would be without distortion)."""
        K = self.K
        return L.CameraIntrinsics.from_matrix(self.width, self.height, K[0, 0], K[1, 1], K[0, 2], K[1, 2])


# ------------------------------------------------------------------ reading
def _matrix(node, what: str, shape: tuple[int, ...] | None = None) -> np.ndarray:
    if isinstance(node, dict):
        data = node.get("data")
        rows, cols = node.get("rows"), node.get("cols")
    else:
        data, rows, cols = node, None, None
    if not isinstance(data, list) or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in data):
        raise CalibrationError(f"{what}: expected a list of numbers under 'data'")
    a = np.array(data, np.float64)
    if rows is not None and cols is not None:
        if not (isinstance(rows, int) and isinstance(cols, int)) or rows * cols != len(a):
            raise CalibrationError(f"{what}: {len(a)} numbers for {rows} x {cols}")
        a = a.reshape(rows, cols)
    if shape is not None:
        if a.size != int(np.prod(shape)):
            raise CalibrationError(f"{what}: expected {shape[0]} x {shape[1]} numbers, got {a.size}")
        a = a.reshape(shape)
    return a


def _size(doc: dict, what: str) -> int:
    v = doc.get(what)
    if not isinstance(v, int) or isinstance(v, bool):
        raise CalibrationError(f"{what}: expected a whole number of pixels, got {v!r}")
    return v


def _parse_ros(doc) -> Calibration:
    if not isinstance(doc, dict):
        raise CalibrationError("not a camera_info YAML mapping")
    for k in ("image_width", "image_height", "camera_matrix", "distortion_coefficients"):
        if k not in doc:
            raise CalibrationError(f"missing {k!r}")
    P = None
    if "projection_matrix" in doc:
        P = _matrix(doc["projection_matrix"], "projection_matrix", (3, 4))[:, :3]
        if not (P[0, 0] > 0 and P[1, 1] > 0):
            P = None                 # an uncalibrated camera_info carries zeros
    return Calibration(_size(doc, "image_width"), _size(doc, "image_height"),
                       _matrix(doc["camera_matrix"], "camera_matrix", (3, 3)),
                       _matrix(doc["distortion_coefficients"], "distortion_coefficients").ravel(),
                       str(doc.get("distortion_model") or "plumb_bob"), str(doc.get("camera_name") or "camera"), P)


def _parse_opencv(text: str) -> Calibration:
    fs = cv2.FileStorage(text, cv2.FILE_STORAGE_READ | cv2.FILE_STORAGE_MEMORY | cv2.FILE_STORAGE_FORMAT_YAML)
    try:
        if not fs.isOpened():
            raise CalibrationError("not an OpenCV FileStorage YAML file")

        def num(name):
            n = fs.getNode(name)
            if n.empty() or not n.isInt():
                raise CalibrationError(f"{name}: expected a whole number of pixels")
            return int(n.real())

        def mat(name):
            n = fs.getNode(name)
            m = None if n.empty() else n.mat()
            if m is None:
                raise CalibrationError(f"missing {name!r} (an !!opencv-matrix)")
            return m

        model = fs.getNode("distortion_model")
        model = model.string() if not model.empty() and model.isString() else "plumb_bob"
        rms = fs.getNode("avg_reprojection_error")
        rms = float(rms.real()) if not rms.empty() and rms.isReal() else None
        name = fs.getNode("camera_name")
        name = name.string() if not name.empty() and name.isString() else "camera"
        return Calibration(num("image_width"), num("image_height"), mat("camera_matrix"),
                           mat("distortion_coefficients").ravel(), model, name, None, rms)
    finally:
        fs.release()


def load_calibration(path: str | os.PathLike) -> Calibration:
    """Read an OpenCV or ROS calibration file; :class:`CalibrationError` names what is wrong."""
    try:
        text = read_text(path)
    except (FileProblem, OSError) as e:
        raise CalibrationError(f"{path}: {e}") from None
    try:
        if "!!opencv-matrix" in text or text.lstrip().startswith("%YAML"):
            return _parse_opencv(text)
        try:
            doc = load_yaml(text)
        except (FileProblem, yaml.YAMLError) as e:
            raise CalibrationError(f"not YAML: {str(e).splitlines()[0]}") from None
        return _parse_ros(doc)
    except CalibrationError as e:
        raise CalibrationError(f"{path}: {e}") from None
    except cv2.error as e:
        raise CalibrationError(f"{path}: OpenCV could not read it: {str(e).strip().splitlines()[-1]}") from None


# ------------------------------------------------------------------ writing
def save_calibration(cal: Calibration, path: str | os.PathLike, fmt: str | None = None) -> str:
    """Write ``cal`` as ``fmt`` 'opencv' or 'ros' (None: 'ros' when the name
    ends in .yaml and holds 'camera_info' or 'ros', else 'opencv'); returns the format."""
    path = os.fspath(path)
    if fmt is None:
        base = os.path.basename(path).lower()
        fmt = "ros" if ("camera_info" in base or "ros" in base) else "opencv"
    if fmt == "opencv":
        fs = cv2.FileStorage(path, cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_FORMAT_YAML)
        try:
            fs.write("camera_name", cal.name)
            fs.write("image_width", int(cal.width))
            fs.write("image_height", int(cal.height))
            fs.write("camera_matrix", cal.K)
            fs.write("distortion_model", cal.model)
            fs.write("distortion_coefficients", cal.D.reshape(1, -1))
            if cal.rms_px is not None:
                fs.write("avg_reprojection_error", float(cal.rms_px))
        finally:
            fs.release()
    elif fmt == "ros":
        P = _new_matrix(cal, cal.width, cal.height)
        doc = {
            "image_width": int(cal.width), "image_height": int(cal.height), "camera_name": cal.name,
            "camera_matrix": {"rows": 3, "cols": 3, "data": [float(v) for v in cal.K.ravel()]},
            "distortion_model": cal.model,
            "distortion_coefficients": {"rows": 1, "cols": len(cal.D), "data": [float(v) for v in cal.D]},
            "rectification_matrix": {"rows": 3, "cols": 3, "data": [float(v) for v in np.eye(3).ravel()]},
            "projection_matrix": {"rows": 3, "cols": 4,
                                  "data": [float(v) for v in np.hstack([P, np.zeros((3, 1))]).ravel()]},
        }
        with open(path, "w") as f:
            yaml.safe_dump(doc, f, sort_keys=False, default_flow_style=None)
    else:
        raise CalibrationError(f"calibration format {fmt!r}: 'opencv' or 'ros'")
    return fmt


# ------------------------------------------------------------------ undistorting
def _scaled_K(K: np.ndarray, sx: float, sy: float) -> np.ndarray:
    """The camera matrix for an image resized by (sx, sy) (pixel centres at integers)."""
    S = np.array([[sx, 0, 0.5 * (sx - 1)], [0, sy, 0.5 * (sy - 1)], [0, 0, 1.0]])
    return S @ K


def _new_matrix(cal: Calibration, w: int, h: int) -> np.ndarray:
    sx, sy = w / cal.width, h / cal.height
    K = _scaled_K(cal.K, sx, sy)
    if cal.P is not None:
        return _scaled_K(cal.P, sx, sy)
    if not np.any(cal.D):
        return K.copy()
    if cal.model == "equidistant":
        return cv2.fisheye.estimateNewCameraMatrixForUndistortRectify(K, cal.D, (w, h), np.eye(3), balance=0.0)
    P, _ = cv2.getOptimalNewCameraMatrix(K, cal.D, (w, h), 0.0, (w, h))
    return P


class Rectifier:
    """Undistorts frames of one size with a calibration (maps built once)."""

    def __init__(self, cal: Calibration, width: int | None = None, height: int | None = None) -> None:
        w, h = int(width or cal.width), int(height or cal.height)
        if abs(w * cal.height - h * cal.width) > max(w, h) * 0.01 * cal.height:
            raise CalibrationError(f"frames of {w}x{h} do not have the aspect ratio of the calibration's "
                                   f"{cal.width}x{cal.height}")
        self.cal, self.width, self.height = cal, w, h
        K = _scaled_K(cal.K, w / cal.width, h / cal.height)
        self.P = _new_matrix(cal, w, h)
        self.identity = not np.any(cal.D) and np.allclose(K, self.P)
        if self.identity:
            self._maps = None
        elif cal.model == "equidistant":
            self._maps = cv2.fisheye.initUndistortRectifyMap(K, cal.D, np.eye(3), self.P, (w, h), cv2.CV_16SC2)
        else:
            self._maps = cv2.initUndistortRectifyMap(K, cal.D, None, self.P, (w, h), cv2.CV_16SC2)

    def intrinsics(self) -> L.CameraIntrinsics:
        """The pinhole model of the rectified frames."""
        P = self.P
        return L.CameraIntrinsics.from_matrix(self.width, self.height, P[0, 0], P[1, 1], P[0, 2], P[1, 2])

    def rectify(self, img: np.ndarray) -> np.ndarray:
        if img.shape[:2] != (self.height, self.width):
            raise CalibrationError(f"a {img.shape[1]}x{img.shape[0]} frame for a rectifier of {self.width}x{self.height}")
        if self._maps is None:
            return img
        return cv2.remap(img, self._maps[0], self._maps[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
