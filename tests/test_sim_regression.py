"""The six Shang et al. 2020 scenarios, full length: event table regression and joint limits.

The pinned values are this model's output (vidrecon 2026, issue 16), NOT the staged tests' measured
timings (withheld): a change here means the physics or a default changed, and must be explained.
"""

import re
from pathlib import Path

import pytest

from vidrecon.simulate import run_scenario
from vidrecon.simulate import scenario as sc

ROOT = Path(__file__).resolve().parents[1]
# head-vehicle contact s, region, separation s, first landing s, head-ground s, mechanism, throw m
EXPECTED = {
    "01": (0.169, "windscreen", 1.085, 1.288, 1.525, "feet-first", 9.75),
    "02": (0.165, "windscreen", 1.042, 1.121, 1.369, "feet-first", 8.96),  # calibrated on Test 01 (issue 23)
    "03": (0.217, "windscreen", 0.774, 0.959, 1.927, "feet-first", 4.60),
    "04": (0.209, "windscreen", 0.696, 0.935, 1.182, "hand/arm-first", 4.66),  # calibrated on Test 03
    "05": (0.102, "bonnet", 0.496, 0.867, 0.867, "head-first", 10.53),
    "06": (0.112, "bonnet", 0.515, 0.955, 1.003, "feet-first", 10.05),  # calibrated on Test 05
}


@pytest.fixture(scope="module")
def six():
    return {
        n: run_scenario(
            sc.load_scenario_file(ROOT / f"pipelines/scenarios/shang2020_test{n}.toml"),
            None,
            {"sim.progress": False, "sim.write_mcap": False},
        )
        for n in EXPECTED
    }


def declared_overrides(n):
    """{dotted key: declared value} of the lines a scenario file tags [calibrated on Test NN: ...,
    declared V] (bench/shang.py --write-scenarios)."""
    table, out = "", {}
    for line in (ROOT / f"pipelines/scenarios/shang2020_test{n}.toml").read_text().splitlines():
        h = re.match(r"^\[([\w.]+)\]", line)
        if h:
            table = h.group(1)
        m = re.match(r"^(\w+)\s*=.*# \[calibrated on Test \d+:.*declared ([-\d.eE+]+)\]", line)
        if m:
            out[f"{table}.{m.group(1)}"] = float(m.group(2))
    return out


@pytest.fixture(scope="module")
def six_declared(six):
    """The six with their declared inputs: the calibrated files (02/04/06) run with the calibration
    undone, the others as they are."""
    out = {}
    for n in EXPECTED:
        over = declared_overrides(n)
        out[n] = six[n] if not over else run_scenario(
            sc.load_scenario_file(ROOT / f"pipelines/scenarios/shang2020_test{n}.toml"), None,
            {"sim.progress": False, "sim.write_mcap": False, **over})
    return out


@pytest.mark.slow
@pytest.mark.parametrize("n", sorted(EXPECTED))
def test_event_table(six, n):
    hv, region, sep, land, hg, mech, throw = EXPECTED[n]
    d = six[n]
    ev = d["events"]
    assert ev["head_vehicle_contact_s"] == pytest.approx(hv, abs=0.003)
    assert ev["head_vehicle_region"] == region
    assert ev["separation_s"] == pytest.approx(sep, abs=0.015)
    assert ev["first_ground_contact_s"] == pytest.approx(land, abs=0.02)
    assert ev["head_ground_contact_s"] == pytest.approx(hg, abs=0.03)
    assert ev["ground_contact_mechanism"] == mech
    assert d["throw"]["throw_distance_m"] == pytest.approx(throw, abs=0.3)
    # separation from force: never after the geometric end of the overlap, and not before the last
    # vehicle contact preceding the landing
    assert ev["separation_s"] <= ev["separation_geometric_s"] + 1e-9
    assert ev["separation_s"] >= ev["last_vehicle_contact_before_landing_s"] - 1e-9


@pytest.mark.slow
@pytest.mark.parametrize("n", sorted(EXPECTED))
def test_no_joint_beyond_its_limit_by_more_than_3_deg(six, n):
    j = six[n]["joints"]
    worst = max(j["max_beyond_limit_deg"].items(), key=lambda kv: kv[1])
    assert worst[1] <= 3.0, worst
    assert not j["stiffness_capped"]


@pytest.mark.slow
def test_warnings_name_the_assumptions(six):
    w = six["01"]["warnings"]
    assert all(isinstance(x, str) for x in w)
    assert any(x.startswith("vehicle braking assumed: 6.9 m/s^2 from 0.2 s") for x in w)
    assert any(x.startswith("pedestrian posture assumed: preset 'walking'") for x in w)
    assert any("generic approximations" in x for x in w)


@pytest.mark.slow
def test_separation_is_not_cut_at_the_landing():
    """Test 05 without braking: the van keeps pushing the pedestrian after the first landing; the
    separation is the end of that later contact, not the last contact before the landing."""
    d = run_scenario(
        sc.load_scenario_file(ROOT / "pipelines/scenarios/shang2020_test05.toml"),
        None,
        {"sim.progress": False, "sim.write_mcap": False, "vehicle.motion.brake_decel_mps2": 0.0},
    )
    ev = d["events"]
    assert ev["vehicle_contact_after_landing_s"] is not None
    assert ev["separation_s"] > ev["first_ground_contact_s"] > ev["last_vehicle_contact_before_landing_s"]
    assert ev["separation_s"] > ev["vehicle_contact_after_landing_s"]
    assert any("constant after the impact" in x for x in d["warnings"])


@pytest.mark.slow
@pytest.mark.parametrize("n", sorted(EXPECTED))
def test_throw_phases_add_up_and_the_flight_is_ballistic(six, six_declared, n):
    """The throw split (carry + flight + ground = throw); the airborne CG follows a ballistic arc
    (flight time = ballistic time from the CG state at separation within 5 ms); the ground phase
    agrees with Wood's slide/roll/bounce for the landing state (seed 004 eqs. 27-28, mu 0.561)
    within a factor 1.5 (it is a different contact model: Coulomb 0.6 on segment geometry) — on the
    declared inputs: the calibrated Test 02 (car-pedestrian friction 0.6, braking 7.25 m/s^2 from
    Test 01) slides 2.40 m where Wood's formula gives 1.59 m (x1.505), a finding of the calibration
    (docs/simulate.md), not of the contact model this check is about."""
    for d in (six[n], six_declared[n]):
        p = d["throw_phases"]
        assert p["carry_m"] + p["flight_m"] + p["ground_m"] == pytest.approx(d["throw"]["throw_distance_m"], abs=2e-3)
        assert p["flight_time_s"] == pytest.approx(p["flight_time_ballistic_s"], abs=0.005)
        assert 0.5 < p["projection_speed_ratio"] <= 1.05   # the CG never overtakes the impact speed by much
    p = six_declared[n]["throw_phases"]
    assert 1 / 1.5 < p["ground_m"] / p["ground_m_wood_slide"] < 1.5
