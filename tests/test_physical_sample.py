"""The bundled staged sample's pedestrian is physical (samples/physical_staged.py): a MuJoCo run of the
case with one input changed from the scenario's declared value, rendered with generate.py --head-path.
The simulation level of the loop on it (vidrecon.effects.sim_parameters.attribute_case, what
`vidrecon demo` runs) is checked against the generator's value in truth.json."""

import json
from pathlib import Path

import numpy as np

from vidrecon.case import load_case
from vidrecon.effects import sim_parameters as sp
from vidrecon.rundir import RunDir

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "samples/staged"


def _truth():
    return json.loads((SAMPLE / "truth.json").read_text())


def test_the_samples_head_is_the_mujoco_runs_forehead():
    t = _truth()
    hp = json.loads((SAMPLE / "head_path.json").read_text())
    src = t["head_path_source"]
    assert t["spec"]["head_path"] and src == hp["source"]
    assert src["value"] != src["declared"] and src["prior"] == "vehicle_stiffness"
    head = t["points"]["head"]
    w = np.asarray(head["world"], float)
    assert np.abs(w[:, 0] - np.interp(t["t_s"], hp["t_s"], hp["x_m"])).max() < 1e-9
    assert np.abs(w[:, 2] - np.interp(t["t_s"], hp["t_s"], hp["z_m"])).max() < 1e-9


def _forehead_rms_m(run_dir, overrides):
    case = load_case(SAMPLE / "case.json")
    t_ref = float(RunDir(run_dir).read_motion()["t_impact_s"])
    m = sp.case_measured(case, run_dir, "head", t_ref)["forehead"]
    base = {"case": str(case.path), "run_dir": str(run_dir), "_forehead_t0_s": t_ref, "_forehead_t_s": m["t_s"],
            "sim.duration_after_contact_s": max(m["t_s"]) + 0.02}
    s = sp.case_runner({**base, **overrides}, 0)
    d = [(s[f"forehead_x_m@{ti:g}"] - x, s[f"forehead_z_m@{ti:g}"] - z)
         for ti, x, z in zip(m["t_s"], m["x_m"], m["z_m"])]
    return float(np.sqrt(np.mean(np.square(d))))


def test_the_generators_value_reproduces_the_tracked_forehead_the_declared_one_does_not(staged_run):
    src = _truth()["head_path_source"]
    assert _forehead_rms_m(staged_run, {src["key"]: src["value"]}) < 0.002  # tracking of the rendered head
    assert _forehead_rms_m(staged_run, {}) > 0.008


def test_attribution_on_the_case_finds_the_generators_value(staged_run):
    """attribute_case with the candidate listed (the demo searches all priors; this keeps the test to
    a few simulations): the input is claimed, its interval covers truth.json's value and excludes the
    declared one, and the forehead residual falls >= 10x."""
    src = _truth()["head_path_source"]
    d = sp.attribute_case(SAMPLE / "case.json", staged_run, candidates=[src["prior"]], workers=1)
    assert d["status"] == "explained" and [c["key"] for c in d["claim"]] == [src["key"]]
    lo, hi = d["claim"][0]["ci95"]
    assert lo <= src["value"] <= hi and not lo <= src["declared"] <= hi
    assert d["chi2_after"] < d["chi2_before"] / 100
    assert "vehicle.motion." not in json.dumps([p["key"] for p in d["priors"].values()])
    assert set(d["priors_left_out"]) == {"brake_delay", "brake_decel"}
