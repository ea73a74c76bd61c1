import threading
import time

import numpy as np
import pytest
from livelaban.drivers.base import Driver, Option, parse_url
from livelaban.drivers.live import LiveDriver

from livelaban.capture.frame import Frame
from livelaban.errors import ConfigError, EndOfStream


def test_parse_url_forms():
    assert parse_url("replay:replay/demo.c3d?speed=4&loop=1") == (
        "replay",
        "replay/demo.c3d",
        {"speed": "4", "loop": "1"},
    )
    assert parse_url("natnet://239.255.42.99:1511") == ("natnet", "239.255.42.99:1511", {})
    assert parse_url("REPLAY:a%20b.trc") == ("replay", "a b.trc", {})


@pytest.mark.parametrize("url", ["demo.c3d", "3x:foo", "replay:x?speed=1&speed=2"])
def test_parse_url_rejects(url):
    with pytest.raises(ConfigError):
        parse_url(url)


class _Counting(Driver):
    scheme = "counting"
    options = {"n": Option(int, 3, "frames"), "speed": Option(float, 1.0, "speed")}


def test_parse_options_defaults_types_and_unknown():
    assert _Counting.parse_options({}) == {"n": 3, "speed": 1.0}
    assert _Counting.parse_options({"n": "7"}) == {"n": 7, "speed": 1.0}
    with pytest.raises(ConfigError, match="unknown option 'bogus'.*known options"):
        _Counting.parse_options({"bogus": "1"})
    with pytest.raises(ConfigError, match="option n='x'"):
        _Counting.parse_options({"n": "x"})


def test_unknown_scheme_names_installed():
    from livelaban.drivers.base import open_driver

    with pytest.raises(ConfigError, match="unknown driver scheme 'nosuch'"):
        open_driver("nosuch:thing")


def test_doctests():
    import doctest

    import livelaban.drivers.base as base

    result = doctest.testmod(base)
    assert result.attempted >= 3 and result.failed == 0


def test_choice_lowers_and_names_the_choices_and_the_bad_value():
    from livelaban.drivers.base import choice

    parse = choice("tcp", "udp")
    assert [parse(t) for t in ("tcp", " UDP ", "Tcp")] == ["tcp", "udp", "tcp"]
    for bad in ("", "tcpx", "t cp", "udp6"):
        with pytest.raises(ValueError) as info:
            parse(bad)
        assert "('tcp', 'udp')" in str(info.value) and repr(bad) in str(info.value)


@pytest.mark.parametrize("text, value", [("1", 1.0), ("0.25", 0.25), (" 1e3 ", 1000.0), ("5e-324", 5e-324)])
def test_positive_accepts_finite_numbers_above_zero(text, value):
    from livelaban.drivers.base import positive

    assert positive(text) == value


@pytest.mark.parametrize("text", ["0", "-0.0", "-1", "nan", "inf", "-inf", "1e999"])
def test_positive_refuses_and_shows_the_text(text):
    from livelaban.drivers.base import positive

    with pytest.raises(ValueError, match=f"must be a finite number > 0, got '{text}'"):
        positive(text)


@pytest.mark.parametrize("text", ["x", "", "1,5"])
def test_positive_refuses_what_is_not_a_number(text):
    from livelaban.drivers.base import positive

    with pytest.raises(ValueError, match="could not convert"):
        positive(text)


def test_non_negative_takes_zero_and_refuses_below_and_non_finite():
    from livelaban.drivers.base import non_negative

    assert [non_negative(t) for t in ("0", "-0", "2.5", "60")] == [0.0, 0.0, 2.5, 60.0]
    for bad in ("-1e-9", "nan", "inf", "1e400"):
        with pytest.raises(ValueError, match=rf"finite number >= 0, got '{bad}'"):
            non_negative(bad)


def test_int_in_and_at_least_bounds_are_inclusive():
    from livelaban.drivers.base import at_least, int_in

    birds = int_in(1, 16)
    assert (birds("1"), birds("16"), birds(" 7 ")) == (1, 16, 7)
    for bad in ("0", "17", "-3"):
        with pytest.raises(ValueError, match=rf"must be in 1\.\.16, got '{bad}'"):
            birds(bad)
    with pytest.raises(ValueError):  # not a whole number: int()'s own error
        birds("2.5")
    queue = at_least(1)
    assert (queue("1"), queue("1048576")) == (1, 1 << 20)
    with pytest.raises(ValueError, match="must be >= 1, got '0'"):
        queue("0")


def test_port_ranges_with_and_without_zero():
    from livelaban.drivers.base import port

    assert port()("1") == 1 and port()("65535") == 65535
    for bad in ("0", "65536", "-1"):
        with pytest.raises(ValueError, match=rf"port number, 1\.\.65535, got '{bad}'"):
            port()(bad)
    assert port(allow_zero=True)("0") == 0
    rt = port(allow_zero=True, lowest=1023)  # QTM's RT protocol: 0 or 1023..65535
    assert (rt("0"), rt("1023"), rt("22224")) == (0, 1023, 22224)
    with pytest.raises(ValueError, match=r"0 \(any free port\) or 1023\.\.65535, got '1022'"):
        rt("1022")
    with pytest.raises(ValueError, match="got '70000'"):
        port(allow_zero=True)("70000")


def test_ipv4_normalises_and_refuses_names_and_ipv6():
    from livelaban.drivers.base import ipv4

    assert ipv4(" 239.255.42.99 ") == "239.255.42.99"
    assert ipv4("0.0.0.0") == "0.0.0.0"
    for bad in ("localhost", "::1", "256.1.1.1", "1.2.3", ""):
        with pytest.raises(ValueError, match=f"not an IPv4 address: {bad!r}"):
            ipv4(bad)


class _Checked(Driver):
    scheme = "checked"
    options = {"queue": Option(int, 256, "frames"), "rate": Option(float, None, "Hz")}


def test_option_values_fill_defaults_and_refuse_unknown_names():
    assert _Checked.option_values({}) == {"queue": 256, "rate": None}
    assert _Checked.option_values({"rate": 30.0}) == {"queue": 256, "rate": 30.0}
    with pytest.raises(ConfigError, match=r"checked: unknown option 'rat'; known options: \['queue', 'rate'\]"):
        _Checked.option_values({"rat": 30.0})


def test_check_options_parses_the_text_of_direct_values_and_keeps_none():
    assert _Checked.check_options({"queue": 8, "rate": None}) == {"queue": 8, "rate": None}
    assert _Checked.check_options({"queue": "9", "rate": 2}) == {"queue": 9, "rate": 2.0}
    with pytest.raises(ConfigError, match=r"checked: option queue=2\.5: invalid literal"):  # shows the value given
        _Checked.check_options({"queue": 2.5})


# ------------------------------------------------------------------------------------- the live hand-off


class _Fed(LiveDriver):
    """A live driver fed by the test through `_deliver` (its source is nothing: `_poll` only waits)."""

    scheme = "fed"

    def __init__(self, queue_size: int) -> None:
        super().__init__(queue_size=queue_size, watchdog_ms=60_000.0)
        self.start()

    def _open(self) -> None:
        pass

    def _poll(self, timeout_s: float) -> None:
        self._stop.wait(timeout_s)

    def _close_source(self) -> None:
        pass


def _frame(k: int) -> Frame:
    return Frame(k, k / 360.0, time.monotonic(), np.zeros((1, 3), np.float32))


def test_live_hand_off_loses_nothing_but_the_counted_oldest():
    """A producer thread racing a consumer through a queue of 8: every frame read or counted as overflow, in
    order, none twice; a consumer blocked in `read()` is woken by the frame, not by its timeout."""
    drv = _Fed(queue_size=8)
    n = 5000

    def produce():
        for k in range(n):
            drv._deliver(_frame(k))
            if k % 64 == 0:
                time.sleep(0.0005)  # let the queue run empty now and then: the consumer then blocks

    producer = threading.Thread(target=produce)
    producer.start()
    got = []
    while len(got) + drv.counters["overflow"] < n:
        frame = drv.read(2.0)
        assert frame is not None, "a frame in the queue must wake the consumer"
        got.append(frame.index)
    producer.join()
    assert got == sorted(set(got)) and len(got) + drv.counters["overflow"] == n == drv.counters["frames"]
    assert got[-1] == n - 1 and drv.counters["overflow"] > 0  # the newest kept; some dropped, oldest first
    t0 = time.monotonic()
    assert drv.read(0.05) is None and 0.04 < time.monotonic() - t0 < 1.0  # nothing: None on time
    blocked = []
    reader = threading.Thread(target=lambda: blocked.append(drv.read(30.0)))
    reader.start()
    time.sleep(0.05)
    t0 = time.monotonic()
    drv._deliver(_frame(n))
    reader.join(5.0)
    assert blocked[0].index == n and time.monotonic() - t0 < 1.0
    closed = []

    def read_until_closed():
        try:
            drv.read(30.0)
        except EndOfStream as exc:
            closed.append(exc)

    reader = threading.Thread(target=read_until_closed)
    reader.start()
    time.sleep(0.05)
    drv.close()
    reader.join(5.0)
    assert closed and not reader.is_alive()  # close() wakes a blocked read(), which ends the stream
    drv.close()
