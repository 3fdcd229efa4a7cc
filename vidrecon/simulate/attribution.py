"""Attribution at the simulation level: which approximated inputs explain the measured outcome.

    vidrecon simulate SCENARIO.toml --attribute --out DIR [--candidates a,b] [--groups vehicle,rig]
        [--workers N | --ray-address ADDR]

The scenario's [measured] table (vidrecon.simulate.measured) gives the residual r = (simulated -
measured) / sigma per quantity; its [priors] (defaults vidrecon/defaults/sim_priors.toml) give the
candidates (every approximated input) and their bounds. All simulations go through
vidrecon.sweep.run_many: one warm process pool for the whole attribution (vidrecon.sweep.WarmPool:
workers spawned and imported once) or Ray. Positions u in [0, 1] of each prior range throughout.
  0. window: without a throw distance or rest position to compare, every run stops WINDOW_MARGIN_S
     after the last measured event or forehead sample (it stops earlier at rest); an event a run has
     not had by its end is censored (vidrecon.simulate.measured.residual). An explicit
     sim.duration_after_contact_s in the parameters is kept.
  1. baseline: chi2_0 = |r|^2 over n quantities. chi2_0 <= chi2_95(n): within uncertainty, nothing claimed.
  2. Jacobian of r by central differences (+-JAC_STEP of each prior range): per candidate its effect
     (|dr| over the whole range, sigma); SVD of the Jacobian: directions with a singular value below
     SEPARABLE_FRACTION of the largest are combinations the data cannot separate (named with their
     weights); candidates whose effect is < MIN_EFFECT sigma are left alone. A candidate whose effect
     is < IDENT_EFFECT sigma cannot be located within its prior even alone (end to end it changes
     chi2 by < 3.84): unless selected it is reported not_identifiable, its 95 % interval its prior.
  3. forward selection by BIC = chi2 + k ln n. Singles: every candidate at GRID_U of
     its range (9 points) and at its linearised optimum (the Jacobian's runs count as points too); the
     N_ZOOM best scanned are refined by bracket halving (_zoom: the midpoints between the best point and
     its neighbours, ZOOM_ROUNDS rounds: a valley narrower than the scan step is followed to its floor
     once a scan point lies on its flank); the N_REFINE best are then fitted from their best point by a
     bounded Levenberg-Marquardt (Gauss-Newton on r, forward differences of FD_STEP, at most LM_ITERS
     steps). Pairs, only if the best single still leaves chi2 > ln n (else no pair can win): the
     MAX_PAIRS the linearised model ranks best, the best fitted single with each of the other
     N_REFINE - 1 refined singles and with each of the next PAIR_SINGLES - 1 singles by their best chi2
     (an input acting nonlinearly, whose linearised ranking is poor), and the best single with each of
     the FORWARD_PAIRS inputs that best fit the residual it leaves (linearised at the single's fit:
     forward differences of FD_STEP there, one simulation per input); each fitted by the same LM from
     the best of its linearised optimum, the single fits combined, each single fit alone (so a pair
     never ends worse than its singles) and the PAIR_START_GRID^2 points (events only:
     PAIR_START_GRID_EVENTS^2, LM from the PAIR_LM_STARTS best starts). Weak inputs (< IDENT_EFFECT)
     are re-linearised at the best model's fit; one acting there is fitted with / in place of the
     selected inputs (_weak_recheck). The model with the lowest BIC
     wins if it beats the baseline by >= CLAIM_DBIC.
  4. profile intervals (95 %): the set where chi2 <= chi2_min + 3.84 B^2, B^2 = max(1, chi2_min / (n - k))
     (the Birge ratio inflates the interval when the fitted model still misses). The Gauss-Newton
     curvature at the optimum predicts each end (half-width sqrt(3.84 B^2 C_ii), C = (J^T J)^-1; for
     a pair along the line where the other input follows its conditional optimum); two simulations
     per side check it: at the predicted end, then at half of it (if the end is outside) or twice
     it (if inside); the reported end is the nearest checked point outside (conservative), or the
     prior bound when none is.
  5. structure left: along a measured series (the forehead X, Z in time order) the fit's residual must look
     like independent noise of the stated sigma: z = sum r_i r_(i+1) / sqrt(terms) <= STRUCTURE_Z (one-sided
     5 %; residual_structure). A fit within chi2_95 whose residual is a smooth systematic miss is not a cause.
  status: within_uncertainty | explained (claim: the inputs changed, with intervals) |
          partly_explained (BIC earns, but chi2 after > chi2_95(n - k) or the series' residual is structured:
          values given for calibration, no cause claimed) | unexplained (no candidate earns its place: nothing claimed).
attribution.json "cost": simulations, wall time and per-simulation CPU / wall per stage.
Deterministic (the simulation is; the design has no randomness).
"""
from __future__ import annotations

import itertools
import math
import time
from pathlib import Path

import numpy as np

from vidrecon.errors import VidreconError
from vidrecon.outputs import provenance, write_bytes_atomic, write_json_atomic
from vidrecon.simulate import measured as ms, scenario as sc
from vidrecon.simulate.sensitivity import scenario_value
from vidrecon.sweep import WarmPool, run_many

RUNNER = "vidrecon.simulate.attribution:runner"
PRELOAD = ("vidrecon.simulate.run",)  # what a warm worker imports before its first run
JAC_STEP = 0.1          # central-difference half step, fraction of the prior range
SEPARABLE_FRACTION = 0.1
MIN_EFFECT = 0.5        # sigma over the whole prior range (linearised)
GRID_U = tuple(i / 8 for i in range(9))  # single-candidate scan (plus the linearised optimum, the Jacobian's points)
RECHECK_U = (0.0, 0.25, 0.5, 0.75, 1.0)  # starts of a weak input re-checked at the fit (_weak_recheck)
N_ZOOM = 4              # singles (best scanned first) whose best point is refined by bracket halving
ZOOM_ROUNDS = 5         # halvings of the scan step around the best point (0.125 -> 0.004 of the range)
ZOOM_TOL = 1e-3         # a bracket side narrower than this (fraction of the range) is not halved again
N_REFINE = 3            # singles refined by Levenberg-Marquardt
MAX_PAIRS = 1           # pairs ranked best by the linearised model at the baseline
FORWARD_PAIRS = 2       # the best single + the inputs that best fit what it leaves
PAIR_SINGLES = 4        # the best single + each of the next PAIR_SINGLES - 1 singles (by their best chi2)
PAIR_START_GRID = (0.0, 0.5, 1.0)  # a pair's LM starts from the best of this grid^2 and its linearised starts
# events only (no forehead series): event times react to the inputs in steps (a landing switches segment, the
# body leaves the bonnet or not), so the pair starts are a finer grid and LM runs from the best PAIR_LM_STARTS
PAIR_START_GRID_EVENTS = (0.0, 0.25, 0.5, 0.75, 1.0)
PAIR_LM_STARTS = 2
IDENT_EFFECT = 1.96     # sigma over the whole prior range: below it an input cannot be located within its prior
LM_ITERS = 6
FD_STEP = 0.02          # forward-difference step of the LM Jacobian, fraction of the prior range
WINDOW_MARGIN_S = 0.6   # runs stop this long after the last measured event / forehead sample
CLAIM_DBIC = 6.0        # "strong" evidence (Kass and Raftery 1995)
Q95_1DOF = 3.841
STRUCTURE_Z = 1.645     # one-sided 5 %: the fit's series residual is smoother than independent noise allows


def runner(params: dict, seed: int) -> dict:
    """Sweep runner: one simulation (vidrecon.simulate.sweeps.sweep_runner) plus the rest position,
    the forehead (X, Z) at params["_forehead_t_s"] (s from the first contact) as scalars
    "forehead_x_m@T", "forehead_z_m@T", the run's end (t_end_s from the first contact, stop_reason)
    and its cost (sim_wall_s, sim_cpu_s)."""
    # lazy import: the simulation only in the worker
    from vidrecon.simulate.run import run_scenario, summary_scalars

    t0, c0 = time.perf_counter(), time.process_time()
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
    out["stop_reason"] = doc["run"]["stop_reason"]
    out["t_end_s"] = float(s["t_s"][-1]) if s and s["t_s"] else None
    if ts and s:
        t = np.asarray(s["t_s"], float)
        for ax in ("x", "z"):  # scalars (the sweep engines accept only scalar results)
            v = np.interp(ts, t, np.asarray(s[f"forehead_{ax}_m"], float))
            for ti, vi in zip(ts, v):
                out[f"forehead_{ax}_m@{ti:g}"] = float(vi)
    out["seed"] = int(seed)
    out["sim_wall_s"] = time.perf_counter() - t0
    out["sim_cpu_s"] = time.process_time() - c0
    return out


class Problem:
    """Residual evaluations of one scenario with a cache keyed by the parameter values. Holds one
    warm process pool (workers > 1, no Ray) for all its batches; close() ends it. Counts the
    simulations, their wall / CPU time and the batches' wall time per stage (self.stage)."""

    def __init__(self, runner_path, base_params, items, priors, workers=None, ray_address=None, progress=False):
        self.runner, self.base, self.items, self.priors = runner_path, dict(base_params), items, priors
        self.workers, self.ray, self.progress = workers, ray_address, progress
        self.cache: dict = {}
        self.n_runs = 0
        self.engine = None
        self.pool = None
        self.stage = "baseline"
        self.cost: dict = {}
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

    def _run(self, runs):
        if self.ray or (self.workers or 0) == 1:
            return run_many(self.runner, runs, self.workers, self.ray, self.progress)
        if self.pool is None:
            # the simulation modules are preloaded only for the simulation runner
            pre = PRELOAD if self.runner == RUNNER else ()
            self.pool = WarmPool(self.runner, self.workers or 2, pre)
        return run_many(self.runner, runs, self.workers, None, self.progress, pool=self.pool)

    def close(self):
        if self.pool is not None:
            self.pool.close()
            self.pool = None

    def evaluate(self, points: list[dict]) -> list[dict]:
        """[{name: value}] -> [{"r": residual list, "chi2", "scalars"}] (cached)."""
        todo, seen = [], set()
        for pt in points:
            k = self.key(pt)
            if k not in self.cache and k not in seen:
                todo.append(pt)
                seen.add(k)
        if todo:
            t0 = time.perf_counter()
            res, self.engine = self._run([(self.params(pt), 0) for pt in todo])
            c = self.cost.setdefault(self.stage, {"simulations": 0, "batches": 0, "wall_s": 0.0,
                                                  "sim_wall_s": 0.0, "sim_cpu_s": 0.0})
            c["simulations"] += len(todo)
            c["batches"] += 1
            c["wall_s"] += time.perf_counter() - t0
            self.n_runs += len(todo)
            for pt, (scal, err) in zip(todo, res):
                c["sim_wall_s"] += float(scal.get("sim_wall_s") or 0.0)
                c["sim_cpu_s"] += float(scal.get("sim_cpu_s") or 0.0)
                if err:
                    self.cache[self.key(pt)] = {"r": None, "chi2": math.inf, "scalars": {}, "error": err}
                    continue
                r = ms.residual(self.items, scal)
                self.cache[self.key(pt)] = {"r": r, "chi2": float(np.dot(r, r)), "scalars": scal}
        return [self.cache[self.key(pt)] for pt in points]

    def cost_report(self) -> dict:
        out = {}
        for st, c in self.cost.items():
            n = max(c["simulations"], 1)
            out[st] = {"simulations": c["simulations"], "batches": c["batches"], "wall_s": round(c["wall_s"], 2),
                       "cpu_s_per_simulation": round(c["sim_cpu_s"] / n, 3),
                       "wall_s_per_simulation": round(c["sim_wall_s"] / n, 3)}
        return out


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
    ev = [dict(e, x=p[nm]) for e, p, nm in zip(prob.evaluate(pts), pts, [m for m in names for _ in (0, 1)])]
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


class _LM:
    """One bounded Levenberg-Marquardt fit of `names` (positions u in their prior ranges; every other
    candidate at the scenario's value): the best point so far (u, r, chi2), the forward-difference
    Jacobian there (J, n x k) and the next point to try."""

    def __init__(self, names, u_start):
        self.names = list(names)
        self.k = len(self.names)
        self.u = np.clip(np.asarray(u_start, float), 0.0, 1.0)
        self.next = self.u.copy()
        self.r = self.J = None
        self.chi2 = math.inf
        self.lam = 1e-3
        self.done = False
        self.steps = 0

    def points(self, u):
        """u, then u + h e_j per input (h = FD_STEP, backwards at the upper bound)."""
        us, hs = [u], []
        for j in range(self.k):
            h = FD_STEP if u[j] + FD_STEP <= 1.0 else -FD_STEP
            v = u.copy()
            v[j] += h
            us.append(v)
            hs.append(h)
        return us, hs

    def propose(self):
        """Damped Gauss-Newton step from the best point; an input at a bound that the step pushes
        outwards stays there (the others re-solved); converged when the step is < 1e-4."""
        A, g = self.J.T @ self.J, self.J.T @ self.r
        free = list(range(self.k))
        du = np.zeros(self.k)
        while free:
            Af = A[np.ix_(free, free)]
            d = np.linalg.solve(Af + self.lam * np.diag(np.maximum(np.diag(Af), 1e-12)), -g[free])
            out = [free[i] for i, di in enumerate(d) if (self.u[free[i]] <= 0.0 and di < 0)
                   or (self.u[free[i]] >= 1.0 and di > 0)]
            if not out:
                du[free] = d
                break
            free = [f for f in free if f not in out]
        u_new = np.clip(self.u + du, 0.0, 1.0)
        if np.max(np.abs(u_new - self.u)) < 1e-4 or self.chi2 < 1e-9 or self.steps >= LM_ITERS:
            self.done = True
        self.next = u_new
        self.steps += 1


def _point(prob, x0, names, u) -> dict:
    return {**x0, **{nm: _x(prob.priors[nm], ui) for nm, ui in zip(names, u)}}


def _lm_fits(prob: Problem, x0: dict, fits) -> None:
    """Run the fits together: each iteration batches every open fit's trial point and its k
    forward-difference points (speculatively: wasted if the point is rejected, but one round of
    the pool instead of two)."""
    n = len(prob.items)
    while True:
        req, meta = [], []
        for f in fits:
            if f.done:
                continue
            us, hs = f.points(f.next)
            meta.append((f, f.next, hs, len(req), len(us)))
            req += [_point(prob, x0, f.names, u) for u in us]
        if not req:
            return
        ev = prob.evaluate(req)
        for f, u, hs, i, m in meta:
            e = ev[i:i + m]
            if e[0]["r"] is not None and e[0]["chi2"] < f.chi2:
                r = np.asarray(e[0]["r"])
                J = np.zeros((n, f.k))
                for j in range(f.k):
                    if e[1 + j]["r"] is not None:
                        J[:, j] = (np.asarray(e[1 + j]["r"]) - r) / hs[j]
                f.u, f.r, f.chi2, f.J = u.copy(), r, e[0]["chi2"], J
                f.lam = max(f.lam / 3.0, 1e-7)
            else:
                f.lam *= 4.0
                if f.r is None or f.lam > 1e3:
                    f.done = True
                    continue
            f.propose()


def _profile(prob: Problem, x0: dict, fit: _LM, thr: float) -> dict:
    """95 % profile interval per input in u: {name: (lo_u, hi_u, lo_at_bound, hi_at_bound)} (module
    docstring, step 4)."""
    k, u = fit.k, fit.u
    if fit.J is None:
        return {nm: (0.0, 1.0, True, True) for nm in fit.names}
    C = np.linalg.pinv(fit.J.T @ fit.J)
    dchi = max(thr - fit.chi2, 0.0)
    sides = []
    for i in range(k):
        cii = float(C[i, i])
        v = C[:, i] / cii if cii > 1e-300 else np.eye(k)[i]
        half = math.sqrt(dchi * cii) if cii > 1e-300 else math.inf
        for sgn in (-1.0, 1.0):
            tmax = float(u[i]) if sgn < 0 else float(1.0 - u[i])
            sides.append({"i": i, "sgn": sgn, "v": v, "tmax": tmax, "t1": min(half, tmax), "t2": None})

    def pt(sd, t):
        return _point(prob, x0, fit.names, np.clip(u + sd["sgn"] * t * sd["v"], 0.0, 1.0))

    ev = prob.evaluate([pt(sd, sd["t1"]) for sd in sides])
    req = []
    for sd, e in zip(sides, ev):
        sd["out1"] = e["chi2"] > thr
        if sd["out1"]:
            sd["t2"] = 0.5 * sd["t1"]
        elif sd["t1"] < sd["tmax"]:
            sd["t2"] = min(2.0 * sd["t1"], sd["tmax"])
        if sd["t2"] is not None:
            req.append(sd)
    for sd, e in zip(req, prob.evaluate([pt(sd, sd["t2"]) for sd in req])):
        sd["out2"] = e["chi2"] > thr
    out = {}
    for i, nm in enumerate(fit.names):
        ends = []
        for sd in (s_ for s_ in sides if s_["i"] == i):
            if sd["out1"]:
                t, bound = (sd["t2"] if sd["out2"] else sd["t1"]), False
            elif sd["t2"] is not None and sd["out2"]:
                t, bound = sd["t2"], False
            else:
                t, bound = sd["tmax"], True
            ends.append((float(np.clip(u[i] + sd["sgn"] * t, 0.0, 1.0)), bound))
        (lo, blo), (hi, bhi) = ends
        out[nm] = (lo, hi, blo, bhi)
    return out


def _linear_pair(J, r0, u0, i, j):
    """Bounded linear least squares of r0 + J[:, (i, j)] du, du within [-u0, 1 - u0]: (chi2, u0 + du)."""
    # lazy import: scipy.optimize only for a pair ranking
    from scipy.optimize import lsq_linear

    A = J[:, [i, j]]
    if not np.any(A):
        return math.inf, np.array([u0[i], u0[j]])
    lb = np.array([-u0[i], -u0[j]])
    ub = np.array([1 - u0[i], 1 - u0[j]])
    res = lsq_linear(A, -r0, bounds=(lb - 1e-12, ub + 1e-12))
    return float(np.sum((r0 + A @ res.x) ** 2)), np.clip(np.array([u0[i], u0[j]]) + res.x, 0.0, 1.0)


def window_s(items: list[dict]) -> float | None:
    """Simulated time after the first contact the measured quantities need: the last measured event
    or forehead sample + WINDOW_MARGIN_S; None (a full run) when a throw distance or rest position is
    measured (they need the body at rest)."""
    if any(it["name"] in ("throw_distance_m", "rest_position_x_m", "rest_position_y_m") for it in items):
        return None
    ts = [float(it["value"]) for it in items if it["name"] in ms.EVENTS and "value" in it]
    ts += [float(it["t_s"]) for it in items if "t_s" in it]
    return round(max(ts, default=0.0) + WINDOW_MARGIN_S, 3)


def attribute(runner_path: str, base_params: dict, items: list[dict], priors: dict, x0: dict,
              candidates=None, workers=None, ray_address=None, progress=False, pairs: bool = True) -> dict:
    """The attribution of one case (module docstring). x0: the scenario's value of every prior."""
    if not items:
        raise VidreconError("measured: no measured quantity to compare with (add a [measured] table)")
    for n in candidates or ():
        if n not in priors:
            raise VidreconError(f"candidate {n}: not a prior (known: {', '.join(priors)})")
    base_params = dict(base_params)
    win = None
    if "sim.duration_after_contact_s" not in base_params:
        win = window_s(items)
        if win is not None:
            base_params["sim.duration_after_contact_s"] = win
    prob = Problem(runner_path, base_params, items, priors, workers, ray_address, progress)
    t0 = time.perf_counter()
    try:
        out = _attribute(prob, items, priors, x0, candidates, pairs)
    finally:
        prob.close()
    out["cost"] = {"simulations": prob.n_runs, "wall_s": round(time.perf_counter() - t0, 1),
                   "window_after_contact_s": base_params.get("sim.duration_after_contact_s"),
                   "window_rule": (f"last measured event / forehead sample + {WINDOW_MARGIN_S:g} s" if win is not None
                                   else "as given" if "sim.duration_after_contact_s" in base_params else
                                   "full run (a throw distance or rest position is measured)"),
                   "per_stage": prob.cost_report()}
    return out


def _attribute(prob: Problem, items, priors, x0, candidates, pairs) -> dict:
    # lazy import: scipy.stats (~0.3 s) only when an attribution runs, not for `vidrecon --help`
    from scipy.stats import chi2 as chi2_dist

    names = list(candidates) if candidates else [n for n in priors if priors[n].get("candidate", True)]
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
    prob.stage = "jacobian"
    J, jev = jacobian(prob, names, x0)
    effect = {nm: float(np.linalg.norm(J[:, j])) for j, nm in enumerate(names)}
    out["effect_sigma_per_range"] = {k: round(v, 3) for k, v in effect.items()}
    out["identifiability"] = identifiability(J, names)
    out["jacobian_sigma_per_range"] = {"quantities": [it["name"] for it in items],
                                       "columns": {nm: [round(float(x), 3) for x in J[:, j]]
                                                   for j, nm in enumerate(names)}}
    active = [nm for nm in names if effect[nm] >= MIN_EFFECT]
    left = {nm: f"no effect: the whole prior range moves the residual by {effect[nm]:.2f} sigma "
                f"(< {MIN_EFFECT:g}, linearised)" for nm in names if nm not in active}
    lnn = math.log(n)
    u0 = np.array([_u(priors[nm], x0[nm]) for nm in names])
    r0 = np.asarray(base["r"])
    models = {(): {"chi2": chi2_0, "bic": chi2_0, "fit": None}}
    # singles: scan (ends, middle, linearised optimum, the Jacobian's points), then LM on the best
    prob.stage = "single_scan"
    scan = {nm: {round(float(u0[names.index(nm)]), 9): chi2_0} for nm in active}
    for j, nm in enumerate(names):
        if nm in active:
            for side in (0, 1):
                e = jev[2 * j + side]
                scan[nm][round(_u(priors[nm], e["x"]), 9)] = e["chi2"]
    req = []
    for nm in active:
        j = names.index(nm)
        col = J[:, j]
        us = list(GRID_U)
        if col @ col > 0:
            us.append(float(np.clip(u0[j] - col @ r0 / (col @ col), 0.0, 1.0)))
        req += [(nm, u) for u in us]
    for (nm, u), e in zip(req, prob.evaluate([{**x0, nm: _x(priors[nm], u)} for nm, u in req])):
        scan[nm][round(float(u), 9)] = e["chi2"]
    prob.stage = "single_zoom"
    _zoom(prob, x0, scan, sorted(active, key=lambda nm: min(scan[nm].values()))[:N_ZOOM])
    prob.stage = "single_fits"
    top = sorted(active, key=lambda nm: min(scan[nm].values()))[:N_REFINE]
    fits1 = {nm: _LM([nm], [min(scan[nm], key=scan[nm].get)]) for nm in top}
    _lm_fits(prob, x0, list(fits1.values()))
    for nm in active:
        f = fits1.get(nm)
        c = min(min(scan[nm].values()), f.chi2 if f else math.inf)
        models[(nm,)] = {"chi2": c, "bic": c + lnn, "fit": f}
    best1 = min((m["chi2"] for k, m in models.items() if len(k) == 1), default=math.inf)
    if pairs and len(active) >= 2 and best1 > lnn:  # else no pair can beat the best single by BIC
        prob.stage = "pair_fits"
        ranked = sorted((_linear_pair(J, r0, u0, names.index(a), names.index(b)), a, b)
                        for a, b in itertools.combinations(active, 2))
        chosen = {(a, b): lin[1] for lin, a, b in ranked[:MAX_PAIRS]}
        # the best single with each of the other refined singles and with each of the next PAIR_SINGLES - 1
        # singles by their best chi2 (a pair the linearised rankings miss: an input acting nonlinearly)
        ranked1 = sorted(top, key=lambda nm: models[(nm,)]["chi2"])
        ranked_all = sorted(active, key=lambda nm: models[(nm,)]["chi2"])
        for other in [*ranked1[1:], *ranked_all[:PAIR_SINGLES]]:
            if other == ranked1[0]:
                continue
            a, b = sorted((ranked1[0], other), key=active.index)
            chosen.setdefault((a, b), _linear_pair(J, r0, u0, names.index(a), names.index(b))[1])

        def u_best(nm):
            f = fits1.get(nm)
            return float(f.u[0]) if f is not None and f.r is not None else min(scan[nm], key=scan[nm].get)

        # forward step: the best single plus the inputs that best fit what it leaves (the residual at
        # its fit, the baseline Jacobian's columns, bounded linear least squares)
        s1 = min(fits1, key=lambda nm: fits1[nm].chi2) if fits1 else None
        if s1 is not None and fits1[s1].r is not None:
            r1 = fits1[s1].r
            J1 = _jacobian_at(prob, names, active, {**x0, s1: _x(priors[s1], fits1[s1].u[0])}, r1, [s1])
            fwd = []
            for nm in active:
                j = names.index(nm)
                col = J1[:, j]
                if nm == s1 or not col @ col > 0:
                    continue
                du = float(np.clip(-(col @ r1) / (col @ col), -u0[j], 1.0 - u0[j]))
                fwd.append((float(np.sum((r1 + col * du) ** 2)), nm, u0[j] + du))
            for _, nm, u2 in sorted(fwd)[:FORWARD_PAIRS]:
                pr = tuple(sorted((s1, nm), key=active.index))
                chosen.setdefault(pr, np.array([u_best(s1) if x == s1 else u2 for x in pr]))

        events_only = not any("t_s" in it for it in items)
        g1 = PAIR_START_GRID_EVENTS if events_only else PAIR_START_GRID
        n_lm = PAIR_LM_STARTS if events_only else 1
        grid = [np.array(g) for g in itertools.product(g1, g1)]
        i_of = {nm: names.index(nm) for nm in active}
        starts = {pr: [ul, np.array([u_best(pr[0]), u_best(pr[1])]), np.array([u_best(pr[0]), u0[i_of[pr[1]]]]),
                       np.array([u0[i_of[pr[0]]], u_best(pr[1])]), *grid]  # the two single fits: cached
                  for pr, ul in chosen.items()}
        flat = [(pr, u) for pr, us in starts.items() for u in us]
        ev = prob.evaluate([_point(prob, x0, pr, u) for pr, u in flat])
        tried = {}
        for (pr, u), e in zip(flat, ev):
            tried.setdefault(pr, {}).setdefault(prob.key(dict(zip(pr, np.round(u, 9)))), (e["chi2"], u))
        # LM from the best n_lm distinct starts of each pair; the pair keeps its best fit (never worse
        # than its best start, since an LM fit begins with its start)
        fits2 = {pr: [_LM(pr, u) for _, u in sorted(tried[pr].values(), key=lambda cu: cu[0])[:n_lm]]
                 for pr in chosen}
        _lm_fits(prob, x0, [f for fs in fits2.values() for f in fs])
        for pr, fs in fits2.items():
            f = min(fs, key=lambda f_: f_.chi2)
            models[pr] = {"chi2": f.chi2, "bic": f.chi2 + 2 * lnn, "fit": f,
                          "chi2_linearised": next((lin[0] for lin, a, b in ranked if (a, b) == pr), None)}
    recheck = _weak_recheck(prob, x0, names, effect, models, scan, chi2_0, lnn)
    if recheck:
        out["weak_recheck"] = recheck
    out["models"] = [{"inputs": list(k), "chi2": round(m["chi2"], 4), "bic": round(m["bic"], 4),
                      "delta_bic_vs_baseline": round(chi2_0 - m["bic"], 4)}
                     for k, m in sorted(models.items(), key=lambda kv: kv[1]["bic"])]
    best_k, best = min(models.items(), key=lambda kv: kv[1]["bic"])
    dbic = chi2_0 - best["bic"]
    out["criterion"] = (f"BIC = chi2 + k ln n (n = {n}); a model is claimed if it beats the baseline by >= "
                        f"{CLAIM_DBIC:g}, its chi2 is within chi2_95(n - k) and the residual left along a measured "
                        f"series is not structured (lag-1 z <= {STRUCTURE_Z:g})")
    if not best_k or dbic < CLAIM_DBIC:
        for nm in active:
            left.setdefault(nm, f"did not earn its place: best single fit chi2 {models[(nm,)]['chi2']:.2f} "
                                f"(dBIC {chi2_0 - models[(nm,)]['bic']:.2f} < {CLAIM_DBIC:g})")
        out["not_identifiable"] = _not_identifiable(priors, names, effect, recheck, (), left)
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
    fit = best["fit"]
    prob.stage = "profiles"
    xb = {nm: _x(priors[nm], fit.u[i]) for i, nm in enumerate(best_k)}
    iv_u = _profile(prob, x0, fit, thr)
    iv = {nm: (_x(priors[nm], lo), _x(priors[nm], hi), alo, ahi) for nm, (lo, hi, alo, ahi) in iv_u.items()}
    after_ev = prob.evaluate([{**x0, **xb}])[0]
    structure = residual_structure(items, after_ev["r"]) if after_ev["r"] is not None else None
    structured = bool(structure and structure["structured"])
    consistent = chi2_min <= crit and not structured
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
    out["not_identifiable"] = _not_identifiable(priors, names, effect, recheck, best_k, left)
    weak = {nm for w in out["identifiability"]["not_separable"] for nm in w["combination"]}
    for nm in left:
        if nm in weak:
            left[nm] += "; part of a combination the data cannot separate (identifiability)"
    status = "explained" if consistent else "partly_explained"
    out.update(status=status, claim=changed if consistent else None, fitted=changed,
               chi2_after=round(chi2_min, 4), chi2_95_after=round(crit, 4), delta_bic=round(dbic, 4),
               birge_ratio_squared=round(birge2, 4), left_alone=left,
               quantities=_quantities(items, base, after_ev), simulations=prob.n_runs, engine=prob.engine)
    if structure:
        out["residual_structure"] = structure
    if structured and chi2_min <= crit:
        out["note"] = (f"the selected inputs reduce chi2 {chi2_0:.1f} -> {chi2_min:.1f} (within chi2_95 {crit:.1f}), "
                       f"but the measured series' residual left is structured (lag-1 z = {structure['z']:.2f} > "
                       f"{STRUCTURE_Z:g}: smoother than independent noise of the stated sigma): a systematic miss, "
                       "so the values are a calibration, not a claimed cause")
    elif not consistent:
        out["note"] = (f"the selected inputs reduce chi2 {chi2_0:.1f} -> {chi2_min:.1f} but the fit still misses "
                       f"(> {crit:.1f}): their values are a calibration, not a claimed cause; the intervals are "
                       f"inflated by the Birge ratio (x{math.sqrt(birge2):.2f})")
    return out


def _zoom(prob: Problem, x0: dict, scan: dict, names) -> None:
    """Bracket halving of each single's scan (chi2 against u, updated in place): per round, the midpoints
    between the best scanned point and its two neighbours are simulated (one batch for all `names`),
    ZOOM_ROUNDS rounds, or until both neighbours are within ZOOM_TOL. A valley narrower than the scan step
    that the coarse scan touches (its best point lies on the valley's flank) is followed to its floor."""
    for _ in range(ZOOM_ROUNDS):
        req = []
        for nm in names:
            us = sorted(scan[nm])
            ub = min(scan[nm], key=scan[nm].get)
            i = us.index(ub)
            for nb in ([us[i - 1]] if i > 0 else []) + ([us[i + 1]] if i + 1 < len(us) else []):
                if abs(nb - ub) > ZOOM_TOL:
                    req.append((nm, round(0.5 * (ub + nb), 9)))
        if not req:
            return
        for (nm, u), e in zip(req, prob.evaluate([{**x0, nm: _x(prob.priors[nm], u)} for nm, u in req])):
            scan[nm][u] = e["chi2"]


def _jacobian_at(prob: Problem, names, active, xf: dict, rf, skip) -> np.ndarray:
    """d r / d u at the point xf (whose residual is rf) by forward differences of FD_STEP (backwards at the
    upper bound), for the `active` inputs not in `skip` (their other columns 0): n x len(names)."""
    cols = [nm for nm in active if nm not in skip]
    hs = {nm: (FD_STEP if _u(prob.priors[nm], xf[nm]) + FD_STEP <= 1.0 else -FD_STEP) for nm in cols}
    pts = [{**xf, nm: _x(prob.priors[nm], _u(prob.priors[nm], xf[nm]) + hs[nm])} for nm in cols]
    J = np.zeros((len(prob.items), len(names)))
    for nm, e in zip(cols, prob.evaluate(pts)):
        if e["r"] is not None:
            J[:, names.index(nm)] = (np.asarray(e["r"]) - np.asarray(rf)) / hs[nm]
    return J


def residual_structure(items, r) -> dict | None:
    """Structure left in the residual along each measured series (the forehead X and Z, in time order): the
    lag-1 sum S = sum_i r_i r_(i+1) in units of the stated sigma. Independent residuals of unit variance (what
    chi2_95 assumes too) give E[S] = 0 and Var[S] = m - 1 per series of m samples, so z = S / sqrt(sum (m - 1))
    is ~N(0, 1); z > STRUCTURE_Z (one-sided 5 %) says the residual is a smooth systematic miss, not noise,
    whatever its chi2. None without a series of >= 3 samples."""
    groups: dict = {}
    for i, it in enumerate(items):
        if "t_s" in it:
            groups.setdefault(it.get("axis"), []).append((float(it["t_s"]), float(r[i])))
    lag1, terms = 0.0, 0
    for g in groups.values():
        v = [x for _, x in sorted(g)]
        lag1 += float(sum(a * b for a, b in zip(v, v[1:])))
        terms += len(v) - 1
    if terms < 2:
        return None
    z = lag1 / math.sqrt(terms)
    return {"lag1_sum": round(lag1, 4), "terms": terms, "z": round(z, 3), "structured": z > STRUCTURE_Z,
            "definition": "z = sum r_i r_(i+1) / sqrt(terms) over each series in time order (r in stated sigma); "
                          f"> {STRUCTURE_Z:g}: structured (one-sided 5 % for independent noise)"}


def _best_u(models, scan, key):
    """Positions u of a model's best point: its LM fit, or for a single the scan point when better."""
    m = models[key]
    f = m["fit"]
    if f is not None and f.r is not None and f.chi2 <= m["chi2"] + 1e-9:
        return np.asarray(f.u, float)
    if len(key) == 1 and key[0] in scan:
        return np.array([min(scan[key[0]], key=scan[key[0]].get)])
    return None


def _weak_recheck(prob, x0, names, effect, models, scan, chi2_0, lnn) -> dict:
    """Inputs too weak at the baseline to be located within their prior (whole range < IDENT_EFFECT
    sigma, linearised) are re-linearised at the best model's fit (central differences); one that acts
    there (>= IDENT_EFFECT) is fitted with the selected input (if it is a single) and in place of each
    selected input: from the others' fitted values and the weak input at RECHECK_U, then LM. The models
    join the BIC comparison. Returns {input: {effect at the fit, models tried}}."""
    weak = [nm for nm in names if effect[nm] < IDENT_EFFECT]
    bk, bm = min(models.items(), key=lambda kv: kv[1]["bic"])
    if not weak or not bk or chi2_0 - bm["bic"] < CLAIM_DBIC:
        return {}
    ub = _best_u(models, scan, bk)
    wk = [nm for nm in weak if nm not in bk]
    if ub is None or not wk:
        return {}
    prob.stage = "weak_recheck"
    xf = _point(prob, x0, bk, ub)
    Jw, _ = jacobian(prob, wk, xf)
    out, new = {}, {}
    for j, nm in enumerate(wk):
        eff = float(np.linalg.norm(Jw[:, j]))
        out[nm] = {"effect_at_fit_sigma_per_range": round(eff, 3), "at": list(bk), "models": []}
        if eff < IDENT_EFFECT:
            continue
        cands = [tuple(x for x in bk if x != drop) + (nm,) for drop in bk]
        if len(bk) == 1:
            cands.append(tuple(bk) + (nm,))
        for m in cands:
            m = tuple(sorted(m, key=names.index))
            if m not in models and m not in new:
                new[m] = nm
    if not new:
        return out
    fixed = dict(zip(bk, ub))
    flat = [(m, np.array([float(fixed[x]) if x != w else gu for x in m]))
            for m, w in new.items() for gu in RECHECK_U]
    ev = prob.evaluate([_point(prob, x0, m, u) for m, u in flat])
    start = {}
    for (m, u), e in zip(flat, ev):
        if m not in start or e["chi2"] < start[m][1]:
            start[m] = (u, e["chi2"])
    fits = {m: _LM(m, start[m][0]) for m in new}
    _lm_fits(prob, x0, list(fits.values()))
    for m, f in fits.items():
        models[m] = {"chi2": f.chi2, "bic": f.chi2 + len(m) * lnn, "fit": f, "recheck": True}
        out[new[m]]["models"].append({"inputs": list(m), "chi2": round(f.chi2, 4)})
    return out


def _not_identifiable(priors, names, effect, recheck, best_k, left) -> list[dict]:
    """The candidates the data cannot locate within their prior (whole-range effect < IDENT_EFFECT sigma
    at the baseline and, when re-checked, at the fit) and not selected: their 95 % interval is their
    prior. Their left_alone reason says so."""
    out = []
    for nm in names:
        if nm in best_k or effect[nm] >= IDENT_EFFECT:
            continue
        rc = recheck.get(nm)
        if rc and rc["effect_at_fit_sigma_per_range"] >= IDENT_EFFECT:
            tried = ", ".join(f"{'+'.join(m['inputs'])} chi2 {m['chi2']:.2f}" for m in rc["models"])
            left[nm] = (f"weak at the baseline ({effect[nm]:.2f} sigma over its prior) but acts at the fit of "
                        f"{'+'.join(rc['at'])} ({rc['effect_at_fit_sigma_per_range']:.2f} sigma); tried: {tried}; "
                        "did not earn its place")
            continue
        p = priors[nm]
        at_fit = f", {rc['effect_at_fit_sigma_per_range']:.2f} at the fit" if rc else ""
        why = (f"not identifiable: its whole prior range moves the residual by {effect[nm]:.2f} sigma at the "
               f"baseline{at_fit} (< {IDENT_EFFECT:g}: even alone the data cannot locate it within its prior); "
               f"95 % interval = its prior [{p['low']:g}, {p['high']:g}]")
        left[nm] = why
        out.append({"input": nm, "key": p["key"], "group": p.get("group"),
                    "effect_sigma_per_range": round(effect[nm], 3),
                    "effect_at_fit_sigma_per_range": rc["effect_at_fit_sigma_per_range"] if rc else None,
                    "ci95": [p["low"], p["high"]], "note": why})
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
    cost = doc.get("cost")
    if cost:
        per = ", ".join(f"{st} {c['simulations']}" for st, c in cost["per_stage"].items())
        cpu = [c["cpu_s_per_simulation"] for c in cost["per_stage"].values() if c["simulations"]]
        L += [f"Cost: {cost['simulations']} simulations ({per}) in {cost['wall_s']:g} s wall, "
              f"{min(cpu):.2f}-{max(cpu):.2f} s CPU per simulation; window {cost['window_after_contact_s']} s after "
              f"the first contact ({cost['window_rule']})", ""]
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


__all__ = ["attribute", "identifiability", "load_case", "markdown", "residual_structure", "run_for_scenario", "runner",
           "window_s"]
