"""The track stage's crops round the vehicle's reference point (vidrecon.timing.FrameCrops) give motion's
duplicate-frame test the same image differences, bit for bit, as reading the frames again, and only the
boxes that do not fit in them are read from the frames (issue 26: the track span was decoded twice)."""
from types import SimpleNamespace

import numpy as np

from vidrecon.timing import DIFF_MIN_MARGIN_PX, FrameCrops, image_differences


class _Counted(list):
    """Frames in memory that count the reads of each frame."""

    def __init__(self, frames):
        super().__init__(frames)
        self.reads = []

    def __getitem__(self, k):
        self.reads.append(k)
        return super().__getitem__(k)


def _clip(n=60):
    """Noise frames with a bright square whose centre moves 2 px/frame, then 30 px/frame from frame 40 on
    (faster than the crops kept while it was slow allow for), the truth positions, and repeat 0's positions
    (off by up to 0.7 px, as the repeats' mean is from one repeat's)."""
    rng = np.random.default_rng(5)
    x = np.concatenate([100 + 2.0 * np.arange(40), 178 + 30.0 * np.arange(1, n - 39)])
    frames = []
    for k in range(n):
        im = (rng.random((240, 1400)) * 60).astype(np.uint8)
        u = int(round(x[k]))
        im[110:130, u - 10:u + 10] = 250
        frames.append(im)
    truth = {k: (float(x[k]), 120.0) for k in range(n)}
    rep0 = {k: (u + rng.uniform(-0.7, 0.7), v + rng.uniform(-0.7, 0.7)) for k, (u, v) in truth.items()}
    return frames, truth, rep0


def _crops(frames, rep0, lost=()):
    keep = FrameCrops("P0")
    run = SimpleNamespace(name="P0", run=0, shadow=False, out={}, vel=np.zeros(2))
    other = SimpleNamespace(name="P0", run=1, shadow=False, out={}, vel=np.zeros(2))  # another repeat: not kept
    for k, img in enumerate(frames):
        if k not in lost:
            run.out[k] = (*rep0[k], 1.0)
            if k:
                run.vel = np.subtract(rep0[k], rep0[k - 1])
        other.out[k] = (0.0, 0.0, 1.0)
        keep(k, img, [other, run])
    return keep


def test_crops_give_the_same_differences_and_spare_the_reads():
    frames, truth, rep0 = _clip()
    keep = _crops(frames, rep0, lost={20})
    assert sorted(keep.crops) == [k for k in range(60) if k != 20]
    margin = DIFF_MIN_MARGIN_PX
    plain = _Counted(frames)
    ref = image_differences(plain, truth, margin=margin)
    counted = _Counted(frames)
    got = image_differences(counted, truth, margin=margin, crops=keep.crops)
    assert np.array_equal(ref, got, equal_nan=True)  # bit for bit
    assert np.isfinite(ref[1:]).all() and ref[45] > ref[10] + 5  # real differences: more where it moves faster
    read = set(counted.reads) - {0}  # frame 0: the image size
    # from the frames: frame 20 (repeat 0 lost it: no crop) and frame 39, the last slow one, whose crop was
    # cut for 2 px/frame and does not hold the box reaching to frame 40's position 32 px on; every other box
    # from the crops (those from frame 40 on cut for the new speed)
    assert read == {20, 39}
    assert len(plain.reads) == 2 * 59 + 1


def test_the_crops_stop_at_their_memory_limit():
    frames, truth, rep0 = _clip()
    keep = FrameCrops("P0", max_mb=0.05)
    run = SimpleNamespace(name="P0", run=0, shadow=False, out={}, vel=np.zeros(2))
    for k, img in enumerate(frames):
        run.out[k] = (*rep0[k], 1.0)
        keep(k, img, [run])
    assert 0 < len(keep.crops) < len(frames)
    assert keep.nbytes < 0.05 * 2**20 + max(c[2].nbytes for c in keep.crops.values())
    got = image_differences(frames, truth, crops=keep.crops)
    assert np.array_equal(got, image_differences(frames, truth), equal_nan=True)
