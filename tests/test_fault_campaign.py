"""The fault campaign: every injected fault on the simulated rig ends in the safe state within its
deadline, the decision is in the log, and no sample recorded before the fault is lost or altered."""

import pytest

from rig.runlog import RunLog
from rig.supervisor import CAMPAIGN, CAMPAIGN_FAULT_S, STOP_ACTIONS, observed_run, campaign_config, run_fault
from sim_backend.faults import FAULT_KINDS


@pytest.fixture(scope="module")
def campaign_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("campaign")


@pytest.fixture(scope="module")
def reference(campaign_dir):
    refs = {}
    for case in sorted({c.case for c in CAMPAIGN}):
        path = campaign_dir / f"reference-{case}.mcap"
        error, trace = observed_run(campaign_config(None), case, path)
        assert error is None, error
        with RunLog.open(path) as log:
            assert log.records("/safety/event") == []
            refs[case] = log.accel()
    return refs


def test_the_campaign_covers_every_fault_kind():
    assert {c.fault["kind"] for c in CAMPAIGN} == set(FAULT_KINDS)


@pytest.mark.parametrize("item", CAMPAIGN, ids=lambda c: "-".join(str(v) for v in c.fault.values()))
def test_fault_is_handled_safely(item, campaign_dir, reference):
    result = run_fault(item, campaign_dir / item.fault["kind"], reference)
    assert result.ok, result.problems
    # spelled out: detected by the expected check, after the fault, safe within the deadline
    assert result.detector in item.detectors
    assert result.action in STOP_ACTIONS
    assert 0.0 <= result.detection_s <= result.safe_after_s <= result.deadline_s
    assert result.pre_fault_identical and result.pre_fault_samples == int(CAMPAIGN_FAULT_S * 5000)
    assert result.strut == item.strut
