"""The wheel target (vidrecon.subpixel.wheel_*; tracker kind "wheel"): a hub found from its rim's elliptical polar
image, against the true centre of a rendered oblique spoked wheel that turns and passes behind a bar, and against
the hand picks of the real bikes clip's car hub."""
from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import cv2
import numpy as np

from vidrecon.config import load_defaults
from vidrecon.subpixel import wheel_center, wheel_grid, wheel_polar, wheel_shape
from vidrecon.tracker import LOST_REASONS, track_points
from vidrecon.video import open_video

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("track_real", ROOT / "bench/track_real.py")
bench = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bench)

A_PX, B_PX, TILT = 5.0, 16.0, 0.08  # the rim ellipse's semi-axes and tilt (rad): a wheel seen at ~72 deg from its axle
BAR_N = np.array([0.6, 0.8])  # normal of the bar (a fence bar, 5 px wide, bright) that crosses the wheel


def _wheel(c, turn=0.0, bar=None, size=(64, 112), ss=4):
    """uint8 image of an oblique wheel centred at c (px): a dark tyre round a bright rim, five spokes turned by
    `turn` rad, a hub, lit from above (brighter at the top, as fixed in the image), on a graded background;
    `bar` = (point on its axis px, half width px) draws a bright bar in front. 4 x 4 supersampled, blurred 0.8 px."""
    h, w = size
    ys, xs = np.mgrid[0:h * ss, 0:w * ss]
    x, y = (xs + 0.5) / ss - 0.5 - c[0], (ys + 0.5) / ss - 0.5 - c[1]
    xe = math.cos(TILT) * x + math.sin(TILT) * y
    ye = -math.sin(TILT) * x + math.cos(TILT) * y
    r, phi = np.hypot(xe / A_PX, ye / B_PX), np.arctan2(ye / B_PX, xe / A_PX)
    img = 90.0 + 0.3 * y
    img = np.where(r < 1.35, 35.0, img)
    img = np.where(r < 0.85, np.where(np.cos(5 * (phi - turn)) > -0.2, 190.0, 70.0), img)
    img = np.where((r >= 0.85) & (r < 1.0), 215.0, img)
    img = np.where(r < 0.22, 160.0, img)
    img = np.where(r < 1.35, img * (1.0 - 0.25 * np.clip(ye / B_PX, -1, 1)), img)
    if bar is not None:
        (bx, by), hw = bar
        img = np.where(np.abs(BAR_N[0] * (xs / ss - bx) + BAR_N[1] * (ys / ss - by)) < hw, 150.0, img)
    img = img.reshape(h, ss, w, ss).mean(axis=(1, 3))
    return np.clip(cv2.GaussianBlur(img, (0, 0), 0.8), 0, 255).astype(np.uint8)


def test_wheel_centre_on_a_turning_wheel_behind_a_bar():
    """A rendered wheel moving 2 px/frame right and turning 0.39 rad/frame (five spokes, lit from above), a bar
    across its lower half in two frames: the rim's shape is found at the pick (semi-axes within 0.5 px, tilt within
    0.05 rad), and tracked from its pick (target wheel) every row is within 0.25 px of the true centre (the turn
    is searched in 5 degree steps), in every frame, the bar frames too (the covered sector is left out). The
    affine-ECC texture model, whose template does not turn, keeps fewer than half the frames within 0.5 px."""
    c0 = np.array([30.3, 32.6])
    img0 = _wheel(c0)
    a, b, th = wheel_shape(img0, c0, 7)
    assert abs(a - A_PX) < 0.5 and abs(b - B_PX) < 0.5 and abs(th - TILT) < 0.05
    n = 9
    truth = [c0 + [2.0 * k, -0.2 * k] for k in range(n)]
    bars = {3: 10.0, 6: 8.0}
    frames = [_wheel(c, turn=0.39 * k, bar=((c[0] - 3, c[1] + bars[k]), 2.5) if k in bars else None)
              for k, c in enumerate(truth)]
    # the centre model alone, from 1.6 px off
    grid = wheel_grid((a, b, th))
    ref = wheel_polar(img0, c0, grid)
    for k in (3, 5):
        q, cc = wheel_center(frames[k], truth[k] + [1.2, -1.0], grid, ref)
        assert q is not None and np.hypot(*(q - truth[k])) < 0.15 and cc > 0.8
    conf = load_defaults("track")
    conf["progress"] = False
    (s, kind), = track_points(frames, [{"name": "hub", "frame": 0, "px": c0.tolist(), "body": "vehicle",
                                        "radius": 7, "target": "wheel"}], conf, repeats=1).values()
    assert kind == "wheel"
    err = {x.frame: float(np.hypot(x.u - truth[x.frame][0], x.v - truth[x.frame][1])) for x in s}
    print("wheel errors px:", {f: round(e, 3) for f, e in err.items()})
    assert sorted(err) == list(range(n))
    assert max(err.values()) < 0.25
    (s, kind), = track_points(frames, [{"name": "hub", "frame": 0, "px": c0.tolist(), "body": "vehicle",
                                        "radius": 7, "target": "texture"}], conf, repeats=1).values()
    good = [x.frame for x in s if np.hypot(x.u - truth[x.frame][0], x.v - truth[x.frame][1]) < 0.5]
    print("texture: frames within 0.5 px", good)
    assert len(good) < n / 2


def test_bikes_car_hub_wheel_model():
    """bikes (real, 25 fps, H.264): the car hub (rim ~9 x 31 px, a fence bar across its lower edge in frame 16)
    tracked as target wheel from its pick in frame 18 (one run), on frames 14-26: a row in every visible annotated
    frame (16-22), none in the occluded frame 25 (polar correlation there below wheel_min_ncc), RMS <= the
    picking noise + 0.3 px over frames 17-22 and 0 identity errors. Frame 16 is not held to it: every centre model
    tried (texture, wheel; trimmed or sector-robust) puts the hub there 2.2-3 px below the pick, and the rim's
    unoccluded top edge says the pick is ~1.75 px high (tests/data/real/README.md)."""
    d = bench.load_picks("bikes")
    p = d["points"]["car_hub"]
    v = open_video(ROOT / d["clip"])
    f_lo, f_hi = 14, 27
    f0 = int(p["start_frame"])
    conf = load_defaults("track")
    conf["progress"] = False
    (s, kind), = track_points([v.frames[f] for f in range(f_lo, f_hi)],
                              [{"name": "hub", "frame": f0 - f_lo, "px": p["picks"][str(f0)], "body": p["body"],
                                "radius": p["template_radius_px"], "target": "wheel"}], conf, repeats=1).values()
    assert kind == "wheel"
    rows = {x.frame + f_lo: (x.u, x.v) for x in s}
    late = {f: uv for f, uv in p["visibility"].items() if f_lo <= int(f) < f_hi and f != "16"}
    sc = bench.score_point({**p, "visibility": late}, rows, d["fps"])
    print(f"bikes car_hub (wheel): rows at {sorted(rows)}; 17-22 RMS {sc['rms_px']:.2f} px, max {sc['max_px']:.2f}; "
          f"frame 16 error {np.hypot(*(np.subtract(rows.get(16, (np.nan, np.nan)), p['picks']['16']))):.2f} px")
    assert all(f in rows for f in range(16, 23))
    assert 25 not in rows
    assert sc["visible"] == 6 and not sc["identity_errors"]
    assert sc["rms_px"] <= sc["picking_noise_px"] + 0.3
    assert set(s.lost.values()) <= set(LOST_REASONS)
