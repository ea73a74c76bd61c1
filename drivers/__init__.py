"""Drivers: one adapter per capture protocol or file format, each yielding `Frame`s (installed as livelaban.drivers)."""

from livelaban.drivers.base import (
    Driver,
    Option,
    installed_drivers,
    open_driver,
    parse_url,
)

__all__ = ["Driver", "Option", "installed_drivers", "open_driver", "parse_url"]
