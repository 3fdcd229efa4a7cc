"""The sample renderer must be truth: target centres land at the projection of their world
centre to well under 0.05 px, independent of supersampling."""
import numpy as np
import pytest

from samples.render import Layer, Quadrant, rect, render_layer_fine
from vidrecon.camera import Camera
from vidrecon.subpixel import saddle_refine, smooth


@pytest.mark.parametrize("k1", [0.0, -0.2])
def test_quadrant_centre_is_projection(k1):
    cam = Camera.look_at(1100, 1100, 639.5, 359.5, (2, -9, 1.5), (2, 0, 0.7), dist=[k1, 0, 0, 0, 0], width=1280,
                         height=720)
    errs = []
    for trial in range(6):
        rng = np.random.default_rng(trial)
        L = Layer("v", np.array([rng.uniform(-1, 4), -0.85, 0.0]), np.array([1.0, 0, 0]), np.array([0, 0, 1.0]),
                  [rect(-0.3, 0.3, 0.3, 0.9, 150), Quadrant(0.0, 0.6, 0.05, rng.uniform(0, 1.5))])
        img = np.full((720, 1280), 100.0)
        render_layer_fine(img, cam, L)
        true = cam.project(L.world([[0, 0.6]]))[0]
        q, _ = saddle_refine(smooth(img), true + rng.uniform(-1, 1, 2))
        errs.append(np.linalg.norm(q - true))
    assert np.mean(errs) < 0.02 and max(errs) < 0.04, errs


def test_supersampling_converged():
    cam = Camera.look_at(1100, 1100, 639.5, 359.5, (2, -9, 1.5), (2, 0, 0.7), width=1280, height=720)
    L = Layer("v", np.array([1.3, -0.85, 0.0]), np.array([1.0, 0, 0]), np.array([0, 0, 1.0]),
              [Quadrant(0.0, 0.6, 0.05, 0.4)])
    a, b = np.full((720, 1280), 100.0), np.full((720, 1280), 100.0)
    render_layer_fine(a, cam, L, fine=16)
    render_layer_fine(b, cam, L, fine=48)
    # edge pixels differ by a small fraction of the contrast (215 grey levels)
    assert np.abs(a - b).max() < 0.02 * 215


def test_generator_is_deterministic(tmp_path):
    from samples.generate import StagedSpec, render_staged

    for d in ("a", "b"):
        render_staged(StagedSpec(frames=3, seed=5), tmp_path / d, progress=False)
    for f in ("video.mp4", "case.json", "truth.json"):
        assert (tmp_path / "a" / f).read_bytes() == (tmp_path / "b" / f).read_bytes(), f


def test_rolling_render_equals_row_by_row_render():
    """render_rolling renders each part only in its rows (boxes from the read-out's first and last
    row times): the same image, bit for bit, as rendering every shape in every row at that row's time."""
    from samples.render import render_rolling

    cam = Camera.look_at(300, 300, 79.5, 59.5, (0, -6, 1.0), (0, 0, 0.8), width=160, height=120)

    def layer_at(t):  # moving at 40 m/s (a few px per read-out), with a coarse shape and a fine target
        return Layer("v", np.array([-0.5 + 40.0 * t, 0.0, 0.0]), np.array([1.0, 0, 0]), np.array([0, 0, 1.0]),
                     [rect(-0.3, 0.3, 0.3, 1.2, 150), Quadrant(0.0, 0.8, 0.08, 0.3)])

    s_per_row, t0 = 2e-4, 0.01
    fast, slow = np.full((120, 160), 90.0), np.full((120, 160), 90.0)
    render_rolling(fast, cam, layer_at, t0, s_per_row)
    for v in range(120):
        render_layer_fine(slow, cam, layer_at(t0 + v * s_per_row), rows=(v, v))
    assert np.abs(slow - 90.0).max() > 50  # the layer is in the image
    np.testing.assert_array_equal(fast, slow)


@pytest.mark.parametrize("k1", [0.0, -0.25])
def test_edge_sampling_equals_sampling_every_pixel(monkeypatch, k1):
    """Sub-sampling only the pixels near a projected shape edge gives the image that sub-sampling every
    pixel gives, also for a plane seen almost edge-on (shapes thinner than a pixel), small discs and
    quadrant targets, through a distorting lens."""
    import samples.render as R
    from samples.render import Disc, Polygon

    cam = Camera.look_at(900, 900, 159.5, 119.5, (0.3, -7, 1.6), (0.3, 0, 0.6), dist=[k1, 0, 0, 0, 0],
                         width=320, height=240)
    face = Layer("face", np.array([-1.0, 0.0, 0.0]), np.array([1.0, 0, 0]), np.array([0, 0, 1.0]),
                 [Polygon([(0, 0.1), (1.9, 0.2), (2.2, 1.0), (0.4, 1.3)], 160.0), Disc(0.8, 0.6, 0.02, 60.0),
                  Disc(1.5, 0.6, 0.25, 30.0), Quadrant(1.2, 0.9, 0.06, 0.3)])
    # a plane nearly along the line of sight: its rectangle images as a sliver under a pixel wide
    edge_on = Layer("edge_on", np.array([1.1, -0.3, 0.0]), np.array([0, 1.0, 0]), np.array([0, 0, 1.0]),
                    [rect(0.0, 0.1, 0.6, 1.1, 200.0)])
    out = {}
    for adaptive in (True, False):
        monkeypatch.setattr(R, "ADAPTIVE", adaptive)
        img = np.full((240, 320), 90.0)
        for L in (face, edge_on):
            render_layer_fine(img, cam, L)
        out[adaptive] = img
    d = np.abs(out[True] - out[False])
    assert np.abs(out[False] - 90.0).max() > 50
    assert d.max() < 1e-9, (d.max(), np.argwhere(d > 1e-9)[:5])
