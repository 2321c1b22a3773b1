"""Spectra of a run (rig/analysis/spectra.py, ``rig spectra``): PSD peaks, H1 against known
transfer functions, the two-DOF model against its closed-form response."""

from __future__ import annotations

import csv
import io
import json

import numpy as np
import pytest
from scipy import signal as sps

from rig.analysis.rig_tests import analyze_run
from rig.analysis.spectra import SPECTRA_COLUMNS, compute_spectra, default_nperseg, run_spectra
from rig.cli.main import main
from rig.config import load_config
from rig.errors import RunLogError
from rig.log.recorder import RunRecorder
from rig.run.runner import run_experiment
from sim_backend.two_dof_response import two_dof_frequency_response

DAQ_HZ = 2000.0
TICK_HZ = 250.0
PER_TICK = int(DAQ_HZ / TICK_HZ)
#: The synthetic body is the road through this filter (a 2nd-order low-pass at 40 Hz).
BODY_SOS = sps.butter(2, 40.0, fs=DAQ_HZ, output="sos")


def write_synthetic_sine_log(path, *, crank_hz=1.5, excite=(1.0, 9.0), end_s=9.5, seed=0, case="fixed",
                             events=()):
    """A sine-test log whose road is a crank-locked sine plus broadband noise and whose body is
    the road through :data:`BODY_SOS` (wheel: 1.2 x road), with phases and a crank angle."""
    rng = np.random.default_rng(seed)
    n = int(end_s * DAQ_HZ)
    t = np.arange(n) / DAQ_HZ
    road = 0.5 * np.sin(2 * np.pi * crank_hz * t) + 0.05 * rng.standard_normal(n)
    body = sps.sosfilt(BODY_SOS, road) + 1e-4 * rng.standard_normal(n)
    wheel = 1.2 * road + 1e-4 * rng.standard_normal(n)
    phases = json.dumps([{"name": "runup", "duration_s": excite[0]},
                         {"name": "excite", "duration_s": excite[1] - excite[0]}])
    meta = {"test": "sine", "case": case, "seed": seed, "phases": phases, "software_version": "test",
            "git_revision": "abc123", "controller_parameters": "{}"}
    with RunRecorder(path, 1_000_000_000, meta, "x: 1\n") as rec:
        rec.write("/phase", 0.0, {"name": "runup", "event": "start"})
        for k in range(int(end_s * TICK_HZ)):
            tick_s = k / TICK_HZ
            if abs(tick_s - excite[0]) < 1e-9:
                rec.write("/phase", tick_s, {"name": "runup", "event": "end"})
                rec.write("/phase", tick_s, {"name": "excite", "event": "start"})
            if abs(tick_s - excite[1]) < 1e-9:
                rec.write("/phase", tick_s, {"name": "excite", "event": "end"})
            s = slice(k * PER_TICK, (k + 1) * PER_TICK)
            rec.write("/daq/accel", tick_s, {"first_sample_index": k * PER_TICK, "sample_rate_hz": DAQ_HZ,
                                             "overrun": False, "body_accel_g": body[s].tolist(),
                                             "wheel_accel_g": wheel[s].tolist(), "road_accel_g": road[s].tolist()})
            angle = 2 * np.pi * crank_hz * tick_s
            rec.write("/motor/status", tick_s, {"crank_angle_rad": float(np.mod(angle + np.pi, 2 * np.pi) - np.pi),
                                                "crank_speed_rad_s": 2 * np.pi * crank_hz, "current_a": 1.0,
                                                "state": "run", "fault_code": 0, "counter": k % 256, "age_s": 0.0})
            rec.write("/motor/command", tick_s, {"mode": "torque", "torque_nm": 0.2})
            rec.write("/strut/status", tick_s, {"position_m": 0.34, "velocity_mps": 0.0, "force_n": 1.0,
                                                "state": "locked", "fault_code": 0, "counter": k % 256, "age_s": 0.0})
        for event in events:
            rec.write("/safety/event", event["time_s"], event)
        rec.write("/run/summary", end_s, {})
    return path


@pytest.fixture(scope="module")
def synthetic_sine(tmp_path_factory):
    return write_synthetic_sine_log(tmp_path_factory.mktemp("spectra") / "sine.mcap")


# -- on arrays -------------------------------------------------------------------------------


def test_h1_matches_a_known_filter_where_coherent():
    rng = np.random.default_rng(1)
    road = rng.standard_normal(200_000)  # 390 segments: the estimate's random error about 0.4 % at coherence 0.99
    body = sps.sosfilt(BODY_SOS, road) + 0.01 * rng.standard_normal(road.size)
    columns = compute_spectra(body, 0.5 * road, road, DAQ_HZ, nperseg=1024)
    f = columns["frequency_hz"]
    _, h = sps.sosfreqz(BODY_SOS, worN=f, fs=DAQ_HZ)
    coherent = (columns["coherence_body"] > 0.99) & (f > 0)  # the mean is removed: no DC bin
    assert coherent.sum() > 50
    assert np.allclose(columns["transmissibility_body"][coherent], np.abs(h[coherent]), rtol=0.02)
    phase_error = np.angle(np.exp(1j * np.radians(columns["phase_body_deg"][coherent])) / np.exp(1j * np.angle(h[coherent])))
    assert np.max(np.abs(np.degrees(phase_error))) < 2.0
    assert np.allclose(columns["transmissibility_wheel"][1:], 0.5, rtol=1e-6)
    assert np.allclose(columns["psd_tda_g2_per_hz"][1:], 0.25 * columns["psd_road_g2_per_hz"][1:], rtol=1e-6)
    # Parseval: the PSD integrates to the variance
    df = f[1] - f[0]
    assert columns["psd_road_g2_per_hz"].sum() * df == pytest.approx(np.var(road), rel=0.02)


def test_a_delayed_response_lags():
    rng = np.random.default_rng(2)
    road = rng.standard_normal(40_000)
    body = np.concatenate([np.zeros(4), road[:-4]])  # 4 samples = 2 ms late
    columns = compute_spectra(body, road, road, DAQ_HZ, nperseg=512)
    f = columns["frequency_hz"]
    at = np.argmin(np.abs(f - 50.0))
    assert columns["phase_body_deg"][at] == pytest.approx(-360.0 * f[at] * 4 / DAQ_HZ, abs=1.0)


def test_bad_arrays_are_refused():
    with pytest.raises(ValueError, match="equal"):
        compute_spectra(np.ones(100), np.ones(100), np.ones(99), DAQ_HZ)
    with pytest.raises(ValueError, match="non-finite"):
        compute_spectra(np.r_[np.nan, np.ones(99)], np.ones(100), np.ones(100), DAQ_HZ)
    with pytest.raises(ValueError, match="flat"):
        compute_spectra(np.arange(100.0), np.arange(100.0), np.full(100, 2.0), DAQ_HZ)
    with pytest.raises(ValueError, match="nperseg"):
        compute_spectra(np.arange(100.0), np.arange(100.0), np.sin(np.arange(100.0)), DAQ_HZ, nperseg=200)


def test_default_segment_leaves_enough_segments():
    assert default_nperseg(100_000) == 16384
    assert default_nperseg(10**8) == 1 << 15
    assert default_nperseg(10) == 16
    n = 59_244
    nper = default_nperseg(n)
    assert 1 + (n - nper) // (nper // 2) >= 7 and 1 + (n - 2 * nper) // nper < 7


# -- on logs ---------------------------------------------------------------------------------


def test_road_peak_of_a_synthetic_sine_run_is_at_its_crank_frequency(synthetic_sine):
    spectra = run_spectra(synthetic_sine)
    crank_hz = analyze_run(synthetic_sine).crank_frequency_hz
    assert spectra.window_s == pytest.approx(analyze_run(synthetic_sine).window_s)
    assert abs(spectra.peak_frequency_hz("psd_road_g2_per_hz") - crank_hz) <= spectra.resolution_hz


def test_rig_spectra_csv_and_json(synthetic_sine, tmp_path, capsys):
    assert main(["spectra", str(synthetic_sine), "--nperseg", "2048"]) == 0
    rows = list(csv.reader(io.StringIO(capsys.readouterr().out)))
    assert tuple(rows[0]) == SPECTRA_COLUMNS
    assert len(rows) == 1 + 1025
    assert float(rows[2][0]) == pytest.approx(DAQ_HZ / 2048)
    out = tmp_path / "s.json"
    assert main(["spectra", str(synthetic_sine), "--format", "json", "--out", str(out)]) == 0
    document = json.loads(out.read_text())
    assert document["nperseg"] == 2048 and document["resolution_hz"] == pytest.approx(DAQ_HZ / 2048)
    assert set(document["columns"]) == set(SPECTRA_COLUMNS)
    assert len(document["columns"]["coherence_body"]) == 1025
    capsys.readouterr()
    assert main(["spectra", str(synthetic_sine), "--out", str(out)]) == 2  # exists, no --force
    assert "--force" in capsys.readouterr().err
    assert main(["spectra", str(synthetic_sine), "--out", str(out), "--force"]) == 0
    assert out.read_text().startswith("frequency_hz,")


@pytest.mark.parametrize("argv, message", [
    (["--nperseg", "8"], "--nperseg must be at least 16"),
    (["--nperseg", "100000000"], "--nperseg must be between 16 and the window's"),
])
def test_bad_spectra_input_is_one_line(synthetic_sine, argv, message, capsys):
    assert main(["spectra", str(synthetic_sine), *argv]) == 2
    err = capsys.readouterr().err
    assert err.startswith("rig: error: ") and message in err and err.count("\n") == 1


def test_a_missing_log_is_one_line(tmp_path, capsys):
    assert main(["spectra", str(tmp_path / "none.mcap")]) == 2
    assert capsys.readouterr().err.startswith("rig: error: ")


def test_a_log_without_the_phase_is_refused(tmp_path):
    path = tmp_path / "bare.mcap"
    with RunRecorder(path, 1_000_000_000, {"test": "sine", "case": "fixed"}, "x: 1\n") as rec:
        rec.write("/run/summary", 0.0, {})
    with pytest.raises(RunLogError, match="bare.mcap"):
        run_spectra(path)


# -- on the simulated rig and the two-DOF model ----------------------------------------------

SHORT_SINE = {"tests": {"sine": {"settle_s": 0.5, "lock_s": 0.1, "runup_s": 1.0, "duration_s": 5.0}}}


@pytest.mark.slow
def test_road_peak_of_a_simulated_sine_run_is_at_the_crank_frequency(tmp_path):
    path = tmp_path / "sine.mcap"
    run_experiment(load_config(overrides=SHORT_SINE), "sine", "passive", path)
    crank_hz = analyze_run(path).crank_frequency_hz
    spectra = run_spectra(path)
    # the crank's fundamental: the road platform and the gear mesh ring near 80 Hz, above it
    assert abs(spectra.peak_frequency_hz("psd_road_g2_per_hz", below_hz=10.0) - crank_hz) <= spectra.resolution_hz


@pytest.mark.slow
@pytest.mark.parametrize("frequency_hz, cycles", [(3.0, 8), (8.0, 16)])
def test_two_dof_body_transmissibility_matches_the_closed_form(tmp_path, frequency_hz, cycles):
    overrides = {"sim": {"model": "two_dof"}, "tests": {"road_sine": {
        "frequency_hz": frequency_hz, "cycles": cycles, "settle_cycles": 6, "settle_s": 0.1}}}
    path = tmp_path / "road_sine.mcap"
    run_experiment(load_config(overrides=overrides), "road_sine", "passive", path)
    spectra = run_spectra(path, nperseg=5000)  # 1 Hz bins at 5 kHz: the road's frequency on a bin
    c = spectra.columns
    at = int(np.argmax(c["psd_road_g2_per_hz"]))
    assert c["frequency_hz"][at] == pytest.approx(frequency_hz)
    assert c["coherence_body"][at] > 0.95 and c["coherence_wheel"][at] > 0.95
    exact = two_dof_frequency_response(frequency_hz)
    assert c["transmissibility_body"][at] == pytest.approx(abs(exact["body_displacement"][0]), rel=0.02)
    assert c["transmissibility_wheel"][at] == pytest.approx(abs(exact["tire_deflection"][0] + 1.0), rel=0.02)
    assert c["phase_body_deg"][at] == pytest.approx(np.degrees(np.angle(exact["body_displacement"][0])), abs=2.0)
