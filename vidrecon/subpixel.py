"""Sub-pixel localisation of targets: quadrant (X-corner) saddle points, round targets' centres and
L-corners.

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
    q, strength, _ = saddle_iterate(blurred, p, radius, step, iters, max_shift)
    return q, strength


def saddle_iterate(blurred, p, radius: float = 3.0, step: float = 0.5, iters: int = 8, max_shift: float = 3.0):
    """saddle_refine with how it ended: (p_refined or None, strength, status), status one of
    'converged' (step < 1e-4 px), 'not_converged' (still moving after `iters` steps; p_refined is
    the last estimate), 'no_saddle' (no saddle at the start), 'degenerated' (the quadric stopped
    being a saddle after at least one step), 'ran_away' (beyond `max_shift`), 'edge'."""
    dx, dy, w, pinv = _grid(radius, step)
    p0 = np.asarray(p, float)
    q = p0.copy()
    h, wd = blurred.shape[:2]
    strength = 0.0
    for it in range(iters):
        if not (radius + 2 <= q[0] < wd - radius - 2 and radius + 2 <= q[1] < h - radius - 2):
            return None, 0.0, "edge"
        mx = (q[0] + dx).astype(np.float32).reshape(1, -1)
        my = (q[1] + dy).astype(np.float32).reshape(1, -1)
        vals = cv2.remap(blurred, mx, my, cv2.INTER_CUBIC).ravel() * w
        a, b, c, d, e, _ = (pinv @ vals).tolist()
        det = 4 * a * c - b * b  # det of the Hessian [[2a, b], [b, 2c]]
        if det >= 0:
            return None, 0.0, ("degenerated" if it else "no_saddle")
        strength = math.sqrt(-det)
        su, sv = -(2 * c * d - b * e) / det, -(2 * a * e - b * d) / det  # -H^-1 [d, e]
        q = q + (su, sv)
        if math.hypot(q[0] - p0[0], q[1] - p0[1]) > max_shift:
            return None, 0.0, "ran_away"
        if math.hypot(su, sv) < 1e-4:
            return q, strength, "converged"
    return q, strength, "not_converged"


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


def refine_point(img, p, blurred=None, kind: str = "auto", circle_radius_px: float = 5.0,
                 circle_min_radial: float = 0.9, circle_min_symmetry: float = 0.9):
    """Best sub-pixel location of a picked target near `p`.

    kind: 'quadrant' (saddle only), 'circle' (a disc's or ring's centre only), 'corner' (cornerSubPix
    only), 'auto' (saddle if its iteration converges, the pick unchanged if a saddle was found but
    did not settle, else a round target's centre when the feature is one, else an L-corner if the
    structure is strong, else the pick unchanged). A round target is the radial-symmetry centre
    within `circle_radius_px` (radial_center) whose gradients point along the radius
    (`circle_min_radial` of their energy) and about which the image is point symmetric
    (`circle_min_symmetry`); cornerSubPix is no centre model for a disc: next to a strong edge (a
    disc on a pole) it converges 0.4-1.0 px towards the edge, the same way on every render.
    Returns (p, method) with method in {'saddle', 'circle', 'corner', 'pick'}."""
    p = np.asarray(p, float)
    if kind in ("auto", "quadrant"):
        b = blurred if blurred is not None else smooth(img)
        q, s, status = saddle_iterate(b, p)
        if status == "converged" and s > 2.0:
            return q, "saddle"
        if kind == "quadrant" or status in ("not_converged", "degenerated"):
            # a saddle that drifts without settling, or stops being one, is an X too small or too
            # foreshortened to resolve (cornerSubPix then locks onto one of its edges, ~1 px off):
            # the click is the better estimate
            return p, "pick"
    if kind in ("auto", "circle"):
        q, score = radial_center(img, p, circle_radius_px, 0.0)
        if q is not None and score >= circle_min_radial and point_symmetry(img, q, circle_radius_px) >= \
                circle_min_symmetry:
            return q, "circle"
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


def _radial_ls(img, q, radius, sigma_px):
    """One radial-symmetry solve with the window centred at q: (centre, gx, gy, X, Y) or None."""
    R = int(math.ceil(1.5 * radius)) + 2  # the Gaussian window (sigma radius / 2) is ~0 at the patch edge
    h, w = img.shape[:2]
    x0, y0 = int(round(q[0])) - R, int(round(q[1])) - R
    if x0 < 0 or y0 < 0 or x0 + 2 * R + 1 > w or y0 + 2 * R + 1 > h:
        return None
    P = np.asarray(img[y0 : y0 + 2 * R + 1, x0 : x0 + 2 * R + 1], np.float32)
    if sigma_px > 0:
        P = cv2.GaussianBlur(P, (0, 0), sigma_px)
    a, b, c, d = P[:-1, :-1], P[:-1, 1:], P[1:, :-1], P[1:, 1:]
    gx = cv2.blur(0.5 * ((b - a) + (d - c)), (3, 3))
    gy = cv2.blur(0.5 * ((c - a) + (d - b)), (3, 3))
    g = np.arange(2 * R, dtype=np.float32) + 0.5
    X, Y = np.meshgrid(g + x0, g + y0)  # pixel-corner positions, image px
    g2 = gx * gx + gy * gy
    dist2 = (X - q[0]) ** 2 + (Y - q[1]) ** 2
    wgt = g2 * np.exp(-dist2 / (0.5 * radius * radius))
    gn = np.sqrt(g2) + 1e-12
    nx, ny = -gy / gn, gx / gn  # unit normal of each gradient line
    A = np.array([[np.sum(wgt * nx * nx), np.sum(wgt * nx * ny)], [np.sum(wgt * nx * ny), np.sum(wgt * ny * ny)]])
    if float(np.trace(A)) <= 1e-9 or np.linalg.cond(A) > 1e6:
        return None
    proj = nx * X + ny * Y
    rhs = np.array([np.sum(wgt * nx * proj), np.sum(wgt * ny * proj)])
    return np.linalg.solve(A, rhs), gx, gy, X, Y


def radial_center(img, p, radius: float = 10.0, sigma_px: float = 0.0, iters: int = 3, max_shift: float = 3.0):
    """Centre of a radially symmetric feature near p (u, v) px: a disc, a ring, a wheel hub or rim
    (a circle seen obliquely is an ellipse, which is point symmetric, so its centre is found too),
    a blob (with `sigma_px` smoothing first). Radial-symmetry centre after Parthasarathy (2012,
    Nature Methods 9:724): every intensity gradient (Roberts cross at the pixel corners, 3x3
    smoothed) defines a line; the centre is the point nearest all these lines in least squares
    weighted by |grad|^2 and a Gaussian window (sigma `radius`/2) around the centre. The window
    follows the centre: the fixed point is found by Newton steps (`iters`, Jacobian by finite
    differences), which converge where plain re-centring oscillates on an ellipse.
    Returns (q, radial score) or (None, 0); the score 0..1 is the share of windowed gradient
    energy pointing along the radius from q (~0.9 for rings and discs, ~0.25 for an X-corner,
    ~0.5 for random texture). The image of a circle's centre differs from the centre of its
    ellipse by ~f r^2 tan(tilt) / Z^2 px (0.02 px for a 5 px hub disc, 0.3 px for a 23 px tyre
    in the CCTV sample): keep `radius` to the hub's scale."""
    p = np.asarray(p, float)
    q = p.copy()
    hstep = 0.5
    for _ in range(iters):
        f0 = _radial_ls(img, q, radius, sigma_px)
        fx = _radial_ls(img, q + [hstep, 0], radius, sigma_px)
        fy = _radial_ls(img, q + [0, hstep], radius, sigma_px)
        if f0 is None or fx is None or fy is None:
            return None, 0.0
        r0 = f0[0] - q  # residual of the fixed point F(q) = q
        J = np.column_stack([(fx[0] - q - [hstep, 0] - r0) / hstep, (fy[0] - q - [0, hstep] - r0) / hstep])
        try:
            dq = -np.linalg.solve(J, r0)
        except np.linalg.LinAlgError:
            return None, 0.0
        if not np.all(np.isfinite(dq)) or np.hypot(*dq) > 2 * max_shift:
            dq = r0
        q = q + dq
        if math.hypot(q[0] - p[0], q[1] - p[1]) > max_shift:
            return None, 0.0
        if math.hypot(*dq) < 1e-3:
            break
    f = _radial_ls(img, q, radius, sigma_px)
    if f is None:
        return None, 0.0
    _, gx, gy, X, Y = f
    dx, dy = X - q[0], Y - q[1]
    d2 = dx * dx + dy * dy
    g2 = gx * gx + gy * gy
    m = np.exp(-d2 / (0.5 * radius * radius)) * (d2 >= 1.0) * g2
    e = float(m.sum())
    score = float((m * (gx * dx + gy * dy) ** 2 / (g2 * d2 + 1e-12)).sum() / e) if e > 1e-9 else 0.0
    return q, score


def symmetry_center(img, p, radius: float = 10.0, iters: int = 20, max_shift: float = 3.0):
    """Centre of point symmetry of the image near p (u, v) px: the q minimising the Gaussian-weighted
    (sigma `radius` / 2, within `radius`) squared difference between the image and itself turned by 180
    degrees about q, sum w(d) (I(q + d) - I(q - d))^2, by Gauss-Newton steps (image smoothed by 0.7 px,
    Sobel gradients, bilinear sampling). Any point-symmetric feature: a wheel hub or rim seen obliquely
    (an ellipse of any aspect ratio: the radial-symmetry centre needs gradients pointing at the centre,
    which a 3:1 ellipse's do not), with spokes or a hubcap turning with the wheel (a turn leaves point
    symmetry unchanged). Returns (q, conditioning) or (None, 0): conditioning = smaller / larger
    eigenvalue of the normal matrix (near 0: symmetric about every point of a line, as an edge is)."""
    R = int(math.ceil(radius)) + 1
    h, w = img.shape[:2]
    p = np.asarray(p, float)
    m = R + int(math.ceil(max_shift)) + 3
    x0, y0 = int(round(p[0])) - m, int(round(p[1])) - m
    if x0 < 0 or y0 < 0 or x0 + 2 * m + 1 > w or y0 + 2 * m + 1 > h:
        return None, 0.0
    sm = cv2.GaussianBlur(np.asarray(img[y0: y0 + 2 * m + 1, x0: x0 + 2 * m + 1], np.float32), (0, 0), 0.7)
    gx = cv2.Sobel(sm, cv2.CV_32F, 1, 0, ksize=3) / 8
    gy = cv2.Sobel(sm, cv2.CV_32F, 0, 1, ksize=3) / 8
    g = np.arange(-R, R + 1, dtype=np.float32)
    d2 = g[None, :] ** 2 + g[:, None] ** 2
    wt = (np.exp(-d2 / (2 * (radius / 2) ** 2)) * (d2 <= radius * radius)).ravel()
    size = (2 * R + 1, 2 * R + 1)
    q = p - [x0, y0]
    H = np.eye(2)
    for _ in range(iters):
        c = (float(q[0]), float(q[1]))
        P, Gx, Gy = (cv2.getRectSubPix(a, size, c) for a in (sm, gx, gy))
        r = (P - P[::-1, ::-1]).ravel()
        J = np.column_stack([(Gx - Gx[::-1, ::-1]).ravel(), (Gy - Gy[::-1, ::-1]).ravel()])
        H = J.T @ (J * wt[:, None])
        try:
            dq = -np.linalg.solve(H, J.T @ (wt * r))
        except np.linalg.LinAlgError:
            return None, 0.0
        if not np.all(np.isfinite(dq)):
            return None, 0.0
        q = q + dq
        if math.hypot(q[0] + x0 - p[0], q[1] + y0 - p[1]) > max_shift:
            return None, 0.0
        if math.hypot(*dq) < 1e-4:
            break
    ev = np.linalg.eigvalsh(H)
    return q + [x0, y0], (float(ev[0] / ev[1]) if ev[1] > 0 else 0.0)


def blob_refine(img, p, sigma_px: float = 4.0, iters: int = 8, max_shift: float = 3.0):
    """Centre of a blob (an unmarked head, a dark or bright spot) near p: the extremum of the
    scale-normalised Laplacian of Gaussian at scale `sigma_px` (~ blob radius / sqrt 2), located
    by fitting a quadric around the estimate as saddle_refine does (a maximum or minimum instead of
    a saddle). Returns (q, strength) or (None, 0) when there is no extremum or it runs further
    than `max_shift` px; strength = sqrt(det H) of the LoG response (grey levels/px^2, scaled)."""
    p = np.asarray(p, float)
    R = int(math.ceil(4 * sigma_px)) + 6
    h, w = img.shape[:2]
    x0, y0 = int(round(p[0])) - R, int(round(p[1])) - R
    if x0 < 0 or y0 < 0 or x0 + 2 * R + 1 > w or y0 + 2 * R + 1 > h:
        return None, 0.0
    P = cv2.GaussianBlur(np.asarray(img[y0 : y0 + 2 * R + 1, x0 : x0 + 2 * R + 1], np.float32), (0, 0), sigma_px)
    L = cv2.Laplacian(P, cv2.CV_32F, ksize=3) * float(sigma_px**2)
    radius = max(2.0, sigma_px / 2)
    dx, dy, wg, pinv = _grid(radius, 0.5)
    q = p - [x0, y0]
    strength = 0.0
    for _ in range(iters):
        if not (radius + 2 <= q[0] < 2 * R - radius - 2 and radius + 2 <= q[1] < 2 * R - radius - 2):
            return None, 0.0
        mx = (q[0] + dx).astype(np.float32).reshape(1, -1)
        my = (q[1] + dy).astype(np.float32).reshape(1, -1)
        vals = cv2.remap(L, mx, my, cv2.INTER_CUBIC).ravel() * wg
        a, b, c, d, e, _ = (pinv @ vals).tolist()
        det = 4 * a * c - b * b
        if det <= 0:
            return None, 0.0
        strength = math.sqrt(det)
        su, sv = -(2 * c * d - b * e) / det, -(2 * a * e - b * d) / det
        q = q + (su, sv)
        if math.hypot(q[0] + x0 - p[0], q[1] + y0 - p[1]) > max_shift:
            return None, 0.0
        if math.hypot(su, sv) < 1e-4:
            break
    return q + [x0, y0], strength


def wheel_shape(img, p, radius: float, n_angles: int = 72):
    """Shape of a wheel's rim ellipse about its pick p (u, v) px: (a, b, theta) semi-axes px along the
    ellipse's own x and y axes and its turn (rad), or None. Along rays from p (every 360 / n_angles degrees,
    out to 2.5 x `radius`, image smoothed by 1 px) the strongest edge of the rim's polarity (bright rim on a
    dark tyre when the centre is brighter than the ring at 2.5 x radius, else the reverse) is taken, and a
    centred ellipse is fitted to those points by least squares, keeping the 70 % that fit best (spokes,
    an occluder or another edge on the other rays)."""
    sm = cv2.GaussianBlur(np.asarray(img, np.float32), (0, 0), 1.0)
    t = np.linspace(0.0, 2 * np.pi, n_angles, endpoint=False)
    rr = np.arange(1.5, 2.5 * radius, 0.25)
    x = (p[0] + np.cos(t)[:, None] * rr[None]).astype(np.float32)
    y = (p[1] + np.sin(t)[:, None] * rr[None]).astype(np.float32)
    s = cv2.remap(sm, x, y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    sign = -1.0 if s[:, :4].mean() > s[:, -4:].mean() else 1.0  # bright centre: the rim edge goes bright -> dark
    rad = rr[np.argmax(np.diff(s, axis=1) * sign, axis=1)] + 0.125
    ex, ey = np.cos(t) * rad, np.sin(t) * rad
    m = np.column_stack([ex * ex, 2 * ex * ey, ey * ey])
    keep = np.ones(n_angles, bool)
    for _ in range(4):
        coef = np.linalg.lstsq(m[keep], np.ones(int(keep.sum())), rcond=None)[0]
        res = np.abs(m @ coef - 1)
        keep = res <= np.quantile(res, 0.7)
    ev, vec = np.linalg.eigh(np.array([[coef[0], coef[1]], [coef[1], coef[2]]]))
    if ev[0] <= 0:
        return None
    # ev ascending: the long axis (1 / sqrt(ev[0])) along vec[:, 0]; the shape's y axis is its long axis
    b, a = 1 / np.sqrt(ev)
    theta = (math.atan2(vec[1, 0], vec[0, 0]) - math.pi / 2 + math.pi / 2) % math.pi - math.pi / 2  # -pi/2..pi/2
    return float(a), float(b), float(theta)


def wheel_grid(shape, rho_max: float = 1.25, n_radii: int = 14, n_angles: int = 72):
    """Offsets (dx, dy) px, each (n_radii, n_angles) float32, of the elliptical polar grid of a wheel of
    `shape` (a, b, theta): rho = 0 .. rho_max of the rim ellipse (row) x the ellipse's parametric angle
    (column). A wheel's turn about its axle is a shift along the columns (an affine view keeps the
    parametric angle), and an occluder crossing the wheel covers a range of columns."""
    a, b, th = shape
    rho = np.linspace(0.0, rho_max, n_radii)[:, None]
    t = np.linspace(0.0, 2 * np.pi, n_angles, endpoint=False)[None, :]
    x, y = rho * a * np.cos(t), rho * b * np.sin(t)
    c, s = math.cos(th), math.sin(th)
    return (c * x - s * y).astype(np.float32), (s * x + c * y).astype(np.float32)


def wheel_polar(img, p, grid) -> np.ndarray | None:
    """The image sampled on the wheel grid centred at p (bilinear), normalised to zero mean and unit std
    (exposure), or None when the grid leaves the image or the patch is flat."""
    h, w = img.shape[:2]
    x, y = grid[0] + np.float32(p[0]), grid[1] + np.float32(p[1])
    if x.min() < 0 or y.min() < 0 or x.max() > w - 1 or y.max() > h - 1:
        return None
    s = cv2.remap(np.asarray(img, np.float32), x, y, cv2.INTER_LINEAR)
    s = s - s.mean()
    sd = float(s.std())
    return s / sd if sd > 1e-6 else None


def wheel_match(img, p, grid, ref, keep: float = 0.5, turn: bool = True) -> float:
    """Correlation (-1..1) of the wheel's polar image at p with its reference `ref`, over the `keep`
    fraction of angle columns that match best (an occluder covering a sector, glare on part of the rim, are
    left out): 1 - mean squared difference of those columns / (2 x rows); with `turn`, the best over every
    turn of the wheel (cyclic shift of the columns: spokes and a hubcap turn with it). -1 outside the image."""
    s = wheel_polar(img, p, grid)
    if s is None:
        return -1.0
    n = ref.shape[1]
    k = max(1, int(round(keep * n)))
    if not turn:
        col = ((s - ref) ** 2).sum(axis=0)
        return float(1.0 - np.sort(col)[:k].mean() / (2 * ref.shape[0]))
    # col[t, j] = |s_j|^2 + |ref_(j - t)|^2 - 2 s_j . ref_(j - t), for every turn t (rows) and column j
    idx = (np.arange(n)[None, :] - np.arange(n)[:, None]) % n
    cross = s.T @ ref  # (j, m): column j of s . column m of ref
    col = (s * s).sum(axis=0)[None, :] + (ref * ref).sum(axis=0)[idx] - 2 * cross[np.arange(n)[None, :], idx]
    best = np.partition(col, k - 1, axis=1)[:, :k].mean(axis=1).min()
    return float(1.0 - best / (2 * ref.shape[0]))


def wheel_center(img, p, grid, ref, keep: float = 0.5, max_shift: float = 3.0):
    """Centre of a wheel near p (u, v) px: the position whose polar image (wheel_grid) best matches the
    reference polar image `ref` (the wheel in its pick frame, centred on the pick) over its best `keep`
    columns, any turn (wheel_match). A grid search at 1 px within `max_shift`, then pattern steps of 0.5, 0.25,
    0.1 and 0.05 px. Returns (q, correlation) or (None, -1) when nothing inside the image matched."""
    img = np.asarray(img, np.float32)
    p = np.asarray(p, float)
    xs = np.arange(-math.floor(max_shift), math.floor(max_shift) + 1e-9, 1.0)
    best, q = -np.inf, None
    for dy in xs:
        for dx in xs:
            if dx * dx + dy * dy <= max_shift * max_shift:
                v = wheel_match(img, p + (dx, dy), grid, ref, keep)
                if v > best:
                    best, q = v, p + (dx, dy)
    if q is None or best <= -1.0:
        return None, -1.0
    for step in (0.5, 0.25, 0.1, 0.05):
        moved = True
        while moved:
            moved = False
            for d in ((step, 0.0), (-step, 0.0), (0.0, step), (0.0, -step)):
                c = q + d
                if math.hypot(*(c - p)) > max_shift:
                    continue
                v = wheel_match(img, c, grid, ref, keep)
                if v > best + 1e-12:
                    best, q, moved = v, c, True
    return q, float(best)
