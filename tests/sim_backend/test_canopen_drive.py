"""The simulated CiA 402 drive (sim_backend/canopen_drive.py) checked with raw frames against the
CiA 301 / CiA 402 encodings, and the simulated backend's CANopen road motor end to end."""

from __future__ import annotations

import struct
import uuid

import can
import pytest

from drivers.can_bus import drain, open_bus
from drivers.canopen_motor import CanopenMotorDriver
from rig.config import load_config
from rig.run.backend_sim import SimBackend
from sim_backend.canopen_drive import SimCanopenDrive


class _Plant:
    crank_angle_rad = 0.0
    crank_speed_rad_s = 0.0
    motor_torque_nm = 0.0
    motor_current_a = 0.0

    def set_motor_torque(self, torque_nm):
        self.motor_torque_nm = torque_nm

    def set_crank_hold(self, hold):
        self.hold = hold


class _Raw:
    """A raw-frame peer of the drive: send a frame, let the drive act, read what it answers."""

    def __init__(self, node_id=5):
        channel = f"co-raw-{uuid.uuid4().hex[:10]}"
        self.bus = open_bus("virtual", channel, None)  # opened first: it sees the boot-up
        self.plant = _Plant()
        self.drive = SimCanopenDrive(open_bus("virtual", channel, None), self.plant, node_id)
        self.n = node_id
        self.t_s = 0.0

    def exchange(self, can_id=None, data=b"", dt_s=0.0):
        if can_id is not None:
            self.bus.send(can.Message(arbitration_id=can_id, is_extended_id=False, data=data))
        self.t_s += dt_s
        self.drive.process(self.t_s)
        return [(m.arbitration_id, bytes(m.data)) for m in drain(self.bus, "test")]

    def sdo_download(self, index, sub, value, size):
        command = {1: 0x2F, 2: 0x2B, 4: 0x23}[size]
        data = struct.pack("<BHB", command, index, sub) + value.to_bytes(4, "little", signed=value < 0)
        frames = self.exchange(0x600 + self.n, data)
        assert (0x580 + self.n, struct.pack("<BHB4x", 0x60, index, sub)) in frames
        return [f for f in frames if f[0] != 0x580 + self.n]  # what else the drive sent

    def sdo_upload(self, index, sub=0):
        (reply,) = self.exchange(0x600 + self.n, struct.pack("<BHB4x", 0x40, index, sub))
        assert reply[0] == 0x580 + self.n and reply[1][1:4] == struct.pack("<HB", index, sub)
        return reply[1]

    def close(self):
        self.bus.shutdown()
        self.drive.bus.shutdown()


@pytest.fixture
def raw():
    r = _Raw()
    yield r
    r.close()


def test_boot_up_nmt_and_heartbeat_frames(raw):
    assert raw.exchange() == [(0x705, b"\x00")]  # the boot-up sent when it powered up
    assert raw.sdo_download(0x1017, 0, 10, 2) == [(0x705, b"\x7f")]  # heartbeat 10 ms: pre-operational
    assert raw.exchange(dt_s=0.005) == []
    assert raw.exchange(0x000, bytes([0x01, 5]), dt_s=0.010) == [(0x705, b"\x05")]  # NMT start: operational
    assert raw.exchange(0x000, bytes([0x02, 0]), dt_s=0.010) == [(0x705, b"\x04")]  # all nodes: stopped
    assert raw.exchange(0x000, bytes([0x82, 5])) == [(0x705, b"\x00")]  # reset communication: boot-up
    assert raw.exchange(dt_s=0.1) == []  # 0x1017 back to its EDS value 0: no heartbeat


def test_sdo_expedited_upload_answers_the_eds_values(raw):
    raw.exchange()
    reply = raw.sdo_upload(0x1000)
    assert reply[0] == 0x43 and reply[4:] == (0x00020192).to_bytes(4, "little")  # 4 bytes, CiA 402 servo
    assert raw.sdo_upload(0x1018, 2)[4:] == (0xD70).to_bytes(4, "little")
    assert raw.sdo_upload(0x6041)[0] == 0x4B  # 2 bytes
    abort = raw.sdo_upload(0x2345)
    assert abort[0] == 0x80 and abort[4:] == (0x06020000).to_bytes(4, "little")  # object does not exist


def test_cia402_state_machine_by_controlword(raw):
    raw.exchange()

    def state_after(controlword):
        raw.sdo_download(0x6040, 0, controlword, 2)
        return int.from_bytes(raw.sdo_upload(0x6041)[4:6], "little")

    assert int.from_bytes(raw.sdo_upload(0x6041)[4:6], "little") & 0x4F == 0x40  # switch on disabled
    assert state_after(0x06) & 0x6F == 0x21   # 2: shutdown -> ready to switch on
    assert state_after(0x07) & 0x6F == 0x23   # 3: switch on -> switched on
    raw.sdo_download(0x6060, 0, 4, 1)         # profile torque
    assert state_after(0x0F) & 0x6F == 0x27   # 4: enable operation
    assert state_after(0x07) & 0x6F == 0x23   # 5: disable operation
    assert state_after(0x0F) & 0x6F == 0x27
    assert state_after(0x02) & 0x6F == 0x07   # 11: quick stop -> quick stop active
    assert state_after(0x00) & 0x4F == 0x40   # 12: disable voltage -> switch on disabled
    assert state_after(0x06) & 0x6F == 0x21
    assert state_after(0x00) & 0x4F == 0x40   # 7: disable voltage from ready


def test_enable_in_a_mode_other_than_profile_torque_is_a_fault_with_emcy(raw):
    raw.exchange()
    raw.sdo_download(0x6040, 0, 0x06, 2)
    raw.bus.send(can.Message(arbitration_id=0x605, is_extended_id=False,
                             data=struct.pack("<BHBH2x", 0x2B, 0x6040, 0, 0x0F)))
    frames = raw.exchange()
    emcy = [d for i, d in frames if i == 0x085]
    assert len(emcy) == 1 and struct.unpack_from("<HB", emcy[0]) == (0xFF04, 0x01)  # unsupported mode
    assert int.from_bytes(raw.sdo_upload(0x6041)[4:6], "little") & 0x4F == 0x08  # fault
    assert raw.sdo_download(0x6040, 0, 0x80, 2) == [(0x085, bytes([0, 0, 0, 0, 0, 0, 0, 0]))]  # fault reset
    assert int.from_bytes(raw.sdo_upload(0x6041)[4:6], "little") & 0x4F == 0x40


def test_the_simulated_backend_speaks_canopen_on_the_bus():
    config = load_config(None)
    config = config.model_copy(update={"devices": config.devices.model_copy(update={
        "road_motor": config.devices.road_motor.model_copy(update={"protocol": "canopen"})})})
    backend = SimBackend(config)
    backend.open()
    try:
        assert isinstance(backend.motor, CanopenMotorDriver)
        assert backend.rig.now_s() == 0.0  # the set-up took no simulated time
        for tick in range(1, 120):
            t = tick / config.control.rate_hz
            backend.advance_to(t)
            backend.network.poll()
            backend.motor.enable() if tick == 5 else backend.motor.command_torque(0.2 if tick > 5 else 0.0)
            backend.network.tick(t)
        frames = backend.network.drain_frame_log()
        ids = {f.arbitration_id for f in frames}
        # NMT, SYNC, RPDO1, TPDO1/2, SDO both ways, the drive's and the master's heartbeat
        assert {0x000, 0x080, 0x201, 0x181, 0x281, 0x601, 0x581, 0x701, 0x77F} <= ids
        assert backend.network.unknown_count == 0 and backend.network.malformed_count == 0
        assert backend.rig.plant.motor_torque_nm == pytest.approx(0.2)
        assert backend.motor.status.state == "enabled_torque"
    finally:
        backend.close()


def _sync(raw):
    return raw.exchange(0x080, b"", dt_s=0.001)


def test_sdo_writes_of_what_the_cycle_plan_holds_take_effect_at_the_next_sync(raw):
    """The drive keeps what each tick reads in a plan (issue 12 goal 3): each write must drop it."""
    raw.exchange()
    raw.exchange(0x000, bytes([0x01, raw.n]))  # NMT start: operational
    assert _sync(raw) == []  # TPDO 1 asynchronous (transmission type 255): nothing on SYNC
    raw.sdo_download(0x1800, 2, 1, 1)  # every SYNC
    assert _sync(raw) == [(0x185, struct.pack("<H", 0x0250))]
    raw.sdo_download(0x1800, 2, 2, 1)  # every 2nd SYNC
    assert [_sync(raw) for _ in range(4)] == [[], [(0x185, b"\x50\x02")], [], [(0x185, b"\x50\x02")]]
    raw.sdo_download(0x1A00, 1, 0x60770010, 4)  # map the torque actual value instead
    raw.plant.set_motor_torque = lambda torque_nm: None  # the plant delivers 1.5 N m whatever
    raw.plant.motor_torque_nm = 1.5
    rated_mnm = int.from_bytes(raw.sdo_upload(0x6076)[4:8], "little")
    frames = [_sync(raw) for _ in range(2)]
    assert frames[1] == [(0x185, struct.pack("<h", round(1.5e6 / rated_mnm)))]
    raw.sdo_download(0x1017, 0, 5, 2)  # heartbeat producer 5 ms
    beats = [t for t in range(20) if (0x705, b"\x05") in raw.exchange(dt_s=0.001)]
    assert [b - a for a, b in zip(beats, beats[1:])] == [5, 5, 5]
