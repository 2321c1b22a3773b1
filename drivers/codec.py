"""Frame codecs compiled from the DBC at start-up: integer shifts and masks instead of cantools'
per-call bitstruct packing.

:func:`compile_codec` turns one ``cantools.database.can.Message`` into a :class:`FrameCodec`
that encodes and decodes exactly as ``Message.encode(values, scaling=True, padding=False,
strict=False)`` and ``Message.decode(data, decode_choices=False, scaling=True)`` do (the same
rounding, the same float arithmetic, the same multiplexer rules), about five times faster.
``tests/drivers/test_codec.py`` checks that frame by frame against cantools for every message
of the rig's DBC, edge values included.

Only what the rig's protocol uses is compiled: little-endian (Intel) integer signals, one
level of multiplexing, frames of at most 8 bytes. :func:`compile_codec` returns ``None`` for
anything else, and the caller keeps cantools for that message.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

#: Largest frame the compiled codecs handle, bytes (classic CAN).
MAX_FRAME_BYTES = 8


class CodecError(ValueError):
    """A value the frame cannot carry (out of its bits, unknown label, missing signal, unknown
    multiplexer id): where cantools raises ``EncodeError`` / ``DecodeError`` / ``KeyError``."""


@dataclass(frozen=True)
class _Signal:
    name: str
    shift: int
    mask: int
    length: int
    signed: bool
    #: "identity" (scale 1, offset 0: raw int), "linear" (raw * scale + offset)
    kind: str
    scale: float
    offset: float
    #: label -> raw value (the DBC's value table), empty without one
    numbers: Mapping[str, int]


def _compile_signal(signal) -> _Signal | None:
    conversion = signal.conversion
    inner = getattr(conversion, "_conversion", conversion)  # a value table wraps the scaling
    kind = type(inner).__name__
    if signal.byte_order != "little_endian" or getattr(conversion, "is_float", False):
        return None
    if kind == "IdentityConversion":
        kind, scale, offset = "identity", 1, 0
    elif kind == "LinearConversion":
        kind, scale, offset = "linear", inner.scale, inner.offset
    else:  # LinearIntegerConversion and others: not in the rig's DBC, cantools keeps them
        return None
    numbers = {}
    for raw, label in (conversion.choices or {}).items():
        numbers[str(label)] = int(raw)
    return _Signal(signal.name, signal.start, (1 << signal.length) - 1, signal.length,
                   bool(signal.is_signed), kind, scale, offset, numbers)


class FrameCodec:
    """Encoder and decoder of one message, compiled from its DBC definition into two Python
    functions with the message's constants written in (generated once, at start-up).

    Parameters
    ----------
    name : str
        The message's name.
    length : int
        Data bytes.
    signals : sequence of _Signal
        The signals present in every frame (the multiplexer among them).
    multiplexer : str or None
        Name of the multiplexer signal.
    muxed : mapping of int to sequence of _Signal
        The signals of each multiplexer id.
    """

    def __init__(self, name: str, length: int, signals, multiplexer: str | None, muxed):
        self.name = name
        self.length = length
        self._signals = tuple(signals)
        self._multiplexer = multiplexer
        self._muxed = {k: tuple(v) for k, v in sorted(muxed.items())}
        self._mux_signal = next((s for s in self._signals if s.name == multiplexer), None)
        self.source = self._source()
        namespace = {"CodecError": CodecError, "_bad": _bad, "_labels": self._labels}
        exec(compile(self.source, f"<codec {name}>", "exec"), namespace)  # noqa: S102 - our own text
        self._encode = namespace["encode"]
        self._decode = namespace["decode"]

    @property
    def _labels(self) -> dict[str, Mapping[str, int]]:
        return {s.name: s.numbers for s in self._all_signals()}

    def _all_signals(self):
        yield from self._signals
        for group in self._muxed.values():
            yield from group

    # -- the generated code -----------------------------------------------------------------
    @staticmethod
    def _encode_lines(s: _Signal, indent: str) -> list[str]:
        key = repr(s.name)
        if s.kind == "identity":
            number = "round(x)"
        else:  # cantools: round((value - offset) / scale)
            number = f"round((x - {s.offset!r}) / {s.scale!r})"
        label = f"_labels[{key}][x]" if s.numbers else f"_bad({key}, x)"
        if s.signed:
            lo, hi = -(1 << (s.length - 1)), (1 << (s.length - 1)) - 1
            put = f"w |= (r & {s.mask}) << {s.shift}"
        else:
            lo, hi = 0, s.mask
            put = f"w |= r << {s.shift}"
        return [f"{indent}x = values[{key}]",
                f"{indent}r = {label} if isinstance(x, str) else {number}",
                f"{indent}if not {lo} <= r <= {hi}: _bad({key}, r)",
                f"{indent}{put}"]

    @staticmethod
    def _decode_lines(s: _Signal, indent: str) -> list[str]:
        lines = [f"{indent}r = (w >> {s.shift}) & {s.mask}"]
        if s.signed:
            lines.append(f"{indent}if r >> {s.length - 1}: r -= {1 << s.length}")
        value = "r" if s.kind == "identity" else f"r * {s.scale!r} + {s.offset!r}"
        lines.append(f"{indent}out[{s.name!r}] = {value}")
        return lines

    def _source(self) -> str:
        enc = ["def encode(values):", "    w = 0", "    try:"]
        dec = ["def decode(data):",
               f"    if len(data) != {self.length}:",
               f"        raise CodecError(f'{self.name}: wrong data size {{len(data)}} instead of {self.length} bytes')",
               "    w = int.from_bytes(data, 'little')", "    out = {}"]
        for s in self._signals:
            enc += self._encode_lines(s, "        ")
            dec += self._decode_lines(s, "    ")
        if self._multiplexer is not None:
            key = repr(self._multiplexer)
            enc += [f"        m = values[{key}]",
                    f"        m = _labels[{key}].get(m, -1) if isinstance(m, str) else int(m)"]
            dec.append(f"    m = out[{key}]")
            for i, (mux_id, group) in enumerate(self._muxed.items()):
                branch = "if" if i == 0 else "elif"
                enc.append(f"        {branch} m == {mux_id}:")
                dec.append(f"    {branch} m == {mux_id}:")
                enc += [line for g in group for line in self._encode_lines(g, "            ")] or ["            pass"]
                dec += [line for g in group for line in self._decode_lines(g, "        ")] or ["        pass"]
            enc += ["        else:", f"            _bad({key}, values[{key}], 'no multiplexer id')"]
            dec += ["    else:", f"        raise CodecError(f'{self.name}: no multiplexer id {{m}}')"]
        enc += ["    except KeyError as e:",
                f"        raise CodecError(f'{self.name}: missing signal or unknown label {{e.args[0]!r}}') from None",
                "    except (TypeError, OverflowError, ValueError) as e:",
                "        if isinstance(e, CodecError):",
                "            raise",
                f"        raise CodecError(f'{self.name}: {{e}}') from e",
                f"    return w.to_bytes({self.length}, 'little')"]
        dec.append("    return out")
        return "\n".join(enc + [""] + dec) + "\n"

    # -- the interface ----------------------------------------------------------------------
    def encode(self, values: Mapping[str, Any]) -> bytes:
        """The frame's data bytes for ``values`` (physical values or labels).

        Parameters
        ----------
        values : mapping of str to int, float or str
            Every signal of the frame (of the selected multiplexer id); others are ignored.

        Returns
        -------
        bytes
            ``length`` bytes, unused bits zero.

        Raises
        ------
        CodecError
            A missing signal, an unknown label or multiplexer id, a value beyond its bits.
        """
        return self._encode(values)

    def decode(self, data: bytes | bytearray) -> dict[str, int | float]:
        """The signals of one frame, as cantools' ``decode(decode_choices=False, scaling=True)``
        gives them (raw ``int`` for unscaled signals, ``float`` for scaled ones), in its order.

        Raises
        ------
        CodecError
            Wrong length, or a multiplexer id the DBC does not define.
        """
        return self._decode(data)


def _bad(name: str, value: Any, what: str = "does not fit its bits or is no known label") -> None:
    raise CodecError(f"{name}: {value!r} {what}")


def compile_codec(message) -> FrameCodec | None:
    """Compile the codec of one DBC message.

    Parameters
    ----------
    message : cantools.database.can.Message

    Returns
    -------
    FrameCodec or None
        ``None`` when the message uses something the compiled codecs do not (big-endian or
        float signals, nested multiplexing, more than 8 bytes, container frames): cantools
        then stays in use for it.
    """
    if message.length > MAX_FRAME_BYTES or getattr(message, "is_container", False):
        return None
    plain, muxed, multiplexer = [], {}, None
    for signal in message.signals:
        compiled = _compile_signal(signal)
        if compiled is None:
            return None
        if signal.is_multiplexer:
            if multiplexer is not None or signal.multiplexer_ids:
                return None  # a second or nested multiplexer
            multiplexer = signal.name
        if signal.multiplexer_ids is None:
            plain.append(compiled)
        else:
            if signal.multiplexer_signal != multiplexer and multiplexer is not None:
                return None
            for mux_id in signal.multiplexer_ids:
                muxed.setdefault(int(mux_id), []).append(compiled)
    if multiplexer is not None:
        mux_signal = next(s for s in message.signals if s.name == multiplexer)
        for raw in (mux_signal.conversion.choices or {}):
            muxed.setdefault(int(raw), [])  # a named id without signals of its own (cantools)
        # muxed signals listed before their multiplexer in the DBC: check the parent of each
        for signal in message.signals:
            if signal.multiplexer_ids is not None and signal.multiplexer_signal != multiplexer:
                return None
    elif muxed:
        return None
    return FrameCodec(message.name, message.length, plain, multiplexer, muxed)
