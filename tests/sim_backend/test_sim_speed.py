"""The simulated rig's cheaper paths give what the plain ones gave (issue 12 goal 3): the DAQ's
compiled arithmetic bit for bit against the numpy expression it replaced, with the same noise
draws; the ECUs' early skip of other devices' frames keeps the counters. (The CANopen drive's
cycle plan: tests/sim_backend/test_canopen_drive.py.)"""

from __future__ import annotations

import can
import numpy as np
import pytest

from drivers import protocol
from drivers.can_bus import LOCAL_INTERFACE, open_bus
from drivers.errors import DaqConfigError, DaqError, ProtocolError
from sim_backend.daq import SimSensor, SimulatedDaq
from sim_backend.ecus import SimStrutEcu, frame_data
from sim_backend.plant import RigPlant

NAMES = ["body", "wheel", "road"]
SENSORS = [SimSensor(0.1, 0.02, 0.003), SimSensor(0.05, -0.01, 0.0), SimSensor(1.0, 0.0, 0.5)]


def _reference_volts(daq: SimulatedDaq, rng: np.random.Generator, accel_g: np.ndarray) -> np.ndarray:
    """The numpy expression SimulatedDaq.append_accel_g used before its compiled kernel."""
    sens = np.array([s.sensitivity_v_per_g for s in daq.sensors])
    gain = (sens / daq.lsb_v)[:, None]
    noise_code = (sens * np.array([s.noise_g_rms for s in daq.sensors]) / daq.lsb_v)[:, None]
    bias = (np.array([s.bias_v for s in daq.sensors]) / daq.lsb_v)[:, None]
    codes = accel_g * gain
    codes += bias
    noise = rng.standard_normal((accel_g.shape[1], codes.shape[0])).T
    noise *= noise_code
    codes += noise
    np.rint(codes, out=codes)
    np.maximum(codes, -(2.0 ** (daq.resolution_bits - 1)), out=codes)
    np.minimum(codes, 2.0 ** (daq.resolution_bits - 1) - 1.0, out=codes)
    codes *= daq.lsb_v
    return codes


def test_daq_volts_are_bit_for_bit_the_numpy_expression_with_the_same_noise_draws():
    daq = SimulatedDaq(NAMES, 5000.0, SENSORS, seed=7, range_v=5.0)
    daq.start()
    rng = np.random.default_rng(7)
    source = np.random.default_rng(1)
    expected, got = [], []
    # chunked as a run appends, ragged on purpose; past the noise drawn ahead (1024 samples at
    # a time) and in one chunk longer than that
    for n in (5, 1, 7, 5, 3, 64, 1000, 2500, 5):
        accel = source.normal(0.0, 30.0, (3, n))  # beyond +-5 V at 1 V/g: saturates both ways
        accel[0, 0] = -0.0
        if n == 7:
            accel[1, 2], accel[2, 3] = np.inf, -np.inf
            accel = np.asfortranarray(accel)  # a non-contiguous layout takes the same path
        expected.append(_reference_volts(daq, rng, np.asarray(accel)))
        daq.append_accel_g(accel)
        got.append(daq.read(0.0).volts)
    exp, out = np.concatenate(expected, axis=1), np.concatenate(got, axis=1)
    assert exp.tobytes() == out.tobytes()  # every bit, signs of zero included
    assert out.max() == pytest.approx(5.0 - daq.lsb_v) and out.min() == pytest.approx(-5.0)


def test_daq_nan_is_still_refused():
    daq = SimulatedDaq(NAMES, 5000.0, SENSORS, seed=0)
    daq.start()
    accel = np.zeros((3, 4))
    accel[2, 1] = np.nan
    with pytest.raises(DaqConfigError, match="NaN"):
        daq.append_accel_g(accel)


def test_strut_ecu_counts_frames_of_other_devices_as_ignored():
    channel = "sim-speed-skip"
    pc, bus = open_bus(LOCAL_INTERFACE, channel, None), open_bus(LOCAL_INTERFACE, channel, None)
    try:
        ecu = SimStrutEcu(bus, RigPlant(), node_id=2)
        pc.send(can.Message(arbitration_id=0x080, is_extended_id=False, data=b""))  # a SYNC
        pc.send(protocol.make_frame(protocol.STRUT_COMMAND, 2, {"StrutMode": "release", "LockPosition": 0.0,
                                                                "Counter": 1}))
        cmd_id = protocol.frame_id(protocol.STRUT_COMMAND, 2)
        pc.send(can.Message(arbitration_id=cmd_id, is_extended_id=True, data=bytes(8)))  # extended: not ours
        ecu.process(0.0)
        assert (ecu.rx_count, ecu.ignored_count, ecu.malformed_count) == (3, 2, 0)
        assert ecu.last_command_s == 0.0
    finally:
        pc.shutdown()
        bus.shutdown()


@pytest.mark.parametrize("message_name", [protocol.MOTOR_STATUS, protocol.STRUT_STATUS, protocol.STRUT_DRIVE,
                                          protocol.STRUT_TRAVEL])
def test_ecu_frames_are_byte_for_byte_protocol_encode(message_name):
    """The ECUs' frame data (compiled codec and CRC) against protocol.encode, over the ranges the
    ECUs send: both ends of every range, random values inside, every label, counter and code."""
    message = protocol.database().get_message_by_name(message_name)
    rng = np.random.default_rng(3)
    frame_id = protocol.frame_id(message_name, 2)
    for k in range(300):
        signals = {}
        for sig in message.signals:
            if sig.name == protocol.CRC_SIGNAL:
                continue
            if sig.choices and sig.name != protocol.FAULT_SIGNAL:
                labels = [str(label) for label in sig.choices.values()]
                signals[sig.name] = labels[k % len(labels)]
            elif sig.name in (protocol.COUNTER_SIGNAL, protocol.FAULT_SIGNAL):
                signals[sig.name] = int(k % (1 << sig.length))
            else:
                low, high = protocol.signal_range(message_name, sig.name)
                value = (low, high, 0.0)[k] if k < 3 else float(rng.uniform(low, high))
                signals[sig.name] = protocol.saturate(message_name, sig.name, value)
        try:
            expected = protocol.encode(message_name, signals, frame_id)
        except ProtocolError:  # a range's end beyond its bits (CrankAngle's 2 pi): refused alike
            with pytest.raises(ProtocolError):
                frame_data(message_name, dict(signals), frame_id)
            continue
        assert frame_data(message_name, dict(signals), frame_id) == expected


def _crank_running_plant() -> RigPlant:
    plant = RigPlant()
    plant.set_crank_hold(False)
    plant.set_motor_torque(1.0)
    return plant


@pytest.mark.parametrize("overrun", [False, True])
def test_plant_and_daq_in_one_call_are_bit_for_bit_the_two_calls(overrun):
    """RigPlant.advance_sampled (the kernel doing plant and DAQ) against advance, the rows and
    the division by g, then append_accel_g: the same plant state and the same volts, sample by
    sample, noise included; a DAQ whose append_accel_g is wrapped (the fault injector's
    overruns) still gets every call through its wrapper."""
    g, rows = 9.80665, [2, 0, 1]  # channels in another order than the plant's rows
    plants, daqs = [_crank_running_plant(), _crank_running_plant()], []
    for _ in plants:
        daq = SimulatedDaq(["road", "body", "wheel"], 5000.0, SENSORS, seed=11, range_v=0.5)
        daq.start()
        daqs.append(daq)
    wrapped = []
    if overrun:
        original = daqs[1].append_accel_g
        daqs[1].append_accel_g = lambda accel_g: (wrapped.append(accel_g.shape), original(accel_g))
    expected, got = [], []
    for n in [5] * 40 + [1, 3, 5]:
        daqs[0].append_accel_g(plants[0].advance(n)[rows] / g)
        plants[1].advance_sampled(n, daqs[1], np.array(rows, dtype=np.int64), g)
        expected.append(daqs[0].read(0.0).volts)
        got.append(daqs[1].read(0.0).volts)
    exp, out = np.concatenate(expected, axis=1), np.concatenate(got, axis=1)
    assert exp.shape == (3, 209) and exp.tobytes() == out.tobytes()
    assert np.unique(out[0]).size > 50  # the road moves (and saturates nowhere near)
    assert plants[0]._v.tobytes() == plants[1]._v.tobytes()
    assert len(wrapped) == (43 if overrun else 0)


def test_plant_and_daq_in_one_call_refuse_nan_and_a_stopped_stream():
    plant, daq = RigPlant(), SimulatedDaq(NAMES, 5000.0, SENSORS, seed=0)
    rows = np.arange(3, dtype=np.int64)
    reference = RigPlant()
    reference.advance(5)
    with pytest.raises(DaqError, match="not running"):
        plant.advance_sampled(5, daq, rows, 9.80665)
    assert np.array_equal(plant._v, reference._v)  # the plant moved, as advance + append_accel_g
    daq.start()
    plant._v[:13] = np.nan  # a diverged state
    with pytest.raises(DaqConfigError, match="NaN"):
        plant.advance_sampled(5, daq, rows, 9.80665)
