"""Magnetic trackers on a serial port: ``serial:///dev/ttyUSB0?device=fob|polhemus&...``.

Three parts, so that the USB driver reuses all but the port:
- `SensorFrames` gathers per-sensor records (a bird's, a station's) into one frame per measurement cycle.
- `FobSession` and `PolhemusSession` (both in `drivers/tracker_sessions.py`, with `SensorFrames`) hold a
  device's protocol state without a port of their own: they
  configure the device over a `link` (``write``, ``read(timeout_s)``, ``read_exact(n, timeout_s)``,
  ``discard_input(settle_s)``, ``close``: `SerialLink` here, `usb_trackers.UsbLink` for USB), and
  turn received bytes into `TrackerFrame`s (`drivers/fob_protocol.py`, `drivers/polhemus_protocol.py`).
- `TrackerDriver` is the `LiveDriver` (reader thread, bounded drop-oldest queue, watchdog, reconnect with
  backoff) around one session and one link; `SerialTrackerDriver` opens the link with pyserial.

Markers and performer: every bird (Flock) or station (Polhemus) is one marker of ONE performer, named
``bird1``... / ``station1``... by its bus address or station number, or as `names=` says
(``names=wrist,elbow,shoulder,sternum`` matches the model's points directly). Positions are metres in the
transmitter's frame; both makers' frames have Z pointing DOWN, so by default (``z_down=1``) the driver turns
them 180 degrees about x, ``(x, y, z) -> (x, -y, -z)``, and reports ``up_axis="z"``.

Frames: one per cycle, with every sensor's row (NaN for a sensor whose record did not arrive, counted as
``incomplete``). `Frame.index` is the Polhemus frame count when the output list has item 9, else a running
count; `Frame.t_s` the Polhemus timestamp (item 8, ms) when present, else the receive time (the Flock sends
none). Gaps in the Polhemus frame count are counted as ``dropped``.
"""

from __future__ import annotations

import os
import select
import sys
import time

from livelaban.drivers.base import (
    Option,
    bad_setting,
    choice,
    int_in,
    non_negative,
    optional_import,
    parse_bool,
    positive,
)
from livelaban.drivers.live import LiveDriver
from livelaban.drivers.tracker_sessions import DEVICES, FobSession, PolhemusSession

from livelaban.errors import DriverError

_OWN_COUNTERS = ("frames", "reconnects", "overflow", "watchdog")  # the live driver's, never the session's


class TrackerDriver(LiveDriver):
    """A `LiveDriver` around one session and one link; subclasses say how to open the link (`_connect`)."""

    request_s = 0.25  # point mode: ask again when no frame came for this long

    def __init__(self, session, *, queue: int, watchdog_ms: float, thread_name: str) -> None:
        super().__init__(queue_size=queue, watchdog_ms=watchdog_ms, thread_name=thread_name)
        self.session = session
        self.streams = {session.performer: session.info}
        self._link = None
        self._last_request = 0.0
        # The session's counters (decoder, session, frame assembly, as `all_counters` merges them) and the
        # values copied last.
        self._counter_sources = [(c, {}) for c in (session.decoder.counters, session.counters,
                                                   session.frames.counters)]

    def _connect(self):
        raise NotImplementedError

    def _open(self) -> None:
        link = self._connect()
        self._link = link
        self.session.start(link)
        self._last_request = time.monotonic()

    def _close_source(self) -> None:
        link, self._link = self._link, None
        if link is None:
            return
        try:
            self.session.stop(link)
        except (OSError, ValueError):  # the port may already be gone (pyserial and pyusb errors are OSErrors)
            pass
        link.close()

    def _poll(self, timeout_s: float) -> None:
        link = self._link
        if link is None:
            raise DriverError(f"{self.scheme}: the port is not open")
        data = link.read(timeout_s)
        now = time.monotonic()
        frames = self.session.feed(data, now) if data else []
        for f in frames:
            self._deliver(f)
        if frames:
            self._alive(now)
        for src, seen in self._counter_sources:  # copied only when one changed (dict comparison: one C call)
            if src != seen:
                for key, value in src.items():
                    if key not in _OWN_COUNTERS:
                        self.counters[key] = value
                seen.clear()
                seen.update(src)
        self.last_error = self.session.decoder.last_error or self.last_error
        if not self.session.stream and (frames or now - self._last_request > self.request_s):
            self.session.request(link)
            self._last_request = now


READ_MAX = 1 << 16  # bytes taken by one read of the port's descriptor (a tty holds at most 4 KiB)


class SerialLink:
    """A pyserial port as a session's link: write, read what came within a timeout, flush input.

    pyserial opens and configures the port. A local port on Linux (pyserial's POSIX `Serial`, with a file
    descriptor) is then read straight from its descriptor: one ``poll`` with the timeout and one ``os.read`` of
    whatever came, two system calls per read instead of pyserial's six (setting a timeout re-applies the port's
    whole termios configuration: ``tcgetattr``; ``read(1)``: ``select`` and ``read``; ``in_waiting``: an
    ``ioctl``; the rest: ``select`` and ``read`` again) and none of its Python around them. Errors are pyserial's: a
    `serial.SerialException` (an `OSError`) with pyserial's messages. Other ports (``socket://`` and the other
    pyserial URLs, other platforms) are read through pyserial, the timeout set only when it changes.
    """

    def __init__(self, port: str, baud: int) -> None:
        serial = optional_import("serial", "pyserial", None, "the serial driver")  # late, as hardware libraries are

        self._serial_error = serial.SerialException
        self.port = serial.serial_for_url(port, baudrate=baud, timeout=0.0, write_timeout=1.0)
        fd = getattr(self.port, "fd", None)
        self._fd: int | None = None
        if isinstance(fd, int) and sys.platform.startswith("linux"):  # macOS's poll does not take tty devices
            self._poller = select.poll()
            self._poller.register(fd, select.POLLIN)
            self._fd = fd

    def write(self, data: bytes) -> None:
        self.port.write(data)

    def read(self, timeout_s: float) -> bytes:
        fd = self._fd
        if fd is None:
            return self._read_pyserial(timeout_s)
        try:
            if not self._poller.poll(max(0.0, timeout_s) * 1000.0):
                return b""
            data = os.read(fd, READ_MAX)
        except BlockingIOError:  # woken, and another reader took the bytes: nothing this time (as pyserial)
            return b""
        except OSError as exc:
            raise self._serial_error(f"read failed: {exc}") from exc
        if not data:  # a port that went away (a pty hung up, an adapter unplugged) stays readable, with nothing
            raise self._serial_error("device reports readiness to read but returned no data "
                                     "(device disconnected or multiple access on port?)")
        return data

    def _read_pyserial(self, timeout_s: float) -> bytes:
        p = self.port
        timeout_s = max(0.0, timeout_s)
        if p.timeout != timeout_s:  # setting it re-applies the port's configuration
            p.timeout = timeout_s
        first = p.read(1)
        if not first:
            return b""
        waiting = p.in_waiting
        return first + (p.read(waiting) if waiting else b"")

    def read_exact(self, n: int, timeout_s: float) -> bytes:
        deadline = time.monotonic() + timeout_s
        out = bytearray()
        while len(out) < n:
            left = deadline - time.monotonic()
            if left <= 0:
                break
            self.port.timeout = left
            out += self.port.read(n - len(out))
        return bytes(out)

    def discard_input(self, settle_s: float) -> None:
        self.port.flush()
        time.sleep(settle_s)
        self.port.reset_input_buffer()

    def close(self) -> None:
        self._fd = None  # later reads go to pyserial, which says the port is closed
        try:
            self.port.close()
        except (OSError, self._serial_error):
            pass


# ------------------------------------------------------------------------------------------------ options


def _range(text: str) -> float:
    v = float(text)
    if v not in (36.0, 72.0, 144.0):
        raise ValueError(f"must be 36, 72 or 144 (inches), got {text!r}")
    return v


def _names(text: str) -> tuple[str, ...]:
    names = tuple(n.strip() for n in text.split(","))
    if any(not n for n in names):
        raise ValueError(f"an empty name in {text!r}")
    return names


def _items(text: str) -> tuple[int, ...]:
    return tuple(int(t) for t in text.replace(" ", "").split(",") if t)


# Options both the serial and the USB drivers take (the USB driver adds none of the serial line's).
COMMON_OPTIONS = {
    "birds": Option(int_in(1, 16), 1, "how many birds (Flock, trakSTAR) or stations (Polhemus) are read"),
    "first": Option(int_in(1, 14), 1, "Flock: FBB address of the first bird (2 behind an extended-range controller)"),
    "record": Option(choice("position", "position_angles", "position_matrix", "position_quaternion"),
                     "position_angles", "Flock record mode: V, Y, Z or ] (positions are kept, the rest decoded)"),
    "range_in": Option(_range, 36.0, "Flock position scale in inches: 36, 72, or 144 (extended-range transmitter)"),
    "mode": Option(choice("binary", "ascii"), "binary", "Polhemus output format: binary (F1) or ascii (F0)"),
    "model": Option(choice("liberty", "fastrak"), "liberty", "Polhemus command set: liberty (Liberty, Patriot, "
                    "Latus) or fastrak"),
    "units": Option(choice("cm", "in"), "cm", "Polhemus position units requested: cm (U1) or in (U0)"),
    "items": Option(_items, (2, 7, 8, 9), "Polhemus output list before its terminator (2 xyz, 7 quaternion, "
                    "8 timestamp ms, 9 frame count)"),
    "stream": Option(parse_bool, True, "stream continuously (Flock @, Polhemus C); 0 = ask for each frame"),
    "names": Option(_names, (), "marker names, one per bird/station, comma-separated (default bird1.. / station1..)"),
    "performer": Option(str, "0", "performer id of the stream"),
    "z_down": Option(parse_bool, True, "the transmitter frame has z down: turn it 180 deg about x so that z is up"),
    "rate_hz": Option(non_negative, 0.0, "nominal rate for StreamInfo; 0 = not stated (frames carry times)"),
    "watchdog_ms": Option(positive, 1000.0, "no frame for this long counts as silence and re-opens the device"),
    "queue": Option(int_in(1, 1 << 20), 256, "frames waiting for read(); when full the oldest is dropped"),
    "init_ms": Option(positive, 500.0, "how long to wait for the device's answers while configuring it"),
    "settle_ms": Option(non_negative, 0.0, "pause before flushing input after mode changes; 0 = the device's "
                        "default (Flock 300, Polhemus 100)"),
}


def make_session(device: str, o: dict, source: str):
    """The session for `device` ("fob", "polhemus", "trakstar") from parsed options; refuses options of others."""
    defaults = {k: v.default for k, v in COMMON_OPTIONS.items()}
    own = {"fob": {"first", "record", "range_in"}, "trakstar": {"first", "record", "range_in"},
           "polhemus": {"mode", "model", "units", "items"}}[device]
    foreign = sorted(k for k in ("first", "record", "range_in", "mode", "model", "units", "items")
                     if k not in own and o.get(k, defaults[k]) != defaults[k])
    if foreign:
        raise bad_setting(source, f"option {foreign[0]!r} does not apply to device {device!r}")
    common = dict(names=o["names"], performer=o["performer"], z_down=o["z_down"], rate_hz=o["rate_hz"],
                  source=source, stream=o["stream"], init_s=o["init_ms"] / 1000.0)
    if o["settle_ms"] > 0:
        common["settle_s"] = o["settle_ms"] / 1000.0
    if device in ("fob", "trakstar"):
        return FobSession(birds=o["birds"], first=o["first"], record=o["record"], range_in=o["range_in"], **common)
    return PolhemusSession(stations=o["birds"], model=o["model"], binary=o["mode"] == "binary",
                           centimetres=o["units"] == "cm", items=o["items"], **common)


class SerialTrackerDriver(TrackerDriver):
    """Flock of Birds or Polhemus on a serial port (see `docs/drivers.md`, section serial)."""

    scheme = "serial"
    summary = "magnetic trackers on RS-232: Ascension Flock of Birds, Polhemus Liberty/Patriot/Fastrak"
    options = {
        "device": Option(choice(*DEVICES), None, "which tracker: fob (Flock of Birds) or polhemus (required)"),
        "baud": Option(int_in(50, 4_000_000), 115200, "serial line speed (set the same on the tracker)"),
        **COMMON_OPTIONS,
    }

    def __init__(self, target: str = "", **opts) -> None:
        o = self.option_values(opts)
        if not target.strip():
            raise bad_setting('serial', f"give the port, as serial:///dev/ttyUSB0?device=fob, got {target!r}")
        if o["device"] is None:
            raise bad_setting('serial', f"say which tracker is on {target!r}: device=fob or device=polhemus")
        self.port_name, self.baud, self.device = target.strip(), int(o["baud"]), o["device"]
        session = make_session(self.device, o, f"serial://{self.port_name}")
        super().__init__(session, queue=o["queue"], watchdog_ms=o["watchdog_ms"], thread_name="livelaban-serial")
        self.start()

    def _connect(self) -> SerialLink:
        return SerialLink(self.port_name, self.baud)
