from collections import Counter

import numpy as np
import onnxruntime as ort
import pytest

from livelaban.errors import InvariantError
from livelaban.segment.scorer import IncrementalScorer, classify, score_offline, score_together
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
    # each segment once, and a lone one beside a copy of itself (`scorer._rate`)
    assert model.calls == len(rated) + sum(len(f.starts) == 1 for f in scored)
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


def _each_and_together(model, n_limbs: int, n_ends: int, *, nan_ends_of, **kw):
    """ScoredFrames of `n_limbs` scorers of `model`, each on its own rows, scored one by one and together."""
    alone = [IncrementalScorer(model=model, **kw) for _ in range(n_limbs)]
    joint = [IncrementalScorer(model=model, **kw) for _ in range(n_limbs)]
    width = len(model.feature_names) if hasattr(model, "feature_names") else model.n_features
    rows = [_stream(n_ends, alone[0], width, seed=10 + i, nan_ends=nan_ends_of(i)) for i in range(n_limbs)]
    each = [[sc.score(e, r[e]) for e in range(n_ends)] for sc, r in zip(alone, rows)]
    both = [score_together(joint, e, [r[e] for r in rows]) for e in range(n_ends)]
    return each, [list(t) for t in zip(*both)], joint


def _same_frames(a, b) -> int:
    n = 0
    for fa, fb in zip(a, b):
        assert fa.end == fb.end and fa.n_skipped == fb.n_skipped
        np.testing.assert_array_equal(fa.starts, fb.starts)
        np.testing.assert_array_equal(fa.ratings, fb.ratings)
        np.testing.assert_array_equal(fa.weights, fb.weights)
        n += len(fa.starts)
    return n


def test_scored_together_equals_each_alone_with_fewer_model_calls():
    model = _Graph(6, 9)
    n_ends = 140

    def nan_ends_of(i):  # limb 1 occluded over frames 60..75 (whole ends without a valid row), limb 2 at 90
        return tuple(range(60, 76)) if i == 1 else (90,) if i == 2 else ()

    kw = dict(min_len=20, max_len=40, vote="hard", confidence=0.4)
    each, together, joint = _each_and_together(model, 3, n_ends, nan_ends_of=nan_ends_of, **kw)
    rated = [_same_frames(a, b) for a, b in zip(each, together)]
    assert min(rated) > 500 and rated[1] < rated[0]  # every limb rated many segments, the occluded one fewer
    assert [sc.n_rated for sc in joint] == rated

    calls = []
    model.prepare = lambda rows, out=None, f=model.prepare: calls.append(len(rows)) or f(rows, out)
    fresh = [IncrementalScorer(model=model, **kw) for _ in range(3)]
    rows = [_stream(60, fresh[0], 6, seed=i) for i in range(3)]
    for e in range(60):
        score_together(fresh, e, [r[e] for r in rows])
    # each scorer's first frame sizes its cache; then the ends with a valid row (from the first that has a
    # segment inside the stream) are prepared by one call a frame for the three limbs
    n = fresh[0].n_lengths
    assert calls == [n] * 3 + [3 * n] * (60 - fresh[0].feature_min_len)


def test_scored_together_with_the_shipped_distilled_model_is_bit_identical():
    from livelaban.effort.model import EffortModel

    model = EffortModel.load(None, mode="distilled")
    each, together, _ = _each_and_together(model, 2, 130, nan_ends_of=lambda i: (70,) if i else (),
                                           min_len=20, max_len=100, vote="hard", confidence=0.2)
    assert min(_same_frames(a, b) for a, b in zip(each, together)) > 1000


def test_scoring_together_wants_one_model():
    a, b = IncrementalScorer(model=_Graph(4, 9), min_len=20, max_len=30), IncrementalScorer(
        model=_Graph(4, 9), min_len=20, max_len=30)
    rows = np.zeros((a.n_lengths, 4), np.float32)
    with pytest.raises(InvariantError, match="share one model"):
        score_together([a, b], 0, [rows, rows])
