"""Scale-only calibrations that assume a plane facing the camera (fronto-parallel).

`scale_bar`: two reference points a known distance apart in a plane facing the camera (a metre
stick, as in Tracker or Kinovea): image and plane are related by a similarity (scale, rotation,
shift).

`two_pair`: seed 000 Appendix B. Two pairs of ground points 1 m apart along X, a1-a2 at y = 0 and
a3-a4 at y = 0.75. The points b1, b2 on the image lines a1-a3 and a2-a4 at the lateral position of
the tracked plane (the vehicle side) give the scale there: |b1 b2| px per metre. The paper
interpolates ("linear", default: b = a1 + lam (a3 - a1), lam = y_plane / 0.75, i.e. the pixel
scale varies linearly with y); "projective" uses the vanishing point of the two lines instead
(exact for a pinhole camera; reported alongside so the two can be compared).

Both are returned as an ordinary pinhole `Camera` whose optical axis is perpendicular to the
plane, so every later stage (back-projection, Monte Carlo over the covariance) works unchanged:
on the plane the camera reproduces the similarity exactly. Its focal length is the case's (when
the intrinsics are known), else estimated from the two pairs' scales (two_pair), else nominal
(scale_bar): points off the plane are then not calibrated and a warning says so.

Pixels: OpenCV convention. World: metres. Angles in radians.
"""
from __future__ import annotations

import cv2
import numpy as np

from vidrecon.camera import Camera
from vidrecon.errors import VidreconError

EZ = np.array([0.0, 0.0, 1.0])


def _unit(v):
    return np.asarray(v, float) / np.linalg.norm(v)


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def frontal_camera(plane, X1, X2, p1, p2, size, f_px, cx, cy, dist=None, toward=None) -> Camera:
    """Pinhole camera looking perpendicularly at `plane` ([a,b,c,d], a x + b y + c z = d) that maps
    the world points X1, X2 (on the plane, m) to the ideal (undistorted) pixels p1, p2 exactly.

    f_px: focal length (px); the camera stands f_px / scale metres from the plane. `toward`: a
    unit world direction the optical axis should point along (sign of the plane normal); None:
    the camera is above a non-vertical plane, and for a vertical plane on the side that keeps
    world +Z closest to image-up (the smallest roll)."""
    n = _unit(plane[:3])
    d0 = float(plane[3]) / np.linalg.norm(plane[:3])
    X1, X2, p1, p2 = (np.asarray(a, float) for a in (X1, X2, p1, p2))
    e = X2 - X1
    L = float(np.linalg.norm(e))
    s = float(np.linalg.norm(p2 - p1)) / L  # px per metre on the plane
    D = f_px / s
    phi_img = np.arctan2(*(p2 - p1)[::-1])
    best = None
    for zc in (n, -n):
        if toward is not None and zc @ toward <= 0:
            continue
        up = EZ - (EZ @ n) * n
        horizontal = np.linalg.norm(up) < 0.5  # plane within 30 deg of horizontal
        if horizontal:
            if toward is None and zc @ EZ >= 0:
                continue  # camera above the plane, looking down
            yc0 = _unit(np.cross(zc, _unit(e)))  # any in-plane axis; the roll takes care of it
        else:
            yc0 = -_unit(up)
        xc0 = np.cross(yc0, zc)
        phi0 = np.arctan2(e @ yc0, e @ xc0)
        rho = _wrap(phi_img - phi0)
        if best is None or abs(rho) < abs(best[1]):
            best = (zc, rho, xc0, yc0)
    zc, rho, xc0, yc0 = best
    xc = np.cos(rho) * xc0 - np.sin(rho) * yc0
    yc = np.sin(rho) * xc0 + np.cos(rho) * yc0
    Q = X1 - ((p1[0] - cx) / s) * xc - ((p1[1] - cy) / s) * yc
    Q = Q - ((Q @ n) - d0) * n  # exactly on the plane
    C = Q - D * zc
    R = np.stack([xc, yc, zc])
    rvec = cv2.Rodrigues(R)[0].ravel()
    w, h = size
    return Camera(f_px, f_px, cx, cy, dist=dist, rvec=rvec, tvec=-R @ C, width=w, height=h)


def on_plane(plane, X, name, what):
    n = np.asarray(plane[:3], float)
    dist = abs(float(n @ X - plane[3]) / np.linalg.norm(n))
    if dist > 0.005:
        raise VidreconError(f"calibration: {what}: reference point {name} {np.round(X, 4).tolist()} is "
                            f"{1000 * dist:.0f} mm off the plane {np.round(plane, 4).tolist()} the scale applies in; "
                            "give calibration.plane through the bar (or move the bar's world coordinates onto it)")


def scale_bar(world, px_ideal, names, plane, size, f_px, cx, cy, dist=None):
    """The `scale_bar` camera from two reference points on `plane`. Returns (camera, info)."""
    for X, nm in zip(world, names):
        on_plane(plane, X, nm, "scale_bar")
    L = float(np.linalg.norm(world[1] - world[0]))
    if L < 1e-3:
        raise VidreconError(f"calibration.points: {names[0]} and {names[1]} are at the same world position")
    lp = float(np.linalg.norm(px_ideal[1] - px_ideal[0]))
    if lp < 5.0:
        raise VidreconError(f"calibration.points: {names[0]} and {names[1]} are only {lp:.1f} px apart in the image: "
                            "the scale would be meaningless; use a longer bar")
    cam = frontal_camera(plane, world[0], world[1], px_ideal[0], px_ideal[1], size, f_px, cx, cy, dist)
    return cam, {"scale_px_per_m": lp / L, "bar_length_m": L, "bar_length_px": lp}


def two_pair_geometry(world, names):
    """Checks the two pairs form a rectangle; returns (e along the pairs, e_perp, L, T)."""
    A1, A2, A3, A4 = world
    e, e2 = A2 - A1, A4 - A3
    L, L2 = np.linalg.norm(e), np.linalg.norm(e2)
    if min(L, L2) < 1e-3:
        raise VidreconError("calibration.pairs: a pair's two points are at the same world position")
    if abs(L - L2) > 0.002:
        raise VidreconError(f"calibration.pairs: the pairs must be equally long: {names[0]}-{names[1]} is {L:.3f} m, "
                            f"{names[2]}-{names[3]} is {L2:.3f} m")
    e = e / L
    if np.degrees(np.arccos(min(1.0, abs(e @ e2) / L2))) > 1.0 or e @ e2 < 0:
        raise VidreconError(f"calibration.pairs: {names[0]}->{names[1]} and {names[2]}->{names[3]} must point the same "
                            "way (parallel, within 1 deg)")
    o = A3 - A1
    if abs(o @ e) > 0.01:
        raise VidreconError(f"calibration.pairs: {names[2]} must lie straight across from {names[0]} "
                            f"({names[0]}->{names[2]} perpendicular to {names[0]}->{names[1]}); it is "
                            f"{100 * (o @ e):.1f} cm along")
    T = float(np.linalg.norm(o))
    if T < 0.05:
        raise VidreconError("calibration.pairs: the two pairs are at the same place; they must be apart across the "
                            "line of sight")
    return e, o / T, float(L), T


def _interp_projective(a, b, V, lam):
    """Image of the line point at fraction lam from a (lam=0) to b (lam=1) under perspective, the
    line's vanishing point being V (homogeneous 3-vector)."""
    if abs(V[2]) <= 1e-12 * np.linalg.norm(V[:2]):
        return a + lam * (b - a)
    v = V[:2] / V[2]
    k = float((b - a) @ (v - b)) / float((v - b) @ (v - b))
    return (a + k * lam * v) / (1 + k * lam)


def two_pair_points(px, lam, interpolation):
    """b1, b2 (ideal px) from a1..a4 picks (4,2) at fraction lam across from a1-a2 to a3-a4."""
    a1, a2, a3, a4 = px
    if interpolation == "linear":
        return a1 + lam * (a3 - a1), a2 + lam * (a4 - a2)
    h = lambda p: np.array([p[0], p[1], 1.0])  # noqa: E731
    V = np.cross(np.cross(h(a1), h(a3)), np.cross(h(a2), h(a4)))
    return _interp_projective(a1, a3, V, lam), _interp_projective(a2, a4, V, lam)


def two_pair(world, px_ideal, names, plane, size, f_known, cx, cy, dist=None, interpolation="linear"):
    """The `two_pair` camera (seed 000 Appendix B) for `plane`. Returns (camera, info)."""
    e, ep, L, T = two_pair_geometry(world, names)
    n = _unit(plane[:3])
    d0 = float(plane[3]) / np.linalg.norm(plane[:3])
    if abs(n @ ep) < np.cos(np.radians(10)):
        raise VidreconError("calibration.plane: two_pair measures in a plane parallel to the pairs "
                            f"({names[0]}->{names[1]}) and facing across them ({names[0]}->{names[2]}); the plane "
                            f"{np.round(plane, 4).tolist()} is not")
    A1, A2 = world[0], world[1]
    t = (d0 - n @ A1) / (n @ ep)  # lateral position of the plane, from the a1-a2 line (m)
    lam = t / T
    b1, b2 = two_pair_points(px_ideal, lam, interpolation)
    s0 = np.linalg.norm(px_ideal[1] - px_ideal[0]) / L
    s1 = np.linalg.norm(px_ideal[3] - px_ideal[2]) / L
    # the camera sits on the side of the nearer (longer in the image) pair, looking across
    toward = ep if s0 >= s1 else -ep
    f_est = None
    if abs(s0 - s1) > 1e-3 * max(s0, s1):
        near, far = max(s0, s1), min(s0, s1)
        D_near = far * T / (near - far)
        f_est = near * D_near
    w, h = size
    if f_known is not None:
        f, f_src = f_known, "case intrinsics"
    elif f_est is not None and 0.2 * max(w, h) < f_est < 20 * max(w, h):
        f, f_src = f_est, "from the two pairs' scales"
    else:
        f, f_src = float(max(w, h)), "nominal (the pairs' scales do not determine it)"
    B1, B2 = A1 + t * ep, A2 + t * ep
    cam = frontal_camera(plane, B1, B2, b1, b2, size, f, cx, cy, dist, toward=toward)
    s = float(np.linalg.norm(b2 - b1)) / L
    other = "projective" if interpolation == "linear" else "linear"
    ob1, ob2 = two_pair_points(px_ideal, lam, other)
    s_other = float(np.linalg.norm(ob2 - ob1)) / L
    info = {"scale_px_per_m": s, "interpolation": interpolation, "lambda": float(lam), "plane_offset_m": float(t),
            "pair_scales_px_per_m": [float(s0), float(s1)], "b1_px": b1.tolist(), "b2_px": b2.tolist(),
            "focal_px": float(f), "focal_source": f_src,
            f"scale_px_per_m_{other}": s_other,
            "scale_difference_pct": 100 * (s_other - s) / s}
    return cam, info
