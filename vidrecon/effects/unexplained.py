"""`unexplained`: a structured residual that no effect explains, reported with its shape.

SIGNATURE  after the effects found, a residual series (static points' common motion, the vehicle
           reference's X and Z against their model, a CCTV track, a free body's flight) still has
           a shape: a trend (straight line), a step (two levels), or a periodic component
           (sinusoid). "common to all points": the static points' frame-by-frame mean.
PARAMS     the shape, the series it is in, its size (RMS of the shape component at the samples, in
           the level's unit) and its parameters (slope, step time and height, period and amplitude:
           sqrt 2 x the periodic component's RMS at the samples).
TEST       dBIC (vidrecon.effects) of the shape against a constant: k = 1 (trend), 2 (step: time and
           height), 3 (periodic: frequency, amplitude, phase), and the shape's RMS above the
           level's floor (unexplained_floor_px / unexplained_floor_mm): noise-sized structure is
           not reported. A series whose RMS exceeds unexplained_excess_ratio x its floor is reported
           even when no shape earns its place ("excess (<best shape>-like ...)", with its peak): a
           residual many times the floor never ends as "no effect found". Nothing is re-fitted and
           no degree is raised: the residual stays visible.
SPEED      a shape left in the series the speed is read from (the vehicle reference's X, a CCTV
           track) is a model error of that speed: the declared polynomial's dX/dt misses the
           shape's own rate at the speed's time, d shape/dt (`rate_at_speed_t_per_s`, in the
           series' unit per s; diagnose widens the speed's interval to span it).
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import minimize_scalar

from vidrecon.curves import fit_onset
from vidrecon.effects import Finding, earns, lag1, rms
from vidrecon.effects.ballistic import flights
from vidrecon.effects.frame_timing import along_track_m, poly_residual

NAME = "unexplained"


def shapes(t, r, threshold):
    """Best-supported shape of residual series r(t): list of (shape, dBIC, earns, component rms, params,
    component), `component` the fitted shape at the samples (r's unit). The sizes are the RMS of the
    component at the samples (a sinusoid near the Nyquist rate has huge, cancelling coefficients)."""
    t, r = np.asarray(t, float), np.asarray(r, float)
    n = len(r)
    if n < 10:
        return []
    r = r - r.mean()
    rss0 = float(r @ r)
    out = []
    tt = (t - t.mean()) / max(np.ptp(t), 1e-12)
    # trend
    A = np.column_stack([np.ones(n), tt])
    c = np.linalg.lstsq(A, r, rcond=None)[0]
    e = r - A @ c
    d, _, ok = earns(rss0, e @ e, n, 1, lag1(e), threshold)
    slope = float(c[1] / max(np.ptp(t), 1e-12))
    out.append(("trend", d, ok, rms(A @ c), {"slope_per_s": slope}, A @ c))
    # step
    best = None
    cs = np.cumsum(r)
    for k in range(3, n - 3):
        m1, m2 = cs[k - 1] / k, (cs[-1] - cs[k - 1]) / (n - k)
        rss1 = rss0 - k * m1**2 - (n - k) * m2**2
        if best is None or rss1 < best[0]:
            best = (rss1, k, m1, m2)
    if best is not None:
        rss1, k, m1, m2 = best
        e = r - np.where(np.arange(n) < k, m1, m2)
        d, _, ok = earns(rss0, e @ e, n, 2, lag1(e), threshold)
        out.append(
            (
                "step",
                d,
                ok,
                rms(np.where(np.arange(n) < k, m1, m2)),
                {"at_s": float(0.5 * (t[k - 1] + t[k])), "height": float(m2 - m1)},
                np.where(np.arange(n) < k, m1, m2),
            )
        )
    # periodic
    T = max(np.ptp(t), 1e-12)
    dt = float(np.median(np.diff(t))) if n > 1 else 1.0
    best = None

    def sinusoid(f):
        A = np.column_stack([np.ones(n), np.cos(2 * np.pi * f * t), np.sin(2 * np.pi * f * t)])
        c = np.linalg.lstsq(A, r, rcond=None)[0]
        e = r - A @ c
        return float(e @ e), f, c, e

    grid = np.linspace(1.5 / T, 0.5 / dt, 200)
    for f in grid:
        fit = sinusoid(f)
        if best is None or fit[0] < best[0]:
            best = fit
    if best is not None:  # the frequency refined between the grid's neighbours (the phase follows it)
        step = grid[1] - grid[0]
        ref = minimize_scalar(lambda f: sinusoid(f)[0], bounds=(max(grid[0], best[1] - step),
                              min(grid[-1], best[1] + step)), method="bounded", options={"xatol": 1e-4 * step})
        if ref.success and ref.fun < best[0]:
            best = sinusoid(float(ref.x))
        rss1, f, c, e = best
        d, _, ok = earns(rss0, rss1, n, 3, lag1(e), threshold)
        # the size is the sinusoid's RMS at the samples, not hypot(c1, c2) / sqrt 2: near the Nyquist
        # rate the cosine and sine columns are nearly collinear and their coefficients are huge and
        # cancel (clean seed 19: "amplitude" 5e12 mm for a component under 0.5 mm)
        comp = r - e - c[0]
        out.append(
            (
                "periodic",
                d,
                ok,
                rms(comp),
                {"period_s": float(1 / f), "amplitude": float(np.sqrt(2) * rms(comp))},
                comp,
            )
        )
    return out


def rate_at(t, comp, t0):
    """d comp / dt at the sample nearest t0: a central difference of the samples (one-sided at an end)."""
    t, comp = np.asarray(t, float), np.asarray(comp, float)
    k = int(np.argmin(np.abs(t - t0)))
    a, b = max(0, k - 1), min(len(t) - 1, k + 1)
    return float((comp[b] - comp[a]) / max(t[b] - t[a], 1e-12)) if b > a else 0.0


def _series(ctx, braking, flight_alt):
    """[(label, unit, t, residual, direction)]: direction is +-1 for a series the speed is read from
    (the sign of the motion along it: the speed's magnitude grows with +direction x the series), else 0."""
    out = []
    static = ctx.cache.get("static") or {}
    if len(static) >= 3:
        frames = np.unique(np.concatenate([d["frame"] for d in static.values()]))
        for ax in ("u", "v"):
            acc = {int(k): [] for k in frames}
            for d in static.values():
                for k, x in zip(d["frame"], d[ax] - d[ax].mean()):
                    acc[int(k)].append(x)
            ks = [k for k in acc if len(acc[k]) >= 3]
            if len(ks) >= 10:
                out.append(
                    (
                        f"static points, common {ax} (frame mean)",
                        "px",
                        ctx.clock.times(ks),
                        np.array([np.mean(acc[k]) for k in ks]),
                        0,
                    )
                )
    ref = ctx.vehicle_ref
    if ref is not None and len(ctx.tracks[ref]["t"]) >= 12:
        d = ctx.tracks[ref]
        W = ctx.world(ref)
        t = d["t"]
        tt = (t - t.mean()) / max(np.ptp(t), 1e-12)
        if ctx.case.vehicle:
            if braking:
                x = 1000 * fit_onset(t, W[:, 0], np.ones_like(t), "braking").residuals
            else:
                x = 1000 * (W[:, 0] - np.polyval(np.polyfit(tt, W[:, 0], int(ctx.motion_conf["degree_x"])), tt))
            out.append((f"vehicle {ref} X", "mm", t, x, 1 if W[-1, 0] >= W[0, 0] else -1))
            dz = min(int(ctx.motion_conf["degree_z"]), len(t) - 3)
            out.append((f"vehicle {ref} Z", "mm", t, 1000 * (W[:, 2] - np.polyval(np.polyfit(tt, W[:, 2], dz), tt)), 0))
        else:
            out.append(
                (
                    f"track {ref} along its direction",
                    "mm",
                    t,
                    poly_residual(t, 1000 * along_track_m(W), int(ctx.motion_conf["degree_x"])),
                    1,  # along_track_m points along the motion
                )
            )
    for n, ff in flights(ctx).items():
        if ff.ok:
            alt = (flight_alt or {}).get(n, "declared")
            r = ff.fits[alt].fun.reshape(-1, 2)
            out.append((f"free body {n} flight u ({alt})", "px", ff.t, r[:, 0], 0))
            out.append((f"free body {n} flight v ({alt})", "px", ff.t, r[:, 1], 0))
    return out


def detect(ctx, conf, braking=False, flight_alt=None, speed_t_s=None):
    """One Finding per series whose residual keeps a shape (claimed) -- usually none. `speed_t_s`: the
    time the speed is read at; a shape in the speed's own series gets its rate there (SPEED)."""
    found = []
    thr = conf["unexplained_bic_threshold"]
    for label, unit, t, r, *rest in _series(ctx, braking, flight_alt):
        direction = rest[0] if rest else 0
        floor = conf["unexplained_floor_px"] if unit == "px" else conf["unexplained_floor_mm"]
        sh = shapes(t, r, thr)
        cands = [s for s in sh if s[2] and s[3] > floor]
        size_all = rms(np.asarray(r, float) - np.mean(r)) if len(r) else 0.0
        if not cands and sh and size_all > conf["unexplained_excess_ratio"] * floor:
            # many times the floor, yet no trend, step or periodic shape earns its place: never "no
            # effect found" -- reported with the shape that fits it best and where it is largest
            shape, d, _, _, p, comp = max(sh, key=lambda s: s[1])
            rr = np.abs(np.asarray(r, float) - np.mean(r))
            k = int(np.argmax(rr))
            p = dict(p, best_shape_delta_bic=float(d), peak_at_s=float(np.asarray(t, float)[k]),
                     peak=float(rr[k]), excess_over_floor=float(size_all / floor))
            cands = [(f"excess ({shape}-like, no shape earns its place)", d, True, size_all, p, comp)]
        if not cands:
            continue
        shape, d, _, size, p, comp = max(cands, key=lambda s: s[1])
        speed = {}
        if direction and speed_t_s is not None and unit == "mm":
            v = rate_at(t, comp, float(speed_t_s))
            p = dict(p, rate_at_speed_t_per_s=v, speed_t_s=float(speed_t_s))
            speed = {"speed_model_error_mps": direction * v / 1000.0}
        found.append(
            Finding(
                NAME,
                "unexplained",
                {
                    "shape": shape,
                    "series": label,
                    "size_rms": size,
                    "unit": unit,
                    "shape_params": p,
                    "common_to_all_points": label.startswith("static points"),
                    "level": "image" if unit == "px" else "motion",
                    **speed,
                },
                {
                    "signature": f"{shape} left in the residual of {label}",
                    "test": {
                        "criterion": "dBIC of the shape vs a constant, size above the floor",
                        "delta_bic": d,
                        "threshold": thr,
                        "floor": floor,
                        "passed": True,
                    },
                    "residual_rms": rms(r),
                },
                claimed=True,
            )
        )
    return found
