"""Picking state (which points to pick, picks so far, undo) and writing picks into the case file.

Pixels follow OpenCV: origin at the centre of the top-left pixel, u right, v down, in px.
"""
from __future__ import annotations

import json
import math
import threading
from dataclasses import dataclass
from pathlib import Path

import jsonschema

from vidrecon.case import SCHEMA, load_case
from vidrecon.errors import CaseError, VidreconError
from vidrecon.outputs import dumps_json, write_bytes_atomic

PX_DECIMALS = 6  # picks are stored to 1e-6 px (far below any click or nudge resolution)


@dataclass
class Pick:
    name: str
    px: tuple  # (u, v) px, OpenCV convention
    frame: int


def _points(raw: dict):
    """(kind, index, entry) for every named point, reference points first, in file order."""
    for i, r in enumerate(raw.get("reference_points", [])):
        yield "reference", i, r
    for i, t in enumerate(raw.get("track", [])):
        yield "track", i, t


class PickSession:
    """What is to be picked and what has been picked; thread-safe (one lock)."""

    def __init__(self, case_path, n_frames: int, size, repick_all: bool = False, only=None):
        self.case_path = Path(case_path).resolve()
        load_case(self.case_path)  # validate: clear errors before anything is served
        self.raw = json.loads(self.case_path.read_text())
        self.n_frames = int(n_frames)
        self.width, self.height = int(size[0]), int(size[1])
        names = [e["name"] for _, _, e in _points(self.raw)]
        if only:
            only = list(dict.fromkeys(only))
            unknown = [n for n in only if n not in names]
            if unknown:
                raise VidreconError(f"{self.case_path}: --only: no point named {', '.join(unknown)} "
                                    f"(points: {', '.join(names)})")
        self.points = []
        for kind, i, e in _points(self.raw):
            todo = (e["name"] in only) if only else (repick_all or "px" not in e)
            frame = int(e.get("frame", 0))
            if todo and frame >= self.n_frames:
                where = f"reference_points[{i}]" if kind == "reference" else f"track[{i}]"
                raise CaseError(self.case_path, f"{where}.frame",
                                f"frame {frame} is beyond the video's last frame {self.n_frames - 1}")
            p = {"name": e["name"], "kind": kind, "frame": frame, "px": e.get("px"), "todo": todo}
            if kind == "reference":
                p["world"] = e["world"]
            else:
                p["body"] = e["body"]
            self.points.append(p)
        self.todo = [p["name"] for p in self.points if p["todo"]]
        self.history: list[Pick] = []  # pick stack: undo pops the last
        self.status = "picking"  # picking | saved | aborted | nothing
        self.result = None
        self.lock = threading.Lock()

    # --- state -------------------------------------------------------------------------------
    def _picked(self):
        return {p.name: p for p in self.history}

    def next_name(self):
        picked = self._picked()
        return next((n for n in self.todo if n not in picked), None)

    def state(self) -> dict:
        with self.lock:
            picked = self._picked()
            pts = []
            for p in self.points:
                q = dict(p)
                pk = picked.get(p["name"])
                q["pick"] = None if pk is None else {"px": list(pk.px), "frame": pk.frame}
                pts.append(q)
            return {
                "case": self.case_path.name,
                "video": self.raw["video"],
                "width": self.width,
                "height": self.height,
                "n_frames": self.n_frames,
                "points": pts,
                "todo": list(self.todo),
                "next": self.next_name(),
                "history": [p.name for p in self.history],
                "status": self.status,
                "result": self.result,
            }

    # --- edits -------------------------------------------------------------------------------
    def _check_open(self):
        if self.status != "picking":
            raise VidreconError(f"picking is over ({self.status})")

    def pick(self, px, frame, name=None) -> Pick:
        """Place `name` (default: the next point to pick) at px=(u, v) in `frame`. Picking a point
        again replaces its pick and makes it the most recent (what undo and nudges act on)."""
        with self.lock:
            self._check_open()
            if name is None:
                name = self.next_name()
                if name is None:
                    raise VidreconError("every point is already placed (undo, or pick by name)")
            if name not in self.todo:
                raise VidreconError(f"'{name}' is not a point to pick (to pick: {', '.join(self.todo)})")
            try:
                u, v = (float(x) for x in px)
            except (TypeError, ValueError):
                raise VidreconError(f"px must be two numbers [u, v], not {px!r}") from None
            if not (math.isfinite(u) and math.isfinite(v)):
                raise VidreconError(f"px must be finite, not {px!r}")
            if not (-0.5 <= u <= self.width - 0.5 and -0.5 <= v <= self.height - 0.5):
                raise VidreconError(f"px ({u:.2f}, {v:.2f}) lies outside the {self.width}x{self.height} image")
            if isinstance(frame, bool) or not isinstance(frame, int) or not 0 <= frame < self.n_frames:
                raise VidreconError(f"frame must be an integer 0..{self.n_frames - 1}, not {frame!r}")
            self.history = [p for p in self.history if p.name != name]
            pk = Pick(name, (u, v), frame)
            self.history.append(pk)
            return pk

    def undo(self):
        """Remove the most recent pick; returns it (None when there is nothing to undo)."""
        with self.lock:
            self._check_open()
            return self.history.pop() if self.history else None

    def finish(self) -> dict:
        """Write the picks into the case file (atomically, backup .bak); end the session."""
        with self.lock:
            self._check_open()
            picks = list(self.history)
            if not picks:
                self.status = "nothing"
                self.result = {"status": "nothing", "saved": [], "missing": list(self.todo)}
                return self.result
            written = write_picks(self.case_path, picks)
            picked = {p.name for p in picks}
            self.status = "saved"
            self.result = {
                "status": "saved",
                "path": str(written["path"]),
                "backup": str(written["backup"]),
                "saved": [{"name": p.name, "px": [round(c, PX_DECIMALS) for c in p.px],
                           "frame": p.frame} for p in picks],
                "missing": [n for n in self.todo if n not in picked],
            }
            return self.result

    def abort(self) -> dict:
        with self.lock:
            self._check_open()
            self.status = "aborted"
            self.result = {"status": "aborted", "saved": [], "missing": list(self.todo)}
            return self.result


def _with_pick(entry: dict, kind: str, pick: Pick) -> dict:
    """A copy of `entry` with px and frame set. Existing keys keep their place; a new "frame"
    goes before an existing px (else after name/world), a new "px" right after "frame"."""
    px = [round(float(c), PX_DECIMALS) + 0.0 for c in pick.px]  # + 0.0: no "-0.0" in the file
    has_f, has_p = "frame" in entry, "px" in entry
    anchor = "world" if kind == "reference" and "world" in entry else "name"
    out = {}
    for k, v in entry.items():
        if k == "px":
            if not has_f:
                out["frame"] = pick.frame
            out["px"] = px
        elif k == "frame":
            out["frame"] = pick.frame
            if not has_p:
                out["px"] = px
        else:
            out[k] = v
            if k == anchor and not has_f and not has_p:
                out["frame"] = pick.frame
                out["px"] = px
    if "px" not in out:
        out["frame"] = pick.frame
        out["px"] = px
    return out


def write_picks(case_path, picks) -> dict:
    """Set px and frame of the named points in the case file as it is on disk now (other fields
    and key order untouched), validate, keep the previous bytes as <case>.bak, write atomically."""
    case_path = Path(case_path)
    old = case_path.read_bytes()
    try:
        raw = json.loads(old)
    except json.JSONDecodeError as e:
        raise VidreconError(
            f"{case_path}: became invalid JSON while picking (line {e.lineno}): nothing saved"
        ) from None
    by_name = {p.name: p for p in picks}
    seen = set()
    for key, kind in (("reference_points", "reference"), ("track", "track")):
        for i, e in enumerate(raw.get(key, [])):
            pk = by_name.get(e.get("name"))
            if pk is not None:
                raw[key][i] = _with_pick(e, kind, pk)
                seen.add(pk.name)
    lost = [n for n in by_name if n not in seen]
    if lost:
        raise VidreconError(f"{case_path}: point(s) {', '.join(lost)} no longer in the case file "
                            "(was it edited while picking?): nothing saved")
    errs = list(jsonschema.Draft202012Validator(SCHEMA).iter_errors(raw))
    if errs:
        raise VidreconError(f"{case_path}: picks would make the case invalid ({errs[0].message}): nothing saved")
    backup = case_path.with_name(case_path.name + ".bak")
    write_bytes_atomic(backup, old)
    write_bytes_atomic(case_path, dumps_json(raw).encode())
    return {"path": case_path, "backup": backup}
