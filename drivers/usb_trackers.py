"""Magnetic trackers on USB: ``usb://polhemus-liberty|polhemus-patriot|trakstar?option=value&...``.

The device is found by vendor and product id, its configuration set, interface 0 claimed, and the same
sessions as the serial driver (`drivers/serial_trackers.py`) speak to it over the bulk endpoints:

| target | vendor:product | bulk OUT | bulk IN | session |
|---|---|---|---|---|
| ``polhemus-liberty`` | 0f44:ff20 (Liberty v2 after its firmware load; ff21 before) | 0x04 | 0x88 | Polhemus |
| ``polhemus-patriot`` | 0f44:ef20 | 0x04 | 0x88 | Polhemus |
| ``trakstar`` | 04b4:1005 (Ascension 3D Guidance trakSTAR) | 0x02 | 0x86 | Flock commands |

The trakSTAR takes the Flock's command set (sensor n addressed as ``0xF1 + n``, POINT 0x42, position/angles
0x59, examine 0x4F, change 0x50) and sends the same 7-bit phased words, ``((hi << 7) | (lo & 0x7F)) << 2``.

A device that is not there is a `DriverError` at open that names it. One that disappears while running makes
the bulk read fail; the reader thread then closes it and looks for it again with backoff, each attempt
counted in ``counters["reconnects"]``; when it is back, it is configured again and frames resume.
"""

from __future__ import annotations

import time

from livelaban.drivers.base import Option, at_least, bad_setting, optional_import
from livelaban.drivers.serial_trackers import (
    COMMON_OPTIONS,
    TrackerDriver,
    make_session,
)

from livelaban.errors import DriverError

TARGETS = {
    # target: (label, vendor, product, bulk OUT, bulk IN, session device)
    "polhemus-liberty": ("Polhemus Liberty", 0x0F44, 0xFF20, 0x04, 0x88, "polhemus"),
    "polhemus-patriot": ("Polhemus Patriot", 0x0F44, 0xEF20, 0x04, 0x88, "polhemus"),
    "trakstar": ("Ascension trakSTAR", 0x04B4, 0x1005, 0x02, 0x86, "trakstar"),
}
READ_BYTES = 4096
INTERFACE = 0


class UsbLink:
    """A claimed USB device as a session's link: bulk OUT writes, bulk IN reads."""

    def __init__(self, dev, ep_out: int, ep_in: int) -> None:
        import usb.core

        self._timeout = usb.core.USBTimeoutError
        self.dev, self.ep_out, self.ep_in = dev, ep_out, ep_in

    def write(self, data: bytes) -> None:
        self.dev.write(self.ep_out, data, 1000)

    def read(self, timeout_s: float) -> bytes:
        try:
            return bytes(self.dev.read(self.ep_in, READ_BYTES, max(1, int(timeout_s * 1000))))
        except self._timeout:
            return b""

    def read_exact(self, n: int, timeout_s: float) -> bytes:
        deadline = time.monotonic() + timeout_s
        out = bytearray()
        while len(out) < n and time.monotonic() < deadline:
            out += self.read(deadline - time.monotonic())
        return bytes(out)

    def discard_input(self, settle_s: float) -> None:
        time.sleep(settle_s)
        for _ in range(64):  # drain what the device had queued (bounded: a streaming device never stops)
            if not self.read(0.001):
                break

    def close(self) -> None:
        import usb.core
        import usb.util

        try:
            usb.util.release_interface(self.dev, INTERFACE)
        except (usb.core.USBError, ValueError):
            pass
        usb.util.dispose_resources(self.dev)


class UsbTrackerDriver(TrackerDriver):
    """Polhemus Liberty/Patriot or Ascension trakSTAR over USB bulk transfers (`docs/drivers.md`, usb).

    `backend` is a pyusb backend (default: pyusb's choice, libusb 1.0); the tests pass one that plays the device.
    """

    scheme = "usb"
    summary = "magnetic trackers on USB: Polhemus Liberty/Patriot, Ascension trakSTAR"
    options = {
        "index": Option(at_least(0), 0, "which device when several of the same kind are plugged in (0 = the first)"),
        **{k: v for k, v in COMMON_OPTIONS.items() if k != "model"},
    }

    def __init__(self, target: str = "", *, backend=None, **opts) -> None:
        o = self.option_values(opts)
        kind = target.strip().strip("/").lower()
        if kind not in TARGETS:
            raise bad_setting('usb', f"unknown device {target!r}; known: {sorted(TARGETS)}")
        self.kind = kind
        self.label, self.vendor, self.product, self.ep_out, self.ep_in, device = TARGETS[kind]
        self.index, self.backend = int(o["index"]), backend
        o["model"] = "liberty"
        session = make_session(device, o, f"usb://{kind}")
        super().__init__(session, queue=o["queue"], watchdog_ms=o["watchdog_ms"], thread_name="livelaban-usb")
        self.start()

    def _connect(self) -> UsbLink:
        core = optional_import("usb.core", "pyusb", None, "the usb driver")
        util = optional_import("usb.util", "pyusb", None, "the usb driver")
        ident = f"{self.label} ({self.vendor:04x}:{self.product:04x})"
        try:
            devs = list(core.find(find_all=True, idVendor=self.vendor, idProduct=self.product,
                                  backend=self.backend))
        except core.NoBackendError as exc:
            raise DriverError(f"usb: no USB backend (install libusb-1.0) to look for the {ident}: {exc}") from exc
        if len(devs) <= self.index:
            raise DriverError(
                f"no {ident} found" + (f" at index {self.index} ({len(devs)} found)" if devs else "")
                + ": is it plugged in and switched on, and may this user open it (udev rule)?"
            )
        dev = devs[self.index]
        try:
            try:
                if dev.is_kernel_driver_active(INTERFACE):
                    dev.detach_kernel_driver(INTERFACE)
            except NotImplementedError:
                pass
            dev.set_configuration()
            util.claim_interface(dev, INTERFACE)
        except core.USBError as exc:
            util.dispose_resources(dev)
            raise DriverError(f"usb: cannot claim the {ident}: {exc}") from exc
        return UsbLink(dev, self.ep_out, self.ep_in)
