"""``rig reproduce``: published results rerun on the simulated rig, printed beside the source.

``table-4-1``: the four experiments of the dissertation's Table 4-1 (sinusoidal and drop test,
each in the fixed and the passive case), analysed like any run log, printed with the published
rms gains and the relative difference of each cell.

``table-5-3``, ``table-5-5``: the full-scale bump simulations of sections 5.2.4 and 5.3.4 (40 mph
over a 10 cm bump) on the simulated full-scale model, each column a run of its control law;
``section-2-5``: the speed-hump simulation of section 2.5.1 on the linear two-DOF model (passive,
the single and double modulation laws). Each prints the measured figures beside the published
ones (with their ratio) and checks the published qualitative claims.

The studies take resolved configs (the ``rig reproduce`` command, :mod:`rig.cli.studies`, makes
them from its flags): one for Table 4-1, one per run of a full-scale target
(:data:`VEHICLE_TARGETS` says which model and force elements each run needs).
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import Mapping

import numpy as np
import yaml

from rig.analysis.logs import run_completion
from rig.analysis.rig_tests import analyze_run
from rig.analysis.road_tests import analyze_road_run, json_ready
from rig.analysis.tables import (
    aligned_table,
    csv_table,
    render_comparison,
)
from rig.config import RigConfig, merge, parse_config
from rig.errors import RigConfigError, RunLogError
from rig.log.reader import RunLog
from rig.log.topics import MOTOR_STATUS, STRUT_SETPOINT
from rig.run.runner import check_new_log_path, run_experiment
from rig.studies.chapter5 import CHAPTER5_TARGETS, MR_CONSTANT_LOCK_AT_REST, render_table, report as chapter5_report
from rig.studies.published import TABLE_4_1, TABLE_5_3, TABLE_5_5
from rig.studies.sweep import check_parallel_flags, run_batch
from sim_backend.params import RIG_PARAMS_PATH, fitted_bounds
from sim_backend.vehicle_params import load_vehicle_params

TABLE_4_1_RUNS = (("sine", "fixed"), ("sine", "passive"), ("drop", "fixed"), ("drop", "passive"))


def run_one(item: tuple[str, str, str, str]) -> tuple[str, float, float]:
    """One run of a batch (module level: Dask workers import it): ``(config_yaml, test, case,
    out_path)`` -> ``(path, simulated_s, engine_wall_s)``."""
    config_yaml, test, case, out_path = item
    report = run_experiment(parse_config(yaml.safe_load(config_yaml), "reproduce config"), test, case, out_path)
    return str(report.path), report.outcome.simulated_s, report.outcome.wall_s


def run_batch_of(runs, workers: int | None = None, scheduler: str | None = None) -> tuple[list[Path], float, float]:
    """Run ``[(config, test, case, out_path), ...]`` on every core (or ``workers`` local
    processes, or the Dask cluster at ``scheduler``) and print a line per run; return the log
    paths (in order), the simulated seconds and the elapsed wall seconds."""
    check_parallel_flags(workers, scheduler)
    items = [(config.to_yaml(), test, case, str(path)) for config, test, case, path in runs]
    if scheduler:
        where = f"the Dask cluster at {scheduler}"
    elif workers == 1:
        where = "this process"
    else:
        where = f"{workers} worker processes" if workers else "one worker process per core"
    print(f"running {len(items)} simulated runs on {where} ...", file=sys.stderr, flush=True)
    wall0 = time.perf_counter()
    done = run_batch(run_one, items, workers=workers, scheduler=scheduler or None)
    elapsed_s = time.perf_counter() - wall0
    for path, simulated_s, wall_s in done:
        print(f"{path}: {simulated_s:.1f} s simulated in {wall_s:.1f} s", file=sys.stderr)
    return [Path(p) for p, _, _ in done], sum(d[1] for d in done), elapsed_s


def _wall_label(workers: int | None, scheduler: str | None) -> str:
    return "serially" if workers == 1 and not scheduler else "runs in parallel"


def reproduce_table_4_1(config: RigConfig, *, out_dir: str | Path | None = None, fmt: str = "text",
                        workers: int | None = None, scheduler: str | None = None, repeats: int = 1,
                        validation: str | Path | None = None) -> int:
    """``rig reproduce table-4-1``: run its four experiments, print the comparison.

    Parameters
    ----------
    config : RigConfig
        The resolved config of the runs (backend ``sim``, ``sim.model`` rig).
    out_dir : str or Path, optional
        Where the run logs go (default ``runs/table-4-1-<UTC time>``); nothing is overwritten.
    fmt : str
        ``"text"``, ``"markdown"``, ``"csv"`` or ``"json"``.
    workers, scheduler
        Local worker processes, or a Dask scheduler address (:func:`rig.studies.sweep.run_batch`).
    repeats : int
        Runs per cell (>= 1), with the seeds ``sim.seed``, ``sim.seed + 1``, ...; the table
        shows each cell's mean, the spread is printed below it (:func:`repeat_cells`).
    validation : str or Path, optional
        A parameter set of ``python -m rig.fit --write-to`` (e.g. :data:`DROP_FIT_PATH`): the
        runs use its values as ``sim.plant`` (over the config's), and the output adds the
        cells it was not fitted to as a prediction beside the published values
        (:func:`validation_report`; JSON key ``validation``).

    Returns
    -------
    int
        The exit code: 0 when every run completed, 1 when one did not (a line per run on stderr:
        :func:`exit_code_of_runs`; the table is still printed).
    """
    if config.backend != "sim":
        raise RigConfigError(f"reproduce runs on the simulated rig (backend: sim), not on {config.backend!r}")
    if config.sim.model != "rig":
        raise RigConfigError(f"table-4-1 runs on the 1:10 rig (sim.model: rig), not on {config.sim.model!r}")
    check_repeats(repeats, config.sim.seed)
    parameter_set = None
    if validation is not None:
        plant, provenance = load_parameter_set(validation)
        parameter_set = {"path": str(validation), "plant": plant, "provenance": provenance}
        config = plant_config(config, plant, f"parameter set {validation}")
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    out_dir = Path(out_dir) if out_dir else Path("runs") / f"table-4-1-{stamp}"
    batch = table_4_1_batch(config, out_dir, repeats)
    _check_targets(batch)
    paths, simulated_s, wall_s = run_batch_of(batch, workers, scheduler)
    results = [analyze_run(path) for path in paths]
    if fmt == "json":
        doc = json.loads(render_comparison(results, TABLE_4_1, "json"))
        doc["directions"] = directions(results)
        doc["crank_speed"] = crank_speeds(results)
        doc["fitted_parameters"] = fitted_parameters(config)
        doc["repeats"] = repeats
        doc["spread"] = repeat_cells(results)
        doc["simulated_s"], doc["wall_s"] = simulated_s, wall_s
        doc["speed_ratio"] = simulated_s / wall_s if wall_s > 0 else None
        if parameter_set is not None:
            doc["validation"] = validation_report(results, parameter_set)
        print(json.dumps(doc, indent=2))
        return exit_code_of_runs({Path(r.file).stem: r for r in results})
    print(render_comparison(results, TABLE_4_1, fmt).rstrip("\n"))
    if fmt == "text":
        print()
        for line in crank_speed_lines(results):
            print(line)
        if repeats > 1:
            print()
            print(spread_table(results))
        print()
        for line in direction_lines(results):
            print(line)
        print()
        print(fitted_parameters_line(config))
        if parameter_set is not None:
            print()
            print(validation_text(validation_report(results, parameter_set)))
        print(f"\n{simulated_s:.1f} s simulated in {wall_s:.1f} s wall ({_wall_label(workers, scheduler)}): "
              f"{simulated_s / wall_s:.1f}x real time; logs in {out_dir}/")
    return exit_code_of_runs({Path(r.file).stem: r for r in results})


def check_repeats(repeats: int, seed: int) -> None:
    """Refuse a repeat count below 1, or one whose last seed leaves the seed range."""
    if repeats < 1:
        raise RigConfigError(f"--repeats must be at least 1, got {repeats}")
    if seed + repeats - 1 > 2**32 - 1:
        raise RigConfigError(f"--repeats {repeats} from seed {seed} passes the largest seed {2**32 - 1}")


def table_4_1_batch(config: RigConfig, out_dir: Path, repeats: int = 1) -> list[tuple]:
    """The runs of Table 4-1: ``(config, test, case, log path)`` for each test and case, each
    ``repeats`` times with the seeds ``sim.seed + k`` (logs ``TEST-CASE.mcap`` for one run,
    ``TEST-CASE-seedN.mcap`` for several)."""
    if repeats == 1:
        return [(config, test, case, out_dir / f"{test}-{case}.mcap") for test, case in TABLE_4_1_RUNS]
    batch = []
    for k in range(repeats):
        seed = config.sim.seed + k
        seeded = config.model_copy(update={"sim": config.sim.model_copy(update={"seed": seed})})
        batch += [(seeded, test, case, out_dir / f"{test}-{case}-seed{seed}.mcap")
                  for test, case in TABLE_4_1_RUNS]
    return batch


def _cell_values(results) -> dict[tuple[str, str, str], list[float]]:
    """``{(test, signal, case): [gain of each run]}``."""
    cells: dict[tuple[str, str, str], list[float]] = {}
    for r in results:
        cells.setdefault((r.test, "CBA", r.case), []).append(r.cba_gain)
        cells.setdefault((r.test, "TDA", r.case), []).append(r.tda_gain)
    return cells


def _spread(values: list[float]) -> dict:
    """Mean, sample standard deviation (None for one value), min, max and count."""
    arr = np.asarray(values, dtype=float)
    return {"mean": float(arr.mean()), "std": float(arr.std(ddof=1)) if arr.size > 1 else None,
            "min": float(arr.min()), "max": float(arr.max()), "n_runs": int(arr.size)}


def repeat_cells(results) -> list[dict]:
    """Per cell of Table 4-1: the spread over its runs.

    Returns
    -------
    list of dict
        ``test``, ``signal``, ``case``, ``mean``, ``std`` (sample standard deviation, ddof 1;
        None for one run), ``min``, ``max``, ``n_runs``, in the order drop, sine / CBA, TDA /
        fixed, passive.
    """
    cells = _cell_values(results)
    return [{"test": t, "signal": s, "case": c, **_spread(cells[(t, s, c)])}
            for t in ("drop", "sine") for s in ("CBA", "TDA") for c in ("fixed", "passive")
            if (t, s, c) in cells]


def spread_table(results) -> str:
    """:func:`repeat_cells` as an aligned text table (spread = min-max and std over the runs)."""
    header = ["Test", "Case", "Mean", "Std", "Min", "Max", "Runs"]
    labels = {"drop": "Drop", "sine": "Sinusoidal"}
    body = [[f"{labels[c['test']]} {c['signal']}", c["case"], f"{c['mean']:.4f}",
             "-" if c["std"] is None else f"{c['std']:.4f}", f"{c['min']:.4f}", f"{c['max']:.4f}",
             str(c["n_runs"])] for c in repeat_cells(results)]
    return "Spread over the repeats (std: sample standard deviation; min-max over the runs)\n" + \
        aligned_table(header, body).rstrip("\n")


def directions(results) -> list[dict]:
    """Per test and signal: the passive gain's change against fixed, measured and published.

    Keys: ``test``, ``signal``, ``passive_vs_fixed`` and ``published_passive_vs_fixed``
    (relative change of the mean gains, passive / fixed - 1), ``passive_below_fixed`` (bool),
    ``n_runs`` (runs per case) and ``resolved``: with several runs per case, True when the
    passive runs' range [min, max] and the fixed runs' range do not overlap (the difference
    exceeds the spread), else False; None with one run per case (no spread to judge by).
    """
    cells = _cell_values(results)
    out = []
    for test in ("drop", "sine"):
        for signal in ("CBA", "TDA"):
            fixed, passive = cells.get((test, signal, "fixed")), cells.get((test, signal, "passive"))
            if not fixed or not passive:
                continue
            change = float(np.mean(passive)) / float(np.mean(fixed)) - 1.0
            published = TABLE_4_1[(test, signal, "passive")] / TABLE_4_1[(test, signal, "fixed")] - 1.0
            n = min(len(fixed), len(passive))
            resolved = None if n < 2 else bool(max(passive) < min(fixed) or min(passive) > max(fixed))
            out.append({"test": test, "signal": signal, "passive_vs_fixed": change,
                        "published_passive_vs_fixed": published, "passive_below_fixed": change < 0,
                        "n_runs": n, "resolved": resolved})
    return out


def direction_lines(results) -> list[str]:
    """:func:`directions` as lines of text."""
    labels = {"drop": "Drop", "sine": "Sinusoidal"}
    verdict = {None: "", True: "; resolved (the ranges over the repeats do not overlap)",
               False: "; NOT resolved (within the spread of the repeats)"}
    return [f"{labels[d['test']]} {d['signal']}: passive below fixed? "
            f"{'yes' if d['passive_below_fixed'] else 'NO'} "
            f"(passive {100 * d['passive_vs_fixed']:+.1f} % vs fixed; "
            f"published {100 * d['published_passive_vs_fixed']:+.1f} %){verdict[d['resolved']]}"
            for d in directions(results)]


def crank_speeds(results) -> list[dict]:
    """The crank frequency of the sinusoidal runs per case (the log's ``/motor/status`` crank
    angle over the analysed window): ``case``, ``mean``, ``std``, ``min``, ``max`` (Hz),
    ``n_runs``."""
    per_case: dict[str, list[float]] = {}
    for r in results:
        if r.test == "sine" and r.crank_frequency_hz is not None:
            per_case.setdefault(r.case, []).append(r.crank_frequency_hz)
    return [{"case": c, **_spread(per_case[c])} for c in ("fixed", "passive") if c in per_case]


def crank_speed_lines(results) -> list[str]:
    """:func:`crank_speeds` as text: each case's mean (and min-max over the repeats), and the
    passive case's change against fixed."""
    speeds = {s["case"]: s for s in crank_speeds(results)}
    parts = []
    for case, s in speeds.items():
        spread = f" ({s['min']:.5f}-{s['max']:.5f} over {s['n_runs']} runs)" if s["n_runs"] > 1 else ""
        parts.append(f"{case} {s['mean']:.5f} Hz{spread}")
    if not parts:
        return []
    line = "Sinusoidal crank speed: " + ", ".join(parts)
    if "fixed" in speeds and "passive" in speeds:
        line += f" (passive {100 * (speeds['passive']['mean'] / speeds['fixed']['mean'] - 1):+.3f} % vs fixed)"
    return [line]


#: What the parameters marked ``fitted`` in ``sim_backend/rig_params.yaml`` were fitted to.
FITTED_TO = "Table 4-1 (all eight cells, drop and sinusoidal: a calibration, not a validation)"


def fitted_parameters(config: RigConfig) -> dict:
    """Which of the rig's parameters were fitted, to what, and which of them the config sets.

    Returns
    -------
    dict
        ``fitted_to`` (text), ``names`` (the fitted parameters of ``rig_params.yaml``) and
        ``overridden`` (those of them ``sim.plant`` replaces in this config).
    """
    names = sorted(fitted_bounds())
    return {"fitted_to": FITTED_TO, "names": names,
            "overridden": sorted(n for n in names if n in config.sim.plant)}


def fitted_parameters_line(config: RigConfig) -> str:
    """:func:`fitted_parameters` as one line of text."""
    fitted = fitted_parameters(config)
    line = f"Fitted to {fitted['fitted_to']}: {', '.join(fitted['names'])}"
    if fitted["overridden"]:
        line += f"; set by this config's sim.plant instead: {', '.join(fitted['overridden'])}"
    return line + " (sim_backend/rig_params.yaml, python -m rig.fit)"


#: The drop-only fit's parameter set (``python -m rig.fit --cells drop --write-to ...``), the
#: one ``rig reproduce table-4-1 --validation`` predicts the sinusoidal test with.
DROP_FIT_PATH = RIG_PARAMS_PATH.with_name("rig_params_drop_fit.yaml")


def load_parameter_set(path: str | Path = DROP_FIT_PATH) -> tuple[dict[str, float], dict]:
    """A parameter set written by ``python -m rig.fit --write-to FILE``.

    Parameters
    ----------
    path : str or Path
        The YAML file (default :data:`DROP_FIT_PATH`).

    Returns
    -------
    (dict, dict)
        ``plant`` (``{name: SI value}``, for a config's ``sim.plant``) and ``provenance``
        (``command``, ``date``, ``cells``, ``fitted_to``, ``cost``, ``evaluations``, ...).

    Raises
    ------
    RigConfigError
        The file is missing or not such a set, or names a parameter that is not ``fitted``,
        or a value outside its bounds.
    """
    try:
        doc = yaml.safe_load(Path(path).read_text(encoding="utf-8"))
    except (OSError, yaml.YAMLError) as err:
        raise RigConfigError(f"{path}: cannot read the parameter set: {err}") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("plant"), dict) or \
            not isinstance(doc.get("provenance"), dict):
        raise RigConfigError(f"{path}: not a parameter set (a mapping with 'provenance' and 'plant')")
    bounds = fitted_bounds()
    plant = {}
    for name, value in doc["plant"].items():
        if name not in bounds:
            raise RigConfigError(f"{path}: {name} is not a fitted parameter of rig_params.yaml")
        lo, hi = bounds[name]
        if not isinstance(value, (int, float)) or not lo <= float(value) <= hi:
            raise RigConfigError(f"{path}: {name} = {value!r} is outside its bounds [{lo:g}, {hi:g}]")
        plant[name] = float(value)
    return plant, doc["provenance"]


def plant_config(config: RigConfig, plant: dict[str, float], source: str) -> RigConfig:
    """`config` with `plant` merged over its ``sim.plant``, validated again."""
    doc = yaml.safe_load(config.to_yaml())
    doc["sim"]["plant"] = {**doc["sim"]["plant"], **plant}
    return parse_config(doc, source)


def validation_report(results, parameter_set: dict) -> dict:
    """Table 4-1 simulated with a parameter set fitted to some of its tests: the other tests'
    cells as a prediction.

    Parameters
    ----------
    results : sequence of RunResult
        The analysed runs (several per cell with ``--repeats``: their mean is used).
    parameter_set : dict
        ``path``, ``plant`` and ``provenance`` (:func:`load_parameter_set`).

    Returns
    -------
    dict
        ``parameter_set`` (path), ``fitted_to`` (text), ``cells_fitted`` (tests), ``parameters``
        (``{name: SI value}``), ``provenance`` (the file's); ``cells``: one per cell of Table
        4-1, ``{test, signal, case, simulated, published, error, role}`` with ``error`` =
        simulated / published - 1 and ``role`` ``"fitted"`` or ``"predicted"``; ``directions``:
        per test and signal ``{test, signal, role, passive_vs_fixed,
        published_passive_vs_fixed, matches_published}`` (True when the simulated change has
        the published sign: passive below fixed in all four).
    """
    fitted_tests = list(parameter_set["provenance"].get("cells", []))
    cells = _cell_values(results)
    rows = []
    for (test, signal, case), published in TABLE_4_1.items():
        if (test, signal, case) not in cells:
            continue
        simulated = float(np.mean(cells[(test, signal, case)]))
        rows.append({"test": test, "signal": signal, "case": case, "simulated": simulated,
                     "published": published, "error": simulated / published - 1.0,
                     "role": "fitted" if test in fitted_tests else "predicted"})
    dirs = [{"test": d["test"], "signal": d["signal"],
             "role": "fitted" if d["test"] in fitted_tests else "predicted",
             "passive_vs_fixed": d["passive_vs_fixed"],
             "published_passive_vs_fixed": d["published_passive_vs_fixed"],
             "matches_published": (d["passive_vs_fixed"] < 0) == (d["published_passive_vs_fixed"] < 0)}
            for d in directions(results)]
    provenance = parameter_set["provenance"]
    return {"parameter_set": parameter_set["path"], "fitted_to": provenance.get("fitted_to"),
            "cells_fitted": fitted_tests, "parameters": dict(parameter_set["plant"]),
            "provenance": provenance, "cells": rows, "directions": dirs}


def validation_text(report: dict) -> str:
    """:func:`validation_report` as text: a table of the predicted cells first, then the
    fitted ones, each with its error, then the directions."""
    labels = {"drop": "Drop", "sine": "Sinusoidal"}
    prov = report["provenance"]
    lines = [f"Validation: {len(report['parameters'])} parameters fitted to {report['fitted_to']} "
             f"({report['parameter_set']}: cost {prov.get('cost', float('nan')):.4g} after "
             f"{prov.get('evaluations', '?')} evaluations, {prov.get('date', '?')}); the other cells are predicted"]
    kept = sorted(prov.get("kept") or {})
    if kept:
        lines.append(f"Kept at sim_backend/rig_params.yaml's values (fitted to all eight cells): {', '.join(kept)}")
    ordered = sorted(report["cells"], key=lambda c: c["role"] != "predicted")
    body = [[f"{labels[c['test']]} {c['signal']}", c["case"], f"{c['simulated']:.4f}", f"{c['published']:.4f}",
             f"{100 * c['error']:+.1f} %", c["role"]] for c in ordered]
    lines.append(aligned_table(["Test", "Case", "Simulated", "Published", "Error", "Role"], body).rstrip("\n"))
    for d in sorted(report["directions"], key=lambda d: d["role"] != "predicted"):
        verb = "predicted" if d["role"] == "predicted" else "reproduced by the fit"
        lines.append(f"{labels[d['test']]} {d['signal']} direction (passive below fixed) {verb}? "
                     f"{'yes' if d['matches_published'] else 'NO'} (passive {100 * d['passive_vs_fixed']:+.1f} % "
                     f"vs fixed; published {100 * d['published_passive_vs_fixed']:+.1f} %)")
    return "\n".join(lines)


# -- the drive what-if study (docs/physics-model.md section 12) ------------------------------

@dataclass(frozen=True)
class DriveVariant:
    """One drive of the what-if study: its name, what it is, and what it changes in the config
    (``sim.plant`` overrides, ``tests.sine`` overrides)."""

    name: str
    description: str
    plant: tuple[tuple[str, float], ...] = ()
    sine: tuple[tuple[str, float], ...] = ()


_HIGH_LOSS = (("gear_efficiency", 0.85), ("crank_viscous_friction_nm_s_per_rad", 4.0))
_LOW_LOSS = (("gear_efficiency", 0.95), ("crank_viscous_friction_nm_s_per_rad", 0.3))
_BACK_EMF = (("motor_drive_model", 1.0),)

#: The drives of ``rig reproduce drive-what-if``: the drive law (current loop / back-EMF
#: limited), the sine torque, and the gearhead losses at both ends of their bounds
#: (``sim_backend/rig_params.yaml``). Not a fit: nothing is chosen to match Table 4-1.
DRIVE_WHAT_IF = (
    DriveVariant("current-loop", "current loop, 1.0 N m (the default)"),
    DriveVariant("current-loop-high-loss", "current loop, 1.0 N m, gear efficiency 0.85, viscous 4.0 N m s/rad",
                 _HIGH_LOSS),
    DriveVariant("current-loop-low-loss", "current loop, 1.0 N m, gear efficiency 0.95, viscous 0.3 N m s/rad",
                 _LOW_LOSS),
    DriveVariant("current-loop-0.4", "current loop, 0.4 N m (below the voltage limit)", (),
                 (("torque_nm", 0.4),)),
    DriveVariant("current-loop-0.4-high-loss", "current loop, 0.4 N m, high losses", _HIGH_LOSS,
                 (("torque_nm", 0.4),)),
    DriveVariant("current-loop-0.4-low-loss", "current loop, 0.4 N m, low losses", _LOW_LOSS,
                 (("torque_nm", 0.4),)),
    DriveVariant("back-emf-limited", "back-EMF limited (PWM duty), 1.7 N m stall, 30 s excite", _BACK_EMF,
                 (("torque_nm", 1.7), ("duration_s", 30.0))),
)


def drive_variant_config(config: RigConfig, variant: DriveVariant) -> RigConfig:
    """`config` with the variant's ``sim.plant`` and ``tests.sine`` overrides, validated again."""
    doc = yaml.safe_load(config.to_yaml())
    doc["sim"]["plant"] = {**doc["sim"]["plant"], **dict(variant.plant)}
    doc["tests"]["sine"] = {**doc["tests"]["sine"], **dict(variant.sine)}
    return parse_config(doc, f"drive-what-if variant {variant.name}")


def excite_crank_hz(path: str | Path) -> float:
    """Mean crank frequency over a sinusoidal run's ``excite`` phase from the logged
    ``/motor/status`` crank speed, Hz (for a run the gain analysis refuses)."""
    with RunLog.open(path) as log:
        table = log.topic_table(MOTOR_STATUS, ("crank_speed_rad_s",))
        start_s, end_s = log.phase_span("excite")
    keep = (table["time_s"] >= start_s) & (table["time_s"] <= end_s)
    return float(np.mean(table["crank_speed_rad_s"][keep]) / (2.0 * np.pi))


def analyze_what_if_run(path: str | Path):
    """:func:`analyze_run`, or for a run it refuses (a road that hardly moves) the reason and the
    crank frequency: ``(RunResult or None, crank Hz, error or None)``."""
    try:
        result = analyze_run(path)
    except RunLogError as err:
        return None, excite_crank_hz(path), str(err)
    return result, result.crank_frequency_hz, None


def drive_what_if_rows(results_by_variant: dict) -> list[dict]:
    """One row per variant from its ``{case: (RunResult or None, crank Hz, error or None)}``
    (:func:`analyze_what_if_run`) of the sinusoidal test.

    Keys: ``variant``, ``description``, ``crank_hz_fixed``, ``crank_hz_passive``,
    ``crank_change`` (passive / fixed - 1), ``cba_fixed``, ``cba_passive``, ``cba_change``,
    ``tda_fixed``, ``tda_passive``, ``tda_change`` (changes as fractions; published: CBA -15.2 %,
    TDA -20.5 %; None where a case's gains could not be analysed) and ``error`` (None, or why
    the analysis refused a case's log).
    """
    rows = []
    for variant in DRIVE_WHAT_IF:
        if variant.name not in results_by_variant:
            continue
        (f, f_hz, f_err), (p, p_hz, p_err) = (results_by_variant[variant.name][c] for c in ("fixed", "passive"))
        row = {"variant": variant.name, "description": variant.description,
               "crank_hz_fixed": f_hz, "crank_hz_passive": p_hz, "crank_change": p_hz / f_hz - 1.0}
        for signal, attr in (("cba", "cba_gain"), ("tda", "tda_gain")):
            fixed, passive = (None if r is None else getattr(r, attr) for r in (f, p))
            row[f"{signal}_fixed"], row[f"{signal}_passive"] = fixed, passive
            row[f"{signal}_change"] = None if fixed is None or passive is None else passive / fixed - 1.0
        row["error"] = f_err or p_err
        rows.append(row)
    return rows


def reproduce_drive_what_if(config: RigConfig, *, out_dir: str | Path | None = None, fmt: str = "text",
                            workers: int | None = None, scheduler: str | None = None) -> int:
    """``rig reproduce drive-what-if``: Table 4-1's sinusoidal test under each drive of
    :data:`DRIVE_WHAT_IF` (the drop test holds the crank: the drive plays no part in it).

    Parameters
    ----------
    config : RigConfig
        The resolved base config (backend ``sim``, ``sim.model`` rig); each variant changes it.
    out_dir, fmt, workers, scheduler
        As for :func:`reproduce_table_4_1`; the logs are ``sine-CASE-VARIANT.mcap``.

    Returns
    -------
    int
        The exit code: 0 when every run completed, 1 when one did not (:func:`exit_code_of_runs`;
        a run whose road hardly moves, analysed for its crank speed only, counts by its log).
    """
    if config.backend != "sim" or config.sim.model != "rig":
        raise RigConfigError("drive-what-if runs on the simulated 1:10 rig (backend: sim, sim.model: rig)")
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    out_dir = Path(out_dir) if out_dir else Path("runs") / f"drive-what-if-{stamp}"
    batch, keys = [], []
    for variant in DRIVE_WHAT_IF:
        variant_config = drive_variant_config(config, variant)
        for case in ("fixed", "passive"):
            batch.append((variant_config, "sine", case, out_dir / f"sine-{case}-{variant.name}.mcap"))
            keys.append((variant.name, case))
    _check_targets(batch)
    paths, simulated_s, wall_s = run_batch_of(batch, workers, scheduler)
    by_variant: dict = {}
    for (name, case), path in zip(keys, paths):
        by_variant.setdefault(name, {})[case] = analyze_what_if_run(path)
    rows = drive_what_if_rows(by_variant)
    if fmt == "json":
        print(json.dumps(json_ready({"target": "drive-what-if", "rows": rows, "simulated_s": simulated_s,
                                     "wall_s": wall_s}), indent=2, allow_nan=False))
    else:
        print(render_drive_what_if(rows, fmt), end="")
        if fmt in ("text", "markdown"):
            print(f"\n{simulated_s:.1f} s simulated in {wall_s:.1f} s wall ({_wall_label(workers, scheduler)}); "
                  f"logs in {out_dir}/")
    return exit_code_of_runs({path.stem: run_outcome(path, case) for (_, case), path in zip(keys, paths)})


def render_drive_what_if(rows: list[dict], fmt: str = "text") -> str:
    """The what-if table (:func:`drive_what_if_rows`) as csv, or as text/markdown with the
    published changes, the variants' descriptions and any case the analysis refused."""
    columns = ["variant", "crank_hz_fixed", "crank_hz_passive", "crank_change", "cba_fixed", "cba_passive",
               "cba_change", "tda_fixed", "tda_passive", "tda_change"]
    if fmt == "csv":
        return csv_table(columns, [[r[k] for k in columns] for r in rows])

    def num(value, spec):
        return "-" if value is None else format(value, spec)

    def pct(value, digits):
        return "-" if value is None else f"{100 * value:+.{digits}f} %"

    header = ["Drive", "Crank f (Hz)", "Crank p (Hz)", "Crank p/f-1", "CBA f", "CBA p", "CBA p/f-1",
              "TDA f", "TDA p", "TDA p/f-1"]
    body = [[r["variant"], num(r["crank_hz_fixed"], ".4f"), num(r["crank_hz_passive"], ".4f"),
             pct(r["crank_change"], 3), num(r["cba_fixed"], ".4f"), num(r["cba_passive"], ".4f"),
             pct(r["cba_change"], 1), num(r["tda_fixed"], ".4f"), num(r["tda_passive"], ".4f"),
             pct(r["tda_change"], 2)] for r in rows]
    lines = [_render(header, body, fmt == "markdown"), ""]
    pub = {s: TABLE_4_1[("sine", s, "passive")] / TABLE_4_1[("sine", s, "fixed")] - 1.0 for s in ("CBA", "TDA")}
    lines.append(f"Published (Table 4-1, sinusoidal): CBA p/f-1 {100 * pub['CBA']:+.1f} %, "
                 f"TDA p/f-1 {100 * pub['TDA']:+.1f} %; crank speed not published.")
    described = {v.name: v.description for v in DRIVE_WHAT_IF}
    for r in rows:
        lines.append(f"  {r['variant']}: {described[r['variant']]}")
        if r["error"]:
            lines.append(f"    gains not analysed: {r['error']}")
    return "\n".join(lines) + "\n"


# -- the full-scale simulations (sections 2.5, 5.2.4, 5.3.4) --------------------------------

@dataclass(frozen=True)
class VehicleRun:
    """One run of a full-scale reproduction: the table column it fills and how it runs.

    ``overrides`` is a nested mapping merged into the run's resolved config (e.g. a law's
    parameters under ``controllers``, a bump's ``tests.bump.length_m``), validated again."""

    column: str
    case: str
    force_elements: str = "none"
    overrides: tuple = ()


def run_config(config: RigConfig, run: VehicleRun) -> RigConfig:
    """The config of one run: ``config`` with the run's ``overrides`` (none: ``config`` itself)."""
    if not run.overrides:
        return config
    doc = merge(yaml.safe_load(config.to_yaml()), dict(run.overrides))
    return parse_config(doc, f"run {run.column}")


#: The full-scale targets: the vehicle model, the road test and its runs.
VEHICLE_TARGETS = {
    "table-5-3": ("full_scale", "bump", (
        VehicleRun("constant-passive", "fixed"),
        VehicleRun("constant-active", "skyhook-active", "hydraulic_vertical"),
        VehicleRun("variable-passive", "passive"),
        VehicleRun("variable-nes", "nes", "hydraulic_horizontal"),
    )),
    "table-5-5": ("full_scale", "bump", (
        VehicleRun("constant", "mr-skyhook", "mr", MR_CONSTANT_LOCK_AT_REST),
        VehicleRun("variable", "mr-nes", "mr"),
    )),
    "section-2-5": ("two_dof", "hump", (
        VehicleRun("passive", "passive"),
        VehicleRun("damper", "optimal-damper"),
        VehicleRun("spring", "optimal-spring"),
        VehicleRun("sequential", "optimal-sequential"),
        VehicleRun("simultaneous", "optimal-simultaneous"),
    )),
}
VEHICLE_TARGETS.update({name: ("full_scale", "bump", runs(VehicleRun))
                        for name, runs in CHAPTER5_TARGETS.items()})   # rig.studies.chapter5
RESPONSE_LABELS = {"body_accel": "Car body acceleration (1/s^2)",
                   "suspension_deflection": "Suspension deflection (-)",
                   "tire_deflection": "Tire deflection (-)"}


def run_vehicle_target(target: str, configs, out_dir: str | Path | None = None, workers: int | None = None,
                       scheduler: str | None = None) -> tuple[dict, float, float, Path]:
    """Run every run of a full-scale target (in parallel); return ``({column: RoadResult},
    simulated_s, elapsed wall_s, out_dir)``.

    ``configs`` holds the resolved config of each run of ``VEHICLE_TARGETS[target]``, in order
    (its model, its run's force elements)."""
    model, test, runs = VEHICLE_TARGETS[target]
    if len(configs) != len(runs):
        raise ValueError(f"{target} has {len(runs)} runs, got {len(configs)} configs")
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    out_dir = Path(out_dir) if out_dir else Path("runs") / f"{target}-{stamp}"
    batch = []
    for run, config in zip(runs, configs):
        if config.backend != "sim":
            raise RigConfigError(f"reproduce runs on the simulated rig (backend: sim), not on {config.backend!r}")
        batch.append((run_config(config, run), test, run.case, out_dir / f"{test}-{run.column}.mcap"))
    _check_targets(batch)
    paths, simulated_s, wall_s = run_batch_of(batch, workers, scheduler)
    results = {run.column: analyze_road_run(path) for run, path in zip(runs, paths)}
    return results, simulated_s, wall_s, out_dir


def _check_targets(batch) -> None:
    """Every log of a reproduction can be written, before any run starts (nothing is
    overwritten: a second reproduction into the same --out-dir is refused)."""
    for *_, path in batch:
        check_new_log_path(path)


def table_rows(results: dict, published: dict | None) -> list[dict]:
    """Measured beside published: one row per (response, column) with ``ratio`` measured /
    published (``None`` where nothing is published) and ``complete`` (the run ran to its end)."""
    rows = []
    for response in RESPONSE_LABELS:
        for column, result in results.items():
            measured = result.gains[response]
            pub = published.get((response, column)) if published else None
            rows.append({"response": response, "column": column, "case": result.case,
                         "measured": measured, "published": pub,
                         "ratio": measured / pub if pub else None, "complete": result.complete})
    return rows


def claims(target: str, results: dict) -> list[dict]:
    """The published qualitative claims of a target, each ``{"claim", "holds", "detail"}``."""
    g = {c: r.gains for c, r in results.items()}
    out = []

    def claim(text, holds, detail):
        out.append({"claim": text, "holds": bool(holds), "detail": detail})

    if target == "table-5-3":
        cba = {c: g[c]["body_accel"] for c in g}
        claim("CBA: NES below the constant-stiffness active (skyhook) case",
              cba["variable-nes"] < cba["constant-active"],
              f"{cba['variable-nes']:.4g} vs {cba['constant-active']:.4g}")
        claim("CBA: NES below the variable-stiffness passive case",
              cba["variable-nes"] < cba["variable-passive"],
              f"{cba['variable-nes']:.4g} vs {cba['variable-passive']:.4g}")
        for c in ("constant-active", "variable-passive"):
            claim(f"CBA: {c} below the constant-stiffness passive case",
                  cba[c] < cba["constant-passive"], f"{cba[c]:.4g} vs {cba['constant-passive']:.4g}")
        nes, sky = results["variable-nes"], results["constant-active"]
        ratio = nes.horizontal_force_rms_n / sky.vertical_force_rms_n
        # "about" read as within half the published value either way
        claim("the NES actuator force is about 60 % of the skyhook's (30-90 %)",
              0.3 <= ratio <= 0.9, f"rms {nes.horizontal_force_rms_n:.0f} N vs {sky.vertical_force_rms_n:.0f} N "
              f"({100 * ratio:.0f} %)")
        claim("control mass travel about 7 cm (NES; 3.5-10.5 cm)", 0.035 <= nes.control_mass_travel_m <= 0.105,
              f"{100 * nes.control_mass_travel_m:.1f} cm")
        sd = {c: g[c]["suspension_deflection"] for c in g}
        claim("suspension deflection: NES above the skyhook (the comfort/travel trade-off)",
              sd["variable-nes"] > sd["constant-active"],
              f"{sd['variable-nes']:.4g} vs {sd['constant-active']:.4g} "
              f"({100 * (sd['variable-nes'] / sd['constant-active'] - 1):+.1f} %; published +2.2 %)")
        td = {c: g[c]["tire_deflection"] / g["constant-passive"]["tire_deflection"] - 1 for c in g}
        worst = max(td, key=lambda c: abs(td[c]))
        claim("tire deflection about equal in all four columns (within 10 % of constant passive)",
              abs(td[worst]) <= 0.10, f"largest {100 * td[worst]:+.1f} % ({worst}; published -4.4 %)")
    elif target == "table-5-5":
        c, v = g["constant"], g["variable"]
        claim("variable stiffness: lower CBA", v["body_accel"] < c["body_accel"],
              f"{v['body_accel']:.4g} vs {c['body_accel']:.4g} "
              f"({100 * (v['body_accel'] / c['body_accel'] - 1):+.0f} %; published -30 %)")
        change = 100 * (v["body_accel"] / c["body_accel"] - 1)
        published = 100 * (TABLE_5_5[("body_accel", "variable")] / TABLE_5_5[("body_accel", "constant")] - 1)
        claim(f"CBA change within 10 points of the published {published:.0f} %", abs(change - published) <= 10.0,
              f"{change:+.1f} % ({change - published:+.1f} points)")
        claim("variable stiffness: higher suspension travel",
              v["suspension_deflection"] > c["suspension_deflection"],
              f"{v['suspension_deflection']:.4g} vs {c['suspension_deflection']:.4g} "
              f"({100 * (v['suspension_deflection'] / c['suspension_deflection'] - 1):+.0f} %; published +12 %)")
        td = v["tire_deflection"] / c["tire_deflection"] - 1
        claim("tire deflection about equal (within 5 %)", abs(td) < 0.05, f"{100 * td:+.1f} %")
        travel = results["variable"].control_mass_travel_m
        claim("control mass travel under 15 cm", travel < 0.15, f"{100 * travel:.1f} cm")
        bang = results["variable"].extra.get("horizontal_current_bang_bang_fraction")
        if bang is not None:
            claim("the horizontal damper's current is bang-bang (at 0 or imax most of the time)",
                  bang > 0.8, f"{100 * bang:.0f} % of the record at a bound")
    elif target == "section-2-5":
        j = {c: r.performance_index for c, r in results.items()}
        best_single = min(j["damper"], j["spring"])
        best_double = min(j["sequential"], j["simultaneous"])
        claim("J(passive) > J(best single modulation)", j["passive"] > best_single,
              f"{j['passive']:.4g} > {best_single:.4g}")
        claim("J(best single modulation) > J(double modulation)", best_single > best_double,
              f"{best_single:.4g} > {best_double:.4g}")
        diff = abs(j["sequential"] / j["simultaneous"] - 1)
        claim("sequential and simultaneous within a few percent", diff < 0.05, f"{100 * diff:.1f} %")
    return out


def horizontal_bang_bang_fraction(path, imax_a: float, tolerance_a: float = 0.02) -> float | None:
    """Fraction of the analysed window's setpoints whose horizontal MR current sits within
    ``tolerance_a`` of 0 or ``imax_a`` (None without damper setpoints)."""
    with RunLog.open(path) as log:
        table = log.topic_table(STRUT_SETPOINT, ("horizontal_current_a",))
        span = log.phase_span("record")
    current = table["horizontal_current_a"]
    if span is not None:
        start_s, end_s = span
        keep = table["time_s"] >= start_s
        if end_s is not None:
            keep &= table["time_s"] <= end_s
        current = current[keep]
    current = current[np.isfinite(current)]
    if current.size == 0:
        return None
    at_bound = (np.abs(current) <= tolerance_a) | (np.abs(current - imax_a) <= tolerance_a)
    return float(np.mean(at_bound))


def reproduce_vehicle(target: str, configs, *, out_dir: str | Path | None = None, fmt: str = "text",
                      workers: int | None = None, scheduler: str | None = None) -> int:
    """``rig reproduce table-5-3 | table-5-5 | section-2-5``: run the target, print the comparison.

    Parameters
    ----------
    target : str
        A key of :data:`VEHICLE_TARGETS`.
    configs : sequence of RigConfig
        The resolved config of each of the target's runs, in order (:func:`run_vehicle_target`).
    out_dir, fmt, workers, scheduler
        As for :func:`reproduce_table_4_1`.

    Returns
    -------
    int
        The exit code: 0 when every run completed, 1 when one did not (its row is marked
        ``complete`` no, and a line ``rig: error: run COLUMN did not complete: REASON`` per run
        goes to stderr after the table).
    """
    published = {"table-5-3": TABLE_5_3, "table-5-5": TABLE_5_5}.get(target)
    results, simulated_s, wall_s, out_dir = run_vehicle_target(target, configs, out_dir, workers, scheduler)
    print_table(target, results, published, simulated_s, wall_s, out_dir, fmt, _wall_label(workers, scheduler))
    return exit_code_of_runs(results)


def run_outcome(path: str | Path, case: str) -> SimpleNamespace:
    """How a run's log says it ended, for :func:`exit_code_of_runs`: ``file``, ``case``,
    ``complete``, ``stop_reason`` (:func:`rig.analysis.logs.run_completion`)."""
    with RunLog.open(path) as log:
        complete, stop_reason = run_completion(log)
    return SimpleNamespace(file=str(path), case=case, complete=complete, stop_reason=stop_reason)


def exit_code_of_runs(results: Mapping) -> int:
    """A reproduction's exit code: 0 when every run completed, else 1 with a line per run that
    did not on stderr (``rig: error: run NAME (CASE) did not complete: REASON ...``).

    Parameters
    ----------
    results : mapping
        ``{name: result}``, each with ``case``, ``complete``, ``stop_reason`` and ``file``
        (:class:`rig.analysis.rig_tests.RunResult`, :class:`rig.analysis.road_tests.RoadResult`).
    """
    incomplete = {c: r for c, r in results.items() if not r.complete}
    for column, r in incomplete.items():
        print(f"rig: error: run {column} ({r.case}) did not complete: {r.stop_reason}; its figures are not "
              f"the target's (log {r.file})", file=sys.stderr)
    return 1 if incomplete else 0


def print_table(target: str, results: dict, published: dict | None, simulated_s: float, wall_s: float,
                out_dir: Path, fmt: str, wall_label: str) -> None:
    """Print a full-scale target's comparison (:func:`reproduce_vehicle`) in ``fmt``."""
    if target in CHAPTER5_TARGETS:
        print(chapter5_report(target, results, fmt), end="")
        if fmt in ("text", "markdown"):
            print(f"\n{simulated_s:.1f} s simulated in {wall_s:.1f} s wall ({wall_label}); logs in {out_dir}/")
        return
    if target == "table-5-5":
        result = results["variable"]
        with RunLog.open(result.file) as log:   # the imax of the plant the run had
            plant = yaml.safe_load(log.config_yaml)["sim"]["plant"]
        result.extra["horizontal_current_bang_bang_fraction"] = horizontal_bang_bang_fraction(
            result.file, imax_a=load_vehicle_params(plant).mr_max_current_a)
    rows = table_rows(results, published)
    found = claims(target, results)
    if fmt == "json":
        print(json.dumps(json_ready({"target": target, "rows": rows, "claims": found,
                                     "runs": {c: r.to_dict() for c, r in results.items()},
                                     "simulated_s": simulated_s, "wall_s": wall_s}),
                         indent=2, allow_nan=False))
        return
    if fmt == "csv":
        columns = ["response", "column", "case", "measured", "published", "ratio", "complete"]
        print(csv_table(columns, [[r[k] for k in columns] for r in rows]), end="")
        return
    md = fmt == "markdown"
    header = ["Response", "Column", "Case", "Measured", "Published", "Ratio", "Complete"]
    body = [[RESPONSE_LABELS[r["response"]], r["column"], r["case"], f"{r['measured']:.4f}",
             "-" if r["published"] is None else f"{r['published']:.4f}",
             "-" if r["ratio"] is None else f"{r['ratio']:.3f}", "yes" if r["complete"] else "no"] for r in rows]
    if target == "section-2-5":
        header = ["Column", "Case", "J (m^2/s^3)", "peak zs'' (m/s^2)", "rms zs''", "peak zs-zu (m)",
                  "rms zs-zu", "peak zu-zr (m)", "rms zu-zr", "Complete"]
        body = [[c, r.case, f"{r.performance_index:.4g}"] + [
            f"{getattr(r, k)[resp]:.4g}" for resp in RESPONSE_LABELS for k in ("peak", "rms")]
            + ["yes" if r.complete else "no"] for c, r in results.items()]
    print(_render(header, body, md))
    print()
    for c in found:
        print(f"{'yes' if c['holds'] else 'NO '}  {c['claim']}: {c['detail']}")
    print(f"\n{simulated_s:.1f} s simulated in {wall_s:.1f} s wall ({wall_label}); logs in {out_dir}/")


def _render(header, body, markdown: bool) -> str:
    return render_table(header, body, "markdown" if markdown else "text").rstrip("\n")
