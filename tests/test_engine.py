"""The run engine's safety paths: every failure mid-run ends in the safe state, logged."""

import math

import pytest

from controllers.base import Commands, Controller, StrutCommand
from rig.backends import SimBackend
from rig.config import load_config
from rig.engine import RunEngine
from rig.errors import DeviceStaleError, RunAborted, RunLogError
from rig.experiments import make_experiment
from rig.recorder import RunRecorder
from rig.runlog import RunLog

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
        events = log.topic_table("/safety/event", ["time_s"])
        commands = log.topic_table("/motor/command", ["time_s", "torque_nm"])
    assert len(events["time_s"]) == 1 and events["time_s"][0] == pytest.approx(1.0)
    assert commands["torque_nm"][-1] == 0.0


def test_a_silent_device_stops_the_run_within_its_timeout(tmp_path):
    from controllers.passive import PassiveController

    err, plant, path, motor_state = run_engine(tmp_path, PassiveController(), mute_strut_at_s=1.0)
    assert isinstance(err, DeviceStaleError)
    assert "control strut status is stale" in str(err)
    with RunLog.open(path) as log:
        stop_s = log.topic_table("/safety/event", ["time_s"])["time_s"][0]
    timeout_s = load_config().devices.control_strut.status_timeout_s
    assert 1.0 < stop_s <= 1.0 + timeout_s + 0.002
    assert motor_state == "disabled" and plant.motor_torque_nm == 0.0


def test_a_run_whose_log_cannot_be_written_stops_the_rig(tmp_path):
    """The rig never runs on without its log: a writer failure mid-run is a safe stop."""
    from controllers.passive import PassiveController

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
