"""Reading frames and their timestamps from a video file (PyAV) or a folder of numbered images.

Frames are decoded on demand, never the whole clip at once: `open_video` indexes the file (demux
only: packet timestamps and keyframes, no decoding) and returns a `Video` whose `frames` is a lazy
sequence. Reading frame k seeks to the keyframe at or before it and decodes forward; decoded frames
are kept in a cache bounded in MiB, so reading in increasing order decodes every frame once and
reading backwards decodes each keyframe interval about once per cache-full of frames. Memory is
flat in the clip length: a 3000-frame 1080p clip needs what a 100-frame one needs.
"""
from __future__ import annotations

import bisect
import contextlib
import ctypes
import itertools
import os
import queue
import re
import sys
import threading
import time
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import cv2
import numpy as np

from vidrecon.clock import Clock
from vidrecon.errors import VidreconError

IMAGE_EXT = {".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp", ".pgm"}
CACHE_MB = 64  # decoded frames kept per open video (MiB): ~70 720p or ~30 1080p grey frames


def _natural_key(p: Path):
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", p.name)]


def _image_files(path: Path):
    files = sorted((p for p in path.iterdir() if p.suffix.lower() in IMAGE_EXT), key=_natural_key)
    if not files:
        raise VidreconError(f"{path}: folder holds no images ({', '.join(sorted(IMAGE_EXT))})")
    return files


IMAGE_BIT_DEPTHS = (8, 10, 12, 14, 16)


def image_bit_depth(im: np.ndarray) -> int:
    """Effective bit depth of an image's integer samples: the smallest of 8, 10, 12, 14, 16 bits that
    holds its largest value (a 12-bit high-speed camera's data written right-aligned into 16-bit TIFFs
    is 12; left-aligned, or a true 16-bit image, 16)."""
    m = int(im.max()) if im.size else 0
    return next((b for b in IMAGE_BIT_DEPTHS if m < 2**b), 16)


def read_image(path, fmt: str = "gray", bits: int | None = None) -> np.ndarray:
    """One image file as uint8 grey (H, W) (fmt="gray") or BGR (H, W, 3) (fmt="bgr24").

    8-bit files are read as OpenCV reads them (IMREAD_GRAYSCALE / IMREAD_COLOR). Deeper files (16-bit
    TIFF or PNG from a 10-16 bit camera) are scaled by 255 / (2^bits - 1) and clipped, `bits` = the
    sequence's effective depth (sequence_bit_depth; default: this image's own, image_bit_depth):
    OpenCV's own reduction keeps the top 8 of 16 bits, which leaves 12-bit data written right-aligned
    into 16-bit files 16 grey levels (and 8-bit data in 16-bit files black). Floating-point images must
    lie in [0, 1]."""
    path = Path(path)
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED) if bits != 0 else None
    if bits == 0 or (raw is not None and raw.dtype == np.uint8):  # 8-bit files: as OpenCV reads them
        im = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE if fmt == "gray" else cv2.IMREAD_COLOR)
        if im is None:
            raise VidreconError(f"{path}: not a readable image")
        return im
    if raw is None:
        raise VidreconError(f"{path}: not a readable image")
    if raw.ndim == 3 and raw.shape[2] == 4:
        raw = raw[..., :3]  # alpha is not an image
    if raw.dtype.kind == "f":
        if raw.size and float(np.nanmax(raw)) > 1.0:
            raise VidreconError(f"{path}: floating-point image with values above 1 (export it as 8- or 16-bit)")
        scale = 255.0
    elif raw.dtype.kind in "ui":
        scale = 255.0 / (2 ** (bits or image_bit_depth(raw)) - 1)
    else:
        raise VidreconError(f"{path}: unsupported image sample type {raw.dtype}")
    im = np.clip(np.rint(np.nan_to_num(raw.astype(np.float32)) * scale), 0, 255).astype(np.uint8)
    if fmt == "gray" and im.ndim == 3:
        return cv2.cvtColor(im, cv2.COLOR_BGR2GRAY)
    if fmt != "gray" and im.ndim == 2:
        return cv2.cvtColor(im, cv2.COLOR_GRAY2BGR)
    return im


def sequence_bit_depth(files) -> int:
    """Bit depth for read_image over a folder of images, from its first, middle and last file: 0 for
    8-bit files (read as OpenCV reads them), else the largest effective depth of their samples (8-16;
    one scale for the whole sequence, so that grey levels do not change from frame to frame)."""
    depth = 0
    for f in dict.fromkeys((files[0], files[len(files) // 2], files[-1])):
        raw = cv2.imread(str(f), cv2.IMREAD_UNCHANGED)
        if raw is None:
            raise VidreconError(f"{f}: not a readable image")
        if raw.dtype.kind in "ui" and raw.dtype != np.uint8:
            depth = max(depth, image_bit_depth(raw[..., :3] if raw.ndim == 3 else raw))
        elif raw.dtype.kind == "f":
            depth = max(depth, 8)  # floating point in [0, 1]: scaled by 255 in read_image
    return depth


# glibc's malloc serves a block of at least its mmap threshold (128 KiB at start) by its own mmap,
# handed back to the system when freed; but every such block freed raises the threshold to the
# block's size (up to 32 MiB), and from then on frame-sized buffers (decoded frames, BGR overlay
# frames, their YUV copies for x264) are cut from the heap, between small long-lived blocks that keep
# it from shrinking. With x264's frame threads encoding the drawn overlay this grew the heap by
# ~1-1.6 MiB per frame: `run` on 3000 frames of 1920x1080 peaked at 2.2 GiB in log + report (issue 26;
# docs/performance.md). A fixed threshold (mallopt) keeps such buffers on their own mappings.
MMAP_THRESHOLD_B = 512 * 1024  # below a 1280x720 grey frame (900 KiB), above small arrays
M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3  # glibc's mallopt parameters (malloc.h)
_MALLOC_FIXED = False
# the threshold is fixed only for a clip beyond the overlay's small-clip limit (report.OVERLAY_MEDIUM_*:
# 400 frames of 1280x720): each frame-sized buffer on its own mapping costs page faults (~8 ms a 1080p
# frame drawn and encoded; +1.5 s system time on samples/staged), and a small clip's heap stays small;
# and only from the pass whose heap grew (log + report, vidrecon.pipeline; write_video on x264 frame
# threads), not from the clip's opening: calibrate, track and motion kept a flat heap with glibc's own
# threshold and spent ~14 % more CPU under the fixed one (docs/performance.md)
LARGE_CLIP_PIXEL_FRAMES = 400 * 1280 * 720


def large_clip(n_frames: int, width: int, height: int) -> bool:
    """Whether a clip is beyond the overlay's small-clip limit (LARGE_CLIP_PIXEL_FRAMES)."""
    return n_frames * width * height > LARGE_CLIP_PIXEL_FRAMES


def fix_malloc_threshold():
    """Fix glibc's mmap threshold at MMAP_THRESHOLD_B (and its trim threshold at twice that, glibc's
    own ratio) for this process, once; nothing on other C libraries or when the user set
    MALLOC_MMAP_THRESHOLD_ / MALLOC_TRIM_THRESHOLD_ in the environment. Changes where memory comes
    from, not what is computed."""
    global _MALLOC_FIXED
    if _MALLOC_FIXED:
        return
    _MALLOC_FIXED = True
    if os.environ.get("MALLOC_MMAP_THRESHOLD_") or os.environ.get("MALLOC_TRIM_THRESHOLD_"):
        return
    try:
        libc = ctypes.CDLL("libc.so.6")
        libc.mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD_B)
        libc.mallopt(M_TRIM_THRESHOLD, 2 * MMAP_THRESHOLD_B)
    except (OSError, AttributeError):  # not glibc
        pass


def _trim_heap():
    """Return freed heap memory to the OS (glibc keeps freed frame-sized blocks otherwise)."""
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):  # not glibc
        pass


# 8-bit pixel formats whose plane 0 is the luma, one byte per pixel (swscale's grey is a per-level
# map of it: a range expansion for limited-range video, the identity for full range)
LUMA_FORMATS = frozenset({"yuv420p", "yuvj420p", "yuv422p", "yuvj422p", "yuv444p", "yuvj444p", "yuv440p",
                          "yuvj440p", "yuv411p", "yuv410p", "nv12", "nv21", "gray"})


_IDENTITY = np.arange(256, dtype=np.uint8)


def _luma(fr) -> np.ndarray:
    """Plane 0 of a decoded frame as an (H, W) uint8 view (no copy)."""
    p = fr.planes[0]
    return np.frombuffer(p, np.uint8).reshape(p.height, p.line_size)[:, : fr.width]


def luma_lut(fr):
    """The grey levels swscale's `to_ndarray(format="gray")` gives for each luma level of frames
    like `fr` (same pixel format, range, colour space and size), as a (256,) uint8 table, or None
    when that conversion is not a per-level map of plane 0 or does not reproduce `fr` bit for bit.
    Found by converting a synthetic frame of the same kind whose luma runs through every level at
    every column phase, then checked on `fr` itself."""
    # lazy import: PyAV (~0.15 s) only where frames are decoded or encoded
    import av

    name = fr.format.name
    if name not in LUMA_FORMATS or fr.width < 16 or fr.height < 2:
        return None
    try:
        syn = av.VideoFrame(fr.width, fr.height, name)
        for attr in ("color_range", "colorspace"):
            setattr(syn, attr, getattr(fr, attr))
        for k, plane in enumerate(syn.planes):
            rows, stride = plane.height, plane.line_size
            if k == 0:
                buf = ((np.arange(rows)[:, None] * 7 + np.arange(stride)[None, :]) % 256).astype(np.uint8)
            else:
                buf = np.full((rows, stride), 128, np.uint8)
            plane.update(buf.tobytes())
        y = _luma(syn)
        g = syn.to_ndarray(format="gray")
        lut = np.zeros(256, np.uint8)
        lut[y.ravel()] = g.ravel()
        if not np.array_equal(lut[y], g) or len(np.unique(y)) != 256:
            return None
        if not np.array_equal(lut[_luma(fr)], fr.to_ndarray(format="gray")):
            return None
        return lut
    except (ValueError, TypeError, AttributeError, av.error.FFmpegError):
        return None



class LinearLuma:
    """A luma table (luma_lut) that is a scale and offset, saturated: grey = cv2.addWeighted(y, alpha, y, 0,
    beta), ~0.7 instead of ~1.4 ms a 720p frame for cv2.LUT (limited-range luma: alpha = 255/219, beta =
    -16 alpha; no level lands within 1/146 of a rounding tie, so float rounding never decides a level)."""

    def __init__(self, alpha: float, beta: float):
        self.alpha, self.beta = float(alpha), float(beta)

    def __call__(self, y):
        return cv2.addWeighted(y, self.alpha, y, 0, self.beta)


def linear_luma(lut, shape):
    """LinearLuma when `lut` is a saturated scale and offset, checked on every level at every column of an
    image of `shape` (the SIMD body and the scalar tail of each row) against cv2.LUT, else None."""
    if lut is None:
        return None
    inside = np.flatnonzero((lut > 0) & (lut < 255))
    if len(inside) < 2:
        return None
    a = float(lut[inside[-1]] - lut[inside[0]]) / float(inside[-1] - inside[0])
    if not a > 0:
        return None
    b = float(np.median(lut[inside] - a * inside))
    for alpha, beta in ((255 / 219, -16 * 255 / 219), (a, b)):
        f = LinearLuma(alpha, beta)
        h, w = shape
        rows = max(h, 256)
        y = ((np.arange(rows)[:, None] * 7 + np.arange(w)[None, :]) % 256).astype(np.uint8)
        if np.array_equal(f(y), cv2.LUT(y, lut)):
            return f
    return None


def _from_tee(view, start: int, stop: int):
    """The frames start..stop-1 of `view` from the decode it shares with other views (`Video.tee`)
    when this is its first full pass, else None."""
    if view._tee is None:
        return None
    tee, i = view._tee
    return tee.consume(i) if tee.claim(i, start, stop) else None

class Frames(Sequence):
    """Lazy, read-only sequence of a clip's frames (or of a subset of them, by frame number):
    `frames[k]` decodes on demand (cached), iteration is one sequential decode pass."""

    def __init__(self, video, index=None):
        self._video = video
        self._index = None if index is None else [int(k) for k in index]

    def __len__(self):
        return len(self._video) if self._index is None else len(self._index)

    def _frame_number(self, j):
        n = len(self)
        j = int(j)
        if j < 0:
            j += n
        if not 0 <= j < n:
            raise IndexError(f"frame index {j} out of range (0..{n - 1})")
        return j if self._index is None else self._index[j]

    def __getitem__(self, j):
        if isinstance(j, slice):
            return self.subset(range(len(self))[j])
        return self._video.frame(self._frame_number(j))

    def __iter__(self):
        if self._index is None:
            for _, im in self._video.iter_frames():
                yield im
        else:
            for k in self._index:
                yield self._video.frame(k)

    def peek(self, j):
        """Frame j like self[j], but the frames decoded on the way to it are not converted or cached: a
        frame sampled from the clip (a sequence that has no peek: `peek(frames, j)`). Frame j itself is
        cached (bounded by CACHE_MB like any other): calibrate's interlace test and coverage check sample
        nearly the same frames (frame pairs k, k + 1 and frames at the same spacing), each from its keyframe."""
        return self._video.frame(self._frame_number(j), keep="frame")

    def subset(self, index):
        """The frames at positions `index` of this sequence, as a new lazy sequence."""
        return Frames(self._video, [self._frame_number(j) for j in index])

    def fork(self):
        """The same sequence on its own decoder and cache (for another thread); close() it after."""
        return Frames(self._video.fork(), self._index)

    def source(self, cache_mb: float = 16.0):
        """A picklable recipe (FramesSource) that opens this sequence again in another process
        (its own decoder, `cache_mb` MiB cache; same frames, same times); None for frames in memory."""
        v = self._video
        if v._mem is not None or v.path is None or v._reader is None:
            return None
        return FramesSource(v.path, v.clock, len(v), self._index, float(cache_mb))

    def close(self):
        if self._video._owned:
            self._video.close()


@dataclass(frozen=True)
class FramesSource:
    """What another process needs to read a clip's frames again (Frames.source): `open()` ->
    Frames on a new decoder (close() it after)."""

    path: Path
    clock: Clock
    n_frames: int
    index: list | None
    cache_mb: float

    def open(self) -> Frames:
        clock = self.clock.frame_clock or self.clock
        reader = FrameReader(self.path, cache_mb=self.cache_mb)
        reader._n = len(clock)
        v = Video(self.path, clock, reader)
        if self.clock.field_order is not None:
            v = FieldVideo(v, self.clock.field_order)
        v._owned = True
        return Frames(v, self.index)


RING_SLOTS = 8  # frames the shared decode of FrameRing may run ahead of its slowest reader
RING_WAIT_S = 10.0  # longest the decoder waits for a reader before going on without it
RING_START_S = 60.0  # ... for a reader's first frames (a worker process starting)
RING_POOL = 16  # frame buffers a reader of the ring reuses for its copies (RingFrames._buffer)


class FrameRing:
    """One forward decode of a clip for several processes (the tracking repeats, vidrecon.tracker):
    a thread of the process that makes it decodes frames 0, 1, ... once, on its own decoder
    (`source`, Frames.source), into RING_SLOTS frames of shared memory, never overwriting a frame
    a reader may still ask for. `reader(i, frames)` -> RingFrames, picklable: a reader takes frame
    k from the ring while it is held there, else decodes it itself (`frames`, or `source` opened
    when first needed: a backward pass, a frame the ring no longer holds), so the frames are the
    same bytes either way; only the work differs (one decode instead of one per process). Call
    start() before the readers read and close() after the last one is done. `stats` (a function of a
    frame giving `stats_len` float64 numbers, e.g. the tracker's grey-level quantiles): computed once per
    frame by the decoder and held with it (RingFrames.stats), instead of once per reader."""

    def __init__(self, source: FramesSource, readers: int, shape, slots: int = RING_SLOTS, first: int = 0,
                 stats=None, stats_len: int = 0):
        from multiprocessing import shared_memory  # lazy import: only when repeats share a decode

        self.source, self.readers, self.slots = source, int(readers), int(slots)
        self.shape, self.n = tuple(int(s) for s in shape), int(source.n_frames)
        self.first = max(0, int(first))  # the decode starts here (the readers' first frame)
        self._head_words = 2 + self.slots + 2 * self.readers  # head, finished, tags, reader positions, misses
        self._stats, self.stats_len = stats, int(stats_len) if stats is not None else 0
        size = self._stats_offset() + 8 * self.slots * self.stats_len
        self.shm = shared_memory.SharedMemory(create=True, size=size)
        self.name = self.shm.name
        self._views()
        self.words[:] = -1
        self.words[1] = 0
        self.words[2 + self.slots + self.readers:] = 0
        self._stop = threading.Event()
        self._thread = None
        self._local = {}  # k -> the decoded frame itself, for this process's reader (no copy)
        self._local_stats = {}  # k -> its stats, for this process's reader

    def _stats_offset(self):
        return -(-(8 * self._head_words + self.slots * int(np.prod(self.shape))) // 8) * 8

    def _views(self):
        self.words = np.ndarray((self._head_words,), np.int64, self.shm.buf)
        self.buf = np.ndarray((self.slots, *self.shape), np.uint8, self.shm.buf, offset=8 * self._head_words)
        self.stats_buf = np.ndarray((self.slots, self.stats_len), np.float64, self.shm.buf,
                                    offset=self._stats_offset())

    def __getstate__(self):
        return {"source": self.source, "readers": self.readers, "slots": self.slots, "shape": self.shape,
                "n": self.n, "first": self.first, "_head_words": self._head_words, "name": self.name,
                "stats_len": self.stats_len}

    def __setstate__(self, st):
        from multiprocessing import shared_memory  # lazy import: only when repeats share a decode

        self.__dict__.update(st)
        self.shm = shared_memory.SharedMemory(name=self.name)
        self._views()
        self._stop, self._thread, self._local, self._local_stats, self._stats = None, None, None, None, None

    def start(self):
        self._thread = threading.Thread(target=self._publish, name="vidrecon-ring", daemon=True)
        self._thread.start()
        return self

    def _publish(self):
        w, R, C = self.words, self.slots, self.readers
        frames = self.source.open()
        try:
            pos = w[2 + R:2 + R + C]
            for k in range(self.first, self.n):
                # slot k % R holds frame k - R: wait until no reader may still ask for it; a reader that
                # keeps it waiting longer than RING_WAIT_S (RING_START_S for the first frames: workers
                # starting) is left behind (it decodes for itself from then on)
                t0, nap = time.monotonic(), 1e-4
                while k - self.first >= R and pos.min() <= k - R:
                    if time.monotonic() - t0 > (RING_START_S if k - self.first == R else RING_WAIT_S):
                        pos[pos <= k - R] = self.n
                        break
                    if self._stop.wait(nap):
                        return
                    nap = min(2 * nap, 2e-3)
                if self._stop.is_set() or pos.min() >= self.n:
                    return  # every reader is done with the ring
                try:
                    im = frames._video.frame(frames._frame_number(k), keep=False)
                except VidreconError:
                    return  # a corrupt frame: each reader decodes it for itself and reports it
                s = k % R
                w[2 + s] = -1  # a reader copying this slot now sees the change and decodes k itself
                self.buf[s] = im
                if self._stats is not None:
                    self.stats_buf[s] = st = self._stats(im)
                    self._local_stats[k] = st
                    self._local_stats.pop(k - R, None)
                w[2 + s] = k
                self._local[k] = im
                self._local.pop(k - R, None)
                w[0] = k
        finally:
            w[1] = 1
            frames.close()

    def reader(self, i: int, frames=None) -> RingFrames:
        return RingFrames(self, int(i), frames)

    def misses(self) -> list:
        """Per reader, the frames it decoded itself (not found in the ring)."""
        C = self.readers
        return self.words[2 + self.slots + C:2 + self.slots + 2 * C].tolist()

    def close(self):
        if self._stop is not None:
            self._stop.set()
        if self._thread is not None:
            self._thread.join()
        self.words = self.buf = self.stats_buf = None
        self._local, self._local_stats = {}, {}
        self.shm.close()
        with contextlib.suppress(FileNotFoundError):
            self.shm.unlink()


class RingFrames(Sequence):
    """The frames of a FrameRing for reader i (a Frames-like sequence of grey frames); falls back
    to its own decoder for a frame the ring does not hold. close() when done."""

    def __init__(self, ring: FrameRing, i: int, frames=None):
        self.ring, self.i, self._own = ring, i, frames
        self._opened = False
        self._last = OrderedDict()  # the two frames returned last (a pass reads k and k - 1)
        self._prev_k = -1
        self._pool = []  # frame buffers the ring's frames are copied into, reused once nothing else holds them

    def __getstate__(self):
        return {"ring": self.ring, "i": self.i}

    def __setstate__(self, st):
        self.__init__(st["ring"], st["i"])

    def __len__(self):
        return self.ring.n

    def _fallback(self, k):
        if self._own is None:
            self._own, self._opened = self.ring.source.open(), True
        self.ring.words[2 + self.ring.slots + self.ring.readers + self.i] += 1
        return self._own[k]

    def _from_ring(self, k):
        r = self.ring
        w, R = r.words, r.slots
        if k < self._prev_k - 1:  # going backwards: the ring only runs forward
            w[2 + R + self.i] = r.n
        self._prev_k = max(self._prev_k, k)
        if w[2 + R + self.i] >= r.n:
            return None
        w[2 + R + self.i] = max(w[2 + R + self.i], k - 1)  # this reader may still ask for k - 1 and anything after
        nap = 1e-4
        while w[0] < k and not w[1]:  # the decoder waits for no reader for long (RING_WAIT_S): it gets here
            time.sleep(nap)
            nap = min(2 * nap, 2e-3)
        if r._local is not None:  # the decoding process: the frame itself
            return r._local.get(k)
        s = k % R
        if w[2 + s] != k:
            return None
        im = self._buffer()
        np.copyto(im, r.buf[s])
        return im if w[2 + s] == k else None

    def _buffer(self):
        """A frame-sized array for a copy from the ring: one of the pool's that no one but the pool holds
        any more (the pass keeps frame k - 1, a run its last image; a view counts as a holder), else a new
        one (kept in the pool up to RING_POOL arrays). A fresh array per frame cost the worker a new mapping,
        faulted in and zeroed (~225 page faults a 720p frame: 1.3 s of system time per 1000 frames and
        worker). Same pixels either way."""
        for a in self._pool:
            if sys.getrefcount(a) <= 3:  # the pool's list, the loop variable and getrefcount's argument
                return a
        a = np.empty(self.ring.shape, np.uint8)
        if len(self._pool) < RING_POOL:
            self._pool.append(a)
        return a

    def stats(self, k):
        """The ring's stats of frame k (FrameRing `stats`) while it holds them, else None (compute them from
        the frame: it is the same frame whichever decoder gave it)."""
        r = self.ring
        if not r.stats_len or r.words is None:
            return None
        if r._local_stats is not None:  # the decoding process
            return r._local_stats.get(int(k))
        s = int(k) % r.slots
        if r.words[2 + s] != k:
            return None
        st = r.stats_buf[s].copy()
        return st if r.words[2 + s] == k else None

    def __getitem__(self, k):
        if isinstance(k, slice):
            raise TypeError("RingFrames: no slices")
        k = int(k) + (len(self) if int(k) < 0 else 0)
        if k in self._last:
            return self._last[k]
        im = self._from_ring(k)
        if im is None:
            im = self._fallback(k)
        self._last[k] = im
        while len(self._last) > 2:
            self._last.popitem(last=False)
        return im

    def close(self):
        """Done with the ring (the decoder goes on without this reader) and with its own decoder."""
        if self.ring.words is not None:
            self.ring.words[2 + self.ring.slots + self.i] = self.ring.n
        if self._opened:
            self._own.close()
        self._own, self._opened = None, False
        self._last.clear()
        self._pool = []
        if self.ring._stop is None:  # attached in another process
            self.ring.words = self.ring.buf = self.ring.stats_buf = None
            self.ring.shm.close()


class Video:
    """A clip as 8-bit grey frames decoded on demand, with per-frame times in seconds from frame 0.

    `container_fps` is what the file declares; `fps` is what the times are based on (the case's
    fps when given: high-speed cameras often write a nominal 25/30 fps container). `frames` is a
    lazy sequence (index, slice, iterate); `frame(k)` one frame; `iter_frames()` (k, frame) in
    order. Thread-safe (one lock around the decoder). `Video.from_frames` wraps frames in memory."""

    def __init__(self, path, clock: Clock, reader=None, frames_in_memory=None):
        self.path = Path(path) if path is not None else None
        self.clock = clock
        self._reader = reader
        self._mem = frames_in_memory
        self._tee = None  # (_Tee, consumer index) for a view made by tee()
        self._owned = False  # made by fork(): closed with its Frames
        self.memo = {}  # results of whole-clip passes the stages of a run share (e.g. timing's image differences)
        self.interlace = None  # what open_case_video found and decided about interlace (dict), if it looked
        self.frames = Frames(self)

    @classmethod
    def from_frames(cls, frames, times_s=None, fps=25.0, path=None):
        """A Video over frames already in memory (list of (H, W) uint8)."""
        frames = list(frames)
        clock = Clock.evenly(len(frames), fps) if times_s is None else Clock(times_s, float(fps))
        return cls(path, clock, frames_in_memory=frames)

    @property
    def times_s(self) -> np.ndarray:
        """Time (s) of each frame, t = 0 at frame 0 (from `clock`)."""
        return self.clock.times_s

    @property
    def fps(self) -> float:
        """The rate the times are based on (the case's fps, else the container's; `clock.fps`)."""
        return self.clock.fps

    @property
    def container_fps(self) -> float | None:
        return self.clock.container_fps

    def with_clock(self, clock: Clock) -> Video:
        """This clip (same decoder, cache and memo) with other frame times, e.g. a re-timed clock."""
        if len(clock) != len(self):
            raise ValueError(f"a clock of {len(clock)} frames for a clip of {len(self)}")
        v = type(self).__new__(type(self))
        v.__dict__.update(self.__dict__)
        v.clock = clock
        v.frames = Frames(v)
        return v

    def __len__(self):
        return len(self.clock)

    @property
    def frame_video(self) -> Video:
        """The clip as whole frames (itself; the woven frames of a view of fields)."""
        return self

    def index_of_frame(self, frame: int) -> int:
        """Index in this video (and its clock) of the case's frame number `frame`: the frame itself, or
        its first field in a view of fields."""
        return self.clock.sample_of_frame(frame)

    def fields(self, order: str) -> FieldVideo:
        """This interlaced clip as its fields in time order (FieldVideo), `order` "top" | "bottom"."""
        return FieldVideo(self, order)

    @property
    def rotation_deg(self) -> int:
        """Display rotation (deg) the file asks players to apply; frames here are as stored."""
        return int(getattr(self._reader, "rotation_deg", 0) or 0) if self._reader is not None else 0

    @property
    def bit_depth(self) -> int:
        """Effective bit depth of an image folder's samples (8 for 8-bit files and for videos: their
        grey is 8-bit); 16-bit files' data are scaled to 8-bit grey by 255 / (2^bit_depth - 1)."""
        return int(getattr(self._reader, "bit_depth", 8) or 8) if self._reader is not None else 8

    @property
    def size(self):
        """(width, height) px."""
        if self._mem is not None:
            h, w = self._mem[0].shape[:2]
            return w, h
        return self._reader.size

    def frame(self, k: int, fmt: str = "gray", keep: bool | str = True):
        """Frame k as (H, W) uint8 grey (or (H, W, 3) BGR with fmt="bgr24"); do not modify it.
        `keep=False`: not added to the cache (a sequential pass that will not come back); "frame": k is,
        the frames decoded on the way to it are not (FrameReader.read)."""
        k = int(k)
        if not 0 <= k < len(self):
            n = len(self)
            raise VidreconError(f"{self.path}: frame {k} out of range (the clip has {n} frames, 0..{n - 1})")
        if self._mem is not None:
            if fmt != "gray":
                raise ValueError("frames in memory are grey")
            return self._mem[k]
        return self._reader.read(k, fmt, keep)

    def iter_frames(self, start: int = 0, stop: int | None = None):
        """(k, grey frame) for k in start..stop-1, decoded once in order. The first full pass of a
        view made by `tee` comes from the decode shared with the other views."""
        stop = len(self) if stop is None else min(int(stop), len(self))
        shared = _from_tee(self, int(start), stop)
        if shared is not None:
            yield from shared
            return
        for k in range(int(start), stop):
            yield k, self.frame(k, keep=k + 1 >= stop)

    def tee(self, n: int, depth: int = 2) -> list:
        """`n` views of this video whose first pass over the frames is one shared decode (frames
        handed to each view through a queue of `depth`): stages run concurrently on the views read
        the clip once. The first view to iterate sets the pass's frame range (iter_frames' start,
        stop); a view asking for another range decodes its own. Random access on a view reads the
        shared decoder. Call `detach()` on a view whose user is finished, so the others do not
        wait for it."""
        t = _Tee(self, n, depth)
        views = []
        for i in range(n):
            v = type(self).__new__(type(self))
            v.__dict__.update(self.__dict__)
            v._tee = (t, i)
            v.frames = Frames(v)
            views.append(v)
        return views

    def detach(self):
        if self._tee is not None:
            self._tee[0].detach(self._tee[1])

    def fork(self):
        """The same clip on an independent decoder and cache (frames in memory are shared)."""
        if self._mem is not None:
            return self
        reader = FrameReader(self.path, cache_mb=self._reader._cache_mb or CACHE_MB)
        reader._n = len(self)
        v = Video(self.path, self.clock, reader)
        v._owned = True
        v.memo = self.memo
        return v

    def clear_cache(self):
        """Drop the decoded frames kept for random access (later reads decode again)."""
        if self._reader is not None:
            self._reader.clear_cache()

    def close(self):
        if self._reader is not None:
            self._reader.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class _Tee:
    """One producer thread decodes the clip once and hands each frame to every attached consumer."""

    _END = object()
    GRACE_S = 120.0  # how long the shared pass waits for a consumer that has not started reading

    def __init__(self, video, n, depth):
        self.video = video
        self.queues = [queue.Queue(max(1, int(depth))) for _ in range(n)]
        self.claimed = [False] * n
        self.detached = [False] * n
        self.lock = threading.Lock()
        self.thread = None
        self.range = None  # (start, stop) of the shared pass, set by the first claim

    def claim(self, i, start=0, stop=None):
        """True the first time consumer i asks for a pass over frames start..stop-1 that is the
        shared pass's range (it then comes from the tee; the first claim sets the range); False
        when it asked too late (the shared pass went on without it), again, or for another range
        (it is then detached: the shared pass does not wait for it)."""
        stop = len(self.video) if stop is None else stop
        with self.lock:
            if self.claimed[i] or self.detached[i]:
                return False
            if self.range is None:
                self.range = (start, stop)
            elif self.range != (start, stop):
                self.detach(i)
                return False
            self.claimed[i] = True
            if self.thread is None:
                self.thread = threading.Thread(target=self._produce, name="vidrecon-decode", daemon=True)
                self.thread.start()
            return True

    def detach(self, i):
        self.detached[i] = True
        q = self.queues[i]
        while True:  # unblock the producer
            try:
                q.get_nowait()
            except queue.Empty:
                break

    def _put(self, i, item):
        """Hand `item` to consumer i, waiting while its queue is full; a consumer that has not
        started reading within GRACE_S (a stage busy with other work first, or one that never
        reads) is left to decode on its own, so it cannot hold the others up for long."""
        t0 = None
        while not self.detached[i]:
            try:
                self.queues[i].put(item, timeout=0.05)
                return
            except queue.Full:
                if not self.claimed[i]:
                    t0 = t0 or time.monotonic()
                    if time.monotonic() - t0 > self.GRACE_S:
                        self.detach(i)

    def _produce(self):
        v = self.video
        try:
            for k in range(*self.range):
                if all(self.detached):
                    return
                im = v.frame(k, keep=False)
                for i in range(len(self.queues)):
                    self._put(i, (k, im))
            item = self._END
        except BaseException as e:  # noqa: BLE001 -- handed to the consumers, raised there
            item = e
        for i in range(len(self.queues)):
            self._put(i, item)

    def consume(self, i):
        q = self.queues[i]
        try:
            while True:
                item = q.get()
                if item is self._END:
                    return
                if isinstance(item, BaseException):
                    raise item
                yield item
        finally:
            self.detach(i)


# --- interlaced video: fields ------------------------------------------------------------------

FIELD_ORDERS = ("top", "bottom")
_CUBIC_MID = np.array([[-1.0], [9.0], [9.0], [-1.0]], np.float32) / 16  # cubic midpoint of 4 field rows


def field_rows(order: str, which: int) -> int:
    """First frame row (0 even, 1 odd) of field `which` (0: captured first, 1: second) for field order `order`."""
    if order not in FIELD_ORDERS:
        raise ValueError(f"field order {order!r}: 'top' or 'bottom'")
    return (0 if order == "top" else 1) ^ int(which)


def field_image(im: np.ndarray, parity: int) -> np.ndarray:
    """The field of frame `im` on rows parity, parity + 2, ... (parity 0: even rows), line-doubled to the
    frame's size with the rows kept where they were: its own rows as recorded, the other field's rows
    interpolated (cubic, from the 4 nearest field rows), so a pixel (u, v) of the field is (u, v) of the
    frame and the camera's intrinsics hold unchanged. (H, W) uint8 grey."""
    h = im.shape[0]
    f = im[parity::2]
    if len(f) < 2:
        return im.copy()
    mid = cv2.filter2D(f.astype(np.float32), -1, _CUBIC_MID, anchor=(0, 1), borderType=cv2.BORDER_REPLICATE)
    mid = np.clip(np.rint(mid), 0, 255).astype(np.uint8)  # mid[j]: half-way between field rows j and j + 1
    out = np.empty_like(im)
    out[parity::2] = f
    other = 1 - parity
    rows = np.arange(other, h, 2)
    j = (rows - parity - 1) // 2  # the field row just above each missing row (-1: above the first)
    out[rows[j >= 0]] = mid[j[j >= 0]]
    if len(rows) and j[0] < 0:
        out[rows[0]] = f[0]
    return out


class FieldVideo(Video):
    """An interlaced clip as its fields in time order: index 2k is frame k's first field, 2k + 1 its
    second (field order "top": the even rows first), each line-doubled to the frame's size with its
    rows in place (`field_image`). The clock is the clip's clock of fields (`Clock.fields`): the
    second field 1 / (2 fps) after the first. `frame_video` is the clip as whole frames."""

    def __init__(self, video: Video, order: str):
        if order not in FIELD_ORDERS:
            raise ValueError(f"field order {order!r}: 'top' or 'bottom'")
        self.__dict__.update(video.__dict__)
        self._base = video.frame_video
        self.order = order
        self.clock = self._base.clock.fields(order)
        self._tee = None
        self._owned = False
        self.memo = {}
        self.frames = Frames(self)

    @property
    def frame_video(self) -> Video:
        return self._base

    def fields(self, order: str) -> FieldVideo:
        return FieldVideo(self._base, order)

    @property
    def size(self):
        return self._base.size

    def _field(self, j: int, im):
        return field_image(im, field_rows(self.order, j % 2))

    def frame(self, k: int, fmt: str = "gray", keep: bool = True):
        """Field k as (H, W) uint8 grey, line-doubled (fmt "bgr24": the woven frame it belongs to, for drawing)."""
        k = int(k)
        if not 0 <= k < len(self):
            n = len(self)
            raise VidreconError(f"{self.path}: field {k} out of range (the clip has {n} fields, 0..{n - 1})")
        im = self._base.frame(k // 2, fmt, keep=True)  # kept: its other field is read next
        return im if fmt != "gray" else self._field(k, im)

    def iter_frames(self, start: int = 0, stop: int | None = None):
        stop = len(self) if stop is None else min(int(stop), len(self))
        shared = _from_tee(self, int(start), stop)
        if shared is not None:
            yield from shared
            return
        for k, im in self._base.iter_frames(int(start) // 2, (stop + 1) // 2):
            for j in (2 * k, 2 * k + 1):
                if start <= j < stop:
                    yield j, self._field(j, im)

    def fork(self):
        v = FieldVideo(self._base.fork(), self.order)
        v._owned = self._base._mem is None
        return v

    def close(self):
        self._base.close()


# comb test: how far each line is from the mean of its neighbours (the other field) against the same within
# one field (lines 2 apart), over the moving pixels of a few frames spread through the clip
INTERLACE_SAMPLE_FRAMES = 12  # frame pairs tested
INTERLACE_MOVE_GREY = 12.0  # grey levels: a pixel moves when frames k and k + 1 differ by more
INTERLACE_MIN_MOVING = 2000  # moving pixels needed (over all pairs) to decide
INTERLACE_COMB = 1.5  # comb ratio above this: interlaced; progressive footage gives 0.3-1.0
INTERLACE_ORDER = 1.25  # field-order ratio: the later field is this x further from the next frame's other field


def _field_order_ratio(a: np.ndarray, b: np.ndarray, mask: np.ndarray) -> tuple[float, float]:
    """(sum |B_a - T_b|, sum |T_a - B_b|) over `mask` for frames a, b (b after a), T/B the top/bottom
    fields line-doubled. Top field first, B_a and T_b are half a frame apart and T_a, B_b 1.5 frames;
    bottom first, the other way round."""
    ta, ba = field_image(a, 0).astype(np.float32), field_image(a, 1).astype(np.float32)
    tb, bb = field_image(b, 0).astype(np.float32), field_image(b, 1).astype(np.float32)
    return float(np.abs(ba - tb)[mask].sum()), float(np.abs(ta - bb)[mask].sum())


def peek(frames, j):
    """Frame j of `frames` without caching the frames decoded to reach it (Frames.peek: j itself is), or
    frames[j]."""
    return frames.peek(j) if isinstance(frames, Frames) else frames[j]


def detect_interlace(frames, n_pairs: int = INTERLACE_SAMPLE_FRAMES) -> dict:
    """Is this clip interlaced, and which field comes first? Tested on `n_pairs` frame pairs (k, k + 1)
    spread through the clip, on the pixels that move between them (|I_k+1 - I_k| > INTERLACE_MOVE_GREY,
    dilated by 2 px):

    - comb ratio = mean |I(r) - (I(r-1) + I(r+1)) / 2| (each line against the other field's lines) over
      mean |I(r) - (I(r-2) + I(r+2)) / 2| (against its own field's). Progressive frames are smooth across
      lines: below 1 (0.5 at a sharp edge, 1 for pure noise). Two fields captured at different times
      comb wherever something moves: well above 1;
    - field-order ratio: the top field first, frame k's bottom field is half a frame from frame k+1's
      top field and its top field 1.5 frames from frame k+1's bottom field (`_field_order_ratio`): the
      sum of differences of the 1.5-frame pair over the 0.5-frame pair, > 1 for top first.

    Returns {"result": "progressive" | "interlaced" | "undetermined", "field_order": "top" | "bottom" |
    None, "confident": bool, "comb_ratio", "field_order_ratio", "moving_px", "frames_tested"}."""
    n = len(frames)
    out = {"result": "undetermined", "field_order": None, "confident": False, "comb_ratio": None,
           "field_order_ratio": None, "moving_px": 0, "frames_tested": 0,
           "test": f"comb ratio > {INTERLACE_COMB} over moving pixels; field order ratio beyond "
                   f"{INTERLACE_ORDER} (or 1/{INTERLACE_ORDER})"}
    if n < 2:
        return out
    ks = sorted({int(k) for k in np.linspace(0, n - 2, min(n_pairs, n - 1))})
    cross = within = top_first = bottom_first = 0.0
    moving = 0
    kernel = np.ones((5, 5), np.uint8)

    def moving_mask(a, b):
        m = cv2.dilate((cv2.absdiff(a, b) > INTERLACE_MOVE_GREY).astype(np.uint8), kernel) > 0
        m[:2], m[-2:] = False, False
        return m

    tested = []
    for k in ks:
        a, b = peek(frames, k), peek(frames, k + 1)  # samples: the frames decoded on the way are not kept
        if a.shape[0] < 8:
            continue
        m = moving_mask(a, b)
        if not m.any():
            continue
        af = a.astype(np.float32)
        ex = np.zeros_like(af)
        ew = np.zeros_like(af)
        ex[1:-1] = np.abs(af[1:-1] - (af[:-2] + af[2:]) / 2)
        ew[2:-2] = np.abs(af[2:-2] - (af[:-4] + af[4:]) / 2)
        cross += float(ex[m].sum())
        within += float(ew[m].sum())
        moving += int(m.sum())
        tested.append(k)
    out["moving_px"], out["frames_tested"] = moving, len(tested)
    if moving < INTERLACE_MIN_MOVING or within <= 0:
        return out
    comb = cross / within
    out["comb_ratio"] = round(comb, 4)
    if comb <= INTERLACE_COMB:
        out.update(result="progressive", confident=True)
        return out
    for k in tested:  # interlaced: which field first (only then: 4 line-doubled fields a pair)
        a, b = frames[k], frames[k + 1]
        p, q = _field_order_ratio(a, b, moving_mask(a, b))
        top_first += p
        bottom_first += q
    ratio = bottom_first / top_first if top_first > 0 else float("inf")
    out.update(result="interlaced", field_order_ratio=round(ratio, 4))
    if ratio >= INTERLACE_ORDER:
        out.update(field_order="top", confident=True)
    elif ratio <= 1 / INTERLACE_ORDER:
        out.update(field_order="bottom", confident=True)
    return out


INTERLACE_MODES = ("auto", "none", "top", "bottom")
_DETECTED = OrderedDict()  # (path, size, mtime, frames) -> detect_interlace result: each stage opens the clip


def _detect_cached(video: Video) -> dict:
    """detect_interlace of a clip, remembered per file (path, bytes, mtime, frame count) for this process."""
    key = None
    if video.path is not None and video._mem is None and video.path.is_file():
        st = video.path.stat()
        key = (str(video.path.resolve()), st.st_size, st.st_mtime_ns, len(video))
        if key in _DETECTED:
            return dict(_DETECTED[key])
    det = detect_interlace(video.frames)
    if key is not None:
        _DETECTED[key] = dict(det)
        while len(_DETECTED) > 32:
            _DETECTED.popitem(last=False)
    return det


def interlace_view(video: Video, mode: str = "auto") -> Video:
    """The clip as it is tracked: its fields (FieldVideo) when `mode` names the field order ("top" |
    "bottom") or is "auto" and `detect_interlace` is confident that it is interlaced and of which field
    order; else the frames. "none": frames, not tested. The test and the decision are in `.interlace`."""
    if mode not in INTERLACE_MODES:
        raise VidreconError(f"interlace: {mode!r}; one of {', '.join(INTERLACE_MODES)}")
    video = video.frame_video
    if mode == "none":
        info = {"mode": mode, "tracked_per": "frame", "detected": None}
    else:
        det = _detect_cached(video)
        order = mode if mode in FIELD_ORDERS else (det["field_order"] if det["confident"] else None)
        info = {"mode": mode, "detected": det, "field_order": order, "tracked_per": "field" if order else "frame"}
        if mode in FIELD_ORDERS and det["result"] == "interlaced" and det["field_order"] not in (None, mode):
            info["warning"] = (f"interlace = \"{mode}\", but the clip's fields look {det['field_order']} field first "
                               f"(field order ratio {det['field_order_ratio']}): check the case's interlace")
        elif mode in FIELD_ORDERS and det["result"] == "progressive":
            info["warning"] = (f"interlace = \"{mode}\", but the clip looks progressive (comb ratio "
                               f"{det['comb_ratio']} <= {INTERLACE_COMB}): check the case's interlace")
        elif mode == "auto" and det["result"] == "interlaced" and not order:
            info["warning"] = ("the clip looks interlaced (comb ratio "
                               f"{det['comb_ratio']}) but its field order is not clear (ratio "
                               f"{det['field_order_ratio']}): tracked per frame; set interlace = \"top\" or "
                               "\"bottom\" in the case to track per field")
        if order:
            video = FieldVideo(video, order)
    video.interlace = info
    return video


def interlace_summary(info: dict | None) -> str:
    """One line for the console: what the interlace test found and how the clip is tracked."""
    if not info:
        return "interlace: not tested"
    det = info.get("detected") or {}
    how = (f"tracked per field ({info['field_order']} field first, 2 samples per frame)"
           if info["tracked_per"] == "field" else "tracked per frame")
    if info["mode"] == "none":
        return f"interlace: not tested (case interlace = \"none\"), {how}"
    found = det.get("result", "undetermined")
    if found == "interlaced":
        found += f", {det['field_order']} field first" if det.get("field_order") else ", field order unclear"
    nums = f"comb ratio {det.get('comb_ratio')}" + (f", field order ratio {det['field_order_ratio']}"
                                                   if det.get("field_order_ratio") is not None else "")
    return f"interlace: {found} ({nums}; case interlace = \"{info['mode']}\"), {how}"


def frame_window(times_s, tracked_frames, margin_s: float) -> tuple[int, int]:
    """(first, last) frame index of the tracked window: from the first to the last frame in
    `tracked_frames` (frame numbers with a tracked row), widened by `margin_s` s of video time on
    each side (by the frames' times, so re-timed or irregular clocks are honoured), clipped to the
    clip. No tracked frame: the whole clip."""
    t = np.asarray(times_s, float)
    fr = np.asarray(list(tracked_frames), int)
    if not len(fr) or not len(t):
        return 0, max(0, len(t) - 1)
    a, b = int(fr.min()), int(fr.max())
    lo = int(np.searchsorted(t, t[a] - margin_s - 1e-9, side="left"))
    hi = int(np.searchsorted(t, t[b] + margin_s + 1e-9, side="right")) - 1
    return max(0, min(lo, a)), min(len(t) - 1, max(hi, b))


def open_video(path, fps: float | None = None, max_frames: int | None = None, progress=None,
               cache_mb: float = CACHE_MB) -> Video:
    """Index `path` (video file or folder of numbered images) and return a lazy `Video`.

    `fps` (from the case) overrides the container's frame rate and rescales its timestamps,
    keeping any irregular spacing (dropped frames); the frame times are `Video.clock`
    (`vidrecon.clock.Clock.from_stamps`: t = 0 at the first frame). Only the frames a caller reads are decoded;
    at most `cache_mb` MiB of them are kept. `progress(k)` is called while indexing."""
    path = Path(path)
    if not path.exists():
        raise VidreconError(f"{path}: video not found")
    reader = FrameReader(path, cache_mb=cache_mb, progress=progress)
    n = len(reader) if not max_frames else min(len(reader), int(max_frames))
    if path.is_dir():
        if fps is None:
            reader.close()
            raise VidreconError(f"{path}: a folder of images has no timestamps: set 'fps' in the case file")
        return Video(path, Clock.image_folder(n, fps), reader)
    stamps = np.asarray(reader.times_s[:n], float)
    if np.any(~np.isfinite(stamps)) and fps is None and reader.container_fps is None:
        reader.close()
        why = reader.timestamp_problem or "frames carry no timestamps and no frame rate"
        raise VidreconError(f"{path}: {why}: the frame times cannot be read from the file; set 'fps' in the "
                            "case file (frames are then taken as evenly spaced at that rate)")
    reader._n = n
    if reader.pts is not None and reader.time_base:  # integer timestamps: the offset taken off exactly
        return Video(path, Clock.from_pts(reader.pts[:n], reader.time_base, reader.container_fps, fps), reader)
    return Video(path, Clock.from_stamps(stamps, reader.container_fps, fps), reader)


def case_view(case, video: Video | None = None) -> Video:
    """The clip a stage tracks for `case`: `video` (frames handed in, e.g. Video.from_frames) seen with the
    case's `interlace` (interlace_view) unless that was done already; None: open_case_video(case)."""
    if video is None:
        return open_case_video(case)
    return interlace_view(video, getattr(case, "interlace", "auto")) if video.interlace is None else video


def open_case_video(case, **kw) -> Video:
    """The case's clip with the case's clock (its `fps`, if declared): the one place a stage opens
    a case's video (keyword arguments as `open_video`). An interlaced clip (the case's `interlace`,
    default "auto": `interlace_view`) comes as its fields, with the clock of its fields."""
    return interlace_view(open_video(case.video, case.fps, **kw), getattr(case, "interlace", "auto"))


# x264's rate-control lookahead (frames) per preset, and its memory per lookahead frame (bytes per
# pixel, measured with x264 via PyAV 18: ~7.5 MB a 1920x1080 frame, ~3.3 MB a 1280x720 one)
X264_LOOKAHEAD = {"ultrafast": 0, "superfast": 0, "veryfast": 10, "faster": 20, "fast": 30, "medium": 40,
                  "slow": 50, "slower": 60, "veryslow": 60, "placebo": 60}
X264_LOOKAHEAD_BYTES_PER_PX = 3.6


def x264_lookahead(preset: str, width: int, height: int, budget_mb: float | None):
    """Frames of x264 lookahead that fit `budget_mb` MiB at this frame size, or None when the
    preset's own lookahead fits (or there is no budget): then the encoder is left as it is."""
    if budget_mb is None:
        return None
    full = X264_LOOKAHEAD.get(preset, 40)
    fits = int(budget_mb * 2**20 // (X264_LOOKAHEAD_BYTES_PER_PX * width * height))
    return None if fits >= full else max(1, fits)


def _refill(held: dict, av, fmt: str, w: int, h: int, planes):
    """The PyAV frame of format fmt (w x h px) kept in `held`, its planes overwritten with `planes`
    (uint8 arrays of each plane's rows x bytes), pts reset (the encoder numbers it as a new frame).
    One frame for the whole clip instead of a fresh frame-sized buffer per frame (from_ndarray):
    with the fixed mmap threshold each was a new mapping, faulted in and zeroed. Safe to refill:
    the encoder has copied the picture when encode() returns (x264 copies its input picture;
    avcodec only references the frame until then); tested: the same bytes as fresh frames."""
    vf = held.get(fmt)
    if vf is None:
        vf = held[fmt] = av.VideoFrame(w, h, fmt)
    for plane, src in zip(vf.planes, planes):
        rows, row_b = src.shape[0], src.shape[1] * (src.shape[2] if src.ndim == 3 else 1)
        dst = np.frombuffer(plane, np.uint8).reshape(plane.buffer_size // plane.line_size, plane.line_size)
        dst[:rows, :row_b] = src.reshape(rows, row_b)
    vf.pts = None
    return vf


def write_video(path, frames, fps: float, crf: int = 16, codec: str = "libx264", tune: str | None = None,
                metadata: dict | None = None, preset: str = "medium", lookahead_mb: float | None = None,
                threads: int = 1, convert: str = "swscale", times_s=None):
    """Encode grey or BGR uint8 frames (any iterable, consumed once: a generator streams) to H.264
    (PyAV), deterministically: x264 with a fixed number of `threads` (its frame threads give the
    same bytes on every run and machine for a given count; another count gives other bytes).

    `tune` is passed to x264 (e.g. "grain" keeps sensor noise that plain crf smooths away);
    `metadata` ({"comment": text, ...}) is written as container tags.
    `lookahead_mb` caps the memory of x264's rate-control lookahead (MiB): frames so large that the
    preset's lookahead would need more get a shorter one (fewer frames; same quality settings).
    `convert`: how BGR frames become YUV 4:2:0: "swscale" (FFmpeg's, in the encoder) or "opencv"
    (cv2 BGR2YUV_I420, BT.601 limited range like swscale's, 2x2 chroma average: ~1 instead of
    ~7 ms a 1080p frame, within 1 level of swscale on smooth images). An odd width or height is
    made even by repeating the last column or row (x264 encodes 4:2:0 only at even sizes).
    `times_s` (s per frame, increasing; None: evenly at `fps`) writes a variable frame rate: each
    frame's timestamp in a 1/90000 s time base."""
    # lazy import: PyAV (~0.15 s) only where frames are decoded or encoded
    import av

    if threads > 1:  # the overlay of a large clip (report.overlay_encoding): x264's frame threads grew the heap
        fix_malloc_threshold()
    path = Path(path)
    it = iter(frames)
    try:
        first = next(it)
    except StopIteration:
        raise VidreconError(f"{path}: no frames to write") from None
    frames = itertools.chain([first], it)
    h0, w0 = first.shape[:2]
    # YUV 4:2:0 needs even sizes: an odd width or height gets its last column/row repeated once
    pad_b, pad_r = h0 % 2, w0 % 2
    h, w = h0 + pad_b, w0 + pad_r
    rate = Fraction(fps).limit_denominator(1001)
    with av.open(str(path), "w", format="mp4") as out:
        if metadata:
            out.metadata.update({str(k): str(v) for k, v in metadata.items()})
        s = out.add_stream(codec, rate=rate)
        s.width, s.height = w, h
        s.pix_fmt = "yuv420p"
        tb = Fraction(1, 90000)
        if times_s is not None:
            s.codec_context.time_base = s.time_base = tb
            pts = iter(int(round(float(t) * 90000)) for t in times_s)
        threads = max(1, int(threads))
        s.thread_count = threads
        opts = {"crf": str(crf), "preset": preset, "threads": str(threads)}
        if tune:
            opts["tune"] = tune
        la = x264_lookahead(preset, w, h, lookahead_mb) if codec == "libx264" else None
        if la is not None:
            opts["rc-lookahead"] = str(la)
        s.options = opts
        if convert not in ("swscale", "opencv"):
            raise ValueError(f"convert must be 'swscale' or 'opencv', not {convert!r}")
        cv_yuv = convert == "opencv"
        yuv = None  # one I420 buffer for every frame: no frame-sized block per frame
        # one PyAV frame per pixel format, refilled for every frame (_refill): x264 copies its input
        # picture in encode(); another encoder (avcodec's frame threads may keep a reference) gets fresh ones
        keep = {}
        held = (lambda: keep) if codec == "libx264" else dict
        for im in frames:
            if im.shape[:2] != (h0, w0):
                raise VidreconError(f"{path}: frame of {im.shape[1]}x{im.shape[0]} px in a video of {w0}x{h0} px")
            if pad_b or pad_r:
                im = cv2.copyMakeBorder(im, 0, pad_b, 0, pad_r, cv2.BORDER_REPLICATE)
            if cv_yuv and im.ndim == 3:
                yuv = cv2.cvtColor(im, cv2.COLOR_BGR2YUV_I420, dst=yuv)
                vf = _refill(held(), av, "yuv420p", w, h, (yuv[:h], yuv[h:h + h // 4].reshape(h // 2, w // 2),
                                                           yuv[h + h // 4:].reshape(h // 2, w // 2)))
            else:
                fmt = "gray" if im.ndim == 2 else "bgr24"
                vf = _refill(held(), av, fmt, w, h, (im.reshape(h, -1),))
            if times_s is not None:
                vf.pts, vf.time_base = next(pts), tb
            for pkt in s.encode(vf):
                out.mux(pkt)
        for pkt in s.encode():
            out.mux(pkt)
    return path


class FrameReader:
    """Random access to single frames without decoding the whole clip; thread-safe.

    Frame k is the k-th frame in presentation order. A video file is demuxed once (packets only,
    no decoding) to list frame timestamps (`times_s`, s, container clock) and keyframes; `read(k)`
    then seeks to the keyframe at or before k and decodes forward, caching the frames up to k
    (at most `cache_frames`, by default as many as fit in `cache_mb` MiB), and continues decoding
    without seeking when frames are read in increasing order. Streams whose packets carry no
    timestamps are decoded once to count their frames and then read by decoding from the start."""

    def __init__(self, path, cache_frames: int | None = None, cache_mb: float = CACHE_MB, progress=None):
        self.path = Path(path)
        if not self.path.exists():
            raise VidreconError(f"{self.path}: video not found")
        self._lock = threading.RLock()
        self._cache = OrderedDict()  # (k, fmt) -> ndarray
        self._bytes = 0
        self._cache_frames = int(cache_frames) if cache_frames else 2
        self._cache_mb = None if cache_frames else float(cache_mb)
        self._files = None
        self._container = None
        self._luts = {}  # (format, range, colour space, size) -> luma_lut (or its LinearLuma) or None
        self.timestamp_problem = None  # why the file's frame times are not used (then: the case's fps)
        self.rotation_deg = 0  # display rotation the file asks players for (frames are read as stored)
        self.container_fps = None
        self.pts, self.time_base = None, None  # integer timestamps, when the packets carry usable ones
        self.bit_depth = 8  # sample depth of an image folder's data (16-bit files are scaled to 8-bit grey)
        self.deep_files = False  # an image folder of 16-bit files
        if self.path.is_dir():
            self._files = _image_files(self.path)
            self._n = len(self._files)
            self._read_bits = sequence_bit_depth(self._files)  # 0: 8-bit files; else their data's depth
            self.bit_depth = self._read_bits or 8
            self.deep_files = self._read_bits > 0
            self.times_s = np.full(self._n, np.nan)
            self._first()
            return
        # lazy import: PyAV (~0.15 s) only where frames are decoded or encoded
        import av

        try:
            self._container = av.open(str(self.path))
        except Exception as e:  # PyAV raises several types for unreadable files
            raise VidreconError(f"{self.path}: not a readable video ({e})") from None
        if not self._container.streams.video:
            raise VidreconError(f"{self.path}: holds no video stream")
        self._stream = self._container.streams.video[0]
        self._stream.thread_type = "AUTO"
        rate = self._stream.average_rate or self._stream.guessed_rate
        self.container_fps = float(rate) if rate else None
        pts, keys = [], []
        try:
            for pkt in self._container.demux(self._stream):
                if pkt.size == 0:
                    continue  # flush packet
                if pkt.pts is None:
                    pts = None
                    break
                pts.append(pkt.pts)
                if pkt.is_keyframe:
                    keys.append(pkt.pts)
                if progress:
                    progress(len(pts))
        except av.error.FFmpegError as e:  # corrupt container: one error naming the file
            self.close()
            raise VidreconError(f"{self.path}: corrupt video: reading its packets failed after "
                                f"{len(pts or [])} ({e})") from None
        self._decoder = None  # live decode iterator, positioned after frame self._pos
        self._skip_below = None  # a pts: non-reference frames shown before it are not decoded (_decode)
        self._pos = None
        if pts and len(set(pts)) < len(pts):
            # packets sharing a timestamp (broken exports, e.g. every pts 0): they cannot index the
            # frames, and the rate the container derives from them is not the camera's either
            self.timestamp_problem = (f"{len(pts)} video packets carry only {len(set(pts))} distinct timestamp(s)")
            pts, self.container_fps = None, None
        if pts and keys:
            self._pts = sorted(pts)
            self._index = {p: k for k, p in enumerate(self._pts)}
            self._keys = sorted(keys)
            self._n = len(self._pts)
            tb = self._stream.time_base
            self.pts, self.time_base = self._pts, tb  # presentation order, in units of time_base (s)
            self.times_s = np.array([float(p) * tb.numerator / tb.denominator for p in self._pts]) if tb else \
                np.full(self._n, np.nan)
        else:  # no usable timestamps: decode once to count the frames (and read their times)
            self._pts = None
            times = []
            try:
                self._seek_to(None)
                for fr in self._decoder:
                    times.append(fr.time if fr.time is not None else
                                 (len(times) / self.container_fps if self.container_fps else np.nan))
            except av.error.FFmpegError as e:
                self.close()
                raise VidreconError(f"{self.path}: corrupt video: decoding failed after {len(times)} frame(s) "
                                    f"({e})") from None
            self._n = len(times)
            self.times_s = np.asarray(times, float)
            if self.timestamp_problem or (len(times) > 1 and not np.all(np.diff(self.times_s) > 0)):
                self.timestamp_problem = self.timestamp_problem or "the decoded frames' times do not increase"
                self.times_s = np.full(self._n, np.nan)
        if not self._n:
            self.close()
            raise VidreconError(f"{self.path}: no frames could be decoded")
        try:
            self._seek_to(None)
            self._first()
        except VidreconError:
            self.close()
            raise

    def _first(self):
        im = self.read(0)
        self.width, self.height = im.shape[1], im.shape[0]
        if self._cache_mb is not None:
            self._cache_frames = max(2, int(self._cache_mb * 2**20 // max(1, im.nbytes)))

    def __len__(self):
        return self._n

    @property
    def size(self):
        return self.width, self.height

    @property
    def cache_frames(self):
        return self._cache_frames

    def clear_cache(self):
        """Drop every cached frame and hand the memory back to the system."""
        with self._lock:
            self._cache.clear()
            self._bytes = 0
        _trim_heap()

    def close(self):
        with self._lock:
            if self._container is not None:
                self._container.close()
                self._container = None
            self.clear_cache()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def _remember(self, key, im):
        if key in self._cache:
            self._bytes -= self._cache[key].nbytes
        self._cache[key] = im
        self._cache.move_to_end(key)
        self._bytes += im.nbytes
        limit = None if self._cache_mb is None else self._cache_mb * 2**20
        while len(self._cache) > 1 and (len(self._cache) > self._cache_frames or (limit and self._bytes > limit)):
            self._bytes -= self._cache.popitem(last=False)[1].nbytes

    def _seek_to(self, key_pts):
        if key_pts is None and self.timestamp_problem:
            # broken timestamps: seeking to 0 may land past the first packets; read the file afresh
            # lazy import: PyAV (~0.15 s) only where frames are decoded or encoded
            import av

            self._container.close()
            self._container = av.open(str(self.path))
            self._stream = self._container.streams.video[0]
            self._stream.thread_type = "AUTO"
        elif key_pts is None:
            self._container.seek(0)
        else:
            self._container.seek(key_pts, stream=self._stream, backward=True, any_frame=False)
        self._decoder = self._decode()
        self._pos = None
        self._floor = key_pts

    def _decode(self):
        """The stream's frames (container.decode), except that a packet of a frame shown before
        `_skip_below` (a pts; None: every packet) goes to the decoder with skip_frame "NONREF": a frame no
        other frame is predicted from, and that is not wanted (before the target of a sampled frame's read,
        whose way from its keyframe is not kept), is not decoded. The frames decoded are the same pixels
        (nothing depends on a non-reference frame); about half the way is skipped with B-frames (x264's
        default), nothing without them."""
        cc = self._stream.codec_context
        skipping = None  # set on the first packet: a decoder reused after a seek may have been left skipping
        for pkt in self._container.demux(self._stream):
            below = self._skip_below
            skip = bool(below is not None and pkt.size and pkt.pts is not None and pkt.pts < below)
            if skip != skipping:
                cc.skip_frame = "NONREF" if skip else "DEFAULT"
                skipping = skip
            yield from pkt.decode()

    def _array(self, fr, fmt):
        """A decoded frame as an array: grey from the luma plane by swscale's own table (luma_lut;
        the same bytes as `to_ndarray(format="gray")`: ~1.0 against 2.5 ms a 1080p frame), else by swscale."""
        rot = getattr(fr, "rotation", 0)
        if rot:
            self.rotation_deg = int(rot)
        if fmt == "gray":
            key = (fr.format.name, fr.color_range, fr.colorspace, fr.width, fr.height)
            if key not in self._luts:
                lut = luma_lut(fr)
                lut = _IDENTITY if lut is not None and np.array_equal(lut, _IDENTITY) else lut
                lin = None if lut is None or lut is _IDENTITY else linear_luma(lut, (fr.height, fr.width))
                if lin is not None and np.array_equal(lin(_luma(fr)), cv2.LUT(_luma(fr), lut)):
                    lut = lin  # the same bytes, half the time
                self._luts[key] = lut
            lut = self._luts[key]
            if lut is not None:
                if lut is _IDENTITY:  # full-range luma: grey is plane 0 itself
                    return _luma(fr).copy()
                if isinstance(lut, LinearLuma):
                    return lut(_luma(fr))
                return cv2.LUT(_luma(fr), lut)
        return fr.to_ndarray(format=fmt)

    def read(self, k: int, fmt: str = "gray", keep: bool | str = True):
        """Frame k as (H, W) uint8 grey (fmt="gray") or (H, W, 3) uint8 BGR (fmt="bgr24").
        The array may be shared with other callers: do not modify it. `keep=False`: neither k
        nor the frames decoded on the way are cached (one sequential pass); `keep="frame"`: k is, the
        frames decoded on the way are not (a sampled frame, Frames.peek)."""
        if fmt not in ("gray", "bgr24"):
            raise ValueError(f"fmt must be 'gray' or 'bgr24', not {fmt!r}")
        k = int(k)
        if not 0 <= k < self._n:
            n = self._n
            raise VidreconError(f"{self.path}: frame {k} out of range (the clip has {n} frames, 0..{n - 1})")
        way = keep is True  # the frames decoded on the way to k are kept too
        key = (k, fmt)
        with self._lock:
            if key in self._cache:
                self._cache.move_to_end(key)
                return self._cache[key]
            if self._files is not None:
                im = read_image(self._files[k], fmt, bits=self._read_bits)
                if keep:
                    self._remember(key, im)
                return im
            if self._container is None:
                raise VidreconError(f"{self.path}: reader is closed")
            # lazy import: PyAV (~0.15 s) only where frames are decoded or encoded
            import av

            got = None
            try:
                if self._pts is None:  # no timestamps: count decoded frames from the start
                    if self._pos is None or self._pos >= k:
                        self._seek_to(None)
                        self._pos = -1
                    for fr in self._decoder:
                        self._pos += 1
                        if self._pos == k or (way and self._pos > k - self._cache_frames):
                            im = self._array(fr, fmt)
                            got = im if self._pos == k else got
                            if keep:
                                self._remember((self._pos, fmt), im)
                        if self._pos >= k:
                            break
                else:
                    target = self._pts[k]
                    kp = self._keys[max(bisect.bisect_right(self._keys, target) - 1, 0)]
                    # the frames on the way are not kept: those no other frame needs are not decoded (_decode);
                    # should the target not come out that way, it is decoded again without skipping
                    for skip in ((target, None) if not way else (None,)):
                        self._skip_below = skip
                        # keep decoding forward unless a whole keyframe interval or more lies between the
                        # decoder position and the target (then jump to the target's keyframe)
                        if (self._pos is None or self._pos >= k or self._index[kp] > self._pos + 1
                                or skip is None and not way):
                            self._seek_to(kp)
                        for fr in self._decoder:
                            j = self._index.get(fr.pts)
                            if j is None or (self._floor is not None and fr.pts < self._floor):
                                continue  # leading frames of an open GOP that belong before the seek point
                            self._pos = j
                            # the frames up to k are kept: reading backwards then finds them cached
                            if j == k or (way and j > k - self._cache_frames):
                                im = self._array(fr, fmt)
                                got = im if j == k else got
                                if keep:
                                    self._remember((j, fmt), im)
                            if j >= k:
                                break
                        if got is not None:
                            break
            except av.error.FFmpegError as e:  # corrupt stream: one error naming the file and the frame
                self._pos = None
                raise VidreconError(f"{self.path}: corrupt video: decoding frame {k} failed ({e})") from None
            finally:
                self._skip_below = None
            if got is None:
                raise VidreconError(f"{self.path}: frame {k} could not be decoded")
            return got
