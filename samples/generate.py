"""Render sample cases with exact ground truth.

    python samples/generate.py staged --out samples/staged [--seed 0] [--frames 160] [--k1 -0.2]
        [--brake-after-impact-s 0.01] [--container-fps 30] [--impact-frame 37] [--extra-refs] [--auto-distortion]
        [--debris] [--crf 16] [--tune grain] [--codec mp4v] [--noise 2] [--occluder 1.3,-3,0.35,2.0]
        [--occluder-target 1.0,0.025] [--track-static]
    python samples/generate.py cctv --out samples/cctv [--seed 0] [--drop 12,20] [--dup 7]
        [--interlace top|bottom] [--exposure-step 20,1.4,-10]

Each writes video.mp4 (H.264, grey), case.json (what a user would know: reference points with
surveyed world coordinates, picks with human-sized noise ~0.5 px, camera intrinsics for the
staged case), and truth.json (per-frame world and pixel positions of every point, visibility,
vehicle X/Z/pitch, speeds). Deterministic: the same arguments give the same bytes.

World frame: X along vehicle travel, Z up, Y lateral (right-handed), metres, seconds.
Staged: side-view camera at Y = -9 m looking along +Y; vehicle near side in plane y = -0.85.
"""
from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from samples.render import (  # noqa: E402
    Checker2, Disc, Layer, Polygon, Quadrant, Smooth, covered, rect, render_layer, render_layer_fine, render_rolling,
    segment,
)
from vidrecon.camera import Camera  # noqa: E402
from vidrecon.outputs import dumps_json, write_bytes_atomic  # noqa: E402
from vidrecon.video import write_video  # noqa: E402

EX, EY, EZ = np.eye(3)


# ---------------------------------------------------------------------------------------------
# Staged side-view crash test
# ---------------------------------------------------------------------------------------------
@dataclass
class StagedSpec:
    seed: int = 0
    frames: int = 160
    fps: float = 250.0
    width: int = 1280
    height: int = 720
    f_px: float = 1100.0
    k1: float = 0.0
    k2: float = 0.0
    p1: float = 0.0  # tangential term (OpenCV p1)
    speed_mps: float = 8.4  # ~30 km/h as Shang 2020
    impact_frame: int = 37
    brake_after_impact_s: float | None = None  # braking onset relative to impact (s)
    decel_mps2: float = 7.0
    noise_sigma: float = 2.0
    pick_sigma_px: float = 0.5
    crf: int = 16
    container_fps: float | None = None  # write a wrong frame rate into the container
    ped_height_m: float = 1.75
    ped_mass_kg: float = 75.0
    camera_pos: tuple = (2.0, -9.0, 1.5)
    camera_target: tuple = (2.0, 0.0, 0.7)
    vehicle_y: float = -0.85
    ped_x: float = 2.5
    ped_y: float = -0.1
    # options added later; at their defaults the output is byte-identical to earlier versions
    extra_refs: bool = False  # more reference targets spread over the image (wall, left pole, near floor)
    case_distortion: str | None = "k1k2"  # calibration.distortion written into a distorted case; None: omitted

    # a loose part knocked off at impact and then in free flight (gravity check); off by default,
    # and at these defaults the output is byte-identical to earlier renders
    debris: bool = False
    debris_local: tuple = (0.0, 0.8)  # vehicle-local (a, b) of its centre while it rides on the vehicle (m)
    debris_velocity_mps: tuple = (-1.5, 3.0)  # (x, z) velocity relative to the vehicle at release (m/s)
    debris_release_frame: int | None = None  # None: the impact frame
    debris_y: float | None = None  # plane of its marker; None: vehicle_y - 0.12 (in front of the vehicle side)
    debris_radius_m: float = 0.06
    debris_spin_radps: float = 6.0
    gravity_mps2: float = 9.81
    # added later; at these defaults the output is byte-identical to earlier renders
    tune: str | None = None  # x264 tune, e.g. "grain": keeps the sensor noise that crf alone smooths away
    codec: str | None = None  # None: H.264 (x264, crf); "mp4v": MPEG-4 Part 2 as cv2.VideoWriter writes it (crf unused)
    occluder: tuple | None = None  # (x_m, y_m, width_m, height_m): a dark post standing in front of the vehicle
    track_static: bool = False  # also list the floor and pole targets as `body: static` track points
    # effects the case does not declare (issue 12); at these defaults the output is byte-identical
    rolling_shutter_s_per_row: float = 0.0  # row v of a frame is exposed at t + v * this (s); 0 = global shutter
    camera_motion: tuple | None = None  # (yaw_rate_radps, tilt_amp_rad, tilt_hz): the camera turns about its centre
    debris_vy_mps: float = 0.0  # depth (+Y, away from the camera) velocity of the debris after release (m/s)
    # twin experiment: the head follows this path (JSON {"t_s", "x_m", "z_m"[, "angle_rad"]}, frame times) instead
    # of the analytic wrap model, e.g. a MuJoCo run's forehead (bench/twin.py)
    head_path: str | None = None
    # (z_m, r_m): a static quadrant target of the vehicle markers' pattern on the occluder post (a look-alike, not
    # in the case; truth.json "lookalike")
    occluder_target: tuple | None = None


# spec fields left out of truth.json while at their default (keeps older samples byte-identical)
_QUIET_DEFAULTS = {"extra_refs": False, "case_distortion": "k1k2"}
_DEBRIS_DEFAULTS = {"debris": False, "debris_local": (0.0, 0.8), "debris_velocity_mps": (-1.5, 3.0),
                    "debris_release_frame": None, "debris_y": None, "debris_radius_m": 0.06, "debris_spin_radps": 6.0,
                    "gravity_mps2": 9.81}  # recorded in truth.json only when changed
_QUIET_DEFAULTS.update(_DEBRIS_DEFAULTS)


OCCLUDER_GREY = 60.0


# vehicle-local coordinates (a forward from the front bumper = 0, b up from the ground)
VEH_POLY = [(0.0, 0.22), (0.03, 0.5), (-0.05, 0.66), (-0.2, 0.76), (-1.15, 0.92), (-1.2, 0.98), (-3.8, 1.0),
            (-4.15, 0.95), (-4.2, 0.55), (-4.15, 0.22)]
VEH_GREY = 150.0
WHEELS = [(-0.85, 0.31), (-3.45, 0.31)]
MARKERS = {"P0": (-0.6, 0.55), "P1": (-1.5, 0.8), "P2": (-3.3, 0.82), "Q1": (-2.3, 0.42), "Q2": (-3.0, 0.6)}
MARKER_R = 0.05
PITCH_CENTRE = (-1.6, 0.5)  # local point the body pitches about (~CG)


def staged_vehicle_pose(spec: StagedSpec, t):
    """Vehicle pitch-centre world X, Z (m) and pitch (rad, about +Y, nose-down positive) at times t (s)."""
    t = np.asarray(t, float)
    t_imp = spec.impact_frame / spec.fps
    front0 = spec.ped_x - 0.13 - spec.speed_mps * t_imp  # front touches the pedestrian's front at impact
    x = front0 + PITCH_CENTRE[0] + spec.speed_mps * t
    z = PITCH_CENTRE[1] + 0.003 * np.sin(2 * np.pi * 2.0 * t + 0.4)
    pitch = np.radians(0.2) * np.sin(2 * np.pi * 1.3 * t + 0.3)
    if spec.brake_after_impact_s is not None:
        tb = t_imp + spec.brake_after_impact_s
        dt = np.clip(t - tb, 0, None)
        x = x - 0.5 * spec.decel_mps2 * dt**2
        pitch = pitch + np.radians(1.5) * (1 - np.exp(-dt / 0.08)) ** 2
        z = z - 0.02 * (1 - np.exp(-dt / 0.08)) ** 2
    return x, z, pitch


def vehicle_local_to_world(spec, t, ab, pose=None):
    """Vehicle-local (a, b) (m) -> world (3,) at time t (or at `pose` = (x, z, pitch) if given)."""
    x, z, th = staged_vehicle_pose(spec, t) if pose is None else pose
    da, db = ab[0] - PITCH_CENTRE[0], ab[1] - PITCH_CENTRE[1]
    # rotation about +Y by th: (a, b) -> (a cos + b sin, -a sin + b cos)
    return np.array([x + da * np.cos(th) + db * np.sin(th), spec.vehicle_y, z - da * np.sin(th) + db * np.cos(th)])


def vehicle_layer(spec, t, pose=None):
    x, z, th = staged_vehicle_pose(spec, t) if pose is None else pose
    ea = np.array([np.cos(th), 0, -np.sin(th)])
    eb = np.array([np.sin(th), 0, np.cos(th)])
    origin = np.array([x, spec.vehicle_y, z]) - PITCH_CENTRE[0] * ea - PITCH_CENTRE[1] * eb
    shapes = [Polygon(VEH_POLY, VEH_GREY)]
    for wa, wb in WHEELS:
        shapes += [Disc(wa, wb, 0.31, 35.0), Disc(wa, wb, 0.17, 120.0)]
    shapes += [Quadrant(a, b, MARKER_R, 0.0) for a, b in MARKERS.values()]
    return Layer("vehicle", origin, ea, eb, shapes)


def pedestrian_state(spec, t):
    """Pedestrian pivot (hip) world x, z, wrap angle psi (rad, upper body towards -X) at time t."""
    t_imp = spec.impact_frame / spec.fps
    tp = max(0.0, t - t_imp)
    tau = 0.05
    H = spec.ped_height_m
    px = spec.ped_x + spec.speed_mps * (tp - tau * (1 - np.exp(-tp / tau)))
    pz = 0.53 * H
    T = 0.25
    psi = np.radians(75.0) * (1 - np.cos(np.pi * min(tp / T, 1.0))) / 2
    return px, pz, psi


def head_offset(spec):
    H = spec.ped_height_m
    return H - 0.065 * H - 0.53 * H  # head centre above the pivot (m)


_HEAD_PATHS = {}


def _head_path(spec):
    if spec.head_path not in _HEAD_PATHS:
        d = json.loads(Path(spec.head_path).read_text())
        _HEAD_PATHS[spec.head_path] = {k: np.asarray(v, float) for k, v in d.items() if isinstance(v, list)}
    return _HEAD_PATHS[spec.head_path]


def _path_head(spec, t):
    d = _head_path(spec)
    ang = float(np.interp(t, d["t_s"], d["angle_rad"])) if "angle_rad" in d else 0.0
    return np.array([np.interp(t, d["t_s"], d["x_m"]), spec.ped_y, np.interp(t, d["t_s"], d["z_m"])]), ang


def pedestrian_layer(spec, t):
    if spec.head_path:  # twin experiment: a head (with its forehead target) and a neck/torso hanging below it
        c, ang = _path_head(spec, t)
        return Layer("pedestrian", c, EX.copy(), EZ.copy(), [
            segment((0, -0.1), (-0.02, -0.75), 0.3, 95.0), segment((0, -0.05), (0, -0.14), 0.1, 170.0),
            Disc(0.0, 0.0, 0.105, 175.0), Quadrant(0.0, 0.0, 0.04, ang)])
    px, pz, psi = pedestrian_state(spec, t)
    H = spec.ped_height_m
    origin = np.array([px, spec.ped_y, pz])
    rot = np.array([[np.cos(psi), -np.sin(psi)], [np.sin(psi), np.cos(psi)]])  # upper body leans to -X

    def P(a, b):
        return rot @ np.array([a, b])

    hh = head_offset(spec)
    sh = 0.82 * H - 0.53 * H
    shapes = [
        segment(P(0, 0), P(0, -0.53 * H), 0.24, 70.0),  # legs
        segment(P(0, 0), P(0, sh), 0.30, 95.0),  # torso
        segment(P(0, sh), P(0, hh - 0.08), 0.1, 170.0),  # neck
        segment(P(0.02, sh), P(0.05, sh - 0.55), 0.09, 110.0),  # arm
        Disc(*P(0, hh), 0.105, 175.0),  # head
        Quadrant(*P(0, hh), 0.04, psi),  # forehead target, rotates with the head
    ]
    return Layer("pedestrian", origin, EX.copy(), EZ.copy(), shapes)


def head_world(spec, t):
    """World centre of the head (forehead target) at time t."""
    if spec.head_path:
        return _path_head(spec, t)[0]
    ppx, ppz, psi = pedestrian_state(spec, t)
    hh = head_offset(spec)
    return np.array([ppx - hh * np.sin(psi), spec.ped_y, ppz + hh * np.cos(psi)])


def _exposed(cam, world_at, t, s_per_row):
    """Pixel where a moving point is seen in the frame at t: with a rolling shutter its row v is
    exposed at t + v * s_per_row (fixed point, 3 iterations); None for a global shutter."""
    if not s_per_row:
        return None
    p = cam.project(world_at(t))[0]
    for _ in range(3):
        p = cam.project(world_at(t + s_per_row * p[1]))[0]
    return p


def debris_state(spec, t):
    """Debris centre world (3,) and marker angle (rad) at time t: rides rigidly on the vehicle until
    release, then ballistic under gravity_mps2 with a constant spin."""
    tr = (spec.impact_frame if spec.debris_release_frame is None else spec.debris_release_frame) / spec.fps
    y = spec.vehicle_y - 0.12 if spec.debris_y is None else spec.debris_y
    if t <= tr:
        w = vehicle_local_to_world(spec, t, spec.debris_local)
        return np.array([w[0], y, w[2]]), -float(staged_vehicle_pose(spec, t)[2])
    h = 1e-6
    w0 = vehicle_local_to_world(spec, tr, spec.debris_local)
    v0 = (vehicle_local_to_world(spec, tr + h, spec.debris_local) - vehicle_local_to_world(spec, tr - h,
                                                                                           spec.debris_local)) / (2 * h)
    vx, vz = v0[0] + spec.debris_velocity_mps[0], v0[2] + spec.debris_velocity_mps[1]
    tau = t - tr
    a0 = -float(staged_vehicle_pose(spec, tr)[2])
    return (np.array([w0[0] + vx * tau, y + spec.debris_vy_mps * tau,
                      w0[2] + vz * tau - 0.5 * spec.gravity_mps2 * tau**2]),
            a0 + spec.debris_spin_radps * tau)


def debris_layer(spec, t):
    c, ang = debris_state(spec, t)
    return Layer("debris", c, EX.copy(), EZ.copy(), [Disc(0.0, 0.0, spec.debris_radius_m, 60.0),
                                                     Quadrant(0.0, 0.0, 0.7 * spec.debris_radius_m, ang)])


def staged_static_layers(spec):
    floor = Layer("floor", np.zeros(3), EX.copy(), EY.copy(), [Smooth((-20, 30, -8.9, 8), 85.0)])
    wall = Layer("wall", np.array([0, 8.0, 0]), EX.copy(), EZ.copy(), [Smooth((-30, 40, 0, 15), 125.0, 8.0)])
    refs = {}
    ground = {"a1": (0.0, 0.0), "a2": (1.0, 0.0), "a3": (0.0, 0.75), "a4": (1.0, 0.75),
              "g1": (-1.5, -2.2), "g2": (1.0, -2.2), "g3": (3.5, -2.2), "g4": (5.5, -2.2)}
    markers = Layer("floor_targets", np.zeros(3), EX.copy(), EY.copy(), [], supersample=16)
    for n, (x, y) in ground.items():
        markers.shapes.append(Checker2(x, y, 0.12))
        refs[n] = (markers, np.array([x, y, 0.0]), (x, y))
    pole_x, pole_y = 6.8, 1.0
    pole = Layer("pole", np.array([pole_x, pole_y, 0.0]), EX.copy(), EZ.copy(), [rect(-0.04, 0, 0.04, 2.3, 200.0)])
    for i, zz in enumerate((0.5, 1.0, 1.5, 2.0)):
        pole.shapes.append(Quadrant(0.0, zz, 0.035, 0.0))
        refs[f"pole{i + 1}"] = (pole, np.array([pole_x, pole_y, zz]), (0.0, zz))
    layers = [wall, floor, markers, pole]
    if spec.extra_refs:
        # targets reaching the image corners (for lens distortion) and off the floor plane:
        # high on the far wall, on a second pole left of the vehicle, on the floor near the camera
        for i, (x, z) in enumerate([(-6.0, 4.3), (2.0, 4.3), (10.0, 4.3), (-3.0, 3.0), (7.0, 3.0)]):
            wall.shapes.append(Quadrant(x, z, 0.12, 0.0))
            refs[f"w{i + 1}"] = (wall, np.array([x, wall.origin[1], z]), (x, z))
        lx, ly = -2.6, 1.0
        lpole = Layer("pole_left", np.array([lx, ly, 0.0]), EX.copy(), EZ.copy(), [rect(-0.04, 0, 0.04, 2.6, 200.0)])
        for i, zz in enumerate((1.3, 1.8, 2.3)):
            lpole.shapes.append(Quadrant(0.0, zz, 0.05, 0.0))
            refs[f"lp{i + 1}"] = (lpole, np.array([lx, ly, zz]), (0.0, zz))
        layers.append(lpole)
        for i, x in enumerate((0.0, 2.0, 4.0)):
            markers.shapes.append(Checker2(x, -5.0, 0.06))
            refs[f"n{i + 1}"] = (markers, np.array([x, -5.0, 0.0]), (x, -5.0))
    return layers, refs


class RenderCamera(Camera):
    """Camera for rendering: the same model, with a vectorised analytic-Newton inversion of the
    OpenCV distortion (millions of sub-samples per frame): 4 Newton steps from x_d / radial(x_d)
    re-distort to within 1e-12 px for |k1| <= 0.35 over a 1280x720 image at f = 1100 px, as
    Camera.undistort_normalized does, about 4x faster."""

    def undistort_normalized(self, px, iters: int = 4) -> np.ndarray:
        if not np.any(self.dist):
            return super().undistort_normalized(px)
        px = np.asarray(px, float).reshape(-1, 2)
        xd = (px[:, 0] - self.cx) / self.fx
        yd = (px[:, 1] - self.cy) / self.fy
        k1, k2, p1, p2, k3 = self.dist
        r2 = xd * xd + yd * yd
        rad = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        x, y = xd / rad, yd / rad
        for _ in range(iters):
            r2 = x * x + y * y
            rad = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
            g = k1 + r2 * (2 * k2 + 3 * k3 * r2)
            xy = x * y
            ex = x * rad + 2 * p1 * xy + p2 * (r2 + 2 * x * x) - xd
            ey = y * rad + p1 * (r2 + 2 * y * y) + 2 * p2 * xy - yd
            a = rad + 2 * x * x * g + 2 * p1 * y + 6 * p2 * x
            b = 2 * xy * g + 2 * p1 * x + 2 * p2 * y
            d = rad + 2 * y * y * g + 6 * p1 * y + 2 * p2 * x
            det = a * d - b * b
            x, y = x - (d * ex - b * ey) / det, y - (a * ey - b * ex) / det
        return np.column_stack([x, y])


def occluder_layer(spec):
    """A vertical dark post (a person, a pole) in the plane y = y_m, standing on the floor, or None."""
    if spec.occluder is None:
        return None
    x, y, w, h = spec.occluder
    shapes = [rect(-w / 2, 0.0, w / 2, h, OCCLUDER_GREY)]
    if spec.occluder_target is not None:  # on a plate of the vehicle's grey, as the markers on the vehicle side
        z, r = spec.occluder_target[:2]
        shapes += [Disc(0.0, z, 2.2 * r, VEH_GREY), Quadrant(0.0, z, r, 0.0)]
    return Layer("occluder", np.array([x, y, 0.0]), EX.copy(), EZ.copy(), shapes)


def staged_camera(spec):
    return RenderCamera.look_at(spec.f_px, spec.f_px, (spec.width - 1) / 2, (spec.height - 1) / 2, spec.camera_pos,
                          spec.camera_target, dist=[spec.k1, spec.k2, spec.p1, 0, 0], width=spec.width,
                          height=spec.height)


def camera_rotation(spec, t):
    """Camera turn at time t (camera_motion): yaw about the image's vertical axis and tilt about its
    horizontal axis (rad), relative to the first frame."""
    if spec.camera_motion is None:
        return 0.0, 0.0
    rate, amp, hz = spec.camera_motion
    return rate * t, amp * np.sin(2 * np.pi * hz * t)


def staged_camera_at(spec, cam0, t):
    """The camera at time t: cam0 turned about its own centre by camera_rotation(t)."""
    import cv2

    yaw, tilt = camera_rotation(spec, t)
    if yaw == 0 and tilt == 0:
        return cam0
    Rd = cv2.Rodrigues(np.array([tilt, 0.0, 0.0]))[0] @ cv2.Rodrigues(np.array([0.0, yaw, 0.0]))[0]
    R = Rd @ cam0.R
    c = cam0.position
    return RenderCamera(cam0.fx, cam0.fy, cam0.cx, cam0.cy, dist=cam0.dist, rvec=cv2.Rodrigues(R)[0].ravel(),
                        tvec=-R @ c,
                        width=cam0.width, height=cam0.height)


def render_staged(spec: StagedSpec, out: Path, progress=True, on_frames=None):
    """Render the staged clip into `out`; `on_frames(frames)` (optional) gets the uint8 frames before encoding."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(spec.seed)
    cam = cam0 = staged_camera(spec)
    static_layers, refs = staged_static_layers(spec)
    occ = occluder_layer(spec)
    front = [occ] if occ is not None else []  # layers drawn in front of everything else
    bg0 = np.zeros((spec.height, spec.width))
    moving_cam = spec.camera_motion is not None
    rs = float(spec.rolling_shutter_s_per_row)
    if moving_cam:  # the background is re-rendered per frame; smooth shading needs no supersampling
        for L in static_layers:
            L.supersample = 1
    else:
        for L in static_layers:
            render_layer_fine(bg0, cam, L)
    times = np.arange(spec.frames) / spec.fps
    frames = []
    names = list(MARKERS) + ["head"] + (["debris"] if spec.debris else [])
    truth_pts = {n: {"world": [], "px": [], "visible": []} for n in names + list(refs)}
    ring = np.array([[np.cos(a), np.sin(a)] for a in np.linspace(0, 2 * np.pi, 12, endpoint=False)])
    if occ is not None and spec.occluder_target is not None:
        w = occ.world([[0.0, spec.occluder_target[0]]])[0]
        for _ in times:
            _add_truth(truth_pts.setdefault("lookalike", {"world": [], "px": [], "visible": []}), cam, w, True)
    cam_rot = []
    for i, t in enumerate(times):
        veh = vehicle_layer(spec, t)
        ped = pedestrian_layer(spec, t)
        deb = [debris_layer(spec, t)] if spec.debris else []
        if moving_cam:
            cam = staged_camera_at(spec, cam0, t)
            cam_rot.append(list(camera_rotation(spec, t)))
            img = np.zeros_like(bg0)
            for L in static_layers:
                render_layer_fine(img, cam, L)
        else:
            img = bg0.copy()
        if rs > 0:
            render_rolling(img, cam, lambda tt: pedestrian_layer(spec, tt), t, rs)
            render_rolling(img, cam, lambda tt: vehicle_layer(spec, tt), t, rs)
            if spec.debris:  # in front of the vehicle side
                render_rolling(img, cam, lambda tt: debris_layer(spec, tt), t, rs)
        else:
            render_layer_fine(img, cam, ped)
            render_layer_fine(img, cam, veh)
            for L in deb:  # in front of the vehicle side
                render_layer_fine(img, cam, L)
        for L in front:
            render_layer_fine(img, cam, L)
        img += rng.normal(0, spec.noise_sigma, img.shape)
        frames.append(np.clip(np.rint(img), 0, 255).astype(np.uint8))
        # truth
        for n, ab in MARKERS.items():
            w = vehicle_local_to_world(spec, t, ab)
            vis = True
            if front:  # hidden as soon as the occluder touches the target disc (+1.5 px margin)
                r_px = MARKER_R * spec.f_px / cam.depth(w[None])[0] + 1.5
                vis = not covered(cam, front, cam.project(w)[0] + np.vstack([[0, 0], r_px * ring])).any()
            _add_truth(truth_pts[n], cam, w, vis,
                       px=_exposed(cam, lambda tt, ab=ab: vehicle_local_to_world(spec, tt, ab), t, rs))
        _, _, psi = pedestrian_state(spec, t)
        wh = head_world(spec, t)
        hp = cam.project(wh)[0]
        vis = not covered(cam, [veh] + deb + front, hp + 6 * ring).any()
        _add_truth(truth_pts["head"], cam, wh, vis, angle_rad=psi,
                   px=_exposed(cam, lambda tt: head_world(spec, tt), t, rs))
        if spec.debris:
            wd, ang = debris_state(spec, t)
            _add_truth(truth_pts["debris"], cam, wd, True, angle_rad=ang,
                       px=_exposed(cam, lambda tt: debris_state(spec, tt)[0], t, rs))
        for n, (layer, w, _) in refs.items():
            rp = cam.project(w)[0]
            vis = not covered(cam, [veh, ped] + deb + front, rp + 8 * ring).any()
            _add_truth(truth_pts[n], cam, w, vis)
        if progress and (i % 20 == 0 or i == spec.frames - 1):
            print(f"rendered {i + 1}/{spec.frames} frames", file=sys.stderr)
    if on_frames is not None:
        on_frames(frames)
    _write_video(out / "video.mp4", frames, spec.container_fps or spec.fps, spec.crf, spec.tune, spec.codec)

    # truth: vehicle pose and speeds
    x, z, th = staged_vehicle_pose(spec, times)
    t_imp = spec.impact_frame / spec.fps
    h = 1e-5
    p0 = lambda tt: vehicle_local_to_world(spec, tt, MARKERS["P0"])  # noqa: E731
    v_imp = (p0(t_imp + h) - p0(t_imp - h)) / (2 * h)
    truth = {
        "kind": "staged", "spec": _spec_dict(spec), "fps": spec.fps, "frames": spec.frames, "t_s": times.tolist(),
        "camera": cam0.to_dict(),
        "impact_frame": spec.impact_frame, "t_impact_s": t_imp,
        "speed_at_impact_mps": float(v_imp[0]),
        "vehicle": {"pitch_centre_local_m": PITCH_CENTRE, "x_m": x.tolist(), "z_m": z.tolist(),
                    "pitch_rad": (th - th[0]).tolist(),
                    "markers_local_m": MARKERS, "polygon_local_m": VEH_POLY},
        "points": truth_pts,
    }
    if moving_cam:
        truth["camera_rotation_rad"] = {"definition": "[yaw, tilt] of the camera at each frame relative to frame 0 "
                                                      "(about its image-vertical and image-horizontal axes)",
                                        "per_frame": cam_rot}
    if rs > 0:
        truth["rolling_shutter_s_per_row"] = rs
    if spec.debris and spec.debris_vy_mps:
        truth["debris_vy_mps"] = spec.debris_vy_mps
    if spec.head_path:
        # what the head path says about its origin, its JSON's "source" (e.g. samples/physical_staged.py: the
        # MuJoCo run and the one input that differs from the scenario's declared value)
        src = json.loads(Path(spec.head_path).read_text()).get("source")
        if src is not None:
            truth["head_path_source"] = src
    cam = cam0  # picks and the case refer to the first frame's camera
    # the case: what a user knows
    ref_entries = []
    for n, (layer, w, _) in refs.items():
        vis = np.array(truth_pts[n]["visible"])
        if not vis.any():
            continue  # hidden in every frame: a user could not pick it
        frame = 0 if vis[0] else int(np.flatnonzero(vis)[-1])
        px = np.array(truth_pts[n]["px"][frame]) + rng.normal(0, spec.pick_sigma_px, 2)
        ref_entries.append({"name": n, "world": [round(float(c), 4) for c in w], "frame": frame, "px": _r(px)})
    track_entries = []
    for n in MARKERS:
        px = np.array(truth_pts[n]["px"][0]) + rng.normal(0, spec.pick_sigma_px, 2)
        track_entries.append({"name": n, "frame": 0, "px": _r(px), "plane": [0, 1, 0, spec.vehicle_y],
                              "body": "vehicle"})
    px = np.array(truth_pts["head"]["px"][0]) + rng.normal(0, spec.pick_sigma_px, 2)
    track_entries.append({"name": "head", "frame": 0, "px": _r(px), "plane": [0, 1, 0, spec.ped_y],
                          "body": "pedestrian_head"})
    if spec.debris:
        px = np.array(truth_pts["debris"]["px"][0]) + rng.normal(0, spec.pick_sigma_px, 2)
        yd = spec.vehicle_y - 0.12 if spec.debris_y is None else spec.debris_y
        track_entries.append({"name": "debris", "frame": 0, "px": _r(px), "plane": [0, 1, 0, yd], "body": "free"})
        truth["debris"] = {
            "release_frame": spec.impact_frame if spec.debris_release_frame is None else spec.debris_release_frame,
            "g_mps2": spec.gravity_mps2,
            "plane_y_m": yd,
        }
    if (
        spec.track_static
    ):  # floor and pole targets also as static track points "s_<name>", picked in their first visible frame
        for n, (layer, w, _) in refs.items():
            vis = np.array(truth_pts[n]["visible"])
            if not vis.any():
                continue
            frame = int(np.flatnonzero(vis)[0])
            px = np.array(truth_pts[n]["px"][frame]) + rng.normal(0, spec.pick_sigma_px, 2)
            plane = [0, 0, 1, 0.0] if layer.name == "floor_targets" else [0, 1, 0, float(layer.origin[1])]
            track_entries.append({"name": f"s_{n}", "frame": frame, "px": _r(px), "plane": plane, "body": "static"})
            truth_pts[f"s_{n}"] = truth_pts[n]
    case = {
        "video": "video.mp4",
        "fps": spec.fps,
        "camera": {"fx": spec.f_px, "fy": spec.f_px, "cx": cam.cx, "cy": cam.cy,
                   "dist": [0, 0, 0, 0, 0] if spec.k1 == 0 and spec.k2 == 0 and spec.p1 == 0 else None},
        "reference_points": ref_entries,
        "track": track_entries,
        "vehicle": {"reference": "P0", "pitch_pair": ["P1", "P2"], "check_points": ["Q1", "Q2"],
                    # where P0 sits on the vehicle: behind the front-most point, above the ground (m)
                    "profile": "generic_sedan", "reference_in_profile_m": [-MARKERS["P0"][0], MARKERS["P0"][1]]},
        "impact_frame": spec.impact_frame,
        "pedestrian": {"height_m": spec.ped_height_m, "mass_kg": spec.ped_mass_kg},
    }
    if case["camera"]["dist"] is None and spec.case_distortion == "none":  # the case (wrongly) states an ideal lens
        case["camera"]["dist"] = [0, 0, 0, 0, 0]
    if case["camera"]["dist"] is None:  # a lens with unknown distortion: the tool must estimate it
        del case["camera"]["dist"]
        if spec.case_distortion is not None:
            case["calibration"] = {"distortion": spec.case_distortion}
    if spec.container_fps:
        del case["fps"]
    write_bytes_atomic(out / "truth.json", dumps_json(truth).encode())
    write_bytes_atomic(out / "case.json", dumps_json(case).encode())
    return out


# ---------------------------------------------------------------------------------------------
# CCTV: elevated oblique camera, zebra crossing, a car passing at constant speed
# ---------------------------------------------------------------------------------------------
@dataclass
class CctvSpec:
    seed: int = 0
    frames: int = 40
    fps: float = 25.0
    width: int = 1280
    height: int = 720
    f_px: float = 1000.0
    speed_mps: float = 13.9  # 50 km/h
    noise_sigma: float = 2.0
    pick_sigma_px: float = 0.5
    crf: int = 20
    drop: list = field(default_factory=list)  # source frames missing from the recording
    dup: list = field(default_factory=list)  # source frames recorded twice
    jitter_frac: float = 0.0  # capture times jittered uniformly by +- this fraction of the period, stamped as such
    camera_pos: tuple = (3.5, -9.0, 6.0)
    camera_target: tuple = (3.5, 2.0, 0.0)
    car_y_near: float = 0.65  # near side of the car (plane y = const)
    car_len: float = 4.4
    car_width: float = 1.75
    car_height: float = 1.45
    x_rear0: float = -9.0
    hub_height_m: float = 0.31
    # added later; at these defaults the output is byte-identical to earlier renders
    tune: str | None = None  # x264 tune (e.g. "grain")
    codec: str | None = None  # None: H.264 (x264, crf); "mp4v": MPEG-4 Part 2 as cv2.VideoWriter writes it
    # interlaced CCTV: None progressive; "top" (even rows at t, odd rows at t + 1/(2 fps)) or "bottom" (odd
    # rows first)
    interlace: str | None = None
    # stepped exposure / gain change: (first recorded frame, gain, offset grey levels) applied from that
    # frame on, before the sensor noise; None: constant exposure
    exposure_step: tuple | None = None


def cctv_camera(spec):
    return Camera.look_at(spec.f_px, spec.f_px, (spec.width - 1) / 2, (spec.height - 1) / 2, spec.camera_pos,
                          spec.camera_target, width=spec.width, height=spec.height)


CCTV_WHEELS = (0.85, 3.55)  # from the rear (m)


def cctv_car_layers(spec, t, cam):
    xr = spec.x_rear0 + spec.speed_mps * t
    L, W, H = spec.car_len, spec.car_width, spec.car_height
    yn = spec.car_y_near
    side = Layer("car_side", np.array([xr, yn, 0.0]), EX.copy(), EZ.copy(),
                 [Polygon([(0, 0.18), (L, 0.18), (L, 0.75), (L - 0.9, 0.9), (L - 1.7, 1.4), (1.0, H), (0.2, 1.35),
                           (0, 0.9)], 165.0),
                  Polygon([(L - 1.75, 0.95), (L - 1.0, 0.95), (L - 1.75, 1.35)], 55.0),
                  Polygon([(1.1, 0.95), (L - 1.9, 0.95), (L - 1.9, 1.36), (1.05, 1.4)], 55.0)])
    for wa in CCTV_WHEELS:
        side.shapes += [Disc(wa, spec.hub_height_m, 0.31, 30.0), Disc(wa, spec.hub_height_m, 0.2, 175.0),
                        Disc(wa, spec.hub_height_m, 0.07, 70.0)]
    top = Layer("car_top", np.array([xr + 1.0, yn, H]), EX.copy(), EY.copy(), [rect(0, 0, 1.6, W, 140.0)])
    bonnet = Layer("car_bonnet", np.array([xr + L - 0.9, yn, 0.9]), EX.copy(), EY.copy(), [rect(0, 0, 0.9, W, 150.0)])
    rear = Layer("car_rear", np.array([xr, yn, 0.0]), EY.copy(), EZ.copy(), [rect(0, 0.18, W, 0.9, 120.0)])
    front = Layer("car_front", np.array([xr + L, yn, 0.0]), EY.copy(), EZ.copy(), [rect(0, 0.18, W, 0.75, 120.0)])
    layers = [top, bonnet, side]
    c = cam.position
    if c[0] < xr:
        layers.insert(0, rear)
    if c[0] > xr + L:
        layers.insert(0, front)
    return layers


def render_cctv(spec: CctvSpec, out: Path, progress=True):
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(spec.seed)
    cam = cctv_camera(spec)
    road = Layer("road", np.zeros(3), EX.copy(), EY.copy(), [Smooth((-40, 40, -1.0, 5.0), 80.0, 5.0)])
    verge = Layer("verge", np.zeros(3), EX.copy(), EY.copy(), [Smooth((-60, 60, -14, -1.0), 120.0, 8.0),
                                                              Smooth((-60, 60, 5.0, 40), 110.0, 8.0)])
    sky = Layer("buildings", np.array([0, 40.0, 0]), EX.copy(), EZ.copy(), [Smooth((-80, 80, 0, 60), 140.0, 12.0)])
    stripes = Layer("zebra", np.zeros(3), EX.copy(), EY.copy(), [], supersample=8)
    refs = {}
    for k in range(6):
        x0 = 0.5 + k * 1.0
        stripes.shapes.append(rect(x0, -0.6, x0 + 0.5, 4.6, 215.0))
        if k in (0, 2, 5):
            for j, (xx, yy) in enumerate([(x0, -0.6), (x0 + 0.5, -0.6), (x0, 4.6), (x0 + 0.5, 4.6)]):
                refs[f"z{k}{'abcd'[j]}"] = np.array([xx, yy, 0.0])
    bg = np.zeros((spec.height, spec.width))
    for L in (sky, verge, road, stripes):
        render_layer(bg, cam, L)
    # recorded frame list: source index per recorded frame (drops removed, dups repeated)
    src = []
    for i in range(spec.frames):
        if i in spec.drop:
            continue
        src.append(i)
        if i in spec.dup:
            src.append(i)
    rendered = {}
    truth_pts = {"hub_front": {"world": [], "px": [], "visible": []},
                 "hub_rear": {"world": [], "px": [], "visible": []}}
    ref_truth = {n: {"world": w.tolist(), "px": cam.project(w)[0].tolist(), "visible": []} for n, w in refs.items()}
    ring = np.array([[np.cos(a), np.sin(a)] for a in np.linspace(0, 2 * np.pi, 12, endpoint=False)])
    frames = []
    # capture times (s): every 1 / fps, or jittered (a variable frame rate whose timestamps are the truth)
    t_cap = np.arange(spec.frames) / spec.fps
    if spec.jitter_frac:
        if spec.dup:
            raise ValueError("--jitter with --dup: a repeated frame has no capture time of its own")
        jit = np.random.default_rng(spec.seed + 1000).uniform(-spec.jitter_frac, spec.jitter_frac, spec.frames)
        jit[0] = 0.0
        t_cap = t_cap + jit / spec.fps
    if spec.interlace not in (None, "top", "bottom"):
        raise ValueError(f"interlace: {spec.interlace!r} (None, 'top' or 'bottom')")
    # interlaced: the first field (even rows for "top", odd rows for "bottom") is captured at t, the
    # second at t + 1 / (2 fps); truth.json "fields" gives every field's time and positions
    first_row = {"top": 0, "bottom": 1}.get(spec.interlace)
    field_truth = {n: {"world": [], "px": [], "visible": []} for n in truth_pts}
    field_t = []

    def car_image(t):
        img = bg.copy()
        for L in cctv_car_layers(spec, t, cam):
            render_layer(img, cam, L)
        return img

    def hub_truth(t, dest):
        xr = spec.x_rear0 + spec.speed_mps * t
        for n, wa in (("hub_rear", CCTV_WHEELS[0]), ("hub_front", CCTV_WHEELS[1])):
            w = np.array([xr + wa, spec.car_y_near, spec.hub_height_m])
            p = cam.project(w)[0]
            vis = bool(0 <= p[0] < spec.width and 0 <= p[1] < spec.height)
            _add_truth(dest[n], cam, w, vis)

    for k, i in enumerate(src):
        t = float(t_cap[i])
        layers = cctv_car_layers(spec, t, cam)
        if i not in rendered:
            img = car_image(t)
            if first_row is not None:  # weave: the second field's rows from the image half a frame later
                img[1 - first_row::2] = car_image(t + 0.5 / spec.fps)[1 - first_row::2]
            rendered[i] = img
        img = rendered[i]
        if spec.exposure_step is not None and k >= int(spec.exposure_step[0]):
            img = img * float(spec.exposure_step[1]) + float(spec.exposure_step[2])
        img = img + rng.normal(0, spec.noise_sigma, bg.shape)  # fresh sensor noise even on a duplicate
        frames.append(np.clip(np.rint(img), 0, 255).astype(np.uint8))
        hub_truth(t, truth_pts)
        if first_row is not None:
            for tf in (t, t + 0.5 / spec.fps):
                field_t.append(tf)
                hub_truth(tf, field_truth)
        for n, w in refs.items():
            rp = cam.project(w)[0]
            ref_truth[n]["visible"].append(bool(not covered(cam, layers, rp + 6 * ring).any()))
        if progress and (k % 10 == 0 or k == len(src) - 1):
            print(f"rendered {k + 1}/{len(src)} frames", file=sys.stderr)
    # timestamps: the recorder stamps each recorded frame with its true capture time; a
    # duplicate carries the next slot's time (the encoder repeats a frame to fill the slot)
    _write_video(out / "video.mp4", frames, spec.fps, spec.crf, spec.tune, spec.codec,
                 times_s=[float(t_cap[i]) for i in src] if spec.jitter_frac else None)
    truth = {
        "kind": "cctv", "spec": _spec_dict(spec), "fps": spec.fps, "recorded_source_frames": src,
        "t_s": [float(t_cap[i]) for i in src], "camera": cam.to_dict(), "speed_mps": spec.speed_mps,
        "points": truth_pts, "reference_points": ref_truth,
    }
    if first_row is not None:
        truth["fields"] = {
            "order": spec.interlace, "first_field_rows": "even" if first_row == 0 else "odd",
            "note": "field j is field j % 2 (0: captured first) of recorded frame j // 2; points at the field's time",
            "t_s": field_t, "points": field_truth}
    if spec.exposure_step is not None:
        truth["exposure_step"] = {"from_frame": int(spec.exposure_step[0]), "gain": float(spec.exposure_step[1]),
                                  "offset": float(spec.exposure_step[2])}
    ref_entries = []
    for n, w in refs.items():
        vis = np.array(ref_truth[n]["visible"])
        if not vis.any():
            continue
        frame = int(np.flatnonzero(vis)[0])
        px = np.array(ref_truth[n]["px"]) + rng.normal(0, spec.pick_sigma_px, 2)
        ref_entries.append({"name": n, "world": [round(float(c), 4) for c in w], "frame": frame, "px": _r(px)})
    # first recorded frame where the front hub is in view, well inside the image
    vis = [
        k
        for k, p in enumerate(truth_pts["hub_front"]["px"])
        if 40 < p[0] < spec.width - 40 and truth_pts["hub_front"]["visible"][k]
    ]
    f0 = vis[0] if vis else 0
    px = np.array(truth_pts["hub_front"]["px"][f0]) + rng.normal(0, spec.pick_sigma_px, 2)
    case = {
        "video": "video.mp4",
        "reference_points": ref_entries,
        "track": [
            {
                "name": "hub_front",
                "frame": f0,
                "px": _r(px),
                "plane": [0, 0, 1, spec.hub_height_m],
                "body": "vehicle",
                "target": "auto",
                "template_radius_px": 12,
            }
        ],
        "notes": "CCTV sample: zebra-crossing stripe corners surveyed; front wheel hub tracked at hub height.",
    }
    write_bytes_atomic(out / "truth.json", dumps_json(truth).encode())
    write_bytes_atomic(out / "case.json", dumps_json(case).encode())
    return out


# ---------------------------------------------------------------------------------------------
def _add_truth(d, cam, w, vis, angle_rad=None, px=None):
    """world at the frame time; px where it is seen (with a rolling shutter: at its row's exposure)."""
    d["world"].append([float(c) for c in w])
    d["px"].append([float(c) for c in (cam.project(w)[0] if px is None else px)])
    d["visible"].append(bool(vis))
    if angle_rad is not None:
        d.setdefault("angle_rad", []).append(float(angle_rad))


def _r(px):
    return [round(float(px[0]), 2), round(float(px[1]), 2)]


_LATER_FIELDS = {"tune": None, "occluder": None, "track_static": False, "rolling_shutter_s_per_row": 0.0,
                 "camera_motion": None, "debris_vy_mps": 0.0, "head_path": None, "occluder_target": None,
                 "codec": None, "p1": 0.0,
                 "jitter_frac": 0.0, "interlace": None, "exposure_step": None}  # recorded only when set


def _spec_dict(spec):
    return {
        k: (list(v) if isinstance(v, tuple) else v)
        for k, v in spec.__dict__.items()
        if not ((k in _QUIET_DEFAULTS and v == _QUIET_DEFAULTS[k]) or (k in _LATER_FIELDS and v == _LATER_FIELDS[k]))
    }


def _write_video(path, frames, fps, crf, tune=None, codec=None, times_s=None):
    tmp = path.with_name(path.name + ".part.mp4")
    if codec == "mp4v":  # what an OpenCV user writes: cv2.VideoWriter with fourcc mp4v, default quality
        import cv2

        h, w = frames[0].shape[:2]
        vw = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), float(fps), (w, h), True)
        if not vw.isOpened():
            raise RuntimeError("cv2.VideoWriter cannot write mp4v here")
        for im in frames:
            vw.write(cv2.cvtColor(im, cv2.COLOR_GRAY2BGR) if im.ndim == 2 else im)
        vw.release()
    elif codec is None:
        write_video(tmp, frames, fps, crf=crf, tune=tune, times_s=times_s)
    else:
        raise ValueError(f"codec: {codec!r} (None for H.264 or 'mp4v')")
    tmp.replace(path)


def _common_options(spec, a):
    if a.crf is not None:
        spec.crf = a.crf
    if a.noise is not None:
        spec.noise_sigma = a.noise
    if a.tune:
        spec.tune = a.tune
    if a.codec:
        spec.codec = a.codec


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("kind", choices=["staged", "cctv"])
    p.add_argument("--out", required=True)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--frames", type=int)
    p.add_argument("--k1", type=float, default=0.0)
    p.add_argument("--k2", type=float, default=0.0)
    p.add_argument("--p1", type=float, default=0.0, help="staged: tangential lens term p1 (OpenCV)")
    p.add_argument("--speed", type=float, help="vehicle speed (m/s)")
    p.add_argument("--brake-after-impact-s", type=float)
    p.add_argument("--container-fps", type=float)
    p.add_argument("--extra-refs", action="store_true",
                   help="staged: more reference targets (wall, left pole, near floor)")
    p.add_argument("--auto-distortion", action="store_true",
                   help="staged with --k1/--k2: do not tell the case which lens model to fit (the tool selects it)")
    p.add_argument("--debris", action="store_true",
                   help="staged: a loose part knocked off at impact, then in free flight (gravity check)")
    p.add_argument("--impact-frame", type=int, help="staged: frame of first contact (default 37)")
    p.add_argument("--crf", type=int, help="x264 constant rate factor (default staged 16, CCTV 20)")
    p.add_argument("--tune", help="x264 tune, e.g. grain (keeps the sensor noise)")
    p.add_argument("--codec", choices=["mp4v"], help="MPEG-4 Part 2 via cv2.VideoWriter instead of H.264")
    p.add_argument("--noise", type=float, help="sensor noise sigma (grey levels, default 2)")
    p.add_argument("--occluder", help="staged: x,y,width,height (m) of a dark post in front of the vehicle")
    p.add_argument(
        "--occluder-target", help="staged: z,r (m) of a static look-alike quadrant target on the occluder post"
    )
    p.add_argument("--track-static", action="store_true",
                   help="staged: also track the floor and pole targets (body static)")
    p.add_argument("--fps", type=float, help="staged: frame rate (default 250)")
    p.add_argument("--case-distortion", help="staged with --k1/--k2: the lens model the case states "
                   "(none: an ideal lens, wrongly; default k1k2)")
    p.add_argument("--rolling-shutter", type=float, default=0.0, help="staged: row read-out time (s per row)")
    p.add_argument("--camera-motion",
                   help="staged: yaw_rate_radps,tilt_amp_rad,tilt_hz (camera turning about its centre)")
    p.add_argument("--debris-velocity",
                   help="staged --debris: vx,vz (m/s) relative to the vehicle at release (default -1.5,3)")
    p.add_argument("--debris-vy", type=float, default=0.0,
                   help="staged --debris: depth velocity after release (m/s, +Y)")
    p.add_argument("--head-path", help="staged: JSON path of the head (t_s, x_m, z_m): twin experiment")
    p.add_argument("--drop", default="", help="CCTV: comma-separated source frames missing from the recording")
    p.add_argument("--dup", default="", help="CCTV: comma-separated source frames recorded twice")
    p.add_argument("--jitter", type=float, default=0.0, help="CCTV: capture times jittered by +- this fraction "
                   "of the period, written as the frames' timestamps (variable frame rate)")
    p.add_argument("--interlace", choices=["top", "bottom"],
                   help="CCTV: interlaced, two fields woven per frame: top = even rows at t and odd rows at "
                        "t + 1/(2 fps); bottom = odd rows first")
    p.add_argument("--exposure-step", help="CCTV: frame,gain,offset: from that recorded frame on the image is "
                   "gain x image + offset (grey levels) before the sensor noise (a stepped exposure/gain change)")
    a = p.parse_args(argv)
    if a.kind == "staged":
        spec = StagedSpec(seed=a.seed, k1=a.k1, k2=a.k2, p1=a.p1, brake_after_impact_s=a.brake_after_impact_s,
                          container_fps=a.container_fps, extra_refs=a.extra_refs,
                          case_distortion=None if a.auto_distortion else "k1k2", debris=a.debris)
        if a.frames:
            spec.frames = a.frames
        if a.speed:
            spec.speed_mps = a.speed
        if a.impact_frame is not None:
            spec.impact_frame = a.impact_frame
        if a.occluder:
            spec.occluder = tuple(float(x) for x in a.occluder.split(","))
        if a.occluder_target:
            spec.occluder_target = tuple(float(x) for x in a.occluder_target.split(","))
        spec.track_static = a.track_static
        if a.fps:
            spec.fps = a.fps
        if a.case_distortion:
            spec.case_distortion = None if a.case_distortion == "auto" else a.case_distortion
        spec.rolling_shutter_s_per_row = a.rolling_shutter
        if a.camera_motion:
            spec.camera_motion = tuple(float(x) for x in a.camera_motion.split(","))
        spec.debris_vy_mps = a.debris_vy
        spec.head_path = a.head_path
        if a.debris_velocity:
            spec.debris_velocity_mps = tuple(float(x) for x in a.debris_velocity.split(","))
        _common_options(spec, a)
        render_staged(spec, Path(a.out))
    else:
        spec = CctvSpec(seed=a.seed, drop=[int(x) for x in a.drop.split(",") if x],
                        dup=[int(x) for x in a.dup.split(",") if x], jitter_frac=a.jitter, interlace=a.interlace)
        if a.exposure_step:
            f, g, o = (float(x) for x in a.exposure_step.split(","))
            spec.exposure_step = (int(f), g, o)
        if a.frames:
            spec.frames = a.frames
        if a.speed:
            spec.speed_mps = a.speed
        _common_options(spec, a)
        render_cctv(spec, Path(a.out))
    print(f"wrote {a.out}/video.mp4, case.json, truth.json")


if __name__ == "__main__":
    main()
