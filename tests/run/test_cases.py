"""How a law is built: what it needs is declared by the law, what is offered by the backend."""

import pytest

from controllers.estimation import BodyStateObserver, LinearQuarterCarEstimator
from rig.config import load_config
from rig.errors import UnknownName
from rig.run.backend_sim import SimBackend
from rig.run.backends import make_backend
from rig.run.cases import load_case_class, make_controller, unknown_cases
from rig.run.experiments import make_experiment
from rig.run.runner import prepare_run


def test_the_fixed_case_takes_the_settle_time_its_class_declares():
    """`phase_start_arguments`: the law gets the start of the lock phase unless the user sets it."""
    assert load_case_class("fixed").phase_start_arguments == {"settle_s": "lock"}
    experiment = make_experiment("sine", load_config().tests)
    assert make_controller("fixed", experiment).settle_s == experiment.phase_start_s("lock")
    assert make_controller("fixed", experiment, {"settle_s": 0.7}).settle_s == 0.7


def test_the_estimator_is_the_one_the_backend_offers():
    experiment = make_experiment("bump", load_config(overrides={"sim": {"model": "full_scale"}}).tests)
    full_scale = make_backend(load_config(overrides={"sim": {"model": "full_scale"}}))
    assert isinstance(full_scale, SimBackend)
    skyhook = make_controller("skyhook", experiment, backend=full_scale)
    assert isinstance(skyhook.estimator, BodyStateObserver)
    two_dof = make_backend(load_config(overrides={"sim": {"model": "two_dof"}}))
    assert isinstance(make_controller("optimal-damper", experiment, backend=two_dof).estimator,
                      LinearQuarterCarEstimator)
    # nothing offered (the 1:10 rig, or no backend): no estimator attached
    rig = make_backend(load_config())
    assert rig.estimator is None
    assert make_controller("skyhook", experiment, backend=rig).estimator is None
    assert make_controller("skyhook", experiment).estimator is None
    # a law that needs nothing estimated gets nothing
    assert make_controller("passive", experiment, backend=full_scale).estimator is None


def test_an_unknown_case_is_the_lookup_error():
    experiment = make_experiment("sine", load_config().tests)
    with pytest.raises(UnknownName, match="unknown case 'wobbly'; available: ") as info:
        make_controller("wobbly", experiment)
    assert isinstance(info.value, LookupError)
    assert unknown_cases(["passive", "wobbly", "wobbly", "fixed"]) == ["wobbly"]


def test_an_unknown_backend_is_the_lookup_error():
    config = load_config().model_copy(update={"backend": "nope"})
    with pytest.raises(UnknownName, match="unknown backend 'nope'; available: hardware, replay, sim"):
        make_backend(config)


def test_a_config_built_in_code_with_an_unknown_case_is_refused_at_assembly():
    """Library callers (the fit, the studies) do not go through the CLI's check: the runner's
    assembly refuses a ``controllers`` typo the same way, before anything is built."""
    config = load_config(overrides={"controllers": {"pasive": {}}})
    with pytest.raises(UnknownName, match=r"controllers: unknown case\(s\) \['pasive'\]"):
        prepare_run(config, "sine", "passive")
