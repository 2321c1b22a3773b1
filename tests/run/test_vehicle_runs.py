"""The vehicle models end to end: every law through CAN (StrutSetpoint/StrutTravel), the DAQ,
the estimators, the supervisor and the recorder; the published claims of sections 2.5, 5.2.4
and 5.3.4 on the CLI path (`rig reproduce`)."""

import json
import uuid

import can
import pytest

from drivers import protocol
from rig.cli.main import main
from rig.studies.published import TABLE_5_3, TABLE_5_5
from rig.analysis.road_tests import analyze_road_run


def _reproduce(target, tmp_path, capsys):
    assert main(["reproduce", target, "--out-dir", str(tmp_path), "--format", "json"]) == 0
    return json.loads(capsys.readouterr().out)


@pytest.mark.slow
def test_section_2_5_double_beats_single_beats_passive(tmp_path, capsys):
    doc = _reproduce("section-2-5", tmp_path, capsys)
    runs = doc["runs"]
    assert set(runs) == {"passive", "damper", "spring", "sequential", "simultaneous"}
    j = {c: r["performance_index"] for c, r in runs.items()}
    # J of every run is the index of its own /sim/truth record (independently recomputed here)
    for column, run in runs.items():
        again = analyze_road_run(run["file"])
        assert again.performance_index == pytest.approx(j[column], rel=1e-12)
        assert again.case == run["case"]
    assert j["passive"] > min(j["damper"], j["spring"]) > min(j["sequential"], j["simultaneous"])
    assert abs(j["sequential"] / j["simultaneous"] - 1) < 0.05
    assert all(c["holds"] for c in doc["claims"]), doc["claims"]
    # the laws really modulated through the bus: the logged setpoints left the nominal values
    for column in ("damper", "spring"):
        from rig.log.reader import RunLog

        with RunLog.open(runs[column]["file"]) as log:
            table = log.topic_table("/strut/setpoint", ("damping_n_s_per_m", "stiffness_n_per_m"))
        key = "damping_n_s_per_m" if column == "damper" else "stiffness_n_per_m"
        values = table[key][~(table[key] != table[key])]
        bounds = (900.0, 1670.0) if column == "damper" else (17000.0, 30600.0)
        assert values.min() == pytest.approx(bounds[0]) and values.max() == pytest.approx(bounds[1])


@pytest.mark.slow
def test_table_5_3_ordering_of_body_acceleration(tmp_path, capsys):
    doc = _reproduce("table-5-3", tmp_path, capsys)
    gains = {(r["response"], r["column"]): r["measured"] for r in doc["rows"]}
    published = {(r["response"], r["column"]): r["published"] for r in doc["rows"]}
    assert published == TABLE_5_3
    cba = {c: gains[("body_accel", c)] for c in ("constant-passive", "constant-active",
                                                   "variable-passive", "variable-nes")}
    assert cba["variable-nes"] < cba["constant-active"] < cba["constant-passive"]
    assert cba["variable-nes"] < cba["variable-passive"] < cba["constant-passive"]
    for r in doc["rows"]:
        assert r["ratio"] == pytest.approx(r["measured"] / r["published"])
    nes = doc["runs"]["variable-nes"]
    assert 0.02 < nes["control_mass_travel_m"] < 0.15   # published: about 7 cm
    assert all(c["holds"] for c in doc["claims"]), doc["claims"]   # the NES force ratio among them


@pytest.mark.slow
def test_table_5_5_variable_stiffness_lowers_body_acceleration(tmp_path, capsys):
    doc = _reproduce("table-5-5", tmp_path, capsys)
    gains = {(r["response"], r["column"]): r["measured"] for r in doc["rows"]}
    assert {(r["response"], r["column"]): r["published"] for r in doc["rows"]} == TABLE_5_5
    assert gains[("body_accel", "variable")] < gains[("body_accel", "constant")]
    td = gains[("tire_deflection", "variable")] / gains[("tire_deflection", "constant")] - 1
    assert abs(td) < 0.10   # spring-MR damper struts: +2.2 % with the mr-nes-gains gains (README)
    claims = {c["claim"]: c for c in doc["claims"]}
    tire = next(c for k, c in claims.items() if k.startswith("tire deflection"))
    assert tire["holds"] is (abs(td) < 0.05)
    change = 100 * (gains[("body_accel", "variable")] / gains[("body_accel", "constant")] - 1)
    assert -46.0 <= change <= -40.0                # -43 % with the mr-nes-gains gains (README); published -30 %
    within = next(c for k, c in claims.items() if "within 10 points" in k)
    assert within["holds"] is (abs(change - (-29.99)) <= 10.0)
    bang = next(c for k, c in claims.items() if "bang-bang" in k)
    assert bang["holds"], bang
    assert doc["runs"]["variable"]["control_mass_travel_m"] < 0.15


@pytest.mark.parametrize("argv, message", [
    (["run", "bump", "--case", "nes", "--model", "full_scale"],
     "produces command(s) ['setpoint.valve'] that the sim backend (full_scale model) cannot take"),
    (["run", "bump", "--case", "skyhook", "--model", "full_scale", "--force-elements", "hydraulic"],
     "produces command(s) ['setpoint.damper']"),
    (["run", "hump", "--case", "optimal-damper", "--model", "full_scale"],
     "needs measurement(s) ['suspension_deflection_m', 'tire_deflection_m']"),
    (["run", "sine", "--case", "skyhook"], "that the sim backend (rig model) does not provide"),
    (["run", "bump", "--case", "passive", "--model", "two_dof", "--force-elements", "mr"],
     "needs sim.model full_scale"),
    (["run", "bump", "--case", "nes", "--model", "full_scale", "--force-elements", "hydraulic"],
     "leaves the vertical hydraulic actuator(s) at 0 A (a closed valve locks its strut); "
     "fit what it drives: --force-elements hydraulic_horizontal"),
    (["run", "bump", "--case", "fixed", "--model", "full_scale", "--force-elements", "hydraulic_vertical"],
     "--force-elements none"),
])
def test_a_law_the_model_cannot_serve_is_refused_before_the_run(argv, message, tmp_path, capsys):
    assert main(argv + ["--out", str(tmp_path / "x.mcap")]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1
    assert not (tmp_path / "x.mcap").exists()


@pytest.mark.slow
def test_mr_skyhook_run_commands_currents_in_range_and_logs_the_estimates(tmp_path, capsys):
    out = tmp_path / "mr.mcap"
    assert main(["run", "bump", "--case", "mr-skyhook", "--model", "full_scale", "--force-elements", "mr",
                 "--duration", "1.5", "--out", str(out)]) == 0
    from rig.log.reader import RunLog

    with RunLog.open(out) as log:
        setpoints = log.topic_table("/strut/setpoint", ("vertical_current_a", "horizontal_current_a"))
        state = log.topic_table("/controller/state", ("body_velocity_mps",))
        truth = log.topic_table("/sim/truth", ("body_velocity_mps",))
        travel = log.topic_table("/strut/travel", ("vertical_force_n",))
    import numpy as np

    current = setpoints["vertical_current_a"]
    assert np.isnan(current[-1])                     # the final safe stop sent kind "none"
    current = current[np.isfinite(current)]
    assert current.size > 1000 and current.min() >= 0.0 and current.max() <= 2.0 + 1e-9
    assert current.max() > 0.5                      # the law did drive the damper
    assert travel["vertical_force_n"].size > 1000   # the StrutTravel status came back every tick
    # the observer's body velocity follows the plant's (which only the analysis may read)
    n = min(state["time_s"].size, truth["time_s"].size)
    late = state["time_s"][:n] > 1.5
    err = state["body_velocity_mps"][:n][late] - truth["body_velocity_mps"][:n][late]
    ref = truth["body_velocity_mps"][:n][late]
    assert np.sqrt(np.mean(err ** 2)) < 0.3 * np.sqrt(np.mean(ref ** 2))


def test_setpoint_watchdog_makes_the_elements_passive_and_holds_the_control_mass():
    from sim_backend.ecus import SimVehicleStrutEcu
    from sim_backend.vehicle import VehiclePlant

    plant = VehiclePlant(kind="full_scale", force_elements="mr")
    plant.reset_to_equilibrium()
    channel = f"watchdog-{uuid.uuid4().hex}"
    ecu_bus = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    pc = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    try:
        ecu = SimVehicleStrutEcu(ecu_bus, plant, node_id=2, status_period_s=0.001, command_timeout_s=0.05)
        fid = protocol.frame_id(protocol.STRUT_SETPOINT, 2)
        data = protocol.encode(protocol.STRUT_SETPOINT, {"SetpointKind": "damper", "Counter": 1,
                                                         "DamperCurrentVertical": 1.5,
                                                         "DamperCurrentHorizontal": 0.5}, fid)
        pc.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False, timestamp=0.0))
        ecu.process(0.0)
        assert ecu.setpoint_kind == "damper" and plant.commanded_currents_a == pytest.approx((1.5, 0.5))
        ecu.process(0.04)
        assert ecu.fault_code == 0
        ecu.process(0.051)   # no new setpoint for more than the command timeout
        assert ecu.fault_code == int(protocol.FaultCode.COMMAND_TIMEOUT)
        assert plant.commanded_currents_a == (0.0, 0.0)
        assert ecu.target_position_m == pytest.approx(plant.strut_position_m)
        # a wrong kind for the elements is refused with unsupported_mode (after the latch is cleared)
        release = protocol.encode(protocol.STRUT_COMMAND, {"StrutMode": "release", "Counter": 2,
                                                           "LockPosition": 0.0})
        pc.send(can.Message(arbitration_id=protocol.frame_id(protocol.STRUT_COMMAND, 2), data=release,
                            is_extended_id=False, timestamp=0.06))
        ecu.process(0.06)
        assert ecu.fault_code == 0
        bad = protocol.encode(protocol.STRUT_SETPOINT, {"SetpointKind": "modulation", "Counter": 3,
                                                        "Damping": 1000.0, "Stiffness": 20000.0}, fid)
        pc.send(can.Message(arbitration_id=fid, data=bad, is_extended_id=False, timestamp=0.07))
        ecu.process(0.07)
        assert ecu.fault_code == int(protocol.FaultCode.UNSUPPORTED_MODE)
    finally:
        ecu_bus.shutdown()
        pc.shutdown()


@pytest.mark.slow
def test_suspension_travel_limit_stops_a_vehicle_run_safely(tmp_path, capsys):
    """On the vehicle models the measured suspension travel (StrutTravel) is supervised: a hard
    limit stops the run, the force elements are made passive (setpoint kind none)."""
    import yaml

    config = tmp_path / "tight.yaml"
    config.write_text(yaml.safe_dump({"safety": {"limits": {
        "suspension_travel_m": {"soft": [-0.02, 0.02], "hard": [-0.04, 0.04], "debounce_samples": 3}}}}))
    out = tmp_path / "run" / "tight.mcap"
    code = main(["run", "hump", "--case", "optimal-damper", "--model", "two_dof", "--config", str(config),
                 "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 1 and "suspension_travel_m" in err and "outside the hard limit" in err
    from rig.log.reader import RunLog

    with RunLog.open(out) as log:
        kinds = log.topic_table("/strut/setpoint", ("kind",))["kind"]
        events = [e for e in log.records("/safety/event") if e.get("level") == "hard"]
    assert kinds[-1] == "none" and "modulation" in set(kinds)
    assert events[0]["signal"] == "suspension_travel_m"


@pytest.mark.slow
def test_rig_analyze_prints_the_variance_gains_of_road_runs(tmp_path, capsys):
    out = tmp_path / "hump.mcap"
    assert main(["run", "hump", "--case", "passive", "--model", "two_dof", "--duration", "2", "--out", str(out)]) == 0
    capsys.readouterr()
    assert main(["analyze", str(out), "--format", "csv"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[0].split(",")[:8] == ["file", "test", "case", "model", "force_elements", "body_accel",
                                      "suspension_deflection", "tire_deflection"]
    row = dict(zip(lines[0].split(","), lines[1].split(",")))
    result = analyze_road_run(out)
    assert float(row["body_accel"]) == pytest.approx(result.gains["body_accel"])
    assert row["test"] == "hump" and row["model"] == "two_dof"


@pytest.mark.slow
def test_a_setpoint_beyond_the_device_range_is_clipped_and_marked(tmp_path, capsys):
    out = tmp_path / "clip.mcap"
    assert main(["run", "hump", "--case", "optimal-damper", "--model", "two_dof", "--duration", "1.5",
                 "--param", "max_damping_n_s_per_m=7000", "--out", str(out)]) == 0
    from rig.log.reader import RunLog

    with RunLog.open(out) as log:
        records = [r for r in log.records("/strut/setpoint") if r["kind"] == "modulation"]
    assert max(r["damping_n_s_per_m"] for r in records) > 6000       # what the law asked for
    assert any(r.get("clipped") for r in records)
    assert all(r.get("clipped") for r in records if r["damping_n_s_per_m"] > 6000)


def test_faults_on_a_device_the_model_does_not_have_are_refused():
    from rig.config import load_config
    from rig.errors import RigConfigError

    with pytest.raises(RigConfigError, match="sim.faults.0.device: the two_dof model has no road motor"):
        load_config(overrides={"sim": {"model": "two_dof", "faults": [
            {"kind": "device_silent", "start_s": 1.0, "device": "road_motor"}]}})


def test_the_force_element_table_of_rig_matches_the_plant():
    from rig.config import FORCE_ELEMENTS
    from sim_backend.vehicle import FORCE_ELEMENTS as PLANT_ELEMENTS, HYDRAULIC_FITTED

    assert tuple(FORCE_ELEMENTS) == PLANT_ELEMENTS
    for name, flags in HYDRAULIC_FITTED.items():
        fitted = tuple(side for side, flag in zip(("vertical", "horizontal"), flags) if flag)
        assert FORCE_ELEMENTS[name][0] == fitted


@pytest.mark.slow
def test_locked_case_holds_the_control_mass_where_section_4_2_5_1_puts_it(tmp_path):
    out = tmp_path / "locked.mcap"
    assert main(["run", "bump", "--case", "locked", "--param", "lock_position_m=0.40", "--height", "0.08",
                 "--model", "full_scale", "--duration", "1.0", "--out", str(out)]) == 0
    from rig.log.reader import RunLog

    with RunLog.open(out) as log:
        status = log.topic_table("/strut/status", ("position_m", "state"))
        record = log.phase_span("record")
    during = status["time_s"] >= record[0]
    assert set(status["state"][during]) == {"locked"}
    assert abs(status["position_m"][during] - 0.40).max() < 2e-4
    result = analyze_road_run(out)
    # deflections are taken from the static state on the flat road, not from the 45.56 cm one
    assert abs(result.peak["suspension_deflection"]) < 0.2
