"""Sensitivity of the reconstruction's events and injury values to its inputs.

    vidrecon simulate SCENARIO.toml --sensitivity --out DIR [--sens-method oat|sobol|both]
        [--sens-config FILE.toml] [--sens-n N] [--workers N | --ray-address ADDR] [--set KEY=VALUE ...]

Inputs and ranges: vidrecon/defaults/sensitivity.toml (replace with --sens-config). Two analyses:
  one-at-a-time (OAT)  baseline + each input at its low and high value (2k + 1 runs); per output
                       the swing |y(high) - y(low)| ranks the inputs (tornado plot);
  variance-based       Sobol indices (SALib: Saltelli sampling, inputs uniform on their ranges,
                       n (2k + 2) runs): S1 = share of the output variance explained by the input
                       alone, ST = including all its interactions; 95 % bootstrap intervals.
Runs execute through vidrecon.sweep.run_many (process pool or Ray). Writes DIR/sensitivity.json,
DIR/sensitivity.md (tables) and DIR/tornado.png. Deterministic for a given seed.
"""

from __future__ import annotations

import copy
import math
import tomllib
from pathlib import Path

import numpy as np

from vidrecon.errors import VidreconError
from vidrecon.outputs import atomic_path, provenance, write_bytes_atomic, write_json_atomic
from vidrecon.simulate import scenario as sc
from vidrecon.sweep import run_many

DEFAULTS = Path(__file__).resolve().parents[1] / "defaults" / "sensitivity.toml"
SIM_RUNNER = "vidrecon.simulate.sweeps:sweep_runner"


def load_config(path=None) -> dict:
    p = Path(path) if path else DEFAULTS
    if not p.is_file():
        raise VidreconError(f"{p}: sensitivity config not found")
    try:
        d = tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as e:
        raise VidreconError(f"{p}: not valid TOML: {e}") from None
    for k in ("inputs", "outputs"):
        if k not in d:
            raise VidreconError(f"{p}: '{k}' missing")
    for name, spec in d["inputs"].items():
        forms = [f for f in ("low", "rel", "add") if f in spec]
        if "key" not in spec or len(forms) != 1 or (forms == ["low"] and "high" not in spec):
            raise VidreconError(
                f"{p}: inputs.{name}: needs key and exactly one of low/high, rel = [lo, hi], add = [lo, hi]"
            )
    d["_path"] = str(p)
    return d


def scenario_value(scn: dict, key: str):
    """The value at a dotted key ("vehicle.speed_mps") of a scenario dict; None when absent."""
    node = scn
    for part in key.split("."):
        if not isinstance(node, dict) or part not in node:
            return None
        node = node[part]
    return node


def resolve_ranges(cfg: dict, base_scenario: dict | None) -> dict:
    """{name: (key, low, high, baseline)} with rel/add forms resolved against the scenario."""
    out = {}
    for name, spec in cfg["inputs"].items():
        key = spec["key"]
        base = scenario_value(base_scenario, key) if base_scenario is not None else None
        if "low" in spec:
            lo, hi = float(spec["low"]), float(spec["high"])
            b = float(base) if isinstance(base, (int, float)) else 0.5 * (lo + hi)
        elif "rel" in spec:
            if not isinstance(base, (int, float)) or base == 0:
                raise VidreconError(f"sensitivity inputs.{name}: rel range needs a non-zero scenario value for {key}")
            lo, hi, b = base * spec["rel"][0], base * spec["rel"][1], float(base)
        else:
            b = float(base) if isinstance(base, (int, float)) else 0.0
            lo, hi = b + spec["add"][0], b + spec["add"][1]
        if not lo < hi:
            raise VidreconError(f"sensitivity inputs.{name}: empty range [{lo}, {hi}]")
        out[name] = (key, float(lo), float(hi), float(b))
    return out


def _num(v):
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) else None


def oat(results_base: dict, results: dict, ranges: dict, outputs) -> dict:
    """results[(name, 'low'|'high')] -> scalars. Per output: inputs ranked by swing."""
    table = {}
    for o in outputs:
        y0 = _num(results_base.get(o))
        rows = []
        for name in ranges:
            lo, hi = _num(results[(name, "low")].get(o)), _num(results[(name, "high")].get(o))
            swing = abs(hi - lo) if lo is not None and hi is not None else None
            rows.append(
                {
                    "input": name,
                    "low": lo,
                    "high": hi,
                    "d_low": None if lo is None or y0 is None else lo - y0,
                    "d_high": None if hi is None or y0 is None else hi - y0,
                    "swing": swing,
                    "absent": [s for s, v in (("low", lo), ("high", hi)) if v is None],
                }
            )
        rows.sort(key=lambda r: -(r["swing"] if r["swing"] is not None else math.inf if r["absent"] else 0.0))
        table[o] = {"baseline": y0, "ranking": rows}
    return table


def sobol_samples(ranges: dict, n: int, seed: int) -> tuple[dict, np.ndarray]:
    # lazy import: SALib only for a Sobol analysis
    from SALib.sample import sobol as sobol_sample

    problem = {"num_vars": len(ranges), "names": list(ranges), "bounds": [[r[1], r[2]] for r in ranges.values()]}
    X = sobol_sample.sample(problem, n, calc_second_order=False, scramble=True, seed=seed)
    return problem, X


def sobol_indices(problem: dict, Y: np.ndarray, seed: int) -> dict:
    # lazy import: SALib only for a Sobol analysis
    from SALib.analyze import sobol as sobol_analyze

    r = sobol_analyze.analyze(
        problem, Y, calc_second_order=False, num_resamples=200, conf_level=0.95, seed=seed, print_to_console=False
    )
    out = {}
    for i, nm in enumerate(problem["names"]):
        out[nm] = {
            "S1": float(r["S1"][i]),
            "S1_conf": float(r["S1_conf"][i]),
            "ST": float(r["ST"][i]),
            "ST_conf": float(r["ST_conf"][i]),
        }
    return dict(sorted(out.items(), key=lambda kv: -kv[1]["ST"]))


def _params(base_params: dict, ranges: dict, values: dict) -> dict:
    p = copy.deepcopy(base_params)
    for name, v in values.items():
        p[ranges[name][0]] = float(v)
    return p


def analyse(
    runner: str,
    base_params: dict,
    ranges: dict,
    outputs,
    method: str = "oat",
    sobol_n: int = 16,
    seed: int = 0,
    workers: int | None = None,
    ray_address: str | None = None,
    progress: bool = True,
) -> dict:
    """Run the OAT and/or Sobol designs of `ranges` through `runner` (params -> scalars)."""
    if method not in ("oat", "sobol", "both"):
        raise VidreconError(f"sensitivity method '{method}': must be oat, sobol or both")
    runs, tags = [], []
    base_vals = {nm: r[3] for nm, r in ranges.items()}
    if method in ("oat", "both"):
        runs.append((_params(base_params, ranges, {}), seed))
        tags.append(("base",))
        for nm, (_, lo, hi, _) in ranges.items():
            for side, v in (("low", lo), ("high", hi)):
                runs.append((_params(base_params, ranges, {nm: v}), seed))
                tags.append(("oat", nm, side))
    problem = X = None
    if method in ("sobol", "both"):
        if sobol_n < 2 or sobol_n & (sobol_n - 1):
            raise VidreconError(f"sensitivity sobol_n: {sobol_n} must be a power of 2 >= 2")
        problem, X = sobol_samples(ranges, sobol_n, seed)
        for i, row in enumerate(X):
            runs.append((_params(base_params, ranges, dict(zip(problem["names"], row))), seed))
            tags.append(("sobol", i))
    res, engine = run_many(runner, runs, workers, ray_address, progress)
    errors = [{"run": i, "tag": list(t), "error": e} for i, (t, (_, e)) in enumerate(zip(tags, res)) if e]
    out = {
        "method": method,
        "engine": engine,
        "n_runs": len(runs),
        "errors": errors[:20],
        "n_errors": len(errors),
        "inputs": {nm: {"key": r[0], "low": r[1], "high": r[2], "baseline": r[3]} for nm, r in ranges.items()},
        "outputs": list(outputs),
        "baseline_values": base_vals,
    }
    if method in ("oat", "both"):
        base = next(r for (r, _), t in zip(res, tags) if t[0] == "base")
        by = {(t[1], t[2]): r for (r, _), t in zip(res, tags) if t[0] == "oat"}
        out["baseline"] = base
        out["oat"] = oat(base, by, ranges, outputs)
    if X is not None:
        sob = {}
        ys = [r for (r, _), t in zip(res, tags) if t[0] == "sobol"]
        for o in outputs:
            y = np.array([_num(r.get(o)) if _num(r.get(o)) is not None else np.nan for r in ys])
            miss = float(np.mean(~np.isfinite(y)))
            if miss > 0:
                sob[o] = {"not_available": f"event/value absent in {miss:.0%} of the runs"}
            elif np.ptp(y) == 0:
                sob[o] = {"not_available": "output constant over the samples"}
            else:
                sob[o] = {
                    "variance": float(np.var(y)),
                    "mean": float(np.mean(y)),
                    "indices": sobol_indices(problem, y, seed),
                }
        out["sobol"] = {
            "n": sobol_n,
            "sampling": "Saltelli (SALib sobol sampler, scrambled, first order + total)",
            "per_output": sob,
        }
    return out


def markdown(doc: dict, top: int = 5) -> str:
    lines = [f"# Sensitivity ({doc['method']}, {doc['n_runs']} runs, {doc['engine']})", ""]
    lines.append("| input | key | low | high | baseline |")
    lines.append("|---|---|---|---|---|")
    for nm, r in doc["inputs"].items():
        lines.append(f"| {nm} | `{r['key']}` | {r['low']:g} | {r['high']:g} | {r['baseline']:g} |")
    f = lambda v: "absent" if v is None else f"{v:.4g}"  # noqa: E731
    if "oat" in doc:
        lines += ["", "## One at a time: inputs ranked by swing |y(high) - y(low)|", ""]
        lines.append("| output | baseline | " + " | ".join(f"#{i + 1}" for i in range(top)) + " |")
        lines.append("|---|---|" + "---|" * top)
        for o, t in doc["oat"].items():
            cells = [
                f"{r['input']} ({f(r['swing'])})"
                if not r["absent"]
                else f"{r['input']} (absent at {'/'.join(r['absent'])})"
                for r in t["ranking"][:top]
            ]
            lines.append(f"| {o} | {f(t['baseline'])} | " + " | ".join(cells) + " |")
    if "sobol" in doc:
        lines += ["", f"## Sobol indices (n = {doc['sobol']['n']}): total ST (first order S1), largest first", ""]
        lines.append("| output | " + " | ".join(f"#{i + 1}" for i in range(top)) + " |")
        lines.append("|---|" + "---|" * top)
        for o, s in doc["sobol"]["per_output"].items():
            if "indices" not in s:
                lines.append(f"| {o} | {s['not_available']} |" + " |" * (top - 1))
                continue
            cells = [
                f"{nm} {v['ST']:.2f}±{v['ST_conf']:.2f} ({v['S1']:.2f})" for nm, v in list(s["indices"].items())[:top]
            ]
            lines.append(f"| {o} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def tornado_png(doc: dict, path) -> Path:
    # lazy import: matplotlib (~0.5 s) only when a figure is drawn
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    outs = list(doc["oat"])
    ncol = 3
    nrow = math.ceil(len(outs) / ncol)
    fig, axes = plt.subplots(
        nrow, ncol, figsize=(5.2 * ncol, 0.32 * len(doc["inputs"]) * nrow + 1.2 * nrow), squeeze=False
    )
    for ax, o in zip(axes.flat, outs):
        t = doc["oat"][o]
        rows = t["ranking"][::-1]
        y = np.arange(len(rows))
        lo = [r["d_low"] if r["d_low"] is not None else 0.0 for r in rows]
        hi = [r["d_high"] if r["d_high"] is not None else 0.0 for r in rows]
        ax.barh(y, lo, color="#4477aa", label="input at low")
        ax.barh(y, hi, color="#ee6677", alpha=0.8, label="input at high")
        ax.set_yticks(y, [r["input"] + (" *" if r["absent"] else "") for r in rows], fontsize=7)
        ax.axvline(0, color="k", lw=0.6)
        ax.set_title(
            f"{o} (baseline {t['baseline']:.4g})" if t["baseline"] is not None else f"{o} (baseline absent)", fontsize=8
        )
        ax.tick_params(axis="x", labelsize=7)
    for ax in list(axes.flat)[len(outs) :]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=6, loc="lower right")
    fig.suptitle("one-at-a-time change from the baseline (* = event absent at one end)", fontsize=9)
    fig.tight_layout()
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png", metadata={"Software": None})
    plt.close(fig)
    return path


def run_for_scenario(
    scenario_path,
    out_dir,
    overrides: dict | None = None,
    config_path=None,
    method: str | None = None,
    sobol_n: int | None = None,
    workers: int | None = None,
    ray_address: str | None = None,
    progress: bool = True,
) -> Path:
    """Sensitivity study of one scenario TOML. Writes out_dir/sensitivity.{json,md}, tornado.png."""
    cfg = load_config(config_path)
    method = method or cfg.get("method", "oat")
    sobol_n = int(sobol_n or cfg.get("sobol_n", 16))
    scn = sc.apply_overrides(sc.merged(sc.load_scenario_file(scenario_path)), overrides)
    ranges = resolve_ranges(cfg, scn)
    base = {"scenario": str(Path(scenario_path).resolve()), "sim.write_mcap": False, "sim.progress": False}
    base.update(overrides or {})
    doc = analyse(
        SIM_RUNNER,
        base,
        ranges,
        cfg["outputs"],
        method,
        sobol_n,
        int(cfg.get("seed", 0)),
        workers,
        ray_address,
        progress,
    )
    doc = {
        "provenance": provenance({"scenario": scenario_path, "sensitivity_config": cfg["_path"]}),
        "scenario": str(Path(scenario_path).name),
        "overrides": overrides or {},
        **doc,
        "definition": "OAT: each input at its low / high value, the others at the scenario's value; swing = "
        "|y(high) - y(low)|. Sobol: inputs independent, uniform on [low, high]; S1 first-order, ST total "
        "index, 95 % bootstrap half-widths (SALib); a small n gives wide intervals",
    }
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if "oat" in doc:
        tornado_png(doc, out_dir / "tornado.png")
        doc["plot"] = "tornado.png"
    write_bytes_atomic(out_dir / "sensitivity.md", markdown(doc).encode())
    return write_json_atomic(out_dir / "sensitivity.json", doc)
