"""Settings reach the stages and are recorded: case "config", pipeline tables, --config; misspelled
stages, tables and keys are errors naming the valid ones; every CSV reads with plain pandas."""
import json
import shutil

import numpy as np
import pandas as pd
import pytest

from tests.conftest import ROOT, edit_case
from vidrecon.errors import VidreconError


def _run_folder(staged_run, tmp_path, case_edit=None):
    """A copy of the staged run's outputs next to a copy of its case (video linked)."""
    src = ROOT / "samples/staged"
    (tmp_path / "video.mp4").symlink_to(src / "video.mp4")
    shutil.copy(src / "case.json", tmp_path / "case.json")
    if case_edit:
        edit_case(tmp_path / "case.json", case_edit)
    out = tmp_path / "out"
    out.mkdir()
    for f in ("calibration.json", "tracks.csv", "tracks.meta.json", "motion.json", "vehicle_motion.csv"):
        shutil.copy(staged_run / f, out / f)
    return tmp_path / "case.json", out


def _sim_config(step):
    # a short run (stops 0.06 s after the first table row, before contact) is enough to see the step
    return {"timestep_s": step, "max_time_s": 0.06, "write_mcap": False, "progress": False}


def test_case_config_simulate_sets_the_time_step(staged_run, tmp_path):
    """`config.simulate.timestep_s` in a case is the step the simulation uses (it used to be ignored)."""
    from vidrecon import stages
    from vidrecon.case import load_case
    from vidrecon.rundir import RunDir

    docs = {}
    for step in (0.0002, 0.0001):
        d = tmp_path / f"dt{step}"
        d.mkdir()
        case, out = _run_folder(staged_run, d, lambda c,
                                s=step: c.setdefault("config", {}).update(simulate=_sim_config(s)))
        stages.run_stage("simulate", load_case(case), out)
        docs[step] = RunDir(out).read_sim()
    for step, doc in docs.items():
        assert doc["run"]["timestep_s"] == step
        assert doc["settings"]["timestep_s"] == step and doc["settings"]["max_time_s"] == 0.06
    # the step is used, not only recorded: half the step, twice the steps over the same simulated time
    n1, n2 = docs[0.0002]["run"]["steps"], docs[0.0001]["run"]["steps"]
    assert docs[0.0002]["run"]["simulated_s"] == pytest.approx(docs[0.0001]["run"]["simulated_s"], abs=3e-4)
    assert n2 == pytest.approx(2 * n1, abs=2)
    # a pipeline file's [simulate] table wins over the case's config
    (tmp_path / "pl").mkdir()
    case, out = _run_folder(staged_run, tmp_path / "pl")
    edit_case(case, lambda c: c.setdefault("config", {}).update(simulate=_sim_config(0.0002)))
    stages.run_stage("simulate", load_case(case), out, {"simulate": {"timestep_s": 0.00015}})
    assert RunDir(out).read_sim()["run"]["timestep_s"] == 0.00015


def test_misspelled_stage_table_and_key_are_errors_naming_the_valid_ones(tmp_path, staged_case_copy):
    from vidrecon.case import load_case
    from vidrecon.cli import main
    from vidrecon.pipeline import load_pipeline

    p = tmp_path / "p.toml"
    p.write_text('stages = ["calibrate", "track", "motion"]\n[moton]\ndegree_x = 3\n')
    with pytest.raises(VidreconError, match=r"unknown 'moton' \(did you mean 'motion'\?.*valid: .*motion"):
        load_pipeline(p)
    p.write_text('stages = ["calibrate", "trak"]\n')
    with pytest.raises(VidreconError, match=r"stages: unknown 'trak' \(did you mean 'track'\?"):
        load_pipeline(p)
    p.write_text('[motion]\ndegre_x = 3\n')
    with pytest.raises(VidreconError, match=r"p.toml: \[motion\].degre_x: unknown setting \(did you mean 'degree_x'\?"):
        load_pipeline(p)
    # in a case's "config"
    edit_case(staged_case_copy, lambda c: c.update(config={"moton": {"degree_x": 3}}))
    with pytest.raises(VidreconError, match=r"config: unknown 'moton' \(did you mean 'motion'\?"):
        load_case(staged_case_copy)
    edit_case(staged_case_copy, lambda c: c.update(config={"simulate": {"timestep": 1e-4}}))
    with pytest.raises(VidreconError, match=r"config.simulate.timestep: unknown setting \(did you mean 'timestep_s'\?"):
        load_case(staged_case_copy)
    # on the command line: one clear error, exit code 2
    edit_case(staged_case_copy, lambda c: c.pop("config"))
    bad = tmp_path / "bad.toml"
    bad.write_text("[moton]\nseed = 1\n")
    assert main(["motion", str(staged_case_copy), "--out", str(tmp_path / "o"), "--config", str(bad)]) == 2


def test_outputs_record_the_settings_used(staged_run, tmp_path):
    """motion.json records the settings after defaults <- case config <- --config."""
    from vidrecon.cli import main
    from vidrecon.config import stage_config

    case, out = _run_folder(staged_run, tmp_path,
                            lambda c: c.setdefault("config", {}).update(motion={"table_step_s": 0.002}))
    conf = tmp_path / "c.toml"
    conf.write_text("[motion]\ncalibration_mc_samples = 40\n")
    assert main(["motion", str(case), "--out", str(out), "--config", str(conf)]) == 0
    m = json.loads((out / "motion.json").read_text())
    want = stage_config("motion", {"motion": {"table_step_s": 0.002}}, {"motion": {"calibration_mc_samples": 40}})
    assert m["settings"] == want
    assert m["settings"]["table_step_s"] == 0.002 and m["speed_uncertainty"]["calibration_mc_samples"] == 40
    meta = json.loads((out / "vehicle_motion.meta.json").read_text())
    assert meta["settings"] == want and meta["step_s"] == 0.002
    assert np.allclose(np.diff(pd.read_csv(out / "vehicle_motion.csv")["t_s"]), 0.002, atol=1e-6)
    # the defaults run of the session records its settings in every JSON output and sidecar
    for f, stage in (("calibration.json", "calibrate"), ("motion.json", "motion"), ("tracks.meta.json", "track")):
        assert json.loads((staged_run / f).read_text())["settings"] == stage_config(stage, {}), f


def test_every_csv_reads_with_plain_pandas(staged_run):
    """pandas.read_csv(path) without options gives the documented columns and the tracked numbers."""
    from vidrecon.rundir import TRACK_COLUMNS, VEHICLE_MOTION_COLUMNS, RunDir

    tr = pd.read_csv(staged_run / "tracks.csv")
    assert list(tr.columns) == TRACK_COLUMNS
    assert list(tr.columns[:13]) == ["name", "frame", "t", "u", "v", "x", "y", "z", "quality", "u_std", "v_std",
                                     "n_runs", "target"]
    assert set(tr["target"]) <= {"quadrant", "texture"} and (tr.loc[tr["name"] == "P0", "target"] == "quadrant").all()
    assert tr["frame"].dtype.kind == "i" and tr["u"].dtype.kind == "f"
    ours = RunDir(staged_run).read_tracks()["P0"]
    p0 = tr[tr["name"] == "P0"]
    assert np.array_equal(p0["frame"].to_numpy(), ours["frame"]) and np.allclose(p0["x"].to_numpy(), ours["x"])
    vm = pd.read_csv(staged_run / "vehicle_motion.csv")
    assert list(vm.columns) == VEHICLE_MOTION_COLUMNS == ["t_s", "x_m", "z_m", "pitch_rad"]
    assert len(vm) > 100 and vm["t_s"].iloc[0] == 0.0 and np.all(np.diff(vm["t_s"]) > 0)
    # no CSV in the run folder starts with a comment line
    for p in staged_run.glob("*.csv"):
        assert not p.read_text().startswith("#"), p.name
        assert len(pd.read_csv(p).columns) >= 4
    # the target kind read back (what motion uses for the pick uncertainty) matches the case
    kinds = RunDir(staged_run).read_track_targets()
    assert kinds["P0"] == "quadrant"


def test_is_fresh_follows_the_recorded_input_hashes(staged_run, tmp_path):
    from vidrecon.rundir import RunDir

    case, out = _run_folder(staged_run, tmp_path)
    rd = RunDir(out)
    staged_case = ROOT / "samples/staged/case.json"
    assert rd.is_fresh("calibration", {"case": staged_case}) and rd.is_fresh("tracks", {"case": staged_case})
    assert rd.is_fresh("tracks", {"calibration": rd.calibration})
    assert rd.is_fresh("motion", {"case": staged_case, "tracks": rd.tracks, "calibration": rd.calibration})
    edit_case(case, lambda c: c.update(impact_frame=c["impact_frame"] + 1))  # another case file
    assert not rd.is_fresh("calibration", {"case": case})
    (out / "tracks.csv").write_text((out / "tracks.csv").read_text().replace("quadrant", "texture", 1))
    assert not rd.is_fresh("motion", {"tracks": rd.tracks})
    assert not rd.is_fresh("speed", {"case": staged_case})  # not written


def test_pipeline_file_may_run_simulate(staged_run, tmp_path):
    """A pipeline file can list any registered stage: motion table -> simulate with its [simulate] table."""
    from vidrecon.pipeline import load_pipeline, run
    from vidrecon.rundir import RunDir

    case, out = _run_folder(staged_run, tmp_path)
    p = tmp_path / "p.toml"
    p.write_text('stages = ["simulate"]\n[simulate]\n' + "\n".join(
        f"{k} = {json.dumps(v)}" for k, v in _sim_config(0.0002).items()) + "\n")
    stages, over = load_pipeline(p)
    written = run(case, out, over, stages, quiet=True)
    assert written["simulate"] == RunDir(out).sim
    assert RunDir(out).read_sim()["run"]["timestep_s"] == 0.0002


def test_registered_stages_write_what_they_declare(staged_run):
    """After `vidrecon run` every artifact the default pipeline's stages declare is in the run folder."""
    from vidrecon import stages
    from vidrecon.rundir import RunDir

    rd = RunDir(staged_run)
    for name in stages.DEFAULT_PIPELINE:
        for a in stages.get(name).writes:
            assert rd.path(a).exists(), (name, a)


def test_pictures_and_mcap_record_provenance_and_settings(staged_run):
    """motion.png (PNG text chunk), overlay.mp4 (comment tag) and run.mcap (metadata) carry the settings."""
    import av
    from mcap.reader import make_reader
    from PIL import Image

    from vidrecon.config import stage_config
    from vidrecon.outputs import sha256_file

    case_sha = sha256_file(ROOT / "samples/staged/case.json")
    png = json.loads(Image.open(staged_run / "motion.png").text["Comment"])
    assert png["settings"] == stage_config("report", {}) and png["provenance"]["inputs"]["case"]["sha256"] == case_sha
    with av.open(str(staged_run / "overlay.mp4")) as c:
        mp4 = json.loads(c.metadata["comment"])
    assert mp4 == png
    with open(staged_run / "run.mcap", "rb") as fh:
        meta = {m.name: m.metadata for m in make_reader(fh).iter_metadata()}
    assert json.loads(meta["vidrecon"]["settings"]) == stage_config("log", {})
