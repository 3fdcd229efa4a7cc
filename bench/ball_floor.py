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

Rows: per seed the after residual's RMS and white floor (px, weighted as the fits weigh them); then
over the frames every seed has: RMS of the seed mean (common), of the deviations from it (own).
--ideal: radial-symmetry centre (the tracker's circle model, its template radius) on the ball's
rows rendered without noise or codec, against truth.json's px, with the read-out bands and with
one exposure time for all rows.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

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
    out = {"banded": [], "one_time": []}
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
            p, _ = im.project(te[k], mo.point(body, te[k]))
            img = np.zeros((H, W), np.float32)
            img[lo:hi] = im.scene.render(mo.state(float(te[k])), lo, hi)
            q, _ = radial_center(img, p, radius_px, 0.0, max_shift=3.0)
            out["one_time"].append(q - p if q is not None else [np.nan, np.nan])
    finally:
        im.scene.close()
    return {k: np.array(e, float) for k, e in out.items()}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True, help="a bench/diagnose.py --out folder (renders and tracks)")
    p.add_argument("--variant", default="rolling_shutter_bottom_up")
    p.add_argument("--body", default="ball")
    p.add_argument("--effect", default="rolling_shutter", choices=sorted(ALT_OF))
    p.add_argument("--ideal", action="store_true", help="also measure the centre model on noise-free renders")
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
                  f"px, mean {x[:, 0].mean():+.4f} {x[:, 1].mean():+.4f} ({len(x)} frames, radius {radius:g} px)")
            ok = np.all(np.isfinite(e[k]), axis=1)
            # the fit residual is model - tracked: a centre error the renders share shows in it with the sign flipped
            cc = [np.corrcoef(-m[ok, j], e[k][ok, j])[0, 1] for j in range(2)]
            worst = np.array(frames)[ok][np.argsort(-np.abs(e[k][ok]).max(1))[:3]].tolist()
            print(f"    correlation with minus the common after residual: u {cc[0]:.2f} v {cc[1]:.2f}; "
                  f"largest errors at frames {worst}")


if __name__ == "__main__":
    main()
