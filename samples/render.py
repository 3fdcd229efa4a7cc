"""Accurate synthetic rendering of planar scenes, for samples with exact ground truth.

A scene is a list of planar layers drawn back to front. Each layer is a plane with an origin and
two in-plane unit axes (a, b) in world metres, possibly moving per frame, and a texture made of
shapes defined in plane coordinates (metres). Every output pixel is the box-filtered average of
s x s sub-samples, each traced exactly through the camera model (distortion included) onto the
plane: no interpolation, no approximations of perspective. A quadrant (X-corner) target's
centre therefore lands in the image exactly at the projection of its world centre, and the
rendering error of a corner location is far below 0.01 px (checked in tests).
Only the pixels within UNIFORM_MARGIN_PX of a shape edge (the edges projected into the image) are
sub-sampled; any other pixel sees one value over its whole area, which its centre gives (the same
image, tested against sub-sampling every pixel; ADAPTIVE = False does that).

Pixel convention: OpenCV, integer coordinates at pixel centres.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from matplotlib.path import Path as MplPath

# --- shapes in plane coordinates ------------------------------------------------------------


@dataclass
class Quadrant:
    """Crash-test quadrant target: disc of radius r (m), alternating black/white quadrants,
    rotated by angle_rad in the plane. Its centre is the X-corner."""

    ca: float
    cb: float
    r: float
    angle_rad: float = 0.0
    light: float = 235.0
    dark: float = 20.0

    def eval(self, a, b):
        c, s = np.cos(self.angle_rad), np.sin(self.angle_rad)
        p = (a - self.ca) * c + (b - self.cb) * s
        q = -(a - self.ca) * s + (b - self.cb) * c
        m = p * p + q * q <= self.r * self.r
        v = np.where(p * q > 0, self.light, self.dark)
        return m, v

    def edges(self):
        """Where eval changes (plane coords, polylines): the rim and the two diameters between quadrants."""
        c, s = np.cos(self.angle_rad), np.sin(self.angle_rad)
        ax, bx = np.array([c, s]) * self.r, np.array([-s, c]) * self.r
        o = np.array([self.ca, self.cb])
        return [_circle(self.ca, self.cb, self.r), np.array([o - ax, o + ax]), np.array([o - bx, o + bx])]

    def bbox(self):
        return self.ca - self.r, self.ca + self.r, self.cb - self.r, self.cb + self.r


@dataclass
class Checker2:
    """Floor target: 2x2 checker of side `half` per square around (ca, cb) (an X-corner)."""

    ca: float
    cb: float
    half: float
    light: float = 235.0
    dark: float = 20.0

    def eval(self, a, b):
        p, q = a - self.ca, b - self.cb
        m = (np.abs(p) <= self.half) & (np.abs(q) <= self.half)
        return m, np.where(p * q > 0, self.light, self.dark)

    def edges(self):
        a, b, h = self.ca, self.cb, self.half
        sq = np.array([[a - h, b - h], [a + h, b - h], [a + h, b + h], [a - h, b + h], [a - h, b - h]])
        return [sq, np.array([[a - h, b], [a + h, b]]), np.array([[a, b - h], [a, b + h]])]

    def bbox(self):
        h = self.half
        return self.ca - h, self.ca + h, self.cb - h, self.cb + h


@dataclass
class Disc:
    ca: float
    cb: float
    r: float
    value: float

    def eval(self, a, b):
        return (a - self.ca) ** 2 + (b - self.cb) ** 2 <= self.r * self.r, self.value

    def edges(self):
        return [_circle(self.ca, self.cb, self.r)]

    def bbox(self):
        return self.ca - self.r, self.ca + self.r, self.cb - self.r, self.cb + self.r


@dataclass
class Polygon:
    pts: np.ndarray  # (N,2) plane coords (m)
    value: float

    def __post_init__(self):
        self.pts = np.asarray(self.pts, float)
        self._path = MplPath(self.pts)

    def eval(self, a, b):
        inside = self._path.contains_points(np.column_stack([a.ravel(), b.ravel()])).reshape(a.shape)
        return inside, self.value

    def edges(self):
        return [np.vstack([self.pts, self.pts[:1]])]

    def bbox(self):
        return self.pts[:, 0].min(), self.pts[:, 0].max(), self.pts[:, 1].min(), self.pts[:, 1].max()


def _circle(ca, cb, r, n=256):
    """Closed polyline of n chords on the circle (chord sag r (1 - cos(pi / n)): 7.5e-5 r)."""
    ang = np.linspace(0, 2 * np.pi, n + 1)
    return np.column_stack([ca + r * np.cos(ang), cb + r * np.sin(ang)])


def rect(a0, b0, a1, b1, value):
    return Polygon([[a0, b0], [a1, b0], [a1, b1], [a0, b1]], value)


def segment(p0, p1, width, value):
    """A limb: rectangle of `width` (m) from p0 to p1 (plane coords)."""
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    d = p1 - p0
    n = np.array([-d[1], d[0]]) / (np.linalg.norm(d) + 1e-12) * width / 2
    return Polygon([p0 + n, p1 + n, p1 - n, p0 - n], value)


@dataclass
class Smooth:
    """Full-extent background with a gentle low-frequency shading (no edges)."""

    extent: tuple
    base: float
    amp: float = 6.0

    def eval(self, a, b):
        a0, a1, b0, b1 = self.extent
        m = (a >= a0) & (a <= a1) & (b >= b0) & (b <= b1)
        return m, self.base + self.amp * np.sin(0.7 * a + 0.3) * np.sin(0.9 * b + 1.1)

    def bbox(self):
        return self.extent


# --- layers -----------------------------------------------------------------------------------


@dataclass
class Layer:
    """A plane (origin + unit axes a, b in world m) carrying shapes; later shapes draw on top."""

    name: str
    origin: np.ndarray
    axis_a: np.ndarray
    axis_b: np.ndarray
    shapes: list = field(default_factory=list)
    supersample: int = 4

    def world(self, ab):
        ab = np.atleast_2d(np.asarray(ab, float))
        return self.origin + ab[:, :1] * self.axis_a + ab[:, 1:2] * self.axis_b

    @property
    def normal(self):
        n = np.cross(self.axis_a, self.axis_b)
        return n / np.linalg.norm(n)

    def bbox(self):
        bbs = np.array([s.bbox() for s in self.shapes])
        return bbs[:, 0].min(), bbs[:, 1].max(), bbs[:, 2].min(), bbs[:, 3].max()

    def eval(self, a, b):
        alpha = np.zeros(a.shape, bool)
        val = np.zeros(a.shape, float)
        for s in self.shapes:
            m, v = s.eval(a, b)
            val = np.where(m, v, val)
            alpha |= m
        return alpha, val

    def plane_coords(self, cam, u, v):
        """Pixel samples (arrays) -> plane coords (a, b) and a validity mask (in front of camera)."""
        xn = _normalized(cam, u, v)
        x, y = xn[..., 0], xn[..., 1]
        R = cam.R  # world ray direction d = R^T [x, y, 1] = x R[0] + y R[1] + R[2]
        c = cam.position
        n = self.normal

        def dot(vec):  # d . vec as a linear form in (x, y)
            k = R @ vec
            return x * k[0] + y * k[1] + k[2]

        with np.errstate(divide="ignore", invalid="ignore"):
            s = ((self.origin - c) @ n) / dot(n)
        ok = np.isfinite(s) & (s > 0)
        co = c - self.origin
        return co @ self.axis_a + s * dot(self.axis_a), co @ self.axis_b + s * dot(self.axis_b), ok


def _normalized(cam, u, v):
    """Ideal normalised coordinates of pixel samples (any shape), distortion removed."""
    if np.any(cam.dist):
        xn = cam.undistort_normalized(np.column_stack([u.ravel(), v.ravel()]))
        return xn.reshape(u.shape + (2,))
    return np.stack([(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy], axis=-1)


def _image_bbox(cam, layer, shape_bbox, w, h, margin=3):
    a0, a1, b0, b1 = shape_bbox
    g = np.linspace(0, 1, 9)
    A, B = np.meshgrid(a0 + (a1 - a0) * g, b0 + (b1 - b0) * g)
    pts = layer.world(np.column_stack([A.ravel(), B.ravel()]))
    if np.any(cam.depth(pts) <= 0.05):
        return 0, w - 1, 0, h - 1
    px = cam.project(pts)
    u0, v0 = np.floor(px.min(0)).astype(int) - margin
    u1, v1 = np.ceil(px.max(0)).astype(int) + margin
    return max(u0, 0), min(u1, w - 1), max(v0, 0), min(v1, h - 1)


def render_layer(img, cam, layer, shapes=None, supersample=None, rows=None, box=None):
    """Composite `layer` (or a subset of its shapes) onto float image `img` in place; `rows`
    (v0, v1) limits it to those image rows (inclusive), for a rolling-shutter render; `box`
    (u0, u1, v0, v1), when given, is a pixel box known to hold the shapes (else it is computed):
    pixels outside the shapes are left exactly as they are, so any box holding them gives the same image."""
    h, w = img.shape
    shapes = layer.shapes if shapes is None else shapes
    s = supersample or layer.supersample
    sub = Layer(layer.name, layer.origin, layer.axis_a, layer.axis_b, shapes)
    u0, u1, v0, v1 = box if box is not None else _image_bbox(cam, sub, sub.bbox(), w, h)
    if rows is not None:
        v0, v1 = max(v0, rows[0]), min(v1, rows[1])
    if u1 < u0 or v1 < v0:
        return
    offs = (np.arange(s) + 0.5) / s - 0.5
    # process in row bands to bound memory
    band = max(1, int(2_000_000 // (max(1, (u1 - u0 + 1)) * s * s)))
    for vb in range(v0, v1 + 1, band):
        ve = min(v1, vb + band - 1)
        ny, nx = ve - vb + 1, u1 - u0 + 1
        # a rolling-shutter row (rows given) is sub-sampled whole: finding its edges per row costs more
        if s > 1 and rows is None and ADAPTIVE:
            A, AV, mixed = _uniform_pixels(sub, cam, u0, u1, vb, ve)
            if mixed.any():  # only pixels near an edge are sub-sampled: s x s samples each
                iv, iu = np.nonzero(mixed)
                U = (u0 + iu)[:, None, None] + offs[None, None, :]
                V = (vb + iv)[:, None, None] + offs[None, :, None]
                U, V = np.broadcast_to(U, (len(iu), s, s)), np.broadcast_to(V, (len(iu), s, s))
                a, b, ok = sub.plane_coords(cam, U, V)
                alpha, val = sub.eval(np.where(ok, a, 1e9), np.where(ok, b, 1e9))
                alpha &= ok
                A[iv, iu] = alpha.mean(axis=(1, 2))
                AV[iv, iu] = (alpha * val).mean(axis=(1, 2))
        else:
            us = (np.arange(u0, u1 + 1)[:, None] + offs[None, :]).ravel()
            vs = (np.arange(vb, ve + 1)[:, None] + offs[None, :]).ravel()
            U, V = np.meshgrid(us, vs)
            a, b, ok = sub.plane_coords(cam, U, V)
            alpha, val = sub.eval(np.where(ok, a, 1e9), np.where(ok, b, 1e9))
            alpha &= ok
            A = alpha.reshape(ny, s, nx, s).mean(axis=(1, 3))
            AV = (alpha * val).reshape(ny, s, nx, s).mean(axis=(1, 3))
        region = img[vb : ve + 1, u0 : u1 + 1]
        region *= 1 - A
        region += AV


ADAPTIVE = True  # sub-sample only the pixels near a shape edge (False: every pixel, s x s samples)
UNIFORM_MARGIN_PX = 2  # pixels within this many of a projected shape edge are sub-sampled
EDGE_STEP_PX = 0.25  # spacing of the projected edge samples (image px)


def _uniform_pixels(sub, cam, u0, u1, v0, v1):
    """The pixels of box u0..u1, v0..v1 (inclusive) that no shape edge crosses: every shape's edges
    (where its eval changes; `edges()`, polylines in plane coords) are sampled every EDGE_STEP_PX in
    the image, and the pixels within UNIFORM_MARGIN_PX of a sample are `mixed`; the others see one
    value over their whole area, read at the pixel centre. Returns (A, AV, mixed): coverage and
    coverage x value of the uniform pixels (0 elsewhere), and the mask of pixels to sub-sample (all of
    them when a shape has no edges, e.g. Smooth shading, or the layer reaches behind the camera)."""
    ny, nx = v1 - v0 + 1, u1 - u0 + 1
    everything = (np.zeros((ny, nx)), np.zeros((ny, nx)), np.ones((ny, nx), bool))
    lines = []
    for shp in sub.shapes:
        if not hasattr(shp, "edges"):
            return everything
        lines += shp.edges()
    pts = []
    for ln in lines:
        w = sub.world(ln)
        if np.any(cam.depth(w) <= 0.05):
            return everything
        px = cam.project(w)
        seg = np.linalg.norm(np.diff(px, axis=0), axis=1)
        for k, n in enumerate(np.ceil(seg / EDGE_STEP_PX).astype(int) + 1):
            f = np.linspace(0.0, 1.0, n)[:, None]
            pts.append(ln[k] + f * (ln[k + 1] - ln[k]))
    m = UNIFORM_MARGIN_PX
    mixed = np.zeros((ny + 2 * m, nx + 2 * m), bool)
    if pts:
        q = np.rint(cam.project(sub.world(np.vstack(pts)))).astype(int)
        q = q[(q[:, 0] >= u0 - m) & (q[:, 0] <= u1 + m) & (q[:, 1] >= v0 - m) & (q[:, 1] <= v1 + m)]
        mixed[q[:, 1] - v0 + m, q[:, 0] - u0 + m] = True
    grown = np.zeros((ny, nx), bool)
    for dv in range(2 * m + 1):  # a pixel is mixed when an edge sample lies within m pixels of it
        for du in range(2 * m + 1):
            grown |= mixed[dv: dv + ny, du: du + nx]
    U, V = np.meshgrid(np.arange(u0, u1 + 1, dtype=float), np.arange(v0, v1 + 1, dtype=float))
    a, b, ok = sub.plane_coords(cam, U, V)
    alpha, val = sub.eval(np.where(ok, a, 1e9), np.where(ok, b, 1e9))
    inside = alpha & ok & ~grown
    return inside.astype(float), np.where(inside, val, 0.0), grown


FINE_TYPES = (Quadrant, Checker2)  # small targets, rendered at FINE sub-samples per pixel side
FINE = 16


def render_layer_fine(img, cam, layer, fine_types=FINE_TYPES, fine=FINE, rows=None):
    """Render a layer: coarse shapes at the layer's supersampling, then small targets at `fine`."""
    coarse = [s for s in layer.shapes if not isinstance(s, fine_types)]
    if coarse:
        render_layer(img, cam, layer, coarse, rows=rows)
    for s in layer.shapes:
        if isinstance(s, fine_types):
            render_layer(img, cam, layer, [s], supersample=fine, rows=rows)


def render_rolling(img, cam, layer_at, t0, s_per_row, margin=4):
    """Rolling-shutter render of a moving layer: image row v shows `layer_at(t0 + v * s_per_row)`
    (row 0 exposed at t0, read out top to bottom). Exact per row; the sub-rows of one row share
    its time (an error of s_per_row / 2 at most)."""
    h, w = img.shape
    ends = [layer_at(t0), layer_at(t0 + (h - 1) * s_per_row)]

    def parts(L):  # render_layer_fine's calls: the coarse shapes together, then each fine shape
        coarse = [s for s in L.shapes if not isinstance(s, FINE_TYPES)]
        return ([(coarse, None)] if coarse else []) + [([s], FINE) for s in L.shapes if isinstance(s, FINE_TYPES)]

    def box_of(L, shapes):
        sub = Layer(L.name, L.origin, L.axis_a, L.axis_b, shapes)
        return _image_bbox(cam, sub, sub.bbox(), w, h)

    # each part's pixel box over the read-out (its boxes at the first and last row's time, + margin,
    # within the image): a row outside it draws nothing of that part, so it is not rendered at all
    boxes = []
    for k in range(len(parts(ends[0]))):
        bb = np.array([box_of(L, parts(L)[k][0]) for L in ends])
        boxes.append((max(0, bb[:, 0].min() - margin), min(w - 1, bb[:, 1].max() + margin),
                      max(0, bb[:, 2].min() - margin), min(h - 1, bb[:, 3].max() + margin)))
    v_lo, v_hi = min((b[2] for b in boxes), default=h), max((b[3] for b in boxes), default=-1)
    for v in range(v_lo, v_hi + 1):
        L = layer_at(t0 + v * s_per_row)
        pp = parts(L)
        if len(pp) != len(boxes):  # the layer's shapes changed during the read-out: render them all
            render_layer_fine(img, cam, L, rows=(v, v))
            continue
        for (shapes, ss), box in zip(pp, boxes):
            if box[2] <= v <= box[3]:
                render_layer(img, cam, L, shapes, supersample=ss, rows=(v, v), box=box)


def covered(cam, layers, px_list):
    """True where any of `layers` covers each pixel position (N,2) (occlusion test)."""
    px = np.asarray(px_list, float).reshape(-1, 2)
    out = np.zeros(len(px), bool)
    for L in layers:
        a, b, ok = L.plane_coords(cam, px[:, 0], px[:, 1])
        alpha, _ = L.eval(np.where(ok, a, 1e9), np.where(ok, b, 1e9))
        out |= alpha & ok
    return out
