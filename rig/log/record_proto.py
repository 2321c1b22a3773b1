"""Binary per-tick status channels of run log version 3: one protobuf message per record.

A status record of fixed fields (numbers and one state string) is written as a proto3 message
whose fixed-width fields (``double`` for numbers, ``sfixed64`` for integers) come first, in
field order, then the strings; every field is always written. Messages of one channel then
differ only in their values and in the length of the state string, so :meth:`RecordCodec.columns`
decodes a whole batch of them with a few numpy operations per field, straight from the chunk's
decompressed bytes (no bytes object, dict or JSON parse per message).

A record that does not fit the message (a field missing, another field added, a value of
another type: ``None``, a string where a number belongs, an integer beyond 64 bits; a bool
is packed as 0 or 1, an int in a ``double`` field as a float) is written whole as its JSON
text in field 15 ``json``, with no other field; a reader takes the record from it. Nothing a
writer hands over is lost, and a protobuf reader sees the defaults for the typed fields of
such a message.

The schema is a serialized ``google.protobuf.FileDescriptorSet`` (package ``rig``), so
mcap-protobuf-support, Foxglove and any protobuf decoder read the channel from the file alone.
"""

from __future__ import annotations

import json
import operator
import struct
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from rig.log import daq_proto
from rig.log.daq_proto import (LABEL_OPTIONAL, TYPE_DOUBLE, TYPE_SFIXED64, TYPE_STRING, BlockLayoutError,
                               field_descriptor, read_varint)

SCHEMA_ENCODING = "protobuf"
MESSAGE_ENCODING = "protobuf"

JSON_FIELD = 15
"""Field number of the ``json`` string that holds a record that does not fit the message."""

_KINDS = {"double": TYPE_DOUBLE, "sfixed64": TYPE_SFIXED64, "string": TYPE_STRING}


class RecordCodec:
    """Encoder and decoder of one status message (see the module's notes).

    Parameters
    ----------
    message_name : str
        The message's name in package ``rig``, e.g. ``MotorStatus`` (schema ``rig.MotorStatus``).
    fields : sequence of (str, str)
        ``(record key, kind)`` in field-number order (numbers 1, 2, ...; at most 14 fields),
        kind ``double``, ``sfixed64`` or ``string``. ``time_s`` is normally the first.
    """

    def __init__(self, message_name: str, fields: Sequence[tuple[str, str]]):
        if len(fields) >= JSON_FIELD:
            raise ValueError(f"a {message_name} message holds at most {JSON_FIELD - 1} fields")
        self.message_name = message_name
        self.schema_name = f"rig.{message_name}"
        self.fields = tuple(fields)
        self.names = tuple(name for name, _ in fields)
        self._kind = dict(fields)
        numbered = [(i + 1, name, kind) for i, (name, kind) in enumerate(fields)]
        self._fixed = [(number, name, kind) for number, name, kind in numbered if kind != "string"]
        self._strings = [(number, name) for number, name, kind in numbered if kind == "string"]
        self._fixed_size = 9 * len(self._fixed)
        self._head = struct.Struct("<" + "".join("Bd" if kind == "double" else "Bq" for _, _, kind in self._fixed))
        self._head_tags = [number << 3 | 1 for number, _, _ in self._fixed]
        self._keys = frozenset(self.names)
        self._fixed_names = tuple(name for _, name, _ in self._fixed)
        self._doubles = frozenset(name for _, name, kind in self._fixed if kind == "double")

    # -- writing ----------------------------------------------------------------------------
    def schema_data(self) -> bytes:
        """The serialized ``FileDescriptorSet`` of the message (MCAP schema data)."""
        descriptors = [field_descriptor(name, i + 1, LABEL_OPTIONAL, _KINDS[kind]) for i, (name, kind) in enumerate(self.fields)]
        descriptors.append(field_descriptor("json", JSON_FIELD, LABEL_OPTIONAL, TYPE_STRING))
        file_name = "rig/" + "".join("_" + c.lower() if c.isupper() else c for c in self.message_name).lstrip("_") + ".proto"
        return daq_proto.descriptor_set(file_name, self.message_name, descriptors)

    def encoder(self, fallback: Callable[[Mapping[str, Any]], bytes]) -> Callable[[Mapping[str, Any]], bytes]:
        """A function ``encode(record) -> bytes``.

        A record with exactly the message's keys, numbers where numbers belong (an int in a
        ``double`` field is stored as a float, a bool as 0 or 1) and strings where strings
        belong is written in the fixed layout; any other record as its JSON text.

        Parameters
        ----------
        fallback : callable
            ``fallback(record) -> bytes``: the JSON text of a record that does not fit (the
            recorder's ``encode_record``); what it raises, ``encode`` raises.
        """
        # the values packed with a zero byte before each, then the tags put in those bytes
        pack = struct.Struct("<" + "".join("xd" if kind == "double" else "xq" for _, _, kind in self._fixed)).pack
        tags = bytes(self._head_tags)
        getter = operator.itemgetter(*self._fixed_names)
        keys, strings = self._keys, self._strings
        string_fields = [(name, number << 3 | 2, {}) for number, name in strings]  # each with its cache of encodings
        json_tag = bytes([JSON_FIELD << 3 | 2])
        varint = daq_proto.varint

        def encode(record) -> bytes:
            if record.keys() == keys:
                try:
                    head = bytearray(pack(*getter(record)))
                except (struct.error, TypeError, OverflowError):  # None, a string, an int beyond 64 bits
                    head = None
                if head is not None:
                    head[0::9] = tags
                    for name, tag, cache in string_fields:
                        text = record[name]
                        field = cache.get(text) if text.__class__ is str else None
                        if field is None:
                            if text.__class__ is not str:
                                break
                            data = text.encode("utf-8")
                            field = bytes([tag]) + varint(len(data)) + data
                            if len(cache) < 256:  # a state takes a few values: encode each once
                                cache[text] = field
                        head += field
                    else:
                        return bytes(head)
            data = fallback(record)
            return json_tag + varint(len(data)) + data

        return encode

    # -- reading ----------------------------------------------------------------------------
    def columns(self, buf, starts: np.ndarray, ends: np.ndarray, names: Sequence[str]) -> dict[str, np.ndarray] | None:
        """The fields `names` of the messages ``buf[starts[i]:ends[i]]`` as numpy columns.

        Numbers are float64 (``double``) or int64 (``sfixed64``) arrays, strings str arrays.

        Returns
        -------
        dict of str to numpy.ndarray or None
            None if any message is not in the writer's layout (a ``json`` record, a foreign
            writer's field order): the caller then decodes the records one by one
            (:meth:`records`).
        """
        n = int(starts.size)
        sizes = ends - starts
        fixed = self._fixed_size
        if n == 0:
            return {name: np.array([], dtype=float if self._kind.get(name) != "string" else str) for name in names}
        if sizes.min() < fixed + 2 * len(self._strings):
            return None
        head = daq_proto.message_rows(buf, starts, fixed)
        tags = head[:, 0::9]
        if not np.array_equal(tags, np.broadcast_to(np.array(self._head_tags, dtype=np.uint8), tags.shape)):
            return None
        raw = np.frombuffer(buf, dtype=np.uint8)
        pos = starts + fixed
        string_spans = {}
        for number, name in self._strings:
            if np.any(raw[pos] != (number << 3 | 2)):
                return None
            length = raw[pos + 1].astype(np.int64)
            if np.any(length >= 128):  # a longer varint: the record-by-record path reads it
                return None
            string_spans[name] = (pos + 2, length)
            pos = pos + 2 + length
        if not np.array_equal(pos, ends):
            return None
        out = {}
        for name in names:
            kind = self._kind.get(name)
            if kind is None:
                return None
            if kind == "string":
                at, length = string_spans[name]
                values = np.empty(n, dtype=object)
                for size in np.unique(length).tolist():
                    rows = np.flatnonzero(length == size)
                    if size == 0:
                        values[rows] = ""
                        continue
                    chunk = daq_proto.message_rows(buf, at[rows], size).copy().view(f"S{size}").ravel()
                    values[rows] = np.char.decode(chunk, "utf-8")
                out[name] = np.array(values.tolist()) if n else np.array([], dtype=str)
                continue
            col = 9 * self._fixed_names.index(name) + 1
            out[name] = head[:, col:col + 8].copy().view("<f8" if kind == "double" else "<i8").ravel()
        return out

    def records(self, buf, starts: np.ndarray, ends: np.ndarray) -> list[dict]:
        """The messages ``buf[starts[i]:ends[i]]`` as the records the writer was given (dicts).

        A message in the writer's layout gives its fields in field order; a ``json`` message
        gives its JSON object. A field a foreign writer left out (proto3 drops defaults) gets its
        default (0, 0.0 or ""); unknown fields are skipped.

        Raises
        ------
        BlockLayoutError
            If a message does not parse as protobuf.
        ValueError
            If a ``json`` field is not JSON text of an object.
        """
        columns = self.columns(buf, starts, ends, self.names)
        if columns is not None:
            lists = [columns[name].tolist() for name in self.names]
            return [dict(zip(self.names, values)) for values in zip(*lists)]
        mem = bytes(buf)
        return [self._record(mem[a:b]) for a, b in zip(starts.tolist(), ends.tolist())]

    def _record(self, message: bytes) -> dict:
        values: dict[str, Any] = {}
        pos, end = 0, len(message)
        while pos < end:
            key, pos = read_varint(message, pos)
            number, wire = key >> 3, key & 7
            if wire == 1:
                if pos + 8 > end:
                    raise BlockLayoutError("a fixed64 field runs past the end of the message")
                raw = message[pos:pos + 8]
                pos += 8
                if 1 <= number <= len(self.fields):
                    name, kind = self.fields[number - 1]
                    values[name] = struct.unpack("<d" if kind == "double" else "<q", raw)[0]
            elif wire == 2:
                length, pos = read_varint(message, pos)
                if pos + length > end:
                    raise BlockLayoutError("a length-delimited field runs past the end of the message")
                data = message[pos:pos + length]
                pos += length
                if number == JSON_FIELD:
                    record = json.loads(data)
                    if not isinstance(record, dict):
                        raise ValueError("the json field of a status message is not a JSON object")
                    return record
                if 1 <= number <= len(self.fields) and self.fields[number - 1][1] == "string":
                    values[self.fields[number - 1][0]] = data.decode("utf-8")
            elif wire == 0:
                _, pos = read_varint(message, pos)
            elif wire == 5:
                pos += 4
            else:
                raise BlockLayoutError(f"unsupported protobuf wire type {wire}")
        defaults = {"double": 0.0, "sfixed64": 0, "string": ""}
        return {name: values.get(name, defaults[kind]) for name, kind in self.fields}


MOTOR_STATUS = RecordCodec("MotorStatus", (
    ("time_s", "double"),             # s since the start of the run (the tick)
    ("crank_angle_rad", "double"),    # rad
    ("crank_speed_rad_s", "double"),  # rad/s
    ("current_a", "double"),          # A
    ("state", "string"),
    ("fault_code", "sfixed64"),
    ("counter", "sfixed64"),
    ("age_s", "double"),              # s: age of the status frame at the tick
))
"""The ``/motor/status`` message of version 3 (docs/run-log-format.md, Version 3)."""

CODECS: dict[str, RecordCodec] = {MOTOR_STATUS.schema_name: MOTOR_STATUS}
"""Codecs by schema name: the reader decodes a protobuf channel whose schema is one of these."""

