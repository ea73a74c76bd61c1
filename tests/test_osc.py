"""OSC output against a real, independent peer: liblo's `oscdump`, over UDP and TCP (both framings)."""

import math
import queue
import re
import shutil
import socket
import struct
import subprocess
import threading
import time
from pathlib import Path

import pytest
from oscpeer import Dump, as_dumped, free_port, needs_oscdump
from pythonosc import slip
from pythonosc.osc_message import OscMessage

from livelaban.errors import ConfigError, LivelabanError
from livelaban.output.events import Boundary, Segment, Status
from livelaban.output.osc import OscSink, build, encode, parse_target

PD = shutil.which("pd")
DOCS = Path(__file__).resolve().parents[1] / "docs" / "osc.md"
MAX_SEND_S = 0.05  # a send slower than this is blocking (loose on purpose: a behaviour check, not a benchmark)
NAN = math.nan

BOUNDARIES = [
    Boundary(frame=90, t_s=3.0, strength=41.5, decided_at=95, status="provisional", performer="0"),
    Boundary(frame=90, t_s=3.0, strength=44.25, decided_at=195, status="final", performer="0"),
    Boundary(frame=217, t_s=7.2333, strength=12.0, decided_at=222, status="provisional", performer="dancer b"),
    Boundary(frame=217, t_s=7.2333, strength=12.0, decided_at=322, status="retracted", performer="dancer b"),
    Boundary(frame=2**31 - 1, t_s=3600.123456, strength=0.001, decided_at=2**31 - 1, status="final"),
]
SEGMENTS = [
    Segment(start=90, end=301, t_start_s=3.0, t_end_s=10.0333, effort=(0.5, -0.25, 0.125, -1.0), decided_at=406),
    Segment(start=301, end=350, t_start_s=10.0333, t_end_s=11.6667, effort=(0.3, NAN, -0.7, NAN), decided_at=455,
            performer="dancer b"),
    Segment(start=350, end=380, t_start_s=11.6667, t_end_s=12.6667, effort=(NAN,) * 4, decided_at=485),
]
STATUSES = [
    Status(fps=29.97, frames=900, dropped=3, malformed=1, skipped=2, latency_ms=4.75, performers=2),
    Status(fps=NAN, frames=0, dropped=0, malformed=0, skipped=0, latency_ms=math.inf, performers=0),
]
EVENTS = [*BOUNDARIES, *SEGMENTS, *STATUSES]


@pytest.fixture
def dumps():
    started = []

    def start(proto: str, port: int | None = None) -> Dump:
        started.append(Dump(proto, port))
        return started[-1]

    yield start
    for dump in started:
        dump.close()


def _send_all(sink: OscSink, events) -> float:
    """Send each event, returning the slowest send's duration."""
    slowest = 0.0
    for event in events:
        t0 = time.perf_counter()
        sink.send(event)
        slowest = max(slowest, time.perf_counter() - t0)
    return slowest


def _wait_for(condition, timeout_s: float = 2.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)
    return True


# --- the schema, without a peer ---------------------------------------------------------------------


def test_encode_follows_the_schema():
    assert encode(BOUNDARIES[2]) == (
        "/livelaban/boundary",
        [("s", "dancer b"), ("i", 217), ("f", struct.unpack(">f", struct.pack(">f", 7.2333))[0]),
         ("f", 12.0), ("i", 222), ("s", "provisional")],
    )
    address, args = encode(SEGMENTS[1], prefix="/stage/left")
    assert address == "/stage/left/segment"
    assert [tag for tag, _ in args] == list("siiffffffi")
    values = [v for _, v in args]
    assert values[:3] == ["dancer b", 301, 350]
    assert values[5:] == [pytest.approx(0.3), 0.0, pytest.approx(-0.7), 0.0, 0b0101]  # time, flow missing
    assert encode(SEGMENTS[0])[1][-1] == ("i", 0b1111) and encode(SEGMENTS[2])[1][-1] == ("i", 0)
    address, args = encode(STATUSES[0], prefix="")
    assert address == "/status" and [tag for tag, _ in args] == list("fiiiifii")
    assert [v for _, v in args] == [pytest.approx(29.97), 900, 3, 1, 2, 4.75, 2, 0b11]
    assert [v for _, v in encode(STATUSES[1])[1]] == [0.0, 0, 0, 0, 0, 0.0, 0, 0]  # NaN fps, inf latency


def test_floats_are_float32_and_bytes_carry_only_f_i_s():
    for event in EVENTS:
        address, args = encode(event)
        msg = OscMessage(build(address, args))
        assert msg.address == address
        assert msg.dgram[len(address):].split(b",", 1)[1].split(b"\0", 1)[0] == "".join(t for t, _ in args).encode()
        assert msg.params == [v for _, v in args]  # the float32 values encode() reports are what arrives
        assert not any(isinstance(v, float) and not math.isfinite(v) for v in msg.params)
    # float32 times: 1 h in, the step is 2^-12 s; the frame int is exact.
    _, args = encode(BOUNDARIES[4])
    assert args[1] == ("i", 2**31 - 1) and abs(args[2][1] - 3600.123456) <= 2.0**-13
    assert 0 < abs(encode(SEGMENTS[0])[1][4][1] - 10.0333) < 1e-6


def test_unencodable_events_raise_with_the_value():
    with pytest.raises(LivelabanError, match=r"boundary t_s: expected a finite float32, got nan"):
        encode(Boundary(frame=1, t_s=NAN, strength=1.0, decided_at=6))
    with pytest.raises(LivelabanError, match=r"boundary strength: .*got inf"):
        encode(Boundary(frame=1, t_s=0.0, strength=math.inf, decided_at=6))
    with pytest.raises(LivelabanError, match=r"2147483648 does not fit a 32-bit int"):
        encode(Boundary(frame=2**31, t_s=0.0, strength=1.0, decided_at=6))
    with pytest.raises(LivelabanError, match=r"status: expected one of .*got 'maybe'"):
        encode(Boundary(frame=1, t_s=0.0, strength=1.0, decided_at=6, status="maybe"))
    with pytest.raises(LivelabanError, match=r"effort: expected 4 values"):
        encode(Segment(start=0, end=30, t_start_s=0.0, t_end_s=1.0, effort=(0.1, 0.2), decided_at=35))
    with pytest.raises(LivelabanError, match=r"cannot encode str"):
        encode("boundary")
    with pytest.raises(ConfigError, match=r"osc.prefix: .*got 'livelaban'"):
        encode(BOUNDARIES[0], prefix="livelaban")


@pytest.mark.parametrize(
    "url, message",
    [
        ("http://127.0.0.1:9000", "expected 'udp://host:port'"),
        ("udp://127.0.0.1", "expected 'udp://host:port'"),
        ("udp://127.0.0.1:70000", "expected 'udp://host:port'"),
        ("udp://:9000", "expected 'udp://host:port'"),
        ("udp://127.0.0.1:9000/x", "unexpected path"),
        ("udp://127.0.0.1:9000?framing=slip", "unknown option 'framing'"),
        ("tcp://127.0.0.1:9000?framing=cobs", r"option framing='cobs'; expected one of \('length', 'slip'\)"),
        ("tcp://127.0.0.1:9000?queue=3", "unknown option 'queue'"),
    ],
)
def test_bad_targets_are_config_errors(url, message):
    with pytest.raises(ConfigError, match=message):
        OscSink([url])


def test_target_parsing_and_sink_arguments():
    assert parse_target("tcp://localhost:9000?framing=slip") == ("tcp", "localhost", 9000, {"framing": "slip"})
    assert parse_target("udp://[::1]:9000") == ("udp", "::1", 9000, {})
    with pytest.raises(ConfigError, match="listed twice"):
        OscSink(["udp://127.0.0.1:9000", "udp://127.0.0.1:9000"])
    with pytest.raises(ConfigError, match="got the string"):
        OscSink("udp://127.0.0.1:9000")
    with pytest.raises(ConfigError, match="queue_size must be an int >= 1, got 0"):
        OscSink(["tcp://127.0.0.1:9000"], queue_size=0)
    with pytest.raises(ConfigError, match="cannot resolve host"):
        OscSink(["udp://no-such-host.invalid:9000"])


def test_close_twice_context_manager_and_send_after_close():
    port = free_port(socket.SOCK_STREAM)
    with OscSink([f"udp://127.0.0.1:{port}", f"tcp://127.0.0.1:{port}"], max_backoff_s=0.1) as sink:
        sink.send(BOUNDARIES[0])
    sink.close()
    sink.send(BOUNDARIES[1])  # after close: counted, not raised
    udp, tcp = sink.counters[f"udp://127.0.0.1:{port}"], sink.counters[f"tcp://127.0.0.1:{port}"]
    assert (udp["sent"], udp["dropped"]) == (1, 1)
    assert (tcp["sent"], tcp["dropped"]) == (0, 2)  # one held when closed (nobody to send it to), one after


# --- a real peer: oscdump -----------------------------------------------------------------------------


@needs_oscdump
def test_udp_every_message_arrives_with_address_tags_and_values(dumps):
    dump = dumps("udp")
    target = f"udp://127.0.0.1:{dump.port}"
    with OscSink([target]) as sink:
        slowest = _send_all(sink, EVENTS)
        got = dump.messages(len(EVENTS))
        assert got == [as_dumped(*encode(e)) for e in EVENTS]
        assert dump.quiet()
        assert sink.counters[target] == {"sent": len(EVENTS), "dropped": 0, "errors": 0}
    assert slowest < MAX_SEND_S
    # Spelled out, as a receiver sees them:
    assert got[1] == ("/livelaban/boundary", "siffis", ["0", "90", "3.000000", "44.250000", "195", "final"])
    assert got[3][2] == ["dancer b", "217", "7.233300", "12.000000", "322", "retracted"]
    assert got[6] == ("/livelaban/segment", "siiffffffi",
                      ["dancer b", "301", "350", "10.033300", "11.666700", "0.300000", "0.000000", "-0.700000",
                       "0.000000", "5"])
    assert got[9] == ("/livelaban/status", "fiiiifii", ["0.000000", "0", "0", "0", "0", "0.000000", "0", "0"])


@needs_oscdump
@pytest.mark.parametrize("framing", ["length", "slip"])
def test_tcp_every_message_arrives(dumps, framing):
    # liblo's TCP server reads both OSC 1.0 (int32 size prefix) and OSC 1.1 (SLIP) framing, per connection.
    dump = dumps("tcp")
    target = f"tcp://127.0.0.1:{dump.port}" + ("?framing=slip" if framing == "slip" else "")
    with OscSink([target], prefix="/ll") as sink:
        slowest = _send_all(sink, EVENTS)
        got = dump.messages(len(EVENTS))
        assert got == [as_dumped(*encode(e, prefix="/ll")) for e in EVENTS]
        assert got[5][0] == "/ll/segment" and got[5][2][-1] == "15"
    assert slowest < MAX_SEND_S
    assert sink.counters[target] == {"sent": len(EVENTS), "dropped": 0, "errors": 0}


@needs_oscdump
def test_slip_escapes_end_and_esc_bytes(dumps):
    # 0xC0 (END) and 0xDB (ESC) inside a message must be escaped: float32 -6.0 is c0 c0 00 00.
    event = Boundary(frame=0xDBC0, t_s=-6.0, strength=-6.0, decided_at=0xC0DB, performer="x")
    assert b"\xc0" in build(*encode(event)) and b"\xdb" in build(*encode(event))
    assert slip.decode(slip.encode(build(*encode(event)))) == build(*encode(event))
    dump = dumps("tcp")
    with OscSink([f"tcp://127.0.0.1:{dump.port}?framing=slip"]) as sink:
        sink.send(event)
        assert dump.messages(1) == [("/livelaban/boundary", "siffis", ["x", "56256", "-6.000000", "-6.000000",
                                                                      "49371", "final"])]


@needs_oscdump
def test_two_targets_at_once(dumps):
    udp, tcp = dumps("udp"), dumps("tcp")
    targets = [f"udp://127.0.0.1:{udp.port}", f"tcp://localhost:{tcp.port}?framing=slip"]
    with OscSink(targets) as sink:
        assert _send_all(sink, EVENTS) < MAX_SEND_S
        expected = [as_dumped(*encode(e)) for e in EVENTS]
        assert udp.messages(len(EVENTS)) == expected
        assert tcp.messages(len(EVENTS)) == expected
    assert all(c == {"sent": len(EVENTS), "dropped": 0, "errors": 0} for c in sink.counters.values())


def test_dead_udp_target_never_blocks_or_raises():
    port = free_port(socket.SOCK_DGRAM)  # nobody listens: loopback answers with ICMP port unreachable
    target = f"udp://127.0.0.1:{port}"
    with OscSink([target]) as sink:
        slowest = 0.0
        for event in EVENTS * 2:
            slowest = max(slowest, _send_all(sink, [event]))
            time.sleep(0.002)  # let the ICMP error come back before the next send
        counts = sink.counters[target]
    assert slowest < MAX_SEND_S
    assert counts["sent"] + counts["dropped"] == 2 * len(EVENTS)
    assert counts["errors"] >= len(EVENTS)  # "connection refused", caught and counted


def test_tcp_backoff_holds_while_events_keep_coming():
    # Each send wakes the worker; reconnection attempts must still follow the backoff (0.05, 0.1, 0.2, 0.4 s).
    target = f"tcp://127.0.0.1:{free_port(socket.SOCK_STREAM)}"
    with OscSink([target], queue_size=8) as sink:
        t_end, slowest, n = time.monotonic() + 0.6, 0.0, 0
        while time.monotonic() < t_end:
            slowest = max(slowest, _send_all(sink, [BOUNDARIES[0]]))
            n += 1
            time.sleep(0.002)
    counts = sink.counters[target]
    assert slowest < MAX_SEND_S
    assert 2 <= counts["errors"] <= 7, counts  # attempts at about 0, 0.05, 0.15, 0.35 s (and 0.75 s, later)
    assert counts["dropped"] == n and counts["sent"] == 0  # n - 8 overflowed, 8 were still queued at close


@needs_oscdump
def test_dead_tcp_target_queues_drops_oldest_then_delivers_to_a_late_peer(dumps):
    port = free_port(socket.SOCK_STREAM)
    target = f"tcp://127.0.0.1:{port}"
    early = [Boundary(frame=f, t_s=f / 30, strength=1.0, decided_at=f + 5) for f in range(10)]
    late = [Boundary(frame=f, t_s=f / 30, strength=1.0, decided_at=f + 5) for f in range(10, 14)]  # fits the queue
    with OscSink([target], queue_size=4, max_backoff_s=0.2) as sink:
        assert _send_all(sink, early) < MAX_SEND_S  # connection refused: nothing waits for it
        _wait_for(lambda: sink.counters[target]["errors"] >= 2)
        assert sink.counters[target] == {"sent": 0, "dropped": 6, "errors": sink.counters[target]["errors"]}
        assert sink.counters[target]["errors"] >= 2  # the first attempt and at least one retry with backoff
        dump = dumps("tcp", port)  # the peer appears later; the sink reconnects on its own
        got = dump.messages(4)
        assert [int(v[1]) for _, _, v in got] == [6, 7, 8, 9]  # the oldest six were dropped, the rest kept
        assert _send_all(sink, late) < MAX_SEND_S
        assert [int(v[1]) for _, _, v in dump.messages(4)] == [10, 11, 12, 13]
    counts = sink.counters[target]  # after close() joined the worker, which counts after each send
    assert counts["sent"] == 8 and counts["dropped"] == 6


@needs_oscdump
def test_tcp_peer_killed_and_restarted_midstream(dumps):
    dump = dumps("tcp")
    target = f"tcp://127.0.0.1:{dump.port}"
    frames = [Boundary(frame=f, t_s=f / 30, strength=2.0, decided_at=f + 5) for f in range(9)]
    with OscSink([target], max_backoff_s=0.2) as sink:
        assert _send_all(sink, frames[:3]) < MAX_SEND_S
        assert [int(v[1]) for _, _, v in dump.messages(3)] == [0, 1, 2]
        dump.close()  # the receiver dies
        assert _send_all(sink, frames[3:6]) < MAX_SEND_S
        assert _wait_for(lambda: sink.counters[target]["errors"] >= 1)  # the closed connection, noticed
        dump = dumps("tcp", dump.port)  # and comes back on the same port
        assert _send_all(sink, frames[6:]) < MAX_SEND_S
        assert [int(v[1]) for _, _, v in dump.messages(6)] == [3, 4, 5, 6, 7, 8]  # held while it was away
    counts = sink.counters[target]
    assert counts["sent"] == 9 and counts["dropped"] == 0


@pytest.mark.skipif(PD is None, reason="Pure Data is not installed (Debian package puredata-core)")
def test_pure_data_patch_in_the_docs_receives_the_events(tmp_path):
    # The patch printed in docs/osc.md, run as written (on an ephemeral port instead of 9000).
    patch = re.search(r"```pd\n(.*?)```", DOCS.read_text(), re.S).group(1)
    assert "netreceive -u -b 9000;" in patch
    port = free_port(socket.SOCK_DGRAM)
    (tmp_path / "livelaban.pd").write_text(patch.replace("-b 9000;", f"-b {port};"))
    proc = subprocess.Popen([PD, "-nogui", "-noaudio", "-nomidi", "-stderr", "livelaban.pd"], cwd=tmp_path,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, bufsize=1)
    lines: queue.Queue = queue.Queue()
    threading.Thread(target=lambda: [lines.put(x.rstrip("\n")) for x in proc.stderr], daemon=True).start()

    def printed(prefix: str, timeout_s: float) -> str | None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                line = lines.get(timeout=max(0.0, deadline - time.monotonic()))
            except queue.Empty:
                return None
            if line.startswith(prefix):
                return line
        return None

    try:
        with OscSink([f"udp://127.0.0.1:{port}"]) as sink:
            ready = None
            for _ in range(100):  # until Pd has loaded the patch and prints our probing status messages
                sink.send(STATUSES[1])
                if (ready := printed("STATUS:", 0.1)) is not None:
                    break
            assert ready == "STATUS: 0 0 0 0 0 0 0 0"
            time.sleep(0.2)
            while not lines.empty():
                lines.get()
            sink.send(BOUNDARIES[1])
            got = [printed("", 2.0) for _ in range(3)]  # Pd's fan-out and [unpack] (right to left) set the order
            assert sorted(got) == ["BOUNDARY: 0 90 3 44.25 195 final", "FRAME: 90", "STATUS-OF-BOUNDARY: symbol final"]
            sink.send(SEGMENTS[1])
            assert printed("SEGMENT:", 2.0) == "SEGMENT: dancer b 301 350 10.0333 11.6667 0.3 0 -0.7 0 5"
            sink.send(STATUSES[0])
            assert printed("STATUS:", 2.0) == "STATUS: 29.97 900 3 1 2 4.75 2 3"
    finally:
        proc.terminate()
        proc.wait(5)
        proc.stderr.close()
