"""Speed accuracy on rendered samples with exact truth (issue 5 targets), and the gravity check.

    python bench/motion_accuracy.py [--work DIR]

  staged constant speed (bundled samples/staged)               target |error| <= 0.3 %
  staged, braking 10 ms after impact (160 frames, 250 fps)      target |error| <= 0.5 %
  CCTV (bundled samples/cctv), along the track and frames 10-19 target |error| <= 1 %
  CCTV with duplicated (7, 15) and dropped (11, 20) frames      target |error| <= 1 % after re-timing
  wrong container fps (25 declared, 100 true), free-flying part  target: flagged by the gravity check
Renders are kept in --work and reused when present.
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from samples.generate import CctvSpec, StagedSpec, render_cctv, render_staged  # noqa: E402
from vidrecon.pipeline import run  # noqa: E402
from vidrecon.speed import main as speed  # noqa: E402


def _rendered(path: Path, make):
    if not (path / "case.json").exists():
        make(path)
    return path


def line(name, v, vt, ci, target):
    err = 100 * (v / vt - 1)
    ok = abs(err) <= target
    cov = ci[0] <= vt <= ci[1]
    print(f"{name:58s} {v:9.4f} m/s vs {vt:8.4f}: {err:+.3f} % (target {target} %: {'ok' if ok else 'MISSED'}), "
          f"95% [{ci[0]:.4f}, {ci[1]:.4f}] {'covers' if cov else 'does not cover'} the truth")
    return ok


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--work")
    a = p.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(a.work or tmp)
        oks = []
        # staged, constant speed
        out = work / "staged_out"
        run(ROOT / "samples/staged/case.json", out, stages=("calibrate", "track", "motion"), quiet=True)
        m = json.loads((out / "motion.json").read_text())
        t = json.loads((ROOT / "samples/staged/truth.json").read_text())
        oks.append(line(f"staged constant speed [{m['curves']['x']['label']}]", m["speed_at_impact_mps"],
                        t["speed_at_impact_mps"],
                        m["speed_ci95_mps"], 0.3))
        print(f"{'':58s} Q1 check point RMS x {m['check_points']['Q1']['rms_mm']['x']:.2f} mm, z "
              f"{m['check_points']['Q1']['rms_mm']['z']:.2f} mm")
        # staged, braking just after impact
        s = _rendered(work / "staged_brake",
                      lambda d: render_staged(StagedSpec(brake_after_impact_s=0.01), d, progress=False))
        run(s / "case.json", s / "out", stages=("calibrate", "track", "motion"), quiet=True)
        m = json.loads((s / "out/motion.json").read_text())
        t = json.loads((s / "truth.json").read_text())
        x = m["curves"]["x"]
        oks.append(line(f"staged braking 10 ms after impact [{x['label']}]", m["speed_at_impact_mps"],
                        t["speed_at_impact_mps"],
                        m["speed_ci95_mps"], 0.5))
        if x["model"] == "braking":
            print(f"{'':58s} onset {x['onset_s']:.4f} s (true {t['t_impact_s'] + 0.01:.4f}), deceleration "
                  f"{x['coef'][2]:.3f} m/s^2 (true 7)")
        paper = next(r for r in x["selection"]["scores"] if r["label"] == "polynomial(3)")
        print(f"{'':58s} the paper's cubic would give {paper['speed_at_impact_mps']:.4f} m/s "
              f"({100 * (paper['speed_at_impact_mps'] / t['speed_at_impact_mps'] - 1):+.2f} %), CV RMS "
              f"x{paper['cv_rms'] / x['selection']['scores'][0]['cv_rms']:.2f}")
        # CCTV
        for name, d, frames in (("CCTV", ROOT / "samples/cctv", (10, 19)),
                                ("CCTV, frames 7 and 15 repeated, 11 and 20 lost",
                                 _rendered(work / "cctv_dd",
                                           lambda d: render_cctv(CctvSpec(dup=[7, 15], drop=[11, 20]), d,
                                                                 progress=False)),
                                 (10, 19))):
            out = work / (d.name + "_out")
            sp = json.loads(speed(None, d / "case.json", out, frames=frames, quiet=True).read_text())
            vt = json.loads((d / "truth.json").read_text())["speed_mps"]
            al, bf = sp["along_track"], sp["between_frames"]
            oks.append(line(f"{name}: along the track [{al['model']}]", al["speed_mps"], vt, al["ci95_mps"], 1.0))
            oks.append(line(f"{name}: between frames {frames[0]} and {frames[1]}", bf["speed_mps"], vt, bf["ci95_mps"],
                            1.0))
            print(f"{'':58s} timing: {sp['timing']['summary']}")
        # gravity check
        g = _rendered(work / "gravity",
                      lambda d: render_staged(StagedSpec(frames=60, fps=100.0, impact_frame=10, debris=True,
                                                                           brake_after_impact_s=0.01,
                                                                           container_fps=25.0, seed=3),
                                                                d, progress=False))
        run(g / "case.json", g / "wrong", stages=("calibrate", "track", "motion"), quiet=True)
        gc = json.loads((g / "wrong/motion.json").read_text())["gravity_check"]["debris"]
        print(f"{'wrong container fps (25 declared, 100 true)':58s} g ratio {gc['ratio']:.5f} (expected "
              f"{(25 / 100) ** 2:.5f}), flagged {gc['flagged']}, implied fps {gc['implied_fps_if_scale_right']:.2f}")
        oks.append(gc["flagged"])
        c = json.loads((g / "case.json").read_text())
        c["fps"] = 100.0
        (g / "case_fps.json").write_text(json.dumps(c))
        run(g / "case_fps.json", g / "right", stages=("calibrate", "track", "motion"), quiet=True)
        gc = json.loads((g / "right/motion.json").read_text())["gravity_check"]["debris"]
        print(f"{'right fps (100)':58s} g ratio {gc['ratio']:.5f}, 95% [{gc['ratio_ci95'][0]:.5f}, "
              f"{gc['ratio_ci95'][1]:.5f}], flagged {gc['flagged']}")
        oks.append(not gc["flagged"])
        print(f"{sum(oks)}/{len(oks)} targets met")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
