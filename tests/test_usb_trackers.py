"""usb:// against a pyusb backend that plays the device side of the bulk transfers."""

from __future__ import annotations

import time
from types import SimpleNamespace

import numpy as np
import pytest
import usb.core
from drivertools import wait_until
from emulators import FlockCore, PolhemusCore, TrackerUsbBackend, sent_samples
from livelaban.drivers import fob_protocol as fob
from livelaban.drivers.base import driver_class
from livelaban.drivers.usb_trackers import UsbTrackerDriver

from livelaban.errors import ConfigError, DriverError

INCH_M = 0.0254


def _z_up(p: np.ndarray) -> np.ndarray:
    return p * np.array([1.0, -1.0, -1.0])


def _frames(drv, n: int, timeout_s: float = 5.0) -> list:
    out, deadline = [], time.monotonic() + timeout_s
    while len(out) < n and time.monotonic() < deadline:
        f = drv.read(0.1)
        if f is not None:
            out.append(f)
    assert len(out) == n, f"got {len(out)} of {n} frames; counters {drv.counters}"
    return out


@pytest.fixture
def drivers():
    made = []

    def make(*args, **kwargs):
        d = UsbTrackerDriver(*args, **kwargs)
        made.append(d)
        return d

    yield make
    for d in made:
        d.close()


def test_the_backend_is_a_device_pyusb_can_use():
    be = TrackerUsbBackend(PolhemusCore(), "polhemus-liberty")
    dev = usb.core.find(idVendor=0x0F44, idProduct=0xFF20, backend=be)
    assert dev is not None and (dev.idVendor, dev.idProduct) == (0x0F44, 0xFF20)
    intf = dev.get_active_configuration()[(0, 0)]
    assert sorted(e.bEndpointAddress for e in intf) == [0x04, 0x88]
    assert usb.core.find(idVendor=0x0F44, idProduct=0xEF20, backend=be) is None


@pytest.mark.parametrize("mode", ["binary", "ascii"])
def test_polhemus_liberty_over_bulk_transfers(drivers, mode):
    core = PolhemusCore(stations=3, rate_hz=240.0)
    be = TrackerUsbBackend(core, "polhemus-liberty")
    drv = drivers("polhemus-liberty", backend=be, birds=3, mode=mode, settle_ms=10)
    frames = _frames(drv, 50)
    assert be.claimed == {0}
    sent = b"".join(be.writes)
    term = b"0" if mode == "binary" else b"1"
    assert b"O*,2,7,8,9," + term + b"\r" in sent and b"U1\r" in sent and sent.endswith(b"C\r")
    assert drv.streams["0"].marker_names == ("station1", "station2", "station3")
    tol = 1e-6 if mode == "binary" else 0.0005 * 0.01 + 1e-6
    for f in frames:
        truth = _z_up(np.array([core.sent[f.index][s] for s in (1, 2, 3)]) * 0.01)
        assert np.abs(f.positions - truth).max() <= tol
        assert f.t_s == pytest.approx(round(f.index * 1000 / 240.0) / 1000.0)
    assert drv.counters["malformed"] == 0 and drv.counters["dropped"] == 0


def test_polhemus_patriot_is_found_by_its_product_id(drivers):
    core = PolhemusCore(stations=2, tag=b"PA", rate_hz=60.0)
    be = TrackerUsbBackend(core, "polhemus-patriot")
    drv = drivers("polhemus-patriot", backend=be, birds=2, settle_ms=10)
    frames = _frames(drv, 10)
    assert drv.session.tag == b"PA"
    assert all(np.isfinite(f.positions).all() for f in frames)
    with pytest.raises(DriverError, match=r"no Polhemus Liberty \(0f44:ff20\) found"):
        UsbTrackerDriver("polhemus-liberty", backend=be)  # a Patriot is plugged in, not a Liberty


def test_trakstar_flock_commands_over_bulk_transfers(drivers):
    core = FlockCore(birds=2, rate_hz=80.0)
    be = TrackerUsbBackend(core, "trakstar", max_packet=512)
    drv = drivers("trakstar", backend=be, birds=2, settle_ms=10)
    frames = _frames(drv, 30)
    sent = b"".join(be.writes)
    assert bytes([0xF1, 0x59]) in sent and bytes([0xF2, 0x59]) in sent  # sensors 1, 2: position/angles
    assert sent.startswith(bytes([0x42, 0x4F, fob.SOFTWARE_REVISION])) and sent.endswith(b"@")
    half_step_m = 0.5 * 4 * 36.0 / 32768 * INCH_M
    for f in frames:
        truth = _z_up(np.array([core.sent[core.first_streamed + f.index][a] for a in (1, 2)]) * INCH_M)
        assert np.abs(f.positions - truth).max() <= half_step_m + 1e-6
    assert drv.streams["0"].marker_names == ("bird1", "bird2")


def test_unplugged_at_open_is_a_clear_error():
    be = TrackerUsbBackend(FlockCore(), "trakstar")
    be.unplug()
    with pytest.raises(DriverError, match=r"no Ascension trakSTAR \(04b4:1005\) found: is it plugged in"):
        UsbTrackerDriver("trakstar", backend=be)
    with pytest.raises(ConfigError, match="unknown device 'polhemus-viper'"):
        UsbTrackerDriver("polhemus-viper", backend=be)
    with pytest.raises(ConfigError, match="unknown option 'baud'"):
        UsbTrackerDriver("trakstar", backend=be, baud=9600)
    with pytest.raises(ConfigError, match=r"usb: option index='-1': must be >= 0, got '-1'"):  # not the last one
        UsbTrackerDriver.parse_options({"index": "-1"})
    assert driver_class("usb") is UsbTrackerDriver


# ------------------------------------------------------------------------------------------------ faults

# Two sensors behind each device's bulk endpoints: the core (the device), and what a re-open into a mute one
# reports. The trakSTAR runs its two sensors in group mode (records carry their address byte).
USB_PEERS = {
    "polhemus-liberty": (lambda: PolhemusCore(stations=2, rate_hz=240.0), "no binary record in answer to P"),
    "trakstar": (lambda: FlockCore(birds=2, rate_hz=100.0), "no answer to EXAMINE"),
}
USB_FAST = dict(birds=2, settle_ms=10, init_ms=300)


def _rig(drivers, kind: str, **opts):
    make_core, _ = USB_PEERS[kind]
    core = make_core()
    be = TrackerUsbBackend(core, kind, max_packet=512 if kind == "trakstar" else 64)
    return core, be, drivers(kind, backend=be, **{**USB_FAST, **opts})


def _whole(frames) -> list:
    return [f for f in frames if np.isfinite(f.positions).all()]


@pytest.mark.parametrize("kind", sorted(USB_PEERS))
def test_usb_garbage_burst_resyncs_and_counts(drivers, kind):
    core, be, drv = _rig(drivers, kind)
    sent_samples(core, _frames(drv, 10))
    c0 = dict(drv.counters)
    noise = np.random.default_rng(4321).integers(0, 256, 700, dtype=np.uint8).tobytes()
    core.inject(noise + (b"LY\x02C" if kind == "polhemus-liberty" else b""))  # ends in half a header
    frames = _frames(drv, 60)
    c = drv.counters
    assert c["garbage_bytes"] - c0["garbage_bytes"] >= 300 and c["malformed"] > c0["malformed"]
    assert c["incomplete"] - c0["incomplete"] <= 1  # at most the cycle the noise landed in
    samples = sent_samples(core, _whole(frames))  # nothing made up from the noise...
    assert len(samples) >= 59
    assert samples[-50:] == list(range(samples[-50], samples[-50] + 50))  # ...and nothing lost once back in sync


@pytest.mark.parametrize("kind", sorted(USB_PEERS))
def test_usb_truncated_record_is_counted_and_skipped(drivers, kind):
    core, be, drv = _rig(drivers, kind)
    _frames(drv, 5)
    c0 = dict(drv.counters)
    core.truncate_next(20 if kind == "polhemus-liberty" else 7)  # sensor 1's next record: 20 of 45 / 7 of 13 bytes
    frames = _frames(drv, 40)
    c = drv.counters
    assert c["malformed"] - c0["malformed"] >= 1
    assert c["incomplete"] - c0["incomplete"] == 1  # one frame lacks sensor 1: a NaN row, counted
    assert c["dropped"] == c0["dropped"]  # sensor 2 of that cycle still carries its frame number
    cut = [f for f in frames if not np.isfinite(f.positions).all()]
    assert len(cut) <= 1
    for f in cut:  # the sensor whose record was cut is NaN, the other one is right
        assert np.isnan(f.positions[0]).all() and np.isfinite(f.positions[1]).all() and f.records[0] is None
    whole = _whole(frames)
    samples = sent_samples(core, whole)
    assert len(samples) == len(set(samples)) and samples == sorted(samples)


def test_usb_liberty_frame_number_gap_is_counted_as_dropped(drivers):
    core, be, drv = _rig(drivers, "polhemus-liberty")
    before = _frames(drv, 5)
    c0 = dict(drv.counters)
    core.skip(7)
    frames = _frames(drv, 40)
    c = drv.counters
    assert c["dropped"] - c0["dropped"] == 7
    assert c["malformed"] == c0["malformed"] and c["incomplete"] == c0["incomplete"] == 0
    idx = [f.index for f in before + frames]
    steps = [b - a for a, b in zip(idx, idx[1:])]
    assert sorted(set(steps)) == [1, 8] and steps.count(8) == 1
    sent_samples(core, frames)


@pytest.mark.parametrize("kind", sorted(USB_PEERS))
def test_usb_silent_device_fires_watchdog_then_resumes(drivers, kind):
    core, be, drv = _rig(drivers, kind, watchdog_ms=300)
    _frames(drv, 5)
    core.silent = True  # bulk IN reads now time out, commands go unanswered
    t0 = time.monotonic()
    while drv.counters["watchdog"] == 0 and time.monotonic() - t0 < 2.0:
        drv.read(0.05)
    fired_s = time.monotonic() - t0
    assert drv.counters["watchdog"] == 1 and drv.silent
    assert 0.25 <= fired_s <= 1.5
    while drv.read(0.0) is not None:
        pass
    t = time.monotonic()
    assert drv.read(0.3) is None and time.monotonic() - t < 0.6  # no hang
    assert wait_until(lambda: USB_PEERS[kind][1] in (drv.last_error or ""), 2.0)  # re-opened: found it mute
    assert drv.counters["watchdog"] == 1 and drv.counters["reconnects"] >= 1  # one watchdog per silence
    core.silent = False
    frames = _frames(drv, 10, timeout_s=6.0)
    assert not drv.silent
    sent_samples(core, _whole(frames))


@pytest.mark.parametrize("kind", sorted(USB_PEERS))
def test_unplugged_while_running_reconnects_when_back(drivers, kind):
    core, be, drv = _rig(drivers, kind)
    _frames(drv, 10)
    be.unplug()
    assert wait_until(lambda: drv.counters["reconnects"] >= 1)
    while drv.read(0.0) is not None:
        pass
    t0 = time.monotonic()
    while drv.counters["reconnects"] < 3 and time.monotonic() - t0 < 3.0:
        t = time.monotonic()
        assert drv.read(0.05) is None and time.monotonic() - t < 0.5  # no frame, no hang, no exception
    assert drv.counters["reconnects"] >= 3  # each attempt to find it again is counted
    label = "Polhemus Liberty (0f44:ff20)" if kind == "polhemus-liberty" else "Ascension trakSTAR (04b4:1005)"
    assert f"no {label} found" in drv.last_error
    be.replug()
    frames = _frames(drv, 10, timeout_s=6.0)
    samples = sent_samples(core, _whole(frames))
    assert len(samples) >= 9
    if kind == "polhemus-liberty":
        assert drv.counters["dropped"] > 0  # frame numbers went on while it was away


@pytest.mark.parametrize("kind", sorted(USB_PEERS))
def test_usb_bulk_in_pipe_error_reopens_and_resumes(drivers, kind):
    core, be, drv = _rig(drivers, kind)
    _frames(drv, 10)
    r0 = drv.counters["reconnects"]
    be.stall_reads(1)  # the next bulk IN transfer fails as a halted endpoint does
    assert wait_until(lambda: drv.counters["reconnects"] > r0)
    assert "Pipe error" in drv.last_error
    frames = _frames(drv, 20, timeout_s=6.0)
    samples = sent_samples(core, _whole(frames))
    assert len(samples) >= 19 and samples == sorted(samples)
    assert drv.counters["reconnects"] == r0 + 1 and drv.counters["watchdog"] == 0  # one re-open, no silence


@pytest.mark.parametrize("kind", sorted(USB_PEERS))
def test_usb_device_power_cycled_reconnects_to_the_fresh_one(drivers, kind):
    core, be, drv = _rig(drivers, kind)
    _frames(drv, 10)
    be.unplug()
    assert wait_until(lambda: drv.counters["reconnects"] >= 1)
    core2 = USB_PEERS[kind][0]()  # back in its power-up state (Polhemus: ASCII, inches; numbering from 0)
    be.core = core2
    be.replug()
    while drv.read(0.0) is not None:
        pass
    frames = _frames(drv, 20, timeout_s=6.0)
    samples = sent_samples(core2, _whole(frames))  # configured again, and decoded right
    assert len(samples) >= 19 and samples == sorted(samples)
    if kind == "polhemus-liberty":
        assert core2.binary and core2.centimetres and drv.counters["rewinds"] >= 1


def test_close_twice_then_end_of_stream():
    from livelaban.errors import EndOfStream

    be = TrackerUsbBackend(FlockCore(), "trakstar")
    drv = UsbTrackerDriver("trakstar", backend=be, settle_ms=10)
    _frames(drv, 3)
    drv.close()
    drv.close()
    assert be.claimed == set()  # the interface was released
    with pytest.raises(EndOfStream):
        while True:
            drv.read(0.0)


def test_doctests():
    import doctest

    from livelaban.drivers import fob_protocol, polhemus_stream, tracker_sessions

    for module in (fob_protocol, polhemus_stream, tracker_sessions):
        result = doctest.testmod(module)
        assert result.failed == 0 and result.attempted > 0, module.__name__


@pytest.mark.parametrize("kind", sorted(USB_PEERS))
def test_livelaban_record_cli_over_usb(kind, tmp_path, monkeypatch):
    """``livelaban record usb://... out.c3d`` as a user runs it: the URL names no backend, so pyusb's own backend
    lookup (`usb.core.find` asks libusb1 first) is pointed at the device-side backend; the CLI, the driver and
    `usb.core.find` run unchanged."""
    import usb.backend.libusb1
    from livelaban.drivers.formats import read_recording

    from livelaban.cli import main

    make_core, _ = USB_PEERS[kind]
    core = make_core()
    be = TrackerUsbBackend(core, kind, max_packet=512 if kind == "trakstar" else 64)
    monkeypatch.setattr(usb.backend.libusb1, "get_backend", lambda *a, **k: be)
    out = tmp_path / f"{kind}.c3d"
    url = f"usb://{kind}?birds=2&settle_ms=10"
    assert main(["record", url, str(out), "--frames", "40"]) == 0
    assert be.claimed == set() and be.writes  # the device was configured over bulk OUT, and released
    back = read_recording(out)
    prefix = "station" if kind == "polhemus-liberty" else "bird"
    assert back.marker_names == (f"{prefix}1", f"{prefix}2") and back.n_frames == 40
    rows = [SimpleNamespace(index=back.first_frame + k, positions=back.positions[k]) for k in range(back.n_frames)]
    samples = sent_samples(core, rows)  # every row is the device's sample, to the format's resolution
    assert samples == list(range(samples[0], samples[0] + 40))
    if kind == "trakstar":  # the Flock protocol states no rate: from the receive times
        assert back.rate_hz == pytest.approx(100.0, rel=0.5)
