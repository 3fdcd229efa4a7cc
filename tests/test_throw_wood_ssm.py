"""Wood's single-segment model (seed 003 eq. 9-10): hand-worked impact values and physics."""
import math

import pytest

from vidrecon.throw import handcalc as hc
from vidrecon.throw import wood_ssm as w

G = 9.81


def params(**kw):
    base = dict(vehicle_mass_kg=1200.0, ped_mass_kg=70.0, ped_height_m=1.75, cg_height_m=1.0, gyration_m=0.4,
                bonnet_edge_height_m=0.75, bonnet_angle_rad=0.25, half_width_m=0.13, mu_p=0.66, mu_v=0.7)
    base.update(kw)
    return w.SSMParams(**base)


def test_primary_impact_hand_worked():
    # plastic impact at the bonnet edge, h = 1.0 - 0.75 = 0.25 m below the CG, k = 0.4 m:
    # J = V0 / (1/mv + 1/mp + h^2/(mp k^2)) = 15 / (0.000833333 + 0.0142857143 + 0.0625/11.2)
    #   = 15 / (0.000833333 + 0.0142857143 + 0.0055803571) = 15 / 0.0206994048 = 724.6585 N s
    # vx = J/mp = 10.35226 m/s; omega = h J/(mp k^2) = 0.25*724.6585/11.2 = 16.17541 rad/s
    # V1 = V0 - J/mv = 15 - 0.6038821 = 14.39612 m/s
    j, vx, om, v1 = w.primary_impact(15.0, params())
    assert j == pytest.approx(15.0 / (1 / 1200 + 1 / 70 + 0.0625 / 11.2), rel=1e-12)
    assert j == pytest.approx(724.6585, abs=1e-3)
    assert vx == pytest.approx(10.35226, abs=1e-4)
    assert om == pytest.approx(16.17541, abs=1e-4)
    assert v1 == pytest.approx(14.39612, abs=1e-4)
    # the contact point (0.25 m below the CG) moves with the vehicle: vx + omega h = V1
    assert vx + om * 0.25 == pytest.approx(v1, rel=1e-12)
    # momentum is conserved, kinetic energy is lost (plastic)
    assert 1200 * 15.0 == pytest.approx(1200 * v1 + 70 * vx, rel=1e-12)
    ke0 = 0.5 * 1200 * 15.0**2
    ke1 = 0.5 * 1200 * v1**2 + 0.5 * 70 * vx**2 + 0.5 * 70 * 0.4**2 * om**2
    assert ke1 < ke0


def test_eq9_terms():
    p = params()
    r = w.simulate(15.0, p)
    # the k^2 theta(tp-)/h term is the CG's travel between primary and secondary impact, vx * t
    assert r.wrap_distance_m == pytest.approx(0.4**2 * r.theta_secondary_rad / 0.25, rel=1e-12)
    assert r.wrap_distance_m == pytest.approx(r.vx_after_primary_mps * r.t_secondary_s, rel=1e-12)
    # theta(tp-) = omega t (eq. 10 solved implicitly)
    assert r.theta_secondary_rad == pytest.approx(r.omega_after_primary_radps * r.t_secondary_s, rel=1e-12)
    # the remainder is Searle's distance from H2 = hcg - bw = 0.87 m
    assert r.h2_m == pytest.approx(0.87, abs=1e-12)
    assert r.searle_distance_m == pytest.approx(hc.searle_distance_m(r.vp_mps, r.launch_angle_rad, 0.66, 0.87),
                                                rel=1e-12)
    assert r.throw_distance_m == pytest.approx(r.wrap_distance_m + r.searle_distance_m, rel=1e-12)


def test_secondary_impact_is_on_the_bonnet_plane():
    p = params()
    r = w.simulate(12.0, p)
    t, th = r.t_secondary_s, r.theta_secondary_rad
    dh, bw = 1.75 - 1.0, 0.13
    # head's rear corner: CG + dh (-sin, cos) + bw (-cos, -sin); CG at (vx t, 1.0)
    px = r.vx_after_primary_mps * t - dh * math.sin(th) - bw * math.cos(th)
    pz = 1.0 + dh * math.cos(th) - bw * math.sin(th)
    ex = -bw + r.vehicle_after_primary_mps * t - 0.5 * 0.7 * G * t * t
    gap = (px - ex) * math.sin(0.25) + (pz - 0.75) * math.cos(0.25)
    assert abs(gap) < 1e-9
    assert 0 < th < math.pi


def test_throw_distance_grows_with_speed_and_inverts():
    p = params()
    vs = [4.0 + i for i in range(22)]
    ds = [w.throw_distance_m(v, p) for v in vs]
    assert all(b > a for a, b in zip(ds, ds[1:]))
    for d in (8.0, 16.0, 30.0):
        v = w.impact_speed_mps(d, p)
        assert w.throw_distance_m(v, p) == pytest.approx(d, rel=1e-8)


def test_not_applicable_without_braking_or_below_bonnet():
    with pytest.raises(w.NotApplicable, match="brakes"):
        w.simulate(10.0, params(mu_v=0.0))
    with pytest.raises(w.NotApplicable, match="forward projection"):
        w.simulate(10.0, params(bonnet_edge_height_m=1.05))


def test_out_of_range_distance_is_not_applicable():
    with pytest.raises(w.NotApplicable):
        w.impact_speed_mps(500.0, params())
