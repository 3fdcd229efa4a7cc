"""Pinhole camera with OpenCV distortion, world<->pixel mapping and back-projection onto planes.

Pose convention (OpenCV): X_cam = R @ X_world + t, camera x right, y down, z forward.
Pixels: OpenCV convention, origin at the centre of the top-left pixel.
Distortion: OpenCV [k1, k2, p1, p2, k3] or the rational [k1, k2, p1, p2, k3, k4, k5, k6] (lens
"brown"), or the equidistant fisheye (lens "equidistant": a ray at angle theta from the optical
axis lands at radius f theta_d, theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4
theta^8), OpenCV's fisheye model, dist[:4] = k1..k4).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from vidrecon.errors import VidreconError

LENSES = ("brown", "equidistant")


def distort_normalized(xn, dist) -> np.ndarray:
    """OpenCV radial-tangential model (5 coefficients, or 8 with the rational k4..k6) on ideal
    normalised coordinates (N,2) -> distorted (N,2)."""
    d = np.zeros(8)
    src = np.asarray(dist, float).ravel()[:8]
    d[: src.size] = src
    k1, k2, p1, p2, k3, k4, k5, k6 = d
    x, y = xn[:, 0], xn[:, 1]
    r2 = x * x + y * y
    radial = (1 + k1 * r2 + k2 * r2**2 + k3 * r2**3) / (1 + k4 * r2 + k5 * r2**2 + k6 * r2**3)
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return np.column_stack([xd, yd])


def _on_plane(o, d, plane) -> np.ndarray:
    """Points (N,3) where rays from o along unit directions d (N,3) meet plane [nx, ny, nz, d] (world m)."""
    plane = np.asarray(plane, float)
    n, d0 = plane[:3], plane[3]
    denom = d @ n
    if np.any(np.abs(denom) < 1e-6):
        raise VidreconError(f"plane {plane.tolist()} is parallel to the line of sight of some pixels")
    s = (d0 - o @ n) / denom
    return o + s[:, None] * d


def _theta_d(theta, k):
    t2 = theta * theta
    return theta * (1 + t2 * (k[0] + t2 * (k[1] + t2 * (k[2] + t2 * k[3]))))


def fisheye_distort(xn, dist) -> np.ndarray:
    """Equidistant fisheye (OpenCV's cv2.fisheye model, k1..k4 = dist[:4]) on ideal normalised
    coordinates (N,2) -> distorted normalised (N,2)."""
    k = np.zeros(4)
    src = np.asarray(dist, float).ravel()[:4]
    k[: src.size] = src
    r = np.hypot(xn[:, 0], xn[:, 1])
    th = np.arctan(r)
    s = np.where(r > 1e-12, _theta_d(th, k) / np.where(r > 1e-12, r, 1.0), 1.0)
    return xn * s[:, None]


def fisheye_undistort(xd, dist) -> np.ndarray:
    """Inverse of fisheye_distort: distorted normalised (N,2) -> ideal normalised (N,2) (Newton on
    theta, to 1e-15 rad)."""
    k = np.zeros(4)
    src = np.asarray(dist, float).ravel()[:4]
    k[: src.size] = src
    rd = np.hypot(xd[:, 0], xd[:, 1])
    th = rd.copy()
    for _ in range(30):
        t2 = th * th
        f = _theta_d(th, k) - rd
        df = 1 + t2 * (3 * k[0] + t2 * (5 * k[1] + t2 * (7 * k[2] + t2 * 9 * k[3])))
        step = f / df
        th = th - step
        if np.all(np.abs(step) < 1e-15):
            break
    s = np.where(rd > 1e-12, np.tan(th) / np.where(rd > 1e-12, rd, 1.0), 1.0)
    return xd * s[:, None]


@dataclass
class Camera:
    fx: float
    fy: float
    cx: float
    cy: float
    dist: np.ndarray = field(default_factory=lambda: np.zeros(5))
    rvec: np.ndarray = field(default_factory=lambda: np.zeros(3))
    tvec: np.ndarray = field(default_factory=lambda: np.zeros(3))
    width: int | None = None
    height: int | None = None
    lens: str = "brown"  # "brown" (OpenCV radial-tangential) | "equidistant" (fisheye, dist[:4] = k1..k4)

    def __post_init__(self):
        if self.lens not in LENSES:
            raise VidreconError(f"camera.lens: '{self.lens}' is not one of {', '.join(LENSES)}")
        src = np.asarray(self.dist if self.dist is not None else [], float).ravel()
        if src.size > 8:
            raise VidreconError(
                f"camera.dist: {src.size} coefficients; the OpenCV model has 5 (k1 k2 p1 p2 k3) or 8 (+ k4 k5 k6)"
            )
        d = np.zeros(8 if src.size > 5 else 5)
        d[: src.size] = src
        self.dist = d
        self.rvec = np.asarray(self.rvec, float).reshape(3)
        self.tvec = np.asarray(self.tvec, float).reshape(3)

    # --- construction -------------------------------------------------------------------
    @classmethod
    def look_at(cls, fx, fy, cx, cy, position, target, up=(0, 0, 1), dist=None, width=None, height=None):
        """Camera at `position` (world m) looking at `target`, image-up along world `up`."""
        c = np.asarray(position, float)
        z = np.asarray(target, float) - c
        z /= np.linalg.norm(z)
        x = np.cross(z, np.asarray(up, float))
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        R = np.stack([x, y, z])
        rvec, _ = cv2.Rodrigues(R)
        return cls(fx, fy, cx, cy, dist=dist, rvec=rvec.ravel(), tvec=-R @ c, width=width, height=height)

    @classmethod
    def from_dict(cls, d: dict):
        pose = d.get("pose", {})
        return cls(d["fx"], d["fy"], d["cx"], d["cy"], dist=d.get("dist", []),
                   rvec=pose.get("rvec", [0, 0, 0]), tvec=pose.get("tvec", [0, 0, 0]),
                   width=d.get("width"), height=d.get("height"), lens=d.get("lens", "brown"))

    def to_dict(self) -> dict:
        R = self.R
        return {
            "fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy,
            "dist": self.dist.tolist(), "width": self.width, "height": self.height,
            **({"lens": self.lens} if self.lens != "brown" else {}),
            "pose": {"rvec": self.rvec.tolist(), "tvec": self.tvec.tolist(), "R": R.tolist(),
                     "position_m": self.position.tolist()},
        }

    # --- geometry ---------------------------------------------------------------------
    @property
    def K(self):
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])

    @property
    def R(self):
        return cv2.Rodrigues(self.rvec)[0]

    @property
    def position(self):
        """Camera centre in world metres."""
        return -self.R.T @ self.tvec

    def project(self, world) -> np.ndarray:
        """World points (N,3) m -> pixels (N,2), with distortion."""
        world = np.asarray(world, float).reshape(-1, 3)
        if self.lens == "equidistant":
            pc = world @ self.R.T + self.tvec
            xd = fisheye_distort(pc[:, :2] / pc[:, 2:3], self.dist)
            return xd * [self.fx, self.fy] + [self.cx, self.cy]
        px, _ = cv2.projectPoints(world, self.rvec, self.tvec, self.K, self.dist)
        return px.reshape(-1, 2)

    def depth(self, world) -> np.ndarray:
        """Distance along the optical axis (m) of world points (N,3)."""
        world = np.asarray(world, float).reshape(-1, 3)
        return (world @ self.R.T + self.tvec)[:, 2]

    def undistort_normalized(self, px) -> np.ndarray:
        """Pixels (N,2) -> ideal normalised image coordinates (N,2) (distortion removed)."""
        px = np.asarray(px, float).reshape(-1, 1, 2)
        if self.lens == "equidistant":
            return fisheye_undistort((px.reshape(-1, 2) - [self.cx, self.cy]) / [self.fx, self.fy], self.dist)
        if not np.any(self.dist):
            out = (px.reshape(-1, 2) - [self.cx, self.cy]) / [self.fx, self.fy]
            return out
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)
        xn = cv2.undistortPoints(px, self.K, self.dist, R=np.eye(3), P=np.eye(3), criteria=crit).reshape(-1, 2)
        # Newton polish so that distort(xn) reproduces the pixel to ~1e-9 px even for strong lenses
        target = (px.reshape(-1, 2) - [self.cx, self.cy]) / [self.fx, self.fy]
        h = 1e-7
        for _ in range(4):
            f0 = distort_normalized(xn, self.dist) - target
            jx = (distort_normalized(xn + [h, 0], self.dist) - target - f0) / h
            jy = (distort_normalized(xn + [0, h], self.dist) - target - f0) / h
            det = jx[:, 0] * jy[:, 1] - jy[:, 0] * jx[:, 1]
            dx = (jy[:, 1] * f0[:, 0] - jy[:, 0] * f0[:, 1]) / det
            dy = (-jx[:, 1] * f0[:, 0] + jx[:, 0] * f0[:, 1]) / det
            xn = xn - np.column_stack([dx, dy])
        return xn

    def rays(self, px):
        """Pixels (N,2) -> (origin (3,), unit directions (N,3)) in world coordinates."""
        n = self.undistort_normalized(px)
        d_cam = np.column_stack([n, np.ones(len(n))])
        d = d_cam @ self.R  # R^T applied to each row
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        return self.position, d

    def backproject_to_plane(self, px, plane) -> np.ndarray:
        """Pixels (N,2) -> world points (N,3) on plane n.X = d (plane = [nx, ny, nz, d])."""
        o, d = self.rays(px)
        return _on_plane(o, d, plane)

    def backproject_to_planes(self, pxs, planes) -> list[np.ndarray]:
        """backproject_to_plane for several pixel sets (each (N_i,2)) and their planes, with one
        undistortion of all pixels (the same numbers as one call per set)."""
        pxs = [np.asarray(p, float).reshape(-1, 2) for p in pxs]
        if not pxs:
            return []
        o, d = self.rays(np.vstack(pxs))
        ends = np.cumsum([len(p) for p in pxs])[:-1]
        return [_on_plane(o, di, pl) for di, pl in zip(np.split(d, ends), planes)]

    def plane_grazing_deg(self, plane, at_world) -> float:
        """Angle (deg) between the line of sight to `at_world` and the plane: 0 = seen edge-on."""
        n = np.asarray(plane[:3], float)
        v = np.asarray(at_world, float) - self.position
        v /= np.linalg.norm(v)
        return float(np.degrees(np.arcsin(abs(v @ n) / np.linalg.norm(n))))

    def mm_per_px(self, plane, at_world) -> float:
        """World displacement (mm) on `plane` at `at_world` for a 1 px image displacement (worst axis)."""
        p0 = self.project(at_world)[0]
        pts = self.backproject_to_plane(np.array([p0, p0 + [1, 0], p0 + [0, 1]]), plane)
        return 1000.0 * max(np.linalg.norm(pts[1] - pts[0]), np.linalg.norm(pts[2] - pts[0]))
