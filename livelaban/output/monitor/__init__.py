"""The monitor page (`livelaban run --monitor`): the loop's feed, the state as JSON, the web server."""

from livelaban.output.monitor.feed import MonitorFeed
from livelaban.output.monitor.server import MonitorServer, parse_listen

__all__ = ["MonitorFeed", "MonitorServer", "parse_listen"]
