"""Calibrate the vehicle / rig inputs on Shang et al. 2020 Tests 01, 03, 05 and predict Tests 02, 04, 06.

    python bench/shang.py [--out out/shang] [--workers 2] [--reuse] [--groups vehicle,rig,ground]
                          [--rerun 03] [--write-scenarios]

1. For each measured test (01 Peugeot 307, 03 Citroen C4, 05 Renault Kangoo; measured event times in
   the scenario's [measured] table, from ../shared/data/shang2020-staged-events/events.json) the
   attribution (vidrecon/simulate/attribution.py) searches the inputs that belong to the vehicle and
   the test rig (groups vehicle, rig, ground of vidrecon/defaults/sim_priors.toml: braking onset and
   deceleration, contact stiffness and hysteresis, friction, ground stiffness) and fits the ones that
   earn their place by BIC, with profile intervals.
2. The other test with the same vehicle (02, 04, 06: other cadavers, their own Table A1 inputs) is
   run with the fitted values (every other vehicle / rig / ground input at the measured test's
   declared value); its prediction interval is the envelope of the runs with each fitted input at
   the ends of its interval.
3. --write-scenarios writes the calibration back: the measured test's file gets a comment block
   (what was calibrated, status, chi2, fitted values with 95 % intervals, inputs not identifiable),
   the predicted test's file the same block and the fitted values as its active values, tagged
   [calibrated on Test NN: 95 % [lo, hi], declared v]; its other vehicle / rig / ground lines are
   copied from the measured test's (declared) file. The printout says whether each predicted
   test's file carries the calibration the run found.
Prints, per measured test, the event times before -> after against the measurement, and per
predicted test the event times without and with the calibration (the lead compares them with the
withheld seed 000 Table 3 rows). Writes out/shang/shang.json and attribution_testNN.{json,md}.
Measured times are seconds from the first vehicle contact; simulated separation is the end of the
last vehicle contact before the first landing (vidrecon/simulate/measured.py SIM_KEY).
"""
from __future__ import annotations

import argparse
import json
import re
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


def _table_span(lines, table):
    """(index of the [table] header, index after its last key line) or None."""
    try:
        h = next(i for i, ln in enumerate(lines) if ln.strip() == f"[{table}]")
    except StopIteration:
        return None
    end = h + 1
    for i in range(h + 1, len(lines)):
        if lines[i].startswith("["):
            break
        if lines[i].strip():
            end = i + 1
    return h, end


def _key_line(lines, key):
    table, name = key.rsplit(".", 1)
    span = _table_span(lines, table)
    if span is None:
        raise SystemExit(f"no [{table}] table for {key}")
    for i in range(span[0] + 1, span[1]):
        if re.match(rf"^{re.escape(name)}\s*=", lines[i]):
            return i, span
    return None, span


def set_key(lines, key, value, comment):
    """Set `key` (dotted, table.name) to value with a trailing comment; insert the line at the end of
    its table when the file does not have it."""
    name = key.rsplit(".", 1)[1]
    i, (_, end) = _key_line(lines, key)
    new = f"{name} = {value:.6g}".ljust(37) + f"# {comment}"
    if i is None:
        lines.insert(end, new)
    else:
        lines[i] = new


def copy_key(dst_lines, src_lines, key):
    """The measured test's line of `key` (declared value and its source comment) into the predicted
    test's file; a key the measured test's file does not state is removed (the default applies)."""
    i, _ = _key_line(src_lines, key)
    j, _ = _key_line(dst_lines, key)
    if i is not None and j is not None:
        dst_lines[j] = src_lines[i]
    elif i is not None:
        set_key(dst_lines, key, float(src_lines[i].split("=")[1].split("#")[0]), src_lines[i].split("#", 1)[1][1:])
    elif j is not None:
        del dst_lines[j]


def calibration_block(src, c, own):
    head = ("# Calibration (bench/shang.py --write-scenarios: attribution over the vehicle / rig / ground priors of\n"
            "# vidrecon/defaults/sim_priors.toml, measured events of Test " + src + ")" +
            (" on this test" if own else f" on Test {src} (same vehicle), carried into this test") + ":\n")
    st = {"partly_explained": "partly_explained: the fit still misses, so these are calibration values, not a "
                              "claimed cause; intervals Birge-inflated",
          "explained": "explained", "unexplained": "unexplained: no input earned its place, nothing calibrated",
          "within_uncertainty": "within_uncertainty: nothing to calibrate"}[c["status"]]
    L = [f"#   status {st}", f"#   chi2 {c['chi2_before']:.1f} -> {c['chi2_after']}"
         f" over {len(c['quantities'])} measured quantities"]
    for f in c["fitted"]:
        L.append(f"#   {f['key']} = {f['fitted']:.6g}   (declared {f['declared']:g}; 95 % [{f['ci95'][0]:.4g}, "
                 f"{f['ci95'][1]:.4g}])")
    for ni in c.get("not_identifiable") or []:
        L.append(f"#   not identifiable on Test {src}: {ni['key']} (95 % = its prior [{ni['ci95'][0]:g}, "
                 f"{ni['ci95'][1]:g}])")
    L.append("# This file keeps the declared values (the calibration's starting point)." if own else
             "# The active values tagged [calibrated on Test " + src + "] below are those fits.")
    return head + "\n".join(L) + "\n"


def write_scenarios(report, groups):
    from vidrecon.simulate import attribution as at

    for src, dst in PAIRS.items():
        c = report["calibration"][src]
        _, _, pri, _ = at.load_case(scen(src), groups)
        src_lines = _strip_block(scen(src).read_text()).splitlines()
        dst_lines = _strip_block(scen(dst).read_text()).splitlines()
        for p in pri.values():
            copy_key(dst_lines, src_lines, p["key"])
        for f in c["fitted"]:
            set_key(dst_lines, f["key"], f["fitted"], f"[calibrated on Test {src}: 95 % [{f['ci95'][0]:.4g}, "
                                                       f"{f['ci95'][1]:.4g}], declared {f['declared']:g}]")
        for path, lines, own in ((scen(src), src_lines, True), (scen(dst), dst_lines, False)):
            text = "\n".join(lines) + "\n"
            i = text.index("\n[scenario]")
            text = text[:i].rstrip("\n") + "\n\n" + calibration_block(src, c, own) + text[i:]
            tmp = path.with_suffix(".toml.tmp")
            tmp.write_text(text)
            tmp.replace(path)


def _strip_block(text):
    """The file without its calibration comment block (from '# Calibration' to the next blank line)."""
    return re.sub(r"\n# Calibration[^\n]*\n(#[^\n]*\n)*", "\n", text, count=1)


def main(argv=None):
    from vidrecon.simulate import attribution as at
    from vidrecon.sweep import run_many

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default=str(ROOT / "out" / "shang"))
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--reuse", action="store_true", help="reuse attribution_testNN.json from --out")
    p.add_argument("--rerun", default="", help="with --reuse: re-run these measured tests anyway (e.g. 03,05)")
    p.add_argument("--groups", default="vehicle,rig,ground")
    p.add_argument("--write-scenarios", action="store_true",
                   help="write the calibration into pipelines/scenarios/shang2020_test0N.toml (see above)")
    a = p.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    groups = a.groups.split(",")
    report = {"groups": groups, "calibration": {}, "prediction": {}}
    for src, dst in PAIRS.items():
        t0 = time.perf_counter()
        jpath = out / f"attribution_test{src}.json"
        if not (a.reuse and jpath.exists()) or src in a.rerun.split(","):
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
                                      "identifiability": doc.get("identifiability"),
                                      "not_identifiable": doc.get("not_identifiable") or []}
        # prediction of the sibling test: declared inputs, calibrated inputs, interval ends
        cal = {c["key"]: c["fitted"] for c in fitted}
        _, _, pri, x0 = at.load_case(scen(src), groups)
        declared = {pri[nm]["key"]: x0[nm] for nm in pri}  # every vehicle / rig / ground input as Test src
        _, _, _, x0_dst = at.load_case_priors(scen(dst), groups)
        in_file = {pri[nm]["key"]: x0_dst[nm] for nm in pri}
        want = {**declared, **cal}
        # the file holds each value as written (`:.6g`, set_key): compared at that precision
        differs = {k: [in_file[k], round(v, 6)] for k, v in want.items()
                   if abs(in_file[k] - float(f"{v:.6g}")) > 1e-9 * max(1.0, abs(v))}
        runs = [({"scenario": str(scen(dst)), **declared}, 0), ({"scenario": str(scen(dst)), **want}, 0)]
        for c in fitted:
            for end in c["ci95"]:
                runs.append(({"scenario": str(scen(dst)), **want, c["key"]: end}, 0))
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
                                     "scenario_file_differs": differs,
                                     "scalars_declared": vals[0], "scalars_calibrated": vals[1]}
    (out / "shang.json").write_text(json.dumps(report, indent=1))
    if a.write_scenarios:
        write_scenarios(report, groups)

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
        for ni in c["not_identifiable"]:
            print(f"  not identifiable {ni['input']:15s} 95 % = its prior {ni['ci95']}")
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
        d = pr["scenario_file_differs"]
        if not d:
            state = "carries this calibration"
        elif a.write_scenarios:
            state = f"rewritten with this calibration (it had {d})"
        else:
            state = f"does NOT carry this calibration (it has {d}: run with --write-scenarios)"
        print(f"  scenario file shang2020_test{dst}.toml {state}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
