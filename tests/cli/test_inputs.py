"""Bad inputs of ``rig run`` and ``rig config``: each is one line on stderr and exit code 2, and
nothing is written."""

import os

import pytest

from rig.cli.main import main


def one_line_error(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("rig: error: ") and "Traceback" not in err
    assert "internal error" not in err
    return err


@pytest.mark.parametrize("command", [["config"], ["run", "sine", "--case", "fixed", "--dry-run"]])
def test_a_yaml_document_nested_100000_deep_is_one_line(tmp_path, capsys, command):
    path = tmp_path / "deep.yaml"
    path.write_text("a: " + "[" * 100_000 + "]" * 100_000 + "\n")
    assert main([*command, "--config", str(path)]) == 2
    err = one_line_error(capsys)
    assert str(path) in err and "nested too deeply" in err


@pytest.mark.parametrize("out", ["x" * 300 + ".mcap", "x" * 300 + "/run.mcap"])
@pytest.mark.parametrize("dry_run", [[], ["--dry-run"]])
def test_an_out_name_too_long_for_the_file_system_is_one_line(tmp_path, capsys, out, dry_run):
    assert main(["run", "sine", "--case", "fixed", "--duration", "0.1", "--out", str(tmp_path / out),
                 *dry_run]) == 2
    err = one_line_error(capsys)
    assert "--out: the name xxx" in err and "longer than the file system allows" in err
    assert os.listdir(tmp_path) == []


def test_rig_config_refuses_a_fifo_without_waiting_on_it(tmp_path, capsys):
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    # a reader that opened the FIFO would wait here for a writer; the check never opens it
    assert main(["config", "--config", str(fifo)]) == 2
    assert f"config file {fifo} is not a regular file" in one_line_error(capsys)


@pytest.mark.parametrize("text, message", [
    ("tests:\n  sine:\n    torque_nm: true\n", "tests.sine.torque_nm: Input should be a valid number, got True"),
    ("safety:\n  latch_faults: \"no\"\n", "safety.latch_faults: Input should be a valid boolean, got 'no'"),
    ("tests:\n  sine:\n    duration_s: \"1e1\"\n", "tests.sine.duration_s: Input should be a valid number, got '1e1'"),
])
def test_a_config_value_of_another_type_is_one_line(tmp_path, capsys, text, message):
    path = tmp_path / "typed.yaml"
    path.write_text(text)
    assert main(["config", "--config", str(path)]) == 2
    assert message in one_line_error(capsys)


@pytest.mark.parametrize("dry_run", [[], ["--dry-run"]])
def test_a_torque_beyond_max_torque_nm_is_refused_before_the_run(tmp_path, capsys, dry_run):
    config = tmp_path / "limit.yaml"
    config.write_text("devices:\n  road_motor:\n    max_torque_nm: 3\n")
    out = tmp_path / "run.mcap"
    assert main(["run", "sine", "--case", "fixed", "--torque", "5", "--config", str(config),
                 "--out", str(out), *dry_run]) == 2
    err = one_line_error(capsys)
    assert err == ("rig: error: --torque: 5 N m is beyond the configured limit devices.road_motor.max_torque_nm "
                   "(3 N m), to which every command is clamped; ask for less or raise the limit "
                   "(tests.sine.torque_nm)")
    assert not out.exists()


def test_dry_run_shows_the_torque_really_commanded(capsys):
    assert main(["run", "sine", "--case", "fixed", "--torque", "2.5", "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert "excite" in out and "torque 2.5 -> 2.5 N m" in out
    assert ("commanded: motor torque 2.5 N m, within the software limit +-3 N m "
            "(devices.road_motor.max_torque_nm; a larger request is refused)") in out


def test_a_file_name_too_long_anywhere_is_one_line_and_exit_2(monkeypatch, capsys):
    """The last line of defence: a command that meets ENAMETOOLONG where no check caught it."""
    import rig.cli.run

    def handler(args):
        open("y" * 300, "w")

    monkeypatch.setattr(rig.cli.run, "cmd_config", handler)
    assert main(["config"]) == 2
    assert "file name too long for the file system: yyy" in one_line_error(capsys)
