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
