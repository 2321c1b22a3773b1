"""The loop benchmark's replay (rig.studies.replay) is faithful, and the new benchmark figures are
well formed (never a timed assertion)."""

import math

import numpy as np
import pytest

from rig.config import load_config
from rig.log.reader import RunLog
from rig.log.topics import CAN_FRAMES, DAQ_ACCEL
from rig.run.runner import run_experiment
from rig.studies.bench import _CpuMeter, bare_pacer_lateness
from rig.studies.replay import replay_run


def _frames(path, direction):
    with RunLog.open(path) as log:
        return [(f["time_s"], f["id"], f["data"]) for r in log.records(CAN_FRAMES) for f in r["frames"]
                if f["dir"] == direction]


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("replay")
    config = load_config(overrides={"tests": {"sine": {"settle_s": 0.2, "lock_s": 0.1, "runup_s": 0.3,
                                                       "duration_s": 0.5, "rampdown_s": 0.1}}})
    meter = _CpuMeter()
    report = run_experiment(config, "sine", "passive", tmp / "sim.mcap", subscribers=[meter])
    return config, report, meter.finish(report.outcome.simulated_s), tmp


def test_replaying_a_runs_inputs_reproduces_its_commands_and_samples(recorded):
    """The engine fed with the frames and DAQ blocks the drivers received (no plant, no ECUs)
    sends what it sent in the simulated run, frame for frame, and logs the same samples."""
    config, report, _, tmp = recorded
    outcome, backend = replay_run(config, "sine", "passive", report.path, tmp / "replay.mcap")
    assert outcome.stopped_by is None
    assert outcome.stats["ticks"] == report.outcome.stats["ticks"]
    assert _frames(tmp / "replay.mcap", "tx") == _frames(report.path, "tx")
    assert _frames(tmp / "replay.mcap", "rx") == _frames(report.path, "rx")
    with RunLog.open(report.path) as a, RunLog.open(tmp / "replay.mcap") as b:
        # assembled by run_experiment as rig replay's runs: the replay backend's run metadata
        assert b.metadata["backend"] == "replay" and b.metadata["replay_of"] == str(report.path)
        assert b.metadata["rig_log_version"] == a.metadata["rig_log_version"]
        sim, rep = a.records(DAQ_ACCEL), b.records(DAQ_ACCEL)
        assert len(sim) == len(rep)
        for x, y in zip(sim, rep):
            assert x["first_sample_index"] == y["first_sample_index"]
            np.testing.assert_allclose(y["body_accel_g"], x["body_accel_g"], rtol=0, atol=1e-12)
    # one CPU and one wall figure per tick after the first (and per tick of the final stop)
    assert len(backend.loop_cpu_s) == len(backend.loop_wall_s) >= outcome.stats["ticks"] - 1
    assert all(c >= 0 for c in backend.loop_cpu_s)


def test_the_cpu_meter_counts_from_the_first_simulated_second(recorded):
    _, report, measured, _ = recorded
    cpu_s, sim_s = measured
    assert sim_s == pytest.approx(report.outcome.simulated_s - 1.0)
    assert cpu_s > 0


def test_bare_pacer_figures_are_well_formed():
    bare = bare_pacer_lateness(0.05)
    assert bare["ticks"] == 51
    assert 0 <= bare["p50_us"] <= bare["p99_us"] <= bare["p999_us"] <= bare["max_us"]
    assert 0 <= bare["overruns"] <= bare["ticks"]
    assert all(math.isfinite(v) for v in bare.values())
