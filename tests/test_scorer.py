from collections import Counter

import numpy as np
import onnxruntime as ort
import pytest

from livelaban.errors import InvariantError
from livelaban.segment.scorer import IncrementalScorer, classify, score_offline
from livelaban.train.export import build_ensemble, shift_grid, tiny_factors


class _Graph:
    """A tiny random ONNX ensemble (the default layout, "hidden") run by onnxruntime directly, over anonymous
    feature columns; counts the rows it prepares and the segments it rates."""

    per_variant = True

    def __init__(self, n_features: int, n_variants: int, seed: int = 3) -> None:
        r = int(round((np.sqrt(n_variants) - 1) / 2))
        data = build_ensemble(
            tiny_factors(n_features, n_variants=n_variants, seed=seed),
            feature_names=[f"x{i}" for i in range(n_features)],
            feature_index=np.arange(n_features),
            shifts=shift_grid(r),
            seed=seed,
        )
        self.sess = ort.InferenceSession(data, providers=["CPUExecutionProvider"])
        self.shifts = shift_grid(r)
        self.calls = 0
        self.n_features, self.n_hidden = n_features, self.sess.get_outputs()[0].shape[2]
        self.n_prepared_rows = 0

    def prepare(self, rows, out=None):
        self.n_prepared_rows += len(rows)
        empty = np.zeros((0, len(self.shifts), self.n_hidden), np.float32)
        a = self.sess.run(["A"], {"X": np.ascontiguousarray(rows, np.float32), "AG": empty})[0]
        if out is not None:
            out[...] = a
        return a

    def rate_prepared(self, ag):
        self.calls += len(ag)
        empty = np.zeros((0, self.n_features), np.float32)
        return self.sess.run(["S"], {"AG": np.ascontiguousarray(ag, np.float32), "X": empty})[0]

    def rate(self, x):
        b, n, f = x.shape
        a = self.prepare(x.reshape(-1, f)).reshape(b, n, n, -1)
        return self.rate_prepared(a[:, np.arange(n), np.arange(n)])


def _stream(n_ends: int, scorer, n_features: int, *, seed: int, nan_ends=()) -> np.ndarray:
    """Random feature rows as a feature stream gives them: NaN where a segment starts before frame 0 or
    contains one of the occluded frames `nan_ends`."""
    rng = np.random.default_rng(seed)
    rows = rng.normal(0, 1, (n_ends, scorer.n_lengths, n_features)).astype(np.float32)
    end = np.arange(n_ends)[:, None]
    start = end - (scorer.feature_min_len + np.arange(scorer.n_lengths))[None, :]
    bad = start < 0
    for e in nan_ends:
        bad |= (start <= e) & (e <= end)
    rows[bad] = np.nan
    return rows


def _run_online(scorer, rows):
    out = []
    for e in range(len(rows)):
        out.append(scorer.score(e, rows[e]))
    return out


@pytest.mark.parametrize("n_variants,min_len,max_len", [(9, 20, 100), (121, 20, 40)])
def test_online_equals_exhaustive_offline(n_variants, min_len, max_len):
    model = _Graph(6, n_variants)
    sc = IncrementalScorer(model=model, min_len=min_len, max_len=max_len, vote="hard", confidence=0.4)
    rows = _stream(220, sc, 6, seed=1, nan_ends=(150,))
    scored = _run_online(sc, rows)
    online_votes = Counter(v for s in scored for v in s.votes)
    online = {(int(s), f.end): r for f in scored for s, r in zip(f.starts, f.ratings)}
    votes, ratings = score_offline(rows, model, min_len=min_len, max_len=max_len, vote="hard", confidence=0.4)
    assert online_votes == Counter(votes)
    assert online.keys() == ratings.keys()
    for key, r in ratings.items():
        np.testing.assert_array_equal(online[key], r)
    assert sum(online_votes.values()) > 50  # the threshold lets a real share of segments vote
    # Nothing already rated is rated again: each (s, e) appears once, and the model saw each once.
    pairs = [(int(s), f.end) for f in scored for s in f.starts]
    assert len(pairs) == len(set(pairs)) == sc.n_rated


def test_every_valid_segment_rated_once_and_nan_segments_skipped():
    model = _Graph(4, 9)
    sc = IncrementalScorer(model=model, min_len=20, max_len=100)
    rows = _stream(400, sc, 4, seed=2, nan_ends=(250,))
    scored = _run_online(sc, rows)
    rated = {(int(s), f.end) for f in scored for s in f.starts}
    # Segments [s, e] fully inside the stream with all variants inside: s - 1 >= 0, e + 1 <= 399.
    expected = {(s, e) for e in range(1, 399) for s in range(max(1, e - 100), e - 19)}
    # ... except those whose variants touch the occluded frame 250.
    spoiled = {(s, e) for (s, e) in expected if s - 1 <= 250 <= e + 1}
    assert rated == expected - spoiled
    assert sc.n_skipped >= len(spoiled)
    assert model.calls == len(rated)
    # each row once, and none of an end whose rows are all NaN (nothing could read them: no model call)
    all_nan = int((~np.isfinite(rows).all(axis=2)).all(axis=1)[1:].sum())  # the first end allocates the cache
    assert all_nan > 0
    assert sc.prepares and sc.per_variant and model.n_prepared_rows == (400 - all_nan) * sc.n_lengths


def test_reset_then_replay_is_identical():
    model = _Graph(5, 9)
    sc = IncrementalScorer(model=model, min_len=20, max_len=60, vote="soft")
    rows = _stream(150, sc, 5, seed=4)
    first = [(f.end, f.votes, f.ratings.tolist()) for f in _run_online(sc, rows)]
    sc.reset()
    second = [(f.end, f.votes, f.ratings.tolist()) for f in _run_online(sc, rows)]
    assert first == second
    assert sc.n_rated == sum(len(v[2]) for v in second)


def test_soft_votes_weigh_by_least_confident_factor():
    r = np.array(
        [
            [[0.9, 0.05, 0.05], [0.1, 0.8, 0.1], [0.2, 0.2, 0.6], [0.0, 0.3, 0.7]],  # least winner 0.6
            [[0.4, 0.3, 0.3], [0.1, 0.8, 0.1], [0.2, 0.2, 0.6], [0.0, 0.3, 0.7]],  # least winner 0.4
        ],
        np.float32,
    )
    np.testing.assert_allclose(classify(r, vote="soft", confidence=0.5), [0.6, 0.4], rtol=1e-6)
    np.testing.assert_array_equal(classify(r, vote="hard", confidence=0.5), [1.0, 0.0])
    np.testing.assert_array_equal(classify(r, vote="hard", confidence=0.39), [1.0, 1.0])


def test_rejects_bad_parameters_and_gaps_in_ends():
    model = _Graph(3, 9)
    with pytest.raises(ValueError, match="vote"):
        IncrementalScorer(model=model, vote="maybe")
    with pytest.raises(ValueError, match="too short"):
        IncrementalScorer(model=model, min_len=2, max_len=10)
    sc = IncrementalScorer(model=model, min_len=20, max_len=30)
    rows = np.zeros((sc.n_lengths, 3), np.float32)
    sc.score(0, rows)
    with pytest.raises(InvariantError, match="consecutive: expected 1, got 2"):
        sc.score(2, rows)
    with pytest.raises(InvariantError, match=r"rows must be \[15, F\]"):
        sc.score(1, rows[:-1])
