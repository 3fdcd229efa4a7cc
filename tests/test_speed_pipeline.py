"""The lean speed pipeline (`vidrecon run --pipeline speed` = pipelines/run/cctv_speed.toml:
calibrate, track, motion [, speed], motion.png) gives the full run's speed and 95 % interval, on
both samples, and writes no overlay, MCAP, diagnosis or report page (issue 26)."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("sample", ["staged", "cctv"])
def test_speed_pipeline_equals_full_run(sample, request, tmp_path):
    from vidrecon.pipeline import load_pipeline, pipeline_path, run

    full = request.getfixturevalue(f"{sample}_run")  # the default pipeline, diagnose included
    assert pipeline_path("speed") == ROOT / "pipelines/run/cctv_speed.toml"
    stages, _ = load_pipeline("speed")
    # the pipeline's stages on the sample's own settings (the full run's), its overlay switched off as in the file
    written = run(ROOT / f"samples/{sample}/case.json", tmp_path, {"report": {"overlay": "none"}}, stages, quiet=True)
    assert set(written) <= {"calibrate", "track", "motion", "speed", "report"}
    names = {p.name for p in tmp_path.iterdir()}
    assert "motion.json" in names and "tracks.csv" in names and "motion.png" in names
    assert not names & {"overlay.mp4", "run.mcap", "diagnosis.json", "report.html"}, names
    for f in ("calibration.json", "tracks.csv", "motion.json") + (("speed.json",) if sample == "cctv" else ()):
        assert (tmp_path / f).read_bytes() == (full / f).read_bytes(), f
    a, b = (json.loads((d / "motion.json").read_text()) for d in (tmp_path, full))
    assert a["speed_mps"] == b["speed_mps"] and a["speed_ci95_mps"] == b["speed_ci95_mps"]
