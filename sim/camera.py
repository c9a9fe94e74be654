"""A deterministic grayscale camera for the simulated arena.

Renders what the robot's camera sees: landmark boxes with their bar-coded
labels (``schemas/label.py``), grey occluding walls and boxes, a cluttered
room behind them and the floor, with lighting that varies across the arena
and over time, optical blur and sensor noise.  Everything random comes from
the ``rng`` passed to :meth:`Camera.render`, so a frame is a pure function of
its arguments (the room's clutter comes from ``world_seed``).

Frames (world, metres): x right, y up, z up from the floor.  The camera sits
at (cam_x, cam_y, cam_z) looking along world yaw ``yaw`` (robot yaw + pan),
tilted ``tilt`` up.  Camera coordinates are (depth, left, up); pixel
(u, v) = (cx - fx * left / depth, cy - fx * up / depth) (see
:class:`schemas.label.CameraIntrinsics`).

Speed: no per-pixel Python.  The room is one precomputed panorama that is
sliced, the noise is a precomputed tile sliced at a random offset, each
polygon is one ``cv2.fillConvexPoly`` and each label one
``cv2.warpPerspective`` of a mip-mapped texture into its bounding box only.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Iterable

import cv2
import numpy as np

from schemas import label as L

NEAR = 0.05                 # near clipping plane, metres
MAX_DRAW = 20.0             # landmarks and walls farther than this are not drawn
WALL_CHUNK = 0.4            # walls are cut into pieces this long for painter's order
TEX_PPM = (4000.0, 2000.0, 1000.0, 500.0, 250.0, 125.0)   # label texture mip levels, texels per metre

# reflectances (fraction of the white level 255 under light 1)
R_PAPER = 0.86
R_INK = 0.07
R_BOX = 0.52
R_WALL = 0.42
LIGHT_DIR = np.array([0.6, 0.8])      # horizontal direction the room light comes from


@dataclass(frozen=True)
class Landmark:
    """A landmark box (see ``schemas/label.py``).  ``label_z`` None: default."""

    code: int
    x: float
    y: float
    scale: float = 1.0
    label_z: float | None = None
    yaw: float = 0.0


@dataclass(frozen=True)
class Wall:
    """A vertical wall segment from (x1, y1) to (x2, y2), ``height`` tall."""

    x1: float
    y1: float
    x2: float
    y2: float
    height: float = 0.2


def box_walls(x: float, y: float, w: float, h: float, height: float = 0.2) -> list[Wall]:
    """The four sides of an axis-aligned box centred at (x, y), w along x, h along y."""
    x0, x1, y0, y1 = x - w / 2, x + w / 2, y - h / 2, y + h / 2
    return [Wall(x0, y0, x1, y0, height), Wall(x1, y0, x1, y1, height),
            Wall(x1, y1, x0, y1, height), Wall(x0, y1, x0, y0, height)]


def illumination(x, y):
    """Spatial lighting of the arena at (x, y) (floats or arrays): lamps make it
    vary by about +-25 % across the arena."""
    return 1.0 + 0.18 * np.sin(0.83 * x + 0.4) * np.cos(0.61 * y - 0.3) + 0.07 * np.sin(0.37 * (x + y))


class _Scene(tuple):
    n_landmarks: int = 0


class _Static:
    """What of a scene does not depend on the camera: every side, label and
    top of every landmark box and every wall chunk, with its reflectance and
    shading (built once per set of landmarks and occluders)."""

    def __init__(self, lms: list, wl: list) -> None:
        self.n_landmarks = len(lms)
        self.lm = None
        self.wall = None
        if lms:
            A = np.array(lms, float)                       # code x y s lz yaw
            code, x, y, s, lz, lyaw = A.T
            hs = 0.5 * L.BOX_SIDE_M * s
            top = np.maximum(L.BOX_HEIGHT_M * s, lz + 0.5 * L.SHEET_H_M * s)
            ill = illumination(x, y)
            ang = lyaw[:, None] + 0.5 * np.pi * np.arange(4)[None, :]         # (n, 4)
            nx, ny = np.cos(ang), np.sin(ang)
            fcx, fcy = x[:, None] + hs[:, None] * nx, y[:, None] + hs[:, None] * ny
            tx, ty = ny, -nx                                                   # the viewer's left, facing the side
            shade = 0.72 + 0.28 * np.maximum(0.0, nx * LIGHT_DIR[0] + ny * LIGHT_DIR[1])
            zero = np.zeros_like(nx)
            T = np.broadcast_to(top[:, None], nx.shape)
            hsb = hs[:, None]
            side = np.stack([
                np.stack([fcx + hsb * tx, fcy + hsb * ty, zero], -1),
                np.stack([fcx - hsb * tx, fcy - hsb * ty, zero], -1),
                np.stack([fcx - hsb * tx, fcy - hsb * ty, T], -1),
                np.stack([fcx + hsb * tx, fcy + hsb * ty, T], -1)], axis=2)   # (n, 4, 4, 3)
            sw, sh = (0.5 * L.SHEET_W_M * s)[:, None], (0.5 * L.SHEET_H_M * s)[:, None]
            ox, oy = fcx + 0.002 * nx, fcy + 0.002 * ny
            zt, zb = np.broadcast_to((lz[:, None] + sh), nx.shape), np.broadcast_to((lz[:, None] - sh), nx.shape)
            lab = np.stack([
                np.stack([ox + sw * tx, oy + sw * ty, zt], -1),
                np.stack([ox - sw * tx, oy - sw * ty, zt], -1),
                np.stack([ox - sw * tx, oy - sw * ty, zb], -1),
                np.stack([ox + sw * tx, oy + sw * ty, zb], -1)], axis=2)      # TL TR BR BL as seen from the front
            cs, sn = np.cos(lyaw), np.sin(lyaw)
            tops = np.stack([np.stack([x + hs * (cs * a - sn * b), y + hs * (sn * a + cs * b), top], -1)
                             for a, b in ((1, 1), (-1, 1), (-1, -1), (1, -1))], 1)
            self.lm = (code, x, y, s, top, ill, nx, ny, fcx, fcy, shade, side, lab, tops)
        if wl:
            Wa = np.array(wl, float)
            x1, y1, x2, y2, hgt = Wa.T
            seg = np.hypot(x2 - x1, y2 - y1)
            nch = np.maximum(1, np.ceil(seg / WALL_CHUNK)).astype(int)
            wi = np.repeat(np.arange(len(Wa)), nch)
            kk = np.arange(len(wi)) - np.repeat(np.cumsum(nch) - nch, nch)
            a0, a1 = kk / nch[wi], (kk + 1) / nch[wi]
            dx, dy = (x2 - x1)[wi], (y2 - y1)[wi]
            px0, py0 = x1[wi] + dx * a0, y1[wi] + dy * a0
            px1, py1 = x1[wi] + dx * a1, y1[wi] + dy * a1
            h = hgt[wi]
            z0 = np.zeros_like(h)
            q = np.stack([np.stack([px0, py0, z0], -1), np.stack([px1, py1, z0], -1),
                          np.stack([px1, py1, h], -1), np.stack([px0, py0, h], -1)], axis=1)
            mx, my = 0.5 * (px0 + px1), 0.5 * (py0 + py1)
            nn = np.maximum(np.hypot(dx, dy), 1e-9)
            shade = 0.75 + 0.25 * np.abs(dy * LIGHT_DIR[0] - dx * LIGHT_DIR[1]) / nn
            k = len(wi)
            self.wall = (q, mx, my, np.zeros(k), np.ones(k, int), R_WALL * illumination(mx, my) * shade,
                         np.full(k, -1), np.zeros(k), np.ones(k))


_STATIC_CACHE: dict[tuple, _Static] = {}


def _static(lms: list, wl: list) -> _Static:
    key = (tuple(lms), tuple(wl))
    st = _STATIC_CACHE.get(key)
    if st is None:
        if len(_STATIC_CACHE) > 64:
            _STATIC_CACHE.clear()
        st = _STATIC_CACHE[key] = _Static(lms, wl)
    return st


def _scene(landmarks, occluders, cam_x: float, cam_y: float, cam_z: float):
    """Every quad that may be drawn, as arrays: corners (K, 4, 3) in world
    coordinates, painter's keys (distance, sub-order), kind (0 box side or top,
    1 wall, 2 label), reflectance x shading x arena lighting, owner landmark,
    code, scale.  None if there is nothing."""
    st = _static([_as_landmark(o) for o in landmarks], [_as_wall(o) for o in occluders])
    parts = []
    if st.lm is not None:
        code, x, y, s, top, ill, nx, ny, fcx, fcy, shade, side, lab, tops = st.lm
        dist = np.hypot(x - cam_x, y - cam_y)
        front = (cam_x - fcx) * nx + (cam_y - fcy) * ny > 1e-6            # (n, 4)
        fi, fk = np.nonzero(front)
        m = len(fi)
        one = np.ones(m)
        parts.append((side[fi, fk], dist[fi], one, np.zeros(m, int), R_BOX * ill[fi] * shade[fi, fk], fi, code[fi], s[fi]))
        parts.append((lab[fi, fk], dist[fi], 2 * one, np.full(m, 2), R_PAPER * ill[fi] * shade[fi, fk], fi, code[fi], s[fi]))
        above = np.nonzero(cam_z > top + 1e-3)[0]
        if len(above):
            k = len(above)
            parts.append((tops[above], dist[above], np.zeros(k), np.zeros(k, int), 1.05 * R_BOX * ill[above],
                          above, code[above], s[above]))
    if st.wall is not None:
        q, mx, my, sub, kind, refl, owner, codes, scales = st.wall
        parts.append((q, np.hypot(mx - cam_x, my - cam_y), sub, kind, refl, owner, codes, scales))
    if not parts:
        return None
    sc = _Scene(tuple(np.concatenate([p[j] for p in parts]) for j in range(8)))
    sc.n_landmarks = st.n_landmarks
    return sc


def _as_landmark(o: Any) -> tuple[int, float, float, float, float, float]:
    if isinstance(o, (tuple, list)):
        code, x, y = int(o[0]), float(o[1]), float(o[2])
        scale = float(o[3]) if len(o) > 3 else 1.0
        lz = o[4] if len(o) > 4 else None
        yaw = float(o[5]) if len(o) > 5 else 0.0
    else:
        code, x, y = int(o.code), float(o.x), float(o.y)
        scale = float(getattr(o, "scale", 1.0))
        lz = getattr(o, "label_z", None)
        yaw = float(getattr(o, "yaw", 0.0) or 0.0)
    return code, x, y, scale, L.label_centre_z(scale, lz), yaw


def _as_wall(o: Any) -> tuple[float, float, float, float, float]:
    if isinstance(o, (tuple, list)):
        return tuple(float(v) for v in o[:5])  # type: ignore[return-value]
    return float(o.x1), float(o.y1), float(o.x2), float(o.y2), float(getattr(o, "height", 0.2))


# --------------------------------------------------------------- textures
_TEX_CACHE: dict[tuple[int, int], np.ndarray] = {}


def label_texture(code: int, level: int) -> np.ndarray:
    """The label sheet as uint8 (255 paper, 0 ink) at mip ``level`` of TEX_PPM."""
    key = (code, level)
    t = _TEX_CACHE.get(key)
    if t is None:
        ppm = TEX_PPM[level]
        w, h = int(round(L.SHEET_W_M * ppm)), int(round(L.SHEET_H_M * ppm))
        if level == 0:
            t = np.full((h, w), 255, np.uint8)
            for x0, y0, x1, y1 in L.black_rects(code):
                t[int(round(y0 * ppm)):int(round(y1 * ppm)), int(round(x0 * ppm)):int(round(x1 * ppm))] = 0
        else:
            t = cv2.resize(label_texture(code, 0), (w, h), interpolation=cv2.INTER_AREA)
        _TEX_CACHE[key] = t
    return t


# --------------------------------------------------------------- the room
_PANO_CACHE: dict[tuple, tuple[np.ndarray, int]] = {}


def _make_panorama(width: int, height: int, fx: float, seed: int) -> tuple[np.ndarray, int]:
    """A 360-degree backdrop: a cluttered room above the horizon, floor below.

    Column p looks along azimuth -p / fx; row R0 is the horizon.  Extended by
    ``width`` columns so any view is one slice."""
    key = (width, height, round(fx, 6), seed)
    if key in _PANO_CACHE:
        return _PANO_CACHE[key]
    g = np.random.default_rng(seed)
    pw = int(round(2 * math.pi * fx))
    ph = 4 * height
    r0 = 2 * height
    pano = np.empty((ph, pw), np.float32)
    rows = np.arange(ph, dtype=np.float32)[:, None]
    wall = 165.0 - 25.0 * np.clip((r0 - rows) / (1.5 * height), 0, 1)
    floor = 85.0 + 45.0 * np.clip((rows - r0) / (1.2 * height), 0, 1)
    pano[:] = np.where(rows < r0, wall, floor)
    # low-frequency stains on walls and floor
    lf = cv2.resize(g.normal(0, 10, (ph // 32, pw // 32)).astype(np.float32), (pw, ph), interpolation=cv2.INTER_CUBIC)
    pano += lf
    horizon_band = int(0.25 * height)
    # furniture, doors, posters: rectangles standing near the horizon
    for _ in range(int(pw / 12)):
        w = int(g.integers(8, 260))
        h = int(g.integers(10, 400))
        x = int(g.integers(0, pw - w))
        bottom = r0 + int(g.integers(-horizon_band, horizon_band // 2))
        top = max(0, bottom - h)
        cv2.rectangle(pano, (x, top), (x + w, bottom), float(g.uniform(30, 235)), -1)
    # radiators / shelves: stripe groups of equal period (hard negatives),
    # never five stripes, so a radiator is never a label
    for _ in range(40):
        n = int(g.choice([2, 3, 4, 6, 7, 8, 10, 12]))
        p = int(g.integers(3, 16))
        h = int(g.integers(15, 160))
        x = int(g.integers(0, pw - 2 * n * p - 1))
        bottom = r0 + int(g.integers(-horizon_band, horizon_band // 3))
        c = float(g.uniform(20, 90))
        for k in range(n):
            cv2.rectangle(pano, (x + 2 * k * p, bottom - h), (x + 2 * k * p + p - 1, bottom), c, -1)
    # small clutter (text-like blobs)
    for _ in range(int(pw / 3)):
        x = int(g.integers(0, pw - 10))
        y = r0 + int(g.integers(-height, height // 4))
        cv2.rectangle(pano, (x, y), (x + int(g.integers(1, 7)), y + int(g.integers(1, 9))), float(g.uniform(20, 240)), -1)
    pano = cv2.GaussianBlur(pano, (0, 0), 1.1)
    pano = np.clip(pano, 0, 255).astype(np.uint8)
    pano = np.concatenate([pano, pano[:, :width]], axis=1)
    _PANO_CACHE[key] = (pano, r0)
    return pano, r0


class Camera:
    """A pinhole grayscale camera; see the module docstring."""

    def __init__(self, width: int = L.IMAGE_W, height: int = L.IMAGE_H, hfov_deg: float = L.CAMERA_HFOV_DEG,
                 *, world_seed: int = 7, noise_sigma: float = 3.5, blur_sigma: tuple[float, float] = (0.5, 0.95),
                 exposure: float = 1.0):
        self.intrinsics = L.CameraIntrinsics(width, height, hfov_deg)
        self.width, self.height = width, height
        self.world_seed = world_seed
        self.fx = self.intrinsics.fx
        self.cx, self.cy = self.intrinsics.cx, self.intrinsics.cy
        self.noise_sigma = noise_sigma
        self.blur_sigma = blur_sigma
        self.exposure = exposure
        self._pano, self._r0 = _make_panorama(width, height, self.fx, world_seed)
        self._pano_w = self._pano.shape[1] - width
        g = np.random.default_rng(world_seed + 1)
        self._noise_margin = 64
        self._noise = np.clip(128.0 + g.normal(0.0, noise_sigma, (height + 64, width + 64)), 0, 255).astype(np.uint8)
        yy, xx = np.mgrid[0:height, 0:width].astype(np.float32)
        r2 = ((xx - self.cx) ** 2 + (yy - self.cy) ** 2) / (self.cx ** 2 + self.cy ** 2)
        self._vignette = np.clip(255.0 * (1.0 - 0.18 * r2), 0, 255).astype(np.uint8)

    # ------------------------------------------------------------ geometry
    @staticmethod
    def basis(yaw: float, tilt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """World unit vectors of the camera's forward, left and up axes."""
        cyw, syw, ct, st = math.cos(yaw), math.sin(yaw), math.cos(tilt), math.sin(tilt)
        return (np.array([cyw * ct, syw * ct, st]), np.array([-syw, cyw, 0.0]), np.array([-cyw * st, -syw * st, ct]))

    def to_camera(self, pts: np.ndarray, cam_x: float, cam_y: float, cam_z: float, yaw: float, tilt: float) -> np.ndarray:
        """World points (N, 3) to camera coordinates (depth, left, up)."""
        f, l, u = self.basis(yaw, tilt)
        d = np.asarray(pts, float) - np.array([cam_x, cam_y, cam_z])
        return np.stack([d @ f, d @ l, d @ u], axis=-1)

    def project(self, pts, cam_x: float, cam_y: float, cam_z: float, yaw: float, tilt: float) -> tuple[np.ndarray, np.ndarray]:
        """World points (N, 3) to pixels (N, 2) and depths (N,); points with
        depth <= NEAR get NaN pixels."""
        c = self.to_camera(np.atleast_2d(pts), cam_x, cam_y, cam_z, yaw, tilt)
        return self._pix(c), c[:, 0]

    def _pix(self, c: np.ndarray) -> np.ndarray:
        with np.errstate(divide="ignore", invalid="ignore"):
            z = np.where(c[:, 0] > NEAR, c[:, 0], np.nan)
            return np.stack([self.cx - self.fx * c[:, 1] / z, self.cy - self.fx * c[:, 2] / z], axis=-1)

    def in_view(self, x: float, y: float, z: float, cam_x: float, cam_y: float, cam_z: float, yaw: float, tilt: float,
                margin: float = 0.0) -> bool:
        uv, d = self.project([[x, y, z]], cam_x, cam_y, cam_z, yaw, tilt)
        if not d[0] > NEAR:
            return False
        u, v = uv[0]
        return bool(-margin <= u <= self.width - 1 + margin and -margin <= v <= self.height - 1 + margin)

    # ----------------------------------------------------------- rendering
    def _background(self, yaw: float, tilt: float, gain: float) -> np.ndarray:
        W, H = self.width, self.height
        p0 = int(round(-self.cx - yaw * self.fx)) % self._pano_w
        vh = self.cy + self.fx * math.tan(max(-1.5, min(1.5, tilt)))
        vh = max(-H, min(2 * H, vh))
        r = int(round(self._r0 - vh))
        sl = self._pano[r:r + H, p0:p0 + W]
        return cv2.convertScaleAbs(sl, alpha=gain)

    def _clip_near(self, c: np.ndarray) -> np.ndarray:
        """Clip a polygon (camera coordinates, (n, 3)) to depth >= NEAR."""
        out = []
        n = len(c)
        for i in range(n):
            a, b = c[i], c[(i + 1) % n]
            ain, bin_ = a[0] >= NEAR, b[0] >= NEAR
            if ain:
                out.append(a)
            if ain != bin_:
                t = (NEAR - a[0]) / (b[0] - a[0])
                out.append(a + t * (b - a))
        return np.array(out) if out else np.zeros((0, 3))

    def _poly(self, c: np.ndarray, sub: int = 1):
        """Pixel polygon (int32, 4 fractional bits) of a camera-frame polygon, or None; ``sub`` > 1: on a
        raster ``sub`` times coarser than the frame (see :meth:`labels_in_view`)."""
        if np.all(c[:, 0] < NEAR):
            return None
        if np.any(c[:, 0] < NEAR):
            c = self._clip_near(c)
            if len(c) < 3:
                return None
        z = np.maximum(c[:, 0], NEAR)
        uv = np.stack([self.cx - self.fx * c[:, 1] / z, self.cy - self.fx * c[:, 2] / z], axis=-1)
        if (uv[:, 0].max() < 0 or uv[:, 0].min() > self.width or uv[:, 1].max() < 0 or uv[:, 1].min() > self.height):
            return None
        uv = np.clip(uv, -4 * self.width, 5 * self.width)
        q = np.round(uv * 16.0)
        if sub == 1:
            return q.astype(np.int32)
        return np.round((q / 16.0 + 0.5 - 0.5 * sub) * (16.0 / sub)).astype(np.int32)

    def render(self, cam_x: float, cam_y: float, cam_z: float, yaw: float, tilt: float,
               landmarks: Iterable = (), occluders: Iterable = (), rng: np.random.Generator | None = None,
               light: float = 1.0, visibility: dict | None = None, backdrop: np.ndarray | None = None) -> np.ndarray:
        """Render one frame, (height, width) uint8.

        ``landmarks``: :class:`Landmark` or tuples (code, x, y[, scale[, label_z[, yaw]]]).
        ``occluders``: :class:`Wall` or tuples (x1, y1, x2, y2, height) (see :func:`box_walls`).
        ``light``: the room's light level over time (1 nominal; 0.35 dim to 1.4 bright).
        ``rng``: all per-frame randomness (blur, noise, flicker).  None: a fixed seed.
        ``visibility``: if a dict is given it is filled with {landmark index:
        fraction of the area of its largest (most head-on) label in view that
        is in the frame and not occluded} (0 if no label of it is in view).
        ``backdrop``: a (height, width) uint8 image seen behind the scene
        instead of the room (e.g. :func:`clutter`); None: the room.
        """
        if rng is None:
            rng = np.random.default_rng(0)
        W, H = self.width, self.height
        # per-frame randomness, always drawn in the same order
        rnd = rng.random(4)
        blur = self.blur_sigma[0] + (self.blur_sigma[1] - self.blur_sigma[0]) * rnd[0]
        flicker = 1.0 + 0.04 * (rnd[1] - 0.5)
        oy = int(rnd[2] * self._noise_margin)
        ox = int(rnd[3] * self._noise_margin)
        gain0 = light * flicker * self.exposure
        if backdrop is None:
            img = self._background(yaw, tilt, gain0 * illumination(cam_x, cam_y))
        else:
            if backdrop.shape != (H, W) or backdrop.dtype != np.uint8:
                raise ValueError(f"a backdrop is ({H}, {W}) uint8, not {backdrop.shape} {backdrop.dtype}")
            img = cv2.convertScaleAbs(backdrop, alpha=gain0 * illumination(cam_x, cam_y))

        sc = _scene(landmarks, occluders, cam_x, cam_y, cam_z)
        if sc is not None:
            self._draw_scene(img, sc, cam_x, cam_y, cam_z, yaw, tilt, gain0, visibility)
        elif visibility is not None:
            visibility.clear()

        # optics and sensor
        k = 2 * int(math.ceil(2.5 * blur)) + 1
        img = cv2.GaussianBlur(img, (k, k), blur)
        img = cv2.multiply(img, self._vignette, scale=1.0 / 255.0)
        img = cv2.addWeighted(img, 1.0, self._noise[oy:oy + H, ox:ox + W], 1.0, -128.0)
        return img

    def _to_draw(self, sc, cam_x: float, cam_y: float, cam_z: float, yaw: float, tilt: float):
        """The scene's quads in camera coordinates (K, 4, 3), their pixel
        corners (K, 4, 2), whether each lies wholly in front of the camera,
        and the painter's order (far first) of those to draw."""
        W, H = self.width, self.height
        quads, dist, sub, kind = sc[0], sc[1], sc[2], sc[3]
        f, l, u = self.basis(yaw, tilt)
        R = np.stack([f, l, u])
        C = (quads - np.array([cam_x, cam_y, cam_z])) @ R.T              # (K, 4, 3)
        depth = C[..., 0]
        any_front = (depth >= NEAR).any(axis=1)
        all_front = (depth >= NEAR).all(axis=1)
        z = np.maximum(depth, NEAR)
        uv = np.stack([self.cx - self.fx * C[..., 1] / z, self.cy - self.fx * C[..., 2] / z], axis=-1)   # (K, 4, 2)
        on = any_front & (dist <= MAX_DRAW)
        off = ((uv[..., 0].max(axis=1) < 0) | (uv[..., 0].min(axis=1) > W) | (uv[..., 1].max(axis=1) < 0)
               | (uv[..., 1].min(axis=1) > H)) & all_front
        on &= ~off
        on &= (kind != 2) | all_front              # labels: whole sheet in front of the camera
        order = np.lexsort((sub, -dist))
        return C, uv, all_front, order[on[order]]

    def _draw_scene(self, img, sc, cam_x, cam_y, cam_z, yaw, tilt, gain0, visibility) -> None:
        W, H = self.width, self.height
        _quads, _dist, _sub, kind, refl, owner, codes, _scales = sc
        n_lm = sc.n_landmarks
        C, uv, all_front, order = self._to_draw(sc, cam_x, cam_y, cam_z, yaw, tilt)
        # grey levels: reflectance x light x the arena's lighting where the thing is
        grey = np.minimum(255.0, refl * 255.0 * gain0)
        pts = np.round(np.clip(uv, -4 * W, 5 * W) * 16.0).astype(np.int32)
        ids = np.zeros((H, W), np.uint16) if visibility is not None else None
        label_area: dict[int, list[tuple[int, float]]] = {}
        lid = 0
        kind_l, front_l, grey_l = kind.tolist(), all_front.tolist(), grey.tolist()
        for i in order.tolist():
            kd = kind_l[i]
            if kd == 2:
                white = grey_l[i]
                black = min(255.0, white * (R_INK / R_PAPER))
                self._draw_label(img, int(codes[i]), uv[i], white, black)
                if ids is not None:
                    lid += 1
                    label_area.setdefault(int(owner[i]), []).append((lid, _area(uv[i])))
                    cv2.fillConvexPoly(ids, pts[i], lid, cv2.LINE_8, 4)
                continue
            if front_l[i]:
                p = pts[i]
            else:
                p = self._poly(C[i])
                if p is None:
                    continue
            cv2.fillConvexPoly(img, p, grey_l[i], cv2.LINE_8, 4)
            if ids is not None:
                cv2.fillConvexPoly(ids, p, 65535, cv2.LINE_8, 4)
        if visibility is not None:
            visibility.clear()
            counts = np.bincount(ids.ravel(), minlength=lid + 1)
            for idx in range(n_lm):
                labs = label_area.get(idx)
                if not labs:
                    visibility[idx] = 0.0
                    continue
                j, area = max(labs, key=lambda t: t[1])      # the most head-on side
                visibility[idx] = float(min(1.0, counts[j] / area)) if area > 1.0 else 0.0

    def labels_in_view(self, cam_x: float, cam_y: float, cam_z: float, yaw: float, tilt: float,
                       landmarks: Iterable = (), occluders: Iterable = (), light: float = 1.0,
                       sub: int = 2) -> list[tuple[int, int, float, np.ndarray, np.ndarray, float, float]]:
        """What :meth:`render` would draw of the labels, without drawing a
        pixel of the image: one tuple (landmark index, code, scale, world
        corners (4, 3) TL TR BR BL as seen from the front, pixel corners
        (4, 2), visible fraction, paper grey level) per label side facing
        the camera and wholly in front of it.  The visible fraction is that of
        the sheet's area inside the frame and not hidden by anything nearer,
        in the renderer's painter's order, on a raster ``sub`` times coarser
        than the frame.  The fast sensor mode (``sim/sensor_model.py``)
        reads the labels from these."""
        sc = _scene(landmarks, occluders, cam_x, cam_y, cam_z)
        if sc is None:
            return []
        W, H = self.width, self.height
        quads, _dist, _sub, kind, refl, owner, codes, scales = sc
        C, uv, all_front, order = self._to_draw(sc, cam_x, cam_y, cam_z, yaw, tilt)
        if not (kind[order] == 2).any():
            return []
        # the raster is `sub` times coarser: pixel p of the frame is (p + 0.5) / sub - 0.5 on it
        pts = np.round((np.clip(uv, -4 * W, 5 * W) + 0.5 - 0.5 * sub) * (16.0 / sub)).astype(np.int32)
        ids = np.zeros((-(-H // sub), -(-W // sub)), np.uint16)
        labels: list[int] = []
        kind_l, front_l = kind.tolist(), all_front.tolist()
        for i in order.tolist():
            if kind_l[i] == 2:
                labels.append(i)
                cv2.fillConvexPoly(ids, pts[i], len(labels), cv2.LINE_8, 4)
                continue
            p = pts[i] if front_l[i] else self._poly(C[i], sub)
            if p is not None:
                cv2.fillConvexPoly(ids, p, 65535, cv2.LINE_8, 4)
        counts = np.bincount(ids.ravel(), minlength=len(labels) + 1)
        grey = np.minimum(255.0, refl * 255.0 * light)
        out = []
        for j, i in enumerate(labels, start=1):
            area = _area(uv[i])
            frac = float(min(1.0, counts[j] * sub * sub / area)) if area > 1.0 else 0.0
            out.append((int(owner[i]), int(codes[i]), float(scales[i]), quads[i], uv[i], frac, float(grey[i])))
        return out

    def _draw_label(self, img: np.ndarray, code: int, quv: np.ndarray, white: float, black: float) -> None:
        W, H = self.width, self.height
        x0 = max(0, int(math.floor(quv[:, 0].min())))
        x1 = min(W, int(math.ceil(quv[:, 0].max())) + 1)
        y0 = max(0, int(math.floor(quv[:, 1].min())))
        y1 = min(H, int(math.ceil(quv[:, 1].max())) + 1)
        if x1 <= x0 or y1 <= y0:
            return
        # mip level: about one to two texels per pixel along the sheet's width
        wpx = max(1.0, float(np.hypot(*(quv[1] - quv[0])) + np.hypot(*(quv[2] - quv[3]))) * 0.5)
        level = len(TEX_PPM) - 1
        for i, ppm in enumerate(TEX_PPM):
            if L.SHEET_W_M * ppm <= 2.0 * wpx:
                level = i
                break
        tex = label_texture(code, level)
        th, tw = tex.shape
        src = np.array([[-0.5, -0.5], [tw - 0.5, -0.5], [tw - 0.5, th - 0.5], [-0.5, th - 0.5]], np.float32)
        dst = (quv - np.array([x0, y0])).astype(np.float32)
        M = cv2.getPerspectiveTransform(src, dst)
        lit = cv2.convertScaleAbs(tex, alpha=(white - black) / 255.0, beta=black)
        roi = img[y0:y1, x0:x1].copy()
        cv2.warpPerspective(lit, M, (x1 - x0, y1 - y0), dst=roi, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_TRANSPARENT)
        img[y0:y1, x0:x1] = roi


def _area(q: np.ndarray) -> float:
    """The area of a pixel quad (4, 2)."""
    x, y = q[:, 0], q[:, 1]
    return 0.5 * abs(float(np.dot(x, y[_PREV]) - np.dot(y, x[_PREV])))


_PREV = np.array([3, 0, 1, 2])  # np.roll(., 1) of a quad's four corners


# ------------------------------------------------- a real camera's defects
# What a real camera and room do to a frame, for benches and tests (the
# realistic Vision bench, the software photographs of printed labels).
# Camera.render never calls these: the simulated camera's frames are as above.

def project_points(K: L.CameraIntrinsics, pts, cam_x: float, cam_y: float, cam_z: float, yaw: float,
                   tilt: float) -> tuple[np.ndarray, np.ndarray]:
    """World points (N, 3) to pixels (N, 2) of a pinhole camera ``K`` (any
    focal lengths and principal point) and their depths (N,)."""
    f, l, u = Camera.basis(yaw, tilt)
    d = np.atleast_2d(np.asarray(pts, float)) - np.array([cam_x, cam_y, cam_z])
    c = np.stack([d @ f, d @ l, d @ u], axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.where(c[:, 0] > NEAR, c[:, 0], np.nan)
        uv = np.stack([K.cx - K.fx * c[:, 1] / z, K.cy - K.fy * c[:, 2] / z], axis=-1)
    return uv, c[:, 0]


def sheet_corners(x: float, y: float, z: float, facing: float, width_m: float, height_m: float) -> np.ndarray:
    """World corners (4, 3) TL TR BR BL, as seen from the front, of a vertical
    sheet centred at (x, y, z) whose front faces world yaw ``facing``."""
    nx, ny = math.cos(facing), math.sin(facing)
    tx, ty = ny, -nx                                    # the viewer's left, facing the sheet
    hw, hh = 0.5 * width_m, 0.5 * height_m
    return np.array([[x + hw * tx, y + hw * ty, z + hh], [x - hw * tx, y - hw * ty, z + hh],
                     [x - hw * tx, y - hw * ty, z - hh], [x + hw * tx, y + hw * ty, z - hh]])


def paste_plane(img: np.ndarray, tex: np.ndarray, quad_uv: np.ndarray, gain: float = 1.0, offset: float = 0.0) -> None:
    """Draw the texture ``tex`` (uint8, its corners at ``quad_uv`` TL TR BR BL,
    pixels) into ``img`` in place, grey levels ``gain * tex + offset``; the
    texture is first reduced (area average) to about twice its size in the
    image, as a lens would, so a fine page does not alias."""
    H, W = img.shape
    quv = np.asarray(quad_uv, np.float64)
    if not np.isfinite(quv).all():
        return
    x0, x1 = max(0, int(math.floor(quv[:, 0].min()))), min(W, int(math.ceil(quv[:, 0].max())) + 1)
    y0, y1 = max(0, int(math.floor(quv[:, 1].min()))), min(H, int(math.ceil(quv[:, 1].max())) + 1)
    if x1 <= x0 or y1 <= y0:
        return
    wpx = 0.5 * (np.hypot(*(quv[1] - quv[0])) + np.hypot(*(quv[2] - quv[3])))
    f = min(1.0, 2.0 * max(wpx, 1.0) / tex.shape[1])
    if f < 1.0:
        tex = cv2.resize(tex, (max(2, int(round(tex.shape[1] * f))), max(2, int(round(tex.shape[0] * f)))),
                         interpolation=cv2.INTER_AREA)
    th, tw = tex.shape
    src = np.array([[-0.5, -0.5], [tw - 0.5, -0.5], [tw - 0.5, th - 0.5], [-0.5, th - 0.5]], np.float32)
    M = cv2.getPerspectiveTransform(src, (quv - np.array([x0, y0])).astype(np.float32))
    lit = cv2.convertScaleAbs(tex, alpha=gain, beta=offset)
    roi = img[y0:y1, x0:x1].copy()
    cv2.warpPerspective(lit, M, (x1 - x0, y1 - y0), dst=roi, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_TRANSPARENT)
    img[y0:y1, x0:x1] = roi


def clutter(height: int, width: int, rng: np.random.Generator) -> np.ndarray:
    """A textured, high-contrast background: smooth stains, furniture, posters
    of text, stripe patterns of 2 to 12 stripes (never 5: those would be a
    label's bars), checkerboards and fine noise (uint8)."""
    img = np.full((height, width), float(rng.uniform(60, 200)), np.float32)
    lf = rng.normal(0, 35, (max(2, height // 24), max(2, width // 24))).astype(np.float32)
    img += cv2.resize(lf, (width, height), interpolation=cv2.INTER_CUBIC)
    for _ in range(int(rng.integers(15, 40))):                      # furniture, posters
        w, h = int(rng.integers(10, width // 2)), int(rng.integers(10, height // 2))
        x, y = int(rng.integers(-w // 2, width)), int(rng.integers(-h // 2, height))
        cv2.rectangle(img, (x, y), (x + w, y + h), float(rng.uniform(0, 255)), -1)
    for _ in range(int(rng.integers(3, 10))):                       # stripes: radiators, shelves, blinds
        n = int(rng.choice([2, 3, 4, 6, 7, 8, 10, 12]))
        p = int(rng.integers(2, 18))
        h = int(rng.integers(10, height // 2))
        x, y = int(rng.integers(0, max(1, width - 2 * n * p))), int(rng.integers(0, height - h))
        c = float(rng.uniform(0, 90))
        for k in range(n):
            cv2.rectangle(img, (x + 2 * k * p, y), (x + 2 * k * p + p - 1, y + h), c, -1)
    for _ in range(int(rng.integers(1, 4))):                        # checkerboards, tiles
        s = int(rng.integers(4, 24))
        w, h = int(rng.integers(2, 10)) * s, int(rng.integers(2, 10)) * s
        x, y = int(rng.integers(0, max(1, width - w))), int(rng.integers(0, max(1, height - h)))
        yy, xx = np.mgrid[0:h, 0:w]
        patch = np.where(((yy // s) + (xx // s)) % 2 == 0, 30.0, 220.0).astype(np.float32)
        img[y:y + h, x:x + w] = patch[:min(h, height - y), :min(w, width - x)]
    for _ in range(int(rng.integers(100, 400))):                    # text
        x, y = int(rng.integers(0, width - 8)), int(rng.integers(0, height - 10))
        cv2.rectangle(img, (x, y), (x + int(rng.integers(1, 8)), y + int(rng.integers(2, 10))),
                      float(rng.uniform(0, 255)), -1)
    img += rng.normal(0, 6, img.shape).astype(np.float32)
    return np.clip(img, 0, 255).astype(np.uint8)


_DISTORT_CACHE: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}


def lens_distort(img: np.ndarray, K: L.CameraIntrinsics, D, pad: int = 0) -> np.ndarray:
    """The frame a lens with distortion coefficients ``D`` (OpenCV's k1 k2 p1
    p2 k3) would give of the pinhole frame ``img`` of camera ``K``.  A barrel
    lens sees beyond the pinhole frame's edges: ``img`` may be rendered
    ``pad`` pixels wider on every side (same focal length, see
    :func:`padded_camera`), and the frame (K's size) then shows what lies
    there; with too little pad the edge pixels are repeated, which no real
    lens does (bars and squares smeared along the rows)."""
    H, W = K.height, K.width
    if img.shape != (H + 2 * pad, W + 2 * pad):
        raise ValueError(f"a {img.shape[1]}x{img.shape[0]} frame for a {W}x{H} camera padded by {pad}")
    Dv = np.asarray(D, np.float64).ravel()
    key = (H, W, K.fx, K.fy, K.cx, K.cy, tuple(Dv), pad)
    maps = _DISTORT_CACHE.get(key)
    if maps is None:
        Km = np.array([[K.fx, 0, K.cx], [0, K.fy, K.cy], [0, 0, 1.0]])
        vv, uu = np.mgrid[0:H, 0:W].astype(np.float64)
        pts = np.stack([uu.ravel(), vv.ravel()], -1).reshape(-1, 1, 2)
        und = cv2.undistortPoints(pts, Km, Dv, R=None, P=Km,
                                  criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-6))
        und = und.reshape(H, W, 2).astype(np.float32) + np.float32(pad)
        if len(_DISTORT_CACHE) > 16:
            _DISTORT_CACHE.clear()
        maps = _DISTORT_CACHE[key] = (und[..., 0].copy(), und[..., 1].copy())
    return cv2.remap(img, maps[0], maps[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def padded_camera(cam: "Camera", pad: int) -> "Camera":
    """A camera like ``cam`` (same focal length, same centre of view) whose
    frame is ``pad`` pixels wider on every side: what a lens with barrel
    distortion sees beyond ``cam``'s pinhole frame (:func:`lens_distort`).
    The same room (``world_seed``), drawn at the wider size; its vignette
    falls off over the wider frame, so it darkens the corners of ``cam``'s
    part a little less (217 against 209 grey levels of 255 at the corner)."""
    K = cam.intrinsics
    hfov = math.degrees(2.0 * math.atan((0.5 * K.width + pad) / K.fx))
    return Camera(K.width + 2 * pad, K.height + 2 * pad, hfov, world_seed=cam.world_seed,
                  noise_sigma=cam.noise_sigma, blur_sigma=cam.blur_sigma, exposure=cam.exposure)


def motion_blur(img: np.ndarray, length_px: float, angle_deg: float = 0.0) -> np.ndarray:
    """Blur along a line ``length_px`` long at ``angle_deg`` (0: horizontal, a panning camera)."""
    if length_px <= 1.0:
        return img
    n = int(math.ceil(length_px)) | 1
    k = np.zeros((n, n), np.float32)
    c = n // 2
    a = math.radians(angle_deg)
    for t in np.linspace(-0.5 * (length_px - 1), 0.5 * (length_px - 1), 4 * n):
        k[int(round(c - t * math.sin(a))), int(round(c + t * math.cos(a)))] += 1.0
    return cv2.filter2D(img, -1, k / k.sum(), borderType=cv2.BORDER_REPLICATE)


def defocus(img: np.ndarray, sigma_px: float) -> np.ndarray:
    """Out-of-focus blur (Gaussian, ``sigma_px``)."""
    if sigma_px <= 0.05:
        return img
    return cv2.GaussianBlur(img, (0, 0), sigma_px)


def sensor_noise(img: np.ndarray, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """Gaussian sensor noise of ``sigma`` grey levels."""
    if sigma <= 0:
        return img
    return np.clip(img.astype(np.float32) + rng.normal(0.0, sigma, img.shape).astype(np.float32), 0, 255).astype(np.uint8)


def jpeg(img: np.ndarray, quality: int) -> np.ndarray:
    """The frame after JPEG compression at ``quality`` (1-100)."""
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE)


def uneven_light(img: np.ndarray, start: float, end: float, angle_deg: float = 0.0) -> np.ndarray:
    """Light falling linearly from ``start`` to ``end`` (gains) across the image along ``angle_deg``."""
    H, W = img.shape
    a = math.radians(angle_deg)
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
    t = ((xx - 0.5 * W) * math.cos(a) + (yy - 0.5 * H) * math.sin(a))
    span = 0.5 * (abs(W * math.cos(a)) + abs(H * math.sin(a)))
    g = start + (end - start) * np.clip(0.5 + 0.5 * t / max(span, 1.0), 0, 1)
    return np.clip(img.astype(np.float32) * g, 0, 255).astype(np.uint8)


def glare(img: np.ndarray, u: float, v: float, radius_px: float, strength: float) -> np.ndarray:
    """A specular highlight: a Gaussian spot at (u, v) adding up to ``strength`` grey levels (saturating)."""
    H, W = img.shape
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
    spot = strength * np.exp(-((xx - u) ** 2 + (yy - v) ** 2) / (2.0 * radius_px ** 2))
    return np.clip(img.astype(np.float32) + spot, 0, 255).astype(np.uint8)


def photograph(tex: np.ndarray, width_m: float, height_m: float, centre: tuple[float, float, float], facing: float,
               cam: tuple[float, float, float, float, float], K: L.CameraIntrinsics,
               backdrop: np.ndarray | None = None, paper: float = 215.0, ink: float = 20.0) -> np.ndarray:
    """A software photograph of a flat printed page: the image ``tex`` (255
    paper, 0 ink; e.g. a rasterised PDF page) of a ``width_m`` x ``height_m``
    sheet hung vertically at ``centre`` facing world yaw ``facing``, seen by
    camera ``K`` at ``cam`` = (x, y, z, yaw of the optical axis, tilt), over
    ``backdrop`` (default mid grey); paper and ink at the grey levels given."""
    img = (np.full((K.height, K.width), 128, np.uint8) if backdrop is None else backdrop.copy())
    uv, depth = project_points(K, sheet_corners(*centre, facing, width_m, height_m), *cam)
    if (depth > NEAR).all():
        paste_plane(img, tex, uv, gain=(paper - ink) / 255.0, offset=ink)
    return img


class DegradedCamera(Camera):
    """The simulated camera seen through a real camera's defects, for
    navigation experiments: every frame is rendered as :class:`Camera`
    renders it, then passed through a lens with distortion ``lens`` and
    undistorted again with its calibration (to the same pinhole, so the
    frame's header stays true), random motion blur up to ``motion_px``,
    defocus up to ``defocus_px``, noise up to ``noise`` grey levels, a light
    gradient falling to ``dim`` and JPEG at ``jpeg_q`` to 95.  Its own
    generator (``seed``) draws the defects, so the clean part of every
    frame is the simulated camera's exactly."""

    def __init__(self, *args, seed: int = 0, lens=(-0.25, 0.07, 0.0004, -0.0003, -0.01), motion_px: float = 7.0,
                 defocus_px: float = 2.0, noise: float = 12.0, dim: float = 0.35, jpeg_q: int = 30, **kw) -> None:
        super().__init__(*args, **kw)
        self.lens, self.motion_px, self.defocus_px, self.noise = lens, motion_px, defocus_px, noise
        self.dim, self.jpeg_q = dim, jpeg_q
        self._drng = np.random.default_rng([seed, 17])
        K = self.intrinsics
        Km = np.array([[K.fx, 0, K.cx], [0, K.fy, K.cy], [0, 0, 1.0]])
        self._undistort = cv2.initUndistortRectifyMap(Km, np.asarray(lens, float), None, Km, (K.width, K.height),
                                                      cv2.CV_16SC2)

    def render(self, *args, **kw) -> np.ndarray:
        img = super().render(*args, **kw)
        if kw.get("visibility") is not None:
            return img
        g = self._drng
        img = lens_distort(img, self.intrinsics, self.lens)
        img = motion_blur(img, float(g.uniform(0, self.motion_px)), float(g.uniform(-20, 20)))
        img = defocus(img, float(g.uniform(0, self.defocus_px)))
        img = uneven_light(img, float(g.uniform(1.0, 1.3)), float(g.uniform(self.dim, 0.8)), float(g.uniform(0, 360)))
        img = sensor_noise(img, float(g.uniform(2, self.noise)), g)
        img = jpeg(img, int(g.integers(self.jpeg_q, 96)))
        return cv2.remap(img, *self._undistort, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
