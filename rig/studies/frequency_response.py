"""Frequency-response sweeps on the simulated vehicle models: ``rig sweep``.

One point of a sweep is one ``road_sine`` run (:mod:`rig.run.experiments`) of a case at one road
frequency, on the full engine (CAN, DAQ, supervisor, recorder), analysed with
:func:`rig.analysis.road_tests.analyze_road_run` into the variance gains of equation (4-84) for body
acceleration, suspension deflection and tire deflection. :mod:`rig.studies.sweep` runs the points in
parallel (every core, or a Dask cluster), caches them for resumption and writes the curves;
the ``rig sweep`` command itself (its flags, its checks of the input) is :mod:`rig.cli.studies`.
"""

from __future__ import annotations

import functools
import hashlib
import json
import tempfile
from pathlib import Path

import yaml

from rig.analysis.road_tests import analyze_road_run
from rig.config import RigConfig, merge, parse_config
from rig.errors import RigConfigError
from rig.files import make_folder
from rig.run.runner import prepare_run, run_experiment
from rig.studies.sweep import SweepResults, is_plain_stem, make_points, run_sweep, write_sweep_outputs


def run_sweep_point(point, *, config_yaml: str, parameters: dict | None = None,
                    keep_logs_dir: str | None = None) -> dict[str, float]:
    """Run one point of a sweep and return its variance gains.

    Module level (and picklable with its keywords through ``functools.partial``) so that Dask
    workers can run it.

    Parameters
    ----------
    point : rig.studies.sweep.SweepPoint
        Case, frequency (Hz), amplitude (m), cycles and seed of the point.
    config_yaml : str
        The resolved config of the sweep (:meth:`rig.config.RigConfig.to_yaml`), with the
        vehicle model; the point's road frequency, amplitude, cycles and seed override it.
    parameters : dict, optional
        Parameters of the control law.
    keep_logs_dir : str, optional
        Keep each point's run log there (default: a temporary file, deleted after analysis).

    Returns
    -------
    dict of str to float
        ``body_accel`` (1/s^2), ``suspension_deflection``, ``tire_deflection`` (variance gains),
        and the point's ``control_mass_travel_m`` (m).
    """
    config = point_config(point, config_yaml)
    if keep_logs_dir is not None:
        path = Path(keep_logs_dir) / f"{point.key}.mcap"
        path.unlink(missing_ok=True)  # this point's own earlier log (a failed try, another set-up)
        report = run_experiment(config, "road_sine", point.case, path, controller_parameters=parameters)
        result = analyze_road_run(report.path)
    else:
        with tempfile.TemporaryDirectory(prefix="rig-sweep-") as tmp:
            report = run_experiment(config, "road_sine", point.case, Path(tmp) / "point.mcap",
                                    controller_parameters=parameters)
            result = analyze_road_run(report.path)
    return {**result.gains, "control_mass_travel_m": result.control_mass_travel_m}


def point_config(point, config_yaml: str) -> RigConfig:
    """The resolved config of one sweep point: the sweep's, with the point's road frequency,
    amplitude, cycles and seed (validated like any config).

    Raises
    ------
    RigConfigError
        A point value out of the config's range (e.g. a frequency above 200 Hz).
    """
    data = merge(yaml.safe_load(config_yaml), {
        "sim": {"seed": int(point.seed)},
        "tests": {"road_sine": {"frequency_hz": float(point.frequency_hz),
                                "amplitude_m": float(point.amplitude_m), "cycles": int(point.cycles)}},
    })
    return parse_config(data, "the sweep's points")


def cache_name(config_yaml: str, parameters: dict) -> str:
    """The resumption cache of a sweep set-up: ``sweep-cache-<digest>.jsonl``, the digest (12 hex
    digits of SHA-256) over the resolved config (model, force elements, plant, sensors, ...) and
    the law's parameters, so that a rerun in the same folder with another set-up never takes the
    other's points for its own."""
    digest = hashlib.sha256((config_yaml + json.dumps(parameters, sort_keys=True)).encode()).hexdigest()
    return f"sweep-cache-{digest[:12]}.jsonl"


def frequency_sweep(config: RigConfig, cases: list[str], frequencies_hz, *, amplitude_m: float | None = None,
                    cycles: int | None = None, parameters: dict | None = None, out_dir: str | Path = "sweeps",
                    stem: str | None = None, keep_logs: bool = False, workers: int | None = None,
                    scheduler: str | None = None, progress: bool = True) -> tuple[SweepResults, dict[str, Path]]:
    """Run a frequency sweep of one or more cases on a vehicle model and write its outputs.

    Every input error is raised before the first point runs (the extreme points' configs, each
    law on the model) and before any folder is made.

    Parameters
    ----------
    config : RigConfig
        The resolved config of the sweep (backend ``sim``, ``sim.model`` a vehicle model); its
        seed is the base seed of the points.
    cases : list of str
        The registered cases compared, each once.
    frequencies_hz : array of float
        Road frequencies, Hz.
    amplitude_m : float, optional
        Road amplitude, m (default ``tests.road_sine.amplitude_m``).
    cycles : int, optional
        Whole cycles analysed per point (default ``tests.road_sine.cycles``).
    parameters : dict, optional
        Parameters of the laws.
    out_dir : str or Path
        Outputs and the resumption cache (a rerun skips computed points).
    stem : str, optional
        Output file stem (default ``sweep-<cases>``).
    keep_logs : bool
        Keep every point's run log in ``out_dir/runs/``.
    workers, scheduler
        Local worker processes, or a Dask scheduler address (:func:`rig.studies.sweep.run_sweep`).
    progress : bool
        Show a progress bar.

    Returns
    -------
    (SweepResults, dict of str to Path)
        The points' results and the files written (``csv``, ``json``, ``png``).

    Raises
    ------
    RigConfigError
        The config or a value does not fit a sweep.
    """
    parameters = dict(parameters or {})
    if config.backend != "sim":
        raise RigConfigError("rig sweep runs on the simulated backend (backend: sim)")
    if config.sim.model == "rig":
        raise RigConfigError("rig sweep plays a sine road: it needs a vehicle model "
                             "(--model full_scale or two_dof)")
    road = config.tests.road_sine
    amplitude_m = road.amplitude_m if amplitude_m is None else amplitude_m
    cycles = road.cycles if cycles is None else cycles
    if not (0 < amplitude_m <= 0.2):
        raise RigConfigError(f"--amplitude must be in (0, 0.2] m, got {amplitude_m}")
    if cycles < 1:
        raise RigConfigError(f"--cycles must be >= 1, got {cycles}")
    stem = stem or f"sweep-{'-'.join(cases)}"
    if not is_plain_stem(stem):
        raise RigConfigError(f"--stem must be a plain file name stem (no folder), got {stem!r}")
    points = make_points(cases, frequencies_hz, amplitude_m=amplitude_m, cycles=cycles,
                         base_seed=config.sim.seed)
    config_yaml = config.to_yaml()
    # every input error before the first point runs: the extreme points' configs, each law on the model
    lowest = point_config(points[0], config_yaml)
    point_config(points[-1], config_yaml)
    for case in cases:
        prepare_run(lowest, "road_sine", case, parameters)
    out_dir = make_folder(out_dir, "the sweep's output folder")
    keep = str(make_folder(out_dir / "runs", "the sweep's log folder")) if keep_logs else None
    point_function = functools.partial(run_sweep_point, config_yaml=config_yaml,
                                       parameters=parameters, keep_logs_dir=keep)
    results = run_sweep(points, point_function, out_dir=out_dir, workers=workers,
                        scheduler=scheduler, progress=progress,
                        cache_name=cache_name(config_yaml, parameters),
                        description=f"sweep {','.join(cases)}")
    paths = write_sweep_outputs(results, out_dir, stem,
                                title=f"{config.sim.model}: {', '.join(cases)} (A = {amplitude_m:g} m)")
    return results, paths
