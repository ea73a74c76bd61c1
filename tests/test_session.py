"""The demo session: a minute of back-to-back gestures, true boundaries at the stroke starts and ends, C3D that
reads back as written, and the shipped replay/ files equal to what the code makes."""

import csv
from pathlib import Path

import numpy as np
import pytest

from livelaban.capture.markers import MarkerMap
from livelaban.errors import LivelabanError
from livelaban.train.corpus import sample_performer
from livelaban.train.session import (
    MARKER_NAMES,
    generate_session,
    main,
    transitions,
    write_demo,
)

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def quiet():
    """The default session without marker noise (same seed, so the same motion)."""
    return generate_session(seed=0, marker_noise_m=0.0)


@pytest.fixture(scope="module")
def noisy():
    return generate_session(seed=0)


def _model_points(rec) -> np.ndarray:
    """[n, 5, 3] wrist, elbow, shoulder, sternum, centroid through the project's marker mapping."""
    m = MarkerMap.from_names(rec.marker_names)
    assert m.preset == "plug-in-gait"
    return np.stack([m.apply(p) for p in rec.positions])


def _at_model_frames(x: np.ndarray, rate_hz: float, frames) -> np.ndarray:
    """Linear interpolation of [n, 3] samples at model frames (k / 30 s)."""
    t = np.arange(len(x)) / rate_hz
    tk = np.asarray(frames) / 30.0
    return np.stack([np.interp(tk, t, x[:, c]) for c in range(3)], axis=1)


def test_a_lab_recording_of_at_least_a_minute(noisy):
    rec, bounds = noisy
    assert rec.rate_hz == 100.0 and rec.n_frames / rec.rate_hz >= 60.0
    assert rec.marker_names == MARKER_NAMES and rec.up_axis == "z" and rec.first_frame == 0
    assert rec.positions.dtype == np.float32 and np.isfinite(rec.positions).all()
    pts = _model_points(rec)
    height = pts[:, 3, 2]  # Z-up: the sternum at chest height, metres
    assert 1.0 < height.min() and height.max() < 1.8 and np.ptp(height) < 0.1
    strokes = rec.meta["strokes"]
    assert len(strokes) >= 20 and len({s["primitive"] for s in strokes}) == 12
    assert len(bounds) == 2 * len(strokes) and bounds == rec.meta["boundaries"]


def test_boundaries_are_the_stroke_starts_and_ends(quiet):
    rec, bounds = quiet
    assert bounds == sorted(bounds) and len(set(bounds)) == len(bounds)
    starts, ends = bounds[0::2], bounds[1::2]
    assert all(20 <= e - s <= 100 for s, e in zip(starts, ends))
    assert all(6 <= s2 - e1 <= 15 for e1, s2 in zip(ends, starts[1:]))  # short holds between strokes
    assert starts[0] >= 30 and ends[-1] <= rec.n_frames / rec.rate_hz * 30 - 30
    wrist = _model_points(rec)[:, 0]
    path = _at_model_frames(wrist, rec.rate_hz, np.arange(int(rec.n_frames / rec.rate_hz * 30)))
    step = np.linalg.norm(np.diff(path, axis=0), axis=1)  # step k: model frame k -> k + 1
    moving = np.zeros(len(step), dtype=bool)
    for s, e in zip(starts, ends):
        moving[s:e] = True
        assert step[s:e].max() > 0.005  # each stroke moves the wrist by more than 5 mm per frame somewhere
    assert step[~moving].max() < 0.001  # holds and rests: postural sway only
    # each stroke begins and ends at rest: speed ramps from zero at its boundaries
    for s, e in zip(starts, ends):
        assert step[s] < 0.35 * step[s:e].max() and step[e - 1] < 0.35 * step[s:e].max()


def test_the_arm_is_rigid_and_continuous(quiet):
    rec, _ = quiet
    p = rec.positions.astype(np.float64)
    names = {n: i for i, n in enumerate(rec.marker_names)}
    perf = rec.meta
    upper = np.linalg.norm(p[:, names["RSHO"]] - p[:, names["RELB"]], axis=1)
    wrist = (p[:, names["RWRA"]] + p[:, names["RWRB"]]) / 2
    fore = np.linalg.norm(p[:, names["RELB"]] - wrist, axis=1)
    assert np.ptp(upper) < 1e-5 and np.ptp(fore) < 1e-5 and perf["handedness"] == "right"
    # no marker jumps: at 100 Hz no marker moves more than 12 cm per sample (12 m/s)
    assert np.linalg.norm(np.diff(p, axis=0), axis=2).max() < 0.12
    # the resting left arm rides on the torso
    left = np.linalg.norm(p[:, names["LWRA"]] - p[:, names["LSHO"]], axis=1)
    assert np.ptp(left) < 1e-5


def test_strokes_carry_their_effort_through_the_pipeline_stages(noisy):
    """Marker mapping and the 30 Hz resampler, then the descriptors of each true stroke: at each factor's
    poles (|effort| >= 0.6) the medians order as LMA says, although every stroke mixes all four factors."""
    from livelaban.capture.resample import resample_offline
    from livelaban.effort.descriptors import descriptors

    rec, _ = noisy
    p30 = resample_offline(np.arange(rec.n_frames) / rec.rate_hz, _model_points(rec), rate_hz=30.0,
                           source_rate_hz=rec.rate_hz)  # fmt: skip
    names = ["space_path_ratio", "time_mean_acceleration", "weight_peak_kinetic", "flow_log_dimensionless_jerk"]
    poles: dict[tuple[int, bool], list[float]] = {}
    for st in rec.meta["strokes"]:
        d = descriptors(p30, st["start"], st["end"])
        for f, name in enumerate(names):
            if abs(st["efforts"][f]) >= 0.6:
                poles.setdefault((f, st["efforts"][f] > 0), []).append(d[name])
    med = {k: float(np.median(v)) for k, v in poles.items()}
    assert all(len(v) >= 4 for v in poles.values())
    assert med[(0, False)] > 1.5 * med[(0, True)]  # indirect > direct
    assert med[(1, True)] > 2.0 * med[(1, False)]  # sudden > sustained
    assert med[(2, True)] > 2.0 * med[(2, False)]  # strong > light
    assert med[(3, True)] < med[(3, False)] - 0.4  # bound less smooth than free


def test_noise_is_the_stated_level(quiet, noisy):
    diff = noisy[0].positions.astype(np.float64) - quiet[0].positions
    assert diff.std() == pytest.approx(0.0015, rel=0.05) and abs(diff.mean()) < 1e-4


def test_same_seed_same_session_other_seed_differs(noisy):
    again, bounds = generate_session(seed=0)
    assert np.array_equal(again.positions, noisy[0].positions) and bounds == noisy[1]
    other, other_bounds = generate_session(seed=1, duration_s=20.0, rate_hz=120.0)
    assert other.rate_hz == 120.0 and other.n_frames == 2400 and other_bounds != noisy[1][: len(other_bounds)]


def test_left_handed_performer_gestures_with_the_left_arm():
    perf = sample_performer(np.random.default_rng(2))
    perf = type(perf)(**{**perf.__dict__, "handedness": "left"})
    rec, _ = generate_session(seed=3, duration_s=15.0, performer=perf, marker_noise_m=0.0)
    p = rec.positions
    names = {n: i for i, n in enumerate(rec.marker_names)}
    assert np.ptp(p[:, names["LWRA"]], axis=0).max() > 0.2
    assert np.ptp(p[:, names["RWRA"]], axis=0).max() < 0.05  # rides on the torso (a strong lean: 3 cm)
    assert MarkerMap.from_names(rec.marker_names, side="left").mirrored


def test_bad_arguments():
    with pytest.raises(LivelabanError, match="duration_s"):
        generate_session(duration_s=5.0)
    with pytest.raises(LivelabanError, match="rate_hz"):
        generate_session(rate_hz=0.0)
    with pytest.raises(LivelabanError, match="hold_frames"):
        generate_session(hold_frames=(10, 5))


def test_longer_holds_on_request():
    rec, bounds = generate_session(seed=0, duration_s=30.0, hold_frames=(30, 40))
    assert all(30 <= s2 - e1 <= 40 for e1, s2 in zip(bounds[1::2], bounds[2::2]))


def test_write_demo_round_trips_through_c3d(tmp_path, noisy):
    from livelaban.drivers.formats.c3d import read_c3d

    c3d_path, csv_path, strokes_path = write_demo(tmp_path, seed=0)
    back = read_c3d(c3d_path)
    rec, bounds = noisy
    assert back.marker_names == rec.marker_names and back.rate_hz == rec.rate_hz
    assert back.up_axis == "z" and back.first_frame == 0
    np.testing.assert_allclose(back.positions, rec.positions, atol=1e-6)
    rows = list(csv.DictReader(csv_path.open()))
    assert [int(r["frame"]) for r in rows] == transitions(bounds)
    assert all(abs(float(r["t_s"]) - int(r["frame"]) / 30.0) < 1e-6 for r in rows)
    assert [int(r["frame"]) for r in csv.DictReader(strokes_path.open())] == bounds


def test_transitions_are_one_boundary_per_change_of_gesture():
    strokes = [30, 90, 100, 160, 172, 230]  # three strokes, holds of 10 and 12 frames
    assert transitions(strokes) == [30, 95, 166, 230]


def test_module_entry_point_writes_into_a_folder(tmp_path):
    assert main([str(tmp_path / "out"), "--seed", "0"]) == 0
    assert (tmp_path / "out" / "demo.c3d").stat().st_size > 100_000
    assert (tmp_path / "out" / "demo.boundaries.csv").read_text().startswith("frame,t_s\n")


def test_shipped_replay_files_are_what_the_code_makes(noisy):
    from livelaban.drivers.formats.c3d import read_c3d

    shipped = REPO / "replay" / "demo.c3d"
    if not shipped.exists():
        pytest.skip("replay/demo.c3d is not generated yet (python -m livelaban.train.session replay/)")
    back = read_c3d(shipped)
    np.testing.assert_allclose(back.positions, noisy[0].positions, atol=1e-6)
    rows = list(csv.DictReader((REPO / "replay" / "demo.boundaries.csv").open()))
    assert [int(r["frame"]) for r in rows] == transitions(noisy[1])
    rows = list(csv.DictReader((REPO / "replay" / "demo.strokes.csv").open()))
    assert [int(r["frame"]) for r in rows] == noisy[1]


def test_a_flowing_session_has_no_hold_and_stays_continuous():
    """`flowing=True`: each stroke starts 2-8 frames before the previous one ends (boundaries in stroke
    order), the two superpose, so no marker jumps at a join and the arm stays near its lengths; a transition
    is the middle of the overlap. (A session with holds is unchanged by the option: the shipped demo is still
    what the code makes, `test_shipped_replay_files_are_what_the_code_makes`.)"""
    rec, bounds = generate_session(seed=5, duration_s=30.0, marker_noise_m=0.0, flowing=True)
    starts, ends = bounds[0::2], bounds[1::2]
    overlaps = [e1 - s2 for e1, s2 in zip(ends[:-1], starts[1:])]
    assert len(overlaps) >= 8 and all(2 <= o <= 8 for o in overlaps)
    assert transitions(bounds)[1:-1] == [(e1 + s2) // 2 for e1, s2 in zip(ends[:-1], starts[1:])]
    p = rec.positions.astype(np.float64)
    names = {n: i for i, n in enumerate(rec.marker_names)}
    assert np.linalg.norm(np.diff(p, axis=0), axis=2).max() < 0.12  # no jump at a join (12 m/s at 100 Hz)
    upper = np.linalg.norm(p[:, names["RSHO"]] - p[:, names["RELB"]], axis=1)
    assert np.ptp(upper) / upper.mean() < 0.05  # superposed joint positions keep the bone within 5 %
    wrist = (p[:, names["RWRA"]] + p[:, names["RWRB"]]) / 2
    speed = np.linalg.norm(np.diff(wrist, axis=0), axis=1) * rec.rate_hz
    held, _ = generate_session(seed=5, duration_s=30.0, marker_noise_m=0.0)
    hw = held.positions.astype(np.float64)
    h_speed = np.linalg.norm(np.diff((hw[:, names["RWRA"]] + hw[:, names["RWRB"]]) / 2, axis=0), axis=1) * 100
    h_bounds = held.meta["boundaries"]
    still = [h_speed[int(e / 30 * 100) + 5 : int(s / 30 * 100) - 5] for e, s in zip(h_bounds[1:-1:2], h_bounds[2::2])]
    assert max(seg.max() for seg in still if seg.size) < 0.05  # with holds: the wrist stops between strokes
    joins = [speed[int(o / 30 * 100)] for o in transitions(bounds)[1:-1]]
    assert np.median(joins) > 0.05  # flowing: at the middle of an overlap it does not
