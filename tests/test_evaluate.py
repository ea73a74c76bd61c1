import itertools
import math

import numpy as np
import pytest

from livelaban.evaluate import (
    EvaluationError,
    boundary_scores,
    flat_scores,
    format_table5,
    latency_stats,
    match,
    table5,
)
from livelaban.output.events import Boundary, Segment

# The paper's Table 5 (Bouchard & Badler 2007, section 5)
MANUAL = [91, 170, 298, 355, 394, 481, 545, 695]
THRESHOLD = [82, 162, 295, 348, 404, 474, 561, 687]
LOCAL_MAX = [81, 161, 294, 347, 403, 473, 560, 686]


def test_table5_reproduced():
    t = table5(THRESHOLD, MANUAL)
    assert t["manual"] == MANUAL and t["automatic"] == THRESHOLD
    assert t["difference"] == [9, 8, 3, 7, 10, 7, 16, 8]
    assert t["mean_difference"] == 8.5 and t["unmatched"] == []
    assert t["offset"] == [-9, -8, -3, -7, 10, -7, 16, -8]
    lm = table5(LOCAL_MAX, MANUAL)
    assert lm["difference"] == [10, 9, 4, 8, 9, 8, 15, 9] and lm["mean_difference"] == 9.0
    text = format_table5(t, label="Threshold")
    assert "| Manual Boundaries | 91 | 170 | 298 | 355 | 394 | 481 | 545 | 695 |" in text
    assert "| Threshold Difference | 9 | 8 | 3 | 7 | 10 | 7 | 16 | 8 |" in text
    assert "Mean difference 8.50 frames" in text
    # order of the input does not matter
    assert table5(THRESHOLD[::-1], MANUAL[::-1])["difference"] == t["difference"]


def test_table5_with_a_miss_and_an_extra():
    t = table5([82, 162, 600], [91, 170, 298])
    assert t["automatic"] == [82, 162, None] and t["difference"] == [9, 8, None]
    assert t["mean_difference"] == 8.5 and t["unmatched"] == [600]
    assert "| – |" in format_table5(t)


def test_scores_on_the_papers_numbers():
    s = boundary_scores(THRESHOLD, MANUAL, fps=30.0, n_frames=750)
    at = s["tolerances"]
    assert at[0.25]["tol_frames"] == 7.5 and at[0.25]["n_matched"] == 3  # |3|, |7|, |7|
    assert at[0.25]["precision"] == at[0.25]["recall"] == at[0.25]["f1"] == 3 / 8
    assert at[0.25]["mae_frames"] == pytest.approx(17 / 3)
    assert at[0.5]["n_matched"] == 7 and at[0.5]["f1"] == 7 / 8  # all but the 16-frame one
    assert at[1.0]["f1"] == 1.0 and at[1.0]["mae_frames"] == 8.5
    assert s["duration_s"] == 25.0 and s["pred_per_min"] == s["true_per_min"] == 8 / (25 / 60)
    row = flat_scores(s)
    assert row["F1@0.5s"] == 7 / 8 and row["MAE@1s"] == 8.5 and row["n_pred"] == 8


def test_a_miss():
    s = boundary_scores([100, 300], [100, 200, 300], n_frames=600)
    at = s["tolerances"][0.25]
    assert (at["precision"], at["recall"]) == (1.0, 2 / 3) and at["f1"] == pytest.approx(0.8)
    assert at["mae_frames"] == 0.0


def test_a_double_detection_matches_once():
    assert match([98, 103], [100], tol=7.5) == [(98.0, 100.0)]  # the nearer one
    at = boundary_scores([98, 103], [100], n_frames=300)["tolerances"][0.25]
    assert at["n_matched"] == 1 and at["precision"] == 0.5 and at["recall"] == 1.0
    assert at["f1"] == pytest.approx(2 / 3) and at["mae_frames"] == 2.0
    # and one prediction between two true boundaries is matched to one of them only
    assert match([105], [100, 110], tol=10) == [(105.0, 100.0)]


def test_matched_only_at_a_wider_tolerance():
    s = boundary_scores([112], [100], n_frames=300)["tolerances"]
    assert s[0.25]["n_matched"] == 0 and s[0.25]["f1"] == 0.0 and math.isnan(s[0.25]["mae_frames"])
    assert s[0.5]["n_matched"] == 1 and s[0.5]["f1"] == 1.0 and s[0.5]["mae_frames"] == 12.0
    assert match([115], [100], tol=15) == [(115.0, 100.0)]  # the tolerance is inclusive
    assert match([115.5], [100], tol=15) == []


def test_matching_maximises_pairs_before_error():
    # nearest-first would pair 14 with 16 (error 2) and leave 10 and 21 unpaired; the optimum pairs both
    assert match([14, 21], [10, 16], tol=5) == [(14.0, 10.0), (21.0, 16.0)]


def _brute_force(pred, true, tol):
    """Best (most pairs, then least total error) over every one-to-one assignment."""
    best = (0, 0.0)
    for k in range(min(len(pred), len(true)), 0, -1):
        for ps in itertools.permutations(range(len(pred)), k):
            for ts in itertools.combinations(range(len(true)), k):
                d = [abs(pred[i] - true[j]) for i, j in zip(ps, ts)]
                if all(x <= tol for x in d) and (k, -sum(d)) > (best[0], -best[1]):
                    best = (k, sum(d))
        if best[0] == k:
            break
    return best


def test_matching_is_optimal_against_brute_force():
    rng = np.random.default_rng(1234567890)
    for _ in range(300):
        pred = rng.integers(0, 60, rng.integers(0, 6)).tolist()
        true = rng.integers(0, 60, rng.integers(0, 6)).tolist()
        tol = float(rng.choice([3, 7.5, 15]))
        pairs = match(pred, true, tol)
        assert len({p for p, _ in pairs}) <= len(pred)
        used_t = [t for _, t in pairs]
        assert sorted(used_t) == used_t  # in the order of t
        n, err = _brute_force(pred, true, tol)
        assert len(pairs) == n
        assert sum(abs(p - t) for p, t in pairs) == pytest.approx(err)
        # each value is used no more often than it occurs
        for p in set(pred):
            assert sum(1 for q, _ in pairs if q == p) <= pred.count(p)


def test_boundary_events_empty_inputs_and_errors():
    evs = [Boundary(frame=100, t_s=3.3, strength=40.0, decided_at=160)]
    assert match(evs, [101], tol=2) == [(100.0, 101.0)]
    none = boundary_scores([], [], n_frames=300)["tolerances"][0.5]
    assert (none["precision"], none["recall"], none["f1"]) == (1.0, 1.0, 1.0)
    miss_all = boundary_scores([], [10], n_frames=300)["tolerances"][0.5]
    assert (miss_all["precision"], miss_all["recall"], miss_all["f1"]) == (0.0, 0.0, 0.0)
    assert boundary_scores([5], [])["tolerances"][0.5]["precision"] == 0.0
    assert boundary_scores([5], [29])["duration_s"] == 1.0  # by default up to the last boundary
    with pytest.raises(EvaluationError, match=r"boundary frames must be finite, got \[nan\]"):
        match([float("nan")], [1], tol=3)
    with pytest.raises(EvaluationError, match=r"tolerance must be a finite number >= 0 frames, got -1"):
        match([1], [1], tol=-1)
    with pytest.raises(EvaluationError, match=r"fps must be a finite number > 0, got 0"):
        boundary_scores([1], [1], fps=0)


def test_latency_stats():
    def b(frame, at, status):
        return Boundary(frame=frame, t_s=frame / 30, strength=1.0, decided_at=at, status=status)

    final = [b(100, 100 + lag, "final") for lag in range(160, 181)]  # lags 160 .. 180
    prov = [b(100, 110, "provisional"), b(200, 230, "provisional"), b(300, 320, "provisional")]
    seg = Segment(start=0, end=10, t_start_s=0.0, t_end_s=0.33, effort=(0, 0, 0, 0), decided_at=20)
    s = latency_stats(final + prov + [seg, b(200, 240, "retracted")], fps=30.0)
    assert s["final"]["n"] == 21 and s["final"]["p50_frames"] == 170.0 and s["final"]["max_frames"] == 180
    assert s["final"]["p95_frames"] == 179.0 and s["final"]["p50_s"] == pytest.approx(170 / 30)
    assert s["provisional"]["n"] == 3 and s["provisional"]["p50_frames"] == 20.0
    assert s["provisional"]["p95_frames"] == pytest.approx(29.0) and s["provisional"]["max_s"] == 1.0
    assert s["retracted"]["n"] == 1 and s["retracted"]["max_frames"] == 40
    empty = latency_stats([])
    assert empty["final"]["n"] == 0 and math.isnan(empty["final"]["p50_frames"]) and "retracted" not in empty


def test_docstring_examples():
    import doctest

    import livelaban.evaluate

    assert doctest.testmod(livelaban.evaluate).failed == 0
