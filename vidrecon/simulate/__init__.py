"""MuJoCo reconstruction of a vehicle-pedestrian collision (stage `simulate`).

Prescribed vehicle (profile -> geoms, driven by the motion table), scaled 15-segment pedestrian,
explicit force-deformation contacts, key events, HIC15/HIC36/BrIC, throw distance. See
docs/simulate.md. Public API: vidrecon.simulate.run; stage entry: vidrecon.simulate.stage.main.
"""
from vidrecon.simulate.run import run_scenario, summary_scalars
from vidrecon.simulate.stage import main
from vidrecon.simulate.sweeps import sweep_runner

__all__ = ["main", "run_scenario", "sweep_runner", "summary_scalars"]
