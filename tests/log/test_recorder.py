"""The run log: RunRecorder writes it, RunLog and the plain mcap library read it back."""

from __future__ import annotations

import json
import shutil
import threading
import time

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

import rig.log.recorder
from rig.analysis.rig_tests import analyze_run
from rig.config import load_config
from rig.errors import RunLogError, SafetyStop
from rig.log.export import export_run
from rig.log.recorder import RIG_LOG_VERSION, RunRecorder
from rig.log.reader import RunLog
from rig.log.topics import TOPIC_SCHEMAS
from rig.run.runner import RECORDER_QUEUE_RECORDS, run_experiment
from rig.run.subscribers import RecorderSubscriber
from rig.studies.bench_log import recorder_cost

START_NS = 1_700_000_000_123_456_789
CONFIG = "backend: sim\ncontrol_rate_hz: 1000\n"
META = {"test": "sine", "case": "fixed", "seed": 7, "clock": "virtual", "control_rate_hz": 1000, "daq_rate_hz": 5000}


def _accel_block(k: int, n: int = 5, rate: float = 5000.0, offset_s: float = 0.0, channels=("body_accel_g", "wheel_accel_g", "road_accel_g")):
    idx = k * n
    t = idx / rate
    rec = {"first_sample_index": idx, "sample_rate_hz": rate, "overrun": False}
    for c, name in enumerate(channels):
        rec[name] = [float(c * 1000 + idx + j) for j in range(n)]
    return offset_s + t, rec


def _write_all_topics(path, ticks: int = 300, version: str = RIG_LOG_VERSION, **recorder_options):
    with RunRecorder(path, START_NS, META, CONFIG, rig_log_version=version, **recorder_options) as rec:
        rec.write("/phase", 0.0, {"name": "settle", "event": "start"})
        for k in range(ticks):
            t = k / 1000
            rec.write("/daq/accel", *_accel_block(k))
            rec.write("/motor/command", t, {"mode": "torque", "torque_nm": 0.5 + k})
            rec.write("/strut/command", t, {"mode": "lock", "position_m": 0.12})
            rec.write("/motor/status", t, {"crank_angle_rad": 0.01 * k, "crank_speed_rad_s": 10.0, "current_a": 1.5,
                                            "state": "run", "fault_code": 0, "counter": k % 16, "age_s": 0.0005})
            rec.write("/strut/status", t, {"position_m": 0.12, "velocity_mps": 0.0, "force_n": -3.0 * k,
                                            "state": "locked", "fault_code": 0, "counter": k % 16, "age_s": 0.0})
            if k % 5 == 0:
                rec.write("/strut/drive", t, {"current_a": 0.01 * k, "counter": (k // 5) % 16, "age_s": 0.001})
            rec.write("/can/frames", t, {"frames": [{"time_s": t, "id": 0x181, "data": "0a0b", "dir": "rx"},
                                                     {"time_s": t, "id": 0x201, "data": "ff", "dir": "tx"}]})
            rec.write("/loop/timing", t, {"tick": k, "lateness_s": 1e-5 * k, "compute_s": 2e-4, "overrun": k == 5})
            if k % 100 == 0:
                rec.write("/loop/clock", t, {"tick": k, "wall_time_ns": START_NS + 2_000_000_000 + k * 1_000_000})
        rec.write("/phase", 0.1, {"name": "settle", "event": "end"})
        rec.write("/safety/event", 0.1, {"action": "indicate", "reason": "body_accel_g 2.5 above 2",
                                         "signal": "body_accel_g", "value": 2.5, "threshold": 2.0,
                                         "level": "soft"})
        rec.write("/run/summary", ticks / 1000, {"ticks": ticks, "result": "ok"})
    return rec


def _wire(buf: bytes):
    """(field number, wire type, value) of every field of a protobuf message: a generic parser
    of the protobuf wire format, independent of rig.log.daq_proto (varint, i64, len and i32)."""
    pos, out = 0, []

    def varint():
        nonlocal pos
        value, shift = 0, 0
        while True:
            b = buf[pos]
            pos += 1
            value |= (b & 0x7F) << shift
            shift += 7
            if not b & 0x80:
                return value

    while pos < len(buf):
        key = varint()
        field, wire = key >> 3, key & 7
        if wire == 0:
            value = varint()
        elif wire == 1:
            value, pos = buf[pos:pos + 8], pos + 8
        elif wire == 2:
            n = varint()
            value, pos = buf[pos:pos + n], pos + n
        elif wire == 5:
            value, pos = buf[pos:pos + 4], pos + 4
        else:
            raise AssertionError(f"wire type {wire}")
        out.append((field, wire, value))
    return out


def _proto_decoder(descriptor_set: bytes):
    """Decode messages of the one message type of a FileDescriptorSet into a dict, as a generic
    protobuf reader does: field names, numbers and types from the descriptor (double, sfixed64,
    bool; packed repeated doubles), nothing from our code."""
    (file,) = [v for f, _, v in _wire(descriptor_set) if f == 1]
    fd = _wire(file)
    assert dict((f, v) for f, _, v in fd if f in (2, 12)) == {2: b"rig", 12: b"proto3"}
    (message,) = [v for f, _, v in fd if f == 4]
    md = _wire(message)
    assert [v for f, _, v in md if f == 1] in ([b"DaqAccel"], [b"MotorStatus"])
    fields = {}
    for f, _, v in md:
        if f == 2:
            d = {k: val for k, _, val in _wire(v)}
            fields[d[3]] = (d[1].decode(), d[4], d[5])  # number -> name, label, type
    import struct

    def decode(data: bytes) -> dict:
        out = {}
        for number, wire, value in _wire(data):
            name, label, type_ = fields[number]
            if type_ == 1 and label == 3:  # packed repeated double
                out[name] = list(struct.unpack(f"<{len(value) // 8}d", value))
            elif type_ == 1:
                out[name] = struct.unpack("<d", value)[0]
            elif type_ == 16:
                out[name] = struct.unpack("<q", value)[0]
            elif type_ == 8:
                out[name] = bool(value)
            elif type_ == 9:
                out[name] = value.decode()
            else:
                raise AssertionError(f"type {type_}")
        return out

    return decode


class _DecoderFactory:
    """A minimal decoder, as a user of the plain mcap library would write it: JSON, and protobuf
    from the schema's FileDescriptorSet."""

    def decoder_for(self, message_encoding, schema):
        if message_encoding == "json":
            return lambda data: json.loads(data)
        if message_encoding == "protobuf" and schema.encoding == "protobuf":
            return _proto_decoder(schema.data)
        return None


def test_round_trip_of_every_topic(tmp_path):
    path = tmp_path / "run.mcap"
    rec = _write_all_topics(path, ticks=300)
    assert rec.written_count == 2 + 300 * 7 + 300 // 5 + 300 // 100 + 1 + 1 and rec.dropped_count == 0
    with RunLog.open(path) as log:
        assert log.metadata["rig_log_version"] == RIG_LOG_VERSION
        assert log.metadata["seed"] == "7" and log.metadata["test"] == "sine"
        assert log.start_time_ns == START_NS
        assert log.config_yaml == CONFIG

        accel = log.accel()
        assert accel.channel_names == ("body_accel_g", "wheel_accel_g", "road_accel_g")
        assert len(accel) == 1500 and accel.sample_rate_hz == 5000.0
        np.testing.assert_allclose(accel.time_s, np.arange(1500) / 5000.0, atol=1e-12)
        np.testing.assert_array_equal(accel.body_accel_g, np.arange(1500.0))
        np.testing.assert_array_equal(accel["road_accel_g"], 2000.0 + np.arange(1500.0))
        assert accel.gaps == 0 and accel.overrun_blocks == 0

        motor = log.topic_table("/motor/status", ["crank_angle_rad", "state", "counter", "age_s"])
        np.testing.assert_allclose(motor["time_s"], np.arange(300) / 1000)
        np.testing.assert_allclose(motor["crank_angle_rad"], 0.01 * np.arange(300))
        assert motor["state"][0] == "run" and motor["counter"].dtype.kind == "i"
        strut = log.topic_table("/strut/status")
        assert set(strut) >= {"time_s", "position_m", "velocity_mps", "force_n", "state", "fault_code", "counter", "age_s"}
        np.testing.assert_allclose(strut["force_n"], -3.0 * np.arange(300))
        cmd = log.topic_table("/motor/command", ["mode", "torque_nm"])
        np.testing.assert_allclose(cmd["torque_nm"], 0.5 + np.arange(300))
        assert log.topic_table("/strut/command", ["position_m"])["position_m"][-1] == 0.12
        timing = log.topic_table("/loop/timing", ["tick", "overrun"])
        np.testing.assert_array_equal(timing["tick"], np.arange(300))
        assert timing["overrun"].sum() == 1 and timing["overrun"][5]
        frames = log.records("/can/frames")
        assert len(frames) == 300 and frames[3]["frames"][1] == {"time_s": 0.003, "id": 0x201, "data": "ff", "dir": "tx"}

        assert [(m.name, m.event, m.time_s) for m in log.phases()] == [("settle", "start", 0.0), ("settle", "end", 0.1)]
        assert log.phase_span("settle") == (0.0, 0.1)
        summary = log.summary()
        assert summary["ticks"] == 300 and summary["result"] == "ok"
        assert summary["recorder"]["dropped_records"] == 0 and summary["recorder"]["written_records"] == rec.written_count
        assert log.topics["/daq/accel"] == 300


@pytest.mark.parametrize("version", ["1", "2", "3"])
def test_plain_mcap_library_reads_it_without_our_code(tmp_path, version):
    path = tmp_path / "run.mcap"
    _write_all_topics(path, ticks=50, version=version)
    try:  # optional: the JSON channels are also validated against their schemas when it is installed
        import jsonschema
    except ImportError:
        jsonschema = None
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[_DecoderFactory()])
        summary = reader.get_summary()
        assert summary.chunk_indexes, "the file must be chunked and indexed"
        assert {c.compression for c in summary.chunk_indexes} <= {"zstd", ""}
        topics = {ch.topic: ch for ch in summary.channels.values()}
        vehicle_only = {"/strut/setpoint", "/strut/travel", "/controller/state", "/sim/truth"}
        assert set(topics) == set(TOPIC_SCHEMAS) - vehicle_only
        for ch in topics.values():
            schema = summary.schemas[ch.schema_id]
            if ch.topic == "/daq/accel" and version != "1":
                assert ch.message_encoding == "protobuf" and schema.encoding == "protobuf"
                assert schema.name == "rig.DaqAccel"
                continue
            if ch.topic == "/motor/status" and version == "3":
                assert ch.message_encoding == "protobuf" and schema.encoding == "protobuf"
                assert schema.name == "rig.MotorStatus"
                continue
            assert ch.message_encoding == "json" and schema.encoding == "jsonschema"
            assert schema.name.startswith("rig.")
            json.loads(schema.data)
        validators = {cid: jsonschema.Draft7Validator(json.loads(summary.schemas[ch.schema_id].data))
                      for cid, ch in summary.channels.items() if ch.message_encoding == "json" and jsonschema}
        n, blocks, statuses = 0, [], []
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            if channel.id in validators:
                validators[channel.id].validate(decoded)
            if channel.topic == "/daq/accel":
                blocks.append(decoded)
            if channel.topic == "/motor/status":
                statuses.append(decoded)
            assert message.log_time == START_NS + round(decoded["time_s"] * 1e9)
            n += 1
        assert n == 2 + 50 * 7 + 50 // 5 + 1 + 1 + 1
        # the DAQ blocks decode to the records written, in either encoding
        assert [{k: b[k] for k in sorted(b)} for b in blocks] == [
            {k: v for k, v in sorted({"time_s": t, **rec}.items())} for t, rec in map(_accel_block, range(50))]
        # and the motor's statuses to the records written (version 3: protobuf, from the schema alone)
        assert statuses == [{"time_s": k / 1000, "crank_angle_rad": 0.01 * k, "crank_speed_rad_s": 10.0, "current_a": 1.5,
                             "state": "run", "fault_code": 0, "counter": k % 16, "age_s": 0.0005} for k in range(50)]
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
        assert metadata["run"]["rig_log_version"] == version
        assert metadata["run"]["start_time_ns"] == str(START_NS)
        assert all(isinstance(v, str) for v in metadata["run"].values())
        assert metadata["config"]["yaml"] == CONFIG
        attachments = list(reader.iter_attachments())
        assert [(a.name, a.media_type, a.data) for a in attachments] == [("config.yaml", "application/yaml", CONFIG.encode())]


def test_accel_channels_come_from_the_record_and_time_base_from_sample_indices(tmp_path):
    path = tmp_path / "two.mcap"
    names = ("left_accel_g", "right_accel_g")
    with RunRecorder(path, START_NS, META, CONFIG) as rec:
        for k in range(4):
            if k == 2:
                continue  # a lost block: a gap of 5 samples
            t, block = _accel_block(k, n=5, rate=1000.0, offset_s=0.25, channels=names)
            block["overrun"] = k == 3
            rec.write("/daq/accel", t, block)
    with RunLog.open(path) as log:
        accel = log.accel()
        assert accel.channel_names == names
        assert log.channel_metadata("/daq/accel")["accel_channels"] == ",".join(names)
        expected_index = np.r_[0:10, 15:20]
        np.testing.assert_allclose(accel.time_s, 0.25 + expected_index / 1000.0, atol=1e-12)
        assert accel.gaps == 1 and accel.overrun_blocks == 1 and accel.n_blocks == 3


def test_blocks_written_out_of_order_are_sorted_and_absent_topics_are_empty(tmp_path):
    path = tmp_path / "order.mcap"
    with RunRecorder(path, 0, META, CONFIG) as rec:
        for k in (1, 0, 2):
            rec.write("/daq/accel", *_accel_block(k, n=2, rate=100.0))
    with RunLog.open(path) as log:
        accel = log.accel()
        np.testing.assert_array_equal(accel.body_accel_g, np.arange(6.0))
        np.testing.assert_allclose(accel.time_s, np.arange(6) / 100.0, atol=1e-12)
        assert log.records("/strut/status") == [] and log.phases() == [] and log.summary() != {}
        assert log.topic_table("/strut/status", ["force_n"])["force_n"].size == 0


def test_non_finite_and_numpy_values(tmp_path):
    path = tmp_path / "nan.mcap"
    with RunRecorder(path, 0, {"test": "sine"}, "") as rec:
        rec.write("/loop/timing", 0.0, {"tick": np.int64(0), "lateness_s": float("nan"), "compute_s": np.float64(1e-4)})
        rec.write("/loop/timing", 0.001, {"tick": 1, "lateness_s": 2e-5, "compute_s": float("inf")})
        rec.write("/daq/accel", 0.0, {"first_sample_index": 0, "sample_rate_hz": 1000.0, "overrun": False,
                                       "body_accel_g": np.array([1.0, np.nan]), "road_accel_g": np.array([0.5, 0.25])})
    with RunLog.open(path) as log:
        timing = log.topic_table("/loop/timing", ["tick", "lateness_s", "compute_s"])
        assert np.isnan(timing["lateness_s"][0]) and timing["lateness_s"][1] == 2e-5
        assert timing["compute_s"][0] == 1e-4 and np.isnan(timing["compute_s"][1])
        accel = log.accel()
        assert accel.body_accel_g[0] == 1.0 and np.isnan(accel.body_accel_g[1])
    # the JSON channels stay standard JSON: the stdlib parser in strict mode accepts every message
    with open(path, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages():
            if channel.message_encoding == "json":
                json.loads(message.data, parse_constant=lambda c: pytest.fail(f"non-standard JSON {c}"))


def test_a_record_that_cannot_be_encoded_is_dropped_not_fatal(tmp_path):
    path = tmp_path / "bad.mcap"
    rec = RunRecorder(path, 0, {"test": "sine"}, "")
    rec.write("/loop/timing", 0.0, {"tick": 0})
    rec.write("/loop/timing", 0.001, {"tick": object()})
    rec.write("/loop/timing", float("nan"), {"tick": 1})  # no log time: dropped, the writer lives on
    rec.write("/loop/timing", -1.0, {"tick": 1})  # before the Unix epoch (start_time_ns 0)
    rec.write("/loop/timing", 1e11, {"tick": 1})  # beyond MCAP's 64-bit nanoseconds
    rec.write("/loop/timing", 0.002, {"tick": 2})
    with pytest.warns(RuntimeWarning, match="4 record"):
        rec.close()
    assert rec.encode_errors == 4 and rec.dropped_count == 4
    with RunLog.open(path) as log:
        np.testing.assert_array_equal(log.topic_table("/loop/timing", ["tick"])["tick"], [0, 2])
        assert log.summary()["recorder"]["encode_errors"] == 4


def test_chunks_are_closed_every_flush_period_of_log_time(tmp_path):
    path = tmp_path / "flush.mcap"
    with RunRecorder(path, START_NS, META, CONFIG, flush_period_s=0.1) as rec:
        for k in range(1000):
            rec.write("/loop/timing", k / 1000, {"tick": k})
    with open(path, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    spans_s = [(c.message_end_time - c.message_start_time) / 1e9 for c in chunks]
    assert len(chunks) >= 9
    assert max(spans_s) <= 0.1 + 1e-9


def test_same_records_give_the_same_bytes(tmp_path):
    _write_all_topics(tmp_path / "a.mcap", ticks=40)
    _write_all_topics(tmp_path / "b.mcap", ticks=40)
    assert (tmp_path / "a.mcap").read_bytes() == (tmp_path / "b.mcap").read_bytes()


def _stalled_recorder(path, **kwargs):
    """A recorder whose writer thread blocks on its first record until `release` is set."""
    rec = RunRecorder(path, START_NS, META, CONFIG, **kwargs)
    entered, release = threading.Event(), threading.Event()
    original = rec._write_one

    def stalled(topic, time_s, record):
        entered.set()
        release.wait(10)
        original(topic, time_s, record)

    rec._write_one = stalled
    return rec, entered, release


def test_full_queue_drops_and_counts_without_blocking(tmp_path):
    path = tmp_path / "drop.mcap"
    rec, entered, release = _stalled_recorder(path, queue_size=10, on_full="drop")
    assert rec.write("/loop/timing", 0.0, {"tick": 0})
    assert entered.wait(5)  # the writer thread holds record 0
    accepted = [rec.write("/loop/timing", k / 1000, {"tick": k}) for k in range(1, 11)]
    t0 = time.perf_counter()
    refused = [rec.write("/loop/timing", k / 1000, {"tick": k}) for k in range(11, 16)]
    elapsed_s = time.perf_counter() - t0
    assert all(accepted) and not any(refused)
    assert rec.dropped_count == 5
    assert elapsed_s < 0.05, "a full queue must not block the caller"
    release.set()
    rec.write("/run/summary", 0.02, {"ticks": 16})
    rec.close()
    with RunLog.open(path) as log:
        np.testing.assert_array_equal(log.topic_table("/loop/timing", ["tick"])["tick"], np.arange(11))
        summary = log.summary()
        assert summary["ticks"] == 16
        assert summary["recorder"]["dropped_records"] == 5 and summary["recorder"]["written_records"] == 12


def test_block_mode_waits_and_loses_nothing(tmp_path):
    path = tmp_path / "block.mcap"
    rec, entered, release = _stalled_recorder(path, queue_size=3, on_full="block")
    rec.write("/loop/timing", 0.0, {"tick": 0})
    assert entered.wait(5)
    threading.Timer(0.05, release.set).start()
    t0 = time.perf_counter()
    for k in range(1, 20):
        rec.write("/loop/timing", k / 1000, {"tick": k})
    assert time.perf_counter() - t0 >= 0.04  # it waited for the writer
    rec.close()
    assert rec.dropped_count == 0
    with RunLog.open(path) as log:
        np.testing.assert_array_equal(log.topic_table("/loop/timing", ["tick"])["tick"], np.arange(20))


def test_close_is_idempotent_and_late_writes_are_dropped(tmp_path):
    rec = RunRecorder(tmp_path / "c.mcap", 0, {"test": "drop"}, "")
    rec.close()
    rec.close()
    assert rec.closed
    assert rec.write("/phase", 0.0, {"name": "x", "event": "start"}) is False
    assert rec.dropped_count == 1


def test_metadata_version_and_values(tmp_path):
    with pytest.raises(ValueError, match="rig_log_version"):
        RunRecorder(tmp_path / "v.mcap", 0, {"rig_log_version": "4"}, "")
    with pytest.raises(RunLogError, match="cannot create"):
        RunRecorder(tmp_path / "no" / "such" / "dir.mcap", 0, {}, "")
    with RunRecorder(tmp_path / "m.mcap", 5, {"flag": True, "rate": 1000.0, "none": None}, "") as rec:
        pass
    assert rec.metadata == {"flag": "true", "rate": "1000.0", "none": "", "rig_log_version": RIG_LOG_VERSION, "start_time_ns": "5"}


# -- broken and foreign files ------------------------------------------------------------------


def test_truncated_finished_file(tmp_path):
    good = tmp_path / "good.mcap"
    _write_all_topics(good, ticks=200)
    data = good.read_bytes()
    for cut in (1, 100, len(data) // 2):
        bad = tmp_path / f"cut{cut}.mcap"
        bad.write_bytes(data[:-cut])
        with pytest.raises(RunLogError, match="truncated") as info:
            RunLog.open(bad)
        message = str(info.value)
        assert str(bad) in message and "\n" not in message
        assert "writer did not finish" in message and "rig recover" in message and "--out FIXED.mcap" in message


def test_file_whose_writer_never_finished(tmp_path):
    path = tmp_path / "live.mcap"
    rec = RunRecorder(path, START_NS, META, CONFIG, flush_period_s=0.1)
    for k in range(500):
        rec.write("/loop/timing", k / 1000, {"tick": k})
    deadline = time.monotonic() + 5
    while rec.written_count < 500 and time.monotonic() < deadline:
        time.sleep(0.005)
    killed = tmp_path / "killed.mcap"
    shutil.copyfile(path, killed)  # the file as a killed process would have left it
    rec.close()
    assert killed.stat().st_size > 1000  # flushed chunks are on disk
    with pytest.raises(RunLogError, match=r"killed\.mcap: the log is truncated \(the writer did not finish it\)"):
        RunLog.open(killed)
    with RunLog.open(path) as log:  # the finished original is fine
        assert log.topics["/loop/timing"] == 500


def test_foreign_mcap_is_refused(tmp_path):
    path = tmp_path / "foreign.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("x", "jsonschema", b"{}")
        cid = w.register_channel("/x", "json", sid)
        w.add_message(cid, 1, b"{}", 1)
        w.add_metadata("something", {"a": "b"})
        w.finish()
    with pytest.raises(RunLogError, match="foreign.mcap: is an MCAP file but not a run log of this project"):
        RunLog.open(path)


def test_other_version_is_refused(tmp_path):
    path = tmp_path / "v4.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        w.add_metadata("run", {"rig_log_version": "4"})
        w.finish()
    with pytest.raises(RunLogError, match="version '4' is not supported"):
        RunLog.open(path)


def test_missing_empty_and_non_mcap_files(tmp_path):
    with pytest.raises(RunLogError, match="nope.mcap: no such run log"):
        RunLog.open(tmp_path / "nope.mcap")
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    with pytest.raises(RunLogError, match="is empty"):
        RunLog.open(empty)
    text = tmp_path / "notes.mcap"
    text.write_text("time_s,body_accel_g\n0,1\n")
    with pytest.raises(RunLogError, match="notes.mcap: is not an MCAP file"):
        RunLog.open(text)
    with pytest.raises(RunLogError, match="is a directory"):
        RunLog.open(tmp_path)


# -- corrupt files: only ever a one-line RunLogError -------------------------------------------

SHORT_DROP = {"tests": {"drop": {"settle_s": 0.2, "lock_s": 0.1, "lift_s": 0.3, "record_s": 0.6}}}


@pytest.fixture(scope="module")
def real_log(tmp_path_factory):
    """A short drop run of the simulated rig, as `rig run` writes it (zstd chunks)."""
    path = tmp_path_factory.mktemp("real") / "drop.mcap"
    run_experiment(load_config(overrides=SHORT_DROP), "drop", "passive", path)
    return path


def _chunk_spans(path, topic=None):
    """(start, length, compression) of every chunk (holding `topic`, if given), in file order."""
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    ids = {cid for cid, ch in summary.channels.items() if ch.topic == topic}
    return sorted((c.chunk_start_offset, c.chunk_length, c.compression) for c in summary.chunk_indexes
                  if topic is None or ids & set(c.message_index_offsets))


def _flipped(src, dst, offset, n=64):
    data = bytearray(src.read_bytes())
    for i in range(offset, min(offset + n, len(data))):
        data[i] ^= 0xFF
    dst.write_bytes(bytes(data))
    return dst


def _same_content(path_a, path_b) -> bool:
    """Whether two run logs hold the same samples and records on every topic."""
    with RunLog.open(path_a) as a, RunLog.open(path_b) as b:
        if a.topics != b.topics:
            return False
        accel_a, accel_b = a.accel(), b.accel()
        if not (np.array_equal(accel_a.time_s, accel_b.time_s) and all(
                np.array_equal(accel_a.channels[k], accel_b.channels[k], equal_nan=True)
                for k in accel_b.channels)):
            return False
        return all(a.records(t) == b.records(t) for t in b.topics if t != "/daq/accel")


def _every_reading_path(path, tmp_path):
    """Call every reading path on `path`; return the RunLogErrors (anything else propagates)."""
    errors = []
    try:
        with RunLog.open(path) as log:
            for read in (log.accel, log.phases, log.summary, log.attachments,
                         lambda: [log.topic_table(t) for t in log.topics]):
                try:
                    read()
                except RunLogError as e:
                    errors.append(e)
    except RunLogError as e:
        errors.append(e)
    for call in (lambda: analyze_run(path), lambda: export_run(path, "csv", tmp_path / "out.csv", force=True),
                 lambda: export_run(path, "mat", tmp_path / "out.mat", force=True)):
        try:
            call()
        except RunLogError as e:
            errors.append(e)
    return errors


def test_a_flipped_chunk_is_corrupt_on_every_reading_path(real_log, tmp_path):
    # version 3 keeps the DAQ blocks with the records and the per-tick bulk in chunks of its
    # own: flip one of each kind
    spans = _chunk_spans(real_log, "/phase")  # chunks of the phase markers hold the samples and statuses too
    assert len(spans) >= 3
    start, length, compression = spans[len(spans) // 2]
    assert compression == "zstd" and start > 1000
    assert start in {s[0] for s in _chunk_spans(real_log, "/daq/accel")}
    tick_spans = [s for s in _chunk_spans(real_log, "/loop/timing") if s[0] > start]
    tick_start, tick_length, _ = tick_spans[0]
    assert tick_start not in {s[0] for s in spans}
    bad = _flipped(real_log, tmp_path / "bad0.mcap", start + length // 2)
    bad = _flipped(bad, tmp_path / "bad.mcap", tick_start + tick_length // 2)
    pattern = rf"bad\.mcap: the run log is corrupt \(chunk at offset {start}: "
    with RunLog.open(bad) as log:  # the summary is intact: the file opens
        with pytest.raises(RunLogError, match=rf"corrupt \(chunk at offset {tick_start}: "):
            log.topic_table("/loop/timing", ("lateness_s",))
        for read in (log.accel, log.phases, lambda: log.topic_table("/motor/status")):
            with pytest.raises(RunLogError, match=rf"corrupt \(chunk at offset {start}: "):
                read()
    (start_s, length_s, _), = _chunk_spans(real_log, "/run/summary")
    bad_summary = _flipped(real_log, tmp_path / "bad_summary.mcap", start_s + length_s // 2, n=8)
    with RunLog.open(bad_summary) as log, pytest.raises(RunLogError, match=r"the run log is corrupt \(chunk at"):
        log.summary()
    with pytest.raises(RunLogError, match=pattern) as info:
        analyze_run(bad)
    assert "\n" not in str(info.value)
    with pytest.raises(RunLogError, match=pattern):
        export_run(bad, "csv", tmp_path / "bad.csv")
    assert not (tmp_path / "bad.csv").exists()


@pytest.mark.parametrize("compression", ["none", "lz4"])
def test_corrupt_uncompressed_and_lz4_chunks(tmp_path, monkeypatch, compression):
    """Uncompressed data is caught by the chunk CRC, lz4 by the decompressor (or the CRC)."""
    good = tmp_path / "good.mcap"
    if compression == "none":
        monkeypatch.setattr(rig.log.recorder, "_HAVE_ZSTD", False)
        _write_all_topics(good, ticks=300)
    else:
        src = tmp_path / "src.mcap"
        _write_all_topics(src, ticks=300)
        with open(src, "rb") as f, open(good, "wb") as g:
            reader = make_reader(f)
            summary = reader.get_summary()
            w = Writer(g, compression=CompressionType.LZ4)
            w.start("quarter-car-rig", "test")
            sids = {sid: w.register_schema(s.name, s.encoding, s.data) for sid, s in summary.schemas.items()}
            cids = {cid: w.register_channel(c.topic, c.message_encoding, sids[c.schema_id], c.metadata)
                    for cid, c in summary.channels.items()}
            for m in reader.iter_metadata():
                w.add_metadata(m.name, m.metadata)
            for _, channel, msg in reader.iter_messages():
                w.add_message(cids[channel.id], msg.log_time, msg.data, msg.publish_time, msg.sequence)
            w.finish()
    with RunLog.open(good) as log:  # the original reads back
        assert len(log.accel()) == 1500
    start, length, kind = _chunk_spans(good)[0]
    assert kind == ("" if compression == "none" else "lz4")
    bad = _flipped(good, tmp_path / "bad.mcap", start + length // 2, n=8)
    with RunLog.open(bad) as log:
        with pytest.raises(RunLogError, match="the run log is corrupt") as info:
            log.accel()
    if compression == "none":
        assert "CRC mismatch of its data" in str(info.value)


def test_a_corrupt_summary_is_refused_at_open(real_log, tmp_path):
    with open(real_log, "rb") as f:
        f.seek(-(8 + 29), 2)
        footer = f.read(29)
    summary_start = int.from_bytes(footer[9:17], "little")
    bad = _flipped(real_log, tmp_path / "bad.mcap", summary_start + 40, n=1)
    with pytest.raises(RunLogError, match=r"bad\.mcap: the run log is corrupt \(CRC mismatch of the summary section\)"):
        RunLog.open(bad)


def test_only_run_log_errors_come_out_of_bad_files(real_log, tmp_path):
    data = real_log.read_bytes()
    n = len(data)
    cases = {"empty": b""}
    for frac in (0.05, 0.3, 0.5, 0.77, 0.999):
        cases[f"cut{frac}"] = data[: int(n * frac)]
    for frac in (0.0005, 0.01, 0.2, 0.4, 0.5, 0.6, 0.8, 0.95, 0.999):
        b = bytearray(data)
        at = int(n * frac)
        b[at : at + 4] = bytes(x ^ 0xA5 for x in b[at : at + 4])
        cases[f"flip{frac}"] = bytes(b)
    refused = 0
    for name, content in cases.items():
        path = tmp_path / f"{name}.mcap"
        path.write_bytes(content)
        errors = _every_reading_path(path, tmp_path)  # anything but a RunLogError fails the test
        for e in errors:
            assert str(path) in str(e) and "\n" not in str(e), (name, str(e))
        refused += bool(errors)
        if not errors:
            # a flip the readers do not notice (e.g. in a message index's unused time field)
            # must not have changed a single value they read
            assert name.startswith("flip"), name
            assert _same_content(path, real_log), name
    assert refused >= len(cases) - 4  # most flips land in checked (CRC, zstd, index) bytes
    as_dir = tmp_path / "dir.mcap"
    as_dir.mkdir()
    errors = _every_reading_path(as_dir, tmp_path)
    assert len(errors) == 4 and all("is a directory" in str(e) for e in errors)  # open, analyze, 2 exports


# -- reading in one pass: columns, extra metadata ---------------------------


def test_extra_metadata_records(tmp_path):
    path = tmp_path / "run.mcap"
    rec = _write_all_topics(path, ticks=20)
    with RunLog.open(path) as log:
        final = log.extra_metadata("recorder")
        assert final["written_records"] == str(rec.written_count) and final["dropped_records"] == "0"
        assert log.extra_metadata("recovery") is None and log.extra_metadata("run") is None
        assert "recorder" in log.extra_metadata_names
        final["written_records"] = "x"  # a copy: the log's record is unchanged
        assert log.extra_metadata("recorder")["written_records"] == str(rec.written_count)


def test_columns_decoded_chunk_by_chunk_equal_columns_of_the_records(tmp_path):
    """Nulls, missing fields, ints then floats, strings: the same columns as built from every record."""
    path = tmp_path / "mixed.mcap"
    with RunRecorder(path, START_NS, META, CONFIG, flush_period_s=0.01) as rec:
        for k in range(60):  # 6 chunks of 10 records
            t = k / 1000
            value = k if k < 20 else (None if k == 33 else k + 0.5)
            record = {"value": value, "state": "run" if k % 2 else "idle", "flag": k % 3 == 0, "wide": k * 10 ** 3}
            if k == 45:
                del record["state"]
            rec.write("/strut/status", t, record)
            rec.write("/motor/status", t, {"crank_angle_rad": 0.1 * k, "age_s": 0 if k < 30 else 0.001})
    fields = ["value", "state", "flag", "wide"]
    with RunLog.open(path) as log:
        assert len({c.chunk_start_offset for c in log._summary.chunk_indexes}) >= 5
        direct = log.topic_table("/strut/status", fields)
        motor = log.topic_table("/motor/status", ["crank_angle_rad", "age_s"])
    with RunLog.open(path) as log:
        log.records("/strut/status")  # cached as records: topic_table builds from them
        from_records = log.topic_table("/strut/status", fields)
    for f in ["time_s", *fields]:
        assert direct[f].dtype == from_records[f].dtype, f
        np.testing.assert_array_equal(direct[f], from_records[f])
    assert np.isnan(direct["value"][33]) and direct["value"][19] == 19 and direct["value"][21] == 21.5
    assert direct["state"][45] == "" and direct["state"][1] == "run" and direct["flag"].dtype == bool
    assert motor["age_s"].dtype.kind == "f" and motor["age_s"][0] == 0 and motor["age_s"][-1] == 0.001
    np.testing.assert_allclose(motor["crank_angle_rad"], 0.1 * np.arange(60))


def test_a_run_error_survives_a_failing_log_and_carries_its_note(tmp_path):
    """The run's own error (here a safety stop) is what leaves the recorder's context even when
    the log cannot be finished; the log's failure rides along as a note (the CLI prints both)."""
    with pytest.raises(SafetyStop) as info:
        with RunRecorder(tmp_path / "run.mcap", START_NS, META, CONFIG) as rec:
            rec.error = OSError(28, "No space left on device")
            raise SafetyStop("supervisor: body_accel_g above 5 g; the rig was stopped safely")
    assert any("writing the run log failed" in note for note in info.value.__notes__)


def _loop_records(n_ticks):
    for k in range(n_ticks):
        t = k / 1000
        yield "/motor/command", t, {"time_s": t, "mode": "torque", "torque_nm": 1.0}
        yield "/loop/timing", t, {"time_s": t, "tick": k, "lateness_s": 0.0, "compute_s": 1e-4, "overrun": False}


@pytest.mark.parametrize("clock", ["wall", "virtual"])
def test_the_run_log_subscriber_stamps_every_100th_tick_of_a_wall_clock_run(tmp_path, clock):
    """/loop/clock: the Unix time at which the loop published tick 0, 100, 200, ... (wall-clock runs only)."""
    path = tmp_path / f"{clock}.mcap"
    before_ns = time.time_ns()
    with RunRecorder(path, START_NS, {**META, "clock": clock}, CONFIG) as rec:
        sub = RecorderSubscriber(rec)
        for topic, t, record in _loop_records(250):
            sub.on_record(topic, t, record)
    after_ns = time.time_ns()
    with RunLog.open(path) as log:
        assert log.topics["/loop/timing"] == 250
        if clock == "virtual":
            assert "/loop/clock" not in log.topics
            return
        stamps = log.records("/loop/clock")
    assert [s["tick"] for s in stamps] == [0, 100, 200]
    assert [s["time_s"] for s in stamps] == [0.0, 0.1, 0.2]
    walls = [s["wall_time_ns"] for s in stamps]
    assert before_ns <= walls[0] <= walls[1] <= walls[2] <= after_ns


def test_the_recorder_benchmark_writes_every_record_through_the_runs_queue(tmp_path):
    """rig bench --only recorder-cpu sets the recorder up as a virtual-clock run does (300 records)."""
    figures = recorder_cost(tmp_path, n_ticks=300)
    # per tick: DAQ block, strut status, both commands, frames, timing; motor status every 2nd, drive every 5th
    assert figures["records"] == 300 * 6 + 150 + 60 and figures["dropped_records"] == 0
    assert figures["queue_size"] == RECORDER_QUEUE_RECORDS and 0 < figures["max_queue_depth"] <= RECORDER_QUEUE_RECORDS
    assert figures["loop_us"] > 0 and figures["total_us"] >= figures["loop_us"]
