"""Table 5-5's MR studies (rig/studies/chapter5.py, rig/studies/reproduce.py): the MR-NES gain
criterion of `rig reproduce mr-nes-gains`, its report, the law's defaults, and the constant
column locked at the variable system's rest position (`mr-skyhook` with `lock_at_rest`)."""

import json
import math
from types import SimpleNamespace

import numpy as np
import pytest

import rig.studies.chapter5 as chapter5
import rig.studies.reproduce as reproduce_module
from controllers.base import StrutCommand
from controllers.mr import MrNesController, MrSkyhookController
from rig.cli.args import config_from_args
from rig.config import load_config
from rig.log.reader import RunLog
from rig.log.topics import SIM_TRUTH
from rig.studies.chapter5 import (MR_CONSTANT_COLUMN, MR_NES_CHOSEN_GAINS, MrNesGains, mr_nes_gain_rows,
                                  mr_nes_grid, report, select_mr_nes_gains)
from rig.studies.reproduce import VEHICLE_TARGETS, run_config


def _row(cba, travel=0.05, cba_change=-0.4, deflection_change=-0.05, tire_change=0.02, name="x"):
    return {"column": name, "body_accel": cba, "travel_m": travel, "cba_change": cba_change,
            "deflection_change": deflection_change, "tire_change": tire_change}


def test_mr_criterion_takes_the_least_cba_inside_every_bound():
    rows = [_row(20.0, travel=0.15, name="mass too far"),           # "less than 15cm": 15 cm is out
            _row(21.0, tire_change=-0.051, name="tire off"),
            _row(22.0, cba_change=-0.10, deflection_change=0.11, name="travel rise beats comfort"),
            _row(25.0, cba_change=-0.10, deflection_change=0.10, name="trade-off on its bound"),
            _row(30.0, name="worse"), _row(10.0, tire_change=math.nan, name="not analysed")]
    assert select_mr_nes_gains(rows)["column"] == "trade-off on its bound"
    assert select_mr_nes_gains(rows, max_tire_change=0.06)["column"] == "tire off"
    assert select_mr_nes_gains(rows, max_travel_m=0.16)["column"] == "mass too far"
    assert select_mr_nes_gains(rows[:3]) is None


def _mr_results(cba_of, constant=(40.0, 1.0, 0.13)):
    results = {MR_CONSTANT_COLUMN: SimpleNamespace(
        gains={"body_accel": constant[0], "suspension_deflection": constant[1], "tire_deflection": constant[2]},
        vertical_force_rms_n=180.0, complete=True)}
    for i, gains in enumerate(mr_nes_grid()):
        results[gains.column] = SimpleNamespace(
            gains={"body_accel": cba_of(i), "suspension_deflection": 0.95, "tire_deflection": 0.13 * (1.1 if i == 0 else 1.01)},
            control_mass_travel_m=0.05, horizontal_force_rms_n=100.0, complete=True)
    return results


def test_mr_rows_judge_each_run_against_the_constant_column():
    rows = mr_nes_gain_rows(_mr_results(lambda i: 20.0 + i))
    assert rows[0]["cba_change"] == pytest.approx(-0.5) and rows[0]["deflection_change"] == pytest.approx(-0.05)
    assert rows[0]["tire_change"] == pytest.approx(0.10) and rows[0]["feasible"] is False   # tire +10 %
    assert all(r["feasible"] for r in rows[1:])
    assert select_mr_nes_gains(rows)["column"] == mr_nes_grid()[1].column


def test_mr_nes_gains_report_names_the_chosen_point_in_every_format():
    results = _mr_results(lambda i: 30.0 - i)   # CBA falls along the grid: the last point wins
    last = mr_nes_grid()[-1]
    doc = json.loads(report("mr-nes-gains", results, "json"))
    assert doc["chosen"]["column"] == last.column and doc["criterion"]["max_travel_m"] == 0.15
    assert doc["constant"]["body_accel"] == 40.0 and len(doc["rows"]) == len(mr_nes_grid())
    text = report("mr-nes-gains", results)
    assert (f"chosen: k1 {last.nes_force_n:g} N, alpha1 {last.nes_rate_per_m:g} 1/m: CBA "
            f"{30.0 - len(mr_nes_grid()) + 1:.2f}") in text
    assert text.count("chosen") == 2
    assert len(report("mr-nes-gains", results, "csv").splitlines()) == len(mr_nes_grid()) + 1


def test_the_mr_nes_defaults_are_the_chosen_gains():
    defaults = {p.name: p.default for p in MrNesController.parameters}
    for name, value in MR_NES_CHOSEN_GAINS.parameters().items():
        assert defaults[name] == value
    assert MR_NES_CHOSEN_GAINS in mr_nes_grid()


def test_the_mr_runs_lock_the_constant_column_at_rest_and_carry_the_gains():
    base = load_config(overrides={"sim": {"model": "full_scale", "force_elements": "mr"}})
    for target in ("table-5-5", "mr-nes-gains"):
        _, test, runs = VEHICLE_TARGETS[target]
        assert test == "bump" and runs[0].column == MR_CONSTANT_COLUMN and runs[0].case == "mr-skyhook"
        assert run_config(base, runs[0]).controllers["mr-skyhook"]["lock_at_rest"] == 1.0
    runs = VEHICLE_TARGETS["mr-nes-gains"][2]
    assert [r.overrides for r in runs[1:]] == [(("controllers", {"mr-nes": g.parameters()}),) for g in mr_nes_grid()]
    assert run_config(base, runs[-1]).controllers["mr-nes"] == mr_nes_grid()[-1].parameters()


def test_mr_skyhook_settles_released_at_zero_current_then_locks_at_the_mean_rest_position():
    law = MrSkyhookController(lock_at_rest=1.0, settle_s=1.0)
    measurements = {"body_velocity_mps": 0.0, "suspension_velocity_mps": 0.0, "vertical_force_n": 45.0}
    for k in range(1000):
        t = k * 1e-3
        out = law.update(t, 1e-3, {**measurements, "strut_position_m": 0.40 if t < 0.5 else 0.4577 + 1e-4 * (k % 2)})
        assert out.strut == StrutCommand("release")
        assert (out.setpoint.vertical_current_a, out.setpoint.horizontal_current_a) == (0.0, 0.0)
    out = law.update(1.0, 1e-3, {**measurements, "strut_position_m": 0.5})
    assert out.strut.mode == "lock" and out.strut.position_m == pytest.approx(0.45775, abs=1e-9)
    law.reset()
    assert law.update(0.0, 1e-3, {**measurements, "strut_position_m": 0.45}).strut == StrutCommand("release")
    fixed = MrSkyhookController(lock_position_m=0.44)
    assert fixed.update(0.0, 1e-3, {**measurements, "strut_position_m": 0.45}).strut == StrutCommand("lock", 0.44)
    with pytest.raises(ValueError, match="lock_at_rest"):
        MrSkyhookController(lock_at_rest=0.5)


@pytest.mark.slow
def test_mr_nes_gains_criterion_on_a_small_grid_of_real_runs(tmp_path, monkeypatch, capsys):
    """The chosen gains (Table 5-5's variable column) and a stiff NES, beside the constant column:
    the criterion's figures come from the logs, the stiffer NES loses on CBA, the chosen point
    has the figures docs/vehicle-models.md section 14 and the README give, and the constant car
    is locked where the variable one rests (plant truth)."""
    grid = [MR_NES_CHOSEN_GAINS, MrNesGains(4000.0, 60.0)]
    monkeypatch.setattr(chapter5, "mr_nes_grid", lambda: grid)
    runs = chapter5.mr_nes_gain_runs(reproduce_module.VehicleRun)
    monkeypatch.setitem(VEHICLE_TARGETS, "mr-nes-gains", ("full_scale", "bump", runs))
    args = SimpleNamespace(seed=None, config=None)
    configs = [config_from_args(args, model="full_scale", force_elements=r.force_elements) for r in runs]
    assert reproduce_module.reproduce_vehicle("mr-nes-gains", configs, out_dir=tmp_path, fmt="json",
                                              workers=1) == 0
    doc = json.loads(capsys.readouterr().out)
    rows = {r["column"]: r for r in doc["rows"]}
    chosen, stiff = rows[grid[0].column], rows[grid[1].column]
    assert doc["chosen"]["column"] == grid[0].column
    assert chosen["body_accel"] < stiff["body_accel"] < doc["constant"]["body_accel"]
    assert chosen["cba_change"] == pytest.approx(-0.43, abs=0.01)          # README: -43 %
    assert chosen["deflection_change"] == pytest.approx(-0.052, abs=0.005)  # -5 %: no rise
    assert chosen["tire_change"] == pytest.approx(0.022, abs=0.005)
    assert chosen["travel_m"] == pytest.approx(0.058, abs=0.002) and stiff["travel_m"] < 0.02
    with RunLog.open(tmp_path / "bump-constant.mcap") as log:
        constant = log.topic_table(SIM_TRUTH, ("strut_position_m",))
        record_s = log.phase_span("record")[0]
    with RunLog.open(tmp_path / f"bump-{grid[0].column}.mcap") as log:
        variable = log.topic_table(SIM_TRUTH, ("strut_position_m",))
    rest_m = variable["strut_position_m"][np.searchsorted(variable["time_s"], record_s)]
    locked = constant["strut_position_m"][constant["time_s"] >= record_s]
    assert rest_m == pytest.approx(0.457703, abs=2e-5)
    assert np.max(np.abs(locked - rest_m)) < 1e-4
