"""Benchmark: vidrecon's tracker against OpenCV's own trackers on the same rendered video.

    python bench/track.py [--frames 80] [--encodings crf16,grain] [--work bench/out/track] [--occluder]

Renders (once, cached in --work) staged side-view clips at 1280x720 with sigma = 2 grey-level
noise, H.264 at crf 16 ("crf16": x264 smooths much of the noise away in flat areas) and crf 16
with tune=grain ("grain": the noise survives), with the pedestrian's head turning through its
~75 degree rotation and the floor and pole targets as static track points. Every tracker starts
from the same picks (case.json: truth + N(0, 0.5 px), as a careful human) and, as a second
line, from the exact truth position (the most generous start for trackers without a target
model; not available to a user). Printed per tracker: px RMS error against truth by group (static;
st.clear = the static targets never hidden by the passing vehicle; vehicle; head)
over the frames where the target is visible and the tracker gave a position, the share of those
within 1 px, coverage (visible frames with a position), and
throughput in point-frames per second (tracking only, frames already decoded; best of
--timing runs on a machine shared with others). Ratios are OpenCV's RMS over vidrecon's.

OpenCV 5.1 trackers used: cv2.TrackerMIL (box centre), cv2.calcOpticalFlowPyrLK (LK only,
frame to frame; also after cv2.cornerSubPix on the pick, what an OpenCV user would do) and
cv2.matchTemplate (first template, integer peak, no refinement). The other
cv2.Tracker* classes of OpenCV 5 (DaSiamRPN, Nano, Vit) need DNN model files that are not
shipped; KCF/CSRT live in opencv-contrib, not installed.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from samples.generate import StagedSpec, render_staged  # noqa: E402
from vidrecon.config import stage_config  # noqa: E402
from vidrecon.track import track_points  # noqa: E402
from vidrecon.video import open_video  # noqa: E402

GROUPS = {"static": "static", "vehicle": "vehicle", "pedestrian_head": "head", "free": "vehicle"}


def render(work: Path, encoding: str, frames: int, occluder: bool) -> Path:
    out = work / f"staged_{encoding}_{frames}{'_occ' if occluder else ''}"
    if (out / "truth.json").exists():
        return out
    spec = StagedSpec(frames=frames, impact_frame=8, track_static=True, tune="grain" if encoding == "grain" else None)
    if occluder:
        spec.occluder = (2.2, -3.0, 0.35, 1.2)
    print(f"rendering {out.name} ({frames} frames, once) ...", file=sys.stderr)
    render_staged(spec, out, progress=False)
    return out


# --- the OpenCV baselines: each returns {name: {frame: (u, v)}} ---------------------------------


def _both_ways(frames, start, fn):
    """Run a frame-to-frame tracker forwards and backwards from `start`; fn(k_prev, k) -> p or None."""
    out = {}
    for d in (+1, -1):
        k = start + d
        while 0 <= k < len(frames):
            p = fn(k - d, k, d)
            if p is None:
                break
            out[k] = p
            k += d
    return out


def track_lk(frames, picks):
    """cv2.calcOpticalFlowPyrLK frame to frame, all points of a frame in one call."""
    res = {}
    for d in (+1, -1):
        state = {n: (f, np.asarray(p, np.float32)) for n, (f, p) in picks.items()}
        alive = set(picks)
        order = range(len(frames)) if d > 0 else range(len(frames) - 1, -1, -1)
        for k in order:
            act = [n for n in alive if (k - state[n][0]) * d == 1]
            if not act:
                continue
            p0 = np.array([state[n][1] for n in act], np.float32).reshape(-1, 1, 2)
            p1, st, _ = cv2.calcOpticalFlowPyrLK(frames[k - d], frames[k], p0, None, winSize=(21, 21), maxLevel=3)
            for i, n in enumerate(act):
                if st[i, 0] != 1:
                    alive.discard(n)
                    continue
                state[n] = (k, p1[i, 0])
                res.setdefault(n, {})[k] = tuple(map(float, p1[i, 0]))
    for n, (f, p) in picks.items():
        res.setdefault(n, {})[f] = tuple(map(float, p))
    return res


def track_subpix_lk(frames, picks):
    """What an OpenCV user would do: cv2.cornerSubPix on the pick, then LK frame to frame."""
    refined = {}
    for n, (f, p) in picks.items():
        c = cv2.cornerSubPix(frames[f], np.array([[p]], np.float32), (5, 5), (-1, -1),
                             (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 40, 0.001))
        refined[n] = (f, c[0, 0].astype(float))
    return track_lk(frames, refined)


def track_template(frames, picks, r=10, search=20):
    """Plain template matching: the first template, TM_CCOEFF_NORMED, integer peak, no update."""
    res = {}
    for n, (f0, p0) in picks.items():
        c = np.round(p0).astype(int)
        tmpl = frames[f0][c[1] - r : c[1] + r + 1, c[0] - r : c[0] + r + 1]
        pos = {+1: c.copy(), -1: c.copy()}

        def step(kp, k, d):
            x, y = pos[d]
            img = frames[k]
            x0, y0 = max(0, x - r - search), max(0, y - r - search)
            roi = img[y0 : y + r + search + 1, x0 : x + r + search + 1]
            if roi.shape[0] <= 2 * r + 1 or roi.shape[1] <= 2 * r + 1:
                return None
            m = cv2.matchTemplate(roi, tmpl, cv2.TM_CCOEFF_NORMED)
            _, _, _, (j, i) = cv2.minMaxLoc(m)
            pos[d] = np.array([x0 + j + r, y0 + i + r])
            # the template centre sits at the rounded pick: report the pick's sub-pixel offset too
            return (float(pos[d][0] + p0[0] - c[0]), float(pos[d][1] + p0[1] - c[1]))

        tr = _both_ways(frames, f0, step)
        tr[f0] = (float(p0[0]), float(p0[1]))
        res[n] = tr
    return res


def track_mil(frames, picks, half=15):
    """cv2.TrackerMIL with a (2*half+1)^2 box around the pick; position = box centre."""
    res = {}
    for n, (f0, p0) in picks.items():
        tr = {f0: (float(p0[0]), float(p0[1]))}
        for d in (+1, -1):
            k = f0 + d
            if not 0 <= k < len(frames):
                continue
            t = cv2.TrackerMIL_create()
            box = (int(round(p0[0])) - half, int(round(p0[1])) - half, 2 * half + 1, 2 * half + 1)
            off = (p0[0] - round(p0[0]), p0[1] - round(p0[1]))
            t.init(cv2.cvtColor(frames[f0], cv2.COLOR_GRAY2BGR), box)
            while 0 <= k < len(frames):
                ok, b = t.update(cv2.cvtColor(frames[k], cv2.COLOR_GRAY2BGR))
                if not ok:
                    break
                tr[k] = (b[0] + (b[2] - 1) / 2 + off[0], b[1] + (b[3] - 1) / 2 + off[1])
                k += d
        res[n] = tr
    return res


def track_vidrecon(frames, picks, repeats, conf):
    pts = [{"name": n, "frame": f, "px": p} for n, (f, p) in picks.items()]
    res = track_points(frames, pts, conf, repeats=repeats)
    return {n: {s.frame: (s.u, s.v) for s in samples} for n, (samples, _) in res.items()}


# --- scoring -----------------------------------------------------------------------------------


def score(tracks, truth, bodies):
    errs, cov, hidden_rows = {}, [], 0
    for n, body in bodies.items():
        px = np.array(truth["points"][n]["px"])
        vis = np.array(truth["points"][n]["visible"])
        tr = tracks.get(n, {})
        fr = np.array(sorted(f for f in tr if vis[f]), int)
        groups = [GROUPS[body]] + (["st.clear"] if body == "static" and vis.all() else [])
        hidden_rows += sum(1 for f in tr if not vis[f])
        cov.append((len(fr), int(vis.sum())))
        if len(fr):
            e = np.hypot(*(np.array([tr[f] for f in fr]) - px[fr]).T)
            for g in groups:
                errs.setdefault(g, []).append(e)
    rms = {g: float(np.sqrt(np.mean(np.concatenate(v) ** 2))) for g, v in errs.items()}
    allv = np.concatenate([np.concatenate(v) for g, v in errs.items() if g != "st.clear"])
    rms["all"] = float(np.sqrt(np.mean(allv**2)))
    rms["coverage"] = sum(a for a, _ in cov) / max(1, sum(b for _, b in cov))
    rms["on_target"] = float(np.mean(allv < 1.0))  # share of reported visible positions within 1 px
    rms["hidden_rows"] = hidden_rows
    return rms


def timed(fn, n_timing):
    best, out = np.inf, None
    for _ in range(n_timing):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return out, best


def bench_clip(d: Path, n_timing: int):
    case = json.loads((d / "case.json").read_text())
    truth = json.loads((d / "truth.json").read_text())
    video = open_video(d / "video.mp4", case.get("fps"))
    frames = video.frames
    bodies = {t["name"]: t["body"] for t in case["track"]}
    starts = {
        "pick": {t["name"]: (t["frame"], np.asarray(t["px"], float)) for t in case["track"]},
        "truth": {t["name"]: (t["frame"],
                              np.asarray(truth["points"][t["name"]]["px"][t["frame"]])) for t in case["track"]},
    }
    conf = stage_config("track", {})
    conf["progress"] = False
    trackers = {
        "vidrecon": lambda p: track_vidrecon(frames, p, 1, conf),
        f"vidrecon x{conf['repeats']}": lambda p: track_vidrecon(frames, p, conf["repeats"], conf),
        "cv2 LK (calcOpticalFlowPyrLK)": lambda p: track_lk(frames, p),
        "cv2 cornerSubPix + LK": lambda p: track_subpix_lk(frames, p),
        "cv2 matchTemplate (integer)": lambda p: track_template(frames, p),
        "cv2 TrackerMIL": lambda p: track_mil(frames, p),
    }
    n_pf = len(bodies) * (len(frames) - 1)
    rows = {}
    for start, picks in starts.items():
        for name, fn in trackers.items():
            reps = n_timing if (start == "pick" and "MIL" not in name) else 1  # MIL: ~40 ms a step, once is enough
            tr, dt = timed(lambda: fn(picks), reps)
            rows[(start, name)] = (score(tr, truth, bodies), n_pf / dt if start == "pick" else None)
    return rows, len(frames), video.size


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=80)
    ap.add_argument("--encodings", default="crf16,grain")
    ap.add_argument("--work", default=str(ROOT / "bench/out/track"))
    ap.add_argument("--timing", type=int, default=3, help="timing runs per tracker (best is kept)")
    ap.add_argument("--occluder", action="store_true",
                    help="add the occluding post (OpenCV trackers do not report loss)")
    a = ap.parse_args(argv)
    work = Path(a.work)
    work.mkdir(parents=True, exist_ok=True)
    print(f"cv2 {cv2.__version__}, {cv2.getNumThreads()} OpenCV threads")
    summary = []
    for enc in a.encodings.split(","):
        d = render(work, enc, a.frames, a.occluder)
        rows, n, (w, h) = bench_clip(d, a.timing)
        print(
            f"\n== {d.name}: {n} frames {w}x{h}, sigma 2 noise, H.264 crf 16{' tune=grain' if enc == 'grain' else ''} "
            "=="
        )
        hdr = (f"{'start':6s} {'tracker':32s} {'static':>8s} {'st.clear':>8s} {'vehicle':>8s} {'head':>8s} {'all':>8s} "
               f"{'ratio':>6s} {'<1px':>6s} {'cover':>6s} {'pt-fr/s':>8s}")
        print(hdr + "\n" + "-" * len(hdr))
        for start in ("pick", "truth"):
            ref = rows[(start, "vidrecon")][0]["all"]
            best_cv = min(v[0]["all"] for (s, k), v in rows.items() if s == start and k.startswith("cv2"))
            for (s, k), (r, pfs) in rows.items():
                if s != start:
                    continue
                print(f"{s:6s} {k:32s} {r.get('static', np.nan):8.4f} {r.get('st.clear', np.nan):8.4f} "
                      f"{r.get('vehicle', np.nan):8.4f} {r.get('head', np.nan):8.4f} "
                      f"{r['all']:8.4f} {r['all'] / ref:6.1f} {r['on_target']:6.1%} {r['coverage']:6.1%} "
                      f"{'' if pfs is None else f'{pfs:8.0f}'}")
            per = {g: min(v[0].get(g, np.inf) for (s, k), v in rows.items() if s == start and k.startswith("cv2"))
                   / rows[(start, "vidrecon")][0][g] for g in ("static", "st.clear", "vehicle", "head")}
            summary.append((d.name, start, best_cv / ref, per))
        pfs = rows[("pick", "vidrecon")][1]
        rep = next(k for (_, k) in rows if k.startswith("vidrecon x"))
        print(f"vidrecon throughput: {pfs:.0f} point-frames/s single run, {rows[('pick', rep)][1]:.0f} with {rep[-2:]} "
              f"repeats (target >= 1000 at {w}x{h})")
    print("\nbest OpenCV tracker RMS / vidrecon RMS (target >= 3), same picks; per group the best OpenCV tracker of "
          "that group:")
    for name, start, ratio, per in summary:
        if start == "pick":
            print(f"  {name:20s} all {ratio:6.1f}x   " + "  ".join(f"{g} {x:5.1f}x" for g, x in per.items()))
    print("oracle start (exact truth, impossible for a user; a static point that never moves is then trivially exact):")
    for name, start, ratio, per in summary:
        if start == "truth":
            print(f"  {name:20s} " + "  ".join(f"{g} {per[g]:5.1f}x" for g in ("vehicle", "head")))


if __name__ == "__main__":
    main()
