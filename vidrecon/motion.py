"""Stage `motion`: fit the vehicle's X, Z and pitch histories, speeds with 95 % intervals, check
points, the gravity check on free-flying bodies, and the prescribed-motion table.

Staged case (case has a `vehicle` block): the reference point's world X(t) and Z(t) and the pitch
from the P1-P2 pair are each fitted with the model chosen by h-block cross-validation among
polynomials, a smoothing spline and, for X, the braking model (constant speed, then constant
deceleration from a fitted onset) -- see vidrecon/curves.py. `selection = "paper"` uses the fixed
degrees of seed 000 Appendix B (3 for X, 9 for Z, 4 for pitch) instead; the score table is
written either way. Pitch is the rotation about +Y (nose-down positive) relative to the first
frame; X, Z are the reference point's, and the vehicle pitches about it (the table drives the
simulator's body through that point). The check points are predicted from the fitted reference
motion and pitch (a rigid offset fitted over the clip) and compared with their own tracks (seed
000 Fig. B3). The speed (`speed_mps`) is dX/dt of the X model at the impact frame (`speed_at` =
"impact"; also `speed_at_impact_mps`, `t_impact_s`), or at the first tracked frame when the case
gives no impact frame (`speed_at` = "t", time `speed_t_s`); `speed_series` gives it at every
tracked frame.

Case without a `vehicle` block (CCTV): the speed along the fitted path of one point (`along_track`,
below; vidrecon.path), at the impact frame or at the middle of the track; `path` holds the measured
distance along the path per frame (what the `x` curve fits).

Uncertainty (95 %, normal): the quadrature sum of
  tracking+fit   G Sigma G^T: G the model's linear influence on the speed, Sigma the noise of the
                 coordinate (scale from repeated tracking when tracks.csv has u_std/v_std, else
                 from residuals; serial correlation from the residuals, Bartlett-tapered);
  calibration    cameras drawn from the calibration covariance (Monte Carlo);
  pick           texture targets are tied to their pick: the tracked point is off the intended
                 point by the pick error (pick_sigma_px), i.e. it moves in a shifted plane;
  plane          the declared plane's position known to plane_sigma_m;
  model          spread of the candidate models' speeds weighted by their CV weights.
Frames: duplicated frames are dropped and dropped frames re-timed first (vidrecon.timing).
Free bodies (track body "free") get a free-flight fit of Z; g_measured / g checks scale x fps^2.
Writes motion.json and, with a vehicle, vehicle_motion.csv (t_s, x_m, z_m, pitch_rad at table_step_s).
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from vidrecon.camera import Camera
from vidrecon.case import load_case
from vidrecon.commands import stage_command
from vidrecon.config import stage_config
from vidrecon.curves import Candidate, Z95, parse_candidates
from vidrecon.errors import VidreconError
from vidrecon.outputs import provenance
from vidrecon.rundir import RunDir
from vidrecon.speedpoint import (
    along_track,
    common_frames,
    motion_doc,
    plausibility_warnings,
    rigid_body_check,
    speed_keys,
    speed_label,
    speed_point,
    target_kinds,
)
from vidrecon.timing import frame_crops_key, prepare_timing
from vidrecon.uncertainty import UNC_NOTE, Geometry, Measured, derivative_series, lens_averaged, uncertainty_doc


# --------------------------------------------------------------------------------------------
# one measured quantity: model selection and uncertainty of its derivatives
# --------------------------------------------------------------------------------------------


# --------------------------------------------------------------------------------------------
def _cands(conf, key, fixed_degree):
    c = parse_candidates(conf[key], conf["g_mps2"])
    if conf["selection"] == "paper":
        if not any(x.family == "polynomial" and x.degree == fixed_degree for x in c):
            c.append(Candidate("polynomial", fixed_degree))
        return c, f"polynomial({fixed_degree})"
    if conf["selection"] != "cv":
        raise VidreconError(f"config.motion.selection: '{conf['selection']}' is not cv or paper")
    return c, None


def _pitch_extract(p1, p2, ia, ib):
    def f(W):
        d = W[p2][ib] - W[p1][ia]
        return -np.unwrap(np.arctan2(d[:, 2], d[:, 0]))
    return f


def main(conf: dict | None, case_path, out_dir, video=None) -> Path:
    """Fit the motion; write out_dir/motion.json (and vehicle_motion.csv); return motion.json's path."""
    case = load_case(case_path)
    conf = conf or stage_config("motion", case.config)
    out_dir = Path(out_dir)
    rd = RunDir(out_dir)
    tr = rd.read_tracks()
    calib = rd.read_calibration()
    cam = Camera.from_dict(calib["camera"])
    kinds = target_kinds(out_dir, case)
    prov = provenance({"case": case.path, "video": case.video, "calibration": rd.calibration, "tracks": rd.tracks})
    chose = []  # the speed point's fallback, when it has one
    if case.vehicle:
        ref = case.vehicle["reference"]
        if ref not in tr:
            raise VidreconError(f"vehicle.reference: '{ref}' was not tracked (no rows in tracks.csv)")
    else:
        ref = speed_point(case, tr, conf, warnings=chose)
    timing = prepare_timing(case, tr, cam, conf, video, ref, kinds)
    if video is not None:  # the track stage's crops round the reference point (timing.FrameCrops): done with
        video.memo.pop(frame_crops_key(ref, len(video)), None)
    tr = timing.tracks
    geo = Geometry(case, cam, calib, tr, kinds, conf, timing.clock.samples_per_frame)
    doc = {"provenance": prov, "settings": conf}
    warnings = list(timing.warnings) + chose
    table = None
    if case.vehicle:
        res = _vehicle(case, geo, tr, ref, conf, timing)
        doc.update(res["doc"])
        table = res["table"]
    else:
        res = along_track(case, geo, ref, conf, timing)
        doc.update(motion_doc(res))
        warnings += res["warnings"]
        rigid, rw = rigid_body_check(case, geo, res, conf, timing)
        if rigid:
            doc["rigid_body"] = rigid
        warnings += rw
    warnings += plausibility_warnings(doc["speed_mps"], ref, timing.fps_used, case, conf)
    doc["timing"] = timing.report
    free = _free_bodies(case, geo, tr, conf, timing)
    if free:
        doc["free_bodies"] = free
        doc["gravity_check"] = {n: f["gravity_check"] for n, f in free.items() if "gravity_check" in f}
        for n, f in free.items():
            g = f.get("gravity_check", {})
            if g.get("flagged"):
                warnings.append(g["message"])
    doc["warnings"] = warnings
    if table is not None:
        rd.write_vehicle_motion(table, {
            "provenance": prov,
            "settings": conf,
            "description": f"prescribed vehicle motion of {ref} (world X along travel, Z up); the body pitches about "
                           f"{ref}; pitch about +Y, nose-down positive, relative to the first frame",
            "models": {k: doc["curves"][k]["label"] for k in ("x", "z", "pitch") if k in doc["curves"]},
            "columns": {"t_s": "video time (s from the first frame; rows from the first tracked frame)",
                        "x_m": "world X of the reference point (m)", "z_m": "world Z of the reference point (m)",
                        "pitch_rad": "rotation about +Y, nose-down positive (rad)"},
            "step_s": conf["table_step_s"], "rows": len(table)})
        doc["motion_table"] = {"path": rd.vehicle_motion.name, "step_s": conf["table_step_s"], "rows": len(table),
                               "columns": "t_s video time (s from the first frame; rows from the first tracked frame); "
                                          "x_m, z_m of the reference point; "
                                          "pitch_rad relative to the first tracked frame"}
    for w in warnings:
        print(f"motion: warning: {w}", file=sys.stderr)
    return rd.write_motion(doc)


# --------------------------------------------------------------------------------------------
def _vehicle(case, geo, tr, ref, conf, timing):
    d = tr[ref]
    t = d["t"]
    cx, fx_ = _cands(conf, "candidates_x", conf["degree_x"])
    cz, fz_ = _cands(conf, "candidates_z", conf["degree_z"])
    mx = Measured(geo, t, lambda W: W[ref][:, 0], [ref], cx, conf, fx_, "curves.x")
    mz = Measured(geo, t, lambda W: W[ref][:, 2], [ref], cz, conf, fz_, "curves.z")
    curves = {"x": mx.curve_doc("m"), "z": mz.curve_doc("m")}
    curves["x"]["definition"] = f"world X of {ref} (m)"
    curves["z"]["definition"] = f"world Z of {ref} (m)"
    mp = None
    pair = case.vehicle.get("pitch_pair")
    if pair and all(p in tr for p in pair):
        common, ia, ib = common_frames(tr[pair[0]], tr[pair[1]])
        if len(common) >= 8:
            cp, fp_ = _cands(conf, "candidates_pitch", conf["degree_pitch"])
            tp = tr[pair[0]]["t"][ia]
            mp = Measured(geo, tp, _pitch_extract(pair[0], pair[1], ia, ib), list(pair), cp, conf, fp_, "curves.pitch")
            th0 = float(mp.fit(np.array([t[0]]))[0])
            curves["pitch"] = mp.curve_doc("deg", np.degrees(1.0), th0)
            curves["pitch"]["definition"] = ("rotation about +Y (nose-down positive) relative to the first frame, from "
                                             "the pitch pair " + "-".join(pair) + f"; the body pitches about {ref}")
    # impact
    if case.impact_frame is not None:
        t_imp = timing.clock.impact_s(case.impact_frame)
        definition = f"dX/dt of {ref} at the impact frame {case.impact_frame} ({mx.fit.label})"
    else:
        t_imp = float(t[0])
        definition = (f"dX/dt of {ref} at t = {t_imp:.4f} s, the first tracked frame (no impact frame given; "
                      f"{mx.fit.label})")
    v, tot, comp = mx.std_components([t_imp], 1)
    v, tot = float(v[0]), float(tot[0])
    ci, lens_doc = lens_averaged(mx, [t_imp], 1, v, tot, comp)
    # per-candidate speed at impact, for the score table
    for row in curves["x"]["selection"]["scores"]:
        row["speed_mps"] = float(mx.sel.fits[row["label"]](np.array([t_imp]), 1)[0])
        if case.impact_frame is not None:
            row["speed_at_impact_mps"] = row["speed_mps"]
    series = derivative_series(mx, d["frame"], t)
    doc = {
        "reference_point": ref, **speed_keys(v, ci, t_imp, case.impact_frame),
        "speed_definition": definition,
        "speed_uncertainty": {**uncertainty_doc(comp, tot, UNC_NOTE), "calibration_mc_samples": len(geo.cams),
                              "pick_sigma_px": conf["pick_sigma_px"], "plane_sigma_m": conf["plane_sigma_m"],
                              "centre_sigma_px": conf["centre_sigma_px"],
                              "texture_targets": [n for n in [ref] if geo.is_texture(n)],
                              **({"lens_forms": lens_doc} if lens_doc else {})},
        "speed_series": {"definition": f"dX/dt of {ref} ({mx.fit.label}) at each tracked frame, m/s, 95 % interval",
                         **{("speed_mps" if k == "value" else k): v_ for k, v_ in series.items()}},
        "curves": curves,
        "vehicle_reference": {"point": ref, "pitch_about": ref,
                              "note": "x_m, z_m are the world X, Z of the reference point; the body rotates about it "
                                      "by pitch"},
    }
    checks = _check_points(case, geo, tr, ref, mx, mz, mp, t[0])
    if checks:
        doc["check_points"] = checks
    table = _motion_table(mx, mz, mp, t, conf["table_step_s"])
    return {"doc": doc, "table": table}


def _pitch_rel(mp, t, t0):
    if mp is None:
        return np.zeros_like(np.asarray(t, float))
    return mp.fit(np.asarray(t, float)) - float(mp.fit(np.array([t0]))[0])


def _check_points(case, geo, tr, ref, mx, mz, mp, t0):
    """Predict each check point from the fitted reference motion and pitch; compare with its track."""
    out = {}
    for q in case.vehicle.get("check_points", []):
        if q not in tr or len(tr[q]["frame"]) < 3:
            out[q] = {"status": "not tracked (or fewer than 3 frames)",
                      "frames": int(len(tr.get(q, {}).get("frame", [])))}
            continue
        tq = tr[q]["t"]
        W = geo.nominal()[q]
        p0 = np.column_stack([mx.fit(tq), mz.fit(tq)])
        th = _pitch_rel(mp, tq, t0)
        c, s = np.cos(th), np.sin(th)
        rel = W[:, [0, 2]] - p0
        # local offset in the first-frame orientation: world = R(th) @ local, R = [[c, s], [-s, c]]
        loc = np.column_stack([c * rel[:, 0] - s * rel[:, 1], s * rel[:, 0] + c * rel[:, 1]])
        L = loc.mean(0)
        pred = p0 + np.column_stack([c * L[0] + s * L[1], -s * L[0] + c * L[1]])
        e = 1000.0 * (W[:, [0, 2]] - pred)
        out[q] = {
            "frames": int(len(tq)),
            "offset_from_reference_m": L.tolist(),
            "rms_mm": {"x": float(np.sqrt(np.mean(e[:, 0] ** 2))), "z": float(np.sqrt(np.mean(e[:, 1] ** 2)))},
            "max_mm": {"x": float(np.abs(e[:, 0]).max()), "z": float(np.abs(e[:, 1]).max())},
            "rms_without_pitch_mm": {
                "z": float(np.sqrt(np.mean((1000 * (W[:, 2] - p0[:, 1] - (W[:, 2] - p0[:, 1]).mean())) ** 2)))
            },
            "note": f"predicted = fitted {ref} X, Z + pitch rotation of a rigid offset (least squares over the clip)",
        }
    return out


MAX_TABLE_ROWS = 10_000_000  # vehicle_motion.csv: more rows than this is a time base gone wrong, not a clip


def _motion_table(mx, mz, mp, t, step):
    rows = (t[-1] - t[0]) / step if step > 0 else np.inf
    if not rows <= MAX_TABLE_ROWS:
        raise VidreconError(f"vehicle_motion.csv: {t[-1] - t[0]:.4g} s at table_step_s {step:g} would be {rows:.3g} "
                            f"rows (more than {MAX_TABLE_ROWS}): check the case's fps and table_step_s")
    ts = np.arange(t[0], t[-1] + 1e-12, step)
    x = mx.fit(ts)
    z = mz.fit(ts)
    th = _pitch_rel(mp, ts, t[0])
    # t_s on the video clock (s from the first frame), as vehicle_motion.csv promises: the simulation and the
    # check-point report compare it with tracks.csv times (a reference first tracked after frame 0 shifted it)
    return [[f"{a:.6f}", f"{b:.6f}", f"{c:.6f}", f"{d:.8f}"] for a, b, c, d in zip(ts, x, z, th)]


# --------------------------------------------------------------------------------------------
def _free_bodies(case, geo, tr, conf, timing):
    out = {}
    for tp in case.track:
        if tp.body != "free" or tp.name not in tr:
            continue
        n = tp.name
        d = tr[n]
        if len(d["t"]) < 10:
            out[n] = {"status": f"tracked in only {len(d['t'])} frames: no free-flight fit"}
            continue
        if abs(tp.plane[2]) > 0.99:
            out[n] = {"status": "its plane is horizontal: the vertical motion is not measured, no gravity check"}
            continue
        cz = parse_candidates(conf["candidates_free"], conf["g_mps2"])
        try:
            mz = Measured(geo, d["t"], lambda W, n=n: W[n][:, 2], [n], cz, conf, None, f"free body {n}")
        except VidreconError as e:
            out[n] = {"status": str(e)}
            continue
        entry = {"curves": {"z": mz.curve_doc("m")}}
        entry["curves"]["z"]["definition"] = f"world Z of {n} (m)"
        entry["gravity_check"] = _gravity(geo, n, d, conf, timing)
        out[n] = entry
    return out


def _gravity(geo, n, d, conf, timing):
    case_fps = geo.case.fps
    g0 = float(conf["g_mps2"])
    try:
        m = Measured(geo, d["t"], lambda W: W[n][:, 2], [n], [Candidate("free_flight", g=None)], conf, None,
                     f"gravity check {n}")
    except VidreconError as e:
        return {"status": str(e)}
    f = m.fit
    tl = float(d["t"][-1])
    a, tot, comp = m.std_components([tl], 2)
    g = -float(a[0])
    sd = float(tot[0])
    ratio, sr = g / g0, sd / g0
    lo, hi = ratio - Z95 * sr, ratio + Z95 * sr
    onset = f.params["onset_s"]
    n_flight = int(np.sum(d["t"] > onset)) if onset is not None else len(d["t"])
    fps = timing.fps_used
    flagged = bool((lo > 1 or hi < 1) and abs(ratio - 1) > conf["gravity_tolerance"])
    res = {"g_measured_mps2": g, "g_expected_mps2": g0, "ratio": ratio, "ratio_ci95": [lo, hi],
           "ratio_std": sr, "release_s": onset, "flight_samples": n_flight, "fps_used": fps,
           "flagged": flagged, "tolerance": conf["gravity_tolerance"],
           "uncertainty": {k: float(v[0]) / g0 for k, v in comp.items()},
           "definition": "ratio = g_measured / g; g_measured = -d2Z/dt2 of a free-flight fit (fitted release, g free); "
                         "ratio = (scale error) x (fps_used / fps_true)^2"}
    if ratio > 0:
        res["implied_fps_if_scale_right"] = fps / np.sqrt(ratio)
        res["implied_scale_factor_if_fps_right"] = 1.0 / ratio
    if flagged and ratio <= 0:  # no frame rate or scale makes a body fall upwards (or not at all)
        msg = (f"gravity check failed for '{n}': g_measured = {g:.4g} m/s^2 = {ratio:.4g} x {g0:g} (95% [{lo:.4g}, "
               f"{hi:.4g}]): the body does not accelerate downwards; no time base or scale explains it (not in free "
               "flight, or tracked on the wrong plane?)")
        res["message"] = msg
    elif flagged:
        declared = (f"the case declares fps = {case_fps:g}" if case_fps else
                    f"the container's timestamps give {fps:.4g} fps (the case declares no fps)")
        msg = (f"gravity check failed for '{n}': g_measured = {g:.4g} m/s^2 = {ratio:.4g} x {g0:g} (95% [{lo:.4g}, "
               f"{hi:.4g}]). Likely cause: the frame rate -- {declared}; g = {g0:g} m/s^2 needs "
               f"{fps / np.sqrt(ratio):.4g} fps: set \"fps\": {fps / np.sqrt(ratio):.4g} in the case if the footage "
               f"was recorded at that rate (high-speed video in a nominal container). Else the scale: with the fps "
               f"right, the plane depth/scale (survey units, track[].plane) is off by a factor {1 / ratio:.4g}.")
        res["message"] = msg
    else:
        res["message"] = f"gravity check passed for '{n}': g_measured/g = {ratio:.4f} (95% [{lo:.4f}, {hi:.4f}])"
    return res


# --------------------------------------------------------------------------------------------
def register(sub):
    def describe(path, args):
        d = RunDir(Path(path).parent).read_motion()
        lo, hi = d["speed_ci95_mps"]
        lines = [f"{speed_label(d)}: {d['speed_mps']:.3f} m/s ({d['speed_kmh']:.2f} km/h), "
                 f"95% [{lo:.3f}, {hi:.3f}] m/s -> {path}"]
        for k, c in d.get("curves", {}).items():
            sel = c.get("selection")
            if sel:
                lines.append(
                    f"  {k}: {sel['winner']}"
                    + (f" (next best CV RMS x{sel['margin']:.3f})" if sel.get("margin") else "")
                )
        lines += ["  " + g["message"] for g in d.get("gravity_check", {}).values() if "message" in g]
        return "\n".join(lines)

    stage_command(sub, "motion", main, describe)
