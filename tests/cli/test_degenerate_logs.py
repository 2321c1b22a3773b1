"""Bad logs are still one line (issue 13): a foreign MCAP and a run log whose numbers no
accelerometer can give end in ``rig: error: ...`` and exit 2, with no numpy RuntimeWarning."""

import warnings

import numpy as np
import pytest
from mcap.writer import Writer

from rig.cli.main import main
from tests.analysis.test_analysis import _write_drop_log


def _foreign(path):
    """A valid MCAP file from another tool: an attachment and metadata, no run log."""
    with open(path, "wb") as f:
        writer = Writer(f)
        writer.start(profile="ros2", library="someone-else")
        writer.add_attachment(0, 0, "notes.txt", "text/plain", b"not a run")
        writer.add_metadata("lab", {"owner": "someone else"})
        writer.finish()
    return path


def _huge(path):
    """A drop log whose body (and so road) acceleration reaches 1e300 g after 2 s."""
    _write_drop_log(path, lambda ts: np.where(ts > 2.0, 1e300, np.sin(30 * ts)))
    return path


@pytest.mark.parametrize("make, message", [(_foreign, "is an MCAP file but not a run log of this project"),
                                           (_huge, "beyond any accelerometer measurement")])
@pytest.mark.parametrize("command", [["analyze"], ["analyze", "--format", "json"], ["export", "--format", "csv"]])
def test_a_bad_log_is_one_line_without_warnings(tmp_path, capsys, make, message, command):
    path = make(tmp_path / "odd.mcap")
    argv = [command[0], str(path), *command[1:]]
    if command[0] == "export":
        argv += ["--out", str(tmp_path / "odd.csv")]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        code = main(argv)
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    if command[0] == "export" and make is _huge:  # the samples are what they are: exported as such
        assert code == 0 and err == []
    else:
        assert code == 2 and len(err) == 1 and err[0].startswith("rig: error: ") and message in err[0]
    assert not [w for w in caught if issubclass(w.category, RuntimeWarning)], [str(w.message) for w in caught]
