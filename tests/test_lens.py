"""Lens calibration: OpenCV's published left-camera sample, rendered ground-truth boards,
plumb-line distortion on synthetic straight lines, and bad input."""
from __future__ import annotations

import copy
import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from vidrecon.camera import Camera
from vidrecon.cli import main as cli_main
from vidrecon.config import stage_config
from vidrecon.errors import VidreconError
from vidrecon.calibrate.lens import (calibrate_lens, detect_corners, fit_plumbline, lens_main, load_lines, parse_board,
                           undistort_radial_px)

from board_render import BoardRenderer

DATA = Path(__file__).parent / "data" / "opencv-left"
IMAGES = sorted(DATA.glob("left*.jpg"))


@pytest.fixture(scope="module")
def published():
    fs = cv2.FileStorage(str(DATA / "left_intrinsics.yml"), cv2.FILE_STORAGE_READ)
    K = fs.getNode("camera_matrix").mat()
    out = {"fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2],
           "dist": fs.getNode("distortion_coefficients").mat().ravel(),
           "rms": fs.getNode("avg_reprojection_error").real(),
           "per_view": fs.getNode("per_view_reprojection_errors").mat().ravel(),
           "flags": int(fs.getNode("flags").real()), "nframes": int(fs.getNode("nframes").real())}
    fs.release()
    return out


@pytest.fixture(scope="module")
def conf():
    return stage_config("lens")


@pytest.fixture(scope="module")
def default_run(tmp_path_factory):
    """`vidrecon calib lens` on the 13 OpenCV photos with default settings, written as a case would find it."""
    d = tmp_path_factory.mktemp("lens")
    out = d / "calib" / "left.json"
    rc = cli_main(["calib", "lens", str(DATA), "--board", "9x6", "--square", "0.025", "--name", "left",
                   "--out", str(out)])
    assert rc == 0
    return d, out, json.loads(out.read_text())


# --- OpenCV sample data -----------------------------------------------------------------------
def test_reproduces_published_opencv_calibration_with_its_settings(conf, published):
    """With the settings the published file was made with (OpenCV calibration sample: 11 px
    cornerSubPix half-window, flags=2 = CALIB_FIX_ASPECT_RATIO, 5-coefficient model) the
    pipeline reproduces OpenCV's published intrinsics and per-view errors."""
    assert published["flags"] == cv2.CALIB_FIX_ASPECT_RATIO and published["nframes"] == len(IMAGES) == 13
    c = copy.deepcopy(conf)
    c["model"] = "k1k2p1p2k3"
    c["fix_aspect_ratio"] = True
    c["detect"].update(subpix_window_min=11, subpix_window_max=11)
    prof = calibrate_lens(IMAGES, (9, 6), 0.025, c, name="left")
    cam = prof["camera"]
    assert prof["n_views"] == 13 and not prof["not_found"]
    for k in ("fx", "fy"):
        assert abs(cam[k] / published[k] - 1) < 0.005, (k, cam[k], published[k])
    for k in ("cx", "cy"):
        assert abs(cam[k] - published[k]) < 2.0, (k, cam[k], published[k])
    assert prof["rms_px"] <= 0.45
    ours = np.array([v["rms_px"] for v in prof["per_view"]])
    assert np.abs(ours - published["per_view"]).max() < 0.1


def test_default_calibration_of_opencv_sample(default_run, published):
    """Default settings (SB detection + cornerSubPix half-window of half the corner spacing,
    at most 11 px as in OpenCV's sample): the issue's targets against OpenCV's published
    intrinsics — fx, fy within 0.5 %, cx, cy within 2 px, RMS <= 0.45 px — and no view as bad
    as the published file's left02.jpg (1.18 px, an 11 px window wider than half its 21.8 px
    corner spacing)."""
    _, _, prof = default_run
    cam, std = prof["camera"], prof["std"]
    assert published["per_view"].max() > 1.0  # the published file's own record of the bad view
    assert prof["n_views"] == 13 and prof["not_found"] == []
    assert prof["rms_px"] <= 0.45
    assert max(v["rms_px"] for v in prof["per_view"]) < published["per_view"].max()
    for k in ("fx", "fy"):
        assert abs(cam[k] / published[k] - 1) < 0.005, (k, cam[k], published[k])
    for k in ("cx", "cy"):
        assert abs(cam[k] - published[k]) < 2.0, (k, cam[k], published[k])
    assert set(std) == {"fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3"}
    assert 0 < std["fx"] < 1.0 and 0 < std["cy"] < 1.0
    assert (cam["width"], cam["height"]) == (640, 480) and len(cam["dist"]) == 5
    # the equidistant fisheye is weighed by BIC and loses: this is a Brown lens (k1 about -0.27)
    sel = prof["lens_selection"]
    rows = {r["model"]: r for r in sel["candidates"]}
    assert sel["chosen"] == "brown" and "lens" not in cam
    assert rows["equidistant"]["bic"] > rows[prof["model"]]["bic"] + 10
    assert -0.30 < cam["dist"][0] < -0.24
    # the board never reaches the image corners in these photos: reported, not hidden
    assert prof["coverage"]["radius_reached_frac"] < 0.8
    assert any("extrapolated" in w for w in prof["warnings"])


def test_profile_is_loadable_by_case_and_records_inputs(default_run):
    from vidrecon.case import _resolve_camera
    from vidrecon.outputs import sha256_file

    d, out, prof = default_run
    intr = _resolve_camera(d / "case.json", "calib/left.json")
    assert intr["fx"] == prof["camera"]["fx"] and intr["dist"] == prof["camera"]["dist"]
    inputs = prof["provenance"]["inputs"]
    assert [v["path"] for v in inputs.values()] == [p.name for p in IMAGES]
    assert inputs["image000"]["sha256"] == sha256_file(IMAGES[0])
    # deterministic: same inputs -> same bytes
    again = d / "again.json"
    lens_main(prof["settings"], [DATA], "9x6", 0.025, "left", again)
    assert again.read_bytes() == out.read_bytes()


def test_config_file_selects_model(tmp_path, capsys):
    cfg = tmp_path / "lens.toml"
    cfg.write_text('[lens]\nmodel = "k1k2"\n[lens.detect]\ndetector = "classic"\n')
    out = tmp_path / "k1k2.json"
    args = ["calib", "lens", *map(str, IMAGES[:6]), "--board", "9x6", "--square", "0.025", "--name", "c",
            "--out", str(out), "--config", str(cfg)]
    assert cli_main(args) == 0
    prof = json.loads(out.read_text())
    assert prof["model"] == "k1k2" and prof["camera"]["dist"][2:] == [0.0, 0.0, 0.0]
    assert set(prof["std"]) == {"fx", "fy", "cx", "cy", "k1", "k2"}
    assert {v["detector"] for v in prof["per_view"]} == {"classic"}
    assert any("only 6 usable views" in w for w in prof["warnings"])
    capsys.readouterr()
    cfg.write_text('[lens]\nmodle = "k1k2"\n')
    assert cli_main(args) == 2
    assert "--config [lens].modle: unknown setting" in capsys.readouterr().err


# --- rendered ground truth ---------------------------------------------------------------------
TRUE = dict(fx=533.0, fy=533.0, cx=342.0, cy=234.0, dist=[-0.28, 0.08, 0.001, -0.0005, 0.0])


@pytest.fixture(scope="module")
def renderer():
    return BoardRenderer(Camera(**TRUE), 640, 480, 9, 6, 0.025, ss=3)


def _write_views(renderer, views, rng, folder):
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for k, (rv, tv, _gt) in enumerate(views):
        p = folder / f"view{k:02d}.png"
        cv2.imwrite(str(p), renderer.render(rv, tv, rng))
        paths.append(p)
    return paths


def test_rendered_boards_recover_true_intrinsics(renderer, conf, tmp_path):
    """10 rendered 640x480 JPEG-quality photos of a 9x6 board at 0.30-0.65 m through a known
    lens: corners within 0.35 px, intrinsics within 4 reported standard deviations (and 0.3 %)."""
    rng = np.random.default_rng(0)
    views = renderer.random_views(10, rng, z_range=(0.30, 0.65))
    paths = _write_views(renderer, views, rng, tmp_path)
    errs = []
    for p, (_rv, _tv, gt) in zip(paths, views):
        c, _, _ = detect_corners(cv2.imread(str(p), cv2.IMREAD_GRAYSCALE), 9, 6, conf["detect"])
        assert c is not None, p.name
        if np.linalg.norm(c - gt, axis=1).mean() > np.linalg.norm(c[::-1] - gt, axis=1).mean():
            c = c[::-1]  # 9x6 board: detection may start from the opposite corner
        errs.append(np.linalg.norm(c - gt, axis=1))
    errs = np.concatenate(errs)
    assert errs.max() < 0.35 and np.sqrt(np.mean(errs**2)) < 0.1
    prof = calibrate_lens(paths, (9, 6), 0.025, conf)
    cam, std = prof["camera"], prof["std"]
    for k in ("fx", "fy"):
        assert abs(cam[k] - TRUE[k]) < 4 * std[k] and abs(cam[k] / TRUE[k] - 1) < 0.003, (k, cam[k], std[k])
    for k in ("cx", "cy"):
        assert abs(cam[k] - TRUE[k]) < 4 * std[k] and abs(cam[k] - TRUE[k]) < 2.0, (k, cam[k], std[k])
    assert abs(cam["dist"][0] - TRUE["dist"][0]) < 4 * std["k1"]


def test_warns_on_few_fronto_parallel_views(renderer, conf, tmp_path):
    rng = np.random.default_rng(5)
    views = renderer.random_views(4, rng, tilt_sd_rad=0.03, z_range=(0.45, 0.5), margin_px=60)
    prof = calibrate_lens(_write_views(renderer, views, rng, tmp_path), (9, 6), 0.025, conf)
    text = " | ".join(prof["warnings"])
    assert max(v["tilt_deg"] for v in prof["per_view"]) < 20
    assert "fronto-parallel" in text and "only 4 usable views" in text and "extrapolated" in text


# --- bad input ----------------------------------------------------------------------------------
def test_missing_image_is_named(conf, tmp_path):
    with pytest.raises(VidreconError, match=r"nope\.jpg: image not found"):
        lens_main(conf, [IMAGES[0], tmp_path / "nope.jpg"], "9x6", 0.025, "x", tmp_path / "x.json")


def test_unreadable_image_is_named(conf, tmp_path):
    bad = tmp_path / "broken.jpg"
    bad.write_text("not a jpeg")
    with pytest.raises(VidreconError, match=r"broken\.jpg: not a readable image"):
        lens_main(conf, IMAGES[:3] + [bad], "9x6", 0.025, "x", tmp_path / "x.json")
    assert not (tmp_path / "x.json").exists()


def test_board_not_found_anywhere(conf, tmp_path):
    paths = []
    for i in range(2):
        p = tmp_path / f"blank{i}.png"
        cv2.imwrite(str(p), np.full((480, 640), 128, np.uint8))
        paths.append(p)
    with pytest.raises(VidreconError, match=r"chessboard 9x6 \(inner corners\) not found in any of the 2 images "
                                            r"\(blank0\.png, blank1\.png\)"):
        calibrate_lens(paths, (9, 6), 0.025, conf)


def test_fewer_than_three_usable_views(conf, tmp_path):
    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full((480, 640), 128, np.uint8))
    with pytest.raises(VidreconError, match=r"only 2 usable view\(s\) \(left01\.jpg, left02\.jpg\); calibration needs "
                                            r"at least 3 .*board not found in: blank\.png"):
        calibrate_lens(IMAGES[:2] + [blank], (9, 6), 0.025, conf)


def test_mixed_image_sizes_named(conf, tmp_path):
    small = tmp_path / "small.png"
    cv2.imwrite(str(small), cv2.resize(cv2.imread(str(IMAGES[1])), (320, 240)))
    with pytest.raises(VidreconError, match=r"small\.png: image is 320x240 px but left01\.jpg is 640x480"):
        calibrate_lens([IMAGES[0], small], (9, 6), 0.025, conf)


@pytest.mark.parametrize("text", ["9-6", "9x", "nine by six", "1x6"])
def test_wrong_board_format(text):
    with pytest.raises(VidreconError, match=rf"--board '{text}': "):
        parse_board(text)


def test_wrong_board_format_cli(capsys, tmp_path):
    rc = cli_main(["calib", "lens", str(IMAGES[0]), "--board", "9*6", "--square", "0.025", "--name", "x",
                   "--out", str(tmp_path / "x.json")])
    assert rc == 2
    assert "--board '9*6': expected COLSxROWS inner corners, e.g. 9x6" in capsys.readouterr().err


def test_short_line_named_by_index(tmp_path, capsys):
    p = tmp_path / "lines.json"
    p.write_text(json.dumps({"lines": [[[0, 0], [10, 1], [20, 3]], [[5, 5], [9, 9]]]}))
    with pytest.raises(VidreconError, match=r"lines\.json: lines\[1\]: 2 point\(s\); a line needs at least 3 points"):
        load_lines(p)
    rc = cli_main(["calib", "plumbline", str(p), "--width", "640", "--height", "480", "--out",
                   str(tmp_path / "o.json")])
    assert rc == 2 and "lines[1]: 2 point(s)" in capsys.readouterr().err
    assert not (tmp_path / "o.json").exists()


def test_minimal_lines_give_no_uncertainty_but_valid_json(tmp_path):
    p = tmp_path / "lines.json"
    p.write_text(json.dumps([[[100, 100], [500, 80], [900, 100]]]))
    out = tmp_path / "o.json"
    assert cli_main(["calib", "plumbline", str(p), "--width", "1000", "--height", "800", "--out", str(out)]) == 0
    prof = json.loads(out.read_text())
    assert prof["std"]["k1"] is None and prof["camera"]["dist"][0] < 0  # middle bulges away from the centre: barrel
    assert any("no uncertainty" in w for w in prof["warnings"]) and any("only 1 line" in w for w in prof["warnings"])


def test_bad_point_named(tmp_path):
    p = tmp_path / "lines.json"
    p.write_text(json.dumps([[[0, 0], [10, 1], [20, 3]], {"name": "kerb", "points": [[1, 2], [3], [4, 5]]}]))
    with pytest.raises(VidreconError, match=r"lines\[1\] \(kerb\): points must be \[u, v\] number pairs"):
        load_lines(p)


# --- plumb-line ---------------------------------------------------------------------------------
PW, PH = 1920, 1080


def _border_point(rng):
    s = rng.uniform(0, 2 * (PW + PH))
    for length, pt in ((PW, lambda s: (s, 0.0)), (PH, lambda s: (PW - 1.0, s)),
                       (PW, lambda s: (PW - 1.0 - s, PH - 1.0)), (PH, lambda s: (0.0, PH - 1.0 - s))):
        if s < length:
            return np.array(pt(s))
        s -= length


def synthetic_lines(cam: Camera, n_lines, rng, noise_px=0.2, n_samples=60):
    """Straight 3D segments 5-30 m from the camera (chosen to cross the whole image), projected
    with the camera's distortion, points outside the image dropped, Gaussian pixel noise added."""
    lines = []
    while len(lines) < n_lines:
        a, b = _border_point(rng), _border_point(rng)
        if np.linalg.norm(a - b) < 0.5 * PW:
            continue
        za, zb = rng.uniform(5, 30, 2)
        A = np.array([(a[0] - cam.cx) / cam.fx * za, (a[1] - cam.cy) / cam.fy * za, za])
        B = np.array([(b[0] - cam.cx) / cam.fx * zb, (b[1] - cam.cy) / cam.fy * zb, zb])
        P = A + (B - A) * np.linspace(-0.3, 1.3, n_samples)[:, None]
        P = P[P[:, 2] > 0.5]
        px = cam.project(P)
        # keep points on the lens's invertible branch that land in the image
        px = px[np.linalg.norm(cam.undistort_normalized(px) - P[:, :2] / P[:, 2:], axis=1) < 1e-6]
        px = px[(px[:, 0] >= 0) & (px[:, 0] <= PW - 1) & (px[:, 1] >= 0) & (px[:, 1] <= PH - 1)]
        if len(px) >= 10:
            lines.append(px + rng.normal(0, noise_px, px.shape))
    return lines


def _ideal_px_error(cam: Camera, prof):
    """Max over a grid covering the image of |ideal pixel (fit) - ideal pixel (truth)|, px."""
    k = prof["camera"]
    gu, gv = np.meshgrid(np.linspace(0, PW - 1, 65), np.linspace(0, PH - 1, 37))
    px = np.column_stack([gu.ravel(), gv.ravel()])
    truth = cam.undistort_normalized(px) * [cam.fx, cam.fy] + [cam.cx, cam.cy]
    est = undistort_radial_px(px, k["dist"][0], k["dist"][1], np.array([k["cx"], k["cy"]]), k["fx"])
    return float(np.linalg.norm(truth - est, axis=1).max())


@pytest.fixture(scope="module")
def k1k2_case():
    rng = np.random.default_rng(0)
    cam = Camera(1000.0, 1000.0, (PW - 1) / 2, (PH - 1) / 2, dist=[-0.2, 0.05, 0, 0, 0])
    return cam, synthetic_lines(cam, 10, rng)


def _conf(**plumb):
    c = stage_config("lens")
    c["plumbline"].update(plumb)
    return c


def test_plumbline_recovers_k1_k2(k1k2_case):
    """10 lines, ~46 points each, 0.2 px noise, fx known. Tolerance: the fit's propagated 1-sigma
    uncertainty of the ideal pixel positions is ~0.26 px at worst (the image corners, where the
    correction is ~280 px), so the max error over the image is bounded by 3 x that and by
    0.6 px (3 x the point noise); k1, k2 within 4 sigma."""
    cam, lines = k1k2_case
    prof = fit_plumbline(lines, PW, PH, 1000.0, _conf(fit_k2=True))
    k1, k2 = prof["camera"]["dist"][:2]
    assert abs(k1 + 0.2) < 4 * prof["std"]["k1"] and abs(k1 + 0.2) < 0.002
    assert abs(k2 - 0.05) < 4 * prof["std"]["k2"]
    assert 0.17 < prof["rms_px"] < 0.23  # straightness residual matches the 0.2 px noise ...
    assert prof["rms_before_px"] > 5  # ... down from the visibly bent lines
    err = _ideal_px_error(cam, prof)
    sig = prof["undistortion_std_px"]["max_over_image"]
    assert err < 0.6 and err < 3 * sig, (err, sig)
    assert prof["warnings"] == []


def test_plumbline_without_fx_measures_k1_over_f2(k1k2_case):
    """fx unknown: an assumed fx changes k1 but not k1/fx^2, nor the pixel undistortion."""
    cam, lines = k1k2_case
    known = fit_plumbline(lines, PW, PH, 1000.0, _conf(fit_k2=True))
    assumed = fit_plumbline(lines, PW, PH, None, _conf(fit_k2=True))
    assert assumed["fx_assumed"] and assumed["camera"]["fx"] == PW
    for key in ("k1_over_fx2_per_px2", "k2_over_fx4_per_px4"):
        assert assumed["observable"][key] == pytest.approx(known["observable"][key], rel=1e-5)
    assert assumed["observable"]["k1_over_fx2_per_px2"] == pytest.approx(-0.2 / 1000**2, rel=0.01)
    assert abs(_ideal_px_error(cam, assumed) - _ideal_px_error(cam, known)) < 1e-3
    assert any("only k1/fx^2" in w for w in assumed["warnings"])


def test_plumbline_k1_only_and_profile_matches_camera_model(tmp_path):
    """Default (k1 only) on a k1-only lens, through the CLI; the written profile, read back with
    vidrecon.camera.Camera (OpenCV model), undistorts exactly as the fit did."""
    rng = np.random.default_rng(1)
    cam = Camera(1000.0, 1000.0, (PW - 1) / 2, (PH - 1) / 2, dist=[-0.1, 0, 0, 0, 0])
    lines = synthetic_lines(cam, 8, rng)
    lp = tmp_path / "lines.json"
    lp.write_text(json.dumps({"lines": [{"name": f"l{i}", "points": ln.tolist()} for i, ln in enumerate(lines)]}))
    out = tmp_path / "calib" / "cctv.json"
    assert cli_main(["calib", "plumbline", str(lp), "--width", str(PW), "--height", str(PH), "--fx", "1000",
                     "--out", str(out)]) == 0
    prof = json.loads(out.read_text())
    assert prof["camera"]["name"] == "cctv" and prof["model"] == "plumbline-k1"
    assert abs(prof["camera"]["dist"][0] + 0.1) < 4 * prof["std"]["k1"]
    err, sig = _ideal_px_error(cam, prof), prof["undistortion_std_px"]["max_over_image"]
    assert err < 0.6 and err < 3 * sig, (err, sig)
    fitted = Camera.from_dict(prof["camera"])
    px = np.concatenate(lines)
    a = fitted.undistort_normalized(px) * fitted.fx + [fitted.cx, fitted.cy]
    b = undistort_radial_px(px, fitted.dist[0], fitted.dist[1], np.array([fitted.cx, fitted.cy]), fitted.fx)
    assert np.abs(a - b).max() < 1e-6
    assert prof["provenance"]["inputs"]["lines"]["path"] == "lines.json"


def test_plumbline_fits_offset_centre():
    rng = np.random.default_rng(2)
    cam = Camera(1000.0, 1000.0, 975.0, 530.0, dist=[-0.2, 0.05, 0, 0, 0])
    lines = synthetic_lines(cam, 10, rng)
    prof = fit_plumbline(lines, PW, PH, 1000.0, _conf(fit_k2=True, fit_centre=True))
    c, s = prof["camera"], prof["std"]
    assert abs(c["cx"] - 975.0) < 4 * s["cx"] and abs(c["cy"] - 530.0) < 4 * s["cy"]
    assert abs(c["cx"] - 975.0) < 2.5 and abs(c["cy"] - 530.0) < 2.5
