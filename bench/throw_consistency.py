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
The seed 004 forward-projection Monte Carlo band (eq. 29, 2e4 samples) is printed as context for
high-fronted vehicles (it is not a pass criterion).
Pass (issue 16): the true speed lies inside the Toor-Araszewski band and within +-5 km/h of Rau.

Default braking: from the first contact (--brake-delay-s 0). Argument: the real-accident regressions
were built from accidents whose impact speed was known independently, mostly from tyre marks of
emergency braking (seed 003 case 1: "skid marks of emergency braking allow us to have a good
estimation of the vehicle impact speed"; seed 004 §1: speeds traditionally from tyre brake marks,
"losing applicability as ABS braking systems become more common", and separation "occurs mainly
owing to a combination of vehicle braking and the pedestrian's vertical and lateral motion"). A
car leaving skid marks into the impact brakes at (or before) the first contact, not 0.2 s after.
The Shang 2020 staged tests (braking 0.2 s after, seed 000) are a different, driverless situation.

Each run's throw is split into carry (on / pushed by the vehicle until the last vehicle contact
before landing), flight and ground phases (sim.json "throw_phases"), with the CG projection speed
ratio (max CG speed before separation / vehicle speed at contact; "rnow": / vehicle speed at that
moment), the CG height and vertical
speed at separation, and Wood's slide/roll/bounce distance for the landing state (seed 004 eqs.
27-28, mu = 0.561) to compare with the simulated ground phase.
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


def regressions(d_m: float, mc_fits: dict, fw_fits: dict, mv=1200.0, mp=75.0) -> dict:
    from vidrecon.throw import handcalc as hc
    from vidrecon.throw import montecarlo as mc

    out = {"rau_kph": hc.rau_v0_kmh(d_m), "toor_kph": hc.toor_araszewski_v0_kmh(d_m)}
    out["simms_lo_kph"] = hc.simms_v0_mps(d_m, mv, mp, 3.2, 0.47, 1.6) * 3.6 if d_m > 1.6 else None
    out["simms_hi_kph"] = hc.simms_v0_mps(d_m, mv, mp, 3.7, 0.47, 1.2) * 3.6 if d_m > 1.6 else None
    for k in ("lower", "mean", "upper"):
        out[f"wrap_mc_{k}_kph"] = float(mc.predict("wrap", mc_fits[k], d_m)) * 3.6 if d_m > mc_fits[k]["S0"] else None
        out[f"forward_mc_{k}_kph"] = float(mc.predict("forward", fw_fits[k], d_m)) * 3.6
    return out


PHASE_KEYS = ("carry_m", "flight_m", "ground_m", "projection_speed_ratio", "projection_speed_ratio_to_vehicle_then",
              "cg_height_at_separation_m",
              "cg_speed_z_at_separation_mps", "ground_m_wood_slide")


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
    fw_res, _, _ = mcm.run("forward", 20_000, 0, conf)
    extra = parse_set_args(args.set)
    print(
        f"conditions: 50th male 1.75 m 75 kg walking, struck on the left; braking {6.9:.1f} m/s^2 from "
        f"{args.brake_delay_s:g} s after the first contact"
        + (" (default: braking cars, see the docstring)" if args.brake_delay_s == 0 else " (NOT the default)")
        + f"; overrides {extra or 'none'}"
    )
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
        f"{'FP lo-mean-hi':>15s} {'sep_s':>6s} {'ratio':>5s} {'rnow':>5s} {'z_sep':>5s} {'vz_sep':>6s} "
        f"{'carry':>5s} {'fly':>5s} {'grnd':>5s} {'Wood':>5s} {'mech':>14s} pass"
    )
    for r in res:
        if r.get("error"):
            print(r["scenario"], r["speed_kph"], "ERROR", r["error"], file=sys.stderr)
            continue
        prof = Path(r["scenario"]).stem
        v = float(r["speed_kph"])
        d = float(r["throw_distance_m"])
        g = regressions(d, mc_res["fits"], fw_res["fits"])
        ph = {k: (float(r[k]) if r.get(k) not in (None, "") else None) for k in PHASE_KEYS}
        ok_rau = abs(g["rau_kph"] - v) <= 5.0
        ok_toor = abs(g["toor_kph"] - v) <= 7.7
        ok = ok_rau and ok_toor
        n_pass += ok
        f = lambda x: "  -  " if x is None else f"{x:5.1f}"  # noqa: E731
        p = lambda x, w, n: "-".rjust(w) if x is None else f"{x:{w}.{n}f}"  # noqa: E731
        print(
            f"{prof:18s} {v:4.0f} {d:6.2f} {g['rau_kph']:5.1f} {g['toor_kph']:5.1f} "
            f"{f(g['simms_lo_kph'])}-{f(g['simms_hi_kph'])} "
            f"{f(g['wrap_mc_lower_kph'])}-{f(g['wrap_mc_mean_kph'])}-{f(g['wrap_mc_upper_kph'])} "
            f"{f(g['forward_mc_lower_kph'])}-{f(g['forward_mc_mean_kph'])}-{f(g['forward_mc_upper_kph'])} "
            f"{float(r['separation_s'] or 'nan'):6.3f} {p(ph['projection_speed_ratio'], 5, 2)} "
            f"{p(ph['projection_speed_ratio_to_vehicle_then'], 5, 2)} "
            f"{p(ph['cg_height_at_separation_m'], 5, 2)} {p(ph['cg_speed_z_at_separation_mps'], 6, 1)} "
            f"{p(ph['carry_m'], 5, 1)} {p(ph['flight_m'], 5, 1)} {p(ph['ground_m'], 5, 1)} "
            f"{p(ph['ground_m_wood_slide'], 5, 1)} {r['ground_contact_mechanism'] or '-':>14s} "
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
                **ph,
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
