"""Stage `simulate`: scenario (TOML) or case (case.json + the run's motion table) -> sim.json, sim.mcap.

Entry point (registered in vidrecon.stages):
  main(conf, scenario_or_case, out_dir, overrides=None) -> Path of sim.json
The public API (run_scenario, summary_scalars, ...) is vidrecon.simulate.run; the sweep adapter
is vidrecon.simulate.sweeps.sweep_runner.
"""
from __future__ import annotations

from pathlib import Path

from vidrecon.rundir import RunDir
from vidrecon.simulate import scenario as sc
from vidrecon.simulate.casefile import run_case
from vidrecon.simulate.run import run_scenario


def main(conf: dict | None, scenario_or_case, out_dir, overrides: dict | None = None) -> Path:
    """Stage entry. scenario_or_case: a scenario .toml or a case.json (then the motion table is
    out_dir/vehicle_motion.csv written by the motion stage). conf: [simulate] settings overriding
    the defaults and the scenario's [sim] table (None = none). Returns the path of sim.json."""
    p = Path(scenario_or_case)
    out_dir = Path(out_dir)
    if p.suffix.lower() == ".json":
        run_case(p, out_dir, conf, overrides)
    else:
        scn = sc.load_scenario_file(p)
        run_scenario(scn, out_dir, overrides, conf)
    return RunDir(out_dir).sim
