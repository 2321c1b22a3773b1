"""Control laws ("cases") by name: the registry the CLI's ``--case`` looks up.

Built-in laws live in ``controllers/``; third-party packages add more through the entry-point
group ``quarter_car_rig.controllers`` (``name = "package.module:Class"``). Classes are imported
lazily, only when asked for.
"""

from __future__ import annotations

from rig.errors import ControllerMismatch
from rig.experiments import Experiment
from rig.registry import Registry

ENTRY_POINT_GROUP = "quarter_car_rig.controllers"

CASES: dict[str, str] = {
    "fixed": "controllers.fixed:FixedController",
    "passive": "controllers.passive:PassiveController",
}


_REGISTRY = Registry("case", CASES, ENTRY_POINT_GROUP)


def case_names() -> list[str]:
    """Every registered case name."""
    return _REGISTRY.names()


def load_case_class(name: str):
    """Import the controller class registered under ``name``."""
    return _REGISTRY.load(name)


def make_controller(name: str, experiment: Experiment):
    """Build the controller of a case for an experiment.

    The fixed case finds its lock position while the rig settles, so it is told how long the
    ``settle`` phase lasts.
    """
    cls = load_case_class(name)
    if name == "fixed":
        return cls(settle_s=experiment.phase_start_s("lock"))
    return cls()


def check_compatible(controller, backend) -> None:
    """Refuse a controller that needs what the backend does not provide."""
    missing = [m for m in controller.required_measurements if m not in backend.provided_measurements]
    if missing:
        raise ControllerMismatch(
            f"case {controller.name!r} needs measurement(s) {missing} that the "
            f"{backend.name} backend does not provide")
    missing = [c for c in controller.produced_commands if c not in backend.provided_commands]
    if missing:
        raise ControllerMismatch(
            f"case {controller.name!r} produces command(s) {missing} that the "
            f"{backend.name} backend cannot take")
