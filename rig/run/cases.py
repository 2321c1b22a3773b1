"""Control laws ("cases") by name: the registry the CLI's ``--case`` looks up.

Built-in laws live in ``controllers/``; third-party packages add more through the entry-point
group ``quarter_car_rig.controllers`` (``name = "package.module:Class"``: a subclass of
:class:`controllers.base.Controller` whose keyword arguments are its :attr:`parameters`).
Classes are imported lazily, only when asked for.

A law that needs estimated quantities (velocities, deflections) gets the estimator of the
simulated model it runs on (:data:`ESTIMATORS`), unless it brings its own.
"""

from __future__ import annotations

from rig.errors import BackendUnavailable, ControllerMismatch, RigConfigError
from rig.run.experiments import Experiment
from rig.run.registry import Registry

ENTRY_POINT_GROUP = "quarter_car_rig.controllers"

CASES: dict[str, str] = {
    "fixed": "controllers.fixed:FixedController",
    "passive": "controllers.passive:PassiveController",
    "locked": "controllers.fixed:LockedController",
    # chapter 2: clipped-optimal modulation of the linear two-DOF car (sim.model two_dof)
    "optimal-damper": "controllers.optimal:OptimalDamperController",
    "optimal-spring": "controllers.optimal:OptimalSpringController",
    "optimal-sequential": "controllers.optimal:OptimalSequentialController",
    "optimal-simultaneous": "controllers.optimal:OptimalSimultaneousController",
    # chapter 5 and its baselines, on the full-scale model (sim.model full_scale; MR dampers or
    # hydraulic actuators: sim.force_elements mr / hydraulic)
    "skyhook": "controllers.skyhook:SkyhookController",
    "skyhook-onoff": "controllers.skyhook:SkyhookOnOffController",
    "groundhook": "controllers.skyhook:GroundhookController",
    "hybrid": "controllers.skyhook:HybridController",
    "add": "controllers.skyhook:AddController",
    "skyhook-active": "controllers.skyhook:SkyhookActiveController",
    "nes": "controllers.nes:NesController",
    "mr-skyhook": "controllers.mr:MrSkyhookController",
    "mr-nes": "controllers.mr:MrNesController",
}

#: The estimator each model's laws get when they need quantities no sensor measures.
ESTIMATORS: dict[str, str] = {
    "two_dof": "controllers.estimation:LinearQuarterCarEstimator",
    "full_scale": "controllers.estimation:BodyStateObserver",
}

_REGISTRY = Registry("case", CASES, ENTRY_POINT_GROUP)


def case_names() -> list[str]:
    """Every registered case name."""
    return _REGISTRY.names()


def load_case_class(name: str):
    """Import the controller class registered under ``name``."""
    return _REGISTRY.load(name)


def describe_cases() -> list[dict]:
    """Every case with its description, interfaces and parameters (what ``rig controllers``
    prints): keys ``name``, ``description``, ``requires``, ``produces``, ``parameters`` (each
    ``name``, ``default``, ``unit``, ``description``)."""
    out = []
    for name in case_names():
        try:
            cls = load_case_class(name)
        except BackendUnavailable as err:  # a broken plug-in is listed as such, the rest still
            out.append({"name": name, "description": f"(cannot be loaded: {err})", "requires": [],
                        "produces": [], "parameters": []})
            continue
        out.append({
            "name": name,
            "description": getattr(cls, "description", ""),
            "requires": list(getattr(cls, "required_measurements", ())),
            "produces": list(getattr(cls, "produced_commands", ())),
            "parameters": [{"name": p.name, "default": p.default, "unit": p.unit,
                            "description": p.description}
                           for p in getattr(cls, "parameters", ())],
        })
    return out


def make_controller(name: str, experiment: Experiment, parameters: dict | None = None,
                    model: str = "rig", provided_measurements: tuple[str, ...] = (),
                    estimator_options: dict | None = None):
    """Build the controller of a case for an experiment.

    Parameters
    ----------
    name : str
        A registered case.
    experiment : Experiment
        The fixed case finds its lock position while the rig settles, so it is told how long
        the ``settle`` phase lasts.
    parameters : dict, optional
        Keyword arguments of the law (its :attr:`~controllers.base.Controller.parameters`).
    model : str
        The simulated model (``sim.model``) or ``"rig"``: picks the estimator of a law that
        needs one.
    provided_measurements : tuple of str
        What the backend measures; a law needing anything else gets the model's estimator.
    estimator_options : dict, optional
        Keyword arguments of that estimator (``Backend.estimator_options``).

    Raises
    ------
    RigConfigError
        A parameter the law does not have, or a value it refuses.
    """
    cls = load_case_class(name)
    kwargs = dict(parameters or {})
    known = {p.name for p in getattr(cls, "parameters", ())}
    if name == "fixed":
        kwargs.setdefault("settle_s", experiment.phase_start_s("lock"))
        known.add("settle_s")
    unknown = sorted(set(kwargs) - known)
    if unknown:
        listed = ", ".join(sorted(known)) or "none"
        raise RigConfigError(f"case {name!r} has no parameter(s) {unknown}; its parameters: {listed}")
    try:
        controller = cls(**kwargs)
    except (TypeError, ValueError) as err:
        raise RigConfigError(f"case {name!r}: {err}") from None
    except ArithmeticError as err:  # an overflow from a huge parameter
        raise RigConfigError(f"case {name!r}: its parameters {kwargs} are out of the numerical "
                             f"range of the law ({type(err).__name__})") from None
    missing = [m for m in controller.required_measurements if m not in provided_measurements]
    if controller.estimator is None and missing and model in ESTIMATORS:
        module_name, _, attr = ESTIMATORS[model].partition(":")
        import importlib

        estimator_cls = getattr(importlib.import_module(module_name), attr)
        if any(m in estimator_cls.provided_measurements for m in missing):
            options = dict(estimator_options or {})
            if "strut.position_m" in controller.produced_commands:
                # the law locks the top mount: d' is nil, its measurement would add only its
                # quantisation to the strut-rate estimate
                options.pop("control_mass_ratio", None)
            controller.estimator = estimator_cls(**options)
    return controller


def check_compatible(controller, backend) -> None:
    """Refuse a controller that needs what the backend (and its estimator) does not provide."""
    provided = set(backend.provided_measurements)
    where = f"the {backend.name} backend ({backend.model_name} model)"
    estimator = getattr(controller, "estimator", None)
    if estimator is not None:
        missing = [m for m in estimator.required_measurements if m not in provided]
        if missing:
            raise ControllerMismatch(
                f"case {controller.name!r}: its estimator needs measurement(s) {missing} that "
                f"{where} does not provide")
        provided |= set(estimator.provided_measurements)
    missing = [m for m in controller.required_measurements if m not in provided]
    if missing:
        raise ControllerMismatch(
            f"case {controller.name!r} needs measurement(s) {missing} that {where} does not provide")
    missing = [c for c in controller.produced_commands if c not in backend.provided_commands]
    if missing:
        raise ControllerMismatch(
            f"case {controller.name!r} produces command(s) {missing} that {where} cannot take")
    fitted = set(getattr(backend, "fitted_valves", ()))
    driven = set(getattr(controller, "driven_valves", ()))
    if fitted != driven and fitted:
        from rig.config import FORCE_ELEMENTS

        hint = next((name for name, (valves, _) in FORCE_ELEMENTS.items()
                     if set(valves) == driven and name != "mr"), "none")
        idle = sorted(fitted - driven)
        what = (f"leaves the {' and '.join(idle)} hydraulic actuator(s) at 0 A (a closed valve "
                f"locks its strut)" if idle else f"drives the {' and '.join(sorted(driven - fitted))} "
                "hydraulic actuator(s), which are not fitted")
        raise ControllerMismatch(f"case {controller.name!r} {what}; fit what it drives: "
                                 f"--force-elements {hint}")
