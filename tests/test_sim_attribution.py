"""Simulation-level attribution (vidrecon/simulate/attribution.py) and the scenario's [measured] /
[priors] tables (vidrecon/simulate/measured.py). The selection logic runs on an analytic runner
(tests/sim_attr_helpers.py) whose event times are known functions of the inputs; one short MuJoCo
run checks the real runner's residual."""

import math
import re
import tomllib
from pathlib import Path

import pytest

from vidrecon.errors import VidreconError
from vidrecon.simulate import attribution as at, measured as ms, scenario as sc

ROOT = Path(__file__).resolve().parents[1]
RUNNER = "sim_attr_helpers:events"
PRIORS = {"a": {"key": "a", "low": -1.0, "high": 1.0, "group": "rig"},
          "b": {"key": "b", "low": -1.0, "high": 1.0, "group": "ground"},
          "e": {"key": "e", "low": -1.0, "high": 1.0, "group": "vehicle"}}
SIGMA = {"head_vehicle_contact_s": 0.01, "separation_s": 0.03, "head_ground_contact_s": 0.01,
         "throw_distance_m": 0.2}


def _measured(truth: dict) -> list[dict]:
    from sim_attr_helpers import events

    y = events(truth, 0)
    m = {"events": {k: {"value": y[ms.SIM_KEY.get(k, k)], "sigma": SIGMA[k]}
                    for k in ("head_vehicle_contact_s", "separation_s", "head_ground_contact_s")},
         "throw_distance_m": {"value": y["throw_distance_m"], "sigma": SIGMA["throw_distance_m"]}}
    return ms.measured_items(ms.validate_measured(m))


def _run(truth, candidates, priors=PRIORS):
    x0 = {k: 0.0 for k in priors}
    return at.attribute(RUNNER, {}, _measured(truth), priors, x0, candidates, workers=1)


def test_names_the_changed_input_with_an_interval_covering_it():
    d = _run({"a": 0.55}, ["a", "b"])
    assert d["status"] == "explained"
    (c,) = d["claim"]
    assert c["input"] == "a" and c["ci95"][0] <= 0.55 <= c["ci95"][1] and c["excludes_declared"]
    assert c["ci95"][1] - c["ci95"][0] < 0.4
    assert d["chi2_after"] < 1.0 < d["chi2_before"]
    q = {r["name"]: r for r in d["quantities"]}
    assert q["separation_s"]["before"] == pytest.approx(0.70) and q["separation_s"]["after"] == pytest.approx(
        0.70 - 0.2 * 0.55, abs=0.02)
    assert "b" in d["left_alone"]


def test_profile_ends_are_checked_points_outside_the_threshold():
    """The interval's ends are simulations whose chi2 exceeds chi2_min + 3.84 B^2 (conservative), the
    fitted value is the truth to 1 % of the range, and the cost report counts every simulation."""
    from sim_attr_helpers import events

    items = _measured({"a": 0.55, "b": -0.3})
    d = at.attribute(RUNNER, {}, items, PRIORS, {k: 0.0 for k in PRIORS}, ["a", "b"], workers=1)
    got = {c["input"]: c for c in d["claim"]}
    thr = d["chi2_after"] + 3.841 * d["birge_ratio_squared"]
    fitted = {k: c["fitted"] for k, c in got.items()}
    for nm, truth in (("a", 0.55), ("b", -0.3)):
        c = got[nm]
        assert c["fitted"] == pytest.approx(truth, abs=0.02) and c["ci95"][0] < truth < c["ci95"][1]
        for end in c["ci95"]:
            r = ms.residual(items, events({**fitted, nm: end}, 0))
            assert sum(x * x for x in r) > thr - 1e-6, (nm, end)
    stages = d["cost"]["per_stage"]
    assert sum(v["simulations"] for v in stages.values()) == d["simulations"] == d["cost"]["simulations"]
    assert {"baseline", "jacobian", "single_scan", "single_fits", "pair_fits", "profiles"} <= set(stages)


def test_a_run_cut_short_censors_the_events_it_has_not_had():
    items = ms.measured_items({"events": {"separation_s": {"value": 0.8, "sigma": 0.02},
                                          "head_ground_contact_s": {"value": 1.0, "sigma": 0.01}}})
    cut = {"stop_reason": "duration_after_contact", "t_end_s": 1.4, "last_vehicle_contact_before_landing_s": 0.9}
    assert ms.residual(items, cut) == pytest.approx([5.0, 40.0])  # head-ground after 1.4 s at the earliest
    assert ms.residual(items, {**cut, "t_end_s": 0.9}) == pytest.approx([5.0, ms.ABSENT_PENALTY])
    at_rest = {**cut, "stop_reason": "at_rest"}  # a finished run without the event: absent
    assert ms.residual(items, at_rest) == pytest.approx([5.0, ms.ABSENT_PENALTY])
    assert at.window_s(items) == pytest.approx(1.0 + at.WINDOW_MARGIN_S)
    fh = ms.measured_items({"forehead": {"t_s": [0.0, 1.7], "x_m": [0, 0], "z_m": [1, 1], "sigma_m": 0.01}})
    assert at.window_s(items + fh) == pytest.approx(1.7 + at.WINDOW_MARGIN_S)
    thrown = ms.measured_items({"throw_distance_m": {"value": 9.0, "sigma": 0.5}})
    assert at.window_s(items + thrown) is None  # the throw needs the body at rest: full run


def test_a_pair_is_selected_when_both_inputs_changed():
    d = _run({"a": -0.5, "b": 0.8}, ["a", "b"])
    assert d["status"] == "explained"
    got = {c["input"]: c for c in d["claim"]}
    assert set(got) == {"a", "b"}
    for nm, v in (("a", -0.5), ("b", 0.8)):
        assert got[nm]["ci95"][0] <= v <= got[nm]["ci95"][1], (nm, got[nm])


def test_a_cause_outside_the_candidates_is_unexplained():
    d = _run({"hidden": 1.0}, ["a", "b"])  # moves head-vehicle contact by 50 ms = 5 sigma; a, b cannot
    assert d["status"] == "unexplained" and d["claim"] is None
    assert d["chi2_before"] == pytest.approx(25.0)


def test_within_uncertainty_nothing_is_claimed():
    d = _run({"a": 0.02}, ["a", "b"])  # 4 ms on separation, 5 ms on head-ground: inside sigma
    assert d["status"] == "within_uncertainty" and d["claim"] is None and d["simulations"] == 1


def test_inputs_acting_alike_are_reported_not_separable():
    d = _run({"a": 0.5}, ["a", "e", "b"])
    idf = d["identifiability"]
    assert any(set(w["combination"]) == {"a", "e"} for w in idf["not_separable"])
    assert any(set(x["inputs"]) == {"a", "e"} for x in idf["alike"])
    assert d["status"] == "explained" and len(d["claim"]) == 1 and d["claim"][0]["input"] in ("a", "e")


def test_an_input_the_data_cannot_locate_is_reported_not_identifiable_with_its_prior_as_interval():
    pri = {**PRIORS, "w": {"key": "w", "low": -1.0, "high": 1.0, "group": "ground"}}
    d = _run({"a": 0.5, "w": 0.9}, ["a", "b", "w"], pri)
    assert d["status"] == "explained" and [c["input"] for c in d["claim"]] == ["a"]
    (ni,) = d["not_identifiable"]
    assert ni["input"] == "w" and ni["ci95"] == [-1.0, 1.0] and ni["effect_sigma_per_range"] < at.IDENT_EFFECT
    assert d["left_alone"]["w"].startswith("not identifiable")


def test_an_input_invisible_at_the_baseline_is_rechecked_at_the_fit():
    """g has no effect while a = 0 (baseline Jacobian: 0 sigma): re-linearised at a's fit it acts, the
    pair (a, g) is fitted and wins; both are named with intervals covering the truth."""
    pri = {**PRIORS, "g": {"key": "g", "low": -1.0, "high": 1.0, "group": "vehicle"}}
    d = _run({"a": 0.8, "g": 0.7}, ["a", "b", "g"], pri)
    assert d["effect_sigma_per_range"]["g"] == 0.0
    assert d["weak_recheck"]["g"]["effect_at_fit_sigma_per_range"] >= at.IDENT_EFFECT
    got = {c["input"]: c for c in d["claim"]}
    assert set(got) == {"a", "g"}
    for nm, v in (("a", 0.8), ("g", 0.7)):
        assert got[nm]["ci95"][0] <= v <= got[nm]["ci95"][1], (nm, got[nm])
    assert not d["not_identifiable"]


def test_a_single_with_a_narrow_valley_between_the_scan_points_is_found():
    """c's chi2 valley (a cusp at c = 0.62, |r| ~ sqrt|c - 0.62|) is narrower than the scan step: the
    bracket halving around the best scanned point follows it to its floor; c is named alone, fitted
    within 0.01 of the truth, with an interval covering it."""
    pri = {**PRIORS, "c": {"key": "c", "low": -1.0, "high": 1.0, "group": "pedestrian"}}
    d = _run({"c": 0.62}, ["a", "b", "c"], pri)
    assert d["status"] == "explained" and [x["input"] for x in d["claim"]] == ["c"]
    (c,) = d["claim"]
    assert c["fitted"] == pytest.approx(0.62, abs=0.01) and c["ci95"][0] <= 0.62 <= c["ci95"][1]
    assert d["chi2_after"] < 0.01 * d["chi2_before"]


def test_the_pair_step_tries_the_best_single_with_each_of_the_best_singles():
    """The best pair (a, p) is missed by the linearised rankings: p acts through a cubic (its Jacobian at
    p = 0 says ~4 sigma per range, its end 19 sigma), so the baseline's linearised pairs and the forward
    step at a's fit both prefer the decoys d1, d2 (linear, with side effects), and p is only the 4th single.
    The pair step pairs the best single with each of the next best singles too: (a, p) is fitted, wins by
    BIC and is claimed with intervals covering the truth."""
    from sim_attr_helpers import pair_events

    pri = {k: {"key": k, "low": -1.0, "high": 1.0, "group": "rig"} for k in ("a", "p", "d1", "d2")}
    truth = {"a": 0.6, "p": 0.8}
    y = pair_events(truth, 0)
    m = {"events": {k: {"value": y[ms.SIM_KEY.get(k, k)], "sigma": SIGMA[k]}
                    for k in ("head_vehicle_contact_s", "separation_s", "head_ground_contact_s")},
         "throw_distance_m": {"value": y["throw_distance_m"], "sigma": SIGMA["throw_distance_m"]}}
    items = ms.measured_items(ms.validate_measured(m))
    d = at.attribute("sim_attr_helpers:pair_events", {}, items, pri, {k: 0.0 for k in pri}, None, workers=1)
    singles = sorted((mo["chi2"], mo["inputs"][0]) for mo in d["models"] if len(mo["inputs"]) == 1)
    assert [nm for _, nm in singles] == ["a", "d1", "d2", "p"]  # p is not among the 3 refined singles
    assert d["status"] == "explained", d["models"][:3]
    got = {c["input"]: c for c in d["claim"]}
    assert set(got) == {"a", "p"}
    for nm, v in truth.items():
        assert got[nm]["ci95"][0] <= v <= got[nm]["ci95"][1], (nm, got[nm])
    assert d["chi2_after"] < 1.0


def test_structure_left_in_a_series_residual_is_detected_at_its_stated_level():
    """Independent unit-normal residuals of a 21-sample forehead series are called structured in ~5 % of
    draws (the stated one-sided level); a smooth miss of 1 sigma amplitude, whose chi2 (21) is well within
    chi2_95(42) = 58, is structured; events (no series) are not tested."""
    import numpy as np

    t = [round(0.05 * i, 3) for i in range(21)]
    fh = ms.measured_items({"forehead": {"t_s": t, "x_m": [0.0] * 21, "z_m": [1.0] * 21, "sigma_m": 0.01}})
    rng = np.random.default_rng(0)
    rate = np.mean([at.residual_structure(fh, rng.normal(size=len(fh)))["structured"] for _ in range(4000)])
    assert 0.035 < rate < 0.065
    smooth = [math.sin(2 * math.pi * it["t_s"]) for it in fh]
    st = at.residual_structure(fh, smooth)
    assert st["structured"] and sum(x * x for x in smooth) < 58.1
    assert at.residual_structure(_measured({"a": 0.3}), [1.0, 1.0, 1.0, 1.0]) is None


def test_measured_and_priors_tables_are_validated_naming_the_field():
    with pytest.raises(VidreconError, match=r"measured.events.separation_s"):
        ms.validate_measured({"events": {"separation_s": {"value": 0.7}}})
    with pytest.raises(VidreconError, match=r"measured.events.sepration_s|Additional properties"):
        ms.validate_measured({"events": {"sepration_s": {"value": 0.7, "sigma": 0.01}}})
    with pytest.raises(VidreconError, match=r"priors.x: low 2.0 must be < high 1.0"):
        ms.validate_priors({"x": {"key": "a", "low": 2.0, "high": 1.0}})
    raw = sc.load_scenario_file(ROOT / "pipelines/scenarios/shang2020_test01.toml")
    raw["measured"]["events"]["separation_s"]["sigma"] = -1
    with pytest.raises(VidreconError, match="measured.events.separation_s"):
        sc.merged(raw)


# string-valued [approx] inputs and the priors that stand for them
STANDS_FOR = {"posture": "pedestrian.joint_offsets_deg.", "characteristics": "contact.stiffness_scale",
              "joints": "pedestrian.joint_damping_scale", "profile": "contact.stiffness_scale"}


@pytest.mark.parametrize("n", ["01", "02", "03", "04", "05", "06"])
def test_every_approximated_input_of_the_shang_scenarios_has_a_prior(n):
    path = ROOT / f"pipelines/scenarios/shang2020_test{n}.toml"
    keys = {p["key"] for p in ms.priors_for(tomllib.loads(path.read_text())).values()}
    table, missing = "", []
    for line in path.read_text().splitlines():
        h = re.match(r"^\[([\w.]+)\]", line)
        if h:
            table = h.group(1)
            continue
        m = re.match(r"^(\w+)\s*=\s*(\S+)", line)
        if not m or "[approx" not in line or "numerical only" in line or table == "measured.events":
            continue
        name, value = m.groups()
        if value.startswith('"'):
            want = STANDS_FOR[name]
            ok = any(k.startswith(want) for k in keys)
        else:
            ok = f"{table}.{name}" in keys
        if not ok:
            missing.append(f"{table}.{name}")
    assert not missing


def test_runner_residual_on_a_short_simulation(tmp_path):
    """Test 03 for 0.3 s after contact: the head reaches the windscreen (0.217 s) although the
    staged test had no head-vehicle contact -> that item counts ABSENT_PENALTY; separation and
    head-ground contact do not happen within 0.3 s -> ABSENT_PENALTY each."""
    path = ROOT / "pipelines/scenarios/shang2020_test03.toml"
    raw, items, pri, x0 = at.load_case(path, ["rig"])
    assert set(pri) == {"brake_delay", "brake_decel"} and x0 == {"brake_delay": 0.2, "brake_decel": 6.9}
    items = items + ms.measured_items({"forehead": {"t_s": [0.0, 0.1], "x_m": [0.0, 0.0], "z_m": [1.5, 1.5],
                                                    "sigma_m": 0.05}})
    s = at.runner({"scenario": str(path), "sim.duration_after_contact_s": 0.3, "sim.stop_at_rest": False,
                   "_forehead_t_s": [0.0, 0.1]}, 0)
    assert s["head_vehicle_contact_s"] == pytest.approx(0.2175, abs=0.003)
    r = ms.residual(items, s)
    assert r[:3] == [ms.ABSENT_PENALTY] * 3
    fx0 = s["forehead_x_m@0"]
    assert r[3] == pytest.approx((fx0 - 0.0) / 0.05)
    assert r[5] == pytest.approx((s["forehead_x_m@0.1"] - 0.0) / 0.05)
    assert 1.4 < s["forehead_z_m@0"] < 1.7  # forehead of a 1.67 m pedestrian at contact


def test_compare_says_when_the_videos_pedestrian_cannot_be_compared(tmp_path):
    from vidrecon.compare.stage import comparability, format_summary

    cartoon = tmp_path / "cartoon.json"
    cartoon.write_text('{"kind": "staged", "spec": {"head_path": null}}')  # generate.py's kinematic figure
    c = comparability(cartoon, {"compared_extrapolated_fraction": 0.0})
    assert c["pedestrian"] is False and "kinematic figure" in c["reasons"][0]
    t = tmp_path / "truth.json"
    t.write_text('{"kind": "staged", "spec": {"head_path": "head.json"}}')  # a twin: head from a MuJoCo run
    assert comparability(t, {"compared_extrapolated_fraction": 0.2}) == {**c, "pedestrian": True, "reasons": []}
    # the bundled sample's pedestrian is a MuJoCo run (samples/physical_staged.py): comparable
    assert comparability(ROOT / "samples/staged/truth.json", {"compared_extrapolated_fraction": 0.0})["pedestrian"]
    c3 = comparability(tmp_path / "none.json", {"compared_extrapolated_fraction": 0.6})  # real case, extrapolated
    assert c3["pedestrian"] is False and c3["reasons"][0].startswith("60 % of the compared time")
    doc = {"clock": {"method": "m", "offset_s": 0.0}, "quantities": {}, "extrapolation": {}, "comparable": c}
    assert "not comparable: the video's pedestrian is samples/generate.py's kinematic figure" in format_summary(doc)
