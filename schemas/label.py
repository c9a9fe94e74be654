"""The physical landmark-label standard (paper section 6.2) and the camera.

Shared by whoever prints or renders labels (``sim/camera.py``) and by the
Vision system that reads them (``services/vision``).  Plain constants and
tiny helpers only: no numpy, no OpenCV.

The landmark
------------
A box ``BOX_SIDE_M`` x ``BOX_SIDE_M`` x ``BOX_HEIGHT_M`` (0.30 x 0.30 x 0.40 m)
standing on the floor, axis-aligned unless a yaw is given, with the same
label on all four vertical sides.  A landmark of ``scale`` s has every
dimension (box and label) multiplied by s; the paper's target is s = 2.

The label
---------
Printed on A4 landscape: ``SHEET_W_M`` x ``SHEET_H_M`` = 0.297 x 0.210 m
(times scale), flat on the box side, its centre at height ``label_z`` above
the floor (``DEFAULT_LABEL_Z`` = 0.30 m, times scale for the default; a
scenario may raise it, e.g. to see it over other boxes).  White paper, black
ink.  Seen from the front, left to right (all x from the sheet's left edge,
all y from its top edge, metres, scale 1)::

    quiet | B w B w B w B w B | gap | code | quiet
    0.040   9 x 0.020 = 0.180  0.020  0.032  0.025   = 0.297

* five vertical black bars, each ``MODULE_M`` = 0.020 wide, alternating with
  four white gaps of the same width (bar i spans
  ``QUIET_LEFT_M + 2 i MODULE_M`` .. ``+ MODULE_M``);
* a white gap ``CODE_GAP_M`` = 0.020 (one module) after the fifth bar;
* the code column, ``CODE_SQUARE_M`` = 0.032 wide: five squares
  0.032 x 0.032 stacked with no gaps, black meaning 1, white 0, the **most
  significant bit at the top** (code 21 = 10101 is black, white, black,
  white, black from the top);
* quiet zones: ``QUIET_LEFT_M`` = 0.040 (two modules, so that a sixth bar
  would show) white left of the first bar, ``QUIET_RIGHT_M`` = 0.025 right of
  the code column, ``QUIET_Y_M`` = 0.025 above and below.
* the bars and the code column share the same vertical span,
  ``BAR_HEIGHT_M`` = 0.160 (= 5 code squares), centred on the sheet, so the
  bars' vertical centre is at ``label_z``.  **``BAR_HEIGHT_M`` (times scale)
  is the height used for range estimation.**

Codes 1..30 are valid; 0 (all white) and 31 (all black) are never printed.

The camera
----------
``CAMERA_HEIGHT`` = 0.40 m (optical centre above the floor), horizontal field
of view ``CAMERA_HFOV_DEG`` = 45, ``IMAGE_W`` x ``IMAGE_H`` = 640 x 480 mono8,
square pixels (so the vertical field of view is 2 atan(240 / fx) = 34.5 deg).
Pixel (col, row) = (u, v) has its centre at integer coordinates, u to the
right, v down; the principal point is the image centre ((W-1)/2, (H-1)/2).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

# ------------------------------------------------------------------ the box
BOX_SIDE_M = 0.30
BOX_HEIGHT_M = 0.40

# ---------------------------------------------------------------- the sheet
SHEET_W_M = 0.297
SHEET_H_M = 0.210
DEFAULT_LABEL_Z = 0.30

# ------------------------------------------------------------ label layout
N_BARS = 5
MODULE_M = 0.020            # bar width = white gap width between bars
BAR_WIDTH_M = MODULE_M
GAP_WIDTH_M = MODULE_M
CODE_GAP_M = 0.020          # white gap between the fifth bar and the code
CODE_BITS = 5
CODE_SQUARE_M = 0.032
BAR_HEIGHT_M = CODE_BITS * CODE_SQUARE_M    # 0.160: bars and code column
QUIET_LEFT_M = 0.040
QUIET_RIGHT_M = 0.025
QUIET_Y_M = 0.025

BARS_W_M = (2 * N_BARS - 1) * MODULE_M      # 0.180, first bar's left to last bar's right
CODE_X0_M = QUIET_LEFT_M + BARS_W_M + CODE_GAP_M        # 0.240
CODE_X1_M = CODE_X0_M + CODE_SQUARE_M                   # 0.272
BARS_Y0_M = QUIET_Y_M                                   # top of bars / code column
BARS_Y1_M = QUIET_Y_M + BAR_HEIGHT_M                    # bottom

# The same layout in modules, measured from the first bar's left edge: what a
# reader that has found the bars needs.
CODE_CENTRE_MODULES = ((CODE_X0_M + CODE_X1_M) / 2.0 - QUIET_LEFT_M) / MODULE_M     # 10.8
CODE_HALF_WIDTH_MODULES = CODE_SQUARE_M / 2.0 / MODULE_M                            # 0.8
CODE_GAP_CENTRE_MODULES = (BARS_W_M + CODE_GAP_M / 2.0) / MODULE_M                   # 9.5
SHEET_CENTRE_MODULES = (SHEET_W_M / 2.0 - QUIET_LEFT_M) / MODULE_M                  # 5.425
LEFT_QUIET_MODULES = QUIET_LEFT_M / MODULE_M                                        # 2.0
RIGHT_QUIET_CENTRE_MODULES = ((CODE_X1_M + SHEET_W_M) / 2.0 - QUIET_LEFT_M) / MODULE_M   # 12.225
BAR_HEIGHT_MODULES = BAR_HEIGHT_M / MODULE_M                                        # 8.0

MIN_CODE = 1
MAX_CODE = 30

assert abs(CODE_X1_M + QUIET_RIGHT_M - SHEET_W_M) < 1e-9
assert abs(BARS_Y1_M + QUIET_Y_M - SHEET_H_M) < 1e-9

# --------------------------------------------------------------- the camera
CAMERA_HEIGHT = 0.40
CAMERA_HFOV_DEG = 45.0
IMAGE_W = 640
IMAGE_H = 480
PAN_LIMIT_DEG = 150.0
TILT_LIMIT_DEG = 90.0


def valid_code(code: int) -> bool:
    """True for the codes that are printed (1..30)."""
    return isinstance(code, int) and MIN_CODE <= code <= MAX_CODE


def code_bits(code: int) -> tuple[int, ...]:
    """The code's squares from top to bottom (MSB first), 1 = black."""
    if not 0 <= code < (1 << CODE_BITS):
        raise ValueError(f"a label code has {CODE_BITS} bits, got {code}")
    return tuple((code >> (CODE_BITS - 1 - i)) & 1 for i in range(CODE_BITS))


def bits_to_code(bits) -> int:
    """Inverse of :func:`code_bits` (top square first)."""
    c = 0
    for b in bits:
        c = (c << 1) | (1 if b else 0)
    return c


def black_rects(code: int) -> list[tuple[float, float, float, float]]:
    """Black areas of the label as (x0, y0, x1, y1) in metres, scale 1, origin
    at the sheet's top-left corner, x right, y down (as seen from the front)."""
    rects = []
    for i in range(N_BARS):
        x0 = QUIET_LEFT_M + 2 * i * MODULE_M
        rects.append((x0, BARS_Y0_M, x0 + MODULE_M, BARS_Y1_M))
    for i, b in enumerate(code_bits(code)):
        if b:
            y0 = BARS_Y0_M + i * CODE_SQUARE_M
            rects.append((CODE_X0_M, y0, CODE_X1_M, y0 + CODE_SQUARE_M))
    return rects


def label_centre_z(scale: float = 1.0, label_z: float | None = None) -> float:
    """Height of a label's centre: ``label_z`` if given, else the default
    (``DEFAULT_LABEL_Z`` times scale, the top part of the box)."""
    return DEFAULT_LABEL_Z * scale if label_z is None else float(label_z)


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole model shared by the renderer and the Vision system.

    By default the simulated camera: ``hfov_deg`` gives the focal length,
    pixels are square and the principal point is the image centre.  A real
    (calibrated, rectified) camera gives its focal lengths ``focal`` = (fx, fy)
    and principal point ``centre`` = (cx, cy) in pixels
    (:meth:`from_matrix`); ``hfov_deg`` then follows from fx."""

    width: int = IMAGE_W
    height: int = IMAGE_H
    hfov_deg: float = CAMERA_HFOV_DEG
    focal: tuple[float, float] | None = None
    centre: tuple[float, float] | None = None

    @classmethod
    def from_matrix(cls, width: int, height: int, fx: float, fy: float, cx: float, cy: float) -> "CameraIntrinsics":
        """The intrinsics of a camera matrix [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]."""
        hfov = math.degrees(2.0 * math.atan((width / 2.0) / fx))
        return cls(int(width), int(height), hfov, (float(fx), float(fy)), (float(cx), float(cy)))

    @property
    def fx(self) -> float:
        """Horizontal focal length in pixels."""
        if self.focal is not None:
            return self.focal[0]
        return (self.width / 2.0) / math.tan(math.radians(self.hfov_deg) / 2.0)

    @property
    def fy(self) -> float:
        """Vertical focal length in pixels (the simulated camera's pixels are square: fx)."""
        return self.focal[1] if self.focal is not None else self.fx

    @property
    def cx(self) -> float:
        return self.centre[0] if self.centre is not None else (self.width - 1) / 2.0

    @property
    def cy(self) -> float:
        return self.centre[1] if self.centre is not None else (self.height - 1) / 2.0

    @property
    def vfov_deg(self) -> float:
        return math.degrees(2.0 * math.atan((self.height / 2.0) / self.fy))
