"""``rig daq-check`` on the hardware backend needs no CAN bus (issue 14): the DAQ is opened alone."""

from nidaqmx_fake import FakeNidaqmx
from rig.config import load_config
from rig.run.daqcheck import check_daq


def test_daq_check_runs_with_the_can_adapter_missing(monkeypatch):
    fake = FakeNidaqmx()
    fake.install(monkeypatch)
    config = load_config(overrides={"backend": "hardware",
                                    "can": {"interface": "socketcan", "channel": "daq-check-missing0"},
                                    "daq": {"sample_rate_hz": 1000.0}})
    result = check_daq(config, 0.02)  # the old set-up opened the bus first and raised CanBusError
    assert [c.name for c in result.channels] == ["body", "wheel", "road"]
    (task,) = fake.tasks
    assert [c[1] for c in task.calls if c[0] == "add_ai_voltage_chan"] == ["Dev1/ai0", "Dev1/ai1", "Dev1/ai2"]
    assert task.closed


def test_the_simulated_daq_check_reports_nan_samples():
    config = load_config(overrides={"sim": {"faults": [{"kind": "accel_nan", "channel": "road", "start_s": 0.0}]}})
    result = check_daq(config, 0.1)
    road = {c.name: c for c in result.channels}["road"]
    assert road.nonfinite == road.longest_repeat > 0 and not road.ok and not result.ok
    assert "NAN" in result.render()
