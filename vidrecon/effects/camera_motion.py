"""Effect `camera_motion`: the camera turns (pans, tilts, shakes) during the clip.

SIGNATURE  static points (the reference points, tracked through the clip by diagnose, and any
           `body: static` track points) move in the image, all together: a residual common to all
           static points, frame by frame.
PARAMS     per frame k a small rotation of the camera about its own centre, omega_k = (tilt about
           the image x axis, pan about the image y axis, roll about the optical axis) in rad,
           relative to the first frame (omega_0 = 0); a translation of the camera is not modelled.
FIT        alternating least squares: per-frame rotations given each static point's ray, then the
           rays given the rotations (undistorted normalised coordinates, errors in px).
TEST       dBIC (vidrecon.effects) of the rotations against the declared static camera (each
           point at a fixed ray), k = 3 per frame, and at least one frame's rotation outside its
           95 % interval.
APPLY      every tracked pixel is mapped to the first frame's camera (u' = K R_k^T K^-1 u, with the
           lens model), reference picks made in other frames too; calibrate and motion re-run.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from vidrecon.effects import Finding, earns, lag1, param, rms

NAME = "camera_motion"

try:  # NumPy's own lstsq kernel (numpy.linalg.lstsq calls it one matrix at a time): see _lstsq_stack
    from numpy.linalg import _umath_linalg

    _GELSD = _umath_linalg.lstsq
except (ImportError, AttributeError):  # pragma: no cover - another NumPy layout
    _GELSD = None


def _rays(cam, uv):
    xn = cam.undistort_normalized(np.asarray(uv, float).reshape(-1, 2))
    return np.column_stack([xn, np.ones(len(xn))])


def _proj(R, rays):
    q = rays @ R.T
    return q[:, :2] / q[:, 2:3]


def _rodrigues(w):
    """(N, 3) rotation vectors -> (N, 3, 3) matrices by the floating-point operations of
    cv2.Rodrigues (theta by sqrt of the sum of squares, libm cos/sin, R = c I + (1 - c) r r^T +
    s [r]x), so the results are the same bits, N at a time."""
    w = np.asarray(w, float).reshape(-1, 3)
    rx, ry, rz = w[:, 0], w[:, 1], w[:, 2]
    th = np.sqrt(rx * rx + ry * ry + rz * rz)
    small = th < np.finfo(float).eps
    c = np.array([math.cos(t) for t in th])
    s = np.array([math.sin(t) for t in th])
    c1 = 1.0 - c
    it = np.where(small, 0.0, 1.0 / np.where(small, 1.0, th))
    rx, ry, rz = rx * it, ry * it, rz * it
    z = np.zeros_like(rx)
    rrt = np.stack([np.stack([rx * rx, rx * ry, rx * rz], -1), np.stack([rx * ry, ry * ry, ry * rz], -1),
                    np.stack([rx * rz, ry * rz, rz * rz], -1)], -2)
    skew = np.stack([np.stack([z, -rz, ry], -1), np.stack([rz, z, -rx], -1), np.stack([-ry, rx, z], -1)], -2)
    R = c[:, None, None] * np.eye(3) + c1[:, None, None] * rrt + s[:, None, None] * skew
    R[small] = np.eye(3)
    return R


def _proj_n(R, rays):
    """_proj for a stack: R (G, 3, 3), rays (G, m, 3) -> (G, m, 2) (one matrix product per slice,
    as _proj's)."""
    q = np.matmul(rays, R.transpose(0, 2, 1))
    return q[..., :2] / q[..., 2:3]


def _fd_jacobian(w, A, base, scale=1.0):
    """Forward-difference Jacobian (step 1e-7) of _proj(R(w), A) per slice: w (G, 3), A (G, m, 3),
    base (G, 2m) = the value subtracted from both ends -> (G, 2m, 3); as fit_rotations always did."""
    G, m = A.shape[:2]
    r0 = (_proj_n(_rodrigues(w), A).reshape(G, 2 * m) - base)
    J = np.zeros((G, 2 * m, 3))
    for j in range(3):
        dw = w.copy()
        dw[:, j] += 1e-7
        J[:, :, j] = ((_proj_n(_rodrigues(dw), A).reshape(G, 2 * m) - base) - r0) / 1e-7 * scale
    return r0, J


def _lstsq_stack(J, r):
    """np.linalg.lstsq(J[g], r[g], rcond=None)[0] for every slice g: J (G, M, N), r (G, M) ->
    (G, N). NumPy's lstsq is one LAPACK gelsd call per matrix through a gufunc that also takes a
    stack; it is called here on the stack (the same call per slice, so the same bits), or, where
    that private gufunc is missing, slice by slice."""
    G, M, N = J.shape
    if _GELSD is None:
        return np.array([np.linalg.lstsq(J[g], r[g], rcond=None)[0] for g in range(G)])
    with np.errstate(invalid="ignore", over="ignore", divide="ignore", under="ignore"):
        x = _GELSD(J, r[:, :, None], np.finfo(float).eps * max(M, N), signature="ddd->ddid")[0]
    return x[:, :, 0].copy()


def fit_rotations(cam, static, frames):
    """Per-frame rotation vectors (F, 3), their std (F, 3), residuals before/after (px), rho.

    Vectorised over frames (frames with the same number of points are solved as one stack); the
    numbers are those of the per-frame loop it replaced (same operations per frame; tested to
    1e-9 relative in tests/test_camera_motion_fit.py)."""
    names = list(static)
    f = 0.5 * (cam.fx + cam.fy)
    frames = np.asarray(frames).astype(int)
    fidx = {int(k): i for i, k in enumerate(frames)}
    F, P = len(frames), len(names)
    X = np.full((P, F, 2), np.nan)  # normalised xy of point p in frame i
    seen = np.zeros((P, F), bool)
    order = []  # (p, i) in the order of the observations (point by point, its frames in its order)
    for p, n in enumerate(names):
        d = static[n]
        xn = _rays(cam, np.column_stack([d["u"], d["v"]]))[:, :2]
        for k, x in zip(d["frame"], xn):
            i = fidx[int(k)]
            if not seen[p, i]:
                order.append((p, i))
            X[p, i], seen[p, i] = x, True
    op, oi = (np.array(a, int) for a in zip(*order)) if order else (np.zeros(0, int),) * 2
    anchor = np.array([np.mean(X[p][seen[p]], axis=0) for p in range(P)])
    before = (X[op, oi] - anchor[op]) * f  # declared: each point at its mean
    at0 = seen[:, 0]
    anchor[at0] = X[at0, 0]
    W = np.zeros((F, 3))
    S = np.full((F, 3), np.nan)
    npts = seen.sum(0)
    solve = np.flatnonzero((npts >= 2) & (np.arange(F) != 0))
    groups = [solve[npts[solve] == m] for m in np.unique(npts[solve])]
    pts_of = [np.flatnonzero(seen[:, i]) for i in range(F)]

    def stacks(g):
        idx = np.array([pts_of[i] for i in g])  # (G, m) point indices, in names order
        A = np.concatenate([anchor[idx], np.ones(idx.shape + (1,))], axis=2)
        return A, X[idx, g[:, None]]

    free = [p for p in range(P) if not at0[p]]
    for _ in range(6):
        # rotations given anchors
        for g in groups:
            A, B = stacks(g)
            G, m = len(g), A.shape[1]
            w = W[g].copy()
            Bf = B.reshape(G, 2 * m)
            for _ in range(3):
                r0, J = _fd_jacobian(w, A, Bf)
                w = w - _lstsq_stack(J, r0)
            W[g] = w
        # anchors given rotations; a point seen in the first frame keeps its ray there (this fixes
        # the gauge: rotations are relative to the first frame)
        for p in free:
            ks = np.flatnonzero(seen[p])
            R = _rodrigues(W[ks])
            ray = np.concatenate([X[p, ks], np.ones((len(ks), 1))], axis=1)[:, None, :]
            q = np.matmul(ray, R)[:, 0]  # R^T applied to the observed ray
            anchor[p] = np.mean(q[:, :2] / q[:, 2:3], axis=0)
    R = _rodrigues(W[oi])
    A1 = np.concatenate([anchor[op], np.ones((len(op), 1))], axis=1)[:, None, :]
    after = (_proj_n(R, A1)[:, 0] - X[op, oi]) * f
    # per-frame covariance from the per-frame Jacobian and the pooled residual variance
    p_total = 3 * (F - 1) + 2 * P
    s2 = float(np.sum(after**2)) / max(1, after.size - p_total)
    for g in groups:
        A, _ = stacks(g)
        G, m = len(g), A.shape[1]
        _, J = _fd_jacobian(W[g], A, np.zeros((G, 2 * m)), f)
        # x 2: the rotation is relative to the first frame, whose observations carry the same noise
        S[g] = np.sqrt(np.clip(np.diagonal(np.linalg.pinv(np.matmul(J.transpose(0, 2, 1), J)), axis1=1, axis2=2)
                               * s2 * 2.0, 0, None))
    # serial correlation of a point's residual over time
    rhos = []
    for p in range(P):
        sel = np.flatnonzero(op == p)
        if len(sel) > 4:
            r = after[sel[np.argsort(oi[sel], kind="stable")]]
            rhos.append(0.5 * (lag1(r[:, 0]) + lag1(r[:, 1])))
    return W, S, before, after, float(np.median(rhos)) if rhos else 0.0, p_total


def detect(ctx, conf):
    static = ctx.static_tracks()
    if len(static) < 3:
        return None
    frames = np.unique(np.concatenate([d["frame"] for d in static.values()]))
    if len(frames) < 3:
        return None
    W, S, before, after, rho, _ = fit_rotations(ctx.cam, static, frames)
    n = before.size
    rss0, rss1 = float(np.sum(before**2)), float(np.sum(after**2))
    k = 3 * (len(frames) - 1)
    dbic, ne, ok = earns(rss0, rss1, n, k, rho, conf["bic_threshold"])
    z = np.abs(W) / np.where(np.isfinite(S) & (S > 0), S, np.inf)
    sig = bool(np.nanmax(z) > conf["camera_motion_z"]) if np.isfinite(z).any() else False
    ang = np.linalg.norm(W, axis=1)
    evidence = {
        "signature": "static points move together in the image",
        "static_points": len(static),
        "frames": len(frames),
        "test": {
            "criterion": "dBIC, k = 3 per frame, n_eff from the lag-1 autocorrelation",
            "delta_bic": dbic,
            "n_eff": ne,
            "threshold": conf["bic_threshold"],
            "max_rotation_z": float(np.nanmax(z)) if np.isfinite(z).any() else 0.0,
            "z_threshold": conf["camera_motion_z"],
            "passed": bool(ok and sig),
        },
        "residual_before": {"static_points_rms_px": rms(before)},
        "residual_after": {"static_points_rms_px": rms(after)},
        "level_unit": "px",
    }
    Sx = np.nan_to_num(S, nan=0.0)
    params = {
        "frames": frames.astype(int).tolist(),
        "tilt_rad": [param(w, s, "rad") for w, s in zip(W[:, 0], Sx[:, 0])],
        "pan_rad": [param(w, s, "rad") for w, s in zip(W[:, 1], Sx[:, 1])],
        "roll_rad": [param(w, s, "rad") for w, s in zip(W[:, 2], Sx[:, 2])],
        "max_rotation_mrad": float(1000 * ang.max()),
        "definition": "rotation vector (tilt about image x, pan about image y, roll about the optical axis) of the "
        "camera at each frame relative to the first, about the camera centre",
    }
    fi = Finding(
        NAME,
        "image",
        params,
        evidence,
        claimed=bool(ok and sig),
        rerun=["calibrate", "motion"],
        apply={"rotations": {int(k): W[i] for i, k in enumerate(frames)}},
    )
    return fi


def stabilize(cam, rotations, frames, uv):
    """Pixels seen in `frames` mapped to the camera of the first frame (rotations {frame: rvec})."""
    uv = np.asarray(uv, float).reshape(-1, 2)
    out = uv.copy()
    rays = _rays(cam, uv)
    for i, k in enumerate(np.asarray(frames, int)):
        w = rotations.get(int(k))
        if w is None:
            continue
        R = cv2.Rodrigues(np.asarray(w, float))[0]
        q = rays[i] @ R  # R^T ray
        out[i] = cam.project(_cam_to_world(cam, q))[0]
    return out


def _cam_to_world(cam, ray_cam):
    """A world point on the camera ray `ray_cam` (camera coordinates, any depth > 0)."""
    Xc = np.asarray(ray_cam, float) / ray_cam[2] * 10.0
    return (cam.R.T @ (Xc - cam.tvec))[None]
