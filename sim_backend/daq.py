"""The simulated DAQ device: accelerometer voltages as the NI USB-6251 would deliver them.

The plant hands :class:`SimulatedDaq` the true accelerations of each sensor (one call per
control tick, a few samples per channel); the device turns them into what the rig's DAQ reads:

1. sensor + conditioner: ``volts = sensitivity_v_per_g * (accel_g + noise_g) + bias_v``, with
   white Gaussian noise of rms ``noise_g_rms`` per sample (seeded);
2. ADC: saturation and quantization to the ``resolution_bits`` codes over ``+-range_v``
   (16 bits over the selected range on the 6251: step ``2 * range_v / 2**16``). Codes run from
   ``-2**(bits-1)`` to ``2**(bits-1) - 1``, so the output saturates at ``-range_v`` and
   ``range_v - step``.

What it does not model: anti-alias filtering and the sensor's own frequency response (the
samples are the plant's values at the sample instants), cross-talk and settling between
multiplexed channels, gain and offset calibration error of the ADC, the 6251's slight
over-range beyond the nominal range, and time (it never waits: :meth:`read` returns at once
whatever was appended, whatever its ``timeout_s``).

Deterministic: the noise depends only on the seed and on the number of samples appended so
far, not on how the appends were chunked (noise is drawn sample-major).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from drivers.daq.accel import AccelerometerScaling
from drivers.errors import DaqConfigError
from drivers.daq.stream import AnalogInputStream, DaqBlock
from drivers.errors import DaqError
from sim_backend.kernels import daq_volts, integrate_rig, rig_daq_tick


#: Samples of noise :class:`SimulatedDaq` draws at a time, ahead of use (the same numbers).
NOISE_BLOCK_SAMPLES = 1024


@dataclass(frozen=True)
class SimSensor:
    """One simulated accelerometer channel (sensor and conditioner).

    Parameters
    ----------
    sensitivity_v_per_g : float
        Output per unit acceleration at the DAQ input, V/g. Nonzero and finite.
    bias_v : float
        Output at zero acceleration, V.
    noise_g_rms : float
        White noise, g rms per sample at the device's sample rate (a noise density
        ``d`` g/sqrt(Hz) over the Nyquist band gives ``d * sqrt(rate / 2)``). Zero or positive.
    """

    sensitivity_v_per_g: float
    bias_v: float = 0.0
    noise_g_rms: float = 0.0

    def __post_init__(self) -> None:
        AccelerometerScaling(self.sensitivity_v_per_g, self.bias_v)  # validates both
        if not math.isfinite(self.noise_g_rms) or self.noise_g_rms < 0.0:
            raise DaqConfigError(f"noise_g_rms must be finite and >= 0, got {self.noise_g_rms!r}")

    @property
    def scaling(self) -> AccelerometerScaling:
        """The calibration that converts this sensor's volts back to g."""
        return AccelerometerScaling(self.sensitivity_v_per_g, self.bias_v)


class SimulatedDaq(AnalogInputStream):
    """A simulated multi-channel accelerometer acquisition.

    Parameters
    ----------
    channel_names : sequence of str
        Names of the channels, in row order.
    sample_rate_hz : float
        Sample clock rate, Hz.
    sensors : sequence of SimSensor
        One sensor per channel, same order.
    seed : int
        Seed of the noise generator.
    range_v : float
        Input range, V: the ADC covers ``-range_v .. +range_v``.
    resolution_bits : int
        ADC code width, bits.
    strict : bool
        As :class:`~drivers.daq.stream.AnalogInputStream`: raise on gaps and overruns.
    start_time_s : float
        Time of sample 0 on the simulation's clock, s.
    """

    def __init__(
        self,
        channel_names: Sequence[str],
        sample_rate_hz: float,
        sensors: Sequence[SimSensor],
        seed: int,
        range_v: float = 10.0,
        resolution_bits: int = 16,
        strict: bool = False,
        start_time_s: float = 0.0,
    ):
        super().__init__(channel_names, sample_rate_hz, strict=strict)
        n_channels = len(self.channel_names)
        if n_channels == 0:
            raise DaqConfigError("SimulatedDaq needs at least one channel")
        if len(sensors) != n_channels:
            raise DaqConfigError(f"{len(sensors)} sensors for {n_channels} channels")
        if not (math.isfinite(self.sample_rate_hz) and self.sample_rate_hz > 0.0):
            raise DaqConfigError(f"sample rate must be positive, got {sample_rate_hz!r} Hz")
        if not (math.isfinite(range_v) and range_v > 0.0):
            raise DaqConfigError(f"range_v must be positive, got {range_v!r} V")
        if int(resolution_bits) != resolution_bits or not 2 <= resolution_bits <= 32:
            raise DaqConfigError(f"resolution_bits must be an integer in 2..32, got {resolution_bits!r}")
        self.sensors = tuple(sensors)
        self.seed = int(seed)
        self.range_v = float(range_v)
        self.resolution_bits = int(resolution_bits)
        self.start_time_s = float(start_time_s)
        self.lsb_v = 2.0 * self.range_v / 2.0**self.resolution_bits
        self._code_min = -(2.0 ** (self.resolution_bits - 1))
        self._code_max = 2.0 ** (self.resolution_bits - 1) - 1.0

        # volts / lsb = accel_g * gain_code + noise * noise_code + bias_code, per channel row
        sensitivity = np.array([s.sensitivity_v_per_g for s in self.sensors])
        self._gain_code = (sensitivity / self.lsb_v)[:, None]
        self._noise_code = (sensitivity * np.array([s.noise_g_rms for s in self.sensors]) / self.lsb_v)[:, None]
        self._bias_code = (np.array([s.bias_v for s in self.sensors]) / self.lsb_v)[:, None]
        self._has_noise = bool(np.any(self._noise_code))
        self._rng = np.random.default_rng(self.seed)
        self._gain_1d = self._gain_code[:, 0].copy()  # the kernel's per-channel vectors
        self._bias_1d = self._bias_code[:, 0].copy()
        self._noise_1d = self._noise_code[:, 0].copy()
        self._codes_3xn = np.stack([self._gain_1d, self._bias_1d, self._noise_1d])  # rig_daq_tick's
        self._noise_block = np.empty((0, n_channels))  # draws made ahead, not yet used (_noise)
        self._noise_used = 0
        self._no_noise = np.empty((0, n_channels))
        # compile or load the kernel now, not in the first block of a run (scratch arrays)
        daq_volts(np.zeros((n_channels, 1)), self._gain_1d, self._bias_1d, self._no_noise,
                  self._noise_1d, self.lsb_v, self._code_min, self._code_max, np.empty((n_channels, 1)))

        self._write_index = 0  # index of the next sample the device acquires
        self._segments: list[list] = []  # [first_index, end_index, chunks]: contiguous runs not yet read
        self._drop_remaining = 0
        self._overrun_at_index: int | None = None  # first block at or after it reports overrun

    @property
    def next_sample_index(self) -> int:
        """Index of the next sample :meth:`append_accel_g` will acquire."""
        return self._write_index

    @property
    def scalings(self) -> tuple[AccelerometerScaling, ...]:
        """The calibrations that convert each channel's volts back to g."""
        return tuple(s.scaling for s in self.sensors)

    def append_accel_g(self, accel_g: np.ndarray) -> None:
        """Acquire the next samples from the true accelerations of every sensor.

        Parameters
        ----------
        accel_g : numpy.ndarray
            True acceleration at each sensor, g, shape ``(n_channels, n_samples)``: the plant's
            values at the next ``n_samples`` sample instants.

        Raises
        ------
        DaqError
            If the stream is not started, or is closed.
        DaqConfigError
            If ``accel_g`` has the wrong shape or contains NaN (infinities saturate).
        """
        if not self._started or self._closed:
            raise DaqError("SimulatedDaq.append_accel_g on a stream that is not running (start() first)")
        accel_g = np.asarray(accel_g, dtype=float)
        if accel_g.ndim != 2 or accel_g.shape[0] != self._gain_code.shape[0]:
            raise DaqConfigError(
                f"accel_g must have shape ({self._gain_code.shape[0]}, n), got {accel_g.shape}"
            )
        n = accel_g.shape[1]
        if n == 0:
            return
        # the same noise draws as always (sample-major), then one compiled pass for the
        # arithmetic of the module docstring (sim_backend.kernels.daq_volts: the numpy
        # expression's operations in its order, bit for bit)
        noise = self._noise(n) if self._has_noise else self._no_noise
        codes = np.empty((accel_g.shape[0], n))
        if daq_volts(accel_g if accel_g.flags.c_contiguous else np.ascontiguousarray(accel_g),
                     self._gain_1d, self._bias_1d, noise, self._noise_1d, self.lsb_v,
                     self._code_min, self._code_max, codes):
            raise DaqConfigError("accel_g contains NaN: the plant diverged or was not initialised")
        self._store(codes, n)

    def append_rig_substeps(self, n_substeps: int, substep_s: float, plant_vector: np.ndarray,
                            plant_constants: np.ndarray, rows: np.ndarray, g_mps2: float) -> None:
        """Advance the 1:10 rig's kernel ``n_substeps`` substeps and acquire one sample after
        each, in one compiled call (:func:`sim_backend.kernels.rig_daq_tick`): bit for bit
        ``append_accel_g(accel[rows] / g_mps2)`` after
        ``accel = integrate_rig(n_substeps, substep_s, True, ...)``, the same noise draws
        included (the DAQ's own generator, drawn before the plant's substeps instead of after).
        :meth:`sim_backend.plant.RigPlant.advance_sampled` is the caller. An
        ``append_accel_g`` replaced on the instance (the fault injector's DAQ overruns) is
        called instead, with the kernel's accelerations.

        Parameters
        ----------
        n_substeps : int
            Substeps of ``substep_s`` s, one sample each (>= 1).
        substep_s : float
            The plant's substep, s.
        plant_vector, plant_constants : numpy.ndarray
            The plant's kernel vector (advanced in place) and constants.
        rows : numpy.ndarray
            int64 row of the plant's accelerations each channel samples, in channel order.
        g_mps2 : float
            Standard gravity, m/s^2 (the accelerations are divided by it).

        Raises
        ------
        DaqError
            If the stream is not started, or is closed (the plant has advanced, as with
            ``append_accel_g`` after ``advance``).
        DaqConfigError
            If an acceleration is NaN (the plant has advanced).
        """
        if "append_accel_g" in self.__dict__:  # wrapped on the instance (sim_backend.faults' overruns)
            accel = np.empty((3, n_substeps))
            integrate_rig(n_substeps, substep_s, True, plant_vector, plant_constants, accel)
            self.append_accel_g(accel[rows] / g_mps2)
            return
        if not self._started or self._closed:  # as the two calls: the plant moves, the samples are refused
            integrate_rig(n_substeps, substep_s, True, plant_vector, plant_constants, np.empty((3, n_substeps)))
            raise DaqError("SimulatedDaq.append_rig_substeps on a stream that is not running (start() first)")
        noise = self._noise(n_substeps) if self._has_noise else self._no_noise
        codes = np.empty((self._gain_1d.shape[0], n_substeps))
        if rig_daq_tick(n_substeps, substep_s, plant_vector, plant_constants, rows, g_mps2, self._codes_3xn,
                        noise, self.lsb_v, self._code_min, self._code_max, codes):
            raise DaqConfigError("accel_g contains NaN: the plant diverged or was not initialised")
        self._store(codes, n_substeps)

    def _noise(self, n: int) -> np.ndarray:
        """The next ``n`` samples' standard normal draws, shape (n, n_channels): drawn from the
        generator ahead of use, :data:`NOISE_BLOCK_SAMPLES` samples at a time, and handed out in
        order, so the same numbers in the same order as one ``standard_normal((n, n_channels))``
        per call (the generator fills its output in order, one value after the other)."""
        block, used = self._noise_block, self._noise_used
        if used + n > block.shape[0]:
            rest = block[used:]
            fresh = self._rng.standard_normal((max(NOISE_BLOCK_SAMPLES, n - rest.shape[0]), block.shape[1]))
            block = self._noise_block = np.concatenate([rest, fresh]) if rest.shape[0] else fresh
            used = 0
        self._noise_used = used + n
        return block[used:used + n]

    def _store(self, codes: np.ndarray, n: int) -> None:
        """Keep the volts of the next ``n`` samples for :meth:`read` (losses and overruns as
        injected)."""
        first = self._write_index
        self._write_index += n
        if self._drop_remaining:
            dropped = min(self._drop_remaining, n)
            self._drop_remaining -= dropped
            if dropped == n:
                return
            codes = codes[:, dropped:]
            first += dropped
        segments = self._segments
        overrun_at = self._overrun_at_index
        if (
            segments
            and segments[-1][1] == first
            and not (overrun_at is not None and segments[-1][0] < overrun_at <= first)
        ):
            segments[-1][1] = self._write_index
            segments[-1][2].append(codes)
        else:
            segments.append([first, self._write_index, [codes]])

    def inject_gap(self, n_samples: int) -> None:
        """Lose the next ``n_samples`` samples appended (the device acquires them, nobody reads them).

        The block after the loss starts later than the previous one ended, which
        :meth:`read` counts as a gap (or raises, if strict). Samples already appended are
        still delivered, in a block of their own.
        """
        if int(n_samples) != n_samples or n_samples < 0:
            raise DaqConfigError(f"n_samples must be a non-negative integer, got {n_samples!r}")
        self._drop_remaining += int(n_samples)

    def inject_overrun(self, n_samples_lost: int = 0) -> None:
        """Lose the next ``n_samples_lost`` samples and flag the block after them as an overrun.

        Blocks of samples appended before the call are delivered unflagged; the first block
        (possibly empty) at or after the end of the loss has ``overrun=True``.
        """
        self.inject_gap(n_samples_lost)
        self._overrun_at_index = self._write_index + self._drop_remaining

    def _read_internal(self, timeout_s: float) -> DaqBlock:
        if self._closed:
            raise DaqError("read on a closed SimulatedDaq")
        if self._segments:
            first, _, chunks = self._segments.pop(0)
            volts = chunks[0] if len(chunks) == 1 else np.concatenate(chunks, axis=1)
        else:
            # nothing to deliver: during a loss, the next sample that will arrive is the one after
            # it, so one loss is one gap (counted at once), as on the hardware
            first, volts = self._write_index + self._drop_remaining, None
        overrun = self._overrun_at_index is not None and first >= self._overrun_at_index
        if overrun:
            self._overrun_at_index = None
        if volts is None:
            return DaqBlock(
                first,
                self.sample_rate_hz,
                np.empty((len(self.channel_names), 0)),
                self.start_time_s + first / self.sample_rate_hz,
                overrun,
            )
        return DaqBlock(
            first, self.sample_rate_hz, volts, self.start_time_s + first / self.sample_rate_hz, overrun
        )
