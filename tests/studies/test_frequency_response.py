"""`rig sweep` end to end: each point a road_sine run of the full stack, on a local Dask
cluster the command starts (loopback only), validated against the analytic frequency response of
the linear two-DOF car; resumption; bad input."""

import csv
import json

import numpy as np
import pytest

from rig.cli.main import main
from sim_backend.two_dof_response import two_dof_frequency_response
from sim_backend.vehicle_params import load_vehicle_params


@pytest.fixture(scope="module")
def passive_sweep(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep")
    argv = ["sweep", "--case", "passive", "--model", "two_dof", "--freq-hz", "1:9:3", "--cycles", "10",
            "--workers", "2", "--out-dir", str(out), "--quiet"]
    assert main(argv) == 0
    return out, argv


@pytest.mark.slow
def test_sweep_matches_the_analytic_transfer_function_within_1_percent(passive_sweep):
    out, _ = passive_sweep
    doc = json.loads((out / "sweep-passive.json").read_text())
    points = doc["points"]
    assert [p["frequency_hz"] for p in points] == [1.0, 5.0, 9.0]
    exact = two_dof_frequency_response(np.array([1.0, 5.0, 9.0]), load_vehicle_params())
    for i, point in enumerate(points):
        assert point["status"] == "ok"
        for name in ("body_accel", "suspension_deflection", "tire_deflection"):
            assert point["values"][name] == pytest.approx(abs(exact[name][i]), rel=0.01), (name, point)
    with open(out / "sweep-passive.csv", newline="") as f:
        rows = list(csv.reader(f))
    assert rows[0][:8] == ["case", "frequency_hz", "amplitude_m", "cycles", "seed", "body_accel",
                           "suspension_deflection", "tire_deflection"]
    assert len(rows) == 4
    assert (out / "sweep-passive.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.slow
def test_a_rerun_skips_every_computed_point(passive_sweep, capsys):
    out, argv = passive_sweep
    (cache,) = out.glob("sweep-cache-*.jsonl")   # one set-up, one cache
    lines_before = cache.read_text().splitlines()
    assert main([a for a in argv if a != "--quiet"]) == 0
    err = capsys.readouterr().err
    assert "3 skipped" in err and "0 computed" in err
    assert cache.read_text().splitlines() == lines_before


@pytest.mark.parametrize("argv, message", [
    (["sweep", "--case", "passive", "--model", "two_dof", "--freq-hz", "5:1:3"], "--freq-hz"),
    (["sweep", "--case", "wobble", "--model", "two_dof", "--freq-hz", "1:5:3"], "unknown case(s) ['wobble']"),
    (["sweep", "--case", "passive", "--freq-hz", "1:5:3"], "needs a vehicle model"),
    (["sweep", "--case", "passive", "--model", "two_dof", "--freq-hz", "1:5:3", "--workers", "0"],
     "--workers must be >= 1"),
    # refused before the first point runs (nothing computed, nothing written)
    (["sweep", "--case", "passive", "--model", "two_dof", "--freq-hz", "1:5:2", "--param", "foo=1"],
     "case 'passive' has no parameter(s) ['foo']"),
    (["sweep", "--case", "passive", "--model", "two_dof", "--freq-hz", "150:250:2"],
     "tests.road_sine.frequency_hz: Input should be less than or equal to 200"),
    (["sweep", "--case", "skyhook", "--model", "two_dof", "--freq-hz", "1:5:2"], "cannot take"),
    (["sweep", "--case", "passive", "--model", "two_dof", "--freq-hz", "1:5:2", "--stem", "a/b"],
     "--stem must be a plain file name stem"),
    (["sweep", "--case", "passive", "--model", "two_dof", "--freq-hz", "1:5:2", "--scheduler", "foo"],
     "--scheduler must be a Dask scheduler address"),
    (["sweep", "--case", "passive", "--model", "two_dof", "--freq-hz", "1:2:100000000000"],
     "is more than 10000 points per case"),
])
def test_bad_sweep_input_is_one_line(argv, message, tmp_path, capsys):
    assert main(argv + ["--out-dir", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1
    assert not (tmp_path / "out").exists()


@pytest.mark.slow
def test_variable_stiffness_isolates_better_in_4_to_8_hz_on_the_full_scale_car(tmp_path):
    """Section 4.2.5.2: the passive variable-stiffness car (control mass released) has a lower
    body-acceleration variance gain than the constant-stiffness one (locked at its equilibrium)
    from 4 to 8 Hz."""
    assert main(["sweep", "--case", "fixed,passive", "--model", "full_scale", "--freq-hz", "4:8:3",
                 "--cycles", "8", "--workers", "2", "--out-dir", str(tmp_path), "--quiet"]) == 0
    doc = json.loads((tmp_path / "sweep-fixed-passive.json").read_text())
    gains = {(p["case"], p["frequency_hz"]): p["values"]["body_accel"] for p in doc["points"]}
    for f in (4.0, 6.0, 8.0):
        assert gains[("passive", f)] < gains[("fixed", f)], f


@pytest.mark.slow
def test_the_resumption_cache_belongs_to_one_set_up(tmp_path, capsys):
    """A rerun in the same folder with another model must not take the other's points."""
    base = ["sweep", "--case", "passive", "--freq-hz", "5:5:1", "--cycles", "2", "--workers", "1",
            "--out-dir", str(tmp_path)]
    assert main(base + ["--model", "two_dof"]) == 0
    assert main(base + ["--model", "full_scale"]) == 0
    err = capsys.readouterr().err
    assert "0 skipped" in err.splitlines()[-1] or "0 skipped" in err
    caches = sorted(p.name for p in tmp_path.glob("sweep-cache-*.jsonl"))
    assert len(caches) == 2
    gains = [json.loads(p.read_text().splitlines()[-1])["values"]["body_accel"]
             for p in sorted(tmp_path.glob("sweep-cache-*.jsonl"))]
    assert gains[0] != gains[1]


@pytest.mark.slow
def test_a_kept_point_log_is_replaced_when_its_point_is_recomputed(tmp_path):
    """--keep-logs: a point recomputed (a retried failure, another set-up) replaces its own old
    log instead of being refused by the runs' never-overwrite rule."""
    from rig.config import load_config
    from rig.studies.frequency_response import run_sweep_point
    from rig.studies.sweep import SweepPoint

    config_yaml = load_config(overrides={"sim": {"model": "two_dof"},
                                         "tests": {"road_sine": {"settle_cycles": 1}}}).to_yaml()
    point = SweepPoint.create("passive", 4.0, 0.01, 2, base_seed=0)
    keep = tmp_path / "runs"
    keep.mkdir()
    (keep / f"{point.key}.mcap").write_bytes(b"a stale log of this point")
    first = run_sweep_point(point, config_yaml=config_yaml, keep_logs_dir=str(keep))
    again = run_sweep_point(point, config_yaml=config_yaml, keep_logs_dir=str(keep))
    assert first == again and (keep / f"{point.key}.mcap").read_bytes()[:8] != b"a stale "
