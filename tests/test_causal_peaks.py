"""The fast picker (`peaks.method: causal`): online equals offline, boundaries and decision bins alike; a
fixed lag; flush drains once; `settled` is never undercut; hand-made cases with real numbers."""

import pickle

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from livelaban.errors import ConfigError, InvariantError
from livelaban.segment.peaks import CausalPicker, causal_peaks

SEEDED = settings(max_examples=150, derandomize=True, deadline=None)

int_hists = st.lists(st.integers(0, 40), min_size=0, max_size=300).map(lambda v: np.asarray(v, float))
float_hists = st.lists(st.floats(0.0, 50.0, allow_nan=False, allow_infinity=False), max_size=300).map(
    lambda v: np.asarray(v, float))
walk_hists = st.lists(st.integers(-6, 6), min_size=1, max_size=300).map(
    lambda d: np.abs(np.cumsum(np.asarray(d, float))))
any_hist = st.one_of(int_hists, float_hists, walk_hists)
shapes = st.fixed_dictionaries({
    "window": st.sampled_from([1, 4, 30, 100]), "min_peak": st.sampled_from([0.0, 2.0, 8.0]),
    "pre": st.sampled_from([0, 3, 8]), "fall": st.sampled_from([1, 2, 5]), "min_gap": st.sampled_from([0, 10, 30]),
    "locate": st.sampled_from(["max", "centroid"]), "drop": st.sampled_from([0.0, 2.0]),
    "shift": st.sampled_from([0, -3, 4]),
})


def _online(picker, hist, first=0):
    out = []
    for i, v in enumerate(hist):
        out += [(f, h, i) for f, h in picker.process(first + i, float(v))]
    return out + [(f, h, len(hist)) for f, h in picker.flush()]


@SEEDED
@given(hist=any_hist, kw=shapes)
def test_online_equals_offline_boundaries_and_decision_bins(hist, kw):
    picker = CausalPicker(**kw)
    offline = causal_peaks(hist, **kw)
    online = _online(picker, hist)
    assert [(f - 0, h, at) for f, h, at in online] == offline
    # the lag is fixed: every boundary decided `fall` bins after its peak bin (or by the end of the stream)
    for f, h, at in offline:
        if at < len(hist):
            p = at - kw["fall"]
            assert hist[p] == h and h - hist[at] >= kw["drop"]
            assert abs(f - kw["shift"] - p) <= (kw["fall"] if kw["locate"] == "centroid" else 0)
    # flush drained and kept the state; reset then replay (at another first frame) is identical
    assert picker.flush() == [] and (picker.settled == len(hist) or len(hist) == 0)
    picker.reset()
    assert [(f - 500, h, at) for f, h, at in _online(picker, hist, first=500)] == offline
    assert picker.peaks_in(hist, first_frame=7) == [(f + 7, h) for f, h, _ in offline]


@SEEDED
@given(hist=any_hist, kw=shapes)
def test_settled_is_never_undercut(hist, kw):
    picker = CausalPicker(**kw)
    settled = []
    for i, v in enumerate(hist):
        for f, _ in picker.process(i, float(v)):
            assert all(f >= s for s in settled)
        settled.append(picker.settled)
    for f, _ in picker.flush():
        assert all(f >= s for s in settled)
    assert settled == sorted(settled)


def test_hand_made_peaks_and_what_stops_them():
    # rest at 1, a bump to 9 at bin 20, a smaller bump 12 bins later, a wide one at 60, then rest
    hist = np.ones(90)
    hist[17:24] = [2, 5, 8, 9, 7, 4, 2]
    hist[30:35] = [2, 4, 5, 3, 2]
    hist[55:66] = [2, 3, 4, 5, 6, 6, 6, 5, 4, 3, 2]
    got = causal_peaks(hist, window=30, min_peak=4.0, pre=5, fall=2, min_gap=0)
    assert got == [(20, 9.0, 22), (32, 5.0, 34), (61, 6.0, 63)]  # a plateau's boundary: its last bin
    # min_gap 15: the bump at 32 comes 12 bins after 20 and is dropped (the first stays)
    assert [f for f, _, _ in causal_peaks(hist, window=30, min_peak=4.0, pre=5, fall=2, min_gap=15)] == [20, 61]
    # a higher threshold: the bump at 32 (5, its past 30 bins' mean 68 / 30) no longer rises 3 above it;
    # the plateau at 61 (6, mean 62 / 30) still does
    assert [f for f, _, _ in causal_peaks(hist, window=30, min_peak=6.0, pre=5, fall=2, min_gap=0)] == [20, 61]
    # drop 3: the plateau at 61 falls only 2 in its 2 bins of fall (6 to 4); shift 3 reports 3 frames later
    got = causal_peaks(hist, window=30, min_peak=4.0, pre=5, fall=2, min_gap=0, drop=3.0, shift=3)
    assert got == [(23, 9.0, 22), (35, 5.0, 34)]
    # centroid of bins 18 .. 22 weighted by their rise over the threshold: 20 (symmetric enough)
    assert causal_peaks(hist, window=30, min_peak=4.0, fall=2, min_gap=0, locate="centroid")[0][:2] == (20, 9.0)


def test_stream_contract():
    picker = CausalPicker(window=10, fall=2)
    assert picker.lag == 2 and picker.flush() == []
    picker.reset()
    picker.process(3, 1.0)
    with pytest.raises(InvariantError, match=r"bin 5: expected bin 4"):
        picker.process(5, 1.0)
    for f, v in zip(range(4, 40), np.tile([0.0, 3.0, 9.0, 2.0], 9)):
        picker.process(f, v)
    clone = pickle.loads(pickle.dumps(picker))
    rest = [0.0, 8.0, 1.0, 0.0]
    assert [p for i, v in enumerate(rest, 40) for p in picker.process(i, v)] == \
           [p for i, v in enumerate(rest, 40) for p in clone.process(i, v)]
    picker.flush()
    with pytest.raises(InvariantError, match="flushed"):
        picker.process(44, 0.0)
    with pytest.raises(ConfigError, match=r"fall must be an int >= 1, got 0"):
        CausalPicker(fall=0)
    with pytest.raises(ConfigError, match=r"locate must be one of \('max', 'centroid'\), got 'mid'"):
        CausalPicker(locate="mid")


def _bounds_of(hist, spread):
    """Valid, shrinking bounds: bin q, when bins < d are final, lies within ± (q − d + 1) × spread[q] of
    its value (a bin further from finality has more votes to come), clipped at 0 from below."""
    def bounds(d):
        q = np.arange(d, min(d + 12, hist.size))
        width = (q - d + 1) * spread[q]
        return np.maximum(0.0, hist[q] - width).tolist(), (hist[q] + width).tolist()
    return bounds


def _online_ahead(picker, hist, bounds):
    out = []
    for i, v in enumerate(hist):
        out += [(f, h, i) for f, h in picker.process(i, float(v))]
        if i + 1 < hist.size:
            low, high = bounds(i + 1)
            out += [(f, h, i) for f, h in picker.look_ahead(i + 1, low, high)]
    return out + [(f, h, len(hist)) for f, h in picker.flush()]


@SEEDED
@given(hist=any_hist, kw=shapes, spread=st.sampled_from([0.0, 0.5, 2.0, 50.0]))
def test_looking_ahead_decides_the_same_boundaries_sooner(hist, kw, spread):
    """With bounds on the open bins (`look_ahead`), online equals the offline reference given the same
    bounds, boundaries and decision bins; the boundaries are those without bounds, each decided no later
    (0 to `fall` bins after its peak); exact bounds (spread 0) decide every one at its own bin but for the
    centroid, which waits for the bins after the peak."""
    spreads = np.full(max(1, hist.size), spread)
    bounds = _bounds_of(hist, spreads)
    online = _online_ahead(CausalPicker(**kw), hist, bounds)
    offline = causal_peaks(hist, **kw, bounds=bounds)
    assert online == offline
    plain = causal_peaks(hist, **kw)
    assert [(f, h) for f, h, _ in offline] == [(f, h) for f, h, _ in plain]
    for (f, _, at), (_, _, at_plain) in zip(offline, plain):
        assert at <= at_plain
        if spread == 0.0 and kw["locate"] == "max" and at_plain < len(hist):
            assert at == f - kw["shift"]  # decided at its own bin: nothing after it can rise to it


def test_looking_ahead_by_hand_and_a_broken_bound():
    hist = np.array([0.0, 0, 9, 5, 4, 1, 0, 0])
    kw = {"window": 4, "min_peak": 2.0, "pre": 2, "fall": 3, "min_gap": 0}
    picker = CausalPicker(**kw)
    for i in range(3):  # bins 0 .. 2 final
        assert picker.process(i, hist[i]) == []
    assert picker.look_ahead(3, [5.0, 4.0, 1.0], [9.0, 5.0, 2.0]) == []  # bin 3 may still reach 9
    assert picker.look_ahead(3, [5.0, 4.0, 1.0], [8.5, 5.0, 2.0]) == [(2, 9.0)]  # it cannot: decided at bin 2
    assert causal_peaks(hist, **kw) == [(2, 9.0, 5)]  # without bounds: 3 bins later
    with pytest.raises(InvariantError, match="outside the bounds"):
        picker.process(3, 8.75)  # the bin ended above what the bounds allowed: a broken contract
    with pytest.raises(InvariantError, match="next bin to come is 0"):
        CausalPicker(**kw).look_ahead(3, [0.0], [1.0])
