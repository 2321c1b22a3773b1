"""The passive case: the control strut is released and the control mass moves freely."""

from __future__ import annotations

from typing import Mapping

from controllers.base import Commands, Controller, StrutCommand


class PassiveController(Controller):
    """Release the control strut for the whole run (the horizontal strut is a passive
    spring-damper, equation 4-66)."""

    name = "passive"
    description = "control strut released: the horizontal strut acts as a passive spring-damper"
    required_measurements: tuple[str, ...] = ()
    produced_commands = ("strut.mode",)

    _RELEASE = Commands(strut=StrutCommand("release"))

    def reset(self) -> None:
        pass

    def update(self, time_s: float, period_s: float, measurements: Mapping[str, float]) -> Commands:
        return self._RELEASE
