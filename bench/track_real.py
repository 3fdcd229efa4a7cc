"""Benchmark: vidrecon's tracker on real footage, scored against hand picks (tests/data/real/).

    python bench/track_real.py [--clips dublin,vtest,bikes] [--repeats N] [--target NAME=KIND ...] [--json out.json]

Each clip's points (tests/data/real/<clip>/picks.json) are tracked together, as a user would, with
the default [track] settings (vidrecon/defaults/track.toml), each from its pass-A pick in its
`start_frame` (the frame a user would pick it in; default its first pick) with its declared body
and template radius, and its `target` (default auto; --target overrides it). Scored on the
annotated frames (every 5th frame, plus a few extra) by their visibility label:

- cover: visible annotated frames that have a row, of all visible annotated frames;
- RMS: px error of those rows against the pick (a static point: against the mean of its picks),
  identity errors left out; the reference is always pass A; pick = the picking noise of one pick of that point
  (RMS of pass A - pass B over the frames picked twice, / sqrt 2; a point with further passes, e.g. C by another
  method (picks.json extra_passes), pools every pairwise difference of every pair of passes in their common
  frames; the error's floor: an RMS near it is as good as the picks); "A-B px" prints the A-B figure beside it,
  and such a point gets a line with every pair's figure;
- id err: rows further than GATE_PX from the pick (on another object or the background);
- hidden rows: rows in frames labelled occluded (a position the tracker could not have seen); for a point that
  moves (vehicle, free, head) the Done-when counts them as identity errors (a row while the target is hidden is a
  position of something else: issue 27's "rows on the wrong object"); a static point's row is its fixed pick;
- re-acq: after each stretch of annotated frames where the point is not visible (occluded /
  ambiguous / outside), is the first visible annotated frame after it found within GATE_PX
  (k of n; "<1s" = those stretches shorter than 1 s);
- lost: the tracker's reasons for the frames without rows (whole clip); the track's notes follow (e.g. how many
  rows of a vehicle point were measured where its rigid body put it: vidrecon.tracker._rigid_measure);
- derived: positions of a rigid-body point in frames where it has no row, derived from the body's other points
  (vidrecon.tracker._rigid_fill; tracks_derived.csv, not measurements): how many fall in visible annotated frames,
  their RMS and max px against the picks, identity errors, their median stated 1-sigma. "cover" counts the rows;
  "+der" the visible annotated frames with a row or a derived position. The Done-when check of a vehicle point
  counts rows only ("followed" = measured in that frame: a derived position is carried from the body's other
  points, not a measurement of this one; rows + derived are printed beside it, not counted).

Done-when figures of issue 27 are checked per point and printed as PASS / FAIL.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from vidrecon.config import load_defaults  # noqa: E402
from vidrecon.tracker import lost_counts, track_points  # noqa: E402
from vidrecon.video import open_video  # noqa: E402

DATA = ROOT / "tests/data/real"
CLIPS = ("dublin", "vtest", "bikes")
GATE_PX = 5.0  # a row further than this from the pick is on the wrong object (targets are >= 5 px apart)
LABELS = ("visible", "occluded", "outside", "ambiguous")
TARGETS = ("auto", "quadrant", "circle", "ellipse", "blob", "texture", "wheel")  # a point's target kind (default auto)


def load_picks(clip: str) -> dict:
    """The picks file of `clip`, validated: every point has a body, visibility labels from LABELS,
    a pass-A pick for every visible annotated frame (moving points) or at least one (static points),
    picks inside the image, repeat picks only in frames labelled visible."""
    path = DATA / clip / "picks.json"
    d = json.loads(path.read_text())
    n = int(d["frames"])
    for name, p in d["points"].items():
        where = f"{path}: points.{name}"
        if p.get("body") not in ("vehicle", "pedestrian_head", "free", "static"):
            raise ValueError(f"{where}.body: {p.get('body')!r}")
        vis = {int(f): v for f, v in p["visibility"].items()}
        if not vis or set(vis.values()) - set(LABELS) or max(vis) >= n or min(vis) < 0:
            raise ValueError(f"{where}.visibility: labels must be {LABELS} for frames 0..{n - 1}")
        for x, e in p.get("extra_passes", {}).items():
            if x in ("A", "B") or not e.get("picked_by") or not e.get("method") or not isinstance(e.get("picks"), dict):
                raise ValueError(f"{where}.extra_passes.{x}: needs picked_by, method and picks (and not A or B)")
        for key, picks in [("picks", p["picks"]), ("repeat_picks", p["repeat_picks"])] + [
                (f"extra_passes.{x}.picks", e["picks"]) for x, e in p.get("extra_passes", {}).items()]:
            for f, uv in picks.items():
                if vis.get(int(f)) != "visible":
                    raise ValueError(f"{where}.{key}.{f}: a pick in a frame not labelled visible")
                if len(uv) != 2 or not all(math.isfinite(a) and a >= -0.5 for a in uv):
                    raise ValueError(f"{where}.{key}.{f}: {uv}")
        if p.get("target", "auto") not in TARGETS:
            raise ValueError(f"{where}.target: {p['target']!r}; one of {TARGETS}")
        if "start_frame" in p and str(p["start_frame"]) not in p["picks"]:
            raise ValueError(f"{where}.start_frame: {p['start_frame']} has no pick")
        want = [f for f, v in vis.items() if v == "visible"]
        have = {int(f) for f in p["picks"]}
        if p["body"] == "static":
            if not have:
                raise ValueError(f"{where}.picks: a static point needs at least one pick")
        elif set(want) - have:
            raise ValueError(f"{where}.picks: no pick in visible frames {sorted(set(want) - have)}")
    return d


def passes(p: dict) -> dict:
    """{pass name: {frame: [u, v]}}: "A" (picks, the scored reference), "B" (repeat_picks), then any extra passes."""
    return {"A": p["picks"], "B": p["repeat_picks"], **{x: e["picks"] for x, e in p.get("extra_passes", {}).items()}}


def picking_noise(p: dict, which=None) -> tuple[float, int]:
    """(px, n): picking noise of one pick, from the passes named in `which` (default all of them). A moving point:
    RMS 2-D distance between two passes' picks of the same frame / sqrt(2), pooled over every pair of passes and
    every frame the pair has in common (n = the number of such differences; with passes A and B only, the RMS
    A - B / sqrt 2 over the frames picked twice). A static point (one position): the RMS 2-D scatter of all its
    picks about their mean (n - 1 dof)."""
    ps = passes(p)
    ps = [ps[k] for k in (which or ps) if k in ps]
    if p["body"] == "static":
        x = np.array([uv for q in ps for uv in q.values()], float)
        if len(x) < 2:
            return float("nan"), 0
        return math.sqrt(float(((x - x.mean(0)) ** 2).sum()) / (len(x) - 1)), len(x)
    d2 = [(a[f][0] - b[f][0]) ** 2 + (a[f][1] - b[f][1]) ** 2
          for i, a in enumerate(ps) for b in ps[i + 1:] for f in a if f in b]
    if not d2:
        return float("nan"), 0
    return math.sqrt(float(np.mean(d2)) / 2), len(d2)


def pair_noise(p: dict) -> dict:
    """{"A-B": (px, n), "A-C": ...}: picking_noise of every pair of passes (frames they have in common)."""
    names = list(passes(p))
    return {f"{a}-{b}": picking_noise(p, (a, b)) for i, a in enumerate(names) for b in names[i + 1:]}


def truth_at(p: dict, f: int):
    if p["body"] == "static":
        return np.mean(np.array(list(p["picks"].values()), float), axis=0)
    uv = p["picks"].get(str(f))
    return None if uv is None else np.array(uv, float)


def score_point(p: dict, rows: dict, fps: float, derived: dict | None = None) -> dict:
    """Figures of one point. rows: {frame: (u, v)} from the tracker; derived: {frame: (u, v, u_std, v_std)}, its
    derived positions (Track.derived; none in frames with a row)."""
    vis = {int(f): v for f, v in p["visibility"].items()}
    frames = sorted(vis)
    visible = [f for f in frames if vis[f] == "visible"]
    found, err, ident = 0, [], []
    for f in visible:
        if f not in rows:
            continue
        found += 1
        e = float(np.hypot(*(np.asarray(rows[f]) - truth_at(p, f))))
        (ident if e > GATE_PX else err).append((f, e))
    hidden = [f for f in frames if vis[f] == "occluded" and f in rows]
    unscored = [f for f in frames if vis[f] == "ambiguous" and f in rows]
    # stretches of not-visible annotated frames followed by a visible one
    stretches, i = [], 0
    while i < len(frames):
        if vis[frames[i]] != "visible":
            j = i
            while j < len(frames) and vis[frames[j]] != "visible":
                j += 1
            if j < len(frames) and i > 0:  # a loss after being seen, and seen again afterwards
                back = frames[j]
                ok = back in rows and float(np.hypot(*(np.asarray(rows[back]) - truth_at(p, back)))) <= GATE_PX
                # the gap: from the last visible annotated frame to the next one, less one
                gap_s = (back - frames[i - 1] - 1) / fps
                stretches.append({"from": frames[i], "back": back, "gap_s": gap_s, "reacquired": bool(ok)})
            i = j
        else:
            i += 1
    noise, n_noise = picking_noise(p)
    noise_ab, n_ab = picking_noise(p, ("A", "B"))
    rms = math.sqrt(float(np.mean([e * e for _, e in err]))) if err else float("nan")
    d_err, d_ident, d_sd = [], [], []
    for f in visible:
        if f in (derived or {}) and f not in rows:
            e = float(np.hypot(*(np.asarray(derived[f][:2]) - truth_at(p, f))))
            (d_ident if e > GATE_PX else d_err).append((f, e))
            d_sd.append(max(derived[f][2:4]))
    both = [e for _, e in err + d_err]
    der = {"derived_found": len(d_err) + len(d_ident), "derived_identity_errors": [f for f, _ in d_ident],
           "derived_rms_px": math.sqrt(float(np.mean([e * e for _, e in d_err]))) if d_err else float("nan"),
           "derived_max_px": max((e for _, e in d_err), default=float("nan")),
           "derived_sigma_px": float(np.median(d_sd)) if d_sd else float("nan"),
           "derived_hidden": [f for f in frames if vis[f] == "occluded" and f in (derived or {})],
           "found_all": found + len(d_err) + len(d_ident),
           "rms_all_px": math.sqrt(float(np.mean(np.square(both)))) if both else float("nan")}
    der["coverage_all"] = der["found_all"] / len(visible) if visible else float("nan")
    return {**der, "visible": len(visible), "found": found,
            "coverage": found / len(visible) if visible else float("nan"),
            "rms_px": rms, "max_px": max((e for _, e in err), default=float("nan")),
            "identity_errors": [f for f, _ in ident], "hidden_rows": hidden, "ambiguous_rows": unscored,
            "stretches": stretches,
            "picking_noise_px": noise, "picking_noise_n": n_noise, "picking_noise_ab_px": noise_ab,
            "picking_noise_ab_n": n_ab, "passes": list(passes(p)),
            "picking_noise_pairs": {k: {"px": v, "n": n} for k, (v, n) in pair_noise(p).items()}}


def done_when(p: dict, s: dict) -> tuple[bool, str]:
    """Issue 27's Done-when for this point: (pass, rule)."""
    body = p["body"]
    if body == "static":
        return s["coverage"] >= 0.98 and not s["identity_errors"], "static: kept >= 98 %, 0 id err"
    short = [x for x in s["stretches"] if x["gap_s"] < 1.0]
    # a moving point's row in a frame labelled occluded is a position of something else: an identity error
    wrong = bool(s["identity_errors"]) or bool(s["hidden_rows"])
    if body == "pedestrian_head":
        ok = s["coverage"] >= 0.8 and not wrong and all(x["reacquired"] for x in short)
        return ok, "head: >= 80 %, re-acquired after every < 1 s occlusion, 0 id err (hidden rows count)"
    floor = s["picking_noise_px"] if math.isfinite(s["picking_noise_px"]) else 0.0
    # rows only: a derived position (tracks_derived.csv) is not a measurement of the point
    ok = s["coverage"] >= 0.9 and not wrong and (not found_any(s) or s["rms_px"] <= floor + 0.3)
    return ok, (f"vehicle point: rows >= 90 %, RMS <= pick noise + 0.3 = {floor + 0.3:.2f} px, 0 id err "
                "(hidden rows count)")


def found_any(s):
    return s["found"] > len(s["identity_errors"])


def run_clip(clip: str, conf: dict, repeats=None, targets=None) -> dict:
    d = load_picks(clip)
    v = open_video(ROOT / d["clip"])
    if len(v) != d["frames"]:
        raise ValueError(f"{clip}: {len(v)} frames in {d['clip']}, picks say {d['frames']}")
    pts = []
    for name, p in d["points"].items():
        f0 = int(p.get("start_frame", min(int(f) for f in p["picks"])))
        pts.append({"name": name, "frame": f0, "px": p["picks"][str(f0)], "body": p["body"],
                    "radius": p.get("template_radius_px"),
                    "target": (targets or {}).get(name, p.get("target", "auto"))})
    t0 = time.perf_counter()
    res = track_points(v.frames, pts, conf, repeats=repeats)
    dt = time.perf_counter() - t0
    out = {}
    for name, p in d["points"].items():
        samples, kind = res[name]
        rows = {s.frame: (s.u, s.v) for s in samples}
        derived = {x.frame: (x.u, x.v, x.u_std, x.v_std) for x in samples.derived}
        s = score_point(p, rows, float(d["fps"]), derived)
        s["derived_rows"] = len(derived)
        s["kind"], s["body"] = kind, p["body"]
        s["rows"], s["frames"] = len(samples), len(v)
        s["lost"] = lost_counts(samples.lost)
        s["notes"] = list(samples.notes)
        s["done"], s["rule"] = done_when(p, s)
        out[name] = s
    return {"points": out, "seconds": dt, "frames": len(v)}


def _f(x, fmt=".2f"):
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else format(x, fmt)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--clips", default=",".join(CLIPS))
    ap.add_argument("--repeats", type=int, default=None, help="tracking repeats (default: track.toml)")
    ap.add_argument("--target", action="append", default=[], metavar="NAME=KIND",
                    help="track point NAME as target KIND (e.g. car_hub=wheel) instead of its picks file's")
    ap.add_argument("--json", help="also write the figures to this JSON file")
    args = ap.parse_args(argv)
    conf = load_defaults("track")
    conf["progress"] = False
    allres = {}
    n_pass = n_all = 0
    print(f"identity gate {GATE_PX:.1f} px; figures on annotated frames (every 5th + extras), "
          "see tests/data/real/README.md")
    for clip in args.clips.split(","):
        targets = dict(t.split("=", 1) for t in args.target)
        if set(targets.values()) - set(TARGETS):
            ap.error(f"--target: kinds are {TARGETS}")
        r = run_clip(clip, conf, args.repeats, targets)
        allres[clip] = r
        print(f"\n{clip}: {r['frames']} frames, tracked in {r['seconds']:.1f} s")
        print(f"  {'point':<13}{'body':<16}{'kind':<9}{'cover':>12}{'+der':>6}{'RMS px':>8}{'pick px':>8}{'A-B px':>8}"
              f"{'max px':>8}{'id err':>7}{'hidden':>7}{'re-acq':>8}{'<1s':>6}  done-when")
        for name, s in r["points"].items():
            st = s["stretches"]
            short = [x for x in st if x["gap_s"] < 1.0]
            reacq = f"{sum(x['reacquired'] for x in st)}/{len(st)}" if st else "-"
            reacq_s = f"{sum(x['reacquired'] for x in short)}/{len(short)}" if short else "-"
            cover = f"{s['found']}/{s['visible']} {100 * s['coverage']:.0f}%"
            n_pass += s["done"]
            n_all += 1
            print(f"  {name:<13}{s['body']:<16}{s['kind']:<9}{cover:>12}{s['found_all']:>6}{_f(s['rms_px']):>8}"
                  f"{_f(s['picking_noise_px']):>8}{_f(s['picking_noise_ab_px']):>8}{_f(s['max_px']):>8}"
                  f"{len(s['identity_errors']):>7}"
                  f"{len(s['hidden_rows']):>7}{reacq:>8}{reacq_s:>6}  {'PASS' if s['done'] else 'FAIL'} ({s['rule']})")
            lost = ", ".join(f"{v} {k}" for k, v in s["lost"].items())
            print(f"  {'':<13}rows {s['rows']}/{s['frames']} frames; lost: {lost or 'none'}"
                  + (f"; id err at {s['identity_errors']}" if s["identity_errors"] else "")
                  + (f"; rows while occluded at {s['hidden_rows']}" if s["hidden_rows"] else "")
                  + (f"; rows in unscored (ambiguous) frames at {s['ambiguous_rows']}" if s["ambiguous_rows"] else ""))
            if len(s["passes"]) > 2:
                pairs = ", ".join(f"{k} {_f(v['px'])} (n {v['n']})" for k, v in s["picking_noise_pairs"].items())
                print(f"  {'':<13}pick noise pooled over passes {'/'.join(s['passes'])}: "
                      f"{_f(s['picking_noise_px'])} px (n {s['picking_noise_n']}); per pair: {pairs}; "
                      "scored against pass A")
            for note in s["notes"]:
                print(f"  {'':<13}{note}")
            if s["derived_rows"]:
                print(f"  {'':<13}derived (not measured, tracks_derived.csv): {s['derived_rows']} frames, "
                      f"{s['derived_found']} of them visible annotated: RMS {_f(s['derived_rms_px'])} px, max "
                      f"{_f(s['derived_max_px'])} px, id err {len(s['derived_identity_errors'])}, stated 1-sigma "
                      f"{_f(s['derived_sigma_px'])} px; {len(s['derived_hidden'])} in occluded frames; rows + derived: "
                      f"{s['found_all']}/{s['visible']} {100 * s['coverage_all']:.0f}%, RMS {_f(s['rms_all_px'])} px")
    print(f"\ndone-when: {n_pass} of {n_all} points pass")
    if args.json:
        Path(args.json).write_text(json.dumps(allres, indent=1, default=float) + "\n")
    return allres


if __name__ == "__main__":
    main()
