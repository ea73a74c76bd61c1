"""Live drivers side by side: decode throughput on one core, and the latency each adds from socket to `Frame`.

Run: /work/venv/bin/python bench/bench_drivers.py [--seconds S] [--only natnet|qtm|trackers|usb|osc]
     [--part decode|latency|both] [--cpu-bound none|held|both] [--cpu-latency-us US]

Target (issue 5): decoding at least 20x the busiest stream a driver takes, on one core; for the optical systems
and OSC a 360 Hz stream of 50 markers (7200 frames/s), for the magnetic trackers a Liberty 240/16 (240 Hz, 16
stations: 3840 records/s, so 76 800 records/s); and p99 < 1 ms from the packet's arrival to `read()` returning
its `Frame`.

Decode (CPU time of this process, the best of passes over 2000 frames, at least S seconds per row):
- natnet: a real Motive 3.0 frame (tests' shared data) widened to one performer of 50 labeled markers (one in
  eight occluded) with its marker set and rigid body, in the 3.0 and 4.1 layouts. "decode" is
  `natnet_decode.decode_frame`, "session" adds the conversion to a named `Frame` (`NatNetSession.feed`).
- qtm: data packets with one 3D component of 50 labeled markers (one in eight missing), or the 3D residuals
  variant. "decode" is `qtm_protocol.decode_data`, "session" adds `QtmSession.feed` (mm -> m, NaN rows, frame
  numbers), "stream" cuts a TCP byte stream in 1460-byte segments with `PacketReader` first, as the driver does.
- trackers: a Flock of 4 birds in group mode (position/angles, 13-byte records) and a Liberty with 4 stations
  (binary ``O*,2,7,8,9,0``, 45-byte records, and ASCII lines), in 4 KiB reads as a port delivers them; "decode"
  is the byte decoder (`FobDecoder`, `PolhemusDecoder`), "session" adds the cycle assembly into `Frame`s.
- usb: the trakSTAR (4 sensors, the Flock's records) and the Liberty binary sessions behind `UsbLink.read`, pyusb's
  bulk read, one cycle a transfer; the device side is the tests' pyusb backend handing over prepared transfers.
  No latency row: that backend runs the device inside the reader's own bulk reads, so only hardware could say
  what a libusb transfer adds.
- osc: the markers form, one ``/livelaban/markers`` message per frame of 50 markers or a bundle of 50
  ``/livelaban/marker`` and one ``/livelaban/frame``; and a VMC avatar, a bundle ``T, Root, 55 Bone/Pos, OK``
  per frame. "decode" is `osc_codec.split_packet`, "session" adds `MarkerAssembler.process` / `VmcAssembler.process`
  (the VMC one runs the forward kinematics of the Unity humanoid).

Latency: a peer in a process of its own (as the capture system runs on its own machine) streams over loopback
to the driver, and the consumer blocks in `read()`: natnet (Motive played in unicast at 360 Hz), qtm (the test
server tests/qtm_server.py at 360 Hz, over TCP and UDP), trackers (a Liberty emulator with 4 stations at 240 Hz,
and a Flock of 4 birds in group mode at 144 Hz, each on the far end of a socat pty pair, asleep until each cycle
is due), osc (``/livelaban/markers`` at 360 Hz). "driver" is `read()` returning
minus `Frame.recv_s` (taken right after the read from the socket or port); "wire" is `read()` returning minus
the peer's send, on the one monotonic clock of the machine. The driver's share is split into the reader
thread's work (decode, convert, queue) and the wake-up of the consumer thread, which on a loaded machine is the
scheduler's (the p99 moves with the load of the 2 shared cores). The "floor" row runs the same live base with no
decoding at all (numbered 900-byte datagrams at 360 Hz in, empty Frames out): what the machine and the hand-off
cost whatever the driver. The load, the CPUs and the scheduling policy are printed first; the peers always run
at the ordinary priority, so `chrt -f 10 python bench/bench_drivers.py` measures a receiver given real-time
priority against ordinary senders (docs/drivers.md, "Latency: what the p99 is made of").

Each latency row runs twice, in adjacent rows: "none", the machine's own idle policy, and "0 us", with a CPU
latency request held (`livelaban.cpu_latency`, what `livelaban run --cpu-latency-us 0` holds): idle CPUs then
poll instead of halting, so the reader and the consumer wake on a CPU that never left. The request needs root;
without it the held rows are skipped with a note. ``--cpu-bound none|held`` runs one of the two.
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import math
import multiprocessing as mp
import os
import select
import shutil
import socket
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from pythonosc.osc_bundle_builder import IMMEDIATELY, OscBundleBuilder
from pythonosc.osc_message_builder import OscMessageBuilder

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))  # the test peers: QTM server, emulators

from livelaban.drivers import fob_protocol as fob  # noqa: E402
from livelaban.drivers import natnet_decode as nd  # noqa: E402
from livelaban.drivers import natnet_encode as ne  # noqa: E402
from livelaban.drivers import natnet_messages as nm  # noqa: E402
from livelaban.drivers import (
    osc_codec,  # noqa: E402
    vmc,  # noqa: E402
    vmc_skeleton,  # noqa: E402
)
from livelaban.drivers import polhemus_protocol as ph  # noqa: E402
from livelaban.drivers import polhemus_stream as ps  # noqa: E402
from livelaban.drivers import qtm_protocol as qp  # noqa: E402
from livelaban.drivers.base import open_driver  # noqa: E402
from livelaban.drivers.live import LiveDriver, close_sockets  # noqa: E402
from livelaban.drivers.natnet_session import NatNetSession  # noqa: E402
from livelaban.drivers.osc_in import MarkerAssembler  # noqa: E402
from livelaban.drivers.qtm_session import QtmSession  # noqa: E402
from livelaban.drivers.tracker_sessions import FobSession, PolhemusSession  # noqa: E402

from livelaban.capture.frame import Frame  # noqa: E402
from livelaban.cpu_latency import CpuLatencyRequest, read_target_us  # noqa: E402

NATNET_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "natnet" / "test_data"
N_MARKERS = 50
RATE_HZ = 360.0
N_FRAMES = 2000  # frames per decode pass
TARGET_FPS = 20 * RATE_HZ  # frames (packets) per second: natnet, qtm, osc
TARGET_RECORDS_S = 20 * 240 * 16  # records per second: the magnetic trackers
TRACKER_CHUNK = 4096
DRIVERS = ("natnet", "qtm", "trackers", "usb", "osc")

# A decode row: (driver, case, stage, bytes per frame or record, rate per second, unit, target).
Row = tuple[str, str, str, float, float, str, float]


def _best_rate(run_pass: Callable[[], None], n_items: int, seconds: float) -> float:
    """Items per second of CPU time: the best of passes of `run_pass` (n_items each), `seconds` of CPU in all."""
    best, spent = 0.0, 0.0
    while spent < seconds:
        t0 = time.process_time()
        run_pass()
        dt = time.process_time() - t0
        spent += dt
        best = max(best, n_items / max(dt, 1e-9))
    return best


# ------------------------------------------------------------------------------------------------ natnet


def natnet_packets(version: nm.Version) -> tuple[bytes, bytes]:
    """(frame of 50 markers, model definitions naming them) in `version`'s layout."""
    base = nd.decode((NATNET_DATA / "mocapframe_packet_v3.bin").read_bytes(), nm.Version(3))
    rng = np.random.default_rng(0)
    lm = np.zeros(N_MARKERS, nm.MARKER_DTYPE)
    lm["id"] = (1 << 16) | np.arange(1, N_MARKERS + 1)
    lm["pos"] = rng.normal(0.0, 0.5, (N_MARKERS, 3)) + [0.0, 1.0, 0.0]
    lm["size"], lm["residual"] = 0.014, 0.0004
    lm["params"] = np.where(np.arange(N_MARKERS) % 8 == 3, nm.OCCLUDED | nm.HAS_MODEL, nm.PC_SOLVED | nm.HAS_MODEL)
    rb = np.zeros(1, nm.RIGID_BODY_DTYPE)
    rb["id"], rb["rot"], rb["params"] = 1, (0.0, 0.0, 0.0, 1.0), 1
    frame = nm.FrameOfData(
        base.frame_number, (nm.MarkerSet("Performer", lm["pos"].copy()),), np.zeros((0, 3), np.float32),
        nm.RigidBodies(rb), (), (), nm.Markers(lm), (), (), 0, 0, base.timestamp_s, base.stamp_mid_exposure,
        base.stamp_data_received, base.stamp_transmit,
    )
    names = tuple(f"M{i:02d}" for i in range(1, N_MARKERS + 1))
    defs = nm.ModelDefinitions((nm.MarkerSetDescription("Performer", names),
                                nm.RigidBodyDescription("Performer", 1, -1, (0.0, 0.0, 0.0))))
    return ne.encode_frame(frame, version), ne.encode_model_definitions(defs, version)


def _numbered(packet: bytes, number: int) -> bytes:
    return packet[:4] + number.to_bytes(4, "little") + packet[8:]


def decode_natnet(seconds: float) -> list[Row]:
    rows = []
    for version in (nm.Version(3, 0), nm.Version(4, 1)):
        packet, defs = natnet_packets(version)
        packets = [_numbered(packet, k) for k in range(1, N_FRAMES + 1)]
        session = NatNetSession(version=version, names_wait_s=0.0)

        def decode() -> None:
            for p in packets:
                nd.decode_frame(p, version)

        def feed() -> None:
            session.reset()
            session.feed(defs, 0.0)
            for p in packets:
                session.feed(p, 0.0)

        for stage, run in (("decode", decode), ("session", feed)):
            rows.append(("natnet", f"{version} 50 markers", stage, len(packet), _best_rate(run, N_FRAMES, seconds),
                         "frames", TARGET_FPS))
    return rows


def _motive(packet: bytes, defs: bytes, n_frames: int, port_q, sent_q) -> None:
    """Motive's side: hello, definitions, then 360 Hz frames to the client (unicast)."""
    _ordinary_priority()
    server = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    server.bind(("127.0.0.1", 0))
    server.settimeout(5.0)
    port_q.put(server.getsockname()[1])
    info = ne.encode_server_info(nm.ServerInfo("Motive", nm.Version(3, 1), nm.Version(4, 1), 10_000_000, 0,
                                               False, "0.0.0.0"))
    client = None
    while True:
        msg, addr = server.recvfrom(65536)
        if msg[:2] == b"\x00\x00":
            client = addr
            server.sendto(info, addr)
        elif msg[:2] == b"\x04\x00" and client is not None:
            server.sendto(defs, addr)
            break
    time.sleep(0.3)
    sent_at = {}
    t0 = time.monotonic()
    for k in range(1, n_frames + 1):
        _wait_until(t0 + (k - 1) / RATE_HZ)
        sent_at[k] = time.monotonic()
        server.sendto(_numbered(packet, k), client)
    sent_q.put(sent_at)
    server.close()


def latency_natnet(seconds: float) -> list[str]:
    packet, defs = natnet_packets(nm.Version(4, 1))
    n_frames = int(seconds * RATE_HZ)
    ctx = mp.get_context("fork")
    port_q, sent_q = ctx.Queue(), ctx.Queue()
    peer = ctx.Process(target=_motive, args=(packet, defs, n_frames, port_q, sent_q), daemon=True)
    peer.start()
    port = port_q.get(timeout=5.0)
    with open_driver(f"natnet://127.0.0.1:{port}?mode=unicast&data_port=0&queue=1024") as drv:
        reads, counters = _consume(drv, n_frames, seconds + 5.0)
    sent_at = sent_q.get(timeout=5.0)
    peer.join(5.0)
    return _latency_row("natnet", "UDP unicast", reads, n_frames, sent_at, counters)


# --------------------------------------------------------------------------------------------------- qtm


def qtm_packets(kind: qp.ComponentType) -> tuple[list[bytes], qp.Parameters]:
    """N_FRAMES consecutive data packets of 50 markers (header included) and the parameters naming them."""
    rng = np.random.default_rng(0)
    base = rng.uniform(-1000.0, 1000.0, (N_MARKERS, 3)).astype(np.float32)
    out = []
    for k in range(N_FRAMES):
        pos = base + np.float32(k * 0.1)
        pos[(np.arange(N_MARKERS) + k) % 8 == 0] = np.nan
        res = np.full(N_MARKERS, 0.7, np.float32)
        out.append(qp.encode_data(k * 2778, 1 + k, (qp.Markers3D(kind, 0, 0, pos, res),)))
    names = tuple(f"M{i:02d}" for i in range(N_MARKERS))
    return out, qp.Parameters("1.22", RATE_HZ, "+Z", names)


def decode_qtm(seconds: float) -> list[Row]:
    rows = []
    for kind in (qp.ComponentType.THREE_D, qp.ComponentType.THREE_D_RESIDUALS):
        wires, params = qtm_packets(kind)
        payloads = [w[8:] for w in wires]
        stream = b"".join(wires)
        segments = [stream[i:i + 1460] for i in range(0, len(stream), 1460)]

        def decode() -> None:
            for p in payloads:
                qp.decode_data(p)

        def fresh() -> QtmSession:
            session = QtmSession(component=kind)
            session.set_parameters(params)
            return session

        def feed() -> None:
            session = fresh()
            for p in payloads:
                session.feed(qp.Packet(3, p), 0.0)
            assert session.counters["data_packets"] == len(payloads)

        def stream_feed() -> None:
            session, reader = fresh(), qp.PacketReader()
            for segment in segments:
                for p in reader.feed(segment):
                    session.feed(p, 0.0)
            assert session.counters["data_packets"] == len(payloads)

        for stage, run in (("decode", decode), ("session", feed), ("stream", stream_feed)):
            rows.append(("qtm", f"{qp.COMPONENT_NAMES[kind]} 50 markers", stage, len(wires[0]),
                         _best_rate(run, N_FRAMES, seconds), "frames", TARGET_FPS))
    return rows


def _qtm_server(n_frames: int, conn) -> None:
    """The test server in its own process: the port out, then the send times when the consumer is done."""
    _ordinary_priority()
    import qtm_server as srv

    script = srv.make_script(n_frames=n_frames, n_markers=N_MARKERS, rate_hz=RATE_HZ)
    with srv.QtmTestServer(script) as server:
        conn.send(server.port)
        conn.recv()
        conn.send(dict(server.sent_at))


def latency_qtm(seconds: float, transport: str) -> list[str]:
    n_frames = int(seconds * RATE_HZ)
    ours, theirs = mp.Pipe()
    peer = mp.get_context("fork").Process(target=_qtm_server, args=(n_frames, theirs), daemon=True)
    peer.start()
    port = ours.recv()
    with open_driver(f"qtm://127.0.0.1:{port}?transport={transport}&queue=1024") as drv:
        reads, counters = _consume(drv, n_frames, seconds + 5.0)
    ours.send("done")
    sent_at = ours.recv()
    peer.join(5.0)
    return _latency_row("qtm", transport.upper(), reads, n_frames, sent_at, counters)


# ---------------------------------------------------------------------------------------------- trackers


def _flock_stream(n_cycles: int) -> bytes:
    fmt = fob.FORMATS["position_angles"]
    out = bytearray()
    for k in range(n_cycles):
        for a in (1, 2, 3, 4):
            out += fob.encode_record(fmt, position_in=(10 * math.sin(0.01 * k + a), 5.0, -3.0),
                                     angles_deg=(k % 90, 0.0, 1.0), address=a)
    return bytes(out)


def _polhemus_stream(n_cycles: int, out_list: ph.OutputList) -> bytes:
    enc = ph.encode_binary if out_list.binary else ph.encode_ascii
    out = bytearray()
    for k in range(n_cycles):
        for s in (1, 2, 3, 4):
            rec = ph.StationRecord(s, position=(10 * math.sin(0.01 * k + s), 5.0, -3.0),
                                   quaternion=(1.0, 0.0, 0.0, 0.0), timestamp_ms=4 * k, frame_count=k)
            out += enc(rec, out_list)
    return bytes(out)


def decode_trackers(seconds: float) -> list[Row]:
    n_records = 4 * N_FRAMES
    binary = ph.OutputList.make((2, 7, 8, 9, 0))
    ascii_ = ph.OutputList.make((2, 7, 8, 9, 1), binary=False)
    flock = _flock_stream(N_FRAMES)
    liberty, liberty_ascii = _polhemus_stream(N_FRAMES, binary), _polhemus_stream(N_FRAMES, ascii_)
    cases = [
        ("flock 4 birds", "decode", lambda: fob.FobDecoder(group=True), lambda d, b: d.feed(b), flock),
        ("flock 4 birds", "session", lambda: FobSession(birds=4), lambda s, b: s.feed(b, 0.0), flock),
        ("liberty binary 4", "decode", lambda: ps.PolhemusDecoder(binary), lambda d, b: d.feed(b), liberty),
        ("liberty binary 4", "session", lambda: PolhemusSession(stations=4), lambda s, b: s.feed(b, 0.0), liberty),
        ("liberty ascii 4", "decode", lambda: ps.PolhemusDecoder(ascii_), lambda d, b: d.feed(b), liberty_ascii),
        ("liberty ascii 4", "session", lambda: PolhemusSession(stations=4, binary=False),
         lambda s, b: s.feed(b, 0.0), liberty_ascii),
    ]
    rows = []
    for case, stage, make, feed, data in cases:
        chunks = [data[i:i + TRACKER_CHUNK] for i in range(0, len(data), TRACKER_CHUNK)]

        def run(make=make, feed=feed, chunks=chunks) -> None:
            obj = make()
            for chunk in chunks:
                feed(obj, chunk)

        rows.append(("trackers", case, stage, len(data) / n_records, _best_rate(run, n_records, seconds),
                     "records", TARGET_RECORDS_S))
    return rows


def decode_usb(seconds: float) -> list[Row]:
    """The trackers' sessions behind the USB link as the driver reads it: pyusb's `read` of the bulk IN
    endpoint (`UsbLink.read`), one cycle of 4 records a transfer, then the session. The device side is the
    tests' pyusb backend answering each read with the next prepared transfer, so this is pyusb's and the
    session's cost, not the USB bus's."""
    import usb.core
    from emulators import TrackerUsbBackend
    from livelaban.drivers.usb_trackers import TARGETS, UsbLink

    class BulkReplay(TrackerUsbBackend):
        def __init__(self, kind: str, transfers: list[bytes]) -> None:
            super().__init__(None, kind)
            self.transfers, self.next = transfers, 0

        def bulk_read(self, dev_handle, ep, intf, buff, timeout):
            data = self.transfers[self.next % len(self.transfers)]
            self.next += 1
            memoryview(buff).cast("B")[:len(data)] = data
            return len(data)

    binary = ph.OutputList.make((2, 7, 8, 9, 0))
    flock, liberty = _flock_stream(N_FRAMES), _polhemus_stream(N_FRAMES, binary)
    cases = [
        ("trakstar 4 sensors", "trakstar", flock, lambda: FobSession(birds=4)),
        ("liberty binary 4", "polhemus-liberty", liberty, lambda: PolhemusSession(stations=4)),
    ]
    rows = []
    for case, kind, data, make in cases:
        cycle = len(data) // N_FRAMES
        backend = BulkReplay(kind, [data[i:i + cycle] for i in range(0, len(data), cycle)])
        _, vendor, product, ep_out, ep_in, _ = TARGETS[kind]
        link = UsbLink(usb.core.find(idVendor=vendor, idProduct=product, backend=backend), ep_out, ep_in)

        def run(make=make, link=link) -> None:
            session = make()
            for _ in range(N_FRAMES):
                session.feed(link.read(1.0), 0.0)

        rows.append(("usb", case, "read+ses", cycle / 4, _best_rate(run, 4 * N_FRAMES, seconds), "records",
                     TARGET_RECORDS_S))
    return rows


TRACKER_PEERS = {  # device= of the URL: (emulator, its arguments, frames per second, the row's link name)
    "polhemus": ("PolhemusCore", {"stations": 4, "rate_hz": 240.0}, 240.0, "pty 240 Hz"),
    "fob": ("FlockCore", {"birds": 4, "rate_hz": 144.0}, 144.0, "pty fob 144"),
}
NUMBERED = {"polhemus"}  # devices that send frame numbers; the Flock's frames are counted from its stream's start


def _tracker_peer(device: str, path: str, seconds: float, sent_q, opened) -> None:
    """A Liberty with 4 stations at 240 Hz, or a Flock of 4 birds in group mode at 144 Hz (its fastest rate),
    on the far end of the pty; the time each frame was written.

    While it streams it sleeps until the next cycle is due or a command comes, as a device would: polling its
    port every 0.5 ms (as it did until this was measured) woke it 2000 times a second on the 2 cores the driver
    shares, and copied a set of every frame sent at each wake (docs/drivers.md, serial, "Performance")."""
    _ordinary_priority()
    import emulators

    name, kwargs, rate_hz, _ = TRACKER_PEERS[device]
    core = getattr(emulators, name)(**kwargs)
    fd = os.open(path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    opened.set()
    sent_at: dict[int, float] = {}
    end, give_up = None, time.monotonic() + seconds + 30.0  # the driver never came: stop anyway
    started_s, streamed = None, 0  # continuous output began at started_s: cycle k is due at started_s + k / rate
    try:
        while (now := time.monotonic()) < (give_up if end is None else end):
            wait = 0.0005 if started_s is None else min(0.05, max(0.0, started_s + streamed / rate_hz - now))
            ready, _, _ = select.select([fd], [], [], wait)
            if ready:
                try:
                    data = os.read(fd, 4096)
                    now = time.monotonic()
                    core.receive(data, now)
                except BlockingIOError:
                    pass
                if core.streaming and started_s is None:
                    started_s, streamed = now, 0
                elif not core.streaming:
                    started_s = None
            n_sent = len(core.sent)
            out = core.tick(time.monotonic())
            now = time.monotonic()  # the send: taken before the write, which may let the driver's side run first
            while out:
                try:
                    out = out[os.write(fd, out):]
                except BlockingIOError:
                    time.sleep(0.0002)
            new = len(core.sent) - n_sent  # the frames just written: the last ones of `sent`, in order
            for k in itertools.islice(reversed(core.sent), new):
                if core.streaming or device in NUMBERED:  # (the Flock's answer to the handshake's POINT: not a frame)
                    sent_at[k] = now
            if started_s is not None:
                streamed += new
            if core.streaming and end is None:
                end = now + seconds
    finally:
        os.close(fd)
        sent_q.put(sent_at)


def latency_trackers(seconds: float, device: str) -> list[str]:
    if shutil.which("socat") is None:
        return ["trackers  pty         skipped: socat is not installed (Debian package socat)"]
    return _tracker_latency(device, seconds)


def _tracker_latency(device: str, seconds: float) -> list[str]:
    from emulators import PtyPair

    _, _, rate_hz, link = TRACKER_PEERS[device]
    pair = PtyPair()
    ctx = mp.get_context("spawn")
    sent_q, opened = ctx.Queue(), ctx.Event()
    peer = ctx.Process(target=_tracker_peer, args=(device, pair.device_path, seconds, sent_q, opened), daemon=True)
    peer.start()
    opened.wait(30.0)  # the child imported and opened its end (a spawn takes seconds on a loaded machine)
    n_frames = int(seconds * rate_hz)
    try:
        url = (f"serial://{pair.driver_path}?device={device}&birds=4&settle_ms=20&watchdog_ms=5000&queue=1024"
               "&init_ms=3000")  # the emulator answers late on a loaded machine
        with open_driver(url) as drv:
            reads, counters = _consume(drv, n_frames, seconds + 5.0)
        sent_at = sent_q.get(timeout=seconds + 10)
    finally:
        peer.join(timeout=10)
        pair.close()
    if device not in NUMBERED:  # the driver counts frames from 0 at the start of the stream
        sent_at = {i: t for i, (_, t) in enumerate(sorted(sent_at.items()))}
    return _latency_row("trackers", link, reads, n_frames, sent_at, counters)


# --------------------------------------------------------------------------------------------------- osc


def _osc(address: str, *args) -> OscMessageBuilder:
    b = OscMessageBuilder(address)
    for a in args:
        b.add_arg(a)
    return b


def _bundle(*builders: OscMessageBuilder) -> bytes:
    b = OscBundleBuilder(IMMEDIATELY)
    for m in builders:
        b.add_content(m.build())
    return b.build().dgram


def osc_markers(index: int, form: str) -> bytes:
    """Frame `index` of 50 markers (one in eight missing) as one /livelaban/markers message or a bundle."""
    rng = np.random.default_rng(index)
    pos = (rng.normal(0.0, 0.5, (N_MARKERS, 3)) + [0.0, 1.0, 0.0]).tolist()
    present = [i for i in range(N_MARKERS) if (i + index) % 8 or index == 0]  # the first frame fixes the set
    t_s = index / RATE_HZ
    if form == "markers":
        flat = [v for i in present for v in (f"M{i:02d}", *pos[i])]
        return _osc("/livelaban/markers", "anna", index, t_s, *flat).build().dgram
    return _bundle(*(_osc("/livelaban/marker", "anna", f"M{i:02d}", *pos[i]) for i in present),
                   _osc("/livelaban/frame", "anna", index, t_s))


def osc_vmc(index: int) -> bytes:
    """Frame `index` of a VMC avatar: one bundle ``T, Root/Pos, 55 Bone/Pos, OK`` (VMC4U-style senders)."""
    rng = np.random.default_rng(index)
    angles = rng.normal(0.0, 0.3, len(vmc_skeleton.HUMAN_BONES))
    bones = []
    for name, a in zip(vmc_skeleton.HUMAN_BONES, angles):
        half = 0.5 * float(a)
        bones.append(_osc("/VMC/Ext/Bone/Pos", name, 0.0, 0.1, 0.0, math.sin(half), 0.0, 0.0, math.cos(half)))
    return _bundle(_osc("/VMC/Ext/T", index / 60.0),
                   _osc("/VMC/Ext/Root/Pos", "root", 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0), *bones,
                   _osc("/VMC/Ext/OK", 1))


def decode_osc(seconds: float) -> list[Row]:
    cases = [
        ("markers 50 (1 msg)", [osc_markers(k, "markers") for k in range(N_FRAMES)], MarkerAssembler),
        ("marker x50 + frame", [osc_markers(k, "bundle") for k in range(N_FRAMES)], MarkerAssembler),
        ("vmc 55 bones", [osc_vmc(k) for k in range(N_FRAMES)], vmc.VmcAssembler),
    ]
    rows = []
    for case, dgrams, make in cases:
        def decode(dgrams=dgrams) -> None:
            for d in dgrams:
                osc_codec.split_packet(d)

        def feed(dgrams=dgrams, make=make) -> None:
            assembler = make()
            for d in dgrams:
                assembler.process(d, 0.0)
            assert assembler.counters["frames"] == len(dgrams), assembler.counters

        for stage, run in (("decode", decode), ("session", feed)):
            rows.append(("osc", case, stage, float(np.mean([len(d) for d in dgrams])),
                         _best_rate(run, N_FRAMES, seconds), "frames", TARGET_FPS))
    return rows


def _osc_sender(n_frames: int, port_q, sent_q) -> None:
    """An OSC sender of the markers form at 360 Hz, one datagram per frame, to the port it is given."""
    _ordinary_priority()
    dgrams = [osc_markers(k, "markers") for k in range(n_frames)]
    port = port_q.get(timeout=10.0)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sent_at = {}
    t0 = time.monotonic()
    for k, d in enumerate(dgrams):
        _wait_until(t0 + k / RATE_HZ)
        sent_at[k] = time.monotonic()
        sock.sendto(d, ("127.0.0.1", port))
    sent_q.put(sent_at)
    sock.close()


def _sender_latency(row: tuple[str, str], sender, open_receiver, port_of, seconds: float) -> list[str]:
    """A forked `sender(n_frames, port_q, sent_q)` sends to the receiver's UDP port (sent to it by `port_of`)."""
    n_frames = int(seconds * RATE_HZ)
    ctx = mp.get_context("fork")
    port_q, sent_q = ctx.Queue(), ctx.Queue()
    peer = ctx.Process(target=sender, args=(n_frames, port_q, sent_q), daemon=True)
    peer.start()  # before the driver's thread runs: fork only a single-threaded process
    with open_receiver() as drv:
        port_q.put(port_of(drv))
        reads, counters = _consume(drv, n_frames, seconds + 5.0)
    sent_at = sent_q.get(timeout=5.0)
    peer.join(5.0)
    return _latency_row(*row, reads, n_frames, sent_at, counters)


def latency_osc(seconds: float) -> list[str]:
    return _sender_latency(("osc", "UDP markers"), _osc_sender,
                           lambda: open_driver("osc://127.0.0.1:0?format=markers&queue=1024"),
                           lambda drv: drv.address[1], seconds)


# ----------------------------------------------------------------------------------------------- floor


class _RawUdp(LiveDriver):
    """The live base with no decoding: each datagram's first 4 bytes are its number, its Frame has no markers.
    What this row measures is what the machine and the hand-off cost, whatever the driver."""

    scheme = "floor"

    def __init__(self) -> None:
        super().__init__(queue_size=1024, watchdog_ms=5000.0, thread_name="bench-floor")
        self._sock: socket.socket | None = None
        self.start()

    def _open(self) -> None:
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind(("127.0.0.1", 0))
        self._sock.setblocking(False)

    def _close_source(self) -> None:
        close_sockets(self._sock)
        self._sock = None

    def _poll(self, timeout_s: float) -> None:
        ready, _, _ = select.select([self._sock], [], [], timeout_s)
        while ready:
            try:
                dgram = self._sock.recv(65536)
            except BlockingIOError:
                break
            recv_s = time.monotonic()
            self._alive(recv_s)
            self._deliver(Frame(int.from_bytes(dgram[:4], "little"), recv_s, recv_s, _NO_MARKERS))


_NO_MARKERS = np.zeros((0, 3), np.float32)


def _raw_sender(n_frames: int, port_q, sent_q) -> None:
    """Datagrams of 900 bytes (a 50-marker frame's size) at 360 Hz, each numbered."""
    _ordinary_priority()
    port = port_q.get(timeout=10.0)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sent_at = {}
    t0 = time.monotonic()
    for k in range(n_frames):
        _wait_until(t0 + k / RATE_HZ)
        sent_at[k] = time.monotonic()
        sock.sendto(k.to_bytes(4, "little") + bytes(896), ("127.0.0.1", port))
    sent_q.put(sent_at)
    sock.close()


def latency_floor(seconds: float) -> list[str]:
    return _sender_latency(("floor", "UDP no decode"), _raw_sender, _RawUdp,
                           lambda drv: drv._sock.getsockname()[1], seconds)


# --------------------------------------------------------------------------------------------- latency


def _ordinary_priority() -> None:
    """A peer (the capture system, another machine in life) runs at the ordinary priority, whatever this
    process was started with (`chrt`)."""
    try:
        if os.sched_getscheduler(0) != os.SCHED_OTHER:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (AttributeError, OSError):
        pass


def _wait_until(due: float) -> None:
    while (wait := due - time.monotonic()) > 0:
        time.sleep(min(wait, 0.001))


def _consume(drv, n_frames: int, budget_s: float) -> tuple[list[tuple[int, float, float | None, float]], dict]:
    """Read up to `n_frames` frames within `budget_s`: (index, recv_s, queued_s or None, read_s) each, and the
    driver's counters. `queued_s` is when the reader thread had the frame in the queue."""
    queued_at: dict[int, float] = {}
    deliver = drv._deliver

    def timed_deliver(frame) -> None:
        queued_at[frame.index] = time.monotonic()
        deliver(frame)

    drv._deliver = timed_deliver
    reads = []
    end = time.monotonic() + budget_s
    while len(reads) < n_frames and time.monotonic() < end:
        frame = drv.read(0.5)
        now = time.monotonic()
        if frame is not None:
            reads.append((frame.index, frame.recv_s, queued_at.get(frame.index), now))  # None: queued before patch
    return reads, dict(drv.counters)


def _percentiles(values_s: list[float]) -> tuple[float, float, float]:
    """(p50, p99, max) in microseconds; NaN for none."""
    if not values_s:
        return (math.nan,) * 3
    v = sorted(values_s)
    return statistics.median(v) * 1e6, v[min(len(v) - 1, int(0.99 * len(v)))] * 1e6, v[-1] * 1e6


LATENCY_HEADER = (f"{'cpu bound':9s} {'driver':9s} {'link':12s} {'frames':>10s} {'drop/bad/ovf':>13s}  "
                  f"{'drv p50':>8s} {'p99':>6s} {'max':>7s}  {'wire p50':>9s} {'p99':>6s}  "
                  f"{'work p99':>8s} {'wake p99':>8s}  drv p99 < 1 ms")


def _latency_row(driver: str, link: str, reads: list, n_frames: int, sent_at: dict, counters: dict) -> list[str]:
    drv = _percentiles([r - c for _, c, _, r in reads])
    wire = _percentiles([r - sent_at[i] for i, _, _, r in reads if i in sent_at])
    work = _percentiles([q - c for _, c, q, _ in reads if q is not None])
    wake = _percentiles([r - q for _, _, q, r in reads if q is not None])
    bad = f"{counters.get('dropped', 0)}/{counters.get('malformed', 0)}/{counters.get('overflow', 0)}"
    verdict = "ok" if drv[1] < 1000.0 else "ABOVE"
    return [f"{driver:9s} {link:12s} {len(reads):>5d}/{n_frames:<4d} {bad:>13s}  "
            f"{drv[0]:8.1f} {drv[1]:6.1f} {drv[2]:7.1f}  {wire[0]:9.1f} {wire[1]:6.1f}  "
            f"{work[1]:8.1f} {wake[1]:8.1f}  {verdict}"]


# ------------------------------------------------------------------------------------------------- main

DECODE_HEADER = (f"{'driver':9s} {'case':20s} {'stage':8s} {'bytes':>7s} {'rate/s':>10s} {'unit':8s} "
                 f"{'x target':>8s}  target")


def _decode_line(row: Row) -> str:
    driver, case, stage, size, rate, unit, target = row
    verdict = "ok" if rate >= target else "BELOW"
    return (f"{driver:9s} {case:20s} {stage:8s} {size:7.0f} {rate:10.0f} {unit:8s} {rate / target:8.1f}  "
            f"{verdict} {target:.0f} {unit}/s")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=2.0, help="CPU time per decode row, wall time per latency")
    parser.add_argument("--only", choices=DRIVERS, help="run one driver's rows")
    parser.add_argument("--part", choices=("decode", "latency", "both"), default="both", help="which table to run")
    parser.add_argument("--cpu-bound", choices=("none", "held", "both"), default="both",
                        help="latency rows without a CPU latency request, with one held, or both turn about")
    parser.add_argument("--cpu-latency-us", type=int, default=0, help="the bound the request holds (default 0)")
    args = parser.parse_args(argv)
    chosen = [args.only] if args.only else list(DRIVERS)
    notes = []
    if "natnet" in chosen and not NATNET_DATA.is_dir():
        notes.append(f"natnet skipped: the recorded Motive packets are not at {NATNET_DATA}")
        chosen.remove("natnet")
    seconds, wall_s = args.seconds, max(args.seconds, 2.0)
    decoders = {"natnet": decode_natnet, "qtm": decode_qtm, "trackers": decode_trackers, "usb": decode_usb,
                "osc": decode_osc}
    latencies = {  # each driver's rows, one callable a row
        "natnet": [lambda: latency_natnet(wall_s)],
        "qtm": [lambda transport=t: latency_qtm(wall_s, transport) for t in ("tcp", "udp")],
        "trackers": [lambda device=d: latency_trackers(wall_s, device) for d in TRACKER_PEERS],
        "osc": [lambda: latency_osc(wall_s)],
        "usb": [],  # no row: the tests' pyusb backend plays the device inside the reader's own bulk reads
    }
    policy = {os.SCHED_OTHER: "SCHED_OTHER", os.SCHED_FIFO: "SCHED_FIFO", os.SCHED_RR: "SCHED_RR"}.get(
        os.sched_getscheduler(0), str(os.sched_getscheduler(0)))
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores; CPUs {sorted(os.sched_getaffinity(0))}; "
          f"this process {policy} priority {os.sched_getparam(0).sched_priority} (peers: SCHED_OTHER)")
    if args.part != "latency":
        print(f"decode throughput, one core (CPU time, best of passes of {N_FRAMES} frames, {seconds:g} s a row)")
        print(DECODE_HEADER)
        for name in chosen:
            for row in decoders[name](seconds):
                print(_decode_line(row), flush=True)
        print()
    if args.part == "decode":
        return 0
    print(f"latency over loopback, {wall_s:g} s a row, microseconds (drv: socket -> read() returns; wire: the "
          "peer's send -> read() returns; work: recv -> queued, on the reader thread; wake: queued -> read() returns)")
    bounds: list[int | None] = [None] if args.cpu_bound != "held" else []
    if args.cpu_bound != "none":
        with CpuLatencyRequest(args.cpu_latency_us) as probe:
            if probe.held:
                bounds.append(args.cpu_latency_us)
            else:
                notes.append(f"rows with a CPU latency bound skipped: {probe.describe()}")
    print(f"cpu bound: none = the machine's own idle policy (effective bound now {read_target_us()} us); "
          f"N us = a CPU latency request of N us held for the row (livelaban/cpu_latency.py)")
    print(LATENCY_HEADER)
    for row in [lambda: latency_floor(wall_s)] + [row for name in chosen for row in latencies[name]]:
        for bound in bounds:  # turn about, in adjacent rows
            label = "none" if bound is None else f"{bound} us"
            with contextlib.nullcontext() if bound is None else CpuLatencyRequest(bound):
                lines = row()
            for line in lines:
                print(f"{label:9s} {line}", flush=True)
    if "usb" in chosen:
        notes.append("usb: no latency row (the test backend plays the device inside the reader's bulk reads)")
    for note in notes:
        print(note)
    return 0


if __name__ == "__main__":
    sys.exit(main())
