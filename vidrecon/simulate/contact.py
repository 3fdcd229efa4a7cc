"""Contact force-deformation characteristics, applied as explicit forces on top of MuJoCo.

Why not MuJoCo's own contact: MuJoCo's soft contact (solref negative = (-stiffness, -damping))
is *mass-normalised*: the force per metre of penetration it produces is d * stiffness / A, where
A = J M^-1 J^T is the inverse effective mass of the contact in the current configuration (see
docs/simulate.md). For a head on a neck on a body, A changes with posture, so a stated ground
stiffness of K_p = 1400 kN/m (seed 000 Table 2) would not be the stiffness simulated, and
loading/unloading/hysteresis cannot be expressed at all. So vidrecon lets MuJoCo do collision
detection only (geom margin -1 m, gap 1 m + buffer: contacts are reported in mjData.contact
with efc_address = -1 and generate no constraint force) and computes every pedestrian-vehicle
and pedestrian-ground force itself, per contact pair and per step, from a force-deformation
characteristic (MADYMO-style):

  loading    F = f_L(delta) while delta reaches a new maximum (virgin loading)
  unloading  from the last point (delta_prev, F_prev) along the hysteresis slope S (or the loading
             curve's slope at the maximum deflection where that is steeper):
             F = clamp(F_prev + S * (delta - delta_prev), f_U(delta), f_L(delta)),
             f_U = unloading_fraction * f_L (seed 000 baseline 0 %: unloading curve 0)
  rate       F *= (1 + r * d(delta)/dt) (Hunt-Crossley form, r in s/m: rate-dependent force proportional
             to the elastic-plastic one, no force jump at contact onset; Anderson, Long and Serre 2009)
  damping    F += c * d(delta)/dt (c in N s/m), total clipped at F >= 0 (no adhesion)
  friction   Coulomb, F_t = -mu F_n v_t / max(|v_t|, v_eps); v_eps is raised where needed so that
             the linear (stick) branch stays stable for explicit integration: mu F_n dt / (v_eps m_seg) <= alpha

delta is the penetration depth MuJoCo reports (-dist, metres), d(delta)/dt the normal approach
speed at the contact point. One contact per (pedestrian geom, environment geom) pair is used (the
deepest): pedestrian geoms are ellipsoids, which touch a plane or a convex vehicle part at one
point (as in MADYMO's ellipsoid contacts). The force acts at the contact point, on the pedestrian
body only; the vehicle is prescribed (its motion is imposed, so the reaction is not needed).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from vidrecon.errors import VidreconError


@dataclass
class Characteristic:
    """A force-deformation characteristic: piecewise-linear loading curve through (0, 0) and the
    given points (deflection m, force N), extrapolated with its last slope."""

    name: str
    deflection_m: np.ndarray
    force_N: np.ndarray
    unloading_fraction: float = 0.0
    hysteresis_slope_Npm: float = 9.0e6
    damping_Nspm: float = 0.0
    source: str = ""
    rate_spm: float = 0.0

    def __post_init__(self):
        x = np.asarray(self.deflection_m, float)
        f = np.asarray(self.force_N, float)
        if x.ndim != 1 or x.shape != f.shape or len(x) < 1:
            raise VidreconError(f"contact characteristic '{self.name}': deflection_m and force_N must be lists of the "
                                "same length")
        if x[0] != 0.0:
            x = np.concatenate([[0.0], x])
            f = np.concatenate([[0.0], f])
        if np.any(np.diff(x) <= 0) or np.any(np.diff(f) < 0) or f[0] != 0.0:
            raise VidreconError(f"contact characteristic '{self.name}': loading curve must start at (0, 0) with "
                                "increasing deflection and non-decreasing force")
        if not 0.0 <= self.unloading_fraction <= 1.0:
            raise VidreconError(f"contact characteristic '{self.name}': unloading_fraction must be in [0, 1]")
        if self.hysteresis_slope_Npm <= 0:
            raise VidreconError(f"contact characteristic '{self.name}': hysteresis_slope_Npm must be > 0")
        if self.rate_spm < 0:
            raise VidreconError(f"contact characteristic '{self.name}': rate_spm must be >= 0")
        if self.damping_Nspm < 0:
            raise VidreconError(f"contact characteristic '{self.name}': damping_Nspm must be >= 0")
        self.deflection_m, self.force_N = x, f

    @classmethod
    def linear(cls, name, stiffness_Npm, **kw):
        return cls(name, np.array([0.0, 1.0]), np.array([0.0, float(stiffness_Npm)]), **kw)

    @classmethod
    def from_dict(cls, name, d: dict, where: str = ""):
        where = where or name
        known = {"stiffness_Npm", "deflection_m", "force_N", "unloading_fraction", "hysteresis_slope_Npm",
                 "damping_Nspm", "source", "rate_spm", "note"}
        bad = set(d) - known
        if bad:
            raise VidreconError(f"{where}: unknown key(s) {sorted(bad)} (known: {sorted(known)})")
        kw = {k: d[k] for k in ("unloading_fraction", "hysteresis_slope_Npm", "damping_Nspm", "source", "rate_spm")
              if k in d}
        if "stiffness_Npm" in d:
            if "deflection_m" in d or "force_N" in d:
                raise VidreconError(f"{where}: give either stiffness_Npm or deflection_m/force_N, not both")
            return cls.linear(name, float(d["stiffness_Npm"]), **kw)
        if "deflection_m" not in d or "force_N" not in d:
            raise VidreconError(f"{where}: needs stiffness_Npm, or deflection_m and force_N")
        return cls(name, np.asarray(d["deflection_m"], float), np.asarray(d["force_N"], float), **kw)

    def scaled(self, stiffness=1.0, hysteresis=1.0, damping=1.0, damping_add=0.0, rate=1.0):
        return Characteristic(self.name, self.deflection_m.copy(), self.force_N * stiffness, self.unloading_fraction,
                              self.hysteresis_slope_Npm * hysteresis * stiffness,
                              self.damping_Nspm * damping + damping_add, self.source, self.rate_spm * rate)

    def load(self, delta):
        """Loading force f_L(delta) (N), delta in m (extrapolated with the last slope)."""
        return _pwl(self.deflection_m, self.force_N, np.asarray(delta, float))

    def max_slope(self) -> float:
        """Largest slope of the characteristic including the hysteresis slope (N/m)."""
        return float(max(np.max(np.diff(self.force_N) / np.diff(self.deflection_m)), self.hysteresis_slope_Npm))

    def secant(self, delta) -> float:
        """Secant stiffness f_L(delta)/delta (N/m)."""
        return float(self.load(delta) / delta)

    def to_dict(self) -> dict:
        return {"deflection_m": self.deflection_m.tolist(), "force_N": self.force_N.tolist(),
                "unloading_fraction": self.unloading_fraction, "hysteresis_slope_Npm": self.hysteresis_slope_Npm,
                "damping_Nspm": self.damping_Nspm, "rate_spm": self.rate_spm, "source": self.source}


def _pwl(x, f, q):
    """Piecewise-linear interpolation with linear extrapolation of the last segment."""
    slope_end = (f[-1] - f[-2]) / (x[-1] - x[-2])
    out = np.interp(q, x, f)
    over = q > x[-1]
    if np.any(over):
        out = np.where(over, f[-1] + slope_end * (q - x[-1]), out)
    return np.where(q <= 0, 0.0, out)


class CharacteristicTable:
    """Characteristics stacked into padded arrays so that a step's contacts are evaluated at once."""

    def __init__(self, chars: list[Characteristic]):
        self.chars = chars
        n = max(len(c.deflection_m) for c in chars)
        self.X = np.zeros((len(chars), n))
        self.F = np.zeros((len(chars), n))
        self.slope_end = np.zeros(len(chars))
        for i, c in enumerate(chars):
            k = len(c.deflection_m)
            self.X[i, :k] = c.deflection_m
            self.F[i, :k] = c.force_N
            # pad by continuing the last segment (keeps the curve piecewise linear)
            s = (c.force_N[-1] - c.force_N[-2]) / (c.deflection_m[-1] - c.deflection_m[-2])
            self.slope_end[i] = s
            for j in range(k, n):
                self.X[i, j] = self.X[i, j - 1] + 1.0
                self.F[i, j] = self.F[i, j - 1] + s
        self.unload = np.array([c.unloading_fraction for c in chars])
        self.S = np.array([c.hysteresis_slope_Npm for c in chars])
        self.c = np.array([c.damping_Nspm for c in chars])
        self.rate = np.array([c.rate_spm for c in chars])
        self.index = {c.name: i for i, c in enumerate(chars)}


def cross(a, b):
    """Row-wise cross product of (n, 3) arrays (much cheaper than np.cross for small n)."""
    a0, a1, a2 = a[:, 0], a[:, 1], a[:, 2]
    b0, b1, b2 = b[:, 0], b[:, 1], b[:, 2]
    return np.stack((a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0), axis=1)


# --------------------------------------------------------------------------------------------
# Quarter-wave identification (seed 000 Eq. 1)


def quarter_wave_stiffness(mass_kg, acc_peak_mps2=None, dv_mps=None, dt_s=None) -> float:
    """Contact stiffness K (N/m) from a head-ground acceleration pulse, seed 000 Eq. 1.

    Assumes the acceleration up to its peak is a quarter wave of simple harmonic motion of the mass
    m on a linear spring K (Triana and Fajardo 2013): with impact speed dV and omega = sqrt(K/m),
        x(t) = (dV/omega) sin(omega t),  a(t) = dV omega sin(omega t),
    the peak a_peak = omega dV is reached at dT = pi / (2 omega), when the speed change is dV. So
        K = m omega^2 = m (a_peak / dV)^2 = m (pi / (2 dT))^2.
    Give a_peak with dV (preferred: robust to sampling) or dT."""
    if acc_peak_mps2 is not None and dv_mps is not None:
        return float(mass_kg * (acc_peak_mps2 / dv_mps) ** 2)
    if dt_s is not None:
        return float(mass_kg * (np.pi / (2 * dt_s)) ** 2)
    raise VidreconError("quarter_wave_stiffness: give acc_peak_mps2 with dv_mps, or dt_s")


@dataclass
class PairState:
    """Per (pedestrian geom, environment geom) contact memory, dense arrays [n_ped_geoms, n_env]."""

    n_ped: int
    n_env: int
    delta_max: np.ndarray = field(init=False)
    delta_prev: np.ndarray = field(init=False)
    f_prev: np.ndarray = field(init=False)
    active: np.ndarray = field(init=False)
    cid: np.ndarray = field(init=False)

    def __post_init__(self):
        shape = (self.n_ped, self.n_env)
        self.delta_max = np.zeros(shape)
        self.delta_prev = np.zeros(shape)
        self.f_prev = np.zeros(shape)
        self.active = np.zeros(shape, bool)
        self.cid = np.full(shape, -1, int)


try:  # the per-step contact kernel is compiled with numba when available (same code runs as plain Python)
    from numba import njit as _njit

    def _jit(f):
        return _njit(cache=True, nogil=True)(f)
    HAVE_NUMBA = True
except ImportError:  # pragma: no cover
    def _jit(f):
        return f
    HAVE_NUMBA = False


@_jit
def _kernel(n, geom, dist, pos, frame, pidx, eidx, egroup, pbody, pmass, ebody, gveh, root, cvel, scom, xipos, xmat,
            X, F, slope_end, unload, S, C, RATE, static_cid, mu, c_cap, active, delta_prev, f_prev, delta_max,
            cid_state,
            best, head_i, ground_g, mode, post_id, ant_id, dt, v_eps, alpha, f_thr, xfrc, res):
    """One step of contact forces. res (float64[16]) receives: 0 vehicle bitmask, 1 ground bitmask
    (segments whose normal force against the vehicle / the ground exceeds f_thr N), 2 head vehicle
    env index (-1; head force > f_thr), 3 vehicle normal force sum, 4 ground normal force sum,
    5 max vehicle penetration, 6-8 impulse, 9-11 angular impulse about the origin, 12 head-ground
    onset side (-1 none, 0 posterior, 1 anterior), 13 head-ground pair in contact (0/1),
    14 vehicle bitmask of geometric overlap (any penetration, force or not), 15 head-vehicle
    normal force (N).
    Pairs are (pedestrian index p, environment group q): one contact (the deepest) per pedestrian
    segment and vehicle region / ground, so touching two geoms of one region is not counted twice."""
    P, G = active.shape
    for k in range(16):
        res[k] = 0.0
    res[2] = -1.0
    res[12] = -1.0
    best[:, :] = -1
    for i in range(n):
        if dist[i] >= 0.0:
            continue
        g0, g1 = geom[i, 0], geom[i, 1]
        p = pidx[g0]
        if p >= 0:
            e = eidx[g1]
        else:
            p = pidx[g1]
            e = eidx[g0]
        if p < 0 or e < 0:
            continue
        q = egroup[e]
        b = best[p, q]
        if b < 0 or dist[i] < dist[b]:
            best[p, q] = i
    vmask = 0
    gmask = 0
    omask = 0
    for p in range(P):
        for q in range(G):
            i = best[p, q]
            if i < 0:
                active[p, q] = False
                continue
            if pidx[geom[i, 0]] >= 0:
                sgn = -1.0
                e = eidx[geom[i, 1]]
            else:
                sgn = 1.0
                e = eidx[geom[i, 0]]
            nx, ny, nz = frame[i, 0] * sgn, frame[i, 1] * sgn, frame[i, 2] * sgn
            px, py, pz = pos[i, 0], pos[i, 1], pos[i, 2]
            bp = pbody[p]
            be = ebody[e]
            rb = root[bp]
            rx, ry, rz = px - scom[rb, 0], py - scom[rb, 1], pz - scom[rb, 2]
            wx, wy, wz = cvel[bp, 0], cvel[bp, 1], cvel[bp, 2]
            vpx = cvel[bp, 3] + wy * rz - wz * ry
            vpy = cvel[bp, 4] + wz * rx - wx * rz
            vpz = cvel[bp, 5] + wx * ry - wy * rx
            rb = root[be]
            rx, ry, rz = px - scom[rb, 0], py - scom[rb, 1], pz - scom[rb, 2]
            wx, wy, wz = cvel[be, 0], cvel[be, 1], cvel[be, 2]
            vex = cvel[be, 3] + wy * rz - wz * ry
            vey = cvel[be, 4] + wz * rx - wx * rz
            vez = cvel[be, 5] + wx * ry - wy * rx
            vx, vy, vz = vpx - vex, vpy - vey, vpz - vez
            vn = vx * nx + vy * ny + vz * nz
            delta = -dist[i]
            fresh = not active[p, q]
            if fresh:
                c_id = static_cid[p, q]
                if p == head_i and q == ground_g:
                    side = mode  # 1 posterior, 2 anterior, 0 auto
                    if mode == 0:
                        # contact point in the head frame: anterior if in front of the head CG
                        dx, dy, dz = px - xipos[bp, 0], py - xipos[bp, 1], pz - xipos[bp, 2]
                        lx = xmat[bp, 0] * dx + xmat[bp, 3] * dy + xmat[bp, 6] * dz
                        side = 2 if lx > 0.0 else 1
                    c_id = ant_id if side == 2 else post_id
                    res[12] = 1.0 if side == 2 else 0.0
            else:
                c_id = cid_state[p, q]
            if p == head_i and q == ground_g:
                res[13] = 1.0
            if c_id < 0:
                active[p, q] = False
                continue
            # loading curve
            nk = X.shape[1]
            if delta >= X[c_id, nk - 1]:
                fl = F[c_id, nk - 1] + slope_end[c_id] * (delta - X[c_id, nk - 1])
            else:
                j = 0
                while j < nk - 2 and delta >= X[c_id, j + 1]:
                    j += 1
                fl = F[c_id, j] + (F[c_id, j + 1] - F[c_id, j]) * (delta - X[c_id, j]) / (X[c_id, j + 1] - X[c_id, j])
            fu = unload[c_id] * fl
            if fresh or delta >= delta_max[p, q]:
                fh = fl
                dmax = delta
            else:
                # unloading slope: the stated one, or the loading curve's slope at the maximum
                # deflection if steeper (spring-back of a stiff part, e.g. bottoming on the engine)
                dm = delta_max[p, q]
                s_un = S[c_id]
                if dm >= X[c_id, nk - 1]:
                    s_loc = slope_end[c_id]
                else:
                    jj = 0
                    while jj < nk - 2 and dm >= X[c_id, jj + 1]:
                        jj += 1
                    s_loc = (F[c_id, jj + 1] - F[c_id, jj]) / (X[c_id, jj + 1] - X[c_id, jj])
                if s_loc > s_un:
                    s_un = s_loc
                fh = f_prev[p, q] + s_un * (delta - delta_prev[p, q])
                if fh > fl:
                    fh = fl
                if fh < fu:
                    fh = fu
                dmax = delta_max[p, q]
            c = C[c_id]
            if c > c_cap[p]:
                c = c_cap[p]
            fn = fh * (1.0 - RATE[c_id] * vn) - c * vn
            if fn < 0.0:
                fn = 0.0
            # friction (regularised Coulomb, stability-limited)
            tx, ty, tz = vx - vn * nx, vy - vn * ny, vz - vn * nz
            vts = (tx * tx + ty * ty + tz * tz) ** 0.5
            m_ = mu[q]
            ve_ = m_ * fn * dt / (alpha * max(pmass[p], 1e-6))
            if ve_ < v_eps:
                ve_ = v_eps
            den = vts if vts > ve_ else ve_
            ft = m_ * fn / den
            Fx = fn * nx - ft * tx
            Fy = fn * ny - ft * ty
            Fz = fn * nz - ft * tz
            ax, ay, az = px - xipos[bp, 0], py - xipos[bp, 1], pz - xipos[bp, 2]
            xfrc[bp, 0] += Fx
            xfrc[bp, 1] += Fy
            xfrc[bp, 2] += Fz
            xfrc[bp, 3] += ay * Fz - az * Fy
            xfrc[bp, 4] += az * Fx - ax * Fz
            xfrc[bp, 5] += ax * Fy - ay * Fx
            res[6] += Fx * dt
            res[7] += Fy * dt
            res[8] += Fz * dt
            res[9] += (py * Fz - pz * Fy) * dt
            res[10] += (pz * Fx - px * Fz) * dt
            res[11] += (px * Fy - py * Fx) * dt
            active[p, q] = True
            delta_prev[p, q] = delta
            f_prev[p, q] = fh
            delta_max[p, q] = dmax
            cid_state[p, q] = c_id
            if gveh[q]:
                omask |= 1 << p
                if fn > f_thr:
                    vmask |= 1 << p
                    if p == head_i and res[2] < 0:
                        res[2] = e
                res[3] += fn
                if p == head_i:
                    res[15] += fn
                if delta > res[5]:
                    res[5] = delta
            else:
                if fn > f_thr:
                    gmask |= 1 << p
                res[4] += fn
    res[0] = vmask
    res[1] = gmask
    res[14] = omask


class ContactModel:
    """Computes and applies the contact forces of one step (between mj_step1 and mj_step2).

    ped_geom_index / env_geom_index: geom id -> pedestrian / environment index (-1 = neither).
    static_cid[p, q]: characteristic id for pedestrian index p against environment group q
    (-1 = no force). head_ground: None, or (head_index, ground_group_index, mode, posterior_id,
    anterior_id) with mode "auto" (side chosen at contact onset from where the head touches:
    anterior if the contact point is in front of the head CG in the head frame), "posterior" or
    "anterior". mu[q]: friction coefficient against environment group q.
    """

    MODES = {"auto": 0, "posterior": 1, "anterior": 2}

    def __init__(self, model, ped_geom_index, env_geom_index, ped_body, ped_mass, env_body, group_is_vehicle,
                 table: CharacteristicTable, static_cid, mu, head_ground=None, v_eps=0.05, alpha=0.3, env_group=None,
                 force_threshold_N=0.0):
        """Per group q (environment geoms sharing a characteristic: the ground, each vehicle region):
        group_is_vehicle[q], mu[q], static_cid[p, q]; env_group[e] = q (default: one group per geom)."""
        self.m = model
        self.pidx = np.ascontiguousarray(ped_geom_index, np.int64)
        self.eidx = np.ascontiguousarray(env_geom_index, np.int64)
        self.pbody = np.ascontiguousarray(ped_body, np.int64)
        self.pmass = np.ascontiguousarray(ped_mass, float)
        self.ebody = np.ascontiguousarray(env_body, np.int64)
        self.gveh = np.ascontiguousarray(group_is_vehicle, np.bool_)
        self.egroup = np.ascontiguousarray(np.arange(len(self.ebody)) if env_group is None else env_group, np.int64)
        self.table = table
        self.static_cid = np.ascontiguousarray(static_cid, np.int64)
        self.mu = np.ascontiguousarray(mu, float)
        self.head_ground = head_ground
        if head_ground is None:
            self._hg = (-1, -1, 0, -1, -1)
        else:
            hi, ge, mode, post, ant = head_ground
            self._hg = (int(hi), int(ge), self.MODES[mode], int(post), int(ant))
        self.v_eps = float(v_eps)
        self.alpha = float(alpha)
        self.force_threshold_N = float(force_threshold_N)
        self.last_overlap_mask = 0         # vehicle overlap bitmask of the last step (geometric)
        self.last_head_vehicle_force_N = 0.0
        self.n_groups = len(self.gveh)
        self.state = PairState(len(self.pbody), self.n_groups)
        self.root = np.ascontiguousarray(model.body_rootid, np.int64)
        self.dt = float(model.opt.timestep)
        self.c_cap = self.alpha * self.pmass / self.dt  # max damping (N s/m) per pedestrian index
        self.impulse = np.zeros(3)        # sum F dt applied to the pedestrian (N s)
        self.ang_impulse = np.zeros(3)    # sum (p x F) dt about the world origin (N m s)
        self.head_sides = []              # (onset step, side) of each head-ground contact
        self._best = np.full((len(self.pbody), self.n_groups), -1, np.int64)
        self._res = np.zeros(16)
        self._empty_geom = np.zeros((0, 2), np.int32)
        self._X = np.ascontiguousarray(table.X)
        self._F = np.ascontiguousarray(table.F)

    def reset_memory(self):
        self.state = PairState(len(self.pbody), self.n_groups)

    def apply(self, d, step: int = 0, record_impulse=True):
        """Add this step's contact forces to d.xfrc_applied. Returns (vehicle bitmask, ground
        bitmask (segments carrying a normal force > force_threshold_N), head vehicle env index or -1,
        total normal force on the pedestrian from the vehicle and from the ground (N), max penetration
        into the vehicle (m))."""
        n = d.ncon
        st = self.state
        if n == 0:
            st.active[:] = False
            self.last_overlap_mask = 0
            self.last_head_vehicle_force_N = 0.0
            return 0, 0, -1, 0.0, 0.0, 0.0
        con = d.contact
        r = self._res
        hi, ge, mode, post, ant = self._hg
        t = self.table
        _kernel(n, con.geom, con.dist, con.pos, con.frame, self.pidx, self.eidx, self.egroup, self.pbody, self.pmass,
                self.ebody, self.gveh, self.root, d.cvel, d.subtree_com, d.xipos, d.xmat, self._X, self._F,
                t.slope_end, t.unload, t.S, t.c, t.rate, self.static_cid, self.mu, self.c_cap, st.active,
                st.delta_prev, st.f_prev, st.delta_max,
                st.cid, self._best, hi, ge, mode, post, ant, self.dt, self.v_eps, self.alpha, self.force_threshold_N,
                d.xfrc_applied, r)
        self.last_overlap_mask = int(r[14])
        self.last_head_vehicle_force_N = float(r[15])
        if record_impulse:
            self.impulse += r[6:9]
            self.ang_impulse += r[9:12]
        if r[12] >= 0:
            self.head_sides.append((int(step), "anterior" if r[12] > 0.5 else "posterior"))
        return int(r[0]), int(r[1]), int(r[2]), float(r[3]), float(r[4]), float(r[5])
