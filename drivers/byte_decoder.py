"""What the tracker byte decoders (`fob_protocol.FobDecoder`, `polhemus_stream.PolhemusDecoder`) share.

Bytes arrive in any split; a decoder holds the tail that does not yet make a record, and resynchronises after
garbage. The policy: it is *trusted* while in sync; every byte it skips counts in ``garbage_bytes``; losing
sync from a trusted position counts one ``malformed`` (its reason kept in `last_error`); after garbage, a
record is accepted only once the start of the next one confirms where it ends (the subclass's check), and a
record accepted makes the decoder trusted again.
"""

from __future__ import annotations


class ByteDecoder:
    """The held bytes, the counters and the resynchronisation state of a tracker byte decoder."""

    COUNTERS: tuple[str, ...] = ("records", "malformed", "garbage_bytes")

    def __init__(self) -> None:
        self.counters: dict[str, int] = {}
        self.reset()

    def reset(self) -> None:
        self._buf = bytearray()
        self._trusted = True
        self.counters.clear()
        self.counters.update(dict.fromkeys(self.COUNTERS, 0))
        self.last_error: str | None = None

    @property
    def pending(self) -> int:
        """Bytes held waiting for the rest of a record."""
        return len(self._buf)

    def discard(self) -> None:
        """Drop the bytes held (the port was flushed or reopened); the counters stay."""
        self._buf.clear()
        self._trusted = True

    def _skip(self, reason: object, n_bytes: int = 1) -> None:
        """Skip `n_bytes` of a broken record or garbage; losing sync from a trusted position counts one malformed."""
        self.counters["garbage_bytes"] += n_bytes
        if self._trusted:
            self.counters["malformed"] += 1
            self.last_error = str(reason)
        self._trusted = False
