"""A run's final boundaries and segments as one document, JSON or CSV: what `livelaban segment` writes and
what `livelaban batch` writes per file (one function, so the two never differ)."""

from __future__ import annotations

import csv
import io
import json
from dataclasses import asdict

from livelaban.output.events import Boundary, Phrase, Segment


def event_record(e) -> dict:
    """One event as `livelaban run` sends it, with `kind`, `frame`, `t_s`, `decided_at` and `status`
    (a segment: its start, final, with its end and Effort); NaN becomes null."""
    if isinstance(e, Boundary):
        d = {"kind": "boundary", **asdict(e)}
    elif isinstance(e, Phrase):
        d = {"kind": "phrase", **asdict(e)}
    else:
        d = {"kind": "segment", "frame": e.start, "t_s": e.t_start_s, "decided_at": e.decided_at,
             "status": "final", **asdict(e), "effort": [None if x != x else x for x in e.effort]}
    return {k: (None if isinstance(v, float) and v != v else v) for k, v in d.items()}


def write_events(events: list, out, fmt: str, *, all_events: bool = False) -> None:
    """The final boundaries and the segments of `events` to the text stream `out`, as "json" or "csv";
    with `all_events`, every boundary (provisional, final, retracted) and segment in the order sent."""
    finals = [e for e in events if isinstance(e, Boundary) and (all_events or e.status == "final")]
    segments = [e for e in events if isinstance(e, Segment)]
    if fmt == "json":
        def clean(d):
            return {k: (None if isinstance(v, float) and v != v else v) for k, v in d.items()}

        if all_events:
            doc: dict = {"events": [event_record(e) for e in events if isinstance(e, (Boundary, Segment, Phrase))]}
        else:
            phrases = [e for e in events if isinstance(e, Phrase) and e.status == "final"]
            doc = {
                "boundaries": [clean(asdict(b)) for b in finals],
                "segments": [clean({**asdict(s), "effort": [None if x != x else x for x in s.effort]})
                             for s in segments],
                "phrases": [{"frame": p.frame, "t_s": p.t_s, "decided_at": p.decided_at, "strength": p.strength,
                             "performer": p.performer, "index": p.index} for p in phrases],
            }
        json.dump(doc, out, indent=1)
        out.write("\n")
        return
    w = csv.writer(out)
    status = ["status"] if all_events else []  # --all-events: one more column, the rows in the order sent
    w.writerow(["kind", "performer", "frame", "t_s", "strength", "decided_at", "end_frame", "t_end_s",
                "space", "time", "weight", "flow", *status])

    def row(e) -> list:
        if isinstance(e, (Boundary, Phrase)):
            kind = "boundary" if isinstance(e, Boundary) else "phrase"
            return [kind, e.performer, e.frame, f"{e.t_s:.4f}", f"{e.strength:.4f}", e.decided_at,
                    "", "", "", "", "", "", *([e.status] if all_events else [])]
        return ["segment", e.performer, e.start, f"{e.t_start_s:.4f}", "", e.decided_at, e.end,
                f"{e.t_end_s:.4f}", *(f"{x:.4f}" for x in e.effort), *(["final"] if all_events else [])]

    ordered = [e for e in events if isinstance(e, (Boundary, Segment, Phrase))] if all_events else [*finals, *segments]
    for e in ordered:
        w.writerow(row(e))


def events_text(events: list, fmt: str = "json") -> str:
    """`write_events` into a string (CSV rows end in CRLF, as the csv module writes them to a file)."""
    buf = io.StringIO(newline="")
    write_events(events, buf, fmt)
    return buf.getvalue()
