"""Analytic stand-in for the simulation runner of tests/test_sim_attribution.py (importable by dotted
path: tests/ is on sys.path under pytest). Event times are known functions of the inputs."""

import math


def events(params: dict, seed: int) -> dict:
    """a: braking-like (moves separation and head-ground); b: ground-like (head-ground only);
    e: acts exactly like a (a + e enters, not separable); hidden: outside every candidate set,
    moves head-vehicle contact only (which no candidate touches); w: too weak to locate (its range
    -1..1 moves head-ground contact by 8 ms = 0.8 sigma); g: no effect at a = 0, acts on head-ground
    contact in proportion to a^2 (invisible at the baseline, visible at a fit with a != 0);
    c: a narrow cusp-shaped valley at c = 0.62 (head-ground contact 0.3 sqrt|c - 0.62| s from the
    measured one), which no point of a 5-point scan of -1..1 comes within 0.1 of."""
    a, b = params.get("a", 0.0), params.get("b", 0.0)
    e, hidden = params.get("e", 0.0), params.get("hidden", 0.0)
    w, g = params.get("w", 0.0), params.get("g", 0.0)
    c = 0.3 * (math.sqrt(abs(params.get("c", 0.0) - 0.62)) - math.sqrt(0.62))
    s = a + e
    return {"head_vehicle_contact_s": 0.150 + 0.05 * hidden,
            "last_vehicle_contact_before_landing_s": 0.70 - 0.20 * s,
            "head_ground_contact_s": 1.00 - 0.25 * s + 0.15 * b + 0.05 * b * b + 0.004 * w + 0.08 * g * a * a + c,
            "throw_distance_m": 8.0 + 2.0 * s - 0.5 * b}


# sigma of each quantity in tests/test_sim_attribution.py; pair_events works in these units
_SIG = {"last_vehicle_contact_before_landing_s": 0.03, "throw_distance_m": 0.2, "head_ground_contact_s": 0.01,
        "head_vehicle_contact_s": 0.01}
_BASE = {"last_vehicle_contact_before_landing_s": 0.70, "throw_distance_m": 8.0, "head_ground_contact_s": 1.00,
         "head_vehicle_contact_s": 0.15}


def pair_events(params: dict, seed: int) -> dict:
    """A case whose best pair (a, p) the linearised rankings miss (the pair step's test). Each quantity is
    its base plus sigma times g (g in sigma units): a moves separation and throw (fixes both alone at the
    truth a = 0.6); p moves head-ground contact through 1.5 p + 17.19 p^3 (10 sigma at the truth p = 0.8,
    but only ~4 sigma per prior range linearised at p = 0); the decoys d1, d2 move head-ground contact
    linearly with side effects (head-vehicle contact) and a little separation and throw. The singles rank
    a, d1, d2, p; the linearised pairs at the baseline and at a's fit prefer d1 and d2 to p."""
    a, p = params.get("a", 0.0), params.get("p", 0.0)
    d1, d2 = params.get("d1", 0.0), params.get("d2", 0.0)
    g = {"last_vehicle_contact_before_landing_s": 20 * a + 3 * d1 + 3 * d2,
         "throw_distance_m": 10 * a + 1.5 * d1 + 1.5 * d2,
         "head_ground_contact_s": 1.5 * p + 17.19 * p ** 3 + 6 * d1 + 5 * d2,
         "head_vehicle_contact_s": 3 * d1 - 3.5 * d2}
    return {k: _BASE[k] + _SIG[k] * g[k] for k in g}
