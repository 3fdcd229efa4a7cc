"""docs/case-reference.md, generated from the case schema (vidrecon.case.SCHEMA).

  python -m vidrecon.casedoc            rewrite docs/case-reference.md
  python -m vidrecon.casedoc --check    exit 1 when the page is out of date (tests/test_case_schema.py)
"""
from __future__ import annotations

import json
import sys

from vidrecon.case import SCHEMA, project_root

HEADER = """# Case file reference (`case.json`)

Generated from the schema in `vidrecon/case.py` by `python -m vidrecon.casedoc`; do not edit by hand
(`tests/test_case_schema.py` fails when this page and the schema differ).

A case file is JSON. Conventions: world frame X along vehicle travel, Z up, Y lateral, right-handed,
metres; times in seconds; pixels in OpenCV's convention (origin at the centre of the top-left pixel).
Rules every key obeys:

- NaN, Infinity and numbers that overflow a double are refused with the field named (Python's JSON
  reader accepts them; vidrecon does not).
- Unknown keys are refused and named with the nearest valid key (`fsp: unknown key (did you mean fps?)`),
  except inside `config` (checked against `vidrecon/defaults/STAGE.toml`: unknown settings and values of
  the wrong kind are refused the same way) and `simulation` (checked by `vidrecon simulate`).
- Names are letters, digits, `_`, `.`, `-`; every reference and track name is unique.
- The calibration checks the world frame (vidrecon/worldcheck.py): a left-handed reference set, a
  camera below the ground and a tracked plane beyond the ground are errors naming the fix.
"""


def _type(s) -> str:
    if "enum" in s:
        return " \\| ".join(f"`{json.dumps(v)}`" for v in s["enum"])
    if "oneOf" in s:
        return " or ".join(_type(b) for b in s["oneOf"])
    t = s.get("type", "any")
    if t == "array":
        it = s.get("items", {})
        n = ""
        if "minItems" in s and s.get("minItems") == s.get("maxItems"):
            n = f"[{s['minItems']}]"
        elif "maxItems" in s:
            n = f"[{s.get('minItems', 0)}..{s['maxItems']}]"
        inner = "object" if it.get("type") == "object" else _type(it)
        return f"array{n} of {inner}"
    return t


def _limits(s) -> str:
    out = []
    for k, sym in (("exclusiveMinimum", ">"), ("minimum", ">="), ("maximum", "<="), ("exclusiveMaximum", "<")):
        if k in s:
            out.append(f"{sym} {s[k]}")
    if s.get("minLength"):
        out.append("not empty")
    if "pattern" in s or "pattern" in s.get("items", {}):
        out.append("name")
    return ", ".join(out)


def _rows(props, required, prefix, out, sections):
    for k, s in props.items():
        key = f"{prefix}{k}"
        req = "yes" if k in required else ""
        desc = s.get("description", "")
        out.append(f"| `{key}` | {_type(s)} | {req} | {desc} | {_limits(s)} |")
        sub = None
        if s.get("type") == "object" and "properties" in s:
            sub = (key, s)
        elif s.get("type") == "array" and s.get("items", {}).get("type") == "object":
            sub = (f"{key}[]", s["items"])
        elif "oneOf" in s:
            sub = next(((key, b) for b in s["oneOf"] if b.get("type") == "object"), None)
        if sub:
            sections.append(sub)


def render() -> str:
    lines = [HEADER, "## Top level", "", SCHEMA["description"], ""]
    sections = []
    tab = ["| key | type | required | meaning | limits |", "|---|---|---|---|---|"]
    _rows(SCHEMA["properties"], SCHEMA.get("required", []), "", tab, sections)
    lines += tab
    while sections:
        key, s = sections.pop(0)
        lines += ["", f"## `{key}`", "", s.get("description", ""), ""]
        tab = ["| key | type | required | meaning | limits |", "|---|---|---|---|---|"]
        _rows(s["properties"], s.get("required", []), f"{key}.", tab, sections)
        lines += tab
    lines += ["", "## Example", "", "```json", json.dumps(EXAMPLE, indent=2), "```", ""]
    return "\n".join(lines)


EXAMPLE = {
    "video": "video.mp4",
    "fps": 250.0,
    "camera": {"fx": 1100, "fy": 1100, "cx": 639.5, "cy": 359.5, "dist": [0, 0, 0, 0, 0]},
    "reference_points": [{"name": "a1", "world": [0.0, 0.0, 0.0], "frame": 0, "px": [612.3, 451.9]}],
    "track": [{"name": "P0", "frame": 0, "px": [233.1, 390.4], "plane": [0, 1, 0, -0.85], "body": "vehicle",
               "target": "quadrant"}],
    "vehicle": {"reference": "P0", "pitch_pair": ["P1", "P2"], "check_points": ["Q1", "Q2"]},
    "impact_frame": 37,
    "pedestrian": {"height_m": 1.75, "mass_kg": 70},
    "config": {"track": {"template_radius_px": 12}},
}


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    path = project_root() / "docs" / "case-reference.md"
    text = render()
    if "--check" in argv:
        ok = path.exists() and path.read_text() == text
        if not ok:
            print(f"{path} is out of date: run python -m vidrecon.casedoc", file=sys.stderr)
        return 0 if ok else 1
    path.write_text(text)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
