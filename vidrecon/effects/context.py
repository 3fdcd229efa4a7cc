"""What the effects read: the case, the calibration, the tracks and the video of one run folder."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from vidrecon.camera import Camera
from vidrecon.case import load_case
from vidrecon.config import stage_config
from vidrecon.errors import VidreconError
from vidrecon.rundir import RunDir
from vidrecon.speedpoint import speed_point, target_kinds
from vidrecon.tracker import track_points
from vidrecon.video import open_case_video


class Context:
    """Inputs of a diagnosis (run folder `out_dir` after calibrate and track)."""

    def __init__(self, conf, case_path, out_dir, video=None):
        self.conf = conf
        self.case = load_case(case_path)
        self.case_doc = json.loads(Path(self.case.path).read_text())
        self.out_dir = Path(out_dir)
        self.rd = RunDir(out_dir)
        self.calib = self.rd.read_calibration()
        self.cam = Camera.from_dict(self.calib["camera"])
        self.tracks = self.rd.read_tracks()
        self.kinds = target_kinds(self.out_dir, self.case)
        self._video = video
        self.size = tuple(self.calib.get("image_size_px") or (self.cam.width, self.cam.height))
        self.cache = {}
        self.motion_conf = stage_config("motion", self.case.config)
        fr = np.concatenate([d["frame"] for d in self.tracks.values()]) if self.tracks else np.zeros(1)
        if len(np.unique(fr)) < 2:
            raise VidreconError("tracks.csv: fewer than two tracked frames: nothing to diagnose")
        # the frame times: the video's clock (a re-timed one when diagnose passes it), not tracks.csv's t
        self.clock = self.video.clock
        for d in self.tracks.values():
            d["t"] = self.clock.times(d["frame"])
        self.dt_frame = self.clock.frame_interval_s  # nominal frame interval (s)
        self.fps_used = self.clock.rate_hz

    @property
    def video(self):
        if self._video is None:
            self._video = open_case_video(self.case)
        return self._video

    @property
    def vehicle_ref(self) -> str | None:
        """The point whose speed the run reports (vehicle reference, else the speed point)."""
        if self.case.vehicle:
            ref = self.case.vehicle["reference"]
            return ref if ref in self.tracks else None
        try:
            return speed_point(self.case, self.tracks, self.motion_conf)
        except VidreconError:
            return None

    def world(self, name, cam=None):
        d = self.tracks[name]
        return (cam or self.cam).backproject_to_plane(
            np.column_stack([d["u"], d["v"]]), self.case.track_point(name).plane
        )

    def static_tracks(self) -> dict:
        """Static points followed through the clip: the reference points (tracked here from their
        calibration pick) and the case's `body: static` track points. {name: track dict}."""
        if "static" in self.cache:
            return self.cache["static"]
        out = {
            f"track:{tp.name}": self.tracks[tp.name]
            for tp in self.case.track
            if tp.body == "static" and tp.name in self.tracks and len(self.tracks[tp.name]["frame"]) >= 3
        }
        pts = reference_points_to_track(self.case, self.calib)
        if pts and self.conf["track_reference_points"]:
            # in whole frames, also for a clip tracked per field: a static point gains nothing from the
            # fields' times, and a field has half the rows (its v would alternate with the field);
            # frame k's rows then stand at its first field's sample (and time)
            res = track_reference_points(self.video.frame_video, pts, reference_track_conf(self.case))
            if "error" in res:
                self.cache["static_warning"] = f"tracking the reference points failed: {res['error']}"
            spf = self.clock.samples_per_frame
            for name, (fr, u, v) in res.get("tracks", {}).items():
                if len(fr) >= 3:
                    out[name] = {"frame": fr * spf, "t": self.clock.times(fr * spf), "u": u, "v": v,
                                 "target": res.get("kinds", {}).get(name)}
        self.cache["static"] = out
        return out


# --------------------------------------------------------------------------------------------
# the reference points followed through the clip (static points of the diagnosis)
# --------------------------------------------------------------------------------------------
def reference_points_to_track(case, calib) -> list:
    """The calibration's used reference points as track_points inputs, from their pick frames."""
    frame_of = {r.name: r.frame for r in case.reference_points}
    return [
        {
            "name": f"ref:{r['name']}",
            "frame": int(frame_of.get(r["name"], 0)),
            "px": np.asarray(r["px_used"], float),
            "target": "auto",
            "radius": None,
        }
        for r in calib.get("reference_points", [])
        if r.get("used", True)
    ]


def reference_track_conf(case) -> dict:
    """Tracking settings for the reference points: the case's, one run, no progress lines."""
    tconf = stage_config("track", case.config)
    tconf["progress"] = False
    tconf["repeats"] = 1
    return tconf


def track_reference_points(video, pts, tconf) -> dict:
    """{"tracks": {name: (frames, u, v) arrays}, "kinds": {name: target kind}} of the reference points
    followed through `video` (vidrecon.tracker.track_points; kind "texture": the pick's patch is
    followed, so the track keeps the pick's offset from the point), or {"error": why} when tracking
    them fails."""
    try:
        res = track_points(video.frames, pts, tconf)
    except (VidreconError, ValueError) as e:
        return {"error": str(e)}
    out, kinds = {}, {}
    for p in pts:
        samples, kinds[p["name"]] = res.get(p["name"], ([], None))
        out[p["name"]] = (
            np.array([s.frame for s in samples], dtype=int),
            np.array([s.u for s in samples], float),
            np.array([s.v for s in samples], float),
        )
    return {"tracks": out, "kinds": kinds}



# --------------------------------------------------------------------------------------------
# what the effects claimed so far change (each effect's apply(finding, state) fills it)
# --------------------------------------------------------------------------------------------
class State:
    """The corrections of the effects claimed so far, for the levels after them and the final run.

    Per level (`begin(ctx)` resets these; diagnose re-runs the level when `changed`):
      tracks       {name: track dict} of ctx, copied: apply corrects u, v, t in place
      static       the static points' tracks, copied (camera motion maps them too)
      edits        changes to the case file: "distortion", "fps", "reference_px" {name: px}
      recalibrate  calibrate must re-run on the edited case (else the calibration is kept)
      changed      the tracks or the case changed: the next level reads a re-run folder
      keep_flights the free bodies keep the flight fits that explained them
    Over the whole diagnosis:
      video        the clip with the clock of the re-runs (diagnosed fps, re-timed)
      flight_alt   {free body: the flight alternative that explains it ("time", "rolling", "depth")}
      static_after RMS (px) of the static points after the image-level corrections, or None
      motion       motion-config changes for the final run (e.g. {"braking": True})
      after        {(level, key): residual after} an effect measured itself (e.g. the braking fit's)
      run_motion   the run's own motion.json ({} if none): what the motion stage applied on its own
    """

    def __init__(self, video, run_motion=None):
        self.video = video
        self.run_motion = run_motion or {}
        self.flight_alt, self.static_after, self.motion, self.after = {}, None, {}, {}
        self.ctx = None

    def begin(self, ctx):
        self.ctx = ctx
        self.tracks = {k: dict(v) for k, v in ctx.tracks.items()}
        self._static = None
        self.edits, self.recalibrate, self.changed, self.keep_flights = {}, False, False, False

    @property
    def static(self) -> dict:
        if self._static is None:
            self._static = {k: dict(v) for k, v in self.ctx.static_tracks().items()}
        return self._static

    @property
    def static_touched(self) -> bool:
        return self._static is not None
