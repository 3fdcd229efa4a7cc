"""Calibration diagnostics: the pattern of the reference-point residuals, degenerate-geometry
warnings, the world error of one pixel on each tracked plane, and the text report.
"""
from __future__ import annotations

import cv2
import numpy as np

from vidrecon.calibrate.refine import camera_with, jacobian, pack_camera
from vidrecon.calibrate.solve import plane_fit
from vidrecon.errors import VidreconError
from vidrecon.video import peek

def residual_pattern(cam, px, res, names, conf, used=None):
    """Per-point residual summary: outliers (named), radial trend (uncorrected distortion)."""
    used = np.ones(len(px), bool) if used is None else np.asarray(used, bool)
    warns = []
    norms = np.linalg.norm(res, axis=1)
    out = {"verdict": "random (no pattern)"}
    if not used.any():
        return out, warns
    nu = norms[used]
    med = float(np.median(nu))
    out.update({"rms_px": float(np.sqrt(np.mean(nu**2))), "median_px": med, "max_px": float(nu.max()),
                "largest": [nm for nm, u in zip(names, used) if u][int(np.argmax(nu))]})
    outl = [(nm, r) for nm, r, u in zip(names, norms, used) if u and r > max(conf["outlier_px"], 4 * med)]
    for nm, r in outl:
        warns.append(f"reference point {nm}: residual {r:.2f} px is an outlier (median {med:.2f} px): check its pick "
                     "or its world coordinates")
    out["outliers"] = [nm for nm, _ in outl]
    c = np.array([cam.cx, cam.cy])
    d = (px - c)[used]
    rad = np.linalg.norm(d, axis=1)
    radial_flag = False
    if used.sum() >= 6 and rad.max() > 0:
        rc = np.sum(res[used] * d, axis=1) / np.maximum(rad, 1e-9)
        out["radial_rms_px"] = float(np.sqrt(np.mean(rc**2)))
        if np.std(rc) > 0 and np.std(rad) > 0:
            corr = float(np.corrcoef(rad**2, rc)[0, 1])
            out["radial_correlation"] = corr
            if abs(corr) > 0.7 and out["radial_rms_px"] > conf["distortion_hint_px"]:
                radial_flag = True
                warns.append(f"residuals grow radially (correlation {corr:+.2f} with r^2): lens distortion is not "
                             "modelled; set calibration.distortion = \"k1\" or \"k1k2\" (or \"auto\"), or give a lens "
                             "profile")
    if outl:
        out["verdict"] = "one large residual: outlier " + outl[0][0] if len(outl) == 1 else \
            "several large residuals: " + ", ".join(n for n, _ in outl)
    elif radial_flag:
        out["verdict"] = "radial trend: unmodelled lens distortion"
    return out, warns


def _ncc(a, b) -> float:
    a, b = a - a.mean(), b - b.mean()
    d = float(np.sqrt(np.sum(a * a) * np.sum(b * b)))
    return float(np.sum(a * b) / d) if d > 0 else 0.0


def covered_reference_points(frames, n_frames, names, picked_frames, px, res_norms, conf) -> tuple[list, dict]:
    """Reference points picked in a frame where something covers them (a wheel, a pedestrian): with
    a static camera the patch around a reference point's pick is the same in most frames; a pick
    whose patch in its labelled frame correlates (NCC) with the median of that patch over
    `cover_sample_frames` other frames below `cover_min_ncc`, while those frames agree with it
    (median NCC >= `cover_static_ncc`), is flagged with its residual. Returns (warnings, {name: info})."""
    m = int(conf["cover_sample_frames"])
    if m < 3 or n_frames < 4:
        return [], {}
    r = int(conf["cover_patch_radius_px"])
    warns, out = [], {}
    sample = [int(k) for k in np.unique(np.linspace(0, n_frames - 1, m + 1).round())]
    wanted = {}  # frame -> the points whose patch it gives: each frame is read once, in increasing order
    for j, f in enumerate(picked_frames):
        for k in [k for k in sample if k != f][:m] + [int(f)]:
            wanted.setdefault(k, []).append(j)
    patches = {}
    for k in sorted(wanted):
        img = np.asarray(peek(frames, k))  # samples: the frames decoded on the way are not kept
        for j in wanted[k]:
            patches[(j, k)] = cv2.getRectSubPix(img, (2 * r + 1, 2 * r + 1), (float(px[j][0]), float(px[j][1])),
                                                patchType=cv2.CV_32F)
    for j, (nm, f, p, rn) in enumerate(zip(names, picked_frames, px, res_norms)):
        others = [k for k in sample if k != f][:m]

        def patch(k, j=j):
            return patches[(j, int(k))]

        ps = [patch(k) for k in others]
        bg = np.median(ps, axis=0)
        if bg.std() < 2.0:
            continue  # a flat patch: NCC says nothing
        agree = float(np.median([_ncc(q, bg) for q in ps]))
        own = _ncc(patch(f), bg)
        out[nm] = {"frame": int(f), "ncc_with_other_frames": own, "other_frames_agree_ncc": agree}
        if agree >= conf["cover_static_ncc"] and own < conf["cover_min_ncc"]:
            out[nm]["flagged"] = True
            warns.append(f"reference point {nm}: its patch in its labelled frame {f} differs from the same patch in "
                         f"most other frames (NCC {own:.2f}, other frames {agree:.2f} with a static camera): something "
                         f"may cover it in frame {f} (residual {rn:.2f} px); pick it in a frame where it is clear "
                         "(reference_points[].frame)")
    return warns, out


def geometry_warnings(cam, world, px, names, info, conf):
    """Degenerate or weak reference geometry (warnings; the hard cases raise in check_geometry)."""
    warns = []
    w, h = cam.width, cam.height
    span = (px.max(0) - px.min(0)) / [w, h]
    if span.min() < 0.25:
        warns.append(f"reference points cover only {100 * span[0]:.0f}% x {100 * span[1]:.0f}% of the image: "
                     "the pose is extrapolated away from them (clustered points)")
    if len(world) >= 3:
        n, rms, s = plane_fit(world)
        if s[1] / s[0] < 0.1:
            warns.append(f"reference points are nearly collinear (spread across the line {100 * s[1] / s[0]:.0f} % of "
                         "the spread along it): the rotation about that line is weak")
        if info.get("coplanar") or info["method"] in ("homography",):
            c0 = world.mean(0)
            gr = cam.plane_grazing_deg(np.append(n, n @ c0), c0)
            info["reference_plane_grazing_deg"] = gr
            if gr < conf["grazing_min_deg"]:
                warns.append(
                    f"the reference points' plane is seen nearly edge-on ({gr:.1f} deg): focal length and pose "
                    "from it are poorly determined; add points off the plane or nearer the camera"
                )
        elif info["method"] == "dlt" and rms < 0.05 * s[0] / np.sqrt(len(world)):
            warns.append(f"reference points are nearly coplanar (rms {1000 * rms:.0f} mm off their best plane): "
                         "DLT is ill-conditioned; give the intrinsics or add points off the plane")
    return warns


def _world_jacobian(cam, free, px, plane):
    """d(world point on plane) / d(params) (3,P) at the pixel px (fixed)."""
    x0 = np.array([pack_camera(cam)[p] for p in free])
    return jacobian(lambda x: camera_with(cam, free, x).backproject_to_plane(px[None], plane)[0], x0, rel=1e-7)


def world_error(cam, cov, free, px, plane):
    """Calibration contribution to the world position of the pixel `px` on `plane`.

    Returns (std per world axis (3,) m, rss m, relative std of a 1 m in-plane length there
    (along world X projected on the plane, or Y when X is nearly normal to it))."""
    C = np.asarray(cov, float)
    p = cam.backproject_to_plane(np.asarray(px, float)[None], plane)[0]
    Jw = _world_jacobian(cam, free, px, plane)
    Cw = Jw @ C @ Jw.T
    n = np.asarray(plane[:3], float)
    ex = np.array([1.0, 0, 0]) - n[0] * n
    if np.linalg.norm(ex) < 0.3:
        ex = np.array([0, 1.0, 0]) - n[1] * n
    ex /= np.linalg.norm(ex)
    Jq = _world_jacobian(cam, free, cam.project(p + ex)[0], plane)
    g = ex @ (Jq - Jw)  # d(length of the 1 m segment)/d(params)
    return (np.sqrt(np.clip(np.diag(Cw), 0, None)), float(np.sqrt(max(np.trace(Cw), 0.0))),
            float(np.sqrt(max(g @ C @ g, 0.0))))


def check_plane_visible(cam, name, px, plane, min_deg, scene_m):
    """Raise when the tracked point's plane is parallel to its line of sight (seen edge-on),
    (nearly) contains the camera, or lies behind it. scene_m: typical camera-to-scene distance
    (m). Returns the world point of the pick."""
    n, d0 = np.asarray(plane[:3], float), float(plane[3])
    o, d = cam.rays(np.asarray(px, float)[None])
    where = f"track.{name}.plane: {np.round(plane, 4).tolist()}"
    h = float(n @ o - d0)
    if abs(h) < np.sin(np.radians(min_deg)) * scene_m:
        raise VidreconError(
            f"{where} passes {1000 * abs(h):.0f} mm from the camera, {scene_m:.1f} m from the scene, so "
            f"it is parallel to the line of sight (seen edge-on, within {min_deg:g} deg: all of it "
            "images onto one line): a point moving in it cannot be located; check the plane (a*x + b*y "
            "+ c*z = d)"
        )
    ang = float(np.degrees(np.arcsin(min(1.0, abs(d[0] @ n)))))
    if ang < min_deg:
        raise VidreconError(f"{where} is parallel to the line of sight (the ray through the pick meets it at "
                            f"{ang:.1f} deg): a point moving in it cannot be located from this camera; check the plane "
                            "(a*x + b*y + c*z = d)")
    s = -h / (d[0] @ n)
    if s <= 0:
        raise VidreconError(f"{where} lies behind the camera along the line of sight of the pick; check the plane's "
                            "sign (a*x + b*y + c*z = d)")
    return o + s * d[0]


def plane_report(cam, cov, free, case, conf, scene_m):
    """For each tracked point's plane: pixel footprint, calibration contribution (mm), edge-on checks.
    scene_m: typical camera-to-scene distance (m)."""
    warns, planes = [], []
    free = list(free)
    C = np.asarray(cov, float) if free else np.zeros((0, 0))
    for t in case.track:
        if t.px is None:
            continue
        p = check_plane_visible(cam, t.name, t.px, t.plane, conf["grazing_error_deg"], scene_m)
        gr = cam.plane_grazing_deg(t.plane, p)
        if gr < conf["grazing_min_deg"]:
            warns.append(f"track {t.name}: plane {t.plane.round(4).tolist()} is seen nearly edge-on ({gr:.1f} deg): "
                         "world positions along the line of sight are unreliable")
        mmpx = cam.mm_per_px(t.plane, p)
        entry = {"track": t.name, "plane": t.plane.tolist(), "depth_m": float(cam.depth(p)[0]), "grazing_deg": gr,
                 "mm_per_px": mmpx}
        if free and np.all(np.isfinite(C)):
            std, rss, len_std = world_error(cam, C, free, t.px, t.plane)
            entry.update({"calibration_std_mm": (1000 * std).tolist(), "calibration_mm": 1000 * rss,
                          "scale_std_pct": 100 * len_std,
                          "expected_error_mm": float(np.hypot(mmpx * conf["track_sigma_px"], 1000 * rss))})
        planes.append(entry)
    return warns, planes


def format_report(doc) -> str:
    """The calibration report as text (printed by `vidrecon calibrate`)."""
    cam = doc["camera"]
    L = [
        f"calibration: {doc['method']}"
        + (f", refined with {doc['notes']['refined_with']}" if doc["notes"].get("refined_with") else "")
        + f"; f = {cam['fx']:.1f} px"
        + (f" (+/- {doc['parameter_std']['f']:.1f})" if "f" in doc["parameter_std"] else "")
        + f", distortion {np.round(cam['dist'], 5).tolist()}"
    ]
    sel = doc["notes"].get("distortion_selection")
    if sel:
        L.append(f"  lens model chosen by {sel['criterion']}" + (f" (alpha {sel['alpha']})" if sel.get("alpha") else "")
                 + f": {sel['chosen']}")
        for r in sel["candidates"]:
            if "skipped" in r:
                L.append(f"    {r['model']:6s} skipped: {r['skipped']}")
            else:
                extra = f", F-test vs {r['f_test_vs']}: p = {r['p_value']:.3g}" if "p_value" in r else ""
                L.append(f"    {r['model']:6s} RMS {r['rms_px']:.3f} px, BIC "
                         f"{r['bic']:.1f}{extra}{'  <- chosen' if r['chosen'] else ''}")
        ho = sel.get("heldout")
        if ho:
            L.append(f"    held out ({ho['points']} points left out one at a time): {ho['chosen']} vs "
                     f"{ho['declared']}, PRESS {ho['press_chosen_px2']:.3g} vs {ho['press_declared_px2']:.3g} px^2, "
                     f"p = {ho['p_value']:.3g} (alpha {ho['alpha']}): "
                     + ("kept" if ho["passed"] else f"{ho['chosen']} rejected, the ideal lens kept"))
    if doc["notes"].get("assumption"):
        L.append("  assumption: " + doc["notes"]["assumption"])
    L.append(f"  reprojection RMS {doc['rms_px']:.3f} px, max {doc['max_px']:.3f} px over "
             f"{len(doc['reference_points'])} points; pattern: {doc['residual_pattern']['verdict']}")
    for p in doc["reference_points"]:
        L.append(f"    {p['name']:8s} {'used ' if p['used'] else 'check'} residual {p['residual_norm_px']:6.3f} px "
                 f"({p['residual_px'][0]:+.3f}, {p['residual_px'][1]:+.3f}) [{p['refined_by']}]")
    for pl in doc["planes"]:
        s = (f"  track {pl['track']}: plane {np.round(pl['plane'], 4).tolist()}, depth {pl['depth_m']:.2f} m, "
             f"{pl['mm_per_px']:.2f} mm/px")
        if "calibration_mm" in pl:
            s += (f", calibration alone {pl['calibration_mm']:.1f} mm (scale {pl['scale_std_pct']:.2f} %), "
                  f"expected {pl['expected_error_mm']:.1f} mm at {doc['track_sigma_px']} px tracking")
        L.append(s)
    for w in doc["warnings"]:
        L.append(f"  warning: {w}")
    return "\n".join(L)
