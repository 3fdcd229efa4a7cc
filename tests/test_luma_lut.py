"""Grey frames from the luma plane (vidrecon.video.luma_lut): the same bytes as swscale's
`to_ndarray(format="gray")` for every pixel format and range the reader meets, or swscale itself."""
from fractions import Fraction

import av
import numpy as np
import pytest

from vidrecon.video import _luma, luma_lut, open_video, write_video

# (codec, pixel format, container): limited and full range, 4:2:0 / 4:2:2 / 4:4:4, grey, 10 bit
ENCODINGS = [
    ("libx264", "yuv420p", "mp4"),
    ("libx264", "yuv444p", "mp4"),
    ("mjpeg", "yuvj420p", "mov"),
    ("ffv1", "gray", "mkv"),
    ("ffv1", "yuv422p", "mkv"),
    ("mpeg4", "yuv420p", "avi"),
    ("libx264", "yuv420p10le", "mp4"),
]


def _clip(path, codec, pix, n=6, w=70, h=46):
    """Noise plus a ramp through every grey level, odd width (row padding in the planes)."""
    rng = np.random.default_rng(3)
    with av.open(str(path), "w") as out:
        s = out.add_stream(codec, rate=Fraction(25))
        s.width, s.height, s.pix_fmt = w, h, pix
        if codec == "mjpeg":
            s.options = {"qscale": "4"}
        for i in range(n):
            im = rng.integers(0, 256, (h, w, 3), np.uint8)
            im[:4] = np.linspace(0, 255, w).astype(np.uint8)[None, :, None]
            for p in s.encode(av.VideoFrame.from_ndarray(im, format="bgr24")):
                out.mux(p)
        for p in s.encode():
            out.mux(p)
    return path


@pytest.mark.parametrize("codec,pix,ext", ENCODINGS, ids=[e[1] + "-" + e[0] for e in ENCODINGS])
def test_grey_frames_are_swscale_bytes(tmp_path, codec, pix, ext):
    path = _clip(tmp_path / f"c.{ext}", codec, pix)
    with av.open(str(path)) as c:
        ref = [fr.to_ndarray(format="gray") for fr in c.decode(c.streams.video[0])]
    with av.open(str(path)) as c:
        fr = next(iter(c.decode(c.streams.video[0])))
        lut = luma_lut(fr)
        if pix.endswith("10le"):
            assert lut is None  # two bytes per luma sample: swscale converts
        else:
            assert lut is not None and np.array_equal(lut[_luma(fr)], ref[0])
            if pix.startswith("yuvj") or pix == "gray":
                assert np.array_equal(lut, np.arange(256))  # full range: grey is the luma
            else:
                assert lut[16] == 0 and lut[235] == 255  # limited range expanded
    v = open_video(path, fps=25.0)
    assert len(v) == len(ref)
    for k in range(len(ref)):
        got = v.frames[k]
        assert got.dtype == np.uint8 and got.shape == ref[k].shape and got.flags.writeable
        assert np.array_equal(got, ref[k]), k
    v.close()


def test_lut_follows_the_declared_range(tmp_path):
    """The table is swscale's for the frame's own range: the same stream declared full range gets
    the identity (swscale then copies the luma), and it reproduces that frame."""
    path = _clip(tmp_path / "c.mp4", "libx264", "yuv420p")
    with av.open(str(path)) as c:
        fr = next(iter(c.decode(c.streams.video[0])))
        fr.color_range = 2  # claims full range: swscale now copies the luma, the synthetic agrees
        lut = luma_lut(fr)
        assert lut is not None and np.array_equal(lut, np.arange(256))
        assert np.array_equal(lut[_luma(fr)], fr.to_ndarray(format="gray"))


def test_write_video_threads_are_reproducible(tmp_path):
    """x264 frame threads: a fixed count gives the same bytes every time (overlay.mp4 above 720p)."""
    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 256, (96, 128, 3), np.uint8) for _ in range(30)]
    a = write_video(tmp_path / "a.mp4", iter(frames), 25, crf=20, preset="veryfast", threads=2).read_bytes()
    b = write_video(tmp_path / "b.mp4", iter(frames), 25, crf=20, preset="veryfast", threads=2).read_bytes()
    assert a == b


@pytest.mark.parametrize("kw", [dict(preset="veryfast", threads=2, convert="opencv"), dict(convert="swscale"),
                                dict(convert="opencv", times_s=[0.0, 0.05, 0.07, 0.1, 0.2, 0.21, 0.3, 0.4, 0.45, 0.5])])
def test_write_video_one_frame_refilled_gives_the_bytes_of_fresh_frames(tmp_path, monkeypatch, kw):
    """write_video keeps one PyAV frame and overwrites it for every frame: the encoder (x264 on two
    frame threads, with its lookahead) must have copied each picture, so the file is the same bytes
    as when every frame gets a fresh PyAV frame; BGR and grey frames, an odd size (padded)."""
    from vidrecon import video

    rng = np.random.default_rng(1)
    base = rng.integers(0, 256, (47, 65, 3), np.uint8)
    frames = [np.roll(base, 3 * k, axis=1) for k in range(10)]
    grey = [f[..., 1].copy() for f in frames]
    got = [write_video(tmp_path / f"a{i}.mp4", iter(fr), 25, crf=20, **kw).read_bytes()
           for i, fr in enumerate((frames, grey))]
    real = video._refill
    monkeypatch.setattr(video, "_refill", lambda held, *a: (held.clear(), real(held, *a))[1])
    want = [write_video(tmp_path / f"b{i}.mp4", iter(fr), 25, crf=20, **kw).read_bytes()
            for i, fr in enumerate((frames, grey))]
    assert got == want and got[0] != got[1]
    with av.open(str(tmp_path / "a0.mp4")) as c:  # and every frame is its own picture, in order
        back = [f.to_ndarray(format="bgr24") for f in c.decode(c.streams.video[0])]
    assert len(back) == 10
    for k, im in enumerate(back):
        errs = [np.abs(im[:47, :65].astype(int) - f).mean() for f in frames]
        assert int(np.argmin(errs)) == k


def test_overlay_encoding_by_clip_size():
    from vidrecon.report import OVERLAY_LARGE_THREADS, OVERLAY_MEDIUM_MAX_FRAMES, overlay_encoding

    small = {"preset": "medium", "threads": 1, "convert": "swscale"}
    large = {"preset": "veryfast", "threads": OVERLAY_LARGE_THREADS, "convert": "opencv"}
    # the samples (1280x720, 160 and 40 frames): medium, one thread, swscale -- their overlay keeps its bytes
    assert overlay_encoding(1280, 720, 160) == overlay_encoding(1280, 720, 40) == small
    assert overlay_encoding(1280, 720, OVERLAY_MEDIUM_MAX_FRAMES + 1) == large  # a long 720p clip
    assert overlay_encoding(1920, 1080, 50) == overlay_encoding(1920, 1080) == large
    assert OVERLAY_LARGE_THREADS == 2  # fixed: the same bytes on every machine
    assert overlay_encoding(1920, 1080, 3000, "slow") == {"preset": "slow", "threads": 1, "convert": "swscale"}


def test_opencv_conversion_keeps_the_picture(tmp_path):
    """convert="opencv" (large overlays): decoded back, the frames are those swscale's conversion
    gives within a grey level or two on a smooth colour image with a drawn marker."""
    import cv2

    w, h = 128, 96
    yy, xx = np.mgrid[0:h, 0:w]
    frames = []
    for i in range(8):
        im = np.dstack([(xx * 2 + i) % 256, (yy * 2) % 256, np.full_like(xx, 90)]).astype(np.uint8)
        cv2.circle(im, (w // 2, h // 2), 10, (60, 230, 60), 1, cv2.LINE_AA)
        frames.append(im)
    a = write_video(tmp_path / "a.mp4", iter(frames), 25, crf=0, preset="veryfast", convert="opencv")
    b = write_video(tmp_path / "b.mp4", iter(frames), 25, crf=0, preset="veryfast", convert="swscale")

    def back(p):
        with av.open(str(p)) as c:
            return [fr.to_ndarray(format="bgr24").astype(int) for fr in c.decode(c.streams.video[0])]

    da, db = back(a), back(b)
    assert len(da) == len(db) == 8
    for x, y, ref in zip(da, db, frames):
        assert np.abs(x - ref).mean() <= np.abs(y - ref).mean() + 0.5  # as close to the drawn frame
        assert np.median(np.abs(x - y)) <= 2
    with pytest.raises(ValueError, match="convert"):
        write_video(tmp_path / "c.mp4", iter(frames), 25, convert="libyuv")


def test_image_differences_shared_by_the_stages_of_a_run(tmp_path, monkeypatch):
    """motion and diagnose's re-runs ask for the same track's image differences: one pass over the
    clip per track and margin on the run's shared Video, the same values every time."""
    from vidrecon import timing

    path = _clip(tmp_path / "c.mp4", "libx264", "yuv420p", n=12)
    v = open_video(path, fps=25.0)
    calls = []
    real = timing.image_differences
    monkeypatch.setattr(timing, "image_differences", lambda *a, **k: (calls.append(1), real(*a, **k))[1])
    d = {"frame": np.arange(12), "u": np.linspace(20, 40, 12), "v": np.full(12, 23.0)}
    conf = {"dup_ratio": 0.25}
    a = timing._find_duplicates(v, d, conf)
    b = timing._find_duplicates(v, d, conf)
    assert a == b and len(calls) == 1
    d2 = dict(d, u=d["u"] + 0.5)  # another track: computed anew
    timing._find_duplicates(v, d2, conf)
    assert len(calls) == 2
    f = v.fork()  # a second decoder of the same run shares the results
    timing._find_duplicates(f, d, conf)
    assert len(calls) == 2
    f.close()
    v.close()


def test_odd_frame_sizes_are_encoded(tmp_path):
    """A clip of odd width and height (crops, some camera exports) still gets its video: the last
    column and row are repeated once, the picture is unchanged."""
    yy, xx = np.mgrid[0:95, 0:127]
    frames = [np.dstack([2 * xx + i, 2 * yy, 255 - 2 * xx]).astype(np.uint8) for i in range(3)]
    out = write_video(tmp_path / "odd.mp4", iter(frames), 25, crf=0, preset="veryfast")
    with av.open(str(out)) as c:
        got = [fr.to_ndarray(format="bgr24") for fr in c.decode(c.streams.video[0])]
    assert len(got) == 3 and got[0].shape == (96, 128, 3)
    assert np.abs(got[1][:95, :127].astype(int) - frames[1]).mean() < 2.5
    assert np.array_equal(got[1][95, :127], got[1][94, :127])  # the repeated row
    g = [np.zeros((95, 127), np.uint8)] * 2
    write_video(tmp_path / "odd_grey.mp4", iter(g), 25)
    with pytest.raises(Exception, match="frame of 126x95"):
        write_video(tmp_path / "mixed.mp4", iter([frames[0], frames[1][:, :126]]), 25)


def test_limited_range_table_is_applied_as_scale_and_offset(tmp_path):
    """A limited-range table is a saturated scale and offset: applied by cv2.addWeighted (half the time of
    cv2.LUT), the same byte at every level and column; a table that is not linear keeps cv2.LUT."""
    from vidrecon.video import LinearLuma, linear_luma

    path = _clip(tmp_path / "c.mp4", "libx264", "yuv420p")
    with av.open(str(path)) as c:
        fr = next(iter(c.decode(c.streams.video[0])))
        lut = luma_lut(fr)
    lin = linear_luma(lut, (fr.height, fr.width))
    assert isinstance(lin, LinearLuma)
    levels = np.tile(np.arange(256, dtype=np.uint8), (3, 5))
    assert np.array_equal(lin(levels), lut[levels])
    bent = lut.copy()
    bent[100] += 1
    assert linear_luma(bent, (fr.height, fr.width)) is None
    v = open_video(path, fps=25.0)
    v.frames[0]
    assert any(isinstance(t, LinearLuma) for t in v._reader._luts.values())
    v.close()
