"""Events as text lines (stdout by default) and the status line the CLI prints on stderr."""

from __future__ import annotations

import sys

from livelaban.config import ResampleConfig  # the one source of the defaults
from livelaban.output.events import Boundary, Event, Mark, Phrase, Segment, Status


class PrintSink:
    """Events as text lines on a stream (stdout by default), status ignored (the CLI prints it to stderr)."""

    def __init__(self, stream=None, *, rate_hz: float = ResampleConfig.rate_hz) -> None:
        self.stream = stream if stream is not None else sys.stdout
        self.rate_hz = rate_hz

    def send(self, event: Event) -> None:
        if isinstance(event, Boundary):
            late = event.lag / self.rate_hz
            line = (
                f"boundary {event.status:<11} performer {event.performer}  frame {event.frame:6d}  "
                f"t {event.t_s:8.2f} s  strength {event.strength:7.2f}  decided at {event.decided_at} "
                f"(+{late:.2f} s)"
            )
        elif isinstance(event, Segment):
            eff = " ".join(f"{v:+.2f}" for v in event.effort)
            line = (
                f"segment  performer {event.performer}  frames {event.start}-{event.end}  "
                f"t {event.t_start_s:.2f}-{event.t_end_s:.2f} s  effort (space time weight flow) {eff}"
            )
        elif isinstance(event, Phrase):
            late = event.lag / self.rate_hz
            index = f"  phrase {event.index}" if event.status == "final" else ""
            line = (
                f"phrase   {event.status:<11} performer {event.performer}  frame {event.frame:6d}  "
                f"t {event.t_s:8.2f} s  strength {event.strength:7.2f}  decided at {event.decided_at} "
                f"(+{late:.2f} s){index}"
            )
        elif isinstance(event, Mark):
            line = f"mark     {event.name!r}  t {event.t_s:8.2f} s  after {event.frames} frames"
        elif isinstance(event, Status):
            return
        else:
            line = repr(event)
        print(line, file=self.stream, flush=True)

    def close(self) -> None:
        pass


def status_line(st: Status) -> str:
    return (
        f"status: {st.fps:5.1f} fps  frames {st.frames}  dropped {st.dropped}  malformed {st.malformed}  "
        f"skipped {st.skipped}  latency p99 {st.latency_ms:.2f} ms  performers {st.performers}"
    )
