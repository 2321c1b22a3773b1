"""The ``rig`` command line. See ``rig --help`` and README.md.

Every expected failure (a :class:`rig.errors.RigError`, a bad argument, a missing file) ends in
one line on stderr, ``rig: error: ...``, and a non-zero exit code: 2 for usage and input errors,
1 for a run that failed (a device went stale or faulted), 130 for a run the operator
interrupted. No tracebacks: set ``RIG_DEBUG=1`` to see them.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
import signal
import sys
import threading
import time

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors."""

    def error(self, message):  # noqa: D401 - argparse's hook
        self.exit(EXIT_USAGE, f"rig: error: {message} (see '{self.prog} --help')\n")


class Progress:
    """A one-line progress display on stderr for runs longer than a second: a subscriber of the
    run (:mod:`rig.run.subscribers`), told about every simulated second.

    Redraws in place on a terminal; elsewhere (logs, CI) prints nothing.
    """

    def __init__(self, label: str, stream=None):
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = hasattr(self.stream, "isatty") and self.stream.isatty()
        self._wall0 = time.perf_counter()
        self._drawn = False

    def on_progress(self, simulated_s: float, total_s: float) -> None:
        wall = time.perf_counter() - self._wall0
        if not self.enabled or wall < 1.0:
            return
        ratio = simulated_s / wall if wall > 0 else 0.0
        pct = 100.0 * simulated_s / total_s if total_s else 100.0
        self.stream.write(f"\r{self.label}: {simulated_s:6.1f}/{total_s:.1f} s ({pct:3.0f} %), "
                          f"{ratio:4.1f}x real time ")
        self.stream.flush()
        self._drawn = True

    def done(self) -> None:
        if self._drawn:
            self.stream.write("\r\033[K")
            self.stream.flush()


#: Test-specific flags: flag attribute -> (tests it applies to, key under tests.<test>).
_TEST_FLAGS = {
    "torque": (("sine",), "torque_nm"),
    "height": (("drop", "bump", "hump"), "height_m"),
    "speed": (("bump", "hump"), "speed_mps"),
    "length": (("bump",), "length_m"),
    "frequency": (("road_sine",), "frequency_hz"),
    "amplitude": (("road_sine",), "amplitude_m"),
    "cycles": (("road_sine",), "cycles"),
}
_DURATION_KEY = {"sine": "duration_s", "drop": "record_s", "bump": "record_s", "hump": "record_s"}


def parse_parameters(items) -> dict[str, float]:
    """``--param NAME=VALUE`` flags as a dict of floats (one-line error on a bad one)."""
    from rig.errors import RigConfigError

    out = {}
    for item in items or ():
        name, sep, value = item.partition("=")
        try:
            if not sep or not name:
                raise ValueError
            out[name.strip()] = float(value)
        except ValueError:
            raise RigConfigError(f"--param {item!r}: expected NAME=NUMBER, e.g. "
                                 "skyhook_damping_n_s_per_m=2500") from None
    return out


def _config_from_args(args):
    from rig.config import load_config
    from rig.errors import RigConfigError

    overrides: dict = {}
    flags: dict[str, str] = {}  # key path -> the flag that set it, for the error message

    def put(section: str, key: str, value, flag: str) -> None:
        overrides.setdefault(section, {})[key] = value
        flags[f"{section}.{key}"] = flag

    if getattr(args, "seed", None) is not None:
        put("sim", "seed", args.seed, "--seed")
    if getattr(args, "realtime", False):
        put("sim", "realtime", True, "--realtime")
    if getattr(args, "model", None) is not None:
        put("sim", "model", args.model, "--model")
    if getattr(args, "force_elements", None) is not None:
        put("sim", "force_elements", args.force_elements, "--force-elements")
    test = getattr(args, "test", None)
    if test is not None:
        values = {}
        for flag, (flag_tests, key) in _TEST_FLAGS.items():
            value = getattr(args, flag, None)
            if value is None:
                continue
            if test not in flag_tests:
                raise RigConfigError(f"--{flag} applies to the {' and '.join(flag_tests)} test"
                                     f"{'s' if len(flag_tests) > 1 else ''}, not to {test}")
            values[key] = value
            flags[f"tests.{test}.{key}"] = f"--{flag.replace('_', '-')}"
        if args.duration is not None:
            if test not in _DURATION_KEY:
                raise RigConfigError(f"--duration does not apply to {test} (use --cycles)")
            values[_DURATION_KEY[test]] = args.duration
            flags[f"tests.{test}.{_DURATION_KEY[test]}"] = "--duration"
        if values:
            overrides["tests"] = {test: values}
    try:
        return load_config(args.config, overrides)
    except RigConfigError as err:  # a bad flag value is the flag's fault, not the file's
        text = str(err)
        for key, flag in flags.items():
            marker = f": {key}: "
            if marker in text:
                raise RigConfigError(f"{flag}: {text.split(marker, 1)[1]} ({key})") from None
        raise


def _summary_line(report, outcome) -> str:
    stats = outcome.stats
    speed = f"{outcome.speed_ratio:.1f}x real time"
    lock = f", strut locked at {outcome.lock_position_m * 1000:.2f} mm" if outcome.lock_position_m else ""
    return (f"{report.test} {report.case}: {outcome.simulated_s:.2f} s simulated in "
            f"{outcome.wall_s:.2f} s ({speed}), {stats['ticks']} ticks, "
            f"{stats['overruns']} overruns{lock}")


def cmd_run(args) -> int:
    from rig.run.cases import case_names
    from rig.errors import BackendUnavailable
    from rig.run.experiments import make_experiment
    from rig.run.runner import run_experiment

    if args.case not in case_names():
        raise BackendUnavailable(f"unknown case {args.case!r}; available: {', '.join(case_names())}")
    config = _config_from_args(args)
    from rig.run.runner import check_test_fits_model

    check_test_fits_model(args.test, config.sim.model)
    if args.dry_run:  # everything a run would refuse before it starts, then the phases
        from rig.run.runner import prepare_run

        experiment, *_ = prepare_run(config, args.test, args.case, parse_parameters(args.param))
        print(experiment.describe())
        return EXIT_OK
    parse_parameters(args.param)
    from rig.run.runner import default_log_path
    from rig.run.supervisor import check_no_latched_fault, latch_folder, reset_latched_faults

    log_dir = Path(args.out).parent if args.out else default_log_path(args.test, args.case, 0).parent
    latch_dir = latch_folder(config, log_dir)
    if args.reset_faults:
        cleared = reset_latched_faults(latch_dir)
        if cleared:
            print(f"rig: cleared the latched fault of {latch_dir}: {cleared.get('reason', cleared)}",
                  file=sys.stderr)
    else:
        check_no_latched_fault(latch_dir)
    progress = Progress(f"{args.test} {args.case}")
    try:
        report = run_experiment(config, args.test, args.case, args.out, subscribers=[progress],
                                controller_parameters=parse_parameters(args.param))
    finally:
        progress.done()
    print(report.path)
    print(_summary_line(report, report.outcome))
    return EXIT_OK


def cmd_controllers(args) -> int:
    import json

    from rig.run.cases import describe_cases

    cases = describe_cases()
    if args.format == "json":
        print(json.dumps(cases, indent=2))
        return EXIT_OK
    for case in cases:
        print(f"{case['name']}: {case['description']}")
        print(f"  needs:    {', '.join(case['requires']) or '-'}")
        print(f"  commands: {', '.join(case['produces']) or '-'}")
        for p in case["parameters"]:
            print(f"  --param {p['name']}={p['default']:g}  [{p['unit'] or '-'}]  {p['description']}")
    return EXIT_OK


def cmd_analyze(args) -> int:
    from rig.analysis.rig_tests import analyze_run
    from rig.errors import RigConfigError
    from rig.run.experiments import ROAD_TESTS
    from rig.analysis.road_tests import analyze_road_run, render_road_table
    from rig.log.reader import RunLog
    from rig.analysis.tables import render_table

    tests = []
    for path in args.runs:
        with RunLog.open(path) as log:
            tests.append(log.metadata.get("test", ""))
    road = [t in ROAD_TESTS for t in tests]
    if any(road) and not all(road):
        raise RigConfigError("rig analyze takes rig tests (sine, drop) or road tests (bump, hump, "
                             "road_sine), not both in one table")
    if all(road):
        print(render_road_table([analyze_road_run(path) for path in args.runs], args.format), end="")
        return EXIT_OK
    results = [analyze_run(path) for path in args.runs]
    table = render_table(results, args.format)
    print(table, end="" if table.endswith("\n") else "\n")
    return EXIT_OK


def cmd_export(args) -> int:
    from rig.log.export import export_run

    out = export_run(args.run, args.format, args.out)
    print(out if out is not None else args.out)
    return EXIT_OK


def cmd_reproduce(args) -> int:
    from rig.studies.reproduce import reproduce

    return reproduce(args)


def cmd_daq_check(args) -> int:
    from rig.config import load_config
    from rig.run.daqcheck import check_daq

    result = check_daq(load_config(args.config), args.duration)
    print(result.render())
    return EXIT_OK if result.ok else EXIT_FAILED


def cmd_config(args) -> int:
    from rig.config import load_config

    config = load_config(args.config)
    sys.stdout.write(config.to_yaml())
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="rig", description="Run, log and analyse experiments on the 1:10 "
                     "quarter-car suspension rig (simulated by default).")
    from rig import __version__
    parser.add_argument("--version", action="version", version=f"rig {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True

    from rig.config import FORCE_ELEMENTS, MODELS

    run = sub.add_parser("run", help="run one experiment and write one MCAP run log")
    run.add_argument("test", choices=("sine", "drop", "bump", "hump", "road_sine"),
                     help="sinusoidal or drop test (the 1:10 rig); bump, hump or road_sine "
                          "(a vehicle model: --model full_scale or two_dof)")
    run.add_argument("--case", required=True, help="control case (rig controllers lists them)")
    run.add_argument("--param", action="append", metavar="NAME=VALUE",
                     help="a parameter of the control law (repeatable; rig controllers lists them)")
    run.add_argument("--model", choices=MODELS,
                     help="simulated plant (default from config: the 1:10 rig)")
    run.add_argument("--force-elements", choices=tuple(FORCE_ELEMENTS),
                     help="full_scale model: the strut's force elements (hydraulic actuators, both or "
                          "one, or MR dampers)")
    run.add_argument("--speed", type=float, metavar="MPS", help="bump, hump: vehicle speed, m/s")
    run.add_argument("--length", type=float, metavar="M", help="bump: length along the road, m")
    run.add_argument("--frequency", type=float, metavar="HZ", help="road_sine: road frequency, Hz")
    run.add_argument("--amplitude", type=float, metavar="M", help="road_sine: road amplitude, m")
    run.add_argument("--cycles", type=int, metavar="N", help="road_sine: whole cycles analysed")
    run.add_argument("--torque", type=float, metavar="NM",
                     help="sine: constant motor shaft torque, N m (default from config)")
    run.add_argument("--height", type=float, metavar="M",
                     help="drop: lift of the tire above the road; bump, hump: height, m (default from config)")
    run.add_argument("--duration", type=float, metavar="S",
                     help="sine: excitation analysed, s; drop: record after release; bump, hump: record, s")
    run.add_argument("--seed", type=int, metavar="N", help="seed of the simulated rig's noise")
    run.add_argument("--config", metavar="FILE", help="YAML file overriding the default config")
    run.add_argument("--out", metavar="PATH", help="MCAP file to write (default runs/...)")
    run.add_argument("--realtime", action="store_true", help="pace the simulated rig to the wall clock")
    run.add_argument("--dry-run", action="store_true", help="list the phases, run nothing")
    run.add_argument("--reset-faults", action="store_true",
                     help="clear the safety fault latched by an earlier run (hardware: the state folder "
                          "~/.local/state/quarter-car-rig or safety.latch_dir; simulated rig: the log folder), then run")
    run.set_defaults(func=cmd_run)

    ctl = sub.add_parser("controllers", help="list every control law with its parameters, units and defaults")
    ctl.add_argument("--format", choices=("text", "json"), default="text")
    ctl.set_defaults(func=cmd_controllers)

    analyze = sub.add_parser("analyze", help="rms-gain table of rig runs (Table 4-1 layout), or the "
                             "variance gains of road-test runs (bump, hump, road_sine)")
    analyze.add_argument("runs", nargs="+", metavar="RUN.mcap")
    analyze.add_argument("--format", choices=("text", "markdown", "csv", "json"), default="text")
    analyze.set_defaults(func=cmd_analyze)

    export = sub.add_parser("export", help="write a run's time series as CSV or MATLAB .mat")
    export.add_argument("run", metavar="RUN.mcap")
    export.add_argument("--format", choices=("csv", "mat"), required=True)
    export.add_argument("--out", required=True, metavar="FILE")
    export.set_defaults(func=cmd_export)

    repro = sub.add_parser("reproduce", help="reproduce a published table on the simulated rig")
    repro.add_argument("target", choices=("table-4-1", "table-5-3", "table-5-5", "section-2-5"),
                       help="what to reproduce")
    repro.add_argument("--seed", type=int, metavar="N", help="seed of the simulated rig's noise")
    repro.add_argument("--config", metavar="FILE", help="YAML file overriding the default config")
    repro.add_argument("--out-dir", metavar="DIR", help="where the run logs go (default runs/...)")
    repro.add_argument("--format", choices=("text", "markdown", "csv", "json"), default="text")
    repro.add_argument("--workers", type=int, metavar="N",
                       help="runs in parallel on N local worker processes (default: one per core; 1 = serial)")
    repro.add_argument("--scheduler", metavar="tcp://HOST:PORT", help="run on this Dask cluster")
    repro.set_defaults(func=cmd_reproduce)

    daq = sub.add_parser("daq-check", help="read the accelerometers at rest and check the DAQ chain")
    daq.add_argument("--config", metavar="FILE", help="YAML file overriding the default config")
    daq.add_argument("--duration", type=float, default=5.0, metavar="S", help="seconds to read (default 5)")
    daq.set_defaults(func=cmd_daq_check)

    from rig.log.recover import add_recover_parser
    add_recover_parser(sub)

    from rig.studies.bench import add_bench_parser
    add_bench_parser(sub)

    from rig.studies.frequency_response import add_sweep_parser
    add_sweep_parser(sub)

    cfg = sub.add_parser("config", help="print the resolved config (default merged with FILE)")
    cfg.add_argument("--config", metavar="FILE", help="YAML file overriding the default config")
    cfg.set_defaults(func=cmd_config)
    return parser


def _sigterm_as_interrupt(signum, frame):
    raise KeyboardInterrupt


def main(argv=None) -> int:
    """Entry point of the ``rig`` console script."""
    debug = bool(os.environ.get("RIG_DEBUG"))
    try:
        args = build_parser().parse_args(argv)
        # SIGTERM stops a run like Ctrl-C: the rig ramps down and the log is finished.
        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGTERM, _sigterm_as_interrupt)
        return args.func(args)
    except SystemExit:
        raise
    except KeyboardInterrupt:
        print("rig: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:
        return EXIT_OK
    except Exception as err:  # noqa: BLE001 - the promise: one line, never a traceback
        if debug:
            raise
        from rig.errors import (CanBusError, DaqError, DeviceFaultError, DeviceStaleError, ProtocolError,
                                RigError, RunAborted, RunInterrupted, SafetyStop)

        text = "; ".join([str(err), *getattr(err, "__notes__", ())])  # notes: e.g. the log failed too
        if isinstance(err, RunInterrupted):
            print(f"rig: interrupted: {text}", file=sys.stderr)
            return EXIT_INTERRUPTED
        if isinstance(err, (DeviceStaleError, DeviceFaultError, SafetyStop)):
            how = ("run stopped, its safe stop INCOMPLETE" if getattr(err, "stop_result", None) == "incomplete"
                   else "run stopped safely")
            print(f"rig: error: {how}: {text}", file=sys.stderr)
            return EXIT_FAILED
        if isinstance(err, (RunAborted, CanBusError, DaqError, ProtocolError)):
            print(f"rig: error: {text}", file=sys.stderr)  # a failure of the rig, not of the input
            return EXIT_FAILED
        if isinstance(err, RigError):
            print(f"rig: error: {text}", file=sys.stderr)
            return EXIT_USAGE
        print(f"rig: error: internal error ({type(err).__name__}: {err}); "
              "rerun with RIG_DEBUG=1 for the traceback", file=sys.stderr)
        return EXIT_FAILED


if __name__ == "__main__":
    sys.exit(main())
