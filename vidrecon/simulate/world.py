"""Assemble the MuJoCo world: ground plane, prescribed vehicle, scaled pedestrian; index maps."""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import mujoco
import numpy as np

from vidrecon.errors import VidreconError
from vidrecon.simulate import pedestrian as ped
from vidrecon.simulate import vehicle as veh

GRAVITY = 9.80665
# Collision detection only (see contact.py): margin -1 m and gap 1 m + 1 mm -> contacts with
# distance <= 1 mm are reported, none is ever active as a MuJoCo constraint.
DETECT_MARGIN_M, DETECT_GAP_M = -1.0, 1.001


@dataclass
class World:
    model: mujoco.MjModel
    data: mujoco.MjData
    xml: str
    ped_model: dict
    ped_bodies: list          # body ids of pedestrian segments (index = ped segment index)
    ped_names: list
    ped_geom_index: np.ndarray  # geom id -> pedestrian index or -1
    env_geom_index: np.ndarray  # geom id -> environment index or -1
    env_geoms: list           # geom ids of environment geoms (index = env index)
    env_kind: list            # "ground" | "vehicle"
    env_region: list          # region names ("ground" for the ground)
    env_body: np.ndarray      # body id per env index
    ped_body_of_index: np.ndarray
    ped_mass_of_index: np.ndarray
    head_index: int
    head_body: int
    forehead_site: int
    veh_qadr: np.ndarray
    veh_dadr: np.ndarray
    ped_qadr: slice
    ped_dadr: slice
    p0_initial: tuple
    vehicle_outline: dict
    vehicle_geoms: list
    check_sites: dict = field(default_factory=dict)
    qpos_init: np.ndarray | None = None
    qvel_init: np.ndarray | None = None


def mjcf(vehicle_xml: str, pedestrian_xml: str, timestep_s: float, ground_size=(200, 20)) -> str:
    return f"""<mujoco model="vidrecon_reconstruction">
  <compiler angle="degree" autolimits="true"/>
  <option timestep="{timestep_s:.9g}" integrator="Euler" gravity="0 0 {-GRAVITY}" cone="pyramidal"/>
  <size memory="8M"/>
  <default>
    <geom contype="0" conaffinity="0" condim="1" margin="{DETECT_MARGIN_M}" gap="{DETECT_GAP_M}"/>
    <default class="ped"><geom contype="1" conaffinity="0" mass="0" density="0"/></default>
    <default class="env"><geom contype="0" conaffinity="1"/></default>
  </default>
  <worldbody>
    <geom name="ground" class="env" type="plane" size="{ground_size[0]} {ground_size[1]} 0.1" rgba="0.55 0.55 0.5 1"/>
    <light pos="0 -6 6" dir="0 1 -1"/>
{vehicle_xml}
{pedestrian_xml}
  </worldbody>
</mujoco>
"""


def build_world(scn: dict, conf: dict, p0_world_xz, check_sites_local: dict | None = None) -> World:
    """scn: resolved scenario (scenario.resolve). p0_world_xz: P0 world (x, z) at the table's first row."""
    P = scn["pedestrian"]
    pm = ped.build(P["height_m"], P["mass_kg"], P["sex"])
    V = scn["vehicle"]
    geoms, outline = veh.vehicle_geoms(V["profile_data"], V["reference_in_profile_m"], V.get("bleh_m") or None)
    vxml = veh.vehicle_body_xml(geoms, p0_world_xz, check_sites_local, y_m=V.get("y_offset_m", 0.0))
    root0 = [0.0, 0.0, 1.0]
    pxml = ped.pedestrian_xml(pm, root0, P["facing_deg"], P["joint_damping_scale"], P["joint_friction_scale"],
                              (P.get("joints_data") or {}).get("armature"))
    xml = mjcf(vxml, pxml, conf["timestep_s"])
    try:
        m = mujoco.MjModel.from_xml_string(xml)
    except ValueError as e:
        raise VidreconError(f"MuJoCo could not compile the reconstruction model: {e}") from None
    d = mujoco.MjData(m)
    gid = lambda n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, n)  # noqa: E731
    bid = lambda n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, n)  # noqa: E731
    names = list(pm["segments"].keys())
    ped_geom_index = np.full(m.ngeom, -1, int)
    ped_bodies = []
    for i, n in enumerate(names):
        ped_geom_index[gid(f"g_{n}")] = i
        ped_bodies.append(bid(n))
    env_geoms, env_kind, env_region = [gid("ground")], ["ground"], ["ground"]
    for g in geoms:
        env_geoms.append(gid(g["name"]))
        env_kind.append("vehicle")
        env_region.append(g["region"])
    env_geom_index = np.full(m.ngeom, -1, int)
    for i, g in enumerate(env_geoms):
        env_geom_index[g] = i
    jadr = lambda n: m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n)]  # noqa: E731
    vadr = lambda n: m.jnt_dofadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n)]  # noqa: E731
    veh_q = np.array([jadr("veh_x"), jadr("veh_z"), jadr("veh_pitch")])
    veh_d = np.array([vadr("veh_x"), vadr("veh_z"), vadr("veh_pitch")])
    rq, rd = jadr("root"), vadr("root")
    w = World(model=m, data=d, xml=xml, ped_model=pm, ped_bodies=ped_bodies, ped_names=names,
              ped_geom_index=ped_geom_index, env_geom_index=env_geom_index, env_geoms=env_geoms, env_kind=env_kind,
              env_region=env_region, env_body=np.array([m.geom_bodyid[g] for g in env_geoms]),
              ped_body_of_index=np.array(ped_bodies), ped_mass_of_index=np.array([m.body_mass[b] for b in ped_bodies]),
              head_index=names.index("head"), head_body=bid("head"),
              forehead_site=mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "forehead"),
              veh_qadr=veh_q, veh_dadr=veh_d, ped_qadr=slice(rq, m.nq), ped_dadr=slice(rd, m.nv),
              p0_initial=tuple(p0_world_xz), vehicle_outline=outline, vehicle_geoms=geoms,
              check_sites={n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE,
                                                f"chk_{n}") for n in (check_sites_local or {})})
    if rq != 3 or rd != 3:
        raise VidreconError("internal: vehicle joints must come first in the model")
    return w


def set_posture(w: World, angles_deg: dict, x_m: float, y_m: float, velocity_mps, facing_deg: float,
                penetration_m: float = 0.001):
    """Set pedestrian joint angles, then place the root so the lowest pedestrian point is
    `penetration_m` below z = 0 (so the supporting foot is in ground contact from the start) and the
    pelvis origin is at (x_m, y_m). Stores qpos_init / qvel_init."""
    m, d = w.model, w.data
    for jn, a in angles_deg.items():
        d.qpos[m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, jn)]] = math.radians(a)
    q = w.ped_qadr.start
    yaw = math.radians(facing_deg)
    d.qpos[q:q + 3] = [x_m, y_m, 1.0]
    d.qpos[q + 3:q + 7] = [math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)]
    mujoco.mj_kinematics(m, d)
    zmin = min(_lowest_z(m, d, g) for g in np.nonzero(w.ped_geom_index >= 0)[0])
    d.qpos[q + 2] = 1.0 - zmin - penetration_m
    d.qvel[w.ped_dadr] = 0.0
    d.qvel[w.ped_dadr.start:w.ped_dadr.start + 3] = np.asarray(velocity_mps, float)
    mujoco.mj_forward(m, d)
    w.qpos_init = d.qpos.copy()
    w.qvel_init = d.qvel.copy()


def _lowest_z(m, d, g):
    R = d.geom_xmat[g].reshape(3, 3)
    a = m.geom_size[g]
    return float(d.geom_xpos[g][2] - math.sqrt(float(np.sum((a * R[2, :]) ** 2))))


def pedestrian_front_x(w: World) -> float:
    """Rear-most world X of the pedestrian (the side the vehicle comes from, travel is +X) over the
    ellipsoid surfaces, i.e. min over geoms of x - support extent."""
    m, d = w.model, w.data
    out = []
    for g, i in enumerate(w.ped_geom_index):
        if i < 0:
            continue
        R = d.geom_xmat[g].reshape(3, 3)
        a = m.geom_size[g]
        out.append(float(d.geom_xpos[g][0] - math.sqrt(float(np.sum((a * R[0, :]) ** 2)))))
    return min(out)
