"""sim.json "warnings": every assumption that drives an event, as plain sentences.

Format (owned here, other stages append): doc["warnings"] is a list of strings, each one complete
sentence naming the assumption, its value and what it affects. Deterministic order.
"""

from __future__ import annotations

LIMIT_WARN_DEG = 3.0


def _events_after(ev: dict, t_rel: float) -> list[str]:
    keys = (
        "head_vehicle_contact_s",
        "separation_s",
        "first_ground_contact_s",
        "head_ground_contact_s",
        "vehicle_contact_after_landing_s",
    )
    return [k for k in keys if ev.get(k) is not None and ev[k] > t_rel + 1e-9]


def collect(res: dict, conf: dict, ev: dict, motion_info: dict, table, run, joints_report: dict | None) -> list[str]:
    """Warnings for one run. res: resolved scenario; ev: engine.events; table: the MotionTable used."""
    out = []
    V, P, C = res["vehicle"], res["pedestrian"], res["contact"]
    M = V["motion"]
    k0 = run.k0
    t0 = float(run.t[k0]) if k0 is not None else None
    if motion_info.get("kind") == "synthetic":
        if M["brake_decel_mps2"] > 0:
            bs = motion_info["brake_start_s"]
            rel = None if t0 is None else bs - t0
            out.append(
                f"vehicle braking assumed: {M['brake_decel_mps2']:g} m/s^2 from {M['brake_delay_s']:g} s after the "
                f"first vehicle-pedestrian contact (table t = {bs:.4f} s"
                + (f", {rel:.4f} s after the simulated first contact" if rel is not None else "")
                + "); braking dominates separation and the rest position (run the sensitivity study)"
            )
        else:
            out.append(
                "vehicle speed assumed constant after the impact (no braking): separation and the rest position "
                "depend on it"
            )
        out.append(
            f"vehicle motion synthetic: constant {motion_info['speed_kph']:.1f} km/h to the impact, no pitch or "
            "nose dive (not measured)"
        )
    elif t0 is not None:
        t_end = float(table.t[-1])
        t_last = float(run.t[-1])
        if t_last > t_end + 1e-9:
            rel = t_end - t0
            after = _events_after(ev, rel)
            out.append(
                f"vehicle motion extrapolated past the table's last row (t = {t_end:.4f} s, {rel:.4f} s after the "
                f"first contact) with the last velocity"
                + (f" and {table.decel_after_mps2:g} m/s^2 deceleration"
                   + (f" from {table.brake_onset_after_s:g} s after it" if table.brake_onset_after_s > 0 else "")
                   if table.decel_after_mps2 > 0 else "")
                + (f"; events in the extrapolated part: {', '.join(after)}" if after else "")
            )
    if not P["joint_angles_deg"]:
        out.append(
            f"pedestrian posture assumed: preset '{P['posture']}'"
            + (f" with offsets {dict(sorted(P['joint_offsets_deg'].items()))}" if P["joint_offsets_deg"] else "")
            + f", facing {P['facing_deg']:g} deg (struck side); no measured joint angles"
        )
    if C["characteristics"] == "default" and not C["regions"]:
        out.append(
            "vehicle contact characteristics are generic approximations (calib/contacts/default.toml), not "
            "measured on this vehicle"
        )
    prof = V["profile_data"]
    if "APPROX" in (prof.get("source", "") + prof.get("description", "")).upper() or "estimated" in prof.get(
        "source", ""
    ):
        out.append(f"vehicle profile '{V['profile']}' is approximate: {prof.get('source', '')}")
    if joints_report:
        for nm, v in sorted(joints_report.get("stiffness_capped", {}).items()):
            out.append(
                f"joint end stop {nm}: stiffness capped for stability at {v['used_Nmprad']:g} N m/rad "
                f"(stated {v['stated_Nmprad']:g})"
            )
        over = {k: v for k, v in joints_report.get("max_beyond_limit_deg", {}).items() if v > LIMIT_WARN_DEG}
        for nm, v in sorted(over.items()):
            out.append(
                f"joint {nm} went {v:.1f} deg beyond its range (> {LIMIT_WARN_DEG:g} deg): the end stop was "
                "overloaded, kinematics after that are doubtful"
            )
    if k0 is None:
        out.append("no vehicle-pedestrian contact: no events")
    else:
        if ev.get("vehicle_contact_at_end"):
            out.append("the vehicle still pushes the pedestrian at the end of the run: separation_s is undetermined")
        if not run.at_rest:
            sp = run.series["speed_max"][-1] if len(run.series["speed_max"]) else float("nan")
            out.append(
                f"the run ended ({run.stop_reason}) before the pedestrian came to rest (fastest segment "
                f"{sp:.3f} m/s at the end): the throw distance may still grow"
            )
        if ev.get("first_ground_contact_s") is None:
            out.append(
                "no landing within the run: head_ground_contact_s and the ground-contact mechanism are undetermined"
            )
    return out
