"""Table 4 features: the definitions on hand-computable motions, and the fast paths (batch, stream)
equal to the brute-force reference on random segments of real recordings and seeded synthetic motion."""

import pickle
from pathlib import Path

import numpy as np
import pytest

from livelaban.effort import features as F
from livelaban.effort.features import batch
from livelaban.errors import BadFrame, LivelabanError

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
NAMES = F.feature_names()


def _normalise(p):
    """Sternum at the origin, scale = mean upper-arm length (enough normalisation for these tests)."""
    p = np.concatenate([p, p[:, :3].mean(axis=1, keepdims=True)], axis=1).astype(np.float64)
    p = p - p[:, 3:4]
    return (p / np.nanmean(np.linalg.norm(p[:, 1] - p[:, 2], axis=-1))).astype(np.float32)


@pytest.fixture(scope="module")
def cmu():
    amc = DATA / "cmu86" / "86_01.amc"
    if not amc.is_file():
        pytest.skip(f"shared data absent: {amc}")
    from livelaban.drivers.formats import read_recording

    rec = read_recording(amc)
    names = list(rec.marker_names)
    idx = [names.index(b) for b in ("rradius", "rhumerus", "rclavicle", "thorax")]
    return _normalise(rec.positions[::4][2400 // 4 : 2400 // 4 + 500, idx])  # 120 -> 30 Hz; punching


@pytest.fixture(scope="module")
def tennis():
    path = DATA / "c3d" / "ktk_kinematics_tennis_serve.c3d"
    if not path.is_file():
        pytest.skip(f"shared data absent: {path}")
    from livelaban.drivers.formats import read_recording

    rec = read_recording(path)
    names = [n.split(":")[-1] for n in rec.marker_names]
    m = {n: rec.positions[:, names.index(n)].astype(np.float64) for n in names}
    raw = np.stack([(m["RWRA"] + m["RWRB"]) / 2, m["RELB"], m["RSHO"], (m["CLAV"] + m["STRN"]) / 2], axis=1)
    t50 = np.arange(raw.shape[0]) / rec.rate_hz
    t30 = np.arange(0, t50[-1], 1 / 30.0)
    flat = raw.reshape(len(t50), -1)
    res = np.stack([np.interp(t30, t50, flat[:, j]) for j in range(flat.shape[1])], axis=1)
    return _normalise(res.reshape(len(t30), 4, 3))


@pytest.fixture(scope="module")
def synthetic():
    rng = np.random.default_rng(1234567890)
    n = 420
    t = np.arange(n) / 30.0
    freq = rng.uniform(0.2, 1.5, (1, 5, 3))
    phase = rng.uniform(0, 2 * np.pi, (1, 5, 3))
    p = np.sin(2 * np.pi * freq * t[:, None, None] + phase) + np.cumsum(rng.normal(0, 0.01, (n, 5, 3)), axis=0)
    p[:, 3] = 0.0  # the sternum at the origin, as normalised data has it
    p[300:304, 1] = np.nan  # an occlusion burst
    return p.astype(np.float32)


def _segments(n, rng, m=30):
    e = rng.integers(7 + 10, n - 6, m)
    lengths = rng.integers(10, 111, m)
    s = np.maximum(e - lengths, 7)
    return s, e


def _assert_close(fast, ref):
    """Equal to 1e-6 relative; values near zero (cancelling sums) to 1e-9 of the feature's scale."""
    assert np.array_equal(np.isnan(fast), np.isnan(ref))
    ok = ~np.isnan(ref).any(axis=1)
    assert ok.sum() >= min(5, len(ref))
    scale = np.abs(ref[ok]).max(axis=0)
    err = np.abs(fast[ok] - ref[ok]) - (1e-6 * np.abs(ref[ok]) + 1e-9 * scale)
    worst = np.unravel_index(np.argmax(err), err.shape)
    where = NAMES[worst[1]] if fast.shape[1] == len(NAMES) else worst
    assert err.max() <= 0, f"{where}: {fast[ok][worst]} vs {ref[ok][worst]}"


def test_names():
    assert len(NAMES) == F.N_FEATURES == 1711 and len(set(NAMES)) == len(NAMES)
    present = ("wrist.velocity.norm.front.max", "centroid.torsion.zc_boundary.mean", "elbow.distance_from_start.even.sum")
    for name in present:
        assert name in NAMES
    gone = ("wrist.velocity.norm.front.min", "wrist.distance_from_start.even.min", "sternum.distance_from_sternum.even.max")
    for name in gone:
        assert name not in NAMES
    assert NAMES[0] == "wrist.displacement.norm.front.mean"


def test_masks_on_constant_velocity():
    """A wrist moving at constant velocity c: every mask's mean is c, sums are c times the mask's weight."""
    n, c = 80, 0.6
    p = np.zeros((n, 5, 3), np.float32)
    p[:, 0, 0] = c * np.arange(n) / 30.0
    s, e = 20, 50
    f = dict(zip(NAMES, F.reference_features(p, s, e)))
    ln = e - s
    u = np.arange(ln + 1) / ln
    for mask, w in (("front", 1 - u), ("back", u), ("center", 1 - np.abs(2 * u - 1)), ("even", np.ones(ln + 1))):
        assert f[f"wrist.velocity.x.{mask}.mean"] == pytest.approx(c, rel=1e-5)
        assert f[f"wrist.velocity.x.{mask}.sum"] == pytest.approx(c * w.sum(), rel=1e-5)
        assert f[f"wrist.velocity.x.{mask}.max"] == pytest.approx(c * w.max(), rel=1e-5)
    assert f["wrist.velocity.x.front.min"] == 0.0 and f["wrist.velocity.x.even.min"] == pytest.approx(c, rel=1e-5)
    # distance from start grows linearly: its even sum is c/30 * (0 + 1 + ... + L), its back max c/30 * L
    d = c / 30.0
    assert f["wrist.distance_from_start.even.sum"] == pytest.approx(d * ln * (ln + 1) / 2, rel=1e-5)
    assert f["wrist.distance_from_start.back.max"] == pytest.approx(d * ln, rel=1e-5)
    assert f["wrist.distance_from_end.front.max"] == pytest.approx(d * ln, rel=1e-5)
    assert f["wrist.displacement.x.even.sum"] == pytest.approx(d * (ln + 1), rel=1e-4)
    # no zero crossings at constant speed: the zc_boundary mask is empty, its mean is defined as 0
    assert f["wrist.zero_crossing.even.sum"] == 0 and f["wrist.velocity.x.zc_boundary.mean"] == 0.0
    assert f["wrist.distance_from_sternum.even.min"] == pytest.approx(d * s, rel=1e-4)


@pytest.mark.parametrize("data", ["cmu", "tennis", "synthetic"])
def test_batch_equals_reference(data, request):
    p = request.getfixturevalue(data)
    rng = np.random.default_rng(5)
    s, e = _segments(p.shape[0], rng)
    if data == "synthetic":
        s[:3], e[:3] = 280, 320  # over the NaN burst
    ref = np.array([F.reference_features(p, a, b) for a, b in zip(s, e)])
    if data == "synthetic":
        assert np.isnan(ref[:3]).all()
    _assert_close(F.batch_features(p, s, e), ref)
    sel = rng.choice(F.N_FEATURES, 300, replace=False)
    _assert_close(F.batch_features(p, s, e, select=sel), ref[:, sel])


def _stream(p, select, min_len=10, max_len=110):
    fs = F.FeatureStream(select=select, min_len=min_len, max_len=max_len)
    out = {}
    for frame in p:
        r = fs.push(frame)
        if r is not None:
            out[r[0]] = r[1]
    return fs, out


@pytest.mark.parametrize("data", ["cmu", "tennis", "synthetic"])
def test_stream_equals_reference_and_batch(data, request):
    p = request.getfixturevalue(data)
    rng = np.random.default_rng(11)
    sel = None if data == "synthetic" else np.sort(rng.choice(F.N_FEATURES, 300, replace=False))
    fs, out = _stream(p[:300] if data != "synthetic" else p, sel)
    n = max(out) + 1
    assert fs.lag == 6 and n == min(len(p), 300 if data != "synthetic" else len(p)) - 6
    e = rng.integers(0, n, 40)
    lengths = rng.integers(10, 111, 40)
    if data == "synthetic":
        e[:2], lengths[:2] = 310, 20
    got = np.array([out[a][b - 10] for a, b in zip(e, lengths)], dtype=np.float64)
    early = e - lengths < 7
    assert np.isnan(got[early]).all()
    s, ee = e[~early] - lengths[~early], e[~early]
    ref = np.array([F.reference_features(p, a, b) for a, b in zip(s, ee)])
    if sel is not None:
        ref = ref[:, sel]
    _assert_close(got[~early], ref)
    # every segment of a few end frames equals batch
    ends = np.repeat(np.arange(150, n, 37), 101)
    starts = ends - np.tile(np.arange(10, 111), len(ends) // 101)
    batch = F.batch_features(p, starts, ends, select=sel)
    stream = np.concatenate([out[a] for a in np.arange(150, n, 37)]).astype(np.float64)
    _assert_close(stream, batch)


def test_stream_shape_reset_and_short_segments(synthetic):
    sel = np.array([0, 5, NAMES.index("elbow.distance_from_end.back.max"), NAMES.index("wrist.torsion.center.min")])
    fs, out = _stream(synthetic[:200], sel, min_len=20, max_len=100)
    assert out[150].shape == (81, 4) and out[150].dtype == np.float32
    assert np.isnan(out[50][50 - 6 :]).all() and not np.isnan(out[50][: 50 - 7 - 20 + 1]).any()
    fs.reset()
    again = {}
    for frame in synthetic[:200]:
        r = fs.push(frame)
        if r is not None:
            again[r[0]] = r[1]
    np.testing.assert_array_equal(again[150], out[150])
    ref = np.array([F.reference_features(synthetic, 150 - ln, 150)[sel] for ln in (20, 57, 100)])
    _assert_close(out[150][[0, 37, 80]].astype(np.float64), ref)


def test_stream_rebase_keeps_results(synthetic):
    """The running sums move their origin every REBASE frames; results do not change (here 11 moves)."""

    class Often(F.FeatureStream):
        REBASE = 37

    sel = np.arange(0, F.N_FEATURES, 7)
    plain, often = F.FeatureStream(select=sel), Often(select=sel)
    n_checked = 0
    for frame in synthetic:
        a, b = plain.push(frame), often.push(frame)
        if a is not None and a[0] > 120 and a[0] % 10 == 0:
            ok = ~np.isnan(a[1])
            np.testing.assert_array_equal(ok, ~np.isnan(b[1]))
            scale = np.where(ok, np.abs(a[1]), 0.0).max(axis=0)
            assert np.all(np.abs(a[1] - b[1])[ok] <= (1e-6 * np.abs(a[1]) + 1e-9 * scale)[ok])
            n_checked += 1
    assert n_checked >= 25


def test_one_stream_of_several_limbs_gives_each_limb_its_own_streams_bits(cmu, tennis, synthetic):
    """Limbs' features computed together (one stream, a selection per limb) are bit for bit those of a stream
    per limb, with a limb occluded for a second while the others go on, and another occluded from the start."""
    n = 400
    limbs = np.stack([cmu[:n], tennis[:n], synthetic[:n], cmu[100 : 100 + n]], axis=1).copy()
    limbs[150:180, 1] = np.nan  # one limb occluded for a second
    limbs[:40, 3, 0] = np.nan  # one whose wrist appears late
    rng = np.random.default_rng(8)
    selects = [rng.choice(F.N_FEATURES, k, replace=False) for k in (300, 300, 40, 1)]
    selects[1] = selects[0]  # two limbs of one kind read the same features
    one = F.FeatureStream(select=selects, min_len=20, max_len=100)
    own = [F.FeatureStream(select=sel, min_len=20, max_len=100) for sel in selects]
    n_rows = np.zeros(4, dtype=int)
    for frame in limbs:
        got, want = one.push(frame), [s.push(frame[i]) for i, s in enumerate(own)]
        if got is None:
            assert all(w is None for w in want)
            continue
        assert len(got[1]) == 4
        for i, (e, rows) in enumerate(want):
            assert got[0] == e and got[1][i].shape == rows.shape == (81, len(selects[i]))
            assert got[1][i].tobytes() == rows.tobytes()
            n_rows[i] += int(np.isfinite(rows).all(axis=1).sum())
    assert [list(s) for s in one.selects] == [list(s) for s in selects]
    assert n_rows[0] > 15_000 and n_rows[3] > 15_000
    assert n_rows[1] < n_rows[0] - 3_000  # the occluded limb stopped, and went on again
    with pytest.raises(BadFrame, match=r"\[4, 5, 3\]"):
        one.push(limbs[0, :3])
    assert F.FeatureStream(select=[3, 4]).push(limbs[0, 0]) is None  # a list of indices: one limb's selection


def test_stream_pickles_mid_stream(synthetic):
    fs = F.FeatureStream(select=np.arange(0, F.N_FEATURES, 3))
    for frame in synthetic[:150]:
        fs.push(frame)
    copy = pickle.loads(pickle.dumps(fs))
    for frame in synthetic[150:200]:
        a, b = fs.push(frame), copy.push(frame)
        assert a[0] == b[0]
        np.testing.assert_array_equal(a[1], b[1])


def test_batch_in_chunks_equals_one_pass(synthetic, monkeypatch):
    rng = np.random.default_rng(3)
    e = rng.integers(20, 400, 300)
    s = e - rng.integers(10, 111, 300).clip(max=e - 7)
    sel = np.arange(1, F.N_FEATURES, 4)
    whole = F.batch_features(synthetic, s, e, select=sel)
    monkeypatch.setattr(batch, "_BATCH_CHUNK", 64)
    np.testing.assert_array_equal(F.batch_features(synthetic, s, e, select=sel), whole)


def test_bad_input(synthetic):
    with pytest.raises(LivelabanError, match="segment"):
        F.reference_features(synthetic, 50, 50)
    with pytest.raises(LivelabanError, match="segment 1"):
        F.batch_features(synthetic, np.array([10, 30]), np.array([20, 500]))
    with pytest.raises(LivelabanError, match="select"):
        F.batch_features(synthetic, np.array([10]), np.array([20]), select=np.array([F.N_FEATURES]))
    with pytest.raises(LivelabanError, match="min_len"):
        F.FeatureStream(select=None, min_len=20, max_len=10)
    with pytest.raises(BadFrame):
        F.batch_features(synthetic[:, :4], np.array([10]), np.array([20]))
    with pytest.raises(BadFrame):
        F.FeatureStream(select=None).push(np.zeros((3, 3), np.float32))


@pytest.mark.parametrize(
    "names",
    [
        [],
        ["wrist.velocity.x.center.max"],
        ["elbow.acceleration.y.center.min", "wrist.torsion.back.min"],
        ["wrist.curvature.back.max", "centroid.velocity.z.front.min"],
        ["shoulder.velocity.x.even.min", "wrist.velocity.y.zc_boundary.max"],
        ["elbow.torsion.center.sum", "wrist.displacement.x.zc_boundary.mean"],
        ["elbow.distance_from_start.front.max"],
        ["wrist.distance_from_start.center.max", "centroid.distance_from_start.zc_boundary.mean"],
        ["shoulder.distance_from_end.back.max", "wrist.distance_from_end.center.max"],
        ["elbow.distance_from_end.front.sum", "wrist.distance_from_end.zc_boundary.mean"],
    ],
)
def test_stream_plans_by_selection(synthetic, names):
    """Each quantity is computed only where a selected feature needs it: selections that need one part alone
    (and other window lengths) still equal batch, NaN burst included."""
    sel = np.array([NAMES.index(n) for n in names], dtype=np.int64)
    fs, out = _stream(synthetic[:340], sel, min_len=5, max_len=60)
    assert fs.n_features == sel.size and out[200].shape == (56, sel.size)
    ends = np.repeat(np.array([120, 200, 307, 333]), 56)
    starts = ends - np.tile(np.arange(5, 61), 4)
    batch = F.batch_features(synthetic, starts, ends, select=sel)
    stream = np.concatenate([out[e] for e in (120, 200, 307, 333)]).astype(np.float64)
    if sel.size:
        _assert_close(stream, batch)
        assert np.isnan(out[307]).all()  # every segment ending at 307 holds a row of the NaN burst
