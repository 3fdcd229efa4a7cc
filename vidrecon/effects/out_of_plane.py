"""Effect `out_of_plane`: a point is not in its declared plane, or moves in depth (e.g. a "free"
body knocked towards or away from the camera).

SIGNATURE  back-projected onto the declared plane, a free body's motion is scaled by (declared
           depth / true depth): with the depth changing, its horizontal motion accelerates or
           decelerates (free flight has none) and its fall shows the wrong gravity.
PARAMS     offset_m (distance from the declared plane along its normal at the release, m) and
           velocity_mps (speed along the normal, m/s; + along the normal's direction).
FIT        free-flight fit in pixels with the point off its plane and moving along the normal
           (vidrecon.effects.ballistic), the depth offset bounded to +/- half the depth.
TEST       dBIC (k = 2) against the declared in-plane flight, the lowest BIC among the free-flight
           alternatives (depth, time, rolling), and offset or velocity outside its 95 % interval of 0.
APPLY      the body's world track is the 3-D flight (reported here); the vehicle's stages are not
           affected and are not re-run.
"""

from __future__ import annotations

from vidrecon.effects import Finding, param, significant
from vidrecon.effects.ballistic import alternative_evidence, best_alternative, flights

NAME = "out_of_plane"
LEVEL = "timing"


def detect(ctx, conf):
    out = None
    for name, (cmp_, best) in best_alternative(ctx, conf["bic_threshold"]).items():
        if "depth" not in cmp_:
            continue
        (o, so), (v, sv) = cmp_["depth"]["fitted"]["offset_m"], cmp_["depth"]["fitted"]["velocity_mps"]
        po, pv = param(o, so, "m"), param(v, sv, "m/s")
        claimed = best == "depth" and (significant(po) or significant(pv))
        ff = flights(ctx)[name]
        params = {
            "offset_m": po,
            "velocity_mps": pv,
            "normal": ff.n.tolist(),
            "body": name,
            "release_s": ff.t_release,
            "declared_plane": ctx.case.track_point(name).plane.tolist(),
        }
        evidence = alternative_evidence(
            "a free body's horizontal motion accelerates / its gravity is off on the declared plane",
            "dBIC of the depth offset and velocity (k = 2), lowest BIC among the free-flight "
            "alternatives, one of them outside its 95 % interval of 0",
            name, cmp_, best, "depth", conf["bic_threshold"], claimed, ff,
        )
        f = Finding(NAME, LEVEL, params, evidence, claimed=bool(claimed), rerun=[], apply={})
        if out is None or (f.claimed and not out.claimed):
            out = f
    return out


def apply(finding, state):
    """The body's residual is its 3-D flight's; the vehicle's tracks are unchanged (no re-run)."""
    state.flight_alt[finding.params["body"]] = "depth"
    state.keep_flights = True
