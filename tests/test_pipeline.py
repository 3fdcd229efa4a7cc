"""End to end on the bundled samples, against their ground truth (truth.json)."""
import json

import numpy as np

from tests.conftest import NO_DIAGNOSE, ROOT, truth
from vidrecon.outputs import sha256_file
from vidrecon.rundir import RunDir


def test_staged_reference_point_world_error(staged_run):
    t = truth("staged")
    d = RunDir(staged_run).read_tracks()["P0"]
    w = np.array(t["points"]["P0"]["world"])[d["frame"]]
    err = np.column_stack([d["x"], d["z"]]) - w[:, [0, 2]]
    rms_mm = 1000 * np.sqrt((err**2).mean(0))
    print(f"P0 world RMS error X {rms_mm[0]:.2f} mm, Z {rms_mm[1]:.2f} mm over {len(d['frame'])} frames")
    assert len(d["frame"]) == t["frames"]
    assert rms_mm.max() <= 5.0


def test_staged_speed_at_impact(staged_run):
    t = truth("staged")
    m = json.loads((staged_run / "motion.json").read_text())
    rel = (m["speed_at_impact_mps"] - t["speed_at_impact_mps"]) / t["speed_at_impact_mps"]
    print(
        f"staged speed {m['speed_at_impact_mps']:.4f} m/s vs truth {t['speed_at_impact_mps']:.4f}: {100 * rel:+.3f} %"
    )
    assert abs(rel) <= 0.01
    lo, hi = m["speed_ci95_mps"]
    assert lo < m["speed_at_impact_mps"] < hi
    assert abs(m["t_impact_s"] - t["t_impact_s"]) < 1e-9
    for k, deg in (("x", 3), ("z", 9), ("pitch", 4)):  # the paper's degrees are scored among the candidates
        c = m["curves"][k]
        assert (
            any(r["label"] == f"polynomial({deg})" for r in c["selection"]["scores"])
            and c["label"] == c["selection"]["winner"]
        )


def test_staged_pitch_follows_truth(staged_run):
    t = truth("staged")
    m = json.loads((staged_run / "motion.json").read_text())
    from vidrecon.curves import evaluate_curve

    c = m["curves"]["pitch"]
    ts = np.array(t["t_s"])
    err_deg = evaluate_curve(c, ts) - np.degrees(t["vehicle"]["pitch_rad"])
    print(f"pitch RMS error {np.sqrt(np.mean(err_deg**2)):.4f} deg")
    assert np.sqrt(np.mean(err_deg**2)) < 0.05


def test_cctv_speed(cctv_run):
    t = truth("cctv")
    m = json.loads((cctv_run / "motion.json").read_text())
    rel = (m["speed_mps"] - t["speed_mps"]) / t["speed_mps"]
    print(f"CCTV speed {m['speed_mps']:.3f} m/s vs truth {t['speed_mps']:.3f}: {100 * rel:+.2f} %")
    assert abs(rel) <= 0.02
    cal = json.loads((cctv_run / "calibration.json").read_text())
    assert cal["method"] == "homography"
    assert abs(cal["camera"]["fx"] - t["camera"]["fx"]) / t["camera"]["fx"] < 0.02


def test_outputs_carry_provenance(staged_run):
    case_sha = sha256_file(ROOT / "samples/staged/case.json")
    for f in ("calibration.json", "motion.json"):
        prov = json.loads((staged_run / f).read_text())["provenance"]
        assert prov["inputs"]["case"]["sha256"] == case_sha and prov["version"]
    # CSVs are plain (header first); their provenance is in the JSON sidecar
    head = (staged_run / "tracks.csv").read_text().splitlines()
    assert head[0].startswith("name,frame,t,u,v,x,y,z,quality")
    meta = json.loads((staged_run / "tracks.meta.json").read_text())
    assert meta["provenance"]["inputs"]["case"]["sha256"] == case_sha and meta["provenance"]["version"]
    from mcap.reader import make_reader

    with open(staged_run / "run.mcap", "rb") as fh:
        r = make_reader(fh)
        topics = {c.topic for c in r.get_summary().channels.values()}
        meta = {m.name: m.metadata for m in r.iter_metadata()}
    assert {"/camera/image", "/camera/annotations", "/motion/fit", "/tracks/P0"} <= topics
    assert case_sha in meta["vidrecon"]["provenance"]
    assert not list(staged_run.glob("*.part"))


def test_same_inputs_same_bytes(staged_run, tmp_path):
    from vidrecon.pipeline import run

    run(ROOT / "samples/staged/case.json", tmp_path, stages=NO_DIAGNOSE, quiet=True)  # as staged_run
    for f in ("calibration.json", "tracks.csv", "motion.json", "vehicle_motion.csv", "run.mcap", "motion.png",
              "overlay.mp4"):
        assert (tmp_path / f).read_bytes() == (staged_run / f).read_bytes(), f


def test_report_pictures(staged_run):
    import av

    with av.open(str(staged_run / "overlay.mp4")) as c:
        n = sum(1 for _ in c.decode(video=0))
    assert n == truth("staged")["frames"]
    assert (staged_run / "motion.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_run_and_error(tmp_path, capsys):
    from vidrecon.cli import main

    assert main(["run", str(ROOT / "samples/cctv/case.json"), "--out", str(tmp_path)]) == 0
    assert "speed at t = " in capsys.readouterr().out  # no impact frame: no "impact" wording
    bad = tmp_path / "bad.json"
    bad.write_text('{"video": "x.mp4", "reference_points": [], "track": []}')
    assert main(["calibrate", str(bad), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "video: 'x.mp4' not found" in err and not (tmp_path / "o" / "calibration.json").exists()


def test_pipeline_files_run(tmp_path):
    from vidrecon.cli import main

    for name in ("cctv_speed",):
        assert main(["run", str(ROOT / "samples/cctv/case.json"), "--out", str(tmp_path / name),
                     "--pipeline", str(ROOT / f"pipelines/run/{name}.toml")]) == 0
        assert (tmp_path / name / "motion.png").exists() and (tmp_path / name / "speed.json").exists()
        assert not (tmp_path / name / "overlay.mp4").exists()  # the lean speed pipeline (issue 26)
    from vidrecon.pipeline import load_pipeline

    for f in sorted((ROOT / "pipelines/run").glob("*.toml")):
        if f.name.startswith(("staged", "cctv")):
            stages, override = load_pipeline(f)
            assert stages and all(isinstance(v, dict) for v in override.values())


def test_staged_every_marker_tracked_in_every_frame(staged_run):
    """No marker is lost or swapped for a look-alike (all quadrant targets look the same)."""
    t = truth("staged")
    tr = RunDir(staged_run).read_tracks()
    for n, d in tr.items():
        px = np.array(t["points"][n]["px"])[d["frame"]]
        rms = np.sqrt(((np.column_stack([d["u"], d["v"]]) - px) ** 2).sum(1).mean())
        print(f"{n}: {len(d['frame'])} frames, {rms:.3f} px RMS")
        assert len(d["frame"]) == t["frames"], n
        assert rms < (0.3 if n == "head" else 0.1), (n, rms)


def test_simulation_reproduces_check_points(staged_run, tmp_path):
    """Issue 6: a reconstruction driven by the sample's fitted motion reproduces the tracked
    check points Q1/Q2 within 1 cm."""
    import shutil

    from vidrecon.simulate.stage import main as simulate

    run = tmp_path / "run"  # a copy: the session's staged_run is shared by other tests (and xdist workers)
    shutil.copytree(staged_run, run)
    out = simulate(None, ROOT / "samples/staged/case.json", run)
    sim = json.loads(out.read_text())
    for q in ("Q1", "Q2"):
        c = sim["check_points"]["comparison"][q]
        print(f"{q}: n={c['n']} RMS {1000 * c['rms_m']:.2f} mm, max {1000 * c['max_m']:.2f} mm")
        assert c["n"] == truth("staged")["frames"] and c["max_m"] < 0.01


def test_report_draws_any_selected_model(staged_run, tmp_path):
    """motion.png and overlay.mp4 come out whichever model wins (spline, braking, polynomial)."""
    import shutil

    from vidrecon.config import stage_config
    from vidrecon.motion import main as motion
    from vidrecon.report import main as report

    for f in ("calibration.json", "tracks.csv"):
        shutil.copy(staged_run / f, tmp_path / f)
    case = ROOT / "samples/staged/case.json"
    conf = stage_config("motion", None, {"motion": {"candidates_x": ["spline"], "candidates_z": ["spline"],
                                                    "candidates_pitch": ["spline"], "calibration_mc_samples": 20}})
    m = json.loads(motion(conf, case, tmp_path).read_text())
    assert m["curves"]["x"]["model"] != "polynomial"
    report(stage_config("report", None, {"report": {"overlay": "none"}}), case, tmp_path)
    assert (tmp_path / "motion.png").stat().st_size > 10_000


def test_speed_of_a_pedestrian_only_case(cctv_run, tmp_path):
    """A CCTV case whose only tracked point is a pedestrian (no vehicle block) still gets its
    speed along the track (walking/running speed), not an error."""
    import shutil

    from vidrecon.motion import main as motion

    case = json.loads((ROOT / "samples/cctv/case.json").read_text())
    case["track"][0]["body"] = "pedestrian_head"
    case["video"] = str(ROOT / "samples/cctv/video.mp4")
    (tmp_path / "case.json").write_text(json.dumps(case))
    for f in ("calibration.json", "tracks.csv"):
        shutil.copy(cctv_run / f, tmp_path / f)
    m = json.loads(motion(None, tmp_path / "case.json", tmp_path).read_text())
    assert abs(m["speed_mps"] / truth("cctv")["speed_mps"] - 1) < 0.02
