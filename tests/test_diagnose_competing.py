"""Competing explanations weighed honestly (issue 22): a free body whose fall is off can be a wrong
frame rate, a body off its plane or a rolling shutter; diagnose uses the rest of the case (the
container's timestamps, a nominal focal length, plausible parameter sizes), lists the alternatives
with their BIC, and widens an ambiguous finding's intervals over them."""

import json
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

import toss_case  # noqa: E402

from vidrecon.camera import Camera  # noqa: E402
from vidrecon.config import load_defaults  # noqa: E402
from vidrecon.effects import Finding, ballistic, unexplained  # noqa: E402


@pytest.fixture(scope="module")
def toss(tmp_path_factory):
    from vidrecon.diagnose import main as diagnose

    case = toss_case.build(tmp_path_factory.mktemp("toss"))
    return json.loads(Path(diagnose(None, case, case.parent / "out")).read_text())


def test_ball_toss_declared_25_fps_is_frame_timing(toss):
    """The clip is 30 fps (its container says so), the case declares 25, the calibration is a scale
    bar (nominal focal length, a camera looking down by 8 deg): before the weighing diagnose named
    out_of_plane with a 1.56 m offset, 12.8 BIC ahead of the frame rate."""
    named = [e["name"] for e in toss["effects"]]
    assert named[0] == "frame_timing" and set(named) <= {"frame_timing", "unexplained"}, named
    # what the rate leaves (the frontal camera's wrong perspective, 0.7 px against 0.15 px of noise)
    # is reported, with its level, not absorbed
    assert all(e["params"]["level"] == "image" for e in toss["effects"] if e["name"] == "unexplained")
    ft = toss["effects"][0]
    assert ft["params"]["fps_applied"] == 30.0 and "container" in ft["params"]["fps_applied_from"]
    lo, hi = ft["params"]["fps_true"]["ci95"]
    assert lo <= 30.0 <= hi
    table = {r["effect"]: r for r in ft["evidence"]["test"]["alternatives_table"]}
    assert set(table) == {"frame_timing", "out_of_plane", "rolling_shutter"}
    assert all(np.isfinite(r["bic"]) for r in table.values())
    oop = table["out_of_plane"]
    assert not oop["admissible"] and any("nominal" in w for w in oop["why"])
    assert oop["prior_bic"] > 10  # a 1.5 m offset from the declared plane is implausible anyway
    assert table["frame_timing"]["prior_bic"] < 0  # the container agrees with the fall
    sp = toss["speed"]
    truth = toss_case.CART_MPS
    assert abs(sp["final_mps"] - truth) < 0.01 * truth, sp
    assert sp["final_ci95_mps"][0] <= truth <= sp["final_ci95_mps"][1]
    assert sp["declared_mps"] < 0.85 * truth  # 25 / 30 of it
    assert sp["headline"]["mps"] == sp["final_mps"] and "frame_timing" in sp["headline"]["source"]


def _finding(margin):
    table = [
        {"effect": "frame_timing", "alternative": "time", "weight": 0.7, "fps_implied": 30.0,
         "params": {"time_factor": {"value": 0.8333, "std": 0.002}}},
        {"effect": "out_of_plane", "alternative": "depth", "weight": 0.3, "fps_implied": 25.0,
         "params": {"offset_m": {"value": 0.4, "std": 0.02}, "velocity_mps": {"value": 0.1, "std": 0.01}}},
    ]
    p = {"fps_true": {"value": 30.0, "std": 0.1, "ci95": [29.8, 30.2]},
         "time_factor": {"value": 0.8333, "std": 0.002, "ci95": [0.8294, 0.8372]}}
    ev = {"test": {"alternatives_table": table, "ambiguous": margin < 6, "best": "time", "bic_margin": margin}}
    return Finding("frame_timing", "timing", p, ev)


def test_an_ambiguous_finding_spans_its_alternatives():
    f = _finding(1.7)
    ballistic.widen(f)
    lo, hi = f.params["fps_true"]["ci95"]
    assert lo < 25.5 and hi >= 30.2  # 30 % weight on "the declared 25 fps is right"
    assert f.params["fps_true"]["ci95_this_model"] == [29.8, 30.2]
    assert f.params["time_factor"]["ci95"][1] > 0.95  # spans the declared factor 1
    clear = _finding(20.0)
    ballistic.widen(clear)
    assert clear.params["fps_true"]["ci95"] == [29.8, 30.2]  # a clear winner keeps its interval


def test_ambiguous_speed_interval_spans_the_frame_rates():
    from vidrecon.diagnose import _average_speed

    sp = {"final_mps": 1.5, "final_ci95_mps": [1.49, 1.51]}
    _average_speed(sp, ballistic.speed_factors([_finding(1.7)]), 30.0)
    lo, hi = sp["final_ci95_mps"]
    assert lo < 1.25 * 1.01 and hi >= 1.51  # the speed if the 25 fps were right is inside
    assert sp["final_ci95_this_model_mps"] == [1.49, 1.51]


@pytest.mark.parametrize("r_true", [-1.2e-5, 1.2e-5])
def test_rolling_shutter_either_direction(r_true):
    """A free body seen row by row, bottom to top (r < 0) or top to bottom: the rolling alternative
    recovers r with its sign (the generator cannot render r < 0; this projects the flight itself)."""
    cam = Camera.look_at(1100, 1100, 639.5, 359.5, [0, -9, 1.2], [0, 0, 1.2], width=1280, height=720)
    t = np.arange(60) / 100.0
    rng = np.random.default_rng(3)
    P = lambda tau: np.column_stack([-0.5 + 1.5 * tau, np.zeros_like(tau), 0.5 + 5 * tau - 4.905 * tau**2])  # noqa
    uv = cam.project(P(t))
    for _ in range(5):  # row v is exposed r v later
        uv = cam.project(P(t + r_true * uv[:, 1]))
    uv = uv + rng.normal(0, 0.05, uv.shape)
    track = {"t": t, "u": uv[:, 0], "v": uv[:, 1], "frame": np.arange(60)}
    conf = load_defaults("diagnose")
    ff = ballistic.FreeFlight("ball", track, np.array([0, 1, 0, 0.0]), cam, 9.81, 0.01, 720, conf)
    assert ff.ok, ff.status
    cmp_ = ff.compare(10.0)
    r, sr = cmp_["rolling"]["fitted"]["s_per_row"]
    assert np.sign(r) == np.sign(r_true) and abs(r - r_true) < 4 * sr + 0.1 * abs(r_true)
    assert cmp_["rolling"]["earns"]


def _rising_flight(r_true, vy_mps, seed):
    """A ball thrown up and still rising at the end (the test bed's rolling-shutter flight: no apex in
    view), 46 frames at 100 fps, 0.04 px of noise; weighed as diagnose weighs it: (comparison, best, runner_up)."""
    cam = Camera.look_at(550, 550, 319.5, 179.5, [2, -7, 1.2], [2, 0, 1.2], width=640, height=360)
    t = np.arange(46) / 100.0
    P = lambda tau: np.column_stack([1.0 + 3.0 * tau, vy_mps * tau, 1.0 + 5 * tau - 4.905 * tau**2])  # noqa
    uv = cam.project(P(t))
    for _ in range(5):  # row v is exposed r v later
        uv = cam.project(P(t + r_true * uv[:, 1]))
    uv = uv + np.random.default_rng(seed).normal(0, 0.04, uv.shape)
    sd = np.full(uv.shape, 5e-4)
    track = {"t": t, "u": uv[:, 0], "v": uv[:, 1], "frame": np.arange(46), "u_std": sd[:, 0], "v_std": sd[:, 1]}
    conf = load_defaults("diagnose")
    ff = ballistic.FreeFlight("ball", track, np.array([0, 1, 0, 0.0]), cam, 9.81, 0.01, 360, conf)
    ctx = SimpleNamespace(conf=conf, calib={}, fps_used=100.0, clock=SimpleNamespace(container_fps=100.0),
                          size=(640, 360), dt_frame=0.01)
    cmp_ = ff.compare(10.0)
    ballistic.weigh(ctx, cmp_)
    ok = [a for a in ballistic.ALTERNATIVES if cmp_[a]["earns"] and cmp_[a]["admissible"]]
    best = min(ok, key=lambda a: cmp_[a]["score"]) if ok else None
    return cmp_, best, ballistic.runner_up(cmp_, best)


def test_the_declared_priors_weigh_what_the_data_cannot_tell():
    """A bottom-to-top read-out on a rising flight: a depth offset with a depth velocity fits it about
    as well (BIC margins -3.7 to +7 on these seeds; by BIC alone seed 0 was out_of_plane). Scored
    by their Occam factors under the declared priors (depth: 0.3 m, 3 m/s; read-out: up to one frame)
    the read-out is named on every seed; where the data alone do not separate them it stays ambiguous.
    A true depth velocity (2 m/s towards the camera, global shutter) is still out_of_plane."""
    data_margins = []
    for seed in range(5):
        cmp_, best, ru = _rising_flight(-2.4e-5, 0.0, seed)
        assert best == "rolling", (seed, ru)
        assert cmp_["depth"]["occam_bic"] > 2 * np.log(cmp_["depth"]["n_eff_compare"])  # a broad prior pays
        assert ru["ambiguous"] == (min(ru["bic_margin"], ru["bic_margin_data"]) < 6)
        data_margins.append(ru["bic_margin_data"])
        if ru["bic_margin_data"] < 0:  # the data alone preferred the depth: its interval weight says so
            assert cmp_["depth"]["weight_data"] > 0.5 > cmp_["depth"]["weight"]
            table = ballistic.alternatives_table(cmp_, 100.0, ru["data_ambiguous"])
            assert {r["alternative"]: r["weight_average"] for r in table}["depth"] == cmp_["depth"]["weight_data"]
    assert min(data_margins) < 0  # the data alone preferred the depth once: flagged, not hidden
    cmp_, best, ru = _rising_flight(0.0, -2.0, 0)
    assert best == "depth" and abs(cmp_["depth"]["fitted"]["velocity_mps"][0] + 2.0) < 0.05, ru
    cmp_, best, _ = _rising_flight(0.0, 0.0, 0)
    assert best is None  # nothing to explain: no alternative earns its place


def test_a_large_shapeless_residual_is_unexplained(monkeypatch):
    """Many times the floor with no trend, step or period (a burst of shake after an impact): it
    ends as `unexplained` with its level, never as "no effect found"."""
    rng = np.random.default_rng(0)
    t = np.arange(80) / 25.0
    r = np.where(t > 1.6, rng.normal(0, 1.5, 80), rng.normal(0, 0.02, 80))  # px
    monkeypatch.setattr(unexplained, "_series", lambda *a: [("static points, common u (frame mean)", "px", t, r)])
    conf = {**load_defaults("diagnose"), **load_defaults("diagnose")["unexplained"]}
    (f,) = unexplained.detect(None, conf)
    assert f.claimed and f.params["level"] == "image" and f.params["unit"] == "px"
    assert f.params["size_rms"] > 5 * conf["unexplained_floor_px"]
    quiet = rng.normal(0, 0.02, 80)
    monkeypatch.setattr(unexplained, "_series", lambda *a: [("static points, common u (frame mean)", "px", t, quiet)])
    assert unexplained.detect(None, conf) == []


def test_translating_camera_pose_per_frame():
    """A camera moving 0.25 m/s sideways (and turning a little), seen through 8 surveyed points:
    fit_poses recovers its centre frame by frame (parallax included); with 3 points, or all on one
    line, the pose is reported undetermined with the reason."""
    from vidrecon.effects.camera_motion import camera_centres, fit_poses

    rng = np.random.default_rng(2)
    world = {f"ref:p{i}": w for i, w in enumerate(np.array(
        [[0, 0, 0], [2, 0, 0], [4, 0, 0], [0, 2, 0], [4, 2, 0], [1, 1, 1.5], [3, 1, 2.0], [2, 3, 1.0]], float))}
    frames = np.arange(25)
    cams = [Camera.look_at(900, 900, 639.5, 359.5, [2 + 0.25 * k / 25, -8, 2], [2, 1, 0.5 + 0.002 * k],
                           width=1280, height=720) for k in frames]
    static = {n: {"frame": frames, "u": np.empty(25), "v": np.empty(25)} for n in world}
    for k, c in enumerate(cams):
        for n, w in world.items():
            static[n]["u"][k], static[n]["v"][k] = c.project(w[None])[0] + rng.normal(0, 0.1, 2)
    fp = fit_poses(cams[0], static, world, frames)
    assert not fp["undetermined"]
    C = camera_centres(fp["poses"])
    err = [np.linalg.norm(C[k] - cams[k].position) for k in frames]
    assert max(err) < 0.02, max(err)
    assert np.linalg.norm(C[24] - C[0]) == pytest.approx(0.24, abs=0.02)
    three = {n: static[n] for n in list(world)[:3]}  # three points on the line y = 0, z = 0
    fp3 = fit_poses(cams[0], three, world, frames)
    assert fp3["undetermined"] == list(frames) and "needs 4" in fp3["why"][0]
    line = {n: static[n] for n in list(world)[:3]}
    fpl = fit_poses(cams[0], line, world, frames, min_points=3)
    assert "line" in fpl["why"][0]


def test_translating_camera_is_found(tmp_path):
    """The cart case filmed by a camera walking sideways at 0.25 m/s (not declared; intrinsics and
    six surveyed points given): camera_motion is named in its translating form, the centre's path
    is the truth's, and the speed comes back from 1.25 (the camera's motion subtracted) to 1.5 m/s."""
    from vidrecon.diagnose import main as diagnose

    case = toss_case.build(tmp_path / "walk", declared_fps=30.0, camera_mps=0.25)
    diag = json.loads(Path(diagnose(None, case, case.parent / "out")).read_text())
    named = [e["name"] for e in diag["effects"] if e["name"] != "unexplained"]
    assert named == ["camera_motion"], diag["summary"]
    cm = diag["effects"][0]
    assert cm["params"]["form"].startswith("rotation and translation")
    move = np.array(cm["params"]["centre_move_m"])
    t = np.array(cm["params"]["pose_frames"]) / toss_case.FPS_TRUE
    assert np.abs(move[:, 0] - 0.25 * t).max() < 0.02 and np.abs(move[:, 1:]).max() < 0.03
    ev = cm["evidence"]
    assert ev["residual_after"]["static_points_rms_px"] < ev["residual_before"]["static_points_rms_px"] / 3
    sp, truth = diag["speed"], toss_case.CART_MPS
    assert sp["declared_mps"] < 0.9 * truth
    assert abs(sp["final_mps"] - truth) < 0.01 * truth and sp["final_ci95_mps"][0] <= truth <= sp["final_ci95_mps"][1]
