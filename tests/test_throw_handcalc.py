"""Seed 003 closed forms (eqs. 1-8) against values worked by hand from each equation."""
import math

import pytest

from vidrecon.throw import handcalc as hc

G = 9.81


def test_fall_and_slide_hand_worked():
    # eq. 1, D = 20 m, mu = 0.66, H2 = 1 m: Vp^2/(2 mu g) + Vp sqrt(2 H2/g) - D = 0
    # a = 1/(2*0.66*9.81) = 1/12.9492 = 0.0772249; b = sqrt(2/9.81) = sqrt(0.2038736) = 0.4515236
    # Vp = (-b + sqrt(b^2 + 4 a D)) / (2 a) = (-0.4515236 + sqrt(0.2038736 + 6.177988)) / 0.1544498
    #    = (-0.4515236 + 2.5262269) / 0.1544498 = 13.43290 m/s  (= 48.358 km/h with PE = 1)
    a = 1.0 / (2 * 0.66 * 9.81)
    b = math.sqrt(2 * 1.0 / 9.81)
    expected = (-b + math.sqrt(b * b + 4 * a * 20.0)) / (2 * a)
    assert expected == pytest.approx(13.43290, abs=1e-4)
    assert hc.fall_and_slide_vp_mps(20.0, 0.66, 1.0) == pytest.approx(expected, rel=1e-12)
    # eq. 5 with PE = 0.8: V0 = 13.43290 / 0.8 = 16.79113 m/s
    assert hc.impact_speed_from_projection_mps(expected, 0.8) == pytest.approx(16.79113, abs=1e-4)
    # and eq. 1 forwards gives the distance back
    assert hc.fall_and_slide_distance_m(expected, 0.66, 1.0) == pytest.approx(20.0, rel=1e-12)


def test_fall_and_slide_without_height_is_pure_slide():
    # H2 = 0: v = sqrt(2 mu g s) = sqrt(2*0.7*9.81*15) = sqrt(206.01) = 14.35305 m/s
    assert hc.fall_and_slide_vp_mps(15.0, 0.7, 0.0) == pytest.approx(math.sqrt(206.01), rel=1e-12)
    assert math.sqrt(206.01) == pytest.approx(14.35305, abs=1e-5)


def test_searle_min_max_hand_worked():
    # D = 20, mu = 0.66, H2 = 1: 2 mu g (D - mu H2) = 12.9492 * 19.34 = 250.4375
    # eq. 4: max = sqrt(250.4375) = 15.82522 m/s;
    # eq. 3: min = 15.82522 / sqrt(1.4356) = 15.82522 / 1.198165 = 13.20788 m/s
    num = math.sqrt(2 * 0.66 * 9.81 * (20 - 0.66 * 1.0))
    assert num == pytest.approx(15.82522, abs=1e-5)
    assert hc.searle_max_vp_mps(20.0, 0.66, 1.0) == pytest.approx(num, rel=1e-12)
    assert hc.searle_min_vp_mps(20.0, 0.66, 1.0) == pytest.approx(num / math.sqrt(1 + 0.66**2), rel=1e-12)
    assert num / math.sqrt(1.4356) == pytest.approx(13.20788, abs=1e-5)


def test_searle_eq2_bounds_and_distance_round_trip():
    mu, h2, d = 0.6, 0.9, 18.0
    vmin, vmax = hc.searle_min_vp_mps(d, mu, h2), hc.searle_max_vp_mps(d, mu, h2)
    assert vmin <= vmax
    # the minimum is eq. 2 at tan(theta) = mu, the maximum eq. 2 at theta = 0
    assert hc.searle_vp_mps(d, math.atan(mu), mu, h2) == pytest.approx(vmin, rel=1e-12)
    assert hc.searle_vp_mps(d, 0.0, mu, h2) == pytest.approx(vmax, rel=1e-12)
    for th_deg in range(-20, 80, 5):
        th = math.radians(th_deg)
        vp = hc.searle_vp_mps(d, th, mu, h2)
        assert vp >= vmin * (1 - 1e-12)
        assert hc.searle_distance_m(vp, th, mu, h2) == pytest.approx(d, rel=1e-12)


def test_searle_distance_is_flight_plus_slide():
    # Searle's closed form equals the particle computed phase by phase: launch 12 m/s at 10 deg from
    # 1 m, flight to the ground, horizontal speed loses mu*v_z at touchdown, then slides.
    v, th, mu, h = 12.0, math.radians(10.0), 0.66, 1.0
    u, w = v * math.cos(th), v * math.sin(th)
    vz = math.sqrt(w * w + 2 * G * h)
    t = (w + vz) / G
    expected = u * t + (u - mu * vz) ** 2 / (2 * mu * G)
    assert hc.searle_distance_m(v, th, mu, h) == pytest.approx(expected, rel=1e-12)


def test_searle_not_applicable_below_mu_h2():
    with pytest.raises(ValueError, match="mu\\*H2"):
        hc.searle_min_vp_mps(0.5, 0.66, 1.0)


def test_rau_hand_worked():
    # eq. 6, Dt = 20: 0.0052 V^2 + 0.0783 V - 20 = 0
    # V = (-0.0783 + sqrt(0.0783^2 + 4*0.0052*20)) / (2*0.0052) = (-0.0783 + sqrt(0.42213089)) / 0.0104
    #   = (-0.0783 + 0.6497160) / 0.0104 = 54.94385 km/h
    assert hc.rau_v0_kmh(20.0) == pytest.approx((-0.0783 + math.sqrt(0.42213089)) / 0.0104, rel=1e-12)
    assert hc.rau_v0_kmh(20.0) == pytest.approx(54.94385, abs=1e-4)
    # forwards: 50 km/h -> 0.0052*2500 + 0.0783*50 = 13 + 3.915 = 16.915 m
    assert hc.rau_distance_m(50.0) == pytest.approx(16.915, abs=1e-12)
    assert hc.rau_v0_kmh(16.915) == pytest.approx(50.0, rel=1e-12)


def test_toor_araszewski_hand_worked():
    # eq. 7: 8.25 * 20^0.61 = 8.25 * exp(0.61 * 2.9957323) = 8.25 * exp(1.8273967) = 8.25 * 6.217779 = 51.2967 km/h
    assert hc.toor_araszewski_v0_kmh(20.0) == pytest.approx(8.25 * math.exp(0.61 * math.log(20.0)), rel=1e-12)
    assert hc.toor_araszewski_v0_kmh(20.0) == pytest.approx(51.2967, abs=1e-3)


def test_simms_hand_worked():
    # eq. 8, Dt = 20, mv = 1178, mp = 68.37, C = 3.2, D = 0.47, S0 = 1.6:
    # (20 - 1.6)^0.47 = exp(0.47 * ln 18.4) = exp(0.47 * 2.9123507) = exp(1.3688048) = 3.930650
    # Vp = 3.2 * 3.930650 = 12.57808 m/s; mass ratio (momentum) 1246.37 / 1178 = 1.0580390
    # V0 = 1.0580390 * 12.57808 = 13.30810 m/s
    v = hc.simms_v0_mps(20.0, 1178.0, 68.37, C=3.2, D=0.47, S0=1.6)
    assert v == pytest.approx(1246.37 / 1178.0 * 3.2 * 18.4**0.47, rel=1e-12)
    assert v == pytest.approx(13.30810, abs=1e-4)
    with pytest.raises(ValueError, match="S0"):
        hc.simms_v0_mps(1.5, 1178.0, 68.37, C=3.2, D=0.47, S0=1.6)


@pytest.mark.parametrize("mp", [5.0, 30.0, 75.0, 120.0])
@pytest.mark.parametrize("d", [3.0, 10.0, 25.0, 40.0])
def test_simms_obeys_momentum(mp, d):
    """Plastic wrap impact: m_v V0 = (m_v + m_p) Vp, so the car's impact speed is at least the
    pedestrian's projection speed (the regression C (Dt - S0)^D), and the pedestrian's momentum
    gain m_p Vp equals the car's loss m_v (V0 - Vp)."""
    mv = 1200.0
    vp = hc.simms_projection_speed_mps(d, 3.7, 0.47, 1.2)
    v0 = hc.simms_v0_mps(d, mv, mp, 3.7, 0.47, 1.2)
    assert v0 >= vp
    assert mp * vp == pytest.approx(mv * (v0 - vp), rel=1e-12)
    # a heavier pedestrian needs a faster car for the same projection speed
    assert hc.simms_v0_mps(d, mv, mp + 10, 3.7, 0.47, 1.2) > v0


@pytest.mark.parametrize(
    "speed",
    [
        lambda d: hc.fall_and_slide_vp_mps(d, 0.66, 1.0),
        lambda d: hc.searle_min_vp_mps(d, 0.66, 1.0),
        lambda d: hc.searle_max_vp_mps(d, 0.66, 1.0),
        hc.rau_v0_kmh,
        hc.toor_araszewski_v0_kmh,
        lambda d: hc.simms_v0_mps(d, 1200.0, 70.0, 3.7, 0.47, 1.2),
    ],
)
def test_speed_grows_with_distance(speed):
    ds = [2.0 + 0.5 * i for i in range(100)]
    vs = [speed(d) for d in ds]
    assert all(b > a for a, b in zip(vs, vs[1:]))


def test_bad_inputs_raise():
    with pytest.raises(ValueError):
        hc.fall_and_slide_vp_mps(-1.0, 0.6, 1.0)
    with pytest.raises(ValueError):
        hc.fall_and_slide_vp_mps(10.0, 0.0, 1.0)
    with pytest.raises(ValueError):
        hc.impact_speed_from_projection_mps(10.0, 0.0)
