"""NatNet: the decoder against real Motive packets and what the NatNet SDK's sample client printed for them."""

from __future__ import annotations

import re
import socket
import struct
import threading
import time
from decimal import ROUND_HALF_UP, Decimal
from pathlib import Path

import numpy as np
import pytest
from drivertools import read_frames, second_host_socket, wait_until
from livelaban.drivers import natnet_decode as nd
from livelaban.drivers import natnet_encode as ne
from livelaban.drivers import natnet_layout as nl
from livelaban.drivers import natnet_messages as nm
from livelaban.drivers.base import open_driver
from livelaban.drivers.natnet_session import NatNetSession
from natnet_peer import MotivePeer, capture_frames, defs_and_info

from livelaban.errors import ConfigError, DriverError, EndOfStream

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "natnet" / "test_data"
V3 = nm.Version(3, 0)


def _need_data() -> Path:
    if not DATA.is_dir():
        pytest.skip(f"real NatNet traffic not found at {DATA}")
    return DATA


def _packet(name: str) -> bytes:
    return (_need_data() / name).read_bytes()


@pytest.fixture(scope="module")
def capture():
    pytest.importorskip("dpkt")
    from livelaban.drivers.pcap import read_udp

    return read_udp(_need_data() / "raw" / "traffic.pcapng")


# ------------------------------------------------------------------------------------ the SDK's printout


def _sample_client(text: str) -> tuple[dict[int, dict], dict]:
    """Frames and data descriptions as SampleClient printed them (threads interleave stray lines: ignored)."""
    frames: dict[int, dict] = {}
    defs: dict = {"rigid": [], "sets": {}}
    cur = None
    rb_next = False
    set_name = None
    for line in text.splitlines():
        if m := re.fullmatch(r"FrameID : (\d+)", line):
            cur = {"others": [], "rigid": [], "labeled": [], "counts": {}}
            frames[int(m[1])] = cur
            set_name = None
            continue
        if m := re.fullmatch(r"MarkerSet Name : (.*)", line):
            set_name = m[1]
            defs["sets"][set_name] = []
            continue
        if m := re.fullmatch(r"RigidBody (Name|ID|Parent ID) : (.*)", line):
            if m[1] == "Name":
                defs["rigid"].append({"markers": []})
            defs["rigid"][-1][m[1]] = m[2]
            set_name = None
            continue
        if m := re.fullmatch(r"\t\tPosition: (.*)", line):
            defs["rigid"][-1]["markers"].append(m[1])
            continue
        if set_name is not None and re.fullmatch(r"[A-Za-z]\w*", line):
            defs["sets"][set_name].append(line)
            continue
        if cur is None:
            continue
        if m := re.fullmatch(r"(Timestamp|Timecode) : (.*)", line):
            cur[m[1]] = m[2]
        elif m := re.fullmatch(r"(Software|System) latency : (\S+) milliseconds", line):
            cur[m[1]] = m[2]
        elif m := re.fullmatch(
            r"(Other Markers|Rigid Bodies|Skeletons|Labeled Markers|Force Plate|Device) \[Count=(\d+)\]", line
        ):
            cur["counts"][m[1]] = int(m[2])
        elif m := re.fullmatch(r"Other Marker (\d+) : (\S+)\t(\S+)\t(\S+)", line):
            cur["others"].append(m.groups()[1:])
        elif m := re.fullmatch(r"Rigid Body \[ID=(\d+)  Error=(\S+)  Valid=(\d)\]", line):
            cur["rigid"].append({"head": m.groups()})
        elif line.startswith("\t") and line.strip() == "x\ty\tz\tqx\tqy\tqz\tqw":
            rb_next = True
        elif rb_next and line.startswith("\t"):
            cur["rigid"][-1]["pose"] = tuple(line.split())
            rb_next = False
        elif m := re.fullmatch(
            r"Labeled Marker \[ModelID=(\d+), MarkerID=(\d+), Occluded=(\d), PCSolved=(\d), ModelSolved=(\d)\] "
            r"\[size=(\S+)\] \[pos=(\S+),(\S+),(\S+)\]",
            line,
        ):
            cur["labeled"].append(m.groups())
    return frames, defs


@pytest.fixture(scope="module")
def printed():
    return _sample_client((_need_data() / "raw" / "SampleClient_output.txt").read_text())


def _f2(x: float) -> str:
    """``%3.2f`` as the Windows C runtime that ran SampleClient printed it.

    That runtime takes 17 significant digits first and rounds those half away from zero, so 1356.125 prints as
    1356.13 where Python's exact rounding gives 1356.12 (14 of the 251 frames differ in the last digit).
    """
    text = str(Decimal("%.17g" % float(x)).quantize(Decimal("0.01"), rounding=ROUND_HALF_UP))
    return "-0.00" if text == "0.00" and np.signbit(x) else text


def _as_printed(frame: nm.FrameOfData, clock_hz: int) -> dict:
    """What SampleClient would print for this frame, field by field."""
    lm = frame.labeled_markers
    rb = frame.rigid_bodies
    return {
        "Timestamp": _f2(frame.timestamp_s),
        "Timecode": nm.timecode_string(frame.timecode, frame.timecode_subframe),
        "Software": _f2((frame.stamp_transmit - frame.stamp_data_received) * 1000.0 / clock_hz),
        "System": _f2((frame.stamp_transmit - frame.stamp_mid_exposure) * 1000.0 / clock_hz),
        "counts": {
            "Other Markers": len(frame.legacy_markers), "Rigid Bodies": len(rb), "Skeletons": len(frame.skeletons),
            "Labeled Markers": len(lm), "Force Plate": len(frame.force_plates), "Device": len(frame.devices),
        },
        "others": [tuple(_f2(v) for v in p) for p in frame.legacy_markers],
        "rigid": [
            {"head": (str(rb.ids[i]), _f2(rb.mean_errors[i]), str(int(rb.tracking_valid[i]))),
             "pose": tuple(_f2(v) for v in (*rb.positions[i], *rb.orientations[i]))}
            for i in range(len(rb))
        ],
        "labeled": [
            (str(lm.model_ids[i]), str(lm.marker_ids[i]), *(str(int(bool(lm.params[i] & bit)))
             for bit in (nm.OCCLUDED, nm.PC_SOLVED, nm.MODEL_SOLVED)),
             _f2(lm.sizes[i]), *(_f2(v) for v in lm.positions[i]))
            for i in range(len(lm))
        ],
    }


# ------------------------------------------------------------------------------------------- the packets


def test_every_packet_decodes():
    kinds = {}
    for path in sorted(_need_data().glob("*.bin")):
        msg = nd.decode(path.read_bytes(), V3)
        kinds[path.name] = type(msg).__name__
    assert kinds == {
        "connect_packet_v3.bin": "Hello", "discovery_packet_v3.bin": "Hello",
        "echorequest_packet_v3.bin": "EchoRequest", "echoresponse_packet_v3.bin": "EchoResponse",
        "mocapframe_packet_occluded_v3.bin": "FrameOfData", "mocapframe_packet_v3.bin": "FrameOfData",
        "modeldef_packet_v3.bin": "ModelDefinitions", "requestmodeldef_packet_v3.bin": "Message",
        "serverinfo_packet_v3.bin": "ServerInfo",
    }


def test_server_info_packet(printed):
    info = nd.decode(_packet("serverinfo_packet_v3.bin"))
    # SampleClient: "Application: Motive (ver. 2.1.0.0)", "NatNet Version: 3.0.0.0"
    assert (info.app_name, str(info.app_version), str(info.natnet_version)) == ("Motive", "2.1.0.0", "3.0.0.0")
    assert info.clock_hz == 3312787
    assert (info.data_port, info.multicast, info.multicast_address) == (1511, True, "239.255.42.99")
    assert nd.decode(ne.encode_server_info(info)) == info


def test_connect_discovery_echo_packets():
    for name, mid in (("connect_packet_v3.bin", 0), ("discovery_packet_v3.bin", 14)):
        raw = _packet(name)
        hello = nd.decode(raw)
        assert (hello.message_id, hello.name, hello.natnet_version) == (mid, "NatNetLib", nm.Version(3))
        assert ne.encode_hello(hello) == raw
    req = nd.decode(_packet("echorequest_packet_v3.bin"))
    resp = nd.decode(_packet("echoresponse_packet_v3.bin"))
    assert req.client_ticks == resp.client_ticks == 278554190
    assert resp.server_ticks == 1416498545924
    assert ne.encode_echo_request(req.client_ticks) == _packet("echorequest_packet_v3.bin")
    assert _packet("requestmodeldef_packet_v3.bin") == ne.encode_request_model_definitions()


def test_model_definitions_packet_matches_sample_client(printed):
    _, defs = printed
    raw = _packet("modeldef_packet_v3.bin")
    md = nd.decode(raw, V3)
    assert ne.encode_model_definitions(md, V3) == raw  # byte for byte
    (rb,) = md.rigid_bodies
    (want,) = defs["rigid"]
    assert (rb.name, str(rb.id), str(rb.parent_id)) == (want["Name"], want["ID"], want["Parent ID"])
    assert [", ".join(_f2(v) for v in p) for p in rb.marker_offsets] == want["markers"]
    assert {s.name: list(s.marker_names) for s in md.marker_sets} == defs["sets"]
    assert defs["sets"]["RaceQuad"] == ["Marker1", "Marker2", "Marker3", "Marker4", "Marker5"]


def test_frame_packet_matches_sample_client(printed):
    frames, _ = printed
    clock = nd.decode(_packet("serverinfo_packet_v3.bin")).clock_hz
    raw = _packet("mocapframe_packet_v3.bin")
    frame = nd.decode(raw, V3)
    assert frame.frame_number == 162734
    assert _as_printed(frame, clock) == {k: v for k, v in frames[162734].items()}
    assert frame.timestamp_s == pytest.approx(1356.1166666, abs=1e-6)
    assert (frame.stamp_mid_exposure, frame.stamp_data_received, frame.stamp_transmit) == (
        1416497730518, 1416497745808, 1416497748722)
    assert ne.encode_frame(frame, V3) == raw  # byte for byte, end tag included


def test_capture_frames_match_sample_client_one_by_one(capture, printed):
    frames, _ = printed
    clock = None
    decoded = {}
    for d in capture.datagrams:
        if d.src[1] == 1510 and d.payload[:2] == b"\x01\x00":
            clock = nd.decode(d.payload).clock_hz
        if d.dst[1] == 1511:
            f = nd.decode(d.payload, V3)
            decoded[f.frame_number] = f
    assert clock == 3312787
    assert len(decoded) == 518 and sorted(decoded) == list(range(162734, 162734 + 518))
    assert len(frames) == 251 and set(frames) <= set(decoded)  # SampleClient printed the first 251
    mismatched = [n for n, want in frames.items() if _as_printed(decoded[n], clock) != want]
    assert mismatched == []
    # the printout is not trivially constant: timestamps and latencies move
    assert len({w["Timestamp"] for w in frames.values()}) > 100
    assert len({w["Software"] for w in frames.values()}) > 20


def test_occluded_marker_flag():
    frame = nd.decode(_packet("mocapframe_packet_occluded_v3.bin"), V3)
    lm = frame.labeled_markers
    assert frame.frame_number == 269007
    assert [m.name for m in frame.marker_sets] == ["FakeTree", "all"]
    assert lm.model_ids.tolist() == [7, 7, 7, 7] and lm.marker_ids.tolist() == [2, 3, 4, 5]
    assert lm.occluded.tolist() == [True, False, False, False]
    assert lm.params.tolist() == [11, 10, 10, 10]


def test_frames_reencode_as_4x_and_decode_back(capture):
    """4.0 adds the precision stamp, 4.1 the byte sizes; the real 3.0 frames survive both layouts."""
    raws = [d.payload for d in capture.to_port(1511)][:50] + [_packet("mocapframe_packet_occluded_v3.bin")]
    for raw in raws:
        frame = nd.decode(raw, V3)
        for version in (nm.Version(4, 0), nm.Version(4, 1)):
            packet = ne.encode_frame(frame, version)
            assert nd.detect_frame_version(packet) == version
            back = nd.decode(packet, version)
            assert ne.encode_frame(back, V3) == raw
        assert nd.detect_frame_version(raw) == V3


def test_4_1_byte_sizes_skip_what_a_newer_version_appends():
    """A section grown by an unknown future field is stepped over by its byte size; records may widen."""
    frame = nd.decode(_packet("mocapframe_packet_v3.bin"), V3)
    packet = bytearray(ne.encode_frame(frame, nm.Version(4, 1)))
    # Rebuild by hand: widen every labeled marker record from 26 to 30 bytes, as a newer server might.
    lm = frame.labeled_markers.records
    head = packet.index(b"\x06\x00\x00\x00" + (26 * 6).to_bytes(4, "little"))
    wide = b"".join(bytes(r) + b"\xaa\xbb\xcc\xdd" for r in np.asarray(lm).copy())
    new = packet[:head] + b"\x06\x00\x00\x00" + len(wide).to_bytes(4, "little") + wide + packet[head + 8 + 156:]
    new[2:4] = (len(new) - 4).to_bytes(2, "little")
    back = nd.decode(bytes(new), nm.Version(4, 1))
    np.testing.assert_array_equal(back.labeled_markers.positions, frame.labeled_markers.positions)
    np.testing.assert_array_equal(back.labeled_markers.residuals, frame.labeled_markers.residuals)
    assert back.timestamp_s == frame.timestamp_s and back.stamp_transmit == frame.stamp_transmit


def test_4_1_unknown_description_type_is_skipped():
    md = nd.decode(_packet("modeldef_packet_v3.bin"), V3)

    def with_unknown(version: nm.Version, sized: bool) -> bytes:
        payload = bytearray(ne.encode_model_definitions(md, version)[4:])
        payload[0:4] = (len(md.descriptions) + 1).to_bytes(4, "little")
        payload += (42).to_bytes(4, "little") + ((7).to_bytes(4, "little") if sized else b"") + b"future!"
        return ne.encode(nm.MessageId.MODELDEF, bytes(payload))

    back = nd.decode(with_unknown(nm.Version(4, 1), True), nm.Version(4, 1))
    assert [type(d).__name__ for d in back.descriptions] == [
        "RigidBodyDescription", "MarkerSetDescription", "MarkerSetDescription", "UnknownDescription"]
    assert back.descriptions[-1] == nm.UnknownDescription(42, 7)
    assert [d.name for d in back.marker_sets] == ["RaceQuad", "all"]
    with pytest.raises(nm.MalformedPacket, match="unknown description type 42"):  # 3.x: no size to skip by
        nd.decode(with_unknown(V3, False), V3)


@pytest.mark.parametrize("name", ["mocapframe_packet_v3.bin", "modeldef_packet_v3.bin", "serverinfo_packet_v3.bin"])
def test_every_truncation_raises_malformed(name):
    raw = _packet(name)
    for n in range(len(raw)):
        with pytest.raises(nm.MalformedPacket):  # the header's size no longer matches the datagram
            nd.decode(raw[:n], V3)


def test_truncated_payloads_with_consistent_header_raise():
    raw = _packet("mocapframe_packet_v3.bin")
    # cutting the end tag still decodes (the SDK ignores it); cutting into the params or earlier fails
    for n in range(4, len(raw) - 4):
        fixed = bytearray(raw[:n])
        fixed[2:4] = (n - 4).to_bytes(2, "little")
        with pytest.raises(nm.MalformedPacket):
            nd.decode(bytes(fixed), V3)


def test_bad_versions_and_ids():
    with pytest.raises(nm.UnsupportedVersion, match="2.9"):
        nd.decode(_packet("mocapframe_packet_v3.bin"), nm.Version(2, 9))
    with pytest.raises(nm.MalformedPacket, match="unknown message id 77"):
        nd.decode(ne.encode(77, b"xx"))
    assert nm.Version.parse("4.1") == (4, 1, 0, 0) and str(nm.Version.parse("3.0.0.0")) == "3.0.0.0"
    for bad in ("", "4.x", "1.2.3.4.5", "300"):
        with pytest.raises(ValueError):
            nm.Version.parse(bad)


# ------------------------------------------------------------------------------------ the session (no I/O)


def test_session_names_performers_from_the_definitions(capture):
    info, defs = defs_and_info(capture)
    session = NatNetSession(names_wait_s=10.0)
    out = []
    for k, raw in enumerate(capture_frames(capture)):
        if k == 4:  # as captured: the definitions came after the first four frames
            out += session.feed(info, 0.0) + session.feed(defs, 0.0)
        out += session.feed(raw, float(k))
    assert session.version == V3 and session.server_info.clock_hz == 3312787
    assert list(session.streams) == ["RaceQuad"]
    assert session.streams["RaceQuad"].marker_names == ("Marker1", "Marker2", "Marker3", "Marker4", "Marker5")
    assert [f.index for f in out] == list(range(162734, 162734 + 518))
    assert [f.recv_s for f in out[:6]] == [0.0, 1.0, 2.0, 3.0, 4.0, 5.0]  # held frames keep their times
    first = nd.decode(capture_frames(capture)[0], V3)
    np.testing.assert_array_equal(out[0].positions, first.labeled_markers.positions[:5])
    assert out[0].t_s == first.timestamp_s and out[0].data.stamp_transmit == first.stamp_transmit
    assert out[0].software_latency_s * 1000 == pytest.approx(0.8796, abs=1e-4)  # SampleClient: 0.88 ms
    assert session.counters["dropped"] == session.counters["malformed"] == 0


def test_session_occluded_marker_is_nan_with_fallback_names():
    raw = _packet("mocapframe_packet_occluded_v3.bin")
    session = NatNetSession(names_wait_s=0.0)
    (frame,) = session.feed(raw, 1.0)
    assert frame.performer == "model7"
    assert session.streams["model7"].marker_names == tuple(f"model7_{i}" for i in range(1, 6))
    lm = nd.decode(raw, V3).labeled_markers
    assert np.isnan(frame.positions[0]).all()  # marker 1: not in the frame at all
    assert np.isnan(frame.positions[1]).all()  # marker 2: flagged occluded
    np.testing.assert_array_equal(frame.positions[2:], lm.positions[1:])


def test_session_occluded_marker_is_nan_with_definitions():
    raw = _packet("mocapframe_packet_occluded_v3.bin")
    names = ("Trunk", "Branch", "Leaf", "Root", "Top")
    defs = nm.ModelDefinitions((nm.MarkerSetDescription("FakeTree", names), nm.MarkerSetDescription("all", names),
                                nm.RigidBodyDescription("FakeTree", 7, -1, (0.0, 0.0, 0.0))))
    session = NatNetSession(names_wait_s=5.0)
    assert session.feed(ne.encode_model_definitions(defs, V3), 0.0) == []
    (frame,) = session.feed(raw, 1.0)
    assert frame.performer == "FakeTree" and session.streams["FakeTree"].marker_names == names
    assert np.isnan(frame.positions[:2]).all() and not np.isnan(frame.positions[2:]).any()


def test_session_counts_gaps_duplicates_rewinds_and_garbage(capture):
    raws = capture_frames(capture)[:40]
    session = NatNetSession(names_wait_s=0.0)
    order = raws[:10] + raws[15:20] + [raws[19]] + raws[30:40] + raws[:5] + [b"\x07\x00\x10\x00" + b"\xff" * 16]
    n = sum(len(session.feed(r, 0.0)) for r in order)
    assert session.counters["dropped"] == 5 + 10  # 162744..162748 and 162754..162763
    assert session.counters["duplicates"] == 1
    assert session.counters["rewinds"] == 1
    assert session.counters["malformed"] == 1
    assert n == 10 + 5 + 10 + 5


def test_session_waits_for_names_then_falls_back_then_renames(capture):
    raws = capture_frames(capture)
    _, defs = defs_and_info(capture)
    session = NatNetSession(names_wait_s=0.5, max_held=3)
    assert session.feed(raws[0], 0.0) == [] and session.feed(raws[1], 0.2) == []
    assert session.feed(raws[2], 0.3) == [] and session.feed(raws[3], 0.4) == []  # 4 held, max 3: one dropped
    assert session.counters["overflow"] == 1
    assert session.expire(0.45) == []
    out = session.expire(0.5)  # the wait ran out: fallback names
    assert [f.index for f in out] == [162735, 162736, 162737] and {f.performer for f in out} == {"model2"}
    assert session.feed(defs, 0.6) == []
    (f,) = session.feed(raws[4], 0.7)
    assert f.performer == "RaceQuad" and set(session.streams) == {"model2", "RaceQuad"}


@pytest.mark.parametrize("release", ["names wait runs out", "definitions arrive"])
def test_session_a_bad_held_frame_costs_only_itself(release):
    """A held frame found malformed when released (an infinite position) is counted; the frames held with it
    still come out, and neither expire() raises nor is the definitions packet that released them counted."""
    raw = _packet("mocapframe_packet_v3.bin")
    frame = nd.decode(raw, V3)
    lm = np.asarray(frame.labeled_markers.records).copy()
    lm["pos"][0] = np.inf
    bad = ne.encode_frame(nm.FrameOfData(**{**frame.__dict__, "labeled_markers": nm.Markers(lm),
                                            "frame_number": frame.frame_number + 1}), V3)
    after = ne.encode_frame(nm.FrameOfData(**{**frame.__dict__, "frame_number": frame.frame_number + 2}), V3)
    session = NatNetSession(names_wait_s=1.0)
    assert session.feed(raw, 0.0) == [] and session.feed(bad, 0.1) == [] and session.feed(after, 0.2) == []
    if release == "names wait runs out":
        out = session.expire(5.0)
    else:
        out = session.feed(_packet("modeldef_packet_v3.bin"), 0.3)
        assert session.definitions is not None
    assert [f.index for f in out] == [frame.frame_number, frame.frame_number + 2]
    assert session.counters["malformed"] == 1 and "infinite" in session.last_error
    assert session.counters["frames_of_data"] == 3


# ------------------------------------------------------------------------- the driver against a loopback peer


@pytest.fixture()
def peer(capture):
    p = MotivePeer(capture)
    yield p
    p.stop()


def _unicast(peer, **opts) -> str:
    query = "&".join(f"{k}={v}" for k, v in {"mode": "unicast", "data_port": 0, **opts}.items())
    return f"natnet://127.0.0.1:{peer.port}?{query}"


@pytest.mark.parametrize("via", ["command", "data"])
def test_capture_replayed_over_loopback_yields_every_frame_in_order(peer, capture, via):
    """All 518 frames of data of the capture, sent as Motive sent them (at 4x speed), none lost or malformed."""
    with open_driver(_unicast(peer)) as drv:
        client = peer.wait_client()
        to = client if via == "command" else drv.data_address
        t_send = time.monotonic()
        sender = peer.send_in_background(peer.stream, rate_hz=4 * 120.0, to=to)
        frames = read_frames(drv, 518, timeout_s=10.0)
        sender.join()
        assert [f.index for f in frames] == list(range(162734, 162734 + 518))
        assert {f.performer for f in frames} == {"RaceQuad"}
        info = drv.streams["RaceQuad"]
        assert info.marker_names == ("Marker1", "Marker2", "Marker3", "Marker4", "Marker5")
        assert info.rate_hz == 120.0  # Motive's reply to "FrameRate" in the capture
        assert info.up_axis == "y"
        assert drv.counters["frames"] == 518
        assert drv.counters["dropped"] == drv.counters["malformed"] == drv.counters["overflow"] == 0
        assert drv.session.version == V3
        # every frame carries the sender's numbers and stamps, and the receive time of this machine
        truth = [nd.decode(p, V3) for p in capture_frames(capture)]
        for f, t in zip(frames, truth):
            np.testing.assert_array_equal(f.positions, t.labeled_markers.positions[:5])
            assert f.t_s == t.timestamp_s and f.data.stamp_mid_exposure == t.stamp_mid_exposure
        recv = np.array([f.recv_s for f in frames])
        assert np.all(np.diff(recv) >= 0) and recv[0] >= t_send
        assert nm.MessageId.CONNECT in peer.received and nm.MessageId.REQUEST_MODELDEF in peer.received


def test_fault_peer_restarts_and_frames_resume(peer, capture):
    """Motive goes away and comes back on the same port, forgetting its clients: the driver says hello again."""
    raws = capture_frames(capture)
    with open_driver(_unicast(peer, watchdog_ms=150)) as drv:
        peer.send(raws[:60], rate_hz=1000.0)
        first = read_frames(drv, 60, timeout_s=5.0)
        assert [f.index for f in first] == list(range(162734, 162794))
        peer.stop()
        time.sleep(0.4)  # silent: the watchdog fires, the driver reconnects (to nobody) with backoff
        assert drv.read(0.05) is None and drv.silent
        assert drv.counters["watchdog"] == 1 and drv.counters["reconnects"] >= 1
        peer.start()  # a restarted Motive streams its numbering again from the start of its take
        client = peer.wait_client(timeout_s=5.0)  # only a new hello makes it stream to us
        peer.send(raws[:100], rate_hz=1000.0, to=client)
        again = read_frames(drv, 100, timeout_s=5.0)
        assert [f.index for f in again] == list(range(162734, 162834))
        assert not drv.silent
        assert drv.counters["rewinds"] == 1 and drv.counters["dropped"] == 0
        assert drv.counters["watchdog"] == 1  # one silence, one count


def test_fault_garbage_burst_is_counted_and_skipped(peer, capture):
    rng = np.random.default_rng(5)
    raws = capture_frames(capture)[:100]
    garbage = [rng.integers(0, 256, rng.integers(0, 400), dtype=np.uint8).tobytes() for _ in range(300)]
    garbage += [b"\x07\x00" + len(g).to_bytes(2, "little") + g for g in garbage[:100]]  # plausible headers too
    with open_driver(_unicast(peer)) as drv:
        peer.send(raws[:50] + garbage + raws[50:], rate_hz=5000.0)
        frames = read_frames(drv, 100, timeout_s=5.0)
        assert [f.index for f in frames] == list(range(162734, 162834))
        assert drv.counters["malformed"] == len(garbage)
        assert drv.counters["dropped"] == 0 and drv.last_error


def test_fault_truncated_packets_are_counted_and_skipped(peer, capture):
    raws = capture_frames(capture)[:60]
    cut = {k: raws[k][: 4 + (k * 37) % (len(raws[k]) - 4)] for k in range(10, 60, 5)}  # 10 frames cut short
    fixed_header = {k: bytearray(raws[k][: len(raws[k]) - 12]) for k in range(12, 60, 10)}  # 5 with sizes fixed
    for p in fixed_header.values():
        p[2:4] = (len(p) - 4).to_bytes(2, "little")
    packets = [cut.get(k, fixed_header.get(k, raws[k])) for k in range(60)]
    with open_driver(_unicast(peer)) as drv:
        peer.send([bytes(p) for p in packets], rate_hz=3000.0)
        frames = read_frames(drv, 60 - len(cut) - len(fixed_header), timeout_s=5.0)
        want = [162734 + k for k in range(60) if k not in cut and k not in fixed_header]
        assert [f.index for f in frames] == want
        assert drv.counters["malformed"] == len(cut) + len(fixed_header)
        # what the malformed packets held is counted as dropped frames: the sender's numbering shows the gap
        assert drv.counters["dropped"] == len(cut) + len(fixed_header)


def test_fault_frame_number_gap_is_counted_as_dropped(peer, capture):
    raws = capture_frames(capture)
    sent = raws[:20] + raws[27:40] + raws[41:50]  # 7 then 1 frames never sent
    with open_driver(_unicast(peer)) as drv:
        peer.send(sent, rate_hz=2000.0)
        frames = read_frames(drv, len(sent), timeout_s=5.0)
        assert len(frames) == 42 and frames[20].index - frames[19].index == 8
        assert drv.counters["dropped"] == 8 and drv.counters["malformed"] == 0


def test_fault_silent_peer_watchdog_fires_read_returns_none_no_hang(peer):
    with open_driver(_unicast(peer, watchdog_ms=100)) as drv:
        peer.wait_client()
        t0 = time.monotonic()
        assert drv.read(0.3) is None
        assert 0.28 <= time.monotonic() - t0 < 1.5  # on time (generous bound: the machine is shared)
        deadline = time.monotonic() + 2.0
        while drv.counters["watchdog"] < 1 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert drv.counters["watchdog"] == 1 and drv.silent
        assert drv.counters["reconnects"] >= 1  # it keeps asking, with backoff
        t0 = time.monotonic()
    assert time.monotonic() - t0 < 1.0  # close() joined the reader thread promptly


def test_slow_consumer_overflow_drops_oldest_and_counts(peer, capture):
    raws = capture_frames(capture)[:100]
    with open_driver(_unicast(peer, queue=8)) as drv:
        peer.send(raws, rate_hz=5000.0)
        deadline = time.monotonic() + 5.0
        while drv.counters["frames"] < 100 and time.monotonic() < deadline:
            time.sleep(0.01)  # nobody reads
        frames = read_frames(drv, 8, timeout_s=1.0)
        assert [f.index for f in frames] == list(range(162734 + 92, 162834))  # the newest 8
        assert drv.counters["overflow"] == 92 and drv.counters["frames"] == 100
        assert drv.read(0.05) is None
        # a session counter changing afterwards (a frame-number gap) leaves the queue's overflow count alone
        peer.send(capture_frames(capture)[101:102], rate_hz=5000.0)
        assert read_frames(drv, 1, timeout_s=2.0)[0].index == 162835
        assert drv.counters["dropped"] == 1 and drv.counters["overflow"] == 92


def test_unicast_keep_alives_and_definitions_requested(peer):
    with open_driver(_unicast(peer, keepalive_s=0.05)) as drv:
        peer.wait_client()
        time.sleep(0.3)
        assert peer.received.count(nm.MessageId.KEEP_ALIVE) >= 3
        assert peer.received[0] == nm.MessageId.CONNECT
        assert nm.MessageId.REQUEST_MODELDEF in peer.received
        assert drv.session.definitions is not None and drv.session.rate_hz == 120.0


# ------------------------------------------------------------------- multicast through a real group (loopback)
# Everything stays on this host: the group is joined on the loopback interface (127.0.0.1) and the sender sends
# through it (IP_MULTICAST_IF 127.0.0.1) with TTL 0 and loopback on. Linux routes such datagrams over `lo` even
# though `lo` has no MULTICAST flag; where a kernel does not, the tests skip (probed at run time).


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("", 0))
        return s.getsockname()[1]


def _test_group() -> str:
    """A group of 239.255.0.0/16 (organisation-local) unlikely to be joined by anything else on this host."""
    rng = np.random.default_rng()
    return f"239.255.{int(rng.integers(100, 200))}.{int(rng.integers(1, 255))}"


def _loopback_sender() -> socket.socket:
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sender.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 0)  # never beyond this host
    sender.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
    sender.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton("127.0.0.1"))
    return sender


def _need_loopback_multicast() -> None:
    """Skip unless a datagram sent to a group through 127.0.0.1 reaches a socket that joined it on 127.0.0.1."""
    group, port = _test_group(), _free_udp_port()
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rx, _loopback_sender() as tx:
            rx.bind(("", port))
            rx.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP,
                          socket.inet_aton(group) + socket.inet_aton("127.0.0.1"))
            rx.settimeout(1.0)
            tx.sendto(b"probe", (group, port))
            if rx.recv(16) == b"probe":
                return
    except OSError as exc:
        pytest.skip(f"multicast on the loopback interface does not work here ({group}:{port}): {exc}")
    pytest.skip(f"multicast on the loopback interface does not work here: nothing came back from {group}:{port}")


def _igmp_groups(device: str) -> dict[str, int]:
    """The groups joined on `device` with their users, from /proc/net/igmp (dotted quad -> users)."""
    path = Path("/proc/net/igmp")
    if not path.exists():
        pytest.skip("/proc/net/igmp not available: cannot observe group membership")
    out: dict[str, int] = {}
    current = None
    for line in path.read_text().splitlines()[1:]:
        if not line.startswith("\t"):
            current = line.split()[1]
        elif current == device:
            hex_group, users = line.split()[:2]
            out[socket.inet_ntoa(bytes.fromhex(hex_group)[::-1])] = int(users)
    return out


def _lo_name() -> str:
    """The loopback interface's name (IFF_LOOPBACK in its flags)."""
    for path in sorted(Path("/sys/class/net").glob("*/flags")):
        if int(path.read_text(), 16) & 0x8:
            return path.parent.name
    return "lo"


def test_multicast_group_on_loopback_delivers_every_frame(capture):
    """Motive in multicast mode: names over the command channel, all 518 frames sent to the group itself."""
    _need_loopback_multicast()
    group, data_port = _test_group(), _free_udp_port()
    peer = MotivePeer(capture)
    try:
        url = (f"natnet://127.0.0.1:{peer.port}?mode=multicast&multicast={group}&data_port={data_port}"
               f"&interface=127.0.0.1&rejoin_s=0&queue=1024")
        with open_driver(url) as drv, _loopback_sender() as sender:
            assert drv.mode == "multicast" and drv.data_address[1] == data_port
            lo = _lo_name()
            assert _igmp_groups(lo).get(group) == 1  # the driver joined the group, on the loopback interface
            assert group not in {g for dev in _other_devices(lo) for g in _igmp_groups(dev)}
            peer.wait_client()
            assert read_frames(drv, 1, timeout_s=0.2) == []  # nothing yet: no frame came to the data port
            t0 = time.monotonic()
            for k, raw in enumerate(peer.stream):
                while time.monotonic() < t0 + k / 2000.0:
                    time.sleep(0.0005)
                sender.sendto(raw, (group, data_port))
            frames = read_frames(drv, 518, timeout_s=5.0)
            assert [f.index for f in frames] == list(range(162734, 162734 + 518))
            assert {f.performer for f in frames} == {"RaceQuad"}  # names from the definitions, asked for by unicast
            truth = [nd.decode(p, V3) for p in capture_frames(capture)]
            for f, t in zip(frames, truth):
                np.testing.assert_array_equal(f.positions, t.labeled_markers.positions[:5])
                assert f.t_s == t.timestamp_s
            assert drv.counters["frames"] == 518
            assert drv.counters["dropped"] == drv.counters["malformed"] == drv.counters["overflow"] == 0
        assert group not in _igmp_groups(lo)  # closing left the group
    finally:
        peer.stop()


def _other_devices(lo: str) -> list[str]:
    return [name for _, name in socket.if_nameindex() if name != lo]


def test_multicast_group_url_rejoins_after_the_membership_is_lost(capture):
    """A membership lost under the driver (here: dropped from outside) comes back at the next periodic re-join.

    While it is lost the group's datagrams do not arrive (they are counted as dropped once frames resume); the
    re-join is seen in /proc/net/igmp and in the frames arriving again, without any reconnect (watchdog off).
    """
    _need_loopback_multicast()
    group, data_port = _test_group(), _free_udp_port()
    raws = capture_frames(capture)[:40]
    lo = _lo_name()
    url = f"natnet://{group}:{data_port}?interface=127.0.0.1&rejoin_s=1.0&names_ms=0&watchdog_ms=600000"
    with open_driver(url) as drv, _loopback_sender() as sender:
        assert drv.mode == "multicast" and drv.server is None  # a group URL: no command channel

        def send(packets) -> None:
            for raw in packets:
                sender.sendto(raw, (group, data_port))
                time.sleep(0.0005)

        send(raws[:10])
        assert [f.index for f in read_frames(drv, 10, timeout_s=3.0)] == list(range(162734, 162744))
        for _attempt in range(3):  # the window between a re-join and the next must hold the whole check
            seen = drv.counters["rejoins"]
            assert wait_until(lambda seen=seen: drv.counters["rejoins"] > seen, timeout_s=3.0)
            rejoins = drv.counters["rejoins"]
            drv._data.setsockopt(socket.IPPROTO_IP, socket.IP_DROP_MEMBERSHIP,
                                 socket.inet_aton(group) + socket.inet_aton("127.0.0.1"))
            gone = group not in _igmp_groups(lo)
            send(raws[10:20])
            lost = read_frames(drv, 1, timeout_s=0.2)
            if drv.counters["rejoins"] == rejoins:
                break
        else:
            pytest.fail("the re-join always came before the check could end (machine too slow?)")
        assert gone and lost == []  # membership gone: the group's datagrams do not reach the socket
        assert wait_until(lambda: drv.counters["rejoins"] > rejoins, timeout_s=3.0)
        assert _igmp_groups(lo).get(group) == 1  # joined again, on the loopback interface
        send(raws[20:40])
        back = read_frames(drv, 20, timeout_s=3.0)
        assert [f.index for f in back] == list(range(162754, 162774))
        assert drv.counters["dropped"] == 10  # the frames sent while out of the group: counted, not hidden
        assert drv.counters["reconnects"] == 0 and drv.counters["watchdog"] == 0  # the re-join did it
        assert {f.performer for f in back} == {"model2"}  # no server to ask for names: the fallback


# ------------------------------------------------------------ several performers: skeletons, a rigid body, a set

_CAST = {  # performer -> (kind, model id, marker names); "Loose" names no asset: fed by the marker set section
    "Alice": ("skeleton", 1, ("Alice_Hip", "Alice_Chest", "Alice_RShoulder", "Alice_RElbow", "Alice_RWrist")),
    "Bob": ("skeleton", 2, ("Bob_Hip", "Bob_Chest", "Bob_LShoulder", "Bob_LElbow", "Bob_LWrist", "Bob_Head")),
    "Wand": ("rigid", 5, ("Wand_tip", "Wand_mid", "Wand_base")),
    "Loose": ("set", None, ("Loose_1", "Loose_2")),
}


def _cast_definitions() -> nm.ModelDefinitions:
    sets = [nm.MarkerSetDescription(name, names) for name, (_, _, names) in _CAST.items()]
    every = tuple(n for _, _, names in _CAST.values() for n in names)
    out: list = [*sets, nm.MarkerSetDescription("all", every)]
    for name, (kind, ident, names) in _CAST.items():
        if kind == "rigid":
            out.append(nm.RigidBodyDescription(name, ident, -1, (0.0, 0.0, 0.0),
                                               np.arange(9, dtype=np.float32).reshape(3, 3) / 100,
                                               (0, 0, 0), tuple(f"M{k}" for k in range(1, 4))))
        elif kind == "skeleton":
            bones = tuple(nm.RigidBodyDescription(f"{name}_bone{b}", (ident << 16) | b, b - 1, (0.0, 0.1 * b, 0.0))
                          for b in range(1, 4))
            out.append(nm.SkeletonDescription(name, ident, bones))
    return nm.ModelDefinitions(tuple(out))


def _cast_frames(n: int, bones: bool, seed: int = 11) -> tuple[list[nm.FrameOfData], list[dict]]:
    """Frames of the cast and, per frame, each performer's expected positions (NaN where occluded or absent)."""
    rng = np.random.default_rng(seed)
    frames, truth = [], []
    for k in range(n):
        want = {}
        records = []
        for name, (kind, ident, names) in _CAST.items():
            pos = rng.uniform(-2.0, 2.0, (len(names), 3)).astype(np.float32)
            if kind == "set":
                want[name] = pos
                continue
            exp = pos.copy()
            for m in range(1, len(names) + 1):
                if name == "Bob" and m == 6 and 20 <= k < 30:
                    exp[m - 1] = np.nan  # Bob's head not in these frames at all
                    continue
                occluded = name == "Alice" and m == 3 and k % 2 == 1
                if occluded:
                    exp[m - 1] = np.nan  # flagged occluded: NaN whatever position is sent
                records.append(((ident << 16) | m, pos[m - 1], 0.014, nm.HAS_MODEL | (nm.OCCLUDED if occluded else 0)))
            want[name] = exp
        records.append((0, np.array([9.0, 9.0, 9.0], np.float32), 0.01, nm.UNLABELED))  # unlabeled: nobody's
        # Motive's order is its own (here: a fixed shuffle of the ids), routing must not depend on it
        order = sorted(range(len(records)), key=lambda j: (records[j][0] * 2654435761) % 2**32)
        lm = np.zeros(len(records), nm.MARKER_DTYPE)
        for row, j in enumerate(order):
            ident, pos, size, params = records[j]
            lm[row] = (ident, pos, size, params, 0.0002)
        sets = [nm.MarkerSet(name, (want[name] if name == "Loose" else rng.uniform(-1, 1, (len(names), 3))
                                    ).astype(np.float32)) for name, (_, _, names) in _CAST.items()]
        sets.append(nm.MarkerSet("all", np.concatenate([m.positions for m in sets])))
        rb = np.zeros(1, nm.RIGID_BODY_DTYPE)
        rb[0] = (5, (0.1, 0.2, 0.3), (0.0, 0.0, 0.0, 1.0), 0.0003, 1)
        skeletons = ()
        if bones:
            skeletons = tuple(
                nm.Skeleton(ident, nm.RigidBodies(np.array([((ident << 16) | b, (0.0, 0.1 * b, 0.0), (0, 0, 0, 1),
                                                             0.0, 1) for b in range(1, 4)], nm.RIGID_BODY_DTYPE)))
                for _, (kind, ident, _) in _CAST.items() if kind == "skeleton")
        frames.append(nm.FrameOfData(
            5000 + k, tuple(sets), np.zeros((0, 3), np.float32), nm.RigidBodies(rb), skeletons, (), nm.Markers(lm),
            (), (), 0, 0, 100.0 + k / 120.0, 10_000 + 1000 * k, 10_500 + 1000 * k, 10_700 + 1000 * k,
        ))
        truth.append(want)
    return frames, truth


@pytest.mark.parametrize("version, via, bones", [("3.0", "command", True), ("4.1", "data", True),
                                                 ("4.1", "data", False)])
def test_skeletons_rigid_body_and_marker_set_are_separate_performers_over_udp(peer, version, via, bones):
    """Two skeletons, a rigid body and a marker set without asset: four performers, each with the marker names
    of its marker set description, every frame's markers routed to its own performer, over the driver's sockets."""
    v = nm.Version.parse(version)
    peer.server_info = ne.encode_server_info(nm.ServerInfo("Motive", nm.Version(3, 1), v, 1_000_000, 1511, False,
                                                           "0.0.0.0"))
    peer.definitions = ne.encode_model_definitions(_cast_definitions(), v)
    frames, truth = _cast_frames(60, bones)
    with open_driver(_unicast(peer)) as drv:
        client = peer.wait_client()
        assert wait_until(lambda: drv.session.definitions is not None)
        peer.send([ne.encode_frame(f, v) for f in frames], rate_hz=2000.0,
                  to=client if via == "command" else drv.data_address)
        got = read_frames(drv, 4 * 60, timeout_s=5.0)
        assert drv.session.version == v
        assert set(drv.streams) == set(_CAST)
        for name, (_, _, names) in _CAST.items():
            info = drv.streams[name]
            assert info.performer == name and info.marker_names == names and info.rate_hz == 120.0
        by = {(f.performer, f.index): f for f in got}
        assert len(by) == len(got) == 4 * 60
        for k, want in enumerate(truth):
            for name, exp in want.items():
                f = by[(name, 5000 + k)]
                assert f.positions.shape == (len(_CAST[name][2]), 3)
                np.testing.assert_array_equal(f.positions, exp, err_msg=f"{name} frame {k}")
                assert f.t_s == 100.0 + k / 120.0 and f.data.stamp_transmit == 10_700 + 1000 * k
        assert np.isnan(by[("Alice", 5001)].positions[2]).all() and not np.isnan(by[("Alice", 5000)].positions).any()
        assert np.isnan(by[("Bob", 5020)].positions[5]).all() and not np.isnan(by[("Bob", 5030)].positions).any()
        assert drv.counters["malformed"] == drv.counters["dropped"] == drv.counters["unnamed"] == 0


def test_options_and_url_errors(peer):
    with pytest.raises(ConfigError, match="unknown option 'bogus'"):
        open_driver(f"natnet://127.0.0.1:{peer.port}?bogus=1")
    with pytest.raises(ConfigError, match="mode="):
        open_driver(f"natnet://127.0.0.1:{peer.port}?mode=broadcast")
    with pytest.raises(ConfigError, match="version="):
        open_driver(f"natnet://127.0.0.1:{peer.port}?version=2.9")
    with pytest.raises(ConfigError, match="multicast="):
        open_driver(f"natnet://127.0.0.1:{peer.port}?multicast=10.0.0.1")
    with pytest.raises(ConfigError, match="give the Motive host"):
        open_driver("natnet://")
    with pytest.raises(ConfigError, match="command port"):
        open_driver("natnet://127.0.0.1:99999")
    with pytest.raises(DriverError, match="cannot open"):
        open_driver(f"natnet://127.0.0.1:{peer.port}?mode=unicast&interface=192.0.2.1")  # not ours: bind fails


def test_close_twice_and_read_after_close(peer):
    drv = open_driver(_unicast(peer, version="3.0"))
    assert drv.session.version == V3
    drv.close()
    drv.close()
    with pytest.raises(EndOfStream):
        drv.read(0.01)
    assert list(drv) == []


def test_record_writes_a_live_stream_to_c3d(peer, capture, tmp_path):
    """`livelaban record natnet://...`: nothing at first, then frames; the C3D holds them in order."""
    from livelaban.drivers.formats.c3d import read_c3d

    from livelaban.cli import main

    raws = capture_frames(capture)
    out = tmp_path / "live.c3d"

    def later():
        peer.wait_client()
        time.sleep(0.3)  # the driver yields nothing for a while
        peer.send(raws[:150], rate_hz=600.0)

    thread = threading.Thread(target=later, daemon=True)
    thread.start()
    assert main(["record", _unicast(peer), str(out), "--frames", "120"]) == 0
    thread.join()
    rec = read_c3d(out)
    assert rec.n_frames == 120 and rec.first_frame == 162734
    assert rec.rate_hz == 120.0
    assert [n.split(":")[-1] for n in rec.marker_names] == ["Marker1", "Marker2", "Marker3", "Marker4", "Marker5"]
    truth = nd.decode(raws[10], V3).labeled_markers.positions[:5]
    np.testing.assert_allclose(rec.positions[10], truth, atol=1e-4)


def test_session_asks_again_for_unknown_models_and_changed_models(capture):
    info, defs = defs_and_info(capture)
    raws = capture_frames(capture)
    session = NatNetSession(names_wait_s=1.0)
    session.feed(defs, 0.0)  # before the server info: the definitions' layout is recognised (3.0)
    assert session.definitions is not None and not session.need_definitions
    session.feed(info, 0.0)
    assert len(session.feed(raws[0], 0.0)) == 1 and not session.need_definitions
    frame = nd.decode(raws[1], V3)
    lm = np.asarray(frame.labeled_markers.records).copy()
    lm["id"][0] = (9 << 16) | 1  # a model the definitions do not name
    changed = nm.FrameOfData(**{**frame.__dict__, "labeled_markers": nm.Markers(lm)})
    (f,) = session.feed(ne.encode_frame(changed, V3), 0.1)
    assert np.isnan(f.positions[0]).all() and session.need_definitions
    session.need_definitions = False
    flagged = nm.FrameOfData(**{**nd.decode(raws[2], V3).__dict__, "params": nm.MODELS_CHANGED})
    session.feed(ne.encode_frame(flagged, V3), 0.2)
    assert session.need_definitions


def test_unicast_disconnect_on_close(peer):
    drv = open_driver(_unicast(peer))
    peer.wait_client()
    drv.close()
    time.sleep(0.1)
    assert peer.received[-1] == nm.MessageId.DISCONNECT


# ------------------------------------------------------- NatNet 4.1 bytes built by hand, after the SDK's client
# Layout as NaturalPoint's Python client of the NatNet SDK reads it: NatNetClient.py in OptiTrack/optitrack-blender
# (commit 1de25016): `__unpack_mocap_data` reads, in order, the frame number, then for marker sets, legacy markers,
# rigid bodies, skeletons, assets ("Motive 3.1/NatNet 4.1 and greater"), labeled markers, force plates and devices
# a count followed by `__unpack_data_size` (an int32 byte count "if major == 4 and minor > 0 or major > 4"), then
# `__unpack_frame_suffix_data` (timecode, subframe, double timestamp, three int64 stamps, two int32 precision
# stamp parts, int16 params). Records: rigid body (`__unpack_rigid_body`, 3.0+) id, 3 f32, 4 f32, f32 error,
# int16 params; asset (`__unpack_asset`) id, rigid body count, rigid bodies (`__unpack_asset_rigid_body_data`, same
# fields), marker count, markers (`__unpack_asset_marker_data`: id, 3 f32, f32 size, int16 params, f32 residual);
# labeled marker id (model << 16 | marker), 3 f32, f32 size, int16 params, f32 residual. Model definitions
# (`__unpack_data_descriptions`): count, then per description int32 type and (4.1+) int32 byte size; marker set
# (name, count, names), rigid body (name, id, parent, 3 f32 offset, count, count x 3 f32 offsets, count x int32
# active labels, from 4.0 count x name), skeleton (name, id, bone count, bones as rigid bodies), asset (name, type,
# id, rigid body count, rigid bodies, marker count, markers: name, id, 3 f32, f32 size, int16 params), camera
# (name, 3 f32, 4 f32). None of this uses the project's encoder; the SDK client ignores the byte sizes, this
# decoder steps by them over what it does not know.


def _le(fmt: str, *values) -> bytes:
    return struct.pack("<" + fmt, *values)


def _sized(count: int, body: bytes) -> bytes:
    return _le("iI", count, len(body)) + body


def _sdk41_frame() -> bytes:
    rb = _le("i3f4ffh", 5, 0.5, 1.25, -0.75, 0.0, 0.0, 0.6, 0.8, 0.0004, 1)
    bones = _le("i3f4ffh", (1 << 16) | 1, 0.0, 1.0, 0.0, 0, 0, 0, 1, 0.001, 1)
    bones += _le("i3f4ffh", (1 << 16) | 2, 0.0, 1.5, 0.0, 0, 0, 0, 1, 0.002, 1)
    asset = _le("ii", 9, 1) + _le("i3f4ffh", 9 << 16, 2.0, 0.5, 2.0, 0, 0, 0, 1, 0.003, 1)
    asset += _le("i", 2) + _le("i3ffhf", (9 << 16) | 1, 2.1, 0.5, 2.0, 0.01, 0x08, 0.0001)
    asset += _le("i3ffhf", (9 << 16) | 2, 2.2, 0.5, 2.0, 0.01, 0x08, 0.0002)
    future = b"\xee" * 7  # what a newer server appends to the section: only its byte size tells where it ends
    labeled = b"".join(_le("I3ffhf", ident, *pos, 0.014, params, 0.0001 * k) for k, (ident, pos, params) in enumerate([
        ((5 << 16) | 1, (0.51, 1.26, -0.74), 0x08),
        ((5 << 16) | 2, (0.52, 1.27, -0.73), 0x08 | 0x01),  # occluded
        ((9 << 16) | 2, (2.2, 0.5, 2.0), 0x08),
        ((5 << 16) | 3, (0.53, 1.28, -0.72), 0x08),
        ((9 << 16) | 1, (2.1, 0.5, 2.0), 0x08),
        (0, (7.0, 7.0, 7.0), 0x10),  # unlabeled
    ]))
    payload = _le("i", 777)
    payload += _sized(2, b"Wand\0" + _le("i9f", 3, *range(9)) + b"all\0" + _le("i9f", 3, *range(9)))
    payload += _sized(1, _le("3f", 4.0, 5.0, 6.0))
    payload += _sized(1, rb)
    payload += _sized(1, _le("ii", 1, 2) + bones)
    payload += _sized(1, asset + future)
    payload += _sized(6, labeled)
    payload += _sized(1, _le("ii", 3, 2) + _le("i2f", 2, 1.5, 2.5) + _le("i2f", 2, -1.0, -2.0))
    payload += _sized(1, _le("ii", 4, 1) + _le("if", 1, 3.25) + future)
    payload += _le("IIdqqqiih", 0x01020304, 1, 12.5, 1_000_000, 1_000_400, 1_000_900, 1_700_000_000, 123456, 0x01)
    payload += _le("i", 0)  # Motive's end tag (the SDK client does not read it)
    return _le("HH", 7, len(payload)) + payload


def _sdk41_definitions() -> bytes:
    def desc(kind: int, body: bytes) -> bytes:
        return _le("iI", kind, len(body)) + body

    wand = b"Wand\0" + _le("ii3f", 5, -1, 0.0, 0.0, 0.0) + _le("i", 3) + _le("9f", *(0.01 * v for v in range(9)))
    wand += _le("3i", 0, 0, 0) + b"Tip\0Mid\0Base\0"
    bone = b"Alice_Hip\0" + _le("ii3f", (1 << 16) | 1, -1, 0.0, 1.0, 0.0) + _le("i", 0)
    glove = b"Glove\0" + _le("iii", 1, 9, 0) + _le("i", 2)
    glove += b"Thumb\0" + _le("i3ffh", 1, 0.1, 0.0, 0.0, 0.01, 0) + b"Index\0" + _le("i3ffh", 2, 0.2, 0.0, 0.0, 0.01, 0)
    descriptions = [
        desc(0, b"Wand\0" + _le("i", 3) + b"Wand_1\0Wand_2\0Wand_3\0"),
        desc(1, wand),
        desc(2, b"Alice\0" + _le("ii", 1, 1) + bone),
        desc(12, b"\x01\x02unknown\0"),  # a type this decoder does not know (the SDK client stops here)
        desc(6, glove),
        desc(5, b"Cam 1\0" + _le("3f4f", 1.0, 2.0, 3.0, 0.0, 0.0, 0.0, 1.0)),
    ]
    payload = _le("i", len(descriptions)) + b"".join(descriptions)
    return _le("HH", 5, len(payload)) + payload


def test_4_1_frame_built_by_hand_after_the_sdk_client_decodes_field_by_field():
    v41 = nm.Version(4, 1)
    packet = _sdk41_frame()
    f = nd.decode(packet, v41)
    assert nd.detect_frame_version(packet) == v41
    assert f.frame_number == 777
    assert [m.name for m in f.marker_sets] == ["Wand", "all"]
    np.testing.assert_array_equal(f.marker_sets[0].positions, np.arange(9, dtype=np.float32).reshape(3, 3))
    np.testing.assert_array_equal(f.legacy_markers, [[4.0, 5.0, 6.0]])
    rb = f.rigid_bodies
    assert rb.ids.tolist() == [5] and rb.tracking_valid.tolist() == [True]
    np.testing.assert_allclose(rb.positions[0], (0.5, 1.25, -0.75))
    np.testing.assert_allclose(rb.orientations[0], (0.0, 0.0, 0.6, 0.8), rtol=1e-6)
    assert rb.mean_errors[0] == np.float32(0.0004)
    (sk,) = f.skeletons
    assert sk.id == 1 and sk.bones.ids.tolist() == [(1 << 16) | 1, (1 << 16) | 2]
    np.testing.assert_allclose(sk.bones.positions[:, 1], (1.0, 1.5))
    (asset,) = f.assets  # the 7 bytes appended after it were stepped over by the section's byte size
    assert asset.id == 9 and asset.rigid_bodies.ids.tolist() == [9 << 16]
    assert asset.markers.marker_ids.tolist() == [1, 2] and asset.markers.residuals[1] == np.float32(0.0002)
    lm = f.labeled_markers
    assert lm.model_ids.tolist() == [5, 5, 9, 5, 9, 0] and lm.marker_ids.tolist() == [1, 2, 2, 3, 1, 0]
    assert lm.occluded.tolist() == [False, True, False, False, False, False]
    np.testing.assert_allclose(lm.positions[1], (0.52, 1.27, -0.73), rtol=1e-6)
    assert lm.sizes[0] == np.float32(0.014) and lm.residuals[4] == np.float32(0.0004)
    (plate,) = f.force_plates
    assert plate.id == 3 and [c.tolist() for c in plate.channels] == [[1.5, 2.5], [-1.0, -2.0]]
    (device,) = f.devices  # again 7 bytes to step over after it
    assert device.id == 4 and [c.tolist() for c in device.channels] == [[3.25]]
    assert (f.timecode, f.timecode_subframe, nm.timecode_string(f.timecode, f.timecode_subframe)) == (
        0x01020304, 1, "01:02:03:04.1")
    assert f.timestamp_s == 12.5
    assert (f.stamp_mid_exposure, f.stamp_data_received, f.stamp_transmit) == (1_000_000, 1_000_400, 1_000_900)
    assert (f.precision_s, f.precision_fraction) == (1_700_000_000, 123456)
    assert f.params == 1 and f.is_recording and not f.models_changed
    # the fast path reads the same bytes the same way (a frame with skeletons and assets is not learned: None)
    assert nl.FrameLayout.learn(packet, v41) is None
    # and a byte size that does not match the section is an error, never a misread
    bad = bytearray(packet)
    at = packet.index(_le("iI", 1, len(_le("ii", 4, 1) + _le("if", 1, 3.25)) + 7))  # the devices' count and size
    bad[at + 4 : at + 8] = (len(packet)).to_bytes(4, "little")
    with pytest.raises(nm.MalformedPacket, match="devices says"):
        nd.decode(bytes(bad), v41)


def test_4_1_definitions_built_by_hand_skip_an_unknown_type_by_its_size():
    v41 = nm.Version(4, 1)
    md = nd.decode(_sdk41_definitions(), v41)
    assert [type(d).__name__ for d in md.descriptions] == [
        "MarkerSetDescription", "RigidBodyDescription", "SkeletonDescription", "UnknownDescription",
        "AssetDescription", "CameraDescription"]
    assert md.descriptions[3] == nm.UnknownDescription(12, 10)
    (rb,) = md.rigid_bodies
    assert (rb.name, rb.id, rb.parent_id, rb.marker_names) == ("Wand", 5, -1, ("Tip", "Mid", "Base"))
    np.testing.assert_allclose(rb.marker_offsets[2], (0.06, 0.07, 0.08), rtol=1e-6)
    (sk,) = md.skeletons
    assert (sk.name, sk.id, [b.name for b in sk.bones]) == ("Alice", 1, ["Alice_Hip"])
    (glove,) = md.assets
    assert (glove.name, glove.asset_type, glove.id) == ("Glove", 1, 9)
    assert [(m.name, m.id) for m in glove.markers] == [("Thumb", 1), ("Index", 2)]
    cam = md.descriptions[5]  # after the unknown one: the step by its size landed exactly
    assert cam.name == "Cam 1" and cam.position == (1.0, 2.0, 3.0) and cam.orientation == (0.0, 0.0, 0.0, 1.0)
    guessed = nd.decode_model_definitions(_sdk41_definitions())  # no version given: the layout that fits, 4.1
    assert [type(d) for d in guessed.descriptions] == [type(d) for d in md.descriptions]
    assert guessed.rigid_bodies[0].marker_names == ("Tip", "Mid", "Base")
    assert guessed.rigid_bodies[0].offset_rotation is None  # read as 4.1, not as 4.2


def test_4_1_hand_built_stream_through_the_session():
    """Server info, definitions and frame, all hand-built: the rigid body and the asset become performers."""
    info = _le("HH", 1, 256 + 8 + 15) + b"Motive".ljust(256, b"\0") + bytes([3, 1, 0, 0, 4, 1, 0, 0])
    info += _le("QH", 1_000_000, 1511) + b"\x01" + socket.inet_aton("239.255.42.99")
    session = NatNetSession(names_wait_s=5.0)
    assert session.feed(info, 0.0) == [] and session.version == (4, 1, 0, 0)
    assert session.feed(_sdk41_frame(), 0.5) == []  # waits for the names
    out = session.feed(_sdk41_definitions(), 0.6)
    assert {f.performer: f.index for f in out} == {"Wand": 777, "Glove": 777}
    assert session.streams["Wand"].marker_names == ("Wand_1", "Wand_2", "Wand_3")  # its marker set's names
    assert session.streams["Glove"].marker_names == ("Thumb", "Index")  # the asset's own marker names
    assert set(session.streams) == {"Wand", "Glove"}  # the skeleton has no marker set: no rows, no performer
    by = {f.performer: f for f in out}
    np.testing.assert_allclose(by["Wand"].positions[[0, 2]], [(0.51, 1.26, -0.74), (0.53, 1.28, -0.72)], rtol=1e-6)
    assert np.isnan(by["Wand"].positions[1]).all()  # flagged occluded
    np.testing.assert_allclose(by["Glove"].positions, [(2.1, 0.5, 2.0), (2.2, 0.5, 2.0)], rtol=1e-6)
    assert by["Wand"].t_s == 12.5 and by["Wand"].recv_s == 0.5  # the sender's time beside the receive time
    assert by["Wand"].software_latency_s == pytest.approx(500e-6)
    assert session.counters["malformed"] == 0 and session.counters["unnamed"] == 0


def test_4_0_frames_with_and_without_precision_stamp():
    """The SDK's PacketClient reads the precision stamp from 4.1, its Python sample from 4.0: both 4.0 forms read."""
    raw = _packet("mocapframe_packet_v3.bin")
    frame = nd.decode(raw, V3)
    v40 = nm.Version(4, 0)
    with_stamp = ne.encode_frame(nm.FrameOfData(**{**frame.__dict__, "precision_s": 77, "precision_fraction": 5}), v40)
    back = nd.decode(with_stamp, v40)
    assert (back.precision_s, back.precision_fraction, back.params) == (77, 5, 0)
    without = nd.decode(raw, v40)  # a 4.0 frame laid out as 3.0
    assert without.precision_s == 0 and without.stamp_transmit == frame.stamp_transmit
    assert nd.detect_frame_version(with_stamp) == v40 and nd.detect_frame_version(raw) == V3


def test_4_2_rigid_body_rotation_and_newer_descriptions_degrade_one_by_one():
    md = nd.decode(_packet("modeldef_packet_v3.bin"), V3)
    rb = md.rigid_bodies[0]
    rotated = nm.RigidBodyDescription(rb.name, rb.id, rb.parent_id, rb.offset, rb.marker_offsets, rb.marker_labels,
                                      ("a", "b", "c", "d", "e"), (0.0, 0.6, 0.0, 0.8))
    defs = nm.ModelDefinitions((rotated, *md.marker_sets))
    v42 = nm.Version(4, 2)
    back = nd.decode(ne.encode_model_definitions(defs, v42), v42)
    assert back.rigid_bodies[0].offset_rotation == pytest.approx((0.0, 0.6, 0.0, 0.8))
    assert back.rigid_bodies[0].marker_names == ("a", "b", "c", "d", "e")
    assert nd.decode_model_definitions(ne.encode_model_definitions(defs, v42)).rigid_bodies[0].marker_names[0] == "a"
    # a future 4.3 that inserts 8 bytes into the rigid body record: that record is skipped, the names survive
    packet = bytearray(ne.encode_model_definitions(defs, v42))
    at = packet.index(b"RaceQuad\0") + 9 + 8 + 12 + 16
    grown = packet[:at] + b"\x01" * 8 + packet[at:]
    size_at = packet.index(b"RaceQuad\0") - 4
    grown[size_at:size_at + 4] = (int.from_bytes(packet[size_at:size_at + 4], "little") + 8).to_bytes(4, "little")
    grown[2:4] = (len(grown) - 4).to_bytes(2, "little")
    future = nd.decode(bytes(grown), nm.Version(4, 3))
    assert isinstance(future.descriptions[0], nm.UnknownDescription) and future.descriptions[0].type == 1
    assert [d.name for d in future.marker_sets] == ["RaceQuad", "all"]
    with pytest.raises(nm.MalformedPacket):  # for a version it knows, the same bytes are an error
        nd.decode(bytes(grown), v42)


def test_session_maps_active_markers_by_the_rigid_body_labels():
    """Active markers carry their active id (not model << 16 | marker): the rigid body's labels place them."""
    frame = nd.decode(_packet("mocapframe_packet_occluded_v3.bin"), V3)
    lm = np.asarray(frame.labeled_markers.records).copy()
    lm["id"] = [1002, 1003, 1004, 1005]  # the four markers of model 7, as active ids
    lm["params"] |= nm.ACTIVE
    active = nm.FrameOfData(**{**frame.__dict__, "labeled_markers": nm.Markers(lm)})
    names = ("m1", "m2", "m3", "m4", "m5")
    rb = nm.RigidBodyDescription("FakeTree", 7, -1, (0.0, 0.0, 0.0), np.zeros((5, 3), np.float32),
                                 (1001, 1002, 1003, 1004, 1005))
    session = NatNetSession()
    session.feed(ne.encode_model_definitions(nm.ModelDefinitions((rb, nm.MarkerSetDescription("FakeTree", names))),
                                             V3), 0.0)
    (f,) = session.feed(ne.encode_frame(active, V3), 0.1)
    assert np.isnan(f.positions[:2]).all()  # m1 absent, m2 occluded
    np.testing.assert_array_equal(f.positions[2:], frame.labeled_markers.positions[1:])
    assert session.counters["unnamed"] == 0


def test_doctests():
    import doctest

    from livelaban.drivers import (
        natnet_decode,
        natnet_layout,
        natnet_messages,
        natnet_session,
    )

    for module, n in ((natnet_messages, 3), (natnet_decode, 2), (natnet_layout, 5), (natnet_session, 2)):
        result = doctest.testmod(module)
        assert result.failed == 0 and result.attempted == n


def test_layouts_name_rigid_body_markers_without_a_marker_set():
    from livelaban.drivers.natnet_session import layouts_from

    md = nd.decode(_packet("modeldef_packet_v3.bin"), V3)
    alone = nm.ModelDefinitions((md.rigid_bodies[0], nm.SkeletonDescription("Bones", 3, ())))
    (lay,) = layouts_from(alone).values()
    assert lay.name == "RaceQuad" and lay.asset_id == 2
    assert lay.marker_names == tuple(f"RaceQuad_{k}" for k in range(1, 6))
    dup = nm.ModelDefinitions((nm.MarkerSetDescription("S", ("a", "b", "a")),))
    assert layouts_from(dup)["S"].marker_names == ("a", "b", "a#2")  # StreamInfo needs unique names


def test_pcap_reader_classic_pcap_and_bad_files(tmp_path, capture):
    dpkt = pytest.importorskip("dpkt")
    from livelaban.drivers.pcap import read_udp

    from livelaban.errors import FormatError

    # the capture's first frames written again as a classic pcap (Ethernet, IPv4, UDP) and read back
    path = tmp_path / "frames.pcap"
    with path.open("wb") as fh:
        writer = dpkt.pcap.Writer(fh)
        for k, d in enumerate(capture.to_port(1511)[:5]):
            udp = dpkt.udp.UDP(sport=1511, dport=1511, data=d.payload)
            udp.ulen = len(udp)
            ip = dpkt.ip.IP(src=socket.inet_aton("127.0.0.1"), dst=socket.inet_aton("127.0.0.1"), p=17, data=udp)
            ip.len = len(ip)
            writer.writepkt(bytes(dpkt.ethernet.Ethernet(type=dpkt.ethernet.ETH_TYPE_IP, data=ip)), ts=100.0 + k)
    back = read_udp(path)
    assert [d.payload for d in back.datagrams] == [d.payload for d in capture.to_port(1511)[:5]]
    assert back.n_skipped == 0 and back.datagrams[2].t_s == pytest.approx(102.0)
    assert capture.n_skipped == 0 and len(capture.datagrams) == 550
    with pytest.raises(FormatError):
        read_udp(_need_data() / "connect_packet_v3.bin")
    with pytest.raises(FormatError):
        read_udp(tmp_path / "missing.pcapng")


@pytest.mark.parametrize("allow", [None, "127.0.0.1", "localhost", "127.0.0.0/31"])
def test_allow_takes_datagrams_from_the_named_hosts_only(peer, capture, allow):
    """The capture's frames 0..99 from Motive (127.0.0.1) and 100..199 from another host (127.0.0.2): with allow=
    naming Motive's host the others are counted as foreign and never become frames; by default all are taken."""
    raws = capture_frames(capture)
    opts = {} if allow is None else {"allow": allow}
    with second_host_socket() as other, open_driver(_unicast(peer, **opts)) as drv:
        peer.send(raws[:100], rate_hz=2000.0, to=drv.data_address)
        assert len(read_frames(drv, 100)) == 100
        for raw in raws[100:200]:
            other.sendto(raw, drv.data_address)
            time.sleep(0.0005)
        later = read_frames(drv, 100, timeout_s=1.0 if allow else 5.0)
        if allow is None:
            assert [f.index for f in later] == list(range(162734 + 100, 162734 + 200))
            assert drv.counters["foreign"] == 0
        else:
            assert later == [] and drv.counters["foreign"] == 100 and drv.counters["frames"] == 100
            assert drv.counters["malformed"] == 0
