"""livelaban: real-time motion-capture segmentation with LMA Effort (Bouchard & Badler 2007)."""

from livelaban.capture.frame import Frame, Recording, StreamInfo
from livelaban.errors import (
    BadFrame,
    ConfigError,
    DriverError,
    EndOfStream,
    FormatError,
    LivelabanError,
    MarkerMapError,
    ModelError,
)

__version__ = "0.1.0"

__all__ = [
    "BadFrame",
    "ConfigError",
    "DriverError",
    "EndOfStream",
    "FormatError",
    "Frame",
    "LivelabanError",
    "MarkerMapError",
    "ModelError",
    "Recording",
    "StreamInfo",
    "__version__",
]
