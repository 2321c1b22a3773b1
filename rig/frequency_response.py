"""Frequency-response sweeps on the simulated vehicle models: ``rig sweep``.

One point of a sweep is one ``road_sine`` run (:mod:`rig.experiments`) of a case at one road
frequency, on the full engine (CAN, DAQ, supervisor, recorder), analysed with
:func:`rig.road_analysis.analyze_road_run` into the variance gains of equation (4-84) for body
acceleration, suspension deflection and tire deflection. :mod:`rig.sweep` runs the points in
parallel (every core, or a Dask cluster), caches them for resumption and writes the curves.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import yaml


def run_sweep_point(point, *, config_yaml: str, parameters: dict | None = None,
                    keep_logs_dir: str | None = None) -> dict[str, float]:
    """Run one point of a sweep and return its variance gains.

    Module level (and picklable with its keywords through ``functools.partial``) so that Dask
    workers can run it.

    Parameters
    ----------
    point : rig.sweep.SweepPoint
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
    from rig.config import merge, parse_config
    from rig.road_analysis import analyze_road_run
    from rig.runner import run_experiment

    data = merge(yaml.safe_load(config_yaml), {
        "sim": {"seed": int(point.seed)},
        "tests": {"road_sine": {"frequency_hz": float(point.frequency_hz),
                                "amplitude_m": float(point.amplitude_m), "cycles": int(point.cycles)}},
    })
    config = parse_config(data, "sweep config")
    if keep_logs_dir is not None:
        path = Path(keep_logs_dir) / f"{point.key}.mcap"
        report = run_experiment(config, "road_sine", point.case, path, controller_parameters=parameters)
        result = analyze_road_run(report.path)
    else:
        with tempfile.TemporaryDirectory(prefix="rig-sweep-") as tmp:
            report = run_experiment(config, "road_sine", point.case, Path(tmp) / "point.mcap",
                                    controller_parameters=parameters)
            result = analyze_road_run(report.path)
    return {**result.gains, "control_mass_travel_m": result.control_mass_travel_m}
