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
