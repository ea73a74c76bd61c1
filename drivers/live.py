"""The base of live drivers: a reader thread feeding a bounded queue, so the scoring loop never blocks.

A subclass opens its source in `_open()`, waits for and handles input in `_poll(timeout_s)` (calling
`_deliver(frame)` for each frame and `_alive()` whenever the source proves alive), and releases it in
`_close_source()`. The base runs those on its own thread and keeps the promises every live driver makes:

- Queue: at most `queue_size` frames wait for `read()`. When it is full the OLDEST frame is dropped and counted
  in ``counters["overflow"]``: a consumer that falls behind gets the newest data, never a growing lag.
- Hand-off: a deque under a plain lock; a consumer blocked in `read()` waits on a lock of its own, which the
  reader releases after leaving the deque's lock: one wake-up per frame. (A `threading.Condition` notified
  under its lock wakes the consumer into that lock, still held by the reader: a second wake-up, and Python
  code around both.)
- `read(timeout_s)` returns the next frame, or None after `timeout_s` (None waits forever); after `close()` it
  raises `EndOfStream` once the queue is empty.
- Watchdog: no sign of life for `watchdog_ms` counts one ``counters["watchdog"]`` (once per silence) and calls
  `_on_silence()`, by default a reconnect; while the silence lasts, further reconnects follow with exponential
  backoff from `backoff_min_s` up to `backoff_max_s`.
- Errors: an `OSError` or `DriverError` from `_poll` closes the source and reopens it with the same backoff;
  each reopening counts one ``counters["reconnects"]``. The last error is kept in `last_error`. A failure of
  the first `_open()` (in the constructor, on the caller's thread) is raised as a `DriverError`.
- `close()` stops and joins the thread and closes the source; it is safe to call twice.
"""

from __future__ import annotations

import socket
import threading
import time
from abc import abstractmethod
from collections import deque

from livelaban.drivers.base import Driver, bad_setting

from livelaban.capture.frame import Frame
from livelaban.errors import DriverError, EndOfStream


class LiveDriver(Driver):
    """A `Driver` whose frames arrive on a reader thread (see the module docstring for the policies)."""

    poll_s = 0.05  # longest wait inside one `_poll`, so that stop, watchdog and ticks stay responsive

    def __init__(
        self,
        *,
        queue_size: int = 256,
        watchdog_ms: float = 1000.0,
        backoff_min_s: float = 0.05,
        backoff_max_s: float = 2.0,
        thread_name: str = "livelaban-live",
    ) -> None:
        super().__init__()
        if queue_size < 1:
            raise bad_setting(self.scheme, f"queue must hold at least 1 frame, got {queue_size!r}")
        if not watchdog_ms > 0:
            raise bad_setting(self.scheme, f"watchdog_ms must be > 0, got {watchdog_ms!r}")
        if not 0 < backoff_min_s <= backoff_max_s:
            raise bad_setting(self.scheme, f"backoff must satisfy 0 < min <= max, got {backoff_min_s!r}, {backoff_max_s!r}"
            )
        self.queue_size, self.watchdog_ms = int(queue_size), float(watchdog_ms)
        self.backoff_min_s, self.backoff_max_s = float(backoff_min_s), float(backoff_max_s)
        self.counters.update({"overflow": 0, "watchdog": 0})
        self.last_error: str | None = None
        self._thread_name = thread_name
        self._queue: deque[Frame] = deque()
        self._mutex = threading.Lock()  # guards _queue, _waiters, _closed and the frame counters
        self._waiters: deque[threading.Lock] = deque()  # one held lock per consumer blocked in read()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._source_open = False
        self._last_alive_s = time.monotonic()
        self._silent = False

    # ------------------------------------------------------------------------------------ subclass hooks

    @abstractmethod
    def _open(self) -> None:
        """Open the source (sockets, device); raise OSError or DriverError when it cannot be opened."""

    @abstractmethod
    def _poll(self, timeout_s: float) -> None:
        """Wait at most `timeout_s` for input and handle all that arrived."""

    @abstractmethod
    def _close_source(self) -> None:
        """Release the source; must not raise."""

    def _tick(self, now_s: float) -> None:
        """Called after every poll on the reader thread (keep-alives, periodic re-joins)."""

    def _on_silence(self, silent_s: float) -> None:
        """The source has been silent for `silent_s`: by default close and reopen it."""
        self._reopen()

    # --------------------------------------------------------------------------------- for subclasses

    def start(self) -> None:
        """Open the source on the caller's thread (errors raise here), then start the reader thread."""
        try:
            self._open()
        except OSError as exc:
            self._close_source()
            raise DriverError(f"{self.scheme}: cannot open: {exc}") from exc
        except DriverError:
            self._close_source()
            raise
        self._source_open = True
        self._last_alive_s = time.monotonic()
        self._thread = threading.Thread(target=self._run, name=self._thread_name, daemon=True)
        self._thread.start()

    def _alive(self, now_s: float | None = None) -> None:
        """The source showed life (a valid frame arrived); re-arms the watchdog."""
        self._last_alive_s = time.monotonic() if now_s is None else now_s
        self._silent = False

    def _deliver(self, frame: Frame) -> None:
        """Queue one frame for `read()`; a full queue drops its oldest frame (counted as overflow)."""
        with self._mutex:
            if len(self._queue) >= self.queue_size:
                self._queue.popleft()
                self.counters["overflow"] += 1
            self._queue.append(frame)
            self.counters["frames"] += 1
            waiter = self._waiters.popleft() if self._waiters else None
        if waiter is not None:
            waiter.release()

    @property
    def silent(self) -> bool:
        """True while the watchdog considers the source silent."""
        return self._silent

    def _reopen(self) -> None:
        self._close_source()
        self._source_open = False
        self.counters["reconnects"] += 1
        try:
            self._open()
            self._source_open = True
        except (OSError, DriverError) as exc:
            self.last_error = f"reopen failed: {exc}"
            self._close_source()

    # ------------------------------------------------------------------------------------ the thread

    def _run(self) -> None:
        backoff = self.backoff_min_s
        next_retry = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if not self._source_open:
                if now < next_retry:
                    self._stop.wait(min(next_retry - now, self.poll_s))
                    continue
                self._reopen()
                if not self._source_open:
                    next_retry = time.monotonic() + backoff
                    backoff = min(2 * backoff, self.backoff_max_s)
                continue
            try:
                self._poll(self.poll_s)
                self._tick(time.monotonic())
            except (OSError, DriverError) as exc:
                if self._stop.is_set():
                    break
                self.last_error = f"{type(exc).__name__}: {exc}"
                self._close_source()
                self._source_open = False
                next_retry = time.monotonic() + backoff
                backoff = min(2 * backoff, self.backoff_max_s)
                continue
            except Exception as exc:  # a bug must not kill the stream: keep it visible and go on
                self.last_error = f"{type(exc).__name__}: {exc}"
                self.counters["errors"] = self.counters.get("errors", 0) + 1
                self._stop.wait(backoff)
                continue
            now = time.monotonic()
            silent_s = now - self._last_alive_s
            if silent_s * 1000.0 >= self.watchdog_ms:
                if not self._silent:
                    self._silent = True
                    self.counters["watchdog"] += 1
                    backoff = self.backoff_min_s
                    next_retry = now
                if now >= next_retry:
                    self._on_silence(silent_s)
                    next_retry = time.monotonic() + backoff
                    backoff = min(2 * backoff, self.backoff_max_s)
            elif not self._silent:
                backoff = self.backoff_min_s

    # ----------------------------------------------------------------------------------- the consumer

    def read(self, timeout_s: float | None = None) -> Frame | None:
        deadline = None if timeout_s is None else time.monotonic() + max(0.0, timeout_s)
        while True:
            with self._mutex:
                if self._queue:
                    return self._queue.popleft()
                if self._closed:
                    raise EndOfStream(f"{self.scheme}: the driver is closed")
                left = self.poll_s if deadline is None else deadline - time.monotonic()
                if left <= 0.0:
                    return None
                waiter = threading.Lock()
                waiter.acquire()
                self._waiters.append(waiter)
            if not waiter.acquire(timeout=left):
                with self._mutex:
                    if waiter in self._waiters:  # not released: no frame came (else the loop finds it)
                        self._waiters.remove(waiter)

    def close(self) -> None:
        if self._closed:
            return
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=5.0)
        self._close_source()
        self._source_open = False
        with self._mutex:
            self._closed = True
            waiters, self._waiters = list(self._waiters), deque()
        for waiter in waiters:
            waiter.release()


def close_sockets(*sockets: socket.socket | None) -> None:
    """Close each socket that is not None; an error on closing is ignored (`_close_source` must not raise)."""
    for sock in sockets:
        if sock is not None:
            try:
                sock.close()
            except OSError:
                pass
