"""The tracker against rendered ground truth: sub-pixel accuracy on static, vehicle and rotating
head markers under sigma = 2 noise kept by the encoder (x264 tune=grain), occlusion by a post in
front of the vehicle (lost, then re-acquired), repeated runs with their spread, tracks.csv."""
import json

import numpy as np
import pytest

from tests.conftest import edit_case
from vidrecon.config import stage_config
from vidrecon.subpixel import point_symmetry, radial_center
from vidrecon.rundir import RunDir
from vidrecon.rundir import DERIVED_COLUMNS
from vidrecon.track import HEADER, tracking_summary
from vidrecon.tracker import track_points
from vidrecon.video import open_video

FRAMES = 32
FPS = 100.0  # a slow high-speed camera: 11 px/frame vehicle motion, the head turns 75 deg in 25 frames
OCCLUDER = (2.25, -5.0, 0.5, 1.4)  # a person-sized post 4 m from the camera, in front of the vehicle (y = -0.85)


def lookalike_on_post(spec, name="P0", diameters=1.5):
    """(z_m, r_m) of a quadrant target on the occluder post that looks like the vehicle marker
    `name` (same pattern, same size in the image) and lies `diameters` target diameters above its
    path where the path crosses the post's centre in the image."""
    from samples.generate import MARKER_R, MARKERS, staged_camera, vehicle_local_to_world

    cam = staged_camera(spec)
    x, y = spec.occluder[0], spec.occluder[1]
    t = np.arange(spec.frames) / spec.fps
    W = np.array([vehicle_local_to_world(spec, tt, MARKERS[name]) for tt in t])
    uv = cam.project(W)
    u_post = cam.project(np.array([[x, y, 0.7]]))[0, 0]
    v_path = float(np.interp(u_post, uv[:, 0], uv[:, 1]))
    d_marker = float(np.median(cam.depth(W)))
    r_img = MARKER_R * spec.f_px / d_marker
    zs = np.linspace(0.0, spec.occluder[3], 2001)
    vz = cam.project(np.column_stack([np.full_like(zs, x), np.full_like(zs, y), zs]))[:, 1]
    z = float(np.interp(v_path - 2 * r_img * diameters, vz[::-1], zs[::-1]))  # above the path (smaller v)
    d_post = float(cam.depth(np.array([[x, y, z]]))[0])
    return z, MARKER_R * d_post / d_marker


@pytest.fixture(scope="session")
def clip(tmp_path_factory):
    """32 frames at 100 fps, head rotating from frame 2 on, the occluding post carrying a static
    look-alike of P1's target 1.5 diameters off P1's path (P1 passes behind the post), floor and pole
    targets tracked as static points (s_a1, ..., s_pole4)."""
    from samples.generate import StagedSpec, render_staged

    out = tmp_path_factory.mktemp("track_clip")
    spec = StagedSpec(frames=FRAMES, fps=FPS, impact_frame=2, tune="grain", occluder=OCCLUDER, track_static=True)
    spec.occluder_target = lookalike_on_post(spec, "P1")
    render_staged(spec, out, progress=False)
    case = json.loads((out / "case.json").read_text())
    truth = json.loads((out / "truth.json").read_text())
    video = open_video(out / "video.mp4", case["fps"])
    return {"dir": out, "spec": spec, "case": case, "truth": truth, "frames": video.frames}


def _points(case):
    return [
        {"name": t["name"], "frame": t["frame"], "px": t["px"], "target": t.get("target", "auto"), "body": t["body"]}
        for t in case["track"]
    ]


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


def test_hidden_marker_derived_from_its_body(clip, tracked):
    """While the post hides P0, the vehicle's other markers (P1, P2, Q1, Q2) are found: P0's position is derived
    from their image motion (affine, Track.derived), never as a row. The derived positions cover every frame P0 is
    hidden in and lie within 3 of their stated sigmas (and 0.5 px) of the truth; the sigmas are small (<= 0.5 px)."""
    s, _ = tracked["P0"]
    px = np.array(clip["truth"]["points"]["P0"]["px"])
    hidden = np.flatnonzero(_fully_hidden(clip, "P0"))
    der = {x.frame: x for x in s.derived}
    assert set(hidden) <= set(der) and not set(der) & {x.frame for x in s}
    e = np.array([[der[k].u - px[k, 0], der[k].v - px[k, 1]] for k in sorted(der)])
    sd = np.array([[der[k].u_std, der[k].v_std] for k in sorted(der)])
    print(f"P0 derived in {len(der)} frames ({len(hidden)} hidden): error RMS "
          f"{np.sqrt(np.mean(e ** 2)) * 2 ** 0.5:.3f} px, max {np.hypot(*e.T).max():.3f} px; stated sigma "
          f"{sd.min():.3f}-{sd.max():.3f} px")
    assert {x.model for x in s.derived} == {"affine"} and {x.lost for x in s.derived} <= set(s.lost.values())
    assert (np.abs(e) <= 3 * sd).all() and np.hypot(*e.T).max() <= 0.5 and sd.max() <= 0.5
    for name in ("P1", "P2", "Q1", "Q2", "head"):  # the others: no derived position where their row is missing
        assert all(k in tracked[name][0].lost for k in (x.frame for x in tracked[name][0].derived))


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
    """Stage output: the first columns unchanged, spread columns appended, lost frames absent; P0's positions
    derived from P2 (the same vehicle) while hidden are in tracks_derived.csv, not in tracks.csv."""
    import shutil

    from vidrecon.calibrate import main as calibrate
    from vidrecon.track import main as track

    for f in ("case.json", "video.mp4"):
        shutil.copy(clip["dir"] / f, tmp_path / f)
    def keep(d):
        d["track"] = [t for t in d["track"] if t["name"] in ("P0", "P2", "s_g2")]
        del d["vehicle"]

    case = edit_case(tmp_path / "case.json", keep)
    out = tmp_path / "out"
    calibrate(None, case, out)
    conf = stage_config("track", {}, {"track": {"progress": False}})
    path = track(conf, case, out)
    lines = [ln for ln in path.read_text().splitlines() if not ln.startswith("#")]
    assert lines[0] == ",".join(HEADER) and lines[0].startswith("name,frame,t,u,v,x,y,z,quality,u_std,v_std,n_runs")
    tr = RunDir(out).read_tracks()
    hidden = _fully_hidden(clip, "P0")
    assert not np.isin(np.flatnonzero(hidden), tr["P0"]["frame"]).any()
    assert len(tr["s_g2"]["frame"]) == FRAMES and tr["s_g2"]["n_runs"].max() == 3
    assert np.all((tr["P0"]["quality"] > 0.5) & (tr["P0"]["quality"] <= 1))
    rd = RunDir(out)
    head = rd.tracks_derived.read_text().splitlines()[0]
    assert head == ",".join(DERIVED_COLUMNS)
    der = rd.read_tracks_derived()
    lost = rd.read_tracks_lost()
    assert set(der) == {"P0"} and set(np.flatnonzero(hidden)) <= set(der["P0"]) <= set(lost["P0"])
    px = np.array(clip["truth"]["points"]["P0"]["px"])
    for k, r in der["P0"].items():
        assert r["from_points"] == "P2" and r["model"] == "translation" and r["lost_reason"] == lost["P0"][k]
        e = np.abs(np.array([float(r["u"]), float(r["v"])]) - px[k])
        assert (e <= 3 * np.array([float(r["u_std"]), float(r["v_std"])])).all(), (k, e)
    meta = json.loads(rd.tracks_meta.read_text())
    assert meta["derived_positions"]["counts"] == {"P0": len(der["P0"])}
    assert f"{len(der['P0'])} of the lost frames derived" in tracking_summary(out)


def test_real_cctv_footage():
    """Real footage (OpenCV's vtest.avi, 10 fps): a static lamp-post top stays put; a walking
    pedestrian's head is followed until it passes behind the lamp post and is not 're-acquired'
    on the background afterwards (it was once, 110 px below, at NCC 0.75); real features are
    not mistaken for quadrant targets."""
    from pathlib import Path

    from vidrecon.config import load_defaults
    from vidrecon.tracker import track_point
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
    from vidrecon.tracker import LOST_REASONS

    # identity across the lamp post: the head goes behind the sign at frame ~22 and is not taken back on
    # the background or the other pedestrians standing there; every frame without a row says why
    assert set(head.lost) == set(range(60)) - set(frames) and set(head.lost.values()) <= set(LOST_REASONS)
    after = uv[np.array(frames) > 21]
    assert len(after) == 0 or (after[:, 0] < 449).all()


def _on_lookalike(clip, samples, within_px=3.0):
    la = np.array(clip["truth"]["points"]["lookalike"]["px"][0])
    return [x.frame for x in samples if np.hypot(x.u - la[0], x.v - la[1]) < within_px]


def test_lookalike_is_a_real_trap(clip):
    """The static look-alike on the post matches P1's template as well as P1 itself does, and
    P1's predicted path passes within 2 target diameters of it while P1 is hidden."""
    from vidrecon.tracker import _ncc_peak, _patch

    fr, pts = clip["frames"], clip["truth"]["points"]
    p1, la = np.array(pts["P1"]["px"]), np.array(pts["lookalike"]["px"][0])
    vis = np.array(pts["P1"]["visible"])
    hidden = np.flatnonzero(~vis)
    conf = stage_config("track", {})
    tmpl = _patch(fr[hidden[0] - 2], p1[hidden[0] - 2], conf["template_radius_px"])
    _, score = _ncc_peak(fr[hidden[-1]], tmpl, la, 2)
    assert score >= conf["reacquire_ncc"]  # a plain re-acquisition takes it
    d_marker = 2 * 0.05 * clip["spec"].f_px / 8.15
    assert np.min(np.hypot(*(p1[hidden] - la).T)) < 2 * d_marker


def test_lookalike_not_taken(clip, tracked):
    """No row of P1 lies on the static look-alike it passes while hidden; it resumes on its own
    target (every row within 0.25 px of truth) or stays lost; the hidden frames say why."""
    s, _ = tracked["P1"]
    assert not _on_lookalike(clip, s)
    fr, e = _errors(clip, tracked, "P1")
    assert e.max() < 0.25
    vis = np.array(clip["truth"]["points"]["P1"]["visible"])
    assert set(np.flatnonzero(_fully_hidden(clip, "P1"))) <= set(s.lost)
    assert "identity_gate" in s.lost.values()
    print(
        f"P1: lost {sorted(s.lost)}: {sorted(set(s.lost.values()))}; "
        f"rows after the post: {[f for f in fr if f > np.flatnonzero(~vis)[-1]]}"
    )


@pytest.mark.parametrize(
    "over",
    [{"lookalike_ncc": 1.01}, {"gate_sigma": 1e9}, {"lookalike_ncc": 1.01, "gate_sigma": 1e9}],
    ids=["gate+stop", "lookalike+stop", "stop-only"],
)
def test_lookalike_each_identity_check(clip, over):
    """With the look-alike check or the motion gate switched off, the remaining checks still keep
    P1 off the look-alike; with both off, the 'stopped dead while the prediction moves' check
    cuts the segment it re-acquired on the look-alike."""
    conf = stage_config("track", {}, {"track": over})
    s, _ = track_points(clip["frames"], [p for p in _points(clip["case"]) if p["name"] == "P1"], conf, repeats=1)["P1"]
    assert not _on_lookalike(clip, s)
    if len(over) == 2:
        assert "stopped_dead" in s.lost.values()


def test_lookalike_declared_static(clip):
    """The look-alike tracked as a static point: both tracks stay on their own targets."""
    conf = stage_config("track", {})
    la = clip["truth"]["points"]["lookalike"]["px"][0]
    pts = [p for p in _points(clip["case"]) if p["name"] == "P1"] + [
        {"name": "la", "frame": 0, "px": la, "body": "static"}
    ]
    res = track_points(clip["frames"], pts, conf, repeats=1)
    assert not _on_lookalike(clip, res["P1"][0])
    assert len(res["la"][0]) == FRAMES and all(np.hypot(x.u - la[0], x.v - la[1]) < 0.3 for x in res["la"][0])


def test_every_lost_frame_has_a_reason(clip, tracked):
    from vidrecon.tracker import LOST_REASONS

    for n, (s, _) in tracked.items():
        have = {x.frame for x in s}
        assert set(s.lost) == set(range(FRAMES)) - have, n
        assert set(s.lost.values()) <= set(LOST_REASONS), n


def test_short_track_still_writes_report_and_mcap(tmp_path, capsys):
    """The bundled CCTV case with a setting that loses the hub within a few frames (a too strict
    drift check): the track stage warns with the reasons and the settings to try, motion cannot
    fit, and run.mcap and overlay.mp4 are still written, showing the reason per lost frame."""
    import shutil

    from mcap.reader import make_reader

    from tests.conftest import ROOT
    from vidrecon.errors import VidreconError
    from vidrecon.pipeline import run, summary
    from vidrecon.tracker import LOST_REASONS

    src = ROOT / "samples/cctv"
    (tmp_path / "video.mp4").symlink_to(src / "video.mp4")
    shutil.copy(src / "case.json", tmp_path / "case.json")
    edit_case(
        tmp_path / "case.json", lambda d: d["track"][0].update(target="texture")
    )  # as a texture feature on real footage
    out = tmp_path / "out"
    with pytest.raises(VidreconError, match="hub_front.*occluded"):
        run(tmp_path / "case.json", out, {"track": {"drift_ref_ncc": 0.998, "progress": False}}, quiet=True)
    err = capsys.readouterr().err
    assert "WARNING track: hub_front has rows in only" in err and "occluded" in err and "drift_ref_ncc" in err
    n_rows = len(RunDir(out).read_tracks().get("hub_front", {"frame": []})["frame"])
    lost = RunDir(out).read_tracks_lost()["hub_front"]
    assert n_rows < 10 and n_rows + len(lost) == 40 and set(lost.values()) <= set(LOST_REASONS)
    assert (out / "overlay.mp4").stat().st_size > 0 and not (out / "motion.json").exists()
    with open(out / "run.mcap", "rb") as fh:
        r = make_reader(fh)
        topics = {c.topic for c in r.get_summary().channels.values()}
        msgs = [json.loads(m.data) for _, c, m in r.iter_messages(topics=["/tracks/hub_front/lost"])]
    assert "/tracks/hub_front/lost" in topics and len(msgs) == len(lost) and msgs[0]["reason"] in LOST_REASONS
    s = summary(out)
    assert "tracked hub_front" in s and "occluded" in s


@pytest.fixture(scope="session", params=["mp4v", "crf28"])
def cctv_hubs(request, tmp_path_factory):
    """Rendered CCTV (car at 50 km/h, 25 fps, sigma 2 noise) coded with mp4v (cv2.VideoWriter) or
    x264 crf 28; both wheel hubs picked mid-track with a human-sized pick error (0.5 px)."""
    from samples.generate import CctvSpec, render_cctv

    codec = request.param
    out = tmp_path_factory.mktemp(f"cctv_{codec}")
    spec = CctvSpec(frames=30, x_rear0=-5.0, seed=3, codec="mp4v" if codec == "mp4v" else None,
                    crf=28 if codec == "crf28" else 20)
    render_cctv(spec, out, progress=False)
    truth = json.loads((out / "truth.json").read_text())
    rng = np.random.default_rng(11)
    pts = []
    for n in ("hub_front", "hub_rear"):
        px = np.array(truth["points"][n]["px"])
        inside = [k for k, p in enumerate(px) if 40 < p[0] < spec.width - 40]
        f0 = inside[len(inside) // 2]
        pts.append(
            {"name": n, "frame": f0, "px": (px[f0] + rng.normal(0, 0.5, 2)).tolist(), "body": "vehicle", "radius": 12}
        )
    return {
        "codec": codec,
        "truth": truth,
        "frames": open_video(out / "video.mp4", 25.0).frames,
        "points": pts,
        "spec": spec,
    }


def _hub_errors(h, res, n):
    s, kind = res[n]
    px = np.array(h["truth"]["points"][n]["px"])
    tyre_px = 0.31 * h["spec"].f_px / 12.0  # the whole wheel in view (~26 px radius at ~12 m)
    in_view = (px[:, 0] > tyre_px) & (px[:, 0] < h["spec"].width - tyre_px)
    f = np.array([x.frame for x in s], int)
    e = np.hypot(*(np.array([[x.u, x.v] for x in s]) - px[f]).T)
    return kind, e[in_view[f]], in_view[f].sum() / in_view.sum()


def test_rendered_cctv_hubs_centre_model(cctv_hubs):
    """Wheel hubs (dark hub disc in a light rim in a dark tyre) are recognised as circle targets and
    tracked at their radial-symmetry centre: <= 0.3 px RMS, >= 90 % of the frames with the wheel in
    view; the texture model (no centre) keeps the pick error."""
    conf = stage_config("track", {})
    auto = track_points(cctv_hubs["frames"], cctv_hubs["points"], conf)
    tex = track_points(cctv_hubs["frames"], [dict(p, target="texture") for p in cctv_hubs["points"]], conf)
    for n in ("hub_front", "hub_rear"):
        kind, e, cover = _hub_errors(cctv_hubs, auto, n)
        _, et, _ = _hub_errors(cctv_hubs, tex, n)
        rms, rms_t = float(np.sqrt(np.mean(e**2))), float(np.sqrt(np.mean(et**2)))
        print(
            f"{cctv_hubs['codec']} {n}: circle {rms:.3f} px RMS (max {e.max():.3f}), coverage {cover:.0%}; "
            f"texture {rms_t:.3f} px"
        )
        assert kind == "circle" and rms <= 0.3 and cover >= 0.9
        assert set(auto[n][0].lost.values()) <= {"outside_image"}


def test_oblique_hubs_ellipse_model(tmp_path):
    """A CCTV camera 12 m up, 3.7 m from the near side of the car, looking down on it: both wheels are seen
    at ~73 degrees from their axle (cos = 0.30: ellipses ~3.3:1, 25 fps, 4 m/s, sigma 2 noise, mp4v). Their
    gradients do not point at the centre (radial score < circle_min_radial), so they are no circles; `auto`
    recognises them as ellipses (point-symmetry centre) and tracks their centres within 0.1 px RMS of the
    true image of the wheel centre in every frame, from picks 0.5 px off. As texture targets they carry
    the pick error (> 0.4 px RMS), as the held-out render of issue 27 did (0.60 px)."""
    from samples.generate import CctvSpec, render_cctv

    spec = CctvSpec(frames=20, x_rear0=-2.5, seed=3, codec="mp4v", speed_mps=4.0, camera_pos=(3.5, -3.0, 12.0),
                    camera_target=(3.5, 0.65, 0.3))
    render_cctv(spec, tmp_path, progress=False)
    truth = json.loads((tmp_path / "truth.json").read_text())
    frames = open_video(tmp_path / "video.mp4", 25.0).frames
    rng = np.random.default_rng(11)
    pts = [{"name": n, "frame": 10, "px": (np.array(truth["points"][n]["px"][10]) + rng.normal(0, 0.5, 2)).tolist(),
            "body": "vehicle", "radius": 7} for n in ("hub_front", "hub_rear")]
    conf = stage_config("track", {})
    conf["progress"] = False
    auto = track_points(frames, pts, conf)
    tex = track_points(frames, [dict(p, target="texture") for p in pts], conf)
    for n in ("hub_front", "hub_rear"):
        px = np.array(truth["points"][n]["px"])
        _, sc = radial_center(frames[10], px[10], 7, 0.0)
        errs = {}
        for model, res in (("auto", auto), ("texture", tex)):
            s, kind = res[n]
            e = np.hypot(*(np.array([[x.u, x.v] for x in s]) - px[[x.frame for x in s]]).T)
            errs[model] = (kind, len(s), float(np.sqrt(np.mean(e ** 2))), float(e.max()))
        print(f"oblique {n}: radial score {sc:.2f}; {errs}")
        assert sc < conf["circle_min_radial"]
        kind, rows, rms, mx = errs["auto"]
        assert kind == "ellipse" and rows == spec.frames and rms <= 0.1 and mx < 0.25
        assert errs["texture"][0] == "texture" and errs["texture"][2] > 0.4


def test_blob_centre_model():
    """A plain dark blob (an unmarked head) moving at sub-pixel steps under sigma = 2 noise:
    target 'blob' follows the centre of the blob (LoG extremum), not the pick."""
    import cv2

    S, n, size = 8, 20, 160
    rng = np.random.default_rng(4)
    g = (np.arange(size * S) + 0.5) / S - 0.5
    X, Y = np.meshgrid(g, g)
    centres = np.array([[40.3 + 3.37 * k, 70.6 + 0.41 * k] for k in range(n)])
    frames = []
    for c in centres:
        fine = np.where((X - c[0]) ** 2 / 36 + (Y - c[1]) ** 2 / 49 < 1, 60.0, 150.0).astype(np.float32)
        img = cv2.resize(fine, (size, size), interpolation=cv2.INTER_AREA) + rng.normal(0, 2, (size, size))
        frames.append(np.clip(np.rint(img), 0, 255).astype(np.uint8))
    conf = stage_config("track", {})
    pick = (centres[0] + [1.2, -0.9]).tolist()
    for target, limit in (("blob", 0.15), ("texture", None)):
        s, kind = track_points(frames, [{"name": "b", "frame": 0, "px": pick, "target": target}], conf, repeats=1)["b"]
        e = np.hypot(*(np.array([[x.u, x.v] for x in s]) - centres[[x.frame for x in s]]).T)
        print(f"{target}: {np.sqrt(np.mean(e**2)):.3f} px RMS over {len(s)} frames")
        assert len(s) == n
        if limit:
            assert kind == "blob" and np.sqrt(np.mean(e**2)) <= limit
        else:
            assert np.sqrt(np.mean(e**2)) > 1.0  # the texture model keeps the 1.5 px pick error


def test_real_cctv_dublin_car_followed():
    """Real street CCTV (SafeCross Dublin, 384x330, 30 fps, 217 frames): the rear of the dark car
    in the queue, picked in frame 0, is followed while it pulls away (v falls by > 15 px) and
    cyclists ride past in front of it: rows in >= 90 % of the frames, every missing frame with a
    reason, and no row further than 2.5 px from a smooth (quintic) motion through all rows (a jump
    onto a cyclist or the background would be tens of px)."""
    from pathlib import Path

    from vidrecon.config import load_defaults
    from vidrecon.tracker import LOST_REASONS

    v = open_video(Path(__file__).parent / "data/safecross-dublin/example.mp4")
    conf = load_defaults("track")
    conf["progress"] = False
    s, kind = track_points(
        v.frames, [{"name": "car", "frame": 0, "px": (183, 154), "body": "vehicle", "radius": 10}], conf
    )["car"]
    fr = np.array([x.frame for x in s])
    uv = np.array([[x.u, x.v] for x in s])
    assert len(v) == 217 and len(s) >= 0.9 * len(v)
    assert set(s.lost) == set(range(len(v))) - set(fr) and set(s.lost.values()) <= set(LOST_REASONS)
    assert uv[0, 1] - uv[-1, 1] > 15
    r = np.hypot(*[uv[:, j] - np.polyval(np.polyfit(fr, uv[:, j], 5), fr) for j in (0, 1)])
    print(f"Dublin car: {kind}, {len(s)}/{len(v)} frames, lost {sorted(set(s.lost.values()))}, "
          f"off a smooth motion by max {r.max():.2f} px (RMS {np.sqrt(np.mean(r ** 2)):.2f})")
    assert r.max() < 2.5


def test_flat_pick_is_refused_not_tracked_everywhere():
    """NCC with a flat template is 1 at every position: a pick on a black (or saturated) frame must
    stop with an error naming the point and frame, not "track" it (it used to run for tens of
    minutes in the candidates' de-duplication and then follow noise)."""
    from vidrecon.errors import VidreconError

    conf = stage_config("track")
    rng = np.random.default_rng(0)
    frames = [np.zeros((120, 160), np.uint8)] + [(rng.random((120, 160)) * 255).astype(np.uint8) for _ in range(3)]
    pts = [{"name": "P0", "frame": 0, "px": [80.0, 60.0], "target": "auto", "body": "vehicle"}]
    with pytest.raises(VidreconError, match=r"track P0: the image around its pick \(frame 0.*flat .*black"):
        track_points(frames, pts, conf, repeats=1)
    frames[0][:] = 255
    with pytest.raises(VidreconError, match=r"saturated"):
        track_points(frames, pts, conf, repeats=1)


def test_wide_search_on_a_flat_frame_is_bounded():
    from vidrecon.tracker import MAX_NCC_CANDIDATES, _ncc_candidates

    flat = np.zeros((400, 400), np.uint8)
    tmpl = np.zeros((25, 25), np.float32)  # every position scores 1 (and is a local maximum)
    found = _ncc_candidates(flat, tmpl, np.array([200.0, 200.0]), 150, 0.5)
    assert len(found) == MAX_NCC_CANDIDATES and all(score == 1.0 for _, score in found)
    xy = np.array([p for p, _ in found])  # ties kept in raster order: the first row of the window
    assert np.all(xy[:, 1] == xy[0, 1]) and np.array_equal(np.diff(xy[:, 0]), np.ones(len(xy) - 1))


def _two_hubs_clip(missing, seed=0, step_px=20.0, spacing_steps=4.86, n=30, drop_after=8, width=640):
    """A vehicle's two identical hubs (dark discs, `spacing_steps` steps apart, the front one ahead)
    moving at `step_px` per source frame under sigma = 2 noise, with a run of `missing` source frames
    dropped after recorded frame `drop_after` (hidden: the clip has one frame per recorded source frame).
    Returns (frames, true front-hub positions per recorded frame)."""
    import cv2

    S, h = 4, 120
    rng = np.random.default_rng(seed)
    src = list(range(drop_after + 1)) + list(range(drop_after + 1 + missing, n + missing))
    gx, gy = (np.arange(width * S) + 0.5) / S - 0.5, (np.arange(h * S) + 0.5) / S - 0.5
    X, Y = np.meshgrid(gx, gy)
    front = np.array([[130.3 + step_px * s, 60.4] for s in src])
    frames = []
    for c in front:
        fine = np.full(X.shape, 150.0, np.float32)
        for cx in (c[0], c[0] - spacing_steps * step_px):
            r2 = (X - cx) ** 2 + (Y - c[1]) ** 2
            fine[r2 < 7.0 ** 2] = 215.0  # light rim
            fine[r2 < 4.5 ** 2] = 40.0  # dark hub
        img = cv2.resize(fine, (width, h), interpolation=cv2.INTER_AREA) + rng.normal(0, 2, (h, width))
        frames.append(np.clip(np.rint(img), 0, 255).astype(np.uint8))
    return frames, front


@pytest.mark.parametrize("missing, drop_after", [(2, 15), (3, 14), (4, 8), (5, 8)])
def test_fast_hub_followed_across_dropped_frames_not_onto_its_twin(missing, drop_after):
    """CCTV hides dropped frames: after a run of `missing` drops the front hub jumps missing + 1 steps
    in one frame interval, and its twin (the rear hub, 4.86 steps behind) then stands 0.1-1.1 steps
    from where one step or no step would put the front one. The tracker follows the front hub across
    the drop (every row within 0.5 px of it), and once the front hub has left the image (a few frames
    after the drop: the motion model's history holds the jump) no row lands on the rear hub passing
    where it left (a row there would be ~97 px off the front hub's truth)."""
    frames, front = _two_hubs_clip(missing, drop_after=drop_after)
    conf = stage_config("track", {})
    s, _ = track_points(frames, [{"name": "hub", "frame": 2, "px": (front[2] + [0.3, -0.2]).tolist(),
                                  "body": "vehicle"}], conf, repeats=1)["hub"]
    fr = np.array([x.frame for x in s])
    err = np.hypot(*(np.array([[x.u, x.v] for x in s]) - front[fr]).T)
    inside = np.flatnonzero(front[:, 0] < len(frames[0][0]) - 12)
    print(f"missing {missing}: rows {fr.tolist()}, max error {err.max():.2f} px; lost {s.lost}")
    assert err.max() < 0.5, dict(zip(fr.tolist(), np.round(err, 1).tolist()))
    assert set(range(2, inside[-1] + 1)) <= set(fr.tolist())  # followed across the drop to the image's edge
