"""Score a diagnosis (diagnosis.json) of a test-bed case against its truth.json.

named_right: the expected effect is among the claimed ones (clean: nothing claimed, not even
`unexplained`); wrong_named: a named effect other than the expected one (`unexplained` is not a
wrong name, but it is a claim on a clean case); residual: before -> after of the expected effect's
own evidence when it is claimed, else the largest before/after ratio over the diagnosis' residuals;
with `ratio_structured` (and its before/after) when the effect's evidence gives the residual with the
white-noise floor removed (`residual_structured`: vidrecon.effects.structured_residual);
speed: final speed error (% of the truth), its 95 % interval covering the truth, and the limit
(staged 0.3 %, others 1 %).
"""

from __future__ import annotations

import json
from pathlib import Path


def truth_speed(truth: dict) -> float:
    return float(truth.get("speed_at_impact_mps", truth.get("speed_mps")))


def _residual_pairs(diag):
    for level in ("image", "motion"):
        b, a = diag.get("residual_before", {}).get(level, {}), diag.get("residual_after", {}).get(level, {})
        for k, vb in b.items():
            if k != "unit" and isinstance(vb, (int, float)) and isinstance(a.get(k), (int, float)):
                yield k, float(vb), float(a[k])


def effect_params_vs_truth(effect: dict, truth: dict) -> dict:
    """The claimed effect's parameters next to the truth, where both are defined."""
    p, out = effect.get("params", {}), {}

    def pair(key, true):
        v = p.get(key)
        if isinstance(v, dict) and "value" in v:
            ci = v.get("ci95")
            out[key] = {"value": v["value"], "ci95": ci, "truth": true,
                        "inside": bool(ci and ci[0] <= true <= ci[1])}

    name = effect["name"]
    if name == "rolling_shutter" and "rolling_shutter_s_per_row" in truth:
        pair("s_per_row", truth["rolling_shutter_s_per_row"])
    elif name == "frame_timing" and "fps_true" in p:
        pair("fps_true", truth["fps"])
    elif name == "vehicle_braking" and "brake" in truth:
        pair("decel_mps2", truth["brake"]["decel_mps2"])
        pair("onset_after_impact_s", truth["brake"]["onset_after_impact_s"])
    elif name == "out_of_plane" and truth.get("extra", {}).get("ball_vy_mps"):
        sign = 1.0 if (p.get("normal") or [0, 1])[1] >= 0 else -1.0
        pair("velocity_mps", truth["extra"]["ball_vy_mps"] * sign)
    elif name == "frame_timing":
        out["dropped"] = {"value": [d.get("between_frames") for d in p.get("dropped", [])],
                          "truth_source_frames": truth.get("dropped_source_frames")}
        out["duplicated"] = {"value": p.get("duplicated_frames"),
                             "truth_source_frames": truth.get("duplicated_source_frames")}
    return out


def score(case_dir, diag: dict, expected=..., variant=None, seed=None, kind=None) -> dict:
    """Score `diag` against case_dir/truth.json; `expected` (effect name or None), `variant`, `seed`
    and `kind` default to the truth's (given for the old generator's cases, whose truth lacks them)."""
    truth = json.loads((Path(case_dir) / "truth.json").read_text())
    truth.setdefault("variant", variant)
    truth.setdefault("seed", seed)
    if kind is not None:
        truth["kind"] = kind
    expected = truth["effect"] if expected is ... else expected
    named = [e["name"] for e in diag.get("effects", [])]
    wrong = [n for n in named if n not in (expected, "unexplained")]
    right = (not named) if expected is None else (expected in named)
    out = {"variant": truth["variant"], "seed": truth["seed"], "kind": truth["kind"], "expected": expected,
           "named": named, "named_right": bool(right), "wrong_named": bool(wrong),
           "ambiguous": [e["name"] for e in diag.get("effects", [])
                         if e.get("evidence", {}).get("test", {}).get("ambiguous")]}
    eff = next((e for e in diag.get("effects", []) if e["name"] == expected), None)
    res = None
    if eff is not None:
        rb, ra = eff.get("evidence", {}).get("residual_before", {}), eff.get("evidence", {}).get("residual_after", {})
        key = next((k for k in rb if isinstance(rb[k], (int, float)) and isinstance(ra.get(k), (int, float))), None)
        if key:
            res = {"quantity": key, "before": float(rb[key]), "after": float(ra[key]), "source": "effect evidence"}
            st = eff.get("evidence", {}).get("residual_structured", {}).get(key)
            if isinstance(st, dict) and "ratio" in st:  # the same with the white-noise floor removed
                res.update(structured_before=float(st["before"]), structured_after=float(st["after"]),
                           white_floor=float(st["white_floor"]), at_floor=bool(st["at_floor"]),
                           ratio_structured=float(st["ratio"]))
        out["params"] = effect_params_vs_truth(eff, truth)
    if res is None:
        pairs = sorted(_residual_pairs(diag), key=lambda x: -x[1] / max(x[2], 1e-12))
        if pairs:
            k, b, a = pairs[0]
            res = {"quantity": k, "before": b, "after": a, "source": "largest ratio of diagnosis residuals"}
    if res:
        res["ratio"] = res["before"] / max(res["after"], 1e-12)
        out["residual"] = res
    v_true = truth_speed(truth)
    sp = diag.get("speed", {})
    out["speed_true_mps"] = v_true
    if "final_mps" in sp:
        v, (lo, hi) = float(sp["final_mps"]), sp["final_ci95_mps"]
        lim = 0.3 if truth["kind"] == "staged" else 1.0
        out.update(speed_final_mps=v, speed_declared_mps=float(sp["declared_mps"]), speed_ci95_mps=[lo, hi],
                   speed_error_pct=100 * (v - v_true) / v_true, speed_limit_pct=lim,
                   speed_ok=bool(abs(v - v_true) <= lim / 100 * v_true), covered=bool(lo <= v_true <= hi))
    else:
        out.update(speed_final_mps=None, speed_error_pct=None, speed_ok=False, covered=False,
                   speed_status=sp.get("status"))
    return out
