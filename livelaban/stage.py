"""The one protocol of livelaban's stages, pickers and sinks (madmom's `Processor`, aubio's `_do`/`_reset`/
`get_delay`, ruptures' `fit`/`predict`: one contract that every part keeps).

A frame travels driver → `Chain` (one per performer) → sinks. Inside a chain every step is a `Stage`:

    MarkerMap ─ Resampler ─ Normalizer ─ Segmenter (FeatureStream ─ IncrementalScorer ─ histograms ─ Pickers)

`Stage[In, Out]`:
- ``process(item)`` takes one input and returns the outputs it decided, a list (often empty or of one);
- ``flush()`` is the end of the stream: it returns what the stage still buffers and leaves its state as it is
  (a second `flush` returns nothing new; `reset` is what starts over);
- ``reset()`` puts the stage back as it was built: reset, then replay the same inputs, gives the same outputs;
- ``lag`` is the look-ahead, in frames, that the stage holds an output for: the output describing frame f
  needs the input of frame f + lag. Fixed-lag stages (kinematics, features, scorer) hold every output
  exactly `lag`; the resampler at most `lag` (only across a gap; clean frames pass at once); pickers and the
  segmenter at least `lag` (a boundary also waits for its histogram to fall). A stage with no look-ahead has
  lag 0. Every output that describes a frame says which one, so the actual delay is always stated.

`Picker` takes the histogram bin by bin (``process(frame, value)``) and returns boundaries as
``(frame, height)``; ``settled`` is the first bin at which a boundary can still appear. `Sink` takes
events (``send``) and is closed once (``close``). Bad input (`BadFrame`) is the caller's to count and skip;
`InvariantError` (a stage used against its contract, e.g. bins out of order) is a bug and is never
swallowed as a skipped frame.
"""

from __future__ import annotations

from typing import Protocol, TypeVar, runtime_checkable

from livelaban.output.events import Event

In = TypeVar("In", contravariant=True)
Out = TypeVar("Out")

Peak = tuple[int, float]
"""A picker's boundary: the bin (model frame) and the histogram height there."""


@runtime_checkable
class Stage(Protocol[In, Out]):
    """One step of a performer's chain: `process`, `flush` (drains, never resets), `reset`, `lag`."""

    @property
    def lag(self) -> int: ...

    def process(self, item: In, /) -> list[Out]: ...

    def flush(self) -> list[Out]: ...

    def reset(self) -> None: ...


@runtime_checkable
class Picker(Protocol):
    """A peak picker over a boundary histogram, online: bins in frame order, boundaries out, lagged."""

    @property
    def lag(self) -> int: ...

    @property
    def settled(self) -> int: ...

    def process(self, frame: int, value: float, /) -> list[Peak]: ...

    def flush(self) -> list[Peak]: ...

    def reset(self) -> None: ...


@runtime_checkable
class Sink(Protocol):
    """Where events go (OSC targets, stdout, files). `send` never blocks the loop for long."""

    def send(self, event: Event, /) -> None: ...

    def close(self) -> None: ...
