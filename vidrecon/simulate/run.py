"""The simulation's public API: scenario -> MuJoCo world -> run -> sim.json content.

  prepare(scenario, overrides, conf_override) -> (resolved scenario, settings)
  build_world(resolved, settings, check_sites_local, forehead_target_x) -> (world, joint angles, pelvis x)
  synthetic_motion(resolved, world, out_dir) -> (motion table, info, path)    constant speed / braking
  simulate_doc(resolved, settings, world, table, motion_info, inputs, extra) -> (sim.json doc, run)
  write_outputs(out_dir, doc, run, world, settings)   sim.json (+ sim.mcap)
  run_scenario(scenario, out_dir=None, overrides=None, conf_override=None) -> sim.json content
  summary_scalars(doc) -> scalar results of a sim.json
The stage entry is vidrecon.simulate.stage.main; a case run is vidrecon.simulate.casefile.run_case.
"""
from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from vidrecon import __version__
from vidrecon.errors import VidreconError
from vidrecon.outputs import provenance, write_bytes_atomic
from vidrecon.rundir import RunDir
from vidrecon.simulate import assumptions, engine, mcaplog, pedestrian as ped, prescribed, scenario as sc, world as wd


def _r(x, n=6):
    return None if x is None else round(float(x), n)


def prepare(scn_raw: dict, overrides: dict | None, conf_override: dict | None = None):
    scn = sc.merged(scn_raw)
    scn = sc.apply_overrides(scn, overrides)
    conf = sc.stage_conf(scn, conf_override)
    if conf["timestep_s"] <= 0 or conf["timestep_s"] > 0.002:
        raise VidreconError(f"sim.timestep_s: {conf['timestep_s']} s outside (0, 0.002]")
    res = sc.resolve(scn)
    res["_conf"] = conf
    return res, conf


def build_world(res: dict, conf: dict, check_sites_local=None, forehead_target_x=None):
    P = res["pedestrian"]
    w = wd.build_world(res, conf, (0.0, 0.0), check_sites_local)
    angles = ped.posture_angles(P["posture"], P["joint_angles_deg"], P["joint_offsets_deg"])
    x_m = P["x_m"]
    wd.set_posture(w, angles, x_m, P["y_m"], P["velocity_mps"], P["facing_deg"], conf["stand_penetration_m"])
    if forehead_target_x is not None:
        fx = float(w.data.site_xpos[w.forehead_site][0])
        x_m = x_m + (forehead_target_x - fx)
        wd.set_posture(w, angles, x_m, P["y_m"], P["velocity_mps"], P["facing_deg"], conf["stand_penetration_m"])
    return w, angles, x_m


def after_table_motion(table: prescribed.MotionTable, M: dict) -> None:
    """Apply the scenario's vehicle.motion.after_table_* (what the vehicle does after the measured motion)."""
    table.decel_after_mps2 = float(M["after_table_decel_mps2"])
    table.brake_onset_after_s = float(M.get("after_table_brake_onset_s", 0.0))
    if table.brake_onset_after_s < 0:
        raise VidreconError(f"vehicle.motion.after_table_brake_onset_s: {table.brake_onset_after_s} s must be >= 0")


def after_table_info(M: dict) -> dict:
    return {"after_table_decel_mps2": float(M["after_table_decel_mps2"]),
            "after_table_brake_onset_s": float(M.get("after_table_brake_onset_s", 0.0))}


def extrapolation_report(run, table: prescribed.MotionTable) -> dict:
    """How much of the simulated time (from the first vehicle contact, or the start) lies after the
    motion table's last row, where the vehicle's motion is extrapolated, not measured."""
    if run.n_steps == 0:
        return {"table_end_s": float(table.t[-1]), "extrapolated_fraction": 0.0}
    t_a = float(run.t[run.k0]) if run.k0 is not None else float(run.t[0])
    t_b = float(run.t[-1])
    t_end = float(table.t[-1])
    out_s = max(0.0, t_b - max(t_end, t_a))
    span = max(t_b - t_a, 1e-12)
    return {"from_table_s": round(t_a, 6), "to_table_s": round(t_b, 6), "table_end_s": round(t_end, 6),
            "extrapolated_s": round(out_s, 6), "extrapolated_fraction": round(out_s / span, 4),
            "definition": "share of the simulated time after the first vehicle contact that lies after the last "
                          "row of the vehicle motion table (the end of the measured motion)"}


def bodies_block(run, w: wd.World, res: dict, t_max_s: float | None = None) -> dict | None:
    """World poses of the simulated bodies at the scene samples (for projection into the camera by
    `compare`): pedestrian ellipsoids (centre, quaternion w x y z, semi-axes), forehead, P0 and the
    check-point sites, the vehicle pose and its side outline in the body frame. Samples after
    t_max_s (table time) are left out."""
    # lazy import: MuJoCo only when a simulation runs
    import mujoco

    if not len(run.scene_k):
        return None
    m = w.model
    d = mujoco.MjData(m)
    ped_geoms = run.info["ped_geoms"]
    vbody = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "vehicle")
    t_tab, ped_pos, ped_quat, fh, p0, veh_q, sites = [], [], [], [], [], [], {n: [] for n in w.check_sites}
    for j, k in enumerate(run.scene_k):
        t = run.t_start + int(k) * run.dt
        if t_max_s is not None and t > t_max_s + 1e-9:
            break
        d.qpos[:] = run.scene["qpos"][j]
        mujoco.mj_kinematics(m, d)
        t_tab.append(round(t, 6))
        ped_pos.append([[_r(x, 5) for x in d.geom_xpos[g]] for g in ped_geoms])
        qs = []
        for g in ped_geoms:
            q = np.zeros(4)
            mujoco.mju_mat2Quat(q, d.geom_xmat[g])
            qs.append([_r(x, 6) for x in q])
        ped_quat.append(qs)
        fh.append([_r(x, 5) for x in d.site_xpos[w.forehead_site]])
        p0.append([_r(x, 6) for x in d.xpos[vbody]])
        veh_q.append([_r(x, 7) for x in d.xquat[vbody]])
        for n, sid in w.check_sites.items():
            sites[n].append([_r(x, 6) for x in d.site_xpos[sid]])
    names = [w.ped_names[int(w.ped_geom_index[g])] for g in ped_geoms]
    return {"t_table_s": t_tab,
            "pedestrian": {"segments": names, "semi_axes_m": [[_r(x, 5) for x in m.geom_size[g]] for g in ped_geoms],
                           "centre_m": ped_pos, "quat_wxyz": ped_quat},
            "forehead_m": fh, "vehicle_p0_m": p0, "vehicle_quat_wxyz": veh_q, "check_points_m": sites,
            "vehicle_outline_body_m": _outline_body(w.vehicle_outline, res["vehicle"]),
            "note": "table time (s, the video clock for a case run); world m, X along travel, Z up; vehicle body frame "
                    "origin at P0, x forward, z up; outline at the vehicle's side (y in the body frame)"}


def _outline_body(o: dict, V: dict) -> list:
    """The front profile polyline (lower bumper to the roof's end) at the vehicle's near side (-y), body frame."""
    s_ref, z_ref = V["reference_in_profile_m"]
    half_w = 0.5 * float(V["profile_data"]["width_m"])
    lb = o["lower_bumper"]
    pts = [(lb[0], lb[1]), (lb[0], lb[2]), o["bumper_bottom"], o["bumper_top"], o["grille_top"], o["ble_top"],
           o["bonnet_end"], o["windscreen_top"], o["roof_end"]]
    # profile s is rearward from the front-most point; body x is forward from P0
    return [[_r(s_ref - s, 5), _r(-half_w, 4), _r(z - z_ref, 5)] for s, z in pts]


def _first_touch_time(w: wd.World, x0: float, z_ref: float, v: float, t_pred: float, step: float = 2.5e-4) -> float:
    """Table time (s) at which the vehicle, moving at constant speed v from P0 x = x0, first touches
    the pedestrian in its initial posture (surfaces meet; bisection to 1e-6 s). The pedestrian's
    rear-most point and the vehicle's front-most point are usually at different heights, so this
    comes later than t_pred = gap / v (10-20 ms on the Shang scenarios)."""
    # lazy import: MuJoCo only when a simulation runs
    import mujoco

    m = w.model
    d = mujoco.MjData(m)
    d.qpos[:] = w.qpos_init
    pg = w.ped_geom_index
    veh = np.array([k == "vehicle" for k in w.env_kind])
    x_p0, z_p0 = w.p0_initial

    def touching(t):
        d.qpos[0:3] = (x0 + v * t - x_p0, z_ref - z_p0, 0.0)
        mujoco.mj_kinematics(m, d)
        mujoco.mj_collision(m, d)
        for i in range(d.ncon):
            c = d.contact[i]
            if c.dist >= 0:
                continue
            g0, g1 = c.geom
            e = w.env_geom_index[g1] if pg[g0] >= 0 else w.env_geom_index[g0]
            if (pg[g0] >= 0 or pg[g1] >= 0) and e >= 0 and veh[e]:
                return True
        return False

    t_hi = t_pred
    if touching(t_hi):
        return float(t_pred)
    n = 0
    while not touching(t_hi + step):
        t_hi += step
        n += 1
        if n > 4000:  # 1 s of approach without touching: leave it to the simulation
            return float(t_pred)
    lo, hi = t_hi, t_hi + step
    while hi - lo > 1e-6:
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if touching(mid) else (mid, hi)
    return float(hi)


def synthetic_motion(res: dict, w: wd.World, out_dir):
    V = res["vehicle"]
    M = V["motion"]
    conf = res["_conf"]
    s_ref, z_ref = V["reference_in_profile_m"]
    rear = wd.pedestrian_front_x(w)
    x0 = rear - M["initial_gap_m"] - s_ref
    v = M["speed_mps_resolved"]
    t_pred = M["initial_gap_m"] / v
    t_geo = _first_touch_time(w, x0, z_ref, v, t_pred)
    brake = t_geo + M["brake_delay_s"] if M["brake_decel_mps2"] > 0 else None
    # long enough for the run (after its end the table is extrapolated with its last velocity)
    dur = t_pred + conf["duration_after_contact_s"] + 0.1
    if brake is not None:
        dur = max(dur, brake + v / M["brake_decel_mps2"] + 0.01)
    dur = min(dur, conf["max_time_s"] + 0.01)
    text = prescribed.synthetic_table_text(x0, z_ref, v, dur, M["step_s"], brake, M["brake_decel_mps2"],
                                           note=f"scenario {res['scenario']['name'] or '?'}")
    src = RunDir(out_dir or ".").sim_motion_synthetic.name
    path = None
    if out_dir is not None:  # plain CSV (header, rows); its description goes to sim.json inputs.motion
        body = "".join(ln for ln in text.splitlines(keepends=True) if not ln.startswith("#"))
        path = write_bytes_atomic(RunDir(out_dir).sim_motion_synthetic, body.encode())
    table = prescribed.parse_motion_table(text, src)
    after_table_motion(table, M)
    info = {"kind": "synthetic", "speed_mps": v, "speed_kph": v * 3.6, "initial_gap_m": M["initial_gap_m"],
            "predicted_first_contact_s": t_pred, "first_touch_s": t_geo,
            "brake_start_rule": "brake_delay_s after first_touch_s (the first vehicle-pedestrian surface contact at "
                                "constant speed, found by sweeping the approach)",
            "brake_start_s": brake, "brake_decel_mps2": M["brake_decel_mps2"],
            "table": src, "step_s": M["step_s"],
            "description": "; ".join(ln[1:].strip() for ln in text.splitlines() if ln.startswith("#"))}
    return table, info, path


def simulate_doc(res, conf, w, table, motion_info, prov_inputs, extra=None, progress=True):
    run = engine.simulate(w, table, res, conf, progress=progress)
    ev = engine.events(run, w, conf)
    inj = engine.injury_criteria(run, ev, conf)
    k0 = run.k0
    ser = run.series
    sk = run.series_k
    doc = {
        "provenance": provenance(prov_inputs),
        "tool": f"vidrecon {__version__}",
        "scenario": {k: res["scenario"][k] for k in ("name", "description", "source")}
        | {"path": Path(res["_path"]).name if res.get("_path") else None},
    }
    V, P = res["vehicle"], res["pedestrian"]
    pm = w.ped_model
    doc["inputs"] = {
        "vehicle": {"profile": V["profile"], "profile_path": Path(V["profile_data"]["_path"]).name,
                    "bleh_m": V["bleh_m"], "bleh_source": V["bleh_source"], "hip_height_m": _r(V["hip_height_m"]),
                    "reference_in_profile_m": V["reference_in_profile_m"], "y_offset_m": V["y_offset_m"],
                    "outline": {k: _r(v) if isinstance(v, float) else [_r(x) for x in v] for k,
                                v in w.vehicle_outline.items() if k != "lower_bumper"}},
        "motion": motion_info,
        "pedestrian": {"height_m": P["height_m"], "mass_kg": P["mass_kg"], "sex": P["sex"], "posture": P["posture"],
                       "joint_angles_deg": {k: v for k,
                                            v in ped.posture_angles(P["posture"], P["joint_angles_deg"],
                                                                    P["joint_offsets_deg"]).items() if v},
                       "joint_offsets_deg": P["joint_offsets_deg"], "velocity_mps": P["velocity_mps"],
                       "facing_deg": P["facing_deg"],
                       "x_m": _r(w.qpos_init[w.ped_qadr.start]), "release": P["release"],
                       "joint_damping_scale": P["joint_damping_scale"],
                       "joint_friction_scale": P["joint_friction_scale"],
                       "joints": P["joints"], "joint_stop_stiffness_scale": P["joint_stop_stiffness_scale"],
                       "joint_stops": P["joint_stops"],
                       "segment_mass_kg": {n: _r(s["mass"], 4) for n, s in pm["segments"].items()},
                       "hip_joint_centre_height_m": _r(pm["hip_joint_height_m"]),
                       "ankle_height_m": _r(pm["ankle_height_m"]),
                       "anthropometry": "de Leva 1996 Table 4 (scaled by height and mass); head inertia from "
                                        "Shang et al. 2021 (seed 000) Table 1"},
        "contact": {k: res["contact"][k] for k in ("characteristics", "head_ground", "stiffness_scale",
                                                   "ground_stiffness_scale",
                                                   "hysteresis_slope_scale", "damping_scale", "damping_add_Nspm",
                                                   "rate_scale")}
                   | {"characteristics_used": {c.name: c.to_dict() for c in run.contact.table.chars}},
        "friction": res["friction"],
    }
    doc["settings"] = conf
    doc["stability"] = engine.stability_report(w, run.contact, run.dt)
    evs = {k: v for k, v in ev.items() if not k.startswith("_")}
    doc["events"] = {"t0": "first vehicle-pedestrian contact (seconds below are from it)",
                     "definitions": dict(engine.EVENT_DEFINITIONS, threshold_N=conf["contact_force_threshold_N"]),
                     **{k: evs[k] for k in ("head_vehicle_contact_s", "separation_s", "head_ground_contact_s")},
                     **{k: v for k,
                        v in evs.items() if k not in ("head_vehicle_contact_s", "separation_s",
                                                      "head_ground_contact_s")}}
    doc["injury"] = inj
    doc["joints"] = run.info.get("joints")
    if k0 is not None:
        t_rel = (run.t_start + sk * run.dt) - run.t[k0]
        i0 = int(np.searchsorted(sk, k0))
        com0, head0 = ser["com"][min(i0, len(sk) - 1)], ser["forehead"][min(i0, len(sk) - 1)]
        rot = engine.body_rotation_deg(ser)
        kl = ev["_k"]["k_land"]
        rot_land = float(rot[min(int(np.searchsorted(sk, kl)), len(rot) - 1)] - rot[i0]) if kl is not None else None
        hg_side = next((s for kk, s in run.contact.head_sides if kk >= k0), None)
        doc["throw"] = {"throw_distance_m": _r(ser["com"][-1][0] - com0[0], 4),
                        "throw_distance_head_m": _r(ser["forehead"][-1][0] - head0[0], 4),
                        "definition": "body CG (resp. forehead) X at the end minus at the first vehicle contact",
                        "rest_position_com_m": [_r(x, 4) for x in ser["com"][-1]],
                        "rest_position_forehead_m": [_r(x, 4) for x in ser["forehead"][-1]],
                        "com_at_first_contact_m": [_r(x, 4) for x in com0],
                        "at_rest": run.at_rest, "t_rest_s": _r(run.t_rest),
                        "max_segment_speed_at_end_mps": _r(ser["speed_max"][-1], 4)}
        doc["ground_contact"] = {"mechanism": ev["ground_contact_mechanism"],
                                 "first_segment": ev["ground_contact_first_segment"],
                                 "body_rotation_at_landing_deg": _r(rot_land, 2), "head_ground_side": hg_side,
                                 "head_ground_stiffness_Npm": (None if hg_side is None else
                                                               run.contact.table.chars[run.contact.char_index[f"ground.head_{hg_side}"]].secant(0.01)),
                                 "mechanism_naming": "first segment group to land after being airborne >= "
                                                     "landing_min_airborne_s (head, shoulder = upper torso/upper arm, "
                                                     "hand/arm = forearm, hip = lower torso/pelvis/thigh, feet = "
                                                     "shank/foot); Shang et al. 2021 (seed 000) classifies after "
                                                     "Crocetta et al. 2015, "
                                                     "names not given in the seed"}
        veh_speed = float(ser["veh"][min(i0, len(sk) - 1)][3])
        doc["vehicle"] = {"speed_at_first_contact_mps": _r(veh_speed, 4),
                          "speed_at_first_contact_kph": _r(veh_speed * 3.6, 3),
                          "max_penetration_into_vehicle_m": _r(run.max_vehicle_penetration_m, 4)}
        sel = t_rel >= -1e-12
        doc["series"] = {"t_s": [_r(x, 4) for x in t_rel[sel]],
                         "forehead_x_m": [_r(x, 5) for x in ser["forehead"][sel, 0]],
                         "forehead_z_m": [_r(x, 5) for x in ser["forehead"][sel, 2]],
                         "forehead_y_m": [_r(x, 5) for x in ser["forehead"][sel, 1]],
                         "com_x_m": [_r(x, 5) for x in ser["com"][sel, 0]],
                         "com_z_m": [_r(x, 5) for x in ser["com"][sel, 2]],
                         "vehicle_p0_x_m": [_r(x, 5) for x in ser["veh"][sel, 0]],
                         "body_rotation_deg": [_r(x - rot[i0], 2) for x in rot[sel]],
                         "note": "t_s from the first vehicle-pedestrian contact; world X along travel, Z up"}
    else:
        doc["throw"] = None
        doc["ground_contact"] = None
        doc["vehicle"] = {"note": "no vehicle-pedestrian contact"}
        doc["series"] = None
    doc["throw_phases"] = throw_phases(doc) if k0 is not None else None
    doc["warnings"] = assumptions.collect(res, conf, ev, motion_info, table, run, doc.get("joints"))
    doc["run"] = {"stop_reason": run.stop_reason, "steps": run.n_steps, "timestep_s": run.dt,
                  "simulated_s": _r(run.n_steps * run.dt), "first_row_t_s": _r(run.t_start),
                  "impulse_on_pedestrian_Ns": [_r(x, 4) for x in run.contact.impulse]}
    doc.setdefault("warnings", [])
    if motion_info.get("kind") == "table":
        ext = extrapolation_report(run, table)
        doc["run"]["extrapolation"] = ext
        if ext["extrapolated_fraction"] > 0.5:  # the per-event warning is assumptions.collect's
            doc["warnings"].append(
                f"most of the simulated time lies outside the measured motion window: "
                f"{100 * ext['extrapolated_fraction']:.0f} % of the {ext['to_table_s'] - ext['from_table_s']:.2f} s "
                f"after first contact is after the table's end (t = {ext['table_end_s']:.3f} s); state the vehicle's "
                "motion after the video when known (vehicle.motion.after_table_decel_mps2, after_table_brake_onset_s)")
    bodies_until = table.t[-1] if motion_info.get("kind") == "table" else None
    doc["bodies"] = bodies_block(run, w, res, bodies_until)
    if extra:
        doc.update(extra)
    return doc, run


def run_scenario(scenario: dict, out_dir=None, overrides: dict | None = None, conf_override: dict | None = None,
                 progress: bool | None = None) -> dict:
    """Run one scenario dict (as loaded from a TOML; "_path" locates relative files). Writes
    sim.json / sim.mcap / vehicle_motion_synthetic.csv into out_dir if given. Returns sim.json's content."""
    res, conf = prepare(scenario, overrides, conf_override)
    prog = conf["progress"] if progress is None else progress
    w, angles, x_m = build_world(res, conf)
    inputs = {}
    if res.get("_path"):
        inputs["scenario"] = res["_path"]
    inputs["vehicle_profile"] = res["vehicle"]["profile_data"]["_path"]
    inputs["contact_characteristics"] = res["contact"]["characteristics_data"]["_path"]
    M = res["vehicle"]["motion"]
    tmp = None
    if M["table"]:
        base = Path(res["_path"]).parent if res.get("_path") else Path.cwd()
        tpath = (base / M["table"]).resolve()
        table = prescribed.load_motion_table(tpath)
        after_table_motion(table, M)
        inputs["motion_table"] = tpath
        minfo = {"kind": "table", "table": tpath.name, "step_s": table.step_s, **after_table_info(M)}
    else:
        if out_dir is None:
            tmp = tempfile.TemporaryDirectory()
        table, minfo, tp = synthetic_motion(res, w, out_dir if out_dir is not None else tmp.name)
        inputs["motion_table"] = tp if tp is not None else RunDir(tmp.name).sim_motion_synthetic
    try:
        doc, run = simulate_doc(res, conf, w, table, minfo, inputs, progress=prog)
    finally:
        if tmp is not None:
            tmp.cleanup()
    if out_dir is not None:
        write_outputs(out_dir, doc, run, w, conf)
    return doc


def write_outputs(out_dir, doc, run, w, conf):
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    rd = RunDir(out_dir)
    if conf["write_mcap"]:
        mcaplog.write_mcap(rd.sim_mcap, run, w, doc)
        doc.setdefault("outputs", {})["mcap"] = rd.sim_mcap.name
    rd.write_sim(doc)


G_MPS2 = 9.80665


def throw_phases(doc: dict, mu_ref: float = 0.561) -> dict | None:
    """Split the simulated throw (body CG, X) into carry / flight / ground phases, with the CG state
    at separation and at landing, and compare each phase with the textbook model of it.

    carry: first vehicle contact -> last vehicle contact before the first landing (pedestrian on / pushed
    by the vehicle); flight: -> first landing; ground: -> rest. Speeds from central differences of the
    recorded CG series (m/s, world X along travel, Z up). References: ballistic flight time from the CG
    height and vertical speed at separation to the CG height at landing; Wood's slide/roll/bounce
    (seed 004 eqs. 27-28): V_f = V_land - mu V_vert, S = V_f^2 / (2 mu g) with the coefficient of
    retardation mu_ref (seed 004 Appendix 2: mean 0.561). None if there is no landing."""
    s, ev = doc.get("series"), doc["events"]
    land = ev.get("first_ground_contact_s")
    sep = ev.get("last_vehicle_contact_before_landing_s")
    if s is None or land is None or sep is None or len(s["t_s"]) < 3:
        return None
    t, x, z = (np.asarray(s[k], float) for k in ("t_s", "com_x_m", "com_z_m"))
    xv = np.asarray(s["vehicle_p0_x_m"], float)
    vx, vz, vv = np.gradient(x, t), np.gradient(z, t), np.gradient(xv, t)
    i_s = min(int(np.searchsorted(t, sep)), len(t) - 1)
    i_l = min(int(np.searchsorted(t, land)), len(t) - 1)
    j = max(i_l - 2, i_s)  # landing state: central difference of samples all before the landing
    v0 = float(vv[0])
    carry, flight, total = x[i_s] - x[0], x[i_l] - x[i_s], x[-1] - x[0]
    ground = total - (x[i_l] - x[0])
    disc = vz[i_s] ** 2 + 2 * G_MPS2 * (z[i_s] - z[i_l])
    t_ball = (vz[i_s] + np.sqrt(disc)) / G_MPS2 if disc >= 0 else None
    vf = max(float(vx[j] - mu_ref * abs(min(vz[j], 0.0))), 0.0)
    s_wood = vf**2 / (2 * mu_ref * G_MPS2)
    i_max = int(np.argmax(vx[: i_s + 1]))
    vmax = float(vx[i_max])
    return {
        "definition": "carry = first vehicle contact to last vehicle contact before the first landing; flight = "
                      "to the first landing; ground = to rest (body CG X); speeds of the CG by central differences",
        "carry_m": _r(carry, 4), "flight_m": _r(flight, 4), "ground_m": _r(ground, 4),
        "vehicle_speed_at_contact_mps": _r(v0, 4),
        "vehicle_speed_at_separation_mps": _r(float(vv[i_s]), 4),
        "cg_speed_x_at_separation_mps": _r(float(vx[i_s]), 4), "cg_speed_z_at_separation_mps": _r(float(vz[i_s]), 4),
        "cg_height_at_separation_m": _r(float(z[i_s]), 4),
        "cg_max_speed_x_before_separation_mps": _r(vmax, 4),
        "projection_speed_ratio": _r(vmax / v0, 4) if v0 > 0 else None,
        "cg_max_speed_x_time_s": _r(float(t[i_max]), 4),
        "projection_speed_ratio_to_vehicle_then": _r(vmax / float(vv[i_max]), 4) if vv[i_max] > 0 else None,
        "cg_speed_x_at_landing_mps": _r(float(vx[j]), 4), "cg_speed_z_at_landing_mps": _r(float(vz[j]), 4),
        "cg_height_at_landing_m": _r(float(z[i_l]), 4),
        "flight_time_s": _r(float(t[i_l] - t[i_s]), 4),
        "flight_time_ballistic_s": _r(float(t_ball), 4) if t_ball is not None else None,
        "ground_retardation_effective": _r(float(vx[j]) ** 2 / (2 * G_MPS2 * ground), 4) if ground > 0 else None,
        "ground_m_wood_slide": _r(s_wood, 4), "wood_mu": mu_ref,
    }


def summary_scalars(doc: dict) -> dict:
    """Scalar results of a sim.json (None where absent)."""
    ev = doc["events"]
    inj = doc["injury"] or {}
    g = lambda ph, k: (inj.get(ph) or {}).get(k) if inj.get(ph) else None  # noqa: E731
    th = doc.get("throw") or {}
    gc = doc.get("ground_contact") or {}
    tp = doc.get("throw_phases") or {}
    return {
        "throw_distance_m": th.get("throw_distance_m"), "throw_distance_head_m": th.get("throw_distance_head_m"),
        "hic15": g("whole", "hic15"), "hic36": g("whole", "hic36"), "bric": g("whole", "bric"),
        "hic15_vehicle": g("vehicle_contact", "hic15"), "hic15_ground": g("ground_contact", "hic15"),
        "bric_vehicle": g("vehicle_contact", "bric"), "bric_ground": g("ground_contact", "bric"),
        "head_vehicle_contact_s": ev.get("head_vehicle_contact_s"),
        "head_vehicle_region": ev.get("head_vehicle_region"),
        "separation_s": ev.get("separation_s"),
        "last_vehicle_contact_before_landing_s": ev.get("last_vehicle_contact_before_landing_s"),
        "head_ground_contact_s": ev.get("head_ground_contact_s"),
        "first_ground_contact_s": ev.get("first_ground_contact_s"),
        "ground_contact_mechanism": gc.get("mechanism"),
        "body_rotation_at_landing_deg": gc.get("body_rotation_at_landing_deg"),
        "at_rest": th.get("at_rest"),
        "max_joint_beyond_limit_deg": max((doc.get("joints") or {}).get("max_beyond_limit_deg", {}).values(),
                                          default=None),
        "n_warnings": len(doc.get("warnings", [])),
        **{k: tp.get(k) for k in ("carry_m", "flight_m", "ground_m", "projection_speed_ratio",
                                   "projection_speed_ratio_to_vehicle_then",
                                   "cg_height_at_separation_m", "cg_speed_z_at_separation_mps", "ground_m_wood_slide")},
    }
