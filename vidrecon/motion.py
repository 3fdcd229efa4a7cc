"""Stage `motion`: fit the vehicle's X, Z and pitch histories, speeds with 95 % intervals, check
points, the gravity check on free-flying bodies, and the prescribed-motion table.

Staged case (case has a `vehicle` block): the reference point's world X(t) and Z(t) and the pitch
from the P1-P2 pair are each fitted with the model chosen by h-block cross-validation among
polynomials, a smoothing spline and, for X, the braking model (constant speed, then constant
deceleration from a fitted onset) -- see vidrecon/curves.py. `selection = "paper"` uses the fixed
degrees of seed 000 Appendix B (3 for X, 9 for Z, 4 for pitch) instead; the score table is
written either way. Pitch is the rotation about +Y (nose-down positive) relative to the first
frame; X, Z are the reference point's, and the vehicle pitches about it (the table drives the
simulator's body through that point). The check points are predicted from the fitted reference
motion and pitch (a rigid offset fitted over the clip) and compared with their own tracks (seed
000 Fig. B3). The speed at impact is dX/dt of the X model at the impact frame; `speed_series`
gives it at every tracked frame.

Case without a `vehicle` block (CCTV): the speed along the track of one point (vidrecon.speed).

Uncertainty (95 %, normal): the quadrature sum of
  tracking+fit   G Sigma G^T: G the model's linear influence on the speed, Sigma the noise of the
                 coordinate (scale from repeated tracking when tracks.csv has u_std/v_std, else
                 from residuals; serial correlation from the residuals, Bartlett-tapered);
  calibration    cameras drawn from the calibration covariance (Monte Carlo);
  pick           texture targets are tied to their pick: the tracked point is off the intended
                 point by the pick error (pick_sigma_px), i.e. it moves in a shifted plane;
  plane          the declared plane's position known to plane_sigma_m;
  model          spread of the candidate models' speeds weighted by their CV weights.
Frames: duplicated frames are dropped and dropped frames re-timed first (vidrecon.speed).
Free bodies (track body "free") get a free-flight fit of Z; g_measured / g checks scale x fps^2.
Writes motion.json and, with a vehicle, vehicle_motion.csv (t_s, x_m, z_m, pitch_rad at table_step_s).
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from numpy.polynomial import Polynomial

from vidrecon.case import load_case
from vidrecon.config import stage_config
from vidrecon.curves import Z95, model_spread, noise_covariance, parse_candidates, select
from vidrecon.errors import VidreconError
from vidrecon.outputs import provenance, read_json, write_csv_atomic, write_json_atomic


# --------------------------------------------------------------------------------------------
# geometry: world tracks and their perturbations
# --------------------------------------------------------------------------------------------
def _calibration_samples(calib, n, seed):
    """Cameras drawn from the calibration covariance (Monte Carlo over the free parameters)."""
    from vidrecon.calibrate import _pack, _unpack
    from vidrecon.camera import Camera

    cam = Camera.from_dict(calib["camera"])
    names = calib["covariance"]["names"]
    C = np.asarray(calib["covariance"]["matrix"], float)
    if not names or n <= 1 or not np.all(np.isfinite(C)):
        return []
    base = _pack(cam)
    mean = np.array([base[p] for p in names])
    rng = np.random.default_rng(seed)
    draws = rng.multivariate_normal(mean, C, size=n, method="eigh")
    out = []
    for x in draws:
        vals = {**base, **dict(zip(names, x))}
        if "f" in names:
            vals["fx"] = vals["fy"] = vals["f"]
        out.append(_unpack(vals, cam))
    return out


def _jackknife_cameras(calib):
    """Cameras re-solved with each reference point left out (same method and free parameters).
    The jackknife spread is robust to unequal and correlated reference-point errors, which the
    least-squares covariance assumes away."""
    from vidrecon.calibrate import solve
    from vidrecon.camera import Camera

    refs = calib.get("reference_points", [])
    free = calib["covariance"]["names"]
    if len(refs) < 6 or not free:
        return []
    cam = Camera.from_dict(calib["camera"])
    intr_free = {"f", "fx", "fy"} & set(free)
    known = None if intr_free else Camera(cam.fx, cam.fy, cam.cx, cam.cy, dist=cam.dist, width=cam.width, height=cam.height)
    dist_free = [k for k in ("k1", "k2", "p1", "p2", "k3") if k in free]
    distortion = {(): "none", ("k1",): "k1", ("k1", "k2"): "k1k2", ("k1", "k2", "k3"): "k1k2k3"}.get(tuple(dist_free), "full")
    W = np.array([r["world"] for r in refs], float)
    P = np.array([r["px_used"] for r in refs], float)
    size = tuple(calib.get("image_size_px") or (cam.width, cam.height))
    out = []
    for i in range(len(refs)):
        keep = np.arange(len(refs)) != i
        try:
            c, _, _ = solve(W[keep], P[keep], size, known, calib.get("method", "auto"), distortion, "cx" not in free)
        except (VidreconError, ValueError, np.linalg.LinAlgError):
            continue
        out.append(c)
    return out


def target_kinds(out_dir, case) -> dict:
    """Target kind per tracked point (quadrant/texture) from the tracks.csv comment, else the case."""
    kinds = {t.name: t.target for t in case.track}
    p = Path(out_dir) / "tracks.csv"
    if p.exists():
        with open(p) as fh:
            for ln in fh:
                if not ln.startswith("#"):
                    break
                if ln.startswith("# targets:"):
                    for item in ln[len("# targets:"):].split(";")[0].split(","):
                        if "=" in item:
                            n, k = item.strip().split("=", 1)
                            kinds[n.strip()] = k.strip()
    return kinds


class Geometry:
    """World tracks of every point and their Monte Carlo perturbations by source."""

    def __init__(self, case, cam, calib, tracks, kinds, conf):
        self.case, self.cam, self.tr, self.kinds, self.conf, self.calib = case, cam, tracks, kinds, conf, calib
        self.n_mc = int(conf["calibration_mc_samples"])
        self.seed = int(conf["seed"])
        self.cams = _calibration_samples(calib, self.n_mc, self.seed)
        # the calibration covariance scales with the residual variance of 2N - p degrees of freedom
        from scipy.stats import t as student_t

        dof = max(1, 2 * len(calib.get("reference_points", [])) - len(calib["covariance"]["names"]))
        self.calibration_dof = dof
        self.calibration_t_factor = float(student_t.ppf(0.975, dof) / 1.959963984540054)
        self._cache = {}

    def plane(self, name):
        return self.case.track_point(name).plane

    def uv(self, name):
        d = self.tr[name]
        return np.column_stack([d["u"], d["v"]])

    def world(self, name, cam=None, uv=None, plane_shift=0.0):
        pl = self.plane(name).copy()
        pl[3] += plane_shift
        return (cam or self.cam).backproject_to_plane(self.uv(name) if uv is None else uv, pl)

    def nominal(self):
        if "nominal" not in self._cache:
            self._cache["nominal"] = {n: self.world(n) for n in self.tr if self.case.track_point(n) is not None}
        return self._cache["nominal"]

    def is_texture(self, name):
        return self.kinds.get(name, "texture") not in ("quadrant",)

    def draws(self, source):
        """List of {name: world (n,3)} for source calibration | jackknife | pick | plane."""
        if source in self._cache:
            return self._cache[source]
        names = list(self.nominal())
        out = []
        if source == "calibration":
            for c in self.cams:
                out.append({n: self.world(n, cam=c) for n in names})
        elif source == "jackknife":
            for c in _jackknife_cameras(self.calib):
                out.append({n: self.world(n, cam=c) for n in names})
        elif source == "pick":
            sig = float(self.conf["pick_sigma_px"])
            tex = [n for n in names if self.is_texture(n)]
            if sig > 0 and tex:
                rng = np.random.default_rng(self.seed + 1)
                R = self.cam.R
                f = 0.5 * (self.cam.fx + self.cam.fy)
                for _ in range(self.n_mc):
                    d = dict(self.nominal())
                    for n in tex:
                        W = self.nominal()[n]
                        tp = self.case.track_point(n)
                        fr = self.tr[n]["frame"]
                        i = int(np.argmin(np.abs(fr - tp.frame)))
                        depth = float(self.cam.depth(W[i][None])[0])
                        du, dv = rng.normal(0.0, sig, 2)
                        off = depth / f * (du * R[0] + dv * R[1])  # world offset of the picked point
                        uv = self.cam.project(W + off)
                        d[n] = self.world(n, uv=uv)
                    out.append(d)
        elif source == "plane":
            sig = float(self.conf["plane_sigma_m"])
            if sig > 0:
                rng = np.random.default_rng(self.seed + 2)
                keys = {}
                for n in names:
                    keys.setdefault(tuple(np.round(self.plane(n), 9)), []).append(n)
                for _ in range(self.n_mc):
                    d = {}
                    for _, ns in keys.items():
                        s = rng.normal(0.0, sig)
                        for n in ns:
                            d[n] = self.world(n, plane_shift=s)
                    out.append(d)
        self._cache[source] = out
        return out

    def pixel_jacobians(self, extract, names, h=1e-3):
        """d quantity / d(u or v) of each named point, per sample: one array per (point, axis)."""
        nom = self.nominal()
        y0 = extract(nom)
        out = []
        for n in names:
            for j in (0, 1):
                uv = self.uv(n).copy()
                uv[:, j] += h
                d = dict(nom)
                d[n] = self.world(n, uv=uv)
                out.append((extract(d) - y0) / h)
        return out

    def track_sigma(self, extract, names):
        """Per-sample sigma of the quantity extract(worlds) from repeated-tracking u_std/v_std,
        or None when tracks.csv has no such columns for every name."""
        if not all("u_std" in self.tr[n] and "v_std" in self.tr[n] for n in names):
            return None
        nom = self.nominal()
        y0 = extract(nom)
        var = np.zeros_like(y0)
        h = 1e-3
        for n in names:
            for j, col in ((0, "u_std"), (1, "v_std")):
                s = np.nan_to_num(self.tr[n][col], nan=0.0)
                uv = self.uv(n).copy()
                uv[:, j] += h * s
                d = dict(nom)
                d[n] = self.world(n, uv=uv)
                var += ((extract(d) - y0) / h) ** 2
        sig = np.sqrt(var)
        return sig if np.all(sig > 0) else None


# --------------------------------------------------------------------------------------------
# one measured quantity: model selection and uncertainty of its derivatives
# --------------------------------------------------------------------------------------------
class Measured:
    """A coordinate y(t) = extract(world tracks), fitted with model selection."""

    def __init__(self, geo: Geometry, t, extract, names, candidates, conf, fixed=None, what=""):
        self.geo, self.t, self.extract, self.names, self.conf = geo, np.asarray(t, float), extract, names, conf
        self.y = extract(geo.nominal())
        self.sigma_track = geo.track_sigma(extract, names)
        w = 1.0 / self.sigma_track**2 if self.sigma_track is not None else np.ones_like(self.y)
        self.w = w / np.mean(w)
        try:
            self.sel = select(self.t, self.y, self.w, candidates, conf["cv_block"], conf["cv_folds"], fixed,
                              conf["selection_rule"])
        except VidreconError as e:
            raise VidreconError(f"{what}: {e}") from None
        self.fit = self.sel.winner
        self.noise = noise_covariance(self.fit, self.sigma_track, conf["hac_lags"])
        self.noise_info = dict(self.noise.info)
        sb, tau = float(conf["track_bias_px"]), float(conf["track_bias_frames"])
        if sb > 0 and tau > 0 and len(self.t) > 1:
            dt = float(np.median(np.diff(self.t)))
            K = np.exp(-np.abs(np.subtract.outer(self.t, self.t)) / (tau * dt))
            for J in geo.pixel_jacobians(extract, names):
                self.noise.add_slow(np.outer(J, J) * K * sb**2)
            self.noise_info["slow_tracking_error"] = {"sigma_px": sb, "correlation_frames": tau,
                                                      "model": "exponential (Ornstein-Uhlenbeck) per point and image axis"}

    def std_components(self, t_eval, order):
        """Value of the derivative at t_eval and the std of each uncertainty source (arrays)."""
        t_eval = np.atleast_1d(np.asarray(t_eval, float))
        G = self.fit.influence(t_eval, order)
        q = self.fit(t_eval, order)
        comp = {"tracking_fit": self.noise.std(G)}
        tf = self.geo.calibration_t_factor
        for src in ("calibration", "pick", "plane"):
            ds = self.geo.draws(src)
            if len(ds) > 1:
                Q = np.array([G @ self.extract(d) for d in ds])
                comp[src] = Q.std(axis=0) * (tf if src == "calibration" else 1.0)
            else:
                comp[src] = np.zeros_like(q)
        jk = self.geo.draws("jackknife")
        if len(jk) > 2:  # the calibration part is the larger of the covariance and the jackknife estimate
            Q = np.array([G @ self.extract(d) for d in jk])
            self.jackknife_std = np.sqrt((len(jk) - 1) * Q.var(axis=0))
            comp["calibration"] = np.maximum(comp["calibration"], self.jackknife_std)
        comp["model_selection"] = model_spread(self.sel, t_eval, order)
        total = np.sqrt(sum(c**2 for c in comp.values()))
        return q, total, comp

    def curve_doc(self, unit, scale=1.0, shift=0.0):
        return curve_doc(self.fit, unit, scale, shift, self.sel, self.noise_info)


def curve_doc(fit, unit, scale=1.0, shift=0.0, sel=None, noise=None):
    """JSON description of a fitted curve; evaluate it with evaluate_curve(doc, t_s).
    `shift` (in the fit's unit) is subtracted from the curve; `scale` converts units."""
    p = fit.params
    d = {"model": fit.family, "label": fit.label, "unit": unit}
    if fit.family == "polynomial":
        coef = np.array(p["coef"], float)
        coef[0] -= shift
        d.update({"degree": p["degree"], "coef": (coef * scale).tolist(), "domain_s": p["domain_s"],
                  "basis": "numpy.polynomial.Polynomial(coef, domain=domain_s): power series in s = (2t - (t0 + t1)) / (t1 - t0)"})
    elif fit.family == "smoothing_spline":
        d.update({"degree": 3, "coef": ((np.array(p["coef"]) - shift) * scale).tolist(), "knots_s": p["knots_s"],
                  "domain_s": p["domain_s"], "lam_rel": p["lam_rel"], "effective_dof": fit.n_params,
                  "basis": "scipy.interpolate.BSpline(knots_s, coef, 3) evaluated at t (s)"})
    elif fit.family == "braking":
        d.update({"degree": 2, "coef": [(p["c0"] - shift) * scale, p["c1"] * scale, p["a"] * scale],
                  "onset_s": p["onset_s"], "t_ref_s": p["t_ref_s"], "domain_s": p["domain_s"],
                  "basis": "y(t) = coef[0] + coef[1] (t - t_ref_s) - coef[2]/2 max(t - onset_s, 0)^2 (coef[2] = deceleration)"})
    elif fit.family == "free_flight":
        c3 = p.get("c3", -0.5 * p.get("g_fixed_mps2", 0.0))
        d.update({"degree": 2, "coef": [(p["c0"] - shift) * scale, p["c1"] * scale, p.get("c2", 0.0) * scale, c3 * scale],
                  "onset_s": p["onset_s"], "t_ref_s": p["t_ref_s"], "domain_s": p["domain_s"],
                  "airborne_throughout": p["airborne_throughout"],
                  "basis": "y(t) = coef[0] + coef[1] tau + coef[2] h + coef[3] h^2, tau = t - t_ref_s, h = max(t - onset_s, 0) "
                           "(h = tau when airborne_throughout)"})
    r = fit.residuals
    d.update({"residual_rms": float(np.sqrt(np.mean(r**2))) * scale, "n": len(r)})
    if noise:
        d["residual_lag1_autocorr"] = noise["lag1_autocorr"]
        d["noise"] = {k: (v * scale if k == "sigma_rms" else v) for k, v in noise.items()}
    if sel is not None:
        rows = sorted(sel.table, key=lambda r_: r_["cv_rms"])
        win = next(r_ for r_ in rows if r_["label"] == fit.label)
        others = [r_ for r_ in rows if r_["label"] != fit.label]
        d["selection"] = {
            "criterion": sel.criterion, "winner": fit.label,
            "margin": (others[0]["cv_rms"] / win["cv_rms"] if others and win["cv_rms"] > 0 else None),
            "margin_note": "CV RMS of the best other model / CV RMS of the winner (> 1: the winner predicts held-out frames better)",
            "scores": [{**r_, "cv_rms": r_["cv_rms"] * scale, "residual_rms": r_["residual_rms"] * scale} for r_ in rows],
        }
    return d


def evaluate_curve(c: dict, t, order=0):
    """Evaluate a curve description written by curve_doc at times t (s); result in c["unit"]."""
    t = np.asarray(t, float)
    m = c.get("model", "polynomial")
    if m == "polynomial":
        P = Polynomial(c["coef"], domain=c["domain_s"])
        return (P.deriv(order) if order else P)(t)
    if m == "smoothing_spline":
        from scipy.interpolate import BSpline

        b = BSpline(np.asarray(c["knots_s"]), np.asarray(c["coef"]), 3)
        return (b.derivative(order) if order else b)(t)
    tau = t - c["t_ref_s"]
    if m == "braking":
        c0, c1, a = c["coef"]
        h = np.clip(t - c["onset_s"], 0, None)
        return [c0 + c1 * tau - 0.5 * a * h**2, c1 - a * h, -a * (h > 0), 0 * t][min(order, 3)]
    if m == "free_flight":
        c0, c1, c2, c3 = c["coef"]
        if c.get("airborne_throughout") or c.get("onset_s") is None:
            h, step = tau, np.ones_like(t)
        else:
            h, step = np.clip(t - c["onset_s"], 0, None), (t > c["onset_s"]).astype(float)
        return [c0 + c1 * tau + c2 * h + c3 * h**2, c1 + c2 * step + 2 * c3 * h, 2 * c3 * step, 0 * t][min(order, 3)]
    raise VidreconError(f"curve model '{m}' is unknown")


class CurveFunction:
    """Callable view of a curve description (motion.json curves.*): f(t_s), f.deriv()."""

    def __init__(self, doc, order=0):
        self.doc, self.order = doc, order

    def __call__(self, t):
        return evaluate_curve(self.doc, t, self.order)

    def deriv(self, m=1):
        return CurveFunction(self.doc, self.order + m)


# --------------------------------------------------------------------------------------------
def _cands(conf, key, fixed_degree):
    c = parse_candidates(conf[key], conf["g_mps2"])
    if conf["selection"] == "paper":
        from vidrecon.curves import Candidate

        if not any(x.family == "polynomial" and x.degree == fixed_degree for x in c):
            c.append(Candidate("polynomial", fixed_degree))
        return c, f"polynomial({fixed_degree})"
    if conf["selection"] != "cv":
        raise VidreconError(f"config.motion.selection: '{conf['selection']}' is not cv or paper")
    return c, None


def _common(a, b):
    common = np.intersect1d(a["frame"], b["frame"])
    return common, np.searchsorted(a["frame"], common), np.searchsorted(b["frame"], common)


def pitch_series(tr, pair):
    """Measured pitch (rad, about +Y, nose-down positive; zero not yet fixed) from the pitch pair's
    tracks: theta = -atan2(dz, dx) of P1->P2. Returns (t_s, theta_rad, common frames)."""
    a, b = tr[pair[0]], tr[pair[1]]
    common, ia, ib = _common(a, b)
    phi = np.unwrap(np.arctan2(b["z"][ib] - a["z"][ia], b["x"][ib] - a["x"][ia]))
    return a["t"][ia], -phi, common


def _pitch_extract(p1, p2, ia, ib):
    def f(W):
        d = W[p2][ib] - W[p1][ia]
        return -np.unwrap(np.arctan2(d[:, 2], d[:, 0]))
    return f


def _series(m: Measured, frames, t, order=1):
    q, tot, comp = m.std_components(t, order)
    return {"frame": [int(f) for f in frames], "t_s": [float(x) for x in t], "value": q.tolist(),
            "ci95_lo": (q - Z95 * tot).tolist(), "ci95_hi": (q + Z95 * tot).tolist(), "std": tot.tolist()}


def _uncertainty_doc(comp, total, note):
    d = {"std_mps": float(total)}
    for k, v in comp.items():
        d[f"{k}_std_mps"] = float(np.atleast_1d(v)[0])
    d["fit_std_mps"] = d["tracking_fit_std_mps"]  # name used before model selection existed
    d["note"] = note
    return d


UNC_NOTE = ("quadrature sum: tracking+fit (model influence G Sigma G^T, Sigma from repeated tracking or residuals "
            "with serial correlation, t-expanded, plus a slow tracking error track_bias_px), calibration (the larger of "
            "a Monte Carlo over the calibration covariance, t-expanded, and a leave-one-reference-point-out jackknife), "
            "pick (texture targets: the tracked point is off the intended one by the pick error), plane (declared "
            "plane position known to plane_sigma_m), model_selection (CV-weighted spread of the candidate models)")


def main(conf: dict | None, case_path, out_dir, video=None) -> Path:
    """Fit the motion; write out_dir/motion.json (and vehicle_motion.csv); return motion.json's path."""
    from vidrecon import speed as spd
    from vidrecon.camera import Camera
    from vidrecon.track import load_tracks

    case = load_case(case_path)
    conf = conf or stage_config("motion", case.config)
    out_dir = Path(out_dir)
    tr = load_tracks(out_dir)
    calib = read_json(out_dir / "calibration.json", "calibration.json")
    cam = Camera.from_dict(calib["camera"])
    kinds = target_kinds(out_dir, case)
    prov = provenance({"case": case.path, "video": case.video, "calibration": out_dir / "calibration.json",
                       "tracks": out_dir / "tracks.csv"})
    if case.vehicle:
        ref = case.vehicle["reference"]
        if ref not in tr:
            raise VidreconError(f"vehicle.reference: '{ref}' was not tracked (no rows in tracks.csv)")
    else:
        ref = spd.speed_point(case, tr, conf)
    timing = spd.prepare_timing(case, tr, cam, conf, video, ref, kinds)
    tr = timing.tracks
    geo = Geometry(case, cam, calib, tr, kinds, conf)
    doc = {"provenance": prov}
    warnings = list(timing.warnings)
    table = None
    if case.vehicle:
        res = _vehicle(case, geo, tr, ref, conf, timing)
        doc.update(res["doc"])
        table = res["table"]
    else:
        res = spd.along_track(case, geo, ref, conf, timing)
        doc.update(spd.motion_doc(res))
    doc["timing"] = timing.report
    free = _free_bodies(case, geo, tr, conf, timing)
    if free:
        doc["free_bodies"] = free
        doc["gravity_check"] = {n: f["gravity_check"] for n, f in free.items() if "gravity_check" in f}
        for n, f in free.items():
            g = f.get("gravity_check", {})
            if g.get("flagged"):
                warnings.append(g["message"])
    doc["warnings"] = warnings
    if table is not None:
        write_csv_atomic(out_dir / "vehicle_motion.csv", ["t_s", "x_m", "z_m", "pitch_rad"], table,
                         [f"vidrecon {prov['version']} prescribed vehicle motion of {ref} (world X along travel, Z up); "
                          f"the body pitches about {ref}; pitch about +Y, nose-down positive, relative to the first frame; "
                          f"models x={doc['curves']['x']['label']}, z={doc['curves']['z']['label']}"
                          + (f", pitch={doc['curves']['pitch']['label']}" if "pitch" in doc["curves"] else ""),
                          "inputs: " + ", ".join(f"{k} sha256:{v_['sha256']}" for k, v_ in prov["inputs"].items())])
        doc["motion_table"] = {"path": "vehicle_motion.csv", "step_s": conf["table_step_s"], "rows": len(table),
                               "columns": "t_s video time (s from the first frame; rows from the first tracked frame); x_m, z_m of the "
                                          "reference point; pitch_rad relative to the first tracked frame"}
    for w in warnings:
        print(f"motion: warning: {w}", file=sys.stderr)
    return write_json_atomic(out_dir / "motion.json", doc)


# --------------------------------------------------------------------------------------------
def _vehicle(case, geo, tr, ref, conf, timing):
    d = tr[ref]
    t = d["t"]
    cx, fx_ = _cands(conf, "candidates_x", conf["degree_x"])
    cz, fz_ = _cands(conf, "candidates_z", conf["degree_z"])
    mx = Measured(geo, t, lambda W: W[ref][:, 0], [ref], cx, conf, fx_, "curves.x")
    mz = Measured(geo, t, lambda W: W[ref][:, 2], [ref], cz, conf, fz_, "curves.z")
    curves = {"x": mx.curve_doc("m"), "z": mz.curve_doc("m")}
    curves["x"]["definition"] = f"world X of {ref} (m)"
    curves["z"]["definition"] = f"world Z of {ref} (m)"
    mp = None
    pair = case.vehicle.get("pitch_pair")
    if pair and all(p in tr for p in pair):
        common, ia, ib = _common(tr[pair[0]], tr[pair[1]])
        if len(common) >= 8:
            cp, fp_ = _cands(conf, "candidates_pitch", conf["degree_pitch"])
            tp = tr[pair[0]]["t"][ia]
            mp = Measured(geo, tp, _pitch_extract(pair[0], pair[1], ia, ib), list(pair), cp, conf, fp_, "curves.pitch")
            th0 = float(mp.fit(np.array([t[0]]))[0])
            curves["pitch"] = mp.curve_doc("deg", np.degrees(1.0), th0)
            curves["pitch"]["definition"] = ("rotation about +Y (nose-down positive) relative to the first frame, from the "
                                             "pitch pair " + "-".join(pair) + f"; the body pitches about {ref}")
    # impact
    if case.impact_frame is not None:
        t_imp = timing.time_of_frame(case.impact_frame)
        definition = f"dX/dt of {ref} at the impact frame {case.impact_frame} ({mx.fit.label})"
    else:
        t_imp = float(t[0])
        definition = f"dX/dt of {ref} at the first tracked frame ({mx.fit.label})"
    v, tot, comp = mx.std_components([t_imp], 1)
    v, tot = float(v[0]), float(tot[0])
    # per-candidate speed at impact, for the score table
    for row in curves["x"]["selection"]["scores"]:
        row["speed_at_impact_mps"] = float(mx.sel.fits[row["label"]](np.array([t_imp]), 1)[0])
    series = _series(mx, d["frame"], t)
    doc = {
        "reference_point": ref, "t_impact_s": t_imp, "impact_frame": case.impact_frame,
        "speed_at_impact_mps": v, "speed_ci95_mps": [v - Z95 * tot, v + Z95 * tot], "speed_at_impact_kmh": v * 3.6,
        "speed_definition": definition,
        "speed_uncertainty": {**_uncertainty_doc(comp, tot, UNC_NOTE), "calibration_mc_samples": len(geo.cams),
                              "pick_sigma_px": conf["pick_sigma_px"], "plane_sigma_m": conf["plane_sigma_m"],
                              "texture_targets": [n for n in [ref] if geo.is_texture(n)]},
        "speed_series": {"definition": f"dX/dt of {ref} ({mx.fit.label}) at each tracked frame, m/s, 95 % interval",
                         **{("speed_mps" if k == "value" else k): v_ for k, v_ in series.items()}},
        "curves": curves,
        "vehicle_reference": {"point": ref, "pitch_about": ref,
                              "note": "x_m, z_m are the world X, Z of the reference point; the body rotates about it by pitch"},
    }
    checks = _check_points(case, geo, tr, ref, mx, mz, mp, t[0])
    if checks:
        doc["check_points"] = checks
    table = _motion_table(mx, mz, mp, t, conf["table_step_s"])
    return {"doc": doc, "table": table}


def _pitch_rel(mp, t, t0):
    if mp is None:
        return np.zeros_like(np.asarray(t, float))
    return mp.fit(np.asarray(t, float)) - float(mp.fit(np.array([t0]))[0])


def _check_points(case, geo, tr, ref, mx, mz, mp, t0):
    """Predict each check point from the fitted reference motion and pitch; compare with its track."""
    out = {}
    for q in case.vehicle.get("check_points", []):
        if q not in tr or len(tr[q]["frame"]) < 3:
            out[q] = {"status": "not tracked (or fewer than 3 frames)", "frames": int(len(tr.get(q, {}).get("frame", [])))}
            continue
        tq = tr[q]["t"]
        W = geo.nominal()[q]
        p0 = np.column_stack([mx.fit(tq), mz.fit(tq)])
        th = _pitch_rel(mp, tq, t0)
        c, s = np.cos(th), np.sin(th)
        rel = W[:, [0, 2]] - p0
        # local offset in the first-frame orientation: world = R(th) @ local, R = [[c, s], [-s, c]]
        loc = np.column_stack([c * rel[:, 0] - s * rel[:, 1], s * rel[:, 0] + c * rel[:, 1]])
        L = loc.mean(0)
        pred = p0 + np.column_stack([c * L[0] + s * L[1], -s * L[0] + c * L[1]])
        e = 1000.0 * (W[:, [0, 2]] - pred)
        out[q] = {"frames": int(len(tq)), "offset_from_reference_m": L.tolist(),
                  "rms_mm": {"x": float(np.sqrt(np.mean(e[:, 0] ** 2))), "z": float(np.sqrt(np.mean(e[:, 1] ** 2)))},
                  "max_mm": {"x": float(np.abs(e[:, 0]).max()), "z": float(np.abs(e[:, 1]).max())},
                  "rms_without_pitch_mm": {"z": float(np.sqrt(np.mean((1000 * (W[:, 2] - p0[:, 1] - (W[:, 2] - p0[:, 1]).mean())) ** 2)))},
                  "note": f"predicted = fitted {ref} X, Z + pitch rotation of a rigid offset (least squares over the clip)"}
    return out


def _motion_table(mx, mz, mp, t, step):
    ts = np.arange(t[0], t[-1] + 1e-12, step)
    x = mx.fit(ts)
    z = mz.fit(ts)
    th = _pitch_rel(mp, ts, t[0])
    # t_s on the video clock (s from the first frame), as vehicle_motion.csv promises: the simulation and the
    # check-point report compare it with tracks.csv times (a reference first tracked after frame 0 shifted it)
    return [[f"{a:.6f}", f"{b:.6f}", f"{c:.6f}", f"{d:.8f}"] for a, b, c, d in zip(ts, x, z, th)]


# --------------------------------------------------------------------------------------------
def _free_bodies(case, geo, tr, conf, timing):
    out = {}
    for tp in case.track:
        if tp.body != "free" or tp.name not in tr:
            continue
        n = tp.name
        d = tr[n]
        if len(d["t"]) < 10:
            out[n] = {"status": f"tracked in only {len(d['t'])} frames: no free-flight fit"}
            continue
        if abs(tp.plane[2]) > 0.99:
            out[n] = {"status": "its plane is horizontal: the vertical motion is not measured, no gravity check"}
            continue
        cz = parse_candidates(conf["candidates_free"], conf["g_mps2"])
        try:
            mz = Measured(geo, d["t"], lambda W, n=n: W[n][:, 2], [n], cz, conf, None, f"free body {n}")
        except VidreconError as e:
            out[n] = {"status": str(e)}
            continue
        entry = {"curves": {"z": mz.curve_doc("m")}}
        entry["curves"]["z"]["definition"] = f"world Z of {n} (m)"
        entry["gravity_check"] = _gravity(geo, n, d, conf, timing)
        out[n] = entry
    return out


def _gravity(geo, n, d, conf, timing):
    from vidrecon.curves import Candidate

    g0 = float(conf["g_mps2"])
    try:
        m = Measured(geo, d["t"], lambda W: W[n][:, 2], [n], [Candidate("free_flight", g=None)], conf, None, f"gravity check {n}")
    except VidreconError as e:
        return {"status": str(e)}
    f = m.fit
    tl = float(d["t"][-1])
    a, tot, comp = m.std_components([tl], 2)
    g = -float(a[0])
    sd = float(tot[0])
    ratio, sr = g / g0, sd / g0
    lo, hi = ratio - Z95 * sr, ratio + Z95 * sr
    onset = f.params["onset_s"]
    n_flight = int(np.sum(d["t"] > onset)) if onset is not None else len(d["t"])
    fps = timing.fps_used
    flagged = bool((lo > 1 or hi < 1) and abs(ratio - 1) > conf["gravity_tolerance"])
    res = {"g_measured_mps2": g, "g_expected_mps2": g0, "ratio": ratio, "ratio_ci95": [lo, hi],
           "ratio_std": sr, "release_s": onset, "flight_samples": n_flight, "fps_used": fps,
           "flagged": flagged, "tolerance": conf["gravity_tolerance"],
           "uncertainty": {k: float(v[0]) / g0 for k, v in comp.items()},
           "definition": "ratio = g_measured / g; g_measured = -d2Z/dt2 of a free-flight fit (fitted release, g free); "
                         "ratio = (scale error) x (fps_used / fps_true)^2"}
    if ratio > 0:
        res["implied_fps_if_scale_right"] = fps / np.sqrt(ratio)
        res["implied_scale_factor_if_fps_right"] = 1.0 / ratio
    if flagged:
        msg = (f"gravity check failed for '{n}': g_measured = {g:.4g} m/s^2 = {ratio:.4g} x {g0:g} (95% [{lo:.4g}, {hi:.4g}]). "
               f"Time base or scale is wrong: with the scale right the true frame rate is {fps / np.sqrt(ratio):.4g} fps "
               f"(timestamps used: {fps:.4g} fps) -- set \"fps\" in the case; with the fps right the plane depth/scale is off "
               f"by a factor {1 / ratio:.4g}.")
        res["message"] = msg
    else:
        res["message"] = f"gravity check passed for '{n}': g_measured/g = {ratio:.4f} (95% [{lo:.4f}, {hi:.4f}])"
    return res


# --------------------------------------------------------------------------------------------
def register(sub):
    from vidrecon.cli import stage_command

    def describe(path, args):
        d = read_json(path)
        lo, hi = d["speed_ci95_mps"]
        lines = [f"speed {d['speed_at_impact_mps']:.3f} m/s ({d['speed_at_impact_kmh']:.2f} km/h), 95% [{lo:.3f}, {hi:.3f}] m/s -> {path}"]
        for k, c in d.get("curves", {}).items():
            sel = c.get("selection")
            if sel:
                lines.append(f"  {k}: {sel['winner']}" + (f" (next best CV RMS x{sel['margin']:.3f})" if sel.get("margin") else ""))
        lines += ["  " + g["message"] for g in d.get("gravity_check", {}).values() if "message" in g]
        return "\n".join(lines)

    stage_command(sub, "motion", "fit X/Z/pitch with model selection, speed at impact with 95%% interval -> motion.json",
                  main, describe)
