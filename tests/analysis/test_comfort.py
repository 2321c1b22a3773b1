"""ISO 2631-1 comfort figures (rig/analysis/comfort.py): the Wk weighting against the standard's
table, the weighted rms, VDV and crest factor on known signals, and their place in ``rig analyze``."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy import signal as sps

from rig.analysis.comfort import _polynomials, comfort_figures, wk_response, wk_sos, wk_weighted
from rig.analysis.road_tests import ROAD_COLUMNS
from rig.cli.main import main
from rig.config import load_config
from rig.log.reader import RunLog
from rig.run.runner import run_experiment
from test_spectra import write_synthetic_sine_log

#: ISO 2631-1:1997 Table 3, weighting Wk, factor x 1000 at the nominal one-third-octave band
#: centres 0.1 ... 400 Hz.
ISO_2631_WK_X1000 = {
    0.1: 31.2, 0.125: 48.6, 0.16: 79.0, 0.2: 121, 0.25: 182, 0.315: 263, 0.4: 352, 0.5: 418, 0.63: 459,
    0.8: 477, 1.0: 482, 1.25: 484, 1.6: 494, 2.0: 531, 2.5: 631, 3.15: 804, 4.0: 967, 5.0: 1039,
    6.3: 1054, 8.0: 1036, 10.0: 988, 12.5: 902, 16.0: 768, 20.0: 636, 25.0: 513, 31.5: 405, 40.0: 314,
    50.0: 246, 63.0: 186, 80.0: 132, 100.0: 88.7, 125.0: 54.0, 160.0: 28.5, 200.0: 15.2, 250.0: 7.90,
    315.0: 3.98, 400.0: 1.95,
}


@pytest.mark.parametrize("frequency_hz, factor_x1000", ISO_2631_WK_X1000.items())
def test_wk_matches_the_tabulated_weighting_factors(frequency_hz, factor_x1000):
    # the table gives three significant figures; the definition reproduces it within 0.3 %
    assert 1000 * abs(wk_response(frequency_hz)) == pytest.approx(factor_x1000, rel=0.005)


def test_digital_wk_follows_the_analog_definition_below_a_tenth_of_the_sample_rate():
    f = np.geomspace(0.1, 100.0, 40)
    _, h = sps.sosfreqz(wk_sos(1000.0), worN=f, fs=1000.0)
    below = f <= 50.0
    assert np.allclose(np.abs(h[below]), np.abs(wk_response(f[below])), rtol=0.01)


@pytest.mark.parametrize("sample_rate_hz", [50.0, 200.0, 333.3, 1000.0, 1024.0, 5000.0, 20000.0])
def test_the_numpy_design_and_filter_are_scipys_to_the_last_digit(sample_rate_hz):
    # wk_sos does scipy's tf2zpk / bilinear_zpk / zpk2sos arithmetic without importing
    # scipy.signal, and wk_weighted its sosfilt: both must give scipy's numbers exactly
    num, den = _polynomials()
    z, p, k = sps.tf2zpk(num, den)
    expected = sps.zpk2sos(*sps.bilinear_zpk(z, p, k, sample_rate_hz))
    got = wk_sos(sample_rate_hz)
    assert got.shape == expected.shape == (4, 6)
    assert np.array_equal(got, expected)
    x = np.random.default_rng(int(sample_rate_hz)).standard_normal(5000)
    x[1000:1010] += 50.0
    assert np.array_equal(wk_weighted(x, sample_rate_hz), sps.sosfilt(expected, x))


def test_a_sine_gives_its_weighted_rms_vdv_and_crest_factor():
    fs, f0, amplitude = 1000.0, 5.0, 2.0
    t = np.arange(int(40 * fs)) / fs
    a = amplitude * np.sin(2 * np.pi * f0 * t)
    window = t >= 20.0  # the 0.4 Hz high-pass has settled
    got = comfort_figures(a, fs, window)
    gain = abs(wk_response(f0))
    assert got["iso2631_wk_rms_m_s2"] == pytest.approx(gain * amplitude / math.sqrt(2), rel=1e-3)
    # integral of sin^4 over T = 3 T / 8
    assert got["vdv_m_s1_75"] == pytest.approx(gain * amplitude * (3 * 20.0 / 8) ** 0.25, rel=1e-3)
    assert got["crest_factor"] == pytest.approx(math.sqrt(2), rel=1e-3)


def test_the_weighting_takes_out_what_a_person_does_not_feel():
    fs = 1000.0
    t = np.arange(int(30 * fs)) / fs
    window = t >= 15.0
    felt = comfort_figures(np.sin(2 * np.pi * 6.3 * t), fs, window)["iso2631_wk_rms_m_s2"]
    slow = comfort_figures(np.sin(2 * np.pi * 0.1 * t), fs, window)["iso2631_wk_rms_m_s2"]
    assert slow < 0.05 * felt


def test_a_shock_has_a_high_crest_factor_and_dominates_the_vdv():
    fs = 1000.0
    rng = np.random.default_rng(0)
    a = 0.1 * rng.standard_normal(int(20 * fs))
    calm = comfort_figures(a, fs)
    a[10_000:10_050] += 20.0
    shocked = comfort_figures(a, fs)
    assert calm["crest_factor"] < 6 < 9 < shocked["crest_factor"]
    assert shocked["vdv_m_s1_75"] > 3 * calm["vdv_m_s1_75"]


def test_weighting_starts_at_rest_and_refuses_bad_input():
    assert np.all(wk_weighted(np.zeros(100), 1000.0) == 0.0)
    with pytest.raises(ValueError, match="sample rate"):
        wk_sos(0.0)
    with pytest.raises(ValueError, match="1-D"):
        wk_weighted(np.zeros((2, 10)), 1000.0)
    with pytest.raises(ValueError, match="non-finite"):
        comfort_figures([0.0, np.nan, 1.0], 1000.0)
    with pytest.raises(ValueError, match="at least 2"):
        comfort_figures([1.0], 1000.0)
    assert math.isnan(comfort_figures(np.zeros(100), 1000.0)["crest_factor"])


def test_the_comfort_columns_extend_the_road_table():
    assert ROAD_COLUMNS[-3:] == ("iso2631_wk_rms_m_s2", "vdv_m_s1_75", "crest_factor")
    assert ROAD_COLUMNS[:16][-3:] == ("complete", "stop_reason", "n_cycles")  # the documented ones first


def test_rig_runs_have_no_comfort_keys(tmp_path, capsys):
    path = write_synthetic_sine_log(tmp_path / "sine.mcap")
    assert main(["analyze", str(path), "--format", "json"]) == 0
    run = json.loads(capsys.readouterr().out)["runs"][0]
    assert not {"iso2631_wk_rms_m_s2", "vdv_m_s1_75", "crest_factor"} & set(run)


@pytest.mark.slow
def test_rig_analyze_gives_the_comfort_figures_of_a_vehicle_run(tmp_path, capsys):
    path = tmp_path / "bump.mcap"
    overrides = {"sim": {"model": "two_dof"}, "tests": {"bump": {"settle_s": 0.2, "lock_s": 0.0, "record_s": 1.5}}}
    run_experiment(load_config(overrides=overrides), "bump", "passive", path)
    assert main(["analyze", str(path), "--format", "json"]) == 0
    run = json.loads(capsys.readouterr().out)["runs"][0]
    with RunLog.open(path) as log:
        truth = log.topic_table("/sim/truth", ("body_accel_mps2",))
    t = truth["time_s"]
    inside = (t >= run["window_s"][0] - 1e-9) & (t <= run["window_s"][1] + 1e-9)
    expected = comfort_figures(truth["body_accel_mps2"], 1.0 / (t[1] - t[0]), inside)
    for key, value in expected.items():
        assert run[key] == pytest.approx(value, rel=1e-9)
    # a 10 cm bump at 40 mph is felt: well above the 0.315 m/s^2 "not uncomfortable" of ISO 2631-1 Annex C
    assert run["iso2631_wk_rms_m_s2"] > 0.315 and run["crest_factor"] > 1.5
    assert main(["analyze", str(path), "--format", "csv"]) == 0
    header, row = capsys.readouterr().out.splitlines()[:2]
    assert header.endswith(",iso2631_wk_rms_m_s2,vdv_m_s1_75,crest_factor")
    assert float(row.split(",")[-3]) == pytest.approx(run["iso2631_wk_rms_m_s2"])
