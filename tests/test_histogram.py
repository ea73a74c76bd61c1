import tracemalloc

import numpy as np
import pytest

from livelaban.errors import ConfigError, LivelabanError
from livelaban.segment.histogram import BoundaryHistogram, VoteError, histogram_offline

MIN_LEN, MAX_LEN, SHIFT = 20, 100, 5


def _scorer_votes(n_frames, seed, soft):
    """Votes as the incremental scorer makes them: at frame t, segments [s, t - 5] vote at s and at t - 5."""
    rng = np.random.default_rng(seed)
    per_frame = []
    for t in range(n_frames):
        e = t - SHIFT
        votes = []
        if e >= MIN_LEN:
            starts = np.arange(max(0, e - MAX_LEN), e - MIN_LEN + 1)
            chosen = starts[rng.random(starts.size) < 0.3]
            for s in chosen:
                w = float(rng.random()) if soft else 1.0
                votes += [(int(s), w), (e, w)]
        per_frame.append(votes)
    return per_frame


def _stream(hist, per_frame):
    finals = []
    for t, votes in enumerate(per_frame):
        for f, w in votes:
            hist.add(f, w)
        first, vals = hist.advance(t)
        assert first == sum(len(v) for v in finals)
        finals.append(vals)
    return np.concatenate(finals)


@pytest.mark.parametrize("soft", [False, True])
def test_frame_by_frame_equals_offline(soft):
    n = 3000
    per_frame = _scorer_votes(n, seed=1234567890, soft=soft)
    hist = BoundaryHistogram(capacity=512, final_lag=105)
    online = _stream(hist, per_frame)
    assert online.size == n - 105  # bins 0 .. n - 106 are final after advance(n - 1)
    votes = [v for vs in per_frame for v in vs]
    offline = histogram_offline(votes, n)
    assert np.array_equal(online, offline[: n - 105])
    assert offline.max() > 20  # a real histogram, not zeros
    # the order votes arrive in does not matter: the same bins from a shuffled vote list
    rng = np.random.default_rng(7)
    shuffled = [votes[i] for i in rng.permutation(len(votes))]
    assert np.array_equal(histogram_offline(shuffled, n), offline)
    # the partial bins still held equal the offline ones too (all votes are in), and flush makes them final
    assert np.array_equal(hist.values(n - 105, n), offline[n - 105 :])
    first, rest = hist.flush()
    assert first == n - 105 and np.array_equal(rest, offline[n - 105 :]) and hist.n_final == n
    with pytest.raises(VoteError, match=rf"vote for bin {n - 1}: bin is already final"):
        hist.add(n - 1)
    assert hist.flush()[1].size == 0
    # reset, then a replay gives the same bins
    hist.reset()
    assert np.array_equal(_stream(hist, per_frame), online)


def test_add_many_equals_add():
    rng = np.random.default_rng(3)
    frames = rng.integers(0, 300, 2000)
    weights = rng.random(2000)
    a, b = BoundaryHistogram(), BoundaryHistogram()
    for f, w in zip(frames, weights):
        a.add(int(f), float(w))
    b.add_many(frames, weights)
    assert np.array_equal(a.values(0, 400), b.values(0, 400))
    assert np.array_equal(a.values(0, 300), histogram_offline(zip(frames, weights), 300))


def test_memory_is_constant_over_100000_frames():
    hist = BoundaryHistogram(capacity=512, final_lag=105)
    bins = hist._bins
    nbytes = bins.nbytes
    total = 0.0
    for t in range(100_000):
        if t == 80_000:  # trace the last 20,000 frames' allocations (tracing all of them is slow)
            tracemalloc.start()
            base, _ = tracemalloc.get_traced_memory()
        if t >= 25:
            hist.add(t - 25)
            hist.add(t - 5, 0.5)
        first, vals = hist.advance(t)
        total += vals.sum()
    current, _ = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert hist._bins is bins and hist._bins.nbytes == nbytes == 512 * 8
    assert current - base < 20_000  # no growth with the session length (a few stray small objects at most)
    assert hist.n_final == 100_000 - 105
    # every bin 0 .. 99_869 carries its final votes: one full vote from t - 25, half a vote from t - 5
    assert total == pytest.approx((100_000 - 105 - 0) * 1.5 - 0.5 * 20, abs=1e-6)


def test_finality_exactly_at_f_plus_final_lag():
    hist = BoundaryHistogram(capacity=256, final_lag=105)
    f = 40
    hist.add(f, 2.0)
    first, vals = hist.advance(f + 104)
    assert first == 0 and vals.size == f  # bins 0 .. 39 final, 40 not yet
    hist.add(f, 1.0)  # still open at f + 104: the last segment [40, 140] is rated at frame 145
    assert hist.value(f) == 3.0
    first, vals = hist.advance(f + 105)
    assert first == f and vals.tolist() == [3.0]
    with pytest.raises(VoteError, match=r"vote for bin 40: bin is already final"):
        hist.add(f)
    with pytest.raises(ValueError):  # VoteError is a ValueError and a LivelabanError
        hist.add(f - 10)
    assert issubclass(VoteError, LivelabanError)
    # advancing by the same frame again makes nothing new final
    first, vals = hist.advance(f + 105)
    assert first == f + 1 and vals.size == 0


def test_dropped_and_out_of_window_votes_and_reads():
    hist = BoundaryHistogram(capacity=200, final_lag=105)
    hist.add(3)
    hist.advance(1000)  # bins 0 .. 895 final
    hist.add(1000)  # the ring moves on; bin 3's slot is reused
    with pytest.raises(VoteError, match=r"vote for bin 3: bin is dropped"):
        hist.add(3)
    with pytest.raises(VoteError, match=r"bin 700 was dropped"):
        hist.value(700)
    assert hist.value(895) == 0.0 and hist.value(1000) == 1.0  # final and partial bins both readable
    with pytest.raises(VoteError, match=r"vote for bin 1096: beyond the window"):
        hist.add(1096)
    hist.add(1095)
    with pytest.raises(VoteError, match=r"vote for bin -1"):
        hist.add(-1)
    with pytest.raises(VoteError, match=r"weight must be finite and >= 0, got nan"):
        hist.add(990, float("nan"))
    with pytest.raises(VoteError, match=r"got -1.0"):
        hist.add(990, -1.0)
    with pytest.raises(VoteError, match=r"advance\(10\) after advance\(1000\)"):
        hist.advance(10)
    with pytest.raises(VoteError, match=r"vote for bin 5"):
        hist.add_many([990, 5])
    assert hist.value(990) == 0.0  # a rejected batch adds nothing


def test_offline_checks_and_bad_params():
    assert histogram_offline([], 4).tolist() == [0, 0, 0, 0]
    assert histogram_offline([(1, 0.25), (1, 0.5), (3, 1)], 4).tolist() == [0, 0.75, 0, 1]
    with pytest.raises(VoteError, match=r"vote for bin 4: outside 0 .. 3"):
        histogram_offline([(4, 1.0)], 4)
    with pytest.raises(ConfigError, match=r"capacity must be an int >= 106, got 100"):
        BoundaryHistogram(capacity=100)
    with pytest.raises(ConfigError, match=r"final_lag must be an int >= 0, got -1"):
        BoundaryHistogram(final_lag=-1)


def test_docstring_examples():
    import doctest

    import livelaban.segment.histogram

    assert doctest.testmod(livelaban.segment.histogram).failed == 0


def test_pickle_mid_stream():
    import pickle

    a = BoundaryHistogram(capacity=128, final_lag=10)
    for t in range(50):
        a.add(t, 0.25)
        a.advance(t)
    b = pickle.loads(pickle.dumps(a))
    for h in (a, b):
        h.add(45, 1.0)
    assert a.advance(60)[1].tolist() == b.advance(60)[1].tolist() == [0.25] * 5 + [1.25] + [0.25] * 4 + [0.0]


def test_segment_votes_weigh_the_start():
    from livelaban.segment.histogram import segment_votes

    votes = segment_votes([3, 5, 9], [30, 40, 50], [1.0, 0.0, 0.5], start_weight=0.25)
    assert votes == [(3, 0.25), (9, 0.125), (30, 1.0), (50, 0.5)]  # a zero-weight segment casts nothing
    hist = histogram_offline(votes, 60)
    assert hist[3] == 0.25 and hist[9] == 0.125 and hist[30] == 1.0 and hist.sum() == 1.875
    assert segment_votes([3], [30], [1.0]) == [(3, 1.0), (30, 1.0)]  # the paper: 1 at each end
    with pytest.raises(VoteError, match=r"same length, got 2, 1, 1"):
        segment_votes([1, 2], [30], [1.0])
