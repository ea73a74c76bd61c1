"""The distilled mode (`model.mode: distilled`, `livelaban/train/distill.py`): the shipped distilled model runs
through the scorer and the segmenter unchanged, online equals offline for it, a distillation is deterministic
per seed, and the shipped model agrees with the ensemble above measured floors."""

import json
from pathlib import Path

import numpy as np
import pytest
from livelaban.drivers.formats import read_recording

from livelaban.cli import main, read_truth
from livelaban.config import Config, ModelConfig, replace_in
from livelaban.effort.features import FeatureStream
from livelaban.effort.model import EffortModel
from livelaban.errors import ConfigError
from livelaban.evaluate import boundary_scores
from livelaban.output.events import Boundary
from livelaban.segment.scorer import IncrementalScorer, score_offline
from livelaban.train import distill as D
from livelaban.train.segments import segment_features
from livelaban.wiring import build_segmenter, load_model, model_points, run_offline

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "replay" / "demo.c3d"
DISTILLED = Config(model=ModelConfig(mode="distilled"))
# Floors a little below what the shipped distilled model (80 of the ensemble's inputs, decision 43) measured: on
# held-out session CHECK_SEEDS + 7 (30 s, 66177 candidates) vote agreement 0.896, class agreement 0.754 (space)
# to 0.892 (time), effort correlation 0.935 (weight) to 0.977 (time); on the first 40 s of the demo, right arm,
# F1 at ±0.5 s 0.864 (the ensemble: 0.957; the whole demo: 0.892 and 0.940). The student on all 159 inputs
# measured 0.909, 0.866 to 0.931 and 0.963 to 0.982 there, and 0.933 on the first 40 s (0.878 on the whole demo).
FLOORS = {"vote_agreement": 0.88, "class_agreement": 0.73, "effort_correlation": 0.92, "demo_f1": 0.84}


@pytest.fixture(scope="module")
def distilled():
    return load_model(DISTILLED)


@pytest.fixture(scope="module")
def ensemble():
    return load_model(Config())


@pytest.fixture(scope="module")
def session():
    """30 s of a generated session no ensemble or distillation saw, as the model sees it."""
    points, _ = D.arm_sessions(30.0)(D.CHECK_SEEDS + 7)
    return points


def test_shipped_distilled_model_has_one_unshifted_variant(distilled, ensemble):
    assert distilled.mode == "distilled" and ensemble.mode == "ensemble"
    assert distilled.n_variants == 1 and distilled.shifts.tolist() == [[0, 0]]
    # 80 of the ensemble's inputs (those its weights lean on most, decision 43), read on [s, e] only
    assert len(distilled.feature_names) == 80 and set(distilled.feature_names) <= set(ensemble.feature_names)
    assert distilled.meta["distill_settings"]["n_inputs"] == 80
    assert distilled.meta["teacher"]["n_variants"] == 121 and "agreement" in distilled.meta
    assert "distilled" in distilled.describe()
    seg_d, seg_e = build_segmenter(DISTILLED, distilled), build_segmenter(Config(), ensemble)
    assert seg_d.scorer.max_shift == 0 and seg_e.scorer.max_shift == 5
    assert (seg_d.features.min_len, seg_d.features.max_len) == (20, 100)  # no room for shifts needed
    assert seg_d.scorer.n_lengths == 81 and seg_d.scorer.n_segments == 81
    assert seg_e.final_lag - seg_d.final_lag == 5  # the last variant's 5 frames are not waited for


def test_mode_and_model_must_agree(tmp_path):
    data, _ = EffortModel.read_bytes(mode="distilled")
    path = tmp_path / "d.onnx"
    path.write_bytes(data)
    with pytest.raises(ConfigError, match="model.mode: ensemble, but .* is distilled"):
        load_model(replace_in(Config(), "model.path", str(path)))
    with pytest.raises(ConfigError, match="model.mode: distilled, but .* is ensemble"):
        load_model(replace_in(DISTILLED, "model.path", str(ROOT / "livelaban" / "models" / "effort.onnx")))
    assert load_model(replace_in(DISTILLED, "model.path", str(path))).n_variants == 1  # model.path overrides
    assert load_model(replace_in(DISTILLED, "scorer.max_shift", 3)).n_variants == 1  # not used in distilled mode
    with pytest.raises(ConfigError, match="model.mode"):
        ModelConfig(mode="ensembel")  # type: ignore[arg-type]


def test_scorer_rates_the_unshifted_segment_and_online_equals_offline(distilled, session):
    points = session[:400]
    scorer = IncrementalScorer(model=distilled)
    stream = FeatureStream(select=distilled.feature_index, min_len=scorer.feature_min_len,
                           max_len=scorer.feature_max_len)
    items = [it for p in points for it in stream.process(p)] + list(stream.flush())
    online = [sf for it in items for sf in scorer.process(it)]
    votes_on = [v for sf in online for v in sf.votes]
    rows = np.stack([r for _, r in items])
    votes_off, ratings_off = score_offline(rows, distilled, first_end=items[0][0])
    assert sorted(votes_on) == sorted(votes_off) and len(votes_on) > 100
    on = {(int(s), sf.end): r for sf in online for s, r in zip(sf.starts, sf.ratings)}
    assert on.keys() == ratings_off.keys() and len(on) > 20_000
    assert max(float(np.abs(on[k] - ratings_off[k]).max()) for k in on) < 1e-6
    # the rating of [s, e] is the net on the batch features of [s, e] itself (no boundary variants)
    keys = sorted(on)[::997]
    x = segment_features(points, [k[0] for k in keys], [k[1] for k in keys], distilled.feature_index)
    direct = distilled.rate(x.astype(np.float32)[:, None, :])
    assert np.abs(direct - np.stack([on[k] for k in keys])).max() < 2e-4


def test_shipped_distilled_model_agrees_with_the_ensemble(distilled, ensemble, session):
    a = D.check(ensemble, distilled, session)
    assert a["n"] > 60_000
    assert a["vote_agreement"] >= FLOORS["vote_agreement"]
    for f in ("space", "time", "weight", "flow"):
        assert a[f]["class_agreement"] >= FLOORS["class_agreement"], (f, a[f])
        assert a[f]["effort_correlation"] >= FLOORS["effort_correlation"], (f, a[f])


def test_segmenter_in_distilled_mode_finds_the_demo_boundaries(distilled):
    cfg = replace_in(DISTILLED, "markers.limbs", ["right_arm"])  # the arm the demo's truth is of
    pipe, events = run_offline(f"replay:{DEMO}?speed=0&end_s=40", cfg, distilled)  # the first 40 s
    pred = [e.frame for e in events if isinstance(e, Boundary) and e.status == "final"]
    truth = [f for f in read_truth(str(ROOT / "replay" / "demo.boundaries.csv")) if f < 40 * 30]
    f1 = boundary_scores(pred, truth, fps=30.0)["tolerances"][0.5]["f1"]
    assert f1 >= FLOORS["demo_f1"], f1


def test_quick_distillation_is_deterministic_per_seed(tmp_path, capsys):
    paths = [tmp_path / name for name in ("a.onnx", "b.onnx", "c.onnx")]
    by_path = ["--model", str(ROOT / "livelaban" / "models" / "effort.onnx")]  # the same teacher, named by path
    for path, seed, teacher in zip(paths, ("0", "0", "1"), ([], [], by_path)):
        assert main(["distill", "--quick", "--seed", seed, *teacher, "--out", str(path)]) == 0
    a, b, c = (p.read_bytes() for p in paths)
    assert a == b and a != c
    # a teacher read from a file is named by its file name, not its folder: the bytes do not depend on where it is
    sources = [json.loads(p.with_name(f"{p.stem}-report.json").read_text())["teacher"]["source"] for p in paths]
    assert sources == ["livelaban/models/effort.onnx (shipped)"] * 2 + ["effort.onnx"]
    assert "vote agreement" in capsys.readouterr().err
    student = EffortModel.from_bytes(a)
    assert student.mode == "distilled" and student.shifts.tolist() == [[0, 0]]
    report = json.loads((tmp_path / "a-report.json").read_text())
    assert report["distill_counts"]["rows"] > 800 and report["teacher"]["n_variants"] == 121
    assert report["agreement"]["held_out"][0]["n"] > 10_000  # the student ran through the scorer
    shipped = ROOT / "livelaban" / "models" / "effort-distilled.onnx"
    assert main(["distill", "--quick", "--out", str(shipped)]) == 2  # a toy never replaces the shipped file
    assert main(["distill", "--quick", "--methods", "emote,tai-chi", "--out", str(paths[0])]) == 2
    assert "--methods takes a comma-separated list of emote, warp, dynamics" in capsys.readouterr().err


def test_choose_inputs_takes_the_columns_that_span_the_rest():
    rng = np.random.default_rng(5)
    a, b, c = rng.normal(size=(3, 2000))
    x = np.stack([a, 3 * a + 1, b, 2 * b + 1e-3 * rng.normal(size=2000), c, a + b], axis=1)
    chosen = D.choose_inputs(x, 3)  # columns 0-1 are one direction, 2-3 almost one, 5 lies in the span of 0 and 2
    # one column of each of the three independent directions: never both copies of a (0, 1), nor of b (2, 3)
    assert len(chosen) == 3 and list(chosen) == sorted(chosen)
    assert not {0, 1} <= set(chosen.tolist()) and not {2, 3} <= set(chosen.tolist())
    with pytest.raises(ValueError, match="n_inputs must be in 1..6"):
        D.choose_inputs(x, 7)


def test_weighted_inputs_keeps_the_inputs_the_nets_lean_on():
    from livelaban.train.export import FactorModel
    from livelaban.train.mlp import MLP

    rng = np.random.default_rng(2)
    d, h = 6, 4
    factors = []
    for g in range(4):  # inputs 1 and 4 carry big first-layer weights in every factor, input 2 in one only
        w1 = rng.normal(0, 0.1, (1, d, h))
        w1[0, [1, 4]] *= 30
        if g == 2:
            w1[0, 2] *= 40  # about half the weight of 1 and 4 summed over the factors, far more than the rest
        factors.append(FactorModel(np.arange(d), np.zeros(d), np.ones(d), np.eye(d),
                                   MLP(w1, np.zeros((1, h)), rng.normal(size=(1, h, 3)), np.zeros((1, 3)))))
    assert D.weighted_inputs(factors, 2).tolist() == [1, 4]
    assert D.weighted_inputs(factors, 3).tolist() == [1, 2, 4]
    with pytest.raises(ValueError, match="n_inputs must be in 1..6"):
        D.weighted_inputs(factors, 0)


def test_a_student_on_fewer_inputs_reads_only_those(ensemble, tmp_path, capsys):
    out = tmp_path / "k12.onnx"
    assert main(["distill", "--quick", "--inputs", "12", "--out", str(out)]) == 0  # chosen by weight (default)
    student = EffortModel.load(out)
    report = json.loads((tmp_path / "k12-report.json").read_text())
    assert len(student.feature_index) == 12 and set(student.feature_index) <= set(ensemble.feature_index)
    assert report["distill_settings"]["n_inputs"] == 12 and report["distill_settings"]["input_rank"] == "weights"
    assert report["inputs_pca"] <= 12
    # the feature stream of the live loop computes the student's 12 features, and the scorer rates with them
    assert report["agreement"]["held_out"][0]["n"] > 10_000
    data, _ = EffortModel.read_bytes(None)
    from dataclasses import replace

    by_qr = D.distill(ensemble, data, seed=0, settings=replace(D.QUICK, n_inputs=12, input_rank="qr"))
    assert len(EffortModel.from_bytes(by_qr.model).feature_index) == 12
    assert set(EffortModel.from_bytes(by_qr.model).feature_index) != set(student.feature_index)
    every = D.distill(ensemble, data, seed=0, settings=D.QUICK)  # all inputs: the settings' entries are left out
    assert not {"n_inputs", "input_rank"} & set(every.report["distill_settings"])
    assert len(EffortModel.from_bytes(every.model).feature_index) == len(ensemble.feature_index)
    assert main(["distill", "--quick", "--inputs", "999", "--out", str(tmp_path / "x.onnx")]) == 2
    assert "--inputs takes 0 (all) to 159" in capsys.readouterr().err
    with pytest.raises(ValueError, match="input_rank must be"):
        D.distill(ensemble, data, seed=0, settings=replace(D.QUICK, n_inputs=12, input_rank="random"))


def test_a_model_of_other_methods_is_distilled_on_their_takes():
    """`livelaban distill --methods`: the takes of each stylisation method the teacher was trained with
    (here `dynamics` alone, on synthetic bases), normalised as the training normalises them."""
    takes = D.arm_takes(1, ("dynamics",))(7)
    assert len(takes) == 4 * 3 * 8  # one performer x factor x level x slot
    for points, start, end in takes[:5]:
        assert points.shape[1:] == (5, 3) and 0 <= start < end <= len(points)
        assert np.isfinite(points[start:end]).all()
    assert D.arm_takes(1, ("dynamics",))(7)[3][0].tobytes() == takes[3][0].tobytes()  # seeded


SERVE = ROOT.parent / "shared" / "data" / "c3d" / "ktk_kinematics_tennis_serve.c3d"


def test_distilled_mode_has_a_leg_model_and_every_limb_votes():
    """`model.mode: distilled` with the default limbs loads the shipped leg student beside the arm's, and a
    whole-body file is segmented with all four limbs voting."""
    models = load_model(DISTILLED, limb="leg"), load_model(DISTILLED)
    leg, arm = models
    assert leg.mode == arm.mode == "distilled" and leg.meta["limb"] == "leg" and leg.shifts.tolist() == [[0, 0]]
    assert leg.source.endswith("effort-leg-distilled.onnx (shipped)")
    report = json.loads((ROOT / "livelaban" / "models" / "effort-leg-distilled-report.json").read_text())
    assert report["limb"] == "leg" and report["teacher"]["n_variants"] == 121
    for held in report["agreement"]["held_out"]:  # the student against the leg ensemble on unseen sessions
        assert held["vote_agreement"] >= 0.8 and held["n"] > 60_000
    if not SERVE.exists():
        pytest.skip(f"the shared recordings are not at {SERVE.parent}")
    pipe, events = run_offline(f"replay:{SERVE}?speed=0", DISTILLED, {"arm": arm, "leg": leg})
    (chain,) = pipe.chains.values()
    assert [v.name for v in chain.segmenter.voters] == ["right_arm", "left_arm", "right_leg", "left_leg"]
    assert sum(isinstance(e, Boundary) and e.status == "final" for e in events) >= 3


def test_folding_a_one_variant_model_keeps_its_numbers_and_every_shipped_student_is_folded():
    """`train/fold.py`: the projection and the first layer as one MatMul give the same first-layer rows and
    ratings (float rounding apart) on real feature rows; an ensemble is refused; the shipped students are
    folded (what `livelaban distill` now writes)."""
    from livelaban.train.export import tiny_ensemble
    from livelaban.train.fold import fold_single_variant

    data = tiny_ensemble(40, n_variants=1, seed=3)
    plain, folded = EffortModel.from_bytes(data), EffortModel.from_bytes(fold_single_variant(data))
    assert (plain.meta["layout"], folded.meta["layout"]) == ("hidden", "folded")
    points = model_points(read_recording(ROOT / "replay" / "demo.c3d"), Config())
    sc = IncrementalScorer(model=plain)
    fs = FeatureStream(select=plain.feature_index, min_len=sc.feature_min_len, max_len=sc.feature_max_len)
    rows = np.concatenate([r for p in points[:200] for _, r in fs.process(p)])
    rows = rows[np.isfinite(rows).all(axis=1)]
    assert len(rows) > 10_000
    a, b = plain.prepare(rows), folded.prepare(rows)
    np.testing.assert_allclose(b, a, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(folded.rate_prepared(b[:500]), plain.rate_prepared(a[:500]), atol=1e-5)
    assert np.abs(plain.rate_prepared(a[:500]) - plain.rate_prepared(a[500:1000])).max() > 0.01  # not constant
    with pytest.raises(ValueError, match="boundary variants"):
        fold_single_variant(tiny_ensemble(40, n_variants=9))
    for name in ("effort-distilled", "effort-leg-distilled", "effort-rating"):
        shipped = EffortModel.load(ROOT / "livelaban" / "models" / f"{name}.onnx")
        assert shipped.meta["layout"] == "folded" and shipped.n_variants == 1, name
