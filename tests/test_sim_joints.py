"""Joint characteristics (vidrecon/simulate/joints.py): published passive curves, stiff end stops."""

import math
from pathlib import Path

import mujoco
import numpy as np
import pytest

from vidrecon.simulate import joints as jt

ROOT = Path(__file__).resolve().parents[1]


def _hinge(inertia, dt):
    """One free hinge about Y (no gravity, no MuJoCo limit) with the given inertia: model, data and its
    effective inertia (kg m^2, from the mass matrix)."""
    xml = f"""<mujoco><option timestep="{dt}" integrator="Euler" gravity="0 0 0"/>
<worldbody><body><joint name="j" type="hinge" axis="0 1 0" limited="false"/>
<inertial pos="0 0 -0.2" mass="1" diaginertia="{inertia} {inertia} {inertia}"/></body></worldbody></mujoco>"""
    m = mujoco.MjModel.from_xml_string(xml)
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    M = np.zeros((1, 1))
    mujoco.mj_fullM(m, d, M)
    return m, d, float(M[0, 0])


def _pendulum(inertia, k_stop, zeta, omega0, dt=0.00025, lo_deg=-10.0, hi_deg=10.0, duration=0.08):
    """One hinge (no gravity, no MuJoCo limit) swinging at omega0 against its upper stop; the stop
    torque comes from the joints kernel. Returns t, theta, omega."""
    m, d, ieff = _hinge(inertia, dt)
    lo, hi = math.radians(lo_deg), math.radians(hi_deg)
    c = 2 * zeta * math.sqrt(k_stop * ieff)
    js = jt.JointSet(
        ["j"],
        np.array([0]),
        np.array([0]),
        np.array([lo]),
        np.array([hi]),
        np.zeros((1, 4)),
        np.zeros((1, 2)),
        np.zeros(1),
        np.array([k_stop]),
        np.array([k_stop]),
        np.array([c]),
        np.array([c]),
        np.array([ieff]),
    )
    d.qpos[0] = hi - 0.01
    d.qvel[0] = omega0
    n = int(duration / dt)
    th, om = np.zeros(n), np.zeros(n)
    for k in range(n):
        mujoco.mj_step1(m, d)
        jt.apply(js, d, record=True)
        th[k], om[k] = d.qpos[0], d.qvel[0]
        mujoco.mj_step2(m, d)
    return ieff, hi, th, om, js


@pytest.mark.parametrize("joint,side", [("knee", 1), ("hip_flex", 0), ("neck_low_flex", 1), ("elbow", 1)])
def test_drop_against_stop_returns_the_profile_stiffness(joint, side):
    """A segment with the inertia of a body part swings into its stop; the stiffness identified from
    the motion (energy: I w0^2 = K d_max^2, undamped) is the profile's within 10 %, and with the
    profile's damping ratio the rebound follows e = exp(-pi zeta / sqrt(1 - zeta^2))."""
    prof = jt.load_profile("default")
    K = prof["stop"][joint][side]
    inertia, w0 = 0.05, 8.0
    ieff, hi, th, om, js = _pendulum(inertia, K, 0.0, w0)
    dmax = th.max() - hi
    k_id = ieff * w0**2 / dmax**2
    assert k_id == pytest.approx(K, rel=0.10)
    assert js.max_beyond[0] == pytest.approx(dmax, rel=0.01)  # the run statistics see the same overshoot
    z = prof["zeta"]
    _, _, th, om, _ = _pendulum(inertia, K, z, w0)
    e = -om[-1] / w0
    assert e == pytest.approx(clipped_kv_restitution(z), rel=0.10)  # explicit step: omega dt up to 0.26 here


def clipped_kv_restitution(z):
    """Restitution of a linear spring-dashpot stop whose torque is clipped at zero (it never pulls):
    x = e^(-z w t) sin(wd t), contact ends when K x + C x' = 0, i.e. x' / x = -w / (2 z)."""
    from scipy.optimize import brentq

    w, wd = 1.0, math.sqrt(1 - z * z)
    x = lambda t: math.exp(-z * w * t) * math.sin(wd * t) / wd  # noqa: E731
    v = lambda t: math.exp(-z * w * t) * (math.cos(wd * t) - z / wd * math.sin(wd * t))  # noqa: E731
    f = lambda t: w * w * x(t) + 2 * z * w * v(t)  # noqa: E731
    t_end = brentq(f, math.pi / (2 * wd), math.pi / wd)
    return -v(t_end)


def test_clipped_restitution_reference():
    # undamped: e = 1; zeta 0.4: between the unclipped exp(-pi z / sqrt(1 - z^2)) = 0.254 and 1
    assert clipped_kv_restitution(1e-6) == pytest.approx(1.0, abs=1e-4)
    assert 0.254 < clipped_kv_restitution(0.4) < 0.5


def test_passive_curve_is_the_published_double_exponential():
    """Knee (Anderson 1999 Table G.2): tau_src = -6.09 exp(33.94 (q - 0.13)) + 11.03 exp(-11.33 (q + 2.4)),
    q = -flexion. At 10 deg hyperextension (flexion -10 deg = q 0.1745 rad) the source gives
    -6.09 exp(33.94 * 0.0445) + 11.03 exp(-11.33 * 2.5745) = -6.09 * 4.534 + 2.4e-12 = -27.6 N m
    (pushing into flexion), i.e. +27.6 N m in vidrecon's flexion-positive convention."""
    p = jt.load_profile("default")["passive"]["knee"]
    tau = jt.passive_torque(p["k"], p["th"], p["sign"], math.radians(-10.0))
    assert tau == pytest.approx(6.09 * math.exp(33.94 * (math.radians(10.0) - 0.13)), rel=1e-9)
    assert tau == pytest.approx(27.6, abs=0.1)
    # near-neutral flexion the ligament moment is small (< 1 N m at 20-60 deg flexion)
    for a in (20, 40, 60):
        assert abs(jt.passive_torque(p["k"], p["th"], p["sign"], math.radians(a))) < 1.0


def test_profile_errors_name_the_joint(tmp_path):
    from vidrecon.errors import VidreconError
    from vidrecon.simulate import run as stage
    from vidrecon.simulate import scenario as sc

    bad = tmp_path / "j.toml"
    bad.write_text('name = "x"\nzeta = 0.4\nomega_dt_max = 1.0\n[stop]\nknee = [1.0, 1.0]\n')
    raw = sc.load_scenario_file(ROOT / "pipelines/scenarios/shang2020_test01.toml")
    with pytest.raises(VidreconError, match=r"no entry for joint lumbar_flex"):
        stage.run_scenario(
            raw, None, {"pedestrian.joints": str(bad), "sim.progress": False, "sim.duration_after_contact_s": 0.01}
        )


# Anderson (1999, thesis Table G.2, eq. 4.4), as tabulated by Falisse et al. (2019) (3dpredictsim
# PassiveMomentsData.m): tau = k1 exp(k2 (q - th2)) + k3 exp(k4 (q - th1)), q in the source's
# convention (knee_angle = -flexion, hip_flexion, ankle_angle = dorsiflexion, lumbar_extension =
# -flexion), for 75 kg / 1.75 m. Written out here from the publication, NOT read from the model's file.
ANDERSON = {
    "knee": ((-6.09, 33.94, 11.03, -11.33), (-2.4, 0.13), -1),
    "hip_flex": ((-2.44, 5.05, 1.51, -21.88), (-0.6981, 1.81), 1),
    "ankle_flex": ((-2.03, 38.11, 0.18, -12.12), (-0.74, 0.52), 1),
    "lumbar_flex": ((-0.35, 30.72, 0.25, -20.36), (-math.radians(30.0), 0.17), -1),
}


def _published_slope(joint, theta_rad, scale):
    """d tau / d theta of the published curve at vidrecon angle theta (source angle q = sign theta)."""
    (k1, k2, k3, k4), (th1, th2), s = ANDERSON[joint]
    q = s * theta_rad
    return scale * (k1 * k2 * math.exp(k2 * (q - th2)) + k3 * k4 * math.exp(k4 * (q - th1)))


def _built_joints(stops):
    from vidrecon.simulate import run as stage
    from vidrecon.simulate import scenario as sc

    raw = sc.load_scenario_file(ROOT / "pipelines/scenarios/shang2020_test01.toml")
    res, conf = stage.prepare(raw, {"pedestrian.joint_stops": stops})
    w, _, _ = stage.build_world(res, conf)
    P = res["pedestrian"]
    return jt.build(w, P["joints_data"], P["mass_kg"], P["height_m"], stops=stops), P


@pytest.mark.parametrize(
    "joint,side",
    [("knee_l", "lo"), ("knee_l", "hi"), ("hip_flex_l", "hi"), ("ankle_flex_r", "hi"), ("lumbar_flex", "lo")],
)
def test_drop_against_published_stop_returns_the_published_stiffness(joint, side):
    """joint_stops = "published": a segment (no gravity, undamped) enters its stop at 0.2 rad/s, its
    inertia large enough to carry it past the first 0.15 deg beyond the limit against the curve's
    moment there; the stiffness identified from its motion (torque = I dw/dt, fitted against the
    angle over those 0.15 deg, quadratic, slope at the limit) is the slope of Anderson's published
    curve at the limit, computed here from the published coefficients, within 10 %."""
    js, P = _built_joints("published")
    j = js.names.index(joint)
    scale = (P["mass_kg"] / 75.0) * (P["height_m"] / 1.75)
    base = joint[:-2] if joint.endswith(("_l", "_r")) else joint
    lim = js.lo[j] if side == "lo" else js.hi[j]
    k_pub = abs(_published_slope(base, lim, scale))
    assert js.source["stop_kind"][joint] == "published curve"
    # the built set reports the published stiffness and adds no linear stop on top of the curve
    reported = js.k_report_lo[j] if side == "lo" else js.k_report_hi[j]
    assert reported == pytest.approx(k_pub, rel=1e-6)
    assert (js.k_lo[j] if side == "lo" else js.k_hi[j]) == 0.0
    # single-hinge drop with this joint's characteristic (its row of the built set, stop damping off)
    dt, w_in, win = 0.00025, 0.2, math.radians(0.15)
    (k1, k2, k3, k4), (th1, th2), sg = ANDERSON[base]
    q = sg * lim
    tau_lim = scale * abs(k1 * math.exp(k2 * (q - th2)) + k3 * math.exp(k4 * (q - th1)))
    inertia = max(0.05, 4.0 * (tau_lim * win + 0.5 * k_pub * win**2) / w_in**2)
    m, d, ieff = _hinge(inertia, dt)
    one = jt.JointSet(
        ["j"], np.array([0]), np.array([0]), js.lo[j:j + 1].copy(), js.hi[j:j + 1].copy(), js.pk[j:j + 1].copy(),
        js.pth[j:j + 1].copy(), js.psign[j:j + 1].copy(), js.k_lo[j:j + 1].copy(), js.k_hi[j:j + 1].copy(),
        np.zeros(1), np.zeros(1), np.array([ieff]),
    )
    direction = -1.0 if side == "lo" else 1.0
    d.qpos[0] = lim
    d.qvel[0] = direction * w_in
    th, tau = [], []
    for _ in range(20000):
        mujoco.mj_step1(m, d)
        jt.apply(one, d, record=True)
        th0, w0 = float(d.qpos[0]), float(d.qvel[0])
        mujoco.mj_step2(m, d)
        th.append(th0)
        tau.append(ieff * (float(d.qvel[0]) - w0) / dt)
        if d.qvel[0] * direction < 0:  # rebounded
            break
    th, tau = np.asarray(th), np.asarray(tau)
    beyond = direction * (th - lim)
    sel = (beyond > 0) & (beyond < win)
    assert sel.sum() > 10
    c = np.polyfit(th[sel] - lim, tau[sel], 2)
    k_id = abs(c[1])
    assert k_id == pytest.approx(k_pub, rel=0.10)
    assert one.max_beyond[0] > 0  # it went into the stop and came back out


def test_published_stops_keep_the_rigid_ones_where_no_curve_is_published():
    js, P = _built_joints("published")
    j = js.names.index("neck_low_flex")
    prof = jt.load_profile("default")
    scale = (P["mass_kg"] / 75.0) * (P["height_m"] / 1.75)
    assert js.source["stop_kind"]["neck_low_flex"] == "linear (profile [stop])"
    assert js.k_hi[j] == pytest.approx(min(prof["stop"]["neck_low_flex"][1] * scale, 1e30), rel=1e-9)


def test_unknown_stop_mode_is_an_error_naming_the_key():
    from vidrecon.errors import VidreconError
    from vidrecon.simulate import run as stage
    from vidrecon.simulate import scenario as sc

    raw = sc.load_scenario_file(ROOT / "pipelines/scenarios/shang2020_test01.toml")
    with pytest.raises(VidreconError, match=r"pedestrian.joint_stops: 'soft'"):
        stage.prepare(raw, {"pedestrian.joint_stops": "soft"})
