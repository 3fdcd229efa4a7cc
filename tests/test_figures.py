"""The figures read well: overlay labels sized by the frame height, lost points drawn only where
the tool has a reason to put them (else listed), diagnosis.png one axes per unit."""
import json

import numpy as np
import pytest

from tests.conftest import ROOT
from vidrecon import draw


def _text_rows(height: int, txt: str = "HUB") -> int:
    """Pixel height of txt (capitals) drawn as a label on a black frame `height` px high."""
    im = np.zeros((height, int(height * 16 / 9), 3), np.uint8)
    lab = draw.Labels(im, draw.Style.for_frame(height))
    lab.label(txt, (im.shape[1] // 2, height // 2), draw.WHITE_BGR)
    rows = np.flatnonzero((im.min(axis=2) > 128).any(axis=1))
    return int(rows[-1] - rows[0] + 1)


def test_label_height_scales_with_frame_height():
    h = {H: _text_rows(H) for H in (360, 720, 1080, 2160)}
    assert h[360] >= 12  # the floor: legible on a small frame
    for H in (720, 1080, 2160):
        assert 0.016 <= h[H] / H <= 0.022, (H, h[H])
    assert 1.8 <= h[2160] / h[1080] <= 2.2 and h[1080] > h[720]


def test_labels_at_one_point_do_not_overlap():
    im = np.zeros((720, 1280, 3), np.uint8)
    lab = draw.Labels(im, draw.Style.for_frame(720))
    lab.mark("tracked", (640, 360), draw.GREEN_BGR)
    rects = [lab.label(f"point_{k}: occluded", (640, 360), draw.RED_BGR) for k in range(6)]
    for i, a in enumerate(rects):
        assert not draw._overlaps(a, rects[:i] + rects[i + 1:]), a
        assert not draw._overlaps(a, [lab.taken[0]])  # nor the marker


@pytest.fixture(scope="module")
def cctv_overlay(cctv_run):
    """The CCTV run's inputs for overlay_frames: case, video, camera, tracks, lost frames."""
    from vidrecon.case import load_case
    from vidrecon.rundir import RunDir
    from vidrecon.video import open_video

    case = load_case(ROOT / "samples/cctv/case.json")
    rd = RunDir(cctv_run)
    return case, open_video(case.video, case.fps), rd.camera(), rd.read_tracks(), rd.read_tracks_lost()


def _frames(case, video, cam, tracks, lost, want):
    from vidrecon.colour import display_frames
    from vidrecon.report import overlay_frames

    import cv2

    src = {i: (im.copy() if im.ndim == 3 else cv2.cvtColor(im, cv2.COLOR_GRAY2BGR))
           for i, im in display_frames(video) if i in want}
    out = {i: im for i, im in overlay_frames(case, video, cam, tracks, None, lost) if i in want}
    return src, out


def _red(im):
    b, g, r = (im[..., k].astype(int) for k in range(3))
    return (r > 200) & (g < 120) & (b < 120)


def test_lost_point_without_a_basis_is_listed_not_drawn(cctv_overlay):
    """The CCTV hub is lost before it enters (frames before its first row): no position is drawn
    where it was first seen (the old overlay put a red cross there, on the empty road); it is
    listed by name and reason."""
    from vidrecon.report import lost_positions

    case, video, cam, tracks, lost = cctv_overlay
    d = tracks["hub_front"]
    first = int(d["frame"][0])
    assert first > 0 and all(f in lost["hub_front"] for f in range(first))
    gone = lost_positions(case, tracks, lost, video.size, 5)
    assert gone[0] == [("hub_front", None, None, lost["hub_front"][0], None)]
    src, out = _frames(case, video, cam, tracks, lost, {0})
    u, v = int(round(d["u"][0])), int(round(d["v"][0]))  # where the old overlay drew it
    win = (slice(max(0, v - 25), v + 25), slice(max(0, u - 25), u + 25))
    assert np.array_equal(out[0][win], src[0][win])  # nothing drawn around it
    assert _red(out[0]).sum() > 50  # ... but the listing (red text) is in the frame


def test_short_gap_is_drawn_as_predicted(cctv_overlay):
    """Two tracked frames removed (as if occluded): the overlay interpolates them from the rows
    either side, within 1 px of the tracked truth, and draws a red dashed marker there."""
    from vidrecon.report import lost_positions

    case, video, cam, tracks, lost = cctv_overlay
    d = tracks["hub_front"]
    k = np.flatnonzero(np.isin(d["frame"], [15, 16]))
    assert len(k) == 2
    keep = np.ones(len(d["frame"]), bool)
    keep[k] = False
    cut = {"hub_front": {c: (a[keep] if isinstance(a, np.ndarray) and len(a) == len(keep) else a)
                         for c, a in d.items()}}
    gap = {"hub_front": {**lost.get("hub_front", {}), 15: "occluded", 16: "occluded"}}
    gone = lost_positions(case, cut, gap, video.size, 5)
    for f, j in zip((15, 16), k):
        (n, u, v, why, basis), = gone[f]
        assert basis == "interpolated" and why == "occluded"
        assert np.hypot(u - d["u"][j], v - d["v"][j]) < 1.0
    src, out = _frames(case, video, cam, cut, gap, {15})
    u, v = int(round(gone[15][0][1])), int(round(gone[15][0][2]))
    win = (slice(v - 20, v + 20), slice(u - 20, u + 20))
    assert _red(out[15][win]).sum() > 10 and _red(src[15][win]).sum() == 0


def test_diagnosis_png_one_axes_per_unit_plain_names(staged_run):
    """diagnosis.png: an axes per unit (px, mm) and one for the speed (m/s), plain names, and a
    residual below the floor written as "< floor", not drawn as a bar at the floor."""
    import matplotlib.pyplot as plt

    from vidrecon.diagnose import PLOT_FLOOR, plot_figure, plot_rows

    doc = json.loads((staged_run / "diagnosis.json").read_text())
    doc["residual_after"]["image"]["static_points_rms_px"] = 1e-13
    rows = plot_rows(doc)
    assert set(rows) == {"px", "mm"}
    fig = plot_figure(doc)
    try:
        axes = fig.axes
        assert len(axes) == len(rows) + 1
        for ax, unit in zip(axes, list(rows) + ["m/s"]):
            labels = ax.get_xlabel() + " " + ax.get_ylabel()
            assert f"({unit}" in labels and not any(f"({u}" in labels for u in {"px", "mm", "m/s"} - {unit})
        names = [t.get_text() for ax in axes[:-1] for t in ax.get_yticklabels()]
        assert "vehicle X residual" in names and not any("_" in n for n in names)
        px = axes[0]
        bars = [p.get_width() for p in px.patches]
        assert len(bars) == 2 * len(rows["px"]) - 1 and min(bars) >= PLOT_FLOOR  # no bar for 1e-13
        assert any(t.get_text().startswith(f"< {PLOT_FLOOR:g} px") for t in px.texts)
        assert any("before" in t.get_text() for t in fig.legends[0].get_texts())
    finally:
        plt.close(fig)


def test_scale_bar_matches_the_tracked_motion(cctv_overlay, cctv_run):
    """The scale bar's px per metre (a horizontal image line at the hub on its plane) equals the
    hub's own image speed over its world speed (it rolls along X, level in the image), within 3 %,
    and its round length spans 8-25 % of the frame width."""
    from vidrecon.report import scale_at

    case, video, cam, tracks, _ = cctv_overlay
    d = tracks["hub_front"]
    px_per_m, note = scale_at(case, cam, tracks)
    slope = np.polyfit(d["x"], d["u"], 1)[0]  # px per m along X
    assert abs(px_per_m / slope - 1) < 0.03 and "hub_front" in note
    L = draw.nice_length_m(px_per_m, video.size[0])
    assert 0.08 <= L * px_per_m / video.size[0] <= 0.25


@pytest.mark.parametrize("colour", [False, True])
def test_overlay_frames_drawn_into_one_buffer_are_the_same_pixels(cctv_overlay, monkeypatch, colour):
    """overlay_frames(reuse=True) (what overlay.mp4 is encoded from) draws every frame into one
    array: the same pixels as a fresh array per frame, for a grey and a colour source."""
    import cv2

    from vidrecon import report

    case, video, cam, tracks, lost = cctv_overlay
    if colour:  # the same frames as a colour source (BGR from display_frames)
        real = report.display_frames
        monkeypatch.setattr(report, "display_frames", lambda *a: ((i, cv2.cvtColor(g, cv2.COLOR_GRAY2BGR))
                                                                  if g.ndim == 2 else (i, g) for i, g in real(*a)))
    fresh = [(i, im) for i, im in report.overlay_frames(case, video, cam, tracks, None, lost, frames=(0, 11))]
    ids, reused = set(), []
    for i, im in report.overlay_frames(case, video, cam, tracks, None, lost, frames=(0, 11), reuse=True):
        ids.add(id(im))
        reused.append((i, im.copy()))
    assert len(fresh) == len(reused) == 12 and len({id(im) for _, im in fresh}) == 12 and len(ids) == 1
    for (i, a), (j, b) in zip(fresh, reused):
        assert i == j and np.array_equal(a, b), i
    assert any(not np.array_equal(fresh[0][1], im) for _, im in fresh[1:])  # the frames differ
