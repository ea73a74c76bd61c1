import json

import numpy as np
import pytest

from livelaban.cli import main
from livelaban.effort.model import EffortModel
from livelaban.train.mlp import MLP, init_mlp
from livelaban.train.pipeline import QUICK, TrainSettings, split_performers
from livelaban.train.selection import (
    balanced_accuracy,
    hidden_size,
    pca_components,
    select_factor,
)
from livelaban.train.threads import blas_threads, one_blas_thread


def test_split_holds_out_whole_performers():
    performers = np.repeat(np.arange(8), 5)
    train, val, test = split_performers(performers, seed=0, test_fraction=0.25, n_val=2)
    assert not np.any(train & test) and np.all(train | test) and np.all(train[val])
    assert len(set(performers[test])) == 2 and len(set(performers[val])) == 2
    assert set(performers[test]).isdisjoint(performers[train])
    with pytest.raises(ValueError, match="cannot give"):
        split_performers(np.arange(2), seed=0, test_fraction=0.5, n_val=1)


def test_balanced_accuracy_does_not_reward_the_majority_class():
    labels = np.array([1] * 8 + [0, 2])
    assert balanced_accuracy(np.ones(10, int), labels) == pytest.approx(1 / 3)
    assert balanced_accuracy(labels, labels) == 1.0


def test_pca_keeps_95_percent_and_whitens():
    rng = np.random.default_rng(0)
    z = rng.normal(size=(500, 3)) @ rng.normal(size=(3, 10)) + 0.01 * rng.normal(size=(500, 10))
    comp = pca_components(z, 0.95)
    assert comp.shape[0] == 10 and comp.shape[1] <= 3
    proj = (z - z.mean(0)) @ comp
    np.testing.assert_allclose(np.cov(proj.T), np.eye(comp.shape[1]), atol=1e-8)


def test_hidden_size_counts_independent_hidden_units():
    rng = np.random.default_rng(1)
    base = rng.normal(size=(2, 12))  # 6 hidden units, only 2 weight directions
    w1 = (rng.normal(size=(6, 2)) @ base).T[None]
    net = MLP(w1, np.zeros((1, 6)), np.zeros((1, 6, 3)), np.zeros((1, 3)))
    n, frac = hidden_size(net, 0.95)
    assert n <= 2 and frac[-1] == pytest.approx(1.0)
    n_rand, _ = hidden_size(init_mlp(1, 12, 6, seed=0), 0.95)
    assert n_rand >= 4


def test_selection_finds_the_informative_features_and_a_curve_apex():
    rng = np.random.default_rng(2)
    x = rng.normal(size=(360, 60))
    informative = [7, 40, 55]
    score = x[:, informative] @ np.array([1.0, -0.9, 0.8])
    labels = np.digitize(score, np.quantile(score, [1 / 3, 2 / 3]))
    performers = np.repeat(np.arange(6), 60)
    train, val, _ = split_performers(performers, seed=0, test_fraction=0.2, n_val=1)
    s = TrainSettings(saliency_restarts=3, curve_counts=(3, 10, 30, 60), curve_restarts=1, saliency_iter=100,
                      curve_iter=150)
    cols, rep = select_factor(x, labels, train & ~val, val, settings=s, seed=0)
    assert set(cols[:3]) == set(informative)
    assert rep.curve_counts == [3, 10, 30, 60] and len(rep.curve_accuracy) == 4
    assert rep.n_inputs in (3, 10)  # the apex: more noise inputs only hurt
    assert rep.curve_accuracy[0] > 0.8 and rep.curve_accuracy[0] > rep.curve_accuracy[-1] + 0.05


@pytest.fixture(scope="module")
def quick_runs(tmp_path_factory):
    """Two quick trainings of seed 0: a.onnx, and the default output of a run in the folder itself, which also
    distils its ensemble into a rating model (`--rating r.onnx`, the three methods by default)."""
    import os

    d = tmp_path_factory.mktemp("train")
    methods = ["--methods", "emote,warp,dynamics"]
    assert main(["train", "--quick", "--seed", "0", *methods, "-o", str(d / "a.onnx")]) == 0
    here = os.getcwd()
    os.chdir(d)  # the default output is the working directory
    try:
        assert main(["train", "--quick", "--seed", "0", "--rating", "r.onnx"]) == 0
    finally:
        os.chdir(here)
    return d


def test_quick_training_is_deterministic(quick_runs):
    a = EffortModel.load(quick_runs / "a.onnx")
    b = EffortModel.load(quick_runs / "effort-quick.onnx")
    assert a.feature_names == b.feature_names and np.array_equal(a.shifts, b.shifts)
    x = np.random.default_rng(0).normal(size=(20, a.n_variants, len(a.feature_index))).astype(np.float32)
    assert np.abs(a.rate(x) - b.rate(x)).max() <= 1e-5


def test_train_rating_distils_the_ensemble_it_trained(quick_runs, capsys):
    """`livelaban train --rating OUT`: the three methods' ensemble, then its student on their takes, named by
    its teacher's file name and sha256 (the shipped rating model's one command, decision 37)."""
    import hashlib

    teacher = (quick_runs / "effort-quick.onnx").read_bytes()
    rating = EffortModel.load(quick_runs / "r.onnx")
    assert (rating.mode, rating.limb, rating.meta["methods"]) == ("distilled", "arm", ["emote", "warp", "dynamics"])
    assert rating.meta["teacher"] == {"source": "effort-quick.onnx", "sha256": hashlib.sha256(teacher).hexdigest(),
                                      "n_variants": EffortModel.from_bytes(teacher).n_variants, "seed": 0}
    assert json.loads((quick_runs / "effort-quick-report.json").read_text())["methods"]["warp"] > 0
    assert main(["train", "--quick", "--limb", "leg", "--rating", str(quick_runs / "x.onnx")]) == 2
    assert "no leg rating model" in capsys.readouterr().err


def test_one_blas_thread_holds_for_the_call_and_is_lifted_after():
    """Training's BLAS runs on one thread (a seed's bytes must not depend on the core count, decision 44), and
    only for the call: the live process keeps its threads."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=2, user_api="blas"):
        inside = one_blas_thread(blas_threads)()
        after = blas_threads()
    assert inside and set(inside.values()) == {1}
    assert set(after) == set(inside) and set(after.values()) == {2}


def test_training_reports_the_blas_threads_it_ran_on(quick_runs):
    """Both quick trainings ran through the CLI on a two-core machine; their reports say one thread each, for
    numpy's and scipy's OpenBLAS alike (the rating model's distillation too)."""
    for name in ("a-report.json", "effort-quick-report.json", "r-report.json"):
        threads = json.loads((quick_runs / name).read_text())["blas_threads"]
        assert len(threads) >= 1 and set(threads.values()) == {1}, (name, threads)


def test_quick_training_report(quick_runs):
    model = EffortModel.load(quick_runs / "a.onnx")
    rep = json.loads((quick_runs / "a-report.json").read_text())
    side = QUICK.max_shift * 2 + 1
    assert model.n_variants == side**2 and model.meta["quick"] is True and model.meta["seed"] == 0
    assert set(rep["accuracy"]) == {"space", "time", "weight", "flow", "average"}
    avg = rep["accuracy"]["average"]
    assert avg["static_train"] > 0.6 and avg["variant_test"] > 0.5  # far above the 1/3 of chance
    for f, fr in rep["factors"].items():
        assert fr["n_inputs"] in fr["curve_counts"] and 1 <= fr["n_pca"] <= fr["n_inputs"]
        assert fr["n_hidden"] >= 1 and len(fr["curve_accuracy"]) == len(fr["curve_counts"])
    rows = rep["n_session_rows"]
    assert rows["miscut"] == QUICK.miscut_sessions * QUICK.miscut_per_session and rows["gestures"] >= 3
    (check,) = rep["check_sessions"]
    assert check["seed"] == 20_000 and check["n_candidates"] > 600
    # the rating ranks well-cut candidates above mis-cut ones better than chance (0.5): 0.526 for the quick
    # model of seed 0 (deterministic, see test_quick_training_is_deterministic; 0.649 before its corpus had the
    # warp and dynamics takes of 3 performers: the full model's is 0.86-0.88, docs/model.md)
    assert 0.52 < check["auc"] <= 1.0
    assert model.meta["accuracy"]["variant_test"] == pytest.approx(avg["variant_test"], abs=1e-4)


def test_training_refuses_an_unknown_mis_cut_factor():
    from dataclasses import replace

    from livelaban.train.pipeline import train

    with pytest.raises(ValueError, match=r"miscut_factors must name factors .* got \('spce',\)"):
        train(settings=replace(QUICK, miscut_factors=("spce",)))


def test_training_never_replaces_the_shipped_model_without_force(quick_runs, capsys):
    import hashlib
    from importlib import resources

    shipped = resources.files("livelaban") / "models" / "effort.onnx"
    before = hashlib.sha256(shipped.read_bytes()).hexdigest()
    assert main(["train", "--quick", "--seed", "0", "-o", str(shipped)]) == 2
    assert "Add --force" in capsys.readouterr().err
    assert hashlib.sha256(shipped.read_bytes()).hexdigest() == before
    # a run without -o wrote ./effort-quick.onnx and its report, not the shipped file
    assert sorted(p.name for p in quick_runs.iterdir()) == ["a-report.json", "a.onnx", "effort-quick-report.json",
                                                            "effort-quick.onnx", "r-report.json", "r.onnx"]
    assert hashlib.sha256(shipped.read_bytes()).hexdigest() == before


def test_training_names_missing_real_recordings_and_unknown_methods(tmp_path, capsys):
    out = str(tmp_path / "m.onnx")
    assert main(["train", "--seed", "0", "--methods", "emote,warp", "--data", str(tmp_path / "nowhere"), "-o", out]) == 2
    err = capsys.readouterr().err
    assert "no real recordings at" in err and "nowhere" in err and "--no-real" in err
    for bad in ("emote,laban", "", "warp,warp"):
        assert main(["train", "--seed", "0", "--methods", bad, "-o", out]) == 2
        assert "--methods takes a comma-separated list of emote, warp, dynamics" in capsys.readouterr().err
    assert not (tmp_path / "m.onnx").exists()


def test_the_report_holds_leave_one_method_out(quick_runs):
    """Every factor's static net scored on each stylisation method with that method left out of training."""
    rep = json.loads((quick_runs / "a-report.json").read_text())
    per_performer = {"emote": 12 * 4 * 3, "warp": 4 * 3 * QUICK.method_slots, "dynamics": 4 * 3 * QUICK.method_slots}
    assert QUICK.methods == ("emote",)  # the shipped recipe; these runs asked for all three
    assert rep["methods"] == {m: QUICK.n_performers * n for m, n in per_performer.items()}
    assert rep["real_bases"] == []  # --quick without --data: synthetic bases only
    lomo = rep["leave_one_method_out"]
    assert set(lomo) == {"space", "time", "weight", "flow"}
    for f, rows in lomo.items():
        assert set(rows) == set(per_performer)
        for m, row in rows.items():
            assert 0.0 <= row["balanced_accuracy"] <= 1.0 and -1.0 <= row["spearman"] <= 1.0
            # trained without method m, on the training performers; scored on the held-out performer's m takes
            assert row["n_test"] == per_performer[m] and row["n_train"] > 0
    # Time is the factor every method reaches most alike: far above chance on the method left out
    assert min(row["spearman"] for row in lomo["time"].values()) > 0.2


def test_a_model_says_what_it_is(quick_runs):
    quick = EffortModel.load(quick_runs / "a.onnx").describe()
    assert "a.onnx" in quick and "QUICK model" in quick and "held-out accuracy 0." in quick
    shipped = EffortModel.load().describe()
    assert shipped.startswith("livelaban/models/effort.onnx (shipped), held-out accuracy 0.90") and "QUICK" not in shipped


def test_arm_flowing_puts_flowing_sessions_into_the_arm_rows(session_calls):
    """`arm_flowing` (`livelaban train --flowing SHARE`): that share of the arm's mis-cut training sessions flow
    (no holds: `session.generate_session(flowing=True)`); 0, the default and the shipped model's, leaves every
    one with holds, generated by the very call of before."""
    from dataclasses import replace

    from livelaban.train import miscut, pipeline
    from livelaban.train.export import shift_grid
    from livelaban.train.session import session_points, transitions
    from livelaban.train.settings import FULL

    assert FULL.arm_flowing == QUICK.arm_flowing == 0.0
    assert not any(pipeline.flows(FULL, i) for i in range(FULL.miscut_sessions))
    for share, want in ((0.25, [3, 7]), (0.5, [1, 3, 5, 7]), (1.0, list(range(8)))):
        assert [i for i in range(8) if pipeline.flows(replace(FULL, arm_flowing=share), i)] == want
    assert [i for i in range(8) if pipeline.flows(FULL, i, "leg")] == [1, 3, 5, 7]  # the leg's rule, unchanged

    calls = session_calls  # (session id, keywords) of each call, still made
    s = replace(QUICK, miscut_sessions=2, miscut_per_session=10)
    shifts, union = shift_grid(1), np.arange(0, 40, 3)

    def expected(sessions):
        xs, ys = [], []
        for i, (points, strokes, meta) in enumerate(sessions):
            x, y = miscut.session_samples(points, transitions(strokes), meta, shifts=shifts, select=union,
                                          rng=np.random.default_rng([0, 4, i]), boundary_error=s.boundary_error,
                                          n_miscut=s.miscut_per_session, gap=s.miscut_gap)
            xs.append(x)
            ys.append(y)
        return np.concatenate(xs, axis=1), np.concatenate(ys)

    sid = pipeline.SESSION_SEEDS
    held = [session_points(sid + i, duration_s=s.session_s) for i in range(2)]
    flowing = session_points(sid + 1, duration_s=s.session_s, flowing=True)
    starts, ends = flowing[1][0::2], flowing[1][1::2]
    assert all(b < e for b, e in zip(starts[1:], ends[:-1]))  # each stroke starts before the previous one ends
    assert all(b > e for b, e in zip(held[1][1][0::2][1:], held[1][1][1::2][:-1]))  # a hold between strokes

    x, y = pipeline._session_rows(s, 0, shifts, union)  # the default: the calls and rows of before
    assert calls == [(sid, {"duration_s": s.session_s}), (sid + 1, {"duration_s": s.session_s})]
    want_x, want_y = expected(held)
    np.testing.assert_array_equal(x, want_x)
    np.testing.assert_array_equal(y, want_y)

    calls.clear()
    x, y = pipeline._session_rows(replace(s, arm_flowing=0.5), 0, shifts, union)  # session 1 flows
    assert calls == [(sid, {"duration_s": s.session_s}), (sid + 1, {"duration_s": s.session_s, "flowing": True})]
    want_x, want_y = expected([held[0], flowing])
    np.testing.assert_array_equal(x, want_x)
    np.testing.assert_array_equal(y, want_y)
    n0 = len(expected(held[:1])[1])  # session 0's rows are the same; session 1's are the flowing session's
    assert not np.array_equal(x[:, n0:], expected(held)[0][:, n0:])


def test_train_flowing_flag(quick_runs, tmp_path, capsys):
    """`livelaban train --flowing 1`: the quick run's one arm session flows, the report says so and checks the
    arm on sessions with holds and flowing apart; without the flag (quick_runs' a.onnx, the same run but for
    it) the report is as before and the model another."""
    out = tmp_path / "f.onnx"
    assert main(["train", "--quick", "--seed", "0", "--methods", "emote,warp,dynamics", "--flowing", "1", "-o",
                 str(out)]) == 0
    rep = json.loads((tmp_path / "f-report.json").read_text())
    assert rep["settings"]["arm_flowing"] == 1.0 and rep["flowing_sessions"] == [0]
    assert [c["flowing"] for c in rep["check_sessions"]] == [False, True] and set(rep["check_auc"]) == {"holds",
                                                                                                       "flowing"}
    default = json.loads((quick_runs / "a-report.json").read_text())
    assert default["settings"]["arm_flowing"] == 0.0
    assert "flowing_sessions" not in default and "check_auc" not in default
    assert all("flowing" not in c for c in default["check_sessions"])
    a, b = EffortModel.load(out), EffortModel.load(quick_runs / "a.onnx")
    x = np.random.default_rng(0).normal(size=(20, a.n_variants, len(a.feature_index))).astype(np.float32)
    assert np.abs(a.rate(x) - b.rate(x)).max() > 1e-3  # other training rows, another model
    for bad in (["--flowing", "1.5"], ["--flowing", "0.5", "--limb", "leg"]):
        assert main(["train", "--quick", *bad, "-o", str(tmp_path / "x.onnx")]) == 2
        assert "--flowing takes the share in [0, 1]" in capsys.readouterr().err
    assert not (tmp_path / "x.onnx").exists()
