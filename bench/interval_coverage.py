"""Coverage of the 95 % speed interval over seeded renders with exact ground truth.

    python bench/interval_coverage.py --kind cctv --seeds 20       # CCTV sample, 40 frames (~10 s each)
    python bench/interval_coverage.py --kind cctv-dd --seeds 20    # CCTV with 1-2 duplicated and 1-2 dropped frames
    python bench/interval_coverage.py --kind staged --seeds 20 --frames 60
                                      # staged 250 fps, odd seeds brake 10 ms after impact
    python bench/interval_coverage.py --kind cctv-interlaced --seeds 6 [--per-frame]
                                      # CCTV interlaced (top field first), tracked per field (or per frame)
    python bench/interval_coverage.py --kind cctv --seeds 10 --recode hevc
                                      # the same renders re-encoded (samples/recode.py: mjpeg, hevc,
                                      # vp9, gamma, soft): footage unlike the generator's own noise

Each seed renders a fresh clip (new sensor noise, new reference/track picks), runs calibrate ->
track -> motion and compares speed_at_impact_mps with the truth. With --recode the render is first
re-encoded through another codec or a photometric change, so the noise the tool meets is not the
Gaussian noise the generator adds. Prints one line per seed and the
coverage: the fraction of seeds whose 95 % interval contains the true speed.
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from samples.generate import CctvSpec, StagedSpec, render_cctv, render_staged  # noqa: E402
from vidrecon.errors import VidreconError  # noqa: E402
from vidrecon.pipeline import run  # noqa: E402


def render(kind, seed, frames, out):
    if kind == "staged":
        render_staged(StagedSpec(seed=seed, frames=frames or 60, brake_after_impact_s=0.01 if seed % 2 else None), out,
                      progress=False)
        return
    drop, dup = [], []
    if kind == "cctv-dd":  # two repeated and two lost source frames while the hub is in view
        pick = np.random.default_rng(1000 + seed).choice(np.arange(7, 26), size=4, replace=False)
        dup, drop = sorted(int(x) for x in pick[:2]), sorted(int(x) for x in pick[2:])
    spec = CctvSpec(seed=seed, drop=drop, dup=dup, interlace="top" if kind == "cctv-interlaced" else None)
    if frames:
        spec.frames = frames
    render_cctv(spec, out, progress=False)


def one(kind, seed, frames, work: Path, override=None, reuse=False, recode=None, per_frame=False):
    out = work / f"{kind}_{seed}" if not recode else work / f"{kind}_{seed}_{recode}"
    if reuse and (out / "out/tracks.csv").exists():
        run(out / "case.json", out / "out", override=override, stages=("motion",), quiet=True)
    else:
        render(kind, seed, frames, out)
        if recode:
            from samples.recode import recode_case

            recode_case(out, recode, seed=seed)
        if per_frame:  # an interlaced clip tracked as frames (the case says it is not interlaced)
            case = json.loads((out / "case.json").read_text())
            (out / "case.json").write_text(json.dumps({**case, "interlace": "none"}))
        run(out / "case.json", out / "out", override=override, stages=("calibrate", "track", "motion"), quiet=True)
    m = json.loads((out / "out/motion.json").read_text())
    t = json.loads((out / "truth.json").read_text())
    v_true = t.get("speed_at_impact_mps", t.get("speed_mps"))
    v = m["speed_mps"]
    lo, hi = m["speed_ci95_mps"]
    # diagnosis: the same motion stage with the true camera separates calibration from tracking errors
    diag = out / "truecam"
    diag.mkdir(exist_ok=True)
    cal = json.loads((out / "out/calibration.json").read_text())
    cal["camera"] = t["camera"]
    cal["covariance"] = {"names": [], "matrix": []}
    (diag / "calibration.json").write_text(json.dumps(cal))
    (diag / "tracks.csv").write_bytes((out / "out/tracks.csv").read_bytes())
    from vidrecon.config import stage_config
    from vidrecon.motion import main as motion

    lab = m["curves"]["x"]["label"]  # the same model, so the difference is the camera's alone
    spec = {"braking": "braking", "smoothing_spline": "spline"}.get(lab,
                                                                    lab.replace("polynomial(", "poly:").rstrip(")"))
    key = "candidates_x" if "vehicle" in json.loads((out / "case.json").read_text()) else "candidates_track"
    conf = stage_config("motion", {}, {"motion": {"plane_sigma_m": 0.0, key: [spec]}})
    mt = json.loads(motion(conf, out / "case.json", diag).read_text())
    v_tc = mt["speed_mps"]
    u = m["speed_uncertainty"]
    ut = mt["speed_uncertainty"]  # tracking, pick (texture targets) and model with the true camera and plane
    z_track = (v_tc - v_true) / max(1e-12, np.sqrt(ut["tracking_fit_std_mps"] ** 2 + ut["model_selection_std_mps"] ** 2
                                                   + ut["pick_std_mps"] ** 2))
    z_geom = (v - v_tc) / max(1e-12, np.hypot(u["calibration_std_mps"], u["plane_std_mps"]))
    return {"z_track": z_track, "z_geometry": z_geom, "v_true_camera": v_tc,"seed": seed, "v": v, "truth": v_true,
            "err_pct": 100 * (v - v_true) / v_true, "lo": lo, "hi": hi,
            "covered": bool(lo <= v_true <= hi), "z": (v - v_true) / m["speed_uncertainty"]["std_mps"],
            "half_pct": 100 * (hi - lo) / 2 / v_true, "model": m["curves"]["x"]["label"],
            "timing": m.get("timing", {}).get("summary", ""), "unc": m["speed_uncertainty"]}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--kind", choices=["cctv", "cctv-dd", "cctv-interlaced", "staged"], default="cctv")
    p.add_argument("--per-frame", action="store_true", help="track per frame (case interlace = none)")
    p.add_argument("--seeds", type=int, default=20)
    p.add_argument("--first-seed", type=int, default=1)
    p.add_argument("--frames", type=int)
    p.add_argument("--work", help="keep renders here (default: a temporary folder)")
    p.add_argument("--json", help="write per-seed results to this file")
    p.add_argument("--recode", help="re-encode each render first (samples/recode.py variant: mjpeg, hevc, vp9, "
                   "gamma, soft)")
    p.add_argument("--reuse", action="store_true",
                   help="with --work: re-run only the motion stage on earlier renders/tracks")
    a = p.parse_args(argv)
    rows, failed = [], []
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(a.work or tmp)
        for s in range(a.first_seed, a.first_seed + a.seeds):
            try:
                r = one(a.kind, s, a.frames, work, reuse=a.reuse, recode=a.recode, per_frame=a.per_frame)
            except VidreconError as e:  # a clip the tool cannot measure counts as a miss, with its reason
                print(f"seed {s:3d}: FAILED: {e}", flush=True)
                failed.append({"seed": s, "error": str(e)})
                continue
            rows.append(r)
            print(f"seed {s:3d}: {r['v']:.4f} m/s vs {r['truth']:.4f} ({r['err_pct']:+.3f} %), 95% "
                  f"+-{r['half_pct']:.3f} %, z {r['z']:+.2f} (tracking+pick {r['z_track']:+.2f}, calibration+plane "
                  f"{r['z_geometry']:+.2f}), {'covered' if r['covered'] else 'MISSED'} [{r['model']}] {r['timing']}",
                  flush=True)
    if not rows:
        print(f"{a.kind}: every seed failed: {failed}")
        return 1
    cov = sum(r["covered"] for r in rows) / (len(rows) + len(failed))
    err = np.array([r["err_pct"] for r in rows])
    z = np.array([r["z"] for r in rows])
    label = a.kind + (f" recoded {a.recode}" if a.recode else "") + (" per frame" if a.per_frame else "")
    n_cov, n_all = sum(r["covered"] for r in rows), len(rows) + len(failed)
    print(f"{label}: coverage {100 * cov:.0f} % ({n_cov}/{n_all}, {len(failed)} failed) of the 95 % interval; "
          f"speed error mean {err.mean():+.3f} %, max |err| {np.abs(err).max():.3f} %, RMS z "
          f"{np.sqrt(np.mean(z**2)):.2f} (1 = calibrated; tracking+pick part "
          f"{np.sqrt(np.mean([r['z_track'] ** 2 for r in rows])):.2f}, calibration+plane part "
          f"{np.sqrt(np.mean([r['z_geometry'] ** 2 for r in rows])):.2f}), mean half-width "
          f"{np.mean([r['half_pct'] for r in rows]):.3f} %")
    if a.json:
        Path(a.json).write_text(json.dumps(rows + failed, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
