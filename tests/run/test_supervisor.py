"""The safety supervisor: limits, checks and watchdogs as pure decisions, and the engine applying
them (indicate, hold, controlled stop, power off, second interrupt, latching, summary)."""

import json
import math

import numpy as np
import pytest

from controllers.base import Commands, Controller, StrutCommand
from rig.run.backend_sim import SimBackend
from rig.config import load_config
from rig.log import topics
from rig.run.engine import RunEngine
from rig.errors import LatchedFaultError, RigConfigError, RunInterrupted, SafetyStop
from rig.run.experiments import make_experiment
from rig.log.recorder import RunRecorder
from rig.log.reader import RunLog
from rig.run.latch import LATCH_FILE_NAME, check_no_latched_fault, latch_folder, read_latch, reset_latched_faults
from rig.run.supervisor import (TRAVEL_CORNER_HZ, TRAVEL_DAMPING_RATIO, BodyTravelEstimator, DeviceHealth,
                                LoopHealth, Supervisor)

NAN = math.nan
FRESH = {"road_motor": DeviceHealth(0.001, 0.006, 0, "enabled_torque"),
         "control_strut": DeviceHealth(0.0, 0.003, 0, "released")}
QUIET = {"crank_speed_rad_s": 10.0, "motor_current_a": 6.0, "motor_torque_nm": 1.0,
         "strut_position_m": 0.34, "strut_velocity_mps": 0.0, "strut_force_n": 100.0,
         "strut_lock_command_m": NAN}


def supervisor(**safety):
    return Supervisor(load_config(overrides={"safety": safety} if safety else None))


def noise_block(rng, n=5, sigma_g=0.05):
    lsb_g = 10.0 / 2**16 / 0.1
    return np.round(rng.normal(0.0, sigma_g, (3, n)) / lsb_g) * lsb_g


def test_quiet_ticks_raise_nothing():
    sup, rng = supervisor(), np.random.default_rng(0)
    for i in range(500):
        assert sup.check(i * 0.001, QUIET, noise_block(rng), FRESH, LoopHealth()) == []
    assert sup.action is None and sup.counts["safety_events"] == 0


def test_soft_then_hard_limit_with_debounce_and_graded_actions():
    sup = supervisor(limits={"crank_speed_rad_s": {"soft": 12.0, "hard": 15.0, "debounce_samples": 3,
                                                   "soft_action": "hold"}})
    speeds = [11, 13, 13, 13, 13, 16, 16, 16]
    got = []
    for i, speed in enumerate(speeds):
        got += [(i, e.level, e.action) for e in
                sup.check(i * 0.001, {**QUIET, "crank_speed_rad_s": float(speed)}, None, FRESH, LoopHealth())]
    # soft trips on the third sample above 12 (tick 3), hard on the third above 15 (tick 7)
    assert got == [(3, "soft", "hold"), (7, "hard", "controlled_stop")]
    assert sup.action == "controlled_stop"
    event = sup.stop_event
    assert event.signal == "crank_speed_rad_s" and event.value == 16.0 and event.threshold == 15.0
    assert set(event.record()) == {"time_s", "action", "reason", "signal", "value", "threshold", "level"}


def test_strut_current_limit_and_drive_freshness_defaults():
    """The strut actuator's current (StrutDrive, every 5 ms) trips on its own, with the force at
    the mount quiet: 8 A indicates, 12 A stops after 10 ticks; a stale StrutDrive stops too."""
    sup = supervisor()
    drive = {**FRESH, "strut_drive": DeviceHealth(0.002, 0.015, 0, "ok")}
    got = []
    for i, current in enumerate([2.0] * 5 + [9.0] * 12 + [13.0] * 12):
        got += [(i, e.signal, e.level, e.action) for e in
                sup.check(i * 0.001, {**QUIET, "strut_current_a": current}, None, drive, LoopHealth())]
    assert got == [(14, "strut_current_a", "soft", "indicate"), (26, "strut_current_a", "hard", "controlled_stop")]
    assert sup.stop_event.value == 13.0 and sup.stop_event.threshold == 12.0
    sup = supervisor()
    stale = {**FRESH, "strut_drive": DeviceHealth(0.016, 0.015, 0, "ok")}
    events = sup.check(1.0, QUIET, None, stale, LoopHealth())
    assert [(e.signal, e.action) for e in events] == [("strut_drive.status_age_s", "controlled_stop")]
    assert "control strut drive status is stale (16.0 ms old" in events[0].reason


@pytest.mark.parametrize("forces_n", [
    [500.0, 1500.0, 2500.0, 1500.0, 500.0],   # soft, then hard, then back through soft
    [500.0, 2500.0, 1500.0, 1500.0, 500.0],   # both on one tick: the soft hold has no event of its own
])
def test_a_hard_clear_does_not_end_the_soft_hold(forces_n):
    """Both levels hold: after the hard level clears, the soft one is still exceeded and its
    hold stays in force until the soft level clears too."""
    sup = supervisor(limits={"strut_force_n": {"soft": 1000.0, "hard": 2000.0, "debounce_samples": 1,
                                               "soft_action": "hold", "hard_action": "hold"}})
    actions = []
    for i, force in enumerate(forces_n):
        sup.check(i * 0.001, {**QUIET, "strut_force_n": force}, None, FRESH, LoopHealth())
        actions.append(sup.action)
    assert actions == [None, "hold", "hold", "hold", None]


def test_a_soft_condition_clears_and_a_short_excursion_does_not_trip():
    sup = supervisor(limits={"motor_current_a": {"soft": 12.0, "debounce_samples": 2}})
    seq = [13, 5, 13, 13, 13, 5]  # one-sample excursion (debounced away), then a real one
    events = []
    for i, current in enumerate(seq):
        events += sup.check(i * 0.001, {**QUIET, "motor_current_a": float(current)}, None, FRESH, LoopHealth())
        if i == 3:
            assert sup.action == "indicate"
    assert [(e.time_s, e.action) for e in events] == [(0.003, "indicate"), (0.005, "clear")]
    assert sup.action is None


def test_range_limit_on_the_strut_position():
    sup = supervisor()
    inside = sup.check(0.0, {**QUIET, "strut_position_m": 0.30}, None, FRESH, LoopHealth())
    assert inside == []
    events = []
    for i in range(3):
        events += sup.check(0.001 * (i + 1), {**QUIET, "strut_position_m": 0.19}, None, FRESH, LoopHealth())
    assert [e.level for e in events] == ["hard"] and events[0].threshold == [0.20, 0.48]


def test_accelerometer_limits_count_samples_not_ticks():
    sup = supervisor()
    block = np.zeros((3, 5))
    block[0, 1:] = 6.0  # 4 samples above the 5 g hard limit: debounce 5 not reached
    assert sup.check(0.0, QUIET, block, FRESH, LoopHealth()) == []  # soft is debounced alike
    block2 = np.zeros((3, 5))
    block2[0, 0] = 6.0  # the fifth consecutive sample, in the next block
    events = sup.check(0.001, QUIET, block2, FRESH, LoopHealth())
    assert [(e.signal, e.level) for e in events if e.action == "controlled_stop"] == [("body_accel_g", "hard")]


@pytest.mark.parametrize("fault, signal", [("nan", "road_accel_g.nan"), ("saturated", "wheel_accel_g.saturated"),
                                           ("stuck", "body_accel_g.stuck")])
def test_sensor_checks(fault, signal):
    sup, rng = supervisor(), np.random.default_rng(1)
    stopped_at = None
    for i in range(100):
        block = noise_block(rng)
        if i >= 10:
            if fault == "nan":
                block[2, 3] = NAN
            elif fault == "saturated":
                block[1, :] = 49.99
            else:
                block[0, :] = 0.0123
        events = sup.check(i * 0.001, QUIET, block, FRESH, LoopHealth())
        if any(e.action == "controlled_stop" for e in events):
            stopped_at = i
            break
    assert sup.stop_event.signal == signal
    # NaN and saturation at once; stuck after 250 identical samples = 50 ticks of 5 samples
    assert stopped_at == {"nan": 10, "saturated": 10, "stuck": 59}[fault]


def test_stuck_needs_exactly_n_identical_samples():
    sup = supervisor(sensors={"stuck_samples": 7})
    flat = np.zeros((3, 3))
    flat[1:] = np.arange(6).reshape(2, 3)  # wheel and road change
    assert sup.check(0.0, QUIET, flat, FRESH, LoopHealth()) == []            # 3 identical
    assert sup.check(0.001, QUIET, flat, FRESH, LoopHealth()) == []          # 6 identical
    events = sup.check(0.002, QUIET, flat[:, :1], FRESH, LoopHealth())       # 7 identical
    assert [e.signal for e in events] == ["body_accel_g.stuck"]


def test_device_watchdogs_respect_the_startup_grace():
    sup = supervisor()
    never = {"road_motor": DeviceHealth(math.inf, 0.006), "control_strut": DeviceHealth(math.inf, 0.003)}
    assert sup.check(0.0, QUIET, None, never, LoopHealth()) == []
    events = sup.check(0.05, QUIET, None, never, LoopHealth())
    assert {e.signal for e in events} == {"road_motor.status_age_s", "control_strut.status_age_s"}
    sup2 = supervisor()
    stale = {**FRESH, "control_strut": DeviceHealth(0.0031, 0.003, 0, "locked")}
    assert [e.signal for e in sup2.check(1.0, QUIET, None, stale, LoopHealth())] == ["control_strut.status_age_s"]
    sup3 = supervisor(devices={"fault_action": "power_off"})
    faulted = {**FRESH, "road_motor": DeviceHealth(0.0, 0.006, 5, "fault")}
    (event,) = sup3.check(1.0, QUIET, None, faulted, LoopHealth())
    assert event.action == "power_off" and "drive_fault" in event.reason


def test_daq_and_loop_and_can_checks():
    sup = supervisor(loop={"max_consecutive_overruns": 3, "overrun_action": "indicate"})
    assert sup.check(0.0, QUIET, None, FRESH, LoopHealth(daq_gap_count=0)) == []
    events = []
    for i in range(1, 4):
        events += sup.check(0.001 * i, QUIET, None, FRESH, LoopHealth(lateness_s=0.0015, overrun=True))
    assert [(e.signal, e.action) for e in events] == [("loop.overruns", "indicate")]
    (gap,) = sup.check(0.004, QUIET, None, FRESH, LoopHealth(daq_gap_count=1))
    assert gap.signal == "daq.gap_count" and gap.action == "controlled_stop"
    sup2 = supervisor()
    for i in range(200):  # two bad frames per tick: more than 100 in the 100 ms window at tick 51
        sup2.check(0.001 * i, QUIET, None, FRESH, LoopHealth(can_bad_frame_count=2 * i))
        if sup2.stop_event is not None:
            break
    assert sup2.stop_event.signal == "can_bad_frames" and i == 51
    assert [e.level for e in sup2.events] == ["soft", "hard"]


def test_tracking_error_is_armed_only_once_the_strut_locked():
    sup = supervisor()
    moving = {**FRESH, "control_strut": DeviceHealth(0.0, 0.003, 0, "moving")}
    locked = {**FRESH, "control_strut": DeviceHealth(0.0, 0.003, 0, "locked")}
    far = {**QUIET, "strut_lock_command_m": 0.34, "strut_position_m": 0.345}
    for i in range(20):  # moving towards the lock: no trip however far
        assert sup.check(0.001 * i, far, None, moving, LoopHealth()) == []
    for i in range(20, 25):
        events = sup.check(0.001 * i, {**far, "strut_position_m": 0.34}, None, locked, LoopHealth())
        assert events == []
    got = []
    for i in range(25, 35):
        got += sup.check(0.001 * i, far, None, moving, LoopHealth())
    assert [e.signal for e in got if e.action == "controlled_stop"] == ["strut_tracking_error_m"]


@pytest.mark.parametrize("safety, message", [
    ({"daq": {"gap_action": "hold"}}, "safety.daq.gap_action: Input should be 'indicate', 'controlled_stop' or 'power_off'"),
    ({"loop": {"overrun_action": "hold"}}, "safety.loop.overrun_action"),
    ({"sensors": {"stuck_samples": 1}}, "stuck_samples must be 0 (off) or at least 2"),
    ({"limits": {"strut_temperature_c": {"hard": 0.1}}}, "safety.limits: unknown signal(s) ['strut_temperature_c']"),
    ({"limits": {"body_accel_g": {"soft": 9.0}}}, "soft limit 9.0 must lie inside the hard limit 5.0"),
    ({"limits": {"strut_position_m": {"soft": [0.4, 0.3]}}}, "min < max"),
    ({"limits": {"crank_speed_rad_s": {"soft_action": "controlled_stop", "hard_action": "hold"}}},
     "hard_action must be at least as severe"),
    ({"sensors": {"stuck_action": "panic"}}, "safety.sensors.stuck_action"),
    ({"stop_ramp_s": -1}, "safety.stop_ramp_s"),
])
def test_invalid_safety_config_names_its_path(safety, message):
    with pytest.raises(RigConfigError) as info:
        load_config(overrides={"safety": safety})
    assert message in str(info.value) and "\n" not in str(info.value)


@pytest.mark.parametrize("fault, message", [
    ({"kind": "warp_drive", "start_s": 1}, "sim.faults.0: unknown fault kind 'warp_drive'"),
    ({"kind": "can_drop", "start_s": 1}, "sim.faults.0: fault can_drop needs device"),
    ({"kind": "accel_nan", "start_s": 1, "channel": "body", "delay_s": 1}, "does not take delay_s"),
    ({"kind": "accel_nan", "start_s": 1, "channel": "hub"}, "sim.faults.0.channel: unknown DAQ channel 'hub'"),
    ({"kind": "can_drop", "start_s": -1, "device": "road_motor"}, "sim.faults.0.start_s"),
    ({"kind": "can_drop", "start_s": 1, "device": "road_motor", "probability": 2}, "sim.faults.0.probability"),
])
def test_invalid_fault_config_names_its_path(fault, message):
    with pytest.raises(RigConfigError) as info:
        load_config(overrides={"sim": {"faults": [fault]}})
    assert message in str(info.value)


# -- the engine applying the supervisor's actions ---------------------------------------------
SHORT = {"tests": {"sine": {"settle_s": 0.3, "lock_s": 0.1, "runup_s": 0.6, "duration_s": 0.3,
                            "rampdown_s": 0.3, "torque_nm": 1.0}}}


class Releasing(Controller):
    name = "releasing"
    produced_commands = ("strut.mode",)

    def __init__(self, interrupt_at_s=None):
        self.interrupt_at_s = interrupt_at_s

    def reset(self):
        pass

    def update(self, time_s, period_s, measurements):
        if self.interrupt_at_s is not None and time_s >= self.interrupt_at_s:
            self.interrupt_at_s = None
            raise KeyboardInterrupt
        return Commands(strut=StrutCommand("release"))


def run(tmp_path, overrides, controller=None, second_interrupt_at_s=None):
    config = load_config(overrides={**SHORT, **overrides})
    backend = SimBackend(config)
    backend.open()
    if second_interrupt_at_s is not None:
        advance = backend._advance_to
        state = {"armed": True}

        def advance_and_interrupt(time_s):
            lateness = advance(time_s)
            if state["armed"] and time_s >= second_interrupt_at_s:
                state["armed"] = False
                raise KeyboardInterrupt
            return lateness

        backend._advance_to = advance_and_interrupt
    path = tmp_path / "run.mcap"
    error = None
    try:
        with RunRecorder(path, 0, {"test": "sine", "case": "t"}, config.to_yaml(), on_full="block") as rec:
            engine = RunEngine(backend, controller or Releasing(), make_experiment("sine", config.tests), rec,
                               control_rate_hz=1000, max_torque_nm=3.0)
            try:
                engine.run()
            except Exception as err:  # noqa: BLE001
                error = err
            rec.write("/run/summary", 0.0, engine.stats.summary())
        rig = backend.rig
        state = (rig.plant.motor_torque_nm, rig.motor_ecu.state, rig.strut_ecu.state, backend.network.pc_state)
    finally:
        backend.close()
    with RunLog.open(path) as log:
        events = log.records(topics.SAFETY_EVENT)
        torque = log.topic_table("/motor/command", ["time_s", "torque_nm"])
        summary = log.records("/run/summary")[-1]
    return error, events, torque, summary, state


def test_indicate_keeps_running_and_is_counted(tmp_path):
    error, events, _, summary, _ = run(tmp_path, {"safety": {"limits": {"motor_current_a": {"soft": 4.0}}}})
    assert error is None
    assert events and events[0]["action"] == "indicate" and events[0]["signal"] == "motor_current_a"
    assert summary["safety_indicate"] >= 1 and summary["safety_controlled_stop"] == 0
    assert not (tmp_path / LATCH_FILE_NAME).exists()


def test_hold_keeps_the_last_safe_torque_until_the_condition_clears(tmp_path):
    limits = {"motor_torque_nm": {"soft": 0.5, "soft_action": "hold", "debounce_samples": 1}}
    error, events, torque, _, _ = run(tmp_path, {"safety": {"limits": limits}})
    assert error is None
    assert [e["action"] for e in events] == ["hold", "clear"]
    held = (torque["time_s"] >= events[0]["time_s"]) & (torque["time_s"] < events[1]["time_s"])
    assert held.sum() > 300
    assert np.all(torque["torque_nm"][held] == torque["torque_nm"][held][0])
    assert 0.45 < torque["torque_nm"][held][0] <= 0.5  # the last request within the limit
    assert torque["torque_nm"].max() <= 0.5


def test_a_hard_trip_stops_safely_latches_and_blocks_the_next_run(tmp_path):
    limits = {"crank_speed_rad_s": {"soft": 3.0, "hard": 4.0, "debounce_samples": 3}}
    error, events, torque, summary, state = run(tmp_path, {"safety": {"limits": limits}})
    assert isinstance(error, SafetyStop) and "crank_speed_rad_s" in str(error)
    stop = [e for e in events if e["action"] == "controlled_stop"][0]
    assert stop["level"] == "hard" and stop["value"] > 4.0 and stop["threshold"] == 4.0
    # the ramp: torque falls to zero over stop_ramp_s (20 ms), then the drive is disabled
    after = torque["time_s"] >= stop["time_s"]
    ramp = torque["torque_nm"][after][:22]
    assert np.all(np.diff(ramp) <= 1e-12) and ramp[-1] == 0.0 and ramp[0] > 0.5
    assert state[0] == 0.0 and state[1] == "disabled" and state[2] == "locked"
    assert summary["safety_controlled_stop"] == 1 and "crank_speed_rad_s" in summary["safety_stop_reason"]
    latch = json.loads((tmp_path / LATCH_FILE_NAME).read_text())
    assert latch["signal"] == "crank_speed_rad_s" and latch["log"].endswith("run.mcap")
    with pytest.raises(LatchedFaultError) as info:
        check_no_latched_fault(tmp_path)
    assert "--reset-faults" in str(info.value) and "\n" not in str(info.value)
    assert reset_latched_faults(tmp_path)["signal"] == "crank_speed_rad_s"
    check_no_latched_fault(tmp_path)
    assert read_latch(tmp_path) is None


def test_the_latch_belongs_to_the_rig_not_to_the_log_folder(tmp_path, monkeypatch):
    """On the hardware backend the latch lives in the user's state folder (or
    ``safety.latch_dir``), so a run logged elsewhere still sees it; the simulated rig keeps it
    with the run log whatever ``latch_dir`` says (a simulation never touches the rig's latch)."""
    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path / "state"))
    hardware = load_config(overrides={"backend": "hardware"})
    assert latch_folder(hardware, tmp_path / "a") == latch_folder(hardware, tmp_path / "b") == \
        tmp_path / "state" / "quarter-car-rig"
    monkeypatch.delenv("XDG_STATE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert latch_folder(hardware, tmp_path / "a") == tmp_path / "home" / ".local" / "state" / "quarter-car-rig"
    shared = {"latch_dir": str(tmp_path / "lab")}
    assert latch_folder(load_config(overrides={"backend": "hardware", "safety": shared}), "x") == tmp_path / "lab"
    assert latch_folder(load_config(overrides={"safety": shared}), tmp_path / "a") == tmp_path / "a"
    # the engine latches where latch_folder says: a hardware-config stop (here driven on the
    # simulated plant) writes the state folder, not the log folder, and blocks any log folder
    limits = {"crank_speed_rad_s": {"soft": 3.0, "hard": 4.0, "debounce_samples": 3}}
    (tmp_path / "logs").mkdir()
    error, *_ = run(tmp_path / "logs", {"backend": "hardware", "safety": {"limits": limits}})
    assert isinstance(error, SafetyStop)
    assert not (tmp_path / "logs" / LATCH_FILE_NAME).exists()
    state = tmp_path / "home" / ".local" / "state" / "quarter-car-rig"
    assert read_latch(state)["signal"] == "crank_speed_rad_s"
    with pytest.raises(LatchedFaultError, match="quarter-car-rig"):
        check_no_latched_fault(latch_folder(hardware, tmp_path / "elsewhere"))


def test_a_zero_stop_ramp_takes_the_torque_off_at_the_trip(tmp_path):
    limits = {"crank_speed_rad_s": {"soft": 3.0, "hard": 4.0, "debounce_samples": 3}}
    error, events, torque, _, state = run(tmp_path, {"safety": {"limits": limits, "stop_ramp_s": 0.0}})
    assert isinstance(error, SafetyStop)
    stop_s = [e for e in events if e["action"] == "controlled_stop"][0]["time_s"]
    after = torque["time_s"] >= stop_s - 1e-9
    assert torque["torque_nm"][after][0] == 0.0 and np.all(torque["torque_nm"][after] == 0.0)
    assert state[1] == "disabled" and state[2] == "locked"


def test_power_off_action_disables_the_drives_at_once(tmp_path):
    limits = {"crank_speed_rad_s": {"soft": 3.0, "hard": 4.0, "hard_action": "power_off"}}
    error, events, torque, _, state = run(tmp_path, {"safety": {"limits": limits}})
    assert isinstance(error, SafetyStop) and "powered off" in str(error)
    stop = [e for e in events if e["action"] == "power_off"][0]
    after = torque["time_s"] >= stop["time_s"]
    assert np.all(torque["torque_nm"][after] == 0.0)
    assert state[0] == 0.0 and state[1] == "disabled" and state[2] == "released" and state[3] == "fault"


def test_ctrl_c_ramps_down_and_a_second_one_powers_off(tmp_path):
    error, events, torque, _, state = run(tmp_path, {}, Releasing(interrupt_at_s=0.8))
    assert isinstance(error, RunInterrupted) and "second" not in str(error)
    assert [(e["signal"], e["action"]) for e in events] == [("operator", "controlled_stop")]
    assert state[:3] == (0.0, "disabled", "locked")
    assert not (tmp_path / LATCH_FILE_NAME).exists()  # an operator stop is no fault

    error, events, torque, _, state = run(tmp_path, {}, Releasing(interrupt_at_s=0.8),
                                          second_interrupt_at_s=0.805)
    assert isinstance(error, RunInterrupted) and "second interrupt" in str(error)
    assert [(e["signal"], e["action"]) for e in events] == [("operator", "controlled_stop"),
                                                            ("operator", "power_off")]
    after = torque["time_s"] >= 0.805
    assert np.all(torque["torque_nm"][after] == 0.0)
    assert state == (0.0, "disabled", "released", "fault")


def test_body_travel_estimate_follows_the_motion_above_its_corner_and_ignores_bias():
    rate = 5000.0
    t = np.arange(0.0, 20.0, 1.0 / rate)
    w = 2 * np.pi * 1.6
    accel_g = -(w ** 2) * 0.01 * np.sin(w * t) / 9.80665      # a 1 cm body motion at 1.6 Hz
    est = BodyTravelEstimator(rate)
    x = np.array([est.update(accel_g[i:i + 5]) for i in range(0, t.size, 5)])
    assert np.max(np.abs(x[x.size // 2:])) == pytest.approx(0.01, rel=0.05)
    est = BodyTravelEstimator(rate)
    bias = np.full(5, 0.001)                                  # 1 mg of bias, for 20 s
    y = [est.update(bias) for _ in range(20000)]
    assert abs(y[-1]) == pytest.approx(0.001 * 9.80665 / (2 * np.pi * 0.5) ** 2, rel=0.02)  # ~1 mm, bounded
    assert np.isfinite(est.update(np.array([np.nan, 0.0, 0.0])))


def test_body_travel_estimate_is_the_bilinear_filter_scipy_computes():
    """The estimator's own recursion is scipy's bilinear transform run by lfilter, block by block."""
    from scipy import signal  # the reference only: the supervisor itself does not import scipy

    rate = 5000.0
    est = BodyTravelEstimator(rate)
    w0 = 2 * np.pi * TRAVEL_CORNER_HZ
    b, a = signal.bilinear([1.0], [1.0, 2 * TRAVEL_DAMPING_RATIO * w0, w0 * w0], fs=rate)
    np.testing.assert_allclose(est.b, b, rtol=1e-12)
    np.testing.assert_allclose(est.a, a, rtol=1e-12)
    accel_g = np.random.default_rng(3).normal(0.0, 0.5, 5000)
    y = signal.lfilter(b, a, accel_g * 9.80665)
    peaks = [est.update(accel_g[i:i + 5]) for i in range(0, accel_g.size, 5)]
    expected = [y[i:i + 5][np.argmax(np.abs(y[i:i + 5]))] for i in range(0, accel_g.size, 5)]
    # the same filter up to round-off (its poles sit near z = 1: coefficient round-off accumulates)
    np.testing.assert_allclose(peaks, expected, rtol=1e-6, atol=1e-12)


def test_body_travel_limit_trips_on_a_growing_body_motion():
    sup = Supervisor(load_config())
    health = {"road_motor": DeviceHealth(0.0, 0.006, 0, "enabled_torque"),
              "control_strut": DeviceHealth(0.0, 0.003, 0, "locked")}
    loop = LoopHealth(0.0, False, 0, 0, 0)
    rate, w = 5000.0, 2 * np.pi * 1.6
    tripped = None
    for tick in range(20000):
        t = (tick * 5 + np.arange(5)) / rate
        amplitude_m = 0.01 * (1 + t)                          # a resonance growing 1 cm per second
        accel_g = -(w ** 2) * amplitude_m * np.sin(w * t) / 9.80665
        block = np.vstack([accel_g, np.zeros(5), np.zeros(5)])
        events = sup.check(tick / 1000, {}, block, health, loop)
        hard = [e for e in events if e.signal == "body_travel_m" and e.level == "hard"]
        if hard:
            tripped = tick / 1000
            break
    assert tripped is not None and 9.0 < tripped < 13.0      # the 12 cm hard limit, reached at ~11 s


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_a_magnitude_limit_trips_on_either_side(sign):
    """``hard: 15`` means ``|value| > 15``: a negative excursion trips like a positive one, on a
    tick signal and on an accelerometer (a limit that checked only ``value > x`` fails here)."""
    sup = supervisor(limits={"crank_speed_rad_s": {"hard": 15.0, "debounce_samples": 2}})
    got = []
    for i in range(4):
        got += [(i, e.signal, e.action) for e in
                sup.check(i * 0.001, {**QUIET, "crank_speed_rad_s": sign * 16.0}, None, FRESH, LoopHealth())]
    assert got == [(1, "crank_speed_rad_s", "controlled_stop")]
    assert sup.stop_event.value == sign * 16.0 and sup.stop_event.threshold == 15.0

    sup = supervisor()
    block = np.tile(np.linspace(-0.01, 0.01, 10), (3, 1))  # quiet, every sample distinct
    # the body accelerometer beyond its hard 5 g for 8 samples (debounce 5), each sample its
    # own value (no stuck-sensor path: the block must be seen through the limit itself)
    block[0, 2:] = sign * (6.0 + 0.01 * np.arange(8))
    events = sup.check(0.0, QUIET, block, FRESH, LoopHealth())
    hard = [e for e in events if e.level == "hard"]
    assert [(e.signal, e.action) for e in hard] == [("body_accel_g", "controlled_stop")]
    assert abs(hard[0].value) > 5.0 and math.copysign(1.0, hard[0].value) == sign


def test_a_device_in_state_fault_is_a_fault_even_with_fault_code_0():
    """A status saying ``fault`` with no code (firmware that sets the state only) still trips the
    device-fault action; a code with a normal state does too."""
    for health in (DeviceHealth(0.001, 0.006, 0, "fault"), DeviceHealth(0.001, 0.006, 3, "enabled_torque")):
        sup = supervisor()
        events = sup.check(1.0, QUIET, None, {**FRESH, "road_motor": health}, LoopHealth())
        assert [(e.signal, e.action) for e in events] == [("road_motor.fault_code", "controlled_stop")]
        assert sup.action == "controlled_stop"
    sup = supervisor()
    assert sup.check(1.0, QUIET, None, FRESH, LoopHealth()) == []
