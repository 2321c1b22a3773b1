"""``rig daq-check`` on the simulated rig: healthy, stuck and saturated channels."""

from rig.cli.main import main
from rig.config import load_config
from rig.run.daqcheck import check_daq


def test_healthy_simulated_chain_passes(capsys):
    assert main(["daq-check", "--duration", "0.5"]) == 0
    out = capsys.readouterr().out
    assert "2500 samples per channel (expected 2500)" in out and out.strip().endswith("OK")


def test_noise_floor_is_the_configured_noise():
    result = check_daq(load_config(overrides={"sim": {"sensors": {"wheel": {"noise_g_rms": 0.01}}}}), 1.0)
    by_name = {c.name: c for c in result.channels}
    assert abs(by_name["wheel"].ac_rms_g - 0.01) < 0.001
    assert abs(by_name["body"].ac_rms_g - 0.002) < 0.0005


def test_stuck_and_saturated_channels_fail(tmp_path, capsys):
    config = tmp_path / "bad.yaml"
    config.write_text("sim:\n  sensors:\n    body: {noise_g_rms: 0.0, bias_v: 0.0}\n"
                      "    road: {noise_g_rms: 0.002, bias_v: 6.0}\n")
    assert main(["daq-check", "--duration", "0.2", "--config", str(config)]) == 1
    lines = capsys.readouterr().out.splitlines()
    status = {line.split()[0]: line.split()[-1] for line in lines[1:4]}
    assert status == {"body": "STUCK", "wheel": "ok", "road": "SATURATED"}
    assert lines[-1].endswith("FAILED")
