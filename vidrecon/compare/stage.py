"""Stage `compare`: the simulation back on the video.

  vidrecon compare CASE --out DIR     (after calibrate, track, motion and simulate in DIR)

Reads calibration.json, tracks.csv, motion.json and sim.json (with its `bodies` block: world poses
of the simulated bodies at the scene samples), aligns the simulation's clock to the video's, and
writes
  compare.json  per compared quantity: RMSE, max error, bias, error at named events, peak and
                timing errors, the ISO/TS 18571 rating (objective-rating-metrics) in world units,
                and per tracked point the image-space error (px); per-frame residual series
                (the layout is documented in docs/compare.md)
  compare.mp4   the footage with tracked (green), fitted (magenta) and simulated (orange) points,
                the simulated pedestrian's segment outlines and the vehicle's front profile, legend
  compare.png   measured vs simulated curves with residuals, events marked
  compare.mcap  Foxglove: video, measured and simulated image annotations (same timestamps as the
                image), FrameTransform world->camera and CameraCalibration with K and P in
                Foxglove's pixel origin like the annotations (the 3-D scene projects onto them;
                vidrecon.mcapio.CameraChannels), the reference points, the simulated bodies in 3-D,
                measured-vs-simulated series

Clock: video time t_v = simulation (motion-table) time + offset_s. Projection: world points through
the calibrated camera including its lens model (cv2.projectPoints, OpenCV pixel convention: origin
at the centre of the top-left pixel). Simulated markers on the vehicle side are put on their
tracked point's plane (the simulated vehicle's sites sit on its centreline, y = y_offset_m).
"""
from __future__ import annotations

from pathlib import Path

from vidrecon.case import load_case
from vidrecon.commands import stage_command
from vidrecon.compare.draw import write_plot, write_video_overlay
from vidrecon.compare.mcap import write_mcap
from vidrecon.compare.metrics import Comparison
from vidrecon.config import stage_config
from vidrecon.errors import VidreconError
from vidrecon.outputs import provenance, read_json, sha256_file, write_json_atomic
from vidrecon.rundir import RunDir
from vidrecon.video import open_case_video


# ----------------------------------------------------------------------------------------------
# stage entry


def build(conf, case_path, out_dir, video=None):
    """Load the run's outputs and align the clocks: (case, video, Comparison, inputs for provenance, conf)."""
    case = load_case(case_path)
    conf = conf or stage_config("compare", case.config)
    rd = RunDir(out_dir)
    if not rd.sim.exists():
        raise VidreconError(f"{rd.sim}: not found (run `vidrecon simulate CASE --out {rd.root}` first)")
    sim = rd.read_sim()
    calib = rd.read_calibration()
    cam = rd.camera()
    tracks = rd.read_tracks()
    motion = rd.read_motion() if rd.motion.exists() else None
    video = video or open_case_video(case)
    cmp = Comparison(
        case,
        cam,
        calib,
        tracks,
        motion,
        sim,
        rd.sim,
        video.clock,
        conf,
        sha256_file(rd.vehicle_motion) if rd.vehicle_motion.exists() else None,
    )
    inputs = {"case": case.path, "video": case.video, "calibration": rd.calibration, "tracks": rd.tracks, "sim": rd.sim}
    if motion:
        inputs["motion"] = rd.motion
    return case, video, cmp, inputs, conf, rd


def main(conf: dict | None, case_path, out_dir, video=None) -> Path:
    """Write compare.json (and compare.mp4, compare.png, compare.mcap as configured) into out_dir;
    returns the path of compare.json."""
    case, video, cmp, inputs, conf, rd = build(conf, case_path, out_dir, video)
    cmp.traj.precompute(cmp.sim_t(video.times_s))
    truth = case.path.parent / "truth.json"
    if truth.is_file():
        inputs["sample_truth"] = truth
    prov = provenance(inputs)
    doc = cmp.document(prov)
    doc["comparable"] = comparability(truth, doc["extrapolation"])
    outputs = {}
    if conf["plot"]:
        p = write_plot(
            doc,
            rd.compare_png,
            f"{case.path.parent.name}: measured vs simulated "
            f"(clock {cmp.clock['method']}, offset {1000 * cmp.offset:+.2f} ms)",
        )
        if p:
            outputs["plot"] = rd.compare_png.name
    if conf["video"]:
        _, colour = write_video_overlay(cmp, video, rd.compare_mp4, conf, prov)
        outputs["video"] = rd.compare_mp4.name
        outputs["video_colour"] = colour
    if conf["mcap"]:
        write_mcap(cmp, video, rd.compare_mcap, doc, prov, conf)
        outputs["mcap"] = rd.compare_mcap.name
    doc["outputs"] = outputs
    return write_json_atomic(rd.compare, doc)


KINEMATIC_FIGURE = ("the video's pedestrian is samples/generate.py's kinematic figure (hip pushed to the vehicle "
                    "speed in 50 ms, upper body wrapped 75 deg in 250 ms), not a physical body: the forehead "
                    "comparison says nothing about the simulation")


def comparability(truth_path: Path, extrap: dict) -> dict:
    """Whether the video's pedestrian can be compared with the simulated one: not when it has no
    physical body behind it (a synthetic sample's kinematic figure: a truth.json of samples/generate.py
    beside the case, kind "staged", no --head-path) or when most of the compared time lies after the
    measured vehicle motion (extrapolated)."""
    reasons = []
    if truth_path.is_file():
        try:
            t = read_json(truth_path)
        except VidreconError:  # an unreadable truth.json: not a sample's, say nothing
            t = {}
        if t.get("kind") == "staged" and not (t.get("spec") or {}).get("head_path"):
            reasons.append(KINEMATIC_FIGURE)
    f = extrap.get("compared_extrapolated_fraction")
    if f is not None and f > 0.5:
        reasons.append(f"{100 * f:.0f} % of the compared time lies after the measured vehicle motion: the simulated "
                       "vehicle is extrapolated there")
    return {"pedestrian": not reasons, "reasons": reasons,
            "definition": "false when the video's pedestrian has no physical body behind it (synthetic sample's "
                          "kinematic figure) or > 50 % of the compared time is after the measured vehicle motion"}


def format_summary(doc: dict) -> str:
    s = doc.get("summary") or {}
    c = doc["clock"]
    lines = [
        f"clock: {c['method']}, offset {1000 * c['offset_s']:+.2f} ms"
        + (f" (sigma {1000 * c['sigma_s']:.2f} ms)" if c.get("sigma_s") else "")
        + (
            f"; first contact - impact frame {1000 * c['first_contact_minus_impact_s']:+.2f} "
            f"+- {1000 * c['first_contact_minus_impact_sigma_s']:.2f} ms"
            if "first_contact_minus_impact_s" in c
            else ""
        )
        + (
            f"; best-fit forehead offset {1000 * c['fitted_offset_s']:+.1f} ms"
            + (
                " (edge of the search range: no clear minimum)"
                if c.get("fitted_note")
                else f" +- {1000 * c['fitted_offset_sigma_s']:.1f} ms"
                if c.get("fitted_offset_sigma_s")
                else ""
            )
            if c.get("fitted_offset_s") is not None
            else ""
        )
    ]
    if s:
        lines.append(
            f"forehead: RMSE {s['forehead_rmse_m']:.3f} m "
            f"(X {s['forehead_x_rmse_m']:.3f}, Z {s['forehead_z_rmse_m']:.3f} m; "
            f"X bias {s['forehead_x_bias_m']:+.3f} m), {s['forehead_rmse_px']:.1f} px RMSE in the image; "
            f"ISO/TS 18571 X {_f(s['forehead_x_iso18571'])}, Z {_f(s['forehead_z_iso18571'])}"
        )
    q = doc["quantities"]
    for n in ("vehicle_x", "vehicle_z", "vehicle_pitch"):
        if n in q and q[n].get("n"):
            sc, u = (1000, "mm") if q[n]["unit"] == "m" else (1, q[n]["unit"])
            lines.append(f"{n}: RMSE {q[n]['rmse'] * sc:.2f} {u}, ISO {_f(q[n]['iso18571'].get('overall'))}")
    ex = doc["extrapolation"]
    if ex.get("compared_extrapolated_fraction") is not None:
        lines.append(
            "compared time extrapolated beyond the measured vehicle motion: "
            f"{100 * ex['compared_extrapolated_fraction']:.0f} %"
            + (
                f" (simulation overall {100 * ex['simulation_extrapolated_fraction']:.0f} %)"
                if ex.get("simulation_extrapolated_fraction") is not None
                else ""
            )
        )
    for r in (doc.get("comparable") or {}).get("reasons", []):
        lines.append(f"not comparable: {r}")
    for w in doc.get("warnings", []):
        lines.append(f"warning: {w}")
    return "\n".join(lines)


def _f(x):
    return "n/a" if x is None else f"{x:.3f}"


def register(sub):
    stage_command(
        sub,
        "compare",
        main,
        lambda path, args: f"{format_summary(read_json(path))}\n-> {path}",
    )
