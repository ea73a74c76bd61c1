"""QTM RT: the packet codec, the test server checked with the official `qtm-rt` client, then the driver on it."""

from __future__ import annotations

import asyncio
import socket
import struct
import time
import xml.etree.ElementTree as ET

import numpy as np
import pytest
import qtm_server as srv  # the test server lives beside the tests
from drivertools import read_frames, second_host_socket, wait_until
from livelaban.drivers import qtm_protocol as qp
from livelaban.drivers.base import open_driver
from livelaban.drivers.qtm import QtmDriver
from livelaban.drivers.qtm_session import QtmSession

from livelaban.errors import ConfigError, DriverError, EndOfStream

qtm_rt = pytest.importorskip("qtm_rt")
from qtm_rt.packet import QRTPacket, RTheader  # noqa: E402

CT = qp.ComponentType


def _m(positions_mm) -> np.ndarray:
    return (np.asarray(positions_mm, np.float32) * np.float32(0.001)).astype(np.float32)


def _expected_rows(script: srv.Script, k: int) -> np.ndarray:
    out = _m(script.positions_mm[k])
    out[np.isnan(out).any(axis=1)] = np.nan
    return out


# ------------------------------------------------------------------------------------------ the codec


def test_data_packet_layout_as_the_specification_writes_it():
    """A 3D data packet packed by hand from the tables of client/index.md decodes field by field."""
    body = struct.pack("<IHH", 2, 17, 3) + struct.pack("<3f", 1.5, -2.0, 3.25) + b"\xff" * 12
    comp = struct.pack("<Ii", 8 + len(body), 1) + body
    payload = struct.pack("<qII", 123_456_789, 4242, 1) + comp
    pkt = struct.pack("<ii", 8 + len(payload), 3) + payload
    (packet,) = qp.decode_datagram(pkt)
    assert packet.type == qp.PacketType.DATA
    data = qp.decode_data(packet.data)
    assert (data.timestamp_us, data.frame_number) == (123_456_789, 4242)
    m = data.markers(CT.THREE_D)
    assert (m.n_markers, m.drop_rate, m.out_of_sync_rate, m.labeled) == (2, 17, 3, True)
    np.testing.assert_array_equal(m.positions[0], [1.5, -2.0, 3.25])
    assert np.isnan(m.positions[1]).all()  # all bits set reads as NaN
    assert m.residuals is None and m.ids is None
    # the driver's encoder and the test server's own packing agree byte for byte
    assert qp.encode_data(123_456_789, 4242, (m,)) == pkt
    assert data.markers(CT.THREE_D_RESIDUALS) is None


@pytest.mark.parametrize("kind", list(qp.MARKER_COMPONENTS))
def test_every_3d_variant_decodes_as_qtm_rt_decodes_it(kind):
    script = srv.make_script(n_frames=12, n_markers=7)
    k = 3  # marker 1 is missing in frame 3
    wire = srv.data_packet(script.numbers[k], script.timestamps_us[k], [
        srv.component_3d(9 if kind == 1 else 1, script.positions_mm[k], script.residuals_mm[k]),  # another first
        srv.component_3d(int(kind), script.positions_mm[k], script.residuals_mm[k], drop=9, oos=2),
    ])
    ours = qp.decode_data(qp.decode_datagram(wire)[0].data)
    theirs = QRTPacket(wire[8:])
    assert (ours.timestamp_us, ours.frame_number) == (theirs.timestamp, theirs.framenumber)
    getter = {CT.THREE_D: theirs.get_3d_markers, CT.THREE_D_RESIDUALS: theirs.get_3d_markers_residual,
              CT.THREE_D_NO_LABELS: theirs.get_3d_markers_no_label,
              CT.THREE_D_NO_LABELS_RESIDUALS: theirs.get_3d_markers_no_label_residual}[kind]
    info, markers = getter()
    m = ours.markers(kind)
    assert (m.n_markers, m.drop_rate, m.out_of_sync_rate) == (info.marker_count, info.drop_rate, info.out_of_sync_rate)
    np.testing.assert_array_equal(m.positions, np.array([[p.x, p.y, p.z] for p in markers], np.float32))
    if m.residuals is not None:
        np.testing.assert_array_equal(m.residuals, np.array([p.residual for p in markers], np.float32))
    if m.ids is not None:
        assert m.ids.tolist() == [p.id for p in markers] == [1, 3, 4, 5, 6, 7]  # id 2 (marker 1) is missing
        assert m.n_markers == 6
    else:
        assert m.n_markers == 7 and np.isnan(m.positions[1]).all()


def test_markers_reencode_byte_exactly():
    script = srv.make_script(n_frames=12, n_markers=5)
    for kind in qp.MARKER_COMPONENTS:
        for k in (0, 3, 10):
            wire = srv.data_packet(script.numbers[k], script.timestamps_us[k],
                                   [srv.component_3d(int(kind), script.positions_mm[k], script.residuals_mm[k])])
            data = qp.decode_data(wire[8:])
            assert qp.encode_data(data.timestamp_us, data.frame_number, data.components) == wire


def test_other_components_are_kept_undecoded_and_skipped():
    analog = struct.pack("<Ii", 8 + 4, 3) + struct.pack("<i", 0)
    comp3d = srv.component_3d(1, np.ones((2, 3), np.float32), np.ones(2, np.float32))
    data = qp.decode_data(srv.data_packet(5, 10, [analog, comp3d])[8:])
    assert isinstance(data.components[0], qp.Component) and data.components[0].type == CT.ANALOG
    assert data.markers(CT.THREE_D).n_markers == 2


def test_parameters_xml():
    script = srv.make_script(n_markers=4)
    p = qp.decode_parameters(srv.string_packet(srv.XML, srv.parameters_xml(script, "1.22", {"general", "3d"}))[8:])
    assert p == qp.Parameters("1.22", 200.0, "+Z", ("M00", "M01", "M02", "M03"))
    assert p.up_axis == "z" and qp.Parameters(None, None, "-Y", ()).up_axis == "y"
    assert qp.decode_parameters(srv.parameters_xml(script, "1.22", {"general"})).labels is None
    assert qp.decode_parameters(qp.encode_parameters(("a&b", "<c>"), frequency_hz=360)).labels == ("a&b", "<c>")
    with pytest.raises(qp.MalformedPacket, match="not XML"):
        qp.decode_parameters(b"<QTM_Parameters_Ver_1.22><The_3D>")


def test_packet_reader_cuts_a_stream_at_any_boundary():
    script = srv.make_script(n_frames=6)
    stream = srv.string_packet(srv.COMMAND, "QTM RT Interface connected") + srv.packet(srv.EVENT, b"\x03")
    stream += b"".join(srv.data_packet(script.numbers[k], 0, [srv.component_3d(1, script.positions_mm[k],
                                                                               script.residuals_mm[k])])
                       for k in range(6)) + srv.packet(srv.NO_MORE_DATA, b"")
    whole = qp.PacketReader().feed(stream)
    assert [p.type for p in whole] == [1, 6] + [3] * 6 + [4]
    for step in (1, 3, 7, 64, 1000):
        reader = qp.PacketReader()
        got = []
        for i in range(0, len(stream), step):
            got += reader.feed(stream[i:i + step])
        assert got == whole and reader.pending == 0
    reader = qp.PacketReader()
    reader.feed(stream[:20])
    with pytest.raises(qp.MalformedPacket, match="size"):
        reader.feed(struct.pack("<ii", 3, 1) + stream)  # a header inside a packet's data is not one
    with pytest.raises(qp.MalformedPacket, match="type 1000"):
        qp.PacketReader().feed(struct.pack("<ii", 12, 1000) + b"abcd")
    with pytest.raises(qp.MalformedPacket, match="framing lost"):
        reader.feed(stream)  # stays broken until a new connection
    reader.reset()
    assert reader.feed(stream) == whole


def test_every_truncation_of_a_data_packet_raises_malformed():
    script = srv.make_script(n_frames=4, n_markers=3)
    wire = srv.data_packet(1, 2, [srv.component_3d(9, script.positions_mm[0], script.residuals_mm[0])])
    for cut in range(len(wire) - 8):
        with pytest.raises(qp.MalformedPacket):
            qp.decode_data(wire[8:8 + cut])
    for cut in range(len(wire)):
        with pytest.raises(qp.MalformedPacket):
            qp.decode_datagram(wire[:cut])
    with pytest.raises(qp.MalformedPacket, match="after the last"):
        qp.decode_data(wire[8:] + b"\0")
    with pytest.raises(qp.MalformedPacket, match="event"):
        qp.decode_event(b"")


def test_stream_command_text():
    assert qp.stream_command(CT.THREE_D) == "StreamFrames AllFrames 3D"
    assert qp.stream_command(CT.THREE_D_RESIDUALS, frequency_hz=60, udp_port=4545) == \
        "StreamFrames Frequency:60 UDP:4545 3DRes"
    assert qp.stream_command(CT.THREE_D_NO_LABELS, udp_port=4545, udp_address="10.0.0.2") == \
        "StreamFrames AllFrames UDP:10.0.0.2:4545 3DNoLabels"


# ------------------------------------------------------------- the test server, checked with qtm-rt
#
# The driver's tests run only against a server the official client has talked to: the module-scoped `rt_gate`
# runs qtm-rt's handshake and a few frames of every 3D component over TCP (its asyncio client) and over UDP (its
# `QRTPacket` on the datagrams; qtm-rt has no UDP receiver) on a fresh server. If qtm-rt cannot talk to it or
# reads other values than the script's, the fixture fails, and so does every test using `server` or `serve`.

RT_COMPONENTS = ("3d", "3dres", "3dnolabels", "3dnolabelsres")
GATE_FRAMES = 6  # checked per stream
# 4 s of frames: 8 streams of 6 frames, each running on until the stop arrives; a marker missing every 3rd frame
GATE_SCRIPT = srv.make_script(n_frames=800, n_markers=6, missing=tuple((k, k % 6) for k in range(0, 800, 3)))


def _check_rt_packet(p: QRTPacket, component: str, script: srv.Script) -> bool:
    """A data packet as qtm-rt decodes it equals the script's frame; True if a marker was missing in it."""
    k = p.framenumber - script.numbers[0]  # the gate's script has no gaps
    assert (script.numbers[k], script.timestamps_us[k]) == (p.framenumber, p.timestamp)
    getter = {"3d": p.get_3d_markers, "3dres": p.get_3d_markers_residual, "3dnolabels": p.get_3d_markers_no_label,
              "3dnolabelsres": p.get_3d_markers_no_label_residual}[component]
    got = getter()
    assert got is not None, f"no {component} component in frame {p.framenumber}"
    info, markers = got
    assert (info.drop_rate, info.out_of_sync_rate) == (k % 7, k % 3)
    pos, res = script.positions_mm[k], script.residuals_mm[k]
    seen = ~np.isnan(pos).any(axis=1)
    xyz = np.array([[m.x, m.y, m.z] for m in markers], np.float32).reshape(-1, 3)
    labeled = "nolabels" not in component
    if labeled:  # every label, all bits set (NaN) where missing
        assert info.marker_count == len(pos)
        np.testing.assert_array_equal(xyz, pos)
    else:  # only the markers seen, each with its id
        assert info.marker_count == int(seen.sum()) and [m.id for m in markers] == list(np.flatnonzero(seen) + 1)
        np.testing.assert_array_equal(xyz, pos[seen])
    if component.endswith("res"):
        r = np.array([m.residual for m in markers], np.float32)
        np.testing.assert_array_equal(r[seen] if labeled else r, res[seen])
        assert not labeled or np.isnan(r[~seen]).all()
    return not seen.all()


async def _rt_tcp_session(port: int, script: srv.Script) -> dict:
    """qtm-rt's own client: connect with version 1.22, the handshake, then a stream of each 3D component."""
    conn = await qtm_rt.connect("127.0.0.1", port, version="1.22", timeout=2)
    assert conn is not None, "qtm-rt could not connect (or set the version)"
    report = {"byte_order": await conn.byte_order(), "qtm_version": await conn.qtm_version(),
              "xml": await conn.get_parameters(["general", "3d"]), "state": await conn.get_state(),
              "current": await conn.get_current_frame(["3d"]), "streams": {}}
    for comp in RT_COMPONENTS:
        got: list = []
        done = asyncio.get_running_loop().create_future()

        def on_packet(p, got=got, done=done):
            got.append(p)
            if len(got) == GATE_FRAMES and not done.done():
                done.set_result(None)

        await conn.stream_frames(components=[comp], on_packet=on_packet)
        await asyncio.wait_for(done, 5.0)
        await conn.stream_frames_stop()
        await asyncio.sleep(0.05)
        await conn.qtm_version()  # a round trip: what the stream had in flight has arrived
        report["streams"][comp] = got[:GATE_FRAMES]
    conn.disconnect()
    return report


def _rt_udp_streams(port: int) -> dict:
    """Each 3D component streamed to a UDP port of our own (command by hand), datagrams kept as received."""
    out = {}
    with _raw_client(port) as sock:
        assert _read_packet(sock) == (1, b"QTM RT Interface connected\0")
        _send_command(sock, "Version 1.22")
        assert _read_packet(sock) == (1, b"Version set to 1.22\0")
        for comp in RT_COMPONENTS:
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as udp:
                udp.bind(("127.0.0.1", 0))
                udp.settimeout(2.0)
                _send_command(sock, f"StreamFrames AllFrames UDP:{udp.getsockname()[1]} {comp}")
                out[comp] = [udp.recv(65536) for _ in range(GATE_FRAMES)]
                _send_command(sock, "StreamFrames Stop")
    return out


async def _rt_tcp_to_the_end(port: int, script: srv.Script) -> tuple[list, list]:
    """qtm-rt streams a short measurement to its end: every frame, then the event "capture stopped"."""
    events: list = []
    conn = await qtm_rt.connect("127.0.0.1", port, version="1.22", timeout=2, on_event=events.append)
    assert conn is not None, "qtm-rt could not connect (or set the version)"
    got: list = []
    await conn.stream_frames(components=["3d"], on_packet=got.append)
    await asyncio.wait_for(conn.await_event(qtm_rt.QRTEvent.EventCaptureStopped), 5.0)
    conn.disconnect()
    return got, events


def _rt_udp_to_the_end(port: int, n_frames: int) -> tuple[list, tuple]:
    """The same over UDP: every datagram, a "no more data" datagram last, the event on the TCP connection."""
    with _raw_client(port) as sock, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as udp:
        _read_packet(sock)
        _send_command(sock, "Version 1.22")
        _read_packet(sock)
        udp.bind(("127.0.0.1", 0))
        udp.settimeout(2.0)
        _send_command(sock, f"StreamFrames AllFrames UDP:{udp.getsockname()[1]} 3d")
        datagrams = [udp.recv(65536) for _ in range(n_frames + 1)]
        return datagrams, _read_packet(sock)


def qtm_rt_check(script: srv.Script = GATE_SCRIPT, *, served: srv.Script | None = None) -> dict:
    """Run qtm-rt against a fresh `QtmTestServer` streaming `served` (default `script`) and compare what it reads
    with `script`; every disagreement raises. Returns what it saw."""
    with srv.QtmTestServer(script if served is None else served) as server:
        report = asyncio.run(_rt_tcp_session(server.port, script))
        datagrams = _rt_udp_streams(server.port)
        report["commands"] = list(server.commands)
    short = srv.make_script(n_frames=10, n_markers=6)
    with srv.QtmTestServer(short) as server:
        tcp_end, events = asyncio.run(_rt_tcp_to_the_end(server.port, short))
    with srv.QtmTestServer(short) as server:
        udp_end, event = _rt_udp_to_the_end(server.port, short.n_frames)
    assert [p.framenumber for p in tcp_end] == short.numbers and events[-1] == qtm_rt.QRTEvent.EventCaptureStopped
    assert [QRTPacket(d[8:]).framenumber for d in udp_end[:-1]] == short.numbers
    assert RTheader.unpack_from(udp_end[-1]) == (8, 4)  # no more data
    assert event == (6, bytes([srv.EVENT_CAPTURE_STOPPED]))
    for p in tcp_end + [QRTPacket(d[8:]) for d in udp_end[:-1]]:
        _check_rt_packet(p, "3d", short)
    assert report["byte_order"] == b"Byte order is little endian"
    assert report["qtm_version"].startswith(b"QTM Version is")
    root = ET.fromstring(report["xml"])
    assert root.tag == "QTM_Parameters_Ver_1.22" and float(root.findtext("General/Frequency")) == script.rate_hz
    assert tuple(n.text for n in root.iter("Name")) == script.labels
    assert report["state"] == qtm_rt.QRTEvent.EventConnected
    assert report["current"].framenumber == script.numbers[0]
    report["checked"] = {}
    for comp in RT_COMPONENTS:
        tcp = report["streams"][comp]
        udp = []
        for d in datagrams[comp]:
            assert RTheader.unpack_from(d) == (len(d), 3)  # one whole data packet per datagram
            udp.append(QRTPacket(d[8:]))
        for transport, packets in (("tcp", tcp), ("udp", udp)):
            numbers = [p.framenumber for p in packets]
            assert numbers == list(range(numbers[0], numbers[0] + GATE_FRAMES)), (transport, comp, numbers)
            missing = [_check_rt_packet(p, comp, script) for p in packets]
            assert any(missing), f"{transport} {comp}: no frame with a missing marker was checked"
            report["checked"][transport, comp] = numbers
    return report


@pytest.fixture(scope="module")
def rt_gate() -> dict:
    try:
        return qtm_rt_check()
    except Exception as exc:  # noqa: BLE001 - any failure closes the gate
        pytest.fail(f"the test server failed the qtm-rt check, so the driver is not tested on it: "
                    f"{type(exc).__name__}: {exc}")


@pytest.fixture()
def script():
    return srv.make_script(n_frames=40, n_markers=6)


@pytest.fixture()
def server(script, rt_gate):
    s = srv.QtmTestServer(script)
    yield s
    s.close()


@pytest.fixture()
def serve(rt_gate):
    """`serve(script, **options)`: a `QtmTestServer` for one test (closed after it), once qtm-rt has passed it."""
    made = []

    def make(script, **options):
        made.append(srv.QtmTestServer(script, **options))
        return made[-1]

    yield make
    for s in made:
        s.close()


def _raw_client(port: int) -> socket.socket:
    sock = socket.create_connection(("127.0.0.1", port), timeout=2.0)
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    return sock


def _read_packet(sock: socket.socket) -> tuple[int, bytes]:
    head = b""
    while len(head) < 8:
        head += sock.recv(8 - len(head))
    size, kind = RTheader.unpack(head)  # qtm-rt's header layout
    body = b""
    while len(body) < size - 8:
        body += sock.recv(size - 8 - len(body))
    return kind, body


def _send_command(sock: socket.socket, text: str) -> None:
    data = text.encode()  # the NUL is optional for clients
    sock.sendall(struct.pack("<ii", 8 + len(data), 1) + data)


def test_server_passes_the_qtm_rt_gate(rt_gate):
    """What the gate saw: the handshake in qtm-rt's order, then 6 consecutive frames of each of the four 3D
    components over TCP and over UDP, each equal to the script (NaN rows, residuals, ids)."""
    assert rt_gate["commands"][:2] == ["version 1.22", "byteorder"]
    assert set(rt_gate["checked"]) == {(t, c) for t in ("tcp", "udp") for c in RT_COMPONENTS}
    assert all(len(n) == GATE_FRAMES for n in rt_gate["checked"].values())
    assert "StreamFrames AllFrames UDP:" in " ".join(rt_gate["commands"])


def test_the_gate_fails_on_a_server_that_sends_other_values():
    """The gate compares values: a server whose one coordinate is 1 mm off is refused."""
    off = srv.make_script(n_frames=800, n_markers=6, missing=tuple((k, k % 6) for k in range(0, 800, 3)))
    off.positions_mm[:, 2, 0] += 1.0
    with pytest.raises(AssertionError, match="not equal"):
        qtm_rt_check(GATE_SCRIPT, served=off)


def test_server_refuses_bad_versions_and_unknown_commands():
    with srv.QtmTestServer(srv.make_script()) as server:
        assert asyncio.run(qtm_rt.connect("127.0.0.1", server.port, version="2.0", timeout=1)) is None
        with _raw_client(server.port) as sock:
            _read_packet(sock)
            _send_command(sock, "Version 1.99")
            assert _read_packet(sock) == (0, b"Version NOT supported\0")
            _send_command(sock, "Frobnicate")
            assert _read_packet(sock) == (0, b"Parse Error\0")
            _send_command(sock, "Version")
            assert _read_packet(sock) == (1, b"Version is 1.1\0")  # the default without a Version command


# --------------------------------------------------------------------------------------- the driver


def _stream_command(drv, transport: str) -> str:
    """The StreamFrames command the driver sends on its current connection."""
    udp = f"UDP:{drv.udp_address[1]} " if transport == "udp" else ""
    return f"StreamFrames AllFrames {udp}{qp.COMPONENT_NAMES[drv.component]}"


def _url(server, **opts) -> str:
    query = "&".join(f"{k}={v}" for k, v in opts.items())
    return f"qtm://127.0.0.1:{server.port}" + (f"?{query}" if query else "")


@pytest.mark.parametrize("transport,components", [("tcp", "3d"), ("tcp", "3dres"), ("udp", "3d"), ("udp", "3dres")])
def test_driver_receives_every_frame_with_labels_and_nan(server, script, transport, components):
    with open_driver(_url(server, transport=transport, components=components)) as drv:
        info = drv.streams["0"]
        assert info.marker_names == script.labels and info.rate_hz == 200.0 and info.up_axis == "z"
        frames = read_frames(drv, script.n_frames)
        assert [f.index for f in frames] == script.numbers
        assert [f.t_s for f in frames] == [t * 1e-6 for t in script.timestamps_us]
        for k, f in enumerate(frames):
            assert f.performer == "0" and f.positions.dtype == np.float32
            np.testing.assert_array_equal(f.positions, _expected_rows(script, k))
            f.check(len(script.labels))
            assert f.markers.drop_rate == k % 7
        assert np.isnan(frames[3].positions[1]).all() and np.isnan(frames[11].positions[5]).all()
        if components == "3dres":
            ok = ~np.isnan(script.positions_mm[0]).any(axis=1)
            np.testing.assert_array_equal(frames[0].markers.residuals[ok], script.residuals_mm[0][ok])
        assert wait_until(lambda: drv.counters["no_more_data"] == 1)  # the end of the measurement
        c = drv.counters
        assert c["frames"] == script.n_frames
        assert c["dropped"] == c["malformed"] == c["reconnects"] == c["overflow"] == c["foreign"] == 0
        # the capture-stopped event may come in a later read than "no more data"
        assert wait_until(lambda: drv.session.idle and drv.last_event == qp.Event.CAPTURE_STOPPED)
        assert drv.qtm_version.startswith("QTM Version is")
        want = "StreamFrames AllFrames " + ("UDP:%d " % drv.udp_address[1] if transport == "udp" else "")
        assert server.commands[:4] == ["Version 1.22", "QTMVersion", "GetParameters General 3D",
                                      want + qp.COMPONENT_NAMES[drv.component]]
        recv = np.array([f.recv_s for f in frames])
        assert np.all(np.diff(recv) >= 0)


@pytest.mark.parametrize("components", ["3dnolabels", "3dnolabelsres"])
def test_driver_no_labels_rows_by_id(server, script, components):
    with open_driver(_url(server, components=components)) as drv:
        frames = read_frames(drv, script.n_frames)
        assert len(frames) == script.n_frames
        names = drv.streams["0"].marker_names
        assert names == tuple(f"id{j + 1}" for j in range(6))  # all six seen in frame 0
        for k, f in enumerate(frames):
            np.testing.assert_array_equal(f.positions, _expected_rows(script, k))


def test_driver_frequency_option_counts_no_drop_for_the_stride(serve, script):
    with serve(script) as server:
        with open_driver(_url(server, frequency=100)) as drv:
            frames = read_frames(drv, script.n_frames // 2)
            assert [f.index for f in frames] == script.numbers[::2]
            assert drv.streams["0"].rate_hz == 100.0
            assert drv.counters["dropped"] == 0
            assert server.commands[3] == "StreamFrames Frequency:100 3D"


@pytest.mark.parametrize("transport", ["tcp", "udp"])
def test_fault_server_restarts_and_frames_resume(serve, script, transport):
    first = serve(script, hooks={15: "silence"})
    port = first.port
    with open_driver(f"qtm://127.0.0.1:{port}?watchdog_ms=300&transport={transport}") as drv:
        got = read_frames(drv, 15)
        assert [f.index for f in got] == script.numbers[:15]
        first.close()  # QTM goes away
        assert drv.read(0.3) is None
        assert wait_until(lambda: drv.counters["reconnects"] >= 1)
        second = serve(script, port=port, start=20)  # ... and comes back, 5 frames later
        try:
            again = read_frames(drv, script.n_frames - 20)
            assert [f.index for f in again] == script.numbers[20:]
            assert drv.counters["dropped"] == 5  # the frames streamed while we were away
            assert second.commands[:3] == ["Version 1.22", "QTMVersion", "GetParameters General 3D"]
            assert second.commands[3] == _stream_command(drv, transport)  # a new UDP port after the reconnect
            assert drv.counters["malformed"] == drv.counters["duplicates"] == 0
            assert drv.last_error
        finally:
            second.close()


def test_fault_garbage_on_the_stream_reconnects_and_frames_resume(serve, script):
    with serve(script, hooks={10: "garbage"}) as server:
        with open_driver(_url(server)) as drv:
            frames = read_frames(drv, script.n_frames, timeout_s=2.0)
            idx = [f.index for f in frames]
            assert idx[:10] == script.numbers[:10] and idx[-1] == script.numbers[-1]
            # what QTM sent after the garbage, until the new connection, is lost and counted as dropped
            assert idx[10:] == list(range(idx[10], idx[-1] + 1)) and idx[10] > script.numbers[10]
            assert drv.counters["dropped"] == script.n_frames - len(frames)
            assert drv.counters["malformed"] == 1 and drv.counters["reconnects"] == 1
            assert "framing" in drv.last_error
            assert len(server.clients) == 2


def test_fault_plausible_bogus_header_stalls_until_the_watchdog_reconnects(serve, script):
    """A header that announces 1 MB swallows the frames after it; the watchdog ends it: one truncated packet."""
    with serve(script, hooks={10: "bogus_header"}, speed=0.25) as server:  # 50 frames/s
        with open_driver(_url(server, watchdog_ms=150)) as drv:
            frames = read_frames(drv, 10)
            assert drv.read(0.1) is None
            assert wait_until(lambda: drv.counters["reconnects"] == 1)
            rest = read_frames(drv, 1, timeout_s=2.0)
            assert rest and rest[0].index > script.numbers[10]  # the frames swallowed are lost ...
            assert drv.counters["malformed"] == 1 and drv.counters["watchdog"] == 1
            assert [f.index for f in frames] == script.numbers[:10]


@pytest.mark.parametrize("transport", ["tcp", "udp"])
def test_fault_framed_garbage_and_truncated_packets_are_counted_and_skipped(serve, script, transport):
    hooks = {5: "framed_garbage", 9: "truncated", 14: "truncated", 20: "framed_garbage", 30: "error"}
    if transport == "udp":
        hooks[25] = "garbage"  # five random datagrams
    with serve(script, hooks=hooks) as server:
        with open_driver(_url(server, transport=transport)) as drv:
            frames = read_frames(drv, script.n_frames)
            assert [f.index for f in frames] == script.numbers  # each fault came before a good frame
            assert wait_until(lambda: drv.counters["server_errors"] == 1)
            assert drv.counters["malformed"] == 4 + (5 if transport == "udp" else 0)
            assert drv.counters["reconnects"] == 0 and drv.counters["dropped"] == 0


def test_udp_datagrams_from_another_host_are_counted_as_foreign_and_ignored(serve):
    """Valid data packets with the stream's own frame numbers (and zeros for positions), and garbage, sent to the
    driver's UDP port from another address while QTM streams: counted as foreign, never a frame, no other count."""
    script = srv.make_script(n_frames=60, n_markers=6)
    fakes = [srv.data_packet(n, 0, [srv.component_3d(1, np.zeros((6, 3), np.float32), np.zeros(6, np.float32))])
             for n in script.numbers[10:40]] + [b"\xff" * 16, b""]
    with serve(script, speed=0.5) as server, second_host_socket() as foreign:  # 100 frames/s: 0.6 s of stream
        with open_driver(_url(server, transport="udp")) as drv:
            first = read_frames(drv, 5)
            for d in fakes:
                foreign.sendto(d, ("127.0.0.1", drv.udp_address[1]))
            assert wait_until(lambda: drv.counters["foreign"] == len(fakes))
            assert drv.counters["frames"] < script.n_frames  # the server's stream was still flowing
            frames = first + read_frames(drv, script.n_frames - 5)
            assert wait_until(lambda: drv.counters["no_more_data"] == 1)
            assert [f.index for f in frames] == script.numbers
            for k, f in enumerate(frames):
                np.testing.assert_array_equal(f.positions, _expected_rows(script, k))
            c = drv.counters
            assert c["foreign"] == len(fakes) and c["frames"] == script.n_frames
            assert c["malformed"] == c["duplicates"] == c["rewinds"] == c["dropped"] == c["reconnects"] == 0


@pytest.mark.parametrize("transport", ["tcp", "udp"])
def test_frame_divided_over_two_packets_is_one_frame(serve, script, transport):
    """Over UDP QTM may send one frame as several data packets with the same number, each with some components."""
    with serve(script, hooks={6: "split", 7: "split", 30: "split"}) as server:
        with open_driver(_url(server, transport=transport)) as drv:
            frames = read_frames(drv, script.n_frames)
            assert [f.index for f in frames] == script.numbers
            c = drv.counters
            assert c["other"] == 3 and c["duplicates"] == 0 and c["malformed"] == 0 and c["dropped"] == 0


@pytest.mark.parametrize("transport", ["tcp", "udp"])
def test_fault_frame_number_gap_is_counted_as_dropped(serve, transport):
    script = srv.make_script(n_frames=30, gaps={10: 4, 20: 1})
    with serve(script) as server:
        with open_driver(_url(server, transport=transport)) as drv:
            frames = read_frames(drv, 30)
            assert [f.index for f in frames] == script.numbers and frames[10].index - frames[9].index == 5
            assert drv.counters["dropped"] == 5 and drv.counters["malformed"] == 0
            assert server.commands[3] == _stream_command(drv, transport)


def test_real_time_slower_than_capture_steps_by_two_without_drops(serve):
    """QTM's real-time processing at half the capture rate numbers the frames it sends 0, 2, 4, ..."""
    gaps = {k: 1 for k in range(1, 30)}
    gaps[20] = 3  # one frame of the real-time stream lost: numbers 38 -> 42
    script = srv.make_script(n_frames=30, gaps=gaps)
    with serve(script) as server:
        with open_driver(_url(server)) as drv:
            frames = read_frames(drv, 30)
            assert [f.index for f in frames] == script.numbers and frames[1].index - frames[0].index == 2
            assert drv.counters["dropped"] == 1 and drv.session.stride == 2


@pytest.mark.parametrize("transport", ["tcp", "udp"])
def test_fault_silent_server_watchdog_fires_read_returns_none_no_hang(serve, script, transport):
    with serve(script, hooks={8: "silence"}) as server:
        with open_driver(_url(server, watchdog_ms=500, transport=transport)) as drv:
            assert len(read_frames(drv, 8)) == 8
            t0 = time.monotonic()
            assert drv.read(0.3) is None
            assert 0.28 <= time.monotonic() - t0 < 0.6
            assert wait_until(lambda: drv.counters["watchdog"] == 1)
            rest = read_frames(drv, script.n_frames - 8)  # the watchdog reconnected: the stream goes on
            assert [f.index for f in rest] == script.numbers[8:]
            assert drv.counters["reconnects"] >= 1 and not drv.silent
            assert len(server.clients) >= 2 and _stream_command(drv, transport) in server.commands[4:]
            t0 = time.monotonic()
        assert time.monotonic() - t0 < 1.0  # close() joined the reader thread promptly


def test_idle_server_is_not_reconnected(serve, script):
    """After "no more data" the watchdog counts the silence but keeps the connection (QTM has no measurement)."""
    short = srv.make_script(n_frames=5)
    with serve(short) as server:
        with open_driver(_url(server, watchdog_ms=100)) as drv:
            assert len(read_frames(drv, 5)) == 5
            assert wait_until(lambda: drv.counters["watchdog"] == 1)
            time.sleep(0.3)
            assert drv.counters["reconnects"] == 0 and len(server.clients) == 1 and drv.session.idle
            assert "GetState" in server.commands  # it asked instead; the reply, "capture stopped", keeps it idle
            assert drv.last_event == qp.Event.CAPTURE_STOPPED
            server.clients[0].last_event = srv.EVENT_CAPTURE_STARTED  # QTM says it captures, yet sends nothing:
            assert wait_until(lambda: drv.counters["reconnects"] >= 1)  # the next silence reconnects


def test_camera_settings_changed_asks_for_the_parameters_again(serve, script):
    with serve(script, hooks={10: "event:11"}) as server:
        with open_driver(_url(server)) as drv:
            read_frames(drv, script.n_frames)
            assert wait_until(lambda: server.commands.count("GetParameters General 3D") == 2)
            assert drv.counters["events"] >= 1


def test_session_mismatched_marker_count_is_skipped_and_parameters_asked_again():
    session = QtmSession()
    session.set_parameters(qp.Parameters("1.22", 100.0, "+Y", ("a", "b")))
    assert session.streams["0"].up_axis == "y"
    three = qp.Markers3D(CT.THREE_D, 0, 0, np.ones((3, 3), np.float32))
    pkt = qp.Packet(qp.PacketType.DATA, qp.encode_data(0, 1, (three,))[8:])
    assert session.feed(pkt, 0.0) == [] and session.counters["mismatched"] == 1 and session.need_parameters
    session.feed(qp.Packet(qp.PacketType.XML, qp.encode_parameters(("a", "b", "a")).encode()), 0.0)
    assert session.streams["0"].marker_names == ("a", "b", "a#2") and not session.need_parameters
    pkt = qp.Packet(qp.PacketType.DATA, qp.encode_data(0, 2, (three,))[8:])
    (frame,) = session.feed(pkt, 0.0)
    np.testing.assert_allclose(frame.positions, 0.001)
    inf = qp.Markers3D(CT.THREE_D, 0, 0, np.full((3, 3), np.inf, np.float32))
    assert session.feed(qp.Packet(3, qp.encode_data(0, 3, (inf,))[8:]), 0.0) == []
    assert session.counters["malformed"] == 1


def test_options_and_url_errors(server):
    with pytest.raises(ConfigError, match="unknown option 'bogus'"):
        open_driver(_url(server, bogus=1))
    for bad in ("transport=sctp", "udp_port=80", "frequency=0", "components=6d", "version=2.0", "queue=0",
                "watchdog_ms=-1"):
        with pytest.raises(ConfigError, match=bad.split("=")[0] + "="):
            open_driver(_url(server) + "?" + bad)
    with pytest.raises(ConfigError, match="transport="):
        QtmDriver(f"127.0.0.1:{server.port}", transport="sctp")  # direct construction is checked alike
    with pytest.raises(TypeError):
        QtmDriver(f"127.0.0.1:{server.port}", bogus=1)
    with pytest.raises(ConfigError, match="give the QTM host"):
        open_driver("qtm://")
    with pytest.raises(ConfigError, match="bad port"):
        open_driver("qtm://127.0.0.1:99999")
    with pytest.raises(DriverError, match="refused protocol version 1.99|Version NOT supported"):
        open_driver(_url(server, version="1.99"))
    free = socket.socket()
    free.bind(("127.0.0.1", 0))
    port = free.getsockname()[1]
    free.close()
    with pytest.raises(DriverError, match="cannot open"):
        open_driver(f"qtm://127.0.0.1:{port}")


def test_close_twice_and_read_after_close(server):
    drv = open_driver(_url(server))
    drv.close()
    drv.close()
    list(drv)  # what was queued before close() is still handed out, then the iteration ends
    with pytest.raises(EndOfStream):
        drv.read(0.01)
    assert list(drv) == []
    assert wait_until(lambda: "StreamFrames Stop" in server.commands)


def test_record_writes_a_live_qtm_stream_to_c3d(serve, tmp_path):
    """`livelaban record qtm://...` collects the stream into a C3D that replays the same frames."""
    from livelaban.drivers.formats.c3d import read_c3d

    from livelaban.cli import main

    script = srv.make_script(n_frames=60, n_markers=5)
    out = tmp_path / "live.c3d"
    with serve(script) as server:
        assert main(["record", _url(server), str(out), "--frames", "50"]) == 0
    rec = read_c3d(out)
    assert rec.n_frames == 50 and rec.first_frame == script.numbers[0] and rec.rate_hz == 200.0
    assert rec.marker_names == script.labels
    np.testing.assert_allclose(rec.positions[10], _expected_rows(script, 10), atol=1e-6)
    assert np.isnan(rec.positions[3, 1]).all()


def test_slow_consumer_overflow_drops_oldest(serve, script):
    with serve(script, speed=10.0) as server:
        with open_driver(_url(server, queue=8)) as drv:
            assert wait_until(lambda: drv.counters["frames"] == script.n_frames)
            frames = read_frames(drv, 8, timeout_s=1.0)
            assert [f.index for f in frames] == script.numbers[-8:]
            assert drv.counters["overflow"] == script.n_frames - 8


def test_allow_names_the_hosts_whose_udp_datagrams_are_taken(serve):
    """allow= replaces the default (the QTM host only): with allow=127.0.0.2 the server's own datagrams from
    127.0.0.1 are foreign, and a data packet from 127.0.0.2 is a frame."""
    script = srv.make_script(n_frames=30, n_markers=6)
    relayed = srv.data_packet(script.numbers[-1] + 100, 0, [srv.component_3d(1, np.ones((6, 3), np.float32) * 1000.0,
                                                                               np.zeros(6, np.float32))])
    with serve(script, speed=0.5) as server, second_host_socket() as relay:
        with open_driver(_url(server, transport="udp", allow="127.0.0.2")) as drv:
            # every data packet, and the no-more-data packet that follows them over UDP
            assert wait_until(lambda: drv.counters["foreign"] == script.n_frames + 1, timeout_s=5.0)
            assert drv.read(0.05) is None and drv.counters["frames"] == 0
            foreign = drv.counters["foreign"]
            relay.sendto(relayed, ("127.0.0.1", drv.udp_address[1]))
            (frame,) = read_frames(drv, 1)
            assert frame.index == script.numbers[-1] + 100 and np.all(frame.positions == 1.0)
            assert drv.counters["foreign"] == foreign and drv.counters["malformed"] == 0
    with pytest.raises(ConfigError, match="allow="):
        open_driver(_url(server, transport="udp", allow="no host!"))
