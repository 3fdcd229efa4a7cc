"""Repeated tracking of a texture target (no centre model) on a synthetic translating texture with known truth:
every repeat reports the pick's position, not its perturbed pick's (the track is not biased by the mean of the
repeats' pick perturbations), and a repeat that has no position where run 0 has one is measured there from its own
template (vidrecon.tracker._follow_primary) unless its own identity checks refused a frame of that segment of run 0
or its template does not match there."""
import cv2
import numpy as np

from vidrecon.config import load_defaults
from vidrecon.tracker import _follow_primary, _merge, _pass, _pass_worker, _start_runs, track_points

N = 24
PICK = np.array([100.0, 90.0])


def _clip():
    """N frames 200 x 200 of a smooth random texture moving by (0.8, 0.3) px per frame; the truth of PICK."""
    rng = np.random.default_rng(3)
    tex = cv2.GaussianBlur(rng.uniform(0, 255, (260, 260)).astype(np.float32), (0, 0), 2.0)
    tex = cv2.normalize(tex, None, 20, 235, cv2.NORM_MINMAX)
    frames, truth = [], []
    for k in range(N):
        d = np.array([0.8, 0.3]) * k
        M = np.float32([[1, 0, d[0] - 30], [0, 1, d[1] - 30]])
        frames.append(cv2.warpAffine(tex, M, (200, 200), flags=cv2.INTER_CUBIC).clip(0, 255).astype(np.uint8))
        truth.append(PICK + d)
    return frames, np.array(truth)


def _conf(**kw):
    conf = load_defaults("track")
    conf.update(progress=False, workers=1, pick_perturb_px=1.5, rigid_fill=False, **kw)
    return conf


def test_texture_repeats_report_the_pick():
    """Perturbations of 1.5 px (sigma): the repeats' templates are cut up to ~3 px from the pick, yet every frame's
    mean is within 0.1 px of the pick's truth (the mean perturbation would be ~1 px off)."""
    frames, truth = _clip()
    pt = {"name": "T", "frame": 0, "px": PICK.tolist(), "target": "texture", "body": "free"}
    tr, kind = track_points(frames, [pt], _conf(), repeats=3)["T"]
    assert kind == "texture" and len(tr) == N
    err = np.array([np.hypot(s.u - truth[s.frame][0], s.v - truth[s.frame][1]) for s in tr])
    assert err.max() < 0.1, err.max()
    assert all(s.n_runs == 3 and s.u_std < 0.1 and s.v_std < 0.1 for s in tr)


def test_lost_repeat_measured_at_run_0s_position():
    """A repeat without rows in frames 12-23 (lost there) gets them back from its own template at run 0's position,
    within 0.1 px of the truth; a repeat whose identity checks refused a frame of run 0's segment (identity_gate in
    frame 14) gets none in that segment; where run 0 is put on something else (a position 20 px off) the repeat's
    template does not match and it stays lost."""
    frames, truth = _clip()
    conf = _conf()
    runs = []
    for i, off in enumerate(([0.0, 0.0], [1.2, -0.9], [-1.0, 0.7])):
        runs += _start_runs(frames, "T", 0, PICK, conf, "texture", None, i, np.array(off), True)[0]
    _pass(frames, runs, conf, {"T": []}, 3)
    r0 = next(r for r in runs if r.run == 0 and r.direction > 0)
    rep = [r for r in runs if r.run > 0 and r.direction > 0]
    assert all(set(r.out) == set(range(N)) for r in rep + [r0])
    for r in rep:
        for k in range(12, N):
            del r.out[k]
            r.lost[k] = "occluded"
    rep[0].lost[14] = "identity_gate"
    r0.out[20] = (r0.out[20][0] + 20.0, r0.out[20][1], r0.out[20][2])
    _follow_primary(frames, runs, conf)
    for r in rep:
        back = sorted(k for k in r.out if k >= 12)
        want = [] if r is rep[0] else [k for k in range(12, N) if k != 20]
        assert back == want, (r.run, back)
        err = [np.hypot(r.out[k][0] - truth[k][0], r.out[k][1] - truth[k][1]) for k in back]
        assert max(err, default=0.0) < 0.1, max(err)
        assert r.lost.get(20) == "occluded"
    assert rep[0].lost[14] == "identity_gate"
    merged = _merge(runs, 3, conf, N)
    assert {s.frame for s in merged} == set(range(N)) - {20}  # 20: run 0 alone (20 px off) is outvoted
    assert merged.lost[20] == "runs_disagree"


class _Opened(list):
    """Frames as a worker opens them (FramesSource.open): indexable, closed after the pass."""

    def close(self):
        pass


class _Source:
    def __init__(self, frames):
        self.frames = frames

    def open(self):
        return _Opened(self.frames)


def test_lost_repeat_measured_after_a_worker_pass():
    """Repeats tracked in a worker process come back with their results only (_pass_worker), but a texture
    repeat keeps its templates: _follow_primary measures it afterwards as it does after a pass in this process
    (the same rows; on a clip long enough for workers it failed on the missing template)."""
    frames, _ = _clip()
    conf = _conf()
    threads = cv2.getNumThreads()
    got = []
    try:
        for worker in (False, True):
            runs = []
            for i, off in enumerate(([0.0, 0.0], [1.2, -0.9], [-1.0, 0.7])):
                runs += _start_runs(frames, "T", 0, PICK, conf, "texture", None, i, np.array(off), True)[0]
            if worker:
                runs = [r for r in runs if r.run == 0] + _pass_worker(_Source(frames), [r for r in runs if r.run > 0],
                                                                      conf, {"T": []}, 3)
                _pass(frames, [r for r in runs if r.run == 0], conf, {"T": []}, 3)
            else:
                _pass(frames, runs, conf, {"T": []}, 3)
            for r in (r for r in runs if r.run > 0 and r.direction > 0):
                for k in range(12, N):
                    del r.out[k]
                    r.lost[k] = "occluded"
            _follow_primary(frames, runs, conf)
            got.append(sorted((r.run, r.direction, k, v) for r in runs for k, v in r.out.items()))
    finally:
        cv2.setNumThreads(threads)
    assert got[0] == got[1] and sum(1 for run, d, k, _ in got[1] if run > 0 and d > 0 and k >= 12) == 2 * (N - 12)
