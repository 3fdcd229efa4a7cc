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

import cv2
import numpy as np

from vidrecon.effects import Finding, earns, lag1, param, rms

NAME = "camera_motion"
LEVEL = "image"


def _rays(cam, uv):
    xn = cam.undistort_normalized(np.asarray(uv, float).reshape(-1, 2))
    return np.column_stack([xn, np.ones(len(xn))])


def _proj(R, rays):
    q = rays @ R.T
    return q[:, :2] / q[:, 2:3]


def fit_rotations(cam, static, frames):
    """Per-frame rotation vectors (F, 3), their std (F, 3), residuals before/after (px), rho."""
    names = list(static)
    f = 0.5 * (cam.fx + cam.fy)
    obs = {}  # (point, frame) -> normalised xy
    for n in names:
        d = static[n]
        xn = _rays(cam, np.column_stack([d["u"], d["v"]]))[:, :2]
        for k, x in zip(d["frame"], xn):
            obs[(n, int(k))] = x
    fidx = {int(k): i for i, k in enumerate(frames)}
    anchor = {n: np.mean([obs[(n, k)] for k in fidx if (n, k) in obs], axis=0) for n in names}
    before = np.array([(obs[key] - anchor[key[0]]) * f for key in obs])  # declared: each point at its mean
    k0 = int(frames[0])
    for n in names:
        if (n, k0) in obs:
            anchor[n] = obs[(n, k0)]
    W = np.zeros((len(frames), 3))
    S = np.full((len(frames), 3), np.nan)
    for _ in range(6):
        # rotations given anchors
        for k in frames:
            k = int(k)
            pts = [n for n in names if (n, k) in obs]
            if k == k0 or len(pts) < 2:
                continue
            A = np.column_stack([anchor[n] for n in pts]).T
            A = np.column_stack([A, np.ones(len(A))])
            B = np.array([obs[(n, k)] for n in pts])
            w = W[fidx[k]].copy()
            for _ in range(3):
                R = cv2.Rodrigues(w)[0]
                r0 = (_proj(R, A) - B).ravel()
                J = np.zeros((r0.size, 3))
                for j in range(3):
                    dw = w.copy()
                    dw[j] += 1e-7
                    J[:, j] = ((_proj(cv2.Rodrigues(dw)[0], A) - B).ravel() - r0) / 1e-7
                w = w - np.linalg.lstsq(J, r0, rcond=None)[0]
            W[fidx[k]] = w
        # anchors given rotations; a point seen in the first frame keeps its ray there (this fixes
        # the gauge: rotations are relative to the first frame)
        for n in names:
            if (n, k0) in obs:
                anchor[n] = obs[(n, k0)]
                continue
            ks = [k for k in fidx if (n, k) in obs]
            rays = []
            for k in ks:
                R = cv2.Rodrigues(W[fidx[k]])[0]
                q = np.r_[obs[(n, k)], 1.0] @ R  # R^T applied to the observed ray
                rays.append(q[:2] / q[2])
            anchor[n] = np.mean(rays, axis=0)
    res = {}
    for (n, k), x in obs.items():
        R = cv2.Rodrigues(W[fidx[k]])[0]
        res[(n, k)] = (_proj(R, np.r_[anchor[n], 1.0][None])[0] - x) * f
    after = np.array(list(res.values()))
    # per-frame covariance from the per-frame Jacobian and the pooled residual variance
    p_total = 3 * (len(frames) - 1) + 2 * len(names)
    s2 = float(np.sum(after**2)) / max(1, after.size - p_total)
    for k in frames:
        k = int(k)
        pts = [n for n in names if (n, k) in obs]
        if k == k0 or len(pts) < 2:
            continue
        A = np.column_stack([np.column_stack([anchor[n] for n in pts]).T, np.ones(len(pts))])
        w = W[fidx[k]]
        r0 = _proj(cv2.Rodrigues(w)[0], A).ravel()
        J = np.zeros((r0.size, 3))
        for j in range(3):
            dw = w.copy()
            dw[j] += 1e-7
            J[:, j] = (_proj(cv2.Rodrigues(dw)[0], A).ravel() - r0) / 1e-7 * f
        # x 2: the rotation is relative to the first frame, whose observations carry the same noise
        S[fidx[k]] = np.sqrt(np.clip(np.diag(np.linalg.pinv(J.T @ J)) * s2 * 2.0, 0, None))
    # serial correlation of a point's residual over time
    rhos = []
    for n in names:
        ks = sorted(k for k in fidx if (n, k) in res)
        if len(ks) > 4:
            r = np.array([res[(n, k)] for k in ks])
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
        LEVEL,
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


def apply(finding, state):
    """Every tracked pixel, static point and reference pick mapped to the first frame's camera;
    calibrate re-runs on the moved picks."""
    ctx, rot = state.ctx, finding.apply["rotations"]
    for d in list(state.tracks.values()) + list(state.static.values()):
        uv = stabilize(ctx.cam, rot, d["frame"], np.column_stack([d["u"], d["v"]]))
        d["u"], d["v"] = uv[:, 0], uv[:, 1]
    picks = state.edits.setdefault("reference_px", {})
    for r in ctx.case.reference_points:
        if r.px is not None and r.frame in rot:
            picks[r.name] = stabilize(ctx.cam, rot, [r.frame], r.px[None])[0]
    state.static_after = finding.evidence["residual_after"]["static_points_rms_px"]
    state.recalibrate = state.changed = True
