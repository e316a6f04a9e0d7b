"""A transmitter's frame compiled once per message: the values clamped to their DBC range, the
encoding, the E2E profile 2 CRC and the decoded values, as one straight-line function.

Why: ``TxAdapter.frame`` is the engine's most frequent path after the recording (every frame of
every step); as separate steps (a clamping loop, the positional encoder, the CRC function, the memo's
seed) it cost more than any other part of a frame in Python. The function generated here does the
same steps with the same arithmetic: the clamping of ``TxAdapter._frame_positional`` (its reference,
with ``_frame_dict``), the codec's generated encoder lines (``codec.encode_lines``), the CRC's
pair-table lookups (``e2e.crc8_lines``) and the decoder's expressions for the decoded values
(``codec.physical``); tests/test_can_fast_path.py checks it against the dict path for every DBC
message. It covers the testbed's frames (8 bytes, little-endian signals, the CRC a plain byte 0,
a data id 0..255); for any other message ``compile_frame`` gives None and the adapter keeps its
positional path. A value its bit field cannot carry makes the function return None: the adapter
then encodes that frame through cantools, which raises as before.
"""
from __future__ import annotations

from typing import Callable

from scenarios.can import e2e
from scenarios.can.codec import encode_lines, physical
from scenarios.can.database import MODE_SIGNAL, MessageSpec

#: ``frame(floats, counter, mode) -> (payload, clamped) | None``
FrameFunction = Callable[[list, int, int], "tuple[bytearray, list[str]] | None"]


def compile_frame(spec: MessageSpec, sources: list[tuple[str, int]],
                  ranges: list[tuple[str, int, float, float]], memo: dict | None) -> FrameFunction | None:
    """The frame function of one transmit adapter, or None where the message is not one it covers.

    ``sources``: (signal, index into the unit's outputs); ``ranges``: (signal, index, minimum,
    maximum) in the adapter's clamping order; ``memo``: ``CanDatabase.memo`` (or None), which gets
    the frame's entry as ``CanDatabase.seed`` writes it (the payload bytes, valid, the decoded values). The function takes the outputs as a
    list of floats, the frame's counter and mode, and returns the payload and the clamped signals.
    """
    codec = spec.codec
    if codec is None or spec.length != 8 or not 0 <= spec.data_id <= 0xFF:
        return None
    layout = {s.name: s for s in codec.signals}
    crc = layout.get("CRC")
    if (crc is None or any(s.big_endian for s in codec.signals)
            or (crc.shift, crc.length, crc.signed) != (0, 8, False) or not codec.plain("CRC")):
        return None
    e2e_fields = {"CRC": "0", "Counter": "counter", **({MODE_SIGNAL: "mode"} if spec.has_mode else {})}
    if set(e2e_fields) | {s for s, _ in sources} != set(layout) or len(sources) + len(e2e_fields) != len(layout):
        return None  # each signal once: the E2E fields and the mapped ones
    env: dict = {"_memo": memo}
    lines = ["def frame(floats, counter, mode):", "    clamped = []"]
    value_of = dict(e2e_fields)
    for k, (name, index, lo, hi) in enumerate(ranges):  # TxAdapter.signals' clamping, in its order
        env[f"_lo{k}"], env[f"_hi{k}"], env[f"_nan{k}"] = lo, hi, min(max(0.0, lo), hi)
        lines += [f"    x{k} = floats[{index}]",
                  f"    if not _lo{k} <= x{k} <= _hi{k}:  # also catches NaN",
                  f"        clamped.append({name!r})",
                  f"        x{k} = min(max(x{k}, _lo{k}), _hi{k}) if x{k} == x{k} else _nan{k}"]
        value_of[name] = f"x{k}"
    lines.append("    little = 0")
    lines += encode_lines(codec, value_of, frozenset(e2e_fields), "None", env)
    crc_lines, crc_env = e2e.crc8_lines("b", spec.data_id)
    env.update(crc_env)
    lines += ["    b = little.to_bytes(8, 'little')", *crc_lines,
              "    data = (little | crc).to_bytes(8, 'little')"]  # the CRC's byte was 0
    if memo is not None:  # the decoded values: the decoder's expressions of the raw values (the CRC's is crc)
        values = ", ".join(f"{s.name!r}: " + ("crc" if s.name == "CRC" else physical(s, f"r{i}"))
                           for i, s in enumerate(codec.signals))
        lines.append(f"    _memo[{spec.frame_id}] = (data, (True, {{{values}}}))  # CanDatabase.seed")
    lines.append("    return bytearray(data), clamped")
    exec(compile("\n".join(lines), f"<tx_frame {spec.name}>", "exec"), env)
    return env["frame"]
