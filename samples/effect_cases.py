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
    "lens_distortion": {
        "args": [
            "staged",
            "--frames",
            "50",
            "--impact-frame",
            "20",
            "--track-static",
            "--extra-refs",
            "--k1",
            "-0.15",
            "--case-distortion",
            "none",
        ],
        "effect": "lens_distortion",
    },
    # rows read out top to bottom in 12 us each (8.6 ms per frame at 100 fps)
    # (seen through a free body thrown up at 5 m/s: its rows and vertical speed change over the flight)
    "rolling_shutter": {
        "args": [
            "staged",
            "--fps",
            "100",
            "--frames",
            "60",
            "--impact-frame",
            "12",
            "--debris",
            "--debris-velocity=-1.5,5",
            "--track-static",
            "--rolling-shutter",
            "1.2e-5",
        ],
        "effect": "rolling_shutter",
    },
    # the container says 30 fps, the camera ran at 250; the case gives no fps
    "wrong_fps": {
        "args": [
            "staged",
            "--frames",
            "100",
            "--impact-frame",
            "20",
            "--debris",
            "--track-static",
            "--container-fps",
            "30",
        ],
        "effect": "frame_timing",
    },
    # CCTV: a dropped and a duplicated frame
    "drop_dup": {"args": ["cctv", "--drop", "14", "--dup", "24"], "effect": "frame_timing"},
    # braking 10 ms after impact at 7 m/s^2
    "braking": {
        "args": [
            "staged",
            "--frames",
            "80",
            "--impact-frame",
            "20",
            "--debris",
            "--track-static",
            "--brake-after-impact-s",
            "0.01",
        ],
        "effect": "vehicle_braking",
    },
    # the debris moves towards the camera at 2 m/s while declared in its plane
    "out_of_plane": {
        "args": [
            "staged",
            "--frames",
            "70",
            "--impact-frame",
            "20",
            "--debris",
            "--track-static",
            "--debris-vy",
            "-2.0",
        ],
        "effect": "out_of_plane",
    },
    # the camera pans 0.02 rad/s and shakes 2 mrad at 5 Hz
    "camera_motion": {"args": STAGED + ["--camera-motion", "0.02,0.002,5"], "effect": "camera_motion"},
}


def variants() -> dict:
    """Unseen variations of the effect cases for the bench: other seeds, a harder codec (x264 crf 28),
    a lens the case says nothing about (calibrate chooses it; diagnose must still name it)."""
    out = {}
    for name, spec in EFFECT_CASES.items():
        for seed in (1, 2):
            out[f"{name}_seed{seed}"] = {**spec, "args": spec["args"] + ["--seed", str(seed)], "like": name}
        out[f"{name}_crf28"] = {**spec, "args": spec["args"] + ["--crf", "28"], "like": name}
    a = [x for x in EFFECT_CASES["lens_distortion"]["args"] if x not in ("--case-distortion", "none")]
    out["lens_auto"] = {"args": a + ["--auto-distortion"], "effect": "lens_distortion", "like": "lens_distortion"}
    return out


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
    subprocess.run(
        cmd,
        check=True,
        cwd=ROOT,
        stdout=subprocess.DEVNULL if quiet else None,
        stderr=subprocess.DEVNULL if quiet else None,
    )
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


# ---------------------------------------------------------------------------------------------
# checking a diagnosis against the truth (used by tests/test_diagnose.py and bench/diagnose.py)
# ---------------------------------------------------------------------------------------------
def _inside(p, x):
    return bool(p["ci95"][0] <= x <= p["ci95"][1])


def truth_speed(truth):
    return float(truth.get("speed_at_impact_mps", truth.get("speed_mps")))


def check(name, case_dir, diag) -> dict:
    """Compare diagnosis.json `diag` of effect case `name` (or a clean case: name starting with
    "clean") with its truth.json: effect named, parameters in their interval, residual ratio, speed."""
    import json

    import numpy as np

    truth = json.loads((Path(case_dir) / "truth.json").read_text())
    spec = EFFECT_CASES.get(name) or variants().get(name) or {"effect": None}
    name = spec.get("like", name)
    named = [e["name"] for e in diag["effects"]]
    v_true = truth_speed(truth)
    v = diag["speed"]["final_mps"]
    tol = 0.01 if truth["kind"] == "cctv" else 0.003
    out = {
        "case": name,
        "expected": spec["effect"],
        "named": named,
        "speed_true_mps": v_true,
        "speed_final_mps": v,
        "speed_declared_mps": diag["speed"]["declared_mps"],
        "speed_error_pct": 100 * (v - v_true) / v_true,
        "speed_ok": abs(v - v_true) <= tol * v_true,
        "speed_tolerance_pct": 100 * tol,
    }
    if spec["effect"] is None:
        out["named_ok"] = not named
        return out
    out["named_ok"] = named == [spec["effect"]]
    eff = next((e for e in diag["effects"] if e["name"] == spec["effect"]), None)
    if eff is None:
        out.update(params_ok=False, ratio_ok=False)
        return out
    p, ev = eff["params"], eff["evidence"]
    pr = {}
    if name == "lens_distortion":
        pr["k1"] = (p["k1"], truth["spec"]["k1"])
        if "k2" in p:
            pr["k2"] = (p["k2"], truth["spec"].get("k2", 0.0))
    elif name == "rolling_shutter":
        pr["s_per_row"] = (p["s_per_row"], truth["rolling_shutter_s_per_row"])
    elif name == "wrong_fps":
        pr["fps_true"] = (p["fps_true"], truth["fps"])
        out["fps_applied"] = p["fps_applied"]
    elif name == "braking":
        pr["decel_mps2"] = (p["decel_mps2"], truth["spec"]["decel_mps2"])
        pr["onset_after_impact_s"] = (p["onset_after_impact_s"], truth["spec"]["brake_after_impact_s"])
    elif name == "out_of_plane":
        pr["velocity_mps"] = (p["velocity_mps"], truth["debris_vy_mps"] * float(np.sign(p["normal"][1] or 1)))
    ok = all(_inside(a, b) for a, b in pr.values())
    out["params"] = {
        k: {"value": a["value"], "ci95": a["ci95"], "truth": b, "inside": _inside(a, b)} for k, (a, b) in pr.items()
    }
    if name == "drop_dup":
        src = truth["recorded_source_frames"]
        drops = [[k - 1, k] for k in range(1, len(src)) if src[k] - src[k - 1] > 1]
        dups = [k for k in range(1, len(src)) if src[k] == src[k - 1]]
        got_drops = [d["between_frames"] for d in p["dropped"]]
        ok = got_drops == drops and p["duplicated_frames"] == dups
        out["params"] = {
            "dropped": {"value": got_drops, "truth": drops},
            "duplicated": {"value": p["duplicated_frames"], "truth": dups},
        }
    if name == "camera_motion":
        rot = np.array(truth["camera_rotation_rad"]["per_frame"])  # [yaw, tilt]
        fr = p["frames"]
        ins = [_inside(p["pan_rad"][i], rot[k, 0]) for i, k in enumerate(fr) if k > 0] + [
            _inside(p["tilt_rad"][i], rot[k, 1]) for i, k in enumerate(fr) if k > 0
        ]
        err = [1000 * (p["pan_rad"][i]["value"] - rot[k, 0]) for i, k in enumerate(fr)] + [
            1000 * (p["tilt_rad"][i]["value"] - rot[k, 1]) for i, k in enumerate(fr)
        ]
        out["params"] = {
            "per_frame_inside_fraction": float(np.mean(ins)),
            "rms_error_mrad": float(np.sqrt(np.mean(np.square(err)))),
            "max_rotation_mrad": p["max_rotation_mrad"],
        }
        ok = float(np.mean(ins)) >= 0.9
    out["params_ok"] = bool(ok)
    rb, ra = ev["residual_before"], ev["residual_after"]
    key = next(iter(rb))
    out["residual"] = {"quantity": key, "before": rb[key], "after": ra[key], "ratio": rb[key] / max(ra[key], 1e-12)}
    out["ratio_ok"] = bool(ra[key] <= rb[key] / 3)
    return out


# ---------------------------------------------------------------------------------------------
# twin experiment (simulation level): the head moves as a MuJoCo run with a non-default parameter
# ---------------------------------------------------------------------------------------------
TWIN_BASE = ["staged", "--frames", "60", "--impact-frame", "20"]
TWIN = {"key": "pedestrian.velocity_mps[0]", "value": 1.2, "lo": -2.5, "hi": 2.5, "declared": 0.0}


def twin_case(out: Path, key=TWIN["key"], value=TWIN["value"], quiet=True) -> Path:
    """Render the twin: (1) a staged clip with the analytic pedestrian -> calibrate, track, motion
    (the vehicle motion); (2) simulate with key = value -> the forehead path; (3) the same clip with
    the head on that path (generate.py --head-path), then calibrate and track. Returns its folder."""
    import json

    from vidrecon.effects.sim_parameters import sim_forehead_path, simulate
    from vidrecon.pipeline import run

    out = Path(out)
    base = render(TWIN_BASE, out / "base")
    if not (base / "out" / "motion.json").exists():
        run(base / "case.json", base / "out", stages=("calibrate", "track", "motion"), quiet=quiet)
    path = out / f"head_path_{key}_{value}.json"
    if not path.exists():
        sim_true = simulate(base / "case.json", base / "out", key, value)
        path.write_text(json.dumps(sim_forehead_path(sim_true, 250.0, 60)))
    tw = render(TWIN_BASE + ["--head-path", str(path.resolve())], out / f"twin_{value}")
    if not (tw / "out" / "tracks.csv").exists():
        run(tw / "case.json", tw / "out", stages=("calibrate", "track"), quiet=quiet)
    return tw
