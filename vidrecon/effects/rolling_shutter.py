"""Effect `rolling_shutter`: the sensor reads its rows out one after another, so a point in row v
is seen r * v later than row 0 (r s/row > 0: top to bottom; < 0: bottom to top).

SIGNATURE  a body with a known motion law (a free body in flight) departs from it by
           r v(t) dP/dt: a residual that follows the point's image row times its image velocity
           ("per-row"). At constant velocity and constant row the effect is a pure time offset and
           cannot be seen; it needs rows or velocities that change.
PARAMS     r (s per row) with sign; the read-out time of a frame is r x image height.
FIT        free-flight fit in pixels with tau = t + r v - t_release (vidrecon.effects.ballistic).
TEST       dBIC (k = 1) against the declared global shutter, the lowest BIC among the free-flight
           alternatives (depth, time, rolling), and r outside its 95 % interval of 0.
APPLY      every tracked pixel is moved to where the point was at the frame's time (row 0):
           u' = u - r v du/dt (du/dt from a local quadratic of the track); motion re-run.
"""

from __future__ import annotations

import numpy as np

from vidrecon.effects import Finding, param, significant
from vidrecon.effects.ballistic import alternative_evidence, best_alternative, flights

NAME = "rolling_shutter"
LEVEL = "timing"


def detect(ctx, conf):
    out = None
    for name, (cmp_, best) in best_alternative(ctx, conf["bic_threshold"]).items():
        if "rolling" not in cmp_:
            continue
        r, sr = cmp_["rolling"]["fitted"]["s_per_row"]
        pr = param(r, sr, "s/row")
        claimed = best == "rolling" and significant(pr, 0.0)
        ff = flights(ctx)[name]
        params = {
            "s_per_row": pr,
            "readout_s": param(r * ctx.size[1], sr * ctx.size[1], "s", rows=int(ctx.size[1])),
            "direction": "top to bottom" if r > 0 else "bottom to top",
            "body": name,
        }
        evidence = alternative_evidence(
            "a free body departs from free flight by (row x image velocity)",
            "dBIC of the read-out time (k = 1), lowest BIC among the free-flight "
            "alternatives, r outside its 95 % interval of 0",
            name, cmp_, best, "rolling", conf["bic_threshold"], claimed, ff,
        )
        f = Finding(NAME, LEVEL, params, evidence, claimed=bool(claimed), rerun=["motion"], apply={"s_per_row": r})
        if out is None or (f.claimed and not out.claimed):
            out = f
    return out


def correct_track(d, s_per_row):
    """Pixels of one track moved to the frame time (row 0): u - r v du/dt, v - r v dv/dt."""
    t, u, v = np.asarray(d["t"], float), np.asarray(d["u"], float), np.asarray(d["v"], float)
    if len(t) < 3 or s_per_row == 0:
        return u.copy(), v.copy()
    du, dv = _rate(t, u), _rate(t, v)
    return u - s_per_row * v * du, v - s_per_row * v * dv


def _rate(t, y, half=3):
    """d y / dt from a local quadratic over 2 half + 1 samples."""
    out = np.empty_like(y)
    for i in range(len(t)):
        a, b = max(0, i - half), min(len(t), i + half + 1)
        tt = t[a:b] - t[i]
        deg = min(2, len(tt) - 1)
        out[i] = np.polyfit(tt, y[a:b], deg)[-2] if deg >= 1 else 0.0
    return out


def apply(finding, state):
    """Every tracked pixel moved to where its point was at the frame's time (row 0)."""
    for d in state.tracks.values():
        d["u"], d["v"] = correct_track(d, finding.apply["s_per_row"])
    state.flight_alt[finding.params["body"]] = "rolling"
    state.changed = state.keep_flights = True
