"""The simulated rig end to end: CLI -> engine -> drivers -> CAN/DAQ -> plant -> MCAP -> analysis."""

import json
import math

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader

from rig.analysis.rig_tests import analyze_run
from rig.cli.main import main
from rig.config import load_config
from rig.log.reader import RunLog
from rig.run.runner import run_experiment

SHORT_SINE = {"tests": {"sine": {"settle_s": 1.0, "lock_s": 0.3, "runup_s": 2.0, "duration_s": 3.0,
                                 "rampdown_s": 0.3}}}
SHORT_DROP = {"tests": {"drop": {"settle_s": 1.0, "lock_s": 0.3, "lift_s": 1.5, "record_s": 1.5}}}


@pytest.fixture(scope="module")
def sine_runs(tmp_path_factory):
    out = tmp_path_factory.mktemp("sine")
    config = load_config(overrides=SHORT_SINE)
    return {case: run_experiment(config, "sine", case, out / f"sine-{case}.mcap") for case in ("fixed", "passive")}


@pytest.fixture(scope="module")
def drop_runs(tmp_path_factory):
    out = tmp_path_factory.mktemp("drop")
    config = load_config(overrides=SHORT_DROP)
    return {case: run_experiment(config, "drop", case, out / f"drop-{case}.mcap") for case in ("fixed", "passive")}


@pytest.mark.slow
def test_sine_log_is_self_describing_and_complete(sine_runs):
    report = sine_runs["passive"]
    with open(report.path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        topics = {ch.topic for ch in summary.channels.values()}
        schemas = {s.encoding for s in summary.schemas.values()}
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
        attachments = [a.name for a in reader.iter_attachments()]
    assert {"/daq/accel", "/motor/command", "/strut/command", "/motor/status", "/strut/status",
            "/can/frames", "/loop/timing", "/phase", "/run/summary"} <= topics
    assert schemas == {"jsonschema", "protobuf"}  # format 2: /daq/accel is protobuf, the rest JSON
    daq = next(ch for ch in summary.channels.values() if ch.topic == "/daq/accel")
    assert summary.schemas[daq.schema_id].encoding == "protobuf" and daq.message_encoding == "protobuf"
    assert metadata["run"]["test"] == "sine" and metadata["run"]["case"] == "passive"
    assert metadata["run"]["clock"] == "virtual"
    assert yaml.safe_load(metadata["config"]["yaml"] if "yaml" in metadata["config"]
                          else next(iter(metadata["config"].values())))["backend"] == "sim"
    assert "config.yaml" in attachments


@pytest.mark.slow
def test_full_rate_samples_and_log_times_on_the_virtual_clock(sine_runs):
    report = sine_runs["fixed"]
    config = load_config(overrides=SHORT_SINE)
    with RunLog.open(report.path) as log:
        accel = log.accel()
        start_ns = log.start_time_ns
    rate = config.daq.sample_rate_hz
    expected = int(round(report.outcome.simulated_s * rate))
    # and the samples of the final stop's ticks, logged after the run (at most safety.stop_confirm_s)
    assert expected - 2 <= len(accel.time_s) <= expected + config.safety.stop_confirm_s * rate + 2
    assert np.allclose(np.diff(accel.time_s), 1.0 / rate)
    with open(report.path, "rb") as f:
        times = [m.log_time for _, _, m in make_reader(f).iter_messages(topics=["/loop/timing"])]
    assert times[0] == start_ns
    assert times[-1] - times[0] == pytest.approx(report.outcome.simulated_s * 1e9, abs=1e3)


@pytest.mark.slow
def test_fixed_case_locks_at_the_passive_equilibrium_it_measured(sine_runs):
    from sim_backend.params import load_rig_params
    from sim_backend.plant import RigPlant

    lock = sine_runs["fixed"].outcome.lock_position_m
    equilibrium = RigPlant(load_rig_params()).passive_equilibrium()["strut_position_m"]
    assert lock == pytest.approx(equilibrium, abs=2e-4)
    with RunLog.open(sine_runs["fixed"].path) as log:
        status = log.topic_table("/strut/status", ["time_s", "position_m", "state"])
    late = status["time_s"] > 3.0
    assert np.all(np.abs(status["position_m"][late] - lock) < 1e-3)


@pytest.mark.slow
def test_sine_analysis_gives_gains_over_whole_cycles(sine_runs):
    for case, report in sine_runs.items():
        result = analyze_run(report.path)
        assert result.test == "sine" and result.case == case
        assert result.n_cycles >= 1
        assert 0 < result.cba_gain < 5 and 0 < result.tda_gain < 5
        start, end = result.window_s
        assert 3.3 <= start < end <= 6.3 + 1e-9


@pytest.mark.slow
def test_drop_analysis_window_starts_at_release(drop_runs):
    for report in drop_runs.values():
        result = analyze_run(report.path)
        assert result.test == "drop"
        assert result.window_s[0] == pytest.approx(2.8, abs=2e-3)
        assert result.road_rms_g > 0
        assert math.isfinite(result.cba_gain) and math.isfinite(result.tda_gain)


@pytest.mark.slow
def test_same_seed_same_data_other_seed_other_noise(tmp_path):
    config = load_config(overrides={"tests": {"drop": {"settle_s": 0.2, "lock_s": 0.0, "lift_s": 0.2,
                                                       "record_s": 0.3}}})
    a = run_experiment(config, "drop", "passive", tmp_path / "a.mcap")
    b = run_experiment(config, "drop", "passive", tmp_path / "b.mcap")
    other = load_config(overrides={"sim": {"seed": 5}, "tests": config.tests.model_dump()})
    c = run_experiment(other, "drop", "passive", tmp_path / "c.mcap")
    with RunLog.open(a.path) as la, RunLog.open(b.path) as lb, RunLog.open(c.path) as lc:
        xa, xb, xc = la.accel(), lb.accel(), lc.accel()
    assert np.array_equal(xa.body_accel_g, xb.body_accel_g)
    assert np.array_equal(xa.road_accel_g, xb.road_accel_g)
    assert not np.array_equal(xa.body_accel_g, xc.body_accel_g)


@pytest.mark.slow
def test_cli_run_analyze_export(tmp_path, capsys):
    out = tmp_path / "run.mcap"
    config = tmp_path / "short.yaml"
    config.write_text(yaml.safe_dump(SHORT_DROP))
    assert main(["run", "drop", "--case", "passive", "--config", str(config), "--out", str(out),
                 "--height", "0.015"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[0] == str(out) and lines[1].startswith("drop passive: ")
    assert main(["analyze", str(out), "--format", "json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    run = doc["runs"][0]
    for key in ("file", "test", "case", "road_rms_g", "cba_rms_g", "tda_rms_g", "cba_gain", "tda_gain", "window_s"):
        assert key in run
    assert run["test"] == "drop" and run["case"] == "passive"
    with RunLog.open(out) as log:
        assert yaml.safe_load(log.config_yaml)["tests"]["drop"]["height_m"] == 0.015
    csv_path = tmp_path / "run.csv"
    assert main(["export", str(out), "--format", "csv", "--out", str(csv_path)]) == 0
    header = csv_path.read_text().splitlines()[0].split(",")
    assert header[:4] == ["time_s", "body_accel_g", "wheel_accel_g", "road_accel_g"]


@pytest.mark.parametrize("argv, message", [
    (["run", "sine", "--case", "wobbly"], "unknown case 'wobbly'"),
    (["run", "sine", "--case", "fixed", "--torque", "-1"], "tests.sine.torque_nm"),
    (["run", "sine", "--case", "fixed", "--config", "/no/such.yaml"], "config file not found"),
    (["analyze", "/no/such.mcap"], "no such run log"),
    (["run", "wobble", "--case", "fixed"], "invalid choice"),
    (["run", "bump", "--case", "fixed"], "the bump test plays a road profile: it needs a vehicle model"),
    (["run", "sine", "--case", "fixed", "--model", "two_dof"], "the sine test needs the 1:10 rig"),
    (["run", "sine", "--case", "fixed", "--model", "full_scale", "--dry-run"], "the sine test needs the 1:10 rig"),
    (["run", "bump", "--case", "fixed", "--model", "full_scale", "--param", "x"], "--param 'x': expected NAME=NUMBER"),
    (["run", "bump", "--case", "passive", "--model", "full_scale", "--param", "gain=1"],
     "case 'passive' has no parameter(s) ['gain']"),
    (["run", "road_sine", "--case", "passive", "--model", "two_dof", "--duration", "3"], "--duration does not apply to road_sine"),
    (["run", "drop", "--case", "fixed", "--torque", "1"], "--torque applies to the sine test, not to drop"),
    (["run", "sine", "--case", "fixed", "--duration", "nan"], "--duration: Input should be a finite number (tests.sine.duration_s)"),
    (["run", "drop", "--case", "fixed", "--height", "5"], "--height: Input should be less than or equal to 0.2 (tests.drop.height_m)"),
    (["run", "sine", "--case", "fixed", "--seed", "99999999999"], "--seed: Input should be less than or equal to 4294967295"),
    (["daq-check", "--duration", "0"], "--duration must be in (0, 3600] s"),
])
def test_bad_input_is_one_line_and_nonzero(argv, message, capsys):
    if argv[1] == "wobble":
        with pytest.raises(SystemExit) as info:
            main(argv)
        code = info.value.code
    else:
        code = main(argv)
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert message in err
    assert len(err.splitlines()) == 1
    assert "Traceback" not in err


def test_dry_run_lists_phases_and_runs_nothing(tmp_path, capsys):
    assert main(["run", "sine", "--case", "fixed", "--dry-run", "--out", str(tmp_path / "x.mcap")]) == 0
    out = capsys.readouterr().out
    assert "excite" in out and not (tmp_path / "x.mcap").exists()


def test_unusable_out_paths_are_one_line_errors(tmp_path, capsys):
    blocker = tmp_path / "afile"
    blocker.write_text("not a folder")
    for out, message in ((blocker / "x.mcap", "cannot create its folder"), (tmp_path, "is a folder")):
        assert main(["run", "sine", "--case", "passive", "--duration", "1", "--out", str(out)]) == 2
        err = capsys.readouterr().err.strip()
        assert message in err and len(err.splitlines()) == 1


@pytest.mark.slow
def test_sigterm_stops_a_run_safely_and_finishes_its_log(tmp_path):
    """A real `rig run` process stopped with SIGTERM exits 130 with a complete, readable log."""
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "term.mcap"
    proc = subprocess.Popen([sys.executable, "-m", "rig.cli.main", "run", "sine", "--case", "passive",
                             "--duration", "60", "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while not (out.exists() and out.stat().st_size > 200_000) and time.monotonic() < deadline:
        time.sleep(0.1)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert err.strip().startswith("rig: interrupted") and len(err.strip().splitlines()) == 1
    with RunLog.open(out) as log:
        accel = log.accel()
        commands = log.topic_table("/motor/command", ["time_s", "torque_nm"])
    assert len(accel.time_s) > 1000
    assert commands["torque_nm"][-1] == 0.0


@pytest.mark.slow
def test_a_safety_trip_latches_until_reset(tmp_path, capsys):
    """A supervisor stop exits 1, latches; the next run in that folder is refused until reset."""
    config = tmp_path / "faulty.yaml"
    config.write_text(yaml.safe_dump({
        "tests": {"sine": {"settle_s": 0.5, "lock_s": 0.1, "runup_s": 0.5, "duration_s": 1.0,
                           "rampdown_s": 0.1}},
        "sim": {"faults": [{"kind": "accel_nan", "channel": "road", "start_s": 0.8}]},
    }))
    out = tmp_path / "logs" / "trip.mcap"
    assert main(["run", "sine", "--case", "passive", "--config", str(config), "--out", str(out)]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("rig: error: run stopped safely") and len(err.splitlines()) == 1
    with RunLog.open(out) as log:
        events = log.records("/safety/event")
    assert events and events[0]["signal"].startswith("road_accel_g")
    again = tmp_path / "logs" / "again.mcap"
    assert main(["run", "sine", "--case", "passive", "--duration", "0.5", "--out", str(again)]) == 2
    err = capsys.readouterr().err.strip()
    assert "latched" in err and len(err.splitlines()) == 1 and not again.exists()
    # a run that would be refused anyway neither clears the latch nor hides it behind the latch
    assert main(["run", "sine", "--case", "pasive", "--duration", "0.5", "--out", str(again),
                 "--reset-faults"]) == 2
    err = capsys.readouterr().err.strip()
    assert "unknown case 'pasive'" in err and "latched" not in err and not again.exists()
    assert main(["run", "sine", "--case", "passive", "--duration", "0.5", "--out", str(again)]) == 2
    assert "latched" in capsys.readouterr().err
    assert main(["run", "sine", "--case", "passive", "--duration", "0.5", "--out", str(again),
                 "--reset-faults"]) == 0
    assert again.exists()


def test_a_realtime_run_starts_its_clock_at_tick_0(tmp_path, capsys):
    """Wall-clock runs: the set-up (opening, recorder, interpreter tuning) is not lateness, and
    the DAQ's samples are timed from tick 0 like every record."""
    config = tmp_path / "rt.yaml"
    config.write_text(yaml.safe_dump({
        "tests": {"drop": {"settle_s": 0.2, "lock_s": 0.0, "lift_s": 0.3, "record_s": 0.2}},
        # the loop's clock is what this test checks: the simulated rig stays in the loop's
        # process, whose statuses a loaded machine cannot delay (the split's own test:
        # tests/run/test_sim_process.py)
        "sim": {"process": "inline"},
        # the set-up took about 80 ms before the clock started at tick 0: the first tick's own
        # lateness (below) catches that; a loaded 2-core machine can be late by tens of ms
        # later in the run, which is not what this test checks, so the limit only indicates
        "safety": {"limits": {"loop_lateness_s": {"soft": 0.02, "hard": 5.0, "debounce_samples": 1}},
                   # a loaded 2-core machine overruns ticks now and then: what this test checks is
                   # the start of the clock, so overruns are only logged here
                   "loop": {"max_consecutive_overruns": 60, "overrun_action": "indicate"}},
    }))
    out = tmp_path / "rt.mcap"
    assert main(["run", "drop", "--case", "passive", "--realtime", "--config", str(config),
                 "--out", str(out)]) == 0, capsys.readouterr().err
    with RunLog.open(out) as log:
        assert log.metadata["clock"] == "wall"
        accel = log.accel()
        ticks = log.topic_table("/loop/timing", ["time_s", "lateness_s"])
        hard = [e for e in log.records("/safety/event")
                if e.get("level") == "hard" and e.get("signal") != "loop.overruns"]
    assert not hard
    assert ticks["lateness_s"][0] < 0.02
    assert -0.002 < accel.time_s[0] < 0.002 and accel.gaps == 0
    # the last samples: those of the final stop's ticks, logged after the last loop tick (at
    # most safety.stop_confirm_s, 0.2 s by default, of ticks on the same clock)
    assert ticks["time_s"][-1] - 0.01 <= accel.time_s[-1] <= ticks["time_s"][-1] + 0.2 + 0.01


def test_a_run_never_overwrites_a_file_and_dry_run_checks_the_law(tmp_path, capsys):
    """--out onto an existing file (an earlier log, the config itself) is refused before the run
    starts, the file untouched; --dry-run refuses what the run would refuse."""
    victim = tmp_path / "victim.yaml"
    victim.write_text("sim: {seed: 3}\n")
    assert main(["run", "sine", "--case", "fixed", "--config", str(victim), "--out", str(victim),
                 "--duration", "0.5"]) == 2
    err = capsys.readouterr().err.strip()
    assert "exists; a run never overwrites a file" in err and len(err.splitlines()) == 1
    assert victim.read_text() == "sim: {seed: 3}\n"
    assert main(["run", "sine", "--case", "fixed", "--param", "foo=1", "--dry-run"]) == 2
    assert "case 'fixed' has no parameter(s) ['foo']" in capsys.readouterr().err


@pytest.mark.parametrize("text, message", [
    ("backend: nope\n", "backend: unknown backend 'nope'; available: hardware, replay, sim"),
    ("controllers:\n  skyhok: {skyhook_damping_n_s_per_m: 2500}\n", "controllers: unknown case(s) ['skyhok']"),
    ("sim:\n  model: three_dof\n", "sim.model: Input should be 'rig', 'full_scale' or 'two_dof'"),
])
@pytest.mark.parametrize("command", [["config"], ["run", "sine", "--case", "fixed", "--dry-run"]])
def test_an_unknown_name_in_a_config_file_is_one_line(tmp_path, capsys, text, message, command):
    """A name no registry knows (checked where the names are known, not by rig.config) fails
    `rig config` and `rig run` alike: one line naming the file and the key, exit 2."""
    config = tmp_path / "names.yaml"
    config.write_text(text)
    assert main([*command, "--config", str(config)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"rig: error: {config}: {err.split(f'{config}: ', 1)[1]}" and message in err
    assert len(err.splitlines()) == 1
