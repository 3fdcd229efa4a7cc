"""Refinement of selected camera parameters by Levenberg-Marquardt (scipy) or pycolmap, and the
parameter covariance at the solution (Gauss-Newton, residual variance from the fit).

Parameters by name (PARAMS): f (one focal length, square pixels), fx, fy, cx, cy (px), k1, k2, p1,
p2, k3 (OpenCV distortion; an equidistant lens: k1 its first fisheye coefficient), rx, ry, rz
(Rodrigues, rad), tx, ty, tz (m); X_cam = R X_world + t.
"""
from __future__ import annotations

import cv2
import numpy as np
from scipy.optimize import least_squares

from vidrecon.camera import Camera
from vidrecon.errors import VidreconError

PARAMS = ("f", "fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3", "rx", "ry", "rz", "tx", "ty", "tz")


POSE = ["rx", "ry", "rz", "tx", "ty", "tz"]


def pack_camera(cam: Camera):
    return {"f": (cam.fx + cam.fy) / 2, "fx": cam.fx, "fy": cam.fy, "cx": cam.cx, "cy": cam.cy,
            "k1": cam.dist[0], "k2": cam.dist[1], "p1": cam.dist[2], "p2": cam.dist[3], "k3": cam.dist[4],
            "rx": cam.rvec[0], "ry": cam.rvec[1], "rz": cam.rvec[2], "tx": cam.tvec[0], "ty": cam.tvec[1],
            "tz": cam.tvec[2]}


def unpack_camera(vals: dict, base: Camera) -> Camera:
    fx, fy = vals["fx"], vals["fy"]
    dist = [vals.get(k, base.dist[i]) for i, k in enumerate(("k1", "k2", "p1", "p2", "k3"))] + list(base.dist[5:])
    return Camera(fx, fy, vals.get("cx", base.cx), vals.get("cy", base.cy), dist=dist,
                  rvec=[vals.get("rx", base.rvec[0]), vals.get("ry", base.rvec[1]), vals.get("rz", base.rvec[2])],
                  tvec=[vals.get("tx", base.tvec[0]), vals.get("ty", base.tvec[1]), vals.get("tz", base.tvec[2])],
                  width=base.width, height=base.height, lens=base.lens)


def camera_with(cam: Camera, free, x) -> Camera:
    """`cam` with the parameters named in `free` set to `x` ("f": one focal for square pixels)."""
    vals = {**pack_camera(cam), **dict(zip(free, x))}
    if "f" in free:
        vals["fx"] = vals["fy"] = vals["f"]
    return unpack_camera(vals, cam)


def jacobian(fun, x0, rel=1e-6):
    """Central-difference Jacobian of fun at x0."""
    x0 = np.asarray(x0, float)
    f0 = fun(x0)
    J = np.empty((len(f0), len(x0)))
    for i in range(len(x0)):
        h = rel * max(1.0, abs(x0[i]))
        xp, xm = x0.copy(), x0.copy()
        xp[i] += h
        xm[i] -= h
        J[:, i] = (fun(xp) - fun(xm)) / (2 * h)
    return J


def covariance_at(cam: Camera, world, px, free):
    """Parameter covariance (Gauss-Newton, residual variance from the fit) at the camera `cam`.

    Returns (residuals (N,2) px, covariance (P,P), sigma_px)."""
    free = [p for p in PARAMS if p in free]
    x0 = np.array([pack_camera(cam)[p] for p in free], float)
    res = cam.project(world) - px
    dof = max(1, 2 * len(world) - len(free))
    sigma2 = float(np.sum(res**2) / dof)
    J = jacobian(lambda x: camera_with(cam, free, x).project(world).ravel(), x0)
    try:
        cov = np.linalg.inv(J.T @ J) * sigma2
    except np.linalg.LinAlgError:
        cov = np.full((len(free), len(free)), np.nan)
    return res, cov, float(np.sqrt(sigma2))


def refine(cam: Camera, world, px, free: list[str]):
    """Levenberg-Marquardt (scipy) on reprojection error over the parameters named in `free`.

    Returns (camera, residuals (N,2) px, covariance (P,P), free (ordered), sigma_px)."""
    free = [p for p in PARAMS if p in free]
    x0 = np.array([pack_camera(cam)[p] for p in free], float)

    def fun(x):
        return (camera_with(cam, free, x).project(world) - px).ravel()

    r = least_squares(fun, x0, method="lm", x_scale="jac", xtol=1e-12, ftol=1e-12, gtol=1e-12, max_nfev=2000)
    out = camera_with(cam, free, r.x)
    res, cov, sigma = covariance_at(out, world, px, free)
    return out, res, cov, free, sigma


def _colmap_model(cam: Camera, dist_free):
    """pycolmap camera model name and parameter vector for `cam` (COLMAP pixel convention)."""
    d = cam.dist
    square = abs(cam.fx - cam.fy) <= 1e-9 * cam.fx
    cx, cy = cam.cx + 0.5, cam.cy + 0.5  # COLMAP: origin at the top-left corner of the top-left pixel
    if set(dist_free) - {"k1", "k2"}:
        raise VidreconError(f"calibration.refine: pycolmap refines k1 or k1 and k2 only (the case asks for "
                            f"{', '.join(dist_free)}): use \"refine\": \"scipy\"")
    if dist_free and not square:
        raise VidreconError("calibration.refine: pycolmap's radial models need square pixels (fx = fy); "
                            "use \"refine\": \"scipy\"")
    if not dist_free and np.any(d):
        if d[4] != 0:
            raise VidreconError("calibration.refine: pycolmap has no model with a fixed k3; use \"refine\": \"scipy\"")
        return "OPENCV", [cam.fx, cam.fy, cx, cy, d[0], d[1], d[2], d[3]]
    if np.any(d[2:]) or ("k2" not in dist_free and d[1] != 0):
        raise VidreconError("calibration.refine: the fixed distortion terms do not fit pycolmap's radial models; "
                            "use \"refine\": \"scipy\"")
    if "k2" in dist_free or d[1] != 0:
        return "RADIAL", [cam.fx, cx, cy, d[0], d[1]]
    if "k1" in dist_free or d[0] != 0:
        return "SIMPLE_RADIAL", [cam.fx, cx, cy, d[0]]
    return ("SIMPLE_PINHOLE", [cam.fx, cx, cy]) if square else ("PINHOLE", [cam.fx, cam.fy, cx, cy])


def refine_pycolmap(cam: Camera, world, px, free: list[str], max_iterations: int = 500):
    """Non-linear refinement of pose (+ focal length, + radial distortion) with pycolmap's
    `refine_absolute_pose` (Ceres), plain least squares (Cauchy loss scale 1e6 px).

    Same return as `refine`; the covariance is computed from the same Jacobian as there."""
    # lazy import: pycolmap is optional (scipy refinement otherwise)
    import pycolmap

    free = [p for p in PARAMS if p in free]
    if {"fx", "fy", "cx", "cy"} & set(free):
        raise VidreconError("calibration.refine: pycolmap refines one focal length with the principal point fixed; "
                            "use \"refine\": \"scipy\" (or fix_principal_point = true)")
    if not set(POSE) <= set(free):
        raise VidreconError("calibration.refine: pycolmap always refines the full pose")
    dist_free = [p for p in free if p in ("k1", "k2", "p1", "p2", "k3")]
    model, params = _colmap_model(cam, dist_free)
    pc = pycolmap.Camera.create_from_model_name(0, model, float(cam.fx), int(cam.width), int(cam.height))
    pc.params = np.asarray(params, float)
    pose = pycolmap.Rigid3d(pycolmap.Rotation3d(cam.R), cam.tvec.astype(float))
    opts = pycolmap.AbsolutePoseRefinementOptions()
    opts.refine_focal_length = "f" in free
    opts.refine_extra_params = bool(dist_free)
    opts.loss_function_scale = 1e6
    opts.gradient_tolerance = 1e-12
    opts.max_num_iterations = max_iterations
    r = pycolmap.refine_absolute_pose(pose, np.asarray(px, float) + 0.5, np.asarray(world, float),
                                      np.ones(len(world), bool), pc, opts)
    if r is None:
        raise VidreconError("calibration.refine: pycolmap's refinement did not converge; try \"refine\": \"scipy\"")
    R = np.asarray(r["cam_from_world"].rotation.matrix())
    t = np.asarray(r["cam_from_world"].translation, float)
    p = np.asarray(pc.params, float)
    out = Camera(cam.fx, cam.fy, cam.cx, cam.cy, dist=cam.dist.copy(), rvec=cv2.Rodrigues(R)[0].ravel(), tvec=t,
                 width=cam.width, height=cam.height)
    if model in ("SIMPLE_RADIAL", "RADIAL", "SIMPLE_PINHOLE"):
        out.fx = out.fy = float(p[0])
        if model != "SIMPLE_PINHOLE":
            out.dist[0] = p[3]
        if model == "RADIAL":
            out.dist[1] = p[4]
    res, cov, sigma = covariance_at(out, world, px, free)
    return out, res, cov, free, sigma
