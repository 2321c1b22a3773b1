"""The compiled frame codecs (drivers/codec.py) against cantools, frame by frame: every message of
the rig's DBC, random and edge values, every raw bit pattern's decode, the CRC and the counters
through drivers.protocol."""

import itertools
import math
import random

import cantools
import pytest

from drivers import protocol
from drivers.codec import CodecError, compile_codec

MESSAGES = protocol.message_names()


def _cantools_encode(message, values):
    try:
        return message.encode(values, scaling=True, padding=False, strict=False)
    except Exception as e:  # noqa: BLE001 - any refusal counts: the codec must refuse too
        return type(e)


def _codec_encode(codec, values):
    try:
        return codec.encode(values)
    except CodecError:
        return CodecError


def _mux_ids(message):
    mux = next((s for s in message.signals if s.is_multiplexer), None)
    if mux is None:
        return [None]
    ids = set(mux.conversion.choices or {})
    for s in message.signals:
        ids.update(s.multiplexer_ids or ())
    return sorted(ids)


def _selected(message, mux_id):
    return [s for s in message.signals
            if s.multiplexer_ids is None or (mux_id is not None and mux_id in s.multiplexer_ids)]


def _edge_values(signal):
    """Physical values at and around the ends of the signal's raw range and of its DBC range,
    and at the rounding boundaries between two raw steps."""
    scale, offset = signal.scale, signal.offset
    if signal.is_signed:
        lo_raw, hi_raw = -(1 << (signal.length - 1)), (1 << (signal.length - 1)) - 1
    else:
        lo_raw, hi_raw = 0, (1 << signal.length) - 1
    values = []
    for raw in (lo_raw, lo_raw + 1, 0, 1, hi_raw - 1, hi_raw, lo_raw - 1, hi_raw + 1):
        values.append(raw * scale + offset)
        values.append((raw + 0.5) * scale + offset)  # ties: Python's round (half to even)
        values.append((raw - 0.5) * scale + offset)
        values.append((raw + 0.4999) * scale + offset)
    for bound in (signal.minimum, signal.maximum):
        if bound is not None:
            values += [bound, math.nextafter(bound, math.inf), math.nextafter(bound, -math.inf)]
    return values


def _random_value(rng, signal):
    lo = signal.minimum if signal.minimum is not None else 0
    hi = signal.maximum if signal.maximum is not None else (1 << signal.length) - 1
    if signal.scale == 1 and signal.offset == 0:
        return rng.randint(int(lo), int(hi))
    return rng.uniform(lo, hi)


@pytest.mark.parametrize("name", MESSAGES)
def test_every_message_compiles(name):
    assert compile_codec(protocol.database().get_message_by_name(name)) is not None


@pytest.mark.parametrize("name", MESSAGES)
def test_encode_matches_cantools_on_random_and_edge_values(name):
    message = protocol.database().get_message_by_name(name)
    codec = compile_codec(message)
    rng = random.Random(name)
    checked = 0
    for mux_id in _mux_ids(message):
        signals = _selected(message, mux_id)
        for _ in range(300):
            values = {s.name: _random_value(rng, s) for s in signals}
            if mux_id is not None:
                mux = next(s for s in signals if s.is_multiplexer)
                values[mux.name] = mux_id
            assert _codec_encode(codec, values) == _cantools_encode(message, values), values
            checked += 1
        # every edge value of every signal, the others random; labels as str and as int
        base = {s.name: _random_value(rng, s) for s in signals}
        if mux_id is not None:
            base[next(s for s in signals if s.is_multiplexer).name] = mux_id
        for s in signals:
            if s.is_multiplexer:
                continue
            candidates = list(_edge_values(s))
            if s.choices:
                candidates += [str(label) for label in s.choices.values()] + ["no-such-label"]
            for value in candidates:
                values = dict(base, **{s.name: value})
                got, want = _codec_encode(codec, values), _cantools_encode(message, values)
                if isinstance(want, type):
                    assert got is CodecError, (s.name, value, want)  # both refuse
                else:
                    assert got == want, (s.name, value)
                checked += 1
    assert checked > 300


def test_a_missing_signal_or_an_unknown_multiplexer_id_is_refused():
    message = protocol.database().get_message_by_name(protocol.STRUT_SETPOINT)
    codec = compile_codec(message)
    with pytest.raises(CodecError):
        codec.encode({"SetpointKind": "valve", "Counter": 0, "Crc": 0})  # no valve currents
    with pytest.raises(CodecError):
        codec.encode({"SetpointKind": 9, "Counter": 0, "Crc": 0})
    # the selected id's signals only; the others are ignored, as cantools ignores them
    values = {"SetpointKind": "damper", "Counter": 3, "Crc": 0, "DamperCurrentVertical": 1.5,
              "DamperCurrentHorizontal": 0.25, "Damping": 100.0}
    assert codec.encode(values) == message.encode(values, strict=False)
    # "none" has no signals of its own and is still a valid id
    values = {"SetpointKind": "none", "Counter": 3, "Crc": 0}
    assert codec.encode(values) == message.encode(values, strict=False)


@pytest.mark.parametrize("name", MESSAGES)
def test_decode_matches_cantools_on_random_bytes(name):
    message = protocol.database().get_message_by_name(name)
    codec = compile_codec(message)
    rng = random.Random(name + "decode")
    patterns = [bytes(8), bytes([0xFF] * 8), bytes([0x80] * 8), bytes([0x7F] * 8)]
    patterns += [bytes(rng.getrandbits(8) for _ in range(8)) for _ in range(2000)]
    refused = 0
    for data in patterns:
        try:
            want = message.decode(data, decode_choices=False, scaling=True)
        except cantools.database.DecodeError:
            with pytest.raises(CodecError):
                codec.decode(data)
            refused += 1
            continue
        got = codec.decode(data)
        assert list(got.items()) == list(want.items()), data.hex()  # same values, same order
        assert [type(v) for v in got.values()] == [type(v) for v in want.values()]
    with pytest.raises(CodecError):
        codec.decode(bytes(7))
    if name == protocol.STRUT_SETPOINT:
        assert 0 < refused < len(patterns)  # SetpointKind 4..15 are no multiplexer id


def _old_encode(name, signals, fid):
    """drivers.protocol.encode as it was, through cantools (the reference)."""
    info = protocol._info(name)
    values = {k: (v if isinstance(v, str) else (int(v) if isinstance(v, int) else float(v)))
              for k, v in signals.items()}
    values[protocol.CRC_SIGNAL] = 0
    data = bytearray(info.message.encode(values, scaling=True, padding=False, strict=False))
    data[protocol.CRC_BYTE] = protocol.frame_crc(fid, data)
    return bytes(data)


def _old_decode(name, data):
    info = protocol._info(name)
    values = info.message.decode(bytes(data), decode_choices=False, scaling=True)
    del values[protocol.CRC_SIGNAL]
    for n in info.unit_scale_signals:
        if n in values:
            values[n] = float(values[n])
    for n, choices in info.enum_signals:
        values[n] = choices[values[n]]
    return values


@pytest.mark.parametrize("name", MESSAGES)
def test_protocol_frames_with_crc_and_counters_match_cantools(name):
    """Through drivers.protocol: the CRC in byte 7 for other node ids, every counter value,
    decoded labels and floats as before."""
    message = protocol.database().get_message_by_name(name)
    rng = random.Random(name + "protocol")
    node_ids = [None] if name == protocol.PC_HEARTBEAT else [None, 5, 100]
    for mux_id, node, counter in itertools.product(_mux_ids(message), node_ids, range(16)):
        fid = protocol.frame_id(name, node)
        signals = {s.name: _random_value(rng, s) for s in _selected(message, mux_id)
                   if s.name != protocol.CRC_SIGNAL}
        for s in _selected(message, mux_id):
            if s.choices and s.name != protocol.FAULT_SIGNAL:
                raw = mux_id if s.is_multiplexer else rng.choice(sorted(s.choices))
                signals[s.name] = str(s.choices[raw])
        signals[protocol.COUNTER_SIGNAL] = counter
        data = protocol.encode(name, signals, fid)
        assert data == _old_encode(name, signals, fid)
        assert protocol.crc_ok(fid, data)
        decoded = protocol.decode(name, data, fid)
        assert decoded == _old_decode(name, data)
        assert decoded[protocol.COUNTER_SIGNAL] == counter
        bad = bytearray(data)
        bad[protocol.CRC_BYTE] ^= 0x01
        with pytest.raises(protocol.ProtocolError):
            protocol.decode(name, bytes(bad), fid)
