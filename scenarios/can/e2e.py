"""AUTOSAR E2E profile 2 protection of a CAN payload (CRC in byte 0, alive counter in byte 1).

The CRC itself comes from cantools' AUTOSAR end-to-end helpers; this module only fixes how the
testbed uses them: one data id per message (DBC attribute ``E2EDataID``), the counter in the low
nibble of byte 1 counting 0..15.
"""
from __future__ import annotations

from functools import lru_cache

from cantools.autosar.end_to_end import compute_profile2_crc

COUNTER_MODULO = 16  # profile 2: 4-bit alive counter


@lru_cache(maxsize=256)
def _crc(payload: bytes, data_id: int) -> int:
    """cantools' profile 2 CRC, memoised: sender, receiver and recorder tap check the same bytes
    within a step, so two of three computations are cache hits (crccheck is pure Python)."""
    value = compute_profile2_crc(payload, data_id)
    if value is None:  # only for payloads shorter than 2 bytes
        raise ValueError(f"E2E profile 2 needs at least 2 payload bytes, got {len(payload)}")
    return value


def expected_crc(payload: bytes | bytearray, data_id: int) -> int:
    """The profile 2 CRC of a payload (byte 0 is not part of it)."""
    p = bytes(payload)
    return _crc(b"\x00" + p[1:], data_id)


def protect(payload: bytes | bytearray, data_id: int) -> bytearray:
    """Return the payload with byte 0 set to the profile 2 CRC over bytes 1.. and the data id."""
    out = bytearray(payload)
    if len(out) < 2:
        raise ValueError(f"E2E profile 2 needs at least 2 payload bytes, got {len(out)}")
    out[0] = expected_crc(out, data_id)
    return out


def crc_ok(payload: bytes | bytearray, data_id: int) -> bool:
    """True when byte 0 holds the profile 2 CRC of the rest of the payload."""
    return len(payload) >= 2 and payload[0] == expected_crc(payload, data_id)


def counter_of(payload: bytes | bytearray) -> int:
    """The alive counter of a profile 2 payload."""
    return payload[1] & 0x0F


def next_counter(counter: int) -> int:
    return (counter + 1) % COUNTER_MODULO


def counter_delta(previous: int, current: int) -> int:
    """Frames advanced since `previous` (1 = in sequence, 0 = repeated, >1 = frames lost)."""
    return (current - previous) % COUNTER_MODULO
