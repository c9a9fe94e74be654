"""Printable labels (qnav labels): the PDF's geometry measured on the rendered
page, tiles that assemble into the scale-2 sheet, and every code read back by
Vision from a software photograph of the printed page."""
from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import cv2
import numpy as np
import pytest

from schemas import label as L
from services.runtime.errors import QnavError
from services.tools import labels as T
from services.vision import detector as D
from sim.camera import clutter, defocus, motion_blur, photograph, sensor_noise

pdfium = pytest.importorskip("pypdfium2")


def render(path: str, page: int, px_per_mm: float) -> np.ndarray:
    """A PDF page as grey levels, ``px_per_mm`` pixels a millimetre."""
    doc = pdfium.PdfDocument(path)
    try:
        img = doc[page].render(scale=px_per_mm * 25.4 / 72.0, grayscale=True).to_numpy()
    finally:
        doc.close()
    return img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)


def crossings(profile: np.ndarray, level: float = 127.5) -> np.ndarray:
    """Sub-pixel positions (pixel centres at i + 0.5: the page's edge is 0) where a profile crosses ``level``."""
    p = profile.astype(np.float64)
    i = np.nonzero((p[:-1] - level) * (p[1:] - level) < 0)[0]
    return i + 0.5 + (level - p[i]) / (p[i + 1] - p[i])


def measure(img: np.ndarray, ppmm: float, x0_mm: float, y0_mm: float, scale: float) -> dict:
    """Bar widths and gaps, bar heights and the first bar's place (mm) on an
    image of a sheet whose top-left corner is at (x0_mm, y0_mm)."""
    k = 1000.0 * scale
    y_mid = int(round((y0_mm + L.SHEET_H_M * 0.5 * k) * ppmm))
    xs = crossings(img[y_mid]) / ppmm
    bars = xs[:10]
    x_bar = int(round((x0_mm + (L.QUIET_LEFT_M + 0.5 * L.MODULE_M) * k) * ppmm))
    ys = crossings(img[:, x_bar]) / ppmm
    code_x = int(round((x0_mm + 0.5 * (L.CODE_X0_M + L.CODE_X1_M) * k) * ppmm))
    return {"widths": bars[1::2] - bars[0::2], "gaps": bars[2::2] - bars[1:-1:2],
            "first_bar": bars[0] - x0_mm, "bar_height": ys[1] - ys[0], "bar_top": ys[0] - y0_mm,
            "code_edges": crossings(img[:, code_x]) / ppmm - y0_mm}


@pytest.mark.parametrize("paper", ["a4", "letter"])
def test_a_scale_1_label_is_printed_at_its_true_size(tmp_path, paper):
    pdf = str(tmp_path / "l.pdf")
    assert T.write_pdf([21], 1.0, paper, pdf) == 2                # the label and the notes page
    ppmm = 400 / 25.4
    img = render(pdf, 0, ppmm)
    pw, ph = T.PAPERS[paper][1], T.PAPERS[paper][0]            # landscape
    assert abs(img.shape[0] - ph * ppmm) <= 1 and abs(img.shape[1] - pw * ppmm) <= 1
    x0, y0 = 0.5 * (pw - 297.0), 0.5 * (ph - 210.0)
    m = measure(img, ppmm, x0, y0, 1.0)
    assert np.abs(m["widths"] - 20.0).max() < 0.2, m["widths"]
    assert np.abs(m["gaps"] - 20.0).max() < 0.2, m["gaps"]
    assert m["first_bar"] == pytest.approx(40.0, abs=0.2)
    assert m["bar_height"] == pytest.approx(160.0, abs=0.2)
    assert m["bar_top"] == pytest.approx(25.0, abs=0.2)
    # code 21 = 10101: black, white, black, white, black squares of 32 mm
    assert np.allclose(m["code_edges"], [25, 57, 89, 121, 153, 185], atol=0.2), m["code_edges"]


def test_a_scale_2_label_is_tiled_and_the_tiles_assemble_into_the_true_sheet(tmp_path):
    pdf = str(tmp_path / "l2.pdf")
    pages = T.layout(9, 2.0, "a4")
    assert T.write_pdf([9], 2.0, "a4", pdf) == len(pages) + 1
    w, h, nc, nr = T.tile_grid(594.0, 420.0, "a4")
    assert nc * nr == len(pages) == 8
    ppmm = 8.0
    tw, th = 594.0 / nc, 420.0 / nr
    sheet = np.full((round(420 * ppmm), round(594 * ppmm)), 255, np.uint8)
    for r in range(nr):
        for c in range(nc):
            img = render(pdf, r * nc + c, ppmm)
            ox, oy = 0.5 * (w - tw), 0.5 * (h - th)       # the tile's crop window on its page
            crop = img[round(oy * ppmm):round((oy + th) * ppmm), round(ox * ppmm):round((ox + tw) * ppmm)]
            sheet[round(r * th * ppmm):round(r * th * ppmm) + crop.shape[0],
                  round(c * tw * ppmm):round(c * tw * ppmm) + crop.shape[1]] = crop
    m = measure(sheet, ppmm, 0.0, 0.0, 2.0)
    assert np.abs(m["widths"] - 40.0).max() < 0.2, m["widths"]
    assert np.abs(m["gaps"] - 40.0).max() < 0.2, m["gaps"]
    assert m["bar_height"] == pytest.approx(320.0, abs=0.3)
    # the assembled sheet, photographed from 5 m, is read as code 9 at that distance
    K = L.CameraIntrinsics()
    ph = photograph(sheet, 0.594, 0.420, (0.0, 0.0, 0.6), math.pi, (-5.0, 0.3, 0.4, -0.06, 0.04), K,
                    clutter(480, 640, np.random.default_rng(4)))
    s = D.sightings(D.detect(ph), K, 0.0, 0.04, lambda c: 2.0, D.RangeParams(to_box_centre=False))
    assert [x.code for x in s] == [9]
    assert s[0].range_m == pytest.approx(5.0, rel=0.02)


def test_every_code_printed_is_read_back_from_a_software_photograph(tmp_path):
    """All 30 codes on one PDF, each page rasterised, hung on a wall and
    photographed from 1 to 3 m, up to 40 degrees off its normal, over a
    cluttered background with motion blur, defocus and sensor noise."""
    pdf = str(tmp_path / "all.pdf")
    codes = T.parse_codes("all")
    T.write_pdf(codes, 1.0, "a4", pdf)
    K = L.CameraIntrinsics()
    rng = np.random.default_rng(17)
    doc = pdfium.PdfDocument(pdf)
    try:
        for i, code in enumerate(codes):
            page = doc[i].render(scale=4.0 * 25.4 / 72.0, grayscale=True).to_numpy()
            d = rng.uniform(1.0, 3.0)
            off = math.radians(rng.uniform(-40, 40))
            cx, cy = -d * math.cos(off), -d * math.sin(off)
            yaw = math.atan2(-cy, -cx) + math.radians(rng.uniform(-12, 12))
            tilt = math.atan2(0.3 - 0.4, d)
            img = photograph(page, 0.297, 0.210, (0.0, 0.0, 0.3), math.pi, (cx, cy, 0.4, yaw, tilt), K,
                             clutter(480, 640, rng))
            img = sensor_noise(defocus(motion_blur(img, 3.0), 0.9), 5.0, rng)
            s = D.sightings(D.detect(img), K, 0.0, tilt, rp=D.RangeParams(to_box_centre=False))
            assert [x.code for x in s] == [code], (code, d)
            assert s[0].range_m == pytest.approx(d, rel=0.02)
    finally:
        doc.close()


def test_svg_is_the_sheet_at_true_size_with_the_standard_s_rectangles():
    root = ET.fromstring(T.svg(21, 2.0))
    ns = "{http://www.w3.org/2000/svg}"
    m = T.MARK_GAP_MM + T.MARK_MM + 2.0
    assert root.get("width") == f"{594 + 2 * m:.3f}mm" and root.get("height") == f"{420 + 2 * m:.3f}mm"
    black = sorted((float(r.get("x")) - m, float(r.get("y")) - m, float(r.get("width")), float(r.get("height")))
                   for r in root.iter(f"{ns}rect") if r.get("fill") == "#000000")
    want = sorted((x0 * 2000, y0 * 2000, (x1 - x0) * 2000, (y1 - y0) * 2000) for x0, y0, x1, y1 in L.black_rects(21))
    assert np.allclose(black, want, atol=1e-3)
    assert len(list(root.iter(f"{ns}line"))) == 8                 # two cut marks a corner
    assert any("21" in (t.text or "") for t in root.iter(f"{ns}text"))


def test_codes_and_options_are_checked():
    assert T.parse_codes("3,7,12-14,7") == [3, 7, 12, 13, 14]
    assert T.parse_codes("all") == list(range(1, 31))
    for bad in ("0", "31", "5-2", "x", "", "1-40"):
        with pytest.raises(QnavError):
            T.parse_codes(bad)
    assert T.svg_paths("out/l.svg", [4]) == ["out/l.svg"]
    assert T.svg_paths("out/l.svg", [4, 12]) == ["out/l_04.svg", "out/l_12.svg"]


def test_the_cli_writes_the_pdf_and_refuses_a_bad_scale(tmp_path, capsys):
    from services.cli import main

    out = tmp_path / "labels.pdf"
    assert main(["labels", "1-3", "--paper", "letter", "--out", str(out)]) == 0
    assert out.stat().st_size > 1000 and len(pdfium.PdfDocument(str(out))) == 4
    assert main(["labels", "1", "--scale", "3", "--out", str(out)]) == 2
    assert "--scale 3" in capsys.readouterr().err
    assert main(["labels", "4,5", "--svg", "--out", str(tmp_path / "s.svg")]) == 0
    assert (tmp_path / "s_04.svg").exists() and (tmp_path / "s_05.svg").exists()
