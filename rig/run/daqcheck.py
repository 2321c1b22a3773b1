"""``rig daq-check``: a smoke test of the accelerometer chain on the configured backend.

Reads the DAQ for a few seconds with the rig at rest and reports, per channel: mean (V and g),
rms of the AC part (g), min/max (V), the fraction of samples near the range limits, and for the
stream: samples received against expected, gaps and overruns. It fails (exit 1) on a gap or
overrun, a channel stuck at one code (unconnected or dead conditioner), or saturation.
On the lab PC this is the first thing to run after wiring (see docs/daq.md); on the simulated rig
it checks the simulated device the same way.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rig.run.backends import make_backend
from rig.config import RigConfig
from rig.errors import RigConfigError

READ_PERIOD_S = 0.01
MAX_DURATION_S = 3600.0
SATURATION_MARGIN = 0.01  # within 1 % of the range limits counts as saturated
SATURATION_LIMIT = 0.001  # more than 0.1 % of samples saturated fails the check


@dataclass
class ChannelCheck:
    name: str
    mean_v: float
    mean_g: float
    ac_rms_g: float
    min_v: float
    max_v: float
    saturated_fraction: float
    stuck: bool
    #: The longest run of identical consecutive samples (what the supervisor's stuck check counts).
    longest_repeat: int = 0
    #: Samples that are NaN or infinite (left out of the figures above).
    nonfinite: int = 0

    @property
    def ok(self) -> bool:
        return not self.stuck and self.saturated_fraction <= SATURATION_LIMIT and self.nonfinite == 0


@dataclass
class DaqCheck:
    channels: list
    samples: int
    expected_samples: int
    sample_rate_hz: float
    gaps: int
    overruns: int

    @property
    def ok(self) -> bool:
        return self.gaps == 0 and self.overruns == 0 and all(c.ok for c in self.channels)

    def render(self) -> str:
        lines = [f"{'channel':<8} {'mean V':>9} {'mean g':>9} {'ac rms g':>9} {'min V':>8} "
                 f"{'max V':>8} {'sat %':>6}  status"]
        for c in self.channels:
            status = "ok" if c.ok else ("NAN" if c.nonfinite else "SATURATED"
                                        if c.saturated_fraction > SATURATION_LIMIT else "STUCK")
            lines.append(f"{c.name:<8} {c.mean_v:9.4f} {c.mean_g:9.4f} {c.ac_rms_g:9.5f} "
                         f"{c.min_v:8.4f} {c.max_v:8.4f} {100 * c.saturated_fraction:6.2f}  {status}")
        lines.append(f"{self.samples} samples per channel (expected {self.expected_samples}) at "
                     f"{self.sample_rate_hz:g} Hz; {self.gaps} gaps, {self.overruns} overruns: "
                     + ("OK" if self.ok else "FAILED"))
        return "\n".join(lines)


def longest_repeat(values: np.ndarray) -> int:
    """The longest run of identical consecutive values in ``values`` (NaN never repeats)."""
    if values.size == 0:
        return 0
    change = np.flatnonzero(values[1:] != values[:-1])
    edges = np.concatenate(([-1], change, [values.size - 1]))
    return int(np.diff(edges).max())


def check_daq(config: RigConfig, duration_s: float = 5.0) -> DaqCheck:
    """Read the configured DAQ for ``duration_s`` seconds with the rig at rest and check it."""
    if not 0 < duration_s <= MAX_DURATION_S:
        raise RigConfigError(f"--duration must be in (0, {MAX_DURATION_S:g}] s, got {duration_s!r}")
    blocks = []
    backend = make_backend(config)
    backend.open_daq_only()  # no CAN bus: the DAQ chain is checked on its own
    try:
        # the clock starts now, as a run's does: the samples of the set-up are read and dropped,
        # so that the expected count covers exactly the checked time
        backend.start_clock()
        backend.daq.read()
        n_reads = max(1, int(round(duration_s / READ_PERIOD_S)))
        for k in range(1, n_reads + 1):
            backend.advance_to(k * READ_PERIOD_S)
            block = backend.daq.read()
            if block.n_samples:
                blocks.append(block.volts)
        gaps, overruns = backend.daq.gap_count, backend.daq.overrun_count
        rate = backend.daq.sample_rate_hz
        scalings = backend.scalings
    finally:
        backend.close()
    volts = np.concatenate(blocks, axis=1) if blocks else np.empty((len(scalings), 0))
    limit_v = config.daq.range_v * (1.0 - SATURATION_MARGIN)
    channels = []
    for name, all_row, scaling in zip((c.name for c in config.daq.channels), volts, scalings):
        finite = np.isfinite(all_row)
        row = all_row[finite]
        if row.size == 0:
            channels.append(ChannelCheck(name, np.nan, np.nan, np.nan, np.nan, np.nan, 0.0, True,
                                         longest_repeat=int(all_row.size), nonfinite=int(all_row.size)))
            continue
        accel_g = scaling.to_g(row)
        channels.append(ChannelCheck(
            name=name, mean_v=float(row.mean()), mean_g=float(accel_g.mean()),
            ac_rms_g=float(accel_g.std()), min_v=float(row.min()), max_v=float(row.max()),
            saturated_fraction=float(np.mean(np.abs(row) >= limit_v)),
            stuck=bool(row.min() == row.max()), longest_repeat=longest_repeat(all_row),
            nonfinite=int(all_row.size - row.size)))
    expected = int(round(n_reads * READ_PERIOD_S * rate))
    return DaqCheck(channels, int(volts.shape[1]), expected, rate, gaps, overruns)
