"""Pipelines chain stages; they hold no measurement logic of their own.

  vidrecon run CASE --out DIR [--pipeline pipelines/NAME.toml]
                                  calibrate -> track -> motion -> log -> report, or the stages a
                                  pipeline file lists (`stages = [...]`), with its per-stage
                                  tables ([track], [motion], ...) overriding the defaults
  vidrecon demo [--out DIR]       `run` on the bundled samples, compared with their truth.json
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from vidrecon.case import load_case, project_root
from vidrecon.config import stage_config
from vidrecon.outputs import read_json
from vidrecon.video import open_video

STAGES = ("calibrate", "track", "motion", "log", "report")


def load_pipeline(path) -> tuple[tuple, dict]:
    """A pipeline file: `stages = [...]` plus per-stage override tables. Returns (stages, override)."""
    from vidrecon.config import load_toml
    from vidrecon.errors import VidreconError

    doc = load_toml(path)
    stages = tuple(doc.pop("stages", STAGES))
    unknown = [s for s in stages if s not in STAGES]
    if unknown:
        raise VidreconError(f"{path}: stages: unknown stage(s) {', '.join(unknown)} (known: {', '.join(STAGES)})")
    doc.pop("description", None)
    return stages, doc


# Stages that read only earlier stages' outputs plus every frame in one pass, and write files no
# other stage of the group reads: consecutive ones run concurrently (threads: their encoders,
# x264 and JPEG, release the GIL) on one shared decode of the clip.
CONCURRENT = frozenset({"log", "report"})


def _groups(stages):
    out = []
    for name in stages:
        if out and name in CONCURRENT and out[-1][-1] in CONCURRENT:
            out[-1].append(name)
        else:
            out.append([name])
    return out


def run(case_path, out_dir, override: dict | None = None, stages=STAGES, quiet=False, video=None,
        concurrent: bool = True) -> dict:
    """Run `stages` in order on one case; returns {stage: path written}.

    The stages share one `Video` (frames decoded on demand, bounded cache); `log` and `report` run
    side by side on one decode (`concurrent=False`: one after the other). Outputs do not depend
    on either. `video` replaces the case's video file (e.g. `Video.from_frames`)."""
    import contextlib
    import importlib
    from concurrent.futures import ThreadPoolExecutor

    case = load_case(case_path)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = {}

    def one(name, v):
        mod = importlib.import_module(f"vidrecon.{name}")
        conf = stage_config(name, case.config, override)
        t0 = time.perf_counter()
        kwargs = {"video": v} if "video" in mod.main.__code__.co_varnames else {}
        try:
            return mod.main(conf, case.path, out_dir, **kwargs), time.perf_counter() - t0
        finally:
            v.detach()  # a view of a shared pass: the others need not wait for this stage

    own = video is None
    with open_video(case.video, case.fps) if own else contextlib.nullcontext(video) as video:
        for group in _groups(stages):
            if group[0] in CONCURRENT:
                video.clear_cache()  # one sequential pass from here: the random-access cache is not needed
            if len(group) == 1 or not concurrent:
                done = [one(name, video) for name in group]
            else:
                views = video.tee(len(group))
                with ThreadPoolExecutor(len(group), thread_name_prefix="vidrecon-stage") as ex:
                    futures = [ex.submit(one, name, v) for name, v in zip(group, views)]
                    errors = [f.exception() for f in futures]
                for e in errors:
                    if e is not None:
                        raise e
                done = [f.result() for f in futures]
            for name, (path, dt) in zip(group, done):
                written[name] = path
                if not quiet:
                    print(f"[{name}] {dt:.1f} s -> {path}", file=sys.stderr)
    return written


def summary(out_dir) -> str:
    out_dir = Path(out_dir)
    cal = read_json(out_dir / "calibration.json")
    mo = read_json(out_dir / "motion.json")
    lo, hi = mo["speed_ci95_mps"]
    lines = [f"calibration: {cal['method']}, RMS {cal['rms_px']:.3f} px over {len(cal['reference_points'])} reference points",
             f"speed: {mo['speed_at_impact_mps']:.3f} m/s = {mo['speed_at_impact_kmh']:.2f} km/h, 95% [{lo:.3f}, {hi:.3f}] m/s "
             f"({mo['speed_definition']})"]
    for w in cal["warnings"]:
        lines.append(f"warning: {w}")
    return "\n".join(lines)


def _s(t):
    return "none" if t is None else f"{t:.3f} s"


def demo(out_root, samples=("staged", "cctv")) -> int:
    """Run the pipeline on bundled samples and compare with their ground truth."""
    root = project_root() / "samples"
    for name in samples:
        case = root / name / "case.json"
        out = Path(out_root) / name
        print(f"== sample {name}: {case}")
        run(case, out)
        mo = read_json(out / "motion.json")
        truth = json.loads((root / name / "truth.json").read_text())
        v_true = truth.get("speed_at_impact_mps", truth.get("speed_mps"))
        v = mo["speed_at_impact_mps"]
        print(summary(out))
        print(f"truth: {v_true:.3f} m/s -> error {100 * (v - v_true) / v_true:+.2f} %"
              f"{'' if mo['speed_ci95_mps'][0] <= v_true <= mo['speed_ci95_mps'][1] else ' (outside the 95% interval)'}")
        print(f"outputs: {out}/calibration.json tracks.csv motion.json run.mcap (open in Foxglove) overlay.mp4 motion.png")
        case_doc = json.loads(case.read_text())
        if (case_doc.get("vehicle") or {}).get("profile"):
            from vidrecon.simulate.stage import main as simulate

            sim = read_json(simulate(None, case, out))
            ev = sim["events"]
            cps = sim.get("check_points", {}).get("comparison", {})
            print("simulation (MuJoCo, driven by the fitted motion): check points "
                  + ", ".join(f"{q} RMS {1000 * c['rms_m']:.1f} mm" for q, c in cps.items())
                  + "; after first contact: head-vehicle " + _s(ev.get("head_vehicle_contact_s"))
                  + ", head-ground " + _s(ev.get("head_ground_contact_s"))
                  + f" -> {out}/sim.json, sim.mcap")
    return 0


def register(sub):
    from vidrecon.cli import add_case_args, load_override

    sp = sub.add_parser("run", help="calibrate, track, motion, log, report in one go")
    add_case_args(sp)
    sp.add_argument("--pipeline", help="pipeline file (pipelines/*.toml): stages to run and their settings")

    def _run(args):
        stages, override = load_pipeline(args.pipeline) if args.pipeline else (STAGES, {})
        for k, v in load_override(args).items():
            override.setdefault(k, {}).update(v)
        run(args.case, args.out, override, stages)
        print(summary(args.out))
        print(f"outputs in {args.out}")
        return 0

    sp.set_defaults(func=_run)
    dp = sub.add_parser("demo", help="run the pipeline on the bundled samples and compare with their truth")
    dp.add_argument("--out", default="out/demo", help="output folder (default out/demo)")
    dp.add_argument("--sample", action="append", choices=["staged", "cctv"], help="only these samples")
    dp.set_defaults(func=lambda a: demo(a.out, tuple(a.sample or ("staged", "cctv"))))
