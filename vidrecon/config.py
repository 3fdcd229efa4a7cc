"""Stage configurations: defaults are TOML files in vidrecon/defaults/ (commented), overridable
by the case file's "config" block and by a --config TOML file on the command line."""
from __future__ import annotations

import copy
import tomllib
from pathlib import Path

from vidrecon.errors import VidreconError

DEFAULTS_DIR = Path(__file__).parent / "defaults"


def deep_merge(base: dict, override: dict, where: str = "config") -> dict:
    """Merge override into a copy of base; unknown keys are an error naming the key."""
    out = copy.deepcopy(base)
    for k, v in (override or {}).items():
        if k not in out:
            import difflib

            close = difflib.get_close_matches(str(k), list(out), n=1)
            hint = f"did you mean '{close[0]}'? " if close else ""
            raise VidreconError(f"{where}.{k}: unknown setting ({hint}known: {', '.join(sorted(out))})")
        if isinstance(out[k], dict) and isinstance(v, dict):
            out[k] = deep_merge(out[k], v, f"{where}.{k}")
        else:
            out[k] = v
    return out


def load_defaults(stage: str) -> dict:
    path = DEFAULTS_DIR / f"{stage}.toml"
    with open(path, "rb") as fh:
        return tomllib.load(fh)


def load_toml(path) -> dict:
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise VidreconError(f"{path}: config file not found") from None
    except tomllib.TOMLDecodeError as e:
        raise VidreconError(f"{path}: not valid TOML: {e}") from None


def stage_config(stage: str, case_config: dict | None = None, override: dict | None = None) -> dict:
    """Defaults for `stage`, then the case's config[stage], then override[stage] (a --config
    TOML file whose tables are named after stages: [track], [motion], ...)."""
    conf = load_defaults(stage)
    conf = deep_merge(conf, (case_config or {}).get(stage, {}), f"config.{stage}")
    conf = deep_merge(conf, (override or {}).get(stage, {}), f"--config [{stage}]")
    return conf
