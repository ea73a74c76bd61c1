"""Device emulators for the tracker tests: the device side of the Flock of Birds and Polhemus byte protocols.

A core (`FlockCore`, `PolhemusCore`) is the device without a transport: `receive(data, now_s)` takes
command bytes, `tick(now_s)` returns the bytes the device has to send by then (answers, and records at
`rate_hz` while streaming). Two transports carry a core:
- `SerialEmulator`: a thread on the far end of a real pty pair made by socat (`PtyPair`).
- `TrackerUsbBackend`: a pyusb backend (`usb.backend.IBackend`) that plays the device's descriptors and
  bulk endpoints; `unplug()` / `replug()` make it disappear and come back, `stall_reads(n)` fails
  the next bulk IN transfers with a pipe error.
Every core keeps what it sent (`sent`: sample number -> {sensor: true position}) and has fault switches:
`inject(garbage)`, `truncate_next(n_bytes)`, `skip(n)` (a gap in the sender's numbering), `silent`;
`sent_samples(core, frames)` checks a driver's frames against what the core sent.
"""

from __future__ import annotations

import errno
import math
import os
import re
import select
import shutil
import subprocess
import threading
import time
from dataclasses import dataclass, field

import numpy as np
import usb.backend
import usb.core
from livelaban.drivers import fob_protocol as fob
from livelaban.drivers import polhemus_protocol as ph

INCH_M = 0.0254


def trajectory(k: int, sensor: int) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """A smooth, deterministic pose per sample and sensor: position (device units) and Euler angles (deg)."""
    a = 0.05 * k + sensor
    pos = (10.0 * math.sin(a), 8.0 * math.cos(0.8 * a + sensor), 5.0 + 3.0 * math.sin(0.6 * a))
    ang = (30.0 * math.sin(a), 20.0 * math.cos(a), 10.0 * math.sin(2 * a))
    return pos, ang


def _quaternion(k: int, sensor: int) -> tuple[float, float, float, float]:
    t = 0.02 * k + 0.3 * sensor
    return (math.cos(t), 0.0, 0.0, math.sin(t))


class _Core:
    """Streaming clock, output buffer and fault switches shared by both cores."""

    def __init__(self, *, rate_hz: float) -> None:
        self.rate_hz = float(rate_hz)
        self.streaming = False
        self.silent = False
        self.sent: dict[int, dict[int, tuple]] = {}
        self.commands: list[bytes] = []
        self._out = bytearray()
        self._k = 0
        self._next_s: float | None = None
        self._truncate: int | None = None
        self.first_streamed: int | None = None
        self._lock = threading.Lock()

    def inject(self, data: bytes) -> None:
        """Send these bytes next, as line noise would."""
        with self._lock:
            self._out += data

    def truncate_next(self, n_bytes: int) -> None:
        """Cut the next record after `n_bytes` bytes (the rest is never sent)."""
        self._truncate = int(n_bytes)

    def _emit_record(self, data: bytes) -> None:
        if self._truncate is not None:
            data, self._truncate = data[: self._truncate], None
        self._out += data

    def tick(self, now_s: float) -> bytes:
        with self._lock:
            if self.streaming and not self.silent:
                if self._next_s is None:
                    self._next_s = now_s
                while self._next_s <= now_s:
                    self._cycle(streamed=True)
                    self._next_s += 1.0 / self.rate_hz
            if self.silent:
                self._out.clear()
                return b""
            out, self._out = bytes(self._out), bytearray()
            return out

    def receive(self, data: bytes, now_s: float) -> None:
        with self._lock:
            if self.silent:
                return
            self._receive(data, now_s)

    def skip(self, n: int) -> None:
        """Let `n` samples pass unsent (the sender's numbering jumps)."""
        with self._lock:
            self._k += int(n)

    def _start_stream(self, now_s: float) -> None:
        self.streaming = True
        self.first_streamed = self._k
        self._next_s = now_s


class FlockCore(_Core):
    """A Flock of Birds: standalone (one bird) or a flock in group mode; records in the mode each bird is set to.

    Args:
        birds, first: the birds on the bus are at addresses first..first + birds - 1.
        range_in: the position scale the records are encoded with.
        rate_hz: records per second and bird while streaming.
    """

    def __init__(self, *, birds: int = 1, first: int = 1, range_in: float = 36.0, rate_hz: float = 100.0,
                 revision: tuple[int, int] = (3, 67)) -> None:
        super().__init__(rate_hz=rate_hz)
        self.addresses = tuple(range(first, first + birds))
        self.range_in, self.revision = float(range_in), revision
        self.mode = {a: "position_angles" for a in self.addresses}
        self.group = False
        self.asleep = False
        self._pending = bytearray()

    def _records(self) -> bytes:
        k = self._k
        self._k += 1
        targets = self.addresses if self.group else self.addresses[:1]
        truth = {}
        out = bytearray()
        for a in targets:
            pos, ang = trajectory(k, a)
            truth[a] = pos
            rec = fob.encode_record(fob.FORMATS[self.mode[a]], position_in=pos, angles_deg=ang,
                                    quaternion=_quaternion(k, a), range_in=self.range_in,
                                    address=a if self.group else None)
            if self._truncate is not None:
                rec, self._truncate = rec[: self._truncate], None
            out += rec
        self.sent[k] = truth
        return bytes(out)

    def _cycle(self, streamed: bool) -> None:
        self._out += self._records()

    def _answer_examine(self, param: int) -> bytes:
        if param == fob.SOFTWARE_REVISION:
            return bytes(self.revision)
        if param == fob.BIRD_STATUS:
            return bytes([0x00, 0x80 if not self.asleep else 0x00])
        if param == fob.POSITION_SCALING:
            return bytes([0 if self.range_in == 36.0 else 1, 0])
        if param == fob.GROUP_MODE:
            return bytes([1 if self.group else 0])
        if param == fob.SYSTEM_STATUS:
            status = [0xE0 if a in self.addresses else 0 for a in range(1, 15)]
            return bytes(status)
        return bytes(2)

    def _receive(self, data: bytes, now_s: float) -> None:
        self._pending += data
        buf = self._pending
        while buf:
            c = buf[0]
            target = None
            if 0xF1 <= c <= 0xFE:  # RS-232 to FBB: the command that follows goes to that bird
                if len(buf) < 2:
                    return
                target, c = c - fob.RS232_TO_FBB, buf[1]
                used = 2
            else:
                used = 1
            cmd = bytes([c])
            if cmd == fob.EXAMINE:
                if len(buf) < used + 1:
                    return
                self._out += self._answer_examine(buf[used])
                used += 1
            elif cmd == fob.CHANGE:
                if len(buf) < used + 1:
                    return
                param = buf[used]
                n_values = 2 if param == fob.POSITION_SCALING else 1
                if len(buf) < used + 1 + n_values:
                    return
                value = buf[used + 1]
                if param == fob.GROUP_MODE:
                    self.group = bool(value)
                used += 1 + n_values
            elif cmd == fob.POINT:
                self.streaming = False
                self._cycle(streamed=False)
            elif cmd == fob.STREAM:
                self._start_stream(now_s)
            elif cmd == fob.RUN:
                self.asleep = False
            elif cmd == fob.SLEEP:
                self.asleep, self.streaming = True, False
            elif cmd in fob.BY_COMMAND:
                self.mode[target or self.addresses[0]] = fob.BY_COMMAND[cmd].name
            self.commands.append(bytes(buf[:used]))
            del buf[:used]


class PolhemusCore(_Core):
    """A Polhemus Liberty/Patriot (frame tag `tag`) or Fastrak (``model="fastrak"``).

    Power-up state as the manuals give it: ASCII output, inches, output list 2,4,1 (position, Euler, CR LF).
    """

    def __init__(self, *, stations: int = 1, model: str = "liberty", tag: bytes = b"LY",
                 rate_hz: float = 120.0) -> None:
        super().__init__(rate_hz=rate_hz)
        self.stations = tuple(range(1, stations + 1))
        self.model, self.tag = model, tag
        self.binary = False
        self.centimetres = False
        self.items = (2, 4, 1)
        self._line = bytearray()

    def _records(self, command: int) -> bytes:
        k = self._k
        self._k += 1
        try:
            out_list = ph.OutputList.make(self.items, model=self.model, binary=self.binary)
        except Exception:
            return b""
        unit = 2.54 if self.centimetres else 1.0
        truth = {}
        out = bytearray()
        for s in self.stations:
            pos_in, ang = trajectory(k, s)
            pos = tuple(v * unit for v in pos_in)
            truth[s] = pos
            rec = ph.StationRecord(s, command=command, position=pos, euler_deg=ang, quaternion=_quaternion(k, s),
                                   timestamp_ms=int(round(k * 1000.0 / self.rate_hz)), frame_count=k, tag=self.tag)
            data = (ph.encode_binary if self.binary else ph.encode_ascii)(rec, out_list)
            if self._truncate is not None:
                data, self._truncate = data[: self._truncate], None
            out += data
        self.sent[k] = truth
        return bytes(out)

    def _cycle(self, streamed: bool) -> None:
        self._out += self._records(ph.COMMAND_CONTINUOUS if streamed else ph.COMMAND_SINGLE)

    def _line_command(self, line: str, now_s: float) -> None:
        self.commands.append(line.encode())
        up = line.strip()
        if not up:
            return
        if up in ("F1", "F0"):
            self.binary = up == "F1"
        elif up in ("U1", "U0"):
            self.centimetres = up == "U1"
        elif up.upper() == "C":
            self._start_stream(now_s)
        elif up[0] in "Oo":
            m = re.fullmatch(r"[Oo](\*|\d+),([\d,]+)", up)
            if m:
                self.items = tuple(int(x) for x in m.group(2).split(",") if x)

    def _receive(self, data: bytes, now_s: float) -> None:
        for c in data:
            ch = chr(c)
            if not self._line and ch in "Pp":  # one record per station (and the end of continuous output)
                self.streaming = False
                self.commands.append(b"P")
                self._cycle(streamed=False)
                continue
            if self.model == "fastrak" and not self._line and ch in "fFuUcC":
                self.commands.append(ch.encode())
                if ch in "fF":
                    self.binary = ch == "f"
                elif ch in "uU":
                    self.centimetres = ch == "u"
                elif ch == "C":
                    self._start_stream(now_s)
                else:
                    self.streaming = False
                continue
            if ch == "\r":
                self._line_command(self._line.decode("ascii", "replace"), now_s)
                self._line.clear()
            elif ch != "\n":
                self._line.append(c)


def sent_samples(core: _Core, frames, *, z_down: bool = True) -> list[int]:
    """The core's sample number behind each frame, asserting that the frame holds that sample's true positions
    in metres (turned z up as the driver does by default) to within the format's resolution: the Flock sends no
    numbers, so its frames are matched by position within half a 14-bit step; a Polhemus frame is its frame
    count, float32-exact in binary, within half the last printed digit in ASCII."""
    flip = np.array([1.0, -1.0, -1.0]) if z_down else np.ones(3)
    if isinstance(core, FlockCore):
        sensors = core.addresses if core.group else core.addresses[:1]
        tol = 0.5 * 4 * core.range_in / 32768 * INCH_M + 1e-6
        truths = {k: np.array([v[a] for a in sensors]) * INCH_M * flip
                  for k, v in core.sent.items() if len(v) == len(sensors)}
        got = []
        for f in frames:
            hits = [k for k, t in truths.items() if np.abs(f.positions - t).max() <= tol]
            assert hits, f"frame {f.index} holds positions the device never sent: {f.positions.tolist()}"
            got.append(hits[0])
        return got
    unit = 0.01 if core.centimetres else INCH_M
    tol = 1e-6 if core.binary else 0.0005 * unit + 1e-6
    for f in frames:
        truth = np.array([core.sent[f.index][s] for s in core.stations]) * unit * flip
        err = np.abs(f.positions - truth).max()
        assert err <= tol, f"frame {f.index} is {err} m off the device's sample {f.index}"
    return [f.index for f in frames]


# ----------------------------------------------------------------------------------------- serial transport


class PtyPair:
    """A real pty pair made by ``socat -d -d pty,raw,echo=0 pty,raw,echo=0``; `links` names them stably."""

    def __init__(self, links: tuple[str, str] | None = None) -> None:
        if shutil.which("socat") is None:
            raise RuntimeError("socat is not installed (apt-get install socat)")
        args = ["socat", "-d", "-d"]
        for end in range(2):
            spec = "pty,raw,echo=0"
            if links:
                spec += f",link={links[end]}"
            args.append(spec)
        self.proc = subprocess.Popen(args, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True)
        paths: list[str] = []
        deadline = time.monotonic() + 5.0
        while len(paths) < 2 and time.monotonic() < deadline:
            line = self.proc.stderr.readline()
            if not line:
                break
            m = re.search(r"PTY is (\S+)", line)
            if m:
                paths.append(m.group(1))
        if len(paths) < 2:
            self.close()
            raise RuntimeError("socat did not report two ptys")
        self.driver_path = links[0] if links else paths[0]
        self.device_path = links[1] if links else paths[1]
        if links:
            while not all(os.path.exists(p) for p in links) and time.monotonic() < deadline:
                time.sleep(0.01)

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        if self.proc.stderr:
            self.proc.stderr.close()


class SerialEmulator(threading.Thread):
    """Runs a core on the device end of a pty: reads commands, writes answers and records."""

    def __init__(self, core: _Core, path: str) -> None:
        super().__init__(name="tracker-emulator", daemon=True)
        self.core = core
        self.fd = os.open(path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        self._stop_event = threading.Event()
        self.error: str | None = None

    def run(self) -> None:
        fd = self.fd
        try:
            while not self._stop_event.is_set():
                ready, _, _ = select.select([fd], [], [], 0.002)
                now = time.monotonic()
                if ready:
                    try:
                        data = os.read(fd, 4096)
                    except BlockingIOError:
                        data = b""
                    if data:
                        self.core.receive(data, now)
                out = self.core.tick(time.monotonic())
                while out:
                    try:
                        n = os.write(fd, out)
                        out = out[n:]
                    except BlockingIOError:
                        time.sleep(0.001)
        except OSError as exc:  # the pty went away (socat ended)
            self.error = str(exc)
        finally:
            try:
                os.close(fd)
            except OSError:
                pass

    def stop(self) -> None:
        self._stop_event.set()
        self.join(timeout=5)


# -------------------------------------------------------------------------------------------- USB transport


@dataclass
class _Desc:
    """A descriptor: pyusb reads its fields as attributes."""

    fields: dict = field(default_factory=dict)

    def __getattr__(self, name):
        try:
            return self.__dict__["fields"][name]
        except KeyError:
            raise AttributeError(name) from None


USB_DEVICES = {
    "polhemus-liberty": (0x0F44, 0xFF20, 0x04, 0x88),
    "polhemus-patriot": (0x0F44, 0xEF20, 0x04, 0x88),
    "trakstar": (0x04B4, 0x1005, 0x02, 0x86),
}


class TrackerUsbBackend(usb.backend.IBackend):
    """A pyusb backend whose one device is `core` behind the bulk endpoints of `kind` (see `USB_DEVICES`)."""

    def __init__(self, core: _Core, kind: str, *, max_packet: int = 64) -> None:
        super().__init__()
        self.core, self.kind = core, kind
        self.vendor, self.product, self.ep_out, self.ep_in = USB_DEVICES[kind]
        self.max_packet = max_packet
        self.plugged = True
        self.claimed: set[int] = set()
        self.writes: list[bytes] = []
        self._pending = bytearray()
        self._dev = object()
        self._lock = threading.Lock()
        self._stall_reads = 0

    def unplug(self) -> None:
        """The device goes away; what it had queued on the bus is lost with it."""
        with self._lock:
            self.plugged = False
            self._pending.clear()

    def replug(self) -> None:
        self.plugged = True

    def stall_reads(self, n: int = 1) -> None:
        """The next `n` bulk IN transfers fail as a halted endpoint does (libusb's pipe error, EPIPE); what
        the device had queued is lost with them."""
        with self._lock:
            self._stall_reads = int(n)

    def _check(self) -> None:
        if not self.plugged:
            raise usb.core.USBError("No such device (it may have been disconnected)", -4, errno.ENODEV)

    def enumerate_devices(self):
        if self.plugged:
            yield self._dev

    def get_device_descriptor(self, dev):
        return _Desc(dict(
            bLength=18, bDescriptorType=1, bcdUSB=0x0200, bDeviceClass=0xFF, bDeviceSubClass=0xFF,
            bDeviceProtocol=0xFF, bMaxPacketSize0=64, idVendor=self.vendor, idProduct=self.product,
            bcdDevice=0x0100, iManufacturer=0, iProduct=0, iSerialNumber=0, bNumConfigurations=1,
            address=7, bus=1, port_number=2, port_numbers=(2,), speed=3,
        ))

    def get_configuration_descriptor(self, dev, config):
        return _Desc(dict(
            bLength=9, bDescriptorType=2, wTotalLength=32, bNumInterfaces=1, bConfigurationValue=1,
            iConfiguration=0, bmAttributes=0x80, bMaxPower=250, extra_descriptors=[],
        ))

    def get_interface_descriptor(self, dev, intf, alt, config):
        return _Desc(dict(
            bLength=9, bDescriptorType=4, bInterfaceNumber=0, bAlternateSetting=0, bNumEndpoints=2,
            bInterfaceClass=0xFF, bInterfaceSubClass=0xFF, bInterfaceProtocol=0xFF, iInterface=0,
            extra_descriptors=[],
        ))

    def get_endpoint_descriptor(self, dev, ep, intf, alt, config):
        address = (self.ep_out, self.ep_in)[ep]
        return _Desc(dict(
            bLength=7, bDescriptorType=5, bEndpointAddress=address, bmAttributes=0x02,
            wMaxPacketSize=self.max_packet, bInterval=0, bRefresh=0, bSynchAddress=0, extra_descriptors=[],
        ))

    def open_device(self, dev):
        self._check()
        return object()

    def close_device(self, dev_handle):
        self.claimed.clear()

    def set_configuration(self, dev_handle, config_value):
        self._check()

    def get_configuration(self, dev_handle):
        self._check()
        return 1

    def claim_interface(self, dev_handle, intf):
        self._check()
        self.claimed.add(intf)

    def release_interface(self, dev_handle, intf):
        self.claimed.discard(intf)

    def is_kernel_driver_active(self, dev_handle, intf):
        return False

    def bulk_write(self, dev_handle, ep, intf, data, timeout):
        self._check()
        if ep != self.ep_out:
            raise usb.core.USBError("Pipe error", -9, errno.EPIPE)
        payload = bytes(data)
        self.writes.append(payload)
        self.core.receive(payload, time.monotonic())
        return len(payload)

    def bulk_read(self, dev_handle, ep, intf, buff, timeout):
        self._check()
        if ep != self.ep_in:
            raise usb.core.USBError("Pipe error", -9, errno.EPIPE)
        with self._lock:
            if self._stall_reads:
                self._stall_reads -= 1
                self._pending.clear()
                raise usb.core.USBError("Pipe error", -9, errno.EPIPE)
        deadline = time.monotonic() + (timeout or 1000) / 1000.0
        while True:
            self._check()
            with self._lock:
                self._pending += self.core.tick(time.monotonic())
                if self._pending:
                    n = min(len(buff), len(self._pending))
                    memoryview(buff).cast("B")[:n] = self._pending[:n]
                    del self._pending[:n]
                    return n
            if time.monotonic() >= deadline:
                raise usb.core.USBTimeoutError("Operation timed out", -7, errno.ETIMEDOUT)
            time.sleep(0.001)
