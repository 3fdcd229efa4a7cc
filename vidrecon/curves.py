"""Curve models for measured motion histories y(t), their automatic selection, and the
propagation of uncertainty to values and time derivatives.

Families (t in seconds, y in the coordinate's unit):
  polynomial(d)        least squares on the scaled domain (numpy.polynomial.Polynomial)
  smoothing_spline     cubic smoothing spline (scipy.interpolate.make_smoothing_spline),
                       smoothing chosen by the same cross-validation as the model choice
  braking              constant speed, then constant deceleration from a fitted onset time:
                       y = c0 + c1 (t - t_ref) - a/2 max(t - t_on, 0)^2   (velocity continuous)
  free_flight          a body released at a fitted time and then ballistic:
                       y = c0 + c1 (t - t_ref) + c2 max(t - t_on, 0) + c3 max(t - t_on, 0)^2
                       with c3 = -g/2 (g given, `free_flight(g=9.81)`) or fitted (`free_flight(g fitted)`);
                       a track that is airborne throughout is the pure parabola (no onset).

Every fitted model is a linear smoother of the data: the value or a derivative at times t_e
is G(t_e) @ y, exactly (polynomial, spline at fixed smoothing, piecewise models at fixed onset)
or to first order (the onset time, through the Gauss-Newton Jacobian). Uncertainty of any such
quantity is therefore G Sigma G^T for the noise covariance Sigma of y, and re-evaluating G @ y'
for perturbed data y' (calibration, pick, plane draws) propagates the geometry by Monte Carlo
without refitting.

Selection: h-block cross-validation (Burman, Chow & Nolan 1994 style): samples are grouped in
blocks of consecutive frames, block j belongs to fold j mod K; each fold is predicted from a
fit to the others. Blocks keep serially correlated tracking noise from rewarding over-fitting.
The score is the weighted RMS of the held-out prediction errors. Model weights for the
model-selection uncertainty are exp(-Delta/2) with Delta = n_eff ln(MSE_i / MSE_best), n_eff the
sample count corrected for lag-1 autocorrelation (Burnham & Anderson 2002, unconditional
variance).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from math import factorial
from typing import Callable

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from numpy.polynomial import Polynomial
from scipy.interpolate import BSpline, make_smoothing_spline as scipy_spline
from scipy.linalg import get_lapack_funcs, solve_banded
from scipy.optimize import minimize_scalar
import scipy.sparse as sp
from scipy.special import stdtrit

from vidrecon.errors import VidreconError

Z95 = 1.959963984540054


def student_t_ppf(q, dof):
    """Student's t quantile: scipy.stats.t.ppf(q, dof) for 0 < q < 1 (which calls scipy.special.stdtrit, so the
    same bits), without importing scipy.stats (with scipy.signal, ~0.5 s of CPU at every run's start)."""
    return stdtrit(dof, q)


def ar1_filter(H, a):
    """f_j = h_j + a f_(j-1) along the rows of H (2-D): scipy.signal.lfilter([1], [1, -a], H, axis=1) with the
    same floating-point operations in the same order (its direct form II transposed: y = x * 1 + z, z = x * 0 -
    y * (-a)), so the same bits, signed zeros included, and its C order (tests/test_curves.py), without importing
    scipy.signal (docs/performance.md, "The speed pipeline's fixed costs")."""
    HT = np.ascontiguousarray(np.asarray(H, float).T)
    f = np.empty_like(HT)
    na = -a
    z = np.zeros(HT.shape[1:])
    for j in range(len(HT)):
        x = HT[j]
        y = x * 1.0 + z
        f[j] = y
        z = x * 0.0 - y * na
    return np.ascontiguousarray(f.T)  # C order as lfilter returns it: einsum over it then sums in the same order


# --------------------------------------------------------------------------------------------
@dataclass
class Fit:
    """A model fitted to (t, y) with weights w (1/sigma^2, relative)."""

    family: str
    label: str
    n_params: float
    t: np.ndarray
    y: np.ndarray
    w: np.ndarray
    params: dict
    _ev: Callable = field(repr=False)
    _G: Callable = field(repr=False)

    def __call__(self, t, order=0):
        return self._ev(np.asarray(t, float), order)

    def influence(self, t, order=0) -> np.ndarray:
        """(m, n) matrix G: d^order y_fit/dt^order at times t = G @ y (first order for onsets)."""
        return self._G(np.atleast_1d(np.asarray(t, float)), order)

    @property
    def residuals(self):
        return self.y - self(self.t)


def _domain(t, domain):
    t0, t1 = (float(np.min(t)), float(np.max(t))) if domain is None else (float(domain[0]), float(domain[1]))
    if t1 <= t0:
        t1 = t0 + 1.0
    return t0, t1


def _wls_operator(A, w):
    """M with beta = M @ y for weighted least squares of y on columns A."""
    sw = np.sqrt(w)
    return np.linalg.pinv(A * sw[:, None], rcond=1e-12) * sw[None, :]


# --------------------------------------------------------------------------------------------
def fit_polynomial(t, y, w, degree, domain=None) -> Fit:
    t0, t1 = _domain(t, domain)
    k = 2.0 / (t1 - t0)

    def s_of(tt):
        return (2 * tt - (t0 + t1)) / (t1 - t0)

    A = np.vander(s_of(t), degree + 1, increasing=True)
    M = _wls_operator(A, w)
    coef = M @ y
    P = Polynomial(coef, domain=[t0, t1])

    def ev(tt, order):
        return (P.deriv(order) if order else P)(tt)

    def basis(tt, order):
        s = s_of(tt)
        B = np.zeros((len(s), degree + 1))
        for j in range(order, degree + 1):
            B[:, j] = factorial(j) / factorial(j - order) * s ** (j - order) * k**order
        return B

    return Fit("polynomial", f"polynomial({degree})", degree + 1, t, y, w,
               {"degree": degree, "coef": coef.tolist(), "domain_s": [t0, t1]}, ev, lambda tt, o: basis(tt, o) @ M)


def _divided_diff_coeffs(xw):
    """1 / prod_(k != i) (x_i - x_k) for each window (last axis) of xw: scipy's
    _coeff_of_divided_diff for many windows at once, multiplying in the same order (same bits)."""
    m = xw.shape[-1]
    res = np.empty_like(xw)
    for i in range(m):
        pp = np.ones(xw.shape[:-1])
        for k in range(m):
            if k != i:
                pp = pp * (xw[..., i] - xw[..., k])
        res[..., i] = 1.0 / pp
    return res


def make_smoothing_spline(x, y, w=None, lam=None, _system=False):
    """scipy.interpolate.make_smoothing_spline (SciPy 1.17, lam given, axis 0) with its per-sample
    Python loops vectorized: the same operations in the same order, so the same bits (tested
    against SciPy in tests/test_curves.py), ~100x faster on a 3000-sample track."""
    if lam is None or np.ndim(lam) != 0:
        return scipy_spline(x, y, w, lam=lam)
    system = SplineSystem(x, y, w)
    if lam < 0.0:
        raise ValueError("Regularization parameter should be non-negative")
    if _system:  # the banded system (5, n) and the knots, for SplineInfluence
        return system.X + lam * system.wE, system.t
    return system.spline(lam)


class SplineSystem:
    """What make_smoothing_spline(x, y, w, lam) computes before it uses lam: the banded design X and
    penalty wE (5, n) and the knots t (_spline_system). `spline(lam)` then solves (X + lam wE) c = y
    as make_smoothing_spline does, so the same bits, for any number of lam values on one system
    (cross-validating the penalty: spline_cv_scores)."""

    def __init__(self, x, y, w=None):
        self.X, self.wE, self.t, self.y, self.y_shape1 = _spline_system(x, y, w)

    def spline(self, lam):
        """The BSpline make_smoothing_spline(x, y, w, lam=lam) returns (lam a scalar)."""
        if lam < 0.0:
            raise ValueError("Regularization parameter should be non-negative")
        return _solve_spline(self.X, self.wE, self.t, self.y, self.y_shape1, lam)


_DGBSV, = get_lapack_funcs(("gbsv",), (np.zeros((5, 5)), np.zeros(5)))


def solve_banded_22(ab, b):
    """scipy.linalg.solve_banded((2, 2), ab, b) for a float64 band ab (5, n), n >= 2, and b (n,) or (n, m): its
    checks (finite, shapes) and its LAPACK gbsv call with the same arguments, so the same bits, without the
    ~0.15 ms a call of its generic wrapper costs (27 penalties x 5 folds per fitted quantity)."""
    a1, b1 = np.asarray_chkfinite(ab), np.asarray_chkfinite(b)
    if a1.dtype != np.float64 or b1.dtype != np.float64 or a1.shape[0] != 5 or a1.shape[-1] < 2:
        return solve_banded((2, 2), ab, b)
    if a1.shape[-1] != b1.shape[0]:
        raise ValueError("shapes of ab and b are not compatible.")
    a2 = np.zeros((7, a1.shape[1]))
    a2[2:, :] = a1
    _, _, x, info = _DGBSV(2, 2, a2, b1, overwrite_ab=True, overwrite_b=False)
    if info == 0:
        return x
    if info > 0:
        raise np.linalg.LinAlgError("singular matrix")
    raise ValueError(f"illegal value in {-info}-th argument of internal gbsv")


def _spline_system(x, y, w):
    """make_smoothing_spline's checks and its lam-independent banded matrices: X, wE, t, y, y.shape[1:]."""
    x = np.ascontiguousarray(x, dtype=float)
    y = np.ascontiguousarray(y, dtype=float)
    if np.any(x[1:] - x[:-1] <= 0):
        raise ValueError("``x`` should be an ascending array")
    if x.ndim != 1 or x.shape[0] != y.shape[0]:
        raise ValueError(f"``x`` should be 1D and {x.shape = } == {y.shape = }")
    w = np.ones(len(x)) if w is None else np.ascontiguousarray(w)
    if np.any(w <= 0):
        raise ValueError("Invalid vector of weights")
    t = np.r_[[x[0]] * 3, x, [x[-1]] * 3]
    n = x.shape[0]
    if n <= 4:
        raise ValueError("``x`` and ``y`` length must be at least 5")
    y_shape1 = y.shape[1:]
    if y_shape1 != ():
        y = y.reshape((n, -1))
    X_bspl = BSpline.design_matrix(x, t, 3)
    # every entry SciPy reads from the sparse design matrix, in one fancy-index call (one sparse
    # __getitem__ costs ~50-170 us; SciPy made 11 per fit, ~0.8 s of motion on a 100-frame clip);
    # the same stored values, so the same bits
    m, nb = np.arange(n - 4), n + 2
    rr = np.r_[m + 1, m + 2, m + 3, 0, 1, 1, 2, n - 3, n - 2, n - 2, n - 1]
    cc = np.r_[m + 3, m + 3, m + 3, 0, 1, 2, 2, nb - 3, nb - 2, nb - 3, nb - 1]
    vals = np.asarray(X_bspl[rr, cc], float).ravel()
    diag, (b00, b11, b12, b22, bm3m3, bm2m2, bm2m3, bm1m1) = vals[:3 * (n - 4)].reshape(3, n - 4), vals[3 * (n - 4):]
    X = np.zeros((5, n))
    X[1:4, 2: -2] = diag
    X[1, 1] = b00
    X[2, :2] = ((x[2] + x[1] - 2 * x[0]) * b00, b11 + b12)
    X[3, :2] = ((x[2] - x[0]) * b11, b22)
    X[1, -2:] = (bm3m3, (x[-1] - x[-3]) * bm2m2)
    X[2, -2:] = (bm2m3 + bm2m2, (2 * x[-1] - x[-2] - x[-3]) * bm1m1)
    X[3, -2] = bm1m1
    wE = np.zeros((5, n))
    wE[2:, 0] = _divided_diff_coeffs(x[:3]) / w[:3]
    wE[1:, 1] = _divided_diff_coeffs(x[:4]) / w[:4]
    xw, ww = sliding_window_view(x, 5), sliding_window_view(w, 5)  # window j-2..j+2 for j = 2..n-3
    wE[:, 2:n - 2] = ((x[4:] - x[:-4])[:, None] * _divided_diff_coeffs(xw) / ww).T
    wE[:-1, -2] = -_divided_diff_coeffs(x[-4:]) / w[-4:]
    wE[:-2, -1] = _divided_diff_coeffs(x[-3:]) / w[-3:]
    wE *= 6
    return X, wE, t, y, y_shape1


def _solve_spline(X, wE, t, y, y_shape1, lam):
    """The rest of make_smoothing_spline: solve (X + lam wE) c = y, the BSpline of c."""
    c = solve_banded_22(X + lam * wE, y)
    c = c.reshape((c.shape[0], *y_shape1))
    c0, c1 = c[0:1, ...], c[1:2, ...]
    cm0, cm1 = c[-1:-2:-1, ...], c[-2:-3:-1, ...]
    c_ = np.r_[c0 * (t[5] + t[4] - 2 * t[3]) + c1,
               c0 * (t[5] - t[3]) + c1,
               c[1: -1, ...],
               cm0 * (t[-4] - t[-6]) + cm1,
               cm0 * (2 * t[-4] - t[-5] - t[-6]) + cm1]
    return BSpline.construct_fast(np.asarray(t), np.asarray(c_), 3, axis=0)


class SplineInfluence:
    """Rows of a smoothing spline's influence matrix (d^order fit / d y at given points) from its
    banded system, without the n x n operator: G = B_d(x) T M^-1, B_d the B-spline basis (of the
    derivative), T natural -> B-spline coefficients, M the banded (5-diagonal) system; G^T comes
    from one banded solve with M^T per block of rows. Memory rows x n, time ~n per row."""

    def __init__(self, x, w, lam):
        ab, t = make_smoothing_spline(x, np.zeros(len(x)), w, lam=lam, _system=True)
        n = len(x)
        abT = np.zeros_like(ab)  # band storage of M^T: abT[r, j] = ab[4 - r, j + r - 2]
        for r in range(5):
            sh = r - 2
            lo, hi = max(0, -sh), min(n, n - sh)
            abT[r, lo:hi] = ab[4 - r, lo + sh:hi + sh]
        self.abT, self.t, self.n, self.x = abT, t, n, np.asarray(x, float)
        rows, cols, vals = [], [], []

        def put(i, j, v):
            rows.append(i), cols.append(j), vals.append(v)

        put(0, 0, t[5] + t[4] - 2 * t[3]), put(0, 1, 1.0)
        put(1, 0, t[5] - t[3]), put(1, 1, 1.0)
        for j in range(1, n - 1):
            put(j + 1, j, 1.0)
        put(n, n - 1, t[-4] - t[-6]), put(n, n - 2, 1.0)
        put(n + 1, n - 1, 2 * t[-4] - t[-5] - t[-6]), put(n + 1, n - 2, 1.0)
        self.T = sp.csr_array((vals, (rows, cols)), shape=(n + 2, n))

    def basis(self, xx, order):
        """Sparse (len(xx), n + 2): the order-th derivative of each cubic B-spline at xx."""
        t, k, D = self.t, 3, None
        for _ in range(order):  # d/dx sum c_i B_i,k = sum k (c_(i+1) - c_i) / (t_(i+k+1) - t_(i+1)) B_i,k-1
            m = len(t) - k - 1
            den = t[k + 1:k + m] - t[1:m]
            a = np.where(den > 0, k / np.where(den > 0, den, 1.0), 0.0)
            Dk = sp.diags_array([-a, a], offsets=[0, 1], shape=(m - 1, m))
            D = Dk if D is None else Dk @ D
            t, k = t[1:-1], k - 1
        B = BSpline.design_matrix(np.asarray(xx, float), t, k, extrapolate=True)
        return B if D is None else B @ D

    def rows(self, xx, order=0):
        R = (self.basis(xx, order) @ self.T).toarray()  # (len(xx), n) in the natural-spline basis
        return solve_banded((2, 2), self.abT, R.T).T

    def trace(self, block=256):
        """Trace of the (order 0) influence at the data points: the effective degrees of freedom."""
        x = self.x
        return float(sum(np.trace(self.rows(x[i:i + block])[:, i:i + block]) for i in range(0, len(x), block)))


def fit_spline(t, y, w, lam_rel, domain=None) -> Fit:
    """Cubic smoothing spline with penalty lam = lam_rel * n on the domain scaled to [0, 1]."""
    t0, t1 = _domain(t, domain)
    L = t1 - t0
    u = (t - t0) / L
    wn = w / np.mean(w)
    lam = lam_rel * len(t)
    spl = make_smoothing_spline(u, y, wn, lam=lam)
    cache = {}

    def ev(tt, order):
        return (spl.derivative(order) if order else spl)((tt - t0) / L) / L**order

    def G(tt, order):
        if len(t) > DENSE_MAX_SAMPLES:  # a long track: influence rows from the banded system
            if "op" not in cache:
                cache["op"] = SplineInfluence(u, wn, lam)
            return cache["op"].rows((tt - t0) / L, order) / L**order
        if "I" not in cache:
            cache["I"] = make_smoothing_spline(u, np.eye(len(t)), wn, lam=lam)
        sI = cache["I"]
        return (sI.derivative(order) if order else sI)((tt - t0) / L) / L**order

    fit = Fit("smoothing_spline", "smoothing_spline", 0.0, t, y, w,
              {"degree": 3, "lam_rel": lam_rel, "knots_s": (t0 + spl.t * L).tolist(), "coef": spl.c.tolist(),
               "domain_s": [t0, t1]}, ev, G)
    fit.spline_cache = cache
    return fit


def spline_edf(fit: Fit) -> float:
    """Effective degrees of freedom of a smoothing-spline fit: the trace of its influence matrix."""
    if len(fit.t) > DENSE_MAX_SAMPLES:
        fit.influence(fit.t[:1], 0)  # builds the banded operator
        return fit.spline_cache["op"].trace()
    return float(np.trace(fit.influence(fit.t, 0)))


# --------------------------------------------------------------------------------------------
def _onset_design(kind, t, ton, tm, g, airborne_all):
    """Columns, fixed offset and parameter names of a piecewise model at onset ton."""
    tau = t - tm
    h = np.clip(t - ton, 0, None)
    if kind == "braking":
        return np.column_stack([np.ones_like(t), tau, -0.5 * h**2]), np.zeros_like(t), ["c0", "c1", "a"]
    # free flight
    if airborne_all:
        cols, names = [np.ones_like(t), tau], ["c0", "c1"]
        hh = tau
    else:
        cols, names = [np.ones_like(t), tau, h], ["c0", "c1", "c2"]
        hh = h
    if g is None:
        cols.append(hh**2)
        names.append("c3")
        off = np.zeros_like(t)
    else:
        off = -0.5 * g * hh**2
    return np.column_stack(cols), off, names


def fit_onset(t, y, w, kind, g=None, domain=None, min_pre=3, min_post=4) -> Fit:
    """Piecewise model with a fitted onset time (`braking` or `free_flight`); see module doc."""
    t = np.asarray(t, float)
    t0, t1 = _domain(t, domain)
    tm = 0.5 * (t0 + t1)
    n = len(t)
    ts = np.sort(t)
    if kind == "braking":
        lo, hi = ts[min(min_pre, n - 1)], ts[max(0, n - 1 - min_post)]
        grid = [None]
    else:
        lo, hi = ts[min(2, n - 1)], ts[max(0, n - 1 - min_post)]
        grid = ["airborne"]  # the whole track in flight: no onset
    if hi <= lo:
        raise VidreconError(f"motion: {n} samples are too few for a {kind} model with an onset time")
    cand = np.unique(ts[(ts >= lo) & (ts <= hi)])
    if len(cand) > 120:
        cand = cand[np.linspace(0, len(cand) - 1, 120).round().astype(int)]

    def rss(ton, airborne=False):
        A, off, _ = _onset_design(kind, t, ton, tm, g, airborne)
        beta = _wls_operator(A, w) @ (y - off)
        r = y - off - A @ beta
        return float(np.sum(w * r * r))

    best = (np.inf, None, False)
    for ton in cand:
        best = min(best, (rss(ton), float(ton), False), key=lambda b: b[0])
    if "airborne" in grid:
        r = rss(t0 - 1.0, True)
        if r <= best[0]:
            best = (r, None, True)
    airborne = best[2]
    ton = best[1]
    if ton is not None:
        j = int(np.searchsorted(cand, ton))
        a, b = cand[max(0, j - 1)], cand[min(len(cand) - 1, j + 1)]
        if b > a:
            res = minimize_scalar(rss, bounds=(a, b), method="bounded", options={"xatol": 1e-6 * (t1 - t0)})
            if res.fun < best[0]:
                ton = float(res.x)
    A, off, names = _onset_design(kind, t, ton if ton is not None else t0 - 1.0, tm, g, airborne)
    beta = _wls_operator(A, w) @ (y - off)
    p = dict(zip(names, beta))

    def parts(tt):
        h = np.clip(tt - ton, 0, None) if ton is not None else tt - tm
        step = (tt > ton).astype(float) if ton is not None else np.ones_like(tt)
        return h, step

    def ev(tt, order):
        tau = tt - tm
        h, step = parts(tt)
        if kind == "braking":
            a = p["a"]
            return [p["c0"] + p["c1"] * tau - 0.5 * a * h**2, p["c1"] - a * h, -a * step, 0 * tt][min(order, 3)]
        c2 = p.get("c2", 0.0)
        c3 = p["c3"] if g is None else -0.5 * g
        if airborne:
            return [p["c0"] + p["c1"] * tau + c3 * tau**2, p["c1"] + 2 * c3 * tau, 2 * c3 + 0 * tt,
                    0 * tt][min(order, 3)]
        return [p["c0"] + p["c1"] * tau + c2 * h + c3 * h**2, p["c1"] + c2 * step + 2 * c3 * h, 2 * c3 * step,
                0 * tt][min(order, 3)]

    def jac(tt, order):
        """Partial derivatives of d^order y/dt^order with respect to (names..., t_on)."""
        tau = tt - tm
        h, step = parts(tt)
        z, one = np.zeros_like(tt), np.ones_like(tt)
        if kind == "braking":
            a = p["a"]
            cols = {0: [one, tau, -0.5 * h**2, a * h], 1: [z, one, -h, a * step], 2: [z, z, -step, z]}.get(order,
                                                                                                           [z] * 4)
        else:
            c2 = p.get("c2", 0.0)
            c3 = p["c3"] if g is None else -0.5 * g
            if airborne:
                base = {0: [one, tau, tau**2], 1: [z, one, 2 * tau], 2: [z, z, 2 * one]}.get(order, [z] * 3)
                cols = base[:2] + ([base[2]] if g is None else []) + [z]
            else:
                base = {0: [one, tau, h, h**2], 1: [z, one, step, 2 * h], 2: [z, z, z, 2 * step]}.get(order, [z] * 4)
                don = {0: -c2 * step - 2 * c3 * h, 1: -2 * c3 * step}.get(order, z)
                cols = base[:3] + ([base[3]] if g is None else []) + [don]
        return np.column_stack(cols)

    has_onset = ton is not None
    Jd = jac(t, 0)
    if not has_onset:
        Jd = Jd[:, :-1]
    M = _wls_operator(Jd, w)

    def G(tt, order):
        J = jac(tt, order)
        return (J if has_onset else J[:, :-1]) @ M

    if kind == "braking":
        label = "braking"
    else:
        label = "free_flight(g fitted)" if g is None else f"free_flight(g={g:g})"
    params = {k: float(v) for k, v in p.items()}
    params.update({"onset_s": ton, "t_ref_s": tm, "domain_s": [t0, t1], "airborne_throughout": bool(airborne)})
    if g is not None:
        params["g_fixed_mps2"] = g
    return Fit(kind, label, len(names) + (1 if has_onset else 0), t, y, w, params, ev, G)


# --------------------------------------------------------------------------------------------
@dataclass
class Candidate:
    """One entry of a candidate list: family and its options."""

    family: str
    degree: int | None = None
    g: float | None = None
    lam_rel: float | None = None

    @property
    def label(self):
        if self.family == "polynomial":
            return f"polynomial({self.degree})"
        if self.family == "free_flight":
            return "free_flight(g fitted)" if self.g is None else f"free_flight(g={self.g:g})"
        return self.family

    def fit(self, t, y, w, domain=None) -> Fit:
        if self.family == "polynomial":
            return fit_polynomial(t, y, w, self.degree, domain)
        if self.family == "smoothing_spline":
            return fit_spline(t, y, w, self.lam_rel, domain)
        if self.family in ("braking", "free_flight"):
            return fit_onset(t, y, w, self.family, self.g if self.family == "free_flight" else None, domain)
        raise VidreconError(f"motion: unknown model family '{self.family}'")

    def min_samples(self):
        return {"polynomial": (self.degree or 0) + 2, "smoothing_spline": 6, "braking": 9,
                "free_flight": 8}[self.family]


def parse_candidates(spec: list, g: float) -> list[Candidate]:
    """Candidates from config strings: "poly:1-5", "poly:9", "spline", "braking", "flight", "flight_free_g"."""
    out = []
    for s in spec:
        s = str(s).strip()
        if s.startswith("poly:"):
            r = s[5:]
            lo, hi = (r.split("-") + [r])[:2] if "-" in r else (r, r)
            out += [Candidate("polynomial", d) for d in range(int(lo), int(hi) + 1)]
        elif s == "spline":
            out.append(Candidate("smoothing_spline"))
        elif s == "braking":
            out.append(Candidate("braking"))
        elif s == "flight":
            out.append(Candidate("free_flight", g=g))
        elif s == "flight_free_g":
            out.append(Candidate("free_flight", g=None))
        else:
            raise VidreconError(f"motion: unknown model '{s}' in a candidate list (poly:A-B, spline, braking, flight, "
                                "flight_free_g)")
    seen, uniq = set(), []
    for c in out:
        if c.label not in seen:
            seen.add(c.label)
            uniq.append(c)
    return uniq


def folds_hblock(n, block, k):
    """Fold index per sample: blocks of `block` consecutive samples, block j in fold j mod k."""
    block = max(1, int(block))
    nb = int(np.ceil(n / block))
    k = max(2, min(int(k), nb))
    return (np.arange(n) // block) % k, k


def cv_mse(cand: Candidate, t, y, w, fold, k, domain, block=1):
    """Weighted held-out MSE, and its standard error from the spread over blocks."""
    e2 = np.full(len(t), np.nan)
    for f in range(k):
        te = fold == f
        tr = ~te
        if tr.sum() < cand.min_samples() or not te.any():
            return np.inf, np.inf
        try:
            fit = cand.fit(t[tr], y[tr], w[tr], domain)
        except (VidreconError, np.linalg.LinAlgError, ValueError):
            return np.inf, np.inf
        e2[te] = (y[te] - fit(t[te])) ** 2
    return _cv_score(e2, t, w, block)


def _cv_score(e2, t, w, block):
    """Weighted MSE of the held-out squared errors e2 and its standard error over blocks."""
    we = w * e2
    mse = float(np.sum(we) / np.sum(w))
    b = max(1, int(block))  # block j = samples j b .. j b + b - 1 (a slice: the same elements as a mask, in order)
    per = np.array([np.sum(we[i:i + b]) / np.sum(w[i:i + b]) for i in range(0, len(t), b)])
    se = float(np.std(per, ddof=1) / np.sqrt(len(per))) if len(per) > 1 else 0.0
    return mse, se


def spline_cv_scores(t, y, w, fold, k, domain, block, lams):
    """[cv_mse(Candidate("smoothing_spline", lam_rel=L), t, y, w, fold, k, domain, block) for L in lams]:
    each fold's banded system (fit_spline's scaling, SplineSystem) is built once and solved for every
    penalty, instead of once per penalty; the same operations per fit, so the same numbers."""
    cand = Candidate("smoothing_spline")
    failed = [(np.inf, np.inf)] * len(lams)
    e2 = np.full((len(lams), len(t)), np.nan)
    ok = [True] * len(lams)
    for f in range(k):
        te = fold == f
        tr = ~te
        if tr.sum() < cand.min_samples() or not te.any():
            return failed
        tt, yy, ww = t[tr], y[tr], w[tr]
        t0, t1 = _domain(tt, domain)  # fit_spline's scaling of the training samples
        span = t1 - t0
        try:
            system = SplineSystem((tt - t0) / span, yy, ww / np.mean(ww))
        except (VidreconError, np.linalg.LinAlgError, ValueError):
            return failed
        ue = (np.asarray(t[te], float) - t0) / span
        for i, lam_rel in enumerate(lams):
            if not ok[i]:
                continue
            try:
                spl = system.spline(lam_rel * len(tt))
            except (VidreconError, np.linalg.LinAlgError, ValueError):
                ok[i] = False
                continue
            e2[i, te] = (y[te] - spl(ue) / span**0) ** 2  # Fit.__call__ of fit_spline's fit, order 0
    return [_cv_score(e2[i], t, w, block) if ok[i] else (np.inf, np.inf) for i in range(len(lams))]


def lag1(r) -> float:
    """Lag-1 autocorrelation of residuals r: sum (r_k - m)(r_k+1 - m) / sum (r_k - m)^2 (the one
    estimator of the project; 0 for fewer than 3 samples or none varying). Not clipped: see
    n_effective."""
    r = np.asarray(r, float).ravel()
    r = r - r.mean()
    d = float(r @ r)
    return float(r[1:] @ r[:-1] / d) if d > 0 and len(r) > 2 else 0.0


def n_effective(n, rho) -> float:
    """Effective number of independent samples among n with lag-1 autocorrelation rho (AR(1):
    n (1 - rho) / (1 + rho), rho clipped to [0, 0.95]; at least 2)."""
    rho = float(np.clip(rho, 0.0, 0.95))
    return max(2.0, n * (1 - rho) / (1 + rho))


SPLINE_LAMS = 10.0 ** np.arange(-12.0, 1.01, 0.5)


@dataclass
class Selection:
    winner: Fit
    fits: dict  # label -> Fit (refitted on all data)
    table: list  # rows for motion.json
    criterion: str
    weights: dict  # label -> model weight


def select(t, y, w, candidates: list[Candidate], block=0, k=5, fixed: str | None = None, rule="one_se") -> Selection:
    """Fit all candidates, score them by h-block cross-validation, return the winner.

    rule "min": lowest CV error; "one_se": the model with the fewest (effective) parameters whose
    CV error is within one standard error of the lowest (Hastie, Tibshirani & Friedman 2009,
    sec. 7.10) -- it keeps noise from buying extra parameters. `fixed` = a label to force (e.g.
    the paper's polynomial(3)); scores are still computed."""
    t, y, w = np.asarray(t, float), np.asarray(y, float), np.asarray(w, float)
    n = len(t)
    if n > 1 and not np.all(np.diff(t) > 0):
        raise VidreconError("motion: sample times must increase strictly (duplicated frames are removed before "
                            "fitting)")
    block = block or max(3, int(round(n / 40)))
    fold, k = folds_hblock(n, block, k)
    domain = (t[0], t[-1])
    rows, fits = [], {}
    for c in candidates:
        if n < c.min_samples() + 2:
            continue
        if c.family == "smoothing_spline":
            scores = list(zip(spline_cv_scores(t, y, w, fold, k, domain, block, SPLINE_LAMS), SPLINE_LAMS))
            (mse, se), lam = min(scores, key=lambda x: x[0][0])
            c = Candidate("smoothing_spline", lam_rel=float(lam))
        else:
            mse, se = cv_mse(c, t, y, w, fold, k, domain, block)
        if not np.isfinite(mse):
            continue
        try:
            fit = c.fit(t, y, w, domain)
        except (VidreconError, np.linalg.LinAlgError, ValueError):
            continue
        if c.family == "smoothing_spline":
            fit.n_params = spline_edf(fit)
        fits[c.label] = fit
        r = fit.residuals
        rows.append({"label": c.label, "model": c.family, "n_params": round(float(fit.n_params), 3),
                     "cv_rms": float(np.sqrt(mse)), "cv_mse_se": float(se),
                     "residual_rms": float(np.sqrt(np.sum(w * r * r) / np.sum(w)))})
    if not rows:
        raise VidreconError(f"motion: no model could be fitted to {n} samples")
    best = min(rows, key=lambda r: (r["cv_rms"], r["n_params"]))
    if rule == "one_se":
        limit = best["cv_rms"] ** 2 + best["cv_mse_se"]
        chosen = min((r for r in rows if r["cv_rms"] ** 2 <= limit), key=lambda r: (r["n_params"], r["cv_rms"]))
    elif rule == "min":
        chosen = best
    else:
        raise VidreconError(f"config.motion.selection_rule: '{rule}' is not one_se or min")
    win_label = fixed if fixed in fits else chosen["label"]
    n_eff = n_effective(n, lag1(fits[win_label].residuals))
    mse_min = best["cv_rms"] ** 2
    raw = {r["label"]: np.exp(-0.5 * n_eff * np.log(max(r["cv_rms"] ** 2, 1e-300) / max(mse_min,
                                                                                        1e-300))) for r in rows}
    tot = sum(raw.values())
    weights = {kk: float(v / tot) for kk, v in raw.items()}
    for r in sorted(rows, key=lambda r: r["cv_rms"]):
        r["delta_cv_pct"] = 100.0 * (r["cv_rms"] / best["cv_rms"] - 1.0) if best["cv_rms"] > 0 else 0.0
        r["weight"] = weights[r["label"]]
    rows.sort(key=lambda r: r["cv_rms"])
    how = {"one_se": "fewest parameters within one standard error of the lowest CV error",
           "min": "lowest CV error"}[rule] if fixed not in fits else f"fixed: {fixed}"
    crit = (f"h-block cross-validation: {k} folds, blocks of {block} consecutive samples (block j in fold j mod {k}); "
            f"score = weighted RMS of held-out prediction errors; choice: {how}; "
            f"weight = exp(-Delta/2), Delta = n_eff ln(MSE/MSE_best), n_eff = {n_eff:.1f}")
    return Selection(fits[win_label], fits, rows, crit, weights)


# --------------------------------------------------------------------------------------------
# Up to this many samples the noise covariances are dense n x n matrices; above it (long clips)
# they are never formed: G Sigma G^T is computed from their structure (banded Toeplitz, AR(1) and
# exponential-kernel recursions) in blocks of rows, so memory and time grow ~linearly with the
# samples instead of as n^2 and n^3. The two give the same numbers up to rounding; the dense path
# is kept below the limit so the results of short clips keep their bytes.
DENSE_MAX_SAMPLES = 600
_ROW_BLOCK = 256


class Noise:
    """Noise covariance of a coordinate's samples under two serial-correlation models; the
    standard deviation of a linear functional is the larger of the two (conservative)."""

    def __init__(self, sigmas, rho, rho1, info):
        """sigmas per sample; rho: the tapered autocorrelation per lag (length n, 0 beyond the
        HAC lags); rho1: the AR(1) coefficient."""
        self.sig, self.rho, self.rho1, self.info = np.asarray(sigmas, float), np.asarray(rho, float), rho1, info
        n = len(self.sig)
        self.dense = n <= DENSE_MAX_SAMPLES
        self.S_slow = None
        self._slow = []  # structured: (J, t, correlation time) terms of the slow tracking error
        if self.dense:
            idx = np.abs(np.subtract.outer(np.arange(n), np.arange(n)))
            self.S_hac = self.rho[idx] * np.outer(self.sig, self.sig)
            self.S_ar1 = (rho1**idx) * np.outer(self.sig, self.sig)

    def add_slow(self, J, scale, t, tau_s):
        """Add the covariance of a slowly varying tracking error that fits absorb (not seen in
        residuals): (J J^T) * exp(-|t_i - t_j| / tau_s) * scale^2, J the per-sample sensitivity."""
        J, t = np.asarray(J, float), np.asarray(t, float)
        if self.dense:
            K = np.exp(-np.abs(np.subtract.outer(t, t)) / tau_s)
            S = np.outer(J, J) * K * scale**2
            self.S_slow = S if self.S_slow is None else self.S_slow + S
        else:
            self._slow.append((J * scale, t, float(tau_s)))

    def _quad(self, G):
        """(HAC, AR(1), slow) quadratic forms diag(G S G^T) without forming S (rows in blocks)."""
        lags = np.flatnonzero(self.rho[1:]) + 1
        out = []
        for i in range(0, len(G), _ROW_BLOCK):
            H = G[i:i + _ROW_BLOCK] * self.sig[None, :]
            hh = np.einsum("ij,ij->i", H, H)
            hac = self.rho[0] * hh
            for lag in lags:
                hac = hac + 2.0 * self.rho[lag] * np.einsum("ij,ij->i", H[:, :-lag], H[:, lag:])
            f = ar1_filter(H, self.rho1)  # f_j = h_j + rho1 f_(j-1)
            ar1 = 2.0 * np.einsum("ij,ij->i", H, f) - hh
            slow = np.zeros(len(H))
            for J, t, tau in self._slow:
                Hs = G[i:i + _ROW_BLOCK] * J[None, :]
                a = np.exp(-np.diff(t) / tau)
                if len(a) and np.ptp(a) <= 1e-12 * a[0]:  # evenly spaced: one constant-coefficient filter
                    f = ar1_filter(Hs, a[0])
                    q = np.einsum("ij,ij->i", Hs, f)
                else:
                    acc = Hs[:, 0].copy()
                    q = Hs[:, 0] * acc
                    for j in range(1, Hs.shape[1]):  # f_j = h_j + exp(-(t_j - t_(j-1)) / tau) f_(j-1)
                        acc = Hs[:, j] + a[j - 1] * acc
                        q += Hs[:, j] * acc
                slow += 2.0 * q - np.einsum("ij,ij->i", Hs, Hs)
            out.append((hac, ar1, slow))
        return [np.sqrt(np.clip(np.concatenate([o[k] for o in out]), 0, None)) for k in range(3)]

    def std(self, G, parts=False):
        """Standard deviation of G @ y: the residual-based part expanded by t(0.975, dof)/1.96 for the
        estimated noise level, in quadrature with the slow tracking error when given."""
        G = np.atleast_2d(G)
        if self.dense:
            a = np.maximum(linear_std(G, self.S_hac), linear_std(G, self.S_ar1)) * self.info["t_factor"]
            b = linear_std(G, self.S_slow) if self.S_slow is not None else np.zeros_like(a)
        else:
            hac, ar1, b = self._quad(G)
            a = np.maximum(hac, ar1) * self.info["t_factor"]
        return (a, b) if parts else np.hypot(a, b)


def noise_covariance(fit: Fit, track_sigma=None, lags=0) -> Noise:
    """Noise model of the data behind `fit`. Scale: per-sample from repeated tracking
    (`track_sigma`, same unit as y) when given -- inflated by the reduced chi-square when the
    residuals are larger than the tracking scatter explains -- else from the residuals. Serial
    correlation: (a) the residual autocorrelation, negative lags clipped to 0, Bartlett-tapered
    over `lags` samples (0: ceil(sqrt(n))) (Newey & West 1987), and (b) AR(1) from the lag-1
    autocorrelation; Noise.std takes the larger of the two for each quantity."""
    r = fit.residuals
    n = len(r)
    dof = max(1.0, n - fit.n_params)
    if track_sigma is not None and np.all(np.isfinite(track_sigma)) and np.all(np.asarray(track_sigma) > 0):
        s = np.asarray(track_sigma, float)
        chi2 = float(np.sum((r / s) ** 2) / dof)
        sig = s * np.sqrt(max(1.0, chi2))
        source = "repeated tracking"
    else:
        wn = fit.w / np.mean(fit.w)
        s2 = float(np.sum(wn * r * r) / dof)
        sig = np.sqrt(s2 / wn)
        chi2, source = None, "residuals"
    z = r / sig
    z = z - z.mean()
    L = int(lags) if lags else int(np.ceil(np.sqrt(n)))
    L = max(0, min(L, n - 2))
    c0 = float(z @ z) / n if n else 0.0
    acf = np.array([1.0] + [float(z[:-l] @ z[l:]) / n / c0 if c0 > 0 else 0.0 for l in range(1, L + 1)])
    acf_c = np.clip(acf, 0.0, None)
    taper = 1.0 - np.arange(L + 1) / (L + 1)
    rho = np.zeros(n)
    rho[: L + 1] = acf_c * taper
    r1 = float(np.clip(acf[1], 0.0, 0.95)) if L >= 1 else 0.0
    # residual autocorrelation is biased low (Marriott & Pope 1954; fitted parameters absorb more)
    rho1 = float(min(0.95, r1 + (1 + 3 * r1 + fit.n_params) / n))
    n_eff = n * (1 - rho1) / (1 + rho1)
    dof = max(2.0, n_eff - fit.n_params)
    info = {"source": source, "sigma_rms": float(np.sqrt(np.mean(sig**2))),
            "lag1_autocorr": float(acf[1]) if L >= 1 else 0.0,
            "ar1_rho_bias_corrected": rho1, "hac_lags": L, "effective_dof": float(dof),
            "t_factor": float(student_t_ppf(0.975, dof) / Z95),
            "model": "max(Bartlett-tapered residual autocorrelation (>= 0), AR(1) with bias-corrected lag-1); "
                     "std scaled by t(0.975, effective dof) / 1.96"}
    if chi2 is not None:
        info["reduced_chi2"] = chi2
    return Noise(sig, rho, rho1, info)


def linear_std(G, Sigma):
    """Standard deviations of G @ y for noise covariance Sigma (rows of G)."""
    G = np.atleast_2d(G)
    return np.sqrt(np.clip(np.einsum("ij,jk,ik->i", G, Sigma, G), 0, None))


def model_spread(sel: Selection, t_eval, order, min_weight=1e-3):
    """sqrt(sum_i w_i (q_i - q_winner)^2) of a derivative over the candidate models (per time)."""
    t_eval = np.atleast_1d(np.asarray(t_eval, float))
    q0 = sel.winner(t_eval, order)
    acc = np.zeros_like(q0)
    for lab, fit in sel.fits.items():
        wgt = sel.weights.get(lab, 0.0)
        if wgt < min_weight or fit is sel.winner:
            continue
        acc += wgt * (fit(t_eval, order) - q0) ** 2
    return np.sqrt(acc)


# --------------------------------------------------------------------------------------------
# JSON descriptions of fitted curves (motion.json "curves") and their evaluation
# --------------------------------------------------------------------------------------------
def curve_doc(fit, unit, scale=1.0, shift=0.0, sel=None, noise=None):
    """JSON description of a fitted curve; evaluate it with evaluate_curve(doc, t_s).
    `shift` (in the fit's unit) is subtracted from the curve; `scale` converts units."""
    p = fit.params
    d = {"model": fit.family, "label": fit.label, "unit": unit}
    if fit.family == "polynomial":
        coef = np.array(p["coef"], float)
        coef[0] -= shift
        d.update({"degree": p["degree"], "coef": (coef * scale).tolist(), "domain_s": p["domain_s"],
                  "basis": "numpy.polynomial.Polynomial(coef, domain=domain_s): power series in s = (2t - (t0 + t1)) / "
                           "(t1 - t0)"})
    elif fit.family == "smoothing_spline":
        d.update({"degree": 3, "coef": ((np.array(p["coef"]) - shift) * scale).tolist(), "knots_s": p["knots_s"],
                  "domain_s": p["domain_s"], "lam_rel": p["lam_rel"], "effective_dof": fit.n_params,
                  "basis": "scipy.interpolate.BSpline(knots_s, coef, 3) evaluated at t (s)"})
    elif fit.family == "braking":
        d.update({"degree": 2, "coef": [(p["c0"] - shift) * scale, p["c1"] * scale, p["a"] * scale],
                  "onset_s": p["onset_s"], "t_ref_s": p["t_ref_s"], "domain_s": p["domain_s"],
                  "basis": "y(t) = coef[0] + coef[1] (t - t_ref_s) - coef[2]/2 max(t - onset_s, 0)^2 (coef[2] = "
                           "deceleration)"})
    elif fit.family == "free_flight":
        c3 = p.get("c3", -0.5 * p.get("g_fixed_mps2", 0.0))
        d.update({"degree": 2,
                  "coef": [(p["c0"] - shift) * scale, p["c1"] * scale, p.get("c2", 0.0) * scale, c3 * scale],
                  "onset_s": p["onset_s"], "t_ref_s": p["t_ref_s"], "domain_s": p["domain_s"],
                  "airborne_throughout": p["airborne_throughout"],
                  "basis": "y(t) = coef[0] + coef[1] tau + coef[2] h + coef[3] h^2, tau = t - t_ref_s, h = max(t - "
                           "onset_s, 0) (h = tau when airborne_throughout)"})
    r = fit.residuals
    d.update({"residual_rms": float(np.sqrt(np.mean(r**2))) * scale, "n": len(r)})
    if noise:
        d["residual_lag1_autocorr"] = noise["lag1_autocorr"]
        d["noise"] = {k: (v * scale if k == "sigma_rms" else v) for k, v in noise.items()}
    if sel is not None:
        rows = sorted(sel.table, key=lambda r_: r_["cv_rms"])
        win = next(r_ for r_ in rows if r_["label"] == fit.label)
        others = [r_ for r_ in rows if r_["label"] != fit.label]
        d["selection"] = {
            "criterion": sel.criterion, "winner": fit.label,
            "margin": (others[0]["cv_rms"] / win["cv_rms"] if others and win["cv_rms"] > 0 else None),
            "margin_note": "CV RMS of the best other model / CV RMS of the winner (> 1: the winner predicts held-out "
                           "frames better)",
            "scores": [{**r_, "cv_rms": r_["cv_rms"] * scale,
                        "residual_rms": r_["residual_rms"] * scale} for r_ in rows],
        }
    return d


def evaluate_curve(c: dict, t, order=0):
    """Evaluate a curve description written by curve_doc at times t (s); result in c["unit"]."""
    t = np.asarray(t, float)
    m = c.get("model", "polynomial")
    if m == "polynomial":
        P = Polynomial(c["coef"], domain=c["domain_s"])
        return (P.deriv(order) if order else P)(t)
    if m == "smoothing_spline":
        b = BSpline(np.asarray(c["knots_s"]), np.asarray(c["coef"]), 3)
        return (b.derivative(order) if order else b)(t)
    tau = t - c["t_ref_s"]
    if m == "braking":
        c0, c1, a = c["coef"]
        h = np.clip(t - c["onset_s"], 0, None)
        return [c0 + c1 * tau - 0.5 * a * h**2, c1 - a * h, -a * (h > 0), 0 * t][min(order, 3)]
    if m == "free_flight":
        c0, c1, c2, c3 = c["coef"]
        if c.get("airborne_throughout") or c.get("onset_s") is None:
            h, step = tau, np.ones_like(t)
        else:
            h, step = np.clip(t - c["onset_s"], 0, None), (t > c["onset_s"]).astype(float)
        return [c0 + c1 * tau + c2 * h + c3 * h**2, c1 + c2 * step + 2 * c3 * h, 2 * c3 * step, 0 * t][min(order, 3)]
    raise VidreconError(f"curve model '{m}' is unknown")


class CurveFunction:
    """Callable view of a curve description (motion.json curves.*): f(t_s), f.deriv()."""

    def __init__(self, doc, order=0):
        self.doc, self.order = doc, order

    def __call__(self, t):
        return evaluate_curve(self.doc, t, self.order)

    def deriv(self, m=1):
        return CurveFunction(self.doc, self.order + m)
