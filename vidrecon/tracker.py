"""The point tracker: follow picked points through a clip, sub-pixel, frame by frame.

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
   a vehicle texture point falls back on the template pixels that moved with it (its rigid-body
   support, learnt from its own motion: _update_mask) when the whole template fails, and is searched
   for with those only once lost (the background round a corner changes);
4. check: NCC >= `min_ncc`; quadrant: saddle strength, point symmetry of the image around the
   centre (an occluder's edge breaks it before it biases the saddle) and agreement with the
   Lucas-Kanade prediction; texture: ECC correlation with the first template. A failed frame is
   reported lost and gives no row; the point is searched for again around its extrapolated
   position in a growing window, and re-acquired only when the stricter `reacquire_ncc` and all
   checks pass;
5. identity (re-acquisition): a constant-acceleration model per track predicts the position and
   its uncertainty; a candidate outside the gate, on another tracked point, on a reference point
   or where a look-alike of the target already stood while the point was elsewhere is rejected;
   a point declared moving whose re-acquired segment stands still while the model moves is cut.
   Every lost frame gets a reason (LOST_REASONS) in tracks_lost.csv.

Repeated tracking (seed 000, Appendix B: "tracked three times and averaged"): `repeats` runs,
run 0 from the pick, the others from the pick moved by N(0, `pick_perturb_px`) and with the
fit windows varied by `vary_windows`; per frame the runs that found the point are averaged
(runs more than `outlier_px` from their median are dropped; a majority of all runs is needed) and their
spread is written. A target without a centre model (texture, wheel: PICK_TIED_KINDS) follows the point its
template was cut at, so each repeat reports the pick's position (its template centre minus its perturbation,
through the template's affine part: _at_pick), and a repeat lost where run 0 has a row is measured there from
its own template (_follow_primary): run 0 decides identity, the repeats how the position depends on the pick.

Rigid bodies (after the merge, _rigid_fill): where a point of a body in `rigid_bodies` has no row but
other points of the same body do, its position is derived from their image motion (Track.derived, with
a measured uncertainty); not a measurement, so not a row (the track stage writes tracks_derived.csv).
A texture point with a derived position is then measured there from its own pixels (_rigid_measure): its
identity is the body's, so its template need only match inside the derived position's gate; such a frame gets
a row and loses its derived position.
"""
from __future__ import annotations

import itertools
import math
import os
from dataclasses import dataclass, field

import cv2
import numpy as np

from vidrecon.errors import VidreconError
from vidrecon.subpixel import (blob_refine, point_symmetry, radial_center, saddle_refine, symmetry_center, wheel_center,
                               wheel_grid, wheel_match, wheel_polar, wheel_shape)
from vidrecon.video import FrameRing, RingFrames

# why a frame has no row (tracks_lost.csv); with the settings that may help when it happens often
LOST_REASONS = {
    "outside_image": (
        "the predicted position is outside the image (or too near its edge for the template)",
        "pick the point in a frame where it is well inside the image",
    ),
    "low_ncc": (
        "no template match reached min_ncc (reacquire_ncc while searching for a lost point; head_reacquire_ncc "
        "for a head)",
        "min_ncc, reacquire_ncc (lower), template_radius_px (other size), search_first_px (larger for fast motion); "
        "head: head_reacquire_ncc, head_scale_step",
    ),
    "occluded": (
        "matched, but the centre check failed: point symmetry (quadrant), ECC with the first template (texture), "
        "no head blob strong enough (head)",
        "texture: drift_ref_ncc (lower) or drift_correction = false; quadrant: min_symmetry, symmetry_drop; "
        "head: head_min_strength (lower), or pick the head where it is clearly seen",
    ),
    "forward_backward": (
        "Lucas-Kanade failed its forward-backward check (or disagreed with the saddle) and no match "
        "was found around the velocity prediction",
        'fb_max_px, lk_agree_px (larger), predictor = "velocity"',
    ),
    "identity_gate": (
        "a match was rejected as another target: outside the motion model's gate, on another tracked or "
        "reference point, or where a static look-alike stands",
        "gate_sigma, model_accel_px (larger)",
    ),
    "stopped_dead": (
        "re-acquired on something that stood still while the point (declared moving) was predicted to move",
        "stop_ratio, stop_min_px; or the body is not moving (body static)",
    ),
    "runs_disagree": (
        "the repeated runs found it in different places, or too few runs found it",
        "outlier_px, min_runs, repeats",
    ),
    "gave_up": ("lost for more than max_lost_frames before: not searched any more", "max_lost_frames (larger)"),
    "static_check": (
        "a static point's template (its appearance in most frames) does not match at its fixed position better "
        "than everywhere within static_search_px (along the normal only for an edge-like template) (covered by "
        "something passing, or the camera moved)",
        "static_min_ncc, static_edge_min_ncc (lower), static_search_px; or the point is not static (body vehicle or "
        "free)",
    ),
}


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
    segment: int = 0  # index of the run of consecutive frames this sample belongs to (0, 1, ... in time order)


# --- measurements ------------------------------------------------------------------------------


def _patch(img, p, r):
    """(2r+1)^2 float32 patch of `img` centred at sub-pixel p (bilinear)."""
    return cv2.getRectSubPix(img, (2 * r + 1, 2 * r + 1), (float(p[0]), float(p[1])), patchType=cv2.CV_32F)


MIN_TEMPLATE_STD = 0.5  # grey levels: a pick's template flatter than this cannot be tracked
MAX_NCC_CANDIDATES = 64  # local NCC maxima kept per template in a wide search


def _ncc_map(img, tmpl, centre, search, mask=None):
    """NCC of `tmpl` over centres within `search` px of `centre`: (map, x0 + r, y0 + r) or None
    when the window does not fit in the image (map[i, j] is the score at centre (x0 + r + j, y0 + r + i)).
    `mask` (float32, the template's shape, 0/1): only its pixels count (a vehicle point's rigid-body support)."""
    h, w = img.shape
    r = tmpl.shape[0] // 2
    cx, cy = int(round(centre[0])), int(round(centre[1]))
    x0, x1 = max(0, cx - search - r), min(w, cx + search + r + 1)
    y0, y1 = max(0, cy - search - r), min(h, cy + search + r + 1)
    if x1 - x0 < 2 * r + 3 or y1 - y0 < 2 * r + 3:
        return None
    win = img[y0:y1, x0:x1].astype(np.float32)
    if mask is None:
        return cv2.matchTemplate(win, tmpl, cv2.TM_CCOEFF_NORMED), x0 + r, y0 + r
    res = cv2.matchTemplate(win, tmpl, cv2.TM_CCOEFF_NORMED, mask=mask)
    return np.nan_to_num(res, nan=-1.0, posinf=-1.0, neginf=-1.0), x0 + r, y0 + r


def _parabolic(res, i, j):
    """Sub-pixel offset (dx, dy) of the peak res[i, j] by 1-D parabolas."""
    dx = dy = 0.0
    if 0 < j < res.shape[1] - 1:
        a, b, c = res[i, j - 1], res[i, j], res[i, j + 1]
        den = a - 2 * b + c
        dx = 0.5 * (a - c) / den if den < 0 else 0.0
    if 0 < i < res.shape[0] - 1:
        a, b, c = res[i - 1, j], res[i, j], res[i + 1, j]
        den = a - 2 * b + c
        dy = 0.5 * (a - c) / den if den < 0 else 0.0
    return dx, dy


def _ncc_peak(img, tmpl, centre, search, mask=None):
    """Best NCC match of `tmpl` with its centre within `search` px of `centre`; (p, score) or (None, -1)."""
    m = _ncc_map(img, tmpl, centre, search, mask)
    if m is None:
        return None, -1.0
    res, ox, oy = m
    _, score, _, (j, i) = cv2.minMaxLoc(res)
    dx, dy = _parabolic(res, i, j)
    return np.array([ox + j + dx, oy + i + dy]), float(score)


def _ncc_candidates(img, tmpl, centre, search, above, mask=None):
    """All local NCC maxima scoring at least `above` within `search` px of `centre` (in a wide
    search several identical targets may be in view), or the best match alone when none does:
    list of (p, score); empty when the window does not fit in the image."""
    m = _ncc_map(img, tmpl, centre, search, mask)
    if m is None:
        return []
    res, ox, oy = m
    peaks = np.argwhere((res >= above) & (res >= cv2.dilate(res, np.ones((3, 3), np.uint8))))
    if len(peaks) > MAX_NCC_CANDIDATES:  # a flat or periodic image: keep the best (ties in raster order)
        order = np.lexsort((peaks[:, 1], peaks[:, 0], -res[peaks[:, 0], peaks[:, 1]]))
        peaks = peaks[np.sort(order[:MAX_NCC_CANDIDATES])]
    if not len(peaks):
        _, _, _, (j, i) = cv2.minMaxLoc(res)
        peaks = np.array([[i, j]])
    out = []
    for i, j in peaks:
        dx, dy = _parabolic(res, i, j)
        out.append((np.array([ox + j + dx, oy + i + dy]), float(res[i, j])))
    return out


def _ecc_to_reference(img, ref, p, lin, margin=6, mask=None):
    """Align the first template to the image near p with an affine ECC warp (Evangelidis &
    Psarakis 2008), so a texture target's position stays tied to the original pick instead of
    drifting with template updates; `mask` (the template's shape, 0/1): only its pixels count.
    Returns (p, linear part, correlation) or (None, lin, 0)."""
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
        crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 50, 1e-5)
        if mask is None:
            cc, W = cv2.findTransformECC(ref, patch, W, cv2.MOTION_AFFINE, crit, None, 1)
        else:
            cc, W = cv2.findTransformECCWithMask(ref, patch, (mask > 0).astype(np.uint8) * 255,
                                                 np.full(patch.shape, 255, np.uint8), W, cv2.MOTION_AFFINE, crit, 1)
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


def classify_target(img, p, conf, sigma=None, radius=None, template_radius=None):
    """(kind, centre) of the target picked at p: ('quadrant', saddle point) when an X-corner
    target is found near p; else ('circle', radial-symmetry centre) when the feature within the
    template radius is radially symmetric (a wheel hub or rim, a round marker); else ('ellipse', point-symmetry
    centre) when it is strongly point symmetric (`ellipse_min_symmetry`: a hub or rim seen obliquely, whose
    gradients do not point at its centre); else ('texture', p).

    A quadrant target is a strong saddle that is also point-symmetric about it and not a circle (a
    hub under heavy compression can show a weak saddle-like spot, yet its gradients stay radial); real-world
    features (a head, a wheel, a kerb) often have a saddle-like spot but are not symmetric. A
    circle needs `circle_min_radial` of its gradient energy pointing along the radius and point
    symmetry `circle_min_symmetry` (a hub in the CCTV sample: 0.95 and 0.99). Blobs (an unmarked
    head) are not chosen automatically: set target = "blob" (real heads are rarely round enough)."""
    r = int(template_radius or conf["template_radius_px"])
    qc, sc = radial_center(img, p, r, 0.0, max_shift=conf["circle_pick_search_px"])
    circle = (qc is not None and sc >= conf["circle_min_radial"]
              and point_symmetry(img, qc, r) >= conf["circle_min_symmetry"])
    # a circle seen obliquely (an ellipse, 3:1 and more): its gradients do not point at its centre, but it is
    # strongly point symmetric about it
    qe, ce = (None, 0.0) if circle else symmetry_center(img, p, r, max_shift=conf["circle_pick_search_px"])
    ellipse = (qe is not None and ce >= conf["ellipse_min_condition"]
               and point_symmetry(img, qe, r) >= conf["ellipse_min_symmetry"])
    q, s = locate_saddle(img, p, conf, sigma, radius)
    if (
        not circle  # an X-corner's gradients run across the radius (share ~0.3): a radial feature is no X-corner
        and q is not None
        and s >= conf["saddle_min_strength"]
        and point_symmetry(img, q, conf["symmetry_radius_px"]) >= conf["classify_min_symmetry"]
        # an X-corner's saddle is its centre of symmetry; a saddle-like spot off it (at an oblique hub's rim) is not
        and not (ellipse and np.hypot(*(q - qe)) > 1.0)
    ):
        return "quadrant", q
    if circle:
        return "circle", qc
    if ellipse:
        return "ellipse", qe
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
    # declared moving (body vehicle, pedestrian_head, free): a dead stop after re-acquisition is cut
    moving: bool = False
    hist: list = field(default_factory=list)  # (abscissa, u, v) of found frames, in tracking order (motion model)
    # frame intervals counted beyond the frames by timing jumps (a dropped frame: the point moved `mult` steps in
    # one frame, mult - 1 more; a repeated one: one less): the motion model's abscissa is _abscissa(run, frame)
    step_shift: float = 0.0
    lost: dict = field(default_factory=dict)  # frame -> reason the point has no position there
    last_img: object = None  # image of the last found frame (static look-alike check)
    banned: list = field(default_factory=list)  # positions found to hold a static look-alike (px)
    snap: dict | None = None  # state before the current re-acquired segment (undone if it stops dead)
    start_pos: np.ndarray | None = None  # position at the start frame (px)
    tmpl_hist: list = field(default_factory=list)  # head model: templates of the last found frames
    blob_sigma: float = 0.0  # head model: LoG scale of the head (px), chosen at the pick, then following the head
    blob_sigma0: float = 0.0  # head model: LoG scale at the pick (px)
    sigma_next: float = 0.0  # head model: the LoG scale of the last centre found (taken when the frame is kept)
    static: bool = False  # body static (texture/blob target): verified at its fixed position (_static_finish)
    crops: dict = field(default_factory=dict)  # static: frame -> uint8 image around the fixed position
    pick_px: np.ndarray | None = None  # static: the pick (the position along an edge-like target)
    ref_frame: int | None = None  # static: frame the template was taken from, when not the pick's
    edge: bool = False  # static: the template is edge-like (judged along its normal only)
    shadow: bool = False  # static point's run 0 tracked as an ordinary point beside it (_static_drift), never placed
    patches: dict = field(default_factory=dict)  # shadow: frame -> template-sized patch where it was found
    vehicle: bool = False  # body vehicle: a texture target's template pixels are weighted by rigid-body support
    mask_stack: list = field(default_factory=list)  # vehicle texture: normalised ref-aligned patches (_update_mask)
    mask_at: np.ndarray | None = None  # ... position of the last patch kept (px)
    mask: np.ndarray | None = None  # ... 0/1 float32 template weights: the pixels that move with the point
    wheel_grid: tuple | None = None  # wheel: offsets of its elliptical polar grid (subpixel.wheel_grid)
    wheel_ref: np.ndarray | None = None  # wheel: its polar image in the start frame, centred on the pick
    # a target whose position is its template's (PICK_TIED_KINDS): the template centre minus the pick in the start
    # frame (a repeat's perturbation); its rows are the pick's position (_at_pick), not its template centre's
    pick_off: np.ndarray = field(default_factory=lambda: np.zeros(2))
    lin_of: dict = field(default_factory=dict)  # texture: frame -> the ECC's affine part there (_follow_primary)


# kinds with no centre model of their own: the position is where the template (texture: the first template's ECC
# alignment; wheel: the polar image about the pick) was cut, so a repeat started from a perturbed pick follows the
# perturbed point
PICK_TIED_KINDS = ("texture", "wheel")


def _at_pick(run, p):
    """The pick's position in the image when `run`'s template centre is at p: p - A pick_off, A the template's
    affine part (run.lin; the identity but for texture targets), so every repeat of a pick-tied target reports the
    same point (the pick) and its pick perturbation is not averaged into the track."""
    if not run.pick_off.any():
        return p
    return np.asarray(p, float) - run.lin.astype(float) @ run.pick_off


def _start_runs(frames, name, start_frame, px, conf, target, radius, run, rng_offset, vary):
    """Both direction runs of one point, run index `run`, from px + rng_offset. `target` is
    'auto' for run 0; the repeats get run 0's kind."""
    img0 = frames[start_frame]
    sigma, srad = conf["saddle_sigma_px"], conf["saddle_radius_px"]
    if vary and run > 0:  # a repeat looks through slightly different windows, as a second operator would
        f = (1.0, 0.9, 1.1, 0.95, 1.05)[run % 5]
        sigma, srad = sigma * f, srad * f
    r = int(radius or conf["template_radius_px"])
    if vary and run > 0:
        r = max(4, r + (0, -1, 1, -2, 2)[run % 5])
    p = np.asarray(px, float) + rng_offset
    if target in ("quadrant", "texture", "circle", "ellipse", "blob", "head", "wheel"):
        kind = target
        if kind == "quadrant":
            q, _ = locate_saddle(img0, p, conf, sigma, srad)
            if q is None:  # the perturbed pick fell outside the target: start from the pick itself
                q, _ = locate_saddle(img0, px, conf, sigma, srad)
            p = q if q is not None else p
        elif kind in ("circle", "ellipse", "blob"):
            q, _ = _centre_at(kind, img0, p, r, conf, conf["circle_pick_search_px"])
            if q is None:
                q, _ = _centre_at(kind, img0, np.asarray(px, float), r, conf, conf["circle_pick_search_px"])
            p = q if q is not None else p
    else:
        kind, p = classify_target(img0, p, conf, sigma, srad, r)
    ref = _patch(img0, p, r)
    if run == 0 and float(ref.std()) < MIN_TEMPLATE_STD:
        # NCC with a flat template is 1 everywhere: it would "find" the point anywhere
        lv = float(ref.mean())
        why = "black" if lv < 16 else "saturated" if lv > 239 else "uniform"
        raise VidreconError(
            f"track {name}: the image around its pick (frame {start_frame}, px {np.round(px, 1).tolist()}, "
            f"{2 * r + 1} px template) is flat (grey {lv:.0f} +- {float(ref.std()):.2f}, {why}): nothing to "
            "track there. Check that the frame shows the target (not a black, blank or over-exposed frame; "
            "16-bit image files are read by their bit depth) and that the pick is on it")
    if kind == "quadrant":
        sym = point_symmetry(img0, p, conf["symmetry_radius_px"])
    elif kind in ("circle", "ellipse"):
        sym = point_symmetry(img0, p, r)
    elif kind == "blob":
        sym = _centre_at(kind, img0, p, r, conf, 1.0)[1]  # blob strength at the pick
    else:
        sym = 1.0
    wgrid = wref = None
    if kind == "wheel":  # tied to its pick: the rim ellipse's shape there, and its polar image about the pick
        shape = wheel_shape(img0, p, r)
        wgrid = None if shape is None else wheel_grid(shape, conf["wheel_rho_max"], conf["wheel_radii"],
                                                      conf["wheel_angles"])
        wref = None if wgrid is None else wheel_polar(img0, p, wgrid)
        if wref is None:
            raise VidreconError(
                f"track {name}: target wheel: no rim ellipse found round its pick (frame {start_frame}, px "
                f"{np.round(px, 1).tolist()}, within 2.5 x {r} px), or it reaches out of the image. Pick the hub "
                "where the whole wheel is in the image, set template_radius_px to about the rim's half width, "
                'or use target "ellipse" or "texture"')
    off = p - np.asarray(px, float) if kind in PICK_TIED_KINDS else np.zeros(2)
    runs = []
    for d in (+1, -1):
        runs.append(_Run(name, run, kind, d, start_frame, r, sigma, srad, ref, ref.copy(), p.copy(), sym,
                         wheel_grid=wgrid, wheel_ref=wref, pick_off=off.copy()))
    q0 = 1.0 if kind == "blob" else max(0.0, sym)
    u0, v0 = _at_pick(runs[0], p)
    runs[0].out[start_frame] = (float(u0), float(v0), float(q0))  # quality at the pick: the anchor score
    for rr in runs:
        rr.hist.append((start_frame, float(p[0]), float(p[1])))
        rr.last_img = img0
    return runs, kind


def _centre_at(kind, img, p, radius, conf, max_shift):
    """Centre model of a circle (radial symmetry), ellipse (point symmetry) or blob (LoG extremum) target
    near p: (q, score) or (None, 0)."""
    if kind == "circle":
        return radial_center(img, p, radius, 0.0, max_shift=max_shift)
    if kind == "ellipse":
        return symmetry_center(img, p, radius, max_shift=max_shift)
    return blob_refine(img, p, conf["blob_sigma_px"] or radius / 2.5, max_shift=max_shift)


EXPOSURE_QUANTILES = np.linspace(0.1, 0.9, 17)  # grey-level quantiles matched between frames (exposure fit)


def _grey_quantiles(img):
    """EXPOSURE_QUANTILES of a uint8 image's grey levels (every 4th pixel each way), from its histogram,
    interpolated within a level's bin (~0.1 ms against ~3 ms for a sort at 720p)."""
    h = np.bincount(np.ascontiguousarray(img[::4, ::4]).ravel(), minlength=256).astype(float)
    cdf = np.cumsum(h) / h.sum()
    lev = np.minimum(np.searchsorted(cdf, EXPOSURE_QUANTILES), 255)
    return lev + 0.5 - (cdf[lev] - EXPOSURE_QUANTILES) / np.maximum(h[lev] / h.sum(), 1e-12)


def exposure_fit(prev, cur, quantiles=None):
    """Gain and offset (g, o) with cur ~ g x prev + o, from the frames' grey-level quantiles (10-90 %,
    every 4th pixel; a straight line through the quantile pairs): an exposure or gain change acts on
    the whole image, a moving object changes a few quantiles only. Also the largest change it makes
    at the 10 % and 90 % quantiles of prev (grey levels). `quantiles`: (_grey_quantiles(prev),
    _grey_quantiles(cur)) when the caller has them already."""
    qa, qb = quantiles if quantiles is not None else (_grey_quantiles(prev), _grey_quantiles(cur))
    if qa[-1] - qa[0] < 1.0:  # a flat frame: nothing to fit
        return 1.0, 0.0, 0.0
    da = qa - qa.mean()
    g = float(da @ (qb - qb.mean()) / (da @ da))  # least-squares line qb = g qa + o
    o = float(qb.mean() - g * qa.mean())
    return g, o, float(max(abs((g - 1) * qa[0] + o), abs((g - 1) * qa[-1] + o)))


def match_exposure(prev, cur, conf, quantiles=None):
    """`prev` mapped to `cur`'s exposure (g x prev + o, exposure_fit) when the frames' exposure differs
    by more than `exposure_tol_grey` grey levels, for the Lucas-Kanade step, which assumes the same
    brightness in both frames (the template match is zero-mean normalised already); else prev itself
    (frames of constant exposure: 0.05-3.5 grey levels on the samples, a car entering the view included; 0.5-2.0
    on the real clips of tests/data)."""
    if not conf.get("exposure_normalise", True):
        return prev
    g, o, dev = exposure_fit(prev, cur, quantiles)
    if dev <= conf.get("exposure_tol_grey", 8.0) or g <= 0:
        return prev
    return cv2.convertScaleAbs(prev, alpha=g, beta=o)


def _lk_predict(prev, cur, runs, conf, share=1):
    """Pyramidal LK for the runs' positions from `prev` to `cur`, checked forward-backward.
    `runs` are those of one repeat; `share` = the number of repeats (the whole-frame pyramid is
    chosen when share x this repeat's crops would cover more than half the frame: a rule each
    repeat applies alone, so the repeats can be tracked apart, in any order or process).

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
        if share * float(np.sum((2 * half[sel]) ** 2)) > 0.5 * w * h:  # many points: the whole frame is cheaper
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


def _init_head(runs, img0, conf):
    """Head model at the pick: the LoG scale where the head blob is strongest (scale selection over
    `head_sigmas_px`, scale-normalised LoG), the start moved to that blob's centre, the templates re-cut
    there, sym_ref = the blob strength at the pick. Returns False (runs unchanged) when no blob is found."""
    p = runs[0].pos.copy()
    best = None
    for sg in conf["head_sigmas_px"]:
        q, st = blob_refine(img0, p, sg, max_shift=conf["circle_pick_search_px"])
        if q is not None and (best is None or st * sg * sg > best[2]):
            best = (q, st, st * sg * sg, sg)
    if best is None:
        return False
    q, st, _, sg = best
    for r in runs:
        r.blob_sigma, r.blob_sigma0, r.sym_ref = sg, sg, st
        r.pos, r.start_pos = q.copy(), q.copy()
        r.ref = _patch(img0, q, r.r)
        r.tmpl = r.ref.copy()
        r.hist = [(r.start, float(q[0]), float(q[1]))]
        if r.start in r.out:
            r.out[r.start] = (float(q[0]), float(q[1]), 1.0)
    return True


def _warped(tmpl, deg, scale):
    """The template rotated by `deg` and its content scaled by `scale` about its centre (same size)."""
    r = tmpl.shape[0] // 2
    M = cv2.getRotationMatrix2D((float(r), float(r)), deg, float(scale))
    return cv2.warpAffine(tmpl, M, tmpl.shape[::-1], flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def _head_templates(run, conf, wide):
    """Head model (kind "head": a pedestrian's unmarked head): the current template, and the same
    scaled by 1/q and q (q = `head_scale_step`: walking towards or away from the camera) and rotated by
    +-`head_rotation_deg` (the head tilts, the body sways); in a wide search also the first template at
    the `head_reacquire_scales` (the head may have changed size while hidden)."""
    q, a = conf["head_scale_step"], conf["head_rotation_deg"]
    out = [run.tmpl] + [_warped(run.tmpl, 0.0, f) for f in (1 / q, q)]
    if a:
        out += [_warped(run.tmpl, d, 1.0) for d in (-a, a)]
    if wide:
        # the remembered ones too: the last may show the occluder's edge
        out += [_warped(t, 0.0, f) for t in [run.tmpl, run.ref] + run.tmpl_hist for f in conf["head_reacquire_scales"]]
    return out


def _measure(run, img, pred, search, wide, lk_pred, conf, ident=None):
    """Template match around `pred`, centre model and checks, identity checks.

    Returns ((p, NCC, anchor score, new affine part or None), None) or (None, reason). A wide
    search (re-acquisition) tries the current, first and (quadrant) rotated templates and every
    local NCC maximum above `reacquire_ncc`, nearest the prediction first. `lk_pred` (or NaN): a
    quadrant saddle further than `lk_agree_px` from it fails. `ident` = (positions to keep clear
    of (N, 2), predicted 1-sigma px or None): identity checks (see _identity)."""
    if not wide and run.kind == "head":
        best = max((_ncc_peak(img, t, pred, search) for t in _head_templates(run, conf, False)), key=lambda c: c[1])
        p, score = best
        if p is None:
            return None, "outside_image"
        if score < conf["min_ncc"]:
            return None, "low_ncc"
        cands = [(p, score)]
    elif not wide and run.kind == "wheel":
        # near the prediction and near the current template's best match (a turning wheel's template may miss it)
        starts = [np.asarray(pred, float), _ncc_peak(img, run.tmpl, pred, search)[0]]
        p, score = max((_wheel_peak(run, img, q, conf) for q in starts if q is not None), key=lambda c: c[1])
        if p is None:
            return None, "outside_image"
        if score < conf["wheel_min_ncc"]:
            return None, "low_ncc"
        cands = [(p, score)]
    elif not wide:
        p, score = _ncc_peak(img, run.tmpl, pred, search)
        if p is not None and score < conf["min_ncc"] and run.mask is not None:
            # the background round a vehicle point changed: its own pixels only, of the current template or of
            # the first one as it looks now
            mask = _in_image_frame(run, run.mask, nearest=True)
            p, score = max((_ncc_peak(img, t, pred, search, mask) for t in (run.tmpl, _in_image_frame(run, run.ref))),
                           key=lambda c: c[1])
        if p is None:
            return None, "outside_image"
        if score < conf["min_ncc"]:
            return None, "low_ncc"
        cands = [(p, score)]
    else:
        near = conf["head_reacquire_ncc"] if run.kind == "head" else conf["reacquire_ncc"]
        if run.mask is not None:  # a vehicle point whose own pixels are known: its masked ECC check decides
            near = conf["mask_reacquire_ncc"]
        tmpls = [run.tmpl, run.ref]
        if run.kind == "head":
            tmpls = _head_templates(run, conf, True)
        if run.kind == "quadrant":
            tmpls += [_rotated(run.tmpl, a) for a in conf["reacquire_rotations_deg"] if a]
        mask = _in_image_frame(run, run.mask, nearest=True)
        if run.vehicle and run.kind == "texture" and conf["vehicle_mask"]:
            # a rigid body: the first template also as it looked when last seen (its affine part)
            tmpls.append(_in_image_frame(run, run.ref))
        found = [c for t in tmpls for c in _ncc_candidates(img, t, pred, search, near, mask)]
        if run.kind == "wheel":  # its turn-invariant polar image too (a turning wheel's template does not match)
            q, sc = _wheel_peak(run, img, pred, conf)
            found += [] if q is None else [(q, max(sc, near))]
        if not found:
            return None, "outside_image"
        found = sorted((c for c in found if c[1] >= near), key=lambda c: np.hypot(*(c[0] - pred)))
        cands = []
        for c in found:  # the same peak found with several templates: keep it once
            if all(np.hypot(*(c[0] - d[0])) > 1.0 for d in cands):
                cands.append(c)
        if not cands:
            return None, "low_ncc"
    reasons = []
    for p, score in cands[: conf["reacquire_candidates"]]:
        m, why = _anchor(run, img, p, score, wide, lk_pred, conf)
        if m is None:
            reasons.append(why)
            continue
        if ident is not None:
            why = _identity(run, m[0], pred, ident[0], ident[1], conf)
            if why:
                reasons.append(why)
                continue
        return m, None
    return None, ("identity_gate" if "identity_gate" in reasons else reasons[0])


def _wheel_peak(run, img, pred, conf):
    """Wheel target: the best polar-image match (subpixel.wheel_match, every turn) on a 1 px grid within
    `wheel_search_px` of `pred`: (p, correlation) or (None, -1) when the wheel does not fit in the image there."""
    img = np.asarray(img, np.float32)
    best, q = -1.0, None
    search = conf["wheel_search_px"]
    s = int(math.ceil(search))
    for dy in range(-s, s + 1):
        for dx in range(-s, s + 1):
            if dx * dx + dy * dy <= search * search:
                c = np.asarray(pred, float) + (dx, dy)
                v = wheel_match(img, c, run.wheel_grid, run.wheel_ref, conf["wheel_keep"])
                if v > best:
                    best, q = v, c
    return (q, best) if best > -1.0 else (None, -1.0)


def _anchor(run, img, p, score, wide, lk_pred, conf):
    """Centre model at the NCC match p and its checks: ((q, score, anchor, affine part or None),
    None) or (None, reason)."""
    if run.kind == "quadrant":
        q, s = _saddle_at(img, p, run.saddle_sigma, run.saddle_radius, conf["saddle_max_shift_px"])
        if q is None or s < conf["saddle_min_strength"]:
            return None, "occluded"
        sym = point_symmetry(img, q, conf["symmetry_radius_px"])
        need = min(conf["min_symmetry"], run.sym_ref - conf["symmetry_drop"])
        if wide:
            need = min(
                conf["min_symmetry"] + 0.5 * (1 - conf["min_symmetry"]), run.sym_ref - 0.5 * conf["symmetry_drop"]
            )
        if sym < need:
            return None, "occluded"
        if np.isfinite(lk_pred[0]) and np.hypot(*(q - lk_pred)) > conf["lk_agree_px"]:
            return None, "forward_backward"
        return (q, score, max(0.0, sym), None), None
    if run.kind in ("circle", "ellipse", "blob"):
        q, sc = _centre_at(run.kind, img, p, run.r, conf, conf["drift_max_px"])
        if q is None:
            return None, "occluded"
        if run.kind in ("circle", "ellipse"):
            sym = point_symmetry(img, q, run.r)
            need = min(conf["circle_min_symmetry"], run.sym_ref - conf["symmetry_drop"])
            if wide:
                need = min(
                    conf["circle_min_symmetry"] + 0.5 * (1 - conf["circle_min_symmetry"]),
                    run.sym_ref - 0.5 * conf["symmetry_drop"],
                )
            # circle: its radial score; ellipse: its centre is fixed (not symmetric along a line, as an edge is)
            weak = sc < (conf["circle_min_radial"] if run.kind == "circle" else conf["ellipse_min_condition"])
            if weak or sym < need:
                return None, "occluded"
            return (q, score, max(0.0, sym), None), None
        rel = sc / max(run.sym_ref, 1e-9)  # blob: LoG strength relative to the pick
        if rel < conf["blob_min_strength"]:
            return None, "occluded"
        return (q, score, float(min(1.0, rel)), None), None
    if run.kind == "wheel":  # the polar image that matches the pick frame's best, an occluded sector left out
        q, cc = wheel_center(img, p, run.wheel_grid, run.wheel_ref, conf["wheel_keep"], conf["drift_max_px"])
        if q is None or cc < conf["wheel_reacquire_ncc" if wide else "wheel_min_ncc"]:
            return None, "occluded"
        return (q, score, cc, None), None
    if run.kind == "head":  # a turning head has no fixed appearance to re-align to: its centre is the blob's
        # at the head's scale, which follows the head (walking towards or away from the camera): of the
        # LoG scales sigma / head_sigma_step, sigma, sigma x head_sigma_step, the strongest scale-normalised
        # blob (strength x sigma^2), compared with the pick's
        sg0 = run.blob_sigma
        best = None
        steps = (1.0, 1 / conf["head_sigma_step"], conf["head_sigma_step"]) if conf["head_sigma_step"] > 1 else (1.0,)
        for f in steps:
            sg = float(np.clip(sg0 * f, conf["head_sigma_range_px"][0], conf["head_sigma_range_px"][1]))
            q, st = blob_refine(img, p, sg, max_shift=conf["drift_max_px"])
            # another scale only when clearly stronger (head_sigma_switch): scale noise moves the centre
            gain = 1.0 if best is None or best[2] != sg0 else conf["head_sigma_switch"]
            if q is not None and (best is None or st * sg * sg > gain * best[1] * best[2] ** 2):
                best = (q, st, sg)
        ref = run.sym_ref * run.blob_sigma0 ** 2
        if best is None or best[1] * best[2] ** 2 < conf["head_min_strength"] * ref:
            return None, "occluded"
        q, st, sg = best
        run.sigma_next = sg
        return (q, score, float(min(1.0, st * sg * sg / max(ref, 1e-9))), None), None
    if conf["drift_correction"]:
        mask = run.mask if wide else None  # re-acquisition: the pixels that move with the point only
        q, lin, cc = _ecc_to_reference(img, run.ref, p, run.lin, mask=mask)
        if (q is None or cc < conf["drift_ref_ncc"]) and mask is None and run.mask is not None:
            mask = run.mask  # tracking: the background round a vehicle point changed; its own pixels only
            q, lin, cc = _ecc_to_reference(img, run.ref, p, run.lin, mask=mask)
        if q is None or cc < conf["drift_ref_ncc"] or np.hypot(*(q - p)) >= conf["drift_max_px"]:
            return None, "occluded"
        return (q, score, cc, lin), None
    return (p, score, 1.0, None), None


def _identity(run, q, pred, keep_clear, sigma, conf):
    """'identity_gate' when position q cannot be this point's, else None: q is on another tracked
    point or a reference point (`keep_clear`), on a place found earlier to hold a static
    look-alike, outside the motion model's gate (`sigma` px predicted 1-sigma, gate
    `gate_sigma` x sigma, at least `gate_min_px`), or a look-alike of the target already stood
    at q in the last frame the point was found elsewhere (a static target of the same pattern)."""
    sep = conf["min_separation_px"]
    for pts in (keep_clear, run.banned):
        if pts is not None and len(pts) and np.min(np.hypot(*(np.asarray(pts, float).reshape(-1, 2) - q).T)) < sep:
            return "identity_gate"
    if sigma is not None and np.ndim(sigma) == 1:  # per-axis gate
        if np.any(np.abs(q - pred) > np.maximum(conf["gate_min_px"], conf["gate_sigma"] * np.asarray(sigma))):
            return "identity_gate"
    elif sigma is not None and np.hypot(*(q - pred)) > max(conf["gate_min_px"], conf["gate_sigma"] * sigma):
        return "identity_gate"
    if run.last_img is not None and np.hypot(*(q - run.pos)) > 2 * run.r + 2:
        for t in (run.ref, run.tmpl):
            p2, sc = _ncc_peak(run.last_img, t, q, 2)
            if p2 is not None and sc >= conf["lookalike_ncc"]:
                run.banned.append(np.asarray(q, float).copy())
                return "identity_gate"
    return None


def _model_fit(hist, k, conf):
    """The motion model's polynomial fit to the last `model_frames` found positions `hist`
    [(frame, u, v)], for a prediction at frame k: (history array, frames to k, degree, design matrix,
    coefficients (per axis), degrees of freedom, the design row at k). Degree 2 (an acceleration term)
    only where the history spans the extrapolation (a quadratic runs away beyond it)."""
    h = np.array(hist[-int(conf["model_frames"]):], float)
    f0 = h[-1, 0]
    t = h[:, 0] - f0
    n = len(h)
    dt = abs(k - f0)
    span = float(np.ptp(t)) if n > 1 else 0.0
    deg = 2 if (n >= 6 and dt <= span / 2) else 1 if n >= 2 else 0
    A = np.vander(t, deg + 1)
    coef = np.linalg.lstsq(A, h[:, 1:], rcond=None)[0]
    return h, dt, deg, A, coef, n - deg - 1, np.vander([float(k - f0)], deg + 1)[0]


def _model(hist, k, conf):
    """Constant-acceleration motion model (px, per image axis) fitted to the last `model_frames`
    found positions `hist` [(frame, u, v)]: (predicted (u, v) at frame k, predicted 1-sigma px).
    The sigma combines the fit's extrapolation variance (position noise at least
    `model_noise_px`) with an unmodelled acceleration of `model_accel_px` px/frame^2."""
    h, dt, deg, A, coef, dof, x = _model_fit(hist, k, conf)
    s2 = float(((h[:, 1:] - A @ coef) ** 2).sum()) / (2 * dof) if dof > 0 else 0.0
    s2 = max(s2, conf["model_noise_px"] ** 2)
    var = s2 * (1 + float(x @ np.linalg.pinv(A.T @ A) @ x)) + (0.5 * conf["model_accel_px"] * dt * dt) ** 2
    return x @ coef, math.sqrt(var)


def _model_axis_sigma(hist, k, conf, head=False):
    """Predicted 1-sigma px per image axis (u, v) of _model's prediction at frame k: _model's
    formula with each axis's own fit residual (at least `model_noise_px`). head: the unmodelled
    acceleration is `head_accel_ratio` x the fitted speed (px/frame), at least `head_accel_min_px`, at
    most `model_accel_px` (a pedestrian speeds up, slows down or turns by a fraction of their speed per
    frame: a slow head's gate stays narrow)."""
    h, dt, deg, A, coef, dof, x = _model_fit(hist, k, conf)
    s2 = ((h[:, 1:] - A @ coef) ** 2).sum(0) / dof if dof > 0 else np.zeros(2)
    s2 = np.maximum(s2, conf["model_noise_px"] ** 2)
    acc = conf["model_accel_px"]
    if head:
        speed = float(np.hypot(*coef[-2])) if deg >= 1 else 0.0  # px/frame at the last found frame
        acc = min(acc, max(conf["head_accel_min_px"], conf["head_accel_ratio"] * speed))
    var = s2 * (1 + float(x @ np.linalg.pinv(A.T @ A) @ x)) + (0.5 * acc * dt * dt) ** 2
    return np.sqrt(var)


def _abscissa(run, k):
    """The motion model's abscissa (steps) of frame k: k, shifted by the frame intervals that timing jumps
    (dropped/repeated frames, TIMING_MULTIPLES) added since the start, in the run's direction."""
    return k + run.direction * run.step_shift


def _inside(img, p, r):
    h, w = img.shape
    return r <= p[0] <= w - 1 - r and r <= p[1] <= h - 1 - r


# steps per frame tried when a fast point is not found one step on, or found off it (_timing_step): one drop,
# a repeated frame, runs of 2-5 drops
TIMING_MULTIPLES = (2.0, 0.0, 3.0, 4.0, 5.0, 6.0)


def _timing_step(run, img, conf, others):
    """The point found at a step multiple of a dropped or repeated frame (TIMING_MULTIPLES: "it moved twice as
    far", "it did not move", runs of 2-5 dropped frames): (measurement, multiple, px from that multiple's
    prediction) of the match nearest its own prediction (a look-alike off a whole multiple loses to the point
    itself), or None when no multiple finds it."""
    best = None
    for mult in TIMING_MULTIPLES:
        pred = run.pos + run.vel * mult
        m, _ = _measure(run, img, pred, conf["search_px"], False, np.full(2, np.nan), conf, (others, None))
        if m is None:
            continue
        off = float(np.hypot(*(m[0] - pred)))
        if best is None or off < best[2]:
            best = (m, mult, off)
        if off < 0.5 * conf["timing_check_px"]:
            break
    return best


def _step(run, img, k, lk_pred, conf, others):
    """Advance `run` to frame k. `lk_pred` (2,) or NaN; `others`: positions in frame k that this
    point cannot be at (other tracked points found in that frame, reference points).

    First around a forward-backward consistent LK prediction; if that fails, around the
    constant-velocity prediction. A wide search (re-acquisition after lost frames, or a first
    step without a valid LK prediction) is held to the stricter re-acquisition thresholds,
    tries the first template and, for quadrant targets, the last template rotated (the target
    may have turned while hidden), is centred on the motion model's prediction and gated by its
    uncertainty, must keep clear of other points and static look-alikes, and starts a new
    segment. A lost point the model puts outside the image is not searched for. A point declared
    moving whose re-acquired segment stands still while the model before the loss moves is a
    look-alike: the segment is undone and the point is lost again. A fast point not found one step
    on, or found further than `timing_check_px` from it, is looked for at the step multiples of
    dropped/repeated frames (_timing_step); such a jump leaves the velocity as it was and adds its
    skipped steps to the model's abscissa. A lost frame gets its reason in run.lost."""
    lost = run.gap > 0
    m = why = None
    lk_failed = conf["predictor"] == "lk" and not lost and not np.isfinite(lk_pred[0])
    if not lost and np.isfinite(lk_pred[0]):
        m, why = _measure(run, img, lk_pred, conf["search_px"], False, lk_pred, conf)
    wide = False
    pred = run.pos + run.vel * (run.gap + 1)
    if m is None:
        sigma = None
        if lost and len(run.hist) >= 2:
            pred, sigma = _model(run.hist, _abscissa(run, k), conf)
            if run.kind == "head":  # per image axis, and a walker changes speed by a fraction of it per frame
                sigma = _model_axis_sigma(run.hist, _abscissa(run, k), conf, head=True)
        search = (
            conf["search_velocity_px"]
            + float(np.abs(run.vel).max()) * (0.5 + run.gap)
            + conf["reacquire_grow_px"] * run.gap
        )
        wide = lost or run.steps < 2
        if run.steps < 2 and not lost:  # no velocity yet: the point may move far in one frame (CCTV)
            search = max(search, conf["search_first_px"])
        search = int(math.ceil(min(search, conf["search_max_px"])))
        if lost and sigma is not None and not _inside(img, pred, run.r):
            # the motion model puts the lost point outside the image: whatever matches inside is another object
            why = "outside_image"
        else:
            m, why = _measure(run, img, pred, search, wide, np.full(2, np.nan), conf, (others, sigma))
    timing = False
    if not lost and run.steps >= 1 and np.abs(run.vel).max() > conf["search_px"]:
        # CCTV drops and repeats frames: when a fast point is not found one step on, or found further than
        # timing_check_px from it (a look-alike of the same vehicle, e.g. its other hub, can stand there after a
        # run of drops), it is looked for at the step multiples of dropped/repeated frames (from the first step on)
        off1 = np.inf if m is None else float(np.hypot(*(m[0] - (run.pos + run.vel))))
        if off1 > conf["timing_check_px"]:
            alt = _timing_step(run, img, conf, others)
            if alt is not None and (m is None or alt[2] < min(0.5 * off1, conf["timing_check_px"])):
                m, mult, timing = alt[0], alt[1], True
    if m is None:
        if not _inside(img, pred, run.r):
            why = "outside_image"
        elif lk_failed and why == "low_ncc":
            why = "forward_backward"
        run.lost[k] = why or "low_ncc"
        run.gap += 1
        if run.gap > conf["max_lost_frames"]:
            run.done = True
        return None
    p, score, anchor, lin = m
    if lin is not None:
        run.lin = run.lin_of[k] = lin
    if run.kind == "head" and run.sigma_next > 0:
        run.blob_sigma = run.sigma_next
    if wide:
        if lost:
            run.snap = {"pos": run.pos.copy(), "vel": run.vel.copy(), "hist": list(run.hist), "last_img": run.last_img,
                        "tmpl": run.tmpl, "lin": run.lin.copy(), "steps": run.steps, "first": k,
                        "blob_sigma": run.blob_sigma, "step_shift": run.step_shift,
                        "mask": (list(run.mask_stack), run.mask_at, run.mask)}
        run.seg += 1
        run.reacquired[run.seg] = float(np.hypot(*(p - pred)))
    run.seg_of[k] = run.seg
    step = (p - run.pos) / (run.gap + 1)
    if not timing:  # a dropped/repeated frame says nothing about the point's speed
        run.vel = step if (run.gap or run.steps == 0) else 0.5 * run.vel + 0.5 * step
    else:  # the point moved `mult` steps in one frame interval: the model's abscissa counts them
        run.step_shift += mult - 1.0
    run.pos = p
    run.gap = 0
    run.steps += 1
    u, v = _at_pick(run, p)
    run.out[k] = (float(u), float(v), float(max(0.0, score) * anchor))
    run.hist.append((_abscissa(run, k), float(p[0]), float(p[1])))
    run.last_img = img
    if run.vehicle and run.kind == "texture" and conf["vehicle_mask"]:
        _update_mask(run, img, p, conf)
    if score >= conf["update_ncc"]:
        if run.kind == "head":  # templates of the last frames: the one at the loss may show the occluder's edge
            run.tmpl_hist = (run.tmpl_hist + [run.tmpl])[-int(conf["head_memory_frames"]):]
        run.tmpl = _patch(img, p, run.r)
    if run.snap is not None and abs(k - run.snap["first"]) + 1 >= conf["stop_frames"]:
        snap, run.snap = run.snap, None
        if run.moving and _stopped_dead(run, snap, k, conf):
            seg = [f for f, sg in run.seg_of.items() if sg == run.seg]
            for f in seg:
                run.out.pop(f, None)
                run.seg_of.pop(f)
                run.lost[f] = "stopped_dead"
            run.banned.append(p.copy())
            run.pos, run.vel, run.hist, run.last_img = snap["pos"], snap["vel"], snap["hist"], snap["last_img"]
            run.tmpl, run.lin, run.steps, run.step_shift = snap["tmpl"], snap["lin"], snap["steps"], snap["step_shift"]
            run.blob_sigma = snap["blob_sigma"]
            run.mask_stack, run.mask_at, run.mask = snap["mask"]
            run.gap = int(round(abs(_abscissa(run, k) - snap["hist"][-1][0])))
            return None
    return p


def _in_image_frame(run, a, nearest=False):
    """A first-template-frame array (the first template; its mask, `nearest`) as it lies in the image now:
    warped about the centre by the run's affine part (the ECC's; texture targets); None stays None."""
    if a is None or np.allclose(run.lin, np.eye(2), atol=1e-6):
        return a
    c = np.array([run.r, run.r], np.float32)
    M = np.column_stack([run.lin, c - run.lin @ c]).astype(np.float32)
    flags = cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR
    return cv2.warpAffine(a, M, a.shape[::-1], flags=flags, borderMode=cv2.BORDER_REPLICATE)


def _update_mask(run, img, p, conf):
    """Rigid-body support of a vehicle point's texture template (the pixels that move with the point, not
    the background seen behind it or round its corner): the image around the point, warped into the first
    template's frame (the ECC's affine part: scale change cancelled) and normalised to zero mean and unit
    variance, is kept each time the point has moved `mask_step_px` since the last one kept (the last
    `mask_max_patches`). Once `mask_min_patches` are kept, a pixel whose normalised grey level varies by
    less than `mask_max_std` over them moves with the point; when at least `mask_min_share` of the template
    does, only those pixels count in its NCC matches and its ECC re-alignment (else all do). A point that has
    not moved against its background yet keeps the whole template."""
    if run.mask_at is not None and np.hypot(*(p - run.mask_at)) < conf["mask_step_px"]:
        return
    r = run.r
    c = np.array([r, r], float)
    W = np.column_stack([run.lin, np.asarray(p, float) - run.lin @ c]).astype(np.float32)
    P = cv2.warpAffine(np.asarray(img, np.float32), W, (2 * r + 1, 2 * r + 1),
                       flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REPLICATE)
    sd = float(P.std())
    if sd < MIN_TEMPLATE_STD:
        return
    run.mask_stack = (run.mask_stack + [(P - float(P.mean())) / sd])[-int(conf["mask_max_patches"]):]
    run.mask_at = np.asarray(p, float).copy()
    if len(run.mask_stack) < conf["mask_min_patches"]:
        return
    m = (np.std(run.mask_stack, axis=0) < conf["mask_max_std"]).astype(np.float32)
    run.mask = m if float(m.mean()) >= conf["mask_min_share"] else None


def _stopped_dead(run, snap, k, conf):
    """True when the segment re-acquired at frame snap['first'] has moved less than
    `stop_ratio` x what the motion model before the loss predicts over the same frames, and that
    prediction is at least `stop_min_px`: a body declared moving does not stop dead while hidden."""
    f0 = snap["first"]
    shift = run.direction * snap["step_shift"]
    a, _ = _model(snap["hist"], f0 + shift, conf)
    b, _ = _model(snap["hist"], k + shift, conf)
    pred = float(np.hypot(*(b - a)))
    moved = float(np.hypot(run.out[k][0] - run.out[f0][0], run.out[k][1] - run.out[f0][1]))
    return pred >= conf["stop_min_px"] and moved < conf["stop_ratio"] * pred


def _static_crop(run, img, k, conf):
    """Keep the image around a static point's fixed position in frame k (uint8, `static_search_px` + the
    template radius + 2 px around it), for _static_finish; None (outside_image) when it does not fit."""
    h = run.r + int(conf["static_search_px"]) + 2
    cx, cy = int(round(run.start_pos[0])), int(round(run.start_pos[1]))
    H, W = img.shape
    if cx - h < 0 or cy - h < 0 or cx + h + 1 > W or cy + h + 1 > H:
        run.lost[k] = "outside_image"
        return
    run.crops[k] = np.ascontiguousarray(img[cy - h: cy + h + 1, cx - h: cx + h + 1])


def _unit_rows(x):
    x = np.asarray(x, np.float64).reshape(len(x), -1)
    x = x - x.mean(1, keepdims=True)
    return x / np.maximum(np.linalg.norm(x, axis=1, keepdims=True), 1e-9)


def _static_appearance(runs, conf):
    """The appearance a static point has in most frames (`runs`: its run-0 runs, both directions). A
    static body does not move, so every frame shows it at its fixed position, unless something passes in
    front. The patches at that position in up to `static_appearance_samples` frames (evenly spaced over
    the clip) are compared with each other (NCC); the appearance shared by the most frames (NCC >=
    `static_agree_ncc`) is the point's. Returns (frames sharing it, the frame most alike to them) when it
    is shared by at least `static_switch_ratio` x as many frames as the pick's template (the pick's frame
    shows something passing: a car over a rail), else None (the pick's template is kept)."""
    crops = {k: c for r in runs for k, c in r.crops.items()}
    frames = sorted(crops)
    if len(frames) < 3:
        return None
    n = int(conf["static_appearance_samples"])
    if len(frames) > n:
        frames = [frames[i] for i in np.linspace(0, len(frames) - 1, n).round().astype(int)]
    Z = _unit_rows(_static_patches(runs[0], crops, frames))
    C = Z @ Z.T
    agree = C >= conf["static_agree_ncc"]
    own = int((Z @ _unit_rows([runs[0].ref])[0] >= conf["static_agree_ncc"]).sum())
    score = agree.sum(1) + (C * agree).sum(1) / (len(frames) + 1)  # most frames, then most alike
    b = int(np.argmax(score))
    if agree[b].sum() < conf["static_switch_ratio"] * max(own, 1):
        return None
    return [frames[i] for i in np.flatnonzero(agree[b])], int(frames[b])


def _static_patches(run, crops, frames):
    """The run's template-sized patches at its fixed position in `frames` (from the crops)."""
    h = crops[frames[0]].shape[0] // 2
    c = np.asarray(run.start_pos, float) - np.round(run.start_pos) + h  # the fixed position in crop coordinates
    return [_patch(crops[f], c, run.r) for f in frames]


def _structure(tmpl):
    """(eigenvalue ratio small / large, unit normal (u, v)) of the template's structure tensor, gradients
    weighted by a Gaussian of sigma = template radius / 2 (the centre counts most)."""
    r = tmpl.shape[0] // 2
    gx = cv2.Sobel(tmpl, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(tmpl, cv2.CV_32F, 0, 1, ksize=3)
    y, x = np.mgrid[-r: r + 1, -r: r + 1]
    w = np.exp(-(x * x + y * y) / (2 * (r / 2) ** 2))
    J = np.array([[float((w * gx * gx).sum()), float((w * gx * gy).sum())],
                  [float((w * gx * gy).sum()), float((w * gy * gy).sum())]])
    ev, vec = np.linalg.eigh(J)
    return (float(ev[0] / ev[1]) if ev[1] > 0 else 1.0), vec[:, 1].astype(float)


def _static_check(run, crop, normal, conf):
    """(position px, NCC) of a static point in one frame's crop, or None (static_check).

    2-D rule: NCC over centres within `static_search_px` of the fixed position; kept at the sub-pixel peak
    nearest it when that is within `static_max_shift_px`, scores >= `static_min_ncc` and is the best in the
    window (less `static_margin`): the template matches there better than anywhere nearby, however low
    the NCC. An edge-like template (`normal`) fails that rule wherever noise moves the peak along the edge,
    so it is judged along the normal only: NCC at the fixed position moved by -S..S px along the normal,
    the position along the edge held at the pick's; kept when that peak is within `static_max_shift_px`
    and scores >= `static_edge_min_ncc` (an edge alone is a weak check: a passer-by may cover most of the
    template and leave the edge), or >= `static_min_ncc` where the 2-D rule passes too."""
    h = crop.shape[0] // 2
    off = np.round(run.start_pos) - h  # crop origin in the image
    a = np.asarray(run.start_pos, float) - off
    S = int(conf["static_search_px"])
    # the 2-D rule; the window: centres within S px of the crop's centre (the fixed position, rounded)
    res = cv2.matchTemplate(crop[2: 2 * h - 1, 2: 2 * h - 1].astype(np.float32), run.ref, cv2.TM_CCOEFF_NORMED)
    o = 2  # res[i, j] is the score at centre (o + r + j, o + r + i) of the crop
    ci, cj = int(round(a[1])) - o - run.r, int(round(a[0])) - o - run.r
    w = max(1, int(math.ceil(conf["static_max_shift_px"])))
    sub = res[max(0, ci - w): ci + w + 1, max(0, cj - w): cj + w + 1]
    i, j = np.unravel_index(int(np.argmax(sub)), sub.shape)
    i, j = i + max(0, ci - w), j + max(0, cj - w)
    score = float(res[i, j])
    dx, dy = _parabolic(res, i, j)
    p = np.array([o + run.r + j + dx, o + run.r + i + dy])
    ok2 = (np.hypot(*(p - a)) <= conf["static_max_shift_px"] and score >= conf["static_min_ncc"]
           and score >= float(res.max()) - conf["static_margin"])
    if normal is None:
        return (p + off, score) if ok2 else None
    base = np.asarray(run.pick_px, float) - off  # the pick's position along the edge
    base = base + float((a - base) @ normal) * normal  # ... on the normal through this run's position
    ts = np.arange(-S, S + 1, dtype=float)
    ncc = _unit_rows([_patch(crop, base + t * normal, run.r) for t in ts]) @ _unit_rows([run.ref])[0]
    i = int(np.argmax(ncc))
    score = float(ncc[i])
    dt = 0.0
    if 0 < i < len(ts) - 1:
        den = ncc[i - 1] - 2 * ncc[i] + ncc[i + 1]
        dt = 0.5 * (ncc[i - 1] - ncc[i + 1]) / den if den < 0 else 0.0
    t = ts[i] + dt
    if abs(t) > conf["static_max_shift_px"] or score < conf["static_min_ncc"]:
        return None
    if score < conf["static_edge_min_ncc"] and not ok2:
        return None
    return base + t * normal + off, score


def _static_finish(runs, conf):
    """Verify a static point (`runs`: all its runs, every repeat, both directions) in every frame kept by
    _static_crop, after tracking (a static body does not move: nothing to predict or search for). Its
    template is the appearance it has in most frames (_static_appearance, decided on run 0; each repeat
    takes the mean of its own patches in the frames sharing it). When run 0's template is edge-like
    (structure-tensor ratio < `static_edge_ratio`: a rail, a kerb, a pole; along it the image does not
    change, so noise moves an NCC peak anywhere along it), every run is judged along its template's normal
    only. NCC is invariant to gain and offset: exposure changes and compression noise lower it little. A
    frame that fails is lost ("static_check": covered by something passing, or the camera moved)."""
    by_rep = {}
    for r in runs:
        by_rep.setdefault(r.run, []).append(r)
    rep0 = by_rep.get(0, runs)
    shared = _static_appearance(rep0, conf)
    if shared is not None:
        agree, ref_frame = shared
        for rep in by_rep.values():
            crops = {k: c for r in rep for k, c in r.crops.items()}
            have = [f for f in agree if f in crops]
            if have:
                ref = np.mean(_static_patches(rep[0], crops, have), axis=0).astype(np.float32)
                for r in rep:
                    r.ref, r.ref_frame = ref, ref_frame
    edge = _structure(rep0[0].ref)[0] < conf["static_edge_ratio"]
    for run in runs:
        normal = _structure(run.ref)[1] if edge else None
        run.edge = edge
        for k in sorted(run.crops):
            m = _static_check(run, run.crops[k], normal, conf)
            if m is None:
                run.lost[k] = "static_check"
                continue
            p, score = m
            # reported at the pick (_at_pick); along an edge the position is the pick's already: only its normal part
            u, v = _at_pick(run, p) if normal is None else p - float(run.pick_off @ normal) * np.asarray(normal, float)
            run.out[k] = (float(u), float(v), float(max(0.0, score)))
            run.steps += 1
        run.crops = {}


def _crop_patches(runs):
    """(frames, template-sized patches at the fixed position) of a static point's runs (one repeat), from the
    crops _static_crop kept."""
    crops = {k: c for r in runs for k, c in r.crops.items()}
    frames = sorted(crops)
    return (frames, _static_patches(runs[0], crops, frames)) if frames else ([], [])


def _static_drift(shadows, at_pick, pick_frame, conf, n_frames):
    """(frame, px) when a static point moves in the image (the camera moves), else None. `shadows`: its run 0
    tracked as an ordinary point (both directions), with the patches where it was found; `at_pick`: frame ->
    patch at the fixed position. It moves when the shadow is found in at least `static_drift_share` of the frames
    and, over the furthest tenth (>= 3 frames) of one direction's found frames, both its median distance from
    the pick exceeds `static_drift_px` and the pick's template matches there better than at the pick by a median
    NCC of `static_drift_ncc`: an edge-like point sliding along its edge, or a shadow carried off by a passer-by
    while the pick shows the point again, does not; a shadow that follows something covering the pick is lost
    when that leaves (found in too few frames). (The pick's template, not _static_finish's appearance in most
    frames: under a moving camera the patches at the fixed position show whatever passes through it.)"""
    found = sum(len(r.out) for r in shadows) - (len(shadows) > 1)  # the pick's frame is in both directions
    if not shadows or found < conf["static_drift_share"] * n_frames:
        return None
    for r in shadows:
        z = _unit_rows([r.ref])[0]  # the pick's template
        fr = sorted((k for k in r.out if k != pick_frame and k in r.patches), key=lambda k: abs(k - pick_frame))
        if len(fr) < 5:
            continue
        tail = fr[-max(3, len(fr) // 10):]
        d = float(np.median([np.hypot(r.out[k][0] - r.start_pos[0], r.out[k][1] - r.start_pos[1]) for k in tail]))
        there = _unit_rows([r.patches[k] for k in tail]) @ z
        here = np.array([float(_unit_rows([at_pick[k]])[0] @ z) if k in at_pick else -1.0 for k in tail])
        if d > conf["static_drift_px"] and float(np.median(there - here)) > conf["static_drift_ncc"]:
            return tail[-1], d
    return None


MOVING_BODIES = ("vehicle", "pedestrian_head", "free")
STATIC_MODEL_KINDS = ("texture", "blob")  # static points of these kinds are verified in place (quadrant and
# circle targets keep their centre models, which refine them to ~0.05 px)


@dataclass
class Derived:
    """A position of a point in a frame where it was not measured (it has no Sample there), derived from the
    image motion of the other points of its rigid body (_rigid_fill): u, v px; u_std, v_std px its 1-sigma
    uncertainty; lost = why the point itself has no row there (LOST_REASONS); from_points = the points it is
    derived from; model = the image motion fitted on them (translation | similarity | affine); n_refs = frames it
    is transferred from."""

    frame: int
    u: float
    v: float
    u_std: float
    v_std: float
    lost: str
    from_points: tuple
    model: str
    n_refs: int


class Track(list):
    """Samples of one point sorted by frame (a list of Sample), with `.lost` = {frame: reason}
    for every frame of the clip that has no sample (reasons: LOST_REASONS), `.notes`: warnings
    about how it was tracked (a static point's template taken from another frame than the pick's), and
    `.derived`: Derived positions in some of its lost frames (not measurements: from its rigid body's other points)."""

    lost: dict

    def __init__(self, *a):
        super().__init__(*a)
        self.notes = []
        self.derived = []


RIGID_MODELS = {1: "translation", 2: "similarity"}  # image motion fitted on n points of a rigid body (3+: affine)


def _rigid_map(src, dst, x):
    """Map x (m, 2) by the image motion taking src (m, n, 2) to dst (m, n, 2), per row m: a translation (n = 1), a
    similarity (n = 2, exact) or an affine map (n >= 3, least squares)."""
    n = src.shape[1]
    if n == 1:
        return x + dst[:, 0] - src[:, 0]
    if n == 2:
        zs, zd = src[..., 0] + 1j * src[..., 1], dst[..., 0] + 1j * dst[..., 1]
        base = zs[:, 1] - zs[:, 0]
        s = (zd[:, 1] - zd[:, 0]) / np.where(np.abs(base) > 1e-9, base, 1e-9)
        z = zd[:, 0] + s * (x[:, 0] + 1j * x[:, 1] - zs[:, 0])
        return np.column_stack([z.real, z.imag])
    X = np.concatenate([src, np.ones(src.shape[:2] + (1,))], axis=2)  # (m, n, 3)
    M = np.linalg.pinv(X) @ dst  # (m, 3, 2)
    return np.einsum("mi,mij->mj", np.column_stack([x, np.ones(len(x))]), M)


def _rigid_fill(tracks, points, conf, shape):
    """Derived positions (Track.derived) of the points on a rigid body (body in `rigid_bodies`) in the frames where
    they have no row but other points of the same body do: the point's own pixels are covered, the body's other
    points show how it moved. Per lost frame k of point P (not `outside_image`) and the set S of the body's other
    points found in k: the `rigid_ref_frames` frames nearest k where P and all of S were found are the references;
    from each, P is carried to k by the image motion fitted on S (translation for one point, similarity for two,
    affine for more; _rigid_map); the median of those is P's derived position. Its uncertainty is measured, not
    assumed: the same transfer between every pair (a, b) of reference-able frames (up to `rigid_max_pairs`) predicts
    P(b) from P(a); the per-axis RMS error of the `rigid_check_pairs` pairs whose S moved at least as much (RMS px)
    as from k's references to k (at least `rigid_min_pairs` of them, else no row), combined with P's spread over the
    runs at the references. A row is kept when that is <= `rigid_max_sigma_px` on both axes and it lies in the
    image; points of two bodies declared alike (two vehicles) do not move together, and their transfers fail
    the check. The lost frame keeps its reason (the point was not measured there)."""
    if not conf["rigid_fill"]:
        return
    bodies = set(conf["rigid_bodies"])
    h, w = shape[:2]
    for body in bodies:
        names = [pt["name"] for pt in points if pt.get("body") == body]
        if len(names) < 2:
            continue
        found = {n: {s.frame: s for s in tracks[n][0]} for n in names}
        for name in names:
            track = tracks[name][0]
            others = [n for n in names if n != name]
            cache = {}
            for k in sorted(track.lost):
                if track.lost[k] == "outside_image":
                    continue
                seen = tuple(n for n in others if k in found[n])
                best = None
                for sub in _subsets(seen):  # the others found in k, or some of them: the best-checked transfer
                    if sub not in cache:
                        cache[sub] = _rigid_check(found, name, sub, conf)
                    d = cache[sub] and _rigid_derive(cache[sub], found, sub, k, conf)
                    if d is not None and (best is None or d[1].max() < best[1][1].max()):
                        best = (sub, d)
                if best is None:
                    continue
                sub, (uv, sd, n_refs) = best
                if sd.max() > conf["rigid_max_sigma_px"] or not (0 <= uv[0] <= w - 1 and 0 <= uv[1] <= h - 1):
                    continue
                track.derived.append(Derived(int(k), float(uv[0]), float(uv[1]), float(sd[0]), float(sd[1]),
                                             track.lost[k], sub, RIGID_MODELS.get(len(sub), "affine"), n_refs))


MAX_RIGID_SUBSETS = 32  # subsets of a body's other points tried per frame (largest first)


def _subsets(names):
    """Non-empty subsets of `names`, largest first (at most MAX_RIGID_SUBSETS)."""
    out = [c for n in range(len(names), 0, -1) for c in itertools.combinations(names, n)]
    return out[:MAX_RIGID_SUBSETS]


def _rigid_derive(chk, found, sub, k, conf):
    """(px (2,), 1-sigma px (2,), references) of the point in frame k carried from its references by the image motion
    of the points `sub` (chk: _rigid_check's), or None when that transfer is not checked as far as `sub` moved."""
    frames, P, Q, P_std, dq, res = chk
    refs = np.argsort(np.abs(frames - k), kind="stable")[: int(conf["rigid_ref_frames"])]
    Qk = np.array([[found[n][k].u, found[n][k].v] for n in sub], float)
    pred = _rigid_map(Q[refs], np.broadcast_to(Qk, Q[refs].shape), P[refs])
    d_k = float(np.median(np.sqrt(np.mean(np.sum((Q[refs] - Qk) ** 2, axis=2), axis=1))))
    at_least = np.flatnonzero(dq >= d_k)
    if len(at_least) < conf["rigid_min_pairs"]:
        return None  # the points moved further than between any pairs of frames checked: not validated
    sel = at_least[np.argsort(dq[at_least], kind="stable")[: int(conf["rigid_check_pairs"])]]
    sd = np.sqrt(np.mean(res[sel] ** 2, axis=0) + np.median(P_std[refs], axis=0) ** 2)
    return np.median(pred, axis=0), sd, len(refs)


def _rigid_check(found, name, sub, conf):
    """The reference-able frames of point `name` with the points `sub` (all found: frames (m,), P (m, 2), Q (m, n, 2),
    P's spread over the runs (m, 2), 0 where unknown) and the transfer check over pairs of them: the RMS px the
    points `sub` moved between the two frames (dq) and the error of P carried by their image motion (res, per axis).
    None with fewer than 2 such frames."""
    frames = np.array(sorted(set(found[name]).intersection(*(found[n] for n in sub))), int)
    if len(frames) < 2:
        return None
    P = np.array([[found[name][f].u, found[name][f].v] for f in frames], float)
    Q = np.array([[[found[n][f].u, found[n][f].v] for n in sub] for f in frames], float)
    P_std = np.nan_to_num(np.array([[found[name][f].u_std, found[name][f].v_std] for f in frames], float))
    m = len(frames)
    idx = np.arange(m * (m - 1))  # the ordered pairs (a, b), a != b (both directions of time), numbered
    if len(idx) > conf["rigid_max_pairs"]:  # an evenly spaced subset of them (deterministic; long clips stay small)
        idx = np.unique(np.linspace(0, m * (m - 1) - 1, int(conf["rigid_max_pairs"])).round().astype(np.int64))
    ia, ib = idx // (m - 1), idx % (m - 1)
    ib = ib + (ib >= ia)
    dq = np.sqrt(np.mean(np.sum((Q[ib] - Q[ia]) ** 2, axis=2), axis=1))
    res = P[ib] - _rigid_map(Q[ia], Q[ib], P[ia])
    return frames, P, Q, P_std, dq, res


def track_points(frames, points, conf, repeats=None, progress=None, keep_clear=None, on_frame=None):
    """Track several points through `frames` (indexable by frame number; (H, W) uint8 grey images).

    points: list of dicts {name, frame, px, target ('auto'|'quadrant'|'texture'), radius (px or
    None), body (optional: vehicle|pedestrian_head|free|static)}. keep_clear: px positions of
    static things (reference points) no re-acquired point may land on.
    Returns {name: (Track of Sample sorted by frame, target kind)}; frames where the point was
    lost (in too few runs) have no Sample and a reason in Track.lost. `on_frame(k, img, runs)`: called
    after each frame of the tracking pass with the runs active in it (those of repeat 0 at least: the
    others may be in worker processes), e.g. vidrecon.timing.FrameCrops; it must not change them."""
    n_rep = int(repeats if repeats is not None else conf["repeats"])
    if n_rep < 1:
        raise VidreconError(f"config.track.repeats: {n_rep}; must be >= 1")
    rng = np.random.default_rng(conf["seed"])
    runs, kinds, offsets = [], {}, {}
    for pt in points:
        for i in range(n_rep):
            off = np.zeros(2) if i == 0 else rng.normal(0, conf["pick_perturb_px"], 2)
            offsets[pt["name"], i] = off
            target = pt.get("target", "auto") if i == 0 else kinds[pt["name"]]
            rs, kind = _start_runs(frames, pt["name"], pt["frame"], pt["px"], conf, target,
                                   pt.get("radius"), i, off, conf["vary_windows"])
            for r in rs:
                r.moving = pt.get("body") in MOVING_BODIES
                r.vehicle = pt.get("body") == "vehicle"
                r.static = (pt.get("body") == "static" and conf["static_model"]
                            and (kinds.get(pt["name"], kind) in STATIC_MODEL_KINDS))
                r.start_pos = r.pos.copy()
                r.pick_px = np.asarray(pt["px"], float)
                if r.static and r.direction > 0:  # the pick's frame too is verified after the pass
                    r.out.pop(pt["frame"], None)
                    _static_crop(r, frames[pt["frame"]], pt["frame"], conf)
            if (i == 0 and pt.get("body") == "pedestrian_head" and pt.get("target", "auto") == "auto"
                    and kind in ("texture", "circle", "ellipse") and conf["head_model"]):
                kind = "head"  # an unmarked head: the head model (not a fixed texture, rarely a clean circle)
            if kind == "head":
                for r in rs:
                    r.kind = "head"
                if not _init_head(rs, frames[pt["frame"]], conf):
                    if i > 0:
                        raise VidreconError(f"track {pt['name']}: no head blob near the pick")
                    kind = "texture"
                    for r in rs:
                        r.kind = "texture"
            runs += rs
            if i == 0:
                kinds[pt["name"]] = kind
    # static positions: reference points and the picks of points declared static (each keeps clear of the others only)
    static = [(None, np.asarray(p, float)) for p in (keep_clear or [])]
    static += [(pt["name"], np.asarray(pt["px"], float)) for pt in points if pt.get("body") == "static"]
    clear_of = {}
    for pt in points:
        own = np.asarray(pt["px"], float)
        clear_of[pt["name"]] = [q for nm, q in static
                                if nm != pt["name"] and np.hypot(*(q - own)) >= 2 * conf["min_separation_px"]]
    # a static point's run 0 is also tracked as an ordinary point (a shadow): when that drifts away from the pick,
    # the camera moves and the point is not fixed in the image (_static_drift)
    shadows = [] if conf["static_drift_px"] <= 0 else [
        r for pt in points if any(q.static and q.name == pt["name"] for q in runs)
        for r in _start_runs(frames, pt["name"], pt["frame"], pt["px"], conf, kinds[pt["name"]], pt.get("radius"), 0,
                             np.zeros(2), conf["vary_windows"])[0]]
    for r in shadows:
        r.shadow, r.start_pos = True, r.pos.copy()
    every = runs + shadows
    _track_repeats(frames, every, conf, clear_of, n_rep, progress, on_frame)
    runs, shadows = every[:len(runs)], every[len(runs):]
    drifting = {}
    for pt in points:  # static points: verified in every frame from the image kept around them
        mine = sorted((r for r in runs if r.name == pt["name"] and r.static), key=lambda r: (r.run, -r.direction))
        if not mine:
            continue
        rep0 = [r for r in mine if r.run == 0]
        at_pick = {k: p for k, p in zip(*_crop_patches(rep0))}  # before _static_finish: it drops the crops
        _static_finish(mine, conf)
        d = _static_drift([r for r in shadows if r.name == pt["name"]], at_pick, pt["frame"], conf, len(frames))
        if d is not None:
            drifting[pt["name"]] = d
    if drifting:  # tracked again, every repeat, as ordinary points (the static model holds a point in place)
        again = []
        for pt in (q for q in points if q["name"] in drifting):
            for i in range(n_rep):
                rs, _ = _start_runs(frames, pt["name"], pt["frame"], pt["px"], conf, kinds[pt["name"]],
                                    pt.get("radius"), i, offsets[pt["name"], i], conf["vary_windows"])
                for r in rs:
                    r.start_pos, r.pick_px = r.pos.copy(), np.asarray(pt["px"], float)
                again += rs
        _track_repeats(frames, again, conf, clear_of, n_rep, None)
        runs = [r for r in runs if r.name not in drifting] + again
    _drop_mistaken_reacquisitions(runs, conf["min_separation_px"])
    if conf.get("repeats_follow_primary", True):  # absent from an older [track] table: on, as the default
        _follow_primary(frames, runs, conf)
    out = {}
    for pt in points:
        mine = [r for r in runs if r.name == pt["name"]]
        out[pt["name"]] = (_merge(mine, n_rep, conf, len(frames)), kinds[pt["name"]])
    _rigid_fill(out, points, conf, np.shape(frames[0]))  # after the merge: from the rows of the others
    _rigid_measure(frames, out, runs, points, n_rep, conf)  # a texture point's own pixels where its body puts it
    for pt in points:
        mine = [r for r in runs if r.name == pt["name"]]
        if pt["name"] in drifting:
            k, d_px = drifting[pt["name"]]
            out[pt["name"]][0].notes.append(
                f"track: {pt['name']} (static) moves in the image ({d_px:.1f} px from its pick by frame {k}): the "
                "camera moves, so it is tracked as an ordinary point, not verified at its pick (static_drift_px)")
        r0 = next((r for r in mine if r.run == 0 and r.static), None)
        if r0 is not None and r0.ref_frame is not None:
            out[pt["name"]][0].notes.append(
                f"track: {pt['name']} (static): its pick's frame {pt['frame']} shows something else at its position "
                f"than most frames do (something passing in front when it was picked?); it is verified against its "
                f"appearance in most frames instead (as in frame {r0.ref_frame}). Pick it in a frame where it is "
                "clear (track[].frame) to be sure the position is the one meant")
    return out


PARALLEL_MIN_FRAMES = 300  # shorter clips track the repeats in this process (starting a worker costs ~1 s)
SHARED_DECODE = True  # the parallel repeats read one decode of the clip (FrameRing), not one decoder each


def _pass(frames, runs, conf, clear_of, n_rep, progress=None, on_frame=None):
    """Track `runs` (any repeats' runs, both directions) frame by frame. The repeats do not
    interact: each has its own LK step (_lk_predict's share rule) and its own keep-clear list
    (`placed`), so tracking them together, one by one, or in separate processes gives the same
    positions."""
    n = len(frames)
    for d in (+1, -1):
        mine = [r for r in runs if r.direction == d]
        order = range(n) if d > 0 else range(n - 1, -1, -1)
        quant = {}  # frame -> _grey_quantiles of it, for the last two frames (exposure matching)
        for k in order:
            act = [r for r in mine if not r.done and (k - r.start) * d > 0]
            if not act:
                continue
            img, prev = frames[k], frames[k - d]
            lk_of = {}
            if conf["predictor"] == "lk" and any(r.gap == 0 and not r.static for r in act):
                if conf.get("exposure_normalise", True):  # each frame's quantiles once: frame k is the next one's prev
                    quant = {j: quant[j] if j in quant else _frame_quantiles(frames, j, im)
                             for j, im in ((k - d, prev), (k, img))}
                    qs = (quant[k - d], quant[k])
                else:
                    qs = None
                prev = match_exposure(prev, img, conf, qs)  # LK assumes constant brightness: an exposure step breaks it
            for i in sorted({r.run for r in act}):
                tracking = [r for r in act if r.gap == 0 and r.run == i and not r.static and not r.shadow]
                lk = (_lk_predict(prev, img, tracking, conf, n_rep) if conf["predictor"] == "lk"
                      else np.full((len(tracking), 2), np.nan))
                lk_of.update({id(r): lk[j] for j, r in enumerate(tracking)})
            shadows = [r for r in act if r.gap == 0 and r.shadow]  # their own LK call: the others' is unchanged
            if shadows and conf["predictor"] == "lk":
                lk_of.update({id(r): q for r, q in zip(shadows, _lk_predict(prev, img, shadows, conf, 1))})
            placed = {}  # run index -> list of positions found in frame k
            for r in sorted(act, key=lambda r: r.gap):  # tracked points first, then re-acquisitions
                others = [q for (nm, q) in placed.get(r.run, []) if nm != r.name] + clear_of[r.name]
                if r.static:  # verified after the pass (_static_finish), from the image kept around it
                    _static_crop(r, img, k, conf)
                    p = None
                else:
                    p = _step(r, img, k, lk_of.get(id(r), np.full(2, np.nan)), conf,
                              np.array(others, float).reshape(-1, 2))
                if p is not None and r.shadow:
                    r.patches[k] = _patch(img, p, r.r)
                elif p is not None:
                    placed.setdefault(r.run, []).append((r.name, p))
                if progress and r.run == 0 and not r.shadow:
                    progress()
            if on_frame is not None:
                on_frame(k, img, act)
    return runs


def _frame_quantiles(frames, k, img):
    """_grey_quantiles of frame k (`img`): from the shared decode when it computed them (FrameRing's stats: once
    per frame for all repeats' processes), else from the image; the same numbers either way."""
    q = frames.stats(k) if isinstance(frames, RingFrames) else None
    return _grey_quantiles(img) if q is None else q


def _pass_worker(source, runs, conf, clear_of, n_rep):
    """_pass in a worker process on the decode it shares with the others (source: vidrecon.video.RingFrames)
    or on its own decoder (a vidrecon.video.FramesSource)."""
    cv2.setNumThreads(1)  # one core per worker: the repeats are the parallel work
    frames = source if isinstance(source, RingFrames) else source.open()
    try:
        _pass(frames, runs, conf, clear_of, n_rep)
    finally:
        frames.close()
    for r in runs:  # only the results travel back (and a static point's template and images: _static_finish; a
        # pick-tied target's templates: _follow_primary and _rigid_measure measure the repeat with them afterwards)
        tied = r.kind in PICK_TIED_KINDS and not r.static
        r.last_img, r.snap, r.mask_stack = None, None, []
        if not tied:
            r.tmpl = None
        if not r.static and not tied:
            r.ref = None
    return runs


def _track_repeats(frames, runs, conf, clear_of, n_rep, progress, on_frame=None):
    """Run _pass on every repeat: repeat 0 here, the others in `track.workers` worker processes
    (0: one per core) when the clip is long enough and its frames can be opened again
    (Frames.source). Same positions either way (_pass); the runs keep their order in `runs`."""
    workers = int(conf.get("workers", 1))
    workers = (len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1) \
        if workers <= 0 else workers
    source = frames.source() if hasattr(frames, "source") else None
    if n_rep < 2 or workers < 2 or source is None or len(frames) < PARALLEL_MIN_FRAMES:
        _pass(frames, runs, conf, clear_of, n_rep, progress, on_frame)
        return
    # lazy import: the pool only when repeats are tracked in parallel
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    by_rep = {}
    for j, r in enumerate(runs):
        by_rep.setdefault(r.run, []).append(j)
    ctx = multiprocessing.get_context("spawn")  # not fork: the parent has decoder and OpenCV threads
    # one decode for all repeats (vidrecon.video.FrameRing) when each has a process of its own (a repeat
    # queued behind another would hold the shared decode up); the same frames, so the same tracks
    first = frames[0]
    k0 = min((r.start for r in runs if r.direction > 0), default=0)  # the forward passes start there
    quantiles = conf["predictor"] == "lk" and conf.get("exposure_normalise", True)  # _pass's exposure match
    ring = (FrameRing(source, len(by_rep), first.shape, first=k0, stats=_grey_quantiles if quantiles else None,
                      stats_len=len(EXPOSURE_QUANTILES)).start()
            if SHARED_DECODE and len(by_rep) - 1 <= workers and first.ndim == 2 else None)
    try:
        with ProcessPoolExecutor(min(workers, len(by_rep) - 1), mp_context=ctx) as ex:
            others = [i for i in by_rep if i != 0]
            futures = {i: ex.submit(_pass_worker, source if ring is None else ring.reader(1 + m),
                                    [runs[j] for j in by_rep[i]], conf, clear_of, n_rep)
                       for m, i in enumerate(others)}
            mine = frames if ring is None else ring.reader(0, frames)
            try:
                _pass(mine, [runs[j] for j in by_rep.get(0, [])], conf, clear_of, n_rep, progress, on_frame)
            finally:
                if ring is not None:
                    mine.close()  # the shared decode goes on for the workers without waiting for this pass
            for i, fut in futures.items():
                for j, r in zip(by_rep[i], fut.result()):
                    runs[j] = r
    finally:
        if ring is not None:
            ring.close()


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
            if r.out.pop(g, None) is not None:
                r.lost[g] = "identity_gate"


FOLLOW_REFUSED = ("identity_gate", "stopped_dead")  # a repeat's own lost reasons that _follow_primary respects


def _follow_primary(frames, runs, conf):
    """Repeats of a pick-tied target (PICK_TIED_KINDS) where run 0 has a row and they have none.

    A repeat measures how the position depends on the pick and the fit windows; which object is the point
    (identity) is decided by run 0, from the pick itself, in its re-acquisitions (motion-model gate, keep-clear,
    look-alike and stopped-dead checks). A texture repeat's template is cut round its perturbed pick, so it holds
    other pixels than run 0's (more or less of a background that changes, a rigid-body mask of another share):
    after an occlusion it can stay below the re-acquisition thresholds near the point while run 0 is above them,
    and the frame lost its majority (runs_disagree). So where run 0 has a row and a repeat (same direction) has
    none, the repeat is searched for within `search_px` of run 0's position moved by its pick offset, with its
    own templates, rigid-body mask and centre model held to the re-acquisition thresholds (_measure's wide
    search: reacquire_ncc / mask_reacquire_ncc, the ECC check; no motion gate: the place is run 0's), its affine
    part taken from run 0's in that frame (the same surface, templates cut in the same frame). Found (and not on
    a place its own look-alike check banned), that is its row: the merge averages it and checks it against the
    others (`outlier_px`); not found, the frame keeps the repeat's reason. Not in a segment of run 0 where the
    repeat's own identity checks refused a frame (FOLLOW_REFUSED): they say run 0 took something else for the
    point there. Targets with a centre model (quadrant, circle, blob, head, ...) start every repeat at the same
    centre, so a repeat lost there failed on nearly the same pixels (its window differs by a pixel): its vote
    stands (following run 0 put the vtest head on another pedestrian in frame 39)."""
    prim = {(r.name, r.direction): r for r in runs if r.run == 0 and not r.shadow}
    nan2 = np.full(2, np.nan)
    sep = conf["min_separation_px"]
    todo = []
    for j, rr in enumerate(runs):
        r0 = prim.get((rr.name, rr.direction))
        if rr.run == 0 or rr.shadow or rr.static or r0 is None or r0.static or rr.kind not in PICK_TIED_KINDS:
            continue
        # not in a segment of run 0 where the repeat's own identity checks refused a frame (the motion gate, a
        # look-alike, a dead stop): they say run 0 took something else for the point there
        refused = {r0.seg_of.get(k) for k, why in rr.lost.items() if why in FOLLOW_REFUSED and k in r0.out}
        todo += [(k, j) for k in r0.out if k not in rr.out and r0.seg_of.get(k) not in refused]
    for k, j in sorted(todo):  # in frame order: one forward pass over a clip decoded on demand
        rr = runs[j]
        r0 = prim[rr.name, rr.direction]
        img = frames[k]
        if k in r0.lin_of:  # the same surface, templates cut in the same frame: the same affine part
            rr.lin = r0.lin_of[k].copy()
        pred = np.asarray(r0.out[k][:2], float) + rr.lin.astype(float) @ rr.pick_off
        if not _inside(img, pred, rr.r):
            continue
        m, _ = _measure(rr, img, pred, conf["search_px"], True, nan2, conf)
        if m is None or (rr.banned and np.min(np.hypot(*(np.asarray(rr.banned) - m[0]).T)) < sep):
            continue
        p, score, anchor, lin = m
        if lin is not None:
            rr.lin = lin
        u, v = _at_pick(rr, p)
        rr.out[k] = (float(u), float(v), float(max(0.0, score) * anchor))
        rr.lost.pop(k, None)


def _merge(runs, n_rep, conf, n_frames):
    """Average the runs of one point per frame; drop runs far from the median (two runs that
    disagree drop the frame); keep frames found by at least `min_runs` runs (0: a majority of all `n_rep` runs).
    A run without a position in a frame (after _follow_primary) counts against it, not as an abstention: a
    row resting on fewer runs would rest on one run's identity decision (a lone run re-acquired on a passer-by is
    what the majority rejects: Dublin car_corner's run 1 in 160-168) and, from one run, have no spread (u_std
    NaN). The spread written is the sample standard deviation (ddof 1) of the runs averaged, n_runs of them:
    the scatter of one run, so a conservative 1-sigma for their mean (that of the mean is u_std / sqrt(n_runs)).
    Every other frame
    gets a reason: run 0's, else the most common among the runs, else runs_disagree (some runs
    found it) or gave_up (not searched: lost for more than max_lost_frames before)."""
    per = {}
    for r in runs:
        for f, s in r.out.items():
            per.setdefault(f, {})[r.run] = s
    out = Track()
    for f in sorted(per):
        s = _merge_frame(f, list(per[f].values()), n_rep, conf)
        if s is not None:
            out.append(s)
    _number_segments(out)
    have = {s.frame for s in out}
    out.lost = {}
    for f in range(n_frames):
        if f in have:
            continue
        r0 = [r.lost[f] for r in runs if r.run == 0 and f in r.lost]
        allr = [r.lost[f] for r in runs if f in r.lost]
        if f in per:
            out.lost[f] = "runs_disagree"
        elif r0:
            out.lost[f] = r0[0]
        elif allr:
            out.lost[f] = max(sorted(set(allr)), key=allr.count)
        else:
            out.lost[f] = "gave_up"
    return out


def _merge_frame(f, vals, n_rep, conf):
    """_merge's rule in one frame f: the Sample averaged from the runs' (u, v, quality) `vals`, or None (too few
    runs agree: a majority of all `n_rep` runs, or `min_runs`)."""
    need = conf["min_runs"] if conf["min_runs"] > 0 else (n_rep // 2 + 1)
    need = min(need, n_rep)
    a = np.array(vals)
    if len(a) > 2:
        med = np.median(a[:, :2], axis=0)
        a = a[np.hypot(*(a[:, :2] - med).T) <= conf["outlier_px"]]
    elif len(a) == 2 and np.hypot(*(a[0, :2] - a[1, :2])) > conf["outlier_px"]:
        return None  # two runs that disagree: no way to tell which is right
    if len(a) < need:
        return None
    m = a.mean(0)
    sd = a[:, :2].std(0, ddof=1) if len(a) > 1 else np.full(2, np.nan)
    return Sample(f, float(m[0]), float(m[1]), float(m[2]), float(sd[0]), float(sd[1]), len(a))


def _number_segments(track):
    """Sample.segment: the index of each sample's run of consecutive frames (track sorted by frame)."""
    seg = 0
    for i, s in enumerate(track):
        if i and s.frame != track[i - 1].frame + 1:
            seg += 1
        s.segment = seg


def _warp_to(a, lin, nearest=False):
    """_in_image_frame with the affine part `lin` (not the run's own)."""
    if a is None or np.allclose(lin, np.eye(2), atol=1e-6):
        return a
    r = a.shape[0] // 2
    c = np.array([r, r], np.float32)
    M = np.column_stack([lin, c - lin @ c]).astype(np.float32)
    flags = cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR
    return cv2.warpAffine(a, M, a.shape[::-1], flags=flags, borderMode=cv2.BORDER_REPLICATE)


def _rigid_measure(frames, out, runs, points, n_rep, conf):
    """Rows of a texture point of a rigid body measured where its body puts it (after _rigid_fill).

    In a frame where the point has a derived position (Track.derived: its body's other points found there carry it,
    with a measured 1-sigma) it was not re-acquired, because its own pixels were held to the re-acquisition
    thresholds (reacquire_ncc / mask_reacquire_ncc, the ECC check, the motion gate): those decide identity, from the
    point's appearance alone. Where the body puts it, identity is the body's, so the appearance need only be there:
    each run's first template (and its rigid-body mask), in the image's affine frame of run 0 nearest in time
    (the same surface; a repeat's own one may have been spoilt by an occluder it followed), is matched by masked NCC
    within `rigid_measure_sigma` x the derived 1-sigma (larger axis) of the derived position moved by the run's
    pick offset (a run's own row there is taken as it is). A run's match counts when its NCC peak lies inside that
    gate (a better match just outside it is something else: a passer-by's edge) and scores at least
    `rigid_measure_ncc`; the runs are merged as in _merge (a majority within `outlier_px`). The frame then has a
    row (a measurement of the point's own pixels), loses its lost reason and its derived position. Not in frames
    where the point's own identity checks refused a match (identity_gate, stopped_dead: FOLLOW_REFUSED), nor for
    targets with a centre model (they are re-acquired from it)."""
    if not conf.get("rigid_measure", True) or not conf["rigid_fill"]:
        return
    k_sig, floor = float(conf.get("rigid_measure_sigma", 3.0)), float(conf.get("rigid_measure_ncc", 0.4))
    sep = conf["min_separation_px"]
    rows = {nm: {s.frame: np.array([s.u, s.v]) for s in tr} for nm, (tr, _) in out.items()}  # before any is added
    for pt in points:
        track, kind = out[pt["name"]]
        if kind != "texture" or not track.derived:
            continue
        mine = {(r.run, r.direction): r for r in runs if r.name == pt["name"] and not r.shadow and not r.static}
        added, keep = [], []
        for x in track.derived:
            k = x.frame
            d = 1 if k >= pt["frame"] else -1
            r0 = mine.get((0, d))
            if r0 is None or track.lost.get(k) in FOLLOW_REFUSED:
                keep.append(x)
                continue
            near = min(r0.lin_of, key=lambda f: (abs(f - k), f)) if r0.lin_of else None
            lin = r0.lin_of[near] if near is not None else r0.lin
            gate = k_sig * max(x.u_std, x.v_std)
            img = frames[k]
            clear = [at[k] for nm, at in rows.items() if nm != pt["name"] and k in at]
            vals = []
            for i in range(n_rep):
                r = mine.get((i, d))
                if r is None:
                    continue
                if k in r.out:
                    vals.append(r.out[k])
                    continue
                off = lin.astype(float) @ r.pick_off
                pred = np.array([x.u, x.v]) + off
                if not _inside(img, pred, r.r + int(math.ceil(gate)) + 1):
                    continue
                p, sc = _ncc_peak(img, _warp_to(r.ref, lin), pred, int(math.ceil(gate)) + 1,
                                  _warp_to(r.mask, lin, nearest=True))
                if p is None or sc < floor or np.hypot(*(p - pred)) > gate:
                    continue
                q = p - off
                if any(np.hypot(*(q - c)) < sep for c in clear):
                    continue
                vals.append((float(q[0]), float(q[1]), float(max(0.0, sc))))
            s = _merge_frame(k, vals, n_rep, conf) if vals else None
            if s is None:
                keep.append(x)
                continue
            added.append(s)
            track.lost.pop(k, None)
        if added:
            track.extend(added)
            track.sort(key=lambda s: s.frame)
            _number_segments(track)
            track.derived[:] = keep
            track.notes.append(
                f"track: {pt['name']}: {len(added)} frames measured where its rigid body's other points put it (its "
                "own pixels, matched inside the body's predicted 1-sigma x rigid_measure_sigma; rigid_measure)")


def track_point(frames, start_frame, start_px, conf, target="auto", radius=None, progress=None, repeats=1):
    """Track one point from (start_frame, start_px); returns (samples sorted by frame, target kind)."""
    res = track_points(frames,
                       [{"name": "p", "frame": start_frame, "px": start_px, "target": target, "radius": radius}],
                       conf, repeats, progress)
    return res["p"]


def pick_frame_check(frames, pt, conf, keep_clear=None) -> dict:
    """Is the pick of a moving point labelled with the wrong frame? The pick's px is tracked from
    each frame k within +/-`pick_frame_search` of the labelled one through k +/- `pick_frame_window`
    (the case's settings and repeats). A frame "matches" when the point is found in every frame of
    that window and moves (median step >= stop_min_px): the moving thing the user clicked is at the
    px in frame k. Several such frames (e.g. the front and the rear hub passing the same px) are told
    apart by the point symmetry of the image about the px (a hub or target centred on it). Returns
    {"labelled_frame", "labelled_matches", "best_frame" (None when no other frame matches),
    "candidates": {k: {rows, of, step_px, symmetry}}}."""
    n, f0 = len(frames), int(pt["frame"])
    w, reach = int(conf["pick_frame_window"]), int(conf["pick_frame_search"])
    radius = float(pt.get("radius") or conf["template_radius_px"])
    cands = {}
    for k in range(max(0, f0 - reach), min(n, f0 + reach + 1)):
        lo, hi = max(0, k - w), min(n, k + w + 1)
        if hi - lo < w + 2:
            continue
        sub = [frames[i] for i in range(lo, hi)]
        try:
            (track, _), = track_points(sub, [{**pt, "name": "pick", "frame": k - lo}], conf,
                                       keep_clear=keep_clear).values()
        except VidreconError:  # e.g. a flat patch at the px in frame k: nothing there to track
            track = []
        uv = np.array([[q.u, q.v] for q in track]).reshape(-1, 2)
        step = float(np.median(np.hypot(*np.diff(uv, axis=0).T))) if len(uv) > 1 else 0.0
        sym = point_symmetry(np.asarray(frames[k]), np.asarray(pt["px"], float), radius)
        cands[k] = {"rows": len(track), "of": hi - lo, "step_px": step, "symmetry": float(sym),
                    "matches": bool(len(track) == hi - lo and step >= conf["stop_min_px"])}
    good = [k for k, c in cands.items() if c["matches"] and k != f0]
    best = max(good, key=lambda k: (cands[k]["symmetry"], -abs(k - f0))) if good else None
    return {"labelled_frame": f0, "labelled_matches": bool(cands.get(f0, {}).get("matches")), "best_frame": best,
            "window_frames": w, "search_frames": reach, "candidates": {int(k): c for k, c in cands.items()}}


def lost_counts(lost: dict) -> dict:
    """{reason: number of frames} of a Track.lost (or any {frame: reason}), most frequent first."""
    c = {}
    for why in lost.values():
        c[why] = c.get(why, 0) + 1
    return dict(sorted(c.items(), key=lambda kv: (-kv[1], kv[0])))


def short_track_warning(name, body, samples, n_frames, conf) -> str | None:
    """A warning naming the reasons and the settings to try when a moving point has fewer than
    `warn_min_frames` rows, or a static point with rows in fewer than `static_warn_share` of the
    frames, else None."""
    if body == "static" and len(samples) < conf["static_warn_share"] * n_frames:
        c = lost_counts(samples.lost)
        tips = "; ".join(f"{k}: {LOST_REASONS[k][1]}" for k in list(c)[:3] if k in LOST_REASONS)
        return (f"track: {name} (static) has rows in only {len(samples)} of {n_frames} frames (lost: "
                + ", ".join(f"{v} {k}" for k, v in c.items())
                + "). Something covers it in those frames, or the camera moves in a way the drift check "
                "(static_drift_px) did not catch. "
                f"Settings to try: {tips}.")
    if body not in MOVING_BODIES or len(samples) >= min(conf["warn_min_frames"], n_frames):
        return None
    c = lost_counts(samples.lost)
    tips = "; ".join(f"{k}: {LOST_REASONS[k][1]}" for k in list(c)[:3] if k in LOST_REASONS)
    return (
        f"track: {name} has rows in only {len(samples)} of {n_frames} frames (lost: "
        + ", ".join(f"{v} {k}" for k, v in c.items())
        + f"). Settings to try ([track] in a --config TOML or the "
        f'case\'s "config"): {tips}. The other stages still run; see overlay.mp4 / run.mcap for where it was lost.'
    )


def last_seen(tracks, lost):
    """{frame: [(name, u, v, reason)]}: where each lost point was last (or next) seen, for marking it."""
    out = {}
    for n, fl in lost.items():
        d = tracks.get(n)
        for f, why in fl.items():
            if d is None or not len(d["frame"]):
                u = v = None
            else:
                j = int(np.clip(np.searchsorted(d["frame"], f) - 1, 0, len(d["frame"]) - 1))
                u, v = d["u"][j], d["v"][j]
            out.setdefault(int(f), []).append((n, u, v, why))
    return out
