"""Bench: does the MuJoCo reconstruction throw pedestrians as far as real accidents say?

    PYTHONPATH=$PWD python bench/throw_consistency.py [--speeds 20 25 30 35 40 45 50] [--profiles ...]
        [--workers 2] [--brake-delay-s 0.0] [--json out.json]

For every vehicle profile (calib/vehicles/*.toml) and impact speed, a 50th-percentile adult male
(1.75 m, 75 kg, walking, struck on the left side) is simulated with the vehicle braking at 0.7 g
(6.9 m/s^2, car-ground friction 0.7, seed 001) from `--brake-delay-s` after first contact (real
accident data are mostly braking vehicles; the delay is an assumption, printed). The simulated
throw distance (body CG, first contact to rest) is then read back through the throw module's
real-accident regressions, which give an impact speed:
  Rau et al. (seed 003 eq. 6, +-5 km/h), Toor-Araszewski (eq. 7, 15th-85th pct +-7.7 km/h),
  Simms et al. (eq. 8 with momentum, "probable" lower..upper, m_v = 1200 kg), and the seed 004
  wrap Monte Carlo band (0.1 .. 99.9 pct regressions, 1e5 samples).
Pass (issue 16): the true speed lies inside the Toor-Araszewski band and within +-5 km/h of Rau.
Runs go through vidrecon.sweep (process pool or Ray).
"""

import argparse
import csv
import json
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

SCENARIO = """
[scenario]
name = "throw_consistency_{profile}"
description = "bench/throw_consistency.py: 50th male, walking, braking 0.7 g"
[vehicle]
profile = "{profile}"
[vehicle.motion]
speed_kph = 30.0
initial_gap_m = 0.05
brake_decel_mps2 = 6.9
brake_delay_s = {delay}
[pedestrian]
height_m = 1.75
mass_kg = 75.0
posture = "walking"
facing_deg = 90.0
[contact]
head_ground = "auto"
[sim]
duration_after_contact_s = 6.0
write_mcap = false
progress = false
"""


def regressions(d_m: float, mc_fits: dict, mv=1200.0, mp=75.0) -> dict:
    from vidrecon.throw import handcalc as hc
    from vidrecon.throw import montecarlo as mc

    out = {"rau_kph": hc.rau_v0_kmh(d_m), "toor_kph": hc.toor_araszewski_v0_kmh(d_m)}
    out["simms_lo_kph"] = hc.simms_v0_mps(d_m, mv, mp, 3.2, 0.47, 1.6) * 3.6 if d_m > 1.6 else None
    out["simms_hi_kph"] = hc.simms_v0_mps(d_m, mv, mp, 3.7, 0.47, 1.2) * 3.6 if d_m > 1.6 else None
    for k in ("lower", "mean", "upper"):
        out[f"wrap_mc_{k}_kph"] = float(mc.predict("wrap", mc_fits[k], d_m)) * 3.6 if d_m > mc_fits[k]["S0"] else None
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--speeds", type=float, nargs="+", default=[20, 25, 30, 35, 40, 45, 50])
    ap.add_argument("--profiles", nargs="+", default=sorted(p.stem for p in (ROOT / "calib/vehicles").glob("*.toml")))
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--ray-address", default=None)
    ap.add_argument("--brake-delay-s", type=float, default=0.0)
    ap.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE", help="extra scenario override for every run"
    )
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    from vidrecon.config import load_defaults
    from vidrecon.simulate.scenario import parse_set_args
    from vidrecon.sweep import run_sweep
    from vidrecon.throw import montecarlo as mcm

    conf = load_defaults("throw")["montecarlo"]
    mc_res, _, _ = mcm.run("wrap", 100_000, 0, conf)
    extra = parse_set_args(args.set)
    rows = []
    t0 = time.time()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        runs_fixed = []
        for prof in args.profiles:
            p = tmp / f"{prof}.toml"
            p.write_text(SCENARIO.format(profile=prof, delay=args.brake_delay_s))
            runs_fixed.append(str(p))
        spec = {
            "runner": "vidrecon.simulate:sweep_runner",
            "seed": 0,
            "samples": 1,
            "fixed": dict(extra),
            "grid": {"scenario": runs_fixed, "speed_kph": [float(v) for v in args.speeds]},
        }
        run_sweep(spec, tmp / "sweep", workers=args.workers, ray_address=args.ray_address, progress=False)
        with open(tmp / "sweep" / "results.csv") as f:
            res = list(csv.DictReader(r for r in f if not r.startswith("#")))
    wall = time.time() - t0
    n_pass = 0
    print(
        f"{'profile':18s} {'v':>4s} {'throw':>6s} {'Rau':>5s} {'Toor':>5s} {'Simms lo-hi':>11s} {'MC lo-mean-hi':>15s} "
        f"{'sep_s':>6s} {'mech':>14s} pass"
    )
    for r in res:
        if r.get("error"):
            print(r["scenario"], r["speed_kph"], "ERROR", r["error"], file=sys.stderr)
            continue
        prof = Path(r["scenario"]).stem
        v = float(r["speed_kph"])
        d = float(r["throw_distance_m"])
        g = regressions(d, mc_res["fits"])
        ok_rau = abs(g["rau_kph"] - v) <= 5.0
        ok_toor = abs(g["toor_kph"] - v) <= 7.7
        ok = ok_rau and ok_toor
        n_pass += ok
        f = lambda x: "  -  " if x is None else f"{x:5.1f}"  # noqa: E731
        print(
            f"{prof:18s} {v:4.0f} {d:6.2f} {g['rau_kph']:5.1f} {g['toor_kph']:5.1f} "
            f"{f(g['simms_lo_kph'])}-{f(g['simms_hi_kph'])} "
            f"{f(g['wrap_mc_lower_kph'])}-{f(g['wrap_mc_mean_kph'])}-{f(g['wrap_mc_upper_kph'])} "
            f"{float(r['separation_s'] or 'nan'):6.3f} {r['ground_contact_mechanism'] or '-':>14s} "
            f"{'yes' if ok else 'NO (' + ('Rau' if not ok_rau else '') + (' Toor' if not ok_toor else '') + ')'}"
        )
        rows.append(
            {
                "profile": prof,
                "speed_kph": v,
                "throw_distance_m": d,
                **g,
                "pass_rau": ok_rau,
                "pass_toor": ok_toor,
                "separation_s": r["separation_s"],
                "mechanism": r["ground_contact_mechanism"],
                "at_rest": r["at_rest"],
            }
        )
    errs = [abs(x["rau_kph"] - x["speed_kph"]) for x in rows]
    print(
        f"\n{n_pass}/{len(rows)} runs pass (Toor band and Rau +-5 km/h); max |Rau - v| = {max(errs):.1f} km/h; "
        f"mean (Rau - v) = {sum(x['rau_kph'] - x['speed_kph'] for x in rows) / max(len(rows), 1):+.1f} km/h; "
        f"braking from {args.brake_delay_s} s after contact; {wall:.0f} s wall on {args.workers} workers"
    )
    if args.json:
        Path(args.json).write_text(
            json.dumps(
                {"rows": rows, "brake_delay_s": args.brake_delay_s, "wall_s": wall, "overrides": extra}, indent=1
            )
        )


if __name__ == "__main__":
    main()
