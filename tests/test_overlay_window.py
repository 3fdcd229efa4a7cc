"""overlay.mp4 and run.mcap's images cover the tracked window + 1 s of video time each side
(issue 26): the frame range, by the frames' times, and the decode of only that range."""
from __future__ import annotations

import numpy as np

from vidrecon.colour import display_frames
from vidrecon.report import overlay_range
from vidrecon.video import Video, frame_window


def test_frame_window_by_time():
    t = np.arange(1000) / 25.0  # 25 fps
    assert frame_window(t, [400, 500, 450], 1.0) == (375, 525)  # 25 frames = 1 s each side
    assert frame_window(t, [10, 990], 1.0) == (0, 999)  # clipped to the clip
    assert frame_window(t, [], 1.0) == (0, 999)  # nothing tracked: the whole clip
    irregular = np.r_[np.arange(100) / 250.0, 0.4 + np.arange(100) / 25.0]  # 250 fps then 25 fps
    lo, hi = frame_window(irregular, [100], 0.2)
    assert irregular[100] - irregular[lo] <= 0.2 + 1e-9 < irregular[100] - irregular[lo - 1]
    assert irregular[hi] - irregular[100] <= 0.2 + 1e-9 < irregular[hi + 1] - irregular[100]


def test_overlay_range_and_decode_of_the_window_only(monkeypatch):
    import vidrecon.video as video_mod

    # view c does not read during the shared pass: the pass waits GRACE_S for it before going on (120 s)
    monkeypatch.setattr(video_mod._Tee, "GRACE_S", 0.5)
    frames = [np.full((8, 8), k % 256, np.uint8) for k in range(300)]
    v = Video.from_frames(frames, fps=50.0)
    tracks = {"P0": {"frame": np.arange(120, 141)}, "head": {"frame": np.arange(130, 151)}}
    assert overlay_range(v, tracks, "window", 1.0) == (70, 200)
    assert overlay_range(v, tracks, "all", 1.0) == (0, 299)
    got = [(k, int(im[0, 0])) for k, im in display_frames(v, 70, 201)]
    assert got == [(k, k % 256) for k in range(70, 201)]
    # log and report share one decode of the window (Video.tee); a view asking for another range reads its own
    a, b, c = v.tee(3)
    it_a, it_b = a.iter_frames(70, 201), b.iter_frames(70, 201)
    ka, kb = [], []
    for (i, _), (j, _) in zip(it_a, it_b):
        ka.append(i)
        kb.append(j)
    assert ka == kb == list(range(70, 201))
    assert [k for k, _ in c.iter_frames(0, 5)] == list(range(5))
