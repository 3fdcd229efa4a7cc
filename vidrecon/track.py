"""Stage `track`: track every picked point of the case (vidrecon.tracker) and write its files.

tracks.csv: name,frame,t,u,v,x,y,z,quality,u_std,v_std,n_runs,target,segment (plain CSV, one header line)
  u, v px OpenCV convention (mean over runs); t s from the first frame; x, y, z world m on the
  point's declared plane; quality 0..1 = NCC peak x anchor score (point symmetry for quadrant
  targets, ECC correlation for texture targets), mean over runs; u_std, v_std px = standard
  deviation over the runs that found the point in that frame (nan for a single run); n_runs =
  how many runs were averaged; target = the target kind tracked (quadrant | circle | ellipse | blob | head | texture |
  wheel);
  segment = index (0, 1, ...) of the run of consecutive frames (a new one after lost frames).
tracks_lost.csv: name,frame,t,reason for every frame of every point without a row (LOST_REASONS).
tracks_derived.csv: name,frame,t,u,v,x,y,z,u_std,v_std,lost_reason,from_points,model,n_refs: in some of those frames,
  the position of a point on a rigid body (track.rigid_bodies) derived from the body's other points found there
  (vidrecon.tracker._rigid_fill), with its 1-sigma uncertainty; not a measurement, so not in tracks.csv (the frame
  stays in tracks_lost.csv with its reason).
tracks.meta.json (sidecar): provenance (tool version, input sha256), column units, settings used,
  the lost-frame reasons and counts, warnings.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from tqdm import tqdm

from vidrecon.case import load_case
from vidrecon.commands import stage_command
from vidrecon.config import stage_config
from vidrecon.errors import VidreconError
from vidrecon.outputs import provenance
from vidrecon.rundir import LOST_COLUMNS, TRACK_COLUMNS, RunDir
from vidrecon.timing import FrameCrops, frame_crops_key
from vidrecon.tracker import LOST_REASONS, lost_counts, pick_frame_check, short_track_warning, track_points
from vidrecon.video import case_view, interlace_summary

HEADER = TRACK_COLUMNS
LOST_HEADER = LOST_COLUMNS


def _f(x, fmt):
    return "nan" if not np.isfinite(x) else format(x, fmt)


def main(conf: dict | None, case_path, out_dir, video=None) -> Path:
    """Track all picked points of the case; write out_dir/tracks.csv and return its path.

    Needs out_dir/calibration.json (stage `calibrate`) to put x, y, z on each point's plane."""
    case = load_case(case_path)
    conf = conf or stage_config("track", case.config)
    rd = RunDir(out_dir)
    cam = rd.camera()
    video = case_view(case, video)  # an interlaced clip: its fields (the case's interlace)
    todo = [t for t in case.track if t.px is not None]
    missing = [t.name for t in case.track if t.px is None]
    if missing:
        print(f"track: not picked yet, skipped: {', '.join(missing)} (vidrecon pick)", file=sys.stderr)
    if not todo:
        raise VidreconError(f"{case.path}: track: no tracked point has a pick (px)")
    spf = video.clock.samples_per_frame  # 2: an interlaced clip tracked per field (frame k = fields 2k, 2k + 1)
    for t in todo:
        if video.index_of_frame(t.frame) >= len(video):
            raise VidreconError(f"track.{t.name}.frame: {t.frame} is past the last frame ({len(video) // spf - 1})")
    if video.interlace is not None:
        print(f"track: {interlace_summary(video.interlace)}", file=sys.stderr)
        if "warning" in video.interlace:
            print(f"WARNING track: {video.interlace['warning']}", file=sys.stderr)
    bar = tqdm(
        total=len(todo) * (len(video) - 1),
        desc="tracking",
        unit="pt-frame",
        file=sys.stderr,
        disable=not conf["progress"],
    )
    keep_clear = [r.px for r in case.reference_points if r.px is not None]
    # the vehicle's reference point: its frames' crops, kept for motion's duplicate-frame test on the run's
    # shared Video (timing.FrameCrops; motion would otherwise decode its track span again)
    ref = (case.vehicle or {}).get("reference")
    crops = FrameCrops(ref) if ref in {t.name for t in todo} and getattr(video, "memo", None) is not None else None
    res = track_points(
        video.frames,
        [
            {
                "name": t.name,
                "frame": video.index_of_frame(t.frame),
                "px": t.px,
                "target": t.target,
                "body": t.body,
                "radius": t.template_radius_px,
            }
            for t in todo
        ],
        conf,
        progress=lambda: bar.update(1),
        keep_clear=keep_clear,
        on_frame=crops,
    )
    bar.close()
    if crops is not None and crops.crops:
        video.memo[frame_crops_key(ref, len(video))] = crops
    rows, lost_rows, derived_rows, kinds, warnings, pick_checks = [], [], [], {}, [], {}
    for i, t in enumerate(case.track):
        if t.px is None:
            continue
        samples, kinds[t.name] = res[t.name]
        for f, why in sorted(samples.lost.items()):
            lost_rows.append([t.name, f, f"{video.times_s[f]:.6f}", why])
        for note in getattr(samples, "notes", []):
            warnings.append(note)
            print(f"WARNING {note}", file=sys.stderr)
        w = short_track_warning(t.name, t.body, samples, len(video), conf)
        if w and conf["pick_frame_search"] > 0 and t.body != "static":  # a static point has no frame to mislabel
            pick_checks[t.name] = chk = pick_frame_check(
                video.frames, {"frame": video.index_of_frame(t.frame), "px": t.px, "target": t.target, "body": t.body,
                               "radius": t.template_radius_px}, conf, keep_clear)
            if chk["best_frame"] is not None and not chk["labelled_matches"]:
                k, kw = chk["best_frame"] // spf, chk["window_frames"] // spf  # as case frames (per field: 2k)
                w = (f"track: {t.name}: check the pick's frame (frame {k} matches better): the pick px "
                     f"{np.round(t.px, 2).tolist()} tracks as a moving point through frames {k - kw}-"
                     f"{k + kw} when taken in frame {k}, but not in the labelled frame {t.frame} "
                     f"(track[{i}].frame); set track[{i}].frame to the frame the pick was made in (vidrecon pick). "
                     "Otherwise: " + w.removeprefix("track: "))
        if w:
            warnings.append(w)
            print(f"WARNING {w}", file=sys.stderr)
        if samples.derived:
            duv = np.array([[x.u, x.v] for x in samples.derived])
            for x, p in zip(samples.derived, cam.backproject_to_plane(duv, t.plane)):
                derived_rows.append([t.name, x.frame, f"{video.times_s[x.frame]:.6f}", f"{x.u:.4f}", f"{x.v:.4f}",
                                     f"{p[0]:.5f}", f"{p[1]:.5f}", f"{p[2]:.5f}", f"{x.u_std:.4f}", f"{x.v_std:.4f}",
                                     x.lost, "+".join(x.from_points), x.model, x.n_refs])
        if not samples:
            continue
        uv = np.array([[s.u, s.v] for s in samples])
        xyz = cam.backproject_to_plane(uv, t.plane)
        for s, p in zip(samples, xyz):
            rows.append([t.name, s.frame, f"{video.times_s[s.frame]:.6f}", f"{s.u:.4f}", f"{s.v:.4f}",
                         f"{p[0]:.5f}", f"{p[1]:.5f}", f"{p[2]:.5f}", f"{s.quality:.4f}",
                         _f(s.u_std, ".4f"), _f(s.v_std, ".4f"), s.n_runs, kinds[t.name], s.segment])
    prov = provenance({"case": case.path, "video": case.video, "calibration": rd.calibration})
    counts = {n: lost_counts(res[n][0].lost) for n in res}
    meta = {
        "provenance": prov,
        "settings": conf,
        "targets": dict(kinds),
        "repeats": conf["repeats"],
        "columns": {
            "name": "track point name (case track[].name)",
            "frame": ("field index from 0: 2k and 2k + 1 are the fields of frame k, in time order" if spf == 2
                      else "frame index from 0"),
            "t": "s from the first frame (container timestamps or case fps)",
            "u": "px, OpenCV convention (origin at the centre of the top-left pixel), mean over runs",
            "v": "px, as u",
            "x": "m, world, on the point's declared plane",
            "y": "m, as x",
            "z": "m, as x",
            "quality": "0..1 = NCC peak x anchor score, mean over runs",
            "u_std": "px, spread (std) over the n_runs runs averaged (nan for one run)",
            "v_std": "px, as u_std",
            "n_runs": "runs averaged in this frame",
            "target": "target kind tracked: quadrant | circle | ellipse | blob | head | texture | wheel",
            "segment": "index (0, 1, ...) of the run of consecutive frames; a new segment follows lost frames",
        },
        "lost_frames": {
            "file": rd.tracks_lost.name,
            "columns": {"name": "track point", "frame": "frame index", "t": "s", "reason": "why there is no row"},
            "reasons": {k: {"meaning": v[0], "settings_to_try": v[1]} for k, v in LOST_REASONS.items()},
            "counts": counts,
        },
        "derived_positions": {
            "file": rd.tracks_derived.name,
            "meaning": "positions of points on a rigid body (settings rigid_bodies) in frames where they have no row, "
                       "derived from the image motion of the body's other points found there (docs/tracking.md); not "
                       "measurements: not in tracks.csv, and the frame stays in tracks_lost.csv",
            "columns": {"name": "track point", "frame": "frame index", "t": "s", "u": "px, derived", "v": "px, as u",
                        "x": "m, world, on the point's declared plane", "y": "m, as x", "z": "m, as x",
                        "u_std": "px, 1-sigma of u: the same transfer's error between frames where the point was "
                                 "found (as far as the others moved), with its spread over the runs",
                        "v_std": "px, as u_std",
                        "lost_reason": "why the point itself has no row in this frame (tracks_lost.csv)",
                        "from_points": "the points it is derived from (+-separated)",
                        "model": "image motion fitted on them: translation (1 point), similarity (2), affine (3+)",
                        "n_refs": "frames (nearest, where all were found) it is carried from; the median is taken"},
            "counts": {n: len(res[n][0].derived) for n in res if res[n][0].derived},
        },
        "warnings": warnings + ([video.interlace["warning"]] if "warning" in (video.interlace or {}) else []),
        "interlace": video.interlace,
        "samples_per_frame": spf,
    }
    if pick_checks:
        meta["pick_frame_checks"] = pick_checks
    rd.write_tracks_lost(lost_rows)
    rd.write_tracks_derived(derived_rows)
    return rd.write_tracks(rows, meta, HEADER)


def tracking_summary(out_dir) -> str:
    """One line per tracked point: frames with a row of the clip's frames (coverage %), the lost
    frames counted by reason, and how many of them have a derived position (tracks_derived.csv)."""
    rd = RunDir(out_dir)
    tr, lost, derived = rd.read_tracks(), rd.read_tracks_lost(), rd.read_tracks_derived()
    lines = []
    meta = rd.read_tracks_meta() if rd.tracks_meta.exists() else {}
    if meta.get("interlace"):
        lines.append(interlace_summary(meta["interlace"]))
    for n in list(tr) + [n for n in lost if n not in tr]:
        k = len(tr[n]["frame"]) if n in tr else 0
        c = lost_counts(lost.get(n, {}))
        total = k + sum(c.values())
        cover = f" of {total} frames ({100 * k / total:.0f} %)" if total else " frames"
        lines.append(
            f"tracked {n}: {k}{cover}"
            + (" (lost " + ", ".join(f"{v} {r}" for r, v in c.items()) + ")" if c else "")
            + (f"; {len(derived[n])} of the lost frames derived from its body's other points (tracks_derived.csv, "
               "not measured)" if derived.get(n) else "")
        )
    return "\n".join(lines)


def register(sub):
    def describe(path, args):
        return tracking_summary(args.out) + f" -> {path}"

    sp = stage_command(sub, "track", main, describe,
                       lambda args: {} if args.repeats is None else {"repeats": args.repeats})
    sp.add_argument("--repeats", type=int, help="runs from perturbed picks to average (default: config track.repeats)")
