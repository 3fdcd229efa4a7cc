"""Stage `calibrate`: camera intrinsics, distortion and pose from reference points.

Reads the case (reference points with world coordinates in metres and their pixel picks),
refines each pick to the target's sub-pixel centre in its frame, and solves with the method the
case names in "calibration": {"method": ...} (default auto):
  - `pnp`: intrinsics known (case `camera`): PnP (IPPE when the points are coplanar);
  - `homography`: >= 4 coplanar points, intrinsics unknown: homography -> focal length (square
    pixels, principal point at the image centre) -> pose, so points on other planes are reached;
  - `dlt`: >= 6 non-coplanar points, intrinsics unknown: DLT-11 -> focal and pose;
  each then refined by Levenberg-Marquardt (scipy) or by pycolmap (`"refine": "pycolmap"`) over
  pose, focal length (when unknown) and radial distortion (when asked for, or chosen by BIC /
  F-test when `"distortion": "auto"` and the points are enough);
  - `scale_bar` and `two_pair` (seed 000 Appendix B): scale-only methods assuming a plane facing
    the camera (vidrecon/frontal.py).
Writes calibration.json: camera (intrinsics, distortion, pose), per-point residuals (px) and
their pattern, parameter covariance (for the uncertainty of every derived metre), warnings
(outliers, radial trends, degenerate geometry, edge-on planes) and, for each tracked point's
plane, the world size of one pixel there and the calibration's own contribution (mm).
"""
from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np
from scipy import stats
from scipy.optimize import least_squares

from vidrecon import frontal
from vidrecon.camera import Camera
from vidrecon.case import load_case
from vidrecon.config import stage_config
from vidrecon.errors import VidreconError
from vidrecon.outputs import provenance, write_json_atomic
from vidrecon.subpixel import refine_point, smooth
from vidrecon.video import open_video

PARAMS = ("f", "fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3", "rx", "ry", "rz", "tx", "ty", "tz")
POSE = ["rx", "ry", "rz", "tx", "ty", "tz"]
METHODS = ("auto", "scale_bar", "two_pair", "homography", "pnp", "dlt")
MIN_POINTS = {"scale_bar": 2, "two_pair": 4, "homography": 4, "pnp": 4, "dlt": 6}
DISTORTION_MODELS = {"none": [], "k1": ["k1"], "k1k2": ["k1", "k2"], "k1k2k3": ["k1", "k2", "k3"],
                     "full": ["k1", "k2", "p1", "p2", "k3"]}
AUTO_CANDIDATES = ("none", "k1", "k1k2")
# fewest points for a distortion model to be considered by the automatic selection
AUTO_MIN_POINTS = {"none": 0, "k1": 6, "k1k2": 8}

FRONTAL_ASSUMPTION = ("fronto-parallel: the plane {plane} is assumed perpendicular to the optical axis, so image and "
                      "plane differ by a similarity (one scale). A plane tilted by t degrees shortens lengths along the "
                      "tilt by 1 - cos t (0.4 % at 5 deg, 1.5 % at 10 deg), and the scale changes across the plane with "
                      "the depth (a point 10 % nearer is 10 % too large). Neither is in the stated uncertainty.")


# --------------------------------------------------------------------------------------------
# geometry helpers
# --------------------------------------------------------------------------------------------
def plane_fit(world):
    """Best plane through points (N,3): (unit normal, rms distance m, singular values)."""
    c = world.mean(0)
    u, s, vt = np.linalg.svd(world - c)
    n = vt[2]
    return n, float(np.sqrt(np.mean(((world - c) @ n) ** 2))), s


def is_coplanar(world) -> bool:
    _, rms, s = plane_fit(world)
    return bool(rms < 1e-3 * max(1.0, s[0] / np.sqrt(len(world))))


def check_geometry(world, names, min_points, what):
    """Raise for too few, collinear or clustered reference points."""
    n = len(world)
    if n < min_points:
        raise VidreconError(f"reference_points: {what} needs at least {min_points} picked points, the case has {n} "
                            f"({', '.join(names) or 'none'})")
    if n < 3:
        return
    _, _, s = plane_fit(world)
    span = s[0] / np.sqrt(n)
    if span < 1e-3:
        raise VidreconError("reference_points: all picked points are at the same place")
    if s[1] / s[0] < 0.02:
        raise VidreconError(f"reference_points: the points {', '.join(names)} are collinear (all on one line): "
                            "add points off that line")


def focal_from_homography(H, cx, cy):
    """Focal length (px) from a plane->image homography, square pixels and principal point (cx, cy).

    Uses r1.r2 = 0 and |r1| = |r2| (Zhang 2000 with one view); None when the plane faces the
    camera (the focal length is then unobservable)."""
    T = np.array([[1, 0, -cx], [0, 1, -cy], [0, 0, 1.0]])
    G = T @ H
    h1, h2 = G[:, 0], G[:, 1]
    # each constraint: a * (1/f^2) + b = 0
    a = np.array([h1[0] * h2[0] + h1[1] * h2[1], h1[0] ** 2 + h1[1] ** 2 - h2[0] ** 2 - h2[1] ** 2])
    b = np.array([h1[2] * h2[2], h1[2] ** 2 - h2[2] ** 2])
    scale = np.abs(a).max()
    if scale == 0 or np.abs(b).max() * 1e6 < scale * 1e-12:
        return None
    w = -np.dot(a, b) / np.dot(a, a)
    if w <= 0:
        return None
    return float(1 / np.sqrt(w))


def dlt11(world, px):
    """Direct linear transform: 3x4 projection matrix from >= 6 non-coplanar points."""
    X = np.column_stack([world, np.ones(len(world))])
    rows = []
    for Xi, (u, v) in zip(X, px):
        rows.append(np.concatenate([Xi, np.zeros(4), -u * Xi]))
        rows.append(np.concatenate([np.zeros(4), Xi, -v * Xi]))
    _, _, vt = np.linalg.svd(np.asarray(rows))
    return vt[-1].reshape(3, 4)


def _decompose(P):
    K, R, c = cv2.decomposeProjectionMatrix(P)[:3]
    K = K / K[2, 2]
    return K, R, c


# --------------------------------------------------------------------------------------------
# refinement of selected camera parameters (scipy LM or pycolmap) and its covariance
# --------------------------------------------------------------------------------------------
def _pack(cam: Camera):
    return {"f": (cam.fx + cam.fy) / 2, "fx": cam.fx, "fy": cam.fy, "cx": cam.cx, "cy": cam.cy,
            "k1": cam.dist[0], "k2": cam.dist[1], "p1": cam.dist[2], "p2": cam.dist[3], "k3": cam.dist[4],
            "rx": cam.rvec[0], "ry": cam.rvec[1], "rz": cam.rvec[2], "tx": cam.tvec[0], "ty": cam.tvec[1], "tz": cam.tvec[2]}


def _unpack(vals: dict, base: Camera) -> Camera:
    fx, fy = vals["fx"], vals["fy"]
    dist = [vals.get(k, base.dist[i]) for i, k in enumerate(("k1", "k2", "p1", "p2", "k3"))] + list(base.dist[5:])
    return Camera(fx, fy, vals.get("cx", base.cx), vals.get("cy", base.cy), dist=dist,
                  rvec=[vals.get("rx", base.rvec[0]), vals.get("ry", base.rvec[1]), vals.get("rz", base.rvec[2])],
                  tvec=[vals.get("tx", base.tvec[0]), vals.get("ty", base.tvec[1]), vals.get("tz", base.tvec[2])],
                  width=base.width, height=base.height)


def camera_with(cam: Camera, free, x) -> Camera:
    """`cam` with the parameters named in `free` set to `x` ("f": one focal for square pixels)."""
    vals = {**_pack(cam), **dict(zip(free, x))}
    if "f" in free:
        vals["fx"] = vals["fy"] = vals["f"]
    return _unpack(vals, cam)


def _jacobian(fun, x0, rel=1e-6):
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
    x0 = np.array([_pack(cam)[p] for p in free], float)
    res = cam.project(world) - px
    dof = max(1, 2 * len(world) - len(free))
    sigma2 = float(np.sum(res**2) / dof)
    J = _jacobian(lambda x: camera_with(cam, free, x).project(world).ravel(), x0)
    try:
        cov = np.linalg.inv(J.T @ J) * sigma2
    except np.linalg.LinAlgError:
        cov = np.full((len(free), len(free)), np.nan)
    return res, cov, float(np.sqrt(sigma2))


def refine(cam: Camera, world, px, free: list[str]):
    """Levenberg-Marquardt (scipy) on reprojection error over the parameters named in `free`.

    Returns (camera, residuals (N,2) px, covariance (P,P), free (ordered), sigma_px)."""
    free = [p for p in PARAMS if p in free]
    x0 = np.array([_pack(cam)[p] for p in free], float)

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


# --------------------------------------------------------------------------------------------
# linear solutions, distortion model selection
# --------------------------------------------------------------------------------------------
def resolve_method(method, known, coplanar):
    if method == "auto":
        return "pnp" if known is not None else ("homography" if coplanar else "dlt")
    if method not in METHODS:
        raise VidreconError(f"calibration.method: unknown method '{method}' ({', '.join(METHODS)})")
    return method


def initial_camera(world, px, size, known: Camera | None, method, coplanar, fix_principal_point=True):
    """Linear (closed-form) camera for pnp / homography / dlt. Returns (camera, free params, info)."""
    w, h = size
    info = {}
    if method == "pnp":
        if known is None:
            raise VidreconError("calibration.method: 'pnp' needs known intrinsics: set camera {fx, fy, cx, cy}")
        cam = Camera(known.fx, known.fy, known.cx, known.cy, dist=known.dist, width=w, height=h)
        flag = cv2.SOLVEPNP_IPPE if coplanar else cv2.SOLVEPNP_SQPNP
        ok, rvec, tvec = cv2.solvePnP(world, px, cam.K, cam.dist, flags=flag)
        if not ok:
            raise VidreconError("reference_points: PnP found no pose; check the picks against the world coordinates")
        cam.rvec, cam.tvec = rvec.ravel(), tvec.ravel()
        return cam, list(POSE), info
    if method == "homography":
        if not coplanar:
            raise VidreconError("calibration.method: 'homography' needs coplanar reference points; these are not")
        n, _, _ = plane_fit(world)
        c0 = world.mean(0)
        e1 = world[np.argmax(np.linalg.norm(world - c0, axis=1))] - c0
        e1 -= (e1 @ n) * n
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(n, e1)
        ab = np.column_stack([(world - c0) @ e1, (world - c0) @ e2])
        H, _ = cv2.findHomography(ab, px, 0)
        cx, cy = (known.cx, known.cy) if known is not None else ((w - 1) / 2, (h - 1) / 2)
        if known is not None:
            f = (known.fx + known.fy) / 2
        else:
            f = focal_from_homography(H, cx, cy)
            if f is None:
                raise VidreconError("reference_points: the focal length cannot be found from this plane: it faces the "
                                    "camera squarely (or the points are too few/too close); give camera.fx/fy, or add "
                                    "points off the plane")
        cam = Camera(f, f, cx, cy, dist=known.dist if known is not None else None, width=w, height=h)
        ok, rvec, tvec = cv2.solvePnP(world, px, cam.K, cam.dist, flags=cv2.SOLVEPNP_IPPE)
        cam.rvec, cam.tvec = rvec.ravel(), tvec.ravel()
        info["focal_from_homography_px"] = f
        return cam, list(POSE) + ([] if known is not None else ["f"]), info
    if method == "dlt":
        if coplanar:
            raise VidreconError("calibration.method: 'dlt' needs non-coplanar reference points (use homography)")
        P = dlt11(world, px)
        K, R, t = _decompose(P)
        cx, cy = (w - 1) / 2, (h - 1) / 2
        f = float((abs(K[0, 0]) + abs(K[1, 1])) / 2)
        cam = Camera(f, f, cx, cy, width=w, height=h)
        ok, rvec, tvec = cv2.solvePnP(world, px, cam.K, cam.dist, flags=cv2.SOLVEPNP_SQPNP)
        cam.rvec, cam.tvec = rvec.ravel(), tvec.ravel()
        info["dlt_focal_px"] = f
        info["dlt_principal_point_px"] = [float(K[0, 2]), float(K[1, 2])]
        return cam, list(POSE) + ["f"] + ([] if fix_principal_point else ["cx", "cy"]), info
    raise VidreconError(f"calibration.method: '{method}' is not a least-squares method")


def _radial_reach(cam, px):
    """Largest distance of a reference point from the principal point / half image diagonal."""
    r = np.linalg.norm(px - [cam.cx, cam.cy], axis=1)
    return float(r.max() / (0.5 * np.hypot(cam.width, cam.height)))


def select_distortion(cam0, world, px, base_free, refiner, criterion="ftest", alpha=0.01, min_reach=0.4, bic_margin=2.0):
    """Fit each candidate lens model (none, k1, k1k2) and choose one by sequential F-tests at
    level `alpha` (default) or by BIC (a richer model must lower it by more than `bic_margin`).
    Returns (chosen, fits {model: refine tuple}, table)."""
    n_obs = 2 * len(world)
    reach = _radial_reach(cam0, px)
    fits, table = {}, []
    start = cam0
    for model in AUTO_CANDIDATES:
        free = base_free + DISTORTION_MODELS[model]
        row = {"model": model, "parameters": len(free)}
        if model != "none" and (len(world) < AUTO_MIN_POINTS[model] or n_obs - len(free) < 4):
            row["skipped"] = f"needs at least {AUTO_MIN_POINTS[model]} points"
            table.append(row)
            continue
        if model != "none" and reach < min_reach:
            row["skipped"] = (f"the points reach only {100 * reach:.0f} % of the half-diagonal from the image centre: "
                              "distortion is not observable")
            table.append(row)
            continue
        fit = refiner(start, world, px, free)
        start = fit[0]
        rss = float(np.sum(fit[1] ** 2))
        rss_eff = max(rss, n_obs * 1e-12)
        row.update({"rms_px": float(np.sqrt(rss / len(world))), "rss_px2": rss,
                    "bic": float(n_obs * np.log(rss_eff / n_obs) + len(free) * np.log(n_obs))})
        prev = [m for m in fits]
        if prev:
            p_prev = table[[r["model"] for r in table].index(prev[-1])]
            dp = len(free) - p_prev["parameters"]
            dof = n_obs - len(free)
            F = ((p_prev["rss_px2"] - rss) / dp) / (rss_eff / dof)
            row["f_test_vs"] = prev[-1]
            row["f_statistic"] = float(F)
            row["p_value"] = float(stats.f.sf(F, dp, dof))
        fits[model] = fit
        table.append(row)
    done = [r for r in table if "rss_px2" in r]
    if criterion == "ftest":
        chosen = "none"
        for r in done[1:]:
            if r["p_value"] < alpha:
                chosen = r["model"]
            else:
                break
    elif criterion == "bic":
        # a richer model must lower BIC by more than `bic_margin` (2: "positive evidence", Kass & Raftery 1995)
        chosen, best = "none", done[0]["bic"]
        for r in done[1:]:
            if r["bic"] < best - bic_margin:
                chosen, best = r["model"], r["bic"]
    else:
        raise VidreconError(f"config.calibrate.distortion_criterion: '{criterion}' (bic, ftest)")
    for r in table:
        r["chosen"] = r["model"] == chosen
    return chosen, fits, table


def solve(world, px, size, known: Camera | None, method="auto", distortion="none", fix_principal_point=True,
          refine_with="scipy", criterion="ftest", alpha=0.01):
    """Camera from reference points by least squares. world (N,3) m, px (N,2), size (w, h).

    Returns (camera, residuals (N,2) px, info) with info['covariance'], ['free_parameters'],
    ['sigma_px'] and, for distortion = 'auto', ['distortion_selection']."""
    coplanar = is_coplanar(world)
    info = {"coplanar": coplanar}
    method = resolve_method(method, known, coplanar)
    if method in ("scale_bar", "two_pair"):
        raise VidreconError(f"calibration.method: '{method}' is solved by solve_frontal")
    info["method"] = method
    need = MIN_POINTS[method]
    if len(world) < need:
        raise VidreconError(f"reference_points: calibration ({method}) needs at least {need} picked points, the case "
                            f"has {len(world)}")
    cam0, base_free, extra = initial_camera(world, px, size, known, method, coplanar, fix_principal_point)
    info.update(extra)
    refiner = {"scipy": refine, "pycolmap": refine_pycolmap}.get(refine_with)
    if refiner is None:
        raise VidreconError(f"calibration.refine: unknown refiner '{refine_with}' (scipy, pycolmap)")
    info["refined_with"] = refine_with
    if distortion == "auto":
        chosen, fits, table = select_distortion(cam0, world, px, base_free, refiner, criterion, alpha)
        info["distortion_selection"] = {"criterion": criterion, "alpha": alpha if criterion == "ftest" else None,
                                        "chosen": chosen, "candidates": table}
        info["distortion_model"] = chosen
        cam, res, cov, free, sigma = fits[chosen]
    else:
        if distortion not in DISTORTION_MODELS:
            raise VidreconError(f"calibration.distortion: unknown model '{distortion}' "
                                f"(auto, {', '.join(DISTORTION_MODELS)})")
        free = base_free + DISTORTION_MODELS[distortion]
        if 2 * len(world) <= len(free):
            raise VidreconError(f"reference_points: {len(world)} points are too few to solve {len(free)} camera "
                                f"parameters ({', '.join(free)}); add points or give more intrinsics")
        info["distortion_model"] = distortion
        cam, res, cov, free, sigma = refiner(cam0, world, px, free)
    if cam.depth(world).min() <= 0:
        raise VidreconError("reference_points: solution puts reference points behind the camera; check world coordinates")
    info.update({"free_parameters": free, "covariance": cov, "sigma_px": sigma})
    return cam, res, info


# --------------------------------------------------------------------------------------------
# scale-only methods (fronto-parallel)
# --------------------------------------------------------------------------------------------
def _rvec_near(rvec, ref):
    """The rotation vector equivalent to `rvec` that is closest to `ref` (continuity near pi)."""
    th = np.linalg.norm(rvec)
    if th < 1e-9:
        return rvec
    alt = rvec * (1 - 2 * np.pi / th)
    return alt if np.linalg.norm(alt - ref) < np.linalg.norm(rvec - ref) else rvec


def solve_frontal(method, world, px, names, size, known: Camera | None, plane, sigmas_px, interpolation="linear"):
    """scale_bar / two_pair. world, px, names: the points the method uses, in order (bar: 2,
    pairs: a1 a2 a3 a4). sigmas_px: pick uncertainty per point (px), propagated to the camera.

    Returns (camera, info) with info['covariance'] over info['free_parameters']."""
    w, h = size
    if known is not None:
        f, cx, cy, dist = (known.fx + known.fy) / 2, known.cx, known.cy, known.dist
    else:
        f, cx, cy, dist = float(max(w, h)), (w - 1) / 2, (h - 1) / 2, None
    K = np.array([[f, 0, cx], [0, f, cy], [0, 0, 1.0]])

    def ideal(p):
        if known is None or not np.any(known.dist):
            return np.asarray(p, float)
        return known.undistort_normalized(p) @ K[:2, :2].T + [cx, cy]

    def build(p):
        pi = ideal(p)
        if method == "scale_bar":
            return frontal.scale_bar(world, pi, names, plane, size, f, cx, cy, dist)
        return frontal.two_pair(world, pi, names, plane, size, f if known is not None else None, cx, cy, dist,
                                interpolation)

    cam, info = build(px)
    estimated_f = method == "two_pair" and known is None and info["focal_source"].startswith("from")
    free = (["f"] if estimated_f else []) + list(POSE)
    base = _pack(cam)
    x0 = np.array([base[k] for k in free])

    def theta(p_flat):
        c, _ = build(p_flat.reshape(-1, 2))
        vals = _pack(c)
        r = _rvec_near(np.array([vals["rx"], vals["ry"], vals["rz"]]), x0[-6:-3])
        vals.update(rx=r[0], ry=r[1], rz=r[2])
        return np.array([vals[k] for k in free])

    J = _jacobian(theta, np.asarray(px, float).ravel(), rel=1e-3)  # 0.001 px steps on pixel coordinates
    S = np.diag(np.repeat(np.asarray(sigmas_px, float) ** 2, 2))
    cov = J @ S @ J.T
    info.update({"method": method, "free_parameters": free, "covariance": cov,
                 "focal_nominal": known is None and not estimated_f,
                 "assumption": FRONTAL_ASSUMPTION.format(plane=np.round(plane, 4).tolist())})
    return cam, info


def _default_plane(case, method):
    if "plane" in case.calibration:
        p = np.asarray(case.calibration["plane"], float)
        return p / np.linalg.norm(p[:3]), "calibration.plane"
    if case.vehicle and case.track_point(case.vehicle["reference"]) is not None:
        t = case.track_point(case.vehicle["reference"])
        return t.plane, f"the plane of the vehicle reference {t.name}"
    planes = {tuple(np.round(t.plane, 9)) for t in case.track}
    if len(planes) == 1:
        return np.array(next(iter(planes))), "the tracked points' plane"
    raise VidreconError(f"calibration.plane: {method} needs the plane its scale applies in: set calibration.plane "
                        "[a, b, c, d] (a*x + b*y + c*z = d), e.g. the vehicle side [0, 1, 0, -0.85]")


def _frontal_points(case, method, names):
    """The reference point names a scale-only method uses, in order."""
    cal = case.calibration
    if method == "scale_bar":
        if "points" in cal:
            return list(cal["points"])
        if len(names) == 2:
            return list(names)
        raise VidreconError(f"calibration.points: scale_bar needs the two reference points of the bar, e.g. "
                            f"\"points\": [\"{names[0] if names else 's1'}\", \"{names[1] if len(names) > 1 else 's2'}\"] "
                            f"(the case has {len(names)} picked points)")
    if "pairs" in cal:
        return [cal["pairs"][0][0], cal["pairs"][0][1], cal["pairs"][1][0], cal["pairs"][1][1]]
    default = ["a1", "a2", "a3", "a4"]
    if all(n in {r.name for r in case.reference_points} for n in default):
        return default
    raise VidreconError("calibration.pairs: two_pair needs two pairs of ground points 1 m apart, e.g. "
                        "\"pairs\": [[\"a1\", \"a2\"], [\"a3\", \"a4\"]] (seed 000 Appendix B)")


# --------------------------------------------------------------------------------------------
# quality report
# --------------------------------------------------------------------------------------------
def residual_pattern(cam, px, res, names, conf, used=None):
    """Per-point residual summary: outliers (named), radial trend (uncorrected distortion)."""
    used = np.ones(len(px), bool) if used is None else np.asarray(used, bool)
    warns = []
    norms = np.linalg.norm(res, axis=1)
    out = {"verdict": "random (no pattern)"}
    if not used.any():
        return out, warns
    nu = norms[used]
    med = float(np.median(nu))
    out.update({"rms_px": float(np.sqrt(np.mean(nu**2))), "median_px": med, "max_px": float(nu.max()),
                "largest": [nm for nm, u in zip(names, used) if u][int(np.argmax(nu))]})
    outl = [(nm, r) for nm, r, u in zip(names, norms, used) if u and r > max(conf["outlier_px"], 4 * med)]
    for nm, r in outl:
        warns.append(f"reference point {nm}: residual {r:.2f} px is an outlier (median {med:.2f} px): check its pick "
                     "or its world coordinates")
    out["outliers"] = [nm for nm, _ in outl]
    c = np.array([cam.cx, cam.cy])
    d = (px - c)[used]
    rad = np.linalg.norm(d, axis=1)
    radial_flag = False
    if used.sum() >= 6 and rad.max() > 0:
        rc = np.sum(res[used] * d, axis=1) / np.maximum(rad, 1e-9)
        out["radial_rms_px"] = float(np.sqrt(np.mean(rc**2)))
        if np.std(rc) > 0 and np.std(rad) > 0:
            corr = float(np.corrcoef(rad**2, rc)[0, 1])
            out["radial_correlation"] = corr
            if abs(corr) > 0.7 and out["radial_rms_px"] > conf["distortion_hint_px"]:
                radial_flag = True
                warns.append(f"residuals grow radially (correlation {corr:+.2f} with r^2): lens distortion is not "
                             "modelled; set calibration.distortion = \"k1\" or \"k1k2\" (or \"auto\"), or give a lens profile")
    if outl:
        out["verdict"] = "one large residual: outlier " + outl[0][0] if len(outl) == 1 else \
            "several large residuals: " + ", ".join(n for n, _ in outl)
    elif radial_flag:
        out["verdict"] = "radial trend: unmodelled lens distortion"
    return out, warns


def geometry_warnings(cam, world, px, names, info, conf):
    """Degenerate or weak reference geometry (warnings; the hard cases raise in check_geometry)."""
    warns = []
    w, h = cam.width, cam.height
    span = (px.max(0) - px.min(0)) / [w, h]
    if span.min() < 0.25:
        warns.append(f"reference points cover only {100 * span[0]:.0f}% x {100 * span[1]:.0f}% of the image: "
                     "the pose is extrapolated away from them (clustered points)")
    if len(world) >= 3:
        n, rms, s = plane_fit(world)
        if s[1] / s[0] < 0.1:
            warns.append(f"reference points are nearly collinear (spread across the line {100 * s[1] / s[0]:.0f} % of "
                         "the spread along it): the rotation about that line is weak")
        if info.get("coplanar") or info["method"] in ("homography",):
            c0 = world.mean(0)
            gr = cam.plane_grazing_deg(np.append(n, n @ c0), c0)
            info["reference_plane_grazing_deg"] = gr
            if gr < conf["grazing_min_deg"]:
                warns.append(f"the reference points' plane is seen nearly edge-on ({gr:.1f} deg): focal length and pose "
                             "from it are poorly determined; add points off the plane or nearer the camera")
        elif info["method"] == "dlt" and rms < 0.05 * s[0] / np.sqrt(len(world)):
            warns.append(f"reference points are nearly coplanar (rms {1000 * rms:.0f} mm off their best plane): "
                         "DLT is ill-conditioned; give the intrinsics or add points off the plane")
    return warns


def _world_jacobian(cam, free, px, plane):
    """d(world point on plane) / d(params) (3,P) at the pixel px (fixed)."""
    x0 = np.array([_pack(cam)[p] for p in free])
    return _jacobian(lambda x: camera_with(cam, free, x).backproject_to_plane(px[None], plane)[0], x0, rel=1e-7)


def world_error(cam, cov, free, px, plane):
    """Calibration contribution to the world position of the pixel `px` on `plane`.

    Returns (std per world axis (3,) m, rss m, relative std of a 1 m in-plane length there
    (along world X projected on the plane, or Y when X is nearly normal to it))."""
    C = np.asarray(cov, float)
    p = cam.backproject_to_plane(np.asarray(px, float)[None], plane)[0]
    Jw = _world_jacobian(cam, free, px, plane)
    Cw = Jw @ C @ Jw.T
    n = np.asarray(plane[:3], float)
    ex = np.array([1.0, 0, 0]) - n[0] * n
    if np.linalg.norm(ex) < 0.3:
        ex = np.array([0, 1.0, 0]) - n[1] * n
    ex /= np.linalg.norm(ex)
    Jq = _world_jacobian(cam, free, cam.project(p + ex)[0], plane)
    g = ex @ (Jq - Jw)  # d(length of the 1 m segment)/d(params)
    return (np.sqrt(np.clip(np.diag(Cw), 0, None)), float(np.sqrt(max(np.trace(Cw), 0.0))),
            float(np.sqrt(max(g @ C @ g, 0.0))))


def check_plane_visible(cam, name, px, plane, min_deg, scene_m):
    """Raise when the tracked point's plane is parallel to its line of sight (seen edge-on),
    (nearly) contains the camera, or lies behind it. scene_m: typical camera-to-scene distance
    (m). Returns the world point of the pick."""
    n, d0 = np.asarray(plane[:3], float), float(plane[3])
    o, d = cam.rays(np.asarray(px, float)[None])
    where = f"track.{name}.plane: {np.round(plane, 4).tolist()}"
    h = float(n @ o - d0)
    if abs(h) < np.sin(np.radians(min_deg)) * scene_m:
        raise VidreconError(f"{where} passes {1000 * abs(h):.0f} mm from the camera, {scene_m:.1f} m from the scene, so "
                            f"it is parallel to the line of sight (seen edge-on, within {min_deg:g} deg: all of it images "
                            "onto one line): a point moving in it cannot be located; check the plane (a*x + b*y + c*z = d)")
    ang = float(np.degrees(np.arcsin(min(1.0, abs(d[0] @ n)))))
    if ang < min_deg:
        raise VidreconError(f"{where} is parallel to the line of sight (the ray through the pick meets it at "
                            f"{ang:.1f} deg): a point moving in it cannot be located from this camera; check the plane "
                            "(a*x + b*y + c*z = d)")
    s = -h / (d[0] @ n)
    if s <= 0:
        raise VidreconError(f"{where} lies behind the camera along the line of sight of the pick; check the plane's "
                            "sign (a*x + b*y + c*z = d)")
    return o + s * d[0]


def plane_report(cam, cov, free, case, conf, scene_m):
    """For each tracked point's plane: pixel footprint, calibration contribution (mm), edge-on checks.
    scene_m: typical camera-to-scene distance (m)."""
    warns, planes = [], []
    free = list(free)
    C = np.asarray(cov, float) if free else np.zeros((0, 0))
    for t in case.track:
        if t.px is None:
            continue
        p = check_plane_visible(cam, t.name, t.px, t.plane, conf["grazing_error_deg"], scene_m)
        gr = cam.plane_grazing_deg(t.plane, p)
        if gr < conf["grazing_min_deg"]:
            warns.append(f"track {t.name}: plane {t.plane.round(4).tolist()} is seen nearly edge-on ({gr:.1f} deg): "
                         "world positions along the line of sight are unreliable")
        mmpx = cam.mm_per_px(t.plane, p)
        entry = {"track": t.name, "plane": t.plane.tolist(), "depth_m": float(cam.depth(p)[0]), "grazing_deg": gr,
                 "mm_per_px": mmpx}
        if free and np.all(np.isfinite(C)):
            std, rss, len_std = world_error(cam, C, free, t.px, t.plane)
            entry.update({"calibration_std_mm": (1000 * std).tolist(), "calibration_mm": 1000 * rss,
                          "scale_std_pct": 100 * len_std,
                          "expected_error_mm": float(np.hypot(mmpx * conf["track_sigma_px"], 1000 * rss))})
        planes.append(entry)
    return warns, planes


def format_report(doc) -> str:
    """The calibration report as text (printed by `vidrecon calibrate`)."""
    cam = doc["camera"]
    L = [f"calibration: {doc['method']}" + (f", refined with {doc['notes']['refined_with']}" if doc["notes"].get("refined_with") else "")
         + f"; f = {cam['fx']:.1f} px"
         + (f" (+/- {doc['parameter_std']['f']:.1f})" if "f" in doc["parameter_std"] else "")
         + f", distortion {np.round(cam['dist'], 5).tolist()}"]
    sel = doc["notes"].get("distortion_selection")
    if sel:
        L.append(f"  lens model chosen by {sel['criterion']}" + (f" (alpha {sel['alpha']})" if sel.get("alpha") else "")
                 + f": {sel['chosen']}")
        for r in sel["candidates"]:
            if "skipped" in r:
                L.append(f"    {r['model']:6s} skipped: {r['skipped']}")
            else:
                extra = f", F-test vs {r['f_test_vs']}: p = {r['p_value']:.3g}" if "p_value" in r else ""
                L.append(f"    {r['model']:6s} RMS {r['rms_px']:.3f} px, BIC {r['bic']:.1f}{extra}{'  <- chosen' if r['chosen'] else ''}")
    if doc["notes"].get("assumption"):
        L.append("  assumption: " + doc["notes"]["assumption"])
    L.append(f"  reprojection RMS {doc['rms_px']:.3f} px, max {doc['max_px']:.3f} px over {len(doc['reference_points'])} points; "
             f"pattern: {doc['residual_pattern']['verdict']}")
    for p in doc["reference_points"]:
        L.append(f"    {p['name']:8s} {'used ' if p['used'] else 'check'} residual {p['residual_norm_px']:6.3f} px "
                 f"({p['residual_px'][0]:+.3f}, {p['residual_px'][1]:+.3f}) [{p['refined_by']}]")
    for pl in doc["planes"]:
        s = f"  track {pl['track']}: plane {np.round(pl['plane'], 4).tolist()}, depth {pl['depth_m']:.2f} m, {pl['mm_per_px']:.2f} mm/px"
        if "calibration_mm" in pl:
            s += (f", calibration alone {pl['calibration_mm']:.1f} mm (scale {pl['scale_std_pct']:.2f} %), "
                  f"expected {pl['expected_error_mm']:.1f} mm at {doc['track_sigma_px']} px tracking")
        L.append(s)
    for w in doc["warnings"]:
        L.append(f"  warning: {w}")
    return "\n".join(L)


# --------------------------------------------------------------------------------------------
def _intrinsics_from_case(case, w, h):
    c = case.camera
    if c is None:
        return None
    return Camera(float(c["fx"]), float(c["fy"]), float(c["cx"]), float(c["cy"]), dist=c.get("dist") or [0] * 5,
                  width=w, height=h)


def main(conf: dict | None, case_path, out_dir, video=None) -> Path:
    """Calibrate from the case's reference points; write out_dir/calibration.json and return its path."""
    case = load_case(case_path)
    conf = conf or stage_config("calibrate", case.config)
    picked = [r for r in case.reference_points if r.px is not None]
    missing = [r.name for r in case.reference_points if r.px is None]
    if missing and conf["require_all_picks"]:
        raise VidreconError(f"reference_points: {', '.join(missing)} have no px yet: pick them with `vidrecon pick {case.path.name}`")
    video = video or open_video(case.video, case.fps)
    w, h = video.size
    names, world, px_raw, px, how = [], [], [], [], []
    blurred_cache = {}
    for r in picked:
        if r.frame >= len(video):
            raise VidreconError(f"reference_points.{r.name}.frame: {r.frame} is past the last frame ({len(video) - 1})")
        if not (-0.5 <= r.px[0] <= w - 0.5 and -0.5 <= r.px[1] <= h - 0.5):
            raise VidreconError(f"reference_points.{r.name}.px: {r.px.tolist()} is outside the {w}x{h} image")
        img = video.frames[r.frame]
        kind = "pick" if r.refine is False else conf["refine_picks"]
        if kind != "pick":
            if r.frame not in blurred_cache:
                blurred_cache[r.frame] = smooth(img)
            q, m = refine_point(img, r.px, blurred_cache[r.frame], kind)
        else:
            q, m = r.px, "pick"
        names.append(r.name), world.append(r.world), px_raw.append(r.px), px.append(q), how.append(m)
    world, px, px_raw = np.asarray(world, float).reshape(-1, 3), np.asarray(px, float).reshape(-1, 2), np.asarray(px_raw).reshape(-1, 2)
    known = _intrinsics_from_case(case, w, h)
    method = case.calibration.get("method", conf["method"])
    distortion = case.calibration.get("distortion", conf["distortion"])
    if distortion == "auto" and known is not None and "dist" in case.camera:
        distortion = "none"  # the lens is known (camera profile / case): keep its distortion
        lens_note = "distortion from the case's camera (fixed)"
    else:
        lens_note = None
    refine_with = case.calibration.get("refine", conf["refine"])
    if method not in METHODS:
        raise VidreconError(f"calibration.method: unknown method '{method}' ({', '.join(METHODS)})")
    if method == "auto" and len(world) == 2:
        method = "scale_bar"
    used = np.ones(len(world), bool)
    if method in ("scale_bar", "two_pair"):
        sel = _frontal_points(case, method, names)
        missing_sel = [s for s in sel if s not in names]
        if missing_sel:
            raise VidreconError(f"reference_points: {method} needs {', '.join(sel)} picked; "
                                f"{', '.join(missing_sel)} {'has' if len(missing_sel) == 1 else 'have'} no px")
        idx = [names.index(s) for s in sel]
        plane, plane_src = _default_plane(case, method)
        sig = [conf["refined_pick_sigma_px"] if how[i] != "pick" else conf["pick_sigma_px"] for i in idx]
        cam, info = solve_frontal(method, world[idx], px[idx], sel, (w, h), known, plane, sig,
                                  case.calibration.get("interpolation", conf["interpolation"]))
        info["plane"] = plane.tolist()
        info["plane_from"] = plane_src
        used = np.isin(np.arange(len(world)), idx)
        res = cam.project(world) - px
        cov = info.pop("covariance")
        sigma = float(np.sqrt(np.mean(np.square(sig))))
        info["sigma_px"] = sigma
    else:
        resolved = resolve_method(method, known, len(world) >= 3 and is_coplanar(world))
        why = {"pnp": "known intrinsics", "homography": "coplanar points", "dlt": "unknown intrinsics, non-coplanar points"}
        check_geometry(world, names, MIN_POINTS[resolved], f"calibration ({resolved}: {why.get(resolved, '')})"
                       if method == "auto" else f"calibration ({method})")
        cam, res, info = solve(world, px, (w, h), known, method, distortion, conf["fix_principal_point"], refine_with,
                               conf["distortion_criterion"], conf["distortion_alpha"])
        cov = info.pop("covariance")
        if lens_note:
            info["distortion_model"] = lens_note
    free = info["free_parameters"]
    pattern, warns = residual_pattern(cam, px, res, names, conf)
    if info["method"] in ("scale_bar", "two_pair"):
        pattern["note"] = ("residuals of every reference point through the fronto-parallel camera: they measure how far "
                           "the scene is from the assumption, not pick errors")
        pattern["verdict"] = (f"model check (not pick errors): the reference points depart from the fronto-parallel "
                              f"camera by {pattern.get('rms_px', 0.0):.2f} px RMS")
        warns = []
        for t in case.track:
            if not np.allclose(t.plane, info["plane"], atol=1e-6) and t.px is not None:
                basis = ("a nominal focal length and are not calibrated" if info["focal_nominal"] else
                         "the focal length from the two pairs" if known is None else "the case's focal length")
                warns.append(f"track {t.name}: its plane {np.round(t.plane, 4).tolist()} is not the plane the "
                             f"{info['method']} scale applies in ({np.round(info['plane'], 4).tolist()}): its metres rest on "
                             f"{basis} and on the camera facing that plane squarely")
        if info["method"] == "two_pair" and abs(info["scale_difference_pct"]) > conf["two_pair_interp_warn_pct"]:
            other = "projective" if info["interpolation"] == "linear" else "linear"
            warns.append(f"two_pair: carrying the scale from the pairs to the plane {info['plane_offset_m']:+.2f} m away "
                         f"differs by {info['scale_difference_pct']:+.2f} % between the {info['interpolation']} and the "
                         f"{other} construction: the scale there is uncertain by about that much, which is not in "
                         "the stated uncertainty (pnp/homography with these points avoids it)")
        on = [i for i in range(len(world)) if not used[i]
              and abs(np.asarray(info["plane"][:3]) @ world[i] - info["plane"][3]) < 0.005]
        if on:
            back = cam.backproject_to_plane(px[on], info["plane"])
            info["check_points_on_plane_mm"] = {names[i]: 1000 * float(np.linalg.norm(b - world[i])) for i, b in zip(on, back)}
    else:
        warns += geometry_warnings(cam, world, px, names, info, conf)
    if "f" in free and np.isfinite(cov).all():
        f_std = float(np.sqrt(max(cov[free.index("f"), free.index("f")], 0)))
        if 100 * f_std / cam.fx > conf["focal_std_warn_pct"]:
            warns.append(f"the focal length is poorly determined: {cam.fx:.0f} +/- {f_std:.0f} px "
                         f"({100 * f_std / cam.fx:.1f} %); add reference points spread in depth or give the intrinsics")
    from vidrecon import worldcheck

    world_frame = {"checked": False, "why": "scale-only method: no pose to check"}
    if info["method"] not in ("scale_bar", "two_pair"):
        ww, world_frame = worldcheck.check(cam, world[used], px[used], case, conf)
        warns += ww
    pw, planes = plane_report(cam, cov, free, case, conf, float(np.median(np.linalg.norm(world - cam.position, axis=1))))
    warns += pw
    norms = np.linalg.norm(res, axis=1)
    doc = {
        "provenance": provenance({"case": case.path, "video": case.video}),
        "method": info["method"],
        "camera": cam.to_dict(),
        "image_size_px": [w, h],
        "rms_px": float(np.sqrt(np.mean(norms**2))),
        "max_px": float(norms.max()),
        "sigma_px": info["sigma_px"],
        "reference_points": [
            {"name": n_, "world": wo.tolist(), "px_picked": pr.tolist(), "px_used": pu.tolist(), "refined_by": hw,
             "used": bool(u), "residual_px": r.tolist(), "residual_norm_px": float(np.linalg.norm(r))}
            for n_, wo, pr, pu, hw, u, r in zip(names, world, px_raw, px, how, used, res)
        ],
        "residual_pattern": pattern,
        "free_parameters": free,
        "parameter_std": {p: float(np.sqrt(max(cov[i, i], 0))) for i, p in enumerate(free)},
        "covariance": {"names": free, "matrix": cov.tolist()},
        "planes": planes,
        "track_sigma_px": conf["track_sigma_px"],
        "warnings": warns,
        "world_frame": world_frame,
        "notes": {k: v for k, v in info.items() if k not in ("free_parameters", "sigma_px", "method")},
        "conventions": "pose: X_cam = R X_world + t (OpenCV); pixels: origin at the centre of the top-left pixel; "
                       "dist: OpenCV [k1, k2, p1, p2, k3]",
    }
    out = write_json_atomic(Path(out_dir) / "calibration.json", doc)
    for wmsg in warns:
        print(f"calibrate: warning: {wmsg}", file=sys.stderr)
    return out


def load_calibration(out_dir) -> tuple[Camera, dict]:
    from vidrecon.outputs import read_json

    doc = read_json(Path(out_dir) / "calibration.json", "calibration.json")
    return Camera.from_dict(doc["camera"]), doc


def register(sub):
    from vidrecon.cli import stage_command
    from vidrecon.outputs import read_json

    stage_command(sub, "calibrate", "camera pose/intrinsics from reference points -> calibration.json", main,
                  lambda path, args: f"{format_report(read_json(path))}\n-> {path}")
