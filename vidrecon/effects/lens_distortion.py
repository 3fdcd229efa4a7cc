"""Effect `lens_distortion`: the lens bends the image and the case states another lens (an ideal
one, a lens model without the coefficients the data need, or none at all: calibrate chose it).

SIGNATURE  reference-point residuals of the calibration grow with the distance from the image
           centre (radial: k1 k2 k3) or skew across it (tangential: p1 p2).
PARAMS     the coefficients chosen (any of k1, k2, k3, p1, p2; OpenCV model, dimensionless), or the
           equidistant fisheye lens (r = f theta, no coefficient: params {"lens": "equidistant"}).
FIT        the calibration re-solved from the same picks with the lens chosen coefficient by
           coefficient (vidrecon.calibrate.solve.select_distortion: forward selection, each
           coefficient kept only when it earns its place on its own, then backward elimination),
           then the equidistant fisheye against it by BIC (not nested in Brown: no F-test).
TEST       the chosen lens is not the declared one, an F-test of the chosen against the declared
           lens on the reprojection sums of squares rejects the declared one at lens_alpha (the
           equidistant lens, not nested: its BIC below the declared lens's by more than
           bic_threshold), and the held-out evidence agrees: each reference point predicted by both
           lenses fitted without it (leave-one-out), the chosen lens's squared prediction error
           lower on average by a one-sided paired t-test at heldout_alpha (a Diebold-Mariano test
           of equal predictive accuracy). The F-test is exact only for independent Gaussian pick
           errors; refined picks on a clean render carry small systematic errors that a coefficient
           fits in-sample (3.5 % of its p-values under 0.01 on 40 clean renders) but that do not
           predict the held-out points. Distortion is only tested where it is identifiable (>= 6
           points reaching >= 40 % of the half-diagonal: otherwise the finding says it is not).
APPLY      the case's lens becomes the chosen model; calibrate and motion re-run. A case that states
           no lens model lets calibrate choose one itself (distortion "auto", the same selection and
           the same held-out check, vidrecon.calibrate.solve.heldout_test, against the ideal lens):
           the effect is then named with calibrate's table and held-out test as its evidence and the
           ideal lens's residual as "before" (the declared model); nothing is re-run (calibrate
           applied it). A lens calibrate's held-out check rejected is not applied: the calibration
           keeps the ideal lens and the effect is tested as for a declared ideal lens.
"""

from __future__ import annotations

import numpy as np
from scipy import stats

from vidrecon.calibrate.solve import (EQUIDISTANT, LENS_TERMS, heldout_test, min_points_for, model_name,
                                      model_terms, solve)
from vidrecon.camera import Camera
from vidrecon.effects import Finding, param

NAME = "lens_distortion"
LEVEL = "image"
UNIT = "1 (OpenCV distortion coefficient)"
DIST_INDEX = {"k1": 0, "k2": 1, "p1": 2, "p2": 3, "k3": 4}


def declared_rms_px(cal) -> float:
    """Reference-point RMS (px) of the lens the case declares: the ideal lens's when calibrate chose
    a lens itself (the case stated none), else the calibration's own."""
    sel = (cal.get("notes") or {}).get("distortion_selection") or {}
    rows = {r["model"]: r for r in sel.get("candidates", []) if "rms_px" in r}
    if sel.get("chosen", "none") != "none" and "none" in rows:
        return float(rows["none"]["rms_px"])
    return float(cal["rms_px"])


def _not_identifiable(why, n):
    return Finding(NAME, "image", {}, {"status": f"not identifiable: {why}", "reference_points": n,
                                       "test": {"passed": False, "criterion": "lens identifiability"}},
                   claimed=False)


def _coefficients(cam, names, cov):
    cov = np.asarray(cov, float)
    out = {}
    for k in LENS_TERMS:
        if k in names:
            i = names.index(k)
            out[k] = param(cam.dist[DIST_INDEX[k]], np.sqrt(max(cov[i, i], 0.0)), UNIT)
    return out


def _evidence(cal, candidates, chosen, declared, before, after, test, passed, **extra):
    patt = cal.get("residual_pattern", {})
    return {
        "signature": "radial (k1 k2 k3) or tangential (p1 p2) trend of the reference-point residuals",
        "radial_correlation_r2": patt.get("radial_correlation"),
        "radial_rms_px": patt.get("radial_rms_px"),
        "test": {"criterion": test, "candidates": candidates, "chosen": chosen, "declared": declared,
                 "passed": bool(passed), **extra},
        "residual_before": {"reference_points_rms_px": float(before)},
        "residual_after": {"reference_points_rms_px": float(after)},
        "level_unit": "px",
    }


def detect(ctx, conf):
    cal = ctx.calib
    free = cal.get("free_parameters", [])
    if cal.get("method") not in ("pnp", "homography", "dlt"):
        return None
    sel_auto = (cal.get("notes") or {}).get("distortion_selection")
    if sel_auto and sel_auto.get("chosen", "none") != "none":
        return _auto_selected(cal, sel_auto)
    declared_terms = [k for k in LENS_TERMS if k in free]
    if not declared_terms and np.any(np.asarray(cal["camera"]["dist"], float) != 0):
        return None  # the case fixed its lens's coefficients: a lens known from elsewhere is not re-fitted here
    refs = [r for r in cal["reference_points"] if r.get("used", True)]
    if len(refs) < min_points_for(1):
        return _not_identifiable(f"{len(refs)} reference points (a lens coefficient needs {min_points_for(1)})",
                                 len(refs))
    world = np.array([r["world"] for r in refs], float)
    px = np.array([r["px_used"] for r in refs], float)
    c = ctx.cam
    known = None if ("f" in free or "fx" in free) else Camera(c.fx, c.fy, c.cx, c.cy, width=c.width, height=c.height)
    fix_pp = "cx" not in free
    try:
        cam1, _, info = solve(world, px, ctx.size, known, cal["method"], "auto", fix_pp, "scipy", "ftest",
                              conf["lens_alpha"])
        declared = model_name(declared_terms)
        cam0, res0, info0 = solve(world, px, ctx.size, known, cal["method"], declared, fix_pp)
    except Exception as e:  # noqa: BLE001 -- a failed re-solve is no evidence for the effect
        return Finding(NAME, "image", {}, {"status": f"re-solve failed: {e}"}, claimed=False)
    sel = info["distortion_selection"]
    chosen = sel["chosen"]
    skipped = [r for r in sel["candidates"] if "skipped" in r and r.get("step") == 1]
    if chosen == "none" and skipped:
        return _not_identifiable(skipped[0]["skipped"], len(refs))
    rows = {r["model"]: r for r in sel["candidates"] if "rss_px2" in r}
    n_obs = 2 * len(refs)
    rss0 = float(np.sum(res0**2))
    rss1 = rows[chosen]["rss_px2"] if chosen in rows else rss0
    p0, p1 = len(info0["free_parameters"]), len(info["free_parameters"])
    other = chosen != declared
    F, p_value, dbic = None, 1.0, None
    if other and chosen == EQUIDISTANT:  # not nested in the declared Brown lens: BIC
        dbic = float(n_obs * np.log(max(rss0, 1e-12) / max(rss1, 1e-12)) - (p1 - p0) * np.log(n_obs))
        claimed = dbic > conf["bic_threshold"]
    else:
        if other and p1 > p0 and rss1 < rss0:
            F = ((rss0 - rss1) / (p1 - p0)) / (max(rss1, 1e-12) / (n_obs - p1))
            p_value = float(stats.f.sf(F, p1 - p0, n_obs - p1))
        claimed = other and p_value < conf["lens_alpha"]
    heldout = None
    if claimed:  # the in-sample test passed: the points the fit did not use must agree
        heldout = heldout_test(world, px, ctx.size, known, cal["method"], fix_pp, declared, chosen)
        claimed = heldout["p_value"] < conf["heldout_alpha"]
    params = _coefficients(cam1, info["free_parameters"], info["covariance"]) if chosen != "none" else {}
    if chosen == EQUIDISTANT:
        params["lens"] = "equidistant (fisheye r = f theta)"
    before = float(np.sqrt(rss0 / len(refs)))
    after = float(np.sqrt(rss1 / len(refs))) if claimed else before
    evidence = _evidence(
        cal, sel["candidates"], chosen, declared, before, after,
        f"coefficient-by-coefficient selection (F-tests at alpha {conf['lens_alpha']}, Bonferroni per step), then "
        "an F-test of the chosen against the declared lens (the equidistant fisheye: BIC), then the held-out "
        f"points (leave-one-out, paired t-test at alpha {conf['heldout_alpha']})", claimed,
        f_statistic=F, p_value=p_value, delta_bic=dbic, heldout=heldout,
    )
    return Finding(NAME, "image", params, evidence, claimed=bool(claimed), rerun=["calibrate", "motion"],
                   apply={"distortion": chosen})


def _auto_selected(cal, sel):
    """The lens calibrate chose itself (case without a lens model): named, the ideal lens as "before"."""
    rows = {r["model"]: r for r in sel["candidates"] if "rms_px" in r}
    chosen = sel["chosen"]
    std = cal.get("parameter_std", {})
    dist = np.asarray(cal["camera"]["dist"], float)
    params = {k: param(dist[DIST_INDEX[k]], std.get(k, 0.0), UNIT) for k in model_terms(chosen)}
    if chosen == EQUIDISTANT:
        params["lens"] = "equidistant (fisheye r = f theta)"
    before = rows.get("none", {}).get("rms_px", cal["rms_px"])
    after = rows.get(chosen, {}).get("rms_px", cal["rms_px"])
    held = sel.get("heldout")
    evidence = _evidence(
        cal, sel["candidates"], chosen, "none (the case states no lens model)", before, after,
        f"calibrate's lens selection ({sel.get('criterion')}, alpha {sel.get('alpha')}, "
        f"{sel.get('method', 'sequential')}), then the held-out points against the ideal lens "
        + (f"(leave-one-out, paired t-test at alpha {held['alpha']})" if held else
           "(not run: a calibration without calibrate's held-out check)"), True,
        applied_by="calibrate (the case states no lens model: distortion auto)", heldout=held,
    )
    return Finding(NAME, "image", params, evidence, claimed=True, rerun=[], apply={})


def apply(finding, state):
    """The case's lens becomes the chosen model; calibrate re-runs (nothing when calibrate chose
    the lens itself: the finding's apply is empty)."""
    if "distortion" in finding.apply:
        state.edits["distortion"] = finding.apply["distortion"]
        state.edits["distortion_from_data"] = True  # the speed's interval averages over the forms the data allow
        state.recalibrate = state.changed = True
