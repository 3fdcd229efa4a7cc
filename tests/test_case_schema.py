"""Case schema: non-finite numbers refused, unknown keys named with the nearest valid key, the
reference page generated from the schema."""
import json

import pytest

from tests.conftest import ROOT, edit_case
from vidrecon.case import SCHEMA, load_case
from vidrecon.errors import CaseError


def _err(path) -> str:
    with pytest.raises(CaseError) as e:
        load_case(path)
    msg = str(e.value)
    assert "\n" not in msg
    return msg


@pytest.mark.parametrize("old, new, needle", [
    ('"fps": 250.0', '"fps": NaN', "fps: NaN is not allowed"),
    ('"fps": 250.0', '"fps": Infinity', "fps: Infinity is not allowed"),
    ('"fps": 250.0', '"fps": -Infinity', "fps: -Infinity is not allowed"),
    ('"fps": 250.0', '"fps": 1e999', "fps: the number overflows to infinity"),
    ('"impact_frame": 37', '"impact_frame": NaN', "impact_frame: NaN"),
])
def test_non_finite_numbers_are_refused_with_the_field(staged_case_copy, old, new, needle):
    text = json.dumps(json.loads(staged_case_copy.read_text()))
    assert old in text
    staged_case_copy.write_text(text.replace(old, new))
    assert needle in _err(staged_case_copy)


def test_nan_deep_inside(staged_case_copy):
    d = json.loads(staged_case_copy.read_text())
    d["reference_points"][3]["world"][2] = float("nan")
    d["track"][1]["px"][0] = float("inf")
    staged_case_copy.write_text(json.dumps(d))  # Python writes NaN / Infinity tokens
    msg = _err(staged_case_copy)
    assert "reference_points[3].world[2]: NaN" in msg and "track[1].px[0]" in msg


@pytest.mark.parametrize("mutate, needle", [
    (lambda d: d.__setitem__("fsp", 30), "fsp: unknown key (did you mean fps?)"),
    (lambda d: d.__setitem__("referencepoints", d.pop("reference_points")),
     "referencepoints: unknown key (did you mean reference_points?)"),
    (lambda d: d["track"][0].__setitem__("templat_radius_px", 9), "track[0].templat_radius_px: unknown key "
                                                                  "(did you mean template_radius_px?)"),
    (lambda d: d["vehicle"].__setitem__("pitchpair", ["P1", "P2"]),
     "vehicle.pitchpair: unknown key (did you mean pitch_pair?)"),
    (lambda d: d["track"][0].__setitem__("body", "vehical"), "track[0].body: 'vehical' is not one of"),
    (lambda d: d.__setitem__("config", {"trak": {}}), "config: unknown 'trak' (did you mean 'track'?"),
    (lambda d: d.__setitem__("config", {"track": {"serch_px": 4}}),
     "config.track.serch_px: unknown setting (did you mean 'search_px'?"),
    (lambda d: d.__setitem__("config", {"track": {"search_px": "4"}}), "config.track.search_px: '4' is a string"),
    (lambda d: d.__setitem__("camera", 5), "camera: must be a profile path (string) or an object"),
])
def test_typos_named_with_the_nearest_key(staged_case_copy, mutate, needle):
    edit_case(staged_case_copy, mutate)
    msg = _err(staged_case_copy)
    assert needle in msg
    assert "is a required property" not in msg  # the typo is named, not the consequence


def test_camera_profile_with_nan(staged_case_copy, tmp_path):
    (tmp_path / "cam.json").write_text('{"camera": {"fx": NaN, "fy": 1000, "cx": 1, "cy": 2}}')
    edit_case(staged_case_copy, lambda d: d.__setitem__("camera", "cam.json"))
    assert "camera.fx: NaN is not allowed" in _err(staged_case_copy)
    (tmp_path / "cam.json").write_text('{"camera": {"fx": -3, "fy": 1000, "cx": 1, "cy": 2}}')
    assert "cam.json: camera profile: fx" in _err(staged_case_copy)


def _keys(schema, prefix=""):
    out = []
    for k, s in schema.get("properties", {}).items():
        out.append(prefix + k)
        if s.get("type") == "array" and s.get("items", {}).get("type") == "object":
            out += _keys(s["items"], f"{prefix}{k}[].")
        elif s.get("type") == "object":
            out += _keys(s, f"{prefix}{k}.")
        for b in s.get("oneOf", []):
            out += _keys(b, f"{prefix}{k}.")
    return out


def test_reference_page_is_generated_from_the_schema_and_documents_every_key():
    from vidrecon.casedoc import render

    page = (ROOT / "docs/case-reference.md").read_text()
    assert page == render(), "docs/case-reference.md is out of date: run python -m vidrecon.casedoc"
    keys = _keys(SCHEMA)
    assert "track[].target" in keys and "track[].template_radius_px" in keys and len(keys) > 40
    for k in keys:
        assert f"| `{k}` |" in page, k
    # every key has a description
    def walk(s, where):
        for k, v in s.get("properties", {}).items():
            assert v.get("description"), f"{where}{k} has no description"
            walk(v, f"{where}{k}.")
            walk(v.get("items", {}), f"{where}{k}[].")
            for b in v.get("oneOf", []):
                walk(b, f"{where}{k}.")
    walk(SCHEMA, "")


def test_bundled_cases_and_pipelines_still_load():
    load_case(ROOT / "samples/staged/case.json")
    load_case(ROOT / "samples/cctv/case.json")
