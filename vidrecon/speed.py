"""Speed of a tracked point, CCTV style: `vidrecon speed CASE --out DIR [--frames A B]`.

  speed between two frames   distance between the tracked positions in frames A and B over the
                             (re-timed) time between them -- the seed 001 method (6.628 m over 9
                             frames at 25 fps = 18.41 m/s), here with a 95 % interval;
  speed along the track      the point's distance along its fitted path (vidrecon.path: arc
                             length, so a turning track is not under-read; a warning when the
                             heading turns more than heading_warn_deg) fitted with the model
                             chosen by cross-validation (constant speed, polynomials, smoothing
                             spline, braking) and differentiated: at the impact frame when the
                             case has one, else at the middle of the track ("speed at t"); at
                             every tracked frame in `speed_series`.

Frame timing (duplicated and dropped frames, re-timing): vidrecon.timing.

Reads calibration.json and tracks.csv from DIR (runs `calibrate`/`track` when they are missing
or were made from another case file); writes DIR/speed.json; prints m/s and km/h.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from vidrecon import stages
from vidrecon.case import load_case
from vidrecon.config import stage_config
from vidrecon.curves import Z95
from vidrecon.errors import VidreconError
from vidrecon.speedpoint import (  # noqa: F401 (motion_doc re-exported)
    along_track,
    motion_doc,
    plausibility_warnings,
    speed_point,
    target_kinds,
)
from vidrecon.outputs import provenance
from vidrecon.rundir import RunDir
from vidrecon.timing import Timing, prepare_timing  # noqa: F401 (re-exported)
from vidrecon.uncertainty import Geometry
from vidrecon.video import open_case_video
from vidrecon.camera import Camera
from vidrecon.commands import add_case_args, load_override

# --------------------------------------------------------------------------------------------


def pair_speed(geo, ref, timing, res, a, b):
    """Speed from the tracked positions in frames a and b (seed 001 style) with a 95 % interval."""
    d = geo.tr[ref]
    fr = list(d["frame"])
    for f in (a, b):
        if f in timing.duplicates:
            raise VidreconError(f"--frames: frame {f} is a duplicate of frame {f - 1}: pick another frame")
        if f not in fr:
            raise VidreconError(f"--frames: {ref} is not tracked in frame {f} (tracked {fr[0]}..{fr[-1]}, lost frames "
                                "excluded)")
    if a == b:
        raise VidreconError("--frames: A and B must differ")
    ia, ib = fr.index(a), fr.index(b)
    u = res["direction"]
    W = geo.nominal()[ref]
    dist = float(np.linalg.norm(W[ib] - W[ia]))
    along = float((W[ib] - W[ia]) @ u)
    dt = timing.time_of_frame(b) - timing.time_of_frame(a)
    m = res["measured"]
    g = np.zeros(len(fr))
    g[ib], g[ia] = 1.0, -1.0
    comp = {"tracking": float(m.noise.std(g)[0]) / abs(dt)}
    for src in ("calibration", "pick", "plane"):
        ds = geo.draws(src)
        f = geo.calibration_t_factor if src == "calibration" else 1.0
        comp[src] = (
            f * float(np.std([np.linalg.norm(x[ref][ib] - x[ref][ia]) for x in ds]) / abs(dt)) if len(ds) > 1 else 0.0
        )
    jk = geo.draws("jackknife")
    if len(jk) > 2:
        q = np.array([np.linalg.norm(x[ref][ib] - x[ref][ia]) for x in jk]) / abs(dt)
        comp["calibration"] = max(comp["calibration"], float(np.sqrt((len(jk) - 1) * q.var())))
    v = dist / abs(dt)
    tot = float(np.sqrt(sum(c**2 for c in comp.values())))
    return {"frames": [int(a), int(b)], "distance_m": dist, "distance_along_track_m": along, "time_s": dt,
            "frame_intervals": round(dt * timing.fps_used, 3), "speed_mps": v, "speed_kmh": v * 3.6,
            "ci95_mps": [v - Z95 * tot, v + Z95 * tot], "std_mps": tot,
            "uncertainty_std_mps": {k: float(c) for k, c in comp.items()},
            "definition": f"straight-line distance between the tracked positions of {ref} in frames {a} and {b} over "
                          "the re-timed time between them"}


# --------------------------------------------------------------------------------------------
def main(conf, case_path, out_dir, frames=None, point=None, video=None, quiet=False) -> Path:
    """Measure the speed; write out_dir/speed.json and return its path."""
    case = load_case(case_path)
    conf = conf or stage_config("motion", case.config)
    out_dir = Path(out_dir)
    rd = RunDir(out_dir)
    video = video or open_case_video(case)
    need = [stages.producer(a).name for a in ("calibration", "tracks") if not rd.is_fresh(a, {"case": case.path})]
    if need:
        if not quiet:
            print(f"speed: running {', '.join(need)} first (outputs missing or made from another case file)",
                  file=sys.stderr)
        for name in (("calibrate", "track") if "calibrate" in need else ("track",)):
            stages.run_stage(name, case, out_dir, video=video)
    tr = rd.read_tracks()
    calib = rd.read_calibration()
    cam = Camera.from_dict(calib["camera"])
    kinds = target_kinds(out_dir, case)
    chose = []
    ref = speed_point(case, tr, conf, point, warnings=chose)
    timing = prepare_timing(case, tr, cam, conf, video, ref, kinds)
    geo = Geometry(case, cam, calib, timing.tracks, kinds, conf, timing.clock.samples_per_frame)
    res = along_track(case, geo, ref, conf, timing)
    m = res["measured"]
    doc = {"provenance": provenance({"case": case.path, "video": case.video, "calibration": rd.calibration,
                                     "tracks": rd.tracks}),
           "settings": conf, "point": ref, "timing": timing.report,
           "along_track": {"speed_mps": res["speed_mps"], "speed_kmh": res["speed_mps"] * 3.6,
                           "ci95_mps": res["ci95_mps"],
                           "t_s": res["t_eval"], "speed_at": "impact" if case.impact_frame is not None else "t",
                           "definition": res["definition"], "model": m.fit.label,
                           "frames": res["frames"], "uncertainty": res["uncertainty"],
                           "curve": m.curve_doc("m")},
           "speed_series": {k if k != "value" else "speed_mps": v for k, v in res["series"].items()},
           "path": res["path"].describe(),
           "warnings": timing.warnings + chose + res["warnings"]
           + plausibility_warnings(res["speed_mps"], ref, timing.fps_used, case, conf)}
    if frames:
        doc["between_frames"] = pair_speed(geo, ref, timing, res, int(frames[0]), int(frames[1]))
    return rd.write_speed(doc)


def _fmt(v, lo, hi):
    return f"{v:.3f} m/s = {v * 3.6:.2f} km/h, 95% [{lo:.3f}, {hi:.3f}] m/s = [{lo * 3.6:.2f}, {hi * 3.6:.2f}] km/h"


def register(sub):
    sp = sub.add_parser("speed", help=stages.get("speed").help, description=stages.get("speed").help)
    add_case_args(sp)
    sp.add_argument("--frames", nargs=2, type=int, metavar=("A", "B"),
                    help="also the speed between frames A and B (Wang et al. 2023 [seed 001] style)")
    sp.add_argument("--point", help="track point to measure (default: the first vehicle point)")
    sp.add_argument("--at", type=int, action="append", metavar="FRAME",
                    help="print the speed at this frame (repeatable)")

    def run(args):
        case = load_case(args.case)
        conf = stage_config("motion", case.config, load_override(args))
        path = main(conf, args.case, args.out, args.frames, args.point)
        d = RunDir(Path(path).parent).read_speed()
        tm = d["timing"]
        print(
            f"timing: {tm.get('summary', 'not re-timed')}"
            + (f"; {d['point']} re-tracked ({tm['retracked']['reason']})" if tm.get("retracked") else "")
        )
        a = d["along_track"]
        print(f"speed along the track of {d['point']} ({a['model']}, frames {a['frames'][0]}-{a['frames'][1]}): "
              + _fmt(a["speed_mps"], *a["ci95_mps"]))
        if "between_frames" in d:
            b = d["between_frames"]
            print(f"speed between frames {b['frames'][0]} and {b['frames'][1]}: {b['distance_m']:.3f} m in "
                  f"{b['time_s']:.4f} s ({b['frame_intervals']:g} frame intervals): " + _fmt(b["speed_mps"],
                                                                                             *b["ci95_mps"]))
        for f in args.at or []:
            s = d["speed_series"]
            if f not in s["frame"]:
                print(f"frame {f}: {d['point']} not tracked there (or a duplicate)")
                continue
            i = s["frame"].index(f)
            print(f"frame {f} (t = {s['t_s'][i]:.4f} s): " + _fmt(s["speed_mps"][i], s["ci95_lo"][i], s["ci95_hi"][i]))
        for w in d["warnings"]:
            print(f"warning: {w}")
        print(f"-> {path}")
        return 0

    sp.set_defaults(func=run)
