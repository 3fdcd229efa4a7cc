"""The case file (case.json): what the user knows about one video.

Contract (extend, do not break):
  video            path relative to the case file: a video file or a folder of numbered images
  fps              optional; else from the container timestamps
  camera           optional intrinsics {fx, fy, cx, cy, dist[5]} (OpenCV model, px), or a path
                   to a camera profile JSON (e.g. "calib/NAME.json"), relative to the case file
                   or to the project root
  reference_points [{name, world[3] (m), frame, px[2] (optional until picked)}]
  track            [{name, frame, px[2] (optional until picked), plane[4], body}]
                   plane is n.X = d in world metres; body in vehicle|pedestrian_head|static|free
  vehicle          optional {reference, pitch_pair[2], check_points[]}
  impact_frame     optional int
  pedestrian       optional {height_m, mass_kg}
  calibration      optional {method: auto|scale_bar|two_pair|homography|pnp|dlt,
                   distortion: auto|none|k1|k1k2|k1k2k3|full, refine: scipy|pycolmap,
                   points[2] (scale_bar: the two reference points of the bar),
                   pairs[2][2] (two_pair: [[a1, a2], [a3, a4]]), plane[4] (scale_bar/two_pair:
                   the plane the scale applies in; default the vehicle reference's plane),
                   interpolation: linear|projective (two_pair)}
  config           optional per-stage overrides {stage: {...}}
Pixels follow OpenCV: origin at the centre of the top-left pixel.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import jsonschema
import numpy as np

from vidrecon.errors import CaseError

BODIES = ("vehicle", "pedestrian_head", "static", "free")

_NUM = {"type": "number"}
_PX = {"type": "array", "items": _NUM, "minItems": 2, "maxItems": 2}
_NAME = {"type": "string", "minLength": 1, "pattern": r"^[A-Za-z0-9_.\-]+$"}

SCHEMA = {
    "type": "object",
    "required": ["video", "reference_points", "track"],
    "properties": {
        "video": {"type": "string", "minLength": 1},
        "fps": {"type": "number", "exclusiveMinimum": 0},
        "camera": {
            "oneOf": [
                {"type": "string", "minLength": 1},
                {
                    "type": "object",
                    "required": ["fx", "fy", "cx", "cy"],
                    "properties": {
                        "fx": {"type": "number", "exclusiveMinimum": 0},
                        "fy": {"type": "number", "exclusiveMinimum": 0},
                        "cx": _NUM,
                        "cy": _NUM,
                        "dist": {"type": "array", "items": _NUM, "minItems": 0, "maxItems": 8},
                        "width": {"type": "integer", "minimum": 1},
                        "height": {"type": "integer", "minimum": 1},
                        "name": {"type": "string"},
                    },
                },
            ]
        },
        "reference_points": {
            "type": "array",
            "items": {
                "type": "object",
                "required": ["name", "world"],
                "properties": {
                    "name": _NAME,
                    "world": {"type": "array", "items": _NUM, "minItems": 3, "maxItems": 3},
                    "frame": {"type": "integer", "minimum": 0},
                    "px": _PX,
                    "refine": {"type": "boolean"},
                },
            },
        },
        "track": {
            "type": "array",
            "items": {
                "type": "object",
                "required": ["name", "plane", "body"],
                "properties": {
                    "name": _NAME,
                    "frame": {"type": "integer", "minimum": 0},
                    "px": _PX,
                    "plane": {"type": "array", "items": _NUM, "minItems": 4, "maxItems": 4},
                    "body": {"enum": list(BODIES)},
                    "target": {"enum": ["auto", "quadrant", "texture"]},
                    "template_radius_px": {"type": "integer", "minimum": 3, "maximum": 64},
                },
            },
        },
        "vehicle": {
            "type": "object",
            "required": ["reference"],
            "properties": {
                "reference": _NAME,
                "pitch_pair": {"type": "array", "items": _NAME, "minItems": 2, "maxItems": 2},
                "check_points": {"type": "array", "items": _NAME},
            },
        },
        "impact_frame": {"type": "integer", "minimum": 0},
        "pedestrian": {
            "type": "object",
            "properties": {
                "height_m": {"type": "number", "exclusiveMinimum": 0.3, "maximum": 2.5},
                "mass_kg": {"type": "number", "exclusiveMinimum": 5, "maximum": 250},
            },
        },
        "calibration": {
            "type": "object",
            "additionalProperties": False,
            "properties": {
                "method": {"enum": ["auto", "scale_bar", "two_pair", "homography", "pnp", "dlt"]},
                "distortion": {"enum": ["auto", "none", "k1", "k1k2", "k1k2k3", "full"]},
                "refine": {"enum": ["scipy", "pycolmap"]},
                "points": {"type": "array", "items": _NAME, "minItems": 2, "maxItems": 2},
                "pairs": {"type": "array", "items": {"type": "array", "items": _NAME, "minItems": 2, "maxItems": 2},
                          "minItems": 2, "maxItems": 2},
                "plane": {"type": "array", "items": _NUM, "minItems": 4, "maxItems": 4},
                "interpolation": {"enum": ["linear", "projective"]},
            },
        },
        "config": {"type": "object"},
        "notes": {"type": "string"},
    },
}


def _field_path(err) -> str:
    out = ""
    for p in err.absolute_path:
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else str(p))
    return out or "(top level)"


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

    @property
    def folder(self) -> Path:
        return self.path.parent

    def track_point(self, name) -> TrackPoint | None:
        return next((t for t in self.track if t.name == name), None)


def project_root() -> Path:
    return Path(__file__).resolve().parents[1]


def _resolve_camera(case_path: Path, cam):
    if cam is None or isinstance(cam, dict):
        return cam
    for base in (case_path.parent, project_root()):
        p = (base / cam).resolve()
        if p.exists():
            try:
                prof = json.loads(p.read_text())
            except json.JSONDecodeError as e:
                raise CaseError(p, "", f"camera profile is not valid JSON: {e.msg} (line {e.lineno})") from None
            intr = prof.get("camera", prof)
            missing = [k for k in ("fx", "fy", "cx", "cy") if k not in intr]
            if missing:
                raise CaseError(p, "camera", f"camera profile lacks {', '.join(missing)}")
            intr = dict(intr)
            intr["profile"] = str(p)
            return intr
    raise CaseError(case_path, "camera", f"camera profile '{cam}' not found next to the case or in the project")


def _config_problems(config: dict) -> list[str]:
    """A "config" table that names no stage's settings, or a key that is not a setting, is an error
    naming it and the valid ones (`"moton"` -> did you mean 'motion')."""
    from vidrecon.config import deep_merge, load_defaults
    from vidrecon.errors import VidreconError, unknown_message
    from vidrecon.stages import config_tables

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
    try:
        raw = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise CaseError(path, "", f"not valid JSON: line {e.lineno} column {e.colno}: {e.msg}") from None
    validator = jsonschema.Draft202012Validator(SCHEMA)
    errs = sorted(validator.iter_errors(raw), key=lambda e: list(map(str, e.absolute_path)))
    if errs:
        msgs = [f"{_field_path(e)}: {e.message}" for e in errs]
        raise CaseError(path, "", "invalid case:\n  " + "\n  ".join(msgs))

    problems = []
    video = (path.parent / raw["video"]).resolve()
    if not video.exists():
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
        n = np.linalg.norm(plane[:3])
        if n < 1e-9:
            problems.append(f"track[{i}].plane: normal [a,b,c] is zero; plane is [a,b,c,d] with a*x+b*y+c*z=d")
            n = 1.0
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
    if "plane" in cal and np.linalg.norm(cal["plane"][:3]) < 1e-9:
        problems.append("calibration.plane: normal [a,b,c] is zero; plane is [a,b,c,d] with a*x+b*y+c*z=d")
    problems += _config_problems(raw.get("config") or {})
    if problems:
        raise CaseError(path, "", "invalid case:\n  " + "\n  ".join(problems))
    camera = _resolve_camera(path, raw.get("camera"))
    return Case(path=path, raw=raw, video=video, fps=raw.get("fps"), camera=camera, reference_points=refs,
                track=tracks, vehicle=veh, impact_frame=raw.get("impact_frame"), pedestrian=raw.get("pedestrian"),
                calibration=raw.get("calibration", {}), config=raw.get("config", {}))
