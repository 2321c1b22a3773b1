"""run_experiment's hooks for a caller that brings its own backend (the timed replay of
``rig bench --only loop``): the run goes through that very instance, and ``freeze_gc`` keeps the
garbage collector frozen over the loop only, as a wall-clock loop does."""

import gc

import pytest

from rig.config import load_config
from rig.log.reader import RunLog
from rig.log.topics import PHASE
from rig.run.backends import load_backend_class
from rig.run.runner import run_experiment

SHORT = {"sine": {"settle_s": 0.2, "lock_s": 0.02, "runup_s": 0.05, "duration_s": 0.05, "rampdown_s": 0.02}}


class FreezeWatcher:
    """A run subscriber noting the garbage collector's frozen object count at each phase record,
    the first tick's to the last phase's end (only those: the count walks every frozen object)."""

    def __init__(self):
        self.frozen = []

    def on_record(self, topic, time_s, record):
        if topic == PHASE:
            self.frozen.append(gc.get_freeze_count())


@pytest.fixture(scope="module")
def config():
    return load_config(overrides={"tests": SHORT})


def counting_backend(config):
    """The registry's class of the config's backend, counting its ``advance_to`` calls."""

    class Counting(load_backend_class(config.backend)):
        advances = 0

        def _advance_to(self, time_s):
            self.advances += 1
            return super()._advance_to(time_s)

    return Counting(config)


@pytest.mark.parametrize("freeze_gc", [True, False])
def test_a_run_goes_through_the_backend_given_and_freezes_the_collector_over_the_loop_only(
        config, tmp_path, freeze_gc):
    assert gc.get_freeze_count() == 0
    backend = counting_backend(config)
    watcher = FreezeWatcher()
    report = run_experiment(config, "sine", "passive", tmp_path / "run.mcap", subscribers=[watcher],
                            backend=backend, freeze_gc=freeze_gc)
    assert report.outcome.stopped_by is None
    # every tick advanced this instance's clock (the final stop's ticks too)
    assert backend.advances >= report.outcome.stats["ticks"] > 100
    assert len(watcher.frozen) >= 2 * 5  # a start and an end of each of the five phases
    if freeze_gc:
        assert min(watcher.frozen) > 0  # frozen from the first record of the loop to the last
    else:
        assert max(watcher.frozen) == 0  # a virtual-clock run leaves the collector alone
    assert gc.get_freeze_count() == 0  # and unfrozen afterwards
    with RunLog.open(report.path) as log:
        assert log.metadata["backend"] == backend.name
        assert log.metadata["test"] == "sine" and log.metadata["case"] == "passive"


def test_the_log_opens_before_the_backend_and_is_removed_when_the_backend_does_not_open(config, tmp_path):
    path = tmp_path / "run.mcap"
    seen = []

    class Watching(load_backend_class(config.backend)):
        def open(self, **kwargs):
            seen.append(path.exists())  # the writer is up before the drives are set up
            super().open(**kwargs)

    report = run_experiment(config, "sine", "passive", path, backend=Watching(config))
    assert seen == [True] and report.outcome.stopped_by is None and path.exists()

    class Failing(load_backend_class(config.backend)):
        def open(self, **kwargs):
            seen.append(failed.exists())
            raise ConnectionError("no CAN adapter")

    failed = tmp_path / "failed.mcap"
    with pytest.raises(ConnectionError, match="no CAN adapter"):
        run_experiment(config, "sine", "passive", failed, backend=Failing(config))
    assert seen == [True, True] and not failed.exists()  # no run, no log of one
