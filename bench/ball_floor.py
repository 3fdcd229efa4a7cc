"""What the free ball's residual floor is made of on a test-bed variant (issue 22): the after
residual of the true free-flight alternative, split into the part common to every seed and the
part each seed has of its own, and the centre model's error on noise-free renders of the same ball.

The test bed's seeds of one variant share the scene and the ball's trajectory; they differ in the
sensor noise (and the clock's jitter, when the variant has one). A residual common to every seed
is therefore deterministic: the renderer's image of the ball (4x multisampled edges, rolling-shutter
bands) and the centre model's reading of it, not tracking noise. Repeated tracker runs cannot show
it (they read the same pixels), and no weighting of the samples removes it.

    python bench/ball_floor.py --out /tmp/bench_h22d                       # after bench/diagnose.py --out
    python bench/ball_floor.py --out /tmp/bench_h22d --ideal                # + noise-free renders (seconds)
    python bench/ball_floor.py --out /tmp/bench_h22e --truth --extend 59 70 90   # alternatives on the true px
    python bench/ball_floor.py --out /tmp/bench_h22e --recentre radial:6 disc   # other centre models

Rows: per seed the after residual's RMS and white floor (px, weighted as the fits weigh them); then
over the frames every seed has: RMS of the seed mean (common), of the deviations from it (own).
--ideal: radial-symmetry centre (the tracker's circle model, its template radius) on the ball's
rows rendered without noise or codec, against truth.json's px, with the read-out bands and with
one exposure time for all rows; and the shaded-disc fit (`disc_centre`) on the same renders.
--truth: the free-flight alternatives fitted to truth.json's px of the ball (no render, codec or
centre error) at the frames the first seed tracks: how closely the other alternatives can mimic the
true effect on this trajectory, and the margin that leaves at the measured floor.
--extend LAST ...: the same on the generator's true px up to frame LAST, past the clip's end (the
image border ignored): what a longer flight (the apex in view) would show.
--recentre MODEL ...: every seed's tracked ball re-centred on its own video frames by another
centre model (radial:N = the tracker's radial symmetry with an N px window; disc = `disc_centre`;
disc:flat = the same without the shading plane),
the flight comparison re-run (weighted by the tracker's repeat spread, as diagnose weighs them): per
seed the named alternative, its margin, the structured ratio and the white floor.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares
from scipy.special import erf

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

ALT_OF = {"rolling_shutter": "rolling", "out_of_plane": "depth", "frame_timing": "time"}


def after_residuals(root: Path, variant: str, body: str, alt: str) -> dict:
    """{seed: {frame: (2,) after residual in px, unweighted}} and per seed (rms, floor) weighted."""
    from vidrecon.case import load_case
    from vidrecon.config import stage_config
    from vidrecon.effects import ballistic, rms, white_floor
    from vidrecon.effects.context import Context

    res, rows = {}, {}
    for d in sorted((root / variant).glob("seed*"), key=lambda p: int(p.name[4:])):
        if not (d / "out" / "tracks.csv").exists():
            continue
        case = d / "case.json"
        ctx = Context(stage_config("diagnose", load_case(case).config), case, d / "out")
        ff = ballistic.flights(ctx).get(body)
        if ff is None or not ff.ok:
            continue
        r = ff.fits[alt].fun.reshape(-1, 2)
        s = int(d.name[4:])
        res[s] = dict(zip(ff.frames.tolist(), r / ff.w))
        rows[s] = (rms(r), white_floor(r))
    return res, rows


def disc_centre(img, p, radius_px: float, half: int | None = None, shading: bool = True):
    """Centre (u, v) px of a small dark or bright disc near p by least squares on the pixels of a
    (2 half + 1)^2 window: I = b + C (a0 + a1 dx + a2 dy - b), C the pixel's share inside the circle
    (cx, cy, r) as a blurred edge, Phi((r - d) / s) (s: pixel area and optics, fitted), times a linear
    shading plane, so lighting tilts the plane and the centre comes from the silhouette (shading
    False: a flat disc, a1 = a2 = 0)."""
    img = np.asarray(img, float)
    half = half or int(np.ceil(radius_px + 4))
    x0, y0 = int(round(p[0])) - half, int(round(p[1])) - half
    P = img[y0:y0 + 2 * half + 1, x0:x0 + 2 * half + 1]
    g = np.arange(2 * half + 1, dtype=float)
    X, Y = (a.ravel() for a in np.meshgrid(g + x0, g + y0))
    Z = P.ravel()
    inside = np.hypot(X - p[0], Y - p[1]) < radius_px

    def model(q):
        cx, cy, r, s, b, a0 = q[:6]
        a1, a2 = q[6:] if shading else (0.0, 0.0)
        dx, dy = X - cx, Y - cy
        c = 0.5 * (1 + erf((r - np.hypot(dx, dy)) / (np.sqrt(2) * abs(s))))
        return b + c * (a0 + a1 * dx + a2 * dy - b)

    q0 = [p[0], p[1], radius_px, 0.4, np.median(Z[~inside]), np.median(Z[inside])] + ([0.0, 0.0] if shading else [])
    return least_squares(lambda q: model(q) - Z, q0, method="lm").x[:2]


def ideal_errors(variant: str, truth: dict, body: str, frames, radius_px: float) -> dict:
    """Centre-model error (px) vs truth on noise-free renders of the rows round the body: with the
    variant's read-out bands ('banded') and with all rows at the body's exposure time ('one_time')."""
    from samples.testbed.generate import BAND_ROWS, H, W, Imager, Motion, layout_for
    from samples.testbed.variants import VARIANTS
    from vidrecon.subpixel import radial_center

    v = VARIANTS[variant]
    lay = layout_for(v)
    mo = Motion(v, lay)
    im = Imager(v, lay, mo)
    px, te, ts = np.array(truth["points"][body]["px"]), truth["points"][body]["t_exposure_s"], truth["t_s"]
    half = int(2 * radius_px) + 6
    out = {"banded": [], "one_time": [], "banded_disc": [], "one_time_disc": []}
    r_ball = None
    try:
        for k in frames:
            row = int(px[k][1])
            lo, hi = max(0, row - half), min(H, row + half)
            img = np.zeros((H, W), np.float32)
            for r0 in range(lo // BAND_ROWS * BAND_ROWS, hi, BAND_ROWS):
                r1 = min(r0 + BAND_ROWS, H)
                img[r0:r1] = im.scene.render(mo.state(float(im.row_time(ts[k], r0))), r0, r1)
            q, _ = radial_center(img, px[k], radius_px, 0.0, max_shift=3.0)
            out["banded"].append(q - px[k] if q is not None else [np.nan, np.nan])
            r_ball = r_ball or _disc_radius(img, px[k])
            out["banded_disc"].append(disc_centre(img, px[k] + 0.25, r_ball) - px[k])
            p, _ = im.project(te[k], mo.point(body, te[k]))
            img = np.zeros((H, W), np.float32)
            img[lo:hi] = im.scene.render(mo.state(float(te[k])), lo, hi)
            q, _ = radial_center(img, p, radius_px, 0.0, max_shift=3.0)
            out["one_time"].append(q - p if q is not None else [np.nan, np.nan])
            out["one_time_disc"].append(disc_centre(img, p + 0.25, r_ball) - p)
    finally:
        im.scene.close()
    return {k: np.array(e, float) for k, e in out.items()}


def _disc_radius(img, p) -> float:
    """Radius (px) of the disc at p from its area: pixels darker (or brighter) than halfway between the
    centre's grey and the surround's (the window's median), counted with their share."""
    x0, y0 = int(round(p[0])), int(round(p[1]))
    P = np.asarray(img[y0 - 12:y0 + 13, x0 - 12:x0 + 13], float)
    b, a = np.median(P), P[12, 12]
    return float(np.sqrt(np.clip((P - b) / (a - b), 0, 1).sum() / np.pi))


def _contexts(root: Path, variant: str):
    from vidrecon.case import load_case
    from vidrecon.config import stage_config
    from vidrecon.effects.context import Context

    for d in sorted((root / variant).glob("seed*"), key=lambda p: int(p.name[4:])):
        if (d / "out" / "tracks.csv").exists():
            yield int(d.name[4:]), d, Context(stage_config("diagnose", load_case(d / "case.json").config),
                                              d / "case.json", d / "out")


def _flight(ctx, body, track):
    from vidrecon.effects import ballistic

    return ballistic.FreeFlight(body, track, ctx.case.track_point(body).plane, ctx.cam, ctx.conf["g_mps2"],
                                ctx.dt_frame, ctx.size[1], ctx.conf)


def _ranked(ctx, ff, threshold):
    """(comparison, named alternative, margin to the runner-up) as diagnose ranks them (ballistic.weigh)."""
    from vidrecon.effects import ballistic

    cmp_ = ff.compare(threshold)
    ballistic.weigh(ctx, cmp_)
    ok = [a for a in ballistic.ALTERNATIVES if cmp_[a]["earns"] and cmp_[a]["admissible"]]
    if not ok:
        return cmp_, None, float("nan")
    sc = sorted((cmp_[a]["score"], a) for a in ok)
    return cmp_, sc[0][1], (sc[1][0] - sc[0][0]) if len(sc) > 1 else float("inf")


def extended_fit(root: Path, variant: str, body: str, alt: str, lasts, floor_px: float) -> None:
    """The true px of the body (the generator's `Imager.seen`: the read-out's fixed point) at the first
    seed's tracked frames and every frame after its last up to LAST (past the clip's end, the image
    border ignored): how much the other alternatives' fits leave beyond the true one's as the flight
    gets longer (the apex in view), and the margin expected at a white floor of floor_px."""
    from samples.testbed.generate import Imager, Motion, layout_for
    from samples.testbed.variants import VARIANTS
    from vidrecon.effects.ballistic import ALTERNATIVES

    seed, _, ctx = next(_contexts(root, variant))
    v = VARIANTS[variant]
    lay = layout_for(v)
    mo = Motion(v, lay)
    im = Imager(v, lay, mo)
    fr0 = np.asarray(ctx.tracks[body]["frame"]).astype(int)
    try:
        for last in lasts:
            fr = np.r_[fr0[fr0 <= last], np.arange(fr0.max() + 1, last + 1)]
            t = fr / v.fps
            px = np.array([im.seen(body, float(x))[0] for x in t])
            z = np.zeros(len(t))
            ff = _flight(ctx, body, {"t": t, "u": px[:, 0], "v": px[:, 1], "frame": fr, "u_std": z, "v_std": z})
            c = ff.compare(ctx.conf["bic_threshold"])
            n = ff.fits["declared"].fun.size
            m = {a: n * np.log((floor_px**2 + c[a]["rms_px"] ** 2) / (floor_px**2 + c[alt]["rms_px"] ** 2))
                 + (len(ALTERNATIVES[a]) - len(ALTERNATIVES[alt])) * (np.log(n) - 1) for a in ALTERNATIVES if a != alt}
            print(f"true px to frame {last} ({n // 2} frames, seed {seed}'s tracked ones and after; last px "
                  f"{px[-1, 0]:.0f}, {px[-1, 1]:.1f}): declared {c['declared']['rms_px']:.4f} px, "
                  + ", ".join(f"{a} {c[a]['rms_px']:.4f}" for a in ALTERNATIVES)
                  + f"; expected margin of {alt} at a {floor_px} px floor over "
                  + ", ".join(f"{a} {x:.1f}" for a, x in m.items()))
    finally:
        im.scene.close()


def truth_fit(root: Path, variant: str, body: str, alt: str) -> None:
    """The alternatives fitted to the true px (truth.json) at the frames the first seed tracks, then
    the margin expected at each seed's white floor f: n ln((f^2 + other^2) / (f^2 + true^2)) +
    dk (ln n - 1) (n samples; each extra parameter also fits away about one sample's noise)."""
    from vidrecon.effects import white_floor
    from vidrecon.effects.ballistic import ALTERNATIVES

    ALTERNATIVES_K = {a: len(v) for a, v in ALTERNATIVES.items()}

    seed, d, ctx = next(_contexts(root, variant))
    truth = json.loads((d / "truth.json").read_text())
    px = np.array(truth["points"][body]["px"], float)
    tr = dict(ctx.tracks[body])
    fr = np.asarray(tr["frame"]).astype(int)
    tr.update(u=px[fr, 0], v=px[fr, 1], u_std=np.zeros(len(fr)), v_std=np.zeros(len(fr)))
    ff = _flight(ctx, body, tr)
    cmp_, best, margin = _ranked(ctx, ff, ctx.conf["bic_threshold"])
    n = ff.fits["declared"].fun.size
    print(f"true px of {body} ({variant} seed {seed}'s {n // 2} frames): declared {cmp_['declared']['rms_px']:.4f} px; "
          + "; ".join(f"{a} {cmp_[a]['rms_px']:.4f} px" for a in ALTERNATIVES_K)
          + f"; named {best} (margin {margin:.1f})")
    f = cmp_["depth"]["fitted"]
    print(f"    depth fitted: offset {f['offset_m'][0]:+.3f} m, normal velocity {f['velocity_mps'][0]:+.3f} m/s; "
          f"rolling {cmp_['rolling']['fitted']['s_per_row'][0]:.3e} s/row; time factor "
          f"{cmp_['time']['fitted']['time_factor'][0]:.4f}")
    t_rms = cmp_[alt]["rms_px"]
    for s, _, c in _contexts(root, variant):
        ffs = _flight(c, body, c.tracks[body])
        fl = white_floor(ffs.fits[alt].fun.reshape(-1, 2))
        m = {a: n * np.log((fl**2 + cmp_[a]["rms_px"] ** 2) / (fl**2 + t_rms**2))
             + (ALTERNATIVES_K[a] - ALTERNATIVES_K[alt]) * (np.log(n) - 1) for a in ALTERNATIVES_K if a != alt}
        print(f"    seed {s}: floor {fl:.4f} px -> expected margin of {alt} over "
              + ", ".join(f"{a} {v:.1f}" for a, v in m.items()))


def recentre(root: Path, variant: str, body: str, alt: str, model: str) -> None:
    """Every seed's tracked body re-centred on its video frames by `model`, the flights re-fitted."""
    from vidrecon.effects import structured_residual
    from vidrecon.subpixel import radial_center
    from vidrecon.video import case_view

    for s, _, ctx in _contexts(root, variant):
        video = case_view(ctx.case, None)
        tr = {k: np.array(v, copy=True) if isinstance(v, np.ndarray) else v for k, v in ctx.tracks[body].items()}
        u, v = np.asarray(tr["u"], float).copy(), np.asarray(tr["v"], float).copy()
        r_disc = None
        for i, f in enumerate(np.asarray(tr["frame"]).astype(int)):
            img = np.asarray(video.frames[f], np.float32)
            p = np.array([u[i], v[i]])
            if model in ("disc", "disc:flat"):
                r_disc = r_disc or _disc_radius(img, p)
                q = disc_centre(img, p, r_disc, shading=model == "disc")
            else:
                q, _ = radial_center(img, p, float(model.split(":")[1]), 0.0, max_shift=3.0)
            if q is not None and np.hypot(*(q - p)) < 1.0:
                u[i], v[i] = q
        tr.update(u=u, v=v)  # the repeats' spread (u_std, v_std) kept: the fits' weights as diagnose has them
        ff = _flight(ctx, body, tr)
        _, best, margin = _ranked(ctx, ff, ctx.conf["bic_threshold"])
        sr = structured_residual(ff.fits["declared"].fun.reshape(-1, 2), ff.fits[alt].fun.reshape(-1, 2))
        print(f"{model} seed {s}: named {best} (margin {margin:.1f}), structured x{sr['ratio']:.2f} "
              f"(before {sr['before']:.4f}, after {sr['after']:.4f}, floor {sr['white_floor']:.4f} px)")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True, help="a bench/diagnose.py --out folder (renders and tracks)")
    p.add_argument("--variant", default="rolling_shutter_bottom_up")
    p.add_argument("--body", default="ball")
    p.add_argument("--effect", default="rolling_shutter", choices=sorted(ALT_OF))
    p.add_argument("--ideal", action="store_true", help="also measure the centre model on noise-free renders")
    p.add_argument("--truth", action="store_true", help="also fit the alternatives to the true px (truth.json)")
    p.add_argument("--extend", nargs="*", type=int, default=[], metavar="LAST",
                   help="with --truth: the true px (generator) up to frame LAST, past the clip's end")
    p.add_argument("--floor-px", type=float, default=0.045, help="--extend: the white floor assumed (px)")
    p.add_argument("--recentre", nargs="*", default=[], metavar="MODEL",
                   help="re-centre the tracked body with radial:N (window px), disc or disc:flat, and re-fit")
    a = p.parse_args(argv)
    root = Path(a.out)
    res, rows = after_residuals(root, a.variant, a.body, ALT_OF[a.effect])
    if not res:
        raise SystemExit(f"{root / a.variant}: no seed with tracks and a fitted {a.body}")
    for s, (r, fl) in rows.items():
        print(f"seed {s}: after rms {r:.4f} px, white floor {fl:.4f} px ({len(res[s])} samples)")
    frames = sorted(set.intersection(*[set(r) for r in res.values()]))
    A = np.array([[res[s][f] for f in frames] for s in sorted(res)])  # seeds x frames x (u, v)
    m = A.mean(0)
    print(f"{len(res)} seeds, {len(frames)} frames in all: after rms {np.sqrt(np.mean(A ** 2)):.4f} px = "
          f"common {np.sqrt(np.mean(m ** 2)):.4f} (+) own {np.sqrt(np.mean((A - m) ** 2)):.4f} px "
          f"(unweighted; the common part's share of the mean square {np.mean(m ** 2) / np.mean(A ** 2):.0%})")
    if a.ideal:
        seed0 = min(res)
        truth = json.loads((root / a.variant / f"seed{seed0}" / "truth.json").read_text())
        meta = json.loads((root / a.variant / f"seed{seed0}" / "out" / "tracks.meta.json").read_text())
        radius = float(meta["settings"]["template_radius_px"])
        e = ideal_errors(a.variant, truth, a.body, frames, radius)
        for k, x in e.items():
            x = x[np.all(np.isfinite(x), axis=1)]
            print(f"noise-free render ({k}): centre error vs truth rms u {np.std(x[:, 0]):.4f} v {np.std(x[:, 1]):.4f} "
                  f"px, mean {x[:, 0].mean():+.4f} {x[:, 1].mean():+.4f} ({len(x)} frames, "
                  + ("shaded-disc fit)" if k.endswith("_disc") else f"radial symmetry, window {radius:g} px)"))
            ok = np.all(np.isfinite(e[k]), axis=1)
            # the fit residual is model - tracked: a centre error the renders share shows in it with the sign flipped
            cc = [np.corrcoef(-m[ok, j], e[k][ok, j])[0, 1] for j in range(2)]
            worst = np.array(frames)[ok][np.argsort(-np.abs(e[k][ok]).max(1))[:3]].tolist()
            print(f"    correlation with minus the common after residual: u {cc[0]:.2f} v {cc[1]:.2f}; "
                  f"largest errors at frames {worst}")
    if a.truth:
        truth_fit(root, a.variant, a.body, ALT_OF[a.effect])
        if a.extend:
            extended_fit(root, a.variant, a.body, ALT_OF[a.effect], a.extend, a.floor_px)
    for model in a.recentre:
        recentre(root, a.variant, a.body, ALT_OF[a.effect], model)


if __name__ == "__main__":
    main()
