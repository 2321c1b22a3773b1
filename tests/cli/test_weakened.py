"""Configs that weaken safety (issue 13): on the hardware backend any setting weaker than the
embedded default needs ``safety.weakened_by``, is printed at every run and by ``rig config``, and
is recorded in the run log; the simulated backend only lists them in ``rig config``."""

import json

import pytest

from rig.cli.main import main
from rig.config import load_config, weakened_settings
from rig.errors import RigConfigError
from rig.log.reader import RunLog
from rig.run.runner import run_experiment

WEAK = "backend: hardware\nsafety:\n  latch_faults: false\n  daq: {gap_action: indicate}\n"
SIGNED = WEAK + '  weakened_by: "A. Lab, bench test of the new strut"\n'
COMMANDS = [["config"], ["run", "sine", "--case", "fixed", "--dry-run"]]


def write(tmp_path, text):
    path = tmp_path / "lab.yaml"
    path.write_text(text)
    return str(path)


@pytest.mark.parametrize("command", COMMANDS)
def test_a_hardware_config_that_weakens_safety_unsigned_is_refused_in_one_line(tmp_path, capsys, command):
    assert main([*command, "--config", write(tmp_path, WEAK)]) == 2
    captured = capsys.readouterr()
    err = captured.err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("rig: error: safety.weakened_by: ")
    assert "safety.daq.gap_action: controlled_stop -> indicate" in err
    assert "safety.latch_faults: true -> false" in err
    assert captured.out == ""


def test_a_real_run_is_refused_before_anything_is_written(tmp_path, capsys):
    out = tmp_path / "runs" / "run.mcap"
    assert main(["run", "sine", "--case", "fixed", "--config", write(tmp_path, WEAK), "--out", str(out)]) == 2
    assert "safety.weakened_by" in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.parametrize("command", COMMANDS)
def test_a_signed_weakening_is_printed(tmp_path, capsys, command):
    assert main([*command, "--config", write(tmp_path, SIGNED)]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["rig: safety weakened by A. Lab, bench test of the new strut: "
                   "safety.daq.gap_action: controlled_stop -> indicate; safety.latch_faults: true -> false"]


def test_rig_config_lists_what_a_sim_config_weakens(tmp_path, capsys):
    path = write(tmp_path, "safety:\n  latch_faults: false\n")
    assert main(["config", "--config", path]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["rig: weaker than the default safety settings: safety.latch_faults: true -> false"]
    # a simulated run says nothing (tests and studies weaken limits on purpose)
    assert main(["run", "sine", "--case", "fixed", "--dry-run", "--config", path]) == 0
    assert capsys.readouterr().err == ""
    assert main(["config"]) == 0
    assert capsys.readouterr().err == ""


SHORT = {"sine": {"settle_s": 0.1, "lock_s": 0.02, "runup_s": 0.02, "duration_s": 0.02, "rampdown_s": 0.02}}


def test_the_run_log_records_the_weakened_settings(tmp_path):
    config = load_config(overrides={"tests": SHORT, "safety": {
        "weakened_by": "A. Lab, wider limit for the drop test",
        "limits": {"body_accel_g": {"hard": 6.0}}}})
    report = run_experiment(config, "sine", "passive", tmp_path / "run.mcap")
    with RunLog.open(report.path) as log:
        metadata = log.metadata
    assert metadata["safety_weakened_by"] == "A. Lab, wider limit for the drop test"
    assert json.loads(metadata["safety_weakened"]) == ["safety.limits.body_accel_g.hard: 5 -> 6"]
    plain = run_experiment(load_config(overrides={"tests": SHORT}), "sine", "passive", tmp_path / "plain.mcap")
    with RunLog.open(plain.path) as log:
        metadata = log.metadata
    assert metadata["safety_weakened_by"] == "" and json.loads(metadata["safety_weakened"]) == []


def test_the_runner_refuses_an_unsigned_hardware_weakening(tmp_path):
    config = load_config(overrides={"backend": "hardware", "tests": SHORT, "safety": {"latch_faults": False}})
    with pytest.raises(RigConfigError, match="safety.weakened_by"):
        run_experiment(config, "sine", "passive", tmp_path / "run.mcap")
    assert not (tmp_path / "run.mcap").exists()


# Every single setting that can weaken safety, compared against the default in its own direction:
# (overrides that weaken it, the entry listed, overrides that make it stricter: nothing listed).
SCALAR_SETTINGS = [
    ({"devices": {"road_motor": {"max_torque_nm": 3.5}}}, "devices.road_motor.max_torque_nm: 3 -> 3.5",
     {"devices": {"road_motor": {"max_torque_nm": 2.0}}}),
    ({"devices": {"control_strut": {"reports_current": False}}},
     "devices.control_strut.reports_current: true -> false", {"devices": {"control_strut": {"reports_current": True}}}),
    ({"safety": {"startup_grace_s": 0.5}}, "safety.startup_grace_s: 0.05 -> 0.5", {"safety": {"startup_grace_s": 0.02}}),
    ({"safety": {"stop_ramp_s": 0.1}}, "safety.stop_ramp_s: 0.02 -> 0.1", {"safety": {"stop_ramp_s": 0.01}}),
    ({"safety": {"stop_confirm_s": 2.0}}, "safety.stop_confirm_s: 0.2 -> 2", {"safety": {"stop_confirm_s": 0.1}}),
    ({"safety": {"sensors": {"saturation_margin_v": 0.01}}}, "safety.sensors.saturation_margin_v: 0.05 -> 0.01",
     {"safety": {"sensors": {"saturation_margin_v": 0.1}}}),
    ({"safety": {"can": {"bad_frames_window_s": 0.01}}}, "safety.can.bad_frames_window_s: 0.1 -> 0.01",
     {"safety": {"can": {"bad_frames_window_s": 1.0}}}),
    ({"devices": {"road_motor": {"status_timeout_s": 0.01}}}, "devices.road_motor.status_timeout_s: 0.006 -> 0.01",
     {"devices": {"road_motor": {"status_timeout_s": 0.004}}}),
]


@pytest.mark.parametrize("weaker, entry, stricter", SCALAR_SETTINGS, ids=[row[1].partition(":")[0] for row in
                                                                         SCALAR_SETTINGS])
def test_each_setting_is_compared_with_the_default_in_its_own_direction(weaker, entry, stricter):
    assert weakened_settings(load_config(overrides=weaker)) == [entry]
    assert weakened_settings(load_config(overrides=stricter)) == []
