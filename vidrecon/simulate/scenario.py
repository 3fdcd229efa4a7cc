"""Scenario files (pipelines/scenarios/*.toml): load, merge with defaults, apply overrides, resolve.

A scenario holds the physical inputs of one reconstruction (vehicle profile and motion,
pedestrian, contact characteristics, friction); its [sim] table overrides the numerical stage
settings (vidrecon/defaults/simulate.toml). Every key is checked against
scenario_defaults.toml: an unknown key or a wrong type is an error naming the key.

Overrides (command line --set KEY=VALUE, --overrides FILE, sweep parameters) are dotted paths
into the scenario (e.g. pedestrian.mass_kg, contact.regions.bonnet.stiffness_Npm,
sim.timestep_s) or one of the shortcuts in SHORTCUTS.
"""
from __future__ import annotations

import copy
import json
import tomllib
from pathlib import Path

from vidrecon.config import deep_merge, load_defaults
from vidrecon.errors import VidreconError
from vidrecon.simulate import joints as jt, measured as ms, pedestrian as ped, vehicle as veh
from vidrecon.simulate.vehicle import REGIONS, resolve_data_path

DEFAULTS_PATH = Path(__file__).with_name("scenario_defaults.toml")
OPEN_TABLES = {("pedestrian", "joint_angles_deg"), ("pedestrian", "joint_offsets_deg"),
               ("contact", "regions"), ("sim",)}

# shortcut -> dotted path
SHORTCUTS = {
    "speed_mps": "vehicle.motion.speed_mps",
    "speed_kph": "vehicle.motion.speed_kph",
    "contact_stiffness_scale": "contact.stiffness_scale",
    "ground_stiffness_scale": "contact.ground_stiffness_scale",
    "hysteresis_slope_scale": "contact.hysteresis_slope_scale",
    "contact_damping_scale": "contact.damping_scale",
    "contact_damping_add_Nspm": "contact.damping_add_Nspm",
    "joint_damping_scale": "pedestrian.joint_damping_scale",
    "friction_car_pedestrian": "friction.car_pedestrian",
    "friction_pedestrian_ground": "friction.pedestrian_ground",
    "pedestrian_height_m": "pedestrian.height_m",
    "pedestrian_mass_kg": "pedestrian.mass_kg",
    "timestep_s": "sim.timestep_s",
}


def scenario_defaults() -> dict:
    return tomllib.loads(DEFAULTS_PATH.read_text())


def load_scenario_file(path) -> dict:
    """Read a scenario TOML (no merging). Adds "_path" (absolute)."""
    path = Path(path)
    if not path.is_file():
        raise VidreconError(f"{path}: scenario file not found")
    try:
        raw = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise VidreconError(f"{path}: not valid TOML: {e}") from None
    raw["_path"] = str(path.resolve())
    return raw


def _typecheck(default, value, where):
    if isinstance(default, bool):
        ok = isinstance(value, bool)
    elif isinstance(default, (int, float)):
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
    elif isinstance(default, str):
        ok = isinstance(value, str)
    elif isinstance(default, list):
        ok = isinstance(value, list) and (not default or len(value) == len(default))
    elif isinstance(default, dict):
        ok = isinstance(value, dict)
    else:
        ok = True
    if not ok:
        want = type(default).__name__ + (f" of length {len(default)}" if isinstance(default, list) and default else "")
        raise VidreconError(f"{where}: {value!r} must be a {want}")


def merge(base: dict, over: dict, where: str = "scenario", path=()) -> dict:
    out = copy.deepcopy(base)
    for k, v in over.items():
        if k.startswith("_"):
            out[k] = v
            continue
        if path + (k,) in OPEN_TABLES or path in OPEN_TABLES:
            if not isinstance(v, dict) and path + (k,) in OPEN_TABLES:
                raise VidreconError(f"{where}.{k}: must be a table")
            if isinstance(v, dict) and isinstance(out.get(k), dict):
                out[k] = merge_open(out[k], v)
            else:
                out[k] = copy.deepcopy(v)
            continue
        if k not in out:
            raise VidreconError(f"{where}.{k}: unknown key (known: "
                                f"{', '.join(sorted(x for x in out if not x.startswith('_')))})")
        _typecheck(out[k], v, f"{where}.{k}")
        if isinstance(out[k], dict):
            out[k] = merge(out[k], v, f"{where}.{k}", path + (k,))
        else:
            out[k] = float(v) if isinstance(out[k], float) and not isinstance(v, bool) else copy.deepcopy(v)
    return out


def merge_open(a: dict, b: dict) -> dict:
    out = copy.deepcopy(a)
    for k, v in b.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = merge_open(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def parse_value(text: str):
    """A --set value: TOML literal (number, bool, string, array), else a bare string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def parse_set_args(items) -> dict:
    out = {}
    for it in items or ():
        if "=" not in it:
            raise VidreconError(f"--set {it}: expected KEY=VALUE (e.g. pedestrian.mass_kg=70)")
        k, v = it.split("=", 1)
        out[k.strip()] = parse_value(v.strip())
    return out


def load_overrides_file(path) -> dict:
    """Overrides from a TOML or JSON file: nested tables or dotted keys."""
    path = Path(path)
    if not path.is_file():
        raise VidreconError(f"{path}: overrides file not found")
    text = path.read_text()
    try:
        d = json.loads(text) if path.suffix.lower() == ".json" else tomllib.loads(text)
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as e:
        raise VidreconError(f"{path}: cannot parse overrides: {e}") from None
    return d


def _flatten(d: dict, prefix="") -> dict:
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict) and v:
            out.update(_flatten(v, key + "."))
        else:
            out[key] = v
    return out


def _is_open(prefix) -> bool:
    return any(tuple(prefix[:j]) in OPEN_TABLES for j in range(1, len(prefix) + 1))


def apply_overrides(scn: dict, overrides: dict | None) -> dict:
    """Apply overrides (dotted keys or nested tables; shortcuts in SHORTCUTS; joint_offsets_deg /
    joint_angles_deg tables at top level mean pedestrian.*) to a merged scenario."""
    if not overrides:
        return scn
    scn = copy.deepcopy(scn)
    for key, val in _flatten(overrides).items():
        head = key.split(".")[0]
        if head in ("joint_offsets_deg", "joint_angles_deg"):
            key = "pedestrian." + key
        path = SHORTCUTS.get(key, key).split(".")
        node = scn
        for i, p in enumerate(path[:-1]):
            if p not in node:
                if not _is_open(path[:i]):
                    raise VidreconError(f"override {key}: '{'.'.join(path[:i + 1])}' is not a table of the scenario")
                node[p] = {}
            if not isinstance(node[p], dict):
                raise VidreconError(f"override {key}: '{'.'.join(path[:i + 1])}' is a value, not a table")
            node = node[p]
        leaf = path[-1]
        if not _is_open(path[:-1]):
            if leaf not in node:
                raise VidreconError(f"override {key}: unknown key (known under {'.'.join(path[:-1]) or 'top level'}: "
                                    f"{', '.join(sorted(k for k in node if not k.startswith('_')))}; shortcuts: "
                                    f"{', '.join(sorted(SHORTCUTS))})")
            _typecheck(node[leaf], val, f"override {key}")
            if isinstance(node[leaf], float) and not isinstance(val, bool):
                val = float(val)
        node[leaf] = val
    return scn


def merged(raw: dict) -> dict:
    """Defaults merged with a raw scenario (from a file or a dict). Its [measured] and [priors]
    tables (vidrecon.simulate.measured) are validated and kept as "_measured" / "_priors"."""
    raw = dict(raw)
    if "measured" in raw:
        raw["_measured"] = ms.validate_measured(raw.pop("measured"))
    if "priors" in raw:
        raw["_priors"] = ms.validate_priors(raw.pop("priors"))
    return merge(scenario_defaults(), raw)


def stage_conf(scn: dict, override: dict | None = None) -> dict:
    """Numerical settings: defaults <- scenario [sim] <- override (dict of [simulate] keys)."""
    conf = load_defaults("simulate")
    conf = deep_merge(conf, scn.get("sim", {}), "scenario [sim]")
    conf = deep_merge(conf, override or {}, "simulate settings")
    return conf


def resolve(scn: dict) -> dict:
    """Load referenced data (vehicle profile, contact characteristics), compute BLEH, validate
    values. Returns a new dict with *_data entries; raises VidreconError naming the field."""
    scn = copy.deepcopy(scn)
    base = Path(scn["_path"]).parent if scn.get("_path") else None
    V, P, C, F = scn["vehicle"], scn["pedestrian"], scn["contact"], scn["friction"]
    for k in ("height_m", "mass_kg"):
        if P[k] <= 0:
            raise VidreconError(f"pedestrian.{k}: must be > 0")
    if P["sex"] not in ("male", "female"):
        raise VidreconError(f"pedestrian.sex: '{P['sex']}' must be male or female")
    if P["release"] not in ("first_contact", "start"):
        raise VidreconError(f"pedestrian.release: '{P['release']}' must be first_contact or start")
    if C["head_ground"] not in ("auto", "posterior", "anterior"):
        raise VidreconError(f"contact.head_ground: '{C['head_ground']}' must be auto, posterior or anterior")
    for k in ("car_pedestrian", "pedestrian_ground", "car_ground"):
        if not 0 <= F[k] <= 2:
            raise VidreconError(f"friction.{k}: {F[k]} outside 0..2")
    for k in ("stiffness_scale", "ground_stiffness_scale", "hysteresis_slope_scale"):
        if C[k] <= 0:
            raise VidreconError(f"contact.{k}: must be > 0")
    prof = veh.load_profile(V["profile"], base)
    V["profile_data"] = prof
    if V["nbleh"] > 0 and V["bleh_m"] > 0:
        raise VidreconError("vehicle: give nbleh or bleh_m, not both")
    hip = ped.hip_height_m(P["height_m"], P["hip_height_fraction"])
    if V["nbleh"] > 0:
        V["bleh_m"] = round(V["nbleh"] * hip, 6)
        V["bleh_source"] = (
            f"nbleh {V['nbleh']} x hip height {hip:.4f} m ({P['hip_height_fraction']} x {P['height_m']} m)"
        )
    elif V["bleh_m"] > 0:
        V["bleh_source"] = "scenario vehicle.bleh_m"
    else:
        V["bleh_m"] = float(prof["bonnet_leading_edge"]["height_m"])
        V["bleh_source"] = f"profile {prof['_path']}"
    V["hip_height_m"] = hip
    chars = load_characteristics(C["characteristics"], base)
    # per-profile then per-scenario region replacements
    for src, regs in (("profile [contact]", prof.get("contact", {})), ("contact.regions", C["regions"])):
        for region, d in regs.items():
            grp = "ground" if region in ("body", "head_posterior", "head_anterior") else "vehicle"
            if grp == "vehicle" and region not in veh.REGIONS:
                raise VidreconError(f"{src}.{region}: unknown region (known: {', '.join(veh.REGIONS)}, body, "
                                    "head_posterior, head_anterior)")
            if not isinstance(d, dict):
                raise VidreconError(f"{src}.{region}: must be a table")
            merged_d = dict(chars[grp].get(region, {}))
            if "stiffness_Npm" in d:
                merged_d.pop("deflection_m", None)
                merged_d.pop("force_N", None)
            if "deflection_m" in d:
                merged_d.pop("stiffness_Npm", None)
            merged_d.update(d)
            chars[grp][region] = merged_d
    C["characteristics_data"] = chars
    P["joints_data"] = jt.load_profile(P["joints"], base)
    if P["joint_stop_stiffness_scale"] <= 0:
        raise VidreconError("pedestrian.joint_stop_stiffness_scale: must be > 0")
    if P["joint_stops"] not in jt.STOP_MODES:
        raise VidreconError(f"pedestrian.joint_stops: '{P['joint_stops']}' (known: {', '.join(jt.STOP_MODES)})")
    for a in ("joint_angles_deg", "joint_offsets_deg"):
        for j in P[a]:
            if j not in ped.JOINTS:
                raise VidreconError(f"pedestrian.{a}.{j}: unknown joint (known: {', '.join(ped.JOINTS)})")
    M = V["motion"]
    if not M["table"]:
        if M["speed_kph"] > 0 and M["speed_mps"] > 0:
            raise VidreconError("vehicle.motion: give speed_kph or speed_mps, not both")
        if M["speed_kph"] <= 0 and M["speed_mps"] <= 0:
            raise VidreconError("vehicle.motion: needs a table, or speed_kph / speed_mps for a synthetic table")
        M["speed_mps_resolved"] = M["speed_mps"] if M["speed_mps"] > 0 else M["speed_kph"] / 3.6
    return scn


def load_characteristics(ref: str, base: Path | None) -> dict:
    path = resolve_data_path(ref, "calib/contacts", base)
    try:
        d = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise VidreconError(f"{path}: not valid TOML: {e}") from None
    for grp, need in (("vehicle", REGIONS), ("ground", ("body", "head_posterior", "head_anterior"))):
        if grp not in d:
            raise VidreconError(f"{path}: [{grp}] missing")
        for r in need:
            if r not in d[grp]:
                raise VidreconError(f"{path}: [{grp}.{r}] missing")
    out = {"vehicle": {r: dict(d["vehicle"][r]) for r in REGIONS},
           "ground": {r: dict(d["ground"][r]) for r in ("body", "head_posterior", "head_anterior")},
           "_path": str(path), "_meta": {k: v for k, v in d.items() if k not in ("vehicle", "ground")}}
    return out
