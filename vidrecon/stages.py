"""The stage registry: every pipeline stage, what it reads and what it writes.

A stage is a module with one entry function `main(conf, case_path, out_dir, **kw) -> Path written`;
it is registered here as `Stage(name, run, reads, writes, help)` where `run` is the entry as
"module:function" (imported when the stage runs, so this module imports no stage) and `reads` /
`writes` name artifacts of vidrecon.rundir.ARTIFACTS. `cli`, `pipeline` (`vidrecon run`, pipeline
files, demo), `speed` and `simulate` look stages up here; `get(name)` of an unknown name is an
error naming the valid ones. See docs/architecture.md ("Adding a stage").
"""
from __future__ import annotations

import importlib
from dataclasses import dataclass, field

from vidrecon.errors import VidreconError, unknown_message


@dataclass(frozen=True)
class Stage:
    """One pipeline stage.

    name     the stage's name (`vidrecon NAME`, `stages = [...]` in a pipeline file)
    run      entry "module:function"; the function is `main(conf, case_path, out_dir, **kw) -> Path`
    reads    artifact names (vidrecon.rundir.ARTIFACTS) the stage needs in the run folder
    writes   artifact names it writes
    help     one line: `vidrecon --help`, `vidrecon NAME --help` and docs/architecture.md's stage table
    config   name of its settings table (vidrecon/defaults/CONFIG.toml, `[CONFIG]` in pipeline files
             and --config files, case "config": {CONFIG: ...}); default: the stage's name
    optional_reads  artifacts used when present (e.g. motion.json for log and report)
    kwargs   keyword arguments `pipeline.run` may pass (e.g. "video": the opened video, shared)
    full_config  True: `conf` is the complete settings (defaults <- case config <- pipeline/--config
             <- --set); False: only the overrides (the stage merges them over its own lower layers,
             e.g. simulate: defaults <- scenario [sim] <- these)
    """

    name: str
    run: str
    reads: tuple = ()
    writes: tuple = ()
    help: str = ""
    config: str | None = None
    optional_reads: tuple = ()
    kwargs: tuple = field(default=("video",))
    full_config: bool = True

    @property
    def config_name(self) -> str:
        return self.config or self.name

    def entry(self):
        """The entry function (imports the stage's module)."""
        mod, _, fn = self.run.partition(":")
        return getattr(importlib.import_module(mod), fn or "main")

    def __call__(self, conf, case_path, out_dir, **kw):
        return self.entry()(conf, case_path, out_dir, **kw)


REGISTRY: dict[str, Stage] = {}

# the chain `vidrecon run` runs when no pipeline file names the stages
DEFAULT_PIPELINE = ("calibrate", "track", "motion", "log", "report", "diagnose", "dossier")


def register(stage: Stage) -> Stage:
    """Add a stage to the registry (a name can be registered once)."""
    if stage.name in REGISTRY and REGISTRY[stage.name] != stage:
        raise VidreconError(f"stage '{stage.name}' is registered twice")
    REGISTRY[stage.name] = stage
    return stage


def names() -> tuple:
    return tuple(REGISTRY)


def get(name: str, what: str = "stage") -> Stage:
    """The registered stage `name`; an unknown name is an error naming the valid ones."""
    try:
        return REGISTRY[name]
    except KeyError:
        raise VidreconError(unknown_message(what, name, REGISTRY)) from None


def config_tables() -> tuple:
    """Names of the settings tables a pipeline file, a --config file or a case's "config" may hold."""
    return tuple(dict.fromkeys(s.config_name for s in REGISTRY.values()))


def check_config_tables(doc: dict, where: str, valid=None) -> None:
    """Every top-level table of `doc` must name a stage's settings (`[moton]` is an error naming
    `motion`); `valid` replaces the stages' tables (e.g. ("lens",) for `vidrecon calib lens`)."""
    valid = tuple(valid) if valid else config_tables()
    for k in doc or {}:
        if k not in valid:
            raise VidreconError(unknown_message(where, k, valid))


def stage_settings(stage: Stage, case_config: dict | None, override: dict | None) -> dict:
    """The settings `stage` runs with: defaults <- case "config" <- override (pipeline file, --config,
    --set), or only the overrides for a stage with full_config False."""
    # lazy import: `vidrecon --help` reads the registry; the settings are merged only when a stage runs
    from vidrecon.config import deep_merge, load_defaults, stage_config

    if stage.full_config:
        return stage_config(stage.config_name, case_config, override)
    n = stage.config_name
    keys = load_defaults(n)
    conf = {}
    for where, layer in ((f"config.{n}", (case_config or {}).get(n, {})),
                         (f"--config [{n}]", (override or {}).get(n, {}))):
        deep_merge(keys, layer, where)  # validates the keys
        conf.update(layer)
    return conf


def run_stage(name: str, case, out_dir, override: dict | None = None, **kw):
    """Run one registered stage on a loaded case (vidrecon.case.Case); returns the path written.
    `kw` (e.g. video=) is passed when the stage accepts it (Stage.kwargs)."""
    st = get(name)
    conf = stage_settings(st, case.config, override)
    return st(conf, case.path, out_dir, **{k: v for k, v in kw.items() if k in st.kwargs})


def producer(artifact: str) -> Stage:
    """The stage that writes `artifact`."""
    for s in REGISTRY.values():
        if artifact in s.writes:
            return s
    raise VidreconError(f"no stage writes the artifact '{artifact}'")


# --------------------------------------------------------------------------------------------
# the stages (order = data flow)
# --------------------------------------------------------------------------------------------
register(Stage("calibrate", "vidrecon.calibrate.stage:main", reads=(), writes=("calibration",),
               help="camera pose/intrinsics from reference points -> calibration.json"))
register(Stage("track", "vidrecon.track:main", reads=("calibration",),
               writes=("tracks", "tracks_meta", "tracks_lost", "tracks_derived"),
               help="track picked points through the video -> tracks.csv"))
register(Stage("motion", "vidrecon.motion:main", reads=("calibration", "tracks"),
               writes=("motion", "vehicle_motion", "vehicle_motion_meta"),
               help="fit X/Z/pitch (or the distance along the path) with model selection, speed at impact or at t "
                    "with 95% interval -> motion.json"))
register(Stage("speed", "vidrecon.speed:main", reads=("calibration", "tracks"), writes=("speed",), config="motion",
               help="speed of a tracked point (CCTV): between two frames and along the track, with duplicated/dropped "
                    "frames re-timed -> speed.json"))
register(Stage("log", "vidrecon.log:main", reads=("calibration", "tracks"), optional_reads=("motion", "tracks_lost"),
               writes=("run_mcap",), help="run.mcap for Foxglove: frames, tracks as image annotations, fits as series"))
register(Stage("report", "vidrecon.report:main", reads=("calibration", "tracks"),
               optional_reads=("motion", "tracks_lost"),
               writes=("overlay", "motion_png"),
               help="overlay.mp4 (tracked + fitted points on the video), motion.png (fits, residuals); the command "
                    "then writes report.html (dossier; --pdf: report.pdf too)"))
register(Stage("diagnose", "vidrecon.diagnose:main", reads=("calibration", "tracks"), optional_reads=("motion",),
               writes=("diagnosis", "diagnosis_png", "diagnosis_mcap"),
               help="trace residuals to effects the declared model lacks, re-run, before/after "
                    "-> diagnosis.json, .png, .mcap"))
register(Stage("simulate", "vidrecon.simulate.stage:main", reads=("vehicle_motion",),
               optional_reads=("tracks", "motion"),
               writes=("sim", "sim_mcap"), kwargs=(), full_config=False,
               help="MuJoCo reconstruction: scenario TOML(s), or a case driven by its motion table -> sim.json, "
                    "sim.mcap"))
register(Stage("compare", "vidrecon.compare.stage:main", reads=("calibration", "tracks", "sim"),
               optional_reads=("motion", "vehicle_motion"),
               writes=("compare", "compare_mp4", "compare_png", "compare_mcap"),
               help="the simulation back on the video: residuals, ISO/TS 18571 -> compare.json, compare.mp4, "
                    "compare.png, compare.mcap"))
register(Stage("dossier", "vidrecon.dossier:main", reads=("calibration",),
               optional_reads=("tracks", "tracks_meta", "tracks_lost", "motion", "speed", "diagnosis", "sim", "compare",
                               "motion_png", "diagnosis_png", "compare_png", "compare_mp4"),
               writes=("report_html",),
               help="report.html: the run in one self-contained page (calibration, tracking, motion, speed with its "
                    "uncertainty budget, diagnosis, comparison, warnings, provenance); pdf = true / --pdf: report.pdf "
                    "too (headless Chromium); the last stage of `run`"))
