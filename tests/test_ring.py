import pickle
import tracemalloc

import numpy as np
import pytest

from livelaban.capture.ring import RingBuffer
from livelaban.errors import BadFrame, ConfigError


def frame(i: int) -> np.ndarray:
    return np.full((5, 3), i, dtype=np.float32) + np.arange(15, dtype=np.float32).reshape(5, 3) / 100


def test_windows_match_a_plain_history_across_wraps():
    rng = np.random.default_rng(3)
    ring = RingBuffer(capacity=64)
    history = {}
    first = 1000
    for i in range(first, first + 500):
        ring.push(i, frame(i))
        history[i] = frame(i)
        lo = max(first, i - 63)
        assert (ring.oldest, ring.latest, len(ring)) == (lo, i, i - lo + 1)
        for _ in range(3):
            a = int(rng.integers(lo, i + 1))
            b = int(rng.integers(a, i + 2))
            w = ring.window(a, b)
            assert w.shape == (b - a, 5, 3) and w.dtype == np.float32
            assert w.flags.c_contiguous and not w.flags.writeable
            expect = np.array([history[k] for k in range(a, b)], dtype=np.float32).reshape(-1, 5, 3)
            np.testing.assert_array_equal(w, expect)
        np.testing.assert_array_equal(ring[lo], history[lo])
    full = ring.window(ring.oldest, ring.latest + 1)
    assert full.shape[0] == 64


def test_window_is_a_view_not_a_copy():
    ring = RingBuffer(capacity=8)
    for i in range(20):
        ring.push(i, frame(i))
    w = ring.window(13, 20)
    assert np.shares_memory(w, ring._data)
    with pytest.raises(ValueError):
        w[0, 0, 0] = 1.0  # read-only
    ring.push(20, frame(20))
    assert w[0, 0, 0] == 13.0  # frame 13 is still held
    ring.push(21, frame(21))  # evicts 13: the view sees the ring, so its first row is now frame 21
    assert w[0, 0, 0] == 21.0


def test_out_of_range_names_the_range_held():
    ring = RingBuffer(capacity=10)
    with pytest.raises(IndexError, match="empty"):
        ring.window(0, 1)
    with pytest.raises(IndexError, match="empty"):
        _ = ring.latest
    for i in range(5, 30):
        ring.push(i, frame(i))
    with pytest.raises(IndexError, match=r"frames 19\.\.24 requested; the ring buffer holds frames 20\.\.29"):
        ring.window(19, 25)
    with pytest.raises(IndexError, match=r"frames 25\.\.30 requested; .* holds frames 20\.\.29"):
        ring.window(25, 31)
    with pytest.raises(IndexError, match="holds frames 20..29"):
        ring[30]
    with pytest.raises(IndexError):
        ring.window(26, 25)
    assert ring.window(30, 30).shape == (0, 5, 3)


def test_skipped_indices_fill_nan_and_backwards_is_an_error():
    ring = RingBuffer(capacity=16)
    for i in range(10):
        ring.push(i, frame(i))
    ring.push(13, frame(13))  # 10, 11, 12 never came
    assert ring.n_filled == 3 and ring.latest == 13 and len(ring) == 14
    w = ring.window(9, 14)
    assert np.isnan(w[1:4]).all() and not np.isnan(w[[0, 4]]).any()
    with pytest.raises(BadFrame, match="frame 13 pushed after frame 13"):
        ring.push(13, frame(13))
    with pytest.raises(BadFrame, match="frame 5 pushed after frame 13"):
        ring.push(5, frame(5))
    ring.push(100, frame(100))  # a jump longer than the ring: everything held is NaN but the new frame
    assert ring.oldest == 85 and np.isnan(ring.window(85, 100)).all() and ring[100][0, 0] == 100
    ints = RingBuffer(capacity=4, shape=(2,), dtype=np.int64)
    ints.push(0, np.array([1, 2]))
    with pytest.raises(BadFrame, match="holds no NaN"):
        ints.push(2, np.array([1, 2]))


def test_reset_and_pickle():
    ring = RingBuffer(capacity=8)
    for i in range(12):
        ring.push(i, frame(i))
    clone = pickle.loads(pickle.dumps(ring))
    np.testing.assert_array_equal(clone.window(4, 12), ring.window(4, 12))
    ring.reset()
    assert len(ring) == 0 and ring.n_filled == 0
    ring.push(500, frame(500))  # any index may start a fresh ring
    assert ring.oldest == ring.latest == 500
    with pytest.raises(ConfigError, match="capacity must be an int >= 1, got 0"):
        RingBuffer(capacity=0)


def test_no_allocation_per_frame():
    ring = RingBuffer(capacity=256)
    value = frame(1)
    for i in range(300):  # warm up
        ring.push(i, value)
        ring.window(max(0, i - 100), i + 1)
    tracemalloc.start()
    before = tracemalloc.take_snapshot()
    for i in range(300, 20300):
        ring.push(i, value)
        w = ring.window(i - 110, i + 1)
    after = tracemalloc.take_snapshot()
    tracemalloc.stop()
    grown = sum(s.size_diff for s in after.compare_to(before, "filename"))
    assert grown < 4096, grown  # 20,000 pushes and windows keep nothing
    assert w.shape == (111, 5, 3)


def test_random_push_sequences_match_a_reference():
    from hypothesis import given, settings
    from hypothesis import strategies as st

    @settings(max_examples=100, deadline=None)
    @given(
        capacity=st.integers(1, 20),
        start=st.integers(-50, 50),
        steps=st.lists(st.sampled_from([1, 1, 1, 1, 2, 3, 7, 30]), min_size=1, max_size=80),
    )
    def check(capacity, start, steps):
        ring = RingBuffer(capacity=capacity, shape=(2,))
        ref = {}
        i = start - steps[0]
        for step in steps:
            i += step
            v = np.array([i, 2 * i], dtype=np.float32)
            ring.push(i, v)
            for j in range(i - step + 1, i) if ref else ():  # the first push may start anywhere
                ref[j] = np.array([np.nan, np.nan], dtype=np.float32)
            ref[i] = v
            lo = max(min(ref), i - capacity + 1)
            assert (ring.oldest, ring.latest) == (lo, i)
            expect = np.array([ref[j] for j in range(lo, i + 1)], dtype=np.float32).reshape(-1, 2)
            np.testing.assert_array_equal(ring.window(lo, i + 1), expect)

    check()


def test_fill_holds_capacity_frames_from_the_first_push():
    ring = RingBuffer(capacity=5, shape=(2,), dtype=np.float64, fill=-1.0)
    with pytest.raises(IndexError, match="empty"):
        ring.window(0, 1)
    ring.push(100, np.array([1.0, 2.0]))
    assert (ring.oldest, ring.latest, len(ring)) == (96, 100, 5)
    np.testing.assert_array_equal(ring.window(96, 101), [[-1, -1]] * 4 + [[1, 2]])
    with pytest.raises(IndexError, match=r"frames 95\.\.100 requested; the ring buffer holds frames 96\.\.100"):
        ring.window(95, 101)
    for i in range(101, 108):  # past a wrap the fill values are gone, the frames evict as usual
        ring.push(i, np.array([i, -i], dtype=np.float64))
    assert (ring.oldest, len(ring)) == (103, 5)
    np.testing.assert_array_equal(ring.window(103, 108)[:, 0], np.arange(103, 108))
    ring.reset()  # reset brings the fill values back
    ring.push(0, np.array([7.0, 8.0]))
    np.testing.assert_array_equal(ring.window(-4, 1), [[-1, -1]] * 4 + [[7, 8]])


def test_scalar_frames_and_bool_flags():
    flags = RingBuffer(capacity=6, shape=(), dtype=bool, fill=True)
    for i in range(4):
        flags.push(i, i == 2)
    w = flags.window(-2, 4)
    assert w.dtype == bool and w.shape == (6,) and w.flags.c_contiguous
    assert w.tolist() == [True, True, False, False, True, False]
    assert np.cumsum(w[::-1]).tolist() == [0, 1, 1, 1, 2, 3]  # the running count, newest first
    z = RingBuffer(capacity=3, shape=(), dtype=np.float64)  # no fill: only pushed frames are held
    z.push(0, 0.5)
    assert len(z) == 1 and z[0] == 0.5 and z.window(0, 1).tolist() == [0.5]
    with pytest.raises(IndexError, match="holds frames 0..0"):
        z.window(-1, 1)
    with pytest.raises(ConfigError, match=r"fill 'x' is not a value of dtype float64"):
        RingBuffer(capacity=3, shape=(), dtype=np.float64, fill="x")


def test_unpickled_ring_keeps_taking_pushes():
    ring = RingBuffer(capacity=4, shape=(1,), dtype=np.float64, fill=0.0)
    for i in range(6):
        ring.push(i, np.array([i]))
    clone = pickle.loads(pickle.dumps(ring))
    for r in (ring, clone):
        r.push(6, np.array([6.0]))
    w = clone.window(3, 7)
    np.testing.assert_array_equal(w[:, 0], [3, 4, 5, 6])  # the windows see pushes made after unpickling
    assert np.shares_memory(w, clone._data) and not w.flags.writeable
    assert clone.fill == 0.0 and len(clone) == 4
    np.testing.assert_array_equal(w, ring.window(3, 7))
