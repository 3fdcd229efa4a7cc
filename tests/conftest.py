import fcntl
import json
import os
import shutil
import sys
from pathlib import Path

import pytest

from vidrecon.stages import DEFAULT_PIPELINE

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # samples/ (the generator) is importable as `samples`


# the default pipeline without diagnose: for tests that do not read diagnosis.* (tests/test_diagnose.py
# covers diagnose; it costs every run ~5 s)
NO_DIAGNOSE = tuple(s for s in DEFAULT_PIPELINE if s != "diagnose")

# "gw0", "gw1", ... in a pytest-xdist worker (`./vr test` runs `pytest -n 2 --dist loadgroup`), else None
XDIST_WORKER = os.environ.get("PYTEST_XDIST_WORKER")

# Under xdist, the order the work units are handed out in (one at a time, to whichever worker is free):
# tests/test_diagnose.py's cases one unit each ("diagnose:NAME"), every other test file one unit (its
# module fixtures are built once). FIRST go first: test_compare.py builds the staged session run and
# test_checks.py the CCTV one while the other worker renders a diagnose case, so no worker waits for a
# run the other is building; then the units by CPU seconds, longest first (measured on this machine,
# 2026-12-22), so the two workers finish together. Files not listed follow in collection order; a wrong
# estimate only costs balance, never correctness.
FIRST = ("test_compare.py", "diagnose:wrong_fps", "test_checks.py")
UNIT_SECONDS = {
    "diagnose:twin": 60, "diagnose:lens_distortion": 45, "diagnose:rolling_shutter": 45,
    "diagnose:out_of_plane": 35, "diagnose:camera_motion": 30, "diagnose:braking": 35, "diagnose:drop_dup": 20,
    "diagnose:clean_staged_3": 20, "diagnose:clean_cctv_5": 15,
    "test_calibrate.py": 25, "test_calibrate_methods.py": 36, "test_calibrate_rendered.py": 32, "test_track.py": 31,
    "test_pipeline.py": 28, "test_motion.py": 27, "test_clock.py": 25, "test_fuzz_cases.py": 24,
    "test_video_stream.py": 23, "test_sim_regression.py": 15, "test_worldcheck.py": 14, "test_architecture.py": 12,
    "test_speed.py": 11,
}


def pytest_configure(config):
    config.addinivalue_line("markers", "diagnose_case(name): the tests/diagnose_cases.py case a test reads")


def _unit(item) -> str:
    """The xdist work unit of a test: its diagnose case for tests/test_diagnose.py, else its file."""
    if item.path.name == "test_diagnose.py":
        cs = getattr(item, "callspec", None)
        if cs is not None and "name" in cs.params:
            return f"diagnose:{cs.params['name']}"
        for m in item.iter_markers("diagnose_case"):
            return f"diagnose:{m.args[0]}"
    return item.path.name


def pytest_collection_modifyitems(session, config, items):
    """Without xdist: tests/test_diagnose.py runs last, its rendered cases prepared meanwhile by two
    background workers (tests/diagnose_cases.py), so the other tests use one core and the workers
    the other. Under xdist: each test joins its work unit (an `xdist_group`, so a module fixture or
    a diagnose case is built on one worker only) and the units go in the order FIRST, then
    longest first (UNIT_SECONDS)."""
    if XDIST_WORKER is None:
        items[:] = [it for it in items if it.path.name != "test_diagnose.py"] + [
            it for it in items if it.path.name == "test_diagnose.py"]
        return
    first = {}
    for it in items:
        u = _unit(it)
        first.setdefault(u, len(first))
        it.add_marker(pytest.mark.xdist_group(u))

    def rank(it):
        u = _unit(it)
        return (FIRST.index(u) if u in FIRST else len(FIRST), -UNIT_SECONDS.get(u, 0.0), first[u])

    items.sort(key=rank)  # stable: a unit's tests keep their order


def pytest_collection_finish(session):
    """Start the background workers for the diagnose cases the selected tests read (not under xdist:
    there the xdist workers share the cores and each case is one work unit)."""
    if XDIST_WORKER is not None:
        return
    names = set()
    for it in session.items:
        if it.path.name != "test_diagnose.py":
            continue
        cs = getattr(it, "callspec", None)
        if cs is not None and "name" in cs.params:
            names.add(cs.params["name"])
        names.update(m.args[0] for m in it.iter_markers("diagnose_case"))
    config = session.config
    if not names or config.option.collectonly or os.environ.get("VIDRECON_TEST_BACKGROUND") == "0":
        return
    import diagnose_cases

    root = os.environ.get("VIDRECON_TEST_CACHE")
    root = Path(root) if root else config._tmp_path_factory.mktemp("effect_cases")
    diagnose_cases.BACKGROUND = diagnose_cases.Background(root, names)


def pytest_sessionfinish(session, exitstatus):
    import diagnose_cases

    if diagnose_cases.BACKGROUND is not None:
        diagnose_cases.BACKGROUND.stop()


def built_once(tmp_path_factory, name: str, build) -> Path:
    """Folder `name` made by `build(folder)` once per test run and shared by the xdist workers: the
    first to ask builds it under a file lock, the others wait for it and reuse it. It lives in this
    run's pytest temporary root (new every run), so it is never stale. Read-only for the tests."""
    base = tmp_path_factory.getbasetemp()
    root = (base.parent if XDIST_WORKER else base) / "built_once"  # a worker's basetemp is ROOT/popen-gwN
    root.mkdir(exist_ok=True)
    out, done = root / name, root / f"{name}.done"
    with open(root / f"{name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes, also if build() raises
        if not done.exists():
            shutil.rmtree(out, ignore_errors=True)  # a build that raised in another worker
            out.mkdir()
            build(out)
            done.touch()
    return out


@pytest.fixture(scope="session")
def staged_run(tmp_path_factory):
    """The full default pipeline (diagnose too) on the bundled staged sample, once per session."""
    from vidrecon.pipeline import run

    return built_once(tmp_path_factory, "staged_run", lambda out: run(ROOT / "samples/staged/case.json", out,
                                                                      quiet=True))


@pytest.fixture(scope="session")
def cctv_run(tmp_path_factory):
    """The default pipeline but diagnose on the bundled CCTV sample, once per session."""
    from vidrecon.pipeline import run

    # full pipeline: test_checks and test_clock read diagnosis
    return built_once(tmp_path_factory, "cctv_run", lambda out: run(ROOT / "samples/cctv/case.json", out, quiet=True))


@pytest.fixture(scope="session")
def staged_compare(staged_run, tmp_path_factory):
    """simulate + compare on a copy of the staged run (the shared run folder is left as it is)."""
    from vidrecon.compare import main as compare
    from vidrecon.simulate.stage import main as simulate

    def build(out):
        for f in staged_run.iterdir():
            if f.is_file():
                shutil.copy(f, out / f.name)
        case = ROOT / "samples/staged/case.json"
        simulate({"progress": False}, case, out)
        compare(None, case, out)

    return built_once(tmp_path_factory, "staged_compare", build)


CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-quic",
                 "--no-first-run", "--disable-component-update", "--disable-sync"]


@pytest.fixture(scope="session")
def browser():
    """Headless Debian Chromium through playwright, one per session (picker and report pages)."""
    import os

    if not os.path.exists(CHROMIUM):
        pytest.fail(f"{CHROMIUM} not found: install Debian's chromium (apt-get install -y chromium; "
                    "./vr test does this) - the browser tests need it")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        yield b
        b.close()


@pytest.fixture
def staged_case_copy(tmp_path):
    """A writable copy of the bundled staged case (video linked, not copied)."""
    src = ROOT / "samples/staged"
    (tmp_path / "video.mp4").symlink_to(src / "video.mp4")
    shutil.copy(src / "case.json", tmp_path / "case.json")
    return tmp_path / "case.json"


def edit_case(path, fn):
    d = json.loads(Path(path).read_text())
    fn(d)
    Path(path).write_text(json.dumps(d, indent=2))
    return path


def truth(name):
    return json.loads((ROOT / "samples" / name / "truth.json").read_text())
