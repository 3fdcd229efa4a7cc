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
import itertools
import queue
import re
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


def _trim_heap():
    """Return freed heap memory to the OS (glibc keeps freed frame-sized blocks otherwise)."""
    try:
        # lazy import: ctypes only to return freed memory to the OS (glibc)
        import ctypes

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
        reader = FrameReader(self.path, cache_mb=self.cache_mb)
        reader._n = self.n_frames
        v = Video(self.path, self.clock, reader)
        v._owned = True
        return Frames(v, self.index)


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
        v = Video.__new__(Video)
        v.__dict__.update(self.__dict__)
        v.clock = clock
        v.frames = Frames(v)
        return v

    def __len__(self):
        return len(self.clock)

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

    def frame(self, k: int, fmt: str = "gray", keep: bool = True):
        """Frame k as (H, W) uint8 grey (or (H, W, 3) BGR with fmt="bgr24"); do not modify it.
        `keep=False`: not added to the cache (a sequential pass that will not come back)."""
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
        if self._tee is not None:
            tee, i = self._tee
            if tee.claim(i, int(start), stop):
                yield from tee.consume(i)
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
            v = Video.__new__(Video)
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


def open_case_video(case, **kw) -> Video:
    """The case's clip with the case's clock (its `fps`, if declared): the one place a stage opens
    a case's video (keyword arguments as `open_video`)."""
    return open_video(case.video, case.fps, **kw)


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
        for im in frames:
            if im.shape[:2] != (h0, w0):
                raise VidreconError(f"{path}: frame of {im.shape[1]}x{im.shape[0]} px in a video of {w0}x{h0} px")
            if pad_b or pad_r:
                im = cv2.copyMakeBorder(im, 0, pad_b, 0, pad_r, cv2.BORDER_REPLICATE)
            if cv_yuv and im.ndim == 3:
                vf = av.VideoFrame.from_ndarray(cv2.cvtColor(im, cv2.COLOR_BGR2YUV_I420), format="yuv420p")
            else:
                fmt = "gray" if im.ndim == 2 else "bgr24"
                vf = av.VideoFrame.from_ndarray(np.ascontiguousarray(im), format=fmt)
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
        self._luts = {}  # (format, range, colour space, size) -> luma_lut or None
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
        self._decoder = self._container.decode(self._stream)
        self._pos = None
        self._floor = key_pts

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
                self._luts[key] = _IDENTITY if lut is not None and np.array_equal(lut, _IDENTITY) else lut
            lut = self._luts[key]
            if lut is not None:
                if lut is _IDENTITY:  # full-range luma: grey is plane 0 itself
                    return _luma(fr).copy()
                return cv2.LUT(_luma(fr), lut)
        return fr.to_ndarray(format=fmt)

    def read(self, k: int, fmt: str = "gray", keep: bool = True):
        """Frame k as (H, W) uint8 grey (fmt="gray") or (H, W, 3) uint8 BGR (fmt="bgr24").
        The array may be shared with other callers: do not modify it. `keep=False`: neither k
        nor the frames decoded on the way are cached (one sequential pass)."""
        if fmt not in ("gray", "bgr24"):
            raise ValueError(f"fmt must be 'gray' or 'bgr24', not {fmt!r}")
        k = int(k)
        if not 0 <= k < self._n:
            n = self._n
            raise VidreconError(f"{self.path}: frame {k} out of range (the clip has {n} frames, 0..{n - 1})")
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
                        if self._pos == k or (keep and self._pos > k - self._cache_frames):
                            im = self._array(fr, fmt)
                            got = im if self._pos == k else got
                            if keep:
                                self._remember((self._pos, fmt), im)
                        if self._pos >= k:
                            break
                else:
                    target = self._pts[k]
                    kp = self._keys[max(bisect.bisect_right(self._keys, target) - 1, 0)]
                    # keep decoding forward unless a whole keyframe interval or more lies between the
                    # decoder position and the target (then jump to the target's keyframe)
                    if self._pos is None or self._pos >= k or self._index[kp] > self._pos + 1:
                        self._seek_to(kp)
                    for fr in self._decoder:
                        j = self._index.get(fr.pts)
                        if j is None or (self._floor is not None and fr.pts < self._floor):
                            continue  # leading frames of an open GOP that belong before the seek point
                        self._pos = j
                        # the frames up to k are kept: reading backwards then finds them cached
                        if j == k or (keep and j > k - self._cache_frames):
                            im = self._array(fr, fmt)
                            got = im if j == k else got
                            if keep:
                                self._remember((j, fmt), im)
                        if j >= k:
                            break
            except av.error.FFmpegError as e:  # corrupt stream: one error naming the file and the frame
                self._pos = None
                raise VidreconError(f"{self.path}: corrupt video: decoding frame {k} failed ({e})") from None
            if got is None:
                raise VidreconError(f"{self.path}: frame {k} could not be decoded")
            return got
