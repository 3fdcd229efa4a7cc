"""Curve models, model selection, uncertainty propagation and re-timing on synthetic data with
known truth (no rendering: fast)."""
import numpy as np
import pytest

from vidrecon.curves import (Candidate, fit_onset, fit_polynomial, noise_covariance, parse_candidates,
                             select)
from vidrecon.curves import curve_doc, evaluate_curve
from vidrecon.timing import detect_duplicates, retime_samples

FPS = 250.0


def braking_track(n=160, v0=8.4, tb=0.158, a=7.0, sigma=3e-4, rho=0.0, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(n) / FPS
    x = 1.0 + v0 * t - 0.5 * a * np.clip(t - tb, 0, None) ** 2
    e = np.zeros(n)
    w = rng.normal(0, sigma * np.sqrt(1 - rho**2), n)
    e[0] = rng.normal(0, sigma)
    for i in range(1, n):
        e[i] = rho * e[i - 1] + w[i]
    return t, x + e


@pytest.mark.parametrize("cand", [Candidate("polynomial", 3), Candidate("smoothing_spline", lam_rel=1e-6),
                                  Candidate("braking"), Candidate("free_flight", g=None),
                                  Candidate("free_flight", g=9.81)])
def test_influence_predicts_refit(cand):
    """G @ dy equals the change of the refitted derivative (exact for linear smoothers, first
    order for the fitted onset time)."""
    t, y = braking_track(sigma=3e-4)
    if cand.family == "free_flight":  # released at 0.2 s, then ballistic
        h = np.clip(t - 0.2, 0, None)
        y = 0.8 + 0.02 * t + 3.0 * h - 4.905 * h**2 + np.random.default_rng(5).normal(0, 2e-4, len(t))
    fit = cand.fit(t, y, np.ones_like(t), (t[0], t[-1]))
    dy = np.random.default_rng(3).normal(0, 2e-5, len(t))
    te = np.array([0.148, 0.3, 0.5])
    for order in (0, 1, 2):
        pred = fit.influence(te, order) @ dy
        f2 = cand.fit(t, y + dy, np.ones_like(t), (t[0], t[-1]))
        actual = f2(te, order) - fit(te, order)
        assert np.allclose(pred, actual, rtol=0.05, atol=1e-9 * (10 ** (2 * order))), (order, pred, actual)


def test_braking_model_wins_and_is_accurate():
    t, y = braking_track(sigma=3e-4, rho=0.5, seed=1)
    sel = select(t, y, np.ones_like(t), parse_candidates(["poly:1-5", "spline", "braking"], 9.81))
    assert sel.winner.label == "braking"
    best_other = min(r["cv_rms"] for r in sel.table if r["label"] != "braking")
    assert best_other > 1.3 * sel.table[0]["cv_rms"]  # wins clearly
    p = sel.winner.params
    assert abs(p["onset_s"] - 0.158) < 0.003 and abs(p["a"] - 7.0) < 0.15
    v = sel.winner(np.array([0.148]), 1)[0]
    assert abs(v / 8.4 - 1) < 5e-4
    # the paper's cubic is biased by the unmodelled braking
    cubic = sel.fits["polynomial(3)"](np.array([0.148]), 1)[0]
    assert abs(cubic / 8.4 - 1) > 5e-3


def test_free_flight_recovers_g_and_release():
    rng = np.random.default_rng(2)
    t = np.arange(120) / 100.0
    tr = 0.3
    h = np.clip(t - tr, 0, None)
    z = 0.8 + 0.01 * t + 3.0 * h - 0.5 * 9.81 * h**2 + rng.normal(0, 2e-4, len(t))
    f = fit_onset(t, z, np.ones_like(t), "free_flight", None)
    g = -f(np.array([t[-1]]), 2)[0]
    assert abs(f.params["onset_s"] - tr) < 0.005
    assert abs(g / 9.81 - 1) < 3e-3
    sel = select(t, z, np.ones_like(t), parse_candidates(["poly:1-4", "spline", "flight", "flight_free_g"], 9.81))
    assert sel.winner.family == "free_flight"


def test_airborne_throughout_is_a_parabola():
    t = np.arange(60) / 100.0
    z = 1.0 + 2.0 * t - 0.5 * 9.81 * t**2
    f = fit_onset(t, z, np.ones_like(t), "free_flight", None)
    assert f.params["airborne_throughout"] and abs(-f(t[:1], 2)[0] - 9.81) < 1e-6


@pytest.mark.parametrize("model", ["polynomial", "braking"])
@pytest.mark.parametrize("rho", [0.0, 0.6])
def test_interval_coverage_under_correlated_noise(model, rho):
    """95 % intervals of the speed at impact from G Sigma G^T, Sigma estimated from the residuals
    (the larger of a Bartlett-tapered autocorrelation and an AR(1) model), cover the truth in
    90-99.5 % of 200 noisy tracks with white or AR(1) noise."""
    hits, n_rep = 0, 200
    for s in range(n_rep):
        if model == "braking":
            t, y = braking_track(n=120, sigma=3e-4, rho=rho, seed=100 + s)
            fit = fit_onset(t, y, np.ones_like(t), "braking")
        else:
            t, y = braking_track(n=120, sigma=3e-4, rho=rho, seed=100 + s, tb=10.0)
            y = y + 2.0 * t**3  # a smooth cubic trend
            fit = fit_polynomial(t, y, np.ones_like(t), 3)
        v, sd = fit(np.array([0.148]), 1)[0], noise_covariance(fit).std(fit.influence([0.148], 1))[0]
        truth = 8.4 + (6.0 * 0.148**2 if model == "polynomial" else 0.0)
        hits += abs(v - truth) <= 1.96 * sd
    cov = hits / n_rep
    print(f"{model}, rho {rho}: coverage {100 * cov:.1f} %")
    assert 0.90 <= cov <= 0.995


def test_curve_doc_round_trip():
    t, y = braking_track(sigma=2e-4)
    sel = select(t, y, np.ones_like(t), parse_candidates(["poly:1-4", "spline", "braking"], 9.81))
    te = np.linspace(t[0], t[-1], 17)
    for lab, fit in sel.fits.items():
        d = curve_doc(fit, "m", 2.0, 0.5)
        for order in (0, 1):
            want = 2.0 * (fit(te, order) - (0.5 if order == 0 else 0.0))
            assert np.allclose(evaluate_curve(d, te, order), want, atol=1e-9), lab
    ff = fit_onset(np.arange(50) / 100,
                   1 + np.arange(50) / 100 - 4.9 * np.clip(np.arange(50) / 100 - 0.1, 0, None) ** 2,
                   np.ones(50), "free_flight", None)
    assert np.allclose(evaluate_curve(curve_doc(ff, "m"), np.arange(50) / 100), ff(np.arange(50) / 100))


def test_retime_recovers_hidden_drops_and_duplicates():
    """Constant-rate stamps hide a drop (2 source intervals in one slot) and a repeated slot; the
    displacement multiples recover the true times, and real irregular stamps stay untouched."""
    src = np.array([0, 1, 2, 3, 5, 6, 7, 8, 9, 11, 12, 13, 14, 15, 16, 17, 18, 19, 20])  # drops after 3 and 9
    dt = 0.04
    s = 13.9 * src * dt + np.random.default_rng(0).normal(0, 5e-4, len(src))
    stamps = np.arange(len(src)) * dt  # recorder re-stamps at a constant rate
    t, slots, mult, events = retime_samples(s, stamps, dt)
    assert np.allclose(t, src * dt, atol=1e-9)
    assert [(e["gap"], e["slots"]) for e in events] == [(3, 2), (8, 2)]
    # a duplicate removed from the track leaves a gap of 2 stamp slots holding 1 source interval
    k = np.arange(12)
    s2 = 13.9 * k * dt
    stamps2 = (k + (k >= 5)) * dt  # the repeated frame took the slot before source frame 5
    t2, _, _, ev2 = retime_samples(s2, stamps2, dt)
    assert np.allclose(t2, k * dt,
                       atol=1e-9) and [(e["gap"], e["slots"], e["timestamp_slots"]) for e in ev2] == [(4, 1, 2)]
    # real timestamps of an irregular recording: nothing to correct
    t3, _, _, ev3 = retime_samples(s, src * dt, dt)
    assert np.allclose(t3, src * dt) and not ev3


def test_duplicate_detection_needs_motion_around():
    d = np.array([np.nan, 30, 31, 29, 0.3, 30, 28, 32, 30, 0.2, 31, 30])
    assert detect_duplicates(d) == [4, 9]
    still = np.array([np.nan] + [0.2] * 11)  # a static scene is not a string of duplicates
    assert detect_duplicates(still) == []


def test_long_track_noise_without_dense_covariances(monkeypatch):
    """Above DENSE_MAX_SAMPLES the std of G @ y comes from the covariances' structure (banded HAC,
    AR(1) and exponential-kernel recursions) without forming them: the same numbers as the dense
    matrices, on an irregularly sampled track with a slow tracking error."""
    import vidrecon.curves as cv

    rng = np.random.default_rng(5)
    n = 300
    t = np.cumsum(rng.choice([1, 1, 1, 2], n)) / FPS  # a few dropped frames: irregular spacing
    y = 2.0 * t + rng.normal(0, 1e-3, n) + 1e-3 * np.sin(40 * t)
    fit = fit_polynomial(t, y, np.ones(n), 3)
    J = 1.0 + 0.3 * np.cos(t)
    G = np.vstack([fit.influence(t[::7], 1), rng.normal(0, 1, (5, n))])
    dense = noise_covariance(fit, lags=12)
    dense.add_slow(J, 0.2, t, 0.03)
    assert dense.dense and dense.S_hac.shape == (n, n)
    monkeypatch.setattr(cv, "DENSE_MAX_SAMPLES", 10)
    monkeypatch.setattr(cv, "_ROW_BLOCK", 4)  # several row blocks
    lean = noise_covariance(fit, lags=12)
    lean.add_slow(J, 0.2, t, 0.03)
    assert not lean.dense and not hasattr(lean, "S_hac")
    for part in (0, 1):
        assert np.allclose(lean.std(G, parts=True)[part], dense.std(G, parts=True)[part], rtol=1e-10, atol=0)


def test_vectorized_smoothing_spline_is_scipys():
    """vidrecon.curves.make_smoothing_spline gives SciPy's spline bit for bit (knots and
    coefficients), for one series and for many at once (the influence matrix), irregular x."""
    from scipy.interpolate import make_smoothing_spline as scipy_spline

    from vidrecon.curves import make_smoothing_spline

    rng = np.random.default_rng(2)
    for n in (5, 6, 40, 333):
        x = np.cumsum(rng.uniform(0.5, 2.0, n))
        w = rng.uniform(0.2, 3.0, n)
        for y in (np.sin(x) + rng.normal(0, 0.1, n), np.eye(n)):
            for lam in (0.0, 1e-3, 2.5):
                a, b = make_smoothing_spline(x, y, w, lam=lam), scipy_spline(x, y, w, lam=lam)
                assert np.array_equal(a.t, b.t) and np.array_equal(a.c, b.c) and a.k == b.k


def test_long_track_spline_influence_from_the_banded_system(monkeypatch):
    """Above DENSE_MAX_SAMPLES a smoothing spline's influence rows (values and derivatives, also
    just outside the data) and its effective degrees of freedom come from the banded system: the
    same numbers as the dense n x n operator."""
    import vidrecon.curves as cv

    rng = np.random.default_rng(8)
    n = 240
    t = np.cumsum(rng.choice([1, 1, 2], n)) / FPS
    y = np.sin(9 * t) + rng.normal(0, 0.01, n)
    w = rng.uniform(0.5, 2.0, n)
    te = np.concatenate([t[::5], [t[0] - 0.5 / FPS, t[-1] + 0.5 / FPS]])
    dense = cv.fit_spline(t, y, w, 1e-6)
    want = {o: dense.influence(te, o) for o in (0, 1, 2)}
    edf = cv.spline_edf(dense)
    monkeypatch.setattr(cv, "DENSE_MAX_SAMPLES", 50)
    lean = cv.fit_spline(t, y, w, 1e-6)
    for o in (0, 1, 2):
        got = lean.influence(te, o)
        assert got.shape == (len(te), n)
        assert np.allclose(got, want[o], rtol=0, atol=1e-9 * np.abs(want[o]).max()), o
        assert np.allclose(got @ y, lean(te, o), rtol=1e-7, atol=1e-9 * np.abs(lean(te, o)).max())
    assert "I" not in lean.spline_cache  # no n x n operator was built
    assert cv.spline_edf(lean) == pytest.approx(edf, rel=1e-9)


def test_long_track_noise_evenly_spaced(monkeypatch):
    """Evenly spaced samples take the constant-coefficient filter for the slow tracking error:
    the same numbers as the dense matrices again."""
    import vidrecon.curves as cv

    n = 300
    J = 1.0 + 0.3 * np.cos(np.arange(n) / 50)
    te = np.arange(n) / FPS
    fe = fit_polynomial(te, 2.0 * te + 1e-3 * np.sin(40 * te), np.ones(n), 3)
    Ge = fe.influence(te[::9], 1)
    dense_e = noise_covariance(fe, lags=12)
    dense_e.add_slow(J, 0.2, te, 0.03)
    monkeypatch.setattr(cv, "DENSE_MAX_SAMPLES", 10)
    lean_e = noise_covariance(fe, lags=12)
    lean_e.add_slow(J, 0.2, te, 0.03)
    assert dense_e.dense and not lean_e.dense
    assert np.allclose(lean_e.std(Ge, parts=True)[1], dense_e.std(Ge, parts=True)[1], rtol=1e-10, atol=0)
    assert np.allclose(lean_e.std(Ge), dense_e.std(Ge), rtol=1e-10, atol=0)


def test_scipy_free_functions_are_scipys_bit_for_bit():
    """The replacements that keep scipy.signal and scipy.stats out of a run's imports give SciPy's bits:
    ar1_filter = lfilter([1], [1, -a], H, axis=1) (signed zeros and memory order included), student_t_ppf = stats.t.ppf,
    f_sf = stats.f.sf (also for F <= 0 and invalid degrees of freedom)."""
    from scipy import stats
    from scipy.signal import lfilter

    from vidrecon.calibrate.solve import f_sf
    from vidrecon.curves import ar1_filter, student_t_ppf

    rng = np.random.default_rng(5)
    for n in (1, 2, 7, 601):
        for a in (0.0, -0.0, 0.37, 0.95, float(np.exp(-0.004 / 0.03)), -0.2):
            H = rng.normal(size=(9, n)) * rng.choice([1e-9, 1.0, 1e6])
            H[:, ::5], H[:, ::7] = 0.0, -0.0
            got, want = ar1_filter(H, a), lfilter([1.0], [1.0, -a], H, axis=1)
            assert np.array_equal(got.view(np.int64), want.view(np.int64))
            # and laid out as lfilter's (C order): einsum's sums over it then round the same way
            assert got.flags.c_contiguous
            assert np.array_equal(np.einsum("ij,ij->i", H, got), np.einsum("ij,ij->i", H, want))
    for dof in [*rng.uniform(0.5, 3000, 200), 1.0, 2.0, 1e9, np.inf]:
        assert student_t_ppf(0.975, dof) == stats.t.ppf(0.975, dof)
    for F in (-3.0, -0.0, 0.0, 1e-300, 0.7, 4.2, 1e8, np.inf, np.nan):
        for dfn, dfd in ((1, 1), (2, 17), (3, 0.5), (5, 1e6), (2, 0), (0, 4), (2, -1)):
            want = float(stats.f.sf(F, dfn, dfd))
            got = f_sf(F, dfn, dfd)
            assert got == want or (np.isnan(got) and np.isnan(want)), (F, dfn, dfd, got, want)


def test_spline_cv_scores_are_cv_mse_per_penalty():
    """spline_cv_scores (one banded system per fold, solved for every penalty) gives cv_mse's scores for each
    penalty bit for bit, on an irregular braking track, with the domain given and not."""
    from vidrecon.curves import SPLINE_LAMS, cv_mse, folds_hblock, spline_cv_scores

    t, x = braking_track(n=230, rho=0.5, seed=3)
    t = t[np.r_[0:100, 103:230]]  # two missing samples
    x = x[np.r_[0:100, 103:230]]
    w = np.random.default_rng(4).uniform(0.5, 2.0, len(t))
    fold, k = folds_hblock(len(t), 6, 5)
    for domain in ((t[0], t[-1]), None):
        got = spline_cv_scores(t, x, w, fold, k, domain, 6, SPLINE_LAMS)
        want = [cv_mse(Candidate("smoothing_spline", lam_rel=L), t, x, w, fold, k, domain, 6) for L in SPLINE_LAMS]
        assert got == want
        assert all(np.isfinite(m) and m > 0 for m, _ in got)
    few = folds_hblock(8, 1, 2)
    assert spline_cv_scores(t[:8], x[:8], w[:8], *few, None, 1, SPLINE_LAMS[:3]) == [(np.inf, np.inf)] * 3


def test_solve_banded_22_is_scipys():
    """solve_banded_22 (LAPACK gbsv called directly) gives scipy.linalg.solve_banded((2, 2), ...)'s bits, one and
    several right-hand sides, and raises as it does on a singular or non-finite system."""
    from scipy.linalg import solve_banded

    from vidrecon.curves import solve_banded_22

    rng = np.random.default_rng(6)
    for n in (2, 5, 101, 1000):
        ab = rng.normal(size=(5, n))
        ab[2] += 6.0
        for b in (rng.normal(size=n), rng.normal(size=(n, 3))):
            assert np.array_equal(solve_banded_22(ab, b), solve_banded((2, 2), ab, b))
    with pytest.raises(np.linalg.LinAlgError):
        solve_banded_22(np.zeros((5, 6)), np.ones(6))
    with pytest.raises(ValueError):
        solve_banded_22(np.full((5, 6), np.nan), np.ones(6))
