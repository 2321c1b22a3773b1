"""``rig run random_road``: an ISO 8608 random road on a vehicle model, end to end (run, log,
``rig analyze``), and its bad input refused in one line."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rig.cli.main import main
from rig.log.reader import RunLog
from rig.log.topics import SIM_TRUTH
from sim_backend.roads import RoadProfile

RUN = ["run", "random_road", "--case", "passive", "--model", "two_dof", "--class", "D", "--speed", "15",
       "--length", "20"]


def _road_heights(path):
    with RunLog.open(path) as log:
        truth = log.topic_table(SIM_TRUTH, ("road_height_m",))
    return truth["time_s"], truth["road_height_m"]


def test_random_road_runs_and_is_analysed(tmp_path, capsys):
    out = tmp_path / "road.mcap"
    assert main([*RUN, "--seed", "5", "--out", str(out)]) == 0
    capsys.readouterr()
    with RunLog.open(out) as log:
        experiment = json.loads(log.metadata["experiment"])
    assert experiment["road_class"] == "D" and experiment["speed_mps"] == 15 and experiment["seed"] == 5
    # the plant played the seeded road: after the fade-in its height is the profile's
    time_s, height_m = _road_heights(out)
    road = RoadProfile(kind="random", road_class="D", seed=5, speed_mps=15.0, length_m=20.0, fade_s=2.0,
                       min_frequency_cycles_per_m=0.011, max_frequency_cycles_per_m=2.83)
    start_s = 1.5  # settle 1.0 s + lock 0.5 s: the road starts with the runup
    late = time_s > start_s + 2.5
    np.testing.assert_allclose(height_m[late], road.height_at_m(15.0 * (time_s[late] - start_s)),
                               rtol=1e-6, atol=1e-7)
    assert np.all(height_m[time_s < start_s - 1e-3] == 0.0)
    assert main(["analyze", str(out), "--format", "json"]) == 0
    run = json.loads(capsys.readouterr().out)["runs"][0]
    assert run["test"] == "random_road" and run["complete"]
    assert run["window_s"] == pytest.approx([3.5, 3.5 + 20.0 / 15.0], abs=2e-3)
    assert run["rms"]["body_accel"] > 0.1 and run["iso2631_wk_rms_m_s2"] > 0.0
    assert run["vdv_m_s1_75"] > 0.0 and run["crest_factor"] > 1.0


@pytest.mark.slow
def test_same_seed_same_road_another_seed_another(tmp_path, capsys):
    paths = [tmp_path / f"{name}.mcap" for name in ("a", "b", "c")]
    for path, seed in zip(paths, (1, 1, 2)):
        assert main([*RUN, "--seed", str(seed), "--out", str(path)]) == 0
    a, b, c = (_road_heights(p)[1] for p in paths)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)


@pytest.mark.parametrize("extra, message", [
    (["--class", "Z"], "argument --class: invalid choice: 'Z'"),
    (["--speed", "0"], "--speed: Input should be greater than 0 (tests.random_road.speed_mps)"),
    (["--speed", "-3"], "--speed: Input should be greater than 0 (tests.random_road.speed_mps)"),
    (["--length", "0"], "--length: Input should be greater than 0 (tests.random_road.length_m)"),
    (["--length", "nan"], "--length: Input should be a finite number (tests.random_road.length_m)"),
    (["--model", "rig"], "the random_road test plays a road profile: it needs a vehicle model"),
    (["--speed", "60", "--class", "A", "--height", "0.1"], "--height applies to"),
])
def test_bad_random_road_input_is_one_line_exit_2(extra, message, capsys, tmp_path):
    argv = ["run", "random_road", "--case", "passive", "--model", "two_dof", "--dry-run", *extra]
    try:
        code = main(argv)
    except SystemExit as info:  # argparse's own refusals (choices)
        code = info.code
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1 and "Traceback" not in err


def test_band_above_the_control_rate_is_refused(tmp_path, capsys):
    config = tmp_path / "fast.yaml"
    config.write_text("tests:\n  random_road:\n    max_frequency_cycles_per_m: 20.0\n")
    assert main([*RUN, "--dry-run", "--config", str(config)]) == 2
    err = capsys.readouterr().err.strip()
    assert "reaches 300 Hz at 15 m/s" in err and len(err.splitlines()) == 1
