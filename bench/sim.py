"""Benchmark of `vidrecon simulate`: wall time per simulated second against the time step.

    PYTHONPATH=$PWD python bench/sim.py [--scenario pipelines/scenarios/shang2020_test01.toml] [--window 1.5]

Runs `window` seconds of reconstruction (from the first table row, i.e. the vehicle approaching,
impact, wrap, head-windscreen contact ...) for several time steps, after one warm-up run (numba
kernel load, model compile). Prints, per step: the loop's wall time, wall time per simulated
second, the growth ratio against the default step, and a few results to show convergence.
Target (issue 6): 1.5 s of reconstruction in <= 2 s wall at the default step.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from vidrecon.simulate import engine  # noqa: E402
from vidrecon.simulate import run as sim_run  # noqa: E402
from vidrecon.simulate import scenario as sc  # noqa: E402


def one(path, dt, window):
    over = {"sim.timestep_s": dt, "sim.max_time_s": window, "sim.duration_after_contact_s": 100.0,
            "sim.stop_at_rest": False, "sim.progress": False}
    t_all = time.perf_counter()
    c_all = time.process_time()
    res, conf = sim_run.prepare(sc.load_scenario_file(path), over)
    w, _, _ = sim_run.build_world(res, conf)
    table, _, _ = sim_run.synthetic_motion(res, w, None)
    t0 = time.perf_counter()
    run = engine.simulate(w, table, res, conf, progress=False)
    t_loop = time.perf_counter() - t0
    ev = engine.events(run, w, conf)
    inj = engine.injury_criteria(run, ev, conf)
    t_total = time.perf_counter() - t_all
    c_total = time.process_time() - c_all
    sim_s = run.n_steps * run.dt
    return {"dt": dt, "steps": run.n_steps, "sim_s": sim_s, "loop_s": t_loop, "total_s": t_total, "cpu_s": c_total,
            "head_vehicle_s": ev["head_vehicle_contact_s"], "hic15": (inj["whole"] or {}).get("hic15"),
            "forehead_z_end": float(run.series["forehead"][-1][2])}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenario", default=str(ROOT / "pipelines/scenarios/shang2020_test01.toml"))
    ap.add_argument("--window", type=float, default=1.5, help="simulated seconds per run")
    ap.add_argument("--steps", default="0.0005,0.00025,0.0001", help="time steps (s), comma separated")
    a = ap.parse_args()
    t = time.perf_counter()
    one(a.scenario, 0.00025, 0.05)  # warm-up: numba kernel load / compile, MuJoCo
    print(f"warm-up (kernel load/compile, first model): {time.perf_counter() - t:.2f} s")
    steps = [float(x) for x in a.steps.split(",")]
    rows = [one(a.scenario, dt, a.window) for dt in steps]
    base = next((r for r in rows if abs(r["dt"] - 0.00025) < 1e-12), rows[0])
    print(f"scenario {Path(a.scenario).name}, {a.window} s of reconstruction per run")
    print(f"{'dt_ms':>6} {'steps':>6} {'loop_s':>7} {'total_s':>7} {'wall/sim_s':>10} {'growth':>7} "
          f"{'head_veh_s':>10} {'HIC15':>8} {'forehead_z_end':>14}")
    for r in rows:
        per = r["loop_s"] / r["sim_s"]
        print(
            f"{r['dt'] * 1e3:6.3f} {r['steps']:6d} {r['loop_s']:7.3f} {r['total_s']:7.3f} {per:10.3f} "
            f"{per / (base['loop_s'] / base['sim_s']):7.2f} "
            f"{r['head_vehicle_s'] if r['head_vehicle_s'] is not None else float('nan'):10.4f} {r['hic15'] or 0:8.1f} "
            f"{r['forehead_z_end']:14.4f}"
        )
    ok = base["total_s"] <= 2.0
    print(f"default step {base['dt'] * 1e3:g} ms: {a.window} s reconstructed in {base['total_s']:.2f} s wall "
          f"(loop {base['loop_s']:.2f} s) -> target <= 2 s: {'met' if ok else 'NOT met'}")
    # on a shared machine the wall time depends on the load; the process CPU time is what one core needs
    print(f"process CPU time of that run: {base['cpu_s']:.2f} s (wall / CPU = {base['total_s'] / base['cpu_s']:.1f}: "
          f"{'an idle core' if base['total_s'] / base['cpu_s'] < 1.3 else 'the machine is loaded'}); "
          f"target <= 2 s on an idle core: {'met' if base['cpu_s'] <= 2.0 else 'NOT met'}")


if __name__ == "__main__":
    main()
