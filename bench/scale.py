"""Benchmark: how peak memory and wall time of `vidrecon run` grow with clip length and resolution.

    nice -n 10 python bench/scale.py [--lengths 100,1000,3000] [--res 720,1080] [--work bench/out/scale]

Clips: a staged side-view scene (samples/generate.py's renderer: vehicle with its five quadrant
markers, pedestrian, floor and pole reference targets, sigma 2 grey-level noise) in which the
vehicle moves back and forth along X, x(t) = A sin(2 pi t / T) with A = 0.5 m and T = 100 frames
at 250 fps (peak 7.9 m/s, up to 4.3 px/frame at 720p and 6.4 px/frame at 1080p), with a small
periodic heave and pitch. The motion is periodic, so one period is rendered exactly (100 frames,
H.264 crf 16, one keyframe) and longer clips repeat its packets with shifted timestamps (a
1000-frame clip = 10 keyframe intervals of 100 frames): rendering stays cheap, the truth of every
frame is known, and every frame is a real rendered, noisy, compressed image. Rendered once per
resolution and cached in --work (1280x720 at f = 1100 px, 1920x1080 at f = 1650 px: same view).

Per clip, side by side in this run (the machine may be shared: compare ratios, not seconds), each
in a child process, one after the other:
  plain        the plain loop without video (plain_loop): solvePnP calibration, PyAV decode, LK +
               cornerSubPix tracking of every point, the reference point's speed at impact;
  plain+video  the same loop also drawing the run's overlay frames (crosses, names, frame/time)
               and encoding them as overlay.mp4 is encoded (vidrecon.report.overlay_encoding);
  speed        `python -m vidrecon run case.json --pipeline speed` (calibrate, track, motion,
               motion.png: the lean speed pipeline);
  run          `python -m vidrecon run case.json` (the default pipeline: + log, report with the
               overlay, diagnose, dossier).
Wall time and CPU time (user + system, the workers included); peak memory = the highest sum of
VmRSS over the process and its children (polled every 20 ms: the tracking workers count), with the
kernel's VmHWM of the largest process beside it.
Printed per clip: the four times, run/plain+video (issue 26: <= 2), run/plain, speed/plain (<= 1.5),
time per frame of run and speed against the 100-frame clip's (<= 1.3), peak MiB (<= 600), the
load average, the run's stage times and the tracking error of the vehicle markers against truth
(RMS px), so a fast run that tracks badly shows.
Results also go to --work/results.json (with --keep, added to the clips measured before).
Figures measured with it: docs/performance.md.
The case runs with default settings (re-timing on: the turns of the back-and-forth motion are
stops, not duplicated frames; vidrecon/timing.py).
"""
from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

PERIOD = 100  # frames per period of the motion (= the shortest clip)
FPS = 250.0
AMPLITUDE_M = 0.5
RES = {720: (1280, 720, 1100.0), 1080: (1920, 1080, 1650.0)}


# --- clips ---------------------------------------------------------------------------------------
def _pose(i):
    """Pitch-centre X, Z (m) and pitch (rad) of the vehicle in frame i (periodic in PERIOD)."""
    ph = 2 * np.pi * i / PERIOD
    return (AMPLITUDE_M * np.sin(ph), 0.5 + 0.003 * np.sin(2 * ph + 0.4), np.radians(0.2) * np.sin(ph + 0.3))


def render_period(res: int, work: Path) -> Path:
    """One period at resolution `res` -> work/{res}p/period.mp4, truth.json and case.json."""
    from samples.generate import (
        MARKERS,
        StagedSpec,
        covered,
        head_offset,
        pedestrian_layer,
        pedestrian_state,
        render_layer_fine,
        staged_camera,
        staged_static_layers,
        vehicle_layer,
        vehicle_local_to_world,
    )
    from vidrecon.outputs import dumps_json
    from vidrecon.video import write_video

    w, h, f = RES[res]
    d = work / f"{res}p"
    if (d / "case.json").exists() and (d / "period.mp4").exists():
        return d
    d.mkdir(parents=True, exist_ok=True)
    spec = StagedSpec(width=w, height=h, f_px=f, frames=PERIOD, impact_frame=10**9)  # the pedestrian stands
    rng = np.random.default_rng(15)
    cam = staged_camera(spec)
    layers, refs = staged_static_layers(spec)
    bg = np.zeros((h, w))
    for L in layers:
        render_layer_fine(bg, cam, L)
    ped = pedestrian_layer(spec, 0.0)
    ring = np.array([[np.cos(a), np.sin(a)] for a in np.linspace(0, 2 * np.pi, 12, endpoint=False)])
    frames, truth = [], {n: [] for n in MARKERS}
    visible = {n: [] for n in refs}
    for i in range(PERIOD):
        t = i / FPS
        veh = vehicle_layer(spec, t, _pose(i))
        img = bg.copy()
        render_layer_fine(img, cam, ped)
        render_layer_fine(img, cam, veh)
        img += rng.normal(0, spec.noise_sigma, img.shape)
        frames.append(np.clip(np.rint(img), 0, 255).astype(np.uint8))
        for n, ab in MARKERS.items():
            truth[n].append(cam.project(vehicle_local_to_world(spec, t, ab, _pose(i)))[0].tolist())
        for n, (_, wr, _) in refs.items():
            visible[n].append(not covered(cam, [veh, ped], cam.project(wr)[0] + 8 * ring).any())
        print(f"\r{res}p: rendered {i + 1}/{PERIOD}", end="", file=sys.stderr)
    print(file=sys.stderr)
    write_video(d / "period.mp4", frames, FPS, crf=16)
    px, pz, psi = pedestrian_state(spec, 0.0)
    head_w = np.array([px - head_offset(spec) * np.sin(psi), spec.ped_y, pz + head_offset(spec) * np.cos(psi)])

    def pick(p):
        q = np.asarray(p, float) + rng.normal(0, 0.5, 2)  # a careful human pick
        return [round(float(q[0]), 2), round(float(q[1]), 2)]

    ref_entries = []
    for n, (_, wr, _) in refs.items():
        k = visible[n].index(True) if any(visible[n]) else None
        if k is not None:
            ref_entries.append({"name": n, "world": [round(float(c), 4) for c in wr], "frame": k,
                                "px": pick(cam.project(wr)[0])})
    track = [{"name": n, "frame": 0, "px": pick(truth[n][0]), "plane": [0, 1, 0, spec.vehicle_y], "body": "vehicle"}
             for n in MARKERS]
    track.append({"name": "head", "frame": 0, "px": pick(cam.project(head_w)[0]), "plane": [0, 1, 0, spec.ped_y],
                  "body": "pedestrian_head"})
    case = {"video": "video.mp4", "fps": FPS,
            "camera": {"fx": f, "fy": f, "cx": cam.cx, "cy": cam.cy, "dist": [0, 0, 0, 0, 0]},
            "reference_points": ref_entries, "track": track,
            "vehicle": {"reference": "P0", "pitch_pair": ["P1", "P2"], "check_points": ["Q1", "Q2"]},
            "impact_frame": 37}
    (d / "truth.json").write_text(dumps_json({"period_frames": PERIOD, "markers_px": truth}))
    (d / "case.json").write_text(dumps_json(case))
    return d


def make_clip(period_dir: Path, n: int, work: Path) -> Path:
    """work/{res}p_{n}/: the period's packets repeated to n frames (timestamps shifted), case.json."""
    import av

    if n % PERIOD:
        raise SystemExit(f"--lengths: {n} is not a multiple of {PERIOD}")
    d = work / f"{period_dir.name}_{n}"
    d.mkdir(parents=True, exist_ok=True)
    case = json.loads((period_dir / "case.json").read_text())
    (d / "case.json").write_text(json.dumps(case, indent=1))  # default settings (re-timing on)
    if (d / "video.mp4").exists():
        return d
    with av.open(str(period_dir / "period.mp4")) as inp:
        ist = inp.streams.video[0]
        pk = [(bytes(p), p.pts, p.dts, p.is_keyframe, p.duration) for p in inp.demux(ist) if p.size]
        tb = ist.time_base
        pts = sorted(p[1] for p in pk)
        span = pts[-1] - pts[0] + (pts[1] - pts[0])
        tmp = d / "video.part.mp4"
        with av.open(str(tmp), "w", format="mp4") as out:
            ost = out.add_stream_from_template(ist)
            for r in range(n // PERIOD):
                for data, p_pts, p_dts, key, dur in pk:
                    q = av.Packet(data)
                    q.pts, q.dts = p_pts + r * span, p_dts + r * span
                    q.duration, q.time_base, q.is_keyframe = dur, tb, key
                    q.stream = ost
                    out.mux(q)
    tmp.replace(d / "video.mp4")
    return d


# --- measuring a child process -----------------------------------------------------------------
def _rss_tree_kb(pid):
    """(sum of VmRSS, largest VmHWM) in kB over pid and all its descendants."""
    total, hwm, todo = 0, 0, [pid]
    while todo:
        p = todo.pop()
        try:
            with open(f"/proc/{p}/status") as fh:
                for line in fh:
                    if line.startswith("VmHWM:"):
                        hwm = max(hwm, int(line.split()[1]))
                    elif line.startswith("VmRSS:"):
                        total += int(line.split()[1])
                        break
            for tid in os.listdir(f"/proc/{p}/task"):
                with open(f"/proc/{p}/task/{tid}/children") as fh:
                    todo += [int(c) for c in fh.read().split()]
        except (FileNotFoundError, ProcessLookupError, PermissionError):
            continue
    return total, hwm


def measure(cmd, env=None, cwd=None):
    """Run cmd; (wall s, peak MiB of the process tree, VmHWM MiB, returncode, stderr text, CPU s).
    CPU s = user + system time of the child and every descendant it waited for (wait4's rusage:
    the tracking workers are joined, so they count); less moved by other people's load than wall.
    VmHWM is the kernel's high-water mark of the largest process's resident memory (no polling
    error; read until the process exits). ru_maxrss from wait4 is not used: it also counts this
    bench process's own memory at the fork before exec (Linux keeps the larger high-water mark
    across execve), which here is the rendered clip, not the child's."""
    import threading

    t0 = time.perf_counter()
    p = subprocess.Popen(cmd, env=env, cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    peak = hwm = 0
    chunks = []
    reader = threading.Thread(target=lambda: chunks.append(p.stderr.read()), daemon=True)
    reader.start()
    while True:
        pid, status, ru = os.wait4(p.pid, os.WNOHANG)
        if pid:
            break
        rss, h = _rss_tree_kb(p.pid)
        peak, hwm = max(peak, rss), max(hwm, h)
        time.sleep(0.02)
    wall = time.perf_counter() - t0
    reader.join(10)
    p.returncode = os.waitstatus_to_exitcode(status)
    return wall, peak / 1024, hwm / 1024, p.returncode, "".join(chunks), ru.ru_utime + ru.ru_stime


# --- the plain loop (child) ----------------------------------------------------------------------
def plain_loop(case_path, video=False):
    """What a short script doing the run's work would do, in one pass: calibrate (solvePnP on the
    reference points, the case's intrinsics), decode with PyAV (grey), track every point with
    pyramidal LK from the previous frame refined by cornerSubPix (the markers are quadrant
    corners), put the reference point on its plane and give its speed at the impact frame
    (quadratic fit over +-10 frames); with `video`, also draw each frame of the run's overlay
    range (the tracked window + 1 s, vidrecon.report.overlay_range's rule: here every frame) with
    a cross and name per point and a frame/time line, and encode it as overlay.mp4 is encoded
    (vidrecon.report.overlay_encoding: same encoder, preset, threads, conversion, crf, lookahead).
    No repeats, intervals, model selection, MCAP or diagnosis."""
    import av
    import cv2

    from vidrecon.report import OVERLAY_LOOKAHEAD_MB, overlay_encoding
    from vidrecon.video import write_video

    case_path = Path(case_path)
    case = json.loads(case_path.read_text())
    c = case["camera"]
    K = np.array([[c["fx"], 0, c["cx"]], [0, c["fy"], c["cy"]], [0, 0, 1.0]])
    dist = np.asarray(c["dist"], float)
    refs = case["reference_points"]
    _, rvec, tvec = cv2.solvePnP(np.array([r["world"] for r in refs], float), np.array([r["px"] for r in refs], float),
                                 K, dist, flags=cv2.SOLVEPNP_ITERATIVE)
    R = cv2.Rodrigues(rvec)[0]
    names = [t["name"] for t in case["track"]]
    pts = np.array([t["px"] for t in case["track"]], np.float32).reshape(-1, 1, 2)
    crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01)
    src = case_path.parent / case["video"]
    with av.open(str(src)) as cnt:
        st = cnt.streams.video[0]
        w, h, n = st.width, st.height, sum(1 for pk in cnt.demux(st) if pk.size)
    fps = float(case["fps"])
    rows = []

    def tracked():
        nonlocal pts
        prev = None
        with av.open(str(src)) as cnt:
            st = cnt.streams.video[0]
            st.thread_type = "AUTO"
            for k, fr in enumerate(cnt.decode(st)):
                g = fr.to_ndarray(format="gray")
                if prev is not None:
                    pts, _, _ = cv2.calcOpticalFlowPyrLK(prev, g, pts, None, winSize=(21, 21), maxLevel=3)
                pts = cv2.cornerSubPix(g, pts, (5, 5), (-1, -1), crit)
                rows.append(pts.reshape(-1, 2).copy())
                prev = g
                yield k, g

    def drawn():
        for k, g in tracked():
            im = cv2.cvtColor(g, cv2.COLOR_GRAY2BGR)
            for name, (u, v) in zip(names, rows[-1]):
                cv2.drawMarker(im, (int(round(u)), int(round(v))), (0, 255, 0), cv2.MARKER_CROSS, 14, 2)
                cv2.putText(im, name, (int(u) + 8, int(v) - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 255, 0), 1)
            cv2.putText(im, f"frame {k}  t = {k / fps:.4f} s", (10, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.6,
                        (255, 255, 255), 1)
            yield im

    if video:
        out = case_path.parent / "plain_overlay.mp4"
        write_video(out, drawn(), min(fps, 50.0), crf=20, lookahead_mb=OVERLAY_LOOKAHEAD_MB,
                    **overlay_encoding(w, h, n))
        out.unlink()
    else:
        for _ in tracked():
            pass
    # the speed: the reference point's ray meets its plane (world X along travel), quadratic fit at impact
    ref = case["vehicle"]["reference"]
    j = names.index(ref)
    plane = np.asarray(case["track"][j]["plane"], float)
    uv = np.array([r[j] for r in rows], float)
    xn = cv2.undistortPoints(uv.reshape(-1, 1, 2), K, dist).reshape(-1, 2)
    d_cam = np.column_stack([xn, np.ones(len(xn))])
    d_w = d_cam @ R  # R^T d
    C = (-R.T @ tvec).ravel()
    s_ = (plane[3] - plane[:3] @ C) / (d_w @ plane[:3])
    X = C + s_[:, None] * d_w
    k0 = int(case["impact_frame"])
    sel = np.arange(max(0, k0 - 10), min(len(X), k0 + 11))
    coef = np.polyfit((sel - k0) / fps, X[sel, 0], 2)
    np.save(case_path.parent / "plain_tracks.npy", np.array(rows))
    return float(coef[1])


# --- the bench -----------------------------------------------------------------------------------
def _stage_times(stderr):
    return {m.group(1): float(m.group(2)) for m in re.finditer(r"^\[(\w+)\] ([0-9.]+) s", stderr, re.MULTILINE)}


def _track_error_px(clip: Path, period_dir: Path):
    from vidrecon.rundir import RunDir

    truth = json.loads((period_dir / "truth.json").read_text())["markers_px"]
    tr = RunDir(clip / "out").read_tracks()
    errs, found = [], 0
    for name, px in truth.items():
        px = np.asarray(px)
        d = tr.get(name)
        if d is None:
            continue
        tp = px[d["frame"] % PERIOD]
        errs.append(np.hypot(d["u"] - tp[:, 0], d["v"] - tp[:, 1]))
        found += len(d["frame"])
    e = np.concatenate(errs) if errs else np.array([np.nan])
    frames = max(int(d["frame"].max()) + 1 for d in tr.values())
    return float(np.sqrt(np.mean(e**2))), found / (frames * len(truth))


def _row(r, base):
    per, per0 = r["run_s"] / r["frames"], base["run_s"] / base["frames"]
    sp, sp0 = r["speed_s"] / r["frames"], base["speed_s"] / base["frames"]
    return (f"{r['res']:>5}p {r['frames']:>5} {r['run_s']:7.1f} {1000 * per:7.1f} {per / per0:5.2f} "
            f"{r['run_peak_mib']:6.0f} {r['plain_video_s']:7.1f} {r['run_s'] / r['plain_video_s']:6.2f} "
            f"{r['run_s'] / r['plain_s']:6.2f} {r['speed_s']:7.1f} {sp / sp0:5.2f} {r['speed_peak_mib']:6.0f} "
            f"{r['plain_s']:7.1f} {r['speed_s'] / r['plain_s']:6.2f}  "
            + ", ".join(f"{k} {v:.1f}" for k, v in r["stages_s"].items()))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--lengths", default="100,1000,3000")
    ap.add_argument("--res", default="720,1080")
    ap.add_argument("--work", default=str(ROOT / "bench/out/scale"))
    ap.add_argument("--keep", action="store_true", help="add to the clips already in --work/results.json (a bench "
                                                          "split over several invocations; each clip's runs and plain "
                                                          "loops are still measured side by side)")
    ap.add_argument("--plain", help=argparse.SUPPRESS)  # child mode: the plain loop on this case
    ap.add_argument("--video", action="store_true", help=argparse.SUPPRESS)  # child mode: ... writing the overlay
    a = ap.parse_args(argv)
    if a.plain:
        plain_loop(a.plain, a.video)
        return 0
    work = Path(a.work)
    lengths = [int(x) for x in a.lengths.split(",")]
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""), "MUJOCO_GL": "egl"}
    store = work / "results.json"
    results = {(r["res"], r["frames"]): r for r in json.loads(store.read_text())} if store.exists() and a.keep else {}
    results = {k: r for k, r in results.items() if "speed_s" in r}  # rows of this bench's layout only
    with open("/proc/loadavg") as fh:
        load0 = fh.read().split()[:3]
    for res in [int(x) for x in a.res.split(",")]:
        pdir = render_period(res, work)
        for n in lengths:
            clip = make_clip(pdir, n, work)
            case = clip / "case.json"
            out = {}
            for key, cmd, cwd in (
                    ("plain", [sys.executable, __file__, "--plain", str(case)], None),
                    ("plain_video", [sys.executable, __file__, "--plain", str(case), "--video"], None),
                    ("speed", [sys.executable, "-m", "vidrecon", "run", str(case), "--out", str(clip / "out_speed"),
                               "--pipeline", "speed"], str(ROOT)),
                    ("run", [sys.executable, "-m", "vidrecon", "run", str(case), "--out", str(clip / "out")],
                     str(ROOT))):
                wall, peak, hwm, rc, err, cpu = measure(cmd, env, cwd=cwd)
                if rc:
                    raise SystemExit(f"{key} failed on {case}:\n{err[-3000:]}")
                out[key] = (wall, peak, hwm, err, cpu)
            rms, cover = _track_error_px(clip, pdir)
            rw, rm, rr, err, rc_cpu = out["run"]
            with open("/proc/loadavg") as fh:
                load = fh.read().split()[:3]
            r = {"res": res, "frames": n, "run_s": rw, "run_peak_mib": rm, "run_hwm_mib": rr,
                 "plain_s": out["plain"][0], "plain_peak_mib": out["plain"][1],
                 "plain_video_s": out["plain_video"][0], "plain_video_peak_mib": out["plain_video"][1],
                 "speed_s": out["speed"][0], "speed_peak_mib": out["speed"][1],
                 "speed_stages_s": _stage_times(out["speed"][3]),
                 "cpu_s": {k: v[4] for k, v in out.items()},
                 "stages_s": _stage_times(err), "marker_rms_px": rms, "marker_coverage": cover, "loadavg": load,
                 "measured": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
            results[(res, n)] = r
            store.write_text(json.dumps(sorted(results.values(), key=lambda r: (r["res"], r["frames"])), indent=1))
            print(f"{res}p {n:5d} frames: run {rw:7.1f} s, peak {rm:5.0f} MiB (VmHWM {rr:.0f}) | plain + video "
                  f"{r['plain_video_s']:6.1f} s | speed pipeline {r['speed_s']:6.1f} s, {r['speed_peak_mib']:5.0f} MiB "
                  f"| plain {r['plain_s']:6.1f} s | CPU s run {rc_cpu:.1f}, plain + video {out['plain_video'][4]:.1f} "
                  f"(run/pv {rc_cpu / out['plain_video'][4]:.2f}), speed {out['speed'][4]:.1f}, plain "
                  f"{out['plain'][4]:.1f} | markers {rms:.3f} px RMS, {100 * cover:.1f} % found | load "
                  f"{' '.join(load)}", flush=True)
    results = sorted(results.values(), key=lambda r: (r["res"], r["frames"]))
    print(f"\nload average at the start: {' '.join(load0)}")
    print("run = vidrecon run (default pipeline); pv = the plain loop writing the overlay; speed = vidrecon run "
          "--pipeline speed; plain = the plain loop without video; x100 = time per frame / the 100-frame clip's")
    print(f"{'clip':>11} {'run s':>7} {'ms/fr':>7} {'x100':>5} {'MiB':>6} {'pv s':>7} {'run/pv':>6} {'run/pl':>6} "
          f"{'speed s':>7} {'x100':>5} {'MiB':>6} {'plain s':>7} {'sp/pl':>6}  run stages (s)")
    for r in results:
        base = min((b for b in results if b["res"] == r["res"]), key=lambda b: b["frames"])
        print(_row(r, base))
    print(f"\n-> {store}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
