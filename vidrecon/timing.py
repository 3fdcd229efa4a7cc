"""Frame timing: duplicated and dropped frames, found from the images and the tracked motion.

Real recorders drop and repeat frames and often stamp frames at a constant rate regardless, so
neither shows in the timestamps. Duplicated frames are found as near-identical images: the mean
absolute difference to the previous frame, around the tracked point, falls below `dup_ratio` x its
local median. They are removed (their image shows the same instant as the frame before). Dropped
frames are found from the per-frame displacement along the track: it comes in integer multiples of
the local step per frame interval; the time between two samples becomes (their timestamp
difference) + (multiple - timestamp slots) x the nominal interval, so real irregular timestamps are
kept and hidden gaps are re-timed. A track broken by such frames (the tracker's constant-velocity
prediction fails across them) is tracked again on the de-duplicated frames with a search window
wide enough for a doubled step.

A repeated frame is told from a vehicle that stops by how abrupt it is: a duplicate is one (or
`MAX_DUP_RUN`) frame(s) without motion between frames that move at the local pace on both sides
(`FLANK` x the local median); a vehicle slowing to a stop, standing, or turning back slows down
over several frames first, which no real vehicle can do within one frame interval. Re-timing
from the displacement is only done where the local motion per frame is at least `min_step_px`
(below it a drop cannot be told from tracking noise: those gaps keep their timestamps), the local
step per frame comes from a smooth fit of the distance where that fit follows the data and from
the running median of the steps where it does not (a vehicle going back and forth), and no gap
is re-timed by more than `MAX_MISSING_PER_GAP` missing frames (a larger multiple is reported as
irregular and keeps its timestamps), so the re-timed clock stays within a bounded factor of the
recorded one.

Shared by the motion and speed stages (`prepare_timing`); times in s, positions in px and m.
"""
from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field

import numpy as np
from numpy.polynomial import Polynomial

from vidrecon.clock import Clock
from vidrecon.config import stage_config
from vidrecon.errors import VidreconError
from vidrecon.tracker import track_point
from vidrecon.video import open_case_video


# --------------------------------------------------------------------------------------------
DIFF_MIN_MARGIN_PX = 40  # image_differences' box: at least this far round the point (_find_duplicates)
CROP_SLACK_PX = 8  # FrameCrops: kept beyond the box expected (the repeats' mean lies near repeat 0's position)
CROP_MEMO_MB = 64  # FrameCrops: at most this many MiB of crops per run (~12 KiB a 1080p frame on the bench clips)


class FrameCrops:
    """Crops of the frames round one tracked point (`name`), kept while the track stage decodes them
    (vidrecon.tracker.track_points' `on_frame`, called with each frame and the runs active in it), for
    the duplicate-frame test's image differences (image_differences' `crops`): without them `motion`
    decodes the point's track span a second time. Crop k is centred on repeat 0's position in frame k,
    max(DIFF_MIN_MARGIN_PX, 1.5 v) + v + CROP_SLACK_PX px each way (v = the fastest step per frame of
    repeat 0 so far), clipped to the image; a box that does not fit in it (a faster point later, a frame
    repeat 0 lost) is read from the frames as before. Exact pixels either way, so the same differences
    bit for bit. At most `max_mb` MiB are kept."""

    def __init__(self, name: str, max_mb: float = CROP_MEMO_MB):
        self.name, self.crops, self.nbytes, self.limit, self.vmax = name, {}, 0, max_mb * 2**20, 0.0

    def __call__(self, k, img, runs):
        r = next((r for r in runs if r.name == self.name and r.run == 0 and not r.shadow and k in r.out), None)
        if r is None or k in self.crops or self.nbytes >= self.limit:
            return
        self.vmax = max(self.vmax, float(np.hypot(*r.vel)))
        half = int(math.ceil(max(DIFF_MIN_MARGIN_PX, 1.5 * self.vmax) + self.vmax + CROP_SLACK_PX))
        u, v = r.out[k][:2]
        h, w = img.shape[:2]
        x0, y0 = max(0, int(u) - half), max(0, int(v) - half)
        x1, y1 = min(w, int(u) + half + 1), min(h, int(v) + half + 1)
        if x1 > x0 and y1 > y0:
            c = np.array(img[y0:y1, x0:x1])
            self.crops[k] = (x0, y0, c)
            self.nbytes += c.nbytes


def frame_crops_key(name, n_frames):
    """The key of a point's FrameCrops in the run's shared Video.memo (`n_frames`: the frames they index)."""
    return ("frame_crops", name, int(n_frames))


def _box(frames, crops, k, x0, y0, x1, y1):
    """frames[k][y0:y1, x0:x1], from crops[k] (FrameCrops.crops) when it holds the whole box."""
    c = crops.get(k) if crops else None
    if c is not None:
        cx, cy, a = c
        if cx <= x0 and cy <= y0 and x1 <= cx + a.shape[1] and y1 <= cy + a.shape[0]:
            return a[y0 - cy:y1 - cy, x0 - cx:x1 - cx]
    return frames[k][y0:y1, x0:x1]


def image_differences(frames, uv_by_frame, margin=DIFF_MIN_MARGIN_PX, crops=None):
    """d[k] = mean |I_k - I_(k-1)| (grey levels) in a box around the tracked point's positions in
    frames k-1 and k (+- margin px), for the frames in uv_by_frame's span (lost frames in between
    interpolated); nan elsewhere. `crops`: {k: (x0, y0, pixels)} of the frames kept by the track
    stage (FrameCrops); a box is read from there when it fits, else from `frames`."""
    n = len(frames)
    d = np.full(n, np.nan)
    if not uv_by_frame:
        return d
    fr = np.array(sorted(uv_by_frame))
    uv = np.array([uv_by_frame[f] for f in fr], float)
    h, w = frames[0].shape[:2]
    for k in range(int(fr[0]) + 1, int(fr[-1]) + 1):
        p = [np.interp(k, fr, uv[:, 0]), np.interp(k, fr, uv[:, 1])]
        q = [np.interp(k - 1, fr, uv[:, 0]), np.interp(k - 1, fr, uv[:, 1])]
        x0, x1 = int(max(0, min(p[0], q[0]) - margin)), int(min(w, max(p[0], q[0]) + margin + 1))
        y0, y1 = int(max(0, min(p[1], q[1]) - margin)), int(min(h, max(p[1], q[1]) + margin + 1))
        if x1 - x0 < 8 or y1 - y0 < 8:
            continue
        a, b = _box(frames, crops, k - 1, x0, y0, x1, y1), _box(frames, crops, k, x0, y0, x1, y1)
        d[k] = float(np.mean(np.abs(a.astype(np.int16) - b.astype(np.int16))))
    return d


MAX_DUP_RUN = 2  # at most this many repeated frames in a row (a longer still run is the scene standing still)
FLANK = 0.5  # the frames either side of a repeated one move at least this x the local median
MAX_MISSING_PER_GAP = 10  # a gap re-timed by more missing frames than this is irregular, not re-timed


def _runs(ks):
    """Sorted indices grouped into runs of consecutive ones."""
    runs = []
    for k in ks:
        if runs and k == runs[-1][-1] + 1:
            runs[-1].append(k)
        else:
            runs.append([k])
    return runs


def abrupt_runs(low, pace, limit=FLANK, max_run=MAX_DUP_RUN):
    """Indices k of `low` (sorted) that are a repeated-frame candidate: in a run of at most
    `max_run` consecutive candidates whose neighbours just outside the run both move at
    `limit` x the local pace or more (`pace(j)` gives the neighbour's ratio to the local pace, nan
    when unknown; a run at the end of the data needs its one known neighbour)."""
    out = []
    for r in _runs(low):
        if len(r) > max_run:
            continue
        flanks = [pace(r[0] - 1), pace(r[-1] + 1)]
        known = [f for f in flanks if np.isfinite(f)]
        if known and all(f >= limit for f in known):
            out += r
    return out


def detect_duplicates(d, ratio=0.25, window=5, floor=0.05):
    """Frames k whose difference to frame k-1 is below ratio x the local median (k-window..k+window,
    k excluded) -- near-identical images amid motion -- and abruptly so (`abrupt_runs`: at most
    MAX_DUP_RUN such frames in a row, the frames either side differing from their predecessors by
    at least FLANK x the local median; a vehicle slowing to a stop or turning back is not a
    repeated frame). A static scene (local median below `floor` grey levels) is never flagged."""
    n = len(d)
    low, meds = [], {}
    for k in range(1, n):
        if not np.isfinite(d[k]):
            continue
        nb = [d[j] for j in range(max(1, k - window), min(n, k + window + 1)) if j != k and np.isfinite(d[j])]
        if len(nb) < 2:
            continue
        med = float(np.median(nb))
        if med > floor and d[k] < ratio * med:
            low.append(k)
            meds[k] = med
    out = []
    for r in _runs(low):  # each run judged against its own local median
        med = float(np.median([meds[k] for k in r]))
        out += abrupt_runs(r, lambda j, med=med: d[j] / med if 1 <= j < n and np.isfinite(d[j]) else np.nan)
    return out


def _running_median(x, w):
    x = np.asarray(x, float)
    return np.array([np.median(x[max(0, i - w): i + w + 1]) for i in range(len(x))])


def retime_samples(s, stamps, dt_n, tol=0.3, iterations=3, tested=None):
    """Re-time samples of a track from their displacements.

    s (m) along the track and stamps (s) per sample (duplicates removed), dt_n the nominal frame
    interval; `tested` (bool per gap, default all) marks the gaps whose motion is large enough to
    count frame intervals in (the others keep their timestamp slots). Returns (t_new, slots per
    gap, multiples per gap (float), events) where events lists the gaps whose slot count differs
    from the timestamps or is not near an integer multiple. A gap without motion (0 slots: a
    repeated frame) is only one when it is abrupt (`abrupt_runs`: its multiple is within `tol` of
    0 and the gaps either side are whole steps, 1 - tol or more); a stop keeps its timestamps.
    A multiple above the timestamp slots + MAX_MISSING_PER_GAP is irregular, not re-timed."""
    s, stamps = np.asarray(s, float), np.asarray(stamps, float)
    ds, dtau = np.abs(np.diff(s)), np.diff(stamps)
    n_st = np.maximum(np.rint(dtau / dt_n).astype(int), 1)
    # the timestamps' own spacing in nominal intervals: a variable-rate clip (jittered stamps) moves
    # e x the step per nominal interval; a hidden drop adds a whole step on top of that
    e = np.where(dtau > 0, dtau / dt_n, n_st).astype(float)
    e = np.where(np.abs(e - n_st) < 1e-6, n_st, e)  # evenly stamped: exactly the slot counts
    tested = np.ones(len(ds), bool) if tested is None else np.asarray(tested, bool)
    step = step_local = _running_median(ds / np.maximum(e, 1e-9), 4)
    slots = n_st.copy()
    m = ds / np.maximum(step, 1e-12)
    for _ in range(iterations):
        m = ds / np.maximum(step, 1e-12)
        slots = np.maximum(n_st + np.rint(np.minimum(m - e, 1e9)).astype(int), 0)
        keep_st = ~tested | (m > n_st + MAX_MISSING_PER_GAP + tol)
        zero = np.flatnonzero((slots == 0) & ~keep_st)
        # a repeated frame: no motion (within tol) between gaps of whole steps (1 - tol or more)
        dup = set(abrupt_runs([i for i in zero if m[i] <= tol],
                              lambda j: m[j] if 0 <= j < len(m) and not keep_st[j] else np.nan, 1.0 - tol))
        keep_st[[i for i in zero if i not in dup]] = True  # motion stopped, not a repeated frame
        slots[keep_st] = n_st[keep_st]
        # local step per slot from a smooth fit of s against the re-timed time (in nominal intervals)
        k = np.concatenate([[0], np.cumsum(np.where(slots > 0, e + slots - n_st, 0))]).astype(float)
        keep = np.concatenate([[True], slots > 0])
        if keep.sum() >= 4 and k[-1] > 0:
            deg = min(2, int(keep.sum()) - 2)
            P = Polynomial.fit(k[keep], np.sign(s[-1] - s[0]) * s[keep], deg)
            mid = 0.5 * (k[:-1] + k[1:])
            step = np.abs(P.deriv()(mid))
            # where the smooth fit does not follow the local steps (e.g. motion back and forth) within
            # half the tolerance, the running median of the steps is the local step
            off = ~(np.abs(step - step_local) <= 0.5 * tol * step_local)
            if off.any():
                step = np.where(off, step_local, step)
    t = np.concatenate([[stamps[0]], stamps[0] + np.cumsum(dtau + (slots - n_st) * dt_n)])
    events = []
    for i in range(len(ds)):
        if not tested[i]:
            continue
        frac = abs(m[i] - e[i] - (slots[i] - n_st[i]))
        if slots[i] != n_st[i] or frac > tol:
            events.append({"gap": i, "multiple": float(m[i]), "slots": int(slots[i]), "timestamp_slots": int(n_st[i]),
                           "integer": bool(frac <= tol)})
    return t, slots, m, events


@dataclass
class Timing:
    """Frame timing after duplicate removal and re-timing (`clock`, a `vidrecon.clock.Clock`), and
    the corrected tracks (their "t" from that clock)."""

    tracks: dict
    report: dict
    warnings: list = field(default_factory=list)
    clock: Clock = None

    @property
    def duplicates(self) -> list:
        return list(self.clock.duplicates)

    @property
    def fps_used(self) -> float:
        """Nominal frame rate (1/s) of the recording: 1 / the clock's nominal frame interval."""
        return self.clock.rate_hz

    def time_of_frame(self, f):
        return self.clock.time_of_frame(f)


def principal_s(P):
    c = P.mean(0)
    _, _, vt = np.linalg.svd(P - c, full_matrices=False)  # (n, 3): no n x n U
    u = vt[0] if vt[0] @ (P[-1] - P[0]) >= 0 else -vt[0]
    return (P - P[0]) @ u, u


def _track_dict(frames_idx, uv, quality, clock, cam, plane):
    W = cam.backproject_to_plane(uv, plane)
    return {"frame": np.asarray(frames_idx, int), "t": clock.times(frames_idx), "u": uv[:, 0], "v": uv[:, 1],
            "x": W[:, 0], "y": W[:, 1], "z": W[:, 2], "quality": np.asarray(quality, float)}


def retrack(case, video, cam, name, dups, step_px):
    """Track `name` again on the de-duplicated frames with a search window for a doubled step."""
    tp = case.track_point(name)
    conf = stage_config("track", case.config)
    conf["progress"] = False
    conf["search_px"] = int(max(conf["search_px"], np.ceil(1.3 * step_px)))
    dset = set(dups)
    keep = [k for k in range(len(video)) if k not in dset]
    start = video.index_of_frame(tp.frame)
    while start in dset and start > 0:
        start -= 1
    j0 = keep.index(start)
    samples, kind = track_point(video.frames.subset(keep), j0, tp.px, conf, tp.target, tp.template_radius_px)
    fr = np.array([keep[s.frame] for s in samples])
    uv = np.array([[s.u, s.v] for s in samples])
    q = np.array([s.quality for s in samples])
    return _track_dict(fr, uv, q, video.clock, cam, tp.plane), kind, conf["search_px"]


def _step_px(d):
    fr = d["frame"]
    uv = np.column_stack([d["u"], d["v"]])
    one = np.diff(fr) == 1
    return float(np.median(np.linalg.norm(np.diff(uv, axis=0), axis=1)[one])) if np.any(one) else 0.0


def _find_duplicates(video, d, conf, name=None):
    uvf = {int(f): (u, v) for f, u, v in zip(d["frame"], d["u"], d["v"])}
    margin = int(max(DIFF_MIN_MARGIN_PX, 1.5 * _step_px(d)))
    # the differences of one track are needed by motion and again by diagnose's re-runs: kept on
    # the run's shared Video (a pass over the clip), keyed by the exact positions and margin
    key = ("image_differences", margin, hashlib.sha256(np.array(
        [(f, *uvf[f]) for f in sorted(uvf)], float).tobytes()).hexdigest())
    memo = getattr(video, "memo", None)
    if memo is not None and key in memo:
        diffs = memo[key].copy()
    else:
        crops = memo.get(frame_crops_key(name, len(video))) if memo is not None else None
        diffs = image_differences(video.frames, uvf, margin=margin, crops=crops and crops.crops)
        if memo is not None:
            memo[key] = diffs.copy()
    return detect_duplicates(diffs, conf["dup_ratio"])


def _broken(d, dups):
    fr = d["frame"]
    span = set(range(int(fr.min()), int(fr.max()) + 1))
    gaps = sorted(span - set(int(f) for f in fr) - set(dups))
    dups_in = [k for k in dups if fr.min() < k <= fr.max()]
    return gaps, dups_in


def prepare_timing(case, tracks, cam, conf, video, ref, kinds=None) -> Timing:
    """Detect duplicated/dropped frames from the reference point `ref`, re-track it when its track
    is broken by them, re-time, and return the tracks with duplicates removed and times corrected."""
    tr = {k: dict(v) for k, v in tracks.items()}
    d_ref = tr[ref]
    report = {"reference_point": ref, "retime": bool(conf["retime"])}
    warnings = []
    video = video or open_case_video(case)
    clock = video.clock
    if not conf["retime"]:
        for d in tr.values():
            d["t"] = clock.times(d["frame"])
        return Timing(tr, report, [], clock)
    stamps = np.asarray(clock.times_s, float)
    dt_n = clock.frame_interval_s
    report["nominal_interval_s"] = dt_n
    report["fps_used"] = clock.rate_hz
    # duplicates (near-identical images around the reference point); re-track a broken track
    dups = _find_duplicates(video, d_ref, conf, ref)
    gaps, dups_in = _broken(d_ref, dups)
    n_before = len(d_ref["frame"])
    step_px = _step_px(d_ref)
    if (gaps or dups_in) and step_px > 0:
        reason = ", ".join(x for x in ((f"{len(gaps)} lost frames" if gaps else ""),
                                       (f"{len(dups_in)} duplicated frames" if dups_in else "")) if x)
        for _ in range(3):
            try:
                new, kind, search = retrack(case, video, cam, ref, dups, step_px)
            except (VidreconError, ValueError) as e:
                warnings.append(f"re-tracking {ref} across duplicated/dropped frames failed: {e}")
                break
            if len(new["frame"]) <= n_before - len(dups_in):
                break
            tr[ref] = d_ref = new
            if kinds is not None:
                kinds[ref] = kind
            report["retracked"] = {"point": ref, "reason": f"stored track had {reason}", "search_px": search,
                                   "frames_before": int(n_before), "frames_after": int(len(new["frame"]))}
            more = _find_duplicates(video, d_ref, conf, ref)
            if set(more) <= set(dups):
                break
            dups = sorted(set(dups) | set(more))
    report["duplicate_test"] = (f"mean |I_k - I_k-1| around {ref} below {conf['dup_ratio']} x its local median "
                                "(near-identical image amid motion), frames "
                                f"{int(d_ref['frame'][0])}-{int(d_ref['frame'][-1])}")
    report["drops"] = []
    times = stamps.copy()
    # re-time from the displacement of the reference point; a gap without motion is a duplicate too
    for _ in range(3):
        dset = set(dups)
        keep = np.array([int(f) not in dset for f in d_ref["frame"]], bool)
        fr = d_ref["frame"][keep]
        if len(fr) < 6:
            break
        P = np.column_stack([d_ref["x"], d_ref["y"], d_ref["z"]])[keep]
        uv = np.column_stack([d_ref["u"], d_ref["v"]])[keep]
        s, _ = principal_s(P)
        px_step = float(np.median(np.linalg.norm(np.diff(uv, axis=0), axis=1)))
        if px_step < conf["min_step_px"]:
            report["drop_test"] = (f"skipped: {ref} moves {px_step:.2f} px per frame (< min_step_px "
                                   f"{conf['min_step_px']})")
            break
        # a gap is tested where the point moves min_step_px or more per frame interval locally
        n_st_px = np.maximum(np.rint(np.diff(stamps[fr]) / dt_n), 1)
        local_px = _running_median(np.linalg.norm(np.diff(uv, axis=0), axis=1) / n_st_px, 2)
        tested = local_px >= conf["min_step_px"]
        if not tested.all():
            report["drop_test_untested_gaps"] = int((~tested).sum())
        t_new, slots, mult, events = retime_samples(s, stamps[fr], dt_n, conf["drop_tolerance"], tested=tested)
        still = [int(fr[e["gap"] + 1]) for e in events if e["slots"] == 0]
        if still:
            dups = sorted(set(dups) | set(still))
            report.setdefault("duplicates_by_motion", []).extend(still)
            continue
        corr = t_new - stamps[fr]
        idx = np.clip(np.searchsorted(fr, np.arange(len(stamps)), side="right") - 1, 0, len(fr) - 1)
        times = stamps + corr[idx]
        n_st_all = np.maximum(np.rint(np.diff(stamps[fr]) / dt_n).astype(int), 1)
        bad = {e["gap"] for e in events if not e["integer"]}
        for i in range(len(fr) - 1):
            a, b = int(fr[i]), int(fr[i + 1])
            n_dup = sum(1 for k in dups if a < k < b)
            expected = int(n_st_all[i]) - n_dup  # source intervals the timestamps allow once duplicates are removed
            if slots[i] == expected and i not in bad:
                continue
            item = {"between_frames": [a, b], "displacement_multiple": round(float(mult[i]), 3), "slots": int(slots[i]),
                    "timestamp_slots": int(n_st_all[i]), "duplicates_between": n_dup}
            if slots[i] > expected:
                kind = "dropped" + (" (a duplicate filled the slot)" if slots[i] == n_st_all[i] else "")
                report["drops"].append({**item, "kind": kind, "missing_frames": int(slots[i] - expected)})
            elif slots[i] < expected:
                report.setdefault("irregular", []).append({**item, "kind": "less motion than the timestamps allow "
                                                           "(repeated frame not near-identical, or slowing)"})
            if i in bad:
                report.setdefault("irregular", []).append({**item, "kind": "not an integer multiple"})
                warnings.append(f"frames {a}-{b}: displacement is {mult[i]:.2f} x the local step per frame "
                                "(not an integer multiple): tracking error or abrupt speed change")
        report["drop_test"] = (f"per-interval displacement of {ref} along its track in integer multiples of the local "
                               f"step (tolerance {conf['drop_tolerance']}); median step {px_step:.1f} px")
        break
    report["duplicate_frames"] = sorted(dups)
    dset = set(dups)
    for n, d in tr.items():
        keep = np.array([int(f) not in dset for f in d["frame"]], bool)
        tr[n] = {k: v[keep] for k, v in d.items()}
    for k in sorted(dups):  # a duplicate shows the instant of the frame before it
        times[k] = times[k - 1]
    for d in tr.values():
        d["t"] = times[d["frame"]]
    n_drop = sum(x.get("missing_frames", 0) for x in report["drops"])
    report["summary"] = (f"{len(dups)} duplicated frame(s) {sorted(dups)}, {n_drop} dropped frame(s) in "
                         f"{len(report['drops'])} gap(s)")
    report["retimed"] = bool(dups or report["drops"])
    return Timing(tr, report, warnings, clock.retimed(times, sorted(dups)))
