"""Show control over OSC (`livelaban/control.py`): every message sent by liblo's `oscsend`, as a rig sends it,
applied by a real pipeline on the demo session; pongs read by liblo's `oscdump`."""

import re
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from livelaban.drivers.base import open_driver
from oscpeer import Dump, needs_oscdump

from livelaban.config import Config
from livelaban.control import Control, ControlListener, LoopTap, parse_udp
from livelaban.errors import ConfigError
from livelaban.output.events import Mark, Status
from livelaban.output.osc import build
from livelaban.pipeline import Pipeline
from livelaban.wiring import chain_factory, load_model

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "replay" / "demo.c3d"
OSCSEND = shutil.which("oscsend")
needs_oscsend = pytest.mark.skipif(OSCSEND is None, reason="liblo's oscsend is not installed (liblo-tools)")


class Collect:
    """A sink that keeps what it is sent."""

    def __init__(self) -> None:
        self.events: list = []

    def send(self, event) -> None:
        self.events.append(event)

    def close(self) -> None:
        pass


def oscsend(port: int, address: str, *typed) -> None:
    """liblo's oscsend to 127.0.0.1:port; `typed` is the type string then the values, as on its command line."""
    subprocess.run([OSCSEND, "127.0.0.1", str(port), address, *map(str, typed)], check=True, timeout=10)


def wait_for(check, timeout_s: float = 5.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not check():
        if time.monotonic() > deadline:
            pytest.fail("condition not met in time")
        time.sleep(0.01)


@pytest.fixture
def rig():
    """A pipeline on the demo's first 12 s (replayed as fast as it goes) behind a LoopTap, a Control and
    its listener on an ephemeral port, and a sink collecting the events."""
    driver = open_driver(f"replay:{DEMO}?speed=0&end_s=12")
    tap = LoopTap(driver)
    control, sink, logged = Control(log=lambda m: logged.append(m)), Collect(), []
    cfg = Config()
    pipe = Pipeline(tap, chain_factory(cfg, load_model(cfg)), [sink, control], status_interval_s=0.05)
    control.attach(pipe, tap)
    listener = ControlListener("udp://127.0.0.1:0", control)
    try:
        yield pipe, tap, control, listener, sink, logged
    finally:
        listener.close()
        driver.close()


def _step(pipe, tap, n: int) -> int:
    """Read and process `n` reads as the loop does; return how many gave a frame."""
    got = 0
    for _ in range(n):
        frame = tap.read(0.1)
        if frame is not None:
            pipe.step(frame)
            got += 1
    return got


def _sent(listener, n: int) -> None:
    wait_for(lambda: listener.counters["packets"] >= n)


def test_parse_udp():
    assert parse_udp("udp://0.0.0.0:9001") == ("0.0.0.0", 9001)
    assert parse_udp("127.0.0.1:0") == ("127.0.0.1", 0)
    assert parse_udp("9002") == ("127.0.0.1", 9002)
    for bad in ("tcp://127.0.0.1:9000", "udp://127.0.0.1", "udp://h:99999", "udp://h:1/x", "udp://h:1?a=b"):
        with pytest.raises(ConfigError, match="udp://HOST:PORT"):
            parse_udp(bad)


def test_a_port_in_use_is_a_config_error():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        with pytest.raises(ConfigError, match="cannot listen"):
            ControlListener(f"udp://127.0.0.1:{s.getsockname()[1]}", Control())


@needs_oscsend
def test_reset_one_performer_and_all(rig):
    pipe, tap, control, listener, sink, logged = rig
    assert _step(pipe, tap, 50) == 50 and set(pipe.chains) == {"0"}
    old = pipe.chains["0"]
    oscsend(listener.address[1], "/livelaban/control/reset", "s", "nobody")
    _sent(listener, 1)
    _step(pipe, tap, 1)
    assert pipe.chains["0"] is old and control.counters["unknown_performer"] == 1
    assert any("no performer 'nobody'" in m for m in logged)
    oscsend(listener.address[1], "/livelaban/control/reset", "s", "0")
    _sent(listener, 2)
    _step(pipe, tap, 1)  # applied before the read; the frame read starts a new chain at model frame 0
    assert pipe.chains["0"] is not old and pipe.chains["0"].n_model_frames <= 1
    first_t = pipe.chains["0"].first_t_s
    _step(pipe, tap, 20)
    oscsend(listener.address[1], "/livelaban/control/reset")
    _sent(listener, 3)
    _step(pipe, tap, 1)
    assert pipe.chains["0"].first_t_s > first_t and control.counters["reset"] == 3


@needs_oscsend
def test_pause_drops_frames_and_resume_starts_afresh(rig):
    pipe, tap, control, listener, sink, logged = rig
    _step(pipe, tap, 30)
    oscsend(listener.address[1], "/livelaban/control/pause")
    _sent(listener, 1)
    frames_before = pipe.counters["frames"]
    assert _step(pipe, tap, 40) == 0  # every read drops its frame while paused
    assert tap.tap_counters["paused_frames"] == 40 and pipe.counters["frames"] == frames_before
    assert control.paused
    oscsend(listener.address[1], "/livelaban/control/resume")
    _sent(listener, 2)
    assert _step(pipe, tap, 10) == 10 and not control.paused
    chain = pipe.chains["0"]
    assert chain.first_t_s == pytest.approx((30 + 40) / 100.0)  # the demo is 100 Hz; frame 70 starts anew
    assert logged[-2:] == ["control: reset every performer", "control: resumed"]


@needs_oscsend
@needs_oscdump
def test_ping_is_answered_with_pong_and_status(rig):
    pipe, tap, control, listener, sink, logged = rig
    dump = Dump("udp")
    try:
        oscsend(listener.address[1], "/livelaban/control/ping", "i", dump.port)  # before any status
        (addr, tags, values), = dump.messages(1)
        assert (addr, tags) == ("/livelaban/control/pong", "fiiiifiii")
        assert values[-2:] == ["0", "0"]  # valid_mask 0: no fps or latency yet; not paused
        list(pipe.run(max_frames=300))  # the loop itself, with its status every 0.05 s
        status = [e for e in sink.events if isinstance(e, Status)][-1]
        oscsend(listener.address[1], "/livelaban/control/pause")
        _sent(listener, 2)
        _step(pipe, tap, 1)
        oscsend(listener.address[1], "/livelaban/control/ping", "s", f"udp://127.0.0.1:{dump.port}")
        (addr, tags, values), = dump.messages(1)
        assert addr == "/livelaban/control/pong"
        assert int(values[1]) == status.frames and float(values[0]) == pytest.approx(status.fps, rel=1e-6)
        assert values[-2:] == ["3", "1"]  # fps and latency real; paused
        wait_for(lambda: listener.counters["pongs"] == 2)  # counted by the listener once sendto returned
    finally:
        dump.close()


def test_ping_without_reply_address_answers_the_sender(rig):
    *_, listener, sink, logged = rig
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.settimeout(3.0)
        s.sendto(build("/livelaban/control/ping", []), listener.address)
        data, sender = s.recvfrom(4096)
    assert sender == listener.address and data.startswith(b"/livelaban/control/pong\0")


@needs_oscsend
def test_mark_goes_to_every_sink_with_the_newest_frame_time(rig):
    pipe, tap, control, listener, sink, logged = rig
    oscsend(listener.address[1], "/livelaban/control/mark", "s", "before any frame")
    _sent(listener, 1)
    _step(pipe, tap, 1)
    _step(pipe, tap, 99)
    oscsend(listener.address[1], "/livelaban/control/mark", "s", "scene 2, cue 14")
    _sent(listener, 2)
    _step(pipe, tap, 1)
    marks = [e for e in sink.events if isinstance(e, Mark)]
    assert marks[0].name == "before any frame" and marks[0].frames == 0 and marks[0].t_s != marks[0].t_s
    assert marks[1] == Mark("scene 2, cue 14", 0.99, 100)  # 100 frames read, the last at 0.99 s
    assert pipe.counters["sink_errors"] == 0


@needs_oscsend
def test_bad_packets_are_counted_and_logged_once(rig):
    pipe, tap, control, listener, sink, logged = rig
    port = listener.address[1]
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.sendto(b"not osc at all", listener.address)
        s.sendto(b"\x00\x01garbage", listener.address)
    oscsend(port, "/livelaban/control/jump")
    oscsend(port, "/other/thing", "i", 3)
    oscsend(port, "/livelaban/control/mark", "i", 3)
    oscsend(port, "/livelaban/control/mark")
    oscsend(port, "/livelaban/control/pause", "i", 1)
    oscsend(port, "/livelaban/control/ping", "i", 0)
    _sent(listener, 8)
    assert listener.counters["malformed"] == 2 and listener.counters["unknown"] == 2
    assert listener.counters["bad_args"] == 4
    assert len([m for m in logged if "skipped" in m]) == 3  # once per kind
    assert _step(pipe, tap, 5) == 5 and not control.paused and control.counters["mark"] == 0


@needs_oscsend
@needs_oscdump
def test_run_control_end_to_end(tmp_path):
    """`livelaban run --control`: a mark sent with oscsend is printed and sent over OSC as /livelaban/mark."""
    dump = Dump("udp")
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    proc = subprocess.Popen(
        [sys.executable, "-m", "livelaban.cli", "run", f"replay:{DEMO}?speed=1&end_s=8",
         "--osc", f"udp://127.0.0.1:{dump.port}", "--control", f"udp://127.0.0.1:{port}"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        for line in proc.stderr:
            if "control on udp://" in line:
                break
        time.sleep(1.0)
        oscsend(port, "/livelaban/control/mark", "s", "house lights")
        out, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    try:
        assert proc.returncode == 0, err
        line, = [ln for ln in out.splitlines() if ln.startswith("mark")]
        assert re.fullmatch(r"mark +'house lights'  t +\d+\.\d\d s  after \d+ frames", line)
        marks = []
        while not marks:
            msg = dump.messages(1)[0]
            if msg[0] == "/livelaban/mark":
                marks.append(msg)
        assert marks[0][1] == "sfii" and marks[0][2][0] == "house lights" and marks[0][2][3] == "1"
        assert boundaries_printed(out) > 0
    finally:
        dump.close()


def boundaries_printed(out: str) -> int:
    return sum(1 for ln in out.splitlines() if ln.startswith("boundary"))


def test_a_hook_that_raises_is_counted_and_the_loop_goes_on():
    logged = []

    def broken():
        raise KeyError("oops")

    with open_driver(f"replay:{DEMO}?speed=0&end_s=1") as driver:
        tap = LoopTap(driver, [broken], log=logged.append)
        frames = [tap.read(0.1) for _ in range(5)]
    assert all(f is not None for f in frames) and [f.index for f in frames] == list(range(5))
    assert tap.tap_counters["hook_errors"] == 5 and len(logged) == 1 and "KeyError" in logged[0]
