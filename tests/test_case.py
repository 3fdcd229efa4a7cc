"""Case-file validation: every wrong field gets a clear error naming it."""
import pytest

from tests.conftest import edit_case
from vidrecon.case import load_case
from vidrecon.errors import CaseError


def test_bundled_cases_load():
    from tests.conftest import ROOT

    c = load_case(ROOT / "samples/staged/case.json")
    assert c.vehicle["reference"] == "P0" and c.impact_frame == 37 and len(c.reference_points) >= 10
    assert abs(c.track_point("P0").plane[3] + 0.85) < 1e-12
    load_case(ROOT / "samples/cctv/case.json")


@pytest.mark.parametrize("mutate, needle", [
    (lambda d: d.pop("video"), "'video' is a required property"),
    (lambda d: d["track"][0].__setitem__("plane", [0, 1, 0]), "track[0].plane"),
    (lambda d: d["track"][1].__setitem__("body", "car"), "track[1].body"),
    (lambda d: d["track"][0].__setitem__("plane", [0, 0, 0, 1]), "track[0].plane: normal"),
    (lambda d: d["reference_points"][2].__setitem__("world", [1, 2]), "reference_points[2].world"),
    (lambda d: d["reference_points"][1].__setitem__("name", d["reference_points"][0]["name"]), "used twice"),
    (lambda d: d["vehicle"].__setitem__("pitch_pair", ["P1", "nope"]), "vehicle.pitch_pair[1]: 'nope'"),
    (lambda d: d.__setitem__("video", "missing.mp4"), "video: 'missing.mp4' not found"),
    (lambda d: d.__setitem__("fps", -3), "fps"),
    (lambda d: d["track"][0].__setitem__("px", [1.0]), "track[0].px"),
])
def test_bad_field_is_named(staged_case_copy, mutate, needle):
    edit_case(staged_case_copy, mutate)
    with pytest.raises(CaseError) as e:
        load_case(staged_case_copy)
    assert needle in str(e.value)


def test_not_json(tmp_path):
    p = tmp_path / "case.json"
    p.write_text("{ nope")
    with pytest.raises(CaseError, match="not valid JSON: line 1"):
        load_case(p)


def test_camera_profile_reference(staged_case_copy, tmp_path):
    import json

    (tmp_path / "cam.json").write_text(json.dumps({"camera": {"fx": 1000, "fy": 1001, "cx": 1, "cy": 2,
                                                              "dist": [0.1]}}))
    edit_case(staged_case_copy, lambda d: d.__setitem__("camera", "cam.json"))
    c = load_case(staged_case_copy)
    assert c.camera["fy"] == 1001 and c.camera["profile"].endswith("cam.json")
    edit_case(staged_case_copy, lambda d: d.__setitem__("camera", "nope.json"))
    with pytest.raises(CaseError, match="camera profile 'nope.json' not found"):
        load_case(staged_case_copy)
