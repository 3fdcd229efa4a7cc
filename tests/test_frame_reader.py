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


def _bframe_video(path, n=40, gop=20):
    """A smooth moving pattern with little noise: x264 uses B-frames (pyramid: some are not references)."""
    import av

    rng = np.random.default_rng(3)
    yy, xx = np.mgrid[0:48, 0:64]
    with av.open(str(path), "w", format="mp4") as out:
        s = out.add_stream("libx264", rate=Fraction(25))
        s.width, s.height, s.pix_fmt = 64, 48, "yuv420p"
        s.options = {"crf": "20", "bf": "3", "threads": "1", "g": str(gop)}
        for i in range(n):
            im = 100 + 60 * np.sin((xx + 1.5 * i) / 7.0) * np.cos(yy / 9.0) + rng.normal(0, 2, (48, 64))
            for p in s.encode(av.VideoFrame.from_ndarray(np.clip(im, 0, 255).astype(np.uint8), format="gray")):
                out.mux(p)
        for p in s.encode():
            out.mux(p)
    with av.open(str(path)) as c:
        order = [p.pts for p in c.demux(c.streams.video[0]) if p.size]
    assert order != sorted(order)  # B-frames: decode order is not display order
    return path


def test_sampled_frames_skip_the_unneeded_frames_and_match_the_sequential_decode(tmp_path, monkeypatch):
    """A sampled frame (keep="frame", Frames.peek; keep=False) is decoded from its keyframe without the
    non-reference frames shown before it (skip_frame NONREF: nothing is predicted from them): the same
    frames as a plain decode, in any order, mixed with ordinary reads (which decode every frame)."""
    path = _bframe_video(tmp_path / "bframes.mp4")
    ref, _ = decode_all(path)
    decoded = []
    plain = FrameReader._decode

    def counted(self):
        for fr in plain(self):
            decoded.append(fr.pts)
            yield fr

    monkeypatch.setattr(FrameReader, "_decode", counted)
    out = {}
    for keep in (True, "frame"):  # a frame late in the first GOP, from a fresh reader (frame 0 decoded at open)
        with FrameReader(path, cache_frames=4) as r:
            decoded.clear()
            assert np.array_equal(r.read(17, keep=keep), ref[17])
        out[keep] = len(decoded)
    assert out[True] >= 17 and out["frame"] <= 0.75 * out[True]  # the non-reference B-frames on the way skipped
    rng = np.random.default_rng(1)
    with FrameReader(path, cache_frames=4) as r:
        order = [(int(k), ("frame", False, True)[int(k) % 3]) for k in rng.permutation(40)]
        order += [(k, True) for k in range(40)] + [(k, "frame") for k in range(39, -1, -3)]
        for k, keep in order:
            assert np.array_equal(r.read(k, keep=keep), ref[k]), f"frame {k}, keep={keep}"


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


def _deep_folder(tmp_path, frames, encode, ext=".tif"):
    """Write 8-bit frames as 16-bit (or float) images through `encode(uint8) -> array`."""
    import cv2

    d = tmp_path / "deep"
    d.mkdir()
    for k, f in enumerate(frames):
        assert cv2.imwrite(str(d / f"img_{k:04d}{ext}"), encode(f))
    return d


def _grey_frames(n=5):
    rng = np.random.default_rng(7)
    frames = [(rng.random((24, 32)) * 255).astype(np.uint8) for _ in range(n)]
    frames[2][0, 0] = 255  # a full-scale sample somewhere in the sequence
    return frames


@pytest.mark.parametrize("name, encode, bits", [
    # a 12-bit high-speed camera exported right-aligned: OpenCV alone would keep 16 grey levels
    ("12-bit right-aligned", lambda f: (f.astype(np.uint16) << 4) | (f.astype(np.uint16) >> 4), 12),
    # left-aligned (MSB) or a true 16-bit image: OpenCV's own top-8-bits reduction gives the same
    ("16-bit left-aligned", lambda f: (f.astype(np.uint16) << 8) | f.astype(np.uint16), 16),
    # 8-bit data in 16-bit files: OpenCV alone reads them black
    ("8-bit in 16-bit files", lambda f: f.astype(np.uint16), 8),
])
def test_16bit_image_folders_read_as_the_8bit_data(tmp_path, name, encode, bits):
    from vidrecon.video import open_video

    frames = _grey_frames()
    folder = _deep_folder(tmp_path, frames, encode)
    v = open_video(folder, fps=1000.0)
    assert v.bit_depth == bits, name
    for k, f in enumerate(frames):
        assert np.array_equal(v.frames[k], f), f"{name}: frame {k}"
    bgr = FrameReader(folder).read(1, fmt="bgr24")  # the overlay's colour frames
    assert bgr.shape == (24, 32, 3) and all(np.array_equal(bgr[..., c], frames[1]) for c in range(3))


def test_16bit_colour_png_and_float_tiff_folders(tmp_path):
    import cv2

    frames = _grey_frames(3)
    rgb = _deep_folder(tmp_path, frames, lambda f: np.dstack([(f.astype(np.uint16) << 4)] * 3), ext=".png")
    r = FrameReader(rgb)
    assert r.bit_depth == 12
    assert np.abs(r.read(0).astype(int) - frames[0]).max() <= 1  # v * 16 * 255 / 4095
    d = tmp_path / "float"
    d.mkdir()
    for k, f in enumerate(frames):
        cv2.imwrite(str(d / f"f_{k}.tif"), f.astype(np.float32) / 255.0)
    assert np.array_equal(FrameReader(d).read(2), frames[2])
    cv2.imwrite(str(d / "f_9.tif"), np.full((24, 32), 3.0, np.float32))
    with pytest.raises(VidreconError, match=r"f_9\.tif: floating-point image with values above 1"):
        FrameReader(d).read(3)


def test_8bit_image_files_are_read_as_opencv_reads_them(tmp_path):
    """8-bit files keep OpenCV's own reading (a JPEG's grey comes from libjpeg's grey decoding)."""
    import cv2

    from vidrecon.video import read_image

    src = sorted((__import__("pathlib").Path(__file__).parent / "data/opencv-left").glob("*.jpg"))[0]
    assert np.array_equal(read_image(src), cv2.imread(str(src), cv2.IMREAD_GRAYSCALE))
    assert np.array_equal(read_image(src, "bgr24"), cv2.imread(str(src), cv2.IMREAD_COLOR))


def test_lens_board_photo_in_16bit_finds_the_same_corners(tmp_path):
    import cv2

    from vidrecon.calibrate.lens import read_gray

    src = sorted((__import__("pathlib").Path(__file__).parent / "data/opencv-left").glob("*.jpg"))[0]
    g = cv2.imread(str(src), cv2.IMREAD_GRAYSCALE)
    p = tmp_path / "board16.tif"
    cv2.imwrite(str(p), (g.astype(np.uint16) << 4) | (g.astype(np.uint16) >> 4))
    assert np.array_equal(read_gray(p), g)
