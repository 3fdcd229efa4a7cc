"""The clock of a clip: the time (s) of every frame, in one place.

Every module asks a `Clock` for frame times, the frame interval and the impact time; none divides
a frame number by a rate itself (tests/test_clock.py checks the source for that).

Where the times come from (`Clock.from_pts` / `Clock.from_stamps`, called by
`vidrecon.video.open_video`):
- a video file with timestamps: the container's presentation timestamps (s, container clock);
- the case's `fps`, when given, rescales them by container_fps / fps, keeping their irregular
  spacing (a high-speed clip in a nominal 25/30 fps container); a declared fps that the container
  contradicts wins, and the container's rate is kept as `container_fps` for the record
  (diagnose's frame_timing weighs the two). A case fps within SAME_RATE of the timestamps' own
  rate (1 / their median spacing) is that rate: the timestamps are used as they are (a variable
  frame rate file, whose average rate differs from its nominal one by a few %);
- no usable timestamps (packets sharing one pts, none at all) or a folder of images: frame k is at
  k / fps (the case's fps, else the container's declared rate; a folder needs the case's fps).

t = 0 is the first frame: the first timestamp (`offset_s`, e.g. 10.0 s for a clip cut from a
longer recording) is subtracted, so a clip whose first pts is not 0 gives the same times, speeds
and diagnosis as one starting at 0. The nominal `frame_interval_s` is the median spacing of the
times (1 / fps for evenly spaced frames); `rate_hz` is its inverse.

Once the timing is diagnosed (`vidrecon.timing.prepare_timing`: duplicated frames and hidden
drops) the re-timed clock is `clock.retimed(times, duplicates)`: same frames, corrected times, the
nominal interval of the recording. The impact time is `clock.impact_s(impact_frame)`.

An interlaced clip tracked per field has the clock of its fields (`clock.fields(order)`): two samples
per frame, the second field 1 / (2 fps) after the first; the case's frame numbers (picks, impact)
name frames, and `sample_of_frame` turns one into its first field's sample.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np


def _median_interval(t) -> float:
    return float(np.median(np.diff(t))) if len(t) > 1 else 1.0


SAME_RATE = 0.03  # a case fps within 3 % of the container's timestamp rate is that rate (not a high-speed clip)


def same_rate(a: float, b: float) -> bool:
    """Two frame rates (1/s) within SAME_RATE of each other."""
    return abs(a / b - 1) <= SAME_RATE


def _stamp_rate(stamps, container_fps) -> float:
    """Nominal rate (1/s) of a file's timestamps: 1 / their median spacing (the declared rate if
    they have none). A variable-rate file's average (`container_fps`) can differ by a few %."""
    dt = _median_interval(stamps)
    return 1.0 / dt if len(stamps) > 1 and dt > 0 else float(container_fps)


@dataclass(frozen=True)
class Clock:
    """Frame k is at `times_s[k]` (s, t = 0 at frame 0). `fps` is the rate the times are based on
    (the case's fps when given, else the container's declared rate, else 1 / frame_interval_s)."""

    times_s: np.ndarray
    fps: float
    container_fps: float | None = None
    offset_s: float = 0.0  # the container's first timestamp (s), subtracted from every frame's
    source: str = "evenly spaced"
    frame_interval_s: float = 0.0  # nominal interval (s): median spacing of the recorded times
    duplicates: tuple = ()  # frames that repeat the previous image (same instant), once diagnosed
    stamps_s: np.ndarray | None = field(default=None, repr=False)  # container times - offset_s (s), if any
    # per-field clock of an interlaced clip (`fields`): "top" | "bottom" (the field captured first), the
    # clock of its whole frames; None for a clock of frames
    field_order: str | None = None
    frame_clock: Clock | None = field(default=None, repr=False)

    def __post_init__(self):
        object.__setattr__(self, "times_s", np.asarray(self.times_s, float))
        if not self.frame_interval_s:
            object.__setattr__(self, "frame_interval_s", _median_interval(self.times_s))

    # ---- construction ---------------------------------------------------------------------------
    @classmethod
    def evenly(cls, n: int, fps: float, **kw) -> Clock:
        """n frames at 1 / fps s apart from t = 0."""
        return cls(np.arange(int(n)) / float(fps), float(fps), **kw)

    @classmethod
    def from_stamps(cls, stamps_s, container_fps: float | None, fps: float | None = None,
                    offset_s: float | None = None) -> Clock:
        """The clock of a file whose frames carry `stamps_s` (s; nan where unknown), declaring
        `container_fps`, with the case's `fps` (None: not declared). See the module doc.
        `offset_s` given: the stamps are already counted from the first frame, which was at offset_s."""
        stamps = np.asarray(stamps_s, float)
        n = len(stamps)
        if np.any(~np.isfinite(stamps)):
            return cls.evenly(n, fps or container_fps, container_fps=container_fps,
                              source=f"no usable timestamps: evenly at {'the case' if fps else 'the container'}'s fps")
        if offset_s is None:
            offset_s = float(stamps[0]) if n else 0.0
            stamps = stamps - offset_s
        kw = {"offset_s": float(offset_s), "stamps_s": stamps}
        if fps is not None and not container_fps:
            return cls.evenly(n, fps, container_fps=None, source="the case's fps (the container declares no rate)",
                              **kw)
        if fps is not None and same_rate(_stamp_rate(stamps, container_fps), fps):
            why = f"container timestamps (the case's fps {fps:g} is the container's rate, {container_fps:g} fps)"
            return cls(stamps, float(fps), container_fps, source=why, **kw)
        if fps is not None:
            why = f"container timestamps rescaled to the case's fps (container {container_fps:g} fps)"
            return cls(stamps * (container_fps / fps), float(fps), container_fps, source=why, **kw)
        eff = container_fps if container_fps is not None else 1.0 / _median_interval(stamps)
        return cls(stamps, float(eff), container_fps, source="container timestamps", **kw)

    @classmethod
    def from_pts(cls, pts, time_base, container_fps: float | None, fps: float | None = None) -> Clock:
        """The clock of a file from its packets' integer `pts` in units of `time_base` (a Fraction):
        the first pts is subtracted in integer ticks, so a clip whose first frame is at 10 s gives
        bit-for-bit the times of the same clip starting at 0."""
        pts = np.asarray(pts, np.int64)
        num, den = time_base.numerator, time_base.denominator
        ticks = (pts - pts[0]).astype(float) if len(pts) else pts.astype(float)
        offset = float(pts[0]) * num / den if len(pts) else 0.0
        return cls.from_stamps(ticks * num / den, container_fps, fps, offset_s=offset)

    @classmethod
    def image_folder(cls, n: int, fps: float) -> Clock:
        return cls.evenly(n, fps, source="a folder of images: evenly at the case's fps")

    def with_fps(self, fps: float) -> Clock:
        """This clip's clock had the case declared `fps` (what a re-opened clip would give)."""
        if self.frame_clock is not None:
            return self.frame_clock.with_fps(fps).fields(self.field_order)
        if self.stamps_s is not None:
            return Clock.from_stamps(self.stamps_s, self.container_fps, fps, offset_s=self.offset_s)
        return Clock.evenly(len(self), fps, container_fps=self.container_fps,
                            source=self.source.replace("the container", "the case"))

    def fields(self, order: str) -> Clock:
        """The clock of an interlaced clip's fields, field order `order` ("top": the even rows are
        captured first, "bottom": the odd rows): sample 2k is frame k's first field, at the frame's
        time; sample 2k + 1 its second field, half a nominal frame interval (1 / (2 fps)) later."""
        if order not in ("top", "bottom"):
            raise ValueError(f"field order {order!r}: 'top' or 'bottom'")
        if self.field_order is not None:
            raise ValueError("this clock is already a clock of fields")
        half = self.frame_interval_s / 2
        t = np.column_stack([self.times_s, self.times_s + half]).ravel()
        return replace(self, times_s=t, fps=2 * self.fps, frame_interval_s=half, duplicates=(),
                       source=f"{self.source}; interlaced, {order} field first: two fields per frame, "
                              f"the second {half:g} s after the first", field_order=order, frame_clock=self)

    @property
    def samples_per_frame(self) -> int:
        """Samples (clock entries) per recorded frame: 2 for a clock of fields, else 1."""
        return 1 if self.field_order is None else 2

    def sample_of_frame(self, frame: int) -> int:
        """The clock entry of the case's frame number `frame` (its first field for a clock of fields)."""
        return int(frame) * self.samples_per_frame

    def retimed(self, times_s, duplicates=()) -> Clock:
        """The clock after timing diagnosis: corrected `times_s` per frame, `duplicates` frames."""
        return replace(self, times_s=np.asarray(times_s, float), duplicates=tuple(int(k) for k in duplicates),
                       source=self.source + ", re-timed (duplicated/dropped frames)")

    # ---- questions ------------------------------------------------------------------------------
    @property
    def stamp_rate_hz(self) -> float | None:
        """Rate (1/s) of the container's own timestamps (1 / their median spacing); None without them."""
        if self.stamps_s is None or len(self.stamps_s) < 3:
            return None
        return _stamp_rate(self.stamps_s, self.container_fps)

    def __len__(self):
        return len(self.times_s)

    @property
    def rate_hz(self) -> float:
        """Nominal frame rate (1/s): 1 / frame_interval_s."""
        return 1.0 / self.frame_interval_s

    def time_of_frame(self, f):
        """Time (s) of frame f (int, float or array; fractional frames interpolated, clamped to the clip)."""
        out = np.interp(f, np.arange(len(self.times_s)), self.times_s)
        return float(out) if np.ndim(out) == 0 else out

    def times(self, frames) -> np.ndarray:
        """Times (s) of integer frame numbers (array)."""
        return self.times_s[np.asarray(frames, int)]

    def impact_s(self, impact_frame) -> float | None:
        """Time (s) of the case's impact frame (None when the case gives none; clamped to the clip
        like `time_of_frame`: `in_clip` tells whether the frame is in it)."""
        return None if impact_frame is None else self.time_of_frame(self.sample_of_frame(impact_frame))

    def in_clip(self, frame) -> bool:
        """The case's frame number `frame` is in the clip."""
        return frame is not None and 0 <= self.sample_of_frame(frame) < len(self.times_s)
