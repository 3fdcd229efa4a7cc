"""The diagnose test cases (tests/test_diagnose.py), prepared in the background while the rest of
the suite runs: the tests only read what this wrote, so the two cores work side by side.

    python tests/diagnose_cases.py ROOT NAME [NAME ...]     prepare the NAMEs nobody has claimed yet

For each NAME (an effect case, a clean control or "twin") it renders the case (samples/effect_cases.py),
runs calibrate + track and then diagnose exactly as the test did in-process, and writes
ROOT/NAME.done (the diagnosis.json path) or ROOT/NAME.failed (the traceback). Each case is claimed
once (ROOT/NAME.claim): a test reaching a case no worker has started prepares it itself.
`prepare` is also what the tests call when no worker was started (VIDRECON_TEST_BACKGROUND=0)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
import traceback
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from samples.effect_cases import EFFECT_CASES, TWIN, clean_case, render, twin_case  # noqa: E402

CLEAN = {"clean_staged_3": clean_case("staged", 3), "clean_cctv_5": clean_case("cctv", 5)}
# The tests render shorter clips than the bench (bench/diagnose.py keeps samples/effect_cases.py's):
# frames per case, the rest of the case as it is. Each keeps >= 10 frames of the effect after the
# impact frame (20) and every assertion of check() as it is; the figures each gave, against its
# threshold, are in docs/performance.md ("test suite").
TEST_FRAMES = {"wrong_fps": 60, "out_of_plane": 50, "lens_distortion": 30}
TWIN_NAME = "twin"
BACKGROUND = None  # the session's Background (conftest.py), or None: the tests prepare in-process
# the order the workers take them in: longest first (render + calibrate/track + diagnose on one core)
ORDER = ("wrong_fps", TWIN_NAME, "lens_distortion", "rolling_shutter", "out_of_plane", "camera_motion", "braking",
         "drop_dup", "clean_staged_3", "clean_cctv_5")
WORKERS = 2


def prepare(case_root: Path, name: str) -> tuple[Path, dict]:
    """Render case `name` under case_root/name, track it and diagnose it. Returns (case folder, diagnosis)."""
    from vidrecon.diagnose import main as diagnose

    if name == TWIN_NAME:
        from vidrecon.config import stage_config

        d = twin_case(case_root / TWIN_NAME)
        conf = stage_config("diagnose")
        conf["sim_parameters"]["simulation_parameters"] = [{k: TWIN[k] for k in ("key", "lo", "hi", "declared")}]
        return d, json.loads(Path(diagnose(conf, d / "case.json", d / "out")).read_text())
    from vidrecon.pipeline import run

    spec = EFFECT_CASES.get(name) or CLEAN[name]
    d = render(case_args(name, spec["args"]), case_root / name)
    out = d / "out"
    if not (out / "tracks.csv").exists():
        run(d / "case.json", out, stages=("calibrate", "track"), quiet=True)
    return d, json.loads(Path(diagnose(None, d / "case.json", out)).read_text())


def case_args(name: str, args: list) -> list:
    """generate.py arguments of case `name` as the tests render it: --frames from TEST_FRAMES."""
    if name not in TEST_FRAMES:
        return list(args)
    out = list(args)
    out[out.index("--frames") + 1] = str(TEST_FRAMES[name])
    return out


def claim(root: Path, name: str) -> bool:
    """True once per case folder: whoever gets it (a worker or the test process) prepares `name`."""
    try:
        os.close(os.open(root / f"{name}.claim", os.O_CREAT | os.O_EXCL | os.O_WRONLY))
        return True
    except FileExistsError:
        return False


def prepare_and_mark(root: Path, name: str):
    """prepare() and write root/NAME.done (the diagnosis.json path) or root/NAME.failed (the traceback)."""
    part = root / f"{name}.part"
    try:
        d, _ = prepare(root, name)
        part.write_text(str((d / "out" / "diagnosis.json").resolve()))
        part.replace(root / f"{name}.done")
    except BaseException:
        part.write_text(traceback.format_exc())
        part.replace(root / f"{name}.failed")


class Background:
    """WORKERS processes preparing `names` under `case_root`, each taking the next unclaimed case in ORDER."""

    def __init__(self, case_root: Path, names):
        self.root = Path(case_root)
        self.root.mkdir(parents=True, exist_ok=True)
        self.names = [n for n in ORDER if n in set(names)]
        for n in self.names:  # a cache kept across sessions ($VIDRECON_TEST_CACHE) is re-diagnosed every time
            for suffix in (".done", ".failed", ".part", ".claim"):
                (self.root / f"{n}{suffix}").unlink(missing_ok=True)
        self.procs = []
        for k in range(min(WORKERS, len(self.names))):
            log = self.root / f"worker{k}.log"
            with open(log, "wb") as fh:
                p = subprocess.Popen([sys.executable, __file__, str(self.root), *self.names], cwd=ROOT, stdout=fh,
                                     stderr=subprocess.STDOUT)
            self.procs.append((p, log))

    def result(self, name: str) -> tuple[Path, dict]:
        """(case folder, diagnosis) of `name`: prepared here if no worker has taken it yet, else waited
        for; a worker's error is raised here."""
        done, failed = self.root / f"{name}.done", self.root / f"{name}.failed"
        if claim(self.root, name):
            prepare_and_mark(self.root, name)
        while not (done.exists() or failed.exists()):
            if all(p.poll() is not None for p, _ in self.procs) and not (done.exists() or failed.exists()):
                logs = "\n".join(log.read_text()[-3000:] for _, log in self.procs)
                raise RuntimeError(f"the diagnose workers exited before preparing {name}:\n{logs}")
            time.sleep(0.2)
        if failed.exists():
            raise RuntimeError(f"preparing {name} failed:\n{failed.read_text()}")
        diag_path = Path(done.read_text())
        return diag_path.parent.parent, json.loads(diag_path.read_text())

    def stop(self):
        for p, _ in self.procs:
            if p.poll() is None:
                p.terminate()
                p.wait()


def main(argv):
    root = Path(argv[0])
    for name in argv[1:]:
        if claim(root, name):
            prepare_and_mark(root, name)


if __name__ == "__main__":
    main(sys.argv[1:])
