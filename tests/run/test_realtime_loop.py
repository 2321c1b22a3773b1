"""A wall-clock run: its clock starts at tick 0, its summary has the lateness figures, and the
optional real-time scheduling and memory locking (control.realtime_priority, control.lock_memory)
never stop a run: without the rights there is one warning line. Nothing here depends on the
machine's speed or load."""

import os

import pytest

from rig.config import load_config
from rig.errors import RigConfigError
from rig.log.reader import RunLog
from rig.run import engine
from rig.run.runner import run_experiment

#: the loop checks only indicate: a loaded machine is late, which is not what is tested here
LENIENT = {"limits": {"loop_lateness_s": {"soft": 1.0, "hard": 5.0, "debounce_samples": 1,
                                          "hard_action": "indicate"}},
           "loop": {"max_consecutive_overruns": 100000, "overrun_action": "indicate"},
           # the simulated rig runs in its own process (sim.process: auto): a loaded machine can
           # delay its statuses too
           "devices": {"stale_action": "indicate"}}


def _config(**control):
    return load_config(overrides={
        "tests": {"drop": {"settle_s": 0.1, "lock_s": 0.0, "lift_s": 0.1, "record_s": 0.1}},
        "sim": {"realtime": True}, "safety": LENIENT, "control": control,
        "devices": {"road_motor": {"command_timeout_s": 5.0}, "control_strut": {"command_timeout_s": 5.0}}})


def test_a_realtime_run_starts_at_tick_0_and_summarises_its_lateness(tmp_path, monkeypatch, capsys):
    def refuse(*args):
        raise PermissionError(1, "Operation not permitted")

    class NoLock:
        def mlockall(self, flags):
            return -1

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    monkeypatch.setattr(engine, "_libc", lambda: NoLock())
    out = tmp_path / "rt.mcap"
    report = run_experiment(_config(realtime_priority=50, lock_memory=True), "drop", "passive", out)
    err = capsys.readouterr().err.strip().splitlines()
    warnings = [line for line in err if line.startswith("rig: warning:")]
    assert len(warnings) == 2
    assert "control.realtime_priority 50: SCHED_FIFO not permitted" in warnings[0]
    assert "control.lock_memory: mlockall not permitted" in warnings[1]
    assert report.outcome.stopped_by is None
    with RunLog.open(out) as log:
        assert log.metadata["clock"] == "wall"
        ticks = log.topic_table("/loop/timing", ["time_s", "tick"])
        summary = log.summary()
        accel = log.accel()
    assert ticks["tick"][0] == 0 and ticks["time_s"][0] == 0.0
    assert list(ticks["tick"][:5]) == [0, 1, 2, 3, 4]
    # the DAQ's samples are timed from tick 0 (samples of the set-up are not in the run)
    assert -0.002 < accel.time_s[0] < 0.002 and accel.gaps == 0
    for key in ("lateness_p50_s", "lateness_p99_s", "lateness_p999_s", "lateness_max_s", "overruns"):
        assert key in summary
    assert summary["lateness_p50_s"] <= summary["lateness_p99_s"] <= summary["lateness_p999_s"] \
        <= summary["lateness_max_s"]
    assert summary["ticks"] == len(ticks["tick"])


def test_scheduling_is_restored_after_a_permitted_run(monkeypatch):
    calls = []
    monkeypatch.setattr(os, "sched_getscheduler", lambda pid: 0)
    monkeypatch.setattr(os, "sched_getparam", lambda pid: os.sched_param(0))
    monkeypatch.setattr(os, "sched_setscheduler", lambda pid, policy, param: calls.append(
        (policy, param.sched_priority)))
    with engine._realtime_privileges(42, False):
        assert calls == [(os.SCHED_FIFO, 42)]
    assert calls[-1] == (0, 0)


@pytest.mark.parametrize("bad", [0, 100, "high"])
def test_a_priority_outside_1_to_99_is_a_config_error(bad):
    with pytest.raises((RigConfigError, ValueError)):
        _config(realtime_priority=bad)
