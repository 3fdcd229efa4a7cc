"""Issue 22 forms outside the old library: the equidistant fisheye lens (Camera, calibrate's
selection by BIC against Brown), a translating camera's pose from tracks that keep their pick's
offset, motion's sample weights when the tracking repeats underrate the noise, and the rolling
read-out limit weighed with the read-out's interval."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from vidrecon.calibrate.solve import lens_form_weights, lens_forms, solve
from vidrecon.camera import Camera
from vidrecon.curves import fit_polynomial
from vidrecon.effects.camera_motion import camera_centres, fit_poses
from vidrecon.uncertainty import with_unrepeated_noise


def _scene(n=40, seed=0):
    rng = np.random.default_rng(seed)
    return rng, np.column_stack([rng.uniform(-6, 10, n), rng.uniform(-5, 8, n), rng.uniform(0, 5, n)])


def test_equidistant_camera_matches_opencv_fisheye():
    """Camera(lens="equidistant") projects as cv2.fisheye.projectPoints and undistorts back to the
    ideal normalised coordinates."""
    _, W = _scene()
    c = Camera.look_at(550, 550, 319.5, 179.5, (2, -9, 1.5), (2, 0, 0.7), dist=[0.02, -0.01, 0.003, 0, 0],
                       width=640, height=360)
    c.lens = "equidistant"
    px = c.project(W)
    ref, _ = cv2.fisheye.projectPoints(W.reshape(-1, 1, 3), c.rvec.reshape(3, 1), c.tvec.reshape(3, 1), c.K,
                                       c.dist[:4].reshape(4, 1))
    assert np.abs(ref.reshape(-1, 2) - px).max() < 1e-9
    pc = W @ c.R.T + c.tvec
    assert np.abs(c.undistort_normalized(px) - pc[:, :2] / pc[:, 2:3]).max() < 1e-12
    assert Camera.from_dict(c.to_dict()).lens == "equidistant"
    assert "lens" not in Camera(1, 1, 0, 0).to_dict()  # a Brown camera's dict is as before


@pytest.mark.parametrize("lens,expect", [("equidistant", "equidistant"), ("brown", "k1")])
def test_lens_selection_prefers_the_form_of_the_data(lens, expect):
    """Reference points seen through an equidistant fisheye are calibrated as `equidistant`
    (lower BIC than any Brown model); through a Brown k1 = -0.2 lens the Brown k1 stays."""
    rng, W = _scene()
    true = Camera.look_at(550, 550, 319.5, 179.5, (2, -9, 1.5), (2, 0, 0.7),
                          dist=[-0.2, 0, 0, 0, 0] if lens == "brown" else None, width=640, height=360)
    true.lens = lens
    px = true.project(W) + rng.normal(0, 0.3, (len(W), 2))
    known = Camera(550, 550, 319.5, 179.5, width=640, height=360)
    cam, res, info = solve(W, px, (640, 360), known, "pnp", "auto")
    sel = info["distortion_selection"]
    assert sel["chosen"] == expect, [(r["model"], r.get("bic")) for r in sel["candidates"]]
    assert cam.lens == lens
    assert np.sqrt(np.mean(res**2)) < 0.4
    assert any(r["model"] == "equidistant" for r in sel["candidates"])


def test_pose_per_frame_takes_off_the_pick_offset():
    """Tracks that follow a pick's patch keep the pick's error (0.7 px) in every frame: with the
    offsets taken off, the per-frame pose leaves the tracking noise (0.03 px) and the translating
    camera's centre is recovered to < 1 cm; left in, the offsets stay in the residual (what the
    effect reports as "after")."""
    rng = np.random.default_rng(3)
    world = {f"ref:p{i}": w for i, w in enumerate(np.array(
        [[0, 0, 0], [2, 0, 0], [4, 0, 0], [0, 2, 0], [4, 2, 0], [1, 1, 1.5], [3, 1, 2.0], [2, 3, 1.0]], float))}
    frames = np.arange(25)
    cams = [Camera.look_at(900, 900, 639.5, 359.5, [2 + 0.25 * k / 25, -8, 2], [2, 1, 0.5], width=1280, height=720)
            for k in frames]
    offsets = {n: rng.normal(0, 0.7, 2) for n in world}
    static = {n: {"frame": frames, "u": np.empty(25), "v": np.empty(25)} for n in world}
    for k, c in enumerate(cams):
        for n, w in world.items():
            static[n]["u"][k], static[n]["v"][k] = c.project(w[None])[0] + offsets[n] + rng.normal(0, 0.03, 2)
    rms, err = {}, {}
    for label, off in (("with", offsets), ("without", None)):
        fp = fit_poses(cams[0], static, world, frames, offsets=off)
        C = camera_centres(fp["poses"])
        err[label] = max(np.linalg.norm((C[k] - C[0]) - (cams[k].position - cams[0].position)) for k in frames)
        rms[label] = float(np.sqrt(np.mean(fp["residual_px"] ** 2)))
    assert rms["with"] < 0.05 and rms["without"] > 0.3, rms
    assert err["with"] < 0.01, err


def test_weights_from_few_repeats_do_not_set_the_curve():
    """Samples with uniform noise 1 mm whose 3-repeat spread is tiny and varies (some near 0):
    weights 1/s^2 alone scatter the fitted slope several times more than the weights with the
    unrepeated noise added (which are near uniform)."""
    rng = np.random.default_rng(5)
    t = np.arange(80) / 250.0
    slopes = {"repeats": [], "with": []}
    for _ in range(60):
        y = 8.4 * t + rng.normal(0, 1e-3, len(t))
        s = 1e-5 * rng.chisquare(2, len(t)) ** 0.5 + 1e-9
        w0 = np.ones_like(t)
        fit0 = fit_polynomial(t, y, w0, 3)
        s2 = with_unrepeated_noise(s, fit0)
        assert np.ptp(s2) / np.mean(s2) < 0.01
        for key, sig in (("repeats", s), ("with", s2)):
            w = 1 / sig**2
            slopes[key].append(fit_polynomial(t, y, w / w.mean(), 3)(np.array([0.08]), 1)[0])
    sd = {k: np.std(v) for k, v in slopes.items()}
    assert sd["repeats"] > 2 * sd["with"], sd


@pytest.mark.parametrize("std, admissible", [(0.2e-5, True), (0.02e-5, False)])
def test_rolling_readout_limit_uses_its_interval(std, admissible):
    """A fitted read-out of 1.06 frame periods (limit 1.0) is ruled out only when its 95 % interval
    stays above the limit: with r = -2.94e-5 +/- 2e-6 s/row (360 rows, 100 fps) it stays admissible,
    with +/- 2e-7 it does not."""
    from types import SimpleNamespace

    from vidrecon.config import stage_config
    from vidrecon.effects.ballistic import weigh

    ctx = SimpleNamespace(conf=stage_config("diagnose"), calib={"notes": {}}, fps_used=100.0,
                          clock=SimpleNamespace(container_fps=100.0), size=(640, 360), dt_frame=0.01)
    cmp_ = {"depth": {"fitted": {"offset_m": (0.0, 0.1), "velocity_mps": (0.0, 0.1)}, "bic": 0.0, "earns": True},
            "time": {"fitted": {"time_factor": (1.0, 0.01)}, "bic": 0.0, "earns": True},
            "rolling": {"fitted": {"s_per_row": (-2.94e-5, std)}, "bic": -20.0, "earns": True}}
    weigh(ctx, cmp_)
    assert cmp_["rolling"]["admissible"] is admissible
    assert "1.06 frame periods" in cmp_["rolling"]["why"][0]
    assert (cmp_["rolling"]["weight"] > 0.9) is admissible


def test_lens_forms_weigh_the_forms_the_data_allow():
    """A k1 = -0.2 lens seen on 40 points with 0.3 px pick noise: the ideal lens is rejected by far
    (no weight), the chosen k1 comes first, the weights are exp(-dBIC / 2) over the forms within the
    margin, and each form's camera is that form solved from the same picks (its own residual)."""
    rng, W = _scene()
    true = Camera.look_at(550, 550, 319.5, 179.5, (2, -9, 1.5), (2, 0, 0.7), dist=[-0.2, 0, 0, 0, 0],
                          width=640, height=360)
    px = true.project(W) + rng.normal(0, 0.3, (len(W), 2))
    known = Camera(550, 550, 319.5, 179.5, width=640, height=360)
    _, _, info = solve(W, px, (640, 360), known, "pnp", "auto")
    sel = info["distortion_selection"]
    table, chosen = sel["candidates"], sel["chosen"]
    rows = lens_form_weights(table, chosen, 10.0)
    assert rows[0]["model"] == chosen == "k1" and rows[0]["chosen"]
    assert "none" not in {r["model"] for r in rows}  # thousands of BIC behind
    assert sum(r["weight"] for r in rows) == pytest.approx(1.0)
    bic = {r["model"]: r["bic"] for r in table if "bic" in r}
    b0 = min(bic.values())
    assert all(r["delta_bic"] <= 10.0 for r in rows if not r["chosen"])
    for a in rows:
        for b in rows:
            assert a["weight"] / b["weight"] == pytest.approx(np.exp(-0.5 * (bic[a["model"]] - bic[b["model"]])))
    assert {r["model"] for r in rows} == {m for m, b in bic.items() if b - b0 <= 10.0} | {chosen}
    forms = lens_forms(W, px, (640, 360), known, "pnp", True, table, chosen, 10.0)
    assert forms["chosen"] == "k1" and len(forms["forms"]) == len(rows) >= 2
    for f in forms["forms"][1:]:
        cam = Camera.from_dict(f["camera"])
        rms = np.sqrt(np.mean(np.sum((cam.project(W) - px) ** 2, axis=1)))
        assert rms == pytest.approx(f["rms_px"], rel=1e-6)
        assert len(f["covariance"]["names"]) == len(f["covariance"]["matrix"])
    # a margin nothing else is within leaves the chosen form alone: no averaging
    assert lens_forms(W, px, (640, 360), known, "pnp", True, table, chosen, -1.0) == {}
