"""Kinematic series: exact derivatives on polynomials, curvature and torsion of a helix, NaN windows,
and streaming == offline bit for bit on synthetic and real recordings."""

from pathlib import Path

import numpy as np
import pytest

from livelaban.effort import kinematics as kin
from livelaban.errors import BadFrame, LivelabanError

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
NAMES = kin.series_names()


def col(name):
    return NAMES.index(name)


def _stream(points):
    k = kin.Kinematics()
    out = {}
    for p in points:
        r = k.push(p)
        if r is not None:
            out[r[0]] = r[1]
    return k, out


def _helix(n, r=0.5, c=0.2, w=2.0):
    t = np.arange(n) / 30.0
    h = np.stack([r * np.cos(w * t), r * np.sin(w * t), c * w * t], axis=-1)
    pts = np.zeros((n, 5, 3))
    for i in range(5):
        pts[:, i] = h * (1 + 0.1 * i) + i
    return pts.astype(np.float32)


@pytest.fixture(scope="module")
def cmu_points():
    amc = DATA / "cmu86" / "86_01.amc"
    if not amc.is_file():
        pytest.skip(f"shared data absent: {amc}")
    from livelaban.drivers.formats import read_recording

    rec = read_recording(amc)
    names = list(rec.marker_names)
    idx = [names.index(b) for b in ("rradius", "rhumerus", "rclavicle", "thorax")]
    p = rec.positions[::4][:900, idx].astype(np.float64)  # 120 Hz -> 30 Hz
    p = np.concatenate([p, p[:, :3].mean(axis=1, keepdims=True)], axis=1)
    p -= p[:, 3:4]
    return (p / np.nanmean(np.linalg.norm(p[:, 1] - p[:, 2], axis=-1))).astype(np.float32)


def test_names_and_columns():
    assert len(NAMES) == kin.N_COLS == 99 and len(set(NAMES)) == len(NAMES)
    assert "sternum.distance_from_sternum" not in NAMES and "shoulder.distance_from_shoulder" not in NAMES
    assert NAMES[:4] == tuple(f"wrist.displacement.{c}" for c in ("norm", "x", "y", "z"))
    assert NAMES[-1] == "zero_crossing_boundary"


def test_cubic_derivatives_are_exact():
    n = 60
    t = np.arange(n) / 30.0
    x = 0.3 * t**3 - 0.5 * t**2 + 0.2 * t
    pts = np.zeros((n, 5, 3), np.float32)
    pts[:, 0, 0] = x
    rows = kin.series(pts)
    ok = ~np.isnan(rows[:, 0])
    assert ok.sum() == n - 13 and not ok[:7].any() and not ok[-6:].any()
    v = 0.9 * t**2 - 1.0 * t + 0.2
    a = 1.8 * t - 1.0
    xf = pts[:, 0, 0].astype(np.float64)  # the float32 positions the filter saw
    np.testing.assert_allclose(rows[ok, col("wrist.velocity.x")], v[ok], atol=2e-5)
    np.testing.assert_allclose(rows[ok, col("wrist.acceleration.x")], a[ok], atol=2e-3)
    np.testing.assert_allclose(rows[ok, col("wrist.velocity.norm")], np.abs(rows[ok, col("wrist.velocity.x")]))
    np.testing.assert_allclose(rows[ok, col("wrist.displacement.x")], (xf - np.roll(xf, 1))[ok], atol=1e-12)
    np.testing.assert_array_equal(rows[ok, col("wrist.position.x")], xf[ok])


def test_helix_curvature_and_torsion():
    r, c, w = 0.5, 0.2, 1.0
    rows = kin.series(_helix(120, r, c, w))
    ok = ~np.isnan(rows[:, 0])
    # A helix of radius r and pitch c: curvature r / (r^2 + c^2), torsion c / (r^2 + c^2); the curvature is
    # damped by (|v|^2 / (|v|^2 + V_EPS^2))^1.5, which is 0.987 at this speed.
    speed2 = w * w * (r * r + c * c)
    damp = (speed2 / (speed2 + kin.V_EPS**2)) ** 1.5
    np.testing.assert_allclose(rows[ok, col("wrist.curvature")], damp * r / (r * r + c * c), rtol=2e-3)
    va2 = w**6 * r * r * (r * r + c * c)  # |v x a|^2; torsion is damped by |v x a|^2 / (|v x a|^2 + C_EPS^2)
    tdamp = va2 / (va2 + kin.C_EPS**2)
    np.testing.assert_allclose(rows[ok, col("wrist.torsion")], tdamp * c / (r * r + c * c), rtol=1e-2)
    # Distances between the points of the scaled helices
    assert np.all(rows[ok, col("elbow.distance_from_sternum")] > 0)


def test_curvature_and_torsion_clamped_at_rest():
    pts = np.zeros((40, 5, 3), np.float32)
    pts += np.random.default_rng(0).normal(0, 1e-4, pts.shape).astype(np.float32)
    rows = kin.series(pts)
    ok = ~np.isnan(rows[:, 0])
    for name in ("curvature", "torsion"):
        v = rows[ok][:, [col(f"{p}.{name}") for p in ("wrist", "elbow", "sternum")]]
        assert np.all(np.abs(v) <= 100.0) and np.all(np.isfinite(v))
    assert rows[ok, col("wrist.curvature")].max() < 1.0  # damped by V_EPS, not 1/|v|^2 of the noise


def test_zero_crossings_mark_speed_extrema():
    n = 150
    t = np.arange(n) / 30.0
    pts = np.zeros((n, 5, 3), np.float32)
    pts[:, 0, 0] = np.sin(2 * np.pi * 0.5 * t) + 4.0 * t  # speed 4 + pi cos(pi t): extrema every second
    rows = kin.series(pts)
    ok = ~np.isnan(rows[:, 0])
    zc = rows[ok, col("wrist.zero_crossing")]
    frames = np.nonzero(ok)[0][zc > 0]
    np.testing.assert_allclose(frames, 30 * np.arange(1, 5), atol=1)
    # The boundary mask is the wrist's crossings dilated by +-2 frames.
    mask = rows[ok, col("zero_crossing_boundary")]
    assert mask.sum() == 5 * zc.sum()
    assert rows[ok, col("elbow.zero_crossing")].sum() == 0  # the elbow does not move


def test_nan_blanks_exactly_the_window():
    pts = _helix(80)
    pts[40, 2, 1] = np.nan
    rows = kin.series(pts)
    blank = np.isnan(rows).all(axis=1)
    assert np.array_equal(np.nonzero(blank)[0], np.r_[0:7, 34:48, 74:80])
    assert not np.isnan(rows[~blank]).any()


def test_stream_equals_offline_bitwise_synthetic():
    rng = np.random.default_rng(7)
    pts = np.cumsum(rng.normal(0, 0.02, (300, 5, 3)), axis=0).astype(np.float32)
    pts[100:103, 4] = np.nan
    pts[200, 0, 2] = np.nan
    k, out = _stream(pts)
    off = kin.series(pts)
    assert k.lag == 6 and sorted(out) == list(range(300 - 6))
    np.testing.assert_array_equal(np.array([out[t] for t in sorted(out)]), off[: 300 - 6])
    # reset, then the same frames again: the same rows
    k.reset()
    again = [k.push(p) for p in pts[:50]]
    assert again[5] is None and again[49][0] == 43
    np.testing.assert_array_equal(again[49][1], out[43])


def test_stream_equals_offline_on_cmu(cmu_points):
    _, out = _stream(cmu_points)
    off = kin.series(cmu_points)
    np.testing.assert_array_equal(np.array([out[t] for t in sorted(out)]), off[: len(out)])
    assert np.isfinite(off[7:-6]).all()


def test_bad_input():
    k = kin.Kinematics()
    with pytest.raises(BadFrame, match=r"\[5, 3\]"):
        k.push(np.zeros((4, 3), np.float32))
    with pytest.raises(BadFrame, match="infinite"):
        k.push(np.full((5, 3), np.inf, np.float32))
    with pytest.raises(BadFrame):
        kin.series(np.zeros((10, 4, 3)))
    with pytest.raises(LivelabanError, match="fps"):
        kin.Kinematics(fps=0.0)
    assert np.isnan(kin.series(np.zeros((5, 5, 3)))).all()
