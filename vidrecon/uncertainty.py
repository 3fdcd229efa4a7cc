"""Uncertainty of quantities measured from tracks: world tracks and their perturbations by source
(`Geometry`), and one fitted coordinate with the standard deviation of its derivatives by source
(`Measured`). Shared by the motion and speed stages.

Sources (95 %, normal; combined in quadrature):
  tracking+fit   G Sigma G^T: G the model's linear influence on the value, Sigma the noise of the
                 coordinate (scale from repeated tracking when tracks.csv has u_std/v_std, else
                 from residuals; serial correlation from the residuals, Bartlett-tapered), plus a
                 slow tracking error (track_bias_px, exponential correlation);
  calibration    cameras drawn from the calibration covariance (Monte Carlo, t-expanded) or, when
                 larger, the leave-one-reference-point-out jackknife;
  pick           texture targets are tied to their pick: the tracked point is off the intended
                 point by the pick error (pick_sigma_px), i.e. it moves in a shifted plane;
  plane          the declared plane's position known to plane_sigma_m;
  model          spread of the candidate models' values weighted by their CV weights.
World frame: X along travel, Z up, Y lateral, metres; t in s.
"""
from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from vidrecon.calibrate.refine import pack_camera, unpack_camera
from vidrecon.calibrate.solve import model_name, solve
from vidrecon.camera import Camera
from vidrecon.curves import DENSE_MAX_SAMPLES, Z95, curve_doc, model_spread, noise_covariance, select, student_t_ppf
from vidrecon.errors import VidreconError

CENTRE_MODEL_KINDS = ("circle", "ellipse", "blob")  # tracked target kinds located by a centre model (centre_sigma_px)


# --------------------------------------------------------------------------------------------
# geometry: world tracks and their perturbations
# --------------------------------------------------------------------------------------------
def calibration_samples(calib, n, seed):
    """Cameras drawn from the calibration covariance (Monte Carlo over the free parameters)."""
    cam = Camera.from_dict(calib["camera"])
    names = calib["covariance"]["names"]
    C = np.asarray(calib["covariance"]["matrix"], float)
    if not names or n <= 1 or not np.all(np.isfinite(C)):
        return []
    base = pack_camera(cam)
    mean = np.array([base[p] for p in names])
    rng = np.random.default_rng(seed)
    draws = rng.multivariate_normal(mean, C, size=n, method="eigh")
    out = []
    for x in draws:
        vals = {**base, **dict(zip(names, x))}
        if "f" in names:
            vals["fx"] = vals["fy"] = vals["f"]
        out.append(unpack_camera(vals, cam))
    return out


def jackknife_cameras(calib):
    """Cameras re-solved with each reference point left out (same method and free parameters).
    The jackknife spread is robust to unequal and correlated reference-point errors, which the
    least-squares covariance assumes away."""
    refs = calib.get("reference_points", [])
    free = calib["covariance"]["names"]
    if len(refs) < 6 or not free:
        return []
    cam = Camera.from_dict(calib["camera"])
    intr_free = {"f", "fx", "fy"} & set(free)
    known = None if intr_free else Camera(cam.fx, cam.fy, cam.cx, cam.cy, dist=cam.dist, width=cam.width,
                                          height=cam.height)
    dist_free = [k for k in ("k1", "k2", "p1", "p2", "k3") if k in free]
    distortion = "equidistant" if cam.lens == "equidistant" else model_name(dist_free)  # e.g. "none", "k1k2p1"
    W = np.array([r["world"] for r in refs], float)
    P = np.array([r["px_used"] for r in refs], float)
    size = tuple(calib.get("image_size_px") or (cam.width, cam.height))
    out = []
    for i in range(len(refs)):
        keep = np.arange(len(refs)) != i
        try:
            method = {"given_pose": "pnp"}.get(calib.get("method", "auto"), calib.get("method", "auto"))  # its check
            c, _, _ = solve(W[keep], P[keep], size, known, method, distortion, "cx" not in free)
        except (VidreconError, ValueError, np.linalg.LinAlgError):
            continue
        out.append(c)
    return out


class Geometry:
    """World tracks of every point and their Monte Carlo perturbations by source."""

    def __init__(self, case, cam, calib, tracks, kinds, conf, samples_per_frame=1):
        self.case, self.cam, self.tr, self.kinds, self.conf, self.calib = case, cam, tracks, kinds, conf, calib
        self.spf = int(samples_per_frame)  # track rows per case frame (2: an interlaced clip tracked per field)
        self.n_mc = int(conf["calibration_mc_samples"])
        self.seed = int(conf["seed"])
        self.cams = calibration_samples(calib, self.n_mc, self.seed)
        # the calibration covariance scales with the residual variance of 2N - p degrees of freedom
        dof = max(1, 2 * len(calib.get("reference_points", [])) - len(calib["covariance"]["names"]))
        self.calibration_dof = dof
        self.calibration_t_factor = float(student_t_ppf(0.975, dof) / 1.959963984540054)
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
        return self.kinds.get(name, "texture") not in ("quadrant",) + CENTRE_MODEL_KINDS

    @property
    def long(self):
        """A long track (more samples than DENSE_MAX_SAMPLES): draws are computed when read."""
        return max((len(d["frame"]) for d in self.tr.values()), default=0) > DENSE_MAX_SAMPLES

    def draws(self, source):
        """List of {name: world (n,3)} for source calibration | jackknife | pick | plane. For a
        long track each draw is a mapping that back-projects a point when it is read (the same
        numbers; memory does not hold every point's world track in every draw)."""
        if source in self._cache:
            return self._cache[source]
        draws = self._lazy_draws(source)
        if not self.long:  # a short track: every draw back-projected once and kept
            draws = [d.materialise() for d in draws]
        self._cache[source] = draws
        return draws

    def _lazy_draws(self, source):
        """draws(source) as _Draw mappings: the same random numbers, drawn in the same order."""
        names = list(self.nominal())
        if source == "calibration":
            return [_Draw(self, {n: ("cam", c) for n in names}) for c in self.cams]
        if source == "jackknife":
            return [_Draw(self, {n: ("cam", c) for n in names}) for c in jackknife_cameras(self.calib)]
        out = []
        if source == "pick":
            sigs = {n: float(self.conf["pick_sigma_px"]) if self.is_texture(n)
                    else float(self.conf.get("centre_sigma_px", 0.0)) if self.kinds.get(n) in CENTRE_MODEL_KINDS
                    else 0.0 for n in names}
            tex = [n for n in names if sigs[n] > 0]
            if tex:
                rng = np.random.default_rng(self.seed + 1)
                R = self.cam.R
                f = 0.5 * (self.cam.fx + self.cam.fy)
                for _ in range(self.n_mc):
                    how = {}
                    for n in tex:
                        W = self.nominal()[n]
                        tp = self.case.track_point(n)
                        fr = self.tr[n]["frame"]
                        i = int(np.argmin(np.abs(fr - tp.frame * self.spf)))
                        depth = float(self.cam.depth(W[i][None])[0])
                        du, dv = rng.normal(0.0, sigs[n], 2)
                        how[n] = ("offset", depth / f * (du * R[0] + dv * R[1]))
                    out.append(_Draw(self, how))
        elif source == "plane":
            sig = float(self.conf["plane_sigma_m"])
            if sig > 0:
                rng = np.random.default_rng(self.seed + 2)
                keys = {}
                for n in names:
                    keys.setdefault(tuple(np.round(self.plane(n), 9)), []).append(n)
                for _ in range(self.n_mc):
                    how = {}
                    for _, ns in keys.items():
                        sh = rng.normal(0.0, sig)
                        for n in ns:
                            how[n] = ("shift", sh)
                    out.append(_Draw(self, how, order=list(how)))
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


class _Draw(Mapping):
    """One Monte Carlo draw of every point's world track, back-projected when read (not kept)."""

    def __init__(self, geo, how, order=None):
        self.geo, self.how = geo, how
        self.order = list(geo.nominal()) if order is None else order  # key order when materialised

    def __getitem__(self, name):
        g = self.geo
        kind, v = self.how.get(name, ("nominal", None))
        if kind == "cam":
            return g.world(name, cam=v)
        if kind == "offset":
            return g.world(name, uv=g.cam.project(g.nominal()[name] + v))
        if kind == "shift":
            return g.world(name, plane_shift=v)
        return g.nominal()[name]

    def materialise(self) -> dict:
        """{name: world (n,3)} in `order`: the values __getitem__ gives, with one undistortion per
        camera for all points (a short track's draws are all read)."""
        g = self.geo
        jobs = {}  # id(camera) -> (camera, [(name, pixels, plane)])
        out = {}
        for n in self.order:
            kind, v = self.how.get(n, ("nominal", None))
            cam, uv, pl = g.cam, g.uv(n), g.plane(n).copy()
            if kind == "cam":
                cam = v
            elif kind == "offset":
                uv = g.cam.project(g.nominal()[n] + v)
            elif kind == "shift":
                pl[3] += v
            else:
                out[n] = g.nominal()[n]
                continue
            jobs.setdefault(id(cam), (cam, []))[1].append((n, uv, pl))
        for cam, items in jobs.values():
            for (n, _, _), w in zip(items, cam.backproject_to_planes([i[1] for i in items], [i[2] for i in items])):
                out[n] = w
        return {n: out[n] for n in self.order}

    def __iter__(self):
        return iter(self.geo.nominal())

    def __len__(self):
        return len(self.geo.nominal())


def with_unrepeated_noise(sigma_track, fit):
    """Per-sample sigma of the repeated tracking plus the noise the repeats do not see, from the
    residuals of `fit` (an unweighted fit of the same samples): sqrt(s_i^2 + s0^2), s0^2 = the
    residual variance in excess of the mean repeat variance (>= 0).

    A few repeats of the tracker on the same frames share the image noise, the codec and the
    target's appearance, so their spread is a small part of the error (on the test bed 1/600 of
    the residual) and, from 3 repeats, a poor estimate of it (2 degrees of freedom: some samples
    get a spread near 0). Weights 1/s_i^2 alone let those few samples set the curve (a staged
    speed 0.3 % off on 80 frames); the excess residual variance is common to the samples, so it
    keeps the weights near equal unless the repeats really differ by more than it."""
    s = np.asarray(sigma_track, float)
    r = np.asarray(fit.residuals, float)
    s2_res = float(r @ r) / max(1.0, len(r) - fit.n_params)
    s0_2 = max(0.0, s2_res - float(np.mean(s**2)))
    return np.sqrt(s**2 + s0_2)


class Measured:
    """A coordinate y(t) = extract(world tracks), fitted with model selection (samples weighted by
    their tracking sigma: the repeats' spread plus the excess residual variance, with_unrepeated_noise)."""

    def __init__(self, geo: Geometry, t, extract, names, candidates, conf, fixed=None, what=""):
        self.geo, self.t, self.extract, self.names, self.conf = geo, np.asarray(t, float), extract, names, conf
        self.y = extract(geo.nominal())
        self.sigma_track = geo.track_sigma(extract, names)
        self.w = np.ones_like(self.y)
        try:
            self.sel = select(self.t, self.y, self.w, candidates, conf["cv_block"], conf["cv_folds"], fixed,
                              conf["selection_rule"])
            if self.sigma_track is not None:
                self.sigma_track = with_unrepeated_noise(self.sigma_track, self.sel.winner)
                w = 1.0 / self.sigma_track**2
                self.w = w / np.mean(w)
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
            for J in geo.pixel_jacobians(extract, names):
                self.noise.add_slow(J, sb, self.t, tau * dt)
            self.noise_info["slow_tracking_error"] = {"sigma_px": sb, "correlation_frames": tau,
                                                      "model": "exponential (Ornstein-Uhlenbeck) per point and image "
                                                               "axis"}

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
                Q = self._propagate(G, src, ds)
                comp[src] = Q.std(axis=0) * (tf if src == "calibration" else 1.0)
            else:
                comp[src] = np.zeros_like(q)
        jk = self.geo.draws("jackknife")
        if len(jk) > 2:  # the calibration part is the larger of the covariance and the jackknife estimate
            Q = self._propagate(G, "jackknife", jk)
            self.jackknife_std = np.sqrt((len(jk) - 1) * Q.var(axis=0))
            comp["calibration"] = np.maximum(comp["calibration"], self.jackknife_std)
        comp["model_selection"] = model_spread(self.sel, t_eval, order)
        total = np.sqrt(sum(c**2 for c in comp.values()))
        return q, total, comp

    def _propagate(self, G, src, ds):
        """G @ (the quantity in each draw), one row per draw. A long track (the noise model's
        structured path) keeps the draws' quantities as one matrix and multiplies once."""
        if self.noise.dense:
            return np.array([G @ self.extract(d) for d in ds])
        cache = self.__dict__.setdefault("_draw_values", {})
        if src not in cache:
            cache[src] = np.column_stack([self.extract(d) for d in ds])
        return (G @ cache[src]).T

    def curve_doc(self, unit, scale=1.0, shift=0.0):
        return curve_doc(self.fit, unit, scale, shift, self.sel, self.noise_info)


def mixture(rows) -> tuple[float, float]:
    """Mean and std of a mixture of normals: rows (weight, mean, std), weights summing to 1; the std
    includes the spread between the means (the model average of Raftery 1995 / Hoeting et al. 1999)."""
    m = float(sum(w * x for w, x, _ in rows))
    return m, float(np.sqrt(sum(w * (s * s + (x - m) ** 2) for w, x, s in rows)))


def widened_to_mixture(ci, rows) -> tuple[list, float, float]:
    """A 95 % interval `ci` widened to cover the mixture of `rows` (mixture): (interval, mean, std)."""
    m, s = mixture(rows)
    return [min(ci[0], m - Z95 * s), max(ci[1], m + Z95 * s)], m, s


def lens_form_rows(m: Measured, t_eval, order, value, total, comp) -> list:
    """The quantity under each competing lens form of the calibration (calibration.json `lens_forms`,
    vidrecon.calibrate.solve.lens_forms): value_j = value + G (y_j - y), y_j the coordinate with the
    tracks back-projected through form j's camera and G the fitted model's linear influence (the
    propagation the calibration's Monte Carlo uses); std_j = the total with the calibration part
    replaced by form j's (its own covariance's Monte Carlo, t-expanded, scaled as the chosen form's
    is by its jackknife). Rows {"model", "weight", "delta_bic", "chosen", "value", "std"}; [] without
    lens forms."""
    geo = m.geo
    forms = (geo.calib.get("lens_forms") or {}).get("forms") or []
    if len(forms) < 2:
        return []
    t_eval = np.atleast_1d(np.asarray(t_eval, float))
    G = m.fit.influence(t_eval, order)
    n_ref = len(geo.calib.get("reference_points", []))
    cal0 = float(np.atleast_1d(comp.get("calibration", 0.0))[0])
    ds = geo.draws("calibration")
    mc0 = float(m._propagate(G, "calibration", ds).std(axis=0)[0]) * geo.calibration_t_factor if len(ds) > 1 else 0.0
    scale = cal0 / mc0 if mc0 > 0 else 1.0  # the chosen form's jackknife-to-covariance ratio (>= 1)
    nom = geo.nominal()

    def quantity(cam):
        return float((G @ m.extract({**nom, **{n: geo.world(n, cam=cam) for n in m.names}}))[0])

    q_0 = float((G @ m.y)[0])
    rows = []
    for f in forms:
        row = {"model": f["model"], "weight": float(f["weight"]), "delta_bic": float(f["delta_bic"]),
               "chosen": bool(f["chosen"])}
        if f["chosen"]:
            rows.append({**row, "value": float(value), "std": float(total)})
            continue
        cal_j = {"camera": f["camera"], "covariance": f["covariance"]}
        q_j = quantity(Camera.from_dict(f["camera"]))
        cams = calibration_samples(cal_j, geo.n_mc, geo.seed)
        dof = max(1, 2 * n_ref - len(f["covariance"]["names"]))
        tf = float(student_t_ppf(0.975, dof) / Z95)
        mc = float(np.std([quantity(c) for c in cams])) * tf if len(cams) > 1 else 0.0
        sd = float(np.sqrt(max(total**2 - cal0**2 + (mc * scale) ** 2, 0.0)))
        rows.append({**row, "value": float(value) + q_j - q_0, "std": sd})
    return rows


def lens_averaged(m: Measured, t_eval, order, value, total, comp, unit="mps"):
    """(95 % interval, lens-form doc or None) of a quantity whose calibration's lens form was chosen from
    the data: the interval of the chosen form, widened to the mixture over the competing forms
    (lens_form_rows, widened_to_mixture) when there are any."""
    ci = [float(value) - Z95 * float(total), float(value) + Z95 * float(total)]
    rows = lens_form_rows(m, t_eval, order, value, total, comp)
    if not rows:
        return ci, None
    wide, mean, sd = widened_to_mixture(ci, [(r["weight"], r["value"], r["std"]) for r in rows])
    doc = {"forms": [{"model": r["model"], "weight": r["weight"], "delta_bic": r["delta_bic"], "chosen": r["chosen"],
                      f"value_{unit}": r["value"], f"std_{unit}": r["std"]} for r in rows],
           f"mean_{unit}": mean, f"std_{unit}": sd, f"ci95_this_lens_{unit}": ci, f"ci95_{unit}": wide,
           "note": "the lens form was chosen from the data: the interval spans the mixture over the forms the data "
                   "do not clearly reject (calibration.json lens_forms, BIC weights)"}
    return wide, doc


def derivative_series(m: Measured, frames, t, order=1):
    t = np.asarray(t, float)
    if len(t) <= DENSE_MAX_SAMPLES:
        q, tot, comp = m.std_components(t, order)
    else:  # a long track: the influence matrix a block of rows at a time (memory linear in the samples)
        parts = [m.std_components(t[i:i + 256], order) for i in range(0, len(t), 256)]
        q, tot = np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])
    return {"frame": [int(f) for f in frames], "t_s": [float(x) for x in t], "value": q.tolist(),
            "ci95_lo": (q - Z95 * tot).tolist(), "ci95_hi": (q + Z95 * tot).tolist(), "std": tot.tolist()}


def uncertainty_doc(comp, total, note):
    d = {"std_mps": float(total)}
    for k, v in comp.items():
        d[f"{k}_std_mps"] = float(np.atleast_1d(v)[0])
    d["fit_std_mps"] = d["tracking_fit_std_mps"]  # name used before model selection existed
    d["note"] = note
    return d


UNC_NOTE = ("quadrature sum: tracking+fit (model influence G Sigma G^T, Sigma from repeated tracking or residuals with "
            "serial correlation, t-expanded, plus a slow tracking error track_bias_px), calibration (the larger of a "
            "Monte Carlo over the calibration covariance, t-expanded, and a leave-one-reference-point-out jackknife), "
            "pick (texture targets: the tracked point is off the intended one by the pick error), plane (declared "
            "plane position known to plane_sigma_m), model_selection (CV-weighted spread of the candidate models)")
