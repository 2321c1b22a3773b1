"""The supervisor's fused check (one pass over the tick's values against bounds made at set-up,
issue 12) gives the events of the checks run one by one, as they were before it: randomized
ticks with limit excursions, NaN values, stale and faulted devices, lock commands that change,
late ticks, overrun runs, DAQ gaps and bad CAN frames, compared tick by tick (events in order
with their values, ``exceeding``, ``action``, counts) against the former check kept here."""

import math

import numpy as np

from rig.config import load_config
from rig.run.supervisor import _TIME_EPS_S, DEVICE_LABELS, DeviceHealth, LoopHealth, Supervisor


class _ChecksOneByOne(Supervisor):
    """``Supervisor.check`` as it was before the fused check (commit 3f87536): each check in
    its own method, each reading the config."""

    def check(self, time_s, measurements, daq_block_g, statuses, loop):
        out = []
        self.exceeding = False
        if daq_block_g is not None and daq_block_g.shape[1]:
            self._check_block(out, time_s, daq_block_g, daq_block_g.tolist())
            if self._travel is not None:
                self._check_scalar(out, time_s, "body_travel_m",
                                   self._travel.update(daq_block_g[self._travel_row]))
        nan = math.nan
        get = measurements.get
        busy = self._tick_busy
        for signal, lo, hi in self._measured_bounds:
            value = float(get(signal, nan))
            if value < lo or value > hi or signal in busy:
                self._check_scalar(out, time_s, signal, value)
        lock_command_m = float(get("strut_lock_command_m", nan))
        self._old_tracking(out, time_s, lock_command_m, float(get("strut_position_m", nan)),
                           statuses.get("control_strut"))
        crank_speed = float(get("crank_speed_rad_s", nan))
        self._check_disconnected(out, time_s, daq_block_g, crank_speed)
        self._old_loop(out, time_s, loop)
        if time_s >= self.startup_grace_s - _TIME_EPS_S:
            self._old_devices(out, time_s, statuses)
            self._old_motor_follows(out, time_s, float(get("motor_torque_nm", nan)),
                                    float(get("motor_current_a", nan)), crank_speed)
            self._check_strut_locks(out, time_s, lock_command_m, statuses.get("control_strut"))
        self.action = self.stop_event.action if self.stop_event is not None else None
        for action in self._active.values():
            if _severity(action) > _severity(self.action):
                self.action = action
        return out

    def _old_tracking(self, out, time_s, command_m, position_m, strut):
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

    def _old_motor_follows(self, out, time_s, torque_nm, current_a, speed_rad_s):
        cfg = self.safety.plausibility
        if current_a != current_a or speed_rad_s != speed_rad_s or torque_nm != torque_nm:
            self._motor_wrong_since_s = None
            return
        torque = min(max(torque_nm, -self._max_torque_nm), self._max_torque_nm)
        expected_a = abs(torque) / cfg.motor_torque_constant_nm_per_a
        sign = math.copysign(1.0, torque) if torque else math.copysign(1.0, current_a)
        along_a, tol_a = current_a * sign, cfg.motor_current_tolerance_a
        excess = along_a > expected_a + tol_a or (torque != 0.0 and -along_a > tol_a)
        short = (abs(torque) >= cfg.motor_min_torque_nm and along_a < expected_a - tol_a
                 and speed_rad_s * sign < cfg.motor_min_speed_rad_s)
        wrong = excess or short
        if wrong:
            self.exceeding = True
            if self._motor_wrong_since_s is None:
                self._motor_wrong_since_s = time_s
        else:
            self._motor_wrong_since_s = None
        key = "road_motor.not_following"
        late = wrong and time_s - self._motor_wrong_since_s > cfg.motor_response_s + _TIME_EPS_S
        if late or self._sensor_active.get(key):
            self._condition(out, time_s, key, late, cfg.motor_action, current_a, expected_a * sign,
                            f"road motor does not follow its command: {current_a:.3g} A for "
                            f"{torque:.3g} N m commanded ({expected_a * sign:.3g} A expected, crank "
                            f"{speed_rad_s:.3g} rad/s) for more than {cfg.motor_response_s * 1000:.0f} ms")

    def _old_loop(self, out, time_s, loop):
        self._check_scalar(out, time_s, "loop_lateness_s", float(loop.lateness_s))
        cfg = self.safety
        self._overrun_run = self._overrun_run + 1 if loop.overrun else 0
        if self._overrun_run == cfg.loop.max_consecutive_overruns:
            self._emit(out, time_s, "loop.overruns", "hard", cfg.loop.overrun_action, self._overrun_run,
                       cfg.loop.max_consecutive_overruns, f"{self._overrun_run} consecutive loop overruns")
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

    def _old_devices(self, out, time_s, statuses):
        """Every device's conditions every tick (``_device_conditions`` is that loop's body,
        unchanged; the fused check calls it only for a device with something going on)."""
        for device, health in statuses.items():
            names = (DEVICE_LABELS.get(device, device), f"{device}.status_age_s", f"{device}.fault_code")
            self._device_conditions(out, time_s, names, health)


def _severity(action):
    return -1 if action is None else ("indicate", "hold", "controlled_stop", "power_off").index(action)


#: Every limit's and check's action ``indicate`` (or ``hold``): conditions come and clear again
#: instead of latching a stop at the first.
_LIMITS = ("body_accel_g", "wheel_accel_g", "road_accel_g", "crank_speed_rad_s", "motor_current_a",
           "motor_torque_nm", "strut_position_m", "strut_velocity_mps", "strut_force_n",
           "strut_tracking_error_m", "strut_current_a", "body_travel_m", "loop_lateness_s", "can_bad_frames")
LENIENT = {"safety": {
    "limits": {name: {"soft_action": "indicate", "hard_action": "hold"} for name in _LIMITS},
    "loop": {"overrun_action": "indicate", "max_consecutive_overruns": 4},
    "devices": {"stale_action": "indicate", "fault_action": "hold"},
    "plausibility": {"motor_action": "indicate", "strut_action": "hold"},
    "daq": {"gap_action": "indicate", "overrun_action": "indicate"},
    "sensors": {"disconnected_action": "indicate", "nan_action": "indicate"},
}}


def _ticks(seed, n_ticks):
    """(time, measurements, block, statuses, loop) of randomized ticks: quiet values with
    episodes that cross each check's thresholds, for a few to a few hundred ticks."""
    rng = np.random.default_rng(seed)
    episodes = ["crank", "current", "torque", "position", "velocity", "force", "strut_current",
                "tracking", "nan", "stale_motor", "stale_strut", "fault", "strut_fault", "late", "overruns",
                "gap", "bad_frames", "not_following", "not_locked", "lock_moves", "slow_crank", "body"]
    episode, left = None, 0
    gaps = overruns = bad = 0
    lock_m = 0.34
    for i in range(n_ticks):
        t = i * 0.001
        if left == 0 and rng.random() < 0.04:
            episode, left = rng.choice(episodes), int(rng.integers(1, 150))
        if left:
            left -= 1
        else:
            episode = None
        meas = {"crank_speed_rad_s": 10.0 + rng.normal(0, 0.5), "motor_current_a": 6.67 + rng.normal(0, 0.2),
                "motor_torque_nm": 1.0, "strut_position_m": lock_m + rng.normal(0, 1e-4),
                "strut_velocity_mps": rng.normal(0, 0.01), "strut_force_n": 100.0 + rng.normal(0, 5),
                "strut_current_a": 1.0 + rng.normal(0, 0.1), "strut_lock_command_m": lock_m}
        motor = DeviceHealth(0.001 * rng.random(), 0.006, 0, "enabled_torque")
        strut = DeviceHealth(0.001 * rng.random(), 0.003, 0, "locked" if rng.random() < 0.9 else "moving")
        lateness, overrun = abs(rng.normal(0, 1e-4)), False
        amplitude_g = 0.2
        if episode == "crank":
            meas["crank_speed_rad_s"] = rng.choice([13.0, 16.0, -16.0])
        elif episode == "current":
            meas["motor_current_a"] = rng.choice([13.0, 21.0, -21.0])
        elif episode == "torque":
            meas["motor_torque_nm"] = rng.choice([3.5, -3.5, 2.0])
        elif episode == "position":
            meas["strut_position_m"] = rng.choice([0.22, 0.45, 0.5, 0.1])
        elif episode == "velocity":
            meas["strut_velocity_mps"] = rng.choice([1.5, -2.5])
        elif episode == "force":
            meas["strut_force_n"] = rng.choice([1500.0, -2500.0])
        elif episode == "strut_current":
            meas["strut_current_a"] = rng.choice([9.0, 13.0])
        elif episode == "tracking":
            meas["strut_position_m"] = lock_m + rng.choice([7e-4, 2e-3, -2e-3])
        elif episode == "nan":
            meas[rng.choice(list(meas))] = math.nan
        elif episode == "stale_motor":
            motor = motor._replace(age_s=rng.choice([0.0065, 0.02, math.inf]))
        elif episode == "stale_strut":
            strut = strut._replace(age_s=rng.choice([0.004, math.inf]))
        elif episode == "fault":
            motor = motor._replace(fault_code=int(rng.integers(1, 4)), state=rng.choice(["fault", "disabled"]))
        elif episode == "strut_fault":
            strut = strut._replace(fault_code=int(rng.integers(0, 3)), state="fault")
        elif episode == "late":
            lateness = rng.choice([0.012, 0.03, 0.002])
        elif episode == "overruns":
            overrun = True
        elif episode == "gap" and rng.random() < 0.05:
            gaps += 1
        elif episode == "gap" and rng.random() < 0.05:
            overruns += 1
        elif episode == "bad_frames":
            bad += int(rng.integers(0, 4))
        elif episode == "not_following":
            meas["motor_current_a"] = rng.choice([0.0, 9.0, -3.0])
            meas["crank_speed_rad_s"] = rng.choice([0.5, 3.0])
        elif episode == "not_locked":  # a new lock position the strut does not report reaching
            strut = strut._replace(state="moving")
            if left % 120 == 119:
                lock_m = round(0.3 + 0.1 * rng.random(), 4)
                meas["strut_lock_command_m"] = lock_m
        elif episode == "lock_moves" and rng.random() < 0.2:
            lock_m = float(rng.choice([math.nan, 0.3, 0.34, 0.36]))
            meas["strut_lock_command_m"] = lock_m
            if lock_m != lock_m:
                lock_m = 0.34
        elif episode == "slow_crank":
            meas["crank_speed_rad_s"] = rng.choice([3.0, math.nan, 5.0])
        elif episode == "body":
            amplitude_g = rng.choice([0.001, 1.0, 3.0])
        block = rng.normal(0, amplitude_g, (3, 5))
        if episode == "body":
            block[1:] = rng.normal(0, 0.2, (2, 5))
        loop = LoopHealth(lateness, overrun, gaps, overruns, bad)
        statuses = {"road_motor": motor, "control_strut": strut,
                    "strut_drive": DeviceHealth(0.0005, 0.006, 0, "ok")}
        if rng.random() < 0.01:
            block = None
        yield t, meas, block, statuses, loop


def _compare(seed, config, n_ticks=4000):
    """The signals of the events both checks raised, tick by tick the same."""
    new, old = Supervisor(config), _ChecksOneByOne(config)
    kinds = set()
    for t, meas, block, statuses, loop in _ticks(seed, n_ticks):
        got = new.check(t, meas, block, statuses, loop)
        want = old.check(t, meas, None if block is None else block.copy(), statuses, loop)
        assert got == want, (t, got, want)
        assert (new.exceeding, new.action) == (old.exceeding, old.action), t
        kinds.update(e.signal for e in got)
    assert new.events == old.events and new.counts == old.counts
    return kinds, new.counts


def test_the_fused_check_gives_the_events_of_the_checks_one_by_one():
    config = load_config(overrides=LENIENT)
    kinds, clears = set(), 0
    for seed in range(4):
        seen, counts = _compare(seed, config)
        kinds |= seen
        clears += counts["safety_clear"]
    # the episodes reached every kind of check, and conditions cleared again
    for signal in ("crank_speed_rad_s", "motor_current_a", "strut_tracking_error_m", "loop_lateness_s",
                   "can_bad_frames", "loop.overruns", "daq.gap_count", "daq.overrun_count",
                   "road_motor.status_age_s", "road_motor.fault_code", "control_strut.status_age_s",
                   "road_motor.not_following", "control_strut.not_locked", "body_accel_g"):
        assert signal in kinds, signal
    assert clears > 50


def test_the_fused_check_stops_as_the_checks_one_by_one():
    """The default config: the first hard limit or check latches a stop, in both the same."""
    kinds, _ = _compare(5, load_config(), 3000)
    assert kinds


def test_the_engine_s_rows_give_the_events_of_the_block():
    """``block_rows`` (the engine's ``tolist`` of the block) is read as the block itself."""
    config = load_config(overrides=LENIENT)
    with_rows, without = Supervisor(config), Supervisor(config)
    for t, meas, block, statuses, loop in _ticks(4, 2000):
        rows = None if block is None else block.tolist()
        assert (with_rows.check(t, meas, block, statuses, loop, block_rows=rows)
                == without.check(t, meas, block, statuses, loop))
    assert with_rows.events == without.events and len(without.events) > 10
