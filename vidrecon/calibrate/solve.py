"""Camera solvers from reference points: PnP with known intrinsics, homography + focal estimate for
coplanar points, DLT-11 for non-coplanar points, then refinement (vidrecon.calibrate.refine) with
the lens model chosen by F-test / BIC; scale_bar and two_pair (seed 000 Appendix B) through
vidrecon.frontal. World metres, pixels in the OpenCV convention.
"""
from __future__ import annotations

import copy
import re

import cv2
import numpy as np
from scipy.special import fdtrc, stdtr

from vidrecon import frontal
from vidrecon.calibrate.refine import POSE, jacobian, pack_camera, refine, refine_pycolmap
from vidrecon.camera import Camera
from vidrecon.errors import VidreconError
from vidrecon.worldcheck import dlt11

METHODS = ("auto", "scale_bar", "two_pair", "homography", "pnp", "dlt")


MIN_POINTS = {"scale_bar": 2, "two_pair": 4, "homography": 4, "pnp": 4, "dlt": 6}


DISTORTION_MODELS = {"none": [], "k1": ["k1"], "k1k2": ["k1", "k2"], "k1k2k3": ["k1", "k2", "k3"],
                     "full": ["k1", "k2", "p1", "p2", "k3"]}


DIST_ORDER = ("k1", "k2", "p1", "p2", "k3")  # OpenCV's order of Camera.dist
LENS_TERMS = ("k1", "k2", "k3", "p1", "p2")  # the coefficients the forward selection may add, in name order


EQUIDISTANT = "equidistant"  # the fisheye r = f theta (no coefficient; Camera lens "equidistant"), weighed by BIC


AUTO_CANDIDATES = ("none", "k1", "k1k2")  # the nested sequence pycolmap can refine (radial k1, then k2)


def min_points_for(n_terms: int) -> int:
    """Reference points needed before a lens with `n_terms` coefficients is fitted: 6 for one, +2 per term."""
    return 0 if n_terms == 0 else 4 + 2 * n_terms


AUTO_MIN_POINTS = {"none": 0, "k1": min_points_for(1), "k1k2": min_points_for(2)}


def model_name(terms) -> str:
    """Name of a lens model from its coefficients: "none", or their names in LENS_TERMS order ("k2", "k1k2p1")."""
    return "".join(t for t in LENS_TERMS if t in set(terms)) or "none"


def model_terms(name: str) -> list:
    """Coefficients of lens model `name` (a DISTORTION_MODELS key, "equidistant" (none) or a name like "k2p1");
    raises for other names."""
    if name == EQUIDISTANT:
        return []
    if name in DISTORTION_MODELS:
        return list(DISTORTION_MODELS[name])
    terms = re.findall(r"k1|k2|k3|p1|p2", name)
    if not terms or "".join(terms) != name or len(set(terms)) != len(terms):
        raise VidreconError(f"calibration.distortion: unknown model '{name}' (auto, {', '.join(DISTORTION_MODELS)}, "
                            "or coefficient names joined, e.g. k2 or k1k2p1)")
    return [t for t in ("k1", "k2", "p1", "p2", "k3") if t in terms]


FRONTAL_ASSUMPTION = ("fronto-parallel: the plane {plane} is assumed perpendicular to the optical axis, so image and "
                      "plane differ by a similarity (one scale). A plane tilted by t degrees shortens lengths along "
                      "the tilt by 1 - cos t (0.4 % at 5 deg, 1.5 % at 10 deg), and the scale changes across the plane "
                      "with the depth (a point 10 % nearer is 10 % too large). Neither is in the stated uncertainty.")


def plane_fit(world):
    """Best plane through points (N,3): (unit normal, rms distance m, singular values)."""
    c = world.mean(0)
    u, s, vt = np.linalg.svd(world - c)
    n = vt[2]
    return n, float(np.sqrt(np.mean(((world - c) @ n) ** 2))), s


def is_coplanar(world) -> bool:
    _, rms, s = plane_fit(world)
    return bool(rms < 1e-3 * max(1.0, s[0] / np.sqrt(len(world))))


def check_geometry(world, names, min_points, what):
    """Raise for too few, collinear or clustered reference points."""
    n = len(world)
    if n < min_points:
        raise VidreconError(f"reference_points: {what} needs at least {min_points} picked points, the case has {n} "
                            f"({', '.join(names) or 'none'})")
    if n < 3:
        return
    _, _, s = plane_fit(world)
    span = s[0] / np.sqrt(n)
    if span < 1e-3:
        raise VidreconError("reference_points: all picked points are at the same place")
    if s[1] / s[0] < 0.02:
        raise VidreconError(f"reference_points: the points {', '.join(names)} are collinear (all on one line): "
                            "add points off that line")


def focal_from_homography(H, cx, cy):
    """Focal length (px) from a plane->image homography, square pixels and principal point (cx, cy).

    Uses r1.r2 = 0 and |r1| = |r2| (Zhang 2000 with one view); None when the plane faces the
    camera (the focal length is then unobservable)."""
    T = np.array([[1, 0, -cx], [0, 1, -cy], [0, 0, 1.0]])
    G = T @ H
    h1, h2 = G[:, 0], G[:, 1]
    # each constraint: a * (1/f^2) + b = 0
    a = np.array([h1[0] * h2[0] + h1[1] * h2[1], h1[0] ** 2 + h1[1] ** 2 - h2[0] ** 2 - h2[1] ** 2])
    b = np.array([h1[2] * h2[2], h1[2] ** 2 - h2[2] ** 2])
    scale = np.abs(a).max()
    if scale == 0 or np.abs(b).max() * 1e6 < scale * 1e-12:
        return None
    w = -np.dot(a, b) / np.dot(a, a)
    if w <= 0:
        return None
    return float(1 / np.sqrt(w))


def _decompose(P):
    K, R, c = cv2.decomposeProjectionMatrix(P)[:3]
    K = K / K[2, 2]
    return K, R, c


def resolve_method(method, known, coplanar):
    if method == "auto":
        return "pnp" if known is not None else ("homography" if coplanar else "dlt")
    if method not in METHODS:
        raise VidreconError(f"calibration.method: unknown method '{method}' ({', '.join(METHODS)})")
    return method


def initial_camera(world, px, size, known: Camera | None, method, coplanar, fix_principal_point=True):
    """Linear (closed-form) camera for pnp / homography / dlt. Returns (camera, free params, info)."""
    w, h = size
    info = {}
    if method == "pnp":
        if known is None:
            raise VidreconError("calibration.method: 'pnp' needs known intrinsics: set camera {fx, fy, cx, cy}")
        cam = Camera(known.fx, known.fy, known.cx, known.cy, dist=known.dist, width=w, height=h, lens=known.lens)
        flag = cv2.SOLVEPNP_IPPE if coplanar else cv2.SOLVEPNP_SQPNP
        if cam.lens == "brown":
            ok, rvec, tvec = cv2.solvePnP(world, px, cam.K, cam.dist, flags=flag)
        else:  # another lens model: PnP on the ideal normalised coordinates
            ok, rvec, tvec = cv2.solvePnP(world, cam.undistort_normalized(px), np.eye(3), None, flags=flag)
        if not ok:
            raise VidreconError("reference_points: PnP found no pose; check the picks against the world coordinates")
        cam.rvec, cam.tvec = rvec.ravel(), tvec.ravel()
        return cam, list(POSE), info
    if method == "homography":
        if not coplanar:
            raise VidreconError("calibration.method: 'homography' needs coplanar reference points; these are not")
        n, _, _ = plane_fit(world)
        c0 = world.mean(0)
        e1 = world[np.argmax(np.linalg.norm(world - c0, axis=1))] - c0
        e1 -= (e1 @ n) * n
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(n, e1)
        ab = np.column_stack([(world - c0) @ e1, (world - c0) @ e2])
        H, _ = cv2.findHomography(ab, px, 0)
        cx, cy = (known.cx, known.cy) if known is not None else ((w - 1) / 2, (h - 1) / 2)
        if known is not None:
            f = (known.fx + known.fy) / 2
        else:
            f = focal_from_homography(H, cx, cy)
            if f is None:
                raise VidreconError("reference_points: the focal length cannot be found from this plane: it faces the "
                                    "camera squarely (or the points are too few/too close); give camera.fx/fy, or add "
                                    "points off the plane")
        cam = Camera(f, f, cx, cy, dist=known.dist if known is not None else None, width=w, height=h)
        ok, rvec, tvec = cv2.solvePnP(world, px, cam.K, cam.dist, flags=cv2.SOLVEPNP_IPPE)
        cam.rvec, cam.tvec = rvec.ravel(), tvec.ravel()
        info["focal_from_homography_px"] = f
        return cam, list(POSE) + ([] if known is not None else ["f"]), info
    if method == "dlt":
        if coplanar:
            raise VidreconError("calibration.method: 'dlt' needs non-coplanar reference points (use homography)")
        P = dlt11(world, px)
        K, R, t = _decompose(P)
        cx, cy = (w - 1) / 2, (h - 1) / 2
        f = float((abs(K[0, 0]) + abs(K[1, 1])) / 2)
        cam = Camera(f, f, cx, cy, width=w, height=h)
        ok, rvec, tvec = cv2.solvePnP(world, px, cam.K, cam.dist, flags=cv2.SOLVEPNP_SQPNP)
        cam.rvec, cam.tvec = rvec.ravel(), tvec.ravel()
        info["dlt_focal_px"] = f
        info["dlt_principal_point_px"] = [float(K[0, 2]), float(K[1, 2])]
        return cam, list(POSE) + ["f"] + ([] if fix_principal_point else ["cx", "cy"]), info
    raise VidreconError(f"calibration.method: '{method}' is not a least-squares method")


def _radial_reach(cam, px):
    """Largest distance of a reference point from the principal point / half image diagonal."""
    r = np.linalg.norm(px - [cam.cx, cam.cy], axis=1)
    return float(r.max() / (0.5 * np.hypot(cam.width, cam.height)))


def _lens_row(fit, model, n_free, n_obs, n_pts):
    rss = float(np.sum(fit[1] ** 2))
    rss_eff = max(rss, n_obs * 1e-12)
    return {"model": model, "parameters": n_free, "rms_px": float(np.sqrt(rss / n_pts)), "rss_px2": rss,
            "bic": float(n_obs * np.log(rss_eff / n_obs) + n_free * np.log(n_obs))}


def _ftest(row, vs, dp, n_obs):
    """F statistic and p-value of `row` (richer by dp parameters) against `vs` on the reprojection RSS."""
    dof = n_obs - row["parameters"]
    rss_eff = max(row["rss_px2"], n_obs * 1e-12)
    F = ((vs["rss_px2"] - row["rss_px2"]) / dp) / (rss_eff / dof)
    return float(F), f_sf(F, dp, dof)


def f_sf(F, dfn, dfd) -> float:
    """Survival function of the F distribution: scipy.stats.f.sf(F, dfn, dfd) (1 for F <= 0 with valid degrees of
    freedom, else scipy.special.fdtrc, which stats.f.sf calls: the same bits), without importing scipy.stats."""
    if dfn > 0 and dfd > 0 and F <= 0:
        return 1.0
    return float(fdtrc(dfn, dfd, F))


def select_distortion(cam0, world, px, base_free, refiner, criterion="ftest", alpha=0.01, min_reach=0.4,
                      bic_margin=2.0, terms=LENS_TERMS, fisheye=True):
    """Choose the lens model coefficient by coefficient: forward selection over `terms` (k1, k2, k3,
    p1, p2), each step adding the coefficient that lowers the reprojection RSS most (the lowest-order
    one among those within 2 residual variances of the best: k2 before k3), kept when it
    earns its place on its own -- an F-test (1 parameter) against the model without it at level
    alpha / (coefficients still untried) (Bonferroni over the candidates of the step), or by BIC
    (lower by more than `bic_margin`) -- then backward elimination: a chosen coefficient whose
    removal the same test does not reject (at alpha) is dropped. `terms` = AUTO_CANDIDATES's
    nested k1, k2 (pycolmap): k1 first, then k2. With `fisheye`, the equidistant lens (r = f theta,
    no coefficient) is fitted too, where distortion is observable; it must earn its place as a
    coefficient does -- its F-test against the ideal lens, the form counted as one parameter, at
    alpha / (coefficients + 1) (it joins step 1's Bonferroni family) -- and then replaces the
    Brown model chosen when its BIC is lower by more than `bic_margin` (not nested: no F-test).
    Returns (chosen, fits {model: refine tuple}, table: one row per model fitted, with its step,
    F-test against the model it extends and p-value)."""
    if criterion not in ("ftest", "bic"):
        raise VidreconError(f"config.calibrate.distortion_criterion: '{criterion}' (bic, ftest)")
    n_obs, n_pts = 2 * len(world), len(world)
    reach = _radial_reach(cam0, px)
    nested = tuple(terms) == ("k1", "k2")
    fits, table = {}, []

    def fit(terms_, start):
        m = model_name(terms_)
        if m not in fits:
            free = base_free + model_terms(m)
            start = copy.deepcopy(start)  # the coefficients outside this model keep cam0's (fixed) values
            start.dist = start.dist.copy()
            for t in LENS_TERMS:
                if t not in free:
                    i = DIST_ORDER.index(t)
                    start.dist[i] = cam0.dist[i]
            fits[m] = refiner(start, world, px, free)
            table.append(_lens_row(fits[m], m, len(free), n_obs, n_pts))
        return fits[m], next(r for r in table if r["model"] == m)

    def better(row, vs, dp, level):
        if criterion == "bic":
            return row["bic"] < vs["bic"] - bic_margin
        return _ftest(row, vs, dp, n_obs)[1] < level

    _, cur_row = fit([], cam0)
    none_row = cur_row
    chosen = []
    step = 0
    # the equidistant fisheye is one more one-parameter departure from the ideal lens (the form
    # counted as a parameter): step 1's Bonferroni family is the coefficients and the fisheye
    try_fisheye = fisheye and not nested and n_pts >= min_points_for(1) and reach >= min_reach
    while True:
        left = [t for t in terms if t not in chosen][: 1 if nested else None]
        if not left:
            break
        n_new = len(chosen) + 1
        need = min_points_for(n_new)
        why = None
        if n_pts < need or n_obs - (len(base_free) + n_new) < 4:
            why = f"needs at least {need} points"
        elif reach < min_reach:
            why = (f"the points reach only {100 * reach:.0f} % of the half-diagonal from the image centre: "
                   "distortion is not observable")
        if why:
            table += [{"model": model_name(chosen + [t]), "parameters": len(base_free) + n_new, "step": step + 1,
                       "skipped": why} for t in left]
            break
        step += 1
        family = len(left) + (1 if step == 1 and try_fisheye else 0)
        tried = []
        for t in left:
            _, row = fit(chosen + [t], fits[model_name(chosen)][0])
            F, p = _ftest(row, cur_row, 1, n_obs)
            row.update({"step": step, "f_test_vs": cur_row["model"], "f_statistic": F, "p_value": p,
                        "bonferroni_alpha": alpha / family})
            tried.append((row["rss_px2"], t, row))
        rss_min, _, row_min = min(tried, key=lambda x: x[0])
        # near-collinear terms (k2 / k3 over the points' radii) fit alike: the lowest-order term whose
        # RSS is within 2 residual variances of the best (a BIC difference of 2 or less) is taken
        s2 = rss_min / max(n_obs - row_min["parameters"], 1)
        _, t_best, row_best = next(x for x in tried if x[0] <= rss_min + 2.0 * s2)
        if not better(row_best, cur_row, 1, alpha / family):
            break
        chosen.append(t_best)
        cur_row = row_best
    # backward: every chosen coefficient must still earn its place given the others
    while len(chosen) > 1 and not nested:
        worst = None
        for t in chosen:
            _, row = fit([c for c in chosen if c != t], fits[model_name(chosen)][0])
            F, p = _ftest(cur_row, row, 1, n_obs)
            if not better(cur_row, row, 1, alpha) and (worst is None or p > worst[0]):
                worst = (p, t, row)
        if worst is None:
            break
        chosen.remove(worst[1])
        cur_row = next(r for r in table if r["model"] == model_name(chosen))
    chosen_name = model_name(chosen)
    if try_fisheye:
        start = copy.deepcopy(fits[chosen_name][0])  # the chosen Brown camera's pose and intrinsics
        start.lens, start.dist = EQUIDISTANT, np.zeros(5)
        try:
            fits[EQUIDISTANT] = refiner(start, world, px, list(base_free))
        except (VidreconError, ValueError, np.linalg.LinAlgError):
            fits.pop(EQUIDISTANT, None)
        if EQUIDISTANT in fits:
            row = _lens_row(fits[EQUIDISTANT], EQUIDISTANT, len(base_free), n_obs, n_pts)
            # first the standard a Brown coefficient meets: against the ideal lens, the form counted
            # as one parameter (r = f tan(a theta) / a runs from the pinhole, a = 1, to it, a -> 0),
            # at step 1's Bonferroni level; then by BIC against the Brown lens chosen (not nested)
            as_one = dict(row, parameters=row["parameters"] + 1,
                          bic=row["bic"] + np.log(n_obs))
            F, p = _ftest(as_one, none_row, 1, n_obs)
            level = alpha / (len(terms) + 1)
            earned = better(as_one, none_row, 1, level)
            row.update({"f_test_vs": "none (the form counted as one parameter)", "f_statistic": F, "p_value": p,
                        "bonferroni_alpha": level, "earns_place": bool(earned),
                        "versus": f"{chosen_name} (BIC; not nested)", "delta_bic": row["bic"] - cur_row["bic"],
                        "bic_margin": bic_margin})
            table.append(row)
            if earned and row["bic"] < cur_row["bic"] - bic_margin:
                chosen_name = EQUIDISTANT
    for r in table:
        r["chosen"] = r["model"] == chosen_name
    return chosen_name, fits, table


def heldout_test(world, px, size, known, method, fix_pp, declared, chosen, refine_with="scipy"):
    """Leave-one-out check of the `chosen` lens model against the `declared` one on the reference
    points: each point's squared prediction error (px^2) from both lenses fitted without it; the
    one-sided paired t-test that the chosen lens predicts better (Diebold-Mariano on the loss
    differences). A point the others cannot solve without is left out.
    Returns {"points", "press_declared_px2", "press_chosen_px2", "t_statistic", "p_value"}."""
    world, px = np.asarray(world, float), np.asarray(px, float)
    diff, e0, e1 = [], 0.0, 0.0
    for i in range(len(world)):
        keep = np.arange(len(world)) != i
        try:
            err = [float(np.sum((solve(world[keep], px[keep], size, known, method, m, fix_pp, refine_with)[0]
                                 .project(world[i:i + 1])[0] - px[i]) ** 2)) for m in (declared, chosen)]
        except (VidreconError, ValueError, np.linalg.LinAlgError):
            continue
        diff.append(err[0] - err[1])
        e0, e1 = e0 + err[0], e1 + err[1]
    d = np.asarray(diff, float)
    out = {"points": len(d), "press_declared_px2": e0, "press_chosen_px2": e1, "t_statistic": None, "p_value": 1.0}
    if len(d) >= 3 and np.std(d, ddof=1) > 0:
        t = float(d.mean() / (np.std(d, ddof=1) / np.sqrt(len(d))))
        # stdtr(df, -t) is stats.t.sf(t, df) (SciPy defines it so): scipy.stats is not imported here
        out.update({"t_statistic": t, "p_value": float(stdtr(len(d) - 1, -t))})
    return out


def lens_form_weights(table, chosen, margin_bic=10.0) -> list:
    """The lens forms a selection table (select_distortion's) does not clearly reject, with their BIC
    weights: every fitted form whose BIC is within `margin_bic` of the lowest (10: "very strong"
    evidence against the rest, Kass & Raftery 1995; a form further behind would carry < 0.7 % of the
    best's weight), and the `chosen` one in any case. weight = exp(-(BIC - BIC_min) / 2), normalised
    over the forms kept (Schwarz's approximation of the posterior model probability with equal prior
    odds). Rows: {"model", "bic", "delta_bic", "rms_px", "weight", "chosen"}, the chosen first."""
    rows = {r["model"]: r for r in table if "bic" in r}
    if chosen not in rows or len(rows) < 2:
        return []
    b0 = min(r["bic"] for r in rows.values())
    keep = [r for m, r in rows.items() if m == chosen or r["bic"] - b0 <= margin_bic]
    w = np.array([np.exp(-0.5 * (r["bic"] - b0)) for r in keep])
    w = w / w.sum()
    out = [{"model": r["model"], "bic": float(r["bic"]), "delta_bic": float(r["bic"] - b0),
            "rms_px": float(r["rms_px"]), "weight": float(x), "chosen": r["model"] == chosen}
           for r, x in zip(keep, w)]
    return sorted(out, key=lambda r: (not r["chosen"], -r["weight"]))


def lens_forms(world, px, size, known, method, fix_pp, table, chosen, margin_bic=10.0, refine_with="scipy") -> dict:
    """The competing lens forms of a lens chosen from the data (lens_form_weights), each solved from the
    same picks: {"criterion", "margin_bic", "chosen", "forms": [weight row + "camera" (Camera.to_dict)
    and "covariance" {"names", "matrix"}; the chosen form's camera is the calibration's own]}. The
    speed's interval is their mixture (vidrecon.uncertainty.lens_form_rows). {} when only the chosen
    form is left (it has all the weight)."""
    rows = lens_form_weights(table, chosen, margin_bic)
    if len(rows) < 2:
        return {}
    forms = []
    for r in rows:
        if r["chosen"]:
            forms.append(dict(r))
            continue
        try:
            cam, _, info = solve(world, px, size, known, method, r["model"], fix_pp, refine_with)
        except (VidreconError, ValueError, np.linalg.LinAlgError):
            continue  # a form that cannot be solved alone is no competitor
        cov = np.asarray(info["covariance"], float)
        forms.append({**r, "camera": cam.to_dict(),
                      "covariance": {"names": list(info["free_parameters"]), "matrix": cov.tolist()}})
    tot = sum(f["weight"] for f in forms)
    for f in forms:
        f["weight"] = float(f["weight"] / tot)
    if len(forms) < 2:
        return {}
    return {"criterion": "BIC weights exp(-dBIC / 2) over the fitted lens forms within margin_bic of the lowest BIC",
            "margin_bic": float(margin_bic), "chosen": chosen, "forms": forms}


def solve(world, px, size, known: Camera | None, method="auto", distortion="none", fix_principal_point=True,
          refine_with="scipy", criterion="ftest", alpha=0.01, heldout_alpha=None):
    """Camera from reference points by least squares. world (N,3) m, px (N,2), size (w, h).

    distortion = 'auto' chooses the lens (select_distortion); with `heldout_alpha` the lens chosen
    must also predict the points it was not fitted to better than the ideal lens (heldout_test at
    that level), else the ideal lens is kept (the in-sample choice stays in the table as
    'chosen_in_sample').
    Returns (camera, residuals (N,2) px, info) with info['covariance'], ['free_parameters'],
    ['sigma_px'] and, for distortion = 'auto', ['distortion_selection'] (with 'heldout' when tested)."""
    coplanar = is_coplanar(world)
    info = {"coplanar": coplanar}
    method = resolve_method(method, known, coplanar)
    if method in ("scale_bar", "two_pair"):
        raise VidreconError(f"calibration.method: '{method}' is solved by solve_frontal")
    info["method"] = method
    need = MIN_POINTS[method]
    if len(world) < need:
        raise VidreconError(f"reference_points: calibration ({method}) needs at least {need} picked points, the case "
                            f"has {len(world)}")
    cam0, base_free, extra = initial_camera(world, px, size, known, method, coplanar, fix_principal_point)
    info.update(extra)
    refiner = {"scipy": refine, "pycolmap": refine_pycolmap}.get(refine_with)
    if refiner is None:
        raise VidreconError(f"calibration.refine: unknown refiner '{refine_with}' (scipy, pycolmap)")
    info["refined_with"] = refine_with
    if distortion == "auto":
        terms = ("k1", "k2") if refine_with == "pycolmap" else LENS_TERMS  # pycolmap: radial k1, k2 only
        chosen, fits, table = select_distortion(cam0, world, px, base_free, refiner, criterion, alpha, terms=terms)
        sel = {"criterion": criterion, "alpha": alpha if criterion == "ftest" else None,
               "method": "forward selection over " + ", ".join(terms) + " then backward elimination" * (len(terms) > 2)
               + "; the equidistant fisheye by BIC against it" * (len(terms) > 2)}
        if heldout_alpha is not None and chosen != "none":  # the points the choice was not fitted to must agree
            held = heldout_test(world, px, size, known, method, fix_principal_point, "none", chosen, refine_with)
            held.update({"declared": "none", "chosen": chosen, "alpha": heldout_alpha,
                         "passed": held["p_value"] < heldout_alpha})
            sel["heldout"] = held
            if not held["passed"]:
                sel["chosen_in_sample"] = chosen
                chosen = "none"
                for r in table:
                    r["chosen"] = r["model"] == chosen
        info["distortion_selection"] = {**sel, "chosen": chosen, "candidates": table}
        info["distortion_model"] = chosen
        cam, res, cov, free, sigma = fits[chosen]
    else:
        free = base_free + model_terms(distortion)
        if distortion == EQUIDISTANT:
            if refine_with != "scipy":
                raise VidreconError("calibration.distortion: the equidistant lens is refined by scipy only "
                                    "(\"refine\": \"scipy\")")
            cam0.lens, cam0.dist = EQUIDISTANT, np.zeros(5)
        if 2 * len(world) <= len(free):
            raise VidreconError(f"reference_points: {len(world)} points are too few to solve {len(free)} camera "
                                f"parameters ({', '.join(free)}); add points or give more intrinsics")
        info["distortion_model"] = distortion
        cam, res, cov, free, sigma = refiner(cam0, world, px, free)
    if cam.depth(world).min() <= 0:
        raise VidreconError("reference_points: solution puts reference points behind the camera; check world "
                            "coordinates")
    info.update({"free_parameters": free, "covariance": cov, "sigma_px": sigma})
    return cam, res, info


def _rvec_near(rvec, ref):
    """The rotation vector equivalent to `rvec` that is closest to `ref` (continuity near pi)."""
    th = np.linalg.norm(rvec)
    if th < 1e-9:
        return rvec
    alt = rvec * (1 - 2 * np.pi / th)
    return alt if np.linalg.norm(alt - ref) < np.linalg.norm(rvec - ref) else rvec


def solve_frontal(method, world, px, names, size, known: Camera | None, plane, sigmas_px, interpolation="linear"):
    """scale_bar / two_pair. world, px, names: the points the method uses, in order (bar: 2,
    pairs: a1 a2 a3 a4). sigmas_px: pick uncertainty per point (px), propagated to the camera.

    Returns (camera, info) with info['covariance'] over info['free_parameters']."""
    w, h = size
    if known is not None:
        f, cx, cy, dist = (known.fx + known.fy) / 2, known.cx, known.cy, known.dist
    else:
        f, cx, cy, dist = float(max(w, h)), (w - 1) / 2, (h - 1) / 2, None
    K = np.array([[f, 0, cx], [0, f, cy], [0, 0, 1.0]])

    def ideal(p):
        if known is None or not np.any(known.dist):
            return np.asarray(p, float)
        return known.undistort_normalized(p) @ K[:2, :2].T + [cx, cy]

    def build(p):
        pi = ideal(p)
        if method == "scale_bar":
            return frontal.scale_bar(world, pi, names, plane, size, f, cx, cy, dist)
        return frontal.two_pair(world, pi, names, plane, size, f if known is not None else None, cx, cy, dist,
                                interpolation)

    cam, info = build(px)
    estimated_f = method == "two_pair" and known is None and info["focal_source"].startswith("from")
    free = (["f"] if estimated_f else []) + list(POSE)
    base = pack_camera(cam)
    x0 = np.array([base[k] for k in free])

    def theta(p_flat):
        c, _ = build(p_flat.reshape(-1, 2))
        vals = pack_camera(c)
        r = _rvec_near(np.array([vals["rx"], vals["ry"], vals["rz"]]), x0[-6:-3])
        vals.update(rx=r[0], ry=r[1], rz=r[2])
        return np.array([vals[k] for k in free])

    J = jacobian(theta, np.asarray(px, float).ravel(), rel=1e-3)  # 0.001 px steps on pixel coordinates
    S = np.diag(np.repeat(np.asarray(sigmas_px, float) ** 2, 2))
    cov = J @ S @ J.T
    info.update({"method": method, "free_parameters": free, "covariance": cov,
                 "focal_nominal": known is None and not estimated_f,
                 "assumption": FRONTAL_ASSUMPTION.format(plane=np.round(plane, 4).tolist())})
    return cam, info
