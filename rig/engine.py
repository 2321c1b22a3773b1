"""The run engine: one loop executes every experiment.

Each control tick (1 kHz by default), in this order (see ../shared/docs/architecture.md):

1. **read**: the CAN network is polled (statuses decoded, ages known) and the DAQ block of all
   samples since the last tick is read and scaled to g;
2. **estimate**: the measurements the controller needs are assembled (no law here needs an
   observer yet);
3. **update**: the controller computes its commands from time, period and measurements;
4. **supervise**: device freshness and fault codes are checked, the motor torque is clamped to
   the configured limit; a stale or faulted device stops the run safely;
5. **write**: the commands go out as CAN frames, the PC heartbeat when due;
6. **record**: everything read, commanded and decided goes to the recorder (its own thread);

then time advances to the next tick: on the simulated backend the plant integrates in
lock-step; with ``realtime`` or on hardware the loop sleeps to the tick's absolute deadline and
counts overruns.
"""

from __future__ import annotations

import contextlib
import gc
import math
import sys
import time
from array import array
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from controllers.base import Commands, StrutCommand
from drivers.daq.accel import scale_block
from rig.errors import DeviceFaultError, DeviceStaleError, RigError, RunAborted, RunInterrupted
from rig.experiments import Experiment, Phase

#: Time after the start before device freshness is enforced, s (first statuses in flight).
STARTUP_GRACE_S = 0.05
#: Ticks the engine keeps commanding the safe state after the run, so the devices see it.
SAFE_STOP_TICKS = 20
#: GIL switch interval in wall-clock runs, s (Python's default is 5 ms).
REALTIME_SWITCH_INTERVAL_S = 2e-4


@dataclass
class LoopStats:
    """Loop timing of a run (lateness after each tick's deadline, compute time per tick)."""

    ticks: int = 0
    overruns: int = 0
    lateness_s: array = field(default_factory=lambda: array("d"))
    compute_s: array = field(default_factory=lambda: array("d"))

    def summary(self) -> dict:
        late = np.frombuffer(self.lateness_s, dtype=float) if self.lateness_s else np.zeros(1)
        comp = np.frombuffer(self.compute_s, dtype=float) if self.compute_s else np.zeros(1)
        return {
            "ticks": self.ticks,
            "overruns": self.overruns,
            "lateness_p50_s": float(np.percentile(late, 50)),
            "lateness_p99_s": float(np.percentile(late, 99)),
            "lateness_p999_s": float(np.percentile(late, 99.9)),
            "lateness_max_s": float(late.max()),
            "compute_p50_s": float(np.percentile(comp, 50)),
            "compute_max_s": float(comp.max()),
        }


@dataclass
class RunOutcome:
    """What a finished run reports."""

    simulated_s: float
    wall_s: float
    stats: dict
    stopped_by: str | None = None
    lock_position_m: float | None = None

    @property
    def speed_ratio(self) -> float:
        return self.simulated_s / self.wall_s if self.wall_s > 0 else math.inf


@contextlib.contextmanager
def _realtime_interpreter():
    """Interpreter settings for a paced loop: hand the GIL back from the recorder's thread
    within 0.2 ms instead of 5 ms, and keep start-up objects out of the garbage collector's
    way (docs/benchmarks.md has the measured effect)."""
    interval = sys.getswitchinterval()
    sys.setswitchinterval(REALTIME_SWITCH_INTERVAL_S)
    gc.collect()
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()
        sys.setswitchinterval(interval)


def _phase_schedule(experiment: Experiment, period_s: float):
    """(start tick, phase) for every phase, the ticks rounded to the control period."""
    schedule, t = [], 0.0
    for phase in experiment.phases:
        schedule.append((int(round(t / period_s)), phase))
        t += phase.duration_s
    return schedule, int(round(t / period_s))


class RunEngine:
    """Execute an experiment on a backend with a controller, recording everything.

    Parameters
    ----------
    backend : rig.backends.Backend
        An opened backend.
    controller : controllers.base.Controller
    experiment : rig.experiments.Experiment
    recorder : rig.recorder.RunRecorder or None
    control_rate_hz : float
        Control loop rate, Hz.
    max_torque_nm : float
        Software limit on the motor shaft torque command, N m.
    progress : callable(simulated_s, total_s), optional
        Called about every simulated second.
    """

    def __init__(self, backend, controller, experiment: Experiment, recorder, *,
                 control_rate_hz: float, max_torque_nm: float,
                 progress: Callable[[float, float], None] | None = None):
        self.backend = backend
        self.controller = controller
        self.experiment = experiment
        self.recorder = recorder
        self.period_s = 1.0 / control_rate_hz
        self.max_torque_nm = max_torque_nm
        self.progress = progress
        self.stats = LoopStats()
        self._channel_keys = [f"{n}_accel_g" for n in backend.channel_names]
        self._latest_g = {k: math.nan for k in self._channel_keys}
        self._last_motor_status = None
        self._last_strut_status = None
        self._motor_enabled = False

    # -- helpers ----------------------------------------------------------------------------
    def _record(self, topic: str, time_s: float, record: dict) -> None:
        if self.recorder is not None:
            self.recorder.write(topic, time_s, record)

    def _read(self, t: float) -> dict:
        network = self.backend.network
        network.poll()
        block = self.backend.daq.read()
        if block.n_samples:
            accel_g = scale_block(block, self.backend.scalings)
            record = {"time_s": block.first_sample_time_s,
                      "first_sample_index": block.first_sample_index,
                      "sample_rate_hz": block.sample_rate_hz, "overrun": bool(block.overrun)}
            for key, row in zip(self._channel_keys, accel_g):
                record[key] = row.tolist()
                self._latest_g[key] = float(row[-1])
            self._record("/daq/accel", block.first_sample_time_s, record)
        meas = dict(self._latest_g)
        motor, strut = self.backend.motor.status, self.backend.strut.status
        nan = math.nan
        meas["crank_angle_rad"] = motor.crank_angle_rad if motor else nan
        meas["crank_speed_rad_s"] = motor.crank_speed_rad_s if motor else nan
        meas["strut_position_m"] = strut.position_m if strut else nan
        meas["strut_velocity_mps"] = strut.velocity_mps if strut else nan
        meas["strut_force_n"] = strut.force_n if strut else nan
        if motor is not None and motor is not self._last_motor_status:
            self._last_motor_status = motor
            self._record("/motor/status", t, {
                "time_s": t, "crank_angle_rad": motor.crank_angle_rad,
                "crank_speed_rad_s": motor.crank_speed_rad_s, "current_a": motor.current_a,
                "state": str(motor.state), "fault_code": int(motor.fault_code),
                "counter": int(motor.counter), "age_s": self.backend.motor.status_age_s(t)})
        if strut is not None and strut is not self._last_strut_status:
            self._last_strut_status = strut
            self._record("/strut/status", t, {
                "time_s": t, "position_m": strut.position_m, "velocity_mps": strut.velocity_mps,
                "force_n": strut.force_n, "state": str(strut.state),
                "fault_code": int(strut.fault_code), "counter": int(strut.counter),
                "age_s": self.backend.strut.status_age_s(t)})
        return meas

    def _supervise(self, t: float) -> None:
        if t < STARTUP_GRACE_S:
            return
        for driver, label in ((self.backend.motor, "road motor"), (self.backend.strut, "control strut")):
            if not driver.is_fresh(t):
                age = driver.status_age_s(t)
                raise DeviceStaleError(
                    f"{label} status is stale ({age * 1000:.1f} ms old) at t = {t:.3f} s")
            status = driver.status
            if status is not None and status.fault_code:
                raise DeviceFaultError(f"{label} reports fault code {status.fault_code} at t = {t:.3f} s")

    def _write_motor(self, t: float, phase: Phase, elapsed_s: float) -> None:
        motor = self.backend.motor
        if phase.motor.mode == "torque":
            torque = phase.motor.torque_at(elapsed_s, phase.duration_s)
            if not math.isfinite(torque):
                raise RunAborted(f"non-finite motor torque command {torque!r} at t = {t:.3f} s")
            torque = max(-self.max_torque_nm, min(self.max_torque_nm, torque))
            if not self._motor_enabled:
                motor.enable()
                self._motor_enabled = True
            motor.command_torque(torque)
            self._record("/motor/command", t, {"time_s": t, "mode": "torque", "torque_nm": torque})
        else:
            motor.disable()
            self._motor_enabled = False
            self._record("/motor/command", t, {"time_s": t, "mode": "disabled", "torque_nm": 0.0})

    def _write_strut(self, t: float, command: StrutCommand | None) -> None:
        if command is None:
            return
        if command.mode == "lock":
            if not math.isfinite(command.position_m):
                raise RunAborted(f"non-finite strut lock position {command.position_m!r} at t = {t:.3f} s")
            self.backend.strut.lock(command.position_m)
        else:
            self.backend.strut.release()
        self._record("/strut/command", t, {"time_s": t, "mode": command.mode,
                                           "position_m": command.position_m})

    def _safe_state(self, t: float, lock_position_m: float | None) -> None:
        """Motor disabled, strut locked at ``lock_position_m`` (where it was when the stop began)."""
        self.backend.motor.disable()
        self._motor_enabled = False
        self._record("/motor/command", t, {"time_s": t, "mode": "disabled", "torque_nm": 0.0})
        if lock_position_m is not None:
            self._write_strut(t, StrutCommand("lock", lock_position_m))

    # -- the loop ---------------------------------------------------------------------------
    def run(self) -> RunOutcome:
        """Run the experiment to its end (or to a safe stop) and return the outcome.

        Raises
        ------
        DeviceStaleError, DeviceFaultError
            A device went silent or faulted; the rig was brought to the safe state first.
        RunInterrupted
            Ctrl-C; the rig was brought to the safe state and the log finished first.
        """
        backend, dt = self.backend, self.period_s
        schedule, end_tick = _phase_schedule(self.experiment, dt)
        self.controller.reset()
        if backend.clock_kind == "wall":
            with _realtime_interpreter():
                return self._run(schedule, end_tick)
        return self._run(schedule, end_tick)

    def _run(self, schedule, end_tick: int) -> RunOutcome:
        backend, dt = self.backend, self.period_s
        wall0 = time.perf_counter()
        next_progress = 1.0
        phase_index = -1
        phase_start_tick = 0
        stopped_by = None
        tick = 0
        t = 0.0
        try:
            while tick <= end_tick:
                t = tick * dt
                lateness = backend.advance_to(t)
                c0 = time.perf_counter()
                while phase_index + 1 < len(schedule) and schedule[phase_index + 1][0] <= tick:
                    if phase_index >= 0:
                        self._record("/phase", t, {"time_s": t, "name": schedule[phase_index][1].name,
                                                   "event": "end"})
                    phase_index += 1
                    phase_start_tick, phase = schedule[phase_index]
                    self._record("/phase", t, {"time_s": t, "name": phase.name, "event": "start"})
                    if phase.fixture:
                        backend.fixture(phase.fixture, **phase.fixture_params)
                phase = schedule[phase_index][1]
                measurements = self._read(t)
                commands: Commands = self.controller.update(t, dt, measurements)
                self._supervise(t)
                self._write_motor(t, phase, (tick - phase_start_tick) * dt)
                self._write_strut(t, commands.strut)
                backend.network.tick(t)
                compute_s = time.perf_counter() - c0
                overrun = backend.clock_kind == "wall" and lateness > dt
                self.stats.ticks += 1
                self.stats.overruns += int(overrun)
                self.stats.lateness_s.append(lateness)
                self.stats.compute_s.append(compute_s)
                self._record("/can/frames", t, {"time_s": t, "frames": [
                    {"time_s": f.time_s, "id": f.arbitration_id, "data": f.data.hex(), "dir": f.direction}
                    for f in backend.network.drain_frame_log()]})
                self._record("/loop/timing", t, {"time_s": t, "tick": tick, "lateness_s": lateness,
                                                 "compute_s": compute_s, "overrun": overrun})
                if self.progress is not None and t >= next_progress:
                    self.progress(t, end_tick * dt)
                    next_progress += 1.0
                tick += 1
            self._record("/phase", t, {"time_s": t, "name": schedule[phase_index][1].name, "event": "end"})
        except KeyboardInterrupt:
            stopped_by = "interrupt"
        except (DeviceStaleError, DeviceFaultError) as err:
            self._stop_on_error(t, tick, wall0, f"supervisor: {err}")
            raise
        except RigError as err:
            self._stop_on_error(t, tick, wall0, str(err))
            raise
        except Exception as err:
            self._stop_on_error(t, tick, wall0, f"{type(err).__name__}: {err}")
            raise RunAborted(f"run aborted at t = {t:.3f} s ({type(err).__name__}: {err}); "
                             "the rig was stopped safely") from err
        outcome = self._finish(t, tick, wall0, stopped_by)
        if stopped_by == "interrupt":
            raise RunInterrupted(f"run interrupted at t = {t:.3f} s; the rig was stopped safely")
        return outcome

    def _stop_on_error(self, t: float, tick: int, wall0: float, reason: str) -> None:
        """Record why the run stops and bring the rig to the safe state."""
        self._record("/supervisor/event", t, {"time_s": t, "action": "controlled_stop", "reason": reason})
        self._finish(t, tick, wall0, reason)

    def _finish(self, t: float, tick: int, wall0: float, stopped_by: str | None) -> RunOutcome:
        """Command the safe state for :data:`SAFE_STOP_TICKS` ticks so the devices see it."""
        backend, dt = self.backend, self.period_s
        strut = backend.strut.status
        lock_position_m = strut.position_m if strut is not None and math.isfinite(strut.position_m) else None
        try:
            for extra in range(1, SAFE_STOP_TICKS + 1):
                ts = (tick + extra) * dt
                backend.advance_to(ts)
                backend.network.poll()
                backend.daq.read()
                self._safe_state(ts, lock_position_m)
                backend.network.tick(ts)
                backend.network.drain_frame_log()
        except Exception as err:  # noqa: BLE001 - the devices stop on stale commands anyway
            if stopped_by is None:
                raise
            self._record("/supervisor/event", t, {
                "time_s": t, "action": "safe_stop_incomplete",
                "reason": f"{type(err).__name__}: {err}; the devices stop on their command timeout"})
        wall_s = time.perf_counter() - wall0
        outcome = RunOutcome(
            simulated_s=t, wall_s=wall_s, stats=self.stats.summary(), stopped_by=stopped_by,
            lock_position_m=getattr(self.controller, "lock_position_m", None))
        return outcome
