"""The diagnose test bed (samples/testbed/): its truth is what MuJoCo renders, its clock is what the
container says, its renders are deterministic; and one CCTV variant through calibrate, track and
diagnose as main's diagnose handles it today (the bench, bench/diagnose.py, scores every variant)."""

from __future__ import annotations

import dataclasses
import json
import os

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

from samples.testbed import generate as tb  # noqa: E402
from samples.testbed.variants import VARIANTS  # noqa: E402


def _disc_centre(img, p, r=6):
    """Centroid of the dark pixels (below the mid grey of the window) around pixel p: a target's
    black disc."""
    x0, y0 = int(round(p[0])), int(round(p[1]))
    win = img[y0 - r:y0 + r + 1, x0 - r:x0 + r + 1].astype(float)
    w = np.clip((0.5 * (win.max() + win.min()) - win), 0, None)
    yy, xx = np.mgrid[-r:r + 1, -r:r + 1]
    return np.array([x0 + (w * xx).sum() / w.sum(), y0 + (w * yy).sum() / w.sum()])


def _imager(name, **changes):
    v = dataclasses.replace(VARIANTS[name], **changes)
    lay = tb.layout_for(v)
    mo = tb.Motion(v, lay)
    return tb.Imager(v, lay, mo), mo


@pytest.mark.parametrize("name", ["clean", "k1k2p1_lens", "fisheye_lens"])
def test_targets_render_where_truth_projects_them(name):
    """MuJoCo's image of the wall and pole targets (and the vehicle's, the ball) is where the truth's
    camera + lens model puts them, within 0.3 px (ideal, Brown k1 k2 p1 and fisheye remaps)."""
    im, mo = _imager(name)
    t = 0.08
    img = im.frame(t)
    errs = {}
    for nm in ["w1", "w2", "w3", "w4", "w5", "lp1", "rp2", "P0", "P1", "Q1"]:
        p, _ = im.seen(nm, t)
        errs[nm] = float(np.hypot(*(_disc_centre(img, p) - p)))
    im.scene.close()
    assert max(errs.values()) < 0.3, errs


def test_rolling_shutter_rows_come_from_different_times():
    """Bottom-up read-out: the ball is drawn where it was at its row's exposure time (within 0.3 px),
    several px away from where a global shutter at the frame time would show it; a band render with
    zero line time is the full-frame render."""
    im, mo = _imager("rolling_shutter_bottom_up", line_time_s=1e-4)
    t = 0.3  # ball in flight, moving fast
    img = im.frame(t)
    p_rs, t_row = im.seen("ball", t)
    p_gs, _ = im.project(t, mo.point("ball", t))
    assert abs(t_row - t) > 5e-3  # its row is exposed > 5 ms from the frame time (bottom-up: rows above the last)
    c = _disc_centre(img, p_rs, r=7)
    assert np.hypot(*(c - p_rs)) < 0.3
    assert np.hypot(*(p_rs - p_gs)) > 3.0
    im.scene.close()
    im0, _ = _imager("rolling_shutter_bottom_up", line_time_s=0.0, readout="top_down")
    full = im0.scene.render(im0.motion.state(t))
    bands = np.vstack([im0.scene.render(im0.motion.state(t), r0, min(r0 + tb.BAND_ROWS, tb.H))
                       for r0 in range(0, tb.H, tb.BAND_ROWS)])
    im0.scene.close()
    assert np.mean(np.abs(full - bands)) < 0.5 and np.percentile(np.abs(full - bands), 99.5) < 8


def _free_flight_px(name):
    """(frames, true px (n, 2) of the ball, min / max u of the vehicle markers) after the release
    (impact + 2 frames) to the clip's end, from the generator's truth (no render)."""
    im, mo = _imager(name)
    v = im.v
    fr = np.arange(v.impact_frame + 2, v.frames)
    px = np.array([im.seen("ball", f / v.fps)[0] for f in fr])
    mk = np.array([im.project(f / v.fps, mo.point(m, f / v.fps))[0] for f in range(v.frames)
                   for m in tb.STAGED_MARKERS])
    im.scene.close()
    return fr, px, mk


def test_apex_variant_shows_the_apex_in_view():
    """rolling_shutter_bottom_up_apex: the ball's apex (its highest image row) is inside the clip with
    >= 30 frames of descent after it, and the ball and the vehicle markers stay >= 8 px inside the
    image for the whole flight (the older rolling_shutter_bottom_up's apex is past its last frame);
    clean_apex is the same scene with a global shutter."""
    fr, px, mk = _free_flight_px("rolling_shutter_bottom_up_apex")
    apex = int(fr[np.argmin(px[:, 1])])
    assert fr[0] + 30 <= apex <= fr[-1] - 30, apex
    for q in (px, mk):
        assert q[:, 0].min() >= 8 and q[:, 0].max() <= tb.W - 9 and q[:, 1].min() >= 8 and q[:, 1].max() <= tb.H - 9
    fr_old, px_old, _ = _free_flight_px("rolling_shutter_bottom_up")
    assert int(fr_old[np.argmin(px_old[:, 1])]) == fr_old[-1]  # still rising at its last frame
    a, c = VARIANTS["rolling_shutter_bottom_up_apex"], VARIANTS["clean_apex"]
    assert c.readout is None and c.effect is None
    assert dataclasses.replace(a, readout=None, line_time_s=0.0, effect=None, note=c.note) == c


def test_clock_model_drops_dups_jitter():
    rng = np.random.default_rng(0)
    c = tb.clock(VARIANTS["drops3"], rng)
    gaps = np.diff(c["src"])
    assert sorted(gaps.tolist()).count(4) == 1 and set(gaps.tolist()) <= {1, 4}  # one run of 3 missing frames
    assert np.allclose(np.diff(c["pts"]), tb.PTS_PER_S / 25)  # the container hides the drop
    c = tb.clock(VARIANTS["drop_next_to_dup"], rng)
    k = int(np.flatnonzero(np.diff(c["src"]) == 2)[0])
    assert c["src"][k + 2] == c["src"][k + 1] and c["t_s"][k + 2] == c["t_s"][k + 1]  # the duplicate follows
    c = tb.clock(VARIANTS["jitter20"], rng)
    dev = c["t_s"] * 30 - np.arange(len(c["t_s"]))
    assert 0.1 < np.abs(dev).max() <= 0.2 + 1e-4 and np.allclose(c["t_s"], c["pts"] / tb.PTS_PER_S)


def test_jittered_timestamps_are_in_the_container_and_renders_are_deterministic(tmp_path, monkeypatch):
    """A short jitter20 render: the container's timestamps (as vidrecon's reader sees them) are the
    truth's capture times; rendering it twice gives the same bytes."""
    from vidrecon.video import FrameReader

    monkeypatch.setitem(tb.VARIANTS, "jitter20", dataclasses.replace(VARIANTS["jitter20"], frames=12))
    a, b = tb.generate("jitter20", 3, tmp_path / "a"), tb.generate("jitter20", 3, tmp_path / "b")
    for f in ("video.mp4", "case.json", "truth.json"):
        assert (a / f).read_bytes() == (b / f).read_bytes(), f
    truth = json.loads((a / "truth.json").read_text())
    with FrameReader(a / "video.mp4") as r:
        stamps = np.asarray(r.times_s, float)
    assert len(stamps) == 12
    assert np.allclose(stamps - stamps[0], truth["t_s"], atol=2e-5)
    assert np.ptp(np.diff(stamps)) > 0.1 / 30  # variable frame rate
    case = json.loads((a / "case.json").read_text())
    assert case["fps"] == 30.0  # the declared model: evenly spaced at 30 fps


def test_wrong_fps_case_declares_a_nominal_focal_length(tmp_path):
    """wrong_fps_nominal_focal: a 30 fps container, a case saying 25, a scale bar and no intrinsics;
    calibrate reports the focal length as nominal."""
    from vidrecon.pipeline import run

    v = dataclasses.replace(VARIANTS["wrong_fps_nominal_focal"], frames=6)
    tb.VARIANTS["_wrong_fps_short"] = v
    try:
        d = tb.generate("_wrong_fps_short", 0, tmp_path / "c")
    finally:
        del tb.VARIANTS["_wrong_fps_short"]
    case = json.loads((d / "case.json").read_text())
    assert case["fps"] == 25.0 and "camera" not in case and case["calibration"]["method"] == "scale_bar"
    out = run(d / "case.json", d / "out", stages=("calibrate",), quiet=True)
    cal = json.loads(open(out["calibrate"]).read())
    assert cal["method"] == "scale_bar" and cal["notes"]["focal_nominal"] is True


@pytest.mark.parametrize("name, missing", [("drops2", 2), ("drops5", 5)])
def test_drop_run_through_diagnose(tmp_path, name, missing):
    """A CCTV render with a run of `missing` consecutive frames dropped (seed 0), through calibrate,
    track and diagnose: frame_timing is named with that run where it is, nothing else, the residual
    falls >= 3x and the final speed is within 1 % of the truth with its 95 % interval covering it
    (bench/diagnose.py runs every variant over many seeds). On drops2 the front hub leaves the image
    soon after the drop (the rear hub then passes where it left); on drops5 the rear hub, 4.86 steps
    behind, stands 1.1 steps ahead of the front hub's last position: neither gets a row of the front
    hub (vidrecon.tracker: timing multiples, the model's skipped steps, a lost point outside the image)."""
    from samples.testbed.score import score
    from vidrecon.diagnose import main as diagnose
    from vidrecon.pipeline import run

    d = tb.generate(name, 0, tmp_path / name)
    truth = json.loads((d / "truth.json").read_text())
    src = np.asarray(truth["recorded_source_frames"])
    assert np.diff(src).max() == missing + 1  # `missing` source frames missing in a row
    gap = int(np.argmax(np.diff(src)))
    run(d / "case.json", d / "out", stages=("calibrate", "track"), quiet=True)
    diag = json.loads(diagnose(None, d / "case.json", d / "out").read_text())
    s = score(d, diag)
    assert s["named"] == ["frame_timing"] and not s["wrong_named"], s
    (ft,) = diag["effects"]
    assert [(x["between_frames"], x["missing_frames"]) for x in ft["params"]["dropped"]] == [([gap, gap + 1], missing)]
    assert s["speed_ok"] and s["covered"], s
    assert s["residual"]["ratio"] >= 3, s["residual"]
