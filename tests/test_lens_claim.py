"""Issue 22: no false lens or `unexplained` claims on clean renders. The reference points of two
test-bed renders (samples/testbed, as calibrate refined them) where the old rules claimed what the
render does not have: clean seed 9 (no lens; k1 passed its in-sample F-test at p 1.2e-3) and
drop_next_to_dup seed 1 (no lens; the equidistant fisheye was chosen by BIC alone); and the
periodic shape's size near the Nyquist rate (clean seed 19)."""
from __future__ import annotations

import numpy as np

from vidrecon.calibrate.solve import heldout_test, solve
from vidrecon.camera import Camera
from vidrecon.effects import rms
from vidrecon.effects.unexplained import shapes

SIZE = (640, 360)
# clean seed 9 (staged, known intrinsics f 550 px, pnp): world m, refined picks px
CLEAN9_W = [[-1.5, -2.2, 0.0], [1.0, -2.2, 0.0], [3.5, -2.2, 0.0], [5.5, -2.2, 0.0], [0.0, -5.0, 0.0],
            [2.0, -5.0, 0.0], [4.0, -5.0, 0.0], [-2.6, 0.997, 1.3], [-2.6, 0.997, 1.8], [-2.6, 0.997, 2.3],
            [6.8, 0.997, 0.5], [6.8, 0.997, 1.0], [6.8, 0.997, 1.5], [6.8, 0.997, 2.0], [-6.0, 7.997, 4.3],
            [2.0, 7.997, 4.3], [10.0, 7.997, 4.3], [-3.0, 7.997, 3.0], [7.0, 7.997, 3.0], [-7.0, 7.997, 1.2],
            [11.0, 7.997, 1.2]]
CLEAN9_PX = [[41.37, 250.15], [240.03, 251.19], [439.07, 251.05], [598.58, 250.09], [52.36, 330.93],
             [319.34, 332.03], [586.65, 331.93], [66.51, 141.55], [65.215, 113.821], [64.139, 85.638],
             [583.339, 185.497], [582.755, 158.242], [583.763, 130.46], [584.727, 102.712], [55.53, 38.31],
             [319.72, 37.3], [582.53, 38.52], [155.61, 80.77], [483.32, 81.86], [28.58, 140.64], [610.78, 140.98]]
# drop_next_to_dup seed 1 (CCTV: focal length free, coplanar, homography)
DUP1_W = [[0.5, -0.6, 0.0], [0.5, 4.6, 0.0], [2.5, -0.6, 0.0], [2.5, 4.6, 0.0], [4.5, -0.6, 0.0], [4.5, 4.6, 0.0],
          [6.5, -0.6, 0.0], [6.5, 4.6, 0.0], [3.5, -3.0, 0.0]]
DUP1_PX = [[173.12, 239.01], [217.03, 138.45], [271.41, 240.69], [284.661, 137.439], [369.09, 240.96],
           [353.758, 137.602], [465.62, 239.72], [421.543, 137.614], [319.53, 325.93]]


def _known():
    return Camera(550, 550, 319.5, 179.5, width=640, height=360)


def test_a_lens_fitted_to_pick_errors_does_not_predict_held_out_points():
    """Clean seed 9: the in-sample selection takes k1 (F-test p < 0.01), but the points it was not
    fitted to are not predicted better (held-out p > 0.01); through a real k2 = -0.30 lens with the
    same 0.5 px pick noise the held-out test is unequivocal."""
    W, px = np.array(CLEAN9_W), np.array(CLEAN9_PX)
    cam, _, info = solve(W, px, SIZE, _known(), "pnp", "auto")
    sel = info["distortion_selection"]
    row = next(r for r in sel["candidates"] if r["model"] == sel["chosen"])
    assert sel["chosen"] == "k1" and row["p_value"] < 0.01  # the in-sample test alone would claim it
    ho = heldout_test(W, px, SIZE, _known(), "pnp", True, "none", "k1")
    assert ho["points"] == len(W) and ho["p_value"] > 0.01, ho
    lens = Camera(550, 550, 319.5, 179.5, width=640, height=360, dist=[0, -0.30, 0, 0, 0])
    lens.rvec, lens.tvec = cam.rvec.copy(), cam.tvec.copy()
    px_lens = lens.project(W) + np.random.default_rng(9).normal(0, 0.5, (len(W), 2))
    _, _, info_l = solve(W, px_lens, SIZE, _known(), "pnp", "auto")
    chosen = info_l["distortion_selection"]["chosen"]
    assert chosen != "none"
    ho_l = heldout_test(W, px_lens, SIZE, _known(), "pnp", True, "none", chosen)
    assert ho_l["p_value"] < 1e-3 and ho_l["press_declared_px2"] > 5 * ho_l["press_chosen_px2"], ho_l


def test_calibrates_own_lens_choice_must_predict_held_out_points():
    """A case that states no lens (calibrate's distortion auto, the held-out check at 0.01): on clean
    seed 9's points the k1 of the in-sample selection is rejected by the same leave-one-out test and
    the ideal lens is kept; through a real k2 = -0.30 lens the chosen lens passes it and stays."""
    W, px = np.array(CLEAN9_W), np.array(CLEAN9_PX)
    cam, res, info = solve(W, px, SIZE, _known(), "pnp", "auto", heldout_alpha=0.01)
    sel = info["distortion_selection"]
    assert sel["chosen"] == "none" and sel["chosen_in_sample"] == "k1", sel.get("heldout")
    assert not sel["heldout"]["passed"] and sel["heldout"]["p_value"] > 0.01
    assert sel["heldout"]["p_value"] == heldout_test(W, px, SIZE, _known(), "pnp", True, "none", "k1")["p_value"]
    assert not np.any(cam.dist) and info["distortion_model"] == "none"
    assert [r["model"] for r in sel["candidates"] if r["chosen"]] == ["none"]
    _, res0, _ = solve(W, px, SIZE, _known(), "pnp", "none")
    assert np.allclose(res, res0)
    truth = Camera(550, 550, 319.5, 179.5, width=640, height=360, dist=[0, -0.30, 0, 0, 0])
    truth.rvec, truth.tvec = cam.rvec.copy(), cam.tvec.copy()
    px_lens = truth.project(W) + np.random.default_rng(9).normal(0, 0.5, (len(W), 2))
    cam_l, _, info_l = solve(W, px_lens, SIZE, _known(), "pnp", "auto", heldout_alpha=0.01)
    sel_l = info_l["distortion_selection"]
    assert sel_l["chosen"] != "none" and "chosen_in_sample" not in sel_l
    assert sel_l["heldout"]["passed"] and sel_l["heldout"]["p_value"] < 1e-3
    assert abs(cam_l.dist[1] + 0.30) < 0.02


def test_the_fisheye_must_pass_the_coefficient_f_test():
    """drop_next_to_dup seed 1 (9 points, no lens): the fisheye's BIC is more than 2 below the ideal
    lens's (the old rule chose it: speed -3.1 %), but as one parameter its F-test against the ideal
    lens fails, as k1's did: no lens."""
    W, px = np.array(DUP1_W), np.array(DUP1_PX)
    _, _, info = solve(W, px, SIZE, None, "homography", "auto")
    sel = info["distortion_selection"]
    rows = {r["model"]: r for r in sel["candidates"] if "bic" in r}
    fe = rows["equidistant"]
    assert fe["bic"] < rows["none"]["bic"] - 2  # what BIC alone said
    assert not fe["earns_place"] and fe["p_value"] > fe["bonferroni_alpha"]
    assert rows["k1"]["p_value"] > rows["k1"]["bonferroni_alpha"]
    assert sel["chosen"] == "none"


def test_periodic_size_is_measured_at_the_samples():
    """Near the Nyquist rate the sinusoid's cosine and sine columns are nearly collinear: its size
    (RMS of the component at the samples) can never exceed the series' own RMS."""
    rng = np.random.default_rng(19)
    n, dt = 120, 0.004
    t = np.arange(n) * dt + rng.normal(0, 1e-6, n)  # timestamps a hair off the grid
    r = rng.normal(0, 0.4, n) + 0.2 * (-1.0) ** np.arange(n)  # alternating: period 2 dt
    found = {s[0]: s for s in shapes(t, r, 10.0)}
    _, _, _, size, p, _ = found["periodic"]
    assert abs(p["period_s"] - 2 * dt) < 1e-5
    assert size <= rms(r - r.mean()) + 1e-12  # was 0.50 against the series' 0.38
    assert abs(p["amplitude"] - np.sqrt(2) * size) < 1e-12
