"""Stage `calibrate`: camera intrinsics, distortion and pose from reference points.

Reads the case (reference points with world coordinates in metres and their pixel picks),
refines each pick to the target's sub-pixel centre in its frame, and solves with the method the
case names in "calibration": {"method": ...} (default auto):
  - `pnp`: intrinsics known (case `camera`): PnP (IPPE when the points are coplanar);
  - `homography`: >= 4 coplanar points, intrinsics unknown: homography -> focal length (square
    pixels, principal point at the image centre) -> pose, so points on other planes are reached;
  - `dlt`: >= 6 non-coplanar points, intrinsics unknown: DLT-11 -> focal and pose;
  each then refined by Levenberg-Marquardt (scipy) or by pycolmap (`"refine": "pycolmap"`) over
  pose, focal length (when unknown) and radial distortion (when asked for, or chosen by BIC /
  F-test when `"distortion": "auto"` and the points are enough);
  - `given_pose`: the case's camera carries a pose (`camera.pose`, e.g. an imported T-Analyst
    `.tacal`): used as given; with >= 4 reference points a PnP solve checks it and its covariance
    stands for the pose's uncertainty;
  - `scale_bar` and `two_pair` (seed 000 Appendix B): scale-only methods assuming a plane facing
    the camera (vidrecon/frontal.py).
Writes calibration.json: camera (intrinsics, distortion, pose), per-point residuals (px) and
their pattern, parameter covariance (for the uncertainty of every derived metre), warnings
(outliers, radial trends, degenerate geometry, edge-on planes) and, for each tracked point's
plane, the world size of one pixel there and the calibration's own contribution (mm).
Solvers: vidrecon.calibrate.solve, .refine; diagnostics: vidrecon.calibrate.diagnostics.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from vidrecon import worldcheck
from vidrecon.calibrate.diagnostics import (
    covered_reference_points,
    format_report,
    geometry_warnings,
    plane_report,
    residual_pattern,
)
from vidrecon.calibrate.solve import (
    METHODS,
    MIN_POINTS,
    check_geometry,
    is_coplanar,
    lens_forms,
    resolve_method,
    solve,
    solve_frontal,
)
from vidrecon.camera import Camera
from vidrecon.case import load_case
from vidrecon.commands import stage_command
from vidrecon.config import stage_config
from vidrecon.errors import VidreconError
from vidrecon.outputs import provenance, read_json
from vidrecon.rundir import RunDir
from vidrecon.subpixel import refine_point, smooth
from vidrecon.video import open_case_video, peek

def _default_plane(case, method):
    if "plane" in case.calibration:
        p = np.asarray(case.calibration["plane"], float)
        return p / np.linalg.norm(p[:3]), "calibration.plane"
    if case.vehicle and case.track_point(case.vehicle["reference"]) is not None:
        t = case.track_point(case.vehicle["reference"])
        return t.plane, f"the plane of the vehicle reference {t.name}"
    planes = {tuple(np.round(t.plane, 9)) for t in case.track}
    if len(planes) == 1:
        return np.array(next(iter(planes))), "the tracked points' plane"
    raise VidreconError(f"calibration.plane: {method} needs the plane its scale applies in: set calibration.plane "
                        "[a, b, c, d] (a*x + b*y + c*z = d), e.g. the vehicle side [0, 1, 0, -0.85]")


def _frontal_points(case, method, names):
    """The reference point names a scale-only method uses, in order."""
    cal = case.calibration
    if method == "scale_bar":
        if "points" in cal:
            return list(cal["points"])
        if len(names) == 2:
            return list(names)
        raise VidreconError(
            'calibration.points: scale_bar needs the two reference points of the bar, e.g. "points": '
            f'["{names[0] if names else "s1"}", "{names[1] if len(names) > 1 else "s2"}"] (the case '
            f"has {len(names)} picked points)"
        )
    if "pairs" in cal:
        return [cal["pairs"][0][0], cal["pairs"][0][1], cal["pairs"][1][0], cal["pairs"][1][1]]
    default = ["a1", "a2", "a3", "a4"]
    if all(n in {r.name for r in case.reference_points} for n in default):
        return default
    raise VidreconError("calibration.pairs: two_pair needs two pairs of ground points 1 m apart, e.g. "
                        "\"pairs\": [[\"a1\", \"a2\"], [\"a3\", \"a4\"]] (Shang et al. 2021 [seed 000] Appendix B)")


def _intrinsics_from_case(case, w, h):
    c = case.camera
    if c is None:
        return None
    return Camera(float(c["fx"]), float(c["fy"]), float(c["cx"]), float(c["cy"]), dist=c.get("dist") or [0] * 5,
                  width=w, height=h, lens=c.get("lens", "brown"))


def _given_pose(case, known, world, px, w, h, conf):
    """The case camera's own pose (`camera.pose`, e.g. an imported .tacal): residuals of the
    reference points through it and, with >= 4 points, a PnP solve as a check whose covariance
    stands for the pose's uncertainty. Returns (camera, residuals, info, warnings)."""
    pose = case.camera["pose"]
    cam = Camera(known.fx, known.fy, known.cx, known.cy, dist=known.dist, rvec=pose["rvec"], tvec=pose["tvec"],
                 width=w, height=h)
    src = case.camera.get("profile") or "the case's camera"
    res = cam.project(world) - px if len(world) else np.zeros((0, 2))
    info = {"method": "given_pose", "pose_from": str(Path(src).name), "free_parameters": [],
            "covariance": np.zeros((0, 0)), "sigma_px": float(conf["refined_pick_sigma_px"])}
    if isinstance(case.camera.get("source"), dict):  # an imported .tacal: its conventions, as converted
        keys = ("format", "file", "convention", "axes", "pixels", "intrinsics", "lens")
        info["pose_source"] = {k: case.camera["source"][k] for k in keys if k in case.camera["source"]}
    warns = []
    if len(world) >= MIN_POINTS["pnp"]:
        solved, sres, sinfo = solve(world, px, (w, h), known, "pnp", "none", True, "scipy")
        dR = solved.R @ cam.R.T
        ang = float(np.degrees(np.arccos(np.clip((np.trace(dR) - 1) / 2, -1, 1))))
        given_rms = float(np.sqrt(np.mean(np.sum(res**2, 1))))
        solved_rms = float(np.sqrt(np.mean(np.sum(sres**2, 1))))
        info["pose_check"] = {"solved_rms_px": solved_rms, "given_rms_px": given_rms,
                              "position_difference_m": float(np.linalg.norm(solved.position - cam.position)),
                              "rotation_difference_deg": ang,
                              "note": "PnP on the reference points with the given intrinsics; its covariance is "
                                      "the uncertainty of the given pose"}
        info["free_parameters"], info["covariance"] = sinfo["free_parameters"], sinfo["covariance"]
        info["sigma_px"] = sinfo["sigma_px"]
        if given_rms > max(2.0, 3 * solved_rms):
            chk = info["pose_check"]
            warns.append(f"the camera pose from {Path(src).name} fits the reference points to {given_rms:.2f} px "
                         f"RMS, a pose solved from them to {solved_rms:.2f} px ({chk['position_difference_m']:.2f} m, "
                         f"{ang:.1f} deg apart): the reference points' world frame is not the calibration's (a "
                         ".tacal's world is turned to Z up: (X, -Y, -Z)), or the camera moved")
    else:
        warns.append(f"the camera pose from {Path(src).name} is used as given, unchecked and without uncertainty "
                     f"({len(world)} reference points; 4 give a check and the pose's uncertainty)")
    return cam, res, info, warns


def main(conf: dict | None, case_path, out_dir, video=None) -> Path:
    """Calibrate from the case's reference points; write out_dir/calibration.json and return its path."""
    case = load_case(case_path)
    conf = conf or stage_config("calibrate", case.config)
    worldcheck.check_units(case, conf)  # mm/cm surveys, before the geometry checks (a mm point is not "collinear")
    picked = [r for r in case.reference_points if r.px is not None]
    missing = [r.name for r in case.reference_points if r.px is None]
    if missing and conf["require_all_picks"]:
        raise VidreconError(f"reference_points: {', '.join(missing)} have no px yet: pick them with `vidrecon pick "
                            f"{case.path.name}`")
    # reference points are picked in whole frames (of an interlaced clip too: they do not move)
    video = (video or open_case_video(case)).frame_video
    w, h = video.size
    names, world, px_raw, px, how = [], [], [], [], []
    blurred_cache = {}
    for r in picked:
        if r.frame >= len(video):
            raise VidreconError(f"reference_points.{r.name}.frame: {r.frame} is past the last frame ({len(video) - 1})")
        if not (-0.5 <= r.px[0] <= w - 0.5 and -0.5 <= r.px[1] <= h - 0.5):
            raise VidreconError(f"reference_points.{r.name}.px: {r.px.tolist()} is outside the {w}x{h} image")
        # the frames decoded on the way are not kept: the interlace test's sampled frames stay cached for the
        # coverage check (covered_reference_points), which samples nearly the same frames
        img = peek(video.frames, r.frame)
        kind = "pick" if r.refine is False else conf["refine_picks"]
        if kind != "pick":
            if r.frame not in blurred_cache:
                blurred_cache[r.frame] = smooth(img)
            q, m = refine_point(img, r.px, blurred_cache[r.frame], kind, conf["circle_radius_px"],
                                conf["circle_min_radial"], conf["circle_min_symmetry"])
        else:
            q, m = r.px, "pick"
        names.append(r.name), world.append(r.world), px_raw.append(r.px), px.append(q), how.append(m)
    world, px, px_raw = (
        np.asarray(world, float).reshape(-1, 3),
        np.asarray(px, float).reshape(-1, 2),
        np.asarray(px_raw).reshape(-1, 2),
    )
    known = _intrinsics_from_case(case, w, h)
    method = case.calibration.get("method", conf["method"])
    distortion = case.calibration.get("distortion", conf["distortion"])
    if distortion == "auto" and known is not None and "dist" in case.camera:
        distortion = "none"  # the lens is known (camera profile / case): keep its distortion
        lens_note = "distortion from the case's camera (fixed)"
    else:
        lens_note = None
    refine_with = case.calibration.get("refine", conf["refine"])
    if method not in METHODS:
        raise VidreconError(f"calibration.method: unknown method '{method}' ({', '.join(METHODS)})")
    given = case.camera is not None and "pose" in case.camera and method == "auto"  # e.g. an imported .tacal
    if method == "auto" and len(world) == 2 and not given:
        method = "scale_bar"
    used = np.ones(len(world), bool)
    forms = {}  # competing lens forms (a lens chosen from the data only)
    if method in ("scale_bar", "two_pair"):
        sel = _frontal_points(case, method, names)
        missing_sel = [s for s in sel if s not in names]
        if missing_sel:
            raise VidreconError(f"reference_points: {method} needs {', '.join(sel)} picked; "
                                f"{', '.join(missing_sel)} {'has' if len(missing_sel) == 1 else 'have'} no px")
        idx = [names.index(s) for s in sel]
        plane, plane_src = _default_plane(case, method)
        sig = [conf["refined_pick_sigma_px"] if how[i] != "pick" else conf["pick_sigma_px"] for i in idx]
        cam, info = solve_frontal(method, world[idx], px[idx], sel, (w, h), known, plane, sig,
                                  case.calibration.get("interpolation", conf["interpolation"]))
        info["plane"] = plane.tolist()
        info["plane_from"] = plane_src
        used = np.isin(np.arange(len(world)), idx)
        res = cam.project(world) - px
        cov = info.pop("covariance")
        sigma = float(np.sqrt(np.mean(np.square(sig))))
        info["sigma_px"] = sigma
    elif given:
        cam, res, info, pose_warns = _given_pose(case, known, world, px, w, h, conf)
        cov = info.pop("covariance")
        if lens_note:
            info["distortion_model"] = lens_note
    else:
        resolved = resolve_method(method, known, len(world) >= 3 and is_coplanar(world))
        why = {"pnp": "known intrinsics", "homography": "coplanar points",
               "dlt": "unknown intrinsics, non-coplanar points"}
        check_geometry(world, names, MIN_POINTS[resolved], f"calibration ({resolved}: {why.get(resolved, '')})"
                       if method == "auto" else f"calibration ({method})")
        cam, res, info = solve(world, px, (w, h), known, method, distortion, conf["fix_principal_point"], refine_with,
                               conf["distortion_criterion"], conf["distortion_alpha"], conf["distortion_heldout_alpha"])
        cov = info.pop("covariance")
        if lens_note:
            info["distortion_model"] = lens_note
        forms = _lens_forms(case, conf, world, px, (w, h), known, info, distortion, refine_with)
    free = info["free_parameters"]
    pattern, warns = residual_pattern(cam, px, res, names, conf)
    if info["method"] in ("scale_bar", "two_pair"):
        pattern["note"] = ("residuals of every reference point through the fronto-parallel camera: they measure how "
                           "far the scene is from the assumption, not pick errors")
        pattern["verdict"] = (f"model check (not pick errors): the reference points depart from the fronto-parallel "
                              f"camera by {pattern.get('rms_px', 0.0):.2f} px RMS")
        warns = []
        for t in case.track:
            if not np.allclose(t.plane, info["plane"], atol=1e-6) and t.px is not None:
                basis = ("a nominal focal length and are not calibrated" if info["focal_nominal"] else
                         "the focal length from the two pairs" if known is None else "the case's focal length")
                warns.append(f"track {t.name}: its plane {np.round(t.plane, 4).tolist()} is not the plane the "
                             f"{info['method']} scale applies in ({np.round(info['plane'], 4).tolist()}): its metres "
                             f"rest on {basis} and on the camera facing that plane squarely")
        if info["method"] == "two_pair" and abs(info["scale_difference_pct"]) > conf["two_pair_interp_warn_pct"]:
            other = "projective" if info["interpolation"] == "linear" else "linear"
            warns.append(f"two_pair: carrying the scale from the pairs to the plane {info['plane_offset_m']:+.2f} m "
                         f"away differs by {info['scale_difference_pct']:+.2f} % between the {info['interpolation']} "
                         f"and the {other} construction: the scale there is uncertain by about that much, which is not "
                         "in the stated uncertainty (pnp/homography with these points avoids it)")
        on = [i for i in range(len(world)) if not used[i]
              and abs(np.asarray(info["plane"][:3]) @ world[i] - info["plane"][3]) < 0.005]
        if on:
            back = cam.backproject_to_plane(px[on], info["plane"])
            info["check_points_on_plane_mm"] = {names[i]: 1000 * float(np.linalg.norm(b - world[i])) for i,
                                                b in zip(on, back)}
    else:
        warns += geometry_warnings(cam, world, px, names, info, conf) if len(world) else []
        if info["method"] == "given_pose":
            warns += pose_warns
    if getattr(video, "rotation_deg", 0):
        warns.append(f"{case.video}: the file asks players to rotate it by {video.rotation_deg} deg (display "
                     "matrix, e.g. a phone held upright); vidrecon measures the frames as stored, unrotated: pixel "
                     "picks must be in stored-frame coordinates (as `vidrecon pick` shows them), not read off a "
                     "player that rotates the picture")
    if getattr(video, "bit_depth", 8) > 8:
        b = video.bit_depth
        warns.append(f"{case.video}: {b}-bit image data (16-bit files); vidrecon reads it as 8-bit grey scaled by "
                     f"255/{2**b - 1} (one scale for the whole sequence; samples above {2**b - 1} saturate)")
    if "f" in free and np.isfinite(cov).all():
        f_std = float(np.sqrt(max(cov[free.index("f"), free.index("f")], 0)))
        if 100 * f_std / cam.fx > conf["focal_std_warn_pct"]:
            warns.append(f"the focal length is poorly determined: {cam.fx:.0f} +/- {f_std:.0f} px "
                         f"({100 * f_std / cam.fx:.1f} %); add reference points spread in depth or give the intrinsics")
    world_frame = {"checked": False, "why": "scale-only method: no pose to check"}
    if info["method"] not in ("scale_bar", "two_pair"):  # left-handed sets, camera below ground (worldcheck.py)
        ww, world_frame = worldcheck.check(cam, world[used], px[used], case, conf)
        warns += ww
    pw, planes = plane_report(cam, cov, free, case, conf,
                              float(np.median(np.linalg.norm(world - cam.position, axis=1))))
    warns += pw
    norms = np.linalg.norm(res, axis=1) if len(res) else np.zeros(1)
    cw, covered = covered_reference_points(video.frames, len(video), names, [r.frame for r in picked], px_raw, norms,
                                           conf)
    warns += cw
    doc = {
        "provenance": provenance({"case": case.path, "video": case.video}),
        "settings": conf,
        "method": info["method"],
        "camera": cam.to_dict(),
        "image_size_px": [w, h],
        "rms_px": float(np.sqrt(np.mean(norms**2))),
        "max_px": float(norms.max()),
        "sigma_px": info["sigma_px"],
        "reference_points": [
            {"name": n_, "world": wo.tolist(), "px_picked": pr.tolist(), "px_used": pu.tolist(), "refined_by": hw,
             "used": bool(u), "residual_px": r.tolist(), "residual_norm_px": float(np.linalg.norm(r))}
            for n_, wo, pr, pu, hw, u, r in zip(names, world, px_raw, px, how, used, res)
        ],
        "residual_pattern": pattern,
        "free_parameters": free,
        "parameter_std": {p: float(np.sqrt(max(cov[i, i], 0))) for i, p in enumerate(free)},
        "covariance": {"names": free, "matrix": cov.tolist()},
        "planes": planes,
        "track_sigma_px": conf["track_sigma_px"],
        "warnings": warns,
        "world_frame": world_frame,
        "reference_cover_check": covered,
        "notes": {k: v for k, v in info.items() if k not in ("free_parameters", "sigma_px", "method")},
        **({"lens_forms": forms} if forms else {}),
        "conventions": "pose: X_cam = R X_world + t (OpenCV); pixels: origin at the centre of the top-left pixel; "
                       "dist: OpenCV [k1, k2, p1, p2, k3]",
    }
    out = RunDir(out_dir).write_calibration(doc)
    for wmsg in warns:
        print(f"calibrate: warning: {wmsg}", file=sys.stderr)
    return out


def _lens_forms(case, conf, world, px, size, known, info, distortion, refine_with) -> dict:
    """calibration.json's `lens_forms` (vidrecon.calibrate.solve.lens_forms) when the lens form was chosen
    from the data: by auto (a lens kept, not the ideal one), or named by the case with
    "distortion_from_data" (diagnose's lens_distortion chose it by the same selection, which is
    re-run here for its table). {} otherwise: a declared lens is not averaged."""
    sel = info.get("distortion_selection")
    method = info["method"]
    fix_pp = conf["fix_principal_point"]
    if sel is not None:
        table, chosen = sel["candidates"], sel["chosen"]
        if chosen == "none":
            return {}
    elif case.calibration.get("distortion_from_data") and distortion not in ("auto", "none"):
        try:
            _, _, sinfo = solve(world, px, size, known, method, "auto", fix_pp, refine_with,
                                conf["distortion_criterion"], conf["distortion_alpha"])
        except (VidreconError, ValueError, np.linalg.LinAlgError):
            return {}
        table, chosen = sinfo["distortion_selection"]["candidates"], distortion
    else:
        return {}
    return lens_forms(world, px, size, known, method, fix_pp, table, chosen, conf["distortion_average_bic_margin"],
                      refine_with)


def load_calibration(out_dir) -> tuple[Camera, dict]:
    """(camera, calibration.json content) of a run folder."""
    doc = RunDir(out_dir).read_calibration()
    return Camera.from_dict(doc["camera"]), doc


def register(sub):
    stage_command(sub, "calibrate", main, lambda path, args: f"{format_report(read_json(path))}\n-> {path}")
