"""Positions derived from a rigid body's other points (vidrecon.tracker._rigid_fill) on synthetic tracks with known
truth: a hidden point of a body that turns, scales and drives is put back within its stated uncertainty; a point
whose only partner belongs to another body (declared alike) gets none; nor does a frame lost outside the image."""
import numpy as np

from vidrecon.config import load_defaults
from vidrecon.tracker import Sample, Track, _rigid_fill

N = 80


def _body(offsets, t, rng, noise_px=0.05):
    """Image positions (N, k, 2) of points at `offsets` (k, 2) on a body that drives right, turns and grows."""
    ang = 0.004 * t
    scale = 1.0 + 0.004 * t
    c, s = np.cos(ang), np.sin(ang)
    R = np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2) * scale[:, None, None]  # (N, 2, 2)
    centre = np.column_stack([200 + 3.0 * t, 150 + 0.5 * t])
    uv = centre[:, None, :] + np.einsum("nij,kj->nki", R, np.asarray(offsets, float))
    return uv + rng.normal(0, noise_px, uv.shape)


def _tracks(uv, names, hidden, reason="occluded"):
    out = {}
    for j, n in enumerate(names):
        tr = Track([Sample(f, float(uv[f, j, 0]), float(uv[f, j, 1]), 1.0, 0.02, 0.02, 3)
                    for f in range(N) if not (n in hidden and f in hidden[n])])
        tr.lost = {f: reason for f in hidden.get(n, ())}
        out[n] = (tr, "quadrant")
    return out


def _conf():
    return load_defaults("track")


def test_hidden_point_put_back_from_its_body():
    rng = np.random.default_rng(1)
    t = np.arange(N, dtype=float)
    truth = _body([[0, 0], [40, 5], [10, -30]], t, rng, noise_px=0.0)
    uv = truth + rng.normal(0, 0.05, truth.shape)
    hidden = {"A": set(range(30, 45))}
    tracks = _tracks(uv, ["A", "B", "C"], hidden)
    pts = [{"name": n, "body": "vehicle"} for n in "ABC"]
    _rigid_fill(tracks, pts, _conf(), (480, 640))
    der = {x.frame: x for x in tracks["A"][0].derived}
    assert set(der) == hidden["A"] and not tracks["B"][0].derived and not tracks["C"][0].derived
    e = np.array([[der[k].u - truth[k, 0, 0], der[k].v - truth[k, 0, 1]] for k in sorted(der)])
    sd = np.array([[der[k].u_std, der[k].v_std] for k in sorted(der)])
    print(f"A derived in {len(der)} frames: max error {np.abs(e).max():.3f} px, stated sigma {sd.min():.3f}-"
          f"{sd.max():.3f} px; models {sorted({x.model for x in der.values()})}")
    assert {x.from_points for x in der.values()} == {("B", "C")} and {x.model for x in der.values()} == {"similarity"}
    assert (np.abs(e) <= 3 * sd).all() and np.abs(e).max() < 0.3 and sd.max() < 0.3
    assert {x.lost for x in der.values()} == {"occluded"}
    # off: nothing derived
    tracks = _tracks(uv, ["A", "B", "C"], hidden)
    _rigid_fill(tracks, pts, {**_conf(), "rigid_fill": False}, (480, 640))
    assert not tracks["A"][0].derived


def test_points_of_two_bodies_declared_alike_not_derived():
    """A's only partner B is on another vehicle (both declared vehicle) that drives the other way and brakes:
    the transfer between frames where both were found misses A by 20-50 px (its stated sigma), far over
    rigid_max_sigma_px, so A gets no derived position while hidden."""
    rng = np.random.default_rng(2)
    t = np.arange(N, dtype=float)
    a = _body([[0, 0]], t, rng)
    b = _body([[0, 0]], t, rng)[:, :, ::-1].copy()  # other motion: axes swapped, and u drives left and brakes
    b[:, 0, 0] = 500 - 4.0 * t + 0.03 * t ** 2
    uv = np.concatenate([a, b], axis=1)
    hidden = {"A": set(range(30, 45))}
    tracks = _tracks(uv, ["A", "B"], hidden)
    _rigid_fill(tracks, [{"name": "A", "body": "vehicle"}, {"name": "B", "body": "vehicle"}], _conf(), (480, 640))
    assert not tracks["A"][0].derived


def test_no_position_derived_outside_the_image_or_for_another_body():
    rng = np.random.default_rng(3)
    t = np.arange(N, dtype=float)
    uv = _body([[0, 0], [40, 5]], t, rng)
    tracks = _tracks(uv, ["A", "B"], {"A": set(range(30, 45))}, reason="outside_image")
    _rigid_fill(tracks, [{"name": "A", "body": "vehicle"}, {"name": "B", "body": "vehicle"}], _conf(), (480, 640))
    assert not tracks["A"][0].derived
    tracks = _tracks(uv, ["A", "B"], {"A": set(range(30, 45))})
    _rigid_fill(tracks, [{"name": "A", "body": "vehicle"}, {"name": "B", "body": "free"}], _conf(), (480, 640))
    assert not tracks["A"][0].derived  # B is not on A's body
    _rigid_fill(tracks, [{"name": "A", "body": "vehicle"}, {"name": "B", "body": "vehicle"}], _conf(), (150, 260))
    assert not tracks["A"][0].derived  # A would be outside this (smaller) image: u 290-335 px
