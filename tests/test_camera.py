"""Camera model: projection, distortion inversion, back-projection onto planes."""
import numpy as np
import pytest

from vidrecon.calibrate import focal_from_homography
from vidrecon.camera import Camera
from vidrecon.errors import VidreconError


@pytest.mark.parametrize("dist", [[0, 0, 0, 0, 0], [-0.25, 0.08, 0.001, -0.0005, 0.0]])
def test_backproject_inverts_project(dist):
    cam = Camera.look_at(1100, 1100, 639.5, 359.5, (2, -9, 1.5), (2, 0, 0.7), dist=dist, width=1280, height=720)
    rng = np.random.default_rng(1)
    W = np.column_stack([rng.uniform(-3, 7, 50), np.full(50, -0.85), rng.uniform(0, 2, 50)])
    px = cam.project(W)
    back = cam.backproject_to_plane(px, [0, 1, 0, -0.85])
    assert np.abs(back - W).max() < 1e-9


def test_look_at_axes():
    cam = Camera.look_at(1000, 1000, 640, 360, (0, -10, 0), (0, 0, 0))
    # +X world goes right in the image, +Z goes up
    p = cam.project([[0, 0, 0], [1, 0, 0], [0, 0, 1]])
    assert p[1, 0] > p[0, 0] and p[2, 1] < p[0, 1]
    assert np.allclose(cam.position, [0, -10, 0])


def test_plane_parallel_to_sight_is_an_error():
    cam = Camera.look_at(1000, 1000, 640, 360, (0, -10, 0), (0, 0, 0))
    with pytest.raises(VidreconError, match="parallel to the line of sight"):
        cam.backproject_to_plane([[640, 360]], [1, 0, 0, 0])


def test_focal_from_homography_exact():
    import cv2

    cam = Camera.look_at(987.0, 987.0, 639.5, 359.5, (3, -9, 6), (3, 2, 0))
    ab = np.array([[0, 0], [4, 0], [4, 5], [0, 5], [2, 1], [1, 3]], float)
    W = np.column_stack([ab, np.zeros(len(ab))])
    H, _ = cv2.findHomography(ab, cam.project(W), 0)
    assert abs(focal_from_homography(H, 639.5, 359.5) - 987.0) < 1e-3  # findHomography round-off


def test_rational_model_matches_opencv():
    """8-coefficient (rational) profiles are projected and inverted like OpenCV does."""
    dist = [0.3, -0.1, 0.001, -0.002, 0.01, 0.35, -0.05, 0.02]
    cam = Camera.look_at(900, 900, 639.5, 359.5, (0, -8, 3), (1, 0, 0.5), dist=dist, width=1280, height=720)
    W = np.array([[1.0, 0.0, 0.5], [-3.0, 1.0, 0.0], [4.0, -1.0, 1.5]])
    from vidrecon.camera import distort_normalized

    Xc = W @ cam.R.T + cam.tvec
    xn = Xc[:, :2] / Xc[:, 2:]
    mine = distort_normalized(xn, dist) * [cam.fx, cam.fy] + [cam.cx, cam.cy]
    assert np.abs(mine - cam.project(W)).max() < 1e-9
    assert np.abs(cam.backproject_to_plane(cam.project(W[:1]), [0, 1, 0, 0.0]) - W[:1]).max() < 1e-8


def test_backproject_to_planes_equals_one_call_per_set():
    """The batched back-projection (one undistortion for all sets) gives the same numbers, bit for bit."""
    cam = Camera.look_at(1000, 1000, 640, 360, [0, -10, 1.5], [0, 0, 1], dist=[-0.2, 0.05, 0.001, -0.002, 0.0])
    rng = np.random.default_rng(3)
    pxs = [rng.uniform([0, 400], [1280, 720], (n, 2)) for n in (5, 1, 17)]
    planes = [[0, 0, 1, 0.0], [0, 1, 0, 0.3], [0, 0, 1, 0.45]]
    got = cam.backproject_to_planes(pxs, planes)
    for g, px, pl in zip(got, pxs, planes):
        np.testing.assert_array_equal(g, cam.backproject_to_plane(px, pl))
    with pytest.raises(VidreconError, match="parallel"):
        cam.backproject_to_planes([pxs[0]], [[0, 0, 0, 0.0]])
