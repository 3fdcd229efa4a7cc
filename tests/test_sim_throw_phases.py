"""Throw phase split (vidrecon.simulate.run.throw_phases) against a CG path with known kinematics."""

import numpy as np
import pytest

from vidrecon.simulate.run import G_MPS2, throw_phases


def _doc(v0=12.0, t_sep=0.4, vz_sep=2.0, z_sep=1.5, z_land=0.3, mu=0.5, dt=1e-3):
    """CG carried at the vehicle speed v0 (vehicle braking 5 m/s^2 after t_sep), released with
    (v0, vz_sep) at z_sep, ballistic to z_land, then sliding at constant deceleration mu g to rest."""
    t_fly = (vz_sep + np.sqrt(vz_sep**2 + 2 * G_MPS2 * (z_sep - z_land))) / G_MPS2
    t_land = t_sep + t_fly
    t_rest = t_land + v0 / (mu * G_MPS2)
    t = np.arange(0.0, t_rest + 0.5, dt)
    x = np.where(t < t_sep, v0 * t, 0.0)
    z = np.where(t < t_sep, z_sep - vz_sep * (t_sep - t), 0.0)   # rising at vz_sep during the carry
    a = (t >= t_sep) & (t < t_land)
    ta = t[a] - t_sep
    x[a] = v0 * t_sep + v0 * ta
    z[a] = z_sep + vz_sep * ta - 0.5 * G_MPS2 * ta**2
    g = t >= t_land
    tg = np.minimum(t[g] - t_land, v0 / (mu * G_MPS2))
    x[g] = v0 * t_land + v0 * tg - 0.5 * mu * G_MPS2 * tg**2
    z[g] = z_land
    xv = v0 * t - 0.5 * 5.0 * np.maximum(t - t_sep, 0) ** 2
    doc = {"series": {"t_s": list(t), "com_x_m": list(x), "com_z_m": list(z), "vehicle_p0_x_m": list(xv)},
           "events": {"first_ground_contact_s": t_land, "last_vehicle_contact_before_landing_s": t_sep}}
    return doc, dict(t_fly=t_fly, carry=v0 * t_sep, flight=v0 * t_fly, ground=v0**2 / (2 * mu * G_MPS2))


def test_phases_match_known_kinematics():
    doc, k = _doc()
    p = throw_phases(doc)
    assert p["carry_m"] == pytest.approx(k["carry"], abs=0.02)
    assert p["flight_m"] == pytest.approx(k["flight"], abs=0.02)
    assert p["ground_m"] == pytest.approx(k["ground"], abs=0.03)
    assert p["flight_time_s"] == pytest.approx(k["t_fly"], abs=2e-3)
    assert p["flight_time_ballistic_s"] == pytest.approx(k["t_fly"], abs=2e-3)
    assert p["cg_height_at_separation_m"] == pytest.approx(1.5, abs=0.01)
    assert p["cg_speed_z_at_separation_mps"] == pytest.approx(2.0, abs=0.05)
    assert p["projection_speed_ratio"] == pytest.approx(1.0, abs=0.01)
    assert p["ground_retardation_effective"] == pytest.approx(0.5, rel=0.02)
    # Wood's slide: V_f = V_land - mu_W |V_vert|, S = V_f^2 / (2 mu_W g)
    vz_land = 2.0 - G_MPS2 * k["t_fly"]
    vf = 12.0 - 0.561 * abs(vz_land)
    assert p["ground_m_wood_slide"] == pytest.approx(vf**2 / (2 * 0.561 * G_MPS2), rel=0.01)


def test_no_landing_no_phases():
    doc, _ = _doc()
    doc["events"]["first_ground_contact_s"] = None
    assert throw_phases(doc) is None
