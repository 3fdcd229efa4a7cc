"""The case file (case.json): what the user knows about one video.

Contract (extend, do not break):
  video            path relative to the case file: a video file or a folder of numbered images
  fps              optional; else from the container timestamps
  interlace        optional auto|none|top|bottom (default auto: tested; fields tracked when interlaced)
  camera           optional intrinsics {fx, fy, cx, cy, dist[5], pose {rvec, tvec}} (OpenCV model,
                   px), or a path to a camera profile JSON (e.g. "calib/NAME.json") or a T-Analyst
                   `.tacal`, relative to the case file or to the project root
  reference_points [{name, world[3] (m), frame, px[2] (optional until picked)}]
  track            [{name, frame, px[2] (optional until picked), plane[4], body}]
                   plane is n.X = d in world metres; body in vehicle|pedestrian_head|static|free
  vehicle          optional {reference, pitch_pair[2], check_points[]}
  impact_frame     optional int
  pedestrian       optional {height_m, mass_kg}
  calibration      optional {method: auto|scale_bar|two_pair|homography|pnp|dlt,
                   distortion: auto|none|k1|k1k2|k1k2p1|...|full|equidistant, refine: scipy|pycolmap,
                   points[2] (scale_bar: the two reference points of the bar),
                   pairs[2][2] (two_pair: [[a1, a2], [a3, a4]]), plane[4] (scale_bar/two_pair:
                   the plane the scale applies in; default the vehicle reference's plane),
                   interpolation: linear|projective (two_pair)}
  config           optional per-stage overrides {stage: {...}}
Pixels follow OpenCV: origin at the centre of the top-left pixel.
"""
from __future__ import annotations

import difflib
import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import jsonschema
import numpy as np

from vidrecon.calibrate.tacal import camera_block
from vidrecon.config import deep_merge, load_defaults
from vidrecon.errors import CaseError, VidreconError, unknown_message
from vidrecon.stages import config_tables

BODIES = ("vehicle", "pedestrian_head", "static", "free")
# settings tables a case's "config" may hold: one per vidrecon/defaults/*.toml
STAGES = tuple(sorted(p.stem for p in (Path(__file__).parent / "defaults").glob("*.toml")))


def _num(desc, **kw):
    return {"type": "number", "description": desc, **kw}


def _arr(desc, items, n=None, **kw):
    d = {"type": "array", "items": items, "description": desc, **kw}
    if n is not None:
        d.update(minItems=n, maxItems=n)
    return d


_NUM = {"type": "number"}
_NAME_PATTERN = r"^[A-Za-z0-9_.\-]+$"
_NAME = {"type": "string", "minLength": 1, "pattern": _NAME_PATTERN}


def _name(desc):
    return {**_NAME, "description": desc}


def _obj(desc, props, required=(), closed=True):
    d = {"type": "object", "description": desc, "properties": props}
    if required:
        d["required"] = list(required)
    if closed:
        d["additionalProperties"] = False
    return d


_PX = _arr("pixel position [u, v] (px), OpenCV convention: origin at the centre of the top-left pixel, u right, "
           "v down; optional until picked (`vidrecon pick`)", _NUM, 2)
_PLANE = _arr("[a, b, c, d] with a*x + b*y + c*z = d (world metres; the normal [a, b, c] need not be unit)", _NUM, 4)

SCHEMA = _obj("One video and what the user knows about it. World frame: X along vehicle travel, Z up, Y lateral, "
              "right-handed, metres; times in seconds.", {
    "video": {"type": "string", "minLength": 1,
              "description": "video file or folder of numbered images (PNG, TIFF, JPEG, BMP, PGM; 16-bit files are "
                             "scaled to 8-bit grey by their data's bit depth, e.g. 12-bit), relative to the case file"},
    "fps": _num("frame rate (frames/s); without it the container's timestamps are used (give it for high-speed "
                "footage in a nominal 25/30 fps container, for a folder of images, and for a file whose packets share "
                "timestamps, e.g. all 0: frames are then evenly spaced at this rate)", exclusiveMinimum=0),
    "interlace": {"enum": ["auto", "none", "top", "bottom"],
                  "description": "interlaced video (docs/tracking.md, Interlaced video): top (even rows captured "
                                 "first, the odd rows 1/(2 fps) later) or bottom (odd rows first): each frame is "
                                 "tracked as its two fields, each at its own time (2 samples per frame; frame "
                                 "numbers in the case still name frames); none: frames, not tested; auto "
                                 "(default): tested (comb and field order), per field when the test is confident"},
    "camera": {
        "description": "known intrinsics (inline), or the path of a camera profile JSON (`calib/NAME.json`, relative "
                       "to the case file or the project); without it the focal length is estimated",
        "oneOf": [
            {"type": "string", "minLength": 1, "description": "path of a camera profile JSON, or of a T-Analyst/"
                                                              "SafeCross `.tacal` (Tsai camera with pose, imported "
                                                              "as `vidrecon calib import` does)"},
            _obj("inline intrinsics (OpenCV pinhole model)", {
                "fx": _num("focal length along u (px)", exclusiveMinimum=0),
                "fy": _num("focal length along v (px)", exclusiveMinimum=0),
                "cx": _num("principal point u (px)"),
                "cy": _num("principal point v (px)"),
                "dist": _arr("OpenCV distortion [k1, k2, p1, p2, k3] (or 8 with k4..k6); missing entries are 0",
                             _NUM, minItems=0, maxItems=8),
                "lens": {"enum": ["brown", "equidistant"],
                         "description": "lens model of dist: brown (OpenCV radial-tangential, the default) or "
                                        "equidistant (fisheye, OpenCV's cv2.fisheye: dist = [k1, k2, k3, k4])"},
                "width": {"type": "integer", "minimum": 1, "description": "image width the intrinsics belong to (px)"},
                "height": {"type": "integer", "minimum": 1,
                           "description": "image height the intrinsics belong to (px)"},
                "name": {"type": "string", "description": "free label of the camera"},
                "pose": _obj("known camera pose in the case's world (OpenCV: X_cam = R X_world + t); calibrate then "
                             "uses it instead of solving one, and checks it against the reference points", {
                    "rvec": _arr("Rodrigues rotation vector world -> camera (rad)", _NUM, 3),
                    "tvec": _arr("translation t (m)", _NUM, 3),
                }, required=("rvec", "tvec")),
            }, required=("fx", "fy", "cx", "cy")),
        ],
    },
    "reference_points": _arr("surveyed points with known world coordinates, picked in the video (calibration)", _obj(
        "one reference point", {
            "name": _name("unique name (letters, digits, _ . -)"),
            "world": _arr("world position [x, y, z] (m)", _NUM, 3),
            "frame": {"type": "integer", "minimum": 0, "description": "frame the point is picked in (default 0)"},
            "px": _PX,
            "refine": {"type": "boolean", "description": "refine the pick to the target's sub-pixel centre (default: "
                                                         "automatic; false keeps the pick as given)"},
        }, required=("name", "world"))),
    "track": _arr("points to follow through the video", _obj("one tracked point", {
        "name": _name("unique name (letters, digits, _ . -)"),
        "frame": {"type": "integer", "minimum": 0, "description": "frame the point is picked in; tracking starts there "
                                                                  "(default 0)"},
        "px": _PX,
        "plane": {**_PLANE, "description": "the plane the point moves in, " + _PLANE["description"]
                  + "; vehicle side at y = -0.85: [0, 1, 0, -0.85]; wheel hub at 0.33 m: [0, 0, 1, 0.33]"},
        "body": {"enum": list(BODIES), "description": "what the point is on: vehicle, pedestrian_head, static (camera "
                                                      "stability), free (a loose part in free flight: gravity check)"},
        "target": {"enum": ["auto", "quadrant", "circle", "ellipse", "blob", "texture", "wheel"],
                   "description": "target kind: quadrant (black/white crash-test marker, saddle-point centre), circle "
                                  "(wheel hub or rim, round marker: radial-symmetry centre), ellipse (hub or rim seen "
                                  "obliquely: point-symmetry centre), blob (unmarked head: LoG extremum), texture (any "
                                  "patch: NCC + affine ECC), wheel (a real wheel's hub, turning, with spokes, partly "
                                  "occluded: its rim ellipse's polar image matched over any turn, an occluded sector "
                                  "left out; never chosen by auto), auto (quadrant, circle, ellipse or texture, "
                                  "decided from the pick frame; default)"},
        "template_radius_px": {"type": "integer", "minimum": 3, "maximum": 64,
                               "description": "template half-size (px) for this point; default config.track."
                                              "template_radius_px"},
    }, required=("name", "plane", "body"))),
    "vehicle": _obj("staged test: which tracked points describe the vehicle (without this block the speed is "
                    "measured along the track of one point)", {
        "reference": _name("tracked point whose X(t), Z(t) are fitted (track[].name)"),
        "pitch_pair": _arr("two tracked points on the vehicle whose line gives the pitch", _NAME, 2),
        "check_points": _arr("tracked points predicted from the fitted motion and compared with their tracks", _NAME),
        "profile": {"type": "string", "minLength": 1,
                    "description": "simulate: vehicle profile (calib/vehicles/NAME.json or a name there)"},
        "reference_in_profile_m": _arr("simulate: where the reference point sits on the profile [x_from_front_m, "
                                       "z_from_ground_m] (m)", _NUM, 2),
    }, required=("reference",)),
    "impact_frame": {"type": "integer", "minimum": 0,
                     "description": "frame of first contact; the speed is reported there (else at a stated time)"},
    "pedestrian": _obj("the pedestrian (simulate)", {
        "height_m": _num("standing height (m)", exclusiveMinimum=0.3, maximum=2.5),
        "mass_kg": _num("mass (kg)", exclusiveMinimum=5, maximum=250),
        "sex": {"enum": ["male", "female"], "description": "segment proportions (de Leva 1996); default male"},
    }),
    "calibration": _obj("how to calibrate (docs/calibration.md)", {
        "method": {"enum": ["auto", "scale_bar", "two_pair", "homography", "pnp", "dlt"],
                   "description": "auto picks pnp (intrinsics known), homography (coplanar points) or dlt"},
        "distortion": {"type": "string", "minLength": 2,
                       "pattern": "^(auto|none|full|equidistant|(k1)?(k2)?(k3)?(p1)?(p2)?)$",
                       "description": "lens model fitted: auto (chosen coefficient by coefficient by F-tests, then "
                                      "the equidistant fisheye by BIC against it), none, full, equidistant (fisheye "
                                      "r = f theta), or the coefficients' names joined in this order, e.g. k1, k1k2, "
                                      "k2, k1k2p1"},
        "distortion_from_data": {"type": "boolean",
                                 "description": "the lens model `distortion` names was chosen from these data "
                                                "(diagnose's lens_distortion): the speed's interval averages over "
                                                "the lens forms the data do not clearly reject (docs/calibration.md)"},
        "refine": {"enum": ["scipy", "pycolmap"], "description": "refinement back-end"},
        "points": _arr("scale_bar: the two reference points of the bar", _NAME, 2),
        "pairs": _arr("two_pair: [[a1, a2], [a3, a4]]", _arr("one pair of reference points", _NAME, 2), 2),
        "plane": {**_PLANE, "description": "scale_bar/two_pair: the plane the scale applies in (default the vehicle "
                                           "reference's plane), " + _PLANE["description"]},
        "interpolation": {"enum": ["linear", "projective"], "description": "two_pair: how the scale is carried to "
                                                                           "the plane"},
    }),
    "config": {"type": "object", "description": "per-stage setting overrides {stage: {setting: value}} for the stages "
                                                + ", ".join(STAGES) + "; vidrecon/defaults/STAGE.toml documents every "
                                                "setting (e.g. {\"track\": {\"search_px\": 5}})",
               "additionalProperties": {"type": "object"}},
    "simulation": {"type": "object", "description": "simulate: scenario tables, and \"base\": "
                                                    "\"pipelines/scenarios/x.toml\" "
                                                    "to start from (docs/simulate.md)"},
    "notes": {"type": "string", "description": "free text"},
}, required=("video", "reference_points", "track"))


class _NonFinite:
    """A NaN/Infinity token in the JSON text (Python's json accepts them; a case must not)."""

    def __init__(self, token):
        self.token = token


def _non_finite(obj, path=""):
    """JSON paths of NaN/Infinity/overflowing numbers in a parsed document."""
    out = []
    if isinstance(obj, _NonFinite):
        out.append((path or "(top level)", f"{obj.token} is not allowed"))
    elif isinstance(obj, float) and not np.isfinite(obj):
        out.append((path or "(top level)", "the number overflows to infinity"))
    elif isinstance(obj, dict):
        for k, v in obj.items():
            out += _non_finite(v, f"{path}.{k}" if path else str(k))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            out += _non_finite(v, f"{path}[{i}]")
    return out


def parse_json_strict(path, text=None, what="case"):
    """json.loads refusing NaN/Infinity (and numbers that overflow to inf) with the field named."""
    path = Path(path)
    if text is None:
        try:
            text = path.read_text()
        except UnicodeDecodeError:
            raise CaseError(path, "", f"not a text (UTF-8) JSON {what} file") from None
        except OSError as e:
            raise CaseError(path, "", f"cannot read: {e.strerror}") from None
    try:
        doc = json.loads(text, parse_constant=_NonFinite)
    except json.JSONDecodeError as e:
        raise CaseError(path, "", f"not valid JSON: line {e.lineno} column {e.colno}: {e.msg}") from None
    except RecursionError:
        raise CaseError(path, "", "not valid JSON: nested too deeply") from None
    bad = _non_finite(doc)
    if bad:
        raise CaseError(path, bad[0][0], f"{bad[0][1]} (a finite number is needed)"
                        + (f" (and {len(bad) - 1} more: {', '.join(b[0] for b in bad[1:4])})" if len(bad) > 1 else ""))
    return doc


def _subschema(err):
    return err.schema if isinstance(err.schema, dict) else {}


def _message(err) -> str:
    """One schema error as 'field: what is wrong', naming unknown keys with the nearest valid one."""
    where = _field_path(err)
    if err.validator == "additionalProperties":
        props = list(_subschema(err).get("properties", {}))
        extra = [k for k in err.instance if k not in props]
        parts = []
        for k in extra:
            near = difflib.get_close_matches(str(k), props, n=1, cutoff=0.6)
            key = f"{where}.{k}" if where != "(top level)" else str(k)
            parts.append(f"{key}: unknown key" + (f" (did you mean {near[0]}?)" if near else
                                                   f" (known: {', '.join(props)})"))
        return "; ".join(parts)
    if err.validator == "propertyNames":
        allowed = list(_subschema(err).get("propertyNames", {}).get("enum", []))
        bad = err.instance
        near = difflib.get_close_matches(str(bad), allowed, n=1, cutoff=0.6)
        return (f"{where}.{bad}: unknown stage" + (f" (did you mean {near[0]}?)" if near else "")
                + f" (stages: {', '.join(allowed)})")
    if err.validator == "enum" and isinstance(err.instance, str):
        near = difflib.get_close_matches(err.instance, [str(x) for x in err.validator_value], n=1, cutoff=0.6)
        return (f"{where}: '{err.instance}' is not one of {', '.join(map(str, err.validator_value))}"
                + (f" (did you mean {near[0]}?)" if near else ""))
    if err.validator == "oneOf" and err.context:
        # camera: a string or an object -- report the branch matching the given type
        best = [e for e in err.context if e.validator != "type"]
        if not best:
            return f"{where}: must be a profile path (string) or an object {{fx, fy, cx, cy, dist, ...}}"
        return _message(best[0])
    msg = err.message
    if len(msg) > 160:
        msg = msg[:157] + "..."
    return f"{where}: {msg}"


def _field_path(err) -> str:
    out = ""
    for p in err.absolute_path:
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else str(p))
    return out or "(top level)"


def schema_errors(raw) -> list[str]:
    """Every schema problem of a parsed case, one 'field: what' string each (unknown keys first)."""
    validator = jsonschema.Draft202012Validator(SCHEMA)
    errs = sorted(validator.iter_errors(raw), key=lambda e: (e.validator != "additionalProperties",
                                                             list(map(str, e.absolute_path))))
    msgs, suggested = [], set()
    for e in errs:
        if e.validator == "required":
            missing = e.message.split("'")[1] if "'" in e.message else ""
            if (_field_path(e), missing) in suggested:
                continue  # already named as the likely typo of an unknown key
        if e.validator == "additionalProperties":
            props = list(_subschema(e).get("properties", {}))
            for k in e.instance:
                if k not in props:
                    for near in difflib.get_close_matches(str(k), props, n=1, cutoff=0.6):
                        suggested.add((_field_path(e), near))
        m = _message(e)
        if m not in msgs:
            msgs.append(m)
    return msgs


@dataclass
class RefPoint:
    name: str
    world: np.ndarray  # (3,) m
    frame: int
    px: np.ndarray | None  # (2,) px, OpenCV convention
    refine: bool | None = None  # None: auto


@dataclass
class TrackPoint:
    name: str
    frame: int
    px: np.ndarray | None
    plane: np.ndarray  # (4,) n.X = d, n unit
    body: str
    target: str = "auto"
    template_radius_px: int | None = None


@dataclass
class Case:
    path: Path
    raw: dict
    video: Path
    fps: float | None
    camera: dict | None
    reference_points: list[RefPoint]
    track: list[TrackPoint]
    vehicle: dict | None
    impact_frame: int | None
    pedestrian: dict | None
    calibration: dict = field(default_factory=dict)
    config: dict = field(default_factory=dict)
    interlace: str = "auto"  # auto | none | top | bottom (vidrecon.video.interlace_view)

    @property
    def folder(self) -> Path:
        return self.path.parent

    def track_point(self, name) -> TrackPoint | None:
        return next((t for t in self.track if t.name == name), None)


def project_root() -> Path:
    """The folder holding vidrecon's data folders (calib/, samples/, pipelines/): $VIDRECON_ROOT when
    set, else the source checkout the package runs from (editable install), else the current folder
    when it is a checkout (a plain `pip install .` puts only the package in site-packages)."""
    env = os.environ.get("VIDRECON_ROOT")
    if env:
        return Path(env).resolve()
    here = Path(__file__).resolve().parents[1]
    if (here / "calib").is_dir():
        return here
    cwd = Path.cwd()
    return cwd if (cwd / "calib").is_dir() else here


def _resolve_camera(case_path: Path, cam):
    if cam is None or isinstance(cam, dict):
        return cam
    for base in (case_path.parent, project_root()):
        try:
            p = (base / cam).resolve()
            found = p.is_file()
        except (OSError, ValueError):
            raise CaseError(case_path, "camera", f"'{cam}' is not a usable path") from None
        if found and p.suffix.lower() == ".tacal":
            try:
                intr = camera_block(p)
            except VidreconError as e:
                raise CaseError(case_path, "camera", str(e)) from None
            intr["profile"] = str(p)
            return intr
        if found:
            prof = parse_json_strict(p, what="camera profile")
            intr = prof.get("camera", prof) if isinstance(prof, dict) else None
            if not isinstance(intr, dict):
                raise CaseError(p, "camera", "camera profile must be an object with fx, fy, cx, cy")
            missing = [k for k in ("fx", "fy", "cx", "cy") if k not in intr]
            if missing:
                raise CaseError(p, "camera", f"camera profile lacks {', '.join(missing)}")
            intr_schema = SCHEMA["properties"]["camera"]["oneOf"][1]
            errs = [_message(e) for e in jsonschema.Draft202012Validator(
                {**intr_schema, "additionalProperties": True}).iter_errors(intr)]
            if errs:
                raise CaseError(p, "", "camera profile: " + "; ".join(errs))
            intr = dict(intr)
            intr["profile"] = str(p)
            return intr
    raise CaseError(case_path, "camera", f"camera profile '{cam}' not found next to the case or in the project")


def _config_problems(config: dict) -> list[str]:
    """A "config" table that names no stage's settings, or a key that is not a setting, is an error
    naming it and the valid ones (`"moton"` -> did you mean 'motion')."""
    out = []
    valid = config_tables()
    for name, table in config.items():
        if name not in valid:
            out.append(unknown_message("config", name, valid))
            continue
        try:
            deep_merge(load_defaults(name), table if isinstance(table, dict) else {}, f"config.{name}")
        except VidreconError as e:
            out.append(str(e))
    return out


def load_case(path) -> Case:
    """Load and validate a case file; raise CaseError naming every wrong field."""
    path = Path(path).resolve()
    if not path.exists():
        raise CaseError(path, "", "case file not found")
    if path.is_dir():
        raise CaseError(path, "", "is a folder, not a case file")
    raw = parse_json_strict(path)
    msgs = schema_errors(raw)
    if msgs:
        raise CaseError(path, "", "invalid case: " + "; ".join(msgs))

    problems = []
    try:
        video = (path.parent / raw["video"]).resolve()
        video_found = video.exists()
    except (OSError, ValueError):
        raise CaseError(path, "video", f"'{raw['video']}' is not a usable path") from None
    if not video_found:
        problems.append(f"video: '{raw['video']}' not found (resolved to {video})")

    names = {}
    refs = []
    for i, r in enumerate(raw["reference_points"]):
        if r["name"] in names:
            problems.append(f"reference_points[{i}].name: '{r['name']}' used twice")
        names[r["name"]] = "reference"
        refs.append(RefPoint(r["name"], np.asarray(r["world"], float), int(r.get("frame", 0)),
                             None if "px" not in r else np.asarray(r["px"], float), r.get("refine")))
    tracks = []
    for i, t in enumerate(raw["track"]):
        if t["name"] in names:
            problems.append(f"track[{i}].name: '{t['name']}' used twice")
        names[t["name"]] = "track"
        plane = np.asarray(t["plane"], float)
        big = float(np.abs(plane[:3]).max())
        if big < 1e-9:
            problems.append(f"track[{i}].plane: normal [a,b,c] is zero; plane is [a,b,c,d] with a*x+b*y+c*z=d")
            big = 1.0
            plane = np.array([0.0, 0.0, 1.0, 0.0])  # placeholder: the case is refused below
        plane = plane / big  # scaled first: |n| of [1e308, ...] would overflow
        n = np.linalg.norm(plane[:3])
        tracks.append(TrackPoint(t["name"], int(t.get("frame", 0)),
                                 None if "px" not in t else np.asarray(t["px"], float),
                                 plane / n, t["body"], t.get("target", "auto"), t.get("template_radius_px")))
    veh = raw.get("vehicle")
    if veh:
        tnames = {t.name for t in tracks}
        for key in ("reference",):
            if veh[key] not in tnames:
                problems.append(f"vehicle.{key}: '{veh[key]}' is not a tracked point (track[].name)")
        for key in ("pitch_pair", "check_points"):
            for j, nme in enumerate(veh.get(key, [])):
                if nme not in tnames:
                    problems.append(f"vehicle.{key}[{j}]: '{nme}' is not a tracked point (track[].name)")
    cal = raw.get("calibration", {})
    rnames = {r.name for r in refs}
    for j, nme in enumerate(cal.get("points", [])):
        if nme not in rnames:
            problems.append(f"calibration.points[{j}]: '{nme}' is not a reference point (reference_points[].name)")
    for j, pair in enumerate(cal.get("pairs", [])):
        for k, nme in enumerate(pair):
            if nme not in rnames:
                problems.append(f"calibration.pairs[{j}][{k}]: '{nme}' is not a reference point "
                                "(reference_points[].name)")
    if "plane" in cal and float(np.abs(np.asarray(cal["plane"][:3], float)).max()) < 1e-9:
        problems.append("calibration.plane: normal [a,b,c] is zero; plane is [a,b,c,d] with a*x+b*y+c*z=d")
    problems += _config_problems(raw.get("config") or {})
    if problems:
        raise CaseError(path, "", "invalid case: " + "; ".join(problems))
    camera = _resolve_camera(path, raw.get("camera"))
    return Case(path=path, raw=raw, video=video, fps=raw.get("fps"), camera=camera, reference_points=refs,
                track=tracks, vehicle=veh, impact_frame=raw.get("impact_frame"), pedestrian=raw.get("pedestrian"),
                calibration=raw.get("calibration", {}), config=raw.get("config", {}),
                interlace=raw.get("interlace", "auto"))
