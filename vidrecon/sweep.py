"""Parameter sweeps: many runs of one model over grids and distributions of its parameters.

    vidrecon sweep SWEEPFILE --out DIR [--workers N] [--ray-address auto|local|ADDR] [--runner mod:fn]

A runner is any importable callable `runner(params: dict, seed: int) -> dict` returning scalar
results (numbers, strings, booleans); it is named by "dotted.module:function", e.g.
`vidrecon.throw.sweeps:sweep_runner` (seed 004 models) or `vidrecon.simulate:sweep_runner`
(the MuJoCo reconstruction). Runs execute serially (--workers 1), on a local process pool
(default), or on Ray (--ray-address). Per-run seeds come from numpy SeedSequence(sweep seed)
spawned per run index, and parameter draws are made up front in the driver, so the same sweep
file and seed give the same results.csv bytes on every engine.

Sweep file (TOML or JSON):

    runner = "vidrecon.throw.sweeps:sweep_runner"   # optional; --runner overrides
    seed = 0          # sweep seed
    samples = 1       # draws from [distributions] per grid point
    record = [0, 7]   # run indices asked to write an MCAP (runners that can: see below)
    [fixed]           # passed unchanged to every run
    n_mc = 200000
    [grid]            # cartesian product, in file order (outer = first key)
    model = ["wrap", "forward"]
    [distributions]   # one independent draw per run
    mu = { dist = "normal", mean = 0.561, sd = 0.101, min = 0.26, max = 0.86 }

Distributions: uniform {low, high}; normal {mean, sd, [min, max]} (truncated by inverse CDF);
lognormal {log_mean, log_sd}; choice {values}.

MCAP hook: for a recorded run the runner gets params["_mcap_path"] (an absolute path inside
DIR/mcap/); a runner that can record writes an MCAP there and returns it as "mcap_path". The
results table then has an "mcap" column (path relative to DIR). Keys starting with "_" are not
written to the results.

Outputs in DIR: results.csv (plain CSV, header then one row per run: run, seed, the parameters,
the results, error), results.parquet when pyarrow is installed, sweep.json (provenance, runner,
seeds, summary).
A run that raises is recorded with its error message; the others still run.
"""
from __future__ import annotations

import argparse
import concurrent.futures as cf
import csv
import importlib
import io
import itertools
import json
import math
import multiprocessing as mp
import os
import sys
from pathlib import Path

import numpy as np
from scipy import special
from tqdm import tqdm

from vidrecon import __version__
from vidrecon.config import load_toml
from vidrecon.errors import VidreconError
from vidrecon.outputs import atomic_path, provenance, read_json, write_bytes_atomic, write_json_atomic

DISTS = {"uniform": ("low", "high"), "normal": ("mean", "sd"), "lognormal": ("log_mean", "log_sd"),
         "choice": ("values",)}


# --- sweep specification ------------------------------------------------------------------------------

def load_sweep(path) -> dict:
    """Read a sweep file (.toml or .json) and check its structure."""
    path = Path(path)
    if not path.exists():
        raise VidreconError(f"{path}: sweep file not found")
    spec = read_json(path, "sweep file") if path.suffix.lower() == ".json" else load_toml(path)
    check_spec(spec, str(path))
    return spec


def check_spec(spec: dict, where: str = "sweep") -> None:
    known = {"runner", "seed", "samples", "record", "fixed", "grid", "distributions", "description"}
    for k in spec:
        if k not in known:
            raise VidreconError(f"{where}: {k}: unknown key (known: {', '.join(sorted(known))})")
    for table in ("fixed", "grid", "distributions"):
        if not isinstance(spec.get(table, {}), dict):
            raise VidreconError(f"{where}: [{table}] must be a table")
    for k, values in spec.get("grid", {}).items():
        if not isinstance(values, list) or not values:
            raise VidreconError(f"{where}: grid.{k}: must be a non-empty list of values")
    for k, d in spec.get("distributions", {}).items():
        if not isinstance(d, dict) or d.get("dist") not in DISTS:
            raise VidreconError(f"{where}: distributions.{k}: needs dist = one of {', '.join(DISTS)}")
        for need in DISTS[d["dist"]]:
            if need not in d:
                raise VidreconError(f"{where}: distributions.{k}: {d['dist']} needs '{need}'")
    names = [*spec.get("fixed", {}), *spec.get("grid", {}), *spec.get("distributions", {})]
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        raise VidreconError(f"{where}: parameter(s) {sorted(dup)} given in more than one of [fixed], [grid], "
                            "[distributions]")
    samples = spec.get("samples", 1)
    if not isinstance(samples, int) or samples < 1:
        raise VidreconError(f"{where}: samples: must be a positive integer, got {samples!r}")
    seed = spec.get("seed", 0)
    if not isinstance(seed, int) or seed < 0:
        raise VidreconError(f"{where}: seed: must be a non-negative integer, got {seed!r}")


def _draw(rng, d: dict, n: int) -> list:
    kind = d["dist"]
    if kind == "uniform":
        return list(d["low"] + (d["high"] - d["low"]) * rng.random(n))
    if kind == "normal":
        mean, sd = d["mean"], d["sd"]
        lo, hi = d.get("min", -math.inf), d.get("max", math.inf)
        a, b = special.ndtr((lo - mean) / sd), special.ndtr((hi - mean) / sd)
        return list(mean + sd * special.ndtri(a + (b - a) * rng.random(n)))
    if kind == "lognormal":
        return list(np.exp(d["log_mean"] + d["log_sd"] * rng.standard_normal(n)))
    values = d["values"]
    return [values[i] for i in rng.integers(0, len(values), n)]


def expand(spec: dict) -> list[tuple[dict, int]]:
    """The runs of a sweep: [(params, seed)], in run-index order (deterministic)."""
    fixed = dict(spec.get("fixed", {}))
    grid = spec.get("grid", {})
    dists = spec.get("distributions", {})
    samples = int(spec.get("samples", 1))
    points = [dict(zip(grid, combo)) for combo in itertools.product(*grid.values())] if grid else [{}]
    n = len(points) * samples
    param_ss, run_ss = np.random.SeedSequence(int(spec.get("seed", 0))).spawn(2)
    rng = np.random.default_rng(param_ss)
    draws = {k: [_py(x) for x in _draw(rng, d, n)] for k, d in dists.items()}
    seeds = [int(c.generate_state(1, dtype=np.uint64)[0]) for c in run_ss.spawn(n)]
    runs = []
    for i in range(n):
        p = {**fixed, **points[i // samples], **{k: v[i] for k, v in draws.items()}}
        runs.append((p, seeds[i]))
    return runs


def _py(x):
    """numpy scalar -> plain Python (so params pickle/serialise identically everywhere)."""
    return x.item() if isinstance(x, np.generic) else x


# --- running --------------------------------------------------------------------------------------------

_RUNNERS: dict = {}


def load_runner(path: str):
    """Import "package.module:function" (or "package.module.function")."""
    if path in _RUNNERS:
        return _RUNNERS[path]
    mod, sep, fn = path.partition(":")
    if not sep:
        mod, _, fn = path.rpartition(".")
    if not mod or not fn:
        raise VidreconError(f"--runner: {path!r} is not 'dotted.module:function'")
    try:
        module = importlib.import_module(mod)
    except ModuleNotFoundError as e:
        raise VidreconError(f"--runner: module {mod!r} not found ({e})") from None
    if not hasattr(module, fn):
        raise VidreconError(f"--runner: {mod!r} has no {fn!r}")
    obj = getattr(module, fn)
    if not callable(obj):
        raise VidreconError(f"--runner: {path!r} is not callable")
    _RUNNERS[path] = obj
    return obj


def run_one(runner_path: str, params: dict, seed: int) -> tuple[dict, str]:
    """One run: (results, error message or ""). Executed in a worker (pool or Ray) or inline."""
    runner = load_runner(runner_path)
    try:
        res = runner(dict(params), int(seed))
        if not isinstance(res, dict):
            raise TypeError(f"runner returned {type(res).__name__}, not a dict")
        out = {}
        for k, v in res.items():
            v = _py(v)
            if not (v is None or isinstance(v, (bool, int, float, str))):
                raise TypeError(f"result {k!r} is a {type(v).__name__}, not a scalar")
            out[str(k)] = v
        return out, ""
    except Exception as e:  # recorded per run; the sweep goes on
        return {}, f"{type(e).__name__}: {e}"


def _progress(total, enabled):
    return tqdm(total=total, desc="sweep", unit="run", file=sys.stderr, disable=not enabled, dynamic_ncols=True)


def _run_serial(runner_path, runs, progress):
    out = []
    with _progress(len(runs), progress) as bar:
        for p, s in runs:
            out.append(run_one(runner_path, p, s))
            bar.update(1)
    return out


THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def _run_pool(runner_path, runs, workers, progress):
    out = [None] * len(runs)
    # spawn: workers start from a clean interpreter (safe when the driver holds threads, e.g. an
    # initialised Ray) with single-threaded BLAS/OpenMP unless the user set otherwise (N workers
    # x N BLAS threads oversubscribe the cores; Ray does the same for its workers)
    saved = {k: os.environ.get(k) for k in THREAD_VARS}
    for k in THREAD_VARS:
        os.environ.setdefault(k, "1")
    try:
        with cf.ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as ex:
            futs = {ex.submit(run_one, runner_path, p, s): i for i, (p, s) in enumerate(runs)}
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
            with _progress(len(runs), progress) as bar:
                for f in cf.as_completed(futs):
                    out[futs[f]] = f.result()
                    bar.update(1)
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    return out


def _warm_worker(runner_path: str, preload: tuple) -> None:
    """Pool initializer: import the runner and the modules it will need once per worker."""
    load_runner(runner_path)
    for mod in preload:
        importlib.import_module(mod)


class WarmPool:
    """A process pool kept across several run_many calls (pool=): each worker is spawned once,
    imports the runner and `preload` modules in its initializer, and stays warm for every later
    batch (a pool per batch costs an interpreter start, the imports and the first-run compile per
    worker each time). Use as a context manager; close() shuts the workers down."""

    def __init__(self, runner_path: str, workers: int, preload=()):
        load_runner(runner_path)
        self.runner_path, self.workers = runner_path, int(workers)
        # single-threaded BLAS/OpenMP in the workers (as _run_pool), restored on close
        self._saved = {k: os.environ.get(k) for k in THREAD_VARS}
        for k in THREAD_VARS:
            os.environ.setdefault(k, "1")
        self._ex = cf.ProcessPoolExecutor(max_workers=self.workers, mp_context=mp.get_context("spawn"),
                                          initializer=_warm_worker, initargs=(runner_path, tuple(preload)))

    def run(self, runs, progress: bool = False) -> list[tuple[dict, str]]:
        out = [None] * len(runs)
        futs = {self._ex.submit(run_one, self.runner_path, p, s): i for i, (p, s) in enumerate(runs)}
        with _progress(len(runs), progress) as bar:
            for f in cf.as_completed(futs):
                out[futs[f]] = f.result()
                bar.update(1)
        return out

    def close(self) -> None:
        if self._ex is not None:
            self._ex.shutdown(wait=True, cancel_futures=True)
            self._ex = None
            for k, v in self._saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _ray_init(address: str, workers: int | None):
    # lazy import: Ray only with --ray-address
    import ray

    if ray.is_initialized():
        return ray
    kw = {"include_dashboard": False, "log_to_driver": False}
    if address == "local":
        ray.init(num_cpus=workers or os.cpu_count(), **kw)
    else:
        try:
            ray.init(address=address, **kw)
        except ConnectionError as e:
            raise VidreconError(
                f"--ray-address {address}: no Ray cluster reachable ({e}); start one with `ray start --head` "
                "or use --ray-address local"
            ) from None
    return ray


def _run_ray(runner_path, runs, address, workers, progress):
    ray = _ray_init(address, workers)
    remote = ray.remote(num_cpus=1)(run_one)
    refs = [remote.remote(runner_path, p, s) for p, s in runs]
    index = {r: i for i, r in enumerate(refs)}
    out = [None] * len(runs)
    pending = list(refs)
    with _progress(len(runs), progress) as bar:
        while pending:
            done, pending = ray.wait(pending, num_returns=1, timeout=None)
            for r in done:
                out[index[r]] = ray.get(r)
            bar.update(len(done))
    return out


def run_many(runner_path: str, runs: list[tuple[dict, int]], workers: int | None = None, ray_address: str | None = None,
             progress: bool = True, pool: WarmPool | None = None) -> tuple[list[tuple[dict, str]], str]:
    """Run explicit (params, seed) pairs on the serial / pool / Ray engine (as run_sweep does).
    pool: a WarmPool of this runner, used instead of a new process pool (its workers stay warm).
    Returns ([(results, error message or "")] in input order, engine description)."""
    load_runner(runner_path)
    workers = workers or os.cpu_count() or 1
    if ray_address:
        return _run_ray(runner_path, runs, ray_address, workers, progress), f"ray ({ray_address})"
    if pool is not None:
        if pool.runner_path != runner_path:
            raise VidreconError(f"run_many: the pool runs {pool.runner_path}, not {runner_path}")
        return pool.run(runs, progress), f"warm process pool ({pool.workers} workers)"
    if workers == 1 or len(runs) == 1:
        return _run_serial(runner_path, runs, progress), "serial"
    return _run_pool(runner_path, runs, workers, progress), f"process pool ({workers} workers)"


# --- results --------------------------------------------------------------------------------------------

def _cell(v) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ("nan" if math.isnan(v) else ("inf" if v > 0 else "-inf"))
    return str(v)


def table(runs, results, record_rel: dict, with_mcap: bool = False) -> tuple[list[str], list[list]]:
    """Header and rows (python values) of the results table, in run order."""
    pnames = []
    for p, _ in runs:
        for k in p:
            if not k.startswith("_") and k not in pnames:
                pnames.append(k)
    rnames = []
    for res, _ in results:
        for k in res:
            if k != "mcap_path" and not k.startswith("_") and k not in rnames:
                rnames.append(k)
    clash = set(pnames) & set(rnames)
    header = ["run", "seed", *pnames, *(f"result_{k}" if k in clash else k for k in rnames)]
    if with_mcap:
        header.append("mcap")
    header.append("error")
    rows = []
    for i, ((p, seed), (res, err)) in enumerate(zip(runs, results)):
        row = [i, seed, *(p.get(k) for k in pnames), *(res.get(k) for k in rnames)]
        if with_mcap:
            row.append(record_rel.get(i, ""))
        row.append(err)
        rows.append(row)
    return header, rows


def _write_parquet(path: Path, header, rows) -> bool:
    try:
        # lazy import: pyarrow only for a parquet table
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        return False
    cols = {}
    for j, name in enumerate(header):
        vals = [r[j] for r in rows]
        kinds = {type(v) for v in vals if v is not None}
        if name == "seed":
            arr = pa.array(vals, type=pa.uint64())
        elif kinds <= {int}:
            arr = pa.array(vals, type=pa.int64())
        elif kinds <= {int, float}:
            arr = pa.array([None if v is None else float(v) for v in vals], type=pa.float64())
        elif kinds <= {bool}:
            arr = pa.array(vals, type=pa.bool_())
        else:
            arr = pa.array([None if v is None else _cell(v) for v in vals], type=pa.string())
        cols[name] = arr
    with atomic_path(path) as tmp:
        pq.write_table(pa.table(cols), tmp)
    return True


def run_sweep(spec: dict, out_dir, runner: str | None = None, workers: int | None = None,
              ray_address: str | None = None,
              progress: bool = True, spec_path=None) -> dict:
    """Run every run of `spec`, write DIR/results.csv (+ .parquet) and DIR/sweep.json; return the summary."""
    check_spec(spec)
    runner_path = runner or spec.get("runner")
    if not runner_path:
        raise VidreconError("sweep: no runner: give --runner dotted.module:function or runner = ... in the sweep file")
    load_runner(runner_path)  # fail early, in the driver, on a bad path
    out_dir = Path(out_dir)
    runs = expand(spec)
    record = sorted(set(spec.get("record", [])))
    bad = [i for i in record if not (isinstance(i, int) and 0 <= i < len(runs))]
    if bad:
        raise VidreconError(f"sweep: record: run indices {bad} outside 0..{len(runs) - 1}")
    mcap_dir = out_dir / "mcap"
    for i in record:
        mcap_dir.mkdir(parents=True, exist_ok=True)
        runs[i][0]["_mcap_path"] = str((mcap_dir / f"run_{i:05d}.mcap").resolve())
    workers = workers or os.cpu_count() or 1
    if ray_address:
        engine = f"ray ({ray_address})"
        results = _run_ray(runner_path, runs, ray_address, workers, progress)
    elif workers == 1:
        engine = "serial"
        results = _run_serial(runner_path, runs, progress)
    else:
        engine = f"process pool ({workers} workers)"
        results = _run_pool(runner_path, runs, workers, progress)

    record_rel, missing = {}, []
    for i in record:
        written = results[i][0].get("mcap_path")
        if written and Path(written).exists():
            record_rel[i] = os.path.relpath(written, out_dir)
        else:
            missing.append(i)
    if missing:
        print(f"vidrecon sweep: runner {runner_path} wrote no MCAP for recorded run(s) {missing}", file=sys.stderr)

    header, rows = table(runs, results, record_rel, bool(record))
    prov = provenance({"sweep": spec_path} if spec_path else {})
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    w.writerows([[_cell(v) for v in r] for r in rows])
    csv_path = write_bytes_atomic(out_dir / "results.csv", buf.getvalue().encode())
    outputs = {"csv": csv_path.name}
    if _write_parquet(out_dir / "results.parquet", header, rows):
        outputs["parquet"] = "results.parquet"
    failed = [i for i, (_, e) in enumerate(results) if e]
    summary = {
        "provenance": prov,
        "runner": runner_path,
        "seed": int(spec.get("seed", 0)),
        "per_run_seeds": "numpy SeedSequence(sweep seed).spawn(2)[1].spawn(n_runs)",
        "tool": f"vidrecon {__version__}",
        "n_runs": len(runs),
        "n_failed": len(failed),
        "failed_runs": failed[:100],
        "engine": engine,
        "outputs": outputs,
        "mcap": {"requested": record, "written": {str(k): v for k, v in record_rel.items()}, "missing": missing},
        "spec": spec,
    }
    write_json_atomic(out_dir / "sweep.json", summary)
    return summary


# --- CLI --------------------------------------------------------------------------------------------------

def register(subparsers) -> None:
    sp = subparsers.add_parser(
        "sweep",  # its one-line help: vidrecon.cli.HELP
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sp.add_argument("sweepfile", help="sweep file (.toml or .json)")
    sp.add_argument("--out", required=True, help="output folder")
    sp.add_argument("--workers", type=int, help="parallel workers (default: all cores; 1 = serial, in-process)")
    sp.add_argument("--ray-address", metavar="ADDR",
                    help="run on Ray: 'auto' (running cluster), 'local' (start one here), or host:port / "
                         "ray://host:port")
    sp.add_argument("--runner", metavar="MODULE:FN", help="runner callable (overrides the sweep file's runner)")
    sp.add_argument("--no-progress", action="store_true", help="no progress bar")
    sp.set_defaults(func=_cli)


def _cli(args) -> int:
    if args.workers is not None and args.workers < 1:
        raise VidreconError(f"--workers: must be >= 1, got {args.workers}")
    spec = load_sweep(args.sweepfile)
    s = run_sweep(spec, args.out, args.runner, args.workers, args.ray_address, not args.no_progress, args.sweepfile)
    print(json.dumps({k: s[k] for k in ("runner", "n_runs", "n_failed", "engine", "outputs")}))
    return 1 if s["n_failed"] else 0
