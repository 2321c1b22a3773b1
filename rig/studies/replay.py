"""The engine on the hardware path without the simulated plant and ECUs: the frames and DAQ blocks
a simulated run's drivers received (read from its run log) are replayed at the driver boundary,
into the rig PC's CAN bus and its DAQ reader, tick by tick, while the loop thread's own work per
tick is timed (issue 12, goal 1; ``rig bench --only loop``).

What runs is what runs on the lab PC each tick: the network's poll and decode, the DAQ read and
scaling, the estimator and the law, the supervisor, the commands encoded and sent, every record
handed to the run log (a real :class:`rig.log.recorder.RunRecorder` writing an MCAP file in its
writer thread, as in a run). What does not run: the plant, the ECUs, the simulated DAQ device.
"""

from __future__ import annotations

import gc
import time
import uuid
from pathlib import Path

import can
import numpy as np

from drivers.can_bus import LOCAL_INTERFACE, drain, open_bus
from drivers.daq.stream import AnalogInputStream, DaqBlock
from rig.config import RigConfig
from rig.log.reader import RunLog
from rig.log.recorder import RunRecorder
from rig.log.topics import CAN_FRAMES, DAQ_ACCEL
from rig.run.backends import Backend
from rig.run.engine import RunEngine
from rig.run.runner import RECORDER_FLUSH_PERIOD_S, RECORDER_QUEUE_RECORDS, prepare_run


class RecordedInputs:
    """What a run's drivers received, per control tick: CAN frames (``rx``) and DAQ blocks (V).

    Parameters
    ----------
    frames : dict of int to list of can.Message
        Tick index to the frames the rig PC's network polled at that tick.
    blocks : dict of int to numpy.ndarray
        Tick index to the DAQ block read at that tick, V, ``(n_channels, n_samples)``.
    first_sample_index : dict of int to int
        Tick index to the index of that block's first sample.
    n_ticks : int
        Ticks of the recorded run.
    """

    def __init__(self, frames, blocks, first_sample_index, n_ticks):
        self.frames = frames
        self.blocks = blocks
        self.first_sample_index = first_sample_index
        self.n_ticks = n_ticks

    @classmethod
    def from_log(cls, path: str | Path, config: RigConfig) -> "RecordedInputs":
        """Read the received frames (``/can/frames``, direction ``rx``) and the DAQ blocks
        (``/daq/accel``, turned back into volts with the config's sensitivities and biases) of a
        run log written on the virtual clock.

        Parameters
        ----------
        path : str or Path
            A run log of the simulated backend.
        config : RigConfig
            Its configuration (control and DAQ rates, channels, sensitivities).
        """
        period_s = 1.0 / config.control.rate_hz
        samples_per_tick = config.daq.sample_rate_hz / config.control.rate_hz
        channels = config.daq.channels
        frames: dict[int, list] = {}
        blocks: dict[int, np.ndarray] = {}
        first: dict[int, int] = {}
        with RunLog.open(path) as log:
            for record in log.records(CAN_FRAMES):
                for f in record["frames"]:
                    if f["dir"] != "rx":
                        continue
                    tick = int(round(f["time_s"] / period_s))
                    frames.setdefault(tick, []).append(can.Message(
                        timestamp=f["time_s"], arbitration_id=int(f["id"]), is_extended_id=False,
                        data=bytes.fromhex(f["data"])))
            for record in log.records(DAQ_ACCEL):
                index = int(record["first_sample_index"])
                # the block read at tick k ends with the sample of tick k's advance (k >= 1)
                tick = int(round(index / samples_per_tick)) + 1
                volts = np.array([np.asarray(record[f"{c.name}_accel_g"], dtype=float) * c.sensitivity_v_per_g
                                  + c.bias_v for c in channels])
                blocks[tick] = volts
                first[tick] = index
            n_ticks = int(log.summary().get("ticks", 0))
        return cls(frames, blocks, first, n_ticks)


class _ReplayDaq(AnalogInputStream):
    """The DAQ reader fed with recorded blocks: each tick's block, once, at that tick."""

    def __init__(self, channel_names, sample_rate_hz: float, inputs: RecordedInputs):
        super().__init__(channel_names, sample_rate_hz)
        self._inputs = inputs
        self.tick = 0

    def _read_internal(self, timeout_s: float) -> DaqBlock:
        volts = self._inputs.blocks.pop(self.tick, None)
        if volts is None:
            # no samples this tick: the next expected one (the base class's count)
            return DaqBlock(self._next_index, self.sample_rate_hz, np.empty((len(self.channel_names), 0)),
                            (self._next_index + 1) / self.sample_rate_hz)
        first = self._inputs.first_sample_index[self.tick]
        return DaqBlock(first, self.sample_rate_hz, volts, (first + 1) / self.sample_rate_hz)


class ReplayBackend(Backend):
    """Recorded inputs at the driver boundary, on the virtual clock (no pacing, no plant).

    :attr:`loop_cpu_s` and :attr:`loop_wall_s` hold, per tick, the loop thread's CPU time and
    wall time from the end of one :meth:`advance_to` to the start of the next: the engine's
    whole work of that tick, records included, the replay's own work excluded.
    """

    name = "replay"
    clock_kind = "virtual"

    def __init__(self, config: RigConfig, inputs: RecordedInputs):
        super().__init__(config)
        self.inputs = inputs
        self.channel = f"replay-{uuid.uuid4().hex[:12]}"
        self._peer = None
        self._now_s = 0.0
        self.loop_cpu_s: list[float] = []
        self.loop_wall_s: list[float] = []
        self._exit_cpu = None
        self._exit_wall = None

    def _open_bus(self):
        bus = open_bus(LOCAL_INTERFACE, self.channel, None)
        self._peer = open_bus(LOCAL_INTERFACE, self.channel, None)
        return bus

    def _open_daq(self):
        self._daq = _ReplayDaq(list(self.channel_names), self.config.daq.sample_rate_hz, self.inputs)
        return self._daq

    def now_s(self) -> float:
        return self._now_s

    def _advance_to(self, time_s: float) -> float:
        cpu, wall = time.thread_time(), time.perf_counter()
        if self._exit_cpu is not None:
            self.loop_cpu_s.append(cpu - self._exit_cpu)
            self.loop_wall_s.append(wall - self._exit_wall)
        tick = int(round(time_s * self.config.control.rate_hz))
        self._now_s = tick / self.config.control.rate_hz  # a count over a rate, as the virtual clock
        for _ in drain(self._peer, "replay"):
            pass  # the PC's commands and heartbeats: no ECU takes them
        for msg in self.inputs.frames.pop(tick, ()):
            self._peer.send(msg)
        self._daq.tick = tick
        self._exit_cpu, self._exit_wall = time.thread_time(), time.perf_counter()
        return 0.0

    def fixture(self, action: str, **params) -> None:
        """Nothing to move: the recorded inputs already hold the fixture's effect."""

    def _close_internal(self) -> None:
        if self._peer is not None:
            self._peer.shutdown()


def replay_run(config: RigConfig, test: str, case: str, inputs: RecordedInputs, out_path: str | Path):
    """Run ``test``/``case`` through the engine against :class:`ReplayBackend` and a real
    recorder (as :func:`rig.run.runner.run_experiment` assembles them), with the garbage
    collector frozen after the set-up as in a wall-clock run.

    Returns
    -------
    tuple of (RunOutcome, ReplayBackend)
    """
    experiment, _, controller, _ = prepare_run(config, test, case)
    backend = ReplayBackend(config, inputs)
    with backend:
        with RunRecorder(out_path, time.time_ns(), {"test": test, "case": case, "clock": "virtual"},
                         config.to_yaml(), on_full="block", exclusive=True,
                         flush_period_s=RECORDER_FLUSH_PERIOD_S, queue_size=RECORDER_QUEUE_RECORDS) as recorder:
            engine = RunEngine(backend, controller, experiment, recorder,
                               control_rate_hz=config.control.rate_hz,
                               max_torque_nm=config.devices.road_motor.max_torque_nm)
            gc.collect()
            gc.freeze()
            try:
                outcome = engine.run()
            finally:
                gc.unfreeze()
    return outcome, backend
