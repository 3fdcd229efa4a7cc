"""A ball-toss case like the real clip of issue 22, built in a second: a 30 fps clip (the container
says so) declared at 25 fps in case.json, a scale bar as the only calibration (a scale-only
method: the focal length is nominal, the camera is assumed to face the plane squarely while it
looks down a little), a ball thrown in the plane of the bar and a cart rolling at 1.5 m/s below it.

    build(folder, seed=0, declared_fps=25.0) -> case.json path (calibrate run, tracks.csv written)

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


def true_camera(tilt_deg=8.0):
    """The real camera: 6 m in front of the plane y = 0 (on -Y), 1.2 m up, looking along +Y and down by tilt."""
    a = np.radians(tilt_deg)
    C = np.array([0.8, -6.0, 1.2])
    target = C + np.array([0.0, np.cos(a), -np.sin(a)])
    return Camera.look_at(F_TRUE, F_TRUE, (W - 1) / 2, (H - 1) / 2, C, target, width=W, height=H)


def world_paths(t):
    """World positions (m) at true times t (s): the ball (released at t = 0) and the cart."""
    ball = np.column_stack([-0.2 + 1.6 * t, np.zeros_like(t), 1.0 + 3.6 * t - 0.5 * G * t**2])
    cart = np.column_stack([-0.5 + CART_MPS * t, np.zeros_like(t), np.full_like(t, 0.2)])
    return {"ball": ball, "cart": cart}


def _frames(cam, refs_px, rng):
    yy, xx = np.mgrid[0:H, 0:W]
    for _ in range(N):
        img = np.full((H, W), 110, np.uint8)
        for u, v in refs_px:  # quadrant targets: the reference points can be followed through the clip
            q = ((xx - u) * (yy - v) > 0) & ((xx - u) ** 2 + (yy - v) ** 2 < 12**2)
            ring = ((xx - u) ** 2 + (yy - v) ** 2 < 12**2) & ~q
            img[q], img[ring] = 230, 30
        yield np.clip(img + rng.normal(0, 2.0, img.shape), 0, 255).astype(np.uint8)


def build(folder, seed=0, declared_fps=25.0, tilt_deg=8.0) -> Path:
    folder = Path(folder)
    out = folder / "out"
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    cam = true_camera(tilt_deg)
    refs = {"s1": [0.0, 0.0, 0.5], "s2": [1.0, 0.0, 0.5]}
    refs_px = {k: cam.project(np.array([w]))[0] for k, w in refs.items()}
    write_video(folder / "video.mp4", _frames(cam, list(refs_px.values()), rng), FPS_TRUE, crf=18)
    case = {
        "video": "video.mp4",
        "fps": float(declared_fps),
        "calibration": {"method": "scale_bar", "points": ["s1", "s2"], "plane": [0, 1, 0, 0]},
        "reference_points": [{"name": k, "world": w, "frame": 0, "px": np.round(refs_px[k], 2).tolist()}
                             for k, w in refs.items()],
        "track": [
            {"name": "cart", "body": "vehicle", "plane": [0, 1, 0, 0], "frame": 0, "px": [0, 0]},
            {"name": "ball", "body": "free", "plane": [0, 1, 0, 0], "frame": 0, "px": [0, 0]},
        ],
    }
    t = np.arange(N) / FPS_TRUE
    paths = world_paths(t)
    px = {k: cam.project(p) + rng.normal(0, 0.15, (N, 2)) for k, p in paths.items()}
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
