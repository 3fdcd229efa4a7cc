"""Closed-form throw-distance "hand-calculi" of seed 003 (Depriester et al., ESV 2005, 05-0333).

Distances in m, speeds in m/s, angles in rad, unless a name says otherwise (`_kmh`). Rau et al.
and Toor-Araszewski are empirical fits published in km/h and keep that unit in their names.

Notation (seed 003 Fig. 3-4): D2 + D3 is the airborne + ground (bounce/slide) distance, taken as
the total throw distance Dt for a typical wrap trajectory; H2 is the drop of the pedestrian's
centre of gravity from projection to first ground contact; mu_p the pedestrian/ground
retardation coefficient; Vp the projection speed; PE the projection efficiency (eq. 5).
"""
from __future__ import annotations

import math

G_MPS2 = 9.81  # gravitational acceleration used by every model here (m/s^2)

KMH_PER_MPS = 3.6


def mps_to_kmh(v_mps: float) -> float:
    return v_mps * KMH_PER_MPS


def kmh_to_mps(v_kmh: float) -> float:
    return v_kmh / KMH_PER_MPS


def _check_positive(name: str, value: float) -> None:
    if not (value > 0 and math.isfinite(value)):
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")


# --- seed 003 eq. 1: fall and slide (Collins) -------------------------------------------------

def fall_and_slide_distance_m(vp_mps: float, mu: float, h2_m: float, g: float = G_MPS2) -> float:
    """Seed 003 eq. 1: D2 + D3 = Vp*sqrt(2*H2/g) + Vp^2/(2*mu*g) (horizontal launch, then slide)."""
    return vp_mps * math.sqrt(2.0 * h2_m / g) + vp_mps**2 / (2.0 * mu * g)


def fall_and_slide_vp_mps(distance_m: float, mu: float, h2_m: float, g: float = G_MPS2) -> float:
    """Projection speed Vp (m/s) solving seed 003 eq. 1 for D2 + D3 = distance_m.

    Eq. 1 is the quadratic Vp^2/(2 mu g) + Vp sqrt(2 H2/g) - D = 0, whose positive root is
    Vp = mu g (-b + sqrt(b^2 + 2 D/(mu g))) with b = sqrt(2 H2/g). With H2 = 0 it reduces to the
    pure slide Vp = sqrt(2 mu g D).
    """
    _check_positive("distance_m", distance_m)
    _check_positive("mu", mu)
    if h2_m < 0:
        raise ValueError(f"h2_m must be >= 0, got {h2_m!r}")
    b = math.sqrt(2.0 * h2_m / g)
    return mu * g * (-b + math.sqrt(b * b + 2.0 * distance_m / (mu * g)))


# --- seed 003 eqs. 2-4: Searle ----------------------------------------------------------------

def searle_distance_m(vp_mps: float, theta_rad: float, mu: float, h2_m: float, g: float = G_MPS2) -> float:
    """Searle's throw distance for launch speed Vp at angle theta above horizontal, falling H2:
    D2 + D3 = Vp^2 (cos th + mu sin th)^2 / (2 mu g) + mu H2 (seed 003 eq. 2 rearranged)."""
    return vp_mps**2 * (math.cos(theta_rad) + mu * math.sin(theta_rad)) ** 2 / (2.0 * mu * g) + mu * h2_m


def _searle_numerator(distance_m: float, mu: float, h2_m: float, g: float) -> float:
    _check_positive("distance_m", distance_m)
    _check_positive("mu", mu)
    rest = distance_m - mu * h2_m
    if rest <= 0:
        raise ValueError(
            f"Searle's model needs D2+D3 > mu*H2: {distance_m:g} m <= {mu:g} * {h2_m:g} m = {mu * h2_m:g} m"
        )
    return math.sqrt(2.0 * mu * g * rest)


def searle_vp_mps(distance_m: float, theta_rad: float, mu: float, h2_m: float, g: float = G_MPS2) -> float:
    """Seed 003 eq. 2: Vp = sqrt(2 mu g [(D2+D3) - mu H2]) / (cos th + mu sin th)."""
    return _searle_numerator(distance_m, mu, h2_m, g) / (math.cos(theta_rad) + mu * math.sin(theta_rad))


def searle_min_vp_mps(distance_m: float, mu: float, h2_m: float, g: float = G_MPS2) -> float:
    """Seed 003 eq. 3, Searle's mathematical lower bound (at tan th = mu):
    Vp_min = sqrt(2 mu g [(D2+D3) - mu H2]) / sqrt(1 + mu^2)."""
    return _searle_numerator(distance_m, mu, h2_m, g) / math.sqrt(1.0 + mu * mu)


def searle_max_vp_mps(distance_m: float, mu: float, h2_m: float, g: float = G_MPS2) -> float:
    """Seed 003 eq. 4, Searle's (arbitrary) upper bound, horizontal launch (th = 0):
    Vp_max = sqrt(2 mu g [(D2+D3) - mu H2])."""
    return _searle_numerator(distance_m, mu, h2_m, g)


# --- seed 003 eq. 5: projection efficiency ----------------------------------------------------

def impact_speed_from_projection_mps(vp_mps: float, pe: float) -> float:
    """Seed 003 eq. 5: V0 = Vp / PE (PE: impact factor / projection efficiency, empirical)."""
    _check_positive("pe", pe)
    return vp_mps / pe


# --- seed 003 eq. 6: Rau et al. ----------------------------------------------------------------

RAU_A = 0.0052  # m / (km/h)^2
RAU_B = 0.0783  # m / (km/h)


def rau_distance_m(v0_kmh: float) -> float:
    """Seed 003 eq. 6: Dt = 0.0052 V0^2 + 0.0783 V0 (Dt in m, V0 in km/h)."""
    return RAU_A * v0_kmh**2 + RAU_B * v0_kmh


def rau_v0_kmh(distance_m: float) -> float:
    """Impact speed (km/h) inverting seed 003 eq. 6: V0 = (-b + sqrt(b^2 + 4 a Dt)) / (2 a)."""
    _check_positive("distance_m", distance_m)
    return (-RAU_B + math.sqrt(RAU_B**2 + 4.0 * RAU_A * distance_m)) / (2.0 * RAU_A)


# --- seed 003 eq. 7: Toor and Araszewski -------------------------------------------------------

def toor_araszewski_v0_kmh(distance_m: float) -> float:
    """Seed 003 eq. 7: V0 = 8.25 Dt^0.61 (Dt in m, V0 in km/h)."""
    _check_positive("distance_m", distance_m)
    return 8.25 * distance_m**0.61


# --- seed 003 eq. 8: Simms et al. ----------------------------------------------------------------

def simms_projection_speed_mps(distance_m: float, C: float, D: float, S0: float) -> float:
    """Simms et al. regression (seed 003 eq. 8 without the mass factor): pedestrian projection
    speed Vp = C (Dt - S0)^D (m/s), Dt in m."""
    if distance_m <= S0:
        raise ValueError(f"Simms et al. needs Dt > S0: {distance_m:g} m <= S0 = {S0:g} m")
    return C * (distance_m - S0) ** D


def simms_v0_mps(distance_m: float, vehicle_mass_kg: float, ped_mass_kg: float, C: float, D: float, S0: float) -> float:
    """Seed 003 eq. 8 read with momentum conservation: V0 = (mv + mp)/mv * C (Dt - S0)^D (m/s).

    The regression C (Dt - S0)^D gives the pedestrian's projection speed Vp. In a wrap impact the
    pedestrian leaves with (about) the vehicle's post-impact speed, so m_v V0 = (m_v + m_p) Vp and
    V0 = (m_v + m_p)/m_v * Vp >= Vp. The extracted text of seed 003 prints the fraction as
    mv/(mv + mp), which would make the car slower than the pedestrian it launched (a momentum
    gain for m_p > 0): it is read inverted (docs/throw.md). C, D, S0 are regression parameters
    chosen by circumstance and certainty (Simms et al.)."""
    _check_positive("vehicle_mass_kg", vehicle_mass_kg)
    _check_positive("ped_mass_kg", ped_mass_kg)
    vp = simms_projection_speed_mps(distance_m, C, D, S0)
    return (vehicle_mass_kg + ped_mass_kg) / vehicle_mass_kg * vp
