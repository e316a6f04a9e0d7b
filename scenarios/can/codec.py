"""Message codecs compiled once from the DBC: the bit layout of each signal taken from cantools'
Message and Signal objects, so a frame is encoded or decoded with a few integer operations instead
of cantools' generic path (bitstruct formats, per-call dictionaries, range checks).

cantools stays the reader of the DBC and the reference: the scaling is cantools' own (its
conversion's formulas, ``round(v)`` and ``round((v - offset) / scale)``, inlined for identity and
linear conversions, its ``numeric_scaled_to_raw`` called for any other; raw x scale + offset for
decoding), each message gets an encoder and a decoder generated once as straight-line Python from
its layout (the loop versions stay as their reference), and tests/test_can_fast_path.py checks encode and
decode against ``Message.encode`` / ``Message.decode`` for every message of the DBC and for
synthetic ones (big-endian, unsigned, offsets, choices). A message this codec cannot lay out
(multiplexed, container, float signals) is not compiled: :func:`compile_message` returns None and
the caller keeps cantools.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from cantools.database.can import Message, Signal
from cantools.database.conversion import IdentityConversion, LinearConversion


@dataclass(frozen=True)
class SignalLayout:
    """Where one signal's raw bits sit in the payload read as one integer."""

    name: str
    shift: int  # bit position of the signal's least significant bit in that integer
    length: int
    signed: bool
    big_endian: bool  # read from the payload as a big-endian integer (Motorola), else little-endian
    scale: float | int
    offset: float | int
    choices: dict | None  # cantools' NamedSignalValue per raw value, for decode_choices
    to_raw: Callable[[float], int | float]  # cantools' conversion.numeric_scaled_to_raw (bound method)

    @property
    def mask(self) -> int:
        return (1 << self.length) - 1

    @property
    def raw_range(self) -> tuple[int, int]:
        if self.signed:
            return -(1 << (self.length - 1)), (1 << (self.length - 1)) - 1
        return 0, (1 << self.length) - 1


_ROUND, _LINEAR, _CANTOOLS = "round", "linear", "cantools"


def _raw_kind(sig: Signal) -> str:
    """How a physical value becomes raw, as cantools' conversion computes it: ``round(v)``
    (IdentityConversion), ``round((v - offset) / scale)`` (LinearConversion), or the conversion's
    own ``numeric_scaled_to_raw`` (LinearIntegerConversion's divmod path, anything else)."""
    conv = sig.conversion
    base = getattr(conv, "_conversion", conv)  # NamedSignalConversion: its linear conversion
    if conv.is_float:
        return _CANTOOLS
    if type(base) is IdentityConversion:
        return _ROUND
    if type(base) is LinearConversion:
        return _LINEAR
    return _CANTOOLS


def _layout(sig: Signal, length_bytes: int) -> SignalLayout:
    conv = sig.conversion
    big = sig.byte_order == "big_endian"
    if big:  # DBC start = the MSB in sawtooth numbering; count from the payload's first bit
        msb_from_start = 8 * (sig.start // 8) + (7 - sig.start % 8)
        shift = 8 * length_bytes - (msb_from_start + sig.length)
    else:
        shift = sig.start
    base = getattr(conv, "_conversion", conv)  # a NamedSignalConversion wraps the linear one
    return SignalLayout(sig.name, shift, sig.length, sig.is_signed, big, getattr(base, "scale", 1),
                        getattr(base, "offset", 0), conv.choices or None, conv.numeric_scaled_to_raw)


class MessageCodec:
    """Encode / decode one message like ``Message.encode(data, scaling=True, padding=False,
    strict=False)`` and ``Message.decode(data, decode_choices, scaling=True)``."""

    def __init__(self, message: Message):
        self.message = message
        self.length = message.length
        self.signals = tuple(_layout(s, message.length) for s in message.signals)
        self._little = tuple((s.name, s.shift, s.mask, s.signed, 1 << (s.length - 1), 1 << s.length, s.scale,
                              s.offset) for s in self.signals if not s.big_endian)
        self._big = tuple((s.name, s.shift, s.mask, s.signed, 1 << (s.length - 1), 1 << s.length, s.scale,
                           s.offset) for s in self.signals if s.big_endian)
        self._order = tuple(s.name for s in self.signals)  # cantools' key order of a decoded frame
        self._enc = tuple((s.name, _raw_kind(sig), s.scale, s.offset, s.to_raw, s.raw_range[0], s.raw_range[1], s.mask,
                           s.shift, s.big_endian) for s, sig in zip(self.signals, message.signals))
        self._choices = {s.name: s.choices for s in self.signals if s.choices}
        self._encode_fast = _generated_encoder(self, message)
        self._decode_fast = _generated_decoder(self)

    def encode(self, values: dict[str, float]) -> bytes:
        """The payload; a raw value beyond its bit field goes to cantools, which raises as before."""
        return self._encode_fast(values)

    def encoder(self, names: tuple[str, ...], ints: tuple[str, ...] = ()) -> Callable[..., bytes]:
        """An :meth:`encode` that takes the values of ``names`` (each of the message's signals once,
        in any order) as positional arguments: ``encoder(names)(*values)`` is
        ``encode(dict(zip(names, values)))`` without the dict (a transmitter's fixed signal order).
        ``ints``: signals the caller always passes as Python ints (the E2E CRC, counter and mode),
        whose ``round`` and type check are left out (an int is its own round; the raw range is
        still checked)."""
        self._check_names(names)
        return _generated_encoder(self, self.message, tuple(names), frozenset(ints))

    def encoder_decoded(self, names: tuple[str, ...], ints: tuple[str, ...] = ()) -> Callable[..., tuple]:
        """:meth:`encoder` that also gives the frame's :meth:`decode`, from the raw values it
        encoded (a raw value in its bit field decodes to itself, so ``raw * scale + offset`` is
        the decoder's own arithmetic): ``(payload, decoded)``; ``decoded`` is None where cantools
        encoded the frame (a value beyond its bit field)."""
        self._check_names(names)
        return _generated_encoder(self, self.message, tuple(names), frozenset(ints), decoded=True)

    def _check_names(self, names: tuple[str, ...]) -> None:
        if sorted(names) != sorted(self._order):
            raise ValueError(f"message {self.message.name}: the encoder needs each of {list(self._order)} once, got {list(names)}")

    def plain(self, name: str) -> bool:
        """Whether a signal's physical value is its raw integer itself (scale 1, offset 0, ints)."""
        s = next(s for s in self.signals if s.name == name)
        return _plain(s)

    def decode(self, payload: bytes | bytearray, decode_choices: bool = False) -> dict:
        """The physical values, in the DBC's signal order (cantools raises on a wrong length)."""
        if decode_choices:
            return self._decode_loop(payload, True)
        return self._decode_fast(payload)

    def _fallback_encode(self, values: dict[str, float]) -> bytes:
        return self.message.encode(values, scaling=True, padding=False, strict=False)

    def _fallback_decode(self, payload: bytes | bytearray) -> dict:
        return self.message.decode(bytes(payload), decode_choices=False, scaling=True)

    def _encode_loop(self, values: dict[str, float]) -> bytes:
        """What the generated encoder does, signal by signal (the reference for its source)."""
        little = big = 0
        for name, kind, scale, offset, to_raw, lo, hi, mask, shift, is_big in self._enc:
            v = values[name]
            if not isinstance(v, (int, float)):  # a choice name or NamedSignalValue: cantools' own path
                return self.message.encode(values, scaling=True, padding=False, strict=False)
            if kind is _ROUND:
                raw = round(v)
            elif kind is _LINEAR:
                raw = round((v - offset) / scale)
            else:
                raw = to_raw(v)
            if not lo <= raw <= hi:
                return self.message.encode(values, scaling=True, padding=False, strict=False)
            if is_big:
                big |= (raw & mask) << shift
            else:
                little |= (raw & mask) << shift
        n = self.length
        if not big:
            return little.to_bytes(n, "little")
        return (int.from_bytes(little.to_bytes(n, "little"), "big") | big).to_bytes(n, "big")

    def _decode_loop(self, payload: bytes | bytearray, decode_choices: bool = False) -> dict:
        """What the generated decoder does, signal by signal, and the choices."""
        if len(payload) != self.length:
            return self.message.decode(bytes(payload), decode_choices=decode_choices, scaling=True)
        out = {}
        for fields, byteorder in ((self._little, "little"), (self._big, "big")):
            if not fields:
                continue
            word = int.from_bytes(payload, byteorder)
            for name, shift, mask, signed, half, full, scale, offset in fields:
                raw = (word >> shift) & mask
                if signed and raw >= half:
                    raw -= full
                out[name] = raw * scale + offset
        if self._big:
            out = {name: out[name] for name in self._order}
        if decode_choices and self._choices:
            for name, choices in self._choices.items():
                raw = self._raw(payload, name)
                if raw in choices:
                    out[name] = choices[raw]
        return out

    def _raw(self, payload: bytes | bytearray, name: str) -> int:
        s = next(s for s in self.signals if s.name == name)
        word = int.from_bytes(payload, "big" if s.big_endian else "little")
        raw = (word >> s.shift) & s.mask
        return raw - (1 << s.length) if s.signed and raw >= 1 << (s.length - 1) else raw


def _plain(s: SignalLayout) -> bool:
    """The decoder gives the raw integer itself (no float arithmetic)."""
    return type(s.scale) is int and type(s.offset) is int and s.scale == 1 and s.offset == 0


def physical(s: SignalLayout, raw: str) -> str:
    """The decoder's expression of a signal's value from its raw integer ``raw``: cantools'
    ``raw * scale + offset``, the raw integer itself for a plain signal, and without ``+ 0`` where
    adding an int 0 cannot change the value: x + 0 is x for every int and for every float but
    -0.0, and raw * scale is never -0.0 for a positive scale (0 * scale is +0.0)."""
    if _plain(s):
        return raw
    if type(s.offset) is int and s.offset == 0 and s.scale > 0:
        return f"{raw} * {s.scale!r}"
    return f"{raw} * {s.scale!r} + {s.offset!r}"


def _generated_encoder(codec: MessageCodec, message: Message, names: tuple[str, ...] | None = None,
                       ints: frozenset[str] = frozenset(), decoded: bool = False) -> Callable[..., bytes]:
    """``codec._encode_loop`` as straight-line Python for this message's layout (one function per
    message, its constants inlined: float literals are ``repr`` of cantools' own scale and offset,
    so the arithmetic is the same), built once from the DBC like a namedtuple's class. With
    ``names`` the function takes those signals' values as positional arguments instead of a dict;
    the signals in ``ints`` are passed as ints (no ``round``, no type check). With ``decoded`` it
    returns ``(payload, decode(payload))``, the decoded values made from the raw values (the
    generated decoder's expressions), or ``(payload, None)`` where cantools encoded."""
    if names is None:
        lines = ["def encode(values):"]
        value_of = {name: f"values[{name!r}]" for name in codec._order}
        fallback = "_fallback(values)"
    else:
        args = ", ".join(f"a{i}" for i in range(len(names)))
        lines = [f"def encode({args}):"]
        value_of = {name: f"a{i}" for i, name in enumerate(names)}
        fallback = f"_fallback(dict(zip(_names, ({args},))))"
    if decoded:
        fallback = f"({fallback}, None)"
    lines.append("    little = big = 0")
    env: dict = {"_fallback": codec._fallback_encode, "_names": names}
    lines += encode_lines(codec, value_of, ints, fallback, env)
    n = codec.length
    ret = ""
    if decoded:  # the generated decoder's values, of the raw values just encoded (a raw value in range decodes to itself)
        ret = ", {" + ", ".join(f"{s.name!r}: {physical(s, f'r{i}')}" for i, s in enumerate(codec.signals)) + "}"
    lines += ["    if not big:", f"        return little.to_bytes({n}, 'little'){ret}",
              f"    return (int.from_bytes(little.to_bytes({n}, 'little'), 'big') | big).to_bytes({n}, 'big'){ret}"]
    exec(compile("\n".join(lines), f"<codec {message.name}.encode>", "exec"), env)
    return env["encode"]


def encode_lines(codec: MessageCodec, value_of: dict[str, str], ints: frozenset[str], fallback: str,
                 env: dict) -> list[str]:
    """The generated encoder's body for each signal, for a function that generates more around it
    (``scenarios/can/tx_frame.py``): the raw value ``r<i>`` of signal i (cantools' scaling) from the
    expression ``value_of[name]``, its range check (else ``return <fallback>``) and its bits OR-ed
    into ``little`` or ``big`` (both start at 0). ``ints``: signals whose expression is always an
    int (no round, no type check). Names the lines use go into ``env``."""
    env["_num"], env["_fround"] = (int, float), float.__round__
    lines = []
    for i, (name, kind, scale, offset, to_raw, lo, hi, mask, shift, is_big) in enumerate(codec._enc):
        trusted = name in ints and kind in (_ROUND, _LINEAR) and scale == 1 and offset == 0
        if trusted and value_of[name] == "0" and lo <= 0 <= hi:  # a constant 0 (the CRC before it is known)
            lines.append(f"    r{i} = 0")
            continue
        if trusted:  # round(v) and round((v - 0) / 1) of an int are the int itself
            lines.append(f"    r{i} = {value_of[name]}")
        elif kind is _ROUND or kind is _LINEAR:
            # a float first (isinstance's tuple check only for the other types), rounded by
            # float.__round__, the method round() looks up for it (the lookup costs more than the rounding)
            # v - 0 is v itself for an int offset 0 (ints and floats, -0.0 included)
            shifted = "v" if kind is _ROUND else (
                f"v / {scale!r}" if type(offset) is int and offset == 0 else f"(v - {offset!r}) / {scale!r}")
            lines += [f"    v = {value_of[name]}", "    if type(v) is float:", f"        r{i} = _fround({shifted})",
                      "    elif isinstance(v, _num):", f"        r{i} = round({shifted})",
                      "    else:", f"        return {fallback}"]
        else:
            env[f"_to_raw{i}"] = to_raw
            lines += [f"    v = {value_of[name]}", "    if type(v) is not float and not isinstance(v, _num):",
                      f"        return {fallback}", f"    r{i} = _to_raw{i}(v)"]
        lines += [f"    if not {lo} <= r{i} <= {hi}:", f"        return {fallback}",
                  f"    {'big' if is_big else 'little'} |= (r{i} & {mask}) << {shift}"]
    return lines


def _generated_decoder(codec: MessageCodec) -> Callable[[bytes | bytearray], dict]:
    """``codec._decode_loop`` without choices, as straight-line Python (see _generated_encoder)."""
    lines = ["def decode(payload):", f"    if len(payload) != {codec.length}:", "        return _fallback(payload)"]
    for order, group in (("little", [s for s in codec.signals if not s.big_endian]),
                         ("big", [s for s in codec.signals if s.big_endian])):
        if group:
            lines.append(f"    w_{order} = int.from_bytes(payload, {order!r})")
    values = []
    for i, s in enumerate(codec.signals):
        lines.append(f"    r{i} = (w_{'big' if s.big_endian else 'little'} >> {s.shift}) & {s.mask}")
        if s.signed:
            lines += [f"    if r{i} >= {1 << (s.length - 1)}:", f"        r{i} -= {1 << s.length}"]
        values.append(f"{s.name!r}: {physical(s, f'r{i}')}")
    lines.append("    return {" + ", ".join(values) + "}")
    env: dict = {"_fallback": codec._fallback_decode}
    exec(compile("\n".join(lines), f"<codec {codec.message.name}.decode>", "exec"), env)
    return env["decode"]


def compile_message(message: Message) -> MessageCodec | None:
    """The compiled codec, or None for a message only cantools handles (see the module docstring)."""
    if message.is_container or message.is_multiplexed() or any(s.is_float for s in message.signals):
        return None
    return MessageCodec(message)
