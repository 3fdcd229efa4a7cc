"""General forms of the lens and frame-timing effects (issue 22, item 2), against ground truth:

- lens: exact projections through a known lens with Gaussian pick noise (no render): a k2-only lens and
  a k1+k2+p1 lens are named with their own coefficients (each within its 95 % interval of the truth),
  the declared ideal lens's residual as "before" (> 3x after), and the vehicle plane measured through
  the chosen lens gives a constant speed within its stated interval; a clean lens claims nothing and
  too few points say the lens is not identifiable;
- frame timing: two small CCTV renders (samples/generate.py cctv): runs of 2 and 3 dropped frames plus
  a drop next to a duplicate in one clip, found at the right places, the re-timed speed within 1 %
  and its interval covering the truth; capture times jittered +-20 % of the period (a variable frame
  rate file) named with the evenly spaced frames as "before"; a declared fps the container's
  timestamps contradict claimed with the container's rate; the bundled CCTV sample claims nothing.
"""

import json
import shutil
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from vidrecon.calibrate.solve import solve
from vidrecon.camera import Camera
from vidrecon.clock import Clock
from vidrecon.config import stage_config
from vidrecon import effects
from vidrecon.effects import frame_timing, lens_distortion

ROOT = Path(__file__).resolve().parents[1]
SIZE = (1280, 720)
CONF = stage_config("diagnose")
LENS_CONF = effects.settings(CONF, "lens_distortion")  # what diagnose hands each effect
TIMING_CONF = effects.settings(CONF, "frame_timing")
PICK_PX = 0.2


# --------------------------------------------------------------------------------------------
# lens
# --------------------------------------------------------------------------------------------
def lens_camera(dist):
    return Camera.look_at(1100, 1100, 639.5, 359.5, (2, -9, 1.5), (2, 0, 0.7), dist=dist, width=1280, height=720)


def reference_points(cam, n=20, seed=3):
    """n world points seen all over the image (random pixels back-projected to depths 6-16 m)."""
    rng = np.random.default_rng(seed)
    pts = []
    while len(pts) < n:
        o, d = cam.rays(rng.uniform([20, 20], [1260, 700])[None])
        pts.append(o + rng.uniform(6, 16) * d[0] / (d[0] @ cam.R[2]))
    return np.array(pts)


def declared_ideal_calibration(true, n=20, seed=3):
    """What calibrate writes for a case that declares an ideal lens (dist = 0, intrinsics known):
    the pose fitted with no distortion to picks through the `true` lens."""
    W = reference_points(true, n, seed)
    px = true.project(W) + np.random.default_rng(seed + 1).normal(0, PICK_PX, (n, 2))
    K = Camera(true.fx, true.fy, true.cx, true.cy, width=1280, height=720)
    cam, res, info = solve(W, px, SIZE, K, "pnp", "none")
    calib = {"method": "pnp", "free_parameters": info["free_parameters"], "camera": cam.to_dict(),
             "rms_px": float(np.sqrt(np.mean(np.sum(res**2, 1)))), "notes": {}, "residual_pattern": {},
             "reference_points": [{"world": w.tolist(), "px_used": p.tolist(), "used": True} for w, p in zip(W, px)]}
    return SimpleNamespace(calib=calib, cam=cam, size=SIZE)


def inside(p, x):
    return p["ci95"][0] <= x <= p["ci95"][1]


def plane_speed(true, found, finding):
    """A point at constant speed on the vehicle plane y = 0.85 m, its pixels through the true lens
    (+ pick-sized noise) measured through the chosen lens: (speed fitted (m/s), its 95 % half
    width from the fit and from the lens coefficients' intervals)."""
    t = np.arange(40) * 0.004
    W = np.column_stack([0.5 + 8.4 * t, np.full_like(t, 0.85), np.full_like(t, 0.6)])
    px = true.project(W) + np.random.default_rng(9).normal(0, PICK_PX, (len(t), 2))
    plane = [0, 1, 0, 0.85]

    def speed(cam):
        x = cam.backproject_to_plane(px, plane)[:, 0]
        A = np.column_stack([t, np.ones_like(t)])
        coef, rss = np.linalg.lstsq(A, x, rcond=None)[:2]
        s2 = float(rss[0]) / (len(t) - 2)
        return coef[0], 1.96 * np.sqrt(s2 * np.linalg.inv(A.T @ A)[0, 0])

    v, half = speed(found)
    # the lens coefficients' share: the speed with each coefficient at its interval's ends
    idx = {"k1": 0, "k2": 1, "p1": 2, "p2": 3, "k3": 4}
    for k, p in finding.params.items():
        for end in p["ci95"]:
            c = Camera.from_dict(found.to_dict())
            c.dist[idx[k]] = end
            half += abs(speed(c)[0] - v) / len(p["ci95"])
    return v, half


@pytest.mark.parametrize("name, dist", [("k2 only", [0.0, -0.30, 0, 0, 0]),
                                        ("k1 k2 p1", [-0.12, 0.05, 0.003, 0, 0])])
def test_lens_named_by_the_coefficients_that_carry_it(name, dist):
    true = lens_camera(dist)
    ctx = declared_ideal_calibration(true)
    f = lens_distortion.detect(ctx, LENS_CONF)
    want = {k for k, v in zip(("k1", "k2", "p1", "p2", "k3"), dist) if v}
    print(name, {k: (round(p["value"], 5), np.round(p["ci95"], 5).tolist()) for k, p in f.params.items()},
          f.evidence["residual_before"], f.evidence["residual_after"])
    assert f.claimed and set(f.params) == want, (f.params, f.evidence["test"]["chosen"])
    for k in want:
        assert inside(f.params[k], dist[("k1", "k2", "p1", "p2", "k3").index(k)]), (k, f.params[k])
    before = f.evidence["residual_before"]["reference_points_rms_px"]
    after = f.evidence["residual_after"]["reference_points_rms_px"]
    assert before > 3 * after and after < 2 * PICK_PX
    assert f.apply["distortion"] == f.evidence["test"]["chosen"]
    # the lens it chose measures the vehicle plane: a constant 8.4 m/s within its interval
    refs = ctx.calib["reference_points"]
    K = Camera(true.fx, true.fy, true.cx, true.cy, width=1280, height=720)
    found, _, _ = solve(np.array([r["world"] for r in refs]), np.array([r["px_used"] for r in refs]), SIZE, K, "pnp",
                        f.apply["distortion"])
    v, half = plane_speed(true, found, f)
    v_ideal, _ = plane_speed(true, ctx.cam, SimpleNamespace(params={}))
    print(f"speed {v:.4f} +- {half:.4f} m/s through the chosen lens, {v_ideal:.4f} through the declared ideal lens")
    assert abs(v - 8.4) <= half and abs(v - 8.4) < 0.003 * 8.4


def test_clean_lens_claims_nothing_and_few_points_are_not_identifiable():
    true = lens_camera([0, 0, 0, 0, 0])
    f = lens_distortion.detect(declared_ideal_calibration(true), LENS_CONF)
    assert not f.claimed and f.evidence["test"]["chosen"] == "none"
    few = lens_distortion.detect(declared_ideal_calibration(lens_camera([0, -0.3, 0, 0, 0]), n=5), LENS_CONF)
    assert not few.claimed and few.evidence["status"].startswith("not identifiable")


def test_a_lens_calibrate_chose_counts_with_the_ideal_lens_as_before():
    true = lens_camera([0.0, -0.30, 0, 0, 0])
    W = reference_points(true)
    px = true.project(W) + np.random.default_rng(4).normal(0, PICK_PX, (len(W), 2))
    cam, res, info = solve(W, px, SIZE, Camera(1100, 1100, 639.5, 359.5, width=1280, height=720), "pnp", "auto",
                           heldout_alpha=0.01)  # calibrate's own choice passes the held-out check too
    sel = info["distortion_selection"]
    std = dict(zip(info["free_parameters"], np.sqrt(np.diag(info["covariance"]))))
    calib = {"method": "pnp", "free_parameters": info["free_parameters"], "camera": cam.to_dict(),
             "rms_px": float(np.sqrt(np.mean(np.sum(res**2, 1)))), "notes": {"distortion_selection": sel},
             "parameter_std": std, "reference_points": []}
    f = lens_distortion.detect(SimpleNamespace(calib=calib, cam=cam, size=SIZE), LENS_CONF)
    assert sel["chosen"] == "k2" and f.claimed and set(f.params) == {"k2"} and inside(f.params["k2"], -0.30)
    assert f.evidence["residual_before"]["reference_points_rms_px"] > 3 * calib["rms_px"]
    assert lens_distortion.declared_rms_px(calib) == f.evidence["residual_before"]["reference_points_rms_px"]
    held = f.evidence["test"]["heldout"]
    assert held is sel["heldout"] and held["passed"] and held["p_value"] < 0.01 and held["points"] == len(W)
    assert held["press_declared_px2"] > 5 * held["press_chosen_px2"]


# --------------------------------------------------------------------------------------------
# frame timing (small CCTV renders)
# --------------------------------------------------------------------------------------------
def render_cctv(tmp, name, args):
    from samples.effect_cases import render

    return render(["cctv", *args], tmp / name)


def tracked(d):
    from vidrecon.pipeline import run

    if not (d / "out" / "tracks.csv").exists():
        run(d / "case.json", d / "out", stages=("calibrate", "track"), quiet=True)
    return d / "out"


def context(d):
    from vidrecon.effects.context import Context

    conf = dict(CONF, track_reference_points=False)
    return Context(conf, d / "case.json", tracked(d))


@pytest.fixture(scope="module")
def renders(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("forms")
    sys.path.insert(0, str(ROOT))
    # runs of 2 and 3 dropped source frames, and a drop (18) right before a duplicate (19)
    gaps = render_cctv(tmp, "gaps", ["--drop", "7,8,12,13,14,18", "--dup", "19"])
    jit = render_cctv(tmp, "jitter", ["--jitter", "0.2"])
    c = json.loads((jit / "case.json").read_text())
    c["fps"] = 25.0  # the case declares the nominal rate; the file's timestamps carry the jitter
    (jit / "case.json").write_text(json.dumps(c))
    return {"gaps": gaps, "jitter": jit}


def recorded_events(truth):
    src = truth["recorded_source_frames"]
    drops = [([k - 1, k], src[k] - src[k - 1] - 1) for k in range(1, len(src)) if src[k] - src[k - 1] > 1]
    dups = [k for k in range(1, len(src)) if src[k] == src[k - 1]]
    return drops, dups


def test_runs_of_drops_and_a_drop_next_to_a_duplicate(renders):
    from vidrecon.diagnose import main as diagnose

    d = renders["gaps"]
    truth = json.loads((d / "truth.json").read_text())
    drops, dups = recorded_events(truth)
    assert sorted(n for _, n in drops) == [1, 2, 3]
    diag = json.loads(Path(diagnose(None, d / "case.json", tracked(d))).read_text())
    ft = [e for e in diag["effects"] if e["name"] == "frame_timing"]
    assert [e["name"] for e in diag["effects"]] == ["frame_timing"], diag["effects"]
    p = ft[0]["params"]
    got = [(x["between_frames"], x["missing_frames"]) for x in p["dropped"]]
    print("drops", got, "truth", drops, "duplicates", p["duplicated_frames"], "truth", dups)
    assert got == drops and p["duplicated_frames"] == dups
    # the motion says so gap by gap: a BIC over the number of missing frames picks the same count
    assert all(x["bic_best_missing_frames"] == x["missing_frames"] and x["delta_bic_vs_none"] > 10
               for x in p["dropped"]), p["dropped"]
    ev = ft[0]["evidence"]
    assert ev["residual_after"]["track_rms_mm"] <= ev["residual_before"]["track_rms_mm"] / 3
    v, ci = diag["speed"]["final_mps"], diag["speed"]["final_ci95_mps"]
    print(f"speed {v:.4f} [{ci[0]:.4f}, {ci[1]:.4f}] m/s, truth {truth['speed_mps']}")
    assert abs(v - truth["speed_mps"]) <= 0.01 * truth["speed_mps"] and ci[0] <= truth["speed_mps"] <= ci[1]


def test_jittered_timestamps_are_the_clock(renders):
    d = renders["jitter"]
    truth = json.loads((d / "truth.json").read_text())
    ctx = context(d)
    # the clip's clock is the container's (jittered) timestamps, to the stamp resolution
    assert np.max(np.abs(ctx.clock.times_s - np.subtract(truth["t_s"], truth["t_s"][0]))) < 2e-5
    found = frame_timing.detect(ctx, TIMING_CONF)
    vfr = [f for f in found if "max_offset_from_nominal_ms" in f.params]
    assert vfr and vfr[0].claimed, [g.evidence.get("test") for g in found]
    f = vfr[0]
    # no drop, duplicate or rate change is made of the jitter
    assert [g for g in found if g.claimed] == [f], [(g.params, g.evidence.get("test")) for g in found]
    b, a = f.evidence["residual_before"]["track_rms_mm"], f.evidence["residual_after"]["track_rms_mm"]
    print(f"jitter: track residual {b:.2f} mm (evenly spaced) -> {a:.2f} mm (container timestamps)")
    assert a <= b / 3


def test_declared_fps_the_container_contradicts(renders, tmp_path):
    """The same clip declared at 20 fps (it was stamped at 25): claimed with the container's rate."""
    d = tmp_path / "fps20"
    tracked(renders["jitter"])
    shutil.copytree(renders["jitter"], d, ignore=shutil.ignore_patterns("out"))
    c = json.loads((d / "case.json").read_text())
    c["fps"] = 20.0
    (d / "case.json").write_text(json.dumps(c))
    shutil.copytree(renders["jitter"] / "out", d / "out")  # calibration and tracks do not depend on the fps
    ctx = context(d)
    f = frame_timing.container_rate(ctx, TIMING_CONF)
    assert f.claimed and abs(f.params["fps_true"]["value"] - 25.0) < 0.5 and f.apply["fps"] == f.params["fps_applied"]
    # a high-speed clip declared faster than its container, with no free body to say otherwise, stands
    ctx.case = SimpleNamespace(**{**vars(ctx.case), "fps": 250.0})
    assert not frame_timing.container_rate(ctx, TIMING_CONF).claimed


def test_a_clean_cctv_clip_claims_no_timing_or_lens_effect(tmp_path):
    d = tmp_path / "cctv"
    shutil.copytree(ROOT / "samples" / "cctv", d, ignore=shutil.ignore_patterns("out", "*.html", "*.png"))
    ctx = context(d)
    assert not [f for f in frame_timing.detect(ctx, TIMING_CONF) if f.claimed]
    f = lens_distortion.detect(ctx, LENS_CONF)
    assert f is None or not f.claimed


def test_clock_keeps_variable_timestamps_when_the_case_gives_the_nominal_rate():
    stamps = np.arange(30) / 30 + np.r_[0, np.random.default_rng(1).uniform(-0.2, 0.2, 29)] / 30
    avg = 29 / (stamps[-1] - stamps[0])  # what a container declares for it (its average rate)
    clk = Clock.from_stamps(stamps, avg, fps=30.0)
    assert np.allclose(clk.times_s, stamps - stamps[0], atol=1e-12)
    hs = Clock.from_stamps(np.arange(30) / 30, 30.0, fps=250.0)  # a high-speed clip: rescaled
    assert np.isclose(hs.times_s[-1], 29 / 250)
