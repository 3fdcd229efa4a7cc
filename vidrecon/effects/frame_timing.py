"""Effect `frame_timing`: the frame times are not the nominal ones -- dropped frames, duplicated
frames, or a wrong frame rate (a high-speed clip in a 25/30 fps container).

SIGNATURE  drops/duplicates: the reference point's step along its track jumps to an integer
           multiple of the local step (drop) or to zero with a near-identical image (duplicate):
           a step in the residual of the declared track model (polynomial of degree_x in the
           nominal times). Wrong rate: a free body falls with the wrong gravity while its motion
           keeps the shape of free flight (vidrecon.effects.ballistic).
PARAMS     dropped frames (where, how many), duplicated frames (which); or fps_true (with the
           standard rate it snaps to when exactly one lies in its 95 % interval).
FIT        drops/duplicates: vidrecon.speed.prepare_timing (image differences + displacement
           multiples, the reference point re-tracked across them). Rate: free-flight fit in pixels
           with the time factor c = fps_used / fps_true free.
TEST       dBIC (vidrecon.effects) of the re-timed against the nominal times, k = 1 per event; the
           rate: dBIC of the time factor, the lowest BIC among the free-flight alternatives, and
           c outside its 95 % interval of 1.
APPLY      motion re-run with re-timing on; or the case's fps set to fps_true.
"""

from __future__ import annotations

import numpy as np

from vidrecon.effects import Finding, earns, lag1, param, rms, significant
from vidrecon.effects.ballistic import alternative_evidence, best_alternative, flights
from vidrecon.clock import SAME_RATE, Clock, same_rate
from vidrecon.timing import prepare_timing

NAME = "frame_timing"
LEVEL = "timing"


def along_track_m(W):
    """Displacement (m) of world positions W (n, 3) along their principal direction from the first."""
    c = W.mean(0)
    _, _, vt = np.linalg.svd(W - c, full_matrices=False)  # (n, 3): no n x n U
    u = vt[0] if vt[0] @ (W[-1] - W[0]) >= 0 else -vt[0]
    return (W - W[0]) @ u


def poly_residual(t, s, deg):
    """Residual of s(t) about its least-squares polynomial of degree `deg`."""
    deg = min(deg, len(t) - 2)
    tt = (t - t.mean()) / max(np.ptp(t), 1e-12)
    return s - np.polyval(np.polyfit(tt, s, deg), tt)


def drops_and_duplicates(ctx, conf):
    ref = ctx.vehicle_ref
    if ref is None or len(ctx.tracks[ref]["t"]) < 8:
        return None
    mconf = dict(ctx.motion_conf, retime=True)
    try:
        timing = prepare_timing(ctx.case, ctx.tracks, ctx.cam, mconf, ctx.video, ref, dict(ctx.kinds))
    except Exception as e:  # noqa: BLE001 -- no re-timing, no evidence
        return Finding(NAME, "timing", {}, {"status": f"re-timing failed: {e}"}, claimed=False)
    rep = timing.report
    deg = int(ctx.motion_conf["degree_x"])
    d0 = ctx.tracks[ref]
    s0 = 1000.0 * along_track_m(ctx.world(ref))
    r0 = poly_residual(d0["t"], s0, deg)
    d1 = timing.tracks[ref]
    pl = ctx.case.track_point(ref).plane
    W1 = ctx.cam.backproject_to_plane(np.column_stack([d1["u"], d1["v"]]), pl)
    s1 = 1000.0 * along_track_m(W1)
    r1 = poly_residual(d1["t"], s1, deg)
    drops = rep.get("drops", [])
    dups = rep.get("duplicate_frames", [])
    n_ev = sum(int(x.get("missing_frames", 1)) for x in drops) + len(dups)
    if n_ev == 0:
        return None
    # compare on the samples both keep (duplicates removed from the nominal series too would hide
    # their effect: the declared model keeps every frame at its nominal time)
    dbic, ne, ok = earns(
        float(r0 @ r0) * len(r1) / len(r0), float(r1 @ r1), len(r1), n_ev, lag1(r1), conf["bic_threshold"]
    )
    params = {
        "dropped": [
            {
                "between_frames": x["between_frames"],
                "missing_frames": int(x.get("missing_frames", 1)),
                "displacement_multiple": x.get("displacement_multiple"),
                **gap_bic(d1, s1, deg, x, ctx.dt_frame),
            }
            for x in drops
        ],
        "duplicated_frames": [int(k) for k in dups],
        "reference_point": ref,
    }
    evidence = {
        "signature": "the step along the track jumps to an integer multiple of the local step (drop) or to zero "
        "with a near-identical image (duplicate)",
        "timing_report": {k: v for k, v in rep.items() if k in ("summary", "drop_test", "duplicate_test", "retracked")},
        "test": {
            "criterion": "dBIC of the re-timed vs the nominal frame times (degree_x polynomial along the "
            "track), k = 1 per event",
            "delta_bic": dbic,
            "n_eff": ne,
            "threshold": conf["bic_threshold"],
            "passed": ok,
        },
        "residual_before": {"track_rms_mm": rms(r0)},
        "residual_after": {"track_rms_mm": rms(r1)},
        "level_unit": "mm",
    }
    return Finding(NAME, "timing", params, evidence, claimed=ok, rerun=["motion"], apply={"retime": True})


def gap_bic(d, s, deg, drop, dt):
    """BIC over the number of missing frames k of one re-timed gap (the others as re-timed): the
    samples after the gap shifted by (k - found) frame intervals, s (mm along the track) fitted by
    its degree-`deg` polynomial in time; k = 0 costs no parameter, k > 0 one (log n).
    {"bic_by_missing_frames": {k: BIC}, "bic_best_missing_frames": k, "delta_bic_vs_none": BIC(0) - BIC(found)}."""
    fr = np.asarray(d["frame"])
    after = np.flatnonzero(fr >= drop["between_frames"][1])
    found = int(drop.get("missing_frames", 1))
    if not len(after) or len(fr) < deg + 3:
        return {}
    n = len(fr)
    out = {}
    for k in range(0, found + 3):
        t = np.asarray(d["t"], float).copy()
        t[after] += (k - found) * dt
        r = poly_residual(t, s, deg)
        out[k] = float(n * np.log(max(float(r @ r), 1e-12) / n) + (np.log(n) if k else 0.0))
    best = min(out, key=out.get)
    return {"bic_by_missing_frames": out, "bic_best_missing_frames": int(best),
            "delta_bic_vs_none": float(out[0] - out[found])}


def snap_fps(fps, ci, standard):
    inside = [s for s in standard if ci[0] <= s <= ci[1]]
    return (float(inside[0]), True) if len(inside) == 1 else (float(fps), False)


def wrong_rate(ctx, conf):
    out = None
    for name, (cmp_, best) in best_alternative(ctx, conf["bic_threshold"]).items():
        if "time" not in cmp_:
            continue
        c, sc = cmp_["time"]["fitted"]["time_factor"]
        pc = param(c, sc, "1 (fps_used / fps_true)")
        claimed = best == "time" and significant(pc, 1.0)
        fps = ctx.fps_used / c
        lo, hi = ctx.fps_used / pc["ci95"][1], ctx.fps_used / max(pc["ci95"][0], 1e-9)
        snapped, did = snap_fps(fps, (lo, hi), conf["standard_fps"])
        ff = flights(ctx)[name]
        params = {
            "fps_true": {"value": fps, "ci95": [lo, hi], "std": ctx.fps_used * sc / c**2, "unit": "1/s"},
            "fps_used": ctx.fps_used,
            "time_factor": pc,
            "fps_applied": snapped,
            "snapped_to_standard": did,
            "body": name,
        }
        evidence = alternative_evidence(
            "a free body's fall has the shape of free flight but the wrong gravity",
            "dBIC of the time factor (k = 1), lowest BIC among the free-flight alternatives "
            "(depth, time, rolling), factor outside its 95 % interval of 1",
            name, cmp_, best, "time", conf["bic_threshold"], claimed, ff,
        )
        f = Finding(NAME, "timing", params, evidence, claimed=bool(claimed), rerun=["motion"], apply={"fps": snapped})
        if out is None or (f.claimed and not out.claimed):
            out = f
    return out


def declared_vs_container(ctx):
    """(the case's fps, the rate of the container's timestamps (1/s, 1 / their median spacing)) when
    the case declares an fps and the file carries timestamps; else None."""
    rate = ctx.clock.stamp_rate_hz
    return None if ctx.case.fps is None or rate is None else (float(ctx.case.fps), rate)


def container_rate(ctx, conf):
    """The case's fps against the container's timestamps: claimed (fps = the container's rate) when
    they differ by more than SAME_RATE and a free body's fall agrees with the container's rate (its
    fitted time factor within 3 sigma of fps_used / container rate), or, with no free body, when the
    case declares fewer frames per second than the container plays (a high-speed clip is always
    declared faster than its container; a slower one is the container contradicting the case)."""
    got = declared_vs_container(ctx)
    if got is None:
        return None
    fps_decl, rate = got
    if same_rate(rate, fps_decl):
        return None
    c_c = ctx.fps_used / rate  # the time factor the container implies (fps_used / fps_true)
    bodies, best = {}, None
    for name, (cmp_, b) in best_alternative(ctx, conf["bic_threshold"]).items():
        if "time" not in cmp_:
            continue
        c, sc = cmp_["time"]["fitted"]["time_factor"]
        z = abs(c - c_c) / max(sc, 1e-12)
        bodies[name] = {"time_factor": param(c, sc, "1 (fps_used / fps_true)"), "container_time_factor": c_c,
                        "z_from_container": float(z), "agrees": bool(z <= 3.0 and cmp_["time"]["earns"]),
                        "best_alternative": b}
        if best is None or z < bodies[best]["z_from_container"]:
            best = name
    if bodies:
        claimed = any(b["agrees"] for b in bodies.values())
        why = ("a free body's fall agrees with the container's rate" if claimed
               else "no free body's fall agrees with the container's rate: the case's fps stands")
    else:
        claimed = fps_decl < rate
        why = ("no free body; the case declares fewer frames per second than the container plays (a high-speed "
               "clip is declared faster than its container): the container's timestamps are the clock"
               if claimed else "no free body to tell which is right; the case declares more frames per second than "
               "the container plays (a high-speed clip in a nominal container): the case's fps stands")
    dt = np.diff(np.asarray(ctx.clock.stamps_s, float))
    res = float(np.min(dt[dt > 0])) * 1e-3  # timestamps are exact to far better than 0.1 % of a frame
    params = {
        "fps_true": {"value": rate, "ci95": [rate * (1 - res), rate * (1 + res)], "std": rate * res / 2,
                     "unit": "1/s", "source": "the container's timestamps (1 / median spacing)"},
        "fps_declared": fps_decl,
        "fps_used": ctx.fps_used,
        "fps_applied": rate,
        "container_fps_tag": ctx.clock.container_fps,
    }
    if best is not None:
        params["body"] = best
    evidence = {
        "signature": "the case's fps and the container's timestamps disagree",
        "test": {"criterion": f"rates differ by more than {100 * SAME_RATE:g} %; {why}", "passed": bool(claimed),
                 "bodies": bodies},
        "level_unit": "mm",
    }
    if best is not None:
        ff = flights(ctx)[best]
        evidence["residual_before"] = {f"{best}_rms_mm": ff.residual_mm("declared")}
        evidence["residual_after"] = {f"{best}_rms_mm": ff.residual_mm("time")}
    return Finding(NAME, "timing", params, evidence, claimed=bool(claimed), rerun=["motion"], apply={"fps": rate})


def variable_rate(ctx, conf):
    """A case that declares an fps whose file is stamped at a variable rate (jittered timestamps):
    the clock is the container's timestamps (vidrecon.clock); named with the evenly spaced frames
    of the declared fps as "before" (the reference point's track residual about its polynomial)."""
    ref = ctx.vehicle_ref
    if declared_vs_container(ctx) is None or ref is None or len(ctx.tracks[ref]["t"]) < 8:
        return None
    clk = ctx.clock
    even = Clock.evenly(len(clk), clk.fps).times_s
    d = ctx.tracks[ref]
    t1, t0 = clk.times(d["frame"]), even[np.asarray(d["frame"], int)]
    off = (t1 - t1[0]) - (t0 - t0[0])
    if np.max(np.abs(off - np.polyfit(t0, off, 1)[0] * (t0 - t0[0]))) < 0.02 * clk.frame_interval_s:
        return None  # evenly stamped (at most a rate difference: container_rate)
    deg = int(ctx.motion_conf["degree_x"])
    s = 1000.0 * along_track_m(ctx.world(ref))
    r0, r1 = poly_residual(t0, s, deg), poly_residual(t1, s, deg)
    dbic, ne, ok = earns(float(r0 @ r0), float(r1 @ r1), len(r1), 1, lag1(r1), conf["bic_threshold"])
    ok = bool(ok and rms(r1) < rms(r0))
    gaps = np.diff(clk.times_s)
    params = {
        "interval_ms": {"median": 1000 * float(np.median(gaps)), "min": 1000 * float(gaps.min()),
                        "max": 1000 * float(gaps.max()), "std": 1000 * float(np.std(gaps))},
        "max_offset_from_nominal_ms": 1000 * float(np.max(np.abs(off))),
        "fps_declared": float(ctx.case.fps),
        "reference_point": ref,
    }
    evidence = {
        "signature": "the container's timestamps are not evenly spaced at the declared fps",
        "test": {"criterion": "dBIC of the container's timestamps vs evenly spaced frames (degree_x polynomial "
                              "along the track), k = 1", "delta_bic": dbic, "n_eff": ne,
                 "threshold": conf["bic_threshold"], "passed": ok,
                 "applied_by": "the clock (vidrecon.clock: the container's timestamps are the frame times)"},
        "residual_before": {"track_rms_mm": rms(r0)},
        "residual_after": {"track_rms_mm": rms(r1)},
        "level_unit": "mm",
    }
    return Finding(NAME, "timing", params, evidence, claimed=ok, rerun=[], apply={})


def detect(ctx, conf):
    """Drops/duplicates, a variable frame rate, the case's fps against the container's timestamps,
    and a wrong rate from free bodies (each may be claimed: several findings; a wrong rate that
    the container's rate explains is one finding, the container's)."""
    cont = container_rate(ctx, conf)
    rate = wrong_rate(ctx, conf)
    if cont is not None and cont.claimed and rate is not None and rate.claimed:
        agree = rate.evidence.get("test", {}).get("alternatives", {}).get("time", {}).get("container_agrees_fps")
        if agree:  # one finding: the fall's, which weighs the competing explanations and applies the container's rate
            cont.claimed = False
            cont.evidence.setdefault("test", {})["superseded_by"] = (
                "the free body's fall (frame_timing, wrong rate), which agrees with the container's timestamps")
        else:
            rate.claimed = False
            rate.evidence.setdefault("test", {})["superseded_by"] = "the container's timestamps (fps_true = their rate)"
    found = (drops_and_duplicates(ctx, conf), variable_rate(ctx, conf), cont, rate)
    return [f for f in found if f is not None]


def apply(finding, state):
    """A diagnosed rate: the case's fps set to it (the container's rate when the fall agrees with
    it; the container's timestamps rescaled, t = 0 at the first frame, as open_video makes it);
    drops/duplicates: the tracks re-timed (prepare_timing)."""
    ctx = state.ctx
    agree = finding.evidence.get("test", {}).get("alternatives", {}).get("time", {}).get("container_agrees_fps")
    if "fps" in finding.apply and agree:  # the container's rate, which the fall confirms
        finding.apply["fps"] = finding.params["fps_applied"] = agree
        finding.params["fps_applied_from"] = "the container's timestamps (the free body's fall agrees)"
    if "fps" in finding.apply:
        state.edits["fps"] = finding.apply["fps"]
        state.video = state.video.with_clock(state.video.clock.with_fps(finding.apply["fps"]))
        for d in state.tracks.values():
            d["t"] = state.video.clock.times(d["frame"])
        if isinstance(finding.params.get("body"), str):  # a free body's fall gave the rate
            state.flight_alt[finding.params["body"]] = "time"
            state.keep_flights = True
    if finding.apply.get("retime"):
        timing = prepare_timing(ctx.case, state.tracks, ctx.cam, dict(ctx.motion_conf, retime=True), state.video,
                                ctx.vehicle_ref, ctx.kinds)
        state.tracks = timing.tracks
        state.video = state.video.with_clock(timing.clock)
    state.changed = True


def applied_before(found, state):
    """Drops/duplicates the motion stage re-timed on its own (the run's motion.json: timing.retimed,
    retime = true) count as found even when their dBIC falls short: the run's speed includes them.
    "before" stays the nominal frame times (the declared model)."""
    rep = (state.run_motion or {}).get("timing") or {}
    if not rep.get("retimed"):
        return
    for f in found:
        if f.apply.get("retime") and not f.claimed:
            f.claimed = True
            f.evidence.setdefault("test", {})["applied_by"] = (
                f"motion (retime = true) re-timed the clip on its own ({rep.get('summary')}): the run's speed "
                "includes it, so it is an effect found")
