"""The Effort of a span (`livelaban.effort.span`, `livelaban effort`) with the shipped model on the demo session:
the mean of the offline scorer's candidate ratings inside it, a Segment event's own Effort, and the bad spans."""

import contextlib
import csv
import io
import itertools
import json
from pathlib import Path

import numpy as np
import pytest
from livelaban.drivers.base import open_driver
from livelaban.drivers.formats import read_recording

from livelaban.capture.limbs import LIMBS
from livelaban.cli import main
from livelaban.config import Config
from livelaban.effort.features import FeatureStream
from livelaban.effort.model import EffortModel
from livelaban.effort.span import CandidateRatings, LimbCandidates, SpanError, rate_span, rate_span_limbs, span_frames
from livelaban.errors import ConfigError
from livelaban.output.events import FACTORS, Segment
from livelaban.pipeline import Pipeline
from livelaban.segment.scorer import IncrementalScorer, score_offline
from livelaban.wiring import chain_factory, model_points

DEMO = Path(__file__).resolve().parents[1] / "replay" / "demo.c3d"


@pytest.fixture(scope="module")
def model():
    return EffortModel.load()


@pytest.fixture(scope="module")
def rater():
    """The arms' rating model: what `livelaban effort` rates arms with under the shipped config (decision 37)."""
    return EffortModel.load(limb="rating")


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
    assert lines[0].startswith("start_s,end_s,limb,valid_fraction,n_segments,space,time,weight,flow,space_indulging")
    # the performer's row, then the one limb that rates (the left arm rests, the demo has no legs)
    assert [ln.split(",")[:3] for ln in lines[1:]] == [["2.000", "3.000", "all"], ["2.000", "3.000", "right_arm"],
                                                       ["3.000", "4.000", "all"], ["3.000", "4.000", "right_arm"]]
    assert lines[1].split(",")[3:] == lines[2].split(",")[3:]
    assert main(["effort", str(DEMO), "--start-s", "5", "--end-s", "2"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "reversed" in err


def test_the_left_arm_is_another_limb(points, model):
    left = model_points(read_recording(DEMO), Config(), side="left")
    assert left.shape == points.shape and not np.allclose(left[:, 0], points[:, 0], equal_nan=True)
    a, b = rate_span(points, 300, 390, model=model), rate_span(left, 300, 390, model=model)
    assert a.n_segments == b.n_segments and a.effort != b.effort


# --- every limb of a whole-body file (issue #17 items 1 and 4: one value per factor for the performer, and per limb)

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
TENNIS = DATA / "c3d" / "ktk_kinematics_tennis_serve.c3d"  # plug-in-gait, both arms and both legs, 21.8 s
needs_data = pytest.mark.skipif(not TENNIS.is_file(), reason=f"shared data file {TENNIS} is absent (../shared/data)")


def _run(*argv: str) -> tuple[int, str, str]:
    """`livelaban ARGV...`: (exit code, stdout, stderr), for module-scoped fixtures (capsys is per test)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(list(argv))
    return code, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def tennis(rater):
    """The serve's four limbs (model frames) and the models that rate each kind (the arms' rating model, the
    legs' model), each loaded once."""
    rec = read_recording(TENNIS)
    points = {limb: model_points(rec, Config(), side=limb.split("_")[0], kind=limb.split("_")[1]) for limb in LIMBS}
    return points, {"arm": rater, "leg": EffortModel.load(limb="leg")}


@pytest.fixture(scope="module")
def tennis_json():
    """`livelaban effort` on 2 s to 4 s of the serve: `--limb all` (the default), right_arm and right."""
    out = {}
    for limb in ("all", "right_arm", "right"):
        code, text, _ = _run("effort", str(TENNIS), "--start-s", "2", "--end-s", "4",
                             *([] if limb == "all" else ["--limb", limb]))
        assert code == 0
        out[limb] = json.loads(text)
    return out


@needs_data
def test_every_limb_rates_and_the_performer_is_their_mean(tennis, tennis_json):
    doc = tennis_json["all"]
    assert list(doc["limbs"]) == list(LIMBS) and doc["limbs_left_out"] == {}  # the serve moves all four
    per = doc["limbs"].values()
    for f in FACTORS:
        assert doc["effort"][f] == pytest.approx(np.mean([d["effort"][f] for d in per]), abs=1e-12)
        for c in ("indulging", "neutral", "condensing"):
            assert doc["ratings"][f][c] == pytest.approx(np.mean([d["ratings"][f][c] for d in per]), abs=1e-12)
    assert doc["valid_fraction"] == 1.0 and doc["n_segments"] == sum(d["n_segments"] for d in per) == 4 * sum(61 - L for L in range(20, 61))
    assert all(d["extent"] > 0.5 for d in per)
    # the limbs say different things, the legs through their own model: the mean is not any one of them
    space = [d["effort"]["space"] for d in per]
    assert max(space) - min(space) > 0.1
    # the package's function gives the command's numbers
    points, models = tennis
    got = rate_span_limbs(points, 60, 120, models=models, min_extent=Config().scorer.min_extent)
    assert got.as_dict() == doc and got.effort == doc["effort"] and list(got.limbs) == list(LIMBS)
    legs = {k: points[k] for k in ("right_leg", "left_leg")}
    for limb in legs:
        one = rate_span(points[limb], 60, 120, model=models["leg"])
        assert one.effort == doc["limbs"][limb]["effort"] and one.n_segments == doc["limbs"][limb]["n_segments"]


@needs_data
def test_one_limb_is_the_old_one_arm_output(tennis, tennis_json, rater):
    """`--limb right_arm` (and its old name `right`) rate the right arm alone, as `--limb right` did: the
    layout and the numbers of the one-arm path (`rate_span` on `model_points(side="right")`, with the rating
    model), which is also what `--limb all` reports for that limb."""
    points, _ = tennis
    old = rate_span(points["right_arm"], 60, 120, model=rater).as_dict()
    assert tennis_json["right_arm"] == tennis_json["right"] == old
    mine = tennis_json["all"]["limbs"]["right_arm"]
    assert {k: mine[k] for k in ("effort", "ratings", "valid_fraction", "n_segments")} == \
        {k: old[k] for k in ("effort", "ratings", "valid_fraction", "n_segments")}
    code, text, _ = _run("effort", str(TENNIS), "--start-s", "2", "--end-s", "4", "--limb", "left_leg")
    assert code == 0 and json.loads(text)["effort"] == tennis_json["all"]["limbs"]["left_leg"]["effort"]


@needs_data
def test_a_resting_limb_is_left_out_with_its_reason(tennis):
    """0.7 s to 1.7 s: the serve's toss. The left arm lifts the ball; the right arm and the legs have not set
    off yet (their wrist, ankles move under 0.1 limb lengths): they are left out, and the performer's
    Effort is the left arm's alone."""
    code, text, err = _run("effort", str(TENNIS), "--start-s", "0.7", "--end-s", "1.7")
    assert code == 0, err
    doc = json.loads(text)
    assert list(doc["limbs"]) == ["left_arm"] and doc["effort"] == doc["limbs"]["left_arm"]["effort"]
    assert set(doc["limbs_left_out"]) == {"right_arm", "right_leg", "left_leg"}
    assert doc["limbs_left_out"]["right_arm"].startswith("at rest: its wrist spans 0.0")
    assert "under min_extent 0.1" in doc["limbs_left_out"]["right_arm"]
    assert doc["limbs_left_out"]["left_leg"].startswith("at rest: its ankle spans 0.0")
    # the rest rule off (min_extent 0): every limb rates, as in the paper
    points, models = tennis
    cands = LimbCandidates.of(points, models, min_extent=0.0, start=21, end=51)
    everyone = cands.span(21, 51)
    assert list(everyone.limbs) == list(LIMBS) and everyone.left_out == {}
    assert everyone.extents["left_arm"] == pytest.approx(doc["limbs"]["left_arm"]["extent"])
    assert everyone.limbs["left_arm"].effort == doc["limbs"]["left_arm"]["effort"]


@needs_data
def test_the_csv_has_a_row_for_the_performer_then_each_limb():
    code, text, _ = _run("effort", str(TENNIS), "--start-s", "0.7", "--end-s", "1.7", "--format", "csv")
    assert code == 0
    rows = list(csv.DictReader(io.StringIO(text)))
    assert [r["limb"] for r in rows] == ["all", "left_arm"]
    assert {k: v for k, v in rows[0].items() if k != "limb"} == {k: v for k, v in rows[1].items() if k != "limb"}


@needs_data
def test_bad_spans_and_files_keep_their_one_line_errors(capsys, tennis):
    for argv, words in (
        (["--start-s", "0", "--end-s", "1"], "no limb rates the span [0.000, 1.000] s (right_arm: at rest"),
        (["--start-s", "4", "--end-s", "2"], "reversed"),
        (["--start-s", "2", "--end-s", "2.3"], "shorter than 0.5 s"),
        (["--start-s", "2", "--end-s", "100"], "outside the take"),
    ):
        assert main(["effort", str(TENNIS), *argv]) == 2
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0 and words in err, err
    # a file whose markers fit no limb: the marker map's error, as `livelaban segment` says it
    assert main(["effort", str(DATA / "c3d" / "ktk_c3d_sample_BTS.c3d")]) == 2
    assert "maps none of the limbs right_arm, left_arm, right_leg, left_leg" in capsys.readouterr().err
    points, models = tennis
    with pytest.raises(ConfigError, match="no model for legs"):
        LimbCandidates.of({"right_leg": points["right_leg"]}, {"arm": models["arm"]})
    with pytest.raises(SpanError, match="differ in length"):
        LimbCandidates.of({"right_arm": points["right_arm"], "left_arm": points["left_arm"][:-1]}, models)
