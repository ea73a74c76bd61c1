"""Show control over OSC: a listener thread takes cues, the live loop applies them between frames.

Rigs run shows from QLab, Chataigne or Ossia Score, which send OSC. `livelaban run --control udp://HOST:PORT`
listens for (``P`` = the control prefix, ``osc.prefix + "/control"``, default ``/livelaban/control``):

- ``P/reset`` — every performer starts afresh (its chain is dropped and rebuilt from its next frame: model
  frame 0 again, pending boundaries forgotten); ``P/reset s:performer`` resets that one performer only;
- ``P/pause`` — frames are still read from the driver (so its queue does not overflow) but dropped,
  counted in ``paused_frames``; no events come out; ``P/resume`` — every performer starts afresh (a chain's
  windows would otherwise span the pause) and the loop goes on;
- ``P/ping [i:port | s:udp://host:port]`` — answered at once, from the listening port, with ``P/pong`` carrying
  the latest status (``/status``'s arguments, then ``paused`` as an int), to the sender's address, its host at
  the given port, or the given URL;
- ``P/mark s:name`` — a `Mark` event (the cue name, the newest frame's source time) goes to every sink: OSC
  (``/livelaban/mark``), stdout and the monitor.

Threads: `ControlListener` owns the socket and its thread; it only decodes, answers pings (from a status the
loop published) and queues commands. `Control` runs in the loop's thread: `LoopTap.read` calls `apply`
before each read, so the chains are only ever touched by the loop. A packet that is not OSC, an unknown
address or wrong arguments is counted and logged once per kind, never raised.
"""

from __future__ import annotations

import math
import queue
import socket
import threading
from collections.abc import Callable
from typing import Any
from urllib.parse import urlsplit

from pythonosc.osc_packet import OscPacket, ParseError

from livelaban.errors import ConfigError
from livelaban.output.events import Mark, Status
from livelaban.output.osc import build, encode

COMMANDS = ("reset", "pause", "resume", "ping", "mark")
_NO_STATUS = Status(fps=math.nan, frames=0, dropped=0, malformed=0, skipped=0, latency_ms=math.nan, performers=0)


def parse_udp(url: str, *, what: str = "control") -> tuple[str, int]:
    """``udp://HOST:PORT`` (or ``HOST:PORT``, or ``PORT`` on 127.0.0.1) as (host, port); port 0 picks one."""
    text = url if "://" in url else f"udp://{url if ':' in url else '127.0.0.1:' + url}"
    parts = urlsplit(text)
    try:
        port = parts.port
    except ValueError:
        port = None
    if parts.scheme != "udp" or port is None or parts.path not in ("", "/") or parts.query:
        raise ConfigError(f"{what}: expected udp://HOST:PORT, got {url!r}")
    return parts.hostname or "127.0.0.1", port


class LoopTap:
    """A driver as the loop sees it, with hooks run in the loop's thread before every read, and a pause.

    It passes `read`, `streams`, `counters` and `close` through; while `paused`, a frame read is dropped
    (counted in ``tap_counters["paused_frames"]``) and `read` returns None, as a silent source would. A hook
    that raises is a monitor's or a controller's bug, not the show's: it is counted in ``hook_errors``, its
    first message of each kind logged, and the loop goes on.
    """

    def __init__(self, driver, hooks: list[Callable[[], None]] | None = None, *,
                 log: Callable[[str], None] = lambda message: None) -> None:
        self.driver = driver
        self.hooks = list(hooks or [])
        self.log = log
        self.paused = False
        self.last_t_s = math.nan  # source time of the newest frame read
        self.n_read = 0
        self.tap_counters = {"paused_frames": 0, "hook_errors": 0}
        self._said: set[str] = set()

    @property
    def streams(self):
        return self.driver.streams

    @property
    def counters(self):
        return self.driver.counters

    def read(self, timeout_s: float | None = None):
        for hook in self.hooks:
            try:
                hook()
            except Exception as exc:  # noqa: BLE001 — see the class docstring
                self.tap_counters["hook_errors"] += 1
                said = f"{getattr(hook, '__qualname__', hook)}: {type(exc).__name__}"
                if said not in self._said:
                    self._said.add(said)
                    self.log(f"skipped: {said}: {exc} (further ones counted in hook_errors)")
        frame = self.driver.read(timeout_s)
        if frame is None:
            return None
        self.n_read += 1
        self.last_t_s = frame.t_s
        if self.paused:
            self.tap_counters["paused_frames"] += 1
            return None
        return frame

    def close(self) -> None:
        self.driver.close()


class Control:
    """The loop's side of show control: a `Sink` (it keeps the newest `Status` for pings) and `apply`,
    which carries out the queued commands on `pipeline` and `tap` in the loop's thread."""

    def __init__(self, *, log: Callable[[str], None] = lambda message: None) -> None:
        self.commands: queue.SimpleQueue = queue.SimpleQueue()
        self.status: Status = _NO_STATUS
        self.log = log
        self.pipeline: Any = None  # the `Pipeline` (typed loosely: pipeline.py imports the sinks' side)
        self.tap: LoopTap | None = None
        self.counters = {name: 0 for name in COMMANDS} | {"unknown_performer": 0}

    def attach(self, pipeline, tap: LoopTap) -> None:
        self.pipeline, self.tap = pipeline, tap
        tap.hooks.append(self.apply)

    @property
    def paused(self) -> bool:
        return self.tap is not None and self.tap.paused

    def send(self, event) -> None:
        if isinstance(event, Status):
            self.status = event

    def close(self) -> None:
        pass

    def _reset(self, performer: str | None) -> None:
        chains = self.pipeline.chains if self.pipeline is not None else {}
        if performer is None:
            chains.clear()
        elif chains.pop(performer, None) is None:
            self.counters["unknown_performer"] += 1
            self.log(f"control: reset: no performer {performer!r} (have {sorted(chains)})")
            return
        self.log(f"control: reset {'every performer' if performer is None else repr(performer)}")

    def apply(self) -> None:
        """Carry out every command queued since the last call (the loop's thread only)."""
        pipeline, tap = self.pipeline, self.tap
        if pipeline is None or tap is None:
            return
        while True:
            try:
                name, arg = self.commands.get_nowait()
            except queue.Empty:
                return
            self.counters[name] += 1
            if name == "reset":
                self._reset(arg)
            elif name == "pause":
                tap.paused = True
                self.log("control: paused")
            elif name == "resume":
                if tap.paused:
                    tap.paused = False
                    self._reset(None)
                    self.log("control: resumed")
            elif name == "mark":
                pipeline.emit([Mark(arg, tap.last_t_s, tap.n_read)])


class ControlListener:
    """The OSC control socket and its thread: decodes cues, queues them for `control`, answers pings.

    `address` is the bound (host, port). Bad packets are counted in `counters` and logged once per kind.
    """

    def __init__(self, url: str, control: Control, *, prefix: str = "/livelaban") -> None:
        host, port = parse_udp(url)
        self.control, self.prefix = control, f"{prefix}/control"
        self.counters = {"packets": 0, "malformed": 0, "unknown": 0, "bad_args": 0, "pongs": 0}
        self._said: set[str] = set()
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.bind((host, port))
        except OSError as exc:
            self._sock.close()
            raise ConfigError(f"control: cannot listen on udp://{host}:{port}: {exc.strerror}") from None
        self._sock.settimeout(0.2)
        self.address = self._sock.getsockname()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="livelaban-control", daemon=True)
        self._thread.start()

    def _skip(self, kind: str, message: str) -> None:
        self.counters[kind] += 1
        if kind not in self._said:
            self._said.add(kind)
            self.control.log(f"control: skipped: {message} (further ones counted in {kind!r})")

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data, sender = self._sock.recvfrom(65536)
            except TimeoutError:
                continue
            except OSError:
                return  # closed
            try:
                messages = [m.message for m in OscPacket(data).messages]
            except ParseError as exc:
                self._skip("malformed", f"not an OSC packet from {sender[0]}:{sender[1]}: {exc}")
                messages = []
            for message in messages:
                self._handle(message.address, list(message.params), sender)
            self.counters["packets"] += 1  # after its commands are queued: a packet counted is one the loop will see

    def _handle(self, address: str, args: list, sender: tuple[str, int]) -> None:
        name = address[len(self.prefix) + 1:] if address.startswith(self.prefix + "/") else ""
        if name not in COMMANDS:
            self._skip("unknown", f"{address!r} is not one of {self.prefix}/{{{','.join(COMMANDS)}}}")
            return
        try:
            arg = self._argument(name, args, sender)
        except ValueError as exc:
            self._skip("bad_args", f"{address} {args!r}: {exc}")
            return
        if name == "ping":
            self._pong(arg)
        self.control.commands.put((name, arg))

    @staticmethod
    def _argument(name: str, args: list, sender: tuple[str, int]):
        if name == "mark":
            if len(args) != 1 or not isinstance(args[0], str) or not args[0] or "\0" in args[0]:
                raise ValueError("mark takes one non-empty string, the cue name")
            return args[0]
        if name == "reset":
            if len(args) > 1 or (args and not isinstance(args[0], (str, int))):
                raise ValueError("reset takes nothing (every performer) or one performer id")
            return str(args[0]) if args else None
        if name == "ping":
            if not args:
                return sender
            if len(args) == 1 and isinstance(args[0], int) and 0 < args[0] < 65536:
                return sender[0], args[0]
            if len(args) == 1 and isinstance(args[0], str):
                try:
                    return parse_udp(args[0], what="ping reply")
                except ConfigError as exc:
                    raise ValueError(str(exc)) from None
            raise ValueError("ping takes nothing, a reply port (int) or a reply URL udp://host:port")
        if args:
            raise ValueError(f"{name} takes no arguments")
        return None

    def _pong(self, to: tuple[str, int]) -> None:
        _, status_args = encode(self.control.status)
        packet = build(f"{self.prefix}/pong", [*status_args, ("i", int(self.control.paused))])
        try:
            self._sock.sendto(packet, to)
            self.counters["pongs"] += 1
        except OSError as exc:
            self._skip("bad_args", f"pong to {to[0]}:{to[1]}: {exc.strerror}")

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._sock.close()
