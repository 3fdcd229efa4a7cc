"""compare: the simulation projected back onto the video, residuals and ISO/TS 18571 ratings,
compare.mcap for Foxglove (and MCAP hygiene of every file the tool writes)."""

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from vidrecon.camera import Camera
from vidrecon.compare import iso18571, project_world

ROOT = Path(__file__).resolve().parents[1]
CASE = ROOT / "samples/staged/case.json"


# staged_compare (simulate + compare on a copy of the staged run): tests/conftest.py


# ---------------------------------------------------------------------------------------------
# projection


@pytest.mark.slow
def test_generator_truth_projects_onto_rendered_marker_centres(tmp_path):
    """Truth world positions through a calibration.json (as the calibrate stage writes it) land on the
    centres of the rendered targets, measured in the decoded frames, with a strong lens."""
    from samples.generate import StagedSpec, render_staged
    from vidrecon.calibrate import load_calibration
    from vidrecon.subpixel import saddle_refine, smooth
    from vidrecon.video import open_video

    render_staged(
        StagedSpec(frames=3, seed=4, k1=-0.18, k2=0.05, noise_sigma=0.0, crf=0), tmp_path / "r", progress=False
    )
    truth = json.loads((tmp_path / "r/truth.json").read_text())
    (tmp_path / "run").mkdir()
    (tmp_path / "run/calibration.json").write_text(json.dumps({"camera": truth["camera"]}))
    cam, _ = load_calibration(tmp_path / "run")
    assert np.any(cam.dist)
    video = open_video(tmp_path / "r/video.mp4", 250.0)
    errs = []
    for name, d in truth["points"].items():
        if name[0] in "ag":  # floor targets seen at a grazing angle: too thin for the saddle locator
            continue
        W = np.asarray(d["world"], float)
        px = project_world(cam, W)
        for i, img in enumerate(video.frames):
            if not d["visible"][i]:
                continue
            q, _ = saddle_refine(smooth(img.astype(np.float32)), px[i] + [0.4, -0.3])
            assert q is not None, (name, i)
            errs.append(np.hypot(*(q - px[i])))
    errs = np.asarray(errs)
    assert len(errs) >= 30  # 5 vehicle markers, head, 4 pole targets x 3 frames
    assert errs.max() < 0.1, (errs.max(), np.sqrt(np.mean(errs**2)))


def test_projection_equals_cv2_projectPoints(staged_compare):
    """compare.json's simulated forehead pixels == cv2.projectPoints of sim.json's forehead (1e-6 px),
    and project_world == cv2.projectPoints for a distorted camera."""
    cal = json.loads((staged_compare / "calibration.json").read_text())["camera"]
    sim = json.loads((staged_compare / "sim.json").read_text())
    doc = json.loads((staged_compare / "compare.json").read_text())
    assert doc["clock"]["offset_s"] == 0.0
    K = np.array([[cal["fx"], 0, cal["cx"]], [0, cal["fy"], cal["cy"]], [0, 0, 1.0]])
    rvec, tvec, dist = (np.array(cal["pose"]["rvec"]), np.array(cal["pose"]["tvec"]), np.array(cal["dist"]))
    ser = sim["series"]
    t_fc = sim["events"]["first_vehicle_contact_table_s"]
    ts = np.asarray(ser["t_s"]) + t_fc
    img = doc["image"]["head"]["series"]
    tracks = {}
    for line in (staged_compare / "tracks.csv").read_text().splitlines():
        if line.startswith("#") or line.startswith("name"):
            continue
        c = line.split(",")
        if c[0] == "head":
            tracks[round(float(c[2]), 6)] = (float(c[3]), float(c[4]))
    n = 0
    for t, du, dv in zip(img["t_s"], img["du_px"], img["dv_px"]):
        if t <= ts[0]:
            continue
        W = np.array([[np.interp(t, ts, ser[k]) for k in ("forehead_x_m", "forehead_y_m", "forehead_z_m")]])
        ref, _ = cv2.projectPoints(W, rvec, tvec, K, dist)
        u, v = tracks[round(t, 6)]
        assert abs(u + du - ref[0, 0, 0]) < 1e-6 and abs(v + dv - ref[0, 0, 1]) < 1e-6
        n += 1
    assert n > 50
    # a strong lens: the same function, an independent call
    cam = Camera(
        1000,
        1010,
        640.2,
        355.1,
        dist=[-0.25, 0.08, 0.001, -0.0015, -0.01],
        rvec=[1.6, 0.05, -0.02],
        tvec=[-2.0, 0.7, 9.1],
    )
    rng = np.random.default_rng(1)
    W = rng.uniform([-1, -1, 0], [6, 1, 2], (200, 3))
    ref, _ = cv2.projectPoints(W, cam.rvec, cam.tvec, cam.K, cam.dist)
    assert np.abs(project_world(cam, W) - ref.reshape(-1, 2)).max() < 1e-6


# ---------------------------------------------------------------------------------------------
# ISO/TS 18571


def _curve():
    t = np.arange(0, 0.6, 0.004)
    y = 0.8 / (1 + np.exp(-(t - 0.3) / 0.04)) + 0.15 * np.exp(-(((t - 0.2) / 0.05) ** 2))
    return t, y


def test_iso18571_self_is_one_and_falls_with_offset_and_shift():
    from objective_rating_metrics.rating import ISO18571

    t, y = _curve()
    assert iso18571(t, y, y)["overall"] == 1.0  # the default time base (0.1 ms)
    # the sweeps on a 0.5 ms base, 8x finer than the curve's 4 ms samples (linear interpolation adds
    # nothing between them): the ratings are the 0.1 ms ones to within 0.001 (measured 2026-12-22)
    # at 1/25 of the cost (the magnitude's DTW is quadratic in the samples)
    dt = 5e-4
    offs = [0.0, 0.02, 0.05, 0.1, 0.2, 0.4]
    r_off = [iso18571(t, y, y + a, dt)["overall"] for a in offs]
    shifts = [0.0, 0.004, 0.012, 0.024, 0.048, 0.096]
    r_sh = [iso18571(t, y, np.interp(t - s, t, y), dt)["overall"] for s in shifts]
    for r in (r_off, r_sh):
        assert all(b <= a + 1e-9 for a, b in zip(r, r[1:])), r
        assert r[-1] < 0.8 * r[0], r
    # our weighted sum is the package's overall rating
    tb = np.arange(t[0], t[-1] + 1e-12, 0.001)
    m = ISO18571(
        np.column_stack([tb, np.interp(tb, t, y)]), np.column_stack([tb, np.interp(tb, t, y + 0.05)]), dt=0.001
    )
    assert abs(m.overall_rating(ndigits=-1) - iso18571(t, y, y + 0.05, 0.001)["overall"]) < 1e-4


def test_iso18571_constant_curve_has_no_rating():
    t = np.linspace(0, 0.5, 100)
    assert iso18571(t, np.zeros_like(t), np.zeros_like(t))["overall"] is None


# ---------------------------------------------------------------------------------------------
# the staged sample


def test_staged_compare_reports_forehead_residual(staged_compare):
    doc = json.loads((staged_compare / "compare.json").read_text())
    s = doc["summary"]
    for k in ("forehead_rmse_m", "forehead_rmse_px", "forehead_x_iso18571", "forehead_z_iso18571"):
        assert s[k] is not None and np.isfinite(s[k]), k
    fx = doc["quantities"]["forehead_x"]
    r = np.asarray(fx["series"]["residual"])
    assert abs(np.sqrt(np.mean(r**2)) - fx["rmse"]) < 1e-12
    t = np.asarray(fx["series"]["t_s"])
    # before the simulated first contact the pedestrian is held where the tracked forehead started
    pre = t < doc["events_video_s"]["sim_first_vehicle_contact"] - 1e-9
    assert pre.sum() > 20 and np.abs(r[pre]).max() < 0.005
    # the clock: the vehicle, driven by the fitted motion on the video clock, lands on its track (a one-frame
    # clock error would be 34 mm at 8.4 m/s)
    assert doc["quantities"]["vehicle_x"]["rmse"] < 0.002
    assert doc["image"]["P0"]["rmse_px"] < 0.3
    assert doc["quantities"]["vehicle_x"]["iso18571"]["overall"] > 0.95
    # first contact in the simulation vs the case's impact frame, with its uncertainty
    c = doc["clock"]
    assert abs(c["first_contact_minus_impact_s"]) < 3 * c["first_contact_minus_impact_sigma_s"] + 0.004
    assert doc["extrapolation"]["compared_extrapolated_fraction"] == 0.0
    assert 0 < doc["extrapolation"]["simulation_extrapolated_fraction"] <= 1
    assert (staged_compare / "compare.png").stat().st_size > 10000


def test_compare_png_is_a_grid_with_one_legend(staged_compare):
    """compare.png: a grid (at most 1600 x 1200 px, aspect < 2) rather than a strip of panels, one
    legend for the figure outside the axes, a unit on every axis."""
    import matplotlib.pyplot as plt
    from PIL import Image

    from vidrecon.compare import plot_figure, plot_names

    w, h = Image.open(staged_compare / "compare.png").size
    assert w <= 1600 and h <= 1200 and w / h < 2
    doc = json.loads((staged_compare / "compare.json").read_text())
    fig = plot_figure(doc, "t")
    try:
        assert len(fig.axes) == 2 * len(plot_names(doc)) >= 10
        assert len(fig.legends) == 1 and all(ax.get_legend() is None for ax in fig.axes)
        for ax in fig.axes:
            assert "(" in ax.get_ylabel() and "(s, video clock)" in (ax.get_xlabel() or "(s, video clock)")
        assert len({round(ax.get_position().x0, 2) for ax in fig.axes}) == 3  # three columns
    finally:
        plt.close(fig)


def test_sim_warns_when_most_time_is_extrapolated(staged_compare):
    sim = json.loads((staged_compare / "sim.json").read_text())
    ext = sim["run"]["extrapolation"]
    assert ext["extrapolated_fraction"] > 0.5
    assert any("outside the measured motion window" in w for w in sim["warnings"])


def test_compare_video_is_h264_colour_frames(staged_compare):
    import av

    with av.open(str(staged_compare / "compare.mp4")) as c:
        s = c.streams.video[0]
        assert s.codec_context.name == "h264"
        fr = next(c.decode(s)).to_ndarray(format="bgr24")
    # annotations are drawn in colour (orange/green on a grey source)
    diff = np.abs(fr[..., 2].astype(int) - fr[..., 0].astype(int))
    assert (diff > 60).sum() > 50


@pytest.mark.slow
def test_colour_source_stays_colour(staged_compare, tmp_path):
    """A colour source gives a colour compare.mp4 (the footage itself, not just the drawings)."""
    from vidrecon.compare import main as compare
    from vidrecon.video import open_video, write_video

    src = open_video(ROOT / "samples/staged/video.mp4", 250.0, max_frames=None)
    tinted = [cv2.merge([(g * 0.6).astype(np.uint8), g, np.clip(g * 1.2, 0, 255).astype(np.uint8)]) for g in src.frames]
    write_video(tmp_path / "colour.mp4", tinted, 250.0, crf=18)
    case = json.loads(CASE.read_text())
    case["video"] = str(tmp_path / "colour.mp4")
    (tmp_path / "case.json").write_text(json.dumps(case))
    run = tmp_path / "run"
    shutil.copytree(staged_compare, run)
    compare({**_conf(), "mcap": False, "plot": False}, tmp_path / "case.json", run)
    doc = json.loads((run / "compare.json").read_text())
    assert doc["outputs"]["video_colour"] is True


def _conf():
    from vidrecon.config import stage_config

    return stage_config("compare")


# ---------------------------------------------------------------------------------------------
# MCAP


def _all_mcaps(d):
    return [d / n for n in ("compare.mcap", "run.mcap", "sim.mcap")]


def test_every_mcap_decodes_with_named_schemas_and_provenance(staged_compare):
    from vidrecon.mcapio import channel_schemas, read_messages, read_metadata

    for p in _all_mcaps(staged_compare):
        n = sum(1 for _ in read_messages(p))
        assert n > 100, p
        for topic, (enc, name) in channel_schemas(p).items():
            assert name and not name.startswith("schema-"), (p.name, topic, name)
        meta = read_metadata(p)
        prov = json.loads(meta["vidrecon"]["provenance"])
        assert prov["tool"] == "vidrecon" and all(len(v["sha256"]) == 64 for v in prov["inputs"].values()), p.name


def test_annotations_share_image_timestamps(staged_compare):
    from vidrecon.mcapio import read_messages

    p = staged_compare / "compare.mcap"
    img = {lt: m.timestamp for tp, _, lt, m in read_messages(p, ["/camera/image"])}
    for topic in ("/camera/annotations/measured", "/camera/annotations/simulated"):
        got = {}
        for _, _, lt, m in read_messages(p, [topic]):
            stamps = {(a.timestamp.seconds, a.timestamp.nanos) for a in m.points}
            assert len(stamps) <= 1
            got[lt] = stamps
        assert set(got) == set(img)
        for lt, st in got.items():
            assert not st or st == {(img[lt].seconds, img[lt].nanos)}
    n_sim = sum(len(m.points) for _, _, _, m in read_messages(p, ["/camera/annotations/simulated"]))
    assert n_sim > 160 * 10  # simulated points + 15 segment outlines + the vehicle profile per frame


@pytest.mark.parametrize("name", ["compare.mcap", "run.mcap"])
def test_mcap_scene_projects_onto_its_annotations(staged_compare, name):
    """As Foxglove draws it: each reference point's world position through the file's FrameTransform
    (world -> camera) and CameraCalibration (pinhole K with D; P = [K | 0]) lands on its image
    annotation within 0.05 px. One pixel convention: the calibration, the reference-point
    annotations, their picks and the tracked points all sit at OpenCV px + 0.5 (Foxglove's origin)."""
    from scipy.spatial.transform import Rotation

    from vidrecon.calibrate import load_calibration
    from vidrecon.mcapio import read_messages

    p = staged_compare / name
    tf = next(m for _, _, _, m in read_messages(p, ["/tf"]))
    cal = next(m for _, _, _, m in read_messages(p, ["/camera/calibration"]))
    ann = next(m for _, _, _, m in read_messages(p, ["/camera/annotations/reference"]))
    assert tf.parent_frame_id == "world" and tf.child_frame_id == "camera" == cal.frame_id
    C = np.array([tf.translation.x, tf.translation.y, tf.translation.z])
    R_wc = Rotation.from_quat([tf.rotation.x, tf.rotation.y, tf.rotation.z, tf.rotation.w]).as_matrix()
    K, P, D = np.array(cal.K).reshape(3, 3), np.array(cal.P).reshape(3, 4), np.array(cal.D)
    assert np.allclose(P, np.column_stack([K, np.zeros(3)]))
    cam, calib = load_calibration(staged_compare)
    assert K[0, 2] == pytest.approx(cam.cx + 0.5) and K[1, 2] == pytest.approx(cam.cy + 0.5)
    names = [t.text for t in ann.texts]
    drawn = {n: np.array([q.x, q.y]) for n, q in zip(names, ann.points[0].points)}
    picks = {n: np.array([q.x, q.y]) for n, q in zip(names, ann.points[1].points)}
    refs = {r["name"]: r for r in calib["reference_points"]}
    assert set(drawn) == set(refs) and len(refs) >= 4
    miss = []
    for n, r in refs.items():
        Xc = R_wc.T @ (np.array(r["world"]) - C)
        px, _ = cv2.projectPoints(Xc.reshape(1, 3), np.zeros(3), np.zeros(3), K, D)
        miss.append(np.hypot(*(px.ravel() - drawn[n])))
        assert np.allclose(picks[n], np.array(r["px_used"]) + 0.5)
        # the scene lands on the picks within the calibration's own residual
        assert abs(np.hypot(*(px.ravel() - picks[n])) - r["residual_norm_px"]) < 1e-3, n
    assert max(miss) < 0.05, miss
    # tracked points are annotated in the same convention (tracks.csv u, v + 0.5)
    import csv

    rows = list(csv.DictReader(ln for ln in (staged_compare / "tracks.csv").read_text().splitlines()
                               if not ln.startswith("#")))
    first = min(rows, key=lambda r: int(r["frame"]))
    ns = int(round(float(first["t"]) * 1e9))
    topic = "/camera/annotations/measured" if name == "compare.mcap" else "/camera/annotations"
    tracked = next(m for _, _, lt, m in read_messages(p, [topic]) if lt == ns).points[0].points
    want = sorted((float(r["u"]) + 0.5, float(r["v"]) + 0.5) for r in rows if r["frame"] == first["frame"])
    assert np.allclose(sorted((q.x, q.y) for q in tracked), want, atol=1e-9)


def test_layout_names_only_existing_topics(staged_compare):
    from vidrecon.mcapio import channel_schemas

    layout = json.loads((ROOT / "pipelines/foxglove/compare_layout.json").read_text())
    topics = set()
    for p in _all_mcaps(staged_compare)[:1]:
        topics |= set(channel_schemas(p))
    named = set()

    def walk(o):
        if isinstance(o, dict):
            for k, v in o.items():
                if (k.endswith("Topic") or k == "topicPath") and isinstance(v, str) and v:
                    named.add(v.split(".")[0])
                elif k == "value" and isinstance(v, str) and v.startswith("/"):
                    named.add(v.split(".")[0])
                elif k in ("topicsToShow", "enabledAnnotationTopics") and isinstance(v, list):
                    named.update(v)
                elif k == "topics" and isinstance(v, dict):
                    named.update(v)
                elif k == "imageMode" and isinstance(v, dict) and "annotations" in v:
                    named.update(v["annotations"])
                walk(v)
        elif isinstance(o, list):
            for v in o:
                walk(v)

    walk(layout["configById"])
    assert named, "the layout names no topic"
    assert named <= topics, named - topics
    assert {"/camera/image", "/camera/annotations/simulated", "/compare/series", "/sim/scene"} <= named


# ---------------------------------------------------------------------------------------------
# the vehicle after the measured window; compare in `run`


def test_after_table_braking_onset():
    from vidrecon.simulate.prescribed import parse_motion_table

    text = "t_s,x_m,z_m,pitch_rad\n" + "".join(f"{0.001 * k:.6f},{8.0 * 0.001 * k:.6f},0.5,0\n" for k in range(101))
    tab = parse_motion_table(text)
    tab.decel_after_mps2, tab.brake_onset_after_s = 5.0, 0.2
    x_end = 0.8
    x, _, _, vx, _, _ = tab.sample([0.1 + 0.1, 0.1 + 0.6, 0.1 + 0.2 + 8.0 / 5.0 + 1.0])
    assert abs(x[0] - (x_end + 0.8)) < 1e-9 and abs(vx[0] - 8.0) < 1e-9
    assert abs(x[1] - (x_end + 8 * 0.6 - 0.5 * 5 * 0.4**2)) < 1e-9 and abs(vx[1] - 6.0) < 1e-9
    assert abs(x[2] - (x_end + 8 * 0.2 + 8.0**2 / (2 * 5.0))) < 1e-9 and vx[2] == 0.0


def test_run_adds_compare_after_a_simulation(staged_case_copy):
    from tests.conftest import edit_case
    from vidrecon.case import load_case
    from vidrecon.pipeline import STAGES, with_comparison

    case = load_case(staged_case_copy)
    assert with_comparison(STAGES, case) == tuple(STAGES)
    assert with_comparison(("calibrate", "track", "motion", "simulate", "log"), case) == (
        "calibrate",
        "track",
        "motion",
        "simulate",
        "compare",
        "log",
    )
    edit_case(staged_case_copy, lambda d: d.update(simulation={"vehicle": {"motion": {"after_table_decel_mps2": 7.0}}}))
    assert with_comparison(STAGES, load_case(staged_case_copy))[-3:] == ("simulate", "compare", "dossier")


def test_clock_first_contact_shifts_the_whole_simulation(staged_compare, tmp_path):
    """clock = first_contact: video time = sim time + (t_impact - t_first_contact); the vehicle, driven on
    the video clock, then lags by speed x offset — the sign and size of the shift are checked."""
    from vidrecon.compare import main as compare

    run = tmp_path / "run"
    shutil.copytree(staged_compare, run)
    compare({**_conf(), "clock": "first_contact", "video": False, "mcap": False, "plot": False}, CASE, run)
    doc = json.loads((run / "compare.json").read_text())
    c = doc["clock"]
    assert c["method"] == "first_contact"
    assert abs(c["offset_s"] - (c["impact_video_s"] - c["first_contact_sim_table_s"])) < 1e-9
    assert abs(doc["events_video_s"]["sim_first_vehicle_contact"] - c["impact_video_s"]) < 1e-6
    v = json.loads((run / "motion.json").read_text())["speed_at_impact_mps"]
    assert abs(doc["quantities"]["vehicle_x"]["bias"] + v * c["offset_s"]) < 0.001


def test_fit_offset_recovers_a_known_shift():
    from vidrecon.compare import fit_offset

    t, y = _curve()
    rng = np.random.default_rng(0)
    meas = np.interp(t - 0.007, t, y) + rng.normal(0, 0.002, len(t))  # video = model delayed by 7 ms

    def model(ts):
        return [np.interp(ts, t, y, left=np.nan, right=np.nan)]

    tau, sigma, n = fit_offset(t, [meas], model, 0.03, 0.00025)
    assert abs(tau - 0.007) < 3 * sigma + 2e-4 and sigma < 0.001 and n > 100


def test_compare_is_deterministic(staged_compare, tmp_path):
    from vidrecon.compare import main as compare

    run = tmp_path / "run"
    shutil.copytree(staged_compare, run)
    compare({**_conf(), "video": False, "plot": False}, CASE, run)
    assert (run / "compare.mcap").read_bytes() == (staged_compare / "compare.mcap").read_bytes()
    a, b = (json.loads((d / "compare.json").read_text()) for d in (run, staged_compare))
    for d in (a, b):
        d.pop("outputs")
        d.pop("settings")
    assert a == b


def test_compare_without_objective_rating_metrics_degrades_to_rmse(staged_compare, tmp_path, monkeypatch, capsys):
    """A vidrecon without the objective-rating-metrics package: compare still runs, every ISO
    rating is empty, RMSE stays, and one warning line says why."""
    import sys

    from vidrecon.compare import format_summary
    from vidrecon.compare import main as compare

    for name in [m for m in sys.modules if m.startswith("objective_rating_metrics")] + ["objective_rating_metrics"]:
        monkeypatch.setitem(sys.modules, name, None)  # `import objective_rating_metrics...` now fails
    run = tmp_path / "run"
    shutil.copytree(staged_compare, run)
    doc = json.loads(compare({**_conf(), "video": False, "plot": False, "mcap": False}, CASE, run).read_text())
    ref = json.loads((staged_compare / "compare.json").read_text())
    rated = [n for n, d in ref["quantities"].items() if (d.get("iso18571") or {}).get("overall") is not None]
    assert rated  # with the package: ratings
    for n in rated:
        assert doc["quantities"][n]["iso18571"]["overall"] is None
        assert doc["quantities"][n]["rmse"] == pytest.approx(ref["quantities"][n]["rmse"], rel=1e-12)
    lines = [ln for ln in format_summary(doc).splitlines() if "objective-rating-metrics" in ln]
    assert lines == ["warning: objective-rating-metrics is not installed: no ISO/TS 18571 ratings, RMSE and the other "
                     "metrics only (pip install objective-rating-metrics)"]
