"""serial:// against device emulators on the far side of a real pty pair (socat)."""

from __future__ import annotations

import shutil
import time

import numpy as np
import pytest
from drivertools import wait_until
from emulators import FlockCore, PolhemusCore, PtyPair, SerialEmulator, sent_samples
from livelaban.drivers import fob_protocol as fob
from livelaban.drivers import open_driver
from livelaban.drivers.serial_trackers import SerialTrackerDriver

from livelaban.capture.markers import MarkerMap
from livelaban.errors import ConfigError, DriverError, EndOfStream

pytestmark = pytest.mark.skipif(shutil.which("socat") is None, reason="socat is not installed (apt-get install socat)")

FAST = "settle_ms=20&init_ms=500"
INCH_M = 0.0254


class Rig:
    """A pty pair, an emulator on its device end, and the driver on the other."""

    def __init__(self, core, query: str, links=None) -> None:
        self.core = core
        self.pair = PtyPair(links)
        self.emu = SerialEmulator(core, self.pair.device_path)
        self.emu.start()
        self.driver = open_driver(f"serial://{self.pair.driver_path}?{query}&{FAST}")

    def frames(self, n: int, timeout_s: float = 5.0) -> list:
        out, deadline = [], time.monotonic() + timeout_s
        while len(out) < n and time.monotonic() < deadline:
            f = self.driver.read(0.1)
            if f is not None:
                out.append(f)
        assert len(out) == n, f"got {len(out)} of {n} frames; counters {self.driver.counters}"
        return out

    def close(self) -> None:
        self.driver.close()
        self.emu.stop()
        self.pair.close()


@pytest.fixture
def rigs():
    made: list[Rig] = []

    def make(core, query, links=None) -> Rig:
        rig = Rig(core, query, links)
        made.append(rig)
        return rig

    yield make
    for rig in made:
        rig.close()


def _z_up(p_m: np.ndarray) -> np.ndarray:
    return p_m * np.array([1.0, -1.0, -1.0])


def _flock_truth(core: FlockCore, frame, birds) -> np.ndarray:
    k = core.first_streamed + frame.index
    return _z_up(np.array([core.sent[k][a] for a in birds]) * INCH_M)


def _match(truths: dict[int, np.ndarray], pos: np.ndarray, tol_m: float) -> int | None:
    for k, t in truths.items():
        if np.all(np.abs(pos - t) <= tol_m):
            return k
    return None


# ------------------------------------------------------------------------------------------------ decoding


def test_flock_standalone_bird_decodes_within_resolution(rigs):
    core = FlockCore(birds=1, range_in=36.0, rate_hz=200.0)
    rig = rigs(core, "device=fob&baud=115200&birds=1&record=position_angles&range_in=36")
    frames = rig.frames(60)
    assert rig.driver.streams["0"].marker_names == ("bird1",)
    assert core.commands[:2] == [fob.POINT, fob.examine(fob.SOFTWARE_REVISION)]
    assert fob.STREAM in core.commands and b"Y" in core.commands
    half_step_m = 0.5 * 4 * 36.0 / 32768 * INCH_M  # 14 significant bits: one step is 4 * range / 32768
    errors = [np.abs(f.positions - _flock_truth(core, f, (1,))).max() for f in frames]
    assert max(errors) <= half_step_m + 1e-6
    assert max(errors) > 0  # quantised, not passed through
    assert [f.index for f in frames] == list(range(60))
    assert frames[0].records[0].angles_deg is not None
    recv = [f.recv_s for f in frames]
    assert recv == sorted(recv) and all(f.t_s == f.recv_s for f in frames)  # the Flock sends no time
    c = rig.driver.counters
    assert c["malformed"] == 0 and c["garbage_bytes"] == 0 and c["frames"] >= 60


def test_flock_group_mode_three_birds_position_quaternion(rigs):
    core = FlockCore(birds=3, rate_hz=100.0)
    rig = rigs(core, "device=fob&birds=3&record=position_quaternion")
    frames = rig.frames(40)
    assert core.group and all(core.mode[a] == "position_quaternion" for a in (1, 2, 3))
    assert fob.change(fob.GROUP_MODE, 1) in core.commands
    assert [fob.fbb(a, b"]") for a in (1, 2, 3)] == [c for c in core.commands if c[:1] >= b"\xf1"]
    half_step_m = 0.5 * 4 * 36.0 / 32768 * INCH_M
    for f in frames:
        assert f.positions.shape == (3, 3)
        assert np.abs(f.positions - _flock_truth(core, f, (1, 2, 3))).max() <= half_step_m + 1e-6
        assert [r.address for r in f.records] == [1, 2, 3]
        w, x, y, z = f.records[0].quaternion
        assert abs(w * w + x * x + y * y + z * z - 1.0) < 1e-3
    assert rig.driver.counters["incomplete"] == 0


def test_flock_extended_range_144_in(rigs):
    core = FlockCore(birds=1, range_in=144.0, rate_hz=200.0)
    rig = rigs(core, "device=fob&range_in=144&record=position")
    frames = rig.frames(30)
    half_step_m = 0.5 * 4 * 144.0 / 32768 * INCH_M  # 0.28 mm
    errors = [np.abs(f.positions - _flock_truth(core, f, (1,))).max() for f in frames]
    assert max(errors) <= half_step_m + 1e-6
    assert max(errors) > 0.5 * 4 * 36.0 / 32768 * INCH_M  # coarser than the 36 in scale: the option is used


def test_flock_point_mode_asks_for_each_frame(rigs):
    core = FlockCore(birds=2, rate_hz=100.0)
    rig = rigs(core, "device=fob&birds=2&stream=0")
    frames = rig.frames(20)
    assert not core.streaming
    assert core.commands.count(fob.POINT) >= 21  # one at open, then one request per frame
    for f in frames:
        assert np.isfinite(f.positions).all()


@pytest.mark.parametrize("mode", ["binary", "ascii"])
def test_polhemus_liberty_records_with_device_times(rigs, mode):
    core = PolhemusCore(stations=2, rate_hz=240.0)
    rig = rigs(core, f"device=polhemus&birds=2&mode={mode}")
    frames = rig.frames(60)
    term = "0" if mode == "binary" else "1"
    assert f"O*,2,7,8,9,{term}".encode() in core.commands
    assert (b"F1" if mode == "binary" else b"F0") in core.commands and b"U1" in core.commands
    assert rig.driver.streams["0"].marker_names == ("station1", "station2")
    # binary: float32 centimetres exactly (to float32 rounding of the metre conversion); ASCII: 0.001 cm
    tol = 1e-6 if mode == "binary" else 0.0005 * 0.01 + 1e-6
    for f in frames:
        truth = _z_up(np.array([core.sent[f.index][s] for s in (1, 2)]) * 0.01)
        assert np.abs(f.positions - truth).max() <= tol
        assert f.t_s == pytest.approx(round(f.index * 1000 / 240.0) / 1000.0)
        assert f.records[0].frame_count == f.index
    idx = [f.index for f in frames]
    assert idx == list(range(idx[0], idx[0] + 60))
    assert rig.driver.counters["dropped"] == 0 and rig.driver.counters["malformed"] == 0


def test_polhemus_patriot_tag_and_inches(rigs):
    core = PolhemusCore(stations=1, tag=b"PA", rate_hz=60.0)
    rig = rigs(core, "device=polhemus&units=in&items=2,8")
    frames = rig.frames(10)
    assert b"U0" in core.commands and b"O*,2,8,0" in core.commands
    assert rig.driver.session.tag == b"PA"
    for f in frames:
        assert f.records[0].frame_count is None  # not in the output list: the driver numbers the frames
    truth = {k: _z_up(np.array([v[1]]) * INCH_M) for k, v in core.sent.items()}
    assert all(_match(truth, f.positions, 1e-6) is not None for f in frames)


@pytest.mark.parametrize("mode", ["binary", "ascii"])
def test_fastrak_command_set(rigs, mode):
    core = PolhemusCore(stations=2, model="fastrak", rate_hz=120.0)
    rig = rigs(core, f"device=polhemus&model=fastrak&birds=2&mode={mode}&items=2,11")
    frames = rig.frames(20)
    term = "0" if mode == "binary" else "1"
    assert f"O1,2,11,{term}".encode() in core.commands and f"O2,2,11,{term}".encode() in core.commands
    assert (b"f" if mode == "binary" else b"F") in core.commands and b"u" in core.commands
    tol = 1e-6 if mode == "binary" else 0.005 * 0.01 + 1e-6  # Fastrak ASCII: 0.01 cm
    truth = {k: _z_up(np.array([v[1], v[2]]) * 0.01) for k, v in core.sent.items()}
    assert all(_match(truth, f.positions, tol) is not None for f in frames)


# ------------------------------------------------------------------------------------------------ faults

# One bird / one station behind the pty: the core, the URL's device part, and what a re-open into a mute
# device reports.
PEERS = {
    "flock": (lambda: FlockCore(birds=1, rate_hz=100.0), "device=fob", "no answer to EXAMINE"),
    "polhemus": (lambda: PolhemusCore(stations=1, rate_hz=240.0), "device=polhemus",
                 "no binary record in answer to P"),
}


@pytest.mark.parametrize("peer", sorted(PEERS))
def test_pty_closed_then_back_reconnects(rigs, tmp_path, peer):
    make_core, device, _ = PEERS[peer]
    links = (str(tmp_path / "ttyDRV"), str(tmp_path / "ttyDEV"))
    core = make_core()
    rig = rigs(core, f"{device}&watchdog_ms=400", links=links)
    sent_samples(core, rig.frames(10))
    rig.emu.stop()
    rig.pair.close()  # socat ends: both ends of the pty go away
    assert wait_until(lambda: rig.driver.counters["reconnects"] >= 1)  # the driver saw the port go
    while rig.driver.read(0.0) is not None:  # frames read before it went
        pass
    t0 = time.monotonic()
    while rig.driver.counters["reconnects"] < 3 and time.monotonic() - t0 < 3.0:
        t = time.monotonic()
        assert rig.driver.read(0.05) is None  # nothing from a port that is not there
        assert time.monotonic() - t < 0.5  # and read() keeps its timeout: no hang
    assert rig.driver.counters["reconnects"] >= 3  # attempts while the port is gone, counted
    assert "reopen failed" in rig.driver.last_error and "ttyDRV" in rig.driver.last_error
    # the port comes back under the same name, with a fresh device (in its power-up state) behind it
    rig.pair = PtyPair(links)
    rig.core = core2 = make_core()
    rig.emu = SerialEmulator(core2, rig.pair.device_path)
    rig.emu.start()
    frames = rig.frames(10, timeout_s=6.0)
    samples = sent_samples(core2, frames)  # the new device's samples, decoded right
    assert samples == list(range(samples[0], samples[0] + 10))  # in order, none lost once back
    if peer == "polhemus":
        assert rig.driver.counters["rewinds"] >= 1  # the fresh device counts its frames from 0 again
    t = time.monotonic()
    rig.driver.close()
    assert time.monotonic() - t < 2.0
    with pytest.raises(EndOfStream):
        while True:
            rig.driver.read(0.0)


def test_flock_garbage_burst_resyncs_and_counts(rigs):
    core = FlockCore(birds=1, rate_hz=200.0)
    rig = rigs(core, "device=fob")
    rig.frames(10)
    rng = np.random.default_rng(1234)
    garbage = rng.integers(0, 256, 600, dtype=np.uint8).tobytes()
    core.inject(garbage)
    frames = rig.frames(60)
    c = rig.driver.counters
    assert c["garbage_bytes"] >= 300 and c["resyncs"] >= 1
    half_step_m = 0.5 * 4 * 36.0 / 32768 * INCH_M
    truths = {k: _z_up(np.array([v[1]]) * INCH_M) for k, v in core.sent.items()}
    matched = [_match(truths, f.positions, half_step_m + 1e-6) for f in frames]
    assert None not in matched  # nothing made up from the noise
    assert matched == sorted(matched) and matched[-1] - matched[0] + 1 == len(matched)  # none lost either


def test_polhemus_garbage_burst_resyncs_and_counts(rigs):
    core = PolhemusCore(stations=2, rate_hz=240.0)
    rig = rigs(core, "device=polhemus&birds=2")
    before = rig.frames(10)[-1].index
    core.inject(np.random.default_rng(99).integers(0, 256, 800, dtype=np.uint8).tobytes() + b"LY\x01C")
    frames = rig.frames(60)
    c = rig.driver.counters
    assert c["garbage_bytes"] > 0 and c["malformed"] >= 1
    for f in frames:
        truth = _z_up(np.array([core.sent[f.index][s] for s in (1, 2)]) * 0.01)
        assert np.abs(f.positions - truth).max() <= 1e-6
    assert frames[0].index > before


def test_flock_truncated_records_are_counted_and_skipped(rigs):
    core = FlockCore(birds=2, rate_hz=200.0)
    rig = rigs(core, "device=fob&birds=2")
    rig.frames(5)
    m0 = rig.driver.counters["malformed"]
    for _ in range(3):
        core.truncate_next(7)
        time.sleep(0.05)
    frames = rig.frames(40)
    c = rig.driver.counters
    assert c["malformed"] - m0 == 3
    assert c["incomplete"] == 3  # a bird's row is NaN in the frame whose record was cut
    half_step_m = 0.5 * 4 * 36.0 / 32768 * INCH_M
    truths = {k: _z_up(np.array([v[1], v[2]]) * INCH_M) for k, v in core.sent.items() if len(v) == 2}
    whole = [f for f in frames if np.isfinite(f.positions).all()]
    assert len(frames) - len(whole) <= 3
    assert all(_match(truths, f.positions, half_step_m + 1e-6) is not None for f in whole)
    for f in frames:
        if not np.isfinite(f.positions).all():  # the bird whose record was cut is NaN, the other one is right
            assert np.isnan(f.positions[0]).all() and np.isfinite(f.positions[1]).all()
            assert f.records[0] is None


def test_polhemus_truncated_record_is_counted_and_skipped(rigs):
    core = PolhemusCore(stations=1, rate_hz=240.0)
    rig = rigs(core, "device=polhemus")
    rig.frames(5)
    c0 = dict(rig.driver.counters)
    core.truncate_next(20)  # the next record stops after 20 of its 45 bytes; the one after it is whole
    frames = rig.frames(40)
    c = rig.driver.counters
    assert c["malformed"] - c0["malformed"] >= 1 and c["garbage_bytes"] - c0["garbage_bytes"] >= 20
    assert c["dropped"] - c0["dropped"] == 1  # the cut record's frame number is missing: counted, not invented
    idx = [f.index for f in frames]
    gaps = [b - a for a, b in zip(idx, idx[1:]) if b - a != 1]
    assert gaps in ([], [2])  # at most the one number, once (it may have been cut before the 40 were read)
    sent_samples(core, frames)  # every frame that came is the device's, exactly


def test_polhemus_frame_number_gap_is_counted_as_dropped(rigs):
    core = PolhemusCore(stations=2, rate_hz=240.0)
    rig = rigs(core, "device=polhemus&birds=2")
    before = rig.frames(5)
    c0 = dict(rig.driver.counters)
    core.skip(7)  # the device's frame count jumps by 8: seven frames it never sent
    frames = rig.frames(40)
    c = rig.driver.counters
    assert c["dropped"] - c0["dropped"] == 7
    assert c["malformed"] == c0["malformed"] and c["garbage_bytes"] == c0["garbage_bytes"]  # not a fault of bytes
    assert c["incomplete"] == 0 and c["rewinds"] == 0
    idx = [f.index for f in before + frames]
    steps = [b - a for a, b in zip(idx, idx[1:])]
    assert sorted(set(steps)) == [1, 8] and steps.count(8) == 1  # one jump of 8, every other step 1
    sent_samples(core, frames)


@pytest.mark.parametrize("peer", sorted(PEERS))
def test_silent_device_fires_watchdog_then_resumes(rigs, peer):
    make_core, device, mute = PEERS[peer]
    core = make_core()
    rig = rigs(core, f"{device}&watchdog_ms=300")
    rig.frames(5)
    core.silent = True
    t0 = time.monotonic()
    while rig.driver.counters["watchdog"] == 0 and time.monotonic() - t0 < 2.0:
        rig.driver.read(0.05)
    fired_s = time.monotonic() - t0
    assert rig.driver.counters["watchdog"] == 1 and rig.driver.silent
    assert 0.25 <= fired_s <= 1.5
    while rig.driver.read(0.0) is not None:
        pass
    t = time.monotonic()
    assert rig.driver.read(0.3) is None and time.monotonic() - t < 0.6  # no hang
    time.sleep(0.5)
    assert rig.driver.counters["watchdog"] == 1  # once per silence
    assert rig.driver.counters["reconnects"] >= 1
    assert mute in (rig.driver.last_error or "")  # re-opening found the device mute
    core.silent = False
    frames = rig.frames(10, timeout_s=6.0)
    assert not rig.driver.silent
    sent_samples(core, frames)


# ------------------------------------------------------------------------------------------------ options


def test_options_are_checked():
    with pytest.raises(ConfigError, match="unknown option 'bogus'"):
        open_driver("serial:///dev/null?device=fob&bogus=1")
    with pytest.raises(ConfigError, match="device=fob or device=polhemus"):
        open_driver("serial:///dev/null")
    with pytest.raises(ConfigError, match="range_in"):
        open_driver("serial:///dev/null?device=fob&range_in=50")
    with pytest.raises(ConfigError, match="'mode' does not apply"):
        open_driver("serial:///dev/null?device=fob&mode=ascii")
    with pytest.raises(ConfigError, match="names= gives 1 names for 2"):
        open_driver("serial:///dev/null?device=fob&birds=2&names=wrist")
    with pytest.raises(DriverError, match="cannot open"):
        open_driver("serial:///dev/does-not-exist?device=fob")
    assert set(SerialTrackerDriver.options) >= {"device", "baud", "birds", "mode", "range_in", "watchdog_ms"}


def test_names_reach_the_marker_map(rigs):
    core = FlockCore(birds=4, rate_hz=100.0)
    rig = rigs(core, "device=fob&birds=4&names=wrist,elbow,shoulder,sternum&performer=dancer")
    f = rig.frames(1)[0]
    info = rig.driver.streams["dancer"]
    assert f.performer == "dancer" and info.marker_names == ("wrist", "elbow", "shoulder", "sternum")
    assert MarkerMap.from_names(info.marker_names).preset == "model"
    # with the default names, the documented markers.map override does the same
    mm = MarkerMap.from_names(("bird1", "bird2", "bird3", "bird4"),
                              overrides={"wrist": ["bird1"], "elbow": ["bird2"], "shoulder": ["bird3"],
                                         "sternum": ["bird4"]})
    pts = mm.apply(f.positions)
    assert np.allclose(pts[:4], f.positions) and np.allclose(pts[4], f.positions[:3].mean(axis=0))


def test_record_stream_to_c3d(rigs, tmp_path):
    from livelaban.drivers.formats import read_recording
    from livelaban.drivers.formats.c3d import write_c3d
    from livelaban.drivers.record import record_stream

    core = PolhemusCore(stations=2, rate_hz=240.0)
    rig = rigs(core, "device=polhemus&birds=2&rate_hz=240")
    rec = record_stream(rig.driver, n_frames=50)
    path = tmp_path / "polhemus.c3d"
    write_c3d(path, rec)
    back = read_recording(path)
    assert back.marker_names == ("station1", "station2") and back.rate_hz == 240.0
    assert back.n_frames == 50
    k0 = back.first_frame
    truth = _z_up(np.array([core.sent[k0][s] for s in (1, 2)]) * 0.01)
    assert np.abs(back.positions[0] - truth).max() <= 1e-6


def _record_cli(tmp_path, core, query: str, n_frames: int):
    """`livelaban record serial://<pty>?<query> out.c3d --frames n` against `core` on the far side; the C3D."""
    from livelaban.drivers.formats import read_recording

    from livelaban.cli import main

    pair = PtyPair()
    emu = SerialEmulator(core, pair.device_path)
    emu.start()
    out = tmp_path / "take.c3d"
    try:
        assert main(["record", f"serial://{pair.driver_path}?{query}&{FAST}", str(out), "--frames", str(n_frames)]) == 0
    finally:
        emu.stop()
        pair.close()
    return read_recording(out)


def test_livelaban_record_cli_writes_the_flock_stream(tmp_path):
    core = FlockCore(birds=2, rate_hz=100.0)
    back = _record_cli(tmp_path, core, "device=fob&birds=2", 40)
    assert back.marker_names == ("bird1", "bird2") and back.n_frames == 40
    assert back.rate_hz == pytest.approx(100.0, rel=0.1)  # the Flock states no rate: the mean receive period
    truths = {k: _z_up(np.array([v[1], v[2]]) * INCH_M) for k, v in core.sent.items() if len(v) == 2}
    half_step_m = 0.5 * 4 * 36.0 / 32768 * INCH_M
    assert all(_match(truths, p, half_step_m + 1e-6) is not None for p in back.positions)


def test_livelaban_record_cli_writes_the_polhemus_stream(tmp_path):
    core = PolhemusCore(stations=2, rate_hz=240.0)
    back = _record_cli(tmp_path, core, "device=polhemus&birds=2", 48)
    assert back.marker_names == ("station1", "station2") and back.n_frames == 48
    # no rate in the URL: the mean period of the device's whole-millisecond times (4 ms steps, every sixth 5 ms)
    assert back.rate_hz == pytest.approx(240.0, rel=0.01)
    for k in range(back.n_frames):  # row k is the device's frame first_frame + k, to float32 in the file
        truth = _z_up(np.array([core.sent[back.first_frame + k][s] for s in (1, 2)]) * 0.01)
        assert np.abs(back.positions[k] - truth).max() <= 1e-6
