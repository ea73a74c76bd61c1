import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from livelaban.errors import BadFrame, ConfigError, InvariantError
from livelaban.segment.histogram import histogram_offline
from livelaban.segment.peaks import (
    ExtremaPicker,
    ThresholdPicker,
    dynamic_threshold,
    extrema_peaks,
    make_picker,
    spaced_peaks,
    threshold_peaks,
    turning_points,
)

SEEDED = settings(max_examples=150, derandomize=True, deadline=None)
MANUAL = [91, 170, 298, 355, 394, 481, 545, 695]  # the paper's Table 5, manual boundaries


def _online(picker, hist, first_frame=0):
    """Start over, feed bins one by one; return [(frame, height, decided_at_bin)], flush ones decided at the end."""
    picker.reset()
    out = []
    for i, v in enumerate(hist):
        out += [(f, h, first_frame + i) for f, h in picker.process(first_frame + i, v)]
    end = first_frame + len(hist)
    return out + [(f, h, end) for f, h in picker.flush()]


def _peaks(decided):
    return [(f, h) for f, h, _ in decided]


def _offline(name, hist, **kw):
    kw = {"locate": "max", **kw}  # the paper's; the default is the shipped config's (peaks.locate)
    return threshold_peaks(hist, **kw) if name == "threshold" else extrema_peaks(hist, **kw)


def _picker(name, **kw):
    kw = {"locate": "max", **kw}
    return ThresholdPicker(**kw) if name == "threshold" else ExtremaPicker(**kw)


def _bump(n, centre, height, width):
    x = np.arange(n)
    return height * np.exp(-0.5 * ((x - centre) / width) ** 2)


# hand-made histograms: (name, hist, threshold kwargs, extrema kwargs, expected frames for both)
SINGLE = np.round(_bump(200, 80, 60.0, 4.0), 3)
TWO_CLOSE = np.round(_bump(200, 70, 50.0, 3.0) + _bump(200, 95, 45.0, 3.0) + 2.0, 3)
PLATEAU = np.r_[
    np.zeros(40), np.linspace(0, 40, 9)[:-1], np.full(12, 40.0), np.linspace(40, 0, 9)[1:], np.zeros(40)
]
AT_START = np.r_[np.linspace(50, 0, 11), np.zeros(80)]
AT_END = np.r_[np.zeros(80), np.linspace(0, 50, 11)]
CASES = [
    ("single", SINGLE, [80]),
    ("two_close", TWO_CLOSE, [70, 95]),
    ("plateau", PLATEAU, [48]),  # the first bin of the flat top
    ("at_start", AT_START, [0]),
    ("at_end", AT_END, [90]),
]


@pytest.mark.parametrize("name", ["threshold", "extrema"])
@pytest.mark.parametrize("case, hist, expected", CASES, ids=[c[0] for c in CASES])
def test_hand_made_histograms(name, case, hist, expected):
    kw = {"window": 40, "min_peak": 20.0} if name == "threshold" else {"prune": 20.0}
    offline = _offline(name, hist, **kw)
    assert [f for f, _ in offline] == expected
    assert all(h == hist[f] for f, h in offline)
    picker = _picker(name, **kw)
    assert _peaks(_online(picker, hist)) == offline
    assert _peaks(_online(picker, hist, first_frame=1000)) == [(f + 1000, h) for f, h in offline]


def test_two_close_peaks_merge_when_the_dip_is_shallow():
    # the dip between the two peaks of TWO_CLOSE is ~7 deep: it splits them only when min_peak/prune allow
    assert [f for f, _ in threshold_peaks(TWO_CLOSE, window=40, min_peak=60.0, locate="max")] == [70]
    assert [f for f, _ in extrema_peaks(TWO_CLOSE, prune=50.0, locate="max")] == [70]
    flat = np.full(100, 7.0)
    assert threshold_peaks(flat, window=10, min_peak=0.0) == [] and extrema_peaks(flat, prune=1.0) == []
    assert threshold_peaks(np.zeros(0)) == [] and extrema_peaks(np.zeros(0)) == []
    assert ThresholdPicker().flush() == [] and ExtremaPicker().flush() == []


def test_threshold_decision_lag():
    # Each boundary is decided when bin F + lag arrives, F being the first bin below the lower threshold.
    hist = TWO_CLOSE
    picker = ThresholdPicker(window=40, min_peak=10.0, locate="max")
    assert picker.lag == 20
    lower = dynamic_threshold(hist, window=40) - 5.0
    decided = _online(picker, hist)
    assert [f for f, _, _ in decided] == [70, 95]
    for f, _, at in decided:
        fall = next(k for k in range(f + 1, hist.size) if hist[k] < lower[k])
        assert at == fall + picker.lag
        assert at - f >= picker.lag + 1


def test_extrema_decision_lag():
    hist = SINGLE
    picker = ExtremaPicker(prune=20.0, locate="max")
    assert picker.lag == 1
    ((f, h, at),) = _online(picker, hist)
    assert f == 80 and at == next(k for k in range(81, hist.size) if hist[k] <= h - 20.0)
    assert at - f == 4  # a Gaussian of width 4 falls by a third of its height in 4 bins
    cliff = np.r_[np.zeros(5), 30.0, 0.0, np.zeros(5)]
    assert _online(ExtremaPicker(prune=20.0, locate="max"), cliff) == [(5, 30.0, 6)]  # decided by the next bin: lag 1


def test_dynamic_threshold_edges():
    hist = np.arange(10.0)
    th = dynamic_threshold(hist, window=4)  # bins f-2 .. f+2 that exist
    assert th[0] == 1.0 and th[1] == 1.5 and th[5] == 5.0 and th[9] == 8.0


def _random_hist(draw_values):
    return np.asarray(draw_values, dtype=np.float64)


int_hists = st.lists(st.integers(0, 60), min_size=0, max_size=400).map(_random_hist)
float_hists = st.lists(
    st.floats(0.0, 100.0, allow_nan=False, allow_infinity=False), min_size=0, max_size=300
).map(_random_hist)
walk_hists = st.lists(st.integers(-12, 12), min_size=1, max_size=400).map(
    lambda d: np.maximum(0.0, 40.0 + np.cumsum(d)).astype(np.float64)
)
any_hist = st.one_of(int_hists, float_hists, walk_hists)


@SEEDED
@given(hist=any_hist, window=st.sampled_from([2, 5, 10, 40, 100]), min_peak=st.sampled_from([0.0, 5.0, 20.0]))
def test_threshold_online_equals_offline(hist, window, min_peak):
    picker = ThresholdPicker(window=window, min_peak=min_peak, locate="max")
    offline = threshold_peaks(hist, window=window, min_peak=min_peak, locate="max")
    first = _online(picker, hist)
    assert _peaks(first) == offline
    # flush drained and kept the state: a second flush gives nothing, no bin is taken after it
    assert picker.flush() == [] and (picker.settled == len(hist) or len(hist) == 0)
    with pytest.raises(InvariantError, match="flushed"):
        picker.process(len(hist), 0.0)
    # reset after a partial stream: the replay is identical
    picker.reset()
    for i, v in enumerate(hist[: len(hist) // 2]):
        picker.process(i, v)
    picker.reset()
    assert _online(picker, hist) == first
    assert picker.peaks_in(hist, first_frame=7) == [(f + 7, h) for f, h in offline]


@SEEDED
@given(hist=any_hist, prune=st.sampled_from([0.5, 5.0, 20.0]))
def test_extrema_online_equals_offline(hist, prune):
    picker = ExtremaPicker(prune=prune, locate="max")
    offline = extrema_peaks(hist, prune=prune, locate="max")
    first = _online(picker, hist)
    assert _peaks(first) == offline
    assert picker.flush() == [] and (picker.settled == len(hist) or len(hist) == 0)  # flush drained, the state stays
    half = len(hist) // 2
    picker.reset()
    for i, v in enumerate(hist[:half]):
        picker.process(i, v)
    picker.reset()
    assert _online(picker, hist) == first
    # surviving maxima are local maxima of the histogram, each decided by a bin `prune` below it
    for f, h, at in first:
        assert h == hist[f] and h == hist[max(0, f - 1) : f + 2].max()
        if at < len(hist):
            assert hist[at] <= h - prune and at - f >= picker.lag


def _greedy_pruning(h, prune):
    """Independent reference: remove the adjacent extremum pair with the smallest height difference (an end
    extremum alone), until every consecutive difference is at least `prune`; the maxima left."""
    pts = turning_points(h).tolist()
    while len(pts) >= 2:
        diffs = [abs(h[pts[k + 1]] - h[pts[k]]) for k in range(len(pts) - 1)]
        k = int(np.argmin(diffs))
        if diffs[k] >= prune:
            break
        if k == 0:
            pts.pop(0)
        elif k == len(pts) - 2:
            pts.pop()
        else:
            del pts[k : k + 2]
    if len(pts) < 2:
        return []
    return [
        (p, float(h[p]))
        for k, p in enumerate(pts)
        if all(h[p] > h[pts[j]] for j in (k - 1, k + 1) if 0 <= j < len(pts))
    ]


@SEEDED
@given(
    hist=st.lists(st.floats(0.0, 100.0, allow_nan=False), min_size=2, max_size=120, unique=True).map(
        _random_hist
    ),
    prune=st.sampled_from([5.0, 20.0, 40.0]),
)
def test_extrema_rule_equals_smallest_pair_pruning_without_ties(hist, prune):
    assert extrema_peaks(hist, prune=prune, locate="max") == _greedy_pruning(hist, prune)


def _paper_like_histogram(seed=1234567890, n_frames=750, sigma=8.0):
    """Soft votes of every candidate segment, heavier when an end is near a true boundary: a histogram with
    the paper's Fig. 5 shape (25 s at 30 Hz, a high floor of ~60 votes per bin, peaks ~50 above it)."""
    rng = np.random.default_rng(seed)
    truth = np.array(MANUAL)
    dist = np.min(np.abs(truth[None, :] - np.arange(n_frames)[:, None]), axis=1)
    g = np.exp(-0.5 * (dist / sigma) ** 2)
    votes = []
    for s in range(n_frames):
        for e in range(s + 20, min(n_frames, s + 101)):
            w = min(1.0, 0.3 + 0.35 * (g[s] + g[e])) * rng.uniform(0.8, 1.0)
            votes += [(s, w), (e, w)]
    return histogram_offline(votes, n_frames)


@pytest.fixture(scope="module")
def paper_hist():
    return _paper_like_histogram()


@pytest.mark.parametrize("name", ["threshold", "extrema"])
def test_paper_like_histogram(paper_hist, name):
    kw = {"window": 100, "min_peak": 20.0} if name == "threshold" else {"prune": 20.0}
    offline = _offline(name, paper_hist, **kw)
    assert _peaks(_online(_picker(name, **kw), paper_hist)) == offline
    frames = [f for f, _ in offline]
    assert len(frames) == len(MANUAL)
    assert max(abs(f - t) for f, t in zip(frames, MANUAL)) <= 1


def test_bad_input_and_parameters():
    picker = ThresholdPicker(window=10)
    picker.process(5, 1.0)
    with pytest.raises(InvariantError, match=r"bin 7: expected bin 6"):
        picker.process(7, 1.0)
    with pytest.raises(BadFrame, match=r"bin 6: histogram value must be finite, got nan"):
        picker.process(6, math.nan)
    with pytest.raises(BadFrame, match=r"must be 1-D and finite"):
        extrema_peaks(np.array([1.0, np.inf]))
    with pytest.raises(ConfigError, match=r"window must be an int >= 2, got 1"):
        ThresholdPicker(window=1)
    with pytest.raises(ConfigError, match=r"min_peak must be a finite number >= 0, got -1"):
        ThresholdPicker(min_peak=-1)
    with pytest.raises(ConfigError, match=r"prune must be a finite number > 0, got 0"):
        ExtremaPicker(prune=0)
    with pytest.raises(ConfigError, match=r"peaks.method must be one of \('threshold', 'extrema'\), got 'x'"):
        make_picker("x")
    assert make_picker("threshold", window=50, min_gap=0).lag == 25
    assert make_picker("extrema", prune=3.0, min_gap=0).prune == 3.0


def test_docstring_examples():
    import doctest

    import livelaban.segment.peaks as peaks

    for module in (peaks, peaks.threshold, peaks.extrema, peaks.spaced):
        assert doctest.testmod(module).failed == 0, module.__name__


@pytest.mark.parametrize("name", ["threshold", "extrema"])
def test_histogram_to_picker_streaming_with_provisional_tap(name):
    """Votes as the scorer makes them, a histogram, a final picker on its final bins and a provisional
    picker on bin t − 5 at frame t (its end votes complete): each equals its offline picker."""
    from livelaban.segment.histogram import BoundaryHistogram

    n = 750
    rng = np.random.default_rng(42)
    dist = np.min(np.abs(np.array(MANUAL)[None, :] - np.arange(n)[:, None]), axis=1)
    g = np.exp(-0.5 * (dist / 8.0) ** 2)
    kw = {"window": 100, "min_peak": 20.0} if name == "threshold" else {"prune": 20.0}
    prov_kw = {"window": 100, "min_peak": 10.0} if name == "threshold" else {"prune": 10.0}
    hist = BoundaryHistogram()
    final, prov = _picker(name, **kw), _picker(name, **prov_kw)
    votes, end_votes, got_final, got_prov = [], [], [], []
    for t in range(n):
        e = t - 5  # segments [s, e] are rated once frame e + 5 is in
        for s in range(max(0, e - 100), e - 19):
            w = min(1.0, 0.3 + 0.35 * (g[s] + g[e])) * rng.uniform(0.8, 1.0)
            hist.add(s, w)
            hist.add(e, w)
            votes += [(s, w), (e, w)]
            end_votes.append((e, w))
        if e >= 0:
            got_prov += [(f, h, t) for f, h in prov.process(e, hist.value(e))]
        first, vals = hist.advance(t)
        for i, v in enumerate(vals):
            got_final += [(f, h, t) for f, h in final.process(first + i, v)]
    first, vals = hist.flush()
    for i, v in enumerate(vals):
        got_final += [(f, h, n) for f, h in final.process(first + i, v)]
    got_final += [(f, h, n) for f, h in final.flush()]
    got_prov += [(f, h, n) for f, h in prov.flush()]
    assert _peaks(got_final) == _offline(name, histogram_offline(votes, n), **kw)
    end_hist = histogram_offline(end_votes, n)[: n - 5]
    assert _peaks(got_prov) == _offline(name, end_hist, **prov_kw)
    assert len(got_final) == len(MANUAL) and len(got_prov) >= len(MANUAL)
    # provisional ones come about 100 frames before the final ones
    lag_final = np.median([at - f for f, _, at in got_final if at < n])
    lag_prov = np.median([at - f for f, _, at in got_prov if at < n])
    assert lag_final - lag_prov >= 90


def test_pickers_from_config():
    from livelaban.config import config_from_dict
    from livelaban.segment.peaks import make_pickers

    same = {"method": "threshold", "provisional_method": "same"}  # the paper's way: its picker on the end votes
    final, prov = make_pickers(config_from_dict({"peaks": {"min_peak": 20.0, "min_gap": 0, **same}}).peaks)
    assert isinstance(final, ThresholdPicker) and (final.window, final.min_peak, final.lag) == (100, 20.0, 50)
    assert isinstance(prov, ThresholdPicker) and prov.min_peak == 10.0  # provisional_scale 0.5
    assert final.locate == prov.locate == "centroid"  # the default
    final, _ = make_pickers(config_from_dict({"peaks": {"method": "threshold", "min_peak": 20.0, "min_gap": 20}}).peaks)
    assert final.picker.min_peak == 20.0 and final.lag == 50 + 19
    cfg = config_from_dict({"peaks": {"method": "extrema", "prune": 30.0, "provisional": False, "min_gap": 0}}).peaks
    final, prov = make_pickers(cfg)
    assert isinstance(final, ExtremaPicker) and final.prune == 30.0 and prov is None
    with pytest.raises(ConfigError, match=r"peaks.provisional_scale must be a finite number > 0, got 0.0"):
        make_pickers(config_from_dict({"peaks": {"provisional_scale": 0.0}}).peaks)
    # the default: the fast pickers, final (looking ahead, `fall` 8) and provisional (decided 1 bin after its peak)
    final, prov = make_pickers(config_from_dict({}).peaks)
    from livelaban.segment.peaks import CausalPicker

    assert isinstance(final, CausalPicker) and final.ahead == final.fall == 8 and final.window == 70
    assert isinstance(prov, CausalPicker) and (prov.lag, prov.shift) == (1, 6)
    final, prov = make_pickers(config_from_dict({"peaks": {"method": "threshold"}}).peaks)
    assert isinstance(final.picker, ThresholdPicker) and final.lag == 50 + 29  # the paper's, min_gap 30
    assert isinstance(prov, CausalPicker) and prov.shift == 6  # the provisional picker stays the end votes' one
    final, prov = make_pickers(config_from_dict({"peaks": {"method": "causal", "provisional_method": "same"}}).peaks)
    assert isinstance(prov, CausalPicker) and prov.fall == 8 and prov.min_peak == 1.0 and prov.drop == 2.0


def test_pruned_extrema_alternate_and_differ_by_prune(paper_hist):
    from livelaban.segment.peaks import pruned_extrema

    pts = pruned_extrema(paper_hist, prune=20.0)
    kinds = [k for _, _, k in pts]
    assert all(a == -b for a, b in zip(kinds, kinds[1:]))  # maxima and minima alternate
    assert all(abs(a[1] - b[1]) >= 20.0 for a, b in zip(pts, pts[1:]))
    assert [(f, v) for f, v, k in pts if k == 1] == extrema_peaks(paper_hist, prune=20.0, locate="max")
    assert pruned_extrema(np.array([0.0, 4, 2, 5, 1, 1, 7, 6]), prune=3.0) == [
        (0, 0.0, -1), (3, 5.0, 1), (4, 1.0, -1), (6, 7.0, 1)
    ]


@pytest.mark.parametrize("name", ["threshold", "extrema"])
def test_pickle_mid_stream_continues_identically(name):
    import pickle

    hist = TWO_CLOSE
    kw = {"window": 40, "min_peak": 10.0} if name == "threshold" else {"prune": 10.0}
    a = _picker(name, **kw)
    for i, v in enumerate(hist[:72]):
        a.process(i, v)
    b = pickle.loads(pickle.dumps(a))
    rest_a = [p for i, v in enumerate(hist[72:], 72) for p in a.process(i, v)] + a.flush()
    rest_b = [p for i, v in enumerate(hist[72:], 72) for p in b.process(i, v)] + b.flush()
    assert rest_a == rest_b and len(rest_a) >= 1


@pytest.mark.parametrize("make", [lambda: ThresholdPicker(window=20, min_peak=3.0, locate="max"),
                                  lambda: ExtremaPicker(prune=3.0, locate="max")])
def test_settled_frame_is_never_undercut_by_a_later_boundary(make):
    # The segmenter retracts provisional boundaries behind `settled`: no boundary may come before it later.
    rng = np.random.default_rng(11)
    hist = np.convolve(rng.poisson(2.0, 3000).astype(float), np.ones(9), mode="same")
    picker = make()
    settled = []
    found = []
    for f, v in enumerate(hist):
        found += [(p, f) for p, _ in picker.process(f, float(v))]
        settled.append(picker.settled)
    found += [(p, len(hist)) for p, _ in picker.flush()]
    assert len(found) > 20
    assert all(s2 >= s1 for s1, s2 in zip(settled, settled[1:]))  # it only moves forward
    for p, at in found:  # reported at bin `at`: it was not behind the settled frame of any earlier bin
        assert all(p >= settled[f] for f in range(at))


# ---------------------------------------------------------------------------------------------------------
# Locating a peak at its centre of mass, and a minimum spacing between boundaries


def test_centroid_puts_one_boundary_between_the_two_edges_of_a_hold():
    # A hold between two strokes draws a peak at each stroke edge (frames 70 and 80 here, the left one
    # higher): the maximum sits on the edge, the centroid between the two, near the hold's middle (75).
    two_edges = np.round(_bump(200, 70, 30.0, 3.0) + _bump(200, 80, 26.0, 3.0), 6)
    assert [f for f, _ in threshold_peaks(two_edges, window=40, min_peak=10.0, locate="max")] == [70]
    ((f, h),) = threshold_peaks(two_edges, window=40, min_peak=10.0, locate="centroid")
    assert 74 <= f <= 75 and h == two_edges[70]  # the height reported stays the maximum's
    ((f, h),) = extrema_peaks(two_edges, prune=20.0, locate="centroid")
    assert 74 <= f <= 75 and h == two_edges[70]
    # a flat top: the maximum is its first bin (48), the centroid its middle (53.5 of 48 .. 59, rounded up)
    assert [f for f, _ in threshold_peaks(PLATEAU, window=40, min_peak=20.0, locate="centroid")] == [54]
    assert [f for f, _ in extrema_peaks(PLATEAU, prune=20.0, locate="centroid")] == [54]
    # a symmetric single peak stays where it is
    assert [f for f, _ in extrema_peaks(SINGLE, prune=20.0, locate="centroid")] == [80]
    assert [f for f, _ in threshold_peaks(SINGLE, window=40, min_peak=20.0, locate="centroid")] == [80]


def test_centroid_reach_bounds_the_mass():
    # a long ramp left of a cliff: the centroid moves left, but never more than `reach` bins
    ramp = np.r_[np.zeros(10), np.linspace(1.0, 30.0, 120), np.zeros(10)]
    p = 129
    for reach in (5, 20, 60):
        ((f, h),) = extrema_peaks(ramp, prune=29.5, locate="centroid", reach=reach)
        assert h == 30.0 and p - reach <= f < p
        assert _peaks(_online(ExtremaPicker(prune=29.5, locate="centroid", reach=reach), ramp)) == [(f, h)]


@SEEDED
@given(hist=any_hist, window=st.sampled_from([2, 5, 10, 40, 100]), min_peak=st.sampled_from([0.0, 5.0, 20.0]))
def test_threshold_centroid_online_equals_offline(hist, window, min_peak):
    picker = ThresholdPicker(window=window, min_peak=min_peak, locate="centroid")
    offline = threshold_peaks(hist, window=window, min_peak=min_peak, locate="centroid")
    at_max = threshold_peaks(hist, window=window, min_peak=min_peak, locate="max")
    first = _online(picker, hist)
    assert _peaks(first) == offline
    assert [h for _, h in offline] == [h for _, h in at_max]  # same peaks, heights; only the frames move
    assert all(abs(f - g) <= window // 2 for (f, _), (g, _) in zip(offline, at_max))
    assert all(at - f >= picker.lag + 1 for f, _, at in first if at < len(hist))


@SEEDED
@given(hist=any_hist, prune=st.sampled_from([0.5, 5.0, 20.0]), reach=st.sampled_from([1, 3, 50]))
def test_extrema_centroid_online_equals_offline(hist, prune, reach):
    picker = ExtremaPicker(prune=prune, locate="centroid", reach=reach)
    offline = extrema_peaks(hist, prune=prune, locate="centroid", reach=reach)
    at_max = extrema_peaks(hist, prune=prune, locate="max")
    first = _online(picker, hist)
    assert _peaks(first) == offline
    assert [h for _, h in offline] == [h for _, h in at_max]
    assert all(abs(f - g) <= reach for (f, _), (g, _) in zip(offline, at_max))
    assert picker.peaks_in(hist, first_frame=3) == [(f + 3, h) for f, h in offline]


@SEEDED
@given(hist=any_hist, name=st.sampled_from(["threshold", "extrema"]), locate=st.sampled_from(["max", "centroid"]),
       min_gap=st.sampled_from([1, 5, 20, 30]))
def test_spaced_picker_online_equals_offline(hist, name, locate, min_gap):
    kw = {"window": 20, "min_peak": 3.0} if name == "threshold" else {"prune": 3.0}
    spaced = make_picker(name, locate=locate, min_gap=min_gap, **kw)
    inner = _picker(name, locate=locate, **kw)
    assert spaced.lag == inner.lag + min_gap - 1
    offline = spaced_peaks(_offline(name, hist, locate=locate, **kw), min_gap=min_gap)
    got = _online(spaced, hist)
    assert _peaks(got) == offline
    assert all(b[0] - a[0] >= min_gap for a, b in zip(offline, offline[1:]))
    assert spaced.peaks_in(hist) == offline
    assert _online(spaced, hist) == got  # flush reset it: the replay is identical


def test_spaced_peaks_keeps_the_higher_and_merges_chains():
    peaks = [(10, 5.0), (20, 7.0), (28, 6.0), (60, 3.0), (75, 3.0), (200, 1.0)]
    assert spaced_peaks(peaks, min_gap=20) == [(20, 7.0), (60, 3.0), (200, 1.0)]  # ties: the earlier
    assert spaced_peaks(peaks, min_gap=0) == peaks and spaced_peaks(peaks, min_gap=10) == [
        (10, 5.0), (20, 7.0), (60, 3.0), (75, 3.0), (200, 1.0)]
    with pytest.raises(ConfigError, match=r"min_gap must be an int >= 0, got -1"):
        spaced_peaks(peaks, min_gap=-1)
    with pytest.raises(ConfigError, match=r"locate must be one of \('max', 'centroid'\), got 'mean'"):
        ThresholdPicker(locate="mean")
    with pytest.raises(ConfigError, match=r"reach must be an int >= 1, got 0"):
        ExtremaPicker(reach=0)


@pytest.mark.parametrize("make", [
    lambda: ThresholdPicker(window=20, min_peak=3.0, locate="centroid"),
    lambda: ExtremaPicker(prune=3.0, locate="centroid", reach=10),
    lambda: make_picker("threshold", window=20, min_peak=3.0, locate="centroid", min_gap=20),
    lambda: make_picker("extrema", prune=3.0, locate="centroid", min_gap=20, window=20),
])
def test_settled_frame_holds_with_centroid_and_spacing(make):
    rng = np.random.default_rng(12)
    hist = np.convolve(rng.poisson(2.0, 3000).astype(float), np.ones(9), mode="same")
    picker = make()
    settled, found = [], []
    for f, v in enumerate(hist):
        found += [(p, f) for p, _ in picker.process(f, float(v))]
        settled.append(picker.settled)
    found += [(p, len(hist)) for p, _ in picker.flush()]
    assert len(found) > 20
    assert all(s2 >= s1 for s1, s2 in zip(settled, settled[1:]))
    for p, at in found:
        assert all(p >= settled[f] for f in range(at))
    assert [p for p, _ in found] == sorted(p for p, _ in found)


def test_offline_peaks_follows_the_config():
    from livelaban.config import config_from_dict
    from livelaban.segment.peaks import SpacedPicker, make_pickers, offline_peaks

    cfg = config_from_dict({"peaks": {"method": "extrema", "prune": 10.0, "locate": "centroid",
                                      "min_gap": 20, "provisional_method": "same"}}).peaks
    final, prov = make_pickers(cfg)
    assert isinstance(final, SpacedPicker) and isinstance(prov, SpacedPicker)
    assert (final.picker.prune, prov.picker.prune, final.picker.reach, final.lag) == (10.0, 5.0, 50, 20)
    hist = TWO_CLOSE
    assert offline_peaks(hist, cfg) == spaced_peaks(
        extrema_peaks(hist, prune=10.0, locate="centroid"), min_gap=20)
    assert _peaks(_online(final, hist)) == offline_peaks(hist, cfg)
