"""The replay driver: pacing on the wall clock, windows, loop, performers; `livelaban record` round trip."""

import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from livelaban.drivers.base import Driver, open_driver
from livelaban.drivers.formats import read_recording
from livelaban.drivers.formats.c3d import write_c3d
from livelaban.drivers.record import record_stream
from livelaban.drivers.replay import ReplayDriver, split_performers

from livelaban.capture.frame import Recording
from livelaban.cli import main
from livelaban.errors import ConfigError, DriverError, EndOfStream, FormatError

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
TENNIS = DATA / "c3d" / "ktk_kinematics_tennis_serve.c3d"
RACING = DATA / "c3d" / "ktk_kinematics_racing_full.c3d"
PYOMECA = DATA / "c3d" / "pyomeca_markers_analogs.c3d"
BTS = DATA / "c3d" / "ktk_c3d_sample_BTS.c3d"
TRC = DATA / "trc" / "pyomeca_markers.trc"


def _need(path: Path) -> Path:
    if not path.is_file():
        pytest.skip(f"shared data file {path} is absent")
    return path


@pytest.fixture(scope="module")
def serve_30hz(tmp_path_factory) -> Path:
    """The real tennis serve's frames stored as a 30 Hz take (a 36 s stream)."""
    rec = read_recording(_need(TENNIS))
    rec.rate_hz = 30.0
    path = tmp_path_factory.mktemp("replay") / "serve30.c3d"
    write_c3d(path, rec)
    return path


def _count_for(driver: Driver, wall_s: float) -> list:
    """Frames released within `wall_s` seconds of the first read."""
    frames = []
    t0 = time.monotonic()
    while True:
        left = wall_s - (time.monotonic() - t0)
        if left <= 0:
            break
        frame = driver.read(left)
        if frame is not None and frame.recv_s - t0 < wall_s:
            frames.append(frame)
    return frames


def test_30hz_delivers_90_frames_in_3_s(serve_30hz):
    with open_driver(f"replay:{serve_30hz}?speed=1") as drv:
        frames = _count_for(drv, 3.0)
    assert 88 <= len(frames) <= 92, len(frames)
    assert [f.index for f in frames] == list(range(1, 1 + len(frames)))
    # the last read may wake a hair after the 3 s and release one more frame, not counted above
    assert len(frames) <= drv.counters["frames"] <= len(frames) + 1


def test_speed_4_delivers_four_times_as_many(serve_30hz):
    with open_driver(f"replay:{serve_30hz}?speed=4") as drv:
        frames = _count_for(drv, 3.0)
    assert 358 <= len(frames) <= 362, len(frames)
    # the file's times run four times faster than the wall clock
    span_file = frames[-1].t_s - frames[0].t_s
    span_wall = frames[-1].recv_s - frames[0].recv_s
    assert span_file / span_wall == pytest.approx(4.0, rel=0.01)


def test_no_cumulative_drift_and_never_early():
    """600 frames at 500 frames/s: each released at or just after its due time computed from the start."""
    rec = read_recording(_need(TENNIS))
    with ReplayDriver("", recording=rec, speed=10.0) as drv:
        frames = [drv.read(None) for _ in range(600)]
        late = np.array([f.recv_s - drv.due_s(k) for k, f in enumerate(frames)])
    assert late.min() >= 0.0  # never before its time
    assert np.median(late) < 0.002
    # lateness does not grow: the last 100 frames are as punctual as the first 100
    assert np.median(late[-100:]) < np.median(late[:100]) + 0.002
    # and the whole run took 599 frame periods: (599 / 50 Hz) / 10 = 1.198 s
    assert frames[-1].recv_s - frames[0].recv_s == pytest.approx(1.198, abs=0.01)


def test_non_integer_rate_and_file_times():
    rec = read_recording(_need(RACING))
    with open_driver(f"replay:{RACING}?speed=0") as drv:
        frames = list(drv)
    assert drv.streams["0"].rate_hz == 69.99261474609375
    assert len(frames) == 700 and [f.index for f in frames] == list(range(1, 701))
    np.testing.assert_allclose([f.t_s for f in frames], np.arange(1, 701) / 69.99261474609375, rtol=0, atol=1e-12)
    # streaming equals offline: the frames are the file's frames, NaN and all
    np.testing.assert_array_equal(np.stack([f.positions for f in frames]), rec.positions)
    for f in frames:
        assert f.positions.dtype == np.float32 and f.positions.shape == (46, 3)
    # paced at 69.99 x 5 = 349.96 frames per second of wall clock
    with open_driver(f"replay:{RACING}?speed=5") as drv:
        n = len(_count_for(drv, 1.0))
    assert 347 <= n <= 352, n


def test_non_zero_first_frame(tmp_path):
    pos = np.arange(20 * 2 * 3, dtype=np.float32).reshape(20, 2, 3) / 100
    path = tmp_path / "late.c3d"
    write_c3d(path, Recording(("a", "b"), pos, 120.0, first_frame=5000))
    with open_driver(f"replay:{path}?speed=0") as drv:
        frames = list(drv)
    assert [f.index for f in frames] == list(range(5000, 5020))
    assert frames[0].t_s == pytest.approx(5000 / 120.0)
    np.testing.assert_array_equal(frames[7].positions, pos[7])


def test_start_and_end_window():
    with open_driver(f"replay:{_need(TENNIS)}?speed=0&start_s=1.0&end_s=2.5") as drv:
        frames = list(drv)
    # seconds from the file's first frame: [1.0, 2.5) at 50 Hz = stored frames 50..124
    assert len(frames) == 75 and frames[0].index == 51 and frames[-1].index == 125
    assert frames[0].t_s == pytest.approx(51 / 50.0)
    with open_driver(f"replay:{TENNIS}?speed=0&start_s=21.0") as drv:
        assert [f.index for f in drv] == [1051 + k for k in range(42)]  # the file lasts 21.82 s
    # a window is paced from its own first frame
    with open_driver(f"replay:{TENNIS}?speed=2&start_s=10") as drv:
        first = drv.read(1.0)
        assert first.index == 501
        t = time.monotonic()
        assert drv.read(1.0).index == 502 and time.monotonic() - t == pytest.approx(0.01, abs=0.008)
    with pytest.raises(DriverError, match="holds no frame"):
        open_driver(f"replay:{TENNIS}?start_s=30")
    with pytest.raises(ConfigError, match="must be after start_s"):
        open_driver(f"replay:{TENNIS}?start_s=3&end_s=2")


def test_loop_goes_on_with_increasing_index_and_time(tmp_path):
    pos = np.random.default_rng(0).normal(size=(10, 3, 3)).astype(np.float32)
    path = tmp_path / "ten.c3d"
    write_c3d(path, Recording(("a", "b", "c"), pos, 100.0, first_frame=1))
    with open_driver(f"replay:{path}?speed=0&loop=1") as drv:
        frames = [drv.read(None) for _ in range(25)]
        assert drv.counters["loops"] == 2 and drv.counters["frames"] == 25
    assert [f.index for f in frames] == list(range(1, 26))
    np.testing.assert_allclose([f.t_s for f in frames], np.arange(1, 26) / 100.0)
    for k, f in enumerate(frames):
        np.testing.assert_array_equal(f.positions, pos[k % 10])
    # loop over a window: pass c of frames 3..6 (stored 2..5) numbered on
    with open_driver(f"replay:{path}?speed=0&loop=1&start_s=0.02&end_s=0.06") as drv:
        idx = [drv.read(None).index for _ in range(9)]
    assert idx == [3, 4, 5, 6, 7, 8, 9, 10, 11]


def test_read_timeout_returns_none_until_due(tmp_path):
    path = tmp_path / "slow.c3d"
    write_c3d(path, Recording(("a",), np.ones((3, 1, 3)), 2.0, first_frame=1))  # one frame per 0.5 s
    with open_driver(f"replay:{path}") as drv:
        assert drv.read(0).index == 1  # the first frame is due at once
        t = time.monotonic()
        assert drv.read(0) is None and time.monotonic() - t < 0.01
        assert drv.read(0.1) is None and 0.09 < time.monotonic() - t < 0.2
        f = drv.read(1.0)
        assert f.index == 2 and f.recv_s - drv.due_s(1) < 0.01 and f.recv_s >= drv.due_s(1)
        assert drv.read(None).index == 3
        with pytest.raises(EndOfStream):
            drv.read(0)
        with pytest.raises(EndOfStream):
            drv.read(None)
    drv.close()  # twice is fine
    with pytest.raises(DriverError, match="closed"):
        drv.read(0)


def test_performers_from_subject_prefixes():
    with open_driver(f"replay:{_need(PYOMECA)}?speed=0") as drv:
        assert list(drv.streams) == ["boite", "Daphnee"]
        assert drv.streams["boite"].marker_names[:2] == ("gauche_ext", "gauche_int")
        assert drv.streams["Daphnee"].n_markers == 43 and "STER" in drv.streams["Daphnee"].marker_names
        frames = list(drv)
    assert len(frames) == 2 * 580 and [f.performer for f in frames[:4]] == ["boite", "Daphnee"] * 2
    assert frames[0].index == frames[1].index == 1 and frames[0].recv_s == frames[1].recv_s
    assert frames[0].positions.shape == (8, 3) and frames[1].positions.shape == (43, 3)
    with open_driver(f"replay:{PYOMECA}?speed=0&performer=Daphnee") as drv:
        assert list(drv.streams) == ["Daphnee"] and len(list(drv)) == 580
    with pytest.raises(ConfigError, match=r"no performer 'Anna'.*\['Daphnee', 'boite'\]"):
        open_driver(f"replay:{PYOMECA}?performer=Anna")
    with open_driver(f"replay:{_need(TENNIS)}?speed=0") as drv:
        assert list(drv.streams) == ["Derrick"] and drv.streams["Derrick"].marker_names[0] == "C7"
    with open_driver(f"replay:{_need(BTS)}?speed=0&performer=alice&up=z") as drv:
        assert list(drv.streams) == ["alice"] and drv.streams["alice"].up_axis == "z"
        assert drv.read(None).performer == "alice"
    assert split_performers(("A:x", "y", "B:x")) == {"A": [0], "0": [1], "B": [2]}


def test_options_forwarded_and_checked(tmp_path):
    with open_driver(f"replay:{_need(TRC)}?speed=0&units=m") as drv:  # the file says mm
        first = drv.read(None)
        assert drv.recording.meta["units_used"] == "m"
    assert first.positions[4, 0] == pytest.approx(699.7365)
    assert first.t_s == 0.0 and first.index == 1  # TRC: its own Time column
    with pytest.raises(ConfigError, match=r"option speed='-1'"):
        open_driver(f"replay:{TRC}?speed=-1")
    with pytest.raises(ConfigError, match="unknown option 'sped'"):
        open_driver(f"replay:{TRC}?sped=2")
    with pytest.raises(FormatError, match="skeleton= applies to .amc files only"):
        open_driver(f"replay:{TRC}?skeleton=86.asf")
    with pytest.raises(ConfigError, match="no file given"):
        open_driver("replay:")
    for name, content in (("empty.c3d", b""), ("empty.trc", b""), ("empty.tsv", b""), ("noise.c3d", b"\x02\x17" * 600)):
        (tmp_path / name).write_bytes(content)
        with pytest.raises(FormatError):
            open_driver(f"replay:{tmp_path / name}")


class _Lossy(Driver):
    """A real replay that loses every 7th frame (3, 10, 17, ...) on the way, as a network source would."""

    scheme = "lossy"

    def __init__(self, inner: Driver) -> None:
        super().__init__()
        self.inner = inner
        self.streams = inner.streams

    def read(self, timeout_s=None):
        frame = self.inner.read(timeout_s)
        while frame is not None and frame.index % 7 == 3:
            frame = self.inner.read(timeout_s)
        return frame


def test_record_then_replay_gives_the_same_frames(tmp_path, capsys):
    out = tmp_path / "rec.c3d"
    assert main(["record", f"replay:{_need(TENNIS)}?speed=0", str(out)]) == 0
    assert "recorded 1092 frames of 'Derrick'" in capsys.readouterr().err
    with open_driver(f"replay:{TENNIS}?speed=0") as a, open_driver(f"replay:{out}?speed=0") as b:
        assert list(b.streams) == ["Derrick"]
        assert replace(b.streams["Derrick"], source="") == replace(a.streams["Derrick"], source="")
        pairs = list(zip(a, b, strict=True))
    assert len(pairs) == 1092
    for fa, fb in pairs:
        assert (fa.index, fa.t_s, fa.performer) == (fb.index, fb.t_s, fb.performer)
        np.testing.assert_array_equal(fa.positions, fb.positions)

    # --frames, and a performer chosen among several
    out2 = tmp_path / "daphnee.c3d"
    assert main(["record", f"replay:{_need(PYOMECA)}?speed=0", str(out2), "--frames", "100", "--performer", "Daphnee"]) == 0
    rec = read_recording(out2)
    assert rec.n_frames == 100 and rec.marker_names[0].startswith("Daphnee:")
    assert main(["record", f"replay:{PYOMECA}?speed=0", str(tmp_path / "x.c3d")]) == 2
    assert "performers ['Daphnee', 'boite']; choose one" in capsys.readouterr().err


def test_record_keeps_dropped_frames_as_gaps(tmp_path):
    with ReplayDriver(str(_need(TENNIS)), speed=0) as inner:
        rec = record_stream(_Lossy(inner))
    assert rec.n_frames == 1092 and rec.first_frame == 1 and rec.meta["n_gaps"] == 156
    out = tmp_path / "lossy.c3d"
    write_c3d(out, rec)
    src = read_recording(TENNIS)
    with open_driver(f"replay:{out}?speed=0") as drv:
        for f in drv:
            if f.index % 7 == 3:
                assert np.isnan(f.positions).all()
            else:
                np.testing.assert_array_equal(f.positions, src.positions[f.index - 1])


class _MillisecondClock(Driver):
    """A real replay re-timed as a tracker without a nominal rate would send it: frame k at 240 Hz, its time
    in whole milliseconds (4 ms steps, every sixth 5 ms), and a 3 s pause in the sender's clock after frame 60."""

    scheme = "ms-clock"

    def __init__(self, inner: Driver) -> None:
        super().__init__()
        self.inner = inner
        self.streams = {p: replace(info, rate_hz=0.0) for p, info in inner.streams.items()}

    def read(self, timeout_s=None):
        frame = self.inner.read(timeout_s)
        if frame is None:
            return None
        t_s = (frame.index * 1000 // 240) / 1000.0 + (3.0 if frame.index > 60 else 0.0)
        return replace(frame, t_s=t_s)


def test_record_takes_the_mean_period_of_a_stream_without_a_rate():
    with ReplayDriver(str(_need(TENNIS)), speed=0) as inner:
        rec = record_stream(_MillisecondClock(inner), n_frames=600)
    assert rec.n_frames == 600
    assert rec.rate_hz == pytest.approx(240.0, rel=2e-3)  # the median step would say 250 Hz


def test_record_duration_on_the_wall_clock(serve_30hz):
    with open_driver(f"replay:{serve_30hz}?speed=1") as drv:
        t = time.monotonic()
        rec = record_stream(drv, duration_s=0.5)
    assert 0.5 <= time.monotonic() - t < 0.7
    assert 14 <= rec.n_frames <= 17 and rec.rate_hz == 30.0


def test_bvh_and_amc_through_the_dispatcher(tmp_path):
    bvh = _need(DATA / "bvh" / "bvhpython_test_mocapbank.bvh")
    with open_driver(f"replay:{bvh}?speed=0") as drv:
        assert drv.streams["0"].rate_hz == pytest.approx(30.0) and drv.streams["0"].up_axis == "y"
        assert len(list(drv)) == 455
    amc = _need(DATA / "cmu86" / "86_01.amc")
    asf = DATA / "cmu86" / "86.asf"
    with open_driver(f"replay:{amc}?speed=0&end_s=0.5") as inches, open_driver(
        f"replay:{amc}?speed=0&end_s=0.5&skeleton={asf}&units=m"
    ) as metres:
        a, b = inches.read(None), metres.read(None)
        assert inches.streams["0"].rate_hz == 120.0 and len(list(inches)) == 59
    # units= reaches the AMC reader: the same figure, scaled by 1 m / 1 in
    np.testing.assert_allclose(b.positions, a.positions / 0.0254, rtol=1e-5, atol=1e-6)
    lonely = tmp_path / "86_01.amc"
    lonely.write_bytes(amc.read_bytes()[:2000])
    with pytest.raises(FormatError):
        open_driver(f"replay:{lonely}")  # no skeleton beside it
    with pytest.raises(FormatError):
        open_driver(f"replay:{amc}?skeleton={tmp_path / 'none.asf'}")
