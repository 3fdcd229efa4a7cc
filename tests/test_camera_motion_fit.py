"""camera_motion.fit_rotations, vectorised: the same numbers as the per-frame loop it replaced
(kept below as the reference, verbatim), and the camera's pan recovered from rendered static
points (a camera turning by a known rotation per frame, projected through the lens model)."""
from __future__ import annotations

import time

import cv2
import numpy as np

from vidrecon.camera import Camera
from vidrecon.effects import lag1
from vidrecon.effects.camera_motion import _proj, _rays, _rodrigues, fit_rotations


def _fit_rotations_loop(cam, static, frames):  # the implementation before issue 26, unchanged
    names = list(static)
    f = 0.5 * (cam.fx + cam.fy)
    obs = {}
    for n in names:
        d = static[n]
        xn = _rays(cam, np.column_stack([d["u"], d["v"]]))[:, :2]
        for k, x in zip(d["frame"], xn):
            obs[(n, int(k))] = x
    fidx = {int(k): i for i, k in enumerate(frames)}
    anchor = {n: np.mean([obs[(n, k)] for k in fidx if (n, k) in obs], axis=0) for n in names}
    before = np.array([(obs[key] - anchor[key[0]]) * f for key in obs])
    k0 = int(frames[0])
    for n in names:
        if (n, k0) in obs:
            anchor[n] = obs[(n, k0)]
    W = np.zeros((len(frames), 3))
    S = np.full((len(frames), 3), np.nan)
    for _ in range(6):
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
        for n in names:
            if (n, k0) in obs:
                anchor[n] = obs[(n, k0)]
                continue
            ks = [k for k in fidx if (n, k) in obs]
            rays = []
            for k in ks:
                R = cv2.Rodrigues(W[fidx[k]])[0]
                q = np.r_[obs[(n, k)], 1.0] @ R
                rays.append(q[:2] / q[2])
            anchor[n] = np.mean(rays, axis=0)
    res = {}
    for (n, k), x in obs.items():
        R = cv2.Rodrigues(W[fidx[k]])[0]
        res[(n, k)] = (_proj(R, np.r_[anchor[n], 1.0][None])[0] - x) * f
    after = np.array(list(res.values()))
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
        S[fidx[k]] = np.sqrt(np.clip(np.diag(np.linalg.pinv(J.T @ J)) * s2 * 2.0, 0, None))
    rhos = []
    for n in names:
        ks = sorted(k for k in fidx if (n, k) in res)
        if len(ks) > 4:
            r = np.array([res[(n, k)] for k in ks])
            rhos.append(0.5 * (lag1(r[:, 0]) + lag1(r[:, 1])))
    return W, S, before, after, float(np.median(rhos)) if rhos else 0.0, p_total


def _scene(n_frames, n_points=11, seed=3, missing=0.1):
    """Static world points seen by a camera that pans/tilts/rolls about its centre by a smooth
    known rotation per frame (k = 0: none), with lens distortion, 0.3 px pick noise and some
    frames of some points missing (never frame 0 of the first three points)."""
    rng = np.random.default_rng(seed)
    cam = Camera(1100.0, 1100.0, 639.5, 359.5, dist=[-0.12, 0.03, 0.0, 0.0, 0.0], width=1280, height=720)
    t = np.arange(n_frames)
    truth = np.column_stack([2e-3 * np.sin(t / 40.0), 1.5e-3 * np.sin(t / 25.0 + 1), 5e-4 * np.cos(t / 60.0) - 5e-4])
    rays = np.column_stack([rng.uniform(-0.5, 0.5, n_points), rng.uniform(-0.3, 0.3, n_points), np.ones(n_points)])
    static = {}
    for p in range(n_points):
        keep = rng.random(n_frames) > missing
        keep[0] = keep[0] or p < 3
        ks = t[keep]
        uv = []
        for k in ks:
            R = cv2.Rodrigues(truth[k])[0]
            xc = R @ rays[p]  # the camera turned by R: a static ray seen at R x
            img, _ = cv2.projectPoints(xc[None], np.zeros(3), np.zeros(3), cam.K, np.asarray(cam.dist, float))
            uv.append(img.ravel() + rng.normal(0, 0.3, 2))
        uv = np.array(uv)
        static[f"s{p}"] = {"frame": ks, "u": uv[:, 0], "v": uv[:, 1]}
    frames = np.unique(np.concatenate([d["frame"] for d in static.values()]))
    return cam, static, frames, truth


def test_rodrigues_same_bits_as_opencv():
    rng = np.random.default_rng(0)
    w = np.vstack([rng.normal(0, 1e-2, (500, 3)), rng.normal(0, 1.0, (100, 3)), np.zeros((1, 3))])
    ours = _rodrigues(w)
    for a, b in zip(w, ours):
        assert np.array_equal(cv2.Rodrigues(a)[0], b)


def test_fit_rotations_equals_the_loop_and_finds_the_pan():
    cam, static, frames, truth = _scene(250)
    t0 = time.perf_counter()
    new = fit_rotations(cam, static, frames)
    t1 = time.perf_counter()
    old = _fit_rotations_loop(cam, static, frames)
    t2 = time.perf_counter()
    print(f"fit_rotations 250 frames x 11 points: {t1 - t0:.2f} s vectorised, {t2 - t1:.2f} s loop")
    for a, b, what in zip(new[:4], old[:4], ("W", "S", "before", "after")):
        assert a.shape == b.shape, what
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=0, equal_nan=True, err_msg=what)
    assert abs(new[4] - old[4]) <= 1e-9 * max(1e-12, abs(old[4])) and new[5] == old[5]
    # ground truth: the fitted rotations follow the camera's (relative to frame 0, noise 0.3 px ~ 0.3 mrad / sqrt(11))
    W = new[0]
    err = W - (truth[frames] - truth[frames[0]])
    assert np.sqrt(np.mean(err[:, :2] ** 2)) < 2e-4, np.sqrt(np.mean(err[:, :2] ** 2))
