"""The label standard and the simulated camera."""
import math

import numpy as np
import pytest

from schemas import label as L
from sim.camera import Camera, Landmark, Wall, box_walls, label_texture


@pytest.fixture(scope="module")
def cam():
    return Camera()


# ------------------------------------------------------------ label standard
def test_label_layout_adds_up():
    assert L.QUIET_LEFT_M + 9 * L.MODULE_M + L.CODE_GAP_M + L.CODE_SQUARE_M + L.QUIET_RIGHT_M == pytest.approx(L.SHEET_W_M)
    assert L.QUIET_Y_M * 2 + L.BAR_HEIGHT_M == pytest.approx(L.SHEET_H_M)
    assert L.BAR_HEIGHT_M == pytest.approx(5 * L.CODE_SQUARE_M)
    assert L.SHEET_W_M <= L.BOX_SIDE_M


def test_code_bits_msb_on_top():
    assert L.code_bits(21) == (1, 0, 1, 0, 1)
    assert L.code_bits(16) == (1, 0, 0, 0, 0)
    assert L.code_bits(1) == (0, 0, 0, 0, 1)
    for c in range(32):
        assert L.bits_to_code(L.code_bits(c)) == c
    with pytest.raises(ValueError):
        L.code_bits(32)


def test_valid_codes_are_1_to_30():
    assert [c for c in range(-2, 40) if L.valid_code(c)] == list(range(1, 31))


def test_texture_has_the_layout():
    t = label_texture(16, 1)                      # 2000 texels per metre
    ppm = 2000.0
    row = t[int((L.BARS_Y0_M + 0.5 * L.CODE_SQUARE_M) * ppm)]   # through the top code square
    for i in range(5):
        assert row[int((L.QUIET_LEFT_M + (2 * i + 0.5) * L.MODULE_M) * ppm)] == 0        # bar
        if i < 4:
            assert row[int((L.QUIET_LEFT_M + (2 * i + 1.5) * L.MODULE_M) * ppm)] == 255  # gap
    xc = int((L.CODE_X0_M + L.CODE_X1_M) / 2 * ppm)
    assert row[xc] == 0                           # MSB black, at the top
    low = t[int((L.BARS_Y1_M - 0.5 * L.CODE_SQUARE_M) * ppm)]
    assert low[xc] == 255                         # LSB white
    assert t[2, :].min() == 255 and t[:, 2].min() == 255   # quiet margins


# ------------------------------------------------------------------- camera
def test_intrinsics():
    K = L.CameraIntrinsics()
    assert K.fx == pytest.approx(320 / math.tan(math.radians(22.5)))
    assert K.vfov_deg == pytest.approx(34.5, abs=0.1)


def test_render_is_deterministic_for_a_seed(cam):
    lms = [Landmark(21, 2.0, 0.0), Landmark(9, 3.0, 1.0, yaw=0.4)]
    occ = [Wall(1.5, -1.0, 1.5, -0.3, 0.5)]
    a = cam.render(0, 0, 0.4, 0.0, 0.0, lms, occ, np.random.default_rng(5), light=0.8)
    b = cam.render(0, 0, 0.4, 0.0, 0.0, lms, occ, np.random.default_rng(5), light=0.8)
    c = cam.render(0, 0, 0.4, 0.0, 0.0, lms, occ, np.random.default_rng(6), light=0.8)
    assert a.shape == (480, 640) and a.dtype == np.uint8
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)
    # a fresh camera with the same world seed renders the same frame
    d = Camera().render(0, 0, 0.4, 0.0, 0.0, lms, occ, np.random.default_rng(5), light=0.8)
    assert np.array_equal(a, d)


def test_projection_left_is_left_and_up_is_up(cam):
    uv, d = cam.project([[2.0, 0.5, 0.4], [2.0, 0.0, 0.6], [-1.0, 0.0, 0.4]], 0, 0, 0.4, 0.0, 0.0)
    assert uv[0, 0] < cam.cx and uv[0, 1] == pytest.approx(cam.cy)
    assert uv[1, 1] < cam.cy and uv[1, 0] == pytest.approx(cam.cx)
    assert np.isnan(uv[2]).all() and d[2] < 0
    # tilting up moves a level point down the image
    uv2, _ = cam.project([[2.0, 0.0, 0.4]], 0, 0, 0.4, 0.0, 0.2)
    assert uv2[0, 1] == pytest.approx(cam.cy + cam.fx * math.tan(0.2))


def test_label_drawn_where_projected(cam):
    lm = Landmark(21, 2.0, 0.0, yaw=math.pi)      # a side faces the camera head-on
    img = cam.render(0, 0, 0.4, 0.0, 0.0, [lm], [], np.random.default_rng(0))
    face_x = 2.0 - 0.15
    # bar 1 centre and first gap centre on the label's centre row; the viewer's left is +y
    y_bar = L.SHEET_W_M / 2 - (L.QUIET_LEFT_M + 0.5 * L.MODULE_M)
    y_gap = y_bar - L.MODULE_M
    uv, _ = cam.project([[face_x, y_bar, 0.30], [face_x, y_gap, 0.30]], 0, 0, 0.4, 0.0, 0.0)
    (ub, vb), (ug, vg) = np.rint(uv).astype(int)
    assert img[vb, ub] < 60 and img[vg, ug] > 150


def test_back_and_behind_are_not_drawn(cam):
    rng = lambda: np.random.default_rng(3)
    empty = cam.render(0, 0, 0.4, 0.0, 0.0, [], [], rng())
    behind = cam.render(0, 0, 0.4, 0.0, 0.0, [Landmark(5, -2.0, 0.0)], [Wall(-1, -1, -1, 1, 1.0)], rng())
    assert np.array_equal(empty, behind)
    vis = {}
    cam.render(0, 0, 0.4, 0.0, 0.0, [Landmark(5, -2.0, 0.0)], [], rng(), visibility=vis)
    assert vis == {0: 0.0}


def test_occluder_hides_the_label(cam):
    lm = [Landmark(21, 3.0, 0.0)]
    vis = {}
    cam.render(0, 0, 0.4, 0.0, 0.0, lm, [], None, visibility=vis)
    assert vis[0] > 0.99
    wall = [Wall(1.5, -0.5, 1.5, 0.5, 0.6)]
    img = cam.render(0, 0, 0.4, 0.0, 0.0, lm, wall, None, visibility=vis)
    assert vis[0] == 0.0
    # the wall is plain grey where the label would be
    uv, _ = cam.project([[2.85, 0.0, 0.3]], 0, 0, 0.4, 0.0, 0.0)
    u, v = np.rint(uv[0]).astype(int)
    patch = img[v - 10:v + 10, u - 25:u + 25].astype(float)
    assert patch.std() < 8
    # a low wall does not hide a label above it
    cam.render(0, 0, 0.4, 0.0, 0.0, lm, [Wall(1.5, -0.5, 1.5, 0.5, 0.1)], None, visibility=vis)
    assert vis[0] > 0.99
    # a box half in the way hides part of it
    cam.render(0, 0, 0.4, 0.0, 0.0, lm, box_walls(2.0, 0.15, 0.2, 0.2, 0.6), None, visibility=vis)
    assert 0.05 < vis[0] < 0.95


def test_light_changes_brightness(cam):
    lm = [Landmark(21, 2.0, 0.0)]
    dim = cam.render(0, 0, 0.4, 0.0, 0.0, lm, [], np.random.default_rng(1), light=0.4)
    bright = cam.render(0, 0, 0.4, 0.0, 0.0, lm, [], np.random.default_rng(1), light=1.2)
    assert dim.mean() < 0.6 * bright.mean()
