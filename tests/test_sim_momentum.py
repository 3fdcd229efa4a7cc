"""Energy and momentum sanity of the multibody pedestrian and of the contact force application."""
import mujoco
import numpy as np
import pytest

from vidrecon.simulate import engine
from vidrecon.simulate import run as sim_run

SCN = {"scenario": {"name": "t"},
       "vehicle": {"profile": "generic_sedan", "motion": {"speed_kph": 30.0, "initial_gap_m": 0.02}},
       "pedestrian": {"height_m": 1.75, "mass_kg": 75.0, "posture": "walking"}}


def _world(over=None):
    res, conf = sim_run.prepare(SCN, over)
    w, _, _ = sim_run.build_world(res, conf)
    return res, conf, w


def _momenta(m, d):
    mujoco.mj_subtreeVel(m, d)
    b = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "pelvis")
    M = m.body_subtreemass[b]
    p = M * d.subtree_linvel[b].copy()
    com = d.subtree_com[b].copy()
    L_com = d.subtree_angmom[b].copy()
    return p, L_com, com


def _ke(m, d):
    Mq = np.zeros(m.nv)
    mujoco.mj_mulM(m, d, Mq, d.qvel)
    sl = slice(3, m.nv)  # pedestrian dofs only (vehicle dofs 0..2 are at rest)
    return 0.5 * float(d.qvel[sl] @ Mq[sl])


def test_free_flight_conserves_momentum_and_angular_momentum():
    res, conf, w = _world()
    m, d = w.model, w.data
    m.opt.gravity[:] = 0
    d.qpos[:] = w.qpos_init
    d.qpos[3 + 2] += 5.0  # far above the ground, vehicle far away: no contact
    d.qvel[:] = 0
    d.qvel[3:6] = [1.0, 2.0, 0.5]
    d.qvel[6:9] = [0.8, 1.5, 2.0]
    d.qvel[9:] = np.linspace(-1, 1, m.nv - 9)  # joints moving: damping, friction and limits act internally
    mujoco.mj_forward(m, d)
    p0, L0, _ = _momenta(m, d)
    e0 = _ke(m, d)
    es = []
    for _ in range(2000):  # 0.5 s
        mujoco.mj_step(m, d)
        es.append(_ke(m, d))
    p1, L1, _ = _momenta(m, d)
    assert d.ncon == 0
    assert np.allclose(p1, p0, rtol=1e-3, atol=1e-3 * np.linalg.norm(p0))
    assert np.linalg.norm(L1 - L0) < 5e-3 * np.linalg.norm(L0)
    assert es[-1] < e0  # joint damping/friction dissipate
    assert max(np.diff(es)) < 1e-3 * e0  # never gains energy (up to integration noise)


def test_free_flight_without_dissipation_conserves_energy():
    res, conf, w = _world({"pedestrian.joint_damping_scale": 0.0, "pedestrian.joint_friction_scale": 0.0})
    m, d = w.model, w.data
    m.opt.gravity[:] = 0
    d.qpos[:] = w.qpos_init
    d.qpos[3 + 2] += 5.0
    d.qvel[:] = 0
    d.qvel[6:9] = [0.3, 0.5, 0.4]
    d.qvel[9:] = 0.2 * np.sin(np.arange(m.nv - 9))
    mujoco.mj_forward(m, d)
    e0 = _ke(m, d)
    for _ in range(2000):
        mujoco.mj_step(m, d)
    assert _ke(m, d) == pytest.approx(e0, rel=0.01)


def test_contact_impulse_equals_pedestrian_momentum_change():
    """Zero gravity, pedestrian free from the start, struck by the prescribed vehicle: the impulse
    and angular impulse of the applied contact forces equal the change of the pedestrian's linear
    and angular momentum (checks force direction and point of application)."""
    res, conf, w = _world({"pedestrian.release": "start", "sim.max_time_s": 0.12, "sim.stop_at_rest": False})
    m, d = w.model, w.data
    m.opt.gravity[:] = 0
    table, _, _ = sim_run.synthetic_motion(res, w, None)
    p0, L0, c0 = _momenta(m, d)
    run = engine.simulate(w, table, res, conf, progress=False)
    p1, L1, c1 = _momenta(m, d)  # state after the last mj_step2 lags one step: compare with impulses to that step
    J = run.contact.impulse
    H = run.contact.ang_impulse
    assert np.linalg.norm(J) > 50  # a real hit: tens of N s
    # momentum after the run = initial + impulse (d holds the state after the final mj_step1 of the
    # last step; its forces were recorded but not integrated -> remove that one step's share)
    assert np.allclose(p1 - p0, J, atol=0.02 * np.linalg.norm(J))
    LO0 = L0 + np.cross(c0, p0)
    LO1 = L1 + np.cross(c1, p1)
    assert np.allclose(LO1 - LO0, H, atol=0.02 * np.linalg.norm(H) + 0.05)
