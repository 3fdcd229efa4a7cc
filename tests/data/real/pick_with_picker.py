"""Enter the hand picks of tests/data/real/clicks.json through vidrecon's own picker (vidrecon.picker),
driven headless by playwright (Debian's /usr/bin/chromium), and write <clip>/picks.json.

clicks.json holds the positions the picker (an AI agent) decided on from zoomed crops (see README.md):
per clip and point, pass "A" (every 5th frame) and pass "B" (a repeat of some frames from crops at
other offsets), a visibility label per annotated frame, and optionally further passes (e.g. "C", a reading by
another picker or method), each named in the point's "extra_passes" with its own "picked_by" and "method"; they
go to picks.json as extra_passes: {"C": {"picked_by", "method", "picks"}}. For each clip and pass, this script makes a
temporary case with one tracked point per (point, frame), named point.fFRAME, opens the picker page,
clicks each prompted point at the CSS position of the decided px (on a 1/64 CSS px grid, so the picker records the px to
~0.005 px), saves with Enter, and reads the picks back from the saved case file.

Run from the repository root: python tests/data/real/pick_with_picker.py [clip ...]
(no clip names: every clip of clicks.json)
"""
from __future__ import annotations

import hashlib
import json
import os
import queue
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]
HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(ROOT))

from vidrecon.picker import serve  # noqa: E402

CHROMIUM = "/usr/bin/chromium"
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking", "--no-first-run"]
SIDE_PX = 340


def _wait(page, expr, timeout=20.0):
    t0 = time.time()
    while time.time() - t0 < timeout:
        if page.evaluate(expr):
            return
        time.sleep(0.02)
    raise RuntimeError(f"timed out waiting for {expr}: {page.inner_text('#prompt')!r}")


def _case(folder: Path, clip: Path, fps: float, entries):
    (folder / clip.name).symlink_to(clip)
    case = {"video": clip.name, "fps": fps, "notes": "real-footage picks (tests/data/real)",
            "reference_points": [{"name": "ref", "world": [0.0, 0.0, 0.0], "px": [1, 1], "frame": 0, "refine": False}],
            "track": [{"name": n, "frame": int(f), "plane": [0, 0, 1, 0], "body": "free"} for n, f, _ in entries],
            "impact_frame": 0, "pedestrian": {"height_m": 1.75, "mass_kg": 75}}
    (folder / "case.json").write_text(json.dumps(case, indent=1) + "\n")
    return folder / "case.json"


def pick_pass(browser, clip: Path, fps: float, entries, size):
    """entries: [(name, frame, (u, v))]; returns {name: (frame, [u, v])} as the picker saved them."""
    with tempfile.TemporaryDirectory() as td:
        case = _case(Path(td), clip, fps, entries)
        q, box = queue.Queue(), {}

        def run():
            try:
                box["res"] = serve(case, open_browser=False, on_ready=q.put, out=open(os.devnull, "w"))
            finally:
                q.put(None)

        th = threading.Thread(target=run, daemon=True)
        th.start()
        srv = q.get(timeout=30)
        w, h = size
        page = browser.new_page(viewport={"width": SIDE_PX + 2 * w, "height": 2 * h + 120})
        try:
            page.goto(srv.url)
            _wait(page, "window.picker && window.picker.shownFrame !== undefined")
            want = {n: (f, uv) for n, f, uv in entries}
            for _ in entries:
                _wait(page, "window.picker.target !== null")
                name = page.evaluate("window.picker.target")
                f, (u, v) = want[name]
                _wait(page, f"window.picker.shownFrame === {int(f)}")
                vw = page.evaluate("window.picker.view")
                x = round((vw["x0"] + vw["s"] * (u + 0.5)) * 64) / 64
                y = round((vw["y0"] + vw["s"] * (v + 0.5)) * 64) / 64
                page.mouse.click(x, y)
                page.evaluate("window.picker.idle()")
            page.keyboard.press("Enter")
            _wait(page, "window.picker.finished !== null")
        finally:
            page.close()
            th.join(20)
        saved = json.loads(case.read_text())
    return {t["name"]: (t["frame"], t["px"]) for t in saved["track"]}


def main():
    from playwright.sync_api import sync_playwright

    import cv2

    clicks = json.loads((HERE / "clicks.json").read_text())
    only = sys.argv[1:]
    if set(only) - set(clicks):
        raise SystemExit(f"unknown clips {sorted(set(only) - set(clicks))}; clicks.json has {sorted(clicks)}")
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        for tag, c in clicks.items():
            if only and tag not in only:
                continue
            clip = ROOT / c["clip"]
            cap = cv2.VideoCapture(str(clip))
            size = (int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)))
            cap.release()
            out = {"clip": c["clip"], "clip_sha256": hashlib.sha256(clip.read_bytes()).hexdigest(),
                   "frames": c["frames"], "fps": c["fps"],
                   "picked_by": "an AI agent (vidrecon helper h27real, 2026-12-22)",
                   "method": ("positions decided by looking at 6-12x zoomed crops of the frames with a pixel grid "
                              "(crops centred on a rough guess; pass B from crops at other offsets), then entered "
                              "with the vidrecon picker driven by playwright (headless Chromium): "
                              "tests/data/real/pick_with_picker.py; see tests/data/real/README.md"),
                   "convention": "px: OpenCV (origin at the centre of the top-left pixel); frames from 0",
                   "points": {}}
            extra = sorted({x for d in c["points"].values() for x in d.get("extra_passes", {})})
            for pas in ("A", "B", *extra):
                entries = [(f"{pt}.f{f}", int(f), uv) for pt, d in c["points"].items()
                           for f, uv in d.get(pas, {}).items()]
                got = pick_pass(browser, clip, c["fps"], entries, size)
                for pt, d in c["points"].items():
                    if pas not in d:
                        continue
                    o = out["points"].setdefault(pt, {
                        "body": d["body"], "kind": d["kind"], "template_radius_px": d["radius"],
                        "description": d["description"], "visibility": d["visibility"],
                        **({"start_frame": d["start_frame"]} if "start_frame" in d else {}),
                        # points added later by another picker say who and how
                        **({k: d[k] for k in ("picked_by", "method") if k in d})})
                    saved = {str(f): [round(float(a), 3) for a in px]
                             for n, (f, px) in sorted(got.items(), key=lambda kv: kv[1][0])
                             if n.rsplit(".f", 1)[0] == pt}
                    if pas in ("A", "B"):
                        o["picks" if pas == "A" else "repeat_picks"] = saved
                    else:
                        o.setdefault("extra_passes", {})[pas] = {**d["extra_passes"][pas], "picks": saved}
                    miss = [f for f in d[pas] if f not in saved]
                    if miss:
                        raise RuntimeError(f"{tag}.{pt}: the picker saved no pick for frames {miss}")
            (HERE / tag).mkdir(exist_ok=True)
            (HERE / tag / "picks.json").write_text(json.dumps(out, indent=1) + "\n")
            n = sum(len(v["picks"]) + len(v["repeat_picks"])
                    + sum(len(x["picks"]) for x in v.get("extra_passes", {}).values()) for v in out["points"].values())
            print(f"{tag}: {n} picks")
        browser.close()


if __name__ == "__main__":
    main()
