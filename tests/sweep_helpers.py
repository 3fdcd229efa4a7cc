"""Runners used by tests/test_sweep.py (importable by dotted path: tests/ is on sys.path under pytest)."""
import json


def recording_runner(params: dict, seed: int) -> dict:
    """Writes a one-message MCAP when the sweep asks for one (params["_mcap_path"])."""
    out = {"value": params["x"] * 2.0, "seed_mod_97": seed % 97}
    path = params.get("_mcap_path")
    if path:
        from mcap.writer import Writer

        with open(path, "wb") as fh:
            w = Writer(fh)
            w.start()
            sid = w.register_schema("x", "jsonschema", b'{"type": "object"}')
            cid = w.register_channel("/x", "json", sid)
            w.add_message(cid, log_time=0, data=json.dumps({"x": params["x"]}).encode(), publish_time=0)
            w.finish()
        out["mcap_path"] = path
    return out


def ishigami(params: dict, seed: int) -> dict:
    """Ishigami function (a = 7, b = 0.1) on [-pi, pi]^3: analytic Sobol indices (Ishigami and
    Homma 1990; Saltelli et al. 2008): S1 = 0.3139, 0.4424, 0; ST = 0.5576, 0.4424, 0.2437."""
    import math

    x1, x2, x3 = params["x1"], params["x2"], params["x3"]
    y = math.sin(x1) + 7.0 * math.sin(x2) ** 2 + 0.1 * x3 ** 4 * math.sin(x1)
    return {"y": y, "y_if_x1_pos": y if x1 > 0 else None}


def pid_runner(params: dict, seed: int) -> dict:
    """The worker's process id (which process ran the run) and 2 x."""
    import os

    return {"pid": os.getpid(), "value": params["x"] * 2.0}
