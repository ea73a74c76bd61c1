"""Faults of the soak (`bench/soak_faults.py`) that a test shows cheaply, each on real sockets: the NatNet driver
reading the soak's loopback server (`bench/natnet_soak.py`) through a garbage burst, a server restart and a
performer vanishing and returning. (The loop's side of a restart, a new take, is in `test_pipeline.py`; a full
disk while recording in `test_record.py`; an OSC target going away in `test_pipeline.py` and `test_osc.py`.)"""

import threading
from pathlib import Path

import numpy as np
import pytest
from livelaban.drivers.base import open_driver

from bench.natnet_soak import NatNetSoakServer

DEMO = Path(__file__).resolve().parents[1] / "replay" / "demo.c3d"


@pytest.fixture()
def served():
    server = NatNetSoakServer(DEMO, n_performers=2)
    stop = threading.Event()
    thread = threading.Thread(target=server.serve, args=(stop,), daemon=True)
    with open_driver(server.url + "&queue=4096") as driver:
        thread.start()
        yield server, driver
        stop.set()
        thread.join(5.0)


def _read(driver, n: int, timeout_s: float = 15.0, who: str | None = None) -> list:
    """The next `n` frames (of performer `who`, if given), or as many as came within the timeout."""
    import time

    out, end = [], time.monotonic() + timeout_s
    while len(out) < n and time.monotonic() < end:
        frame = driver.read(0.1)
        if frame is not None and (who is None or frame.performer == who):
            out.append(frame)
    return out


def _expected(server, frame) -> np.ndarray:
    p = server.names.index(frame.performer)
    return server.positions[(frame.index + server.time_offsets[p]) % len(server.positions)] + server.space_offsets[p]


def test_the_soak_server_serves_offset_copies_of_the_demo(served):
    server, driver = served
    frames = _read(driver, 40)
    assert len(frames) == 40 and set(driver.streams) == {"P00", "P01"}
    assert driver.streams["P00"].rate_hz == server.rate_hz == 100.0
    for f in frames:
        np.testing.assert_array_equal(f.positions, _expected(server, f))
    a, b = (next(f for f in frames if f.performer == p) for p in ("P00", "P01"))
    assert not np.allclose(a.positions - server.space_offsets[0], b.positions - server.space_offsets[1])


def test_a_garbage_burst_is_counted_malformed_and_frames_go_on_unharmed(served):
    server, driver = served
    assert len(_read(driver, 20)) == 20
    before = driver.counters["malformed"]
    assert server.garbage(400) == 400
    after = _read(driver, 60)
    assert len(after) == 60
    assert driver.counters["malformed"] - before == 400  # every garbage datagram counted, none taken as data
    for f in after:
        np.testing.assert_array_equal(f.positions, _expected(server, f))


def test_a_server_restart_is_survived_and_the_new_take_comes_from_frame_0(served):
    server, driver = served
    first = _read(driver, 600)  # 3 s: the restarted server's numbers (from 0) come back below the last one
    assert len(first) == 600
    server.restart(down_s=1.5)
    later = first[-1:] + _read(driver, 1200, timeout_s=20.0)
    back = [k for k in range(1, len(later)) if later[k].index < later[k - 1].index - 1]  # the rewind
    assert back, f"no frame of the restarted server; counters {driver.counters}"
    new = later[back[0]:]
    assert len(new) > 50 and driver.counters["reconnects"] >= 1 and driver.counters["rewinds"] >= 1
    assert server.restarts == 1 and min(f.index for f in new) < 300  # the numbering started again near 0
    for f in new:
        np.testing.assert_array_equal(f.positions, _expected(server, f))


def test_a_vanished_performer_returns_and_the_others_never_stop(served):
    server, driver = served
    assert len(_read(driver, 20)) == 20
    at = server.next_frame
    server.vanish(0, 1.0)
    frames = [f for f in _read(driver, 1200, timeout_s=20.0) if f.index >= at]
    p0 = [f.index for f in frames if f.performer == "P00"]
    p1 = [f.index for f in frames if f.performer == "P01"]
    assert p0 and p1 and p0[-1] > at + 110  # P00 came back
    assert not [k for k in p0 if at + 3 <= k < at + 90]  # about a second (100 frames) of P00 missing
    assert p1 == list(range(p1[0], p1[-1] + 1)) and p1[0] <= at + 3  # P01 had every frame meanwhile
