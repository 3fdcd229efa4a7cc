"""The six Shang et al. 2020 scenarios, overrides, CLI event table, determinism, sweep interface."""
import json
import re
from pathlib import Path

import pytest

from vidrecon.cli import main as cli_main
from vidrecon.errors import VidreconError
from vidrecon.simulate import run_scenario, sweep_runner
from vidrecon.simulate import scenario as sc

ROOT = Path(__file__).resolve().parents[1]
TESTS = {  # seed 000 Table A1: speed km/h, height m, mass kg, NBLEH, profile; Table 2 head-ground side
    "01": (30.5, 1.74, 66, 0.7, "peugeot_307", "posterior"), "02": (30.4, 1.72, 69, 0.7, "peugeot_307", "posterior"),
    "03": (20.4, 1.67, 64, 0.9, "citroen_c4", "anterior"), "04": (21.0, 1.67, 55, 0.9, "citroen_c4", "anterior"),
    "05": (30.1, 1.58, 38, 1.2, "renault_kangoo_2", "posterior"),
    "06": (30.4, 1.62, 69, 1.1, "renault_kangoo_2", "posterior"),
}
SHORT = {"sim.duration_after_contact_s": 0.25, "sim.progress": False}


@pytest.mark.parametrize("n", sorted(TESTS))
def test_scenarios_carry_table_a1_values(n):
    v, h, m, nb, prof, side = TESTS[n]
    res = sc.resolve(sc.merged(sc.load_scenario_file(ROOT / f"pipelines/scenarios/shang2020_test{n}.toml")))
    assert res["vehicle"]["motion"]["speed_kph"] == v
    assert res["pedestrian"]["height_m"] == h and res["pedestrian"]["mass_kg"] == m
    assert res["vehicle"]["profile"] == prof
    assert res["vehicle"]["bleh_m"] == pytest.approx(nb * 0.530 * h, abs=1e-5)   # BLEH = NBLEH x hip height
    assert res["contact"]["head_ground"] == side
    text = (ROOT / f"pipelines/scenarios/shang2020_test{n}.toml").read_text()
    for k, seed001 in (("car_pedestrian", 0.3), ("pedestrian_ground", 0.6)):
        if not re.search(rf"^{k} = .*\[calibrated on Test 0[135]", text, re.M):  # bench/shang.py may calibrate it
            assert res["friction"][k] == seed001


def test_short_run_of_test01_events_and_phases():
    doc = run_scenario(sc.load_scenario_file(ROOT / "pipelines/scenarios/shang2020_test01.toml"), None, SHORT)
    ev = doc["events"]
    assert ev["first_vehicle_contact_segment"] in ("shank_l", "foot_l", "thigh_l", "shank_r", "thigh_r", "forearm_l")
    assert 0.10 < ev["head_vehicle_contact_s"] < 0.25                     # wrap onto bonnet / windscreen
    assert ev["head_vehicle_region"] in ("bonnet", "windscreen")
    assert ev["head_ground_contact_s"] is None and ev["separation_s"] is None   # not reached in 0.25 s
    assert doc["vehicle"]["speed_at_first_contact_kph"] == pytest.approx(30.5, abs=0.05)
    assert doc["injury"]["vehicle_contact"]["hic15"] > 0
    assert doc["stability"]["omega_dt"] < 2
    s = doc["series"]
    assert s["t_s"][0] == 0.0 and len(s["t_s"]) == len(s["forehead_x_m"]) == len(s["forehead_z_m"])
    assert s["forehead_z_m"][0] == pytest.approx(1.74 * 0.93, abs=0.08)  # forehead near eye height at t = 0


def test_overrides_and_their_errors():
    base = sc.merged(sc.load_scenario_file(ROOT / "pipelines/scenarios/shang2020_test01.toml"))
    o = sc.apply_overrides(base, {"speed_kph": 25, "contact.regions.bonnet.stiffness_Npm": 1.2e5,
                                  "joint_offsets_deg": {"hip_flex_l": 5}, "sim.timestep_s": 0.0002})
    assert o["vehicle"]["motion"]["speed_kph"] == 25.0
    assert o["contact"]["regions"]["bonnet"] == {"stiffness_Npm": 1.2e5}
    assert o["pedestrian"]["joint_offsets_deg"] == {"hip_flex_l": 5}
    assert sc.stage_conf(o)["timestep_s"] == 0.0002
    res = sc.resolve(o)
    assert res["contact"]["characteristics_data"]["vehicle"]["bonnet"] == {"stiffness_Npm": 1.2e5,
                                                                           "hysteresis_slope_Npm": 9e6,
                                                                           "unloading_fraction": 0.0, "rate_spm": 0.0}
    with pytest.raises(VidreconError, match="pedestrian.weight"):
        sc.apply_overrides(base, {"pedestrian.weight": 3})
    with pytest.raises(VidreconError, match="must be a float"):
        sc.apply_overrides(base, {"pedestrian.mass_kg": "heavy"})
    with pytest.raises(VidreconError, match="simulate settings|scenario \\[sim\\]"):
        sc.stage_conf(sc.apply_overrides(base, {"sim.time_step": 1}))
    assert sc.parse_set_args(["a.b=1.5", "c=true", "d=[1, 2]", "e=word"]) == {"a.b": 1.5, "c": True, "d": [1, 2],
                                                                              "e": "word"}


def test_cli_event_table_for_several_scenarios(tmp_path, capsys):
    rc = cli_main(["simulate", str(ROOT / "pipelines/scenarios/shang2020_test01.toml"),
                   str(ROOT / "pipelines/scenarios/shang2020_test03.toml"),
                   "--out", str(tmp_path), "--table", "--set", "sim.duration_after_contact_s=0.25", "--set",
                   "sim.progress=false"])
    assert rc == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].split()[:3] == ["scenario", "speed", "head_veh"]
    assert out[1].startswith("shang2020_test01") and out[2].startswith("shang2020_test03")
    assert (tmp_path / "shang2020_test01" / "sim.json").exists() and (
        tmp_path / "shang2020_test03" / "sim.mcap"
    ).exists()


def test_same_inputs_same_bytes(tmp_path):
    args = ["simulate", str(ROOT / "pipelines/scenarios/shang2020_test05.toml"),
            "--set", "sim.duration_after_contact_s=0.15",
            "--set", "sim.progress=false"]
    assert cli_main(args + ["--out", str(tmp_path / "a")]) == 0
    assert cli_main(args + ["--out", str(tmp_path / "b")]) == 0
    for f in ("sim.json", "sim.mcap", "vehicle_motion_synthetic.csv"):
        assert (tmp_path / "a" / f).read_bytes() == (tmp_path / "b" / f).read_bytes()
    doc = json.loads((tmp_path / "a" / "sim.json").read_text())
    assert doc["provenance"]["inputs"]["scenario"]["path"] == "shang2020_test05.toml"


def test_mcap_content(tmp_path):
    from mcap.reader import make_reader

    assert cli_main(["simulate", str(ROOT / "pipelines/scenarios/shang2020_test03.toml"), "--out", str(tmp_path),
                     "--set", "sim.duration_after_contact_s=0.1", "--set", "sim.progress=false"]) == 0
    with open(tmp_path / "sim.mcap", "rb") as fh:
        r = make_reader(fh)
        s = r.get_summary()
        counts = {c.topic: s.statistics.channel_message_counts[i] for i, c in s.channels.items()}
        heads = [json.loads(m.data) for _, _, m in r.iter_messages(topics=["/sim/head"])]
    assert counts["/scene"] > 10 and counts["/sim/head"] == counts["/sim/vehicle"] > 50
    assert heads[-1]["t_s"] == pytest.approx(0.1, abs=0.002) and len(heads[-1]["forehead_m"]) == 3


def test_sweep_runner_returns_scalars():
    out = sweep_runner({"scenario": str(ROOT / "pipelines/scenarios/shang2020_test03.toml"), "speed_kph": 18.0,
                        "sim.duration_after_contact_s": 0.2, "joint_offsets_deg": {"knee_l": 5}}, seed=7)
    assert out["seed"] == 7
    assert set(out) >= {"throw_distance_m", "hic15", "bric", "head_vehicle_contact_s", "separation_s",
                        "head_ground_contact_s"}
    assert all(v is None or isinstance(v, (int, float, str, bool)) for v in out.values())
    with pytest.raises(VidreconError, match="scenario"):
        sweep_runner({"speed_kph": 18.0}, 0)
