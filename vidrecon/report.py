"""Stage `report`: pictures of a run for people who would rather look than read.

  overlay.mp4  the video (in colour when the source has colour) with tracked points (green crosses,
               names), the fitted reference-point motion reprojected (magenta circle), lost points
               where the tool has a basis for a position (red dashed, "predicted") or else listed,
               a legend, a scale bar and the inputs (sha256), frame and time; sized by the frame
               height (vidrecon.draw); H.264 via PyAV
  motion.png   measured vs fitted X, Z and pitch of the reference point (a case with a vehicle
               block) or the distance along the fitted path (without one), with residuals (mm,
               deg) and the speed (at impact, or at the stated time) with its 95 % interval
"""
from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from vidrecon import dossier, draw
from vidrecon.case import load_case
from vidrecon.colour import display_frames
from vidrecon.commands import run_stage_command, stage_command
from vidrecon.config import stage_config
from vidrecon.curves import CurveFunction
from vidrecon.errors import VidreconError
from vidrecon.outputs import atomic_path, provenance
from vidrecon.rundir import RunDir
from vidrecon.speedpoint import pitch_series, speed_label
from vidrecon.video import frame_window, open_case_video, write_video

# overlay.mp4 encoding (docs/performance.md). "auto": a short clip of small frames (up to
# OVERLAY_MEDIUM_MAX_FRAMES frames of up to OVERLAY_MEDIUM_MAX_PX, e.g. the bundled samples, whose
# overlay keeps its bytes) is encoded at x264 medium on one thread with FFmpeg's (swscale) colour
# conversion; anything larger or longer at veryfast on OVERLAY_LARGE_THREADS x264 frame threads with
# OpenCV's conversion. Measured per 1920x1080 frame: medium ~60 ms, veryfast ~25 ms on one thread and
# ~15 ms on two (the file is no larger at crf 20; a fixed thread count gives the same bytes on any
# machine), conversion ~7 ms (swscale) against ~1 ms (OpenCV); veryfast's lookahead (10 frames) and
# single reference frame also need less memory. OVERLAY_LOOKAHEAD_MB caps the lookahead's memory
# (MiB; medium's 40 frames fit up to 1280x720).
OVERLAY_PRESET = "auto"
OVERLAY_MEDIUM_MAX_PX = 1280 * 720
OVERLAY_MEDIUM_MAX_FRAMES = 400
OVERLAY_LARGE_PRESET = "veryfast"
OVERLAY_LARGE_THREADS = 2
OVERLAY_LOOKAHEAD_MB = 140


def overlay_encoding(width: int, height: int, n_frames: int | None = None, preset: str = OVERLAY_PRESET) -> dict:
    """x264 preset, threads and BGR -> YUV conversion (write_video's `convert`) of overlay.mp4 for
    a clip of n_frames frames of width x height px ("auto": see OVERLAY_PRESET; n_frames None:
    by the frame size alone). Another preset: that preset, one thread, swscale."""
    small = width * height <= OVERLAY_MEDIUM_MAX_PX and (n_frames is None or n_frames <= OVERLAY_MEDIUM_MAX_FRAMES)
    if preset != "auto" or small:
        return {"preset": "medium" if preset == "auto" else preset, "threads": 1, "convert": "swscale"}
    return {"preset": OVERLAY_LARGE_PRESET, "threads": OVERLAY_LARGE_THREADS, "convert": "opencv"}


def _fits(motion):
    """Callable curves of motion.json, whatever model won (polynomial, spline, braking, ...)."""
    return {k: CurveFunction(c) for k, c in motion.get("curves", {}).items()}


def lost_positions(case, tracks, lost, size, max_frames: int, fit_px=None, fit_frames=None, ref=None) -> dict:
    """{frame: [(name, u, v, reason, basis)]} for every lost frame (tracks_lost.csv): where the tool
    has a reason to put the point (px, OpenCV convention) and that reason (basis):
      fitted        the motion reference point inside its tracked span: the fitted model's position
      static        a point declared static (body "static"): the median of its rows
      interpolated  a gap of at most max_frames frames between two rows: linear in frame number
      extrapolated  at most max_frames frames after a row: constant velocity of its last two rows
    Anything else (before the first row, a long loss, a position outside the size = (width,
    height) px frame) has u = v = basis = None: listed by name and reason, not drawn at a guess."""
    body = {t.name: t.body for t in case.track}
    out = {}
    for n, fl in (lost or {}).items():
        d = tracks.get(n)
        fr = np.asarray(d["frame"], int) if d is not None else np.zeros(0, int)
        for f, why in sorted(fl.items()):
            f, pos, basis = int(f), None, None
            j = int(np.searchsorted(fr, f))
            if n == ref and fit_px is not None and fit_frames[0] <= f <= fit_frames[1]:
                pos, basis = fit_px[f], "fitted"
            elif len(fr) and body.get(n) == "static":
                pos, basis = (np.median(d["u"]), np.median(d["v"])), "static"
            elif 0 < j < len(fr) and fr[j] - fr[j - 1] - 1 <= max_frames:
                a = (f - fr[j - 1]) / (fr[j] - fr[j - 1])
                pos = ((1 - a) * d["u"][j - 1] + a * d["u"][j], (1 - a) * d["v"][j - 1] + a * d["v"][j])
                basis = "interpolated"
            elif j >= 2 and f - fr[j - 1] <= max_frames:
                k = (f - fr[j - 1]) / (fr[j - 1] - fr[j - 2])
                pos = (d["u"][j - 1] + k * (d["u"][j - 1] - d["u"][j - 2]),
                       d["v"][j - 1] + k * (d["v"][j - 1] - d["v"][j - 2]))
                basis = "extrapolated"
            if pos is not None and not (np.all(np.isfinite(pos)) and 0 <= pos[0] <= size[0] - 1
                                        and 0 <= pos[1] <= size[1] - 1):
                pos = basis = None
            u, v = (float(pos[0]), float(pos[1])) if pos is not None else (None, None)
            out.setdefault(f, []).append((n, u, v, why, basis))
    return out


def scale_at(case, cam, tracks, ref=None):
    """(px per metre, note) of a horizontal image line at the tracked point ref (default the first
    tracked) on its plane, at its median image position: what overlay.mp4's scale bar shows. None
    when no tracked point has a plane the line of sight meets."""
    names = ([ref] if ref else []) + [t.name for t in case.track if t.name != ref]
    planes = {t.name: t.plane for t in case.track}
    for n in names:
        d = tracks.get(n)
        if d is None or not len(d["u"]) or n not in planes:
            continue
        u, v = float(np.median(d["u"])), float(np.median(d["v"]))
        try:
            W = cam.backproject_to_plane(np.array([[u - 5.0, v], [u + 5.0, v]]), planes[n])
        except VidreconError:
            continue
        m = float(np.linalg.norm(W[1] - W[0]))
        depth = float(cam.depth(W.mean(axis=0, keepdims=True))[0])
        if m > 0 and np.isfinite(m) and depth > 0:
            return 10.0 / m, f"on the plane of {n}, {depth:.1f} m from the camera"
    return None


OVERLAY_MODES = ("window", "all", "none")


def overlay_range(video, tracks, mode: str = "window", margin_s: float = 1.0) -> tuple[int, int]:
    """(first, last) frame overlay.mp4 (and run.mcap's images) show: "window" = the tracked window
    (first to last frame with a row in tracks.csv, any point) plus margin_s s on each side
    (vidrecon.video.frame_window); "all" = every frame."""
    if mode == "all":
        return 0, len(video) - 1
    tracked = np.unique(np.concatenate([np.asarray(d["frame"], int) for d in tracks.values()] or [np.zeros(0, int)]))
    return frame_window(video.times_s, tracked, margin_s)


def overlay(case, video, cam, tracks, motion, path, fps_out=None, comment=None, lost=None, preset=OVERLAY_PRESET,
            lookahead_mb=OVERLAY_LOOKAHEAD_MB, prov=None, predict_max_frames=5, frames=None):
    """overlay.mp4: overlay_frames encoded as they are drawn (H.264, overlay_encoding); `frames` =
    (first, last) frame index shown (default every frame, see overlay_range)."""
    lo, hi = frames if frames is not None else (0, len(video) - 1)
    drawn = (im for _, im in overlay_frames(case, video, cam, tracks, motion, lost, prov, predict_max_frames,
                                            (lo, hi), reuse=True))  # write_video is done with each frame
    with atomic_path(path) as tmp:
        write_video(tmp, drawn, fps_out or min(video.fps, 50.0), crf=20,
                    metadata={"comment": comment} if comment else None, lookahead_mb=lookahead_mb,
                    **overlay_encoding(*video.size, hi - lo + 1, preset))
    return path


def overlay_frames(case, video, cam, tracks, motion, lost=None, prov=None, predict_max_frames=5, frames=None,
                   reuse=False):
    """Yield (index, BGR image) of every frame (or of frames = (first, last)) with the tracked
    points (green, named), the fitted reference point (magenta, inside its tracked span), lost
    points at a position the tool has a reason for (red dashed, "predicted", see lost_positions)
    or else listed with their reason; a legend, a scale bar (metres on the tracked point's plane)
    and the inputs (case, video with sha256, version, fps, frame, time). Sizes scale with the
    frame height (vidrecon.draw). `reuse`: every frame is drawn into the same array (the one
    yielded before is overwritten), for a consumer done with a frame before it asks for the next
    (write_video): no fresh frame-sized buffer per frame (each a new mapping under the fixed mmap
    threshold, vidrecon.video.fix_malloc_threshold: ~1.9 ms of a 1280x720 frame, 0.1 ms reused)."""
    fits = _fits(motion) if motion else {}
    ref = motion.get("reference_point") if motion else None
    fit_px = fit_frames = None
    if ref and case.vehicle and "x" in fits and "z" in fits and len(tracks[ref]["frame"]):
        d = tracks[ref]
        W = np.column_stack([fits["x"](video.times_s), np.full(len(video), np.median(d["y"])),
                             fits["z"](video.times_s)])
        fit_px = cam.project(W)
        fit_frames = (int(d["frame"][0]), int(d["frame"][-1]))
    by_frame = {}
    for n, d in tracks.items():
        for j, f in enumerate(d["frame"]):
            by_frame.setdefault(int(f), []).append((n, d["u"][j], d["v"][j]))
    size = video.size
    st = draw.Style.for_frame(size[1])
    gone = lost_positions(case, tracks, lost or {}, size, predict_max_frames, fit_px, fit_frames, ref)
    prov = prov or provenance({"case": case.path, "video": case.video})
    head = [(s, draw.WHITE_BGR) for s in draw.inputs_lines(prov, video.fps)]
    tfmt = draw.time_format(video.fps)

    def frame_line(i):
        return f"frame {i}  t = {tfmt.format(float(video.times_s[i]))} s"

    nopos = [(n, w) for g in gone.values() for n, u, _, w, _ in g if u is None]
    most = max((sum(u is None for _, u, *_ in g) for g in gone.values()), default=0)  # listed in one frame
    widest = head + [(frame_line(len(video) - 1), draw.WHITE_BGR)] + [(f"  {n}: {w}", 0) for n, w in nopos]
    box_w = draw.box_size(widest + [("lost (no position):", 0)], st)[0]
    box_h = draw.box_size(head + [("x", 0)] * (1 + (most + 1 if most else 0)), st)[1]
    legend = [draw.LEGEND_TRACKED] + ([draw.LEGEND_FITTED] if fit_px is not None else [])
    if any(u is not None for g in gone.values() for _, u, *_ in g):
        legend.append(draw.LEGEND_PREDICTED)
    scale = scale_at(case, cam, tracks, ref)
    sizes = [(box_w, box_h), draw.box_size(legend, st)]
    if scale:
        sizes.append(draw.scale_bar_size(scale[0], size[0], st, scale[1]))
    pts = [np.column_stack([d["u"], d["v"]]) for d in tracks.values() if len(d["u"])]
    if fit_px is not None:
        pts.append(fit_px[fit_frames[0]:fit_frames[1] + 1])
    corners = draw.choose_corners(sizes, np.concatenate(pts) if pts else np.zeros((0, 2)), (size[1], size[0]), st)

    lo, hi = frames if frames is not None else (0, len(video) - 1)
    buf = None
    for i, img in display_frames(video, lo, hi + 1):
        if img.ndim == 3:
            im = img.copy() if buf is None or buf.shape != img.shape else buf
            if im is buf:
                np.copyto(buf, img)
        else:
            im = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR, dst=buf if buf is not None and buf.shape[:2] == img.shape
                              else None)
        if reuse:
            buf = im
        lab = draw.Labels(im, st)
        here = gone.get(i, [])
        lines = head + [(frame_line(i), draw.WHITE_BGR)]
        unplaced = [(f"  {n}: {why}", draw.RED_BGR) for n, u, _, why, _ in here if u is None]
        if unplaced:
            lines += [("lost (no position):", draw.RED_BGR)] + unplaced
        boxes = [(lines, box_w), (legend, None)]
        for (ln, w), c in zip(boxes, corners):
            bs = draw.box_size(ln, st)
            lab.block(draw.text_box(im, ln, draw.corner_origin(c, (max(bs[0], w or 0), bs[1]), im.shape, st), st,
                                    width=w))
        if scale:
            lab.block(draw.scale_bar(im, scale[0], draw.corner_origin(corners[2], sizes[2], im.shape, st), st,
                                     scale[1]))
        named = []
        for n, u, v in by_frame.get(i, []):
            lab.mark("tracked", (u, v), draw.GREEN_BGR)
            named.append((n, (u, v), draw.GREEN_BGR))
        if fit_px is not None and fit_frames[0] <= i <= fit_frames[1]:
            lab.mark("fitted", fit_px[i], draw.MAGENTA_BGR)
        for n, u, v, why, basis in here:
            if u is not None:
                lab.mark("predicted", (u, v), draw.RED_BGR)
                named.append((f"{n} predicted ({basis}): {why}", (u, v), draw.RED_BGR))
        for txt, p, col in named:
            lab.label(txt, p, col)
        yield i, im


def plot_panels(case, tracks, motion) -> list[dict]:
    """What motion.png draws: per panel the measured series, the fitted curve at the same times,
    the residual scale and labels. A case with a vehicle block: world X, Z of the reference point
    and the pitch; without one: the distance along the fitted path (what motion fitted)."""
    fits = _fits(motion)
    ref = motion["reference_point"]
    panels = []

    def panel(key, t, y, label, scale, unit):
        t, y = np.asarray(t, float), np.asarray(y, float)
        c = motion["curves"][key]
        panels.append({"key": key, "t": t, "y": y, "fit": fits[key](t), "label": label, "scale": scale, "unit": unit,
                       "model": c.get("label", c["model"])})

    if "path" in motion:  # no vehicle block: the x curve fits the distance along the path
        pth = motion["path"]
        panel("x", pth["t_s"], pth["distance_m"], f"distance of {ref} along its path (m)", 1000.0, "mm")
        return panels
    d = tracks[ref]
    panel("x", d["t"], d["x"], f"X of {ref} (m)", 1000.0, "mm")
    if "z" in fits:
        panel("z", d["t"], d["z"], f"Z of {ref} (m)", 1000.0, "mm")
    if "pitch" in fits and case.vehicle and case.vehicle.get("pitch_pair"):
        tp, th, _ = pitch_series(tracks, case.vehicle["pitch_pair"])
        th_deg = np.degrees(th)
        th_deg = th_deg - (th_deg[0] - fits["pitch"](tp[0]))  # same zero as the fit
        panel("pitch", tp, th_deg, "pitch (deg, nose down +)", 1.0, "deg")
    return panels


def motion_plot(case, tracks, motion, path, comment=None):
    # lazy import: matplotlib (~0.5 s) only when a figure is drawn
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = plot_panels(case, tracks, motion)
    fig, axes = plt.subplots(2, len(panels), figsize=(max(6.0, 4.2 * len(panels)), 5.5), squeeze=False,
                             gridspec_kw={"height_ratios": [3, 1]})
    t_speed = motion.get("speed_t_s", motion.get("t_impact_s"))
    at_impact = motion.get("speed_at", "impact" if motion.get("impact_frame") is not None else "t") == "impact"
    for j, p in enumerate(panels):
        ax, axr = axes[0, j], axes[1, j]
        ax.plot(p["t"], p["y"], ".", ms=3, color="0.35", label="measured")
        ax.plot(p["t"], p["fit"], "-", color="m", lw=1.2, label=f"fit ({p['model']})")
        ax.set_ylabel(p["label"])
        axr.plot(p["t"], (p["y"] - p["fit"]) * p["scale"], ".", ms=2, color="0.35")
        axr.axhline(0, color="m", lw=0.8)
        axr.set_ylabel(f"residual ({p['unit']})")
        axr.set_xlabel("t (s)")
        if t_speed is not None:
            ax.axvline(t_speed, color="r", lw=0.8, ls="--", label="impact" if at_impact else "speed at t")
        ax.legend(fontsize=8)
    lo, hi = motion["speed_ci95_mps"]
    v = motion.get("speed_mps", motion.get("speed_at_impact_mps"))
    fig.suptitle(f"{case.path.parent.name}: {motion['reference_point']} {speed_label(motion)}: {v:.3f} m/s "
                 f"({3.6 * v:.1f} km/h), 95% [{lo:.3f}, {hi:.3f}]", fontsize=10)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110,
                    metadata={"Software": None, **({"Comment": comment} if comment else {})})
    plt.close(fig)
    return path


def main(conf: dict | None, case_path, out_dir, video=None) -> Path:
    """Write overlay.mp4 and motion.png into out_dir; returns the overlay's path."""
    case = load_case(case_path)
    conf = conf or stage_config("report", case.config)
    rd = RunDir(out_dir)
    cam = rd.camera()
    tracks = rd.read_tracks()
    motion = rd.read_motion() if rd.motion.exists() else None
    # provenance and the settings used, as a PNG text chunk / MP4 comment tag
    prov = provenance({"case": case.path, "video": case.video, "calibration": rd.calibration, "tracks": rd.tracks,
                       **({"motion": rd.motion} if motion else {})})
    comment = json.dumps({"provenance": prov, "settings": conf}, sort_keys=True)
    if motion and conf["plot"]:
        motion_plot(case, tracks, motion, rd.motion_png, comment)
    mode = conf["overlay"]
    if mode not in OVERLAY_MODES:
        raise VidreconError(f"config.report.overlay: {mode!r}; must be one of {', '.join(OVERLAY_MODES)}")
    if mode == "none":
        return rd.motion_png
    video = video or open_case_video(case)
    return overlay(case, video, cam, tracks, motion, rd.overlay, conf["overlay_fps"] or None, comment,
                   rd.read_tracks_lost(), prov=prov, predict_max_frames=int(conf["predict_max_frames"]),
                   frames=overlay_range(video, tracks, mode, float(conf["overlay_margin_s"])))


def register(sub):
    sp = stage_command(sub, "report", main,
                       lambda path, args: f"wrote {path} and {RunDir(args.out).motion_png}")
    dossier.add_pdf_option(sp)
    pictures = sp.get_default("func")

    def pictures_then_page(args):  # the page shows the pictures just drawn
        pictures(args)
        return run_stage_command("dossier", dossier.main, dossier.describe, args, dossier.settings_from_args)

    sp.set_defaults(func=pictures_then_page)
