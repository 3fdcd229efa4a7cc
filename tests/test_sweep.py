"""Sweep engine: deterministic expansion and seeds, identical results on serial / process pool / Ray."""
import json
import os
import tempfile

import numpy as np
import pytest

from vidrecon.cli import main
from vidrecon.errors import VidreconError
from vidrecon.sweep import WarmPool, expand, load_sweep, run_many, run_sweep

SWEEP = """
runner = "vidrecon.throw.sweeps:sweep_runner"
seed = 7
samples = 3
[fixed]
n_mc = 3000
[grid]
model = ["wrap", "forward"]
speed_mps = [8.0, 14.0]
[distributions]
mu = { dist = "normal", mean = 0.561, sd = 0.101, min = 0.3, max = 0.8 }
ped_height_m = { dist = "uniform", low = 1.5, high = 1.85 }
"""


@pytest.fixture(scope="module")
def sweep_file(tmp_path_factory):
    p = tmp_path_factory.mktemp("sweep") / "sweep.toml"
    p.write_text(SWEEP)
    return p


@pytest.fixture(scope="module")
def ray_local():
    """One local Ray instance for the module (2 CPUs, no dashboard, short temp dir)."""
    ray = pytest.importorskip("ray")
    os.environ.setdefault("RAY_AUTH_MODE", "disabled")
    tmp = tempfile.mkdtemp(prefix="ray", dir="/tmp")
    ray.init(num_cpus=2, include_dashboard=False, _temp_dir=tmp, log_to_driver=False)
    yield ray
    ray.shutdown()


def test_expand_grid_samples_and_seeds(sweep_file):
    spec = load_sweep(sweep_file)
    runs = expand(spec)
    assert len(runs) == 2 * 2 * 3
    # grid outer in file order, samples inner
    assert [p["model"] for p, _ in runs[:6]] == ["wrap"] * 6
    assert [p["speed_mps"] for p, _ in runs[:6]] == [8.0] * 3 + [14.0] * 3
    assert all(0.3 <= p["mu"] <= 0.8 and 1.5 <= p["ped_height_m"] <= 1.85 for p, _ in runs)
    assert all(p["n_mc"] == 3000 for p, _ in runs)
    # per-run seeds: SeedSequence(7) -> second child -> one grandchild per run index
    kids = np.random.SeedSequence(7).spawn(2)[1].spawn(12)
    assert [s for _, s in runs] == [int(k.generate_state(1, dtype=np.uint64)[0]) for k in kids]
    assert len({s for _, s in runs}) == 12
    assert expand(spec) == runs
    assert expand({**spec, "seed": 8}) != runs


def test_bad_sweep_files(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text('[grid]\nmu = 0.5\n')
    with pytest.raises(VidreconError, match="grid.mu"):
        load_sweep(p)
    p.write_text('[distributions]\nmu = { dist = "beta" }\n')
    with pytest.raises(VidreconError, match="distributions.mu"):
        load_sweep(p)
    p.write_text('[fixed]\nmu = 0.5\n[grid]\nmu = [0.4]\n')
    with pytest.raises(VidreconError, match="more than one"):
        load_sweep(p)
    with pytest.raises(VidreconError, match="not found"):
        run_sweep({"grid": {"x": [1]}}, tmp_path / "o", runner="vidrecon.nosuchmodule:f")


def test_serial_pool_ray_identical(sweep_file, tmp_path, ray_local):
    spec = load_sweep(sweep_file)
    a = run_sweep(spec, tmp_path / "serial", workers=1, progress=False, spec_path=sweep_file)
    b = run_sweep(spec, tmp_path / "pool", workers=2, progress=False, spec_path=sweep_file)
    c = run_sweep(spec, tmp_path / "ray", workers=2, ray_address="auto", progress=False, spec_path=sweep_file)
    assert (a["engine"], b["engine"], c["engine"]) == ("serial", "process pool (2 workers)", "ray (auto)")
    csv = (tmp_path / "serial" / "results.csv").read_bytes()
    assert csv == (tmp_path / "pool" / "results.csv").read_bytes()
    assert csv == (tmp_path / "ray" / "results.csv").read_bytes()
    lines = [ln for ln in csv.decode().splitlines() if not ln.startswith("#")]
    assert len(lines) == 13 and a["n_failed"] == 0
    header = lines[0].split(",")
    assert header[:2] == ["run", "seed"] and "throw_mean_m" in header and header[-1] == "error"
    # the results are physics, not noise: the wrap throw grows with speed for each sample
    rows = [dict(zip(header, ln.split(","))) for ln in lines[1:]]
    for i in range(3):
        assert float(rows[3 + i]["throw_mean_m"]) > float(rows[i]["throw_mean_m"])
    import pyarrow.parquet as pq

    t = pq.read_table(tmp_path / "ray" / "results.parquet")
    assert t.column("throw_mean_m").to_pylist() == [float(r["throw_mean_m"]) for r in rows]
    assert t.column("seed").to_pylist() == [int(r["seed"]) for r in rows]


def test_warm_pool_keeps_its_workers_across_batches():
    """A WarmPool runs several batches on the same two worker processes (spawned once), with the
    results of a serial run, in input order."""
    runs = [({"x": float(i)}, i) for i in range(6)]
    serial, eng = run_many("sweep_helpers:pid_runner", runs, workers=1, progress=False)
    assert eng == "serial"
    with WarmPool("sweep_helpers:pid_runner", 2) as pool:
        a, eng = run_many("sweep_helpers:pid_runner", runs, progress=False, pool=pool)
        b, _ = run_many("sweep_helpers:pid_runner", runs[:2], progress=False, pool=pool)
        with pytest.raises(VidreconError, match="the pool runs"):
            run_many("sweep_helpers:recording_runner", runs, progress=False, pool=pool)
    assert eng == "warm process pool (2 workers)"
    assert [r["value"] for r, _ in a] == [r["value"] for r, _ in serial] == [2.0 * i for i in range(6)]
    pids = {r["pid"] for r, _ in a + b}
    assert len(pids) <= 2 and os.getpid() not in pids


def test_failed_runs_are_recorded(tmp_path):
    spec = {"runner": "vidrecon.throw.sweeps:sweep_runner", "fixed": {"speed_mps": 10.0},
            "grid": {"model": ["wrap", "bogus"]}}
    s = run_sweep(spec, tmp_path, workers=1, progress=False)
    assert s["n_failed"] == 1 and s["failed_runs"] == [1]
    text = (tmp_path / "results.csv").read_text()
    assert "model must be 'wrap' or 'forward'" in text
    assert json.loads((tmp_path / "sweep.json").read_text())["n_failed"] == 1


def test_mcap_hook(tmp_path):
    spec = {"runner": "sweep_helpers:recording_runner", "grid": {"x": [1.0, 2.0, 3.0]}, "record": [2]}
    run_sweep(spec, tmp_path, workers=1, progress=False)
    from vidrecon.outputs import read_csv_rows

    rows = read_csv_rows(tmp_path / "results.csv")
    assert [r["mcap"] for r in rows] == ["", "", "mcap/run_00002.mcap"]
    assert [float(r["value"]) for r in rows] == [2.0, 4.0, 6.0]
    from mcap.reader import make_reader

    with open(tmp_path / "mcap" / "run_00002.mcap", "rb") as fh:
        msgs = [json.loads(m.data) for _, _, m in make_reader(fh).iter_messages()]
    assert msgs == [{"x": 3.0}]


def test_sweep_cli(sweep_file, tmp_path, capsys):
    rc = main(["sweep", str(sweep_file), "--out", str(tmp_path), "--workers", "1", "--no-progress"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert out["n_runs"] == 12 and out["engine"] == "serial"
    assert (tmp_path / "results.csv").exists() and (tmp_path / "sweep.json").exists()
