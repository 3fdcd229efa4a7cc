"""Regressions of seed 004 eqs. 29 and 31 over the Monte Carlo scatter; `vidrecon throw` CLI."""
import json

import numpy as np
import pytest

from vidrecon.cli import main
from vidrecon.config import load_defaults
from vidrecon.throw import handcalc as hc
from vidrecon.throw import montecarlo as mc

CONF = load_defaults("throw")["montecarlo"]


def test_fit_sqrt_recovers_exact_line():
    s = np.linspace(3, 40, 50)
    f = mc.fit_sqrt(s, 3.0 * np.sqrt(s) + 1.0)
    assert f["A"] == pytest.approx(3.0, rel=1e-10)
    assert f["B"] == pytest.approx(1.0, rel=1e-9)
    assert f["R"] == pytest.approx(1.0, abs=1e-12)


def test_fit_power_finds_s0_that_maximises_r():
    s = np.linspace(3, 40, 60)
    f = mc.fit_power(s, 3.2 * (s - 1.5) ** 0.47)
    assert f["S0"] == pytest.approx(1.5, abs=1e-3)
    assert f["C"] == pytest.approx(3.2, rel=1e-3)
    assert f["D"] == pytest.approx(0.47, rel=1e-3)
    assert f["R"] == pytest.approx(1.0, abs=1e-9)


@pytest.fixture(scope="module")
def runs():
    """Three seeds of each model at a moderate n (the 1e5 figures are in bench/throw_mc.py)."""
    n = 20_000
    return {m: [mc.run(m, n, seed, CONF)[0] for seed in (0, 1, 2)] for m in ("wrap", "forward")}


@pytest.mark.parametrize("model", ["wrap", "forward"])
def test_regressions_ordered_and_seeded(runs, model):
    r = runs[model][0]
    xs = np.linspace(*r["fit_range_m"], 12)
    lo, mean, up = (mc.predict(model, r["fits"][k], xs) for k in ("lower", "mean", "upper"))
    assert np.all(lo < mean) and np.all(mean < up)
    assert np.all(np.diff(mean) > 0)
    assert r["diagnostics"]["truncated_bins"] == 0
    assert r["fits"]["mean"]["R"] > 0.9
    again = mc.run(model, 20_000, 0, CONF)[0]
    assert again["fits"] == r["fits"]


@pytest.mark.parametrize("model", ["wrap", "forward"])
def test_regression_stable_across_seeds(runs, model):
    """Mean regression within 2 % across seeds at n = 2e4; the 0.1 / 99.9 percentile regressions rest
    on ~20 tail samples at this n, so they get 4 % here (bench/throw_mc.py reports 1e5)."""
    xs = np.linspace(5, 40, 15)
    for k, tol in (("mean", 0.02), ("lower", 0.04), ("upper", 0.04)):
        p = np.array([mc.predict(model, r["fits"][k], xs) for r in runs[model]])
        assert np.max(np.abs(p / p.mean(0) - 1)) < tol, k


def test_mean_wrap_speed_is_physical(runs):
    # a 20 m wrap throw: the mean regression's speed sits between the seed 003 Simms lower and
    # upper probable bounds widened by 20 %, i.e. the same order of speed as the hand-calculi
    v = mc.predict("wrap", runs["wrap"][0]["fits"]["mean"], 20.0)
    lo = hc.simms_v0_mps(20.0, 1178, 68.37, 3.2, 0.47, 1.6)
    hi = hc.simms_v0_mps(20.0, 1178, 68.37, 3.7, 0.47, 1.2)
    assert 0.8 * lo < v < 1.2 * hi


def test_cli_montecarlo_json_and_plot(tmp_path, capsys):
    png = tmp_path / "wrap.png"
    out = tmp_path / "mc.json"
    rc = main(["throw", "montecarlo", "--model", "wrap", "--n", "5000", "--seed", "3", "--plot", str(png),
               "--json", "--out", str(out)])
    assert rc == 0
    res = json.loads(capsys.readouterr().out)
    assert res["model"] == "wrap" and res["n"] == 5000
    assert set(res["fits"]) == {"lower", "mean", "upper"}
    for f in res["fits"].values():
        assert set(f) == {"C", "D", "S0", "R"}
    assert json.loads(out.read_text())["fits"] == res["fits"]
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not list(tmp_path.glob("*.part"))
    rc = main(["throw", "montecarlo", "--model", "forward", "--n", "3000", "--json"])
    res = json.loads(capsys.readouterr().out)
    assert set(res["fits"]["mean"]) == {"A", "B", "R"}


def test_cli_throw_all_methods(capsys):
    rc = main(["throw", "--distance", "20", "25", "--n", "5000", "--json"])
    assert rc == 0
    res = json.loads(capsys.readouterr().out)
    names = {"fall_and_slide", "searle", "rau", "toor_araszewski", "simms", "wood_ssm", "forward_projection",
             "wrap_projection"}
    assert set(res["methods"]) == names
    for name, m in res["methods"].items():
        lo, hi = m["v_kmh"]
        assert 20 < lo <= hi < 120, name
        assert m["equation"].startswith("seed00"), name
        assert "assumptions" in m
    # fall and slide with the defaults (mu 0.66, H2 1 m, PE 1) at 20 m: 13.43290 m/s = 48.3584 km/h
    assert res["methods"]["fall_and_slide"]["v_kmh"][0] == pytest.approx(48.358, abs=2e-3)
    # Rau's corridor: central 54.944 km/h at 20 m, minus the 5 km/h band
    assert res["methods"]["rau"]["v_kmh"][0] == pytest.approx(49.944, abs=2e-3)


def test_cli_throw_not_applicable(capsys):
    main(["throw", "--distance", "0.5", "1", "--trajectory", "forward", "--n", "3000", "--json"])
    res = json.loads(capsys.readouterr().out)["methods"]
    assert "mu*H2" in res["searle"]["not_applicable"]
    for name in ("rau", "toor_araszewski", "simms", "wood_ssm", "wrap_projection"):
        assert "trajectory = forward" in res[name]["not_applicable"] and "v_kmh" not in res[name]
    main(["throw", "--distance", "15", "18", "--braking", "no", "--n", "3000", "--json"])
    res = json.loads(capsys.readouterr().out)["methods"]
    assert "brakes" in res["wood_ssm"]["not_applicable"]
    assert "not_applicable" in res["fall_and_slide"] and "not_applicable" in res["searle"]
    assert "v_kmh" in res["wrap_projection"] and res["wrap_projection"]["assumptions"]["fixed"]["braking"] is False
    assert all(m["equation"].startswith("seed00") for m in res.values())


def test_cli_throw_flags_fix_inputs_and_output_is_deterministic(tmp_path, capsys):
    argv = ["throw", "--distance", "16", "18", "--mu", "0.6", "--vehicle-mass", "1322", "--n", "4000"]
    assert main(argv + ["--out", str(tmp_path / "a.json")]) == 0
    assert main(argv + ["--out", str(tmp_path / "b.json")]) == 0
    capsys.readouterr()
    a = (tmp_path / "a.json").read_bytes()
    assert a == (tmp_path / "b.json").read_bytes()
    res = json.loads(a)
    assert res["methods"]["wrap_projection"]["assumptions"]["fixed"] == {"mu": 0.6, "vehicle_mass_kg": 1322.0}
    assert res["methods"]["simms"]["assumptions"]["vehicle_mass_kg"] == 1322.0
    assert res["config"]["mu"] == 0.6
    # more retardation needs more speed for the same distance (Searle max, eq. 4: 2 mu g (D - mu H2) grows with mu)
    main(["throw", "--distance", "16", "18", "--mu", "0.7", "--n", "4000", "--json"])
    hi_mu = json.loads(capsys.readouterr().out)
    assert res["methods"]["searle"]["max_kmh"][0] < hi_mu["methods"]["searle"]["max_kmh"][0]


def test_cli_throw_errors(capsys):
    assert main(["throw", "--distance", "25", "20"]) == 2
    assert "LO" in capsys.readouterr().err
    assert main(["throw"]) == 2
    assert "--distance" in capsys.readouterr().err
    assert main(["throw", "montecarlo"]) == 2
    assert "--model" in capsys.readouterr().err


def test_wrap_mean_lies_within_the_real_accident_regressions(runs):
    """Seed 004's wrap Monte Carlo mean (eqs. 14-28 as read in docs/throw.md) against the seeds'
    real-accident regressions at 5-40 m: inside Simms et al.'s "probable" bounds (seed 003 eq. 8
    with momentum, m_v 1178 kg = the Appendix 2 median, m_p 68.37 kg) and inside Toor-Araszewski's
    5th-95th percentile band (+-12.2 km/h). It sits below Rau et al. by 6-13 %, as seed 004 itself
    reports a high-speed underprediction (section 4.2, Fig. 7)."""
    for d in (5.0, 10.0, 20.0, 30.0, 40.0):
        v = mc.predict("wrap", runs["wrap"][0]["fits"]["mean"], d) * 3.6
        lo = hc.simms_v0_mps(d, 1178.0, 68.37, 3.2, 0.47, 1.6) * 3.6
        hi = hc.simms_v0_mps(d, 1178.0, 68.37, 3.7, 0.47, 1.2) * 3.6
        assert lo <= v <= hi, (d, lo, v, hi)
        assert abs(v - hc.toor_araszewski_v0_kmh(d)) <= 12.2, d
        assert -0.15 < v / hc.rau_v0_kmh(d) - 1 < 0.0, d
