"""The tracker on real footage against hand picks (tests/data/real/, scored by bench/track_real.py):
the picks files validate, static points on the Dublin CCTV (a road marking, two tram-rail points) are
kept in >= 98 % of the frames where they are visible, and the vtest pedestrian's head is lost behind the
lamp-post sign and re-acquired on the same head after it (0.5 s later), never on another pedestrian."""
import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from vidrecon.config import load_defaults
from vidrecon.tracker import LOST_REASONS, track_points
from vidrecon.video import open_video

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("track_real", ROOT / "bench/track_real.py")
bench = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bench)


def _conf():
    conf = load_defaults("track")
    conf["progress"] = False
    return conf


@pytest.mark.parametrize("clip", bench.CLIPS)
def test_picks_load_and_validate(clip):
    d = bench.load_picks(clip)
    clip_path = ROOT / d["clip"]
    assert clip_path.exists()
    import hashlib

    assert hashlib.sha256(clip_path.read_bytes()).hexdigest() == d["clip_sha256"]
    assert "AI agent" in d["picked_by"] and "picker" in d["method"]
    for name, p in d["points"].items():
        vis = p["visibility"]
        # every 5th frame is annotated
        assert set(range(0, d["frames"], 5)) <= {int(f) for f in vis}, name
        noise, n = bench.picking_noise(p)
        if p["body"] != "static":
            assert n >= 4 and 0 < noise < 3.0, (name, noise, n)  # picked twice, independently: not identical


def test_bad_picks_are_refused(tmp_path, monkeypatch):
    """A pick missing in a frame labelled visible, or a pick in an occluded frame: one error naming it."""
    d = json.loads((bench.DATA / "vtest/picks.json").read_text())
    (tmp_path / "vtest").mkdir()
    monkeypatch.setattr(bench, "DATA", tmp_path)
    bad = json.loads(json.dumps(d))
    del bad["points"]["head"]["picks"]["10"]
    (tmp_path / "vtest/picks.json").write_text(json.dumps(bad))
    with pytest.raises(ValueError, match=r"points\.head\.picks: no pick in visible frames \[10\]"):
        bench.load_picks("vtest")
    bad = json.loads(json.dumps(d))
    bad["points"]["head"]["picks"]["25"] = [430.0, 240.0]
    (tmp_path / "vtest/picks.json").write_text(json.dumps(bad))
    with pytest.raises(ValueError, match=r"points\.head\.picks\.25: a pick in a frame not labelled visible"):
        bench.load_picks("vtest")


def test_a_moving_points_row_in_an_occluded_frame_fails_its_done_when():
    """A row in a frame labelled occluded is a position of something else: it fails a vehicle point's and a head's
    Done-when like an identity error; a static point (its row is its fixed pick) is not failed by it."""
    vis = {"0": "visible", "5": "visible", "10": "occluded", "15": "visible"}
    a = {f: [10.0 + int(f), 20.0] for f in ("0", "5", "15")}
    rows = {int(f): uv for f, uv in a.items()}
    for body in ("vehicle", "pedestrian_head"):
        p = {"body": body, "visibility": vis, "picks": a, "repeat_picks": a}
        assert bench.done_when(p, bench.score_point(p, rows, 25.0))[0]
        sc = bench.score_point(p, {**rows, 10: (20.0, 20.0)}, 25.0)
        assert sc["hidden_rows"] == [10] and not sc["identity_errors"] and not bench.done_when(p, sc)[0]
    st = {"body": "static", "visibility": vis, "picks": {"0": [10.0, 20.0]}, "repeat_picks": {"5": [10.2, 20.0]}}
    assert bench.done_when(st, bench.score_point(st, {f: (10.0, 20.0) for f in (0, 5, 10, 15)}, 25.0))[0]


def test_picking_noise_pools_every_pair_of_passes(tmp_path, monkeypatch):
    """A point with passes A, B, C: the picking noise pools every pairwise difference in common frames / sqrt 2,
    the A-B figure is kept beside it, the score stays against pass A, and a bad extra pass is refused."""
    vis = {str(f): "visible" for f in range(4)}
    a = {str(f): [10.0 + f, 20.0] for f in range(4)}
    b = {f: [u + 0.3, v + 0.4] for f, (u, v) in a.items()}  # |A-B| = 0.5 in frames 0-3
    c = {f: [u, v + 1.0] for f, (u, v) in a.items() if f != "3"}  # |A-C| = 1, |B-C| = |(0.3, -0.6)|; frames 0-2
    p = {"body": "vehicle", "visibility": vis, "picks": a, "repeat_picks": b,
         "extra_passes": {"C": {"picked_by": "test", "method": "shifted by 1 px", "picks": c}}}
    want = np.sqrt((4 * 0.25 + 3 * 1.0 + 3 * (0.3 ** 2 + 0.6 ** 2)) / 10 / 2)
    noise, n = bench.picking_noise(p)
    assert n == 10 and noise == pytest.approx(want)
    assert bench.picking_noise(p, ("A", "B")) == (pytest.approx(np.sqrt(0.25 / 2)), 4)
    two = {k: v for k, v in p.items() if k != "extra_passes"}
    assert bench.picking_noise(two) == bench.picking_noise(p, ("A", "B"))
    pairs = bench.pair_noise(p)
    assert list(pairs) == ["A-B", "A-C", "B-C"] and pairs["A-C"] == (pytest.approx(np.sqrt(0.5)), 3)
    sc = bench.score_point(p, {int(f): uv for f, uv in a.items()}, 25.0)
    assert sc["rms_px"] == 0.0 and sc["picking_noise_px"] == pytest.approx(want)
    assert sc["picking_noise_ab_px"] == pytest.approx(np.sqrt(0.125)) and sc["passes"] == ["A", "B", "C"]
    # the real bikes hub has passes by two methods; its pooled figure lies within its pairs' range
    hub = bench.load_picks("bikes")["points"]["car_hub"]
    figs = [v for v, _ in bench.pair_noise(hub).values()]
    assert len(figs) >= 3 and min(figs) <= bench.picking_noise(hub)[0] <= max(figs)
    # an extra pass with a pick in a frame not labelled visible, or without its method, is refused
    d = json.loads((bench.DATA / "vtest/picks.json").read_text())
    (tmp_path / "vtest").mkdir()
    monkeypatch.setattr(bench, "DATA", tmp_path)
    head = d["points"]["head"]
    f_occ = next(f for f, lab in head["visibility"].items() if lab != "visible")
    head["extra_passes"] = {"C": {"picked_by": "test", "method": "m", "picks": {f_occ: [430.0, 240.0]}}}
    (tmp_path / "vtest/picks.json").write_text(json.dumps(d))
    with pytest.raises(ValueError, match=rf"points\.head\.extra_passes\.C\.picks\.{f_occ}: a pick in a frame not"):
        bench.load_picks("vtest")
    head["extra_passes"] = {"C": {"picked_by": "test", "picks": {}}}
    (tmp_path / "vtest/picks.json").write_text(json.dumps(d))
    with pytest.raises(ValueError, match=r"points\.head\.extra_passes\.C: needs picked_by, method"):
        bench.load_picks("vtest")


def test_static_points_on_dublin_kept():
    """The road marking on the Dublin CCTV (217 frames, H.264, cyclists ride over it) declared static:
    kept in >= 98 % of the annotated frames where it is visible, within 1 px of its pick, and reported
    lost (static_check) while a cyclist covers it (frames 85-100), not 'found' on the cyclist."""
    d = bench.load_picks("dublin")
    p = d["points"]["ground_mark"]
    v = open_video(ROOT / d["clip"])
    f0 = min(int(f) for f in p["picks"])
    (s, kind), = track_points(v.frames, [{"name": "g", "frame": f0, "px": p["picks"][str(f0)], "body": "static",
                                          "radius": p["template_radius_px"]}], _conf()).values()
    rows = {x.frame: (x.u, x.v) for x in s}
    sc = bench.score_point(p, rows, d["fps"])
    print(f"Dublin ground_mark ({kind}): {sc['found']}/{sc['visible']} visible annotated frames, RMS "
          f"{sc['rms_px']:.2f} px, rows {len(s)}/{len(v)}, lost {sorted(set(s.lost.values()))}")
    assert sc["coverage"] >= 0.98 and not sc["identity_errors"] and sc["max_px"] < 1.0
    assert not set(range(85, 101)) & set(rows)  # under the cyclist
    assert {s.lost[f] for f in range(85, 101)} == {"static_check"}
    assert set(s.lost.values()) <= set(LOST_REASONS)
    # visible frames between the annotated ones too: >= 98 % of the frames up to the first cover (0-72)
    assert sum(f in rows for f in range(0, 73)) >= 0.98 * 73


def test_static_rails_on_dublin_kept():
    """Two SafeCross tram-rail points of the Dublin CCTV (tram_tracks.xlsx, picked in frame 19) declared
    static. Visibility read by eye from 4x crops of every 5th frame (helper h27t, 2026-12-22):
    - rail1_5 (136, 197), by the rail: an edge-like template (along the rail NCC is flat, so noise put its
      peak anywhere along it: 25 of 217 frames kept before). Visible in 20-80 and 115-215; a pedestrian
      stands on it in 0-10, a cyclist and its shadow pass in 85-110 (not scored);
    - rail2_17 (191, 158): the car queued in the tram lane covers it in the pick's frame 19 and in 0-35,
      cyclists in 40-115; visible from 140 (8 of 217 frames kept before: the car's template was verified).
    Each is kept in >= 98 % of its visible annotated frames, within 1.5 px of the pick, not on what covers
    it (no row while a pedestrian or the car is on it), and rail2_17 warns that its pick's frame differs."""
    from vidrecon.calibrate.tacal import read_points

    pts = {p["name"]: p for p in read_points(ROOT / "tests/data/safecross-dublin/tram_tracks.xlsx")}
    v = open_video(ROOT / "tests/data/safecross-dublin/example.mp4")
    res = track_points(v.frames, [{"name": n, "frame": 19, "px": pts[n]["px"], "body": "static", "target": "texture",
                                   "radius": 8} for n in ("rail1_5", "rail2_17")], _conf())
    visible = {"rail1_5": list(range(20, 81, 5)) + list(range(115, 216, 5)), "rail2_17": list(range(140, 216, 5))}
    covered = {"rail1_5": [0, 5, 10], "rail2_17": list(range(0, 36, 5))}
    for name, (s, kind) in res.items():
        rows = {x.frame: np.array([x.u, x.v]) for x in s}
        kept = sum(f in rows for f in visible[name])
        print(f"Dublin {name} ({kind}): kept in {kept}/{len(visible[name])} visible annotated frames, rows "
              f"{len(s)}/{len(v)}, lost {sorted(set(s.lost.values()))}")
        assert kept >= 0.98 * len(visible[name]), name
        assert not set(covered[name]) & set(rows), name
        assert {s.lost[f] for f in covered[name]} == {"static_check"}
        assert max(np.hypot(*(q - pts[name]["px"])) for q in rows.values()) < 1.5
    notes = res["rail2_17"][0].notes
    assert len(notes) == 1 and "pick's frame 19 shows something else" in notes[0]
    assert not res["rail1_5"][0].notes


def test_static_points_same_in_worker_processes(monkeypatch):
    """Static points are verified after tracking from the images kept around them; with the repeats in
    worker processes (track.workers) their rows, spreads, reasons and notes are the same as in one process."""
    from vidrecon import tracker
    from vidrecon.calibrate.tacal import read_points

    monkeypatch.setattr(tracker, "PARALLEL_MIN_FRAMES", 0)  # the clip is shorter than those that use workers
    pts = {p["name"]: p for p in read_points(ROOT / "tests/data/safecross-dublin/tram_tracks.xlsx")}
    v = open_video(ROOT / "tests/data/safecross-dublin/example.mp4")
    out = {}
    for workers in (1, 2):
        conf = {**_conf(), "workers": workers}
        res = track_points(v.frames, [{"name": "rail2_17", "frame": 19, "px": pts["rail2_17"]["px"], "body": "static",
                                       "target": "texture", "radius": 8}], conf)
        out[workers] = {n: ([(x.frame, x.u, x.v, x.u_std, x.n_runs) for x in s], dict(s.lost), list(s.notes))
                        for n, (s, _) in res.items()}
    assert out[1] == out[2] and len(out[1]["rail2_17"][0]) > 80


def test_dublin_cyclist_head_followed_through_scale_change():
    """Dublin (30 fps): the cyclist's head, picked in frame 60 (template radius 5), grows to about twice its
    size as she rides towards the camera (frames 15-30, entering at the image's lower edge) and passes a dark
    pole and a dark-coated pedestrian (115-130). The head's LoG scale follows it (head_sigma_step): it is
    followed in >= 80 % of its visible annotated frames (19 of 24 with the pick's scale throughout; lost as
    `occluded` in 15-19 and 115-135), every row there within 5 px of the picks (0 identity errors)."""
    d = bench.load_picks("dublin")
    p = d["points"]["cyclist_head"]
    v = open_video(ROOT / d["clip"])
    (s, kind), = track_points(v.frames, [{"name": "h", "frame": 60, "px": p["picks"]["60"], "body": "pedestrian_head",
                                          "radius": p["template_radius_px"]}], _conf()).values()
    rows = {x.frame: (x.u, x.v) for x in s}
    sc = bench.score_point(p, rows, d["fps"])
    print(f"Dublin cyclist_head ({kind}): {sc['found']}/{sc['visible']}, RMS {sc['rms_px']:.2f} px (picking noise "
          f"{sc['picking_noise_px']:.2f}), max {sc['max_px']:.2f}, id errors {sc['identity_errors']}")
    assert kind == "head"
    assert sc["coverage"] >= 0.8 and not sc["identity_errors"]
    assert {15, 115, 120} <= set(rows)  # the large head at the lower edge, and beside the pole
    assert set(s.lost.values()) <= set(LOST_REASONS)


def test_vtest_head_reacquired_after_the_sign():
    """vtest (10 fps): the walking pedestrian's head (body pedestrian_head: the head model) is followed
    while in view (frames 0-21, within 3 px of the picks), goes behind the lamp-post sign (22-27) and is
    re-acquired on the same head at frames 28-29 (within 3 px of the picks), with 0 identity errors:
    no row on the background or on the other pedestrians standing left of the sign."""
    d = bench.load_picks("vtest")
    p = d["points"]["head"]
    v = open_video(ROOT / d["clip"])
    (s, kind), = track_points(v.frames, [{"name": "h", "frame": 0, "px": p["picks"]["0"],
                                          "body": "pedestrian_head"}], _conf()).values()
    rows = {x.frame: np.array([x.u, x.v]) for x in s}
    sc = bench.score_point(p, {f: tuple(r) for f, r in rows.items()}, d["fps"])
    print(f"vtest head ({kind}): {sc['found']}/{sc['visible']}, RMS {sc['rms_px']:.2f} px, "
          f"re-acquired {[x['reacquired'] for x in sc['stretches']]}, rows at {sorted(rows)}")
    assert kind == "head"
    assert set(range(0, 22)) <= set(rows)
    for f in ("0", "5", "10", "15", "20", "28", "29"):
        assert np.hypot(*(rows[int(f)] - p["picks"][f])) < 3.0, f
    assert not sc["identity_errors"] and all(x["reacquired"] for x in sc["stretches"])
    # behind the sign: at most one row, and on the same pedestrian (her shoulders under the sign's edge)
    hidden = [f for f in range(22, 27) if f in rows]
    assert len(hidden) <= 1 and all(abs(rows[f][0] - 425) < 15 and abs(rows[f][1] - 240) < 12 for f in hidden)
    # never jumps to another pedestrian: every row after the sign stays on her path (left of the sign,
    # at head height), and every frame without a row says why
    after = np.array([rows[f] for f in rows if f > 21])
    assert (after[:, 0] < 449).all() and (np.abs(after[:, 1] - 238) < 12).all()
    assert set(s.lost) == set(range(60)) - set(rows) and set(s.lost.values()) <= set(LOST_REASONS)


def test_static_point_lost_often_warns_what_to_try():
    """A static point covered in a fifth of the clip: a warning naming the reasons and the settings."""
    from vidrecon.tracker import Track, short_track_warning

    conf = _conf()
    s = Track()
    s.lost = {f: "static_check" for f in range(40)}
    s.extend([None] * 160)
    w = short_track_warning("mark", "static", s, 200, conf)
    assert "mark (static) has rows in only 160 of 200 frames (lost: 40 static_check)" in w
    assert "static_min_ncc" in w
    s2 = Track([None] * 197)
    s2.lost = {f: "static_check" for f in range(3)}
    assert short_track_warning("mark", "static", s2, 200, conf) is None


def test_bikes_wheel_hub_followed_while_visible():
    """bikes (25 fps, hand-held, H.264): the rear hub of the dark car that crosses behind the street fence,
    its alloy rim seen obliquely (an ellipse ~9 x 31 px with spokes), moving ~6 px/frame. Picked in frame 18
    (where the whole rim is clear), on frames 10-30 of the clip: followed in every visible annotated frame
    (16-22), every row there within 2.5 px of the picks (0 identity errors) and RMS <= 1.5 px. Against the A-B
    picking noise (0.24 px) it misses the Done-when figure (RMS ~1.0 px, most of it at frame 16, where a fence
    bar cuts the rim's lower edge in the crops the picks were read from); against the noise pooled with the blind
    pass C (1.06 px, another reading of the hub) it meets it; see bench/track_real.py."""
    d = bench.load_picks("bikes")
    p = d["points"]["car_hub"]
    v = open_video(ROOT / d["clip"])
    f_lo, f_hi = 10, 31
    frames = [v.frames[f] for f in range(f_lo, f_hi)]
    f0 = int(p["start_frame"])
    (s, kind), = track_points(frames, [{"name": "hub", "frame": f0 - f_lo, "px": p["picks"][str(f0)],
                                        "body": p["body"], "radius": p["template_radius_px"]}], _conf()).values()
    rows = {x.frame + f_lo: (x.u, x.v) for x in s}
    part = {**p, "visibility": {f: lab for f, lab in p["visibility"].items() if f_lo <= int(f) < f_hi}}
    sc = bench.score_point(part, rows, d["fps"])
    print(f"bikes car_hub ({kind}): {sc['found']}/{sc['visible']}, RMS {sc['rms_px']:.2f} px (picking noise "
          f"{sc['picking_noise_px']:.2f}), max {sc['max_px']:.2f}, id errors {sc['identity_errors']}, rows at "
          f"{sorted(rows)}")
    assert sc["visible"] == 7 and sc["coverage"] >= 0.9 and not sc["identity_errors"]
    assert sc["max_px"] < 2.5 and sc["rms_px"] <= 1.5
    assert set(s.lost.values()) <= set(LOST_REASONS)


def test_dublin_car_corner_reacquired_on_its_own_pixels():
    """Dublin (30 fps): the corner of the red car's boot lid (body vehicle, texture) is tracked from frame 0; the
    car drives away and stops (from ~120), a cyclist hides the corner in 160-165, and people pass behind it
    after. Its template is half background, which changes. The pixels that moved with the corner while the
    car drove (vehicle_mask) are its own: with them it is re-acquired after the cyclist (at least 4 of the 5
    annotated frames 195-215 within 1.5 px of the picks) and held in >= 80 % of its visible annotated frames
    (36 of 42 here); without them it is never re-acquired (31 of 42, all before frame 160). 0 identity
    errors either way.
    The same car's mark (body vehicle too) is tracked beside it and followed throughout. Where the corner's own
    pixels no longer match (a cyclist, then a pedestrian at the corner, 155-193), its position is derived from the
    mark's image motion (a translation from one point; Track.derived, not rows), with a stated 1-sigma: every
    visible annotated frame then has a row or a derived position, the derived ones within 1.5 px of the picks (0
    identity errors); the mark gets none (it has rows in every frame). With rigid_fill off there is none.
    Where the mark puts it, the corner's own pixels are then measured (rigid_measure: its masked NCC peak inside
    3 x the derived 1-sigma): rows in >= 90 % of the visible annotated frames (40 of 42 here; 36 without), within
    the picking noise + 0.3 px RMS, none in the frames the cyclist hides it (160, 165), no frame with both a row
    and a derived position."""
    d = bench.load_picks("dublin")
    p = d["points"]["car_corner"]
    v = open_video(ROOT / d["clip"])
    pts = [{"name": n, "frame": 0, "px": d["points"][n]["picks"]["0"], "body": "vehicle",
            "radius": d["points"][n]["template_radius_px"]} for n in ("car_corner", "car_mark")]
    out = {}
    for mask in (True, False):
        conf = {**_conf(), "vehicle_mask": mask, "rigid_fill": mask}
        res = track_points(v.frames, pts, conf)
        (s, kind), (m, _) = res["car_corner"], res["car_mark"]
        rows = {x.frame: (x.u, x.v) for x in s}
        der = {x.frame: (x.u, x.v, x.u_std, x.v_std) for x in s.derived}
        sc = bench.score_point(p, rows, d["fps"], der)
        late = [f for f in range(195, 216, 5) if f in rows
                and np.hypot(*(np.subtract(rows[f], p["picks"][str(f)]))) <= 1.5]
        print(f"Dublin car_corner ({kind}, vehicle_mask {mask}): {sc['found']}/{sc['visible']}, RMS "
              f"{sc['rms_px']:.2f} px, id errors {sc['identity_errors']}, after the cyclist {late}; derived in "
              f"{len(der)} frames" + (f" ({min(der)}-{max(der)}), + derived {sc['found_all']}/{sc['visible']}, RMS "
                                      f"{sc['derived_rms_px']:.2f} px, max {sc['derived_max_px']:.2f} px against the "
                                      f"picks, stated sigma {sc['derived_sigma_px']:.2f} px" if der else ""))
        assert kind == "texture" and not sc["identity_errors"] and set(s.lost.values()) <= set(LOST_REASONS)
        assert not m.derived and len(m) == len(v)
        out[mask] = sc, late, s
    assert out[True][0]["coverage"] >= 0.8 and len(out[True][1]) >= 4
    assert out[False][1] == [] and out[False][0]["coverage"] < out[True][0]["coverage"]
    sc, _, s = out[True]
    assert not out[False][2].derived and s.derived and {x.frame for x in s.derived} <= set(s.lost)
    assert {(x.from_points, x.model) for x in s.derived} == {(("car_mark",), "translation")}
    assert {x.lost for x in s.derived} <= {"occluded", "runs_disagree"}
    assert sc["coverage_all"] >= 0.9 and not sc["derived_identity_errors"] and sc["derived_max_px"] <= 1.5
    assert all(0 < x.u_std <= 1.0 and 0 < x.v_std <= 1.0 for x in s.derived)
    assert not {x.frame for x in s.derived} & {x.frame for x in s} and any("rigid_measure" in n for n in s.notes)
    assert sc["coverage"] >= 0.9 and not sc["hidden_rows"] and sc["rms_px"] <= sc["picking_noise_px"] + 0.3
