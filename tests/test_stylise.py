"""The stylisation methods besides EMOTE (`livelaban.train.stylise`): each reaches every Effort factor, as the
Larboulette & Gibet descriptors read it, on synthetic and on real base motions, and their takes keep the
corpus's contract."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from livelaban.effort.descriptors import descriptors
from livelaban.errors import LivelabanError
from livelaban.train.body import sample_performer
from livelaban.train.corpus import REST_MIN, sample_efforts
from livelaban.train.stroke import MAX_STROKE, MIN_STROKE
from livelaban.train.stylise import METHODS, NEW_METHODS, generate_styled, stylise, synthetic_base

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
COLUMNS = ("space_path_ratio", "time_mean_acceleration", "weight_peak_kinetic", "flow_log_dimensionless_jerk",
           "flow_speed_minima_hz")


def _table(method: str, bases) -> dict[tuple[int, int], np.ndarray]:
    """Median descriptors per (factor, level) over 2 performers x the bases x 4 factors x 3 levels."""
    rows: dict[tuple[int, int], list] = {}
    for i in range(2):
        performer = sample_performer(np.random.default_rng([7, i]), index=i)
        for b, base in enumerate(bases(performer)):
            for f in range(4):
                for lv in range(3):
                    rng = np.random.default_rng([7, i, b, f, lv])
                    tk = stylise(method, base, sample_efforts(f, lv, rng), performer, rng, factor=f, level=lv)
                    d = descriptors(tk.points, tk.stroke_start, tk.stroke_end)
                    rows.setdefault((f, lv), []).append([d[c] for c in COLUMNS])
    return {k: np.median(v, axis=0) for k, v in rows.items()}


def _synthetic(performer):
    return [synthetic_base(k, performer, np.random.default_rng([7, performer.index, k])) for k in range(0, 12, 2)]


@pytest.fixture(scope="module", params=NEW_METHODS)
def synthetic_table(request):
    return request.param, _table(request.param, _synthetic)


def _assert_poles(t: dict, method: str, ldj_margin: float = 0.15) -> None:
    sp, ti, we, fl, mn = range(5)
    # Space: the path is wound (indirect) or pulled straight (direct)
    assert t[0, 0][sp] > 1.04 * t[0, 1][sp] > 1.04 * t[0, 2][sp], method
    # Time: sudden accelerates more than twice as much as neutral, sustained less
    assert t[1, 2][ti] > 2.0 * t[1, 1][ti] > 2.0 * 1.3 * t[1, 0][ti], method
    # Weight: peak kinetic energy rises from light to strong
    assert t[2, 2][we] > 1.05 * t[2, 1][we] > 1.05 * 1.1 * t[2, 0][we], method
    # Flow: bound is less smooth by log dimensionless jerk and stops and goes
    assert t[3, 2][fl] < min(t[3, 1][fl], t[3, 0][fl]) - ldj_margin, method
    assert t[3, 2][mn] > t[3, 1][mn] + 0.5, method


def test_each_method_reaches_every_factor_on_synthetic_bases(synthetic_table):
    method, t = synthetic_table
    _assert_poles(t, method)


@pytest.mark.skipif(not DATA.is_dir(), reason=f"the shared real recordings are not at {DATA}")
@pytest.mark.parametrize("method", NEW_METHODS)
def test_each_method_reaches_every_factor_on_real_bases(method):
    from livelaban.train.realdata import real_arms, real_bases

    real = [b.points for b in real_bases(real_arms(DATA))][::6]
    assert len(real) >= 10
    # real pieces carry their own small corrections, so a smooth rendering of them is less smooth than a
    # synthetic stroke's, and bound's LDJ margin is smaller (0.1 for warp, 0.6 for dynamics)
    _assert_poles(_table(method, lambda performer: real), method, ldj_margin=0.05)


def test_a_styled_take_keeps_the_corpus_contract():
    performer = sample_performer(np.random.default_rng([3, 0]), index=0)
    base = synthetic_base(4, performer, np.random.default_rng(1))
    for method in NEW_METHODS:
        for f in range(4):
            for lv in (0, 2):
                eff = sample_efforts(f, lv, np.random.default_rng([f, lv]))
                tk = stylise(method, base, eff, performer, np.random.default_rng([f, lv, 2]), factor=f, level=lv)
                again = stylise(method, base, eff, performer, np.random.default_rng([f, lv, 2]), factor=f, level=lv)
                assert np.array_equal(tk.points, again.points)
                assert tk.points.shape[1:] == (5, 3) and np.isfinite(tk.points).all()
                assert MIN_STROKE <= tk.stroke_end - tk.stroke_start <= MAX_STROKE
                assert tk.stroke_start >= REST_MIN and len(tk.points) - 1 - tk.stroke_end >= REST_MIN
                assert (tk.method, tk.factor, tk.level) == (method, f, lv)
                # still before and after the stroke (marker noise and the ~3 mm sway only)
                rest = np.concatenate([tk.points[: tk.stroke_start, 0], tk.points[tk.stroke_end + 1:, 0]])
                before, after = tk.points[: tk.stroke_start, 0], tk.points[tk.stroke_end + 1:, 0]
                assert np.ptp(before, axis=0).max() < 0.03 and np.ptp(after, axis=0).max() < 0.03, (method, f, lv)
                assert len(rest) > 0
                # the arm keeps its lengths (to within the marker noise): upper arm and forearm
                l1 = np.linalg.norm(tk.points[:, 2] - tk.points[:, 1], axis=1)
                l2 = np.linalg.norm(tk.points[:, 1] - tk.points[:, 0], axis=1)
                assert np.ptp(l1) < 0.02 and np.ptp(l2) < 0.02, (method, f, lv)
                assert abs(np.median(l1 + l2) - performer.arm_m) < 0.02


def test_generate_styled_is_seeded_and_covers_the_design():
    takes = generate_styled(seed=2, n_performers=1, slots=1)
    assert len(takes) == len(NEW_METHODS) * 4 * 3
    assert {(t.method, t.factor, t.level) for t in takes} == {(m, f, lv) for m in NEW_METHODS for f in range(4)
                                                               for lv in range(3)}
    again = generate_styled(seed=2, n_performers=1, slots=1)
    assert all(np.array_equal(a.points, b.points) for a, b in zip(takes, again, strict=True))
    assert METHODS[0] == "emote" and set(NEW_METHODS) == set(METHODS[1:])


def test_bad_arguments_are_clear_errors():
    performer = sample_performer(np.random.default_rng(0))
    base = synthetic_base(0, performer, np.random.default_rng(0))
    with pytest.raises(LivelabanError, match="unknown stylisation method"):
        stylise("laban", base, np.zeros(4), performer, np.random.default_rng(0), factor=0, level=1)
    with pytest.raises(LivelabanError, match="a base must be"):
        stylise("warp", base[:3], np.zeros(4), performer, np.random.default_rng(0), factor=0, level=1)
    bad = base.copy()
    bad[5, 0, 0] = np.nan
    with pytest.raises(LivelabanError, match="a base must be"):
        stylise("dynamics", bad, np.zeros(4), performer, np.random.default_rng(0), factor=0, level=1)
    with pytest.raises(LivelabanError, match="methods in"):
        generate_styled(seed=0, n_performers=1, methods=("emote",))
