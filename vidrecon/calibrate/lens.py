"""Lens (intrinsic) calibration: chessboard photos -> camera profile, and plumb-line distortion.

`vidrecon calib lens IMAGES... --board 9x6 --square 0.025 --name NAME` detects the inner corners
of a chessboard in each photo, fits an OpenCV camera model with cv2.calibrateCameraExtended and
writes calib/NAME.json, which a case file can name as its "camera".

`vidrecon calib plumbline LINES.json --width W --height H [--fx F] --out calib/NAME.json` estimates
radial distortion from image polylines that are straight in the world (lane markings, kerbs, a
vehicle's straight path) by making them straight again (scipy.optimize.least_squares).

Units: pixels (OpenCV convention, origin at the centre of the top-left pixel), metres for the
board, degrees only in reports. Distortion coefficients follow OpenCV [k1, k2, p1, p2, k3, (k4,
k5, k6)] on normalised image coordinates.
"""
from __future__ import annotations

import math
import re
import sys
from pathlib import Path

import cv2
import numpy as np
from scipy.optimize import least_squares

from vidrecon.calibrate.tacal import register_import
from vidrecon.camera import Camera
from vidrecon.commands import load_override
from vidrecon.config import stage_config
from vidrecon.errors import VidreconError
from vidrecon.outputs import provenance, read_json, write_json_atomic
from vidrecon.video import read_image

# model name -> (cv2 flags, names of the free distortion coefficients)
MODELS = {
    "k1": (cv2.CALIB_FIX_K2 | cv2.CALIB_FIX_K3 | cv2.CALIB_ZERO_TANGENT_DIST, ["k1"]),
    "k1k2": (cv2.CALIB_FIX_K3 | cv2.CALIB_ZERO_TANGENT_DIST, ["k1", "k2"]),
    "k1k2p1p2": (cv2.CALIB_FIX_K3, ["k1", "k2", "p1", "p2"]),
    "k1k2p1p2k3": (0, ["k1", "k2", "p1", "p2", "k3"]),
    "rational": (cv2.CALIB_RATIONAL_MODEL, ["k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6"]),
}
# order of cv2.calibrateCameraExtended's stdDeviationsIntrinsics
_STD_ORDER = ["fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6",
              "s1", "s2", "s3", "s4", "tau_x", "tau_y"]
IMAGE_EXTS = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".pgm", ".ppm")


# ------------------------------------------------------------------------------------------
# chessboard calibration
# ------------------------------------------------------------------------------------------
def parse_board(text: str) -> tuple[int, int]:
    """'9x6' -> (9, 6): inner corners per row (columns) and per column (rows)."""
    m = re.fullmatch(r"\s*(\d+)\s*[xX×]\s*(\d+)\s*", str(text))
    if not m:
        raise VidreconError(f"--board '{text}': expected COLSxROWS inner corners, e.g. 9x6")
    cols, rows = int(m.group(1)), int(m.group(2))
    if cols < 2 or rows < 2:
        raise VidreconError(f"--board '{text}': a chessboard needs at least 2x2 inner corners")
    return cols, rows


def board_points(cols: int, rows: int, square_m: float) -> np.ndarray:
    """Inner-corner positions (cols*rows, 3) on the board plane z = 0, metres, row-major."""
    obj = np.zeros((rows * cols, 3), np.float32)
    obj[:, :2] = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * square_m
    return obj


def expand_images(paths) -> list[Path]:
    """Image files in the order given; a folder stands for its image files sorted by name."""
    out = []
    for p in map(Path, paths):
        if p.is_dir():
            found = sorted(q for q in p.iterdir() if q.suffix.lower() in IMAGE_EXTS)
            if not found:
                raise VidreconError(f"{p}: folder holds no images ({', '.join(IMAGE_EXTS)})")
            out.extend(found)
        elif not p.exists():
            raise VidreconError(f"{p}: image not found")
        else:
            out.append(p)
    if not out:
        raise VidreconError("no calibration images given")
    return out


def read_gray(path) -> np.ndarray:
    path = Path(path)
    if not path.exists():
        raise VidreconError(f"{path}: image not found")
    return read_image(path, "gray")  # 16-bit photos scaled by their own bit depth


def _min_spacing_px(corners: np.ndarray, cols: int, rows: int) -> float:
    g = corners.reshape(rows, cols, 2)
    return float(min(np.linalg.norm(np.diff(g, axis=0), axis=2).min(),
                     np.linalg.norm(np.diff(g, axis=1), axis=2).min()))


def detect_corners(gray: np.ndarray, cols: int, rows: int, detect_conf: dict):
    """Inner corners (cols*rows, 2) px, or None. Returns (corners, detector used, half-window px)."""
    corners, how = None, None
    if detect_conf["detector"] == "sb":
        ok, c = cv2.findChessboardCornersSB(gray, (cols, rows))
        if ok:
            corners, how = c, "sb"
    elif detect_conf["detector"] != "classic":
        raise VidreconError(f"lens.detect.detector: '{detect_conf['detector']}' is not one of sb, classic")
    if corners is None:
        ok, c = cv2.findChessboardCorners(gray, (cols, rows),
                                          flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
        if ok:
            corners, how = c, "classic"
    if corners is None:
        return None, None, None
    corners = np.ascontiguousarray(corners, np.float32).reshape(-1, 1, 2)
    win = None
    if detect_conf["subpix"]:
        sp = _min_spacing_px(corners, cols, rows)
        win = int(np.clip(math.floor(detect_conf["subpix_window_frac"] * sp),
                          detect_conf["subpix_window_min"], detect_conf["subpix_window_max"]))
        crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 100, 1e-4)
        corners = cv2.cornerSubPix(gray, corners, (win, win), (-1, -1), crit)
    return corners.reshape(-1, 2), how, win


def _progress(seq, desc):
    try:
        # lazy import: tqdm only when a progress bar is shown
        from tqdm import tqdm

        return tqdm(seq, desc=desc, unit="img", file=sys.stderr, disable=not sys.stderr.isatty())
    except ImportError:  # pragma: no cover
        return seq


def calibrate_lens(images, board: tuple[int, int], square_m: float, conf: dict, name: str = "camera") -> dict:
    """Detect the board in every image and calibrate. Returns the profile (without provenance).

    images: paths; board: (cols, rows) inner corners; square_m: square side (m); conf: the
    [lens] settings (vidrecon/defaults/lens.toml).
    """
    cols, rows = board
    if not (square_m > 0 and math.isfinite(square_m)):
        raise VidreconError(f"--square {square_m}: the square size must be a positive length in metres")
    model = conf["model"]
    if model not in MODELS:
        raise VidreconError(f"lens.model: '{model}' is not one of {', '.join(MODELS)}")
    images = [Path(p) for p in images]
    obj = board_points(cols, rows, square_m)

    size = None
    views, not_found = [], []
    for path in _progress(images, "detecting board"):
        gray = read_gray(path)
        hw = (gray.shape[1], gray.shape[0])
        if size is None:
            size = hw
        elif hw != size:
            raise VidreconError(f"{path}: image is {hw[0]}x{hw[1]} px but {images[0].name} is {size[0]}x{size[1]}; "
                                "all calibration images must come from the same camera mode")
        corners, how, win = detect_corners(gray, cols, rows, conf["detect"])
        if corners is None:
            not_found.append(path.name)
        else:
            views.append({"path": path, "corners": corners, "detector": how, "win": win})

    if not views:
        raise VidreconError(f"chessboard {cols}x{rows} (inner corners) not found in any of the {len(images)} images "
                            f"({', '.join(not_found[:6])}{', ...' if len(not_found) > 6 else ''}); "
                            "check --board counts INNER corners (squares minus one) and the board is fully visible")
    if len(views) < conf["min_views"]:
        raise VidreconError(f"only {len(views)} usable view(s) ({', '.join(v['path'].name for v in views)}); "
                            f"calibration needs at least {conf['min_views']} views of the board in different "
                            f"orientations (board not found in: {', '.join(not_found) or 'none'})")

    W, H = size
    flags, dist_names = MODELS[model]
    if conf["fix_aspect_ratio"]:
        flags |= cv2.CALIB_FIX_ASPECT_RATIO
    if conf["fix_principal_point"]:
        flags |= cv2.CALIB_FIX_PRINCIPAL_POINT
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)
    obj_pts = [obj] * len(views)
    img_pts = [v["corners"].reshape(-1, 1, 2).astype(np.float32) for v in views]
    rms, K, dist, rvecs, tvecs, std_in, _std_ex, per_view = cv2.calibrateCameraExtended(
        obj_pts, img_pts, (W, H), np.eye(3), None, flags=flags, criteria=crit)
    dist = dist.ravel()
    std_in = std_in.ravel()
    n_dist = 8 if model == "rational" else 5
    dist_out = [float(x) for x in dist[:n_dist]]

    std = {}
    for nm in ["fx", "fy", "cx", "cy"] + dist_names:
        std[nm] = float(std_in[_STD_ORDER.index(nm)])
    if conf["fix_aspect_ratio"]:
        std["fx"] = std["fy"]  # fx = fy exactly, OpenCV reports only fy as free
    if conf["fix_principal_point"]:
        std.pop("cx"), std.pop("cy")

    lens, selection = "brown", None
    if conf.get("fisheye_candidate", False):
        n_free_in = (1 if conf["fix_aspect_ratio"] else 2) + (0 if conf["fix_principal_point"] else 2)
        selection = _fisheye_selection(obj_pts, img_pts, (W, H), K, float(rms), n_free_in + len(dist_names),
                                       model, conf)
        if selection["chosen"] == "equidistant":
            fe = selection.pop("_fit")
            lens, model, K, rvecs, tvecs, rms = "equidistant", "fisheye", fe["K"], fe["rvecs"], fe["tvecs"], fe["rms"]
            dist_names, dist_out = ["k1", "k2", "k3", "k4"], [float(x) for x in fe["D"]] + [0.0]
            std = {}  # cv2.fisheye.calibrate gives no parameter uncertainty
        selection.pop("_fit", None)

    # per-view errors, tilt and distance
    centre = obj.mean(axis=0).astype(float)
    per = []
    all_px = []
    errs_view = [None] * len(views)
    for i, (v, rv, tv) in enumerate(zip(views, rvecs, tvecs)):
        c = Camera(K[0, 0], K[1, 1], K[0, 2], K[1, 2], dist=dist_out, rvec=np.ravel(rv), tvec=np.ravel(tv), lens=lens)
        errs_view[i] = np.linalg.norm(c.project(obj) - v["corners"], axis=1)
    if lens != "brown":
        per_view = np.array([np.sqrt(np.mean(e**2)) for e in errs_view])
    for v, rv, tv, e, err in zip(views, rvecs, tvecs, per_view.ravel(), errs_view):
        R = cv2.Rodrigues(rv)[0]
        tilt = math.degrees(math.acos(min(1.0, abs(R[2, 2]))))
        per.append({
            "image": v["path"].name, "detector": v["detector"], "subpix_half_window_px": v["win"],
            "rms_px": float(e), "max_px": float(err.max()), "tilt_deg": tilt,
            "distance_m": float(np.linalg.norm(R @ centre + tv.ravel())),
        })
        all_px.append(v["corners"])
    all_px = np.concatenate(all_px)

    fx, fy, cx, cy = float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])
    coverage = _coverage(all_px, W, H, cx, cy, conf["warn"]["coverage_grid"])
    warnings = _lens_warnings(conf, views, not_found, per, coverage, dist_names, dist_out, std, model)

    return {
        "camera": {"fx": fx, "fy": fy, "cx": cx, "cy": cy, "dist": dist_out, "width": W, "height": H, "name": name,
                   **({"lens": lens} if lens != "brown" else {})},
        "model": model,
        "method": "chessboard (cv2.calibrateCameraExtended" + (", cv2.fisheye.calibrate)" if lens != "brown" else ")"),
        **({"lens_selection": selection} if selection else {}),
        "rms_px": float(rms),
        "std": std,
        "n_views": len(views),
        "per_view": per,
        "not_found": not_found,
        "coverage": coverage,
        "warnings": warnings,
        "board": {"inner_corners": f"{cols}x{rows}", "cols": cols, "rows": rows, "square_m": float(square_m)},
        "settings": conf,
    }


def _fisheye_selection(obj_pts, img_pts, size, K, rms_brown, n_intr_brown, model, conf):
    """The Brown fit (`model`, rms_brown px, n_intr_brown intrinsic parameters) against the
    equidistant fisheye (cv2.fisheye.calibrate, fx fy cx cy k1..k4) by BIC on the corner residuals:
    {"criterion", "candidates": [rows], "chosen", "_fit": the fisheye fit}."""
    n_views = len(obj_pts)
    n_pts = sum(len(o) for o in obj_pts)
    n_obs = 2 * n_pts

    def row(name, rms, n_par):
        rss = rms**2 * n_pts
        return {"model": name, "rms_px": float(rms), "parameters": int(n_par),
                "bic": float(n_obs * np.log(max(rss, 1e-12) / n_obs) + n_par * np.log(n_obs))}

    rows = [row(model, rms_brown, n_intr_brown + 6 * n_views)]
    out = {"criterion": f"BIC, the equidistant fisheye kept when lower by more than {conf['fisheye_bic_margin']:g}",
           "candidates": rows, "chosen": "brown"}
    flags = cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC | cv2.fisheye.CALIB_FIX_SKEW | cv2.fisheye.CALIB_USE_INTRINSIC_GUESS
    if conf["fix_principal_point"]:
        flags |= cv2.fisheye.CALIB_FIX_PRINCIPAL_POINT
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)
    try:
        rms, Kf, D, rv, tv = cv2.fisheye.calibrate([o.reshape(-1, 1, 3).astype(np.float64) for o in obj_pts],
                                                   [p.reshape(-1, 1, 2).astype(np.float64) for p in img_pts], size,
                                                   K.copy(), np.zeros((4, 1)), flags=flags, criteria=crit)
    except cv2.error as e:
        out["equidistant"] = f"cv2.fisheye.calibrate failed: {str(e).strip().splitlines()[-1]}"
        return out
    n_intr = 4 + 4 - (2 if conf["fix_principal_point"] else 0)
    fe = row("equidistant", rms, n_intr + 6 * n_views)
    fe["delta_bic"] = fe["bic"] - rows[0]["bic"]
    rows.append(fe)
    if fe["bic"] < rows[0]["bic"] - conf["fisheye_bic_margin"]:
        out["chosen"] = "equidistant"
    out["_fit"] = {"rms": float(rms), "K": Kf, "D": np.ravel(D), "rvecs": rv, "tvecs": tv}
    return out


def _coverage(px, W, H, cx, cy, grid):
    """Where the detected corners fell: counts per grid cell (row-major, top row first) and the
    largest corner radius reached as a fraction of the radius of the farthest image corner."""
    gx = np.clip((px[:, 0] / W * grid).astype(int), 0, grid - 1)
    gy = np.clip((px[:, 1] / H * grid).astype(int), 0, grid - 1)
    counts = np.zeros((grid, grid), int)
    np.add.at(counts, (gy, gx), 1)
    r_img = max(math.hypot(x - cx, y - cy) for x in (0, W - 1) for y in (0, H - 1))
    r_max = float(np.hypot(px[:, 0] - cx, px[:, 1] - cy).max())
    names = {(0, 0): "top-left", (0, grid - 1): "top-right", (grid - 1, 0): "bottom-left",
             (grid - 1, grid - 1): "bottom-right"}
    return {
        "grid": grid,
        "points_per_cell": counts.tolist(),
        "empty_cells": int((counts == 0).sum()),
        "empty_image_corners": [nm for (r, c), nm in names.items() if counts[r, c] == 0],
        "radius_reached_frac": r_max / r_img,
    }


def _lens_warnings(conf, views, not_found, per, coverage, dist_names, dist, std, model):
    w = []
    if len(views) < conf["warn_views"]:
        w.append(f"only {len(views)} usable views; 10-20 views in varied orientations are recommended")
    if not_found:
        w.append(f"board not found in {len(not_found)} image(s): {', '.join(not_found)}")
    if coverage["empty_image_corners"]:
        w.append("no board corners in the " + ", ".join(coverage["empty_image_corners"]) +
                 f" cell(s) of a {coverage['grid']}x{coverage['grid']} grid: distortion there is extrapolated; "
                 "add views with the board in those image corners")
    if coverage["radius_reached_frac"] < 0.8:
        w.append(f"corners reach only {100 * coverage['radius_reached_frac']:.0f}% of the way to the image corners; "
                 "distortion beyond is extrapolated")
    max_tilt = max(p["tilt_deg"] for p in per)
    if max_tilt < conf["warn"]["min_tilt_deg"]:
        w.append(f"board nearly fronto-parallel in every view (max tilt {max_tilt:.1f} deg < "
                 f"{conf['warn']['min_tilt_deg']:g}): focal length and principal point are poorly determined; "
                 "add views tilted 30-45 deg")
    bad = [p["image"] for p in per if p["rms_px"] > conf["warn"]["max_view_rms_px"]]
    if bad:
        w.append(f"views with RMS > {conf['warn']['max_view_rms_px']:g} px (likely bad corners or motion blur; "
                 f"consider removing): {', '.join(bad)}")
    loose = [f"{nm} = {dist[i]:.4g} +/- {std[nm]:.2g}"
             for i, nm in enumerate(dist_names) if nm in std and std[nm] > abs(dist[i]) and std[nm] > 1e-3]
    if loose:
        w.append("coefficients not determined by these views (std > |value|): " + "; ".join(loose) +
                 (f"; a simpler model than '{model}' may extrapolate better" if model != "k1" else ""))
    return w


# ------------------------------------------------------------------------------------------
# plumb-line distortion
# ------------------------------------------------------------------------------------------
def load_lines(path) -> tuple[list[np.ndarray], list[str]]:
    """LINES.json -> (list of (N,2) pixel arrays, names).

    Accepted forms: [[[u,v],...], ...], {"lines": [...]}, and lines given as
    {"name": "kerb", "points": [[u,v],...]}.
    """
    path = Path(path)
    raw = read_json(path, "lines file")
    lines = raw.get("lines") if isinstance(raw, dict) else raw
    if not isinstance(lines, list) or not lines:
        raise VidreconError(f"{path}: expected a list of polylines (or {{\"lines\": [...]}}), each a list of [u, v] px")
    out, names = [], []
    for i, ln in enumerate(lines):
        nm = f"lines[{i}]"
        pts = ln
        if isinstance(ln, dict):
            pts = ln.get("points")
            if ln.get("name"):
                nm = f"lines[{i}] ({ln['name']})"
        if not isinstance(pts, list):
            raise VidreconError(f"{path}: {nm}: expected a list of [u, v] points")
        try:
            arr = np.asarray(pts, float)
        except (TypeError, ValueError):
            raise VidreconError(f"{path}: {nm}: points must be [u, v] number pairs") from None
        if arr.ndim != 2 or arr.shape[1] != 2:
            raise VidreconError(f"{path}: {nm}: points must be [u, v] number pairs")
        if not np.all(np.isfinite(arr)):
            raise VidreconError(f"{path}: {nm}: points must be finite numbers")
        if len(arr) < 3:
            raise VidreconError(f"{path}: {nm}: {len(arr)} point(s); a line needs at least 3 points "
                                "(2 points are always straight and say nothing about distortion)")
        out.append(arr)
        names.append(nm)
    return out, names


def undistort_radial_px(px, k1, k2, centre, f, with_scale=False):
    """Distorted pixels (N,2) -> ideal pixels for the radial model r_d = r_u (1 + k1 r_u^2 + k2 r_u^4)
    in normalised units (r = pixel radius / f) about `centre`.

    The ideal pixels depend on k1/f^2 and k2/f^4 only, not on f itself. With with_scale, also
    return S = r_u/r_d and dS/d(rho_d) (per px) for the Jacobian of the map.
    """
    px = np.asarray(px, float)
    v = px - centre
    rd = np.hypot(v[:, 0], v[:, 1]) / f
    ru = rd.copy()
    for _ in range(50):
        r2 = ru * ru
        g = ru * (1 + k1 * r2 + k2 * r2 * r2) - rd
        dg = 1 + 3 * k1 * r2 + 5 * k2 * r2 * r2
        dg = np.where(dg > 0.05, dg, 0.05)  # outside the invertible range: keep the step bounded
        step = g / dg
        ru = np.clip(ru - step, 0.0, 4.0 * rd + 1.0)
        if np.max(np.abs(step), initial=0.0) < 1e-14:
            break
    safe = np.where(rd > 0, rd, 1.0)
    S = np.where(rd > 0, ru / safe, 1.0)
    out = centre + v * S[:, None]
    if not with_scale:
        return out
    r2 = ru * ru
    dru = 1.0 / np.maximum(1 + 3 * k1 * r2 + 5 * k2 * r2 * r2, 1e-6)  # d r_u / d r_d
    dS = np.where(rd > 0, (dru * rd - ru) / (safe * safe), 0.0) / f  # per px of rho_d
    return out, S, dS


def invertible_radius_px(k1, k2, f) -> float:
    """Largest distorted radius (px) up to which the radial model is monotonic (invertible)."""
    # d r_d / d r_u = 1 + 3 k1 r^2 + 5 k2 r^4 = 0: smallest positive root in r^2
    roots = np.roots([5 * k2, 3 * k1, 1.0]) if k2 != 0 else (np.array([-1 / (3 * k1)]) if k1 < 0 else np.array([]))
    r2 = [r.real for r in np.atleast_1d(roots) if abs(r.imag) < 1e-12 and r.real > 0]
    if not r2:
        return math.inf
    ru = math.sqrt(min(r2))
    return float(f * ru * (1 + k1 * ru**2 + k2 * ru**4))


def _line_residuals(q: np.ndarray, w: np.ndarray | None = None) -> np.ndarray:
    """Signed perpendicular distances of points (N,2) to their total-least-squares line; with
    the map's Jacobian scale (S, dS, v) given, converted to distorted (observed) pixel units."""
    m = q.mean(axis=0)
    _, _, vt = np.linalg.svd(q - m, full_matrices=False)
    n = vt[1]
    r = (q - m) @ n
    if w is None:
        return r
    S, dS, v = w
    # undistortion map u(d) = c + v S(|v|); J = S I + dS (v v^T)/|v|; a point error delta_d moves
    # the residual by n^T J delta_d, so divide by |J n| to express it in observed pixels
    rho = np.hypot(v[:, 0], v[:, 1])
    vn = np.where(rho > 0, (v @ n) / np.where(rho > 0, rho, 1.0), 0.0)
    Jn = S[:, None] * n + (dS * vn)[:, None] * v
    return r / np.hypot(Jn[:, 0], Jn[:, 1])


def fit_plumbline(lines, width: int, height: int, fx: float | None, conf: dict, names=None) -> dict:
    """Radial distortion from image polylines that are straight in the world.

    lines: list of (N,2) pixel arrays; fx: focal length px, or None (then the [plumbline]
    assumed_fx_over_width * width is assumed and only k1/fx^2, k2/fx^4 are meaningful).
    Returns the profile (without provenance).
    """
    pc = conf["plumbline"]
    if not (width and height and width > 0 and height > 0):
        raise VidreconError("--width and --height must be positive image dimensions in px")
    if fx is not None and not fx > 0:
        raise VidreconError(f"--fx {fx}: focal length must be positive (px)")
    names = names or [f"lines[{i}]" for i in range(len(lines))]
    fx_assumed = fx is None
    f = float(pc["assumed_fx_over_width"] * width) if fx_assumed else float(fx)
    c0 = np.array([(width - 1) / 2.0, (height - 1) / 2.0])
    fit_k2, fit_c = bool(pc["fit_k2"]), bool(pc["fit_centre"])
    pnames = ["k1"] + (["k2"] if fit_k2 else []) + (["cx", "cy"] if fit_c else [])

    def unpack(p):
        k1 = p[0]
        k2 = p[1] if fit_k2 else 0.0
        c = np.array(p[-2:]) if fit_c else c0
        return k1, k2, c

    def undist_resid(ln, k1, k2, c):
        q, S, dS = undistort_radial_px(ln, k1, k2, c, f, with_scale=True)
        return _line_residuals(q, (S, dS, ln - c))

    def residuals(p):
        k1, k2, c = unpack(p)
        r = np.concatenate([undist_resid(ln, k1, k2, c) for ln in lines])
        return np.nan_to_num(r, nan=1e6, posinf=1e6, neginf=-1e6)

    p0 = np.array([0.0] + ([0.0] if fit_k2 else []) + (list(c0) if fit_c else []))
    # parameter scales: k's are O(0.1), the centre O(10 px)
    xs = np.array([0.1] + ([0.1] if fit_k2 else []) + ([10.0, 10.0] if fit_c else []))
    sol = least_squares(residuals, p0, x_scale=xs, method="lm", xtol=1e-12, ftol=1e-12, gtol=1e-12)
    k1, k2, c = unpack(sol.x)

    n = sum(len(ln) for ln in lines)
    dof = n - len(pnames) - 2 * len(lines)
    J = sol.jac
    std = {nm: float("nan") for nm in pnames}
    cov = None
    if dof > 0:
        s2 = float(sol.fun @ sol.fun) / dof
        try:
            cov = s2 * np.linalg.inv(J.T @ J)
            std = {nm: float(math.sqrt(max(cov[i, i], 0.0))) for i, nm in enumerate(pnames)}
        except np.linalg.LinAlgError:
            cov = None

    before = np.concatenate([_line_residuals(ln) for ln in lines])
    per_line = []
    for nm, ln in zip(names, lines):
        r0 = _line_residuals(ln)
        r1 = undist_resid(ln, k1, k2, c)
        per_line.append({"line": nm, "n_points": len(ln), "rms_before_px": float(np.sqrt(np.mean(r0**2))),
                         "rms_px": float(np.sqrt(np.mean(r1**2))), "max_px": float(np.abs(r1).max())})

    corners = np.array([[0, 0], [width - 1, 0], [0, height - 1], [width - 1, height - 1]], float)
    r_img = float(np.linalg.norm(corners - c, axis=1).max())
    allpx = np.concatenate(lines)
    reach = float(np.linalg.norm(allpx - c, axis=1).max() / r_img)
    r_inv = invertible_radius_px(k1, k2, f)
    # grid over the image (inside the invertible range): correction size and its 1-sigma uncertainty
    gu, gv = np.meshgrid(np.linspace(0, width - 1, 33), np.linspace(0, height - 1, 19))
    grid = np.column_stack([gu.ravel(), gv.ravel()])
    rg = np.linalg.norm(grid - c, axis=1)
    grid, rg = grid[rg < 0.999 * r_inv], rg[rg < 0.999 * r_inv]
    shift = float(np.linalg.norm(undistort_radial_px(grid, k1, k2, c, f) - grid,
                                 axis=1).max()) if len(grid) else math.nan
    sig_all = sig_reach = math.nan
    if cov is not None and len(grid):
        G = np.zeros((len(grid), 2, len(pnames)))
        for i in range(len(pnames)):
            h = np.zeros(len(pnames))
            h[i] = max(std[pnames[i]], 1e-9) * 1e-3
            G[:, :, i] = (undistort_radial_px(grid, *unpack(sol.x + h), f) -
                          undistort_radial_px(grid, *unpack(sol.x - h), f)) / (2 * h[i])
        var = np.einsum("nij,jk,nik->n", G, cov, G)  # trace of the 2x2 covariance of each grid point
        sig = np.sqrt(np.maximum(var, 0))
        sig_all = float(sig.max())
        inside = rg <= reach * r_img
        sig_reach = float(sig[inside].max()) if inside.any() else math.nan

    warnings = []
    if fx_assumed:
        warnings.append(f"fx not given: assumed fx = {f:g} px ({pc['assumed_fx_over_width']:g} x width). Straight "
                        f"lines measure only k1/fx^2 = {k1 / f**2:.6g} px^-2" +
                        (f" and k2/fx^4 = {k2 / f**4:.6g} px^-4" if fit_k2 else "") +
                        "; the undistortion of pixels is right, but fx itself is unmeasured: with the true fx, "
                        "k1 = (k1/fx^2) * fx^2. Give --fx, or let the case calibration estimate it.")
    if len(lines) < pc["warn_lines"]:
        warnings.append(f"only {len(lines)} line(s); {pc['warn_lines']}+ lines spread over the image, "
                        "in different directions and away from the centre, are recommended")
    if reach < 0.7:
        warnings.append(f"line points reach only {100 * reach:.0f}% of the way to the image corners: "
                        "distortion beyond is extrapolated")
    if r_inv < r_img:
        warnings.append(
            f"the fitted model folds over beyond {r_inv:.0f} px from the centre (image corners at "
            f"{r_img:.0f} px): undistortion is undefined there; fit k2 (--k2) or add lines near the corners"
        )
    for i, nm in enumerate(pnames):
        if nm.startswith("k") and not (std[nm] < abs(sol.x[i])):
            warnings.append(f"{nm} = {sol.x[i]:.4g} +/- {std[nm]:.2g} is not determined by these lines")
    if not sol.success:
        warnings.append(f"optimiser did not converge: {sol.message}")

    if dof <= 0:
        warnings.append(f"{n} points on {len(lines)} lines leave no redundancy for {len(pnames)} parameter(s): "
                        "no uncertainty can be given; click more points")
    fx_out = f
    return _finite_or_none({
        "camera": {"fx": fx_out, "fy": fx_out, "cx": float(c[0]), "cy": float(c[1]),
                   "dist": [float(k1), float(k2), 0.0, 0.0, 0.0], "width": int(width), "height": int(height),
                   "name": None},
        "model": "plumbline-" + "".join(n for n in pnames if n.startswith("k")),
        "method": "plumb-line (straight-line) radial distortion, scipy.optimize.least_squares",
        "fx_assumed": fx_assumed,
        "observable": {"k1_over_fx2_per_px2": float(k1 / f**2), "k2_over_fx4_per_px4": float(k2 / f**4)},
        "rms_px": float(np.sqrt(np.mean(sol.fun**2))),  # straightness residual, observed px
        "rms_before_px": float(np.sqrt(np.mean(before**2))),
        "std": std,
        "fitted": pnames,
        "max_correction_px": shift,
        "undistortion_std_px": {"max_over_image": sig_all, "max_within_lines_reach": sig_reach},
        "invertible_radius_px": r_inv if math.isfinite(r_inv) else None,
        "radius_reached_frac": reach,
        "n_lines": len(lines),
        "n_points": int(n),
        "per_line": per_line,
        "warnings": warnings,
        "settings": conf["plumbline"],
    })


def _finite_or_none(o):
    """Replace NaN/inf floats (undetermined quantities) by None so the JSON stays valid."""
    if isinstance(o, dict):
        return {k: _finite_or_none(v) for k, v in o.items()}
    if isinstance(o, list):
        return [_finite_or_none(v) for v in o]
    if isinstance(o, float) and not math.isfinite(o):
        return None
    return o


# ------------------------------------------------------------------------------------------
# stage entry points (write the profile) and report text
# ------------------------------------------------------------------------------------------
def lens_main(conf: dict, images, board: str, square_m: float, name: str, out) -> Path:
    """Calibrate from chessboard images and write the camera profile JSON to `out`."""
    paths = expand_images(images)
    prof = calibrate_lens(paths, parse_board(board), square_m, conf, name=name)
    prof["provenance"] = provenance({f"image{i:03d}": p for i, p in enumerate(paths)})
    return write_json_atomic(out, prof)


def plumbline_main(conf: dict, lines_path, width: int, height: int, fx: float | None, name: str, out) -> Path:
    """Fit plumb-line distortion from LINES.json and write the camera profile JSON to `out`."""
    lines, names = load_lines(lines_path)
    prof = fit_plumbline(lines, width, height, fx, conf, names)
    prof["camera"]["name"] = name
    prof["provenance"] = provenance({"lines": lines_path})
    return write_json_atomic(out, prof)


def format_lens_report(prof: dict) -> str:
    cam, std = prof["camera"], prof["std"]
    L = [f"camera '{cam['name']}': {cam['width']}x{cam['height']} px, model {prof['model']}, "
         f"{prof['n_views']} views, overall RMS {prof['rms_px']:.3f} px"]
    fisheye = cam.get("lens") == "equidistant"
    for k in ("fx", "fy", "cx", "cy"):
        s = f" +/- {std[k]:.2f}" if k in std else " (no std: cv2.fisheye)" if fisheye else " (fixed)"
        L.append(f"  {k:3s} = {cam[k]:10.3f}{s} px")
    dn = ["k1", "k2", "k3", "k4"] if fisheye else MODELS[prof["model"]][1]
    for i, k in enumerate(dn):
        L.append(f"  {k:3s} = {cam['dist'][i]:10.5f}" + (f" +/- {std[k]:.5f}" if k in std else ""))
    for r in (prof.get("lens_selection") or {}).get("candidates", []):
        L.append(f"  lens {r['model']:12s} rms {r['rms_px']:.3f} px  BIC {r['bic']:.1f}"
                 + ("  (chosen)" if (r["model"] == "equidistant") == fisheye else ""))
    L.append("  image                 det     win  rms_px  max_px  tilt_deg  dist_m")
    for p in prof["per_view"]:
        L.append(f"  {p['image'][:21]:21s} {p['detector']:7s} {str(p['subpix_half_window_px']):>4s}  {p['rms_px']:6.3f}"
                 f"  {p['max_px']:6.3f}  {p['tilt_deg']:8.1f}  {p['distance_m']:6.3f}")
    cov = prof["coverage"]
    L.append(f"  coverage: {cov['grid']}x{cov['grid']} cells with corners: {cov['grid']**2 - cov['empty_cells']}/"
             f"{cov['grid']**2}; radius reached {100 * cov['radius_reached_frac']:.0f}% of image corner")
    if prof["not_found"]:
        L.append("  board not found in: " + ", ".join(prof["not_found"]))
    L += [f"  WARNING: {w}" for w in prof["warnings"]]
    return "\n".join(L)


def _fmt(x, spec):
    return "n/a" if x is None else format(x, spec)


def format_plumbline_report(prof: dict) -> str:
    cam, std = prof["camera"], prof["std"]
    L = [f"plumb-line '{cam['name']}': {prof['n_lines']} lines, {prof['n_points']} points; straightness RMS "
         f"{prof['rms_before_px']:.3f} px -> {prof['rms_px']:.3f} px; fx {cam['fx']:g} px"
         + (" (ASSUMED)" if prof["fx_assumed"] else "")]
    vals = {"k1": cam["dist"][0], "k2": cam["dist"][1], "cx": cam["cx"], "cy": cam["cy"]}
    for k in prof["fitted"]:
        L.append(f"  {k:3s} = {vals[k]:.6g} +/- " + (f"{std[k]:.2g}" if std[k] is not None else "(undetermined)"))
    us = prof["undistortion_std_px"]
    L.append(f"  k1/fx^2 = {prof['observable']['k1_over_fx2_per_px2']:.6g} px^-2; undistortion moves pixels by up to "
             f"{_fmt(prof['max_correction_px'], '.1f')} px, uncertain by (1 sigma) {_fmt(us['max_over_image'], '.2f')} "
             f"px at worst in the image, {_fmt(us['max_within_lines_reach'], '.2f')} px within the lines' reach "
             f"({100 * prof['radius_reached_frac']:.0f}% of the corner radius)")
    for p in prof["per_line"]:
        L.append(f"  {p['line']:24s} n={p['n_points']:4d}  rms {p['rms_before_px']:.3f} -> {p['rms_px']:.3f} px"
                 f"  (max {p['max_px']:.3f})")
    L += [f"  WARNING: {w}" for w in prof["warnings"]]
    return "\n".join(L)


# ------------------------------------------------------------------------------------------
# CLI
# ------------------------------------------------------------------------------------------
def register(subparsers):
    p = subparsers.add_parser("calib")  # its one-line help: vidrecon.cli.HELP
    sub = p.add_subparsers(dest="calib_action", metavar="ACTION")

    def _help(_args) -> int:
        p.print_help()
        return 2

    p.set_defaults(func=_help)

    lp = sub.add_parser("lens", help="calibrate intrinsics and distortion from chessboard photos")
    lp.add_argument("images", nargs="+", help="chessboard photos (files or folders of images)")
    lp.add_argument("--board", required=True, help="inner corners COLSxROWS, e.g. 9x6 (squares minus one)")
    lp.add_argument("--square", required=True, type=float, help="square side in metres, e.g. 0.025")
    lp.add_argument("--name", required=True, help="camera name (profile goes to calib/NAME.json)")
    lp.add_argument("--out", help="profile path (default calib/NAME.json)")
    lp.add_argument("--model", choices=list(MODELS), help="distortion model (default from lens.toml: k1k2p1p2k3)")
    lp.add_argument("--fix-aspect", action="store_true", help="constrain fx = fy")
    lp.add_argument("--config", help="TOML file with a [lens] table overriding vidrecon/defaults/lens.toml")
    lp.set_defaults(func=_cli_lens)

    pp = sub.add_parser("plumbline", help="radial distortion from polylines that are straight in the world")
    pp.add_argument("lines", help="LINES.json: [[[u,v],...], ...] or {\"lines\": [...]}, pixels")
    pp.add_argument("--width", required=True, type=int, help="image width px")
    pp.add_argument("--height", required=True, type=int, help="image height px")
    pp.add_argument("--fx", type=float, help="focal length px if known (else assumed; only k1/fx^2 is measured)")
    pp.add_argument("--out", required=True, help="profile path, e.g. calib/NAME.json")
    pp.add_argument("--name", help="camera name (default: --out file stem)")
    pp.add_argument("--k2", action="store_true", help="also fit k2")
    pp.add_argument("--fit-centre", action="store_true", help="also fit the distortion centre")
    pp.add_argument("--config", help="TOML file with a [lens] table ([lens.plumbline]) overriding defaults")
    pp.set_defaults(func=_cli_plumbline)

    register_import(sub)


def _conf(args):
    return stage_config("lens", None, load_override(args, ("lens",)))


def _cli_lens(args) -> int:
    conf = _conf(args)
    if args.model:
        conf["model"] = args.model
    if args.fix_aspect:
        conf["fix_aspect_ratio"] = True
    parse_board(args.board)  # fail fast on a wrong --board before reading images
    out = Path(args.out) if args.out else Path("calib") / f"{args.name}.json"
    path = lens_main(conf, args.images, args.board, args.square, args.name, out)
    print(format_lens_report(read_json(path)))
    print(f"wrote {path}")
    return 0


def _cli_plumbline(args) -> int:
    conf = _conf(args)
    if args.k2:
        conf["plumbline"]["fit_k2"] = True
    if args.fit_centre:
        conf["plumbline"]["fit_centre"] = True
    out = Path(args.out)
    path = plumbline_main(conf, args.lines, args.width, args.height, args.fx, args.name or out.stem, out)
    print(format_plumbline_report(read_json(path)))
    print(f"wrote {path}")
    return 0
