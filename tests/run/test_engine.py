"""The run engine's safety paths: every failure mid-run ends in the safe state, logged."""

import math

import can
import pytest

from controllers.base import Commands, Controller, StrutCommand
from controllers.passive import PassiveController
from rig.run.backend_sim import SimBackend
from rig.config import load_config
from rig.run.engine import RunEngine
from rig.errors import DeviceStaleError, RunAborted, RunLogError
from rig.run.experiments import Experiment, MotorSetpoint, Phase, make_experiment
from rig.run.subscribers import fan_out
from rig.log import topics
from rig.log.recorder import RunRecorder
from rig.log.reader import RunLog
from rig.run.runner import run_experiment
from rig.run.supervisor import DeviceHealth, Supervisor

SHORT = {"tests": {"sine": {"settle_s": 0.3, "lock_s": 0.1, "runup_s": 0.8, "duration_s": 0.5,
                            "rampdown_s": 0.1, "torque_nm": 1.0}}}


class FailingAt(Controller):
    """Releases the strut, then misbehaves at ``fail_s``: raises, or commands a NaN lock."""

    name = "failing"
    required_measurements = ()
    produced_commands = ("strut.mode",)

    def __init__(self, fail_s, how):
        self.fail_s, self.how = fail_s, how

    def reset(self):
        pass

    def update(self, time_s, period_s, measurements):
        if time_s >= self.fail_s:
            if self.how == "raise":
                raise ZeroDivisionError("boom")
            return Commands(strut=StrutCommand("lock", math.nan))
        return Commands(strut=StrutCommand("release"))


def run_engine(tmp_path, controller, mute_strut_at_s=None):
    config = load_config(overrides=SHORT)
    experiment = make_experiment("sine", config.tests)
    backend = SimBackend(config)
    path = tmp_path / "run.mcap"
    backend.open()
    if mute_strut_at_s is not None:
        advance = backend._advance_to

        def advance_and_mute(time_s):
            if time_s >= mute_strut_at_s:
                backend.rig.strut_ecu.muted = True
            return advance(time_s)

        backend._advance_to = advance_and_mute
    try:
        with RunRecorder(path, 0, {"test": "sine", "case": "failing"}, config.to_yaml(),
                         on_full="block") as recorder:
            engine = RunEngine(backend, controller, experiment, recorder, control_rate_hz=1000,
                               max_torque_nm=3.0)
            with pytest.raises(Exception) as info:
                engine.run()
        plant = backend.rig.plant
        return info.value, plant, path, backend.rig.motor_ecu.state
    finally:
        backend.close()


@pytest.mark.parametrize("how", ["raise", "nan"])
def test_a_failing_controller_aborts_the_run_into_the_safe_state(tmp_path, how):
    err, plant, path, motor_state = run_engine(tmp_path, FailingAt(1.0, how))
    assert isinstance(err, RunAborted)
    assert "t = 1.000 s" in str(err)
    # the motor was running at constant torque when the law failed; now it is off and held
    assert motor_state == "disabled"
    assert plant.motor_torque_nm == 0.0
    assert plant.crank_speed_rad_s == 0.0
    with RunLog.open(path) as log:
        events = log.topic_table(topics.SAFETY_EVENT, ["time_s"])
        commands = log.topic_table(topics.MOTOR_COMMAND, ["time_s", "torque_nm"])
    assert len(events["time_s"]) == 1 and events["time_s"][0] == pytest.approx(1.0)
    assert commands["torque_nm"][-1] == 0.0


def test_a_silent_device_stops_the_run_within_its_timeout(tmp_path):
    err, plant, path, motor_state = run_engine(tmp_path, PassiveController(), mute_strut_at_s=1.0)
    assert isinstance(err, DeviceStaleError)
    assert "control strut status is stale" in str(err)
    with RunLog.open(path) as log:
        stop_s = log.topic_table(topics.SAFETY_EVENT, ["time_s"])["time_s"][0]
    timeout_s = load_config().devices.control_strut.status_timeout_s
    assert 1.0 < stop_s <= 1.0 + timeout_s + 0.002
    assert motor_state == "disabled" and plant.motor_torque_nm == 0.0


def test_a_run_whose_log_cannot_be_written_stops_the_rig(tmp_path):
    """The rig never runs on without its log: a writer failure mid-run is a safe stop."""
    config = load_config(overrides=SHORT)
    experiment = make_experiment("sine", config.tests)
    backend = SimBackend(config)
    backend.open()
    try:
        recorder = RunRecorder(tmp_path / "run.mcap", 0, {"test": "sine", "case": "passive"},
                               config.to_yaml(), on_full="block")
        advance = backend._advance_to

        def advance_and_fail_disk(time_s):
            if time_s >= 1.0 and recorder.error is None:
                recorder.error = OSError(28, "No space left on device")
            return advance(time_s)

        backend._advance_to = advance_and_fail_disk
        engine = RunEngine(backend, PassiveController(), experiment, recorder, control_rate_hz=1000,
                           max_torque_nm=3.0)
        with pytest.raises(RunAborted, match="the run log cannot be written"):
            engine.run()
        assert backend.rig.motor_ecu.state == "disabled" and backend.rig.plant.motor_torque_nm == 0.0
        assert engine.stats.ticks <= 1002
        with pytest.raises(RunLogError, match="writing the run log failed"):
            recorder.close()
    finally:
        backend.close()


def _engine(tmp_path, overrides=None, subscribers=()):
    """A short passive sine run on the simulated rig, the engine not yet started."""
    config = load_config(overrides={**SHORT, **(overrides or {})})
    backend = SimBackend(config)
    backend.open()
    recorder = RunRecorder(tmp_path / "run.mcap", 0, {"test": "sine", "case": "passive"},
                           config.to_yaml(), on_full="block")
    engine = RunEngine(backend, PassiveController(), make_experiment("sine", config.tests), recorder,
                       control_rate_hz=1000, max_torque_nm=3.0, subscribers=subscribers)
    return backend, recorder, engine


def _assert_safe(backend):
    rig = backend.rig
    assert rig.motor_ecu.state == "disabled" and rig.plant.motor_torque_nm == 0.0
    assert rig.plant.crank_speed_rad_s == 0.0 and rig.strut_ecu.state == "locked"


def test_a_daq_lost_mid_run_still_ends_in_the_safe_state(tmp_path):
    """The DAQ fails for good (USB unplugged): every read during the stop fails too, and the
    stop goes on from the CAN statuses: torque ramped to zero, drive off, strut locked. The
    stop is confirmed from the motor's status alone (no road samples to judge)."""
    from drivers.errors import DaqError

    backend, recorder, engine = _engine(tmp_path)
    try:
        read = backend.daq.read

        def failing_read(*args, **kwargs):
            if backend.rig.now_s() >= 1.0:
                raise DaqError("DAQmx read failed on Dev1: device removed")
            return read(*args, **kwargs)

        backend.daq.read = failing_read
        with pytest.raises(DaqError, match="device removed") as info:
            engine.run()
        assert info.value.stop_result == "controlled_stop" and info.value.stop_incomplete is None
        _assert_safe(backend)
        recorder.close()
        with RunLog.open(tmp_path / "run.mcap") as log:
            reasons = [e["reason"] for e in log.records(topics.SAFETY_EVENT)]
        assert any("reading the rig failed during the stop" in r for r in reasons)
    finally:
        backend.close()


@pytest.mark.parametrize("how", ["supervisor_stop", "interrupt"])
def test_a_log_that_dies_during_a_stop_does_not_cut_the_stop_short(tmp_path, how):
    """The writer dies once a stop is under way (a supervisor trip; Ctrl-C in the sleep): the
    stop completes unlogged and the run's own error is what comes out."""
    from rig.errors import RunInterrupted

    backend, recorder, engine = _engine(tmp_path)
    try:
        advance, fired = backend._advance_to, []

        def advance_and_fail(time_s):
            if time_s >= 1.0 and how == "supervisor_stop":
                backend.rig.strut_ecu.muted = time_s < 1.01  # silent for 10 ms: a stop, then confirmed
                if engine.supervisor.stop_event is not None and recorder.error is None:
                    recorder.error = OSError(28, "No space left on device")
            lateness = advance(time_s)
            if time_s >= 1.0 and how == "interrupt" and not fired:
                fired.append(time_s)
                recorder.error = OSError(28, "No space left on device")
                raise KeyboardInterrupt
            return lateness

        backend._advance_to = advance_and_fail
        expected = DeviceStaleError if how == "supervisor_stop" else RunInterrupted
        with pytest.raises(expected, match="the rig was stopped safely"):
            engine.run()
        _assert_safe(backend)
        with pytest.raises(RunLogError):
            recorder.close()
    finally:
        backend.close()


def test_a_stop_whose_commands_cannot_be_sent_says_so(tmp_path):
    """A CAN adapter that dies mid-run: nothing reaches the devices, the stop cannot complete,
    and the message says so (the devices' own command timeout stops them)."""
    from drivers.errors import CanBusError

    backend, recorder, engine = _engine(tmp_path)
    try:
        send = backend.network.bus.send  # the adapter itself: every frame, DBC or CANopen

        def dead_adapter(*args, **kwargs):
            if backend.rig.now_s() >= 1.0:
                raise can.CanOperationError("socketcan can0: send failed: Network is down")
            return send(*args, **kwargs)

        backend.network.bus.send = dead_adapter
        with pytest.raises(CanBusError) as info:
            engine.run()
        assert info.value.stop_result == "incomplete"
        assert any("could not be completed" in note for note in info.value.__notes__)
        # the drive and the strut stop on their own watchdogs once the commands are stale
        for _ in range(2):  # the trip, then a plant step under it
            backend.rig.advance_to(backend.rig.now_s() + 0.06)
        assert backend.rig.motor_ecu.state == "fault" and backend.rig.plant.motor_torque_nm == 0.0
        recorder.close()
    finally:
        backend.close()


def test_a_refused_motor_command_does_not_keep_the_strut_from_its_safe_state(tmp_path):
    """The motor drive refuses every command from t = 1 s (its gateway answers errors): the stop
    still sends the PC heartbeat `fault` at once and the strut's commands; the motor drive stops
    on the fault heartbeat (its own watchdog would too). The rig-dbc drive: a gateway's
    MotorCommand."""
    from drivers.errors import CanBusError

    backend, recorder, engine = _engine(tmp_path, {"devices": {"road_motor": {"protocol": "rig-dbc"}}})
    try:
        send = backend.network.send

        def motor_refused(message_name, node_id, signals):
            if message_name == "MotorCommand" and backend.rig.now_s() >= 1.0:
                raise CanBusError("gateway refused the MotorCommand")
            return send(message_name, node_id, signals)

        backend.network.send = motor_refused
        with pytest.raises(CanBusError) as info:
            engine.run()
        assert info.value.stop_result == "incomplete"
        assert backend.network.pc_state == "fault"
        frames = [f for f in backend.network.drain_frame_log() if f.direction == "tx"]
        assert any(f.arbitration_id == 0x700 for f in frames)  # the fault heartbeat went out
        assert any(f.arbitration_id == 0x202 for f in frames)  # and the strut's command
        for _ in range(2):
            backend.rig.advance_to(backend.rig.now_s() + 0.01)
        assert backend.rig.motor_ecu.state == "fault" and backend.rig.plant.motor_torque_nm == 0.0
        recorder.close()
    finally:
        backend.close()


# ------------------------------------------------------------------------------ subscribers
class Listener:
    """A subscriber of both kinds: every record, and the per-second progress."""

    def __init__(self, fail_at_s=None):
        self.records, self.progress, self.fail_at_s = [], [], fail_at_s

    def on_record(self, topic, time_s, record):
        self.records.append((topic, time_s, record))
        if self.fail_at_s is not None and time_s >= self.fail_at_s:
            raise ValueError("the live view lost its window")

    def on_progress(self, simulated_s, total_s):
        self.progress.append((simulated_s, total_s))


@pytest.mark.slow
def test_every_subscriber_gets_every_record_the_log_gets_and_the_progress_each_second(tmp_path):
    """The log is one subscriber among others: a second one sees the same records in the same
    order; the progress comes at every whole simulated second with the run's length."""
    config = load_config(overrides={"tests": {"sine": {**SHORT["tests"]["sine"], "duration_s": 1.5}}})
    experiment = make_experiment("sine", config.tests)
    backend = SimBackend(config)
    listener = Listener()
    path = tmp_path / "run.mcap"
    with backend:
        with RunRecorder(path, 0, {"test": "sine", "case": "passive"}, config.to_yaml(), on_full="block") as rec:
            engine = RunEngine(backend, PassiveController(), experiment, rec, control_rate_hz=1000,
                               max_torque_nm=3.0, subscribers=[listener])
            engine.run()
    total_s = experiment.duration_s
    assert [s for s, _ in listener.progress] == [1.0, 2.0]
    assert all(t == pytest.approx(total_s, abs=1e-9) for _, t in listener.progress)
    seen = {}
    for topic, time_s, record in listener.records:
        assert record["time_s"] == time_s
        seen.setdefault(topic, []).append(record)
    with RunLog.open(path) as log:
        assert log.topics == {topic: len(records) for topic, records in seen.items()}
        for topic, records in seen.items():
            assert log.records(topic) == records, topic
    assert listener.records[0][0] == topics.PHASE and listener.records[0][2]["event"] == "start"
    assert seen[topics.PHASE][-1]["event"] == "end"


def test_a_failing_subscriber_stops_the_run_safely_and_is_passed_over_during_the_stop(tmp_path):
    """A listener that raises mid-run stops the rig (the run never goes on with a listener
    silently gone); it goes on failing during the stop, which completes and is logged."""
    listener = Listener(fail_at_s=1.0)
    backend, recorder, engine = _engine(tmp_path, subscribers=[listener])
    try:
        with pytest.raises(RunAborted, match="the live view lost its window") as info:
            engine.run()
        assert info.value.stop_result == "controlled_stop"
        _assert_safe(backend)
        recorder.close()
        with RunLog.open(tmp_path / "run.mcap") as log:
            events = log.records(topics.SAFETY_EVENT)
            torque = log.topic_table(topics.MOTOR_COMMAND, ["time_s", "torque_nm"])
        assert len(events) == 1 and "the live view lost its window" in events[0]["reason"]
        assert events[0]["time_s"] == pytest.approx(1.0)
        # the stop's records reached the log and the failing listener alike
        assert torque["torque_nm"][-1] == 0.0 and torque["time_s"][-1] > 1.0
        assert listener.records[-1][1] > 1.0
    finally:
        backend.close()


def test_fan_out_hands_each_record_to_every_hook_then_raises_the_first_failure():
    assert fan_out([])("/phase", 0.0, {"time_s": 0.0}) is None
    got = []

    def hook(topic, time_s, record):
        got.append((topic, time_s, record))

    assert fan_out([hook]) is hook  # one listener: nothing between the loop and it

    def broken(topic, time_s, record):
        raise OSError("disk full")

    record = {"time_s": 0.5}
    with pytest.raises(OSError, match="disk full"):
        fan_out([broken, hook])(topics.LOOP_TIMING, 0.5, record)
    assert got == [(topics.LOOP_TIMING, 0.5, record)]


# ------------------------------------------------------------------------------ the devices
class MeasurementsSeen(Controller):
    """Releases the strut and keeps the measurements of every tick."""

    name = "seen"
    required_measurements = ()
    produced_commands = ("strut.mode",)

    def __init__(self):
        self.seen = []

    def reset(self):
        pass

    def update(self, time_s, period_s, measurements):
        self.seen.append(dict(measurements))
        return Commands(strut=StrutCommand("release"))


class HealthSeen(Supervisor):
    """A supervisor that asserts each device's health handed to it is what the device's driver
    says at that tick (``status_age_s``, ``status_timeout_s``, the status's fault code and state)."""

    def __init__(self, config, backend):
        super().__init__(config)
        self.backend, self.ticks, self.sources = backend, 0, set()

    def check(self, time_s, measurements, daq_block_g, statuses, loop, **kwargs):
        drivers = {"road_motor": self.backend.motor, "control_strut": self.backend.strut,
                   "strut_drive": getattr(self.backend, "strut_drive", None),
                   "strut_travel": getattr(self.backend, "strut_travel", None)}
        for device, health in statuses.items():
            driver = drivers[device]
            status = driver.status
            expected = DeviceHealth(driver.status_age_s(time_s), driver.status_timeout_s,
                                    int(status.fault_code) if status is not None else 0,
                                    str(status.state) if status is not None else None)
            assert type(health) is DeviceHealth and health == expected, (time_s, device)
        self.ticks += 1
        self.sources |= set(statuses)
        return super().check(time_s, measurements, daq_block_g, statuses, loop, **kwargs)


@pytest.mark.parametrize("model", ["rig", "full_scale"])
def test_the_engine_reads_every_device_through_its_driver(tmp_path, model):
    """The measurement keys each model gives a law, in order, NaN before a device's first
    status; a missing road motor or strut drive still gives its keys (NaN), the travel keys
    exist only on a vehicle model, whose strut_force_n is the travel monitor's horizontal
    force. Every new status is logged once, on its device's topic."""
    config = load_config(overrides={"sim": {"model": model}})
    backend = SimBackend(config)
    law = MeasurementsSeen()
    experiment = Experiment("short", (Phase("hold", 0.05),), {})
    path = tmp_path / "run.mcap"
    supervisor = HealthSeen(config, backend)
    with backend:
        with RunRecorder(path, 0, {"test": "short", "case": "seen"}, config.to_yaml(), on_full="block") as rec:
            RunEngine(backend, law, experiment, rec, control_rate_hz=1000, max_torque_nm=3.0,
                      supervisor=supervisor).run()
        # the health the engine builds (the age written out) is each driver's own, every tick
        assert supervisor.ticks > 40 and supervisor.sources == (
            {"road_motor", "control_strut", "strut_drive"} if model == "rig" else {"control_strut", "strut_travel"})
        channels = [f"{name}_accel_g" for name in backend.channel_names]
        devices = ["crank_angle_rad", "crank_speed_rad_s", "motor_current_a",
                   "strut_position_m", "strut_velocity_mps", "strut_force_n", "strut_current_a"]
        if model != "rig":
            devices += ["suspension_travel_m", "vertical_force_n"]
        assert all(list(m) == channels + devices for m in law.seen)
        assert all(math.isnan(law.seen[0][k]) for k in devices)  # no status before the first poll
        last = law.seen[-1]
        last_tick_s = (len(law.seen) - 1) * 0.001

        def until_last_tick(records):  # the final stop's ticks are logged too, after the law's last
            return [r for r in records if r["time_s"] <= last_tick_s + 1e-9]

        with RunLog.open(path) as log:
            strut = until_last_tick(log.records(topics.STRUT_STATUS))
            assert last["strut_position_m"] == strut[-1]["position_m"]
            if model == "rig":
                motor = until_last_tick(log.records(topics.MOTOR_STATUS))
                assert last["crank_angle_rad"] == motor[-1]["crank_angle_rad"]
                assert last["strut_current_a"] == until_last_tick(log.records(topics.STRUT_DRIVE))[-1]["current_a"]
                assert last["strut_force_n"] == strut[-1]["force_n"]
                assert topics.STRUT_TRAVEL not in log.topics
                assert list(motor[-1]) == ["time_s", "crank_angle_rad", "crank_speed_rad_s", "current_a",
                                           "state", "fault_code", "counter", "age_s"]
                # a new status is recorded once, not at every tick
                assert all(a["counter"] != b["counter"] for a, b in zip(motor, motor[1:]))
            else:
                travel = log.records(topics.STRUT_TRAVEL)
                assert last["strut_force_n"] == travel[-1]["horizontal_force_n"]
                assert last["suspension_travel_m"] == travel[-1]["suspension_travel_m"]
                assert math.isnan(last["crank_angle_rad"]) and math.isnan(last["strut_current_a"])
                assert topics.MOTOR_STATUS not in log.topics and topics.STRUT_DRIVE not in log.topics
                assert list(travel[-1]) == ["time_s", "suspension_travel_m", "vertical_force_n",
                                            "horizontal_force_n", "counter", "age_s"]
            assert list(strut[-1]) == ["time_s", "position_m", "velocity_mps", "force_n", "state",
                                       "fault_code", "counter", "age_s"]


def test_the_torque_sent_never_exceeds_max_torque_nm_either_sign(tmp_path):
    """An experiment asking for +-5 N m with ``max_torque_nm`` 3: the drive is told, and the log
    records, at most 3 N m each way (the engine's clamp, not the config check, is under test)."""
    config = load_config(overrides=SHORT)
    phases = (Phase("settle", 0.3), Phase("up", 0.2, MotorSetpoint("torque", 5.0, 5.0)),
              Phase("down", 0.2, MotorSetpoint("torque", -5.0, -5.0)), Phase("rampdown", 0.1))
    experiment = Experiment("sine", phases, {})
    backend = SimBackend(config)
    backend.open()
    sent = []
    try:
        command_torque = backend.motor.command_torque

        def spy(torque_nm, *args, **kwargs):
            sent.append(torque_nm)
            return command_torque(torque_nm, *args, **kwargs)

        backend.motor.command_torque = spy
        with RunRecorder(tmp_path / "run.mcap", 0, {"test": "sine", "case": "passive"}, config.to_yaml(),
                         on_full="block") as recorder:
            RunEngine(backend, PassiveController(), experiment, recorder, control_rate_hz=1000,
                      max_torque_nm=3.0).run()
    finally:
        backend.close()
    assert max(sent) == 3.0 and min(sent) == -3.0
    with RunLog.open(tmp_path / "run.mcap") as log:
        logged = log.topic_table(topics.MOTOR_COMMAND, ["torque_nm"])["torque_nm"]
    assert logged.max() == 3.0 and logged.min() == -3.0


@pytest.mark.parametrize("protocol", ["canopen", "rig-dbc"])
def test_each_tick_sends_each_frame_once_the_enabling_tick_too(tmp_path, protocol):
    """One control cycle per tick: the tick that enables the road motor sends its command with
    the torque (CANopen: one RPDO1 and one SYNC, not an enable cycle and a torque cycle)."""
    config = load_config(overrides={**SHORT, "devices": {"road_motor": {"protocol": protocol}}})
    report = run_experiment(config, "sine", "passive", tmp_path / "run.mcap")
    assert report.outcome.stopped_by is None
    with RunLog.open(report.path) as log:
        records = log.records(topics.CAN_FRAMES)
    started = [r for r in records if r["time_s"] > 0.0]
    repeated = []
    for rec in started:
        tx = [f["id"] for f in rec["frames"] if f["dir"] == "tx"]
        if len(tx) != len(set(tx)):
            repeated.append((rec["time_s"], tx))
    assert not repeated, repeated[:3]
    assert sum(len(r["frames"]) for r in started) > len(started)  # the run did talk to its devices
