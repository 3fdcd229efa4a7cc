"""Head drop test (seed 000 section 2.5, Table 1): a free 4.5 kg sphere with the MADYMO head inertia
hits the ground through vidrecon's contact model; the quarter-wave estimate (Eq. 1) of the
stiffness from the simulated pulse is compared with the stiffness put in.

Table 1: head mass 4.5 kg, inertia (2.08e-2, 2.37e-2, 1.53e-2) kg m^2, initial position 0.02 m
above the ground, linear and angular speed from the test just before head-ground contact.
"""
from __future__ import annotations

import mujoco
import numpy as np

from vidrecon.simulate import contact as ct
from vidrecon.simulate.world import DETECT_GAP_M, DETECT_MARGIN_M, GRAVITY

TABLE1_MASS_KG = 4.5
TABLE1_INERTIA = (2.08e-2, 2.37e-2, 1.53e-2)


def drop_test(char: ct.Characteristic, speed_mps: float, mass_kg=TABLE1_MASS_KG, inertia=TABLE1_INERTIA, radius_m=0.09,
              height_m=0.02, omega_radps=(0.0, 0.0, 0.0), dt_s=0.00025, gravity=True, mu=0.0, duration_s=0.06,
              horizontal_speed_mps=0.0) -> dict:
    """Drop (throw) the sphere at `speed_mps` downwards from `height_m` (gap to the ground); return
    the pulse and the quarter-wave stiffness estimates:
      k_acc_dv = m (a_peak / dV)^2 (dV = impact speed, a_peak = peak contact acceleration),
      k_dt     = m (pi / (2 dT))^2 (dT = contact onset to peak, onset interpolated between steps)."""
    g = GRAVITY if gravity else 0.0
    xml = f"""<mujoco><option timestep="{dt_s}" integrator="Euler" gravity="0 0 {-g}"/>
<default><geom contype="0" conaffinity="0" condim="1" margin="{DETECT_MARGIN_M}" gap="{DETECT_GAP_M}"/></default>
<worldbody><geom name="ground" type="plane" size="5 5 0.1" conaffinity="1"/>
<body name="head" pos="0 0 {radius_m + height_m}"><freejoint/>
<inertial pos="0 0 0" mass="{mass_kg}" diaginertia="{inertia[0]} {inertia[1]} {inertia[2]}"/>
<geom name="s" type="sphere" size="{radius_m}" contype="1" mass="0"/></body></worldbody></mujoco>"""
    m = mujoco.MjModel.from_xml_string(xml)
    d = mujoco.MjData(m)
    d.qvel[0] = horizontal_speed_mps
    d.qvel[2] = -abs(speed_mps)
    d.qvel[3:6] = omega_radps
    table = ct.CharacteristicTable([char])
    cm = ct.ContactModel(m, [-1, 0], [0, -1], [1], [mass_kg], [0], [False], table, [[0]], [mu], head_ground=None)
    n = int(round(duration_s / dt_s))
    t = np.arange(n) * dt_s
    z = np.zeros(n)
    vz = np.zeros(n)
    vx = np.zeros(n)
    fz = np.zeros(n)
    for k in range(n):
        mujoco.mj_step1(m, d)
        d.xfrc_applied[:] = 0.0
        cm.apply(d, k)
        z[k] = d.qpos[2] - radius_m
        vz[k] = d.qvel[2]
        vx[k] = d.qvel[0]
        fz[k] = d.xfrc_applied[1, 2]
        mujoco.mj_step2(m, d)
    acc = fz / mass_kg  # contact (accelerometer minus nothing: specific force = F / m)
    on = np.nonzero(fz > 0)[0]
    if len(on) == 0:
        return {"contact": False}
    k_on = int(on[0])
    k_pk = int(np.argmax(acc))
    # impact speed and onset time: interpolate the ground crossing between steps
    frac = z[k_on - 1] / (z[k_on - 1] - z[k_on]) if k_on > 0 and z[k_on - 1] != z[k_on] else 0.0
    t_on = t[k_on - 1] + frac * dt_s if k_on > 0 else t[k_on]
    v_imp = -vz[k_on - 1] if k_on > 0 else -vz[k_on]
    a_pk = float(acc[k_pk])
    dT = float(t[k_pk] - t_on)
    off = np.nonzero((np.arange(n) > k_pk) & (fz <= 0))[0]
    v_reb = float(vz[off[0]]) if len(off) else None
    return {"contact": True, "impact_speed_mps": float(v_imp), "peak_acc_mps2": a_pk, "peak_acc_g": a_pk / 9.80665,
            "time_to_peak_s": dT,
            "k_acc_dv_Npm": ct.quarter_wave_stiffness(mass_kg, a_pk, v_imp) if v_imp > 1e-6 else None,
            "k_dt_Npm": ct.quarter_wave_stiffness(mass_kg, dt_s=dT) if dT > 0 else None, "rebound_speed_mps": v_reb,
            "restitution": (v_reb / v_imp) if v_reb is not None and v_imp > 1e-6 else None, "t": t, "acc": acc, "z": z,
            "vx": vx, "vz": vz}
