"""The test bed's 3-D scene, rendered by MuJoCo's own renderer (`mujoco.Renderer`, MUJOCO_GL=egl).

World frame: X along vehicle travel, Z up, Y lateral (right-handed), metres, seconds.
The scene is an MJCF model: a floor and a far wall, two poles, static circular targets (a black
disc on a white disc) on the floor, the poles and the wall, a box vehicle carrying five targets on
its near side (P0, P1, P2, Q1, Q2 as the staged cases use; CCTV-like: two wheel hubs), and a dark
ball (the free body). Moving parts are mocap bodies whose poses are set per render time; the
camera is the model's camera 0, posed per render time (rotation and translation).

Image formation here is MuJoCo's rasteriser (4x multisampling), not `vidrecon.camera.Camera`:
the intrinsics are set through the MJCF camera's `focalpixel` / `principalpixel` /
`sensorsize`, checked against an OpenCV pinhole (pixel centres at integer coordinates, the
principal point at ((W-1)/2, (H-1)/2)) in tests/test_testbed.py.
"""

from __future__ import annotations

import os

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

# target radii (m): white disc, black disc
TARGET_R = {"vehicle": (0.075, 0.045), "hub": (0.16, 0.07), "floor": (0.13, 0.075), "pole": (0.07, 0.04),
            "wall": (0.25, 0.14), "board": (0.07, 0.04)}
GREY = {"floor": 0.42, "wall": 0.78, "vehicle": 0.62, "pole": 0.85, "ball": 0.06}


def _rgba(g):
    return f"{g:.3f} {g:.3f} {g:.3f} 1"


def _disc(name, pos, normal, r_white, r_black, body_offset=None):
    """Two thin cylinders facing `normal` (unit, towards the camera side): white ring, black centre.
    The black face is 2.5 mm off the surface; `pos` is the black disc's centre (its world point)."""
    n = np.asarray(normal, float)
    # cylinder axis (local z) along n: zaxis attribute
    p = np.asarray(pos, float)
    pw = p - n * 0.0015
    return (f'<geom name="{name}_w" type="cylinder" size="{r_white:.4f} 0.001" pos="{pw[0]:.5f} {pw[1]:.5f} '
            f'{pw[2]:.5f}" zaxis="{n[0]:g} {n[1]:g} {n[2]:g}" rgba="1 1 1 1" material="matte"/>\n'
            f'<geom name="{name}" type="cylinder" size="{r_black:.4f} 0.0005" pos="{p[0]:.5f} {p[1]:.5f} '
            f'{p[2]:.5f}" zaxis="{n[0]:g} {n[1]:g} {n[2]:g}" rgba="0 0 0 1" material="matte"/>\n')


def build_mjcf(layout: dict, canvas: tuple, focal_px: float, principal_offset_px=(0.0, 0.0)) -> str:
    """MJCF of the scene `layout` (from `layout_*`) with a camera of `canvas` = (W, H) px and focal
    length `focal_px` (px); `principal_offset_px` shifts the principal point (see Scene)."""
    W, H = canvas
    s = []
    s.append('<mujoco model="vidrecon_testbed">')
    s.append(f'<visual><global offwidth="{W}" offheight="{H}"/><quality offsamples="4"/>'
             '<headlight ambient="0.55 0.55 0.55" diffuse="0.45 0.45 0.45" specular="0 0 0"/>'
             '<rgba haze="0.7 0.7 0.7 1"/><map znear="0.01" zfar="200"/></visual>')
    s.append('<asset><material name="matte" specular="0" shininess="0" reflectance="0"/></asset>')
    s.append("<worldbody>")
    # the floor surface 3 mm below z = 0: floor targets (black disc centre at z = 0) sit on it without z-fighting
    s.append(f'<geom name="floor" type="plane" pos="0 0 -0.003" size="80 80 0.1" rgba="{_rgba(GREY["floor"])}" '
             'material="matte"/>')
    wy = layout["wall_y"]
    s.append(f'<geom name="wall" type="box" pos="0 {wy + 0.1:.3f} 10" size="80 0.1 10" rgba="{_rgba(GREY["wall"])}" '
             'material="matte"/>')
    for k, (px_, py_, h) in enumerate(layout["poles"]):
        s.append(f'<geom name="pole{k}" type="box" pos="{px_:.3f} {py_ + 0.04:.3f} {h / 2:.3f}" '
                 f'size="0.06 0.04 {h / 2:.3f}" rgba="{_rgba(GREY["pole"])}" material="matte"/>')
    for name, (kind, w, normal) in layout["static"].items():
        s.append(_disc(name, w, normal, *TARGET_R[kind]))
    fx = fy = focal_px
    s.append(f'<camera name="cam" pos="0 0 0" resolution="{W} {H}" sensorsize="{W / 1000:.6f} {H / 1000:.6f}" '
             f'focalpixel="{fx:.6f} {fy:.6f}" principalpixel="{principal_offset_px[0]:.6f} '
             f'{principal_offset_px[1]:.6f}"/>')
    # vehicle: a box whose body frame is the pitch centre; near side at local y = 0 (world y = vehicle_y)
    v = layout["vehicle"]
    (a0, a1), (b0, b1) = v["extent_local_m"]
    pc = v["pitch_centre_local_m"]
    ca, cb = (a0 + a1) / 2 - pc[0], (b0 + b1) / 2 - pc[1]
    s.append('<body name="vehicle" mocap="true" pos="0 0 -5">')
    s.append(f'<geom name="vehicle_box" type="box" pos="{ca:.4f} {v["width_m"] / 2:.4f} {cb:.4f}" '
             f'size="{(a1 - a0) / 2:.4f} {v["width_m"] / 2:.4f} {(b1 - b0) / 2:.4f}" rgba="{_rgba(GREY["vehicle"])}" '
             'material="matte"/>')
    kind = v["marker_kind"]
    for name, (a, b) in v["markers_local_m"].items():
        s.append(_disc(name, (a - pc[0], -0.003, b - pc[1]), (0, -1, 0), *TARGET_R[kind]))
    s.append("</body>")
    if layout.get("ball"):
        s.append(f'<body name="ball" mocap="true" pos="0 0 -5"><geom name="ball" type="sphere" '
                 f'size="{layout["ball"]["radius_m"]:.4f}" rgba="{_rgba(GREY["ball"])}" material="matte"/></body>')
    s.append("</worldbody></mujoco>")
    return "\n".join(s)


def quat_pitch(th):
    """MuJoCo quaternion (w, x, y, z) of a rotation by th (rad) about +Y."""
    return np.array([np.cos(th / 2), 0.0, np.sin(th / 2), 0.0])


def rot_y(th):
    c, s = np.cos(th), np.sin(th)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


class Scene:
    """One MuJoCo model + renderer for a canvas (W, H) px; `render(state, rows=None)` gives grey
    float images (0..255). A band of rows [r0, r1) is rendered with a camera of height r1 - r0 whose
    principal point is moved so that its rows are those rows of the full canvas."""

    def __init__(self, layout: dict, canvas: tuple, focal_px: float, principal_px: tuple):
        import mujoco

        self.mj = mujoco
        self.layout, self.canvas, self.f = layout, tuple(canvas), float(focal_px)
        self.cx, self.cy = principal_px  # of the full canvas (OpenCV convention)
        self._models = {}

    def _model(self, h, r0):
        """Model, data and renderer for bands of h rows (one per band height: compiling a model and
        opening a GL context is slow), with the principal point set for the band starting at row r0."""
        if h not in self._models:
            W, _ = self.canvas
            m = self.mj.MjModel.from_xml_string(build_mjcf(self.layout, (W, h), self.f))
            self._models[h] = (m, self.mj.MjData(m), self.mj.Renderer(m, h, W))
        m, d, r = self._models[h]
        W = self.canvas[0]
        # MuJoCo: principalpixel (px) = (cx - (W-1)/2, (h-1)/2 - cy_band) in OpenCV terms (checked in
        # tests/test_testbed.py); model units are px * sensorsize / resolution = px / 1000
        m.cam_intrinsic[0, 2] = (self.cx - (W - 1) / 2) / 1000.0
        m.cam_intrinsic[0, 3] = ((h - 1) / 2 - (self.cy - r0)) / 1000.0
        return m, d, r

    def set_state(self, m, d, state):
        mj = self.mj
        R_cv, c = state["camera_R"], state["camera_pos"]
        xmat = np.column_stack([R_cv[0], -R_cv[1], -R_cv[2]])  # MuJoCo camera: x right, y up, looks along -z
        q = np.zeros(4)
        mj.mju_mat2Quat(q, xmat.ravel())
        m.cam_pos[0], m.cam_quat[0] = c, q
        vid = m.body("vehicle").mocapid[0]
        d.mocap_pos[vid] = state["vehicle_pos"]
        d.mocap_quat[vid] = quat_pitch(state["vehicle_pitch"])
        if self.layout.get("ball"):
            d.mocap_pos[m.body("ball").mocapid[0]] = state["ball_pos"]
        mj.mj_kinematics(m, d)
        mj.mj_camlight(m, d)

    def render(self, state, r0=0, r1=None):
        H = self.canvas[1]
        r1 = H if r1 is None else r1
        m, d, r = self._model(r1 - r0, r0)
        self.set_state(m, d, state)
        r.update_scene(d, camera="cam")
        rgb = r.render().astype(np.float32)
        return rgb @ np.array([0.299, 0.587, 0.114], np.float32)

    def visible(self, state, world, geom_name):
        """True when the ray from the camera to `world` first hits geom `geom_name` (or nothing
        before it)."""
        m, d, _ = self._model(self.canvas[1], 0)
        self.set_state(m, d, state)
        c = np.asarray(state["camera_pos"], float)
        vec = np.asarray(world, float) - c
        dist = np.linalg.norm(vec)
        gid = np.array([-1], np.int32)
        hit = self.mj.mj_ray(m, d, c, vec / dist, None, 1, -1, gid)
        if hit < 0:
            return True
        name = self.mj.mj_id2name(m, self.mj.mjtObj.mjOBJ_GEOM, int(gid[0]))
        return name in (geom_name, f"{geom_name}_w") or hit >= dist - 0.004

    def close(self):
        for _, _, r in self._models.values():
            r.close()
        self._models.clear()
