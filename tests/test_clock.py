"""One clock: frame times come from vidrecon.clock.Clock only, and a clip whose first timestamp is
not 0 gives the same speeds and diagnosis as the original."""

import ast
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from vidrecon.clock import Clock

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "vidrecon"

# rate-like names: dividing by one of these turns frame numbers into times (or gives an interval)
RATE = ("fps", "rate_hz", "frame_rate")
TIMES = {"t", "ts", "tt", "times", "times_s", "stamps", "stamps_s"}
# the few places that may do it, each once, and why (vidrecon/ path, what the check reports)
ALLOWED = {
    ("uncertainty.py", "median(diff(t))"): "the fit's own sample spacing, for the slow tracking error's "
                                           "correlation time",
    ("effects/unexplained.py", "median(diff(t))"): "a residual series' own sample spacing, for its highest "
                                                   "test frequency",
    ("timing.py", "multiplication by dt_n"): "re-timing itself (retime_samples builds the re-timed clock)",
    ("diagnose.py", "division by fps_final"): "a ratio of two frame rates scaling a speed (model averaging over "
                                              "alternatives that imply other rates), not a frame time",
    ("video.py", "division by container_fps"): "the reader's raw container time of a decoded frame without one",
}


def _name(node):
    """Terminal name of a Name / Attribute / Subscript with a string key ('fps', 't', ...)."""
    if isinstance(node, ast.Name):
        return node.id
    if isinstance(node, ast.Attribute):
        return node.attr
    if isinstance(node, ast.Subscript) and isinstance(node.slice, ast.Constant) and isinstance(node.slice.value, str):
        return node.slice.value
    if isinstance(node, ast.Call) and isinstance(node.func, (ast.Name, ast.Attribute)) and _name(node.func) == "float":
        return _name(node.args[0]) if node.args else None
    if isinstance(node, ast.BinOp):  # (fps or container_fps)
        return _name(node.left)
    if isinstance(node, ast.BoolOp):
        return next((n for n in map(_name, node.values) if n), None)
    return None


def _call(node, name):
    return isinstance(node, ast.Call) and _name(node.func) == name


def clock_violations(source: str) -> list:
    """(line, what) for each place that works out a frame time or rate itself: a division by a
    rate (`k / fps`, `1.0 / fps`), a multiplication by the frame interval (`k * dt_frame`), or a
    median spacing of times (`np.median(np.diff(t))`)."""
    out = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.BinOp) and isinstance(node.op, ast.Div):
            n = _name(node.right)
            if n and any(r in n for r in RATE):
                out.append((node.lineno, f"division by {n}"))
        if isinstance(node, ast.BinOp) and isinstance(node.op, ast.Mult):
            for side, other in ((node.left, node.right), (node.right, node.left)):
                n = _name(side)
                if n in ("dt_frame", "frame_interval_s", "dt_n") and not isinstance(other, ast.Constant):
                    out.append((node.lineno, f"multiplication by {n}"))  # (1.5 x the interval: a tolerance)
        if _call(node, "median") and node.args and _call(node.args[0], "diff") and node.args[0].args:
            n = _name(node.args[0].args[0])
            if n in TIMES:
                out.append((node.lineno, f"median(diff({n}))"))
    return out


def test_no_module_recomputes_frame_times():
    """Outside vidrecon/clock.py no module divides by a frame rate, multiplies by the frame interval
    or takes the median spacing of times: they ask the Clock (video.clock, timing.clock, ctx.clock)."""
    found, allowed = [], dict.fromkeys(ALLOWED, 0)
    for p in sorted(PKG.rglob("*.py")):
        rel = p.relative_to(PKG).as_posix()
        if rel == "clock.py":
            continue
        for line, what in clock_violations(p.read_text()):
            if (rel, what) in allowed and not allowed[(rel, what)]:
                allowed[(rel, what)] += 1
                continue
            found.append(f"vidrecon/{rel}:{line}: {what}")
    assert not found, "frame times worked out outside vidrecon/clock.py (ask the Clock):\n" + "\n".join(found)


def test_the_check_finds_recomputation():
    """The check above is real: each pattern it forbids is found."""
    bad = ("t = d['frame'] / case.fps\n"
           "dt = 1.0 / float(fps)\n"
           "t = np.arange(n) / (fps or container_fps)\n"
           "t = ks * ctx.dt_frame\n"
           "dt = float(np.median(np.diff(d['t'])))\n"
           "r = self.fps_used / c\n"  # a rate divided by a factor is fine
           "keep = t > t0 + 1.5 * dt_frame\n")  # so is a tolerance of 1.5 frame intervals
    assert [ln for ln, _ in clock_violations(bad)] == [1, 2, 3, 4, 5]


def test_clock_semantics():
    """t = 0 at the first frame whatever the first timestamp; a declared fps rescales the
    container's timestamps (keeping their spacing); no timestamps: evenly at the fps."""
    stamps = 10.0 + np.array([0, 1, 2, 4, 5]) / 25.0  # a dropped frame between 2 and 3
    c = Clock.from_stamps(stamps, 25.0)
    assert c.offset_s == 10.0 and c.fps == 25.0
    np.testing.assert_allclose(c.times_s, [0, 0.04, 0.08, 0.16, 0.2], atol=1e-12)
    assert c.frame_interval_s == pytest.approx(0.04) and c.rate_hz == pytest.approx(25.0)
    hs = Clock.from_stamps(stamps, 25.0, fps=250.0)  # a high-speed clip in a 25 fps container
    np.testing.assert_allclose(hs.times_s, c.times_s / 10, atol=1e-12)
    assert hs.fps == 250.0 and hs.container_fps == 25.0
    assert np.array_equal(c.with_fps(250.0).times_s, hs.times_s)  # as re-opening with the case's fps
    ev = Clock.from_stamps(np.full(4, np.nan), 30.0, fps=60.0)
    np.testing.assert_allclose(ev.times_s, np.arange(4) / 60.0)
    assert c.time_of_frame(2.5) == pytest.approx(0.12) and c.impact_s(3) == pytest.approx(0.16)
    assert c.impact_s(None) is None and not c.in_clip(5) and c.in_clip(4)
    rt = c.retimed([0, 0.04, 0.04, 0.12, 0.16], duplicates=[2])
    assert rt.duplicates == (2,) and rt.frame_interval_s == c.frame_interval_s  # nominal kept


def _remux(src: Path, dst: Path, offset_s: float):
    """Copy the packets of `src` into `dst` with every timestamp moved by offset_s (no re-encode)."""
    import av

    with av.open(str(src)) as i, av.open(str(dst), "w") as o:
        s = i.streams.video[0]
        t = o.add_stream_from_template(s)
        off = int(round(offset_s / s.time_base))
        for p in i.demux(s):
            if p.size == 0:
                continue
            p.pts += off
            if p.dts is not None:
                p.dts += off
            p.stream = t
            o.mux(p)


def _numbers(doc, skip=("provenance",)):
    """Flattened {path: number} of a JSON document (provenance left out: paths and hashes differ)."""
    out = {}

    def walk(x, path):
        if isinstance(x, dict):
            for k, v in x.items():
                if k not in skip:
                    walk(v, f"{path}/{k}")
        elif isinstance(x, list):
            for i, v in enumerate(x):
                walk(v, f"{path}[{i}]")
        elif isinstance(x, (int, float)) and not isinstance(x, bool):
            out[path] = float(x)
        else:
            out[path] = x
    walk(doc, "")
    return out


def _assert_same(a: dict, b: dict, what: str):
    na, nb = _numbers(a), _numbers(b)
    assert na.keys() == nb.keys(), f"{what}: keys differ: {sorted(set(na) ^ set(nb))[:10]}"
    for k in na:
        if isinstance(na[k], float):
            assert nb[k] == pytest.approx(na[k], rel=1e-9, abs=1e-12), f"{what}{k}"
        elif "/" in str(na[k]) or "\\" in str(na[k]):
            continue  # a path of the run folder
        else:
            assert na[k] == nb[k], f"{what}{k}"


@pytest.mark.parametrize("sample", ["cctv", "staged"])
def test_first_timestamp_offset_changes_nothing(sample, request, tmp_path):
    """The sample re-muxed so that its first frame is at 10.0 s (same packets, same spacing) gives
    the same motion, speed (at impact / at t, and its 95 % interval) and diagnosis as the original."""
    from vidrecon.pipeline import run
    from vidrecon.video import open_video

    base = request.getfixturevalue(f"{sample}_run")
    src = ROOT / "samples" / sample
    _remux(src / "video.mp4", tmp_path / "video.mp4", 10.0)
    shutil.copy(src / "case.json", tmp_path / "case.json")
    v = open_video(tmp_path / "video.mp4", json.loads((src / "case.json").read_text()).get("fps"))
    v0 = open_video(src / "video.mp4", json.loads((src / "case.json").read_text()).get("fps"))
    assert v.clock.offset_s == pytest.approx(10.0) and v0.clock.offset_s == 0.0
    np.testing.assert_allclose(v.times_s, v0.times_s, rtol=0, atol=1e-9)
    out = tmp_path / "run"
    stages = ("calibrate", "track", "motion", "diagnose")  # motion writes speed.json for a case without a vehicle
    run(tmp_path / "case.json", out, stages=stages, quiet=True)
    for f in ("calibration.json", "motion.json", "speed.json", "diagnosis.json"):
        assert (base / f).exists() or f == "speed.json", f"{sample}_run wrote no {f}"
        if (base / f).exists():
            _assert_same(json.loads((base / f).read_text()), json.loads((out / f).read_text()), f"{sample} {f}")
    m0, m1 = (json.loads((d / "motion.json").read_text()) for d in (base, out))
    key = "speed_at_impact_mps" if "speed_at_impact_mps" in m0 else "speed_mps"
    print(f"{sample}: {key} {m0[key]!r} (first pts 0) vs {m1[key]!r} (first pts 10 s)")
    assert m1[key] == pytest.approx(m0[key], rel=1e-9)
