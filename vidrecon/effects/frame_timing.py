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


def detect(ctx, conf):
    """Drops/duplicates first; a wrong rate from free bodies (both may be claimed: two findings)."""
    return [f for f in (drops_and_duplicates(ctx, conf), wrong_rate(ctx, conf)) if f is not None]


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
