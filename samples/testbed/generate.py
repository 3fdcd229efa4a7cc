"""Write one test-bed case folder from a variant name and a seed.

    python -m samples.testbed.generate VARIANT --seed 0 --out DIR

DIR gets video.mp4 (H.264 via PyAV, or MJPEG), case.json (what a user would know, in the project's
case format: the declared model, which lacks the variant's effect) and truth.json (every true
value: per-frame capture times and container timestamps, speed at impact, g, the effect's
parameters, per-frame world and pixel positions and visibility of every point).

Image formation is independent of the equations diagnose fits: the scene is rendered by MuJoCo
(samples/testbed/scene.py); lens distortion is a remap of the ideal render through the variant's
model (division, equidistant fisheye, or Brown-Conrady forms); a rolling shutter composes each
band of BAND_ROWS rows from a render at that band's time; frame timing comes from a clock model
(drop runs, duplicates, jitter written as the container's timestamps). Deterministic: the same
(variant, seed) gives the same bytes (single-threaded x264, seeded noise).
"""

from __future__ import annotations

import argparse
import hashlib
import sys
from fractions import Fraction
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from samples.testbed.scene import Scene  # noqa: E402
from samples.testbed.variants import VARIANTS, Variant  # noqa: E402
from vidrecon.outputs import dumps_json, write_bytes_atomic  # noqa: E402

GENERATOR_VERSION = "testbed-1"
W, H = 640, 360
BAND_ROWS = 6  # rolling shutter: rows rendered at one time (truth uses the band's time exactly)
PTS_PER_S = 90000  # container time base
PICK_SIGMA_PX = 0.5
NOISE_SIGMA = 2.0
EDGE_PX = 14  # static targets nearer the image edge than this are left out
FLOOR_Z = 0.0  # floor targets: their black disc centre is at z = 0 (the floor surface is 3 mm below, see scene.py)


# ------------------------------------------------------------------------------------------------
# layouts (world geometry; every static target has surveyed world coordinates)
# ------------------------------------------------------------------------------------------------
STAGED_MARKERS = {"P0": (-0.6, 0.55), "P1": (-1.5, 0.8), "P2": (-3.3, 0.82), "Q1": (-2.3, 0.42), "Q2": (-3.0, 0.6)}


def layout_for(v: Variant) -> dict:
    """Scene geometry of variant `v`'s kind: camera, vehicle, static targets, ball."""
    if v.kind == "cctv":
        static = {}
        for x in (0.5, 2.5, 4.5, 6.5):
            for y in (-0.6, 4.6):
                static[f"z{x:g}_{y:g}".replace(".", "p").replace("-", "m")] = ("floor", (x, y, FLOOR_Z), (0, 0, 1))
        for x in (-1.5, 3.5, 8.5):
            static[f"g{x:g}".replace(".", "p").replace("-", "m")] = ("floor", (x, -3.0, FLOOR_Z), (0, 0, 1))
        return {
            "camera_pos": (3.5, -9.0, 6.0), "camera_target": (3.5, 2.0, 0.0), "f_px": 500.0, "wall_y": 40.0,
            "poles": [], "static": static,
            "vehicle": {"y": 0.65, "width_m": 1.75, "extent_local_m": ((-4.4, 0.0), (0.18, 1.45)),
                        "pitch_centre_local_m": (-2.2, 0.5), "marker_kind": "hub",
                        "markers_local_m": {"hub_rear": (-3.55, 0.31), "hub_front": (-0.85, 0.31)},
                        "front0_m": -4.6, "bob": False},
            "ball": None,
        }
    vy = -0.85
    static = {}
    if v.scale_bar:  # a bar hung above the vehicle's path, in the vehicle markers' plane
        static = {"s1": ("board", (-0.5, vy - 0.003, 1.7), (0, -1, 0)),
                  "s2": ("board", (1.5, vy - 0.003, 1.7), (0, -1, 0))}
        poles = []
    else:
        for n, (x, y) in {"a1": (-1.5, -2.2), "a2": (1.0, -2.2), "a3": (3.5, -2.2), "a4": (5.5, -2.2),
                          "n1": (0.0, -5.0), "n2": (2.0, -5.0), "n3": (4.0, -5.0)}.items():
            static[n] = ("floor", (x, y, FLOOR_Z), (0, 0, 1))
        poles = [(-2.6, 1.0, 2.6), (6.8, 1.0, 2.3)]
        for i, z in enumerate((1.3, 1.8, 2.3)):
            static[f"lp{i + 1}"] = ("pole", (-2.6, 1.0 - 0.003, z), (0, -1, 0))
        for i, z in enumerate((0.5, 1.0, 1.5, 2.0)):
            static[f"rp{i + 1}"] = ("pole", (6.8, 1.0 - 0.003, z), (0, -1, 0))
        for i, (x, z) in enumerate([(-6.0, 4.3), (2.0, 4.3), (10.0, 4.3), (-3.0, 3.0), (7.0, 3.0), (-6.5, 6.2),
                                    (10.5, 6.2), (2.0, 6.6), (-7.0, 1.2), (11.0, 1.2)]):
            static[f"w{i + 1}"] = ("wall", (x, 8.0 - 0.003, z), (0, -1, 0))
    side30 = v.kind == "side30"
    return {
        "camera_pos": (2.0, -9.0, 1.2 if side30 else 1.5), "camera_target": (2.0, 0.0, 1.2 if side30 else 0.7),
        "f_px": 550.0, "wall_y": 8.0, "poles": poles, "static": static,
        "vehicle": {"y": vy, "width_m": 1.7, "extent_local_m": ((-4.2, 0.0), (0.22, 1.0)),
                    "pitch_centre_local_m": (-1.6, 0.5), "marker_kind": "vehicle", "markers_local_m": STAGED_MARKERS,
                    "front0_m": None, "bob": True},
        "ball": {"radius_m": 0.06, "y": vy - 0.003 if side30 else vy - 0.3, "local_m": (0.3, 1.15)} if v.ball else None,
    }


# ------------------------------------------------------------------------------------------------
# motion: vehicle, ball, camera as functions of time
# ------------------------------------------------------------------------------------------------
class Motion:
    def __init__(self, v: Variant, lay: dict):
        self.v, self.lay = v, lay
        veh = lay["vehicle"]
        self.t_imp = v.impact_frame / v.fps
        self.pc = np.array(veh["pitch_centre_local_m"], float)
        if veh["front0_m"] is None:  # the front reaches x = 2.37 at the impact
            self.front0 = 2.37 - v.speed_mps * self.t_imp
        else:
            self.front0 = veh["front0_m"]
        self.bob = veh["bob"]

    def vehicle(self, t):
        """Pitch centre world (x, y, z) and pitch (rad, about +Y, nose-down positive) at t (s)."""
        v = self.v
        x = self.front0 + self.pc[0] + v.speed_mps * t
        z = self.pc[1] + (0.003 * np.sin(2 * np.pi * 2.0 * t + 0.4) if self.bob else 0.0)
        th = np.radians(0.2) * np.sin(2 * np.pi * 1.3 * t + 0.3) if self.bob else 0.0
        if v.extra.get("surge_m"):  # a fore-aft oscillation no effect in the library models
            x += v.extra["surge_m"] * np.sin(2 * np.pi * v.extra["surge_hz"] * t)
        if v.brake:
            dt = max(0.0, t - self.t_imp - v.brake["onset_after_impact_s"])
            x -= 0.5 * v.brake["decel_mps2"] * dt**2
            th += np.radians(1.5) * (1 - np.exp(-dt / 0.08)) ** 2
            z -= 0.02 * (1 - np.exp(-dt / 0.08)) ** 2
        return np.array([x, self.lay["vehicle"]["y"], z]), float(th)

    def local_to_world(self, t, ab, dy=0.0):
        from samples.testbed.scene import rot_y

        p, th = self.vehicle(t)
        return p + rot_y(th) @ np.array([ab[0] - self.pc[0], dy, ab[1] - self.pc[1]])

    def ball(self, t):
        """Ball centre world (3,) at t: carried ahead of the vehicle front until the impact, then
        ballistic under g (no drag)."""
        b = self.lay["ball"]
        y = b["y"]
        if t <= self.t_imp:
            w = self.local_to_world(t, b["local_m"])
            return np.array([w[0], y, w[2]])
        h = 1e-6
        w0 = self.local_to_world(self.t_imp, b["local_m"])
        v0 = (self.local_to_world(self.t_imp + h, b["local_m"]) - self.local_to_world(self.t_imp - h, b["local_m"])) / (
            2 * h)
        vx, vz = v0[0] + self.v.ball_velocity_mps[0], v0[2] + self.v.ball_velocity_mps[1]
        tau = t - self.t_imp
        vy = self.v.extra.get("ball_vy_mps", 0.0)  # depth velocity after release (+Y, away from the camera)
        return np.array([w0[0] + vx * tau, y + vy * tau, w0[2] + vz * tau - 0.5 * self.v.g_mps2 * tau**2])

    def camera(self, t):
        """(R world->camera (OpenCV rows: right, down, forward), position (3,)) at t."""
        c0 = np.array(self.lay["camera_pos"], float)
        z = np.array(self.lay["camera_target"], float) - c0
        z /= np.linalg.norm(z)
        x = np.cross(z, [0, 0, 1.0])
        x /= np.linalg.norm(x)
        R = np.stack([x, np.cross(z, x), z])
        return R, c0 + np.asarray(self.v.camera_velocity_mps, float) * t

    def state(self, t):
        p, th = self.vehicle(t)
        R, c = self.camera(t)
        s = {"vehicle_pos": p, "vehicle_pitch": th, "camera_R": R, "camera_pos": c}
        if self.lay["ball"]:
            s["ball_pos"] = self.ball(t)
        return s

    def point(self, name, t):
        """World position of track point `name` at t."""
        veh = self.lay["vehicle"]
        if name in veh["markers_local_m"]:
            return self.local_to_world(t, veh["markers_local_m"][name], dy=-0.003)
        if name == "ball":
            return self.ball(t)
        return np.array(self.lay["static"][name][1], float)


# ------------------------------------------------------------------------------------------------
# lens models (normalised coordinates): forward (ideal -> distorted) and inverse
# ------------------------------------------------------------------------------------------------
def lens_forward(lens, xu):
    """Ideal normalised (N, 2) -> distorted normalised (N, 2) under `lens`."""
    if not lens:
        return xu
    x, y = xu[:, 0], xu[:, 1]
    r = np.hypot(x, y)
    m = lens["model"]
    if m == "brown":
        k1, k2, k3 = lens.get("k1", 0.0), lens.get("k2", 0.0), lens.get("k3", 0.0)
        p1, p2 = lens.get("p1", 0.0), lens.get("p2", 0.0)
        r2 = r * r
        rad = 1 + k1 * r2 + k2 * r2**2 + k3 * r2**3
        return np.column_stack([x * rad + 2 * p1 * x * y + p2 * (r2 + 2 * x * x),
                                y * rad + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y])
    if m == "division":  # r_u = r_d / (1 + k r_d^2)  ->  k r_u r_d^2 - r_d + r_u = 0
        k = lens["k"]
        with np.errstate(invalid="ignore", divide="ignore"):
            rd = np.where(r > 1e-12, (1 - np.sqrt(1 - 4 * k * r * r)) / (2 * k * np.maximum(r, 1e-12)), r)
    elif m == "equidistant":
        rd = np.arctan(r)
    else:
        raise ValueError(f"lens model {m!r}")
    s = np.where(r > 1e-12, rd / np.maximum(r, 1e-12), 1.0)
    return xu * s[:, None]


def lens_inverse(lens, xd):
    """Distorted normalised (N, 2) -> ideal normalised (N, 2)."""
    if not lens:
        return xd
    m = lens["model"]
    r = np.hypot(xd[:, 0], xd[:, 1])
    if m == "division":
        return xd / (1 + lens["k"] * r * r)[:, None]
    if m == "equidistant":
        s = np.where(r > 1e-12, np.tan(r) / np.maximum(r, 1e-12), 1.0)
        return xd * s[:, None]
    xu = xd.copy()  # Brown: fixed-point iterations, checked by the residual below
    for _ in range(60):
        e = lens_forward(lens, xu) - xd
        xu = xu - e
    if np.max(np.abs(lens_forward(lens, xu) - xd)) > 1e-9:
        raise RuntimeError("lens inverse did not converge")
    return xu


# ------------------------------------------------------------------------------------------------
# clock model
# ------------------------------------------------------------------------------------------------
def clock(v: Variant, rng) -> dict:
    """Source frames recorded, their capture times (s from the first frame) and container
    timestamps (integer pts in 1/PTS_PER_S)."""
    n = v.frames
    drops, dups = [], []
    lo, hi = 8, n - 10
    if v.drop_runs:
        start = int(rng.integers(lo, hi - sum(v.drop_runs) - 6))
        for run in v.drop_runs:
            drops += list(range(start, start + run))
            start += run + 6
    if v.drop_next_to_dup:
        j = int(rng.integers(lo, hi))
        drops, dups = [j], [j + 1]
    n_src = n + len(drops) - len(dups)
    src = []
    for i in range(n_src):
        if i in drops:
            continue
        src.append(i)
        if i in dups:
            src.append(i)
    src = src[:n]
    t = np.array(src, float) / v.fps
    rate = v.container_fps or v.fps
    if v.jitter_frac:
        t = t + rng.uniform(-v.jitter_frac, v.jitter_frac, len(t)) / v.fps
        t[0] = 0.0
        pts = np.rint(t * PTS_PER_S).astype(int)
        t = pts / PTS_PER_S  # truth = what the container says, exactly
    else:
        pts = np.rint(np.arange(len(src)) * PTS_PER_S / rate).astype(int)  # the recorder hides drops
    # a duplicate repeats the previous capture (same image, same instant)
    for k in range(1, len(src)):
        if src[k] == src[k - 1]:
            t[k] = t[k - 1]
    return {"src": src, "t_s": t, "pts": pts, "drops": drops, "dups": dups, "container_fps": rate}


# ------------------------------------------------------------------------------------------------
# rendering
# ------------------------------------------------------------------------------------------------
class Imager:
    """Ideal MuJoCo render (+ rolling-shutter bands) -> lens remap -> grey float image (W x H)."""

    def __init__(self, v: Variant, lay: dict, motion: Motion):
        import cv2

        self.cv2, self.v, self.motion = cv2, v, motion
        self.f = lay["f_px"]
        self.cx, self.cy = (W - 1) / 2, (H - 1) / 2
        if v.lens and v.readout:
            raise ValueError("a lens and a rolling shutter in one variant are not supported")
        if v.lens:
            uu, vv = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
            xd = np.column_stack([(uu.ravel() - self.cx) / self.f, (vv.ravel() - self.cy) / self.f])
            xu = lens_inverse(v.lens, xd)
            su, sv = xu[:, 0] * self.f, xu[:, 1] * self.f
            pad_x = int(np.ceil(max(-su.min() - self.cx, su.max() - self.cx) - self.cx)) + 4
            pad_y = int(np.ceil(max(-sv.min() - self.cy, sv.max() - self.cy) - self.cy)) + 4
            pad_x, pad_y = max(pad_x, 0), max(pad_y, 0)
            self.canvas = (W + 2 * pad_x, H + 2 * pad_y)
            ccx, ccy = self.cx + pad_x, self.cy + pad_y
            self.map = ((su + ccx).reshape(H, W).astype(np.float32), (sv + ccy).reshape(H, W).astype(np.float32))
            self.scene = Scene(lay, self.canvas, self.f, (ccx, ccy))
        else:
            self.canvas, self.map = (W, H), None
            self.scene = Scene(lay, self.canvas, self.f, (self.cx, self.cy))

    def row_time(self, t, row):
        """Exposure time of image row `row` (int or array) in the frame at t (s)."""
        v = self.v
        if not v.readout:
            return t + 0 * np.asarray(row, float)
        band = (np.asarray(row) // BAND_ROWS) * BAND_ROWS
        mid = band + (np.minimum(band + BAND_ROWS, H) - band - 1) / 2
        k = mid if v.readout == "top_down" else (H - 1) - mid
        return t + v.line_time_s * k

    def frame(self, t):
        v = self.v
        if not v.readout:
            img = self.scene.render(self.motion.state(t))
        else:
            img = np.zeros((H, W), np.float32)
            for r0 in range(0, H, BAND_ROWS):
                r1 = min(r0 + BAND_ROWS, H)
                img[r0:r1] = self.scene.render(self.motion.state(float(self.row_time(t, r0))), r0, r1)
        if self.map is not None:
            img = self.cv2.remap(img, self.map[0], self.map[1], self.cv2.INTER_LINEAR,
                                 borderMode=self.cv2.BORDER_REPLICATE)
        return img

    def project(self, t, world):
        """Pixel (2,) where world point (3,) is seen in the frame at t (no rolling shutter)."""
        R, c = self.motion.camera(t)
        pc = R @ (np.asarray(world, float) - c)
        xu = (pc[:2] / pc[2])[None]
        xd = lens_forward(self.v.lens, xu)[0]
        return np.array([self.f * xd[0] + self.cx, self.f * xd[1] + self.cy]), pc[2]

    def seen(self, name, t):
        """(pixel, exposure time) of point `name` in the frame at t: with a rolling shutter, the
        fixed point of row -> time -> position (iterated to 1e-6 px)."""
        p, _ = self.project(t, self.motion.point(name, t))
        if not self.v.readout:
            return p, t
        for _ in range(8):
            tr = float(self.row_time(t, int(np.clip(np.floor(p[1] + 0.5), 0, H - 1))))
            p, _ = self.project(tr, self.motion.point(name, tr))
        return p, tr


# ------------------------------------------------------------------------------------------------
# encoding
# ------------------------------------------------------------------------------------------------
def encode(path: Path, frames, pts, rate: float, codec: str, crf: int):
    """Write grey uint8 frames with integer timestamps `pts` (1/PTS_PER_S) to an MP4 via PyAV;
    single-threaded (same bytes every run)."""
    import av

    tmp = path.with_name(path.name + ".part.mp4")
    with av.open(str(tmp), "w", format="mp4") as out:
        out.metadata["comment"] = f"vidrecon test bed {GENERATOR_VERSION}"
        if codec == "h264":
            s = out.add_stream("libx264", rate=Fraction(rate).limit_denominator(1001))
            s.pix_fmt = "yuv420p"
            s.options = {"crf": str(crf), "preset": "medium", "threads": "1"}
            fmt_in = "gray"
        elif codec == "mjpeg":
            s = out.add_stream("mjpeg", rate=Fraction(rate).limit_denominator(1001))
            s.pix_fmt = "yuvj420p"
            s.options = {"q:v": "3", "threads": "1"}
            fmt_in = "gray"
        else:
            raise ValueError(f"codec {codec!r}")
        s.width, s.height = W, H
        s.thread_count = 1
        s.codec_context.time_base = Fraction(1, PTS_PER_S)
        s.time_base = Fraction(1, PTS_PER_S)
        for im, p in zip(frames, pts):
            vf = av.VideoFrame.from_ndarray(np.ascontiguousarray(im), format=fmt_in)
            vf.pts = int(p)
            vf.time_base = Fraction(1, PTS_PER_S)
            for pkt in s.encode(vf):
                out.mux(pkt)
        for pkt in s.encode():
            out.mux(pkt)
    tmp.replace(path)


# ------------------------------------------------------------------------------------------------
def _r(p):
    return [round(float(p[0]), 2), round(float(p[1]), 2)]


def variant_digest(name: str, seed: int) -> str:
    """Identifies a render: generator version, variant fields, seed (for caches)."""
    v = VARIANTS[name]
    return hashlib.sha256(f"{GENERATOR_VERSION}|{name}|{seed}|{v!r}".encode()).hexdigest()[:16]


def generate(name: str, seed: int, out, progress=False) -> Path:
    """Render variant `name` with `seed` into folder `out` (video.mp4, case.json, truth.json); returns out."""
    if name not in VARIANTS:
        raise KeyError(f"variant {name!r}: not in samples/testbed/variants.py ({', '.join(VARIANTS)})")
    v = VARIANTS[name]
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng([seed, int(hashlib.sha256(name.encode()).hexdigest()[:8], 16)])
    lay = layout_for(v)
    mo = Motion(v, lay)
    im = Imager(v, lay, mo)
    clk = clock(v, rng)
    times = clk["t_s"]
    n = len(times)

    # which points: vehicle markers, ball, static targets inside the image in frame 0
    veh_names = list(lay["vehicle"]["markers_local_m"])
    static = {}
    for s_name, (kind, w, _) in lay["static"].items():
        p, z = im.project(0.0, w)
        if z > 0 and EDGE_PX <= p[0] <= W - 1 - EDGE_PX and EDGE_PX <= p[1] <= H - 1 - EDGE_PX:
            static[s_name] = kind
    names = veh_names + (["ball"] if lay["ball"] else []) + list(static)

    truth_pts = {nm: {"world": [], "px": [], "visible": [], "t_exposure_s": []} for nm in names}
    frames = []
    rendered = {}
    for k, t in enumerate(times):
        key = clk["src"][k]
        if key not in rendered:  # a duplicate re-uses the image (fresh sensor noise below)
            rendered = {key: im.frame(float(t))}
        img = rendered[key] + rng.normal(0, NOISE_SIGMA, (H, W)).astype(np.float32)
        frames.append(np.clip(np.rint(img), 0, 255).astype(np.uint8))
        st = mo.state(float(t))
        for nm in names:
            p, te = im.seen(nm, float(t))
            w = mo.point(nm, te)
            inside = 3 <= p[0] <= W - 4 and 3 <= p[1] <= H - 4
            vis = bool(inside and im.scene.visible(mo.state(te) if v.readout else st, w, nm))
            d = truth_pts[nm]
            d["world"].append([float(c) for c in w])
            d["px"].append([float(p[0]), float(p[1])])
            d["visible"].append(vis)
            d["t_exposure_s"].append(float(te))
        if progress and (k % 20 == 0 or k == n - 1):
            print(f"{name} seed {seed}: rendered {k + 1}/{n}", file=sys.stderr)
    im.scene.close()
    crf = v.crf if v.crf is not None else (18 if v.kind == "staged" else 23)
    encode(out / "video.mp4", frames, clk["pts"], clk["container_fps"], v.codec, crf)

    # ------------------------------------------------------------------ truth
    h = 1e-5
    ref = "hub_front" if v.kind == "cctv" else "P0"
    t_ref = mo.t_imp if v.kind != "cctv" else 0.0
    vel = (mo.point(ref, t_ref + h) - mo.point(ref, t_ref - h)) / (2 * h)
    R0, c0 = mo.camera(0.0)
    truth = {
        "generator": GENERATOR_VERSION, "variant": name, "seed": seed, "kind": v.kind, "effect": v.effect,
        "note": v.note, "variant_fields": {k: val for k, val in v.__dict__.items()},
        "fps": v.fps, "frames": n, "width": W, "height": H,
        "t_s": [float(x) for x in times], "container_pts": [int(x) for x in clk["pts"]],
        "container_time_base_s": 1 / PTS_PER_S, "container_fps": clk["container_fps"],
        "recorded_source_frames": clk["src"], "dropped_source_frames": clk["drops"],
        "duplicated_source_frames": clk["dups"],
        "camera": {"fx": lay["f_px"], "fy": lay["f_px"], "cx": im.cx, "cy": im.cy, "lens": v.lens,
                   "R_world_to_camera_frame0": R0.tolist(), "position_frame0_m": c0.tolist(),
                   "velocity_mps": list(v.camera_velocity_mps),
                   "position_per_frame_m": [mo.camera(float(t))[1].tolist() for t in times]},
        "g_mps2": v.g_mps2,
        "points": truth_pts,
    }
    if v.kind == "cctv":
        truth["speed_mps"] = float(vel[0])
    else:
        truth["speed_at_impact_mps"] = float(vel[0])
        truth["impact_frame"] = v.impact_frame
        truth["t_impact_s"] = mo.t_imp
    if v.readout:
        truth["rolling_shutter_s_per_row"] = v.line_time_s if v.readout == "top_down" else -v.line_time_s
        truth["rolling_shutter_band_rows"] = BAND_ROWS
    if v.brake:
        truth["brake"] = dict(v.brake)
    if v.declared_fps:
        truth["declared_fps"] = v.declared_fps
    if v.extra:
        truth["extra"] = dict(v.extra)

    # ------------------------------------------------------------------ the case: what a user knows
    def pick(nm):
        vis = np.array(truth_pts[nm]["visible"])
        if not vis.any():
            return None
        f = int(np.flatnonzero(vis)[0])
        return f, _r(np.array(truth_pts[nm]["px"][f]) + rng.normal(0, PICK_SIGMA_PX, 2))

    refs = []
    for nm in static:
        pk = pick(nm)
        if pk:
            refs.append({"name": nm, "world": [round(float(c), 4) for c in lay["static"][nm][1]], "frame": pk[0],
                         "px": pk[1]})
    case = {"video": "video.mp4"}
    if v.kind == "staged":
        case["fps"] = v.fps
        case["camera"] = {"fx": lay["f_px"], "fy": lay["f_px"], "cx": im.cx, "cy": im.cy, "dist": [0, 0, 0, 0, 0]}
    if v.declared_fps:
        case["fps"] = v.declared_fps
    if v.scale_bar:
        case["calibration"] = {"method": "scale_bar", "points": ["s1", "s2"]}
    case["reference_points"] = refs
    track = []
    if v.kind == "cctv":
        pk = pick("hub_front")
        track.append({"name": "hub_front", "frame": pk[0], "px": pk[1],
                      "plane": [0, 0, 1, lay["vehicle"]["markers_local_m"]["hub_front"][1]], "body": "vehicle",
                      "target": "auto", "template_radius_px": 10})
    else:
        plane_y = round(lay["vehicle"]["y"] - 0.003, 4)
        for nm in veh_names:
            pk = pick(nm)
            track.append({"name": nm, "frame": pk[0], "px": pk[1], "plane": [0, 1, 0, plane_y], "body": "vehicle"})
        if lay["ball"]:
            pk = pick("ball")
            track.append({"name": "ball", "frame": pk[0], "px": pk[1], "plane": [0, 1, 0, lay["ball"]["y"]],
                          "body": "free"})
        if not v.scale_bar:
            for nm, kind in static.items():
                pk = pick(nm)
                if pk is None:
                    continue
                w = lay["static"][nm][1]
                plane = [0, 0, 1, FLOOR_Z] if kind == "floor" else [0, 1, 0, round(float(w[1]), 4)]
                track.append({"name": f"s_{nm}", "frame": pk[0], "px": pk[1], "plane": plane, "body": "static"})
                truth_pts[f"s_{nm}"] = truth_pts[nm]
    case["track"] = track
    if v.kind != "cctv":
        case["vehicle"] = {"reference": "P0", "pitch_pair": ["P1", "P2"], "check_points": ["Q1", "Q2"],
                           "profile": "generic_sedan", "reference_in_profile_m": [0.6, 0.55]}
        case["impact_frame"] = v.impact_frame
    case["notes"] = f"vidrecon test bed {GENERATOR_VERSION}: variant {name}, seed {seed} ({v.note})"
    truth["digest"] = variant_digest(name, seed)
    write_bytes_atomic(out / "truth.json", dumps_json(truth).encode())
    write_bytes_atomic(out / "case.json", dumps_json(case).encode())
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("variant", choices=sorted(VARIANTS))
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True)
    a = p.parse_args(argv)
    print(generate(a.variant, a.seed, a.out, progress=True))


if __name__ == "__main__":
    main()
