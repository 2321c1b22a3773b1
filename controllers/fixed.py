"""The fixed case: the top of the vertical strut locked at the passive unexcited equilibrium.

The lock position is found on the rig itself, not hard-coded: during the first ``settle_s``
seconds of the run the strut is released and the rig is at rest, so the mean of the measured
strut position over the second half of that interval is the passive case's unexcited
equilibrium. From ``settle_s`` on the strut is locked there.
"""

from __future__ import annotations

import math
from typing import Mapping

from controllers.base import Commands, Controller, Parameter, StrutCommand
from controllers.checks import lock_position


class RestPosition:
    """The strut's rest position found while the rig settles released: the mean of the finite
    ``strut_position_m`` samples over the second half of the first ``settle_s`` seconds.

    Parameters
    ----------
    settle_s : float
        How long the rig settles released, s (> 0).
    what : str
        What the position is for, named in the error when no valid sample was seen.
    """

    def __init__(self, settle_s: float, what: str):
        self.settle_s = float(settle_s)
        self.what = what
        self.reset()

    def reset(self) -> None:
        self._sum_m = 0.0
        self._count = 0

    def update(self, time_s: float, position_m: float) -> float | None:
        """Take one measurement at ``time_s`` (s); ``None`` while settling, then the mean, m.

        Raises
        ------
        RuntimeError
            ``settle_s`` has passed and no finite position was measured in its second half.
        """
        if time_s < self.settle_s:
            if time_s >= 0.5 * self.settle_s and math.isfinite(position_m):
                self._sum_m += position_m
                self._count += 1
            return None
        if self._count == 0:
            raise RuntimeError(f"{self.what}: no valid strut position was measured while settling; "
                               "cannot find the rest position to lock at")
        return self._sum_m / self._count


class FixedController(Controller):
    """Lock the control strut at the passive unexcited equilibrium position.

    Parameters
    ----------
    settle_s : float
        Time from the start of the run during which the strut is released and its position is
        averaged (over the second half), s. The experiment keeps the rig unexcited for at
        least this long.
    """

    name = "fixed"
    description = "control strut locked at the passive case's unexcited equilibrium position"
    required_measurements = ("strut_position_m",)
    produced_commands = ("strut.mode", "strut.position_m")
    #: the rig settles until the ``lock`` phase: that is how long the position is averaged
    phase_start_arguments = {"settle_s": "lock"}

    def __init__(self, settle_s: float = 2.0):
        if not (settle_s > 0 and math.isfinite(settle_s)):
            raise ValueError(f"settle_s must be a positive number of seconds, got {settle_s!r}")
        self.settle_s = float(settle_s)
        self.reset()

    def reset(self) -> None:
        self._rest = RestPosition(self.settle_s, "fixed case")
        self._lock_position_m: float | None = None

    @property
    def lock_position_m(self) -> float | None:
        """The lock position found, m (``None`` until ``settle_s`` has passed)."""
        return self._lock_position_m

    def update(self, time_s: float, period_s: float, measurements: Mapping[str, float]) -> Commands:
        if self._lock_position_m is None:
            self._lock_position_m = self._rest.update(time_s, measurements["strut_position_m"])
            if self._lock_position_m is None:
                return Commands(strut=StrutCommand("release"))
        return Commands(strut=StrutCommand("lock", self._lock_position_m))


class LockedController(Controller):
    """Lock the control strut at a given position for the whole run (the constant-stiffness
    cases of section 4.2.5.1: d = 40, 45.56 or 50 cm on the full-scale car).

    Parameters
    ----------
    lock_position_m : float
        Position d of the top mount, m (the strut's DBC range is 0..0.65 m).
    """

    name = "locked"
    description = "control strut locked at lock_position_m for the whole run (constant stiffness)"
    required_measurements = ()
    produced_commands = ("strut.mode", "strut.position_m")
    parameters = (Parameter("lock_position_m", 0.4556, "m",
                            "top-mount position d to lock at (section 4.2.5.1: 0.40, 0.4556, 0.50)"),)

    def __init__(self, lock_position_m: float = 0.4556):
        self.lock_position_m = lock_position("lock_position_m", lock_position_m)
        self._command = Commands(strut=StrutCommand("lock", self.lock_position_m))

    def reset(self) -> None:
        pass

    def update(self, time_s: float, period_s: float, measurements: Mapping[str, float]) -> Commands:
        return self._command
