"""The test bed's variants: one row per undeclared effect (and clean controls), as data.

`VARIANTS[name].effect` is the effect module (vidrecon/effects/<effect>.py) diagnose should name,
None for a clean render ("unexplained" only where the form is outside the effect library);
`kind` is staged (high frame rate, side view, intrinsics known; speed limit 0.3 %) or cctv
(25-30 fps; speed limit 1 %). Everything else is how the render departs from what its case.json
declares. Seeds vary the sensor noise, the picks and the positions of random events (drops).
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class Variant:
    kind: str  # "staged" | "cctv" | "side30" (a side view at a low frame rate, CCTV limits)
    effect: str | None  # the effect diagnose should claim; None: nothing
    note: str = ""
    fps: float = 250.0  # true capture rate (frames/s)
    frames: int = 60  # recorded frames
    impact_frame: int = 20
    speed_mps: float = 8.4
    ball: bool = True  # a ball knocked off at impact, then in ballistic flight
    ball_velocity_mps: tuple = (-1.5, 3.0)  # (x, z) relative to the vehicle at release
    g_mps2: float = 9.81
    # lens: None (ideal) or {"model": "brown", "k1", "k2", "p1", "p2", "k3"} | {"model": "division", "k"}
    # | {"model": "equidistant"} (fisheye r_d = f * theta); the case always declares an ideal lens
    lens: dict | None = None
    readout: str | None = None  # rolling shutter: "top_down" | "bottom_up"; None: global shutter
    line_time_s: float = 0.0  # rolling shutter: time between consecutive rows (s), > 0
    drop_runs: tuple = ()  # runs of consecutive dropped source frames, e.g. (2,) = one run of 2
    drop_next_to_dup: bool = False  # a drop immediately followed by a duplicated frame
    jitter_frac: float = 0.0  # capture times jittered uniformly by +- this fraction of the period
    declared_fps: float | None = None  # the case's "fps"; None: omitted (cctv: the container's timestamps)
    container_fps: float | None = None  # the container's nominal rate when it differs from fps
    camera_velocity_mps: tuple = (0.0, 0.0, 0.0)  # camera translation (world m/s)
    brake: dict | None = None  # {"onset_after_impact_s", "decel_mps2"}
    scale_bar: bool = False  # calibration by a 2-point scale bar, no intrinsics: a nominal focal length
    codec: str = "h264"  # "h264" | "mjpeg"
    crf: int | None = None  # x264 crf (default staged 18, cctv 23)
    extra: dict = field(default_factory=dict)


STAGED_LENS = dict(kind="staged", frames=50, impact_frame=20)
# a free flight whose apex is well inside the clip (rolling_shutter_bottom_up_apex and its clean twin)
APEX_SCENE = dict(fps=100.0, frames=100, impact_frame=12, speed_mps=4.5, ball_velocity_mps=(-1.5, 5.0))

VARIANTS: dict[str, Variant] = {
    "clean": Variant("staged", None, "nothing undeclared (staged side view, ball, static points)"),
    "clean_cctv": Variant("cctv", None, "nothing undeclared (CCTV oblique view, hub tracked)", fps=25.0, frames=40,
                          speed_mps=13.9, ball=False),
    "k2_only_lens": Variant(**STAGED_LENS, effect="lens_distortion", note="Brown k1 = 0, k2 = -0.30; case: ideal",
                            lens={"model": "brown", "k2": -0.30}),
    "k1k2p1_lens": Variant(**STAGED_LENS, effect="lens_distortion",
                           note="Brown k1 = -0.12, k2 = 0.05, p1 = 0.003; case: ideal",
                           lens={"model": "brown", "k1": -0.12, "k2": 0.05, "p1": 0.003}),
    "fisheye_lens": Variant(**STAGED_LENS, effect="lens_distortion", note="equidistant fisheye r = f theta",
                            lens={"model": "equidistant"}),
    "division_lens": Variant(**STAGED_LENS, effect="lens_distortion",
                             note="division model x_u = x_d / (1 + k r_d^2), k = -0.2 (barrel)",
                             lens={"model": "division", "k": -0.2}),
    "drops2": Variant("cctv", "frame_timing", "two consecutive source frames missing", fps=25.0, frames=40,
                      speed_mps=13.9, ball=False, drop_runs=(2,)),
    "drops3": Variant("cctv", "frame_timing", "three consecutive source frames missing", fps=25.0, frames=40,
                      speed_mps=13.9, ball=False, drop_runs=(3,)),
    "drops4": Variant("cctv", "frame_timing", "four consecutive source frames missing", fps=25.0, frames=40,
                      speed_mps=13.9, ball=False, drop_runs=(4,)),
    "drops5": Variant("cctv", "frame_timing", "five consecutive source frames missing", fps=25.0, frames=40,
                      speed_mps=13.9, ball=False, drop_runs=(5,)),
    "drop_next_to_dup": Variant("cctv", "frame_timing", "a dropped frame immediately followed by a duplicate",
                                fps=25.0, frames=40, speed_mps=13.9, ball=False, drop_next_to_dup=True),
    "jitter20": Variant("cctv", "frame_timing", "capture times jittered +-20 % of the period; the container's "
                        "timestamps are the true times (VFR); the case declares fps 30", fps=30.0, frames=45,
                        speed_mps=13.9, ball=False, jitter_frac=0.2, declared_fps=30.0),
    "translating_camera": Variant("staged", "camera_motion", "the camera translates at 0.25 m/s along X",
                                  frames=80, camera_velocity_mps=(0.25, 0.0, 0.0)),
    "rolling_shutter_bottom_up": Variant("staged", "rolling_shutter", "rows read bottom to top, 24 us per row "
                                         "(8.6 ms per frame at 100 fps); ball thrown up at 5 m/s", fps=100.0,
                                         frames=60, impact_frame=12, ball_velocity_mps=(-1.5, 5.0),
                                         readout="bottom_up", line_time_s=2.4e-5),
    # the same throw and read-out filmed for 1 s: the apex (frame 62) and 37 frames of descent in view, as a
    # real ball toss shows them; the vehicle at 4.5 m/s keeps the ball and the markers in the image
    "rolling_shutter_bottom_up_apex": Variant("staged", "rolling_shutter", "rows read bottom to top, 24 us per "
                                              "row; ball thrown up at 5 m/s, apex at frame 62 of 100; vehicle "
                                              "4.5 m/s", **APEX_SCENE, readout="bottom_up", line_time_s=2.4e-5),
    "wrong_fps_nominal_focal": Variant("side30", "frame_timing", "30 fps container, the case says 25; scale bar, "
                                       "no intrinsics (focal_nominal); ball tossed in the vehicle's plane",
                                       fps=30.0, frames=45, impact_frame=12, speed_mps=3.0,
                                       ball_velocity_mps=(0.3, 4.5), declared_fps=25.0, scale_bar=True),
    "braking": Variant("staged", "vehicle_braking", "braking 10 ms after impact at 7 m/s^2", frames=80,
                       brake={"onset_after_impact_s": 0.01, "decel_mps2": 7.0}),
    "out_of_plane": Variant("staged", "out_of_plane", "the ball moves towards the camera at 2 m/s after release; "
                            "declared in its plane", frames=70, extra={"ball_vy_mps": -2.0}),
    "vehicle_surge": Variant("staged", "unexplained", "the vehicle surges fore-aft 3 mm at 8 Hz (no effect models it)",
                             frames=80, extra={"surge_m": 0.003, "surge_hz": 8.0}),
    "clean_mjpeg": Variant("staged", None, "nothing undeclared, MJPEG codec", codec="mjpeg"),
    "clean_apex": Variant("staged", None, "nothing undeclared: rolling_shutter_bottom_up_apex's scene with a global "
                          "shutter", **APEX_SCENE),
}
