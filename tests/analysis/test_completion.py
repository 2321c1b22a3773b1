"""`rig analyze` tells complete runs from incomplete ones (a supervisor stop, Ctrl-C, a recovered
partial log), on short simulated sine runs of the real engine."""

from __future__ import annotations

import json
import shutil

import pytest

from rig.analysis.logs import run_completion
from rig.analysis.rig_tests import analyze_run
from rig.cli.main import main
from rig.config import load_config
from rig.errors import RigError, RunInterrupted
from rig.log.reader import RunLog
from rig.log.recover import recover_log
from rig.run.runner import run_experiment

pytestmark = pytest.mark.slow  # four engine runs in the fixture, about 10 s; the fast twins are in test_analysis.py

# excite from 1.1 s to 3.1 s (about 2.6 crank revolutions at the default torque)
SHORT = {"tests": {"sine": {"settle_s": 0.5, "lock_s": 0.1, "runup_s": 0.5, "duration_s": 2.0,
                            "rampdown_s": 0.1}}}
STOP_S = 2.5  # every incomplete run below ends here, inside the excite phase


class _CtrlC:
    """A subscriber that presses Ctrl-C at the progress report of `at_s`."""

    def __init__(self, at_s: float) -> None:
        self.at_s = at_s

    def on_progress(self, t: float, _total: float) -> None:
        if t >= self.at_s:
            raise KeyboardInterrupt


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Four sine runs: complete, supervisor-stopped, interrupted, recovered from a cut file."""
    root = tmp_path_factory.mktemp("completion")
    paths = {"complete": root / "complete.mcap"}
    run_experiment(load_config(overrides=SHORT), "sine", "passive", paths["complete"])
    # the supervisor: the control strut goes silent in the excite phase (its own folder: the latch)
    (root / "stopped").mkdir()
    paths["supervisor"] = root / "stopped" / "supervisor.mcap"
    faulty = load_config(overrides={**SHORT, "sim": {"faults": [
        {"kind": "device_silent", "device": "control_strut", "start_s": STOP_S}]}})
    with pytest.raises(RigError, match="supervisor"):
        run_experiment(faulty, "sine", "passive", paths["supervisor"])
    paths["interrupted"] = root / "interrupted.mcap"
    with pytest.raises(RunInterrupted):
        run_experiment(load_config(overrides=SHORT), "sine", "passive", paths["interrupted"],
                       subscribers=[_CtrlC(2.0)])
    # a writer that died: the complete log cut to 75 % of its bytes, then recovered
    broken = root / "broken.mcap"
    shutil.copyfile(paths["complete"], broken)
    with open(broken, "r+b") as f:
        f.truncate(int(broken.stat().st_size * 0.75))
    paths["recovered"] = root / "recovered.mcap"
    recover_log(broken, paths["recovered"])
    return paths


INCOMPLETE = {"supervisor": "supervisor: ", "interrupted": "interrupted: ", "recovered": "recovered: "}


def test_a_complete_run_is_complete(runs):
    result = analyze_run(runs["complete"])
    assert result.complete is True and result.stop_reason is None and result.n_cycles >= 2


@pytest.mark.parametrize("kind", list(INCOMPLETE))
def test_an_incomplete_run_carries_its_reason(runs, kind):
    with RunLog.open(runs[kind]) as log:
        complete, reason = run_completion(log)
    assert complete is False and reason.startswith(INCOMPLETE[kind]), reason
    result = analyze_run(runs[kind])
    assert result.complete is False and result.stop_reason == reason and result.n_cycles >= 1


@pytest.mark.parametrize("kind", list(INCOMPLETE))
def test_an_incomplete_run_is_left_out_of_the_table_unless_asked(runs, kind, capsys):
    files = [str(runs["complete"]), str(runs[kind])]
    assert main(["analyze", *files, "--format", "json"]) == 0
    out, err = capsys.readouterr()
    document = json.loads(out)
    assert [r["file"] for r in document["runs"]] == [files[0]]
    assert all(cell["n_runs"] == 1 for cell in document["table"])
    (left,) = document["left_out"]
    assert left["file"] == files[1] and left["complete"] is False
    assert left["stop_reason"].startswith(INCOMPLETE[kind])
    assert "left out of the table" in err and files[1] in err and len(err.strip().splitlines()) == 1

    assert main(["analyze", *files, "--format", "json", "--include-incomplete"]) == 0
    out, err = capsys.readouterr()
    document = json.loads(out)
    assert [(r["file"], r["complete"]) for r in document["runs"]] == [(files[0], True), (files[1], False)]
    assert document["runs"][1]["stop_reason"].startswith(INCOMPLETE[kind])
    assert all(cell["n_runs"] == 2 for cell in document["table"]) and document["left_out"] == []
    assert err == ""


def test_the_text_table_shows_cycles_completeness_and_reason(runs, capsys):
    assert main(["analyze", str(runs["complete"]), str(runs["supervisor"]), "--include-incomplete"]) == 0
    out = capsys.readouterr().out
    header = next(line for line in out.splitlines() if line.startswith("File"))
    assert header.split() == ["File", "Test", "Case", "Cycles", "Complete", "Stop", "reason"]
    rows = {line.split()[0]: line for line in out.splitlines() if line.endswith(".mcap") or ".mcap " in line}
    assert rows["complete.mcap"].split()[-2:] == ["yes", "-"]
    assert " no " in rows["supervisor.mcap"] and "supervisor: " in rows["supervisor.mcap"]
