"""A scenario's measured outcome ([measured]) and the priors of its approximated inputs ([priors]).

[measured]  what the real event showed, each value with its 1-sigma uncertainty:
    source = "..."
    [measured.events]            seconds from the first vehicle-pedestrian contact
    head_vehicle_contact_s = {value = 0.145, sigma = 0.01}
    head_vehicle_contact_s = {absent = true, note = "no head-vehicle contact in the test"}
    separation_s / first_ground_contact_s / head_ground_contact_s   the same forms
    [measured.throw_distance_m]  {value, sigma}     body CG X at rest minus at first contact (m)
    [measured.rest_position_m]   {value = [x, y], sigma}   body CG at rest, world X, Y (m)
    [measured.ground_contact_mechanism]  {value = "M1", matches = ["head-first"]}: the label as the
        source names it, and the simulator's mechanism names that count as the same; without
        `matches` it is recorded, not compared.
    [measured.forehead]          {t_s = [...], x_m = [...], z_m = [...], sigma_m}  from first contact
The residual of a run is the vector of (simulated - measured) / sigma over every item (forehead:
X and Z at each sample). An event measured absent but simulated (or the reverse) counts
ABSENT_PENALTY sigma; a mechanism that does not match counts MECHANISM_PENALTY sigma. A run cut
short by its duration before a measured event is censored: at least (end of the run - measured) / sigma.

[priors.NAME]  one approximated input: key (scenario override key), low, high (bounds of the
    fit and of a uniform prior), optional dist = "normal" with mean/sd, group = vehicle | rig |
    pedestrian | ground (what it belongs to: calibration transfers vehicle/rig/ground inputs to
    other tests with the same vehicle), note = where the range comes from.
Defaults: vidrecon/defaults/sim_priors.toml (every [approx] input of the scenario files); a
scenario's [priors] replaces entries by name or adds new ones.
"""
from __future__ import annotations

import copy
import tomllib
from pathlib import Path

import jsonschema

from vidrecon.errors import VidreconError

EVENTS = ("head_vehicle_contact_s", "separation_s", "first_ground_contact_s", "head_ground_contact_s")
ABSENT_PENALTY = 3.0
MECHANISM_PENALTY = 2.0
PRIORS_PATH = Path(__file__).resolve().parents[1] / "defaults" / "sim_priors.toml"
GROUPS = ("vehicle", "rig", "pedestrian", "ground")

_VAL = {"type": "object", "additionalProperties": False, "required": ["value", "sigma"],
        "properties": {"value": {"type": "number"}, "sigma": {"type": "number", "exclusiveMinimum": 0},
                       "note": {"type": "string"}}}
_EVENT = {"oneOf": [_VAL, {"type": "object", "additionalProperties": False, "required": ["absent"],
                           "properties": {"absent": {"const": True}, "note": {"type": "string"}}}]}
MEASURED_SCHEMA = {
    "type": "object", "additionalProperties": False,
    "properties": {
        "source": {"type": "string"},
        "events": {"type": "object", "additionalProperties": False, "properties": {e: _EVENT for e in EVENTS}},
        "throw_distance_m": _VAL,
        "rest_position_m": {"type": "object", "additionalProperties": False, "required": ["value", "sigma"],
                            "properties": {"value": {"type": "array", "items": {"type": "number"},
                                                     "minItems": 2, "maxItems": 2},
                                           "sigma": {"type": "number", "exclusiveMinimum": 0},
                                           "note": {"type": "string"}}},
        "ground_contact_mechanism": {"type": "object", "additionalProperties": False, "required": ["value"],
                                     "properties": {"value": {"type": "string"},
                                                    "matches": {"type": "array", "items": {"type": "string"}},
                                                    "note": {"type": "string"}}},
        "forehead": {"type": "object", "additionalProperties": False,
                     "required": ["t_s", "x_m", "z_m", "sigma_m"],
                     "properties": {"t_s": {"type": "array", "items": {"type": "number"}, "minItems": 1},
                                    "x_m": {"type": "array", "items": {"type": "number"}},
                                    "z_m": {"type": "array", "items": {"type": "number"}},
                                    "sigma_m": {"type": "number", "exclusiveMinimum": 0},
                                    "source": {"type": "string"}}},
    },
}
PRIOR_SCHEMA = {
    "type": "object", "additionalProperties": False, "required": ["key", "low", "high"],
    "properties": {"key": {"type": "string", "minLength": 1}, "low": {"type": "number"}, "high": {"type": "number"},
                   "dist": {"enum": ["uniform", "normal"]}, "mean": {"type": "number"},
                   "sd": {"type": "number", "exclusiveMinimum": 0}, "group": {"enum": list(GROUPS)},
                   "candidate": {"type": "boolean"}, "note": {"type": "string"}},
}


def _errors(schema, doc, where) -> list[str]:
    out = []
    for e in sorted(jsonschema.Draft202012Validator(schema).iter_errors(doc), key=lambda e: list(e.path)):
        field = ".".join([where, *(str(p) for p in e.path)])
        out.append(f"{field}: {e.message}")
    return out


def validate_measured(m: dict, where: str = "measured") -> dict:
    errs = _errors(MEASURED_SCHEMA, m, where)
    f = m.get("forehead") if isinstance(m, dict) else None
    if not errs and f and not len(f["t_s"]) == len(f["x_m"]) == len(f["z_m"]):
        errs.append(f"{where}.forehead: t_s, x_m and z_m must have the same length")
    if errs:
        raise VidreconError("; ".join(errs))
    return m


def validate_priors(p: dict, where: str = "priors") -> dict:
    if not isinstance(p, dict):
        raise VidreconError(f"{where}: must be a table of [priors.NAME] tables")
    errs = []
    for name, spec in p.items():
        e = _errors(PRIOR_SCHEMA, spec, f"{where}.{name}")
        if not e and not spec["low"] < spec["high"]:
            e = [f"{where}.{name}: low {spec['low']} must be < high {spec['high']}"]
        if not e and spec.get("dist") == "normal" and not ("mean" in spec and "sd" in spec):
            e = [f"{where}.{name}: dist = \"normal\" needs mean and sd"]
        errs += e
    if errs:
        raise VidreconError("; ".join(errs))
    return p


def default_priors() -> dict:
    d = tomllib.loads(PRIORS_PATH.read_text())
    return validate_priors(d.get("priors", {}), str(PRIORS_PATH))


def priors_for(raw_scenario: dict) -> dict:
    """Defaults (sim_priors.toml) <- the scenario's [priors] (by name). {name: spec}."""
    out = default_priors()
    for name, spec in (raw_scenario.get("priors") or {}).items():
        out[name] = dict(out.get(name, {}), **spec)
    return validate_priors(out)


def measured_items(m: dict) -> list[dict]:
    """The measured quantities as a flat list of {name, value, sigma | absent | matches}."""
    out = []
    for e in EVENTS:
        v = (m.get("events") or {}).get(e)
        if v is not None:
            out.append({"name": e, **copy.deepcopy(v)})
    if "throw_distance_m" in m:
        out.append({"name": "throw_distance_m", **m["throw_distance_m"]})
    if "rest_position_m" in m:
        rp = m["rest_position_m"]
        for i, ax in enumerate("xy"):
            out.append({"name": f"rest_position_{ax}_m", "value": rp["value"][i], "sigma": rp["sigma"]})
    g = m.get("ground_contact_mechanism")
    if g and g.get("matches"):
        out.append({"name": "ground_contact_mechanism", "label": g["value"], "matches": list(g["matches"])})
    f = m.get("forehead")
    if f:
        for i, t in enumerate(f["t_s"]):
            for ax in ("x", "z"):
                out.append({"name": f"forehead_{ax}_m@{t:g}", "value": f[f"{ax}_m"][i], "sigma": f["sigma_m"],
                            "t_s": t, "axis": ax})
    return out


# the simulator's key for a measured quantity where the names differ: the measured separation is the
# body leaving the vehicle as seen on the video, i.e. the end of the last vehicle contact before the
# first landing (separation_s of sim.json also counts a vehicle contact after the landing)
SIM_KEY = {"separation_s": "last_vehicle_contact_before_landing_s"}


def simulated_value(item: dict, scalars: dict):
    n = item["name"]
    return scalars.get(SIM_KEY.get(n, n))


def residual(items: list[dict], scalars: dict) -> list[float]:
    """(simulated - measured) / sigma per item (see the module docstring for absent events / mechanism).
    A run cut short by its duration (scalars stop_reason "duration_after_contact", t_end_s = its last
    time from the first contact) that has not yet had a measured event is censored: the event comes
    after t_end_s at the earliest, so its residual is max(ABSENT_PENALTY, (t_end_s - measured) / sigma)."""
    t_end = scalars.get("t_end_s") if scalars.get("stop_reason") == "duration_after_contact" else None
    r = []
    for it in items:
        s = simulated_value(it, scalars)
        if "matches" in it:
            r.append(0.0 if s in it["matches"] else MECHANISM_PENALTY)
        elif it.get("absent"):
            r.append(0.0 if s is None else ABSENT_PENALTY)
        elif s is None and t_end is not None and it["name"] in EVENTS:
            r.append(max(ABSENT_PENALTY, (float(t_end) - float(it["value"])) / float(it["sigma"])))
        elif s is None:
            r.append(ABSENT_PENALTY)
        else:
            r.append((float(s) - float(it["value"])) / float(it["sigma"]))
    return r


def forehead_times(items: list[dict]) -> list[float]:
    return sorted({it["t_s"] for it in items if "t_s" in it})


__all__ = ["EVENTS", "default_priors", "forehead_times", "measured_items", "priors_for", "residual",
           "simulated_value", "validate_measured", "validate_priors"]
