"""Interlaced CCTV (issue 27, item 3): the renderer weaves two fields per frame, the detector tells
interlaced from progressive and the field order, a clip tracked per field gives two samples per frame
on the clock of its fields, and its speed interval is narrower than the per-frame one. Exposure: the
Lucas-Kanade step is given frames of one exposure across a stepped exposure change."""

import json
from pathlib import Path

import numpy as np
import pytest

from samples.generate import CctvSpec, render_cctv
from vidrecon.clock import Clock
from vidrecon.config import stage_config
from vidrecon.pipeline import run
from vidrecon.rundir import RunDir
from vidrecon.tracker import _lk_predict, exposure_fit, match_exposure, track_points
from vidrecon.video import FieldVideo, Video, detect_interlace, field_image, interlace_view, open_video

ROOT = Path(__file__).resolve().parents[1]
# small renders (640x360, f 500 px): the CCTV car at 50 km/h, 25 fps, sigma 2 noise, x264 crf 20
SMALL = dict(width=640, height=360, f_px=500.0, frames=24, x_rear0=-6.0, seed=5)


@pytest.fixture(scope="module")
def renders(tmp_path_factory):
    out = {}
    for name, kw in (("top", dict(interlace="top")), ("bottom", dict(interlace="bottom")),
                     ("exposure", dict(exposure_step=(10, 0.5, 20.0))), ("plain", {})):
        d = tmp_path_factory.mktemp(f"cctv_{name}")
        render_cctv(CctvSpec(**SMALL, **kw), d, progress=False)
        out[name] = d
    return out


def test_field_image_keeps_its_rows_and_interpolates_the_others():
    """A field, line-doubled, has its own rows as recorded and the other field's rows interpolated in
    place: a vertical ramp (linear in the row) comes back exact on every row, so a field's pixel (u, v)
    is the frame's pixel (u, v)."""
    rng = np.random.default_rng(0)
    im = rng.integers(0, 256, (11, 7)).astype(np.uint8)
    for parity in (0, 1):
        f = field_image(im, parity)
        assert f.shape == im.shape and np.array_equal(f[parity::2], im[parity::2])
    ramp = np.repeat((np.arange(40) * 5 + 20)[:, None], 9, axis=1).astype(np.uint8)
    for parity in (0, 1):
        f = field_image(ramp, parity).astype(int)
        inner = slice(3, -3)  # away from the top and bottom rows (extrapolated there)
        assert np.array_equal(f[inner], ramp[inner].astype(int))


def test_clock_of_fields():
    """Two samples per frame, the second half a nominal frame interval after the first, on every clock
    (evenly spaced or from timestamps); case frames map to their first field (impact, in_clip); the
    rate is doubled; with_fps keeps the fields."""
    c = Clock.from_stamps(np.array([10.0, 10.04, 10.08, 10.12]), 25.0)
    f = c.fields("top")
    assert len(f) == 8 and f.field_order == "top" and f.samples_per_frame == 2
    assert np.allclose(f.times_s, [0, 0.02, 0.04, 0.06, 0.08, 0.10, 0.12, 0.14])
    assert np.isclose(f.rate_hz, 50.0) and np.isclose(f.frame_interval_s, 0.02) and f.fps == 50.0
    assert f.sample_of_frame(3) == 6 and np.isclose(f.impact_s(3), 0.12)
    assert f.in_clip(3) and not f.in_clip(4)
    g = f.with_fps(250.0)  # a high-speed declared rate: the frames' times rescaled, the fields kept
    assert g.field_order == "top" and len(g) == 8 and np.allclose(g.times_s[:4], [0, 0.002, 0.004, 0.006])
    with pytest.raises(ValueError):
        f.fields("top")


@pytest.mark.parametrize("clip", ["tests/data/safecross-dublin/example.mp4", "tests/data/vtest/vtest_first60.mp4",
                                  "tests/data/real/bikes/bikes_street.mp4", "samples/staged/video.mp4",
                                  "samples/cctv/video.mp4"])
def test_progressive_clips_are_progressive(clip):
    """Real clips (Dublin CCTV, vtest, bikes) and the bundled renders are progressive, confidently: comb
    ratio well under the limit (0.40-0.53 measured against 1.5), so they are tracked per frame."""
    v = open_video(ROOT / clip)
    d = detect_interlace(v.frames)
    print(clip, d)
    assert d["result"] == "progressive" and d["confident"] and d["comb_ratio"] < 0.75
    w = interlace_view(v, "auto")
    assert not isinstance(w, FieldVideo) and w.interlace["tracked_per"] == "frame" and len(w) == len(v)


def test_detects_interlace_and_field_order(renders):
    """The interlaced renders are found interlaced with their field order; `auto` then gives the fields
    (2 per frame) at the times of the render's fields."""
    for order in ("top", "bottom"):
        v = open_video(renders[order] / "video.mp4")
        d = detect_interlace(v.frames)
        print(order, d)
        assert d["result"] == "interlaced" and d["field_order"] == order and d["confident"]
        assert d["comb_ratio"] > 2.0
        assert (d["field_order_ratio"] > 1.5) if order == "top" else (d["field_order_ratio"] < 1 / 1.5)
        w = interlace_view(v, "auto")
        truth = json.loads((renders[order] / "truth.json").read_text())
        assert isinstance(w, FieldVideo) and len(w) == 2 * len(v) and w.interlace["field_order"] == order
        assert truth["fields"]["order"] == order
        assert np.allclose(w.times_s, truth["fields"]["t_s"], atol=1e-6)
        first = 0 if order == "top" else 1  # the first field's rows are the frame's, line-doubled
        assert np.array_equal(w.frames[4][first::2], v.frames[2][first::2])
        assert np.array_equal(w.frames[5][1 - first::2], v.frames[2][1 - first::2])
        assert [k for k, _ in w.iter_frames(3, 8)] == [3, 4, 5, 6, 7]
        again = w.frames.source().open()  # what a worker process opens (repeats tracked in parallel)
        assert len(again) == len(w) and np.array_equal(again[7], w.frames[7])
        again.close()
        # a declared order the clip contradicts is tracked as declared, with a warning
        other = interlace_view(v, "bottom" if order == "top" else "top")
        assert isinstance(other, FieldVideo) and "warning" in other.interlace


def test_fields_tracked_at_their_own_positions(renders):
    """Tracked per field, the hub is followed in every field with the wheel in view, against the truth
    at each field's own time (the second field half a frame later: ~12 px further)."""
    v = interlace_view(open_video(renders["top"] / "video.mp4"), "auto")
    truth = json.loads((renders["top"] / "truth.json").read_text())
    case = json.loads((renders["top"] / "case.json").read_text())
    t = case["track"][0]
    px = np.array(truth["fields"]["points"]["hub_front"]["px"])
    conf = stage_config("track", {})
    conf["progress"] = False
    s, kind = track_points(v.frames, [{"name": "h", "frame": v.index_of_frame(t["frame"]), "px": t["px"],
                                       "target": "auto", "body": "vehicle", "radius": 12}], conf)["h"]
    f = np.array([x.frame for x in s])
    e = np.array([[x.u, x.v] for x in s]) - px[f]
    rms = np.sqrt(np.mean(e**2, axis=0))
    tyre = 0.31 * SMALL["f_px"] / 12.0
    in_view = np.flatnonzero((px[:, 0] > tyre) & (px[:, 0] < SMALL["width"] - tyre))
    print(f"per field: {kind}, {len(s)} rows of {len(v)} fields, RMS u {rms[0]:.3f} v {rms[1]:.3f} px")
    assert kind == "circle" and np.all(rms < 0.3)
    assert len(set(f) & set(in_view)) >= 0.9 * len(in_view)
    assert np.median(np.abs(np.diff(px[f, 0]))) > 8  # a field apart is half a frame of motion


def test_per_field_speed_interval_narrower(renders, tmp_path):
    """The pipeline (calibrate, track, motion, speed) on the interlaced render: per field it gives 50
    samples/s (the tracks' times are the clock's fields), and the speed's 95 % interval is narrower
    than the per-frame one on the same clip, with the truth inside both."""
    d = renders["top"]
    truth = json.loads((d / "truth.json").read_text())
    res = {}
    for mode in ("auto", "none"):
        case = json.loads((d / "case.json").read_text())
        case["interlace"] = mode
        case["video"] = str(d / "video.mp4")
        cp = tmp_path / f"case_{mode}.json"
        cp.write_text(json.dumps(case))
        out = tmp_path / mode
        run(cp, out, stages=("calibrate", "track", "motion", "speed"), quiet=True)
        rd = RunDir(out)
        tr, meta, mo = rd.read_tracks()["hub_front"], rd.read_tracks_meta(), rd.read_motion()
        res[mode] = (tr, meta, mo)
        lo, hi = mo["speed_ci95_mps"]
        print(f"{mode}: {len(tr['frame'])} rows, speed {mo['speed_mps']:.4f} m/s, 95 % [{lo:.4f}, {hi:.4f}] "
              f"(half-width {(hi - lo) / 2:.4f}), truth {truth['speed_mps']}")
        assert lo <= truth["speed_mps"] <= hi
    tf, meta, mo = res["auto"]
    assert meta["interlace"]["tracked_per"] == "field" and meta["samples_per_frame"] == 2
    assert np.allclose(tf["t"], np.asarray(truth["fields"]["t_s"])[tf["frame"]], atol=1e-6)
    assert np.isclose(1 / np.median(np.diff(tf["t"])), 50.0)
    assert len(tf["frame"]) > 1.8 * len(res["none"][0]["frame"])
    w_field = np.diff(mo["speed_ci95_mps"])[0]
    w_frame = np.diff(res["none"][2]["speed_ci95_mps"])[0]
    assert w_field < 0.8 * w_frame


def test_exposure_step(renders):
    """A stepped exposure change (gain 0.5, offset +20 grey levels from frame 10; otherwise the same
    render, same noise, as `plain`): the gain and offset are recovered from the two frames. Lucas-Kanade
    across the step, at 33 points on the car, fails its forward-backward check at most of them on the raw
    frames; given the previous frame mapped to the new exposure it gives what it gives without the step
    (median 0.1 px from it). Frames of one exposure are left as they are (the bundled samples: no frame
    pair triggers it, so their tracks are unchanged). The tracker follows the hub through the step."""
    d = renders["exposure"]
    v, plain = open_video(d / "video.mp4"), open_video(renders["plain"] / "video.mp4")
    truth = json.loads((d / "truth.json").read_text())
    assert truth["exposure_step"] == {"from_frame": 10, "gain": 0.5, "offset": 20.0}
    g, o, dev = exposure_fit(v.frames[9], v.frames[10])
    assert abs(g - 0.5) < 0.02 and abs(o - 20) < 2.5 and dev > 30
    conf = stage_config("track", {})
    px, rear = (np.array(truth["points"][n]["px"]) for n in ("hub_front", "hub_rear"))
    k, vel = 10, px[9] - px[8]

    class Run:
        def __init__(self, p):
            self.pos, self.vel, self.steps = np.asarray(p, float), vel, 5

    pts = [rear[k - 1] + [du, dv] for du in np.arange(-20, 160, 12) for dv in (-60, -45, -30, -15, 0)]

    def lk(a, b):
        return _lk_predict(a, b, [Run(p) for p in pts], conf)

    ref = lk(plain.frames[k - 1], plain.frames[k])
    raw = lk(v.frames[k - 1], v.frames[k])
    fixed = lk(match_exposure(v.frames[k - 1], v.frames[k], conf), v.frames[k])
    ok = np.isfinite(ref[:, 0])
    n_raw, n_fixed = (int((ok & np.isfinite(x[:, 0])).sum()) for x in (raw, fixed))
    both = ok & np.isfinite(fixed[:, 0])
    dev_px = np.median(np.hypot(*(fixed[both] - ref[both]).T))
    print(f"LK across the step: valid raw {n_raw}, exposure matched {n_fixed} of {ok.sum()} (without the step); "
          f"matched: median {dev_px:.3f} px from the result without the step")
    assert ok.sum() >= 25 and n_raw <= 0.3 * ok.sum() and n_fixed >= 0.8 * ok.sum() and dev_px < 0.2
    for clip in ("cctv", "staged"):
        s = open_video(ROOT / "samples" / clip / "video.mp4")
        assert all(match_exposure(s.frames[j - 1], s.frames[j], conf) is s.frames[j - 1] for j in range(1, len(s), 3))
    t = json.loads((d / "case.json").read_text())["track"][0]
    conf["progress"] = False
    s, kind = track_points(v.frames, [{"name": "h", "frame": t["frame"], "px": t["px"], "body": "vehicle",
                                       "radius": 12}], conf)["h"]
    f = np.array([x.frame for x in s])
    e = np.hypot(*(np.array([[x.u, x.v] for x in s]) - px[f]).T)
    assert {9, 10, 11} <= set(f) and set(s.lost.values()) <= {"outside_image", "occluded"}
    assert np.sqrt(np.mean(e**2)) < 0.3


def test_frames_in_memory_fields():
    """A view of fields over frames in memory (Video.from_frames): fields in time order (bottom first:
    the odd rows are field 0), on the clock of fields; a fork is a view of fields too."""
    frames = [np.full((6, 4), 10 * k, np.uint8) for k in range(3)]
    for im in frames:
        im[1::2] += 5  # the odd rows: the other field
    v = Video.from_frames(frames, fps=25.0).fields("bottom")
    assert len(v) == 6 and v.size == (4, 6) and v.frame_video.fps == 25.0
    assert np.all(v.frames[0][1::2] == 5) and np.all(v.frames[1][0::2] == 0) and np.all(v.frames[3][0::2] == 10)
    assert v.index_of_frame(2) == 4 and np.isclose(v.times_s[5], 0.1)
    assert len(v.fork()) == 6
