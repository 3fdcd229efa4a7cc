"""FrameReader (random access to single frames) gives exactly the frames a plain sequential decode gives."""
from fractions import Fraction

import numpy as np
import pytest

from vidrecon.errors import VidreconError
from vidrecon.video import FrameReader


def decode_all(path):
    """Every frame, grey, by one plain sequential PyAV decode (the reference), and frame times (s)."""
    import av

    with av.open(str(path)) as c:
        frames = [(f.to_ndarray(format="gray"), f.time) for f in c.decode(c.streams.video[0])]
    return [f for f, _ in frames], np.array([t for _, t in frames])


def _gop_video(path, n=40, gop=7):
    """Noise frames with a moving bar, short GOP and B-frames: seeking has to be right."""
    import av

    rng = np.random.default_rng(3)
    with av.open(str(path), "w", format="mp4") as out:
        s = out.add_stream("libx264", rate=Fraction(25))
        s.width, s.height, s.pix_fmt, s.thread_count, s.gop_size = 64, 48, "yuv420p", 1, gop
        s.options = {"crf": "20", "bf": "3", "threads": "1"}
        for i in range(n):
            im = (rng.random((48, 64)) * 255).astype(np.uint8)
            im[:, (3 * i) % 64] = 255
            for p in s.encode(av.VideoFrame.from_ndarray(im, format="gray")):
                out.mux(p)
        for p in s.encode():
            out.mux(p)
    return path


def test_random_access_matches_sequential_decode(tmp_path):
    path = _gop_video(tmp_path / "gop.mp4")
    ref, times = decode_all(path)
    rng = np.random.default_rng(0)
    with FrameReader(path, cache_frames=4) as r:
        assert len(r) == len(ref) == 40
        assert r.size == (64, 48)
        assert np.array_equal(r.times_s, times)
        assert len(r._keys) > 3  # several keyframes: real seeks happen
        order = list(rng.permutation(40)) + list(range(40)) + list(range(39, -1, -1))
        for k in order:
            assert np.array_equal(r.read(int(k)), ref[k]), f"frame {k}"
            assert len(r._cache) <= 4
        bgr = r.read(17, "bgr24")
        assert bgr.shape == (48, 64, 3)
        assert abs(float(bgr.mean(axis=2).mean()) - float(ref[17].mean())) < 3
        with pytest.raises(VidreconError, match="out of range"):
            r.read(40)


def test_image_folder(tmp_path):
    import cv2

    for k in range(3):
        cv2.imwrite(str(tmp_path / f"img_{k + 8}.png"), np.full((5, 7), 10 * k, np.uint8))
    r = FrameReader(tmp_path)
    assert len(r) == 3 and r.size == (7, 5)
    assert [int(r.read(k)[0, 0]) for k in (2, 0, 1)] == [20, 0, 10]  # natural order: 8, 9, 10


@pytest.mark.parametrize("fmt,ext", [("mp4", "mp4"), ("matroska", "mkv")])
def test_packets_sharing_one_timestamp(tmp_path, fmt, ext):
    """A broken export whose packets all carry pts 0 (the mp4 muxer then declares 300 fps): its
    timestamps and rate are not used. Without a case fps: one error naming the file, the cause
    and the fix (before: "frame 0 could not be decoded"); with one: every frame, in decode order,
    evenly spaced at that rate."""
    import av

    from vidrecon.video import open_video

    good = _gop_video(tmp_path / "good.mp4", n=20, gop=5)
    bad = tmp_path / f"zero.{ext}"
    with av.open(str(good)) as src, av.open(str(bad), "w", format=fmt) as out:
        ist = src.streams.video[0]
        ost = out.add_stream_from_template(ist)
        for pkt in src.demux(ist):
            if pkt.size:
                pkt.pts, pkt.dts, pkt.stream = 0, 0, ost
                out.mux(pkt)
    ref, _ = decode_all(bad)
    with pytest.raises(VidreconError, match=r"zero\.\w+: 20 video packets carry only 1 distinct timestamp.*set 'fps'"):
        open_video(bad)
    v = open_video(bad, fps=50.0)
    assert len(v) == len(ref) == 20 and v.fps == 50.0
    assert np.allclose(v.times_s, np.arange(20) / 50.0)
    for k in (7, 0, 19, 3, 4):
        assert np.array_equal(v.frames[k], ref[k]), k
    v.close()


def test_display_rotation_is_reported_and_warned(tmp_path):
    """A phone clip stored landscape with a 90 deg display matrix: frames are read as stored (the
    picker shows them so), the rotation is reported, and calibrate warns that picks read off a
    player that rotates are in other coordinates."""
    import json
    import shutil
    from pathlib import Path

    import av

    from vidrecon import calibrate
    from vidrecon.rundir import RunDir
    from vidrecon.video import open_video

    src = Path(__file__).resolve().parents[1] / "samples" / "cctv"
    d = tmp_path / "case"
    shutil.copytree(src, d)
    with av.open(str(src / "video.mp4")) as ic, av.open(str(d / "rot.mp4"), "w") as out:
        ist = ic.streams.video[0]
        ost = out.add_stream_from_template(ist)
        ost.set_display_rotation(90)
        for pkt in ic.demux(ist):
            if pkt.size:
                pkt.stream = ost
                out.mux(pkt)
    case = json.loads((d / "case.json").read_text())
    case["video"] = "rot.mp4"
    (d / "case.json").write_text(json.dumps(case))
    stored, _ = decode_all(src / "video.mp4")
    v = open_video(d / "rot.mp4")
    assert v.rotation_deg == 90 and v.size == (stored[0].shape[1], stored[0].shape[0])
    assert np.array_equal(v.frames[3], stored[3])
    calibrate.main(None, d / "case.json", tmp_path / "out", video=v)
    warns = RunDir(tmp_path / "out").read_calibration()["warnings"]
    assert any("rotate it by 90 deg" in w and "stored-frame coordinates" in w for w in warns)
    v.close()
    plain = open_video(src / "video.mp4")
    assert plain.rotation_deg == 0
    plain.close()
