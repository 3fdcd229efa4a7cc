"""Drawing on video frames (overlay.mp4, compare.mp4): text, markers, a legend, a scale bar and
text boxes sized by the frame height, each on a dark outline or box so it reads on any background.

Sizes: capital-letter height TEXT_HEIGHT_FRAC of the frame height, at least MIN_TEXT_PX px;
markers and line widths scale with it. Labels are placed by `Labels`, which tries positions
around the marked point and takes the first that collides with no label, box or marker already
drawn. Pixel coordinates: OpenCV's (origin at the centre of the top-left pixel). Everything is
integer drawing (cv2, no randomness): the same frame and inputs give the same pixels.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import cv2
import numpy as np

GREEN_BGR = (60, 230, 60)  # tracked
MAGENTA_BGR = (230, 40, 230)  # fitted (motion model)
RED_BGR = (60, 60, 255)  # lost
SIM_BGR = (0, 150, 255)  # orange: simulated point
OUTLINE_BGR = (255, 200, 0)  # light blue: simulated pedestrian and vehicle outlines
WHITE_BGR = (255, 255, 255)
BLACK_BGR = (0, 0, 0)

FONT = cv2.FONT_HERSHEY_SIMPLEX
FONT_CAP_PX = 20.5  # height of a capital letter of FONT at scale 1 (px, measured: 20 at 1, 41 at 2)
TEXT_HEIGHT_FRAC = 0.019  # capital-letter height / frame height
MIN_TEXT_PX = 12  # smallest capital-letter height (px)
BOX_DARKEN = 0.3  # a text box keeps this fraction of the frame's brightness under it
SHIFT = 4  # cv2 sub-pixel drawing: coordinates in 1/16 px
_S = 1 << SHIFT

# what each marker means, for the legend: (kind, colour, text)
LEGEND_TRACKED = ("tracked", GREEN_BGR, "tracked point")
LEGEND_FITTED = ("fitted", MAGENTA_BGR, "fitted motion model")
LEGEND_PREDICTED = ("predicted", RED_BGR, "lost: predicted position")


@dataclass(frozen=True)
class Style:
    """Sizes (px) for one frame size: text cap height, font scale, line widths, marker size."""

    text_px: int
    scale: float
    thick: int  # text stroke (px)
    line: int  # marker stroke (px)
    marker: int  # marker half-size (px)
    pad: int  # box padding (px)
    gap: int  # line spacing inside a box (px)

    @classmethod
    def for_frame(cls, height: int) -> Style:
        """Sizes for a frame `height` px high."""
        text = max(MIN_TEXT_PX, int(round(TEXT_HEIGHT_FRAC * height)))
        return cls(text_px=text, scale=text / FONT_CAP_PX, thick=max(1, int(round(text / 12))),
                   line=max(1, int(round(text / 10))), marker=max(6, int(round(0.6 * text))),
                   pad=max(3, int(round(0.4 * text))), gap=max(3, int(round(0.45 * text))))


def text_size(txt: str, st: Style) -> tuple[int, int, int]:
    """(width, cap height, descent) of txt in px."""
    return _text_size(txt, st.scale, st.thick)


@functools.lru_cache(maxsize=4096)
def _text_size(txt: str, scale: float, thick: int) -> tuple[int, int, int]:
    (w, h), base = cv2.getTextSize(txt, FONT, scale, thick)
    return w, h, base


# OUTLINE_CACHE masks (~36 KiB each at 1080p): enough for the labels that repeat every frame (names,
# legend, inputs, scale bar); the frame/time line is new in every frame and only passes through. At
# 4096 the frame lines of a 3000-frame 1080p overlay kept ~100 MiB (issue 26).
OUTLINE_CACHE = 256


@functools.lru_cache(maxsize=OUTLINE_CACHE)
def _outline(txt: str, scale: float, thick: int) -> tuple[np.ndarray, int, int]:
    """The dark outline of txt (255 on its glyphs dilated by the stroke width, 0 elsewhere;
    (h, w, 3) uint8, subtracted with saturation to black) and its offset (px) left of and above
    the text's baseline origin; cached (labels repeat every frame)."""
    (w, h), base = cv2.getTextSize(txt, FONT, scale, thick)
    o = max(1, thick)
    mask = np.zeros((h + base + 2 * o + 1, w + 2 * o), np.uint8)
    cv2.putText(mask, txt, (o, h + o + 1), FONT, scale, 255, thick, cv2.LINE_AA)
    mask = cv2.dilate(mask, np.ones((2 * o + 1, 2 * o + 1), np.uint8)) > 96
    mask = np.repeat(np.where(mask, 255, 0).astype(np.uint8)[..., None], 3, axis=2)
    mask.setflags(write=False)
    return mask, o, h + o + 1


def put_text(im, txt: str, org, colour, st: Style):
    """txt with its baseline's left end at org (px), in colour over a dark outline (the glyphs
    dilated by their stroke width: a thicker cv2 stroke would also widen the letter spacing)."""
    x, y = int(org[0]), int(org[1])
    mask, ox, oy = _outline(txt, st.scale, st.thick)
    H, W = im.shape[:2]
    x0, y0 = x - ox, y - oy
    cx0, cy0, cx1, cy1 = max(0, x0), max(0, y0), min(W, x0 + mask.shape[1]), min(H, y0 + mask.shape[0])
    if cx1 > cx0 and cy1 > cy0:
        m = mask[cy0 - y0:cy1 - y0, cx0 - x0:cx1 - x0]
        roi = im[cy0:cy1, cx0:cx1]
        cv2.subtract(roi, m if im.ndim == 3 else m[..., 0], dst=roi)
    cv2.putText(im, txt, (x, y), FONT, st.scale, colour, st.thick, cv2.LINE_AA)


def darken(im, rect):
    """Darken the rectangle (x0, y0, x1, y1) px of im in place (the background of a text box)."""
    h, w = im.shape[:2]
    x0, y0, x1, y1 = max(0, rect[0]), max(0, rect[1]), min(w, rect[2]), min(h, rect[3])
    if x1 > x0 and y1 > y0:
        roi = im[y0:y1, x0:x1]
        roi[...] = cv2.convertScaleAbs(roi, alpha=BOX_DARKEN)


def _pt(p):
    return int(round(float(p[0]) * _S)), int(round(float(p[1]) * _S))


def dashed_circle(im, c, r: float, colour, thick: int, n: int = 12):
    """A circle of radius r px at c drawn as n dashes (a guessed position)."""
    cc, rr = _pt(c), int(round(r * _S))
    step = 360.0 / n
    for k in range(n):
        a = k * step
        cv2.ellipse(im, cc, (rr, rr), 0, a, a + 0.55 * step, colour, thick, cv2.LINE_AA, SHIFT)


def marker(im, kind: str, p, colour, st: Style, outline=True):
    """A marker of `kind` at p (px): tracked (cross in a small circle), fitted (circle), predicted
    (dashed circle), lost (tilted cross), simulated (square), outline (a short line, legend only)."""
    m, lw = st.marker, st.line
    strokes = ([(BLACK_BGR, lw + 2)] if outline else []) + [(colour, lw)]
    x, y = float(p[0]), float(p[1])
    for col, t in strokes:
        if kind == "tracked":
            for a, b in (((x - m, y), (x + m, y)), ((x, y - m), (x, y + m))):
                cv2.line(im, _pt(a), _pt(b), col, t, cv2.LINE_AA, SHIFT)
            cv2.circle(im, _pt(p), int(round(0.35 * m * _S)), col, t, cv2.LINE_AA, SHIFT)
        elif kind == "fitted":
            cv2.circle(im, _pt(p), int(round(1.2 * m * _S)), col, t, cv2.LINE_AA, SHIFT)
        elif kind == "predicted":
            dashed_circle(im, p, 1.2 * m, col, t)
        elif kind == "lost":
            d = 0.7 * m
            for a, b in (((x - d, y - d), (x + d, y + d)), ((x - d, y + d), (x + d, y - d))):
                cv2.line(im, _pt(a), _pt(b), col, t, cv2.LINE_AA, SHIFT)
        elif kind == "simulated":
            d = 0.8 * m
            cv2.rectangle(im, _pt((x - d, y - d)), _pt((x + d, y + d)), col, t, cv2.LINE_AA, SHIFT)
        elif kind == "outline":
            cv2.line(im, _pt((x - m, y)), _pt((x + m, y)), col, t + 1, cv2.LINE_AA, SHIFT)
        else:
            raise ValueError(f"unknown marker kind {kind!r}")


def _overlaps(r, rects) -> bool:
    return any(r[0] < q[2] and q[0] < r[2] and r[1] < q[3] and q[1] < r[3] for q in rects)


class Labels:
    """Collision-free placement of labels on one frame: every label, box and marker drawn through
    it is remembered, and a new label goes to the first candidate position around its point that
    overlaps none of them and stays inside the frame."""

    def __init__(self, im, st: Style):
        self.im, self.st, self.taken = im, st, []

    def block(self, rect):
        """Keep rect (x0, y0, x1, y1) px clear of later labels."""
        self.taken.append(tuple(int(v) for v in rect))

    def _half(self) -> int:  # half-size (px) of the square a marker keeps clear
        return int(math.ceil(1.3 * self.st.marker)) + self.st.line + 1

    def mark(self, kind: str, p, colour):
        """A marker at p (px), kept clear of labels."""
        marker(self.im, kind, p, colour, self.st)
        m = self._half()
        self.block((p[0] - m, p[1] - m, p[0] + m, p[1] + m))

    def label(self, txt: str, p, colour):
        """txt next to the point p (px), placed clear of what is already drawn; returns its rect."""
        st = self.st
        w, h, base = text_size(txt, st)
        H, W = self.im.shape[:2]
        d = self._half() + 3
        first = None
        for ring in range(6):
            off = d + ring * (h + base + st.gap)
            for dx, dy in ((1, -1), (1, 1), (-1, -1), (-1, 1), (0, -1), (0, 1)):
                x0 = p[0] + (d if dx > 0 else -d - w if dx < 0 else -w / 2)
                y0 = p[1] + (off - h if dy > 0 else -off - base) if dx else p[1] + (off if dy > 0 else -off - h - base)
                r = (int(x0) - 2, int(y0) - 2, int(x0 + w) + 2, int(y0 + h + base) + 2)
                if first is None:
                    first = r
                if r[0] >= 0 and r[1] >= 0 and r[2] <= W and r[3] <= H and not _overlaps(r, self.taken):
                    return self._draw(txt, r, colour)
        return self._draw(txt, first, colour)  # crowded: overlap rather than drop the name

    def _draw(self, txt, r, colour):
        _, h, _ = text_size(txt, self.st)
        put_text(self.im, txt, (r[0] + 2, r[1] + 2 + h), colour, self.st)
        self.block(r)
        return r


def _sample_w(st: Style) -> int:
    """Width (px) of a legend line's marker sample and the space after it."""
    return int(math.ceil(2.6 * st.marker)) + st.pad


def box_size(lines, st: Style) -> tuple[int, int]:
    """(width, height) px of a text box holding `lines` ([(text, colour)] or [(kind, colour, text)])."""
    w = h = 0
    for ln in lines:
        txt = ln[-1] if len(ln) == 3 else ln[0]
        tw, th, _ = text_size(txt, st)
        w = max(w, tw + (_sample_w(st) if len(ln) == 3 else 0))
        h += th + st.gap
    return w + 2 * st.pad, h - st.gap + 2 * st.pad + st.pad // 2


def corner_origin(corner: str, size, shape, st: Style) -> tuple[int, int]:
    """Top-left (px) of a box of `size` (w, h) in a corner ('tl', 'tr', 'bl', 'br') of a frame of
    `shape`, one padding from the edges."""
    H, W = shape[:2]
    m = st.pad
    x = m if corner[1] == "l" else W - m - size[0]
    y = m if corner[0] == "t" else H - m - size[1]
    return x, y


def text_box(im, lines, origin, st: Style, width: int | None = None) -> tuple[int, int, int, int]:
    """A darkened box at origin (top-left, px) with one text line per entry of `lines`:
    (text, colour), or (marker kind, colour, text) for a legend line with the marker drawn in
    front. width: the box's width (px; default its content's). Returns the box rect."""
    w, h = box_size(lines, st)
    w = max(w, width or 0)
    x0, y0 = int(origin[0]), int(origin[1])
    rect = (x0, y0, x0 + w, y0 + h)
    darken(im, rect)
    y = y0 + st.pad
    for ln in lines:
        txt, colour = (ln[2], ln[1]) if len(ln) == 3 else (ln[0], ln[1])
        _, th, _ = text_size(txt, st)
        x = x0 + st.pad
        if len(ln) == 3:
            marker(im, ln[0], (x + 1.3 * st.marker, y + th / 2), ln[1], st, outline=False)
            x += _sample_w(st)
        put_text(im, txt, (x, y + th), colour if len(ln) != 3 else WHITE_BGR, st)
        y += th + st.gap
    return rect


def nice_length_m(px_per_m: float, frame_width: int, lo: float = 0.08, hi: float = 0.25) -> float:
    """A round length (m: 1, 2 or 5 x 10^k) whose bar is between lo and hi of the frame width
    (the longest that fits, else the one nearest the range)."""
    best = None
    for k in range(-4, 5):
        for m in (1.0, 2.0, 5.0):
            L = m * 10.0**k
            f = L * px_per_m / frame_width
            if lo <= f <= hi:
                best = L
    if best is None:
        cands = [m * 10.0**k for k in range(-4, 5) for m in (1.0, 2.0, 5.0)]
        best = min(cands, key=lambda L: abs(math.log(L * px_per_m / frame_width / math.sqrt(lo * hi))))
    return best


def format_length(L: float) -> str:
    return f"{L * 1000:g} mm" if L < 0.1 else f"{L * 100:g} cm" if L < 1 else f"{L:g} m"


def scale_bar(im, px_per_m: float, origin, st: Style, note: str) -> tuple[int, int, int, int]:
    """A horizontal bar of a round length (metres on the plane at the point that px_per_m was
    measured at) in a darkened box at origin (top-left, px), with its length and `note`. Returns
    the box rect."""
    W = im.shape[1]
    L = nice_length_m(px_per_m, W)
    n = int(round(L * px_per_m))
    lines = [(f"{format_length(L)}  {note}", WHITE_BGR)]
    bw, bh = box_size(lines, st)
    bar_h = max(4, st.text_px // 2)
    w = max(bw, n + 2 * st.pad)
    h = bh + bar_h + st.gap
    x0, y0 = int(origin[0]), int(origin[1])
    rect = (x0, y0, x0 + w, y0 + h)
    darken(im, rect)
    _, th, _ = text_size(lines[0][0], st)
    put_text(im, lines[0][0], (x0 + st.pad, y0 + st.pad + th), WHITE_BGR, st)
    yb = y0 + st.pad + th + st.gap
    xa = x0 + st.pad
    cv2.rectangle(im, (xa, yb), (xa + n, yb + bar_h), WHITE_BGR, -1)
    cv2.rectangle(im, (xa + n // 2, yb + 1), (xa + n - 1, yb + bar_h - 1), BLACK_BGR, -1)  # half-length mark
    return rect


def scale_bar_size(px_per_m: float, frame_width: int, st: Style, note: str) -> tuple[int, int]:
    """(width, height) px of scale_bar's box."""
    L = nice_length_m(px_per_m, frame_width)
    bw, bh = box_size([(f"{format_length(L)}  {note}", WHITE_BGR)], st)
    return max(bw, int(round(L * px_per_m)) + 2 * st.pad), bh + max(4, st.text_px // 2) + st.gap


def choose_corners(sizes: list, points, shape, st: Style, order=("tl", "tr", "bl", "br")) -> list[str]:
    """A distinct corner per box (sizes: [(w, h)] px, in priority order): the one covering the
    fewest of `points` ((N, 2) px, e.g. every tracked position of the clip), first in `order` on a
    tie. Chosen once per clip so the boxes do not jump between frames."""
    P = np.asarray(points, float).reshape(-1, 2)
    free, out = list(order), []
    for size in sizes:
        def covered(c, size=size):
            x, y = corner_origin(c, size, shape, st)
            return int(np.count_nonzero((P[:, 0] >= x) & (P[:, 0] <= x + size[0])
                                        & (P[:, 1] >= y) & (P[:, 1] <= y + size[1])))
        c = min(free, key=lambda c: (covered(c), free.index(c)))
        free.remove(c)
        out.append(c)
    return out


def inputs_lines(prov: dict, fps: float) -> list[str]:
    """The overlay's record of its inputs: case and video file names with short sha256, tool
    version and frame rate."""
    ins = prov["inputs"]
    lines = [f"{r} {ins[r]['path']}  sha256 {ins[r]['sha256'][:12]}" for r in ("case", "video") if r in ins]
    return lines + [f"{prov['tool']} {prov['version']}  {fps:.3f} fps"]


def time_format(fps: float) -> str:
    """Format of a frame time (s) fine enough to tell frames apart at fps."""
    return f"{{:.{max(3, int(math.ceil(math.log10(max(fps, 1.0)))))}f}}"
