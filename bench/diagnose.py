"""Closing the loop, measured: `vidrecon diagnose` on every rendered undeclared-effect case and on
clean controls over many seeds (false alarms).

    python bench/diagnose.py [--out out/bench_diagnose] [--seeds 10] [--only NAME ...]

Renders are cached in OUT (an existing render with the same generator arguments is reused).
Prints, per case: the effect named, its parameters vs the truth (inside the 95 % interval?), the
residual before -> after in the effect's level unit, and the final speed error; then the number
of clean cases (staged and CCTV, seeds 0..N-1) with any effect claimed.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from samples.effect_cases import EFFECT_CASES, check, clean_case, render, variants  # noqa: E402


def run_case(name, spec, root):
    from vidrecon.diagnose import main as diagnose
    from vidrecon.pipeline import run

    d = render(spec["args"], root / name)
    out = d / "out"
    if not (out / "tracks.csv").exists():
        run(d / "case.json", out, stages=("calibrate", "track"), quiet=True)
    diag = json.loads(Path(diagnose(None, d / "case.json", out)).read_text())
    return check(name, d, diag), diag


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default=str(ROOT / "out" / "bench_diagnose"))
    p.add_argument("--seeds", type=int, default=10)
    p.add_argument("--only", nargs="*")
    p.add_argument("--variants", action="store_true",
                   help="also other seeds, crf 28 and a lens the case does not state")
    a = p.parse_args(argv)
    root = Path(a.out)
    root.mkdir(parents=True, exist_ok=True)
    cases = dict(EFFECT_CASES)
    if a.variants:
        cases.update(variants())
    for kind in ("staged", "cctv"):
        for s in range(a.seeds):
            cases[f"clean_{kind}_{s}"] = clean_case(kind, s)
    if a.only:
        cases = {k: v for k, v in cases.items() if k in a.only}
    results = []
    for name, spec in cases.items():
        t0 = time.time()
        r, _ = run_case(name, spec, root)
        r["seconds"] = round(time.time() - t0, 1)
        results.append(r)
        if spec["effect"] is None:
            print(
                f"{name:18s} named {r['named'] or '-'}  speed {r['speed_final_mps']:.4f} vs {r['speed_true_mps']:.4f} "
                f"({r['speed_error_pct']:+.3f} %)  {'OK' if r['named_ok'] else 'FALSE ALARM'}",
                flush=True,
            )
            continue
        pr = "; ".join(
            f"{k} {v['value']:.5g} [{v['ci95'][0]:.5g}, {v['ci95'][1]:.5g}] truth {v['truth']:.5g}"
            if isinstance(v, dict) and "ci95" in v
            else f"{k} {v}"
            for k, v in r.get("params", {}).items()
        )
        res = r.get("residual", {})
        print(
            f"{name:18s} expected {r['expected']:16s} named {r['named']}  params: {pr} "
            f"({'in' if r.get('params_ok') else 'OUT'})\n"
            f"{'':18s} residual {res.get('quantity')} {res.get('before', float('nan')):.4g} -> "
            f"{res.get('after', float('nan')):.4g} "
            f"(x{res.get('ratio', float('nan')):.1f})  speed declared {r['speed_declared_mps']:.4f} -> final "
            f"{r['speed_final_mps']:.4f} vs truth {r['speed_true_mps']:.4f} ({r['speed_error_pct']:+.3f} %, "
            f"limit {r['speed_tolerance_pct']} %)  "
            f"{'PASS' if all(r.get(k) for k in ('named_ok', 'params_ok', 'ratio_ok', 'speed_ok')) else 'FAIL'}",
            flush=True,
        )
    clean = [r for r in results if r["expected"] is None]
    if clean:
        fa = [r["case"] for r in clean if not r["named_ok"]]
        print(f"\nclean controls: {len(clean)} cases, false alarms {len(fa)} {fa}")
    (root / "summary.json").write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
