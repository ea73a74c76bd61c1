"""The one error hierarchy of livelaban (as ruptures/exceptions.py keeps its own)."""


class LivelabanError(Exception):
    """Base of every error livelaban raises on purpose."""


class ConfigError(LivelabanError, ValueError):
    """A setting is unknown, of the wrong type or out of range; the message names its key path."""


class DriverError(LivelabanError, IOError):
    """A driver cannot open, read or decode its source."""


class FormatError(DriverError):
    """A recorded file is empty, truncated, or not the format its extension says."""


class EndOfStream(DriverError):
    """The source has no more frames (a replay reached its end, a device closed)."""


class MarkerMapError(LivelabanError, KeyError):
    """The stream's marker names do not provide the model's points."""

    def __str__(self) -> str:  # KeyError would repr() the message
        return str(self.args[0]) if self.args else ""


class BadFrame(LivelabanError, ValueError):
    """A frame has the wrong shape, dtype or values."""


class ModelError(LivelabanError):
    """An Effort model file is missing, corrupt, or does not fit the features it is given."""


class InvariantError(LivelabanError, RuntimeError):
    """A stage was used against its contract (bins out of order, frames not consecutive): a bug in the caller,
    never bad input. The live loop does not count it as a skipped frame; it ends the run with the error."""
