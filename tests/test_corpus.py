"""The seeded corpus is what it claims: the paper's design, exact boundaries, a real arm, and Effort that the
Larboulette & Gibet descriptors can see, in the order LMA gives, for every primitive."""

import dataclasses

import numpy as np
import pytest

from livelaban.capture.frame import MODEL_POINTS
from livelaban.effort import kinematics
from livelaban.effort.descriptors import descriptors
from livelaban.errors import LivelabanError
from livelaban.train.corpus import (
    MAX_STROKE,
    MIN_STROKE,
    PRIMITIVES,
    Take,
    emote_parameters,
    generate_corpus,
    perform,
    sample_efforts,
    sample_performer,
)

N_PERFORMERS = 8
SPACE, TIME, WEIGHT, FLOW = range(4)
IND, NEU, CON = range(3)


@pytest.fixture(scope="module")
def corpus() -> list[Take]:
    return generate_corpus(seed=7, n_performers=N_PERFORMERS)


@pytest.fixture(scope="module")
def table(corpus) -> dict[tuple[int, int, int], dict[str, float]]:
    """(factor, primitive, level) -> descriptor means over the performers."""
    rows: dict[tuple[int, int, int], list[dict[str, float]]] = {}
    for tk in corpus:
        rows.setdefault((tk.factor, tk.primitive, tk.level), []).append(
            descriptors(tk.points, tk.stroke_start, tk.stroke_end)
        )
    return {k: {n: float(np.mean([d[n] for d in v])) for n in v[0]} for k, v in rows.items()}


def _levels(table, factor, name):
    return np.array([[table[(factor, k, lv)][name] for lv in range(3)] for k in range(len(PRIMITIVES))])


def test_design_is_the_papers(corpus):
    assert len(PRIMITIVES) == 12 and len(set(PRIMITIVES)) == 12
    assert len(corpus) == N_PERFORMERS * 12 * 4 * 3
    cells = {(tk.performer, tk.primitive, tk.factor, tk.level) for tk in corpus}
    assert len(cells) == len(corpus)
    for tk in corpus:
        n = tk.points.shape[0]
        assert tk.points.dtype == np.float32 and tk.points.shape == (n, len(MODEL_POINTS), 3)
        assert np.isfinite(tk.points).all()
        assert 17 <= tk.stroke_start <= 27 and 17 <= n - 1 - tk.stroke_end <= 27
        # boundaries moved by +-10 (error and variant shift) keep complete kinematics rows: no clipping
        assert tk.stroke_start - 10 >= kinematics.BACK - 1 and tk.stroke_end + 10 <= n - kinematics.LAG - 1
        assert MIN_STROKE <= tk.stroke_end - tk.stroke_start <= MAX_STROKE
        np.testing.assert_allclose(tk.points[:, 4], tk.points[:, :3].mean(axis=1), atol=1e-6)
        lo, hi = ((-1.0, -0.6), (-0.15, 0.15), (0.6, 1.0))[tk.level]
        assert lo <= tk.efforts[tk.factor] <= hi
        others = np.delete(tk.efforts, tk.factor)
        assert np.all(np.abs(others) <= 0.15)


def test_same_seed_same_corpus_other_seed_differs():
    a = generate_corpus(seed=3, n_performers=1)
    b = generate_corpus(seed=3, n_performers=1)
    c = generate_corpus(seed=4, n_performers=1)
    for x, y in zip(a, b):
        assert np.array_equal(x.points, y.points) and np.array_equal(x.efforts, y.efforts)
        assert (x.stroke_start, x.stroke_end) == (y.stroke_start, y.stroke_end)
    assert not any(x.points.shape == z.points.shape and np.allclose(x.points, z.points) for x, z in zip(a, c))
    # more performers: the first performer's takes do not change
    d = generate_corpus(seed=3, n_performers=2)
    assert all(np.array_equal(x.points, y.points) for x, y in zip(a, d[: len(a)]))


def test_world_pose_is_random_so_normalisation_has_work(corpus):
    yaw = []
    for tk in corpus[::7]:
        d = tk.points[0, 2] - tk.points[0, 3]  # shoulder - sternum points right in the body frame
        yaw.append(np.degrees(np.arctan2(-d[2], d[0])))
    assert np.ptp(yaw) > 50.0 and np.abs(yaw).max() <= 45.0 + 1.0  # yaw spread over +-45 degrees
    heights = [tk.points[0, 3, 1] for tk in corpus[::7]]
    assert 1.0 < min(heights) and max(heights) < 1.7  # Y-up, sternum at chest height, metres
    floor = np.array([tk.points[0, 3, [0, 2]] for tk in corpus[::7]])
    assert np.ptp(floor, axis=0).min() > 0.5


def test_bones_are_rigid_and_the_elbow_solves_the_ik():
    rng = np.random.default_rng(11)
    for i in range(3):
        perf = sample_performer(rng, index=i)
        quiet = dataclasses.replace(perf, marker_noise_m=0.0)
        sigma = perf.marker_noise_m
        for k in range(len(PRIMITIVES)):
            for f in range(4):
                seed = [i, k, f]
                eff = sample_efforts(f, 2 if k % 2 else 0, np.random.default_rng(seed))
                for p, tol_mean, tol_std in ((quiet, 1e-5, 1e-5), (perf, 1.5 * sigma, 2.0 * sigma)):
                    tk = perform(k, eff, p, np.random.default_rng(seed))
                    w, e, s = (tk.points[:, j].astype(np.float64) for j in range(3))
                    upper = np.linalg.norm(s - e, axis=1)
                    fore = np.linalg.norm(e - w, axis=1)
                    assert abs(upper.mean() - p.upper_arm_m) < tol_mean + 1e-6
                    assert abs(fore.mean() - p.forearm_m) < tol_mean + 1e-6
                    assert upper.std() < tol_std + 1e-6 and fore.std() < tol_std + 1e-6
                    # the shoulder rides on the sternum (lean, shoulder drop or lift: a few cm at most)
                    girdle = np.linalg.norm(s - tk.points[:, 3], axis=1) - np.linalg.norm(p.shoulder_m)
                    assert np.abs(girdle).max() < 0.03


def test_the_stroke_boundaries_are_exact():
    perf = dataclasses.replace(sample_performer(np.random.default_rng(5)), marker_noise_m=0.0)
    for k in range(len(PRIMITIVES)):
        for f in range(4):
            for lv in range(3):
                rng = np.random.default_rng([k, f, lv])
                tk = perform(k, sample_efforts(f, lv, rng), perf, rng, factor=f, level=lv)
                w = tk.points[:, 0].astype(np.float64)
                s, e = tk.stroke_start, tk.stroke_end
                # still before s and after e (postural sway only, < 1 mm per frame), moving in between
                rest = np.concatenate([np.diff(w[: s + 1], axis=0), np.diff(w[e:], axis=0)])
                assert np.linalg.norm(rest, axis=1).max() < 1e-3
                inside = np.linalg.norm(np.diff(w[s : e + 1], axis=0), axis=1)
                # ease in and out: speed 0 at s and e (a wind-up or a sudden stop takes a few frames)
                assert inside[0] < 0.3 * inside.max() and inside[-1] < 0.3 * inside.max()
                assert inside.max() > 5e-3
                assert (inside > 1e-3).mean() > 0.6


def test_perform_labels_and_checks():
    perf = sample_performer(np.random.default_rng(0))
    rng = np.random.default_rng(1)
    tk = perform("sagittal_arc", [0.05, -0.9, 0.1, 0.0], perf, rng)
    assert (tk.primitive, tk.factor, tk.level) == (PRIMITIVES.index("sagittal_arc"), TIME, IND)
    with pytest.raises(LivelabanError, match="unknown primitive"):
        perform("pirouette", [0, 0, 0, 0], perf, rng)
    with pytest.raises(LivelabanError, match=r"in \[-1, 1\]"):
        perform(0, [0, 1.5, 0, 0], perf, rng)
    with pytest.raises(LivelabanError, match="0..11"):
        perform(12, [0, 0, 0, 0], perf, rng)


def test_emote_parameters_follow_the_published_constants():
    strong = emote_parameters([0, 0, 1, 0])
    assert strong["ti"] == pytest.approx(0.9) and strong["v0"] == pytest.approx(0.1)
    assert strong["kappa"] == pytest.approx(2.5)
    light = emote_parameters([0, 0, -1, 0])
    assert light["ti"] == pytest.approx(0.1) and light["v1"] == pytest.approx(0.03)
    assert emote_parameters([0, 0, -1, 1])["ti"] == pytest.approx(0.9)  # bound + light: late (Floating)
    assert emote_parameters([1, 0, 0, 0])["tension"] == 1.0
    assert emote_parameters([-1, 0, 0, 0])["tension"] == -1.0
    assert emote_parameters([-1, 0, 0, -1])["tension"] == 0.0  # indirect + free: T = -ind + min(ind, fre)
    assert emote_parameters([0, 1, 0, 0])["texp"] == pytest.approx(3.0)
    assert emote_parameters([0, 0, 0, -1])["texp"] == pytest.approx(0.6)
    assert emote_parameters([0, 0, 0, -1])["v1"] == pytest.approx(0.2)


def test_space_indirect_longer_path_than_neutral_than_direct(table):
    m = _levels(table, SPACE, "space_path_ratio")
    assert np.all(m[:, IND] > m[:, NEU]) and np.all(m[:, NEU] > m[:, CON]), m
    assert np.all(m[:, CON] >= 1.0)
    assert np.all(m[:, IND] / m[:, CON] > 1.1)


def test_time_sudden_accelerates_more_than_neutral_than_sustained(table):
    m = _levels(table, TIME, "time_mean_acceleration")
    assert np.all(m[:, CON] > 2.0 * m[:, NEU]) and np.all(m[:, NEU] > 1.3 * m[:, IND]), m


def test_weight_strong_peak_energy_above_neutral_above_light(table):
    m = _levels(table, WEIGHT, "weight_peak_kinetic")
    assert np.all(m[:, CON] > 1.5 * m[:, NEU]) and np.all(m[:, NEU] > 1.1 * m[:, IND]), m


def test_flow_bound_is_less_smooth_and_stops_and_goes(table):
    ldj = _levels(table, FLOW, "flow_log_dimensionless_jerk")
    assert np.all(ldj[:, CON] < ldj[:, IND] - 0.3) and np.all(ldj[:, CON] < ldj[:, NEU] - 0.3), ldj
    minima = _levels(table, FLOW, "flow_speed_minima_hz")
    assert np.all(minima[:, CON] > minima[:, IND] + 0.8) and np.all(minima[:, CON] > minima[:, NEU] + 0.8)
    # free vs neutral is deliberately not asserted: both are smooth (docs/model.md, "Corpus")


def test_corpus_holds_every_performer_primitive_factor_level():
    # Its speed is measured where speed belongs, not asserted here: `livelaban train` prints each stage's time.
    takes = generate_corpus(seed=1, n_performers=3)
    assert len(takes) == 432
    assert {(t.performer, t.primitive, t.factor, t.level) for t in takes} == {
        (p, k, f, lv) for p in range(3) for k in range(12) for f in range(4) for lv in range(3)}
