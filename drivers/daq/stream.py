"""The streaming analog-input interface every DAQ backend implements.

A stream delivers hardware-timed blocks of samples for several channels, in volts. The public
method :meth:`AnalogInputStream.read` checks continuity (gaps and overruns) and each backend
implements one hook, :meth:`AnalogInputStream._read_internal` (as python-can's ``BusABC.recv``
wraps ``_recv_internal``).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

from drivers.errors import DaqError, DaqOverrunError


@dataclass(frozen=True)
class DaqBlock:
    """One block of hardware-timed samples.

    Attributes
    ----------
    first_sample_index : int
        Index of the block's first sample, counted from the start of the acquisition.
    sample_rate_hz : float
        Sample clock rate, Hz.
    volts : numpy.ndarray
        Samples, V, shape ``(n_channels, n_samples)``, rows in the stream's channel order.
    first_sample_time_s : float
        Time of the first sample on the backend's clock, s (``first_sample_index / rate`` after
        the acquisition's start time).
    overrun : bool
        The backend lost samples before this block (its buffer overran).
    """

    first_sample_index: int
    sample_rate_hz: float
    volts: np.ndarray
    first_sample_time_s: float
    overrun: bool = False

    @property
    def n_samples(self) -> int:
        return int(self.volts.shape[1])


class AnalogInputStream(ABC):
    """A continuous, hardware-timed, multi-channel analog-input acquisition.

    Parameters
    ----------
    channel_names : sequence of str
        Names of the channels, in row order of every block's ``volts``.
    sample_rate_hz : float
        Sample clock rate, Hz.
    strict : bool
        If true, :meth:`read` raises :class:`DaqOverrunError` on a gap or overrun; otherwise it
        counts them in :attr:`gap_count` / :attr:`overrun_count` and returns the block.
    """

    def __init__(self, channel_names, sample_rate_hz: float, strict: bool = False):
        self.channel_names = tuple(channel_names)
        self.sample_rate_hz = float(sample_rate_hz)
        self.strict = strict
        self.gap_count = 0
        self.overrun_count = 0
        self._next_index = 0
        self._started = False
        self._closed = False

    def start(self) -> None:
        """Start the acquisition (idempotent)."""
        if not self._started:
            self._start_internal()
            self._started = True

    def read(self, timeout_s: float = 0.0) -> DaqBlock:
        """Return every sample acquired since the last read (possibly none).

        Parameters
        ----------
        timeout_s : float
            How long to wait for at least one sample, s; 0 returns at once.
        """
        if not self._started:
            raise DaqError("DAQ stream read before start()")
        if self._closed:
            raise DaqError("DAQ stream read after close()")
        block = self._read_internal(timeout_s)
        gap = block.first_sample_index != self._next_index
        if gap:
            self.gap_count += 1
        if block.overrun:
            self.overrun_count += 1
        if (gap or block.overrun) and self.strict:
            raise DaqOverrunError(
                f"DAQ lost samples: expected sample {self._next_index}, got {block.first_sample_index}"
                + (" (driver reported overrun)" if block.overrun else "")
            )
        self._next_index = block.first_sample_index + block.n_samples
        return block

    def close(self) -> None:
        """Stop the acquisition and release the device (idempotent)."""
        if not self._closed:
            self._closed = True
            if self._started:
                self._stop_internal()

    def __enter__(self):
        self.start()
        return self

    def __exit__(self, *exc):
        self.close()

    # -- the hooks of a backend -------------------------------------------------------------
    def _start_internal(self) -> None:
        """Start the hardware acquisition."""

    @abstractmethod
    def _read_internal(self, timeout_s: float) -> DaqBlock:
        """Return the samples acquired since the last call, as a :class:`DaqBlock`."""

    def _stop_internal(self) -> None:
        """Stop the hardware acquisition and release it."""

    def empty_block(self, first_sample_index: int, start_time_s: float) -> DaqBlock:
        """A block with no samples (helper for backends)."""
        return DaqBlock(
            first_sample_index,
            self.sample_rate_hz,
            np.empty((len(self.channel_names), 0)),
            start_time_s + first_sample_index / self.sample_rate_hz,
        )
