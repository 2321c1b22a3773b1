"""The CAN bus-load count (rig.studies.bench.can_load_from_log) on a small synthetic log whose
frames are known: the set-up's frames before tick 0 are counted apart, each frame at its own
length with worst-case stuffing, in 0.1 s windows aligned on tick 0."""

import pytest

from rig.log.recorder import RunRecorder
from rig.log.topics import CAN_FRAMES, PHASE
from rig.studies.bench import can_frame_bits_worst_case, can_load_from_log

TICKS = 300  # 1 kHz: three full 0.1 s windows
#: The CANopen start-up as a run logs it with tick 0's frames: NMT reset (2 bytes), the drive's
#: boot-up (1 byte), an SDO request and its answer (8 bytes each).
SETUP = [(0x000, "8201", "tx"), (0x701, "00", "rx"), (0x601, "4000100000000000", "tx"),
         (0x581, "4300100092010200", "rx")]


def frame(time_s, frame_id, data, direction):
    return {"time_s": time_s, "id": frame_id, "data": data, "dir": direction}


def tick_frames(tick):
    """SYNC (0 bytes) and an 8-byte TPDO each tick; a 4-byte RPDO each tick of the second window."""
    t = tick / 1000.0
    frames = [frame(t, 0x080, "", "tx"), frame(t, 0x181, "3102d07e01000000", "rx")]
    if 100 <= tick < 200:
        frames.append(frame(t, 0x201, "0f00e803", "tx"))
    return frames


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory):
    path = tmp_path_factory.mktemp("can") / "frames.mcap"
    with RunRecorder(path, 0, {"test": "sine", "control_rate_hz": "1000.0"}, "", on_full="block") as rec:
        for start_s, name in ((0.0, "settle"), (0.1, "runup"), (0.2, "excite")):
            rec.write(PHASE, start_s, {"time_s": start_s, "name": name, "event": "start"})
        for tick in range(TICKS):
            frames = tick_frames(tick)
            if tick == 0:
                frames = [frame(0.0, i, d, direction) for i, d, direction in SETUP] + frames
            rec.write(CAN_FRAMES, tick / 1000.0, {"time_s": tick / 1000.0, "frames": frames})
    return path


def test_the_setup_frames_are_counted_apart_from_the_control_loop(synthetic):
    c = can_load_from_log(synthetic, 1e6)
    assert c["setup_frames"] == 4
    assert c["setup_bits"] == 75 + 65 + 135 + 135  # 2, 1, 8 and 8 data bytes
    assert c["setup_bits"] == sum(can_frame_bits_worst_case(len(d) // 2) for _, d, _ in SETUP)
    assert c["setup_bus_time_s"] == pytest.approx(410e-6)
    assert c["control_frames"] == 2 * TICKS + 100
    assert c["frames"] == c["control_frames"] + 4  # the whole log's count keeps them
    assert c["control_duration_s"] == pytest.approx(0.3)
    assert c["control_frames_per_cycle"] == pytest.approx(700 / 300)


def test_each_frame_counts_at_its_own_length_in_windows_from_tick_0(synthetic):
    c = can_load_from_log(synthetic, 1e6, budget_pct=25.0)
    sync, tpdo, rpdo = 55, 135, 95  # 0, 8 and 4 data bytes, worst-case stuffing
    # mean: every tick's SYNC and TPDO, the RPDO in 100 ticks, over 0.3 s at 1 Mbit/s
    assert c["control_load_pct"] == pytest.approx(100 * (TICKS * (sync + tpdo) + 100 * rpdo) / 0.3 / 1e6)
    # busiest window: the second (100 ticks exactly, none from its neighbours), in the runup
    assert c["control_windows"] == 3
    assert c["control_peak_load_pct"] == pytest.approx(100 * 100 * (sync + tpdo + rpdo) / 0.1 / 1e6)  # 28.5 %
    assert c["control_peak_window_start_s"] == pytest.approx(0.1)
    assert c["control_peak_phase"] == "runup"
    assert c["control_windows_over_budget"] == 1  # 19.0, 28.5, 19.0 % against 25 %
    # the set-up's 410 bits stamped at time 0 land in the whole log's first window only
    assert c["peak_load_pct"] == pytest.approx(c["control_peak_load_pct"])
    assert c["load_pct"] > c["control_load_pct"]
    # every frame as 8 bytes: a bound above the real count
    assert c["load_pct_8byte"] == pytest.approx(100 * 704 * 135 / c["duration_s"] / 1e6)
    assert c["load_pct_8byte"] > c["control_peak_load_pct"]


def test_a_log_without_canopen_setup_has_no_setup_frames(tmp_path):
    path = tmp_path / "dbc.mcap"
    with RunRecorder(path, 0, {"test": "sine", "control_rate_hz": "1000.0"}, "", on_full="block") as rec:
        for tick in range(150):
            rec.write(CAN_FRAMES, tick / 1000.0, {"time_s": tick / 1000.0, "frames": tick_frames(tick)})
    c = can_load_from_log(path, 1e6)
    assert c["setup_frames"] == 0 and c["setup_bits"] == 0
    assert c["control_frames"] == c["frames"] == 2 * 150 + 50
    assert c["control_windows"] == 1  # 0.15 s: one full window, the half one left out
    assert c["control_peak_load_pct"] == pytest.approx(19.0)
    assert c["control_peak_phase"] == ""
