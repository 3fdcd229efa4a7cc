"""Scaled 15-segment multibody pedestrian (ellipsoid contact surfaces, hinge-triplet joints).

Segments: head, neck, upper_torso, lower_torso, pelvis, upper_arm_l/r, forearm_l/r (with hand),
thigh_l/r, shank_l/r, foot_l/r.

Anthropometric source: de Leva P. (1996) "Adjustments to Zatsiorsky-Seluyanov's segment inertia
parameters", J. Biomech. 29(9):1223-1230, Table 4 (male / female): segment mass fractions (normalised to sum to 1),
segment lengths (as fractions of the reference stature 1741 mm male / 1735 mm female), centre-of-mass
positions (fraction of length from the first-named endpoint) and radii of gyration (fraction of
length: sagittal axis = anterior-posterior, transverse = medio-lateral, longitudinal). The
trunk uses de Leva's three sub-segments (UPT CERV-XYPH, MPT XYPH-OMPH, LPT OMPH-MIDH).
Values transcribed here; check against the paper before forensic use.

Deviations (all approximations, stated):
  * de Leva's head (VERT-CERV) includes the cervical spine: 15 % of its mass and 45 % of its
    length are given to a separate neck segment (vidrecon choice).
  * Head inertia is not from de Leva but from seed 000 Table 1 (MADYMO 50th percentile pedestrian,
    4.5 kg: Ixx, Iyy, Izz = 2.08e-2, 2.37e-2, 1.53e-2 kg m^2), scaled by (m_head / 4.5 kg) and
    (H / 1.74 m)^2, so that head rotations (BrIC) follow the model seed 000 used.
  * Hand is merged into the forearm (masses added, inertia by the parallel-axis theorem).
  * Ankle (lateral malleolus) height is H minus the sum of the de Leva chain, but at least 0.039 H
    (Drillis and Contini 1966, as reproduced in Winter, Biomechanics and Motor Control of Human
    Movement, Fig. 4.1); when clamped, the other lengths are shrunk to keep the stature H.
  * Joint-centre widths (hip 0.100 H apart, shoulders 0.200 H apart) and ellipsoid breadths are
    vidrecon estimates (fractions of stature below), breadths scaled by sqrt(BMI / 24.1) (24.1 =
    de Leva's reference 73 kg / 1.741 m): contact surfaces only, they carry no mass.
  * Global scaling from height and mass only (as seed 000 section 2.2): no individual segment
    proportions.

Local frame of the pedestrian: x anterior, y left, z up; all joints at zero angle = upright,
arms hanging. Joint angle conventions (degrees at the edges): *_flex positive = flexion (hip:
thigh forward; knee: heel back; ankle: dorsiflexion, toes up; shoulder: arm forward; elbow:
forearm forward; spine/neck: bending forward), *_abd positive = abduction (limb away from the
midline), *_rot positive = internal rotation, *_lat positive = bending to the left, spine/neck
*_rot positive = turning to the left, ankle_inv positive = inversion.
"""
from __future__ import annotations

import math

import numpy as np

from vidrecon.errors import VidreconError

# de Leva 1996 Table 4: mass %, length mm (at reference stature), CoM % from first endpoint,
# radii of gyration % (sagittal = about AP axis, transverse = about ML axis, longitudinal)
DE_LEVA = {
    "male": {
        "stature_mm": 1741.0,
        "head": (6.94, 242.9, 50.02, 30.3, 31.5, 26.1),   # VERT-CERV
        "upt": (15.96, 242.1, 29.99, 71.6, 45.4, 65.9),   # CERV-XYPH
        "mpt": (16.33, 215.5, 45.02, 48.2, 38.3, 46.8),   # XYPH-OMPH
        "lpt": (11.17, 145.7, 61.15, 61.5, 55.1, 58.7),   # OMPH-MIDH
        "upper_arm": (2.71, 281.7, 57.72, 28.5, 26.9, 15.8),
        "forearm": (1.62, 268.9, 45.74, 27.6, 26.5, 12.1),
        "hand": (0.61, 86.2, 79.00, 62.8, 51.3, 40.1),    # WJC-MET3
        "thigh": (14.16, 422.2, 40.95, 32.9, 32.9, 14.9),
        "shank": (4.33, 434.0, 44.59, 25.5, 24.9, 10.3),  # KJC-LMAL
        "foot": (1.37, 258.1, 44.15, 25.7, 24.5, 12.4),   # HEEL-TTIP
    },
    "female": {
        "stature_mm": 1735.0,
        "head": (6.68, 243.7, 48.41, 27.1, 29.5, 26.3),
        "upt": (15.45, 228.0, 20.77, 74.6, 50.2, 71.8),
        "mpt": (14.65, 205.3, 45.12, 43.3, 35.4, 41.5),
        "lpt": (12.47, 181.5, 49.20, 43.3, 40.2, 44.4),
        "upper_arm": (2.55, 275.1, 57.54, 27.8, 26.0, 14.8),
        "forearm": (1.38, 264.3, 45.59, 26.1, 25.7, 9.4),
        "hand": (0.56, 78.0, 74.74, 53.1, 45.4, 33.5),
        "thigh": (14.78, 368.5, 36.12, 36.9, 36.4, 16.2),
        "shank": (4.81, 432.3, 44.16, 27.1, 26.7, 9.3),
        "foot": (1.29, 228.3, 40.14, 29.9, 27.9, 13.9),
    },
}

HEAD_TABLE1 = {"mass_kg": 4.5, "inertia_kgm2": (2.08e-2, 2.37e-2, 1.53e-2), "stature_m": 1.74}  # seed 000 Table 1
NECK_MASS_SHARE, NECK_LENGTH_SHARE = 0.15, 0.45
ANKLE_MIN_FRACTION = 0.039
BMI_REF = 73.0 / 1.741 ** 2  # de Leva reference subject (about 24.1)

# Ellipsoid semi-axes as fractions of stature (x AP, y ML) at the reference BMI; z from lengths.
BREADTH = {
    "head": (0.058, 0.045, 0.066),  # head scales with stature only
    "neck": (0.030, 0.030, None),
    "upper_torso": (0.066, 0.098, None),
    "lower_torso": (0.060, 0.086, None),
    "pelvis": (0.058, 0.095, None),
    "upper_arm": (0.025, 0.025, None),
    "forearm": (0.021, 0.021, None),
    "thigh": (0.044, 0.044, None),
    "shank": (0.030, 0.030, None),
    "foot": (None, 0.030, None),
}

# Joints: name -> (body, axis in body frame, range deg, damping N m s/rad, frictionloss N m) at the
# reference 75 kg / 1.75 m; damping scales with m H^1.5, friction with m H (vidrecon estimates:
# dry friction of a few N m holds no posture against gravity, so it is passive resistance only).
def _joint_table():
    J = {}

    def add(name, body, axis, rng, damp, fric):
        J[name] = (body, axis, rng, damp, fric)

    add("lumbar_flex", "lower_torso", (0, 1, 0), (-25, 60), 15.0, 10.0)
    add("lumbar_lat", "lower_torso", (-1, 0, 0), (-25, 25), 15.0, 10.0)
    add("lumbar_rot", "lower_torso", (0, 0, 1), (-20, 20), 15.0, 10.0)
    add("thoracic_flex", "upper_torso", (0, 1, 0), (-15, 35), 15.0, 10.0)
    add("thoracic_lat", "upper_torso", (-1, 0, 0), (-20, 20), 15.0, 10.0)
    add("thoracic_rot", "upper_torso", (0, 0, 1), (-30, 30), 15.0, 10.0)
    add("neck_low_flex", "neck", (0, 1, 0), (-40, 40), 2.0, 2.0)
    add("neck_low_lat", "neck", (-1, 0, 0), (-35, 35), 2.0, 2.0)
    add("neck_low_rot", "neck", (0, 0, 1), (-45, 45), 2.0, 2.0)
    add("neck_up_flex", "head", (0, 1, 0), (-30, 30), 1.0, 1.0)
    add("neck_up_lat", "head", (-1, 0, 0), (-15, 15), 1.0, 1.0)
    # C0-C2 axial rotation 7 + 39 deg (Panjabi et al. 1988, Spine 13:726)
    add("neck_up_rot", "head", (0, 0, 1), (-45, 45), 1.0, 1.0)
    for side, s in (("l", 1), ("r", -1)):
        add(f"shoulder_flex_{side}", f"upper_arm_{side}", (0, -1, 0), (-60, 180), 2.0, 2.0)
        add(f"shoulder_abd_{side}", f"upper_arm_{side}", (s, 0, 0), (-30, 180), 2.0, 2.0)
        add(f"shoulder_rot_{side}", f"upper_arm_{side}", (0, 0, -s), (-90, 90), 2.0, 2.0)
        add(f"elbow_{side}", f"forearm_{side}", (0, -1, 0), (0, 150), 1.0, 1.0)
        add(f"hip_flex_{side}", f"thigh_{side}", (0, -1, 0), (-30, 120), 8.0, 5.0)
        add(f"hip_abd_{side}", f"thigh_{side}", (s, 0, 0), (-30, 45), 8.0, 5.0)
        add(f"hip_rot_{side}", f"thigh_{side}", (0, 0, -s), (-40, 40), 8.0, 5.0)
        add(f"knee_{side}", f"shank_{side}", (0, 1, 0), (-5, 140), 4.0, 5.0)
        add(f"ankle_flex_{side}", f"foot_{side}", (0, -1, 0), (-50, 30), 1.0, 2.0)
        add(f"ankle_inv_{side}", f"foot_{side}", (-s, 0, 0), (-25, 35), 1.0, 2.0)
    return J


JOINTS = _joint_table()

# Postures (joint angles, deg). Unlisted joints are 0. All are approximations: state what you use.
POSTURES = {
    # upright, arms hanging slightly forward, elbows a little bent
    "standing": {"knee_l": 3, "knee_r": 3, "shoulder_flex_l": 5, "shoulder_flex_r": 5, "elbow_l": 15, "elbow_r": 15,
                 "shoulder_abd_l": 5, "shoulder_abd_r": 5},
    # mid-stance of walking, left leg (struck side when facing +Y) behind
    "walking": {"hip_flex_l": -12, "knee_l": 10, "ankle_flex_l": -5, "hip_flex_r": 15, "knee_r": 5,
                "shoulder_flex_l": 15, "shoulder_flex_r": -10, "elbow_l": 25, "elbow_r": 15,
                "shoulder_abd_l": 5, "shoulder_abd_r": 5},
    # running, after seed 001 Table 2 (TNO model joint angles at the collision, rad -> deg, mapped
    # approximately onto these joints: hip L R2 = 0.875 rad flexed, knee L 0.56 rad, hip R R2 = -0.345
    # rad extended, knee R 1.37 rad, elbows about 1 rad, lumbar R2 0.305 rad, neck R2 -0.25 rad)
    "running": {"hip_flex_l": 50, "knee_l": 32, "hip_flex_r": -20, "knee_r": 78, "ankle_flex_r": -20,
                "elbow_l": 60, "elbow_r": 55, "shoulder_flex_l": -30, "shoulder_flex_r": 35,
                "shoulder_abd_l": 9, "shoulder_abd_r": 9, "lumbar_flex": 17, "neck_low_flex": -14},
}


def hip_height_m(height_m: float, fraction: float = 0.530) -> float:
    """Hip height used for NBLEH (BLEH / hip height). Default 0.530 H: greater-trochanter height
    (Drillis and Contini 1966, in Winter Fig. 4.1). The model's hip-joint-centre height is lower
    (about 0.514 H from de Leva's lengths)."""
    return float(fraction) * float(height_m)


def _mass_sum(table) -> float:
    """Sum of the mass percentages (each arm/leg segment twice); 100 up to de Leva's rounding."""
    one = ("head", "upt", "mpt", "lpt")
    two = ("upper_arm", "forearm", "hand", "thigh", "shank", "foot")
    return sum(table[k][0] for k in one) + 2 * sum(table[k][0] for k in two)


def _seg(table, key, H, mass):
    mp, L_mm, com, rs, rt, rl = table[key]
    s = H / (table["stature_mm"] / 1000.0)
    L = L_mm / 1000.0 * s
    m = mp / _mass_sum(table) * mass  # normalised so the segments add up to the body mass exactly
    return {"m": m, "L": L, "com": com / 100.0, "r": (rs / 100.0, rt / 100.0, rl / 100.0)}


def build(height_m: float, mass_kg: float, sex: str = "male") -> dict:
    """Segment geometry/inertia for a pedestrian of stature `height_m` and `mass_kg`.

    Returns {"segments": {name: {...}}, "joints_pos": {...}, "hip_joint_height_m", "total_mass_kg"}.
    Positions are in the pedestrian frame with the feet on z = 0, all joint angles 0."""
    if sex not in DE_LEVA:
        raise VidreconError(f"pedestrian.sex: '{sex}' must be 'male' or 'female'")
    if not 0.8 <= height_m <= 2.3:
        raise VidreconError(f"pedestrian.height_m: {height_m} m outside 0.8-2.3 m")
    if not 15 <= mass_kg <= 200:
        raise VidreconError(f"pedestrian.mass_kg: {mass_kg} kg outside 15-200 kg")
    T = DE_LEVA[sex]
    H, M = float(height_m), float(mass_kg)
    S = {k: _seg(T, k, H, M) for k in ("head", "upt", "mpt", "lpt", "upper_arm", "forearm", "hand", "thigh", "shank",
                                       "foot")}
    chain = S["head"]["L"] + S["upt"]["L"] + S["mpt"]["L"] + S["lpt"]["L"] + S["thigh"]["L"] + S["shank"]["L"]
    z_a = H - chain
    if z_a < ANKLE_MIN_FRACTION * H:
        z_a = ANKLE_MIN_FRACTION * H
        k = (H - z_a) / chain
        for key in ("head", "upt", "mpt", "lpt", "thigh", "shank", "upper_arm", "forearm", "hand"):
            S[key]["L"] *= k
    bmi = M / H ** 2
    rs = math.sqrt(bmi / BMI_REF)
    z_knee = z_a + S["shank"]["L"]
    z_hip = z_knee + S["thigh"]["L"]
    z_omph = z_hip + S["lpt"]["L"]
    z_xyph = z_omph + S["mpt"]["L"]
    z_cerv = z_xyph + S["upt"]["L"]
    L_neck = NECK_LENGTH_SHARE * S["head"]["L"]
    z_oc = z_cerv + L_neck
    hip_y = 0.050 * H
    sh_y = 0.100 * H
    z_sjc = z_cerv - 0.025 * H

    def br(name):
        bx, by, _ = BREADTH[name]
        return (bx * H * rs if bx else None, by * H * rs if by else None)

    seg = {}

    def put(name, parent, pos, m, com, I, geom_pos, semi):
        seg[name] = {"parent": parent, "pos": np.array(pos, float), "mass": m, "com": np.array(com, float),
                     "inertia": np.array(I, float), "geom_pos": np.array(geom_pos, float),
                     "semi": np.array(semi, float)}

    def inertia(s, L=None):
        L = s["L"] if L is None else L
        return [s["m"] * (s["r"][0] * L) ** 2, s["m"] * (s["r"][1] * L) ** 2, s["m"] * (s["r"][2] * L) ** 2]

    # pelvis (LPT, OMPH-MIDH; CoM measured from OMPH), body origin at MIDH (hip joint centres)
    lpt = S["lpt"]
    bx, by = br("pelvis")
    below = 0.05 * H
    put("pelvis", None, [0, 0, z_hip], lpt["m"], [0, 0, (1 - lpt["com"]) * lpt["L"]], inertia(lpt),
        [0, 0, (lpt["L"] - below) / 2], [bx, by, (lpt["L"] + below) / 2])
    mpt = S["mpt"]
    bx, by = br("lower_torso")
    put("lower_torso", "pelvis", [0, 0, lpt["L"]], mpt["m"], [0, 0, (1 - mpt["com"]) * mpt["L"]], inertia(mpt),
        [0, 0, mpt["L"] / 2], [bx, by, 0.55 * mpt["L"]])
    upt = S["upt"]
    bx, by = br("upper_torso")
    put("upper_torso", "lower_torso", [0, 0, mpt["L"]], upt["m"], [0, 0, (1 - upt["com"]) * upt["L"]], inertia(upt),
        [0, 0, upt["L"] / 2], [bx, by, 0.55 * upt["L"]])
    hd = S["head"]
    m_neck = NECK_MASS_SHARE * hd["m"]
    m_head = hd["m"] - m_neck
    bx, by = br("neck")
    I_neck = [m_neck * (3 * bx ** 2 + L_neck ** 2) / 12] * 2 + [m_neck * bx ** 2 / 2]
    put("neck", "upper_torso", [0, 0, upt["L"]], m_neck, [0, 0, L_neck / 2], I_neck, [0, 0, L_neck / 2],
        [bx, by, 0.55 * L_neck])
    sH = H / HEAD_TABLE1["stature_m"]
    I_head = [i * (m_head / HEAD_TABLE1["mass_kg"]) * sH ** 2 for i in HEAD_TABLE1["inertia_kgm2"]]
    hx, hy, hz = (f * H for f in BREADTH["head"])
    head_c = [0.01 * H / 1.75, 0, H - hz - z_oc]
    put("head", "neck", [0, 0, L_neck], m_head, head_c, I_head, head_c, [hx, hy, hz])
    # arms
    ua, fa, hn = S["upper_arm"], S["forearm"], S["hand"]
    m_fh = fa["m"] + hn["m"]
    c_fa = fa["com"] * fa["L"]
    c_hn = fa["L"] + hn["com"] * hn["L"]
    c_fh = (fa["m"] * c_fa + hn["m"] * c_hn) / m_fh
    I_fa, I_hn = inertia(fa), inertia(hn)
    I_fh = [I_fa[0] + fa["m"] * (c_fa - c_fh) ** 2 + I_hn[0] + hn["m"] * (c_hn - c_fh) ** 2,
            I_fa[1] + fa["m"] * (c_fa - c_fh) ** 2 + I_hn[1] + hn["m"] * (c_hn - c_fh) ** 2,
            I_fa[2] + I_hn[2]]
    L_fh = fa["L"] + 1.3 * hn["L"]
    for side, s in (("l", 1), ("r", -1)):
        bx, by = br("upper_arm")
        put(f"upper_arm_{side}", "upper_torso", [0, s * sh_y, z_sjc - z_xyph], ua["m"], [0, 0, -ua["com"] * ua["L"]],
            inertia(ua),
            [0, 0, -ua["L"] / 2], [bx, by, 0.5 * ua["L"] + 0.5 * bx])
        bx, by = br("forearm")
        put(f"forearm_{side}", f"upper_arm_{side}", [0, 0, -ua["L"]], m_fh, [0, 0, -c_fh], I_fh,
            [0, 0, -L_fh / 2], [bx, by, L_fh / 2])
    th, sk, ft = S["thigh"], S["shank"], S["foot"]
    Lf = ft["L"]
    for side, s in (("l", 1), ("r", -1)):
        bx, by = br("thigh")
        put(f"thigh_{side}", "pelvis", [0, s * hip_y, 0], th["m"], [0, 0, -th["com"] * th["L"]], inertia(th),
            [0, 0, -th["L"] / 2], [bx, by, 0.5 * th["L"] + 0.3 * bx])
        bx, by = br("shank")
        put(f"shank_{side}", f"thigh_{side}", [0, 0, -th["L"]], sk["m"], [0, 0, -sk["com"] * sk["L"]], inertia(sk),
            [0, 0, -sk["L"] / 2], [bx, by, 0.5 * sk["L"] + 0.2 * bx])
        _, by = br("foot")
        semi_z = 0.5 * z_a
        heel = -0.2 * Lf
        put(f"foot_{side}", f"shank_{side}", [0, 0, -sk["L"]], ft["m"], [heel + ft["com"] * Lf, 0, semi_z - z_a],
            [ft["m"] * (ft["r"][2] * Lf) ** 2 + ft["m"] * (0.3 * z_a) ** 2, ft["m"] * (ft["r"][1] * Lf) ** 2,
             ft["m"] * (ft["r"][0] * Lf) ** 2],
            [heel + 0.5 * Lf, 0, semi_z - z_a], [0.5 * Lf, by, semi_z])
    total = sum(v["mass"] for v in seg.values())
    forehead = np.array([head_c[0] + 0.96 * hx, 0.0, head_c[2] + 0.30 * hz])
    return {"segments": seg, "hip_joint_height_m": z_hip, "total_mass_kg": total, "ankle_height_m": z_a,
            "forehead_in_head": forehead, "height_m": H, "mass_kg": M, "sex": sex}


def posture_angles(posture: str, angles: dict | None = None, offsets: dict | None = None) -> dict:
    """Joint angles (deg) from a preset, explicit angles and additive offsets (sensitivity)."""
    if posture not in POSTURES:
        raise VidreconError(f"pedestrian.posture: '{posture}' unknown (known: {', '.join(POSTURES)})")
    a = {j: 0.0 for j in JOINTS}
    a.update({k: float(v) for k, v in POSTURES[posture].items()})
    for where, d in (("pedestrian.joint_angles_deg", angles or {}), ("pedestrian.joint_offsets_deg", offsets or {})):
        for k, v in d.items():
            if k not in JOINTS:
                raise VidreconError(f"{where}.{k}: unknown joint (known: {', '.join(JOINTS)})")
        if where.endswith("angles_deg"):
            a.update({k: float(v) for k, v in d.items()})
        else:
            for k, v in d.items():
                a[k] += float(v)
    for k, v in a.items():
        lo, hi = JOINTS[k][2]
        if not lo - 1e-9 <= v <= hi + 1e-9:
            raise VidreconError(f"pedestrian joint {k}: {v:g} deg outside its range [{lo}, {hi}] deg")
    return a


def _f(v):
    return " ".join(f"{x:.9g}" for x in v)


def pedestrian_xml(model: dict, root_pos, facing_deg: float, damping_scale=1.0, friction_scale=1.0,
                   armature: dict | None = None) -> str:
    """MJCF body tree. Root (pelvis) free joint; bodies have explicit inertials; geoms are
    massless ellipsoid contact surfaces of class 'ped'. Hinges are not limited in MuJoCo: their
    ranges are enforced by the explicit end stops of vidrecon/simulate/joints.py."""
    seg = model["segments"]
    H, M = model["height_m"], model["mass_kg"]
    dscale = damping_scale * (M / 75.0) * (H / 1.75) ** 1.5
    fscale = friction_scale * (M / 75.0) * (H / 1.75)
    children = {}
    for name, s in seg.items():
        children.setdefault(s["parent"], []).append(name)
    yaw = math.radians(facing_deg)
    rgba = {"head": "0.95 0.8 0.6 1"}

    def body(name, indent):
        s = seg[name]
        pad = " " * indent
        out = []
        if s["parent"] is None:
            q = [math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)]
            out.append(f'{pad}<body name="{name}" pos="{_f(root_pos)}" quat="{_f(q)}">')
            out.append(f'{pad}  <freejoint name="root"/>')
        else:
            out.append(f'{pad}<body name="{name}" pos="{_f(s["pos"])}">')
        for jn, (b, axis, rng, damp, fric) in JOINTS.items():
            if b == name:
                out.append(f'{pad}  <joint name="{jn}" type="hinge" axis="{_f(axis)}" range="{rng[0]} {rng[1]}" '
                           f'damping="{damp * dscale:.6g}" frictionloss="{fric * fscale:.6g}" limited="false"'
                           + (f' armature="{float(armature[jn]):.6g}"' if armature and jn in armature else "") + "/>")
        out.append(f'{pad}  <inertial pos="{_f(s["com"])}" mass="{s["mass"]:.6g}" diaginertia="{_f(s["inertia"])}"/>')
        out.append(f'{pad}  <geom name="g_{name}" class="ped" type="ellipsoid" pos="{_f(s["geom_pos"])}" '
                   f'size="{_f(s["semi"])}" rgba="{rgba.get(name, "0.3 0.5 0.8 1")}"/>')
        if name == "head":
            out.append(f'{pad}  <site name="forehead" pos="{_f(model["forehead_in_head"])}" size="0.008"/>')
        for c in children.get(name, []):
            out.extend(body(c, indent + 2))
        out.append(f"{pad}</body>")
        return out

    return "\n".join(body("pelvis", 0))


SEGMENT_GROUPS = {
    "head": "head", "neck": "head",
    "upper_torso": "shoulder", "upper_arm_l": "shoulder", "upper_arm_r": "shoulder",
    "forearm_l": "hand", "forearm_r": "hand",
    "lower_torso": "hip", "pelvis": "hip", "thigh_l": "hip", "thigh_r": "hip",
    "shank_l": "feet", "shank_r": "feet", "foot_l": "feet", "foot_r": "feet",
}
