"""The architecture holds: no import cycles, no private names across modules, every stage in the
registry with its artifacts in RunDir, no stage building another stage's file path by hand."""
import ast
import inspect
import subprocess
import sys
from pathlib import Path

import pytest

from vidrecon import layers, rundir, stages

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "vidrecon"


def _modules() -> dict:
    """{dotted module name: path} of every module in the vidrecon package."""
    out = {}
    for p in sorted(PKG.rglob("*.py")):
        parts = list(p.relative_to(ROOT).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = p
    return out


def _imports(name: str, path: Path, modules: dict, source: str | None = None) -> list[tuple[str, list[str], int]]:
    """(imported vidrecon module, names imported from it, line) for every import in the file (or in
    `source`), at any depth (function-level imports included: they are cycles too, just deferred)."""
    tree = ast.parse(path.read_text() if source is None else source)
    pkg = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name in modules:
                    out.append((a.name, [], node.lineno))
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = pkg.split(".")
                up = up[: len(up) - node.level + 1]
                base = ".".join(up + ([node.module] if node.module else []))
            for a in node.names:
                sub = f"{base}.{a.name}"
                if sub in modules:
                    out.append((sub, [], node.lineno))
                elif base in modules:
                    out.append((base, [a.name], node.lineno))
    return out


def _run_by(m: str, dep: str, mods: dict) -> list[str]:
    """`dep` and the packages whose __init__ importing it runs first (vidrecon.calibrate for
    vidrecon.calibrate.tacal), but not the packages `m` itself is inside."""
    out, parts = [dep], dep.split(".")
    for k in range(len(parts) - 1, 1, -1):
        pkg = ".".join(parts[:k])
        if pkg in mods and not m.startswith(pkg + "."):
            out.append(pkg)
    return out


def _graph():
    mods = _modules()
    g = {m: set() for m in mods}
    for m, p in mods.items():
        for dep, _, _ in _imports(m, p, mods):
            g[m].update(d for d in _run_by(m, dep, mods) if d != m)
    return g


def _cycles(g) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []
    counter = [0]
    sys.setrecursionlimit(10000)

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in g[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in g:
        if v not in index:
            visit(v)
    return out


def test_no_import_cycles():
    g = _graph()
    assert len(g) > 40 and "vidrecon.stages" in g and "vidrecon.calibrate.solve" in g
    assert _cycles(g) == []


def test_cycle_check_detects_a_cycle():
    """The checker itself finds the kind of cycle the code used to have (motion <-> speed)."""
    g = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert _cycles(g) == [["a", "b", "c"]]
    mods = _modules()
    deps = {d for d, _, _ in _imports("vidrecon.speed", mods["vidrecon.speed"], mods)}
    assert {"vidrecon.speedpoint", "vidrecon.timing", "vidrecon.uncertainty"} <= deps


def test_no_private_name_crosses_a_module():
    mods = _modules()
    bad = []
    for m, p in mods.items():
        tree = ast.parse(p.read_text())
        aliases = {}
        for dep, names, line in _imports(m, p, mods):
            bad += [f"{m}:{line} imports {dep}.{n}" for n in names if n.startswith("_") and not n.startswith("__")]
        for node in ast.walk(tree):  # `import vidrecon.x as x` / `from vidrecon import x` then x._private
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                for a in node.names:
                    aliases[a.asname or a.name.split(".")[-1]] = a.name
        for node in ast.walk(tree):
            if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.attr.startswith("_")
                    and not node.attr.startswith("__") and node.value.id in aliases
                    and any(k.endswith(aliases[node.value.id]) for k in mods)):
                bad.append(f"{m}:{node.lineno} uses {node.value.id}.{node.attr}")
    assert bad == []


def _fresh_python(code: str) -> str:
    """stdout of `code` run in a fresh interpreter on this checkout (fails on a non-zero exit)."""
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT,
                       env={**__import__("os").environ, "PYTHONPATH": str(ROOT)})
    assert r.returncode == 0, r.stderr
    return r.stdout


def test_every_module_imports_in_a_fresh_interpreter():
    """`import vidrecon` and every submodule (pkgutil.walk_packages) import cleanly together."""
    code = ("import importlib, pkgutil, vidrecon\n"
            "names = [m.name for m in pkgutil.walk_packages(vidrecon.__path__, 'vidrecon.')]\n"
            "for n in names:\n    if not n.endswith('__main__'): importlib.import_module(n)\n"
            "print(len(names))")
    assert int(_fresh_python(code).strip()) > 40


def _layer_violations(mods: dict, sources: dict | None = None) -> list[str]:
    """Every import (at any depth) that points up the layers of vidrecon.layers (importing pkg.sub
    also runs pkg/__init__.py), and every import of one stage module by another (outside its own
    package and layers.STAGE_IMPORTS)."""
    bad = []
    for m, p in mods.items():
        lm = layers.layer_of(m)
        deps = [(d, line) for dep, _, line in _imports(m, p, mods, (sources or {}).get(m))
                for d in _run_by(m, dep, mods)]
        for dep, line in deps:
            ld = layers.layer_of(dep)
            if dep == m or ld is None or lm is None:
                continue
            here, there = layers.LAYERS[lm].name, layers.LAYERS[ld].name
            if ld < lm:
                bad.append(f"{m}:{line} ({here}) imports {dep} ({there}, a layer above)")
            elif (ld == lm and here == "stage modules" and not dep.startswith(m + ".")
                  and (m, dep) not in layers.STAGE_IMPORTS):
                bad.append(f"{m}:{line} imports the stage module {dep} (run it through vidrecon.stages)")
    return bad


def test_every_module_has_a_layer():
    assert [m for m in _modules() if layers.layer_of(m) is None] == []


def test_imports_point_down_the_layers():
    assert _layer_violations(_modules()) == []


def test_layer_check_names_the_offending_import():
    """A lower layer importing a stage module (the kind timing.py, effects/context.py and log.py had),
    also inside a function, is reported with the module, the line and the import."""
    mods = _modules()
    src = mods["vidrecon.timing"].read_text() + "\n\ndef _late():\n    from vidrecon.track import main\n"
    n = src.count("\n")
    assert _layer_violations(mods, {"vidrecon.timing": src}) == [
        f"vidrecon.timing:{n} (engines) imports vidrecon.track (stage modules, a layer above)"]
    # importing a submodule runs its package's __init__: vidrecon.compare's imports the stage
    src = mods["vidrecon.case"].read_text() + "\nfrom vidrecon.compare.align import project_world\n"
    assert _layer_violations(mods, {"vidrecon.case": src}) == [
        f"vidrecon.case:{src.count(chr(10))} (shared) imports vidrecon.compare.align (engines, a layer above)",
        f"vidrecon.case:{src.count(chr(10))} (shared) imports vidrecon.compare (stage modules, a layer above)"]
    src = mods["vidrecon.diagnose"].read_text() + "\nfrom vidrecon import motion\n"
    assert _layer_violations(mods, {"vidrecon.diagnose": src}) == [
        f"vidrecon.diagnose:{src.count(chr(10))} imports the stage module vidrecon.motion (run it through "
        "vidrecon.stages)"]


# --------------------------------------------------------------------------------------------
def test_registry_stages_resolve_and_name_their_artifacts():
    from vidrecon.config import DEFAULTS_DIR

    assert set(stages.DEFAULT_PIPELINE) <= set(stages.names())
    assert {"calibrate", "track", "motion", "speed", "log", "report", "simulate"} <= set(stages.names())
    for st in stages.REGISTRY.values():
        fn = st.entry()
        params = list(inspect.signature(fn).parameters)
        assert len(params) >= 3, st.name  # main(conf, case_path, out_dir, ...)
        for a in st.reads + st.writes + st.optional_reads:
            assert a in rundir.ARTIFACTS, (st.name, a)
        assert (DEFAULTS_DIR / f"{st.config_name}.toml").exists(), st.name
        for k in st.kwargs:
            assert k in params, (st.name, k)
    # every artifact a stage reads is written by some stage
    for st in stages.REGISTRY.values():
        for a in st.reads:
            assert stages.producer(a).name != st.name


def test_unknown_stage_names_the_valid_ones():
    from vidrecon.errors import VidreconError

    with pytest.raises(VidreconError, match=r"unknown 'moton' \(did you mean 'motion'\?.*valid: .*calibrate"):
        stages.get("moton")
    with pytest.raises(VidreconError, match="artifact: unknown 'tracks_csv'"):
        rundir.RunDir("x").path("tracks_csv")


def test_no_stage_builds_an_artifact_path_by_hand():
    """Artifact file names appear as path parts (`dir / "tracks.csv"`) only in vidrecon/rundir.py."""
    names = set(rundir.ARTIFACTS.values())
    bad = []
    for m, p in _modules().items():
        if m == "vidrecon.rundir":
            continue
        for node in ast.walk(ast.parse(p.read_text())):
            if isinstance(node, ast.BinOp) and isinstance(node.op, ast.Div):
                for side in (node.left, node.right):
                    if isinstance(side, ast.Constant) and side.value in names:
                        bad.append(f"{m}:{node.lineno} {side.value}")
    assert bad == []


def test_architecture_doc_is_generated_from_the_registry_and_layers():
    """docs/architecture.md's stage table and layer list are what `python -m vidrecon.archdoc`
    renders from vidrecon.stages and vidrecon.layers (every stage, every layer)."""
    from vidrecon import archdoc

    text = (ROOT / archdoc.DOC).read_text()
    assert archdoc.render(text) == text, "docs/architecture.md is out of date: run `python -m vidrecon.archdoc`"
    for st in stages.REGISTRY.values():
        assert f"| `{st.name}` | `{st.run}` |" in text and st.help.replace("|", "/") in text, st.name
    for layer in layers.LAYERS:
        assert f"| {layer.name} |" in text
    # a stage whose help changes makes the doc stale
    st = stages.REGISTRY["compare"]
    try:
        stages.REGISTRY["compare"] = type(st)(**{**st.__dict__, "help": "changed"})
        assert archdoc.render(text) != text
    finally:
        stages.REGISTRY["compare"] = st


def test_help_comes_from_the_registry_and_lists_every_stage_run_runs(capsys):
    from vidrecon.cli import build_parser, command_help

    for name in stages.names():
        if name != "simulate":  # `vidrecon simulate` (simulate.cli) gives a longer description of its own
            with pytest.raises(SystemExit):
                build_parser([name, "--help"]).parse_args([name, "--help"])
            assert " ".join(stages.get(name).help.split()[:6]) in " ".join(capsys.readouterr().out.split()), name
        assert command_help(name) == stages.get(name).help
    with pytest.raises(SystemExit):
        build_parser(["run", "--help"]).parse_args(["run", "--help"])
    out = " ".join(capsys.readouterr().out.split())
    assert ", ".join(stages.DEFAULT_PIPELINE) in out and "diagnose" in out and "dossier" in out


def test_vidrecon_help_imports_no_command_module():
    """`vidrecon --help` imports the registry and cli, no stage module and not numpy (0.13-0.19 s on
    the 2-core machine against 3.3-3.8 s when cli imported every command)."""
    code = ("import sys, contextlib, io\nfrom vidrecon.cli import main\n"
            "with contextlib.redirect_stdout(io.StringIO()):\n"
            "    try:\n        main(['--help'])\n    except SystemExit:\n        pass\n"
            "print(' '.join(sorted(m for m in sys.modules if m.startswith(('vidrecon', 'numpy')))))")
    loaded = set(_fresh_python(code).split())
    assert "numpy" not in loaded and "vidrecon.stages" in loaded
    assert loaded <= {"vidrecon", "vidrecon.cli", "vidrecon.stages", "vidrecon.errors"}, loaded


def test_speed_pipeline_imports_no_module_it_does_not_use():
    """`vidrecon run --pipeline speed` (cli, pipeline and its four stages' modules) does not load SciPy's signal
    and stats packages (~1.5 s of every run's start; their two functions are replaced bit for bit:
    tests/test_curves.py), the comparison (SciPy's spatial transforms) or diagnose (issue 26)."""
    code = ("import sys\nimport vidrecon.cli, vidrecon.pipeline, vidrecon.calibrate.stage, vidrecon.track, "
            "vidrecon.motion, vidrecon.speed, vidrecon.report\n"
            "print(' '.join(sorted(m for m in sys.modules if m.startswith(('vidrecon', 'scipy')))))")
    loaded = set(_fresh_python(code).split())
    assert {"vidrecon.motion", "vidrecon.curves", "scipy.interpolate"} <= loaded  # the check sees what is loaded
    unused = {"scipy.signal", "scipy.stats", "vidrecon.compare", "vidrecon.diagnose"}
    assert not (loaded & unused), loaded & unused
