"""A real, independent OSC peer for tests: liblo's `oscdump` as a subprocess, its output parsed."""

import queue
import re
import shutil
import socket
import subprocess
import threading
import time

import pytest

from livelaban.output.osc import build

OSCDUMP = shutil.which("oscdump")
needs_oscdump = pytest.mark.skipif(
    OSCDUMP is None, reason="liblo's oscdump is not installed (Debian package liblo-tools)"
)


def free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def listening(port: int) -> bool:
    """True if a TCP socket listens on `port` (Linux /proc/net/tcp{,6}; state 0A is LISTEN)."""
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            rows = open(table).read().splitlines()[1:]
        except OSError:
            continue
        for row in rows:
            local, state = row.split()[1], row.split()[3]
            if state == "0A" and int(local.rsplit(":", 1)[1], 16) == port:
                return True
    return False


def parse_dump_line(line: str) -> tuple[str, str, list[str]]:
    """An oscdump line, ``[timetag] /address tags v1 v2 "string" ...``, as address, tags and value texts."""
    line = line.rstrip("\n")
    first, rest = line.split(" ", 1)
    if re.fullmatch(r"[0-9a-f]{8}\.[0-9a-f]{8}", first):  # liblo >= 0.30 prints the time tag first
        line = rest
    address, tags, rest = (line.split(" ", 2) + ["", ""])[:3]
    values = []
    for tag in tags:
        if tag == "s":
            assert rest.startswith('"'), line
            end = rest.index('"', 1)
            values.append(rest[1:end])
            rest = rest[end + 2:]
        else:
            token, _, rest = rest.partition(" ")
            values.append(token)
    assert rest == "", f"unparsed text {rest!r} in {line!r}"
    return address, tags, values


def as_dumped(address: str, args: list) -> tuple[str, str, list[str]]:
    """What oscdump prints for a message: ints in decimal, floats as C's %f, strings verbatim."""
    tags = "".join(tag for tag, _ in args)
    texts = [f"{v:.6f}" if tag == "f" else str(v) for tag, v in args]
    return address, tags, texts


class Dump:
    """`oscdump -L` as a subprocess on an ephemeral port; its parsed lines are collected by a thread."""

    def __init__(self, proto: str, port: int | None = None) -> None:
        kind = socket.SOCK_DGRAM if proto == "udp" else socket.SOCK_STREAM
        for _ in range(3):  # the ephemeral port may be taken between choosing it and oscdump binding it
            self.port = port or free_port(kind)
            arg = str(self.port) if proto == "udp" else f"osc.tcp://:{self.port}"
            self.proc = subprocess.Popen(
                [OSCDUMP, "-L", arg], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, bufsize=1
            )
            self.lines: queue.Queue = queue.Queue()
            threading.Thread(target=self._read, daemon=True).start()
            if self._ready(proto):
                return
            self.close()
            if port:
                break
        raise RuntimeError(f"oscdump did not start on {proto} port {self.port}: {self.proc.stderr.read()!r}")

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.put(parse_dump_line(line))

    def _ready(self, proto: str) -> bool:
        """UDP: send probes (a raw socket) until oscdump prints one. TCP: wait until the port listens.

        TCP is not probed with connections of our own: liblo 0.31 lost messages of a client whose connection
        overlapped short-lived probe connections (seen 1 run in 3), which would test liblo, not us.
        """
        probe = build("/probe", [("i", 1)])
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and self.proc.poll() is None:
            if proto == "tcp":
                if listening(self.port):
                    return True
                time.sleep(0.01)
                continue
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                s.sendto(probe, ("127.0.0.1", self.port))
            try:
                if self.lines.get(timeout=0.1)[0] == "/probe":
                    return True
            except queue.Empty:
                pass
        return False

    def messages(self, n: int, timeout_s: float = 3.0) -> list[tuple[str, str, list[str]]]:
        """The next `n` messages (probes skipped); fails if they do not all arrive in time."""
        out, deadline = [], time.monotonic() + timeout_s
        while len(out) < n:
            try:
                msg = self.lines.get(timeout=max(0.0, deadline - time.monotonic()))
            except queue.Empty:
                pytest.fail(f"oscdump received {len(out)} of {n} messages within {timeout_s} s: {out}")
            if msg[0] != "/probe":
                out.append(msg)
        return out

    def quiet(self, wait_s: float = 0.2) -> bool:
        """True if nothing more arrives within `wait_s`."""
        try:
            extra = self.lines.get(timeout=wait_s)
        except queue.Empty:
            return True
        return extra[0] == "/probe" and self.quiet(wait_s)

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
        self.proc.wait(5)
        self.proc.stdout.close()
        self.proc.stderr.close()


