"""A static point under a moving camera (issue 22, test-bed variant translating_camera): a body static in the
world drifts slowly in the image. The tracker follows it (tracked as an ordinary point, with a note) instead of
holding it at its pick; a point that does not drift is still verified at its pick."""
import cv2
import numpy as np
import pytest

from vidrecon.config import load_defaults
from vidrecon.tracker import track_points

N_FRAMES = 60
DRIFT_PX = 0.12  # px per frame along u: ~7 px over the clip, as the floor rings of translating_camera
PICK = np.array([80.0, 40.0])


def _frames(drift_px):
    """A foreshortened ring (a floor target seen at a grazing angle: 24 x 7 px, edge-like, long axis along u)
    on a grey floor, moved `drift_px` per frame along u (sub-pixel warp), sigma 1.5 noise, 8-bit."""
    H, W = 80, 160
    y, x = np.mgrid[0:H, 0:W].astype(np.float32)
    q = ((x - PICK[0]) / 12.0) ** 2 + ((y - PICK[1]) / 3.5) ** 2
    base = np.where(q < 1.0, 200.0, 70.0) - np.where(q < 0.45, 180.0, 0.0)
    base = cv2.GaussianBlur(base.astype(np.float32), (0, 0), 0.8)
    rng = np.random.default_rng(3)
    out, truth = [], []
    for k in range(N_FRAMES):
        M = np.float32([[1, 0, drift_px * k], [0, 1, 0]])
        img = cv2.warpAffine(base, M, (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        out.append(np.clip(img + rng.normal(0, 1.5, img.shape), 0, 255).astype(np.uint8))
        truth.append(PICK + [drift_px * k, 0.0])
    return out, np.array(truth)


def _track(frames):
    conf = load_defaults("track")
    conf["progress"] = False
    (s, kind), = track_points(frames, [{"name": "ring", "frame": 0, "px": PICK.tolist(), "body": "static",
                                         "target": "texture", "radius": 9}], conf).values()
    return s, kind


@pytest.mark.parametrize("drift_px", [DRIFT_PX, -DRIFT_PX])
def test_slowly_drifting_static_point_is_followed(drift_px):
    frames, truth = _frames(drift_px)
    s, kind = _track(frames)
    err = np.array([np.hypot(x.u - truth[x.frame][0], x.v - truth[x.frame][1]) for x in s])
    print(f"drift {drift_px:+.2f} px/frame ({kind}): rows {len(s)}/{N_FRAMES}, error max {err.max():.2f} px, "
          f"last frame {s[-1].frame} at u {s[-1].u:.2f} (truth {truth[s[-1].frame][0]:.2f}); notes {s.notes}")
    assert kind == "texture"
    assert len(s) >= 0.95 * N_FRAMES  # followed, not lost once it leaves the pick
    assert err.max() < 0.5  # not held at the pick: 7 px away by the end
    assert any("moves in the image" in n for n in s.notes)


def test_still_static_point_is_verified_at_its_pick():
    frames, truth = _frames(0.0)
    s, _ = _track(frames)
    assert len(s) >= 0.95 * N_FRAMES
    assert max(np.hypot(x.u - PICK[0], x.v - PICK[1]) for x in s) < 0.5
    assert not any("moves in the image" in n for n in s.notes)
