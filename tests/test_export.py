"""Export of a run's time series to CSV and MAT, read back with csv / scipy.io.loadmat."""

from __future__ import annotations

import csv

import numpy as np
import pytest
from scipy.io import loadmat

from rig.analysis import analyze_run
from rig.errors import RunLogError
from rig.export import export_run
from rig.recorder import RunRecorder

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
    assert str(run["test"][0]) == "drop" and str(run["seed"][0]) == "11" and str(run["rig_log_version"][0]) == "1"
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
