"""Run logs of format version 1 still analyse, export and recover (the log format is a promise).

``data/v1-sine-synthetic.mcap`` was written by the recorder of format version 1 (commit 8ebbd57,
mcap's own writer, /daq/accel as JSON): ``rig.studies.bench.write_synthetic_sine_log(path, 0.125,
control_rate_hz=100.0, daq_rate_hz=500.0)``. Its analysis then gave the figures below.
``data/v2-sine-synthetic-adb89da.mcap`` is the same call with the version-2 recorder of commit
adb89da (before the commands and strut statuses moved to the per-tick chunk stream); its analysis
gave the same figures.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from rig.analysis.rig_tests import analyze_run
from rig.log.export import export_run
from rig.log.reader import RunLog
from rig.log.recorder import RunRecorder
from rig.log.recover import recover_log

V1_LOG = Path(__file__).parent / "data" / "v1-sine-synthetic.mcap"
V2_ADB89DA_LOG = Path(__file__).parent / "data" / "v2-sine-synthetic-adb89da.mcap"

#: analyze_run of the fixture with the version-1 code (commit 8ebbd57); since session 8 the rms sums
#: squares with numpy's pairwise sum instead of BLAS's dot (the same on every machine), which moved
#: road_rms_g, tda_rms_g and cba_gain by one ulp (0.3536270439155072, 0.08069924611718592,
#: 0.39952497870887 before)
V1_RESULT = {"road_rms_g": 0.35362704391550714, "cba_rms_g": 0.14128283719122364, "tda_rms_g": 0.0806992461171859,
             "cba_gain": 0.39952497870887005, "tda_gain": 0.22820439642751855, "window_s": [6.0, 6.5], "n_cycles": 1,
             "n_samples": 250, "sample_rate_hz": 500.0, "complete": True}


def test_a_version_1_log_analyses_as_it_did():
    with RunLog.open(V1_LOG) as log:
        assert log.metadata["rig_log_version"] == "1"
        assert log.channel_metadata("/daq/accel")["accel_channels"] == "body_accel_g,wheel_accel_g,road_accel_g"
    result = analyze_run(V1_LOG)
    for key, value in V1_RESULT.items():
        assert getattr(result, key) == value, key


def test_an_earlier_version_2_log_analyses_exports_and_recovers_as_it_did(tmp_path):
    with RunLog.open(V2_ADB89DA_LOG) as log:
        assert log.metadata["rig_log_version"] == "2"
        accel = log.accel()
    result = analyze_run(V2_ADB89DA_LOG)
    for key, value in V1_RESULT.items():
        assert getattr(result, key) == value, key
    out = export_run(V2_ADB89DA_LOG, "csv", tmp_path / "v2.csv")
    with open(out, newline="") as f:
        assert sum(1 for _ in f) - 1 == len(accel) == 750 * 5
    data = V2_ADB89DA_LOG.read_bytes()
    (tmp_path / "cut.mcap").write_bytes(data[: len(data) * 9 // 10])
    report = recover_log(tmp_path / "cut.mcap", tmp_path / "fixed.mcap")
    assert not report.finished and report.messages > 0
    with RunLog.open(tmp_path / "fixed.mcap") as log:
        np.testing.assert_array_equal(log.accel().body_accel_g, accel.body_accel_g[: len(log.accel())])


@pytest.mark.parametrize("path", [V1_LOG, V2_ADB89DA_LOG])
def test_the_readers_own_summary_parse_equals_mcaps(path):
    """RunLog parses the summary section itself (its chunk indexes with struct): the same records
    as the mcap library's reader."""
    with RunLog.open(path) as log, open(path, "rb") as f:
        theirs = make_reader(f).get_summary()
        ours = log._summary
        assert len(ours.chunk_indexes) > 10
        assert ours.chunk_indexes == theirs.chunk_indexes and ours.channels == theirs.channels
        assert ours.schemas == theirs.schemas and ours.statistics == theirs.statistics
        assert ours.metadata_indexes == theirs.metadata_indexes and ours.attachment_indexes == theirs.attachment_indexes


def test_a_version_1_log_exports_and_recovers(tmp_path):
    out = export_run(V1_LOG, "csv", tmp_path / "v1.csv")
    with open(out, newline="") as f:
        rows = list(csv.reader(f))
    assert rows[0] == ["time_s", "body_accel_g", "wheel_accel_g", "road_accel_g", "tda_accel_g"]
    with RunLog.open(V1_LOG) as log:
        accel = log.accel()
    assert len(rows) - 1 == len(accel) == 750 * 5
    np.testing.assert_array_equal(np.array([float(r[1]) for r in rows[1:]]), accel.body_accel_g)
    # a version-1 file cut mid-way (its writer killed) recovers to a version-1 log that analyses
    data = V1_LOG.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 9 // 10])
    report = recover_log(cut, tmp_path / "fixed.mcap")
    assert not report.finished and report.messages > 0
    with RunLog.open(tmp_path / "fixed.mcap") as log:
        assert log.metadata["rig_log_version"] == "1"
        assert 0 < len(log.accel()) < len(accel)
        np.testing.assert_array_equal(log.accel().body_accel_g, accel.body_accel_g[: len(log.accel())])


@pytest.mark.parametrize("version", ["1", "2", "3"])
def test_both_versions_give_the_same_samples_and_tables(tmp_path, version):
    """The current recorder still writes versions 1 and 2 on request; all read back the same."""
    rng = np.random.default_rng(3)
    blocks = rng.standard_normal((40, 3, 5))
    blocks[7, 1, 2] = np.nan  # a non-finite sample survives both encodings as NaN
    path = tmp_path / f"v{version}.mcap"
    with RunRecorder(path, 10**18, {"test": "sine"}, "", rig_log_version=version) as rec:
        for k in range(40):
            t = k / 1000
            rec.write("/daq/accel", t, {"time_s": t, "first_sample_index": 5 * k, "sample_rate_hz": 5000.0,
                                        "overrun": k == 3, "body_accel_g": blocks[k, 0].tolist(),
                                        "wheel_accel_g": blocks[k, 1], "road_accel_g": blocks[k, 2].tolist()})
            rec.write("/motor/status", t, {"time_s": t, "crank_angle_rad": 0.1 * k})
    with RunLog.open(path) as log:
        assert log.metadata["rig_log_version"] == version
        accel = log.accel()
        np.testing.assert_array_equal(accel.wheel_accel_g, blocks[:, 1].ravel())
        np.testing.assert_array_equal(accel.road_accel_g, blocks[:, 2].ravel())
        np.testing.assert_allclose(accel.time_s, np.arange(200) / 5000.0, rtol=0, atol=1e-12)
        assert accel.overrun_blocks == 1 and accel.n_blocks == 40 and accel.gaps == 0
        records = log.records("/daq/accel")
        assert records[3]["overrun"] is True and records[3]["first_sample_index"] == 15
        assert records[5]["body_accel_g"] == blocks[5, 0].tolist()
        np.testing.assert_array_equal(log.topic_table("/motor/status", ["crank_angle_rad"])["crank_angle_rad"],
                                      0.1 * np.arange(40))
