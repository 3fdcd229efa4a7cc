"""Vehicle geometry from the profile, P0 placement and pitch sign; pedestrian scaling."""
import math

import mujoco
import numpy as np
import pytest

from vidrecon.errors import VidreconError
from vidrecon.simulate import pedestrian as ped
from vidrecon.simulate import run as sim_run
from vidrecon.simulate import vehicle as veh

REF = [0.9, 0.31]  # P0 in the profile frame


def _world(bleh=0.0):
    scn = {"vehicle": {"profile": "peugeot_307", "reference_in_profile_m": REF, "bleh_m": bleh,
                       "motion": {"speed_kph": 30.0}},
           "pedestrian": {"height_m": 1.75, "mass_kg": 75.0, "x_m": 50.0}}
    res, conf = sim_run.prepare(scn, None)
    w, _, _ = sim_run.build_world(res, conf)
    return res, w


def _ray_down(w, x, y=0.0):
    geomid = np.zeros(1, np.int32)
    ped_body = w.ped_bodies[0]
    dist = mujoco.mj_ray(w.model, w.data, np.array([x, y, 5.0]), np.array([0.0, 0.0, -1.0]), None, 1, ped_body, geomid)
    return 5.0 - dist, w.model.geom(int(geomid[0])).name


def _place(w, x0, z0, pitch=0.0):
    w.data.qpos[w.veh_qadr] = (x0, z0, pitch)
    mujoco.mj_forward(w.model, w.data)


def test_profile_heights_and_front_position_through_p0():
    res, w = _world(bleh=0.70)
    x0, z0 = 2.0, REF[1]            # P0 world position: profile ground on z = 0
    _place(w, x0, z0)
    front = x0 + REF[0]             # world X of the front-most point (s = 0)
    prof = res["vehicle"]["profile_data"]
    r = prof["bonnet_leading_edge"]["radius_m"]
    s_ble = prof["bonnet_leading_edge"]["x_setback_m"]
    z, name = _ray_down(w, front - (s_ble + r) + 0.005)  # 5 mm in front of the edge's top line
    assert name == "bonnet_leading_edge"
    assert z == pytest.approx(0.70 - (r - math.sqrt(r * r - 0.005 ** 2)), abs=1e-6)   # BLEH override honoured
    # bonnet rear end height = BLEH + L sin(angle)
    a = math.radians(prof["bonnet"]["angle_deg"])
    s_end = s_ble + r + prof["bonnet"]["length_m"] * math.cos(a)
    z, name = _ray_down(w, front - s_end + 0.01)
    assert name == ("bonnet") and z == pytest.approx(
        0.70 + (prof["bonnet"]["length_m"] * math.cos(a) - 0.01) * math.tan(a), abs=1e-4
    )
    z, name = _ray_down(w, front - s_end - 0.2)   # further back: windscreen
    assert name == "windscreen"
    # horizontal ray at bumper height hits the bumper face at the front-most point
    geomid = np.zeros(1, np.int32)
    dist = mujoco.mj_ray(w.model, w.data, np.array([front + 1.0, 0.0, prof["bumper"]["height_m"]]),
                         np.array([-1.0, 0.0, 0.0]), None, 1, w.ped_bodies[0], geomid)
    assert w.model.geom(int(geomid[0])).name == "bumper" and dist == pytest.approx(1.0, abs=1e-6)


def test_positive_pitch_is_nose_down_about_p0():
    res, w = _world(bleh=0.70)
    x0, z0 = 2.0, REF[1]
    prof = res["vehicle"]["profile_data"]
    s = prof["bonnet_leading_edge"]["x_setback_m"] + prof["bonnet_leading_edge"]["radius_m"]
    xq = x0 + REF[0] - s
    _place(w, x0, z0, 0.0)
    z_flat, _ = _ray_down(w, xq)
    th = 0.03
    _place(w, x0, z0, th)
    # the edge top, (REF[0] - s) ahead of P0 and (0.70 - REF[1]) above it, rotated about +Y by th
    dx, dz = REF[0] - s, 0.70 - REF[1]
    x_new = x0 + dx * math.cos(th) + dz * math.sin(th)
    z_new = z0 - dx * math.sin(th) + dz * math.cos(th)
    z_pitched, _ = _ray_down(w, x_new)
    assert z_pitched < z_flat - 0.01                       # nose down
    assert z_pitched == pytest.approx(z_new, abs=2e-3)     # rotation about P0 (capsule top, small tilt)


def test_profile_errors_name_the_problem(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text((veh.project_root() / "calib/vehicles/peugeot_307.toml").read_text().replace("[roof]", "[rooff]"))
    with pytest.raises(VidreconError, match="rooff"):
        veh.load_profile(str(p))
    prof = veh.load_profile("peugeot_307")
    with pytest.raises(VidreconError, match="roof.height_m"):
        veh.profile_outline(prof, bleh_m=1.6)


@pytest.mark.parametrize("sex", ["male", "female"])
def test_pedestrian_mass_and_stature(sex):
    res, w = _world()
    pm = ped.build(1.62, 58.0, sex)
    assert pm["total_mass_kg"] == pytest.approx(58.0, rel=1e-9)
    scn = {"vehicle": {"profile": "generic_sedan", "motion": {"speed_kph": 30.0}},
           "pedestrian": {"height_m": 1.62, "mass_kg": 58.0, "sex": sex, "posture": "standing",
                          "joint_angles_deg": {j: 0.0 for j in ped.POSTURES["standing"]}}}
    res, conf = sim_run.prepare(scn, {"sim.stand_penetration_m": 0.0})
    w, _, _ = sim_run.build_world(res, conf)
    m, d = w.model, w.data
    assert sum(m.body_mass[b] for b in w.ped_bodies) == pytest.approx(58.0)
    gh = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "g_head")
    top = d.geom_xpos[gh][2] + m.geom_size[gh][2]
    assert top == pytest.approx(1.62, abs=0.005)           # upright: head top at the stature
    low = min(d.geom_xpos[g][2] - m.geom_size[g][2] for g in np.nonzero(w.ped_geom_index >= 0)[0])
    assert low == pytest.approx(0.0, abs=1e-6)
    assert d.xpos[w.ped_bodies[0]][2] == pytest.approx(pm["hip_joint_height_m"], abs=1e-6)
    assert 0.49 < pm["hip_joint_height_m"] / 1.62 < 0.54


def test_head_inertia_follows_table1_at_the_reference():
    M = 4.5 / (0.0694 * (1 - ped.NECK_MASS_SHARE))   # body mass whose head is 4.5 kg
    pm = ped.build(1.74, M, "male")
    h = pm["segments"]["head"]
    assert h["mass"] == pytest.approx(4.5)
    assert h["inertia"] == pytest.approx([2.08e-2, 2.37e-2, 1.53e-2])


def test_joint_angle_checks():
    with pytest.raises(VidreconError, match="knee_l"):
        ped.posture_angles("standing", {"knee_l": -20})
    with pytest.raises(VidreconError, match="unknown joint"):
        ped.posture_angles("standing", offsets={"hip_flexion": 5})
    a = ped.posture_angles("walking", offsets={"hip_flex_l": 5})
    assert a["hip_flex_l"] == ped.POSTURES["walking"]["hip_flex_l"] + 5
