"""The arms' rating model (`livelaban.segment.rater`, decision 37): it reads the vote model's feature stream,
rates what the offline scorer rates with it, leaves the boundaries as they are, and is checked at start."""

import itertools
import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from livelaban.drivers.base import open_driver
from livelaban.drivers.formats import read_recording

from livelaban.config import Config
from livelaban.effort.features import FeatureStream
from livelaban.effort.model import EffortModel
from livelaban.effort.span import rate_span
from livelaban.errors import ConfigError
from livelaban.output.events import FACTORS, Boundary, Segment
from livelaban.pipeline import Pipeline
from livelaban.segment.rater import shared_selection
from livelaban.segment.scorer import IncrementalScorer
from livelaban.wiring import _voter, chain_factory, load_model, load_models, model_kinds, model_points

DEMO = Path(__file__).resolve().parents[1] / "replay" / "demo.c3d"


@pytest.fixture(scope="module")
def shipped():
    """The shipped arm models (the vote model, the rating model) and the demo's right arm in model frames."""
    return EffortModel.load(), EffortModel.load(limb="rating"), model_points(read_recording(DEMO), Config())


@pytest.fixture(scope="module")
def votes(shipped):
    return shipped[0]


@pytest.fixture(scope="module")
def rater(shipped):
    return shipped[1]


@pytest.fixture(scope="module")
def points(shipped):
    return shipped[2]


def test_the_shipped_rating_model_is_a_distilled_arm_model_of_other_features(votes, rater):
    assert (rater.mode, rater.limb, rater.n_variants, rater.rate_hz) == ("distilled", "arm", 1, 30.0)
    assert rater.meta["methods"] == ["emote", "warp", "dynamics"]
    union, columns = shared_selection(votes.feature_index, rater.feature_index)
    np.testing.assert_array_equal(union[: len(votes.feature_index)], votes.feature_index)
    np.testing.assert_array_equal(union[columns], rater.feature_index)
    assert len(np.unique(union)) == len(union) < len(votes.feature_index) + len(rater.feature_index)
    assert len(union) > len(votes.feature_index)  # the rating model reads features the vote model does not
    report = json.loads((Path(__file__).parents[1] / "livelaban/models/effort-rating-report.json").read_text())
    assert report["teacher"]["n_variants"] == 121 and report["methods"] == ["emote", "warp", "dynamics"]
    for held in report["agreement"]["held_out"]:  # the student's ratings against its ensemble's, unseen sessions
        assert held["n"] > 60_000 and min(held[f]["effort_correlation"] for f in FACTORS) >= 0.9


def test_the_shared_stream_gives_each_model_its_own_rows(votes, rater, points):
    """One stream of both selections, against a stream of each model's own: the same numbers."""
    cfg = Config()
    voter, select = _voter(cfg, votes, "right_arm", rater)
    sc_v = IncrementalScorer(model=votes)
    sc_r = IncrementalScorer(model=rater)
    own_v = FeatureStream(select=votes.feature_index, min_len=sc_v.feature_min_len, max_len=sc_v.feature_max_len)
    own_r = FeatureStream(select=rater.feature_index, min_len=sc_r.feature_min_len, max_len=sc_r.feature_max_len)
    shared = FeatureStream(select=select, min_len=sc_v.feature_min_len, max_len=sc_v.feature_max_len)
    compared = 0
    for p in points[:240]:
        for (end, rows), (ev, rv), (er, rr) in zip(shared.process(p), own_v.process(p), own_r.process(p)):
            assert end == ev == er
            np.testing.assert_allclose(voter.rater.vote_rows(rows), rv, rtol=1e-5, atol=1e-6, equal_nan=True)
            mine = rows[voter.rater.first_row : voter.rater.first_row + sc_r.n_lengths][:, voter.rater.columns]
            np.testing.assert_allclose(mine, rr, rtol=1e-5, atol=1e-6, equal_nan=True)
            compared += int(np.isfinite(rr).all(axis=1).sum())
    assert voter.rater.first_row == 10 and compared > 10_000


def _run(models, n_events=60):
    with open_driver(f"replay:{DEMO}?speed=0") as driver:
        pipe = Pipeline(driver, chain_factory(Config(), models), [], status_interval_s=1e9, strict=True)
        return list(itertools.islice(pipe.run(), n_events))


def test_a_rater_changes_the_segments_effort_and_not_the_boundaries(votes, rater, points):
    """The live loop with and without the rating model: the same boundaries, decided at the same frames; each
    Segment's Effort is the rating model's rating of its span (`rate_span`, the offline path) and not the vote
    model's."""
    plain = _run({"arm": votes})
    rated = _run({"arm": votes, "rating": rater})
    bounds = [(e.frame, e.decided_at, e.status) for e in plain if isinstance(e, Boundary)]
    assert bounds == [(e.frame, e.decided_at, e.status) for e in rated if isinstance(e, Boundary)]
    segs = [e for e in rated if isinstance(e, Segment)]
    old = [e for e in plain if isinstance(e, Segment)]
    assert len(segs) == len(old) >= 3 and [(s.start, s.end) for s in segs] == [(s.start, s.end) for s in old]
    moved = 0.0
    for seg, was in zip(segs, old):
        span = rate_span(points, seg.start, seg.end, model=rater)
        np.testing.assert_allclose([span.effort[f] for f in FACTORS], seg.effort, atol=1e-4)
        moved = max(moved, *(abs(a - b) for a, b in zip(seg.effort, was.effort)))
    assert moved > 0.05  # the two models do not rate alike


def test_the_settings_choose_and_check_the_rating_model(tmp_path):
    cfg = Config()
    assert model_kinds(cfg) == ["arm", "leg", "rating"]
    assert model_kinds(replace(cfg, model=replace(cfg.model, rating="votes"))) == ["arm", "leg"]
    legs_only = replace(cfg, markers=replace(cfg.markers, limbs=("right_leg",)))
    assert model_kinds(legs_only) == ["leg"]  # no arm: nothing to rate
    with pytest.raises(ConfigError, match="model.rating: expected"):
        replace(cfg.model, rating="both")
    leg = Path(EffortModel.load(limb="leg").source.split(" ")[0])
    bad = replace(cfg, model=replace(cfg.model, rating_path=str(Path(__file__).parents[1] / leg)))
    with pytest.raises(ConfigError, match="model.rating_path: .* trained for legs, not arms"):
        load_model(bad, limb="rating")
    ensemble = replace(cfg, model=replace(cfg.model, mode="distilled",
                                          rating_path=str(Path(__file__).parents[1] / "livelaban/models/effort.onnx")))
    models = load_models(ensemble)
    with pytest.raises(ConfigError, match="wider than the vote model's"):
        _voter(ensemble, models["arm"], "right_arm", models["rating"])


def test_a_segments_effort_is_the_mean_of_every_rated_candidate_inside_it_whatever_each_limbs_shift(votes, rater):
    """The arms' raters keep ratings at the newest end, the legs' ensemble 5 frames behind it: the kept
    entries are not in order of their end frame. A Segment's Effort is the mean over every one inside it (the
    candidates here include short ones, so that an arm's entry inside the segment lies behind a leg's before it)."""
    from livelaban.wiring import build_segmenter

    seg = build_segmenter(Config(), {"arm": votes, "leg": votes, "rating": rater},
                          limbs=("right_arm", "left_arm", "right_leg", "left_leg"))
    shifts = [v.rater.scorer.max_shift if v.rater else v.scorer.max_shift for v in seg.voters]
    assert shifts == [0, 0, 5, 5] and seg._shift_slack == 5
    rng = np.random.default_rng(4)
    kept = []
    for newest in range(100, 400):  # as `_rated` keeps them: per frame, each limb at its own rated end
        for m in shifts:
            e = newest - m
            starts = np.sort(rng.choice(np.arange(e - 100, e), rng.integers(1, 81), replace=False))  # short ones too
            diff = rng.uniform(-1, 1, (starts.size, 4)).astype(np.float32)
            seg._ratings.append((e, starts, diff))
            kept.append((e, starts, diff))
    for start, end in ((120, 180), (200, 230), (300, 380), (370, 395)):
        inside = [d[s >= start] for e, s, d in kept if start <= e <= end]
        want = np.concatenate(inside).astype(np.float64).mean(axis=0)
        got = seg._segment(start, end, decided_at=end + 110)
        np.testing.assert_allclose(got.effort, want, rtol=1e-12)
        assert sum(len(d) for d in inside) > 0
    assert all(np.isnan(seg._segment(50, 60, decided_at=170).effort))  # nothing rated inside: no Effort
