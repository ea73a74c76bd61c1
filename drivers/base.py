"""The driver interface and the URL registry.

A driver is opened from a URL, ``scheme:target?option=value&...`` (``replay:replay/demo.c3d?speed=1``,
``natnet://239.255.42.99:1511``). The scheme picks the class from the ``livelaban.drivers`` entry points,
as pyserial picks a backend from its URL; an unknown scheme or option is an error that names it.
"""

from __future__ import annotations

import importlib.metadata
import ipaddress
import math
import socket
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any, ClassVar
from urllib.parse import parse_qsl, unquote

from livelaban.capture.frame import Frame, StreamInfo
from livelaban.errors import ConfigError, DriverError, EndOfStream, LivelabanError

ENTRY_POINT_GROUP = "livelaban.drivers"


@dataclass(frozen=True)
class Option:
    """One URL option of a driver: how to parse it, its default, and one line of help."""

    parse: Callable[[str], Any]
    default: Any
    help: str


def bad_setting(where: str, problem: str) -> ConfigError:
    """The one error of every driver parameter check: a `ConfigError` saying where (a scheme, a decoder) and what.

    Examples:
        >>> raise bad_setting("polhemus", "model must be one of ('liberty', 'fastrak'), got 'x'")
        Traceback (most recent call last):
        ...
        livelaban.errors.ConfigError: polhemus: model must be one of ('liberty', 'fastrak'), got 'x'
    """
    return ConfigError(f"{where}: {problem}")


def optional_import(module: str, package: str, extra: str | None, purpose: str) -> Any:
    """`importlib.import_module(module)`, imported late as drivers import their hardware or file libraries; an
    `ImportError` becomes a `LivelabanError` naming what to install: the extra (``livelaban[EXTRA]``), else the
    package itself (a dependency that went missing).

    Examples:
        >>> optional_import("no_such_module_here", "nosuch", "pcap", "reading captures")
        Traceback (most recent call last):
        ...
        livelaban.errors.LivelabanError: reading captures needs nosuch: pip install 'livelaban[pcap]' (No module named 'no_such_module_here')
    """
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        how = f"pip install 'livelaban[{extra}]'" if extra else f"pip install {package}"
        raise LivelabanError(f"{purpose} needs {package}: {how} ({exc})") from exc


# URL option parsers: text in, value out, a `ValueError` that shows the text otherwise (`Driver.parse_options`
# prefixes it with the scheme and the option's name).


def parse_bool(text: str) -> bool:
    """URL booleans: 1/0, true/false, yes/no, on/off."""
    low = text.strip().lower()
    if low in ("1", "true", "yes", "on"):
        return True
    if low in ("0", "false", "no", "off", ""):
        return False
    raise ValueError(f"not a boolean: {text!r}")


def choice(*values: str) -> Callable[[str], str]:
    """A parser taking one of `values` (lower-case), case and surrounding spaces ignored.

    Examples:
        >>> choice("tcp", "udp")(" UDP")
        'udp'
    """

    def parse(text: str) -> str:
        low = text.strip().lower()
        if low not in values:
            raise ValueError(f"must be one of {values}, got {text!r}")
        return low

    return parse


def positive(text: str) -> float:
    """A finite number > 0."""
    value = float(text)
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"must be a finite number > 0, got {text!r}")
    return value


def non_negative(text: str) -> float:
    """A finite number >= 0."""
    value = float(text)
    if not (math.isfinite(value) and value >= 0):
        raise ValueError(f"must be a finite number >= 0, got {text!r}")
    return value


def int_in(lo: int, hi: int | None = None) -> Callable[[str], int]:
    """A parser taking a whole number in ``lo..hi`` (``>= lo`` when `hi` is None).

    Examples:
        >>> int_in(1, 16)("4"), at_least(1)("256")
        (4, 256)
    """

    def parse(text: str) -> int:
        value = int(text)
        if value < lo or (hi is not None and value > hi):
            bounds = f">= {lo}" if hi is None else f"in {lo}..{hi}"
            raise ValueError(f"must be {bounds}, got {text!r}")
        return value

    return parse


def at_least(n: int) -> Callable[[str], int]:
    """A parser taking a whole number >= `n` (a queue of at least one frame: ``at_least(1)``)."""
    return int_in(n)


def port(*, allow_zero: bool = False, lowest: int = 1) -> Callable[[str], int]:
    """A parser taking a TCP/UDP port ``lowest..65535``, or 0 (any free port) when `allow_zero`.

    Examples:
        >>> port(allow_zero=True)("0"), port()("1510")
        (0, 1510)
    """

    def parse(text: str) -> int:
        value = int(text)
        if not (lowest <= value <= 65535 or (allow_zero and value == 0)):
            free = "0 (any free port) or " if allow_zero else ""
            raise ValueError(f"must be a port number, {free}{lowest}..65535, got {text!r}")
        return value

    return parse


def ipv4(text: str) -> str:
    """A dotted IPv4 address, as `ipaddress` writes it."""
    try:
        return str(ipaddress.IPv4Address(text.strip()))
    except ValueError:
        raise ValueError(f"not an IPv4 address: {text!r}") from None


class AllowList:
    """The ``allow=`` option of the listening drivers: the hosts whose datagrams are taken (the rest are counted as
    ``foreign`` and dropped). Items, comma-separated: IPv4 addresses, networks (``10.0.0.0/24``) or host names,
    resolved to all their IPv4 addresses when the driver opens (`resolve`).

    Examples:
        >>> allow = AllowList.parse("127.0.0.1, 10.1.0.0/16").resolve("osc")
        >>> "127.0.0.1" in allow, "10.1.2.3" in allow, "10.2.0.1" in allow
        (True, True, False)
    """

    def __init__(self, items: tuple[str, ...]) -> None:
        self.items = items
        self._hosts: frozenset[str] = frozenset()
        self._networks: tuple[ipaddress.IPv4Network, ...] = ()

    @classmethod
    def parse(cls, text: str) -> AllowList:
        items = tuple(t.strip() for t in text.split(",") if t.strip())
        if not items:
            raise ValueError("names no host")
        for item in items:
            if "/" in item:
                try:
                    ipaddress.IPv4Network(item, strict=False)
                except ValueError:
                    raise ValueError(f"not an IPv4 network: {item!r}") from None
            elif not all(part.isalnum() or part == "" for part in item.replace("-", "").replace("_", "").split(".")):
                raise ValueError(f"not a host name or IPv4 address: {item!r}")
        return cls(items)

    def resolve(self, scheme: str) -> AllowList:
        """Resolve the host names (a name that does not resolve is a `DriverError`); returns self."""
        hosts, networks = set(), []
        for item in self.items:
            if "/" in item:
                networks.append(ipaddress.IPv4Network(item, strict=False))
                continue
            try:
                hosts.update(info[4][0] for info in socket.getaddrinfo(item, None, socket.AF_INET))
            except OSError as exc:
                raise DriverError(f"{scheme}: allow={item!r} does not resolve: {exc}") from None
        self._hosts, self._networks = frozenset(hosts), tuple(networks)
        return self

    def __contains__(self, host: str) -> bool:
        if host in self._hosts:
            return True
        if not self._networks:
            return False
        address = ipaddress.IPv4Address(host)
        return any(address in net for net in self._networks)

    def __str__(self) -> str:  # the option's text: `Driver.check_options` parses it again
        return ",".join(self.items)

    def __repr__(self) -> str:
        return f"AllowList({str(self)!r})"


ALLOW_HELP = "take datagrams only from these hosts (names, IPv4 addresses, networks a.b.c.d/n; comma-separated)"


class Driver(ABC):
    """A source of `Frame`s: iterate it, or call `read()` with a timeout; `close()` it when done.

    Subclasses set `scheme`, `summary` and `options`, and fill `self.streams` (performer id → `StreamInfo`)
    before the first frame of that performer is returned. `counters` counts frames, dropped frames (gaps in
    the sender's numbering), malformed packets and reconnects, for the status line.
    """

    scheme: ClassVar[str] = ""
    summary: ClassVar[str] = ""
    options: ClassVar[dict[str, Option]] = {}

    def __init__(self) -> None:
        self.streams: dict[str, StreamInfo] = {}
        self.counters: dict[str, int] = {"frames": 0, "dropped": 0, "malformed": 0, "reconnects": 0}
        self._closed = False

    @classmethod
    def parse_options(cls, given: dict[str, str]) -> dict[str, Any]:
        """Apply defaults and parse the URL's options; an unknown or malformed option raises `ConfigError`."""
        cls._refuse_unknown(given)
        out = {}
        for name, opt in cls.options.items():
            if name in given and given[name] != "":
                out[name] = cls._parse_option(name, given[name])
            else:
                out[name] = opt.default
        return out

    @classmethod
    def option_values(cls, given: dict[str, Any]) -> dict[str, Any]:
        """Keyword arguments of a constructor (values as `parse_options` gives them) with the defaults of the
        options not given; an unknown name raises `ConfigError`."""
        cls._refuse_unknown(given)
        return {name: given.get(name, opt.default) for name, opt in cls.options.items()}

    @classmethod
    def check_options(cls, given: dict[str, Any]) -> dict[str, Any]:
        """Constructor arguments checked as their URL text would be: ``str(value)`` parsed, None kept as None
        (so that a driver built directly refuses what its URL would refuse); a bad value raises `ConfigError`."""
        return {name: None if value is None else cls._parse_option(name, str(value), value)
                for name, value in given.items()}

    @classmethod
    def _refuse_unknown(cls, given: dict[str, Any]) -> None:
        unknown = sorted(set(given) - set(cls.options))
        if unknown:
            raise bad_setting(cls.scheme, f"unknown option {unknown[0]!r}; known options: {sorted(cls.options)}")

    @classmethod
    def _parse_option(cls, name: str, text: str, given: Any = None) -> Any:
        """Option `name` parsed from `text`; the error shows `given` (the value passed), else the text."""
        try:
            return cls.options[name].parse(text)
        except (TypeError, ValueError) as exc:
            shown = text if given is None else given
            raise bad_setting(cls.scheme, f"option {name}={shown!r}: {exc}") from None

    @abstractmethod
    def read(self, timeout_s: float | None = None) -> Frame | None:
        """The next frame; None if none arrived within `timeout_s`; raises `EndOfStream` at the end."""

    def __iter__(self) -> Iterator[Frame]:
        while True:
            try:
                frame = self.read(None)
            except EndOfStream:
                return
            if frame is not None:
                yield frame

    def close(self) -> None:
        """Release the source; safe to call twice."""
        self._closed = True

    def __enter__(self) -> Driver:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def parse_url(url: str) -> tuple[str, str, dict[str, str]]:
    """Split ``scheme:target?k=v&...`` (or ``scheme://target?...``) into its scheme, target and options."""
    if ":" not in url:
        raise ConfigError(f"not a driver URL (no scheme): {url!r}; expected e.g. 'replay:take.c3d'")
    scheme, rest = url.split(":", 1)
    scheme = scheme.strip().lower()
    if not scheme.isidentifier():
        raise ConfigError(f"not a driver URL (bad scheme {scheme!r}): {url!r}")
    if rest.startswith("//"):
        rest = rest[2:]
    target, _, query = rest.partition("?")
    options: dict[str, str] = {}
    for key, value in parse_qsl(query, keep_blank_values=True, strict_parsing=False):
        if key in options:
            raise ConfigError(f"option {key!r} given twice in {url!r}")
        options[key] = value
    return scheme, unquote(target), options


def installed_drivers() -> dict[str, importlib.metadata.EntryPoint]:
    """Scheme → entry point for every installed driver."""
    eps = importlib.metadata.entry_points(group=ENTRY_POINT_GROUP)
    return {ep.name: ep for ep in sorted(eps, key=lambda e: e.name)}


def driver_class(scheme: str) -> type[Driver]:
    """Load the class registered for `scheme`, or raise `DriverError` naming the installed schemes."""
    eps = installed_drivers()
    if scheme not in eps:
        raise ConfigError(f"unknown driver scheme {scheme!r}; installed: {sorted(eps)}")
    try:
        cls = eps[scheme].load()
    except ImportError as exc:
        raise DriverError(f"driver {scheme!r} is installed but cannot be imported: {exc}") from exc
    if not (isinstance(cls, type) and issubclass(cls, Driver)):
        raise DriverError(f"entry point {scheme!r} does not name a Driver class: {cls!r}")
    return cls


def open_driver(url: str) -> Driver:
    """Open the driver that `url`'s scheme names, passing it the target and the parsed options."""
    scheme, target, given = parse_url(url)
    cls = driver_class(scheme)
    return cls(target, **cls.parse_options(given))
