"""Residuals at the noise floor and honest intervals (issue 22): the structured part of a residual
(white-noise floor removed), a free body's samples weighed by the tracker's own spread, the
alternatives compared on one sample count, and a shape left `unexplained` in the speed's series
widening the speed's interval."""

import numpy as np
import pytest

from vidrecon.camera import Camera
from vidrecon.config import load_defaults
from vidrecon.effects import Finding, ballistic, structured_residual, unexplained, white_floor


def test_white_floor_and_structured_residual():
    """A smooth bump of 1.4 mm RMS on 0.5 mm white noise (80 samples): the floor from first
    differences is the noise's, the structured part before is the bump's, and an after residual of
    noise alone is `at_floor` with a finite ratio well above the raw one."""
    rng = np.random.default_rng(5)
    t = np.linspace(0, 0.32, 80)
    bump = 2.0 * np.sin(np.pi * t / 0.32) - 2.0 * 2 / np.pi
    noise = rng.normal(0, 0.5, 80)
    assert white_floor(noise) == pytest.approx(0.5, rel=0.15)
    s = structured_residual(bump + noise, noise)
    assert s["white_floor"] == pytest.approx(0.5, rel=0.15)
    assert s["before"] == pytest.approx(np.sqrt(np.mean(bump**2)), rel=0.15)
    assert s["at_floor"] and np.isfinite(s["ratio"])
    raw = np.sqrt(np.mean((bump + noise) ** 2)) / np.sqrt(np.mean(noise**2))
    assert s["ratio"] > 1.5 * raw
    # an after residual that keeps half of the bump is not at the floor, and its ratio says ~2
    half = structured_residual(bump + noise, 0.5 * bump + noise)
    assert not half["at_floor"] and 1.4 < half["ratio"] < 3.0


def test_periodic_shape_near_the_nyquist_rate_has_its_sample_size():
    """An alternating pattern (2 frames per period) is fitted by a sinusoid whose coefficients are
    huge and cancel at the samples: its size is the component at the samples (<= the series')."""
    rng = np.random.default_rng(2)
    t = np.arange(80) / 250.0
    r = 0.3 * (-1.0) ** np.arange(80) + rng.normal(0, 0.3, 80)
    sh = {s[0]: s for s in unexplained.shapes(t, r, 10.0)}
    size = sh["periodic"][3]
    assert size <= np.sqrt(np.mean((r - r.mean()) ** 2)) + 1e-9
    assert sh["periodic"][4]["amplitude"] < 1.0


def test_unexplained_shape_in_the_speed_series_gives_its_rate(monkeypatch):
    """A 3 mm, 8 Hz surge left in the vehicle's X residual: the finding carries the surge's rate at
    the speed's time (d/dt of 3 sin(2 pi 8 t) mm) as the speed's model error in m/s."""
    rng = np.random.default_rng(0)
    t = np.arange(80) / 250.0
    r = 3.0 * np.sin(2 * np.pi * 8.0 * t) + rng.normal(0, 0.3, 80)
    monkeypatch.setattr(unexplained, "_series", lambda *a: [("vehicle P0 X", "mm", t, r, 1)])
    conf = {**load_defaults("diagnose"), **load_defaults("diagnose")["unexplained"]}
    (f,) = unexplained.detect(None, conf, speed_t_s=0.08)
    assert f.params["shape"] == "periodic"
    true_rate = 3.0 * 2 * np.pi * 8.0 * np.cos(2 * np.pi * 8.0 * 0.08) / 1000.0  # m/s
    assert f.params["speed_model_error_mps"] == pytest.approx(true_rate, rel=0.15)
    # the same shape in a series the speed is not read from: no model error of the speed
    monkeypatch.setattr(unexplained, "_series", lambda *a: [("vehicle P0 Z", "mm", t, r, 0)])
    (g,) = unexplained.detect(None, conf, speed_t_s=0.08)
    assert "speed_model_error_mps" not in g.params


def test_speed_interval_spans_an_unexplained_model_error():
    from vidrecon.diagnose import _widen_for_unexplained

    sp = {"final_mps": 8.40, "final_ci95_mps": [8.33, 8.47],
          "headline": {"mps": 8.40, "ci95_mps": [8.35, 8.45]}}
    f = Finding("unexplained", "unexplained", {"shape": "periodic", "series": "vehicle P0 X",
                                                "speed_model_error_mps": -0.10}, {})
    _widen_for_unexplained(sp, [f])
    lo, hi = sp["final_ci95_mps"]
    assert lo == pytest.approx(8.23) and hi == pytest.approx(8.47)  # 8.30 (= 8.40 - 0.10) +- 0.07 inside
    assert sp["final_ci95_this_model_mps"] == [8.33, 8.47]
    assert sp["headline"]["ci95_mps"][0] == pytest.approx(8.23)
    quiet = {"final_mps": 8.40, "final_ci95_mps": [8.33, 8.47]}
    _widen_for_unexplained(quiet, [Finding("unexplained", "unexplained", {"shape": "trend", "series": "x"}, {})])
    assert quiet["final_ci95_mps"] == [8.33, 8.47]  # nothing in the speed's series: unchanged


def _flight(r_true=-2.4e-5, outlier=None, seed=3):
    cam = Camera.look_at(550, 550, 319.5, 179.5, [2, -7, 1.2], [2, 0, 1.2], width=640, height=360)
    t = np.arange(46) / 100.0
    P = lambda tau: np.column_stack([1.0 + 3.0 * tau, np.zeros_like(tau), 1.0 + 5 * tau - 4.905 * tau**2])  # noqa
    uv = cam.project(P(t))
    for _ in range(5):
        uv = cam.project(P(t + r_true * uv[:, 1]))
    rng = np.random.default_rng(seed)
    uv = uv + rng.normal(0, 0.04, uv.shape)
    sd = np.full(uv.shape, 5e-4)
    if outlier is not None:  # a partly occluded frame: off by 0.35 px, and the repeats disagree
        uv[outlier] += [0.25, -0.25]
        sd[outlier] = [0.15, 0.22]
    track = {"t": t, "u": uv[:, 0], "v": uv[:, 1], "frame": np.arange(46), "u_std": sd[:, 0], "v_std": sd[:, 1]}
    ff = ballistic.FreeFlight("ball", track, np.array([0, 1, 0, 0.0]), cam, 9.81, 0.01, 360, load_defaults("diagnose"))
    assert ff.ok, ff.status
    return ff


def test_free_flight_weighs_a_sample_the_tracker_is_unsure_of():
    """A frame the tracker's repeats disagree on (0.15-0.22 px) weighs less; the others weigh 1 and
    the rolling shutter's fitted line time stays near the clean fit's."""
    clean, bad = _flight(), _flight(outlier=30)
    assert np.allclose(clean.w, 1.0, atol=1e-3)
    (k,) = np.flatnonzero(bad.frames == 30)  # the flight's samples start after the release
    assert bad.w[k].max() < 0.5 and np.allclose(np.delete(bad.w, k, axis=0), 1.0, atol=1e-3)
    r_clean = clean.compare(10.0)["rolling"]["fitted"]["s_per_row"]
    r_bad, sr = bad.compare(10.0)["rolling"]["fitted"]["s_per_row"]
    assert abs(r_bad - r_clean[0]) < sr


def test_alternatives_are_compared_on_one_sample_count():
    """The BIC the alternatives are ranked by uses one n_eff for all (the best fit's): the same RSS
    with one parameter fewer is always ranked ahead."""
    cmp_ = _flight().compare(10.0)
    ne = {cmp_[a]["n_eff_compare"] for a in ballistic.ALTERNATIVES}
    assert len(ne) == 1
    (ne,) = ne
    n = cmp_["declared"]["rss_px2"] / cmp_["declared"]["rms_px"] ** 2
    for a in ballistic.ALTERNATIVES:
        r = cmp_[a]
        assert r["bic"] == pytest.approx(ne * np.log(r["rss_px2"] / n) + r["parameters"] * np.log(ne))
    assert cmp_["rolling"]["bic"] < cmp_["time"]["bic"]  # the true effect ranks first among the two
