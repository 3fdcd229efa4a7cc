"""Forward- and wrap-projection models of Wood, Simms and Walsh (seed 004, eqs. 1-28), vectorised.

Every function takes numpy arrays (one element per Monte Carlo sample) and returns arrays; SI
units (m, s, kg, m/s, rad). The input distributions are those of seed 004 Appendix 2
(`sample_inputs`). Where the seed text is garbled or self-inconsistent, the choice made here is
stated at the function (and in docs/throw.md):

- eq. 8 (fall-over ODE): its second row as printed is dimensionally inconsistent; we integrate
  eqs. 4-7 directly, which reproduce row 1 of eq. 8 exactly.
- eq. 13: printed with V_proj; the slide starts from V_projf of eq. 12 (as eq. 28 does for wrap).
- eq. 17: printed as V_h = 0.649^(1+-0.13t) V_cp^0.1665, i.e. V_h ~ 1 m/s at V_cp = 10 m/s,
  which would make the stated cap V_h <= V_cp vacuous; we read it, like eq. 20, as the ratio
  V_h / V_cp = 0.649^(1+-0.13t) V_cp^0.1665, capped at 1.
- normal distributions are truncated at +-3 SD (the seed gives none; untruncated normals give
  negative masses or retardation); the impact time uses the seed's own limits [0.01, 0.14] s.
- e = 0.12 - 0.006 V_col is clipped at 0 (it goes negative above 20 m/s).
"""
from __future__ import annotations

import math

import numpy as np
from scipy import special

from vidrecon.throw.handcalc import G_MPS2

# --- seed 004 Appendix 2 -----------------------------------------------------------------------

APPENDIX2 = {
    "vehicle_mass_log_mean": 7.0723,  # ln(kg)
    "vehicle_mass_log_sd": 0.212,
    "ped_mass_kg": {"adult": (68.37, 16.13), "child": (30.9, 11.7)},  # normal mean, SD
    "ped_height_m": {"adult": (1.477, 1.873), "child": (0.87, 1.7)},  # uniform min, max
    "gyration_over_height": (0.23, 0.0175),  # k/L normal mean, SD
    "cg_over_height": (0.57, 0.0152),  # h/L normal mean, SD (printed "k/L" in the seed's table)
    "impact_time_s": (0.056, 0.024, 0.01, 0.14),  # normal mean, SD, min, max (forward)
    "mu": (0.561, 0.101),  # coefficient of retardation, normal mean, SD
    "restitution": (0.12, -0.006),  # e = 0.12 - 0.006 V_col (m/s)
    "braking_fraction": 0.85,  # wrap: braking in 85 % of cases (KOB)
}
TRUNC_SD = 3.0

# one independent random stream per variable (SeedSequence.spawn in this order), so fixing one
# input never changes the draws of the others
STREAMS = (
    "vehicle_mass_kg", "ped_mass_kg", "ped_height_m", "gyration_ratio", "cg_ratio", "impact_time_s",
    "mu", "t16", "t17", "t21", "t22", "braking", "v_col_mps",
)
FIXABLE = ("vehicle_mass_kg", "ped_mass_kg", "ped_height_m", "mu", "braking", "impact_time_s",
           "gyration_m", "cg_height_m")


def _truncnorm(rng, n, mean, sd, lo=None, hi=None):
    """Normal(mean, sd) truncated to [lo, hi] (default +-3 SD) by inverse CDF: one uniform each."""
    lo = mean - TRUNC_SD * sd if lo is None else lo
    hi = mean + TRUNC_SD * sd if hi is None else hi
    a, b = special.ndtr((lo - mean) / sd), special.ndtr((hi - mean) / sd)
    return mean + sd * special.ndtri(a + (b - a) * rng.random(n))


def streams(seed: int) -> dict:
    """Independent numpy Generators, one per input variable, from one seed."""
    children = np.random.SeedSequence(seed).spawn(len(STREAMS))
    return {name: np.random.default_rng(c) for name, c in zip(STREAMS, children)}


def sample_inputs(n: int, seed: int, population: str = "adult", fixed: dict | None = None) -> dict:
    """n samples of the Appendix 2 inputs (arrays). `fixed` replaces a variable by a constant.

    Keys: vehicle_mass_kg, ped_mass_kg, ped_height_m, gyration_m (k), cg_height_m (h),
    impact_time_s, mu, braking (bool), and the standard normals t16, t17, t21, t22 of eqs. 16,
    17, 21, 22 (each truncated at +-3).
    """
    if population not in APPENDIX2["ped_mass_kg"]:
        raise ValueError(f"population must be 'adult' or 'child', got {population!r}")
    fixed = dict(fixed or {})
    unknown = set(fixed) - set(FIXABLE)
    if unknown:
        raise ValueError(f"cannot fix {sorted(unknown)}: fixable inputs are {', '.join(FIXABLE)}")
    r = streams(seed)
    a2 = APPENDIX2
    out = {}
    out["vehicle_mass_kg"] = np.exp(_truncnorm(r["vehicle_mass_kg"], n, a2["vehicle_mass_log_mean"],
                                               a2["vehicle_mass_log_sd"]))
    out["ped_mass_kg"] = _truncnorm(r["ped_mass_kg"], n, *a2["ped_mass_kg"][population])
    lo, hi = a2["ped_height_m"][population]
    out["ped_height_m"] = lo + (hi - lo) * r["ped_height_m"].random(n)
    kr = _truncnorm(r["gyration_ratio"], n, *a2["gyration_over_height"])
    hr = _truncnorm(r["cg_ratio"], n, *a2["cg_over_height"])
    mean, sd, tmin, tmax = a2["impact_time_s"]
    out["impact_time_s"] = _truncnorm(r["impact_time_s"], n, mean, sd, tmin, tmax)
    out["mu"] = _truncnorm(r["mu"], n, *a2["mu"])
    for t in ("t16", "t17", "t21", "t22"):
        out[t] = _truncnorm(r[t], n, 0.0, 1.0)
    out["braking"] = r["braking"].random(n) < a2["braking_fraction"]
    for k, v in fixed.items():
        if k in ("gyration_m", "cg_height_m"):
            continue
        out[k] = np.full(n, bool(v)) if k == "braking" else np.full(n, float(v))
    # k and h are proportions of the (possibly fixed) height unless fixed themselves
    out["gyration_m"] = np.full(n, float(fixed["gyration_m"])) if "gyration_m" in fixed else kr * out["ped_height_m"]
    out["cg_height_m"] = np.full(n, float(fixed["cg_height_m"])) if "cg_height_m" in fixed else hr * out["ped_height_m"]
    return out


def sample_speeds(n: int, seed: int, v_range_mps) -> np.ndarray:
    """Collision speeds V_col uniform on v_range_mps (the Monte Carlo's speed axis)."""
    lo, hi = v_range_mps
    return lo + (hi - lo) * streams(seed)["v_col_mps"].random(n)


def restitution(v_col_mps):
    """Appendix 2: e = 0.12 - 0.006 V_col (V_col in m/s), clipped at 0."""
    a, b = APPENDIX2["restitution"]
    return np.maximum(a + b * np.asarray(v_col_mps, dtype=float), 0.0)


# --- forward projection, seed 004 eqs. 1-13 -------------------------------------------------------

def _fall_accel(phi, phid, h, k, mu, g):
    """Eqs. 4-7 solved for (x'', phi''): feet on the ground, friction mu R at the feet."""
    s, c = np.sin(phi), np.cos(phi)
    lever = s + mu * c
    phidd = h * lever * (g - h * phid * phid * c) / (k * k + h * h * s * lever)
    r_over_m = g - h * c * phid * phid - h * s * phidd  # R / M_p from eq. 5 with eq. 7
    return -mu * r_over_m, phidd, r_over_m


def fall_over(v_proj, s_impact, h, k, mu, g: float = G_MPS2, dt: float = 5e-3):
    """Integrate eqs. 4-9 (RK4, fixed step dt s) until phi = 90 deg, every sample at once.

    Returns dict of arrays: t_s, x_m (CG x at phi = 90 deg, eq. 10 adds -S_impact), xd_mps,
    phid_radps, min_ground_reaction_over_mass (R/M_p, < 0 would mean the feet lift off),
    min_feet_speed_mps (< 0 means the feet would slide backwards: friction reversal the model
    ignores).
    """
    v_proj, s_impact, h, k, mu = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in (v_proj, s_impact, h, k,
                                                                                            mu)))
    n = v_proj.size
    x, xd = s_impact.astype(float).ravel().copy(), v_proj.astype(float).ravel().copy()
    phi, phid = np.zeros(n), np.zeros(n)
    h, k, mu = h.ravel(), k.ravel(), mu.ravel()
    out = {name: np.full(n, np.nan) for name in ("t_s", "x_m", "xd_mps", "phid_radps")}
    min_r = np.full(n, np.inf)
    min_feet = xd.copy()
    idx = np.arange(n)
    t = 0.0
    half = 0.5 * math.pi

    def deriv(x_, xd_, phi_, phid_, h_, k_, mu_):
        xdd, phidd, _ = _fall_accel(phi_, phid_, h_, k_, mu_, g)
        return xd_, xdd, phid_, phidd

    for _ in range(int(10.0 / dt)):  # 10 s of fall-over is far beyond any sample
        if idx.size == 0:
            break
        hh, kk, mm = h[idx], k[idx], mu[idx]
        s0 = (x[idx], xd[idx], phi[idx], phid[idx])
        k1 = deriv(*s0, hh, kk, mm)
        s1 = tuple(a + 0.5 * dt * b for a, b in zip(s0, k1))
        k2 = deriv(*s1, hh, kk, mm)
        s2 = tuple(a + 0.5 * dt * b for a, b in zip(s0, k2))
        k3 = deriv(*s2, hh, kk, mm)
        s3 = tuple(a + dt * b for a, b in zip(s0, k3))
        k4 = deriv(*s3, hh, kk, mm)
        new = tuple(a + dt / 6.0 * (b1 + 2 * b2 + 2 * b3 + b4) for a, b1, b2, b3, b4 in zip(s0, k1, k2, k3, k4))
        _, _, r_m = _fall_accel(new[2], new[3], hh, kk, mm, g)
        min_r[idx] = np.minimum(min_r[idx], r_m)
        min_feet[idx] = np.minimum(min_feet[idx], new[1] - hh * np.cos(new[2]) * new[3])
        t += dt
        done = new[2] >= half
        if done.any():
            # linear interpolation to phi = 90 deg inside the last step
            f = (half - s0[2][done]) / (new[2][done] - s0[2][done])
            di = idx[done]
            out["t_s"][di] = t - dt + f * dt
            out["x_m"][di] = s0[0][done] + f * (new[0][done] - s0[0][done])
            out["xd_mps"][di] = s0[1][done] + f * (new[1][done] - s0[1][done])
            out["phid_radps"][di] = s0[3][done] + f * (new[3][done] - s0[3][done])
        keep = ~done
        x[idx], xd[idx], phi[idx], phid[idx] = new
        idx = idx[keep]
    if idx.size:
        raise RuntimeError(f"{idx.size} samples did not fall over within 10 s")
    out["min_ground_reaction_over_mass"] = min_r
    out["min_feet_speed_mps"] = min_feet
    return out


def forward_projection(v_col, inp: dict, g: float = G_MPS2, dt: float = 5e-3) -> dict:
    """Seed 004 forward projection, eqs. 1-13: throw distance S_total_m (and phases) per sample."""
    v_col = np.asarray(v_col, dtype=float)
    mv, mp = inp["vehicle_mass_kg"], inp["ped_mass_kg"]
    e = restitution(v_col)
    v_proj = mv / (mv + mp) * (1.0 + e) * v_col  # eq. 2
    s_impact = v_proj * inp["impact_time_s"]  # eq. 3
    fo = fall_over(v_proj, s_impact, inp["cg_height_m"], inp["gyration_m"], inp["mu"], g, dt)  # eqs. 4-9
    s_fall = fo["x_m"] - s_impact  # eq. 10
    v_v = inp["cg_height_m"] * fo["phid_radps"]  # eq. 11
    v_projf = np.maximum(fo["xd_mps"] - inp["mu"] * v_v, 0.0)  # eq. 12 (no backward slide)
    s_slide = v_projf**2 / (2.0 * inp["mu"] * g)  # eq. 13 with V_projf
    return {
        "S_total_m": s_impact + s_fall + s_slide,  # eq. 1
        "S_impact_m": s_impact,
        "S_fall_over_m": s_fall,
        "S_slide_m": s_slide,
        "V_proj_mps": v_proj,
        "V_v_mps": v_v,
        "V_projf_mps": v_projf,
        "t_fall_over_s": fo["t_s"],
        "min_ground_reaction_over_mass": fo["min_ground_reaction_over_mass"],
        "min_feet_speed_mps": fo["min_feet_speed_mps"],
    }


# --- wrap projection, seed 004 eqs. 14-28 -----------------------------------------------------------

def wrap_projection(v_col, inp: dict, g: float = G_MPS2) -> dict:
    """Seed 004 wrap projection, eqs. 14-28: throw distance S_total_m (and phases) per sample."""
    v_col = np.asarray(v_col, dtype=float)
    mv, mp = inp["vehicle_mass_kg"], inp["ped_mass_kg"]
    v_cp = mv / (mv + mp) * v_col  # eq. 15
    s_impact = 0.887 ** (1.0 + 1.3 * inp["t16"]) * v_cp**0.1665  # eq. 16
    ratio = np.minimum(0.649 ** (1.0 + 0.13 * inp["t17"]) * v_cp**0.1665, 1.0)  # eq. 17 (as V_h/V_cp)
    v_h = np.where(inp["braking"], ratio * v_cp, v_cp)  # eq. 17 braking, eq. 18 not
    e = restitution(v_col)
    v_proj = (1.0 + e) * v_h  # eq. 19
    v_vmean = v_cp * 0.0675 * np.maximum(v_cp - 6.0, 0.0) ** 0.369  # eq. 20, zero below 6 m/s
    v_v = np.maximum(v_vmean + v_vmean / 3.0 * inp["t21"], 0.0)  # eq. 21
    theta_deg = 69.0 ** (1.0 + 0.0143 * inp["t22"]) * v_cp**0.164  # eq. 22
    height = inp["ped_height_m"]
    d_cg = 0.63 * height - 0.15 + (0.37 * height + 0.1) * np.sin(np.radians(theta_deg - 90.0))  # eq. 23
    v_vf = np.sqrt(v_v**2 + 2.0 * g * d_cg)  # eq. 26
    t_flight = (v_v + v_vf) / g  # eq. 24
    s_flight = v_proj * t_flight  # eq. 25
    v_projf = np.maximum(v_proj - inp["mu"] * v_vf, 0.0)  # eq. 27 (no backward slide)
    s_slide = v_projf**2 / (2.0 * inp["mu"] * g)  # eq. 28
    return {
        "S_total_m": s_impact + s_flight + s_slide,  # eq. 14
        "S_impact_m": s_impact,
        "S_flight_m": s_flight,
        "S_slide_m": s_slide,
        "V_cp_mps": v_cp,
        "V_h_mps": v_h,
        "V_proj_mps": v_proj,
        "V_v_mps": v_v,
        "theta_deg": theta_deg,
        "d_CG_m": d_cg,
        "t_flight_s": t_flight,
    }


MODELS = {"forward": forward_projection, "wrap": wrap_projection}


def throw_distance(model: str, v_col, inp: dict, **kw) -> dict:
    if model not in MODELS:
        raise ValueError(f"model must be 'wrap' or 'forward', got {model!r}")
    return MODELS[model](v_col, inp, **kw)
