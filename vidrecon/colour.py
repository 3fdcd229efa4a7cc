"""Frames for display (overlay.mp4, run.mcap images): in colour when the source has colour.

The measuring stages work on grey frames (vidrecon.video); pictures made for people keep the
source's colour. A source counts as colour when its first frame's channels differ by more than
`COLOUR_LEVELS` grey levels somewhere (a grey render stored as YUV 4:2:0 stays grey, and its JPEGs
one channel). Frames are decoded again here, in presentation order, so frame k is the k-th frame
of vidrecon.video.open_video.
"""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from vidrecon.errors import VidreconError
from vidrecon.video import IMAGE_EXT, read_image

COLOUR_LEVELS = 6


def is_colour(img) -> bool:
    if img is None or img.ndim != 3:
        return False
    b, g, r = (img[..., i].astype(np.int16) for i in range(3))
    return int(max(np.abs(b - g).max(), np.abs(g - r).max())) > COLOUR_LEVELS


def _iter_bgr(path: Path):
    if path.is_dir():

        def natural(p):  # as vidrecon.video orders a folder of numbered images
            return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", p.name)]

        for f in sorted((p for p in path.iterdir() if p.suffix.lower() in IMAGE_EXT), key=natural):
            yield read_image(f, "bgr24")
        return
    # lazy import: PyAV (~0.15 s) only where frames are decoded or encoded
    import av

    with av.open(str(path)) as c:
        stream = c.streams.video[0]
        for frame in c.decode(stream):
            yield frame.to_ndarray(format="bgr24")


def display_frames(video, start: int = 0, stop: int | None = None):
    """Yield (index, image) for frames start..stop-1 (default every frame) of `video` (a
    vidrecon.video.Video): BGR (H, W, 3) when the source file has colour, else the grey frames as
    they are. Falls back to the grey frames when the source cannot be decoded again or yields a
    different frame count. A grey source decodes only the frames asked for; a colour source's
    second decoder reads from the first frame (the frames before `start` are decoded, not drawn)."""
    # lazy import: PyAV (~0.15 s) only where frames are decoded or encoded
    import av

    errors = (OSError, ValueError, IndexError, av.error.FFmpegError)
    n = len(video) if stop is None else min(int(stop), len(video))
    start = int(start)
    grey = video.frames
    src = getattr(video, "path", None)
    colour, it = None, None
    try:
        try:  # frame 0 in colour from the video's own reader: no second decoder for a grey source
            first = video.frame(0, "bgr24", keep=False)
        except (AttributeError, TypeError, ValueError, VidreconError):
            first = None
            if src is not None:
                it = _iter_bgr(Path(src))
                first = next(it, None)
        if is_colour(first) and first.shape[:2] == grey[0].shape[:2]:
            if it is None:
                it = _iter_bgr(Path(src))
                next(it, None)  # frame 0 is `first`
            colour = it
        elif it is not None:
            it.close()  # grey source: free its decoder now (it would live through the whole pass)
    except errors:  # display only: a source that cannot be decoded again gives grey pictures
        colour = None
    if colour is None:
        if hasattr(video, "iter_frames"):
            yield from video.iter_frames(start, n)  # one pass over the (possibly shared) decode
        else:
            yield from ((k, grey[k]) for k in range(start, n))
        return
    if start == 0 and n > 0:
        yield 0, first
    i = 1
    try:
        for img in colour:
            if i >= n:
                break
            if i >= start:
                yield i, img
            i += 1
    except errors:
        pass
    for j in range(max(i, start), n):  # the colour pass ended early: the rest in grey, same frame numbers
        yield j, grey[j]
