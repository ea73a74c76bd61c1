"""A fixed-capacity ring of frames addressed by absolute frame index, with zero-copy window views.

Every frame is written twice, at slot ``i % capacity`` and ``i % capacity + capacity`` of a
``2 * capacity`` array, so that any run of held frames is one contiguous slice (no wrap-around):

    slots  [ 0 ......... C-1 | C ......... 2C-1 ]
    frame i at i % C and at i % C + C; frames a..b-1 (held) = data[a % C : a % C + (b - a)]

Pushes must come in index order. A forward jump over missing indices fills them with NaN (float
dtypes; the scorer rates no segment that holds a NaN frame) and is counted in `n_filled`; an index at or
before the newest raises `BadFrame`. Nothing is allocated per frame but the view object.

With a `fill` value the ring counts as full from its first push: the `capacity - 1` frames before the
first one are held too, and read as `fill` (a history that starts with zeros, or with "invalid" flags).
"""

from __future__ import annotations

import numpy as np

from livelaban.errors import BadFrame, ConfigError
from livelaban.params import check_int


class RingBuffer:
    """The last `capacity` frames of shape `shape` (`()`: one scalar per frame), by absolute index.

    Examples:
        >>> ring = RingBuffer(capacity=4, shape=(2,))
        >>> for i in range(10, 16):
        ...     ring.push(i, np.array([i, -i], dtype=np.float32))
        >>> ring.oldest, ring.latest
        (12, 15)
        >>> ring.window(13, 16)[:, 0].tolist()
        [13.0, 14.0, 15.0]
        >>> flags = RingBuffer(capacity=4, shape=(), dtype=bool, fill=True)  # frames before the first: True
        >>> flags.push(0, False)
        >>> flags.window(-3, 1).tolist(), len(flags)
        ([True, True, True, False], 4)
    """

    def __init__(
        self,
        *,
        capacity: int,
        shape: tuple[int, ...] = (5, 3),
        dtype: type = np.float32,
        fill: float | None = None,
    ) -> None:
        check_int("capacity", capacity, low=1)
        self.capacity = capacity
        self.shape = tuple(shape)
        self.dtype = np.dtype(dtype)
        if fill is not None:
            try:
                np.array(fill, dtype=self.dtype)
            except (TypeError, ValueError, OverflowError):
                raise ConfigError(f"fill {fill!r} is not a value of dtype {self.dtype}") from None
        self.fill = fill
        self._data = np.zeros((2 * capacity,) + self.shape, dtype=self.dtype)
        self._set_view()
        self.reset()

    def _set_view(self) -> None:
        self._view = self._data.view()
        self._view.flags.writeable = False  # windows are cut from this read-only alias

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        del state["_view"]  # a pickled view would come back as a copy, blind to later pushes
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._set_view()

    def reset(self) -> None:
        self._data.fill(0 if self.fill is None else self.fill)
        self._next: int | None = None  # index the next push must carry (None: empty, any index starts)
        self._count = 0  # frames held, up to capacity
        self.n_filled = 0  # indices filled with NaN over jumps

    def __len__(self) -> int:
        return self._count

    @property
    def latest(self) -> int:
        """Index of the newest frame held."""
        if not self._count:
            raise IndexError("ring buffer is empty")
        return self._next - 1  # type: ignore[operator]

    @property
    def oldest(self) -> int:
        """Index of the oldest frame held."""
        if not self._count:
            raise IndexError("ring buffer is empty")
        return self._next - self._count  # type: ignore[operator]

    def push(self, index: int, value: np.ndarray) -> None:
        """Store frame `index` (the next index, or a later one: the skipped ones become NaN)."""
        nxt = self._next
        if nxt is not None and index != nxt:
            if index < nxt:
                raise BadFrame(f"ring buffer: frame {index} pushed after frame {nxt - 1}; indices must increase")
            self._fill_nan(nxt, index)
        c = self.capacity
        s = index % c
        self._data[s] = value
        self._data[s + c] = value
        self._next = index + 1
        if self._count < c:
            self._count = c if self.fill is not None else self._count + 1

    def _fill_nan(self, start: int, stop: int) -> None:
        if self.dtype.kind not in "fc":
            raise BadFrame(f"ring buffer: frames {start}..{stop - 1} skipped and dtype {self.dtype} holds no NaN")
        c = self.capacity
        self.n_filled += stop - start
        first = max(start, stop - c)  # older ones would be evicted at once
        for i in range(first, stop):
            self._data[i % c] = np.nan
            self._data[i % c + c] = np.nan
        self._next = stop
        self._count = min(c, self._count + (stop - start))

    def _check(self, start: int, stop: int) -> None:
        nxt = self._next  # inline bounds (no property calls): this runs on every read
        if nxt is None or not (nxt - self._count <= start <= stop <= nxt):
            if not self._count:
                raise IndexError(f"frames {start}..{stop - 1} requested from an empty ring buffer")
            lo, hi = self.oldest, self.latest
            raise IndexError(f"frames {start}..{stop - 1} requested; the ring buffer holds frames {lo}..{hi}")

    def window(self, start: int, stop: int) -> np.ndarray:
        """Frames start..stop-1 as a read-only, contiguous view (no copy); valid until they are evicted."""
        self._check(start, stop)
        s = start % self.capacity
        return self._view[s : s + (stop - start)]

    def __getitem__(self, index: int) -> np.ndarray:
        """Frame `index` as a read-only view."""
        self._check(index, index + 1)
        return self._view[index % self.capacity]
