"""Reading frames and their timestamps from a video file (PyAV) or a folder of numbered images."""
from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vidrecon.errors import VidreconError

IMAGE_EXT = {".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp", ".pgm"}


@dataclass
class Video:
    """All frames of a clip in memory as 8-bit grey, with per-frame times in seconds from frame 0.

    `container_fps` is what the file declares; `fps` is what the times are based on (the case's
    fps when given: high-speed cameras often write a nominal 25/30 fps container)."""

    path: Path
    frames: list  # list of (H, W) uint8
    times_s: np.ndarray
    fps: float
    container_fps: float | None

    @property
    def size(self):
        h, w = self.frames[0].shape[:2]
        return w, h

    def __len__(self):
        return len(self.frames)


def _natural_key(p: Path):
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", p.name)]


def open_video(path, fps: float | None = None, max_frames: int | None = None, progress=None) -> Video:
    """Decode `path` to grey frames. `fps` (from the case) overrides the container's frame rate
    and rescales its timestamps, keeping any irregular spacing (dropped frames)."""
    path = Path(path)
    if not path.exists():
        raise VidreconError(f"{path}: video not found")
    if path.is_dir():
        import cv2

        files = sorted((p for p in path.iterdir() if p.suffix.lower() in IMAGE_EXT), key=_natural_key)
        if not files:
            raise VidreconError(f"{path}: folder holds no images ({', '.join(sorted(IMAGE_EXT))})")
        if fps is None:
            raise VidreconError(f"{path}: a folder of images has no timestamps: set 'fps' in the case file")
        files = files[:max_frames] if max_frames else files
        frames = []
        for f in files:
            im = cv2.imread(str(f), cv2.IMREAD_GRAYSCALE)
            if im is None:
                raise VidreconError(f"{f}: not a readable image")
            frames.append(im)
        return Video(path, frames, np.arange(len(frames)) / fps, float(fps), None)

    import av

    try:
        container = av.open(str(path))
    except Exception as e:  # PyAV raises several types for unreadable files
        raise VidreconError(f"{path}: not a readable video ({e})") from None
    with container:
        if not container.streams.video:
            raise VidreconError(f"{path}: holds no video stream")
        stream = container.streams.video[0]
        rate = stream.average_rate or stream.guessed_rate
        container_fps = float(rate) if rate else None
        frames, pts = [], []
        try:
            for frame in container.decode(stream):
                frames.append(frame.to_ndarray(format="gray"))
                t = frame.time if frame.time is not None else (len(pts) / container_fps if container_fps else np.nan)
                pts.append(t)
                if progress:
                    progress(len(frames))
                if max_frames and len(frames) >= max_frames:
                    break
        except av.error.FFmpegError as e:  # corrupt stream: one error naming the file and where
            raise VidreconError(f"{path}: corrupt video: decoding failed after {len(frames)} frame(s) ({e})") from None
    if not frames:
        raise VidreconError(f"{path}: no frames could be decoded")
    t = np.asarray(pts, float)
    if np.any(~np.isfinite(t)):
        if fps is None and container_fps is None:
            raise VidreconError(f"{path}: frames carry no timestamps and no frame rate: set 'fps' in the case file")
        t = np.arange(len(frames)) / (fps or container_fps)
    t = t - t[0]
    if fps is not None:
        if container_fps:
            t = t * (container_fps / fps)
        else:
            t = np.arange(len(frames)) / fps
    eff_fps = float(fps) if fps is not None else container_fps
    if eff_fps is None:
        eff_fps = float(1.0 / np.median(np.diff(t))) if len(t) > 1 else 1.0
    return Video(path, frames, t, eff_fps, container_fps)


def write_video(path, frames, fps: float, crf: int = 16, codec: str = "libx264", tune: str | None = None,
                metadata: dict | None = None):
    """Encode grey or BGR uint8 frames to H.264 (PyAV), deterministically (single thread).

    `tune` is passed to x264 (e.g. "grain" keeps sensor noise that plain crf smooths away);
    `metadata` ({"comment": text, ...}) is written as container tags."""
    from fractions import Fraction

    import av

    path = Path(path)
    h, w = frames[0].shape[:2]
    rate = Fraction(fps).limit_denominator(1001)
    with av.open(str(path), "w", format="mp4") as out:
        if metadata:
            out.metadata.update({str(k): str(v) for k, v in metadata.items()})
        s = out.add_stream(codec, rate=rate)
        s.width, s.height = w, h
        s.pix_fmt = "yuv420p"
        s.thread_count = 1
        s.options = {"crf": str(crf), "preset": "medium", "threads": "1"}
        if tune:
            s.options = {**s.options, "tune": tune}
        for im in frames:
            fmt = "gray" if im.ndim == 2 else "bgr24"
            vf = av.VideoFrame.from_ndarray(np.ascontiguousarray(im), format=fmt)
            for pkt in s.encode(vf):
                out.mux(pkt)
        for pkt in s.encode():
            out.mux(pkt)
    return path


class FrameReader:
    """Random access to single frames without decoding the whole clip (for interactive tools).

    Frame k is numbered as in `open_video` (k-th frame in presentation order). A video file is
    demuxed once (packets only, no decoding) to list frame timestamps and keyframes; `read(k)`
    then seeks to the keyframe at or before k and decodes forward, keeping a small cache, and
    continues decoding without seeking when frames are read in increasing order. Streams whose
    packets carry no timestamps fall back to decoding everything once. Not thread-safe: guard
    with a lock when shared."""

    def __init__(self, path, cache_frames: int = 24):
        from collections import OrderedDict

        self.path = Path(path)
        if not self.path.exists():
            raise VidreconError(f"{self.path}: video not found")
        self._cache = OrderedDict()  # (k, fmt) -> ndarray
        self._cache_frames = int(cache_frames)
        self._files = None
        self._container = None
        self._all = None  # fallback: every frame decoded, {fmt: [ndarray]}
        if self.path.is_dir():
            files = sorted((p for p in self.path.iterdir() if p.suffix.lower() in IMAGE_EXT), key=_natural_key)
            if not files:
                raise VidreconError(f"{self.path}: folder holds no images ({', '.join(sorted(IMAGE_EXT))})")
            self._files = files
            self._n = len(files)
            im = self.read(0)
            self.width, self.height = im.shape[1], im.shape[0]
            return
        import av

        try:
            self._container = av.open(str(self.path))
        except Exception as e:  # PyAV raises several types for unreadable files
            raise VidreconError(f"{self.path}: not a readable video ({e})") from None
        if not self._container.streams.video:
            raise VidreconError(f"{self.path}: holds no video stream")
        self._stream = self._container.streams.video[0]
        self._stream.thread_type = "AUTO"
        pts, keys = [], []
        for pkt in self._container.demux(self._stream):
            if pkt.size == 0:
                continue  # flush packet
            if pkt.pts is None:
                pts = None
                break
            pts.append(pkt.pts)
            if pkt.is_keyframe:
                keys.append(pkt.pts)
        if pts is not None and pts and keys:
            self._pts = sorted(pts)
            self._index = {p: k for k, p in enumerate(self._pts)}
            self._keys = sorted(keys)
            self._n = len(self._pts)
        else:  # no usable timestamps: decode once
            self._n = None
        self._decoder = None  # live decode iterator, positioned after frame self._pos
        self._pos = None
        self._seek_to(None)
        if self._n is None:
            gray, bgr = [], []
            for fr in self._container.decode(self._stream):
                gray.append(fr.to_ndarray(format="gray"))
                bgr.append(fr.to_ndarray(format="bgr24"))
            self._all = {"gray": gray, "bgr24": bgr}
            self._n = len(gray)
        if not self._n:
            raise VidreconError(f"{self.path}: no frames could be decoded")
        im = self.read(0)
        self.width, self.height = im.shape[1], im.shape[0]

    def __len__(self):
        return self._n

    @property
    def size(self):
        return self.width, self.height

    def close(self):
        if self._container is not None:
            self._container.close()
            self._container = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def _remember(self, key, im):
        self._cache[key] = im
        self._cache.move_to_end(key)
        while len(self._cache) > self._cache_frames:
            self._cache.popitem(last=False)

    def _seek_to(self, key_pts):
        if key_pts is None:
            self._container.seek(0)
        else:
            self._container.seek(key_pts, stream=self._stream, backward=True, any_frame=False)
        self._decoder = self._container.decode(self._stream)
        self._pos = None
        self._floor = key_pts

    def read(self, k: int, fmt: str = "gray"):
        """Frame k as (H, W) uint8 grey (fmt="gray") or (H, W, 3) uint8 BGR (fmt="bgr24")."""
        import bisect

        if fmt not in ("gray", "bgr24"):
            raise ValueError(f"fmt must be 'gray' or 'bgr24', not {fmt!r}")
        k = int(k)
        if not 0 <= k < self._n:
            raise VidreconError(
                f"{self.path}: frame {k} out of range (the clip has {self._n} frames, 0..{self._n - 1})"
            )
        key = (k, fmt)
        if key in self._cache:
            self._cache.move_to_end(key)
            return self._cache[key]
        if self._files is not None:
            import cv2

            im = cv2.imread(str(self._files[k]), cv2.IMREAD_GRAYSCALE if fmt == "gray" else cv2.IMREAD_COLOR)
            if im is None:
                raise VidreconError(f"{self._files[k]}: not a readable image")
            self._remember(key, im)
            return im
        if self._all is not None:
            return self._all[fmt][k]
        target = self._pts[k]
        kp = self._keys[max(bisect.bisect_right(self._keys, target) - 1, 0)]
        # keep decoding forward when no keyframe lies between the decoder position and the target
        if self._pos is None or self._pos >= k or self._pts[self._pos] < kp:
            self._seek_to(kp)
        for fr in self._decoder:
            j = self._index.get(fr.pts)
            if j is None or (self._floor is not None and fr.pts < self._floor):
                continue  # leading frames of an open GOP that belong before the seek point
            self._pos = j
            if j >= k or j + self._cache_frames // 2 >= k:
                self._remember((j, fmt), fr.to_ndarray(format=fmt))
            if j >= k:
                break
        if key not in self._cache:
            raise VidreconError(f"{self.path}: frame {k} could not be decoded")
        return self._cache[key]
