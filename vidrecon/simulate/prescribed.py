"""The prescribed vehicle motion table (vehicle_motion.csv) and its synthetic stand-in.

Format (written by the motion stage into the run's output folder):
    # comment lines start with '#'
    t_s,x_m,z_m,pitch_rad
t_s from the first video frame, fixed step; x_m, z_m: world position of the vehicle reference
point P0 (X along travel, Z up); pitch_rad: rotation about +Y, nose-down positive, relative to
the first frame.

Between rows the position is interpolated linearly and the velocity is the slope of that
segment (so position and velocity are consistent). After the last row the vehicle continues with
the last row's velocity; from `brake_onset_after_s` after the last row it is reduced by
`decel_after_mps2` until it stops (0 = constant velocity); z and pitch are held. Before the first
row nothing is simulated.
"""
from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vidrecon import __version__
from vidrecon.errors import VidreconError

HEADER = ["t_s", "x_m", "z_m", "pitch_rad"]


@dataclass
class MotionTable:
    t: np.ndarray
    x: np.ndarray
    z: np.ndarray
    pitch: np.ndarray
    source: str
    comments: list
    decel_after_mps2: float = 0.0
    brake_onset_after_s: float = 0.0  # braking starts this long after the last row (s)

    @property
    def step_s(self) -> float:
        return float(self.t[1] - self.t[0])

    def sample(self, ts):
        """Arrays (x, z, pitch, vx, vz, pitch_rate) at times ts (s, table time)."""
        ts = np.asarray(ts, float)
        t, n = self.t, len(self.t)
        i = np.clip(np.searchsorted(t, ts, side="right") - 1, 0, n - 2)
        h = t[i + 1] - t[i]
        u = (ts - t[i]) / h
        out = []
        for y in (self.x, self.z, self.pitch):
            out.append(y[i] + u * (y[i + 1] - y[i]))
        for y in (self.x, self.z, self.pitch):
            out.append((y[i + 1] - y[i]) / h)
        x, z, p, vx, vz, w = out
        after = ts > t[-1]
        if np.any(after):
            v_end = (self.x[-1] - self.x[-2]) / (t[-1] - t[-2])
            tau = ts[after] - t[-1]
            a = abs(self.decel_after_mps2) * np.sign(v_end)
            if a != 0.0:
                t_on = max(float(self.brake_onset_after_s), 0.0)
                t_stop = v_end / a
                tb = np.clip(tau - t_on, 0.0, t_stop)
                x[after] = self.x[-1] + v_end * (np.minimum(tau, t_on) + tb) - 0.5 * a * tb ** 2
                vx[after] = np.where(tau < t_on, v_end, np.where(tau - t_on < t_stop, v_end - a * (tau - t_on), 0.0))
            else:
                x[after] = self.x[-1] + v_end * tau
                vx[after] = v_end
            z[after] = self.z[-1]
            p[after] = self.pitch[-1]
            vz[after] = 0.0
            w[after] = 0.0
        return x, z, p, vx, vz, w


def parse_motion_table(text: str, source: str = "vehicle_motion.csv") -> MotionTable:
    """Parse the CSV text; raise VidreconError naming the file and the problem."""
    comments, rows = [], []
    header = None
    for ln, line in enumerate(io.StringIO(text), 1):
        s = line.strip()
        if not s:
            continue
        if s.startswith("#"):
            comments.append(s[1:].strip())
            continue
        cells = [c.strip() for c in s.split(",")]
        if header is None:
            header = cells
            missing = [h for h in HEADER if h not in header]
            if missing:
                raise VidreconError(f"{source}: header must have {','.join(HEADER)} (missing {', '.join(missing)}; got "
                                    f"{s})")
            idx = [header.index(h) for h in HEADER]
            continue
        try:
            rows.append([float(cells[k]) for k in idx])
        except (ValueError, IndexError):
            raise VidreconError(f"{source}: line {ln}: expected numbers for {','.join(HEADER)}, got '{s}'") from None
    if header is None or len(rows) < 2:
        raise VidreconError(f"{source}: needs a header and at least two rows")
    a = np.asarray(rows)
    t = a[:, 0]
    dt = np.diff(t)
    if np.any(dt <= 0):
        k = int(np.argmax(dt <= 0))
        raise VidreconError(f"{source}: t_s must increase (row {k + 2})")
    if np.max(np.abs(dt - dt.mean())) > 1e-6 + 1e-4 * dt.mean():
        raise VidreconError(f"{source}: t_s must have a fixed step (found steps {dt.min():.6g}..{dt.max():.6g} s)")
    if not np.all(np.isfinite(a)):
        raise VidreconError(f"{source}: non-finite values")
    return MotionTable(t=t, x=a[:, 1], z=a[:, 2], pitch=a[:, 3], source=source, comments=comments)


def load_motion_table(path) -> MotionTable:
    path = Path(path)
    if not path.exists():
        raise VidreconError(f"{path}: vehicle motion table not found (run the motion stage first, or give "
                            "vehicle.motion.speed_kph to synthesise one)")
    return parse_motion_table(path.read_text(), str(path))


def synthetic_table_text(x0_m: float, z0_m: float, speed_mps: float, duration_s: float, step_s: float = 0.001,
                         brake_start_s: float | None = None, brake_decel_mps2: float = 0.0, note: str = "") -> str:
    """A vehicle_motion.csv (same format as the motion stage's) for constant speed, optionally
    followed by constant deceleration from brake_start_s (table time) to standstill. z and pitch
    are constant (nose dive under braking is not modelled)."""
    n = int(round(duration_s / step_s)) + 1
    t = np.arange(n) * step_s
    x = x0_m + speed_mps * t
    if brake_start_s is not None and brake_decel_mps2 > 0:
        tb = np.clip(t - brake_start_s, 0.0, speed_mps / brake_decel_mps2)
        x = x0_m + speed_mps * np.minimum(t, brake_start_s) + speed_mps * tb - 0.5 * brake_decel_mps2 * tb ** 2
    buf = io.StringIO()
    buf.write(f"# vidrecon {__version__} synthetic prescribed vehicle motion of P0 (world X along travel, Z up); "
              "pitch about +Y, nose-down positive, relative to the first row\n")
    buf.write(
        f"# synthetic: speed {speed_mps:.6g} m/s"
        + (
            f", braking {brake_decel_mps2:.6g} m/s^2 from t_s = {brake_start_s:.6g} s"
            if brake_start_s is not None and brake_decel_mps2 > 0
            else ", constant"
        )
        + (f"; {note}" if note else "")
        + "\n"
    )
    buf.write(",".join(HEADER) + "\n")
    for a, b in zip(t, x):
        buf.write(f"{a:.6f},{b:.6f},{z0_m:.6f},{0.0:.8f}\n")
    return buf.getvalue()
