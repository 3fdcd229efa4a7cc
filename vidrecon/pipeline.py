"""Pipelines chain registered stages (vidrecon.stages); they hold no measurement logic of their own.

  vidrecon run CASE --out DIR [--pipeline pipelines/run/NAME.toml | NAME | speed]
                                  calibrate -> track -> motion [-> speed] -> log -> report ->
                                  diagnose [-> simulate -> compare] -> dossier (speed when the case
                                  has no vehicle block: speed.json; report.html last), or the stages a
                                  pipeline file lists (`stages = [...]`, any registered stage),
                                  with its per-stage tables ([track], [motion], ...) overriding
                                  the defaults; an unknown stage or table is an error naming it.
                                  A NAME without a folder or suffix is pipelines/run/NAME.toml;
                                  `speed` (PIPELINE_ALIASES) is cctv_speed.toml: calibrate, track,
                                  motion, speed -> JSON, CSV and motion.png, nothing else
  vidrecon demo [--out DIR]       `run` on the bundled samples, compared with their truth.json
"""
from __future__ import annotations

import contextlib
import json
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from vidrecon import stages as registry
from vidrecon.case import load_case, project_root
from vidrecon.commands import add_case_args, load_override
from vidrecon.config import deep_merge, load_defaults, load_toml
from vidrecon.errors import VidreconError
from vidrecon.outputs import ensure_dir, write_bytes_atomic, write_json_atomic
from vidrecon.rundir import RunDir
from vidrecon.speedpoint import speed_label
from vidrecon.track import tracking_summary
from vidrecon.video import case_view, fix_malloc_threshold, large_clip, open_case_video

STAGES = registry.DEFAULT_PIPELINE


# `--pipeline NAME` shortcuts: NAME -> pipelines/run/FILE.toml
PIPELINE_ALIASES = {"speed": "cctv_speed"}


def pipeline_path(name) -> Path:
    """The pipeline file `--pipeline` names: a path as given, or a bare name (no folder, no .toml)
    resolved as pipelines/run/NAME.toml (PIPELINE_ALIASES first: `speed` -> cctv_speed.toml). A
    name with no such file is an error naming the files there."""
    s = str(name)
    if "/" in s or "\\" in s or s.endswith(".toml"):
        return Path(s)
    folder = project_root() / "pipelines" / "run"
    p = folder / f"{PIPELINE_ALIASES.get(s, s)}.toml"
    if not p.exists():
        known = sorted([*PIPELINE_ALIASES, *(f.stem for f in folder.glob("*.toml"))])
        raise VidreconError(f"--pipeline {s}: no pipeline of that name (known: {', '.join(known)}; or a path to a "
                            "pipeline file)")
    return p


def load_pipeline(path) -> tuple[tuple, dict]:
    """A pipeline file (or a name, pipeline_path): `stages = [...]` plus per-stage override tables.
    Returns (stages, override). A stage or table that is not registered is an error naming it and
    the valid ones."""
    path = pipeline_path(path)
    doc = load_toml(path)
    stages = tuple(doc.pop("stages", STAGES))
    for s in stages:
        registry.get(s, f"{path}: stages")
    doc.pop("description", None)
    registry.check_config_tables(doc, f"{path}: table")
    for name, table in doc.items():  # a misspelled setting is an error here, naming the file
        deep_merge(load_defaults(name), table, f"{path}: [{name}]")
    return stages, doc


def with_comparison(stages, case) -> tuple:
    """The stages to run: a simulation is followed by `compare` (the simulation back on the video);
    the default chain gets `simulate`, `compare` when the case asks for a simulation (a "simulation"
    block). A pipeline file that lists compare itself is left as it is. `dossier` (report.html), when
    listed, runs last: it documents what every other stage wrote."""
    stages = tuple(stages)
    last = ("dossier",) if "dossier" in stages else ()
    stages = tuple(s for s in stages if s != "dossier")
    if "simulate" not in stages and stages + last == tuple(STAGES) and (case.raw or {}).get("simulation") is not None:
        stages = stages + ("simulate",)
    if "simulate" in stages and "compare" not in stages:
        i = stages.index("simulate")
        stages = stages[: i + 1] + ("compare",) + stages[i + 1:]
    return stages + last


# Stages that read only earlier stages' outputs plus every frame in one pass: consecutive ones
# that do not read each other's artifacts (vidrecon.stages reads/writes) run concurrently
# (threads: their encoders, x264 and JPEG, release the GIL) on one shared decode of the clip.
CONCURRENT = frozenset({"log", "report"})


def _groups(stages):
    out = []
    for name in stages:
        st = registry.get(name)
        if out and name in CONCURRENT and out[-1][-1] in CONCURRENT:
            group = [registry.get(n) for n in out[-1]]
            wrote = {a for g in group for a in g.writes}
            needs = {a for g in group for a in g.reads + g.optional_reads}
            if not (set(st.reads + st.optional_reads) & wrote or set(st.writes) & needs):
                out[-1].append(name)
                continue
        out.append([name])
    return out


# stages whose failure still lets the later ones run (they draw what there is), with the artifact they would write
OPTIONAL = {"motion": "motion", "speed": "speed"}


def run(case_path, out_dir, override: dict | None = None, stages=STAGES, quiet=False, keep_going=True, video=None,
        concurrent: bool = True) -> dict:
    """Run `stages` (registered names) in order on one case (a simulation is followed by compare,
    see with_comparison); returns {stage: path written}.

    When `keep_going` and an OPTIONAL stage (motion, speed) fails with a VidreconError (e.g. a point
    tracked in too few frames), its stale output is removed, the error is printed as a WARNING,
    the later stages (log, report) still run so run.mcap and overlay.mp4 show what happened, and
    the error is raised at the end, with the tracking summary (lost frames by reason).

    The stages share one `Video` (frames decoded on demand, bounded cache); `log` and `report` run
    side by side on one decode (`concurrent=False`: one after the other). Outputs do not depend
    on either. `video` replaces the case's video file (e.g. `Video.from_frames`)."""
    case = load_case(case_path)
    stages = with_comparison(stages, case)
    for name in stages:
        registry.get(name)
    if "motion" in stages and "speed" not in stages and not case.vehicle:
        # no vehicle block: motion measures a point's speed along its path -> speed.json as well
        i = stages.index("motion") + 1
        stages = stages[:i] + ("speed",) + stages[i:]
    out_dir = ensure_dir(out_dir)
    written, failed = {}, None
    rd = RunDir(out_dir)

    def one(name, v):
        t0 = time.perf_counter()
        try:
            return registry.run_stage(name, case, out_dir, override, video=v), time.perf_counter() - t0
        finally:
            if v is not None:
                v.detach()  # a view of a shared pass: the others need not wait for this stage

    need_video = any("video" in registry.get(n).kwargs for n in stages)
    if video is None and need_video:
        opened = open_case_video(case)
    else:
        opened = contextlib.nullcontext(video if video is None else case_view(case, video))
    with opened as video:
        for group in _groups(stages):
            if video is not None and CONCURRENT & set(group) and large_clip(len(video), *video.size):
                # the pass over every frame (log + report, x264 on frame threads) grew glibc's heap ~1 MiB
                # per frame under its moving mmap threshold: fixed from here on (vidrecon.video)
                fix_malloc_threshold()
            if video is not None:
                # each stage reads its own frames: what the one before cached is dropped and the freed
                # heap handed back (a sequential pass, log + report, needs no random-access cache at all)
                video.clear_cache()
            if len(group) == 1 or not concurrent or video is None:
                done = []
                for name in group:
                    try:
                        done.append((name, one(name, video)))
                    except VidreconError as e:
                        if not (keep_going and name in OPTIONAL and name != stages[-1]):
                            raise
                        stale = rd.path(OPTIONAL[name])
                        if stale.exists():
                            stale.unlink()
                        print(f"WARNING [{name}] failed: {e}; the later stages still run to show the tracking",
                              file=sys.stderr)
                        failed = failed or (name, e)
            else:
                views = video.tee(len(group))
                with ThreadPoolExecutor(len(group), thread_name_prefix="vidrecon-stage") as ex:
                    futures = [ex.submit(one, name, v) for name, v in zip(group, views)]
                    errors = [f.exception() for f in futures]
                for e in errors:
                    if e is not None:
                        raise e
                done = [(name, f.result()) for name, f in zip(group, futures)]
            for name, (path, dt) in done:
                written[name] = path
                if not quiet:
                    print(f"[{name}] {dt:.1f} s -> {path}", file=sys.stderr)
    if failed:
        done = ", ".join(str(p) for p in written.values())
        why = ""
        if rd.tracks.exists():
            why = "; " + "; ".join(tracking_summary(out_dir).splitlines())
        raise VidreconError(f"{failed[0]}: {failed[1]}{why} (written anyway: {done})")
    return written


def summary(out_dir) -> str:
    """What a run measured, for the console: calibration residual, tracking coverage per point, the
    headline speed with its 95 % interval (m/s and km/h), rigid-body consistency, the gravity check
    (passed or not), the diagnose findings (effect, parameters, residual and speed before -> after)
    and every warning of calibration.json, tracks.meta.json, motion.json, speed.json and
    diagnosis.json (each once)."""
    rd = RunDir(out_dir)
    cal = rd.read_calibration()
    lines = [f"calibration: {cal['method']}, RMS {cal['rms_px']:.3f} px (max {cal.get('max_px', cal['rms_px']):.3f} "
             f"px) over {len(cal['reference_points'])} reference points"]
    warnings = list(cal["warnings"])
    if rd.tracks.exists():
        lines.append(tracking_summary(out_dir))
        if rd.tracks_meta.exists():
            warnings += rd.read_tracks_meta().get("warnings", [])
    if rd.motion.exists():
        mo = rd.read_motion()
        lo, hi = mo["speed_ci95_mps"]
        lines.append(f"{speed_label(mo)}: {mo['speed_mps']:.3f} m/s = {mo['speed_kmh']:.2f} km/h, "
                     f"95% [{lo:.3f}, {hi:.3f}] m/s = [{3.6 * lo:.2f}, {3.6 * hi:.2f}] km/h "
                     f"({mo['speed_definition']})")
        rb = mo.get("rigid_body") or {}
        for c in rb.get("comparisons", []):
            a, b = c["points"]
            va, vb = rb["points"][a]["speed_mps"], rb["points"][b]["speed_mps"]
            lines.append(f"rigid body '{rb['body']}': {a} {va:.3f} m/s vs {b} {vb:.3f} m/s at t = {rb['t_s']:.3f} s: "
                         + ("consistent" if c["consistent"] else "DISAGREE (see the warning)")
                         + f" (difference {c['difference_mps']:+.3f} m/s, allowed +/-"
                         f"{c['ci95_halfwidth_mps'] + c['turn_allowance_mps']:.3f})")
        for g in (mo.get("gravity_check") or {}).values():
            if "message" in g:
                lines.append(g["message"])
        warnings += mo.get("warnings", [])
    def current(p):  # written by this run, not left from an earlier one (every stage runs after calibrate)
        return p.exists() and p.stat().st_mtime >= rd.calibration.stat().st_mtime

    if current(rd.speed):
        warnings += rd.read_speed().get("warnings", [])
    if current(rd.diagnosis):
        # lazy import: diagnose (and the effect models it loads) only when a diagnosis was written
        from vidrecon.diagnose import format_report

        dg = rd.read_doc("diagnosis")
        lines += ["diagnose: " + ln.strip() for ln in format_report(dg).splitlines()]
        warnings += dg.get("warnings", [])
    seen = set(lines)
    for w in warnings:
        if w not in seen:
            seen.add(w)
            lines.append(f"warning: {w}")
    return "\n".join(lines)


def _s(t):
    return "none" if t is None else f"{t:.3f} s"


def _rmse(cmp: dict) -> str:
    s = cmp.get("summary") or {}
    return (f"{1000 * s['forehead_rmse_m']:.1f} mm (X {1000 * s['forehead_x_rmse_m']:.1f}, "
            f"Z {1000 * s['forehead_z_rmse_m']:.1f} mm)") if s else "n/a"


def simulation_level(case, out, truth: dict, cmp_before: dict) -> dict:
    """The loop's simulation level on a sample run (after simulate, compare): which approximated
    inputs explain the tracked forehead (vidrecon.effects.sim_parameters.attribute_case: every prior
    of vidrecon/defaults/sim_priors.toml, no candidate list), then the case simulated again with the
    inputs found and compared again (OUT/simulation_level/: attribution.json, attribution.md, sim.json,
    compare.json, compare.png). Prints before -> after and, when the sample's truth.json names the
    input its generator changed (head_path_source), whether the interval covers its value."""
    # lazy imports: MuJoCo and the attribution only when the demo reaches the simulation level
    # (`vidrecon run` imports this module and need not load them)
    from vidrecon.effects.sim_parameters import attribute_case, corrected_run
    from vidrecon.simulate.attribution import markdown

    folder = ensure_dir(Path(out) / "simulation_level")
    doc = attribute_case(case.path, out)
    write_json_atomic(folder / "attribution.json", doc)
    write_bytes_atomic(folder / "attribution.md", markdown(doc).encode())
    cost = doc["cost"]
    print(f"simulation level: which approximated inputs explain the tracked forehead? ({doc['measured_definition']}; "
          f"all {len(doc['candidates'])} priors of vidrecon/defaults/sim_priors.toml searched, no candidate list)")
    print(f"  {doc['status']}: chi2 {doc['chi2_before']:.1f} -> "
          + (f"{doc['chi2_after']:.2f}" if doc.get("chi2_after") is not None else "-")
          + f" over {doc['n_measured']} quantities (95 %: {doc['chi2_95_before']:.1f}); {cost['simulations']} "
          f"simulations, {cost['wall_s']:.0f} s wall")
    found = doc.get("claim") or doc.get("fitted") or []
    for f in found:
        lo, hi = f["ci95"]
        print(f"  input {'found' if doc.get('claim') else 'fitted (no cause claimed)'}: {f['input']} ({f['key']}) "
              f"declared {f['declared']:g} -> {f['fitted']:.4g}, 95% [{lo:.4g}, {hi:.4g}]")
    by_reason: dict = {}
    for k, v in (doc.get("left_alone") or {}).items():
        by_reason.setdefault(v.split(":")[0], []).append(k)
    if by_reason:
        print("  left alone: " + "; ".join(f"{r}: {', '.join(ks)}" for r, ks in by_reason.items())
              + f" (why: {folder / 'attribution.md'})")
    ns = (doc.get("identifiability") or {}).get("not_separable", [])
    if ns:
        print(f"  identifiability: {len(ns)} combinations of inputs these data cannot separate (Jacobian SVD), "
              "e.g. " + ", ".join(f"{w:+.2f} {k}" for k, w in ns[0]["combination"].items()))
    src = truth.get("head_path_source") or {}
    if src.get("key"):
        hit = next((f for f in found if f["key"] == src["key"]), None)
        verdict = ("not found" if hit is None else "inside the 95 % interval"
                   if hit["ci95"][0] <= src["value"] <= hit["ci95"][1] else "OUTSIDE the 95 % interval")
        print(f"  truth (truth.json head_path_source): {src['key']} = {src['value']:g} in the generator's MuJoCo run "
              f"(declared {src.get('declared')}) -> {verdict}")
    if not found:
        print(f"  forehead RMSE (compare): {_rmse(cmp_before)}; nothing to correct")
        return doc
    corrected_run(case.path, out, folder, found)
    rd = RunDir(registry.run_stage("compare", case, folder, {"compare": {"video": False, "mcap": False}}).parent)
    print(f"  forehead RMSE (compare): {_rmse(cmp_before)} with the declared inputs -> "
          f"{_rmse(rd.read_doc('compare'))} with the inputs found -> {rd.compare}, {rd.compare_png}")
    return doc


def demo(out_root, samples=("staged", "cctv")) -> int:
    """Run the pipeline on bundled samples and compare with their ground truth."""
    root = project_root() / "samples"
    for name in samples:
        case = root / name / "case.json"
        out = Path(out_root) / name
        print(f"== sample {name}: {case}")
        run(case, out)
        rd = RunDir(out)
        mo = rd.read_motion()
        truth = json.loads((root / name / "truth.json").read_text())
        v_true = truth.get("speed_at_impact_mps", truth.get("speed_mps"))
        v = mo["speed_mps"]
        print(summary(out))
        inside = mo["speed_ci95_mps"][0] <= v_true <= mo["speed_ci95_mps"][1]
        print(f"truth: {v_true:.3f} m/s -> error {100 * (v - v_true) / v_true:+.2f} %"
              f"{'' if inside else ' (outside the 95% interval)'}")
        names = [rd.path(a).name for n in (*STAGES, "speed") for a in registry.get(n).writes if rd.path(a).exists()]
        print(f"outputs: {out}/ " + " ".join(names) + f" ({rd.run_mcap.name}: open in Foxglove)")
        case_doc = json.loads(case.read_text())
        if (case_doc.get("vehicle") or {}).get("profile"):
            c = load_case(case)
            sim = RunDir(registry.run_stage("simulate", c, out).parent).read_sim()
            ev = sim["events"]
            cps = sim.get("check_points", {}).get("comparison", {})
            print("simulation (MuJoCo, driven by the fitted motion): check points "
                  + ", ".join(f"{q} RMS {1000 * c_['rms_m']:.1f} mm" for q, c_ in cps.items())
                  + "; after first contact: head-vehicle " + _s(ev.get("head_vehicle_contact_s"))
                  + ", head-ground " + _s(ev.get("head_ground_contact_s"))
                  + f" -> {rd.sim}, {rd.sim_mcap.name}")
            for w in sim.get("warnings") or []:
                print(f"simulation: warning: {w}")
            # lazy import: the comparison (SciPy's spatial transforms) only for a sample with a simulation
            from vidrecon.compare import format_summary

            cmp = RunDir(registry.run_stage("compare", c, out).parent).read_doc("compare")
            print("comparison with the video (simulated with the scenario's declared inputs vs tracked):")
            shown = {f"warning: simulation: {w}" for w in sim.get("warnings") or []}  # printed just above
            lines = [ln for ln in format_summary(cmp).splitlines() if ln not in shown]
            print("\n".join("  " + ln for ln in lines))
            print(f"  -> {rd.compare}, {rd.compare_mp4.name}, {rd.compare_png.name}, {rd.compare_mcap.name} "
                  "(Foxglove layout: pipelines/foxglove/compare_layout.json)")
            if not any(t.body == "pedestrian_head" for t in c.track or ()):
                print("simulation level: skipped (no tracked pedestrian_head point)")
            elif not (cmp.get("comparable") or {}).get("pedestrian", True):
                print("simulation level: skipped (the video's pedestrian cannot be compared, see above)")
            else:
                simulation_level(c, out, truth, cmp)
            registry.run_stage("dossier", c, out)  # report.html again, now with the comparison
        print(f"report: {rd.report_html} (the run in one page)")
    return 0


def register(sub):
    sp = sub.add_parser("run")  # its one-line help (every stage of DEFAULT_PIPELINE): vidrecon.cli.HELP
    add_case_args(sp)
    sp.add_argument("--pipeline", help="pipeline file (pipelines/run/*.toml) or its name: stages to run and their "
                                       "settings; `--pipeline speed`: calibrate, track, motion, speed only")

    def _run(args):
        stages, override = load_pipeline(args.pipeline) if args.pipeline else (STAGES, {})
        override = {k: dict(v) for k, v in override.items()}
        for k, v in load_override(args).items():
            override.setdefault(k, {}).update(v)
        try:
            run(args.case, args.out, override, stages)
        except VidreconError:
            if RunDir(args.out).calibration.exists():
                print(summary(args.out))  # what was measured, with the lost-frame reasons
            raise
        print(summary(args.out))
        print(f"outputs in {args.out}")
        return 0

    sp.set_defaults(func=_run)
    dp = sub.add_parser("demo")
    dp.add_argument("--out", default="out/demo", help="output folder (default out/demo)")
    dp.add_argument("--sample", action="append", choices=["staged", "cctv"], help="only these samples")
    dp.set_defaults(func=lambda a: demo(a.out, tuple(a.sample or ("staged", "cctv"))))
