"""Version 3's binary status channels (rig.log.record_proto): what the engine hands the recorder
comes back from the log as it was, in bulk (columns) and record by record, whatever the record."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rig.log.reader import RunLog
from rig.log.record_proto import MOTOR_STATUS
from rig.log.recorder import RunRecorder, encode_record


def _status(k: int) -> dict:
    return {"time_s": k / 1000, "crank_angle_rad": 0.01 * k, "crank_speed_rad_s": 10.0 + k,
            "current_a": 0 if k % 3 else 1.5, "state": "enabled" if k % 2 else "disabled",
            "fault_code": k % 4, "counter": k % 16, "age_s": 0.0005 * (k % 7)}


def _spans(messages: list[bytes]):
    sizes = np.array([len(m) for m in messages], dtype=np.int64)
    ends = np.cumsum(sizes)
    return b"".join(messages), ends - sizes, ends


def test_fitting_records_decode_in_bulk_to_what_was_written():
    encode = MOTOR_STATUS.encoder(encode_record)
    records = [_status(k) for k in range(40)]
    messages = [encode(r) for r in records]
    assert all(len(m) < len(encode_record(r)) for m, r in zip(messages, records))  # smaller than the JSON
    buf, starts, ends = _spans(messages)
    columns = MOTOR_STATUS.columns(buf, starts, ends, ("time_s", "crank_angle_rad", "state", "counter"))
    np.testing.assert_array_equal(columns["crank_angle_rad"], [r["crank_angle_rad"] for r in records])
    assert columns["state"].tolist() == [r["state"] for r in records]
    assert columns["counter"].dtype == np.int64 and columns["counter"].tolist() == [r["counter"] for r in records]
    assert MOTOR_STATUS.records(buf, starts, ends) == records


@pytest.mark.parametrize("odd", [
    {"age_s": None},                 # JSON null
    {"state": 3},                    # a number where a string belongs
    {"counter": 1.5},                # a float where an integer belongs
    {"extra_field_n": 2.0},          # a field the message does not have
    {"counter": 2 ** 70},            # an integer beyond 64 bits
])
def test_a_record_that_does_not_fit_is_kept_whole(odd):
    encode = MOTOR_STATUS.encoder(encode_record)
    records = [_status(k) for k in range(5)]
    records[2] = {**records[2], **odd}
    buf, starts, ends = _spans([encode(r) for r in records])
    assert MOTOR_STATUS.columns(buf, starts, ends, ("time_s",)) is None  # the bulk path declines ...
    assert MOTOR_STATUS.records(buf, starts, ends) == records  # ... and every record comes back as written


def test_a_missing_field_is_kept_whole_too():
    encode = MOTOR_STATUS.encoder(encode_record)
    record = _status(1)
    del record["age_s"]
    buf, starts, ends = _spans([encode(record)])
    assert MOTOR_STATUS.records(buf, starts, ends) == [record]


def test_version_3_and_2_logs_give_the_same_tables_and_records(tmp_path):
    """The same statuses through both formats: the columns are equal (NaN and null are NaN in
    both), the records too, but for a NaN: null (None) in version 2's JSON, NaN in version 3
    (the documented difference)."""
    records = [_status(k) for k in range(300)]
    records[100] = {**records[100], "age_s": None}
    records[150] = {**records[150], "crank_angle_rad": math.nan}
    records[200] = {**records[200], "note": "a field only this record has"}
    tables, dicts = {}, {}
    for version in ("2", "3"):
        path = tmp_path / f"v{version}.mcap"
        with RunRecorder(path, 10**18, {"test": "sine"}, "", rig_log_version=version) as rec:
            for r in records:
                rec.write("/motor/status", r["time_s"], dict(r))
        with RunLog.open(path) as log:
            assert log.metadata["rig_log_version"] == version
            tables[version] = log.topic_table("/motor/status", ("crank_angle_rad", "age_s", "state", "counter", "note"))
        with RunLog.open(path) as log:
            dicts[version] = log.records("/motor/status")
    for name in ("time_s", "crank_angle_rad", "age_s", "counter"):
        np.testing.assert_array_equal(tables["3"][name], tables["2"][name])
    assert math.isnan(tables["3"]["age_s"][100])
    assert tables["3"]["state"].tolist() == tables["2"]["state"].tolist()
    assert tables["3"]["note"].tolist() == tables["2"]["note"].tolist()
    assert dicts["3"][100]["age_s"] is None and dicts["2"][100]["age_s"] is None  # kept whole as JSON in both
    assert dicts["2"][150]["crank_angle_rad"] is None and math.isnan(dicts["3"][150]["crank_angle_rad"])
    for d in dicts.values():
        d[150]["crank_angle_rad"] = records[150]["crank_angle_rad"] = 0.0
    assert dicts["3"] == dicts["2"] == records
