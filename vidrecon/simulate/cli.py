"""`vidrecon simulate SCENARIO.toml|case.json [...] --out DIR [--table] [--set KEY=VALUE ...] [--overrides FILE]`."""
from __future__ import annotations

import sys
from pathlib import Path

from vidrecon import stages
from vidrecon.commands import load_override
from vidrecon.errors import VidreconError
from vidrecon.rundir import RunDir
from vidrecon.simulate import attribution, run as stage, scenario as sc, sensitivity
from vidrecon.simulate.casefile import run_case

TABLE_COLS = [
    ("scenario", "scenario", "{}"),
    ("speed", "v_kph", "{:.1f}"),
    ("head_veh", "head_vehicle_contact_s", "{:.3f}"),
    ("region", "head_vehicle_region", "{}"),
    ("separation", "separation_s", "{:.3f}"),
    ("head_gnd", "head_ground_contact_s", "{:.3f}"),
    ("mechanism", "ground_contact_mechanism", "{}"),
    ("rot_deg", "body_rotation_at_landing_deg", "{:.0f}"),
    ("HIC15_veh", "hic15_vehicle", "{:.0f}"),
    ("HIC15_gnd", "hic15_ground", "{:.0f}"),
    ("BrIC_veh", "bric_vehicle", "{:.2f}"),
    ("BrIC_gnd", "bric_ground", "{:.2f}"),
    ("throw_m", "throw_distance_m", "{:.2f}"),
    ("rest", "at_rest", "{}"),
]


def event_table(rows: list[dict]) -> str:
    """Fixed-width text table of scenario results (events in s from first vehicle contact)."""
    head = [c[0] for c in TABLE_COLS]
    body = []
    for r in rows:
        line = []
        for _, key, fmt in TABLE_COLS:
            v = r.get(key)
            line.append("-" if v is None else (fmt.format(v) if not isinstance(v, bool) else ("yes" if v else "no")))
        body.append(line)
    w = [max(len(h), *(len(b[i]) for b in body)) if body else len(h) for i, h in enumerate(head)]
    out = ["  ".join(h.ljust(w[i]) for i, h in enumerate(head))]
    out += ["  ".join(b[i].ljust(w[i]) for i in range(len(head))) for b in body]
    out.append("times in s from the first vehicle-pedestrian contact; '-' = event did not happen")
    return "\n".join(out)


def register(sub):
    sp = sub.add_parser("simulate", help=stages.get("simulate").help,
                        description="Run the prescribed-motion MuJoCo reconstruction of one or more scenarios "
                                    "(pipelines/scenarios/*.toml) or of a case (case.json; motion table from the "
                                    "--out folder).")
    sp.add_argument("inputs", nargs="+", metavar="SCENARIO_OR_CASE", help="scenario .toml file(s) or one case.json")
    sp.add_argument("--out", help="output folder (several scenarios: one subfolder each); required unless --table")
    sp.add_argument("--table", action="store_true", help="print the event table")
    sp.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override a scenario value (dotted key, e.g. pedestrian.joint_offsets_deg.hip_flex_l=5, "
                         "contact.stiffness_scale=1.2, sim.timestep_s=0.0002, speed_kph=25); repeatable")
    sp.add_argument("--overrides", metavar="FILE", help="TOML/JSON file of overrides (same keys as --set)")
    sp.add_argument("--config", help="TOML file with a [simulate] table of numerical settings")
    sp.add_argument("--sensitivity", action="store_true",
                    help="sensitivity study of one scenario: one-at-a-time (tornado) and/or Sobol indices of every "
                         "event time and injury value; writes sensitivity.json/.md and tornado.png into --out")
    sp.add_argument("--sens-method", choices=("oat", "sobol", "both"), help="default: the config's method (oat)")
    sp.add_argument("--sens-config", metavar="FILE",
                    help="inputs, ranges, outputs (default vidrecon/defaults/sensitivity.toml)")
    sp.add_argument("--sens-n", type=int, metavar="N", help="Saltelli base sample size (power of 2)")
    sp.add_argument("--attribute", action="store_true",
                    help="attribution of one scenario with a [measured] table: which approximated inputs ([priors], "
                         "vidrecon/defaults/sim_priors.toml) explain the measured events (Jacobian, identifiability, "
                         "BIC forward selection, fit, profile intervals); writes attribution.json/.md into --out")
    sp.add_argument("--candidates", metavar="A,B", help="--attribute: only these priors (default: every prior)")
    sp.add_argument("--groups", metavar="G,H", help="--attribute: only priors of these groups (vehicle, rig, "
                                                     "pedestrian, ground)")
    sp.add_argument("--workers", type=int, help="process-pool workers for --sensitivity / --attribute "
                                                "(default: all cores)")
    sp.add_argument("--ray-address", help="run --sensitivity on Ray (auto, local or host:port)")
    sp.set_defaults(func=_run)


def _run(args) -> int:
    if not args.out and not args.table:
        raise VidreconError("simulate: give --out DIR (or --table to only print results)")
    over = {}
    if args.overrides:
        over.update(sc.load_overrides_file(args.overrides))
    over.update(sc.parse_set_args(args.set))
    conf_over = load_override(args).get("simulate", {})
    inputs = [Path(p) for p in args.inputs]
    if args.sensitivity:
        if len(inputs) != 1 or inputs[0].suffix.lower() != ".toml" or not args.out:
            raise VidreconError("simulate --sensitivity: give one scenario .toml and --out DIR")
        path = sensitivity.run_for_scenario(inputs[0], Path(args.out), over, args.sens_config, args.sens_method,
                                            args.sens_n, args.workers, args.ray_address)
        print((Path(args.out) / "sensitivity.md").read_text())
        print(f"-> {path}", file=sys.stderr)
        return 0
    if args.attribute:
        if len(inputs) != 1 or inputs[0].suffix.lower() != ".toml" or not args.out:
            raise VidreconError("simulate --attribute: give one scenario .toml and --out DIR")
        split = lambda v: [x.strip() for x in v.split(",") if x.strip()] if v else None  # noqa: E731
        path = attribution.run_for_scenario(inputs[0], Path(args.out), over, split(args.candidates),
                                            split(args.groups), args.workers, args.ray_address)
        print((Path(args.out) / "attribution.md").read_text())
        print(f"-> {path}", file=sys.stderr)
        return 0
    cases = [p for p in inputs if p.suffix.lower() == ".json"]
    if cases and len(inputs) > 1:
        raise VidreconError("simulate: a case.json is run alone (one case per output folder)")
    rows = []
    for p in inputs:
        out = None
        if args.out:
            out = Path(args.out) if len(inputs) == 1 else Path(args.out) / p.stem
        if cases:
            doc = run_case(p, out, conf_over, over)
        else:
            doc = stage.run_scenario(sc.load_scenario_file(p), out, over, conf_over)
        row = stage.summary_scalars(doc)
        row["scenario"] = doc["scenario"]["name"] or p.stem
        row["v_kph"] = (doc.get("vehicle") or {}).get("speed_at_first_contact_kph")
        rows.append(row)
        if out is not None:
            print(f"{p.name}: -> {RunDir(out).sim}", file=sys.stderr)
    if args.table:
        print(event_table(rows))
    return 0
