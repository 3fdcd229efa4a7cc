"""The speed of one tracked point along its fitted path (a case without a vehicle block, and the
`speed` stage), the rigid-body check between points of one body, and readers of motion.json
(speed_label, pitch_series) that motion, speed, effects, log, report and compare share."""
from __future__ import annotations

import numpy as np

from vidrecon.curves import Z95, parse_candidates
from vidrecon.errors import VidreconError
from vidrecon.path import PathDistance
from vidrecon.rundir import RunDir
from vidrecon.uncertainty import UNC_NOTE, Measured, derivative_series, lens_averaged, uncertainty_doc


def target_kinds(out_dir, case) -> dict:
    """Target kind per tracked point (quadrant/circle/blob/texture) from tracks.csv's `target` column, else the case."""
    kinds = {t.name: t.target for t in case.track}
    kinds.update(RunDir(out_dir).read_track_targets())
    return kinds


# --------------------------------------------------------------------------------------------
# speed along the track (a case without a vehicle block; also the speed stage)
# --------------------------------------------------------------------------------------------
MIN_SPEED_FRAMES = 5  # rows a point needs for a speed along its track


def _rows(tr, name) -> int:
    return len(tr[name]["t"]) if name in tr else 0


def speed_point(case, tr, conf, name=None, warnings=None) -> str:
    """The point whose speed is measured: `name`, else config point, else the first tracked
    vehicle point, then free, then pedestrian (a walking/running speed from CCTV). When that point
    has fewer than MIN_SPEED_FRAMES rows, the tracked point of the same body with the most rows is
    used instead and a warning saying so (naming both and config.motion.point) is appended to
    `warnings`."""
    want = name or conf.get("point") or ""
    if want:
        if case.track_point(want) is None:
            raise VidreconError(f"speed point '{want}' is not a track point of the case (track[].name)")
    else:
        want = next((tp.name for body in ("vehicle", "free", "pedestrian_head") for tp in case.track
                     if tp.body == body and tp.name in tr), "")
        if not want:
            raise VidreconError("motion: no tracked moving point (body vehicle, free or pedestrian_head) to measure a "
                                "speed from; static points only give the camera's stability")
    n = _rows(tr, want)
    if n >= MIN_SPEED_FRAMES:
        return want
    body = case.track_point(want).body
    alts = [tp.name for tp in case.track if tp.name != want and tp.body == body
            and _rows(tr, tp.name) >= MIN_SPEED_FRAMES]
    if not alts:
        if want not in tr:
            raise VidreconError(f"speed point '{want}' was not tracked (no rows in tracks.csv)")
        return want  # along_track names the shortfall
    best = max(alts, key=lambda a: _rows(tr, a))  # most rows; the first in the case on a tie
    msg = (f"speed point {want} was tracked in only {n} frames (at least {MIN_SPEED_FRAMES} needed; see the track "
           f"stage's warning): the speed is from {best} instead, another point of the same body '{body}' "
           f"({_rows(tr, best)} frames); set config.motion.point to choose the point")
    if warnings is not None:
        warnings.append(msg)
    return best


def plausibility_warnings(v_mps, ref, fps_used, case, conf) -> list:
    """A warning naming the likely causes when a speed exceeds max_plausible_kmh."""
    kmh, lim = 3.6 * abs(v_mps), float(conf["max_plausible_kmh"])
    if not np.isfinite(kmh) or kmh <= lim:
        return []
    src = f"the case declares fps = {case.fps:g}" if case.fps else f"the container's timestamps give {fps_used:.4g} fps"
    return [f"{ref}: speed {kmh:.4g} km/h is above {lim:g} km/h (max_plausible_kmh), not a road speed. Likely causes: "
            f"the frame rate ({src}; a wrong fps scales every speed by true/declared), the survey's units (world "
            "coordinates not in metres), or the point's plane (a plane farther from the camera than the point "
            "scales its metres up: check track[].plane)"]


def along_track(case, geo, ref, conf, timing, t_eval=None):
    """Speed of `ref` along its fitted path with model selection; dict of results. `t_eval` (s):
    where the speed is taken (default: the impact frame, else the middle of the track)."""
    d = geo.tr[ref]
    t = d["t"]
    if len(t) < MIN_SPEED_FRAMES:
        raise VidreconError(f"speed: {ref} was tracked in only {len(t)} frames (at least {MIN_SPEED_FRAMES} needed), "
                            f"and no other point of its body tracked longer: see the track stage's warning; "
                            "config.motion.point chooses the point")
    W0 = geo.nominal()[ref]
    path = PathDistance(W0)
    u = path.u

    def extract(W):
        return path(W[ref])

    cands = parse_candidates(conf["candidates_track"], conf["g_mps2"])
    m = Measured(geo, t, extract, [ref], cands, conf, None, "speed along the track")
    if t_eval is not None:
        where = f"at t = {t_eval:.3f} s"
    elif case.impact_frame is not None:
        t_eval = timing.clock.impact_s(case.impact_frame)
        where = f"at the impact frame {case.impact_frame}"
    else:
        t_eval = float(0.5 * (t[0] + t[-1]))
        where = f"at t = {t_eval:.3f} s (the middle of the track; no impact frame given)"
    v, tot, comp = m.std_components([t_eval], 1)
    v, tot = float(v[0]), float(tot[0])
    ci, lens_doc = lens_averaged(m, [t_eval], 1, v, tot, comp)
    series = derivative_series(m, d["frame"], t)
    warnings = []
    limit = float(conf["heading_warn_deg"])
    if path.heading_change_deg > limit:
        warnings.append(f"{ref}: the path turns {path.heading_change_deg:.1f} deg over the measured frames "
                        f"(> heading_warn_deg {limit:g}): the speed is along the fitted curved path; a straight-line "
                        "distance between two frames under-reads it")
    duration = float(t[-1] - t[0])
    yaw = np.radians(path.heading_change_deg) / duration if duration > 0 else 0.0
    return {"point": ref, "measured": m, "direction": u, "path": path, "t_eval": t_eval, "yaw_rate_radps": yaw,
            "impact_frame": case.impact_frame,
            "speed_mps": v, "std_mps": tot,
            "ci95_mps": ci, "components": comp, "warnings": warnings,
            "distance_m": m.y, "t_s": np.asarray(t, float), "frames_all": np.asarray(d["frame"], int),
            "definition": f"d/dt of the distance of {ref} along its fitted path (heading change "
                          f"{path.heading_change_deg:.1f} deg; {m.fit.label}, {len(t)} frames) {where}",
            "uncertainty": {**uncertainty_doc(comp, tot, UNC_NOTE), "calibration_mc_samples": len(geo.cams),
                            "pick_sigma_px": conf["pick_sigma_px"], "plane_sigma_m": conf["plane_sigma_m"],
                            "centre_sigma_px": conf["centre_sigma_px"], "texture_target": geo.is_texture(ref),
                            **({"lens_forms": lens_doc} if lens_doc else {})},
            "series": series, "frames": [int(d["frame"][0]), int(d["frame"][-1])]}


def rigid_body_check(case, geo, res, conf, timing) -> tuple[dict, list]:
    """Speeds of the other tracked points of the speed point's body (case track[].body) at the same
    time, along each point's own path. Two points of one rigid body differ by at most |omega| r
    (yaw rate omega from the heading change over each track, r their distance); a difference beyond
    that plus the 95 % interval of the difference is a warning naming both. Returns (doc, warnings)."""
    ref, t0 = res["point"], res["t_eval"]
    body = case.track_point(ref).body
    if body not in ("vehicle", "free"):
        return {}, []
    doc, warns = {"body": body, "t_s": t0, "points": {ref: {"speed_mps": res["speed_mps"], "std_mps": res["std_mps"]}},
                  "comparisons": []}, []
    for tp in case.track:
        q = tp.name
        if q == ref or tp.body != body or _rows(geo.tr, q) < MIN_SPEED_FRAMES:
            continue
        tq = geo.tr[q]["t"]
        if not (tq[0] <= t0 <= tq[-1]):
            doc["points"][q] = {"status": f"not tracked at t = {t0:.3f} s (tracked {tq[0]:.3f}-{tq[-1]:.3f} s)"}
            continue
        try:
            rq = along_track(case, geo, q, conf, timing, t_eval=t0)
        except VidreconError as e:
            doc["points"][q] = {"status": str(e)}
            continue
        common, ia, ib = common_frames(geo.tr[ref], geo.tr[q])
        nom = geo.nominal()
        if len(common):
            j = int(np.argmin(np.abs(geo.tr[ref]["t"][ia] - t0)))  # the common frame nearest t0
            r = float(np.linalg.norm(nom[ref][ia[j]] - nom[q][ib[j]]))
        else:
            r = float("nan")
        omega = max(abs(res["yaw_rate_radps"]), abs(rq["yaw_rate_radps"]))
        turn = omega * r if np.isfinite(r) else 0.0
        dv = res["speed_mps"] - rq["speed_mps"]
        ci = Z95 * float(np.hypot(res["std_mps"], rq["std_mps"]))
        bad = bool(abs(dv) > ci + turn)
        doc["points"][q] = {"speed_mps": rq["speed_mps"], "std_mps": rq["std_mps"]}
        doc["comparisons"].append({"points": [ref, q], "difference_mps": dv, "ci95_halfwidth_mps": ci,
                                   "separation_m": r, "yaw_rate_radps": omega, "turn_allowance_mps": turn,
                                   "consistent": not bad})
        if bad:
            warns.append(
                f"rigid body '{body}': {ref} and {q} disagree at t = {t0:.3f} s: {ref} {res['speed_mps']:.3f} m/s "
                f"(95% +/-{Z95 * res['std_mps']:.3f}), {q} {rq['speed_mps']:.3f} m/s "
                f"(95% +/-{Z95 * rq['std_mps']:.3f}); "
                f"the difference {dv:+.3f} m/s ({100 * dv / rq['speed_mps']:+.1f} %) exceeds its 95 % interval "
                f"(+/-{ci:.3f}) plus the turn's r*omega = {turn:.3f} m/s ({r:.2f} m x {omega:.3f} rad/s). Check both "
                "points' planes (track[].plane: a plane at the wrong height or side scales that point's metres), their "
                "picks and tracks, and that they are on one rigid body")
    doc["definition"] = ("speeds along each point's own fitted path at t_s; consistent when |difference| <= 1.96 x "
                         "sqrt(std1^2 + std2^2) + |omega| r (omega: heading change / track duration, r: the points' "
                         "distance)")
    return doc, warns


def speed_keys(v, lo_hi, t_s, impact_frame):
    """The speed's keys in motion.json: speed_mps/_kmh, speed_t_s, speed_at ("impact" or "t");
    with an impact frame also the legacy speed_at_impact_mps/_kmh and t_impact_s."""
    d = {"speed_mps": v, "speed_kmh": v * 3.6, "speed_ci95_mps": lo_hi, "speed_t_s": t_s,
         "speed_at": "impact" if impact_frame is not None else "t", "impact_frame": impact_frame}
    if impact_frame is not None:
        d.update({"t_impact_s": t_s, "speed_at_impact_mps": v, "speed_at_impact_kmh": v * 3.6})
    return d


def speed_label(doc) -> str:
    """'speed at impact (frame N)' or 'speed at t = X s' for a motion.json."""
    if doc.get("speed_at") == "impact" or ("speed_at" not in doc and doc.get("impact_frame") is not None):
        return f"speed at impact (frame {doc.get('impact_frame')})"
    return f"speed at t = {doc.get('speed_t_s', doc.get('t_impact_s', 0.0)):.3f} s"


def motion_doc(res):
    """motion.json keys for a case without a vehicle block."""
    m = res["measured"]
    curve = m.curve_doc("m")
    curve["definition"] = f"distance of {res['point']} along its fitted path (m)"
    return {"reference_point": res["point"], **speed_keys(res["speed_mps"], res["ci95_mps"], res["t_eval"],
                                                          res.get("impact_frame")),
            "speed_definition": res["definition"], "speed_uncertainty": res["uncertainty"],
            "speed_series": {"definition": f"speed of {res['point']} along its fitted path at each tracked frame, m/s, "
                                           "95 % interval",
                             **{("speed_mps" if k == "value" else k): v for k, v in res["series"].items()}},
            "path": {**res["path"].describe(), "frame": [int(f) for f in res["frames_all"]],
                     "t_s": [float(x) for x in res["t_s"]], "distance_m": [float(x) for x in res["distance_m"]]},
            "curves": {"x": curve}}


def common_frames(a, b):
    common = np.intersect1d(a["frame"], b["frame"])
    return common, np.searchsorted(a["frame"], common), np.searchsorted(b["frame"], common)


def pitch_series(tr, pair):
    """Measured pitch (rad, about +Y, nose-down positive; zero not yet fixed) from the pitch pair's
    tracks: theta = -atan2(dz, dx) of P1->P2. Returns (t_s, theta_rad, common frames)."""
    a, b = tr[pair[0]], tr[pair[1]]
    common, ia, ib = common_frames(a, b)
    phi = np.unwrap(np.arctan2(b["z"][ib] - a["z"][ia], b["x"][ib] - a["x"][ia]))
    return a["t"][ia], -phi, common
