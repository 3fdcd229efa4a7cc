"""Fuzzing videos and output folders through the public entry point (`vidrecon calibrate`):
truncated, byte-flipped, spliced, zero-frame, empty and non-video files, folders of broken images,
and output folders that cannot be written.

Each run returns 0 with a complete calibration.json, or 2 with ONE stderr line naming the video or
folder, and then no calibration.json (and no half-written temp file). Never a traceback.
"""
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.conftest import ROOT
from vidrecon.cli import main as cli


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    """The first 8 frames of the CCTV sample (the reference points are picked in frame 0)."""
    from vidrecon.video import open_video, write_video

    d = tmp_path_factory.mktemp("vfuzz")
    v = open_video(ROOT / "samples/cctv/video.mp4", max_frames=8)
    write_video(d / "good.mp4", v.frames, 25.0, crf=28)
    case = json.loads((ROOT / "samples/cctv/case.json").read_text())
    return d, (d / "good.mp4").read_bytes(), case


def _run(capsys, d, case, video_name, out):
    doc = dict(case, video=video_name)
    (d / "case.json").write_text(json.dumps(doc))
    capsys.readouterr()
    rc = cli(["calibrate", str(d / "case.json"), "--out", str(out)])
    err = capsys.readouterr().err
    return rc, err


def _check(rc, err, out, name):
    lines = [ln for ln in err.splitlines() if ln.startswith("vidrecon: error")]
    assert "Traceback" not in err
    if rc == 0:
        cal = json.loads((out / "calibration.json").read_text())
        assert cal["camera"]["fx"] > 0
        return "ok"
    assert rc == 2, err
    assert len(lines) == 1, err
    assert name in lines[0], lines[0]
    assert not (out / "calibration.json").exists()
    assert not list(out.glob(".*.part")) if out.is_dir() else True
    return "refused"


@st.composite
def corruption(draw, n):
    kind = draw(st.sampled_from(["truncate", "flip", "zero_block", "splice", "drop_block"]))
    a = draw(st.integers(0, n - 1))
    return kind, a, draw(st.integers(1, 4000)), draw(st.integers(0, 255)), draw(st.integers(1, 40))


def test_corrupt_videos(base, capsys, tmp_path):
    d, good, case = base
    seen = {"ok": 0, "refused": 0}

    @settings(max_examples=56, deadline=None, derandomize=True, database=None, suppress_health_check=list(HealthCheck))
    @given(corruption(len(good)))
    def one(c):
        kind, a, length, byte, count = c
        b = bytearray(good)
        rng = np.random.default_rng(a)
        if kind == "truncate":
            b = b[:a]
        elif kind == "flip":
            for i in rng.integers(0, len(b), count):
                b[i] = (b[i] + byte) % 256
        elif kind == "zero_block":
            b[a:a + length] = bytes(len(b[a:a + length]))
        elif kind == "splice":
            b = b[:a] + b[min(len(b), a + length):]
        else:  # a block of random bytes inserted
            b = b[:a] + bytearray(rng.integers(0, 256, length, dtype=np.uint8).tobytes()) + b[a:]
        name = f"bad_{kind}_{a}_{length}.mp4"
        (d / name).write_bytes(bytes(b))
        out = tmp_path / name
        rc, err = _run(capsys, d, case, name, out)
        seen[_check(rc, err, out, name)] += 1

    one()
    print(f"corrupt videos through vidrecon calibrate: {seen}")
    assert seen["refused"] >= 10 and sum(seen.values()) >= 50, seen


def _zero_frame_mp4(path):
    import av

    with av.open(str(path), "w", format="mp4") as out:
        s = out.add_stream("libx264", rate=25)
        s.width, s.height, s.pix_fmt = 64, 48, "yuv420p"
    return path


@pytest.mark.parametrize("make", ["zero_frame", "empty", "text", "audio_only", "dir_empty", "dir_broken_png",
                                  "dir_zero_byte", "missing"])
def test_degenerate_videos(base, capsys, tmp_path, make):
    d, good, case = base
    name = f"v_{make}.mp4" if not make.startswith("dir") else f"v_{make}"
    p = d / name
    if p.is_dir():
        shutil.rmtree(p)
    elif p.exists():
        p.unlink()
    if make == "zero_frame":
        _zero_frame_mp4(p)
    elif make == "empty":
        p.write_bytes(b"")
    elif make == "text":
        p.write_text("not a video\n" * 10)
    elif make == "audio_only":
        import av

        with av.open(str(p), "w", format="mp4") as out:
            s = out.add_stream("aac", rate=8000)
            frame = av.AudioFrame.from_ndarray(np.zeros((1, 1024), np.float32), format="fltp", layout="mono")
            frame.sample_rate = 8000
            for pkt in s.encode(frame):
                out.mux(pkt)
            for pkt in s.encode():
                out.mux(pkt)
    elif make.startswith("dir"):
        p.mkdir()
        if make == "dir_broken_png":
            (p / "000.png").write_bytes(b"\x89PNG\r\n\x1a\n broken")
        elif make == "dir_zero_byte":
            (p / "000.png").write_bytes(b"")
            (p / "001.png").write_bytes(b"")
        case = dict(case, fps=25.0)
    out = tmp_path / "out"
    rc, err = _run(capsys, d, case, name, out)
    assert _check(rc, err, out, name) == "refused"


@pytest.mark.parametrize("where", ["file", "under_file", "proc"])
def test_unwritable_output_folder(base, capsys, tmp_path, where):
    d, good, case = base
    if where == "file":
        out = tmp_path / "taken"
        out.write_text("x")
    elif where == "under_file":
        (tmp_path / "f").write_text("x")
        out = tmp_path / "f" / "sub"
    else:
        out = Path("/proc/vidrecon-cannot-write-here")
    rc, err = _run(capsys, d, case, "good.mp4", out)
    lines = [ln for ln in err.splitlines() if ln.startswith("vidrecon: error")]
    assert rc == 2 and len(lines) == 1 and "Traceback" not in err, err
    assert str(out) in lines[0] or str(out.parent) in lines[0], lines[0]
