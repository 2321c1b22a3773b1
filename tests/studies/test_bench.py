"""The benchmarks run and report well-formed figures (never a timed assertion: speed is not tested)."""

import json
import math

import pytest

from rig.studies import bench
from rig.studies.bench import (BENCHMARK_NAMES, BenchResult, add_bench_parser, can_frame_bits_worst_case,
                       can_load_from_log, machine_info, render_report, run_benchmarks, write_json)

QUICK = ("plant", "recorder", "can")


@pytest.fixture(scope="module")
def quick_results():
    return run_benchmarks(list(QUICK), quick=True)


@pytest.mark.slow
def test_quick_results_are_well_formed_and_positive(quick_results):
    assert [r.name for r in quick_results] == list(QUICK)
    for r in quick_results:
        assert isinstance(r, BenchResult)
        assert r.available
        assert isinstance(r.value, float) and math.isfinite(r.value) and r.value > 0
        assert r.unit and r.goal and r.note and r.title
        assert r.goal_op in (">=", "<=", "<")
        assert isinstance(r.met, bool)
        # met agrees with the figure and the goal
        expected = {">=": r.value >= r.goal_value, "<=": r.value <= r.goal_value,
                    "<": r.value < r.goal_value}[r.goal_op]
        assert r.met == expected
        assert r.command == f"python -m rig.bench --only {r.name} --quick"
        assert r.margin.startswith("MET" if r.met else "MISSED by")


@pytest.mark.slow
def test_can_figures_are_consistent(quick_results):
    can = next(r for r in quick_results if r.name == "can")
    d = can.details
    # frames per cycle: the statuses, the commands and the heartbeat; at least one frame per tick
    assert d["frames_per_cycle"] == pytest.approx(d["frames"] / d["ticks"])
    assert d["frames"] == d["rx_frames"] + d["tx_frames"]
    assert d["rx_frames"] > 0 and d["tx_frames"] > 0
    assert 1.0 <= d["frames_per_cycle"] <= 20.0
    # the figure: the control loop's busiest 0.1 s, the CANopen set-up's SDO exchange apart
    assert can.value == pytest.approx(d["control_peak_load_pct"])
    assert d["setup_frames"] > 2 * 20 and d["control_frames"] + d["setup_frames"] == d["frames"]
    assert d["control_load_pct"] < d["load_pct"] and d["control_peak_load_pct"] <= d["peak_load_pct"]
    assert 0 <= d["control_windows_over_budget"] <= d["control_windows"]
    # every frame is at most 135 bits: the mean load cannot exceed the all-8-byte figure
    assert d["load_pct"] <= d["load_pct_8byte"] + 1e-9
    assert d["load_pct_8byte"] == pytest.approx(100 * d["frames_per_s"] * 135 / d["bitrate_bps"])


@pytest.mark.slow
def test_recorder_details(quick_results):
    rec = next(r for r in quick_results if r.name == "recorder")
    assert rec.details["ticks"] == 1000
    assert 6 <= rec.details["records_per_tick"] <= 8
    assert rec.details["p50_us"] <= rec.details["max_us"]
    assert rec.value == pytest.approx(rec.details["mean_us"])


@pytest.mark.slow
def test_report_names_each_goal(quick_results):
    text = render_report(quick_results, machine_info())
    for r in quick_results:
        assert r.name in text
        assert f"goal {r.goal}" in text
        assert r.margin in text
        assert r.command in text
    assert "CPUs" in text


@pytest.mark.slow
def test_json_output(quick_results, tmp_path):
    out = tmp_path / "bench.json"
    machine = machine_info()
    write_json(quick_results, machine, out)
    data = json.loads(out.read_text())
    assert data["machine"]["nproc"] >= 1
    assert data["machine"]["python"].split()[-1].count(".") == 2
    assert [r["name"] for r in data["results"]] == list(QUICK)
    for r in data["results"]:
        assert {"name", "value", "unit", "goal", "met", "note", "command", "margin"} <= set(r)


@pytest.mark.slow
def test_sweep_benchmark_runs_the_same_points_serially_and_on_two_workers():
    (r,) = run_benchmarks(["sweep"], quick=True)
    assert r.available and r.value > 0 and r.unit == "x"
    assert r.details["results_match"] is True and r.details["failed"] == 0
    assert r.goal == ">= 1.8 x" and r.command == "python -m rig.bench --only sweep --quick"
    assert "2 workers vs 1" in render_report([r])


def test_unknown_benchmark_is_refused():
    with pytest.raises(ValueError, match="unknown benchmark"):
        run_benchmarks(["nope"])


def test_worst_case_frame_bits():
    assert can_frame_bits_worst_case(8) == 135
    assert can_frame_bits_worst_case(0) == 55
    with pytest.raises(ValueError):
        can_frame_bits_worst_case(9)


def test_margin_texts():
    kw = dict(name="x", title="t", unit="us", note="n", command="c")
    missed = BenchResult(value=30.0, goal="<= 15 us", goal_op="<=", goal_value=15.0, met=False, **kw)
    assert missed.margin == "MISSED by 2.00x"
    met = BenchResult(value=1000.0, goal=">= 500 x", goal_op=">=", goal_value=500.0, met=True, **kw)
    assert met.margin == "MET (2.00x margin)"


@pytest.mark.slow
def test_cli_helpers_parse_the_bench_subcommand(tmp_path, capsys):
    import argparse

    parser = argparse.ArgumentParser(prog="rig")
    sub = parser.add_subparsers(dest="command")
    add_bench_parser(sub)
    args = parser.parse_args(["bench", "--only", "can", "--quick", "--json", str(tmp_path / "b.json")])
    assert args.only == ["can"] and args.quick and args.func is bench.cmd_bench
    assert args.func(args) == 0   # rig bench reports missed goals, it does not fail on them
    assert "CAN" in capsys.readouterr().out
    assert json.loads((tmp_path / "b.json").read_text())["results"][0]["name"] == "can"
    with pytest.raises(SystemExit):
        parser.parse_args(["bench", "--only", "nope"])


def test_synthetic_log_is_analysable(tmp_path):
    from rig.analysis.rig_tests import analyze_run

    path = tmp_path / "syn.mcap"
    info = bench.write_synthetic_sine_log(path, minutes=0.15)
    assert info["ticks"] == 9000 and info["samples"] == 45000
    result = analyze_run(path)
    assert result.test == "sine"
    # body 0.2 g and road 0.5 g sines at the crank frequency: gain 0.4 (noise 0.002 g)
    assert result.cba_gain == pytest.approx(0.4, rel=0.01)
    assert result.crank_frequency_hz == pytest.approx(2.0, rel=1e-6)
    c = can_load_from_log(path, 1e6)
    assert c["frames_per_cycle"] == pytest.approx(3.0)
    assert c["load_pct_8byte"] == pytest.approx(100 * 3000 * 135 / 1e6, rel=1e-3)


def test_all_names_have_a_benchmark():
    assert set(BENCHMARK_NAMES) == set(bench.BENCHMARKS)
