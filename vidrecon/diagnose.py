"""Stage `diagnose`: close the loop -- measure the residual of the declared model at each level,
trace it to an effect the model lacks, add the effect, re-run the stages it changes and report
the error before and after.

    vidrecon diagnose CASE --out DIR      (after calibrate, track[, motion]; the last stage of `run`)

The declared model is what the case states: its lens (or an ideal one), the nominal frame times,
the paper's polynomials for the vehicle (X degree_x, Z degree_z, pitch degree_pitch of the
motion config; the track of a CCTV point with degree_x), every point in its declared plane, a
global shutter, a static camera, free bodies in free flight under g. Effects (vidrecon/effects/,
one module each with its signature, parameters, fit and test) are tried level by level:

    image   camera_motion, lens_distortion     -> calibrate re-run, tracks corrected
    timing  frame_timing, rolling_shutter, out_of_plane  (free bodies: the competing alternatives
            of vidrecon.effects.ballistic)    -> tracks re-timed / corrected
    motion  vehicle_braking                    -> motion re-run with the braking model

An effect is added only when it earns its place (held-out-free information criterion with the
sample count corrected for serial correlation, or calibrate's F-test for the lens and a
leave-one-out check on the reference points it did not fit; thresholds in
vidrecon/defaults/diagnose.toml). A residual that stays structured (trend, step, periodic) is
reported as `unexplained` with its shape -- it is never absorbed into a higher polynomial degree.

Writes DIR/diagnosis.json ({"effects": [{"name", "params", "evidence"}], "residual_before",
"residual_after", "speed", "stages_rerun", ...}), DIR/diagnosis.png (before/after),
DIR/diagnosis.mcap (the same for Foxglove, with the per-sample residual series) and the
re-run stages' outputs in DIR/diagnose/ (declared/: the declared model; final/: with the effects).
"""

from __future__ import annotations

import copy
import json
import re
import shutil
import sys
import textwrap
from pathlib import Path

import numpy as np

from vidrecon import mcapio, stages
from vidrecon.case import load_case
from vidrecon.commands import stage_command
from vidrecon.config import stage_config
from vidrecon import effects
from vidrecon.effects import LEVELS, ballistic, rms, unexplained
from vidrecon.effects.ballistic import flights
from vidrecon.effects.context import Context, State
from vidrecon.effects.frame_timing import along_track_m
from vidrecon.errors import VidreconError
from vidrecon.outputs import atomic_path, dumps_json, provenance, read_json, write_bytes_atomic
from vidrecon.rundir import TRACK_COLUMNS, RunDir
from vidrecon.uncertainty import widened_to_mixture


# --------------------------------------------------------------------------------------------
# the declared model's motion settings
# --------------------------------------------------------------------------------------------
def declared_motion_conf(mconf: dict, braking=False, retime=False) -> dict:
    """motion config of the declared model: the fixed polynomial degrees, nominal frame times."""
    c = dict(mconf)
    dx, dz, dp = int(c["degree_x"]), int(c["degree_z"]), int(c["degree_pitch"])
    c.update(
        {
            "selection": "cv",
            "candidates_x": ["braking"] if braking else [f"poly:{dx}-{dx}"],
            "candidates_z": [f"poly:{dz}-{dz}"],
            "candidates_pitch": [f"poly:{dp}-{dp}"],
            "candidates_track": ["braking"] if braking else [f"poly:{dx}-{dx}"],
            "candidates_free": ["flight"],
            "retime": bool(retime),
        }
    )
    return c


# --------------------------------------------------------------------------------------------
# run folders for the re-runs
# --------------------------------------------------------------------------------------------
def _write_case(ctx, folder: Path, edits: dict) -> Path:
    """A copy of the case in `folder` with the video path made absolute and `edits` applied."""
    doc = copy.deepcopy(ctx.case_doc)
    doc["video"] = str(Path(ctx.case.video).resolve())
    if isinstance(doc.get("camera"), str) or (ctx.case.camera and "profile" in (ctx.case.camera or {})):
        doc["camera"] = {k: v for k, v in ctx.case.camera.items() if k != "profile"}
    if "distortion" in edits:
        cam = doc.get("camera") or {}
        cam.pop("dist", None)
        if cam:
            doc["camera"] = cam
        else:
            doc.pop("camera", None)
        doc.setdefault("calibration", {})["distortion"] = edits["distortion"]
        if edits.get("distortion_from_data"):  # chosen by diagnose: calibrate lists the competing forms
            doc["calibration"]["distortion_from_data"] = True
    if "fps" in edits:
        doc["fps"] = float(edits["fps"])
    for name, px in edits.get("reference_px", {}).items():
        for r in doc.get("reference_points", []):
            if r["name"] == name and r.get("px") is not None:
                r["px"] = [round(float(px[0]), 3), round(float(px[1]), 3)]
    folder.mkdir(parents=True, exist_ok=True)
    return write_bytes_atomic(folder / "case.json", dumps_json(doc).encode())


def _write_tracks(ctx, folder: Path, tracks: dict, cam, note: str) -> Path:
    rows = []
    for tp in ctx.case.track:
        d = tracks.get(tp.name)
        if d is None or len(d["frame"]) == 0:
            continue
        W = cam.backproject_to_plane(np.column_stack([d["u"], d["v"]]), tp.plane)
        for i in range(len(d["frame"])):

            def g(k, d=d, i=i):
                return d[k][i] if k in d else np.nan

            rows.append(
                [
                    tp.name,
                    int(d["frame"][i]),
                    f"{d['t'][i]:.6f}",
                    f"{d['u'][i]:.4f}",
                    f"{d['v'][i]:.4f}",
                    f"{W[i, 0]:.5f}",
                    f"{W[i, 1]:.5f}",
                    f"{W[i, 2]:.5f}",
                    f"{g('quality'):.4f}",
                    f"{g('u_std'):.4f}",
                    f"{g('v_std'):.4f}",
                    int(d["n_runs"][i]) if "n_runs" in d else 1,
                    ctx.kinds.get(tp.name, "texture"),
                    int(d["segment"][i]) if "segment" in d else 0,
                ]
            )
    rd = RunDir(folder)
    meta = {
        "provenance": provenance({"case": ctx.case.path, "tracks": ctx.rd.tracks}),
        "corrected_by_diagnose": note,
        "targets": dict(ctx.kinds),
        "columns": "as the stage track's tracks.meta.json; u, v corrected for the effects named, t re-timed",
    }
    return rd.write_tracks(rows, meta, TRACK_COLUMNS)


def _copy_calibration(src_rd, folder: Path):
    RunDir(folder).write_calibration(src_rd.read_calibration())


class _Quiet:
    def __enter__(self):
        self._err = sys.stderr
        sys.stderr = open("/dev/null", "w")

    def __exit__(self, *a):
        sys.stderr.close()
        sys.stderr = self._err


def _motion(ctx, case_path, folder, mconf, video):
    """motion.json of a re-run, or {"status": why not} (e.g. only static points are tracked)."""
    try:
        with _Quiet():
            doc = read_json(stages.get("motion")(mconf, case_path, folder, video=video))
        if "speed_at_impact_mps" not in doc and "speed_mps" in doc:  # no impact frame: the speed at t
            doc["speed_at_impact_mps"] = doc["speed_mps"]
        return doc
    except VidreconError as e:
        return {"status": f"no motion run: {e}"}


# --------------------------------------------------------------------------------------------
# residuals per level
# --------------------------------------------------------------------------------------------
def _poly_residual_mm(t, y, deg):
    """Residual (mm) of y (m) about its least-squares polynomial of degree deg in t (s); None if too short."""
    if len(t) < deg + 3:
        return None
    tt = (t - t.mean()) / max(np.ptp(t), 1e-12)
    return 1000 * (y - np.polyval(np.polyfit(tt, y, deg), tt))


def _poly_rms_mm(t, y, deg):
    r = _poly_residual_mm(t, y, deg)
    return None if r is None else rms(r)


def residual_series(ctx, flight_alt=None, braking=False) -> dict:
    """Per-sample residuals of the model (the ones level_residuals summarises as RMS), for plots:
    {(level, name): {"unit", "frame": int array, "t_video_s": the frames' video times (s), "value": array}};
    the vehicle's X series is left out when the braking model replaces its polynomial (its residual
    is the braking fit's)."""
    mc, out = ctx.motion_conf, {}
    tv = np.asarray(ctx.video.times_s, float)
    ref = ctx.vehicle_ref
    if ref is not None:
        d, W = ctx.tracks[ref], ctx.world(ref)
        fr = np.asarray(d["frame"], int)
        if ctx.case.vehicle:
            items = [("vehicle_z_mm", W[:, 2], int(mc["degree_z"]))]
            if not braking:
                items.insert(0, ("vehicle_x_mm", W[:, 0], int(mc["degree_x"])))
        else:
            items = [] if braking else [("track_mm", along_track_m(W), int(mc["degree_x"]))]
        for name, y, deg in items:
            r = _poly_residual_mm(np.asarray(d["t"], float), y, deg)
            if r is not None:
                out[("motion", name)] = {"unit": "mm", "frame": fr, "t_video_s": tv[fr], "value": r}
    for n, ff in flights(ctx).items():
        if ff.ok:
            r = ff.fits[(flight_alt or {}).get(n, "declared")].fun.reshape(-1, 2)
            fr = np.asarray(ff.frames, int)
            out[("image", f"{n}_flight_px")] = {"unit": "px", "frame": fr, "t_video_s": tv[fr],
                                                "value": np.hypot(r[:, 0], r[:, 1])}
    return out


def level_residuals(ctx, braking=None, flight_alt=None, static_after=None, motion_doc=None) -> dict:
    """Residual of the model at each level, in its unit: image px, timing/motion mm, speed m/s."""
    mc = ctx.motion_conf
    out = {"image": {"unit": "px", "reference_points_rms_px": float(ctx.calib["rms_px"])}, "motion": {"unit": "mm"}}
    st = ctx.cache.get("static_rms_px") if static_after is None else static_after
    if st is not None:
        out["image"]["static_points_rms_px"] = float(st)
    ref = ctx.vehicle_ref
    if ref is not None:
        d = ctx.tracks[ref]
        W = ctx.world(ref)
        if ctx.case.vehicle:
            if braking is not None:
                out["motion"]["vehicle_x_rms_mm"] = braking
            else:
                out["motion"]["vehicle_x_rms_mm"] = _poly_rms_mm(d["t"], W[:, 0], int(mc["degree_x"]))
            out["motion"]["vehicle_z_rms_mm"] = _poly_rms_mm(d["t"], W[:, 2], int(mc["degree_z"]))
        else:
            out["motion"]["track_rms_mm"] = (
                braking if braking is not None else _poly_rms_mm(d["t"], along_track_m(W), int(mc["degree_x"]))
            )
    for n, ff in flights(ctx).items():
        if ff.ok:
            alt = (flight_alt or {}).get(n, "declared")
            out["motion"][f"{n}_flight_rms_mm"] = ff.residual_mm(alt)
            out["image"][f"{n}_flight_rms_px"] = rms(ff.fits[alt].fun)
    if motion_doc is not None and "speed_at_impact_mps" in motion_doc:
        out["speed"] = {
            "unit": "m/s",
            "speed_at_impact_mps": motion_doc["speed_at_impact_mps"],
            "ci95_mps": motion_doc["speed_ci95_mps"],
            "at": motion_doc.get("speed_at", "impact"),
            "definition": motion_doc.get("speed_definition"),
        }
        for q, c in (motion_doc.get("check_points") or {}).items():
            if "rms_mm" in c:
                out["motion"][f"check_point_{q}_rms_mm"] = float(np.hypot(c["rms_mm"]["x"], c["rms_mm"]["z"]))
    return out


def _static_declared_rms(static):
    """RMS (px) of static points about their mean position (the declared static camera)."""
    r = [np.column_stack([d["u"] - d["u"].mean(), d["v"] - d["v"].mean()]) for d in static.values() if len(d["u"]) > 1]
    return rms(np.concatenate(r)) if r else None


# --------------------------------------------------------------------------------------------
def _declared_run(ctx0, work, video):
    """diagnose/declared/: the declared model's folder and motion run. A lens that calibrate chose
    itself (the case states none) is an effect found, not the declared model: the declared folder is
    calibrated with the ideal lens. Returns (context of the declared model, its motion doc)."""
    decl = work / "declared"
    decl.mkdir(parents=True)
    sel = (ctx0.calib.get("notes") or {}).get("distortion_selection") or {}
    auto_lens = sel.get("chosen", "none") != "none"
    case_decl = _write_case(ctx0, decl, {"distortion": "none"} if auto_lens else {})
    if auto_lens:
        with _Quiet():
            stages.get("calibrate")(stage_config("calibrate", ctx0.case.config), case_decl, decl, video=video)
    else:
        _copy_calibration(RunDir(ctx0.out_dir), decl)
    cam = RunDir(decl).camera() if auto_lens else ctx0.cam
    _write_tracks(ctx0, decl, ctx0.tracks, cam, "none (declared model)")
    ctx0.cache["static_rms_px"] = _static_declared_rms(ctx0.static_tracks())
    ctx_d = ctx0
    if auto_lens:
        ctx_d = Context(ctx0.conf, case_decl, decl, video)
        ctx_d.cache["static"], ctx_d.cache["static_rms_px"] = ctx0.cache["static"], ctx0.cache["static_rms_px"]
    return ctx_d, _motion(ctx0, case_decl, decl, declared_motion_conf(ctx0.motion_conf), video)


def _rerun_level(ctx, state, folder: Path, names, rerun):
    """The folder of the next level: the case with the level's edits (calibrate re-run when an
    effect asks, else the calibration kept), the corrected tracks; returns its Context."""
    case_l = _write_case(ctx, folder, state.edits)
    if state.recalibrate:
        with _Quiet():
            stages.get("calibrate")(stage_config("calibrate", ctx.case.config), case_l, folder, video=state.video)
        rerun.append("calibrate")
    else:
        _copy_calibration(ctx.rd, folder)
    _write_tracks(ctx, folder, state.tracks, RunDir(folder).camera(), ", ".join(names))
    new = Context(ctx.conf, case_l, folder, state.video)
    static = state.static if state.static_touched else ctx.cache.get("static")
    if static is not None:
        new.cache["static"] = static
        new.cache["static_rms_px"] = (state.static_after if state.static_after is not None
                                      else _static_declared_rms(static) if state.static_touched
                                      else ctx.cache.get("static_rms_px"))
    if state.keep_flights:
        # the free bodies keep the fits that explained them (their tracks are corrected for the
        # vehicle's sake; the body's own residual is the alternative's)
        new.cache["flights"] = ctx.cache.get("flights", {})
    return new


def diagnose(conf, case_path, out_dir, video=None, quiet=False, series=None):
    """Run the diagnosis; returns (document, findings). `series` (a dict), if given, receives the
    per-sample residuals before/after: {(level, name): {"before": ..., "after": ...}} (residual_series).

    The effects are the plugins of vidrecon.effects (registry()); they are tried level by level
    (LEVELS: image, timing, motion, then the final motion run, then simulation), each on the data
    corrected for the effects claimed above it (apply(finding, state))."""
    out_dir = Path(out_dir)
    work = out_dir / "diagnose"
    if work.exists():
        shutil.rmtree(work)
    ctx0 = Context(conf, case_path, out_dir, video)
    video = ctx0.video
    tested, claimed, rerun = [], [], []
    # --- declared model: its motion run ------------------------------------------------------
    ctx_d, m_decl = _declared_run(ctx0, work, video)
    before = level_residuals(ctx_d, motion_doc=m_decl)
    series_before = residual_series(ctx_d) if series is not None else {}

    ctx, state = ctx0, State(video, read_json(ctx0.rd.motion) if ctx0.rd.exists("motion") else {})
    m_final = case_f = None
    for level in LEVELS:
        if level == "simulation":
            case_f, m_final = _final_run(ctx, work / "final", claimed, state)
            ctx.cache["final_run"] = (case_f, work / "final", m_final)
        found = []
        for name, mod in effects.at_level(level).items():
            found += [(mod, f) for f in effects.as_list(mod.detect(ctx, effects.settings(conf, name)))]
        for name, mod in effects.at_level(level).items():
            if hasattr(mod, "applied_before"):  # what an earlier stage applied on its own counts as found
                mod.applied_before([f for m, f in found if m is mod], state)
        for _, f in found:
            ballistic.widen(f)  # an ambiguous finding's parameters span its competing explanations
        tested += [f for _, f in found]
        mine = [(mod, f) for mod, f in found if f.claimed]
        claimed += [f for _, f in mine]
        state.begin(ctx)
        for mod, f in mine:
            mod.apply(f, state)
            rerun += f.rerun
        if state.changed and level != "simulation":
            ctx = _rerun_level(ctx, state, work / level, [f.name for _, f in mine], rerun)
    braking = bool(state.motion.get("braking"))
    if any(f.level != "simulation" for f in claimed):
        rerun.append("motion")
    after = level_residuals(ctx, braking=state.after.get(("motion", "vehicle_x_rms_mm" if ctx.case.vehicle
                                                              else "track_rms_mm")),
                            flight_alt=state.flight_alt, static_after=state.static_after, motion_doc=m_final)
    # a level the declared model's residuals do not cover (simulation): its effects' own residuals
    for f in tested:
        lvl = f.level
        if lvl in ("image", "timing", "motion") or "residual_before" not in f.evidence:
            continue
        before.setdefault(lvl, {"unit": f.evidence.get("level_unit", "?")}).update(f.evidence["residual_before"])
        if f.claimed:
            after.setdefault(lvl, {"unit": f.evidence.get("level_unit", "?")}).update(f.evidence["residual_after"])
    # an effect applied before diagnose (calibrate chose the lens): the declared residual is its "before"
    if series is not None:
        series_after = residual_series(ctx, flight_alt=state.flight_alt, braking=braking)
        for k in sorted(set(series_before) | set(series_after)):
            series[k] = {"before": series_before.get(k), "after": series_after.get(k)}

    # --- what is left: unexplained structure --------------------------------------------------------
    left = unexplained.detect(ctx, effects.settings(conf, "unexplained"), braking=braking,
                              flight_alt=state.flight_alt, speed_t_s=(m_final or {}).get("speed_t_s"))
    tested += left
    claimed += [f for f in left if f.claimed]

    doc = {
        "provenance": provenance(
            {
                "case": ctx0.case.path,
                "video": ctx0.case.video,
                "calibration": ctx0.rd.calibration,
                "tracks": ctx0.rd.tracks,
            }
        ),
        "settings": conf,
        "declared_model": {
            "lens": declared_lens(ctx0.case.camera, ctx_d.cam.dist),
            "frame_times": f"nominal ({ctx0.fps_used:.4g} fps)",
            "shutter": "global",
            "camera": "static",
            "vehicle": (
                f"polynomials X {ctx0.motion_conf['degree_x']}, Z {ctx0.motion_conf['degree_z']}, pitch "
                f"{ctx0.motion_conf['degree_pitch']} (Shang et al. 2021 [seed 000] Appendix B)"
            )
            if ctx0.case.vehicle
            else f"track polynomial of degree {ctx0.motion_conf['degree_x']}",
            "points": "in their declared planes",
            "free_bodies": f"free flight under g = {conf['g_mps2']} m/s^2",
        },
        "effects": [f.doc() for f in claimed],
        "tested": [
            {"name": f.name, "claimed": f.claimed, "test": f.evidence.get("test", f.evidence.get("status"))}
            for f in tested
        ],
        "residual_before": before,
        "residual_after": after,
        "speed": (
            {
                "declared_mps": m_decl["speed_at_impact_mps"],
                "declared_ci95_mps": m_decl["speed_ci95_mps"],
                "final_mps": m_final["speed_at_impact_mps"],
                "final_ci95_mps": m_final["speed_ci95_mps"],
                "final_kmh": m_final["speed_at_impact_mps"] * 3.6,
                "definition": m_final.get("speed_definition"),
            }
            if "speed_at_impact_mps" in m_final and "speed_at_impact_mps" in m_decl
            else {"status": m_final.get("status", m_decl.get("status"))}
        ),
        "stages_rerun": sorted(set(rerun), key=["calibrate", "track", "motion", "simulate"].index),
        "outputs": {"declared": "diagnose/declared/", "final": "diagnose/final/"},
        "summary": summary_line(claimed, before, after, m_decl, m_final),
    }
    if "final_mps" in doc["speed"]:
        _average_speed(doc["speed"], ballistic.speed_factors(claimed), ctx.fps_used)
        lens = (m_final.get("speed_uncertainty") or {}).get("lens_forms")
        if lens:  # the lens form chosen from the data: the final interval spans the forms the data allow
            doc["speed"]["lens_forms"] = lens
        doc["speed"]["headline"] = _headline(doc["speed"], claimed, ctx0.rd)
        _widen_for_unexplained(doc["speed"], [f for f in left if f.claimed])
    if ctx0.cache.get("static_warning"):
        doc["warnings"] = [ctx0.cache["static_warning"]]
    return doc, claimed


def _headline(sp, claimed, rd):
    """Which speed the run states, and why: with an effect found (not only `unexplained`), the
    final one (the declared model corrected for it); else motion.json's (the motion stage's own
    model selection), with both numbers recorded."""
    mo = read_json(rd.motion) if rd.exists("motion") else {}
    v_m = mo.get("speed_at_impact_mps", mo.get("speed_mps"))
    named = [f.name for f in claimed if f.name != "unexplained"]
    if named or v_m is None:
        return {"mps": sp["final_mps"], "ci95_mps": sp["final_ci95_mps"], "motion_json_mps": v_m,
                "source": "diagnosis final" + (f" (corrected for {', '.join(named)})" if named else ""),
                "why": "effects the declared model lacks were found: the corrected speed is the result"
                if named else "no motion.json in the run folder"}
    return {"mps": float(v_m), "ci95_mps": mo.get("speed_ci95_mps"), "motion_json_mps": v_m,
            "source": "motion.json",
            "why": "no effect found: the motion stage's speed (its own model selection) stands; diagnose's "
                   "final speed is the declared model's polynomials, for comparison"}


def _average_speed(sp, factors, fps_final):
    """An ambiguous finding whose alternatives imply other frame rates: the final speed's interval
    spans them (model average with BIC weights plus the spread; the speed scales with the rate)."""
    if len(factors) < 2:
        return
    v, (lo, hi) = sp["final_mps"], sp["final_ci95_mps"]
    sd = (hi - lo) / 3.92
    rows = []
    for w, fps, best in factors:
        scale = (fps_final if best else fps) / fps_final  # the speed scales with the frame rate
        rows.append((w, v * scale, sd * scale))
    sp["final_ci95_this_model_mps"] = [lo, hi]
    sp["final_ci95_mps"], m, s = widened_to_mixture([lo, hi], rows)
    sp["model_averaged"] = {"mean_mps": m, "std_mps": s, "alternatives": [
        {"weight": w, "speed_mps": x} for w, x, _ in rows],
        "note": "the finding is ambiguous: the interval spans the competing explanations (BIC weights)"}


def _widen_for_unexplained(sp, left):
    """A shape left unexplained in the speed's own series (unexplained SPEED: `speed_model_error_mps`,
    the shape's rate at the speed's time) is a model error of the speed: the final interval (and the
    headline's) is widened to span both the declared form's interval and the same interval shifted
    by that error (the speed the declared form would give with the shape added). The speed itself
    is not corrected: an unexplained residual is never absorbed."""
    errs = [(f.params["speed_model_error_mps"], f.params["series"], f.params["shape"]) for f in left
            if isinstance(f.params.get("speed_model_error_mps"), float)]
    if not errs:
        return
    e = max((x[0] for x in errs), key=abs)
    v = sp["final_mps"]
    shift = e if v >= 0 else -e  # e changes the speed's magnitude
    lo, hi = sp["final_ci95_mps"]
    sp.setdefault("final_ci95_this_model_mps", [lo, hi])
    sp["final_ci95_mps"] = [min(lo, lo + shift), max(hi, hi + shift)]
    sp["unexplained_model_error"] = {
        "speed_error_mps": float(e), "shifted_mps": float(v + shift),
        "from": [{"series": x[1], "shape": x[2], "speed_error_mps": float(x[0])} for x in errs],
        "note": "a shape left unexplained in the speed's series: the interval spans the speed with its rate added"}
    h = sp.get("headline")
    if h and h.get("ci95_mps"):
        hl, hh = h["ci95_mps"]
        h["ci95_this_model_mps"] = [hl, hh]
        h["ci95_mps"] = [min(hl, lo + shift), max(hh, hi + shift)]


def _final_run(ctx, final: Path, claimed, state):
    """diagnose/final/: the motion run with every effect claimed above the simulation level."""
    case_f = _write_case(ctx, final, {})
    _copy_calibration(ctx.rd, final)
    _write_tracks(ctx, final, ctx.tracks, ctx.cam, ", ".join(f.name for f in claimed) or "none")
    mconf = declared_motion_conf(ctx.motion_conf, braking=bool(state.motion.get("braking")))
    m_final = _motion(ctx, case_f, final, mconf, ctx.video)
    return case_f, m_final


def summary_line(claimed, before, after, m_decl, m_final) -> str:
    if not claimed:
        s = "no effect found: the declared model explains the residuals"
    else:
        s = "effects: " + ", ".join(
            f.name + (f" ({f.params.get('shape')})" if f.name == "unexplained" else "") for f in claimed
        )
    if "speed_at_impact_mps" not in m_decl or "speed_at_impact_mps" not in m_final:
        return s + "; no speed (no tracked moving point)"
    return s + (f"; speed {m_decl['speed_at_impact_mps']:.4f} -> {m_final['speed_at_impact_mps']:.4f} m/s")


# plain names of diagnosis.json's residual keys (diagnosis.png, docs/diagnose.md): (pattern, name)
RESIDUAL_NAMES = (
    (r"reference_points_rms_px", "reference points (calibration reprojection)"),
    (r"static_points_rms_px", "static points (camera steadiness)"),
    (r"(.+)_flight_rms_px", "{0} free flight (image)"),
    (r"vehicle_x_rms_mm", "vehicle X residual"),
    (r"vehicle_z_rms_mm", "vehicle Z residual"),
    (r"track_rms_mm", "distance along the track residual"),
    (r"(.+)_flight_rms_mm", "{0} free flight residual"),
    (r"check_point_(.+)_rms_mm", "check point {0} (X-Z)"),
    (r"forehead_rms_mm", "forehead vs simulation"),
)
PLOT_FLOOR = 1e-4  # diagnosis.png: a residual below this (in its unit) is written as "< floor", not drawn


def residual_name(key: str) -> str:
    """Plain name of a residual key of diagnosis.json (RESIDUAL_NAMES; else the key without its
    _rms_<unit> suffix, underscores as spaces)."""
    for pat, name in RESIDUAL_NAMES:
        m = re.fullmatch(pat, key)
        if m:
            return name.format(*m.groups())
    return re.sub(r"_rms_[a-z]+$", "", key).replace("_", " ")


def plot_rows(doc) -> dict:
    """{unit: [(plain name, key, before, after)]}: the residuals diagnosis.png draws, by unit."""
    out = {}
    for lvl in ("image", "motion", "simulation"):
        before = doc["residual_before"].get(lvl, {})
        for k, v in before.items():
            if k == "unit" or v is None:
                continue
            w = doc["residual_after"].get(lvl, {}).get(k)
            if w is not None:
                out.setdefault(before.get("unit", "?"), []).append((residual_name(k), k, float(v), float(w)))
    return out


def plot_figure(doc):
    """diagnosis.png as a matplotlib figure: one axes per unit (px, mm: residual RMS before and
    after on a log axis, each bar labelled with its value; a value below PLOT_FLOOR is written
    "< floor" with its value instead of drawn) and one for the speed (m/s, 95 % intervals)."""
    # lazy import: matplotlib (~0.5 s) only when a figure is drawn
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = plot_rows(doc)
    sp = doc["speed"]
    has_speed = "final_mps" in sp
    n_bar = max([len(r) for r in rows.values()] + [2])
    widths = [3.0] * len(rows) + ([1.6] if has_speed else [])
    fig, axes = plt.subplots(1, len(widths), figsize=(1.2 + 4.0 * len(rows) + (2.4 if has_speed else 0),
                                                      2.6 + 0.55 * n_bar),
                             gridspec_kw={"width_ratios": widths}, squeeze=False)
    axes = list(axes[0])
    colours = {"before": "#c44", "after": "#48c"}
    labels = {"before": "before: the declared model", "after": "after: with the effects found"}
    for ax, (unit, rr) in zip(axes, rows.items()):
        y = np.arange(len(rr))[::-1]
        vals = [v for r in rr for v in r[2:] if v >= PLOT_FLOOR]
        lo = 10 ** np.floor(np.log10(min(vals))) / 3 if vals else PLOT_FLOOR
        hi = 10 ** np.ceil(np.log10(max(vals))) * 3 if vals else 1.0
        for k, (which, dy) in enumerate((("before", -0.2), ("after", 0.2))):
            for yi, r in zip(y, rr):
                v = r[2 + k]
                if v >= PLOT_FLOOR:
                    ax.barh(yi - dy, v, 0.4, left=lo, color=colours[which], label=labels[which] if yi == y[0] else None)
                    ax.text(v * 1.08, yi - dy, f"{v:.3g}", va="center", fontsize=7)
                else:
                    ax.text(lo * 1.1, yi - dy, f"< {PLOT_FLOOR:g} {unit} ({v:.1e}, {which})", va="center", fontsize=7,
                            color=colours[which])
        ax.set_xscale("log")
        ax.set_xlim(lo, hi)
        ax.set_ylim(-0.6, len(rr) - 0.4)
        ax.set_yticks(y, ["\n".join(textwrap.wrap(r[0], 26)) for r in rr], fontsize=8)
        ax.set_xlabel(f"residual RMS ({unit}, log scale)", fontsize=9)
        ax.set_title(f"residuals in {unit}", fontsize=9)
    if has_speed:
        ax2 = axes[-1]
        for i, (k, name) in enumerate((("declared", "before"), ("final", "after"))):
            v = sp[f"{k}_mps"]
            lo, hi = sp[f"{k}_ci95_mps"]
            ax2.errorbar([i], [v], yerr=[[v - lo], [hi - v]], fmt="o", capsize=4, color=colours[name])
            ax2.annotate(f"{v:.3f}", (i, v), xytext=(6, 0), textcoords="offset points", fontsize=7, va="center")
        ax2.set_xticks([0, 1], ["before", "after"], fontsize=8)
        ax2.set_xlim(-0.6, 1.6)
        ax2.set_ylabel("speed (m/s) with 95 % interval", fontsize=9)
        at = doc["residual_before"].get("speed", {}).get("at", "impact")
        ax2.set_title("speed at impact" if at == "impact" else "speed at the stated t", fontsize=9)
        ax2.tick_params(labelsize=8)
    handles = [plt.Rectangle((0, 0), 1, 1, color=colours[w]) for w in ("before", "after")]
    fig.legend(handles, [labels["before"], labels["after"]], loc="lower center", ncol=2, fontsize=8, frameon=False)
    fig.suptitle("\n".join(textwrap.wrap(doc["summary"], 130)), fontsize=9)
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    return fig


def plot(doc, path):
    """diagnosis.png (plot_figure), written atomically."""
    # lazy import: matplotlib (~0.5 s) only when a figure is drawn
    import matplotlib.pyplot as plt

    fig = plot_figure(doc)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100, format="png")
    plt.close(fig)
    return path


def write_mcap(doc, series, path):
    """diagnosis.mcap for Foxglove: the effects found and the RMS residuals (as in diagnosis.json, one
    message each on /diagnose/effects and /diagnose/residuals) and, per level and series, the
    per-sample residual before (declared model) and after (with the effects) on
    /diagnose/series/<level>/<name> (vidrecon.DiagnosisResidualSample; log time = the frame's video
    time, ns); metadata "vidrecon": provenance, settings, summary."""
    # lazy import: foxglove-sdk only when an MCAP file is written
    import foxglove

    N, OBJ = mcapio.NUM, {"type": "object"}
    rows = {}  # (level, name) -> {frame: record}
    for (level, name), ba in series.items():
        recs = rows.setdefault((level, name), {})
        for which in ("before", "after"):
            s = ba.get(which)
            if s is None:
                continue
            for f, t, v in zip(s["frame"], s["t_video_s"], s["value"]):
                r = recs.setdefault(int(f), {"frame": int(f), "t_s": float(t), "unit": s["unit"]})
                r[f"{which}_{s['unit']}"] = float(v)
    t_all = [r["t_s"] for recs in rows.values() for r in recs.values()]
    t0 = int(round(min(t_all) * 1e9)) if t_all else 0
    ctx = foxglove.Context()
    with atomic_path(path) as tmp:
        tmp.unlink()
        with foxglove.open_mcap(str(tmp), allow_overwrite=True, context=ctx) as writer:
            ch_eff = mcapio.json_channel(
                "/diagnose/effects", "DiagnosisEffects",
                {"effects": {"type": "array", "items": OBJ}, "stages_rerun": {"type": "array"}, "summary": mcapio.STR},
                ctx, "the effects found (name, params, evidence) as in diagnosis.json")
            ch_res = mcapio.json_channel(
                "/diagnose/residuals", "DiagnosisResiduals",
                {"residual_before": OBJ, "residual_after": OBJ, "speed": OBJ}, ctx,
                "RMS residuals per level (own units) of the declared model and with the effects, and the speed")
            ch_eff.log({"effects": doc["effects"], "stages_rerun": doc["stages_rerun"], "summary": doc["summary"]},
                       log_time=t0)
            ch_res.log({k: doc[k] for k in ("residual_before", "residual_after", "speed")}, log_time=t0)
            for (level, name), recs in sorted(rows.items()):
                unit = next(iter(recs.values()))["unit"]
                ch = mcapio.json_channel(
                    f"/diagnose/series/{level}/{name}", "DiagnosisResidualSample",
                    {"frame": mcapio.INT, "t_s": N, "unit": mcapio.STR, f"before_{unit}": N, f"after_{unit}": N}, ctx,
                    "per-sample residual magnitude: before = declared model, after = with the effects found")
                for f in sorted(recs):
                    ch.log(recs[f], log_time=int(round(recs[f]["t_s"] * 1e9)))
            mcapio.write_provenance(writer, doc["provenance"], {"settings": doc["settings"], "summary": doc["summary"]})
    return path


def declared_lens(case_camera, dist) -> str:
    """The lens the diagnosis starts from, in words: the case's `camera.dist`, or the calibration's
    when the case states no lens (solved distortion, else the ideal lens assumed)."""
    k = np.round(np.asarray(dist, float), 6).tolist()
    if case_camera is not None and "dist" in case_camera:
        return "as the case states: " + ("ideal" if not np.any(dist) else f"distortion {k}")
    if np.any(dist):
        return f"no lens stated: distortion {k} as calibrate solved it"
    return "no lens stated: ideal assumed"


def main(conf: dict | None, case_path, out_dir, video=None) -> Path:
    """Diagnose the run in out_dir; write out_dir/diagnosis.json (+ diagnosis.png, diagnosis.mcap) and
    return its path."""
    case = load_case(case_path)
    conf = conf or stage_config("diagnose", case.config)
    out_dir = Path(out_dir)
    rd = RunDir(out_dir)
    for need in ("calibration", "tracks"):
        if not rd.exists(need):
            raise VidreconError(
                f"{rd.path(need)}: not found; run `vidrecon calibrate` and `vidrecon track` first (or `vidrecon run`)"
            )
    series = {}
    doc, _ = diagnose(conf, case_path, out_dir, video, series=series)
    path = rd.write_doc("diagnosis", doc)
    if conf.get("plot", True):
        plot(doc, rd.diagnosis_png)
    if conf.get("mcap", True):
        write_mcap(doc, series, rd.diagnosis_mcap)
    return path


def format_report(doc) -> str:
    L = [doc["summary"]]
    for e in doc["effects"]:
        ps = ", ".join(
            f"{k} {v['value']:.5g} [{v['ci95'][0]:.5g}, {v['ci95'][1]:.5g}] {v.get('unit', '')}"
            for k, v in e["params"].items()
            if isinstance(v, dict) and "ci95" in v
        )
        scalars = [f"{k} {v:.5g}" for k, v in e["params"].items()
                   if isinstance(v, (int, float)) and not isinstance(v, bool) and k != "size_rms"]
        scalars += [f"{k}: {v}" for k, v in e["params"].items() if k in ("form", "fps_applied_from", "direction")]
        if scalars and e["name"] != "unexplained":
            ps = ", ".join([x for x in [ps] if x] + scalars)
        rb, ra = e["evidence"].get("residual_before", {}), e["evidence"].get("residual_after", {})
        rr = "; ".join(
            f"{k} {rb[k]:.4g} -> {ra.get(k, float('nan')):.4g}" for k in rb if isinstance(rb[k], (int, float))
        )
        if e["name"] == "unexplained":
            p = e["params"]
            ps = (f"{p['shape']} in {p['series']}, {p['size_rms']:.3g} {p['unit']} RMS "
                  + ", ".join(f"{k} {v:.4g}" for k, v in p["shape_params"].items()))
        if e["name"] == "frame_timing" and not ps:  # drops / duplicates: where
            dr = e["params"].get("dropped") or []
            ps = ", ".join([f"dropped {x['missing_frames']} between frames {x['between_frames']}" for x in dr]
                           + [f"duplicated frame {k}" for k in e["params"].get("duplicated_frames") or []])
        L.append(f"  {e['name']}: " + "; ".join(x for x in (ps, f"residual {rr}" if rr else "") if x))
    sp = doc.get("speed", {})
    if "final_mps" in sp:
        lo, hi = sp["final_ci95_mps"]
        L.append(f"  speed before -> after: {sp['declared_mps']:.4f} -> {sp['final_mps']:.4f} m/s, 95% [{lo:.4f}, "
                 f"{hi:.4f}]" + (" (widened over the competing explanations)" if "model_averaged" in sp else ""))
        if sp.get("lens_forms"):
            L.append("  lens forms the data allow (BIC weight, speed): " + ", ".join(
                f"{f['model']} {f['weight']:.2f} {f['value_mps']:.4f}" for f in sp["lens_forms"]["forms"])
                     + " m/s: the interval spans their mixture")
        h = sp.get("headline")
        if h and h.get("motion_json_mps") is not None and h["source"] != "motion.json":
            L.append(f"  headline speed: {h['mps']:.4f} m/s from the {h['source']} -- not motion.json's "
                     f"{h['motion_json_mps']:.4f} m/s: {h['why']}")
    for e in doc["effects"]:
        t = e["evidence"].get("test", {})
        if t.get("ambiguous"):
            data = t.get("bic_margin_data")
            L.append(f"  {e['name']} is ambiguous: {t['runner_up_effect']} is {t['bic_margin']:.1f} behind on the "
                     "score" + (f", {data:.1f} on the BIC alone (the data, no prior)" if data is not None else ""))
        for note in t.get("other_evidence", []) if e["name"] != "unexplained" else []:
            L.append(f"  evidence: {note}")
    L.append(f"  stages re-run: {', '.join(doc['stages_rerun']) or 'none'}")
    return "\n".join(L)


def register(sub):
    stage_command(
        sub,
        "diagnose",
        main,
        lambda path, args: f"{format_report(json.loads(Path(path).read_text()))}\n-> {path}",
    )
