"""Free-flight fits of a free body in pixels: the declared model and the three effects that bend
a known motion law (shared by out_of_plane, rolling_shutter and frame_timing).

A tracked point with body "free" flies, after its release, as
    P(tau) = P0 + V tau + g_vec tau^2 / 2,     g_vec = (0, 0, -g)  (world m, s)
and is seen at pixel project(P). Declared: P0 and V lie in the point's declared plane (4 in-plane
parameters), tau = t - t_release with the nominal frame times, global shutter. Alternatives:
  depth     P0 and V get a component along the plane normal (+2: offset_m, velocity_mps)
  time      tau = c (t - t_release): the frame times are off by a factor (+1: c = fps_used / fps_true)
  rolling   each row is exposed later: tau = t + r v - t_release (+1: r s/row, v the pixel row)
The release time comes from a free-flight onset fit of the declared world Z (vidrecon.curves).
Every fit weighs a sample by the tracker's spread over its repeats (FreeFlight._weights; ~1 where
the repeats agree); the alternatives are ranked by a BIC on one sample count (`n_eff_compare`).
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import least_squares

from vidrecon.curves import Z95, fit_onset
from vidrecon.effects import earns, lag1, lsq_covariance, n_effective, param, rms, structured_residual, white_floor

ALTERNATIVES = {"depth": ("offset_m", "velocity_mps"), "time": ("time_factor",), "rolling": ("s_per_row",)}


def plane_basis(plane):
    n = np.asarray(plane[:3], float)
    s = np.linalg.norm(n)
    n, d = n / s, float(plane[3]) / s
    ref = np.array([1.0, 0, 0]) if abs(n[0]) < 0.9 else np.array([0, 0, 1.0])
    e1 = ref - (ref @ n) * n
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    return n * d, e1, e2, n


class FreeFlight:
    """Declared and alternative flight models of one free body (fits run on construction)."""

    def __init__(self, name, track, plane, cam, g, dt_frame, height_px, conf):
        self.name, self.cam, self.g = name, cam, float(g)
        t_all = np.asarray(track["t"], float)
        uv_all = np.column_stack([track["u"], track["v"]])
        W = cam.backproject_to_plane(uv_all, plane)
        self.ok = False
        if len(t_all) < 12:
            self.status = f"tracked in {len(t_all)} frames: too few for a flight fit"
            return
        try:
            on = fit_onset(t_all, W[:, 2], np.ones(len(t_all)), "free_flight", g=None)
        except Exception as e:  # noqa: BLE001 -- any failure means: no flight model
            self.status = f"no flight onset: {e}"
            return
        ton = on.params["onset_s"]
        ton = float(t_all[0]) if ton is None else float(ton)
        keep = t_all > ton + 1.5 * dt_frame
        if keep.sum() < 12:
            self.status = f"{int(keep.sum())} samples after the release at {ton:.4f} s: too few"
            return
        self.t_release = ton
        self.t, self.uv = t_all[keep], uv_all[keep]
        # the tracker's own spread over its repeated runs (u_std, v_std; nan or absent: one run)
        sd = np.column_stack([np.asarray(track.get(k, np.zeros(len(t_all))), float)[keep] for k in ("u_std", "v_std")])
        self.sd = np.nan_to_num(sd, nan=0.0)
        self.w = np.ones_like(self.uv)
        self.frames = np.asarray(track["frame"])[keep]
        self.p0, self.e1, self.e2, self.n = plane_basis(plane)
        self.gv = np.array([0, 0, -self.g])
        self.dt_frame, self.height = float(dt_frame), int(height_px)
        self.conf = conf
        self.ok = True
        self.status = "fitted"
        self._fit_all(W[keep])

    # model ------------------------------------------------------------------------------
    def _world(self, x, alt, v_row):
        a, b, c, d = x[:4]
        off = vel = 0.0
        cf, r = 1.0, 0.0
        if alt == "depth":
            off, vel = x[4], x[5]
        elif alt == "time":
            cf = x[4]
        elif alt == "rolling":
            r = x[4]
        tau = cf * (self.t + r * v_row - self.t_release)
        P0 = self.p0 + a * self.e1 + b * self.e2 + off * self.n
        V = c * self.e1 + d * self.e2 + vel * self.n
        return P0 + tau[:, None] * V + 0.5 * tau[:, None] ** 2 * self.gv

    def _res(self, x, alt):
        return ((self.cam.project(self._world(x, alt, self.uv[:, 1])) - self.uv) * self.w).ravel()

    def _weights(self, r):
        """Per-sample weights s0 / sqrt(sd^2 + s0^2) per axis (as motion's `with_unrepeated_noise`):
        sd the tracker's spread over its repeats, s0^2 the white-noise floor of the unweighted
        declared residual r (first differences) in excess of the mean repeat variance (at least a
        quarter of the floor's). A sample whose repeats agree weighs ~1 (the residual stays in px);
        one the tracker is unsure of (a partly occluded ball: repeats 0.1-0.3 px apart) weighs less."""
        r = r.reshape(-1, 2)
        w = np.ones_like(self.uv)
        for j in range(2):
            fl2 = white_floor(r[:, j]) ** 2
            s0_2 = max(fl2 - float(np.mean(self.sd[:, j] ** 2)), 0.25 * fl2)
            if s0_2 > 0:
                w[:, j] = np.sqrt(s0_2 / (self.sd[:, j] ** 2 + s0_2))
        return w

    def _fit_all(self, Wk):
        tau = self.t - self.t_release
        # initial in-plane parameters from the world positions on the declared plane
        rel = Wk - self.p0 - 0.5 * tau[:, None] ** 2 * self.gv
        A = np.column_stack([np.ones_like(tau), tau])
        ca = np.linalg.lstsq(A, rel @ self.e1, rcond=None)[0]
        cb = np.linalg.lstsq(A, rel @ self.e2, rcond=None)[0]
        x0 = np.array([ca[0], cb[0], ca[1], cb[1]])
        depth = float(np.median(self.cam.depth(Wk)))
        r_max = 1.5 * self.dt_frame / max(self.height, 1)
        # apparent gravity on the declared plane -> initial time factor
        q = np.polyfit(tau, Wk[:, 2], 2)
        c0 = float(np.sqrt(np.clip(-2 * q[0] / self.g, 1e-4, 1e4)))
        self.fits = {}
        decl = least_squares(self._res, x0, args=("declared",), method="lm", x_scale="jac")
        self.w = self._weights(decl.fun)
        if np.any(self.w < 1):  # the fits weigh each sample by the tracker's own uncertainty
            decl = least_squares(self._res, decl.x, args=("declared",), method="lm", x_scale="jac")
        self.fits["declared"] = decl
        xd = decl.x
        starts = {
            "depth": (np.r_[xd, 0.0, 0.0], ([-np.inf] * 4 + [-0.5 * depth, -50.0], [np.inf] * 4 + [0.5 * depth, 50.0])),
            "time": (np.r_[x0[:2], x0[2:] / c0, c0], ([-np.inf] * 4 + [1e-3], [np.inf] * 4 + [1e3])),
            "rolling": (np.r_[xd, 0.0], ([-np.inf] * 4 + [-r_max], [np.inf] * 4 + [r_max])),
        }
        for alt, (xs, bounds) in starts.items():
            xs = np.clip(xs, np.array(bounds[0]) + 1e-12, np.array(bounds[1]) - 1e-12)
            self.fits[alt] = least_squares(self._res, xs, args=(alt,), bounds=bounds, x_scale="jac", method="trf")

    # summary ----------------------------------------------------------------------------
    def rho(self, alt):
        r = self.fits[alt].fun.reshape(-1, 2)
        return 0.5 * (lag1(r[:, 0]) + lag1(r[:, 1]))

    def compare(self, threshold):
        """Declared vs each alternative: rss, dBIC, passes, fitted parameters with intervals. Each
        alternative's dBIC against the declared flight (whether it earns its place) uses the sample
        count of its own residual's serial correlation; the `bic` the alternatives are compared by
        uses one count for all (`n_eff_compare`: the best-fitting alternative's, its residual the
        closest to the noise): BICs with different sample counts are not comparable (a model whose
        residual keeps a little structure would gain n_eff ln(RSS/n) for it)."""
        d = self.fits["declared"]
        rss0 = float(d.fun @ d.fun)
        n = d.fun.size
        out = {"declared": {"rms_px": rms(d.fun), "rss_px2": rss0, "parameters": 4}}
        best = min(ALTERNATIVES, key=lambda a: float(self.fits[a].fun @ self.fits[a].fun))
        ne_c = n_effective(n, self.rho(best))
        for alt, names in ALTERNATIVES.items():
            f = self.fits[alt]
            rss1 = float(f.fun @ f.fun)
            rho = self.rho(alt)
            dbic, ne, ok = earns(rss0, rss1, n, len(names), rho, threshold)
            C = lsq_covariance(f.jac, f.fun, rho)
            ps = {nm: (float(f.x[4 + i]), float(np.sqrt(max(C[4 + i, 4 + i], 0)))) for i, nm in enumerate(names)}
            out[alt] = {
                "cov_own": C[4:, 4:].tolist(),  # covariance of the alternative's own parameters (weigh's Occam)
                "rms_px": rms(f.fun),
                "rss_px2": rss1,
                "parameters": 4 + len(names),
                "delta_bic": dbic,
                "n_eff": ne,
                "earns": ok,
                "fitted": ps,
                "bic": ne_c * np.log(max(rss1, 1e-300) / n) + (4 + len(names)) * np.log(ne_c),
                "n_eff_compare": ne_c,
            }
        return out

    def residual_mm(self, alt):
        """RMS of the fit residual converted to mm at the body's depth (px x mm/px)."""
        f = self.fits[alt]
        W = self._world(f.x, alt, self.uv[:, 1])
        mm_per_px = 1000.0 * float(np.median(self.cam.depth(W))) / self.cam.fx
        return rms(f.fun) * mm_per_px


def flights(ctx):
    """FreeFlight of every tracked free body (cached on the context)."""
    if "flights" in ctx.cache:
        return ctx.cache["flights"]
    out = {}
    for tp in ctx.case.track:
        if tp.body != "free" or tp.name not in ctx.tracks:
            continue
        out[tp.name] = FreeFlight(
            tp.name, ctx.tracks[tp.name], tp.plane, ctx.cam, ctx.conf["g_mps2"], ctx.dt_frame, ctx.size[1], ctx.conf
        )
    ctx.cache["flights"] = out
    return out


# the effect each free-flight alternative stands for
EFFECT_OF = {"depth": "out_of_plane", "time": "frame_timing", "rolling": "rolling_shutter"}


def weigh(ctx, cmp_) -> None:
    """Add to each alternative of `cmp_` the rest of the evidence the case holds, in BIC units
    (-2 ln of a prior odds), and whether it may be named at all:
      depth    a nominal focal length (calibration notes focal_nominal: a scale-only method with no
               known intrinsics) leaves the depth unidentifiable: not admissible; otherwise its
               offset and normal velocity pay (offset / offset_prior_m)^2 + (velocity / velocity_prior_mps)^2
               ([out_of_plane]: an offset of 0.7 m from a declared plane is implausible);
      rolling  a read-out time (|r| x rows) longer than max_readout_frames frame periods is
               impossible ([rolling_shutter]): not admissible when even the low end of its 95 %
               interval is longer;
      time     the container's timestamps: a container rate that differs from the declared one and
               lies inside the fitted rate's interval (within 3 sigma) earns container_agrees_bic
               ([frame_timing]).
    The alternatives' own parameters are scored by their Occam factor under these priors (Laplace's
    approximation of the marginal likelihood), not by BIC's k ln n_eff (a unit-information prior):
    occam_bic = ln(det S / det Sigma), S the prior's covariance (a uniform prior of width w: w^2 / 2 pi
    per parameter), Sigma the fit's covariance of the parameters (`cov_own`), at least 0:
      depth    Gaussian priors of sigma offset_prior_m, velocity_prior_mps;
      rolling  uniform over read-outs up to max_readout_frames frame periods, either direction;
      time     log-uniform time factor between 1 / time_factor_prior_max and time_factor_prior_max.
    The shared in-plane parameters keep BIC's ln n_eff each (the same four in every alternative).
    score = bic - k ln n_eff + occam_bic + prior_bic; the weights are exp(-score / 2) over the
    admissible alternatives that earn their place (`weight_data`: exp(-bic / 2), the data alone)."""
    conf = ctx.conf
    notes = cmp_.setdefault("evidence_notes", [])
    cal_notes = ctx.calib.get("notes") or {}
    fps_used, container = float(ctx.fps_used), ctx.clock.container_fps
    for alt in ALTERNATIVES:
        r = cmp_[alt]
        r.update(prior_bic=0.0, admissible=True, why=[])
        if alt == "depth":
            (o, _), (v, _) = r["fitted"]["offset_m"], r["fitted"]["velocity_mps"]
            c = conf["out_of_plane"]
            r["prior_bic"] = float((o / c["offset_prior_m"]) ** 2 + (v / c["velocity_prior_mps"]) ** 2)
            r["why"].append(f"offset {o:+.3f} m, normal velocity {v:+.3f} m/s: prior "
                            f"{r['prior_bic']:.1f} (sigma {c['offset_prior_m']} m, {c['velocity_prior_mps']} m/s)")
            if cal_notes.get("focal_nominal"):
                r["admissible"] = False
                r["why"].append("the focal length is nominal (not calibrated): the depth of a point off its "
                                "plane is unidentifiable, so out_of_plane cannot be told from a wrong perspective")
        elif alt == "rolling":
            rs, srs = r["fitted"]["s_per_row"]
            per_frame = ctx.size[1] / max(ctx.dt_frame, 1e-12)
            frames, lo = abs(rs) * per_frame, max(0.0, abs(rs) - Z95 * srs) * per_frame
            if lo > conf["rolling_shutter"]["max_readout_frames"]:
                r["admissible"] = False
                r["why"].append(f"a read-out of {frames:.2f} frame periods (95 % interval from {lo:.2f}) is longer "
                                f"than the frame (limit {conf['rolling_shutter']['max_readout_frames']})")
            elif frames > conf["rolling_shutter"]["max_readout_frames"]:
                r["why"].append(f"a read-out of {frames:.2f} frame periods, but its 95 % interval reaches {lo:.2f} "
                                f"(limit {conf['rolling_shutter']['max_readout_frames']}): admissible")
        elif alt == "time":
            c, sc = r["fitted"]["time_factor"]
            fps, sf = fps_used / c, fps_used * sc / c**2
            if container and abs(container - fps_used) > 0.005 * fps_used:
                agrees = abs(fps - container) <= 3 * max(sf, 1e-9) + 0.005 * container
                if agrees:
                    r["prior_bic"] = -float(conf["frame_timing"]["container_agrees_bic"])
                    r["container_agrees_fps"] = float(container)
                r["why"].append(f"the container's timestamps say {container:.4g} fps, the case declares "
                                f"{fps_used:.4g}; the fitted rate {fps:.4g} +/- {sf:.2g} "
                                + ("agrees with the container" if agrees else "agrees with neither"))
        r["occam_bic"] = occam_bic(ctx, alt, r)
        # BIC's own-parameter charge k ln n_eff, replaced by the Occam factor (both 0 without a sample count)
        k_ln_n = len(ALTERNATIVES[alt]) * np.log(r["n_eff_compare"]) if "n_eff_compare" in r else 0.0
        r["score"] = float(r["bic"] - k_ln_n + r["occam_bic"] + r["prior_bic"])
        notes += [f"{EFFECT_OF[alt]}: {w}" for w in r["why"]]
    ok = [a for a in ALTERNATIVES if cmp_[a]["earns"] and cmp_[a]["admissible"]]
    if ok:
        for key, by in (("weight", "score"), ("weight_data", "bic")):  # the data alone: BIC weights
            s0 = min(cmp_[a][by] for a in ok)
            w = {a: np.exp(-0.5 * (cmp_[a][by] - s0)) for a in ok}
            tot = sum(w.values())
            for a in ALTERNATIVES:
                cmp_[a][key] = float(w.get(a, 0.0) / tot)


def occam_bic(ctx, alt, r) -> float:
    """-2 ln of the Occam factor of alternative `alt`'s own parameters (Laplace): ln(det S / det Sigma),
    S the declared prior's covariance (uniform of width w: w^2 / (2 pi)), Sigma the fit's (`cov_own`;
    the time factor's in ln c). At least 0 (a posterior no narrower than its prior costs nothing);
    an unusable covariance falls back to BIC's k ln n_eff."""
    conf = ctx.conf
    k = len(ALTERNATIVES[alt])
    C = np.asarray(r.get("cov_own", []), float)
    if C.size != k * k or "n_eff_compare" not in r:  # no fit covariance: BIC's k ln n_eff (or nothing)
        return float(k * np.log(r["n_eff_compare"])) if "n_eff_compare" in r else 0.0
    C = C.reshape(k, k)
    if alt == "depth":
        S = np.diag([conf["out_of_plane"]["offset_prior_m"] ** 2, conf["out_of_plane"]["velocity_prior_mps"] ** 2])
    elif alt == "rolling":
        r_max = conf["rolling_shutter"]["max_readout_frames"] / (max(ctx.size[1], 1) / max(ctx.dt_frame, 1e-12))
        S = np.array([[(2 * r_max) ** 2 / (2 * np.pi)]])
    else:
        c = r["fitted"]["time_factor"][0]
        C = C / max(c, 1e-12) ** 2  # in ln c
        S = np.array([[(2 * np.log(conf["frame_timing"]["time_factor_prior_max"])) ** 2 / (2 * np.pi)]])
    det = float(np.linalg.det(C)) if C.size and np.all(np.isfinite(C)) else 0.0
    if det <= 0:
        return float(k * np.log(r["n_eff_compare"]))
    return float(max(np.log(np.linalg.det(S) / det), 0.0))


def best_alternative(ctx, threshold):
    """{body: (comparison, best alternative name or None)}: the admissible alternative with the
    lowest score (BIC + the case's other evidence, `weigh`) among those that earn their place."""
    res = {}
    for n, ff in flights(ctx).items():
        if not ff.ok:
            res[n] = ({"status": ff.status}, None)
            continue
        cmp_ = ff.compare(threshold)
        weigh(ctx, cmp_)
        ok = [a for a in ALTERNATIVES if cmp_[a]["earns"] and cmp_[a]["admissible"]]
        best = min(ok, key=lambda a: cmp_[a]["score"]) if ok else None
        res[n] = (cmp_, best)
    return res


def runner_up(cmp_, best, margin=6.0):
    """The next-best admissible earning alternative and its score margin over the best ({} when
    none), and the best's BIC margin over the other admissible earning ones (`bic_margin_data`: the
    data alone, the priors aside): either below `margin` ("strong" evidence: 6) means the effects are
    hard to tell apart on this body: the finding is `ambiguous`."""
    others = [a for a in ALTERNATIVES
              if a in cmp_ and cmp_[a]["earns"] and cmp_[a].get("admissible", True) and a != best]
    if best is None or not others:
        return {}
    ok = sorted((cmp_[a]["score"], a) for a in others)
    m = float(ok[0][0] - cmp_[best]["score"])
    # the data alone (BIC: the same sample count, k ln n_eff for every parameter, no prior) may not
    # separate them even when the priors' Occam factors do: then it stays ambiguous
    m_data = float(min(cmp_[a]["bic"] for a in others) - cmp_[best]["bic"])
    return {"runner_up": ok[0][1], "runner_up_effect": EFFECT_OF[ok[0][1]], "bic_margin": m,
            "bic_margin_data": m_data, "data_ambiguous": bool(m_data < margin),
            "ambiguous": bool(min(m, m_data) < margin)}


def alternatives_table(cmp_, fps_used, data_ambiguous=False) -> list:
    """The competing explanations of one body for diagnosis.json: effect, BIC, prior, score,
    weight, admissible (and why), and the frame rate each implies (the declared one unless it is
    the time alternative): what the speed scales with. `weight_average` is what an ambiguous
    finding's intervals are averaged with: the data's own (BIC) weights when the data alone do not
    separate the alternatives (`data_ambiguous`), else the score's, so the widened interval does
    not rest on the priors' widths."""
    out = []
    for a in ALTERNATIVES:
        r = cmp_[a]
        fps = fps_used / r["fitted"]["time_factor"][0] if a == "time" else fps_used
        out.append({"effect": EFFECT_OF[a], "alternative": a, "bic": r["bic"], "delta_bic": r["delta_bic"],
                    "prior_bic": r.get("prior_bic", 0.0), "occam_bic": r.get("occam_bic"),
                    "score": r.get("score", r["bic"]),
                    "weight": r.get("weight", 0.0), "weight_data": r.get("weight_data", 0.0),
                    "weight_average": r.get("weight_data" if data_ambiguous else "weight", 0.0),
                    "earns": r["earns"], "admissible": r.get("admissible", True),
                    "why": r.get("why", []), "fps_implied": float(fps),
                    "params": {k: {"value": v[0], "std": v[1]} for k, v in r["fitted"].items()}})
    return out


def averaged(table, name, value, std, declared=0.0):
    """Model average of parameter `name` over the alternatives of `table` (`weight_average`): the ones
    without it hold it at its declared value (std 0). Returns (mean, std including the spread
    between the alternatives)."""
    m = v = 0.0
    rows = []
    for r in table:
        p = r["params"].get(name)
        x, s = (p["value"], p["std"]) if p is not None else (declared, 0.0)
        if r["alternative"] == "time" and name == "fps":
            x, s = r["fps_implied"], std
        rows.append((r.get("weight_average", r["weight"]), x, s))
    for w, x, _ in rows:
        m += w * x
    for w, x, s in rows:
        v += w * (s * s + (x - m) ** 2)
    return float(m), float(np.sqrt(v))


def alternative_evidence(signature, criterion, name, cmp_, best, alternative, threshold, claimed, ff):
    """The evidence block of a free-flight alternative (`alternative`: "time", "rolling", "depth"):
    its test against the other alternatives and the body's residual (px and mm) before and after."""
    ru = runner_up(cmp_, best)
    return {
        "signature": signature,
        "test": {
            "criterion": criterion,
            "alternatives": {a: {k: v for k, v in r.items() if k != "fitted"} for a, r in cmp_.items()
                             if a != "evidence_notes"},
            "threshold": threshold,
            "best": best,
            "passed": bool(claimed),
            "other_evidence": cmp_.get("evidence_notes", []),
            "alternatives_table": alternatives_table(cmp_, 1.0 / ff.dt_frame, ru.get("data_ambiguous", False)),
            **ru,
        },
        "residual_before": {
            f"{name}_rms_px": cmp_["declared"]["rms_px"],
            f"{name}_rms_mm": ff.residual_mm("declared"),
        },
        "residual_after": {
            f"{name}_rms_px": cmp_[alternative]["rms_px"],
            f"{name}_rms_mm": ff.residual_mm(alternative),
        },
        # the px residual with the white-noise floor removed (the body's tracking noise)
        "residual_structured": {f"{name}_rms_px": structured_residual(ff.fits["declared"].fun.reshape(-1, 2),
                                                                      ff.fits[alternative].fun.reshape(-1, 2))},
        "level_unit": "px",
    }


def widen(finding) -> None:
    """An ambiguous finding (its test's `ambiguous`): each of its fitted parameters gets the model
    average over the competing alternatives (`weight_average`; an alternative without the parameter
    holds it at its declared value) and its 95 % interval is widened to cover that average's
    (spread between the alternatives included). The narrow fit is kept as `ci95_this_model`."""
    test = finding.evidence.get("test", {})
    table = test.get("alternatives_table")
    if not table or not test.get("ambiguous"):
        return
    fps_used = next(r["fps_implied"] for r in table if r["alternative"] != "time")
    declared = {"time_factor": 1.0, "fps_true": fps_used}
    for k, p in finding.params.items():
        if not (isinstance(p, dict) and "ci95" in p and "value" in p):
            continue
        name = "fps" if k == "fps_true" else k
        if k != "fps_true" and not any(k in r["params"] for r in table):
            continue
        m, sd = averaged(table, name, p["value"], p.get("std", 0.0), declared.get(k, 0.0))
        lo, hi = p["ci95"]
        p["ci95_this_model"] = [lo, hi]
        p["ci95"] = [min(lo, m - 1.96 * sd), max(hi, m + 1.96 * sd)]
        p["model_averaged"] = {"mean": m, "std": sd,
                               "over": [r["effect"] for r in table if r.get("weight_average", r["weight"]) > 0]}


def speed_factors(findings) -> list:
    """(weight, fps implied, is the one named) of the alternatives of every ambiguous free-flight finding: the speed
    under each scales with its frame rate (the declared rate for depth and rolling shutter)."""
    out = []
    for f in findings:
        test = f.evidence.get("test", {})
        if test.get("ambiguous") and test.get("alternatives_table"):
            out += [(w, r["fps_implied"], r["alternative"] == test.get("best"))
                    for r in test["alternatives_table"] if (w := r.get("weight_average", r["weight"])) > 0]
    return out


__all__ = ["EFFECT_OF", "FreeFlight", "alternative_evidence", "alternatives_table", "averaged", "best_alternative",
           "flights", "n_effective", "param", "runner_up", "speed_factors", "weigh", "widen"]
