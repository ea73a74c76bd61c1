"""OSC input: ``osc://HOST:PORT?format=vmc|markers&...``, a UDP socket fed by VMC senders or any OSC sender.

Two message forms (`docs/drivers.md`, section osc):

- ``format=vmc`` (default): the VMC protocol (Virtual Motion Capture, VSeeFace, Waidayo, ...), decoded by
  `drivers.vmc.VmcAssembler` into world joint positions of the Unity humanoid bones.
- ``format=markers``: a plain form any OSC sender (Max, Pure Data, TouchDesigner, a script) can produce::

      /livelaban/marker  performer:s name:s x:f y:f z:f      one marker of the current frame
      /livelaban/frame   performer:s index:i [t_s:f]         closes the performer's frame

  or a whole frame in one message (faster to parse, no frame split across datagrams)::

      /livelaban/markers performer:s index:i [t_s:f] (name:s x:f y:f z:f)*

  Numbers may be sent as ints, floats or doubles (Pd sends floats; an index must be a whole number).

`MarkerAssembler` holds the markers form's state; `OscInDriver` owns the socket and the reader thread of
`drivers/live.py`. A UDP receiver has no connection to lose: a sender that stops and starts again is simply
heard again; after a silence (watchdog) the partial frame is dropped and the socket kept.
"""

from __future__ import annotations

import math
import operator
import select
import socket
import time

import numpy as np
from livelaban.drivers.base import (
    ALLOW_HELP,
    AllowList,
    Option,
    at_least,
    bad_setting,
    choice,
    port,
    positive,
)
from livelaban.drivers.live import LiveDriver, close_sockets
from livelaban.drivers.osc_codec import OscAssembler, OscMessage, numbers
from livelaban.drivers.vmc import VmcAssembler

from livelaban.capture.frame import UP_AXES, Frame, StreamInfo
from livelaban.errors import DriverError

VMC_PORT = 39539
RECV_BUFFER_BYTES = 4 * 1024 * 1024
MARKER_ADDRESS = "/livelaban/marker"
FRAME_ADDRESS = "/livelaban/frame"
MARKERS_ADDRESS = "/livelaban/markers"
MARKER_TAGS = "ssfff"  # /livelaban/marker as senders write it
GROUP_TAGS = "sfff"  # one marker of /livelaban/markers as senders write it
FORMATS = ("vmc", "markers")
UNITS_M = {"m": 1.0, "cm": 0.01, "mm": 0.001, "in": 0.0254}


class MarkerAssembler(OscAssembler):
    """``/livelaban/marker``, ``/livelaban/frame`` and ``/livelaban/markers`` datagrams in, `Frame`s out.

    Policies:
    - Marker set: a performer's marker names are fixed by its first closed frame, in the order they first
      arrived; its `StreamInfo` is made then. A name that appears later is not in the set: it is skipped and
      counted in ``new_markers``. A marker of the set absent from a frame is NaN (occluded).
    - Frame numbers: a gap counts the missing frames as ``dropped``; a repeated index is a ``duplicate``
      (skipped); an index going back is a ``rewind`` (the sender restarted) and numbering goes on from it.
    - ``t_s`` absent: the receive time. A frame closed before any marker of a performer arrived is skipped
      (``empty``). A marker sent twice in one frame keeps the last value.
    - At most `max_markers` names per performer and `max_performers` performers; beyond them, markers are
      counted in ``new_markers`` and performers in ``other_performers``, so garbage cannot grow memory.

    Args:
        performer: keep only this performer (others are counted in ``other_performers``); "" keeps all.
        scale: multiplies the positions (units to metres).
        up_axis, source: copied into every `StreamInfo`.

    Examples:
        >>> from pythonosc.osc_message_builder import OscMessageBuilder
        >>> def msg(address, *args):
        ...     b = OscMessageBuilder(address)
        ...     for a in args:
        ...         b.add_arg(a)
        ...     return b.build().dgram
        >>> ma = MarkerAssembler()
        >>> ma.process(msg("/livelaban/marker", "anna", "RWRA", 0.5, 1.0, 1.5), 3.0)
        []
        >>> (frame,) = ma.process(msg("/livelaban/frame", "anna", 7, 0.25), 3.0)
        >>> frame.index, frame.t_s, frame.positions.tolist(), ma.streams["anna"].marker_names
        (7, 0.25, [[0.5, 1.0, 1.5]], ('RWRA',))
    """

    def __init__(
        self, *, performer: str = "", scale: float = 1.0, up_axis: str = "y", source: str = "osc",
        max_markers: int = 1024, max_performers: int = 64,
    ) -> None:
        if not isinstance(performer, str):
            raise bad_setting('osc', f"performer must be a string, got {performer!r}")
        if not (math.isfinite(scale) and scale > 0):
            raise bad_setting('osc', f"scale must be finite and > 0, got {scale!r}")
        if up_axis not in UP_AXES:
            raise bad_setting('osc', f"up axis must be one of {UP_AXES}, got {up_axis!r}")
        if max_markers < 1 or max_performers < 1:
            raise bad_setting('osc', f"limits must be >= 1, got {max_markers!r}, {max_performers!r}")
        self.performer, self.scale, self.up_axis, self.source = performer, float(scale), up_axis, source
        self.max_markers, self.max_performers = int(max_markers), int(max_performers)
        self.streams: dict[str, StreamInfo] = {}
        self.counters: dict[str, int] = {}
        self.reset()

    def reset(self) -> None:
        self.streams.clear()
        self.counters.clear()
        self.counters.update({"packets": 0, "malformed": 0, "bad_messages": 0, "ignored": 0, "frames": 0,
                              "dropped": 0, "duplicates": 0, "rewinds": 0, "new_markers": 0, "empty": 0,
                              "other_performers": 0})
        self.last_error: str | None = None
        self._pending: dict[str, dict[str, tuple[float, float, float]]] = {}
        self._rows: dict[str, dict[str, int]] = {}  # performer → name → row, once its set is fixed
        self._last_index: dict[str, int] = {}

    def drop_partial(self) -> None:
        """Forget markers received since each performer's last frame."""
        self._pending.clear()

    def process(self, dgram: bytes, recv_s: float) -> list[Frame]:
        """Handle one datagram received at `recv_s`; a malformed one is counted and yields nothing."""
        out: list[Frame] = []
        for m in self._messages(dgram):
            if m.address == MARKER_ADDRESS:
                self._marker(m)
            elif m.address == FRAME_ADDRESS:
                frame = self._frame(m.params, recv_s)
                if frame is not None:
                    out.append(frame)
            elif m.address == MARKERS_ADDRESS:
                frame = self._whole_frame(m, recv_s)
                if frame is not None:
                    out.append(frame)
            else:
                self.counters["ignored"] += 1
        return out

    def _bad(self, params: list) -> None:
        self.counters["bad_messages"] += 1
        self.last_error = f"osc: bad arguments {params[:6]!r}"

    def _admit(self, performer: str) -> bool:
        if self.performer and performer != self.performer:
            self.counters["other_performers"] += 1
            return False
        if performer not in self._pending and performer not in self._rows:
            if len(self._pending.keys() | self._rows.keys()) >= self.max_performers:
                self.counters["other_performers"] += 1
                return False
        return True

    def _marker(self, m: OscMessage) -> None:
        params = m.params
        if m.tags.startswith(MARKER_TAGS) and params[0]:  # the usual: two strings, three float32
            performer, name, x, y, z = params[:5]
            if math.isfinite(x + y + z):  # float32: all finite iff their sum is
                if self._admit(performer):
                    self._put(performer, name, [x, y, z])
                return
        xyz = numbers(params, 2, 3)
        if xyz is None or not (isinstance(params[0], str) and isinstance(params[1], str)) or not params[0]:
            self._bad(params)
            return
        performer, name = params[0], params[1]
        if not self._admit(performer):
            return
        self._put(performer, name, xyz)

    def _put(self, performer: str, name: str, xyz: list[float]) -> None:
        pending = self._pending.setdefault(performer, {})
        rows = self._rows.get(performer)
        known = name in rows if rows is not None else (name in pending or len(pending) < self.max_markers)
        if not known:
            self.counters["new_markers"] += 1
            return
        pending[name] = (xyz[0], xyz[1], xyz[2])

    def _put_all(self, performer: str, names: list, xs: list, ys: list, zs: list) -> None:
        """`_put` of each marker ``names[k], (xs[k], ys[k], zs[k])``."""
        pending = self._pending.setdefault(performer, {})
        rows = self._rows.get(performer)
        if rows is None:
            for name, x, y, z in zip(names, xs, ys, zs):
                self._put(performer, name, [x, y, z])
            return
        new = 0
        for name, x, y, z in zip(names, xs, ys, zs):
            if name in rows:
                pending[name] = (x, y, z)
            else:
                new += 1
        self.counters["new_markers"] += new

    def _whole_frame(self, m: OscMessage, recv_s: float) -> Frame | None:
        """``performer index [t_s] (name x y z)*``: checked whole, then taken as its markers and a frame."""
        params = m.params
        n_head = 3 if len(params) > 2 and not isinstance(params[2], str) else 2
        head, groups = self._head(params[:n_head], recv_s), params[n_head:]
        group_tags = m.tags[n_head:]
        if (head is not None and len(params) == len(m.tags)  # no arrays: params and tags line up
                and group_tags == GROUP_TAGS * (len(group_tags) // 4)):  # the usual: (s f f f)*
            xs, ys, zs = groups[1::4], groups[2::4], groups[3::4]
            if math.isfinite(sum(xs) + sum(ys) + sum(zs)):  # float32: all finite iff their sum is
                performer, names = head[0], groups[0::4]
                if not self._admit(performer):
                    return None
                rows = self._rows.get(performer)
                if rows is not None and performer not in self._pending:  # the usual: a known set, nothing pending
                    try:
                        order = [rows[name] for name in names]
                    except KeyError:  # a new marker: counted by `_put_all`
                        order = None
                    if order is not None and len(set(order)) == len(order):  # each row once: placed at once
                        return self._close(*head, recv_s, (order, (xs, ys, zs)))
                self._put_all(performer, names, xs, ys, zs)
                return self._close(*head, recv_s)
        markers = [(groups[k], numbers(groups, k + 1, 3)) for k in range(0, len(groups), 4)]
        if head is None or len(groups) % 4 or any(not isinstance(n, str) or v is None for n, v in markers):
            self._bad(params)
            return None
        if not self._admit(head[0]):
            return None
        for name, xyz in markers:
            self._put(head[0], name, xyz)
        return self._close(*head, recv_s)

    def _head(self, params: list, recv_s: float) -> tuple[str, int, float] | None:
        """``performer index [t_s]`` → (performer, index, t_s), or None if malformed."""
        index = numbers(params, 1, 1)
        t = numbers(params, 2, 1) if len(params) > 2 else [recv_s]
        if (index is None or t is None or not isinstance(params[0], str) or not params[0]
                or abs(index[0]) > 2**53 or index[0] != int(index[0])):
            return None
        return params[0], int(index[0]), t[0]

    def _frame(self, params: list, recv_s: float) -> Frame | None:
        head = self._head(params, recv_s)
        if head is None:
            self._bad(params)
            return None
        if not self._admit(head[0]):
            return None
        return self._close(*head, recv_s)

    def _close(self, performer: str, number: int, t_s: float, recv_s: float, given=None) -> Frame | None:
        """Close `performer`'s frame `number` with its pending markers, or with `given` = (rows, (xs, ys, zs)):
        the markers of a whole-frame message, each of a known row, once, with nothing pending."""
        pending = self._pending.pop(performer, {}) if given is None else {}
        last = self._last_index.get(performer)
        if last is not None:
            if number == last:
                self.counters["duplicates"] += 1
                return None
            if number > last + 1:
                self.counters["dropped"] += number - last - 1
            elif number < last:
                self.counters["rewinds"] += 1
        rows = self._rows.get(performer)
        if rows is None:
            if not pending:  # (`given` comes only once the rows are fixed)
                self.counters["empty"] += 1
                return None
            rows = self._rows[performer] = {name: i for i, name in enumerate(pending)}
            self.streams[performer] = StreamInfo(performer, tuple(pending), 0.0, self.up_axis, self.source)
        self._last_index[performer] = number
        positions = np.full((len(rows), 3), np.nan, dtype=np.float32)
        if given is not None:  # float32 arguments, all finite (`_whole_frame` checked): none can overflow
            positions[given[0]] = np.array(given[1], dtype=np.float32).T
        if given is None or self.scale != 1.0:  # values from any number type, or scaled: guard the range
            with np.errstate(over="ignore"):
                if given is None and pending:
                    positions[[rows[name] for name in pending]] = list(pending.values())
                if self.scale != 1.0:
                    positions *= np.float32(self.scale)
            positions[~np.isfinite(positions).all(axis=1)] = np.nan  # beyond float32: not a position
        self.counters["frames"] += 1
        return Frame(number, float(t_s), float(recv_s), positions, performer)


# -------------------------------------------------------------------------------------------------- driver


class OscInDriver(LiveDriver):
    """OSC over UDP: the VMC protocol or the plain markers form (see `docs/drivers.md`, section osc)."""

    scheme = "osc"
    summary = "OSC over UDP: VMC protocol avatars (format=vmc) or /livelaban/marker(s) messages (format=markers)"
    options = {
        "format": Option(choice(*FORMATS), "vmc", "vmc (VMC protocol bones) or markers (/livelaban/marker, frame, markers)"),
        "performer": Option(str, "", "vmc: the stream's performer id (default 0); markers: keep only this one"),
        "watchdog_ms": Option(positive, 1000.0, "no frame for this long counts as silence (partial frame dropped)"),
        "queue": Option(at_least(1), 256, "frames waiting for read(); when full the oldest is dropped (counted)"),
        "units": Option(choice(*UNITS_M), None, "markers: unit of the positions sent (m, cm, mm, in; default m); not for vmc"),
        "up": Option(choice(*UP_AXES), None, "markers: the sender's vertical axis (x, y, z; default y); not for vmc"),
        "allow": Option(AllowList.parse, None, ALLOW_HELP + "; default: any"),
    }

    def __init__(self, target: str = "", **opts) -> None:
        o = self.option_values(opts)
        if o["format"] not in FORMATS:
            raise bad_setting('osc', f"format must be one of {FORMATS}, got {o['format']!r}")
        super().__init__(queue_size=o["queue"], watchdog_ms=o["watchdog_ms"], thread_name="livelaban-osc")
        self.host, self.port = _address(target)
        self.format = o["format"]
        source = f"osc://{self.host}:{self.port}?format={self.format}"
        if self.format == "vmc":
            given = [k for k in ("units", "up") if o[k] is not None]
            if given:
                raise bad_setting('osc', f"{given[0]}= applies to format=markers only (VMC is metres, Y up)")
            self.session: VmcAssembler | MarkerAssembler = VmcAssembler(performer=o["performer"] or "0",
                                                                        source=source)
        else:
            self.session = MarkerAssembler(performer=o["performer"], scale=UNITS_M[o["units"] or "m"],
                                           up_axis=o["up"] or "y", source=source)
        self.streams = self.session.streams
        for key in self.session.counters:
            self.counters.setdefault(key, 0)
        self.allow: AllowList | None = o["allow"].resolve("osc") if o["allow"] is not None else None
        self.counters["foreign"] = 0
        self._sock: socket.socket | None = None
        self._copied_keys = tuple(k for k in self.session.counters if k not in ("frames", "packets"))
        self._copied = operator.itemgetter(*self._copied_keys)
        self._seen: tuple[int, ...] = ()
        self.start()

    @property
    def address(self) -> tuple[str, int] | None:
        """The local address the socket is bound to (the port, when the URL asked for port 0)."""
        return self._sock.getsockname() if self._sock else None

    def _open(self) -> None:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
        self._sock = sock
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECV_BUFFER_BYTES)
        sock.bind((self.host, self.port))
        self.port = sock.getsockname()[1]  # a reopen keeps the port an ephemeral bind was given
        sock.setblocking(False)

    def _close_source(self) -> None:
        close_sockets(self._sock)
        self._sock = None

    def _poll(self, timeout_s: float) -> None:
        if self._sock is None:
            raise DriverError("osc: no socket open")
        ready, _, _ = select.select([self._sock], [], [], timeout_s)
        if not ready:
            return
        allow = self.allow
        while True:  # drain: a burst costs one wake-up
            try:
                if allow is None:
                    dgram = self._sock.recv(65536)
                else:
                    dgram, addr = self._sock.recvfrom(65536)
                    if addr[0] not in allow:
                        self.counters["foreign"] += 1
                        continue
            except (BlockingIOError, InterruptedError):
                break
            recv_s = time.monotonic()
            frames = self.session.process(dgram, recv_s)
            counters = self.session.counters
            self.counters["packets"] = counters["packets"]
            seen = self._copied(counters)
            if seen != self._seen:  # the others are copied only when one changed
                self._seen = seen
                for key, value in zip(self._copied_keys, seen):
                    self.counters[key] = value
            if self.session.last_error:
                self.last_error = self.session.last_error
            for frame in frames:
                self._alive(recv_s)
                self._deliver(frame)

    def _on_silence(self, silent_s: float) -> None:
        """A UDP receiver has nothing to reconnect: keep the socket, drop the frame the silence cut."""
        self.session.drop_partial()


def _address(target: str) -> tuple[str, int]:
    """``HOST:PORT``, ``HOST``, ``:PORT`` or "" → (IPv4 address to bind, port); defaults 0.0.0.0 and 39539."""
    text = target.strip().rstrip("/")
    host, sep, port_text = text.rpartition(":") if ":" in text else (text, "", "")
    host = host.strip().strip("[]") or "0.0.0.0"
    try:
        number = port(allow_zero=True)(port_text) if sep else VMC_PORT
    except ValueError:
        raise bad_setting('osc', f"bad port in {target!r}; expected osc://HOST:PORT") from None
    try:
        address = socket.gethostbyname(host)
    except OSError as exc:
        raise DriverError(f"osc: cannot resolve host {host!r} in {target!r}: {exc}") from None
    return address, number
