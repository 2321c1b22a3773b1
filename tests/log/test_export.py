"""Export of a run's time series to CSV and MAT, read back with csv / scipy.io.loadmat."""

from __future__ import annotations

import csv
import os

import numpy as np
import pytest
from scipy.io import loadmat

import rig.log.export
from rig.analysis.rig_tests import analyze_run
from rig.errors import RunLogError
from rig.log.export import export_run
from rig.log.recorder import RIG_LOG_VERSION
from rig.log.recorder import RunRecorder

RATE_HZ = 1000.0
OFFSET_S = 0.5  # the DAQ's first sample is 0.5 s after the start of the run
N_BLOCKS, PER_BLOCK = 40, 5
CONFIG = "backend: sim\n"


@pytest.fixture(scope="module")
def run_log(tmp_path_factory):
    path = tmp_path_factory.mktemp("export") / "run.mcap"
    with RunRecorder(path, 1_700_000_000_000_000_000, {"test": "drop", "case": "fixed", "seed": 11}, CONFIG) as rec:
        for k in range(N_BLOCKS):
            idx = k * PER_BLOCK
            i = idx + np.arange(PER_BLOCK)
            rec.write("/daq/accel", OFFSET_S + idx / RATE_HZ, {
                "first_sample_index": idx, "sample_rate_hz": RATE_HZ, "overrun": False,
                "body_accel_g": (0.001 * i).tolist(), "wheel_accel_g": (np.sin(i) / 3).tolist(),
                "road_accel_g": (0.1 * np.cos(i)).tolist()})
    return path


def _expected():
    i = np.arange(N_BLOCKS * PER_BLOCK)
    return {"time_s": OFFSET_S + i / RATE_HZ, "body_accel_g": 0.001 * i, "wheel_accel_g": np.sin(i) / 3,
            "road_accel_g": 0.1 * np.cos(i), "tda_accel_g": np.sin(i) / 3 - 0.1 * np.cos(i)}


def test_csv_round_trip(run_log, tmp_path):
    out = export_run(run_log, "csv", tmp_path / "run.csv")
    with open(out, newline="") as f:
        rows = list(csv.reader(f))
    assert rows[0] == ["time_s", "body_accel_g", "wheel_accel_g", "road_accel_g", "tda_accel_g"]
    data = np.array(rows[1:], dtype=float)
    assert data.shape == (N_BLOCKS * PER_BLOCK, 5)
    expected = _expected()
    np.testing.assert_allclose(data[:, 0], expected["time_s"], atol=1e-9)
    for j, name in enumerate(rows[0][1:], start=1):
        np.testing.assert_array_equal(data[:, j], expected[name])  # 17 significant digits: exact


def test_mat_round_trip(run_log, tmp_path):
    out = export_run(run_log, "mat", tmp_path / "run.mat")
    mat = loadmat(out)
    expected = _expected()
    for name, values in expected.items():
        assert mat[name].shape == (values.size, 1)
        np.testing.assert_array_equal(mat[name][:, 0], values)
    run = mat["run"][0, 0]
    assert str(run["test"][0]) == "drop" and str(run["seed"][0]) == "11" and str(run["rig_log_version"][0]) == RIG_LOG_VERSION
    assert str(mat["config_yaml"][0]) == CONFIG


def test_export_time_base_is_the_analysis_time_base(tmp_path):
    """A sample's time_s in the export is the time the analysis windows are expressed in."""
    path = tmp_path / "drop.mcap"
    with RunRecorder(path, 0, {"test": "drop", "case": "passive"}, "") as rec:
        rec.write("/phase", 0.0, {"name": "settle", "event": "start"})
        rec.write("/phase", 1.0, {"name": "release", "event": "start"})
        for k in range(300):
            idx = k * PER_BLOCK
            t = OFFSET_S + (idx + np.arange(PER_BLOCK)) / RATE_HZ
            body = np.where(t >= 1.0, np.exp(-(t - 1.0) / 0.05) * np.sin(2 * np.pi * 8 * (t - 1.0)), 0.0)
            rec.write("/daq/accel", t[0], {"first_sample_index": idx, "sample_rate_hz": RATE_HZ, "overrun": False,
                                           "body_accel_g": body.tolist(), "wheel_accel_g": (2 * body).tolist(),
                                           "road_accel_g": (0.5 * body + 0.01 * np.sin(300 * t)).tolist()})
    result = analyze_run(path)
    mat = loadmat(export_run(path, "mat", tmp_path / "drop.mat"))
    t = mat["time_s"][:, 0]
    start, end = result.window_s
    w = (t >= start) & (t < end)
    assert np.count_nonzero(w) == result.n_samples
    body, road = mat["body_accel_g"][w, 0], mat["road_accel_g"][w, 0]
    assert np.std(body) / np.std(road) == pytest.approx(result.cba_gain, rel=1e-12)
    first_nonzero = t[np.flatnonzero(mat["body_accel_g"][:, 0])[0]]
    assert first_nonzero == pytest.approx(1.0 + 1 / RATE_HZ)  # the release is at 1.0 s in both


def test_export_errors(run_log, tmp_path):
    with pytest.raises(ValueError, match="unknown export format"):
        export_run(run_log, "xlsx", tmp_path / "x.xlsx")
    with pytest.raises(RunLogError, match="no such run log"):
        export_run(tmp_path / "missing.mcap", "csv", tmp_path / "x.csv")
    with pytest.raises(RunLogError, match="cannot write"):
        export_run(run_log, "csv", tmp_path / "no" / "dir" / "x.csv")


def _tmp_files(folder):
    return [p.name for p in folder.iterdir() if p.name.endswith(".tmp")]


def test_export_never_overwrites_its_run_log(run_log, tmp_path):
    log = tmp_path / "run.mcap"
    log.write_bytes(run_log.read_bytes())
    original = log.read_bytes()
    link = tmp_path / "link.mcap"
    link.symlink_to(log)
    os.link(log, tmp_path / "hard.mcap")
    cwd = os.getcwd()
    os.chdir(tmp_path)
    try:
        spellings = [log, "run.mcap", "./run.mcap", link, tmp_path / "hard.mcap", tmp_path / "sub" / ".." / "run.mcap"]
        (tmp_path / "sub").mkdir()
        for out in spellings:
            for fmt in ("csv", "mat"):
                with pytest.raises(RunLogError, match=r"the export would overwrite the run log .*run\.mcap") as info:
                    export_run("run.mcap", fmt, out)
                assert "\n" not in str(info.value) and str(out).lstrip("./") in str(info.value)
    finally:
        os.chdir(cwd)
    assert log.read_bytes() == original
    assert _tmp_files(tmp_path) == []


def test_bad_output_paths_give_one_line_run_log_errors(run_log, tmp_path):
    a_file = tmp_path / "afile"
    a_file.write_text("x")
    cases = [(tmp_path, "is a directory"), (a_file / "x.csv", "afile is not a folder"),
             (tmp_path / "none" / "x.csv", "the folder .*none does not exist")]
    if os.path.exists("/dev/full"):  # a device node is refused, not written (nor replaced)
        cases.append(("/dev/full", "is a character device, not a regular file; the export is written only"))
    if os.geteuid() != 0:  # root writes anywhere
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o500)
        cases.append((ro / "x.csv", "cannot write the export: Permission denied"))
    for out, message in cases:
        for fmt in ("csv", "mat"):
            with pytest.raises(RunLogError, match=message) as info:
                export_run(run_log, fmt, out)
            assert str(out) in str(info.value) and "\n" not in str(info.value)
    assert a_file.read_text() == "x"


def test_a_failed_export_leaves_no_partial_file(run_log, tmp_path, monkeypatch):
    out = tmp_path / "run.csv"
    out.write_text("the previous export\n")
    out.chmod(0o640)

    def half_then_full(columns, f):
        f.write(b"time_s,body_accel_g\n0.0,")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(rig.log.export, "_write_csv", half_then_full)
    with pytest.raises(RunLogError, match=r"run\.csv: cannot write the export: No space left on device"):
        export_run(run_log, "csv", out, force=True)
    assert out.read_text() == "the previous export\n"
    assert _tmp_files(tmp_path) == []
    monkeypatch.undo()
    export_run(run_log, "csv", out, force=True)  # now it works, replacing the old file, keeping its mode
    assert out.read_text().startswith("time_s,body_accel_g,")
    assert (out.stat().st_mode & 0o777) == 0o640
    assert _tmp_files(tmp_path) == []


def test_a_new_export_gets_the_usual_mode_and_exactly_its_name(run_log, tmp_path):
    out = export_run(run_log, "mat", tmp_path / "run_without_extension")
    assert out == tmp_path / "run_without_extension" and out.exists()
    assert not (tmp_path / "run_without_extension.mat").exists()
    umask = os.umask(0)
    os.umask(umask)
    assert (out.stat().st_mode & 0o777) == 0o666 & ~umask
    assert loadmat(out)["time_s"].shape == (N_BLOCKS * PER_BLOCK, 1)


def test_export_of_a_corrupt_log_is_a_run_log_error(run_log, tmp_path):
    data = bytearray(run_log.read_bytes())
    mid = len(data) // 2
    data[mid : mid + 32] = bytes(32)
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    with pytest.raises(RunLogError, match=r"bad\.mcap: the run log is corrupt"):
        export_run(bad, "csv", tmp_path / "bad.csv")
    assert not (tmp_path / "bad.csv").exists() and _tmp_files(tmp_path) == []
