import numpy as np
import pytest

from livelaban.train import miscut
from livelaban.train.export import shift_grid
from livelaban.train.pipeline import segment_features
from livelaban.train.session import session_points, transitions


def test_stroke_levels_label_as_the_corpus_does():
    strokes = [{"efforts": [-0.8, 0.29, 0.31, -0.3]}, {"efforts": [0.0, 1.0, -1.0, 0.6]}]
    assert miscut.stroke_levels(strokes).tolist() == [[0, 1, 2, 0], [1, 2, 0, 2]]


def test_distance_to_the_nearest_transition():
    assert miscut.distance_to([0, 10, 14, 15, 40, 99], [10, 20, 30]).tolist() == [10, 0, 4, 5, 10, 69]


def test_targets_are_one_hot_or_all_zero():
    t = miscut.targets(np.array([0, 2, miscut.MISCUT, 1]))
    assert t.tolist() == [[1, 0, 0], [0, 0, 1], [0, 0, 0], [0, 1, 0]]


def test_candidate_auc_ranks_well_cut_against_mis_cut():
    t = [10, 50, 90]
    starts = np.array([10, 51, 30, 60, 11])  # well cut: (10, 50), (51, 90), (11, 52); mis-cut: (30, ..), (60, ..)
    ends = np.array([50, 90, 70, 85, 52])
    assert miscut.candidate_auc(np.array([0.9, 0.8, 0.1, 0.2, 0.7]), starts, ends, t) == 1.0
    assert miscut.candidate_auc(np.array([0.1, 0.2, 0.9, 0.8, 0.0]), starts, ends, t) == 0.0
    assert miscut.candidate_auc(np.full(5, 0.5), starts, ends, t) == 0.5
    assert np.isnan(miscut.candidate_auc(np.ones(2), starts[:2], ends[:2], t))  # no mis-cut candidate


@pytest.fixture(scope="module")
def session():
    points, strokes, meta = session_points(7, duration_s=20.0)
    return points, transitions(strokes), meta


def test_session_samples_are_whole_gestures_then_mis_cut_candidates(session):
    points, t, meta = session
    shifts = shift_grid(1)
    select = np.arange(0, 400, 7)
    x, y = miscut.session_samples(points, t, meta, shifts=shifts, select=select, rng=np.random.default_rng(3),
                                  boundary_error=0, n_miscut=15, gap=8)
    g_s, g_e, levels = miscut.gestures(t, meta, min_len=20, max_len=100)
    assert len(g_s) >= 3 and x.shape == (9, len(g_s) + 15, len(select))
    assert np.array_equal(y[: len(g_s)], levels) and (y[len(g_s):] == miscut.MISCUT).all()
    assert np.isfinite(x).all()
    for k, (ds, de) in enumerate(shifts):  # with no boundary error, net k's gestures are its shift exactly
        want = segment_features(points, g_s + ds, g_e + de, select)
        assert np.allclose(x[k, : len(g_s)], want, rtol=1e-9, atol=1e-12)
    # each mis-cut row of the (0, 0) net is the features of candidates with an end more than 8 frames from
    # every transition: find them among all candidates
    cand = np.array([(s, e) for s in range(10, len(points) - 10) for e in range(s + 20, s + 101) if e < len(points) - 8])
    feats = segment_features(points, cand[:, 0], cand[:, 1], select)
    for row in x[4, len(g_s):]:
        hits = cand[np.abs(feats - row).max(axis=1) < 1e-9]
        far = np.maximum(miscut.distance_to(hits[:, 0], t), miscut.distance_to(hits[:, 1], t))
        assert len(hits) and (far > 8).all()


def test_session_samples_are_seeded(session):
    points, t, meta = session
    kw = dict(shifts=shift_grid(1), select=np.arange(10), boundary_error=2, n_miscut=5, gap=8)
    a = miscut.session_samples(points, t, meta, rng=np.random.default_rng(1), **kw)
    b = miscut.session_samples(points, t, meta, rng=np.random.default_rng(1), **kw)
    c = miscut.session_samples(points, t, meta, rng=np.random.default_rng(2), **kw)
    assert np.array_equal(a[0], b[0]) and not np.array_equal(a[0], c[0])


def test_the_shipped_model_rates_mis_cut_candidates_less_confidently():
    """On a session it never saw, well-cut candidates (both ends within 3 frames of consecutive transitions)
    outrank mis-cut ones (an end more than 8 frames from every transition) in least-factor confidence (0.83
    here); the model trained on whole strokes alone scored 0.51 on these candidates, chance level."""
    from livelaban.effort.model import EffortModel

    model = EffortModel.load()
    points, strokes, meta = session_points(20_003, duration_s=30.0)
    t = transitions(strokes)
    starts, ends = miscut.check_candidates(t, meta, len(points), rng=np.random.default_rng(0), per_gesture=3,
                                           n_random=150, first=20)
    x = np.stack([segment_features(points, starts + ds, ends + de, model.feature_index) for ds, de in model.shifts],
                 axis=1).astype(np.float32)
    least = (model.rate(x) / model.n_variants).max(axis=2).min(axis=1)
    assert miscut.candidate_auc(least, starts, ends, t) > 0.75


def test_session_samples_refuse_a_session_with_nothing_to_draw(session):
    points, t, meta = session
    kw = dict(shifts=shift_grid(1), select=np.arange(5), rng=np.random.default_rng(0), boundary_error=0, n_miscut=3)
    with pytest.raises(ValueError, match="too short"):
        miscut.session_samples(points[:30], t, meta, gap=8, **kw)
    with pytest.raises(ValueError, match="no mis-cut candidate"):
        miscut.session_samples(points, t, meta, gap=10_000, **kw)
