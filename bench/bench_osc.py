"""OSC send cost: encode + build per event, and the caller's time per `OscSink.send` over UDP and TCP.

Run: /work/venv/bin/python bench/bench_osc.py [N]   (N events per measurement, default 5000)

Receivers are local sockets drained by a thread, so the numbers are the sender's cost, not a network's.
"""

from __future__ import annotations

import math
import socket
import statistics
import sys
import threading
import time

from livelaban.output.events import Boundary, Segment, Status
from livelaban.output.osc import OscSink, build, encode

EVENTS = {
    "boundary": Boundary(frame=900, t_s=30.0, strength=41.5, decided_at=1005, status="final", performer="0"),
    "segment": Segment(start=900, end=990, t_start_s=30.0, t_end_s=33.0, effort=(0.4, math.nan, -0.2, 0.7),
                       decided_at=1095, performer="0"),
    "status": Status(fps=30.0, frames=9000, dropped=0, malformed=0, skipped=0, latency_ms=3.2, performers=1),
}


def _percentiles_us(times_s: list[float]) -> str:
    ordered = sorted(times_s)
    p50 = statistics.median(ordered)
    p99 = ordered[min(len(ordered) - 1, int(0.99 * len(ordered)))]
    return f"p50 {p50 * 1e6:7.1f} us  p99 {p99 * 1e6:7.1f} us  max {ordered[-1] * 1e6:8.1f} us"


def _drain_udp(sock: socket.socket, stop: threading.Event) -> None:
    sock.settimeout(0.1)
    while not stop.is_set():
        try:
            sock.recv(65536)
        except OSError:
            pass


def _drain_tcp(server: socket.socket, stop: threading.Event) -> None:
    server.settimeout(0.1)
    conns = []
    while not stop.is_set():
        try:
            conns.append(server.accept()[0])
            conns[-1].settimeout(0.01)
        except OSError:
            pass
        for conn in conns:
            try:
                conn.recv(1 << 16)
            except OSError:
                pass
    for conn in conns:
        conn.close()


def _time_sends(sink: OscSink, n: int) -> list[float]:
    events = list(EVENTS.values())
    times = []
    for i in range(n):
        t0 = time.perf_counter()
        sink.send(events[i % len(events)])
        times.append(time.perf_counter() - t0)
    return times


def main(n: int = 5000) -> None:
    print(f"{n} events per line")
    for name, event in EVENTS.items():
        t0 = time.perf_counter()
        for _ in range(n):
            build(*encode(event))
        print(f"encode+build {name:9s} {(time.perf_counter() - t0) / n * 1e6:6.1f} us/event")

    stop = threading.Event()
    udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    udp.bind(("127.0.0.1", 0))
    tcp = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    tcp.bind(("127.0.0.1", 0))
    tcp.listen()
    threads = [threading.Thread(target=_drain_udp, args=(udp, stop)),
               threading.Thread(target=_drain_tcp, args=(tcp, stop))]
    for thread in threads:
        thread.start()
    try:
        for label, target in [("udp", f"udp://127.0.0.1:{udp.getsockname()[1]}"),
                              ("tcp", f"tcp://127.0.0.1:{tcp.getsockname()[1]}")]:
            with OscSink([target], queue_size=n) as sink:
                _time_sends(sink, 200)  # warm up (and let TCP connect)
                t0 = time.perf_counter()
                times = _time_sends(sink, n)
                while sink.counters[target]["sent"] < n + 200 and time.perf_counter() - t0 < 30:
                    time.sleep(0.001)
                wall = time.perf_counter() - t0
                counts = sink.counters[target]
            print(f"send {label}: {_percentiles_us(times)}; {n / wall:8.0f} msg/s through; {counts}")
        dead = f"tcp://127.0.0.1:{_free_port()}"
        with OscSink([dead, "udp://127.0.0.1:9"], queue_size=256) as sink:
            times = _time_sends(sink, n)
            counts = sink.counters
        print(f"send to a dead tcp + dead udp target: {_percentiles_us(times)}; {counts}")
    finally:
        stop.set()
        for thread in threads:
            thread.join()
        udp.close()
        tcp.close()


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 5000)
