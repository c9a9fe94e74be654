"""``qnav labels``: printable landmark labels at their true size (PDF, SVG).

The label is the standard of ``schemas/label.py``: a 297 x 210 mm sheet
(times the scale) with five bars and the five-square code column.  The
drawing is one list of primitives in millimetres (:func:`label_items`), which
two back ends draw: the PDF (``fpdf2``, page units in mm) and the SVG (user
units in mm, ``width="594mm"``), so both have the same geometry.

Pages (``--paper a4|letter``):

* a scale-1 label on A4 is the page itself (landscape: the sheet *is* an A4
  sheet); on Letter (279.4 x 215.9 mm) it is centred, its quiet zones
  trimmed by 8.8 mm each side by the paper's width (31 mm of white remain
  left of the first bar and 16 mm right of the code column, more than the
  30 and 12.5 mm Vision looks at), with cut marks for the height;
* a label larger than the paper (scale 2: 594 x 420 mm, an A2 sheet) is
  tiled over as few pages as fit (landscape or portrait), each tile with
  crop marks and 3 mm of bleed, its row and column, and which edge goes to
  which neighbour: trim on the marks and butt the tiles together.

Every label carries its code in human-readable text in its bottom-left
corner (where Vision never looks), and the document ends with a page of
mounting notes (the label centre's height, which side faces where, a 100 mm
ruler to check the print's scale).  ``--svg`` writes one SVG per label,
the whole sheet at true size with crop marks outside it, for print shops.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import Iterable, Sequence

from schemas import label as L
from services.runtime.errors import QnavError

PAPERS = {"a4": (210.0, 297.0), "letter": (215.9, 279.4)}     # portrait (w, h), mm
TILE_MARGIN_MM = 12.0       # white round a tile: the crop marks and its legend
BLEED_MM = 3.0              # ink drawn past a tile's crop line, so a slightly wide cut shows no white
MAX_TRIM_MM = 10.0          # a label may be trimmed this much (times scale) each side to fit one page
MARK_MM = 6.0               # length of a cut mark
MARK_GAP_MM = 1.5           # gap between a cut mark and the cut line
CORNER_TEXT_MM = 3.2        # height of the corner text


@dataclass(frozen=True)
class Rect:
    x0: float
    y0: float
    x1: float
    y1: float
    grey: float = 0.0          # 0 black .. 1 white


@dataclass(frozen=True)
class Line:
    x0: float
    y0: float
    x1: float
    y1: float
    width: float = 0.2


@dataclass(frozen=True)
class Text:
    x: float                   # left of the text's baseline
    y: float
    size: float                # cap height, mm (about 0.7 of the font size)
    text: str
    grey: float = 0.0


def parse_codes(text: str) -> list[int]:
    """``"3,7,12-15"`` or ``"all"`` -> the codes, in order, each once; QnavError when one is not printable."""
    if text.strip().lower() == "all":
        return list(range(L.MIN_CODE, L.MAX_CODE + 1))
    out: list[int] = []
    for part in text.split(","):
        part = part.strip()
        lo, sep, hi = part.partition("-")
        try:
            a = int(lo)
            b = int(hi) if sep else a
        except ValueError:
            raise QnavError(f"codes {text!r}: expected e.g. 3,7,12-15 or all") from None
        if a > b:
            raise QnavError(f"codes {part!r}: a range runs from low to high")
        for c in range(a, b + 1):
            if not L.valid_code(c):
                raise QnavError(f"code {c}: the printed codes are {L.MIN_CODE} to {L.MAX_CODE} "
                                f"(0 and 31 are all white and all black)")
            if c not in out:
                out.append(c)
    if not out:
        raise QnavError("no codes given")
    return out


def label_items(code: int, scale: float) -> list:
    """The label's drawing in mm, origin at the sheet's top-left corner, y down."""
    k = 1000.0 * scale
    items: list = [Rect(x0 * k, y0 * k, x1 * k, y1 * k) for x0, y0, x1, y1 in L.black_rects(code)]
    # human-readable code in the bottom-left corner: left of the quiet zone Vision reads, below the bars
    h = CORNER_TEXT_MM * scale
    x = 4.0 * scale
    y_base = (L.SHEET_H_M - 0.5 * L.QUIET_Y_M) * k + 0.5 * h
    items.append(Text(x, y_base - 1.8 * h, 2.0 * h, f"{code}", 0.35))
    items.append(Text(x, y_base + 0.2 * h, 0.5 * h, f"qnav label {code} = {''.join(map(str, L.code_bits(code)))}"
                                                    f", scale {scale:g}", 0.45))
    return items


def _crop_marks(x0: float, y0: float, x1: float, y1: float, room: tuple[float, float, float, float]) -> list[Line]:
    """Corner cut marks for the rectangle (x0, y0)-(x1, y1), drawn outside it,
    each side only where ``room`` (space left, top, right, bottom, mm) allows."""
    out = []
    L_, T_, R_, B_ = room
    for x, sx in ((x0, -1), (x1, 1)):
        for y, sy in ((y0, -1), (y1, 1)):
            side_room = R_ if sx > 0 else L_
            if side_room >= MARK_GAP_MM + 2.0:          # horizontal tick beside the corner, on the cut line y
                ln = min(MARK_MM, side_room - MARK_GAP_MM)
                out.append(Line(x + sx * MARK_GAP_MM, y, x + sx * (MARK_GAP_MM + ln), y))
            up_room = B_ if sy > 0 else T_
            if up_room >= MARK_GAP_MM + 2.0:            # vertical tick above/below, on the cut line x
                ln = min(MARK_MM, up_room - MARK_GAP_MM)
                out.append(Line(x, y + sy * MARK_GAP_MM, x, y + sy * (MARK_GAP_MM + ln)))
    return out


@dataclass(frozen=True)
class Page:
    """One printed page: its size, the label window drawn on it and the items (page mm)."""

    width: float
    height: float
    items: tuple
    clip: tuple[float, float, float, float] | None = None    # the label's ink is clipped to this


def _shift(items: Iterable, dx: float, dy: float) -> list:
    out = []
    for it in items:
        if isinstance(it, Rect):
            out.append(Rect(it.x0 + dx, it.y0 + dy, it.x1 + dx, it.y1 + dy, it.grey))
        elif isinstance(it, Line):
            out.append(Line(it.x0 + dx, it.y0 + dy, it.x1 + dx, it.y1 + dy, it.width))
        else:
            out.append(Text(it.x + dx, it.y + dy, it.size, it.text, it.grey))
    return out


def tile_grid(sheet_w: float, sheet_h: float, paper: str) -> tuple[float, float, int, int] | None:
    """(page w, page h, columns, rows) of the fewest tiles of a sheet too big
    for one page; None when the sheet fits one page (trimming at most
    ``MAX_TRIM_MM`` x its scale off each side)."""
    pw, ph = PAPERS[paper]
    best = None
    for w, h in ((ph, pw), (pw, ph)):               # landscape first
        uw, uh = w - 2 * TILE_MARGIN_MM, h - 2 * TILE_MARGIN_MM
        nc, nr = math.ceil(sheet_w / uw - 1e-9), math.ceil(sheet_h / uh - 1e-9)
        if best is None or nc * nr < best[2] * best[3]:
            best = (w, h, nc, nr)
    return best


def _one_page(scale: float, paper: str) -> tuple[float, float] | None:
    """The page (w, h) that holds the whole label, trimming at most
    ``MAX_TRIM_MM`` x scale off each side; None when it must be tiled."""
    sw, sh = L.SHEET_W_M * 1000.0 * scale, L.SHEET_H_M * 1000.0 * scale
    pw, ph = PAPERS[paper]
    trim = MAX_TRIM_MM * scale
    for w, h in ((ph, pw), (pw, ph)):
        if sw - 2 * trim <= w + 1e-9 and sh - 2 * trim <= h + 1e-9:
            return w, h
    return None


def layout(code: int, scale: float, paper: str) -> list[Page]:
    """The pages of one label."""
    if paper not in PAPERS:
        raise QnavError(f"--paper {paper!r}: one of {', '.join(PAPERS)}")
    sw, sh = L.SHEET_W_M * 1000.0 * scale, L.SHEET_H_M * 1000.0 * scale
    items = label_items(code, scale)
    one = _one_page(scale, paper)
    if one is not None:
        w, h = one
        dx, dy = 0.5 * (w - sw), 0.5 * (h - sh)
        marks = _crop_marks(dx, dy, dx + sw, dy + sh, (dx, dy, dx, dy))
        clip = (max(0.0, dx), max(0.0, dy), min(w, dx + sw), min(h, dy + sh))
        return [Page(w, h, tuple(_shift(items, dx, dy) + marks), clip)]
    w, h, nc, nr = tile_grid(sw, sh, paper)
    tw, th = sw / nc, sh / nr
    pages = []
    for r in range(nr):
        for c in range(nc):
            ox, oy = 0.5 * (w - tw), 0.5 * (h - th)          # the tile's crop window on the page
            dx, dy = ox - c * tw, oy - r * th
            b = BLEED_MM
            clip = (ox - (b if c > 0 else 0.0), oy - (b if r > 0 else 0.0),
                    ox + tw + (b if c < nc - 1 else 0.0), oy + th + (b if r < nr - 1 else 0.0))
            room = (ox - (b if c > 0 else 0.0), oy - (b if r > 0 else 0.0),
                    w - clip[2], h - clip[3])
            marks = _crop_marks(ox, oy, ox + tw, oy + th, room)
            n = r * nc + c + 1
            joins = []
            if c > 0:
                joins.append(f"left edge to tile {n - 1}")
            if c < nc - 1:
                joins.append(f"right edge to tile {n + 1}")
            if r > 0:
                joins.append(f"top edge to tile {n - nc}")
            if r < nr - 1:
                joins.append(f"bottom edge to tile {n + nc}")
            y_leg = oy - MARK_GAP_MM - MARK_MM - 1.5
            legend = [Text(ox, y_leg - 4.0, 2.4, f"label {code}, scale {scale:g}: tile {n} of {nc * nr} "
                                                 f"(row {r + 1}, column {c + 1}); trim on the marks", 0.3),
                      Text(ox, y_leg, 2.4, "butt the " + ", ".join(joins), 0.3)]
            pages.append(Page(w, h, tuple(_shift(items, dx, dy) + marks + legend), clip))
    return pages


def notes(codes: Sequence[int], scale: float, paper: str) -> list[str]:
    """The mounting notes, one paragraph a string."""
    k = 1000.0 * scale
    z = L.label_centre_z(scale)
    tiles = tile_grid(L.SHEET_W_M * k, L.SHEET_H_M * k, paper)
    one_page = _one_page(scale, paper) is not None
    out = [
        f"qnav landmark labels, scale {scale:g}: codes {', '.join(map(str, codes))}.",
        "Print at 100 % (actual size, no 'fit to page'), black on matte white paper. Check the print: the ruler "
        f"below must measure 100 mm, each bar {L.MODULE_M * k:.0f} mm wide and {L.BAR_HEIGHT_M * k:.0f} mm tall, "
        f"each code square {L.CODE_SQUARE_M * k:.0f} mm. Vision's distances come from the bars' height: a print "
        "1 % too small reads 1 % too far.",
        f"The landmark is a box {L.BOX_SIDE_M * k:.0f} x {L.BOX_SIDE_M * k:.0f} mm wide and {L.BOX_HEIGHT_M * k:.0f} "
        f"mm tall, standing on the floor. Stick the same label on each of its four vertical sides, facing out, flat "
        f"(a curled sheet changes the bars' widths), centred on the side, the bars vertical, with the bars on the "
        f"left and the code column on the right as you face the side (the code's most significant square at the "
        f"top), the label's centre {z:.2f} m above the floor.",
        f"The robot's camera is {L.CAMERA_HEIGHT:.2f} m above the floor; Vision reports a scale-1 label within "
        f"3 m and a scale-2 one within 8 m. Tell Vision the scale of each landmark printed at scale 2 "
        f"(label_scales, e.g. {{'{codes[0]}': 2.0}}).",
        "Keep the white margins: Vision needs 30 mm (times the scale) of white left of the first bar, 12.5 mm right "
        "of the code column and 12.5 mm above and below the bars. Avoid glossy paper and lamination (glare).",
    ]
    if paper == "letter" and scale == 1:
        out.append("Letter paper is 279.4 mm wide, narrower than the 297 mm sheet: the label is centred and its "
                   "side margins are 8.8 mm narrower, which Vision still reads; no trimming is needed.")
    if not one_page and tiles is not None:
        out.append(f"Each label is {tiles[2] * tiles[3]} tiles ({tiles[3]} rows of {tiles[2]}): cut each tile on its "
                   "crop marks (the ink runs 3 mm past them) and butt the tiles together as the legend says, on a "
                   "stiff board, without gaps or overlaps.")
    return out


def _notes_page(codes: Sequence[int], scale: float, paper: str) -> Page:
    w, h = PAPERS[paper]
    items: list = [Text(15.0, 22.0, 5.0, "Mounting notes")]
    y = 34.0
    for para in notes(codes, scale, paper):
        for line in _wrap(para, 95):
            items.append(Text(15.0, y, 2.8, line))
            y += 5.2
        y += 3.0
    y += 6.0
    items.append(Rect(15.0, y, 115.0, y + 0.4))                  # a 100 mm ruler with cm ticks
    for i in range(11):
        items.append(Rect(15.0 + 10.0 * i - 0.2, y - (4.0 if i % 5 == 0 else 2.5), 15.0 + 10.0 * i + 0.2, y))
    items.append(Text(15.0, y + 6.0, 2.8, "100 mm"))
    return Page(w, h, tuple(items))


def _wrap(text: str, width: int) -> list[str]:
    lines, cur = [], ""
    for word in text.split():
        if cur and len(cur) + 1 + len(word) > width:
            lines.append(cur)
            cur = word
        else:
            cur = f"{cur} {word}" if cur else word
    if cur:
        lines.append(cur)
    return lines


# ------------------------------------------------------------------ back ends
_PT_PER_MM = 72.0 / 25.4
_CAP = 0.72        # Helvetica's cap height over its font size


def write_pdf(codes: Sequence[int], scale: float, paper: str, path: str) -> int:
    """Every label's pages and the notes page in one PDF; returns the page count."""
    from fpdf import FPDF

    pdf = FPDF(unit="mm")
    pdf.set_auto_page_break(False)
    pdf.set_creator("qnav labels")
    pdf.set_title(f"qnav landmark labels {', '.join(map(str, codes))} (scale {scale:g})")
    pages = [p for c in codes for p in layout(c, scale, paper)] + [_notes_page(codes, scale, paper)]
    for pg in pages:
        pdf.add_page(orientation="L" if pg.width > pg.height else "P", format=(min(pg.width, pg.height),
                                                                             max(pg.width, pg.height)))
        ink = [it for it in pg.items if isinstance(it, Rect)]
        if pg.clip is not None:
            cx0, cy0, cx1, cy1 = pg.clip
            with pdf.rect_clip(cx0, cy0, cx1 - cx0, cy1 - cy0):
                _pdf_rects(pdf, ink)
        else:
            _pdf_rects(pdf, ink)
        for it in pg.items:
            if isinstance(it, Line):
                pdf.set_draw_color(0)
                pdf.set_line_width(it.width)
                pdf.line(it.x0, it.y0, it.x1, it.y1)
            elif isinstance(it, Text):
                g = int(round(255 * it.grey))
                pdf.set_text_color(g, g, g)
                pdf.set_font("helvetica", size=it.size / _CAP * _PT_PER_MM)
                pdf.text(it.x, it.y, it.text)
    pdf.output(path)
    return len(pages)


def _pdf_rects(pdf, rects: list[Rect]) -> None:
    for r in rects:
        g = int(round(255 * r.grey))
        pdf.set_fill_color(g, g, g)
        pdf.rect(r.x0, r.y0, r.x1 - r.x0, r.y1 - r.y0, style="F")


def svg(code: int, scale: float) -> str:
    """One label's whole sheet at true size (mm), with crop marks in a margin outside it."""
    m = MARK_GAP_MM + MARK_MM + 2.0
    sw, sh = L.SHEET_W_M * 1000.0 * scale, L.SHEET_H_M * 1000.0 * scale
    W, H = sw + 2 * m, sh + 2 * m
    items = _shift(label_items(code, scale), m, m) + _crop_marks(m, m, m + sw, m + sh, (m, m, m, m))
    out = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{W:.3f}mm" height="{H:.3f}mm" '
           f'viewBox="0 0 {W:.3f} {H:.3f}">',
           f'<title>qnav landmark label {code} (scale {scale:g}): trim on the marks to {sw:.1f} x {sh:.1f} mm</title>',
           f'<rect x="{m:.3f}" y="{m:.3f}" width="{sw:.3f}" height="{sh:.3f}" fill="#ffffff"/>']
    for it in items:
        if isinstance(it, Rect):
            out.append(f'<rect x="{it.x0:.3f}" y="{it.y0:.3f}" width="{it.x1 - it.x0:.3f}" height="{it.y1 - it.y0:.3f}"'
                       f' fill="{_hex(it.grey)}" shape-rendering="crispEdges"/>')
        elif isinstance(it, Line):
            out.append(f'<line x1="{it.x0:.3f}" y1="{it.y0:.3f}" x2="{it.x1:.3f}" y2="{it.y1:.3f}" '
                       f'stroke="#000000" stroke-width="{it.width:.3f}"/>')
        else:
            txt = it.text.replace("&", "&amp;").replace("<", "&lt;")
            out.append(f'<text x="{it.x:.3f}" y="{it.y:.3f}" font-family="Helvetica, Arial, sans-serif" '
                       f'font-size="{it.size / _CAP:.3f}" fill="{_hex(it.grey)}">{txt}</text>')
    out.append("</svg>")
    return "\n".join(out) + "\n"


def _hex(grey: float) -> str:
    g = int(round(255 * grey))
    return f"#{g:02x}{g:02x}{g:02x}"


def svg_paths(out: str, codes: Sequence[int]) -> list[str]:
    """OUT itself for one code; OUT's stem + _CODE.svg for several."""
    stem, ext = os.path.splitext(out)
    if len(codes) == 1:
        return [out if ext.lower() == ".svg" else stem + ".svg"]
    return [f"{stem}_{c:02d}.svg" for c in codes]


def cmd_labels(a) -> int:
    codes = parse_codes(a.codes)
    if a.scale not in (1.0, 2.0):
        raise QnavError(f"--scale {a.scale:g}: 1 or 2 (the landmark scales of the standard)")
    out = a.out or ("labels.svg" if a.svg else "labels.pdf")
    d = os.path.dirname(os.path.abspath(out))
    if not os.path.isdir(d):
        raise QnavError(f"--out {out}: no such directory {d}")
    if a.svg:
        for c, path in zip(codes, svg_paths(out, codes)):
            with open(path, "w") as f:
                f.write(svg(c, a.scale))
            print(f"wrote {path}")
        for para in notes(codes, a.scale, a.paper):
            print(f"  {para}")
        return 0
    n = write_pdf(codes, a.scale, a.paper, out)
    print(f"wrote {out}: {len(codes)} label{'s' if len(codes) > 1 else ''} at scale {a.scale:g} on {a.paper} "
          f"({n} pages, the last one the mounting notes); print at 100 %")
    return 0
