"""Numbers as json.dumps writes them (``float.__repr__``, ``int.__repr__``), many in one call, by orjson.

Why: ``repr`` of a full-precision double takes CPython's dtoa bignum path (about 8 k instructions;
the plant truth has three per step); orjson writes a list of numbers in one call with a
shortest-round-trip algorithm (ryu), about a tenth of that. Both write the shortest digits that
read back as the same double; in plain decimal notation, which ``repr`` uses for 1e-4 <= |x| < 1e16
and zero, they write them the same way. Elsewhere they differ (orjson: ``0.00001``, ``1e16``, ``null``
for NaN, ``true``; repr: ``1e-05``, ``1e+16``, ``nan``, ``True``), so :func:`number_texts` looks at
orjson's text and gives up (None: the caller formats by its reference path) on anything but plain
decimals outside that range's edge: an exponent, ``null``/``true``/``false``, a string, a decimal
below 1e-4 (``0.0000...``), or a nested list of more than one. tests/test_number_text.py checks the texts against
``repr`` on millions of random doubles of every magnitude and the edge cases.
"""
from __future__ import annotations

from typing import Sequence

import orjson

_dumps = orjson.dumps
_E, _N, _QUOTE = b"e"[0], b"n"[0], b'"'[0]


def number_texts(values: Sequence[float | int]) -> list[bytes] | None:
    """Each value's json.dumps text (for Python floats and ints: its ``repr``) as ASCII bytes, or
    None where orjson's text might differ (then nothing is known: format each value yourself)."""
    try:
        text = _dumps(values)
    except TypeError:  # orjson.JSONEncodeError: not a number orjson knows (numpy scalars, ints past 64 bits)
        return None
    # e: an exponent or true/false; n: null (NaN, inf, None); '"': a string; 0.0000: below 1e-4 in
    # decimal. One byte is looked for as an int (``b"e" in text`` first tries the operand as an int
    # and raises and clears a TypeError, a few times the search's cost), a string with find.
    if _E in text or _N in text or _QUOTE in text or text.find(b"0.0000") >= 0:
        return None
    parts = text[1:-1].split(b",")
    # a nested list of two or more: more parts (one of one, [x], is json.dumps' text of it too)
    return parts if len(parts) == len(values) else None


def _repr_numbers(text: bytes) -> bytes:
    """orjson's compact JSON with every number it writes other than repr (an exponent, or a decimal
    below 1e-4: ``1e-5``, ``0.00001``) in repr's text. orjson's digits are the shortest that read
    back as the value, so ``repr(float(digits))`` is repr's text of the value itself."""
    parts = text.split(b",")  # no string holds a comma here (FlatDictJson checked the keys)
    for i, part in enumerate(parts):
        tail = part[part.rfind(b":") + 1:]  # the key and its colon off
        num = tail.lstrip(b"[").rstrip(b"]}")
        if num.startswith((b"0.0000", b"-0.0000")) or (_E in num and num not in (b"true", b"false")):
            start = len(part) - len(tail.lstrip(b"["))  # where num starts
            parts[i] = part[:start] + repr(float(num)).encode() + part[start + len(num):]
    return b",".join(parts)


class FlatDictJson:
    """``json.dumps(json_safe(values)).encode()`` of a dict of numbers, lists of numbers, booleans and
    None (the controller internals), by orjson: about a fifth of the json module's time for the
    TOAST unit's twenty numbers, most of that ``float.__repr__``'s bignum path.

    orjson writes such a dict as json.dumps does but for the separators (``,`` and ``:`` without
    the space), NaN / inf (``null``: json_safe's text for them too) and the numbers it writes with
    an exponent or as a decimal below 1e-4; those are put back through ``repr``. Anything else
    (a string value, a nested dict, a key that is no plain printable ASCII name, a number orjson
    refuses) gives None, and the caller encodes by the json module."""

    def __init__(self) -> None:
        # per key tuple seen: None (not plain names) or how many b"e" the keys' text holds
        self._keys: dict[tuple, int | None] = {}

    @staticmethod
    def _key_es(keys: tuple) -> int | None:
        if all(type(k) is str and k.isascii() and k.isprintable() and not any(c in k for c in '",:\\')
               for k in keys):
            return sum(k.count("e") for k in keys)
        return None

    def dumps(self, values: dict) -> bytes | None:
        keys = tuple(values)
        es = self._keys.get(keys, -1)
        if es == -1:
            if len(self._keys) >= 64:  # a unit whose keys keep changing: the cache stays small
                self._keys.clear()
            es = self._keys[keys] = self._key_es(keys)
        if es is None:
            return None
        try:
            text = _dumps(values)
        except TypeError:  # orjson.JSONEncodeError: a type it does not write (numpy scalars, big ints)
            return None
        if text.count(b'"') != 2 * len(keys):  # a string value or a nested dict's keys
            return None
        if text.count(b"e") != es or text.find(b"0.0000") >= 0:  # an exponent, a small decimal, true / false
            text = _repr_numbers(text)
        return text.replace(b",", b", ").replace(b":", b": ")
