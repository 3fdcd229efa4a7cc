"""The tracker against rendered ground truth: sub-pixel accuracy on static, vehicle and rotating
head markers under sigma = 2 noise kept by the encoder (x264 tune=grain), occlusion by a post in
front of the vehicle (lost, then re-acquired), repeated runs with their spread, tracks.csv."""
import json

import numpy as np
import pytest

from tests.conftest import edit_case
from vidrecon.config import stage_config
from vidrecon.subpixel import point_symmetry
from vidrecon.track import HEADER, load_tracks, track_points
from vidrecon.video import open_video

FRAMES = 32
FPS = 100.0  # a slow high-speed camera: 11 px/frame vehicle motion, the head turns 75 deg in 25 frames
OCCLUDER = (2.25, -5.0, 0.5, 1.4)  # a person-sized post 4 m from the camera, in front of the vehicle (y = -0.85)


@pytest.fixture(scope="session")
def clip(tmp_path_factory):
    """32 frames at 100 fps, head rotating from frame 2 on, the occluding post, floor and pole
    targets tracked as static points (s_a1, ..., s_pole4)."""
    from samples.generate import StagedSpec, render_staged

    out = tmp_path_factory.mktemp("track_clip")
    spec = StagedSpec(frames=FRAMES, fps=FPS, impact_frame=2, tune="grain", occluder=OCCLUDER, track_static=True)
    render_staged(spec, out, progress=False)
    case = json.loads((out / "case.json").read_text())
    truth = json.loads((out / "truth.json").read_text())
    video = open_video(out / "video.mp4", case["fps"])
    return {"dir": out, "spec": spec, "case": case, "truth": truth, "frames": video.frames}


def _points(case):
    return [{"name": t["name"], "frame": t["frame"], "px": t["px"],
             "target": t.get("target", "auto")} for t in case["track"]]


@pytest.fixture(scope="session")
def tracked(clip):
    """Default configuration (3 repeated runs, averaged)."""
    conf = stage_config("track", {})
    return track_points(clip["frames"], _points(clip["case"]), conf)


def _errors(clip, res, name):
    s, _ = res[name]
    px = np.array(clip["truth"]["points"][name]["px"])
    fr = np.array([x.frame for x in s], int)
    uv = np.array([[x.u, x.v] for x in s]).reshape(-1, 2)
    return fr, np.hypot(*(uv - px[fr]).T)


def _group_rms(clip, res, body):
    names = [t["name"] for t in clip["case"]["track"] if t["body"] == body]
    errs = []
    for n in names:
        fr, e = _errors(clip, res, n)
        vis = np.array(clip["truth"]["points"][n]["visible"])
        errs.append(e[vis[fr]])
    e = np.concatenate(errs)
    return float(np.sqrt(np.mean(e**2))), names


def test_noise_survives_encoding(clip):
    """The accuracy claims hold for noisy video: tune=grain keeps most of the sigma = 2 noise."""
    f = np.array(clip["frames"][:20], float)
    assert f[:, 50:100, 900:1000].std(0).mean() > 1.2  # flat sky: temporal std of the sensor noise


def test_static_markers(clip, tracked):
    rms, names = _group_rms(clip, tracked, "static")
    print(f"static markers ({', '.join(names)}): {rms:.4f} px RMS")
    assert len(names) >= 10 and rms <= 0.05


def test_vehicle_markers(clip, tracked):
    rms, names = _group_rms(clip, tracked, "vehicle")
    print(f"vehicle markers: {rms:.4f} px RMS")
    assert set(names) == {"P0", "P1", "P2", "Q1", "Q2"} and rms <= 0.1


def test_head_marker_through_rotation(clip, tracked):
    ang = np.degrees(clip["truth"]["points"]["head"]["angle_rad"])
    fr, e = _errors(clip, tracked, "head")
    print(f"head: {np.sqrt(np.mean(e**2)):.4f} px RMS, max {e.max():.3f} px, rotation {ang[fr].max():.0f} deg")
    vis = np.array(clip["truth"]["points"]["head"]["visible"])
    assert ang[fr].max() > 70  # the marker did rotate, and was followed through it
    assert vis[fr].all() and len(fr) >= vis.sum() - 1  # the post hides it for a few frames: back within a frame
    assert np.sqrt(np.mean(e**2)) <= 0.3 and e.max() < 0.5


def test_no_invented_positions(clip, tracked):
    """Every row of every point, including those hidden by the vehicle, lies on its target."""
    for t in clip["case"]["track"]:
        fr, e = _errors(clip, tracked, t["name"])
        assert len(fr) and e.max() < 0.25, (t["name"], float(e.max()))


def _fully_hidden(clip, name):
    """Frames where the occluder covers the whole target disc (truth visibility only says 'touched')."""
    from samples.generate import MARKER_R, occluder_layer, staged_camera
    from samples.render import covered

    spec = clip["spec"]
    cam, occ = staged_camera(spec), occluder_layer(spec)
    ring = np.array([[np.cos(a), np.sin(a)] for a in np.linspace(0, 2 * np.pi, 16, endpoint=False)])
    out = []
    for k, (w, p) in enumerate(zip(clip["truth"]["points"][name]["world"], clip["truth"]["points"][name]["px"])):
        r = MARKER_R * spec.f_px / cam.depth(np.array([w]))[0]
        out.append(bool(covered(cam, [occ], np.vstack([[p], np.array(p) + r * ring])).all()))
    return np.array(out)


def test_occluded_marker_lost_then_reacquired(clip, tracked):
    vis = np.array(clip["truth"]["points"]["P0"]["visible"])
    hidden = _fully_hidden(clip, "P0")
    assert hidden.sum() >= 10  # the post hides P0 completely for 10 frames or more
    fr, e = _errors(clip, tracked, "P0")
    have = np.zeros(FRAMES, bool)
    have[fr] = True
    assert not have[hidden].any()  # reported lost while hidden: no rows
    back = int(np.flatnonzero(~vis)[-1]) + 1  # first frame the post no longer touches it
    assert have[back + 2 :].all()  # re-acquired within 2 frames and kept to the end
    assert have[: int(np.flatnonzero(~vis)[0])].all()
    print(f"P0 hidden in {hidden.sum()} frames, no row in {(~have).sum()} frames, re-acquired "
          f"{int(np.flatnonzero(have[back:])[0])} frames after the post cleared it; max error {e.max():.3f} px")


def test_repeated_runs_spread(clip, tracked):
    """3 runs from perturbed picks: most frames averaged over all 3, with a small finite spread;
    a single run reports no spread."""
    s, _ = tracked["P1"]
    n = np.array([x.n_runs for x in s])
    sd = np.array([[x.u_std, x.v_std] for x in s])
    assert (n == 3).mean() > 0.9 and n.min() >= 2
    assert np.all(np.isfinite(sd)) and 0 < np.median(sd) < 0.05
    one = track_points(clip["frames"], [p for p in _points(clip["case"]) if p["name"] == "P1"],
                       stage_config("track", {}), repeats=1)
    assert all(x.n_runs == 1 and np.isnan(x.u_std) for x in one["P1"][0])


def test_pick_error_is_absorbed(clip):
    """A pick 1.5 px off a quadrant target still ends on its centre (multi-start saddle location)."""
    conf = stage_config("track", {})
    true0 = np.array(clip["truth"]["points"]["Q1"]["px"][0])
    for off in ([1.5, 0.0], [-1.0, 1.0]):
        res = track_points(clip["frames"][:10], [{"name": "Q1", "frame": 0, "px": (true0 + off).tolist()}], conf,
                           repeats=1)
        s, kind = res["Q1"]
        assert kind == "quadrant" and np.hypot(s[0].u - true0[0], s[0].v - true0[1]) < 0.1


def test_velocity_predictor_also_tracks(clip):
    conf = stage_config("track", {}, {"track": {"predictor": "velocity"}})
    res = track_points(clip["frames"], [p for p in _points(clip["case"]) if p["name"] in ("P2", "Q2")], conf, repeats=1)
    for n in ("P2", "Q2"):
        fr, e = _errors(clip, res, n)
        assert len(fr) == FRAMES and np.sqrt(np.mean(e**2)) < 0.1


def test_symmetry_check_catches_occlusion_before_it_biases():
    """An occluder's edge sweeping towards a quadrant centre: while the point-symmetry check
    still accepts the frame, the saddle has moved < 0.05 px; once the edge is within 1.5 px the
    frame is rejected. Any rotation of the target."""
    import cv2

    from vidrecon.subpixel import saddle_refine

    conf = stage_config("track", {})
    c0 = np.array([20.25, 19.875])  # on the 1/8 px sub-sample grid: exact anti-aliasing
    g = (np.arange(41 * 8) + 0.5) / 8 - 0.5
    X, Y = np.meshgrid(g, g)
    for ang in (0.0, 0.3, 0.6, 1.2):
        c, s = np.cos(ang), np.sin(ang)
        fine = np.where(((X - c0[0]) * c + (Y - c0[1]) * s) * (-(X - c0[0]) * s + (Y - c0[1]) * c) > 0, 230,
                        20).astype(np.float32)
        base = None
        for edge in np.arange(8.0, 0.4, -0.5):
            f2 = fine.copy()
            f2[X > c0[0] + edge] = 60.0
            img = cv2.resize(f2, (41, 41), interpolation=cv2.INTER_AREA)
            q, _ = saddle_refine(cv2.GaussianBlur(img, (0, 0), conf["saddle_sigma_px"]), c0,
                                 radius=conf["saddle_radius_px"])
            sym = point_symmetry(img, c0 if q is None else q, conf["symmetry_radius_px"])
            if base is None:
                base = q
                assert sym > 0.95  # rotation invariant: an X-corner is point symmetric about its centre
            if sym >= conf["min_symmetry"]:
                assert q is not None and np.hypot(*(q - base)) < 0.05, (ang, edge)
            if edge <= 1.5:
                assert sym < conf["min_symmetry"], (ang, edge, sym)


def test_tracks_csv_columns(clip, tmp_path):
    """Stage output: the first columns unchanged, spread columns appended, lost frames absent."""
    import shutil

    from vidrecon.calibrate import main as calibrate
    from vidrecon.track import main as track

    for f in ("case.json", "video.mp4"):
        shutil.copy(clip["dir"] / f, tmp_path / f)
    def keep(d):
        d["track"] = [t for t in d["track"] if t["name"] in ("P0", "s_g2")]
        del d["vehicle"]

    case = edit_case(tmp_path / "case.json", keep)
    out = tmp_path / "out"
    calibrate(None, case, out)
    conf = stage_config("track", {}, {"track": {"progress": False}})
    path = track(conf, case, out)
    lines = [ln for ln in path.read_text().splitlines() if not ln.startswith("#")]
    assert lines[0] == ",".join(HEADER) and lines[0].startswith("name,frame,t,u,v,x,y,z,quality,u_std,v_std,n_runs")
    tr = load_tracks(out)
    hidden = _fully_hidden(clip, "P0")
    assert not np.isin(np.flatnonzero(hidden), tr["P0"]["frame"]).any()
    assert len(tr["s_g2"]["frame"]) == FRAMES and tr["s_g2"]["n_runs"].max() == 3
    assert np.all((tr["P0"]["quality"] > 0.5) & (tr["P0"]["quality"] <= 1))


def test_real_cctv_footage():
    """Real footage (OpenCV's vtest.avi, 10 fps): a static lamp-post top stays put; a walking
    pedestrian's head is followed until it passes behind the lamp post and is not 're-acquired'
    on the background afterwards (it was once, 110 px below, at NCC 0.75); real features are
    not mistaken for quadrant targets."""
    from pathlib import Path

    from vidrecon.config import load_defaults
    from vidrecon.track import track_point
    from vidrecon.video import open_video

    v = open_video(Path(__file__).parent / "data/vtest/vtest_first60.mp4")
    conf = load_defaults("track")
    conf["progress"] = False
    lamp, kind = track_point(v.frames, 0, (430, 30), conf)
    uv = np.array([[s.u, s.v] for s in lamp])
    assert len(lamp) == 60 and kind == "texture" and np.ptp(uv, axis=0).max() < 0.5
    head, kind = track_point(v.frames, 0, (657, 246), conf)
    assert kind == "texture"
    frames = [s.frame for s in head]
    uv = np.array([[s.u, s.v] for s in head])
    assert set(range(0, 21)) <= set(frames)  # followed while in view
    assert np.all(np.diff(uv[:, 0]) < 0)  # walking left all the time: no jump back onto the background
    assert np.abs(uv[:, 1] - 246).max() < 15
