"""Twin experiment for the simulation level of `diagnose`: a pedestrian whose head moves as a MuJoCo
run with a non-default parameter says is rendered; the tool, simulating with the scenario's default,
sees a forehead residual, fits the parameter with a bounded optimiser over a few simulations, and
must recover it within its interval with the forehead RMSE down >= 3x.

    python bench/twin.py [--out out/twin] [--param pedestrian.velocity_mps[0]] [--value 1.2]
                         [--lo -2.5] [--hi 2.5] [--declared 0]

The clips and steps are samples/effect_cases.twin_case; the fit is
vidrecon.effects.sim_parameters.fit_parameter (what `diagnose` runs with simulation_parameters set).

    python bench/twin.py --attribution [--n 10] [--outside 3] [--seed 0] [--only 0,3] [--workers 2]
                         [--scenario ...test05.toml]

Twin experiments of the attribution (vidrecon/simulate/attribution.py), on the simulated forehead
series directly (NOT rendered into a clip: a render + track per twin costs minutes on this machine):
each twin draws one or two priors (vidrecon/defaults/sim_priors.toml) at random (seeded), uniform
within their ranges, simulates the scenario with them, and hands the tool the events (sigma 5 ms)
and the forehead X, Z every 50 ms to 1.0 s (sigma 10 mm) as [measured]; the tool searches every
prior (no candidate list) and must name the changed inputs with intervals covering the truth and
the forehead RMSE down >= 3x. The `--outside` twins change an input the search does not have:
joint damping x4 (the search leaves that prior out), joint friction x3 and a contact damping of
300 N s/m added to every contact (no prior at all; calib/contacts/default.toml sets none, so a
scale on it would be inert): nothing may be claimed. One twin at a time (each attribution on
--workers); every row is printed and out/twin/twins_attribution.json rewritten as it finishes.

Score. Strict (as issue 23 states it): "named" = every changed input is claimed, "covered" = every
changed input's claimed interval holds its true value. Identifiability-aware (printed beside it):
the attribution may instead report a changed input `not_identifiable` — from its own Jacobian
(whole prior range < 1.96 sigma at the baseline and at the fit), never from the twin's truth —
with its prior as the interval; such an input counts as named and covered, but only if no input
that did not change is claimed away from its declared value (claimed interval excluding it): a
wrong name still fails. Both counts are printed; the issue's targets are read on the strict one
unless stated.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from samples.effect_cases import TWIN, twin_case  # noqa: E402


SHORT = {"sim.duration_after_contact_s": 1.2, "sim.stop_at_rest": False}
EV_SIGMA_S = 0.005
FH_SIGMA_M = 0.010
FH_T = [round(0.05 * i, 3) for i in range(21)]
# priors a twin never draws (they stay candidates of the search): joint_damping is the first outside
# cause's; joint_stiffness was added after the seed-0 twin set was first measured, and drawing from it
# would change every draw (kept out so the rows stay comparable)
NOT_DRAWN = ("joint_damping", "joint_stiffness")
# causes outside the candidate set: (override key, value, the prior the search must leave out or None)
OUTSIDE = [("pedestrian.joint_damping_scale", 4.0, "joint_damping"),
           ("pedestrian.joint_friction_scale", 3.0, None),
           ("contact.damping_add_Nspm", 300.0, None)]


def draw_twins(pri_all: dict, n: int, outside: int, seed: int) -> list[dict]:
    """n twins with one or two priors (not NOT_DRAWN) drawn uniform within their ranges (seeded), then `outside`
    twins with a cause outside the candidates (OUTSIDE, cycled)."""
    import numpy as np

    rng = np.random.default_rng(seed)
    names = [nm for nm in pri_all if nm not in NOT_DRAWN]
    twins = []
    for _ in range(n):
        k = 1 + int(rng.integers(0, 2))
        chosen = [str(c) for c in rng.choice(names, size=k, replace=False)]
        truth = {nm: float(rng.uniform(pri_all[nm]["low"], pri_all[nm]["high"])) for nm in chosen}
        twins.append({"truth": truth, "set": {pri_all[nm]["key"]: v for nm, v in truth.items()}, "outside": False,
                      "exclude": None})
    for i in range(outside):
        key, v, excl = OUTSIDE[i % len(OUTSIDE)]
        twins.append({"truth": {key: v}, "set": {key: v}, "outside": True, "exclude": excl})
    return twins


def attribution_twins(a) -> int:
    import numpy as np

    from vidrecon.simulate import attribution as at, measured as ms
    from vidrecon.sweep import run_many

    raw, _, pri_all, x0_all = at.load_case_priors(a.scenario)
    twins = draw_twins(pri_all, a.n, a.outside, a.seed)
    only = [int(x) for x in a.only.split(",")] if a.only else list(range(len(twins)))
    base = {"scenario": str(Path(a.scenario).resolve()), **SHORT}
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    jpath = out / "twins_attribution.json"
    rows = json.loads(jpath.read_text()) if a.only and jpath.exists() else []
    rows = [r for r in rows if r.get("index") not in only]
    print(f"{len(only)} twins of {a.scenario} (seed {a.seed}); {len(pri_all)} priors searched", flush=True)
    for i in only:
        tw = twins[i]
        t0 = time.perf_counter()
        (sc_, err), = run_many(at.RUNNER, [({**base, **tw["set"], "_forehead_t_s": FH_T}, 0)], 1, None, False)[0]
        if err:
            rows.append({"index": i, **tw, "error": err})
            print(f"twin {i}: the truth run failed: {err}", flush=True)
            continue
        m = {"events": {}, "forehead": {"t_s": FH_T, "x_m": [sc_[f"forehead_x_m@{t:g}"] for t in FH_T],
                                        "z_m": [sc_[f"forehead_z_m@{t:g}"] for t in FH_T], "sigma_m": FH_SIGMA_M}}
        for e in ms.EVENTS:
            v = sc_.get(ms.SIM_KEY.get(e, e))
            m["events"][e] = {"absent": True} if v is None else {"value": v, "sigma": EV_SIGMA_S}
        items = ms.measured_items(ms.validate_measured(m))
        cands = [nm for nm in pri_all if nm != tw["exclude"]] if tw["exclude"] else None
        d = at.attribute(at.RUNNER, base, items, pri_all, x0_all, cands, a.workers, None, False)
        claim = {c["input"]: c for c in d.get("claim") or []}
        fh = [j for j, it in enumerate(items) if it["name"].startswith("forehead_")]
        q = d["quantities"]
        rms_b = float(np.sqrt(np.mean([(q[j]["residual_sigma_before"] * FH_SIGMA_M) ** 2 for j in fh])))
        rms_a = (float(np.sqrt(np.mean([(q[j]["residual_sigma_after"] * FH_SIGMA_M) ** 2 for j in fh])))
                 if "residual_sigma_after" in q[fh[0]] else None)
        named = set(tw["truth"]) <= set(claim) if not tw["outside"] else not claim
        covered = (all(nm in claim and claim[nm]["ci95"][0] <= v <= claim[nm]["ci95"][1]
                       for nm, v in tw["truth"].items()) if not tw["outside"] else None)
        ni = {x["input"]: x for x in d.get("not_identifiable") or []}
        wrong = [nm for nm, c in claim.items() if nm not in tw["truth"] and c["excludes_declared"]]
        named_ni = (all(nm in claim or nm in ni for nm in tw["truth"]) and not wrong) if not tw["outside"] else named
        covered_ni = (named_ni and all((nm in claim and claim[nm]["ci95"][0] <= v <= claim[nm]["ci95"][1])
                                       or (nm not in claim and nm in ni) for nm, v in tw["truth"].items())
                      if not tw["outside"] else None)
        wall = time.perf_counter() - t0
        row = {"index": i, **tw, "status": d["status"],
               "claim": {k: [c["fitted"], c["ci95"]] for k, c in claim.items()},
               "fitted": {c["input"]: [c["fitted"], c["ci95"]] for c in d.get("fitted") or []},
               "named": named, "covered": covered, "named_or_not_identifiable": named_ni,
               "covered_or_not_identifiable": covered_ni, "not_identifiable": sorted(ni), "wrong_names": wrong,
               "forehead_rmse_m_before": rms_b, "forehead_rmse_m_after": rms_a,
               "simulations": d["simulations"], "wall_s": round(wall, 1),
               "chi2": [d["chi2_before"], d.get("chi2_after")], "cost": d["cost"],
               "residual_structure_z": (d.get("residual_structure") or {}).get("z"),
               "models": (d.get("models") or [])[:6], "effect_sigma_per_range": d.get("effect_sigma_per_range"),
               "weak_recheck": d.get("weak_recheck"),
               "left_alone": {k: v for k, v in (d.get("left_alone") or {}).items() if k in tw["truth"]}}
        rows.append(row)
        rows.sort(key=lambda r: r["index"])
        jpath.write_text(json.dumps(rows, indent=1))
        tr = ", ".join(f"{k}={v:.4g}" for k, v in tw["truth"].items())
        cl = ", ".join(f"{k}={c[0]:.4g} [{c[1][0]:.4g}, {c[1][1]:.4g}]" for k, c in row["fitted"].items()) or "-"
        ratio = "" if rms_a is None else f" (x{rms_b / max(rms_a, 1e-12):.0f})"
        what = "claimed" if claim else "fitted, not claimed" if d.get("fitted") else "fitted"
        print(f"{'outside' if tw['outside'] else 'twin   '} {i:2d} truth {tr}: {d['status']} (chi2 "
              f"{d['chi2_before']:.4g} -> {d.get('chi2_after')}"
              + (f", lag-1 z {row['residual_structure_z']:.3g}" if row["residual_structure_z"] is not None else "")
              + f"); {what} {cl}; named {named}, "
              f"covered {covered}" + (f" (not identifiable: {', '.join(sorted(ni))}; counted: named {named_ni}, "
                                      f"covered {covered_ni})" if ni and not tw["outside"] else "")
              + f"; forehead RMSE {1000 * rms_b:.1f} -> "
              f"{'-' if rms_a is None else f'{1000 * rms_a:.1f}'} mm{ratio}; {d['simulations']} simulations, "
              f"{wall:.0f} s wall", flush=True)
    ins = [r for r in rows if not r["outside"] and "error" not in r]
    outs = [r for r in rows if r["outside"] and "error" not in r]
    ratio_ok = [r for r in ins if r["forehead_rmse_m_after"] is not None
                and r["forehead_rmse_m_after"] <= r["forehead_rmse_m_before"] / 3]
    print(f"{len(ins)} twins: named {sum(r['named'] for r in ins)}, intervals cover the truth "
          f"{sum(bool(r['covered']) for r in ins)} (strict; counting an input the tool reports not identifiable, "
          f"with its prior as interval: named {sum(bool(r.get('named_or_not_identifiable')) for r in ins)}, "
          f"covered {sum(bool(r.get('covered_or_not_identifiable')) for r in ins)}), forehead RMSE after <= "
          f"before/3 in {len(ratio_ok)}; {len(outs)} with a cause outside the set: nothing claimed in "
          f"{sum(r['named'] for r in outs)}")
    return 0


def main(argv=None):
    from vidrecon.effects.sim_parameters import fit_parameter
    from vidrecon.pipeline import run

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default=str(ROOT / "out" / "twin"))
    p.add_argument("--param", default=TWIN["key"])
    p.add_argument("--value", type=float, default=TWIN["value"])
    p.add_argument("--lo", type=float, default=TWIN["lo"])
    p.add_argument("--hi", type=float, default=TWIN["hi"])
    p.add_argument("--declared", type=float, default=TWIN["declared"])
    p.add_argument("--attribution", action="store_true", help="twin experiments of the attribution (see above)")
    p.add_argument("--n", type=int, default=10)
    p.add_argument("--outside", type=int, default=3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--only", help="--attribution: run only these twin indices (comma-separated; 0-based, the "
                                  "outside twins after the --n random ones), merging into the JSON")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--scenario", default=str(ROOT / "pipelines/scenarios/shang2020_test05.toml"))
    a = p.parse_args(argv)
    if a.attribution:
        return attribution_twins(a)
    tw = twin_case(Path(a.out), a.param, a.value, quiet=False)
    if not (tw / "out" / "motion.json").exists():
        run(tw / "case.json", tw / "out", stages=("motion",), quiet=False)
    r = fit_parameter(tw / "case.json", tw / "out", a.param, (a.lo, a.hi), a.declared)
    lo, hi = r["ci95"]
    inside = lo is not None and lo <= a.value <= hi
    ratio = r["forehead_rms_mm_before"] / max(r["forehead_rms_mm_after"], 1e-9)
    print(
        f"{r['parameter']}: fitted {r['value']:.4g} [{lo}, {hi}] vs truth {a.value} "
        f"({'inside' if inside else 'OUTSIDE'});"
        f" forehead RMSE {r['forehead_rms_mm_before']:.2f} -> {r['forehead_rms_mm_after']:.2f} mm (x{ratio:.1f}) over "
        f"{r['simulations']} simulations"
    )
    (Path(a.out) / "twin.json").write_text(
        json.dumps({**r, "truth": a.value, "inside": inside, "ratio": ratio}, indent=1)
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
