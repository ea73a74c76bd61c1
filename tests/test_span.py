"""The Effort of a span (`livelaban.effort.span`, `livelaban effort`) with the shipped model on the demo session:
the mean of the offline scorer's candidate ratings inside it, a Segment event's own Effort, and the bad spans."""

import itertools
import json
from pathlib import Path

import numpy as np
import pytest
from livelaban.drivers.base import open_driver
from livelaban.drivers.formats import read_recording

from livelaban.cli import main
from livelaban.config import Config
from livelaban.effort.features import FeatureStream
from livelaban.effort.model import EffortModel
from livelaban.effort.span import CandidateRatings, SpanError, rate_span, span_frames
from livelaban.output.events import FACTORS, Segment
from livelaban.pipeline import Pipeline
from livelaban.segment.scorer import IncrementalScorer, score_offline
from livelaban.wiring import chain_factory, model_points

DEMO = Path(__file__).resolve().parents[1] / "replay" / "demo.c3d"


@pytest.fixture(scope="module")
def model():
    return EffortModel.load()


@pytest.fixture(scope="module")
def points():
    return model_points(read_recording(DEMO), Config())


def _offline(points, model, first, last):
    """Candidate ratings of frames first..last by `score_offline` on the feature stream's rows of that crop."""
    sc = IncrementalScorer(model=model)
    fs = FeatureStream(select=model.feature_index, min_len=sc.feature_min_len, max_len=sc.feature_max_len)
    out = [r for p in points[first : last + 1] for r in fs.process(p)]
    rows = np.stack([rows for _, rows in out])
    _, ratings = score_offline(rows, model, first_end=out[0][0])
    return {(s + first, e + first): r for (s, e), r in ratings.items()}


def test_a_span_is_the_mean_of_the_offline_scorers_candidates(points, model):
    start, end = 60, 150  # 2 s to 5 s
    got = rate_span(points, start, end, model=model)
    offline = _offline(points, model, 0, 320)
    inside = np.array([r for (s, e), r in offline.items() if s >= start and e <= end], dtype=np.float64)
    assert got.n_segments == len(inside) > 1000  # lengths 20..100 inside 90 frames, all rated: 71 * 72 / 2
    assert got.n_segments == sum(91 - L for L in range(20, 91))
    diff = (inside[:, :, 2] - inside[:, :, 0]).mean(axis=0)
    np.testing.assert_allclose([got.effort[f] for f in FACTORS], diff, atol=2e-6)
    np.testing.assert_allclose([[got.ratings[f][c] for c in ("indulging", "neutral", "condensing")] for f in FACTORS],
                               inside.mean(axis=0), atol=2e-6)
    assert got.valid_fraction == 1.0 and (got.rated_start, got.rated_end) == (start, end)
    assert all(-1.0 <= v <= 1.0 for v in got.effort.values())
    assert max(abs(v) for v in got.effort.values()) > 0.05  # the shipped model says something about this span


def test_a_segment_events_effort_is_the_effort_of_its_span(points, model):
    """The live loop's first Segment events against `rate_span` on the offline model frames of their span. Both
    of the demo's arms are watched; the left one rests (it moves less than `scorer.min_extent`), so it neither
    votes nor rates (decision 31): a segment's Effort is the right arm's alone, not the mean with the left's."""
    with open_driver(f"replay:{DEMO}?speed=0") as driver:
        pipe = Pipeline(driver, chain_factory(Config(), model), [], status_interval_s=1e9, strict=True)
        segs = [e for e in itertools.islice(pipe.run(), 40) if isinstance(e, Segment)][:3]
        assert pipe.chains["0"].limbs.names == ("right_arm", "left_arm")
    left = model_points(read_recording(DEMO), Config(), side="left")
    for seg in segs:
        right_span = rate_span(points, seg.start, seg.end, model=model)
        left_span = rate_span(left, seg.start, seg.end, model=model)
        assert right_span.n_segments == left_span.n_segments > 5
        np.testing.assert_allclose([right_span.effort[f] for f in FACTORS], seg.effort, atol=1e-4)
        assert max(abs(left_span.effort[f] - right_span.effort[f]) for f in FACTORS) > 0.05  # it would matter


def test_windows_and_short_spans(points, model):
    cands = CandidateRatings.of(points, model, start=0, end=200)
    spans = cands.windows(0, 200, 30)  # 6 windows of 1 s, and the last 20 frames (0.67 s) on their own
    assert spans == [(0, 30), (30, 60), (60, 90), (90, 120), (120, 150), (150, 180), (180, 200)]
    assert cands.windows(0, 190, 30)[-1] == (150, 190)  # a 10-frame rest joins the window before
    first = cands.span(0, 30)  # the take's first second: no candidate lies inside (variants need frames before)
    assert first.n_segments == 1 and first.rated_end - first.rated_start == 20 and first.rated_start < 30
    short = cands.span(100, 115)  # 0.5 s: the 20-frame candidate centred on it
    assert (short.n_segments, short.rated_start, short.rated_end) == (1, 97, 117)
    k = np.flatnonzero((cands.starts == 97) & (cands.ends == 117))[0]
    want = cands.ratings[k, :, 2].astype(np.float64) - cands.ratings[k, :, 0]
    np.testing.assert_allclose([short.effort[f] for f in FACTORS], want, atol=1e-7)


def test_occlusion_is_reported_or_refused(points, model):
    pts = points.copy()
    pts[100:115] = np.nan  # half a second occluded
    cands = CandidateRatings.of(pts, model, start=60, end=200)
    part = cands.span(60, 200)
    assert part.valid_fraction == pytest.approx(1 - 15 / 141)
    whole = CandidateRatings.of(points, model, start=60, end=200).span(60, 200)
    assert 0 < part.n_segments < whole.n_segments
    used = (cands.starts >= 60) & (cands.ends <= 200)
    # no rated candidate's variants (+-5) and kinematics (-7..+6) reach the occluded frames 100..114
    assert not np.any(used & (cands.starts - 12 <= 114) & (cands.ends + 11 >= 100))
    pts[60:201] = np.nan
    with pytest.raises(SpanError, match="occluded throughout"):
        CandidateRatings.of(pts, model, start=60, end=200).span(60, 200)


def test_bad_spans(points, model):
    cands = CandidateRatings.of(points, model, start=0, end=100)
    with pytest.raises(SpanError, match="reversed"):
        cands.span(90, 60)
    with pytest.raises(SpanError, match="shorter than 0.5 s"):
        cands.span(60, 74)
    with pytest.raises(SpanError, match="outside the take"):
        cands.span(-1, 60)
    with pytest.raises(SpanError, match="whose candidates were rated"):
        cands.span(50, 150)  # inside the take, not inside what `of` was asked to rate
    with pytest.raises(SpanError, match="outside the take"):
        span_frames(len(points), 30.0, 10.0, 1000.0)
    with pytest.raises(SpanError, match="finite"):
        span_frames(len(points), 30.0, float("nan"), 3.0)
    with pytest.raises(SpanError, match="window"):
        cands.windows(0, 100, 10)
    assert span_frames(len(points), 30.0, None, None) == (0, len(points) - 1)


def test_the_command(capsys):
    assert main(["effort", str(DEMO), "--start-s", "2", "--end-s", "5"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert set(doc) >= {"effort", "ratings", "start_s", "end_s", "valid_fraction"}
    assert list(doc["effort"]) == list(FACTORS) and (doc["start_s"], doc["end_s"]) == (2.0, 5.0)
    assert set(doc["ratings"]["space"]) == {"indulging", "neutral", "condensing"}
    assert main(["effort", str(DEMO), "--start-s", "2", "--end-s", "4", "--window-s", "1", "--format", "csv"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("start_s,end_s,valid_fraction,n_segments,space,time,weight,flow,space_indulging")
    assert [ln.split(",")[:2] for ln in lines[1:]] == [["2.000", "3.000"], ["3.000", "4.000"]]
    assert main(["effort", str(DEMO), "--start-s", "5", "--end-s", "2"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "reversed" in err


def test_the_left_arm_is_another_limb(points, model):
    left = model_points(read_recording(DEMO), Config(), side="left")
    assert left.shape == points.shape and not np.allclose(left[:, 0], points[:, 0], equal_nan=True)
    a, b = rate_span(points, 300, 390, model=model), rate_span(left, 300, 390, model=model)
    assert a.n_segments == b.n_segments and a.effort != b.effort
