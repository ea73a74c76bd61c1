"""`SerialLink`: a local port read straight from its descriptor (one poll, one read), other pyserial ports
through pyserial; and the arrays of the Liberty fast path's frames."""

from __future__ import annotations

import os
import shutil
import sys
import time
import tty

import numpy as np
import pytest
import serial
from emulators import PolhemusCore, PtyPair
from livelaban.drivers.serial_trackers import SerialLink
from livelaban.drivers.tracker_sessions import PolhemusSession

needs_socat = pytest.mark.skipif(shutil.which("socat") is None, reason="socat is not installed (apt-get install socat)")


@pytest.fixture
def pty():
    pair = PtyPair()
    link = SerialLink(pair.driver_path, 115200)
    device = os.open(pair.device_path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    tty.setraw(device)  # socat makes it raw too, but may not have yet: no CR LF translation of the test bytes
    yield pair, link, device
    link.close()
    os.close(device)
    pair.close()


@needs_socat
def test_local_port_is_read_from_its_descriptor_whatever_came_in_one_read(pty, monkeypatch):
    pair, link, device = pty
    if not sys.platform.startswith("linux"):
        pytest.skip("the descriptor is read on Linux only (elsewhere pyserial reads the port)")
    assert link._fd == link.port.fd

    def no_pyserial_read(*_):
        raise AssertionError("a local port is read from its descriptor, not through pyserial's read")

    monkeypatch.setattr(link.port, "read", no_pyserial_read)
    data = bytes(range(256)) * 8
    os.write(device, data)
    time.sleep(0.2)  # all of it through socat and into the driver end's buffer
    assert link.read(1.0) == data  # 2048 bytes, one read
    os.write(device, b"LY")
    assert link.read(1.0) == b"LY"
    link.write(b"P")  # and the other way
    time.sleep(0.1)
    assert os.read(device, 16) == b"P"


@needs_socat
def test_local_port_read_waits_its_timeout_and_no_longer(pty):
    _, link, device = pty
    t = time.monotonic()
    assert link.read(0.0) == b""
    assert time.monotonic() - t < 0.05
    t = time.monotonic()
    assert link.read(0.1) == b""
    assert 0.09 <= time.monotonic() - t < 0.5
    t = time.monotonic()
    assert link.read(-1.0) == b""  # a negative timeout is no wait, never an endless one
    assert time.monotonic() - t < 0.05
    os.write(device, b"late")  # bytes that come while it waits end the wait
    t = time.monotonic()
    assert link.read(2.0) == b"late" and time.monotonic() - t < 1.0


@needs_socat
def test_local_port_gone_is_a_serial_exception(pty):
    pair, link, _ = pty
    pair.close()  # socat ends: the driver's end hangs up
    t = time.monotonic()
    with pytest.raises(serial.SerialException) as info:
        for _ in range(20):  # bytes in flight may still come first
            link.read(1.0)
    assert isinstance(info.value, OSError)  # what the reader thread catches to reconnect
    assert "read failed" in str(info.value) or "returned no data" in str(info.value)
    assert time.monotonic() - t < 2.0


@needs_socat
def test_closed_link_reads_nothing_from_a_stale_descriptor(pty):
    _, link, _ = pty
    link.close()
    with pytest.raises(serial.SerialException):
        link.read(0.0)
    link.close()  # twice is fine


def test_pyserial_url_is_read_through_pyserial_timeout_set_once():
    link = SerialLink("loop://", 115200)
    try:
        assert link._fd is None
        link.write(b"abc")
        assert link.read(0.5) == b"abc"
        calls = []
        port_class = type(link.port)
        setter = port_class.timeout.fset

        def counting(port, value):
            calls.append(value)
            setter(port, value)

        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(port_class, "timeout", property(port_class.timeout.fget, counting))
            t = time.monotonic()
            assert link.read(0.05) == b"" and link.read(0.05) == b""
            assert time.monotonic() - t >= 0.09
            link.write(b"xyz")
            assert link.read(0.05) == b"xyz"
        assert calls == [0.05]  # only when the timeout changes (setting it reconfigures the port)
    finally:
        link.close()


def _emulated(n_cycles: int, stations: int) -> bytes:
    core = PolhemusCore(stations=stations, rate_hz=240.0)
    core.receive(b"F1\rU1\rO*,2,7,8,9,0\rC\r", 0.0)
    return b"".join(core.tick((k + 0.5) / 240.0) for k in range(n_cycles))


def test_fast_path_frames_have_their_own_writable_float32_rows():
    data = _emulated(6, 3)
    fast, general = PolhemusSession(stations=3), PolhemusSession(stations=3)
    general._cycles = None
    a, b = fast.feed(data, 1.0), general.feed(data, 1.0)  # six cycles in one read
    assert len(a) == len(b) == 6
    for fa, fb in zip(a, b):
        assert fa.positions.dtype == np.float32 and fa.positions.shape == (3, 3)
        assert fa.positions.flags.writeable and fa.positions.flags.c_contiguous
        assert fa.positions.tobytes() == fb.positions.tobytes()
    before = a[3].positions.copy()
    a[2].positions[:] = np.nan  # a consumer writing into one frame touches no other
    assert np.array_equal(a[3].positions, before) and np.isfinite(a[1].positions).all()
