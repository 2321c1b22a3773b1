"""The engine on the hardware path without the simulated plant and ECUs, timed: the frames and
DAQ blocks a simulated run's drivers received are played back at the driver boundary by the
``replay`` backend (:class:`rig.run.backend_replay.ReplayBackend`, the one of ``rig replay``),
while the loop thread's own work per tick is timed (issue 12, goal 1; ``rig bench --only loop``).

What runs is what runs on the lab PC each tick: the network's poll and decode, the DAQ read and
scaling, the estimator and the law, the supervisor, the commands encoded and sent, every record
handed to the run log (a real :class:`rig.log.recorder.RunRecorder` writing an MCAP file in its
writer thread, as in a run). What does not run: the plant, the ECUs, the simulated DAQ device.
"""

from __future__ import annotations

import time
from pathlib import Path

from rig.config import RigConfig
from rig.run.backend_replay import ReplayBackend
from rig.run.engine import RunOutcome
from rig.run.runner import run_experiment


class TimedReplayBackend(ReplayBackend):
    """The replay backend with the loop thread's time per tick measured.

    :attr:`loop_cpu_s` and :attr:`loop_wall_s` hold, per tick, the loop thread's CPU time and
    wall time from the end of one :meth:`advance_to` to the start of the next: the engine's
    whole work of that tick, records included, the replay's own work excluded.
    """

    def __init__(self, config: RigConfig, log_path):
        super().__init__(config, log_path)
        self.loop_cpu_s: list[float] = []
        self.loop_wall_s: list[float] = []
        self._exit_cpu = None
        self._exit_wall = None

    def _advance_to(self, time_s: float) -> float:
        cpu, wall = time.thread_time(), time.perf_counter()
        if self._exit_cpu is not None:
            self.loop_cpu_s.append(cpu - self._exit_cpu)
            self.loop_wall_s.append(wall - self._exit_wall)
        late_s = super()._advance_to(time_s)
        self._exit_cpu, self._exit_wall = time.thread_time(), time.perf_counter()
        return late_s


def replay_run(config: RigConfig, test: str, case: str, log_path: str | Path,
               out_path: str | Path) -> tuple[RunOutcome, TimedReplayBackend]:
    """Run ``test``/``case`` against :class:`TimedReplayBackend` playing the run log
    ``log_path``, through :func:`rig.run.runner.run_experiment` (the one way to assemble a run:
    the same law, supervisor, engine and real recorder as ``rig replay``), with the garbage
    collector frozen after the set-up as in a wall-clock run (``freeze_gc``).

    Parameters
    ----------
    config : RigConfig
        The recorded run's config; it runs with ``backend: replay``.
    test, case : str
        The test and the law (the recorded ones for a faithful replay).
    log_path : str or Path
        The recorded run log (MCAP).
    out_path : str or Path
        The new run log (never an existing file).

    Returns
    -------
    tuple of (RunOutcome, TimedReplayBackend)
        The run's outcome and the backend with its per-tick times (:attr:`loop_cpu_s`, s).
    """
    config = config.model_copy(update={"backend": ReplayBackend.name})
    backend = TimedReplayBackend(config, log_path)
    report = run_experiment(config, test, case, out_path, backend=backend, freeze_gc=True)
    return report.outcome, backend
