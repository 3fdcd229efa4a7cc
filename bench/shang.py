"""Calibrate the vehicle / rig inputs on Shang et al. 2020 Tests 01, 03, 05 and predict Tests 02, 04, 06.

    python bench/shang.py [--out out/shang] [--workers 2] [--reuse] [--groups vehicle,rig,ground]

1. For each measured test (01 Peugeot 307, 03 Citroen C4, 05 Renault Kangoo; measured event times in
   the scenario's [measured] table, from ../shared/data/shang2020-staged-events/events.json) the
   attribution (vidrecon/simulate/attribution.py) searches the inputs that belong to the vehicle and
   the test rig (groups vehicle, rig, ground of vidrecon/defaults/sim_priors.toml: braking onset and
   deceleration, contact stiffness and hysteresis, friction, ground stiffness) and fits the ones that
   earn their place by BIC, with profile intervals.
2. The other test with the same vehicle (02, 04, 06: other cadavers, their own Table A1 inputs) is
   run with the fitted values; its prediction interval is the envelope of the runs with each
   fitted input at the ends of its interval.
Prints, per measured test, the event times before -> after against the measurement, and per
predicted test the event times without and with the calibration (the lead compares them with the
withheld seed 000 Table 3 rows). Writes out/shang/shang.json and attribution_testNN.{json,md}.
Measured times are seconds from the first vehicle contact; simulated separation is the end of the
last vehicle contact before the first landing (vidrecon/simulate/measured.py SIM_KEY).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

PAIRS = {"01": "02", "03": "04", "05": "06"}
EVENTS = ("head_vehicle_contact_s", "separation_s", "head_ground_contact_s")
SIM = {"separation_s": "last_vehicle_contact_before_landing_s"}


def scen(n):
    return ROOT / f"pipelines/scenarios/shang2020_test{n}.toml"


def fmt(v):
    return "  none" if v is None else f"{v:6.3f}"


def main(argv=None):
    from vidrecon.simulate import attribution as at
    from vidrecon.sweep import run_many

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default=str(ROOT / "out" / "shang"))
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--reuse", action="store_true", help="reuse attribution_testNN.json from --out")
    p.add_argument("--groups", default="vehicle,rig,ground")
    a = p.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    groups = a.groups.split(",")
    report = {"groups": groups, "calibration": {}, "prediction": {}}
    for src, dst in PAIRS.items():
        t0 = time.perf_counter()
        jpath = out / f"attribution_test{src}.json"
        if not (a.reuse and jpath.exists()):
            d = out / f"test{src}"
            at.run_for_scenario(scen(src), d, groups=groups, workers=a.workers, progress=False)
            jpath.write_text((d / "attribution.json").read_text())
            (out / f"attribution_test{src}.md").write_text((d / "attribution.md").read_text())
        doc = json.loads(jpath.read_text())
        wall = time.perf_counter() - t0
        fitted = doc.get("fitted") or []
        report["calibration"][src] = {"status": doc["status"], "fitted": fitted, "quantities": doc["quantities"],
                                      "chi2_before": doc["chi2_before"], "chi2_after": doc.get("chi2_after"),
                                      "simulations": doc.get("simulations"), "wall_s": round(wall, 1),
                                      "left_alone": doc.get("left_alone"),
                                      "identifiability": doc.get("identifiability")}
        # prediction of the sibling test: declared inputs, calibrated inputs, interval ends
        cal = {c["key"]: c["fitted"] for c in fitted}
        _, _, pri, x0 = at.load_case(scen(src), groups)
        declared = {pri[c["input"]]["key"]: x0[c["input"]] for c in fitted}
        runs = [({"scenario": str(scen(dst)), **declared}, 0), ({"scenario": str(scen(dst)), **cal}, 0)]
        for c in fitted:
            for end in c["ci95"]:
                runs.append(({"scenario": str(scen(dst)), **cal, c["key"]: end}, 0))
        res, _ = run_many(at.RUNNER, runs, a.workers, None, False)
        vals = [r for r, _ in res]
        pred = {}
        for e in EVENTS:
            k = SIM.get(e, e)
            ends = [v.get(k) for v in vals[1:] if v.get(k) is not None]
            pred[e] = {"declared": vals[0].get(k), "calibrated": vals[1].get(k),
                       "interval": [min(ends), max(ends)] if ends else None}
        pred["ground_contact_mechanism"] = {"declared": vals[0].get("ground_contact_mechanism"),
                                            "calibrated": vals[1].get("ground_contact_mechanism")}
        report["prediction"][dst] = {"calibrated_on": src, "inputs": cal, "events": pred,
                                     "scalars_declared": vals[0], "scalars_calibrated": vals[1]}
    (out / "shang.json").write_text(json.dumps(report, indent=1))

    print("Calibration of the vehicle / rig inputs (seconds from first contact; measured +- 1 sigma)")
    for src, c in report["calibration"].items():
        print(f"\nTest {src}: {c['status']}, chi2 {c['chi2_before']:.1f} -> {c['chi2_after']}, "
              f"{c['simulations']} simulations, {c['wall_s']:.0f} s wall")
        for q in c["quantities"]:
            m = q["measured"]
            ms_ = f"{m:6.3f} +- {q['sigma']:.3f}" if isinstance(m, float) else f"{m!s:>15}"
            print(f"  {q['name']:24s} measured {ms_}  sim {fmt(q['before'])} -> {fmt(q.get('after'))}")
        for f in c["fitted"]:
            print(f"  input {f['input']:20s} {f['declared']:g} -> {f['fitted']:.4g}  95 % [{f['ci95'][0]:.4g}, "
                  f"{f['ci95'][1]:.4g}]")
        for nm, why in (c["left_alone"] or {}).items():
            print(f"  left alone {nm}: {why}")
    print("\nPredictions (own Table A1 inputs + the vehicle's calibrated inputs): declared -> calibrated [interval]")
    for dst, pr in report["prediction"].items():
        print(f"\nTest {dst} (calibrated on Test {pr['calibrated_on']}: {pr['inputs']})")
        for e in EVENTS:
            v = pr["events"][e]
            iv = v["interval"]
            print(f"  {e:24s} {fmt(v['declared'])} -> {fmt(v['calibrated'])}"
                  + (f"  [{iv[0]:.3f}, {iv[1]:.3f}]" if iv else ""))
        g = pr["events"]["ground_contact_mechanism"]
        print(f"  ground contact mechanism {g['declared']} -> {g['calibrated']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
