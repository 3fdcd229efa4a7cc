"""Calibration from reference points: accuracy against truth and clear degenerate-input errors."""
import json
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import edit_case, truth
from vidrecon.calibrate import main as calibrate
from vidrecon.errors import VidreconError


def test_staged_pose_matches_truth(staged_run):
    t = truth("staged")
    c = json.loads((staged_run / "calibration.json").read_text())
    err_mm = 1000 * np.linalg.norm(np.array(c["camera"]["pose"]["position_m"]) - t["camera"]["pose"]["position_m"])
    print(f"camera position error {err_mm:.2f} mm, RMS {c['rms_px']:.3f} px")
    assert err_mm < 10 and c["rms_px"] < 0.3
    assert all(p["refined_by"] != "pick" for p in c["reference_points"][:2])
    assert c["planes"] and c["planes"][0]["mm_per_px"] > 0


def _keep(d, names):
    d["reference_points"] = [r for r in d["reference_points"] if r["name"] in names]


def test_too_few_points(staged_case_copy, tmp_path):
    edit_case(staged_case_copy, lambda d: _keep(d, {"g1", "g2", "g3"}))
    with pytest.raises(VidreconError, match="needs at least 4 picked points, the case has 3"):
        calibrate(None, staged_case_copy, tmp_path / "o")


def test_collinear_points(staged_case_copy, tmp_path):
    edit_case(staged_case_copy, lambda d: _keep(d, {"g1", "g2", "g3", "g4"}))  # all on y = -2.2, z = 0
    with pytest.raises(VidreconError, match="collinear"):
        calibrate(None, staged_case_copy, tmp_path / "o")


def test_point_outside_image(staged_case_copy, tmp_path):
    edit_case(staged_case_copy, lambda d: d["reference_points"][0].__setitem__("px", [1500.0, 20.0]))
    with pytest.raises(VidreconError,
                       match=r"reference_points\.\w+\.px: \[1500.0, 20.0\] is outside the 1280x720 image"):
        calibrate(None, staged_case_copy, tmp_path / "o")


def test_outlier_is_named(staged_case_copy, tmp_path):
    def shift(d):
        d["reference_points"][3]["px"][0] += 6.0
        d["reference_points"][3]["refine"] = False
    edit_case(staged_case_copy, shift)
    name = json.loads(staged_case_copy.read_text())["reference_points"][3]["name"]
    out = calibrate(None, staged_case_copy, tmp_path / "o")
    warns = json.loads(out.read_text())["warnings"]
    assert any(f"reference point {name}:" in w and "outlier" in w for w in warns), warns


# --- degenerate inputs, each with its message ----------------------------------------------------
def test_too_few_points_for_dlt(staged_case_copy, tmp_path):
    def edit(d):
        del d["camera"]  # unknown intrinsics + non-coplanar points -> DLT, which needs 6
        _keep(d, {"a1", "a2", "g1", "g3", "pole1"})
    edit_case(staged_case_copy, edit)
    with pytest.raises(VidreconError, match=r"calibration \(dlt: unknown intrinsics, non-coplanar points\) needs at "
                                            r"least 6 picked points, the case has 5"):
        calibrate(None, staged_case_copy, tmp_path / "o")


def test_too_few_points_for_named_method(staged_case_copy, tmp_path):
    edit_case(staged_case_copy, lambda d: (_keep(d, {"a1", "a2", "g1", "g3", "pole1"}),
                                           d.__setitem__("calibration", {"method": "dlt"})))
    with pytest.raises(VidreconError, match=r"calibration \(dlt\) needs at least 6 picked points, the case has 5"):
        calibrate(None, staged_case_copy, tmp_path / "o")


def test_two_pair_needs_its_four_points(staged_case_copy, tmp_path):
    def edit(d):
        next(r for r in d["reference_points"] if r["name"] == "a3").pop("px")
        d["calibration"] = {"method": "two_pair"}
    edit_case(staged_case_copy, edit)
    with pytest.raises(VidreconError, match="two_pair needs a1, a2, a3, a4 picked; a3 has no px"):
        calibrate(None, staged_case_copy, tmp_path / "o")


def test_two_pair_pairs_must_be_parallel(staged_case_copy, tmp_path):
    edit_case(staged_case_copy,
              lambda d: d.__setitem__("calibration", {"method": "two_pair", "pairs": [["a1", "a2"], ["a3", "g1"]]}))
    with pytest.raises(VidreconError, match="the pairs must be equally long"):
        calibrate(None, staged_case_copy, tmp_path / "o")


def test_scale_bar_needs_named_points(staged_case_copy, tmp_path):
    edit_case(staged_case_copy, lambda d: d.__setitem__("calibration", {"method": "scale_bar"}))
    with pytest.raises(VidreconError, match=r"calibration.points: scale_bar needs the two reference points of the bar"):
        calibrate(None, staged_case_copy, tmp_path / "o")


def test_unknown_reference_in_calibration_is_a_case_error(staged_case_copy):
    from vidrecon.case import load_case
    from vidrecon.errors import CaseError

    edit_case(staged_case_copy, lambda d: d.__setitem__("calibration", {"method": "scale_bar", "points": ["a1", "zz"]}))
    with pytest.raises(CaseError, match=r"calibration.points\[1\]: 'zz' is not a reference point"):
        load_case(staged_case_copy)
    edit_case(staged_case_copy, lambda d: d.__setitem__("calibration", {"method": "pnp", "distortion": "k9"}))
    with pytest.raises(CaseError, match=r"calibration.distortion"):
        load_case(staged_case_copy)


@pytest.mark.parametrize(
    "plane, needle",
    [
        (
            [0, 0, 1, 1.5],
            r"passes \d+ mm from the camera, \d+.\d m from the scene, so it is parallel to the line of sight",
        ),  # z = camera height
        (None, r"is parallel to the line of sight \(the ray through the pick meets it at 0.0 deg\)"),
    ],
)
def test_plane_parallel_to_line_of_sight(staged_case_copy, tmp_path, plane, needle):
    from vidrecon.camera import Camera

    if plane is None:  # a vertical plane parallel to P0's line of sight, 1 m beside it
        cam = Camera.from_dict(truth("staged")["camera"])
        p0 = np.array(truth("staged")["points"]["P0"]["world"][0])
        d = p0 - cam.position
        n = np.cross(d, [0, 0, 1.0])
        n /= np.linalg.norm(n)
        plane = [*n.tolist(), float(n @ p0) + 1.0]
    edit_case(staged_case_copy, lambda d: d["track"][0].__setitem__("plane", plane))
    with pytest.raises(VidreconError, match=r"track\.P0\.plane: .* " + needle):
        calibrate(None, staged_case_copy, tmp_path / "o")


def test_plane_seen_edge_on_is_warned(staged_case_copy, tmp_path):
    # P0 said to move in the horizontal plane through itself: the camera (1.5 m high, 8 m away) sees it at ~7 deg
    edit_case(staged_case_copy, lambda d: d["track"][0].__setitem__("plane", [0, 0, 1, 0.55]))
    c = json.loads(calibrate(None, staged_case_copy, tmp_path / "o").read_text())
    assert any(w.startswith("track P0: plane") and "edge-on" in w for w in c["warnings"]), c["warnings"]
    p0 = next(p for p in c["planes"] if p["track"] == "P0")
    assert 5 < p0["grazing_deg"] < 10 and p0["mm_per_px"] > 40  # 7.5 mm/px on the side plane, ~8x along the ground


def test_clustered_points_are_warned(staged_case_copy, tmp_path):
    edit_case(staged_case_copy, lambda d: _keep(d, {"a1", "a2", "a3", "a4", "g2"}))  # a 1.5 x 2.9 m patch of floor
    c = json.loads(calibrate(None, staged_case_copy, tmp_path / "o").read_text())
    assert any("clustered" in w for w in c["warnings"]), c["warnings"]
    assert any("reference points' plane is seen nearly edge-on" in w for w in c["warnings"]), c["warnings"]


def test_report_has_pattern_and_plane_errors(staged_run):
    c = json.loads((staged_run / "calibration.json").read_text())
    assert c["residual_pattern"]["verdict"].startswith("random") and c["residual_pattern"]["outliers"] == []
    for p in c["planes"]:
        # the calibration's own contribution is well below one pixel's footprint here (21 points, 0.1 px RMS)
        assert 0 < p["calibration_mm"] < p["mm_per_px"] and p["expected_error_mm"] >= p["calibration_mm"]
    from vidrecon.calibrate import format_report

    text = format_report(c)
    assert "mm/px" in text and "calibration alone" in text and "g4" in text


def test_unresolved_saddle_keeps_the_click_not_an_edge():
    """A quadrant target too foreshortened to resolve (the staged sample's far floor target g4,
    2-3 px tall): its saddle iteration does not settle, and cornerSubPix locks onto an edge ~1 px
    off; refine_point keeps the click. Well-resolved targets still converge to their saddle."""
    from vidrecon.subpixel import refine_point, saddle_iterate, smooth
    from vidrecon.video import FrameReader

    root = Path(__file__).resolve().parents[1] / "samples/staged"
    case = json.loads((root / "case.json").read_text())
    truth = json.loads((root / "truth.json").read_text())["points"]
    img = FrameReader(root / "video.mp4").read(0)
    b = smooth(img)
    refs = {r["name"]: r for r in case["reference_points"]}
    g4 = refs["g4"]
    assert saddle_iterate(b, g4["px"])[2] != "converged"
    q, how = refine_point(img, g4["px"], b)
    assert how == "pick" and np.allclose(q, g4["px"])
    for name in ("a2", "pole1", "g1"):
        r = refs[name]
        fr = FrameReader(root / "video.mp4").read(r["frame"])
        q, how = refine_point(fr, r["px"], smooth(fr))
        assert how == "saddle", name
        assert np.hypot(*(q - truth[name]["px"][r["frame"]])) < 0.15, name


def _disc_on_pole(c, pole_x=22.0, half_px=5.0, ss=8, size=41):
    """A white disc with a black centre (r 3.5 / 2 px) centred at c on a pole (a vertical band, edges
    at pole_x +- half_px), box-filtered from an 8x grid: anti-aliased edges, as a renderer draws them."""
    yy, xx = (np.mgrid[0:size * ss, 0:size * ss] + 0.5) / ss - 0.5
    img = np.full(xx.shape, 70.0)
    img[np.abs(xx - pole_x) < half_px] = 150.0
    r = np.hypot(xx - c[0], yy - c[1])
    img[r < 3.5] = 235.0
    img[r < 2.0] = 15.0
    return img.reshape(size, ss, size, ss).mean(axis=(1, 3)).astype(np.uint8)


def test_a_disc_next_to_an_edge_refines_to_its_centre():
    """The test bed's pole targets: cornerSubPix on a disc next to a pole's edge converges to one
    point 0.6-1.3 px towards the edge whatever the pick (the same bias on every render: over 50
    staged test-bed renders the camera came out 3.9 mm, 0.05 % of its distance, too far); the
    radial-symmetry centre finds the disc."""
    from vidrecon.subpixel import refine_point, smooth

    for c in [(20.3, 19.6), (20.0, 20.0), (21.7, 20.4)]:
        img = _disc_on_pole(c)
        for off in [(0.4, -0.3), (-0.5, 0.2)]:
            p = np.add(c, off)
            q, how = refine_point(img, p, smooth(img))
            assert how == "circle" and np.hypot(*(q - c)) < 0.08, (c, off, q)
            q_corner, how_c = refine_point(img, p, smooth(img), "corner")
            assert how_c == "corner" and q_corner[0] - c[0] < -0.5  # the cause: pulled towards the edge
