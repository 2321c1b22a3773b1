"""The run engine: one loop executes every experiment.

Each control tick (1 kHz by default), in this order (docs/architecture.md):

1. **read**: the CAN network is polled (statuses decoded, ages known) and the DAQ block of all
   samples since the last tick is read and scaled to g; each device's driver gives its
   measurements and the log record of a new status;
2. **estimate**: the measurements the controller needs are assembled (no law here needs an
   observer yet);
3. **update**: the controller computes its commands from time, period and measurements;
4. **supervise**: the safety supervisor (:mod:`rig.run.supervisor`) checks limits, sensors, DAQ
   continuity, loop timing and device freshness and faults; the engine applies its most severe
   action (indicate: log; hold: keep the last safe command; controlled stop: ramp the motor
   torque to zero and lock the strut, end the run; power off: disable the drives at once, end
   the run); the motor torque is clamped to the configured limit;
5. **write**: the commands go out as CAN frames, the PC heartbeat when due;
6. **record**: everything read, commanded and decided is published to the run's subscribers
   (:mod:`rig.run.subscribers`: the run log, whose recorder writes on its own thread; the
   progress display; ...);

then time advances to the next tick: on the simulated backend the plant integrates in
lock-step; with ``realtime`` or on hardware the loop sleeps to the tick's absolute deadline and
counts overruns.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import gc
import math
import os
import sys
import time
from array import array
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from controllers.base import SETPOINT_KINDS, Commands, StrutCommand
from drivers.daq.accel import BlockScaler
from drivers.motor import RoadMotorDriver
from drivers.network import StatusDevice
from drivers.strut import ControlStrutDriver, StrutDriveMonitor, StrutTravelMonitor
from rig.errors import (DeviceFaultError, DeviceStaleError, RigError, RunAborted, RunInterrupted, SafetyStop,
                        StopIncomplete)
from rig.log import topics
from rig.run.experiments import Experiment, Phase
from rig.run.latch import latch_folder, write_latch
from rig.run.subscribers import RecorderSubscriber, fan_out
from rig.run.supervisor import STOP_ACTIONS, DeviceHealth, LoopHealth, SafetyEvent, Supervisor

#: The devices the engine reads every tick, in this order (the order of their measurement keys
#: and of their status records in the log): the backend's attribute, the driver's class, the
#: topic of its status records, and whether a backend without the device still gives its
#: measurement keys (NaN). The road motor's and the strut drive's are always there (the
#: supervisor checks them on every model); the travel monitor's only where it is fitted (the
#: vehicle models: a law tells them by these keys). The travel monitor comes after the strut:
#: its horizontal force is ``strut_force_n`` (``StrutTravelMonitor.measure_into``).
DEVICES = (
    ("motor", RoadMotorDriver, topics.MOTOR_STATUS, True),
    ("strut", ControlStrutDriver, topics.STRUT_STATUS, True),
    ("strut_drive", StrutDriveMonitor, topics.STRUT_DRIVE, True),
    ("strut_travel", StrutTravelMonitor, topics.STRUT_TRAVEL, False),
)
_tuple_new = tuple.__new__
#: Ticks the engine keeps commanding the safe state after the run, so the devices see it.
SAFE_STOP_TICKS = 20
#: GIL switch interval in wall-clock runs, s (Python's default is 5 ms).
REALTIME_SWITCH_INTERVAL_S = 2e-4

# -- stop confirmation (docs/safety.md, "Confirmed stops") ----------------------------------
#: A stop is confirmed once every check below has held over this many consecutive control ticks
#: (the window: 20 ms at 1 kHz).
STOP_WINDOW_TICKS = SAFE_STOP_TICKS
#: The crank is at rest: the motor status's crank speed at most this, rad/s.
STOP_CRANK_REST_RAD_S = 0.01
_CRANK_TURNING = "the crank is still turning"
#: ... and its crank angle moves at most this over the window, rad (about 10 encoder counts).
STOP_CRANK_ANGLE_SPREAD_RAD = 1e-3
#: ... and the road accelerometer (on the slider the crank drives) is quiet: rms over the window
#: at most this, g (the analysis's noise floor: noise 0.002 g at rest; the crank at 10 rad/s
#: gives 0.14 g rms, at 5 rad/s 0.03 g over 20 ms).
STOP_ROAD_REST_G_RMS = 0.01
#: The locked strut holds: its reported position moves at most this over the window, m.
STOP_STRUT_HOLD_M = 1e-4
#: What the operator must do after a stop that was not confirmed (the end of ``INCOMPLETE: ...``).
OPERATOR_ACTION = ("press the hardwired emergency stop, then check that the crank is at rest and the strut "
                   "holds before anyone approaches the rig; fix the cause before the next run")


@dataclass
class LoopStats:
    """Loop timing of a run (lateness after each tick's deadline, compute time per tick)."""

    ticks: int = 0
    overruns: int = 0
    lateness_s: array = field(default_factory=lambda: array("d"))
    compute_s: array = field(default_factory=lambda: array("d"))
    safety: dict = field(default_factory=dict)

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
            **self.safety,
        }


@dataclass
class RunOutcome:
    """What a finished run reports."""

    simulated_s: float
    wall_s: float
    stats: dict
    stopped_by: str | None = None
    lock_position_m: float | None = None
    safety: dict = field(default_factory=dict)
    #: The final stop was confirmed (crank at rest, strut locked and holding): always true on a
    #: returned outcome, since a stop that is not confirmed raises (``stop_result`` ``"incomplete"``).
    stop_confirmed: bool = True

    @property
    def speed_ratio(self) -> float:
        return self.simulated_s / self.wall_s if self.wall_s > 0 else math.inf


def _warn(message: str) -> None:
    print(f"rig: warning: {message}", file=sys.stderr, flush=True)


@contextlib.contextmanager
def _realtime_privileges(realtime_priority: int | None, lock_memory: bool):
    """``SCHED_FIFO`` at ``realtime_priority`` and ``mlockall`` for a paced loop, when the config
    asks for them (``control.realtime_priority``, ``control.lock_memory``) and the user has the
    rights; one warning line each when not, never an error. Restored afterwards."""
    previous = None
    locked = False
    if realtime_priority is not None:
        if not hasattr(os, "sched_setscheduler"):
            _warn("control.realtime_priority: SCHED_FIFO is not available on this platform; "
                  "running with the default scheduler")
        else:
            try:
                previous = (os.sched_getscheduler(0), os.sched_getparam(0))
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(realtime_priority)))
            except OSError as err:
                previous = None
                _warn(f"control.realtime_priority {realtime_priority}: SCHED_FIFO not permitted "
                      f"({err.strerror or err}); running with the default scheduler")
    if lock_memory:
        libc = _libc()
        if libc is None or libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) != 0:
            errno = ctypes.get_errno() if libc is not None else 0
            _warn(f"control.lock_memory: mlockall not permitted ({os.strerror(errno) if errno else 'no libc'}); "
                  "running with unlocked memory")
        else:
            locked = True
    try:
        yield
    finally:
        if locked:
            libc.munlockall()
        if previous is not None:
            try:
                os.sched_setscheduler(0, previous[0], previous[1])
            except OSError:
                pass  # leaving SCHED_FIFO needs no rights; nothing else to restore


_MCL_CURRENT, _MCL_FUTURE = 1, 2  # <sys/mman.h> on Linux


def _libc():
    """The C library (for ``mlockall``), or None where it cannot be loaded."""
    name = ctypes.util.find_library("c")
    try:
        return ctypes.CDLL(name, use_errno=True) if name else None
    except OSError:
        return None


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


class StopConfirmation:
    """Whether a stop reached the safe state, judged from the devices' reports and the sensors
    over the last :data:`STOP_WINDOW_TICKS` control ticks.

    Confirmed when, in every tick of the window: the road motor's status is fresh, its drive
    ``disabled`` (or ``fault``: stopped by itself) with the crank speed at most
    :data:`STOP_CRANK_REST_RAD_S`; the control strut's status is fresh and ``locked`` (``fault``:
    the strut's own stop holds it; ``released`` after a power off); and over the window: the
    crank angle moves at most :data:`STOP_CRANK_ANGLE_SPREAD_RAD`, the road accelerometer's rms
    (its finite samples, where it could be read) is at most :data:`STOP_ROAD_REST_G_RMS` (the
    1:10 rig: a drive that lies about its crank still shakes the road generator; without road
    samples the crank's rest rests on the motor's status), and a locked strut's position moves
    at most :data:`STOP_STRUT_HOLD_M`.

    Parameters
    ----------
    backend : rig.run.backends.Backend
        The opened backend (its ``motor`` and ``strut`` drivers; no motor: a vehicle model).
    action : str
        ``"controlled_stop"`` (strut locked) or ``"power_off"`` (strut released).
    road_index : int or None
        Row of the road accelerometer in the DAQ blocks (None: no road generator to watch).
    """

    def __init__(self, backend, action: str, road_index: int | None):
        self.motor = backend.motor
        self.strut = backend.strut if backend.has_control_mass else None
        self.road_index = road_index if self.motor is not None else None
        self.action = action
        self._ticks: deque = deque(maxlen=STOP_WINDOW_TICKS)

    def restart(self, action: str) -> None:
        """A different safe state from now on (a second interrupt powered the drives off)."""
        self.action = action
        self._ticks.clear()

    def observe(self, t: float, block_g, read_ok: bool) -> None:
        """Take one tick: the statuses the drivers hold at ``t`` and the DAQ block of the tick
        (scaled to g; None: no samples), ``read_ok`` false when reading the rig failed."""
        problems, angle, position, turning = [], None, None, 0.0
        motor = self.motor
        if motor is not None:
            status = motor.status
            if status is None or not motor.is_fresh(t):
                problems.append("the road motor's status is stale")
            else:
                if status.state not in ("disabled", "fault"):
                    problems.append(f"the road motor reports {status.state}, not disabled")
                if not abs(status.crank_speed_rad_s) <= STOP_CRANK_REST_RAD_S:
                    problems.append(_CRANK_TURNING)
                    turning = status.crank_speed_rad_s
                angle = status.crank_angle_rad
        road = None
        if self.road_index is not None and read_ok and block_g is not None:
            road = np.asarray(block_g[self.road_index], dtype=float)
            road = road[np.isfinite(road)]
        strut = self.strut
        if strut is not None:
            status = strut.status
            wanted = ("released", "fault") if self.action == "power_off" else ("locked", "fault")
            if status is None or not strut.is_fresh(t):
                problems.append("the control strut's status is stale")
            elif status.state not in wanted:
                problems.append(f"the control strut reports {status.state}, not {wanted[0]}")
            elif status.state != "released":
                position = status.position_m
        self._ticks.append((problems, angle, road, position, turning))

    def problems(self) -> list[str]:
        """What is not confirmed over the window (empty: the stop is confirmed)."""
        ticks = self._ticks
        if len(ticks) < STOP_WINDOW_TICKS:
            return [f"the safe state was reported for {len(ticks)} of {STOP_WINDOW_TICKS} ticks"]
        found: list[str] = []
        for problems, *_ in ticks:
            found.extend(p for p in problems if p not in found)
        if _CRANK_TURNING in found:  # one clause however many ticks it turned on: the fastest
            fastest = max((t[4] for t in ticks), key=abs)
            found[found.index(_CRANK_TURNING)] = f"{_CRANK_TURNING} ({fastest:.2f} rad/s at most)"
        angles = [a for _, a, _, _, _ in ticks if a is not None]
        if len(angles) > 1:
            moved = np.angle(np.exp(1j * (np.asarray(angles) - angles[0])))  # unwrapped about the first
            if not float(moved.max() - moved.min()) <= STOP_CRANK_ANGLE_SPREAD_RAD:
                found.append(f"the crank angle is still advancing ({float(moved.max() - moved.min()):.3f} rad "
                             f"in {STOP_WINDOW_TICKS} ticks)")
        samples = [r for _, _, r, _, _ in ticks if r is not None and r.size]
        if samples:  # none (the DAQ lost, NaN samples): the crank's rest rests on the motor's status
            rms_g = float(np.sqrt(np.mean(np.square(np.concatenate(samples)))))
            if not rms_g <= STOP_ROAD_REST_G_RMS:
                found.append(f"the road accelerometer is not quiet ({rms_g:.3f} g rms)")
        positions = [p for _, _, _, p, _ in ticks if p is not None]
        if len(positions) > 1 and not max(positions) - min(positions) <= STOP_STRUT_HOLD_M:
            found.append(f"the strut's position is not holding ({(max(positions) - min(positions)) * 1e3:.2f} mm "
                         f"in {STOP_WINDOW_TICKS} ticks)")
        return found

    def confirmed(self) -> bool:
        """Every check held over a full window."""
        return not self.problems()


class _Device:
    """A device the engine reads each tick: its driver, the topic of its status records and the
    status last recorded (a new one is recorded once)."""

    __slots__ = ("driver", "topic", "recorded")

    def __init__(self, driver, topic: str):
        self.driver = driver
        self.topic = topic
        self.recorded = None


def _phase_schedule(experiment: Experiment, period_s: float):
    """(start tick, phase) for every phase, the ticks rounded to the control period."""
    schedule, t = [], 0.0
    for phase in experiment.phases:
        schedule.append((int(round(t / period_s)), phase))
        t += phase.duration_s
    return schedule, int(round(t / period_s))


class RunEngine:
    """Execute an experiment on a backend with a controller, publishing every record of the run
    to its subscribers (:mod:`rig.run.subscribers`).

    Parameters
    ----------
    backend : rig.run.backends.Backend
        An opened backend.
    controller : controllers.base.Controller
    experiment : rig.run.experiments.Experiment
    recorder : rig.log.recorder.RunRecorder or None
        The run log: the first subscriber (a :class:`~rig.run.subscribers.RecorderSubscriber`:
        a log that fails stops the run), and the folder where a supervisor stop latches its
        fault. ``None``: no log.
    control_rate_hz : float
        Control loop rate, Hz.
    max_torque_nm : float
        Software limit on the motor shaft torque command, N m.
    subscribers : sequence, optional
        More listeners, after the log, in order: objects with ``on_record(topic, time_s,
        record)`` (every record) and/or ``on_progress(simulated_s, total_s)`` (about every
        simulated second), e.g. the CLI's progress display.
    supervisor : rig.run.supervisor.Supervisor, optional
        Default: one built from ``backend.config``.
    """

    def __init__(self, backend, controller, experiment: Experiment, recorder=None, *,
                 control_rate_hz: float, max_torque_nm: float, subscribers: Sequence = (),
                 supervisor: Supervisor | None = None):
        self.backend = backend
        self.controller = controller
        self.experiment = experiment
        self.recorder = recorder
        self.subscribers = ([RecorderSubscriber(recorder)] if recorder is not None else []) + list(subscribers)
        # looked up once: the loop calls the hooks, never getattr
        self._publish = fan_out([s.on_record for s in self.subscribers if hasattr(s, "on_record")])
        self._progress_hooks = tuple(s.on_progress for s in self.subscribers if hasattr(s, "on_progress"))
        self.period_s = 1.0 / control_rate_hz
        self.max_torque_nm = max_torque_nm
        self.stats = LoopStats()
        self._channel_keys = [f"{n}_accel_g" for n in backend.channel_names]
        self._scale = BlockScaler(backend.scalings)  # volts to g, the scalings' columns made once
        self._daq_offset_s = 0.0  # DAQ clock time of tick 0 (wall-clock runs), s
        # each tick's measurements start as a copy of this: the latest DAQ sample of every
        # channel, then every device's keys (NaN; a present device's driver fills its own)
        self._measurements = {k: math.nan for k in self._channel_keys}
        self._devices = []
        for attribute, driver_class, topic, always in DEVICES:
            driver = getattr(backend, attribute, None)
            if driver is not None or always:
                self._measurements.update(dict.fromkeys(driver_class.measurement_names, math.nan))
            if driver is not None:
                self._devices.append(_Device(driver, topic))
        #: (supervisor's device name, driver) of every status source the backend has, in the
        #: supervisor's order
        #: ``age_inline``: the driver's ``status_age_s`` is :class:`drivers.network.StatusDevice`'s,
        #: which the engine computes from the status it reads anyway
        self._status_sources = tuple(
            (device, driver, getattr(type(driver), "status_age_s", None) is StatusDevice.status_age_s)
            for device, driver in (
                ("road_motor", backend.motor), ("control_strut", backend.strut),
                ("strut_travel", getattr(backend, "strut_travel", None)),
                ("strut_drive", getattr(backend, "strut_drive", None)))
            if driver is not None)
        #: device -> (its status last checked, the status's fault code as int, state as str)
        self._reported: dict = {}
        self._motor_enabled = False
        self.supervisor = supervisor if supervisor is not None else Supervisor(backend.config)
        self.stats.safety = self.supervisor.counts
        self.stop_ramp_s = self.supervisor.safety.stop_ramp_s
        self._block_g = None
        self._block_rows = None  # self._block_g.tolist()
        self._torque_sent_nm = 0.0
        self._strut_sent: StrutCommand | None = None
        self._safe_torque_nm: float | None = None
        self._safe_strut: StrutCommand | None = None
        self.estimator = getattr(controller, "estimator", None)
        self._last_commands: Commands | None = None
        self._setpoint_sent = None
        self._safe_setpoint = None
        self._stopping = False  # a safe stop is under way: nothing may interrupt it
        self._second_interrupt = False  # a second Ctrl-C during a stop powered the drives off
        self._stop_read_failed = False
        self._road_index = (self._channel_keys.index("road_accel_g") if "road_accel_g" in self._channel_keys
                            else None)
        #: How the last stop ended: None (no stop yet), True (confirmed), False (not confirmed:
        #: :attr:`stop_incomplete` says what, in the ``INCOMPLETE: ...`` line).
        self.stop_confirmed: bool | None = None
        self.stop_incomplete: str | None = None

    # -- helpers ----------------------------------------------------------------------------
    @property
    def _stopping(self) -> bool:
        """A safe stop is under way: nothing may interrupt it (a failing subscriber included)."""
        return self._stop_under_way

    @_stopping.setter
    def _stopping(self, value: bool) -> None:
        self._stop_under_way = value
        # no stop under way: a record goes to the subscribers directly (one call less per record);
        # in a stop, through _record_in_stop, which passes a failing subscriber over
        self._record = self._record_in_stop if value else self._publish

    def _record_in_stop(self, topic: str, time_s: float, record: dict) -> None:
        """Publish one record to every subscriber (``self._record`` during a stop). A subscriber
        that fails (the run log) stops the run; once a stop is under way it is passed over: the
        stop goes on (unlogged)."""
        try:
            self._publish(topic, time_s, record)
        except Exception:
            if not self._stopping:
                raise

    def _read(self, t: float) -> dict:
        network = self.backend.network
        network.poll()
        block = self.backend.daq.read()
        latest = self._measurements
        if block.n_samples:
            accel_g = self._scale(block)
            self._block_g = accel_g
            block_time_s = block.first_sample_time_s - self._daq_offset_s
            record = {"time_s": block_time_s,
                      "first_sample_index": block.first_sample_index,
                      "sample_rate_hz": block.sample_rate_hz, "overrun": bool(block.overrun)}
            rows = self._block_rows = accel_g.tolist()  # one tolist for the block: the record, the supervisor
            for key, row in zip(self._channel_keys, rows):
                record[key] = row
                latest[key] = row[-1]
            self._record(topics.DAQ_ACCEL, block_time_s, record)
        else:
            self._block_g = self._block_rows = None
        meas = dict(latest)
        for device in self._devices:
            driver = device.driver
            driver.measure_into(meas)
            status = driver.status
            if status is not None and status is not device.recorded:
                device.recorded = status
                self._record(device.topic, t, driver.status_record(t))
        return meas

    def _supervise(self, t: float, meas: dict, torque_request_nm: float | None,
                   strut_command: StrutCommand | None, lateness_s: float, overrun: bool) -> str | None:
        """Run the supervisor on this tick, record its events, return the action in force."""
        backend = self.backend
        if strut_command is None:
            strut_command = self._strut_sent
        lock_m = strut_command.position_m if strut_command is not None and strut_command.mode == "lock" else math.nan
        checked = {
            "crank_speed_rad_s": meas["crank_speed_rad_s"],
            "motor_current_a": meas["motor_current_a"],
            "motor_torque_nm": 0.0 if torque_request_nm is None else torque_request_nm,
            "strut_position_m": meas["strut_position_m"],
            "strut_velocity_mps": meas["strut_velocity_mps"],
            "strut_force_n": meas["strut_force_n"],
            "strut_current_a": meas["strut_current_a"],
            "strut_lock_command_m": lock_m,
            "suspension_travel_m": meas.get("suspension_travel_m", math.nan),
            "vertical_force_n": meas.get("vertical_force_n", math.nan),
        }
        statuses = {}
        reported = self._reported
        for device, driver, age_inline in self._status_sources:
            status = driver.status
            fault_and_state = reported.get(device)
            if fault_and_state is None or fault_and_state[0] is not status:  # a new status (frozen)
                fault_and_state = reported[device] = (
                    status, int(status.fault_code) if status is not None else 0,
                    str(status.state) if status is not None else None)
            # StatusDevice.status_age_s written out (the drivers that use it), its result exactly
            age_s = (driver.status_age_s(t) if not age_inline else
                     math.inf if status is None else t - status.received_s)
            # DeviceHealth(...) without its generated __new__'s Python frame: the same tuple
            statuses[device] = _tuple_new(DeviceHealth, (age_s, driver.status_timeout_s,
                                                         fault_and_state[1], fault_and_state[2]))
        network, daq = backend.network, backend.daq
        loop = _tuple_new(LoopHealth, (lateness_s, overrun, daq.gap_count, daq.overrun_count,
                                       getattr(network, "unknown_count", 0) + getattr(network, "malformed_count", 0)))
        for event in self.supervisor.check(t, checked, self._block_g, statuses, loop, block_rows=self._block_rows):
            self._record(topics.SAFETY_EVENT, t, event.record())
        return self.supervisor.action

    def _motor_request(self, t: float, phase: Phase, elapsed_s: float) -> float | None:
        """The torque the phase asks for, N m (``None``: motor disabled)."""
        if phase.motor.mode != "torque":
            return None
        torque = phase.motor.torque_at(elapsed_s, phase.duration_s)
        if not math.isfinite(torque):
            raise RunAborted(f"non-finite motor torque command {torque!r} at t = {t:.3f} s")
        return torque

    def _send_motor(self, t: float, torque_nm: float | None) -> None:
        motor = self.backend.motor
        if motor is None:
            if torque_nm is not None:
                raise RunAborted(f"this experiment drives the road motor, which the "
                                 f"{self.backend.model_name} model does not have")
            return
        if torque_nm is not None:
            torque = max(-self.max_torque_nm, min(self.max_torque_nm, torque_nm))
            if not self._motor_enabled:
                motor.enable(torque)  # one command frame (CANopen: one control cycle) in this tick
                self._motor_enabled = True
            else:
                motor.command_torque(torque)
            self._torque_sent_nm = torque
            self._record(topics.MOTOR_COMMAND, t, {"time_s": t, "mode": "torque", "torque_nm": torque})
        else:
            motor.disable()
            self._motor_enabled = False
            self._torque_sent_nm = 0.0
            self._record(topics.MOTOR_COMMAND, t, {"time_s": t, "mode": "disabled", "torque_nm": 0.0})

    def _write_strut(self, t: float, command: StrutCommand | None) -> None:
        if command is None:
            return
        if command.mode == "lock":
            if not math.isfinite(command.position_m):
                raise RunAborted(f"non-finite strut lock position {command.position_m!r} at t = {t:.3f} s")
            self.backend.strut.lock(command.position_m)
        else:
            self.backend.strut.release()
        self._strut_sent = command
        self._record(topics.STRUT_COMMAND, t, {"time_s": t, "mode": command.mode,
                                               "position_m": command.position_m})

    def _write_setpoint(self, t: float, setpoint) -> None:
        """Send the force elements' setpoint (``None``: nothing new this tick; ``"none"``: make
        them passive)."""
        if setpoint is None:
            return
        strut = self.backend.strut
        if setpoint == "none":
            strut.passive_setpoint()
            self._setpoint_sent = "none"
            self._record(topics.STRUT_SETPOINT, t, {"time_s": t, "kind": "none"})
            return
        kind = SETPOINT_KINDS.get(type(setpoint), "").partition(".")[2]
        if kind == "modulation":
            values = (setpoint.damping_n_s_per_m, setpoint.stiffness_n_per_m)
            record = {"damping_n_s_per_m": values[0], "stiffness_n_per_m": values[1]}
        elif kind in ("valve", "damper"):
            values = (setpoint.vertical_current_a, setpoint.horizontal_current_a)
            record = {"vertical_current_a": values[0], "horizontal_current_a": values[1]}
        else:
            raise RunAborted(f"unknown setpoint command {setpoint!r} at t = {t:.3f} s")
        if not all(math.isfinite(v) for v in values):
            raise RunAborted(f"non-finite {kind} setpoint {values!r} at t = {t:.3f} s")
        strut.setpoint(kind, *values, clip=True)
        self._setpoint_sent = setpoint
        if strut.last_setpoint_clipped:
            record["clipped"] = True   # the law asked for more than the device's range
        self._record(topics.STRUT_SETPOINT, t, {"time_s": t, "kind": kind, **record})

    def _safe_state(self, t: float, lock_position_m: float | None) -> None:
        """Motor disabled, force elements passive, strut locked at ``lock_position_m`` (where it
        was when the stop began); each command is tried even if another fails."""
        _each(lambda: self._send_motor(t, None),
              lambda: self._write_setpoint(t, "none") if self._setpoint_sent is not None else None,
              lambda: self._write_strut(t, StrutCommand("lock", lock_position_m))
              if lock_position_m is not None else None)

    def _power_off_commands(self, t: float, lock_position_m: float | None = None) -> None:
        """Drives de-energised at once: the PC heartbeat says ``fault`` (sent now, so that every
        device stops itself should a command be lost), motor disabled (crank held), strut
        released (``lock_position_m`` given: still commanded to hold there, as the strut's own
        stop on the fault heartbeat does); each step is tried even if another fails."""
        network = self.backend.network
        strut = StrutCommand("release") if lock_position_m is None else StrutCommand("lock", lock_position_m)
        _each(lambda: network.set_pc_state("fault"), lambda: network.tick(t, force=True),
              lambda: self._send_motor(t, None),
              lambda: self._write_setpoint(t, "none") if self._setpoint_sent is not None else None,
              lambda: self._write_strut(t, strut))

    def _event(self, t: float, signal: str, action: str, reason: str, level: str = "hard") -> None:
        self._record(topics.SAFETY_EVENT, t, SafetyEvent(t, signal, level, action, None, None, reason).record())

    def _event_before_stop(self, t: float, *args, **kwargs) -> None:
        """Record the event that starts a stop; nothing here may keep the stop from running
        (an interrupt or a recorder failure while it is written is dropped: the stop is the
        answer to both)."""
        try:
            self._event(t, *args, **kwargs)
        except BaseException:  # noqa: BLE001 - the stop comes next whatever happened
            pass

    def _lock_position_now(self) -> float | None:
        if not self.backend.has_control_mass:
            return None
        strut = self.backend.strut.status
        if strut is not None and math.isfinite(strut.position_m):
            return strut.position_m
        return None

    # -- the loop ---------------------------------------------------------------------------
    def run(self) -> RunOutcome:
        """Run the experiment to its end (or to a safe stop) and return the outcome.

        Raises
        ------
        DeviceStaleError, DeviceFaultError
            A device went silent or faulted; the rig was brought to the safe state first.
        SafetyStop
            Another supervisor check or limit stopped the run; the rig is safe.
        RunInterrupted
            Ctrl-C / SIGTERM; the rig ramped down (a second one powers off) and the log was
            finished first.
        RunAborted
            Any other failure mid-run (controller, command); the rig was stopped safely.
        """
        backend, dt = self.backend, self.period_s
        schedule, end_tick = _phase_schedule(self.experiment, dt)
        self.controller.reset()
        if self.estimator is not None:
            self.estimator.reset()
        if backend.clock_kind == "wall":
            control = backend.config.control
            with _realtime_privileges(control.realtime_priority, control.lock_memory), _realtime_interpreter():
                return self._run(schedule, end_tick)
        return self._run(schedule, end_tick)

    def _run(self, schedule, end_tick: int) -> RunOutcome:
        backend, dt = self.backend, self.period_s
        wall0 = time.perf_counter()
        next_progress = 1.0
        phase_index = -1
        phase_start_tick = 0
        tick = 0
        t = 0.0
        backend.start_clock()
        if backend.clock_kind == "wall":
            # The DAQ runs since the backend opened: samples before tick 0 belong to the set-up.
            # Later blocks are timed from tick 0: the offset is the end of what the driver had
            # transferred at tick 0, so DAQ times run late against the CAN times by the USB
            # transfer latency (a few ms, constant; the samples stay hardware-timed among themselves).
            block = backend.daq.read()
            self._daq_offset_s = block.first_sample_time_s + block.n_samples / block.sample_rate_hz
        try:
            while tick <= end_tick:
                t = tick * dt
                lateness = backend.advance_to(t)
                c0 = time.perf_counter()
                while phase_index + 1 < len(schedule) and schedule[phase_index + 1][0] <= tick:
                    if phase_index >= 0:
                        self._record(topics.PHASE, t, {"time_s": t, "name": schedule[phase_index][1].name,
                                                       "event": "end"})
                    phase_index += 1
                    phase_start_tick, phase = schedule[phase_index]
                    self._record(topics.PHASE, t, {"time_s": t, "name": phase.name, "event": "start"})
                    if phase.fixture:
                        backend.fixture(phase.fixture, **phase.fixture_params)
                phase = schedule[phase_index][1]
                measurements = self._read(t)
                if self.estimator is not None:
                    estimates = self.estimator.update(t, dt, measurements, self._last_commands)
                    measurements.update(estimates)
                else:
                    estimates = None
                commands: Commands = self.controller.update(t, dt, measurements)
                if estimates or commands.diagnostics:
                    self._record(topics.CONTROLLER_STATE, t, {"time_s": t, **(estimates or {}),
                                                              **commands.diagnostics})
                torque = self._motor_request(t, phase, (tick - phase_start_tick) * dt)
                overrun = backend.clock_kind == "wall" and lateness > dt
                action = self._supervise(t, measurements, torque, commands.strut, lateness, overrun)
                if action in STOP_ACTIONS:
                    raise _SupervisorTrip(self.supervisor.stop_event)
                if action == "hold":
                    self._send_motor(t, self._safe_torque_nm)
                    self._write_strut(t, self._safe_strut)
                    self._write_setpoint(t, self._safe_setpoint)
                else:
                    self._send_motor(t, torque)
                    self._write_strut(t, commands.strut)
                    self._write_setpoint(t, commands.setpoint)
                    if not self.supervisor.exceeding:
                        self._safe_torque_nm = self._torque_sent_nm if self._motor_enabled else None
                        self._safe_strut = self._strut_sent
                        self._safe_setpoint = self._setpoint_sent
                if self.estimator is not None:
                    # what the estimator assumes next tick: the setpoint in force (after a hold)
                    applied = self._setpoint_sent if self._setpoint_sent != "none" else None
                    self._last_commands = Commands(strut=self._strut_sent, setpoint=applied)
                truth = backend.truth()
                if truth is not None:
                    self._record(topics.SIM_TRUTH, t, {"time_s": t, **truth})
                backend.network.tick(t)
                compute_s = time.perf_counter() - c0
                self.stats.ticks += 1
                self.stats.overruns += int(overrun)
                self.stats.lateness_s.append(lateness)
                self.stats.compute_s.append(compute_s)
                self._record_frames(t)
                self._record(topics.LOOP_TIMING, t, {"time_s": t, "tick": tick, "lateness_s": lateness,
                                                     "compute_s": compute_s, "overrun": overrun})
                if self._progress_hooks and t >= next_progress:
                    for hook in self._progress_hooks:
                        hook(t, end_tick * dt)
                    next_progress += 1.0
                tick += 1
            self._record(topics.PHASE, t, {"time_s": t, "name": schedule[phase_index][1].name, "event": "end"})
        except KeyboardInterrupt:
            final = self._stop_for(t, tick, "operator", "operator interrupt (Ctrl-C or SIGTERM)", level="operator")
            cause = f"run interrupted at t = {t:.3f} s"
            how = self._how(final) + (" by a second interrupt" if self._second_interrupt and final != "incomplete"
                                      else "")
            raise _stopped(RunInterrupted(f"{cause}; {how}"), final, self, cause) from None
        except _SupervisorTrip as trip:
            self._stopping = True
            event = trip.event
            final = self._stop(t, tick, event.action)
            self._latch(t, event)
            cause = f"supervisor: {event.reason} at t = {event.time_s:.3f} s"
            kind = (DeviceStaleError if event.signal.endswith(".status_age_s") else
                    DeviceFaultError if event.signal.endswith(".fault_code") else SafetyStop)
            raise _stopped(kind(f"{cause}; {self._how(final)}"), final, self, cause) from None
        except RunAborted as err:
            final = self._stop_for(t, tick, "engine", str(err))
            raise _stopped(RunAborted(f"{err}; {self._how(final)}"), final, self, str(err)) from None
        except RigError as err:
            cause = str(err)
            final = self._stop_for(t, tick, "engine", cause)
            if final == "incomplete":
                err.add_note(self._how(final))
            raise _stopped(err, final, self, cause)
        except Exception as err:
            reason = f"{type(err).__name__}: {err}"
            final = self._stop_for(t, tick, "engine", reason)
            cause = f"run aborted at t = {t:.3f} s ({reason})"
            raise _stopped(RunAborted(f"{cause}; {self._how(final)}"), final, self, cause) from err
        return self._finish(t, tick, wall0)

    def _record_frames(self, t: float) -> None:
        self._record(topics.CAN_FRAMES, t, {"time_s": t, "frames": [
            {"time_s": time_s, "id": frame_id, "data": data.hex(), "dir": direction}
            for time_s, frame_id, data, direction, _ in self.backend.network.drain_frame_log()]})

    def _latch(self, t: float, event: SafetyEvent) -> None:
        """A run the supervisor stopped latches its fault (``rig.run.latch.latch_folder``)."""
        path = getattr(self.recorder, "path", None)
        if not self.supervisor.safety.latch_faults or path is None:
            return
        try:
            write_latch(latch_folder(self.backend.config, Path(path).parent), event, path)
        except OSError as err:
            self._event(t, "latch", "indicate", f"the fault could not be latched: {err}")

    def _outcome(self, t: float, wall0: float, stopped_by: str | None) -> RunOutcome:
        return RunOutcome(
            simulated_s=t, wall_s=time.perf_counter() - wall0, stats=self.stats.summary(),
            stopped_by=stopped_by, lock_position_m=getattr(self.controller, "lock_position_m", None),
            safety=dict(self.supervisor.counts))

    def _stop_for(self, t: float, tick: int, signal: str, reason: str, level: str = "hard",
                  action: str = "controlled_stop") -> str:
        """A stop the engine starts itself (an interrupt, an error): its event, then the stop;
        returns how the stop ended (:meth:`_stop`)."""
        self._stopping = True
        self._event_before_stop(t, signal, action, reason, level=level)
        return self._stop(t, tick, action)

    def _stop(self, t: float, tick: int, action: str) -> str:
        """Bring the rig to the safe state from tick ``tick`` (time ``t``) and return how it ended:
        ``"controlled_stop"`` (torque ramped to zero over ``safety.stop_ramp_s``, motor disabled,
        strut locked where it is) or ``"power_off"`` (asked for, a second interrupt, or a
        ``power_off`` event during the ramp). The safe state is then commanded for at least
        :data:`SAFE_STOP_TICKS` ticks and until both devices report it (at most
        ``safety.stop_confirm_s``); DAQ blocks, statuses, commands and frames are recorded."""
        backend, dt = self.backend, self.period_s
        lock_position_m = self._lock_position_now()
        k = 0  # ticks used: the next one is tick + k
        try:
            if action == "controlled_stop":
                try:
                    n_ramp = int(math.ceil(self.stop_ramp_s / dt - 1e-9))  # 0: torque off at once
                    torque0 = self._torque_sent_nm if self._motor_enabled else 0.0
                    for i in range(n_ramp + 1):
                        ts = (tick + i) * dt
                        if i:
                            backend.advance_to(ts)
                            if self._read_and_supervise_during_stop(ts) == "power_off":
                                action = "power_off"
                                break
                        if i < n_ramp and self._motor_enabled:
                            self._send_motor(ts, torque0 * (1.0 - i / n_ramp))
                        else:
                            self._send_motor(ts, None)
                        if self._setpoint_sent not in (None, "none"):
                            self._write_setpoint(ts, "none")
                        if lock_position_m is not None:
                            self._write_strut(ts, StrutCommand("lock", lock_position_m))
                        backend.network.tick(ts)
                        self._record_frames(ts)
                        k = i + 1
                except KeyboardInterrupt:
                    self._second_interrupt = True
                    self._event((tick + k) * dt, "operator", "power_off",
                                "second interrupt: drives powered off at once", level="operator")
                    action = "power_off"
            confirmation = StopConfirmation(backend, action, self._road_index)
            extra = k
            for extra in range(k, k + self._confirm_ticks()):
                ts = (tick + extra) * dt
                try:
                    backend.advance_to(ts)
                    meas = self._read_during_stop(ts)
                    if action == "power_off":
                        self._power_off_commands(ts)
                    else:
                        self._safe_state(ts, lock_position_m)
                    backend.network.tick(ts)
                    self._record_frames(ts)
                    confirmation.observe(ts, self._block_g if meas is not None else None, meas is not None)
                    if confirmation.confirmed():
                        break
                except KeyboardInterrupt:
                    self._second_interrupt = True
                    self._event(ts, "operator", "power_off", "second interrupt: drives powered off at once",
                                level="operator")
                    action = "power_off"
                    confirmation.restart(action)
                    self._power_off_commands(ts)
            else:
                return self._unconfirmed(tick + extra + 1, confirmation.problems(), lock_position_m)
        except KeyboardInterrupt:
            self._second_interrupt = True
            try:
                self._power_off_commands((tick + k) * dt)
            except BaseException:  # noqa: BLE001 - the devices stop on stale commands anyway
                pass
            # interrupted before its confirmation: a stop nobody saw reach the safe state
            self.stop_confirmed = False
            self.stop_incomplete = (f"INCOMPLETE: the stop was interrupted before the safe state was confirmed; "
                                    f"{OPERATOR_ACTION}")
            return "incomplete"
        except Exception as err:  # noqa: BLE001 - the commands could not be sent
            what = f"{type(err).__name__}: {err}"
            self._event(t, "engine", "safe_stop_incomplete", f"{what}; the devices stop on their command timeout")
            try:  # last resort: the drives off at once, the PC heartbeat says fault
                self._power_off_commands((tick + k) * dt)
            except BaseException:  # noqa: BLE001 - nothing reaches the devices: their watchdogs act
                pass
            self.stop_confirmed = False
            self.stop_incomplete = (f"INCOMPLETE: the safe stop could not be completed ({what}; the devices stop on "
                                    f"their own command timeout); {OPERATOR_ACTION}")
            return "incomplete"
        self.stop_confirmed = True
        return action

    def _confirm_ticks(self) -> int:
        """Ticks a stop may take, after its ramp, to be confirmed: ``safety.stop_confirm_s`` (at
        least one window, :data:`STOP_WINDOW_TICKS`)."""
        return max(STOP_WINDOW_TICKS, int(math.ceil(self.supervisor.safety.stop_confirm_s / self.period_s - 1e-9)))

    def _unconfirmed(self, tick: int, problems: list[str], lock_position_m: float | None) -> str:
        """A stop that was not confirmed within its deadline: record it (``/safety/event``
        ``signal: stop``, action ``safe_stop_incomplete``), try power off for
        :data:`SAFE_STOP_TICKS` ticks (the PC heartbeat ``fault``: every device that still
        listens stops itself, the drive de-energised with the crank held, the strut holding
        where it is; the motor disabled; the strut still commanded to hold at
        ``lock_position_m``), and return ``"incomplete"``; :attr:`stop_incomplete` holds the
        ``INCOMPLETE: ...`` line."""
        backend, dt = self.backend, self.period_s
        what = ", ".join(problems)
        self.stop_confirmed = False
        self.stop_incomplete = f"INCOMPLETE: {what}; {OPERATOR_ACTION}"
        budget_s = self.stop_ramp_s + self._confirm_ticks() * dt
        self._event_before_stop(tick * dt, "stop", "safe_stop_incomplete",
                                f"the stop was not confirmed within {budget_s:.3f} s: {what}; power off tried")
        for extra in range(SAFE_STOP_TICKS):
            ts = (tick + extra) * dt
            try:
                if extra:
                    backend.advance_to(ts)
                    self._read_during_stop(ts)
                self._power_off_commands(ts, lock_position_m)
                backend.network.tick(ts)
                self._record_frames(ts)
            except KeyboardInterrupt:
                continue  # already powering off
            except Exception:  # noqa: BLE001 - best effort: the devices' own watchdogs act too
                continue
        return "incomplete"

    def _how(self, final: str) -> str:
        """How a stop ended, for the one-line messages: a text of :data:`_STOP_RESULT`, or the
        ``INCOMPLETE: ...`` line."""
        if final == "incomplete":
            return self.stop_incomplete or f"INCOMPLETE: the stop was not confirmed; {OPERATOR_ACTION}"
        return _STOP_RESULT[final]

    def _read_during_stop(self, t: float) -> dict | None:
        """Read the rig during a stop; a failing read (the DAQ unplugged, a broken log) must not
        end the stop: it is reported once and the stop goes on with the statuses it has."""
        try:
            return self._read(t)
        except KeyboardInterrupt:
            raise
        except Exception as err:  # noqa: BLE001 - the stop must go on
            if not self._stop_read_failed:
                self._stop_read_failed = True
                self._event(t, "engine", "indicate", f"reading the rig failed during the stop "
                            f"({type(err).__name__}: {err}); the stop goes on")
            try:
                self.backend.network.poll()  # the statuses still tell when the rig is safe
            except Exception:  # noqa: BLE001 - the commands are what matters now
                pass
            return None

    def _read_and_supervise_during_stop(self, t: float) -> str | None:
        """The supervisor watches the ramp too (a power_off event during it powers off)."""
        meas = self._read_during_stop(t)
        if meas is None:
            return None
        try:
            return self._supervise(t, meas, None, None, 0.0, False)
        except KeyboardInterrupt:
            raise
        except Exception:  # noqa: BLE001 - the stop must go on
            return None

    def _finish(self, t: float, tick: int, wall0: float) -> RunOutcome:
        """The run reached its end: command the safe state (the last phase already ramped the
        motor down) until it is confirmed (:class:`StopConfirmation`, at least
        :data:`STOP_WINDOW_TICKS` ticks, at most ``safety.stop_confirm_s``); these ticks are
        logged like the run's (DAQ blocks, statuses, commands, frames). An interrupt here powers the drives off; a safe state not confirmed in time
        powers off and raises :class:`~rig.errors.StopIncomplete`."""
        backend, dt = self.backend, self.period_s
        self._stopping = True  # the final safe-state ticks are a stop too: nothing cuts them short
        lock_position_m = self._lock_position_now()
        confirmation = StopConfirmation(backend, "controlled_stop", self._road_index)
        extra = 0
        for extra in range(1, self._confirm_ticks() + 1):
            ts = (tick + extra) * dt
            try:
                backend.advance_to(ts)
                self._read(ts)  # recorded: the log shows the stop confirmed (and a replay can confirm it)
                self._safe_state(ts, lock_position_m)
                backend.network.tick(ts)
                self._record_frames(ts)
            except KeyboardInterrupt:
                final = self._stop_for(ts, tick + extra, "operator",
                                       "interrupt during the final stop: drives powered off",
                                       level="operator", action="power_off")
                cause = f"run interrupted during its final stop at t = {ts:.3f} s"
                raise _stopped(RunInterrupted(f"{cause}; {self._how(final)}"), final, self, cause) from None
            except Exception as err:
                reason = f"{type(err).__name__}: {err}"
                final = self._stop_for(ts, tick + extra, "engine", reason)
                cause = f"the final stop failed at t = {ts:.3f} s ({reason})"
                raise _stopped(RunAborted(f"{cause}; {self._how(final)}"), final, self, cause) from err
            confirmation.observe(ts, self._block_g, True)
            if confirmation.confirmed():
                self.stop_confirmed = True
                return self._outcome(t, wall0, None)
        final = self._unconfirmed(tick + extra + 1, confirmation.problems(), lock_position_m)
        cause = f"the run ended at t = {t:.3f} s, its final stop not confirmed"
        raise _stopped(StopIncomplete(f"{cause}; {self._how(final)}"), final, self, cause)


#: How a stop ended, for the one-line messages (``RunEngine._stop``'s results).
_STOP_RESULT = {
    "controlled_stop": "the rig was stopped safely",
    "power_off": "the drives were powered off",
    "incomplete": "the safe stop could not be completed (the devices stop on their own command "
                  "timeout; check the rig)",
}


def _each(*steps) -> None:
    """Run every step even when one fails (the safe-state commands: a refused motor command
    must not keep the strut from being locked); then raise the first failure, if any."""
    first = None
    for step in steps:
        try:
            step()
        except Exception as err:  # noqa: BLE001 - raised below, after the other steps
            first = first or err
    if first is not None:
        raise first


def _stopped(error: BaseException, final: str, engine: "RunEngine", cause: str | None = None) -> BaseException:
    """Tag the error a run ends with by how its stop ended, for the CLI's one-line message and
    exit code: ``stop_result`` (a key of :data:`_STOP_RESULT`), ``stop_incomplete`` (the
    ``INCOMPLETE: ...`` line, or None when the stop was confirmed) and ``stop_cause`` (what
    stopped the run, without how the stop ended)."""
    error.stop_result = final
    error.stop_incomplete = engine.stop_incomplete if final == "incomplete" else None
    error.stop_cause = cause if cause is not None else str(error)
    return error


class _SupervisorTrip(Exception):
    """Internal: the supervisor asked for a stop (controlled_stop or power_off)."""

    def __init__(self, event: SafetyEvent):
        super().__init__(event.reason)
        self.event = event
