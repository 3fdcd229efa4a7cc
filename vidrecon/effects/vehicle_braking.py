"""Effect `vehicle_braking`: the vehicle brakes (constant deceleration from an onset) inside the
tracked window, which the paper's polynomial of the reference point's X (degree_x = 3) can only
follow with a structured residual.

SIGNATURE  residual of X(t) against the declared polynomial: a smooth bump around the onset
           (flat before, curved after), strongest near the end of the clip.
PARAMS     onset_s (s, also relative to the impact frame) and decel_mps2 (m/s^2, > 0 slowing).
FIT        constant speed, then constant deceleration from a fitted onset
           (vidrecon.curves.fit_onset "braking") of the reference point; the other vehicle points
           are fitted too and the spread of their onsets and decelerations is added to the
           intervals (a point off the pitch centre also moves with the braking pitch).
TEST       dBIC (vidrecon.effects) of the braking model against the polynomial, counted as k = 1
           (same number of coefficients, plus the onset), and decel_mps2 > 0 outside its 95 %
           interval of 0.
APPLY      motion re-run with the braking model for X.
"""

from __future__ import annotations

import numpy as np

from vidrecon.curves import fit_onset, fit_polynomial
from vidrecon.effects import Finding, earns, lag1, lsq_covariance, param, rms, structured_residual

NAME = "vehicle_braking"
LEVEL = "motion"


def detect(ctx, conf, times=None):
    ref = ctx.vehicle_ref
    if ref is None or not ctx.case.vehicle:
        return None
    d = ctx.tracks[ref]
    t = np.asarray(d["t"] if times is None else times, float)
    if len(t) < 12:
        return None
    x = ctx.world(ref)[:, 0]
    w = np.ones_like(t)
    deg = int(ctx.motion_conf["degree_x"])
    p = fit_polynomial(t, x, w, deg)
    try:
        b = fit_onset(t, x, w, "braking")
    except Exception:  # noqa: BLE001 -- too few samples: no braking test
        return None
    r0, r1 = 1000 * p.residuals, 1000 * b.residuals
    rho = lag1(r1)
    dbic, ne, ok = earns(r0 @ r0, r1 @ r1, len(t), 1, rho, conf["bic_threshold"])
    ton = b.params["onset_s"]
    if ton is None:
        return None
    tm = b.params["t_ref_s"]
    a = b.params["a"]
    h = np.clip(t - ton, 0, None)
    J = np.column_stack([np.ones_like(t), t - tm, -0.5 * h**2, a * h])
    C = lsq_covariance(J, b.residuals, rho)
    # the same braking seen in the other vehicle points: their spread is the model's (a point off
    # the pitch centre also moves with the pitch, which the constant-deceleration model lacks)
    others = {}
    for tp in ctx.case.track:
        if tp.body != "vehicle" or tp.name == ref or tp.name not in ctx.tracks or len(ctx.tracks[tp.name]["t"]) < 12:
            continue
        try:
            bo = fit_onset(
                ctx.tracks[tp.name]["t"], ctx.world(tp.name)[:, 0], np.ones(len(ctx.tracks[tp.name]["t"])), "braking"
            )
        except Exception:  # noqa: BLE001 -- a point too short for the model adds no spread
            bo = None
        if bo is not None and bo.params["onset_s"] is not None:
            others[tp.name] = {"onset_s": float(bo.params["onset_s"]), "decel_mps2": float(bo.params["a"])}
    sp_t = sp_a = 0.0
    if len(others) >= 2:
        sp_t = float(np.std([o["onset_s"] for o in others.values()] + [ton], ddof=1))
        sp_a = float(np.std([o["decel_mps2"] for o in others.values()] + [a], ddof=1))
    pa = param(
        a,
        np.hypot(np.sqrt(max(C[2, 2], 0)), sp_a),
        "m/s^2",
        fit_std=float(np.sqrt(max(C[2, 2], 0))),
        between_points_std=sp_a,
    )
    pt = param(
        ton,
        np.hypot(np.sqrt(max(C[3, 3], 0)), sp_t),
        "s",
        fit_std=float(np.sqrt(max(C[3, 3], 0))),
        between_points_std=sp_t,
    )
    claimed = bool(ok and pa["ci95"][0] > 0)
    params = {"decel_mps2": pa, "onset_s": pt, "speed_before_mps": float(b.params["c1"]), "reference_point": ref}
    if ctx.case.impact_frame is not None:
        t_imp = ctx.clock.impact_s(ctx.case.impact_frame)
        params["onset_after_impact_s"] = param(ton - t_imp, pt["std"], "s")
    evidence = {
        "signature": "structured residual of X against the declared polynomial around a braking onset",
        "test": {
            "criterion": f"dBIC of braking vs polynomial({deg}) of X, k = 1, decel > 0 outside its 95 % interval",
            "delta_bic": dbic,
            "n_eff": ne,
            "threshold": conf["bic_threshold"],
            "passed": claimed,
        },
        "other_points": others,
        "residual_before": {"vehicle_x_rms_mm": rms(r0)},
        "residual_after": {"vehicle_x_rms_mm": rms(r1)},
        # the same with the white-noise floor removed: the after residual sits at the track's noise
        "residual_structured": {"vehicle_x_rms_mm": structured_residual(r0, r1)},
        "level_unit": "mm",
    }
    return Finding(
        NAME, LEVEL, params, evidence, claimed=claimed, rerun=["motion"], apply={"candidates_x": ["braking"]}
    )


def apply(finding, state):
    """The final motion run fits X (a CCTV track) with the braking model; its residual is the fit's."""
    state.motion["braking"] = True
    key = "vehicle_x_rms_mm" if state.ctx.case.vehicle else "track_rms_mm"
    v = finding.evidence["residual_after"].get(key, finding.evidence["residual_after"].get("vehicle_x_rms_mm"))
    state.after[("motion", key)] = v
