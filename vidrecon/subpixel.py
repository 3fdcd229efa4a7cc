"""Sub-pixel localisation of targets: quadrant (X-corner) saddle points and L-corners.

Saddle model (after Lucchese & Mastio 2002): on the Gaussian-smoothed image a quadrant target's
centre is a stationary saddle point (point symmetry makes the gradient vanish there). A quadric
is fitted to smoothed intensities sampled on a grid centred at the current estimate (bicubic
interpolation), and the estimate moves to the quadric's stationary point until it converges.
Rotation-invariant, so it follows a marker that rotates in flight. Pixels: OpenCV convention.
"""
from __future__ import annotations

import math

import cv2
import numpy as np


def smooth(img, sigma_px: float = 1.5) -> np.ndarray:
    return cv2.GaussianBlur(np.asarray(img, np.float32), (0, 0), sigma_px)


_GRIDS = {}


def _grid(radius, step):
    key = (radius, step)
    if key not in _GRIDS:
        g = np.arange(-radius, radius + 1e-9, step)
        dx, dy = np.meshgrid(g, g)
        dx, dy = dx.ravel(), dy.ravel()
        w = np.exp(-(dx**2 + dy**2) / (2 * (radius / 1.5) ** 2))
        A = np.column_stack([dx * dx, dx * dy, dy * dy, dx, dy, np.ones_like(dx)]) * w[:, None]
        _GRIDS[key] = (dx.astype(np.float32), dy.astype(np.float32), w, np.linalg.pinv(A))
    return _GRIDS[key]


def saddle_refine(blurred, p, radius: float = 3.0, step: float = 0.5, iters: int = 8, max_shift: float = 3.0):
    """Refine `p` (u, v) px to the saddle point of the smoothed image `blurred`.

    Returns (p_refined, strength) or (None, 0.0) when there is no saddle (not an X-corner) or it
    runs away by more than `max_shift` px. `strength` = sqrt(-det(H)) in grey levels/px^2."""
    dx, dy, w, pinv = _grid(radius, step)
    p0 = np.asarray(p, float)
    q = p0.copy()
    h, wd = blurred.shape[:2]
    strength = 0.0
    for _ in range(iters):
        if not (radius + 2 <= q[0] < wd - radius - 2 and radius + 2 <= q[1] < h - radius - 2):
            return None, 0.0
        mx = (q[0] + dx).astype(np.float32).reshape(1, -1)
        my = (q[1] + dy).astype(np.float32).reshape(1, -1)
        vals = cv2.remap(blurred, mx, my, cv2.INTER_CUBIC).ravel() * w
        a, b, c, d, e, _ = (pinv @ vals).tolist()
        det = 4 * a * c - b * b  # det of the Hessian [[2a, b], [b, 2c]]
        if det >= 0:
            return None, 0.0
        strength = math.sqrt(-det)
        su, sv = -(2 * c * d - b * e) / det, -(2 * a * e - b * d) / det  # -H^-1 [d, e]
        q = q + (su, sv)
        if math.hypot(q[0] - p0[0], q[1] - p0[1]) > max_shift:
            return None, 0.0
        if math.hypot(su, sv) < 1e-4:
            break
    return q, strength


def corner_refine(img, p, win: int = 5, max_shift: float = 2.0):
    """cv2.cornerSubPix on an L- or X-corner; returns (p_refined, min_eigenvalue) or (None, 0)."""
    img32 = np.asarray(img, np.float32)
    h, w = img32.shape[:2]
    if not (win + 2 <= p[0] < w - win - 2 and win + 2 <= p[1] < h - win - 2):
        return None, 0.0
    c = np.array([[p]], np.float32)
    r = cv2.cornerSubPix(img32, c, (win, win), (-1, -1),
                         (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 60, 1e-4))[0, 0]
    if np.hypot(*(r - p)) > max_shift:
        return None, 0.0
    x0, y0 = int(round(r[0])), int(round(r[1]))
    patch = img32[y0 - win : y0 + win + 1, x0 - win : x0 + win + 1]
    gx = cv2.Sobel(patch, cv2.CV_32F, 1, 0, ksize=3) / 8
    gy = cv2.Sobel(patch, cv2.CV_32F, 0, 1, ksize=3) / 8
    M = np.array([[np.sum(gx * gx), np.sum(gx * gy)], [np.sum(gx * gy), np.sum(gy * gy)]]) / patch.size
    return r.astype(float), float(np.linalg.eigvalsh(M)[0])


def refine_point(img, p, blurred=None, kind: str = "auto"):
    """Best sub-pixel location of a picked target near `p`.

    kind: 'quadrant' (saddle only), 'corner' (cornerSubPix only), 'auto' (saddle if one is
    found, else an L-corner if the structure is strong, else the pick unchanged).
    Returns (p, method) with method in {'saddle', 'corner', 'pick'}."""
    p = np.asarray(p, float)
    if kind in ("auto", "quadrant"):
        b = blurred if blurred is not None else smooth(img)
        q, s = saddle_refine(b, p)
        if q is not None and s > 2.0:
            return q, "saddle"
        if kind == "quadrant":
            return p, "pick"
    if kind in ("auto", "corner"):
        q, lam = corner_refine(img, p)
        if q is not None and lam > 20.0:
            return q, "corner"
    return p, "pick"


_SYM_W = {}


def point_symmetry(img, p, radius: float = 7.0) -> float:
    """Point symmetry of the image about sub-pixel p: Gaussian-weighted correlation of the
    (2R+1)^2 patch around p with itself rotated by 180 degrees, -1..1 (1 = perfectly symmetric).

    A quadrant target and its uniform surround are point symmetric about the centre; an
    occluder's edge entering the window breaks the symmetry before it biases the saddle point,
    so this is the occlusion check for quadrant targets. Invariant to rotation of the target."""
    R = int(math.ceil(radius))
    if R not in _SYM_W:
        g = np.arange(-R, R + 1, dtype=np.float32)
        d2 = g[None, :] ** 2 + g[:, None] ** 2
        _SYM_W[R] = (np.exp(-d2 / (2 * (radius / 2) ** 2)) * (d2 <= radius * radius)).astype(np.float32)
    w = _SYM_W[R]
    P = cv2.getRectSubPix(img, (2 * R + 1, 2 * R + 1), (float(p[0]), float(p[1])), patchType=cv2.CV_32F)
    D = P - float((w * P).sum() / w.sum())
    den = float((w * D * D).sum())
    return float((w * D * D[::-1, ::-1]).sum() / den) if den > 1e-6 else 0.0
