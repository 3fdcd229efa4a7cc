"""Stage `dossier`: the run in one self-contained page, report.html (and report.pdf from it).

  vidrecon dossier CASE --out DIR [--pdf]   only the page, from what the run folder holds
  vidrecon report  CASE --out DIR [--pdf]   overlay.mp4 and motion.png (stage `report`), then the page

The page reads only what the earlier stages wrote in the run folder (calibration.json, tracks.csv,
tracks_lost.csv, tracks.meta.json, motion.json, speed.json, diagnosis.json, sim.json,
compare.json, motion.png, diagnosis.png, compare.png, compare.mp4) and the case's video for
stills, and shows whatever subset exists: the case and its inputs with their sha256, the
calibration with each reference point's residual drawn on its frame, a still per tracked point at
its pick and at its last tracked frame, the fits, the headline speed with its 95 % interval and its
uncertainty budget, the diagnosis before -> after, the comparison with the simulation, every
warning of every stage, and the provenance of every file read. Every image is embedded (data:
URIs), the CSS is inline, there is no script: the file can be mailed, archived and opened offline.

report.pdf is the page printed by headless Chromium (`chromium --headless --print-to-pdf`; no
Python package needed). The same inputs give the same report.html bytes; report.pdf's creation
date and document ID are replaced by fixed values derived from report.html, so it repeats too.
"""
from __future__ import annotations

import base64
import hashlib
import html
import math
import os
import re
import shutil
import subprocess
import tempfile
from pathlib import Path

import cv2
import numpy as np

from vidrecon import __version__
from vidrecon.camera import Camera
from vidrecon.case import load_case
from vidrecon.colour import is_colour
from vidrecon.commands import stage_command
from vidrecon.config import stage_config
from vidrecon.errors import VidreconError
from vidrecon.outputs import atomic_path, read_json, sha256_file, write_bytes_atomic
from vidrecon.rundir import ARTIFACTS, RunDir
from vidrecon.stages import producer
from vidrecon.tracker import lost_counts
from vidrecon.video import open_case_video, open_video

PRINT_SETTINGS = ("pdf", "chromium", "pdf_timeout_s")  # how the PDF is printed: not shown (the page is the same)
FRAME_CACHE = 8  # decoded frames kept while the page is built
STILL_MAX_WIDTH_PX = 1280  # compare.mp4 frames wider than this are scaled down for the page
LABEL_SCALE = 0.56  # cv2 font scale of the labels drawn on stills (about 12 px high)
CHROMIUM_NAMES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable", "chrome")
GREEN, MAGENTA, YELLOW, ORANGE, RED, WHITE = (60, 200, 60), (230, 60, 230), (0, 215, 255), (0, 140, 255), \
    (50, 50, 230), (255, 255, 255)

# plain names of what the stages report (no internal key reaches the page)
SOURCE_NAMES = {
    "tracking_fit_std_mps": ("tracking and fit", "scatter of the tracked positions about the fitted curve, with "
                             "their serial correlation, and a slow tracking drift"),
    "calibration_std_mps": ("calibration", "camera pose and focal length drawn from the calibration's covariance"),
    "pick_std_mps": ("pick position", "the starting pick of the tracked point moved by its stated uncertainty"),
    "plane_std_mps": ("plane of motion", "the declared plane the point moves in shifted by its stated uncertainty"),
    "model_selection_std_mps": ("choice of fitted model", "spread of the speed between the competing curve models"),
}
EFFECT_NAMES = {
    "camera_motion": "camera motion (shake or pan)",
    "lens_distortion": "lens distortion",
    "frame_timing": "frame timing (dropped or duplicated frames, wrong frame rate)",
    "rolling_shutter": "rolling shutter",
    "out_of_plane": "motion out of the declared plane",
    "vehicle_braking": "vehicle braking",
    "unexplained": "structured residual not explained by any modelled effect",
}
DECLARED_NAMES = {"lens": "lens", "frame_times": "frame times", "shutter": "shutter", "camera": "camera",
                  "vehicle": "vehicle motion", "points": "tracked points", "free_bodies": "free bodies"}
LEVEL_NAMES = {"image": "in the image", "motion": "of the motion", "speed": "speed"}
STAGE_OF = {"calibration": "calibrate", "tracks_meta": "track", "motion": "motion", "speed": "speed",
            "diagnosis": "diagnose", "sim": "simulate", "compare": "compare"}

CSS = """
*{box-sizing:border-box}
body{font:15px/1.45 "DejaVu Sans",system-ui,-apple-system,"Segoe UI",Roboto,sans-serif;color:#1b1f24;margin:0;
background:#fff}
main{max-width:1200px;margin:0 auto;padding:20px 28px 40px}
h1{font-size:25px;margin:0 0 4px}h2{font-size:20px;border-bottom:2px solid #c9d1d9;padding-bottom:3px;
margin:34px 0 10px}h3{font-size:16px;margin:18px 0 6px}p{margin:6px 0}
table{border-collapse:collapse;width:100%;margin:6px 0 14px;font-size:13px}
th,td{border:1px solid #d0d7de;padding:3px 6px;text-align:left;vertical-align:top;overflow-wrap:break-word}
th{background:#f2f4f6;font-weight:600}td.n{text-align:right;font-variant-numeric:tabular-nums;white-space:nowrap}
td.f{white-space:nowrap}
table.kv th{width:24%}table.prov td:first-child{width:42%}
code,.hash{font-family:"DejaVu Sans Mono",ui-monospace,monospace;font-size:11.5px;overflow-wrap:anywhere;
word-break:break-all}
figure{margin:8px 0 16px;break-inside:avoid}figure img{max-width:100%;height:auto;display:block;
border:1px solid #d0d7de}figcaption{font-size:12.5px;color:#3d444d;margin-top:3px}
.grid{display:grid;grid-template-columns:repeat(auto-fill,minmax(270px,1fr));gap:10px 14px}
.grid figure{margin:0}.pair{display:grid;grid-template-columns:1fr 1fr;gap:8px}
.headline{border:2px solid #1f6feb;border-radius:6px;padding:10px 16px;background:#f0f6ff;margin:12px 0;
break-inside:avoid}.headline .v{font-size:27px;font-weight:700}
.warn{background:#fff8c5;border-left:4px solid #d4a72c;padding:5px 10px;margin:5px 0;overflow-wrap:anywhere}
.ok{background:#dafbe1;border-left:4px solid #2da44e;padding:5px 10px;margin:5px 0}
.muted{color:#57606a;font-size:13px}ul{margin:4px 0 10px;padding-left:22px}
.settings{columns:3 300px;font-size:11.5px;font-family:"DejaVu Sans Mono",monospace;margin:4px 0 12px}
.settings div{break-inside:avoid;overflow-wrap:anywhere}
nav{font-size:13px;margin:8px 0}nav a{margin-right:12px}
@page{size:A4;margin:12mm 11mm}
@media print{main{max-width:none;padding:0}h2{break-after:avoid}h3{break-after:avoid}nav{display:none}
body{font-size:12.5px}}
"""


# --------------------------------------------------------------------------------------------
# small helpers
# --------------------------------------------------------------------------------------------
def esc(x) -> str:
    return html.escape(str(x), quote=True)


def fnum(v, digits=4) -> str:
    """A number for people: `digits` significant figures, no exponent for ordinary magnitudes."""
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    try:
        v = float(v)
    except (TypeError, ValueError):
        return esc(v)
    if not math.isfinite(v):
        return str(v)
    if v == 0:
        return "0"
    mag = math.floor(math.log10(abs(v)))
    if -4 <= mag < 6:
        return f"{v:.{max(0, digits - 1 - mag)}f}"
    return f"{v:.{digits - 1}e}"


def interval_decimals(lo: float, hi: float) -> int:
    """Decimals that show a 95 % interval's half-width with two significant figures (at least 2)."""
    half = abs(hi - lo) / 2
    if not half > 0 or not math.isfinite(half):
        return 3
    return max(2, int(math.ceil(-math.log10(half))) + 1)


def data_uri(data: bytes, mime: str) -> str:
    return f"data:{mime};base64," + base64.b64encode(data).decode()


def jpeg_uri(img, quality=88) -> str:
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    return data_uri(buf.tobytes(), "image/jpeg")


def figure(uri: str, alt: str, caption: str = "", width: int | None = None) -> str:
    w = f' style="width:{int(width)}px"' if width else ""
    cap = f"<figcaption>{caption}</figcaption>" if caption else ""
    return f'<figure><img src="{uri}" alt="{esc(alt)}"{w}>{cap}</figure>'


def table(head, rows, cls="", num_cols=()) -> str:
    """An HTML table; cells are already HTML (escape text with esc)."""
    h = "".join(f"<th>{c}</th>" for c in head)
    body = "".join("<tr>" + "".join(f'<td class="n">{c}</td>' if j in num_cols else f"<td>{c}</td>"
                                    for j, c in enumerate(r)) + "</tr>" for r in rows)
    return f'<table class="{cls}"><thead><tr>{h}</tr></thead><tbody>{body}</tbody></table>'


def kv(rows) -> str:
    return '<table class="kv"><tbody>' + "".join(f"<tr><th>{k}</th><td>{v}</td></tr>" for k, v in rows) + \
        "</tbody></table>"


def plain(key: str) -> str:
    """A key as words: `reference_points_rms_px` -> `reference points rms`."""
    k = re.sub(r"_(px|mm|mps|m|s|deg|kmh)$", "", str(key))
    k = re.sub(r"(^|_)([xyz])(_|$)", lambda m: m.group(1) + m.group(2).upper() + m.group(3), k)
    return k.replace("_", " ").replace("rms", "RMS")


def gnum(v) -> str:
    """A setting as it was given (no padding zeros)."""
    return f"{v:g}" if isinstance(v, (int, float)) and not isinstance(v, bool) else esc(v)


def warn_box(text) -> str:
    return f'<div class="warn">{esc(text)}</div>'


def _outlined(im, text, org, colour, scale=0.5):
    cv2.putText(im, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(im, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, colour, 1, cv2.LINE_AA)


def _bgr(img):
    return img.copy() if img.ndim == 3 else cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)


def _nice(x: float) -> float:
    """The largest of 1, 2, 5 x 10^k not above x (at least 1)."""
    if not x > 1:
        return 1.0
    e = 10 ** math.floor(math.log10(x))
    return max(m * e for m in (1, 2, 5) if m * e <= x)


class Crop:
    """A window [x0, x0 + w) x [y0, y0 + h) of a frame scaled by s: image px (u, v) (OpenCV: origin at
    the centre of the top-left pixel) -> display px ((u - x0 + 0.5) s - 0.5, ...)."""

    def __init__(self, img, x0, y0, w, h, s, interp=cv2.INTER_NEAREST):
        H, W = img.shape[:2]
        x0, y0 = int(max(0, min(x0, W - 1))), int(max(0, min(y0, H - 1)))
        w, h = int(max(1, min(w, W - x0))), int(max(1, min(h, H - y0)))
        self.x0, self.y0, self.s = x0, y0, float(s)
        self.im = cv2.resize(_bgr(img[y0:y0 + h, x0:x0 + w]), (max(1, round(w * s)), max(1, round(h * s))),
                             interpolation=interp)

    def at(self, u, v):
        return ((u - self.x0 + 0.5) * self.s - 0.5, (v - self.y0 + 0.5) * self.s - 0.5)

    def ipt(self, u, v):
        x, y = self.at(u, v)
        return int(round(x * 16)), int(round(y * 16))

    def cross(self, u, v, colour, size=9, gap=3):
        x, y = self.at(u, v)
        for dx, dy in ((1, 0), (0, 1)):
            for sgn in (-1, 1):
                a = (int(round((x + sgn * gap * dx) * 16)), int(round((y + sgn * gap * dy) * 16)))
                b = (int(round((x + sgn * size * dx) * 16)), int(round((y + sgn * size * dy) * 16)))
                cv2.line(self.im, a, b, (0, 0, 0), 3, cv2.LINE_AA, 4)
                cv2.line(self.im, a, b, colour, 1, cv2.LINE_AA, 4)

    def ring(self, u, v, colour, r=7):
        cv2.circle(self.im, self.ipt(u, v), int(r * 16), colour, 1, cv2.LINE_AA, 4)


def frame_bgr(video, k):
    """Frame k of a vidrecon Video in colour when it has colour, else its grey frame as BGR (the
    same rule as overlay.mp4's: a grey source's BGR decode is not used, so a still does not depend
    on whether the frames were streamed or given in memory)."""
    try:
        img = video.frame(int(k), "bgr24", keep=False)
    except (ValueError, TypeError, AttributeError, VidreconError):
        img = None
    return _bgr(img) if is_colour(img) else _bgr(video.frame(int(k)))


# --------------------------------------------------------------------------------------------
# what the run folder holds
# --------------------------------------------------------------------------------------------
class Run:
    """The documents of one run folder that exist ({} / None for the others)."""

    JSON = ("calibration", "tracks_meta", "motion", "speed", "diagnosis", "sim", "compare")

    def __init__(self, case, out_dir):
        self.case, self.rd = case, RunDir(out_dir)
        self.doc = {}
        for a in self.JSON:
            if self.rd.exists(a):
                self.doc[a] = read_json(self.rd.path(a), ARTIFACTS[a])
        self.tracks = self.rd.read_tracks() if self.rd.exists("tracks") else {}
        self.lost = self.rd.read_tracks_lost()
        self.read = [a for a in ARTIFACTS if self.rd.exists(a) and a not in ("report_html", "report_pdf")]
        self._sha, self._frames = {}, {}

    def get(self, a):
        return self.doc.get(a)

    def frame(self, video, k):
        """Frame k of the case's video as BGR, decoded once per page (stills share frames; the last
        FRAME_CACHE frames are kept)."""
        k = int(k)
        if k not in self._frames:
            while len(self._frames) >= FRAME_CACHE:
                self._frames.pop(next(iter(self._frames)))
            self._frames[k] = frame_bgr(video, k)
        return self._frames[k]

    def sha256(self, path) -> str:
        """sha256 of a file, computed once per page (a long video is read once)."""
        key = str(Path(path).resolve())
        if key not in self._sha:
            self._sha[key] = sha256_file(path)
        return self._sha[key]


def headline(run: Run) -> dict | None:
    """The speed the run reports: motion.json's (vehicle: at impact or at t; CCTV: along the path),
    else speed.json's along-track speed. {point, v, lo, hi, definition, at, unc, source}."""
    mo, sp = run.get("motion"), run.get("speed")
    if mo and "speed_mps" in mo:
        lo, hi = mo["speed_ci95_mps"]
        return {"point": mo.get("reference_point"), "v": mo["speed_mps"], "lo": lo, "hi": hi,
                "definition": mo.get("speed_definition", ""), "at": mo.get("speed_at"), "t": mo.get("speed_t_s"),
                "unc": mo.get("speed_uncertainty") or {}, "source": ARTIFACTS["motion"]}
    if sp and "along_track" in sp:
        a = sp["along_track"]
        lo, hi = a["ci95_mps"]
        return {"point": sp.get("point"), "v": a["speed_mps"], "lo": lo, "hi": hi,
                "definition": a.get("definition", ""), "at": a.get("speed_at"), "t": a.get("t_s"),
                "unc": a.get("uncertainty") or {}, "source": ARTIFACTS["speed"]}
    return None


def all_warnings(run: Run) -> list[tuple[str, str]]:
    """(stage, warning) of every stage's document, in data-flow order, without repeats (a stage that
    passes on an earlier stage's warning as "stage: warning" is listed once, under the first)."""
    out, seen = [], set()
    for a in Run.JSON:
        d = run.get(a)
        for w in (d or {}).get("warnings") or []:
            w = str(w)
            bare = re.sub(r"^[a-z_]+: ", "", w)
            if w not in seen and bare not in seen:
                seen.update((w, bare))
                out.append((STAGE_OF[a], w))
    return out


def stale_inputs(run: Run) -> list[str]:
    """Inputs whose recorded sha256 differs from the file now (case, video, run-folder artifacts)."""
    by_name = {v: run.rd.root / v for v in ARTIFACTS.values()}
    out = []
    for a in run.read:
        prov = run.rd.provenance(a)
        for role, rec in ((prov or {}).get("inputs") or {}).items():
            p = run.case.path if role == "case" else run.case.video if role == "video" else by_name.get(rec.get("path"))
            if p is None or not Path(p).exists():
                continue
            if rec.get("sha256") != run.sha256(p):
                out.append(f"{ARTIFACTS[a]} was made from a different {rec.get('path')} than the one here now "
                           f"(recorded sha256 {rec.get('sha256', '')[:12]}…): re-run `{producer(a).name}` and the "
                           "stages after it")
    return out


def embeds_provenance(path, window=4 << 20) -> bool:
    """True when a picture, video or MCAP file carries a provenance block (report.py's PNG text chunk
    and MP4 comment, the MCAP metadata): looked for in its first and last `window` bytes."""
    p = Path(path)
    if p.suffix not in (".png", ".mp4", ".mcap"):
        return False
    n = p.stat().st_size
    with open(p, "rb") as fh:
        head = fh.read(window)
        fh.seek(max(0, n - window))
        tail = fh.read(window)
    return any(b"provenance" in b and b"sha256" in b for b in (head, tail))


# --------------------------------------------------------------------------------------------
# sections
# --------------------------------------------------------------------------------------------
def section_case(run: Run, video, conf) -> str:
    case = run.case
    rows = [("case file", f"{esc(case.path.name)}<br><span class=hash>sha256 {run.sha256(case.path)}</span>"),
            ("video", f"{esc(case.video.name)}<br><span class=hash>sha256 {run.sha256(case.video)}</span>")]
    if video is not None:
        w, h = video.size
        dur = float(video.times_s[-1] - video.times_s[0]) if len(video) > 1 else 0.0
        rows.append(("frames", f"{len(video)} frames of {w} × {h} px at {fnum(video.fps)} frames/s "
                               f"({'stated in the case' if case.fps else 'from the file'}); "
                               f"{fnum(dur)} s from the first to the last frame"))
    if case.vehicle:
        v = case.vehicle
        rows.append(("vehicle", f"reference point {esc(v.get('reference'))}"
                     + (f"; pitch from {esc(' → '.join(v['pitch_pair']))}" if v.get("pitch_pair") else "")
                     + (f"; check points {esc(', '.join(v['check_points']))}" if v.get("check_points") else "")
                     + (f"; profile {esc(v['profile'])}" if v.get("profile") else "")))
    else:
        rows.append(("vehicle", "no vehicle block: the speed is that of a tracked point along its fitted path"))
    rows.append(("impact frame", "not stated" if case.impact_frame is None else str(case.impact_frame)))
    rows.append(("points", f"{len(case.reference_points)} surveyed reference points; tracked: "
                 + esc(", ".join(f"{t.name} ({t.body})" for t in case.track))))
    if (case.raw or {}).get("notes"):
        rows.append(("notes", esc(case.raw["notes"])))
    rows.append(("tool", f"vidrecon {esc(__version__)}"))
    rows.append(("conventions", "world: metres, X along travel, Z up, Y lateral (right-handed); pixels: "
                                "origin at the centre of the top-left pixel; times: seconds from the first frame"))
    return "<h2 id=case>Case and inputs</h2>" + kv(rows)


def section_headline(run: Run) -> str:
    h = headline(run)
    if not h:
        moving = [t.name for t in run.case.track if t.body != "static"]
        why = ("motion (and speed) could not fit: see the warnings and the tracking section." if moving else
               "the case tracks no moving point (only static points, which measure the camera's steadiness): "
               "there is no speed to measure.")
        return ('<div class="headline" id="headline"><div class="v">No speed measured</div>'
                f"<div>{why}</div></div>")
    d = interval_decimals(h["lo"], h["hi"])
    dk = max(1, d - 1)
    imp = run.case.impact_frame
    when = (f"at impact (frame {imp}, t = {h['t']:.4g} s)" if h["at"] == "impact" and imp is not None else "at impact"
            if h["at"] == "impact" else f"at t = {h['t']:.4g} s" if h.get("t") is not None else "")
    half = (h["hi"] - h["lo"]) / 2
    return (f'<div class="headline" id="headline"><div>Speed of {esc(h["point"])} {esc(when)}</div>'
            f'<div class="v"><span id="headline-speed">{h["v"]:.{d}f} m/s</span> = {3.6 * h["v"]:.{dk}f} km/h</div>'
            f'<div>95 % interval <span id="headline-ci95">{h["lo"]:.{d}f} – {h["hi"]:.{d}f} m/s</span> '
            f"({3.6 * h['lo']:.{dk}f} – {3.6 * h['hi']:.{dk}f} km/h), ± {half:.{d}f} m/s</div>"
            f'<div class="muted">{esc(h["definition"])} (from {esc(h["source"])})</div></div>')


def _ref_points_by_frame(case, cal):
    frames = {rp.name: rp.frame for rp in case.reference_points}
    by = {}
    for p in cal["reference_points"]:
        by.setdefault(int(frames.get(p["name"], 0) or 0), []).append(p)
    return dict(sorted(by.items(), key=lambda kv_: (-len(kv_[1]), kv_[0])))


def _place_label(placed, x, y, w, h, size):
    """A label's baseline origin near (x, y), inside the image (size = (W, H)) and not overlapping
    the label rectangles already placed (the first candidate inside the image if all overlap)."""
    W, H = size
    first = None
    for dx, dy in ((9, -9), (9, h + 9), (-w - 9, -9), (-w - 9, h + 9), (-w / 2, -h - 16), (-w / 2, 2 * h + 16)):
        r = (x + dx - 2, y + dy - h - 2, x + dx + w + 2, y + dy + 4)
        if r[0] < 0 or r[1] < 0 or r[2] > W or r[3] > H:
            continue
        first = first or r
        if not any(r[0] < q[2] and q[0] < r[2] and r[1] < q[3] and q[1] < r[3] for q in placed):
            first = r
            break
    if first is None:
        first = (min(max(0, x + 9), W - w - 4), min(max(h + 2, y - 9), H - 4) - h - 2, 0, 0)
    placed.append(first)
    return int(first[0] + 2), int(first[1] + h + 2)


def calibration_still(img, cam, pts, width_px=1150):
    """The reference points of one frame: measured position (green +), the surveyed point projected
    by the calibrated camera (magenta ring; orange: a held-out check point), the residual drawn
    magnified. Returns (image, magnification)."""
    world = np.array([p["world"] for p in pts], float)
    meas = np.array([p["px_used"] for p in pts], float)
    proj = cam.project(world)
    allp = np.vstack([meas, proj])
    (u0, v0), (u1, v1) = allp.min(0) - 60, allp.max(0) + 60
    H, W = img.shape[:2]
    if u1 - u0 < 480:
        c = (u0 + u1) / 2
        u0, u1 = c - 240, c + 240
    if v1 - v0 < 180:
        c = (v0 + v1) / 2
        v0, v1 = c - 90, c + 90
    u0, v0 = max(0, int(u0)), max(0, int(v0))
    u1, v1 = min(W, int(math.ceil(u1))), min(H, int(math.ceil(v1)))
    s = min(2.5, width_px / max(1, u1 - u0))
    cr = Crop(img, u0, v0, u1 - u0, v1 - v0, s, cv2.INTER_CUBIC if s > 1 else cv2.INTER_AREA)
    res = np.linalg.norm(proj - meas, axis=1)
    mag = _nice(45.0 / max(float(res.max()) * s, 1e-9))
    placed = []
    for p, m, q, r in zip(pts, meas, proj, res):
        col = MAGENTA if p.get("used", True) else ORANGE
        tip = m + mag * (q - m)
        cv2.line(cr.im, cr.ipt(*m), cr.ipt(*tip), (0, 0, 0), 3, cv2.LINE_AA, 4)
        cv2.line(cr.im, cr.ipt(*m), cr.ipt(*tip), col, 1, cv2.LINE_AA, 4)
        cr.ring(*tip, col, 3)
        cr.cross(*m, GREEN, 8, 2)
        text = f"{p['name']} {r:.2f} px"
        (tw, th), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, LABEL_SCALE, 1)
        x, y = cr.at(*m)
        org = _place_label(placed, x, y, tw, th, (cr.im.shape[1], cr.im.shape[0]))
        _outlined(cr.im, text, org, WHITE if p.get("used", True) else ORANGE, LABEL_SCALE)
    return cr.im, mag


def point_tile(img, marks, centre, half=14, scale=8):
    """A (2 half) px square around `centre` magnified `scale` x (nearest: the pixels as they are),
    with marks [(kind "cross"|"ring", u, v, colour)]."""
    cr = Crop(img, round(centre[0]) - half, round(centre[1]) - half, 2 * half + 1, 2 * half + 1, scale)
    for kind, u, v, col in marks:
        if kind == "cross":
            cr.cross(u, v, col, max(12.0, 2.2 * scale), max(4.0, 0.6 * scale))
        else:
            cr.ring(u, v, col, max(5.0, 0.9 * scale))
    return cr.im


def section_calibration(run: Run, video, conf) -> str:
    cal = run.get("calibration")
    if not cal:
        return "<h2 id=calibration>Calibration</h2><p>No calibration in this run folder.</p>"
    cam = Camera.from_dict(cal["camera"])
    c = cal["camera"]
    notes = cal.get("notes") or {}
    used = [p for p in cal["reference_points"] if p.get("used", True)]
    held = [p for p in cal["reference_points"] if not p.get("used", True)]
    cam_stated = run.case.camera is not None
    lens = notes.get("distortion_model") or (notes.get("distortion_selection") or {}).get("chosen") or "none"
    sel = notes.get("distortion_selection") or {}
    dist = [float(x) for x in c.get("dist", [])]
    lens_txt = ("ideal (no distortion)" if not any(dist) else "OpenCV k1, k2, p1, p2, k3 = "
                + ", ".join(fnum(x) for x in dist)) + f"; model {esc(lens)}"
    if sel.get("candidates"):
        crit = {"ftest": "an F-test"}.get(sel.get("criterion"), esc(sel.get("criterion", "")))
        lens_txt += (f", chosen by {crit} (α = {gnum(sel.get('alpha'))}) among "
                     + esc(", ".join(str(k.get("model", k.get("name", k))) if isinstance(k, dict) else str(k)
                                     for k in sel["candidates"])))
    pos = (c.get("pose") or {}).get("position_m")
    rows = [("method", esc(cal.get("method"))),
            ("residual", f"RMS {fnum(cal.get('rms_px'))} px, largest {fnum(cal.get('max_px'))} px over "
                         f"{len(used)} reference points; pattern: "
                         + esc((cal.get("residual_pattern") or {}).get("verdict", "–"))),
            ("focal length", f"{fnum(c['fx'])} × {fnum(c['fy'])} px"
             + (f" ± {fnum((cal.get('parameter_std') or {}).get('f'))} px" if "f" in (cal.get("parameter_std") or {})
                else "") + (" (stated in the case)" if cam_stated and "f" not in (cal.get("parameter_std") or {})
                            else " (estimated)")),
            ("principal point", f"({fnum(c['cx'])}, {fnum(c['cy'])}) px"),
            ("lens", lens_txt)]
    if pos:
        rows.append(("camera position", f"X {fnum(pos[0])} m, Y {fnum(pos[1])} m, Z {fnum(pos[2])} m (height above "
                                        "the ground plane: Z)"))
    wf = cal.get("world_frame") or {}
    if wf:
        rows.append(("world frame check", esc(wf.get("convention", wf.get("why", ""))) if wf.get("checked")
                     else esc(wf.get("why", "not checked"))))
    out = ["<h2 id=calibration>Calibration</h2>", kv(rows)]
    planes = cal.get("planes") or []
    if planes:
        out.append("<h3>Scale on each tracked point's plane</h3>")
        out.append(table(["tracked point", "distance from camera (m)", "view angle to plane (deg)", "mm per px",
                          "calibration error (mm)", "expected error (mm)"],
                         [[esc(p["track"]), fnum(p.get("depth_m")), fnum(p.get("grazing_deg")),
                           fnum(p.get("mm_per_px")), fnum(p.get("calibration_mm")), fnum(p.get("expected_error_mm"))]
                          for p in planes], num_cols=(1, 2, 3, 4, 5)))
    out.append("<h3>Reference points</h3>")
    frames = {rp.name: rp.frame for rp in run.case.reference_points}
    rows = []
    for p in cal["reference_points"]:
        r = p.get("residual_px", [float("nan")] * 2)
        rows.append([esc(p["name"]), str(frames.get(p["name"], "")), ", ".join(f"{x:g}" for x in p["world"]),
                     ", ".join(f"{x:.2f}" for x in p["px_picked"]), ", ".join(f"{x:.2f}" for x in p["px_used"]),
                     esc(p.get("refined_by", "")), f"{r[0]:+.3f}, {r[1]:+.3f}", f"{p.get('residual_norm_px', 0):.3f}",
                     "fitted" if p.get("used", True) else "held out (check)"])
    out.append(table(["point", "frame", "world X, Y, Z (m)", "picked (px)", "used (px)", "refined by",
                      "residual u, v (px)", "|residual| (px)", "role"], rows, num_cols=(1, 7)))
    if held:
        chk = notes.get("check_points_on_plane_mm") or {}
        out.append("<p>Held-out check points (not used to fit the camera): "
                   + esc("; ".join(f"{p['name']}: {p.get('residual_norm_px', 0):.3f} px"
                                   + (f", {chk[p['name']]:.1f} mm on the plane" if p["name"] in chk else "")
                                   for p in held)) + "</p>")
    else:
        out.append('<p class="muted">No held-out check points: every reference point was used to fit the camera '
                   "(state more points than the method needs to get an independent check).</p>")
    if video is not None and conf["stills"]:
        for f, pts in list(_ref_points_by_frame(run.case, cal).items())[: int(conf["calibration_frames"])]:
            if not 0 <= f < len(video):
                continue
            img = run.frame(video, video.index_of_frame(f))  # a case frame (of a clip of fields: its first)
            im, mag = calibration_still(img, cam, pts)
            out.append(figure(jpeg_uri(im), f"reference points on frame {f}",
                              f"Frame {f}: {len(pts)} reference points. Green +: the measured (picked and refined) "
                              "position; the line runs to where the calibrated camera projects the surveyed point "
                              f"(ring), magnified {mag:g}× so that it can be seen; label: the residual, not "
                              "magnified. Orange: held-out check points."))
        tiles = []
        for p in cal["reference_points"]:
            f = int(frames.get(p["name"], 0) or 0)
            if not 0 <= f < len(video):
                continue
            q = cam.project(np.array([p["world"]], float))[0]
            img = run.frame(video, video.index_of_frame(f))
            t = point_tile(img, [("cross", *p["px_picked"], YELLOW), ("cross", *p["px_used"], GREEN),
                                 ("ring", *q, MAGENTA if p.get("used", True) else ORANGE)], p["px_used"], 10, 8)
            tiles.append(figure(jpeg_uri(t, 90), f"reference point {p['name']}",
                                f"{esc(p['name'])}, frame {f}: {p.get('residual_norm_px', 0):.3f} px"))
        if tiles:
            out.append("<p>Each reference point at 8× (pixels as recorded): yellow + the pick, green + the "
                       "position used (refined), magenta ring the surveyed point projected by the calibrated camera "
                       "(not magnified: the distance between green and magenta is the residual).</p>")
            out.append('<div class="grid">' + "".join(tiles) + "</div>")
    ws = cal.get("warnings") or []
    out.append("".join(warn_box(w) for w in ws) if ws else '<div class="ok">Calibration: no warnings.</div>')
    return "".join(out)


def section_tracking(run: Run, video, conf) -> str:
    out = ["<h2 id=tracking>Tracking</h2>"]
    if not run.tracks and not run.lost:
        return out[0] + "<p>No tracks in this run folder.</p>"
    meta = run.get("tracks_meta") or {}
    reasons = (meta.get("lost_frames") or {}).get("reasons") or {}
    targets = meta.get("targets") or {}
    n_frames = len(video) if video is not None else None
    rows = []
    names = [t.name for t in run.case.track if t.name in run.tracks or t.name in run.lost]
    for n in names:
        d = run.tracks.get(n)
        k = len(d["frame"]) if d is not None else 0
        c = lost_counts(run.lost.get(n, {}))
        span = f"{int(d['frame'][0])}–{int(d['frame'][-1])}" if k else "–"
        cov = f"{k} of {n_frames} ({100 * k / n_frames:.0f} %)" if n_frames else str(k)
        tp = run.case.track_point(n)
        lost = "; ".join(f"{v} {plain(r)}" for r, v in c.items()) or "none"
        n_der = ((meta.get("derived_positions") or {}).get("counts") or {}).get(n)
        if n_der:  # not measurements: positions carried from the body's other points (tracks_derived.csv)
            lost += (f" ({n_der} of them with a position derived from the body's other points, not measured: "
                     f"{ARTIFACTS['tracks_derived']})")
        rows.append([esc(n), esc(tp.body if tp else ""), esc(targets.get(n, "")), cov, span,
                     fnum(float(np.median(d["quality"])), 3) if k else "–", esc(lost)])
    out.append(table(["point", "body", "target kind", "frames tracked (of the clip)", "tracked frames",
                      "median match quality (0–1)", "frames lost, by reason"], rows, num_cols=(5,)))
    used = sorted({r for n in names for r in run.lost.get(n, {}).values()})
    if used:
        out.append("<p>What the loss reasons mean:</p><ul>"
                   + "".join(f"<li><b>{esc(plain(r))}</b>: {esc((reasons.get(r) or {}).get('meaning', r))}</li>"
                             for r in used) + "</ul>")
    if video is not None and conf["stills"]:
        half, sc = int(conf["track_crop_px"]), float(conf["track_crop_scale"])
        pics = []
        for n in names:
            tp, d = run.case.track_point(n), run.tracks.get(n)
            if tp is not None and tp.px is not None and 0 <= int(tp.frame) < len(video):
                img = run.frame(video, video.index_of_frame(tp.frame))
                t = point_tile(img, [("cross", tp.px[0], tp.px[1], YELLOW)], tp.px, half, sc)
                pics.append(figure(jpeg_uri(t), f"{n} at its pick",
                                   f"<b>{esc(n)}</b> picked: frame {int(tp.frame)}, "
                                   f"({tp.px[0]:.2f}, {tp.px[1]:.2f}) px"))
            if d is not None and len(d["frame"]):
                f = int(d["frame"][-1])
                u, v = float(d["u"][-1]), float(d["v"][-1])
                img = run.frame(video, f)
                t = point_tile(img, [("cross", u, v, GREEN)], (u, v), half, sc)
                pics.append(figure(jpeg_uri(t), f"{n} at its last tracked frame",
                                   f"<b>{esc(n)}</b> last tracked: frame {f} (t = {float(d['t'][-1]):.4f} s), "
                                   f"({u:.2f}, {v:.2f}) px, quality {float(d['quality'][-1]):.2f}"))
        if pics:
            out.append('<div class="grid">' + "".join(pics) + "</div>")
        out.append(f'<p class="muted">Crops of {2 * half + 1} × {2 * half + 1} px at {sc:g}× (pixels as recorded); '
                   "yellow + the pick, green + the tracked position.</p>")
    ws = meta.get("warnings") or []
    out.append("".join(warn_box(w) for w in ws))
    return "".join(out)


def _png(run: Run, artifact, alt, caption):
    p = run.rd.path(artifact)
    if not p.exists():
        return ""
    return figure(data_uri(p.read_bytes(), "image/png"), alt, caption)


def section_motion(run: Run) -> str:
    mo = run.get("motion")
    out = ["<h2 id=motion>Motion</h2>"]
    if not mo:
        return out[0] + "<p>No motion fit in this run folder (motion could not fit, or was not run).</p>"
    rows = []
    for k, c in (mo.get("curves") or {}).items():
        unit = c.get("unit", "")
        sc, u = (1000.0, "mm") if unit == "m" else (1.0, unit)
        sel = c.get("selection") or {}
        margin = sel.get("margin")
        rows.append([esc(c.get("definition", k)), esc(c.get("label", c.get("model"))), str(c.get("n", "")),
                     fnum(sc * c["residual_rms"]) + f" {u}" if c.get("residual_rms") is not None else "–",
                     esc(sel.get("criterion", "").split(";")[0]) if sel else "fixed by the settings",
                     (f"{margin:.3f}×" if margin else "–")])
    out.append(table(["quantity", "model chosen", "samples", "residual RMS", "how chosen",
                      "best other model's held-out error ÷ the chosen one's"], rows, num_cols=(2, 3, 5)))
    if any(r[5] != "–" for r in rows) and (mo.get("settings") or {}).get("selection_rule") == "one_se":
        out.append('<p class="muted">Above 1: the chosen model predicts frames held out of the fit better than any '
                   "other. Below 1: another model predicted slightly better but within one standard error of it, "
                   "and the simpler model is kept (one-standard-error rule).</p>")
    out.append(_png(run, "motion_png", "measured and fitted motion",
                    "Measured (dots) and fitted (line) motion with the residuals below; the dashed line marks the "
                    "time the speed is given at."))
    cps = mo.get("check_points") or {}
    if cps:
        out.append("<h3>Check points (predicted from the fitted motion, compared with their tracks)</h3>")
        out.append(table(["point", "frames", "RMS X (mm)", "RMS Z (mm)", "largest X (mm)", "largest Z (mm)",
                          "RMS Z without the pitch (mm)"],
                         [[esc(n), str(c.get("frames", "")), fnum(c["rms_mm"].get("x")), fnum(c["rms_mm"].get("z")),
                           fnum(c["max_mm"].get("x")), fnum(c["max_mm"].get("z")),
                           fnum((c.get("rms_without_pitch_mm") or {}).get("z"))]
                          for n, c in cps.items() if "rms_mm" in c], num_cols=(1, 2, 3, 4, 5, 6)))
        out += [warn_box(f"check point {n}: {c['status']}") for n, c in cps.items() if "rms_mm" not in c]
    tm = mo.get("timing") or {}
    if tm:
        dup, drops = tm.get("duplicate_frames") or [], tm.get("drops") or []
        found = ("no duplicated or dropped frames found" if not dup and not drops else
                 f"{len(dup)} duplicated frame(s) {esc(dup)}, {len(drops)} gap(s) with dropped frames {esc(drops)}")
        retimed = "; the frames were re-timed" if tm.get("retimed") else ""
        out.append(f"<p><b>Frame timing</b>: {gnum(round(float(tm.get('fps_used', 0)), 4))} frames/s used; {found} "
                   f"(tested on {esc(tm.get('reference_point', ''))}){retimed}.</p>")
    g = mo.get("gravity_check") or {}
    out.append("<h3>Gravity check</h3>")
    if g:
        for n, r in g.items():
            msg = r.get("message") or r.get("status", "")
            out.append(warn_box(msg) if r.get("flagged") or "message" not in r else f'<div class="ok">{esc(msg)}</div>')
    else:
        st = {n: f.get("status") for n, f in (mo.get("free_bodies") or {}).items() if f.get("status")}
        out.append("<p>" + (esc("; ".join(f"{n}: {s}" for n, s in st.items())) if st else
                            "No free-flying body is tracked in this case: no gravity check was possible.") + "</p>")
    return "".join(out)


def section_speed(run: Run) -> str:
    h = headline(run)
    out = ["<h2 id=speed>Speed and its uncertainty</h2>"]
    if not h:
        return out[0] + "<p>No speed was measured.</p>"
    u = h["unc"]
    total = float(u.get("std_mps") or 0.0)
    rows = []
    for key, (name, what) in SOURCE_NAMES.items():
        if key in u and u[key] is not None:
            s = float(u[key])
            share = 100 * s * s / (total * total) if total > 0 else float("nan")
            rows.append([esc(name), esc(what), f"{s:.5f}", f"{3.6 * s:.4f}", f"{share:.1f} %"])
    if total:
        rows.append(["<b>total</b>", "quadrature sum of the above", f"<b>{total:.5f}</b>", f"<b>{3.6 * total:.4f}</b>",
                     "100 %"])
    out.append("<p>One standard deviation of the speed from each source of uncertainty; the 95 % interval above "
               "combines them. Share: fraction of the variance. The interval covers these sources at their stated "
               "sizes; it does not cover a survey, a declared plane, a frame rate or a pick that is wrong by more "
               "than stated: the calibration residuals, the tracking stills, the diagnosis and the warnings on this "
               "page are the checks on those.</p>")
    out.append(table(["source", "what was varied", "std (m/s)", "std (km/h)", "share"], rows, num_cols=(2, 3, 4)))
    mo = run.get("motion") or {}
    st = mo.get("settings") or {}
    if st:
        out.append(f'<p class="muted">Stated uncertainties (1 σ): pick {gnum(st.get("pick_sigma_px"))} px, target '
                   f'centre {gnum(st.get("centre_sigma_px"))} px, plane {gnum(1000 * st.get("plane_sigma_m", 0))} mm, '
                   f'slow tracking drift {gnum(st.get("track_bias_px"))} px correlated over '
                   f'{gnum(st.get("track_bias_frames"))} frames; calibration by '
                   f'{gnum(u.get("calibration_mc_samples"))} Monte Carlo draws.</p>')
    sp = run.get("speed") or {}
    if "between_frames" in sp:
        b = sp["between_frames"]
        lo, hi = b["ci95_mps"]
        d = interval_decimals(lo, hi)
        out.append(f"<p><b>Between frames {b['frames'][0]} and {b['frames'][1]}</b>: {fnum(b.get('distance_m'))} m in "
                   f"{fnum(b.get('time_s'))} s = {b['speed_mps']:.{d}f} m/s ({3.6 * b['speed_mps']:.{max(1, d - 1)}f} "
                   f"km/h), 95 % {lo:.{d}f} – {hi:.{d}f} m/s.</p>")
    pth = (sp.get("path") or mo.get("path") or {})
    if "heading_change_deg" in pth:
        out.append(f"<p>Heading change along the fitted path: {fnum(pth['heading_change_deg'])} deg.</p>")
    return "".join(out)


def section_diagnosis(run: Run) -> str:
    dg = run.get("diagnosis")
    out = ["<h2 id=diagnosis>Diagnosis: does the declared model explain the residuals?</h2>"]
    if not dg:
        return out[0] + "<p>diagnose was not run.</p>"
    out.append(f"<p><b>{esc(dg.get('summary', ''))}</b></p>")
    dm = dg.get("declared_model") or {}
    out.append("<h3>What the case declares</h3>" + kv([(esc(DECLARED_NAMES.get(k, plain(k))), esc(v))
                                                        for k, v in dm.items()]))
    eff = dg.get("effects") or []
    if eff:
        out.append("<h3>Effects found and added</h3>")
        out.append(table(["effect", "found", "fitted parameters", "stages re-run"],
                         [[esc(EFFECT_NAMES.get(e["name"], plain(e["name"]))), esc(LEVEL_NAMES.get(e.get("level"),
                                                                                                  e.get("level", ""))),
                           esc("; ".join(f"{plain(k)} {fnum(v) if isinstance(v, (int, float)) else v}"
                                         for k, v in (e.get("params") or {}).items())),
                           esc(", ".join(e.get("stages_rerun") or []))] for e in eff]))
    tested = dg.get("tested") or []
    if tested:
        out.append("<h3>Effects tested</h3>")
        rows = []
        for t in tested:
            te = t.get("test")
            crit = te.get("criterion", "") if isinstance(te, dict) else str(te or "")
            rows.append([esc(EFFECT_NAMES.get(t["name"], plain(t["name"]))), "yes" if t.get("claimed") else "no",
                         esc(crit)])
        out.append(table(["effect", "added", "test"], rows))
    b, a = dg.get("residual_before") or {}, dg.get("residual_after") or {}
    rows = []
    for lvl, blk in b.items():
        unit = blk.get("unit", "")
        for k, v in blk.items():
            if k in ("unit", "definition", "at") or isinstance(v, (dict, list, str)) or v is None or (
                    "ci95_mps" in blk and k.endswith("_mps")):  # a speed: one row with its interval, below
                continue
            w = (a.get(lvl) or {}).get(k)
            rows.append([esc(LEVEL_NAMES.get(lvl, lvl)), esc(plain(k)), esc(unit), fnum(v), fnum(w)])
        if "ci95_mps" in blk:
            lo, hi = blk["ci95_mps"]
            d = interval_decimals(lo, hi)
            after = a.get(lvl) or {}
            lo2, hi2 = after.get("ci95_mps", [float("nan")] * 2)
            v = next((x for k, x in blk.items() if k.endswith("_mps") and isinstance(x, (int, float))), float("nan"))
            v2 = next((x for k, x in after.items() if k.endswith("_mps") and isinstance(x, (int, float))), float("nan"))
            rows.append([esc(LEVEL_NAMES.get(lvl, lvl)), esc(f"speed {blk.get('at', '')}".strip()) + ", 95 % interval",
                         "m/s", f"{v:.{d}f} ({lo:.{d}f} – {hi:.{d}f})", f"{v2:.{d}f} ({lo2:.{d}f} – {hi2:.{d}f})"])
    if rows:
        out.append("<h3>Before → after</h3>")
        out.append(table(["level", "quantity", "unit", "declared model (before)", "with the effects (after)"], rows,
                         num_cols=(3, 4)))
    out.append(_png(run, "diagnosis_png", "diagnosis before and after", "Residuals before and after the effects."))
    return "".join(out)


def compare_stills(run: Run, video, conf) -> list[str]:
    """Frames of compare.mp4 (the simulation drawn over the video) at the impact frame, the simulated
    head-vehicle contact and the end of the compared window."""
    cp = run.get("compare") or {}
    if video is None or not run.rd.exists("compare_mp4") or not conf["stills"]:
        return []
    ev = cp.get("events_video_s") or {}
    times = np.asarray(video.times_s, float)
    want = []
    if (cp.get("clock") or {}).get("impact_frame") is not None:
        want.append((int(cp["clock"]["impact_frame"]), "the impact frame"))
    for key, what in (("sim_head_vehicle_contact", "the simulated head–vehicle contact"),
                      ("measured_motion_end", "the end of the measured motion")):
        t = ev.get(key)
        if t is not None and times[0] <= t <= times[-1]:
            want.append((int(np.argmin(np.abs(times - t))), what))
    seen, out = set(), []
    try:
        with open_video(run.rd.compare_mp4) as cv:
            for f, what in want[: int(conf["compare_stills"])]:
                if f in seen or not 0 <= f < min(len(cv), len(times)):
                    continue
                seen.add(f)
                im = frame_bgr(cv, f)
                if im.shape[1] > STILL_MAX_WIDTH_PX:
                    s = STILL_MAX_WIDTH_PX / im.shape[1]
                    im = cv2.resize(im, (STILL_MAX_WIDTH_PX, round(im.shape[0] * s)), interpolation=cv2.INTER_AREA)
                out.append(figure(jpeg_uri(im, 85), f"compare frame {f}",
                                  f"compare.mp4, frame {f} (t = {times[f]:.3f} s): {esc(what)}. The simulation "
                                  "projected through the calibrated camera, drawn over the video."))
    except VidreconError as e:
        out.append(warn_box(f"compare.mp4 could not be read for stills: {e}"))
    return out


def section_compare(run: Run, video, conf) -> str:
    cp = run.get("compare")
    if not cp:
        return ""
    out = ["<h2 id=compare>Simulation compared with the video</h2>"]
    c = cp.get("clock") or {}
    clock = c.get("definition", "").replace("offset_s", "the offset")
    out.append(f"<p><b>Clock</b>: {esc(clock)}; method {esc(c.get('method'))}, offset "
               f"{fnum(1000 * c.get('offset_s', 0))} ms"
               + (f" (σ {fnum(1000 * c['sigma_s'])} ms)" if c.get("sigma_s") else "")
               + (f"; simulated first contact − impact frame {fnum(1000 * c['first_contact_minus_impact_s'])} ms"
                  if c.get("first_contact_minus_impact_s") is not None else "") + ".</p>")
    ev = cp.get("events_video_s") or {}
    if ev:
        out.append(table(["event", "video time (s)"], [[esc(plain(k).replace("sim ", "simulated ")), fnum(v)]
                                                       for k, v in ev.items()], num_cols=(1,)))
    stills = compare_stills(run, video, conf)
    if stills:
        out.append('<div class="pair">' + "".join(stills) + "</div>")
    rows, notes = [], {}
    for n, q in (cp.get("quantities") or {}).items():
        iso = q.get("iso18571") or {}
        if iso.get("overall") is None and iso.get("note"):
            notes.setdefault(iso["note"], []).append(q.get("what", n))
        sc, u = (1000.0, "mm") if q.get("unit") == "m" else (1.0, q.get("unit", ""))
        rows.append([esc(q.get("what", n)), str(q.get("n", "")), f"{fnum(sc * q['rmse'])} {u}" if "rmse" in q else "–",
                     f"{fnum(sc * q['max_abs'])} {u}" if "max_abs" in q else "–",
                     f"{fnum(sc * q['bias'])} {u}" if "bias" in q else "–",
                     fnum(iso.get("overall")) if iso.get("overall") is not None else "–",
                     " / ".join(fnum(iso.get(k), 3) for k in ("corridor", "phase", "magnitude", "slope"))
                     if iso.get("overall") is not None else "–"])
    out.append("<h3>Simulated minus measured, and ISO/TS 18571 ratings</h3>")
    out.append(table(["quantity", "samples", "RMS error", "largest", "bias", "ISO/TS 18571 (0–1)",
                      "corridor / phase / magnitude / slope"], rows, num_cols=(1, 2, 3, 4, 5)))
    out += [f'<p class="muted">No rating for {esc(", ".join(w))}: {esc(note)}.</p>' for note, w in notes.items()]
    im = cp.get("image") or {}
    if im:
        out.append(table(["point in the image", "samples", "RMS (px)", "largest (px)", "bias u, v (px)"],
                         [[esc(d.get("what", n)), str(d.get("n", "")), fnum(d.get("rmse_px")), fnum(d.get("max_px")),
                           f"{fnum(d.get('u_bias_px'))}, {fnum(d.get('v_bias_px'))}"] for n, d in im.items()],
                         num_cols=(1, 2, 3)))
    ex = cp.get("extrapolation") or {}
    if ex.get("simulation_extrapolated_fraction") is not None:
        out.append(f"<p>{fnum(100 * ex['simulation_extrapolated_fraction'], 3)} % of the simulated time lies after the "
                   f"end of the measured vehicle motion ({fnum(ex.get('table_end_video_s'))} s); "
                   f"{fnum(100 * (ex.get('compared_extrapolated_fraction') or 0), 3)} % of the compared time.</p>")
    out.append(_png(run, "compare_png", "simulated and measured curves", "Measured and simulated curves."))
    sim = run.get("sim") or {}
    hic = ((sim.get("injury") or {}).get("whole") or {})
    if hic:
        out.append(f"<p>Simulated head injury criteria (whole run): HIC15 {fnum(hic.get('hic15'))}, HIC36 "
                   f"{fnum(hic.get('hic36'))}, peak head acceleration {fnum(hic.get('peak_acc_g'))} g, BrIC "
                   f"{fnum(hic.get('bric'))}. These rest on the assumptions listed in the warnings.</p>")
    return "".join(out)


def section_warnings(run: Run) -> str:
    ws = all_warnings(run) + [("report", w) for w in stale_inputs(run)]
    out = ["<h2 id=warnings>Every warning</h2>"]
    if not ws:
        return out[0] + '<div class="ok">No stage raised a warning.</div>'
    return out[0] + table(["stage", "warning"], [[esc(s), esc(w)] for s, w in ws])


def section_provenance(run: Run, conf) -> str:
    out = ["<h2 id=provenance>Provenance</h2>",
           "<p>Every file in the run folder (what this page was made from), its sha256 now, the tool that "
           "wrote it and the inputs it recorded.</p>"]
    rows = []
    for a in run.read:
        p = run.rd.path(a)
        prov = run.rd.provenance(a) or {}
        rec = "<br>".join(f"{esc(r)}: {esc(i.get('path'))} <span class=hash>{esc(i.get('sha256', ''))}</span>"
                          for r, i in sorted((prov.get("inputs") or {}).items()))
        if not rec:
            rec = ("documented in " + ARTIFACTS["tracks_meta"] if a in ("tracks_lost", "tracks_derived") else
                   "recorded inside the file (PNG text, MP4 comment or MCAP metadata)" if embeds_provenance(p)
                   else "none recorded in the file: its sha256 identifies it")
        tool = f"{prov.get('tool', '')} {prov.get('version', '')}".strip()
        rows.append([f"<b>{esc(p.name)}</b>" + (f" ({esc(tool)})" if tool else "")
                     + f"<br><span class=hash>{run.sha256(p)}</span>", rec])
    out.append(table(["file (written by) and its sha256 now", "inputs it recorded"], rows, "prov"))
    out.append("<h3>Settings used</h3>")
    for a in Run.JSON:
        st = (run.get(a) or {}).get("settings")
        if isinstance(st, dict) and st:
            out.append(f"<p><b>{esc(STAGE_OF[a])}</b> ({esc(ARTIFACTS[a])})</p><div class=settings>"
                       + "".join(f"<div>{esc(k)} = {esc(v)}</div>" for k, v in st.items()) + "</div>")
    out.append("<p><b>dossier</b> (this page)</p><div class=settings>"
               + "".join(f"<div>{esc(k)} = {esc(v)}</div>" for k, v in conf.items() if k not in PRINT_SETTINGS)
               + "</div>")
    return "".join(out)


def build_html(case, out_dir, conf, video=None) -> str:
    run = Run(case, out_dir)
    parts = [section_case(run, video, conf), section_calibration(run, video, conf), section_tracking(run, video, conf),
             section_motion(run), section_speed(run), section_diagnosis(run), section_compare(run, video, conf),
             section_warnings(run), section_provenance(run, conf)]
    nav = " ".join(f'<a href="#{k}">{v}</a>' for k, v in (
        ("case", "case"), ("calibration", "calibration"), ("tracking", "tracking"), ("motion", "motion"),
        ("speed", "speed"), ("diagnosis", "diagnosis"), ("compare", "comparison"), ("warnings", "warnings"),
        ("provenance", "provenance")) if f"id={k}>" in "".join(parts))
    title = f"vidrecon report: {case.path.parent.name}/{case.path.name}"
    n_warn = len(all_warnings(run))
    return ("<!DOCTYPE html>\n<html lang=en><head><meta charset=utf-8>"
            "<meta name=viewport content=\"width=device-width, initial-scale=1\">"
            "<meta http-equiv=\"Content-Security-Policy\" content=\"default-src 'none'; img-src data:; "
            "style-src 'unsafe-inline'\">"
            f"<meta name=generator content=\"vidrecon {esc(__version__)}\"><title>{esc(title)}</title>"
            f"<style>{CSS}</style></head><body><main>"
            f"<h1>{esc(title)}</h1><p class=muted>What was measured, how, how sure, and from which inputs. "
            f"vidrecon {esc(__version__)}; {n_warn} warning{'s' if n_warn != 1 else ''} "
            "(listed under “Every warning”).</p>"
            f"<nav>{nav}</nav>" + section_headline(run) + "".join(parts) + "</main></body></html>\n")


# --------------------------------------------------------------------------------------------
# PDF through headless Chromium
# --------------------------------------------------------------------------------------------
def find_chromium(setting: str = "") -> str | None:
    """The Chromium/Chrome executable: the setting (a path or a name on PATH), else the first of
    CHROMIUM_NAMES on PATH, else None."""
    if setting:
        return shutil.which(setting) or (setting if os.access(setting, os.X_OK) else None)
    return next((p for p in (shutil.which(n) for n in CHROMIUM_NAMES) if p), None)


def pdf_page_count(path) -> int:
    """Pages of a PDF (its /Type /Page objects)."""
    return len(re.findall(rb"/Type\s*/Page(?![a-zA-Z])", Path(path).read_bytes()))


def _fixed_pdf(data: bytes, seed: bytes) -> bytes:
    """Chromium's PDF with its creation/modification dates and document ID replaced by fixed values of
    the same length (byte offsets, hence the cross-reference table, stay valid)."""
    fixed = b"D:20000101000000Z00'00'"
    data = re.sub(rb"(/(?:CreationDate|ModDate)\s*)\((D:[^)]*)\)",
                  lambda m: m.group(1) + b"(" + (fixed + b"0" * len(m.group(2)))[: len(m.group(2))] + b")", data)
    h = hashlib.sha256(seed).hexdigest().encode()
    return re.sub(rb"(/ID\s*\[\s*)<([0-9A-Fa-f]+)>\s*<([0-9A-Fa-f]+)>",
                  lambda m: m.group(0).replace(m.group(2), (h * 4)[: len(m.group(2))])
                  .replace(m.group(3), (h[::-1] * 4)[: len(m.group(3))]), data)


def print_pdf(html_path, pdf_path, conf) -> Path:
    """report.pdf: html_path printed by headless Chromium (A4, the page's print CSS). A missing
    Chromium or a failed print is one VidreconError naming the fix."""
    exe = find_chromium(conf.get("chromium", ""))
    if exe is None:
        raise VidreconError(
            f"{Path(pdf_path).name}: Chromium not found (looked for "
            + (f"'{conf['chromium']}'" if conf.get("chromium") else ", ".join(CHROMIUM_NAMES) + " on PATH")
            + f"); {Path(html_path).name} was written: install Chromium (apt-get install chromium) or set "
            "[dossier] chromium = \"/path/to/chrome\", or print the page from a browser")
    html_path = Path(html_path).resolve()
    with tempfile.TemporaryDirectory(prefix="vidrecon-chromium-") as prof, atomic_path(pdf_path) as tmp:
        cmd = [exe, "--headless", "--disable-gpu", "--no-first-run", "--no-default-browser-check",
               "--disable-background-networking", "--disable-component-update", "--disable-sync",
               "--disable-extensions", f"--user-data-dir={prof}", "--no-pdf-header-footer",
               f"--print-to-pdf={tmp}", html_path.as_uri()]
        if hasattr(os, "geteuid") and os.geteuid() == 0:
            cmd.insert(1, "--no-sandbox")  # Chromium refuses to run as root with its sandbox
        try:
            r = subprocess.run(cmd, capture_output=True, text=True, timeout=float(conf["pdf_timeout_s"]))
        except subprocess.TimeoutExpired:
            raise VidreconError(f"{Path(pdf_path).name}: Chromium did not finish printing within "
                                f"{conf['pdf_timeout_s']} s ([dossier] pdf_timeout_s)") from None
        data = Path(tmp).read_bytes() if Path(tmp).exists() else b""
        if r.returncode != 0 or not data.startswith(b"%PDF"):
            last = (r.stderr or "").strip().splitlines()[-1:] or ["no output"]
            raise VidreconError(f"{Path(pdf_path).name}: Chromium ({exe}) could not print {html_path.name} "
                                f"(exit {r.returncode}: {last[0][:200]}); {html_path.name} was written")
        Path(tmp).write_bytes(_fixed_pdf(data, html_path.read_bytes()))
    return Path(pdf_path)


# --------------------------------------------------------------------------------------------
def main(conf: dict | None, case_path, out_dir, video=None) -> Path:
    """Write report.html (and report.pdf when conf["pdf"]) into out_dir from the run folder's
    artifacts; returns report.html's path."""
    case = load_case(case_path)
    conf = conf or stage_config("dossier", case.config)
    rd = RunDir(out_dir)
    if not rd.exists("calibration") and not rd.exists("tracks"):
        raise VidreconError(f"{rd.root}: no calibration.json or tracks.csv: run calibrate and track (or `vidrecon "
                            "run`) before the report")
    own = None
    if video is None and conf["stills"]:
        try:
            video = own = open_case_video(case)
        except VidreconError:
            video = None  # the page says what it could not show
    try:
        page = build_html(case, out_dir, conf, video)
    finally:
        if own is not None:
            own.close()
    write_bytes_atomic(rd.report_html, page.encode())
    if conf["pdf"]:
        print_pdf(rd.report_html, rd.report_pdf, conf)
    return rd.report_html


def settings_from_args(args) -> dict:
    return {"pdf": True} if getattr(args, "pdf", False) else {}


def describe(path, args) -> str:
    rd = RunDir(Path(path).parent)
    s = f"wrote {path} ({Path(path).stat().st_size / 1e6:.1f} MB, self-contained)"
    if getattr(args, "pdf", False) and rd.report_pdf.exists():
        s += f" and {rd.report_pdf} ({pdf_page_count(rd.report_pdf)} pages)"
    return s


PDF_HELP = "also print report.pdf from report.html through headless Chromium"


def add_pdf_option(sp):
    sp.add_argument("--pdf", action="store_true", help=PDF_HELP)


def register(sub):
    sp = stage_command(sub, "dossier", main, describe, settings_from_args)
    add_pdf_option(sp)
