"""The tracking repeats in worker processes (track.workers) give the same tracks.csv, byte for
byte, as all repeats in one process, whatever the number of workers (issue 26)."""
from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from vidrecon import tracker
from vidrecon.case import load_case
from vidrecon.config import stage_config
from vidrecon.track import main as track

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("sample", ["staged"])
def test_repeats_in_workers_same_bytes(sample, staged_run, tmp_path, monkeypatch):
    case = ROOT / f"samples/{sample}/case.json"
    monkeypatch.setattr(tracker, "PARALLEL_MIN_FRAMES", 0)  # the sample is shorter than the clips that use workers
    out = {}
    for workers in (1, 2, 3):
        d = tmp_path / f"w{workers}"
        d.mkdir()
        shutil.copy(staged_run / "calibration.json", d)
        conf = stage_config("track", load_case(case).config, {"track": {"workers": workers, "progress": False}})
        track(conf, case, d)
        out[workers] = (d / "tracks.csv").read_bytes(), (d / "tracks_lost.csv").read_bytes()
    assert out[1] == out[2] == out[3]
    assert out[1][0] == (staged_run / "tracks.csv").read_bytes()  # and the session run's (workers 0, one process)
