"""Contact model: head drop test against the quarter-wave estimate (seed 000 Eq. 1), energy,
hysteresis restitution, friction, and MuJoCo's native contact being mass-normalised."""
import math

import mujoco
import numpy as np
import pytest

from vidrecon.simulate import contact as ct
from vidrecon.simulate import droptest

KP, KA = 1.4e6, 9.7e4  # seed 000 Table 2


@pytest.mark.parametrize("K,v", [(KP, 3.0), (KP, 5.0), (KP, 7.0), (KA, 4.0), (KA, 6.0)])
def test_drop_test_quarter_wave_identifies_input_stiffness_within_5_percent(K, v):
    char = ct.Characteristic.linear("ground", K, hysteresis_slope_Npm=9e6)
    r = droptest.drop_test(char, v)  # Table 1 head: 4.5 kg, MADYMO inertia, 0.02 m drop gap, gravity on
    assert r["contact"]
    assert r["impact_speed_mps"] == pytest.approx(math.sqrt(v * v + 2 * 9.80665 * 0.02), rel=0.01)
    assert abs(r["k_acc_dv_Npm"] / K - 1) < 0.05
    # quarter-wave time to peak pi/(2 omega)
    assert r["time_to_peak_s"] == pytest.approx(math.pi / 2 / math.sqrt(K / 4.5), abs=0.0003)


def test_drop_without_gravity_is_an_exact_quarter_wave():
    r = droptest.drop_test(ct.Characteristic.linear("g", KA, hysteresis_slope_Npm=9e6), 4.0, gravity=False, dt_s=1e-4)
    assert r["k_acc_dv_Npm"] == pytest.approx(KA, rel=0.01)
    assert r["k_dt_Npm"] == pytest.approx(KA, rel=0.02)


def test_elastic_contact_conserves_energy():
    char = ct.Characteristic.linear("g", 1e5, unloading_fraction=1.0)  # unloading = loading: elastic
    r = droptest.drop_test(char, 5.0, gravity=False)
    assert r["restitution"] == pytest.approx(1.0, abs=0.005)


@pytest.mark.parametrize("ratio", [4.0, 25.0])
def test_hysteresis_slope_sets_restitution(ratio):
    # linear loading K, unloading along slope S to zero force: returned energy F^2/(2S) of
    # K d^2/2 -> restitution e = sqrt(K / S)
    K = 1e5
    r = droptest.drop_test(ct.Characteristic.linear("g", K, hysteresis_slope_Npm=ratio * K), 5.0, gravity=False)
    assert r["restitution"] == pytest.approx(math.sqrt(1 / ratio), rel=0.02)


def test_unloading_curve_returns_its_energy():
    # steep hysteresis slope, unloading curve r x loading: the rebound energy is that of the
    # unloading curve, r K d^2 / 2, plus the short steep branch (1 - r^2) F^2 / (2 S):
    # e = sqrt(r + (1 - r^2) K / S)
    K, S, r = 1e5, 1e8, 0.1
    char = ct.Characteristic.linear("g", K, hysteresis_slope_Npm=S, unloading_fraction=r)
    res = droptest.drop_test(char, 5.0, gravity=False, dt_s=1e-4)
    assert res["restitution"] == pytest.approx(math.sqrt(r + (1 - r * r) * K / S), rel=0.02)


def test_characteristic_curve_and_errors():
    c = ct.Characteristic("c", [0.0, 0.02, 0.05], [0.0, 1000.0, 4000.0])
    assert c.load(0.01) == pytest.approx(500.0)
    assert c.load(0.06) == pytest.approx(5000.0)       # last slope extrapolated
    assert c.secant(0.05) == pytest.approx(80000.0)
    assert c.max_slope() == 9e6                        # the default hysteresis slope
    with pytest.raises(Exception, match="non-decreasing"):
        ct.Characteristic("bad", [0.0, 0.02, 0.05], [0.0, 1000.0, 900.0])
    with pytest.raises(Exception, match="unknown key"):
        ct.Characteristic.from_dict("x", {"stiffnes_Npm": 1e5})


def test_friction_sliding_distance_matches_coulomb():
    # sphere sliding with friction mu: stopping distance v^2 / (2 mu g) (it also starts rolling:
    # a solid sphere rolls without slip after losing 2/7 of its speed; use a large inertia so
    # rolling is negligible and the slide is pure Coulomb)
    mu, v0 = 0.6, 4.0
    char = ct.Characteristic.linear("g", 3e5, hysteresis_slope_Npm=9e6)
    r = droptest.drop_test(char, 0.0, height_m=-0.001, horizontal_speed_mps=v0, mu=mu, inertia=(50.0, 50.0, 50.0),
                           duration_s=1.0)
    x_stop = np.trapezoid(r["vx"], dx=0.00025)
    assert x_stop == pytest.approx(v0 ** 2 / (2 * mu * 9.80665), rel=0.02)
    assert abs(r["vx"][-1]) < 0.01


def test_native_mujoco_direct_solref_is_mass_normalised():
    """Why vidrecon computes contact forces itself: with solref = (-k, -b) two spheres of different
    mass bounce with the same contact duration (stiffness per unit mass), i.e. a stated N/m
    stiffness is only reproduced for one effective mass."""
    def duration(mass):
        xml = f"""<mujoco><option timestep="0.0001" gravity="0 0 0"/><worldbody>
        <geom type="plane" size="1 1 0.1" solref="-20000 0" solimp="0.99 0.99 0.001"/>
        <body pos="0 0 0.1"><freejoint/>
          <geom type="sphere" size="0.1" mass="{mass}" solref="-20000 0" solimp="0.99 0.99 0.001"/></body>
        </worldbody></mujoco>"""
        m = mujoco.MjModel.from_xml_string(xml)
        d = mujoco.MjData(m)
        d.qvel[2] = -1.0
        steps = 0
        for _ in range(3000):
            mujoco.mj_step(m, d)
            steps += d.ncon > 0 and d.qpos[2] < 0.1
        return steps * 1e-4
    t1, t2 = duration(1.0), duration(10.0)
    assert t1 == pytest.approx(t2, rel=0.02)            # independent of mass
    assert t1 == pytest.approx(math.pi / math.sqrt(0.99 * 20000), rel=0.05)  # half period of omega^2 = d*k
