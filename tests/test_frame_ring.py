"""FrameRing: one decode shared by several readers (the tracking repeats' processes) gives each
reader exactly the frames its own decoder gives, decodes each frame once for readers that keep
up, and neither loses frames nor hangs for a reader that goes backwards or never reads (issue 26)."""
import pickle
import threading

import numpy as np

from tests.test_frame_reader import _gop_video, decode_all
from vidrecon import video as vmod
from vidrecon.video import FrameRing, open_video


def _read(frames, order, out):
    out[:] = [np.array(frames[k]) for k in order]
    frames.close()


def _read_all(ring, readers, orders):
    """Each reader reads its order in a thread of its own; the frames each got and the ring's misses
    (the ring is closed)."""
    got = [[] for _ in readers]
    threads = [threading.Thread(target=_read, args=(r, o, g)) for r, o, g in zip(readers, orders, got)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    misses = ring.misses()
    ring.close()
    return got, misses


def test_readers_get_the_decoders_frames_from_one_decode(tmp_path):
    path = _gop_video(tmp_path / "gop.mp4", n=40, gop=7)
    ref, _ = decode_all(path)
    with open_video(path) as v:
        ring = FrameRing(v.frames.source(), 3, ref[0].shape, slots=4).start()
        fwd = [k for k in range(1, 40) for k in (k, k - 1)]  # as a forward pass reads: frame k, then k - 1
        back = list(range(39, -1, -1))  # a backward pass: not in the ring, decoded by the reader itself
        orders = [fwd, fwd[:30] + back, fwd]
        # reader 2 as a worker process gets it (pickled: the shared memory, not the decoding process's frames)
        readers = [ring.reader(0, v.frames), ring.reader(1), pickle.loads(pickle.dumps(ring.reader(2)))]
        assert readers[2].ring._local is None and readers[0].ring._local is not None
        got, misses = _read_all(ring, readers, orders)
    for o, g in zip(orders, got):
        assert len(g) == len(o)
        for k, im in zip(o, g):
            assert np.array_equal(im, ref[k]), f"frame {k}"
    assert misses[0] == misses[2] == 0  # forward readers: every frame from the shared decode
    assert misses[1] == 38  # the backward pass: 39, 38 still from the ring (forward), 37..0 from its own decoder


def test_a_reader_that_never_reads_holds_nobody_up(tmp_path, monkeypatch):
    monkeypatch.setattr(vmod, "RING_START_S", 0.5)
    path = _gop_video(tmp_path / "gop.mp4", n=30, gop=7)
    ref, _ = decode_all(path)
    with open_video(path) as v:
        ring = FrameRing(v.frames.source(), 2, ref[0].shape, slots=3).start()
        got = []
        t = threading.Thread(target=_read, args=(ring.reader(0, v.frames), list(range(30)), got))
        t.start()
        t.join(30)
        alive = t.is_alive()
        misses = ring.misses()
        ring.close()
    assert not alive
    assert all(np.array_equal(im, ref[k]) for k, im in enumerate(got)) and len(got) == 30
    assert misses == [0, 0]  # reader 1 was left behind after RING_START_S; reader 0 still read the ring


def test_the_decode_starts_at_the_readers_first_frame(tmp_path):
    """Points picked late in the clip: the shared decode starts at their frame (no frames before it
    decoded for nobody), and the readers still get every frame from it."""
    path = _gop_video(tmp_path / "gop.mp4", n=30, gop=7)
    ref, _ = decode_all(path)
    with open_video(path) as v:
        ring = FrameRing(v.frames.source(), 2, ref[0].shape, slots=3, first=12).start()
        order = [k for k in range(13, 30) for k in (k, k - 1)]
        readers = [ring.reader(0, v.frames), pickle.loads(pickle.dumps(ring.reader(1)))]
        got, misses = _read_all(ring, readers, [order, order])
    for g in got:
        assert len(g) == len(order) and all(np.array_equal(im, ref[k]) for k, im in zip(order, g))
    assert misses == [0, 0]


def test_a_worker_reuses_its_copies_only_when_nobody_holds_them(tmp_path):
    """A reader in another process copies each frame out of the ring into a buffer of its own pool
    (no fresh frame-sized mapping per frame); a frame the caller still holds (a run's last image) is
    never overwritten by a later copy."""
    path = _gop_video(tmp_path / "gop.mp4", n=40, gop=7)
    ref, _ = decode_all(path)
    with open_video(path) as v:
        ring = FrameRing(v.frames.source(), 2, ref[0].shape, slots=4).start()
        fwd = [k for k in range(1, 40) for k in (k, k - 1)]
        r0, r1 = ring.reader(0, v.frames), pickle.loads(pickle.dumps(ring.reader(1)))
        t = threading.Thread(target=_read, args=(r0, fwd, []))
        t.start()
        held, pool = {}, None
        for k in fwd:
            im = r1[k]
            if k % 5 == 0:
                held[k] = im  # kept without a copy
        pool = len(r1._pool)
        r1.close()
        t.join(60)
        misses = ring.misses()
        ring.close()
    assert misses == [0, 0]
    assert all(np.array_equal(im, ref[k]) for k, im in held.items())  # not overwritten by later frames
    assert pool <= len(held) + 3  # the rest reused: the pass holds frames k and k - 1 only


def test_the_decoder_computes_each_frames_stats_once_for_all_readers(tmp_path):
    """FrameRing `stats` (the tracker's grey-level quantiles): computed by the decoder once per frame,
    handed to every reader with the frame, the same numbers as computed from the frame itself."""
    from vidrecon.tracker import EXPOSURE_QUANTILES, _grey_quantiles

    path = _gop_video(tmp_path / "gop.mp4", n=30, gop=7)
    ref, _ = decode_all(path)
    calls = []

    def stats(im):
        calls.append(1)
        return _grey_quantiles(im)

    with open_video(path) as v:
        ring = FrameRing(v.frames.source(), 2, ref[0].shape, slots=4, stats=stats,
                         stats_len=len(EXPOSURE_QUANTILES)).start()
        r0, r1 = ring.reader(0, v.frames), pickle.loads(pickle.dumps(ring.reader(1)))
        got = {0: [], 1: []}

        def read(r, i):
            for k in range(30):
                r[k]
                got[i].append(r.stats(k))
            r.close()

        t = threading.Thread(target=read, args=(r0, 0))
        t.start()
        read(r1, 1)
        t.join(60)
        ring.close()
    assert len(calls) == 30  # once per frame, not once per reader
    for i in (0, 1):
        assert all(q is not None and np.array_equal(q, _grey_quantiles(ref[k])) for k, q in enumerate(got[i]))
