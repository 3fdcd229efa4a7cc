"""Attribution at the simulation level: which approximated inputs explain the measured outcome.

    vidrecon simulate SCENARIO.toml --attribute --out DIR [--candidates a,b] [--groups vehicle,rig]
        [--workers N | --ray-address ADDR]

The scenario's [measured] table (vidrecon.simulate.measured) gives the residual r = (simulated -
measured) / sigma per quantity; its [priors] (defaults vidrecon/defaults/sim_priors.toml) give the
candidates (every approximated input) and their bounds. Steps, all simulations through
vidrecon.sweep.run_many (process pool or Ray):
  1. baseline: chi2_0 = |r|^2 over n quantities. chi2_0 <= chi2_95(n): within uncertainty, nothing claimed.
  2. Jacobian of r by central differences (+-JAC_STEP of each prior range): per candidate its effect
     (|dr| over the whole range, sigma); SVD of the Jacobian in prior-range units: directions with
     a singular value below SEPARABLE_FRACTION of the largest are combinations the data cannot
     separate (named with their weights); candidates whose effect is < MIN_EFFECT sigma are left alone.
  3. forward selection by BIC = chi2 + k ln n: every single candidate fitted within its bounds
     (grid of GRID points, then two refinements around the best), then the pairs the linearised
     model ranks best (grid of PAIR_GRID^2, refined); the model with the lowest BIC wins if it
     beats the baseline by >= CLAIM_DBIC.
  4. profile intervals (95 %): the set where chi2 <= chi2_min + 3.84 B^2, B^2 = max(1, chi2_min / (n - k))
     (the Birge ratio inflates the interval when the fitted model still misses), bracketed by
     evaluated points outside it (conservative: bisected twice).
  status: within_uncertainty | explained (claim: the inputs changed, with intervals) |
          partly_explained (BIC earns, but chi2 after > chi2_95(n - k): values given for calibration,
          no cause claimed) | unexplained (no candidate earns its place: nothing claimed).
Deterministic (the simulation is; the design has no randomness).
"""
from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np

from vidrecon.errors import VidreconError
from vidrecon.outputs import provenance, write_bytes_atomic, write_json_atomic
from vidrecon.simulate import measured as ms, scenario as sc
from vidrecon.simulate.sensitivity import scenario_value
from vidrecon.sweep import run_many

RUNNER = "vidrecon.simulate.attribution:runner"
JAC_STEP = 0.1          # central-difference half step, fraction of the prior range
SEPARABLE_FRACTION = 0.1
MIN_EFFECT = 0.5        # sigma over the whole prior range (linearised)
GRID = 7
PAIR_GRID = 5
MAX_PAIRS = 2
CLAIM_DBIC = 6.0        # "strong" evidence (Kass and Raftery 1995)
Q95_1DOF = 3.841


def runner(params: dict, seed: int) -> dict:
    """Sweep runner: one simulation (vidrecon.simulate.sweeps.sweep_runner) plus the rest position
    and the forehead (X, Z) at params["_forehead_t_s"] (s from the first contact) as scalars
    "forehead_x_m@T", "forehead_z_m@T"."""
    # lazy import: the simulation only in the worker
    from vidrecon.simulate.run import run_scenario, summary_scalars

    params = dict(params)
    path = params.pop("scenario")
    ts = params.pop("_forehead_t_s", None) or []
    over = {k: v for k, v in params.items() if not k.startswith("_")}
    over.setdefault("sim.progress", False)
    over.setdefault("sim.write_mcap", False)
    doc = run_scenario(sc.load_scenario_file(path), None, over, progress=False)
    out = summary_scalars(doc)
    th = doc.get("throw") or {}
    rp = th.get("rest_position_com_m") or [None, None]
    out["rest_position_x_m"], out["rest_position_y_m"] = rp[0], rp[1]
    s = doc.get("series")
    if ts and s:
        t = np.asarray(s["t_s"], float)
        for ax in ("x", "z"):  # scalars (the sweep engines accept only scalar results)
            v = np.interp(ts, t, np.asarray(s[f"forehead_{ax}_m"], float))
            for ti, vi in zip(ts, v):
                out[f"forehead_{ax}_m@{ti:g}"] = float(vi)
    out["seed"] = int(seed)
    return out


class Problem:
    """Residual evaluations of one scenario with a cache keyed by the parameter values."""

    def __init__(self, runner_path, base_params, items, priors, workers=None, ray_address=None, progress=False):
        self.runner, self.base, self.items, self.priors = runner_path, dict(base_params), items, priors
        self.workers, self.ray, self.progress = workers, ray_address, progress
        self.cache: dict = {}
        self.n_runs = 0
        self.engine = None
        ft = ms.forehead_times(items)
        if ft:
            self.base["_forehead_t_s"] = ft

    def key(self, values: dict):
        return tuple(sorted((k, round(float(v), 9)) for k, v in values.items()))

    def params(self, values: dict) -> dict:
        p = dict(self.base)
        for name, v in values.items():
            p[self.priors[name]["key"]] = float(v)
        return p

    def evaluate(self, points: list[dict]) -> list[dict]:
        """[{name: value}] -> [{"r": residual list, "chi2", "scalars"}] (cached)."""
        todo = []
        for pt in points:
            k = self.key(pt)
            if k not in self.cache and k not in {self.key(t) for t in todo}:
                todo.append(pt)
        if todo:
            res, self.engine = run_many(self.runner, [(self.params(pt), 0) for pt in todo], self.workers,
                                        self.ray, self.progress)
            self.n_runs += len(todo)
            for pt, (scal, err) in zip(todo, res):
                if err:
                    self.cache[self.key(pt)] = {"r": None, "chi2": math.inf, "scalars": {}, "error": err}
                    continue
                r = ms.residual(self.items, scal)
                self.cache[self.key(pt)] = {"r": r, "chi2": float(np.dot(r, r)), "scalars": scal}
        return [self.cache[self.key(pt)] for pt in points]


def _u(prior, x):
    return (x - prior["low"]) / (prior["high"] - prior["low"])


def _x(prior, u):
    return prior["low"] + float(u) * (prior["high"] - prior["low"])


def baseline_values(scn_merged: dict, priors: dict) -> dict:
    out = {}
    for name, p in priors.items():
        v = scenario_value(scn_merged, p["key"])
        if v is None and ".joint_offsets_deg." in "." + p["key"]:
            v = 0.0
        if v is None:
            v = scenario_value(scn_merged, sc.SHORTCUTS.get(p["key"], p["key"]))
        if not isinstance(v, (int, float)) or isinstance(v, bool):
            raise VidreconError(f"priors.{name}: key {p['key']} has no numeric value in the scenario")
        if not p["low"] <= float(v) <= p["high"]:
            raise VidreconError(f"priors.{name}: the scenario's value {v} of {p['key']} lies outside "
                                f"[{p['low']}, {p['high']}]")
        out[name] = float(v)
    return out


def jacobian(prob: Problem, names, x0: dict) -> tuple[np.ndarray, list]:
    """d r / d u (u = position in the prior range), central differences, n x k."""
    pts, steps = [], []
    for nm in names:
        p = prob.priors[nm]
        u0 = _u(p, x0[nm])
        ua, ub = max(0.0, u0 - JAC_STEP), min(1.0, u0 + JAC_STEP)
        pts += [{**x0, nm: _x(p, ua)}, {**x0, nm: _x(p, ub)}]
        steps.append(ub - ua)
    ev = prob.evaluate(pts)
    n = len(prob.items)
    J = np.zeros((n, len(names)))
    for j in range(len(names)):
        a, b = ev[2 * j], ev[2 * j + 1]
        if a["r"] is None or b["r"] is None:
            continue
        J[:, j] = (np.asarray(b["r"]) - np.asarray(a["r"])) / steps[j]
    return J, ev


def identifiability(J: np.ndarray, names) -> dict:
    """SVD of the Jacobian (sigma per prior range): singular values, the combinations the data
    cannot separate, pairs of inputs acting alike (|cos| of their columns > 0.95)."""
    if J.size == 0:
        return {"singular_values": [], "not_separable": [], "alike": []}
    U, S, Vt = np.linalg.svd(J, full_matrices=True)
    k = J.shape[1]
    s_all = np.zeros(k)
    s_all[: len(S)] = S
    smax = float(s_all.max()) if k else 0.0
    weak = []
    for i in range(k):
        if s_all[i] < SEPARABLE_FRACTION * smax:
            v = Vt[i]
            comb = {names[j]: round(float(v[j]), 3) for j in np.argsort(-np.abs(v)) if abs(v[j]) >= 0.3}
            if len(comb) >= 2:
                weak.append({"combination": comb, "singular_value": round(float(s_all[i]), 4)})
    norms = np.linalg.norm(J, axis=0)
    alike = []
    for a, b in itertools.combinations(range(k), 2):
        if norms[a] > 0 and norms[b] > 0:
            c = float(np.dot(J[:, a], J[:, b]) / (norms[a] * norms[b]))
            if abs(c) > 0.95:
                alike.append({"inputs": [names[a], names[b]], "cos": round(c, 4)})
    n = J.shape[0]
    return {"singular_values": [round(float(x), 4) for x in s_all],
            "rank_limit": (f"{n} measured quantities, {k} candidates: at least {k - n} combinations cannot be "
                           "separated whatever the data" if n < k else None),
            "definition": "singular values of d(residual)/d(position in the prior range) (sigma per full range); "
                          f"a direction below {SEPARABLE_FRACTION:g} x the largest is a combination of inputs the "
                          "measured quantities cannot separate (weights = its right singular vector)",
            "not_separable": weak, "alike": alike}


def _fit1_all(prob: Problem, x0: dict, names) -> dict:
    """Bounded 1-D fit of every candidate alone (grid of GRID points, then two refinements around the
    best), all candidates in the same batches. {name: {u: chi2}}."""
    evs = {nm: {} for nm in names}

    def run(req):
        pts = [{**x0, nm: _x(prob.priors[nm], u)} for nm, u in req]
        for (nm, u), e in zip(req, prob.evaluate(pts)):
            evs[nm][round(float(u), 9)] = e["chi2"]

    run([(nm, u) for nm in names for u in [*np.linspace(0.0, 1.0, GRID), _u(prob.priors[nm], x0[nm])]])
    h = 0.5 / (GRID - 1)
    for _ in range(2):
        req = []
        for nm in names:
            ub = min(evs[nm], key=evs[nm].get)
            req += [(nm, min(1.0, ub + h)), (nm, max(0.0, ub - h))]
        run(req)
        h *= 0.5
    return evs


def _fit2(prob: Problem, x0: dict, a: str, b: str) -> dict:
    pa, pb = prob.priors[a], prob.priors[b]
    g = np.linspace(0.0, 1.0, PAIR_GRID)
    evs = {}

    def run(pairs):
        for (ua, ub), e in zip(pairs, prob.evaluate([{**x0, a: _x(pa, ua), b: _x(pb, ub)} for ua, ub in pairs])):
            evs[(round(float(ua), 9), round(float(ub), 9))] = e["chi2"]

    run([(ua, ub) for ua in g for ub in g] + [(_u(pa, x0[a]), _u(pb, x0[b]))])
    h = 0.5 / (PAIR_GRID - 1)
    for _ in range(2):
        ua, ub = min(evs, key=evs.get)
        run([(min(1.0, max(0.0, ua + da)), min(1.0, max(0.0, ub + db))) for da in (-h, 0, h) for db in (-h, 0, h)
             if (da, db) != (0, 0)])
        h *= 0.5
    return evs


def _interval_1d(prob, x0, nm, evs: dict, thr: float, refine: bool = True):
    """Conservative profile interval in u: bracketed by the nearest evaluated points above thr."""
    p = prob.priors[nm]
    for _ in range(2 if refine else 0):
        us = sorted(evs)
        acc = [u for u in us if evs[u] <= thr]
        if not acc:
            break
        new = []
        lo_i, hi_i = us.index(acc[0]), us.index(acc[-1])
        if lo_i > 0:
            new.append(0.5 * (us[lo_i - 1] + us[lo_i]))
        if hi_i < len(us) - 1:
            new.append(0.5 * (us[hi_i] + us[hi_i + 1]))
        for u, e in zip(new, prob.evaluate([{**x0, nm: _x(p, u)} for u in new])):
            evs[round(float(u), 9)] = e["chi2"]
    us = sorted(evs)
    acc = [u for u in us if evs[u] <= thr]
    lo_i, hi_i = us.index(acc[0]), us.index(acc[-1])
    lo = us[lo_i - 1] if lo_i > 0 else 0.0
    hi = us[hi_i + 1] if hi_i < len(us) - 1 else 1.0
    return _x(p, lo), _x(p, hi), lo_i == 0 and us[0] <= 0.0, hi_i == len(us) - 1 and us[-1] >= 1.0


def _interval_2d(prob, names, evs: dict, thr: float, axis: int):
    p = prob.priors[names[axis]]
    vals = sorted({k[axis] for k in evs})
    prof = {v: min(c for k, c in evs.items() if k[axis] == v) for v in vals}
    acc = [v for v in vals if prof[v] <= thr]
    lo_i, hi_i = vals.index(acc[0]), vals.index(acc[-1])
    lo = vals[lo_i - 1] if lo_i > 0 else 0.0
    hi = vals[hi_i + 1] if hi_i < len(vals) - 1 else 1.0
    return _x(p, lo), _x(p, hi), lo_i == 0 and vals[0] <= 0.0, hi_i == len(vals) - 1 and vals[-1] >= 1.0


def _linear_pair_chi2(J, r0, u0, i, j):
    """Bounded linear least squares of r0 + J[:, (i, j)] du, du within [-u0, 1 - u0]."""
    # lazy import: scipy.optimize only for a pair ranking
    from scipy.optimize import lsq_linear

    A = J[:, [i, j]]
    if not np.any(A):
        return math.inf
    lb = np.array([-u0[i], -u0[j]])
    ub = np.array([1 - u0[i], 1 - u0[j]])
    res = lsq_linear(A, -r0, bounds=(lb - 1e-12, ub + 1e-12))
    return float(np.sum((r0 + A @ res.x) ** 2))


def attribute(runner_path: str, base_params: dict, items: list[dict], priors: dict, x0: dict,
              candidates=None, workers=None, ray_address=None, progress=False, pairs: bool = True) -> dict:
    """The attribution of one case (module docstring). x0: the scenario's value of every prior."""
    # lazy import: scipy.stats (~0.3 s) only when an attribution runs, not for `vidrecon --help`
    from scipy.stats import chi2 as chi2_dist

    if not items:
        raise VidreconError("measured: no measured quantity to compare with (add a [measured] table)")
    for n in candidates or ():
        if n not in priors:
            raise VidreconError(f"candidate {n}: not a prior (known: {', '.join(priors)})")
    names = list(candidates) if candidates else [n for n in priors if priors[n].get("candidate", True)]
    prob = Problem(runner_path, base_params, items, priors, workers, ray_address, progress)
    x0 = {n: x0[n] for n in names}
    base = prob.evaluate([x0])[0]
    if base["r"] is None:
        raise VidreconError(f"the baseline simulation failed: {base.get('error')}")
    n = len(items)
    chi2_0 = base["chi2"]
    crit0 = float(chi2_dist.ppf(0.95, n))
    out = {"n_measured": n, "candidates": names, "chi2_before": round(chi2_0, 4), "chi2_95_before": round(crit0, 4),
           "baseline": dict(x0)}
    before = _quantities(items, base)
    if chi2_0 <= crit0:
        out.update(status="within_uncertainty", claim=None, quantities=before,
                   note="the measured quantities lie within their uncertainty of the baseline: nothing is claimed",
                   simulations=prob.n_runs, engine=prob.engine)
        return out
    J, _ = jacobian(prob, names, x0)
    effect = {nm: float(np.linalg.norm(J[:, j])) for j, nm in enumerate(names)}
    out["effect_sigma_per_range"] = {k: round(v, 3) for k, v in effect.items()}
    out["identifiability"] = identifiability(J, names)
    active = [nm for nm in names if effect[nm] >= MIN_EFFECT]
    left = {nm: f"no effect: the whole prior range moves the residual by {effect[nm]:.2f} sigma "
                f"(< {MIN_EFFECT:g}, linearised)" for nm in names if nm not in active}
    lnn = math.log(n)
    models = {(): {"chi2": chi2_0, "bic": chi2_0, "evals": None}}
    fits = _fit1_all(prob, x0, active)
    for nm in active:
        evs = fits[nm]
        c = min(evs.values())
        models[(nm,)] = {"chi2": c, "bic": c + lnn, "evals": evs}
    if pairs and len(active) >= 2:
        u0 = np.array([_u(priors[nm], x0[nm]) for nm in names])
        r0 = np.asarray(base["r"])
        best1 = min(m["chi2"] for k, m in models.items() if len(k) == 1)
        ranked = sorted((_linear_pair_chi2(J, r0, u0, names.index(a), names.index(b)), a, b)
                        for a, b in itertools.combinations(active, 2))
        for c_lin, a, b in [t for t in ranked if t[0] < best1][:MAX_PAIRS]:
            evs = _fit2(prob, x0, a, b)
            c = min(evs.values())
            models[(a, b)] = {"chi2": c, "bic": c + 2 * lnn, "evals": evs, "chi2_linearised": c_lin}
    out["models"] = [{"inputs": list(k), "chi2": round(m["chi2"], 4), "bic": round(m["bic"], 4),
                      "delta_bic_vs_baseline": round(chi2_0 - m["bic"], 4)}
                     for k, m in sorted(models.items(), key=lambda kv: kv[1]["bic"])]
    best_k, best = min(models.items(), key=lambda kv: kv[1]["bic"])
    dbic = chi2_0 - best["bic"]
    out["criterion"] = (f"BIC = chi2 + k ln n (n = {n}); a model is claimed if it beats the baseline by >= "
                        f"{CLAIM_DBIC:g} and its chi2 is within chi2_95(n - k)")
    if not best_k or dbic < CLAIM_DBIC:
        for nm in active:
            left.setdefault(nm, f"did not earn its place: best single fit chi2 {models[(nm,)]['chi2']:.2f} "
                                f"(dBIC {chi2_0 - models[(nm,)]['bic']:.2f} < {CLAIM_DBIC:g})")
        out.update(status="unexplained", claim=None, quantities=before, left_alone=left,
                   note="no candidate (single or pair) explains the residual: nothing is claimed",
                   simulations=prob.n_runs, engine=prob.engine)
        return out
    k = len(best_k)
    dof = n - k
    chi2_min = best["chi2"]
    crit = float(chi2_dist.ppf(0.95, max(dof, 1)))
    birge2 = max(1.0, chi2_min / dof) if dof > 0 else 1.0
    thr = chi2_min + Q95_1DOF * birge2
    evs = best["evals"]
    if k == 1:
        ub = min(evs, key=evs.get)
        xb = {best_k[0]: _x(priors[best_k[0]], ub)}
        lo, hi, alo, ahi = _interval_1d(prob, x0, best_k[0], evs, thr)
        iv = {best_k[0]: (lo, hi, alo, ahi)}
    else:
        ub = min(evs, key=evs.get)
        xb = {nm: _x(priors[nm], ub[i]) for i, nm in enumerate(best_k)}
        iv = {nm: _interval_2d(prob, best_k, evs, thr, i) for i, nm in enumerate(best_k)}
    after_ev = prob.evaluate([{**x0, **xb}])[0]
    consistent = chi2_min <= crit
    changed = []
    for nm in best_k:
        lo, hi, alo, ahi = iv[nm]
        changed.append({"input": nm, "key": priors[nm]["key"], "group": priors[nm].get("group"),
                        "declared": x0[nm], "fitted": round(xb[nm], 6), "ci95": [round(lo, 6), round(hi, 6)],
                        "interval_reaches_bound": [bool(alo), bool(ahi)],
                        "excludes_declared": not (lo <= x0[nm] <= hi), "note": priors[nm].get("note", "")})
    for nm in active:
        if nm not in best_k:
            m = models.get((nm,))
            left.setdefault(nm, "not selected: " + (f"single fit chi2 {m['chi2']:.2f}, BIC {m['bic']:.2f} vs "
                                                    f"{best['bic']:.2f} of the selected model" if m else ""))
    weak = {nm for w in out["identifiability"]["not_separable"] for nm in w["combination"]}
    for nm in left:
        if nm in weak:
            left[nm] += "; part of a combination the data cannot separate (identifiability)"
    status = "explained" if consistent else "partly_explained"
    out.update(status=status, claim=changed if consistent else None, fitted=changed,
               chi2_after=round(chi2_min, 4), chi2_95_after=round(crit, 4), delta_bic=round(dbic, 4),
               birge_ratio_squared=round(birge2, 4), left_alone=left,
               quantities=_quantities(items, base, after_ev), simulations=prob.n_runs, engine=prob.engine)
    if not consistent:
        out["note"] = (f"the selected inputs reduce chi2 {chi2_0:.1f} -> {chi2_min:.1f} but the fit still misses "
                       f"(> {crit:.1f}): their values are a calibration, not a claimed cause; the intervals are "
                       f"inflated by the Birge ratio (x{math.sqrt(birge2):.2f})")
    return out


def _quantities(items, before, after=None) -> list[dict]:
    rows = []
    for i, it in enumerate(items):
        row = {"name": it["name"], "measured": it.get("value", it.get("label", "absent" if it.get("absent") else None)),
               "sigma": it.get("sigma"), "before": ms.simulated_value(it, before["scalars"]),
               "residual_sigma_before": round(before["r"][i], 3)}
        if after is not None and after["r"] is not None:
            row["after"] = ms.simulated_value(it, after["scalars"])
            row["residual_sigma_after"] = round(after["r"][i], 3)
        rows.append(row)
    return rows


def load_case(scenario_path, groups=None, candidates=None):
    """(raw scenario, measured items, priors restricted to groups, baseline values)."""
    raw = sc.load_scenario_file(scenario_path)
    if "measured" not in raw:
        raise VidreconError(f"{scenario_path}: no [measured] table (what the real event showed)")
    m = ms.validate_measured(raw["measured"], f"{Path(scenario_path).name}: measured")
    pri = ms.priors_for(raw)
    if groups:
        pri = {k: v for k, v in pri.items() if v.get("group") in groups or (candidates and k in candidates)}
    x0 = baseline_values(sc.merged(raw), pri)
    return raw, ms.measured_items(m), pri, x0


def load_case_priors(scenario_path, groups=None):
    """(raw scenario, None, priors, baseline values) of a scenario without a [measured] table."""
    raw = sc.load_scenario_file(scenario_path)
    pri = ms.priors_for(raw)
    if groups:
        pri = {k: v for k, v in pri.items() if v.get("group") in groups}
    return raw, None, pri, baseline_values(sc.merged(raw), pri)


def run_for_scenario(scenario_path, out_dir, overrides=None, candidates=None, groups=None, workers=None,
                     ray_address=None, progress=True, runner_path=RUNNER) -> Path:
    """Attribution of one scenario TOML: writes out_dir/attribution.json and attribution.md."""
    raw, items, pri, x0 = load_case(scenario_path, groups, candidates)
    base = {"scenario": str(Path(scenario_path).resolve()), **(overrides or {})}
    doc = attribute(runner_path, base, items, pri, x0, candidates, workers, ray_address, progress)
    doc = {"provenance": provenance({"scenario": scenario_path, "priors": ms.PRIORS_PATH}),
           "scenario": Path(scenario_path).name, "overrides": overrides or {}, "groups": list(groups or []),
           "priors": pri, **doc}
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    write_bytes_atomic(out_dir / "attribution.md", markdown(doc).encode())
    return write_json_atomic(out_dir / "attribution.json", doc)


def _f(v):
    if v is None:
        return "absent"
    return f"{v:.4g}" if isinstance(v, (int, float)) else str(v)


def markdown(doc: dict) -> str:
    L = [f"# Attribution: {doc.get('scenario', '')} ({doc['status']})", "",
         f"chi2 {doc['chi2_before']:.2f} over {doc['n_measured']} measured quantities (95 %: "
         f"{doc['chi2_95_before']:.2f})" + (f" -> {doc['chi2_after']:.2f}" if "chi2_after" in doc else "")
         + f"; {doc.get('simulations', '?')} simulations ({doc.get('engine')})", ""]
    if doc.get("note"):
        L += [doc["note"], ""]
    L += ["| quantity | measured | sigma | before | after |", "|---|---|---|---|---|"]
    for q in doc["quantities"]:
        L.append(f"| {q['name']} | {_f(q['measured'])} | {_f(q['sigma'])} | {_f(q['before'])} | "
                 f"{_f(q.get('after')) if 'after' in q else ''} |")
    if doc.get("fitted"):
        L += ["", "| input changed | declared | fitted | 95 % interval |", "|---|---|---|---|"]
        for c in doc["fitted"]:
            L.append(f"| {c['input']} (`{c['key']}`) | {c['declared']:g} | {c['fitted']:.4g} | "
                     f"[{c['ci95'][0]:.4g}, {c['ci95'][1]:.4g}] |")
    if doc.get("left_alone"):
        L += ["", "Left alone:"] + [f"- {k}: {v}" for k, v in doc["left_alone"].items()]
    idf = doc.get("identifiability") or {}
    for w in idf.get("not_separable", []):
        L.append(f"- not separable: {w['combination']} (singular value {w['singular_value']})")
    for a in idf.get("alike", []):
        L.append(f"- act alike: {a['inputs'][0]} and {a['inputs'][1]} (cos {a['cos']})")
    return "\n".join(L) + "\n"


__all__ = ["attribute", "identifiability", "load_case", "markdown", "run_for_scenario", "runner"]
