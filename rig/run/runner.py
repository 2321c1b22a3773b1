"""Run one experiment end to end: backend, controller, engine, recorder, log metadata."""

from __future__ import annotations

import gc
import json
import platform
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import rig
from rig.config import RigConfig, calibration_metadata, weakened_metadata
from rig.errors import RigConfigError, RunLogError
from rig.log.recorder import RIG_LOG_VERSION, RunRecorder
from rig.log.topics import RUN_SUMMARY
from rig.run.backends import Backend, make_backend
from rig.run.cases import check_compatible, make_controller
from rig.run.engine import RunEngine, RunOutcome
from rig.run.experiments import ROAD_TESTS, make_experiment
from rig.run.names import check_names

#: The recorder closes a chunk at least this often (log time), s: a killed writer loses at most
#: this much of the log plus what is still queued.
RECORDER_FLUSH_PERIOD_S = 0.05
#: Records queued for the writer thread at most (about 7 per control tick, so about 40 ms of
#: log at 1 kHz); on the virtual clock the loop waits for the writer beyond it.
RECORDER_QUEUE_RECORDS = 300
#: On the wall clock the loop never waits: a longer queue rides out a slow disk; records beyond
#: it are dropped and counted (the writer keeps up in practice, see docs/benchmarks.md).
RECORDER_QUEUE_RECORDS_WALL = 5000


@dataclass
class RunReport:
    """The file a run wrote and how it went."""

    path: Path
    test: str
    case: str
    outcome: RunOutcome


def git_revision() -> str:
    """The git revision of the source tree the package runs from, or ``"unknown"``."""
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(__file__).resolve().parent,
                             capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return out.stdout.strip() if out.returncode == 0 and out.stdout.strip() else "unknown"


def default_log_path(test: str, case: str, seed: int) -> Path:
    """``runs/<test>-<case>-seed<N>-<UTC time>.mcap`` under the current directory; a second run
    of the same in the same second gets ``-2``, ``-3``, ... (never an existing file)."""
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    path = Path("runs") / f"{test}-{case}-seed{seed}-{stamp}.mcap"
    n = 1
    while path.exists():
        n += 1
        path = Path("runs") / f"{test}-{case}-seed{seed}-{stamp}-{n}.mcap"
    return path


def check_test_fits_model(test: str, model: str) -> None:
    """Refuse a test the plant cannot perform: the road tests need a vehicle model's road
    profile, the sine and drop tests the 1:10 rig's slider-crank and drop fixture."""
    if test in ROAD_TESTS and model == "rig":
        raise RigConfigError(f"the {test} test plays a road profile: it needs a vehicle model "
                             "(--model full_scale or two_dof, or sim.model in the config)")
    if test not in ROAD_TESTS and model != "rig":
        raise RigConfigError(f"the {test} test needs the 1:10 rig (sim.model: rig), "
                             f"not the {model} model")


def check_new_log_path(path: str | Path) -> Path:
    """Make the folder of a new run log and check that the log can be written there without
    losing anything: not a folder, not an existing file (a run never overwrites a file).

    Raises
    ------
    RunLogError
        One line naming the path and the problem.
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise RunLogError(f"{path}: cannot create its folder: {err.strerror or err}") from None
    if path.is_dir():
        raise RunLogError(f"{path}: is a folder; --out needs a file name")
    if path.exists() or path.is_symlink():
        raise RunLogError(f"{path}: exists; a run never overwrites a file (choose another --out "
                          "or --out-dir, or remove it)")
    return path


def prepare_run(config: RigConfig, test: str, case: str, controller_parameters: dict | None = None,
                backend_options: dict | None = None, backend: Backend | None = None):
    """Everything a run checks before it touches the rig: the experiment, the backend (not
    opened), the law with its parameters (config ``controllers.<case>`` and ``controller_parameters``)
    and their fit to the model.

    ``backend``, when given, is the (unopened) backend instance to use instead of the one the
    registry makes from ``config.backend`` and ``backend_options`` (see :func:`run_experiment`).

    Returns
    -------
    tuple
        ``(experiment, backend, controller, parameters)``.

    Raises
    ------
    RigError
        One line: a test the model cannot run, an unknown law or parameter, a law the backend
        cannot serve.
    """
    check_names(config)  # a config built in code, not read by the CLI, is checked here
    experiment = make_experiment(test, config.tests, seed=config.sim.seed)
    if backend is None:
        backend = make_backend(config, **(backend_options or {}))
    check_test_fits_model(test, backend.model_name)
    parameters = dict(config.controllers.get(case, {}))
    if controller_parameters:
        parameters.update(controller_parameters)
    controller = make_controller(case, experiment, parameters, backend)
    check_compatible(controller, backend)
    return experiment, backend, controller, parameters


def run_experiment(config: RigConfig, test: str, case: str, out_path: str | Path | None = None,
                   subscribers=(), controller_parameters: dict | None = None,
                   step_observers: Sequence[Callable] = (), backend_options: dict | None = None,
                   backend: Backend | None = None, freeze_gc: bool = False) -> RunReport:
    """Run ``test`` (one of :data:`rig.run.experiments.TESTS`) in ``case`` on the configured backend and log it.

    Parameters
    ----------
    config : RigConfig
        The resolved configuration (stored in the log).
    test : str
        One of :data:`rig.run.experiments.TESTS`.
    case : str
        A registered case (``rig.run.cases.case_names()``).
    out_path : str or Path, optional
        The MCAP file to write (default :func:`default_log_path`); parent folders are created.
    subscribers : sequence, optional
        Listeners of the run besides its log (e.g. a progress display): objects with
        ``on_record(topic, time_s, record)`` and/or ``on_progress(simulated_s, total_s)``
        (:mod:`rig.run.subscribers`).
    controller_parameters : dict, optional
        Parameters of the law, over those of the config's ``controllers.<case>``.
    step_observers : sequence of callable(rig), optional
        Called after every step of simulated time with the simulated rig (its plant's truth and
        ECUs, seen from outside: :meth:`rig.run.backend_sim.SimBackend.observe_steps`); the fault
        campaign (:mod:`rig.studies.campaign`) judges its runs with them. Simulated backend only.
    backend_options : dict, optional
        Keyword arguments of the backend's constructor (``rig replay``: ``log_path``).
    backend : Backend, optional
        An unopened backend instance to run on instead of the one the registry makes from
        ``config.backend`` and ``backend_options`` (which are then unused): the hook for a
        backend the caller keeps a hold of, such as the timed replay of ``rig bench --only loop``
        (:class:`rig.studies.replay.TimedReplayBackend`, which records the loop's time per
        tick). Opened and closed here, as the registry's.
    freeze_gc : bool, optional
        Collect and freeze the garbage collector once everything is set up, just before the
        loop's first tick, and unfreeze it after the last (what the engine does itself for a
        wall-clock loop); default False. ``rig bench --only loop`` times a virtual-clock replay
        this way, so that its figures are those of the lab PC's wall-clock loop.

    Returns
    -------
    RunReport
        The log written and the run's outcome.

    Raises
    ------
    RigError
        What :func:`prepare_run` refuses, a log path that cannot be written, ``step_observers``
        on a backend without simulated time (:class:`rig.errors.BackendUnavailable`).
    Exception
        Whatever stopped the run (:class:`rig.errors.SafetyStop`, a device's stale or fault
        error, :class:`rig.errors.RunInterrupted`; :class:`rig.errors.StopIncomplete` for a run
        whose final stop was not confirmed), once the log and the backend are closed; a stop
        that was not confirmed tags the error ``stop_result = "incomplete"`` and
        ``stop_incomplete`` (the ``INCOMPLETE: ...`` line).
    """
    experiment, backend, controller, parameters = prepare_run(config, test, case, controller_parameters,
                                                              backend_options, backend)
    for observer in step_observers:
        backend.observe_steps(observer)
    path = check_new_log_path(out_path if out_path is not None else default_log_path(test, case, config.sim.seed))
    start_time_ns = time.time_ns()
    metadata = {
        "rig_log_version": RIG_LOG_VERSION,
        "test": test,
        "case": case,
        "seed": str(config.sim.seed),
        "software_version": rig.__version__,
        "git_revision": git_revision(),
        "python_version": platform.python_version(),
        "start_time_ns": str(start_time_ns),
        "backend": backend.name,
        "model": backend.model_name,
        "force_elements": config.sim.force_elements if backend.name == "sim" else "",
        "controller_parameters": json.dumps(parameters),
        "clock": backend.clock_kind,
        "control_rate_hz": repr(config.control.rate_hz),
        "daq_rate_hz": repr(config.daq.sample_rate_hz),
        "channels": ",".join(backend.channel_names),
        "phases": json.dumps([{"name": p.name, "duration_s": p.duration_s} for p in experiment.phases]),
        "experiment": json.dumps(experiment.parameters),
        **weakened_metadata(config),  # refuses a hardware config that weakens safety unsigned
        **calibration_metadata(config),  # refuses a hardware run past the calibration's grace period
        **backend.run_metadata(),
    }
    # On the virtual clock the loop may outrun the writer: wait for it rather than lose data.
    # A short queue keeps what a killed process loses small (RECORDER_QUEUE_RECORDS).
    on_full = "block" if backend.clock_kind == "virtual" else "drop"
    # The log opens before the backend: its writer (a child process's start, 0.2-3 s) is ready
    # before the drives are set up, so nothing stands between their set-up (the CANopen drive
    # consuming the PC's heartbeat from then on, the DAQ acquiring) and the loop's first tick.
    recorder = RunRecorder(path, start_time_ns, metadata, config.to_yaml(), on_full=on_full, exclusive=True,
                           flush_period_s=RECORDER_FLUSH_PERIOD_S, writer=config.log.writer_for(on_full == "drop"),
                           queue_size=RECORDER_QUEUE_RECORDS if on_full == "block"
                           else RECORDER_QUEUE_RECORDS_WALL)
    backend_opened = False
    try:
        with recorder:
            with backend:
                backend_opened = True
                engine = RunEngine(backend, controller, experiment, recorder,
                                   control_rate_hz=config.control.rate_hz,
                                   max_torque_nm=config.devices.road_motor.max_torque_nm,
                                   subscribers=subscribers)
                if freeze_gc:  # set-up objects out of the collector's way, as on the wall clock
                    gc.collect()
                    gc.freeze()
                try:
                    outcome = engine.run()
                finally:
                    if freeze_gc:
                        gc.unfreeze()
                    summary = engine.stats.summary()
                    summary.update({
                        "lock_position_m": getattr(controller, "lock_position_m", None),
                        "can_rx_unknown": getattr(backend.network, "unknown_count", 0),
                        "can_rx_malformed": getattr(backend.network, "malformed_count", 0),
                        "daq_gaps": backend.daq.gap_count,
                        "daq_overruns": backend.daq.overrun_count,
                        # how the run's last stop ended (docs/safety.md, "Confirmed stops")
                        "stop_confirmed": engine.stop_confirmed,
                        "stop_incomplete": engine.stop_incomplete,
                    })
                    recorder.write(RUN_SUMMARY, engine.stats.ticks * engine.period_s, summary)
    finally:
        if not backend_opened:  # the rig did not start: no run, so no log of one
            _remove_unstarted_log(path)
    return RunReport(path, test, case, outcome)


def _remove_unstarted_log(path: Path) -> None:
    """Remove the log :func:`run_experiment` opened for a run whose backend did not open (or whose
    open was interrupted): it holds no run, and the caller sees the backend's error alone."""
    try:
        Path(path).unlink()
    except OSError:  # already gone, or never made
        pass
