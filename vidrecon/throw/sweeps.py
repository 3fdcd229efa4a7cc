"""Sweep adapter of the seed 004 throw models: the `vidrecon sweep` runner
`vidrecon.throw.sweeps:sweep_runner` (kept out of the physics modules projection.py / montecarlo.py)."""
from __future__ import annotations

import numpy as np

from vidrecon.config import load_defaults
from vidrecon.throw import montecarlo
from vidrecon.throw.projection import FIXABLE, MODELS, sample_inputs, throw_distance

RUNNER_KEYS = {"model", "population", "n_mc", "speed_mps", "distance_m", "dt_s", *FIXABLE}


def sweep_runner(params: dict, seed: int) -> dict:
    """`vidrecon sweep` runner for the seed 004 models (see vidrecon.sweep).

    params: model ("wrap" | "forward", default "wrap"), population ("adult"), n_mc (samples per
    run, default 1), any of FIXABLE (held at that value; the rest drawn from Appendix 2 with the
    run's seed), and exactly one of
      speed_mps  -> the throw distance distribution at that collision speed: throw_mean_m,
                    throw_sd_m, throw_p0_1_m, throw_p50_m, throw_p99_9_m (and the phase
                    distances of the first sample);
      distance_m -> the eq. 29 / 31 regressions of an n_mc-sample Monte Carlo (speeds uniform
                    on the [montecarlo.<model>] range of defaults/throw.toml) evaluated at that
                    distance: v_lower_mps, v_mean_mps, v_upper_mps and the fit coefficients.
    """
    unknown = sorted(k for k in params if k not in RUNNER_KEYS and not k.startswith("_"))
    if unknown:
        raise ValueError(f"unknown parameter(s) {unknown}; known: {sorted(RUNNER_KEYS)}")
    model = params.get("model", "wrap")
    if model not in MODELS:
        raise ValueError(f"model must be 'wrap' or 'forward', got {model!r}")
    if ("speed_mps" in params) == ("distance_m" in params):
        raise ValueError("give exactly one of speed_mps or distance_m")
    n = int(params.get("n_mc", 1))
    population = params.get("population", "adult")
    fixed = {k: params[k] for k in FIXABLE if k in params}
    dt = float(params.get("dt_s", 5e-3))
    if "speed_mps" in params:
        inp = sample_inputs(n, seed, population, fixed)
        kw = {"dt": dt} if model == "forward" else {}
        out = throw_distance(model, np.full(n, float(params["speed_mps"])), inp, **kw)
        s = out["S_total_m"]
        res = {
            "throw_mean_m": float(s.mean()),
            "throw_sd_m": float(s.std(ddof=1)) if n > 1 else 0.0,
            "throw_p0_1_m": float(np.quantile(s, 0.001)),
            "throw_p50_m": float(np.quantile(s, 0.5)),
            "throw_p99_9_m": float(np.quantile(s, 0.999)),
        }
        for k, v in out.items():
            if k.startswith("S_") and k != "S_total_m":
                res[f"first_{k}"] = float(v[0])
        return res
    conf = load_defaults("throw")["montecarlo"]
    conf["forward_dt_s"] = dt
    result, _, _ = montecarlo.run(model, n, seed, conf, fixed, population)
    d = float(params["distance_m"])
    res = {f"v_{k}_mps": float(montecarlo.predict(model, c, d)) for k, c in result["fits"].items()}
    for k, c in result["fits"].items():
        for name, val in c.items():
            res[f"{k}_{name}"] = float(val)
    return res
