"""Effects are plugins (issue 22): a module of vidrecon/effects with a LEVEL, detect and apply, and
its [name] table in vidrecon/defaults/diagnose.toml. A toy effect written by the test into a folder
of its own, with its table added to a copy of the defaults, is found, tried at its level and
claimed -- no other file is touched."""

import ast
import json
import shutil
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

import toss_case  # noqa: E402

from vidrecon import config, effects  # noqa: E402
from vidrecon.effects import LEVELS  # noqa: E402

TOY = '''"""A toy effect (test only): claims a fixed offset read from its settings table."""
from vidrecon.effects import Finding, param

NAME = "toy_effect"
LEVEL = "motion"
CALLS = []


def detect(ctx, conf):
    return Finding(NAME, LEVEL, {"offset_mm": param(conf["offset_mm"], 0.1, "mm")},
                   {"test": {"passed": True, "bic_threshold_seen": conf["bic_threshold"]},
                    "residual_before": {}, "residual_after": {}}, claimed=True, rerun=["motion"])


def apply(finding, state):
    CALLS.append(finding.params["offset_mm"]["value"])
'''


def _declares_level(path: Path) -> bool:
    """A module-level `LEVEL = ...` in the file's source (read as text, not imported)."""
    return any(isinstance(n, ast.Assign) and any(getattr(t, "id", None) == "LEVEL" for t in n.targets)
               for n in ast.parse(path.read_text()).body)


def test_registry_is_the_effect_modules_by_level():
    """The registry is every module of the package that declares a LEVEL -- read from the files, so
    adding an effect's file adds it here with no list of names to edit."""
    reg = effects.registry()
    on_disk = {p.stem for p in Path(effects.__file__).parent.glob("*.py") if p.stem != "__init__"
               and _declares_level(p)}
    assert set(reg) == on_disk
    assert {"camera_motion", "lens_distortion", "frame_timing", "rolling_shutter", "out_of_plane",
            "vehicle_braking", "sim_parameters"} <= set(reg)  # the library's effects
    assert not {"context", "ballistic", "unexplained"} & set(reg)  # helper modules are not effects
    levels = [LEVELS.index(m.LEVEL) for m in reg.values()]
    assert levels == sorted(levels)  # image -> timing -> motion -> simulation
    defaults = config.load_defaults("diagnose")
    for name in reg:
        assert isinstance(defaults.get(name), dict), f"[{name}] missing in diagnose.toml"
        s = effects.settings(defaults, name)
        assert s["bic_threshold"] == defaults["bic_threshold"] and set(defaults[name]) <= set(s)


def test_an_effect_without_its_table_is_named():
    conf = config.load_defaults("diagnose")
    del conf["out_of_plane"]
    with pytest.raises(Exception, match=r"\[out_of_plane\]"):
        effects.settings(conf, "out_of_plane")


@pytest.fixture()
def toy(tmp_path, monkeypatch):
    """The toy module in a folder of its own (added to the package's search path) and its table in
    a copy of the defaults folder."""
    pkg = tmp_path / "plugins"
    pkg.mkdir()
    (pkg / "toy_effect.py").write_text(TOY)
    monkeypatch.setattr(effects, "__path__", list(effects.__path__) + [str(pkg)])
    dd = tmp_path / "defaults"
    shutil.copytree(config.DEFAULTS_DIR, dd)
    with open(dd / "diagnose.toml", "a") as fh:
        fh.write("\n[toy_effect]\n# the toy's offset (mm)\noffset_mm = 2.5\n")
    monkeypatch.setattr(config, "DEFAULTS_DIR", dd)
    yield
    sys.modules.pop("vidrecon.effects.toy_effect", None)


def test_toy_effect_is_found_and_claimed(toy, tmp_path):
    from vidrecon.diagnose import main as diagnose

    assert effects.at_level("motion")["toy_effect"].LEVEL == "motion"
    case = toss_case.build(tmp_path / "toss")
    diag = json.loads(Path(diagnose(None, case, case.parent / "out")).read_text())
    (toy_doc,) = [e for e in diag["effects"] if e["name"] == "toy_effect"]
    assert toy_doc["params"]["offset_mm"]["value"] == 2.5 and toy_doc["level"] == "motion"
    assert toy_doc["evidence"]["test"]["bic_threshold_seen"] == 10.0  # the common keys reach it too
    assert sys.modules["vidrecon.effects.toy_effect"].CALLS == [2.5]  # applied once
    assert "toy_effect" in [t["name"] for t in diag["tested"]]
    assert diag["settings"]["toy_effect"] == {"offset_mm": 2.5}


def test_every_effect_has_a_bench_variant():
    """samples/testbed/variants.py (helper h22bed's independent test bed): VARIANTS = {name:
    Variant(effect=<effect module name>, ...)} names a variant for every registered effect."""
    variants = pytest.importorskip("samples.testbed.variants", reason="samples/testbed/variants.py not merged yet")
    have = {getattr(v, "effect", None) if not isinstance(v, dict) else v.get("effect")
            for v in variants.VARIANTS.values()}
    # a simulation-level effect is benched by the twin experiments (bench/twin.py: a forehead series from
    # the simulator with an input changed), not by a rendered clip
    twin = (Path(__file__).parents[1] / "bench" / "twin.py").read_text()
    reg = effects.registry()
    sim = {n for n, m in reg.items() if m.LEVEL == "simulation"}
    assert sim and all(f"vidrecon.effects.{n}" in twin for n in sim), sim
    missing = sorted(set(reg) - have - sim)
    assert not missing, f"effects without a test-bed variant: {missing}"
