import math
from pathlib import Path

import numpy as np
import pytest
from livelaban.drivers.formats import read_recording

from livelaban.capture.markers import MarkerMap
from livelaban.capture.resample import Resampler, bridge_span_s, resample_offline
from livelaban.errors import BadFrame, ConfigError

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


def load_points(rel: str) -> tuple[np.ndarray, np.ndarray, float]:
    """(times_s, mapped [n, 5, 3] points, rate_hz) of a shared recording."""
    path = DATA / rel
    if not path.is_file():
        pytest.skip(f"shared data file {path} is absent")
    rec = read_recording(path)
    times = np.array([rec.time_of(k) for k in range(rec.n_frames)])
    return times, MarkerMap.from_names(rec.marker_names).apply_all(rec.positions), rec.rate_hz


def stream(r: Resampler, times, points):
    """Feed frame by frame; returns the stacked output and, per model frame, the source time it came out."""
    out, when = [], []
    for t, p in zip(times, points):
        got = r.process((t, p))
        out += got
        when += [t] * len(got)
    tail = r.flush()
    out += tail
    when += [math.inf] * len(tail)
    ks = [k for k, _ in out]
    assert ks == list(range(len(ks)))  # consecutive model frames, in order
    return (np.stack([v for _, v in out]) if out else np.empty((0, 5, 3), np.float32)), when


def perturb(times, points, rate, seed):
    """NaN bursts per point (some bridgeable, some not), dropped source frames and timestamp jitter."""
    rng = np.random.default_rng(seed)
    p = points.copy()
    for _ in range(25):
        j, s, n = rng.integers(4), rng.integers(len(p)), rng.integers(1, int(0.5 * rate))
        p[s : s + n, j] = np.nan
    p[:, 4] = np.where(np.isnan(p[:, :3]).any(axis=1), np.nan, p[:, 4])  # as the marker map makes it
    keep = rng.random(len(p)) > 0.05
    keep[rng.integers(len(p)) :][: int(0.4 * rate)] = False  # one long dropout of the whole source
    keep[0] = True
    t = times[keep] + rng.uniform(-0.1, 0.1, keep.sum()) / rate
    return t, p[keep]


FILES = ["c3d/ktk_kinematics_tennis_serve.c3d", "c3d/pyomeca_markers_analogs.c3d",
         "c3d/ktk_kinematics_racing_full.c3d", "bvh/pymo_AV_8Walk_Meredith_HVHA_Rep1.bvh"]  # fmt: skip


@pytest.mark.parametrize("rel", FILES, ids=[f.split("/")[1] for f in FILES])
def test_streaming_equals_offline_on_real_recordings(rel):
    times, pts, rate = load_points(rel)
    for seed in (None, 1, 2):
        t, p = (times, pts) if seed is None else perturb(times, pts, rate, seed)
        r = Resampler(source_rate_hz=rate)
        online, when = stream(r, t, p)
        offline = resample_offline(t, p, source_rate_hz=rate)
        np.testing.assert_array_equal(online, offline)  # NaN where NaN, bit-identical elsewhere
        # frame k is out once a source frame later than its instant + lag model frames has arrived
        due = np.searchsorted(t, t[0] + (np.arange(len(when)) + r.lag) / 30.0, side="right")
        for k, t_out in enumerate(when):
            if due[k] < len(t):
                assert t_out <= t[due[k]], (k, t_out)
        r.reset()
        again, _ = stream(r, t, p)
        np.testing.assert_array_equal(again, online)


def test_frame_count_and_values_at_a_non_integer_rate():
    times, pts, rate = load_points("c3d/ktk_kinematics_racing_full.c3d")
    assert abs(rate - 69.9926) < 1e-3
    out = resample_offline(times, pts, source_rate_hz=rate)
    assert out.shape[0] == math.floor((times[-1] - times[0]) * 30.0) + 1 == 300
    # model frame 7 at 7/30 s lies between source frames 16 and 17; check the arm points by hand
    tau = times[0] + 7 / 30.0
    i = np.searchsorted(times, tau) - 1
    w = (tau - times[i]) / (times[i + 1] - times[i])
    expect = pts[i, :3] + (pts[i + 1, :3] - pts[i, :3]) * w
    np.testing.assert_allclose(out[7, :3], expect, atol=1e-6)


@pytest.mark.parametrize("rate", [30.0, 50.0, 69.99, 120.0, 360.0, 24.0, 10.0])
def test_any_rate_reproduces_smooth_motion(rate):
    # points move along slow sinusoids: linear interpolation at these rates is accurate to ~1e-4 m
    n = int(4 * rate)
    t = 0.37 + np.arange(n) / rate
    base = np.array([[0.5, 0.1, 1.2], [0.4, 0.1, 1.4], [0.2, 0.1, 1.6], [0.0, 0.0, 1.5], [0.0, 0.0, 0.0]])
    pts = base + 0.1 * np.sin(2 * np.pi * 0.5 * t)[:, None, None] * np.array([1.0, 0.5, -0.3])
    pts[:, 4] = pts[:, :3].mean(axis=1)
    pts = pts.astype(np.float32)
    out, _ = stream(Resampler(source_rate_hz=rate), t, pts)
    m = math.floor((t[-1] - t[0]) * 30.0 + 1e-9) + 1
    assert out.shape == (m, 5, 3)
    tau = t[0] + np.arange(m) / 30.0
    truth = base + 0.1 * np.sin(2 * np.pi * 0.5 * tau)[:, None, None] * np.array([1.0, 0.5, -0.3])
    truth[:, 4] = truth[:, :3].mean(axis=1)
    assert np.abs(out - truth).max() < 1e-3 * (60.0 / rate) ** 2 + 1e-5


def _ramp(n, rate):
    t = np.arange(n) / rate
    pts = np.zeros((n, 5, 3), dtype=np.float32)
    pts[:, :4, 0] = t[:, None] * np.array([1.0, 2.0, 3.0, 0.5])
    pts[:, 4] = pts[:, :3].mean(axis=1)
    return t, pts


def test_gap_policy_numbers():
    # 50 Hz, max_gap_s 0.2: up to 10 missing source frames are bridged, 11 are not.
    assert bridge_span_s(0.2, 50.0) == pytest.approx(0.225)
    for missing, bridged in ((10, True), (11, False)):
        t, pts = _ramp(200, 50.0)
        pts[100 : 100 + missing, 0] = np.nan  # the wrist only
        out, _ = stream(Resampler(source_rate_hz=50.0), t, pts)
        tau = np.arange(out.shape[0]) / 30.0
        inside = (tau > t[99] + 1e-9) & (tau < t[100 + missing] - 1e-9)
        assert inside.sum() >= 5
        if bridged:  # a ramp bridged linearly is the ramp
            np.testing.assert_allclose(out[inside, 0, 0], tau[inside], atol=1e-6)
        else:
            assert np.isnan(out[inside, 0]).all() and np.isnan(out[inside, 4]).all()  # centroid follows
            assert not np.isnan(out[~inside]).any()
        assert not np.isnan(out[:, 1:4]).any()  # other points untouched
        np.testing.assert_allclose(out[:, 1, 0], 2 * tau, atol=1e-6)


def test_dropped_source_frames_are_gaps():
    t, pts = _ramp(300, 100.0)
    for drop, bridged in ((20, True), (22, False)):  # 0.2 s and 0.22 s of source frames missing
        keep = np.ones(300, dtype=bool)
        keep[150 : 150 + drop] = False
        out, _ = stream(Resampler(source_rate_hz=100.0), t[keep], pts[keep])
        tau = np.arange(out.shape[0]) / 30.0
        inside = (tau > t[149]) & (tau < t[150 + drop])
        assert np.isnan(out[inside]).all() != bridged
        assert not np.isnan(out[~inside]).any()


def test_no_extrapolation_before_the_first_sample_and_at_the_end():
    t, pts = _ramp(60, 60.0)
    pts[:20, 2] = np.nan  # shoulder missing at the start
    pts[-3:, 0] = np.nan  # wrist missing at the end: flush() settles those as NaN
    r = Resampler(source_rate_hz=60.0)
    out, when = stream(r, t, pts)
    tau = np.arange(out.shape[0]) / 30.0
    assert np.isnan(out[tau < t[20], 2]).all() and not np.isnan(out[tau >= t[20], 2]).any()
    assert np.isnan(out[tau > t[-4], 0]).all() and when[-1] == math.inf
    np.testing.assert_array_equal(out, resample_offline(t, pts, source_rate_hz=60.0))


def test_bad_times_raise_and_leave_the_state_alone():
    t, pts = _ramp(90, 30.0)
    r = Resampler(source_rate_hz=30.0)
    ref, _ = stream(Resampler(source_rate_hz=30.0), t, pts)
    out = []
    for i in range(90):
        out += r.process((t[i], pts[i]))
        if i == 40:
            for bad in (t[i], t[i] - 0.5, math.nan, math.inf, t[i] + 1e5):
                with pytest.raises(BadFrame, match="source time"):
                    r.process((bad, pts[i]))
            with pytest.raises(BadFrame, match=r"points must be \[5, 3\]"):
                r.process((t[i] + 0.001, pts[i, :4]))
    out += r.flush()
    np.testing.assert_array_equal(np.stack([v for _, v in out]), ref)


def test_parameters_are_checked():
    with pytest.raises(ConfigError, match="source_rate_hz must be a finite number > 0, got 0"):
        Resampler(source_rate_hz=0)
    with pytest.raises(ConfigError, match="max_gap_s must be a finite number >= 0, got -1"):
        Resampler(source_rate_hz=50.0, max_gap_s=-1)
    with pytest.raises(ConfigError, match="rate_hz"):
        Resampler(source_rate_hz=50.0, rate_hz=math.nan)
    r = Resampler(source_rate_hz=50.0)
    assert r.lag == math.ceil((0.2 + 1.25 / 50.0) * 30.0) == 7
    assert Resampler(source_rate_hz=360.0, max_gap_s=0.0).lag == 1
    with pytest.raises(BadFrame, match="strictly increasing"):
        resample_offline(np.array([0.0, 0.0]), np.zeros((2, 5, 3)))
    assert resample_offline(np.zeros(0), np.zeros((0, 5, 3))).shape == (0, 5, 3)


def test_pickled_midstream_state_continues_identically():
    import pickle

    times, pts, rate = load_points("c3d/ktk_kinematics_racing_full.c3d")  # sternum mostly NaN: frames wait
    r = Resampler(source_rate_hz=rate)
    head = [item for t, p in zip(times[:350], pts[:350]) for item in r.process((t, p))]
    clone = pickle.loads(pickle.dumps(r))
    tails = []
    for stage in (r, clone):
        tail = [item for t, p in zip(times[350:], pts[350:]) for item in stage.process((t, p))] + stage.flush()
        tails.append(np.stack([v for _, v in tail]))
    np.testing.assert_array_equal(tails[0], tails[1])
    assert [k for k, _ in head] == list(range(len(head)))


def test_streaming_equals_offline_on_random_streams():
    from hypothesis import given, settings
    from hypothesis import strategies as st

    @settings(max_examples=150, deadline=None)
    @given(
        rate=st.sampled_from([24.0, 30.0, 50.0, 69.99, 120.0, 360.0]),
        n=st.integers(1, 120),
        seed=st.integers(0, 2**32 - 1),
        nan_p=st.sampled_from([0.0, 0.05, 0.3, 0.9]),
        jitter=st.sampled_from([0.0, 0.3, 0.9]),
        max_gap_s=st.sampled_from([0.0, 0.05, 0.2]),
    )
    def check(rate, n, seed, nan_p, jitter, max_gap_s):
        rng = np.random.default_rng(seed)
        dt = (1 + rng.uniform(-jitter, jitter, n)) / rate
        dt[rng.random(n) < 0.05] *= rng.integers(2, 40)  # dropped runs of source frames
        t = 5.0 + np.cumsum(dt)
        pts = rng.normal(size=(n, 5, 3)).astype(np.float32)
        holes = rng.random((n, 4)) < nan_p
        pts[:, :4][holes] = np.nan
        r = Resampler(source_rate_hz=rate, max_gap_s=max_gap_s)
        online, _ = stream(r, t, pts)
        np.testing.assert_array_equal(online, resample_offline(t, pts, max_gap_s=max_gap_s, source_rate_hz=rate))

    check()
