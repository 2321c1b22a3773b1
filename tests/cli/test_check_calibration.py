"""Calibration records (issue 14): each accelerometer's serial number, calibration date and due
date in ``daq.channels[]``, strictly typed; recorded in every run's log; a hardware run with an
overdue calibration warns at start and is refused past the grace period unless signed."""

import datetime
import json

import pytest

from rig.cli.main import main
from rig.config import CALIBRATION_GRACE_DAYS, calibration_records, load_config
from rig.errors import RigConfigError
from rig.log.reader import RunLog
from rig.run.runner import run_experiment

TODAY = datetime.date.today()


def channels(due_days_ago: int, serial: str = "SN 4711") -> dict:
    """The default three channels, the body accelerometer due ``due_days_ago`` days ago."""
    due = TODAY - datetime.timedelta(days=due_days_ago)
    body = {"name": "body", "physical_channel": "Dev1/ai0", "sensitivity_v_per_g": 0.1, "bias_v": 0.0,
            "serial": serial, "calibrated_on": due - datetime.timedelta(days=365), "calibration_due": due}
    rest = [{"name": n, "physical_channel": f"Dev1/ai{i}", "sensitivity_v_per_g": 0.1, "bias_v": 0.0}
            for i, n in ((1, "wheel"), (2, "road"))]
    return {"channels": [body, *rest]}


def hardware_yaml(tmp_path, due_days_ago: int, signed: bool = False) -> str:
    due = TODAY - datetime.timedelta(days=due_days_ago)
    text = ("backend: hardware\ndaq:\n  channels:\n"
            f"    - {{name: body, physical_channel: Dev1/ai0, sensitivity_v_per_g: 0.1, bias_v: 0.0,\n"
            f"       serial: SN4711, calibrated_on: 2020-01-01, calibration_due: {due.isoformat()}}}\n"
            "    - {name: wheel, physical_channel: Dev1/ai1, sensitivity_v_per_g: 0.1, bias_v: 0.0}\n"
            "    - {name: road, physical_channel: Dev1/ai2, sensitivity_v_per_g: 0.1, bias_v: 0.0}\n")
    if signed:
        text += 'safety:\n  weakened_by: "A. Lab, last run before the recalibration"\n'
    path = tmp_path / "lab.yaml"
    path.write_text(text)
    return str(path)


@pytest.mark.parametrize("value, message", [
    ('"2026-13-01"', "no such day"),
    ('"01/03/2026"', "ISO date YYYY-MM-DD"),
    ("2026-03-01 10:00:00", "without a time of day"),
    ("20260301", "date"),
])
def test_a_calibration_date_must_be_an_iso_date(tmp_path, capsys, value, message):
    path = tmp_path / "c.yaml"
    path.write_text("daq:\n  channels:\n"
                    f"    - {{name: body, physical_channel: a, sensitivity_v_per_g: 0.1, bias_v: 0.0, "
                    f"calibrated_on: {value}}}\n"
                    "    - {name: wheel, physical_channel: b, sensitivity_v_per_g: 0.1, bias_v: 0.0}\n"
                    "    - {name: road, physical_channel: c, sensitivity_v_per_g: 0.1, bias_v: 0.0}\n")
    assert main(["config", "--config", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("rig: error: ")
    assert "daq.channels.0.calibrated_on" in err and message in err


def test_the_records_are_taken_and_judged_against_the_date():
    config = load_config(overrides={"daq": channels(10)})
    body, wheel, _ = calibration_records(config, TODAY)
    assert body["serial"] == "SN 4711" and body["state"] == "overdue" and body["days_overdue"] == 10
    assert body["calibration_due"] == (TODAY - datetime.timedelta(days=10)).isoformat()
    assert wheel["state"] == "unrecorded" and wheel["serial"] is None
    assert calibration_records(config, TODAY - datetime.timedelta(days=10))[0]["state"] == "in_date"
    late = TODAY + datetime.timedelta(days=CALIBRATION_GRACE_DAYS - 9)
    assert calibration_records(config, late)[0]["state"] == "expired"
    # the stored config (YAML text, dates as ISO strings) loads back as the same config
    assert load_config(overrides={"daq": json.loads(json.dumps(config.model_dump(mode="json")["daq"]))}) == config


def test_due_before_calibrated_is_refused():
    daq = channels(0)
    daq["channels"][0]["calibration_due"] = daq["channels"][0]["calibrated_on"] - datetime.timedelta(days=1)
    with pytest.raises(RigConfigError, match="calibration_due .* is before calibrated_on"):
        load_config(overrides={"daq": daq})


def test_an_overdue_hardware_calibration_warns_at_start(tmp_path, capsys):
    assert main(["run", "sine", "--case", "fixed", "--dry-run", "--config", hardware_yaml(tmp_path, 5)]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("rig: warning: calibration overdue: body accelerometer SN4711")
    assert "(5 days ago)" in err[0]


def test_past_the_grace_period_a_hardware_run_is_refused_unless_signed(tmp_path, capsys):
    days = CALIBRATION_GRACE_DAYS + 1
    out = tmp_path / "run.mcap"
    assert main(["run", "sine", "--case", "fixed", "--config", hardware_yaml(tmp_path, days),
                 "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("rig: error: daq.channels: calibration expired")
    assert "safety.weakened_by" in err and not out.exists()
    assert main(["run", "sine", "--case", "fixed", "--dry-run",
                 "--config", hardware_yaml(tmp_path, days, signed=True)]) == 0
    assert "run anyway: A. Lab, last run before the recalibration" in capsys.readouterr().err
    # the runner refuses it too, for every caller
    config = load_config(hardware_yaml(tmp_path, days))
    with pytest.raises(RigConfigError, match="calibration expired"):
        run_experiment(config, "sine", "passive", out)


def test_a_simulated_overdue_calibration_is_not_refused(tmp_path, capsys):
    path = tmp_path / "sim.yaml"
    path.write_text(open(hardware_yaml(tmp_path, 400)).read().replace("backend: hardware", "backend: sim"))
    assert main(["run", "sine", "--case", "fixed", "--dry-run", "--config", str(path)]) == 0
    assert capsys.readouterr().err == ""


SHORT = {"sine": {"settle_s": 0.1, "lock_s": 0.02, "runup_s": 0.02, "duration_s": 0.02, "rampdown_s": 0.02}}


def test_the_run_log_records_the_calibration_in_use(tmp_path):
    config = load_config(overrides={"tests": SHORT, "daq": channels(-100)})
    report = run_experiment(config, "sine", "passive", tmp_path / "run.mcap")
    with RunLog.open(report.path) as log:
        records = json.loads(log.metadata["calibration"])
    assert [r["channel"] for r in records] == ["body", "wheel", "road"]
    assert records[0]["serial"] == "SN 4711" and records[0]["state"] == "in_date"
    assert records[0]["sensitivity_v_per_g"] == 0.1
    assert records[0]["calibration_due"] == (TODAY + datetime.timedelta(days=100)).isoformat()


def test_a_calibration_file_named_by_the_config_supplies_the_records(tmp_path):
    lab = tmp_path / "lab"
    lab.mkdir()
    (lab / "calibration.yaml").write_text(
        "body: {serial: LW123456, sensitivity_v_per_g: 0.1012, calibrated_on: 2026-03-01, "
        "calibration_due: 2027-03-01}\n")
    (lab / "rig.yaml").write_text("daq:\n  calibration_file: calibration.yaml\n")  # relative to rig.yaml
    config = load_config(lab / "rig.yaml")
    body = config.daq.channels[0]
    assert (body.serial, body.sensitivity_v_per_g) == ("LW123456", 0.1012)
    assert body.calibration_due == datetime.date(2027, 3, 1)
    assert config.daq.channels[1].serial is None  # a channel the file does not name keeps its own
    record = calibration_records(config, datetime.date(2027, 3, 2))[0]
    assert record["state"] == "overdue" and record["sensitivity_v_per_g"] == 0.1012


@pytest.mark.parametrize("text, message", [
    ("bogus: {serial: X}\n", "calibration.yaml: bogus: unknown DAQ channel; channels: body, wheel, road"),
    ("body: {colour: red}\n", "calibration.yaml: body: colour: unknown key"),
    ("body: {calibration_due: 2026-02-30}\n", "not valid YAML: a date that does not exist"),
    ('body: {calibrated_on: "2026-3-1"}\n', "body: calibrated_on: must be an ISO date YYYY-MM-DD"),
    (None, "daq.calibration_file: calibration file not found"),
])
def test_a_bad_calibration_file_is_one_line_naming_it(tmp_path, capsys, text, message):
    if text is not None:
        (tmp_path / "calibration.yaml").write_text(text)
    (tmp_path / "rig.yaml").write_text("daq:\n  calibration_file: calibration.yaml\n")
    assert main(["config", "--config", str(tmp_path / "rig.yaml")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("rig: error: ") and message in err
