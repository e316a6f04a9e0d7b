"""AUTOSAR E2E profile 2 protection of a CAN payload (CRC in byte 0, alive counter in byte 1).

The CRC itself comes from cantools' AUTOSAR end-to-end helpers; this module only fixes how the
testbed uses them: one data id per message (DBC attribute ``E2EDataID``), the counter in the low
nibble of byte 1 counting 0..15.
"""
from __future__ import annotations

from cantools.autosar.end_to_end import apply_profile2_crc, check_profile2_crc, compute_profile2_crc

COUNTER_MODULO = 16  # profile 2: 4-bit alive counter


def protect(payload: bytes | bytearray, data_id: int) -> bytearray:
    """Return the payload with byte 0 set to the profile 2 CRC over bytes 1.. and the data id."""
    protected = apply_profile2_crc(bytes(payload), data_id)
    if protected is None:  # only for payloads shorter than 2 bytes
        raise ValueError(f"E2E profile 2 needs at least 2 payload bytes, got {len(payload)}")
    return protected


def crc_ok(payload: bytes | bytearray, data_id: int) -> bool:
    """True when byte 0 holds the profile 2 CRC of the rest of the payload."""
    return bool(check_profile2_crc(bytes(payload), data_id))


def expected_crc(payload: bytes | bytearray, data_id: int) -> int:
    value = compute_profile2_crc(bytes(payload), data_id)
    if value is None:
        raise ValueError(f"E2E profile 2 needs at least 2 payload bytes, got {len(payload)}")
    return value


def counter_of(payload: bytes | bytearray) -> int:
    """The alive counter of a profile 2 payload."""
    return payload[1] & 0x0F


def next_counter(counter: int) -> int:
    return (counter + 1) % COUNTER_MODULO


def counter_delta(previous: int, current: int) -> int:
    """Frames advanced since `previous` (1 = in sequence, 0 = repeated, >1 = frames lost)."""
    return (current - previous) % COUNTER_MODULO
