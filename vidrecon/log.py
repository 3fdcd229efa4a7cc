"""Stage `log`: everything of a run in one MCAP file for Foxglove (written with foxglove-sdk).

Topics (log time = video time, ns from the first frame, so the file is deterministic):
  /camera/image            foxglove.CompressedImage (JPEG) per frame of the tracked window plus
                           images_margin_s each side (as overlay.mp4; images = "all": every
                           frame), in colour when the source is; the other topics cover every frame
  /camera/calibration      foxglove.CameraCalibration (intrinsics, distortion; K and P in Foxglove's
                           pixel origin, like the annotations: vidrecon.mcapio.CameraChannels)
  /tf                      foxglove.FrameTransform world -> camera
  /camera/annotations/reference  each reference point where the calibration projects it (filled),
                           its pick (hollow) and its name
  /camera/annotations      foxglove.ImageAnnotations: tracked points (green), the fitted
                           reference-point motion reprojected into the image (magenta), names
  /tracks/<name>           JSON per frame: t_s, frame, u_px, v_px, x_m, y_m, z_m, quality
  /tracks/<name>/lost      JSON per frame without a position: t_s, frame, reason (tracks_lost.csv); the
                           image annotations mark the point in red with the reason where it was last seen
  /motion/fit              JSON per frame: measured and fitted x_m, z_m, pitch_deg and the
                           fitted speed, for a Foxglove Plot panel (measured vs fit)
  /world/points            foxglove.SceneUpdate: reference points and tracked points in 3-D
JSON topics use named schemas (vidrecon.TrackSample, vidrecon.MotionFit).
Metadata records "vidrecon" provenance (tool version, input hashes) and the motion summary.
Foxglove image coordinates have their origin at the top-left corner of the top-left pixel,
i.e. OpenCV px + 0.5 (vidrecon.mcapio.foxglove_px); annotations and the calibration both use it.
"""
from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from vidrecon import mcapio
from vidrecon.camera import Camera
from vidrecon.case import load_case
from vidrecon.colour import display_frames
from vidrecon.commands import stage_command
from vidrecon.config import stage_config
from vidrecon.curves import CurveFunction
from vidrecon.errors import VidreconError
from vidrecon.outputs import atomic_path, provenance
from vidrecon.rundir import RunDir
from vidrecon.speedpoint import speed_label
from vidrecon.tracker import last_seen
from vidrecon.video import frame_window, open_case_video

GREEN = (0.1, 0.9, 0.2, 1.0)
MAGENTA = (1.0, 0.1, 0.9, 1.0)
YELLOW = (1.0, 0.85, 0.1, 1.0)
RED = (1.0, 0.2, 0.2, 1.0)


def _ts(t):
    # lazy import: foxglove-sdk only when an MCAP file is written
    from foxglove.messages import Timestamp

    ns = int(round(t * 1e9))
    return Timestamp(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)


def main(conf: dict | None, case_path, out_dir, video=None) -> Path:
    """Write out_dir/run.mcap from the case, video and the earlier stages' outputs."""
    # lazy import: foxglove-sdk only when an MCAP file is written
    import foxglove
    from foxglove.channels import (
        CompressedImageChannel, ImageAnnotationsChannel, SceneUpdateChannel,
    )
    from foxglove.messages import (
        Color, CompressedImage, ImageAnnotations, Point2, PointsAnnotation,
        PointsAnnotationType, Pose, Quaternion, SceneEntity, SceneUpdate, SpherePrimitive, TextAnnotation, Vector3,
    )
    case = load_case(case_path)
    conf = conf or stage_config("log", case.config)
    out_dir = Path(out_dir)
    rd = RunDir(out_dir)
    calib = rd.read_calibration()
    cam = Camera.from_dict(calib["camera"])
    tracks = rd.read_tracks()
    lost = rd.read_tracks_lost()
    gone = last_seen(tracks, lost)
    motion_path = rd.motion
    motion = rd.read_motion() if motion_path.exists() else None
    video = video or open_case_video(case)
    inputs = {"case": case.path, "video": case.video, "calibration": rd.calibration, "tracks": rd.tracks}
    if rd.tracks_lost.exists():
        inputs["tracks_lost"] = rd.tracks_lost
    if motion:
        inputs["motion"] = motion_path
    prov = provenance(inputs)

    def col(c):
        return Color(r=c[0], g=c[1], b=c[2], a=c[3])

    # fitted reference-point positions (world) per frame, reprojected for the overlay
    fit_px = {}
    fits = {}
    if motion and case.vehicle:
        ref = motion["reference_point"]
        for k in ("x", "z", "pitch"):
            if k in motion["curves"]:
                c = motion["curves"][k]
                fits[k] = CurveFunction(c)  # any fitted model (polynomial, spline, braking, ...)
        plane = case.track_point(ref).plane
        d = tracks[ref]
        y_plane = np.median(d["y"])
        ts = video.times_s
        W = np.column_stack([fits["x"](ts), np.full(len(ts), y_plane), fits["z"](ts)])
        if abs(plane[1]) < 0.9:  # not a y = const plane: put the fit back on the plane along y
            W[:, 1] = (
                (plane[3] - plane[0] * W[:, 0] - plane[2] * W[:, 2]) / plane[1] if abs(plane[1]) > 1e-9 else y_plane
            )
        fit_px = {i: p for i, p in enumerate(cam.project(W))}

    ctx = foxglove.Context()
    out = rd.run_mcap
    with atomic_path(out) as tmp:
        tmp.unlink()
        with foxglove.open_mcap(str(tmp), allow_overwrite=True, context=ctx) as writer:
            ch_img = CompressedImageChannel("/camera/image", context=ctx)
            cams = mcapio.CameraChannels(ctx, cam, video.size, calib["reference_points"])
            ch_ann = ImageAnnotationsChannel("/camera/annotations", context=ctx)
            ch_scene = SceneUpdateChannel("/world/points", context=ctx)
            N = mcapio.NUM
            track_props = {"t_s": N, "frame": mcapio.INT, "u_px": N, "v_px": N, "x_m": N, "y_m": N, "z_m": N,
                           "quality": N}
            ch_tr = {n: mcapio.json_channel(f"/tracks/{n}", "TrackSample", track_props, ctx,
                                            "a tracked point: OpenCV px and world m on its plane")
                     for n in tracks}
            ch_lost = {n: mcapio.json_channel(f"/tracks/{n}/lost", "TrackLost",
                                              {"t_s": N, "frame": mcapio.INT, "reason": mcapio.STR}, ctx,
                                              "a frame without a position for the point, and why (tracks_lost.csv)")
                       for n in lost}
            ch_fit = mcapio.json_channel("/motion/fit", "MotionFit", {"t_s": N, "frame": mcapio.INT, "x_m": N, "z_m": N,
                                                                      "x_fit_m": N, "z_fit_m": N, "speed_fit_mps": N,
                                                                      "pitch_fit_deg": N}, ctx,
                                         "reference point measured vs fitted") if fits else None
            rows_by_frame = {}
            for n, d in tracks.items():
                for j, f in enumerate(d["frame"]):
                    rows_by_frame.setdefault(int(f), []).append((n, j))
            refs_world = [(r["name"], r["world"]) for r in calib["reference_points"]]
            quality = int(conf["jpeg_quality"])
            if conf["images"] not in ("window", "all"):
                raise VidreconError(f"config.log.images: {conf['images']!r}; must be window or all")
            lo, hi = 0, len(video) - 1
            if conf["images"] == "window":
                tracked = np.unique(np.concatenate([np.asarray(d["frame"], int) for d in tracks.values()]
                                                   or [np.zeros(0, int)]))
                lo, hi = frame_window(video.times_s, tracked, float(conf["images_margin_s"]))
            images = display_frames(video, lo, hi + 1)
            for i in range(len(video)):
                t = float(video.times_s[i])
                ns = int(round(t * 1e9))
                stamp = _ts(t)
                if lo <= i <= hi:
                    _, img = next(images)
                    ok, jpg = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, quality])
                    ch_img.log(CompressedImage(timestamp=stamp, frame_id="camera", data=jpg.tobytes(),
                                               format="jpeg"), log_time=ns)
                cams.log(stamp, ns)
                pts, texts, spheres = [], [], []
                for n, j in rows_by_frame.get(i, []):
                    d = tracks[n]
                    u, v = mcapio.foxglove_px([d["u"][j], d["v"][j]])
                    pts.append(Point2(x=u, y=v))
                    texts.append(TextAnnotation(timestamp=stamp, position=Point2(x=u + 8, y=v - 8), text=n,
                                                font_size=14.0,
                                                text_color=col(GREEN), background_color=Color(r=0, g=0, b=0, a=0.5)))
                    ch_tr[n].log({"t_s": t, "frame": i, "u_px": d["u"][j], "v_px": d["v"][j], "x_m": d["x"][j],
                                  "y_m": d["y"][j],
                                  "z_m": d["z"][j], "quality": d["quality"][j]}, log_time=ns)
                    spheres.append(SpherePrimitive(pose=Pose(position=Vector3(x=d["x"][j], y=d["y"][j], z=d["z"][j]),
                                                             orientation=Quaternion(x=0, y=0, z=0, w=1)),
                                                   size=Vector3(x=0.04, y=0.04, z=0.04), color=col(GREEN)))
                for n, u, v, why in gone.get(i, []):
                    ch_lost[n].log({"t_s": t, "frame": i, "reason": why}, log_time=ns)
                    if u is not None:
                        fu, fv = mcapio.foxglove_px([u, v])
                        texts.append(TextAnnotation(timestamp=stamp, position=Point2(x=fu + 8, y=fv + 14),
                                                    text=f"{n} lost: {why}", font_size=12.0, text_color=col(RED),
                                                    background_color=Color(r=0, g=0, b=0, a=0.5)))
                points = [PointsAnnotation(timestamp=stamp, type=PointsAnnotationType.Points, points=pts,
                                           outline_color=col(GREEN), fill_color=col(GREEN), thickness=6.0)]
                if i in fit_px:
                    p = mcapio.foxglove_px(fit_px[i])
                    points.append(PointsAnnotation(timestamp=stamp, type=PointsAnnotationType.Points,
                                                   points=[Point2(x=p[0], y=p[1])],
                                                   outline_color=col(MAGENTA),
                                                   fill_color=col(MAGENTA), thickness=4.0))
                ch_ann.log(ImageAnnotations(points=points, texts=texts), log_time=ns)
                for n, w in refs_world:
                    spheres.append(SpherePrimitive(pose=Pose(position=Vector3(x=w[0], y=w[1], z=w[2]),
                                                             orientation=Quaternion(x=0, y=0, z=0, w=1)),
                                                   size=Vector3(x=0.05, y=0.05, z=0.05), color=col(YELLOW)))
                ch_scene.log(SceneUpdate(entities=[SceneEntity(timestamp=stamp, frame_id="world", id="points",
                                                               spheres=spheres)]),
                             log_time=ns)
                if ch_fit is not None:
                    rec = {"t_s": t, "frame": i}
                    ref = motion["reference_point"]
                    d = tracks[ref]
                    j = np.searchsorted(d["frame"], i)
                    if j < len(d["frame"]) and d["frame"][j] == i:
                        rec["x_m"], rec["z_m"] = d["x"][j], d["z"][j]
                    rec["x_fit_m"] = float(fits["x"](t))
                    rec["z_fit_m"] = float(fits["z"](t))
                    rec["speed_fit_mps"] = float(fits["x"].deriv()(t))
                    if "pitch" in fits:
                        rec["pitch_fit_deg"] = float(fits["pitch"](t))
                    ch_fit.log(rec, log_time=ns)
            meta = {"settings": json.dumps(conf, sort_keys=True)}
            if motion:
                meta.update({"speed_mps": f"{motion['speed_mps']:.6f}",
                             "speed_ci95_mps": json.dumps(motion["speed_ci95_mps"]),
                             "speed_t_s": f"{motion['speed_t_s']:.6f}", "speed_at": speed_label(motion)})
                if motion.get("speed_at") == "impact":
                    meta.update({"speed_at_impact_mps": f"{motion['speed_at_impact_mps']:.6f}",
                                 "t_impact_s": f"{motion['t_impact_s']:.6f}"})
            mcapio.write_provenance(writer, prov, meta)
    return out


def register(sub):
    stage_command(sub, "log", main, lambda path, args: f"wrote {path}")
