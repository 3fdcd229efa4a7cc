"""vidrecon.video.fix_malloc_threshold: frame-sized buffers get their own mappings (issue 26).

glibc raises its mmap threshold to the size of each large block freed; afterwards a frame-sized
array is cut from the heap (where freed frames pile up between small blocks: `run` on 3000 1080p
frames peaked at 2.2 GiB). Each case runs in a fresh interpreter (the setting is per process)."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

PROBE = textwrap.dedent("""
    import json, sys
    import numpy as np
    from vidrecon import video

    def mapping(addr):
        with open("/proc/self/maps") as fh:
            for line in fh:
                parts = line.split()
                lo, hi = (int(x, 16) for x in parts[0].split("-"))
                if lo <= addr < hi:
                    return parts[5] if len(parts) > 5 else "", hi - lo
        return None, 0

    big = np.ones(6 * 2**20, np.uint8)  # a BGR-frame-sized block: glibc mmaps it ...
    del big  # ... and, freeing it, raises its mmap threshold to 6 MiB
    if sys.argv[1] == "fix":
        video.fix_malloc_threshold()
    frame = np.ones((1080, 1920), np.uint8)  # a 1080p grey frame (2 MiB)
    name, size = mapping(frame.ctypes.data)
    print(json.dumps({"name": name, "size": size}))
""")


def _probe(mode, env_extra=None):
    env = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_")}
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    env.update(env_extra or {})
    out = subprocess.run([sys.executable, "-c", PROBE, mode], capture_output=True, text=True, env=env, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc malloc and /proc/self/maps")
def test_frame_after_a_freed_large_block_gets_its_own_mapping():
    before = _probe("none")
    if before["name"] != "[heap]":
        pytest.skip(f"this C library does not move the threshold as glibc does ({before})")
    after = _probe("fix")
    assert after["name"] == ""  # an anonymous mapping of its own, unmapped when the frame is freed
    assert 1080 * 1920 <= after["size"] < 1080 * 1920 + 2**20


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc malloc and /proc/self/maps")
def test_user_setting_in_the_environment_is_kept():
    if _probe("none")["name"] != "[heap]":
        pytest.skip("this C library does not move the threshold as glibc does")
    # the user's own (dynamic-threshold-disabling) setting is left alone: 8 MiB keeps the frame on the heap
    got = _probe("fix", {"MALLOC_MMAP_THRESHOLD_": str(8 * 2**20)})
    assert got["name"] == "[heap]"


def test_threshold_fixed_from_the_log_report_pass_not_at_opening(tmp_path, monkeypatch):
    """A large clip's mmap threshold is fixed when `run` reaches the pass over every frame (log +
    report), not when the clip is opened: calibrate, track, motion keep glibc's own threshold."""
    from vidrecon import pipeline
    from vidrecon import stages as registry
    from vidrecon import video

    seen = []
    monkeypatch.setattr(video, "_MALLOC_FIXED", False)
    monkeypatch.setattr(video, "LARGE_CLIP_PIXEL_FRAMES", 0)  # the 40-frame CCTV sample counts as large
    monkeypatch.setattr(pipeline, "fix_malloc_threshold", lambda: seen.append("fix"))
    monkeypatch.setattr(registry, "run_stage", lambda name, *a, **k: (seen.append(name), tmp_path / name)[1])
    case = ROOT / "samples/cctv/case.json"
    pipeline.run(case, tmp_path, stages=("calibrate", "track", "log", "report"), quiet=True)
    assert seen == ["calibrate", "track", "fix", "log", "report"]
    assert video._MALLOC_FIXED is False  # opening the clip did not fix it
    seen.clear()
    monkeypatch.setattr(video, "LARGE_CLIP_PIXEL_FRAMES", 10**12)  # a small clip: never
    pipeline.run(case, tmp_path, stages=("calibrate", "log", "report"), quiet=True)
    assert seen == ["calibrate", "log", "report"]
