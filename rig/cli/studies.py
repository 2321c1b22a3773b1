"""``rig reproduce``, ``rig sweep`` and ``rig fit``: the studies' flags made into configs (``rig bench`` is
:func:`rig.studies.bench.add_bench_parser`: it takes no config)."""

from __future__ import annotations

import argparse
import json
import sys
import textwrap

from rig.cli.args import EXIT_FAILED, EXIT_OK, config_from_args, parse_parameters
from rig.config import FORCE_ELEMENTS
from rig.errors import RigConfigError, UnknownName
from rig.run.cases import case_names, unknown_cases
from rig.studies.frequency_response import frequency_sweep
from rig.studies.logfit import check_out, fit_logs, render_text, write_params
from rig.studies.reproduce import (DROP_FIT_PATH, VEHICLE_TARGETS, reproduce_drive_what_if,
                                   reproduce_table_4_1, reproduce_vehicle)
from rig.studies.sweep import check_parallel_flags, parse_frequency_spec
from rig.studies.torque_sweep import torque_sweep

REPRODUCE_TARGETS = ("table-4-1", "drive-what-if", *VEHICLE_TARGETS)
#: One line of ``rig reproduce --help`` per target.
TARGET_HELP = {
    "table-4-1": "Table 4-1 on the simulated rig: sine and drop, fixed and passive, beside the published values",
    "drive-what-if": "Table 4-1's sine test under each road-generator drive of the what-if study",
    "table-5-3": "section 5.2.4: 40 mph over a 10 cm bump, passive, hydraulic skyhook and NES (full-scale model)",
    "table-5-5": "section 5.3.4: the bump with MR dampers, constant and variable stiffness (full-scale model)",
    "section-2-5": "section 2.5.1: a speed hump, passive and the optimal semi-active laws (two-DOF model)",
    "nes-gains": "chapter 5: the NES law over a grid of its gains beside the skyhook; the gains the criterion "
                 "picks (least CBA, control mass travel <= 7 cm, force rms <= the skyhook's)",
    "mr-nes-gains": "chapter 5: the MR-NES law over a grid of k1, alpha1 beside the constant-stiffness MR "
                    "skyhook; the gains the criterion picks (least CBA, control mass travel < 15 cm, "
                    "suspension deflection rise <= CBA fall, tire within 5 %)",
    "bump-length": "chapter 5: LES and NES over 2, 4, 8 and 16 m bumps, the control mass's signed excursion",
}


def cmd_reproduce(args) -> int:
    """``rig reproduce TARGET``: the config of each run from the flags, then the study."""
    options = {"out_dir": args.out_dir, "fmt": args.format, "workers": args.workers,
               "scheduler": args.scheduler}
    if args.repeats is not None and args.target != "table-4-1":
        raise RigConfigError(f"--repeats applies to table-4-1 only, not to {args.target}")
    if (args.validation or args.parameter_set) and args.target != "table-4-1":
        raise RigConfigError(f"--validation applies to table-4-1 only, not to {args.target}")
    if args.parameter_set and not args.validation:
        raise RigConfigError("--parameter-set needs --validation")
    if args.target in VEHICLE_TARGETS:
        model, _, runs = VEHICLE_TARGETS[args.target]
        configs = [config_from_args(args, model=model, force_elements=run.force_elements) for run in runs]
        return reproduce_vehicle(args.target, configs, **options)
    if args.target == "drive-what-if":
        return reproduce_drive_what_if(config_from_args(args), **options)
    repeats = 1 if args.repeats is None else args.repeats
    validation = (args.parameter_set or DROP_FIT_PATH) if args.validation else None
    return reproduce_table_4_1(config_from_args(args), repeats=repeats, validation=validation, **options)


def cmd_sweep(args) -> int:
    """``rig sweep``: run the points, write ``STEM.csv``, ``STEM.json`` and ``STEM.png``."""
    cases = list(dict.fromkeys(c.strip() for c in args.case.split(",") if c.strip()))  # each once
    if not cases:
        raise RigConfigError("--case needs at least one case name (comma-separated to compare)")
    unknown = unknown_cases(cases)
    if unknown:
        raise UnknownName(f"unknown case(s) {unknown}; available: {', '.join(case_names())}")
    if (args.freq_hz is None) == (args.torque_nm is None):
        raise RigConfigError("rig sweep needs one of --freq-hz (a vehicle model) or --torque-nm (the rig)")
    check_parallel_flags(args.workers, args.scheduler)
    lab_rig = False
    if args.torque_nm is not None:
        results, paths, lab_rig = _torque_sweep(args, cases)
    else:
        if args.reset_faults:
            raise RigConfigError("--reset-faults applies to --torque-nm on the lab rig (backend hardware)")
        if args.duration is not None:
            raise RigConfigError("--duration applies to --torque-nm (the rig's sine test); use --cycles with --freq-hz")
        try:
            frequencies_hz = parse_frequency_spec(args.freq_hz)
        except ValueError as err:
            raise RigConfigError(f"--freq-hz: {err}") from None
        config = config_from_args(args)
        results, paths = frequency_sweep(
            config, cases, frequencies_hz, amplitude_m=args.amplitude, cycles=args.cycles,
            parameters=parse_parameters(args.param), out_dir=args.out_dir, stem=args.stem,
            keep_logs=args.keep_logs, workers=args.workers, scheduler=args.scheduler, progress=not args.quiet)
    for path in paths.values():
        print(path)
    failed = sum(1 for r in results if r.get("status") != "ok")
    total = results.summary.total if hasattr(results, "summary") else len(results)
    if failed:
        if lab_rig:  # the stop's own message, with what the operator must do, as rig run prints it
            for r in results:
                if r.get("status") != "ok":
                    print(f"rig: error: the point {r['case']} at {r['torque_nm']:g} N m failed: {r.get('error')}",
                          file=sys.stderr)
        not_run = total - len(results)
        rest = f"; {not_run} not run after it (the lab rig stops at a failed point)" if not_run else ""
        print(f"rig: error: {failed} of {total} points failed (see {paths.get('csv')}){rest}",
              file=sys.stderr)
        return EXIT_FAILED
    return EXIT_OK


def _torque_sweep(args, cases):
    """``rig sweep --torque-nm``: the sine test at each torque on the rig (rig.studies.torque_sweep)."""
    used = [flag for flag, value in (("--amplitude", args.amplitude), ("--cycles", args.cycles),
                                     ("--model", args.model), ("--force-elements", args.force_elements))
            if value is not None]
    if used:
        raise RigConfigError(f"{', '.join(used)} applies to --freq-hz (a vehicle model), not to --torque-nm (the rig)")
    try:
        torques_nm = parse_frequency_spec(args.torque_nm, what="torque", unit="N m")
    except ValueError as err:
        raise RigConfigError(f"--torque-nm: {err}") from None
    config = config_from_args(args, test="sine")  # --duration: tests.sine
    results, paths = torque_sweep(config, cases, torques_nm, parameters=parse_parameters(args.param),
                                  out_dir=args.out_dir, stem=args.stem, keep_logs=args.keep_logs,
                                  workers=args.workers, scheduler=args.scheduler, progress=not args.quiet,
                                  reset_faults=args.reset_faults)
    return results, paths, config.backend == "hardware"


def add_reproduce_parser(sub) -> None:
    """Add ``rig reproduce``."""
    targets = "\n".join(textwrap.fill(TARGET_HELP[name], 78, initial_indent=f"  {name:<14} ", subsequent_indent=" " * 17,
                                       break_on_hyphens=False) for name in REPRODUCE_TARGETS)
    repro = sub.add_parser("reproduce", help="reproduce a published table on the simulated rig",
                           formatter_class=argparse.RawDescriptionHelpFormatter,
                           epilog=f"targets:\n{targets}")
    repro.add_argument("target", choices=REPRODUCE_TARGETS, help="what to reproduce (targets: below)")
    repro.add_argument("--seed", type=int, metavar="N", help="seed of the simulated rig's noise")
    repro.add_argument("--config", metavar="FILE", help="YAML file overriding the default config")
    repro.add_argument("--out-dir", metavar="DIR", help="where the run logs go (default runs/...)")
    repro.add_argument("--format", choices=("text", "markdown", "csv", "json"), default="text")
    repro.add_argument("--workers", type=int, metavar="N",
                       help="runs in parallel on N local worker processes (default: one per core; 1 = serial)")
    repro.add_argument("--scheduler", metavar="tcp://HOST:PORT", help="run on this Dask cluster")
    repro.add_argument("--repeats", type=int, metavar="N",
                       help="table-4-1: run each cell N times with the seeds SEED, SEED+1, ... and "
                       "print the spread (default 1)")
    repro.add_argument("--validation", action="store_true",
                       help="table-4-1: run with the drop-only fit's parameters "
                       f"(sim_backend/{DROP_FIT_PATH.name}) and print the sinusoidal cells as a "
                       "prediction beside the published values")
    repro.add_argument("--parameter-set", metavar="FILE",
                       help="with --validation: another parameter set of python -m rig.fit --write-to")
    repro.set_defaults(func=cmd_reproduce)


def add_sweep_parser(sub) -> None:
    """Add ``rig sweep``."""
    p = sub.add_parser("sweep", help="frequency response of one or more cases: variance gains (equation "
                       "4-84) on a vehicle model (--freq-hz), or rms gains and transmissibility on the rig "
                       "at several motor torques (--torque-nm); in parallel, except on the lab rig "
                       "(backend hardware: one point after another)")
    p.add_argument("--case", required=True, metavar="NAME[,NAME...]",
                   help="control case(s); several, comma-separated, share one figure")
    p.add_argument("--freq-hz", metavar="START:STOP:COUNT",
                   help="road frequencies, Hz, linearly spaced (START:STOP:COUNT:log for log spacing) "
                   "of a vehicle model's road_sine test")
    p.add_argument("--torque-nm", metavar="START:STOP:COUNT",
                   help="the rig instead: motor torques, N m, of a sine test each (plotted against the "
                   "crank frequency each settles at); simulated rig or lab rig (backend hardware: serial)")
    p.add_argument("--duration", type=float, metavar="S",
                   help="--torque-nm: analysed excitation per point, s (default tests.sine.duration_s)")
    p.add_argument("--amplitude", type=float, metavar="M", help="road amplitude, m (default from config)")
    p.add_argument("--cycles", type=int, metavar="N",
                   help="whole cycles analysed per point (default from config; tests.road_sine.settle_cycles run before)")
    p.add_argument("--model", choices=("full_scale", "two_dof"), help="vehicle model (default from config)")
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
    p.add_argument("--stem", metavar="NAME", help="output file stem (default sweep-CASES; with --torque-nm torque-sweep-CASES), "
                   "CASES the case names joined by '-'")
    p.add_argument("--keep-logs", action="store_true", help="keep every point's run log in DIR/runs/")
    p.add_argument("--reset-faults", action="store_true",
                   help="--torque-nm on the lab rig: clear the safety fault latched by an earlier run and "
                   "let a CANopen road motor's drive fault be reset at the first point (as rig run --reset-faults)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_sweep)


def cmd_fit(args) -> int:
    """``rig fit LOG.mcap ... --free NAME[,NAME...]``: fit, print the table, write ``--out``."""
    free = [n.strip() for n in args.free.split(",") if n.strip()]
    check_out(args.out, args.force)  # before minutes of simulation, not after
    result = fit_logs(args.logs, free, config_path=args.config, workers=args.workers,
                      max_evaluations=args.max_evaluations)
    if args.out is not None:
        write_params(result, args.out, force=args.force)
    for warning in result.warnings:
        print(f"rig: warning: {warning}", file=sys.stderr)
    if args.format == "json":
        print(json.dumps({**result.to_dict(), "out": args.out}, indent=2, allow_nan=False, default=str))
    else:
        print(render_text(result))
        if args.out is not None:
            print(f"wrote {args.out} (use it as --config, or its sim.plant in a config)")
    return EXIT_OK


def add_fit_parser(sub) -> None:
    """Add ``rig fit``."""
    p = sub.add_parser("fit", help="fit the simulated rig's parameters to sine and drop run logs "
                       "(a lab's own), with 95 %% confidence intervals")
    p.add_argument("logs", nargs="+", metavar="LOG.mcap", help="sine and drop run logs; repeats of a test give its spread")
    p.add_argument("--free", required=True, metavar="NAME[,NAME...]",
                   help="parameters to fit (those with bounds in sim_backend/rig_params.yaml)")
    p.add_argument("--out", metavar="PARAMS.yaml", help="write the fitted values as a config layer (sim.plant) "
                   "with their provenance")
    p.add_argument("--force", action="store_true", help="overwrite an existing --out")
    p.add_argument("--workers", type=int, metavar="N",
                   help="local worker processes for the simulated runs (default: one per core; 1 = serial)")
    p.add_argument("--config", metavar="FILE", help="the simulated rig's config to start from (sim.plant: start "
                   "values, sim.seed: the simulations' seed)")
    p.add_argument("--max-evaluations", type=int, default=60, metavar="N",
                   help="the optimiser's budget of evaluations (default 60)")
    p.add_argument("--format", choices=("text", "json"), default="text")
    p.set_defaults(func=cmd_fit)
