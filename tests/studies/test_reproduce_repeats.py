"""`rig reproduce table-4-1 --repeats N`: the spread, the resolved directions and the crank speed
lines, on analysed results made by hand (no simulation: fast); the flag's input errors."""

import pytest

from rig.analysis.rig_tests import RunResult
from rig.cli.main import main
from rig.config import load_config
from rig.studies.reproduce import (crank_speed_lines, crank_speeds, direction_lines, directions, fitted_parameters,
                                   fitted_parameters_line, repeat_cells, spread_table, table_4_1_batch)
from sim_backend.params import describe


def result(test, case, cba, tda, crank_hz=None, seed=0):
    return RunResult(file=f"{test}-{case}-{seed}.mcap", test=test, case=case, road_rms_g=1.0,
                     cba_rms_g=cba, tda_rms_g=tda, cba_gain=cba, tda_gain=tda, window_s=[0.0, 1.0],
                     crank_frequency_hz=crank_hz, seed=seed)


def runs(sine_cba_passive, seeds=(0, 1, 2)):
    """Three repeats: sine CBA fixed 0.50/0.51/0.52; passive as given; the rest constant."""
    out = []
    for k, seed in enumerate(seeds):
        out += [result("sine", "fixed", 0.50 + 0.01 * k, 0.90, 1.600 + 0.001 * k, seed),
                result("sine", "passive", sine_cba_passive[k], 0.90, 1.500, seed),
                result("drop", "fixed", 0.60, 1.20, None, seed),
                result("drop", "passive", 0.58, 1.20 + 0.01 * (k - 1), None, seed)]
    return out


def test_spread_per_cell_is_mean_std_and_range():
    cells = {(c["test"], c["signal"], c["case"]): c for c in repeat_cells(runs([0.40, 0.41, 0.45]))}
    fixed = cells[("sine", "CBA", "fixed")]
    assert fixed["mean"] == pytest.approx(0.51) and fixed["std"] == pytest.approx(0.01)
    assert (fixed["min"], fixed["max"], fixed["n_runs"]) == (0.50, 0.52, 3)
    assert cells[("drop", "TDA", "fixed")]["std"] == 0.0
    text = spread_table(runs([0.40, 0.41, 0.45]))
    row = next(line for line in text.splitlines() if line.startswith("Sinusoidal CBA") and "fixed" in line)
    assert row.split()[3:] == ["0.5100", "0.0100", "0.5000", "0.5200", "3"]


def test_a_direction_is_resolved_only_when_the_ranges_do_not_overlap():
    clear = {(d["test"], d["signal"]): d for d in directions(runs([0.40, 0.41, 0.45]))}
    assert clear[("sine", "CBA")]["resolved"] is True and clear[("sine", "CBA")]["passive_below_fixed"]
    assert clear[("sine", "CBA")]["passive_vs_fixed"] == pytest.approx(0.42 / 0.51 - 1)   # of the means
    assert clear[("drop", "CBA")]["resolved"] is True              # constant cells: no spread at all
    assert clear[("sine", "TDA")]["resolved"] is False             # equal: no direction
    assert clear[("drop", "TDA")]["resolved"] is False             # passive 1.19-1.21 vs fixed 1.20
    overlap = {(d["test"], d["signal"]): d for d in directions(runs([0.40, 0.41, 0.505]))}
    assert overlap[("sine", "CBA")]["passive_below_fixed"] and overlap[("sine", "CBA")]["resolved"] is False
    lines = direction_lines(runs([0.40, 0.41, 0.505]))
    assert lines[2].startswith("Sinusoidal CBA: passive below fixed? yes") and "NOT resolved" in lines[2]


def test_one_run_per_cell_does_not_judge_resolution():
    one = [r for r in runs([0.40, 0.41, 0.45]) if r.seed == 0]
    assert all(d["resolved"] is None for d in directions(one))
    assert all("resolved" not in line for line in direction_lines(one))


def test_crank_speed_per_case():
    speeds = {s["case"]: s for s in crank_speeds(runs([0.40, 0.41, 0.45]))}
    assert speeds["fixed"]["mean"] == pytest.approx(1.601) and speeds["passive"]["mean"] == 1.5
    [line] = crank_speed_lines(runs([0.40, 0.41, 0.45]))
    assert line.startswith("Sinusoidal crank speed: fixed 1.60100 Hz (1.60000-1.60200 over 3 runs), passive 1.50000 Hz")
    assert line.endswith(f"(passive {100 * (1.5 / 1.601 - 1):+.3f} % vs fixed)")


def test_repeats_run_each_cell_with_the_next_seeds(tmp_path):
    config = load_config()
    batch = table_4_1_batch(config, tmp_path, repeats=2)
    seeds = [(c.sim.seed, test, case, p.name) for c, test, case, p in batch]
    s0 = config.sim.seed
    assert len(batch) == 8 and {s for s, *_ in seeds} == {s0, s0 + 1}
    assert ("sine-passive-seed%d.mcap" % (s0 + 1)) in [name for *_, name in seeds]
    assert [p.name for *_, p in table_4_1_batch(config, tmp_path)] == [
        "sine-fixed.mcap", "sine-passive.mcap", "drop-fixed.mcap", "drop-passive.mcap"]


@pytest.mark.parametrize("argv, message", [
    (["--repeats", "0"], "--repeats must be at least 1, got 0"),
    (["--repeats", "2", "--seed", str(2**32 - 1)], "passes the largest seed"),
])
def test_bad_repeats_is_one_line_exit_2(argv, message, capsys, tmp_path):
    assert main(["reproduce", "table-4-1", "--out-dir", str(tmp_path / "x"), *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("rig: error: ") and message in err[0]
    assert not (tmp_path / "x").exists()


def test_repeats_of_another_target_is_refused(capsys):
    assert main(["reproduce", "table-5-3", "--repeats", "2"]) == 2
    assert "--repeats applies to table-4-1 only" in capsys.readouterr().err


def test_table_4_1_says_which_parameters_were_fitted_to_what():
    fitted = fitted_parameters(load_config())
    every = describe()
    assert fitted["names"] == sorted(n for n, d in every.items() if d["provenance"] == "fitted")
    assert len(fitted["names"]) == 14 and fitted["overridden"] == []
    line = fitted_parameters_line(load_config())
    assert line.startswith("Fitted to Table 4-1 (all eight cells") and "not a validation" in line
    assert all(n in line for n in fitted["names"])
    config = load_config(overrides={"sim": {"plant": {"wheel_mass_kg": 0.2}}})
    assert fitted_parameters(config)["overridden"] == ["wheel_mass_kg"]
    assert "set by this config's sim.plant instead: wheel_mass_kg" in fitted_parameters_line(config)
