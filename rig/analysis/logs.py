"""Reading a run log for the analysis: open it, find its phases, name the file in every error.

Shared by the rig tests' analysis (:mod:`rig.analysis.rig_tests`) and the road tests'
(:mod:`rig.analysis.road_tests`); the arithmetic is in :mod:`rig.analysis.signals`.
"""

from __future__ import annotations

import json
from contextlib import contextmanager
from typing import Iterator

from rig.errors import RigError, RunLogError
from rig.log.reader import RunLog
from rig.log.topics import SAFETY_EVENT
from rig.run.supervisor import STOP_ACTIONS

#: How far before a phase's planned end a log may stop and still hold the whole phase, s.
CUT_TOLERANCE_S = 0.005


@contextmanager
def analysing(log_or_path) -> Iterator[RunLog]:
    """Open a run log for analysis (or use an open one) and name it in every error.

    Parameters
    ----------
    log_or_path : RunLog, str or os.PathLike
        An open log (left open) or the path of one (opened here and closed at the end).

    Yields
    ------
    RunLog
        The log. Inside the block, an exception other than a :class:`rig.errors.RigError`
        that a log not as documented can cause (``ValueError``, ``TypeError``, ``IndexError``,
        ``KeyError``, ``ArithmeticError``) becomes a :class:`rig.errors.RunLogError` naming
        the file.

    Raises
    ------
    RunLogError
        The file cannot be opened, or the analysis failed on what it holds.
    """
    if isinstance(log_or_path, RunLog):
        log, owned = log_or_path, False
    else:
        log, owned = RunLog.open(log_or_path), True
    try:
        try:
            yield log
        except RigError:
            raise
        except (ValueError, TypeError, IndexError, KeyError, ArithmeticError) as e:
            detail = " ".join(f"{type(e).__name__}: {e}".split())
            raise RunLogError(f"{log.path}: cannot analyse the run log ({detail})") from e
    finally:
        if owned:
            log.close()


def planned_duration_s(log, name: str) -> float | None:
    """The duration the experiment planned for phase `name`, s (run metadata ``phases``).

    Returns
    -------
    float or None
        None when the metadata does not say (an old or foreign log).
    """
    try:
        phases = json.loads(log.metadata.get("phases", "[]"))
        return next(float(p["duration_s"]) for p in phases if p.get("name") == name)
    except (ValueError, TypeError, KeyError, StopIteration, AttributeError):
        return None


def phase_window_s(log, name: str, end_fallback_s: float | None = None, whole: bool = False) -> tuple[float, float]:
    """``(start_s, end_s)`` of phase `name`, s since the start of the run.

    Parameters
    ----------
    log : RunLog
        The run log.
    name : str
        The phase.
    end_fallback_s : float, optional
        Where a phase without its end marker (the run was stopped, or the log cut and
        recovered) ends, s; without it such a phase is refused.
    whole : bool
        Refuse a phase without its end marker when the log ends before the phase's planned end
        (a window that must be complete, e.g. the drop's release-to-settled, would silently
        shrink).

    Raises
    ------
    RunLogError
        The log has no such phase, or it is cut short as described above.
    """
    span = log.phase_span(name)
    if span is None:
        raise RunLogError(f"{log.path}: the run log has no '{name}' phase")
    start_s, end_s = span
    if end_s is None:
        if end_fallback_s is None:
            raise RunLogError(f"{log.path}: the '{name}' phase has no end marker")
        planned_s = planned_duration_s(log, name)
        if whole and (planned_s is None or start_s + planned_s > end_fallback_s + CUT_TOLERANCE_S):
            planned = f" of its {planned_s:g} s" if planned_s is not None else ""
            raise RunLogError(
                f"{log.path}: the log ends {end_fallback_s - start_s:.3f} s into the '{name}' phase"
                f"{planned}: the run was cut short (stopped, or a recovered log), so its analysis "
                "window is incomplete")
        end_s = end_fallback_s
    return float(start_s), float(end_s)


def run_completion(log) -> tuple[bool, str | None]:
    """Whether a run ran to its planned end, and if not why: ``(complete, stop_reason)``.

    Derived from the log alone, in this order:

    1. the first ``/safety/event`` whose action stops the run (``controlled_stop``,
       ``power_off``): level ``operator`` (Ctrl-C, SIGTERM) gives ``"interrupted: <reason> at
       t = T s"``, signal ``engine`` (a failure mid-run) ``"aborted: <reason> at t = T s"``, any
       other ``"supervisor: <reason> at t = T s"``;
    2. the ``recovery`` metadata of a log rebuilt by ``rig recover`` from a file whose writer
       died: ``"recovered: the run was cut short, its log ends at t = T s (<what was
       discarded>)"``;
    3. the phases: every phase of the run metadata ``phases`` (or, without it, every phase the
       log starts) must have its start and end marker, else ``"incomplete: ..."``.

    Parameters
    ----------
    log : RunLog
        The run log.

    Returns
    -------
    tuple of (bool, str or None)
        ``(True, None)`` for a complete run, ``(False, reason)`` otherwise.
    """
    for event in log.records(SAFETY_EVENT):
        if event.get("action") in STOP_ACTIONS:
            reason = " ".join(str(event.get("reason") or event.get("signal") or "stop").split())
            at = f" at t = {float(event.get('time_s', float('nan'))):.3f} s"
            if event.get("level") == "operator":
                return False, f"interrupted: {reason}{at}"
            if event.get("signal") == "engine":
                return False, f"aborted: {reason}{at}"
            return False, f"supervisor: {reason}{at}"
    recovery = log.extra_metadata("recovery")
    if recovery is not None:
        last = recovery.get("last_time_s", "")
        discarded = " ".join(recovery.get("discarded", "").split())
        return False, (f"recovered: the run was cut short, its log ends at t = {last} s"
                       + (f" ({discarded})" if discarded else ""))
    try:
        planned = [p["name"] for p in json.loads(log.metadata.get("phases", "[]"))]
    except (ValueError, TypeError, KeyError):
        planned = []
    names = planned or list(dict.fromkeys(m.name for m in log.phases()))
    for name in names:
        span = log.phase_span(name)
        if span is None:
            return False, f"incomplete: the log has no '{name}' phase"
        if span[1] is None:
            return False, f"incomplete: the '{name}' phase has no end marker"
    return True, None
