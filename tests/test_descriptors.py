"""Larboulette & Gibet descriptors on movements whose values are known in closed form."""

import numpy as np
import pytest

from livelaban.effort.descriptors import (
    descriptors,
    flow_log_dimensionless_jerk,
    flow_speed_minima_hz,
    space_path_ratio,
    time_mean_acceleration,
    weight_peak_kinetic,
)
from livelaban.errors import LivelabanError

FPS = 30.0


def _take(traj: np.ndarray, rest: int = 15) -> tuple[np.ndarray, int, int]:
    """[n, 5, 3] points whose wrist follows traj [m, 3] and elbow half of it, with still frames around."""
    traj = np.concatenate([np.repeat(traj[:1], rest, 0), traj, np.repeat(traj[-1:], rest, 0)])
    pts = np.zeros((len(traj), 5, 3))
    pts[:, 0] = traj
    pts[:, 1] = 0.5 * traj + (0.0, -0.3, 0.0)
    return pts, rest, rest + len(traj) - 2 * rest - 1


def _min_jerk(n: int, amplitude: float) -> np.ndarray:
    u = np.linspace(0.0, 1.0, n)
    x = amplitude * (10 * u**3 - 15 * u**4 + 6 * u**5)
    return np.stack([x, np.zeros(n), np.zeros(n)], axis=1)


def test_straight_and_semicircle_path_ratio():
    pts, s, e = _take(_min_jerk(60, 0.4))
    assert space_path_ratio(pts, s, e) == pytest.approx(1.0, abs=1e-3)
    x = np.linspace(0, 1, 90)
    u = np.pi * (10 * x**3 - 15 * x**4 + 6 * x**5)
    semi = 0.3 * np.stack([np.cos(u), np.sin(u), np.zeros_like(u)], axis=1)
    pts, s, e = _take(semi)
    assert space_path_ratio(pts, s, e) == pytest.approx(np.pi / 2, rel=0.01)


def test_constant_speed_and_constant_acceleration():
    # 0.5 m/s along x (elbow at 0.25 m/s): 2/3 * 0.25 + 1/3 * 0.0625 = 0.1875 m^2/s^2
    t = np.arange(60) / FPS
    ramp = np.stack([0.5 * t, 0 * t, 0 * t], axis=1)
    pts = np.zeros((60, 5, 3))
    pts[:, 0], pts[:, 1] = ramp, 0.5 * ramp
    assert weight_peak_kinetic(pts, 20, 40) == pytest.approx(2 / 3 * 0.25 + 1 / 3 * 0.0625, rel=1e-3)
    # 2 m/s^2 at the wrist, 1 m/s^2 at the elbow: 2/3 * 2 + 1/3 * 1
    para = np.stack([0.5 * 2.0 * t**2, 0 * t, 0 * t], axis=1)
    pts[:, 0], pts[:, 1] = para, 0.5 * para
    assert time_mean_acceleration(pts, 20, 40) == pytest.approx(5 / 3, rel=1e-3)


def test_min_jerk_log_dimensionless_jerk():
    # min-jerk: v_peak = 1.875 A/D and int j^2 dt = 720 A^2 / D^5, so LDJ = -ln(720 / 1.875^2) = -5.32
    # (the 6 Hz filter and the finite differences round off the jerk's steps at both ends: about +0.1)
    pts, s, e = _take(_min_jerk(61, 0.4))
    assert flow_log_dimensionless_jerk(pts, s, e) == pytest.approx(-np.log(720 / 1.875**2), abs=0.15)


def test_stop_and_go_is_less_smooth_and_counted():
    n = 61
    u = np.linspace(0.0, 1.0, n)
    speed = np.sin(np.pi * u) ** 2 * (1.0 - 0.8 * np.sin(np.pi * 6 * u) ** 2)  # 6 dips in 2 s
    x = np.concatenate([[0.0], np.cumsum((speed[1:] + speed[:-1]) / 2)])
    jerky = np.stack([0.4 * x / x[-1], 0 * x, 0 * x], axis=1)
    pts_j, s, e = _take(jerky)
    pts_s, _, _ = _take(_min_jerk(n, 0.4))
    assert flow_log_dimensionless_jerk(pts_j, s, e) < flow_log_dimensionless_jerk(pts_s, s, e) - 1.0
    assert flow_speed_minima_hz(pts_s, s, e) == 0.0
    assert flow_speed_minima_hz(pts_j, s, e) >= 4 / 2.0  # at least 4 of the 5 inner dips survive 6 Hz


def test_descriptors_dict_matches_functions():
    rng = np.random.default_rng(3)
    pts, s, e = _take(_min_jerk(50, 0.3) + rng.normal(0, 0.002, (50, 3)))
    d = descriptors(pts, s, e)
    assert d["space_path_ratio"] == space_path_ratio(pts, s, e)
    assert d["weight_peak_kinetic"] == weight_peak_kinetic(pts, s, e)
    assert d["time_mean_acceleration"] == time_mean_acceleration(pts, s, e)
    assert d["flow_log_dimensionless_jerk"] == flow_log_dimensionless_jerk(pts, s, e)
    assert d["flow_speed_minima_hz"] == flow_speed_minima_hz(pts, s, e)


def test_bad_input_is_a_clear_error():
    pts, s, e = _take(_min_jerk(40, 0.3))
    with pytest.raises(LivelabanError, match="0 <= s < e"):
        space_path_ratio(pts, e, s)
    with pytest.raises(LivelabanError, match="shape"):
        descriptors(pts[:, 0], s, e)
    pts[s + 3, 0, 1] = np.nan
    with pytest.raises(LivelabanError, match="NaN"):
        weight_peak_kinetic(pts, s, e)
