"""number_texts (orjson's shortest float text) against repr, the reference the recordings' JSON was
written with: where it answers it must give repr's bytes for every value, and it must answer for
the plain-decimal range the engine's values live in (else the fast path is never taken). Also the
recorder's truth row through it against json.dumps."""
from __future__ import annotations

import json
import math
import os
import random
import struct

from scenarios.recording.number_text import FlatDictJson, number_texts
from scenarios.recording.recorder import JsonRow, json_safe

EDGES = [0.0, -0.0, 1e-4, -1e-4, 1.0000000000000002e-4, 9.999999999999999e-05, 1e-5, 1e16, 9999999999999998.0,
         1e15, 123456789012345.6, 1e16 - 2, 1.2345678901234567e16, 5e-324, 2.2250738585072014e-308,
         1.7976931348623157e308, 0.1, 0.3, 2 / 3, 1 / 3, 100.0, 10.00001, 0.0001234, 3.141592653589793,
         float("nan"), float("inf"), -float("inf"), 1, -7, 0, 2**63 - 1, -2**63, 10**16, 10**17]


def _in_plain_range(v: float) -> bool:
    return v == 0 or 1e-4 <= abs(v) < 1e16


def _check(values: list) -> bool:
    """number_texts of ``values`` is repr's bytes or None; True when it answered."""
    parts = number_texts(values)
    if parts is None:
        return False
    assert parts == [repr(v).encode() for v in values], values
    return True


def _random_doubles(rng: random.Random, n: int) -> list[float]:
    """Every magnitude: random bit patterns, log-uniform magnitudes, uniform at random scales,
    decoded-signal-like raw x scale + offset, and doubles next to the decades."""
    out: list[float] = []
    while len(out) < n:
        kind = rng.randrange(5)
        if kind == 0:
            out.append(struct.unpack("<d", rng.getrandbits(64).to_bytes(8, "little"))[0])
        elif kind == 1:
            out.append(rng.choice((-1, 1)) * 10 ** rng.uniform(-6, 18))
        elif kind == 2:
            s = 10 ** rng.randint(-4, 15)
            out.append(rng.uniform(-s, s))
        elif kind == 3:
            out.append(rng.randint(-2**31, 2**31) * rng.choice((1e-4, 1e-3, 0.01, 0.1, 1 / 3, 2**-13))
                       + rng.choice((0.0, 0.5, -3.2)))
        else:
            out.append(10.0 ** rng.randint(-5, 16) * (1 + rng.randint(-50, 50) * 2**-52))
    return out


def test_edge_cases_are_repr_or_declined():
    for v in EDGES:
        answered = _check([v])
        if isinstance(v, float) and math.isfinite(v) and _in_plain_range(v) and b"0.0000" not in repr(v).encode():
            assert answered, v  # the fast path covers the plain-decimal range
        if isinstance(v, float) and not (math.isfinite(v) and _in_plain_range(v)):
            assert not answered, v  # repr's exponent notation, nan, inf: never by orjson
    assert _check(EDGES[:20]) is False  # one value outside the range: the whole list declines


def test_not_numbers_are_declined():
    import numpy as np

    for values in ([True], [False, 1.0], [None], ["1.0"], ["a,b"], [[1.0, 2.0]], [{"a": 1}], [],
                   [np.float64(1.5)], [np.int64(3)], [2**64], [1.0, [2.0, 3.0]]):
        assert number_texts(values) is None, values
    assert number_texts([[1.5], 2.0]) == [b"[1.5]", b"2.0"]  # json.dumps' text of a list of one


def test_random_doubles_of_every_magnitude():
    """A million doubles one by one and in rows of 4 (TOAST_NUMBER_TEXT_SAMPLES=N for more: the
    pass that added it checked 40 million, in rows of 8, and 40 million one by one)."""
    n = int(os.environ.get("TOAST_NUMBER_TEXT_SAMPLES", "1000000"))
    rng = random.Random(20261221)
    values = _random_doubles(rng, n)
    answered = sum(_check([v]) for v in values)
    # in the plain range, declined only for a 0.0000 inside the text (10.000000000000002)
    assert answered == sum(1 for v in values if math.isfinite(v) and _in_plain_range(v)
                           and b"0.0000" not in repr(v).encode())
    rows = sum(_check(values[i:i + 4]) for i in range(0, n, 4))
    assert rows > 0


def test_json_row_is_json_dumps():
    rng = random.Random(3)
    names = ["theta", "theta_dot", "u", "wind_speed"]
    row = JsonRow(names)
    for _ in range(20000):
        values = [rng.uniform(-4, 4), rng.gauss(0, 3), rng.choice((0.0, -0.0, rng.uniform(-2, 2))), rng.uniform(-9, 9)]
        if rng.random() < 0.05:
            values[rng.randrange(4)] = rng.choice((float("nan"), float("inf"), 1e-7, 3e17, 1e-5))
        want = json.dumps(dict(zip(names, values))).encode()
        assert row.dumps(values) == want
        assert row.dumps_reference(values) == want


def test_decoded_bodies_by_number_texts_are_json_dumps():
    """The recorder's /can/decoded body through number_texts (bformats, for messages of two or more
    payload signals) against json.dumps, for every DBC message, both CRC verdicts."""
    from scenarios.can import database as can_database
    from scenarios.recording.recorder import _FrameOut, decoded_template

    db = can_database.load()
    rng = random.Random(11)
    fast = 0
    for spec in db.by_name.values():
        out = _FrameOut.of(spec.frame_id, spec, decoded_template(spec), None)
        assert (out.bformats is not None) == (len(spec.signals) >= 2)
        for _ in range(1000):
            decoded = spec.decode(bytes(rng.randrange(256) for _ in range(spec.length)))
            values = out.values(decoded)
            for crc_ok in (False, True):
                body = dict(decoded)
                body.pop("CRC")
                body["crc_ok"] = crc_ok
                want = json.dumps(body).encode()
                texts = number_texts(values) if out.bformats is not None else None
                if texts is not None:
                    fast += 1
                    assert out.bformats[crc_ok] % tuple(texts) == want
                assert (out.formats[crc_ok] % values).encode() == want
    assert fast > 0


def _random_value(rng: random.Random) -> object:
    kind = rng.randrange(5)
    if kind == 0:
        return rng.choice(EDGES + [True, False, None, 10.00001, -0.00001, 1.5e-5])
    if kind == 1:
        return rng.choice((-1, 1)) * 10 ** rng.uniform(-12, 20)
    if kind == 2:
        return rng.uniform(-2e-4, 2e-4)
    return rng.uniform(-100, 100)


def test_flat_dict_json_is_json_dumps_of_json_safe():
    """The internals' encoder: where it answers, json.dumps(json_safe(d)) byte for byte (numbers of
    every magnitude, NaN / inf, booleans, None, lists and lists of lists, keys with an "e" or a
    digit, which the exponent check counts); it answers for the internals' numbers."""
    rng = random.Random(5)
    enc = FlatDictJson()
    answered = 0
    for _ in range(40000):
        d = {}
        for j in range(rng.randrange(1, 9)):
            key = rng.choice(("command", "mode", "e", "ee1", "x0_star", "K", "err", "t_mpc")) + str(j)
            roll = rng.random()
            if roll < 0.5:
                d[key] = _random_value(rng)
            elif roll < 0.9:
                d[key] = [_random_value(rng) for _ in range(rng.randrange(4))]
            else:
                d[key] = [[_random_value(rng) for _ in range(rng.randrange(3))] for _ in range(2)]
        got = enc.dumps(d)
        if got is not None:
            answered += 1
            assert got == json.dumps(json_safe(d)).encode(), d
    assert answered == 40000  # every dict of numbers, lists, booleans and None


def test_flat_dict_json_declines_what_it_cannot_write_alike():
    import numpy as np

    enc = FlatDictJson()
    for d in ({"a": "text"}, {"a": {"b": 1.0}}, {1: 2.0}, {"a,b": 1.0}, {"a:b": 1.0}, {'a"': 1.0},
              {"a\\b": 1.0}, {"\u00e9": 1.0}, {"a\nb": 1.0}, {"a": np.float64(1.5)}, {"a": 2**64},
              {"a": [1.0, "x"]}):
        assert enc.dumps(d) is None, d
    assert enc.dumps({}) == b"{}" and enc.dumps({"a": []}) == b'{"a": []}'
