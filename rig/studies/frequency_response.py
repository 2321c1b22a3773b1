"""Frequency-response sweeps on the simulated vehicle models: ``rig sweep``.

One point of a sweep is one ``road_sine`` run (:mod:`rig.run.experiments`) of a case at one road
frequency, on the full engine (CAN, DAQ, supervisor, recorder), analysed with
:func:`rig.analysis.road_tests.analyze_road_run` into the variance gains of equation (4-84) for body
acceleration, suspension deflection and tire deflection. :mod:`rig.studies.sweep` runs the points in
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
    from rig.analysis.road_tests import analyze_road_run
    from rig.run.runner import run_experiment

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


def point_config(point, config_yaml: str):
    """The resolved config of one sweep point: the sweep's, with the point's road frequency,
    amplitude, cycles and seed (validated like any config).

    Raises
    ------
    RigConfigError
        A point value out of the config's range (e.g. a frequency above 200 Hz).
    """
    from rig.config import merge, parse_config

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
    import hashlib
    import json

    digest = hashlib.sha256((config_yaml + json.dumps(parameters, sort_keys=True)).encode()).hexdigest()
    return f"sweep-cache-{digest[:12]}.jsonl"


def cmd_sweep(args) -> int:
    """``rig sweep``: run the points, write ``STEM.csv``, ``STEM.json`` and ``STEM.png``."""
    import functools
    import sys

    from rig.run.cases import case_names
    from rig.cli.main import _config_from_args, parse_parameters
    from rig.errors import BackendUnavailable, RigConfigError
    from rig.files import make_folder
    from rig.studies.sweep import (check_parallel_flags, is_plain_stem, make_points, parse_frequency_spec, run_sweep,
                           write_sweep_outputs)

    cases = list(dict.fromkeys(c.strip() for c in args.case.split(",") if c.strip()))  # each once
    if not cases:
        raise RigConfigError("--case needs at least one case name (comma-separated to compare)")
    unknown = [c for c in cases if c not in case_names()]
    if unknown:
        raise BackendUnavailable(f"unknown case(s) {unknown}; available: {', '.join(case_names())}")
    try:
        frequencies_hz = parse_frequency_spec(args.freq_hz)
    except ValueError as err:
        raise RigConfigError(f"--freq-hz: {err}") from None
    check_parallel_flags(args.workers, args.scheduler)
    args.test = None
    config = _config_from_args(args)
    if config.backend != "sim":
        raise RigConfigError("rig sweep runs on the simulated backend (backend: sim)")
    if config.sim.model == "rig":
        raise RigConfigError("rig sweep plays a sine road: it needs a vehicle model "
                             "(--model full_scale or two_dof)")
    road = config.tests.road_sine
    amplitude_m = road.amplitude_m if args.amplitude is None else args.amplitude
    cycles = road.cycles if args.cycles is None else args.cycles
    if not (0 < amplitude_m <= 0.2):
        raise RigConfigError(f"--amplitude must be in (0, 0.2] m, got {amplitude_m}")
    if cycles < 1:
        raise RigConfigError(f"--cycles must be >= 1, got {cycles}")
    stem = args.stem or f"sweep-{'-'.join(cases)}"
    if not is_plain_stem(stem):
        raise RigConfigError(f"--stem must be a plain file name stem (no folder), got {stem!r}")
    points = make_points(cases, frequencies_hz, amplitude_m=amplitude_m, cycles=cycles,
                         base_seed=config.sim.seed)
    parameters = parse_parameters(args.param)
    config_yaml = config.to_yaml()
    # every input error before the first point runs: the extreme points' configs, each law on the model
    from rig.run.runner import prepare_run

    lowest = point_config(points[0], config_yaml)
    point_config(points[-1], config_yaml)
    for case in cases:
        prepare_run(lowest, "road_sine", case, parameters)
    out_dir = make_folder(args.out_dir, "the sweep's output folder")
    keep = str(make_folder(out_dir / "runs", "the sweep's log folder")) if args.keep_logs else None
    point_function = functools.partial(run_sweep_point, config_yaml=config_yaml,
                                       parameters=parameters, keep_logs_dir=keep)
    results = run_sweep(points, point_function, out_dir=out_dir, workers=args.workers,
                        scheduler=args.scheduler, progress=not args.quiet,
                        cache_name=cache_name(config_yaml, parameters),
                        description=f"sweep {','.join(cases)}")
    paths = write_sweep_outputs(results, out_dir, stem,
                                title=f"{config.sim.model}: {', '.join(cases)} (A = {amplitude_m:g} m)")
    for path in paths.values():
        print(path)
    failed = sum(1 for r in results if r.get("status") != "ok")
    if failed:
        print(f"rig: error: {failed} of {len(results)} points failed (see {paths.get('csv')})",
              file=sys.stderr)
        return 1
    return 0


def add_sweep_parser(sub) -> None:
    """The ``rig sweep`` subcommand."""
    p = sub.add_parser("sweep", help="frequency response (variance gains, equation 4-84) of one or "
                       "more cases on a vehicle model, in parallel")
    p.add_argument("--case", required=True, metavar="NAME[,NAME...]",
                   help="control case(s); several, comma-separated, share one figure")
    p.add_argument("--freq-hz", required=True, metavar="START:STOP:COUNT",
                   help="road frequencies, Hz, linearly spaced (START:STOP:COUNT:log for log spacing)")
    p.add_argument("--amplitude", type=float, metavar="M", help="road amplitude, m (default from config)")
    p.add_argument("--cycles", type=int, metavar="N",
                   help="whole cycles analysed per point (default from config; tests.road_sine.settle_cycles run before)")
    p.add_argument("--model", choices=("full_scale", "two_dof"), help="vehicle model (default from config)")
    from rig.config import FORCE_ELEMENTS

    p.add_argument("--force-elements", choices=tuple(FORCE_ELEMENTS),
                   help="full_scale model: the strut's force elements")
    p.add_argument("--param", action="append", metavar="NAME=VALUE", help="a parameter of the law (repeatable)")
    p.add_argument("--seed", type=int, metavar="N", help="base seed (each point derives its own)")
    p.add_argument("--config", metavar="FILE", help="YAML file overriding the default config")
    p.add_argument("--workers", type=int, metavar="N",
                   help="local worker processes (default: one per core; 1 = serial, no Dask)")
    p.add_argument("--scheduler", metavar="tcp://HOST:PORT", help="run on this Dask cluster")
    p.add_argument("--out-dir", default="sweeps", metavar="DIR",
                   help="outputs and the resumption cache (default sweeps/); a rerun skips computed points")
    p.add_argument("--stem", metavar="NAME", help="output file stem (default sweep-CASES)")
    p.add_argument("--keep-logs", action="store_true", help="keep every point's run log in DIR/runs/")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_sweep)
