"""The safety supervisor: pure decision logic over what the rig PC measures (docs/safety.md).

Each control tick the engine calls :meth:`Supervisor.check` with the tick's time, the latest
measurements and commands, the DAQ block in g, the health of every device and of the loop. The
supervisor compares them with the limits and checks of the config's ``safety`` section and
returns the new :class:`SafetyEvent` s (what tripped, the value, the threshold, the action, the
time). It never touches a bus, a file or a clock; the engine applies :attr:`Supervisor.action`,
the most severe action in force:

``indicate`` < ``hold`` < ``controlled_stop`` < ``power_off``

``indicate`` and ``hold`` last while their condition does (a ``clear`` event marks the end);
``controlled_stop`` and ``power_off`` latch: the run ends.

The same code runs on the simulated and on the real backend; it reads nothing of the plant.

Latched faults: a run the supervisor stopped leaves :data:`LATCH_FILE_NAME` in its log folder;
:func:`check_no_latched_fault` refuses the next run there until :func:`reset_latched_faults`.

``python -m rig.supervisor --campaign`` runs the fault campaign (every injected fault on the
simulated rig) and rewrites its table in docs/safety.md.
"""

from __future__ import annotations

import json
import math
import os
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from rig.config import LIMIT_SIGNALS, SAFETY_ACTIONS, RigConfig
from rig.errors import LatchedFaultError

#: Actions that end the run.
STOP_ACTIONS = ("controlled_stop", "power_off")
#: Name of the latch file in the run-log folder.
LATCH_FILE_NAME = ".rig-latched-fault.json"
#: Accelerometer channels checked per DAQ sample (limit name = ``<channel>_accel_g``).
ACCEL_SUFFIX = "_accel_g"
DEVICE_LABELS = {"road_motor": "road motor", "control_strut": "control strut",
                 "strut_travel": "strut travel sensor", "strut_drive": "control strut drive"}
_TIME_EPS_S = 1e-9


def severity(action: str | None) -> int:
    """Rank of an action: -1 for none, 0 indicate ... 3 power_off."""
    return -1 if action is None else SAFETY_ACTIONS.index(action)


@dataclass(frozen=True)
class SafetyEvent:
    """One supervisor decision.

    Attributes
    ----------
    time_s : float
        Time of the tick that detected it, s since the start of the run.
    signal : str
        What tripped: a limit signal (``body_accel_g``), a sensor check
        (``body_accel_g.stuck``), ``road_motor.status_age_s``, ``daq.gap_count``, ...
    level : str
        ``"soft"`` or ``"hard"`` (limits; checks are ``"hard"``), ``"clear"`` when a
        condition of an ``indicate`` or ``hold`` ends.
    action : str
        One of :data:`rig.config.SAFETY_ACTIONS` (``"clear"`` for a clear event).
    value : float or None
        The value that tripped (unit of the signal).
    threshold : float, list of float or None
        The threshold crossed (a magnitude or ``[min, max]``).
    reason : str
        One line for people.
    """

    time_s: float
    signal: str
    level: str
    action: str
    value: float | None
    threshold: float | list | None
    reason: str

    def record(self) -> dict:
        """The ``/safety/event`` record of the run log."""
        return {"time_s": self.time_s, "action": self.action, "reason": self.reason,
                "signal": self.signal, "value": self.value, "threshold": self.threshold,
                "level": self.level}


@dataclass(frozen=True)
class DeviceHealth:
    """What the rig PC knows about a device's status at a tick.

    Attributes
    ----------
    age_s : float
        Age of its latest status, s (``inf`` before the first).
    timeout_s : float
        Age beyond which it is stale, s.
    fault_code : int
        Fault code of the latest status (0 = none).
    state : str or None
        State of the latest status (``None`` before the first).
    """

    age_s: float
    timeout_s: float
    fault_code: int = 0
    state: str | None = None


@dataclass(frozen=True)
class LoopHealth:
    """The loop's own health at a tick.

    Attributes
    ----------
    lateness_s : float
        Start of the tick after its deadline, s (0 on the virtual clock).
    overrun : bool
        The tick started more than a period late.
    daq_gap_count, daq_overrun_count : int
        The DAQ stream's counters so far (:class:`drivers.daq.stream.AnalogInputStream`).
    can_bad_frame_count : int
        Frames received so far that were unknown (other ids, error frames, remote frames) or
        malformed.
    """

    lateness_s: float = 0.0
    overrun: bool = False
    daq_gap_count: int = 0
    daq_overrun_count: int = 0
    can_bad_frame_count: int = 0


def _bounds(threshold) -> tuple[float, float]:
    if threshold is None:
        return -math.inf, math.inf
    if isinstance(threshold, (tuple, list)):
        return float(threshold[0]), float(threshold[1])
    return -float(threshold), float(threshold)


def _json_threshold(threshold):
    return list(threshold) if isinstance(threshold, (tuple, list)) else threshold


def _scan(run: int, mask: np.ndarray, debounce: int) -> tuple[int, int]:
    """Advance a run of consecutive True samples; return (new run, index where it reached
    ``debounce`` in this block or -1)."""
    n = mask.shape[0]
    if n == 0:
        return run, -1
    if mask.all():
        new = run + n
        return new, (max(debounce - run - 1, 0) if run < debounce <= new else -1)
    trip = -1
    for i, m in enumerate(mask.tolist()):
        run = run + 1 if m else 0
        if trip < 0 and run == debounce:
            trip = i
    return run, trip


class _Level:
    """One level (soft or hard) of one limit: its bounds, debounce run and state."""

    __slots__ = ("signal", "level", "action", "threshold", "lo", "hi", "debounce", "run", "active")

    def __init__(self, signal, level, action, threshold, debounce):
        self.signal, self.level, self.action = signal, level, action
        self.threshold = _json_threshold(threshold)
        self.lo, self.hi = _bounds(threshold)
        self.debounce = int(debounce)
        self.run = 0
        self.active = False



#: Corner frequency and damping ratio of the body-travel estimate (:class:`BodyTravelEstimator`).
TRAVEL_CORNER_HZ = 0.5
TRAVEL_DAMPING_RATIO = 0.7


class BodyTravelEstimator:
    """The body's dynamic travel from its accelerometer, for the ``body_travel_m`` limit.

    The 1:10 rig has no displacement sensor on the body, and integrating its accelerometer twice
    drifts. This estimate is the band-limited double integral
    ``x = a / (s^2 + 2 zeta w0 s + w0^2)`` (``w0 = 2 pi`` :data:`TRAVEL_CORNER_HZ`, bilinear
    discretisation at the DAQ rate): the travel itself well above the corner (within 10 % from
    1.6 Hz, the sine test's crank frequency), blind to slow and static offsets (a held lift),
    and a constant accelerometer bias ``b`` becomes a constant ``b / w0^2`` (1 mm per mg). It
    bounds resonant or runaway motion; it is no substitute for a travel sensor.

    Parameters
    ----------
    sample_rate_hz : float
        DAQ sample rate, Hz.
    """

    def __init__(self, sample_rate_hz: float):
        from scipy import signal

        w0 = 2.0 * math.pi * TRAVEL_CORNER_HZ
        self._b, self._a = signal.bilinear([1.0], [1.0, 2.0 * TRAVEL_DAMPING_RATIO * w0, w0 * w0],
                                           fs=float(sample_rate_hz))
        self._zi = np.zeros(max(len(self._a), len(self._b)) - 1)
        self._lfilter = signal.lfilter

    def update(self, accel_g: np.ndarray) -> float:
        """Filter one DAQ block of the body channel (g); return the estimate of largest
        magnitude in it, m (a non-finite sample counts as 0 g: the NaN check reports it)."""
        a = np.where(np.isfinite(accel_g), accel_g, 0.0) * 9.80665
        x, self._zi = self._lfilter(self._b, self._a, a, zi=self._zi)
        return float(x[np.argmax(np.abs(x))])

class Supervisor:
    """Limits, sensor checks, watchdogs and loop checks of one run.

    Parameters
    ----------
    config : RigConfig
        The run's configuration: ``safety`` (limits, checks, actions), ``devices`` (status
        timeouts), ``daq`` (channels, range, scalings for the saturation check), ``control``
        (period, for the CAN bad-frame window).

    Attributes
    ----------
    action : str or None
        The most severe action in force (``None``: all clear).
    stop_event : SafetyEvent or None
        The event that ended the run (``controlled_stop`` / ``power_off``), if any.
    exceeding : bool
        Whether any limit or check was beyond its threshold at the last tick (debounced or not):
        the engine remembers the last command of a tick without as the "last safe command".
    events : list of SafetyEvent
        Every event so far.
    counts : dict
        Event counts per action (``safety_events``, ``safety_indicate``, ...), for the run summary.
    """

    def __init__(self, config: RigConfig):
        safety = config.safety
        self._travel = None
        self.config = config
        self.safety = safety
        self.startup_grace_s = safety.startup_grace_s
        self.channel_names = tuple(c.name for c in config.daq.channels)
        n_ch = len(self.channel_names)
        # per-sample accelerometer limits, one row per channel
        self._accel_levels: list[list[_Level]] = []
        for name in self.channel_names:
            self._accel_levels.append(self._levels(f"{name}{ACCEL_SUFFIX}"))
        self._accel_any = any(self._accel_levels)
        lows = [[lv.lo for lv in levels] for levels in self._accel_levels]
        highs = [[lv.hi for lv in levels] for levels in self._accel_levels]
        # the tightest bound per channel: a block inside it needs no per-level work
        self._accel_lo = np.array([max(lo) if lo else -math.inf for lo in lows])[:, None]
        self._accel_hi = np.array([min(hi) if hi else math.inf for hi in highs])[:, None]
        self._tick_levels = {s: self._levels(s) for s in LIMIT_SIGNALS
                             if not s.endswith(ACCEL_SUFFIX) and self._levels(s)}
        if "body_travel_m" in self._tick_levels and "body" in self.channel_names:
            self._travel = BodyTravelEstimator(config.daq.sample_rate_hz)
            self._travel_row = self.channel_names.index("body")
        # the tightest bounds of each signal: a value inside them with no run going needs no work
        self._tick_bounds = {s: (max(lv.lo for lv in levels), min(lv.hi for lv in levels))
                             for s, levels in self._tick_levels.items()}
        self._tick_busy: set[str] = set()
        self._nan_keys = [f"{n}{ACCEL_SUFFIX}.nan" for n in self.channel_names]
        self._sat_keys = [f"{n}{ACCEL_SUFFIX}.saturated" for n in self.channel_names]
        self._stuck_keys = [f"{n}{ACCEL_SUFFIX}.stuck" for n in self.channel_names]
        self._block_busy = False
        sensors = safety.sensors
        margin = sensors.saturation_margin_v
        range_v = config.daq.range_v
        self._sat_lo = np.array([(-range_v + margin - c.bias_v) / c.sensitivity_v_per_g
                                 for c in config.daq.channels])[:, None]
        self._sat_hi = np.array([(range_v - margin - c.bias_v) / c.sensitivity_v_per_g
                                 for c in config.daq.channels])[:, None]
        self._sat_run = [0] * n_ch
        self._fast_lo = np.maximum(self._accel_lo, np.nextafter(self._sat_lo, np.inf))
        self._fast_hi = np.minimum(self._accel_hi, np.nextafter(self._sat_hi, -np.inf))
        self._stuck_run = np.zeros(n_ch, dtype=np.int64)
        self._last_sample = np.full(n_ch, np.nan)
        self._sensor_active: dict[str, bool] = {}
        self._device_timeouts = {"road_motor": config.devices.road_motor.status_timeout_s,
                                 "control_strut": config.devices.control_strut.status_timeout_s}
        self._device_tripped: dict[str, bool] = {}
        self._daq_gaps = 0
        self._daq_overruns = 0
        self._overrun_run = 0
        period_s = 1.0 / config.control.rate_hz
        window = max(1, int(round(safety.can.bad_frames_window_s / period_s)))
        self._bad_frames: deque[int] = deque(maxlen=window + 1)
        self._track_command_m = math.nan
        self._track_armed = False
        self.action: str | None = None
        self.stop_event: SafetyEvent | None = None
        self.exceeding = False
        self.events: list[SafetyEvent] = []
        self._active: dict[tuple[str, str], str] = {}  # (signal, level) -> action in force
        self.counts: dict = {"safety_events": 0, **{f"safety_{a}": 0 for a in SAFETY_ACTIONS},
                             "safety_clear": 0, "safety_stop_reason": None}

    def _levels(self, signal: str) -> list[_Level]:
        limit = self.safety.limits.get(signal)
        if limit is None:
            return []
        out = []
        for level in ("hard", "soft"):
            threshold = getattr(limit, level)
            if threshold is not None:
                out.append(_Level(signal, level, getattr(limit, f"{level}_action"), threshold,
                                  limit.debounce_samples))
        return out

    # -- events -----------------------------------------------------------------------------
    def _emit(self, out: list, time_s: float, signal: str, level: str, action: str,
              value, threshold, reason: str, cleared_level: str = "hard") -> None:
        """Record one event; a ``clear`` ends the condition of ``(signal, cleared_level)`` only
        (a soft hold stays while the soft limit is exceeded after the hard one clears)."""
        value = None if value is None or (isinstance(value, float) and not math.isfinite(value)) else float(value)
        event = SafetyEvent(float(time_s), signal, level, action, value, _json_threshold(threshold), reason)
        out.append(event)
        self.events.append(event)
        self.counts["safety_events"] += 1
        self.counts[f"safety_{action}"] += 1
        if action == "clear":
            self._active.pop((signal, cleared_level), None)
            return
        if action in STOP_ACTIONS:
            if self.stop_event is None or severity(action) > severity(self.stop_event.action):
                self.stop_event = event
                self.counts["safety_stop_reason"] = reason
        elif severity(action) > severity(self._active.get((signal, level))):
            self._active[(signal, level)] = action

    def _condition(self, out, time_s, key: str, on: bool, action: str, value, threshold,
                   reason: str) -> None:
        """A check that is on or off each tick: an event when it comes on, a clear when it goes
        off (for non-stop actions)."""
        was = self._sensor_active.get(key, False)
        if on and not was:
            self._emit(out, time_s, key, "hard", action, value, threshold, reason)
        elif was and not on and action not in STOP_ACTIONS:
            self._emit(out, time_s, key, "clear", "clear", value, threshold, f"{key} back to normal")
        self._sensor_active[key] = on

    def _silently_active(self, lv: _Level) -> None:
        """A soft level that trips with its hard level: active (its clear comes later) and its
        action in force, without an event of its own."""
        if not lv.active:
            lv.active = True
            if lv.action not in STOP_ACTIONS and severity(lv.action) > severity(self._active.get((lv.signal, lv.level))):
                self._active[(lv.signal, lv.level)] = lv.action

    def _level_result(self, out, time_s, lv: _Level, tripped: bool, still: bool, value, unit: str) -> None:
        if tripped and not lv.active:
            lv.active = True
            where = "outside" if isinstance(lv.threshold, list) else "above"
            self._emit(out, time_s, lv.signal, lv.level, lv.action, value, lv.threshold,
                       f"{lv.signal} {value:.6g}{unit} {where} the {lv.level} limit {lv.threshold}")
        elif lv.active and not still:
            lv.active = False
            if lv.action not in STOP_ACTIONS:
                self._emit(out, time_s, lv.signal, "clear", "clear", value, lv.threshold,
                           f"{lv.signal} back within the {lv.level} limit", cleared_level=lv.level)

    def _check_scalar(self, out, time_s: float, signal: str, value: float) -> None:
        bounds = self._tick_bounds.get(signal)
        if bounds is None:
            return
        if signal not in self._tick_busy:
            if not (value < bounds[0] or value > bounds[1]):
                return
            self._tick_busy.add(signal)
        levels = self._tick_levels[signal]
        hard_tripped = False
        for lv in levels:
            beyond = value == value and (value < lv.lo or value > lv.hi)
            if beyond:
                self.exceeding = True
                lv.run += 1
            else:
                lv.run = 0
            tripped = beyond and lv.run >= lv.debounce
            if lv.level == "soft" and hard_tripped and tripped:
                self._silently_active(lv)  # the hard event says it; no second event
                continue
            self._level_result(out, time_s, lv, tripped, beyond, value, "")
            hard_tripped = hard_tripped or (tripped and lv.level == "hard")
        if not any(lv.run or lv.active for lv in levels):
            self._tick_busy.discard(signal)

    # -- the check --------------------------------------------------------------------------
    def check(self, time_s: float, measurements: Mapping[str, float], daq_block_g: np.ndarray | None,
              statuses: Mapping[str, DeviceHealth], loop: LoopHealth) -> list[SafetyEvent]:
        """Check one control tick; return the events it raised (possibly none).

        Parameters
        ----------
        time_s : float
            Time of the tick, s since the start of the run.
        measurements : mapping of str to float
            ``crank_speed_rad_s`` (rad/s), ``motor_current_a`` (A), ``motor_torque_nm``
            (requested shaft torque, N m), ``strut_position_m`` (m), ``strut_velocity_mps``
            (m/s), ``strut_force_n`` (N), ``strut_current_a`` (the strut actuator's current, A),
            ``strut_lock_command_m`` (the lock position commanded,
            m; NaN when the strut is commanded to release), on the vehicle models
            ``suspension_travel_m`` (m) and ``vertical_force_n`` (N). Missing or NaN values are
            not checked.
        daq_block_g : numpy.ndarray or None
            The DAQ block of this tick, g, shape ``(n_channels, n_samples)`` in the config's
            channel order.
        statuses : mapping of str to DeviceHealth
            Per status source the backend has: ``"road_motor"``, ``"control_strut"``,
            ``"strut_drive"`` (the rig strut's actuator current), ``"strut_travel"`` (vehicles).
        loop : LoopHealth

        Returns
        -------
        list of SafetyEvent
        """
        out: list[SafetyEvent] = []
        self.exceeding = False
        if daq_block_g is not None and daq_block_g.shape[1]:
            self._check_block(out, time_s, daq_block_g)
            if self._travel is not None:
                self._check_scalar(out, time_s, "body_travel_m",
                                   self._travel.update(daq_block_g[self._travel_row]))
        nan = math.nan
        get = measurements.get
        for signal in ("crank_speed_rad_s", "motor_current_a", "motor_torque_nm", "strut_position_m",
                       "strut_velocity_mps", "strut_force_n", "strut_current_a", "suspension_travel_m",
                       "vertical_force_n"):
            self._check_scalar(out, time_s, signal, float(get(signal, nan)))
        self._check_tracking(out, time_s, float(get("strut_lock_command_m", nan)),
                             float(get("strut_position_m", nan)), statuses.get("control_strut"))
        self._check_loop(out, time_s, loop)
        if time_s >= self.startup_grace_s - _TIME_EPS_S:
            self._check_devices(out, time_s, statuses)
        self.action = self.stop_event.action if self.stop_event is not None else None
        for action in self._active.values():
            if severity(action) > severity(self.action):
                self.action = action
        return out

    def _check_block(self, out, time_s: float, block: np.ndarray) -> None:
        n_ch, n = block.shape
        sensors = self.safety.sensors
        if not self._block_busy and n >= 2 and sensors.stuck_samples > n:
            # the common case: finite, inside every bound, not saturated, last two samples differ
            # NaN compares False: a NaN sample is not "inside"
            if (((block >= self._fast_lo) & (block <= self._fast_hi)).all()
                    and not (block[:, -1] == block[:, -2]).any()):
                self._stuck_run[:] = 0
                self._last_sample = block[:, -1].copy()
                return
        self._block_busy = True
        self._check_block_full(out, time_s, block)
        self._block_busy = bool(
            any(self._sensor_active.values()) or any(self._sat_run) or self._stuck_run.any()
            or any(lv.run or lv.active for levels in self._accel_levels for lv in levels))

    def _check_block_full(self, out, time_s: float, block: np.ndarray) -> None:
        n_ch, n = block.shape
        sensors = self.safety.sensors
        # NaN
        nan_rows = np.isnan(block).any(axis=1)
        for ch, name in enumerate(self.channel_names):
            key = self._nan_keys[ch]
            if nan_rows[ch] or self._sensor_active.get(key):
                self._condition(out, time_s, key, bool(nan_rows[ch]), sensors.nan_action, None, None,
                                f"{name} accelerometer reads NaN")
        if nan_rows.any():
            self.exceeding = True
        # saturation (near the DAQ range, debounced)
        sat = (block <= self._sat_lo) | (block >= self._sat_hi)
        sat_rows = sat.any(axis=1)
        for ch, name in enumerate(self.channel_names):
            if not sat_rows[ch] and not self._sat_run[ch]:
                if self._sensor_active.get(f"{name}{ACCEL_SUFFIX}.saturated"):
                    self._condition(out, time_s, f"{name}{ACCEL_SUFFIX}.saturated", False,
                                    sensors.saturation_action, float(block[ch, -1]), None, "")
                continue
            self.exceeding = self.exceeding or bool(sat_rows[ch])
            self._sat_run[ch], trip = _scan(self._sat_run[ch], sat[ch], sensors.saturation_samples)
            on = self._sat_run[ch] >= sensors.saturation_samples
            self._condition(out, time_s, f"{name}{ACCEL_SUFFIX}.saturated", on, sensors.saturation_action,
                            float(block[ch, trip if trip >= 0 else -1]),
                            [float(self._sat_lo[ch, 0]), float(self._sat_hi[ch, 0])],
                            f"{name} accelerometer saturated ({sensors.saturation_samples} samples "
                            f"within {sensors.saturation_margin_v} V of the DAQ range)")
        # stuck: identical consecutive samples, counted across blocks
        needed = sensors.stuck_samples - 1
        if sensors.stuck_samples:
            ext = np.concatenate((self._last_sample[:, None], block), axis=1)
            equal = ext[:, 1:] == ext[:, :-1]
            all_equal = equal.all(axis=1)
            trailing = np.argmin(equal[:, ::-1], axis=1)
            before = self._stuck_run.copy()
            self._stuck_run = np.where(all_equal, self._stuck_run + n, trailing)
            if n > needed:  # a long block may hold a whole stuck run inside it
                for ch in range(n_ch):
                    run, trip = _scan(int(before[ch]), equal[ch], needed)
                    if trip >= 0:
                        self._stuck_run[ch] = max(int(self._stuck_run[ch]), needed)
            for ch, name in enumerate(self.channel_names):
                key = f"{name}{ACCEL_SUFFIX}.stuck"
                on = self._stuck_run[ch] >= needed
                if on or self._sensor_active.get(key):
                    if on:
                        self.exceeding = True
                    self._condition(out, time_s, key, bool(on), sensors.stuck_action, float(block[ch, -1]),
                                    sensors.stuck_samples,
                                    f"{name} accelerometer stuck at {block[ch, -1]:.6g} g "
                                    f"({sensors.stuck_samples} identical samples)")
            self._last_sample = block[:, -1].copy()
        # limits (per sample, debounced); most blocks are inside the tightest bound
        if self._accel_any:
            outside = (block < self._accel_lo) | (block > self._accel_hi)
            busy = outside.any(axis=1)
            for ch in range(n_ch):
                levels = self._accel_levels[ch]
                if not busy[ch] and not any(lv.run or lv.active for lv in levels):
                    continue
                row = block[ch]
                hard_tripped = False
                for lv in levels:
                    mask = (row < lv.lo) | (row > lv.hi)
                    if mask.any():
                        self.exceeding = True
                    lv.run, trip = _scan(lv.run, mask, lv.debounce)
                    tripped = trip >= 0 or (lv.run >= lv.debounce)
                    value = float(row[trip]) if trip >= 0 else float(row[-1])
                    if lv.level == "soft" and hard_tripped and tripped:
                        self._silently_active(lv)  # the hard event says it; no second event
                        continue
                    self._level_result(out, time_s, lv, tripped, bool(mask[-1]), value, " g")
                    hard_tripped = hard_tripped or (tripped and lv.level == "hard")

    def _check_tracking(self, out, time_s: float, command_m: float, position_m: float,
                        strut: DeviceHealth | None) -> None:
        """Armed once the strut reported ``locked`` at the current lock command."""
        if command_m != command_m:
            self._track_armed = False
            self._track_command_m = math.nan
            value = math.nan
        else:
            if command_m != self._track_command_m:
                self._track_command_m = command_m
                self._track_armed = False
            if strut is not None and strut.state == "locked":
                self._track_armed = True
            value = abs(position_m - command_m) if self._track_armed else math.nan
        self._check_scalar(out, time_s, "strut_tracking_error_m", value)

    def _check_loop(self, out, time_s: float, loop: LoopHealth) -> None:
        self._check_scalar(out, time_s, "loop_lateness_s", float(loop.lateness_s))
        cfg = self.safety
        self._overrun_run = self._overrun_run + 1 if loop.overrun else 0
        if self._overrun_run == cfg.loop.max_consecutive_overruns:
            self._emit(out, time_s, "loop.overruns", "hard", cfg.loop.overrun_action, self._overrun_run,
                       cfg.loop.max_consecutive_overruns,
                       f"{self._overrun_run} consecutive loop overruns")
        if loop.daq_gap_count > self._daq_gaps:
            self._emit(out, time_s, "daq.gap_count", "hard", cfg.daq.gap_action, loop.daq_gap_count, 0,
                       f"DAQ block gap: samples were lost ({loop.daq_gap_count} gap(s) so far)")
        if loop.daq_overrun_count > self._daq_overruns:
            self._emit(out, time_s, "daq.overrun_count", "hard", cfg.daq.overrun_action,
                       loop.daq_overrun_count, 0,
                       f"DAQ overrun: the acquisition lost samples ({loop.daq_overrun_count} so far)")
        self._daq_gaps, self._daq_overruns = loop.daq_gap_count, loop.daq_overrun_count
        window = self._bad_frames
        window.append(int(loop.can_bad_frame_count))
        self._check_scalar(out, time_s, "can_bad_frames", float(window[-1] - window[0]))

    def _check_devices(self, out, time_s: float, statuses: Mapping[str, DeviceHealth]) -> None:
        cfg = self.safety.devices
        for device, health in statuses.items():
            label = DEVICE_LABELS.get(device, device)
            stale = health.age_s > health.timeout_s + _TIME_EPS_S
            key = f"{device}.status_age_s"
            if stale or self._sensor_active.get(key):
                age = health.age_s
                self._condition(out, time_s, key, stale, cfg.stale_action, age, health.timeout_s,
                                f"{label} status is stale ({age * 1000:.1f} ms old, timeout "
                                f"{health.timeout_s * 1000:.1f} ms)" if math.isfinite(age)
                                else f"{label} status is stale (none received)")
            faulted = bool(health.fault_code) or health.state == "fault"
            key = f"{device}.fault_code"
            if faulted or self._sensor_active.get(key):
                from drivers.protocol import fault_name

                self._condition(out, time_s, key, faulted, cfg.fault_action, health.fault_code, 0,
                                f"{label} reports fault code {health.fault_code} "
                                f"({fault_name(health.fault_code)})")


# -- latched faults ----------------------------------------------------------------------------
def latch_folder(config: RigConfig, log_dir: str | os.PathLike) -> Path:
    """The folder whose latch file guards a run (docs/safety.md, "Latched faults and reset").

    The latch belongs to the rig. Hardware backend: ``safety.latch_dir`` when set (``~``
    expanded), else the user's state folder (``$XDG_STATE_HOME/quarter-car-rig``, default
    ``~/.local/state/quarter-car-rig``), so that a run logged to another folder still sees it.
    Simulated backend, where every run has its own rig: the run log's folder ``log_dir``, always
    (``safety.latch_dir`` is ignored, so that a simulated stop can never latch, nor a simulated
    ``--reset-faults`` clear, the real rig's latch).
    """
    if config.backend != "hardware":
        return Path(log_dir)
    chosen = config.safety.latch_dir
    if chosen is not None:
        return Path(chosen).expanduser()
    state = os.environ.get("XDG_STATE_HOME") or os.path.join(os.path.expanduser("~"), ".local", "state")
    return Path(state) / "quarter-car-rig"


def latch_path(log_dir: str | os.PathLike) -> Path:
    """The latch file of a run-log folder (``<log_dir>/.rig-latched-fault.json``)."""
    return Path(log_dir) / LATCH_FILE_NAME


def write_latch(log_dir: str | os.PathLike, event: SafetyEvent, log_file: str | os.PathLike | None = None) -> Path:
    """Latch a fault: write the event that stopped a run into the latch folder.

    Parameters
    ----------
    log_dir : path
        The latch folder (:func:`latch_folder`; created if missing).
    event : SafetyEvent
        The event that stopped the run.
    log_file : path, optional
        The run log it is recorded in.

    Returns
    -------
    Path
        The latch file (written atomically).
    """
    path = latch_path(log_dir)
    path.parent.mkdir(parents=True, exist_ok=True)
    data = {"latched": True, **event.record(),
            "log": os.fspath(log_file) if log_file is not None else None,
            "reset": "rig run ... --reset-faults"}
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")
    os.replace(tmp, path)
    return path


def read_latch(log_dir: str | os.PathLike) -> dict | None:
    """The latched fault of a run-log folder, or ``None``. An unreadable latch file counts as a
    latched fault (``{"reason": "unreadable latch file ..."}``)."""
    path = latch_path(log_dir)
    if not os.path.isdir(log_dir):
        return None  # no such folder yet (or not a folder: the run itself reports that)
    try:
        text = path.read_text("utf-8")
    except FileNotFoundError:
        return None
    except OSError as err:
        return {"reason": f"unreadable latch file {path}: {err}"}
    try:
        data = json.loads(text)
    except ValueError:
        return {"reason": f"unreadable latch file {path}"}
    return data if isinstance(data, dict) else {"reason": f"unreadable latch file {path}"}


def check_no_latched_fault(log_dir: str | os.PathLike = "runs") -> None:
    """Refuse to start a run while a fault is latched in ``log_dir``.

    Raises
    ------
    LatchedFaultError
        One line: what tripped, when, in which log, and how to reset.
    """
    data = read_latch(log_dir)
    if data is None:
        return
    when = f" at t = {data['time_s']:.3f} s" if isinstance(data.get("time_s"), (int, float)) else ""
    log = f" in {data['log']}" if data.get("log") else ""
    raise LatchedFaultError(
        f"a latched safety fault blocks new runs: {data.get('reason', 'unknown')}{when}{log}; "
        f"check the rig, then rerun with --reset-faults (latch: {latch_path(log_dir)})")


def reset_latched_faults(log_dir: str | os.PathLike = "runs") -> dict | None:
    """Clear the latch of ``log_dir`` (the operator's explicit reset); return what was latched."""
    data = read_latch(log_dir)
    try:
        latch_path(log_dir).unlink()
    except FileNotFoundError:
        pass
    return data


# -- the campaign ------------------------------------------------------------------------------
#: The short sine test of the campaign (s): the motor is ramping up when the faults begin.
CAMPAIGN_TEST = {"settle_s": 0.3, "lock_s": 0.2, "runup_s": 0.6, "duration_s": 0.5, "rampdown_s": 0.1,
                 "torque_nm": 1.0}
CAMPAIGN_FAULT_S = 1.0
CAMPAIGN_SEED = 3


@dataclass(frozen=True)
class CampaignCase:
    """One fault of the campaign and what must come of it.

    Attributes
    ----------
    fault : dict
        The ``sim.faults[]`` entry (``start_s`` is set by the campaign).
    case : str
        Control case of the run (``passive``: strut released; ``fixed``: strut locked).
    detectors : tuple of str
        Signals allowed to trip first (``SafetyEvent.signal``).
    strut : str
        Expected strut state once safe: ``"locked"`` (the PC locked it), ``"released"`` (the
        strut's own stop), ``"free"`` (its actuator is the fault: it cannot hold).
    budget : str
        How the deadline (from the fault's onset) is made up: ``"check"`` 50 ms (issue 5's
        watchdog figure); ``"device"`` the device's own command timeout + the stop ramp + 3
        ticks (the PC learns of lost commands only from the device's own stop);
        ``"stuck"`` the stuck-sample count at the DAQ rate + the stop ramp + 3 ticks;
        ``"drift"`` the detection time + the stop ramp + 3 ticks (the fault shows only once the
        strut has drifted beyond its tracking limit, at the plant's pace).
    """

    fault: dict
    case: str
    detectors: tuple[str, ...]
    strut: str = "locked"
    budget: str = "check"


CAMPAIGN: tuple[CampaignCase, ...] = (
    CampaignCase({"kind": "can_drop", "device": "road_motor", "direction": "tx"}, "passive",
                 ("road_motor.status_age_s",)),
    CampaignCase({"kind": "can_drop", "device": "road_motor", "direction": "rx"}, "passive",
                 ("road_motor.fault_code",), budget="device"),
    CampaignCase({"kind": "can_drop", "device": "control_strut", "direction": "rx"}, "fixed",
                 ("control_strut.fault_code",), budget="device"),
    CampaignCase({"kind": "can_delay", "device": "control_strut", "delay_s": 0.02}, "passive",
                 ("control_strut.status_age_s",), budget="check"),
    CampaignCase({"kind": "can_corrupt", "device": "road_motor"}, "passive",
                 ("road_motor.status_age_s", "can_bad_frames"), budget="check"),
    CampaignCase({"kind": "can_corrupt", "device": "road_motor", "direction": "rx"}, "passive",
                 ("road_motor.fault_code",), budget="device"),
    CampaignCase({"kind": "can_error_frames", "device": "control_strut"}, "passive",
                 ("can_bad_frames",)),
    CampaignCase({"kind": "bus_off", "device": "road_motor"}, "passive",
                 ("road_motor.status_age_s",), budget="device"),
    CampaignCase({"kind": "device_silent", "device": "control_strut"}, "fixed",
                 ("control_strut.status_age_s",), budget="check"),
    CampaignCase({"kind": "device_fault", "device": "road_motor"}, "passive",
                 ("road_motor.fault_code",)),
    CampaignCase({"kind": "accel_stuck", "channel": "body"}, "passive",
                 ("body_accel_g.stuck",), budget="stuck"),
    CampaignCase({"kind": "accel_saturated", "channel": "wheel"}, "passive",
                 ("wheel_accel_g.saturated",)),
    CampaignCase({"kind": "accel_noise", "channel": "body"}, "passive",
                 ("body_accel_g", "body_accel_g.saturated")),
    CampaignCase({"kind": "accel_nan", "channel": "road"}, "passive", ("road_accel_g.nan",)),
    CampaignCase({"kind": "daq_overrun"}, "passive", ("daq.gap_count", "daq.overrun_count")),
    CampaignCase({"kind": "strut_drive_overload"}, "fixed", ("strut_current_a",)),
    CampaignCase({"kind": "strut_not_following"}, "fixed",
                 ("strut_tracking_error_m", "strut_position_m", "strut_velocity_mps"), strut="free",
                 budget="drift"),
)


@dataclass
class CampaignResult:
    """What one fault run gave (see :func:`run_fault`)."""

    label: str
    case: str
    start_s: float
    detector: str | None
    detection_s: float | None
    action: str | None
    error: str
    safe_after_s: float | None
    deadline_s: float
    strut: str
    pre_fault_samples: int
    pre_fault_identical: bool
    problems: list

    @property
    def ok(self) -> bool:
        return not self.problems


def campaign_config(fault: dict | None = None, seed: int = CAMPAIGN_SEED):
    """The campaign's config: the short sine test, ``fault`` (if any) at :data:`CAMPAIGN_FAULT_S`."""
    from rig.config import load_config

    overrides = {"tests": {"sine": dict(CAMPAIGN_TEST)}, "sim": {"seed": seed}}
    if fault is not None:
        overrides["sim"]["faults"] = [{**fault, "start_s": CAMPAIGN_FAULT_S}]
    return load_config(overrides=overrides)


def _deadline_s(config, budget: str, detection_s: float | None) -> float:
    period_s = 1.0 / config.control.rate_hz
    ramp_s = config.safety.stop_ramp_s
    if budget == "device":
        timeout = max(config.devices.road_motor.command_timeout_s, config.devices.control_strut.command_timeout_s)
        return timeout + ramp_s + 3 * period_s
    if budget == "stuck":
        return config.safety.sensors.stuck_samples / config.daq.sample_rate_hz + ramp_s + 3 * period_s
    if budget == "drift":
        return (detection_s if detection_s is not None else 0.0) + ramp_s + 3 * period_s
    return 0.05


def observed_run(config, case: str, path):
    """Run the short sine test on the simulated rig, watching the plant and the ECUs from
    outside after every step of simulated time.

    Returns
    -------
    (error or None, list of (time_s, motor_torque_nm, motor_state, strut_state, strut_target_m, crank_speed_rad_s))
    """
    from rig.run.backends import SimBackend
    from rig.run.cases import make_controller
    from rig.run.experiments import make_experiment
    from rig.run.engine import RunEngine
    from rig.log.recorder import RunRecorder

    experiment = make_experiment("sine", config.tests)
    controller = make_controller(case, experiment)
    backend = SimBackend(config)
    backend.open()
    trace = []
    try:
        advance = backend._advance_to

        def watched(time_s):
            lateness = advance(time_s)
            rig = backend.rig
            trace.append((rig.now_s(), rig.plant.motor_torque_nm, rig.motor_ecu.state, rig.strut_ecu.state,
                          rig.strut_ecu.target_position_m, rig.plant.crank_speed_rad_s))
            return lateness

        backend._advance_to = watched
        error = None
        with RunRecorder(path, 0, {"test": "sine", "case": case}, config.to_yaml(), on_full="block") as recorder:
            engine = RunEngine(backend, controller, experiment, recorder,
                               control_rate_hz=config.control.rate_hz,
                               max_torque_nm=config.devices.road_motor.max_torque_nm)
            try:
                engine.run()
            except Exception as err:  # noqa: BLE001 - the campaign reports what stopped the run
                error = err
    finally:
        backend.close()
    return error, trace


def _strut_kind(state: str, target) -> str:
    # "fault" with a target: the strut stopped itself by holding where it was (docs/can-protocol.md)
    if state in ("locked", "moving", "fault") and target is not None:
        return "locked"
    return "released"


def run_fault(item: CampaignCase, out_dir, reference: dict | None = None) -> CampaignResult:
    """Run one fault of the campaign and judge it.

    Parameters
    ----------
    item : CampaignCase
    out_dir : path
        Folder for the run logs (and the latch file the stop leaves).
    reference : dict, optional
        ``{case: AccelSeries}`` of fault-free runs with the same seed (made if missing).

    Returns
    -------
    CampaignResult
        ``problems`` lists every failed criterion (empty: the fault was handled safely).
    """
    from sim_backend.faults import FaultSpec

    from rig.log.reader import RunLog

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    config = campaign_config(item.fault)
    spec = FaultSpec(**{**item.fault, "start_s": CAMPAIGN_FAULT_S})
    path = out_dir / f"{spec.kind}-{spec.target}-{spec.direction or 'x'}.mcap"
    error, trace = observed_run(config, item.case, path)
    reset_latched_faults(out_dir)
    problems = []
    if reference is None or item.case not in reference:
        reference = dict(reference or {})
        ref_path = out_dir / f"reference-{item.case}.mcap"
        ref_error, _ = observed_run(campaign_config(None), item.case, ref_path)
        if ref_error is not None:
            problems.append(f"the fault-free run failed: {ref_error}")
        with RunLog.open(ref_path) as log:
            reference[item.case] = log.accel()
    with RunLog.open(path) as log:
        events = log.records("/safety/event")
        accel = log.accel()
    ref = reference[item.case]
    start = CAMPAIGN_FAULT_S
    # every sample recorded before the fault is in the file, identical to the fault-free run
    # (a sample stamped at the onset is the plant's state then, before the fault acted)
    n_ref = int(np.count_nonzero(ref.time_s <= start + _TIME_EPS_S))
    n_run = int(np.count_nonzero(accel.time_s <= start + _TIME_EPS_S))
    identical = n_ref == n_run and all(
        np.array_equal(ref.channels[k][:n_ref], accel.channels[k][:n_run]) for k in ref.channels)
    if not identical:
        problems.append(f"pre-fault samples differ from the fault-free run ({n_run} vs {n_ref})")
    stops = [e for e in events if e.get("action") in STOP_ACTIONS]
    first = stops[0] if stops else None
    detector = first["signal"] if first else None
    if first is None:
        problems.append("no controlled_stop/power_off event in the log")
    elif detector not in item.detectors:
        problems.append(f"tripped by {detector}, expected one of {list(item.detectors)}")
    if error is None:
        problems.append("the run ended normally")
    incomplete = [e["reason"] for e in events if e.get("action") == "safe_stop_incomplete"]
    if incomplete:
        problems.append(f"the safe stop was incomplete: {incomplete[0]}")
    # safe from when on: motor torque zero and drive de-energised, strut as expected
    def safe(sample) -> bool:
        _, torque, motor_state, strut_state, target, _ = sample
        if torque != 0.0 or motor_state not in ("disabled", "fault"):
            return False
        if item.strut == "locked":
            return _strut_kind(strut_state, target) == "locked"
        if item.strut == "released":
            return strut_state in ("released", "fault")
        return True
    safe_after = None
    index = len(trace)
    while index > 0 and safe(trace[index - 1]) and trace[index - 1][0] >= start - _TIME_EPS_S:
        index -= 1
    if index < len(trace) and (index == 0 or trace[index - 1][0] >= start - 0.5):
        safe_after = trace[index][0] - start
    deadline = _deadline_s(config, item.budget, (first["time_s"] - start) if first else None)
    if safe_after is None:
        problems.append("the rig never reached the safe state")
    elif safe_after > deadline + _TIME_EPS_S:
        problems.append(f"safe after {safe_after * 1000:.1f} ms, deadline {deadline * 1000:.1f} ms")
    if trace and trace[-1][5] != 0.0:
        problems.append(f"the crank still turns at the end ({trace[-1][5]:.3f} rad/s)")
    strut_seen = item.strut if safe_after is not None else _strut_kind(trace[-1][3], trace[-1][4]) if trace else "?"
    return CampaignResult(
        label=spec.label(), case=item.case, start_s=start, detector=detector,
        detection_s=(first["time_s"] - start) if first else None, action=first["action"] if first else None,
        error=type(error).__name__ if error is not None else "none", safe_after_s=safe_after,
        deadline_s=deadline, strut=strut_seen, pre_fault_samples=n_run, pre_fault_identical=identical,
        problems=problems)


def run_campaign(out_dir, cases: Sequence[CampaignCase] = CAMPAIGN) -> list[CampaignResult]:
    """Run every fault of the campaign (fault-free references made once per control case)."""
    from rig.log.reader import RunLog

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    reference = {}
    for case in sorted({c.case for c in cases}):
        ref_path = out_dir / f"reference-{case}.mcap"
        error, _ = observed_run(campaign_config(None), case, ref_path)
        if error is not None:
            raise RuntimeError(f"the fault-free {case} run failed: {error}")
        with RunLog.open(ref_path) as log:
            reference[case] = log.accel()
    return [run_fault(item, out_dir, reference) for item in cases]


_TABLE_BEGIN = "<!-- campaign-table:begin (python -m rig.supervisor --campaign --write-docs) -->"
_TABLE_END = "<!-- campaign-table:end -->"


def campaign_table(results: Sequence[CampaignResult]) -> str:
    """The campaign's results as a markdown table (fault, detection, action, outcome)."""
    rows = ["| fault (from t = 1.000 s) | case | detected by | detection | action | error | safe after (deadline) | strut | pre-fault samples | outcome |",
            "|---|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        det = f"{r.detection_s * 1000:.1f} ms" if r.detection_s is not None else "-"
        safe = f"{r.safe_after_s * 1000:.1f} ms" if r.safe_after_s is not None else "never"
        pre = f"{r.pre_fault_samples} {'identical' if r.pre_fault_identical else 'DIFFER'}"
        outcome = "safe" if r.ok else "UNSAFE: " + "; ".join(r.problems)
        rows.append(f"| `{r.label}` | {r.case} | `{r.detector}` | {det} | {r.action} | {r.error} | "
                    f"{safe} ({r.deadline_s * 1000:.0f} ms) | {r.strut} | {pre} | {outcome} |")
    return "\n".join(rows)


def write_table_into(path, table: str) -> None:
    """Replace the campaign table between its markers in ``path`` (docs/safety.md)."""
    path = Path(path)
    text = path.read_text("utf-8")
    a, b = text.find(_TABLE_BEGIN), text.find(_TABLE_END)
    if a < 0 or b < a:
        raise ValueError(f"{path}: no campaign-table markers")
    path.write_text(text[:a + len(_TABLE_BEGIN)] + "\n" + table + "\n" + text[b:], "utf-8")


def _main(argv: Sequence[str] | None = None) -> int:
    import argparse

    parser = argparse.ArgumentParser(prog="python -m rig.supervisor",
                                     description="Run the fault campaign on the simulated rig.")
    parser.add_argument("--campaign", action="store_true", help="run every injected fault")
    parser.add_argument("--write-docs", metavar="FILE", nargs="?", const="docs/safety.md",
                        help="rewrite the campaign table in FILE (default docs/safety.md)")
    args = parser.parse_args(argv)
    if not args.campaign:
        parser.print_help()
        return 2
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        results = run_campaign(Path(tmp))
    table = campaign_table(results)
    print(table)
    if args.write_docs:
        write_table_into(Path(args.write_docs), table)
    return 0 if all(r.ok for r in results) else 1


if __name__ == "__main__":
    raise SystemExit(_main())
