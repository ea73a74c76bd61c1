"""`livelaban record`: a driver's stream journaled as it arrives and written to C3D (also after a kill, from
its journal), and the CPU latency request that `run` and `record` hold while they read a live source."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from livelaban.errors import LivelabanError


def _cpu_latency(max_us: int | None):
    """The CPU latency request for a live run (docs/drivers.md, "Latency"), or a no-op context when none is
    asked; whether it holds is said on stderr, and a request the machine refuses does not stop the run."""
    import contextlib

    from livelaban.cpu_latency import CpuLatencyRequest

    if max_us is None:
        return contextlib.nullcontext()
    request = CpuLatencyRequest(max_us)
    request.open()
    print(f"livelaban: {request.describe()}", file=sys.stderr)
    return request if request.held else contextlib.nullcontext()


def _stop_on_signals(signums) -> tuple[list[bool], dict]:
    """Handlers that set a flag (the loops end at their next poll and write what they hold), and the previous ones."""
    import signal

    flag = [False]

    def handler(signum, frame) -> None:
        flag[0] = True

    previous = {sig: signal.signal(sig, handler) for sig in signums}
    return flag, previous


def _restore_signals(previous: dict) -> None:
    import signal

    for sig, handler in previous.items():
        signal.signal(sig, handler)


def _cmd_record(args: argparse.Namespace) -> int:
    import signal

    from livelaban.drivers.base import open_driver
    from livelaban.drivers.formats.c3d import write_c3d
    from livelaban.drivers.journal import JournalWriter, journal_path
    from livelaban.drivers.record import record_stream

    if args.recover is not None:
        return _recover(args)
    if args.url is None or args.output is None:
        raise LivelabanError("record: give a driver URL and the .c3d to write (or --recover PATH)")
    journal = Path(args.journal) if args.journal else journal_path(args.output)
    # Ctrl-C, a service manager's SIGTERM and a closed terminal's SIGHUP all end the take the same way: the
    # loop stops at its next poll and the C3D is written from what was received.
    signums = [signal.SIGINT, signal.SIGTERM] + ([signal.SIGHUP] if hasattr(signal, "SIGHUP") else [])  # no HUP on Windows
    stopped, previous = _stop_on_signals(signums)
    try:
        with _cpu_latency(args.cpu_latency_us), open_driver(args.url) as driver, JournalWriter(journal) as jw:
            try:
                rec = record_stream(driver, performer=args.performer, duration_s=args.duration_s,
                                    n_frames=args.frames, journal=jw, stop=lambda: stopped[0])
            except LivelabanError:
                if jw.frames == 0:  # nothing was kept: no journal to leave behind
                    jw.close()
                    journal.unlink(missing_ok=True)
                raise
    finally:
        _restore_signals(previous)
    _write_take(write_c3d, args.output, rec, journal)
    journal.unlink()
    how = " (stopped by a signal)" if stopped[0] else ""
    print(
        f"recorded {rec.meta['n_recorded']} frames of {rec.meta['performer']!r} ({rec.meta['n_gaps']} dropped, "
        f"kept as gaps) at {rec.rate_hz:g} Hz to {args.output}{how}",
        file=sys.stderr,
    )
    return 0


def _write_take(write_c3d, output, rec, journal: Path) -> None:
    """Write the C3D and fsync it, so that the journal can go; a failure (a full disk, a missing directory) is a
    clear error that leaves the journal where it is. ezc3d reports no failed write, so the file is checked: it
    must exist and hold at least the points' data (four float32 a marker a frame)."""
    import os

    problem = None
    try:
        write_c3d(output, rec)
        size = Path(output).stat().st_size
        if size < 16 * rec.positions.shape[0] * rec.positions.shape[1]:
            problem = f"the file holds {size} bytes, too few for {rec.positions.shape[0]} frames"
        else:
            fd = os.open(output, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
    except OSError as exc:
        problem = exc.strerror or str(exc)
    if problem is not None:
        raise LivelabanError(
            f"record: cannot write {output}: {problem}; the take ({rec.meta['n_recorded']} frames) is kept in the "
            f"journal {journal} (`livelaban record --recover {journal}` writes it)"
        )


def _recover(args: argparse.Namespace) -> int:
    from livelaban.drivers.formats.c3d import write_c3d
    from livelaban.drivers.record import recover, recover_paths

    journal, output = recover_paths(args.recover, args.output or args.url)
    rec = recover(journal)
    _write_take(write_c3d, output, rec, journal)
    journal.unlink()
    torn = f"; {rec.meta['torn_bytes']} bytes of a record cut short dropped" if rec.meta["torn_bytes"] else ""
    print(f"recovered {rec.meta['n_recorded']} frames of {rec.meta['performer']!r} ({rec.meta['n_gaps']} dropped, "
          f"kept as gaps) at {rec.rate_hz:g} Hz from {journal} to {output}{torn}", file=sys.stderr)
    return 0
