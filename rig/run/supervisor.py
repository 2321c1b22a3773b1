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

The latch file a stopped run leaves is :mod:`rig.run.latch`; the fault campaign that proves these
checks on the simulated rig is :mod:`rig.studies.campaign` (``python -m rig.supervisor
--campaign``).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Mapping, NamedTuple

import numpy as np

try:  # numpy.einsum without its Python wrapper: with optimize=False it returns this C function's result
    from numpy._core.multiarray import c_einsum as _einsum
except ImportError:  # another numpy layout: the public function, the same result
    _einsum = np.einsum

from drivers.protocol import fault_name
from rig.config import LIMIT_SIGNALS, SAFETY_ACTIONS, RigConfig

#: Actions that end the run.
STOP_ACTIONS = ("controlled_stop", "power_off")
#: Accelerometer channels checked per DAQ sample (limit name = ``<channel>_accel_g``).
ACCEL_SUFFIX = "_accel_g"
DEVICE_LABELS = {"road_motor": "road motor", "control_strut": "control strut",
                 "strut_travel": "strut travel sensor", "strut_drive": "control strut drive"}
_TIME_EPS_S = 1e-9
#: Ticks per step of the disconnected check's sliding window (10 ms at the default 1 kHz).
DISCONNECTED_STEP_TICKS = 10
#: Longest block (samples per channel) the quick block check takes in scalar Python; longer
#: blocks go to the vectorised full check.
QUICK_BLOCK_SAMPLES = 64
#: The measurements :meth:`Supervisor.check` compares with their limits each tick, in this order.
MEASURED_SIGNALS = ("crank_speed_rad_s", "motor_current_a", "motor_torque_nm", "strut_position_m",
                    "strut_velocity_mps", "strut_force_n", "strut_current_a", "suspension_travel_m",
                    "vertical_force_n")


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


class DeviceHealth(NamedTuple):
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


class LoopHealth(NamedTuple):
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
        # the bilinear transform of 1 / (s^2 + 2 zeta w0 s + w0^2), s = k (1 - 1/z) / (1 + 1/z)
        w0 = 2.0 * math.pi * TRAVEL_CORNER_HZ
        k = 2.0 * float(sample_rate_hz)
        damping = 2.0 * TRAVEL_DAMPING_RATIO * w0 * k
        a0 = k * k + damping + w0 * w0
        self.b = (1.0 / a0, 2.0 / a0, 1.0 / a0)
        self.a = (1.0, (2.0 * w0 * w0 - 2.0 * k * k) / a0, (k * k - damping + w0 * w0) / a0)
        self._z1 = self._z2 = 0.0  # the filter's state (transposed direct form II)

    def update(self, accel_g) -> float:
        """Filter one DAQ block of the body channel (g: an array, or its ``tolist()``); return
        the estimate of largest magnitude in it, m (a non-finite sample counts as 0 g: the NaN
        check reports it)."""
        # a scalar recursion: a block is a few samples, where a call of scipy's lfilter costs
        # five times as much
        b0, b1, b2 = self.b
        _, a1, a2 = self.a
        z1, z2 = self._z1, self._z2
        peak = top = 0.0  # the estimate of largest magnitude and its magnitude
        for value in accel_g.tolist() if isinstance(accel_g, np.ndarray) else accel_g:
            # finite: x - x is 0.0 (NaN for NaN and for an infinity)
            v = value * 9.80665 if value - value == 0.0 else 0.0
            y = b0 * v + z1
            z1 = b1 * v - a1 * y + z2
            z2 = b2 * v - a2 * y
            m = y if y >= 0.0 else -y
            if m > top:
                peak, top = y, m
        self._z1, self._z2 = z1, z2
        return peak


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
        #: (signal, lowest, highest) of each measured signal :meth:`check` compares, in its order
        self._measured_bounds = tuple((signal, *self._tick_bounds[signal]) for signal in MEASURED_SIGNALS
                                      if signal in self._tick_bounds)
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
        # the stuck runs per channel: a list while the quick block check keeps them (None after a
        # full check), the array (:attr:`_stuck_run`) made from it only when the full check needs it
        self._stuck_list: list[int] | None = [0] * n_ch
        self._stuck_array: np.ndarray | None = None
        self._fast_lo_list = self._fast_lo[:, 0].tolist()
        self._fast_hi_list = self._fast_hi[:, 0].tolist()
        self._last_sample = np.full(n_ch, np.nan)
        self._sensor_active: dict[str, bool] = {}
        self._device_timeouts = {"road_motor": config.devices.road_motor.status_timeout_s,
                                 "control_strut": config.devices.control_strut.status_timeout_s}
        self._device_tripped: dict[str, bool] = {}
        self._device_keys: dict[str, tuple[str, str, str]] = {}  # device -> label, stale key, fault key
        self._daq_gaps = 0
        self._daq_overruns = 0
        self._overrun_run = 0
        period_s = 1.0 / config.control.rate_hz
        window = max(1, int(round(safety.can.bad_frames_window_s / period_s)))
        self._bad_frames: deque[int] = deque(maxlen=window + 1)
        self._track_command_m = math.nan
        self._track_armed = False
        self._max_torque_nm = config.devices.road_motor.max_torque_nm
        self._motor_wrong_since_s: float | None = None
        self._lock_command_m = math.nan
        self._lock_waiting_since_s: float | None = None
        # disconnected inputs: per chunk of ticks, each channel's sum of squares about its 0 V
        # reading (g^2) and the sample count, over the last window's chunks
        self._zero_v_g = np.array([-c.bias_v / c.sensitivity_v_per_g for c in config.daq.channels])[:, None]
        n_ticks = sensors.disconnected_window_s * config.control.rate_hz
        n_chunks = max(1, int(math.ceil(n_ticks / DISCONNECTED_STEP_TICKS - 1e-9)))
        self._zero_v_is_0 = not self._zero_v_g.any()
        self._flat_sq = np.zeros((n_chunks, n_ch))  # per chunk of ticks in the window
        self._flat_n = np.zeros(n_chunks, dtype=np.int64)
        self._flat_chunk = np.zeros(n_ch)  # the chunk being summed
        self._flat_chunk_n = 0
        self._flat_ticks = 0
        self._flat_total = np.zeros(n_ch)  # the window's sums, kept as ticks enter and leave it
        self._flat_count = 0
        self._flat_active = False  # a disconnected condition is in force
        self._flat_keys = [f"{n}{ACCEL_SUFFIX}.disconnected" for n in self.channel_names]
        self._flat_min_speed = sensors.disconnected_min_crank_speed_rad_s
        self._flat_off = sensors.disconnected_floor_g <= 0.0  # a floor of 0 turns the check off
        # what check() compares with before any per-level work, made once
        self._tracking_bounds = self._tick_bounds.get("strut_tracking_error_m")
        self._travel_bounds = self._tick_bounds.get("body_travel_m")
        #: devices whose stale or fault condition is on (checked each tick until it clears)
        self._devices_on: set[str] = set()
        self._lateness_bounds = self._tick_bounds.get("loop_lateness_s")
        self._bad_frames_bounds = self._tick_bounds.get("can_bad_frames")
        self._max_overruns = safety.loop.max_consecutive_overruns
        self._grace_end_s = self.startup_grace_s - _TIME_EPS_S
        plausibility = safety.plausibility
        self._motor_plausibility = (plausibility.motor_torque_constant_nm_per_a,
                                    plausibility.motor_current_tolerance_a, plausibility.motor_min_torque_nm,
                                    plausibility.motor_min_speed_rad_s,
                                    plausibility.motor_response_s + _TIME_EPS_S)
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
              statuses: Mapping[str, DeviceHealth], loop: LoopHealth, *,
              block_rows: list | None = None) -> list[SafetyEvent]:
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
        block_rows : list of list of float, optional
            ``daq_block_g.tolist()`` when the caller has it already (the engine makes it for the
            log record): the scalar checks read it instead of converting the block again.

        Returns
        -------
        list of SafetyEvent

        Notes
        -----
        One pass over the tick's values: each check first compares its values with bounds made
        at set-up (the tightest limit of a signal, the device timeouts, the plausibility
        settings) and does its per-level work, in its own method, only when a value is beyond
        them or a condition or debounce run is already going. The events, their order and values
        are those of the checks run one by one (``tests/run/test_supervisor_fused.py``).
        """
        out: list[SafetyEvent] = []
        self.exceeding = False
        nan = math.nan
        busy = self._tick_busy
        check_scalar = self._check_scalar
        if daq_block_g is not None and daq_block_g.shape[1]:
            if block_rows is None:
                block_rows = daq_block_g.tolist()
            self._check_block(out, time_s, daq_block_g, block_rows)
            if self._travel is not None:
                travel_m = self._travel.update(block_rows[self._travel_row])
                lo, hi = self._travel_bounds  # else _check_scalar has nothing to do
                if travel_m < lo or travel_m > hi or "body_travel_m" in busy:
                    check_scalar(out, time_s, "body_travel_m", travel_m)
        get = measurements.get
        for signal, lo, hi in self._measured_bounds:  # the signals that have limits
            value = float(get(signal, nan))
            if value < lo or value > hi or signal in busy:  # else _check_scalar has nothing to do
                check_scalar(out, time_s, signal, value)
        lock_command_m = float(get("strut_lock_command_m", nan))
        strut = statuses.get("control_strut")
        # tracking: armed once the strut reported ``locked`` at the current lock command
        if lock_command_m != lock_command_m:
            self._track_armed = False
            self._track_command_m = nan
            tracking_m = nan
        else:
            if lock_command_m != self._track_command_m:
                self._track_command_m = lock_command_m
                self._track_armed = False
            if strut is not None and strut.state == "locked":
                self._track_armed = True
            tracking_m = abs(float(get("strut_position_m", nan)) - lock_command_m) if self._track_armed else nan
        bounds = self._tracking_bounds
        if bounds is not None and (tracking_m < bounds[0] or tracking_m > bounds[1]
                                   or "strut_tracking_error_m" in busy):
            check_scalar(out, time_s, "strut_tracking_error_m", tracking_m)
        crank_speed = float(get("crank_speed_rad_s", nan))
        self._check_disconnected(out, time_s, daq_block_g, crank_speed)
        # the loop: lateness, consecutive overruns, DAQ gaps and overruns, bad CAN frames
        lateness_s = float(loop.lateness_s)
        bounds = self._lateness_bounds
        if bounds is not None and (lateness_s < bounds[0] or lateness_s > bounds[1] or "loop_lateness_s" in busy):
            check_scalar(out, time_s, "loop_lateness_s", lateness_s)
        self._overrun_run = self._overrun_run + 1 if loop.overrun else 0
        if (self._overrun_run == self._max_overruns or loop.daq_gap_count > self._daq_gaps
                or loop.daq_overrun_count > self._daq_overruns):
            self._loop_events(out, time_s, loop)
        self._daq_gaps, self._daq_overruns = loop.daq_gap_count, loop.daq_overrun_count
        window = self._bad_frames
        window.append(int(loop.can_bad_frame_count))
        bad_frames = float(window[-1] - window[0])
        bounds = self._bad_frames_bounds
        if bounds is not None and (bad_frames < bounds[0] or bad_frames > bounds[1] or "can_bad_frames" in busy):
            check_scalar(out, time_s, "can_bad_frames", bad_frames)
        if time_s >= self._grace_end_s:
            active = self._sensor_active
            keys = self._device_keys
            devices_on = self._devices_on
            for device, health in statuses.items():
                if (health.age_s > health.timeout_s + _TIME_EPS_S or health.fault_code or health.state == "fault"
                        or (devices_on and device in devices_on)):
                    names = keys.get(device)
                    if names is None:  # the labels and event keys of a device, made once
                        names = keys[device] = (DEVICE_LABELS.get(device, device), f"{device}.status_age_s",
                                                f"{device}.fault_code")
                    self._device_conditions(out, time_s, names, health)
                    # a device whose stale or fault condition is on: checked next tick whatever it reports
                    if active.get(names[1]) or active.get(names[2]):
                        devices_on.add(device)
                    else:
                        devices_on.discard(device)
            self._check_motor_follows(out, time_s, float(get("motor_torque_nm", nan)),
                                      float(get("motor_current_a", nan)), crank_speed)
            # a strut commanded to release, no lock wait running, no condition on: nothing to do
            if (lock_command_m == lock_command_m or self._lock_waiting_since_s is not None
                    or active.get("control_strut.not_locked")):
                self._check_strut_locks(out, time_s, lock_command_m, strut)
            else:
                self._lock_command_m = nan
        stop = self.stop_event
        action = stop.action if stop is not None else None
        if self._active:
            rank = severity(action)
            for candidate in self._active.values():
                if severity(candidate) > rank:
                    action, rank = candidate, severity(candidate)
        self.action = action
        return out

    def _check_block(self, out, time_s: float, block: np.ndarray, rows: list) -> None:
        """The DAQ block's sensor checks and limits; ``rows`` is ``block.tolist()``."""
        n_ch, n = block.shape
        stuck_samples = self.safety.sensors.stuck_samples
        if not self._block_busy and (stuck_samples == 0 or stuck_samples > n) and n <= QUICK_BLOCK_SAMPLES:
            # the common case: finite, inside every bound, not saturated, no stuck run reaching
            # its length. Without a run going the full check would raise no event and change only
            # the stuck runs, so they are advanced here as it advances them: a block shorter than
            # the stuck length holds no whole run of its own, its run is the trailing one
            # (continued from the last block when every sample equals the one before). Quantised
            # noise often repeats the last sample, which the quick path once sent to the full
            # check. In scalar Python over the block's lists: a block is a few samples per channel,
            # where each numpy call costs more than the comparisons it makes.
            for row, lo, hi in zip(rows, self._fast_lo_list, self._fast_hi_list):
                total = sum(row)  # NaN when a sample is NaN (or two infinities of opposite sign)
                if not (total == total and lo <= min(row) and max(row) <= hi):
                    break
            else:
                if stuck_samples == 0:
                    return  # the full check has no stuck part then
                runs = []
                previous = self._last_sample
                before = self._stuck_list if self._stuck_list is not None else self._stuck_array.tolist()
                for ch, row in enumerate(rows):
                    k = n - 1  # the trailing run of samples equal to the one before
                    while k >= 0 and row[k] == (row[k - 1] if k else previous[ch]):
                        k -= 1
                    trailing = n - 1 - k
                    runs.append(before[ch] + n if trailing == n else trailing)
                if max(runs) < stuck_samples - 1:
                    self._stuck_list, self._stuck_array = runs, None
                    self._last_sample = [row[-1] for row in rows]
                    return
        self._block_busy = True
        self._stuck_run = self._stuck_run  # the array from here on: the full check sets the stuck runs itself
        self._check_block_full(out, time_s, block)
        # a stuck run short of its length needs no full check: the quick path advances it
        self._block_busy = bool(
            any(self._sensor_active.values()) or any(self._sat_run)
            or any(lv.run or lv.active for levels in self._accel_levels for lv in levels))

    @property
    def _stuck_run(self) -> np.ndarray:
        """The stuck runs per channel (samples), as an int64 array."""
        if self._stuck_array is None:
            self._stuck_array = np.array(self._stuck_list, dtype=np.int64)
            self._stuck_list = None
        return self._stuck_array

    @_stuck_run.setter
    def _stuck_run(self, runs: np.ndarray) -> None:
        self._stuck_array, self._stuck_list = runs, None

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
            last = np.asarray(self._last_sample, dtype=float)  # a list after the quick path
            ext = np.concatenate((last[:, None], block), axis=1)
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

    def _check_motor_follows(self, out, time_s: float, torque_nm: float, current_a: float,
                             speed_rad_s: float) -> None:
        """Plausibility of the road motor: its current follows the torque commanded.

        The current expected is the commanded shaft torque (clamped to
        ``devices.road_motor.max_torque_nm``, as the engine sends it) over
        ``safety.plausibility.motor_torque_constant_nm_per_a``. The drive does not follow when its
        current is beyond that by more than ``motor_current_tolerance_a`` (a current the command
        does not ask for: the back-EMF limit only ever lowers it), or, for a command of at least
        ``motor_min_torque_nm``, short of it by more than the tolerance while the crank turns
        slower than ``motor_min_speed_rad_s`` the torque's way (a crank that turns fast is on the
        drive's back-EMF limit). Not following for longer than ``motor_response_s`` is the event
        ``road_motor.not_following``. Missing values (no motor, no status yet) are not checked.
        """
        if current_a != current_a or speed_rad_s != speed_rad_s or torque_nm != torque_nm:
            self._motor_wrong_since_s = None
            return
        max_nm = self._max_torque_nm
        torque_constant, tol_a, min_torque_nm, min_speed, late_s = self._motor_plausibility
        torque = min(max(torque_nm, -max_nm), max_nm)
        expected_a = abs(torque) / torque_constant
        sign = math.copysign(1.0, torque) if torque else math.copysign(1.0, current_a)
        along_a = current_a * sign
        excess = along_a > expected_a + tol_a or (torque != 0.0 and -along_a > tol_a)
        short = (abs(torque) >= min_torque_nm and along_a < expected_a - tol_a
                 and speed_rad_s * sign < min_speed)
        wrong = excess or short
        if wrong:
            self.exceeding = True
            if self._motor_wrong_since_s is None:
                self._motor_wrong_since_s = time_s
        else:
            self._motor_wrong_since_s = None
        key = "road_motor.not_following"
        late = wrong and time_s - self._motor_wrong_since_s > late_s
        if late or self._sensor_active.get(key):
            cfg = self.safety.plausibility
            self._condition(out, time_s, key, late, cfg.motor_action, current_a, expected_a * sign,
                            f"road motor does not follow its command: {current_a:.3g} A for "
                            f"{torque:.3g} N m commanded ({expected_a * sign:.3g} A expected, crank "
                            f"{speed_rad_s:.3g} rad/s) for more than {cfg.motor_response_s * 1000:.0f} ms")

    def _check_strut_locks(self, out, time_s: float, command_m: float, strut: DeviceHealth | None) -> None:
        """Plausibility of the control strut: commanded to lock, it reports ``locked`` within
        ``safety.plausibility.strut_lock_s``. The time runs from the lock command (a new lock
        position after the strut reported locked starts it again; one before does not) and stops
        when the strut reports ``locked``; beyond it, the event ``control_strut.not_locked``."""
        cfg = self.safety.plausibility
        if command_m != command_m or strut is None:
            self._lock_command_m = math.nan
            self._lock_waiting_since_s = None
        else:
            if command_m != self._lock_command_m:
                self._lock_command_m = command_m
                if self._lock_waiting_since_s is None:
                    self._lock_waiting_since_s = time_s
            if strut.state == "locked":
                self._lock_waiting_since_s = None
        since = self._lock_waiting_since_s
        late = since is not None and time_s - since > cfg.strut_lock_s + _TIME_EPS_S
        key = "control_strut.not_locked"
        if late or self._sensor_active.get(key):
            waited = time_s - since if since is not None else None
            state = strut.state if strut is not None else None
            self._condition(out, time_s, key, late, cfg.strut_action, waited, cfg.strut_lock_s,
                            f"control strut commanded to lock at {command_m:.5g} m does not report "
                            f"locked within {cfg.strut_lock_s * 1000:.0f} ms (state {state})")

    def _check_disconnected(self, out, time_s: float, block, crank_speed_rad_s: float) -> None:
        """A disconnected accelerometer: while the crank turns at least
        ``safety.sensors.disconnected_min_crank_speed_rad_s`` (the road generator moves the whole
        rig), a channel whose rms about its 0 V reading (``-bias_v / sensitivity_v_per_g``, g)
        over the last ``disconnected_window_s`` stays below ``disconnected_floor_g`` reads no
        motion: the event ``<channel>_accel_g.disconnected``. The window slides by
        :data:`DISCONNECTED_STEP_TICKS` ticks and restarts whenever the crank is slower (or its speed
        unknown); a floor of 0 turns the check off."""
        moving = abs(crank_speed_rad_s) >= self._flat_min_speed  # NaN: False
        if not moving or self._flat_off:
            sensors = self.safety.sensors
            if self._flat_ticks:
                self._flat_ticks = 0
                for key in self._flat_keys:
                    if self._sensor_active.get(key):
                        self._condition(out, time_s, key, False, sensors.disconnected_action, None, None, "")
                self._flat_active = False
            return
        if block is None or not block.shape[1]:
            return
        if not self._flat_ticks:  # a new window
            self._flat_total[:] = 0.0
            self._flat_count = 0
            self._flat_chunk[:] = 0.0
            self._flat_chunk_n = 0
        diff = block if self._zero_v_is_0 else block - self._zero_v_g
        self._flat_chunk += _einsum("ij,ij->i", diff, diff)
        self._flat_chunk_n += block.shape[1]
        self._flat_ticks += 1
        if self._flat_ticks % DISCONNECTED_STEP_TICKS:  # the window moves on by whole chunks of ticks
            return
        chunk = self._flat_chunk
        if not math.isfinite(float(chunk.sum())):  # a NaN sample is no flat reading (the NaN check reports it)
            chunk = np.nan_to_num(chunk, nan=1.0, posinf=1.0)
        rows = self._flat_sq.shape[0]
        row = (self._flat_ticks // DISCONNECTED_STEP_TICKS - 1) % rows
        if self._flat_ticks > rows * DISCONNECTED_STEP_TICKS:  # the oldest chunk leaves the window
            self._flat_total -= self._flat_sq[row]
            self._flat_count -= int(self._flat_n[row])
        self._flat_sq[row] = chunk
        self._flat_n[row] = self._flat_chunk_n
        self._flat_total += chunk
        self._flat_count += self._flat_chunk_n
        self._flat_chunk.fill(0.0)
        self._flat_chunk_n = 0
        if self._flat_ticks < rows * DISCONNECTED_STEP_TICKS:  # the window is not full yet
            return
        sensors = self.safety.sensors
        floor = sensors.disconnected_floor_g
        flat = self._flat_total < floor * floor * self._flat_count
        if not (flat.any() or self._flat_active):
            return
        rms_g = np.sqrt(np.maximum(self._flat_total, 0.0) / self._flat_count)
        self.exceeding = self.exceeding or bool(flat.any())
        for ch, name in enumerate(self.channel_names):
            key = self._flat_keys[ch]
            if flat[ch] or self._sensor_active.get(key):
                self._condition(out, time_s, key, bool(flat[ch]), sensors.disconnected_action, float(rms_g[ch]),
                                floor, f"{name} accelerometer reads no motion: {rms_g[ch]:.3g} g rms about its "
                                f"0 V reading over {sensors.disconnected_window_s:g} s while the crank turns at "
                                f"{crank_speed_rad_s:.3g} rad/s (disconnected?)")
        self._flat_active = any(self._sensor_active.get(key) for key in self._flat_keys)

    def _loop_events(self, out, time_s: float, loop: LoopHealth) -> None:
        """The events of the loop's counters (``check`` calls this only when one is due)."""
        cfg = self.safety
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

    def _device_conditions(self, out, time_s: float, names: tuple[str, str, str], health: DeviceHealth) -> None:
        """A device's stale and fault conditions (``check`` calls this only for a device that is
        stale or faulted now, or was at the last tick); ``names``: its label and event keys."""
        cfg = self.safety.devices
        active = self._sensor_active
        label, key, fault_key = names
        stale = health.age_s > health.timeout_s + _TIME_EPS_S
        if stale or active.get(key):
            age = health.age_s
            self._condition(out, time_s, key, stale, cfg.stale_action, age, health.timeout_s,
                            f"{label} status is stale ({age * 1000:.1f} ms old, timeout "
                            f"{health.timeout_s * 1000:.1f} ms)" if math.isfinite(age)
                            else f"{label} status is stale (none received)")
        faulted = bool(health.fault_code) or health.state == "fault"
        if faulted or active.get(fault_key):
            self._condition(out, time_s, fault_key, faulted, cfg.fault_action, health.fault_code, 0,
                            f"{label} reports fault code {health.fault_code} "
                            f"({fault_name(health.fault_code)})")
