"""The segmenter, frame by frame, against the offline path: batch features → exhaustive search → histogram →
offline picker. Same boundaries, same histogram, and a reset then a replay gives the same events."""

import numpy as np
import pytest
from tinymodel import feature_rows, fitted_tiny_ensemble

from livelaban.effort.features import FeatureStream
from livelaban.effort.model import EffortModel
from livelaban.errors import InvariantError
from livelaban.output.events import Boundary, Segment
from livelaban.segment.histogram import histogram_offline
from livelaban.segment.peaks import (
    ExtremaPicker,
    ThresholdPicker,
    extrema_peaks,
    make_picker,
    spaced_peaks,
    threshold_peaks,
)
from livelaban.segment.scorer import IncrementalScorer, score_offline
from livelaban.segment.segmenter import Segmenter


def _motion(n: int, seed: int) -> np.ndarray:
    """Normalised-looking arm motion: strokes of varying speed with rests, [n, 5, 3] float32."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / 30.0
    phase = np.cumsum(0.5 + 1.5 * (np.sin(2 * np.pi * t / 3.7) > 0)) / 30.0
    wrist = np.stack([0.5 + 0.3 * np.sin(2 * np.pi * phase), -0.6 + 0.4 * np.cos(2 * np.pi * 0.7 * phase),
                      0.3 * np.sin(2 * np.pi * 0.5 * phase + 1.0)], axis=1)
    shoulder = np.tile([0.4, 0.1, 0.0], (n, 1))
    elbow = 0.5 * (wrist + shoulder) + np.array([0.05, -0.1, -0.05])
    sternum = np.zeros((n, 3))
    pts = np.stack([wrist, elbow, shoulder, sternum, (wrist + elbow + shoulder) / 3], axis=1)
    return (pts + rng.normal(0, 0.002, pts.shape)).astype(np.float32)


@pytest.fixture(scope="module")
def model():
    return EffortModel.from_bytes(fitted_tiny_ensemble(_motion(400, seed=9)))


def _segmenter(model, picker, provisional=None, confidence=0.45):
    scorer = IncrementalScorer(model=model, min_len=20, max_len=100, vote="hard", confidence=confidence)
    feats = FeatureStream(select=model.feature_index, min_len=scorer.feature_min_len,
                          max_len=scorer.feature_max_len)
    return Segmenter(features=feats, scorer=scorer, picker=picker, provisional_picker=provisional,
                     keep_trace=True)


def _offline_rows(points, scorer, select):
    """Feature rows by end frame, as the stream lays them out, from the batch path."""
    return feature_rows(points, select, min_len=scorer.feature_min_len, max_len=scorer.feature_max_len)


def _feed(seg, points):
    events = []
    for k, p in enumerate(points):
        events += seg.process((k, p))
    return events + seg.flush()


@pytest.mark.parametrize("method", ["threshold", "extrema"])
def test_online_equals_offline_histogram_and_boundaries(model, method):
    points = _motion(900, seed=1)
    picker = ThresholdPicker(window=100, min_peak=30.0) if method == "threshold" else ExtremaPicker(prune=30.0)
    seg = _segmenter(model, picker)
    events = _feed(seg, points)

    # Offline: the stream completes kinematics `lag` frames late, so the last `lag` frames never end a segment.
    n_ends = len(points) - seg.features.lag
    rows = _offline_rows(points, seg.scorer, model.feature_index)[:n_ends]
    votes, _ = score_offline(rows, model, min_len=20, max_len=100, vote="hard", confidence=0.45)
    hist = histogram_offline(votes, n_ends)
    np.testing.assert_array_equal(np.asarray(seg.trace), hist)
    assert hist.max() >= 30  # the model lets real peaks build up

    offline = threshold_peaks(hist, window=100, min_peak=30.0) if method == "threshold" else extrema_peaks(hist, prune=30.0)
    finals = [(e.frame, e.strength) for e in events if isinstance(e, Boundary) and e.status == "final"]
    assert finals == offline
    assert len(finals) >= 3
    # Decisions are stated: never before the final bin exists (f + max_len + shift + feature lag).
    for e in events:
        if isinstance(e, Boundary) and e.status == "final" and e.decided_at < len(points) - 1:
            assert e.decided_at >= e.frame + seg.final_bin_lag + seg.features.lag
    segments = [e for e in events if isinstance(e, Segment)]
    assert [(s.start, s.end) for s in segments] == list(zip([f for f, _ in finals][:-1], [f for f, _ in finals][1:]))


def _fates(events, match_tol):
    """What became of each provisional boundary, read from the event stream in order, by the segmenter's rule:
    a final boundary confirms the open provisional one nearest to it within `match_tol` (ties: the earlier
    frame); a retraction closes an open one. Fails if a provisional boundary is announced twice while open,
    retracted when it was confirmed or already retracted (never both, each exactly once), confirmed by a
    final boundary decided after its retraction could have been (a retracted one is never confirmed later:
    no final boundary within `match_tol` of it comes after the retraction), or left open at the end."""
    open_, fate, retracted_at = {}, {}, {}
    for i, e in enumerate(events):
        if not isinstance(e, Boundary):
            continue
        if e.status == "provisional":
            assert e.frame not in open_ and e.frame not in fate, f"provisional {e.frame} announced twice"
            open_[e.frame] = e
        elif e.status == "final":
            assert all(abs(e.frame - r) > match_tol for r in retracted_at), f"final {e.frame} after a retraction"
            near = [f for f in open_ if abs(f - e.frame) <= match_tol]
            if near:
                f = min(near, key=lambda f: (abs(f - e.frame), f))
                del open_[f]
                fate[f] = "confirmed"
        elif e.status == "retracted":
            assert e.frame in open_, f"retracted {e.frame}: {fate.get(e.frame, 'never announced')}"
            del open_[e.frame]
            fate[e.frame] = "retracted"
            retracted_at[e.frame] = i
    assert not open_, f"left unresolved at the end: {sorted(open_)}"
    return fate


def test_provisional_boundaries_come_early_and_are_resolved(model):
    points = _motion(900, seed=2)
    seg = _segmenter(model, ThresholdPicker(window=100, min_peak=30.0), ThresholdPicker(window=100, min_peak=15.0))
    events = _feed(seg, points)
    prov = [e for e in events if isinstance(e, Boundary) and e.status == "provisional"]
    finals = [e for e in events if isinstance(e, Boundary) and e.status == "final"]
    retracted = [e for e in events if isinstance(e, Boundary) and e.status == "retracted"]
    assert prov and finals
    fates = _fates(events, seg.match_tol)
    assert sorted(fates) == sorted(p.frame for p in prov)
    assert "confirmed" in fates.values()
    assert retracted  # the test session has both kinds
    # Provisional decisions come from the end votes: well before the final ones of the same boundary.
    lead = [min(f.decided_at for f in finals if abs(f.frame - p.frame) <= seg.match_tol) - p.decided_at
            for p in prov if any(abs(f.frame - p.frame) <= seg.match_tol for f in finals)]
    assert lead and np.median(lead) >= 50


def test_reset_then_replay_gives_identical_events(model):
    points = _motion(500, seed=3)
    seg = _segmenter(model, ThresholdPicker(window=100, min_peak=30.0), ThresholdPicker(window=100, min_peak=15.0))
    first = _feed(seg, points)
    seg.reset()
    second = _feed(seg, points)
    assert repr(first) == repr(second) and len(first) > 0


def test_nan_burst_is_skipped_not_fatal(model):
    points = _motion(600, seed=4)
    points[200:215] = np.nan  # an occlusion burst the resampler could not bridge
    seg = _segmenter(model, ThresholdPicker(window=100, min_peak=30.0))
    _feed(seg, points)
    assert seg.scorer.n_skipped > 0 and seg.scorer.n_rated > 0
    with pytest.raises(InvariantError, match="after flush"):  # _feed flushed: the stream has ended
        seg.process((600, points[0]))
    seg.reset()
    seg.process((0, points[0]))
    with pytest.raises(InvariantError, match="consecutive: expected 1, got 700"):
        seg.process((700, points[0]))


@pytest.mark.parametrize("method", ["threshold", "extrema"])
def test_centroid_and_spacing_online_equal_offline_with_provisional(model, method):
    """The tuned picker shape (centroid location, boundaries >= 20 frames apart), final and provisional,
    through the whole segmenter: the boundaries of the offline references, provisional ones resolved."""
    points = _motion(900, seed=1)
    kw = {"min_peak": 10.0} if method == "threshold" else {"prune": 10.0}
    half = {"min_peak": 5.0} if method == "threshold" else {"prune": 5.0}
    picker = make_picker(method, locate="centroid", min_gap=20, **kw)
    prov = make_picker(method, locate="centroid", min_gap=20, **half)
    seg = _segmenter(model, picker, prov)
    assert seg.final_lag == seg.features.lag + seg.final_bin_lag + picker.picker.lag + 19
    events = _feed(seg, points)
    hist = np.asarray(seg.trace)
    offline = picker.peaks_in(hist)
    inner = (threshold_peaks(hist, window=100, min_peak=10.0, locate="centroid") if method == "threshold"
             else extrema_peaks(hist, prune=10.0, locate="centroid"))
    assert offline == spaced_peaks(inner, min_gap=20) and len(offline) >= 3
    finals = [e for e in events if isinstance(e, Boundary) and e.status == "final"]
    assert [(e.frame, e.strength) for e in finals] == offline
    assert all(b.frame - a.frame >= 20 for a, b in zip(finals, finals[1:]))
    for e in finals:
        if e.decided_at < len(points) - 1:
            assert e.decided_at - e.frame >= seg.final_lag
    provs = [e for e in events if isinstance(e, Boundary) and e.status == "provisional"]
    gone = {e.frame for e in events if isinstance(e, Boundary) and e.status == "retracted"}
    assert provs
    fates = _fates(events, seg.match_tol)  # each resolved exactly once: confirmed or retracted
    assert sorted(fates) == sorted(pv.frame for pv in provs)
    assert {f for f, fate in fates.items() if fate == "retracted"} == gone


def test_start_weight_online_equals_offline(model):
    """Start votes weighted 0.25 (end votes 1): the streamed final histogram equals the offline votes with that
    weight, the end-vote histogram of the provisional picker is unchanged, and the boundaries are the
    offline picker's."""
    from livelaban.errors import ConfigError
    from livelaban.segment.histogram import segment_votes
    from livelaban.segment.scorer import classify

    points = _motion(700, seed=5)
    picker = make_picker("threshold", min_peak=8.0, locate="centroid", min_gap=20)
    scorer = IncrementalScorer(model=model, min_len=20, max_len=100, vote="hard", confidence=0.45)
    feats = FeatureStream(select=model.feature_index, min_len=scorer.feature_min_len, max_len=scorer.feature_max_len)
    seg = Segmenter(features=feats, scorer=scorer, picker=picker, keep_trace=True, start_weight=0.25)
    events = _feed(seg, points)
    n_ends = len(points) - seg.features.lag
    rows = _offline_rows(points, seg.scorer, model.feature_index)[:n_ends]
    _, ratings = score_offline(rows, model, min_len=20, max_len=100, confidence=0.0)
    keys = sorted(ratings)
    w = classify(np.stack([ratings[k] for k in keys]), vote="hard", confidence=0.45)
    votes = segment_votes([k[0] for k in keys], [k[1] for k in keys], w, start_weight=0.25)
    hist = histogram_offline(votes, n_ends)
    np.testing.assert_array_equal(np.asarray(seg.trace), hist)
    full = histogram_offline(segment_votes([k[0] for k in keys], [k[1] for k in keys], w), n_ends)
    assert hist.sum() == 0.625 * full.sum() > 0  # (0.25 + 1) / 2 of the paper's weight
    finals = [(e.frame, e.strength) for e in events if isinstance(e, Boundary) and e.status == "final"]
    assert finals == picker.peaks_in(hist) and len(finals) >= 3
    with pytest.raises(ConfigError, match=r"start_weight must be a finite number >= 0, got -1"):
        Segmenter(features=feats, scorer=scorer, picker=picker, start_weight=-1)


@pytest.mark.parametrize("locate", ["max", "centroid"])
def test_causal_pickers_online_equal_offline_with_decision_frames(model, locate):
    """The fast pickers through the whole segmenter: final boundaries on every vote and provisional ones on
    the end votes are the offline references' (`causal_peaks`), each decided at the model frame that the
    reference's decision bin and the stated lags give: decision bin + bin lag + feature lag. The final
    picker looks ahead (bounds from the votes still to come): its reference is given the same bounds,
    computed here from the offline ratings, and decides some boundaries before the bins after them are final."""
    from livelaban.segment.histogram import segment_votes
    from livelaban.segment.peaks import CausalPicker, causal_peaks
    from livelaban.segment.scorer import classify

    points = _motion(900, seed=1)
    final_kw = {"window": 100, "min_peak": 10.0, "pre": 5, "fall": 2, "min_gap": 20, "locate": locate}
    prov_kw = {"window": 60, "min_peak": 4.0, "pre": 3, "fall": 3, "min_gap": 20, "locate": locate}
    seg = _segmenter(model, CausalPicker(**final_kw), CausalPicker(**prov_kw))
    assert seg.final_lag == seg.features.lag + seg.final_bin_lag  # looking ahead: from the peak's finality
    assert seg.provisional_lag == seg.features.lag + seg.end_bin_lag + 3
    events = _feed(seg, points)
    last = len(points) - 1
    hist = np.asarray(seg.trace)
    n_ends = hist.size
    rows = _offline_rows(points, seg.scorer, model.feature_index)[:n_ends]
    _, ratings = score_offline(rows, model, min_len=20, max_len=100, confidence=0.0)
    keys = sorted(ratings)
    w = classify(np.stack([ratings[k] for k in keys]), vote="hard", confidence=0.45)
    end_hist = histogram_offline(segment_votes([k[0] for k in keys], [k[1] for k in keys], w, start_weight=0.0),
                                 n_ends)

    def expected(reference, bin_lag):
        return [(f, h, last if at >= n_ends else min(last, at + bin_lag + seg.features.lag))
                for f, h, at in reference]

    def got(status):
        return [(e.frame, e.strength, e.decided_at) for e in events if isinstance(e, Boundary) and e.status == status]

    starts, ends = np.array([k[0] for k in keys]), np.array([k[1] for k in keys])
    start_votes = histogram_offline(segment_votes(starts, ends, w, start_weight=1.0), n_ends) - end_hist
    m, n_seg = seg.scorer.max_shift, seg.scorer.n_segments

    def bounds(d):  # bins d .. d + fall - 1 when bins < d are final: at feature end d - 1 + final_bin_lag
        rated = d - 1 + seg.final_bin_lag - m
        low, high = [], []
        for q in range(d, d + final_kw["fall"]):
            late = (starts == q) & (ends > rated)  # start votes not in yet
            low.append(end_hist[q] * (q <= rated) + start_votes[q] - w[late].sum())
            high.append(low[-1] + min(n_seg, max(0, 100 - max(rated - q, 19))) + n_seg * (q > rated))
        return low, high

    finals = expected(causal_peaks(hist, **final_kw, bounds=bounds), seg.final_bin_lag)
    provs = expected(causal_peaks(end_hist, **prov_kw), seg.end_bin_lag)
    assert got("final") == finals and len(finals) >= 3
    assert got("provisional") == provs and len(provs) >= 3
    # the lag, stated: every boundary not confirmed by the end of the stream is decided from final_lag to
    # final_lag + fall after its peak bin (the centroid may sit a few bins either side, and waits for the
    # bins after the peak); looking ahead, some at once
    slack = 2 if locate == "centroid" else 0
    early = [at - f for f, _, at in finals if at < last]
    assert all(seg.final_lag - slack <= d <= seg.final_lag + 2 + slack for d in early)
    if locate == "max":
        assert min(early) == seg.final_lag and max(early) <= seg.final_lag + 2
    gone = {f for f, *_ in got("retracted")}
    for f, *_ in provs:  # each resolved: confirmed by a final boundary within match_tol, or retracted
        assert f in gone or any(abs(g - f) <= seg.match_tol for g, *_ in finals)
