"""Stage `motion` on rendered samples against their ground truth: model selection, speed at
impact and along the clip, check points, prescribed-motion table, repeated-tracking columns,
braking, and the gravity check exposing a wrong container frame rate."""
import csv
import json
import re
import shutil

import numpy as np
import pytest

from tests.conftest import truth
from vidrecon.camera import Camera
from vidrecon.config import stage_config
from vidrecon.curves import evaluate_curve
from vidrecon.motion import main as motion


def _motion(d):
    return json.loads((d / "motion.json").read_text())


def test_staged_constant_speed_within_0_3_percent(staged_run):
    t = truth("staged")
    m = _motion(staged_run)
    v, vt = m["speed_at_impact_mps"], t["speed_at_impact_mps"]
    lo, hi = m["speed_ci95_mps"]
    print(f"staged speed {v:.4f} vs {vt:.4f} m/s ({100 * (v / vt - 1):+.3f} %), 95% [{lo:.4f}, {hi:.4f}], "
          f"model {m['curves']['x']['label']}")
    assert abs(v / vt - 1) <= 0.003
    assert lo <= vt <= hi
    u = m["speed_uncertainty"]
    assert u["std_mps"] ** 2 == pytest.approx(sum(u[k] ** 2 for k in ("tracking_fit_std_mps", "calibration_std_mps",
                                                                      "pick_std_mps",
                                                                       "plane_std_mps", "model_selection_std_mps")),
                                              rel=1e-9)
    assert u["pick_std_mps"] == 0.0  # quadrant targets are located by their saddle point, not by the pick
    sel = m["curves"]["x"]["selection"]
    assert sel["winner"] == m["curves"]["x"]["label"] and sel["margin"] > 0
    assert all("speed_at_impact_mps" in r and "cv_rms" in r and "weight" in r for r in sel["scores"])


def test_speed_series_and_motion_table(staged_run):
    t = truth("staged")
    m = _motion(staged_run)
    s = m["speed_series"]
    assert len(s["frame"]) == t["frames"] == len(s["speed_mps"])
    i = s["frame"].index(t["impact_frame"])
    assert s["speed_mps"][i] == pytest.approx(m["speed_at_impact_mps"], rel=1e-12)
    assert all(lo < v < hi for lo, v, hi in zip(s["ci95_lo"], s["speed_mps"], s["ci95_hi"]))
    # speed at every frame against the truth (constant-speed sample: dX/dt of P0 ~ 8.4 m/s)
    w = np.array(t["points"]["P0"]["world"])
    v_true = np.gradient(w[:, 0], np.array(t["t_s"]))
    err = np.array(s["speed_mps"]) - v_true
    assert np.sqrt(np.mean(err[5:-5] ** 2)) < 0.02
    with open(staged_run / "vehicle_motion.csv") as fh:
        rows = list(csv.DictReader(ln for ln in fh if not ln.startswith("#")))
    ts = np.array([float(r["t_s"]) for r in rows])
    assert np.allclose(np.diff(ts), 0.001, atol=1e-6) and ts[-1] == pytest.approx(t["t_s"][-1], abs=1e-3)
    x = np.array([float(r["x_m"]) for r in rows])
    pitch = np.array([float(r["pitch_rad"]) for r in rows])
    assert np.abs(x - np.interp(ts, t["t_s"], w[:, 0])).max() < 2e-3
    assert np.degrees(pitch) == pytest.approx(evaluate_curve(m["curves"]["pitch"], ts),
                                              abs=1e-6)  # same model as motion.json
    assert np.abs(np.degrees(pitch) - np.interp(ts, t["t_s"], np.degrees(t["vehicle"]["pitch_rad"]))).max() < 0.1


def test_check_points_predicted_from_reference_and_pitch(staged_run):
    m = _motion(staged_run)
    q1 = m["check_points"]["Q1"]
    print("Q1 check point:", q1["rms_mm"], q1["max_mm"], "z if pitch ignored", q1["rms_without_pitch_mm"])
    assert q1["rms_mm"]["x"] < 1.0 and q1["rms_mm"]["z"] < 1.0 and max(q1["max_mm"].values()) < 3.0
    assert q1["rms_without_pitch_mm"]["z"] > 3 * q1["rms_mm"]["z"]  # the pitch fit explains Q1's vertical motion
    assert set(m["check_points"]) == {"Q1", "Q2"}  # every check point reported, tracked or not


def _copy_outputs(src, dst):
    dst.mkdir(parents=True, exist_ok=True)
    for f in ("calibration.json", "tracks.csv"):
        shutil.copy(src / f, dst / f)
    return dst


def test_paper_mode_uses_seed000_degrees(staged_run, tmp_path):
    from tests.conftest import ROOT

    out = _copy_outputs(staged_run, tmp_path)
    conf = stage_config("motion", {}, {"motion": {"selection": "paper"}})
    m = json.loads(motion(conf, ROOT / "samples/staged/case.json", out).read_text())
    assert [m["curves"][k]["degree"] for k in ("x", "z", "pitch")] == [3, 9, 4]
    assert [m["curves"][k]["model"] for k in ("x", "z", "pitch")] == ["polynomial"] * 3
    assert len(m["curves"]["x"]["coef"]) == 4 and len(m["curves"]["z"]["selection"]["scores"]) > 5


def test_repeated_tracking_columns_set_the_noise(staged_run, tmp_path):
    """With u_std/v_std columns (repeated tracking) the tracking uncertainty follows them."""
    from tests.conftest import ROOT

    out = _copy_outputs(staged_run, tmp_path)
    lines = (staged_run / "tracks.csv").read_text().splitlines()
    body = [ln for ln in lines if not ln.startswith("#")]
    new = (
        [ln for ln in lines if ln.startswith("#")]
        + [body[0] + ",u_std,v_std,n_runs"]
        + [ln + ",1.0,1.0,3" for ln in body[1:]]
    )
    (out / "tracks.csv").write_text("\n".join(new) + "\n")
    m = json.loads(motion(None, ROOT / "samples/staged/case.json", out).read_text())
    base = _motion(staged_run)
    assert m["curves"]["x"]["noise"]["source"] == "repeated tracking"
    # 1 px of tracking scatter is ~50x the residual scatter of these tracks: the interval widens accordingly
    assert m["speed_uncertainty"]["tracking_fit_std_mps"] > 10 * base["speed_uncertainty"]["tracking_fit_std_mps"]
    assert abs(m["speed_at_impact_mps"] - base["speed_at_impact_mps"]) < 0.01


# --------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def gravity_sample(tmp_path_factory):
    """Staged render at 100 fps (60 frames, impact at frame 10) with braking 10 ms after impact and a
    part knocked off at impact (free flight), written in a container that declares 25 fps."""
    from samples.generate import StagedSpec, render_staged
    from vidrecon.pipeline import run

    root = tmp_path_factory.mktemp("gravity")
    spec = StagedSpec(frames=60, fps=100.0, impact_frame=10, debris=True, brake_after_impact_s=0.01, container_fps=25.0,
                      seed=3)
    render_staged(spec, root / "sample", progress=False)
    case = json.loads((root / "sample/case.json").read_text())
    assert "fps" not in case  # the user did not know: the container's 25 fps is used
    run(root / "sample/case.json", root / "wrong", stages=("calibrate", "track", "motion"), quiet=True)
    case["fps"] = 100.0
    (root / "sample/case_fps.json").write_text(json.dumps(case))
    run(root / "sample/case_fps.json", root / "right", stages=("calibrate", "track", "motion"), quiet=True)
    return root


def test_gravity_check_flags_wrong_container_fps(gravity_sample):
    m = _motion(gravity_sample / "wrong")
    g = m["gravity_check"]["debris"]
    print(f"wrong fps: g ratio {g['ratio']:.5f} (expected (25/100)^2 = 0.0625), implied fps "
          f"{g['implied_fps_if_scale_right']:.2f}")
    assert g["flagged"] and g["ratio"] == pytest.approx((25 / 100) ** 2, rel=0.02)
    assert g["implied_fps_if_scale_right"] == pytest.approx(100.0, rel=0.01)
    w = next(w for w in m["warnings"] if "gravity check failed for 'debris'" in w)
    # the likely cause named: the frame rate, with the fps that makes g = 9.81 (the render's 100 fps)
    assert "Likely cause: the frame rate" in w and "the case declares no fps" in w
    assert float(re.search(r"needs ([0-9.]+) fps", w).group(1)) == pytest.approx(100.0, rel=0.01)


def test_gravity_check_passes_and_braking_speed_with_right_fps(gravity_sample):
    m = _motion(gravity_sample / "right")
    t = json.loads((gravity_sample / "sample/truth.json").read_text())
    g = m["gravity_check"]["debris"]
    v, vt = m["speed_at_impact_mps"], t["speed_at_impact_mps"]
    print(f"right fps: g ratio {g['ratio']:.5f} 95% {np.round(g['ratio_ci95'], 5).tolist()}; braking speed {v:.4f} vs "
          f"{vt:.4f} ({100 * (v / vt - 1):+.3f} %), model {m['curves']['x']['label']}, onset "
          f"{m['curves']['x'].get('onset_s')}")
    assert not g["flagged"] and abs(g["ratio"] - 1) < 0.01
    from vidrecon.pipeline import summary

    assert g["message"].startswith("gravity check passed for 'debris'") and g["message"] in summary(
        gravity_sample / "right")  # the console shows a check that passed, too
    assert abs(g["release_s"] - 0.1) < 0.005
    assert m["curves"]["x"]["label"] == "braking" and abs(m["curves"]["x"]["onset_s"] - 0.11) < 0.005
    assert abs(m["curves"]["x"]["coef"][2] - 7.0) < 0.2  # deceleration m/s^2
    assert abs(v / vt - 1) <= 0.005
    fb = m["free_bodies"]["debris"]["curves"]["z"]
    assert fb["model"] == "free_flight"


def test_long_track_path_gives_the_dense_results(staged_run, tmp_path, monkeypatch):
    """A track longer than DENSE_MAX_SAMPLES never forms n x n matrices (structured noise
    covariances, banded spline influence, draws back-projected when read, influence rows in
    blocks): on the staged sample with the limit lowered, motion.json's numbers are the dense ones."""
    import vidrecon.curves as cv
    import vidrecon.uncertainty as un
    from tests.conftest import ROOT

    out = tmp_path / "out"
    out.mkdir()
    for f in ("calibration.json", "tracks.csv", "tracks.meta.json", "tracks_lost.csv"):
        if (staged_run / f).exists():
            shutil.copy(staged_run / f, out / f)
    dense = _motion(staged_run)
    monkeypatch.setattr(cv, "DENSE_MAX_SAMPLES", 20)
    monkeypatch.setattr(un, "DENSE_MAX_SAMPLES", 20)
    monkeypatch.setattr(cv, "_ROW_BLOCK", 32)
    lean = json.loads(motion(None, ROOT / "samples/staged/case.json", out).read_text())
    for k in ("speed_mps", "speed_ci95_mps"):
        assert np.allclose(lean[k], dense[k], rtol=1e-9, atol=0), k
    for k in ("speed_mps", "std", "ci95_lo", "ci95_hi"):
        assert np.allclose(lean["speed_series"][k], dense["speed_series"][k], rtol=1e-7, atol=1e-12), k
    for k, u in dense["speed_uncertainty"].items():
        if isinstance(u, float):
            assert lean["speed_uncertainty"][k] == pytest.approx(u, rel=1e-7, abs=1e-12), k
    for c in ("x", "z", "pitch"):
        a, b = lean["curves"][c]["selection"]["scores"], dense["curves"][c]["selection"]["scores"]
        assert [r["label"] for r in a] == [r["label"] for r in b]
        assert np.allclose([r["n_params"] for r in a], [r["n_params"] for r in b], rtol=1e-6)
        assert lean["curves"][c]["label"] == dense["curves"][c]["label"]


def test_speed_interval_spans_the_lens_forms(staged_run, tmp_path):
    """calibration.json `lens_forms` (a lens form chosen from the data): each form's speed is the speed
    a motion run with that form's camera gives (the linear propagation against a full re-run), and
    the interval spans the mixture of the forms; without lens_forms the interval is the chosen form's."""
    from tests.conftest import ROOT

    base = _motion(staged_run)
    cal = json.loads((staged_run / "calibration.json").read_text())
    c = Camera.from_dict(cal["camera"])
    alt = Camera(c.fx, c.fy, c.cx, c.cy, dist=c.dist, rvec=c.rvec, tvec=1.01 * c.tvec, width=c.width,
                 height=c.height).to_dict()  # a camera 1 % further: the speed ~1 % higher
    cov = cal["covariance"]
    forms = [{"model": "none", "weight": 0.5, "delta_bic": 0.0, "chosen": True, "rms_px": cal["rms_px"]},
             {"model": "k1", "weight": 0.5, "delta_bic": 0.0, "chosen": False, "rms_px": cal["rms_px"],
              "camera": alt, "covariance": cov}]
    out = _copy_outputs(staged_run, tmp_path / "forms")
    (out / "calibration.json").write_text(json.dumps({**cal, "lens_forms": {"chosen": "none", "forms": forms}}))
    conf = stage_config("motion", {}, {"motion": {"calibration_mc_samples": 20}})  # a few draws: seconds
    m = json.loads(motion(conf, ROOT / "samples/staged/case.json", out).read_text())
    plain = json.loads(motion(conf, ROOT / "samples/staged/case.json", _copy_outputs(staged_run, tmp_path / "p"))
                       .read_text())
    other = _copy_outputs(staged_run, tmp_path / "alt")
    (other / "calibration.json").write_text(json.dumps({**cal, "camera": alt}))
    m_alt = json.loads(motion(conf, ROOT / "samples/staged/case.json", other).read_text())
    v, v_alt = base["speed_at_impact_mps"], m_alt["speed_at_impact_mps"]
    lf = m["speed_uncertainty"]["lens_forms"]
    got = {f["model"]: f for f in lf["forms"]}
    assert m["speed_at_impact_mps"] == pytest.approx(v, rel=1e-12)  # the speed stays the chosen form's
    assert got["none"]["value_mps"] == pytest.approx(v, rel=1e-12)
    assert abs(v_alt / v - 1) > 0.005
    assert got["k1"]["value_mps"] == pytest.approx(v_alt, rel=2e-4)  # the propagation matches the re-run
    lo, hi = m["speed_ci95_mps"]
    assert lf["ci95_this_lens_mps"] == pytest.approx(plain["speed_ci95_mps"], rel=1e-12)
    assert "lens_forms" not in plain["speed_uncertainty"]
    assert lo <= min(v, v_alt) and hi >= max(v, v_alt) and hi > plain["speed_ci95_mps"][1]
    assert lf["mean_mps"] == pytest.approx(0.5 * (v + got["k1"]["value_mps"]), rel=1e-12)
