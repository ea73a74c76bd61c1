"""Helpers the live drivers' tests share: read frames with a deadline, wait for a condition, send from another host."""

import socket
import time

import pytest


def read_frames(driver, n: int, timeout_s: float = 5.0) -> list:
    """Up to `n` frames read from `driver` within `timeout_s` (fewer if they do not come)."""
    out = []
    t_end = time.monotonic() + timeout_s
    while len(out) < n and time.monotonic() < t_end:
        frame = driver.read(0.05)
        if frame is not None:
            out.append(frame)
    return out


def wait_until(condition, timeout_s: float = 3.0) -> bool:
    """Poll `condition()` every 10 ms until it holds or `timeout_s` passes; its last value."""
    t_end = time.monotonic() + timeout_s
    while not condition() and time.monotonic() < t_end:
        time.sleep(0.01)
    return condition()


def second_host_socket() -> socket.socket:
    """A UDP socket on 127.0.0.2: another host than the peers' 127.0.0.1, as a driver sees it (skips where the
    loopback has no second address)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.bind(("127.0.0.2", 0))
    except OSError as exc:
        sock.close()
        pytest.skip(f"cannot bind 127.0.0.2 (loopback has no second address here): {exc}")
    return sock
