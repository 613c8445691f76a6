"""A bounded-memory log sink: the last `ring` samples of a vector signal, handed on in chunks.

`RingLog(size, period, ring=5000, chunk=1000, on_chunk=None)`: every `period` [s] (a periodic
publish event, as Drake's VectorLogSink) the input vector is stored with its time in a ring buffer
of `ring` rows; every `chunk` samples the new rows go to `on_chunk(t (k,), data (k, size))` (e.g.
a file writer: `vf_drake.metrics.StreamedLog`), and `flush()` hands on the rest at the end. Memory
stays `ring` rows however long the run, and `FindLog(context)` reads the ring like a
VectorLogSink's log (`data()` (size, N), `sample_times()` (N,)), so the diagram's `log()` works on
either sink (a ring holds only the last samples).

The buffer is the sink's own (a log of a run, written as a side effect of the publish, like a file
writer), not Drake state: it is never read back by the diagram.
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import LeafSystem


class _Log:
    def __init__(self, t: np.ndarray, data: np.ndarray):
        self._t, self._data = t, data

    def sample_times(self) -> np.ndarray:
        return self._t

    def data(self) -> np.ndarray:
        return self._data.T

    def num_samples(self) -> int:
        return self._t.size


class RingLog(LeafSystem):
    """See the module docstring. Input `data` (size)."""

    def __init__(self, size: int, period: float, ring: int = 5000, chunk: int = 1000,
                 on_chunk=None):
        super().__init__()
        if not period > 0 or ring < 1 or chunk < 1:
            raise ValueError("period must be > 0, ring and chunk >= 1")
        self._buf = np.zeros((int(ring), 1 + int(size)))
        self._n = 0  # samples stored since the start
        self._flushed = 0  # samples handed to on_chunk
        self._chunk = int(chunk) if on_chunk is not None else None
        if self._chunk is not None and self._chunk > ring:
            raise ValueError("chunk must be at most ring")
        self._on_chunk = on_chunk
        self.data_input = self.DeclareVectorInputPort("data", int(size))
        self.DeclarePeriodicPublishEvent(float(period), 0.0, self._publish)

    def _publish(self, context) -> None:
        row = self._buf[self._n % self._buf.shape[0]]
        row[0] = context.get_time()
        row[1:] = self.data_input.Eval(context)
        self._n += 1
        if self._chunk is not None and self._n - self._flushed >= self._chunk:
            self.flush()

    def _rows(self, first: int) -> np.ndarray:
        """The rows of samples first .. n-1 (within the ring), in order."""
        idx = np.arange(max(first, self._n - self._buf.shape[0]), self._n) % self._buf.shape[0]
        return self._buf[idx]

    def flush(self) -> None:
        """Hand the samples not handed on yet to on_chunk."""
        if self._on_chunk is None or self._n == self._flushed:
            return
        rows = self._rows(self._flushed)
        self._flushed = self._n
        self._on_chunk(rows[:, 0].copy(), rows[:, 1:].copy())

    def reset(self) -> None:
        """Forget the samples stored (e.g. of a warm-up run before the real one)."""
        self._n = self._flushed = 0

    @property
    def samples(self) -> int:
        return self._n

    def FindLog(self, context=None) -> _Log:  # noqa: N802 - VectorLogSink's name
        rows = self._rows(0)
        return _Log(rows[:, 0].copy(), rows[:, 1:].copy())
