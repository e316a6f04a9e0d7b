"""AUTOSAR E2E profile 2 protection of a CAN payload (CRC in byte 0, alive counter in byte 1).

The CRC is the profile's CRC-8H2F (polynomial 0x2F, initial value and final XOR 0xFF, not
reflected) over bytes 1.. of the payload and then the data id, computed from a 256-entry table
(an 8-byte frame from a 65536-entry table of byte pairs):
the same value as cantools' ``cantools.autosar.compute_profile2_crc`` (which runs crccheck bit by
bit in pure Python, several times slower), checked for every data id and counter in
tests/test_can_fast_path.py. This module also fixes how the testbed uses profile 2: one data id
per message (DBC attribute ``E2EDataID``), the counter in the low nibble of byte 1 counting 0..15.
"""
from __future__ import annotations

COUNTER_MODULO = 16  # profile 2: 4-bit alive counter
CRC8H2F_POLY = 0x2F


def _crc8h2f_table() -> tuple[int, ...]:
    """The CRC of each single byte (MSB first, no initial value): one lookup per payload byte."""
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ CRC8H2F_POLY) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


_TABLE = _crc8h2f_table()


def _pair_table(table: tuple[int, ...]) -> bytes:
    """The CRC after two bytes from ``crc``: ``pairs[(crc ^ first) << 8 | second]`` is
    ``table[table[crc ^ first] ^ second]``. Row ``a`` is ``table`` read at ``table[a] ^ b`` for
    every b: the identity row XORed with ``table[a]`` (one integer XOR) and translated by ``table``."""
    as_bytes = bytes(table)
    identity = int.from_bytes(bytes(range(256)), "big")
    ones = int.from_bytes(b"\x01" * 256, "big")
    return b"".join((identity ^ (ones * table[a])).to_bytes(256, "big").translate(as_bytes) for a in range(256))


_PAIRS = _pair_table(_TABLE)  # 64 KiB


def profile2_crc(payload: bytes | bytearray, data_id: int) -> int:
    """The profile 2 CRC of a payload of at least 2 bytes: CRC-8H2F over payload[1:] + data id,
    two bytes per lookup (the 8-byte frames' 7 bytes and data id in four)."""
    n = len(payload)
    if n < 2:
        raise ValueError(f"E2E profile 2 needs at least 2 payload bytes, got {n}")
    if n != 8 or not 0 <= data_id <= 0xFF:  # other lengths, and a data id cantools refuses, byte by byte
        return _bytewise(payload, data_id)
    pairs = _PAIRS
    crc = pairs[(0xFF ^ payload[1]) << 8 | payload[2]]
    crc = pairs[(crc ^ payload[3]) << 8 | payload[4]]
    crc = pairs[(crc ^ payload[5]) << 8 | payload[6]]
    return pairs[(crc ^ payload[7]) << 8 | data_id] ^ 0xFF


def crc8_lines(payload: str, data_id: int, out: str = "crc") -> tuple[list[str], dict]:
    """:func:`profile2_crc` of an 8-byte payload as source lines for a generated function
    (``scenarios/can/tx_frame.py``): ``<out> = profile2_crc(<payload>, data_id)``, the same four
    pair-table lookups without the call and its checks, and the names they use. The data id must be
    0..255 (the byte-wise path's other case)."""
    if not 0 <= data_id <= 0xFF:
        raise ValueError(f"data id {data_id} is not a byte")
    b = payload
    return [f"    {out} = _PAIRS[(0xFF ^ {b}[1]) << 8 | {b}[2]]",
            f"    {out} = _PAIRS[({out} ^ {b}[3]) << 8 | {b}[4]]",
            f"    {out} = _PAIRS[({out} ^ {b}[5]) << 8 | {b}[6]]",
            f"    {out} = _PAIRS[({out} ^ {b}[7]) << 8 | {data_id}] ^ 0xFF"], {"_PAIRS": _PAIRS}


def _bytewise(payload: bytes | bytearray, data_id: int) -> int:
    """:func:`profile2_crc` one table lookup per byte (the reference for the pair table)."""
    table, crc = _TABLE, 0xFF
    for byte in payload[1:]:
        crc = table[crc ^ byte]
    return table[crc ^ data_id] ^ 0xFF  # a data id beyond 0..255 fails, as in cantools


def expected_crc(payload: bytes | bytearray, data_id: int) -> int:
    """The profile 2 CRC of a payload (byte 0 is not part of it)."""
    return profile2_crc(payload, data_id)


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
