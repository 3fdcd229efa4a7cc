"""Simulation level: the simulated forehead against the tracked one, traced to a scenario
parameter and fitted with a bounded optimiser over a few simulations.

SIGNATURE  the forehead of the MuJoCo reconstruction (sim.json series, driven by the measured
           vehicle motion) departs from the tracked `pedestrian_head` point (world X, Z on its
           declared plane) by more than the tracking noise.
PARAMS     one scenario parameter at a time (dotted override key, e.g. the pedestrian's initial
           velocity along X `pedestrian.velocity_mps[0]`, `contact.damping_scale`,
           `friction.ground_mu` -- see vidrecon/simulate/scenario_defaults.toml), within bounds.
FIT        scipy minimize_scalar (bounded, Brent) of the forehead RSS over the parameter: each
           evaluation is one simulation (vidrecon.simulate.casefile.run_case) over the tracked window.
TEST       dBIC (vidrecon.effects) of the fitted against the scenario's value, k = 1; the 95 %
           interval is where n_eff ln(RSS / RSS_min) rises by 3.84 (profile, chi-square 1 dof), read
           from a parabola through the evaluations around the minimum.

attribute_case: the same question with no parameter listed -- every prior of
vidrecon/defaults/sim_priors.toml searched by vidrecon.simulate.attribution.attribute (Jacobian,
identifiability, BIC forward selection, profile intervals), each evaluation a run of the case
(case_runner: vidrecon.simulate.casefile.run_case over the clip), the measured quantities the
tracked forehead (X, Z every ATTR_STEP_FRAMES frames, sigma ATTR_SIGMA_M) at its video times.
"""
from __future__ import annotations

import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.optimize import minimize_scalar

from vidrecon.case import load_case
from vidrecon.clock import Clock
from vidrecon.effects import Finding, earns, lag1, param, rms
from vidrecon.errors import VidreconError
from vidrecon.rundir import RunDir
from vidrecon.simulate import attribution as at, measured as ms, scenario as sc
from vidrecon.simulate.casefile import case_scenario, read_tracks, run_case
from vidrecon.simulate.run import summary_scalars

NAME = "simulation_parameter"
LEVEL = "simulation"
FAST = {"duration_after_contact_s": 0.3, "write_mcap": False, "progress": False, "stop_at_rest": False}


def forehead_series(sim: dict, t):
    """Simulated forehead world (X, Z) (m) at frame times t (s, table time = tracks' t): the sim's
    series after first contact; before it the pedestrian holds its posture and moves with its
    initial velocity."""
    s = sim["series"]
    tc = float(sim["events"]["first_vehicle_contact_table_s"] or 0.0)
    ts = np.asarray(s["t_s"], float) + tc
    x, z = np.asarray(s["forehead_x_m"], float), np.asarray(s["forehead_z_m"], float)
    v = np.asarray(sim["inputs"]["pedestrian"].get("velocity_mps", [0, 0, 0]), float)
    t = np.asarray(t, float)
    xo = np.where(t >= tc, np.interp(t, ts, x), x[0] - v[0] * (tc - t))
    zo = np.where(t >= tc, np.interp(t, ts, z), z[0] - v[2] * (tc - t))
    return np.column_stack([xo, zo])


def forehead_residual_mm(sim: dict, tracks: dict, head: str):
    """Tracked - simulated forehead (X, Z), mm, at the head's tracked frames."""
    d = tracks[head]
    return 1000.0 * (np.column_stack([d["x"], d["z"]]) - forehead_series(sim, d["t"]))


def _set(overrides: dict, key: str, value: float, base: dict):
    """Override `key` (dotted; `name[i]` sets one element of a list) to value."""
    if key.endswith("]"):
        k, i = key[:-1].split("[")
        cur = list(base.get(k, [0.0, 0.0, 0.0]))
        cur[int(i)] = float(value)
        overrides[k] = cur
    else:
        overrides[key] = float(value)
    return overrides


def simulate(case_path, run_dir, key, value, base_overrides=None, work=None, conf=None):
    """One simulation with `key` = value in a scratch copy of the run folder; returns sim.json content.
    conf: [simulate] settings instead of FAST."""
    src = RunDir(run_dir)
    with tempfile.TemporaryDirectory(dir=work) as tmp:
        dst = RunDir(tmp)
        for art in ("vehicle_motion", "vehicle_motion_meta", "tracks", "tracks_meta", "motion"):
            if src.exists(art):
                shutil.copy(src.path(art), dst.path(art))
        ov = dict(base_overrides or {})
        if value is not None:
            ov = _set(ov, key, value, {"pedestrian.velocity_mps": [0.0, 0.0, 0.0], **ov})
        return run_case(case_path, tmp, dict(FAST if conf is None else conf), ov or None)


def fit_parameter(case_path, run_dir, key, bounds, declared, head=None, max_sims=12, threshold=10.0):
    """Bounded fit of one scenario parameter to the tracked forehead. Returns a result dict."""
    case = load_case(case_path)
    tracks = RunDir(run_dir).read_tracks()
    head = head or next((t.name for t in case.track if t.body == "pedestrian_head" and t.name in tracks), None)
    if head is None:
        return {"status": "no tracked pedestrian_head point"}
    evals = {}

    def rss(p):
        p = float(p)
        if p not in evals:
            r = forehead_residual_mm(simulate(case_path, run_dir, key, p), tracks, head)
            evals[p] = r
        r = evals[p]
        return float(np.sum(r * r))

    r0 = forehead_residual_mm(simulate(case_path, run_dir, key, declared), tracks, head)
    evals[float(declared)] = r0
    res = minimize_scalar(rss, bounds=bounds, method="bounded",
                          options={"xatol": 1e-3 * (bounds[1] - bounds[0]), "maxiter": max_sims})
    p_hat = float(res.x)
    rss(p_hat)
    r1 = evals[p_hat]
    rho = 0.5 * (lag1(r1[:, 0]) + lag1(r1[:, 1]))
    dbic, ne, ok = earns(float(np.sum(r0 * r0)), float(np.sum(r1 * r1)), r1.size, 1, rho, threshold)
    # profile interval: n_eff ln(RSS/RSS_min) <= 3.84, from a parabola through the nearest evaluations
    ps = np.array(sorted(evals))
    q = np.array([ne * np.log(np.sum(evals[p] ** 2) / np.sum(r1 * r1)) for p in ps])
    near = np.argsort(np.abs(ps - p_hat))[: min(5, len(ps))]
    lo = hi = None
    if len(near) >= 3:
        c = np.polyfit(ps[near] - p_hat, q[near], 2)
        if c[0] > 0:
            half = float(np.sqrt(3.84 / c[0]))
            lo, hi = p_hat - half, p_hat + half
    return {"parameter": key, "value": p_hat, "ci95": [lo, hi], "declared": float(declared), "bounds": list(bounds),
            "simulations": len(evals), "head": head,
            "forehead_rms_mm_before": rms(r0), "forehead_rms_mm_after": rms(r1),
            "test": {"criterion": "dBIC of the fitted parameter vs the scenario's value, k = 1", "delta_bic": dbic,
                     "n_eff": ne, "threshold": threshold, "passed": bool(ok)},
            "evaluations": [{"value": float(p), "forehead_rms_mm": rms(evals[p])} for p in ps]}


CASE_RUNNER = "vidrecon.effects.sim_parameters:case_runner"
ATTR_STEP_FRAMES = 10     # forehead samples of attribute_case: every 10th tracked frame
ATTR_SIGMA_M = 0.003      # their 1-sigma (m): sub-pixel tracking of the forehead target (1 px ~ 8 mm at 9 m)
ATTR_MARGIN_S = 0.02      # each run stops this long after the last tracked forehead sample


def case_runner(params: dict, seed: int) -> dict:
    """Sweep runner of attribute_case: one run of the case (params "case", "run_dir"; scenario
    override keys as values; "sim.*" keys are [simulate] settings) -> summary scalars plus the
    forehead (X, Z) at table times params["_forehead_t0_s"] + params["_forehead_t_s"] as
    "forehead_x_m@T", "forehead_z_m@T" (T as given: s from the impact frame), stop_reason, t_end_s."""
    t0, c0 = time.perf_counter(), time.process_time()
    p = dict(params)
    case_path, run_dir = p.pop("case"), p.pop("run_dir")
    ts = np.asarray(p.pop("_forehead_t_s", None) or [], float)
    t_ref = float(p.pop("_forehead_t0_s", 0.0))
    conf = dict(FAST)
    over = {}
    for k, v in p.items():
        if k.startswith("sim."):
            conf[k[4:]] = v
        elif not k.startswith("_"):
            over[k] = v
    sim = simulate(case_path, run_dir, None, None, base_overrides=over, conf=conf)
    out = summary_scalars(sim)
    out["stop_reason"] = sim["run"]["stop_reason"]
    s = sim.get("series") or {}
    out["t_end_s"] = float(s["t_s"][-1]) if s.get("t_s") else None
    if len(ts):
        xz = forehead_series(sim, t_ref + ts)
        for ax, col in (("x", 0), ("z", 1)):
            for ti, vi in zip(ts, xz[:, col]):
                out[f"forehead_{ax}_m@{ti:g}"] = float(vi)
    out["seed"] = int(seed)
    out["sim_wall_s"] = time.perf_counter() - t0
    out["sim_cpu_s"] = time.process_time() - c0
    return out


def case_measured(case, run_dir, head: str, t_ref: float) -> dict:
    """The tracked forehead as a [measured] table (vidrecon.simulate.measured): X, Z every
    ATTR_STEP_FRAMES frames, times from t_ref (the impact frame's table time)."""
    d = read_tracks(RunDir(run_dir).tracks)[head]
    sl = slice(0, None, ATTR_STEP_FRAMES)
    return {"source": f"{RunDir(run_dir).tracks} ({head}, every {ATTR_STEP_FRAMES} frames)",
            "forehead": {"t_s": [round(float(t) - t_ref, 6) for t in d["t"][sl]], "x_m": [float(x) for x in d["x"][sl]],
                         "z_m": [float(z) for z in d["z"][sl]], "sigma_m": ATTR_SIGMA_M}}


def attribute_case(case_path, run_dir, candidates=None, workers=2, progress=False) -> dict:
    """Which approximated inputs explain the tracked forehead (module docstring): the attribution
    document of vidrecon.simulate.attribution.attribute, plus "case", "head", "priors" and
    "measured_definition". Needs run_dir's vehicle_motion.csv, tracks.csv and motion.json."""
    case = load_case(case_path)
    head = next((t.name for t in case.track if t.body == "pedestrian_head"), None)
    if head is None:
        raise VidreconError(f"{case.path}: no tracked pedestrian_head point: nothing to attribute")
    rd = RunDir(run_dir)
    mo = rd.read_motion()
    if mo.get("t_impact_s") is None:
        raise VidreconError(f"{rd.motion}: no impact time (the case's impact_frame): the forehead samples are timed "
                            "from it")
    t_ref = float(mo["t_impact_s"])
    m = ms.validate_measured(case_measured(case, run_dir, head, t_ref), f"{case.path.name}: forehead")
    items = ms.measured_items(m)
    scn = case_scenario(case, Path(run_dir))
    pri_all = ms.priors_for(scn)
    # the vehicle's motion is measured (vehicle_motion.csv drives the simulated vehicle): its priors do not apply
    pri = {k: v for k, v in pri_all.items() if not v["key"].startswith("vehicle.motion.")}
    x0 = at.baseline_values(sc.merged(scn), pri)
    base = {"case": str(case.path), "run_dir": str(Path(run_dir).resolve()), "_forehead_t0_s": t_ref,
            "sim.duration_after_contact_s": round(max(m["forehead"]["t_s"]) + ATTR_MARGIN_S, 3)}
    doc = at.attribute(CASE_RUNNER, base, items, pri, x0, candidates, workers, None, progress)
    return {"case": str(case.path), "scenario": f"{case.path.parent.name}/{case.path.name} (case run)", "head": head,
            "priors": pri,
            "priors_left_out": {k: "the vehicle's motion is measured (vehicle_motion.csv), not a scenario input"
                                for k in pri_all if k not in pri},
            "measured_definition": (f"tracked forehead {head} (world X, Z) every {ATTR_STEP_FRAMES} frames, sigma "
                                    f"{1000 * ATTR_SIGMA_M:g} mm, times from the impact frame (t = {t_ref:.4f} s)"),
            **doc}


RUN_INPUTS = ("calibration", "vehicle_motion", "vehicle_motion_meta", "tracks", "tracks_meta", "motion")


def corrected_run(case_path, run_dir, out_dir, fitted: list[dict]) -> Path:
    """The case simulated again with the fitted inputs ([{"key", "fitted"}], e.g. attribute_case's
    "claim") in out_dir, with copies of run_dir's calibration, tracks and motion (so `compare` runs
    there) and the run's own [simulate] settings; returns the path of out_dir's sim.json."""
    src, dst = RunDir(run_dir), RunDir(out_dir)
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    for art in RUN_INPUTS:
        if src.exists(art):
            shutil.copy(src.path(art), dst.path(art))
    run_case(case_path, out_dir, None, {f["key"]: float(f["fitted"]) for f in fitted} or None)
    return dst.sim


def sim_forehead_path(sim: dict, fps: float, frames: int) -> dict:
    """The simulated forehead at frame times 0..frames-1 (for rendering a twin experiment)."""
    t = Clock.evenly(frames, fps).times_s
    xz = forehead_series(sim, t)
    rot = sim["series"].get("body_rotation_deg")
    ang = None
    if rot is not None:
        tc = float(sim["events"]["first_vehicle_contact_table_s"] or 0.0)
        ts = np.asarray(sim["series"]["t_s"], float) + tc
        ang = np.radians(np.interp(t, ts, np.asarray(rot, float) - float(rot[0]))).tolist()
    out = {"t_s": t.tolist(), "x_m": xz[:, 0].tolist(), "z_m": xz[:, 1].tolist()}
    if ang is not None:
        out["angle_rad"] = ang
    return out


def detect(ctx, conf):
    """Each listed scenario parameter fitted to the tracked forehead (opt-in: simulation_parameters).
    Reads the final run of the diagnosis (ctx.cache["final_run"]: (case path, run folder, motion doc))."""
    case_path, run_dir, m_final = ctx.cache.get("final_run", (None, None, {}))
    if not conf["simulation_parameters"] or "speed_at_impact_mps" not in m_final:
        return []
    if not any(t.body == "pedestrian_head" for t in ctx.case.track) or not (ctx.case.vehicle or {}).get("profile"):
        return []
    out = []
    for item in conf["simulation_parameters"]:
        try:
            r = fit_parameter(case_path, run_dir, item["key"], (float(item["lo"]), float(item["hi"])),
                              float(item.get("declared", 0.0)), max_sims=int(conf["simulation_max_runs"]),
                              threshold=conf["bic_threshold"])
        except (VidreconError, KeyError, ValueError) as e:
            out.append(Finding(NAME, LEVEL, {"key": item.get("key")}, {"status": f"not fitted: {e}"}, claimed=False))
            continue
        if "status" in r:
            continue
        lo, hi = r["ci95"]
        p = param(r["value"], ((hi - lo) / 3.92) if lo is not None else np.inf, "as the scenario key",
                  key=r["parameter"], declared=r["declared"], bounds=r["bounds"])
        if lo is not None:
            p["ci95"] = [lo, hi]
        ok = bool(r["test"]["passed"] and lo is not None and not (lo <= r["declared"] <= hi))
        ev = {"signature": "the simulated forehead departs from the tracked one", "test": r["test"],
              "simulations": r["simulations"], "evaluations": r["evaluations"],
              "residual_before": {"forehead_rms_mm": r["forehead_rms_mm_before"]},
              "residual_after": {"forehead_rms_mm": r["forehead_rms_mm_after"]}, "level_unit": "mm"}
        out.append(Finding(NAME, LEVEL, {"parameter": p}, ev, claimed=ok, rerun=["simulate"]))
    return out


def apply(finding, state):
    """Nothing later depends on it: the fitted parameter is reported (the simulate stage re-ran)."""


__all__ = ["apply", "attribute_case", "case_measured", "case_runner", "corrected_run", "detect", "fit_parameter",
           "forehead_residual_mm", "forehead_series", "sim_forehead_path", "simulate"]
