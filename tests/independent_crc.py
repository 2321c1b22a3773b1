"""An independent CRC-8/AUTOSAR for the tests (a peer's implementation, not the project's)."""


def crc8_autosar(data: bytes) -> int:
    """CRC-8/AUTOSAR by the book, one bit at a time: poly 0x2F, init 0xFF, MSB first, xorout 0xFF
    (published check value: "123456789" -> 0xDF)."""
    crc = 0xFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x2F) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


def with_crc(frame_id: int, payload: bytes) -> bytes:
    """A frame's 8 data bytes: the 7 payload bytes, then the CRC over (id low byte, payload)."""
    assert len(payload) == 7
    return payload + bytes([crc8_autosar(bytes([frame_id & 0xFF]) + payload)])


def crc_right(arbitration_id: int, data: bytes) -> bool:
    """Whether an 8-byte frame carries the right CRC for its id."""
    return len(data) == 8 and data[7] == crc8_autosar(bytes([arbitration_id & 0xFF]) + data[:7])
