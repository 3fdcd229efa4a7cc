"""Stage `track`: follow every picked point through the clip, sub-pixel, frame by frame.

Per point and frame, forwards and backwards in time from the pick (all points of a frame at once):

1. predict: pyramidal Lucas-Kanade (Bouguet 2000) from the previous frame, seeded with the
   current velocity, kept only if tracking back lands within `fb_max_px` of where it started
   (forward-backward consistency, Kalal, Mikolajczyk & Matas 2010); otherwise constant velocity
   in px/frame with a wider search;
2. measure: normalised cross-correlation of the current template in a small window around the
   prediction, 2-D parabolic peak fit;
3. anchor (drift control): a quadrant (X-corner) target moves to the saddle point of the smoothed
   image (vidrecon.subpixel.saddle_refine, rotation invariant); a texture target is re-aligned to
   the first template with an affine ECC warp (Evangelidis & Psarakis 2008). The template is then
   re-cut at the anchored position, so it follows rotation and scale without accumulating drift;
4. check: NCC >= `min_ncc`; quadrant: saddle strength, point symmetry of the image around the
   centre (an occluder's edge breaks it before it biases the saddle) and agreement with the
   Lucas-Kanade prediction; texture: ECC correlation with the first template. A failed frame is
   reported lost and gives no row; the point is searched for again around its extrapolated
   position in a growing window, and re-acquired only when the stricter `reacquire_ncc` and all
   checks pass and no other point sits there.

Repeated tracking (seed 000, Appendix B: "tracked three times and averaged"): `repeats` runs,
run 0 from the pick, the others from the pick moved by N(0, `pick_perturb_px`) and with the
fit windows varied by `vary_windows`; per frame the runs that found the point are averaged
(runs more than `outlier_px` from their median are dropped) and their spread is written.

tracks.csv: name,frame,t,u,v,x,y,z,quality,u_std,v_std,n_runs,target (plain CSV, one header line)
  u, v px OpenCV convention (mean over runs); t s from the first frame; x, y, z world m on the
  point's declared plane; quality 0..1 = NCC peak x anchor score (point symmetry for quadrant
  targets, ECC correlation for texture targets), mean over runs; u_std, v_std px = standard
  deviation over the runs that found the point in that frame (nan for a single run); n_runs =
  how many runs were averaged; target = the target kind tracked (quadrant | texture).
tracks.meta.json (sidecar): provenance (tool version, input sha256), column units, settings used.
"""
from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from vidrecon.case import load_case
from vidrecon.config import stage_config
from vidrecon.errors import VidreconError
from vidrecon.outputs import provenance
from vidrecon.rundir import TRACK_COLUMNS, RunDir
from vidrecon.subpixel import point_symmetry, saddle_refine
from vidrecon.video import open_video

HEADER = TRACK_COLUMNS


@dataclass
class Sample:
    """One point in one frame: u, v px; quality 0..1; spread over runs (px, nan for one run)."""

    frame: int
    u: float
    v: float
    quality: float
    u_std: float = float("nan")
    v_std: float = float("nan")
    n_runs: int = 1


# --- measurements ------------------------------------------------------------------------------


def _patch(img, p, r):
    """(2r+1)^2 float32 patch of `img` centred at sub-pixel p (bilinear)."""
    return cv2.getRectSubPix(img, (2 * r + 1, 2 * r + 1), (float(p[0]), float(p[1])), patchType=cv2.CV_32F)


def _ncc_peak(img, tmpl, centre, search, nearest_above=None):
    """Best NCC match of `tmpl` with its centre within `search` px of `centre`; (p, score) or
    (None, -1). With `nearest_above`, the local NCC maximum nearest to `centre` among those
    scoring at least that much (in a wide search, several identical targets may be in view)."""
    h, w = img.shape
    r = tmpl.shape[0] // 2
    cx, cy = int(round(centre[0])), int(round(centre[1]))
    x0, x1 = max(0, cx - search - r), min(w, cx + search + r + 1)
    y0, y1 = max(0, cy - search - r), min(h, cy + search + r + 1)
    if x1 - x0 < 2 * r + 3 or y1 - y0 < 2 * r + 3:
        return None, -1.0
    res = cv2.matchTemplate(img[y0:y1, x0:x1].astype(np.float32), tmpl, cv2.TM_CCOEFF_NORMED)
    _, score, _, (j, i) = cv2.minMaxLoc(res)
    if nearest_above is not None and score >= nearest_above:
        peaks = np.argwhere((res >= nearest_above) & (res >= cv2.dilate(res, np.ones((3, 3), np.uint8))))
        d = np.hypot(peaks[:, 1] + x0 + r - centre[0], peaks[:, 0] + y0 + r - centre[1])
        i, j = peaks[int(np.argmin(d))]
        score = float(res[i, j])
    dx = dy = 0.0
    if 0 < j < res.shape[1] - 1:
        a, b, c = res[i, j - 1], res[i, j], res[i, j + 1]
        den = a - 2 * b + c
        dx = 0.5 * (a - c) / den if den < 0 else 0.0
    if 0 < i < res.shape[0] - 1:
        a, b, c = res[i - 1, j], res[i, j], res[i + 1, j]
        den = a - 2 * b + c
        dy = 0.5 * (a - c) / den if den < 0 else 0.0
    return np.array([x0 + j + r + dx, y0 + i + r + dy]), float(score)


def _ecc_to_reference(img, ref, p, lin, margin=6):
    """Align the first template to the image near p with an affine ECC warp (Evangelidis &
    Psarakis 2008), so a texture target's position stays tied to the original pick instead of
    drifting with template updates. Returns (p, linear part, correlation) or (None, lin, 0)."""
    r = ref.shape[0] // 2
    x0, y0 = int(round(p[0])) - r - margin, int(round(p[1])) - r - margin
    n = 2 * (r + margin) + 1
    h, w = img.shape
    if x0 < 0 or y0 < 0 or x0 + n > w or y0 + n > h:
        return None, lin, 0.0
    patch = img[y0 : y0 + n, x0 : x0 + n].astype(np.float32)
    # warp maps template coords to patch coords; the template centre (r, r) goes to p - (x0, y0)
    c = np.array([r, r], np.float32)
    t = (np.asarray(p, np.float32) - [x0, y0]) - lin @ c
    W = np.column_stack([lin, t]).astype(np.float32)
    try:
        cc, W = cv2.findTransformECC(ref, patch, W, cv2.MOTION_AFFINE,
                                     (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 50, 1e-5), None, 1)
    except cv2.error:
        return None, lin, 0.0
    q = W[:, :2] @ c + W[:, 2] + [x0, y0]
    return q.astype(float), W[:, :2].copy(), float(cc)


def _saddle_at(img, p, sigma_px, radius_px, max_shift_px):
    """Saddle refinement on a smoothed region of interest around p: (q, strength) or (None, 0)."""
    R = 16
    h, w = img.shape
    x0, y0 = int(p[0]) - R, int(p[1]) - R
    if x0 < 0 or y0 < 0 or x0 + 2 * R + 1 > w or y0 + 2 * R + 1 > h:
        return None, 0.0
    roi = cv2.GaussianBlur(img[y0 : y0 + 2 * R + 1, x0 : x0 + 2 * R + 1].astype(np.float32), (0, 0), sigma_px)
    q, s = saddle_refine(roi, np.asarray(p, float) - [x0, y0], radius=radius_px, max_shift=max_shift_px)
    if q is None:
        return None, 0.0
    return q + [x0, y0], s


def locate_saddle(img, p, conf, sigma=None, radius=None):
    """The X-corner nearest a pick: saddle refinement started from p and from a 1 px grid of
    points up to 2 px around it at the tracking scale, and once at a coarser scale (wider basin), keeping the
    most point-symmetric saddle within `pick_search_px` of p (the centre of a quadrant target is
    its centre of symmetry; the T-junctions at a foreshortened target's rim give spurious
    saddles). A hand pick is often ~1 px off, more than the basin of a small or strongly
    foreshortened target. Returns (q, strength) or (None, 0)."""
    sigma = sigma or conf["saddle_sigma_px"]
    radius = radius or conf["saddle_radius_px"]
    p = np.asarray(p, float)
    starts = [p + [dx, dy] for dy in (0, -1, 1, -2, 2) for dx in (0, -1, 1, -2, 2)]
    qc, _ = _saddle_at(img, p, max(1.5, sigma), max(3.0, radius), 3.0)
    if qc is not None:
        starts.append(qc)
    best, best_s, best_sym = None, 0.0, -np.inf
    for st in starts:
        q, s = _saddle_at(img, st, sigma, radius, 2.0)
        if q is None or s < conf["saddle_min_strength"] or np.hypot(*(q - p)) > conf["pick_search_px"]:
            continue
        sym = point_symmetry(img, q, conf["symmetry_radius_px"])
        if sym > best_sym + 1e-3 or (abs(sym - best_sym) <= 1e-3 and s > best_s):
            best, best_s, best_sym = q, s, sym
    return best, best_s


def classify_target(img, p, conf):
    """('quadrant', saddle point) when an X-corner target is found near p, else ('texture', p).

    A quadrant target is a strong saddle that is also point-symmetric about it; real-world
    features (a head, a wheel, a kerb) often have a saddle-like spot but are not symmetric."""
    q, s = locate_saddle(img, p, conf)
    if (
        q is not None
        and s >= conf["saddle_min_strength"]
        and point_symmetry(img, q, conf["symmetry_radius_px"]) >= conf["classify_min_symmetry"]
    ):
        return "quadrant", q
    return "texture", np.asarray(p, float)


# --- one run of one point in one direction -------------------------------------------------------


@dataclass
class _Run:
    name: str
    run: int
    kind: str
    direction: int
    start: int
    r: int  # template radius px
    saddle_sigma: float
    saddle_radius: float
    ref: np.ndarray  # first template (float32)
    tmpl: np.ndarray  # current template
    pos: np.ndarray
    sym_ref: float
    vel: np.ndarray = field(default_factory=lambda: np.zeros(2))
    lin: np.ndarray = field(default_factory=lambda: np.eye(2, dtype=np.float32))
    gap: int = 0  # consecutive lost frames
    seg: int = 0  # index of the current run of consecutive found frames
    # segment -> px from the extrapolated position where it was re-acquired
    reacquired: dict = field(default_factory=dict)
    seg_of: dict = field(default_factory=dict)  # frame -> segment
    steps: int = 0  # successful steps since the start
    done: bool = False
    out: dict = field(default_factory=dict)  # frame -> (u, v, quality)


def _start_runs(frames, name, start_frame, px, conf, target, radius, run, rng_offset, vary):
    """Both direction runs of one point, run index `run`, from px + rng_offset. `target` is
    'auto' for run 0; the repeats get run 0's kind."""
    img0 = frames[start_frame]
    sigma, srad = conf["saddle_sigma_px"], conf["saddle_radius_px"]
    if vary and run > 0:  # a repeat looks through slightly different windows, as a second operator would
        f = (1.0, 0.9, 1.1, 0.95, 1.05)[run % 5]
        sigma, srad = sigma * f, srad * f
    p = np.asarray(px, float) + rng_offset
    if target in ("quadrant", "texture"):
        kind = target
        if kind == "quadrant":
            q, _ = locate_saddle(img0, p, conf, sigma, srad)
            if q is None:  # the perturbed pick fell outside the target: start from the pick itself
                q, _ = locate_saddle(img0, px, conf, sigma, srad)
            p = q if q is not None else p
    else:
        q, s = locate_saddle(img0, p, conf, sigma, srad)
        quad = (q is not None and s >= conf["saddle_min_strength"]
                and point_symmetry(img0, q, conf["symmetry_radius_px"]) >= conf["classify_min_symmetry"])
        kind, p = ("quadrant", q) if quad else ("texture", p)
    r = int(radius or conf["template_radius_px"])
    if vary and run > 0:
        r = max(4, r + (0, -1, 1, -2, 2)[run % 5])
    ref = _patch(img0, p, r)
    sym = point_symmetry(img0, p, conf["symmetry_radius_px"]) if kind == "quadrant" else 1.0
    runs = []
    for d in (+1, -1):
        runs.append(_Run(name, run, kind, d, start_frame, r, sigma, srad, ref, ref.copy(), p.copy(), sym))
    runs[0].out[start_frame] = (float(p[0]), float(p[1]), float(max(0.0, sym)))  # quality at the pick: the anchor score
    return runs, kind


def _lk_predict(prev, cur, runs, conf):
    """Pyramidal LK for the runs' positions from `prev` to `cur`, checked forward-backward.

    A run whose velocity is not known yet gets `lk_levels` pyramid levels; afterwards one level
    above full resolution around the velocity-seeded guess is enough (what is left is the change
    of velocity in one frame) and keeps large structures nearby (an occluder's edge) from
    pulling the coarse levels. Returns (N, 2) predictions with NaN rows where the check failed."""
    out = np.full((len(runs), 2), np.nan)
    if not runs:
        return out
    h, w = cur.shape
    win = conf["lk_window_px"]
    levels = np.array([conf["lk_levels"] if r.steps < 2 else min(1, conf["lk_levels"]) for r in runs])
    p0 = np.array([r.pos for r in runs], float)
    guess = np.array([r.pos + r.vel for r in runs], float)
    half = np.ceil(win / 2 * 2.0**levels) + 4 + np.ceil(np.abs(guess - p0).max(1) / 2)
    groups = []
    for lev in np.unique(levels):
        sel = np.flatnonzero(levels == lev)
        if float(np.sum((2 * half[sel]) ** 2)) > 0.5 * w * h:  # many points: the whole frame at once is cheaper
            groups.append((sel, int(lev), 0, 0, w, h))
            continue
        for i in sel:  # each point in its own crop (full-frame pyramids cost more than a few crops)
            c = (p0[i] + guess[i]) / 2
            x0, y0 = max(0, int(c[0] - half[i])), max(0, int(c[1] - half[i]))
            x1, y1 = min(w, int(c[0] + half[i]) + 1), min(h, int(c[1] + half[i]) + 1)
            groups.append((np.array([i]), int(lev), x0, y0, x1, y1))
    crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01)
    for idx, lev, x0, y0, x1, y1 in groups:
        if x1 - x0 < win + 2 or y1 - y0 < win + 2:
            continue
        a, b = prev[y0:y1, x0:x1], cur[y0:y1, x0:x1]
        q0 = (p0[idx] - [x0, y0]).astype(np.float32).reshape(-1, 1, 2)
        g = (guess[idx] - [x0, y0]).astype(np.float32).reshape(-1, 1, 2)
        q1, st1, _ = cv2.calcOpticalFlowPyrLK(a, b, q0, g, winSize=(win, win), maxLevel=lev,
                                              criteria=crit, flags=cv2.OPTFLOW_USE_INITIAL_FLOW)
        qb, st2, _ = cv2.calcOpticalFlowPyrLK(b, a, q1, q0.copy(), winSize=(win, win), maxLevel=lev,
                                              criteria=crit, flags=cv2.OPTFLOW_USE_INITIAL_FLOW)
        fb = np.linalg.norm((qb - q0).reshape(-1, 2), axis=1)
        ok = (st1.ravel() == 1) & (st2.ravel() == 1) & (fb <= conf["fb_max_px"])
        out[idx[ok]] = q1.reshape(-1, 2)[ok] + [x0, y0]
    return out


def _rotated(tmpl, deg):
    r = tmpl.shape[0] // 2
    M = cv2.getRotationMatrix2D((float(r), float(r)), deg, 1.0)
    return cv2.warpAffine(tmpl, M, tmpl.shape[::-1], flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def _measure(run, img, pred, search, wide, lk_pred, conf):
    """Template match around `pred`, anchor and checks; (p, NCC, anchor score) or None.
    `lk_pred` (or NaN): a quadrant saddle further than `lk_agree_px` from it fails."""
    if not wide:
        p, score = _ncc_peak(img, run.tmpl, pred, search)
    else:  # current, first and (quadrant) rotated templates; the acceptable match nearest the prediction
        near = conf["reacquire_ncc"]
        tmpls = [run.tmpl, run.ref]
        if run.kind == "quadrant":
            tmpls += [_rotated(run.tmpl, a) for a in conf["reacquire_rotations_deg"] if a]
        found = [m for m in (_ncc_peak(img, t, pred, search, near) for t in tmpls) if m[0] is not None]
        good = [m for m in found if m[1] >= near]
        p, score = (min(good, key=lambda m: np.hypot(*(m[0] - pred))) if good
                    else max(found, key=lambda m: m[1]) if found else (None, -1.0))
    if p is None or score < (conf["reacquire_ncc"] if wide else conf["min_ncc"]):
        return None
    if run.kind == "quadrant":
        q, s = _saddle_at(img, p, run.saddle_sigma, run.saddle_radius, conf["saddle_max_shift_px"])
        if q is None or s < conf["saddle_min_strength"]:
            return None
        sym = point_symmetry(img, q, conf["symmetry_radius_px"])
        need = min(conf["min_symmetry"], run.sym_ref - conf["symmetry_drop"])
        if wide:
            need = min(conf["min_symmetry"] + 0.5 * (1 - conf["min_symmetry"]),
                       run.sym_ref - 0.5 * conf["symmetry_drop"])
        if sym < need or (np.isfinite(lk_pred[0]) and np.hypot(*(q - lk_pred)) > conf["lk_agree_px"]):
            return None
        return q, score, max(0.0, sym)
    if conf["drift_correction"]:
        q, lin, cc = _ecc_to_reference(img, run.ref, p, run.lin)
        if q is None or cc < conf["drift_ref_ncc"] or np.hypot(*(q - p)) >= conf["drift_max_px"]:
            return None
        run.lin = lin
        return q, score, cc
    return p, score, 1.0


def _step(run, img, k, lk_pred, conf, others):
    """Advance `run` to frame k. `lk_pred` (2,) or NaN; `others`: positions of other points in
    frame k (same run) that a point found by a wide search must keep clear of.

    First around a forward-backward consistent LK prediction; if that fails, around the
    constant-velocity prediction. A wide search (re-acquisition after lost frames, or a first
    step without a valid LK prediction) is held to the stricter re-acquisition thresholds,
    tries the first template and, for quadrant targets, the last template rotated (the target
    may have turned while hidden), must keep clear of other points, and starts a new segment
    flagged with how far from the prediction it landed."""
    lost = run.gap > 0
    m = None
    if not lost and np.isfinite(lk_pred[0]):
        m = _measure(run, img, lk_pred, conf["search_px"], False, lk_pred, conf)
    wide = False
    if m is None:
        pred = run.pos + run.vel * (run.gap + 1)
        search = (
            conf["search_velocity_px"]
            + float(np.abs(run.vel).max()) * (0.5 + run.gap)
            + conf["reacquire_grow_px"] * run.gap
        )
        wide = lost or run.steps < 2
        if run.steps < 2 and not lost:  # no velocity yet: the point may move far in one frame (CCTV)
            search = max(search, conf["search_first_px"])
        search = int(math.ceil(min(search, conf["search_max_px"])))
        m = _measure(run, img, pred, search, wide, np.full(2, np.nan), conf)
        if (
            m is not None
            and wide
            and others is not None
            and len(others)
            and np.min(np.hypot(*(others - m[0]).T)) < conf["min_separation_px"]
        ):
            m = None  # that is another tracked point, not this one (coming back)
    timing = False
    if m is None and not lost and run.steps >= 2 and np.abs(run.vel).max() > conf["search_px"]:
        # CCTV drops and repeats frames: try "the point moved twice as far" and "it did not move"
        for mult in (2.0, 0.0):
            m = _measure(run, img, run.pos + run.vel * mult, conf["search_px"], False, np.full(2, np.nan), conf)
            if m is not None:
                timing = True
                break
    if m is None:
        run.gap += 1
        if run.gap > conf["max_lost_frames"]:
            run.done = True
        return None
    p, score, anchor = m
    if wide:
        run.seg += 1
        run.reacquired[run.seg] = float(np.hypot(*(p - pred)))
    run.seg_of[k] = run.seg
    step = (p - run.pos) / (run.gap + 1)
    if not timing:  # a dropped/repeated frame says nothing about the point's speed
        run.vel = step if (run.gap or run.steps == 0) else 0.5 * run.vel + 0.5 * step
    run.pos = p
    run.gap = 0
    run.steps += 1
    run.out[k] = (float(p[0]), float(p[1]), float(max(0.0, score) * anchor))
    if score >= conf["update_ncc"]:
        run.tmpl = _patch(img, p, run.r)
    return p


PARALLEL_MIN_FRAMES = 50  # forward and backward passes in two threads when both are at least this long


def _pass(frames, mine, d, conf, progress):
    """Advance the runs `mine` (all of direction d) frame by frame through the clip."""
    n = len(frames)
    order = range(n) if d > 0 else range(n - 1, -1, -1)
    for k in order:
        act = [r for r in mine if not r.done and (k - r.start) * d > 0]
        if not act:
            continue
        img, prev = frames[k], frames[k - d]
        tracking = [r for r in act if r.gap == 0]
        lk = _lk_predict(prev, img, tracking, conf) if conf["predictor"] == "lk" else np.full((len(tracking), 2),
                                                                                              np.nan)
        lk_of = {id(r): lk[i] for i, r in enumerate(tracking)}
        placed = {}  # run index -> list of positions found in frame k
        for r in sorted(act, key=lambda r: r.gap):  # tracked points first, then re-acquisitions
            others = None
            if r.gap:
                others = np.array([q for (nm, q) in placed.get(r.run, []) if nm != r.name]).reshape(-1, 2)
            p = _step(r, img, k, lk_of.get(id(r), np.full(2, np.nan)), conf, others)
            if p is not None:
                placed.setdefault(r.run, []).append((r.name, p))
            if progress and r.run == 0:
                progress()


def track_points(frames, points, conf, repeats=None, progress=None):
    """Track several points through `frames` (sequence of uint8 grey images: a list or
    vidrecon.video.Frames; with Frames the forward and backward passes run side by side when both
    are long).

    points: list of dicts {name, frame, px, target ('auto'|'quadrant'|'texture'), radius (px or None)}.
    Returns {name: (list of Sample sorted by frame, target kind)}; frames where the point was
    lost (in too few runs) have no Sample."""
    n_rep = int(repeats if repeats is not None else conf["repeats"])
    if n_rep < 1:
        raise VidreconError(f"config.track.repeats: {n_rep}; must be >= 1")
    rng = np.random.default_rng(conf["seed"])
    runs, kinds = [], {}
    for pt in points:
        for i in range(n_rep):
            off = np.zeros(2) if i == 0 else rng.normal(0, conf["pick_perturb_px"], 2)
            target = pt.get("target", "auto") if i == 0 else kinds[pt["name"]]
            rs, kind = _start_runs(frames, pt["name"], pt["frame"], pt["px"], conf, target,
                                   pt.get("radius"), i, off, conf["vary_windows"])
            runs += rs
            if i == 0:
                kinds[pt["name"]] = kind
    n = len(frames)
    fwd = [r for r in runs if r.direction > 0]
    bwd = [r for r in runs if r.direction < 0]
    starts = [r.start for r in runs]
    fork = getattr(frames, "fork", None)
    if fork is not None and min(n - 1 - min(starts), max(starts)) >= PARALLEL_MIN_FRAMES:
        # forward and backward from the picks share nothing: the backward pass runs in a thread on
        # its own decoder (results are the same as one after the other)
        from concurrent.futures import ThreadPoolExecutor

        back = fork()
        try:
            with ThreadPoolExecutor(1, thread_name_prefix="vidrecon-track-back") as ex:
                job = ex.submit(_pass, back, bwd, -1, conf, progress)
                _pass(frames, fwd, +1, conf, progress)
                job.result()
        finally:
            getattr(back, "close", lambda: None)()
    else:
        _pass(frames, fwd, +1, conf, progress)
        _pass(frames, bwd, -1, conf, progress)
    _drop_mistaken_reacquisitions(runs, conf["min_separation_px"])
    return {pt["name"]: (_merge([r for r in runs if r.name == pt["name"]], n_rep, conf),
                         kinds[pt["name"]]) for pt in points}


def _drop_mistaken_reacquisitions(runs, sep_px):
    """A re-acquired point that lands on another point (same run, same frame, either direction)
    took the other target for its own: drop everything from that re-acquisition on. When both
    were re-acquired, the one found further from where it was expected to be goes."""
    where = {}
    for r in runs:
        for f, s in r.out.items():
            where.setdefault((r.run, f), []).append((r, f, s))
    doomed = set()
    for items in where.values():
        for a, f, sa in items:
            seg = a.seg_of.get(f)
            if seg not in a.reacquired:
                continue
            for b, fb, sb in items:
                if b.name == a.name or np.hypot(sa[0] - sb[0], sa[1] - sb[1]) >= sep_px:
                    continue
                other = b.reacquired.get(b.seg_of.get(fb))
                if other is None or a.reacquired[seg] >= other:
                    doomed.add((id(a), seg))
    for r in runs:
        for g in [g for g, sg in r.seg_of.items() if (id(r), sg) in doomed]:
            r.out.pop(g, None)


def _merge(runs, n_rep, conf):
    """Average the runs of one point per frame; drop runs far from the median (two runs that
    disagree drop the frame); keep frames found by at least `min_runs` runs."""
    per = {}
    for r in runs:
        for f, s in r.out.items():
            per.setdefault(f, {})[r.run] = s
    need = conf["min_runs"] if conf["min_runs"] > 0 else (n_rep // 2 + 1)
    need = min(need, n_rep)
    out = []
    for f in sorted(per):
        a = np.array(list(per[f].values()))
        if len(a) > 2:
            med = np.median(a[:, :2], axis=0)
            a = a[np.hypot(*(a[:, :2] - med).T) <= conf["outlier_px"]]
        elif len(a) == 2 and np.hypot(*(a[0, :2] - a[1, :2])) > conf["outlier_px"]:
            continue  # two runs that disagree: no way to tell which is right
        if len(a) < need:
            continue
        m = a.mean(0)
        sd = a[:, :2].std(0, ddof=1) if len(a) > 1 else np.full(2, np.nan)
        out.append(Sample(f, float(m[0]), float(m[1]), float(m[2]), float(sd[0]), float(sd[1]), len(a)))
    return out


def track_point(frames, start_frame, start_px, conf, target="auto", radius=None, progress=None, repeats=1):
    """Track one point from (start_frame, start_px); returns (samples sorted by frame, target kind)."""
    res = track_points(frames,
                       [{"name": "p", "frame": start_frame, "px": start_px, "target": target, "radius": radius}],
                       conf, repeats, progress)
    return res["p"]


def _f(x, fmt):
    return "nan" if not np.isfinite(x) else format(x, fmt)


def main(conf: dict | None, case_path, out_dir, video=None) -> Path:
    """Track all picked points of the case; write out_dir/tracks.csv and return its path.

    Needs out_dir/calibration.json (stage `calibrate`) to put x, y, z on each point's plane."""
    case = load_case(case_path)
    conf = conf or stage_config("track", case.config)
    rd = RunDir(out_dir)
    cam = rd.camera()
    video = video or open_video(case.video, case.fps)
    todo = [t for t in case.track if t.px is not None]
    missing = [t.name for t in case.track if t.px is None]
    if missing:
        print(f"track: not picked yet, skipped: {', '.join(missing)} (vidrecon pick)", file=sys.stderr)
    if not todo:
        raise VidreconError(f"{case.path}: track: no tracked point has a pick (px)")
    for t in todo:
        if t.frame >= len(video):
            raise VidreconError(f"track.{t.name}.frame: {t.frame} is past the last frame ({len(video) - 1})")
    from tqdm import tqdm

    bar = tqdm(total=len(todo) * (len(video) - 1), desc="tracking", unit="pt-frame", file=sys.stderr,
               disable=not conf["progress"])
    res = track_points(video.frames, [{"name": t.name, "frame": t.frame, "px": t.px, "target": t.target,
                                       "radius": t.template_radius_px} for t in todo], conf,
                       progress=lambda: bar.update(1))
    bar.close()
    rows, kinds = [], {}
    for t in todo:
        samples, kinds[t.name] = res[t.name]
        if not samples:
            continue
        uv = np.array([[s.u, s.v] for s in samples])
        xyz = cam.backproject_to_plane(uv, t.plane)
        for s, p in zip(samples, xyz):
            rows.append([t.name, s.frame, f"{video.times_s[s.frame]:.6f}", f"{s.u:.4f}", f"{s.v:.4f}",
                         f"{p[0]:.5f}", f"{p[1]:.5f}", f"{p[2]:.5f}", f"{s.quality:.4f}",
                         _f(s.u_std, ".4f"), _f(s.v_std, ".4f"), s.n_runs, kinds[t.name]])
    prov = provenance({"case": case.path, "video": case.video, "calibration": rd.calibration})
    meta = {"provenance": prov, "settings": conf, "targets": dict(kinds), "repeats": conf["repeats"],
            "columns": {"name": "track point name (case track[].name)", "frame": "frame index from 0",
                        "t": "s from the first frame (container timestamps or case fps)",
                        "u": "px, OpenCV convention (origin at the centre of the top-left pixel), mean over runs",
                        "v": "px, as u", "x": "m, world, on the point's declared plane", "y": "m, as x", "z": "m, as x",
                        "quality": "0..1 = NCC peak x anchor score, mean over runs",
                        "u_std": "px, spread (std) over the n_runs runs averaged (nan for one run)",
                        "v_std": "px, as u_std",
                        "n_runs": "runs averaged in this frame", "target": "target kind tracked: quadrant | texture"}}
    return rd.write_tracks(rows, meta, HEADER)


def load_tracks(out_dir) -> dict:
    """tracks.csv -> {name: dict of numpy arrays frame, t, u, v, x, y, z, quality[, u_std, v_std, n_runs]}."""
    return RunDir(out_dir).read_tracks()


def register(sub):
    from vidrecon.commands import stage_command

    def describe(path, args):
        tr = load_tracks(args.out)
        return "tracked: " + ", ".join(f"{n} {len(d['frame'])} frames" for n, d in tr.items()) + f" -> {path}"

    sp = stage_command(sub, "track", "track picked points through the video -> tracks.csv", main, describe,
                       lambda args: {} if args.repeats is None else {"repeats": args.repeats})
    sp.add_argument("--repeats", type=int, help="runs from perturbed picks to average (default: config track.repeats)")
