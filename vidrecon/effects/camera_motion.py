"""Effect `camera_motion`: the camera turns (pans, tilts, shakes) or moves (hand-held, vehicle-mounted)
during the clip.

SIGNATURE  static points (the reference points, tracked through the clip by diagnose, and any
           `body: static` track points) move in the image, all together: a residual common to all
           static points, frame by frame.
PARAMS     per frame k a small rotation of the camera about its own centre, omega_k = (tilt about
           the image x axis, pan about the image y axis, roll about the optical axis) in rad,
           relative to the first frame (omega_0 = 0); or, when the camera translates, its pose per
           frame (the same rotations and the centre's move, m, relative to the first frame).
FIT        rotation: alternating least squares, per-frame rotations given each static point's ray,
           then the rays given the rotations (undistorted normalised coordinates, errors in px).
           Translation: per-frame pose (cv2.solvePnP) from the tracked reference points and their
           world coordinates (parallax included), each track less its pick's offset from its point
           (the calibration's residual there).
TEST       dBIC (vidrecon.effects) of the rotations against the declared static camera (each
           point at a fixed ray), k = 3 per frame, and at least one frame's rotation outside its
           95 % interval; the pose replaces the rotations when it earns its place over them (dBIC,
           k = 3 more per frame) and its centre moves by more than camera_translation_min_m.
APPLY      every tracked pixel is mapped to the first frame's camera (u' = K R_k^T K^-1 u, with the
           lens model; translation: back-projected with frame k's pose onto its plane), reference
           picks made in other frames too; calibrate and motion re-run.
"""

from __future__ import annotations

import math
from dataclasses import replace

import cv2
import numpy as np

from vidrecon.effects import Finding, earns, lag1, param, rms

NAME = "camera_motion"
LEVEL = "image"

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
        LEVEL,
        params,
        evidence,
        claimed=bool(ok and sig),
        rerun=["calibrate", "motion"],
        apply={"rotations": {int(k): W[i] for i, k in enumerate(frames)}},
    )
    if conf.get("camera_translation", True):
        _with_translation(ctx, conf, static, frames, fi)
    return fi


def _with_translation(ctx, conf, static, frames, fi):
    """The translating camera (per-frame pose from the reference points, parallax included) replaces
    the rotation model when it earns its place over it and its centre moves by more than
    camera_translation_min_m; where the pose is not determined the evidence says why (what is left
    in the static points is then reported `unexplained` with its shape)."""
    tt = translation_test(ctx, conf, static, frames)
    ev = {k: v for k, v in tt.items() if k not in ("fp", "centres")}
    fi.evidence["translation_test"] = ev
    if "status" in tt:
        return
    moved = tt["max_centre_move_m"] > conf["camera_translation_min_m"] and tt["max_centre_move_z"] > conf[
        "camera_motion_z"]
    if not (tt["earns"] and moved):
        return
    fp, C = tt["fp"], tt["centres"]
    c0 = C[tt["frames"][0]]
    R0 = cv2.Rodrigues(np.asarray(fp["poses"][tt["frames"][0]][0], float))[0]
    rel = np.array([cv2.Rodrigues(cv2.Rodrigues(np.asarray(fp["poses"][k][0], float))[0] @ R0.T)[0].ravel()
                    for k in tt["frames"]])  # camera rotation relative to the first frame (camera axes)
    sr = np.array([fp["std"][k][:3] for k in tt["frames"]])
    fi.params.update({
        "frames": [int(k) for k in tt["frames"]],
        "tilt_rad": [param(w, s, "rad") for w, s in zip(rel[:, 0], sr[:, 0])],
        "pan_rad": [param(w, s, "rad") for w, s in zip(rel[:, 1], sr[:, 1])],
        "roll_rad": [param(w, s, "rad") for w, s in zip(rel[:, 2], sr[:, 2])],
        "max_rotation_mrad": float(1000 * np.linalg.norm(rel, axis=1).max()),
        "form": "rotation and translation (per-frame pose from the reference points)",
        "pose_frames": tt["frames"],
        "centre_move_m": [[float(x) for x in (C[k] - c0)] for k in tt["frames"]],
        "max_centre_move_m": tt["max_centre_move_m"],
        "undetermined_frames": fp["undetermined"],
    })
    fi.evidence["residual_after"] = {"static_points_rms_px": tt["rms_px"]}
    fi.evidence["test"]["passed"] = True
    fi.evidence["test"]["translation"] = f"dBIC {tt['delta_bic_vs_rotation']:.1f} over the rotation model"
    fi.claimed = True
    fi.apply = {"poses": fp["poses"]}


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
    """Every tracked pixel, static point and reference pick mapped to the calibrated camera
    (rotation: u' = K R_k^T K^-1 u; translation: back-projected with frame k's pose onto the
    point's plane -- reference points: their world position -- and projected with the calibrated
    camera); calibrate re-runs on the moved picks."""
    ctx = state.ctx
    if "poses" in finding.apply:
        _apply_poses(finding.apply["poses"], state)
        state.static_after = finding.evidence["residual_after"]["static_points_rms_px"]
        state.recalibrate = state.changed = True
        return
    rot = finding.apply["rotations"]
    for d in list(state.tracks.values()) + list(state.static.values()):
        uv = stabilize(ctx.cam, rot, d["frame"], np.column_stack([d["u"], d["v"]]))
        d["u"], d["v"] = uv[:, 0], uv[:, 1]
    picks = state.edits.setdefault("reference_px", {})
    for r in ctx.case.reference_points:
        if r.px is not None and r.frame in rot:
            picks[r.name] = stabilize(ctx.cam, rot, [r.frame], r.px[None])[0]
    state.static_after = finding.evidence["residual_after"]["static_points_rms_px"]
    state.recalibrate = state.changed = True


# --------------------------------------------------------------------------------------------
# a camera that also translates (hand-held, vehicle-mounted): per-frame pose from known points
# --------------------------------------------------------------------------------------------
def _K(cam):
    return np.array([[cam.fx, 0, cam.cx], [0, cam.fy, cam.cy], [0, 0, 1.0]])


def fit_poses(cam, static, world_of, frames, min_points=4, offsets=None):
    """Per-frame camera pose from the static points whose world coordinates are known
    (`world_of` {static name: world xyz, m}; the reference points): cv2.solvePnP with the calibrated
    intrinsics and lens, initialised from the previous frame's pose (parallax included: the camera
    may translate). `offsets` {name: (2,) px}: each track's constant offset from its world point's
    image (a tracked pick is off the point by the pick's error: the calibration's residual there),
    taken off before the fit. A frame with fewer than `min_points` such points, or with them on a
    line, is left undetermined. Returns {"poses": {frame: (rvec, tvec)}, "std": {frame: (6,) std of
    rvec, tvec}, "residual_px": (n, 2), "undetermined": [frames], "why": {frame: reason}}."""
    names = [n for n in static if n in world_of]
    offsets = offsets or {}
    K, dist = _K(cam), np.asarray(cam.dist, float)
    ideal = cam.lens != "brown"  # another lens model: PnP on the ideal (undistorted) pixels
    if ideal:
        dist = None
    rv, tv = np.asarray(cam.rvec, float).copy(), np.asarray(cam.tvec, float).copy()
    poses, stds, res, und, why = {}, {}, [], [], {}
    for k in np.asarray(frames, int):
        W, uv = [], []
        for n in names:
            d = static[n]
            i = np.flatnonzero(np.asarray(d["frame"]) == k)
            if len(i):
                W.append(world_of[n])
                o = offsets.get(n, (0.0, 0.0))
                uv.append([d["u"][i[0]] - o[0], d["v"][i[0]] - o[1]])
        W, uv = np.asarray(W, float).reshape(-1, 3), np.asarray(uv, float).reshape(-1, 2)
        if ideal and len(uv):
            uv = cam.undistort_normalized(uv) * [cam.fx, cam.fy] + [cam.cx, cam.cy]
        if len(W) < min_points:
            und.append(int(k))
            why[int(k)] = f"{len(W)} points with known world coordinates (needs {min_points})"
            continue
        sv = np.linalg.svd(W - W.mean(0), compute_uv=False)
        if sv[1] < 1e-3 * max(sv[0], 1e-12):
            und.append(int(k))
            why[int(k)] = "the points lie on a line: the pose is not determined"
            continue
        ok, r1, t1 = cv2.solvePnP(W, uv, K, dist, rv.reshape(3, 1), tv.reshape(3, 1), useExtrinsicGuess=True,
                                  flags=cv2.SOLVEPNP_ITERATIVE)
        if not ok:
            und.append(int(k))
            why[int(k)] = "solvePnP did not converge"
            continue
        rv, tv = r1.ravel(), t1.ravel()
        proj, J = cv2.projectPoints(W, rv, tv, K, dist)
        r = proj.reshape(-1, 2) - uv
        res.append(r)
        J = J[:, :6]
        s2 = float(np.sum(r * r)) / max(1, r.size - 6)
        stds[int(k)] = np.sqrt(np.clip(np.diag(np.linalg.pinv(J.T @ J)) * max(s2, 1e-12), 0, None))
        poses[int(k)] = (rv.copy(), tv.copy())
    return {"poses": poses, "std": stds, "residual_px": np.concatenate(res) if res else np.zeros((0, 2)),
            "undetermined": und, "why": why}


def camera_centres(poses) -> dict:
    """{frame: camera centre in world (m)} of poses {frame: (rvec, tvec)}: C = -R^T t."""
    return {k: -cv2.Rodrigues(np.asarray(r, float))[0].T @ np.asarray(t, float) for k, (r, t) in poses.items()}


def translation_test(ctx, conf, static, frames):
    """The translating-camera model against the rotation-only one on the reference points tracked
    through the clip: dBIC with k = 3 more per determined frame, and a camera centre moving by more
    than camera_motion_z of its standard deviations. {} when fewer than 3 frames are determined."""
    world_of = {f"ref:{r['name']}": np.asarray(r["world"], float)
                for r in ctx.calib.get("reference_points", []) if r.get("used", True)}
    sub = {n: d for n, d in static.items() if n in world_of}
    if len(sub) < 3:
        return {"status": f"{len(sub)} tracked points with known world coordinates: no pose per frame"}
    # a reference point tracked as a texture follows its pick's patch, which is off the point by the
    # pick's error: the calibration's residual there (the calibrated camera is the pick frame's
    # pose); a target whose centre the tracker finds (circle, quadrant, blob) has no such offset
    picked = {f"ref:{r['name']}": np.asarray(r["px_used"], float)
              for r in ctx.calib.get("reference_points", []) if r.get("used", True)}
    offsets = {n: picked[n] - ctx.cam.project(world_of[n][None])[0] for n, d in sub.items()
               if n in picked and d.get("target", "texture") == "texture"}
    fp = fit_poses(ctx.cam, sub, world_of, frames, offsets=offsets)
    det = sorted(fp["poses"])
    if len(det) < 3:
        return {"status": "the pose is determined in fewer than 3 frames", "undetermined": fp["undetermined"],
                "why": {str(k): v for k, v in list(fp["why"].items())[:5]}}
    keep = {}
    for n, d in sub.items():  # the rotation model on the same observations (the determined frames)
        m = np.isin(np.asarray(d["frame"], int), det)
        keep[n] = {k: np.asarray(d[k])[m] for k in ("frame", "u", "v")}
    _, _, _, after_rot, _, _ = fit_rotations(ctx.cam, {n: d for n, d in keep.items() if len(d["frame"])},
                                             np.asarray(det))
    r1 = fp["residual_px"]
    dbic, ne, ok = earns(float(np.sum(after_rot**2)), float(np.sum(r1**2)), r1.size, 3 * (len(det) - 1),
                         lag1(r1[:, 0]), conf["bic_threshold"])
    C = camera_centres(fp["poses"])
    c0 = C[det[0]]
    move = np.array([np.linalg.norm(C[k] - c0) for k in det])
    s0 = np.linalg.norm(fp["std"][det[0]][3:])
    sd = np.array([np.linalg.norm(fp["std"][k][3:]) + s0 for k in det])
    return {"max_centre_move_z": float(np.max(move / np.maximum(sd, 1e-12))), "fp": fp, "frames": det,
            "delta_bic_vs_rotation": dbic, "n_eff": ne, "earns": ok, "max_centre_move_m": float(move.max()),
            "rms_px": rms(r1), "rotation_rms_px": rms(after_rot), "centres": C}


def _apply_poses(poses, state):
    ctx = state.ctx
    cam = ctx.cam
    world_of = {r["name"]: np.asarray(r["world"], float) for r in ctx.calib.get("reference_points", [])}

    def cam_at(k):
        rv, tv = poses[k]
        return replace(cam, rvec=np.asarray(rv, float), tvec=np.asarray(tv, float))

    planes = {tp.name: tp.plane for tp in ctx.case.track}
    for group, items in (("track", state.tracks.items()), ("static", state.static.items())):
        for name, d in items:
            base = name.split(":", 1)[1] if ":" in name else name
            u, v = np.array(d["u"], float), np.array(d["v"], float)
            for i, k in enumerate(np.asarray(d["frame"], int)):
                if int(k) not in poses:
                    continue
                if name.startswith("ref:") and base in world_of:
                    X = world_of[base][None]
                elif base in planes:
                    X = cam_at(int(k)).backproject_to_plane(np.array([[u[i], v[i]]]), planes[base])
                else:
                    continue
                u[i], v[i] = cam.project(X)[0]
            d["u"], d["v"] = u, v
    picks = state.edits.setdefault("reference_px", {})
    for r in ctx.case.reference_points:
        if r.px is not None and r.frame in poses and r.name in world_of:
            picks[r.name] = cam.project(world_of[r.name][None])[0]
