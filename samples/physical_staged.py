"""The bundled staged sample with a physical pedestrian: a MuJoCo twin with one undeclared input.

    python samples/physical_staged.py [--out samples/staged] [--key contact.stiffness_scale] [--value 0.7]
                                      [--work out/physical_staged]

1. render the staged clip with generate.py's kinematic figure (the vehicle and its markers exactly as
   in every staged render of these arguments), then calibrate, track, motion: the vehicle's motion;
2. simulate the case (vidrecon.effects.sim_parameters.simulate, driven by that motion) over the
   clip with `key` = value instead of the scenario's declared value (not stated anywhere in the case);
3. write the simulated forehead at the frame times to OUT/head_path.json (with "source": the key,
   value, declared value and prior of the input changed) and render the clip again with the head on
   that path (generate.py --head-path): the vehicle is drawn as before, the pedestrian is a head
   and neck on the simulated path. truth.json "head_path_source" records the true value.

Deterministic (the renders and the simulation are).
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from samples.effect_cases import render  # noqa: E402
from vidrecon.case import load_case  # noqa: E402
from vidrecon.effects.sim_parameters import FAST, sim_forehead_path, simulate  # noqa: E402
from vidrecon.pipeline import run  # noqa: E402
from vidrecon.rundir import RunDir  # noqa: E402
from vidrecon.simulate import measured as ms, scenario as sc  # noqa: E402
from vidrecon.simulate.casefile import case_scenario  # noqa: E402
from vidrecon.simulate.sensitivity import scenario_value  # noqa: E402

ARGS = ["staged"]  # the bundled sample's generate.py arguments (defaults: 160 frames, impact frame 37)
END_MARGIN_S = 0.05  # the simulation runs this long past the clip's last frame


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="samples/staged", help="sample folder (relative to the repository)")
    p.add_argument("--key", default="contact.stiffness_scale", help="scenario override key of the changed input")
    p.add_argument("--value", type=float, default=0.7)
    p.add_argument("--work", default=str(ROOT / "out" / "physical_staged"))
    a = p.parse_args(argv)
    work = Path(a.work)
    kin = render(ARGS, work / "kinematic", quiet=False)
    rd = kin / "out"
    if not (rd / "motion.json").exists():
        run(kin / "case.json", rd, stages=("calibrate", "track", "motion"), quiet=False)
    case = load_case(kin / "case.json")
    scn = case_scenario(case, rd)
    declared = scenario_value(sc.merged(scn), a.key)
    prior = next((n for n, q in ms.priors_for(scn).items() if q["key"] == a.key), None)
    truth = json.loads((kin / "truth.json").read_text())
    t_end = float(truth["t_s"][-1])
    t_imp = float(RunDir(rd).read_motion()["t_impact_s"])
    conf = {**FAST, "duration_after_contact_s": round(t_end - t_imp + END_MARGIN_S, 3)}
    sim = simulate(kin / "case.json", rd, a.key, a.value, conf=conf)
    path = sim_forehead_path(sim, float(truth["fps"]), int(truth["frames"]))
    ev = sim["events"]
    path["source"] = {
        "kind": "MuJoCo run of the case (vidrecon.effects.sim_parameters.simulate) driven by the vehicle motion "
                "measured on the kinematic render of the same generate.py arguments",
        "generator": "samples/physical_staged.py", "generate_args": " ".join(ARGS),
        "key": a.key, "value": a.value, "declared": declared, "prior": prior,
        "first_vehicle_contact_table_s": ev.get("first_vehicle_contact_table_s"),
        "head_vehicle_contact_s": ev.get("head_vehicle_contact_s"),
        "note": f"{a.key} = {a.value:g} in the simulation, {declared} declared by the scenario (undeclared effect)"}
    out = Path(a.out)
    out_abs = out if out.is_absolute() else ROOT / out
    out_abs.mkdir(parents=True, exist_ok=True)
    hp = out / "head_path.json"
    (ROOT / hp).write_text(json.dumps(path, indent=0) + "\n")
    subprocess.run([sys.executable, str(ROOT / "samples" / "generate.py"), *ARGS, "--head-path", str(hp),
                    "--out", str(out)], check=True, cwd=ROOT)
    print(f"{out}: pedestrian from the MuJoCo run with {a.key} = {a.value:g} (declared {declared}); "
          f"head path {hp}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
