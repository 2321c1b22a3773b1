"""`rig reproduce drive-what-if`: the variants' configs and the table rows (no simulation);
the whole study is run by hand (docs/physics-model.md section 12), too long for the suite."""

import pytest

from rig.analysis.rig_tests import RunResult
from rig.config import load_config
from rig.studies.reproduce import (DRIVE_WHAT_IF, drive_variant_config, drive_what_if_rows,
                                   render_drive_what_if)
from sim_backend.params import DRIVE_MODELS, fitted_bounds, load_rig_params


def test_each_variant_is_a_valid_config_changing_only_the_drive():
    base = load_config()
    names = [v.name for v in DRIVE_WHAT_IF]
    assert len(set(names)) == len(names) and names[0] == "current-loop"
    bounds = fitted_bounds()
    for variant in DRIVE_WHAT_IF:
        config = drive_variant_config(base, variant)
        assert dict(config.sim.plant) == {**base.sim.plant, **dict(variant.plant)}
        assert set(dict(variant.plant)) <= {"gear_efficiency", "crank_viscous_friction_nm_s_per_rad",
                                            "motor_drive_model"}
        params = load_rig_params(dict(config.sim.plant))
        assert params.motor_drive_model in DRIVE_MODELS.values()
        lo, hi = bounds["crank_viscous_friction_nm_s_per_rad"]     # losses inside their bounds
        assert lo <= params.crank_viscous_friction_nm_s_per_rad <= hi
        assert 0.85 <= params.gear_efficiency <= 0.95
        assert config.tests.sine.torque_nm <= config.devices.road_motor.max_torque_nm
        assert config.tests.drop == base.tests.drop and config.sim.seed == base.sim.seed
    assert drive_variant_config(base, DRIVE_WHAT_IF[0]) == base
    assert any(dict(v.plant).get("motor_drive_model") == DRIVE_MODELS["back_emf_limited"] for v in DRIVE_WHAT_IF)


def result(case, crank_hz, cba, tda):
    return RunResult(file=f"sine-{case}.mcap", test="sine", case=case, road_rms_g=1.0, cba_rms_g=cba,
                     tda_rms_g=tda, cba_gain=cba, tda_gain=tda, window_s=[0.0, 1.0], crank_frequency_hz=crank_hz)


def test_rows_give_the_passive_changes_in_variant_order():
    def analysed(case, hz, cba, tda):
        return result(case, hz, cba, tda), hz, None

    by_variant = {"current-loop-0.4": {"fixed": analysed("fixed", 1.2, 0.5, 1.0),
                                       "passive": analysed("passive", 1.1, 0.45, 1.1)},
                  "current-loop": {"fixed": analysed("fixed", 1.6, 0.54, 0.94),
                                   "passive": analysed("passive", 1.6, 0.49, 0.94)},
                  "back-emf-limited": {"fixed": (None, 0.14, "road reads no motion"),
                                       "passive": analysed("passive", 0.14, 0.9, 0.7)}}
    rows = drive_what_if_rows(by_variant)
    assert [r["variant"] for r in rows] == ["current-loop", "current-loop-0.4", "back-emf-limited"]
    r = rows[1]
    assert r["crank_change"] == pytest.approx(1.1 / 1.2 - 1)
    assert r["cba_change"] == pytest.approx(-0.1) and r["tda_change"] == pytest.approx(0.1)
    assert (r["cba_fixed"], r["tda_passive"], r["error"]) == (0.5, 1.1, None)
    refused = rows[2]      # a case the analysis refuses: its crank speed, no gains, the reason
    assert refused["crank_hz_fixed"] == 0.14 and refused["cba_fixed"] is None and refused["cba_change"] is None
    assert refused["cba_passive"] == 0.9 and refused["error"] == "road reads no motion"
    text = render_drive_what_if(rows)
    assert "gains not analysed: road reads no motion" in text
    line = next(t for t in text.splitlines() if t.startswith("current-loop-0.4"))
    assert line.split()[1:4] == ["1.2000", "1.1000", "-8.333"]
    assert render_drive_what_if(rows, "csv").splitlines()[0].startswith("variant,crank_hz_fixed,")
