"""Analytic stand-in for the simulation runner of tests/test_sim_attribution.py (importable by dotted
path: tests/ is on sys.path under pytest). Event times are known functions of the inputs."""


def events(params: dict, seed: int) -> dict:
    """a: braking-like (moves separation and head-ground); b: ground-like (head-ground only);
    e: acts exactly like a (a + e enters, not separable); hidden: outside every candidate set,
    moves head-vehicle contact only (which no candidate touches)."""
    a, b = params.get("a", 0.0), params.get("b", 0.0)
    e, hidden = params.get("e", 0.0), params.get("hidden", 0.0)
    s = a + e
    return {"head_vehicle_contact_s": 0.150 + 0.05 * hidden,
            "last_vehicle_contact_before_landing_s": 0.70 - 0.20 * s,
            "head_ground_contact_s": 1.00 - 0.25 * s + 0.15 * b + 0.05 * b * b,
            "throw_distance_m": 8.0 + 2.0 * s - 0.5 * b}
