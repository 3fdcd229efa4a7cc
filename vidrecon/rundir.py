"""The run folder: one place that knows every artifact's file name, and one reader and writer each.

    rd = RunDir(out)
    rd.calibration, rd.tracks, rd.motion, rd.vehicle_motion, rd.speed, rd.sim, ...   paths
    rd.read_calibration() / rd.write_calibration(doc), rd.read_tracks(), rd.read_motion(), ...
    rd.is_fresh("calibration", {"case": case.path})   recorded input hashes match the files

No stage spells another stage's file name: stages ask RunDir. CSV artifacts are plain CSV (one
header line, then rows: `pandas.read_csv(path)` reads them without options); their provenance and
column documentation are in a JSON sidecar next to them (`tracks.meta.json`,
`vehicle_motion.meta.json`). JSON artifacts carry their provenance in a "provenance" block.
Add an artifact by adding a row to ARTIFACTS (and, for a CSV, its sidecar to SIDECARS).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from vidrecon.camera import Camera
from vidrecon.errors import VidreconError, unknown_message
from vidrecon.outputs import read_csv_rows, read_json, sha256_file, write_csv_atomic, write_json_atomic

# artifact name -> file name in the run folder
ARTIFACTS = {
    "calibration": "calibration.json",
    "tracks": "tracks.csv",
    "tracks_meta": "tracks.meta.json",
    "tracks_lost": "tracks_lost.csv",
    "tracks_derived": "tracks_derived.csv",
    "motion": "motion.json",
    "vehicle_motion": "vehicle_motion.csv",
    "vehicle_motion_meta": "vehicle_motion.meta.json",
    "speed": "speed.json",
    "run_mcap": "run.mcap",
    "overlay": "overlay.mp4",
    "motion_png": "motion.png",
    "sim": "sim.json",
    "sim_mcap": "sim.mcap",
    "sim_motion_synthetic": "vehicle_motion_synthetic.csv",
    # the comparison of the simulation with the video (issue 11) and the diagnosis (issue 12)
    "compare": "compare.json",
    "compare_mp4": "compare.mp4",
    "compare_png": "compare.png",
    "compare_mcap": "compare.mcap",
    "diagnosis": "diagnosis.json",
    "diagnosis_png": "diagnosis.png",
    "diagnosis_mcap": "diagnosis.mcap",
    # the run in one page (stage dossier, issue 24)
    "report_html": "report.html",
    "report_pdf": "report.pdf",
}

# CSV artifact -> its JSON sidecar artifact (provenance, column documentation, settings)
SIDECARS = {"tracks": "tracks_meta", "vehicle_motion": "vehicle_motion_meta"}

# tracks.csv columns, in order (u_std, v_std, n_runs from repeated tracking; target quadrant|circle|blob|texture;
# segment: index of the run of consecutive frames)
TRACK_COLUMNS = [
    "name",
    "frame",
    "t",
    "u",
    "v",
    "x",
    "y",
    "z",
    "quality",
    "u_std",
    "v_std",
    "n_runs",
    "target",
    "segment",
]
# tracks_lost.csv: one row per frame without a row in tracks.csv, with the reason (vidrecon.tracker.LOST_REASONS);
# documented in tracks.meta.json ("lost_frames")
LOST_COLUMNS = ["name", "frame", "t", "reason"]
# tracks_derived.csv: positions derived from a rigid body's other points where a point has no row (not measurements;
# vidrecon.tracker._rigid_fill); documented in tracks.meta.json ("derived_positions")
DERIVED_COLUMNS = ["name", "frame", "t", "u", "v", "x", "y", "z", "u_std", "v_std", "lost_reason", "from_points",
                   "model", "n_refs"]
VEHICLE_MOTION_COLUMNS = ["t_s", "x_m", "z_m", "pitch_rad"]


class RunDir:
    """The output folder of one run. Attributes named after ARTIFACTS give the paths."""

    def __init__(self, out):
        self.root = Path(out)
        for name, fname in ARTIFACTS.items():
            setattr(self, name, self.root / fname)

    def __repr__(self):
        return f"RunDir({str(self.root)!r})"

    def __fspath__(self):
        return str(self.root)

    # ---------------------------------------------------------------- generic
    def path(self, artifact: str) -> Path:
        """Path of an artifact; an unknown name is an error naming the valid ones."""
        if artifact not in ARTIFACTS:
            raise VidreconError(unknown_message("artifact", artifact, ARTIFACTS))
        return self.root / ARTIFACTS[artifact]

    def exists(self, artifact: str) -> bool:
        return self.path(artifact).exists()

    def mkdir(self) -> RunDir:
        self.root.mkdir(parents=True, exist_ok=True)
        return self

    def read_doc(self, artifact: str) -> dict:
        """A JSON artifact (error naming the file and the stage to run when missing)."""
        p = self.path(artifact)
        return read_json(p, p.name)

    def write_doc(self, artifact: str, doc: dict) -> Path:
        return write_json_atomic(self.path(artifact), doc)

    def provenance(self, artifact: str) -> dict | None:
        """The provenance block recorded with an artifact (JSON: its "provenance"; CSV: its sidecar's)."""
        p = self.path(SIDECARS.get(artifact, artifact))
        if not p.exists() or p.suffix != ".json":
            return None
        try:
            return read_json(p).get("provenance")
        except (VidreconError, AttributeError):
            return None

    def is_fresh(self, artifact: str, inputs: dict) -> bool:
        """True when `artifact` exists and its recorded sha256 of every input role in `inputs`
        ({"case": path, "calibration": path, ...}) equals the file's sha256 now."""
        if not self.path(artifact).exists():
            return False
        prov = self.provenance(artifact)
        if not prov:
            return False
        rec = prov.get("inputs", {})
        for role, p in inputs.items():
            try:
                if rec[role]["sha256"] != sha256_file(p):
                    return False
            except (KeyError, TypeError, FileNotFoundError):
                return False
        return True

    # ---------------------------------------------------------------- calibration
    def read_calibration(self) -> dict:
        return self.read_doc("calibration")

    def write_calibration(self, doc: dict) -> Path:
        return self.write_doc("calibration", doc)

    def camera(self):
        """The calibrated camera (vidrecon.camera.Camera) of calibration.json."""
        return Camera.from_dict(self.read_calibration()["camera"])

    # ---------------------------------------------------------------- tracks
    def write_tracks(self, rows, meta: dict, header=None) -> Path:
        """tracks.csv (plain CSV, columns TRACK_COLUMNS) and its sidecar tracks.meta.json."""
        write_json_atomic(self.tracks_meta, meta)
        return write_csv_atomic(self.tracks, header or TRACK_COLUMNS, rows)

    def read_tracks_rows(self) -> list[dict]:
        return _read_csv(self.tracks)

    def read_tracks(self) -> dict:
        """tracks.csv -> {name: dict of numpy arrays frame, t, u, v, x, y, z, quality[, u_std, v_std, n_runs]}
        (the `target` column is read by read_track_targets)."""
        rows = self.read_tracks_rows()
        out = {}
        for r in rows:
            out.setdefault(r["name"], []).append(r)
        res = {}
        for n, rs in out.items():
            d = {k: np.array([float(r[k]) for r in rs]) for k in rs[0] if k not in ("name", "target")}
            d["frame"] = d["frame"].astype(int)
            for k in ("n_runs", "segment"):
                if k in d:
                    d[k] = d[k].astype(int)
            res[n] = d
        return res

    def write_tracks_lost(self, rows) -> Path:
        """tracks_lost.csv (plain CSV, columns LOST_COLUMNS; documented in tracks.meta.json)."""
        return write_csv_atomic(self.tracks_lost, LOST_COLUMNS, rows)

    def write_tracks_derived(self, rows) -> Path:
        """tracks_derived.csv (plain CSV, columns DERIVED_COLUMNS; documented in tracks.meta.json)."""
        return write_csv_atomic(self.tracks_derived, DERIVED_COLUMNS, rows)

    def read_tracks_derived(self) -> dict:
        """tracks_derived.csv -> {name: {frame: row dict}} ({} when the run has none: older runs)."""
        if not self.tracks_derived.exists():
            return {}
        out = {}
        for r in _read_csv(self.tracks_derived):
            out.setdefault(r["name"], {})[int(r["frame"])] = r
        return out

    def read_tracks_lost(self) -> dict:
        """tracks_lost.csv -> {name: {frame: reason}} ({} when the run has none: older runs)."""
        if not self.tracks_lost.exists():
            return {}
        out = {}
        for r in _read_csv(self.tracks_lost):
            out.setdefault(r["name"], {})[int(r["frame"])] = r["reason"]
        return out

    def read_track_targets(self) -> dict:
        """{name: target kind (quadrant|circle|blob|texture)} from tracks.csv's `target` column ({} without it)."""
        if not self.tracks.exists():
            return {}
        out = {}
        for r in self.read_tracks_rows():
            if r.get("target"):
                out.setdefault(r["name"], r["target"])
        return out

    def read_tracks_meta(self) -> dict:
        return self.read_doc("tracks_meta")

    # ---------------------------------------------------------------- motion
    def read_motion(self) -> dict:
        return self.read_doc("motion")

    def write_motion(self, doc: dict) -> Path:
        return self.write_doc("motion", doc)

    def write_vehicle_motion(self, rows, meta: dict) -> Path:
        """vehicle_motion.csv (t_s, x_m, z_m, pitch_rad; plain CSV) and vehicle_motion.meta.json."""
        write_json_atomic(self.vehicle_motion_meta, meta)
        return write_csv_atomic(self.vehicle_motion, VEHICLE_MOTION_COLUMNS, rows)

    def read_vehicle_motion(self) -> dict:
        """vehicle_motion.csv -> {column: numpy array}."""
        rows = _read_csv(self.vehicle_motion)
        return {k: np.array([float(r[k]) for r in rows]) for k in VEHICLE_MOTION_COLUMNS}

    # ---------------------------------------------------------------- speed, simulation
    def read_speed(self) -> dict:
        return self.read_doc("speed")

    def write_speed(self, doc: dict) -> Path:
        return self.write_doc("speed", doc)

    def read_sim(self) -> dict:
        return self.read_doc("sim")

    def write_sim(self, doc: dict) -> Path:
        return self.write_doc("sim", doc)


def _read_csv(path) -> list[dict]:
    """Rows of a CSV as dicts (leading '#' comment lines of files from older versions are skipped)."""
    return read_csv_rows(path, Path(path).name)
