"""A third-party package adds a control law through the entry-point group
``quarter_car_rig.controllers``: it appears in `rig controllers` and runs like a built-in one."""

import json
import sys
import textwrap

import pytest

from rig.cli.main import main


@pytest.fixture
def installed_law(tmp_path, monkeypatch):
    """A minimal installed distribution (dist-info with entry_points.txt) on sys.path."""
    (tmp_path / "acme_laws.py").write_text(textwrap.dedent('''
        from controllers.base import Commands, Controller, ModulationCommand, Parameter

        class SoftSpring(Controller):
            """Constant soft stiffness: a law from outside the project."""
            name = "acme-soft"
            description = "constant stiffness and damping (third-party example)"
            required_measurements = ()
            produced_commands = ("setpoint.modulation",)
            parameters = (Parameter("stiffness_n_per_m", 20000.0, "N/m", "the stiffness"),)

            def __init__(self, stiffness_n_per_m=20000.0):
                self.stiffness_n_per_m = float(stiffness_n_per_m)

            def reset(self):
                pass

            def update(self, time_s, period_s, measurements):
                return Commands(setpoint=ModulationCommand(1500.0, self.stiffness_n_per_m))
    '''))
    info = tmp_path / "acme_laws-1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: acme-laws\nVersion: 1.0\n")
    (info / "entry_points.txt").write_text("[quarter_car_rig.controllers]\nacme-soft = acme_laws:SoftSpring\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    yield
    sys.modules.pop("acme_laws", None)


@pytest.mark.slow
def test_entry_point_law_is_listed_and_runs(installed_law, tmp_path, capsys):
    assert main(["controllers", "--format", "json"]) == 0
    listed = {c["name"]: c for c in json.loads(capsys.readouterr().out)}
    assert listed["acme-soft"]["produces"] == ["setpoint.modulation"]
    assert listed["acme-soft"]["parameters"][0] == {"name": "stiffness_n_per_m", "default": 20000.0,
                                                    "unit": "N/m", "description": "the stiffness"}
    out = tmp_path / "acme.mcap"
    assert main(["run", "hump", "--case", "acme-soft", "--model", "two_dof", "--duration", "1.0",
                 "--param", "stiffness_n_per_m=18000", "--out", str(out)]) == 0
    from rig.log.reader import RunLog

    with RunLog.open(out) as log:
        stiffness = log.topic_table("/strut/setpoint", ("stiffness_n_per_m",))["stiffness_n_per_m"]
        assert json.loads(log.metadata["controller_parameters"]) == {"stiffness_n_per_m": 18000.0}
    assert stiffness[0] == 18000.0


def test_a_broken_plug_in_is_one_line_and_does_not_hide_the_others(tmp_path, monkeypatch, capsys):
    """An entry point naming a module that is not there: `rig controllers` still lists every
    built-in law (the broken one marked), and running it is a one-line error naming the plug-in."""
    info = tmp_path / "broken_laws-1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: broken-laws\nVersion: 1.0\n")
    (info / "entry_points.txt").write_text("[quarter_car_rig.controllers]\nbroken = no_such_module:Law\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    assert main(["controllers", "--format", "json"]) == 0
    listed = {c["name"]: c for c in json.loads(capsys.readouterr().out)}
    assert "skyhook" in listed and "cannot be loaded" in listed["broken"]["description"]
    assert main(["run", "hump", "--case", "broken", "--model", "two_dof", "--duration", "1.0",
                 "--out", str(tmp_path / "x.mcap")]) == 2
    err = capsys.readouterr().err.strip()
    assert "entry point 'no_such_module:Law'" in err and "ModuleNotFoundError" in err
    assert len(err.splitlines()) == 1 and not (tmp_path / "x.mcap").exists()
