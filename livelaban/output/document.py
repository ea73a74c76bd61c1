"""A run's final boundaries and segments as one document, JSON or CSV: what `livelaban segment` writes and
what `livelaban batch` writes per file (one function, so the two never differ)."""

from __future__ import annotations

import csv
import io
import json
from dataclasses import asdict

from livelaban.output.events import Boundary, Phrase, Segment


def write_events(events: list, out, fmt: str) -> None:
    """The final boundaries and the segments of `events` to the text stream `out`, as "json" or "csv"."""
    finals = [e for e in events if isinstance(e, Boundary) and e.status == "final"]
    segments = [e for e in events if isinstance(e, Segment)]
    if fmt == "json":
        def clean(d):
            return {k: (None if isinstance(v, float) and v != v else v) for k, v in d.items()}

        phrases = [e for e in events if isinstance(e, Phrase) and e.status == "final"]
        doc = {
            "boundaries": [clean(asdict(b)) for b in finals],
            "segments": [clean({**asdict(s), "effort": [None if x != x else x for x in s.effort]}) for s in segments],
            "phrases": [{"frame": p.frame, "t_s": p.t_s, "decided_at": p.decided_at, "strength": p.strength,
                         "performer": p.performer, "index": p.index} for p in phrases],
        }
        json.dump(doc, out, indent=1)
        out.write("\n")
        return
    w = csv.writer(out)
    w.writerow(["kind", "performer", "frame", "t_s", "strength", "decided_at", "end_frame", "t_end_s",
                "space", "time", "weight", "flow"])
    for b in finals:
        w.writerow(["boundary", b.performer, b.frame, f"{b.t_s:.4f}", f"{b.strength:.4f}", b.decided_at,
                    "", "", "", "", "", ""])
    for sg in segments:
        w.writerow(["segment", sg.performer, sg.start, f"{sg.t_start_s:.4f}", "", sg.decided_at, sg.end,
                    f"{sg.t_end_s:.4f}", *(f"{x:.4f}" for x in sg.effort)])


def events_text(events: list, fmt: str = "json") -> str:
    """`write_events` into a string (CSV rows end in CRLF, as the csv module writes them to a file)."""
    buf = io.StringIO(newline="")
    write_events(events, buf, fmt)
    return buf.getvalue()
