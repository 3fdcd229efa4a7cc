"""Calibration methods against exact synthetic projections and the bundled staged sample:
lens-model selection, pycolmap vs scipy, covariance vs Monte Carlo scatter, scale_bar, two_pair."""
import json

import numpy as np
import pytest

from tests.conftest import edit_case, truth
from vidrecon import frontal
from vidrecon.calibrate import main as calibrate
from vidrecon.calibrate import residual_pattern, world_error
from vidrecon.calibrate.solve import solve
from vidrecon.camera import Camera
from vidrecon.config import stage_config

SIZE = (1280, 720)


def staged_like(k1=0.0, k2=0.0, f=1100.0):
    return Camera.look_at(f, f, 639.5, 359.5, (2, -9, 1.5), (2, 0, 0.7), dist=[k1, k2, 0, 0, 0], width=1280, height=720)


def scene(cam, n, seed, coplanar=False):
    """n world points seen spread over the whole image: random pixels back-projected to random
    depths 6-16 m (or onto the ground z = 0 when coplanar)."""
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        p = rng.uniform([30, 30], [1250, 690])
        if coplanar:
            if p[1] < 420:
                continue
            out.append(cam.backproject_to_plane(p[None], [0, 0, 1, 0])[0])
        else:
            o, d = cam.rays(p[None])
            out.append(o + rng.uniform(6, 16) * d[0] / (d[0] @ cam.R[2]))
    return np.array(out)


def observe(cam, W, sigma, seed):
    return cam.project(W) + np.random.default_rng(seed).normal(0, sigma, (len(W), 2))


# --- lens model selection ---------------------------------------------------------------------------
@pytest.mark.parametrize("k1, expect", [(0.0, "none"), (-0.2, "k1")])
@pytest.mark.parametrize("known", [True, False])
def test_auto_distortion_finds_the_lens(k1, expect, known):
    true = staged_like(k1)
    W = scene(true, 16, 3)
    px = observe(true, W, 0.1, 4)
    K = Camera(1100, 1100, 639.5, 359.5, width=1280, height=720) if known else None
    cam, res, info = solve(W, px, SIZE, K, "auto", "auto")
    sel = info["distortion_selection"]
    assert sel["chosen"] == expect, sel
    assert abs(cam.dist[0] - k1) < 0.004 and cam.dist[1] == 0
    assert abs(cam.fx - 1100) < (0.5 if known else 5.0)
    assert np.linalg.norm(cam.position - true.position) < 0.01
    assert info["method"] == ("pnp" if known else "dlt")
    # both criteria are reported for every model fitted
    fitted = [c for c in sel["candidates"] if "rss_px2" in c]
    # forward selection: every single coefficient is tried first, then each one added to the one chosen
    one = {"k1", "k2", "k3", "p1", "p2"}
    assert fitted[0]["model"] == "none" and one <= {c["model"] for c in fitted} and all("bic" in c for c in fitted)
    assert all("p_value" in c for c in fitted if c.get("step"))
    if expect == "k1":
        assert {"k1k2", "k1k3", "k1p1", "k1p2"} <= {c["model"] for c in fitted}


def test_too_few_points_skip_richer_lens_models():
    true = staged_like(-0.2)
    W = scene(true, 7, 5)
    cam, res, info = solve(W, observe(true, W, 0.1, 6), SIZE, Camera(1100, 1100, 639.5, 359.5, width=1280, height=720),
                           "pnp", "auto")
    rows = {c["model"]: c for c in info["distortion_selection"]["candidates"]}
    assert "needs at least 8 points" in rows["k1k2"]["skipped"] and info["distortion_selection"]["chosen"] == "k1"


def test_unmodelled_distortion_shows_as_radial_trend():
    true = staged_like(-0.1)
    W = scene(true, 16, 7)
    px = observe(true, W, 0.05, 8)
    cam, res, info = solve(W, px, SIZE, Camera(1100, 1100, 639.5, 359.5, width=1280, height=720), "pnp", "none")
    pattern, warns = residual_pattern(cam, px, res, [f"p{i}" for i in range(16)], stage_config("calibrate"))
    assert pattern["verdict"] == "radial trend: unmodelled lens distortion", pattern
    assert any("residuals grow radially" in w for w in warns)


# --- pycolmap vs scipy ----------------------------------------------------------------------------
@pytest.mark.parametrize("distortion", ["k1", "k1k2"])
def test_pycolmap_refinement_matches_scipy(distortion):
    true = staged_like(-0.2, 0.03, f=1050.0)
    W = scene(true, 20, 9)
    px = observe(true, W, 0.2, 10)
    a, ra, ia = solve(W, px, SIZE, None, "dlt", distortion, refine_with="scipy")
    b, rb, ib = solve(W, px, SIZE, None, "dlt", distortion, refine_with="pycolmap")
    assert ib["refined_with"] == "pycolmap"
    print(f"scipy f {a.fx:.4f} k {a.dist[:2]}, pycolmap f {b.fx:.4f} k {b.dist[:2]}, truth f 1050 k [-0.2, 0.03]")
    assert abs(a.fx - b.fx) < 1e-3 and np.abs(a.dist - b.dist).max() < 1e-6
    assert np.linalg.norm(a.position - b.position) < 1e-6
    assert abs(np.sum(ra**2) - np.sum(rb**2)) < 1e-8 * np.sum(ra**2)
    # and both near the truth (0.2 px noise, 20 points)
    assert abs(b.fx - 1050) < 10 and abs(b.dist[0] + 0.2) < 0.02


# --- covariance ------------------------------------------------------------------------------------
def test_covariance_predicts_the_scatter_of_world_points():
    """The calibration's stated world error on the vehicle plane matches the scatter of repeated
    calibrations with fresh pick noise (Monte Carlo, 120 trials)."""
    true = staged_like(-0.2)
    W = scene(true, 10, 11)
    K = Camera(1100, 1100, 639.5, 359.5, width=1280, height=720)
    plane = [0, 1, 0, -0.85]
    P = np.array([[1.0, -0.85, 0.55]])
    p_px = true.project(P)[0]
    cam, res, info = solve(W, observe(true, W, 0.3, 0), SIZE, K, "pnp", "k1")
    std, rss, len_std = world_error(cam, info["covariance"], info["free_parameters"], p_px, plane)
    pts, lens = [], []
    for s in range(1, 121):
        c, _, _ = solve(W, observe(true, W, 0.3, s), SIZE, K, "pnp", "k1")
        q = c.backproject_to_plane(np.array([p_px, true.project(P + [1, 0, 0])[0]]), plane)
        pts.append(q[0])
        lens.append(np.linalg.norm(q[1] - q[0]))
    mc = np.std(pts, axis=0)
    print(f"stated std {1000 * std} mm, Monte Carlo {1000 * mc} mm; 1 m length {100 * len_std:.3f} % vs "
          f"{100 * np.std(lens):.3f} %")
    for i in (0, 2):  # X and Z (Y is fixed by the plane)
        assert 0.6 < std[i] / mc[i] < 1.6
    assert 0.6 < len_std / np.std(lens) < 1.6


# --- scale_bar -------------------------------------------------------------------------------------
def test_scale_bar_is_exact_when_the_plane_faces_the_camera():
    true = Camera.look_at(1100, 1100, 639.5, 359.5, (2, -9, 0.8), (2, 0, 0.8), width=1280, height=720)
    bar = np.array([[0.5, -0.85, 0.3], [1.5, -0.85, 0.5]])
    cam, info = frontal.scale_bar(bar, true.project(bar), ["s1", "s2"], [0, 1, 0, -0.85], SIZE, 1100.0, 639.5, 359.5)
    P = np.array([[4.0, -0.85, 1.1], [-1.5, -0.85, 0.1]])
    assert np.abs(cam.backproject_to_plane(true.project(P), [0, 1, 0, -0.85]) - P).max() < 1e-9
    assert np.linalg.norm(cam.position - true.position) < 1e-9  # with the true focal it is the true camera


@pytest.mark.parametrize("tilt_deg", [5.0, 10.0])
def test_scale_bar_tilt_error_is_as_stated(tilt_deg):
    """Camera pitched down by t: a vertical length near the bar comes out cos(t) short, as the
    report's assumption states (1 - cos t); horizontal lengths along the bar stay right."""
    t = np.radians(tilt_deg)
    c = np.array([2.0, -9.0, 0.8 + 8.15 * np.tan(t)])
    true = Camera.look_at(1100, 1100, 639.5, 359.5, c, (2, -0.85, 0.8), width=1280, height=720)
    bar = np.array([[1.5, -0.85, 0.8], [2.5, -0.85, 0.8]])
    cam, _ = frontal.scale_bar(bar, true.project(bar), ["s1", "s2"], [0, 1, 0, -0.85], SIZE, 1100.0, 639.5, 359.5)
    V = np.array([[2.0, -0.85, 0.7], [2.0, -0.85, 0.9]])
    q = cam.backproject_to_plane(true.project(V), [0, 1, 0, -0.85])
    measured = np.linalg.norm(q[1] - q[0])
    assert abs(measured / 0.2 - np.cos(t)) < 0.001, (measured / 0.2, np.cos(t))


def test_scale_bar_through_the_stage(staged_case_copy, tmp_path):
    """A 1 m stick held on the vehicle side (plane y = -0.85), picked exactly: the bundled staged
    camera is pitched 5 deg down, so vertical distances on the plane come out ~cos(5 deg) short."""
    cam_t = Camera.from_dict(truth("staged")["camera"])
    bar = np.array([[1.5, -0.85, 0.6], [2.5, -0.85, 0.6]])
    bpx = cam_t.project(bar)

    def edit(d):
        d["reference_points"] += [{"name": f"s{i + 1}", "world": bar[i].tolist(), "frame": 0, "px": bpx[i].tolist(),
                                   "refine": False} for i in range(2)]
        d["calibration"] = {"method": "scale_bar", "points": ["s1", "s2"]}
    edit_case(staged_case_copy, edit)
    c = json.loads(calibrate(None, staged_case_copy, tmp_path / "o").read_text())
    assert c["method"] == "scale_bar" and "fronto-parallel" in c["notes"]["assumption"]
    assert c["notes"]["plane_from"] == "the plane of the vehicle reference P0"
    assert abs(c["notes"]["scale_px_per_m"] - np.linalg.norm(bpx[1] - bpx[0])) < 1e-9
    assert any("track head" in w and "not the plane" in w for w in c["warnings"])
    cam = Camera.from_dict(c["camera"])
    V = np.array([[2.0, -0.85, 0.5], [2.0, -0.85, 0.7]])
    q = cam.backproject_to_plane(cam_t.project(V), [0, 1, 0, -0.85])
    ratio = np.linalg.norm(q[1] - q[0]) / 0.2
    pitch = np.arctan2(0.8, 9.0)  # the sample camera looks from z = 1.5 at z = 0.7, 9 m away
    print(f"vertical 0.2 m measured {ratio:.4f} x, cos(pitch) = {np.cos(pitch):.4f}")
    assert abs(ratio - np.cos(pitch)) < 0.004
    # the covariance comes from the picks (0.5 px each, clicked): a 1 m length is uncertain by
    # ~0.5 px * sqrt(2) / 137 px
    p0 = next(p for p in c["planes"] if p["track"] == "P0")
    assert 0.3 < p0["scale_std_pct"] < 0.8


# --- two_pair (seed 000 Appendix B) ---------------------------------------------------------------
def _two_pair_by_hand(px, lam):
    a1, a2, a3, a4 = px
    b1, b2 = a1 + lam * (a3 - a1), a2 + lam * (a4 - a2)
    return np.linalg.norm(b2 - b1)


@pytest.mark.parametrize("interp", ["linear", "projective"])
def test_two_pair_on_the_staged_sample(staged_case_copy, tmp_path, interp):
    t = truth("staged")
    cam_t = Camera.from_dict(t["camera"])
    edit_case(staged_case_copy, lambda d: d.__setitem__("calibration", {"method": "two_pair", "interpolation": interp}))
    c = json.loads(calibrate(None, staged_case_copy, tmp_path / "o").read_text())
    n = c["notes"]
    A = np.array([[0, 0, 0], [1, 0, 0], [0, 0.75, 0], [1, 0.75, 0.0]])
    lam = -0.85 / 0.75
    hand = _two_pair_by_hand(cam_t.project(A), lam)  # seed 000's construction on the exact projections
    true_scale = np.linalg.norm(np.diff(cam_t.project([[0, -0.85, 0], [1, -0.85, 0]]), axis=0))  # px per m at b1b2
    print(f"{interp}: scale {n['scale_px_per_m']:.3f} px/m, by hand (linear) {hand:.3f}, true at y=-0.85 "
          f"{true_scale:.3f}, other interpolation differs by {n['scale_difference_pct']:+.2f} %")
    assert abs(n["lambda"] - lam) < 1e-12 and n["plane_offset_m"] == pytest.approx(-0.85)
    if interp == "linear":
        assert abs(n["scale_px_per_m"] / hand - 1) < 0.002  # refined picks, ~0.1 px
        assert -2 < 100 * (n["scale_px_per_m"] / true_scale - 1) < -1  # linear extrapolation to y=-0.85: 1.5 % short
    else:
        assert abs(n["scale_px_per_m"] / true_scale - 1) < 0.002  # exact under perspective
    # tracked points: world displacement of P0 over the run vs truth
    cam = Camera.from_dict(c["camera"])
    P = np.array(t["points"]["P0"]["world"])
    Q = cam.backproject_to_plane(np.array(t["points"]["P0"]["px"]), [0, 1, 0, -0.85])
    err_pct = 100 * ((Q[-1, 0] - Q[0, 0]) / (P[-1, 0] - P[0, 0]) - 1)
    print(f"{interp}: P0 travel {P[-1, 0] - P[0, 0]:.3f} m measured with {err_pct:+.2f} % error")
    assert (1.5 < err_pct < 3) if interp == "linear" else (abs(err_pct) < 1.2)  # linear: metres 2 % long
    assert c["notes"]["focal_source"] == "case intrinsics"
    assert any(w.startswith("track head: its plane") for w in c["warnings"])  # the head is on another plane
    assert any(w.startswith("two_pair: carrying the scale") and "1.5" in w for w in c["warnings"]), c["warnings"]


def test_two_pair_focal_from_the_pairs():
    """Without intrinsics, the two pairs' image lengths (1 m at 9 and 9.75 m) give the focal length;
    with a level camera the projective construction then recovers the camera exactly, and the
    linear one (seed 000) puts it where the linearly extrapolated scale says."""
    true = Camera.look_at(1100, 1100, 639.5, 359.5, (0.5, -9, 1.5), (0.5, 0, 1.5), width=1280, height=720)
    A = np.array([[0, 0, 0], [1, 0, 0], [0, 0.75, 0], [1, 0.75, 0.0]])
    names = ["a1", "a2", "a3", "a4"]
    cam, info = frontal.two_pair(A, true.project(A), names, [0, 1, 0, -0.85], SIZE, None, 639.5, 359.5,
                                 interpolation="projective")
    assert abs(info["focal_px"] - 1100) < 1e-6 and info["focal_source"] == "from the two pairs' scales"
    assert np.linalg.norm(cam.position - true.position) < 1e-6
    cam, info = frontal.two_pair(A, true.project(A), names, [0, 1, 0, -0.85], SIZE, None, 639.5, 359.5)
    s0, s1 = 1100 / 9, 1100 / 9.75
    s_lin = s0 + (-0.85 / 0.75) * (s1 - s0)
    assert abs(info["scale_px_per_m"] - s_lin) < 1e-9
    assert abs(cam.position[1] - (-0.85 - 1100 / s_lin)) < 1e-9


def test_frontal_covariance_drives_motion_monte_carlo(staged_case_copy, tmp_path):
    """calibration.json of a scale-only method feeds motion's Monte Carlo: the sampled cameras'
    scatter of P0 matches the stated calibration error."""
    from vidrecon.uncertainty import calibration_samples

    edit_case(staged_case_copy, lambda d: d.__setitem__("calibration", {"method": "two_pair"}))
    c = json.loads(calibrate(None, staged_case_copy, tmp_path / "o").read_text())
    cams = calibration_samples(c, 400, 0)
    p0 = next(p for p in c["planes"] if p["track"] == "P0")
    px = np.array(json.loads(staged_case_copy.read_text())["track"][0]["px"])
    Q = np.array([k.backproject_to_plane(px[None], p0["plane"])[0] for k in cams])
    mc = 1000 * Q.std(axis=0)
    print(f"stated {np.round(p0['calibration_std_mm'], 2)} mm, sampled {np.round(mc, 2)} mm")
    assert np.allclose(mc[[0, 2]], np.array(p0["calibration_std_mm"])[[0, 2]], rtol=0.15)
