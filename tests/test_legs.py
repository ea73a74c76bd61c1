"""The seeded leg corpus and leg sessions are what they claim: the arm corpus's design, a real leg (constant
thigh and shank, a standing foot on the floor), Effort that the Larboulette & Gibet descriptors see in LMA's
order, flowing sessions without holds, and a leg model that trains and loads."""

import numpy as np
import pytest

from livelaban.capture.normalize import normalize_offline
from livelaban.effort.descriptors import descriptors
from livelaban.effort.model import EffortModel
from livelaban.errors import LivelabanError
from livelaban.train.leg_session import generate_leg_session, leg_session_points
from livelaban.train.leg_stroke import LEG_PRIMITIVES, sample_leg_performer
from livelaban.train.legs import generate_leg_corpus, perform_leg
from livelaban.train.pipeline import train
from livelaban.train.session import transitions

SPACE, TIME, WEIGHT, FLOW = range(4)
N_PERFORMERS = 6
STANDING = ("squat", "weight_shift")  # the foot never leaves the floor
STEPS = ("step_forward", "step_sideways", "step_backward", "jump_forward")  # the foot travels


@pytest.fixture(scope="module")
def corpus():
    return generate_leg_corpus(seed=7, n_performers=N_PERFORMERS)


@pytest.fixture(scope="module")
def table(corpus):
    """(factor, primitive, level) -> descriptor means over the performers: Space on the world points (the foot's
    path against its chord), the others in the leg's normalised frame (what the nets see)."""
    rows: dict = {}
    for tk in corpus:
        world = descriptors(tk.points, tk.stroke_start, tk.stroke_end)
        local = descriptors(normalize_offline(tk.points.astype(np.float64), up_axis="y"), tk.stroke_start,
                            tk.stroke_end)
        rows.setdefault((tk.factor, tk.primitive, tk.level), []).append({**local, "world_path": world["space_path_ratio"]})
    return {k: {n: float(np.mean([d[n] for d in v])) for n in v[0]} for k, v in rows.items()}


def _levels(table, factor, name, primitives=LEG_PRIMITIVES):
    return np.array([[table[(factor, LEG_PRIMITIVES.index(p), lv)][name] for lv in range(3)] for p in primitives])


def test_design_and_boundaries(corpus):
    assert len(LEG_PRIMITIVES) == 10
    assert len(corpus) == N_PERFORMERS * 10 * 4 * 3
    assert len({(tk.performer, tk.primitive, tk.factor, tk.level) for tk in corpus}) == len(corpus)
    lengths = np.array([tk.stroke_end - tk.stroke_start for tk in corpus])
    assert lengths.min() >= 24 and lengths.max() <= 96
    for tk in corpus:
        n = tk.points.shape[0]
        assert tk.points.dtype == np.float32 and tk.points.shape == (n, 5, 3) and np.isfinite(tk.points).all()
        assert 17 <= tk.stroke_start <= 27 and 17 <= n - 1 - tk.stroke_end <= 27
    # Time moves the duration: sustained strokes last longer than neutral ones, sudden ones shorter
    by_level = [np.median([tk.stroke_end - tk.stroke_start for tk in corpus if tk.factor == TIME and tk.level == lv])
                for lv in range(3)]
    assert by_level[0] > 1.4 * by_level[1] and by_level[2] < 0.8 * by_level[1]


def test_seeded_and_prefix_stable():
    a = generate_leg_corpus(seed=3, n_performers=1)
    b = generate_leg_corpus(seed=3, n_performers=2)
    c = generate_leg_corpus(seed=4, n_performers=1)
    assert all(np.array_equal(x.points, y.points) for x, y in zip(a, b[: len(a)]))
    assert not np.array_equal(a[0].points, c[0].points)
    with pytest.raises(LivelabanError, match="n_performers"):
        generate_leg_corpus(seed=0, n_performers=0)
    with pytest.raises(LivelabanError, match="unknown leg primitive"):
        perform_leg("moonwalk", np.zeros(4), sample_leg_performer(np.random.default_rng(0)), np.random.default_rng(0))


@pytest.mark.parametrize("name", LEG_PRIMITIVES)
def test_rows_are_a_real_right_leg(name):
    perf = sample_leg_performer(np.random.default_rng(11), index=0)
    for efforts in ([0.0, 0.9, 0.0, 0.0], [-0.9, 0.0, 0.0, 0.0], [0.0, 0.0, 0.9, 0.0], [0.0, 0.0, 0.0, 0.9],
                    [0.0, 0.0, 0.0, -0.9]):
        tk = perform_leg(name, efforts, perf, np.random.default_rng(5), noise_m=0.0)
        p = tk.points.astype(np.float64)
        ankle, knee, hip, pelvis, centroid = (p[:, j] for j in range(5))
        np.testing.assert_allclose(np.linalg.norm(hip - knee, axis=1), perf.thigh_m, atol=1e-5)
        np.testing.assert_allclose(np.linalg.norm(knee - ankle, axis=1), perf.shank_m, atol=1e-5)
        np.testing.assert_allclose(centroid, p[:, :3].mean(axis=1), atol=1e-6)
        # the hip sits the pelvis's half width to the side, level with it
        np.testing.assert_allclose(np.linalg.norm(hip - pelvis, axis=1), perf.hip_half_width_m, atol=1e-5)
        np.testing.assert_allclose(hip[:, 1], pelvis[:, 1], atol=1e-6)
        # the floor is y = 0: the ankle never goes below its standing height, and stands there at both ends
        assert ankle[:, 1].min() >= perf.ankle_height_m - 1e-5
        for k in (0, tk.stroke_start, tk.stroke_end, len(p) - 1):
            assert ankle[k, 1] == pytest.approx(perf.ankle_height_m, abs=1e-5)
        if name in STANDING:  # the standing foot does not move at all while the pelvis does
            assert np.ptp(ankle, axis=0).max() < 1e-5 and np.ptp(pelvis[:, 1]) > 0.01
        # the knee bends forward (in front of the hip-ankle line) and the normaliser gives the leg's frame
        n = normalize_offline(p, up_axis="y")
        assert np.median(n[:, 2, 0]) > 0.05 and abs(np.median(n[:, 2, 1])) < 1e-6  # the hip: right, level
        seg = np.linalg.norm(n[:, 2] - n[:, 1], axis=1) + np.linalg.norm(n[:, 1] - n[:, 0], axis=1)
        np.testing.assert_allclose(seg, 1.0, atol=1e-4)
        mid = 0.5 * (n[:, 2] + n[:, 0])
        assert np.median(n[:, 1, 2] - mid[:, 2]) > 0.0


def test_a_step_moves_foot_and_pelvis_together():
    perf = sample_leg_performer(np.random.default_rng(2))
    tk = perform_leg("step_forward", np.zeros(4), perf, np.random.default_rng(3), noise_m=0.0)
    p = tk.points.astype(np.float64)
    moved = p[-1] - p[0]
    assert np.linalg.norm(moved[0]) > 0.25 * perf.leg_m  # the ankle travelled
    np.testing.assert_allclose(moved[0], moved[3], atol=0.02 * perf.leg_m)  # and the weight went with it
    swing = p[tk.stroke_start : tk.stroke_end + 1, 0, 1]
    assert swing.max() > perf.ankle_height_m + 0.05  # the foot was lifted on the way


def test_space_time_weight_flow_in_lma_order(table):
    space = _levels(table, SPACE, "world_path", STEPS)  # a travelling foot: its path against its chord
    assert np.all(space[:, 0] > space[:, 1]) and np.all(space[:, 1] > space[:, 2])
    time = _levels(table, TIME, "time_mean_acceleration")
    assert np.all(time[:, 2] > 1.3 * time[:, 1]) and np.all(time[:, 1] > 1.1 * time[:, 0])
    weight = _levels(table, WEIGHT, "weight_peak_kinetic")
    assert np.all(weight[:, 2] > 1.2 * weight[:, 1]) and np.all(weight[:, 2] > 1.2 * weight[:, 0])
    flow = _levels(table, FLOW, "flow_speed_minima_hz")  # bound stops and goes
    assert np.all(flow[:, 2] > flow[:, 1]) and np.all(flow[:, 2] > flow[:, 0])
    jerk = _levels(table, FLOW, "flow_log_dimensionless_jerk")  # and is the less smooth, on average
    assert jerk[:, 2].mean() < jerk[:, 1].mean() - 0.2 and jerk[:, 2].mean() < jerk[:, 0].mean() - 0.2


@pytest.mark.parametrize("flowing", [False, True])
def test_sessions_with_holds_and_flowing(flowing):
    points, bounds, strokes = leg_session_points(4, duration_s=30.0, flowing=flowing)
    again, bounds2, _ = leg_session_points(4, duration_s=30.0, flowing=flowing)
    assert np.array_equal(points, again) and bounds == bounds2
    assert points.shape == (901, 5, 3) and np.isfinite(points).all()
    starts, ends = np.array(bounds[0::2]), np.array(bounds[1::2])
    assert [s["start"] for s in strokes] == starts.tolist() and len(strokes) >= 8
    assert np.all((ends - starts >= 20) & (ends - starts <= 100))
    gaps = starts[1:] - ends[:-1]
    world, _, _ = generate_leg_session(seed=4, duration_s=30.0, flowing=flowing, marker_noise_m=0.0)
    speed = np.linalg.norm(np.diff(world[:, :4].astype(np.float64), axis=0), axis=2).sum(axis=1) * 30.0
    at = speed[np.array(transitions(bounds)[1:-1])]
    if flowing:  # no hold: the next stroke starts before the previous one ends, and the leg keeps moving
        assert np.all((gaps >= -8) & (gaps <= -2))
        assert np.median(at) > 0.1 and np.mean(at < 0.02) < 0.2
    else:
        assert np.all((gaps >= 6) & (gaps <= 15))
        assert np.median(at) < 0.03
    leg = np.linalg.norm(world[:, 2] - world[:, 1], axis=1)
    assert np.ptp(leg) < 1e-5


def test_quick_leg_training_gives_a_leg_model(tmp_path):
    result = train(seed=0, quick=True, limb="leg")
    path = tmp_path / "leg.onnx"
    path.write_bytes(result.model)
    model = EffortModel.load(path)
    assert model.n_variants == 9 and model.rate_hz == 30.0
    assert model.meta["limb"] == "leg" and len(model.shifts) == 9
    rep = result.report
    assert rep["limb"] == "leg" and rep["n_takes"] == 3 * 10 * 4 * 3
    assert {c["flowing"] for c in rep["check_sessions"]} == {False, True}
    assert set(rep["check_auc"]) == {"holds", "flowing"} and all(0.0 <= v <= 1.0 for v in rep["check_auc"].values())
    assert rep["accuracy"]["average"]["variant_train"] > 0.5
    with pytest.raises(ValueError, match="limb"):
        train(seed=0, quick=True, limb="tail")
