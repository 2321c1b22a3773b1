"""Control laws ("cases") by name: the registry the CLI's ``--case`` looks up.

Built-in laws live in ``controllers/``; third-party packages add more through the entry-point
group ``quarter_car_rig.controllers`` (``name = "package.module:Class"``: a subclass of
:class:`controllers.base.Controller` whose keyword arguments are its :attr:`parameters`).
Classes are imported lazily, only when asked for.

What a law is built with is data on both sides: the law declares what it needs
(:attr:`~controllers.base.Controller.required_measurements`, and in
:attr:`~controllers.base.Controller.phase_start_arguments` the keyword arguments it takes from the
experiment's timing), the backend what it offers (``provided_measurements``, and in
``estimator`` / ``estimator_options()`` the estimator of quantities it does not measure). A law
needing estimated quantities (velocities, deflections) gets the backend's estimator, unless it
brings its own.
"""

from __future__ import annotations

from rig.config import FORCE_ELEMENTS
from rig.errors import BackendUnavailable, ControllerMismatch, RigConfigError
from rig.run.experiments import Experiment
from rig.run.registry import Registry, load_target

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

_REGISTRY = Registry("case", CASES, ENTRY_POINT_GROUP)


def case_names() -> list[str]:
    """Every registered case name."""
    return _REGISTRY.names()


def load_case_class(name: str):
    """Import the controller class registered under ``name``.

    Raises
    ------
    UnknownName
        No case is registered under ``name`` (the message lists the cases).
    BackendUnavailable
        A plug-in registered under ``name`` cannot be loaded.
    """
    return _REGISTRY.load(name)


def unknown_cases(names) -> list[str]:
    """The names of ``names`` that are no registered case, in their order (each once)."""
    return _REGISTRY.unknown(names)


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


def make_controller(name: str, experiment: Experiment, parameters: dict | None = None, backend=None):
    """Build the controller of a case for an experiment, with the estimator it needs.

    Parameters
    ----------
    name : str
        A registered case.
    experiment : Experiment
        What the law takes from its timing: each keyword of the law's
        ``phase_start_arguments`` that ``parameters`` leaves unset gets the start time of its
        phase, s (the fixed case: how long the rig settles before the ``lock`` phase).
    parameters : dict, optional
        Keyword arguments of the law (its :attr:`~controllers.base.Controller.parameters`).
    backend : Backend, optional
        What the law runs on: a law needing measurements the backend's ``provided_measurements``
        lack gets the backend's ``estimator`` (a ``"module:Class"`` target), built with the
        backend's ``estimator_options()``, provided that estimator supplies some of them.
        ``None``: no estimator is attached.

    Raises
    ------
    UnknownName
        No case is registered under ``name``.
    RigConfigError
        A parameter the law does not have, or a value it refuses.
    """
    cls = load_case_class(name)
    kwargs = dict(parameters or {})
    known = {p.name for p in getattr(cls, "parameters", ())}
    for keyword, phase in getattr(cls, "phase_start_arguments", {}).items():
        kwargs.setdefault(keyword, experiment.phase_start_s(phase))
        known.add(keyword)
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
    offered = getattr(backend, "estimator", None)
    if controller.estimator is None and offered is not None:
        provided = backend.provided_measurements
        missing = [m for m in controller.required_measurements if m not in provided]
        estimator_cls = load_target(offered) if missing else None
        if estimator_cls is not None and any(m in estimator_cls.provided_measurements for m in missing):
            options = dict(backend.estimator_options())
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
        hint = next((name for name, (valves, _) in FORCE_ELEMENTS.items()
                     if set(valves) == driven and name != "mr"), "none")
        idle = sorted(fitted - driven)
        what = (f"leaves the {' and '.join(idle)} hydraulic actuator(s) at 0 A (a closed valve "
                f"locks its strut)" if idle else f"drives the {' and '.join(sorted(driven - fitted))} "
                "hydraulic actuator(s), which are not fitted")
        raise ControllerMismatch(f"case {controller.name!r} {what}; fit what it drives: "
                                 f"--force-elements {hint}")
