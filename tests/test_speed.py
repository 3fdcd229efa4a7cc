"""`vidrecon speed` (CCTV): speed between two frames and along the track, duplicated and dropped
frames found and re-timed, against the renders' ground truth."""
import json
import shutil

import numpy as np
import pytest

from tests.conftest import ROOT, truth
from vidrecon.errors import VidreconError
from vidrecon.speed import main as speed


def test_cli_speed_on_bundled_cctv(cctv_run, tmp_path, capsys):
    from vidrecon.cli import main

    run = tmp_path / "run"  # a copy: the session's cctv_run is shared (test_dossier compares its report.html)
    shutil.copytree(cctv_run, run)
    assert main(["speed", str(ROOT / "samples/cctv/case.json"), "--out", str(run), "--frames", "10", "19", "--at",
                 "12"]) == 0
    out = capsys.readouterr().out
    print(out)
    assert "km/h" in out and "m/s" in out and "speed between frames 10 and 19" in out and "frame 12" in out
    d = json.loads((run / "speed.json").read_text())
    vt = truth("cctv")["speed_mps"]
    a, b = d["along_track"], d["between_frames"]
    for r in (a, b):
        lo, hi = r["ci95_mps"]
        assert abs(r["speed_mps"] / vt - 1) <= 0.01 and lo <= vt <= hi
    assert b["time_s"] == pytest.approx(9 / 25, abs=1e-9) and b["frame_intervals"] == 9
    assert d["timing"]["duplicate_frames"] == [] and d["timing"]["drops"] == []
    # the hub is tracked as a circle target (radial-symmetry centre): the pick error does not enter, the centre
    # model's offset (centre_sigma_px) does; for a texture target the pick error does
    # (test_speed_texture_pick_counted); the interval still covers the truth
    assert 0 < a["uncertainty"]["pick_std_mps"] and a["uncertainty"]["centre_sigma_px"] > 0


@pytest.fixture(scope="module")
def dupdrop(tmp_path_factory):
    """CCTV render whose recorder repeated source frames 7 and 15 and lost 11 and 20, stamping every
    recorded frame at a constant 25 fps (nothing shows in the timestamps)."""
    from samples.generate import CctvSpec, render_cctv
    from vidrecon.pipeline import run

    root = tmp_path_factory.mktemp("dupdrop")
    render_cctv(CctvSpec(dup=[7, 15], drop=[11, 20]), root, progress=False)
    run(root / "case.json", root / "out", stages=("calibrate", "track", "motion"), quiet=True)
    return root


def test_duplicates_and_drops_found_and_retimed(dupdrop):
    t = json.loads((dupdrop / "truth.json").read_text())
    src = np.array(t["recorded_source_frames"])
    d = json.loads(speed(None, dupdrop / "case.json", dupdrop / "out", frames=(10, 19)).read_text())
    tm = d["timing"]
    dup_rec = [k for k in range(1, len(src)) if src[k] == src[k - 1]]
    print(tm["summary"], tm.get("retracked"))
    assert tm["duplicate_frames"] == dup_rec == [8, 16]
    assert [x["between_frames"] for x in tm["drops"]] == [[11, 12], [20, 21]]
    assert all(x["missing_frames"] == 1 for x in tm["drops"])
    s = d["speed_series"]
    assert np.abs(np.array(s["t_s"]) - np.array(t["t_s"])[s["frame"]]).max() < 1e-9  # true capture times recovered
    assert len(s["frame"]) >= 20  # the broken track was followed across the bad frames
    vt = t["speed_mps"]
    for r in (d["along_track"], d["between_frames"]):
        lo, hi = r["ci95_mps"]
        print(f"{r['speed_mps']:.4f} m/s vs {vt} ({100 * (r['speed_mps'] / vt - 1):+.3f} %), 95% [{lo:.4f}, {hi:.4f}]")
        assert abs(r["speed_mps"] / vt - 1) <= 0.01 and lo <= vt <= hi
    m = json.loads((dupdrop / "out/motion.json").read_text())  # `vidrecon motion` re-times the same way
    assert abs(m["speed_mps"] / vt - 1) <= 0.01 and m["timing"]["duplicate_frames"] == [8, 16]


def test_frames_option_rejects_duplicate_or_untracked(dupdrop):
    with pytest.raises(VidreconError, match="frame 8 is a duplicate of frame 7"):
        speed(None, dupdrop / "case.json", dupdrop / "out", frames=(8, 19))
    with pytest.raises(VidreconError, match="not tracked in frame 39"):
        speed(None, dupdrop / "case.json", dupdrop / "out", frames=(10, 39))


def test_speed_texture_pick_counted(tmp_path):
    """The bundled CCTV hub tracked as a texture target (no centre model): the interval counts the
    pick error, which then dominates the fit's (the skeleton's fit-only interval missed the truth)."""
    import shutil

    from tests.conftest import edit_case
    from vidrecon.pipeline import run

    src = ROOT / "samples/cctv"
    (tmp_path / "video.mp4").symlink_to(src / "video.mp4")
    shutil.copy(src / "case.json", tmp_path / "case.json")
    edit_case(tmp_path / "case.json", lambda d: d["track"][0].update(target="texture"))
    run(tmp_path / "case.json", tmp_path / "out", stages=("calibrate", "track", "motion"), quiet=True)
    m = json.loads((tmp_path / "out/motion.json").read_text())
    u = m["speed_uncertainty"]
    assert u["pick_std_mps"] > 2 * u["tracking_fit_std_mps"]
    lo, hi = m["speed_ci95_mps"]
    assert lo <= truth("cctv")["speed_mps"] <= hi
