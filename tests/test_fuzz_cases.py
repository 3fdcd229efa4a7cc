"""Property-based fuzzing of case files (hypothesis): mutated types, NaN/Infinity, missing keys,
huge numbers, empty values, wrong nesting, unknown keys, truncated text.

Every mutated case either loads or fails with ONE VidreconError line naming the file and the field;
no other exception escapes (0 tracebacks). The bulk runs at the validation level (load_case, >= 2000
cases per run, deterministic); a few dozen that pass validation run the calibrate stage in full,
which must then write a complete calibration.json or fail the same way and write nothing.
"""
import copy
import json
import math
import re
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.conftest import ROOT
from vidrecon.case import load_case
from vidrecon.errors import VidreconError

BASES = {n: json.loads((ROOT / f"samples/{n}/case.json").read_text()) for n in ("staged", "cctv")}

NASTY = st.one_of(
    st.sampled_from([float("nan"), float("inf"), -float("inf"), 1e308, -1e308, 1e-320, 0, -1, 0.5, 10**30, -(10**30),
                     "", "x", "NaN", None, True, False, [], {}, [[]], [None], {"a": 1}, [1, 2], [0, 0, 0, 0],
                     "../../etc/passwd", "\u00e9\u00e8", "a" * 300]),
    st.integers(-10**6, 10**6), st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=12),
    st.lists(st.floats(-1e4, 1e4), max_size=5),
)


def _paths(doc, prefix=()):
    """Every (path, value) in a JSON document, containers included."""
    out = [(prefix, doc)]
    if isinstance(doc, dict):
        for k, v in doc.items():
            out += _paths(v, prefix + (k,))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            out += _paths(v, prefix + (i,))
    return out


def _set(doc, path, value):
    if not path:
        return value
    cur = doc
    for p in path[:-1]:
        cur = cur[p]
    cur[path[-1]] = value
    return doc


def _delete(doc, path):
    if not path:
        return doc
    cur = doc
    for p in path[:-1]:
        cur = cur[p]
    del cur[path[-1]]
    return doc


@st.composite
def mutated_case(draw):
    base = draw(st.sampled_from(sorted(BASES)))
    doc = copy.deepcopy(BASES[base])
    for _ in range(draw(st.integers(1, 3))):
        paths = _paths(doc)
        path, value = paths[draw(st.integers(0, len(paths) - 1))]
        op = draw(st.sampled_from(["replace", "replace", "replace", "delete", "unknown_key", "wrap", "unwrap",
                                   "empty"]))
        if op == "replace":
            doc = _set(doc, path, draw(NASTY))
        elif op == "delete" and path:
            doc = _delete(doc, path)
        elif op == "unknown_key" and isinstance(value, dict):
            keys = list(value) or ["k"]
            k = draw(st.sampled_from(keys))
            typo = draw(st.sampled_from([k[:-1], k + "s", k.replace("_", ""), k.upper(), "zz" + k, "x"]))
            if typo not in value:
                value[typo] = draw(NASTY)
        elif op == "wrap":
            doc = _set(doc, path, [value])
        elif op == "unwrap" and isinstance(value, list) and value:
            doc = _set(doc, path, value[0])
        elif op == "empty":
            doc = _set(doc, path, type(value)() if isinstance(value, (list, dict, str)) else None)
        if not isinstance(doc, dict):
            break
    text = json.dumps(doc, indent=1)  # Python writes NaN / Infinity tokens, as a careless exporter would
    cut = draw(st.one_of(st.none(), st.integers(0, max(0, len(text) - 1))))
    if cut is not None and draw(st.integers(0, 9)) == 0:
        text = text[:cut]  # truncated file
    return base, text


# "<file>: <field>: ...", "<file>: invalid case: <field>: ...", "<file>: not valid JSON ..."
FIELD = r"[A-Za-z_][\w]*(\[\d+\]|\.[\w\-.]+)*|\(top level\)"


def _check_error(e: VidreconError, path: Path):
    msg = str(e)
    assert "\n" not in msg, msg
    assert msg.startswith(str(path)) or msg.split(":")[0].strip().endswith((".json", ".mp4")) \
        or re.match(rf"^({FIELD}):", msg), msg
    rest = msg[len(str(path)) + 2:] if msg.startswith(str(path)) else msg
    assert re.match(rf"^(not valid JSON|not a text|is a folder|invalid case: ({FIELD}):|({FIELD}):|camera profile)",
                    rest) \
        or rest.startswith(("config.", "--config")), msg


@pytest.fixture(scope="module")
def fuzz_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("fuzz_cases")
    (d / "video.mp4").symlink_to(ROOT / "samples/cctv/video.mp4")
    return d


def test_fuzzed_case_files_validation(fuzz_dir):
    n = {"cases": 0, "loaded": 0, "refused": 0}
    path = fuzz_dir / "case.json"

    @settings(max_examples=2000, deadline=None, derandomize=True, database=None,
              suppress_health_check=list(HealthCheck))
    @given(mutated_case())
    def one(arg):
        _, text = arg
        path.write_text(text)
        n["cases"] += 1
        try:
            c = load_case(path)
        except VidreconError as e:
            n["refused"] += 1
            _check_error(e, path)
            return
        n["loaded"] += 1
        # what loads is usable: finite numbers, the declared types
        assert c.fps is None or (math.isfinite(c.fps) and c.fps > 0)
        for r in c.reference_points:
            assert r.world.shape == (3,) and all(math.isfinite(x) for x in r.world)
        for t in c.track:
            assert abs(sum(x * x for x in t.plane[:3]) - 1) < 1e-9

    one()
    print(f"fuzzed case files: {n}")
    assert n["cases"] >= 2000
    assert n["refused"] > 1000 and n["loaded"] > 50, n  # the mutations reach both outcomes


@st.composite
def plausible_case(draw):
    """Schema-valid cases with odd but legal values: moved picks, frames past the end, huge or
    duplicated world points, planes at odd places."""
    doc = copy.deepcopy(BASES["cctv"])
    refs, tr = doc["reference_points"], doc["track"]
    for _ in range(draw(st.integers(1, 3))):
        op = draw(st.sampled_from(["px", "frame", "world", "dup", "plane", "drop_refs", "px_track", "fps", "camera"]))
        i = draw(st.integers(0, len(refs) - 1))
        if op == "px":
            refs[i]["px"] = [draw(st.floats(-50, 1400)), draw(st.floats(-50, 800))]
        elif op == "frame":
            refs[i]["frame"] = draw(st.integers(0, 10**6))
        elif op == "world":
            refs[i]["world"] = [draw(st.floats(-1e6, 1e6)) for _ in range(3)]
        elif op == "dup":
            refs[i]["world"] = list(refs[0]["world"])
        elif op == "plane":
            tr[0]["plane"] = [draw(st.floats(-1, 1)) for _ in range(3)] + [draw(st.floats(-100, 100))]
        elif op == "drop_refs":
            del refs[draw(st.integers(0, len(refs) - 1)):]
            if not refs:
                refs.append(copy.deepcopy(BASES["cctv"]["reference_points"][0]))
        elif op == "px_track":
            tr[0]["px"] = [draw(st.floats(-50, 1400)), draw(st.floats(-50, 800))]
        elif op == "fps":
            doc["fps"] = draw(st.floats(1e-6, 1e6))
        elif op == "camera":
            doc["camera"] = {"fx": draw(st.floats(1e-3, 1e7)), "fy": draw(st.floats(1e-3, 1e7)),
                             "cx": draw(st.floats(-1e4, 1e4)), "cy": draw(st.floats(-1e4, 1e4))}
    return doc


@pytest.fixture(scope="module")
def cctv_video():
    from vidrecon.video import open_video

    return open_video(ROOT / "samples/cctv/video.mp4")


def test_fuzzed_cases_through_calibrate(fuzz_dir, cctv_video, tmp_path_factory):
    from vidrecon.calibrate import main as calibrate

    n = {"runs": 0, "written": 0}

    @settings(max_examples=30, deadline=None, derandomize=True, database=None, suppress_health_check=list(HealthCheck))
    @given(plausible_case())
    def one(doc):
        path = fuzz_dir / "plausible.json"
        path.write_text(json.dumps(doc))
        out = tmp_path_factory.mktemp("cal")
        n["runs"] += 1
        try:
            load_case(path)
            p = calibrate(None, path, out, video=cctv_video)
        except VidreconError as e:
            assert "\n" not in str(e), str(e)
            assert not (out / "calibration.json").exists()
            assert not list(out.glob(".*.part"))
            return
        n["written"] += 1
        cal = json.loads(Path(p).read_text())  # complete and finite (json refuses NaN on write)
        assert cal["camera"]["fx"] > 0 and len(cal["reference_points"]) >= 2

    one()
    print(f"fuzzed cases through calibrate: {n}")
    assert n["runs"] >= 30 and 3 <= n["written"] < n["runs"], n


@st.composite
def plausible_track_case(draw):
    """Schema-valid CCTV cases whose tracked point is odd: moved or off-image pick, start frame
    past the end, a plane at another height, another body or target kind, an impact frame."""
    doc = copy.deepcopy(BASES["cctv"])
    tp = doc["track"][0]
    for _ in range(draw(st.integers(1, 2))):
        op = draw(st.sampled_from(["px", "frame", "plane_d", "body", "target", "radius", "impact"]))
        if op == "px":
            tp["px"] = [draw(st.floats(-20, 1300)), draw(st.floats(-20, 740))]
        elif op == "frame":
            tp["frame"] = draw(st.integers(0, 200))
        elif op == "plane_d":
            tp["plane"][3] = draw(st.floats(-2, 3))
        elif op == "body":
            tp["body"] = draw(st.sampled_from(["static", "free", "pedestrian_head"]))
        elif op == "target":
            tp["target"] = draw(st.sampled_from(["auto", "quadrant"]))
        elif op == "radius":
            tp["template_radius_px"] = draw(st.integers(3, 64))
        else:
            doc["impact_frame"] = draw(st.integers(0, 100))
    return doc


def test_fuzzed_cases_through_the_whole_chain(fuzz_dir, cctv_video, tmp_path_factory):
    """calibrate -> track -> motion (-> speed) on odd tracked points: a complete motion.json or one
    VidreconError line and no motion.json."""
    from vidrecon.pipeline import run

    n = {"runs": 0, "complete": 0}

    @settings(max_examples=8, deadline=None, derandomize=True, database=None, suppress_health_check=list(HealthCheck))
    @given(plausible_track_case())
    def one(doc):
        path = fuzz_dir / "chain.json"
        path.write_text(json.dumps(doc))
        out = tmp_path_factory.mktemp("chain")
        n["runs"] += 1
        try:
            run(path, out, stages=("calibrate", "track", "motion"), quiet=True)
        except VidreconError as e:
            assert "\n" not in str(e), str(e)
            assert not (out / "motion.json").exists()
            assert not list(out.glob(".*.part"))
            return
        n["complete"] += 1
        m = json.loads((out / "motion.json").read_text())
        assert math.isfinite(m["speed_mps"]) and m["speed_ci95_mps"][0] <= m["speed_mps"] <= m["speed_ci95_mps"][1]

    one()
    print(f"fuzzed cases through calibrate, track, motion: {n}")
    assert n["runs"] >= 8
