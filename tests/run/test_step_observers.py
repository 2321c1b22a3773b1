"""The simulated backend's public hook to watch every step of simulated time from outside (what
the fault campaign judges its runs by), and the runner passing observers on."""

import pytest

from rig.config import load_config
from rig.errors import BackendUnavailable
from rig.run.backend_hardware import HardwareBackend
from rig.run.backend_sim import SimBackend
from rig.run.runner import run_experiment


def test_an_observer_sees_the_rig_after_every_step_of_simulated_time():
    backend = SimBackend(load_config())
    before, after = [], []
    backend.observe_steps(lambda rig: before.append((rig.now_s(), rig.plant.crank_speed_rad_s)))
    with backend:
        backend.advance_to(0.0)                      # no time passes: nothing to observe
        assert before == []
        backend.advance_to(0.001)
        backend.observe_steps(lambda rig: after.append(rig.now_s()))  # added once open
        backend.advance_to(0.002)
        backend.advance_to(0.002)
        backend.advance_to(0.005)
        rig = backend.rig
        assert [t for t, _ in before] == pytest.approx([0.001, 0.002, 0.005])
        assert after == pytest.approx([0.002, 0.005])
        assert before[-1][1] == rig.plant.crank_speed_rad_s  # the plant's state at that step


def test_only_a_simulated_backend_has_steps_to_observe(tmp_path):
    hardware = load_config(overrides={"backend": "hardware"})
    with pytest.raises(BackendUnavailable, match="no simulated time"):
        HardwareBackend(hardware).observe_steps(lambda rig: None)
    # the runner refuses before it opens anything or writes a log
    path = tmp_path / "run.mcap"
    with pytest.raises(BackendUnavailable, match="no simulated time"):
        run_experiment(hardware, "sine", "passive", path, step_observers=[lambda rig: None])
    assert not path.exists()


def test_the_runner_hands_its_observers_to_the_run(tmp_path):
    config = load_config(overrides={"tests": {"sine": {"settle_s": 0.1, "lock_s": 0.02, "runup_s": 0.02,
                                                         "duration_s": 0.02, "rampdown_s": 0.02}}})
    seen = []
    report = run_experiment(config, "sine", "passive", tmp_path / "run.mcap",
                            step_observers=[lambda rig: seen.append(rig.now_s())])
    assert report.path.exists()
    period_s = 1.0 / config.control.rate_hz
    assert len(seen) >= 100 and seen == sorted(seen) and seen[0] == pytest.approx(period_s)
