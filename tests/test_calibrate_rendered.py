"""Issue 3 acceptance on rendered samples: a staged test through a barrel lens (k1 = -0.2) whose
distortion the tool must find by itself, and a CCTV view with only 8 coplanar ground points."""
import json
import shutil

import numpy as np
import pytest

from tests.conftest import ROOT, edit_case, truth
from vidrecon.calibrate import main as calibrate
from vidrecon.camera import Camera

MARKERS = ["P0", "P1", "P2", "Q1", "Q2"]


@pytest.fixture(scope="session")
def barrel_staged(tmp_path_factory):
    """Staged sample, k1 = -0.2, 21 reference points (floor, two poles, far wall, near floor:
    non-coplanar, reaching the image corners), 8 frames; the case gives fx, fy, cx, cy but
    neither `dist` nor calibration.distortion. Calibrated (defaults) and tracked once."""
    from samples.generate import StagedSpec, render_staged
    from vidrecon.track import main as track

    d = tmp_path_factory.mktemp("barrel")
    render_staged(StagedSpec(k1=-0.2, frames=8, extra_refs=True, case_distortion=None), d, progress=False)
    # The vehicle moves ~4 px per frame; the tracker's default first-step search (60 px) reaches the
    # identical target Q2 45 px from P2 and can take it for P2 (NCC 0.94 vs 0.92 through the lens):
    # a per-case tracking setting a user of 250 fps footage would make. Calibration is unaffected.
    edit_case(d / "case.json", lambda c: c.__setitem__("config", {"track": {"search_first_px": 20}}))
    out = d / "out"
    calibrate(None, d / "case.json", out)
    track(None, d / "case.json", out)
    return d, out


@pytest.mark.slow
def test_barrel_lens_found_and_vehicle_plane_within_3mm(barrel_staged):
    from vidrecon.rundir import RunDir

    d, out = barrel_staged
    case = json.loads((d / "case.json").read_text())
    assert "dist" not in case["camera"] and "calibration" not in case and len(case["reference_points"]) >= 10
    c = json.loads((out / "calibration.json").read_text())
    t = json.loads((d / "truth.json").read_text())
    sel = c["notes"]["distortion_selection"]
    assert sel["chosen"] == "k1", sel
    assert sel["heldout"]["passed"] and sel["heldout"]["points"] == len(c["reference_points"])  # the stage's check
    k1 = c["camera"]["dist"][0]
    assert abs(k1 + 0.2) < 0.002, k1
    # world error of the tracked markers on the vehicle plane, every frame, against truth
    tr = RunDir(out).read_tracks()
    errs = []
    for n in MARKERS:
        r = tr[n]
        assert len(r["frame"]) == t["frames"], n
        W = np.array(t["points"][n]["world"])[r["frame"]]
        errs.append(np.column_stack([r["x"], r["y"], r["z"]]) - W)
    e = np.concatenate(errs)
    rms_mm = 1000 * np.sqrt(np.mean(np.sum(e**2, axis=1)))
    # the calibration alone: exact marker pixels back-projected through the estimated camera
    cam = Camera.from_dict(c["camera"])
    cal = np.concatenate([cam.backproject_to_plane(np.array(t["points"][n]["px"]), [0, 1, 0, -0.85])
                          - np.array(t["points"][n]["world"]) for n in MARKERS])
    cal_mm = 1000 * np.sqrt(np.mean(np.sum(cal**2, axis=1)))
    stated = np.sqrt(np.mean([p["calibration_mm"] ** 2 for p in c["planes"] if p["track"] in MARKERS]))
    print(f"selection {[(r['model'], r.get('p_value')) for r in sel['candidates']]}")
    print(f"k1 {k1:.5f} (truth -0.2), RMS {c['rms_px']:.3f} px; vehicle-plane world error RMS {rms_mm:.2f} mm tracked, "
          f"{cal_mm:.2f} mm from the calibration alone (stated {stated:.2f} mm)")
    assert rms_mm <= 3.0
    assert cal_mm < 3 * stated + 0.2


@pytest.mark.slow
def test_barrel_lens_pycolmap_agrees_with_scipy(barrel_staged, tmp_path):
    d, out = barrel_staged
    for f in ("video.mp4", "case.json"):
        (tmp_path / f).symlink_to(d / f) if f == "video.mp4" else shutil.copy(d / f, tmp_path / f)
    edit_case(tmp_path / "case.json", lambda c: c.__setitem__("calibration", {"refine": "pycolmap"}))
    a = json.loads((out / "calibration.json").read_text())
    b = json.loads(calibrate(None, tmp_path / "case.json", tmp_path / "o").read_text())
    assert b["notes"]["refined_with"] == "pycolmap" and b["notes"]["distortion_selection"]["chosen"] == "k1"
    assert b["notes"]["distortion_selection"]["heldout"]["passed"]  # the held-out solves refined by pycolmap too
    dk = abs(a["camera"]["dist"][0] - b["camera"]["dist"][0])
    dpos = np.linalg.norm(np.subtract(a["camera"]["pose"]["position_m"], b["camera"]["pose"]["position_m"]))
    print(f"pycolmap vs scipy: |dk1| {dk:.2e}, |dposition| {1000 * dpos:.2e} mm, RMS {b['rms_px']:.4f} vs "
          f"{a['rms_px']:.4f} px")
    assert dk < 1e-6 and dpos < 1e-5 and abs(a["rms_px"] - b["rms_px"]) < 1e-6


def test_cctv_eight_ground_points_focal_within_2pct(tmp_path):
    src = ROOT / "samples/cctv"
    (tmp_path / "video.mp4").symlink_to(src / "video.mp4")
    shutil.copy(src / "case.json", tmp_path / "case.json")
    keep = {"z0a", "z0b", "z0c", "z0d", "z5a", "z5b", "z5c", "z5d"}  # corners of the outer two stripes
    edit_case(tmp_path / "case.json",
              lambda c: c.__setitem__("reference_points", [r for r in c["reference_points"] if r["name"] in keep]))
    c = json.loads(calibrate(None, tmp_path / "case.json", tmp_path / "o").read_text())
    f_true = truth("cctv")["camera"]["fx"]
    f = c["camera"]["fx"]
    err = 100 * (f / f_true - 1)
    print(f"8 coplanar points: f = {f:.1f} px (+/- {c['parameter_std']['f']:.1f}), truth {f_true}, error {err:+.2f} %; "
          f"lens model {c['notes']['distortion_model']}")
    assert (
        c["method"] == ("homography")
        and len(c["reference_points"]) == 8
        and "camera" not in json.loads((tmp_path / "case.json").read_text())
    )
    assert abs(err) < 2.0
    pos_err = np.linalg.norm(np.subtract(c["camera"]["pose"]["position_m"],
                                         truth("cctv")["camera"]["pose"]["position_m"]))
    assert pos_err < 0.05  # 5 cm at 11 m
