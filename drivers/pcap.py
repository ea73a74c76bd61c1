"""UDP datagrams out of a packet capture (pcap or pcapng), for tests and for replaying captured traffic.

Parsing is left to `dpkt` (a test extra: ``pip install livelaban[test]`` or ``pip install dpkt``), which reads
both capture formats and the Ethernet, Linux-cooked and raw-IP link layers; this module only walks the capture
and keeps IPv4 UDP payloads with their addresses and capture times. IP fragments are not reassembled
(a datagram split over several fragments is skipped and counted in `UdpCapture.n_skipped`).
"""

from __future__ import annotations

import socket
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from struct import error as struct_error  # dpkt raises it for short headers

from livelaban.drivers.base import optional_import

from livelaban.errors import FormatError


@dataclass(frozen=True)
class Datagram:
    """One captured UDP datagram."""

    t_s: float
    src: tuple[str, int]
    dst: tuple[str, int]
    payload: bytes


@dataclass
class UdpCapture:
    """All UDP datagrams of a capture, in capture order; `n_skipped` counts packets that were not whole UDP."""

    datagrams: list[Datagram]
    n_skipped: int = 0

    def to_port(self, port: int) -> list[Datagram]:
        return [d for d in self.datagrams if d.dst[1] == port]

    def from_port(self, port: int) -> list[Datagram]:
        return [d for d in self.datagrams if d.src[1] == port]


def _reader(fh):
    import dpkt

    head = fh.read(4)
    fh.seek(0)
    try:
        if head == b"\x0a\x0d\x0d\x0a":
            return dpkt.pcapng.Reader(fh)
        return dpkt.pcap.Reader(fh)
    except (ValueError, dpkt.dpkt.Error) as exc:
        raise FormatError(f"not a pcap or pcapng capture: {exc}") from None


def _ip_layer(datalink: int, buf: bytes):
    import dpkt

    if datalink == dpkt.pcap.DLT_EN10MB:
        return dpkt.ethernet.Ethernet(buf).data
    if datalink == dpkt.pcap.DLT_LINUX_SLL:
        return dpkt.sll.SLL(buf).data
    if datalink in (dpkt.pcap.DLT_RAW, 101, 228):  # raw IP (DLT_RAW, LINKTYPE_RAW, LINKTYPE_IPV4)
        return dpkt.ip.IP(buf)
    if datalink == dpkt.pcap.DLT_NULL:
        return dpkt.loopback.Loopback(buf).data
    raise FormatError(f"capture link type {datalink} is not one this reader knows (Ethernet, SLL, raw IP, null)")


def iter_udp(path: str | Path) -> Iterator[Datagram | None]:
    """Yield each captured packet as a `Datagram`, or None for one that is not a whole IPv4 UDP datagram."""
    dpkt = optional_import("dpkt", "dpkt", "pcap", "reading captures")
    path = Path(path)
    try:
        fh = path.open("rb")
    except OSError as exc:
        raise FormatError(f"cannot open capture {str(path)!r}: {exc}") from None
    with fh:
        reader = _reader(fh)
        datalink = reader.datalink()
        try:
            for ts, buf in reader:
                try:
                    ip = _ip_layer(datalink, buf)
                except (dpkt.dpkt.Error, ValueError, struct_error):
                    yield None
                    continue
                udp = getattr(ip, "data", None)
                if not isinstance(ip, dpkt.ip.IP) or not isinstance(udp, dpkt.udp.UDP) or ip.mf or ip.offset:
                    yield None  # not UDP over IPv4, or an IP fragment
                    continue
                payload = bytes(udp.data)
                if len(payload) != udp.ulen - 8:
                    yield None  # snapped short
                    continue
                yield Datagram(
                    float(ts), (socket.inet_ntoa(ip.src), udp.sport), (socket.inet_ntoa(ip.dst), udp.dport), payload
                )
        except (dpkt.dpkt.Error, ValueError, struct_error) as exc:
            raise FormatError(f"capture {str(path)!r} is truncated or corrupt: {exc}") from None


def read_udp(path: str | Path) -> UdpCapture:
    """All UDP datagrams of a pcap/pcapng file, in capture order."""
    out: list[Datagram] = []
    skipped = 0
    for d in iter_udp(path):
        if d is None:
            skipped += 1
        else:
            out.append(d)
    return UdpCapture(out, skipped)

