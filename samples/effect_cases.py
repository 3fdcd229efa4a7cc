"""Rendered cases whose case.json does not declare an effect, one per effect, plus clean controls
(issue 12: `vidrecon diagnose` must name the effect, fit its parameters and leave clean cases alone).

    python samples/effect_cases.py --out DIR [NAME ...]     render (cached: an existing render is kept)

Each case is `samples/generate.py` with the options below; `EFFECT_CASES[name]["effect"]` is the
effect the diagnosis must name and `truth` how to read its parameters from truth.json.
Short clips (50-100 frames) keep the renders to ~10-40 s each on one core.
"""
from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
STAGED = ["staged", "--frames", "50", "--impact-frame", "20", "--debris", "--track-static"]

EFFECT_CASES = {
    # the lens has k1 = -0.15 but the case states an ideal lens (dist = 0)
    "lens_distortion": {"args": ["staged", "--frames", "50", "--impact-frame", "20", "--track-static", "--extra-refs",
                                 "--k1", "-0.15", "--case-distortion", "none"], "effect": "lens_distortion"},
    # rows read out top to bottom in 12 us each (8.6 ms per frame at 100 fps)
    # (seen through a free body thrown up at 5 m/s: its rows and vertical speed change over the flight)
    "rolling_shutter": {"args": ["staged", "--fps", "100", "--frames", "60", "--impact-frame", "12", "--debris",
                                 "--debris-velocity", "-1.5,5", "--track-static", "--rolling-shutter", "1.2e-5"],
                        "effect": "rolling_shutter"},
    # the container says 30 fps, the camera ran at 250; the case gives no fps
    "wrong_fps": {"args": ["staged", "--frames", "100", "--impact-frame", "20", "--debris", "--track-static",
                           "--container-fps", "30"], "effect": "frame_timing"},
    # CCTV: a dropped and a duplicated frame
    "drop_dup": {"args": ["cctv", "--drop", "14", "--dup", "24"], "effect": "frame_timing"},
    # braking 10 ms after impact at 7 m/s^2
    "braking": {"args": ["staged", "--frames", "80", "--impact-frame", "20", "--debris", "--track-static",
                         "--brake-after-impact-s", "0.01"], "effect": "vehicle_braking"},
    # the debris moves towards the camera at 2 m/s while declared in its plane
    "out_of_plane": {"args": ["staged", "--frames", "70", "--impact-frame", "20", "--debris", "--track-static",
                              "--debris-vy", "-2.0"], "effect": "out_of_plane"},
    # the camera pans 0.02 rad/s and shakes 2 mrad at 5 Hz
    "camera_motion": {"args": STAGED + ["--camera-motion", "0.02,0.002,5"], "effect": "camera_motion"},
}


def clean_case(kind: str, seed: int) -> dict:
    """A clean control: nothing undeclared (staged: with debris and static points, so every test runs)."""
    args = STAGED if kind == "staged" else ["cctv"]
    return {"args": args + ["--seed", str(seed)], "effect": None}


def render(args, out: Path, quiet=True) -> Path:
    """Render generate.py `args` into `out` unless out/case.json exists already (same args)."""
    out = Path(out)
    stamp = out / "args.txt"
    if (out / "case.json").exists() and stamp.exists() and stamp.read_text() == " ".join(args):
        return out
    cmd = [sys.executable, str(ROOT / "samples" / "generate.py"), *args, "--out", str(out)]
    subprocess.run(cmd, check=True, cwd=ROOT, stdout=subprocess.DEVNULL if quiet else None,
                   stderr=subprocess.DEVNULL if quiet else None)
    stamp.write_text(" ".join(args))
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True)
    p.add_argument("names", nargs="*", help="effect case names (default all) or clean_staged_N / clean_cctv_N")
    a = p.parse_args(argv)
    for n in a.names or list(EFFECT_CASES):
        spec = EFFECT_CASES.get(n) or clean_case(n.split("_")[1], int(n.split("_")[2]))
        print(n, render(spec["args"], Path(a.out) / n, quiet=False))


if __name__ == "__main__":
    main()
