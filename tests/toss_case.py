"""A ball-toss case like the real clip of issue 22, built in a second: a 30 fps clip (the container
says so) declared at 25 fps in case.json, a scale bar as the only calibration (a scale-only
method: the focal length is nominal, the camera is assumed to face the plane squarely while it
looks down a little), a ball thrown in the plane of the bar and a cart rolling at 1.5 m/s below it.

    build(folder, seed=0, declared_fps=25.0) -> case.json path (calibrate run, tracks.csv written)
    build(folder, declared_fps=30.0, camera_mps=0.25): a hand-held camera walking sideways at
        0.25 m/s instead (the case gives the intrinsics and six surveyed points: PnP), which the
        case does not declare

The tracked pixels are the true projections with 0.15 px of noise (tracks.csv written directly:
the test is about diagnose, not the tracker); the clip draws the bar's two targets so the
reference points can be followed through it."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from vidrecon import stages
from vidrecon.camera import Camera
from vidrecon.config import stage_config
from vidrecon.rundir import TRACK_COLUMNS, RunDir
from vidrecon.video import write_video

W, H, F_TRUE, FPS_TRUE, N = 640, 360, 900.0, 30.0, 30
G = 9.81
CART_MPS = 1.5


def true_camera(tilt_deg=8.0, shift_m=0.0):
    """The real camera: 6 m in front of the plane y = 0 (on -Y), 1.2 m up, looking along +Y and down
    by tilt; moved by shift_m along X (a translating camera keeps its direction)."""
    a = np.radians(tilt_deg)
    C = np.array([0.8 + shift_m, -6.0, 1.2])
    target = C + np.array([0.0, np.cos(a), -np.sin(a)])
    return Camera.look_at(F_TRUE, F_TRUE, (W - 1) / 2, (H - 1) / 2, C, target, width=W, height=H)


def world_paths(t):
    """World positions (m) at true times t (s): the ball (released at t = 0) and the cart."""
    ball = np.column_stack([-0.2 + 1.6 * t, np.zeros_like(t), 1.0 + 3.6 * t - 0.5 * G * t**2])
    cart = np.column_stack([-0.5 + CART_MPS * t, np.zeros_like(t), np.full_like(t, 0.2)])
    return {"ball": ball, "cart": cart}


def _frames(refs_px_per_frame, rng):
    yy, xx = np.mgrid[0:H, 0:W]
    for refs_px in refs_px_per_frame:
        img = np.full((H, W), 110, np.uint8)
        for u, v in refs_px:  # quadrant targets: the reference points can be followed through the clip
            q = ((xx - u) * (yy - v) > 0) & ((xx - u) ** 2 + (yy - v) ** 2 < 12**2)
            ring = ((xx - u) ** 2 + (yy - v) ** 2 < 12**2) & ~q
            img[q], img[ring] = 230, 30
        yield np.clip(img + rng.normal(0, 2.0, img.shape), 0, 255).astype(np.uint8)


def build(folder, seed=0, declared_fps=25.0, tilt_deg=8.0, camera_mps=0.0) -> Path:
    folder = Path(folder)
    out = folder / "out"
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    t = np.arange(N) / FPS_TRUE
    cams = [true_camera(tilt_deg, camera_mps * tk) for tk in t]
    refs = {"s1": [0.0, 0.0, 0.5], "s2": [1.0, 0.0, 0.5]}
    if camera_mps:
        refs.update({"g1": [-0.8, 1.5, 0.0], "g2": [2.2, 1.5, 0.0], "g3": [0.6, 3.0, 0.0], "p1": [1.8, 2.5, 1.2],
                     "p2": [-0.6, 2.0, 1.0]})
    refs_px = [[c.project(np.array([w]))[0] for w in refs.values()] for c in cams]
    write_video(folder / "video.mp4", _frames(refs_px, rng), FPS_TRUE, crf=18)
    case = {
        "video": "video.mp4",
        "fps": float(declared_fps),
        "reference_points": [{"name": k, "world": w, "frame": 0, "px": np.round(refs_px[0][i], 2).tolist()}
                             for i, (k, w) in enumerate(refs.items())],
        "track": [
            {"name": "cart", "body": "vehicle", "plane": [0, 1, 0, 0], "frame": 0, "px": [0, 0]},
            {"name": "ball", "body": "free", "plane": [0, 1, 0, 0], "frame": 0, "px": [0, 0]},
        ],
    }
    if camera_mps:
        case["camera"] = {"fx": F_TRUE, "fy": F_TRUE, "cx": (W - 1) / 2, "cy": (H - 1) / 2, "dist": [0, 0, 0, 0, 0]}
    else:
        case["calibration"] = {"method": "scale_bar", "points": ["s1", "s2"], "plane": [0, 1, 0, 0]}
    paths = world_paths(t)
    px = {k: np.array([c.project(p[i][None])[0] for i, c in enumerate(cams)]) + rng.normal(0, 0.15, (N, 2))
          for k, p in paths.items()}
    for tp in case["track"]:
        tp["px"] = np.round(px[tp["name"]][0], 2).tolist()
    (folder / "case.json").write_text(json.dumps(case, indent=1))
    stages.get("calibrate")(stage_config("calibrate"), folder / "case.json", out)
    cal = RunDir(out).camera()
    rows = []
    for name, uv in px.items():
        Wp = cal.backproject_to_plane(uv, np.array([0, 1, 0, 0.0]))
        for k in range(N):
            rows.append([name, k, f"{k / declared_fps:.6f}", f"{uv[k, 0]:.4f}", f"{uv[k, 1]:.4f}",
                         f"{Wp[k, 0]:.5f}", f"{Wp[k, 1]:.5f}", f"{Wp[k, 2]:.5f}", "0.99", "0.05", "0.05", 3,
                         "blob", 0])
    RunDir(out).write_tracks(rows, {"provenance": {}, "targets": {"cart": "blob", "ball": "blob"}}, TRACK_COLUMNS)
    return folder / "case.json"
