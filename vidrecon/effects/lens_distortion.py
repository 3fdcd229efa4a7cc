"""Effect `lens_distortion`: the lens bends straight lines and the case states an ideal lens (or
none was fitted).

SIGNATURE  reference-point residuals of the calibration grow with the distance from the image
           centre, along the radius (calibrate's residual pattern: correlation with r^2).
PARAMS     radial terms k1 (and k2 when it earns its place too), OpenCV model, dimensionless.
FIT        the calibration re-solved from the same picks with the lens terms free
           (vidrecon.calibrate.solve, distortion "auto": none -> k1 -> k1k2).
TEST       calibrate's sequential F-test on the reprojection sums of squares at level
           lens_alpha (picks are independent, so the F-test is exact for Gaussian pick noise),
           the points reaching >= 40 % of the half-diagonal, and k1 outside its 95 % interval of 0.
APPLY      the case's lens becomes "estimate k1[k2]"; calibrate and motion re-run. A case that
           states no lens at all lets calibrate choose one ("auto", the same F-test): when it chose
           a distortion model the effect is named here with calibrate's table as its evidence and
           nothing is re-run (calibrate applied it already).
"""

from __future__ import annotations

import numpy as np

from vidrecon.calibrate.solve import solve
from vidrecon.camera import Camera
from vidrecon.effects import Finding, param

NAME = "lens_distortion"
LEVEL = "image"


def detect(ctx, conf):
    cal = ctx.calib
    free = cal.get("free_parameters", [])
    if cal.get("method") not in ("pnp", "homography", "dlt"):
        return None
    sel_auto = (cal.get("notes") or {}).get("distortion_selection")
    if sel_auto and sel_auto.get("chosen", "none") != "none":
        return _auto_selected(ctx, cal, sel_auto, conf)
    if any(k in free for k in ("k1", "k2", "k3", "p1", "p2")) or np.any(np.asarray(cal["camera"]["dist"], float) != 0):
        return None  # the case declared a lens (its model or its coefficients): nothing to add here
    refs = [r for r in cal["reference_points"] if r.get("used", True)]
    if len(refs) < 6:
        return None
    world = np.array([r["world"] for r in refs], float)
    px = np.array([r["px_used"] for r in refs], float)
    c = ctx.cam
    known = None if ("f" in free or "fx" in free) else Camera(c.fx, c.fy, c.cx, c.cy, width=c.width, height=c.height)
    try:
        cam1, _, info = solve(
            world, px, ctx.size, known, cal["method"], "auto", "cx" not in free, "scipy", "ftest", conf["lens_alpha"]
        )
    except Exception as e:  # noqa: BLE001 -- a failed re-solve is no evidence for the effect
        return Finding(NAME, "image", {}, {"status": f"re-solve failed: {e}"}, claimed=False)
    sel = info["distortion_selection"]
    rows = {r["model"]: r for r in sel["candidates"]}
    chosen = sel["chosen"]
    names = info["free_parameters"]
    cov = np.asarray(info["covariance"], float)
    params = {}
    for k in ("k1", "k2"):
        if k in names:
            i = names.index(k)
            params[k] = param(cam1.dist[["k1", "k2"].index(k)], np.sqrt(max(cov[i, i], 0)), "1 (OpenCV radial term)")
    claimed = chosen != "none" and "k1" in params and not (params["k1"]["ci95"][0] <= 0 <= params["k1"]["ci95"][1])
    before = rows.get("none", {}).get("rms_px", cal["rms_px"])
    after = rows.get(chosen, {}).get("rms_px", before)
    patt = cal.get("residual_pattern", {})
    evidence = {
        "signature": "radial trend of the reference-point residuals",
        "radial_correlation_r2": patt.get("radial_correlation"),
        "radial_rms_px": patt.get("radial_rms_px"),
        "test": {
            "criterion": f"sequential F-test on the reprojection RSS at alpha {conf['lens_alpha']}",
            "candidates": sel["candidates"],
            "chosen": chosen,
            "passed": bool(claimed),
        },
        "residual_before": {"reference_points_rms_px": float(before)},
        "residual_after": {"reference_points_rms_px": float(after)},
        "level_unit": "px",
    }
    return Finding(
        NAME,
        "image",
        params,
        evidence,
        claimed=bool(claimed),
        rerun=["calibrate", "motion"],
        apply={"distortion": chosen},
    )


def _auto_selected(ctx, cal, sel, conf):
    """The lens calibrate chose itself (case without a lens model): name it with its evidence."""
    rows = {r["model"]: r for r in sel["candidates"]}
    chosen = sel["chosen"]
    std = cal.get("parameter_std", {})
    dist = np.asarray(cal["camera"]["dist"], float)
    params = {k: param(dist[i], std.get(k, 0.0), "1 (OpenCV radial term)")
              for i, k in enumerate(("k1", "k2")) if k in std}
    claimed = "k1" in params and not (params["k1"]["ci95"][0] <= 0 <= params["k1"]["ci95"][1])
    before = rows.get("none", {}).get("rms_px", cal["rms_px"])
    after = rows.get(chosen, {}).get("rms_px", cal["rms_px"])
    patt = cal.get("residual_pattern", {})
    evidence = {
        "signature": "radial trend of the reference-point residuals",
        "radial_correlation_r2": patt.get("radial_correlation"),
        "test": {"criterion": f"calibrate's lens selection ({sel.get('criterion')}, alpha {sel.get('alpha')})",
                 "candidates": sel["candidates"], "chosen": chosen, "passed": bool(claimed),
                 "applied_by": "calibrate (the case states no lens model: distortion auto)"},
        "residual_before": {"reference_points_rms_px": float(before)},
        "residual_after": {"reference_points_rms_px": float(after)},
        "level_unit": "px",
    }
    return Finding(NAME, "image", params, evidence, claimed=bool(claimed), rerun=[], apply={})


def apply(finding, state):
    """The case's lens becomes the chosen model; calibrate re-runs (nothing when calibrate chose
    the lens itself: the finding's apply is empty)."""
    if "distortion" in finding.apply:
        state.edits["distortion"] = finding.apply["distortion"]
        state.recalibrate = state.changed = True
