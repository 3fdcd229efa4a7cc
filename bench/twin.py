"""Twin experiment for the simulation level of `diagnose`: a pedestrian whose head moves as a MuJoCo
run with a non-default parameter says is rendered; the tool, simulating with the scenario's default,
sees a forehead residual, fits the parameter with a bounded optimiser over a few simulations, and
must recover it within its interval with the forehead RMSE down >= 3x.

    python bench/twin.py [--out out/twin] [--param pedestrian.velocity_mps[0]] [--value 1.2]
                         [--lo -2.5] [--hi 2.5] [--declared 0]

The clips and steps are samples/effect_cases.twin_case; the fit is
vidrecon.effects.sim_parameters.fit_parameter (what `diagnose` runs with simulation_parameters set).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from samples.effect_cases import TWIN, twin_case  # noqa: E402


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
    a = p.parse_args(argv)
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
