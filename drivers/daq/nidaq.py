"""The hardware DAQ backend: a continuous NI-DAQmx voltage acquisition (NI USB-6251).

The thinnest layer over the ``nidaqmx`` package (1.x): one task, one voltage channel per
accelerometer (read as a differential voltage behind an external IEPE conditioner: the 6251 has
no IEPE excitation and no AC coupling), a continuous hardware sample clock, and each
:meth:`~drivers.daq.stream.AnalogInputStream.read` takes every sample available in the driver's
buffer with ``AnalogMultiChannelReader.read_many_sample`` into a preallocated float64 array.

``nidaqmx`` is imported when the stream starts, never at module import, so this module loads on
machines without NI software. Vendor errors are translated here: a missing package or driver
raises :class:`~drivers.errors.DaqUnavailable`, a buffer overrun is reported as an overrun
block (or :class:`~drivers.errors.DaqOverrunError` when strict), anything else raises
:class:`~drivers.errors.DaqError`, each chained to the vendor error.

Sample times are ``first_sample_index / sample_rate_hz`` after the start of the acquisition
(hardware clock); :attr:`NidaqmxStream.start_wall_time_s` records the host's wall-clock time
when the task started, which is how a run log ties the two together (to a few ms).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence

import numpy as np

from drivers.errors import DaqConfigError
from drivers.daq.stream import AnalogInputStream, DaqBlock
from drivers.errors import DaqError, DaqOverrunError, DaqUnavailable

#: NI USB-6251 limits (M Series data sheet): aggregate and single-channel AI rate, S/s.
USB6251_MAX_AGGREGATE_RATE_S_PER_S = 1.00e6
USB6251_MAX_SINGLE_CHANNEL_RATE_S_PER_S = 1.25e6
#: Its input ranges, V (DAQmx picks the smallest that covers min_v..max_v).
USB6251_RANGES_V = (0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0)

#: DAQmx status codes that mean samples were lost (the task stops acquiring).
OVERRUN_ERROR_CODES = frozenset(
    {
        -200279,  # SAMPLES_NO_LONGER_AVAILABLE: the application did not keep up with the buffer
        -200010,  # INPUT_FIFO_OVERFLOW: the device FIFO filled (bus could not keep up)
        -200361,  # INPUT_FIFO_OVERFLOW_2
        -209829,  # INPUT_FIFO_OVERFLOW_3
        -200283,  # ACQ_STOPPED_TO_PREVENT_INTERMEDIATE_BUFFER_OVERFLOW
    }
)
#: DAQmx status code of a read that timed out before the requested samples arrived.
TIMEOUT_ERROR_CODE = -200284

#: Terminal configurations accepted by :class:`NidaqmxStream`, mapped to
#: ``nidaqmx.constants.TerminalConfiguration`` member names.
TERMINAL_CONFIGS = {
    "differential": "DIFF",
    "rse": "RSE",
    "nrse": "NRSE",
    "pseudo_differential": "PSEUDO_DIFF",
}

_INSTALL_HINT = (
    "install the Python package with pip install '.[lab]' and NI-DAQmx from ni.com "
    "(see docs/daq.md)"
)


def _import_nidaqmx():
    """Import nidaqmx and the parts this backend uses, or raise DaqUnavailable."""
    try:
        import nidaqmx
        from nidaqmx import constants, errors, stream_readers
    except ImportError as e:
        raise DaqUnavailable(f"the nidaqmx Python package is not installed: {_INSTALL_HINT}") from e
    return nidaqmx, constants, errors, stream_readers


class NidaqmxStream(AnalogInputStream):
    """A continuous, hardware-timed voltage acquisition on an NI-DAQmx device.

    Construction only validates the parameters; the task is created, configured and started
    by :meth:`start` and released by :meth:`close`.

    Parameters
    ----------
    device : str
        DAQmx device name, as in NI MAX or ``nidaqmx.system.System.local().devices``
        (e.g. ``"Dev1"``).
    channel_names : sequence of str
        Names of the channels (e.g. ``"body"``), in row order of every block.
    physical_channels : sequence of str
        Physical channel of each name, either ``"Dev1/ai0"`` or ``"ai0"`` (prefixed with
        ``device``).
    sample_rate_hz : float
        Requested sample clock rate, Hz. After :meth:`start`, :attr:`sample_rate_hz` holds the
        rate the device actually runs at (DAQmx coerces it to its timebase).
    terminal_config : {"differential", "rse", "nrse", "pseudo_differential"}
        Input terminal configuration of every channel.
    min_v, max_v : float
        Expected input range, V (within the 6251's +-10 V; DAQmx selects the smallest of its
        ranges +-0.1 .. +-10 V that covers it).
    buffer_size_samples : int, optional
        Driver buffer, samples per channel (default: one second of samples, at least 1000).
        A read that is late by more than this loses samples (an overrun).
    read_timeout_s : float
        Timeout of the driver call that fetches samples already in the buffer, s (it returns
        at once unless the device is gone). Waiting for new samples is governed by
        ``read(timeout_s)``.
    strict : bool
        Raise :class:`DaqOverrunError` on a gap or overrun instead of counting it.
    task_name : str
        DAQmx task name ("" lets DAQmx choose one).

    Raises
    ------
    DaqConfigError
        If a parameter is invalid for the USB-6251.
    """

    def __init__(
        self,
        device: str,
        channel_names: Sequence[str],
        physical_channels: Sequence[str],
        sample_rate_hz: float,
        *,
        terminal_config: str = "differential",
        min_v: float = -10.0,
        max_v: float = 10.0,
        buffer_size_samples: int | None = None,
        read_timeout_s: float = 1.0,
        strict: bool = False,
        task_name: str = "",
    ):
        super().__init__(channel_names, sample_rate_hz, strict=strict)
        n_channels = len(self.channel_names)
        if not device or "/" in device:
            raise DaqConfigError(f"device must be a DAQmx device name like 'Dev1', got {device!r}")
        if n_channels == 0:
            raise DaqConfigError("NidaqmxStream needs at least one channel")
        if len(physical_channels) != n_channels:
            raise DaqConfigError(f"{len(physical_channels)} physical channels for {n_channels} names")
        if len(set(self.channel_names)) != n_channels:
            raise DaqConfigError(f"channel names must be unique, got {self.channel_names}")
        self.device = device
        self.physical_channels = tuple(self._qualify(p) for p in physical_channels)
        if len(set(self.physical_channels)) != n_channels:
            raise DaqConfigError(f"physical channels must be unique, got {self.physical_channels}")

        if terminal_config not in TERMINAL_CONFIGS:
            raise DaqConfigError(
                f"terminal_config must be one of {sorted(TERMINAL_CONFIGS)}, got {terminal_config!r}"
            )
        self.terminal_config = terminal_config

        max_range_v = USB6251_RANGES_V[-1]
        if not (-max_range_v <= min_v < max_v <= max_range_v):
            raise DaqConfigError(
                f"need -{max_range_v} <= min_v < max_v <= {max_range_v} V, got {min_v!r}..{max_v!r}"
            )
        self.min_v = float(min_v)
        self.max_v = float(max_v)

        max_rate = (
            USB6251_MAX_SINGLE_CHANNEL_RATE_S_PER_S if n_channels == 1 else USB6251_MAX_AGGREGATE_RATE_S_PER_S
        )
        if not (math.isfinite(self.sample_rate_hz) and self.sample_rate_hz > 0.0):
            raise DaqConfigError(f"sample rate must be positive, got {sample_rate_hz!r} Hz")
        if self.sample_rate_hz * n_channels > max_rate:
            raise DaqConfigError(
                f"{n_channels} channels at {self.sample_rate_hz:g} Hz exceed the USB-6251's "
                f"{max_rate:g} S/s"
            )
        self.requested_sample_rate_hz = self.sample_rate_hz

        if buffer_size_samples is None:
            buffer_size_samples = max(1000, math.ceil(self.sample_rate_hz))
        if int(buffer_size_samples) != buffer_size_samples or buffer_size_samples < 2:
            raise DaqConfigError(f"buffer_size_samples must be an integer >= 2, got {buffer_size_samples!r}")
        self.buffer_size_samples = int(buffer_size_samples)
        if not (math.isfinite(read_timeout_s) and read_timeout_s > 0.0):
            raise DaqConfigError(f"read_timeout_s must be positive, got {read_timeout_s!r}")
        self.read_timeout_s = float(read_timeout_s)
        self.task_name = task_name

        #: Host wall-clock time (``time.time()``, s) right after the task started; None before.
        self.start_wall_time_s: float | None = None
        self._start_monotonic_s = 0.0
        self._task = None
        self._reader = None
        self._errors = None
        self._segment_first_index = 0  # stream index of the current hardware segment's sample 0
        self._segment_samples_read = 0
        self._overrun_pending = False
        self._flat = np.empty(n_channels * self.buffer_size_samples)
        self._one = np.empty((n_channels, 1))

    def _qualify(self, physical_channel: str) -> str:
        if "/" not in physical_channel:
            return f"{self.device}/{physical_channel}"
        device = physical_channel.split("/", 1)[0]
        if device != self.device:
            raise DaqConfigError(f"physical channel {physical_channel!r} is not on device {self.device!r}")
        return physical_channel

    # -- hooks ------------------------------------------------------------------------------
    def _start_internal(self) -> None:
        nidaqmx, constants, errors, stream_readers = _import_nidaqmx()
        self._errors = errors
        try:
            task = nidaqmx.Task(self.task_name)
        except (errors.DaqNotFoundError, errors.DaqNotSupportedError) as e:
            raise DaqUnavailable(f"the NI-DAQmx driver is not available: {e}; {_INSTALL_HINT}") from e
        except errors.Error as e:
            raise DaqError(f"cannot create a DAQmx task: {e}") from e
        try:
            terminal = getattr(constants.TerminalConfiguration, TERMINAL_CONFIGS[self.terminal_config])
            for name, physical in zip(self.channel_names, self.physical_channels):
                task.ai_channels.add_ai_voltage_chan(
                    physical,
                    name_to_assign_to_channel=name,
                    terminal_config=terminal,
                    min_val=self.min_v,
                    max_val=self.max_v,
                    units=constants.VoltageUnits.VOLTS,
                )
            task.timing.cfg_samp_clk_timing(
                self.requested_sample_rate_hz,
                sample_mode=constants.AcquisitionType.CONTINUOUS,
                samps_per_chan=self.buffer_size_samples,
            )
            # For continuous tasks samps_per_chan only sets a lower bound on the buffer.
            task.in_stream.input_buf_size = self.buffer_size_samples
            self.sample_rate_hz = float(task.timing.samp_clk_rate)
            self._reader = stream_readers.AnalogMultiChannelReader(task.in_stream)
            task.start()
        except errors.Error as e:
            self._close_quietly(task)
            raise DaqError(f"cannot configure the acquisition on {self.device}: {e}") from e
        except BaseException:
            self._close_quietly(task)
            raise
        self._task = task
        self.start_wall_time_s = time.time()
        self._start_monotonic_s = time.monotonic()

    def _read_internal(self, timeout_s: float) -> DaqBlock:
        if self._task is None:
            raise DaqError(f"read on a closed DAQ stream ({self.device})")
        errors = self._errors
        try:
            return self._read_available(timeout_s)
        except errors.DaqError as e:
            if e.error_code == TIMEOUT_ERROR_CODE:
                return self._block(np.empty((len(self.channel_names), 0)))
            if e.error_code in OVERRUN_ERROR_CODES:
                return self._recover_from_overrun(e)
            raise DaqError(f"DAQmx read failed on {self.device}: {e}") from e
        except errors.Error as e:
            raise DaqError(f"DAQmx read failed on {self.device}: {e}") from e

    def _read_available(self, timeout_s: float) -> DaqBlock:
        in_stream = self._task.in_stream
        reader = self._reader
        n_channels = len(self.channel_names)
        first = None
        n = min(in_stream.avail_samp_per_chan, self.buffer_size_samples)
        if n == 0:
            if timeout_s <= 0.0:
                # A stopped task (overrun) reports its error here rather than waiting for a read.
                if self._task.is_task_done():
                    raise DaqError(f"the acquisition on {self.device} stopped")
                return self._block(np.empty((n_channels, 0)))
            reader.read_many_sample(self._one, 1, timeout_s)
            first = self._one.copy()
            n = min(in_stream.avail_samp_per_chan, self.buffer_size_samples - 1)
            if n == 0:
                return self._block(first)
        # A C-contiguous (n_channels, n) view on the preallocated buffer, as DAQmx requires.
        view = self._flat[: n_channels * n].reshape(n_channels, n)
        n_read = reader.read_many_sample(view, n, self.read_timeout_s)
        if n_read != n:
            raise DaqError(f"DAQmx returned {n_read} of {n} available samples per channel")
        volts = view.copy()
        if first is not None:
            volts = np.concatenate((first, volts), axis=1)
        return self._block(volts)

    def _block(self, volts: np.ndarray) -> DaqBlock:
        index = self._segment_first_index + self._segment_samples_read
        self._segment_samples_read += volts.shape[1]
        overrun = self._overrun_pending
        self._overrun_pending = False
        return DaqBlock(index, self.sample_rate_hz, volts, index / self.sample_rate_hz, overrun)

    def _recover_from_overrun(self, vendor_error) -> DaqBlock:
        lost_at = self._segment_first_index + self._segment_samples_read
        if self.strict:
            self.overrun_count += 1
            raise DaqOverrunError(
                f"DAQmx buffer overrun on {self.device} after sample {lost_at}: {vendor_error}"
            ) from vendor_error
        # The task stopped acquiring; restart it. The new segment's sample 0 is placed by the
        # host clock (to a few ms), so times after an overrun are less exact than before it.
        try:
            self._task.stop()
            self._task.start()
        except self._errors.Error as e:
            raise DaqError(f"cannot restart the acquisition after an overrun: {e}") from e
        elapsed_samples = round((time.monotonic() - self._start_monotonic_s) * self.sample_rate_hz)
        self._segment_first_index = max(lost_at, elapsed_samples)
        self._segment_samples_read = 0
        self._overrun_pending = True
        return self._block(np.empty((len(self.channel_names), 0)))

    def _stop_internal(self) -> None:
        task, self._task = self._task, None
        if task is None:
            return
        errors = self._errors
        try:
            task.stop()
        except errors.Error as e:
            self._close_quietly(task)
            raise DaqError(f"cannot stop the acquisition on {self.device}: {e}") from e
        try:
            task.close()
        except errors.Error as e:
            raise DaqError(f"cannot release the DAQmx task on {self.device}: {e}") from e

    def _close_quietly(self, task) -> None:
        try:
            task.close()
        except Exception:  # the original error is the one worth reporting
            pass
