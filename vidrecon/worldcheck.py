"""World-frame sanity checks on a solved camera: is the reference set's frame the README's
convention (X along travel, Z up, Y lateral, right-handed, metres), and does the scene make sense?

Called by the calibrate stage after the pose is solved and before the tracked planes are used.

  left-handed set, non-coplanar points  the 3x3 part M = K R of a DLT projection matrix (sign
                                        fixed so that the points lie in front of the camera) has
                                        det M = fx fy det R: negative means the reference frame is
                                        a mirror image of a right-handed one -> error
  left-handed set, 4-5 points           too few for a DLT: the best pose for the set and for its
                                        mirror image (y negated) with the intrinsics; the mirror
                                        fitting 5x better (and the set worse than 2 px) -> error
  left-handed set, coplanar ground      a mirror image of a ground survey is fitted exactly by a
                                        camera reflected through the ground: the camera ends up
                                        below the ground -> error (flip an axis)
  camera below the ground               non-coplanar set: error when world Z also points down in
                                        the image (Z axis flipped), else a warning (a camera in a
                                        cutting below the surveyed points is possible)
  tracked plane beyond the ground       the pick's ray meets the ground before the tracked plane,
                                        i.e. the tracked point would be underground (the sign of
                                        d in [a, b, c, d] is the usual slip) -> error when the
                                        reference points define the ground (coplanar), else warning
  tracked plane behind the camera       raised by calibrate.check_plane_visible
  world Z down in the image             warning (a camera mounted upside down is rare)
  units (check_units, before solving)   one reference point hundreds of times farther from the others
                                        than their spread (typed in mm/cm) -> error naming it; the
                                        points spanning more than `units_max_span_m` -> error
                                        "coordinates look like millimetres"; after solving, a camera
                                        more than `units_max_camera_distance_m` from the points -> error

"ground": the plane of the reference points when they are (nearly) coplanar and not steep (normal
within `ground_max_tilt_deg` of Z), else the horizontal level shared by the most reference points
(>= 3 within 2 cm: floor targets, road markings), else the lowest one.
"""
from __future__ import annotations

import cv2
import numpy as np

from vidrecon.errors import VidreconError

CONVENTION = "the README's convention: X along travel, Z up, Y lateral, right-handed, metres"


def flip_fix(axis: str) -> str:
    """The fix text for a frame with `axis` ("X", "Y" or "Z") pointing the wrong way."""
    k = "XYZ".index(axis)
    return (f"flip the {axis} axis: negate {'xyz'[k]} of every reference point (and {'abc'[k]} of each track plane "
            f"[a, b, c, d]) -- " + CONVENTION)


# where each axis of a right-handed frame with Z up points, seen by an upright camera looking along
# the ground: X to the right, Y away from the camera (up the image), Z up the image
_CANONICAL = {"X": np.array([1.0, 0.0]), "Y": np.array([0.0, -1.0]), "Z": np.array([0.0, -1.0])}


def _words(d, axis) -> str:
    du, dv = d
    if axis != "Z" and abs(du) >= abs(dv):
        return "to the right" if du > 0 else "to the left"
    if axis == "Z":
        return "up the image" if dv < 0 else "down the image"
    return "away from the camera (up the image)" if dv < 0 else "toward the camera (down the image)"


def axis_directions(project, world, axes="XY") -> dict:
    """Unit image directions (du, dv) of the world axes at the reference points' centroid, through
    `project` (world (N,3) -> px (N,2)) of a camera that reproduces the picks."""
    c = world.mean(0)
    s = 0.05 * max(float(np.ptp(world, axis=0).max()), 1e-3)
    p0 = project(c[None])[0]
    out = {}
    for a in axes:
        e = np.zeros(3)
        e["XYZ".index(a)] = s
        d = project((c + e)[None])[0] - p0
        n = float(np.linalg.norm(d))
        out[a] = d / n if n > 0 else np.zeros(2)
    return out


def mirrored_axis(dirs: dict) -> tuple[str, str, str]:
    """For a left-handed set whose axes point along `dirs` in the image: the axis to flip (the one
    whose flip brings the frame nearest to X right, Y away, Z up), a description of the axes as seen
    and of the flipped axis' new direction."""
    def cost(flip):
        return sum(np.arccos(np.clip((-d if a == flip else d) @ _CANONICAL[a], -1, 1)) for a, d in dirs.items())

    order = sorted(dirs, key=lambda a: (round(cost(a), 6), "YXZ".index(a)))
    ax = order[0]
    seen = ", ".join(f"+{a} points {_words(d, a)}" for a, d in dirs.items())
    return ax, seen, _words(-dirs[ax], ax)


def _plane(world):
    c = world.mean(0)
    _, s, vt = np.linalg.svd(world - c)
    n = vt[-1]
    rms = float(s[-1] / np.sqrt(len(world)))
    return (n if n[2] >= 0 else -n), c, rms, s


def dlt11(world, px):
    """Direct linear transform: 3x4 projection matrix (up to scale and sign) from >= 6 non-coplanar
    world points (n, 3) and their pixels (n, 2), by SVD of the 2n x 12 system."""
    X = np.column_stack([world, np.ones(len(world))])
    rows = []
    for Xi, (u, v) in zip(X, px):
        rows.append(np.concatenate([Xi, np.zeros(4), -u * Xi]))
        rows.append(np.concatenate([np.zeros(4), Xi, -v * Xi]))
    _, _, vt = np.linalg.svd(np.asarray(rows))
    return vt[-1].reshape(3, 4)


def dlt_handedness(world, px):
    """sign(det M) of the DLT projection matrix with the points in front of the camera (+1 right-
    handed, -1 mirrored), and the DLT's RMS reprojection error (px); (0, inf) when undetermined."""
    world, px = np.asarray(world, float), np.asarray(px, float)
    if len(world) < 6:
        return 0, float("inf")
    # Hartley normalisation for conditioning (both similarities have positive determinant)
    cw, sw = world.mean(0), np.sqrt(np.mean(np.sum((world - world.mean(0)) ** 2, 1))) / np.sqrt(3)
    cp, sp = px.mean(0), np.sqrt(np.mean(np.sum((px - px.mean(0)) ** 2, 1))) / np.sqrt(2)
    if sw <= 0 or sp <= 0:
        return 0, float("inf")
    Wn, Pn = (world - cw) / sw, (px - cp) / sp
    X = np.column_stack([Wn, np.ones(len(Wn))])
    P = dlt11(Wn, Pn)
    w = X @ P[2]
    if np.median(w) < 0:
        P, w = -P, -w
    if np.any(np.abs(w) < 1e-12):
        return 0, float("inf")
    proj = (X @ P[:2].T) / w[:, None]
    rms = float(np.sqrt(np.mean(np.sum((proj - Pn) ** 2, 1)))) * sp
    d = np.linalg.det(P[:, :3])
    return (1 if d > 0 else -1), rms


def mirror_test(cam, world, px):
    """For too few points for a DLT (4-5, non-coplanar) with the camera's intrinsics: RMS (px) of
    the best pose for the set as given and for its mirror image (y negated)."""
    out = []
    dist = cam.dist
    if cam.lens != "brown":  # another lens model: the ideal (undistorted) pixels
        px, dist = cam.undistort_normalized(px) * [cam.fx, cam.fy] + [cam.cx, cam.cy], None
    for W in (world, world * np.array([1.0, -1.0, 1.0])):
        ok, rvec, tvec = cv2.solvePnP(W, px, cam.K, dist, flags=cv2.SOLVEPNP_SQPNP)
        if not ok:
            out.append(float("inf"))
            continue
        proj, _ = cv2.projectPoints(W, rvec, tvec, cam.K, dist)
        out.append(float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - px) ** 2, 1)))))
    return out[0], out[1]


UNIT_FACTORS = (("millimetres", 1000.0), ("centimetres", 100.0))


def _unit_guess(span_m, max_span_m):
    """('millimetres', 1000) when span / 1000 is a scene size (<= max_span_m), else centimetres, else (None, 1)."""
    for unit, f in UNIT_FACTORS:
        if span_m / f <= max_span_m:
            return unit, f
    return None, 1.0


def check_units(case, conf):
    """Refuse reference coordinates that are not metres, before any solve: one point far outside
    the others (typed in mm or cm) is named; a survey spanning more than `units_max_span_m` reads
    as "coordinates look like millimetres". Field names: reference_points[i].world."""
    refs = list(case.reference_points)
    if len(refs) < 2:
        return
    world = np.array([r.world for r in refs], float).reshape(-1, 3)
    max_span = float(conf.get("units_max_span_m", 1000.0))
    ratio = float(conf.get("units_outlier_ratio", 100.0))
    if len(refs) >= 4:  # a few points far outside the others: named (not "collinear" or "the survey in mm")
        c = np.median(world, 0)
        d = np.linalg.norm(world - c, axis=1)
        core = d <= 10 * max(float(np.median(d)), 1e-9)
        spread = float(d[core].max()) if core.sum() >= 3 else 0.0
        far = np.flatnonzero((d > ratio * spread) & (d > 1.0)) if spread > 0 else []
        if len(far):
            c = np.median(world[core], 0)
            i = int(far[0])
            unit, f = _unit_guess(float(np.linalg.norm(world[i] - c)), 10 * spread)
            others = "" if len(far) == 1 else f"; so do {', '.join(refs[j].name for j in far[1:])}"
            why = (f"this point looks like {unit} (/{f:g} it would be {np.linalg.norm(world[i] / f - c):.2f} m from "
                   "their centre)" if unit else "a typing error?")
            raise VidreconError(
                f"reference_points[{i}].world: {refs[i].name} {np.round(world[i], 3).tolist()} is "
                f"{np.linalg.norm(world[i] - c):.4g} m from the other reference points, which lie within "
                f"{spread:.3g} m of their centre: {why}{others}; every world coordinate must be in metres "
                f"({CONVENTION})")
    span = float(np.max(np.linalg.norm(world[:, None] - world[None], axis=2)))
    if span > max_span:
        unit, f = _unit_guess(span, max_span)
        raise VidreconError(
            f"reference_points[..].world: the reference points span {span / 1000:.3g} km: coordinates look like "
            f"{unit or 'millimetres'} (/{f:g}: {span / f:.3g} m); every world coordinate must be in metres -- divide "
            f"each reference_points[].world (and the track planes' d) by {f:g} (units_max_span_m = {max_span:g})")


def check_camera_distance(cam, world, conf):
    """Refuse a camera solved kilometres from the reference points (survey in mm, or mm/px absurd)."""
    d = float(np.median(np.linalg.norm(np.asarray(world, float).reshape(-1, 3) - cam.position, axis=1)))
    lim = float(conf.get("units_max_camera_distance_m", 2000.0))
    if d > lim:
        mm_px = 1000 * d / max(cam.fx, 1e-9)
        raise VidreconError(
            f"reference_points[..].world: the camera is solved {d / 1000:.3g} km from the reference points "
            f"({mm_px:.4g} mm per pixel there): coordinates look like millimetres; every world coordinate must be in "
            f"metres (units_max_camera_distance_m = {lim:g})")


def check(cam, world, px, case, conf) -> tuple[list, dict]:
    """Raise VidreconError for a frame that cannot be right; return (warnings, info) otherwise.
    cam: the solved Camera; world (N,3) m, px (N,2) px of the reference points used."""
    world, px = np.asarray(world, float).reshape(-1, 3), np.asarray(px, float).reshape(-1, 2)
    warns, info = [], {"checked": True, "convention": CONVENTION}
    check_camera_distance(cam, world, conf)
    if len(world) < 3:
        return warns, info
    tilt_max = float(conf.get("ground_max_tilt_deg", 20.0))
    tol = float(conf.get("ground_tolerance_m", 0.1))
    n, c, rms, s = _plane(world)
    flat = rms < 0.01 or s[2] < 0.03 * s[0]  # a ground survey with camber / kerbs is still flat
    tilt = float(np.degrees(np.arccos(min(1.0, abs(n[2])))))
    ground_defined = flat and s[1] > 0.1 * s[0] and tilt <= tilt_max
    if ground_defined:
        g_n, g_d, src = n, float(n @ c), f"the plane of the reference points, tilted {tilt:.1f} deg"
    else:
        z = world[:, 2]
        counts = np.array([np.sum(np.abs(z - zi) < 0.02) for zi in z])
        if counts.max() >= 3:  # the level most reference points share (floor targets, road markings)
            level = float(np.median(z[np.abs(z - z[np.argmax(counts)]) < 0.02]))
            src = f"z = {level:.3f} m, the level of {counts.max()} reference points"
            g_n, g_d = np.array([0.0, 0.0, 1.0]), level
        else:
            level = float(z.min())
            g_n, g_d, src = np.array([0.0, 0.0, 1.0]), level, f"z = {level:.3f} m, the lowest reference point"
    pos = cam.position
    h = float(g_n @ pos - g_d)
    info.update({"ground": {"normal": g_n.tolist(), "d_m": g_d, "from": src}, "camera_height_m": h})
    up_img = float(cam.R[1] @ np.array([0.0, 0.0, 1.0]))  # camera y (image down) . world Z
    info["world_z_in_image"] = "up" if up_img < 0 else "down"
    hand, dlt_rms = (0, float("inf")) if flat else dlt_handedness(world, px)
    if hand:
        info["handedness_test"] = {"det_sign": hand, "dlt_rms_px": dlt_rms}
    trust = hand != 0 and dlt_rms < max(3.0, 0.01 * max(cam.width or 0, cam.height or 0))
    if not flat and hand == 0 and len(world) >= 4:
        rms, rms_mirror = mirror_test(cam, world, px)
        info["mirror_test"] = {"rms_px": rms, "mirrored_rms_px": rms_mirror}
        if rms > 2.0 and rms_mirror < 0.2 * rms:
            raise VidreconError(
                f"reference_points: the reference set is left-handed: no camera fits it better than {rms:.1f} px "
                f"RMS, its mirror image fits to {rms_mirror:.2f} px (y negated). Fix: " + flip_fix("Y")
                + " (or flip X)")
    if trust and hand < 0:
        P = dlt11(world, px)
        if np.median(np.column_stack([world, np.ones(len(world))]) @ P[2]) < 0:
            P = -P

        def project_dlt(w):
            h_ = np.column_stack([w, np.ones(len(w))]) @ P.T
            return h_[:, :2] / h_[:, 2:]

        ax, seen, new = mirrored_axis(axis_directions(project_dlt, world, "XYZ"))
        others = " or ".join(a for a in "XYZ" if a != ax)
        raise VidreconError(
            "reference_points: the reference set is left-handed (a mirror image of a right-handed frame: the DLT "
            f"projection matrix has det < 0, fitting to {dlt_rms:.2f} px): in the image {seen}, where a right-handed "
            f"frame with Z up and X to the right has Y away from the camera. Fix: {flip_fix(ax)} (+{ax} then points "
            f"{new}; or flip {others}, whichever points the wrong way)")
    if h < -tol:
        where = (f"the calibrated camera is {-h:.2f} m below the ground ({src}), which it sees from beneath")
        if ground_defined:
            ax, seen, new = mirrored_axis(axis_directions(cam.project, world, "XY"))
            other = "X" if ax == "Y" else "Y"
            raise VidreconError(
                f"reference_points: {where}: a coplanar ground survey in a left-handed frame is fitted exactly by a "
                f"camera mirrored through the ground. Here, as the camera sees the ground, {seen}: with Z up a "
                "right-handed frame has +Y 90 deg anticlockwise of +X seen from above (X to the right, Y away from "
                "the camera). A survey whose Z points down (T-Analyst/Tsai: give its .tacal as the case's camera) and "
                "a calibration board's object points as OpenCV states them (board in z = 0, camera on -Z) look the "
                "same. Fix: "
                f"{flip_fix(ax)} (+{ax} then points {new}; flipping {other} instead also works)")
        if up_img > 0:
            raise VidreconError(
                f"reference_points: {where}, and world Z points down in the image: the survey's Z axis points "
                "down. Fix: negate z (and y, to stay right-handed) of every reference point and track plane -- "
                + CONVENTION)
        warns.append(f"{where}: check the survey's Z axis ({CONVENTION}); ignore if the camera really is below "
                     "the surveyed points")
    elif up_img > 0.5:
        warns.append("world Z points down in the image (the camera would be upside down): check the survey's Z axis "
                     f"({CONVENTION})")
    # tracked planes: where does the pick's ray meet them, relative to the ground?
    for t in case.track:
        if t.px is None:
            continue
        o, d = cam.rays(np.asarray(t.px, float)[None])
        d = d[0]
        pn, pd = np.asarray(t.plane[:3], float), float(t.plane[3])
        den = float(d @ pn)
        if abs(den) < 1e-12:
            continue  # edge-on: check_plane_visible reports it
        s_pl = (pd - float(pn @ o)) / den
        if s_pl <= 0:
            continue  # behind the camera: check_plane_visible reports it
        p = o + s_pl * d
        below = float(g_n @ p - g_d)
        if h > 0 and below < -max(tol, 0.02 * s_pl):
            msg = (f"track.{t.name}.plane: {np.round(t.plane, 4).tolist()} is met by the pick's line of sight "
                   f"{-below:.2f} m beyond the ground ({src}): the point would be underground. Check the sign of d "
                   "(a*x + b*y + c*z = d; a wheel hub at 0.33 m is [0, 0, 1, 0.33]) and that the plane's axes are "
                   + CONVENTION)
            if ground_defined:
                raise VidreconError(msg)
            warns.append(msg)
    return warns, info
