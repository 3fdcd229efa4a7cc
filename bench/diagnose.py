"""`vidrecon diagnose` on the independent test bed (samples/testbed/: MuJoCo renders whose image
formation is not the equations diagnose fits) and on the old generator's cases (samples/generate.py,
listed as old_*), over many seeds.

    python bench/diagnose.py [--seeds 10] [--clean-seeds 20] [--variants NAME ...] [--workers 2]
                             [--out out/bench_diagnose] [--quick] [--no-old] [--resume] [--table-only]
                             [--markdown]

For each (variant, seed): render (cached by the render's digest), `vidrecon run` stages calibrate +
track, then diagnose; score against truth.json (samples/testbed/score.py). Prints one row per
variant, none left out:
  named right / seeds, wrong-named count (a named effect other than the expected; `unexplained`
  is counted apart), residual before/after ratio (median, min) of the expected effect's evidence,
  the same ratio of the structured residual (the white-noise floor removed: the effect's
  `residual_structured`, where it reports one; the verdict's ratio, else the raw one),
  final speed error vs truth (% median, max |.|), 95 % interval coverage of the true speed,
  the claimed effect's parameters inside their 95 % interval (where the truth has them), seconds
  per seed; and the issue-22 "Done when" verdict per variant (named right >= 90 %, never wrongly
  named, residual after <= before / 3 (structured where reported), speed within 0.3 % staged /
  1 % otherwise, coverage >= 90 %;
  clean: no claim at all; a form outside the library: `unexplained` >= 90 %, never wrongly named).
Every row is also in OUT/results.json (written after each case; rows of variants not run now are
kept; --resume keeps this run's finished (variant, seed) rows and skips them: use it only with the
same code; --table-only reprints the table from it).
Jobs run seed-major (seed 0 of every variant first), so a partial run still covers every variant.
--quick: 1 seed per test-bed variant, no old cases.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import traceback
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("MUJOCO_GL", "egl")

from samples.testbed.variants import VARIANTS  # noqa: E402

OLD_PREFIX = "old_"


def old_variants() -> dict:
    """The old generator's cases (samples/effect_cases.py) as bench variants: {name: (args, effect, kind)}."""
    from samples.effect_cases import EFFECT_CASES, clean_case, variants

    out = {}
    extra = {k: v for k, v in variants().items() if "_seed" not in k}  # crf 28, lens_auto (seeds are --seeds)
    for name, spec in {**EFFECT_CASES, **extra}.items():
        kind = "cctv" if spec["args"][0] == "cctv" else "staged"
        out[OLD_PREFIX + name] = (spec["args"], spec["effect"], kind)
    for kind in ("staged", "cctv"):
        c = clean_case(kind, 0)
        out[f"{OLD_PREFIX}clean_{kind}"] = (c["args"][:-2], None, kind)  # --seed is added per job
    return out


def _quiet_fds(log_path: Path):
    """Send this process's stdout/stderr (incl. tqdm bars, native libraries) to log_path."""
    fh = open(log_path, "ab")
    sys.stdout.flush()
    sys.stderr.flush()
    os.dup2(fh.fileno(), 1)
    os.dup2(fh.fileno(), 2)
    return fh


def run_job(name: str, seed: int, root: str) -> dict:
    """Render (or reuse), calibrate + track, diagnose and score one (variant, seed). Never raises:
    a failure is a row with `error`."""
    from samples.testbed.score import score

    t0 = time.time()
    d = Path(root) / name / f"seed{seed}"
    d.mkdir(parents=True, exist_ok=True)
    fh = _quiet_fds(d / "bench.log")
    row = {"variant": name, "seed": seed}
    try:
        from vidrecon.diagnose import main as diagnose
        from vidrecon.pipeline import run

        if name.startswith(OLD_PREFIX):
            from samples.effect_cases import render

            args, effect, kind = old_variants()[name]
            render(list(args) + ["--seed", str(seed)], d)
            digest = " ".join(args) + f" --seed {seed}"
        else:
            from samples.testbed.generate import generate, variant_digest

            digest = variant_digest(name, seed)
            tp = d / "truth.json"
            if not (tp.exists() and (d / "video.mp4").exists() and json.loads(tp.read_text()).get("digest") == digest):
                generate(name, seed, d)
            effect, kind = VARIANTS[name].effect, VARIANTS[name].kind
        t_render = time.time() - t0
        out = d / "out"
        run(d / "case.json", out, stages=("calibrate", "track"), quiet=True)
        diag = json.loads(Path(diagnose(None, d / "case.json", out)).read_text())
        row.update(score(d, diag, expected=effect, variant=name, seed=seed, kind=kind))
        row.update(digest=digest, render_s=round(t_render, 1), summary=diag.get("summary"))
    except Exception as e:  # the bench reports it in the table
        row.update(error=f"{type(e).__name__}: {e}", traceback=traceback.format_exc()[-4000:])
    row["seconds"] = round(time.time() - t0, 1)
    fh.close()
    return row


def _median(xs):
    xs = sorted(xs)
    n = len(xs)
    return None if not n else (xs[n // 2] if n % 2 else 0.5 * (xs[n // 2 - 1] + xs[n // 2]))


def summarize(rows: list, name: str, effect, kind: str) -> dict:
    ok = [r for r in rows if "error" not in r]
    n = len(rows)
    right = sum(r["named_right"] for r in ok)
    wrong = sum(r["wrong_named"] for r in ok)
    unexpl = sum("unexplained" in r["named"] for r in ok)
    ratios = [r["residual"]["ratio"] for r in ok if r.get("residual") and effect is not None and r["named_right"]]
    # the verdict's ratio: the structured one (white-noise floor removed) where the effect reports it, else the raw
    ratios_v = [r["residual"].get("ratio_structured", r["residual"]["ratio"]) for r in ok
                if r.get("residual") and effect is not None and r["named_right"]]
    n_struct = sum("ratio_structured" in r["residual"] for r in ok
                   if r.get("residual") and effect is not None and r["named_right"])
    errs = [r["speed_error_pct"] for r in ok if r.get("speed_error_pct") is not None]
    cov = sum(r["covered"] for r in ok)
    with_p = [r for r in ok if any("inside" in v for v in (r.get("params") or {}).values())]
    p_in = sum(all(v["inside"] for v in r["params"].values() if "inside" in v) for r in with_p)
    sp_ok = sum(r["speed_ok"] for r in ok)
    s = {"variant": name, "effect": effect, "kind": kind, "seeds": n, "errors": n - len(ok), "named_right": right,
         "wrong_named": wrong, "unexplained": unexpl, "ratio_median": _median(ratios),
         "ratio_min": min(ratios) if ratios else None, "ratio_verdict_median": _median(ratios_v),
         "ratio_verdict_min": min(ratios_v) if ratios_v else None, "ratio_structured_n": n_struct,
         "speed_err_median_pct": _median(errs),
         "speed_err_max_abs_pct": max((abs(e) for e in errs), default=None), "speed_ok": sp_ok, "covered": cov,
         "params_checked": len(with_p), "params_inside": p_in,
         "seconds_mean": sum(r["seconds"] for r in rows) / max(n, 1)}
    if effect is None:
        s["done"] = bool(n and right == n and not s["errors"])
    elif effect == "unexplained":  # reported, never absorbed: no residual cut, no corrected speed expected
        s["done"] = bool(n and right >= 0.9 * n and wrong == 0)
    else:
        s["done"] = bool(n and right >= 0.9 * n and wrong == 0 and len(ratios_v) == right and ratios_v
                         and min(ratios_v) >= 3 and sp_ok == n and cov >= 0.9 * n)
    return s


def _f(x, fmt):
    """format(x, fmt), or "-" padded to fmt's width when x is None."""
    if x is not None:
        return format(x, fmt)
    width = "".join(c for c in fmt.split(".")[0] if c.isdigit())
    return "-".rjust(int(width) if width else 1)


def _struct(s, which):
    """The structured ratio's median / min of a summary, or None when no seed's effect reports one."""
    return s.get(f"ratio_verdict_{which}") if s.get("ratio_structured_n") else None


def _frac(s):
    return f"{s['params_inside']}/{s['params_checked']}" if s["params_checked"] else ""


def print_table(summaries: list, file=sys.stdout):
    hdr = (f"{'variant':27s} {'kind':6s} {'expected':16s} {'seeds':>5s} {'right':>5s} {'wrong':>5s} {'unexp':>5s} "
           f"{'ratio med':>9s} {'ratio min':>9s} {'struct med':>10s} {'struct min':>10s} "
           f"{'v err med%':>10s} {'|v err| max%':>12s} {'v ok':>5s} "
           f"{'cover':>5s} {'par in':>6s} {'s/seed':>6s}  done")
    print(hdr, file=file)
    print("-" * len(hdr), file=file)
    for s in summaries:
        print(f"{s['variant']:27s} {s['kind']:6s} {str(s['effect']):16s} {s['seeds']:5d} {s['named_right']:5d} "
              f"{s['wrong_named']:5d} {s['unexplained']:5d} {_f(s['ratio_median'], '9.1f')} "
              f"{_f(s['ratio_min'], '9.1f')} {_f(_struct(s, 'median'), '10.1f')} {_f(_struct(s, 'min'), '10.1f')} "
              f"{_f(s['speed_err_median_pct'], '+10.3f')} "
              f"{_f(s['speed_err_max_abs_pct'], '12.3f')} {s['speed_ok']:5d} {s['covered']:5d} "
              f"{_frac(s) or '-':>6s} "
              f"{s['seconds_mean']:6.0f}  {'yes' if s['done'] else 'NO'}"
              + (f"  ({s['errors']} errors)" if s["errors"] else ""), file=file)


def print_markdown(summaries: list, file=sys.stdout):
    """The table as Markdown (for docs/diagnose.md)."""
    print("| variant | kind | expected | seeds | named right | wrong | unexplained | residual ratio median (min) | "
          "structured ratio median (min) | speed error median % (max abs) | within limit | 95 % covers | "
          "params in 95 % | s/seed | done |", file=file)
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|", file=file)
    for s in summaries:
        print(f"| `{s['variant']}` | {s['kind']} | {s['effect'] or '—'} | {s['seeds']} | {s['named_right']} | "
              f"{s['wrong_named']} | {s['unexplained']} | "
              f"{_f(s['ratio_median'], '.1f')} ({_f(s['ratio_min'], '.1f')}) | "
              f"{_f(_struct(s, 'median'), '.1f')} ({_f(_struct(s, 'min'), '.1f')}) | "
              f"{_f(s['speed_err_median_pct'], '+.3f')} ({_f(s['speed_err_max_abs_pct'], '.3f')}) | {s['speed_ok']} | "
              f"{s['covered']} | {_frac(s) or '—'} | "
              f"{s['seconds_mean']:.0f} | {'yes' if s['done'] else 'no'} |", file=file)


def all_variants(include_old=True) -> dict:
    """{name: (effect, kind)} of every bench variant, test bed first."""
    out = {n: (v.effect, v.kind) for n, v in VARIANTS.items()}
    if include_old:
        out.update({n: (e, k) for n, (_, e, k) in old_variants().items()})
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default=str(ROOT / "out" / "bench_diagnose"))
    p.add_argument("--seeds", type=int, default=10, help="seeds per variant (default 10)")
    p.add_argument("--clean-seeds", type=int, default=20, help="seeds per clean variant (default 20)")
    p.add_argument("--variants", nargs="*", help="only these variants (default all)")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--quick", action="store_true", help="1 seed per test-bed variant, no old cases")
    p.add_argument("--no-old", action="store_true", help="leave out the old generator's cases")
    p.add_argument("--resume", action="store_true", help="keep rows of OUT/results.json with the same digest")
    p.add_argument("--table-only", action="store_true", help="print the table of OUT/results.json and exit")
    p.add_argument("--markdown", action="store_true", help="also print the table as Markdown")
    a = p.parse_args(argv)
    root = Path(a.out)
    root.mkdir(parents=True, exist_ok=True)
    res_path = root / "results.json"
    variants = all_variants(include_old=not (a.quick or a.no_old))
    if a.variants:
        unknown = [v for v in a.variants if v not in all_variants()]
        if unknown:
            p.error(f"unknown variants {unknown}; known: {', '.join(all_variants())}")
        variants = {k: v for k, v in all_variants().items() if k in a.variants}
    seeds, clean_seeds = (1, 1) if a.quick else (a.seeds, a.clean_seeds)
    if a.table_only:
        rows = json.loads(res_path.read_text())["rows"]
    else:
        done, others = {}, []
        if res_path.exists():  # rows of variants not run now are kept in results.json
            prev = json.loads(res_path.read_text())["rows"]
            others = [r for r in prev if r["variant"] not in variants]
            if a.resume:
                done = {(r["variant"], r["seed"]): r for r in prev if "error" not in r and r["variant"] in variants}
        jobs = [(n, s) for s in range(max(seeds, clean_seeds)) for n, (eff, _) in variants.items()
                if s < (clean_seeds if eff is None else seeds)]
        rows = [done[j] for j in jobs if j in done]
        todo = [j for j in jobs if j not in done]
        print(f"{len(jobs)} cases ({len(rows)} kept from {res_path}), {len(todo)} to run on {a.workers} workers",
              flush=True)
        t0 = time.time()
        import multiprocessing as mp

        with ProcessPoolExecutor(max_workers=a.workers, mp_context=mp.get_context("spawn")) as ex:
            futs = {ex.submit(run_job, n, s, str(root)): (n, s) for n, s in todo}
            for k, f in enumerate(as_completed(futs)):
                r = f.result()
                rows.append(r)
                tag = r.get("error") or (f"named {r['named'] or '-'}  speed {_f(r.get('speed_error_pct'), '+.3f')} %"
                                         f"  {'covered' if r['covered'] else 'NOT covered'}")
                print(f"[{k + 1}/{len(todo)} {time.time() - t0:6.0f} s] {r['variant']} seed {r['seed']}: {tag}",
                      flush=True)
                _write_results(res_path, rows + others)
        _write_results(res_path, rows + others)
    by = {}
    for r in rows:
        by.setdefault(r["variant"], []).append(r)
    summaries = [summarize(by.get(n, []), n, eff, kind) for n, (eff, kind) in variants.items()]
    print()
    print_table(summaries)
    if a.markdown:
        print()
        print_markdown(summaries)
    missing = [s["variant"] for s in summaries if not s["seeds"]]
    if missing:
        print(f"\nno results for: {', '.join(missing)}")
    print(f"\nrows: {res_path}")
    return 0


def _write_results(path: Path, rows):
    from vidrecon.outputs import write_json_atomic

    by = {}
    for r in rows:
        by.setdefault(r["variant"], []).append(r)
    known = all_variants()
    write_json_atomic(path, {"rows": sorted(rows, key=lambda r: (r["variant"], r["seed"])),
                             "summary": [summarize(by[n], n, *known.get(n, (None, "?"))) for n in known if n in by]})


if __name__ == "__main__":
    raise SystemExit(main())
